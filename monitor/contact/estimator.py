"""The contact-parameter estimator: one impact's raw samples in, (H, D1, D2) out.

Pure: arrays in, a frozen :class:`ContactEstimate` out; the network is loaded once (from
the shipped checkpoint by default) when the estimator is built, never inside ``predict``.
Bad input never yields a silent prediction: wrong shapes raise ``ValueError``; too few
samples, NaN, no contact found or no lift-off give ``Level.ERROR`` with the reason.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from monitor.contact.checkpoint import LoadedModel, load_checkpoint
from monitor.contact.features import (
    PITCH_ROW,
    STATS_COLS,
    STRAPDOWN_GUARD_SAMPLES,
    STRAPDOWN_PRE_SAMPLES,
    SegmentError,
    _contact_features,
    _segment_impact_release,
)
from monitor.contact.model import InferenceNet, TwoBranchCNN
from monitor.status import Level

__all__ = ["ContactEstimate", "ContactEstimator", "shipped_model_dir", "NETS"]

NETS: tuple[str, ...] = ("normal", "millet")


def shipped_model_dir() -> Path:
    """Directory of the shipped checkpoints (``monitor/data/contact``)."""
    return Path(str(resources.files("monitor") / "data" / "contact"))


@dataclass(frozen=True)
class ContactEstimate:
    """Unified contact parameters of one impact [m]; ``None`` unless the level is usable."""

    H_m: float | None
    D1_m: float | None
    D2_m: float | None
    level: Level
    reason: str = ""
    segment: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        vals = (self.H_m, self.D1_m, self.D2_m)
        if self.level.usable:
            if any(v is None or not np.isfinite(v) for v in vals):
                raise ValueError("a usable contact estimate needs finite H_m, D1_m, D2_m")
        elif any(v is not None for v in vals):
            raise ValueError(f"a {self.level.name} contact estimate carries no values")

    @classmethod
    def error(cls, reason: str) -> ContactEstimate:
        return cls(None, None, None, Level.ERROR, reason)

    def to_dict(self) -> dict[str, object]:
        return {
            "H_m": self.H_m,
            "D1_m": self.D1_m,
            "D2_m": self.D2_m,
            "level": self.level.name,
            "reason": self.reason,
            "segment": list(self.segment) if self.segment else None,
        }


def _frozen(net: torch.nn.Module, width: int) -> Callable[[torch.Tensor], torch.Tensor]:
    """The network traced and frozen for inference (TorchScript: ~1.6x faster on one thread).

    Same arithmetic as the eager module (a test holds them equal); falls back to the eager
    module if tracing fails. Input shapes are checked by the caller, not by the traced graph.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the shape check in forward() becomes a constant
            with torch.inference_mode(False), torch.no_grad():
                traced = torch.jit.trace(net, torch.zeros(2, 12, width))  # type: ignore[no-untyped-call]
                fast = torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
    except (RuntimeError, ValueError, TypeError):  # pragma: no cover - depends on the torch build
        return net
    out: Callable[[torch.Tensor], torch.Tensor] = fast
    return out


def _as_float(a: ArrayLike) -> NDArray[np.floating[Any]]:
    """``np.asarray(a, dtype=float)``, but a float32 array as it is (the feature step converts what it
    reads: the same values, without a float64 copy of the whole record)."""
    b: NDArray[Any] = np.asarray(a)  # no copy of an ndarray; a subclass (np.matrix) becomes one
    if b.dtype in (np.float32, np.float64):
        return b
    out: NDArray[np.float64] = np.asarray(b, dtype=float)
    return out


class ContactEstimator:
    """Two-branch CNN estimator of (H, D1, D2) for one wheel-leg impact.

    Parameters
    ----------
    checkpoint : path, optional
        A ``.safetensors`` checkpoint, or a model directory holding ``<net>.safetensors``;
        default: the shipped model directory.
    net : {"normal", "millet"}
        Which of the paper's two nets to use from a model directory (normal terrains, or
        the extreme medium).
    """

    def __init__(self, checkpoint: str | Path | None = None, net: str = "normal") -> None:
        if net not in NETS:
            raise ValueError(f"net must be one of {NETS}, got {net!r}")
        p = Path(checkpoint) if checkpoint is not None else shipped_model_dir()
        if p.is_dir():
            p = p / f"{net}.safetensors"
        self.path = p
        self.model: LoadedModel = load_checkpoint(p)
        if self.model.kind != "two_branch_cnn":
            raise ValueError(f"{p}: not a CNN checkpoint (kind {self.model.kind})")
        self.max_segment = int(self.model.meta["max_segment"])
        self.ft_rate_hz = float(self.model.meta.get("ft_rate_hz", 200.0))
        self.imu_rate_hz = float(self.model.meta.get("imu_rate_hz", 400.0))
        self._scale = self.model.input_scale.numpy()
        self._scale3 = self._scale[None, :, None]
        self.n_stats_cols = int(self.model.meta.get("n_stats_cols", 0))
        self.n_release_cols = int(self.model.meta.get("n_release_cols", 0))
        # v12: the release block's pitch row (features.release_pitch) is part of the input
        self.release_pitch = bool(self.model.meta.get("release_pitch", False))
        # columns of the input matrix: N detail coefficients + the segment statistics (if any)
        # + the release block (if any)
        self.n_features = int(self.model.meta["n_features"]) + self.n_stats_cols + self.n_release_cols
        cnn = self.model.net
        # the conv branches as one grouped convolution (model.InferenceNet), then traced and frozen
        self._fast = _frozen(InferenceNet(cnn) if isinstance(cnn, TwoBranchCNN) else cnn, self.n_features)

    def features(
        self,
        signals: NDArray[np.float64],
        imu_pre: NDArray[np.float64] | None = None,
        release: NDArray[np.float32] | None = None,
    ) -> NDArray[np.float32]:
        """The network's input matrix (12, n_features) of one segment (L, 12); raises SegmentError.

        ``imu_pre``: the aligned IMU rows before the segment (from
        :func:`~monitor.contact.features.segment_impact_pre`); needed by a checkpoint whose
        statistics include the strapdown block (``n_stats_cols`` = ``STATS_COLS``).
        ``release``: the release block (from
        :func:`~monitor.contact.features.segment_impact_release`); needed by a checkpoint with
        ``n_release_cols`` (v11). Its pitch row (``PITCH_ROW``, v12) is used by a checkpoint
        with ``release_pitch`` (it must then be filled) and zeroed for the others (v11's layout).
        """
        return self._features(signals, imu_pre, release)

    def _features(
        self,
        signals: NDArray[np.float64],
        imu_pre: NDArray[np.float64] | None,
        release: NDArray[np.float32] | None,
        raw_peak: int | None = None,
        own_release: bool = False,
    ) -> NDArray[np.float32]:
        """:meth:`features` (``raw_peak``: the segment's force peak index, if known;
        ``own_release``: ``release`` is a float32 block of our own that may be modified)."""
        if self.n_release_cols and release is None:
            raise SegmentError("this checkpoint's readout needs the release block (segment_impact_release)")
        if self.n_release_cols and release is not None:
            release = np.asarray(release, dtype=np.float32) if own_release else np.array(release, dtype=np.float32)
            if release.ndim != 2 or release.shape[0] != 12:
                raise ValueError(f"release: expected shape (12, k), got {release.shape}")
            if not self.release_pitch:
                release[PITCH_ROW] = 0.0
            elif not release[PITCH_ROW].any():
                raise SegmentError("this checkpoint's readout needs the release block's pitch row (pitch=True)")
        return _contact_features(
            signals,
            self.max_segment,
            self.n_stats_cols > 0,
            self.ft_rate_hz,
            imu_pre,
            self.n_stats_cols or STATS_COLS,
            release if self.n_release_cols else None,
            raw_peak,
        )

    def impact_features(
        self, ft: ArrayLike, imu: ArrayLike, ft_t_s: ArrayLike | None = None, imu_t_s: ArrayLike | None = None
    ) -> tuple[NDArray[np.float32], tuple[int, int]]:
        """Segmentation + the network's input (12, n_features) of one raw impact, and its segment
        [start, end) in F/T samples; raises SegmentError (bad input: ValueError)."""
        sig, pre, rel, seg, raw_peak = _segment_impact_release(
            ft,
            imu,
            ft_t_s,
            imu_t_s,
            self.ft_rate_hz,
            self.imu_rate_hz,
            STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES,
            self.release_pitch,
        )
        return self._features(sig, pre, rel, raw_peak, own_release=True), (seg.start, seg.end)

    def predict_features(self, x: NDArray[np.float32]) -> NDArray[np.float64]:
        """(B, 12, N) feature matrices -> (B, 3) predictions (H, D1, D2) [m]."""
        x = np.asarray(x, np.float32)
        if x.ndim != 3 or x.shape[1] != 12 or x.shape[2] != self.n_features:
            raise ValueError(f"expected input (B, 12, {self.n_features}), got {tuple(x.shape)}")
        q = x / self._scale3  # the scaled input (float32 for a float32 scale, as before)
        xs = torch.from_numpy(q if q.dtype == np.float32 else q.astype(np.float32))
        with torch.inference_mode():
            y = self._fast(xs) * self.model.target_std + self.model.target_mean
        out: NDArray[np.float64] = y.numpy().astype(np.float64) / 1000.0
        return out

    def predict(
        self, ft: ArrayLike, imu: ArrayLike, ft_t_s: ArrayLike | None = None, imu_t_s: ArrayLike | None = None
    ) -> ContactEstimate:
        """Estimate from one impact: ``ft`` (n, 6) F/T at 200 Hz, ``imu`` (m, 6) IMU at 400 Hz.

        Time stamps (seconds, one clock) default to ``k / rate`` from 0 for both sensors.
        """
        f = _as_float(ft)
        i = _as_float(imu)
        if f.ndim != 2 or f.shape[1] != 6:
            raise ValueError(f"ft: expected shape (n, 6) [Fx Fy Fz Tx Ty Tz], got {f.shape}")
        if i.ndim != 2 or i.shape[1] != 6:
            raise ValueError(f"imu: expected shape (m, 6) [wx wy wz ax ay az], got {i.shape}")
        try:
            x, seg = self.impact_features(f, i, ft_t_s, imu_t_s)
        except SegmentError as e:
            return ContactEstimate.error(str(e))
        y = self.predict_features(x[None])[0]
        if not np.all(np.isfinite(y)):
            return ContactEstimate.error("network output is not finite")
        return ContactEstimate(float(y[0]), float(y[1]), float(y[2]), Level.OK, "", seg)
