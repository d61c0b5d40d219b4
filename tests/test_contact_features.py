"""Segmentation, IMU alignment, DWT feature matrix and the streaming segmenter."""

from __future__ import annotations

import numpy as np
import pytest
import pywt
from numpy.testing import assert_allclose

from monitor.contact.features import (
    DEFAULT_MAX_SEGMENT,
    SegmentError,
    StreamingSegmenter,
    align_imu,
    dwt_features,
    feature_length,
    find_segment,
    impact_features,
)


def synthetic_impact(
    rng: np.random.Generator, n: int = 300, start: int = 100, length: int = 120, peak: float = 40.0
) -> tuple[np.ndarray, np.ndarray]:
    ft = rng.normal(0, 0.2, (n, 6)) + np.array([0.3, -0.2, -3.9, 0, 0, 0])
    prof = np.zeros(n)
    ramp = 20
    prof[start : start + ramp] = np.linspace(0, peak, ramp)
    prof[start + ramp : start + length - 10] = peak
    prof[start + length - 10 : start + length] = np.linspace(peak, 0, 10)
    ft[:, 2] += prof
    ft[:, 0] += 0.2 * prof
    imu = rng.normal(0, 0.01, (2 * n, 6))
    imu[:, 5] += 9.81
    return ft, imu


def test_find_segment_on_synthetic() -> None:
    ft, _ = synthetic_impact(np.random.default_rng(0))
    seg = find_segment(ft[:, 2])
    assert abs(seg.start - 100) <= 1
    assert abs(seg.end - 220) <= 2


def test_segment_errors() -> None:
    rng = np.random.default_rng(1)
    with pytest.raises(SegmentError, match="too few"):
        find_segment(rng.normal(0, 0.1, 10))
    with pytest.raises(SegmentError, match="no contact"):
        find_segment(rng.normal(0, 0.1, 300))
    f = rng.normal(0, 0.1, 300)
    f[5] = np.nan
    with pytest.raises(SegmentError, match="NaN"):
        find_segment(f)
    f = rng.normal(0, 0.1, 300)
    f[100:] += 30.0
    with pytest.raises(SegmentError, match="never breaks"):
        find_segment(f)


def test_align_imu_linear_signal_exact() -> None:
    ft_t = np.arange(100) / 200.0
    imu_t = np.arange(200) / 400.0
    imu = np.stack([2.0 * imu_t + c for c in range(6)], axis=1)
    out = align_imu(ft_t, imu_t, imu)
    inner = (ft_t >= imu_t[0] + 1.25e-3) & (ft_t <= imu_t[-1] - 1.25e-3)
    assert_allclose(out[inner], np.stack([2.0 * ft_t[inner] + c for c in range(6)], axis=1), atol=1e-12)


def test_dwt_matches_pywt_and_pads() -> None:
    rng = np.random.default_rng(2)
    sig = rng.normal(size=(250, 12))
    x = dwt_features(sig)
    n = feature_length()
    assert x.shape == (12, n)
    ref = np.concatenate(pywt.wavedec(sig[:, 4], "db4", level=5)[1:])
    assert_allclose(x[4, : ref.size], ref, rtol=1e-5, atol=1e-6)
    assert np.all(x[:, ref.size :] == 0)


def test_feature_length_value() -> None:
    # db4 (filter 8), symmetric mode: 320 -> 163, 85, 46, 26, 16 detail coefficients
    assert feature_length(320) == 163 + 85 + 46 + 26 + 16
    assert DEFAULT_MAX_SEGMENT == 320


def test_long_segments_block_averaged() -> None:
    sig = np.tile(np.arange(1000.0)[:, None], (1, 12))
    x = dwt_features(sig, 320)
    assert x.shape == (12, feature_length(320))
    assert np.all(np.isfinite(x))


def test_impact_features_wrong_channels() -> None:
    rng = np.random.default_rng(3)
    ft, imu = synthetic_impact(rng)
    with pytest.raises(ValueError, match=r"\(n, 6\)"):
        impact_features(ft[:, :5], imu)
    x, seg = impact_features(ft, imu)
    assert x.shape == (12, feature_length())


def test_streaming_segmenter_matches_batch() -> None:
    rng = np.random.default_rng(4)
    ft1, imu1 = synthetic_impact(rng, n=300, start=100, length=120)
    ft2, imu2 = synthetic_impact(rng, n=300, start=80, length=150)
    ft = np.concatenate([ft1, ft2])
    imu = np.concatenate([imu1, imu2])
    seg = StreamingSegmenter(threshold_n=2.0)
    found = []
    k_imu = 0
    for k in range(ft.shape[0]):
        t = k / 200.0
        while k_imu < imu.shape[0] and k_imu / 400.0 <= t:
            seg.push_imu(k_imu / 400.0, imu[k_imu])
            k_imu += 1
        seg.push_ft(t, ft[k])
        found.extend(seg.pop())
    assert len(found) == 2
    for raw, true_start in zip(found, (100, 380), strict=True):
        x, s = impact_features(raw.ft, raw.imu, raw.ft_t_s, raw.imu_t_s)
        assert abs(raw.ft_t_s[s.start] * 200.0 - true_start) <= 1.5
        assert raw.imu.shape[1] == 6 and x.shape[0] == 12
    with pytest.raises(ValueError, match="6 values"):
        seg.push_ft(100.0, np.zeros(5))
    seg.push_ft(100.0, np.full(6, np.nan))
    assert seg.dropped == 1



def test_streaming_segmenter_imu_buffer_is_bounded_when_the_ft_stream_stops() -> None:
    seg = StreamingSegmenter(threshold_n=2.0)
    for k in range(20):
        seg.push_ft(k / 200.0, np.zeros(6))
    for k in range(40_000):                      # 100 s of IMU at 400 Hz, no F/T
        seg.push_imu(0.1 + k / 400.0, np.zeros(6))
    assert len(seg._imu) <= int(seg.pre_s * 400) + 1
    # in contact the cap is the longest impact an emit can use
    seg2 = StreamingSegmenter(threshold_n=2.0, max_impact_s=1.0)
    for k in range(20):
        seg2.push_ft(k / 200.0, np.zeros(6))
    seg2.push_ft(0.1, np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0]))   # contact
    assert seg2._in_contact
    for k in range(4_000):
        seg2.push_imu(0.1 + k / 400.0, np.zeros(6))
    assert len(seg2._imu) <= int((1.0 + seg2.pre_s + seg2.post_s) * 400) + 1

def test_segment_stats_closed_form() -> None:
    from monitor.contact.features import (
        SEGMENT_STATS_COLS,
        STATS_COLS,
        contact_features,
        force_peak_index,
        segment_stats,
    )

    n = 100
    sig = np.zeros((n, 12))
    sig[:, 2] = np.concatenate([np.linspace(0.0, 40.0, 30), np.full(n - 30, 35.0)])  # z force, peak at 29
    sig[:, 0] = 2.0  # a steady level: invisible to the detail coefficients
    sig[:, 9] = np.arange(n) * 0.01  # a ramp
    assert force_peak_index(sig[:, 2]) == 29
    s = segment_stats(sig, 200.0)
    assert s.shape == (12, SEGMENT_STATS_COLS)
    dt = 1 / 200
    assert_allclose(s[0, :5], [2.0, 2.0, 2.0 * 29 * dt, 2.0 * 71 * dt, 2.0], rtol=1e-6)
    assert_allclose(s[0, 5], 0.0, atol=1e-7)
    assert_allclose(s[2, 4], 40.0, rtol=1e-6)
    assert_allclose(s[:3, 6], [np.log(n * dt), 29 * dt, 71 * dt], rtol=1e-6)
    assert np.all(s[3:, 6] == 0.0)
    t = np.arange(n) * dt
    assert_allclose(s[9, 7], np.sum(t * sig[:, 9]) * dt, rtol=1e-5)  # first time moment
    assert_allclose(s[0, 7], 2.0 * np.sum(t) * dt, rtol=1e-5)
    # the detail coefficients of a constant are ~0 away from the edges; the statistics carry it
    x = contact_features(sig, 320, n_stats_cols=SEGMENT_STATS_COLS)  # the layout before the strapdown block
    assert x.shape == (12, feature_length(320) + SEGMENT_STATS_COLS)
    assert_allclose(x[:, : feature_length(320)], dwt_features(sig, 320))
    with pytest.raises(SegmentError, match="before contact"):  # the strapdown block needs the pre-contact IMU
        contact_features(sig, 320)
    x10 = contact_features(sig, 320, imu_pre=np.tile([0.0, 0, 0, 0, 0, 9.81], (40, 1)))
    assert x10.shape == (12, feature_length(320) + STATS_COLS)
    assert_allclose(x10[:, : x.shape[1]], x)
    with pytest.raises(ValueError, match="n_stats_cols"):
        contact_features(sig, 320, n_stats_cols=9)
    assert_allclose(contact_features(sig, 320, stats=False), dwt_features(sig, 320))
    with pytest.raises(SegmentError, match="NaN"):
        segment_stats(np.full((10, 12), np.nan))
    with pytest.raises(ValueError, match=r"\(L, 12\)"):
        segment_stats(np.zeros((10, 11)))


def test_segment_stats_use_the_full_rate_segment() -> None:
    """A long (wheel-like) segment is block-averaged for the DWT, not for its statistics."""
    from monitor.contact.features import contact_features, segment_stats

    rng = np.random.default_rng(3)
    n = 2000
    sig = rng.normal(0.0, 0.1, (n, 12))
    sig[:, 2] += 30.0
    sig[:, 4] += 0.5
    s = segment_stats(sig)
    assert_allclose(s[4, 0:2].mean(), 0.5, atol=0.02)
    assert_allclose(s[:3, 6].tolist()[0], np.log(n / 200.0), rtol=1e-6)
    x = contact_features(sig, 320, imu_pre=np.tile([0.0, 0, 0, 0, 0, 9.81], (40, 1)))
    assert np.all(np.isfinite(x))
