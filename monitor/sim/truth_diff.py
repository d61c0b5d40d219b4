"""Compare two impact datasets of the same specs: which arrays differ, and how the truth moved.

Run: ``python -m monitor.sim.truth_diff OLD_DIR NEW_DIR [--min-mm 0.5]``, e.g. after a change to
the simulator's ground truth (``runs/contact_v4`` -> ``runs/contact_v5``, docs/sim.md). For each
of ``nm.npz``, ``em.npz``, ``mixture.npz`` present in both: the arrays that are bit-identical and
those that differ, and per (mode, terrain, slope) cell the number of impacts whose D2, D1 or H
truth moved, by more than ``--min-mm``, the mean shift and the largest.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

__all__ = ["compare", "main"]

_TARGETS = {"D2": "meta_d2_m", "D1": "meta_d1_m", "H": "meta_sinkage_m"}


def compare(old: Path, new: Path, min_mm: float = 0.5) -> list[str]:
    """The report's lines for the datasets found in both directories."""
    lines: list[str] = []
    for name in ("nm", "em", "mixture"):
        pa, pb = old / f"{name}.npz", new / f"{name}.npz"
        if not (pa.is_file() and pb.is_file()):
            continue
        with np.load(pa, allow_pickle=False) as za, np.load(pb, allow_pickle=False) as zb:
            a = {k: za[k] for k in za.files}
            b = {k: zb[k] for k in zb.files}
        missing = {"mode", "terrain", "meta_slope_rad", *_TARGETS.values()} - (set(a) & set(b))
        if missing:
            raise ValueError(f"{name}: not an impact dataset (no {', '.join(sorted(missing))})")
        if set(a) != set(b) or a["mode"].shape != b["mode"].shape or not (
            np.array_equal(a["mode"], b["mode"]) and np.array_equal(a["terrain"], b["terrain"])
        ):
            raise ValueError(f"{name}: the two datasets do not hold the same impacts")
        same = sorted(
            k
            for k in a
            if a[k].shape == b[k].shape and np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind in "fc")
        )
        lines.append(f"== {name}: {len(a['mode'])} impacts; identical arrays: {len(same)} of {len(a)}")
        lines.append(f"   differ: {', '.join(sorted(set(a) - set(same))) or 'none'}")
        slope = np.round(np.degrees(a["meta_slope_rad"])).astype(int)
        for par, key in _TARGETS.items():
            d = (b[key] - a[key]) * 1e3
            moved = np.abs(d) > 1e-6
            if not moved.any():
                continue
            lines.append(
                f"   {par}: moved on {int(moved.sum())}, by > {min_mm} mm on {int((np.abs(d) > min_mm).sum())},"
                f" largest {float(np.abs(d).max()):.3f} mm"
            )
            for m in np.unique(a["mode"]):
                for t in np.unique(a["terrain"]):
                    for s in np.unique(slope):
                        sel = (a["mode"] == m) & (a["terrain"] == t) & (slope == s)
                        if sel.any() and moved[sel].any():
                            lines.append(
                                f"     {m:13s} {t:18s} {s:+3d} deg: n {int(sel.sum()):3d}, moved"
                                f" {int(moved[sel].sum()):3d}, > {min_mm} mm {int((np.abs(d[sel]) > min_mm).sum()):3d},"
                                f" mean {float(d[sel].mean()):+.3f} mm, largest {float(np.abs(d[sel]).max()):.3f} mm"
                            )
    if not lines:
        raise ValueError(f"no dataset (nm.npz, em.npz, mixture.npz) in both {old} and {new}")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m monitor.sim.truth_diff", description=__doc__.split("\n")[0])
    p.add_argument("old", type=Path)
    p.add_argument("new", type=Path)
    p.add_argument("--min-mm", type=float, default=0.5, help="the shift counted as large [mm] (default 0.5)")
    args = p.parse_args(argv)
    try:
        print("\n".join(compare(args.old, args.new, args.min_mm)))
    except (ValueError, OSError) as e:
        p.error(str(e))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
