"""Debug drawing for the VSE: ROI, radial lines classified, ring transitions, contact angles."""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from monitor.sinkage.calibration import project_wheel_points
from monitor.sinkage.estimator import SinkageAnalysis, SinkageEstimate, VisualSinkageEstimator

__all__ = ["draw_debug"]


def _pt(h: NDArray[np.float64], x: float, y: float) -> tuple[int, int]:
    uv, _ = project_wheel_points(h, np.array([x, y]))
    return int(round(float(uv[0]))), int(round(float(uv[1])))


def draw_debug(
    image: NDArray[np.uint8],
    est: VisualSinkageEstimator,
    estimate: SinkageEstimate,
    analysis: SinkageAnalysis | None,
    travel_direction: int = 1,
) -> NDArray[np.uint8]:
    """Return a BGR copy of ``image`` with the analysis drawn on it.

    Green lines: "wheel" (every ring seen); red: "soil" (fewer); grey: outside the
    image. Yellow dots: per-ring transitions used in the rim fit; cyan/magenta: the
    entry/exit contact radii. The ROI annulus is drawn in blue.
    """
    if image.ndim == 2:
        out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.shape[2] == 4:
        out = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    else:
        out = image.copy()
    cal = est.calib
    h = cal.homography_array
    r_in, r_out = float(est.radii_m[0]), float(est.radii_m[-1])
    if analysis is not None:
        th = analysis.theta_rad
        stride = max(1, int(round(math.radians(2.0) / cal.settings.angular_step_rad)))
        for j in range(0, th.size, stride):
            cls = int(analysis.line_class[j])
            col = (0, 200, 0) if cls == 1 else ((0, 0, 230) if cls == 0 else (128, 128, 128))
            s, c = math.sin(th[j]), math.cos(th[j])
            cv2.line(out, _pt(h, r_in * s, -r_in * c), _pt(h, r_out * s, -r_out * c), col, 1, cv2.LINE_AA)
        for pts in analysis.boundary_xy_m.values():
            for x, y in pts:
                cv2.circle(out, _pt(h, float(x), float(y)), 3, (0, 230, 230), -1, cv2.LINE_AA)
    t = np.linspace(0, 2 * math.pi, 181)
    for rad in (r_in, r_out, cal.radius_m):
        uv, _ = project_wheel_points(h, np.column_stack([rad * np.sin(t), -rad * np.cos(t)]))
        if np.all(np.isfinite(uv)):
            cv2.polylines(out, [np.round(uv).astype(np.int32)], True, (255, 120, 0), 1, cv2.LINE_AA)
    r = cal.radius_m
    hub = _pt(h, 0.0, 0.0)
    for ang, sign, col in (
        (estimate.entry_angle_rad, travel_direction, (255, 255, 0)),
        (estimate.exit_angle_rad, -travel_direction, (255, 0, 255)),
    ):
        if ang is not None:
            cv2.line(out, hub, _pt(h, sign * r * math.sin(ang), -r * math.cos(ang)), col, 2, cv2.LINE_AA)
    if estimate.sinkage_m is not None:
        txt = (
            f"{estimate.level.name} z={estimate.sinkage_m * 1e3:.1f} mm "
            f"entry={math.degrees(estimate.entry_angle_rad or 0):.1f} deg conf={estimate.confidence:.2f}"
        )
    else:
        txt = f"{estimate.level.name}: {estimate.reason}"
    cv2.putText(out, txt[:90], (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, txt[:90], (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return np.asarray(out, dtype=np.uint8)
