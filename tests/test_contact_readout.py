"""The mode-gated linear readout: closed-form fit, gate, blend, checkpoints, training plumbing."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import readout_meta, unit_norm
from hypothesis import given, settings
from hypothesis import strategies as st

from monitor.contact.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from monitor.contact.features import STATS_COLS
from monitor.contact.model import TwoBranchCNN
from monitor.contact.readout import (
    ALPHA_CHOICES,
    ModeReadout,
    choose_alpha,
    fit_logistic,
    fit_readout,
    release_labels,
)

MODES = ("driving_wheel", "locked_wheel", "planar_foot")


def _clusters(n_per: int, d: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Three well-separated modes in z, each with its own exact linear map to y."""
    centres = np.zeros((3, d))
    centres[np.arange(3), np.arange(3)] = 6.0
    w_true = rng.normal(0.0, 1.0, (3, d, 3))
    b_true = rng.normal(0.0, 1.0, (3, 3))
    z = np.concatenate([centres[k] + rng.normal(0.0, 1.0, (n_per, d)) for k in range(3)])
    modes = np.repeat(np.array(MODES), n_per)
    k_of = np.repeat(np.arange(3), n_per)
    y = np.einsum("nd,ndk->nk", z, w_true[k_of]) + b_true[k_of]
    return z, y, modes, w_true


def test_fit_recovers_per_mode_linear_maps_and_gate() -> None:
    rng = np.random.default_rng(0)
    z, y, modes, w_true = _clusters(60, 8, rng)
    fit = fit_readout(z, y, modes, lam=1e-6)
    assert fit.modes == MODES
    np.testing.assert_allclose(fit.ridge_w, w_true, atol=1e-5)
    pred = np.einsum("nd,mdk->nmk", z, fit.ridge_w) + fit.ridge_b
    k_of = np.repeat(np.arange(3), 60)
    np.testing.assert_allclose(pred[np.arange(z.shape[0]), k_of], y, atol=1e-5)
    gate = np.argmax(z @ fit.lda_w.T + fit.lda_b, axis=1)
    assert np.array_equal(gate, k_of)
    # the ridge penalty shrinks toward the mode's mean (a large one leaves little slope)
    big = fit_readout(z, y, modes, lam=1e9)
    assert np.abs(big.ridge_w).max() < 1e-5
    # a constant column gets no weight (within-mode standardisation guards the zero spread)
    z2 = np.concatenate([z, np.ones((z.shape[0], 1))], axis=1)
    assert np.all(fit_readout(z2, y, modes, lam=1e-3).ridge_w[:, -1] == 0.0)


def test_fit_validation() -> None:
    rng = np.random.default_rng(1)
    z, y, modes, _ = _clusters(5, 4, rng)
    with pytest.raises(ValueError, match="z \\(n, d\\)"):
        fit_readout(z, y[:, :2], modes)
    with pytest.raises(ValueError, match="lam"):
        fit_readout(z, y, modes, lam=0.0)
    with pytest.raises(ValueError, match="shrinkage"):
        fit_readout(z, y, modes, shrinkage=1.0)
    with pytest.raises(ValueError, match="at least 2"):
        fit_readout(z[:11], y[:11], modes[:11])  # one planar-foot row
    with pytest.raises(ValueError, match="finite"):
        fit_readout(np.where(z > 5, np.nan, z), y, modes)
    with pytest.raises(ValueError, match="other than"):
        fit_readout(z, y, modes, mode_names=MODES[:2])


def test_choose_alpha_best_then_lower_error_then_cnn() -> None:
    within = np.zeros((3, 1, 3))
    mae = np.ones((3, 1, 3))
    within[:, 0, 0] = [0.9, 0.95, 0.95]  # tie between 0.5 and 1: the lower error wins
    mae[:, 0, 0] = [0.5, 0.4, 0.3]
    within[:, 0, 1] = [0.8, 0.8, 0.8]  # full tie: the CNN (alpha 0)
    within[:, 0, 2] = [0.7, 0.9, 0.8]
    np.testing.assert_array_equal(choose_alpha(within, mae), [[1.0, 0.0, 0.5]])
    with pytest.raises(ValueError, match="within_by_alpha"):
        choose_alpha(within[:2], mae[:2])
    assert ALPHA_CHOICES[0] == 0.0


@settings(max_examples=25, deadline=None)
@given(st.integers(min_value=0, max_value=2**31 - 1), st.floats(min_value=0.0, max_value=1.0))
def test_blend_is_the_gated_convex_combination(seed: int, a: float) -> None:
    rng = np.random.default_rng(seed)
    z, y, modes, _ = _clusters(20, 5, rng)
    fit = fit_readout(z, y, modes, lam=1e-3)
    ro = ModeReadout(5, 3)
    zt = torch.from_numpy(z).float()
    y_cnn = torch.from_numpy(rng.normal(0.0, 1.0, (z.shape[0], 3))).float()
    with torch.no_grad():
        assert torch.equal(ro(zt, y_cnn), y_cnn)  # zero buffers: the CNN alone
        ro.set_fit(fit, np.full((3, 3), a))
        out = ro(zt, y_cnn).double().numpy()
        p = ro.mode_posterior(zt).double().numpy()
    ridge = np.einsum("nd,mdk->nmk", z, fit.ridge_w) + fit.ridge_b
    expect = y_cnn.double().numpy() + a * np.einsum("nm,nmk->nk", p, ridge - y_cnn.double().numpy()[:, None, :])
    assert np.all(np.abs(out - expect) <= 1e-4 * (1.0 + np.abs(expect)))
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-6)


def test_set_fit_validation_and_target_units() -> None:
    rng = np.random.default_rng(2)
    z, y, modes, _ = _clusters(10, 4, rng)
    fit = fit_readout(z, y, modes)
    ro = ModeReadout(4, 3)
    with pytest.raises(ValueError, match="do not fit"):
        ro.set_fit(fit, np.ones((2, 3)))
    with pytest.raises(ValueError, match="alpha"):
        ro.set_fit(fit, np.full((3, 3), 1.5))
    with pytest.raises(ValueError, match="n_in"):
        ModeReadout(0)
    # targets fitted in mm, the network's output standardised: y_mm = out * std + mean
    mean, std = torch.tensor([1.0, -2.0, 3.0]), torch.tensor([2.0, 0.5, 4.0])
    ro.set_fit(fit, np.ones((3, 3)), mean, std)
    with torch.no_grad():
        out = ro(torch.from_numpy(z).float(), torch.zeros(z.shape[0], 3)) * std + mean
    ridge = np.einsum("nd,mdk->nmk", z, fit.ridge_w) + fit.ridge_b
    k_of = np.repeat(np.arange(3), 10)
    np.testing.assert_allclose(out.numpy(), ridge[np.arange(30), k_of], rtol=1e-4, atol=1e-3)


def test_network_with_readout_checkpoint_roundtrip(tmp_path) -> None:
    torch.set_num_threads(1)
    nf = 24
    net = TwoBranchCNN(nf, hidden=4, n_stats_cols=STATS_COLS, readout_modes=3).eval()
    with pytest.raises(ValueError, match="readout_modes"):
        TwoBranchCNN(nf, readout_modes=3)
    rng = np.random.default_rng(3)
    z, y, modes, _ = _clusters(20, 12 * STATS_COLS, rng)
    assert net.readout is not None
    net.readout.set_fit(fit_readout(z, y, modes), np.array([[1.0, 1.0, 1.0], [0.5, 1.0, 0.0], [0.0, 0.0, 0.0]]))
    x = torch.from_numpy(rng.normal(0.0, 1.0, (5, 12, nf + STATS_COLS))).float()
    plain = TwoBranchCNN(nf, hidden=4, n_stats_cols=STATS_COLS).eval()
    plain.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith("readout.")})
    with torch.no_grad():
        assert not torch.allclose(net(x), plain(x))  # the readout acts
    norm = unit_norm()
    meta = readout_meta(nf, STATS_COLS, MODES)
    p = tmp_path / "r.safetensors"
    save_checkpoint(p, net, "two_branch_cnn", meta=meta, **norm)
    m = load_checkpoint(p)
    with torch.no_grad():
        torch.testing.assert_close(m.net(x), net(x))
    # a checkpoint without the readout still loads as before; a readout without its meta is refused
    q = tmp_path / "q.safetensors"
    save_checkpoint(q, net, "two_branch_cnn", meta={k: v for k, v in meta.items() if k != "readout_modes"}, **norm)
    with pytest.raises(CheckpointError, match="tensor names"):
        load_checkpoint(q)
    bad = tmp_path / "b.safetensors"
    save_checkpoint(bad, net, "two_branch_cnn", meta=dict(meta, readout_modes="planar_foot"), **norm)
    with pytest.raises(CheckpointError, match="readout_modes"):
        load_checkpoint(bad)
    two = tmp_path / "t.safetensors"
    save_checkpoint(two, net, "two_branch_cnn", meta=dict(meta, readout_modes=list(MODES[:2])), **norm)
    with pytest.raises(CheckpointError, match="shape"):
        load_checkpoint(two)


def test_training_chooses_the_readout_where_the_relation_is_linear() -> None:
    """Targets linear in the statistics per mode: the readout is chosen (alpha 1) and fits them."""
    from monitor.contact.training import plan_cnn, train_cnns

    torch.set_num_threads(1)
    rng = np.random.default_rng(7)
    n, nf = 90, 24
    x = rng.normal(0, 0.1, (n, 12, nf + STATS_COLS)).astype(np.float32)
    modes = np.repeat(np.array(MODES), n // 3)
    k_of = np.repeat(np.arange(3), n // 3)
    x[:, :, nf:] = 0.0  # statistics: constant but for a few columns (as many are in real data)
    x[:, 0, nf + 4] = 5.0 * k_of + rng.normal(0.0, 0.3, n)  # the mode shows in a level
    level = rng.uniform(-1.0, 1.0, n)
    x[:, 3, nf + 1] = level.astype(np.float32)
    slope = np.array([1.0, -2.0, 3.0])[k_of]
    y = np.stack([1e-3 * slope * level, 2e-3 * level * (k_of + 1), np.full(n, 1e-3)], axis=1) + 5e-3
    plan = plan_cnn(
        x,
        y,
        folds=3,
        epochs=2,
        patience=2,
        hidden=4,
        seed=0,
        n_stats_cols=STATS_COLS,
        modes=list(modes),
        readout=True,
        final_refit=True,
    )
    res = train_cnns([plan], workers=1, progress=False)[0]
    rec = res.readout
    assert rec is not None and rec["modes"] == list(MODES)
    assert rec["val_gate_accuracy"] == [1.0, 1.0, 1.0]
    for m in MODES:
        assert rec["alpha"][m][:2] == [1.0, 1.0]
        assert rec["val_within_1mm_chosen"][m][:2] == [1.0, 1.0]
    net = res.net
    assert isinstance(net, TwoBranchCNN) and net.readout is not None and res.refit is not None
    xt = torch.from_numpy(x / res.input_scale.numpy()[None, :, None])
    with torch.no_grad():
        pred = (net(xt) * res.target_std + res.target_mean).numpy() / 1000.0
    np.testing.assert_allclose(pred[:, :2], y[:, :2], atol=5e-5)  # 0.05 mm (ridge shrinkage, float32)
    with pytest.raises(ValueError, match="readout needs"):
        plan_cnn(x, y, folds=3, n_stats_cols=STATS_COLS, readout=True)


def test_shipped_readout_recognises_the_modes_of_simulated_impacts() -> None:
    """The shipped normal-terrain net carries the readout; its gate names each impact's mode."""
    from monitor.contact.estimator import ContactEstimator
    from monitor.sim.impacts import ImpactSpec, simulate_impacts

    torch.set_num_threads(1)
    est = ContactEstimator()
    net = est.model.net
    assert isinstance(net, TwoBranchCNN) and net.readout is not None and net.stats_branch is not None
    names = est.model.meta["readout_modes"]
    assert names == list(MODES)
    specs = [ImpactSpec(m, "quartz_sand", 0.05, 0.0, 0.15, 40.0) for m in MODES]
    for imp in simulate_impacts(specs, seed=3):
        x, _ = est.impact_features(imp.ft, imp.imu)
        xt = torch.from_numpy(x[None] / est._scale[None, :, None]).float()
        with torch.no_grad():
            p = net.readout.mode_posterior(net.readout_input(xt))
        assert names[int(p.argmax())] == imp.spec.mode and float(p.max()) > 0.99
        r = est.predict(imp.ft, imp.imu)
        assert r.level.usable and abs(float(r.D1_m or 0.0) - imp.d1_m) < 2e-3  # a sanity bound, not a score


# ----------------------------------------------------------------------------- release branch (v9)


def _bimodal(n_per: int, d: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """The clusters above, with a bimodal D2 in the feet: +3 mm where a column's sign says so."""
    z, y, modes, _ = _clusters(n_per, d, rng)
    feet = modes != "driving_wheel"
    branch = feet & (z[:, 4] - z[:, 4].mean() > 0.0)
    y = y.copy()
    y[:, 2] = y[:, 2] + 3.0 * branch
    return z, y, modes, branch


def test_release_labels_and_logistic_fit() -> None:
    d2 = np.array([-10.0, -10.0, -6.0, -9.8])
    fx = np.array([-20.0, -12.0, -20.0, -20.0])  # F_x / k_x = -10, -6, -10, -10 mm
    np.testing.assert_array_equal(release_labels(d2, fx, 2000.0), [False, False, True, False])
    np.testing.assert_array_equal(release_labels(d2, fx, 2000.0, threshold_mm=0.1), [False, False, True, True])
    with pytest.raises(ValueError, match="stiffness"):
        release_labels(d2, fx, 0.0)
    with pytest.raises(ValueError, match="alike"):
        release_labels(d2, fx[:2], 2000.0)
    rng = np.random.default_rng(4)
    u = rng.normal(0.0, 1.0, (400, 3))
    c = (u @ np.array([2.0, -1.0, 0.0]) + 0.5 + rng.logistic(0.0, 1.0, 400)) > 0.0
    w, b = fit_logistic(u, c, lam=1e-6)
    np.testing.assert_allclose(w, [2.0, -1.0, 0.0], atol=0.45)  # maximum likelihood of 400 draws
    assert abs(b - 0.5) < 0.4
    w_big, _ = fit_logistic(u, c, lam=1e9)
    assert np.abs(w_big).max() < 1e-4  # the penalty shrinks the slopes, not the intercept
    with pytest.raises(ValueError, match="lam"):
        fit_logistic(u, c, lam=0.0)
    with pytest.raises(ValueError, match="u \\(n, d\\)"):
        fit_logistic(u, c[:3])


def test_release_branch_fits_the_bimodal_d2_and_matches_the_module() -> None:
    rng = np.random.default_rng(5)
    z, y, modes, branch = _bimodal(80, 6, rng)
    plain = fit_readout(z, y, modes, lam=1e-6)
    fit = fit_readout(z, y, modes, lam=1e-6, release=branch, release_modes=MODES[1:])
    assert fit.release and not plain.release
    k_of = np.repeat(np.arange(3), 80)
    pred = fit.regressions(z)[np.arange(z.shape[0]), k_of]
    np.testing.assert_allclose(pred[:, :2], y[:, :2], atol=1e-4)  # H and D1: the plain ridge's
    feet = modes != "driving_wheel"
    err = np.abs(pred[:, 2] - y[:, 2])
    err_plain = np.abs(plain.regressions(z)[np.arange(z.shape[0]), k_of][:, 2] - y[:, 2])
    assert np.mean(err[feet] <= 0.1) > 0.95 > np.mean(err_plain[feet] <= 0.1)  # the mean of two modes misses both
    # the driving wheel is not a release mode: its gate is off and both branches are the plain ridge
    assert fit.gate_b is not None and fit.rel_w is not None and fit.gate_b[0] < -10.0
    np.testing.assert_allclose(fit.rel_w[0, 0], fit.ridge_w[0, :, 2])
    np.testing.assert_allclose(fit.rel_w[0, 1], fit.ridge_w[0, :, 2])
    # a mode with too few rows in one branch keeps the plain ridge
    few = fit_readout(z, y, modes, release=branch & (np.arange(z.shape[0]) < 165), release_modes=MODES[1:])
    assert few.gate_b is not None and few.gate_b[1] > -10.0 and few.gate_b[2] < -10.0
    with pytest.raises(ValueError, match="release"):
        fit_readout(z, y, modes, release=branch[:5], release_modes=MODES[1:])
    # the torch module computes the same (standardised target units)
    ro = ModeReadout(6, 3, release=True)
    with pytest.raises(ValueError, match="release"):
        ModeReadout(6, 3).set_fit(fit, np.ones((3, 3)))
    mean, std = torch.tensor([1.0, -2.0, 3.0]), torch.tensor([2.0, 0.5, 4.0])
    ro.set_fit(fit, np.ones((3, 3)), mean, std)
    with torch.no_grad():
        out = (ro(torch.from_numpy(z).float(), torch.zeros(z.shape[0], 3)) * std + mean).double().numpy()
    np.testing.assert_allclose(out, pred, rtol=1e-4, atol=2e-3)


def test_release_checkpoint_roundtrip_and_metadata(tmp_path) -> None:
    torch.set_num_threads(1)
    nf = 24
    net = TwoBranchCNN(nf, hidden=4, n_stats_cols=STATS_COLS, readout_modes=3, readout_release=True).eval()
    rng = np.random.default_rng(6)
    z, y, modes, branch = _bimodal(20, 12 * STATS_COLS, rng)
    assert net.readout is not None
    net.readout.set_fit(fit_readout(z, y, modes, release=branch, release_modes=MODES[1:]), np.ones((3, 3)))
    norm = unit_norm()
    meta = readout_meta(nf, STATS_COLS, MODES, readout_release=True)
    p = tmp_path / "r.safetensors"
    save_checkpoint(p, net, "two_branch_cnn", meta=meta, **norm)
    x = torch.from_numpy(rng.normal(0.0, 1.0, (4, 12, nf + STATS_COLS))).float()
    with torch.no_grad():
        torch.testing.assert_close(load_checkpoint(p).net(x), net(x))
    q = tmp_path / "q.safetensors"  # the release buffers without the metadata that names them
    save_checkpoint(q, net, "two_branch_cnn", meta={k: v for k, v in meta.items() if k != "readout_release"}, **norm)
    with pytest.raises(CheckpointError, match="tensor names"):
        load_checkpoint(q)
    bad = tmp_path / "b.safetensors"
    save_checkpoint(bad, net, "two_branch_cnn", meta=dict(meta, readout_release="yes"), **norm)
    with pytest.raises(CheckpointError, match="readout_release"):
        load_checkpoint(bad)


def test_training_plumbs_the_release_branch() -> None:
    """plan_cnn labels the release rows from D2 and the statistics' F_x at the peak, fits the
    branch on the feet's folds and records it; the kept net carries it."""
    from monitor.contact.training import plan_cnn, train_cnns

    torch.set_num_threads(1)
    rng = np.random.default_rng(8)
    n, nf = 180, 24
    x = rng.normal(0, 0.1, (n, 12, nf + STATS_COLS)).astype(np.float32)
    modes = np.repeat(np.array(MODES), n // 3)
    k_of = np.repeat(np.arange(3), n // 3)
    x[:, :, nf:] = 0.0
    x[:, 1, nf + 4] = 5.0 * k_of + rng.normal(0.0, 0.3, n)  # the mode shows in a level
    fx = rng.uniform(-30.0, -5.0, n)
    x[:, 0, nf + 4] = fx.astype(np.float32)  # F_x at the peak [N]
    sign = rng.choice([-1.0, 1.0], n) * (1.0 + rng.uniform(0.0, 1.0, n))  # a clear margin
    x[:, 3, nf + 1] = sign.astype(np.float32)
    branch = (k_of > 0) & (sign > 0.0)
    d2_m = fx / 2000.0 + 3e-3 * branch
    y = np.stack([np.full(n, 5e-3), np.full(n, -1e-2), d2_m], axis=1)
    plan = plan_cnn(
        x,
        y,
        folds=3,
        epochs=2,
        patience=2,
        hidden=4,
        seed=0,
        n_stats_cols=STATS_COLS,
        modes=list(modes),
        readout=True,
        release_stiffness_n_m=2000.0,
        release_modes=MODES[1:],
    )
    res = train_cnns([plan], workers=1, progress=False)[0]
    rec = res.readout
    assert rec is not None and rec["release"]["modes"] == list(MODES[1:])
    assert rec["release"]["train_rows_by_mode"] == {m: int(np.sum(branch[modes == m])) for m in MODES[1:]}
    for m in MODES[1:]:
        assert min(rec["release"]["val_gate_accuracy_by_mode"][m]) == 1.0
        assert rec["alpha"][m][2] == 1.0 and rec["val_within_1mm_chosen"][m][2] == 1.0
    net = res.net
    assert isinstance(net, TwoBranchCNN) and net.readout is not None and net.readout.release
    xt = torch.from_numpy(x / res.input_scale.numpy()[None, :, None])
    with torch.no_grad():
        pred = (net(xt) * res.target_std + res.target_mean).numpy() / 1000.0
    feet = k_of > 0
    assert np.all(np.abs(pred[feet, 2] - d2_m[feet]) < 2e-4)
