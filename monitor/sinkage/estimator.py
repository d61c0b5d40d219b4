"""Visual sinkage estimator (VSE), after Reina et al. 2006, Sec. III, and beyond it.

The wheel's outer face carries thin black concentric rings on white. A calibrated
camera sees it (obliquely). Soil hides the rings where it covers the face; the VSE
finds the angles at which the soil line meets the rim and turns the entry angle
into sinkage with ``z = R (1 - cos(theta_c))`` (paper eq. 5).

Angle convention (documented in docs/sinkage.md): a wheel-plane angle ``theta`` is
measured at the hub from the downward vertical (-y), positive towards +x (front).
The point at radius r on line theta is ``(r sin(theta), -r cos(theta))``. The
*entry* angle is the front contact (+x side for forward travel), the *exit* angle
the rear contact, both reported as angles from the downward vertical, positive away
from the bottom (entry towards +x, exit towards -x); ``travel_direction = -1``
swaps the sides.

Steps, all vectorised (OpenCV + numpy; no Python loop over pixels or lines):

1. ROI: the annulus holding the rings, sampled along radial lines every
   ``angular_step`` (0.5 deg default; paper 1 deg) by **one** ``cv2.remap`` whose map
   (wheel-plane polar grid -> image pixel through the homography) is built once per
   calibration. Each line holds, for every ring, a window one ring pitch wide.
2. Filtering: a Gaussian across lines (along the rings) against noise, grains and
   pebbles; rings are constant along that direction, soil texture is not.
3. Per line, the paper's adaptive contrast ``C = (L_max - L_min) / 2`` (eq. 6).
   *edges* method (the paper's): edges are counted with a Schmitt trigger of width C
   (every counted edge has a contrast >= C); a line with the full count (2 per ring)
   is "wheel", with fewer "soil"; the contact angle is the wheel/soil transition.
   *rings* method (default, beyond the paper): each ring window is matched against the
   ideal ring profile (normalised cross-correlation, immune to lighting gain and
   shadows) with a detection floor set by the measured noise; motion blur (length and
   direction) and defocus are estimated from the soil-free part of the pattern and ring
   windows the blur smears or inverts are read with blur-matched templates (the ring profile
   convolved with the blur along that line); lines that cannot tell
   soil from lost contrast (no ring seen, soil-free antipode unreadable, ring modulation
   degraded by blur along the line) are "unknown", and long runs of them are barriers.
   Every ring then has its own covered/visible change point over angle (a maximum-sum
   interval over the lines of a side, bracketed by known lines, located where the ring's
   contrast crosses half its visible level). Those transitions are points of the soil
   line in the wheel plane; the outermost few are fitted with a straight line (total
   least squares, one outlier pass), checked to be a plausible soil line, and intersected
   with the rim circle r = R, which gives the contact angles to a fraction of the ring
   pitch instead of the paper's one-pitch resolution; the extrapolation to the rim and a
   hump of the boundary (the silhouette of a mound or rock in front of the face) set part
   of the confidence. A ring's covered arc never spans a long run of lines where that ring
   is seen (a straight soil line covers a ring on one arc); a sliver of soil on one ring is
   read as a chord of that ring (its two ends, or its end and the other end of its arc on
   the exit side); the rings cut on both sides each predict the entry contact, and their
   disagreement (an occluder hiding one side) lowers the confidence. A ring that fades below
   the detection threshold before the soil reaches it (defocus on a foreshortened face) is
   located where its contrast last fell below half its visible level; a soil line that reaches
   into the outermost ring without hiding any ring is read from that ring's contrast dip (its
   closest approach), not from the straight-chord "no soil" bound.
4. Sinkage from the entry angle, a confidence in [0, 1] and a level with a reason.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from monitor.config import ConfigError
from monitor.sinkage.calibration import SinkageCalibration, project_wheel_points
from monitor.status import Level

__all__ = [
    "SinkageEstimate",
    "SinkageAnalysis",
    "VisualSinkageEstimator",
    "estimate_sinkage",
    "estimate_from_bytes",
    "decode_image",
]

F32 = NDArray[np.float32]
# Smallest confidence accepted when only the entry contact was found (exit side unseen).
_ONE_SIDED_MIN_CONF = 0.35
# ... and when the rear side shows no soil over the pattern (shallow exit).
_SHALLOW_EXIT_MIN_CONF = 0.25
# Boundary hump (height above the chord of its end points, % of R) accepted without penalty
# (transition noise, grain-scale waviness of the soil line), and the scale of the penalty.
# Blur model grids: bank of blurred ring templates (box length b, Gaussian sigma g, in ring
# pitches) and the per-frame search (length L px over N_DIR directions, defocus sigma px).
_BLUR_NB, _BLUR_DB = 81, 0.05
_BLUR_NG, _BLUR_DG = 31, 0.02
_BLUR_N_DIR = 12
_BLUR_NL, _BLUR_DL = 10, 1.0
# Blur of the sampling itself (pixel footprint and bilinear interpolation), Gaussian sigma px.
_SAMPLING_SIGMA_PX = 0.45
# A ring window whose box-template response the blur lowers below this fraction (or inverts)
# is read with its blur-matched template instead.
_BOX_MIN_ATTENUATION = 0.3
_BLUR_NSIG, _BLUR_DSIG = 13, 0.2
_HUMP_FREE_PCT_R = 1.0
_HUMP_SCALE_PCT_R = 1.5
# Spread of the entry contacts given by the rings covered on both sides (% R of sinkage)
# accepted without penalty (a bent or sagging soil line), and the scale of the penalty.
_SPREAD_FREE_PCT_R = 6.0
_SPREAD_SCALE_PCT_R = 3.0
# A ring seen on this many consecutive degrees splits its covered arcs (see ``_side``).
_VISIBLE_RUN_DEG = 3.0


@dataclass(frozen=True)
class SinkageEstimate:
    """Result of one frame.

    Attributes
    ----------
    level : Level
        OK / WARN (usable, low confidence or one side only) / ERROR (no estimate).
    reason : str
        Why the level is not OK, or a short note; "" when all is well.
    sinkage_m : float or None
        z = R (1 - cos(entry_angle)), metres; None unless usable.
    entry_angle_rad, exit_angle_rad : float or None
        Contact angles from the downward vertical, radians (see module docstring);
        exit is None when the rear contact was not found.
    confidence : float
        0 (no estimate) .. 1.
    values : Mapping[str, float]
        Diagnostics (contrast and noise in grey levels, rings used, the paper-method
        angle, ...), for logs.
    """

    level: Level
    reason: str
    sinkage_m: float | None
    entry_angle_rad: float | None
    exit_angle_rad: float | None
    confidence: float
    values: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def error(cls, reason: str, values: Mapping[str, float] | None = None) -> SinkageEstimate:
        return cls(Level.ERROR, reason, None, None, None, 0.0, dict(values or {}))

    def to_dict(self) -> dict[str, Any]:
        def f(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "sinkage_m": f(self.sinkage_m),
            "entry_angle_rad": f(self.entry_angle_rad),
            "exit_angle_rad": f(self.exit_angle_rad),
            "confidence": float(self.confidence),
            "level": self.level.name,
            "reason": self.reason,
            "values": {k: f(v) for k, v in self.values.items()},
        }


@dataclass(frozen=True)
class SinkageAnalysis:
    """Intermediate results of one frame, for the debug image and tests.

    ``theta_rad`` (N,) line angles; ``line_valid`` (N,) bool; ``line_class`` (N,) int8:
    1 wheel (all rings seen), 0 soil (fewer), -1 not in the image; ``ring_visible``
    (N, K) bool; ``transitions`` maps "front"/"rear" to an array (K,) of per-ring
    transition angles (NaN where none); ``boundary_xy_m`` maps sides to the (M, 2)
    wheel-plane points used in the rim fit.
    """

    theta_rad: NDArray[np.float64]
    line_valid: NDArray[np.bool_]
    line_class: NDArray[np.int8]
    ring_visible: NDArray[np.bool_]
    transitions: Mapping[str, NDArray[np.float64]]
    boundary_xy_m: Mapping[str, NDArray[np.float64]]


@dataclass(frozen=True)
class _Side:
    angle_rad: float | None
    quality: float
    n_rings: int
    reason: str
    paper_angle_rad: float | None
    points: NDArray[np.float64]
    transitions: NDArray[np.float64]
    # Height of the boundary above the chord of its end points (m; NaN with < 3 points).
    bulge_m: float = float("nan")
    # Per ring (K,): start angle of the covered interval where it begins away from the
    # bottom (a sliver of soil), NaN elsewhere.
    starts: NDArray[np.float64] | None = None
    # The rim fit fell back to flat soil through the outermost point (direction not measured).
    flat_fallback: bool = False
    # Per ring (K,): the covered interval includes the bottom line (theta = 0).
    from_bottom: NDArray[np.bool_] | None = None


class VisualSinkageEstimator:
    """The VSE for one calibration. Construct once (it precomputes the sampling maps),
    then call :meth:`estimate` per frame; the object holds no per-frame state.

    Raises
    ------
    ConfigError
        If the calibration puts the wheel's pattern outside the image or behind the
        camera (the message says which).
    """

    def __init__(self, calib: SinkageCalibration) -> None:
        self.calib = calib
        s = calib.settings
        rings = np.asarray(calib.ring_radii_m, dtype=np.float64)
        self.n_rings = rings.size
        w = calib.ring_width_m
        # Half-width of each ring's window: half the smallest pitch, inside the rim margin.
        half = min(calib.ring_pitch_m / 2.0, rings[0], calib.radius_m - rings[-1])
        n = max(8, int(math.ceil(2.0 * half / s.radial_step_m)))
        self.n_per_ring = n
        offs = half * ((np.arange(n) + 0.5) * 2.0 / n - 1.0)  # (n,) window offsets, m
        tmpl = (np.abs(offs) <= w / 2.0).astype(np.float64)
        if tmpl.sum() < 1 or tmpl.sum() >= n:
            raise ConfigError("pattern: rings too thin for the radial sampling; lower estimator.radial_step_m")
        t = -(tmpl - tmpl.mean())  # dark ring -> positive correlation
        self._tmpl = (t / np.linalg.norm(t)).astype(np.float32)  # (n,) unit, zero mean
        self._tmpl_amp = float(1.0 / np.linalg.norm(t))  # amplitude (DN) per unit correlation * ||x||
        radii = (rings[:, None] + offs[None, :]).reshape(-1)  # (K*n,) ascending
        self.radii_m = radii
        step = s.angular_step_rad
        nl = int(round(s.max_angle_rad / step))
        nl = min(nl, int(math.pi / step) - 1)
        theta = np.arange(-nl, nl + 1, dtype=np.float64) * step  # (N,) analysed lines
        # Reference lines on the upper half (soil-free), 4x coarser, covering the antipodes.
        rstep = 4.0 * step
        nr = int(math.ceil(s.max_angle_rad / rstep))
        theta_ref = math.pi + np.arange(-nr, nr + 1, dtype=np.float64) * rstep
        self.theta_rad = theta
        self.theta_all = theta_all = np.concatenate([theta, theta_ref])
        self.i0 = nl  # index of theta = 0 in theta_rad
        self.n_lines = n_low = theta.size
        self.n_all = theta_all.size
        self._lower = slice(0, n_low)
        self._antipode = n_low + np.clip(np.round(theta / rstep).astype(int) + nr, 0, theta_ref.size - 1)
        xy = np.stack(
            [np.sin(theta_all)[:, None] * radii[None, :], -np.cos(theta_all)[:, None] * radii[None, :]],
            axis=-1,
        )  # (N + Nref, K*n, 2)
        uv, sd = project_wheel_points(calib.homography, xy)
        sl = sd[:n_low]
        if not np.all(np.isfinite(sl)) or not (np.all(sl > 0) or np.all(sl < 0)):
            raise ConfigError(
                "camera.homography: part of the wheel pattern maps behind the camera (projective depth changes sign)"
            )
        sgn = 1.0 if np.all(sl > 0) else -1.0
        wpx, hpx = calib.image_width_px, calib.image_height_px
        with np.errstate(invalid="ignore"):
            inside = (
                (uv[..., 0] >= 0.5)
                & (uv[..., 0] <= wpx - 1.5)
                & (uv[..., 1] >= 0.5)
                & (uv[..., 1] <= hpx - 1.5)
                & np.isfinite(uv[..., 0])
                & (sgn * sd > 0)
            )
        frac_in = float(inside[:n_low].mean())
        if frac_in < 0.02:
            raise ConfigError(
                f"camera.homography: the calibration puts the wheel pattern outside the "
                f"{wpx}x{hpx} image ({100 * frac_in:.1f}% of the ROI inside)"
            )
        low20 = np.abs(theta) <= math.radians(20.0)
        if not inside[:n_low][low20].any():
            raise ConfigError("camera.homography: the bottom of the wheel (|theta| <= 20 deg) is outside the image")
        mx = np.where(inside, uv[..., 0], -10.0).astype(np.float32)
        my = np.where(inside, uv[..., 1], -10.0).astype(np.float32)
        self._map1, self._map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        # Resolution: the ring pitch must span at least min_period_px pixels along the line.
        with np.errstate(invalid="ignore"):
            dpx = np.hypot(*np.moveaxis(np.diff(uv, axis=1), -1, 0)) / np.diff(radii)[None, :]
        self.period_px = (
            np.nan_to_num(np.nanmin(np.where(np.isfinite(dpx), dpx, np.nan), axis=1), nan=0.0) * calib.ring_pitch_m
        )  # (2M,)
        resolved = self.period_px >= s.min_period_px
        # Tangential filter; lines next to the frame edge are invalid as far as it reaches.
        sig = s.smoothing_rad / step
        self._krad = kr = max(1, int(math.ceil(3.0 * sig))) if sig > 0 else 0
        if kr:
            g = np.exp(-0.5 * (np.arange(-kr, kr + 1) / sig) ** 2)
            self._kern: F32 | None = (g / g.sum()).astype(np.float32)
        else:
            self._kern = None
        line_in: NDArray[np.bool_] = np.asarray(inside.all(axis=1), dtype=bool)
        if kr:
            lo_in = line_in[:n_low]
            pad = np.convolve((~lo_in).astype(float), np.ones(2 * kr + 1), mode="same") > 0
            line_in[:n_low] = lo_in & ~pad
        ref_in = line_in[n_low:]
        line_in[n_low:] = ref_in & ~(np.convolve((~ref_in).astype(float), np.ones(3), mode="same") > 0)
        self._ref_kern = np.array([0.25, 0.5, 0.25], np.float32)
        self.line_valid_all = line_in & resolved  # (N + Nref,)
        self.line_valid = self.line_valid_all[:n_low]  # (N,)
        if not self.line_valid[low20].any():
            raise ConfigError(
                "camera: the rings at the bottom of the wheel are not resolved in the image "
                f"(ring pitch spans < {s.min_period_px:g} px)"
            )
        self._init_blur_model(uv, dpx, offs, n_low)
        # Noise reduction by the tangential filter (white noise std factor).
        self._noise_gain = float(np.sqrt(np.sum(self._kern.astype(np.float64) ** 2))) if self._kern is not None else 1.0

    def _init_blur_model(
        self, uv: NDArray[np.float64], dpx: NDArray[np.float64], offs: NDArray[np.float64], n_low: int
    ) -> None:
        """Calibration-only part of the blur model (see :meth:`_fit_blur`).

        Per line and ring window: the radial direction in the image (rad) and the ring pitch
        in pixels along it. A bank of ring-window templates: the ideal ring profile (a
        periodic box of the ring width, by Fourier series) convolved with a box of length b
        (motion blur along the line) and a Gaussian of sigma g (defocus, plus the sampling's
        own blur), b and g in ring pitches, sampled at the window offsets; with each, its
        attenuation as the sharp template measures it (signed: a box longer than one pitch
        inverts the rings) and its own energy relative to the sharp profile.
        """
        pitch = self.calib.ring_pitch_m
        k, n = self.n_rings, self.n_per_ring
        na = uv.shape[0]
        d = np.nan_to_num(dpx, nan=0.0, posinf=0.0, neginf=0.0)
        d = np.concatenate([d, d[:, -1:]], axis=1).reshape(na, k, n)
        self._ppitch = np.maximum(np.median(d, axis=2) * pitch, 1e-3)  # (N + Nref, K) px per pitch
        uvk = np.nan_to_num(uv).reshape(na, k, n, 2)
        duv = uvk[:, :, -1, :] - uvk[:, :, 0, :]
        phi = np.arctan2(duv[..., 1], duv[..., 0])  # (N + Nref, K) image direction of the line
        psi = np.arange(_BLUR_N_DIR) * (math.pi / _BLUR_N_DIR)
        self._blur_psi = psi
        # |cos(phi - psi)| / pitch_px: box length in pitches per pixel of blur, (J, N + Nref, K)
        self._blur_cos = (np.abs(np.cos(phi[None] - psi[:, None, None])) / self._ppitch[None]).astype(np.float32)
        bb = np.arange(_BLUR_NB) * _BLUR_DB  # box length, pitches
        gg = np.arange(_BLUR_NG) * _BLUR_DG  # Gaussian sigma, pitches
        u = offs / pitch  # (n,) sample positions, pitches
        duty = self.calib.ring_width_m / pitch
        hn = np.arange(1, 41, dtype=np.float64)
        cn = 2.0 * np.sin(math.pi * hn * duty) / (math.pi * hn)  # box harmonics
        tf = np.sinc(bb[:, None, None] * hn[None, None, :]) * np.exp(
            -2.0 * math.pi**2 * (gg[None, :, None] * hn[None, None, :]) ** 2
        )  # (NB, NG, H) transfer of the blur at each harmonic
        cosm = np.cos(2.0 * math.pi * hn[:, None] * u[None, :])  # (H, n)
        prof = (tf * cn) @ cosm  # (NB, NG, n) blurred ring profile (1 = ring) about its mean
        prof -= prof.mean(axis=-1, keepdims=True)
        p0 = prof[0, 0]
        nrm = np.linalg.norm(prof, axis=-1)  # (NB, NG)
        tmpl = -prof / np.maximum(nrm, 1e-9)[..., None]  # dark ring -> positive correlation
        self._bank = tmpl.astype(np.float32).reshape(_BLUR_NB * _BLUR_NG, -1)
        self._bank_self = (nrm / float(np.linalg.norm(p0))).reshape(-1)
        t64 = self._tmpl.astype(np.float64)
        self._bank_proj = ((-prof.reshape(-1, prof.shape[-1])) @ t64) / float(-p0 @ t64)
        # Elements of the soil-free pattern the blur is fitted on: reference lines (upper half,
        # every few rings) and lower lines beyond 40 deg from the bottom (every 2 deg, inner third).
        lines, rings = [], []
        rsub = max(1, k // 3)
        for li in range(n_low, na, 2):
            for ri in range(0, k, rsub):
                lines.append(li)
                rings.append(ri)
        lstep = max(1, int(round(math.radians(4.0) / self.calib.settings.angular_step_rad)))
        kin = max(1, min(3, k // 3))
        for li in range(0, n_low, lstep):
            if abs(self.theta_rad[li]) >= math.radians(40.0):
                for ri in range(kin):
                    lines.append(li)
                    rings.append(ri)
        fl = np.asarray(lines, np.intp)
        fr = np.asarray(rings, np.intp)
        self._fit_lines, self._fit_rings = fl, fr
        # Per-frame search tables for those elements (calibration-only): Gaussian index per
        # sigma (S, M), box index per (L, psi) (NL * J, M).
        pp = self._ppitch[fl, fr]
        sig = np.arange(_BLUR_NSIG) * _BLUR_DSIG
        self._fit_ig = np.clip(
            np.rint(np.hypot(sig[:, None], _SAMPLING_SIGMA_PX) / pp[None, :] / _BLUR_DG), 0, _BLUR_NG - 1
        ).astype(np.intp)
        ls = np.arange(_BLUR_NL) * _BLUR_DL
        bl = ls[:, None, None] * self._blur_cos[:, fl, fr][None, :, :]  # (NL, J, M)
        self._fit_ib = (np.clip(np.rint(bl / _BLUR_DB), 0, _BLUR_NB - 1).astype(np.intp) * _BLUR_NG).reshape(
            -1, fl.size
        )
        self._bank_proj32 = self._bank_proj.astype(np.float32)
        self._n_low = n_low
        idx0 = self._bank_index(0.0, 0, 0.0)
        self._self0 = np.maximum(self._bank_self[idx0], 1e-6).astype(np.float32)
        self._proj0 = np.maximum(self._bank_proj[idx0], 1e-6).astype(np.float32)

    def _bank_index(self, length_px: float, psi_j: int, sigma_px: float) -> NDArray[np.intp]:
        """Bank index (N + Nref, K) of every ring window for a blur (L, psi, sigma) in pixels."""
        b = length_px * self._blur_cos[psi_j]
        ib = np.clip(np.rint(b / _BLUR_DB), 0, _BLUR_NB - 1).astype(np.intp)
        g = math.hypot(sigma_px, _SAMPLING_SIGMA_PX) / self._ppitch
        ig = np.clip(np.rint(g / _BLUR_DG), 0, _BLUR_NG - 1).astype(np.intp)
        return np.asarray(ib * _BLUR_NG + ig, dtype=np.intp)

    def _fit_blur(
        self, rel_sharp: F32, valid_all: NDArray[np.bool_]
    ) -> tuple[NDArray[np.intp] | None, NDArray[np.float32], dict[str, float]]:
        """Estimate motion blur (length, direction) and defocus from the ring pattern itself.

        ``rel_sharp`` (N + Nref, K): each ring window's contrast (sharp template, signed)
        relative to its mean level. Data: the soil-free parts of the pattern (reference lines
        on the upper half, lower lines beyond 40 deg from the bottom, inner rings). Model:
        rel = m0 * a(b, g) with a the attenuation from the bank, b = L |cos(phi - psi)| / p and
        g = hypot(sigma, sampling blur) / p, for a blur of L px in image direction psi and a
        defocus of sigma px, p the ring pitch in px along the line at that ring. Least squares,
        m0 in closed form (0 <= m0 <= 2, the largest modulation of dark rings on white), grid
        searches over sigma, then (L, psi), then sigma again.

        Returns the bank index per ring window (None when the frame is sharp enough for the
        box template: every window keeps >= 85 % of its ring energy), each window's ring
        energy relative to the unblurred image, and diagnostics.
        """
        ones = np.ones(rel_sharp.shape, np.float32)
        ok = valid_all[self._fit_lines]
        if np.count_nonzero(ok) < 24:
            return None, ones, {}
        w = ok.astype(np.float32)
        yv = rel_sharp[self._fit_lines, self._fit_rings] * w  # (M,), invalid elements weigh 0
        yy = float(yv @ yv)
        proj = self._bank_proj32

        def cost(a: NDArray[np.float32]) -> NDArray[np.float32]:
            a = a * w
            saa = np.einsum("gm,gm->g", a, a) + 1e-12
            sya = a @ yv
            m0 = np.clip(sya / saa, 0.0, 2.0)
            return np.asarray(yy - 2.0 * m0 * sya + m0 * m0 * saa)

        ig = self._fit_ig  # (S, M)
        s_i = int(np.argmin(cost(proj[ig])))
        c2 = cost(proj[self._fit_ib + ig[s_i][None, :]])
        j2 = int(np.argmin(c2))
        l_best = float(j2 // _BLUR_N_DIR) * _BLUR_DL
        psi_j = j2 % _BLUR_N_DIR
        # Refine the length to half a grid step at that direction, then the defocus again.
        cf = self._blur_cos[psi_j][self._fit_lines, self._fit_rings]  # (M,)
        cand = np.array([l_best, l_best - 0.5 * _BLUR_DL, l_best + 0.5 * _BLUR_DL])
        cand = cand[cand >= 0]
        ibc = np.clip(np.rint(cand[:, None] * cf[None, :] / _BLUR_DB), 0, _BLUR_NB - 1).astype(np.intp) * _BLUR_NG
        jc = int(np.argmin(cost(proj[ibc + ig[s_i][None, :]])))
        l_best = float(cand[jc])
        s_i = int(np.argmin(cost(proj[ibc[jc][None, :] + ig])))
        s_best = s_i * _BLUR_DSIG
        idx = self._bank_index(l_best, psi_j, s_best)
        box = self._bank_proj32[idx] / self._proj0
        info = {
            "blur_length_px": l_best,
            "blur_direction_deg": math.degrees(float(self._blur_psi[psi_j])),
            "defocus_sigma_px": s_best,
        }
        matched = box < _BOX_MIN_ATTENUATION
        if float(box[valid_all].min(initial=1.0)) >= _BOX_MIN_ATTENUATION:
            return None, ones, info
        own = self._bank_self[idx].astype(np.float32) / self._self0
        # Windows the box template still reads keep it; the others get their matched template.
        idx = np.where(matched, idx, -1)
        n_win = int(np.count_nonzero(valid_all)) * self.n_rings
        info["windows_matched_fraction"] = float(np.count_nonzero(matched & valid_all[:, None])) / max(1, n_win)
        return idx, np.where(matched, own, box).astype(np.float32), info

    # ------------------------------------------------------------------ per frame

    def _gray(self, image: Any) -> tuple[NDArray[np.uint8] | None, str]:
        if not isinstance(image, np.ndarray):
            return None, f"image must be a numpy array, got {type(image).__name__}"
        if image.size == 0:
            return None, "empty image"
        if image.dtype == np.uint16:
            return None, "16-bit image: the VSE takes 8-bit images (convert with a known gain first)"
        if image.dtype != np.uint8:
            return None, f"unsupported image dtype {image.dtype}; expected uint8"
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (3, 4)):
            g = image  # colour is converted after the polar resampling (fewer pixels)
        else:
            shape = "x".join(str(d) for d in image.shape)
            return None, f"unsupported image shape {shape}; expected HxW, HxWx1, HxWx3 (BGR) or HxWx4 (BGRA)"
        h, w = g.shape[:2]
        if (w, h) != (self.calib.image_width_px, self.calib.image_height_px):
            return None, (
                f"image is {w}x{h} but the calibration is for {self.calib.image_width_px}x{self.calib.image_height_px}"
            )
        return np.ascontiguousarray(g), ""

    def estimate(self, image: Any, travel_direction: int = 1) -> SinkageEstimate:
        """Estimate sinkage and contact angles from one image.

        Parameters
        ----------
        image : ndarray, shape (H, W) or (H, W, 3|4), uint8
            Grey or BGR(A) frame of the size in the calibration.
        travel_direction : int
            +1 when the wheel rolls towards +x (entry angle on the front side), -1 backwards.

        Returns
        -------
        SinkageEstimate
            Never raises for bad images: an ERROR estimate says what is wrong.
        """
        return self.analyse(image, travel_direction)[0]

    def _paper_lines(
        self, prof: F32, lmax: F32, lmin: F32, c_line: F32, floor: float, valid: NDArray[np.bool_]
    ) -> NDArray[np.bool_]:
        """Paper Sec. III-2: a line is "wheel" when it shows the expected 2K edges of contrast >= C."""
        k = self.n_rings
        hi = (lmax - 0.5 * c_line)[:, None]
        lo = (lmin + 0.5 * c_line)[:, None]
        state = np.where(prof >= hi, 1, np.where(prof <= lo, -1, 0)).astype(np.int8)
        idx = np.where(state != 0, np.arange(state.shape[1])[None, :], 0)
        np.maximum.accumulate(idx, axis=1, out=idx)
        filled = np.take_along_axis(state, idx, axis=1)
        edges = np.count_nonzero((filled[:, 1:] != filled[:, :-1]) & (filled[:, :-1] != 0), axis=1)
        edges[c_line < floor] = 0
        return np.asarray((edges >= 2 * k - 1) & valid, dtype=bool)

    def analyse(
        self, image: Any, travel_direction: int = 1, compare_paper: bool = False
    ) -> tuple[SinkageEstimate, SinkageAnalysis | None]:
        """Like :meth:`estimate`, also returning the intermediate :class:`SinkageAnalysis`.

        ``compare_paper`` also runs the paper's edge-count classification (always run when
        ``settings.method == "edges"``); its angles land in ``values`` (``paper_*``).
        """
        if travel_direction not in (1, -1):
            return SinkageEstimate.error(f"travel_direction must be +1 or -1, got {travel_direction!r}"), None
        gray, why = self._gray(image)
        if gray is None:
            return SinkageEstimate.error(why), None
        s = self.calib.settings
        k, n = self.n_rings, self.n_per_ring
        raw = cv2.remap(gray, self._map1, self._map2, cv2.INTER_LINEAR)  # (N + Nref, K*n[, C]) uint8
        if raw.ndim == 3:
            raw = cv2.cvtColor(raw, cv2.COLOR_BGR2GRAY if raw.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
        valid_all = self.line_valid_all
        valid = self.line_valid
        nlow = self.n_lines
        rlow = raw[:nlow]
        # Noise: tangential differences of the raw samples (the rings are constant along lines),
        # robust (median) via a histogram; ROI contrast from the 1st and 99th percentiles.
        pair = valid[1:] & valid[:-1]
        if not pair.any():
            return SinkageEstimate.error("wheel out of frame: no complete radial line in the image"), None
        dif = cv2.absdiff(rlow[1:], rlow[:-1])[pair]
        noise_dn = float(1.4826 * _hist_quantile(dif, (0.5,))[0] / math.sqrt(2.0))
        rv = rlow[valid]
        p_lo, p_hi = _hist_quantile(rv, (0.01, 0.99))
        roi_contrast = float(p_hi - p_lo)
        ones = np.ones(1, np.float32)
        if self._kern is not None:
            prof = cv2.sepFilter2D(rlow, cv2.CV_32F, ones, self._kern, borderType=cv2.BORDER_REFLECT)
        else:
            prof = rlow.astype(np.float32)
        pref = cv2.sepFilter2D(raw[nlow:], cv2.CV_32F, ones, self._ref_kern, borderType=cv2.BORDER_REFLECT)
        prof_all = np.concatenate([prof, pref])
        lmax_all = prof_all.max(axis=1)
        lmin_all = prof_all.min(axis=1)
        c_all = 0.5 * (lmax_all - lmin_all)  # paper eq. (6), per line
        lmax, lmin, c_line = lmax_all[:nlow], lmin_all[:nlow], c_all[:nlow]
        floor = max(s.min_contrast_dn, 4.0 * noise_dn * self._noise_gain * self._tmpl_amp)
        vals: dict[str, float] = {
            "contrast_dn": roi_contrast,
            "noise_dn": noise_dn,
            "contrast_floor_dn": floor,
            "mean_level_dn": float(rv.mean()),
        }
        if roi_contrast < 2.0 * s.min_contrast_dn or p_hi < 3.0 * s.min_contrast_dn:
            return SinkageEstimate.error(
                f"image too dark or flat: ROI contrast {roi_contrast:.1f} grey levels", vals
            ), None

        # --- paper: Schmitt-trigger edge count with contrast C along each line
        if s.method == "edges" or compare_paper:
            wheel_line = self._paper_lines(np.asarray(prof, np.float32), lmax, lmin, c_line, floor, valid)
        else:
            wheel_line = None

        # --- rings: matched filter per ring window, all round the wheel
        # Window statistics as matrix products (the template is zero-mean, so <x, t> is
        # already <x - mean, t>; the centred norm from the sums of x and x^2).
        wflat = prof_all.reshape(self.n_all * k, n)
        ones_n = np.ones(n, np.float32)
        wsum = (wflat @ ones_n).reshape(self.n_all, k)
        wsq = ((wflat * wflat) @ ones_n).reshape(self.n_all, k)
        corr = (wflat @ self._tmpl).reshape(self.n_all, k)  # (2M, K): <x - mean, t>
        wmean = wsum / n
        norm = np.sqrt(np.maximum(wsq - wsum * wmean, 0.0)) + 1e-6
        wmean = np.maximum(wmean, 1.0)
        # Blur estimated from the soil-free part of the pattern; when it is significant, every
        # line is read with its own blur-matched template (the ideal ring profile convolved
        # with the blur along that line's radial direction, from the bank) instead of the box.
        bidx, a_win, binfo = self._fit_blur(corr * self._tmpl_amp / wmean, valid_all)
        vals.update(binfo)
        if bidx is not None:
            mw = bidx >= 0
            tl = self._bank[bidx[mw]]  # (W, n) matched templates of the windows that need one
            corr[mw] = np.einsum("wn,wn->w", wflat.reshape(self.n_all, k, n)[mw], tl)
            # Expected ring contrast on each line relative to a sharp image (1 without blur).
            a_self = a_win.mean(axis=1)
        else:
            a_self = a_win[:, 0]
        ncc = corr / norm
        amp = corr * self._tmpl_amp  # least-squares ring contrast, DN (gap - ring), as blurred
        vis_all = (ncc >= s.match_threshold) & (amp >= np.maximum(floor, 0.25 * c_all)[:, None])
        vis_all &= valid_all[:, None]
        # Ring modulation relative to the local brightness (immune to shadows and light level):
        # the best visible ring of each line against what the blur model predicts for that
        # line (the pattern's typical sharp modulation times the line's blur attenuation). A
        # line far below it (blur the model does not explain, glare) cannot tell hidden from
        # covered and is "degraded"; so is a line where the blur leaves a ring too little
        # contrast to stand out of the noise (a hidden ring there is no evidence of soil).
        rel = amp / wmean
        rel_line = np.where(vis_all, rel, 0.0).max(axis=1)  # (N + Nref,)
        full = valid_all & (vis_all.sum(axis=1) >= max(2, (3 * k) // 4))
        degraded = np.zeros(self.n_all, dtype=bool)
        if np.count_nonzero(full) >= 10:
            rel_ref = float(np.median(rel_line[full] / np.maximum(a_self[full], 1e-3)))
            exp_rel = rel_ref * a_self
            degraded = valid_all & (rel_line < 0.45 * exp_rel)
            if bidx is not None:
                nv = vis_all.sum(axis=1)
                bright = np.where(vis_all, wmean, 0.0).sum(axis=1) / np.maximum(nv, 1)
                degraded |= valid_all & (nv > 0) & (exp_rel * bright < 2.5 * floor)
            vals["ring_modulation_ref"] = rel_ref
        vis = vis_all[:nlow]
        amp_all = amp
        amp = amp[:nlow]
        # Soil-free reference: where the opposite line (upper half) is in view but shows
        # few rings (motion blur along that axis, glare, a rock), a hidden ring says nothing.
        anti = self._antipode
        ref_bad = valid_all[anti] & (vis_all[anti].mean(axis=1) < 0.5)
        # A line with no ring visible at all carries no boundary (soil beyond the innermost
        # ring, or rings unresolved / occluded): unknown rather than evidence of soil.
        known = valid & ~ref_bad & vis.any(axis=1) & ~degraded[:nlow]
        vals["lines_degraded_fraction"] = float(np.count_nonzero(degraded[:nlow]) / max(1, valid.sum()))
        vals["lines_unknown_fraction"] = float(np.count_nonzero(valid & ref_bad) / max(1, valid.sum()))
        n_valid = int(valid.sum())
        frac_pattern = float(np.count_nonzero(vis.sum(axis=1) >= max(1, k // 2)) / max(1, n_valid))
        vals["pattern_lines_fraction"] = frac_pattern
        if frac_pattern < 0.05 or np.count_nonzero(vis[:, 0]) < 0.05 * n_valid:
            p95 = float(np.percentile(amp[valid], 95))
            vals["ring_contrast_p95_dn"] = p95
            if p95 < 2.0 * floor and roi_contrast < 40.0:
                return SinkageEstimate.error(
                    f"image too dark: ring contrast {p95:.1f} grey levels below {2 * floor:.1f}", vals
                ), None
            return SinkageEstimate.error("pattern not found in the ROI (check the calibration)", vals), None

        sides: dict[str, _Side] = {}
        for name, sign in (("front", 1), ("rear", -1)):
            sides[name] = self._side(sign, vis, wheel_line, valid, known, amp / floor)
        entry_name, exit_name = ("front", "rear") if travel_direction == 1 else ("rear", "front")
        en, ex = sides[entry_name], sides[exit_name]
        if s.method == "rings":
            en = sides[entry_name] = self._join_sliver(en, ex, 1 if entry_name == "front" else -1)
        vals.update(
            {
                "rings_entry": float(en.n_rings),
                "rings_exit": float(ex.n_rings),
                "quality_entry": en.quality,
                "quality_exit": ex.quality,
            }
        )
        if en.paper_angle_rad is not None:
            vals["paper_entry_angle_rad"] = en.paper_angle_rad
            vals["paper_sinkage_m"] = self.calib.radius_m * (1.0 - math.cos(en.paper_angle_rad))
        if ex.paper_angle_rad is not None:
            vals["paper_exit_angle_rad"] = ex.paper_angle_rad
        analysis = SinkageAnalysis(
            theta_rad=self.theta_rad,
            line_valid=valid,
            line_class=np.where(
                valid, (wheel_line if wheel_line is not None else vis.all(axis=1)).astype(np.int8), -1
            ).astype(np.int8),
            ring_visible=vis,
            transitions={nm: sd.transitions for nm, sd in sides.items()},
            boundary_xy_m={nm: sd.points for nm, sd in sides.items()},
        )
        if s.method == "edges":
            a_en, a_ex = en.paper_angle_rad, ex.paper_angle_rad
        else:
            a_en, a_ex = en.angle_rad, ex.angle_rad
        r = self.calib.radius_m
        no_soil = en.reason == "no soil" and ex.reason == "no soil"
        if no_soil:
            # Soil below the whole pattern: the soil line stays outside the outer edge of the
            # outermost ring, r_e. Modelled as a straight chord at distance >= r_e from the hub
            # whose rear contact is not ahead of bottom-dead-centre (exit angle >= 0), the entry
            # angle lies in [0, 2 acos(r_e / R)]: report the middle of that sinkage interval.
            r_e = self.calib.ring_radii_m[-1] + 0.5 * self.calib.ring_width_m
            half_ang = math.acos(min(1.0, r_e / r))
            # "No soil" is a claim about the bottom of the pattern: it must have been read there.
            near = np.abs(self.theta_rad) <= max(math.radians(20.0), 2.0 * half_ang)
            n_near = int(np.count_nonzero(near))
            read_frac = float(np.count_nonzero(known & near)) / float(max(1, n_near))
            vals["bottom_read_fraction"] = read_frac
            if read_frac < 0.8:
                return SinkageEstimate.error(
                    f"no soil boundary found, but only {100 * read_frac:.0f}% of the lines near the "
                    "bottom are readable (blur, glare or out of frame)",
                    vals,
                ), analysis
            zmax = r * (1.0 - math.cos(min(math.pi / 2, 2.0 * half_ang)))
            dip = self._outer_ring_dip(amp_all, vis_all, near) if s.method == "rings" else None
            if dip is not None:
                # Soil hides no ring but reaches into the outermost one: its contrast, relative to
                # its inner neighbour's, falls below half of what the soil-free lines show. By the
                # half-level convention of the transitions the soil line is then inside that
                # ring's centre, where the straight-chord bound above does not hold (a soil line
                # that sags below its chord). The dip's deepest line is the soil line's closest
                # approach to the hub, the foot of the chord; its depth q gives the distance, the
                # ring's visible width: rho = r_K - w/2 + q w. The chord meets the rim at
                # foot + acos(rho / R) on the entry side.
                q, th_dip = dip
                w_r = self.calib.ring_width_m
                rho = self.calib.ring_radii_m[-1] - 0.5 * w_r + q * w_r
                ang = travel_direction * th_dip + math.acos(min(1.0, rho / r))
                z = r * (1.0 - math.cos(ang))
                vals["outer_ring_dip_ratio"] = q
                vals["outer_ring_dip_deg"] = math.degrees(th_dip)
                conf = 0.3 * min(1.0, frac_pattern / 0.5)
                return SinkageEstimate(
                    Level.WARN,
                    f"no ring hidden, but the outermost ring's contrast falls to {100 * q:.0f} % at "
                    f"{math.degrees(th_dip):.1f} deg: soil line at its closest approach there, chord to the rim",
                    z,
                    ang,
                    None,
                    conf,
                    vals,
                ), analysis
            z = 0.5 * zmax
            ang = math.acos(1.0 - z / r)
            half_pct = 100.0 * z / r
            conf = min(0.8, max(0.15, 0.8 * (1.0 - half_pct / 10.0))) * min(1.0, frac_pattern / 0.5)
            vals["sinkage_upper_bound_m"] = zmax
            level = Level.OK if half_pct <= 4.0 and conf >= 0.4 else Level.WARN
            return SinkageEstimate(
                level,
                f"no soil over the pattern: sinkage below {zmax * 1e3:.1f} mm, reported mid-range",
                z,
                ang,
                None,
                conf,
                vals,
            ), analysis
        if a_en is None:
            why = en.reason if s.method == "rings" else "no wheel/soil line transition (edges method)"
            if why == "no soil":
                deg = 100.0 * vals.get("lines_degraded_fraction", 0.0)
                why = (
                    "no soil boundary on the entry side although the exit side has one "
                    f"(entry side unreadable: blur, glare or occlusion; {deg:.0f}% of lines degraded)"
                )
            return SinkageEstimate.error(f"entry contact not found: {why}", vals), analysis
        z = r * (1.0 - math.cos(a_en))
        if s.method == "rings":
            vals["entry_flat_fallback"] = float(en.flat_fallback)
            split = _split_ring(en, ex)
            if split is not None:
                # A straight soil line cuts a ring once: one covered arc about its foot point.
                # Covered arcs on both sides, detached from the bottom with the ring seen in
                # between, mean a soil line about tangent to the pattern (or a spurious arc):
                # its direction, hence the contact, is not determined by the rings.
                vals["rejected_sinkage_m"] = float(z)
                return SinkageEstimate.error(
                    f"entry contact not determined: ring {split + 1} is covered in two separate arcs, "
                    "either side of a visible bottom (soil line about tangent to the pattern)",
                    vals,
                ), analysis
        spread = self._chord_spread_pct_r(en, ex) if s.method == "rings" else None
        if en.points.shape[0] >= 3:
            vals["entry_fit_rms_pct_r"] = 100.0 * _tls_rms(en.points) / r
        if spread is not None:
            vals["chord_spread_pct_r"] = spread
        contrast_term = min(1.0, max(0.0, (roi_contrast / floor - 2.0) / 6.0))
        conf = en.quality * min(1.0, (en.n_rings + 1.0) / 4.0) * contrast_term
        if s.method == "rings" and en.points.shape[0]:
            # Extrapolation from the outermost observed boundary point to the rim: the soil
            # line may bend in the unobserved band (bow wave), so the sinkage uncertainty grows
            # with the angle spanned, ~ R sin(theta) * d_theta; rings outside that point whose
            # transition was not seen (unresolved, unreadable) widen the band.
            th_out, r_out, span = _outermost_point(en.points, 1 if entry_name == "front" else -1)
            n_missing = int(np.count_nonzero(np.asarray(self.calib.ring_radii_m) > r_out + 1e-9))
            vals["entry_boundary_span_deg"] = math.degrees(span)
            sigma_pct = 35.0 * math.sin(max(a_en, 0.0)) * max(0.0, a_en - th_out)
            vals["extrapolation_deg"] = math.degrees(max(0.0, a_en - th_out))
            vals["rings_beyond_boundary"] = float(n_missing)
            vals["extrapolation_sinkage_pct_r"] = sigma_pct
            if n_missing >= 3 or sigma_pct > 4.0:
                vals["rejected_sinkage_m"] = float(z)
                return SinkageEstimate.error(
                    f"entry contact not observed: soil line extrapolated {math.degrees(a_en - th_out):.1f} deg "
                    f"past the outermost readable ring ({n_missing} rings beyond it unread)",
                    vals,
                ), analysis
            conf *= math.exp(-((sigma_pct / 6.0) ** 2)) * math.exp(-((n_missing / 4.0) ** 2))
        bulge_pct = 100.0 * en.bulge_m / r if math.isfinite(en.bulge_m) else 0.0
        vals["entry_bulge_pct_r"] = bulge_pct
        hump = bulge_pct > _HUMP_FREE_PCT_R
        if hump:
            # A soil line on the face is straight or bends up towards the entry contact (bow
            # wave). A boundary that humps above the chord of its end points is the silhouette
            # of something in front of the face (a mound of soil, a rock) that hides the face's
            # own soil line and contact, by an unknown amount: the confidence falls with the hump.
            conf *= math.exp(-(((bulge_pct - _HUMP_FREE_PCT_R) / _HUMP_SCALE_PCT_R) ** 2))
        inconsistent = spread is not None and spread > _SPREAD_FREE_PCT_R
        if inconsistent and spread is not None:
            # The rings cut by the soil line on both sides each give the entry contact of a
            # straight soil line; where they disagree by more than a bent soil line explains, the
            # outer rings are hidden on one side by something else (a rock in front of the face).
            conf *= math.exp(-(((spread - _SPREAD_FREE_PCT_R) / _SPREAD_SCALE_PCT_R) ** 2))
        # A rear side with no soil over the pattern is information (a shallow exit, common
        # for a driving wheel), not a failure; a rear side that could not be read is a warning
        # sign for the whole frame (blur, glare, low light).
        exit_unread = a_ex is None and ex.reason != "no soil"
        if a_ex is None:
            conf *= 0.7 if exit_unread else 0.85
        conf = float(min(1.0, max(0.0, conf)))
        reasons = []
        level = Level.OK
        if a_ex is None:
            reasons.append(f"exit contact not found: {ex.reason}")
            level = Level.WARN
        one_sided_min = _ONE_SIDED_MIN_CONF if exit_unread else _SHALLOW_EXIT_MIN_CONF
        if conf < 0.15 or (a_ex is None and conf < one_sided_min):
            vals["rejected_sinkage_m"] = float(z)
            if hump and bulge_pct > _HUMP_FREE_PCT_R + _HUMP_SCALE_PCT_R:
                return SinkageEstimate.error(
                    f"entry contact hidden: the ring boundary humps {bulge_pct:.1f} % R above a "
                    "straight soil line (soil mound or rock in front of the face?)",
                    vals,
                ), analysis
            if inconsistent and spread is not None and spread > _SPREAD_FREE_PCT_R + 0.5 * _SPREAD_SCALE_PCT_R:
                return SinkageEstimate.error(
                    f"soil line inconsistent between the sides: the rings cut on both sides give entry "
                    f"contacts {spread:.1f} % R of sinkage apart (occluder in front of the face?)",
                    vals,
                ), analysis
            if a_ex is None and conf >= 0.15:
                return SinkageEstimate.error(
                    f"unreliable estimate: exit contact not found ({ex.reason}) and entry confidence {conf:.2f}",
                    vals,
                ), analysis
            return SinkageEstimate.error(f"unreliable estimate (confidence {conf:.2f})", vals), analysis
        if hump and bulge_pct > _HUMP_FREE_PCT_R + 0.5 * _HUMP_SCALE_PCT_R:
            reasons.append(f"ring boundary humps {bulge_pct:.1f} % R (occluder in front of the face?)")
        if conf < 0.4:
            reasons.append(f"low confidence {conf:.2f}")
            level = Level.WARN
        return SinkageEstimate(
            level,
            "; ".join(reasons),
            float(z),
            float(a_en),
            None if a_ex is None else float(a_ex),
            conf,
            vals,
        ), analysis

    def _side(
        self,
        sign: int,
        vis: NDArray[np.bool_],
        wheel_line: NDArray[np.bool_] | None,
        valid: NDArray[np.bool_],
        known: NDArray[np.bool_],
        snr: NDArray[np.float32],
    ) -> _Side:
        """Transitions and contact angle on one side (sign +1 front, -1 rear)."""
        s = self.calib.settings
        i0 = self.i0
        if sign > 0:
            v = vis[i0:]
            sn = snr[i0:]
            wl = None if wheel_line is None else wheel_line[i0:]
            mp = valid[i0:]
            m = known[i0:]
            th = self.theta_rad[i0:]
        else:
            v = vis[i0::-1]
            sn = snr[i0::-1]
            wl = None if wheel_line is None else wheel_line[i0::-1]
            mp = valid[i0::-1]
            m = known[i0::-1]
            th = -self.theta_rad[i0::-1]
        mf = m.astype(np.float32)
        nside = v.shape[0]
        step = self.calib.settings.angular_step_rad
        amax = min(nside, int(round(math.radians(45.0) / step)))
        nmin = max(3, int(round(math.radians(2.0) / step)))
        # Soil covers a line from the rim inwards: a ring counts as covered only where every
        # ring outside it is hidden too; a hidden ring with a visible ring outside it is no
        # evidence either way (noise, a pebble, dust) and gets no weight.
        hidden = ~v
        covered = np.logical_and.accumulate(hidden[:, ::-1], axis=1)[:, ::-1]
        # Per ring: the covered interval [a, b) of lines that best explains covered/visible
        # (maximum-sum interval of +1 covered / -1 visible), starting within 45 deg of the bottom.
        g = (covered.astype(np.float32) - v.astype(np.float32)) * mf[:, None]
        # A long run of unknown lines (unreadable or unresolved rings, out of frame) is a
        # barrier: a covered interval must not bridge it (its end would be anywhere in it).
        gap = max(2, int(round(math.radians(2.0) / step)))
        idx1 = np.arange(nside)
        prev_k = np.maximum.accumulate(np.where(m, idx1, -1))
        next_k = np.minimum.accumulate(np.where(m, idx1, nside)[::-1])[::-1]
        barrier = ~m & (next_k - prev_k - 1 > gap)
        g[barrier] = -float(nside)
        # A straight soil line covers each ring on one arc: a long run of lines on which a
        # ring is clearly seen is a barrier for that ring (two covered arcs separated by it
        # are the soil line and an occluder in front of the face, e.g. the bow wave's
        # silhouette seen from a low camera ahead of the wheel; they must not be joined).
        vrun = max(gap, int(round(math.radians(_VISIBLE_RUN_DEG) / step)))
        g[_long_runs(v & m[:, None], vrun)] = -float(nside)
        a_k, b_k, val_k = _best_interval(g, amax)
        # Paper (edges): the same on the line classes (soil = fewer edges than expected).
        paper = None
        if wl is not None:
            gl = ((1.0 - 2.0 * wl.astype(np.float32)) * mp.astype(np.float32))[:, None]
            pa, pb, pv = _best_interval(gl, amax)
            if pv[0] >= nmin and 0 < pb[0] < nside and self._edge_ok(mp, int(pb[0])):
                paper = float(0.5 * (th[pb[0] - 1] + th[pb[0]]))
        kk = self.n_rings
        cols = np.arange(kk)
        win = max(4, int(round(math.radians(8.0) / step)))
        soil = val_k >= nmin
        buried = soil & (b_k >= nside)
        # Vectorised over rings: agreement with the step model in a window round each
        # transition, the rings' detection margin just after it, the frame edge test.
        z1 = np.zeros((1, kk), np.float32)
        mk = m[:, None].astype(np.float32)
        vm = v.astype(np.float32) * mk
        c_vis = np.concatenate([z1, np.cumsum(vm, axis=0)])
        c_hid = np.concatenate([z1, np.cumsum(covered.astype(np.float32) * mk, axis=0)])
        c_snr = np.concatenate([z1, np.cumsum(np.minimum(sn, 4.0) * vm, axis=0)])
        c_m = np.concatenate([[0.0], np.cumsum(m.astype(np.float32))])
        bb = np.minimum(b_k, nside - 1)
        lo = np.maximum(a_k, bb - win)
        hi = np.minimum(nside, bb + win)
        agree = (c_hid[bb, cols] - c_hid[lo, cols]) + (c_vis[hi, cols] - c_vis[bb, cols])
        denom = np.maximum(1.0, (c_m[bb] - c_m[lo]) + (c_m[hi] - c_m[bb]))
        nvis = c_vis[hi, cols] - c_vis[bb, cols]
        snr_j = np.where(nvis > 0, (c_snr[hi, cols] - c_snr[bb, cols]) / np.maximum(nvis, 1.0), 0.0)
        # Rings only just detectable after the transition make a weak one (lost contrast, not soil).
        qual = agree / denom * np.clip((snr_j - 1.0) / 2.0, 0.0, 1.0)
        kr = max(2, self._krad)
        elo = np.maximum(0, b_k - kr)
        ehi = b_k + kr
        edge_ok = (ehi <= nside) & ((c_m[np.minimum(ehi, nside)] - c_m[elo]) >= (np.minimum(ehi, nside) - elo))
        # The transition must be bracketed tightly: the last known covered line before b and
        # the first visible line at b at most ``gap`` lines apart (a transition inside a run of
        # unknown lines - unresolved or unreadable rings - could be anywhere in that run).
        idx_n = np.arange(nside)[:, None]
        last_cov = np.maximum.accumulate(np.where(covered & m[:, None], idx_n, -1), axis=0)
        first_vis = np.minimum.accumulate(np.where(v & m[:, None], idx_n, nside)[::-1], axis=0)[::-1]
        lc = last_cov[np.maximum(bb - 1, 0), cols]
        fv = first_vis[bb, cols]
        bracket_ok = (lc >= 0) & (fv < nside) & (fv - lc <= gap)
        edge_ok &= bracket_ok
        good = soil & (b_k < nside) & (b_k > 0) & edge_ok & (qual >= 0.3)

        # Sub-line, threshold-free location: where the ring's matched-filter amplitude crosses
        # half its level on the visible side (normalised per ring, so a faint ring at low light
        # or under blur is located as well as a bright one; the detection threshold only found
        # the neighbourhood). Searched within +-hw lines of the coarse transition.
        hw = max(2, int(round(math.radians(3.0) / step)))
        offs = np.arange(-hw, hw + 1)
        wi = np.clip(bb[None, :] + offs[:, None], 0, nside - 1)  # (2hw+1, K)
        a_w = sn[wi, cols[None, :]]
        ok_w = m[wi]
        vis_side = (offs[:, None] >= 0) & ok_w
        a_vis = np.where(vis_side, a_w, 0.0).sum(axis=0) / np.maximum(vis_side.sum(axis=0), 1)
        half = 0.5 * a_vis
        below = (a_w < half[None, :]) & ok_w & (offs[:, None] <= hw // 2)
        j_lo = np.where(below.any(axis=0), (below * (offs[:, None] + hw + 1)).max(axis=0) - 1, -1)
        j_hi = np.minimum(j_lo + 1, 2 * hw)
        jl = np.maximum(j_lo, 0)
        a0 = a_w[jl, cols]
        a1 = a_w[j_hi, cols]
        frac = np.clip((half - a0) / np.where(a1 - a0 > 1e-6, a1 - a0, 1e-6), 0.0, 1.0)
        pos = wi[jl, cols] + frac * (wi[j_hi, cols] - wi[jl, cols])
        refined = (j_lo >= 0) & (j_hi > j_lo) & (a_vis > 0) & ok_w[j_hi, cols]
        pos = np.where(refined, pos, bb - 0.5)
        # A ring that keeps more than half its visible level for longer than the window before
        # the coarse transition was not covered there, only below the detection threshold (faded
        # by blur or shade, or partly covered): the soil line reaches its centre where the level
        # last fell below half, further back along the covered interval.
        far = ~below.any(axis=0) & (a_vis > 0) & good
        if np.any(far):
            for j in np.flatnonzero(far).tolist():  # the rings concerned (few)
                # Last line before the window (index <= b - hw - 1, inside the interval) where the
                # level is below half, all lines after it known; the crossing lies just after it.
                a0, b0 = int(a_k[j]), int(bb[j]) - hw
                if b0 <= a0:
                    continue
                hit = np.flatnonzero((sn[a0:b0, j] < half[j]) & m[a0:b0])
                if hit.size == 0:
                    continue
                jb = a0 + int(hit[-1])
                jb1 = min(jb + 1, nside - 1)
                if c_m[bb[j]] - c_m[jb1] < bb[j] - jb1:
                    continue
                lo_v, hi_v = float(sn[jb, j]), float(sn[jb1, j])
                pos[j] = jb + min(1.0, max(0.0, (float(half[j]) - lo_v) / max(hi_v - lo_v, 1e-6)))
        th_at = np.interp(pos, np.arange(nside), th)
        trans = np.where(good, th_at, np.nan)
        alo = np.maximum(0, a_k - kr)
        ahi = a_k + kr
        a_ok = (a_k > 0) & (ahi <= nside) & ((c_m[np.minimum(ahi, nside)] - c_m[alo]) >= (np.minimum(ahi, nside) - alo))
        aa = np.clip(a_k, 1, nside - 1)
        starts = np.where(good & a_ok, 0.5 * (th[aa - 1] + th[aa]), np.nan)
        if not soil.any():
            return _Side(None, 0.0, 0, "no soil", paper, np.zeros((0, 2)), trans)
        use = np.flatnonzero(np.isfinite(trans))
        if use.size == 0:
            cand = soil & (b_k < nside) & (b_k > 0)
            if buried.any() and not cand.any():
                why = "soil covers the rings up to the largest line angle (wheel buried or out of range)"
            elif np.any(cand & edge_ok):
                why = "rings too faint or blurred at the contact (low light, blur or glare)"
            elif cand.any():
                why = "contact out of frame or among unresolved lines"
            else:
                why = "no consistent wheel/soil transition"
            return _Side(None, 0.0, 0, why, paper, np.zeros((0, 2)), trans)
        use = use[-s.fit_rings :]  # outermost covered rings
        radii = np.asarray(self.calib.ring_radii_m)[use]
        ang = trans[use]
        pts = np.column_stack([sign * radii * np.sin(ang), -radii * np.cos(ang)])
        if use.size < 3:
            # A sliver of soil: the interval starts are points of the same soil line.
            st = np.flatnonzero(np.isfinite(starts))
            st = st[-s.fit_rings :]
            if st.size:
                rs = np.asarray(self.calib.ring_radii_m)[st]
                pts = np.vstack([pts, np.column_stack([sign * rs * np.sin(starts[st]), -rs * np.cos(starts[st])])])
        angle, q_fit, pts_used, flat_fb = self._rim_intersection(pts, sign)
        if angle is not None and pts_used.shape[0] >= 2:
            # Evidence across lines: the fitted soil line must be a soil surface. (a) Not aimed
            # at the hub: a boundary segment that runs radially (transitions of several rings at
            # one angle: an occluder's edge, glare) is not a soil line, which meets the rim at
            # two contacts, distance R cos((theta1 + theta2) / 2) >~ R/3 from the hub. (b) Where
            # the fit is supported (from its innermost point to the contact), it must not cover
            # rings that are seen.
            cen = pts_used.mean(axis=0)
            dxy = pts_used - cen
            sxx, syy, sxy = float(dxy[:, 0] @ dxy[:, 0]), float(dxy[:, 1] @ dxy[:, 1]), float(dxy[:, 0] @ dxy[:, 1])
            phi = 0.5 * math.atan2(2.0 * sxy, sxx - syy)  # principal axis (closed form, 2x2)
            nrm = np.array([-math.sin(phi), math.cos(phi)])
            dist = float(nrm @ cen)
            if dist < 0:
                nrm, dist = -nrm, -dist
            ang_used = np.arctan2(sign * pts_used[:, 0], -pts_used[:, 1])
            lo_a = float(ang_used.min()) - math.radians(3.0)
            hi_a = float(angle)
            sel = (th >= lo_a) & (th <= hi_a) & m
            n_bad = n_pred = 0
            if np.any(sel):
                rk = np.asarray(self.calib.ring_radii_m)[None, :]
                thv = th[sel][:, None]
                proj = sign * float(nrm[0]) * rk * np.sin(thv) - float(nrm[1]) * rk * np.cos(thv)
                under = proj > dist + 1.5 * self.calib.ring_pitch_m
                n_pred = int(np.count_nonzero(under))
                n_bad = int(np.count_nonzero(under & v[sel]))
            if dist < self.calib.radius_m / 3.0 or (n_bad > 5 and n_bad > 0.25 * n_pred):
                return _Side(
                    None,
                    0.0,
                    0,
                    "no soil line explains the ring boundary (occluder in front of the face?)",
                    paper,
                    pts_used,
                    trans,
                )
        q = float(np.mean(qual[use])) * q_fit
        return _Side(
            angle,
            q,
            int(pts_used.shape[0]),
            "" if angle is not None else "rim fit failed",
            paper,
            pts_used,
            trans,
            _boundary_bulge(pts_used),
            starts,
            flat_fb,
            good & (a_k == 0),
        )

    def _join_sliver(self, en: _Side, ex: _Side, sign: int) -> _Side:
        """Second point for a one-point sliver on the entry side, from the same ring's arc.

        When soil covers only one ring on the entry side and that ring's covered arc runs
        through the bottom, the arc's other end is a second point of the same straight soil
        line: the ring's transition on the exit side, or, when the exit side shows no soil,
        the bottom itself (half a line step behind it, where the ring is seen again). The
        chord through the two ends replaces the flat-soil guess through the single point.
        """
        if en.angle_rad is None or not en.flat_fallback or en.points.shape[0] != 1 or en.from_bottom is None:
            return en
        fin = np.flatnonzero(np.isfinite(en.transitions))
        if fin.size != 1 or not bool(en.from_bottom[fin[0]]):
            return en
        j = int(fin[0])
        rj = float(self.calib.ring_radii_m[j])
        if np.isfinite(ex.transitions[j]) and ex.from_bottom is not None and bool(ex.from_bottom[j]):
            th2 = -float(ex.transitions[j])  # the exit side's angle, on the entry side's axis
        elif ex.reason == "no soil":
            th2 = -0.5 * self.calib.settings.angular_step_rad
        else:
            return en
        p2 = np.array([[sign * rj * math.sin(th2), -rj * math.cos(th2)]])
        pts = np.vstack([en.points, p2])
        angle, q_fit, used, flat_fb = self._rim_intersection(pts, sign)
        if angle is None or flat_fb:
            return en
        return dataclasses.replace(
            en,
            angle_rad=angle,
            quality=en.quality / 0.6 * q_fit,
            n_rings=int(used.shape[0]),
            points=used,
            flat_fallback=False,
        )

    def _outer_ring_dip(
        self, amp_all: NDArray[np.float32], vis_all: NDArray[np.bool_], near: NDArray[np.bool_]
    ) -> tuple[float, float] | None:
        """Depth and angle of the outermost ring's contrast dip near the bottom, or None.

        The outermost ring's contrast relative to its inner neighbour's on the same line (same
        light, about the same blur) is normalised by its median over every line where both are
        seen (the soil-free pattern dominates), smoothed over 2 deg; lines where either is not
        seen keep the median. Returns ``(q, theta)`` for the lowest value q < 0.5 over the
        lines ``near`` the bottom (N,), q clipped to [0, 1], and theta (rad) the middle of the
        run of lines below 0.5 around it; None when the ring keeps at least half its contrast
        everywhere there, or with too few lines.
        """
        k = self.n_rings
        both = vis_all[:, k - 1] & vis_all[:, k - 2]
        if np.count_nonzero(both) < 10:
            return None
        ratio = amp_all[:, k - 1] / np.maximum(amp_all[:, k - 2], 1e-6)
        ref = float(np.median(ratio[both]))
        if ref <= 0:
            return None
        low = np.where(both[: self.n_lines], ratio[: self.n_lines], ref) / ref
        nb = max(1, int(round(math.radians(2.0) / self.calib.settings.angular_step_rad))) + 1
        sm = np.convolve(low, np.ones(nb) / nb, mode="same")
        sm = np.where(near, sm, np.inf)
        i = int(np.argmin(sm))
        if not sm[i] < 0.5:
            return None
        # The foot of the chord: the middle of the run of lines below half around the deepest
        # one (its ends are where the soil line crosses the ring's centre, like a sliver's).
        below = sm < 0.5
        lo = i - int(np.argmin(below[i::-1])) + 1 if not below[: i + 1].all() else 0
        hi = i + int(np.argmin(below[i:])) - 1 if not below[i:].all() else below.size - 1
        return float(min(1.0, max(0.0, sm[i]))), float(0.5 * (self.theta_rad[lo] + self.theta_rad[hi]))

    def _chord_spread_pct_r(self, en: _Side, ex: _Side, n_use: int = 3) -> float | None:
        """Spread (% R of sinkage) of the entry contacts that the rings covered on both sides give.

        A ring whose covered arc runs from the exit-side transition to the entry-side one is
        cut by a straight soil line as a chord: foot angle n = (t_en - t_ex) / 2, distance
        d = r cos((t_en + t_ex) / 2) from the hub, entry contact n + acos(d / R). Over the
        outermost ``n_use`` such rings these agree for a straight soil line; an occluder that
        hides the outer rings on one side only (a rock in front of the face) makes them differ.
        """
        both = np.flatnonzero(np.isfinite(en.transitions) & np.isfinite(ex.transitions))
        if both.size < 2:
            return None
        both = both[-n_use:]
        r = self.calib.radius_m
        rk = np.asarray(self.calib.ring_radii_m)[both]
        te, tx = en.transitions[both], ex.transitions[both]
        d = rk * np.cos(0.5 * (te + tx))
        th1 = 0.5 * (te - tx) + np.arccos(np.clip(d / r, -1.0, 1.0))
        z = 1.0 - np.cos(th1)
        return float(100.0 * (z.max() - z.min()))

    def _edge_ok(self, m: NDArray[np.bool_], i: int) -> bool:
        """Lines around index i are all inside the image (the transition is not at the frame edge)."""
        kr = max(2, self._krad)
        lo, hi = max(0, i - kr), i + kr
        return hi <= m.size and bool(m[lo:hi].all())

    def _rim_intersection(
        self, pts: NDArray[np.float64], sign: int
    ) -> tuple[float | None, float, NDArray[np.float64], bool]:
        """Fit a line to soil-boundary points (wheel plane) and intersect it with r = R.

        Total least squares (principal axis of the points, closed form), one pass of
        outlier rejection; the contact is the intersection furthest towards this side.
        Falls back to flat soil through the outermost point when the fit is unusable: a
        single point, a line that misses the rim, or one whose contact lies further from
        its nearest point than any line heading outwards from it can reach (the tangent
        length ``sqrt(R^2 - rho^2)`` from radius rho, or more than ``acos(rho / R)`` past
        the outermost point). The last value is True for the fallback.
        """
        r = self.calib.radius_m
        pitch = self.calib.ring_pitch_m
        pl = [(float(x), float(y)) for x, y in pts]

        def flat(
            p: tuple[float, float], q: float, used: list[tuple[float, float]]
        ) -> tuple[float, float, NDArray[np.float64], bool]:
            return math.acos(min(1.0, max(-1.0, -p[1] / r))), q, np.array(used), True

        if len(pl) == 1:
            return flat(pl[0], 0.6, pl)
        used = pl
        for _ in range(2):
            n = len(used)
            cx = sum(p[0] for p in used) / n
            cy = sum(p[1] for p in used) / n
            sxx = sum((p[0] - cx) ** 2 for p in used)
            syy = sum((p[1] - cy) ** 2 for p in used)
            sxy = sum((p[0] - cx) * (p[1] - cy) for p in used)
            phi = 0.5 * math.atan2(2.0 * sxy, sxx - syy)  # principal axis
            dx, dy = math.cos(phi), math.sin(phi)
            res = [-(p[0] - cx) * dy + (p[1] - cy) * dx for p in used]
            if n >= 4:
                med = sorted(res)[n // 2]
                mad = sorted(abs(v - med) for v in res)[n // 2]
                lim = max(3.0 * 1.4826 * mad, 0.25 * pitch)
                keep = [p for p, v in zip(used, res, strict=True) if abs(v) <= lim]
                if 3 <= len(keep) < n:
                    used = keep
                    continue
            break
        rms = math.sqrt(sum(v * v for v in res) / len(res))
        q_fit = math.exp(-((rms / (0.5 * pitch)) ** 2))
        outer = max(used, key=lambda p: math.hypot(*p))
        b = cx * dx + cy * dy
        disc = b * b - (cx * cx + cy * cy - r * r)
        if disc < 0:
            return flat(outer, 0.5 * q_fit, used)
        sq = math.sqrt(disc)
        cands = [(cx + t * dx, cy + t * dy) for t in (-b - sq, -b + sq)]
        p = max(cands, key=lambda c: math.atan2(sign * c[0], -c[1]))
        near = min(used, key=lambda u: math.hypot(u[0] - p[0], u[1] - p[1]))
        # Geometric reach of a line heading outwards from a boundary point at radius rho:
        # at most the tangent length to the rim, at most acos(rho / R) of angle past it.
        rho = math.hypot(*near)
        reach = max(4.0 * (r - rho), math.sqrt(max(r * r - rho * rho, 0.0))) + 2.0 * pitch
        if math.hypot(p[0] - near[0], p[1] - near[1]) > reach:
            return flat(outer, 0.5 * q_fit, used)
        ang = math.atan2(sign * p[0], -p[1])
        angs = [math.atan2(sign * u[0], -u[1]) for u in used]
        past = max(math.radians(15.0), math.acos(min(1.0, math.hypot(*outer) / r)) + math.radians(1.0))
        if ang > max(angs) + past or ang < min(angs) - math.radians(15.0):
            return flat(outer, 0.5 * q_fit, used)
        return float(ang), q_fit, np.array(used), False


def _split_ring(en: _Side, ex: _Side, min_gap_rad: float = math.radians(2.0)) -> int | None:
    """Index of the one ring both sides read when it is covered in two separate arcs (one per
    side, each starting away from the bottom, the ring visible over at least ``min_gap_rad``
    between them), or None. Only slivers count: a side that reads the boundary on two or
    more rings measures its own soil line (a sagging soil line cuts inner rings twice)."""
    if en.starts is None or ex.starts is None or en.angle_rad is None or ex.angle_rad is None:
        return None
    if np.count_nonzero(np.isfinite(en.transitions)) != 1 or np.count_nonzero(np.isfinite(ex.transitions)) != 1:
        return None
    both = np.isfinite(en.starts) & np.isfinite(ex.starts) & np.isfinite(en.transitions) & np.isfinite(ex.transitions)
    with np.errstate(invalid="ignore"):
        both &= (np.nan_to_num(en.starts) + np.nan_to_num(ex.starts)) >= min_gap_rad
    idx = np.flatnonzero(both)
    return int(idx[-1]) if idx.size else None


def _long_runs(mask: NDArray[np.bool_], min_len: int) -> NDArray[np.bool_]:
    """Per column of ``mask`` (N, K), the elements inside runs of True at least ``min_len`` long."""
    n = mask.shape[0]
    idx = np.arange(n)[:, None]
    # Start index of the current run (last False before, + 1), end of the run (next False).
    last_false = np.maximum.accumulate(np.where(~mask, idx, -1), axis=0)
    next_false = np.minimum.accumulate(np.where(~mask, idx, n)[::-1], axis=0)[::-1]
    return np.asarray(mask & (next_false - last_false - 1 >= min_len), dtype=bool)


def _outermost_point(pts: NDArray[np.float64], sign: int) -> tuple[float, float, float]:
    """Angle (rad, on the side ``sign``) and radius (m) of the boundary point the rim
    extrapolation starts from, and the boundary's angular span (rad).

    Of the points (M, 2) on the outermost radius (a sliver's start and end lie on one ring)
    the one furthest towards the contact, i.e. the largest angle on that side.
    """
    rr = np.hypot(pts[:, 0], pts[:, 1])
    th = np.arctan2(sign * pts[:, 0], -pts[:, 1])
    outer = rr >= rr.max() - 1e-9
    return float(th[outer].max()), float(rr.max()), float(th.max() - th.min())


def _tls_rms(pts: NDArray[np.float64]) -> float:
    """RMS perpendicular distance (m) of points (M, 2) from their total-least-squares line."""
    d = pts - pts.mean(axis=0)
    ev = np.linalg.eigvalsh(d.T @ d)  # ascending; the smallest is the residual sum of squares
    return float(math.sqrt(max(float(ev[0]), 0.0) / pts.shape[0]))


def _boundary_bulge(pts: NDArray[np.float64]) -> float:
    """Largest height (m) of an interior boundary point above the chord from the innermost to the
    outermost point (wheel-plane up = +y); > 0 for a hump, NaN with fewer than 3 points."""
    if pts.shape[0] < 3:
        return float("nan")
    rr = np.hypot(pts[:, 0], pts[:, 1])
    p = pts[np.argsort(rr)]
    a, b = p[0], p[-1]
    d = b - a
    ln = float(np.hypot(*d))
    if ln <= 0:
        return float("nan")
    nrm = np.array([-d[1], d[0]]) / ln
    if nrm[1] < 0:
        nrm = -nrm
    return float(np.max((p[1:-1] - a) @ nrm))


def _hist_quantile(a: NDArray[np.uint8], qs: tuple[float, ...]) -> list[float]:
    """Quantiles of uint8 data via one 256-bin histogram (exact for integer data)."""
    h = cv2.calcHist([np.ascontiguousarray(a).reshape(-1, 1)], [0], None, [256], [0, 256]).ravel()
    c = np.cumsum(h)
    return [float(np.searchsorted(c, q * c[-1])) for q in qs]


def _best_interval(g: NDArray[np.float32], amax: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float32]]:
    """Per column of ``g`` (N, K), the interval [a, b) with the largest sum, a <= amax.

    Returns ``a`` (K,), ``b`` (K,) and the sum (K,). Vectorised prefix-sum form of
    the maximum-subarray problem.
    """
    n, k = g.shape
    p = np.concatenate([np.zeros((1, k), np.float32), np.cumsum(g, axis=0)])  # (N+1, K)
    cm = np.minimum.accumulate(p, axis=0)
    lim_idx = np.minimum(np.arange(n + 1), amax)
    val = p - cm[lim_idx]
    b = np.argmax(val, axis=0)
    vbest = val[b, np.arange(k)]
    lim = np.minimum(b, amax)
    pm = np.where(np.arange(n + 1)[:, None] <= lim[None, :], p, np.inf)
    a = np.argmin(pm, axis=0)
    return a, b, vbest


@lru_cache(maxsize=16)
def _cached(calib: SinkageCalibration) -> VisualSinkageEstimator:
    return VisualSinkageEstimator(calib)


def estimate_sinkage(image: Any, calib: SinkageCalibration, travel_direction: int = 1) -> SinkageEstimate:
    """Function form of :meth:`VisualSinkageEstimator.estimate` (the estimator is cached per calibration).

    A calibration that puts the wheel outside the image gives an ERROR estimate, as does
    anything that is not a :class:`SinkageCalibration`; OpenCV or numeric failures on odd
    input are caught and reported as ERROR too (the daemon must never die on a frame).
    """
    if not isinstance(calib, SinkageCalibration):
        return SinkageEstimate.error(f"calib must be a SinkageCalibration, got {type(calib).__name__}")
    try:
        est = _cached(calib)
    except ConfigError as e:
        return SinkageEstimate.error(f"bad calibration: {e}")
    try:
        return est.estimate(image, travel_direction)
    except (cv2.error, ValueError, FloatingPointError, MemoryError) as e:
        return SinkageEstimate.error(f"estimation failed on this frame: {type(e).__name__}: {str(e)[:160]}")


def decode_image(payload: bytes | bytearray | memoryview) -> tuple[NDArray[Any] | None, str]:
    """Decode a PNG/JPEG payload as stored (no EXIF rotation, bit depth kept).

    Returns ``(image, "")`` or ``(None, reason)``; never raises on corrupt data.
    """
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        return None, f"payload must be bytes, got {type(payload).__name__}"
    if len(payload) == 0:
        return None, "empty payload"
    buf = np.frombuffer(payload, dtype=np.uint8)
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    except cv2.error as e:
        return None, f"cannot decode image: {str(e).strip().splitlines()[-1][:120]}"
    if img is None:
        return None, "cannot decode image (not a PNG/JPEG, or truncated)"
    return np.asarray(img), ""


def estimate_from_bytes(
    payload: bytes | bytearray | memoryview, calib: SinkageCalibration, travel_direction: int = 1
) -> SinkageEstimate:
    """Decode an encoded frame (PNG/JPEG bytes, e.g. a Zenoh payload) and estimate.

    Never raises on corrupt or unsupported data: returns an ERROR estimate with a reason.
    """
    img, why = decode_image(payload)
    if img is None:
        return SinkageEstimate.error(why)
    return estimate_sinkage(img, calib, travel_direction)
