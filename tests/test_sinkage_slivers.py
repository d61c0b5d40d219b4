"""VSE soil-line geometry in closed form: slivers, chords, the two sides' consistency.

These exercise the estimator's geometric steps on synthetic boundary points (no rendering):
the rim intersection of a sliver's chord, the second point a one-point sliver takes from the
same ring's arc, the spread of the entry contacts the rings cut on both sides give, the
two-arc test and the point the extrapolation starts from.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from monitor.sim.wheel_camera import random_scene, scene_calibration
from monitor.sinkage import VisualSinkageEstimator
from monitor.sinkage.estimator import _outermost_point, _Side, _split_ring


@pytest.fixture(scope="module")
def coarse() -> VisualSinkageEstimator:
    """Coarse wheel: R = 80 mm, 9 rings of 2 mm from 44 to 76 mm (4 mm pitch)."""
    sc = random_scene(np.random.default_rng(3), lighting=1.0, rocks="none", blur="sharp", geometry="coarse")
    return VisualSinkageEstimator(scene_calibration(sc))


def _pt(r: float, th_deg: float, sign: int = 1) -> list[float]:
    t = math.radians(th_deg)
    return [sign * r * math.sin(t), -r * math.cos(t)]


def _chord_entry_deg(r: float, a_deg: float, b_deg: float, radius: float) -> float:
    """Entry contact of the straight line through (r, a) and (r, b) on one ring (a < b)."""
    n = 0.5 * (a_deg + b_deg)
    d = r * math.cos(math.radians(0.5 * (b_deg - a_deg)))
    return n + math.degrees(math.acos(d / radius))


def _side(k: int, **kw: object) -> _Side:
    base: dict[str, object] = dict(
        angle_rad=None,
        quality=0.0,
        n_rings=0,
        reason="",
        paper_angle_rad=None,
        points=np.zeros((0, 2)),
        transitions=np.full(k, np.nan),
        starts=np.full(k, np.nan),
        from_bottom=np.zeros(k, dtype=bool),
    )
    base.update(kw)
    return _Side(**base)  # type: ignore[arg-type]


def test_sliver_chord_reaches_the_rim_instead_of_flat_soil(coarse):
    """A 2.7 deg sliver on the outermost ring: the chord through its ends meets the rim
    18 deg further on (beyond the old 15 deg cut, within the tangent reach acos(r/R))."""
    r_k, radius = coarse.calib.ring_radii_m[-1], coarse.calib.radius_m
    pts = np.array([_pt(r_k, 11.5), _pt(r_k, 8.8)])
    ang, q_fit, used, flat = coarse._rim_intersection(pts, 1)
    assert not flat
    assert_allclose(math.degrees(ang), _chord_entry_deg(r_k, 8.8, 11.5, radius), atol=1e-9)
    assert math.degrees(ang) - 11.5 > 15.0
    assert q_fit == pytest.approx(1.0) and used.shape == (2, 2)
    # One point: flat soil through it (a lower bound for a rising soil line), flagged.
    ang1, _, _, flat1 = coarse._rim_intersection(pts[:1], 1)
    assert flat1
    assert_allclose(math.cos(ang1), r_k * math.cos(math.radians(11.5)) / radius, rtol=1e-12)


@pytest.mark.parametrize("sign", [1, -1])
def test_one_point_sliver_takes_the_other_end_of_its_arc(coarse, sign):
    k = coarse.n_rings
    r_k, radius = coarse.calib.ring_radii_m[-1], coarse.calib.radius_m
    step_deg = math.degrees(coarse.calib.settings.angular_step_rad)
    tr = np.full(k, np.nan)
    tr[-1] = math.radians(12.0)
    fb = np.zeros(k, dtype=bool)
    fb[-1] = True
    p = np.array([_pt(r_k, 12.0, sign)])
    flat_ang, _, _, _ = coarse._rim_intersection(p, sign)
    en = _side(
        k,
        angle_rad=flat_ang,
        quality=0.6 * 0.8,
        n_rings=1,
        points=p,
        transitions=tr,
        flat_fallback=True,
        from_bottom=fb,
    )
    # Exit side shows no soil: the arc ends half a line step behind the bottom.
    out = coarse._join_sliver(en, _side(k, reason="no soil"), sign)
    assert not out.flat_fallback and out.points.shape == (2, 2)
    assert_allclose(math.degrees(out.angle_rad), _chord_entry_deg(r_k, -0.5 * step_deg, 12.0, radius), atol=1e-9)
    assert out.quality == pytest.approx(0.8)
    # Exit side reads the same ring's arc from the bottom: the chord through both ends.
    ex_tr = np.full(k, np.nan)
    ex_tr[-1] = math.radians(4.0)
    out2 = coarse._join_sliver(en, _side(k, transitions=ex_tr, from_bottom=fb), sign)
    assert_allclose(math.degrees(out2.angle_rad), _chord_entry_deg(r_k, -4.0, 12.0, radius), atol=1e-9)
    # An exit side that could not be read gives no second point: unchanged.
    assert coarse._join_sliver(en, _side(k, reason="contact out of frame"), sign) is en


@settings(max_examples=40, deadline=None)
@given(
    n_deg=st.floats(-10.0, 10.0),
    d_frac=st.floats(0.80, 0.95),
)
def test_chord_spread_is_zero_for_a_straight_soil_line(coarse, n_deg, d_frac):
    """A straight soil line at distance d with foot angle n cuts ring r at n +- acos(d / r):
    every ring cut on both sides gives the same entry contact n + acos(d / R)."""
    k, rk, radius = coarse.n_rings, np.asarray(coarse.calib.ring_radii_m), coarse.calib.radius_m
    d = d_frac * radius
    n = math.radians(n_deg)
    with np.errstate(invalid="ignore"):
        half = np.arccos(d / rk)
    te = np.where(rk > d, n + half, np.nan)
    tx = np.where(rk > d, half - n, np.nan)
    en, ex = _side(k, transitions=te), _side(k, transitions=tx)
    sp = coarse._chord_spread_pct_r(en, ex)
    if np.count_nonzero(rk > d) >= 2:
        assert sp is not None
        assert_allclose(sp, 0.0, atol=1e-9)
        # Hiding the outermost ring 8 deg further on the entry side (a rock in front of the
        # face) moves that ring's contact: the spread is the sinkage difference, % R.
        te2 = te.copy()
        te2[-1] += math.radians(8.0)
        th_a = 0.5 * (te2[-1] - tx[-1]) + math.acos(rk[-1] * math.cos(0.5 * (te2[-1] + tx[-1])) / radius)
        th_b = n + math.acos(d / radius)
        expect = 100.0 * abs(math.cos(th_b) - math.cos(th_a))
        assert_allclose(coarse._chord_spread_pct_r(_side(k, transitions=te2), ex), expect, rtol=1e-9)
    else:
        assert sp is None


def test_two_separate_arcs_on_one_ring():
    k = 5
    tr = np.full(k, np.nan)
    st_ = np.full(k, np.nan)
    tr[-1], st_[-1] = math.radians(24.0), math.radians(19.8)
    tx, sx = tr.copy(), st_.copy()
    tx[-1], sx[-1] = math.radians(9.9), math.radians(2.8)
    en = _side(k, angle_rad=0.6, transitions=tr, starts=st_)
    ex = _side(k, angle_rad=0.3, transitions=tx, starts=sx)
    assert _split_ring(en, ex) == k - 1
    # The exit arc runs through the bottom (no detached start): one arc, no split.
    assert _split_ring(en, _side(k, angle_rad=0.3, transitions=tx)) is None
    # Arcs meeting at the bottom (starts 0.5 deg each side) are one arc with a noisy line.
    sx2, st2 = sx.copy(), st_.copy()
    sx2[-1] = st2[-1] = math.radians(0.5)
    assert (
        _split_ring(
            _side(k, angle_rad=0.6, transitions=tr, starts=st2), _side(k, angle_rad=0.3, transitions=tx, starts=sx2)
        )
        is None
    )
    # A side that reads two rings measures its own (sagging) soil line: not a sliver.
    tr3 = tr.copy()
    tr3[-2] = math.radians(20.0)
    assert _split_ring(_side(k, angle_rad=0.6, transitions=tr3, starts=st_), ex) is None


def test_extrapolation_starts_from_the_sliver_end_not_its_start():
    """Both ends of a sliver lie on one ring; the extrapolation to the rim starts from the one
    nearer the contact, whatever the order and the rounding of their radii."""
    r = 0.076
    for order in ([3.0, 12.0], [12.0, 3.0]):
        for sign in (1, -1):
            pts = np.array([_pt(r, a, sign) for a in order])
            pts[0] *= 1.0 + 1e-15  # the start may come out a hair further from the hub
            th, rr, span = _outermost_point(pts, sign)
            assert_allclose(math.degrees(th), 12.0, atol=1e-9)
            assert_allclose(rr, r, rtol=1e-12)
            assert_allclose(math.degrees(span), 9.0, atol=1e-9)
    # Points on different rings: the outermost ring's point, even at a smaller angle.
    th, rr, _ = _outermost_point(np.array([_pt(0.072, 20.0), _pt(0.076, 15.0)]), 1)
    assert_allclose(math.degrees(th), 15.0, atol=1e-9) and rr == pytest.approx(0.076)


def test_long_runs_closed_form():
    from monitor.sinkage.estimator import _long_runs

    col = np.array([1, 1, 0, 1, 1, 1, 0, 0, 1, 1, 1, 1], dtype=bool)
    mask = np.column_stack([col, ~col, np.ones(12, bool), np.zeros(12, bool)])
    got = _long_runs(mask, 3)
    assert got[:, 0].tolist() == [False] * 3 + [True] * 3 + [False] * 2 + [True] * 4
    assert got[:, 1].tolist() == [False] * 12  # runs of 1 and 2
    assert got[:, 2].all() and not got[:, 3].any()
    assert_allclose(_long_runs(mask, 1), mask)
