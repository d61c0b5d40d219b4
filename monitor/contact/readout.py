"""Mode-gated linear readout of the segment statistics (our extension, docs/contact.md).

The statistics sub-pipeline's input (the 12 x 10 segment statistics and strapdown block,
standardised) carries the feet's transitional slippage almost linearly (D1 = minus the sole's
travel to state 2, which the strapdown integrates), and the sinkage and the driving wheel's
slippages nearly so, but with a different relation per motion mode. A ridge regression per
mode fits those relations in closed form far more precisely than the network's gradient
training does (docs/accuracy.md: validation folds). The estimator has no mode flag, so the
mode is recognised from the same statistics by linear discriminant analysis (LDA: a pooled,
shrunk within-class covariance), and the readout's output is blended with the CNN's per mode
and parameter by weights ``alpha`` chosen on the validation folds:

    y = y_cnn + sum_m P(m | z) * alpha[m] * (ridge_m(z) - y_cnn)

with z the standardised statistics and P(m | z) the LDA posterior. Everything is fitted on
the training rows only, without randomness (:func:`fit_readout`).

**Release branch (v9, the feet's stable slippage).** A foot's D2 is, by the leg's compliance,
the release of the sole from its held position: D2 = (F_x(state 2) - F_x(state 3)) / (k_x cos
alpha) with F_x the world-horizontal soil force and k_x the leg's horizontal stiffness (exact in
the simulator, docs/accuracy.md). Where state 3 is the loss of contact, F_x(state 3) = 0 and D2
is the force at the peak over k_x; on an uphill grade with a cohesive soil the world-vertical
soil force can reach zero a fraction of a millisecond *before* the contact is lost, while the
cohesion still holds the sole a few millimetres short of its released position, and the
ground truth's state 3 falls there or not depending on where its 800 Hz samples fall. The
remainder B = D2 - F_x(peak) / k_x is therefore bimodal (0, or ~1.4-4.5 mm); a least-squares
fit predicts the mean and misses both. With ``release`` labels (:func:`release_labels`: B >
``RELEASE_THRESHOLD_MM``) a mode of ``release_modes`` gets a logistic gate on z (ridge-penalised
Newton iterations, :func:`fit_logistic`) and one D2 ridge per branch; its D2 is the ridge of the
more probable branch (the mode of the conditional distribution, which is what "within 1 mm"
rewards).

**Release window (v11).** The readout's input can end with the standardised release block
(:func:`~monitor.contact.features.release_window`: the F/T and IMU samples around the
supporting force's zero crossing, which tell how much force the cohesion still holds there);
``fit_readout(..., n_d2_only=...)`` lets those columns into the D2 regressions and the release
gate only (zero weights in the LDA and the H, D1 regressions), so the module's formula is
unchanged.

**Physical D2 prior (v12).** The release block's pitch row
(:func:`~monitor.contact.features.release_pitch`: the soil shear read from the integrated gyro
through the leg's pitch compliance, exact at every 2.5 ms IMU boundary) gives k_x D2 in closed
form. ``fit_readout(..., d2_prior=(col, slope, intercept))`` makes the D2 regression of each mode
in ``release_modes`` a correction to that estimate, prior = slope z[:, col] + intercept (target
units): the ridge (penalty ``prior_lambda``, ``D2_PRIOR_LAMBDA`` by default) is fitted on
y_D2 - prior and the prior is added back into its weights (so the module's formula is the same
linear one), and those modes get no release branch (the prior already tells the release case).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

__all__ = [
    "READOUT_LAMBDA",
    "LDA_SHRINKAGE",
    "ALPHA_CHOICES",
    "ReadoutFit",
    "ModeReadout",
    "fit_readout",
    "fit_logistic",
    "release_labels",
    "choose_alpha",
    "RELEASE_THRESHOLD_MM",
    "RELEASE_GATE_LAMBDA",
    "RELEASE_MIN_ROWS",
    "D2_PRIOR_LAMBDA",
    "D2_PRIOR_LAMBDAS",
]

READOUT_LAMBDA = 0.1  # ridge penalty on per-mode standardised inputs (chosen on validation folds)
LDA_SHRINKAGE = 1e-3  # covariance shrinkage toward a scaled identity (LDA)
ALPHA_CHOICES: tuple[float, ...] = (0.0, 0.5, 1.0)  # the readout's blend weights tried per mode and parameter
RELEASE_THRESHOLD_MM = 0.5  # release label: D2 - F_x(peak) / k_x above this (half the 1 mm tolerance)
RELEASE_GATE_LAMBDA = 1.0  # ridge penalty of the release gate's logistic regression (standardised inputs)
RELEASE_MIN_ROWS = 10  # a mode gets the release branch only with this many training rows in each branch
D2_PRIOR_LAMBDA = 1000.0  # default ridge penalty of the correction to the physical D2 prior
D2_PRIOR_LAMBDAS: tuple[float, ...] = (0.1, 1.0, 10.0, 100.0, 1000.0)  # the penalties tried on the validation folds
_GATE_OFF = -50.0  # the gate's bias where a mode has no release branch (branch 0 always)


@dataclass(frozen=True)
class ReadoutFit:
    """A fitted readout: arrays for :class:`ModeReadout` (d = 12 * n_stats_cols inputs, M modes).

    ``lda_w`` (M, d), ``lda_b`` (M,): discriminant functions of z; ``ridge_w`` (M, d, 3),
    ``ridge_b`` (M, 3): per-mode regressions of the standardised targets on z; ``modes``:
    the mode names in that order. With the release branch (else None): ``gate_w`` (M, d),
    ``gate_b`` (M,): logit of the release branch; ``rel_w`` (M, 2, d), ``rel_b`` (M, 2): the
    D2 regression of each branch (modes without the branch: both = ``ridge_w[:, :, 2]``, gate
    bias ``_GATE_OFF``).
    """

    modes: tuple[str, ...]
    lda_w: NDArray[np.float64]
    lda_b: NDArray[np.float64]
    ridge_w: NDArray[np.float64]
    ridge_b: NDArray[np.float64]
    gate_w: NDArray[np.float64] | None = None
    gate_b: NDArray[np.float64] | None = None
    rel_w: NDArray[np.float64] | None = None
    rel_b: NDArray[np.float64] | None = None

    @property
    def release(self) -> bool:
        """Whether the fit has the release branch."""
        return self.gate_w is not None

    def regressions(self, z: NDArray[np.floating]) -> NDArray[np.float64]:
        """(n, d) -> (n, M, 3): every mode's regression of the targets (the release branch's
        D2 where the fit has it; numpy float64, the formula of :class:`ModeReadout`)."""
        zz = np.asarray(z, dtype=np.float64)
        out: NDArray[np.float64] = np.einsum("bd,mdk->bmk", zz, self.ridge_w) + self.ridge_b
        if self.gate_w is not None and self.gate_b is not None and self.rel_w is not None and self.rel_b is not None:
            g = zz @ self.gate_w.T + self.gate_b  # (n, M)
            r = np.einsum("bd,mkd->bmk", zz, self.rel_w) + self.rel_b  # (n, M, 2)
            out[:, :, 2] = np.where(g > 0.0, r[:, :, 1], r[:, :, 0])
        return out


def release_labels(
    d2_mm: NDArray[np.floating],
    fx_peak_n: NDArray[np.floating],
    stiffness_x_n_m: float,
    threshold_mm: float = RELEASE_THRESHOLD_MM,
) -> NDArray[np.bool_]:
    """Training labels of the release branch: ``D2 - F_x(peak) / k_x > threshold_mm``.

    ``d2_mm`` (n,): true stable slippage [mm]; ``fx_peak_n`` (n,): the tared F_x at the detected
    state 2 [N] (the statistics' value at the peak); ``stiffness_x_n_m``: the leg's horizontal
    stiffness [N/m] (``leg_stiffness_x_n_m`` of the wheel-leg config).
    """
    d = np.asarray(d2_mm, dtype=np.float64)
    f = np.asarray(fx_peak_n, dtype=np.float64)
    if d.shape != f.shape or d.ndim != 1:
        raise ValueError(f"d2_mm and fx_peak_n must be (n,) alike, got {d.shape}, {f.shape}")
    if not stiffness_x_n_m > 0.0:
        raise ValueError(f"stiffness_x_n_m must be > 0, got {stiffness_x_n_m}")
    out: NDArray[np.bool_] = (d - f / stiffness_x_n_m * 1e3) > threshold_mm
    return out


def fit_logistic(
    u: NDArray[np.floating], c: NDArray[np.bool_], lam: float = RELEASE_GATE_LAMBDA, iterations: int = 50
) -> tuple[NDArray[np.float64], float]:
    """Ridge-penalised logistic regression by Newton's method (IRLS): P(c | u) = sigmoid(u w + b).

    ``u`` (n, d) standardised inputs, ``c`` (n,) labels; the intercept is not penalised.
    Deterministic; stops when the step is below 1e-10. Returns (w (d,), b).
    """
    uu = np.asarray(u, dtype=np.float64)
    cc = np.asarray(c, dtype=np.float64)
    if uu.ndim != 2 or cc.shape != (uu.shape[0],):
        raise ValueError(f"u (n, d) and c (n,) needed, got {uu.shape}, {cc.shape}")
    if not lam > 0.0:
        raise ValueError(f"lam must be > 0, got {lam}")
    a = np.concatenate([np.ones((uu.shape[0], 1)), uu], axis=1)
    pen = lam * np.eye(a.shape[1])
    pen[0, 0] = 0.0
    w = np.zeros(a.shape[1])
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(a @ w, -50.0, 50.0)))
        hess = a.T @ (a * (p * (1.0 - p))[:, None]) + pen
        step = np.linalg.solve(hess + 1e-12 * np.eye(a.shape[1]), a.T @ (p - cc) + pen @ w)
        w -= step
        if float(np.max(np.abs(step))) < 1e-10:
            break
    return w[1:], float(w[0])


def fit_readout(
    z: NDArray[np.floating],
    y: NDArray[np.floating],
    modes: Sequence[str] | NDArray[Any],
    *,
    lam: float = READOUT_LAMBDA,
    shrinkage: float = LDA_SHRINKAGE,
    mode_names: Sequence[str] | None = None,
    release: NDArray[np.bool_] | None = None,
    release_modes: Sequence[str] = (),
    release_lambda: float = RELEASE_GATE_LAMBDA,
    n_d2_only: int = 0,
    d2_prior: tuple[int, float, float] | None = None,
    prior_lambda: float = D2_PRIOR_LAMBDA,
) -> ReadoutFit:
    """Fit the LDA mode gate and one ridge regression per mode, in closed form (and, with
    ``release``, the release branch of the modes in ``release_modes``).

    Parameters
    ----------
    z : (n, d) array
        Standardised statistics of the training rows (the statistics sub-pipeline's input).
    y : (n, 3) array
        Their targets (any affine scaling; the fit is linear in ``y``).
    modes : (n,) sequence of str
        Each row's motion mode (training labels; the readout recognises them at inference).
    lam : float
        Ridge penalty, on inputs standardised within each mode (so a column's penalty does
        not depend on its spread in the other modes).
    shrinkage : float in [0, 1)
        LDA: the pooled within-class covariance is shrunk by this fraction toward
        ``trace / d`` times the identity (well-posed with constant columns).
    mode_names : sequence of str, optional
        The modes in output order (default: sorted); each needs at least 2 rows.
    release : (n,) bool array, optional
        Release labels (:func:`release_labels`); given, the fit has the release branch: a mode
        of ``release_modes`` with at least ``RELEASE_MIN_ROWS`` rows in each branch gets the
        logistic gate (penalty ``release_lambda``) and a D2 ridge per branch, the other modes
        the plain D2 ridge in both branches.
    n_d2_only : int
        The last ``n_d2_only`` columns of ``z`` (the release block, v11) enter only the D2
        regressions and the release gate: the LDA and the H and D1 regressions get zero
        weights on them (chosen on the validation folds: they carry the release, and only
        noise for the other parameters).
    d2_prior : (col, slope, intercept), optional
        A physical D2 estimate among the inputs, ``slope * z[:, col] + intercept`` in the units
        of ``y`` (v12: the release block's pitch estimate; ``col`` one of the ``n_d2_only``
        columns). The D2 regressions of the ``release_modes`` then fit the residual to it with
        penalty ``prior_lambda`` (a small correction) and carry no release branch.
    """
    zz = np.asarray(z, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64)
    m_arr = np.asarray(list(modes), dtype=str)
    if zz.ndim != 2 or yy.shape != (zz.shape[0], 3) or m_arr.shape != (zz.shape[0],):
        raise ValueError(f"z (n, d), y (n, 3) and modes (n,) needed; got {zz.shape}, {yy.shape}, {m_arr.shape}")
    if not (np.all(np.isfinite(zz)) and np.all(np.isfinite(yy))):
        raise ValueError("z and y must be finite")
    if not lam > 0.0:
        raise ValueError(f"lam must be > 0, got {lam}")
    if not 0.0 <= shrinkage < 1.0:
        raise ValueError(f"shrinkage must be in [0, 1), got {shrinkage}")
    names = tuple(sorted(set(m_arr.tolist()))) if mode_names is None else tuple(mode_names)
    n, d = zz.shape
    if not 0 <= n_d2_only < d:
        raise ValueError(f"n_d2_only must be in [0, {d}), got {n_d2_only}")
    d0 = d - n_d2_only  # the columns of the LDA and of the H, D1 regressions
    if d2_prior is not None:
        p_col, p_slope, p_icpt = int(d2_prior[0]), float(d2_prior[1]), float(d2_prior[2])
        if not (d0 <= p_col < d) or not (np.isfinite(p_slope) and np.isfinite(p_icpt)):
            raise ValueError(f"d2_prior: column must be a D2-only column [{d0}, {d}) and finite, got {d2_prior}")
        if not prior_lambda > 0.0:
            raise ValueError(f"prior_lambda must be > 0, got {prior_lambda}")
    cents = np.zeros((len(names), d))
    resid = np.zeros_like(zz)
    ridge_w = np.zeros((len(names), d, 3))
    ridge_b = np.zeros((len(names), 3))
    prior = np.zeros(len(names))
    rel_arr = None if release is None else np.asarray(release, dtype=bool)
    if rel_arr is not None and rel_arr.shape != (n,):
        raise ValueError(f"release: expected ({n},) labels, got {rel_arr.shape}")
    gate_w, gate_b = np.zeros((len(names), d)), np.full(len(names), _GATE_OFF)
    rel_w, rel_b = np.zeros((len(names), 2, d)), np.zeros((len(names), 2))
    for k, name in enumerate(names):
        rows = m_arr == name
        if int(rows.sum()) < 2:
            raise ValueError(f"modes: {name!r} needs at least 2 training rows, got {int(rows.sum())}")
        zm, ym = zz[rows], yy[rows]
        cents[k] = zm.mean(axis=0)
        resid[rows] = zm - cents[k]
        prior[k] = rows.mean()
        sd = zm.std(axis=0)
        sd = np.where(sd > 1e-9, sd, 1.0)
        u = (zm - cents[k]) / sd  # within-mode standardised
        w = np.linalg.solve(u.T @ u + lam * np.eye(d), u.T @ (ym - ym.mean(axis=0)))
        if n_d2_only:
            u0 = u[:, :d0]
            w[:, :2] = 0.0
            w[:d0, :2] = np.linalg.solve(u0.T @ u0 + lam * np.eye(d0), u0.T @ (ym[:, :2] - ym[:, :2].mean(axis=0)))
        ridge_w[k] = w / sd[:, None]
        ridge_b[k] = ym.mean(axis=0) - cents[k] @ ridge_w[k]
        if d2_prior is not None and name in release_modes:
            # the D2 regression corrects the physical prior: ridge on the residual, prior added back
            res = ym[:, 2] - (p_slope * zm[:, p_col] + p_icpt)
            wr = np.linalg.solve(u.T @ u + prior_lambda * np.eye(d), u.T @ (res - res.mean()))
            ridge_w[k][:, 2] = wr / sd
            ridge_w[k][p_col, 2] += p_slope
            ridge_b[k, 2] = float(res.mean() - cents[k] @ (wr / sd)) + p_icpt
        rel_w[k] = ridge_w[k][:, 2][None, :]
        rel_b[k] = ridge_b[k, 2]
        if rel_arr is None or name not in release_modes or d2_prior is not None:
            continue
        cm = rel_arr[rows]
        if min(int(cm.sum()), int((~cm).sum())) < RELEASE_MIN_ROWS:
            continue
        gw, gb = fit_logistic(u, cm, release_lambda)
        gate_w[k] = gw / sd
        gate_b[k] = gb - float(cents[k] @ gate_w[k])
        for br, sel in enumerate((~cm, cm)):
            ub, yb = u[sel], ym[sel, 2]
            ub_mean = ub.mean(axis=0)
            uc = ub - ub_mean
            wb = np.linalg.solve(uc.T @ uc + lam * np.eye(d), uc.T @ (yb - yb.mean()))
            rel_w[k, br] = wb / sd
            rel_b[k, br] = float(yb.mean() - ub_mean @ wb) - float(cents[k] @ rel_w[k, br])
    if int(sum(np.sum(m_arr == nm) for nm in names)) != n:
        raise ValueError(f"modes: rows of modes other than {names}")
    cov = resid[:, :d0].T @ resid[:, :d0] / n
    cov = (1.0 - shrinkage) * cov + shrinkage * (np.trace(cov) / d0) * np.eye(d0)
    prec_c = np.zeros((len(names), d))
    prec_c[:, :d0] = np.linalg.solve(cov, cents[:, :d0].T).T  # (M, d): Sigma^-1 mu_m (zero on the D2-only columns)
    lda_b = -0.5 * np.sum(prec_c[:, :d0] * cents[:, :d0], axis=1) + np.log(prior)
    if rel_arr is None:
        return ReadoutFit(names, prec_c, lda_b, ridge_w, ridge_b)
    return ReadoutFit(names, prec_c, lda_b, ridge_w, ridge_b, gate_w, gate_b, rel_w, rel_b)


def choose_alpha(
    within_by_alpha: NDArray[np.floating],
    mae_by_alpha: NDArray[np.floating],
    choices: Sequence[float] = ALPHA_CHOICES,
) -> NDArray[np.float64]:
    """The blend weight per mode and parameter: the highest validation fraction within 1 mm,
    ties broken by the lower mean absolute error, then by the smaller weight (the CNN).

    ``within_by_alpha``, ``mae_by_alpha``: (len(choices), M, 3) validation figures (folds
    averaged). Returns (M, 3).
    """
    w = np.asarray(within_by_alpha, dtype=float)
    e = np.asarray(mae_by_alpha, dtype=float)
    if w.ndim != 3 or w.shape != e.shape or w.shape[0] != len(choices) or w.shape[2] != 3:
        raise ValueError(f"within_by_alpha and mae_by_alpha must be ({len(choices)}, M, 3), got {w.shape}, {e.shape}")
    out = np.zeros(w.shape[1:])
    for m in range(w.shape[1]):
        for j in range(3):
            best = min(range(len(choices)), key=lambda a: (-round(float(w[a, m, j]), 9), float(e[a, m, j]), a))
            out[m, j] = choices[best]
    return out


class ModeReadout(nn.Module):
    """The readout as network buffers (hashed and shape-checked with the weights).

    ``forward(z, y_cnn)``: z (B, d) standardised statistics, y_cnn (B, 3) the CNN's output
    (standardised targets) -> the blended output (B, 3), same units. ``release``: with the
    release branch's buffers (``gate_w`` (M, d), ``gate_b`` (M,), ``rel_w`` (M, 2, d), ``rel_b``
    (M, 2)); a mode's D2 regression is then that of the branch its gate's logit picks.
    """

    lda_w: torch.Tensor
    lda_b: torch.Tensor
    ridge_w: torch.Tensor
    ridge_b: torch.Tensor
    alpha: torch.Tensor
    gate_w: torch.Tensor
    gate_b: torch.Tensor
    rel_w: torch.Tensor
    rel_b: torch.Tensor

    def __init__(self, n_in: int, n_modes: int = 3, release: bool = False) -> None:
        super().__init__()
        if n_in < 1 or n_modes < 1:
            raise ValueError(f"n_in and n_modes must be >= 1, got {n_in}, {n_modes}")
        self.release = bool(release)
        self.register_buffer("lda_w", torch.zeros(n_modes, n_in))
        self.register_buffer("lda_b", torch.zeros(n_modes))
        self.register_buffer("ridge_w", torch.zeros(n_modes, n_in, 3))
        self.register_buffer("ridge_b", torch.zeros(n_modes, 3))
        self.register_buffer("alpha", torch.zeros(n_modes, 3))  # 0: the CNN alone
        if self.release:
            self.register_buffer("gate_w", torch.zeros(n_modes, n_in))
            self.register_buffer("gate_b", torch.full((n_modes,), _GATE_OFF))
            self.register_buffer("rel_w", torch.zeros(n_modes, 2, n_in))
            self.register_buffer("rel_b", torch.zeros(n_modes, 2))

    def set_fit(
        self,
        fit: ReadoutFit,
        alpha: NDArray[np.floating],
        target_mean: torch.Tensor | None = None,
        target_std: torch.Tensor | None = None,
    ) -> None:
        """Load a :class:`ReadoutFit` (its targets in the units of ``y_cnn``) and the blend weights (M, 3).

        If the fit's targets were millimetres, pass the network's ``target_mean``/``target_std``
        to convert its regressions to standardised units.
        """
        a = np.asarray(alpha, dtype=float)
        if a.shape != tuple(self.alpha.shape) or fit.ridge_w.shape != tuple(self.ridge_w.shape):
            raise ValueError(
                f"readout fit {fit.ridge_w.shape} / alpha {a.shape} do not fit "
                f"{tuple(self.ridge_w.shape)} / {tuple(self.alpha.shape)}"
            )
        if not np.all((a >= 0.0) & (a <= 1.0)):
            raise ValueError("alpha must be in [0, 1]")
        if fit.release != self.release:
            raise ValueError(f"readout fit release={fit.release} does not fit a module with release={self.release}")
        rw = torch.from_numpy(fit.ridge_w).float()
        rb = torch.from_numpy(fit.ridge_b).float()
        if target_mean is not None and target_std is not None:
            rw = rw / target_std.reshape(1, 1, 3)
            rb = (rb - target_mean.reshape(1, 3)) / target_std.reshape(1, 3)
        self.lda_w.copy_(torch.from_numpy(fit.lda_w).float())
        self.lda_b.copy_(torch.from_numpy(fit.lda_b).float())
        self.ridge_w.copy_(rw)
        self.ridge_b.copy_(rb)
        self.alpha.copy_(torch.from_numpy(a).float())
        if self.release and fit.gate_w is not None and fit.gate_b is not None:
            if fit.rel_w is None or fit.rel_b is None:  # pragma: no cover - fit_readout sets all four
                raise ValueError("readout fit: incomplete release branch")
            qw = torch.from_numpy(fit.rel_w).float()
            qb = torch.from_numpy(fit.rel_b).float()
            if target_mean is not None and target_std is not None:
                qw = qw / target_std[2]
                qb = (qb - target_mean[2]) / target_std[2]
            self.gate_w.copy_(torch.from_numpy(fit.gate_w).float())
            self.gate_b.copy_(torch.from_numpy(fit.gate_b).float())
            self.rel_w.copy_(qw)
            self.rel_b.copy_(qb)

    def mode_posterior(self, z: torch.Tensor) -> torch.Tensor:
        """(B, d) -> (B, M) LDA posterior of the motion modes."""
        return torch.softmax(z @ self.lda_w.T + self.lda_b, dim=1)

    def forward(self, z: torch.Tensor, y_cnn: torch.Tensor) -> torch.Tensor:
        m = self.lda_w.shape[0]
        # one matrix product gives the discriminants and every mode's regression (the
        # concatenated buffers fold into one constant when the estimator freezes the network),
        # with the release branch's gate logits and branch regressions appended
        cols = [self.lda_w.T, self.ridge_w.permute(1, 0, 2).reshape(-1, 3 * m)]
        bias = [self.lda_b, self.ridge_b.reshape(-1)]
        if self.release:
            cols += [self.gate_w.T, self.rel_w.permute(2, 0, 1).reshape(-1, 2 * m)]
            bias += [self.gate_b, self.rel_b.reshape(-1)]
        h = torch.addmm(torch.cat(bias), z, torch.cat(cols, dim=1))
        p = torch.softmax(h[:, :m], dim=1)  # (B, M) LDA posterior
        ridge = h[:, m : 4 * m].reshape(-1, m, 3)  # (B, M, 3)
        if self.release:
            g = h[:, 4 * m : 5 * m]  # (B, M) release logits
            r = h[:, 5 * m : 7 * m].reshape(-1, m, 2)  # (B, M, 2) the two branches' D2
            d2 = torch.where(g > 0.0, r[:, :, 1], r[:, :, 0])
            ridge = torch.cat([ridge[:, :, :2], d2.unsqueeze(2)], dim=2)
        w = p.unsqueeze(2) * self.alpha  # (B, M, 3)
        out: torch.Tensor = y_cnn * (1.0 - w.sum(dim=1)) + (w * ridge).sum(dim=1)
        return out
