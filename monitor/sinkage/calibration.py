"""Wheel-camera calibration for the visual sinkage estimator (VSE), and the homography helper.

Frames and conventions
----------------------
*Wheel plane*: the plane of the wheel's patterned outer face. ``x`` forward (direction
of travel when driving forward), ``y`` up, metres, origin at the hub; the third axis
``z = x cross y`` points out of the face towards the camera side. *Image*: pixel
``u`` right, ``v`` down, origin at the centre of the top-left pixel (OpenCV).

The calibration maps a wheel-plane point ``(x, y)`` to the image through a 3x3
homography ``H``: ``[u*s, v*s, s]^T = H [x, y, 1]^T``. :func:`homography_from_pose`
builds ``H`` from pinhole intrinsics and the camera's pose relative to the wheel:
``H = K [r1 r2 -R c]`` with ``R`` the rotation wheel -> camera (rows: camera x right,
y down, z forward in wheel coordinates) and ``c`` the camera centre in wheel metres.

Nothing here reads a clock or the network; :func:`load_calibration` is the only file
reader.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from monitor.config import ConfigError, number

__all__ = [
    "EstimatorSettings",
    "SinkageCalibration",
    "calibration_from_dict",
    "calibration_to_toml",
    "load_calibration",
    "look_at_rotation",
    "homography_from_pose",
    "camera_matrix",
    "project_wheel_points",
]

_METHODS = ("rings", "edges")


@dataclass(frozen=True)
class EstimatorSettings:
    """Tunable settings of the estimator (TOML table ``[estimator]``; all optional).

    Attributes
    ----------
    angular_step_rad : float
        Spacing of the radial lines of inspection (paper: 1 deg; default 0.5 deg).
    max_angle_rad : float
        Lines span ``[-max_angle, +max_angle]`` about the downward vertical.
    radial_step_m : float
        Upper bound on the radial sample spacing along a line.
    smoothing_rad : float
        Standard deviation of the Gaussian filter applied across lines (along the
        rings), which suppresses sensor noise, grains and pebbles but not the rings.
    min_contrast_dn : float
        Smallest ring contrast (8-bit grey levels) ever accepted as a ring; the detection
        floor is the larger of this and 4x the noise of the contrast estimate.
    match_threshold : float
        Normalised cross-correlation a ring window must reach with the ideal ring
        profile to count as "ring visible" (method ``rings``).
    fit_rings : int
        Number of outermost covered rings used to extrapolate the soil line to the rim.
    method : str
        ``"rings"`` (default: per-ring transitions, extrapolated to the rim) or
        ``"edges"`` (the paper's method: lines classified by their edge count).
    min_period_px : float
        Lines where the ring pitch spans fewer pixels than this (foreshortening, low
        resolution) are not used.
    """

    angular_step_rad: float = math.radians(0.5)
    max_angle_rad: float = math.radians(95.0)
    radial_step_m: float = 0.0002
    smoothing_rad: float = math.radians(0.75)
    min_contrast_dn: float = 2.0
    match_threshold: float = 0.6
    fit_rings: int = 5
    method: str = "rings"
    min_period_px: float = 3.0

    def __post_init__(self) -> None:
        def chk(name: str, v: float, lo: float, hi: float) -> None:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"estimator.{name}: must be in [{lo:g}, {hi:g}], got {v!r}")

        chk("angular_step_rad", self.angular_step_rad, math.radians(0.05), math.radians(1.0))
        chk("max_angle_rad", self.max_angle_rad, math.radians(20.0), math.radians(180.0))
        chk("radial_step_m", self.radial_step_m, 1e-5, 0.01)
        chk("smoothing_rad", self.smoothing_rad, 0.0, math.radians(5.0))
        chk("min_contrast_dn", self.min_contrast_dn, 0.5, 128.0)
        chk("match_threshold", self.match_threshold, 0.0, 0.99)
        chk("min_period_px", self.min_period_px, 2.0, 50.0)
        if (
            isinstance(self.fit_rings, bool)
            or not isinstance(self.fit_rings, int)
            or not 2 <= self.fit_rings <= 50
        ):
            raise ConfigError(f"estimator.fit_rings: must be an integer in [2, 50], got {self.fit_rings!r}")
        if self.method not in _METHODS:
            raise ConfigError(f"estimator.method: must be one of {', '.join(_METHODS)}, got {self.method!r}")


@dataclass(frozen=True)
class SinkageCalibration:
    """Everything the VSE knows about one wheel and its camera. Validated on creation.

    Attributes
    ----------
    radius_m : float
        Wheel radius R (rim), metres.
    ring_radii_m : tuple of float, shape (K,)
        Centre radius of each black ring of the pattern, ascending, metres.
    ring_width_m : float
        Width of every ring (radial), metres.
    homography : tuple of 3 tuples of 3 floats
        Wheel plane (x forward, y up, m, hub origin) -> image pixel (u right, v down).
    image_width_px, image_height_px : int
        Size of the images this calibration is for.
    settings : EstimatorSettings
        Estimator settings (defaults if the TOML has no ``[estimator]`` table).
    """

    radius_m: float
    ring_radii_m: tuple[float, ...]
    ring_width_m: float
    homography: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
    image_width_px: int
    image_height_px: int
    settings: EstimatorSettings = field(default_factory=EstimatorSettings)

    def __post_init__(self) -> None:
        r = self.radius_m
        if (
            isinstance(r, bool)
            or not isinstance(r, (int, float))
            or not math.isfinite(r)
            or not 0.005 <= r <= 5.0
        ):
            raise ConfigError(f"wheel.radius_m: must be in [0.005, 5] m, got {r!r}")
        w = self.ring_width_m
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or not 0 < w < r:
            raise ConfigError(f"pattern.ring_width_m: must be > 0 and < radius, got {w!r}")
        rings = self.ring_radii_m
        if not isinstance(rings, tuple) or len(rings) < 2:
            raise ConfigError("pattern.ring_radii_m: need at least 2 rings")
        for i, x in enumerate(rings):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise ConfigError(f"pattern.ring_radii_m[{i}]: expected a finite number, got {x!r}")
        if any(b <= a for a, b in zip(rings, rings[1:], strict=False)):
            raise ConfigError("pattern.ring_radii_m: must be strictly ascending")
        min_gap = min(b - a for a, b in zip(rings, rings[1:], strict=False))
        if min_gap < 1.5 * w:
            raise ConfigError(
                f"pattern.ring_radii_m: rings {min_gap * 1e3:.2f} mm apart are too close for "
                f"{w * 1e3:.2f} mm wide rings (need >= 1.5 widths)"
            )
        if rings[0] - 0.75 * w <= 0:
            raise ConfigError("pattern.ring_radii_m: the innermost ring needs a white margin towards the hub")
        if rings[-1] + 0.75 * w > r:
            raise ConfigError(
                f"pattern.ring_radii_m: the outermost ring ({rings[-1] * 1e3:.1f} mm) needs a margin of "
                f"0.75 ring widths inside the rim (radius {r * 1e3:.1f} mm)"
            )
        for name, v in (
            ("camera.image_width_px", self.image_width_px),
            ("camera.image_height_px", self.image_height_px),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or not 8 <= v <= 20000:
                raise ConfigError(f"{name}: must be an integer in [8, 20000], got {v!r}")
        h = np.asarray(self.homography, dtype=float) if _is_3x3(self.homography) else None
        if h is None or not np.all(np.isfinite(h)):
            raise ConfigError("camera.homography: expected a 3x3 array of finite numbers")
        sv = np.linalg.svd(h, compute_uv=False)
        if sv[0] <= 0 or sv[-1] / sv[0] < 1e-12:
            raise ConfigError(
                "camera.homography: singular (the wheel plane would collapse to a line or point)"
            )
        self.settings.__post_init__()

    @property
    def homography_array(self) -> NDArray[np.float64]:
        """The homography as a (3, 3) float64 array (a copy)."""
        return np.asarray(self.homography, dtype=np.float64)

    @property
    def ring_pitch_m(self) -> float:
        """Smallest centre-to-centre spacing between neighbouring rings, metres."""
        rr = self.ring_radii_m
        return min(b - a for a, b in zip(rr, rr[1:], strict=False))

    def with_settings(self, **changes: Any) -> SinkageCalibration:
        """A copy with some estimator settings changed (e.g. ``method="edges"``)."""
        return replace(self, settings=replace(self.settings, **changes))


def _is_3x3(h: Any) -> bool:
    try:
        a = np.asarray(h, dtype=float)
    except (TypeError, ValueError):
        return False
    return a.shape == (3, 3)


# ----------------------------------------------------------------------------- geometry helpers


def camera_matrix(fx_px: float, fy_px: float, cx_px: float, cy_px: float) -> NDArray[np.float64]:
    """Pinhole intrinsics matrix K, shape (3, 3)."""
    for name, v in (("fx_px", fx_px), ("fy_px", fy_px)):
        if not math.isfinite(v) or v <= 0:
            raise ConfigError(f"camera.intrinsics.{name}: must be > 0, got {v!r}")
    for name, v in (("cx_px", cx_px), ("cy_px", cy_px)):
        if not math.isfinite(v):
            raise ConfigError(f"camera.intrinsics.{name}: must be finite, got {v!r}")
    return np.array([[fx_px, 0.0, cx_px], [0.0, fy_px, cy_px], [0.0, 0.0, 1.0]])


def look_at_rotation(
    camera_position_m: ArrayLike, target_m: ArrayLike, up: ArrayLike = (0.0, 1.0, 0.0), roll_rad: float = 0.0
) -> NDArray[np.float64]:
    """Rotation wheel -> camera for a camera at ``camera_position_m`` looking at ``target_m``.

    Parameters
    ----------
    camera_position_m, target_m : array_like, shape (3,)
        Points in the wheel frame (x forward, y up, z out of the face), metres.
    up : array_like, shape (3,)
        Direction that appears "up" in the image (default wheel +y).
    roll_rad : float
        Extra rotation of the camera about its optical axis (positive: image turns clockwise).

    Returns
    -------
    ndarray, shape (3, 3)
        Rows are the camera axes (x right, y down, z forward) in wheel coordinates.
    """
    c = np.asarray(camera_position_m, dtype=float).reshape(3)
    t = np.asarray(target_m, dtype=float).reshape(3)
    fwd = t - c
    n = np.linalg.norm(fwd)
    if not np.isfinite(n) or n < 1e-9:
        raise ConfigError("camera.pose: the camera position and the target must differ")
    z = fwd / n
    x = np.cross(z, np.asarray(up, dtype=float))
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        raise ConfigError("camera.pose: the up vector is parallel to the viewing direction")
    x /= nx
    y = np.cross(z, x)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    x, y = cr * x + sr * y, -sr * x + cr * y
    return np.stack([x, y, z])


def homography_from_pose(
    k: ArrayLike, rotation_wheel_to_camera: ArrayLike, camera_position_m: ArrayLike
) -> NDArray[np.float64]:
    """Homography wheel plane (x, y, metres) -> image pixels for a pinhole camera.

    Parameters
    ----------
    k : array_like, shape (3, 3)
        Camera intrinsics.
    rotation_wheel_to_camera : array_like, shape (3, 3)
        ``R`` with ``p_cam = R (p_wheel - c)``, e.g. from :func:`look_at_rotation`.
    camera_position_m : array_like, shape (3,)
        Camera centre ``c`` in the wheel frame, metres.

    Returns
    -------
    ndarray, shape (3, 3)
        ``H = K [r1 r2 -R c]``, scaled so that ``H[2, 2] = 1`` where possible.
    """
    kk = np.asarray(k, dtype=float).reshape(3, 3)
    rot = np.asarray(rotation_wheel_to_camera, dtype=float).reshape(3, 3)
    c = np.asarray(camera_position_m, dtype=float).reshape(3)
    h = kk @ np.column_stack([rot[:, 0], rot[:, 1], -rot @ c])
    if abs(h[2, 2]) > 1e-12:
        h = h / h[2, 2]
    return np.asarray(h, dtype=np.float64)


def project_wheel_points(h: ArrayLike, xy_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Project wheel-plane points to pixels.

    Parameters
    ----------
    h : array_like, shape (3, 3)
    xy_m : array_like, shape (..., 2)
        Wheel-plane points, metres.

    Returns
    -------
    uv : ndarray, shape (..., 2)
        Pixel coordinates (NaN where the point maps to infinity).
    s : ndarray, shape (...)
        Projective depth (its sign tells the side of the camera; same sign = same side).
    """
    hh = np.asarray(h, dtype=float)
    p = np.asarray(xy_m, dtype=float)
    num = p @ hh[:, :2].T + hh[:, 2]
    s = num[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = num[..., :2] / s[..., None]
    uv[~np.isfinite(uv)] = np.nan
    return uv, s


# ----------------------------------------------------------------------------- TOML


def _num(d: Mapping[str, Any], key: str, where: str, default: float | None = None) -> float:
    return number(d, key, where, default=default)


def _int(d: Mapping[str, Any], key: str, where: str, default: int | None = None) -> int:
    if key not in d:
        if default is None:
            raise ConfigError(f"{where}.{key}: missing")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{where}.{key}: expected an integer, got {v!r}")
    return v


def _vec(
    d: Mapping[str, Any], key: str, where: str, n: int, default: Sequence[float] | None = None
) -> list[float]:
    v = d.get(key, None if default is None else list(default))
    if v is None:
        raise ConfigError(f"{where}.{key}: missing")
    if not isinstance(v, list) or len(v) != n:
        raise ConfigError(f"{where}.{key}: expected a list of {n} numbers, got {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
            raise ConfigError(f"{where}.{key}[{i}]: expected a finite number, got {x!r}")
        out.append(float(x))
    return out


def _table(d: Mapping[str, Any], key: str, required: bool = True) -> dict[str, Any]:
    v = d.get(key)
    if v is None:
        if required:
            raise ConfigError(f"[{key}]: missing table")
        return {}
    if not isinstance(v, dict):
        raise ConfigError(f"{key}: expected a table")
    return v


def _check_keys(d: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}"
        )


def _row3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def calibration_from_dict(d: Mapping[str, Any]) -> SinkageCalibration:
    """Build a validated calibration from a parsed TOML document (see docs/sinkage.md)."""
    _check_keys(d, {"wheel", "pattern", "camera", "estimator", "name", "description"}, "calibration")
    wheel = _table(d, "wheel")
    _check_keys(wheel, {"radius_m"}, "wheel")
    pattern = _table(d, "pattern")
    _check_keys(pattern, {"ring_radii_m", "ring_width_m"}, "pattern")
    cam = _table(d, "camera")
    _check_keys(cam, {"homography", "image_width_px", "image_height_px", "intrinsics", "pose"}, "camera")
    radius = _num(wheel, "radius_m", "wheel")
    rings_raw = pattern.get("ring_radii_m")
    if not isinstance(rings_raw, list) or not rings_raw:
        raise ConfigError("pattern.ring_radii_m: expected a list of ring centre radii in metres")
    rings = tuple(_vec(pattern, "ring_radii_m", "pattern", len(rings_raw)))
    width = _num(pattern, "ring_width_m", "pattern")
    w_px = _int(cam, "image_width_px", "camera", 640)
    h_px = _int(cam, "image_height_px", "camera", 480)
    if "homography" in cam:
        if "intrinsics" in cam or "pose" in cam:
            raise ConfigError("camera: give either homography or intrinsics + pose, not both")
        hraw = cam["homography"]
        if not isinstance(hraw, list) or len(hraw) != 3 or not all(isinstance(r, list) for r in hraw):
            raise ConfigError("camera.homography: expected 3 rows of 3 numbers")
        rows = [_row3(_vec({"row": r}, "row", f"camera.homography[{i}]", 3)) for i, r in enumerate(hraw)]
        hom = (rows[0], rows[1], rows[2])
    else:
        if "intrinsics" not in cam or "pose" not in cam:
            raise ConfigError("camera: need homography, or the tables camera.intrinsics and camera.pose")
        intr = _table(cam, "intrinsics")
        _check_keys(intr, {"fx_px", "fy_px", "cx_px", "cy_px"}, "camera.intrinsics")
        k = camera_matrix(
            _num(intr, "fx_px", "camera.intrinsics"),
            _num(intr, "fy_px", "camera.intrinsics"),
            _num(intr, "cx_px", "camera.intrinsics"),
            _num(intr, "cy_px", "camera.intrinsics"),
        )
        pose = _table(cam, "pose")
        _check_keys(pose, {"position_m", "look_at_m", "up", "roll_deg"}, "camera.pose")
        pos = _vec(pose, "position_m", "camera.pose", 3)
        rot = look_at_rotation(
            pos,
            _vec(pose, "look_at_m", "camera.pose", 3, (0.0, 0.0, 0.0)),
            _vec(pose, "up", "camera.pose", 3, (0.0, 1.0, 0.0)),
            math.radians(_num(pose, "roll_deg", "camera.pose", 0.0)),
        )
        h = homography_from_pose(k, rot, pos)
        hom = (_row3(h[0]), _row3(h[1]), _row3(h[2]))
    est = _table(d, "estimator", required=False)
    allowed = {
        "angular_step_deg",
        "max_angle_deg",
        "radial_step_m",
        "smoothing_deg",
        "min_contrast_dn",
        "match_threshold",
        "fit_rings",
        "method",
        "min_period_px",
    }
    _check_keys(est, allowed, "estimator")
    dflt = EstimatorSettings()
    method = est.get("method", dflt.method)
    if not isinstance(method, str):
        raise ConfigError(f"estimator.method: expected a string, got {method!r}")

    def deg(key: str, default_rad: float) -> float:
        return math.radians(_num(est, key, "estimator")) if key in est else default_rad

    settings = EstimatorSettings(
        angular_step_rad=deg("angular_step_deg", dflt.angular_step_rad),
        max_angle_rad=deg("max_angle_deg", dflt.max_angle_rad),
        radial_step_m=_num(est, "radial_step_m", "estimator", dflt.radial_step_m),
        smoothing_rad=deg("smoothing_deg", dflt.smoothing_rad),
        min_contrast_dn=_num(est, "min_contrast_dn", "estimator", dflt.min_contrast_dn),
        match_threshold=_num(est, "match_threshold", "estimator", dflt.match_threshold),
        fit_rings=_int(est, "fit_rings", "estimator", dflt.fit_rings),
        method=method,
        min_period_px=_num(est, "min_period_px", "estimator", dflt.min_period_px),
    )
    return SinkageCalibration(
        radius_m=radius,
        ring_radii_m=rings,
        ring_width_m=width,
        homography=hom,
        image_width_px=w_px,
        image_height_px=h_px,
        settings=settings,
    )


def load_calibration(path: str | os.PathLike[str]) -> SinkageCalibration:
    """Read and validate a calibration TOML file; raises :class:`ConfigError` naming the field."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            doc = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: invalid TOML: {e}") from e
    except OSError as e:
        raise ConfigError(f"{p}: cannot read calibration: {e.strerror or e}") from e
    try:
        return calibration_from_dict(doc)
    except ConfigError as e:
        raise ConfigError(f"{p}: {e}") from e


def _fmt(x: float) -> str:
    return repr(float(x))


def calibration_to_toml(calib: SinkageCalibration, comment: str = "") -> str:
    """Serialise a calibration (homography form; estimator settings only where not default)."""
    lines = [f"# {ln}" for ln in comment.splitlines()] if comment else []
    lines += [
        "[wheel]",
        f"radius_m = {_fmt(calib.radius_m)}",
        "",
        "[pattern]",
        "ring_radii_m = [" + ", ".join(_fmt(r) for r in calib.ring_radii_m) + "]",
        f"ring_width_m = {_fmt(calib.ring_width_m)}",
        "",
        "[camera]",
        f"image_width_px = {calib.image_width_px}",
        f"image_height_px = {calib.image_height_px}",
        "# wheel plane (x forward, y up, m, hub origin) -> pixel (u right, v down)",
        "homography = [",
    ]
    for row in calib.homography:
        lines.append("    [" + ", ".join(_fmt(v) for v in row) + "],")
    lines.append("]")
    s, d = calib.settings, EstimatorSettings()
    est = []
    for name, key, conv in (
        ("angular_step_rad", "angular_step_deg", math.degrees),
        ("max_angle_rad", "max_angle_deg", math.degrees),
        ("radial_step_m", "radial_step_m", float),
        ("smoothing_rad", "smoothing_deg", math.degrees),
        ("min_contrast_dn", "min_contrast_dn", float),
        ("match_threshold", "match_threshold", float),
        ("min_period_px", "min_period_px", float),
    ):
        if not math.isclose(getattr(s, name), getattr(d, name), rel_tol=1e-12, abs_tol=0.0):
            est.append(f"{key} = {_fmt(conv(getattr(s, name)))}")
    if s.fit_rings != d.fit_rings:
        est.append(f"fit_rings = {s.fit_rings}")
    if s.method != d.method:
        est.append(f'method = "{s.method}"')
    if est:
        lines += ["", "[estimator]", *est]
    return "\n".join(lines) + "\n"
