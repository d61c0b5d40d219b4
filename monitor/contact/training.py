"""Training of the contact CNN and the ref. [27] baseline (2024 paper, Sec. 4.5, 5.4.3).

Protocol: features for every impact; a seeded, mode-stratified 80/20 split; 5-fold
cross-validation on the 80 % (each fold trains on four fifths with early stopping on the
fifth's validation loss, AdamW with weight decay, batch 32, optional sensor-noise
augmentation; folds optionally in parallel worker processes); the fold with the lowest
validation loss is the model kept, unless a final refit is asked for (``final_refit``): then
one more network is trained on the whole 80 % for the median of the folds' best epochs
(same schedule, no validation rows, no early stopping) and that one is kept; the 20 % test
split is scored by ``slipmon contact evaluate``. Optionally (``readout``) a mode-gated linear readout
of the statistics (:mod:`monitor.contact.readout`) is fitted in closed form after the folds and
blended into the kept network per mode and parameter, by weights chosen on the folds' validation
rows. Loss: Eq. (4), the summed squared error of H, D1, D2
(computed in millimetres; same minimiser as in metres). Deterministic for a seed on one thread count.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from monitor.contact.features import (
    DEFAULT_MAX_SEGMENT,
    PITCH_ROW,
    RELEASE_COLS,
    STATS_COLS,
    SegmentError,
    feature_length,
    impact_features,
    tare_window,
)
from monitor.contact.model import Ref27Net, TwoBranchCNN
from monitor.contact.readout import (
    ALPHA_CHOICES,
    D2_PRIOR_LAMBDA,
    D2_PRIOR_LAMBDAS,
    LDA_SHRINKAGE,
    READOUT_LAMBDA,
    RELEASE_THRESHOLD_MM,
    choose_alpha,
    fit_readout,
    release_labels,
)

__all__ = [
    "FeatureSet",
    "TrainResult",
    "build_features",
    "ref27_inputs",
    "split_indices",
    "kfold_indices",
    "train_cnn",
    "train_cnns",
    "plan_cnn",
    "CnnPlan",
    "train_ref27",
    "eq4_loss",
    "sensor_noise_std",
]


@dataclass(frozen=True)
class FeatureSet:
    """Feature matrices of the impacts that could be segmented, and which ones could not."""

    x: NDArray[np.float32]  # (n_ok, 12, N)
    index: NDArray[np.int64]  # dataset index of each row
    failed: dict[int, str]  # dataset index -> reason
    segments: NDArray[np.int64]  # (n_ok, 2)


def build_features(
    ds: Any,
    max_segment: int = DEFAULT_MAX_SEGMENT,
    progress: bool = False,
    stats: bool = False,
    n_stats_cols: int = STATS_COLS,
    release: bool = False,
    pitch: bool = True,
) -> FeatureSet:
    """Segment + DWT (+ ``n_stats_cols`` columns of segment statistics if ``stats``: with or
    without the strapdown block, see :func:`~monitor.contact.features.contact_features`; with
    ``release``, then the release block, its pitch row filled with ``pitch`` (v12, the default;
    :func:`~monitor.contact.features.release_pitch`)) every impact of an
    :class:`~monitor.sim.impacts.ImpactDataset`."""
    n_feat = feature_length(max_segment) + (n_stats_cols if stats else 0) + (RELEASE_COLS if release else 0)
    rows, idx, segs = [], [], []
    failed: dict[int, str] = {}
    it: Any = range(len(ds))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="features", unit="impact")
    for i in it:
        try:
            x, seg = impact_features(
                ds.ft_of(i),
                ds.imu_of(i),
                max_segment=max_segment,
                ft_rate_hz=ds.ft_rate_hz,
                imu_rate_hz=ds.imu_rate_hz,
                stats=stats,
                n_stats_cols=n_stats_cols,
                release=release,
                pitch=pitch,
            )
        except SegmentError as e:
            failed[i] = str(e)
            continue
        rows.append(x)
        idx.append(i)
        segs.append((seg.start, seg.end))
    x_all = np.stack(rows) if rows else np.zeros((0, 12, n_feat), np.float32)
    return FeatureSet(
        x=x_all,
        index=np.array(idx, dtype=np.int64),
        failed=failed,
        segments=np.array(segs, dtype=np.int64).reshape(-1, 2),
    )


def ref27_inputs(ds: Any, rows: Sequence[int], segments: NDArray[np.int64]) -> NDArray[np.float32]:
    """The five ref. [27] inputs per impact.

    Longitudinal velocity V, slip angle (= heading), steering angle (0), mean tared F_z over
    the segment, mean wheel rate (gyro y). Shape (n, 5).
    """
    out = np.zeros((len(rows), 5), np.float32)
    for k, i in enumerate(rows):
        ft = ds.ft_of(int(i)).astype(float)
        imu = ds.imu_of(int(i)).astype(float)
        s, e = segments[k]
        lo, hi = tare_window(int(s))  # the features' tare: the samples just before contact
        tare = np.median(ft[lo:hi, 2])
        ratio = ds.imu_rate_hz / ds.ft_rate_hz
        out[k] = (
            ds.meta["speed_m_s"][i],
            ds.meta["heading_rad"][i],
            0.0,
            float(np.mean(ft[s:e, 2]) - tare),
            float(np.mean(imu[int(s * ratio) : int(e * ratio), 1])),
        )
    return out


def sensor_noise_std(
    segments: NDArray[np.int64],
    force_noise_n: Sequence[float],
    torque_noise_n_m: Sequence[float],
    gyro_noise_rad_s: float,
    accel_noise_m_s2: float,
    max_segment: int = DEFAULT_MAX_SEGMENT,
) -> NDArray[np.float64]:
    """Per-impact, per-channel white-noise level of the DWT detail coefficients, shape (n, 12).

    The sensors' white noise (1 sigma; ``configs/contact/wheel_leg.toml``) passes an
    orthogonal wavelet (db4) unchanged in level; block averaging a segment by ``q`` (longer
    than ``max_segment``) divides it by sqrt(q), and the IMU's 2-tap anti-alias mean by sqrt(2).
    """
    seg = np.asarray(segments, dtype=np.int64).reshape(-1, 2)
    q = np.maximum(1, np.ceil((seg[:, 1] - seg[:, 0]) / max_segment))
    sig = np.array(
        list(force_noise_n)
        + list(torque_noise_n_m)
        + [gyro_noise_rad_s / math.sqrt(2.0)] * 3
        + [accel_noise_m_s2 / math.sqrt(2.0)] * 3,
        dtype=float,
    )
    out: NDArray[np.float64] = sig[None, :] / np.sqrt(q)[:, None]
    return out


def split_indices(
    modes: Sequence[str], test_fraction: float = 0.2, seed: int = 0
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Mode-stratified random train/test split of row indices (seeded)."""
    rng = np.random.default_rng(seed)
    m = np.asarray(modes)
    train, test = [], []
    for mode in sorted(set(m.tolist())):
        rows = np.flatnonzero(m == mode)
        rng.shuffle(rows)
        k = int(round(test_fraction * rows.size))
        test.extend(rows[:k].tolist())
        train.extend(rows[k:].tolist())
    return np.sort(np.array(train, dtype=np.int64)), np.sort(np.array(test, dtype=np.int64))


def kfold_indices(n: int, folds: int = 5, seed: int = 0) -> list[tuple[NDArray[np.int64], NDArray[np.int64]]]:
    """``folds`` (train, validation) pairs over ``range(n)`` (seeded shuffle)."""
    if folds < 2 or n < folds:
        raise ValueError(f"need folds >= 2 and n >= folds (n={n}, folds={folds})")
    perm = np.random.default_rng(seed).permutation(n)
    parts = np.array_split(perm, folds)
    return [
        (np.sort(np.concatenate([parts[j] for j in range(folds) if j != k])), np.sort(parts[k])) for k in range(folds)
    ]


def eq4_loss(pred_mm: torch.Tensor, true_mm: torch.Tensor) -> torch.Tensor:
    """Eq. (4): ``(H - H^)^2 + sum_i (D_i - D^_i)^2``, averaged over the batch."""
    return ((pred_mm - true_mm) ** 2).sum(dim=1).mean()


@dataclass
class TrainResult:
    """The kept network, its normalisation and the cross-validation record."""

    net: torch.nn.Module
    input_scale: torch.Tensor
    input_mean: torch.Tensor
    target_mean: torch.Tensor
    target_std: torch.Tensor
    folds: list[dict[str, Any]] = field(default_factory=list)
    best_fold: int = 0
    history: list[list[float]] = field(default_factory=list)
    refit: dict[str, Any] | None = None  # the final refit's record; ``net`` is then the refit
    fold_best_net: torch.nn.Module | None = None  # the best fold's network (``net`` without a refit)
    readout: dict[str, Any] | None = None  # the readout's record (lambda, chosen alpha, validation figures)


def _fit(
    net: torch.nn.Module,
    x_tr: torch.Tensor,
    y_tr: torch.Tensor,
    x_va: torch.Tensor,
    y_va: torch.Tensor,
    t_mean: torch.Tensor,
    t_std: torch.Tensor,
    *,
    epochs: int,
    patience: int,
    lr: float,
    batch: int,
    seed: int,
    desc: str,
    progress: bool,
    weight: torch.Tensor | None = None,
    weight_decay: float = 0.0,
    noise: torch.Tensor | None = None,
    lr_decay: bool | str = False,
    noise_cols: int | None = None,
    stop_after: int | None = None,
) -> tuple[torch.nn.Module, float, int, list[float]]:
    """Train ``net``; early stopping on the validation loss, or, with no validation rows,
    ``stop_after`` epochs of the ``epochs``-long schedule and the last state kept (val = nan)."""
    no_val = x_va.shape[0] == 0
    if no_val and stop_after is None:
        raise ValueError("training without validation rows needs stop_after (the epoch count)")
    n_run = epochs if stop_after is None else min(int(stop_after), epochs)
    w = torch.ones(3) if weight is None else weight
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    sched: Any = None
    if lr_decay == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)
    elif lr_decay:
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=max(1, patience // 3))
    best, best_state, best_epoch, bad = math.inf, copy.deepcopy(net.state_dict()), 0, 0
    hist: list[float] = []
    it: Any = range(n_run)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(it, desc=desc, unit="epoch", leave=False)
        it = bar
    for ep in it:
        net.train()
        perm = torch.randperm(x_tr.shape[0], generator=gen)
        total = 0.0
        for s in range(0, perm.numel(), batch):
            b = perm[s : s + batch]
            xb = x_tr[b]
            if noise is not None:
                # physical augmentation: a fresh draw of the sensors' white noise (per impact and
                # channel, in feature units; an orthogonal DWT keeps white noise white), on the
                # detail coefficients only (the segment statistics average it away)
                nd = xb.shape[2] if noise_cols is None else noise_cols
                d = xb[:, :, :nd]
                d = d + torch.randn(d.shape, generator=gen) * noise[b][:, :, None] * (d != 0)
                xb = torch.cat([d, xb[:, :, nd:]], dim=2)
            opt.zero_grad()
            loss = eq4_loss((net(xb) * t_std + t_mean) * w, y_tr[b] * w)
            loss.backward()  # type: ignore[no-untyped-call]
            opt.step()
            total += float(loss.detach()) * b.numel()
        net.eval()
        hist.append(total / perm.numel())
        if no_val:
            if sched is not None and not isinstance(sched, torch.optim.lr_scheduler.ReduceLROnPlateau):
                sched.step()
            best, best_epoch = math.nan, ep
            if bar is not None:
                bar.set_postfix(train=f"{hist[-1]:.3g}")
            continue
        with torch.no_grad():
            val = float(eq4_loss((net(x_va) * t_std + t_mean) * w, y_va * w))
        if isinstance(sched, torch.optim.lr_scheduler.ReduceLROnPlateau):
            sched.step(val)
        elif sched is not None:
            sched.step()
        if bar is not None:
            bar.set_postfix(train=f"{hist[-1]:.3g}", val=f"{val:.3g}")
        if val < best - 1e-9:
            best, best_state, best_epoch, bad = val, copy.deepcopy(net.state_dict()), ep, 0
        else:
            bad += 1
            if bad >= patience:
                break
    if not no_val:
        net.load_state_dict(best_state)
    net.eval()
    return net, best, best_epoch, hist


@dataclass
class CnnPlan:
    """The fold jobs of one :func:`train_cnn` call, and how to turn their outputs into a result.

    ``refit(outs)``: the final-refit job given the folds' outputs (``None``: no refit);
    ``finish(outs, refit_out)``: the result from the folds' (and the refit's) outputs.
    """

    jobs: list[dict[str, Any]]
    finish: Callable[[list[Any], Any], TrainResult]
    refit: Callable[[list[Any]], dict[str, Any] | None] = lambda outs: None


def train_cnn(
    x: NDArray[np.float32],
    y_m: NDArray[np.float64],
    *,
    workers: int = 1,
    progress: bool = True,
    **kwargs: Any,
) -> TrainResult:
    """Train the two-branch CNN with k-fold CV; keyword arguments as :func:`plan_cnn`.

    ``workers`` > 1 trains the folds in that many spawned processes of ``threads`` torch
    threads each; the result is the same as with ``workers = 1`` on the same thread count.
    """
    return train_cnns([plan_cnn(x, y_m, **kwargs)], workers=workers, progress=progress)[0]


def train_cnns(plans: Sequence[CnnPlan], workers: int = 1, progress: bool = True) -> list[TrainResult]:
    """Run the folds of several plans (e.g. the normal-terrain and the millet net) in one pool.

    Longest jobs (most training rows x epochs) are submitted first, so that ``workers``
    processes stay busy; each fold is seeded, so results equal separate :func:`train_cnn` calls.
    The plans' final refits (which need every fold's best epoch) then run in a second round.
    """
    flat = [(p, j) for p, plan in enumerate(plans) for j in range(len(plan.jobs))]
    order = sorted(
        range(len(flat)),
        key=lambda k: (
            -int(plans[flat[k][0]].jobs[flat[k][1]]["x_tr"].shape[0])
            * int(plans[flat[k][0]].jobs[flat[k][1]]["epochs"])
        ),
    )
    outs = _run_jobs([plans[flat[k][0]].jobs[flat[k][1]] for k in order], workers, progress)
    per: list[list[Any]] = [[None] * len(plan.jobs) for plan in plans]
    for k, o in zip(order, outs, strict=True):
        p, j = flat[k]
        per[p][j] = o
    todo: list[tuple[int, dict[str, Any]]] = []
    for p, plan in enumerate(plans):
        job = plan.refit(per[p])
        if job is not None:
            todo.append((p, job))
    todo.sort(key=lambda pj: -int(pj[1]["x_tr"].shape[0]) * int(pj[1]["stop_after"]))
    refit_outs: list[Any] = [None] * len(plans)
    for (p, _), o in zip(todo, _run_jobs([j for _, j in todo], workers, progress), strict=True):
        refit_outs[p] = o
    return [plan.finish(per[p], refit_outs[p]) for p, plan in enumerate(plans)]


def plan_cnn(
    x: NDArray[np.float32],
    y_m: NDArray[np.float64],
    *,
    folds: int = 5,
    epochs: int = 40,
    patience: int = 6,
    lr: float = 1e-3,
    batch: int = 32,
    hidden: int = 64,
    seed: int = 0,
    loss: str = "std",
    weight_decay: float = 1e-4,
    threads: int = 1,
    noise_std: NDArray[np.float64] | None = None,
    lr_decay: bool | str = False,
    n_stats_cols: int = 0,
    stats_hidden: int = 64,
    only_folds: Sequence[int] | None = None,
    branch_dropout: float = 0.0,
    final_refit: bool = False,
    modes: Sequence[str] | None = None,
    readout: bool = False,
    readout_lambda: float = READOUT_LAMBDA,
    release_stiffness_n_m: float | None = None,
    release_modes: Sequence[str] = (),
    n_release_cols: int = 0,
    release_pitch: bool | None = None,
    prior_lambda: float | None = None,
) -> CnnPlan:
    """The k-fold jobs training the two-branch CNN on ``x`` (n, 12, N) -> ``y_m`` (n, 3) [m].

    ``loss``: ``"mm"`` is Eq. (4) on millimetres as written; ``"std"`` (default) is Eq. (4)
    with each parameter divided by its training-set standard deviation, so that the
    metre-scale slippage of a slipping wheel does not drown the millimetre-scale sinkage.

    ``weight_decay``: AdamW's decoupled weight decay. ``lr_decay``: ``True`` halves the
    learning rate when the validation loss has not improved for ``patience // 3`` epochs;
    ``"cosine"`` anneals it to 0 over ``epochs`` (cosine schedule). ``noise_std``
    (n, 12), optional: each training row gets a fresh draw of white noise of this standard
    deviation per channel at every epoch (feature units before scaling; see
    :func:`sensor_noise_std`), on its non-padded coefficients.

    ``n_stats_cols``: the last columns of ``x`` that are segment statistics
    (:func:`~monitor.contact.features.segment_stats`), fed to the network's statistics
    sub-pipeline (standardised on the training rows); 0: the paper's network.
    ``only_folds``: train only these folds (quick A/B comparisons on a fold).
    ``modes`` (n,), optional: each row's motion mode; each fold's record then also holds the
    validation fraction within 1 mm per mode (``val_within_1mm_by_mode``).

    ``final_refit``: after the folds, train one more network on all rows of ``x`` for
    ``median(best epoch) + 1`` epochs of the same ``epochs``-long schedule (the epoch count
    the folds' early stopping chose; no validation rows, so no early stopping) and keep it
    as :attr:`TrainResult.net`; the best fold's network stays in ``fold_best_net``.
    Normalisation (input scale, statistics, targets) is from all rows either way.

    ``readout`` (needs ``modes`` and ``n_stats_cols`` > 0, and all folds): after the folds,
    the mode-gated linear readout (:func:`~monitor.contact.readout.fit_readout`, ridge penalty
    ``readout_lambda``) is fitted on each fold's training rows and blended with that fold's
    network on its validation rows for each weight of
    :data:`~monitor.contact.readout.ALPHA_CHOICES`; the weight per mode and parameter with the
    best mean validation fraction within 1 mm (:func:`~monitor.contact.readout.choose_alpha`) is
    kept, and the kept networks get the readout fitted on their own training rows (the refit:
    all rows). The record is :attr:`TrainResult.readout`.

    ``release_stiffness_n_m`` (with ``readout``): the leg's horizontal stiffness k_x [N/m]; the
    readout then gets the release branch for the modes in ``release_modes`` (the feet),
    labelled by :func:`~monitor.contact.readout.release_labels` from the true D2 and the
    statistics' tared F_x at the detected peak (channel 0, column 4 of the statistics).

    ``n_release_cols`` (v11): the last columns of ``x`` after the statistics are the release
    block (:func:`~monitor.contact.features.release_window`): the networks ignore them (so
    their weights are those without the block), the readout takes them, standardised on all
    rows, in its D2 regressions and release gate only (``n_d2_only`` of
    :func:`~monitor.contact.readout.fit_readout`).

    ``release_pitch`` (v12; default: whenever the release block's pitch row is filled, i.e.
    with :func:`build_features`' ``pitch``): the readout's D2 regressions of the
    ``release_modes`` correct the physical estimate of that row
    (:func:`~monitor.contact.features.release_pitch`: k_x D2 [N], divided by
    ``release_stiffness_n_m``), with penalty ``prior_lambda`` (None, the default: the one of
    :data:`~monitor.contact.readout.D2_PRIOR_LAMBDAS` with the best mean validation fraction of
    those modes' D2 within 1 mm over the folds, ties to the lower mean error), instead of the
    release branch (``d2_prior`` of :func:`~monitor.contact.readout.fit_readout`).
    """
    if loss not in ("std", "mm"):
        raise ValueError(f"loss must be 'std' or 'mm', got {loss!r}")
    if x.ndim != 3 or x.shape[1] != 12 or y_m.shape != (x.shape[0], 3):
        raise ValueError(f"x must be (n, 12, N) and y (n, 3); got {x.shape}, {y_m.shape}")
    torch.manual_seed(seed)
    n_det = x.shape[2] - n_stats_cols - n_release_cols
    if not 0 <= n_stats_cols < x.shape[2]:
        raise ValueError(f"n_stats_cols must be in [0, {x.shape[2]}), got {n_stats_cols}")
    if n_release_cols < 0 or (n_release_cols and not n_stats_cols) or n_det < 1:
        raise ValueError(f"n_release_cols must be >= 0 (and needs n_stats_cols > 0), got {n_release_cols}")
    scale = np.sqrt(np.mean(x[:, :, :n_det].astype(np.float64) ** 2, axis=(0, 2))) + 1e-9
    xt = torch.from_numpy((x / scale[None, :, None]).astype(np.float32))
    s_flat = xt[:, :, n_det : n_det + n_stats_cols].reshape(x.shape[0], -1)
    r_flat = xt[:, :, n_det + n_stats_cols :].reshape(x.shape[0], -1)
    r_mean = r_flat.mean(0) if n_release_cols else torch.zeros(0)
    r_std = r_flat.std(0) if n_release_cols and x.shape[0] > 1 else torch.ones_like(r_mean)
    s_mean = s_flat.mean(0) if n_stats_cols else torch.zeros(0)
    s_std = s_flat.std(0) if n_stats_cols and x.shape[0] > 1 else torch.ones_like(s_mean)
    y_mm = torch.from_numpy((y_m * 1000.0).astype(np.float32))
    t_mean, t_std = y_mm.mean(0), y_mm.std(0).clamp_min(1e-3)
    weight = 1.0 / t_std if loss == "std" else torch.ones(3)
    splits = kfold_indices(x.shape[0], folds, seed) if folds >= 2 else [(np.arange(x.shape[0]), np.arange(x.shape[0]))]
    if modes is not None and len(modes) != x.shape[0]:
        raise ValueError(f"modes: expected {x.shape[0]} entries, got {len(modes)}")
    mode_arr = None if modes is None else np.asarray(modes)
    if readout and (mode_arr is None or not n_stats_cols or only_folds is not None or folds < 2):
        raise ValueError("readout needs modes, n_stats_cols > 0, folds >= 2 and all folds")
    rel = None
    if readout and release_stiffness_n_m is not None:
        rel = release_labels(y_m[:, 2] * 1e3, x[:, 0, n_det + 4].astype(np.float64), float(release_stiffness_n_m))
    rel_modes = tuple(str(m) for m in release_modes)
    pitch_filled = bool(n_release_cols) and bool(np.any(x[:, PITCH_ROW, n_det + n_stats_cols :]))
    use_pitch = pitch_filled if release_pitch is None else bool(release_pitch)
    if use_pitch and not (pitch_filled and rel is not None and rel_modes):
        raise ValueError(
            "release_pitch needs the release block's pitch row (build_features(pitch=True)), the readout, "
            "release_stiffness_n_m and release_modes"
        )
    d2_prior = None
    if use_pitch and release_stiffness_n_m is not None:
        # z column of the pitch row's first entry (k_x D2 [N]) and its map to D2 [mm]
        col = 12 * n_stats_cols + PITCH_ROW * n_release_cols
        rs_c = float(r_std[PITCH_ROW * n_release_cols].clamp_min(1e-6))
        rm_c = float(r_mean[PITCH_ROW * n_release_cols])
        k_mm = float(scale[PITCH_ROW]) * 1000.0 / float(release_stiffness_n_m)
        d2_prior = (col, rs_c * k_mm, rm_c * k_mm)
    common = {
        "n_features": int(n_det),
        "n_stats_cols": int(n_stats_cols),
        "stats_hidden": int(stats_hidden),
        "branch_dropout": float(branch_dropout),
        "stats_mean": s_mean,
        "stats_std": s_std,
        "n_release_cols": int(n_release_cols),
        "release_pitch": use_pitch,
        "d2_prior": d2_prior,
        "prior_lambda": None if prior_lambda is None else float(prior_lambda),
        "release_mean": r_mean,
        "release_std": r_std,
        "hidden": hidden,
        "t_mean": t_mean,
        "t_std": t_std,
        "weight": weight,
        "epochs": epochs,
        "patience": patience,
        "lr": lr,
        "batch": batch,
        "weight_decay": weight_decay,
        "threads": threads,
        "lr_decay": lr_decay,
    }
    noise = None
    if noise_std is not None:
        if noise_std.shape != (x.shape[0], 12):
            raise ValueError(f"noise_std must be (n, 12) like x's rows, got {noise_std.shape}")
        noise = torch.from_numpy((noise_std / scale[None, :]).astype(np.float32))
    jobs = [
        dict(
            common,
            x_tr=xt[tr],
            y_tr=y_mm[tr],
            x_va=xt[va],
            y_va=y_mm[va],
            seed=seed * 100 + k,
            fold=k,
            n_folds=len(splits),
            noise=None if noise is None else noise[tr],
        )
        for k, (tr, va) in enumerate(splits)
        if only_folds is None or k in only_folds
    ]
    if not jobs:
        raise ValueError(f"only_folds {only_folds} selects none of the {len(splits)} folds")

    n_folds = len(splits)

    def refit(outs: list[Any]) -> dict[str, Any] | None:
        if not final_refit:
            return None
        n_ep = int(round(float(np.median([o[2] for o in outs])))) + 1
        return dict(
            common,
            x_tr=xt,
            y_tr=y_mm,
            x_va=xt[:0],
            y_va=y_mm[:0],
            seed=seed * 100 + n_folds,
            fold=n_folds,
            n_folds=n_folds,
            noise=noise,
            stop_after=n_ep,
            desc="final refit",
        )

    def finish(outs: list[Any], refit_out: Any = None) -> TrainResult:
        fold_ids = [k for k in range(len(splits)) if only_folds is None or k in only_folds]  # the jobs' folds
        val_modes = None if mode_arr is None else [mode_arr[splits[k][1]] for k in fold_ids]
        res = _finish_cnn(jobs, outs, common, scale, loss, val_modes)
        res.fold_best_net = res.net
        alpha = None
        if readout and mode_arr is not None:
            prior_record = None
            if common.get("d2_prior") is not None and common.get("prior_lambda") is None:
                common["prior_lambda"], prior_record = _choose_prior_lambda(
                    splits, xt, y_mm, mode_arr, common, readout_lambda, rel_modes
                )
            alpha, res.readout = _choose_readout(
                splits, outs, xt, y_mm, mode_arr, common, readout_lambda, rel, rel_modes
            )
            if prior_record is not None and "d2_prior" in res.readout:
                res.readout["d2_prior"]["lambda_choice"] = prior_record
            tr_best = splits[res.best_fold][0]
            res.fold_best_net = res.net = _with_readout(
                res.net,
                xt[tr_best],
                y_mm[tr_best],
                mode_arr[tr_best],
                common,
                readout_lambda,
                alpha,
                res.readout["modes"],
                None if rel is None else rel[tr_best],
                rel_modes,
            )
        if refit_out is not None:
            job = refit(outs)
            if job is None:
                raise RuntimeError("a refit output without a refit job")
            state, _val, ep, hist, _err = refit_out
            net = _make_cnn(common)
            net.load_state_dict(state)
            net.eval()
            res.net = net
            if alpha is not None and mode_arr is not None and res.readout is not None:
                res.net = _with_readout(
                    net, xt, y_mm, mode_arr, common, readout_lambda, alpha, res.readout["modes"], rel, rel_modes
                )
            res.refit = {
                "epochs": int(job["stop_after"]),
                "schedule_epochs": int(job["epochs"]),
                "epochs_run": len(hist),
                "last_epoch": int(ep),
                "train_rows": int(job["x_tr"].shape[0]),
                "seed": int(job["seed"]),
                "train_loss_last": float(hist[-1]) if hist else math.nan,
            }
        return res

    return CnnPlan(jobs=jobs, finish=finish, refit=refit)


def _stats_z(xt: torch.Tensor, common: dict[str, Any]) -> NDArray[np.float64]:
    """The standardised statistics (n, 12 K) of scaled rows, as the network's statistics branch
    computes them (then the standardised release block, if any: the readout's input)."""
    n_det = int(common["n_features"])
    k = int(common["n_stats_cols"])
    s = xt[:, :, n_det : n_det + k].reshape(xt.shape[0], -1).double()
    mean = common["stats_mean"].double()
    std = common["stats_std"].double().clamp_min(1e-6).clamp_min(1e-9)
    z: NDArray[np.float64] = ((s - mean) / std).numpy()
    if int(common.get("n_release_cols", 0)):
        r = xt[:, :, n_det + k :].reshape(xt.shape[0], -1).double()
        rm = common["release_mean"].double()
        rs = common["release_std"].double().clamp_min(1e-6).clamp_min(1e-9)
        z = np.concatenate([z, ((r - rm) / rs).numpy()], axis=1)
    return z


def _readout_predict(fit: Any, z: NDArray[np.float64], y_cnn: NDArray[np.float64], alpha: Any) -> NDArray[np.float64]:
    """The readout's blend (numpy float64; the same formula as ModeReadout.forward)."""
    logits = z @ fit.lda_w.T + fit.lda_b
    p = np.exp(logits - logits.max(axis=1, keepdims=True))
    p /= p.sum(axis=1, keepdims=True)
    ridge = fit.regressions(z)
    w = p[:, :, None] * np.asarray(alpha, dtype=float)[None]
    out: NDArray[np.float64] = y_cnn + (w * (ridge - y_cnn[:, None, :])).sum(axis=1)
    return out


def _choose_prior_lambda(
    splits: list[tuple[NDArray[np.int64], NDArray[np.int64]]],
    xt: torch.Tensor,
    y_mm: torch.Tensor,
    mode_arr: NDArray[Any],
    common: dict[str, Any],
    lam: float,
    prior_modes: Sequence[str],
) -> tuple[float, dict[str, Any]]:
    """The penalty of the D2 prior's correction (one of ``D2_PRIOR_LAMBDAS``): the best mean
    validation fraction within 1 mm of the ``prior_modes``' D2 over the folds (the readout alone,
    alpha = 1), ties to the lower mean error; and the record of every choice."""
    names = tuple(sorted(set(mode_arr.tolist())))
    z_all = _stats_z(xt, common)
    y_all = y_mm.double().numpy()
    within = np.zeros((len(D2_PRIOR_LAMBDAS), len(splits), len(prior_modes)))
    mae = np.zeros_like(within)
    for il, lp in enumerate(D2_PRIOR_LAMBDAS):
        for k, (tr, va) in enumerate(splits):
            fit = fit_readout(
                z_all[tr],
                y_all[tr],
                mode_arr[tr],
                lam=lam,
                shrinkage=LDA_SHRINKAGE,
                mode_names=names,
                release_modes=prior_modes,
                n_d2_only=12 * int(common.get("n_release_cols", 0)),
                d2_prior=common["d2_prior"],
                prior_lambda=lp,
            )
            err = np.abs(_readout_predict(fit, z_all[va], y_all[va], np.ones((len(names), 3))) - y_all[va])[:, 2]
            for im, m in enumerate(prior_modes):
                rows = mode_arr[va] == m
                within[il, k, im] = np.mean(err[rows] <= 1.0) if rows.any() else np.nan
                mae[il, k, im] = err[rows].mean() if rows.any() else np.nan
    def mean(a: NDArray[np.float64], axis: Any) -> NDArray[np.float64]:  # NaN (a mode without rows) ignored
        ok = np.isfinite(a)
        out: NDArray[np.float64] = np.where(ok, a, 0.0).sum(axis=axis) / np.maximum(ok.sum(axis=axis), 1)
        return out

    w_mean, e_mean = mean(within, (1, 2)), mean(mae, (1, 2))
    best = max(range(len(D2_PRIOR_LAMBDAS)), key=lambda i: (round(float(w_mean[i]), 9), -float(e_mean[i])))
    record = {
        "lambdas": list(D2_PRIOR_LAMBDAS),
        "val_d2_within_1mm": {m: mean(within[:, :, im], 1).tolist() for im, m in enumerate(prior_modes)},
        "val_d2_mae_mm": {m: mean(mae[:, :, im], 1).tolist() for im, m in enumerate(prior_modes)},
        "chosen": float(D2_PRIOR_LAMBDAS[best]),
    }
    return float(D2_PRIOR_LAMBDAS[best]), record


def _choose_readout(
    splits: list[tuple[NDArray[np.int64], NDArray[np.int64]]],
    outs: list[Any],
    xt: torch.Tensor,
    y_mm: torch.Tensor,
    mode_arr: NDArray[Any],
    common: dict[str, Any],
    lam: float,
    release: NDArray[np.bool_] | None = None,
    release_modes: Sequence[str] = (),
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Blend weights per mode and parameter from the folds' validation rows, and their record."""
    names = tuple(sorted(set(mode_arr.tolist())))
    z_all = _stats_z(xt, common)
    y_all = y_mm.double().numpy()
    n_a, n_m = len(ALPHA_CHOICES), len(names)
    within = np.zeros((len(splits), n_a, n_m, 3))
    mae = np.zeros_like(within)
    gate = []
    rel_acc: dict[str, list[float]] = {m: [] for m in names}
    for k, ((tr, va), out) in enumerate(zip(splits, outs, strict=True)):
        fit = fit_readout(
            z_all[tr],
            y_all[tr],
            mode_arr[tr],
            lam=lam,
            shrinkage=LDA_SHRINKAGE,
            mode_names=names,
            release=None if release is None else release[tr],
            release_modes=release_modes,
            n_d2_only=12 * int(common.get("n_release_cols", 0)),
            d2_prior=common.get("d2_prior"),
            prior_lambda=float(common.get("prior_lambda") or D2_PRIOR_LAMBDA),
        )
        if release is not None and fit.gate_w is not None and fit.gate_b is not None:
            g = z_all[va] @ fit.gate_w.T + fit.gate_b
            for im, m in enumerate(names):
                rows = mode_arr[va] == m
                if rows.any() and m in release_modes and common.get("d2_prior") is None:
                    rel_acc[m].append(float(np.mean((g[rows, im] > 0.0) == release[va][rows])))
        y_cnn = y_all[va] + np.asarray(out[4], dtype=np.float64)  # the fold's signed residuals
        logits = z_all[va] @ fit.lda_w.T + fit.lda_b
        gate.append(float(np.mean(np.asarray(names)[np.argmax(logits, axis=1)] == mode_arr[va])))
        for ia, a in enumerate(ALPHA_CHOICES):
            err = np.abs(_readout_predict(fit, z_all[va], y_cnn, np.full((n_m, 3), a)) - y_all[va])
            for im, m in enumerate(names):
                rows = mode_arr[va] == m
                within[k, ia, im] = np.mean(err[rows] <= 1.0, axis=0) if rows.any() else np.nan
                mae[k, ia, im] = err[rows].mean(axis=0) if rows.any() else np.nan
    w_mean, e_mean = np.nanmean(within, axis=0), np.nanmean(mae, axis=0)
    alpha = choose_alpha(w_mean, e_mean)
    chosen = np.array([[w_mean[ALPHA_CHOICES.index(float(alpha[m, j])), m, j] for j in range(3)] for m in range(n_m)])
    record = {
        "modes": list(names),
        "lambda": float(lam),
        "lda_shrinkage": float(LDA_SHRINKAGE),
        "alpha_choices": list(ALPHA_CHOICES),
        "alpha": {m: alpha[i].tolist() for i, m in enumerate(names)},
        "val_within_1mm_by_alpha": {
            str(a): {m: w_mean[ia, i].tolist() for i, m in enumerate(names)} for ia, a in enumerate(ALPHA_CHOICES)
        },
        "val_mae_mm_by_alpha": {
            str(a): {m: e_mean[ia, i].tolist() for i, m in enumerate(names)} for ia, a in enumerate(ALPHA_CHOICES)
        },
        "val_within_1mm_chosen": {m: chosen[i].tolist() for i, m in enumerate(names)},
        "val_gate_accuracy": gate,
    }
    if release is not None:
        record["release"] = {
            "modes": [m for m in names if m in release_modes],
            "threshold_mm": RELEASE_THRESHOLD_MM,
            "train_rows_by_mode": {m: int(np.sum(release[mode_arr == m])) for m in names if m in release_modes},
            "val_gate_accuracy_by_mode": {m: v for m, v in rel_acc.items() if v},
        }
    if common.get("d2_prior") is not None:
        record["d2_prior"] = {
            "modes": [m for m in names if m in release_modes],
            "source": "features.release_pitch (release block row PITCH_ROW, column 0: k_x D2 [N])",
            "column": int(common["d2_prior"][0]),
            "lambda": float(common.get("prior_lambda") or D2_PRIOR_LAMBDA),
        }
    return alpha, record


def _with_readout(
    net: torch.nn.Module,
    xt: torch.Tensor,
    y_mm: torch.Tensor,
    modes: NDArray[Any],
    common: dict[str, Any],
    lam: float,
    alpha: NDArray[np.float64],
    names: Sequence[str],
    release: NDArray[np.bool_] | None = None,
    release_modes: Sequence[str] = (),
) -> TwoBranchCNN:
    """A copy of ``net`` with the readout fitted on these (training) rows and the blend weights."""
    fit = fit_readout(
        _stats_z(xt, common),
        y_mm.double().numpy(),
        modes,
        lam=lam,
        shrinkage=LDA_SHRINKAGE,
        mode_names=names,
        release=release,
        release_modes=release_modes,
        n_d2_only=12 * int(common.get("n_release_cols", 0)),
        d2_prior=common.get("d2_prior"),
        prior_lambda=float(common.get("prior_lambda") or D2_PRIOR_LAMBDA),
    )
    out = _make_cnn(common, readout_modes=len(names), readout_release=release is not None)
    out.load_state_dict(net.state_dict(), strict=False)
    if out.readout is None:  # pragma: no cover - readout_modes > 0 builds it
        raise RuntimeError("no readout module")
    out.readout.set_fit(fit, alpha, common["t_mean"], common["t_std"])
    out.eval()
    return out


def _finish_cnn(
    jobs: list[dict[str, Any]],
    outs: list[Any],
    common: dict[str, Any],
    scale: NDArray[np.float64],
    loss: str,
    val_modes: Sequence[NDArray[Any]] | None = None,
) -> TrainResult:
    t_mean, t_std = common["t_mean"], common["t_std"]
    res: TrainResult | None = None
    best_val = math.inf
    records: list[dict[str, Any]] = []
    history: list[list[float]] = []
    for i_job, (job, (state, val, ep, hist, err)) in enumerate(zip(jobs, outs, strict=True)):
        k = int(job["fold"])
        rec: dict[str, Any] = {
            "fold": k,
            "val_loss": val,
            "loss": loss,
            "best_epoch": ep,
            "epochs_run": len(hist),
            "val_within_1mm": [float(np.mean(np.abs(err[:, j]) <= 1.0)) for j in range(3)],
        }
        if val_modes is not None:
            vm = val_modes[i_job]
            rec["val_within_1mm_by_mode"] = {
                str(m): [float(np.mean(np.abs(err[vm == m, j]) <= 1.0)) for j in range(3)]
                for m in sorted(set(vm.tolist()))
            }
            rec["val_rows_by_mode"] = {str(m): int(np.sum(vm == m)) for m in sorted(set(vm.tolist()))}
        records.append(rec)
        history.append(hist)
        if val < best_val:
            best_val = val
            net = _make_cnn(common)
            net.load_state_dict(state)
            net.eval()
            res = TrainResult(
                net=net,
                input_scale=torch.from_numpy(scale.astype(np.float32)),
                input_mean=torch.zeros(12),
                target_mean=t_mean,
                target_std=t_std,
                best_fold=k,
            )
    if res is None:
        raise RuntimeError("training produced no model")
    res.folds, res.history = records, history
    return res


def _make_cnn(job: dict[str, Any], readout_modes: int = 0, readout_release: bool = False) -> TwoBranchCNN:
    net = TwoBranchCNN(
        int(job["n_features"]),
        hidden=int(job["hidden"]),
        n_stats_cols=int(job.get("n_stats_cols", 0)),
        stats_hidden=int(job.get("stats_hidden", 64)),
        branch_dropout=float(job.get("branch_dropout", 0.0)),
        readout_modes=readout_modes,
        readout_release=readout_release,
        n_release_cols=int(job.get("n_release_cols", 0)),
        release_pitch=bool(job.get("release_pitch", False)),
    )
    if net.n_stats_cols:
        net.set_stats_normalisation(job["stats_mean"], job["stats_std"])
    if net.n_release_cols:
        net.set_release_normalisation(job["release_mean"], job["release_std"])
    return net


def _cnn_fold(
    job: dict[str, Any], progress: bool = False
) -> tuple[dict[str, torch.Tensor], float, int, list[float], Any]:
    """Train one cross-validation fold (a top-level function, so that worker processes can run it).

    Returns the best state, its validation loss, epoch, the loss history and the signed
    validation residuals (prediction - truth, mm; (0, 3) without validation rows).
    """
    torch.set_num_threads(int(job["threads"]))
    torch.manual_seed(int(job["seed"]))
    net: torch.nn.Module = _make_cnn(job)
    net, val, ep, hist = _fit(
        net,
        job["x_tr"],
        job["y_tr"],
        job["x_va"],
        job["y_va"],
        job["t_mean"],
        job["t_std"],
        epochs=int(job["epochs"]),
        patience=int(job["patience"]),
        lr=float(job["lr"]),
        batch=int(job["batch"]),
        seed=int(job["seed"]),
        desc=str(job.get("desc", f"fold {job['fold'] + 1}/{job['n_folds']}")),
        progress=progress,
        weight=job["weight"],
        weight_decay=float(job["weight_decay"]),
        noise=job.get("noise"),
        lr_decay=job.get("lr_decay", False),
        noise_cols=int(job["n_features"]),
        stop_after=job.get("stop_after"),
    )
    if job["x_va"].shape[0] == 0:
        return net.state_dict(), val, ep, hist, np.zeros((0, 3), np.float32)
    with torch.no_grad():
        err = (net(job["x_va"]) * job["t_std"] + job["t_mean"] - job["y_va"]).numpy()
    return net.state_dict(), val, ep, hist, err


def _run_jobs(jobs: list[dict[str, Any]], workers: int, progress: bool) -> list[Any]:
    """Run the folds in this process (``workers <= 1``) or in ``workers`` spawned processes.

    Each fold is seeded and runs on ``threads`` torch threads, so the result does not depend
    on ``workers``.
    """
    if workers <= 1 or len(jobs) <= 1:
        return [_cnn_fold(j, progress) for j in jobs]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    out: list[Any] = [None] * len(jobs)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc=f"folds ({workers} processes)", unit="fold")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=mp.get_context("spawn")) as ex:
        futs = {ex.submit(_cnn_fold, j): k for k, j in enumerate(jobs)}
        from concurrent.futures import as_completed

        for f in as_completed(futs):
            out[futs[f]] = f.result()
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    return out


def train_ref27(
    u: NDArray[np.float32],
    y_m: NDArray[np.float64],
    *,
    folds: int = 5,
    epochs: int = 300,
    patience: int = 25,
    lr: float = 3e-3,
    batch: int = 32,
    hidden: int = 32,
    seed: int = 0,
    progress: bool = False,
) -> TrainResult:
    """Train the ref. [27] baseline on its five inputs ``u`` (n, 5) with the same protocol."""
    mean = u.mean(0)
    std = u.std(0) + 1e-6
    ut = torch.from_numpy(((u - mean) / std).astype(np.float32))
    y_mm = torch.from_numpy((y_m * 1000.0).astype(np.float32))
    t_mean, t_std = y_mm.mean(0), y_mm.std(0).clamp_min(1e-3)
    res: TrainResult | None = None
    best_val = math.inf
    records = []
    for k, (tr, va) in enumerate(kfold_indices(u.shape[0], folds, seed)):
        torch.manual_seed(seed * 100 + k)
        net: torch.nn.Module = Ref27Net(hidden)
        net, val, ep, hist = _fit(
            net,
            ut[tr],
            y_mm[tr],
            ut[va],
            y_mm[va],
            t_mean,
            t_std,
            epochs=epochs,
            patience=patience,
            lr=lr,
            batch=batch,
            seed=seed * 100 + k,
            desc=f"ref27 fold {k + 1}",
            progress=progress,
        )
        records.append({"fold": k, "val_loss": val, "best_epoch": ep})
        if val < best_val:
            best_val = val
            res = TrainResult(
                net=net,
                input_scale=torch.from_numpy(std.astype(np.float32)),
                input_mean=torch.from_numpy(mean.astype(np.float32)),
                target_mean=t_mean,
                target_std=t_std,
                best_fold=k,
            )
    if res is None:
        raise RuntimeError("training produced no model")
    res.folds = records
    return res
