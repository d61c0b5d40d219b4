"""``slipmon sinkage``: JSON output, debug image, one-line errors with non-zero exit."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest

from monitor.cli import main
from monitor.sim.wheel_camera import random_scene, render_wheel_image, scene_calibration
from monitor.sinkage.calibration import calibration_to_toml


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("vse")
    rng = np.random.default_rng(7)
    sc = random_scene(rng, lighting=1.0, rocks="none", blur="sharp", geometry="paper")
    sc = replace(sc, imaging=replace(sc.imaging, body_shadow=False))
    img = render_wheel_image(sc)
    cv2.imwrite(str(d / "w.png"), img)
    (d / "w.toml").write_text(calibration_to_toml(scene_calibration(sc)))
    return d, sc


def test_json_and_debug_image(files, capsys):
    d, sc = files
    assert (
        main(
            [
                "sinkage",
                str(d / "w.png"),
                "--calib",
                str(d / "w.toml"),
                "--json",
                "--debug-image",
                str(d / "dbg.png"),
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["level"] == "OK"
    assert abs(out["sinkage_m"] - sc.sinkage_m) < 0.02 * sc.wheel.radius_m
    dbg = cv2.imread(str(d / "dbg.png"))
    assert dbg.shape == (480, 640, 3)
    assert not np.array_equal(dbg, cv2.imread(str(d / "w.png")))
    assert main(["sinkage", str(d / "w.png"), "--calib", str(d / "w.toml")]) == 0
    text = capsys.readouterr().out
    assert "sinkage_m" in text and "entry_angle_rad" in text and "confidence" in text


@pytest.mark.parametrize("content", [b"", b"garbage bytes", None])
def test_bad_image_one_line_error(files, capsys, content):
    d, _ = files
    p = d / "bad.png"
    if content is None:
        cv2.imwrite(str(p), np.zeros((480, 640), np.uint16) + 1000)  # 16-bit
    else:
        p.write_bytes(content)
    rc = main(["sinkage", str(p), "--calib", str(d / "w.toml")])
    err = capsys.readouterr().err
    assert rc != 0
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_bad_calibration_one_line_error(files, tmp_path, capsys):
    d, _ = files
    bad = tmp_path / "c.toml"
    bad.write_text((d / "w.toml").read_text().replace("homography = [", "homography = [\n    [0, 0, 0],\n"))
    assert main(["sinkage", str(d / "w.png"), "--calib", str(bad)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    sing = tmp_path / "s.toml"
    txt = (d / "w.toml").read_text()
    start = txt.index("homography = [")
    sing.write_text(txt[:start] + "homography = [[1, 2, 3], [2, 4, 6], [0, 0, 1]]\n")
    assert main(["sinkage", str(d / "w.png"), "--calib", str(sing)]) == 2
    assert "singular" in capsys.readouterr().err
    out = tmp_path / "o.toml"
    out.write_text(txt[:start] + "homography = [[1000, 0, 9000], [0, -1000, 9000], [0, 0, 1]]\n")
    assert main(["sinkage", str(d / "w.png"), "--calib", str(out)]) == 2
    assert "outside" in capsys.readouterr().err
    assert main(["sinkage", str(d / "missing.png"), "--calib", str(d / "w.toml")]) == 2


def test_benchmark_runs_pinned_and_reports_ratios():
    """The speed benchmark (a command, not a timed test): it runs, pins itself to one core and
    reports the rates and the ratios against its baselines (no assertion on speed)."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "monitor.bench.sinkage", "--frames", "1", "--seconds", "0.05", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    res = json.loads(out.stdout)
    assert res["threads"] == 1 and res["image"] == "640x480 BGR"
    assert res["core"] is None or isinstance(res["core"], int)
    for key in ("vse_frames_per_s", "vse_frames_per_cpu_s", "paper_edges_frames_per_s", "baseline_frames_per_s"):
        assert res[key] > 0, key
    assert res["ratio_vse_to_paper_time"] == pytest.approx(res["paper_edges_frames_per_s"] / res["vse_frames_per_s"])
    assert len(res["load_average_1min_before_after"]) == 2
