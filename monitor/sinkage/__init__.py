"""Visual sinkage estimation (VSE, Reina et al. 2006 Sec. III): wheel-camera image -> contact angles, sinkage.

Pure: an image (ndarray or encoded bytes) and a :class:`SinkageCalibration` in, a frozen
:class:`SinkageEstimate` out. See docs/sinkage.md.
"""

from __future__ import annotations

from monitor.sinkage.calibration import (
    EstimatorSettings,
    SinkageCalibration,
    calibration_from_dict,
    calibration_to_toml,
    camera_matrix,
    homography_from_pose,
    load_calibration,
    look_at_rotation,
    project_wheel_points,
)
from monitor.sinkage.estimator import (
    SinkageAnalysis,
    SinkageEstimate,
    VisualSinkageEstimator,
    decode_image,
    estimate_from_bytes,
    estimate_sinkage,
)

__all__ = [
    "EstimatorSettings",
    "SinkageCalibration",
    "SinkageAnalysis",
    "SinkageEstimate",
    "VisualSinkageEstimator",
    "calibration_from_dict",
    "calibration_to_toml",
    "camera_matrix",
    "decode_image",
    "estimate_from_bytes",
    "estimate_sinkage",
    "homography_from_pose",
    "load_calibration",
    "look_at_rotation",
    "project_wheel_points",
]
