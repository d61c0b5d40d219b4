"""The wheel-soil model against the CMU single-wheel testbed (``slipmon sim single-wheel``).

Reads the authors' per-trial summary (../shared/datasets/terramechanics-single-wheel,
``trial_summary_upstream.csv``), keeps the beta = 0 trials, and compares the measured steady
sinkage and drawbar pull with the model's at the measured load and slip (K10-mini wheel,
r = 58 mm, b = 50 mm, on the ``cmu_sandbox`` soil). Prints a table; ``--plot`` writes a PNG.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from monitor.config import SoilConfig, load_soil
from monitor.sim.terramechanics import solve_entry_angle, wheel_forces

__all__ = ["K10_RADIUS_M", "K10_WIDTH_M", "load_summary", "compare", "register_sim"]

K10_RADIUS_M = 0.058
K10_WIDTH_M = 0.05


def default_dataset() -> Path:
    return Path(__file__).resolve().parents[2].parent / "shared" / "datasets" / "terramechanics-single-wheel"


def load_summary(folder: Path) -> Any:
    f = folder / "trial_summary_upstream.csv"
    if not f.is_file():
        raise FileNotFoundError(f"single-wheel summary not found: {f}")
    return np.genfromtxt(f, delimiter=",", names=True, dtype=None, encoding=None)


def compare(d: Any, soil: SoilConfig, wheel: str, rear_ratio: float = 0.6) -> dict[str, npt.NDArray[np.float64]]:
    """Measured vs model for one wheel type (beta = 0 trials): slip, load, sinkage [m], drawbar pull [N]."""
    m = (d["beta_nominal_deg"] == 0) & (d["wheel"] == wheel)
    slip = np.asarray(d["slip"][m], dtype=np.float64)
    load = -np.asarray(d["avg_Fz_N"][m], dtype=np.float64)
    th1 = solve_entry_angle(soil, K10_RADIUS_M, K10_WIDTH_M, load, slip, rear_ratio=rear_ratio)
    _, dp, _ = wheel_forces(soil, K10_RADIUS_M, K10_WIDTH_M, th1, slip, rear_ratio=rear_ratio)
    order = np.argsort(slip)
    return {
        "slip": slip[order],
        "load_n": load[order],
        "sinkage_meas_m": np.asarray(d["sinkage_mm"][m], dtype=np.float64)[order] * 1e-3,
        "sinkage_model_m": (K10_RADIUS_M * (1 - np.cos(th1)))[order],
        "drawbar_meas_n": -np.asarray(d["avg_Fy_N"][m], dtype=np.float64)[order],
        "drawbar_model_n": dp[order],
    }


def _run(args: argparse.Namespace) -> int:
    soil = load_soil(args.soil)
    d = load_summary(Path(args.dataset) if args.dataset else default_dataset())
    res = {w: compare(d, soil, w, args.rear_ratio) for w in ("grousered", "smooth")}
    for w, r in res.items():
        drive = r["slip"] >= -0.05
        print(f"{w}: {r['slip'].size} trials (beta = 0)")
        print("  slip   sinkage meas/model [mm]   drawbar meas/model [N]")
        for s in np.unique(np.round(r["slip"], 2)):
            k = np.abs(np.round(r["slip"], 2) - s) < 1e-9
            print(
                f"  {s:+.2f}   {1e3 * r['sinkage_meas_m'][k].mean():6.1f} / "
                f"{1e3 * r['sinkage_model_m'][k].mean():6.1f}"
                f"          {r['drawbar_meas_n'][k].mean():6.1f} / {r['drawbar_model_n'][k].mean():6.1f}"
            )
        e = r["drawbar_model_n"][drive] - r["drawbar_meas_n"][drive]
        z = r["sinkage_model_m"] - r["sinkage_meas_m"]
        sl_m = np.polyfit(r["slip"][drive], r["sinkage_meas_m"][drive], 1)[0]
        sl_p = np.polyfit(r["slip"][drive], r["sinkage_model_m"][drive], 1)[0]
        print(
            f"  driving range (slip >= -0.05): drawbar RMS error {np.sqrt(np.mean(e * e)):.2f} N, bias "
            f"{e.mean():+.2f} N; d(sinkage)/d(slip) measured {1e3 * sl_m:.1f} mm, model {1e3 * sl_p:.1f} mm"
        )
        print(f"  sinkage RMS error {1e3 * np.sqrt(np.mean(z * z)):.1f} mm (all slips)")
        # steepest slope a rover of such wheels can hold: the largest pull coefficient DP/W at any
        # slip balances the weight along the slope, tan(theta) = DP/W (compaction is inside DP)
        hi = r["slip"] >= 0.85
        if hi.any():
            c_m = float(np.mean(r["drawbar_meas_n"][hi] / r["load_n"][hi]))
            c_p = float(np.mean(r["drawbar_model_n"][hi] / r["load_n"][hi]))
            print(f"  pull coefficient DP/W at slip >= 0.85: measured {c_m:.3f}, model {c_p:.3f} -> steepest "
                  f"holdable slope {math.degrees(math.atan(max(c_m, 0.0))):.1f} / "
                  f"{math.degrees(math.atan(max(c_p, 0.0))):.1f} deg")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for w, mk in (("grousered", "o"), ("smooth", "s")):
            r = res[w]
            axes[0].plot(r["slip"], 1e3 * r["sinkage_meas_m"], mk, mfc="none", color="k", label=f"{w}: measured")
            axes[0].plot(
                r["slip"],
                1e3 * r["sinkage_model_m"],
                "-" if w == "grousered" else "--",
                color="tab:red",
                label=f"{w}: model",
            )
            axes[1].plot(r["slip"], r["drawbar_meas_n"], mk, mfc="none", color="k", label=f"{w}: measured")
            axes[1].plot(
                r["slip"],
                r["drawbar_model_n"],
                "-" if w == "grousered" else "--",
                color="tab:red",
                label=f"{w}: model",
            )
        axes[0].set_xlabel("slip")
        axes[0].set_ylabel("sinkage [mm]")
        axes[1].set_xlabel("slip")
        axes[1].set_ylabel("drawbar pull [N]")
        axes[0].legend(fontsize=7)
        axes[1].legend(fontsize=7)
        fig.suptitle(
            f"K10-mini wheel on CMU sand (beta = 0): data vs Wong-Reece model ({soil.name}, "
            f"rear ratio {args.rear_ratio})",
            fontsize=9,
        )
        fig.tight_layout()
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=100)
        plt.close(fig)
        print(f"plot: {args.plot}")
    return 0


def register_sim(sub: Any) -> None:
    p = sub.add_parser("single-wheel", help="check the wheel-soil model against the CMU single-wheel testbed")
    p.add_argument("--dataset", help="terramechanics-single-wheel folder (default ../shared/datasets/...)")
    p.add_argument("--soil", default="cmu_sandbox")
    p.add_argument("--rear-ratio", type=float, default=0.6)
    p.add_argument("--plot", help="write a PNG here")
    p.set_defaults(func=_run)
