"""Wheel-camera renderer: ground-truth geometry, determinism, lighting, the test-set writer and CLIs."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from monitor.sim.wheel_camera import (
    GEOMETRIES,
    SoilScene,
    WheelScene,
    _profile_is_valid,
    make_test_set,
    random_scene,
    render_wheel_image,
    scene_calibration,
    soil_profile,
)
from monitor.sinkage.calibration import project_wheel_points


@pytest.mark.parametrize("geometry", sorted(GEOMETRIES))
def test_soil_line_meets_rim_at_the_true_contact_angles(geometry):
    wh = GEOMETRIES[geometry]
    r = wh.radius_m
    for t1, t2, heap in ((0.6, 0.2, 0.003), (0.3, 0.15, 0.0), (0.9, 0.5, 0.01)):
        soil = SoilScene(entry_angle_rad=t1, exit_angle_rad=t2, heap_height_m=heap)
        xs = np.array([r * math.sin(t1), -r * math.sin(t2)])
        assert_allclose(soil_profile(xs, wh, soil), [-r * math.cos(t1), -r * math.cos(t2)], atol=1e-12)
        assert _profile_is_valid(wh, soil)
        scene = WheelScene(wheel=wh, soil=soil)
        assert scene.sinkage_m == pytest.approx(r * (1 - math.cos(t1)))


def test_invalid_profile_is_detected():
    # exit slope far steeper than the rim: the soil would cut into the wheel behind the contact
    soil = SoilScene(entry_angle_rad=0.5, exit_angle_rad=0.2, exit_slope=-5.0)
    assert not _profile_is_valid(GEOMETRIES["paper"], soil)


def test_render_is_deterministic_and_light_scales():
    rng = np.random.default_rng(11)
    sc = random_scene(rng, lighting=1.0, rocks="rocks", blur="sharp", geometry="paper")
    sc = replace(sc, imaging=replace(sc.imaging, jpeg_quality=None, gamma=1.0))
    a = render_wheel_image(sc)
    b = render_wheel_image(sc)
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    means = [a.mean()] + [
        render_wheel_image(replace(sc, imaging=replace(sc.imaging, light_level=lv))).mean()
        for lv in (0.5, 0.1)
    ]
    assert means[0] > means[1] > means[2]
    assert means[2] / means[0] == pytest.approx(0.1, abs=0.04)  # linear response: 90 % less light


def test_face_appears_where_the_calibration_says():
    rng = np.random.default_rng(5)
    sc = random_scene(rng, lighting=1.0, rocks="none", blur="sharp", geometry="paper")
    sc = replace(
        sc, imaging=replace(sc.imaging, jpeg_quality=None, dust=0.0, body_shadow=False, read_noise_dn=0.5)
    )
    img = render_wheel_image(sc).astype(float).mean(axis=2)
    cal = scene_calibration(sc)
    # white gap between two rings, on the upper half (never soil): bright; ring centre: dark
    rr = sc.wheel.ring_radii_m
    for theta in (math.radians(150), math.radians(-150), math.pi):
        pts = []
        for rad in (0.5 * (rr[-1] + rr[-2]), rr[-1]):
            pts.append((rad * math.sin(theta), -rad * math.cos(theta)))
        uv, _ = project_wheel_points(cal.homography, np.array(pts))
        if not np.all((uv >= 2) & (uv < [637, 477])):
            continue
        gap, ring = (img[int(round(v)), int(round(u))] for u, v in uv)
        assert gap > ring + 20


def test_make_test_set_and_evaluate_cli(tmp_path, capsys):
    from monitor.cli import main

    out = tmp_path / "set"
    paths = make_test_set(out, 1, seed=3, conditions=[(1.0, "none", "sharp"), (0.1, "rocks", "motion")])
    assert len(paths) == 2
    truth = json.loads(paths[0].with_suffix(".json").read_text())
    assert truth["conditions"]["lighting"] == 1.0
    assert truth["sinkage_m"] == pytest.approx(truth["radius_m"] * (1 - math.cos(truth["entry_angle_rad"])))
    assert main(["evaluate-sinkage", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["scores"][0]["group"] == "all" and rep["scores"][0]["n"] == 2
    assert main(["evaluate-sinkage", str(out)]) == 0
    assert "| all | 2 |" in capsys.readouterr().out
    assert main(["evaluate-sinkage", str(tmp_path / "nothing")]) == 2
    assert "error" in capsys.readouterr().err


def test_sim_cli_writes_a_set(tmp_path, capsys):
    from monitor.cli import main

    assert (
        main(
            [
                "sim",
                "wheel-images",
                "--out",
                str(tmp_path),
                "--n",
                "1",
                "--lighting",
                "0.5",
                "--quiet",
                "--width",
                "200",
                "--height",
                "150",
            ]
        )
        == 0
    )
    pngs = sorted(tmp_path.glob("*.png"))
    assert len(pngs) == 6  # 2 rock x 3 blur conditions
    import cv2

    assert cv2.imread(str(pngs[0])).shape == (150, 200, 3)
    assert len(list(tmp_path.glob("*.toml"))) == 6
    assert main(["sim", "wheel-images", "--out", str(tmp_path), "--n", "0"]) == 2
