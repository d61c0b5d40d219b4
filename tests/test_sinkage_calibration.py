"""VSE calibration: homography helper (closed form), TOML loading/round trip, validation."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from monitor.config import ConfigError
from monitor.sinkage.calibration import (
    SinkageCalibration,
    calibration_from_dict,
    calibration_to_toml,
    camera_matrix,
    homography_from_pose,
    load_calibration,
    look_at_rotation,
    project_wheel_points,
)

REPO = Path(__file__).resolve().parents[1]
RINGS = [0.050 + 0.002 * i for i in range(15)]


def _doc(**camera):
    cam = {"image_width_px": 640, "image_height_px": 480}
    cam.update(camera)
    return {
        "wheel": {"radius_m": 0.08},
        "pattern": {"ring_radii_m": RINGS, "ring_width_m": 0.001},
        "camera": cam,
    }


def test_fronto_parallel_homography_closed_form():
    # Camera on the face normal at distance d, looking at the hub, image up = wheel up.
    d, fx, fy, cx, cy = 0.25, 800.0, 810.0, 320.0, 240.0
    k = camera_matrix(fx, fy, cx, cy)
    rot = look_at_rotation((0, 0, d), (0, 0, 0))
    assert_allclose(rot, [[1, 0, 0], [0, -1, 0], [0, 0, -1]], atol=1e-12)
    h = homography_from_pose(k, rot, (0, 0, d))
    xy = np.array([[0.01, -0.02], [-0.05, 0.03], [0.0, 0.0]])
    uv, s = project_wheel_points(h, xy)
    assert_allclose(uv[:, 0], fx * xy[:, 0] / d + cx, rtol=1e-12)
    assert_allclose(uv[:, 1], -fy * xy[:, 1] / d + cy, rtol=1e-12)
    assert np.all(s > 0)


def test_homography_matches_full_projection_for_oblique_pose():
    k = camera_matrix(900, 900, 319.5, 239.5)
    c = np.array([0.05, 0.07, 0.2])
    rot = look_at_rotation(c, (0.0, -0.05, 0.0), roll_rad=0.1)
    assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    h = homography_from_pose(k, rot, c)
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.08, 0.08, (50, 2))
    p3 = np.column_stack([xy, np.zeros(50)])
    pc = (p3 - c) @ rot.T
    uv_ref = (pc @ k.T)[:, :2] / pc[:, 2:3]
    uv, _ = project_wheel_points(h, xy)
    assert_allclose(uv, uv_ref, rtol=1e-10)


def test_intrinsics_pose_form_equals_helper_and_round_trips():
    cal = load_calibration(REPO / "configs" / "cameras" / "paper_wheel.toml")
    k = camera_matrix(900, 900, 319.5, 239.5)
    h = homography_from_pose(k, look_at_rotation((0.03, 0.06, 0.24), (0, -0.05, 0)), (0.03, 0.06, 0.24))
    assert_allclose(cal.homography_array, h, rtol=1e-12)
    again = calibration_from_dict(tomllib.loads(calibration_to_toml(cal)))
    assert again == cal
    hom = load_calibration(REPO / "configs" / "cameras" / "paper_wheel_homography.toml")
    assert_allclose(hom.homography_array, cal.homography_array, rtol=1e-12)
    assert hom.ring_radii_m == pytest.approx(cal.ring_radii_m)


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d["camera"].update(homography=[[1, 0, 0], [0, 1, 0], [1, 0, 0]]), "camera.homography"),
        (lambda d: d["camera"].update(homography=[[1, 0], [0, 1]]), "camera.homography"),
        (lambda d: d["pattern"].update(ring_radii_m=[0.05, 0.0505]), "pattern.ring_radii_m"),
        (lambda d: d["pattern"].update(ring_radii_m=[0.05, 0.0799]), "pattern.ring_radii_m"),
        (lambda d: d["pattern"].update(ring_radii_m=[0.06, 0.05]), "pattern.ring_radii_m"),
        (lambda d: d["wheel"].update(radius_m=-1.0), "wheel.radius_m"),
        (lambda d: d["wheel"].update(radius_m="big"), "wheel.radius_m"),
        (lambda d: d["camera"].update(image_width_px=0), "camera.image_width_px"),
        (lambda d: d.update(estimator={"method": "magic"}), "estimator.method"),
        (lambda d: d.update(estimator={"angular_step_deg": 5.0}), "estimator.angular_step_rad"),
        (lambda d: d.update(colour="red"), "calibration"),
        (lambda d: d["camera"].update(intrinsics={"fx_px": 1}, pose={}), "camera"),
    ],
)
def test_validation_names_the_field(mutate, field):
    d = _doc(homography=[[3500.0, -540.0, 320.0], [78.0, -3750.0, 72.0], [-0.46, -1.69, 1.0]])
    mutate(d)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        calibration_from_dict(d)


def test_load_calibration_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[wheel\nradius_m = ")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_calibration(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_calibration(tmp_path / "missing.toml")


def test_dataclass_is_frozen_and_hashable():
    cal = load_calibration(REPO / "configs" / "cameras" / "paper_wheel.toml")
    assert hash(cal) == hash(cal.with_settings())
    with pytest.raises(AttributeError):
        cal.radius_m = 1.0  # type: ignore[misc]
    assert cal.with_settings(method="edges").settings.method == "edges"
    assert math.isclose(cal.ring_pitch_m, 0.002, rel_tol=1e-9)


def test_public_api():
    import monitor.sim.wheel_camera as w
    import monitor.sinkage as pkg
    import monitor.sinkage.calibration as c
    import monitor.sinkage.estimator as e
    import monitor.sinkage.evaluate as ev

    for mod in (pkg, c, e, ev, w):
        for name in mod.__all__:
            assert hasattr(mod, name), f"{mod.__name__}.{name}"
    assert isinstance(SinkageCalibration, type)
