"""Visual sinkage estimator: accuracy on a small rendered set, forms agree, invariants, bad input."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monitor.config import ConfigError
from monitor.sim.wheel_camera import (
    CONDITIONS,
    random_scene,
    render_wheel_image,
    scene_calibration,
)
from monitor.sinkage import (
    SinkageCalibration,
    VisualSinkageEstimator,
    estimate_from_bytes,
    estimate_sinkage,
)
from monitor.status import Level


@pytest.fixture(scope="module")
def rendered_set():
    """24 images: every (lighting, rocks, blur) cell once, random geometry/pose/soil (seeded)."""
    rng = np.random.default_rng(20261212)
    out = []
    for lt in CONDITIONS["lighting"]:
        for rk in CONDITIONS["rocks"]:
            for bl in CONDITIONS["blur"]:
                sc = random_scene(rng, lighting=lt, rocks=rk, blur=bl)
                out.append((sc, render_wheel_image(sc), scene_calibration(sc)))
    return out


@pytest.fixture(scope="module")
def clean():
    rng = np.random.default_rng(7)
    sc = random_scene(rng, lighting=1.0, rocks="none", blur="sharp", geometry="paper")
    sc = replace(sc, imaging=replace(sc.imaging, body_shadow=False, jpeg_quality=None))
    return sc, render_wheel_image(sc), scene_calibration(sc)


def test_accuracy_on_rendered_set(rendered_set):
    errs, paper, levels = [], [], []
    for sc, img, cal in rendered_set:
        e, _ = VisualSinkageEstimator(cal).analyse(img, compare_paper=True)
        levels.append(e.level)
        r = sc.wheel.radius_m
        if e.level.usable:
            assert e.sinkage_m is not None and e.entry_angle_rad is not None
            assert e.sinkage_m == pytest.approx(r * (1 - math.cos(e.entry_angle_rad)), rel=1e-12)
            errs.append(100 * abs(e.sinkage_m - sc.sinkage_m) / r)
        if "paper_sinkage_m" in e.values:
            paper.append(100 * abs(e.values["paper_sinkage_m"] - sc.sinkage_m) / r)
    usable = len(errs) / len(rendered_set)
    # Targets (issue 4): mean <= 3 % R, worst <= 8 % R on the frames the estimator accepts;
    # the estimator may refuse (ERROR) the frames it cannot read, but not most of them.
    assert usable >= 0.6, f"only {usable:.0%} usable: {levels}"
    assert np.mean(errs) <= 3.0, errs
    assert np.max(errs) <= 8.0, errs
    # and it must beat the paper's edge-count method on the same frames
    assert np.mean(errs) < np.mean(paper)


def test_clean_image_close_to_truth_both_methods(clean):
    sc, img, cal = clean
    r = sc.wheel.radius_m
    e = VisualSinkageEstimator(cal).estimate(img)
    assert e.level is Level.OK, e.reason
    assert abs(e.sinkage_m - sc.sinkage_m) / r < 0.02
    assert abs(e.entry_angle_rad - sc.soil.entry_angle_rad) < math.radians(3)
    assert e.exit_angle_rad is not None and abs(e.exit_angle_rad - sc.soil.exit_angle_rad) < math.radians(6)
    assert 0.5 <= e.confidence <= 1.0
    p = VisualSinkageEstimator(cal.with_settings(method="edges")).estimate(img)
    assert p.level.usable
    assert abs(p.sinkage_m - sc.sinkage_m) / r < 0.10  # the paper's resolution: about one ring pitch


def test_forms_agree_and_reverse_swaps_sides(clean):
    sc, img, cal = clean
    est = VisualSinkageEstimator(cal)
    a = est.estimate(img)
    b = estimate_sinkage(img, cal)
    ok, png = cv2.imencode(".png", img)
    c = estimate_from_bytes(png.tobytes(), cal)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    d = est.estimate(gray)
    assert a == b == c
    assert d.sinkage_m == pytest.approx(a.sinkage_m, abs=2e-4)
    rev = est.estimate(img, travel_direction=-1)
    assert rev.entry_angle_rad == pytest.approx(a.exit_angle_rad)
    assert rev.exit_angle_rad == pytest.approx(a.entry_angle_rad)


def test_precision_tracks_truth_across_sinkage(clean):
    """Same camera and light, sinkage swept: the estimate follows the truth monotonically."""
    sc, _, cal = clean
    est = VisualSinkageEstimator(cal)
    r = sc.wheel.radius_m
    got = []
    for z_rel in (0.08, 0.16, 0.24, 0.32):
        t1 = math.acos(1 - z_rel)
        s2 = replace(sc, soil=replace(sc.soil, entry_angle_rad=t1, exit_angle_rad=0.5 * t1, heap_height_m=0.0))
        e = est.estimate(render_wheel_image(s2))
        assert e.level.usable, e.reason
        got.append(e.sinkage_m / r)
        assert abs(e.sinkage_m / r - z_rel) < 0.03
    assert np.all(np.diff(got) > 0)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), kind=st.sampled_from(["noise", "flat", "stripes", "blocks"]))
def test_never_raises_and_outputs_are_physical(clean, seed, kind):
    _, img, cal = clean
    rng = np.random.default_rng(seed)
    h, w = img.shape[:2]
    if kind == "noise":
        x = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    elif kind == "flat":
        x = np.full((h, w), int(rng.integers(0, 256)), np.uint8)
    elif kind == "stripes":
        x = ((np.arange(w)[None, :] // int(rng.integers(1, 9))) % 2 * 255).astype(np.uint8).repeat(h, 0)
    else:
        x = img.copy()
        for _ in range(int(rng.integers(1, 6))):
            u, v = int(rng.integers(0, w - 60)), int(rng.integers(0, h - 60))
            x[v : v + 60, u : u + 60] = rng.integers(0, 256)
    e = VisualSinkageEstimator(cal).estimate(x)
    assert isinstance(e.level, Level)
    if e.level.usable:
        assert 0.0 <= e.sinkage_m <= cal.radius_m
        assert 0.0 <= e.confidence <= 1.0
        assert e.sinkage_m == pytest.approx(cal.radius_m * (1 - math.cos(e.entry_angle_rad)))
    else:
        assert e.sinkage_m is None and e.reason


def test_dark_and_blank_frames_are_errors(clean):
    _, img, cal = clean
    est = VisualSinkageEstimator(cal)
    dark = est.estimate(np.zeros(img.shape, np.uint8))
    assert dark.level is Level.ERROR and "dark" in dark.reason
    white = est.estimate(np.full(img.shape[:2], 200, np.uint8))
    assert white.level is Level.ERROR and ("dark" in white.reason or "flat" in white.reason)
    noise = est.estimate(np.random.default_rng(1).integers(0, 256, img.shape[:2], dtype=np.uint8))
    assert noise.level is Level.ERROR


def _png(a: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", a)
    assert ok
    return buf.tobytes()


def test_bad_payloads_give_error_with_reason(clean):
    _, img, cal = clean
    good = _png(img)
    cases = {
        "empty": b"",
        "truncated": good[: len(good) // 3],
        "garbage": b"this is not an image" * 10,
        "16-bit": _png(img[:, :, 0].astype(np.uint16) * 257),
        "wrong size": _png(img[:100, :100]),
        "not bytes": "hello",
    }
    for name, payload in cases.items():
        e = estimate_from_bytes(payload, cal)  # type: ignore[arg-type]
        assert e.level is Level.ERROR, name
        assert e.reason and e.sinkage_m is None and e.confidence == 0.0, name
    assert "16-bit" in estimate_from_bytes(cases["16-bit"], cal).reason
    assert "calibration is for 640x480" in estimate_from_bytes(cases["wrong size"], cal).reason
    jpg = cv2.imencode(".jpg", img)[1].tobytes()
    assert estimate_from_bytes(jpg[: len(jpg) // 2], cal).level in (Level.ERROR, Level.OK, Level.WARN)


@pytest.mark.parametrize(
    "arr, words",
    [
        (np.zeros((480, 640, 2), np.uint8), "shape"),
        (np.zeros((480, 640, 5), np.uint8), "shape"),
        (np.zeros((480, 640), np.float64), "dtype"),
        (np.zeros((480, 640), np.uint16), "16-bit"),
        (np.zeros((0, 0), np.uint8), "empty"),
        ([[1, 2], [3, 4]], "numpy array"),
    ],
)
def test_bad_arrays(clean, arr, words):
    e = estimate_sinkage(arr, clean[2])
    assert e.level is Level.ERROR and words in e.reason


def test_function_form_rejects_non_calibration_and_odd_strides(clean):
    _, img, cal = clean
    e = estimate_sinkage(img, None)  # type: ignore[arg-type]
    assert e.level is Level.ERROR and "SinkageCalibration" in e.reason
    flipped = estimate_sinkage(img[:, ::-1], cal)  # negative strides: handled, judged as a picture
    assert isinstance(flipped.level, Level)
    ro = img.copy()
    ro.setflags(write=False)
    assert estimate_sinkage(ro, cal) == estimate_sinkage(img, cal)


def test_calibration_outside_image_or_behind_camera(clean):
    _, img, cal = clean
    far = SinkageCalibration(
        radius_m=cal.radius_m,
        ring_radii_m=cal.ring_radii_m,
        ring_width_m=cal.ring_width_m,
        homography=((1000.0, 0.0, 5000.0), (0.0, -1000.0, 5000.0), (0.0, 0.0, 1.0)),
        image_width_px=640,
        image_height_px=480,
    )
    with pytest.raises(ConfigError, match="outside"):
        VisualSinkageEstimator(far)
    e = estimate_sinkage(img, far)
    assert e.level is Level.ERROR and "outside" in e.reason
    behind = replace(far, homography=((1000.0, 0.0, 320.0), (0.0, -1000.0, 240.0), (0.0, 20.0, 0.5)))
    with pytest.raises(ConfigError, match="behind the camera"):
        VisualSinkageEstimator(behind)
    with pytest.raises(ConfigError, match="singular"):
        replace(far, homography=((1.0, 2.0, 3.0), (2.0, 4.0, 6.0), (0.0, 0.0, 1.0)))


def test_to_dict_is_json_ready(clean):
    import json

    e = estimate_sinkage(clean[1], clean[2])
    d = json.loads(json.dumps(e.to_dict()))
    assert set(d) >= {"sinkage_m", "entry_angle_rad", "exit_angle_rad", "confidence", "level", "reason"}
    assert d["level"] == e.level.name


def _sector_polygon(cal, theta0, theta1, r0, r1, n=40):
    from monitor.sinkage import project_wheel_points

    t = np.linspace(theta0, theta1, n)
    xy = np.concatenate(
        [
            np.column_stack([r1 * np.sin(t), -r1 * np.cos(t)]),
            np.column_stack([r0 * np.sin(t[::-1]), -r0 * np.cos(t[::-1])]),
        ]
    )
    uv, _ = project_wheel_points(cal.homography, xy)
    return np.round(uv).astype(np.int32)


def test_no_soil_over_pattern_reports_mid_range_of_the_bound(clean):
    """Soil below the outermost ring: sinkage is only bounded; the estimate is the middle of
    [0, R (1 - cos(2 acos(r_e / R)))], r_e the outer edge of the outermost ring (closed form)."""
    sc, _, cal = clean
    r = sc.wheel.radius_m
    t1 = math.radians(6.0)
    s2 = replace(sc, soil=replace(sc.soil, entry_angle_rad=t1, exit_angle_rad=0.5 * t1, heap_height_m=0.0))
    e = VisualSinkageEstimator(cal).estimate(render_wheel_image(s2))
    r_e = cal.ring_radii_m[-1] + 0.5 * cal.ring_width_m
    zmax = r * (1 - math.cos(2 * math.acos(r_e / r)))
    assert e.level.usable and "no soil" in e.reason
    np.testing.assert_allclose(e.sinkage_m, 0.5 * zmax, rtol=1e-12)
    np.testing.assert_allclose(e.values["sinkage_upper_bound_m"], zmax, rtol=1e-12)
    assert e.exit_angle_rad is None
    assert abs(e.sinkage_m - s2.sinkage_m) <= 0.5 * zmax + 1e-12


def test_unreadable_sector_at_the_contact_is_not_a_confident_wrong_answer(clean):
    """Rings wiped out (flat grey: glare, heavy blur) over a sector that holds the entry
    contact: the transition cannot be placed inside that run of unknown lines. The estimate
    is refused or stays within 8 % R; it never bridges the gap to a far transition."""
    sc, img, cal = clean
    r = sc.wheel.radius_m
    t1 = sc.soil.entry_angle_rad
    for lo, hi in ((t1 - math.radians(12), t1 + math.radians(30)), (t1 - math.radians(4), t1 + math.radians(40))):
        x = img.copy()
        poly = _sector_polygon(cal, lo, hi, cal.ring_radii_m[0] - 0.003, r)
        cv2.fillPoly(x, [poly], (150, 150, 150))
        e = VisualSinkageEstimator(cal).estimate(x)
        if e.level.usable:
            assert abs(e.sinkage_m - sc.sinkage_m) / r <= 0.08, (e, lo, hi)
        else:
            assert e.reason


def test_outer_rings_unread_near_contact_refused_or_close(clean):
    """The outer rings unreadable around the front contact (only inner rings seen): the rim
    contact would be extrapolated over several ring pitches, which the estimator refuses."""
    sc, img, cal = clean
    r = sc.wheel.radius_m
    t1 = sc.soil.entry_angle_rad
    x = img.copy()
    k = len(cal.ring_radii_m)
    poly = _sector_polygon(cal, 0.3 * t1, t1 + math.radians(40), cal.ring_radii_m[k // 2], r)
    cv2.fillPoly(x, [poly], (150, 150, 150))
    e = VisualSinkageEstimator(cal).estimate(x)
    if e.level.usable:
        assert abs(e.sinkage_m - sc.sinkage_m) / r <= 0.08, e
    else:
        assert "contact" in e.reason or "unreliable" in e.reason, e.reason


@pytest.mark.parametrize("length_px", [4.0, 7.0])
def test_motion_blur_along_the_contact_lines_is_not_read_as_soil(clean, length_px):
    """Motion blur along the image direction of the radial lines at the entry contact wipes
    the rings out there (and only there): the estimate is refused or within 8 % R."""
    from monitor.sinkage import project_wheel_points

    sc, img, cal = clean
    r = sc.wheel.radius_m
    t1 = sc.soil.entry_angle_rad + math.radians(10)
    uv, _ = project_wheel_points(
        cal.homography, np.array([[0.05 * math.sin(t1), -0.05 * math.cos(t1)], [r * math.sin(t1), -r * math.cos(t1)]])
    )
    ang = math.atan2(uv[1, 1] - uv[0, 1], uv[1, 0] - uv[0, 0])
    n = int(math.ceil(length_px)) | 1
    kern = np.zeros((n, n), np.float32)
    c = n // 2
    for t in np.linspace(-length_px / 2, length_px / 2, 8 * n):
        kern[int(round(c + t * math.sin(ang))), int(round(c + t * math.cos(ang)))] += 1
    x = cv2.filter2D(img, -1, kern / kern.sum())
    e = VisualSinkageEstimator(cal).estimate(x)
    if e.level.usable:
        assert abs(e.sinkage_m - sc.sinkage_m) / r <= 0.08, e
    else:
        assert e.reason


def _motion_blur(img, length_px, ang_rad):
    n = int(math.ceil(length_px)) | 1
    kern = np.zeros((n, n), np.float32)
    c = n // 2
    for t in np.linspace(-length_px / 2, length_px / 2, 8 * n):
        kern[int(round(c + t * math.sin(ang_rad))), int(round(c + t * math.cos(ang_rad)))] += 1
    return cv2.filter2D(img, -1, kern / kern.sum())


def test_blur_model_is_estimated_from_the_pattern(clean):
    """Motion blur length and image direction, and defocus, come back from the ring pattern;
    a sharp frame keeps the box template everywhere."""
    sc, img, cal = clean
    est = VisualSinkageEstimator(cal)
    e = est.estimate(img)
    assert "windows_matched_fraction" not in e.values
    assert e.values["blur_length_px"] <= 2.0
    for length, ang_deg in ((5.0, 0.0), (5.0, 150.0)):
        v = est.estimate(_motion_blur(img, length, math.radians(ang_deg))).values
        assert abs(v["blur_length_px"] - length) <= 1.5, v
        d = abs((v["blur_direction_deg"] - ang_deg + 90.0) % 180.0 - 90.0)
        assert d <= 20.0, v
    v = est.estimate(cv2.GaussianBlur(img, (0, 0), 1.5)).values
    assert abs(v["defocus_sigma_px"] - 1.5) <= 0.4, v
    assert v["windows_matched_fraction"] > 0.5


@pytest.mark.parametrize("length_px", [3.0, 7.0])
def test_blur_matched_template_reads_blurred_and_inverted_rings(clean, length_px):
    """Motion blur at 45 deg in the image: along some lines the rings are smeared below half
    contrast (3 px) or inverted (7 px, longer than the ring pitch in pixels). The box template
    alone refused these frames; the blur-matched templates read them."""
    sc, img, cal = clean
    e = VisualSinkageEstimator(cal).estimate(_motion_blur(img, length_px, math.radians(45.0)))
    assert e.level.usable, e.reason
    assert abs(e.sinkage_m - sc.sinkage_m) / sc.wheel.radius_m <= 0.03, e


def test_boundary_bulge_closed_form():
    from monitor.sinkage.estimator import _boundary_bulge

    line = np.array([[0.01, -0.05], [0.02, -0.048], [0.03, -0.046], [0.04, -0.044]])
    assert_allclose = np.testing.assert_allclose
    assert_allclose(_boundary_bulge(line), 0.0, atol=1e-12)
    # A hump of height h over a horizontal chord (end points ordered by radius from the hub).
    h = 0.002
    x = np.linspace(0.01, 0.05, 5)
    pts = np.column_stack([x, -0.05 + h * (1.0 - ((x - 0.03) / 0.02) ** 2)])
    assert_allclose(_boundary_bulge(pts), h, rtol=1e-9)
    # Bending up towards the rim (bow wave): negative.
    assert _boundary_bulge(np.column_stack([x, -0.05 + h * ((x - 0.01) / 0.04) ** 2])) < 0
    assert math.isnan(_boundary_bulge(line[:2]))
