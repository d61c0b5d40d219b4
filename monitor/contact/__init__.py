"""Learned wheel-leg contact model (2024 paper, Sec. 4-5).

Unified contact parameters (sinkage H, transitional slippage D1, stable slippage D2),
impact segmentation and db4 DWT features, the two-branch CNN, its training, evaluation,
checkpoints, and :class:`ContactEstimator` (raw F/T + IMU samples of one impact in, a
frozen :class:`ContactEstimate` out). Heavy modules (torch) load on first use.
"""

from __future__ import annotations

from typing import Any

__all__ = ["ContactEstimate", "ContactEstimator", "StreamingSegmenter", "RawImpact"]


def __getattr__(name: str) -> Any:
    if name in ("ContactEstimate", "ContactEstimator"):
        from monitor.contact import estimator

        return getattr(estimator, name)
    if name in ("StreamingSegmenter", "RawImpact"):
        from monitor.contact import features

        return getattr(features, name)
    raise AttributeError(f"module 'monitor.contact' has no attribute {name!r}")
