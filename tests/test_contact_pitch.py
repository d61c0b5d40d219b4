"""The release block's pitch row (v12): the soil shear from the integrated gyro, the physical D2 prior."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import readout_meta, unit_norm

from monitor.contact.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from monitor.contact.features import (
    PITCH_NAMES,
    PITCH_ROW,
    PITCH_STIFFNESS_N_RAD,
    RELEASE_CHANNELS,
    RELEASE_COLS,
    STATS_COLS,
    SegmentError,
    feature_length,
    find_segment,
    release_pitch,
    segment_impact_release,
    tare_window,
)
from monitor.contact.model import TwoBranchCNN
from monitor.contact.readout import _GATE_OFF, fit_readout

MODES = ("driving_wheel", "locked_wheel", "planar_foot")
HOLD_N, BETA, N_G, SX_G = -6.0, -0.35, 40.0, -20.0  # s_x = HOLD + BETA N while unloading; stance N, s_x
T_C, T_S, T_U, T_R = 0.5, 0.6, 1.0, 1.0587  # contact, stance, unloading start, release [s]


def _impact(grade_deg: float, gyro_bias: float = 0.0, seed: int | None = None, t_end: float = 1.6):
    """A foot impact on a grade: the soil's normal force N(t) and shear s_x(t) (known, piecewise
    linear), the F/T (200 Hz block means of the world forces + a bias) and the IMU (400 Hz block
    means of the pitch rate s_x / K_p + ``gyro_bias``, white noise with ``seed``)."""
    a = math.radians(grade_deg)
    dt = 1.0 / 6400.0
    t = (np.arange(int(round(t_end / dt))) + 0.5) * dt
    n = np.interp(t, [0.0, T_C, T_S, T_U, T_R, T_R + 1e-9, 9.0], [0.0, 0.0, N_G, N_G, 0.0, 0.0, 0.0])
    sx = np.where((t > T_U) & (t < T_R), HOLD_N + BETA * n, SX_G * n / N_G)
    fwx = math.cos(a) * sx - math.sin(a) * n
    fwz = math.sin(a) * sx + math.cos(a) * n
    ft = np.zeros((t.size // 32, 6))
    ft[:, 0] = fwx[: ft.shape[0] * 32].reshape(-1, 32).mean(axis=1)
    ft[:, 2] = fwz[: ft.shape[0] * 32].reshape(-1, 32).mean(axis=1) + 1.3  # + a bias (tared)
    tb = np.arange(t.size // 16 + 1) * 16 * dt  # IMU sample boundaries
    sx_b = np.interp(tb, np.r_[0.0, t + 0.5 * dt], np.r_[0.0, sx])
    imu = np.zeros((tb.size - 1, 6))
    imu[:, 1] = np.diff(sx_b / PITCH_STIFFNESS_N_RAD) / (16 * dt) + gyro_bias
    imu[:, 5] = 9.81
    if seed is not None:
        imu[:, 1] += np.random.default_rng(seed).normal(0.0, 0.003, imu.shape[0])
    return ft, imu


def _expected(grade_deg: float) -> float:
    """k_x D2 [N] of :func:`_impact`: s_x(t2) - s_x(t3) + (N(t3) - N(t2)) tan(a), t3 the zero of
    the world-vertical force (while N > 0 uphill; the release downhill and on the level)."""
    a = math.radians(grade_deg)
    n3 = -math.sin(a) * HOLD_N / (math.sin(a) * BETA + math.cos(a))
    if grade_deg <= 0.0 or n3 <= 0.0:
        return SX_G - N_G * math.tan(a)
    sx3 = HOLD_N + BETA * n3
    return SX_G - sx3 + (n3 - N_G) * math.tan(a)


@pytest.mark.parametrize("grade_deg", [8.0, 4.0, 0.0, -5.0, -10.0])
def test_pitch_row_recovers_the_known_shear_and_d2(grade_deg: float) -> None:
    ft, imu = _impact(grade_deg)
    _, _, rel, _ = segment_impact_release(ft, imu)
    v = dict(zip(PITCH_NAMES, rel[PITCH_ROW, : len(PITCH_NAMES)].astype(float), strict=True))
    np.testing.assert_allclose(v["shear_state2_n"], SX_G, atol=0.05)
    np.testing.assert_allclose(v["grade_rad"], math.radians(grade_deg), atol=2e-3)
    np.testing.assert_allclose(v["grade_load_n"], N_G * math.tan(math.radians(grade_deg)), atol=0.1)
    np.testing.assert_allclose(v["hold_n"], HOLD_N, atol=0.05)  # s_x extrapolated to N = 0: the cohesion's hold
    np.testing.assert_allclose(v["kx_d2_n"], _expected(grade_deg), atol=0.1)
    assert v["crossing"] == float(grade_deg > 1.3)
    if grade_deg > 1.3:  # the crossing leads the release by N3 / |dN/dt|
        a = math.radians(grade_deg)
        n3 = -math.sin(a) * HOLD_N / (math.sin(a) * BETA + math.cos(a))
        np.testing.assert_allclose(v["lead_s"], n3 / (N_G / (T_R - T_U)), rtol=0.05)
        np.testing.assert_allclose(v["kx_d2_crossing_n"], v["kx_d2_n"])  # it leads by > 0.6 ms: taken
    # the v11 part of the block is untouched and the pitch row is the only one added
    _, _, rel11, _ = segment_impact_release(ft, imu, pitch=False)
    assert np.all(rel11[PITCH_ROW] == 0.0) and PITCH_ROW not in RELEASE_CHANNELS
    rest = [r for r in range(12) if r != PITCH_ROW]
    np.testing.assert_array_equal(rel[rest], rel11[rest])


def test_pitch_row_removes_the_gyro_bias_and_tolerates_noise() -> None:
    ref = segment_impact_release(*_impact(8.0))[2][PITCH_ROW, : len(PITCH_NAMES)]
    biased = segment_impact_release(*_impact(8.0, gyro_bias=0.02))[2][PITCH_ROW, : len(PITCH_NAMES)]
    np.testing.assert_allclose(biased, ref, atol=0.05)  # the bias is taken out on the tare window
    noisy = segment_impact_release(*_impact(8.0, seed=4))[2][PITCH_ROW, : len(PITCH_NAMES)]
    np.testing.assert_allclose(noisy[0], _expected(8.0), atol=0.4)  # the gyro's random walk: ~0.1 N


def test_pitch_row_bad_input_is_an_error() -> None:
    ft, imu = _impact(5.0)
    seg = find_segment(ft[:, 2])
    lo, hi = tare_window(seg.start)
    full = ft - np.median(ft[lo:hi], axis=0)
    ft_t, imu_t = np.arange(ft.shape[0]) / 200.0, np.arange(imu.shape[0]) / 400.0
    out = release_pitch(full, seg.start, seg.end, imu, ft_t, imu_t)
    assert out.shape == (len(PITCH_NAMES),) and np.all(np.isfinite(out))
    bad = imu.copy()
    bad[300, 1] = np.nan
    with pytest.raises(SegmentError, match="NaN"):
        release_pitch(full, seg.start, seg.end, bad, ft_t, imu_t)
    cut = int(1.03 * 200)  # the record ends while the foot is still loaded: no release in it
    with pytest.raises(SegmentError, match="no release"):
        release_pitch(full[:cut], seg.start, cut - 1, imu[: 2 * cut], ft_t[:cut], imu_t[: 2 * cut])
    with pytest.raises(SegmentError, match="tare"):  # too few samples before contact
        release_pitch(full[seg.start - 10 :], 10, seg.end - seg.start + 10, imu, ft_t[seg.start - 10 :], imu_t)
    with pytest.raises(ValueError, match="imu"):
        release_pitch(full, seg.start, seg.end, imu[:, :3], ft_t, imu_t)
    with pytest.raises(ValueError, match="segment"):
        release_pitch(full, seg.end, seg.start, imu, ft_t, imu_t)


def test_readout_prior_makes_d2_a_correction_of_the_physics() -> None:
    rng = np.random.default_rng(7)
    n, d0, de = 120, 5, 3
    z0 = rng.normal(0.0, 1.0, (n, d0))
    z0[np.arange(n) % 3 == 0, 0] += 8.0
    z0[np.arange(n) % 3 == 1, 1] += 8.0
    modes = np.array(MODES)[np.arange(n) % 3]
    e = rng.normal(0.0, 1.0, (n, de))
    y = np.stack([z0[:, 2], z0[:, 3], 2.0 * e[:, 0] + 1.0 + 0.01 * e[:, 1]], axis=1)
    rel = e[:, 2] > 0.0  # labels that would otherwise switch the release branch on
    z = np.c_[z0, e]
    fit = fit_readout(z, y, modes, mode_names=MODES, release=rel, release_modes=MODES[1:],
                      n_d2_only=de, d2_prior=(d0, 2.0, 1.0))
    feet = modes != "driving_wheel"
    pred = fit.regressions(z)[np.arange(n), np.arange(n) % 3]
    np.testing.assert_allclose(pred[feet, 2], y[feet, 2], atol=0.05)  # prior + 0.01 e1 (shrunk)
    np.testing.assert_allclose(fit.ridge_w[1:, d0, 2], 2.0, atol=0.01)
    assert fit.gate_b is not None and np.all(fit.gate_b[1:] == _GATE_OFF)  # no release branch with the prior
    fit0 = fit_readout(z, y, modes, mode_names=MODES, release=rel, release_modes=MODES[1:], n_d2_only=de)
    assert fit0.gate_b is not None and np.all(fit0.gate_b[1:] != _GATE_OFF)
    np.testing.assert_allclose(fit.ridge_w[0], fit0.ridge_w[0])  # the wheel: unchanged
    with pytest.raises(ValueError, match="d2_prior"):
        fit_readout(z, y, modes, n_d2_only=de, d2_prior=(1, 2.0, 1.0))  # not a D2-only column
    with pytest.raises(ValueError, match="prior_lambda"):
        fit_readout(z, y, modes, n_d2_only=de, d2_prior=(d0, 2.0, 1.0), prior_lambda=0.0)


def _pitch_net(nf: int, release_pitch: bool = True) -> TwoBranchCNN:
    net = TwoBranchCNN(nf, hidden=4, n_stats_cols=STATS_COLS, readout_modes=3, n_release_cols=RELEASE_COLS,
                       release_pitch=release_pitch)
    rng = np.random.default_rng(2)
    z = rng.normal(0.0, 1.0, (60, 12 * (STATS_COLS + RELEASE_COLS)))
    z[:20, 0] += 6.0
    z[20:40, 1] += 6.0
    assert net.readout is not None
    net.readout.set_fit(fit_readout(z, rng.normal(0.0, 1.0, (60, 3)), np.repeat(MODES, 20),
                                    n_d2_only=12 * RELEASE_COLS), np.ones((3, 3)))
    return net.eval()


def test_release_pitch_checkpoint_metadata(tmp_path) -> None:
    torch.set_num_threads(1)
    with pytest.raises(ValueError, match="release_pitch"):
        TwoBranchCNN(24, hidden=4, n_stats_cols=STATS_COLS, readout_modes=3, release_pitch=True)
    net = _pitch_net(24)
    meta = readout_meta(24, STATS_COLS, MODES, n_release_cols=RELEASE_COLS)
    p = tmp_path / "p.safetensors"
    save_checkpoint(p, net, "two_branch_cnn", meta=meta, **unit_norm())  # the net's flag goes into the metadata
    m = load_checkpoint(p)
    assert m.meta["release_pitch"] is True and m.net.release_pitch is True
    net11 = TwoBranchCNN(24, hidden=4, n_stats_cols=STATS_COLS, readout_modes=3, n_release_cols=RELEASE_COLS)
    q = tmp_path / "q.safetensors"
    save_checkpoint(q, net11, "two_branch_cnn", meta=meta, **unit_norm())
    assert "release_pitch" not in load_checkpoint(q).meta and not load_checkpoint(q).net.release_pitch
    for bad_meta, what in ((dict(meta, release_pitch="yes"), "release_pitch"),
                           (readout_meta(24, STATS_COLS, MODES, release_pitch=True), "release_pitch")):
        b = tmp_path / "b.safetensors"
        save_checkpoint(b, net11 if "n_release_cols" in bad_meta else
                        TwoBranchCNN(24, hidden=4, n_stats_cols=STATS_COLS, readout_modes=3), "two_branch_cnn",
                        meta=bad_meta, **unit_norm())
        with pytest.raises(CheckpointError, match=what):
            load_checkpoint(b)


def test_estimator_uses_the_pitch_row_only_for_checkpoints_that_have_it(tmp_path) -> None:
    from monitor.contact.estimator import ContactEstimator

    torch.set_num_threads(1)
    ft, imu = _impact(6.0)
    sig, pre, rel, _ = segment_impact_release(ft, imu)
    empty = rel.copy()
    empty[PITCH_ROW] = 0.0
    nf = feature_length(320)
    q = tmp_path / "v11.safetensors"  # v11's layout: the pitch row is zeroed, so both give the same input
    save_checkpoint(q, _pitch_net(nf, release_pitch=False), "two_branch_cnn",
                    meta=readout_meta(nf, STATS_COLS, MODES, n_release_cols=RELEASE_COLS), **unit_norm())
    v11 = ContactEstimator(q)
    assert not v11.release_pitch
    np.testing.assert_array_equal(v11.features(sig, pre, rel), v11.features(sig, pre, empty))
    assert ContactEstimator().release_pitch  # the shipped checkpoints are v12's
    p = tmp_path / "normal.safetensors"
    save_checkpoint(p, _pitch_net(nf), "two_branch_cnn",
                    meta=readout_meta(nf, STATS_COLS, MODES, n_release_cols=RELEASE_COLS), **unit_norm())
    est = ContactEstimator(p)
    assert est.release_pitch
    x = est.features(sig, pre, rel)
    np.testing.assert_array_equal(x[PITCH_ROW, -RELEASE_COLS:], rel[PITCH_ROW])
    with pytest.raises(SegmentError, match="pitch row"):
        est.features(sig, pre, empty)
    x2, _ = est.impact_features(ft, imu)
    np.testing.assert_array_equal(x2, x)
    r = est.predict(ft, imu)
    assert r.reason == "" and np.isfinite(r.D2_m)
