"""CNN shape (Table II), Eq. 4 loss, training on a tiny subset, checkpoints, the estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from monitor.contact.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from monitor.contact.estimator import ContactEstimate, ContactEstimator
from monitor.contact.features import feature_length
from monitor.contact.model import TwoBranchCNN, map_side
from monitor.contact.training import eq4_loss, kfold_indices, split_indices, train_cnn
from monitor.status import Level


def test_table_ii_shapes_for_paper_n() -> None:
    # the paper's N = 852 gives a 72 x 72 map here (6 * 852 > 71^2); a 71 x 71 map gives Table II exactly
    torch.set_num_threads(1)
    block = TwoBranchCNN(840).ft_branch.conv
    assert map_side(840) == 71
    y = torch.zeros(1, 1, 71, 71)
    shapes = []
    for layer in block:
        y = layer(y)
        shapes.append(tuple(y.shape[1:]))
    assert shapes == [(16, 71, 71), (16, 71, 71), (16, 35, 35), (32, 35, 35), (32, 35, 35), (32, 17, 17)]
    assert sum(p.numel() for p in block[0].parameters()) == 160
    assert sum(p.numel() for p in block[3].parameters()) == 4640


def test_forward_shape_and_validation() -> None:
    torch.set_num_threads(1)
    n = feature_length()
    net = TwoBranchCNN(n)
    assert net(torch.zeros(2, 12, n)).shape == (2, 3)
    with pytest.raises(ValueError, match="expected input"):
        net(torch.zeros(2, 11, n))


def test_eq4_loss_closed_form() -> None:
    p = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    t = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    assert float(eq4_loss(p, t)) == pytest.approx((1 + 4 + 9 + 3) / 2)


def test_splits() -> None:
    modes = ["a"] * 50 + ["b"] * 30
    tr, te = split_indices(modes, 0.2, seed=1)
    assert te.size == 16 and np.intersect1d(tr, te).size == 0 and tr.size + te.size == 80
    folds = kfold_indices(20, 5, seed=0)
    assert len(folds) == 5 and sorted(np.concatenate([v for _, v in folds]).tolist()) == list(range(20))


def _toy(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    nf = 24
    x = rng.normal(0, 0.1, (n, 12, nf)).astype(np.float32)
    amp = rng.uniform(0.5, 2.0, n)
    pattern = np.sin(np.arange(nf) / 3.0)
    x[:, 2, :] += (amp[:, None] * pattern[None, :]).astype(np.float32)  # F/T half: z-force amplitude
    x[:, 7, :] += ((2.5 - amp)[:, None] * pattern[None, :]).astype(np.float32)  # IMU half
    # a trivial case: H grows with the amplitude, D1 is constant, D2 falls with it
    y = np.stack([0.002 + 0.004 * amp, np.full(n, 0.003), 0.02 - 0.006 * amp], axis=1)
    return x, y


def test_learning_happens_on_tiny_set() -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    x, y = _toy(96, rng)
    res = train_cnn(x, y, folds=2, epochs=15, patience=15, lr=3e-3, hidden=16, seed=0, progress=False)
    hist = res.history[res.best_fold]
    assert hist[-1] < 0.2 * hist[0]  # training loss falls
    xt = torch.from_numpy(x / res.input_scale.numpy()[None, :, None])
    with torch.no_grad():
        pred = (res.net(xt) * res.target_std + res.target_mean).numpy() / 1000.0
    assert np.mean(np.abs(pred[:, 1] - 0.003)) < 3e-4  # constant D1 learned
    assert np.corrcoef(pred[:, 0], y[:, 0])[0, 1] > 0.9  # H follows the force amplitude
    assert np.corrcoef(pred[:, 2], y[:, 2])[0, 1] > 0.9


def test_parallel_folds_match_in_process_and_noise_levels() -> None:
    """Folds in 2 spawned worker processes give the same nets as in-process (seeded, 1 thread)."""
    from monitor.contact.training import sensor_noise_std

    torch.set_num_threads(1)
    rng = np.random.default_rng(1)
    x, y = _toy(24, rng)
    noise = sensor_noise_std(np.tile([[0, 100]], (24, 1)), (0.1, 0.1, 0.2), (0.01, 0.01, 0.01), 0.004, 0.04, 320)
    kw = dict(folds=2, epochs=2, patience=2, hidden=4, seed=3, progress=False, noise_std=noise)
    a = train_cnn(x, y, workers=1, **kw)
    b = train_cnn(x, y, workers=2, **kw)
    assert a.best_fold == b.best_fold
    for k, v in a.net.state_dict().items():
        torch.testing.assert_close(v, b.net.state_dict()[k], rtol=0, atol=0)
    # white noise through an orthogonal DWT: same level; block averaging by q divides by sqrt(q)
    long = sensor_noise_std(np.array([[0, 100], [0, 1280]]), (0.1, 0.1, 0.2), (0.01,) * 3, 0.004, 0.04, 320)
    np.testing.assert_allclose(long[0, :3], [0.1, 0.1, 0.2])
    np.testing.assert_allclose(long[1, :3], np.array([0.1, 0.1, 0.2]) / 2.0)
    np.testing.assert_allclose(long[0, 6], 0.004 / np.sqrt(2.0))
    with pytest.raises(ValueError, match="noise_std"):
        train_cnn(x, y, noise_std=noise[:3], **{k: v for k, v in kw.items() if k != "noise_std"})
    # two nets' folds in one pool give what separate trainings give
    from monitor.contact.training import plan_cnn, train_cnns

    kw2 = {k: v for k, v in kw.items() if k != "progress"}
    both = train_cnns([plan_cnn(x, y, **kw2), plan_cnn(x[:20], y[:20], **{**kw2, "noise_std": noise[:20]})], workers=1)
    c = train_cnn(x[:20], y[:20], workers=1, **{**kw, "noise_std": noise[:20]})
    for k, v in c.net.state_dict().items():
        torch.testing.assert_close(v, both[1].net.state_dict()[k], rtol=0, atol=0)
    for k, v in a.net.state_dict().items():
        torch.testing.assert_close(v, both[0].net.state_dict()[k], rtol=0, atol=0)


def test_final_refit_trains_on_all_rows_reproducibly() -> None:
    """The refit sees every training row, runs median(best epoch) + 1 epochs, is seeded."""
    from monitor.contact.training import _fit, plan_cnn, train_cnns

    torch.set_num_threads(1)
    rng = np.random.default_rng(4)
    x, y = _toy(30, rng)
    kw = dict(folds=3, epochs=4, patience=4, hidden=4, seed=2, lr_decay="cosine", final_refit=True)
    plan = plan_cnn(x, y, **kw)
    a = train_cnns([plan], workers=1, progress=False)[0]
    assert a.refit is not None and a.fold_best_net is not None
    n_ep = int(np.median([f["best_epoch"] for f in a.folds])) + 1
    assert a.refit["train_rows"] == 30 and a.refit["epochs"] == n_ep == a.refit["epochs_run"]
    assert a.refit["schedule_epochs"] == 4
    # the refit job's training rows are all of x (normalised), no validation rows
    job = plan.refit([(None, 0.0, f["best_epoch"], [], None) for f in a.folds])
    assert job is not None and job["x_tr"].shape[0] == 30 and job["x_va"].shape[0] == 0
    np.testing.assert_allclose(job["x_tr"].numpy(), x / a.input_scale.numpy()[None, :, None], rtol=1e-6)
    # reproducible, in-process and in spawned workers alike; and a different net from the best fold
    b = train_cnns([plan_cnn(x, y, **kw)], workers=2, progress=False)[0]
    for k, v in a.net.state_dict().items():
        torch.testing.assert_close(v, b.net.state_dict()[k], rtol=0, atol=0)
    assert any(not torch.equal(v, a.fold_best_net.state_dict()[k]) for k, v in a.net.state_dict().items())
    # without the refit, the kept net is the best fold's (the same folds as with it)
    c = train_cnns([plan_cnn(x, y, **{**kw, "final_refit": False})], workers=1, progress=False)[0]
    assert c.refit is None and c.fold_best_net is c.net
    for k, v in c.net.state_dict().items():
        torch.testing.assert_close(v, a.fold_best_net.state_dict()[k], rtol=0, atol=0)
    with pytest.raises(ValueError, match="stop_after"):
        xt, yt = torch.zeros(2, 12, 40), torch.zeros(2, 3)
        _fit(
            TwoBranchCNN(40, hidden=4),
            xt,
            yt,
            xt[:0],
            yt[:0],
            torch.zeros(3),
            torch.ones(3),
            epochs=1,
            patience=1,
            lr=1e-3,
            batch=2,
            seed=0,
            desc="",
            progress=False,
        )


def _save_small(path, n_features: int = 40) -> TwoBranchCNN:
    net = TwoBranchCNN(n_features, hidden=8)
    save_checkpoint(
        path,
        net,
        "two_branch_cnn",
        input_scale=torch.ones(12),
        input_mean=torch.zeros(12),
        target_mean=torch.zeros(3),
        target_std=torch.ones(3),
        meta={"n_features": n_features, "hidden": 8, "max_segment": 320},
    )
    return net


def test_checkpoint_roundtrip_and_tamper(tmp_path) -> None:
    p = tmp_path / "m.safetensors"
    net = _save_small(p)
    m = load_checkpoint(p)
    x = torch.randn(2, 12, 40)
    with torch.no_grad():
        torch.testing.assert_close(m.net(x), net.eval()(x))
    raw = bytearray(p.read_bytes())
    raw[-5] ^= 0xFF  # flip a weight byte
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="integrity"):
        load_checkpoint(bad)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(junk)


def test_checkpoint_wrong_shape(tmp_path) -> None:
    from safetensors.torch import save_file

    from monitor.contact.checkpoint import FORMAT, tensor_digest

    p = tmp_path / "m.safetensors"
    _save_small(p, 40)
    m = load_checkpoint(p)
    tensors = {f"net.{k}": v for k, v in m.net.state_dict().items()}
    tensors["net.head.weight"] = torch.zeros(3, 5)  # wrong shape, but a consistent hash
    tensors.update(
        {
            "norm.input_scale": torch.ones(12),
            "norm.input_mean": torch.zeros(12),
            "norm.target_mean": torch.zeros(3),
            "norm.target_std": torch.ones(3),
        }
    )
    q = tmp_path / "w.safetensors"
    save_file(
        tensors,
        str(q),
        metadata={
            "format": FORMAT,
            "kind": "two_branch_cnn",
            "meta": '{"n_features": 40, "hidden": 8, "max_segment": 320}',
            "sha256": tensor_digest(tensors),
        },
    )
    with pytest.raises(CheckpointError, match="shape"):
        load_checkpoint(q)


def test_shipped_estimator_and_bad_input() -> None:
    from monitor.sim.impacts import ImpactSpec, simulate_impacts

    torch.set_num_threads(1)
    est = ContactEstimator()  # the shipped checkpoint
    imp = simulate_impacts([ImpactSpec("planar_foot", "garnet_sand", 0.0, 0.0, 0.1, 40.0)], seed=11)[0]
    r = est.predict(imp.ft, imp.imu)
    assert r.level is Level.OK and r.H_m is not None
    assert abs(r.H_m - imp.sinkage_m) < 3e-3  # a sane estimate (accuracy lives in docs/accuracy.md)
    bad = imp.ft.copy()
    bad[50, 1] = np.nan
    assert est.predict(bad, imp.imu).level is Level.ERROR
    assert "NaN" in est.predict(bad, imp.imu).reason
    assert est.predict(imp.ft[:20], imp.imu[:40]).level is Level.ERROR
    flat = imp.ft.copy()
    flat[:, 2] = np.median(flat[:20, 2])
    r = est.predict(flat, imp.imu)
    assert r.level is Level.ERROR and "no contact" in r.reason
    with pytest.raises(ValueError, match=r"\(n, 6\)"):
        est.predict(imp.ft[:, :4], imp.imu)
    with pytest.raises(ValueError, match="carries no values"):
        ContactEstimate(1.0, 1.0, 1.0, Level.ERROR, "x")
    assert not math.isnan(float(est.predict(imp.ft, imp.imu).D2_m or 0.0))
    # the frozen TorchScript path that serves predictions computes what the eager network does
    x0, seg = est.impact_features(imp.ft, imp.imu)
    assert seg == est.predict(imp.ft, imp.imu).segment
    assert x0.shape == (12, est.n_features)
    with torch.no_grad():  # a real impact's input: outputs of millimetres, to 1 um absolute as before
        eager0 = est.model.net(torch.from_numpy(x0[None] / est.model.input_scale.numpy()[None, :, None]))
    eager0_m = (eager0 * est.model.target_std + est.model.target_mean).numpy() / 1000.0
    np.testing.assert_allclose(est.predict_features(x0[None]), eager0_m, rtol=0, atol=1e-6)
    x = np.repeat(x0[None], 5, axis=0)
    nd = est.n_features - est.n_stats_cols  # random detail coefficients, the impact's own statistics
    x[:, :, :nd] = np.random.default_rng(0).normal(size=(5, 12, nd)) * est.model.input_scale.numpy()[None, :, None]
    x = x.astype(np.float32)
    with torch.no_grad():
        eager = est.model.net(torch.from_numpy(x / est.model.input_scale.numpy()[None, :, None]))
    eager_m = (eager * est.model.target_std + est.model.target_mean).numpy() / 1000.0
    # float32 in both, summed in another order: 1e-6 relative (random inputs can give outputs of
    # hundreds of metres, where 1e-6 m absolute is below float32's resolution)
    np.testing.assert_allclose(est.predict_features(x), eager_m, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(est.predict_features(x[:1]), eager_m[:1], rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match=r"\(B, 12,"):
        est.predict_features(x[:, :, :10])


def test_stats_pipeline_learns_a_steady_level_and_roundtrips(tmp_path) -> None:
    """The third sub-pipeline carries what the detail coefficients cannot: a steady level."""
    from monitor.contact.features import STATS_COLS

    torch.set_num_threads(1)
    rng = np.random.default_rng(4)
    n, nf = 96, 24
    x = rng.normal(0, 0.1, (n, 12, nf + STATS_COLS)).astype(np.float32)
    level = rng.uniform(10.0, 50.0, n)  # e.g. a steady supporting force [N]
    x[:, :, nf:] = 0.0
    x[:, 2, nf + 1] = level  # its mean over the stance phase
    y = np.stack([1e-4 * level, np.full(n, 0.003), 0.01 - 1e-4 * level], axis=1)
    res = train_cnn(
        x, y, folds=2, epochs=30, patience=30, lr=3e-3, hidden=8, seed=0, progress=False, n_stats_cols=STATS_COLS
    )
    net = res.net
    assert isinstance(net, TwoBranchCNN) and net.n_stats_cols == STATS_COLS and net.input_width == nf + STATS_COLS
    xt = torch.from_numpy(x / res.input_scale.numpy()[None, :, None])
    with torch.no_grad():
        pred = (net(xt) * res.target_std + res.target_mean).numpy() / 1000.0
    assert np.corrcoef(pred[:, 0], y[:, 0])[0, 1] > 0.95
    assert np.mean(np.abs(pred[:, 0] - y[:, 0])) < 5e-4
    # the detail-only network cannot see it (its input scale ignores the statistics columns)
    assert res.input_scale.shape == (12,) and float(res.input_scale[2]) < 1.0
    with pytest.raises(ValueError, match="expected input"):
        net(xt[:, :, :nf])
    # checkpoint: the statistics' standardisation travels with the weights; a wrong layout is refused
    p = tmp_path / "s.safetensors"
    meta = {"n_features": nf, "hidden": 8, "max_segment": 320, "n_stats_cols": STATS_COLS, "stats_hidden": 64}
    norm = dict(
        input_scale=res.input_scale, input_mean=res.input_mean, target_mean=res.target_mean, target_std=res.target_std
    )
    save_checkpoint(p, net, "two_branch_cnn", meta=meta, **norm)
    m = load_checkpoint(p)
    with torch.no_grad():
        torch.testing.assert_close(m.net(xt), net(xt))
    q = tmp_path / "q.safetensors"
    save_checkpoint(q, net, "two_branch_cnn", meta=dict(meta, n_stats_cols=STATS_COLS - 1), **norm)
    with pytest.raises(CheckpointError, match="n_stats_cols"):
        load_checkpoint(q)
    r = tmp_path / "r.safetensors"
    save_checkpoint(r, net, "two_branch_cnn", meta=dict(meta, n_stats_cols=0), **norm)
    with pytest.raises(CheckpointError, match="tensor names"):
        load_checkpoint(r)


def test_fold_records_per_mode() -> None:
    """With the rows' modes, each fold's record holds the validation fraction within 1 mm per
    mode, consistent with the all-modes fraction (a row-weighted mean of them)."""
    from monitor.contact.training import plan_cnn, train_cnns

    torch.set_num_threads(1)
    x, y = _toy(24, np.random.default_rng(6))
    modes = ["planar_foot", "driving_wheel", "locked_wheel"] * 8
    plan = plan_cnn(x, y, folds=2, epochs=1, patience=1, hidden=4, seed=1, modes=modes)
    res = train_cnns([plan], workers=1, progress=False)[0]
    for rec in res.folds:
        rows = rec["val_rows_by_mode"]
        assert sum(rows.values()) == 12 and set(rows) == set(modes)
        mean = sum(np.array(rec["val_within_1mm_by_mode"][m]) * n for m, n in rows.items()) / 12
        np.testing.assert_allclose(mean, rec["val_within_1mm"], atol=1e-12)
    with pytest.raises(ValueError, match="modes"):
        plan_cnn(x, y, folds=2, epochs=1, modes=modes[:5])


def test_inference_net_runs_the_branches_as_one_grouped_convolution() -> None:
    from monitor.contact.features import STATS_COLS
    from monitor.contact.model import InferenceNet

    torch.manual_seed(3)
    torch.set_num_threads(1)
    shipped = ContactEstimator().model.net
    nets = (TwoBranchCNN(40, hidden=8), TwoBranchCNN(40, hidden=8, n_stats_cols=STATS_COLS), shipped)
    for net in nets:
        net.eval()
        x = torch.randn(4, 12, net.input_width)
        fast = InferenceNet(net)
        assert fast.c1.groups == 2 and fast.c1.weight.shape[0] == 2 * net.ft_branch.conv[0].out_channels
        with torch.no_grad():
            np.testing.assert_allclose(fast(x).numpy(), net(x).numpy(), rtol=1e-5, atol=1e-6)
            # a change in one half of the input moves only that branch's part
            y = x.clone()
            y[:, 6:, : net.n_features] += 1.0
            ba = torch.cat([net.ft_branch(x[:, :6, : net.n_features]), net.imu_branch(y[:, 6:, : net.n_features])], 1)
            np.testing.assert_allclose(fast(y).numpy(), net.after_branches(y, ba).numpy(), rtol=1e-5, atol=1e-6)
