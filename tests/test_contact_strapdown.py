"""Strapdown velocity from the foot's IMU (features.strapdown_velocity / strapdown_stats)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from monitor.contact.features import (
    STATS_COLS,
    STRAPDOWN_COLS,
    STRAPDOWN_GUARD_SAMPLES,
    STRAPDOWN_PRE_SAMPLES,
    SegmentError,
    StreamingSegmenter,
    force_peak_index,
    segment_impact_pre,
    strapdown_stats,
    strapdown_velocity,
)

G = 9.80665
DT = 1.0 / 200.0


def _tilted(beta_rad: float, acc_world: np.ndarray) -> np.ndarray:
    """IMU rows (n, 6) of a sensor pitched by a constant ``beta_rad`` about y, not rotating,
    with the world acceleration ``acc_world`` (n, 3) (z up)."""
    r = Rotation.from_rotvec([0.0, beta_rad, 0.0])
    f_body = r.inv().apply(acc_world + np.array([0.0, 0.0, G]))
    return np.concatenate([np.zeros_like(f_body), f_body], axis=1)


def test_constant_deceleration_with_a_constant_tilt() -> None:
    """A tilted sensor decelerated at a0 for T: dv = R^T (-a0 T, 0, 0), in its own frame."""
    beta, a0, k = 0.2, 1.5, 40  # 0.2 rad pitch, 1.5 m/s^2 for 40 samples (0.2 s)
    acc = np.zeros((100, 3))
    acc[10 : 10 + k, 0] = -a0
    imu = _tilted(beta, acc)
    pre = _tilted(beta, np.zeros((30, 3)))
    dv, f_ref = strapdown_velocity(pre, imu, DT)
    r = Rotation.from_rotvec([0.0, beta, 0.0])
    assert_allclose(f_ref, r.inv().apply([0.0, 0.0, G]), atol=1e-12)
    assert_allclose(dv[-1], r.inv().apply([-a0 * k * DT, 0.0, 0.0]), atol=1e-12)
    assert_allclose(dv[:10], 0.0, atol=1e-12)
    # the rotated velocity is horizontal: normal to gravity (f_ref) in the sensor's frame
    assert_allclose(dv[-1] @ f_ref, 0.0, atol=1e-10)


def test_stats_of_a_foot_that_stops_in_its_stance() -> None:
    """Approach at V, a linear stop over [0, K) (the peak at K), then rest: the block holds
    v_r = -V (horizontal, as seen by the tilted sensor) and the travel V dt (K - 1) / 2."""
    beta, v0, k, n = 0.1, 0.2, 30, 200
    acc = np.zeros((STRAPDOWN_GUARD_SAMPLES + n, 3))
    acc[STRAPDOWN_GUARD_SAMPLES : STRAPDOWN_GUARD_SAMPLES + k, 0] = -v0 / (k * DT)
    rows = _tilted(beta, acc)
    pre = np.concatenate([_tilted(beta, np.zeros((STRAPDOWN_PRE_SAMPLES, 3))), rows[:STRAPDOWN_GUARD_SAMPLES]])
    blk = strapdown_stats(pre, rows[STRAPDOWN_GUARD_SAMPLES:], k, 200.0)
    assert blk.shape == (12, STRAPDOWN_COLS) and blk.dtype == np.float32
    r = Rotation.from_rotvec([0.0, beta, 0.0])
    assert_allclose(blk[0:3, 0], r.inv().apply([-v0, 0.0, 0.0]), atol=1e-6)  # dv at the peak: stopped
    assert_allclose(blk[3:6, 0], r.inv().apply([-v0, 0.0, 0.0]), atol=1e-6)  # v_r
    s1 = v0 * DT * (k - 1) / 2.0  # rectangle sum of the linearly falling speed
    assert_allclose(blk[9:12, 0], r.inv().apply([s1, 0.0, 0.0]), rtol=1e-5, atol=1e-8)
    assert_allclose(blk[0:3, 1], 0.0, atol=1e-7)  # no travel in the stance
    assert_allclose(blk[3:9, 1], [v0, v0, 0.0, s1, s1, G], rtol=1e-5, atol=1e-7)
    assert np.all(blk[9:, 1] == 0.0)


def test_pure_rotation_without_translation_gives_no_velocity() -> None:
    """A sensor spinning on the spot (3-axis, varying rates up to ~2 rad/s) over 1.5 s: the
    strapdown's velocity stays ~0; ignoring the rotation would give metres per second."""
    sub = 8  # fine steps per sample: block means like a real IMU's output
    n = 300 + 30
    t = (np.arange(n * sub) + 0.5) * DT / sub
    w = np.stack([1.5 * np.sin(2.0 * t), 2.0 + 0.5 * np.cos(3.0 * t), 0.8 * np.sin(1.3 * t + 0.4)], axis=1)
    rot = Rotation.identity()
    f_fine = np.zeros((n * sub, 3))
    for j in range(n * sub):  # exact-enough attitude: tiny steps of the rate
        half = Rotation.from_rotvec(w[j] * DT / sub / 2.0)
        f_fine[j] = (rot * half).inv().apply([0.0, 0.0, G])
        rot = rot * half * half
    imu = np.concatenate([w.reshape(n, sub, 3).mean(axis=1), f_fine.reshape(n, sub, 3).mean(axis=1)], axis=1)
    dv, f_ref = strapdown_velocity(imu[:30], imu[30:], DT)
    assert_allclose(np.linalg.norm(f_ref), G, rtol=1e-4)
    assert np.max(np.linalg.norm(dv, axis=1)) < 1e-3  # m/s, after 1.5 s of spinning (a summed rotation vector: 2.5)
    naive = np.cumsum(imu[30:, 3:] - imu[:30, 3:].mean(axis=0), axis=0) * DT
    assert np.max(np.linalg.norm(naive, axis=1)) > 1.0


def test_bad_input() -> None:
    good = np.tile([0.0, 0.0, 0.0, 0.0, 0.0, G], (40, 1))
    with pytest.raises(SegmentError, match="too few"):
        strapdown_velocity(good[:1], good, DT)
    bad = good.copy()
    bad[3, 4] = np.nan
    with pytest.raises(SegmentError, match="NaN"):
        strapdown_velocity(bad, good, DT)
    with pytest.raises(SegmentError, match="NaN"):
        strapdown_velocity(good, bad, DT)
    with pytest.raises(ValueError, match=r"\(P, 6\)"):
        strapdown_velocity(good[:, :5], good, DT)
    with pytest.raises(ValueError, match="dt_s"):
        strapdown_velocity(good, good, 0.0)
    with pytest.raises(SegmentError, match="pre-contact"):
        strapdown_stats(good[: STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES - 1], good, 5)
    with pytest.raises(ValueError, match="peak"):
        strapdown_stats(good, good, 0)
    with pytest.raises(SegmentError, match="NaN"):
        strapdown_stats(good, bad, 5)


def test_on_a_simulated_foot_and_from_the_stream() -> None:
    """On simulated impacts the strapdown sees the carriage's V and the travel to state 2; a live
    stream's impact (0.2 s before contact) carries enough pre-contact samples for it."""
    from monitor.sim.impacts import ImpactSpec, simulate_impacts

    specs = [ImpactSpec("planar_foot", "quartz_sand", 0.0, 0.0, 0.22, 40.0)]
    specs.append(ImpactSpec("locked_wheel", "desert_sand", np.radians(10.0), np.radians(30.0), 0.12, 30.0))
    for imp in simulate_impacts(specs, seed=3):
        sig, pre, seg = segment_impact_pre(imp.ft, imp.imu)
        peak = force_peak_index(sig[:, 2])
        blk = strapdown_stats(pre, sig[:, 6:], peak)
        v = imp.spec.speed_m_s
        # |v_r| = sqrt(V^2 + descent^2): the approach velocity the stance took out (descent 0.08 m/s)
        assert abs(float(np.sqrt(blk[3, 1] ** 2 - 0.08**2)) - v) < 0.008
        assert abs(float(blk[9, 0]) - imp.travel1_m) < 4e-3  # travel to state 2 [m]; D1 = -travel1
        # the same impact cut from a live stream: 0.2 s kept before contact
        stream = StreamingSegmenter()
        ft_t = imp.ft_t0_s + np.arange(len(imp.ft)) / imp.ft_rate_hz
        imu_t = imp.imu_t0_s + np.arange(len(imp.imu)) / imp.imu_rate_hz
        k = 0
        for j, tj in enumerate(ft_t):
            while k < len(imu_t) and imu_t[k] <= tj:
                stream.push_imu(float(imu_t[k]), imp.imu[k])
                k += 1
            stream.push_ft(float(tj), imp.ft[j])
        for j in range(40):  # idle samples after the record so that the impact completes
            stream.push_ft(float(ft_t[-1] + (j + 1) / 200.0), imp.ft[-1])
        (raw,) = list(stream.pop())
        sig2, pre2, _ = segment_impact_pre(raw.ft, raw.imu, raw.ft_t_s, raw.imu_t_s)
        assert pre2.shape[0] == STRAPDOWN_PRE_SAMPLES + STRAPDOWN_GUARD_SAMPLES
        blk2 = strapdown_stats(pre2, sig2[:, 6:], force_peak_index(sig2[:, 2]))
        assert abs(float(blk2[9, 0]) - imp.travel1_m) < 4e-3
    # the shipped estimator (strapdown block) refuses a record that starts too close to contact
    import torch

    from monitor.contact.estimator import ContactEstimator
    from monitor.status import Level

    torch.set_num_threads(1)
    est = ContactEstimator()
    assert est.n_stats_cols == STATS_COLS
    assert est.predict(imp.ft, imp.imu).level is Level.OK
    cut = seg.start - 25  # 25 F/T samples before contact: enough for the tare, not for the strapdown
    r = est.predict(imp.ft[cut:], imp.imu[2 * cut :])
    assert r.level is Level.ERROR and "pre-contact" in r.reason and r.D1_m is None


@settings(max_examples=25, deadline=None)
@given(
    rotvec=st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    seed=st.integers(0, 2**16),
)
def test_the_sensor_mount_does_not_matter(rotvec: list[float], seed: int) -> None:
    """Property: the same motion seen by a sensor mounted with any fixed rotation M gives the
    velocity change rotated by M^T (its own reference frame), so |dv| and dv . f_ref do not change."""
    rng = np.random.default_rng(seed)
    n = 120
    w = rng.normal(0.0, 0.5, (n + 30, 3))  # rates [rad/s] and specific forces in the first mount
    w[:30] = 0.0
    f = rng.normal(0.0, 1.0, (n + 30, 3)) + np.array([0.0, 0.0, G])
    f[:30] = [0.0, 0.0, G]
    imu = np.concatenate([w, f], axis=1)
    m = Rotation.from_rotvec(rotvec).inv()
    imu_m = np.concatenate([m.apply(w), m.apply(f)], axis=1)
    dv, f_ref = strapdown_velocity(imu[:30], imu[30:], DT)
    dv_m, f_ref_m = strapdown_velocity(imu_m[:30], imu_m[30:], DT)
    assert_allclose(dv_m, m.apply(dv), atol=1e-9)
    assert_allclose(np.linalg.norm(dv_m, axis=1), np.linalg.norm(dv, axis=1), atol=1e-9)
    assert_allclose(dv_m @ f_ref_m, dv @ f_ref, atol=1e-8)
