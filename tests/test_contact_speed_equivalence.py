"""The feature step's fast paths against plain reference twins (the formulas they replace).

Each fast path in ``monitor.contact.features`` (Python-float medians, one ``np.interp`` call per
channel on only the rows that are read, the mean/std as explicit reductions, the buffered
quaternion scan, the direct ``pywt.dwt`` levels) must give the same floats as the numpy
expression it replaced; here on a few simulated impacts, compared with ``np.array_equal``.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import pywt

from monitor.contact import features as F


@pytest.fixture(scope="module")
def impacts() -> list[tuple[np.ndarray, np.ndarray]]:
    from monitor.sim.impacts import ImpactSpec, simulate_impacts

    specs = [
        ImpactSpec("planar_foot", "quartz_sand", 0.0, 0.0, 0.22, 40.0),
        ImpactSpec("locked_wheel", "desert_sand", np.radians(10.0), np.radians(30.0), 0.12, 30.0),
    ]
    out = [(imp.ft, imp.imu) for imp in simulate_impacts(specs, seed=5)]
    # a long synthetic contact (a driving wheel's length: block-averaged before the DWT)
    rng = np.random.default_rng(2)
    n, start, stop = 1200, 200, 1000
    ft = rng.normal(0.0, 0.2, (n, 6)) + np.array([0.3, -0.2, -3.9, 0.0, 0.0, 0.0])
    load = np.zeros(n)
    load[start:stop] = 40.0 * np.sin(np.linspace(0.0, np.pi, stop - start)) ** 0.5
    ft[:, 2] += load
    ft[:, 0] += 0.2 * load
    imu = rng.normal(0.0, 0.01, (2 * n, 6))
    imu[:, 5] += 9.81
    out.append((ft, imu))
    return out


def _ref_robust(x: np.ndarray) -> tuple[float, float]:
    t = float(np.median(x))
    return t, float(1.4826 * np.median(np.abs(x - t)))


def _ref_segment_stats(x: np.ndarray, dt: float, p: int) -> np.ndarray:
    n = x.shape[0]
    a, b = x[:p], x[p:]
    out = np.zeros((12, F.SEGMENT_STATS_COLS), np.float32)
    out[:, 0] = a.mean(axis=0)
    out[:, 1] = b.mean(axis=0)
    out[:, 2] = a.sum(axis=0) * dt
    out[:, 3] = b.sum(axis=0) * dt
    out[:, 4] = x[p]
    out[:, 5] = x.std(axis=0)
    out[:3, 6] = (np.log(n * dt), p * dt, (n - p) * dt)
    out[:, 7] = (np.arange(n, dtype=float) * dt) @ x * dt
    return out


def _ref_strapdown_velocity(pre: np.ndarray, seg: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    x = np.concatenate([pre, seg], axis=0).T
    n = x.shape[1]
    ha, hb = F._rotvec_quat(x[:3] * (0.5 * dt_s))
    qa, qb = F._qmul(ha, hb, ha, hb)
    s = 1
    while s < n:
        qa[s:], qb[s:] = F._qmul(qa[:-s], qb[:-s], qa[s:], qb[s:])
        s *= 2
    pa = np.concatenate([np.ones(1, complex), qa[:-1]])
    pb = np.concatenate([np.zeros(1, complex), qb[:-1]])
    ma, mb = F._qmul(pa, pb, ha, hb)
    norm = np.sqrt(np.abs(ma) ** 2 + np.abs(mb) ** 2)
    f = F._rotate(ma / norm, mb / norm, x[3:])
    p = pre.shape[0]
    f_ref = f[:, :p].mean(axis=1)
    return np.cumsum(f[:, p:] - f_ref[:, None], axis=1).T * dt_s, f_ref


def _ref_peak(f: np.ndarray, halfwidth: int = 2) -> int:
    k0 = int(np.flatnonzero(f >= 0.9 * f.max())[0])
    for k in range(k0, f.size):
        if f[k] >= f[max(0, k - halfwidth) : k + halfwidth + 1].max():
            return k
    return k0


def test_robust_and_median_rows_match_np_median() -> None:
    rng = np.random.default_rng(0)
    for n in (19, 20, 21):
        x = rng.normal(0.0, 2.0, (n, 6))
        x[3] = x[5]  # ties
        assert np.array_equal(F._median_rows(x), np.median(x, axis=0))
        for c in range(6):
            assert F._robust(x[:, c]) == _ref_robust(x[:, c])


def test_peak_index_matches_the_plain_scan() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        f = np.cumsum(rng.normal(0.0, 1.0, int(rng.integers(5, 400)))) + 50.0
        assert F._peak_index(f) == _ref_peak(f)
    flat = np.full(80, 3.0)
    assert F._peak_index(flat) == _ref_peak(flat)


def test_segment_rows_alignment_matches_the_whole_record(impacts: list[tuple[np.ndarray, np.ndarray]]) -> None:
    for ft, imu in impacts:
        full, seg, ft_t, imu_t, i, _ = F._segment_all(ft, imu, None, None, 200.0, 400.0, 34)
        whole = F.align_imu(ft_t, imu_t, i)
        rows = slice(seg.start - 34, seg.end)
        assert np.array_equal(full[rows, 6:], whole[rows])
        # the stamps given explicitly take the whole-record path: the same rows
        full2 = F._segment_all(ft, imu, ft_t, imu_t, 200.0, 400.0, 34)[0]
        assert np.array_equal(full2[:, 6:], whole)
        assert np.array_equal(full2[rows], full[rows])


def test_stats_strapdown_and_dwt_match_their_references(impacts: list[tuple[np.ndarray, np.ndarray]]) -> None:
    for ft, imu in impacts:
        sig, pre, rel, seg = F.segment_impact_release(ft, imu)
        p = min(max(_ref_peak(sig[:, 2]), 1), sig.shape[0] - 1)
        assert np.array_equal(F.segment_stats(sig), _ref_segment_stats(sig, 1.0 / 200.0, p))
        dv, f_ref = F.strapdown_velocity(pre[:30], np.concatenate([pre[30:], sig[:, 6:]]), 0.005)
        dv0, f_ref0 = _ref_strapdown_velocity(pre[:30], np.concatenate([pre[30:], sig[:, 6:]]), 0.005)
        assert np.array_equal(dv, dv0) and np.array_equal(f_ref, f_ref0)
        q = max(1, -(-sig.shape[0] // 320))
        x = sig if q == 1 else sig[: (sig.shape[0] // q) * q].reshape(-1, q, 12).mean(axis=1)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Level value of .* is too high", category=UserWarning)
            coeffs = pywt.wavedec(x, "db4", level=5, axis=0, mode="symmetric")
        det = np.concatenate(coeffs[1:], axis=0)
        ref = np.zeros((12, F.feature_length(320)), np.float32)
        k = min(det.shape[0], ref.shape[1])
        ref[:, :k] = det[:k].T
        assert np.array_equal(F.dwt_features(sig, 320), ref)
        x_all, _ = F.impact_features(ft, imu, stats=True, release=True)
        assert np.array_equal(x_all, F.contact_features(sig, 320, imu_pre=pre, release=rel))


def _bounce() -> tuple[np.ndarray, np.ndarray]:
    """F_z back to zero two samples after contact, then a second load: the release window starts
    before the segment."""
    rng = np.random.default_rng(1)
    n, s = 200, 60
    ft = rng.normal(0.0, 0.05, (n, 6))
    ft[:, 2] -= 3.0
    fz = np.zeros(n)
    fz[s], fz[s + 1], fz[s + 2] = 20.0, 40.0, -1.0
    fz[s + 3 : s + 30] = 30.0 + 5.0 * np.sin(np.linspace(0.0, np.pi, 27))
    ft[:, 2] += fz
    imu = rng.normal(0.0, 0.01, (2 * n, 6))
    imu[:, 5] += 9.81
    return ft, imu


@pytest.mark.parametrize("pre_samples", [0, 2, 3])
def test_release_window_before_the_segment_is_aligned(pre_samples: int) -> None:
    ft, imu = _bounce()
    sig, pre, rel, seg = F.segment_impact_release(ft, imu, pre_samples=pre_samples, pitch=False)
    assert np.isfinite(rel).all() and np.isfinite(sig).all() and np.isfinite(pre).all()
    # the same block as the whole record's alignment gives (explicit stamps take that path)
    ft_t, imu_t = np.arange(ft.shape[0]) / 200.0, np.arange(imu.shape[0]) / 400.0
    ref = F.segment_impact_release(ft, imu, ft_t, imu_t, pre_samples=pre_samples, pitch=False)
    np.testing.assert_array_equal(rel, ref[2])
    np.testing.assert_array_equal(sig, ref[0])


def test_array_subclasses_and_bad_rates(impacts: list[tuple[np.ndarray, np.ndarray]]) -> None:
    from monitor.contact.estimator import ContactEstimator

    ft, imu = impacts[0]
    with warnings.catch_warnings():  # np.matrix warns that it is not recommended: a caller's choice
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        m_ft, m_imu = np.matrix(ft), np.matrix(imu)
    ref = F.segment_impact_release(ft, imu)
    mat = F.segment_impact_release(m_ft, m_imu)
    for a, b in zip(ref[:3], mat[:3], strict=True):
        np.testing.assert_array_equal(a, b)
    est = ContactEstimator()
    assert est.predict(m_ft, imu) == est.predict(ft, imu)
    for rates in ((200.0, 0.0), (0.0, 400.0), (200.0, float("inf")), (float("nan"), 400.0)):
        with pytest.raises(ValueError, match="must be finite and > 0"):
            F.segment_impact_release(ft, imu, ft_rate_hz=rates[0], imu_rate_hz=rates[1])
