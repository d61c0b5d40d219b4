"""``slipmon contact train|evaluate|predict``: the learned wheel-leg contact model."""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any

from monitor.argtypes import nonneg_float, nonneg_int, positive_float, positive_int

log = logging.getLogger(__name__)

__all__ = ["register", "train_models", "evaluate_models"]

_DATASET_FILES = {"normal": "nm.npz", "millet": "em.npz"}


def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def _arrays_digest(path: Path, keys: tuple[str, ...] | None = None) -> str:
    """Digest of a dataset's arrays ``keys`` (default: all, sorted): names, dtypes, shapes, bytes;
    "" when one of ``keys`` is missing."""
    import numpy as np

    h = hashlib.sha256()
    with np.load(path, allow_pickle=False) as z:
        names = sorted(z.files) if keys is None else keys
        if any(k not in z.files for k in names):
            return ""
        for k in names:
            a = np.ascontiguousarray(z[k])
            h.update(f"{k}:{a.dtype.str}:{a.shape}".encode())
            h.update(a.tobytes())
    return h.hexdigest()[:16]


def _content_digest(path: Path) -> str:
    """Digest of a dataset's arrays (names, dtypes, shapes, bytes), not of the .npz file.

    A re-simulated dataset with the same seed has the same content but other zip time
    stamps, so this is what identifies "the data the model was trained on".
    """
    return _arrays_digest(path)


_SPEC_ARRAYS = ("mode", "terrain", "meta_slope_rad", "meta_heading_rad", "meta_speed_m_s", "meta_load_n")


def _specs_digest(path: Path) -> str:
    """Digest of a dataset's impact specs (motion mode, terrain, slope, heading, speed, load per impact).

    The specs are drawn from the seeded spec generator alone, so the same seed gives the same
    specs on any machine, while the simulated sensor values can differ in their last bits from
    one CPU's maths library to another's (the content digest then differs). Equal specs mean
    equal impacts row for row: the training's test rows are still rows it never trained on.
    """
    return _arrays_digest(path, _SPEC_ARRAYS)


def _data_match(entry: dict[str, Any], path: Path) -> str:
    """How the dataset at ``path`` relates to a net's training data: 'content', 'specs' or 'none'."""
    if entry.get("dataset_sha256_16") in (_content_digest(path), _file_digest(path)):
        return "content"
    specs = entry.get("dataset_specs_sha256_16")
    if specs and specs == _specs_digest(path):
        return "specs"
    return "none"


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (the fold workers)."""
    import resource

    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


def _data_file(data: Path, name: str) -> Path:
    return data / name if data.is_dir() else data


def train_models(
    data: Path,
    out: Path,
    *,
    epochs: int,
    patience: int,
    folds: int,
    seed: int,
    threads: int,
    limit: int | None,
    max_segment: int,
    nets: list[str],
    progress: bool,
    loss: str = "std",
    workers: int = 2,
    batch: int = 32,
    weight_decay: float = 1e-2,
    augment: bool = True,
    wheel_leg: str | None = None,
    stats: bool = True,
    strapdown: bool = True,
    lr: float = 2e-3,
    schedule: str = "cosine",
    branch_dropout: float = 0.8,
    final_refit: bool = True,
    readout: bool = True,
    readout_lambda: float | None = None,
    release: bool = True,
    release_window: bool = True,
    release_pitch: bool = True,
) -> dict[str, Any]:
    """Train the normal-terrain and millet nets (+ the ref. [27] baseline on driving-wheel data).

    With ``final_refit`` the shipped nets (``out/<net>.safetensors``) are the refits on the
    whole 80 % training split, and the best folds' nets go to ``out/fold_best/`` (a model
    directory of their own, with the same ``training.json`` and ref. [27] baseline), so that
    both can be scored on the test split by ``slipmon contact evaluate``. With ``readout`` (the
    default; needs the statistics and more than one fold) both carry the mode-gated linear
    readout of :mod:`monitor.contact.readout`, its blend weights chosen on the validation folds
    (``training.json``: ``nets.<net>.readout``); with ``release`` (the default) the readout has
    the release branch of the feet's D2 (k_x from the wheel-leg config; docs/contact.md); with
    ``release_window`` (the default, v11; needs the release branch and the strapdown statistics)
    the readout's D2 regressions and release gate also take the release block
    (:func:`~monitor.contact.features.release_window`: the F/T and IMU samples around the
    supporting force's zero crossing), which the networks do not see; with ``release_pitch``
    (the default, v12; needs the release window) that block's pitch row is filled
    (:func:`~monitor.contact.features.release_pitch`: the soil shear from the integrated gyro)
    and the feet's D2 regressions correct its physical estimate.
    """
    import numpy as np
    import torch

    from monitor.contact.checkpoint import save_checkpoint
    from monitor.contact.config import load_wheel_leg
    from monitor.contact.features import RELEASE_COLS, SEGMENT_STATS_COLS, STATS_COLS, feature_length
    from monitor.contact.readout import READOUT_LAMBDA
    from monitor.contact.training import (
        build_features,
        plan_cnn,
        ref27_inputs,
        sensor_noise_std,
        split_indices,
        train_cnns,
        train_ref27,
    )
    from monitor.sim.impacts import load_dataset

    leg = load_wheel_leg(wheel_leg)

    torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    n_stats = (STATS_COLS if strapdown else SEGMENT_STATS_COLS) if stats else 0
    readout = bool(readout and n_stats and folds >= 2)
    lam = READOUT_LAMBDA if readout_lambda is None else float(readout_lambda)
    n_rel = RELEASE_COLS if (readout and release and release_window and n_stats == STATS_COLS) else 0
    summary: dict[str, Any] = {
        "seed": seed,
        "threads": threads,
        "workers": workers,
        "batch": batch,
        "weight_decay": weight_decay,
        "augment_sensor_noise": augment,
        "folds": folds,
        "epochs_max": epochs,
        "patience": patience,
        "max_segment": max_segment,
        "n_features": feature_length(max_segment),
        "n_stats_cols": n_stats,
        "lr": lr,
        "schedule": schedule,
        "branch_dropout": branch_dropout,
        "final_refit": final_refit,
        "readout": readout,
        "readout_lambda": lam if readout else None,
        "readout_release": bool(readout and release),
        "n_release_cols": n_rel,
        "release_pitch": bool(n_rel and release_pitch),
        "nets": {},
    }
    prepared: list[dict[str, Any]] = []
    for net_name in nets:
        path = _data_file(data, _DATASET_FILES[net_name])
        if not path.is_file():
            raise OSError(f"{path}: dataset not found (run `slipmon sim impacts -o {data}`)")
        t0 = time.perf_counter()
        ds = load_dataset(path)
        if limit is not None:
            rng = np.random.default_rng(seed)
            ds = ds.subset(np.sort(rng.permutation(len(ds))[:limit]))
        fs = build_features(
            ds,
            max_segment,
            progress=progress,
            stats=stats,
            n_stats_cols=n_stats or STATS_COLS,
            release=n_rel > 0,
            pitch=n_rel > 0 and release_pitch,
        )
        t_feat = time.perf_counter() - t0
        modes = ds.mode[fs.index]
        tr, te = split_indices(list(modes), 0.2, seed)
        y = ds.targets_m()[fs.index]
        noise = (
            sensor_noise_std(
                fs.segments[tr],
                leg.force_noise_n,
                leg.torque_noise_n_m,
                leg.gyro_noise_rad_s,
                leg.accel_noise_m_s2,
                max_segment,
            )
            if augment
            else None
        )
        plan = plan_cnn(
            fs.x[tr],
            y[tr],
            folds=folds,
            epochs=epochs,
            patience=patience,
            seed=seed,
            loss=loss,
            batch=batch,
            lr=lr,
            lr_decay=schedule if schedule != "constant" else False,
            weight_decay=weight_decay,
            threads=threads,
            noise_std=noise,
            n_stats_cols=n_stats,
            branch_dropout=branch_dropout,
            final_refit=final_refit,
            modes=list(modes[tr]),
            readout=readout,
            readout_lambda=lam,
            release_stiffness_n_m=leg.leg_stiffness_x_n_m if readout and release else None,
            release_modes=("planar_foot", "locked_wheel"),
            n_release_cols=n_rel,
        )
        prepared.append(
            {
                "net": net_name,
                "path": path,
                "ds": ds,
                "fs": fs,
                "tr": tr,
                "te": te,
                "y": y,
                "t_feat": t_feat,
                "plan": plan,
            }
        )
    # the folds of both nets share one pool of workers (the cores stay busy to the end)
    t1 = time.perf_counter()
    cpu1 = _cpu_s()
    results = train_cnns([p["plan"] for p in prepared], workers=workers, progress=progress)
    t_train = time.perf_counter() - t1
    cpu_train = _cpu_s() - cpu1
    summary["cnn_train_time_s"] = t_train
    summary["cnn_train_cpu_s"] = cpu_train
    for prep, res in zip(prepared, results, strict=True):
        net_name, path, ds, fs, tr, te, y = (prep[k] for k in ("net", "path", "ds", "fs", "tr", "te", "y"))
        modes = ds.mode[fs.index]
        meta = {
            "net": net_name,
            "dataset": str(path),
            "dataset_sha256_16": _content_digest(path),
            "dataset_specs_sha256_16": _specs_digest(path),
            "n_features": int(fs.x.shape[2]) - n_stats - n_rel,
            "n_stats_cols": n_stats,
            "stats_hidden": 64,
            "hidden": 64,
            "max_segment": max_segment,
            "ft_rate_hz": ds.ft_rate_hz,
            "imu_rate_hz": ds.imu_rate_hz,
            "seed": seed,
            "best_fold": res.best_fold,
            "limit": limit,
            "loss": loss,
        }
        if res.readout is not None:
            meta["readout_modes"] = list(res.readout["modes"])
            meta["readout_release"] = "release" in res.readout
            if n_rel:
                meta["n_release_cols"] = n_rel
        kept = [(out, res.net, {**meta, "final_refit": res.refit is not None})]
        if res.refit is not None:
            meta["refit_epochs"] = res.refit["epochs"]
            kept = [
                (out, res.net, {**meta, "final_refit": True}),
                (out / "fold_best", res.fold_best_net or res.net, {**meta, "final_refit": False}),
            ]
        for where, net_obj, m in kept:
            where.mkdir(parents=True, exist_ok=True)
            save_checkpoint(
                where / f"{net_name}.safetensors",
                net_obj,
                "two_branch_cnn",
                input_scale=res.input_scale,
                input_mean=res.input_mean,
                target_mean=res.target_mean,
                target_std=res.target_std,
                meta=m,
            )
        entry: dict[str, Any] = {
            "dataset": str(path),
            "dataset_sha256_16": meta["dataset_sha256_16"],
            "dataset_specs_sha256_16": meta["dataset_specs_sha256_16"],
            "impacts": len(ds),
            "segmentation_failures": {str(k): v for k, v in fs.failed.items()},
            "test_index": [int(i) for i in fs.index[te]],
            "train_rows": int(tr.size),
            "test_rows": int(te.size),
            "limit": limit,
            "folds": res.folds,
            "best_fold": res.best_fold,
            "final_refit": res.refit,
            "readout": res.readout,
            "feature_time_s": prep["t_feat"],
            "fold_epochs_run": int(sum(f["epochs_run"] for f in res.folds)),
            "load_average_at_end": list(os.getloadavg()),
        }
        if net_name == "normal":
            wheel_tr = tr[modes[tr] == "driving_wheel"]
            if wheel_tr.size >= max(folds, 2) * 2:
                u = ref27_inputs(ds, fs.index[wheel_tr], fs.segments[wheel_tr])
                t2 = time.perf_counter()
                base = train_ref27(u, y[wheel_tr], folds=folds, seed=seed)
                entry["ref27_train_time_s"] = time.perf_counter() - t2
                entry["ref27_folds"] = base.folds
                for where in [out] + ([out / "fold_best"] if res.refit is not None else []):
                    save_checkpoint(
                        where / "ref27.safetensors",
                        base.net,
                        "ref27",
                        input_scale=base.input_scale,
                        input_mean=base.input_mean,
                        target_mean=base.target_mean,
                        target_std=base.target_std,
                        meta={"net": "ref27", "hidden": 32, "dataset": str(path), "seed": seed},
                    )
        summary["nets"][net_name] = entry
        if progress:
            refit_txt = (
                f"; shipped: refit on {res.refit['train_rows']} rows, {res.refit['epochs']} epochs"
                if res.refit is not None
                else "; shipped: the best fold"
            )
            print(
                f"{net_name}: {len(ds)} impacts, features {prep['t_feat']:.1f} s, "
                f"best fold {res.best_fold} (val loss {res.folds[res.best_fold]['val_loss']:.3g}){refit_txt}"
            )
    if progress:
        print(f"CNN training (both nets, {workers} workers): {t_train:.1f} s wall, {cpu_train:.1f} s CPU")
    (out / "training.json").write_text(json.dumps(summary, indent=1))
    if final_refit:
        (out / "fold_best" / "training.json").write_text(json.dumps({**summary, "shipped": "fold_best"}, indent=1))
    return summary


def _predict_dataset(
    model_dir: Path, net: str, ds: Any, rows: Any, pre_contact_s: float | None = None
) -> tuple[Any, Any, dict[int, str]]:
    import numpy as np

    from monitor.contact.estimator import ContactEstimator
    from monitor.contact.features import SegmentError, find_segment, segment_impact_release

    est = ContactEstimator(model_dir, net=net)
    xs, ok, failed = [], [], {}
    for i in rows:
        try:
            ft, imu = ds.ft_of(int(i)), ds.imu_of(int(i))
            if pre_contact_s is not None:  # the record as a live stream's segmenter cuts it
                cut = max(0, find_segment(ft[:, 2]).start - int(round(pre_contact_s * ds.ft_rate_hz)))
                ft, imu = ft[cut:], imu[int(round(cut * ds.imu_rate_hz / ds.ft_rate_hz)) :]
            sig, pre, rel, _ = segment_impact_release(ft, imu, ft_rate_hz=ds.ft_rate_hz, imu_rate_hz=ds.imu_rate_hz)
            x = est.features(sig, pre, rel)
        except SegmentError as e:
            failed[int(i)] = str(e)
            continue
        xs.append(x)
        ok.append(int(i))
    pred = est.predict_features(np.stack(xs)) if xs else np.zeros((0, 3))
    return np.array(ok, dtype=np.int64), pred, failed


_SPLITS = ("auto", "test", "all")


def evaluate_models(
    model_dir: Path, data: Path, pre_contact_s: float | None = None, split_rule: str = "auto"
) -> dict[str, Any]:
    """Tables III, IV, V equivalents for the datasets found under ``data``.

    ``split_rule`` for the Nm and Em sets: ``auto`` scores the training's 20 % test split when
    the data is the training data or the same impacts re-simulated (:func:`_data_match`), else
    every impact; ``test`` takes the training's test split whatever the digests say (for a
    checkpoint trained before the specs digest existed, on a dataset known to hold the same
    impacts; it must have as many impacts as the training data), ``all`` scores every impact.

    ``pre_contact_s``: cut each record to start this long before the detected contact (as
    :class:`~monitor.contact.features.StreamingSegmenter` delivers impacts, ~0.25 s) instead of
    scoring the simulator's whole record (which starts with the carriage's start-up; since the
    tare is taken next to contact, both give the same features when enough samples are left).
    """
    import numpy as np
    import torch

    if split_rule not in _SPLITS:
        raise ValueError(f"split_rule must be one of {_SPLITS}, got {split_rule!r}")
    from monitor.contact.checkpoint import load_checkpoint
    from monitor.contact.evaluation import (
        PAPER_TABLE_III,
        PAPER_TABLE_IV,
        PAPER_TABLE_V,
        TABLE_III_TARGETS,
        mean_parameters,
        score,
        table_iii_summary,
    )
    from monitor.contact.training import ref27_inputs
    from monitor.sim.impacts import load_dataset

    info_path = model_dir / "training.json"
    info = json.loads(info_path.read_text()) if info_path.is_file() else {"nets": {}}
    report: dict[str, Any] = {
        "model": str(model_dir),
        "data": str(data),
        "pre_contact_s": pre_contact_s,
        "datasets": {},
    }
    jobs = [("nm", "normal", "nm.npz"), ("em", "millet", "em.npz"), ("mixture", "normal", "mixture.npz")]
    for key, net, fname in jobs:
        path = _data_file(data, fname) if data.is_dir() else (data if data.name == fname else None)
        if path is None or not path.is_file() or not (model_dir / f"{net}.safetensors").is_file():
            continue
        ds = load_dataset(path)
        entry = info["nets"].get(net, {})
        split = "all"
        rows = np.arange(len(ds))
        match = _data_match(entry, path) if entry else "none"
        if key in ("nm", "em") and split_rule == "test":
            if not entry or entry.get("limit") is not None or entry.get("impacts") != len(ds):
                raise ValueError(
                    f"--split test: {path} has {len(ds)} impacts, the training data of {net} "
                    f"{entry.get('impacts', 'none recorded')} (or it was trained on a --limit subset)"
                )
            rows = np.array(entry["test_index"], dtype=np.int64)
            split = "test (20 %)" if match != "none" else "test (20 %, forced: the digests do not match)"
        elif key in ("nm", "em") and split_rule == "auto" and match != "none" and entry.get("limit") is None:
            rows = np.array(entry["test_index"], dtype=np.int64)
            split = "test (20 %)"
        elif key in ("nm", "em") and entry and split_rule == "auto":
            why = (
                "it was trained on a --limit subset (no test split of the whole set)"
                if match != "none"
                else "not the data it was trained on (neither its arrays' nor its impact specs' digest matches)"
            )
            log.warning("%s, net %s: %s: scoring every impact, training rows included if shared", path, net, why)
        ok, pred, failed = _predict_dataset(model_dir, net, ds, rows, pre_contact_s)
        true = ds.targets_m()[ok]
        scores = score(pred, true, ds.mode[ok])
        paper_iii = {m: v[key] for m, v in PAPER_TABLE_III.items()}
        res: dict[str, Any] = {
            "net": net,
            "split": split,
            # 'content': the training data itself; 'specs': the same impacts re-simulated (other
            # sensor bits or another truth); 'none': other data
            "data_match_training": match if key in ("nm", "em") else "none",
            "impacts": int(rows.size),
            "failed": failed,
            "scores": scores,
            "paper_table_iii": paper_iii,
            "table_iii_summary": table_iii_summary(scores, paper_iii, TABLE_III_TARGETS.get(key)),
        }
        if key == "em":
            zero = np.abs(ds.meta["slope_rad"]) < 1e-9
            res["table_iv_truth_m"] = mean_parameters(ds.targets_m()[zero], list(ds.mode[zero]))
            res["paper_table_iv_m"] = {m: dict(v) for m, v in PAPER_TABLE_IV.items()}
        if key == "nm" and (model_dir / "ref27.safetensors").is_file():
            wheel = ds.mode[ok] == "driving_wheel"
            if wheel.any():
                b = load_checkpoint(model_dir / "ref27.safetensors")
                # segments as found by the detector, for the baseline's mean force / wheel rate
                from monitor.contact.features import find_segment

                segs = np.array([(s.start, s.end) for s in (find_segment(ds.ft_of(int(i))[:, 2]) for i in ok[wheel])])
                u = ref27_inputs(ds, ok[wheel], segs)
                with torch.no_grad():
                    yb = b.net(torch.from_numpy((u - b.input_mean.numpy()) / b.input_scale.numpy()).float())
                    yb = (yb * b.target_std + b.target_mean).numpy() / 1000.0
                tw = true[wheel]
                res["table_v_dist_m"] = {
                    "cnn": {
                        k: float(np.mean(np.abs(pred[wheel][:, j] - tw[:, j]))) for j, k in enumerate("H D1 D2".split())
                    },
                    "ref27": {k: float(np.mean(np.abs(yb[:, j] - tw[:, j]))) for j, k in enumerate("H D1 D2".split())},
                    "n": int(wheel.sum()),
                    "paper": {m: dict(v) for m, v in PAPER_TABLE_V.items()},
                }
        report["datasets"][key] = res
    if not report["datasets"]:
        raise OSError(f"no dataset (nm.npz, em.npz, mixture.npz) with a matching net found in {data} / {model_dir}")
    return report


def _fmt(v: float) -> str:
    return "  n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def _print_report(rep: dict[str, Any]) -> None:
    for key, res in rep["datasets"].items():
        resim = "; the same impacts re-simulated" if res.get("data_match_training") == "specs" else ""
        print(
            f"== {key} ({res['split']}{resim}, net {res['net']}, {res['impacts']} impacts,"
            f" {len(res['failed'])} not segmented)"
        )
        print(
            f"{'mode':14s} {'n':>4s}  within 1 mm: {'H':>6s} {'D1':>6s} {'D2':>6s}   "
            f"paper: {'H':>6s} {'D1':>6s} {'D2':>6s}   Dist [mm]: {'H':>6s} {'D1':>6s} {'D2':>6s}"
        )
        for mode, s in res["scores"].items():
            pap = res["paper_table_iii"].get(mode, {})
            w, d = s["within"], s["dist_m"]
            print(
                f"{mode:14s} {s['n']:4d}               "
                f"{_fmt(w['H']):>6s} {_fmt(w['D1']):>6s} {_fmt(w['D2']):>6s}"
                f"          {_fmt(pap.get('H', math.nan)):>6s} {_fmt(pap.get('D1', math.nan)):>6s} "
                f"{_fmt(pap.get('D2', math.nan)):>6s}              {d['H'] * 1e3:6.3f} {d['D1'] * 1e3:6.3f} "
                f"{d['D2'] * 1e3:6.3f}"
            )
        sm = res.get("table_iii_summary")
        if sm:
            line = (
                f"Table III summary: mean of {sm['cells']} cells {sm['cell_mean']:.3f} "
                f"(paper {_fmt(sm['paper_cell_mean'])}), worst {sm['cell_min']:.3f} ({sm['cell_min_at']}), "
                f"pooled {sm['pooled']:.3f}"
            )
            if "target" in sm:
                below = ", ".join(sm["cells_below_target"]) or "none"
                mean_ok = "met" if sm["cell_mean_meets_target"] else "MISSED"
                line += f"; target {sm['target']:.2f}: cell mean {mean_ok}, cells below it: {below}"
            print(line)
        if "table_iv_truth_m" in res:
            print("Table IV (slope 0, ground truth means [m]; paper in brackets):")
            for mode, v in res["table_iv_truth_m"].items():
                p = res["paper_table_iv_m"][mode]
                print(
                    f"  {mode:14s} D1 {v['D1']:.4f} ({p['D1']})  D2 {v['D2']:.4f} ({p['D2']})  "
                    f"H {v['H']:.4f} ({p['H']})"
                )
        if "table_v_dist_m" in res:
            tv = res["table_v_dist_m"]
            print(f"Table V (driving wheel, n={tv['n']}, Dist [mm]; paper CNN / ref27 in brackets):")
            for m in ("cnn", "ref27"):
                p = tv["paper"][m]
                print(
                    f"  {m:6s} D1 {tv[m]['D1'] * 1e3:7.3f} ({p['D1'] * 1e3:.3f})  "
                    f"D2 {tv[m]['D2'] * 1e3:7.3f} "
                    f"({p['D2'] * 1e3:.3f})  H {tv[m]['H'] * 1e3:7.3f} ({p['H'] * 1e3:.4f})"
                )


def _folds(text: str) -> int:
    n = positive_int(text)
    if n < 2:
        raise argparse.ArgumentTypeError(f"cross-validation needs >= 2 folds, got {n}")
    return n


def _dropout(text: str) -> float:
    p = nonneg_float(text)
    if p >= 1.0:
        raise argparse.ArgumentTypeError(f"a dropout probability is in [0, 1), got {p:g}")
    return p


def _load_impact(spec: str) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
    import numpy as np

    from monitor.sim.impacts import load_dataset

    tail = spec.rsplit(":", 1)[1] if ":" in spec else ""
    path, _, index = spec.rpartition(":") if tail.lstrip("-").isdigit() else (spec, "", "")
    p = Path(path)
    if index:
        ds = load_dataset(p)
        i = int(index)
        if not 0 <= i < len(ds):
            raise ValueError(f"{p}: impact index {i} out of range (0..{len(ds) - 1})")
        truth = {
            "mode": str(ds.mode[i]),
            "terrain": str(ds.terrain[i]),
            "H_m": float(ds.meta["sinkage_m"][i]),
            "D1_m": float(ds.meta["d1_m"][i]),
            "D2_m": float(ds.meta["d2_m"][i]),
        }
        return ds.ft_of(i), ds.imu_of(i), None, None, truth
    try:
        z = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ValueError(f"{p}: cannot read impact file ({e})") from e
    with z:
        if "ft" not in z.files or "imu" not in z.files:
            raise ValueError(f"{p}: an impact file needs arrays 'ft' (n, 6) and 'imu' (m, 6)")
        return (
            z["ft"],
            z["imu"],
            z["ft_t_s"] if "ft_t_s" in z.files else None,
            z["imu_t_s"] if "imu_t_s" in z.files else None,
            {},
        )


def _cmd_train(args: argparse.Namespace) -> int:
    nets = args.nets
    train_models(
        Path(args.data),
        Path(args.output),
        epochs=args.epochs,
        patience=args.patience,
        folds=args.folds,
        seed=args.seed,
        threads=args.threads,
        workers=args.workers,
        batch=args.batch,
        weight_decay=args.weight_decay,
        augment=not args.no_augment,
        stats=not args.no_stats,
        strapdown=not args.no_strapdown,
        lr=args.lr,
        schedule=args.schedule,
        branch_dropout=args.branch_dropout,
        final_refit=args.final_refit,
        readout=args.readout,
        readout_lambda=args.readout_lambda,
        release=args.release,
        release_window=args.release_window,
        release_pitch=args.release_pitch,
        wheel_leg=args.wheel_leg,
        limit=args.limit,
        max_segment=args.max_segment,
        nets=nets,
        progress=not args.quiet,
        loss=args.loss,
    )
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(args.threads)
    rep = evaluate_models(Path(args.model), Path(args.data), args.pre_contact_s, args.split)
    if args.json:
        print(json.dumps(rep, indent=1))
    else:
        _print_report(rep)
    return 0


def _cmd_predict(args: argparse.Namespace) -> int:
    import torch

    from monitor.contact.estimator import ContactEstimator

    torch.set_num_threads(1)
    ft, imu, ft_t, imu_t, truth = _load_impact(args.impact)
    est = ContactEstimator(args.model, net=args.net)
    r = est.predict(ft, imu, ft_t, imu_t)
    if args.json:
        print(json.dumps({"estimate": r.to_dict(), "truth": truth or None}))
    else:
        if r.H_m is not None and r.D1_m is not None and r.D2_m is not None:
            print(
                f"H = {r.H_m * 1e3:.2f} mm  D1 = {r.D1_m * 1e3:.2f} mm  D2 = {r.D2_m * 1e3:.2f} mm  "
                f"[{r.level.name}] segment {r.segment}"
            )
        else:
            print(f"[{r.level.name}] {r.reason}")
        if truth:
            print(
                f"truth ({truth['mode']}, {truth['terrain']}): H = {truth['H_m'] * 1e3:.2f} mm  "
                f"D1 = {truth['D1_m'] * 1e3:.2f} mm  D2 = {truth['D2_m'] * 1e3:.2f} mm"
            )
    return 0 if r.level.usable else 1


def _cmd_oracle(args: argparse.Namespace) -> int:
    import torch

    from monitor.contact.oracle import run_oracle
    from monitor.sim.impacts import load_dataset

    torch.set_num_threads(args.threads)
    path = _data_file(Path(args.data), "nm.npz")
    if not path.is_file():
        raise OSError(f"{path}: dataset not found")
    rep = run_oracle(load_dataset(path), seed=args.seed, epochs=args.epochs, fit=not args.speed_only, fold=args.fold)
    rep["data"] = str(path)
    if args.json:
        print(json.dumps(rep, indent=1))
        return 0
    fitted = f"(MLP scored on the {rep['scored']})" if rep["inputs"] else "(strapdown speed only, all rows)"
    print(f"== {path}: {rep['impacts']} impacts, {rep['test_rows']} scored rows {fitted}")
    for mode, v in rep["strapdown_speed"].items():
        print(
            f"strapdown V-hat   {mode:14s} n={int(v['n']):4d}  sqrt(|v_r|^2-v_d^2) - V: "
            f"{v['norm_mean_mm_s']:+.2f} +- {v['norm_sd_mm_s']:.2f} mm/s, linear fit sd {v['linear_fit_sd_mm_s']:.2f} "
            f"mm/s, -v_r,x sd {v['neg_vr_x_sd_mm_s']:.2f} mm/s; s1,x - travel1 {v['s1_x_minus_travel1_mean_mm']:+.2f} "
            f"+- {v['s1_x_minus_travel1_sd_mm']:.2f} mm"
        )
    for which, sc in rep["inputs"].items():
        for mode, s in sc.items():
            w, d = s["within"], s["dist_m"]
            print(
                f"{which:17s} {mode:14s} n={s['n']:4d}  within 1 mm H {w['H']:.3f} D1 {w['D1']:.3f} "
                f"D2 {w['D2']:.3f}   Dist [mm] H {d['H'] * 1e3:.3f} D1 {d['D1'] * 1e3:.3f} D2 {d['D2'] * 1e3:.3f}"
            )
    return 0


def register(sub: Any) -> None:
    """Add ``slipmon contact ...``."""
    p = sub.add_parser("contact", help="learned wheel-leg contact model: train / evaluate / predict")
    cs = p.add_subparsers(dest="contact_command", metavar="ACTION")

    t = cs.add_parser("train", help="train the normal-terrain and millet CNNs (+ ref. [27] baseline)")
    t.add_argument("data", help="dataset directory from `slipmon sim impacts` (nm.npz, em.npz)")
    t.add_argument("-o", "--output", required=True, help="model directory to write")
    t.add_argument("--nets", nargs="+", default=["normal", "millet"], choices=["normal", "millet"])
    t.add_argument(
        "--epochs", type=positive_int, default=60,
        help="epochs per fold (the cosine schedule spans them; 40 before 2026-12-13)",
    )
    t.add_argument("--patience", type=positive_int, default=10, help="early stopping: epochs without a better val loss")
    t.add_argument("--folds", type=_folds, default=5, help="cross-validation folds (>= 2)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=positive_int, default=1, help="torch threads per training process")
    t.add_argument(
        "--workers", type=positive_int, default=2,
        help="processes training cross-validation folds in parallel (1: in-process)",
    )
    t.add_argument("--batch", type=positive_int, default=32, help="mini-batch size")
    t.add_argument("--lr", type=positive_float, default=2e-3, help="AdamW learning rate (start of the schedule)")
    t.add_argument(
        "--schedule",
        default="cosine",
        choices=["cosine", "constant"],
        help="learning-rate schedule: cosine annealing to 0 over --epochs (default) or constant",
    )
    t.add_argument(
        "--branch-dropout", type=_dropout, default=0.8, help="dropout on the two conv branches' outputs while training"
    )
    t.add_argument("--weight-decay", type=nonneg_float, default=1e-2, help="AdamW weight decay")
    t.add_argument(
        "--final-refit",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="after the CV, train one net on the whole 80 %% for the median of the folds' best epochs and "
        "ship it (the best folds' nets go to OUTPUT/fold_best); --no-final-refit ships the best fold (default: on)",
    )
    t.add_argument(
        "--no-augment",
        action="store_true",
        help="no sensor-noise augmentation (default: a fresh draw of the F/T and IMU white noise per epoch)",
    )
    t.add_argument(
        "--no-stats",
        action="store_true",
        help="the paper's input only: no segment-statistics columns and sub-pipeline (default: with them)",
    )
    t.add_argument(
        "--no-strapdown",
        action="store_true",
        help="segment statistics without the strapdown velocity block (the layout before it; default: with it)",
    )
    t.add_argument(
        "--readout",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="blend a mode-gated linear readout of the statistics into the shipped nets, per mode and parameter "
        "by weights chosen on the validation folds (default: on; --no-readout: the CNN alone)",
    )
    t.add_argument(
        "--readout-lambda", type=positive_float, default=None,
        help="the readout's ridge penalty (default: READOUT_LAMBDA, 0.1)",
    )
    t.add_argument(
        "--release",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="give the readout the release branch of the feet's stable slippage D2 (default: on; "
        "--no-release: v8's readout)",
    )
    t.add_argument(
        "--release-window",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="give the readout's D2 regressions and release gate the F/T and IMU samples around the supporting "
        "force's zero crossing (default: on, v11; --no-release-window: v10's readout)",
    )
    t.add_argument(
        "--release-pitch",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fill the release block's pitch row (the soil shear from the integrated gyro) and correct its "
        "physical D2 estimate in the feet's D2 regressions (default: on, v12; --no-release-pitch: v11's readout)",
    )
    t.add_argument("--wheel-leg", default=None, help="wheel-leg TOML whose sensor noise the augmentation uses")
    t.add_argument("--limit", type=positive_int, default=None, help="train on a random subset of this many impacts")
    t.add_argument("--max-segment", type=positive_int, default=320,
                   help="longest segment before block averaging [samples]")
    t.add_argument(
        "--loss",
        default="std",
        choices=["std", "mm"],
        help="Eq. (4) per-parameter standardised (default) or on millimetres as written",
    )
    t.add_argument("-q", "--quiet", action="store_true")
    t.set_defaults(func=_cmd_train)

    e = cs.add_parser("evaluate", help="Tables III/IV/V equivalents on a dataset directory")
    e.add_argument("model", help="model directory (e.g. monitor/data/contact)")
    e.add_argument("data", help="dataset directory or one of its .npz files")
    e.add_argument("--json", action="store_true")
    e.add_argument("--threads", type=positive_int, default=2)
    e.add_argument(
        "--pre-contact-s",
        type=positive_float,
        default=None,
        help="score each record cut to start this long before contact, as a live stream delivers it (e.g. 0.2)",
    )
    e.add_argument(
        "--split",
        choices=_SPLITS,
        default="auto",
        help="Nm/Em rows scored: auto (the training's test split when the data is the training data or the "
        "same impacts re-simulated, else all), test (the training's test split, forced), all",
    )
    e.set_defaults(func=_cmd_evaluate)

    pr = cs.add_parser("predict", help="contact parameters of one impact")
    pr.add_argument("model", help="model directory or .safetensors file")
    pr.add_argument("impact", help="impact .npz (arrays ft, imu[, ft_t_s, imu_t_s]) or DATASET.npz:INDEX")
    pr.add_argument("--net", default="normal", choices=["normal", "millet"])
    pr.add_argument("--json", action="store_true")
    pr.set_defaults(func=_cmd_predict)

    o = cs.add_parser("oracle", help="information limit: an MLP on the control variables (oracle) / segment statistics")
    o.add_argument("data", help="dataset directory (nm.npz) or an impact dataset .npz")
    o.add_argument("--seed", type=int, default=0)
    o.add_argument("--epochs", type=positive_int, default=1500)
    o.add_argument("--threads", type=positive_int, default=1)
    o.add_argument("--json", action="store_true")
    o.add_argument(
        "--fold",
        type=nonneg_int,
        default=None,
        help="score on this cross-validation fold's validation rows (0-4) instead of the test split",
    )
    o.add_argument(
        "--speed-only",
        action="store_true",
        help="only the strapdown's view of the forward speed V (no MLP fits): residuals per mode, all rows",
    )
    o.set_defaults(func=_cmd_oracle)

    def _no_sub(args: argparse.Namespace) -> int:
        p.print_help()
        return 2

    p.set_defaults(func=_no_sub)
