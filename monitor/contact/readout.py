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
the training rows only; no iteration, no randomness (:func:`fit_readout`).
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
    "choose_alpha",
]

READOUT_LAMBDA = 0.1  # ridge penalty on per-mode standardised inputs (chosen on validation folds)
LDA_SHRINKAGE = 1e-3  # covariance shrinkage toward a scaled identity (LDA)
ALPHA_CHOICES: tuple[float, ...] = (0.0, 0.5, 1.0)  # the readout's blend weights tried per mode and parameter


@dataclass(frozen=True)
class ReadoutFit:
    """A fitted readout: arrays for :class:`ModeReadout` (d = 12 * n_stats_cols inputs, M modes).

    ``lda_w`` (M, d), ``lda_b`` (M,): discriminant functions of z; ``ridge_w`` (M, d, 3),
    ``ridge_b`` (M, 3): per-mode regressions of the standardised targets on z; ``modes``:
    the mode names in that order.
    """

    modes: tuple[str, ...]
    lda_w: NDArray[np.float64]
    lda_b: NDArray[np.float64]
    ridge_w: NDArray[np.float64]
    ridge_b: NDArray[np.float64]


def fit_readout(
    z: NDArray[np.floating],
    y: NDArray[np.floating],
    modes: Sequence[str] | NDArray[Any],
    *,
    lam: float = READOUT_LAMBDA,
    shrinkage: float = LDA_SHRINKAGE,
    mode_names: Sequence[str] | None = None,
) -> ReadoutFit:
    """Fit the LDA mode gate and one ridge regression per mode, in closed form.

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
    cents = np.zeros((len(names), d))
    resid = np.zeros_like(zz)
    ridge_w = np.zeros((len(names), d, 3))
    ridge_b = np.zeros((len(names), 3))
    prior = np.zeros(len(names))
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
        ridge_w[k] = w / sd[:, None]
        ridge_b[k] = ym.mean(axis=0) - cents[k] @ ridge_w[k]
    if int(sum(np.sum(m_arr == nm) for nm in names)) != n:
        raise ValueError(f"modes: rows of modes other than {names}")
    cov = resid.T @ resid / n
    cov = (1.0 - shrinkage) * cov + shrinkage * (np.trace(cov) / d) * np.eye(d)
    prec_c = np.linalg.solve(cov, cents.T).T  # (M, d): Sigma^-1 mu_m
    lda_b = -0.5 * np.sum(prec_c * cents, axis=1) + np.log(prior)
    return ReadoutFit(names, prec_c, lda_b, ridge_w, ridge_b)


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
    (standardised targets) -> the blended output (B, 3), same units.
    """

    lda_w: torch.Tensor
    lda_b: torch.Tensor
    ridge_w: torch.Tensor
    ridge_b: torch.Tensor
    alpha: torch.Tensor

    def __init__(self, n_in: int, n_modes: int = 3) -> None:
        super().__init__()
        if n_in < 1 or n_modes < 1:
            raise ValueError(f"n_in and n_modes must be >= 1, got {n_in}, {n_modes}")
        self.register_buffer("lda_w", torch.zeros(n_modes, n_in))
        self.register_buffer("lda_b", torch.zeros(n_modes))
        self.register_buffer("ridge_w", torch.zeros(n_modes, n_in, 3))
        self.register_buffer("ridge_b", torch.zeros(n_modes, 3))
        self.register_buffer("alpha", torch.zeros(n_modes, 3))  # 0: the CNN alone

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

    def mode_posterior(self, z: torch.Tensor) -> torch.Tensor:
        """(B, d) -> (B, M) LDA posterior of the motion modes."""
        return torch.softmax(z @ self.lda_w.T + self.lda_b, dim=1)

    def forward(self, z: torch.Tensor, y_cnn: torch.Tensor) -> torch.Tensor:
        m = self.lda_w.shape[0]
        # one matrix product gives the discriminants and every mode's regression (the
        # concatenated buffers fold into one constant when the estimator freezes the network)
        w_all = torch.cat([self.lda_w.T, self.ridge_w.permute(1, 0, 2).reshape(-1, 3 * m)], dim=1)
        b_all = torch.cat([self.lda_b, self.ridge_b.reshape(-1)])
        h = torch.addmm(b_all, z, w_all)
        p = torch.softmax(h[:, :m], dim=1)  # (B, M) LDA posterior
        ridge = h[:, m:].reshape(-1, m, 3)  # (B, M, 3)
        w = p.unsqueeze(2) * self.alpha  # (B, M, 3)
        out: torch.Tensor = y_cnn * (1.0 - w.sum(dim=1)) + (w * ridge).sum(dim=1)
        return out
