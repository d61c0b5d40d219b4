"""Wheel-camera renderer: images of a ring-patterned wheel sunk in soil, with ground truth.

A small ray tracer (vectorised numpy + OpenCV, one ray per pixel) of the scene of
Reina et al. 2006, Sec. IV-B: a camera fixed relative to the wheel looks obliquely
at the wheel's outer face, which carries black concentric rings on white. It knows
nothing of the estimator: it only shares the pinhole/homography helper that writes
the calibration file.

Scene, in the wheel frame (x forward, y up, z out of the patterned face towards the
camera, metres, hub at the origin):

* **Wheel**: the face disc (z = 0, r <= R) with the rings, a hub with bolts, a
  little dust, a faint specular sheen; the tread cylinder (r = R, -W <= z <= 0).
* **Soil**: a height field ``y = S(x, z)``. Along the wheel face (z = 0) it is the
  side profile ``s(x)``, built to meet the rim exactly at the entry angle theta1
  (front) and the exit angle theta2 (rear): a bow wave heaped in front of the
  wheel (``heap_height_m`` above the undisturbed level), a smooth side profile
  between the contacts, a rut behind; grain-sized waviness of the soil line that
  vanishes at the two contacts. Away from the face the profile relaxes to the
  undisturbed level over ``lateral_decay_m``. Granular albedo texture (grains,
  clumps, patches) in ground coordinates.
* **Rocks**: flattened ellipsoids half buried in the soil, anywhere in view
  (including between the camera and the face).
* **Light**: a sun (direction, level L from 1 down to 0.1) plus sky ambient;
  cast shadows of the wheel and the rocks, optionally the straight shadow edge of
  the rover body; Lambertian surfaces.
* **Camera**: pinhole (K, pose by position + look-at + roll), fixed exposure set
  for L = 1 (so L = 0.1 really is 90 % less light), defocus or motion blur,
  vignetting, Poisson-Gaussian sensor noise, linear or sRGB-like response,
  8-bit quantisation, JPEG compression (stored as PNG).

Ground truth: ``entry_angle_rad`` and ``exit_angle_rad`` (where the soil line on the
face meets the rim) and ``sinkage_m = R (1 - cos(theta1))``.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "WheelGeometry",
    "CameraSetup",
    "Rock",
    "SoilScene",
    "Imaging",
    "WheelScene",
    "GEOMETRIES",
    "render_wheel_image",
    "scene_calibration",
    "random_scene",
    "soil_profile",
    "make_test_set",
    "register_sim",
]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class WheelGeometry:
    """Wheel and its ring pattern (metres)."""

    radius_m: float = 0.08
    ring_radii_m: tuple[float, ...] = tuple(round(0.050 + 0.002 * i, 6) for i in range(15))
    ring_width_m: float = 0.001
    tread_width_m: float = 0.05
    hub_radius_m: float = 0.025


# Named geometries: the paper's (R = 80 mm, 1 mm rings 2 mm apart) and others.
GEOMETRIES: dict[str, WheelGeometry] = {
    "paper": WheelGeometry(),
    "coarse": WheelGeometry(
        ring_radii_m=tuple(round(0.044 + 0.004 * i, 6) for i in range(9)), ring_width_m=0.002
    ),
    "k10": WheelGeometry(
        radius_m=0.058,
        ring_radii_m=tuple(round(0.036 + 0.002 * i, 6) for i in range(11)),
        ring_width_m=0.001,
        tread_width_m=0.05,
        hub_radius_m=0.018,
    ),
    "large": WheelGeometry(
        radius_m=0.125,
        ring_radii_m=tuple(round(0.081 + 0.003 * i, 6) for i in range(14)),
        ring_width_m=0.0015,
        tread_width_m=0.10,
        hub_radius_m=0.04,
    ),
}


@dataclass(frozen=True)
class CameraSetup:
    """Pinhole camera and its pose relative to the wheel (wheel frame, metres)."""

    width_px: int = 640
    height_px: int = 480
    fx_px: float = 900.0
    fy_px: float = 900.0
    cx_px: float = 319.5
    cy_px: float = 239.5
    position_m: tuple[float, float, float] = (0.03, 0.06, 0.24)
    look_at_m: tuple[float, float, float] = (0.0, -0.05, 0.0)
    roll_rad: float = 0.0


@dataclass(frozen=True)
class Rock:
    """A rock: ellipsoid centred at ground point (x, z), radius, vertical flattening, burial."""

    x_m: float
    z_m: float
    radius_m: float
    flatten: float = 0.7
    burial: float = 0.4  # fraction of the vertical semi-axis below the soil surface
    albedo: float = 0.4


@dataclass(frozen=True)
class SoilScene:
    """Soil around the wheel; angles from the downward vertical (entry front, exit rear)."""

    entry_angle_rad: float = math.radians(30.0)
    exit_angle_rad: float = math.radians(12.0)
    heap_height_m: float = 0.002
    heap_length_m: float = 0.015
    entry_slope: float = 0.0  # d s/dx at the entry contact, as a fraction of tan(theta1)
    exit_slope: float = 0.0  # d s/dx at the exit contact, as a fraction of tan(theta2)
    rut_rise_m: float = 0.001
    waviness_m: float = 0.0004  # grain-scale waviness of the soil line on the face
    lateral_decay_m: float = 0.06
    albedo: float = 0.45
    color_bgr: tuple[float, float, float] = (0.62, 0.80, 1.0)
    grain_m: float = 0.0007
    rocks: tuple[Rock, ...] = ()


@dataclass(frozen=True)
class Imaging:
    """Light and sensor."""

    light_level: float = 1.0  # L, 1 = full light
    sun_direction: tuple[float, float, float] = (0.3, 0.8, 0.5)  # towards the sun, wheel frame
    ambient: float = 0.3
    body_shadow: bool = False
    body_shadow_offset_m: float = 0.0
    body_shadow_azimuth_rad: float = 0.0
    specular: float = 0.1
    dust: float = 0.01  # fraction of the face dusted
    blur_sigma_px: float = 0.0
    motion_blur_px: float = 0.0
    motion_blur_angle_rad: float = 0.0
    vignetting: float = 0.15
    read_noise_dn: float = 1.5
    shot_noise_gain: float = 0.4  # DN per photo-electron
    gamma: float = 1.0  # 1 linear; 2.2 sRGB-like
    jpeg_quality: int | None = 85


@dataclass(frozen=True)
class WheelScene:
    """One image to render."""

    wheel: WheelGeometry = field(default_factory=WheelGeometry)
    camera: CameraSetup = field(default_factory=CameraSetup)
    soil: SoilScene = field(default_factory=SoilScene)
    imaging: Imaging = field(default_factory=Imaging)
    seed: int = 0

    @property
    def sinkage_m(self) -> float:
        return self.wheel.radius_m * (1.0 - math.cos(self.soil.entry_angle_rad))


# ----------------------------------------------------------------------------- soil profile


def _hermite(x: F64, x0: float, y0: float, m0: float, x1: float, y1: float, m1: float) -> F64:
    h = x1 - x0
    t = (x - x0) / h
    t2, t3 = t * t, t * t * t
    return (
        (2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + t) * h * m0 + (-2 * t3 + 3 * t2) * y1 + (t3 - t2) * h * m1
    )


def soil_profile(x_m: F64, wheel: WheelGeometry, soil: SoilScene, rng_wave: F64 | None = None) -> F64:
    """Side profile ``s(x)`` of the soil along the wheel face (wheel frame, metres).

    Meets the rim at ``(R sin th1, -R cos th1)`` and ``(-R sin th2, -R cos th2)``.
    ``rng_wave``: optional (M, 3) rows (amplitude, wavenumber, phase) of the waviness.
    """
    r = wheel.radius_m
    t1, t2 = soil.entry_angle_rad, soil.exit_angle_rad
    xf, yf = r * math.sin(t1), -r * math.cos(t1)
    xb, yb = -r * math.sin(t2), -r * math.cos(t2)
    y0 = yf - soil.heap_height_m
    x = np.asarray(x_m, dtype=np.float64)
    out = np.empty_like(x)
    front = x >= xf
    rear = x <= xb
    mid = ~front & ~rear
    out[front] = y0 + soil.heap_height_m * np.exp(-(((x[front] - xf) / soil.heap_length_m) ** 2))
    mf = soil.entry_slope * math.tan(t1)
    mb = soil.exit_slope * math.tan(t2)
    out[mid] = _hermite(x[mid], xb, yb, mb, xf, yf, mf)
    lr = 0.03
    out[rear] = yb + soil.rut_rise_m * (1.0 - np.exp((x[rear] - xb) / lr))
    if rng_wave is not None and rng_wave.size:
        wav = np.zeros_like(x)
        for amp, kw, ph in rng_wave:
            wav += amp * np.sin(kw * x + ph)
        win = (1.0 - np.exp(-(((x - xf) / 0.002) ** 2))) * (1.0 - np.exp(-(((x - xb) / 0.002) ** 2)))
        out += wav * win
    return out


def _profile_is_valid(wheel: WheelGeometry, soil: SoilScene) -> bool:
    """The profile touches the rim only at the two contacts (above the rim between them, below outside)."""
    r = wheel.radius_m
    xs = np.linspace(-0.999 * r, 0.999 * r, 4001)
    s = soil_profile(xs, wheel, soil)
    rim = -np.sqrt(r * r - xs * xs)
    xf, xb = r * math.sin(soil.entry_angle_rad), -r * math.sin(soil.exit_angle_rad)
    inside = (xs > xb + 1e-4) & (xs < xf - 1e-4)
    outside = (xs < xb - 1e-4) | (xs > xf + 1e-4)
    return bool(np.all(s[inside] > rim[inside]) and np.all(s[outside] < rim[outside]))


# ----------------------------------------------------------------------------- textures


def _value_noise(rng: np.random.Generator, u: F64, v: F64, cell: float) -> NDArray[np.float32]:
    """Smooth random field (zero mean, about unit std) at points (u, v) (metres), lattice spacing ``cell``.

    ``u`` and ``v`` may have any (equal) shape; the lattice covers their bounding box.
    """
    import cv2

    shape = np.shape(u)
    uf = np.asarray(u, dtype=np.float64).ravel()
    vf = np.asarray(v, dtype=np.float64).ravel()
    if uf.size == 0:
        return np.zeros(shape, np.float32)
    ok = np.isfinite(uf) & np.isfinite(vf)
    uf = np.where(ok, uf, 0.0)
    vf = np.where(ok, vf, 0.0)
    u0, u1, v0, v1 = float(uf.min()), float(uf.max()), float(vf.min()), float(vf.max())
    cell = max(cell, (u1 - u0) / 1500.0, (v1 - v0) / 1500.0)
    nu = int(math.ceil((u1 - u0) / cell)) + 4
    nv = int(math.ceil((v1 - v0) / cell)) + 4
    lat = rng.standard_normal((nv, nu)).astype(np.float32)
    cols = 1024
    npad = (-uf.size) % cols
    mx = np.concatenate([(uf - u0) / cell + 1.0, np.zeros(npad)]).astype(np.float32).reshape(-1, cols)
    my = np.concatenate([(vf - v0) / cell + 1.0, np.zeros(npad)]).astype(np.float32).reshape(-1, cols)
    out = cv2.remap(lat, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return np.asarray(out, dtype=np.float32).ravel()[: uf.size].reshape(shape)


# ----------------------------------------------------------------------------- rendering


def scene_calibration(scene: WheelScene) -> Any:
    """The :class:`monitor.sinkage.SinkageCalibration` of a scene's wheel and camera."""
    from monitor.sinkage.calibration import (
        SinkageCalibration,
        camera_matrix,
        homography_from_pose,
        look_at_rotation,
    )

    cam = scene.camera
    k = camera_matrix(cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px)
    rot = look_at_rotation(cam.position_m, cam.look_at_m, (0.0, 1.0, 0.0), cam.roll_rad)
    h = homography_from_pose(k, rot, cam.position_m)
    return SinkageCalibration(
        radius_m=scene.wheel.radius_m,
        ring_radii_m=tuple(scene.wheel.ring_radii_m),
        ring_width_m=scene.wheel.ring_width_m,
        homography=(tuple(map(float, h[0])), tuple(map(float, h[1])), tuple(map(float, h[2]))),  # type: ignore[arg-type]
        image_width_px=cam.width_px,
        image_height_px=cam.height_px,
    )


def render_wheel_image(scene: WheelScene) -> NDArray[np.uint8]:
    """Render one BGR image, shape (height_px, width_px, 3), uint8."""
    import cv2

    from monitor.sinkage.calibration import camera_matrix, look_at_rotation

    rng = np.random.default_rng(scene.seed)
    wh, cam, soil, im = scene.wheel, scene.camera, scene.soil, scene.imaging
    r_w = wh.radius_m
    k = camera_matrix(cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px)
    rot = look_at_rotation(cam.position_m, cam.look_at_m, (0.0, 1.0, 0.0), cam.roll_rad)
    c = np.asarray(cam.position_m, dtype=np.float64)
    hh, ww = cam.height_px, cam.width_px
    uu, vv = np.meshgrid(np.arange(ww, dtype=np.float64), np.arange(hh, dtype=np.float64))
    kinv = np.linalg.inv(k)
    dc = np.stack([uu, vv, np.ones_like(uu)], axis=-1) @ kinv.T
    d = dc @ rot  # camera -> wheel: d_w = R^T d_c  (row vectors: d_c @ R)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    inf = np.inf

    # --- soil line waviness (grain-scale)
    nw = 6
    wave = np.column_stack(
        [
            rng.uniform(0.3, 1.0, nw) * soil.waviness_m / math.sqrt(nw),
            rng.uniform(2 * math.pi / 0.02, 2 * math.pi / 0.002, nw),
            rng.uniform(0, 2 * math.pi, nw),
        ]
    )
    xs_tab = np.linspace(-0.6, 0.6, 12001)
    s_tab = soil_profile(xs_tab, wh, soil, wave)
    y_und = -r_w * math.cos(soil.entry_angle_rad) - soil.heap_height_m
    lam = soil.lateral_decay_m
    wt = wh.tread_width_m

    def height(x: F64, z: F64) -> F64:
        s = np.interp(x, xs_tab, s_tab)
        zz = np.where(z >= 0, z, np.where(z < -wt, -wt - z, 0.0))
        return y_und + (s - y_und) * np.exp(-zz / lam)

    s_max = float(max(s_tab.max(), y_und)) + 1e-4
    s_min = float(min(s_tab.min(), y_und)) - 1e-4

    # --- face plane
    with np.errstate(divide="ignore", invalid="ignore"):
        t_face = np.where(dz < 0, -c[2] / dz, inf)
    fx_ = c[0] + t_face * dx
    fy_ = c[1] + t_face * dy
    r_face = np.hypot(fx_, fy_)
    t_face = np.where(r_face <= r_w, t_face, inf)

    # --- tread cylinder
    a = dx * dx + dy * dy
    b = 2 * (c[0] * dx + c[1] * dy)
    cc = c[0] ** 2 + c[1] ** 2 - r_w**2
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore", divide="ignore"):
        t_cyl = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    zc = c[2] + t_cyl * dz
    t_cyl = np.where((disc > 0) & (t_cyl > 0) & (zc <= 0) & (zc >= -wt), t_cyl, inf)

    # --- soil: march between the heights s_max and s_min, then refine
    t_soil = np.full((hh, ww), inf)
    down = dy < -1e-6
    ta = np.where(down, (s_max - c[1]) / np.where(down, dy, -1), inf)
    tb = np.where(down, (s_min - c[1]) / np.where(down, dy, -1), inf)
    ta = np.maximum(ta, 0.0)
    tb = np.minimum(tb, 3.0)
    idx = np.flatnonzero(down & (tb > ta))
    if idx.size:
        ta_, tb_ = ta.ravel()[idx], tb.ravel()[idx]
        dx_, dy_, dz_ = dx.ravel()[idx], dy.ravel()[idx], dz.ravel()[idx]
        nst = 16
        prev_t = ta_.copy()
        prev_f = c[1] + ta_ * dy_ - height(c[0] + ta_ * dx_, c[2] + ta_ * dz_)
        hit_t = np.full(idx.size, inf)
        done = prev_f <= 0
        hit_t[done] = ta_[done]
        for i in range(1, nst + 1):
            t = ta_ + (tb_ - ta_) * (i / nst)
            f = c[1] + t * dy_ - height(c[0] + t * dx_, c[2] + t * dz_)
            new = (~done) & (f <= 0)
            if np.any(new):
                t0, t1, f0, f1 = prev_t[new], t[new], prev_f[new], f[new]
                for _ in range(3):  # regula falsi
                    tm = t0 - f0 * (t1 - t0) / np.where(f1 - f0 == 0, -1e-12, f1 - f0)
                    fm = c[1] + tm * dy_[new] - height(c[0] + tm * dx_[new], c[2] + tm * dz_[new])
                    pos = fm > 0
                    t0, f0 = np.where(pos, tm, t0), np.where(pos, fm, f0)
                    t1, f1 = np.where(pos, t1, tm), np.where(pos, f1, fm)
                hit_t[new] = 0.5 * (t0 + t1)
                done |= new
            prev_t, prev_f = t, f
            if done.all():
                break
        t_soil.ravel()[idx] = hit_t

    # --- rocks
    t_rock = np.full((hh, ww), inf)
    rock_id = np.full((hh, ww), -1, dtype=np.int16)
    rock_centres = []
    for j, rk in enumerate(soil.rocks):
        sy = rk.radius_m * rk.flatten
        gy = float(height(np.array([rk.x_m]), np.array([rk.z_m]))[0])
        cen = np.array([rk.x_m, gy + sy * (1.0 - 2.0 * rk.burial), rk.z_m])
        rock_centres.append((cen, rk.radius_m, sy))
        # only rays passing within the bounding sphere
        oc = cen - c
        along = d @ oc
        miss2 = float(oc @ oc) - along * along
        near = (along > 0) & (miss2 < (1.05 * rk.radius_m) ** 2)
        if not near.any():
            continue
        dn_ = d[near] / np.array([rk.radius_m, sy, rk.radius_m])
        o = (c - cen) / np.array([rk.radius_m, sy, rk.radius_m])
        qa = np.einsum("ij,ij->i", dn_, dn_)
        qb = 2 * (dn_ @ o)
        qc = float(o @ o) - 1.0
        qd = qb * qb - 4 * qa * qc
        with np.errstate(invalid="ignore"):
            tr = (-qb - np.sqrt(np.maximum(qd, 0))) / (2 * qa)
        tr = np.where((qd > 0) & (tr > 0), tr, inf)
        sub_t = t_rock[near]
        closer = tr < sub_t
        t_rock[near] = np.where(closer, tr, sub_t)
        rock_id[near] = np.where(closer, j, rock_id[near])

    # --- visible surface: 0 background, 1 face, 2 tread, 3 soil, 4 rock
    stack = np.stack([np.full((hh, ww), 50.0), t_face, t_cyl, t_soil, t_rock])
    kind = np.argmin(stack, axis=0)
    t_hit = np.take_along_axis(stack, kind[None], axis=0)[0]
    t_hit = np.where(np.isfinite(t_hit), t_hit, 50.0)
    p = c + t_hit[..., None] * d  # (H, W, 3)
    px, py, pz = p[..., 0], p[..., 1], p[..., 2]

    # --- normals
    n = np.zeros_like(p)
    n[..., 2] = 1.0  # face
    tread = kind == 2
    n[tread, 0] = px[tread] / r_w
    n[tread, 1] = py[tread] / r_w
    n[tread, 2] = 0.0
    soilm = kind == 3
    if soilm.any():
        e = 2e-4
        xq, zq = px[soilm], pz[soilm]
        gx = (height(xq + e, zq) - height(xq - e, zq)) / (2 * e)
        gz = (height(xq, zq + e) - height(xq, zq - e)) / (2 * e)
        nn = np.column_stack([-gx, np.ones_like(gx), -gz])
        n[soilm] = nn / np.linalg.norm(nn, axis=1, keepdims=True)
    rockm = kind == 4
    for j, (cen, rr, sy) in enumerate(rock_centres):
        m = rockm & (rock_id == j)
        if m.any():
            q = (p[m] - cen) / np.array([rr * rr, sy * sy, rr * rr])
            n[m] = q / np.linalg.norm(q, axis=1, keepdims=True)

    # --- albedo (BGR)
    alb = np.zeros((hh, ww, 3), dtype=np.float64)
    alb[:] = 0.08  # background: far, dark
    face = kind == 1
    if face.any():
        rf = np.hypot(px, py)
        # pixel footprint on the face (radial), for anti-aliased rings
        gry, grx = np.gradient(np.where(face, rf, np.nan))
        fp = np.nan_to_num(np.hypot(grx, gry), nan=1e-4)
        fp = np.clip(fp, 1e-5, 0.01)
        rings = np.asarray(wh.ring_radii_m)
        kk = np.clip(np.searchsorted(rings, rf), 1, len(rings) - 1)
        dist = np.minimum(np.abs(rf - rings[kk - 1]), np.abs(rf - rings[kk]))
        hw = wh.ring_width_m / 2.0
        cover = np.clip((np.minimum(dist + fp / 2, hw) - np.maximum(dist - fp / 2, -hw)) / fp, 0.0, 1.0)
        white = 0.82 + 0.03 * _value_noise(rng, px, py, 0.004)
        val = white * (1 - cover) + 0.05 * cover
        hub = rf < wh.hub_radius_m
        val = np.where(hub, 0.35 + 0.05 * _value_noise(rng, px, py, 0.003), val)
        for bi in range(5):
            ang = 2 * math.pi * bi / 5 + 0.3
            bx, by = 0.6 * wh.hub_radius_m * math.cos(ang), 0.6 * wh.hub_radius_m * math.sin(ang)
            val = np.where(np.hypot(px - bx, py - by) < 0.12 * wh.hub_radius_m, 0.12, val)
        rim_edge = rf > r_w - 0.0005
        val = np.where(rim_edge, 0.3, val)
        fv = np.clip(val, 0, 1)
        alb[face] = fv[face][:, None] * np.array([0.97, 1.0, 1.0])
        if im.dust > 0:
            dn = _value_noise(rng, px, py, 0.0008)
            thr = float(np.quantile(dn[face], 1.0 - im.dust))
            dusty = face & (dn > thr)
            alb[dusty] = soil.albedo * np.array(soil.color_bgr) * 0.9
    alb[tread] = 0.22
    if soilm.any():
        gx_, gz_ = px[soilm], pz[soilm]
        tex = (
            0.22 * _value_noise(rng, gx_, gz_, soil.grain_m)
            + 0.10 * _value_noise(rng, gx_, gz_, 6 * soil.grain_m)
            + 0.08 * _value_noise(rng, gx_, gz_, 0.03)
        )
        peb = _value_noise(rng, gx_, gz_, 1.6 * soil.grain_m)
        tex = tex - 0.25 * (peb > 2.2)  # dark pebbles
        val = np.clip(soil.albedo * (1.0 + tex), 0.02, 1.0)
        alb[soilm] = val[:, None] * np.array(soil.color_bgr)
    if rockm.any():
        ids = rock_id[rockm]
        alb_r = np.array([rk.albedo for rk in soil.rocks])[ids]
        rt = 0.15 * _value_noise(rng, px[rockm], py[rockm] + pz[rockm], 0.002)
        alb[rockm] = np.clip(alb_r * (1 + rt), 0.02, 1)[:, None] * np.array([0.9, 0.93, 0.95])

    # --- light and shadows
    sun = np.asarray(im.sun_direction, dtype=np.float64)
    sun /= np.linalg.norm(sun)
    lit = np.ones((hh, ww))
    pe = p + 1e-5 * n
    for zplane in (0.0, -wt / 2, -wt):
        if abs(sun[2]) < 1e-6:
            continue
        sp = (zplane - pe[..., 2]) / sun[2]
        qx = pe[..., 0] + sp * sun[0]
        qy = pe[..., 1] + sp * sun[1]
        lit = np.where((sp > 1e-5) & (np.hypot(qx, qy) <= r_w) & (kind != 1) & (kind != 2), 0.0, lit)
    for cen, rr, sy in rock_centres:
        sc = np.array([rr, sy, rr])
        # candidates: points whose shadow ray passes within the rock's bounding sphere
        oc = cen - pe
        along = oc @ sun
        miss2 = np.einsum("ijk,ijk->ij", oc, oc) - along * along
        cand = (along > 0) & (miss2 < (1.05 * rr) ** 2) & (kind != 4)
        if not cand.any():
            continue
        o = (pe[cand] - cen) / sc
        dd = sun / sc
        qa = float(dd @ dd)
        qb = 2 * (o @ dd)
        qc = np.einsum("ij,ij->i", o, o) - 1
        qd = qb * qb - 4 * qa * qc
        with np.errstate(invalid="ignore"):
            t2 = (-qb + np.sqrt(np.maximum(qd, 0))) / (2 * qa)
        sub = lit[cand]
        lit[cand] = np.where((qd > 0) & (t2 > 1e-5) & (qc > 1e-9), 0.0, sub)
    if im.body_shadow:
        edge = np.array([math.cos(im.body_shadow_azimuth_rad), 0.0, math.sin(im.body_shadow_azimuth_rad)])
        ns = np.cross(sun, edge)
        ns /= np.linalg.norm(ns) + 1e-12
        sd = p @ ns - im.body_shadow_offset_m
        lit = lit * (1.0 / (1.0 + np.exp(np.clip(-sd / 0.002, -50.0, 50.0))))
    ndl = np.clip(np.einsum("ijk,k->ij", n, sun), 0, None)
    shade = im.ambient + (1 - im.ambient) * ndl * lit
    if im.specular > 0 and face.any():
        view = -d
        hv = view + sun
        hv /= np.linalg.norm(hv, axis=-1, keepdims=True)
        spec = im.specular * np.clip(hv[..., 2], 0, 1) ** 30 * lit
        shade = shade + np.where(face, spec, 0.0)
    radiance = alb * shade[..., None] * im.light_level
    # exposure fixed for L = 1 so that the lit face is ~90 % of full scale
    face_ref = 0.82 * (im.ambient + (1 - im.ambient) * max(0.2, float(sun[2])))
    gain = 0.9 / face_ref
    img = radiance * gain
    # --- optics
    if im.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), im.blur_sigma_px)
    if im.motion_blur_px >= 1.0:
        ln = int(math.ceil(im.motion_blur_px)) | 1
        kern = np.zeros((ln, ln))
        cx0 = ln // 2
        for tt in np.linspace(-im.motion_blur_px / 2, im.motion_blur_px / 2, 4 * ln):
            kern[
                int(round(cx0 + tt * math.sin(im.motion_blur_angle_rad))),
                int(round(cx0 + tt * math.cos(im.motion_blur_angle_rad))),
            ] += 1
        img = cv2.filter2D(img, -1, kern / kern.sum())
    rr2 = ((uu - cam.cx_px) ** 2 + (vv - cam.cy_px) ** 2) / (cam.cx_px**2 + cam.cy_px**2)
    img = img * (1 - im.vignetting * rr2)[..., None]
    # --- sensor: Poisson-Gaussian noise in linear DN, then response and quantisation
    dn = np.clip(img, 0, 1.2) * 255.0
    electrons = rng.poisson(dn / im.shot_noise_gain)
    dn = electrons * im.shot_noise_gain + rng.normal(0.0, im.read_noise_dn, dn.shape)
    lin = np.clip(dn / 255.0, 0, 1)
    out = lin ** (1.0 / im.gamma) if im.gamma != 1.0 else lin
    u8 = np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8)
    if im.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", u8, [cv2.IMWRITE_JPEG_QUALITY, int(im.jpeg_quality)])
        if ok:
            dec = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            if dec is not None:
                u8 = dec
    return np.ascontiguousarray(u8)


# ----------------------------------------------------------------------------- random scenes


CONDITIONS: dict[str, tuple[Any, ...]] = {
    "lighting": (1.0, 0.5, 0.25, 0.1),
    "rocks": ("none", "rocks"),
    "blur": ("sharp", "defocus", "motion"),
}


def _contacts_in_view(scene: WheelScene) -> bool:
    from monitor.sinkage.calibration import project_wheel_points

    calib = scene_calibration(scene)
    r = scene.wheel.radius_m
    pts = []
    for ang in (scene.soil.entry_angle_rad, -scene.soil.exit_angle_rad):
        for rad in (scene.wheel.ring_radii_m[0] * 0.9, r):
            for da in (-0.15, 0.0, 0.15):
                pts.append((rad * math.sin(ang + da), -rad * math.cos(ang + da)))
    uv, s = project_wheel_points(calib.homography, np.array(pts))
    cam = scene.camera
    return bool(
        np.all(s > 0)
        and np.all(uv[:, 0] > 8)
        and np.all(uv[:, 0] < cam.width_px - 9)
        and np.all(uv[:, 1] > 8)
        and np.all(uv[:, 1] < cam.height_px - 9)
    )


def _bgr(v: F64) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def random_scene(
    rng: np.random.Generator,
    *,
    lighting: float | None = None,
    rocks: str | None = None,
    blur: str | None = None,
    geometry: str | None = None,
    width_px: int = 640,
    height_px: int = 480,
) -> WheelScene:
    """A random, physically plausible scene; the named conditions are forced when given."""
    if geometry is None:
        geometry = str(rng.choice(["paper", "paper", "paper", "coarse", "k10", "large"]))
    wh = GEOMETRIES[geometry]
    r = wh.radius_m
    for _ in range(200):
        z_rel = rng.uniform(0.04, 0.40)
        t1 = math.acos(1.0 - z_rel)
        t2 = t1 * rng.uniform(0.2, 0.75)
        z = r * z_rel
        soil = SoilScene(
            entry_angle_rad=t1,
            exit_angle_rad=t2,
            heap_height_m=float(rng.uniform(0.0, 0.25) * z),
            heap_length_m=float(rng.uniform(0.1, 0.3) * r),
            entry_slope=float(rng.uniform(-0.4, 0.4)),
            exit_slope=float(rng.uniform(-0.4, 0.4)),
            rut_rise_m=float(rng.uniform(-0.001, 0.003) * r / 0.08),
            waviness_m=float(rng.uniform(0.0002, 0.0008)),
            lateral_decay_m=float(rng.uniform(0.03, 0.12)),
            albedo=float(rng.uniform(0.3, 0.6)),
            color_bgr=_bgr(np.array([0.55, 0.75, 1.0]) + rng.uniform(-0.1, 0.1, 3)),
            grain_m=float(rng.uniform(0.0004, 0.0012)),
        )
        if not _profile_is_valid(wh, soil):
            continue
        dist = rng.uniform(2.5, 4.0) * r
        az = rng.uniform(-math.radians(40), math.radians(40))
        el = rng.uniform(math.radians(12), math.radians(40))
        target = (float(rng.uniform(-0.1, 0.1) * r), float(-rng.uniform(0.45, 0.7) * r), 0.0)
        pos = (
            target[0] + dist * math.sin(az) * math.cos(el),
            target[1] + dist * math.sin(el),
            dist * math.cos(az) * math.cos(el),
        )
        f = width_px * dist / (rng.uniform(2.2, 2.8) * r)
        cam = CameraSetup(
            width_px=width_px,
            height_px=height_px,
            fx_px=f,
            fy_px=f * rng.uniform(0.99, 1.01),
            cx_px=(width_px - 1) / 2 + rng.uniform(-10, 10),
            cy_px=(height_px - 1) / 2 + rng.uniform(-10, 10),
            position_m=pos,
            look_at_m=target,
            roll_rad=float(rng.uniform(-0.08, 0.08)),
        )
        scene = WheelScene(wheel=wh, camera=cam, soil=soil)
        if _contacts_in_view(scene):
            break
    else:
        raise RuntimeError("could not draw a scene with both contacts in view")
    rk = rocks if rocks is not None else str(rng.choice(CONDITIONS["rocks"]))
    rock_list: list[Rock] = []
    if rk == "rocks":
        for _ in range(int(rng.integers(3, 9))):
            rad = float(rng.uniform(0.03, 0.12) * r)
            for _try in range(20):
                x = float(rng.uniform(-2.0, 2.0) * r)
                zl = float(rng.uniform(-0.3, 1.6) * r)
                # not inside the wheel (its slab plus the rock radius)
                if -wh.tread_width_m - rad < zl < rad and abs(x) < r + rad:
                    continue
                rock_list.append(
                    Rock(
                        x,
                        zl,
                        rad,
                        float(rng.uniform(0.5, 0.9)),
                        float(rng.uniform(0.2, 0.6)),
                        float(rng.uniform(0.2, 0.6)),
                    )
                )
                break
    soil = replace(scene.soil, rocks=tuple(rock_list))
    light = lighting if lighting is not None else float(rng.choice(CONDITIONS["lighting"]))
    bl = blur if blur is not None else str(rng.choice(CONDITIONS["blur"]))
    el_s = rng.uniform(math.radians(25), math.radians(75))
    az_s = rng.uniform(-math.pi, math.pi)
    if rng.random() < 0.8:  # sun mostly on the camera's side of the wheel
        az_s = rng.uniform(-math.radians(70), math.radians(70))
    sun = (math.cos(el_s) * math.sin(az_s), math.sin(el_s), math.cos(el_s) * math.cos(az_s))
    imaging = Imaging(
        light_level=light,
        sun_direction=sun,
        ambient=float(rng.uniform(0.2, 0.45)),
        body_shadow=bool(rng.random() < 0.3),
        body_shadow_offset_m=float(rng.uniform(-0.5, 0.5) * r),
        body_shadow_azimuth_rad=float(rng.uniform(0, math.pi)),
        specular=float(rng.uniform(0.0, 0.25)),
        dust=float(rng.uniform(0.0, 0.02)),
        blur_sigma_px=float(rng.uniform(0.8, 1.6)) if bl == "defocus" else float(rng.uniform(0.0, 0.4)),
        motion_blur_px=float(rng.uniform(2.0, 5.0)) if bl == "motion" else 0.0,
        motion_blur_angle_rad=float(rng.uniform(0, math.pi)),
        vignetting=float(rng.uniform(0.0, 0.3)),
        read_noise_dn=float(rng.uniform(0.8, 2.5)),
        shot_noise_gain=float(rng.uniform(0.2, 0.8)),
        gamma=float(rng.choice([1.0, 2.2])),
        jpeg_quality=int(rng.integers(60, 96)) if rng.random() < 0.8 else None,
    )
    return replace(scene, soil=soil, imaging=imaging, seed=int(rng.integers(0, 2**31 - 1)))


def ground_truth(scene: WheelScene, conditions: dict[str, Any]) -> dict[str, Any]:
    sc = asdict(scene)
    return {
        "sinkage_m": scene.sinkage_m,
        "entry_angle_rad": scene.soil.entry_angle_rad,
        "exit_angle_rad": scene.soil.exit_angle_rad,
        "radius_m": scene.wheel.radius_m,
        "conditions": conditions,
        "scene": sc,
    }


def make_test_set(
    out_dir: str | Path,
    n_per_condition: int,
    seed: int = 0,
    conditions: Sequence[tuple[float, str, str]] | None = None,
    progress: bool = False,
    width_px: int = 640,
    height_px: int = 480,
) -> list[Path]:
    """Render ``n_per_condition`` images for every (lighting, rocks, blur) cell into ``out_dir``.

    Writes ``img_NNNN.png`` (BGR), ``img_NNNN.toml`` (calibration) and ``img_NNNN.json``
    (ground truth and the full scene). Returns the PNG paths.
    """
    import cv2

    from monitor.sinkage.calibration import calibration_to_toml

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    if conditions is None:
        conditions = [
            (lt, rk, bl)
            for lt in CONDITIONS["lighting"]
            for rk in CONDITIONS["rocks"]
            for bl in CONDITIONS["blur"]
        ]
    paths = []
    i = 0
    for lt, rk, bl in conditions:
        for _ in range(n_per_condition):
            scene = random_scene(rng, lighting=lt, rocks=rk, blur=bl, width_px=width_px, height_px=height_px)
            img = render_wheel_image(scene)
            stem = out / f"img_{i:04d}"
            if not cv2.imwrite(str(stem.with_suffix(".png")), img):
                raise OSError(f"cannot write {stem.with_suffix('.png')}")
            calib = scene_calibration(scene)
            cam = scene.camera
            comment = (
                f"rendered by slipmon sim wheel-images (seed {scene.seed}); camera at "
                f"{[round(v, 4) for v in cam.position_m]} m looking at "
                f"{[round(v, 4) for v in cam.look_at_m]} m, f = {cam.fx_px:.1f} px"
            )
            stem.with_suffix(".toml").write_text(calibration_to_toml(calib, comment))
            cond = {
                "lighting": lt,
                "rocks": rk,
                "blur": bl,
                "geometry": next((k for k, g in GEOMETRIES.items() if g == scene.wheel), "custom"),
            }
            stem.with_suffix(".json").write_text(json.dumps(ground_truth(scene, cond), indent=1))
            paths.append(stem.with_suffix(".png"))
            i += 1
            if progress:
                print(f"\r{i}/{len(conditions) * n_per_condition}", end="", flush=True)
    if progress:
        print()
    return paths


# ----------------------------------------------------------------------------- CLI


def _cmd(args: argparse.Namespace) -> int:
    from monitor.cli import CliError

    if args.n < 1:
        raise CliError("--n must be >= 1")
    lights = CONDITIONS["lighting"] if args.lighting is None else tuple(args.lighting)
    for lt in lights:
        if not 0.01 <= lt <= 2.0:
            raise CliError(f"--lighting: {lt} is outside [0.01, 2]")
    conds = [(lt, rk, bl) for lt in lights for rk in CONDITIONS["rocks"] for bl in CONDITIONS["blur"]]
    if not (32 <= args.width <= 8000 and 32 <= args.height <= 8000):
        raise CliError("--width/--height must be in [32, 8000] pixels")
    paths = make_test_set(
        args.out,
        args.n,
        seed=args.seed,
        conditions=conds,
        progress=not args.quiet,
        width_px=args.width,
        height_px=args.height,
    )
    print(f"wrote {len(paths)} images with calibrations and ground truth to {args.out}")
    return 0


def register_sim(sub: Any) -> None:
    """Add ``slipmon sim wheel-images``."""
    p = sub.add_parser(
        "wheel-images", help="render wheel-camera images with sinkage ground truth (for the VSE)"
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--n", type=int, default=10, help="images per (lighting, rocks, blur) condition (default 10)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--width", type=int, default=640, help="image width, px (default 640)")
    p.add_argument("--height", type=int, default=480, help="image height, px (default 480)")
    p.add_argument(
        "--lighting", type=float, nargs="+", default=None, help="light levels L (default 1 0.5 0.25 0.1)"
    )
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd)
