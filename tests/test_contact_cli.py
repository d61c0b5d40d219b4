"""``slipmon contact ...`` and ``slipmon sim impacts`` in-process, and the shipped checkpoint files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from monitor.cli import main
from monitor.contact.estimator import shipped_model_dir


def test_shipped_files_small_and_loadable() -> None:
    from monitor.contact.checkpoint import load_checkpoint

    d = shipped_model_dir()
    for name in ("normal", "millet", "ref27"):
        p = d / f"{name}.safetensors"
        assert p.stat().st_size < 10 * 1024 * 1024
        m = load_checkpoint(p)
        assert m.kind == ("ref27" if name == "ref27" else "two_branch_cnn")
    info = json.loads((d / "training.json").read_text())
    assert set(info["nets"]) == {"normal", "millet"}


def test_predict_cli(tmp_path, capsys) -> None:
    from monitor.sim.impacts import ImpactSpec, simulate_impacts

    torch.set_num_threads(1)
    imp = simulate_impacts([ImpactSpec("locked_wheel", "desert_sand", 0.0, 0.0, 0.1, 35.0)], seed=2)[0]
    f = tmp_path / "impact.npz"
    np.savez(f, ft=imp.ft, imu=imp.imu)
    assert main(["contact", "predict", str(shipped_model_dir()), str(f), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["estimate"]["level"] == "OK" and out["estimate"]["H_m"] > 0
    bad = tmp_path / "bad.npz"
    np.savez(bad, ft=imp.ft[:, :5], imu=imp.imu)
    assert main(["contact", "predict", str(shipped_model_dir()), str(bad)]) == 2
    assert "(n, 6)" in capsys.readouterr().err
    flat = tmp_path / "flat.npz"
    np.savez(flat, ft=np.tile(imp.ft[:1], (400, 1)), imu=imp.imu[:800])
    assert main(["contact", "predict", str(shipped_model_dir()), str(flat)]) == 1
    assert "no contact" in capsys.readouterr().out


def test_tampered_checkpoint_cli(tmp_path, capsys) -> None:
    src = shipped_model_dir() / "normal.safetensors"
    raw = bytearray(src.read_bytes())
    raw[len(raw) // 2] ^= 0x55
    (tmp_path / "normal.safetensors").write_bytes(bytes(raw))
    np.savez(tmp_path / "i.npz", ft=np.zeros((100, 6)), imu=np.zeros((200, 6)))
    assert main(["contact", "predict", str(tmp_path), str(tmp_path / "i.npz")]) == 2
    assert "integrity check failed" in capsys.readouterr().err


def test_sim_impacts_cli_help(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["sim", "impacts", "--help"])
    assert e.value.code == 0
    assert "--output" in capsys.readouterr().out
