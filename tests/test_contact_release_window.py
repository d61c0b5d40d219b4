"""The release block (v11): the samples around the supporting force's zero crossing, readout-only inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import readout_meta, unit_norm

from monitor.contact.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from monitor.contact.features import (
    RELEASE_CHANNELS,
    RELEASE_COLS,
    RELEASE_OFFSETS,
    STATS_COLS,
    contact_features,
    release_window,
)
from monitor.contact.model import TwoBranchCNN
from monitor.contact.readout import fit_readout

MODES = ("driving_wheel", "locked_wheel", "planar_foot")


def _record(n: int = 80, peak: int = 30, cross: float = 52.4) -> np.ndarray:
    """A tared record (n, 12): F_z rises to a peak at ``peak`` and falls linearly through 0 at
    sample ``cross`` (a known, non-integer crossing); F_x = 0.5 t - 3 (linear); a_z = 2."""
    t = np.arange(n, dtype=float)
    x = np.zeros((n, 12))
    x[:, 2] = np.where(t <= peak, 40.0 * t / peak, 40.0 * (cross - t) / (cross - peak))
    x[:10, 2] = 0.0
    x[:, 0] = 0.5 * t - 3.0
    x[:, 3] = 7.0  # T_x: not a release channel
    x[:, 11] = 2.0
    return x


def test_release_window_finds_the_crossing_and_interpolates_f_x() -> None:
    x = _record()
    out = release_window(x, 10, 50)
    assert out.shape == (12, RELEASE_COLS) and RELEASE_COLS == 9
    k = 53  # the first sample after the peak with F_z <= 0 (the crossing 52.4 lies in (52, 53])
    idx = np.arange(k + RELEASE_OFFSETS[0], k + RELEASE_OFFSETS[1])
    np.testing.assert_allclose(out[0, :-1], 0.5 * idx - 3.0, rtol=1e-6)
    np.testing.assert_allclose(out[2, :-1], x[idx, 2], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(out[11, :-1], 2.0)
    others = [c for c in range(12) if c not in RELEASE_CHANNELS]
    assert np.all(out[others, :-1] == 0.0)  # T_x = 7 is not taken
    # F_x linear, F_z linear across the crossing: the interpolation is exact
    np.testing.assert_allclose(out[0, -1], 0.5 * 52.4 - 3.0, rtol=1e-5)
    np.testing.assert_allclose(out[1, -1], 0.4, rtol=1e-5)
    assert np.all(out[2:, -1] == 0.0)


def test_release_window_clamps_at_the_record_end_and_validates() -> None:
    x = _record(n=54)  # the crossing's sample is the record's last: the window's later samples repeat it
    out = release_window(x, 10, 50)
    np.testing.assert_allclose(out[0, -2], 0.5 * 53 - 3.0, rtol=1e-6)
    np.testing.assert_allclose(out[0, -1], 0.5 * 52.4 - 3.0, rtol=1e-5)
    y = _record(n=50)  # never crosses inside the record: the last sample stands for it, finite values
    assert np.all(np.isfinite(release_window(y, 10, 49)))
    with pytest.raises(ValueError, match="full"):
        release_window(x[:, :6], 10, 50)
    with pytest.raises(ValueError, match="segment"):
        release_window(x, 40, 90)
    with pytest.raises(ValueError, match="release"):
        contact_features(x[10:50], stats=True, imu_pre=np.zeros((34, 6)), release=np.zeros((12, 3)))


def test_d2_only_columns_enter_only_d2() -> None:
    """fit_readout(n_d2_only=...): the LDA and the H, D1 regressions ignore the last columns; D2 uses them."""
    rng = np.random.default_rng(3)
    n, d0, de = 90, 6, 4
    z0 = rng.normal(0.0, 1.0, (n, d0))
    z0[np.arange(n) % 3 == 0, 0] += 8.0
    z0[np.arange(n) % 3 == 1, 1] += 8.0
    modes = np.array(MODES)[np.arange(n) % 3]
    e = rng.normal(0.0, 1.0, (n, de))
    y = np.stack([z0[:, 2], z0[:, 3] - z0[:, 4], 2.0 * e[:, 0] - e[:, 1] + 0.5 * z0[:, 5]], axis=1)
    fit = fit_readout(np.c_[z0, e], y, modes, lam=1e-6, n_d2_only=de)
    assert np.all(fit.lda_w[:, d0:] == 0.0)
    assert np.all(fit.ridge_w[:, d0:, :2] == 0.0)
    np.testing.assert_allclose(fit.ridge_w[:, d0:, 2], np.tile([2.0, -1.0, 0.0, 0.0], (3, 1)), atol=1e-4)
    np.testing.assert_allclose(fit.regressions(np.c_[z0, e])[np.arange(n), np.arange(n) % 3], y, atol=1e-4)
    with pytest.raises(ValueError, match="n_d2_only"):
        fit_readout(np.c_[z0, e], y, modes, n_d2_only=d0 + de)


def test_network_with_release_block_checkpoint_roundtrip(tmp_path) -> None:
    torch.set_num_threads(1)
    nf, nr = 24, RELEASE_COLS
    rng = np.random.default_rng(5)
    net = TwoBranchCNN(nf, hidden=4, n_stats_cols=STATS_COLS, readout_modes=3, n_release_cols=nr).eval()
    assert net.input_width == nf + STATS_COLS + nr and net.readout is not None
    d0, de = 12 * STATS_COLS, 12 * nr
    z = rng.normal(0.0, 1.0, (60, d0 + de))
    z[:20, 0] += 6.0
    z[20:40, 1] += 6.0
    y = rng.normal(0.0, 1.0, (60, 3))
    net.readout.set_fit(fit_readout(z, y, np.repeat(MODES, 20), n_d2_only=de), np.ones((3, 3)))
    net.set_release_normalisation(torch.full((de,), 0.5), torch.full((de,), 2.0))
    x = torch.from_numpy(rng.normal(0.0, 1.0, (4, 12, nf + STATS_COLS + nr))).float()
    with torch.no_grad():
        y0 = net(x)
        x2 = x.clone()
        x2[:, :, -nr:] += 1.0  # the release block moves only the D2 output (H, D1 regressions ignore it)
        y2 = net(x2)
    torch.testing.assert_close(y2[:, :2], y0[:, :2])
    z = net.readout_input(x)
    assert z.shape == (4, d0 + de)
    torch.testing.assert_close(z[:, d0:], (x[:, :, -nr:].reshape(4, -1) - 0.5) / 2.0)
    assert not torch.allclose(y2[:, 2], y0[:, 2])
    norm = unit_norm()
    meta = readout_meta(nf, STATS_COLS, MODES, n_release_cols=nr)
    p = tmp_path / "r.safetensors"
    save_checkpoint(p, net, "two_branch_cnn", meta=meta, **norm)
    with torch.no_grad():
        torch.testing.assert_close(load_checkpoint(p).net(x), y0)
    q = tmp_path / "q.safetensors"  # the block's buffers without the metadata that names them
    save_checkpoint(q, net, "two_branch_cnn", meta={k: v for k, v in meta.items() if k != "n_release_cols"}, **norm)
    with pytest.raises(CheckpointError, match="tensor names"):
        load_checkpoint(q)
    bad = tmp_path / "b.safetensors"
    save_checkpoint(bad, net, "two_branch_cnn", meta=dict(meta, n_release_cols=4), **norm)
    with pytest.raises(CheckpointError, match="n_release_cols"):
        load_checkpoint(bad)


def test_shipped_estimator_needs_the_release_block() -> None:
    from monitor.contact.estimator import ContactEstimator
    from monitor.contact.features import SegmentError

    torch.set_num_threads(1)
    est = ContactEstimator()
    assert est.n_release_cols == RELEASE_COLS
    with pytest.raises(SegmentError, match="release block"):
        est.features(np.zeros((40, 12)), np.zeros((34, 6)))
