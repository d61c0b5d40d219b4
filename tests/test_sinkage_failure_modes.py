"""VSE failure modes found on the development sets (2026-12-12, docs/accuracy.md "v3"):

* a ring that fades below the adaptive detection threshold before the soil reaches it (defocus
  on a foreshortened large wheel): its transition is located where its contrast last fell below
  half its visible level, not where the threshold test happens to switch;
* a soil line that sags below its chord into the outermost ring without hiding any ring: the
  outermost ring's contrast dip gives the soil line's closest approach, where the straight-chord
  "no soil over the pattern" bound does not hold.

Closed-form cases on synthetic ring evidence, then rendered scenes with known ground truth
(the renderer at test time, fixed seeds, two frames per mode).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from monitor.sim.wheel_camera import (
    GEOMETRIES,
    CameraSetup,
    Imaging,
    SoilScene,
    WheelScene,
    random_scene,
    render_wheel_image,
    scene_calibration,
)
from monitor.sinkage import VisualSinkageEstimator
from monitor.status import Level


@pytest.fixture(scope="module")
def coarse() -> VisualSinkageEstimator:
    """Coarse wheel: R = 80 mm, 9 rings of 2 mm from 44 to 76 mm (4 mm pitch)."""
    sc = random_scene(np.random.default_rng(3), lighting=1.0, rocks="none", blur="sharp", geometry="coarse")
    return VisualSinkageEstimator(scene_calibration(sc))


def _evidence(est: VisualSinkageEstimator, ends_deg: list[float], level: float = 10.0):
    """Synthetic front-side evidence: ring k (of the outermost len(ends_deg)) hidden on [0, end_k)."""
    th = np.degrees(est.theta_rad)
    n, k = th.size, est.n_rings
    vis = np.ones((n, k), dtype=bool)
    snr = np.full((n, k), level, dtype=np.float32)
    for j, end in enumerate(ends_deg):
        ring = k - len(ends_deg) + j
        hid = (th >= 0.0) & (th < end)
        vis[hid, ring] = False
        snr[hid, ring] = 0.0
    return th, vis, snr


def test_faded_ring_is_located_at_its_half_level_crossing(coarse):
    """The outermost ring is covered up to 24 deg, then seen at 80 % of its level (below the
    detection threshold, so 'hidden') up to 30 deg. Soil covers it only to 24 deg: the
    transition must be there, not at the threshold switch 6 deg further on."""
    th, vis, snr = _evidence(coarse, [20.0, 22.0, 24.0])
    k = coarse.n_rings
    faded = (th >= 24.0) & (th < 30.0)
    vis[faded, k - 1] = False
    snr[faded, k - 1] = 8.0
    ones = np.ones(th.size, dtype=bool)
    side = coarse._side(1, vis, None, ones, ones, snr)
    t = np.degrees(side.transitions)
    assert t[k - 1] == pytest.approx(24.0, abs=0.5)
    assert t[k - 2] == pytest.approx(22.0, abs=0.5)
    # Without the fade the same ring reads 24 deg too (the two agree).
    th2, vis2, snr2 = _evidence(coarse, [20.0, 22.0, 24.0])
    t2 = np.degrees(coarse._side(1, vis2, None, ones, ones, snr2).transitions)
    assert t2[k - 1] == pytest.approx(t[k - 1], abs=0.3)


def test_faded_ring_that_recovers_late_is_not_moved(coarse):
    """A ring whose level stays below half up to the coarse transition keeps that transition."""
    th, vis, snr = _evidence(coarse, [20.0, 22.0, 30.0])
    k = coarse.n_rings
    low = (th >= 24.0) & (th < 30.0)
    snr[low, k - 1] = 3.0  # below half of 10: still covered by the half-level convention
    ones = np.ones(th.size, dtype=bool)
    t = np.degrees(coarse._side(1, vis, None, ones, ones, snr).transitions)
    assert t[k - 1] == pytest.approx(30.0, abs=0.6)


def _dip_inputs(est: VisualSinkageEstimator, depth: float, at_deg: float, width_deg: float = 8.0):
    n_all, k = est.theta_all.size, est.n_rings
    amp = np.full((n_all, k), 30.0, dtype=np.float32)
    amp[:, k - 1] = 27.0  # the outermost ring reads 0.9 of its neighbour everywhere (window edge)
    th = np.degrees(est.theta_all)
    sel = np.abs(th - at_deg) <= width_deg / 2
    amp[sel, k - 1] = 27.0 * depth
    vis = np.ones((n_all, k), dtype=bool)
    near = np.abs(np.degrees(est.theta_rad)) <= 30.0
    return amp, vis, near


@pytest.mark.parametrize("depth,at_deg", [(0.3, 12.0), (0.45, -6.0), (0.1, 3.0)])
def test_outer_ring_dip_closed_form(coarse, depth, at_deg):
    amp, vis, near = _dip_inputs(coarse, depth, at_deg)
    dip = coarse._outer_ring_dip(amp, vis, near)
    assert dip is not None
    q, th = dip
    assert q == pytest.approx(depth, abs=0.02)  # flat bottom of the dip, 8 deg wide > 2 deg smoothing
    assert math.degrees(th) == pytest.approx(at_deg, abs=1.5)


@pytest.mark.parametrize("depth", [0.6, 1.0])
def test_no_dip_when_the_ring_keeps_half_its_contrast(coarse, depth):
    amp, vis, near = _dip_inputs(coarse, depth, 10.0)
    assert coarse._outer_ring_dip(amp, vis, near) is None


def test_dip_outside_the_bottom_region_is_ignored(coarse):
    amp, vis, near = _dip_inputs(coarse, 0.2, 60.0)
    assert coarse._outer_ring_dip(amp, vis, near) is None


# ----------------------------------------------------------------------------- rendered scenes

# A coarse-wheel scene whose soil side profile (Hermite, entry slope +0.35, exit slope -0.34)
# sags 2.3 mm below its chord: it reaches 75.6 mm from the hub, inside the outermost ring's
# centre (76 mm) but not past its inner edge (75 mm), so no ring is hidden, and it meets the rim
# at 33.7 deg (16.8 % R), beyond the straight-chord bound of 14.7 % R.
SAG = WheelScene(
    wheel=GEOMETRIES["coarse"],
    camera=CameraSetup(
        fx_px=1030.0,
        fy_px=1025.0,
        cx_px=326.8,
        cy_px=244.4,
        position_m=(0.0845, 0.118, 0.220),
        look_at_m=(0.004, -0.0495, 0.0),
        roll_rad=-0.035,
    ),
    soil=SoilScene(
        entry_angle_rad=0.5886,
        exit_angle_rad=0.2337,
        heap_height_m=0.0016,
        heap_length_m=0.0108,
        entry_slope=0.354,
        exit_slope=-0.344,
        rut_rise_m=0.00135,
        waviness_m=0.0003,
        lateral_decay_m=0.0466,
        albedo=0.315,
    ),
    imaging=Imaging(light_level=1.0, blur_sigma_px=0.3, jpeg_quality=None),
)

# The large wheel (R = 125 mm, 3 mm pitch) seen from behind and above, its front-lower pattern
# foreshortened to ~3.6 px per pitch, with a defocus of 1.34 px: the rings keep ~10 % of their
# modulation and the outer ones fall below the adaptive threshold C/4 over several degrees
# before the soil line; true entry 46 deg (30.6 % R).
DEFOCUS = WheelScene(
    wheel=GEOMETRIES["large"],
    camera=CameraSetup(
        fx_px=842.0,
        fy_px=838.0,
        cx_px=321.6,
        cy_px=239.4,
        position_m=(-0.165, 0.173, 0.336),
        look_at_m=(-0.0106, -0.0697, 0.0),
        roll_rad=-0.08,
    ),
    soil=SoilScene(
        entry_angle_rad=0.8039,
        exit_angle_rad=0.1816,
        heap_height_m=0.00368,
        heap_length_m=0.0297,
        entry_slope=0.0415,
        exit_slope=0.249,
        rut_rise_m=0.00022,
        waviness_m=0.0007,
        lateral_decay_m=0.0575,
        albedo=0.44,
    ),
    imaging=Imaging(
        light_level=0.5,
        sun_direction=(-0.50, 0.72, 0.48),
        ambient=0.2,
        blur_sigma_px=1.34,
        gamma=1.0,
        jpeg_quality=None,
    ),
)


def test_sag_scene_is_beyond_the_straight_chord_bound():
    """The scene really is the failure mode: truth outside [0, 2 acos(r_e / R)]."""
    wh = SAG.wheel
    r_e = wh.ring_radii_m[-1] + 0.5 * wh.ring_width_m
    z_max = wh.radius_m * (1.0 - math.cos(2.0 * math.acos(r_e / wh.radius_m)))
    assert SAG.sinkage_m > z_max + 0.01 * wh.radius_m


@pytest.mark.parametrize("seed", [0, 1])
def test_sagging_soil_line_into_the_outermost_ring(seed):
    img = render_wheel_image(replace(SAG, seed=seed))
    e = VisualSinkageEstimator(scene_calibration(SAG)).estimate(img)
    r = SAG.wheel.radius_m
    assert e.level is Level.WARN, e.reason
    assert "outermost ring" in e.reason
    assert e.sinkage_m is not None
    # The straight-chord mid-range would be 9.5 % R off; the dip's chord is within 3 % R.
    assert 100.0 * abs(e.sinkage_m - SAG.sinkage_m) / r <= 3.0
    assert e.values["outer_ring_dip_ratio"] < 0.5
    assert 0.0 < e.values["outer_ring_dip_deg"] < math.degrees(SAG.soil.entry_angle_rad)


@pytest.mark.parametrize("seed", [0, 1])
def test_defocused_foreshortened_rings_do_not_push_the_contact_out(seed):
    img = render_wheel_image(replace(DEFOCUS, seed=seed))
    e = VisualSinkageEstimator(scene_calibration(DEFOCUS)).estimate(img)
    r = DEFOCUS.wheel.radius_m
    assert e.values["defocus_sigma_px"] > 0.8  # the blur model sees the defocus
    if e.level.usable:
        assert e.sinkage_m is not None
        assert 100.0 * abs(e.sinkage_m - DEFOCUS.sinkage_m) / r <= 5.0
    else:
        assert e.reason
