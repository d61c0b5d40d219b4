"""The F/T tare is taken next to contact, so a record's start-up does not leak into the features."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from monitor.contact.features import (
    STRAPDOWN_GUARD_SAMPLES,
    STRAPDOWN_PRE_SAMPLES,
    TARE_GUARD_SAMPLES,
    TARE_SAMPLES,
    SegmentError,
    StreamingSegmenter,
    find_segment,
    impact_features,
    segment_impact_pre,
    tare_window,
)

BIAS = np.array([0.3, -0.2, -3.9, 0.01, -0.02, 0.005])


def impact(rng: np.random.Generator, start: int = 150, n: int = 400, startup: int = 20, offset: float = 0.0):
    """A synthetic impact (F/T at 200 Hz, IMU at 400 Hz) with contact from ``start``; the first
    ``startup`` F/T samples carry ``offset`` (N on the forces, a hundredth of it N m on the
    torques), as the carriage's start-up does in a simulated record."""
    ft = rng.normal(0.0, 0.15, (n, 6)) * np.array([1, 1, 1, 0.03, 0.03, 0.03]) + BIAS
    prof = np.zeros(n)
    prof[start : start + 20] = np.linspace(0.0, 40.0, 20)
    prof[start + 20 : start + 110] = 40.0
    prof[start + 110 : start + 120] = np.linspace(40.0, 0.0, 10)
    ft[:, 2] += prof
    ft[:, 0] += 0.2 * prof
    ft[:startup, :3] += offset
    ft[:startup, 3:] += 0.01 * offset
    imu = rng.normal(0.0, 0.01, (2 * n, 6))
    imu[:, 5] += 9.81
    return ft, imu


def test_tare_window_closed_form() -> None:
    assert tare_window(100) == (100 - TARE_SAMPLES - TARE_GUARD_SAMPLES, 100 - TARE_GUARD_SAMPLES)
    assert tare_window(TARE_SAMPLES + TARE_GUARD_SAMPLES) == (0, TARE_SAMPLES)
    with pytest.raises(SegmentError, match="too few pre-contact samples for the tare"):
        tare_window(TARE_SAMPLES + TARE_GUARD_SAMPLES - 1)


@pytest.mark.parametrize("offset", [-1.5, 0.8, 3.0])
def test_tare_ignores_the_first_samples(offset: float) -> None:
    """A record whose first samples carry an offset that the contact-adjacent window does not:
    the tare, the segment and the features are those of the same record without the offset."""
    ft, imu = impact(np.random.default_rng(3), offset=0.0)
    ft_off = ft.copy()
    ft_off[:20, :3] += offset
    ft_off[:20, 3:] += 0.01 * offset
    sig0, pre0, seg0 = segment_impact_pre(ft, imu)
    sig1, pre1, seg1 = segment_impact_pre(ft_off, imu)
    assert (seg1.start, seg1.end) == (seg0.start, seg0.end)
    lo, hi = tare_window(seg0.start)
    assert_allclose(seg1.tare, np.median(ft[lo:hi], axis=0), atol=1e-12)  # the window's median ...
    assert_allclose(seg1.tare, BIAS, atol=0.1)  # ... i.e. the sensor's bias, not bias + offset
    assert_allclose(sig1, sig0, atol=1e-12)
    assert_allclose(pre1, pre0, atol=1e-12)
    x0, _ = impact_features(ft, imu, stats=True)
    x1, _ = impact_features(ft_off, imu, stats=True)
    assert_allclose(x1, x0, atol=1e-6)
    # the old tare (median of the first 20 samples) would have shifted the tared forces by the offset
    assert abs(float(np.median(ft_off[:20, 0]) - np.median(ft[lo:hi, 0])) - offset) < 0.1


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**16), cut=st.integers(0, 110), offset=st.floats(-2.0, 4.0))
def test_segment_does_not_depend_on_the_record_before_the_window(seed: int, cut: int, offset: float) -> None:
    """Property: cutting a record anywhere before the tare window (a live stream's impact, a
    dataset record with its start-up) gives the same segment and the same tared signals."""
    ft, imu = impact(np.random.default_rng(seed), start=150, startup=20, offset=offset)
    sig0, pre0, seg0 = segment_impact_pre(ft, imu)
    if cut > seg0.start - (STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES):
        cut = 0
    sig1, pre1, seg1 = segment_impact_pre(ft[cut:], imu[2 * cut :])
    assert (seg1.start + cut, seg1.end + cut) == (seg0.start, seg0.end)
    assert_allclose(seg1.tare, seg0.tare, atol=1e-12)
    assert_allclose(sig1, sig0, atol=1e-9)
    assert_allclose(pre1, pre0, atol=1e-9)


def test_too_few_pre_contact_samples_is_a_segment_error() -> None:
    ft, imu = impact(np.random.default_rng(5), start=150)
    seg = find_segment(ft[:, 2])
    cut = seg.start - (TARE_SAMPLES + TARE_GUARD_SAMPLES) + 3  # 3 samples short of the tare window
    with pytest.raises(SegmentError, match="too few pre-contact samples for the tare"):
        find_segment(ft[cut:, 2])
    with pytest.raises(SegmentError, match="pre-contact"):
        impact_features(ft[cut:], imu[2 * cut :], stats=True)


def test_streaming_segmenter_delivers_the_tare_and_strapdown_windows() -> None:
    """The live segmenter's impacts carry enough pre-contact samples, and are tared like the
    dataset record they were cut from (the record's start-up offset is not in them)."""
    ft, imu = impact(np.random.default_rng(7), start=150, offset=2.5)
    stream = StreamingSegmenter()
    k_imu = 0
    for k in range(ft.shape[0]):
        t = k / 200.0
        while k_imu < imu.shape[0] and k_imu / 400.0 <= t:
            stream.push_imu(k_imu / 400.0, imu[k_imu])
            k_imu += 1
        stream.push_ft(t, ft[k])
    for j in range(40):
        stream.push_ft((ft.shape[0] + j) / 200.0, ft[-1])
    (raw,) = list(stream.pop())
    sig_s, pre_s, seg_s = segment_impact_pre(raw.ft, raw.imu, raw.ft_t_s, raw.imu_t_s)
    assert seg_s.start >= STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES
    sig_b, pre_b, seg_b = segment_impact_pre(ft, imu)
    assert_allclose(seg_s.tare, seg_b.tare, atol=1e-12)
    assert_allclose(sig_s, sig_b, atol=1e-6)  # same samples (the IMU resampled on the stream's own stamps)
    assert pre_s.shape == pre_b.shape


def test_streaming_segmenter_refuses_too_short_pre_s() -> None:
    with pytest.raises(ValueError, match="pre_s"):
        StreamingSegmenter(pre_s=0.1)
    with pytest.raises(ValueError, match="ft_rate_hz"):
        StreamingSegmenter(ft_rate_hz=0.0)
    with pytest.raises(ValueError, match="post_s"):
        StreamingSegmenter(post_s=-1.0)
    assert StreamingSegmenter().pre_s >= (STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES) / 200.0
