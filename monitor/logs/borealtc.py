"""Import BorealTC runs (Clearpath Husky, CSV; ../shared/datasets/borealtc) into the slipmon log format.

Per run ``<TERRAIN>/pro_XX.csv`` (time, curL, curR, velL, velR at ~6.5 Hz) and ``imu_XX.csv``
(time, wx, wy, wz, ax, ay, az at ~100 Hz) become:

* ``rover/wheels``: ``WheelStates`` with ``rate_rad_s = vel / r`` for both wheels of a side
  (r from the rover config, so that ``r * omega`` gives back the dataset's m/s), steering 0,
  ``current_a = [curL, curR]`` for motors ``left``/``right`` (unsigned, as logged);
* ``rover/imu``: ``ImuSample`` with gyro and specific force (no attitude: the dataset has none);
* ``rover/cmd``: ``DriveCommand`` derived from the wheel speeds (``(vL + vR) / 2``,
  ``(vR - vL) / b_eff``): the dataset logs no command, and its wheel speeds behave like
  controller setpoints (dataset README, Caveats);
* no ``truth/`` channels (the metadata says ``ground_truth = none``).

Times: the real timestamps of ``original_timestamps/`` when present (wheel and IMU then share
one clock), else the synthetic grids of the CSV files.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from monitor.config import RoverConfig, SoilConfig, load_rover, load_soil, resolve_config_path
from monitor.logs.io import LogError, write_log

__all__ = ["BorealRun", "TERRAIN_SOILS", "find_runs", "read_run", "run_messages", "import_run"]

FloatArray = npt.NDArray[np.float64]

# Soil config per terrain, for the current indicator's I_max (docs/logs.md explains the choice).
TERRAIN_SOILS: dict[str, str] = {
    "ASPHALT": "high_traction",
    "FLOORING": "high_traction",
    "ICE": "ice",
    "SANDY_LOAM": "sandy_loam",
    "SNOW": "snow",
}

PRO_COLUMNS = ("time", "curL", "curR", "velL", "velR")
IMU_COLUMNS = ("time", "wx", "wy", "wz", "ax", "ay", "az")


@dataclass(frozen=True)
class BorealRun:
    terrain: str
    run: str
    pro_csv: Path
    imu_csv: Path
    pro_time_csv: Path | None
    imu_time_csv: Path | None


def find_runs(base: str | os.PathLike[str]) -> list[BorealRun]:
    """All ``<TERRAIN>/pro_XX.csv`` with their ``imu_XX.csv`` (and original timestamps) under ``base``."""
    base = Path(base)
    if not base.is_dir():
        raise LogError(f"{base}: BorealTC folder not found")
    runs = []
    for pro in sorted(base.glob("*/pro_*.csv")):
        terrain = pro.parent.name
        if terrain == "original_timestamps":
            continue
        xx = pro.stem.split("_", 1)[1]
        imu = pro.with_name(f"imu_{xx}.csv")
        if not imu.is_file():
            raise LogError(f"{pro}: no matching {imu.name}")
        tdir = base / "original_timestamps" / terrain
        pt, it = tdir / f"pro_{xx}_time.csv", tdir / f"imu_{xx}_time.csv"
        runs.append(BorealRun(terrain, xx, pro, imu, pt if pt.is_file() else None, it if it.is_file() else None))
    return runs


def _read_csv(path: Path, columns: tuple[str, ...]) -> dict[str, FloatArray]:
    try:
        with open(path) as f:
            header = f.readline().strip().split(",")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as e:
        raise LogError(f"{path}: cannot read CSV: {e}") from e
    if tuple(header) != columns:
        raise LogError(f"{path}: expected columns {','.join(columns)}, got {','.join(header)}")
    if data.shape[1] != len(columns):
        raise LogError(f"{path}: expected {len(columns)} columns, got {data.shape[1]}")
    if not np.all(np.isfinite(data)):
        row = int(np.nonzero(~np.all(np.isfinite(data), axis=1))[0][0])
        raise LogError(f"{path}: non-finite value in data row {row + 1}")
    return {c: data[:, i] for i, c in enumerate(columns)}


def _read_times(path: Path | None, n: int, fallback: FloatArray) -> tuple[FloatArray, str]:
    if path is None:
        return fallback, "synthetic (CSV time column)"
    try:
        t = np.loadtxt(path, skiprows=1, ndmin=1)
    except (OSError, ValueError) as e:
        raise LogError(f"{path}: cannot read timestamps: {e}") from e
    if t.shape != (n,):
        raise LogError(f"{path}: {t.size} timestamps for {n} data rows")
    return t.astype(np.float64), "original (original_timestamps/)"


def read_run(run: BorealRun) -> dict[str, Any]:
    """The run's columns and timestamps as arrays (validated)."""
    pro = _read_csv(run.pro_csv, PRO_COLUMNS)
    imu = _read_csv(run.imu_csv, IMU_COLUMNS)
    t_pro, src_p = _read_times(run.pro_time_csv, pro["time"].size, pro["time"])
    t_imu, src_i = _read_times(run.imu_time_csv, imu["time"].size, imu["time"])
    return {
        "pro": pro,
        "imu": imu,
        "t_pro": t_pro,
        "t_imu": t_imu,
        "time_source": f"wheels {src_p}, imu {src_i}",
    }


def run_messages(run: BorealRun, rover: RoverConfig) -> list[tuple[str, float, dict[str, Any]]]:
    """Time-ordered ``(topic, stamp_s, dict)`` of one run for ``rover`` (Husky-like: sides left/right)."""
    d = read_run(run)
    pro, imu, t_pro, t_imu = d["pro"], d["imu"], d["t_pro"], d["t_imu"]
    left = [i for i, w in enumerate(rover.wheels) if w.side == "left"]
    right = [i for i, w in enumerate(rover.wheels) if w.side == "right"]
    if set(rover.motor_ids) != {"left", "right"}:
        raise LogError(
            f"rover {rover.name!r}: BorealTC needs motors 'left' and 'right', has {', '.join(rover.motor_ids)}"
        )
    radius = np.array([w.radius_m for w in rover.wheels])
    wheel_ids = list(rover.wheel_ids)
    motor_ids = list(rover.motor_ids)
    cur_cols = {"left": "curL", "right": "curR"}
    b_eff = rover.effective_track_width_m
    msgs: list[tuple[float, int, str, dict[str, Any]]] = []
    t0 = float(min(t_pro[0], t_imu[0]))
    t0 = min(t0, 0.0)
    for k in range(t_pro.size):
        t = float(t_pro[k] - t0)
        v = np.zeros(len(wheel_ids))
        v[left] = pro["velL"][k]
        v[right] = pro["velR"][k]
        msgs.append(
            (
                t,
                1,
                "rover/wheels",
                {
                    "stamp_s": t,
                    "wheel_ids": wheel_ids,
                    "steer_rad": [0.0] * len(wheel_ids),
                    "rate_rad_s": (v / radius).tolist(),
                    "motor_ids": motor_ids,
                    "current_a": [float(pro[cur_cols[m]][k]) for m in motor_ids],
                },
            )
        )
        vl, vr = float(pro["velL"][k]), float(pro["velR"][k])
        msgs.append(
            (
                t,
                0,
                "rover/cmd",
                {"stamp_s": t, "speed_m_s": 0.5 * (vl + vr), "turn_rate_rad_s": (vr - vl) / b_eff},
            )
        )
    g = np.stack([imu["wx"], imu["wy"], imu["wz"]], axis=1).tolist()
    a = np.stack([imu["ax"], imu["ay"], imu["az"]], axis=1).tolist()
    for k in range(t_imu.size):
        t = float(t_imu[k] - t0)
        msgs.append((t, 0, "rover/imu", {"stamp_s": t, "gyro_rad_s": g[k], "accel_m_s2": a[k]}))
    msgs.sort(key=lambda m: (m[0], m[1]))
    return [(topic, t, payload) for t, _, topic, payload in msgs]


def import_run(run: BorealRun, out: str | os.PathLike[str], rover: str = "husky", soil: str | None = None) -> int:
    """Write one run as an MCAP log; returns the number of messages."""
    rover_path = resolve_config_path(rover, "rovers")
    soil_name = soil or TERRAIN_SOILS.get(run.terrain)
    if soil_name is None:
        raise LogError(f"{run.pro_csv}: unknown terrain {run.terrain!r}; pass a soil")
    soil_path = resolve_config_path(soil_name, "soils")
    rc: RoverConfig = load_rover(rover_path)
    sc: SoilConfig = load_soil(soil_path)
    msgs = run_messages(run, rc)
    meta = {
        "source": "borealtc",
        "ground_truth": "none",
        "scenario": f"borealtc/{run.terrain}/{run.run}",
        "terrain": run.terrain,
        "run": run.run,
        "rover": rc.name,
        "soil": sc.name,
        "rover_toml": rover_path.read_text(),
        "soil_toml": soil_path.read_text(),
        "time_source": read_run(run)["time_source"],
        "cmd_source": "derived from velL/velR (no command is logged)",
        "dataset": "BorealTC (norlab-ulaval/BorealTC fe64e38), CC0 1.0",
    }
    return write_log(out, msgs, meta)
