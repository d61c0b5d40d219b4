"""Wheel-leg contact model speed: per-impact inference vs its DWT step and the ref. [27] net; training epochs.

Run: ``python -m monitor.bench.contact [--model DIR] [--data DATA_DIR] [--train]``.
Inference runs on one thread (``torch.set_num_threads(1)``). Each figure is the median over
repeats; ratios are against baselines measured in the same run: the feature step alone
(segmentation + IMU alignment + DWT) and the ref. [27] baseline network.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["add_arguments", "run", "main"]


_MINS: dict[int, float] = {}


def _median_s(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn`` [s]; the minimum is kept in ``_MINS`` (less sensitive to CPU contention)."""
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    _MINS[id(fn)] = min(ts)
    return statistics.median(ts)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default=None, help="model directory (default: the shipped one)")
    p.add_argument("--data", default=None, help="dataset directory (nm.npz); default: simulate 12 impacts")
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--train", action="store_true", help="also time training epochs on the Nm train split")
    p.add_argument(
        "--threads", type=int, default=1, help="threads for the training timing (compared with 2 in the same run)"
    )
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from monitor.contact.checkpoint import load_checkpoint
    from monitor.contact.estimator import ContactEstimator, shipped_model_dir
    from monitor.sim.impacts import ImpactSpec, load_dataset, simulate_impacts

    torch.set_num_threads(1)
    model_dir = Path(args.model) if args.model else shipped_model_dir()
    est = ContactEstimator(model_dir)
    base = load_checkpoint(model_dir / "ref27.safetensors")
    if args.data:
        ds = load_dataset(Path(args.data) / "nm.npz")
        rng = np.random.default_rng(0)
        picks = [int(i) for i in rng.permutation(len(ds))[:12]]
        impacts = [(str(ds.mode[i]), ds.ft_of(i), ds.imu_of(i)) for i in picks]
    else:
        specs = [
            ImpactSpec(m, "desert_sand", 0.0, 0.0, v, 40.0)
            for m, v in (
                ("planar_foot", 0.1),
                ("locked_wheel", 0.2),
                ("driving_wheel", 0.1),
                ("driving_wheel", 0.2),
            )
        ]
        impacts = [(i.spec.mode, i.ft, i.imu) for i in simulate_impacts(specs, seed=0)]
    rows: list[dict[str, Any]] = []
    for mode, ft, imu in impacts:

        def full(ft: Any = ft, imu: Any = imu) -> object:
            return est.predict(ft, imu)

        # the daemon's path: the streaming segmenter hands over the sensors' own (absolute) stamps
        ft_t = 1.7e9 + np.arange(len(ft)) / est.ft_rate_hz
        imu_t = 1.7e9 + np.arange(len(imu)) / est.imu_rate_hz

        def full_stamped(ft: Any = ft, imu: Any = imu, ft_t: Any = ft_t, imu_t: Any = imu_t) -> object:
            return est.predict(ft, imu, ft_t, imu_t)

        def feats(ft: Any = ft, imu: Any = imu) -> object:
            # segmentation, the pre-contact IMU rows (strapdown), DWT and statistics: all of it
            x, _ = est.impact_features(ft, imu)
            return x

        x = feats()
        xb = np.asarray(x)[None]

        def cnn(xb: Any = xb) -> object:
            return est.predict_features(xb)

        xt = torch.from_numpy(xb / est.model.input_scale.numpy()[None, :, None]).float()

        def cnn_eager(xt: Any = xt) -> object:
            with torch.inference_mode():
                return est.model.net(xt)

        u = torch.zeros(1, 5)

        def ref27(u: Any = u) -> object:
            with torch.inference_mode():
                return base.net(u)

        rows.append(
            {
                "mode": mode,
                "samples": int(len(ft)),
                "full_ms": 1e3 * _median_s(full, args.repeats),
                "full_min_ms": 1e3 * _MINS[id(full)],
                "full_stamped_ms": 1e3 * _median_s(full_stamped, args.repeats),
                "features_ms": 1e3 * _median_s(feats, args.repeats),
                "features_min_ms": 1e3 * _MINS[id(feats)],
                "cnn_ms": 1e3 * _median_s(cnn, args.repeats),
                "cnn_min_ms": 1e3 * _MINS[id(cnn)],
                "cnn_eager_ms": 1e3 * _median_s(cnn_eager, args.repeats),
                "ref27_ms": 1e3 * _median_s(ref27, args.repeats),
            }
        )
    out: dict[str, Any] = {"threads": 1, "impacts": rows}
    keys = ("full_ms", "full_stamped_ms", "features_ms", "cnn_ms", "cnn_eager_ms", "ref27_ms")
    med = {k: statistics.median(r[k] for r in rows) for k in keys}
    out["median"] = med
    out["ratio_full_over_features"] = med["full_ms"] / med["features_ms"]
    out["ratio_cnn_over_ref27"] = med["cnn_ms"] / med["ref27_ms"]
    out["ratio_cnn_eager_over_frozen"] = med["cnn_eager_ms"] / med["cnn_ms"]
    out["load_average"] = list(os.getloadavg())
    out["max_full_ms"] = max(r["full_ms"] for r in rows)
    out["min_of_min"] = {k: min(r[k] for r in rows) for k in ("full_min_ms", "features_min_ms", "cnn_min_ms")}
    out["median_of_min"] = {
        k: statistics.median(r[k] for r in rows) for k in ("full_min_ms", "features_min_ms", "cnn_min_ms")
    }
    if args.train:
        if not args.data:
            raise ValueError("--train needs --data (the Nm dataset directory)")
        from monitor.contact.features import STATS_COLS
        from monitor.contact.model import Ref27Net, TwoBranchCNN
        from monitor.contact.training import build_features, eq4_loss

        torch.set_num_threads(args.threads)
        ds = load_dataset(Path(args.data) / "nm.npz")
        t = time.perf_counter()
        n_stats = est.n_stats_cols
        fs = build_features(ds, est.max_segment, stats=n_stats > 0, n_stats_cols=n_stats or STATS_COLS)
        feat_s = time.perf_counter() - t
        n_tr = int(0.8 * 0.8 * fs.x.shape[0])  # one CV fold's training rows
        x = torch.from_numpy(fs.x[:n_tr] / est.model.input_scale.numpy()[None, :, None]).float()
        y = torch.randn(n_tr, 3)

        cpu_of: dict[int, float] = {}

        def epoch(net: torch.nn.Module, xx: torch.Tensor) -> float:
            opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-4)
            t0 = time.perf_counter()
            c0 = time.process_time()
            for s in range(0, n_tr, 32):
                opt.zero_grad()
                loss = eq4_loss(net(xx[s : s + 32]), y[s : s + 32])
                loss.backward()  # type: ignore[no-untyped-call]
                opt.step()
            cpu_of[id(net)] = time.process_time() - c0
            return time.perf_counter() - t0

        def cnn_epoch_s(threads: int) -> tuple[float, float]:
            torch.set_num_threads(threads)
            best = (float("inf"), float("inf"))
            for _ in range(2):
                net = TwoBranchCNN(fs.x.shape[2] - n_stats, n_stats_cols=n_stats, branch_dropout=0.8)
                w = epoch(net, x)
                best = min(best, (w, cpu_of[id(net)]))
            return best

        cnn_epoch, cnn_cpu = cnn_epoch_s(args.threads)
        other = 2 if args.threads == 1 else 1
        cnn_epoch_other, cnn_cpu_other = cnn_epoch_s(other)
        torch.set_num_threads(args.threads)
        ref_epoch = min(epoch(Ref27Net(), torch.randn(n_tr, 5)) for _ in range(2))
        out["training"] = {
            "threads": args.threads,
            "impacts": int(fs.x.shape[0]),
            "fold_train_rows": n_tr,
            "features_s": feat_s,
            "cnn_epoch_s": cnn_epoch,
            "cnn_epoch_cpu_s": cnn_cpu,
            f"cnn_epoch_s_{other}_threads": cnn_epoch_other,
            f"cnn_epoch_cpu_s_{other}_threads": cnn_cpu_other,
            "ratio_epoch_other_threads_over_this": cnn_epoch_other / cnn_epoch,
            "ref27_epoch_s": ref_epoch,
            "ratio_cnn_epoch_over_features": cnn_epoch / feat_s,
            "load_average": list(os.getloadavg()),
        }
        info = model_dir / "training.json"
        if info.is_file():
            summ = json.loads(info.read_text())
            tr = summ["nets"].get("normal", {})
            # both nets' folds train in one pool since 2026-12-12 (one joint time); older files: per net
            out["training"]["recorded_train_time_s"] = summ.get("cnn_train_time_s", tr.get("train_time_s"))
            out["training"]["recorded_train_cpu_s"] = summ.get("cnn_train_cpu_s", tr.get("train_cpu_s"))
            out["training"]["recorded_epochs"] = [f["epochs_run"] for f in tr.get("folds", [])]
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print("per impact, 1 thread, median ms:")
        for r in rows:
            print(
                f"  {r['mode']:14s} {r['samples']:5d} F/T samples  full {r['full_ms']:.3f}  features "
                f"{r['features_ms']:.3f}  CNN {r['cnn_ms']:.3f}  ref27 {r['ref27_ms']:.3f}"
            )
        mm = out["median_of_min"]
        print(
            f"fastest runs (median over impacts of each impact's minimum): full {mm['full_min_ms']:.3f} ms, "
            f"features {mm['features_min_ms']:.3f} ms, CNN {mm['cnn_min_ms']:.3f} ms"
        )
        print(
            f"median: full {med['full_ms']:.3f} ms (max {out['max_full_ms']:.3f}; with the sensors' own "
            f"stamps, the daemon's path, {med['full_stamped_ms']:.3f} ms); full / features = "
            f"{out['ratio_full_over_features']:.2f}; CNN / ref27 = {out['ratio_cnn_over_ref27']:.1f}; "
            f"eager CNN / frozen CNN = {out['ratio_cnn_eager_over_frozen']:.2f}; load {out['load_average'][0]:.1f}"
        )
        if "training" in out:
            tr = out["training"]
            print(
                f"training ({tr['threads']} threads): features for {tr['impacts']} impacts "
                f"{tr['features_s']:.1f} s; "
                f"one CNN epoch ({tr['fold_train_rows']} rows) {tr['cnn_epoch_s']:.2f} s = "
                f"{tr['ratio_cnn_epoch_over_features']:.2f} x the feature step; "
                f"(CPU {tr['cnn_epoch_cpu_s']:.2f} s; with {other} threads {tr[f'cnn_epoch_s_{other}_threads']:.2f} s, "
                f"{tr['ratio_epoch_other_threads_over_this']:.2f} x); "
                f"ref27 epoch {tr['ref27_epoch_s']:.3f} s; load average {tr['load_average'][0]:.1f}"
                + (
                    f"; recorded full training {tr['recorded_train_time_s']:.0f} s"
                    if tr.get("recorded_train_time_s")
                    else ""
                )
            )
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m monitor.bench.contact", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
