"""``slipmon calibrate-current``: the CI's maximum traction current measured on a terrain.

Reina et al. 2006, Sec. II-C: "In practice, I_max can be determined experimentally for a
given terrain." The experiment: on flat ground of that terrain the rover is tethered (held
by a string stronger than the sand's maximum pull) while its wheels are commanded to turn,
so that every wheel spins at 100 % slip, the condition Eq. 3 describes. The motor currents
measured then are I_max at the loads of that run.

The CI keeps the load dependence of its physical model (Eq. 2 on the contact patch with the
suspension lever rule, :class:`~monitor.indicators.current.CurrentIndicator`) and takes
from the experiment one number per terrain, the ``traction_factor`` kappa: measured over
modelled traction current, fitted by least squares through the origin on the current
above the no-load current I_0,

    kappa = sum (I - I_0) (I_model - I_0) / sum (I_model - I_0)^2

over every full-slip sample and every motor the CI uses (model evaluated with kappa = 1 at
each sample's IMU pitch and roll). The fit (:func:`fit_traction_factor`) is pure; the
command reads a log, picks the full-slip samples and prints, or writes, the rover config's
``[indicators.current.terrain.<soil>]`` section.

Full-slip samples: by default those where the log's absolute ground truth (``truth/pose``,
the paper's ultrasonic positioning) says the rover stands (|v| < ``--standstill`` of the
nominal speed) while the nominal speed is not zero, after ``--settle-s`` seconds of standing;
or an explicit ``--window T0 T1`` (for logs without ground truth).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from monitor.config import RoverConfig, SoilConfig

__all__ = [
    "TractionFit",
    "fit_traction_factor",
    "full_slip_mask",
    "terrain_section",
    "write_terrain_section",
    "register",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TractionFit:
    """Result of a full-slip calibration for one rover on one terrain.

    ``traction_factor``: kappa (measured / modelled traction current); ``motor_factors``:
    the same ratio fitted per motor (their spread shows how well the model's load split
    holds); ``rms_residual_a``: RMS of I - I_model(kappa) [A]; ``samples``: full-slip samples.
    """

    soil: str
    traction_factor: float
    motor_factors: dict[str, float]
    rms_residual_a: float
    samples: int
    rear_contact_ratio: float


def _model_ci(rover: RoverConfig, soil: SoilConfig) -> Any:
    """The CI with the terrain's traction factor set to 1 (its rear contact ratio kept), no measured I_max."""
    from monitor.indicators.current import CurrentIndicator

    terr = dict(rover.current.terrain)
    terr[soil.name] = dataclasses.replace(rover.current.traction(soil.name), traction_factor=1.0)
    cur = dataclasses.replace(rover.current, terrain=tuple(sorted(terr.items())), max_traction_current_a=None)
    return CurrentIndicator(dataclasses.replace(rover, current=cur), soil)


def fit_traction_factor(rover: RoverConfig, soil: SoilConfig, current_a: npt.ArrayLike, pitch_rad: npt.ArrayLike,
                        roll_rad: npt.ArrayLike | None = None) -> TractionFit:
    """Fit kappa from full-slip samples.

    Parameters
    ----------
    current_a : array, shape (B, n_motors), measured motor currents in rover motor order [A].
    pitch_rad, roll_rad : arrays, shape (B,), IMU attitude at each sample [rad] (roll 0 if None).
    """
    cur = np.asarray(current_a, dtype=np.float64)
    pitch = np.asarray(pitch_rad, dtype=np.float64).ravel()
    roll = np.zeros(pitch.shape) if roll_rad is None else np.asarray(roll_rad, dtype=np.float64).ravel()
    if cur.ndim != 2 or cur.shape[1] != len(rover.motors):
        raise ValueError(f"current_a: expected shape (B, {len(rover.motors)}), got {cur.shape}")
    if cur.shape[0] == 0:
        raise ValueError("current_a: no full-slip samples to fit")
    if pitch.shape != (cur.shape[0],) or roll.shape != pitch.shape:
        raise ValueError(f"pitch_rad/roll_rad: expected {cur.shape[0]} values each, got {pitch.shape}, {roll.shape}")
    if not (np.isfinite(cur).all() and np.isfinite(pitch).all() and np.isfinite(roll).all()):
        raise ValueError("current_a/pitch_rad/roll_rad: non-finite value (NaN or inf)")
    ci = _model_ci(rover, soil)
    if not ci.applicable:
        raise ValueError(f"rover {rover.name!r}: every motor is excluded from the current indicator")
    i0 = np.array([rover.motor(m).no_load_current_a for m in ci.motor_ids])
    model = ci.max_traction_current_a(pitch, roll).reshape(cur.shape[0], -1) - i0  # (B, n_ci)
    meas = cur[:, ci._motor_index] - i0
    den = float(np.sum(model * model))
    if den <= 0:
        raise ValueError("the model gives no traction current at these samples (zero load?)")
    kappa = float(np.sum(meas * model) / den)
    per_motor = {m: float(np.sum(meas[:, j] * model[:, j]) / max(float(np.sum(model[:, j] ** 2)), 1e-300))
                 for j, m in enumerate(ci.motor_ids)}
    resid = meas - kappa * model
    return TractionFit(soil=soil.name, traction_factor=kappa, motor_factors=per_motor,
                       rms_residual_a=float(np.sqrt(np.mean(resid * resid))), samples=int(cur.shape[0]),
                       rear_contact_ratio=ci.traction.rear_contact_ratio)


def full_slip_mask(t_s: FloatArray, speed_m_s: FloatArray, nominal_speed_m_s: FloatArray, standstill: float,
                   settle_s: float) -> npt.NDArray[np.bool_]:
    """Samples where the rover has stood for ``settle_s`` while commanded to move (all wheels at 100 % slip).

    Standing: |v| <= ``standstill`` |v_nominal| with |v_nominal| > 0.
    """
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(speed_m_s, dtype=np.float64)
    vn = np.asarray(nominal_speed_m_s, dtype=np.float64)
    stand = (np.abs(vn) > 1e-6) & (np.abs(v) <= standstill * np.abs(vn))
    out = np.zeros(t.shape, dtype=bool)
    start = None
    for i, s in enumerate(stand):
        if s:
            start = t[i] if start is None else start
            out[i] = t[i] - start >= settle_s
        else:
            start = None
    return out


def terrain_section(fit: TractionFit, source: str) -> str:
    """The TOML section ``[indicators.current.terrain.<soil>]`` for a fit."""
    return (f"[indicators.current.terrain.{fit.soil}]\n"
            f"rear_contact_ratio = {fit.rear_contact_ratio:g}\n"
            f"traction_factor = {fit.traction_factor:.4f}\n"
            f"source = {_toml_string(source)}\n")


def _toml_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def write_terrain_section(path: str | Path, fit: TractionFit, source: str) -> None:
    """Replace (or append) the terrain's section in a rover TOML file, keeping everything else.

    The section runs from its header to the next table header; comments above the header stay.
    The result is re-read and validated before the file is replaced.
    """
    import tomllib

    from monitor.config import rover_from_dict

    p = Path(path)
    text = p.read_text()
    header = f"[indicators.current.terrain.{fit.soil}]"
    lines = text.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if ln.strip() == header), None)
    new = terrain_section(fit, source)
    if start is None:
        out = text + ("" if text.endswith("\n") else "\n") + "\n" + new
    else:
        end = next((i for i in range(start + 1, len(lines)) if re.match(r"\s*\[", lines[i])), len(lines))
        out = "".join(lines[:start]) + new + ("\n" if end < len(lines) else "") + "".join(lines[end:])
    rover_from_dict(tomllib.loads(out), str(p))  # validate before writing
    p.write_text(out)


def _read_log(path: str, rover: RoverConfig) -> dict[str, FloatArray]:
    """Wheel-state currents, IMU attitude and truth pose of a log as arrays."""
    from monitor.logs.io import LogReader

    reader = LogReader(path)
    t_w, cur, t_i, pitch, roll, t_p, v, vn = [], [], [], [], [], [], [], []
    motor_ids = list(rover.motor_ids)
    for topic, stamp, d in reader.messages(topics=("rover/wheels", "rover/imu", "truth/pose")):
        if topic == "rover/wheels":
            c = d.get("current_a")
            if c is None or list(d.get("motor_ids", motor_ids)) != motor_ids:
                continue
            t_w.append(stamp)
            cur.append(c)
        elif topic == "rover/imu":
            if d.get("pitch_rad") is None:
                continue
            t_i.append(stamp)
            pitch.append(float(d["pitch_rad"]))
            roll.append(float(d.get("roll_rad") or 0.0))
        else:
            sp, nom = d.get("speed_m_s"), d.get("nominal_speed_m_s")
            if not (isinstance(sp, (int, float)) and isinstance(nom, (int, float))):
                continue
            t_p.append(stamp)
            v.append(float(sp))
            vn.append(float(nom))
    if not t_w:
        raise ValueError(f"{path}: no wheel states with motor currents for motors {', '.join(motor_ids)}")
    if not t_i:
        raise ValueError(f"{path}: no IMU attitude (pitch_rad)")
    return {"t_w": np.array(t_w), "current_a": np.array(cur, dtype=np.float64), "t_i": np.array(t_i),
            "pitch": np.array(pitch), "roll": np.array(roll), "t_p": np.array(t_p), "v": np.array(v),
            "vn": np.array(vn)}


def _cmd(args: argparse.Namespace) -> int:
    from monitor.config import load_rover, load_soil
    from monitor.logs.io import LogReader

    reader = LogReader(args.log)
    rover = load_rover(args.rover) if args.rover else reader.rover_config()
    soil = load_soil(args.soil) if args.soil else reader.soil_config()
    data = _read_log(args.log, rover)
    t = data["t_w"]
    if args.window:
        t0, t1 = args.window
        if not t1 > t0:
            raise ValueError(f"--window: need T0 < T1, got {t0} {t1}")
        mask = (t >= t0) & (t <= t1)
        how = f"window {t0:g}-{t1:g} s"
    else:
        if data["t_p"].size == 0:
            raise ValueError(f"{args.log}: no truth/pose ground truth; give the full-slip time with --window T0 T1")
        idx = np.clip(np.searchsorted(data["t_p"], t, side="right") - 1, 0, data["t_p"].size - 1)
        mask = full_slip_mask(t, data["v"][idx], data["vn"][idx], args.standstill, args.settle_s)
        how = f"rover standing (|v| <= {args.standstill:g} v_nominal) for >= {args.settle_s:g} s"
    if not mask.any():
        raise ValueError(f"{args.log}: no full-slip samples ({how})")
    # attitude at each wheel-state time: the latest IMU sample (as the daemon holds it)
    j = np.clip(np.searchsorted(data["t_i"], t[mask], side="right") - 1, 0, data["t_i"].size - 1)
    fit = fit_traction_factor(rover, soil, data["current_a"][mask], data["pitch"][j], data["roll"][j])
    print(f"{args.log}: rover {rover.name}, terrain {soil.name}, {fit.samples} full-slip samples ({how})")
    print(f"traction factor kappa = {fit.traction_factor:.4f} (rear contact ratio {fit.rear_contact_ratio:g}); "
          f"RMS residual {1000 * fit.rms_residual_a:.1f} mA")
    print("per motor: " + ", ".join(f"{m} {k:.3f}" for m, k in fit.motor_factors.items()))
    today = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d")
    source = f"slipmon calibrate-current {Path(args.log).name} ({today}, {fit.samples} samples)"
    if args.write_config:
        write_terrain_section(args.write_config, fit, source)
        print(f"wrote [indicators.current.terrain.{soil.name}] to {args.write_config}")
    else:
        print("\n" + terrain_section(fit, source), end="")
    if not math.isfinite(fit.traction_factor) or fit.traction_factor <= 0:
        raise ValueError(f"fitted traction factor {fit.traction_factor} is not positive")
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate-current",
        help="measure the CI's maximum traction current on a terrain from a full-slip run",
        description="Fit the current indicator's traction factor (measured / modelled I_max) for the log's "
        "terrain from a run in which the rover is held while its wheels spin (100 %% slip), e.g. "
        "`slipmon simulate calib_full_slip_cmu -o calib.mcap`.",
    )
    p.add_argument("log", help="MCAP log of the full-slip run")
    p.add_argument("--rover", help="rover config (default: the one stored in the log)")
    p.add_argument("--soil", help="soil config (default: the one stored in the log)")
    p.add_argument("--window", nargs=2, type=float, metavar=("T0", "T1"),
                   help="full-slip time window [s] (default: from the log's truth/pose)")
    p.add_argument("--standstill", type=float, default=0.02,
                   help="standing: |v| at most this fraction of the nominal speed (default 0.02)")
    p.add_argument("--settle-s", type=float, default=2.0, help="seconds of standing before samples count (default 2)")
    p.add_argument("--write-config", metavar="ROVER_TOML",
                   help="write the [indicators.current.terrain.<soil>] section into this rover config")
    p.set_defaults(func=_cmd)
