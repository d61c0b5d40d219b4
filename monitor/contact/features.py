"""Impact segmentation and DWT features (2024 paper, Sec. 4.4).

Pipeline for one impact: tare the F/T channels on the samples just before contact, align the IMU
(400 Hz) to the F/T time base (200 Hz), find the contact segment from the z force
(automatic detector replacing the paper's manual marking), decompose each of the 12
channels with db4 over five levels (PyWavelets ``wavedec``), concatenate the detail
coefficients (cD5, cD4, ..., cD1) and zero-pad to a common N: an M x N matrix, M = 12.

IMU alignment: a 2-sample moving average (the anti-alias filter of a 2:1 decimation) then
linear interpolation at the F/T time stamps; both sensors are on one clock (the paper's
software synchronisation), so only the rates differ.

Segments longer than ``max_segment`` samples (the driving wheel's 3-revolution period at
low speed, up to ~26 s) are block-averaged by the smallest integer factor that makes them
fit; foot impacts (~1 s) are never decimated. This bounds N (see docs/contact.md).

Extension (documented in docs/contact.md): the detail coefficients remove the steady levels of
force, torque and rates, and block averaging squeezes the long wheel segments, so the matrix
can carry ``STATS_COLS`` extra columns: ``SEGMENT_STATS_COLS`` of segment-level statistics
computed on the full-rate segment (:func:`segment_stats`): per channel, the means and time
integrals over the two phases split at the detected force maximum (state 1 -> 2, state 2 -> 3),
the value at that maximum, the standard deviation and the first time moment; plus the segment's
log duration and the two phase durations; then ``STRAPDOWN_COLS`` of a strapdown velocity
estimate from the IMU (:func:`strapdown_stats`, 2026-12-12): gyro-integrated attitude, gravity
referenced on the pre-contact samples, the velocity change through the entry (the carriage's
forward speed V that the foot loses) and the foot's travel to state 2.
:func:`contact_features` returns ``[details (N) | statistics (STATS_COLS)]``, then, for the
readout only, the release block (12, RELEASE_COLS) of :func:`segment_impact_release`: the F/T and
IMU samples around the supporting force's zero crossing (:func:`release_window`, v11) and, in
row ``PITCH_ROW``, the soil shear read from the integrated gyro through the leg's pitch
compliance with the physical stable-slippage estimate built from it (:func:`release_pitch`, v12).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pywt
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "CHANNELS",
    "FT_CHANNELS",
    "IMU_CHANNELS",
    "WAVELET",
    "LEVELS",
    "DEFAULT_MAX_SEGMENT",
    "STATS_COLS",
    "SEGMENT_STATS_COLS",
    "STRAPDOWN_COLS",
    "STRAPDOWN_PRE_SAMPLES",
    "STRAPDOWN_GUARD_SAMPLES",
    "STRAPDOWN_REST_S",
    "STRAPDOWN_HORIZON_S",
    "TARE_SAMPLES",
    "TARE_GUARD_SAMPLES",
    "SegmentError",
    "Segment",
    "RawImpact",
    "align_imu",
    "find_segment",
    "tare_window",
    "segment_impact",
    "segment_impact_pre",
    "segment_impact_release",
    "release_window",
    "RELEASE_COLS",
    "RELEASE_OFFSETS",
    "RELEASE_CHANNELS",
    "release_pitch",
    "PITCH_ROW",
    "PITCH_NAMES",
    "PITCH_STIFFNESS_N_RAD",
    "feature_length",
    "dwt_features",
    "impact_features",
    "force_peak_index",
    "segment_stats",
    "strapdown_velocity",
    "strapdown_stats",
    "contact_features",
    "StreamingSegmenter",
]

FT_CHANNELS: tuple[str, ...] = ("fx_n", "fy_n", "fz_n", "tx_n_m", "ty_n_m", "tz_n_m")
IMU_CHANNELS: tuple[str, ...] = ("wx_rad_s", "wy_rad_s", "wz_rad_s", "ax_m_s2", "ay_m_s2", "az_m_s2")
CHANNELS: tuple[str, ...] = FT_CHANNELS + IMU_CHANNELS
WAVELET = "db4"
LEVELS = 5
DEFAULT_MAX_SEGMENT = 320
SEGMENT_STATS_COLS = 8  # segment-level statistics of the 12 channels (see segment_stats)
STRAPDOWN_COLS = 2  # the strapdown velocity block (see strapdown_stats)
STATS_COLS = SEGMENT_STATS_COLS + STRAPDOWN_COLS  # statistics columns appended to each row
STRAPDOWN_PRE_SAMPLES = 30  # constant-velocity reference window before contact (150 ms at 200 Hz)
STRAPDOWN_GUARD_SAMPLES = 4  # samples before the detected start that are integrated, not reference (20 ms)
STRAPDOWN_REST_S = (0.1, 0.3)  # the rest (stance) window after the force peak [s]
STRAPDOWN_HORIZON_S = 1.2  # the strapdown quantities end at most this long after the force peak [s]
RELEASE_OFFSETS = (-5, 3)  # the release window: samples k-5 .. k+2 around the F_z zero crossing k (see release_window)
RELEASE_CHANNELS = (0, 1, 2, 4, 9, 11)  # its channels: F_x, F_y, F_z, T_y, a_x, a_z (the others are zero)
RELEASE_COLS = RELEASE_OFFSETS[1] - RELEASE_OFFSETS[0] + 1  # the release block: 8 window columns + 1 (crossing)
PITCH_ROW = 7  # the release block's gyro-y row (zero in v11) holds the pitch quantities (v12, see release_pitch)
PITCH_NAMES: tuple[str, ...] = (
    "kx_d2_n",  # k_x D2 [N]: the physical estimate (release first / crossing first, hedged)
    "kx_d2_release_first_n",  # k_x D2 if the contact is lost before the world-vertical force reaches zero [N]
    "kx_d2_crossing_n",  # k_x D2 if the world-vertical force reaches zero first (uphill, cohesion) [N]
    "lead_s",  # how long that crossing precedes the release [s] (0: no crossing)
    "shear_state2_n",  # s_x at the detected state 2 [N]
    "grade_load_n",  # N(t2) tan(alpha_x) [N]
    "hold_n",  # s_x extrapolated to N = 0: what cohesion holds at the release [N]
    "grade_rad",  # alpha_x, the grade along the motion from the stance's forces [rad]
    "crossing",  # 1.0 when the crossing precedes the release, else 0.0
)
PITCH_STIFFNESS_N_RAD = 400.0  # the leg's pitch compliance: soil shear per radian of foot pitch [assumed, as simulated]
PITCH_LINE_BOUNDARIES = 4  # gyro-sample boundaries before the release jump on which s_x is fitted against N
PITCH_FIT_SAMPLES = 3  # F/T samples before the release block on which N(t) is fitted (a line)
PITCH_MIN_GRADE_RAD = 0.022  # |alpha_x| below this (1.3 deg) is level: no crossing before the release
PITCH_LEAD_SURE_S = 0.6e-3  # a crossing that leads the release by more than this is taken (see release_pitch)
PITCH_LEAD_SPLIT_S = 0.3e-3  # ... between 0 and PITCH_LEAD_SURE_S: the midpoint, or the likelier case
PITCH_HEDGE_GAP_N = 3.8  # the midpoint when the two cases differ by less than this (1.9 mm at k_x = 2 kN/m)
_RELEASE_ROWS = np.array(RELEASE_CHANNELS)
MIN_SEGMENT = 16  # fewer contact samples than this (80 ms at 200 Hz) is not an impact
TARE_SAMPLES = 20  # the F/T tare window: this many samples (100 ms at 200 Hz) ...
TARE_GUARD_SAMPLES = 4  # ... ending this many samples (20 ms) before the detected contact start
_FIXED_POINT_SCAN = 3  # earlier self-consistent starts looked for (find_segment)
_BASELINE_SAMPLES = 20  # the detector's first pass tares on the record's first samples (100 ms)


class SegmentError(ValueError):
    """The impact cannot be segmented (no contact, too short, bad samples); the message says why."""


@dataclass(frozen=True)
class Segment:
    """Contact segment [start, end) in F/T samples, and the tare it used."""

    start: int
    end: int
    threshold_n: float
    tare: tuple[float, ...]


@dataclass(frozen=True)
class RawImpact:
    """One impact's raw samples: ``ft`` (n, 6) at ``ft_t_s``, ``imu`` (m, 6) at ``imu_t_s`` (seconds)."""

    ft: NDArray[np.float64]
    ft_t_s: NDArray[np.float64]
    imu: NDArray[np.float64]
    imu_t_s: NDArray[np.float64]


def _check(arr: ArrayLike, name: str, cols: int) -> NDArray[np.float64]:
    a = np.asarray(arr, dtype=float)
    if a.ndim != 2 or a.shape[1] != cols:
        raise ValueError(f"{name}: expected shape (n, {cols}), got {a.shape}")
    return a


def _check_raw(arr: ArrayLike, name: str, cols: int) -> NDArray[np.floating[Any]]:
    """:func:`_check`, but a float32 array is kept as it is (its values are exact as float64;
    each use converts what it reads, so no copy of the whole record is made)."""
    a: NDArray[np.floating[Any]] = np.asarray(arr)  # no copy of an ndarray; a subclass (np.matrix) becomes one
    if a.dtype not in (np.float32, np.float64):
        a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != cols:
        raise ValueError(f"{name}: expected shape (n, {cols}), got {a.shape}")
    return a


def align_imu(ft_t_s: ArrayLike, imu_t_s: ArrayLike, imu: ArrayLike) -> NDArray[np.float64]:
    """IMU samples at the F/T stamps, shape (n, 6): 2-tap mean, then linear interpolation.

    F/T stamps outside the IMU record take the nearest IMU value (edge hold).
    """
    ft_t = np.asarray(ft_t_s, dtype=float)
    it = np.asarray(imu_t_s, dtype=float)
    im = _check(imu, "imu", 6)
    _check_imu_stamps(it, im)
    return _align_into(np.empty((ft_t.shape[0], 6)), ft_t, it, im)


def _check_imu_stamps(it: NDArray[np.float64], im: NDArray[np.floating[Any]]) -> None:
    if it.shape != (im.shape[0],):
        raise ValueError(f"imu_t_s: expected shape ({im.shape[0]},), got {it.shape}")
    if im.shape[0] < 2:
        raise SegmentError("too few IMU samples (need >= 2)")
    if (it[1:] - it[:-1] <= 0).any():  # np.diff(it) <= 0
        raise SegmentError("IMU time stamps must increase")


def _align_into(
    out: NDArray[np.float64], ft_t: NDArray[np.float64], it: NDArray[np.float64], im: NDArray[np.floating[Any]]
) -> NDArray[np.float64]:
    """:func:`align_imu` on checked arrays, written into ``out`` (n, 6) (a view is fine). The same
    ``np.interp`` per channel, on contiguous channel rows (the same floats, fewer copies)."""
    imt = np.ascontiguousarray(im.T, dtype=float)
    sm = 0.5 * (imt[:, 1:] + imt[:, :-1])
    st = 0.5 * (it[1:] + it[:-1])
    for c in range(6):
        out[:, c] = np.interp(ft_t, st, sm[c])
    return out


def _align_rows(
    full: NDArray[np.float64],
    ft_t: NDArray[np.float64],
    it: NDArray[np.float64],
    im: NDArray[np.floating[Any]],
    r0: int,
    r1: int,
) -> bool:
    """:func:`_align_into` on the rows [r0, r1) of ``full`` only (the other IMU rows: NaN), for
    increasing F/T stamps ``ft_t``; False (nothing written) where that is not sure to give the
    same floats as the whole record's alignment.

    ``np.interp`` gives each stamp the value of the interval of the IMU midpoints that holds it
    (the same formula whichever part of the midpoints it is given, as long as that part holds
    the interval, and its edge values where the stamp lies outside all of them), so it is given
    the midpoints from the interval of the first stamp to the one after the last stamp's. Its
    slopes are computed one way when it has fewer points than stamps and another way otherwise:
    the part is used only where both the whole record and the part have more points than stamps."""
    n = full.shape[0]
    lxp = im.shape[0] - 1
    if lxp <= n:
        return False
    st = 0.5 * (it[1:] + it[:-1])
    xs = ft_t[r0:r1]
    a = max(0, int(st.searchsorted(xs[0], side="right")) - 1)
    b = min(lxp, int(st.searchsorted(xs[-1], side="right")) + 1)
    if b - a <= r1 - r0:
        return False
    imt = np.ascontiguousarray(im[a : b + 1].T, dtype=float)
    sm = 0.5 * (imt[:, 1:] + imt[:, :-1])
    sts = st[a:b]
    out = full[:, 6:]
    out[:r0] = np.nan
    out[r1:] = np.nan
    for c in range(6):
        out[r0:r1, c] = np.interp(xs, sts, sm[c])
    return True


def _detect(
    f: NDArray[np.float64],
    tare: float,
    sigma: float,
    min_threshold_n: float,
    noise_factor: float,
    first: int = 0,
    onset: tuple[int, int] | None = None,
) -> Segment:
    """Contact [start, end) in the z force ``f`` tared by ``tare`` with noise ``sigma`` (one
    pass), looked for from sample ``first`` on (the start of the tare window: what comes
    before it is not part of this record's idle level). ``onset``: its :func:`_onset`, if known."""
    thr = max(min_threshold_n, noise_factor * sigma)
    on, start = _onset(f, tare, thr, first) if onset is None else onset
    g = f[on:] - tare  # the tared force from the onset on (its maximum comes after it)
    peak = int(g.argmax())
    below = g[peak:] <= thr
    if below.size >= 3:
        three = below[:-2] & below[1:-1] & below[2:]
        j = int(three.argmax())
        end = on + peak + j if three[j] else -1
    else:
        end = -1
    if end < 0:
        raise SegmentError("contact never breaks within the record (no lift-off)")
    if end - start < MIN_SEGMENT:
        raise SegmentError(f"contact too short: {end - start} samples (need >= {MIN_SEGMENT})")
    return Segment(start=start, end=end, threshold_n=thr, tare=(tare,))


_ONSET_CHUNK = 64  # samples of the tared force examined first for the onset (then the rest; the same result)


def _onset(f: NDArray[np.float64], tare: float, thr: float, first: int) -> tuple[int, int]:
    """(first sample from ``first`` on whose tared force ``f - tare`` exceeds ``thr``, the contact
    start backed up from it: after the last sample from ``first`` on before it at or below a
    third of ``thr``). The tared force is formed only where it is looked at (the first
    ``_ONSET_CHUNK`` samples, the first crossing is usually among them, then the rest), the same values."""
    n = f.shape[0]
    a = first
    while True:
        if a >= n:
            raise SegmentError(f"no contact found: z force never exceeds the {thr:.2f} N threshold")
        b = min(n, a + _ONSET_CHUNK) if a == first else n  # a first chunk, then the rest
        hit = f[a:b] - tare > thr
        i = int(hit.argmax())
        if hit[i]:
            on = a + i
            break
        a = b
    third = thr / 3.0
    lo = max(first, on - 16)
    tail = (f[lo:on] - tare).tolist()  # the foot is usually a few samples before the crossing
    for j in range(len(tail) - 1, -1, -1):
        if tail[j] <= third:
            return on, lo + j + 1
    if lo == first:
        return on, on
    low = np.flatnonzero(f[first:lo] - tare <= third)
    return on, (first + int(low[-1]) + 1 if low.size else on)


def tare_window(start: int) -> tuple[int, int]:
    """The F/T tare window [lo, hi) of a contact that starts at sample ``start``:
    ``TARE_SAMPLES`` samples ending ``TARE_GUARD_SAMPLES`` before it. Raises
    :class:`SegmentError` when the record has fewer pre-contact samples than that."""
    need = TARE_SAMPLES + TARE_GUARD_SAMPLES
    if start < need:
        raise SegmentError(
            f"too few pre-contact samples for the tare: {start} before the detected contact (need >= {need})"
        )
    return start - need, start - TARE_GUARD_SAMPLES


def _median_sorted(xs: list[float]) -> float:
    """The median of sorted floats, as ``np.median`` gives it (the mean of the middle two)."""
    m = len(xs) // 2
    return xs[m] if len(xs) % 2 else 0.5 * (xs[m - 1] + xs[m])


def _robust(base: NDArray[np.float64]) -> tuple[float, float]:
    """(median, 1.4826 x the median absolute deviation) of a few samples, on Python floats
    (the same values as ``np.median`` on the arrays: sorting and these operations are exact)."""
    xs = sorted(base.tolist())
    t = _median_sorted(xs)
    m = len(xs) // 2
    # |v - t| of the sorted samples: t - v below the median (exact: the negated difference),
    # v - t above it; two sorted runs, merged by the sort
    dev = [t - v for v in xs[m - 1 :: -1]] + [v - t for v in xs[m:]]
    dev.sort()
    return t, 1.4826 * _median_sorted(dev)


def _median_rows(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``np.median(x, axis=0)`` (the same floats: the middle value, or the mean of the middle two)."""
    xs = x.copy()  # np.sort(x, axis=0)
    xs.sort(axis=0)
    m = xs.shape[0] // 2
    out: NDArray[np.float64] = xs[m].copy() if xs.shape[0] % 2 else 0.5 * (xs[m - 1] + xs[m])
    return out


def find_segment(fz_n: ArrayLike, *, min_threshold_n: float = 2.0, noise_factor: float = 6.0) -> Segment:
    """Entering and breaking contact from the F/T z force, and the tare next to contact.

    Contact starts at the first sample above the threshold ``max(min_threshold_n,
    noise_factor * noise_sigma)``, backed up to the last sample below a third of it (the
    force's foot); it ends at the first sample after the force peak that falls below the
    threshold and stays there for 3 samples. The tare and the noise level (median and scaled
    MAD) come from the window just before the contact (:func:`tare_window`: the
    ``TARE_SAMPLES`` samples that end ``TARE_GUARD_SAMPLES`` before its start, the same samples
    whatever the record holds before them, as a live stream's impact has them). As the window
    depends on the start, a first pass tares on the record's first ``_BASELINE_SAMPLES``
    samples to find the contact roughly (on the next ones, up to twice, if that "contact"
    begins right where those samples end: their level was off, not the idle force), then the
    detection is repeated with the window of the start found until the start is
    self-consistent (the earliest such start, see the code).
    ``tare`` is the median of the final start's window. Raises
    :class:`SegmentError`, also when fewer than ``TARE_SAMPLES + TARE_GUARD_SAMPLES`` samples
    precede the contact.
    """
    f = np.asarray(fz_n, dtype=float)
    if f.ndim != 1:
        raise ValueError("fz_n must be 1-D")
    if f.size < _BASELINE_SAMPLES + MIN_SEGMENT:
        raise SegmentError(f"too few samples: {f.size} (need >= {_BASELINE_SAMPLES + MIN_SEGMENT})")
    if not np.all(np.isfinite(f)):
        raise SegmentError("NaN or inf in the force samples")
    return _find_segment(np.ascontiguousarray(f), min_threshold_n, noise_factor)


def _find_segment(f: NDArray[np.float64], min_threshold_n: float, noise_factor: float) -> Segment:
    """:func:`find_segment` on a checked, finite, long enough 1-D force."""

    # own_start's work per start k: the tare and noise of its window and its onset (own(k)
    # reuses them: the same values, computed once)
    onsets: dict[int, tuple[float, float, int, int]] = {}

    def own(k: int) -> Segment:  # the detection with the tare window of a start at k
        lo, hi = tare_window(k)
        if k in onsets:
            tare, sigma, on, start = onsets[k]
            return _detect(f, tare, sigma, min_threshold_n, noise_factor, lo, (on, start))
        return _detect(f, *_robust(f[lo:hi]), min_threshold_n, noise_factor, lo)

    starts: dict[int, int] = {}

    def own_start(k: int) -> int:  # only the start of own(k) (the iteration needs no more)
        if k not in starts:
            lo, hi = tare_window(k)
            tare, sigma = _robust(f[lo:hi])
            on, start = _onset(f, tare, max(min_threshold_n, noise_factor * sigma), lo)
            onsets[k] = (tare, sigma, on, start)
            starts[k] = start
        return starts[k]

    seg = _detect(f, *_robust(f[:_BASELINE_SAMPLES]), min_threshold_n, noise_factor)
    j = 0
    while seg.start <= j + _BASELINE_SAMPLES and j < 2 * _BASELINE_SAMPLES:
        # "contact" right at the end of the first-pass window: the window's level is off (e.g.
        # a start-up transient below the idle level), not a foot; take the next samples
        j += _BASELINE_SAMPLES
        if f.size < j + _BASELINE_SAMPLES + MIN_SEGMENT:
            break
        seg = _detect(f, *_robust(f[j : j + _BASELINE_SAMPLES]), min_threshold_n, noise_factor, j)
    # The window moves with the start it was taken for: iterate to a fixed point (a start whose
    # own window gives it back; a cycle of two neighbouring starts, which the noise can make,
    # ends at its earlier one). The noise can also leave two neighbouring fixed points; the
    # earliest within _FIXED_POINT_SCAN samples before the one found is taken, so the result
    # does not depend on where the first pass started (e.g. on the record's length before contact).
    seen: dict[int, int] = {}  # start -> the start its own window gives
    k = seg.start
    while k not in seen and len(seen) < 8:
        seen[k] = own_start(k)
        k = seen[k]
    if k in seen and seen[k] != k:  # a cycle: its earliest start
        cycle = [k]
        while seen[cycle[-1]] not in cycle:
            cycle.append(seen[cycle[-1]])
        k = min(cycle)
    for j in range(_FIXED_POINT_SCAN, 0, -1):
        if k - j < TARE_SAMPLES + TARE_GUARD_SAMPLES:
            continue
        try:
            fixed = own_start(k - j) == k - j
        except SegmentError:
            fixed = False
        if fixed:
            k -= j
            break
    seg = own(k)
    seg = Segment(k, seg.end, seg.threshold_n, seg.tare)
    tare_window(seg.start)
    return seg


def _segment_all(
    ft: ArrayLike,
    imu: ArrayLike,
    ft_t_s: ArrayLike | None,
    imu_t_s: ArrayLike | None,
    ft_rate_hz: float,
    imu_rate_hz: float,
    pre_samples: int = 0,
) -> tuple[NDArray[np.float64], Segment, NDArray[np.float64], NDArray[np.float64], NDArray[np.floating[Any]], int]:
    """The whole record's tared F/T and aligned IMU channels (n, 12), and the segment (tare in it);
    then the F/T and IMU stamps and the IMU samples as floats (checked: finite, the IMU stamps
    increasing) and :func:`force_peak_index` of the segment's z force. ``pre_samples``: what the
    caller will cut before the segment (checked first: >= 0).

    With the default stamps, the IMU channels are aligned only on the rows that are read (the
    ``pre_samples`` before the segment, the segment, the release window; the same values as the
    whole record's, see :func:`_align_rows`); the other rows hold NaN."""
    if pre_samples < 0:
        raise ValueError(f"pre_samples must be >= 0, got {pre_samples}")
    if not (0.0 < ft_rate_hz < math.inf and 0.0 < imu_rate_hz < math.inf):
        raise ValueError(f"ft_rate_hz and imu_rate_hz must be finite and > 0, got {ft_rate_hz}, {imu_rate_hz}")
    f = _check_raw(ft, "ft", 6)
    i = _check_raw(imu, "imu", 6)
    if not np.isfinite(f).all() or not np.isfinite(i).all():
        raise SegmentError("NaN or inf in the samples")
    ft_t = np.arange(f.shape[0]) / ft_rate_hz if ft_t_s is None else np.asarray(ft_t_s, dtype=float)
    imu_t = np.arange(i.shape[0]) / imu_rate_hz if imu_t_s is None else np.asarray(imu_t_s, dtype=float)
    if ft_t.shape != (f.shape[0],):
        raise ValueError(f"ft_t_s: expected shape ({f.shape[0]},), got {ft_t.shape}")
    if f.shape[0] < _BASELINE_SAMPLES + MIN_SEGMENT:  # find_segment's checks (the samples are finite)
        raise SegmentError(f"too few samples: {f.shape[0]} (need >= {_BASELINE_SAMPLES + MIN_SEGMENT})")
    seg = _find_segment(np.ascontiguousarray(f[:, 2], dtype=float), 2.0, 6.0)
    lo, hi = tare_window(seg.start)
    tare = _median_rows(np.asarray(f[lo:hi], dtype=float))
    if imu_t_s is not None or not 1e-3 < imu_rate_hz < 1e9 or i.shape[0] < 2:
        _check_imu_stamps(imu_t, i)  # k / rate stamps increase (what align_imu checks)
    n = f.shape[0]
    full = np.empty((n, 12))
    np.subtract(f, tare, out=full[:, :6])
    raw_peak = _peak_index(full[seg.start : seg.end, 2])
    # the IMU rows the callers read: the pre-contact rows, the segment and the release window
    # (release_window's k: the first F_z <= 0 after the state 2 p)
    p = seg.start + min(max(raw_peak, 1), seg.end - seg.start - 1)
    after = full[p + 1 :, 2] <= 0.0
    j = int(after.argmax()) if after.size else 0
    k = p + 1 + j if after.size and after[j] else n - 1
    # (the release window can start before the segment when F_z returns to zero right after the peak)
    r0 = max(0, min(seg.start - pre_samples, k + RELEASE_OFFSETS[0]))
    r1 = max(seg.end, min(k + RELEASE_OFFSETS[1], n))
    default_stamps = ft_t_s is None and imu_t_s is None and 1e-3 < ft_rate_hz < 1e9 and 1e-3 < imu_rate_hz < 1e9
    if not (default_stamps and _align_rows(full, ft_t, imu_t, i, r0, r1)):
        _align_into(full[:, 6:], ft_t, imu_t, i)
    segment = Segment(seg.start, seg.end, seg.threshold_n, tuple(tare.tolist()))
    return full, segment, ft_t, imu_t, i, raw_peak


def segment_impact_pre(
    ft: ArrayLike,
    imu: ArrayLike,
    ft_t_s: ArrayLike | None = None,
    imu_t_s: ArrayLike | None = None,
    *,
    ft_rate_hz: float = 200.0,
    imu_rate_hz: float = 400.0,
    pre_samples: int = STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES,
) -> tuple[NDArray[np.float64], NDArray[np.float64], Segment]:
    """:func:`segment_impact`, plus the aligned IMU rows (<= ``pre_samples``, 6) just before the
    segment (at the F/T stamps; fewer where the record starts later), for :func:`strapdown_stats`."""
    full, seg, _, _, _, _ = _segment_all(ft, imu, ft_t_s, imu_t_s, ft_rate_hz, imu_rate_hz, pre_samples)
    sig, pre = _cut(full, seg, pre_samples)
    return sig, pre, seg


def _cut(full: NDArray[np.float64], seg: Segment, pre_samples: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The segment's rows of ``full`` and the IMU rows of the ``pre_samples`` before it."""
    return full[seg.start : seg.end], full[max(0, seg.start - pre_samples) : seg.start, 6:]


def release_window(full: ArrayLike, start: int, end: int) -> NDArray[np.float32]:
    """The release block of one impact, shape (12, RELEASE_COLS) (readout-only inputs, v11).

    ``full`` (n, 12): the whole record's tared F/T and aligned IMU channels (as
    :func:`segment_impact_release` makes them); [``start``, ``end``) the contact segment. With p
    the detected state 2 (:func:`force_peak_index` in the segment) and k the first sample after
    p whose tared F_z is <= 0 (the supporting force's zero crossing lies in (k - 1, k]; the
    record's last sample if none), columns 0 .. RELEASE_COLS - 2 hold the channels
    ``RELEASE_CHANNELS`` at samples k + RELEASE_OFFSETS[0] .. k + RELEASE_OFFSETS[1] - 1 (indices
    clamped to the record; the other rows zero); the last column holds, in row 0, F_x linearly
    interpolated at F_z = 0 between samples k - 1 and k [N] and, in row 1, that interpolation's
    fraction w in [0, 1]. A foot's stable slippage is D2 = (F_x(t2) - F_x(t3)) / (k_x cos alpha)
    with t3 the soil force's zero crossing; at 200 Hz the crossing is not resolved, so the
    readout takes the samples around it (docs/contact.md "Release window").
    """
    return _release_window(full, start, end)[0]


def _release_window(
    full: ArrayLike, start: int, end: int, raw_peak: int | None = None
) -> tuple[NDArray[np.float32], int]:
    """:func:`release_window` and the detected state 2 (F/T sample index) it used (``raw_peak``:
    :func:`force_peak_index` of the segment's z force, if known)."""
    x = np.asarray(full, dtype=float)
    if x.ndim != 2 or x.shape[1] != 12:
        raise ValueError(f"full: expected shape (n, 12), got {x.shape}")
    n = x.shape[0]
    if not 0 <= start < end <= n or end - start < 2:
        raise ValueError(f"segment [{start}, {end}) does not fit a record of {n} samples")
    fz = x[:, 2]
    rp = _peak_index(fz[start:end]) if raw_peak is None else raw_peak
    p = start + min(max(rp, 1), end - start - 1)
    after = fz[p + 1 :] <= 0.0
    j = int(after.argmax()) if after.size else 0
    k = p + 1 + j if after.size and after[j] else n - 1
    lo, hi = k + RELEASE_OFFSETS[0], k + RELEASE_OFFSETS[1]
    rows = x[lo:hi] if lo >= 0 and hi <= n else x[np.clip(np.arange(lo, hi), 0, n - 1)]
    out = np.zeros((12, RELEASE_COLS), np.float32)
    out[_RELEASE_ROWS, : RELEASE_COLS - 1] = rows.T[_RELEASE_ROWS]
    a, b = float(fz[k - 1]), float(fz[k])
    w = min(max(a / (a - b), 0.0), 1.0) if a > b else 1.0  # np.clip's value (a - b > 0: no NaN)
    x0, x1 = float(x[k - 1, 0]), float(x[k, 0])
    out[0, RELEASE_COLS - 1] = x0 + w * (x1 - x0)
    out[1, RELEASE_COLS - 1] = w
    return out, p


def _line(us: list[float], vs: list[float]) -> tuple[float, float]:
    """Least-squares line v = slope u + intercept through a few points (slope 0 when u does not vary)."""
    mu, mv = sum(us) / len(us), sum(vs) / len(vs)
    ss = sum((a - mu) ** 2 for a in us)
    slope = sum((a - mu) * (b - mv) for a, b in zip(us, vs, strict=True)) / ss if ss > 1e-300 else 0.0
    return slope, mv - slope * mu


def release_pitch(
    full: ArrayLike,
    start: int,
    end: int,
    imu: ArrayLike,
    ft_t_s: ArrayLike,
    imu_t_s: ArrayLike,
    *,
    ft_rate_hz: float = 200.0,
    imu_rate_hz: float = 400.0,
    pitch_stiffness_n_rad: float = PITCH_STIFFNESS_N_RAD,
) -> NDArray[np.float64]:
    """The pitch quantities of one foot impact, shape (len(PITCH_NAMES),) (v12; readout inputs).

    A foot held by a leg with a linear pitch compliance ``pitch_stiffness_n_rad`` (K_p) pitches
    by s_x / K_p under the soil's shear s_x along the motion, so the integrated gyro y is the
    shear at every IMU sample boundary: s_x(t_j) = K_p * sum (w_y - bias) dt, the bias being the
    mean gyro y over the F/T tare window (no rotation before contact). Unlike the 200 Hz F/T
    block means, the integral is exact at each 2.5 ms boundary (plus the gyro's random walk).
    With the sole quasi-static (x = x_ref + (s_x + f_ext) / k_x, f_ext = -(N + m g) tan(alpha_x),
    x_ref fixed from state 2 on), the stable slippage is

        k_x D2 = s_x(t2) - s_x(t3) + (N(t3) - N(t2)) tan(alpha_x),

    with t3 the zero of the world-vertical soil force. Downhill and on the level the contact is
    lost first (s_x(t3) = N(t3) = 0); uphill, where cohesion still holds s_x < 0 as the normal
    force N falls, the world-vertical force sin(a) s_x + cos(a) N reaches zero while N > 0.
    Here: alpha_x from the stance means (s_x = cos(a) F_x + sin(a) F_z of the tared F/T, the root
    nearest to 0); N from the tared forces, Q = cos(a) F_z - sin(a) F_x; t2 the parabola vertex
    of the F/T peak (:func:`force_peak_index`); the release jump of the integrated shear (its
    largest step near the F_z zero crossing); s_x against N on the ``PITCH_LINE_BOUNDARIES``
    boundaries before it (N from a line through the last ``PITCH_FIT_SAMPLES`` F/T samples before
    the release block): s_x = hold + beta N, so the crossing is at N3 = -sin(a) hold /
    (sin(a) beta + cos(a)) and s_x(t3) = hold + beta N3 (the hold bounded by 0 and the last shear
    before the jump, N3 by the fitted boundaries' N: a fast, gradual unloading can mislead the
    line). Returns ``PITCH_NAMES`` (SI). The
    estimate (first entry) takes the crossing case when it exists and leads the release by more
    than ``PITCH_LEAD_SURE_S``; below that the simulator's state-3 truth (located in its 1.6 kHz
    step trace) sees the crossing or not by the step phase, so the midpoint of both cases is
    taken where they differ by less than ``PITCH_HEDGE_GAP_N`` (then both are within 1 mm), else
    the likelier one (lead above ``PITCH_LEAD_SPLIT_S``) (docs/contact.md "Release pitch").

    Sample stamps (s, increasing) are the start of each sample's averaging period (the default
    k / rate).
    ``full`` (n, >= 3): the tared F/T channels (F_x, F_y, F_z first) at ``ft_t_s`` (n,);
    [``start``, ``end``) the contact segment; ``imu`` (m, 6) the raw IMU at ``imu_t_s`` (m,).
    Raises :class:`SegmentError` when the record does not hold what is needed (no return of
    F_z to zero after the peak, too few samples before contact or the release, non-finite
    samples, no force in the stance).
    """
    x = np.asarray(full, dtype=float)
    im = np.asarray(imu, dtype=float)
    tf0 = np.asarray(ft_t_s, dtype=float)
    ti0 = np.asarray(imu_t_s, dtype=float)
    if x.ndim != 2 or x.shape[1] < 3 or tf0.shape != (x.shape[0],):
        raise ValueError(f"full (n, >= 3) and ft_t_s (n,) needed, got {x.shape}, {tf0.shape}")
    if im.ndim != 2 or im.shape[1] != 6 or ti0.shape != (im.shape[0],):
        raise ValueError(f"imu (m, 6) and imu_t_s (m,) needed, got {im.shape}, {ti0.shape}")
    if not (ft_rate_hz > 0.0 and imu_rate_hz > 0.0 and pitch_stiffness_n_rad > 0.0):
        raise ValueError("ft_rate_hz, imu_rate_hz and pitch_stiffness_n_rad must be > 0")
    n = x.shape[0]
    if not 0 <= start < end <= n or end - start < 3:
        raise ValueError(f"segment [{start}, {end}) does not fit a record of {n} samples")
    if not (np.isfinite(x[:, :3]).all() and np.isfinite(im[:, 1]).all() and np.isfinite(ti0).all()):
        raise SegmentError("NaN or inf in the samples")
    if np.any(np.diff(tf0) <= 0) or np.any(np.diff(ti0) <= 0):
        raise SegmentError("F/T and IMU time stamps must increase")
    return _release_pitch(x, start, end, im, tf0, ti0, ft_rate_hz, imu_rate_hz, pitch_stiffness_n_rad)


def _release_pitch(
    x: NDArray[np.float64],
    start: int,
    end: int,
    im: NDArray[np.floating[Any]],
    tf0: NDArray[np.float64],
    ti0: NDArray[np.float64],
    ft_rate_hz: float,
    imu_rate_hz: float,
    pitch_stiffness_n_rad: float,
    peak: int | None = None,
) -> NDArray[np.float64]:
    """:func:`release_pitch` on checked, finite arrays (``peak``: the detected state 2, if known).

    Scalars are taken as Python floats and the few-sample steps run on lists: the same IEEE
    operations in the same order as on the arrays (the function's values are unchanged)."""
    n = x.shape[0]
    lo, hi = tare_window(start)
    fz, fx = x[:, 2], x[:, 0]
    p = start + min(max(_peak_index(fz[start:end]), 1), end - start - 2) if peak is None else int(peak)
    below = fz[p + 1 :] <= 0.0
    k0 = int(below.argmax()) if below.size else 0
    if not below.size or not below[k0]:
        raise SegmentError("no release: the tared F_z does not return to zero after the force peak")
    k = p + 1 + k0
    # the integrated gyro y: shear at the IMU sample boundaries (end of each sample); the IMU
    # stamps increase (searched, not scanned)
    dt_i = 1.0 / imu_rate_hz
    j0 = int(ti0.searchsorted(tf0[lo]))
    j1 = int(ti0.searchsorted(tf0[hi] - dt_i, side="right"))  # samples j0 .. j1 - 1 lie in the tare window
    if j1 - j0 < 2:
        raise SegmentError("too few IMU samples in the tare window for the gyro bias")
    # integrated only as far as needed: 10 samples past the F/T sample after the F_z zero
    j_end = min(im.shape[0], int(ti0.searchsorted(tf0[min(k + 1, n - 1)])) + 10)
    g = im[j0:j_end, 1].astype(np.float64)
    sx = np.zeros(j_end + 1)
    gb = g[: j1 - j0]
    bias = float(np.add.reduce(gb)) / gb.size if gb.size else float(gb.mean())  # the mean's value
    np.subtract(g, bias, out=g)
    acc = sx[j0 + 1 :]
    g.cumsum(out=acc)
    np.multiply(acc, dt_i * pitch_stiffness_n_rad, out=acc)
    tb = np.empty(j_end + 1)
    tb[0] = ti0[0]
    np.add(ti0[:j_end], dt_i, out=tb[1:])
    h = 0.5 / ft_rate_hz  # an F/T block mean of a linear signal is its value at mid-period (tf = tf0 + h)
    # the grade along the motion from the stance means (p .. 3 samples before the F_z zero)
    st = slice(p, max(p + 5, k - 3))
    n_st = st.stop - st.start
    fxm, fzm = float(np.add.reduce(fx[st])) / n_st, float(np.add.reduce(fz[st])) / n_st
    # tb's indices of the stance's first and last F/T sample and of the release search (below)
    i_a, i_b, ja, jb = tb.searchsorted(tf0[[st.start, st.stop - 1, max(k - 4, p), k]] + h).tolist()
    sx_st = sx[i_a : i_b + 1]
    sxm = float(np.add.reduce(sx_st)) / sx_st.size
    rr = math.hypot(fxm, fzm)
    if not rr > 1e-6:
        raise SegmentError("no force in the stance (the grade cannot be found)")
    th, ac = math.atan2(fzm, fxm), math.acos(max(-1.0, min(1.0, sxm / rr)))
    roots = [(r + math.pi) % (2.0 * math.pi) - math.pi for r in (th - ac, th + ac)]
    a = min(roots, key=abs)
    sn, cn, ta = math.sin(a), math.cos(a), math.tan(a)
    # the state-2 time (parabola vertex at the F/T peak), shear and normal force there
    z0, z1, z2 = fz[p - 1 : p + 2].tolist()
    den = z0 - 2.0 * z1 + z2
    vertex = min(max(0.5 * (z0 - z2) / den, -0.5), 0.5) if den < 0 else 0.0
    t2 = (float(tf0[p]) + h) + vertex / ft_rate_hz
    sx2 = float(np.interp(t2, tb, sx))
    near = slice(p - 1, p + 2)
    n2 = float(np.interp(t2, tf0[near] + h, cn * fz[near] - sn * fx[near]))
    # the release: the largest step of the integrated shear near the F_z zero crossing
    jb = min(jb + 6, sx.size - 1)
    if jb - ja < 2 or ja - PITCH_LINE_BOUNDARIES < j0 + 1:
        raise SegmentError("too few IMU samples around the release")
    sw = sx[ja : jb + 1].tolist()
    steps = [abs(v1 - v0) for v0, v1 in zip(sw[:-1], sw[1:], strict=True)]
    jr = ja + 1 + max(range(len(steps)), key=steps.__getitem__)  # np.argmax: the first largest
    g_end = int((tf0 + 1.0 / ft_rate_hz).searchsorted(tb[jr - 1], side="right"))  # periods ending by then
    g0 = max(p + 1, g_end - PITCH_FIT_SAMPLES)
    if g_end - g0 < 2:
        raise SegmentError("too few F/T samples between the force peak and the release")
    tg = [v + h for v in tf0[g0:g_end].tolist()]
    t_last = tg[-1]
    qa, qb = _line(
        [v - t_last for v in tg],
        [cn * zf - sn * xf for zf, xf in zip(fz[g0:g_end].tolist(), fx[g0:g_end].tolist(), strict=True)],
    )
    qj = [qa * (v - t_last) + qb for v in tb[jr - PITCH_LINE_BOUNDARIES : jr].tolist()]
    beta, hold = _line(qj, sx[jr - PITCH_LINE_BOUNDARIES : jr].tolist())
    # physically |s_x| only falls with N as the sole unloads: what is held at N = 0 lies between
    # 0 and the last shear before the release (a fast, gradual unloading can mislead the line)
    s_b = float(sx[jr - 1])
    hold = min(max(hold, min(0.0, s_b)), max(0.0, s_b))
    den3 = sn * beta + cn
    q3 = -sn * hold / den3 if abs(den3) > 1e-9 else 0.0
    q_top = max(qj) if all(v == v for v in qj) else math.nan  # np.max's value (a NaN propagates)
    q3 = min(q3, q_top)  # the crossing is not before the fitted boundaries
    f_rel = sx2 - n2 * ta
    sx3 = hold + beta * max(q3, 0.0)
    f_cross = sx2 - sx3 + (-ta * sx3 - n2) * ta
    crossing = q3 > 0.0 and abs(a) > PITCH_MIN_GRADE_RAD
    lead = q3 / max(-qa, 1e-3) if crossing else 0.0
    if not crossing:
        est = f_rel
    elif lead > PITCH_LEAD_SURE_S:
        est = f_cross
    elif abs(f_cross - f_rel) < PITCH_HEDGE_GAP_N:
        est = 0.5 * (f_cross + f_rel)
    else:
        est = f_cross if lead > PITCH_LEAD_SPLIT_S else f_rel
    vals = [est, f_rel, f_cross, lead, sx2, n2 * ta, hold, a, float(crossing)]
    if not all(math.isfinite(v) for v in vals):  # pragma: no cover - every step above is finite for finite input
        raise SegmentError("the pitch quantities are not finite")
    return np.array(vals)


def segment_impact_release(
    ft: ArrayLike,
    imu: ArrayLike,
    ft_t_s: ArrayLike | None = None,
    imu_t_s: ArrayLike | None = None,
    *,
    ft_rate_hz: float = 200.0,
    imu_rate_hz: float = 400.0,
    pre_samples: int = STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES,
    pitch: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float32], Segment]:
    """:func:`segment_impact_pre`, plus the release block (:func:`release_window`); with
    ``pitch`` (the default, v12) its row ``PITCH_ROW`` holds :func:`release_pitch`'s quantities
    (the first ``len(PITCH_NAMES)`` columns; zero in v11's layout, ``pitch=False``)."""
    sig, pre, rel, seg, _ = _segment_impact_release(
        ft, imu, ft_t_s, imu_t_s, ft_rate_hz, imu_rate_hz, pre_samples, pitch
    )
    return sig, pre, rel, seg


def _segment_impact_release(
    ft: ArrayLike,
    imu: ArrayLike,
    ft_t_s: ArrayLike | None,
    imu_t_s: ArrayLike | None,
    ft_rate_hz: float,
    imu_rate_hz: float,
    pre_samples: int,
    pitch: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float32], Segment, int]:
    """:func:`segment_impact_release`, and :func:`force_peak_index` of the segment's z force
    (for :func:`_contact_features`: the same value, found once)."""
    full, seg, ft_t, imu_t, i, raw_peak = _segment_all(ft, imu, ft_t_s, imu_t_s, ft_rate_hz, imu_rate_hz, pre_samples)
    sig, pre = _cut(full, seg, pre_samples)
    rel, peak = _release_window(full, seg.start, seg.end, raw_peak)
    if pitch:
        if ft_t_s is not None and (ft_t[1:] - ft_t[:-1] <= 0).any():  # np.diff(ft_t) <= 0
            raise SegmentError("F/T time stamps must increase")
        # _segment_all checked every sample finite and the IMU stamps increasing
        vals = _release_pitch(
            full, seg.start, seg.end, i, ft_t, imu_t, ft_rate_hz, imu_rate_hz, PITCH_STIFFNESS_N_RAD,
            peak=min(peak, seg.end - 2),  # release_window's state 2, clamped as release_pitch does
        )
        rel[PITCH_ROW, : len(PITCH_NAMES)] = vals.astype(np.float32)
    return sig, pre, rel, seg, raw_peak


def segment_impact(
    ft: ArrayLike,
    imu: ArrayLike,
    ft_t_s: ArrayLike | None = None,
    imu_t_s: ArrayLike | None = None,
    *,
    ft_rate_hz: float = 200.0,
    imu_rate_hz: float = 400.0,
) -> tuple[NDArray[np.float64], Segment]:
    """The 12-channel contact signals (L, 12) of one impact, and its segment.

    Missing stamps are taken as ``k / rate`` from 0 for both sensors. F/T channels are
    tared with the median of the ``TARE_SAMPLES`` samples that end ``TARE_GUARD_SAMPLES``
    before the detected contact (:func:`tare_window`), not of the record's first samples.
    """
    sig, _, seg = segment_impact_pre(ft, imu, ft_t_s, imu_t_s, ft_rate_hz=ft_rate_hz, imu_rate_hz=imu_rate_hz)
    return sig, seg


_WAVELET_OBJ = pywt.Wavelet(WAVELET)
_FEATURE_LENGTH: dict[int, int] = {}


def _detail_length(n: int) -> int:
    total = 0
    flen = _WAVELET_OBJ.dec_len
    for _ in range(LEVELS):
        n = pywt.dwt_coeff_len(n, flen, "symmetric")
        total += n
    return total


def feature_length(max_segment: int = DEFAULT_MAX_SEGMENT) -> int:
    """N: detail coefficients of a ``max_segment``-sample signal over 5 db4 levels (the longest row)."""
    m = int(max_segment)
    n = _FEATURE_LENGTH.get(m)
    if n is None:
        n = _FEATURE_LENGTH[m] = _detail_length(m)
    return n


def _check_segment(signals: ArrayLike) -> NDArray[np.float64]:
    """The checks of :func:`dwt_features` (and so of :func:`contact_features`) on a segment (L, 12)."""
    x = np.asarray(signals, dtype=float)
    if x.ndim != 2 or x.shape[1] != 12:
        raise ValueError(f"signals: expected shape (L, 12), got {x.shape}")
    if x.shape[0] < MIN_SEGMENT:
        raise SegmentError(f"segment too short: {x.shape[0]} samples (need >= {MIN_SEGMENT})")
    if not np.isfinite(x).all():
        raise SegmentError("NaN or inf in the segment")
    return x


def dwt_features(signals: ArrayLike, max_segment: int = DEFAULT_MAX_SEGMENT) -> NDArray[np.float32]:
    """The M x N feature matrix (M = 12) of one segment ``signals`` (L, 12).

    Each channel: ``pywt.wavedec(x, 'db4', level=5)``, detail coefficients cD5..cD1
    concatenated, zero-padded to N = :func:`feature_length`. Segments shorter than the
    level-5 minimum (224 samples) are still decomposed to five levels (boundary effects
    accepted; ``wavedec``'s warning about it does not arise: its five ``pywt.dwt`` steps are
    run here directly, the same transform).
    """
    x = _check_segment(signals)
    out = np.zeros((12, feature_length(max_segment)), np.float32)
    _dwt_into(out, x, max_segment)
    return out


def _dwt_into(out: NDArray[np.float32], x: NDArray[np.float64], max_segment: int) -> None:
    """The detail coefficients of the checked segment ``x`` (L, 12) into ``out`` (12, N), zero there."""
    q = max(1, math.ceil(x.shape[0] / max_segment))
    if q > 1:
        n = (x.shape[0] // q) * q
        x = np.add.reduce(x[:n].reshape(n // q, q, 12), axis=1) / q  # .mean(axis=1): the sum / q
    # wavedec's levels on the channels as contiguous rows (the same per-channel arithmetic as
    # along axis 0, without its per-column copies)
    a = np.ascontiguousarray(x.T)
    details = []
    for _ in range(LEVELS):
        a, d = pywt.dwt(a, _WAVELET_OBJ, "symmetric", axis=-1)
        details.append(d)
    n_feat = out.shape[1]
    pos = 0
    for d in reversed(details):  # cD5, cD4, ..., cD1
        m = min(d.shape[1], n_feat - pos)
        if m <= 0:
            break
        out[:, pos : pos + m] = d[:, :m]
        pos += m


def force_peak_index(fz_n: ArrayLike, halfwidth: int = 2) -> int:
    """State 2 in a tared segment's z force: the first local maximum (within +-``halfwidth``
    samples, 10 ms at 200 Hz) after the force first reaches 0.9 of its maximum.

    The detector form of the simulator's ground-truth definition (docs/contact.md).
    """
    f = np.asarray(fz_n, dtype=float)
    if f.ndim != 1 or f.size == 0:
        raise ValueError("fz_n must be a non-empty 1-D array")
    return _peak_index(f, halfwidth)


def _peak_index(f: NDArray[np.float64], halfwidth: int = 2) -> int:
    """:func:`force_peak_index` of a non-empty 1-D float array (the first samples scanned as floats)."""
    hit = f >= 0.9 * f.max()
    k0 = int(hit.argmax())
    if not hit[k0]:  # nothing reaches 0.9 of the maximum (a NaN, or a negative maximum): IndexError, as ever
        k0 = int(np.flatnonzero(hit)[0])
    n = f.size
    scan = min(n, k0 + 32)  # the first ones as Python floats (the same comparisons and maxima)
    lo = max(0, k0 - halfwidth)
    w = f[lo : scan + halfwidth].tolist()
    for k in range(k0, scan):
        if w[k - lo] >= max(w[max(0, k - halfwidth) - lo : k + halfwidth + 1 - lo]):
            return k
    for k in range(scan, n):
        if f[k] >= f[max(0, k - halfwidth) : k + halfwidth + 1].max():
            return k
    return k0  # pragma: no cover - the global maximum is always a local one


def segment_stats(signals: ArrayLike, ft_rate_hz: float = 200.0) -> NDArray[np.float32]:
    """Segment-level statistics of one contact segment, shape (12, SEGMENT_STATS_COLS).

    ``signals`` (L, 12): the tared F/T and aligned IMU channels of the segment at the F/T rate.
    With p = :func:`force_peak_index` of the z force (the detected state 2, at least 1), the
    columns per channel are: mean over [0, p), mean over [p, L), time integral over [0, p)
    and over [p, L) (channel unit x s), the value at p, the standard deviation over the
    segment; column 6 holds, in rows 0-2, ln(L dt / 1 s), p dt and (L - p) dt [s] (zeros
    elsewhere); column 7 the first time moment, the integral of t x(t) over the segment with t
    from its start (channel unit x s^2; with the plain integral it gives the double integral,
    e.g. the mean tilt of a pitching sensor from its rate). Computed on the full-rate segment
    (no block averaging).
    """
    x = np.asarray(signals, dtype=float)
    if x.ndim != 2 or x.shape[1] != 12:
        raise ValueError(f"signals: expected shape (L, 12), got {x.shape}")
    if x.shape[0] < 2:
        raise SegmentError(f"segment too short: {x.shape[0]} samples")
    if not np.all(np.isfinite(x)):
        raise SegmentError("NaN or inf in the segment")
    if not ft_rate_hz > 0.0:
        raise ValueError(f"ft_rate_hz must be > 0, got {ft_rate_hz}")
    out = np.zeros((12, SEGMENT_STATS_COLS), np.float32)
    _segment_stats_into(out, x, 1.0 / ft_rate_hz, min(max(_peak_index(x[:, 2]), 1), x.shape[0] - 1))
    return out


def _segment_stats_into(out: NDArray[np.float32], x: NDArray[np.float64], dt: float, p: int) -> None:
    """:func:`segment_stats` of the checked segment ``x`` with its state 2 ``p`` into ``out`` (12, 8), zero.

    The same floats as the ``mean``/``sum``/``std`` calls it replaces: each mean is the sum
    divided by the count, and the standard deviation is numpy's own sequence of operations."""
    n = x.shape[0]
    sa = np.add.reduce(x[:p], axis=0)
    sb = np.add.reduce(x[p:], axis=0)
    out[:, 0] = sa / p
    out[:, 1] = sb / (n - p)
    out[:, 2] = sa * dt
    out[:, 3] = sb * dt
    out[:, 4] = x[p]
    mean = np.add.reduce(x, axis=0, keepdims=True)
    np.true_divide(mean, n, out=mean)
    dev = np.subtract(x, mean)
    np.square(dev, out=dev)
    var = np.add.reduce(dev, axis=0)
    np.true_divide(var, n, out=var)
    out[:, 5] = np.sqrt(var, out=var)
    out[:3, 6] = (math.log(n * dt), p * dt, (n - p) * dt)
    out[:, 7] = (np.arange(n, dtype=float) * dt) @ x * dt


def contact_features(
    signals: ArrayLike,
    max_segment: int = DEFAULT_MAX_SEGMENT,
    *,
    stats: bool = True,
    ft_rate_hz: float = 200.0,
    imu_pre: ArrayLike | None = None,
    n_stats_cols: int = STATS_COLS,
    release: ArrayLike | None = None,
) -> NDArray[np.float32]:
    """The network's input for one segment: (12, N) DWT details, then (12, n_stats_cols) statistics.

    ``release``: the release block (12, RELEASE_COLS) of :func:`release_window`, appended
    after the statistics (the readout's own inputs; checkpoints with ``n_release_cols``).

    ``stats=False`` gives the paper's matrix alone (:func:`dwt_features`). ``n_stats_cols``:
    ``STATS_COLS`` (the segment statistics, then the strapdown block; needs ``imu_pre``, the
    aligned IMU rows before the segment from :func:`segment_impact_pre`) or
    ``SEGMENT_STATS_COLS`` (the statistics without the strapdown, the layout of checkpoints
    trained before it).
    """
    return _contact_features(signals, max_segment, stats, ft_rate_hz, imu_pre, n_stats_cols, release)


def _contact_features(
    signals: ArrayLike,
    max_segment: int,
    stats: bool,
    ft_rate_hz: float,
    imu_pre: ArrayLike | None,
    n_stats_cols: int,
    release: ArrayLike | None,
    raw_peak: int | None = None,
) -> NDArray[np.float32]:
    """:func:`contact_features` (``raw_peak``: :func:`force_peak_index` of the segment's z force,
    if known). All checks first, in the order of the composed functions, then one output matrix."""
    x = _check_segment(signals)
    n_feat = feature_length(max_segment)
    if not stats:
        det = np.zeros((12, n_feat), np.float32)
        _dwt_into(det, x, max_segment)
        return det
    if n_stats_cols not in (SEGMENT_STATS_COLS, STATS_COLS):
        raise ValueError(f"n_stats_cols must be {SEGMENT_STATS_COLS} or {STATS_COLS}, got {n_stats_cols}")
    if not ft_rate_hz > 0.0:
        raise ValueError(f"ft_rate_hz must be > 0, got {ft_rate_hz}")
    n = x.shape[0]
    p = min(max(_peak_index(x[:, 2]) if raw_peak is None else raw_peak, 1), n - 1)
    dt = 1.0 / ft_rate_hz
    pre: NDArray[np.float64] | None = None
    r: NDArray[np.float32] | None = None
    if n_stats_cols == STATS_COLS:
        if imu_pre is None:
            raise SegmentError("the strapdown statistics need the IMU samples before contact (imu_pre)")
        pre = _check_strapdown_pre(imu_pre, (n, 6), p, ft_rate_hz)
        if not np.isfinite(pre[pre.shape[0] - STRAPDOWN_PRE_SAMPLES - STRAPDOWN_GUARD_SAMPLES :]).all():
            raise SegmentError("NaN or inf in the IMU samples")  # the segment's rows are checked above
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt_s must be > 0, got {dt}")
        if release is not None:
            r = np.asarray(release, dtype=np.float32)
            if r.shape != (12, RELEASE_COLS):
                raise ValueError(f"release: expected shape (12, {RELEASE_COLS}), got {r.shape}")
    out = np.zeros((12, n_feat + n_stats_cols + (RELEASE_COLS if r is not None else 0)), np.float32)
    _dwt_into(out[:, :n_feat], x, max_segment)
    _segment_stats_into(out[:, n_feat : n_feat + SEGMENT_STATS_COLS], x, dt, p)
    if pre is not None:
        c = n_feat + SEGMENT_STATS_COLS
        _strapdown_stats_into(out[:, c : c + STRAPDOWN_COLS], pre, x[:, 6:], p, ft_rate_hz)
        if r is not None:
            out[:, c + STRAPDOWN_COLS :] = r
    return out


def impact_features(
    ft: ArrayLike,
    imu: ArrayLike,
    ft_t_s: ArrayLike | None = None,
    imu_t_s: ArrayLike | None = None,
    *,
    max_segment: int = DEFAULT_MAX_SEGMENT,
    ft_rate_hz: float = 200.0,
    imu_rate_hz: float = 400.0,
    stats: bool = False,
    n_stats_cols: int = STATS_COLS,
    release: bool = False,
    pitch: bool = True,
) -> tuple[NDArray[np.float32], Segment]:
    """Segmentation + features for one raw impact: the (12, N) matrix (``stats``: (12, N +
    n_stats_cols), see :func:`contact_features`; ``release``: then the release block, 12 x
    RELEASE_COLS, :func:`release_window`, with ``pitch`` its pitch row, :func:`release_pitch`)
    and the segment."""
    if release and not (stats and n_stats_cols == STATS_COLS):
        raise ValueError("the release block comes after the full statistics (stats=True, n_stats_cols=STATS_COLS)")
    pre_samples = STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES
    sig, pre, rel, seg, raw_peak = _segment_impact_release(
        ft, imu, ft_t_s, imu_t_s, ft_rate_hz, imu_rate_hz, pre_samples, bool(release and pitch)
    )
    x = _contact_features(sig, max_segment, stats, ft_rate_hz, pre, n_stats_cols, rel if release else None, raw_peak)
    return x, seg


# ----------------------------------------------------------------------------- strapdown velocity


# Quaternions w + x i + y j + z k are held as two complex arrays (Cayley-Dickson):
# A = w + x i, B = y + z i, q = A + B j; then (A1 + B1 j)(A2 + B2 j) = (A1 A2 - B1 conj(B2))
# + (A1 B2 + B1 conj(A2)) j: four complex products per Hamilton product, vectorised.


def _qmul(
    a1: NDArray[np.complex128], b1: NDArray[np.complex128], a2: NDArray[np.complex128], b2: NDArray[np.complex128]
) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]:
    """Hamilton products (a1 + b1 j)(a2 + b2 j) of quaternions in the complex-pair form."""
    return a1 * a2 - b1 * np.conj(b2), a1 * b2 + b1 * np.conj(a2)


def _rotvec_quat(theta: NDArray[np.float64]) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]:
    """Unit quaternions (complex-pair form, each (n,)) of rotation vectors ``theta`` (3, n) [rad]."""
    ang = np.sqrt(np.sum(theta * theta, axis=0))
    half = 0.5 * ang
    # sin(|theta|/2)/|theta|, with its series near 0
    k = np.where(ang > 1e-6, np.sin(half) / np.where(ang > 1e-6, ang, 1.0), 0.5 - ang * ang / 48.0)
    return np.cos(half) + 1j * (theta[0] * k), theta[1] * k + 1j * (theta[2] * k)


def _rotate(a: NDArray[np.complex128], b: NDArray[np.complex128], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Vectors ``v`` (3, n) rotated by unit quaternions (a, b): q v q*, shape (3, n)."""
    ta, tb = _qmul(a, b, 1j * v[0], v[1] + 1j * v[2])  # t = q v
    ra, rb = _qmul(ta, tb, np.conj(a), -b)  # t q*, q* = conj(a) - b j; ra is imaginary (x), rb = y + z i
    out: NDArray[np.float64] = np.stack((ra.imag, rb.real, rb.imag))
    return out


def strapdown_velocity(
    imu_pre: ArrayLike, imu_seg: ArrayLike, dt_s: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Strapdown velocity change of the IMU over ``imu_seg``, in the sensor frame of the reference window.

    Parameters
    ----------
    imu_pre : (P, 6) array
        The reference window [wx, wy, wz rad/s, ax, ay, az m/s^2]: samples taken while the
        sensor moves at constant velocity (the foot carried by the carriage before contact), so
        that its specific force there is gravity plus the accelerometer's bias only. P >= 2.
    imu_seg : (M, 6) array
        The samples that follow it (same layout, same interval ``dt_s``).
    dt_s : float
        Sample interval [s]. Each sample is taken as the mean over the interval that ends at
        it (the block-mean output of the IMU and of :func:`align_imu`).

    Returns
    -------
    dv : (M, 3) array
        Velocity change [m/s] from the end of the reference window to the end of each sample
        of ``imu_seg``, in the sensor frame at the start of the reference window.
    f_ref : (3,) array
        The reference specific force [m/s^2] in that frame: minus gravity plus bias (|f_ref| ~ g).

    Notes
    -----
    The attitude is integrated from the gyro with a proper rotation update: each interval's
    rotation is the exponential of its mean rate times ``dt_s`` (exact for a rate constant over
    the interval), composed in order by an associative prefix product of quaternions (a
    vectorised log-depth scan, no Python loop over samples). The accelerometer sample of an
    interval is rotated with the attitude at the middle of that interval. The reference force is
    the mean of the rotated reference window; the acceleration is the rotated specific force
    minus it, integrated by the rectangle rule (exact for block-mean samples).
    A constant accelerometer bias is removed with gravity as long as the sensor does not rotate
    much (feet); a rotating sensor (the driving wheel) turns the bias in the reference frame,
    which averages it out over whole revolutions.
    """
    pre = np.asarray(imu_pre, dtype=float)
    seg = np.asarray(imu_seg, dtype=float)
    if pre.ndim != 2 or pre.shape[1] != 6:
        raise ValueError(f"imu_pre: expected shape (P, 6), got {pre.shape}")
    if seg.ndim != 2 or seg.shape[1] != 6:
        raise ValueError(f"imu_seg: expected shape (M, 6), got {seg.shape}")
    if pre.shape[0] < 2:
        raise SegmentError(f"too few pre-contact IMU samples for the strapdown: {pre.shape[0]} (need >= 2)")
    if seg.shape[0] < 1:
        raise SegmentError("no IMU samples to integrate")
    if not (np.all(np.isfinite(pre)) and np.all(np.isfinite(seg))):
        raise SegmentError("NaN or inf in the IMU samples")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    return _strapdown_velocity(np.concatenate([pre, seg], axis=0).T.copy(), pre.shape[0], dt_s)


def strapdown_stats(
    imu_pre: ArrayLike, imu_seg: ArrayLike, peak: int, ft_rate_hz: float = 200.0
) -> NDArray[np.float32]:
    """The strapdown block of the segment statistics, shape (12, STRAPDOWN_COLS).

    ``imu_pre`` (>= STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES, 6): the aligned IMU rows
    just before the segment (:func:`segment_impact_pre`); its last ``STRAPDOWN_GUARD_SAMPLES``
    rows (the force's foot, where the sole may already touch) are integrated, the
    ``STRAPDOWN_PRE_SAMPLES`` before them are the constant-velocity reference window.
    ``imu_seg`` (L, 6): the segment's aligned IMU rows; ``peak``: the detected state 2
    (:func:`force_peak_index`), 1 <= peak < L. All at the F/T rate.

    With dv(t) the velocity change since the reference window (:func:`strapdown_velocity`, in
    the sensor frame of the window, m/s), v_r its mean over ``STRAPDOWN_REST_S`` after the peak
    (within the middle half of [peak, L); the stance, where a foot is at rest: v_r ~ minus the
    approach velocity, the carriage's V and the leg's descent) and E = min(L, peak +
    ``STRAPDOWN_HORIZON_S``) (the end, bounded so that the reference's noise cannot integrate
    over a long wheel period), column 0 holds in rows 0-2 dv at the peak, 3-5 v_r, 6-8 dv at
    E - 1, 9-11 s1 = the time integral of dv - v_r over [0, peak) [m] (the sole's travel from
    state 1 to state 2 if it rests in the stance); column 1 in rows 0-2 s2, the same over
    [peak, E) [m], then |v_r| and its part normal to gravity (horizontal) [m/s], v_r along
    gravity's up direction [m/s], |s1| and its horizontal part [m], |f_ref| [m/s^2]; rows 9-11
    zero.
    """
    seg = np.asarray(imu_seg, dtype=float)
    pre = _check_strapdown_pre(imu_pre, seg.shape, peak, ft_rate_hz)
    end = min(seg.shape[0], peak + int(round(STRAPDOWN_HORIZON_S * ft_rate_hz)))
    need = STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES
    if not (np.all(np.isfinite(pre[pre.shape[0] - need :])) and np.all(np.isfinite(seg[:end]))):
        raise SegmentError("NaN or inf in the IMU samples")
    dt = 1.0 / ft_rate_hz
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt_s must be > 0, got {dt}")
    out = np.zeros((12, STRAPDOWN_COLS), np.float32)
    _strapdown_stats_into(out, pre, seg, peak, ft_rate_hz)
    return out


def _strapdown_velocity(x: NDArray[np.float64], p: int, dt_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`strapdown_velocity` of checked samples ``x`` (6, n) (C-contiguous rows; the reference
    window: the first ``p`` columns). The same operations on the same floats, with fewer
    temporaries: the products of :func:`_qmul` written into preallocated buffers."""
    n = x.shape[1]
    theta = x[:3] * (0.5 * dt_s)
    tt = theta * theta
    ang = np.sqrt((tt[0] + tt[1]) + tt[2])  # np.sum(tt, axis=0): the same order over 3 rows
    half = 0.5 * ang
    if ang.min() > 1e-6:  # _rotvec_quat's value where every angle is above its series threshold
        k = np.sin(half) / ang
    else:
        k = np.where(ang > 1e-6, np.sin(half) / np.where(ang > 1e-6, ang, 1.0), 0.5 - ang * ang / 48.0)
    ha = np.cos(half) + 1j * (theta[0] * k)  # half of each sample interval's rotation
    hb = theta[1] * k + 1j * (theta[2] * k)
    qa, qb = _qmul(ha, hb, ha, hb)  # the whole interval's: exp(w dt) = exp(w dt / 2)^2
    b1, b2, b3, b4 = (np.empty(n, complex) for _ in range(4))
    s = 1
    while s < n:  # inclusive prefix product q_0 q_1 ... q_k (Hillis-Steele scan; associative)
        m = n - s
        a1, c1, a2, c2 = qa[:m], qb[:m], qa[s:], qb[s:]
        t1, t2, t3, t4 = b1[:m], b2[:m], b3[:m], b4[:m]
        np.multiply(a1, a2, out=t1)
        np.multiply(c1, np.conj(c2, out=t2), out=t2)
        np.multiply(a1, c2, out=t3)
        np.multiply(c1, np.conj(a2, out=t4), out=t4)
        np.subtract(t1, t2, out=a2)  # all four products are taken before q[s:] is overwritten
        np.add(t3, t4, out=c2)
        s *= 2
    # attitude at the middle of each interval: the end of the previous one, then half of this one
    pa = np.empty(n, complex)
    pb = np.empty(n, complex)
    pa[0], pb[0] = 1.0, 0.0
    pa[1:], pb[1:] = qa[:-1], qb[:-1]
    ma, mb = _qmul(pa, pb, ha, hb)
    norm = np.sqrt(np.abs(ma) ** 2 + np.abs(mb) ** 2)
    f = _rotate(ma / norm, mb / norm, x[3:])
    f_ref = np.add.reduce(f[:, :p], axis=1) / p  # .mean(axis=1): the sum / p
    dv = (f[:, p:] - f_ref[:, None]).cumsum(axis=1).T * dt_s
    return dv, f_ref


def _check_strapdown_pre(
    imu_pre: ArrayLike, seg_shape: tuple[int, ...], peak: int, ft_rate_hz: float
) -> NDArray[np.float64]:
    """:func:`strapdown_stats`' checks (``seg_shape``: the segment's shape), in its order; the
    pre-contact rows as floats."""
    pre = np.asarray(imu_pre, dtype=float)
    need = STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES
    if pre.ndim != 2 or pre.shape[1] != 6:
        raise ValueError(f"imu_pre: expected shape (n, 6), got {pre.shape}")
    if pre.shape[0] < need:
        raise SegmentError(
            f"too few pre-contact samples for the strapdown: {pre.shape[0]} (need >= {need} before the segment)"
        )
    if len(seg_shape) != 2 or seg_shape[1] != 6:
        raise ValueError(f"imu_seg: expected shape (L, 6), got {seg_shape}")
    n = seg_shape[0]
    if n < 2:
        raise SegmentError(f"segment too short: {n} samples")
    if not 1 <= peak < n:
        raise ValueError(f"peak must be in [1, {n}), got {peak}")
    if not ft_rate_hz > 0.0 or round(STRAPDOWN_HORIZON_S * ft_rate_hz) < 1:
        raise ValueError(f"ft_rate_hz must be > 0 and give the strapdown horizon one sample, got {ft_rate_hz}")
    return pre


def _strapdown_stats_into(
    out: NDArray[np.float32], pre: NDArray[np.float64], seg: NDArray[np.float64], peak: int, ft_rate_hz: float
) -> None:
    """:func:`strapdown_stats` of checked, finite samples into ``out`` (12, STRAPDOWN_COLS), zero."""
    n = seg.shape[0]
    dt = 1.0 / ft_rate_hz
    need = STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES
    g = STRAPDOWN_GUARD_SAMPLES
    # the rest window: 0.1-0.3 s after the peak (a foot's stance, settled), within the middle
    # half of [peak, L) for short segments; the horizon bounds the integration error's growth
    # (the reference window's noise, 4 mm/s^2, integrates to ~5 mm/s per second) and the cost
    lo = peak + min(int(round(STRAPDOWN_REST_S[0] * ft_rate_hz)), (n - peak) // 4)
    hi = max(min(peak + int(round(STRAPDOWN_REST_S[1] * ft_rate_hz)), peak + 3 * (n - peak) // 4), lo + 1)
    end = min(n, peak + int(round(STRAPDOWN_HORIZON_S * ft_rate_hz)))
    # the reference window, the guard rows and the segment to ``end``: (6, need + end), rows contiguous
    x = np.empty((6, need + end))
    x[:, :need] = pre[pre.shape[0] - need :].T
    x[:, need:] = seg[:end].T
    dv_all, f_ref = _strapdown_velocity(x, STRAPDOWN_PRE_SAMPLES, dt)
    dv = dv_all[g:]
    rest = np.add.reduce(dv[lo:hi], axis=0) / (hi - lo)  # .mean(axis=0)
    rel = dv - rest[None, :]
    s1 = np.add.reduce(rel[:peak], axis=0) * dt
    s2 = np.add.reduce(rel[peak:end], axis=0) * dt
    norm_f = math.sqrt(float(f_ref @ f_ref))
    up = f_ref / norm_f if norm_f > 0.0 else np.array([0.0, 0.0, 1.0])
    rest_up = float(rest @ up)
    s1_up = float(s1 @ up)
    rest2, s12 = float(rest @ rest), float(s1 @ s1)
    out[:, 0] = np.concatenate([dv[peak], rest, dv[end - 1], s1])
    out[:9, 1] = [
        *s2.tolist(),
        math.sqrt(rest2),
        math.sqrt(max(rest2 - rest_up * rest_up, 0.0)),  # the horizontal part (normal to gravity)
        rest_up,
        math.sqrt(s12),
        math.sqrt(max(s12 - s1_up * s1_up, 0.0)),
        norm_f,
    ]


@dataclass
class StreamingSegmenter:
    """Cut a live F/T + IMU stream of one leg into complete impacts.

    Push samples as they come (:meth:`push_ft`, :meth:`push_imu`, time stamps in seconds on
    one clock); :meth:`pop` yields each :class:`RawImpact` once its contact has ended and
    ``post_s`` more F/T samples have arrived. Each impact carries ``pre_s`` of samples
    before the threshold crossing: what :func:`segment_impact_pre` needs before the detected
    start (the tare window, ``TARE_SAMPLES + TARE_GUARD_SAMPLES``, inside the strapdown's
    ``STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES``, 170 ms at 200 Hz) plus the few samples
    by which the start is backed up from the crossing; 0.25 s (50 samples) leaves 80 ms for
    that. ``pre_s`` below the strapdown's need at ``ft_rate_hz`` is refused (ValueError). An
    impact that follows the previous one sooner than that carries fewer samples, and its
    segmentation fails with a :class:`SegmentError` that says so. The detector matches
    :func:`find_segment`: a rolling tare on the idle stream (its last 40 samples, i.e. next to
    contact, like the batch tare window), contact above ``threshold_n``. Pure: no clock, no I/O.
    """

    threshold_n: float = 2.0
    pre_s: float = 0.25
    post_s: float = 0.15
    max_impact_s: float = 40.0
    _ft: deque[tuple[float, NDArray[np.float64]]] = field(default_factory=deque, repr=False)
    _imu: deque[tuple[float, NDArray[np.float64]]] = field(default_factory=deque, repr=False)
    _in_contact: bool = field(default=False, repr=False)
    _contact_t: float = field(default=math.nan, repr=False)
    _end_t: float = field(default=math.nan, repr=False)
    _below: int = field(default=0, repr=False)
    _tare: float = field(default=math.nan, repr=False)
    _idle: deque[float] = field(default_factory=lambda: deque(maxlen=40), repr=False)
    _ready: deque[RawImpact] = field(default_factory=deque, repr=False)
    dropped: int = 0
    ft_rate_hz: float = 200.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ft_rate_hz) and self.ft_rate_hz > 0.0):
            raise ValueError(f"ft_rate_hz must be > 0, got {self.ft_rate_hz}")
        need = max(STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES, TARE_SAMPLES + TARE_GUARD_SAMPLES)
        need_s = need / self.ft_rate_hz
        if not (math.isfinite(self.pre_s) and self.pre_s >= need_s):
            raise ValueError(f"pre_s must be >= {need_s:.3f} s (the tare and strapdown windows), got {self.pre_s}")
        if not (math.isfinite(self.post_s) and self.post_s >= 0.0):
            raise ValueError(f"post_s must be >= 0, got {self.post_s}")

    def push_ft(self, t_s: float, sample: ArrayLike) -> None:
        """One F/T sample (6,) [N, N m] at ``t_s``. Non-finite samples are counted and dropped."""
        s = np.asarray(sample, dtype=float).reshape(-1)
        if s.size != 6:
            raise ValueError(f"F/T sample: expected 6 values, got {s.size}")
        if not np.all(np.isfinite(s)) or not math.isfinite(t_s):
            self.dropped += 1
            return
        if self._ft and t_s <= self._ft[-1][0]:
            raise ValueError(f"F/T time stamps must increase ({t_s} after {self._ft[-1][0]})")
        self._ft.append((float(t_s), s))
        fz = s[2]
        if not self._in_contact:
            if len(self._idle) >= 10 and fz - self._tare > self.threshold_n:
                self._in_contact = True
                self._contact_t = t_s
                self._below = 0
            else:
                self._idle.append(fz)
                self._tare = float(np.median(self._idle))
            # keep only the pre-contact window while idle
            while not self._in_contact and self._ft and self._ft[0][0] < t_s - self.pre_s:
                self._ft.popleft()
            while not self._in_contact and self._imu and self._imu[0][0] < t_s - self.pre_s:
                self._imu.popleft()
        else:
            if math.isnan(self._end_t):
                self._below = self._below + 1 if fz - self._tare <= self.threshold_n else 0
                if self._below >= 3:
                    self._end_t = t_s
                elif t_s - self._contact_t > self.max_impact_s:
                    self._reset(t_s)  # stuck in contact: drop it rather than emit a bogus impact
                    self.dropped += 1
                    return
            if not math.isnan(self._end_t) and t_s >= self._end_t + self.post_s:
                self._emit()

    def push_imu(self, t_s: float, sample: ArrayLike) -> None:
        """One IMU sample (6,) [rad/s, m/s^2] at ``t_s``."""
        s = np.asarray(sample, dtype=float).reshape(-1)
        if s.size != 6:
            raise ValueError(f"IMU sample: expected 6 values, got {s.size}")
        if not np.all(np.isfinite(s)) or not math.isfinite(t_s):
            self.dropped += 1
            return
        if self._imu and t_s <= self._imu[-1][0]:
            raise ValueError(f"IMU time stamps must increase ({t_s} after {self._imu[-1][0]})")
        self._imu.append((float(t_s), s))
        # bounded even when the F/T stream stops: idle, only the pre-contact window is kept
        # (as push_ft keeps it); in contact, at most the longest impact an emit can use
        keep_s = self.pre_s if not self._in_contact else self.max_impact_s + self.pre_s + self.post_s
        while self._imu and self._imu[0][0] < t_s - keep_s:
            self._imu.popleft()

    def _reset(self, t_s: float) -> None:
        self._in_contact = False
        self._end_t = math.nan
        self._contact_t = math.nan
        self._idle.clear()
        while self._ft and self._ft[0][0] < t_s - self.pre_s:
            self._ft.popleft()
        while self._imu and self._imu[0][0] < t_s - self.pre_s:
            self._imu.popleft()

    def _emit(self) -> None:
        ft_t = np.array([t for t, _ in self._ft])
        ft = np.array([s for _, s in self._ft])
        imu_t = np.array([t for t, _ in self._imu if t <= ft_t[-1] + 1e-9])
        imu = np.array([s for t, s in self._imu if t <= ft_t[-1] + 1e-9]).reshape(-1, 6)
        self._ready.append(RawImpact(ft=ft, ft_t_s=ft_t, imu=imu, imu_t_s=imu_t))
        last = float(ft_t[-1])
        self._ft.clear()
        while self._imu and self._imu[0][0] <= last:
            self._imu.popleft()
        self._in_contact = False
        self._end_t = math.nan
        self._contact_t = math.nan
        self._idle.clear()

    def pop(self) -> Iterator[RawImpact]:
        """Complete impacts found so far (each once)."""
        while self._ready:
            yield self._ready.popleft()
