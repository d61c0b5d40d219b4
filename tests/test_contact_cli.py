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


def test_train_evaluate_oracle_cli_end_to_end(tmp_path, capsys) -> None:
    """`contact train` (both nets in one worker pool, segment statistics) -> `evaluate` -> `oracle`."""
    from monitor.contact.checkpoint import load_checkpoint
    from monitor.contact.features import STATS_COLS
    from monitor.sim.impacts import ImpactSpec, save_dataset, simulate_impacts

    torch.set_num_threads(1)
    rng = np.random.default_rng(5)
    specs = [  # one mode: one batch of time steps (the simulation's cost is in its steps)
        ImpactSpec("planar_foot", t, 0.0, 0.0, float(rng.uniform(0.05, 0.3)), float(rng.uniform(26.0, 60.0)))
        for t in ("desert_sand", "garnet_sand")
        for _ in range(5)
    ]
    imps = simulate_impacts(specs, seed=1)
    save_dataset(tmp_path / "nm.npz", imps)
    save_dataset(tmp_path / "em.npz", imps[:8])
    out = tmp_path / "model"
    args = ["contact", "train", str(tmp_path), "-o", str(out), "--epochs", "2", "--folds", "2", "--workers", "1"]
    assert main([*args, "-q"]) == 0
    m = load_checkpoint(out / "normal.safetensors")
    assert m.meta["n_stats_cols"] == STATS_COLS and m.net.n_stats_cols == STATS_COLS
    assert m.meta["final_refit"] is True  # default: the shipped net is the refit on the whole 80 %
    info = json.loads((out / "training.json").read_text())
    assert info["schedule"] == "cosine" and set(info["nets"]) == {"normal", "millet"}
    assert info["nets"]["normal"]["final_refit"]["train_rows"] == info["nets"]["normal"]["train_rows"]
    assert load_checkpoint(out / "fold_best" / "normal.safetensors").meta["final_refit"] is False
    assert (out / "fold_best" / "training.json").is_file()
    assert (out / "fold_best" / "ref27.safetensors").is_file() == (out / "ref27.safetensors").is_file()
    assert main(["contact", "evaluate", str(out), str(tmp_path), "--json", "--threads", "1"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["datasets"]["nm"]["split"] == "test (20 %)"
    assert rep["datasets"]["nm"]["data_match_training"] == "content"
    assert rep["datasets"]["nm"]["scores"]["all"]["n"] == len(info["nets"]["normal"]["test_index"])
    # the same impacts re-simulated with other last bits (another CPU's maths library): the
    # arrays' digest differs, the specs' does not, so the training's test rows are still scored
    resim = tmp_path / "resim"
    resim.mkdir()
    with np.load(tmp_path / "nm.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["ft"] = np.nextafter(arrays["ft"], np.inf)
    np.savez(resim / "nm.npz", **arrays)
    assert main(["contact", "evaluate", str(out), str(resim), "--json", "--threads", "1"]) == 0
    rep = json.loads(capsys.readouterr().out)["datasets"]["nm"]
    assert rep["split"] == "test (20 %)" and rep["data_match_training"] == "specs"
    assert rep["scores"]["all"]["n"] == len(info["nets"]["normal"]["test_index"])
    # other impacts (the specs changed): every impact is scored and the report says so
    arrays["meta_load_n"] = arrays["meta_load_n"] + 1.0
    np.savez(resim / "nm.npz", **arrays)
    assert main(["contact", "evaluate", str(out), str(resim), "--json", "--threads", "1"]) == 0
    rep = json.loads(capsys.readouterr().out)["datasets"]["nm"]
    assert rep["split"] == "all" and rep["data_match_training"] == "none"
    assert rep["scores"]["all"]["n"] == 10
    # forced: the training's test rows whatever the digests say (an old checkpoint without the
    # specs digest), refused when the impact counts differ
    assert main(["contact", "evaluate", str(out), str(resim), "--json", "--threads", "1", "--split", "test"]) == 0
    rep = json.loads(capsys.readouterr().out)["datasets"]["nm"]
    assert rep["split"].startswith("test (20 %, forced")
    assert rep["scores"]["all"]["n"] == len(info["nets"]["normal"]["test_index"])
    assert main(["contact", "evaluate", str(out), str(tmp_path), "--json", "--threads", "1", "--split", "all"]) == 0
    assert json.loads(capsys.readouterr().out)["datasets"]["nm"]["scores"]["all"]["n"] == 10
    save_dataset(resim / "nm.npz", imps[:6])
    assert main(["contact", "evaluate", str(out), str(resim), "--json", "--threads", "1", "--split", "test"]) == 2
    assert "6 impacts, the training data of normal 10" in capsys.readouterr().err
    # the records cut as a live stream's segmenter delivers them (0.2 s before contact)
    assert (
        main(["contact", "evaluate", str(out), str(tmp_path), "--json", "--threads", "1", "--pre-contact-s", "0.2"])
        == 0
    )
    cut = json.loads(capsys.readouterr().out)
    assert cut["pre_contact_s"] == 0.2 and cut["datasets"]["nm"]["failed"] == {}
    # the best fold's model directory is scored on the same test split
    assert main(["contact", "evaluate", str(out / "fold_best"), str(tmp_path), "--json", "--threads", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["datasets"]["nm"]["split"] == "test (20 %)"
    assert main(["contact", "oracle", str(tmp_path), "--epochs", "50", "--json"]) == 0
    orc = json.loads(capsys.readouterr().out)
    assert set(orc["inputs"]) == {"control", "control_no_speed", "stats", "stats_strapdown"}
    assert 0.0 <= orc["inputs"]["control"]["all"]["within"]["H"] <= 1.0
    assert orc["scored"] == "test (20 %)"
    sp = orc["strapdown_speed"]["planar_foot"]  # the strapdown's view of V on all 10 rows
    assert sp["n"] == 10 and sp["norm_sd_mm_s"] < 10.0
    # scored on a validation fold of the 80 % (the test split untouched); the speed alone
    assert main(["contact", "oracle", str(tmp_path), "--epochs", "20", "--fold", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["scored"] == "validation fold 1 of the 80 %"
    assert main(["contact", "oracle", str(tmp_path), "--speed-only"]) == 0
    assert "strapdown V-hat" in capsys.readouterr().out


@pytest.mark.parametrize(("argv", "match"), [
    (["train", "DATA", "-o", "OUT", "--threads", "0"], "--threads: must be >= 1"),
    (["train", "DATA", "-o", "OUT", "--epochs", "-1"], "--epochs: must be >= 1"),
    (["train", "DATA", "-o", "OUT", "--batch", "0"], "--batch: must be >= 1"),
    (["train", "DATA", "-o", "OUT", "--folds", "1"], ">= 2 folds"),
    (["train", "DATA", "-o", "OUT", "--branch-dropout", "1"], r"\[0, 1\)"),
    (["train", "DATA", "-o", "OUT", "--lr", "nan"], "finite"),
    (["evaluate", "MODEL", "DATA", "--threads", "-1"], "--threads: must be >= 1"),
    (["evaluate", "MODEL", "DATA", "--pre-contact-s", "-1"], "--pre-contact-s: must be > 0"),
    (["oracle", "DATA", "--fold", "-1"], "--fold: must be >= 0"),
])
def test_contact_options_refused_before_any_work(argv, match, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["contact", *argv])
    assert e.value.code == 2
    import re

    assert re.search(match, capsys.readouterr().err)


def test_predict_refuses_a_negative_impact_index(tmp_path, capsys) -> None:
    from monitor.sim.impacts import ImpactSpec, save_dataset, simulate_impacts

    imp = simulate_impacts([ImpactSpec("locked_wheel", "desert_sand", 0.0, 0.0, 0.1, 35.0)], seed=2)
    save_dataset(tmp_path / "one.npz", imp)
    assert main(["contact", "predict", str(shipped_model_dir()), f"{tmp_path / 'one.npz'}:-1"]) == 2
    assert "index -1 out of range" in capsys.readouterr().err


@pytest.mark.parametrize(("flag", "pitch"), [([], True), (["--no-release-pitch"], False)])
def test_train_release_pitch_option_reaches_the_features(tmp_path, monkeypatch, flag, pitch) -> None:
    """`--no-release-pitch` trains v11's readout (the release block's pitch row left empty)."""
    import monitor.contact.training as training
    import monitor.sim.impacts as impacts

    class Stop(Exception):
        pass

    seen: dict = {}

    def fake_build(ds, max_segment, **kw):
        seen.update(kw)
        raise Stop

    (tmp_path / "nm.npz").write_bytes(b"")
    monkeypatch.setattr(impacts, "load_dataset", lambda path: object())
    monkeypatch.setattr(training, "build_features", fake_build)
    with pytest.raises(Stop):
        main(["contact", "train", str(tmp_path), "-o", str(tmp_path / "m"), "--nets", "normal", "-q", *flag])
    assert seen["release"] is True and seen["pitch"] is pitch
