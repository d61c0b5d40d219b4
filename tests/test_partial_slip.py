"""The CI's partial-slip part: per-wheel slip estimates above the threshold (beyond the paper)."""

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from monitor.config import load_rover, load_soil
from monitor.indicators import AwsMonitor
from monitor.indicators import equations as eq
from monitor.indicators.current import GRIP_VETO_SIGMAS, CurrentIndicator
from monitor.messages import DriveCommand, ImuSample, WheelStates

ROVER, SOIL = load_rover("fluffy"), load_soil("cmu_sandbox")
CI = CurrentIndicator(ROVER, SOIL)
CI_WHEELS = [ROVER.wheel_ids.index(w) for w in ("cl", "rl", "cr", "rr")]
FRONT = [ROVER.wheel_ids.index(w) for w in ("fl", "fr")]
PHI_1 = 0.5 * (1.0 + math.erf(1.0 / math.sqrt(2.0)))   # 0.841345


def forward_currents(ci, slip, pitch):
    """Motor currents the CI's model gives at slips (B, n_wheels), by the reference arc-shear quadrature."""
    _, _, length, f_max, _ = ci._contact(pitch, np.zeros_like(pitch))
    lam = ci.traction.rear_contact_ratio
    share = np.stack([eq.arc_shear_mobilization(slip[:, k], length[:, k] / (r * (1 + lam)), float(r),
                                                ci.soil.shear_modulus_m, lam, n_points=2001)
                      for k, r in enumerate(ci._radius)], axis=1)
    torque = (ci.traction.traction_factor * f_max * share * ci._radius) @ ci._wheel_to_motor
    return torque * ci._amps_per_nm + ci._no_load_a


def _rows(ci_slip, front=-1.0, sigma=0.04):
    """(1, 6) slip and sigma arrays: the CI wheels' slips as given, the front wheels at ``front``."""
    slip = np.full((1, 6), front, dtype=float)
    slip[0, CI_WHEELS] = ci_slip
    return slip, np.full((1, 6), sigma)


def _phi(z):
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def test_confidence_is_the_normal_cdf_of_the_pooled_slip_capped_by_a_gripping_wheel():
    rng = np.random.default_rng(2)
    thr = CI.slip_threshold
    for _ in range(200):
        ci_slip, sd = rng.uniform(-0.2, 1.0, 4), rng.uniform(0.01, 0.2, 4)
        slip, sigma = _rows(ci_slip)
        sigma[0, CI_WHEELS] = sd
        w = 1.0 / sd**2
        s_hat, sd_hat = np.sum(w * ci_slip) / np.sum(w), np.sum(w * sd) / np.sum(w)
        z = min((s_hat - thr) / sd_hat, np.min((ci_slip - thr) / sd) + GRIP_VETO_SIGMAS)
        conf, flag, _ = CI.partial_slip_confidence(slip, sigma)
        assert conf[0] == pytest.approx(_phi(z), abs=1e-12)
        assert flag[0] == (z > 0)


def test_closed_form_values_and_the_crisp_boundary():
    thr, sd = CI.slip_threshold, 0.04
    assert thr == 0.25                                  # the AWS definition's slip (default)
    conf, flag, n = CI.partial_slip_confidence(*_rows(thr + sd, sigma=sd))
    assert conf[0] == pytest.approx(PHI_1, abs=2e-7) and flag[0] and n[0] == 4
    # pooled: equal sigmas give the plain mean; one wheel a sigma below the threshold does not
    # veto (its estimate is consistent with slipping): mean thr + 0.15 -> z = 3.75, capped at
    # Phi(-1 + 2)
    conf, flag, _ = CI.partial_slip_confidence(*_rows([thr + 0.3, thr + 0.2, thr - sd, thr + 0.1], sigma=sd))
    assert conf[0] == pytest.approx(PHI_1, abs=2e-7) and flag[0]
    # a wheel three sigmas below the threshold grips: the AWS definition fails, no flag
    conf, flag, _ = CI.partial_slip_confidence(*_rows([thr + 0.3, thr + 0.2, thr - 3 * sd, thr + 0.1], sigma=sd))
    assert conf[0] == pytest.approx(1.0 - PHI_1, abs=2e-7) and not flag[0]
    # the pooled mean weights by 1 / sigma^2: a precise wheel counts more than a noisy one
    slip, sigma = _rows([thr + 0.1, thr - 0.05, thr - 0.05, thr - 0.05])
    sigma[0, CI_WHEELS] = [0.02, 0.2, 0.2, 0.2]
    w = np.array([1 / 0.02**2, 1 / 0.2**2, 1 / 0.2**2, 1 / 0.2**2])
    s_hat = (w @ np.array([thr + 0.1, thr - 0.05, thr - 0.05, thr - 0.05])) / w.sum()
    assert s_hat > thr and CI.partial_slip_confidence(slip, sigma)[1][0]
    # exactly at the threshold: 0.5, not flagged (the flag needs slip > threshold)
    conf, flag, _ = CI.partial_slip_confidence(*_rows([thr, thr, thr, thr]))
    assert conf[0] == 0.5 and not flag[0]
    # without uncertainty the confidence is a step: 1 above, 0 below, 0.5 at the threshold
    for s, want in ((thr + 1e-9, 1.0), (thr - 1e-9, 0.0), (thr, 0.5)):
        conf, flag, _ = CI.partial_slip_confidence(*_rows(s, sigma=0.0))
        assert conf[0] == want and flag[0] == (want == 1.0)
    # the front wheels (left out of the CI) do not count, whatever they read
    for front in (-1.0, 1.0, np.nan):
        conf, flag, n = CI.partial_slip_confidence(*_rows(thr + sd, front=front, sigma=sd))
        assert conf[0] == pytest.approx(PHI_1, abs=2e-7) and flag[0] and n[0] == 4
    with pytest.raises(ValueError, match="sigma"):
        CI.partial_slip_confidence(*_rows(0.5, sigma=-0.1))


def test_unobservable_wheels_say_nothing():
    thr = CI.slip_threshold
    # two of four CI wheels observable (the quorum: half): they decide
    conf, flag, n = CI.partial_slip_confidence(*_rows([0.6, np.nan, 0.6, np.nan]))
    assert n[0] == 2 and flag[0] and conf[0] > 0.99
    # one of four: nothing, neither slipping nor gripping
    for ci_slip in ([0.6, np.nan, np.nan, np.nan], [0.0, np.nan, np.nan, np.nan], [np.nan] * 4):
        conf, flag, n = CI.partial_slip_confidence(*_rows(ci_slip))
        assert np.isnan(conf[0]) and not flag[0] and n[0] == int(np.isfinite(ci_slip).sum())
    # NaN sigma is unobservable too; an excluded wheel likewise
    slip, sd = _rows([0.6, 0.6, 0.6, thr - 0.2])
    sd[0, CI_WHEELS[3]] = np.nan
    assert CI.partial_slip_confidence(slip, sd)[1][0]
    slip, sd = _rows([0.6, 0.6, 0.6, thr - 0.2])
    excl = np.zeros((1, 6), dtype=bool)
    excl[0, CI_WHEELS[3]] = True
    conf, flag, n = CI.partial_slip_confidence(slip, sd, excl)
    assert flag[0] and n[0] == 3


@settings(max_examples=150, deadline=None)
@given(s=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), sd=st.lists(st.floats(1e-4, 0.5), min_size=4,
       max_size=4), k=st.integers(0, 3), d=st.floats(0.0, 1.0))
def test_confidence_is_monotone_in_the_estimated_slip(s, sd, k, d):
    slip, sigma = _rows(s)
    sigma[0, CI_WHEELS] = sd
    more = slip.copy()
    more[0, CI_WHEELS[k]] = min(1.0, more[0, CI_WHEELS[k]] + d)
    c0, f0, _ = CI.partial_slip_confidence(slip, sigma)
    c1, f1, _ = CI.partial_slip_confidence(more, sigma)
    assert 0.0 <= c0[0] <= c1[0] + 1e-12 <= 1.0 + 1e-12
    assert f0[0] == (c0[0] > 0.5) and (f1[0] or not f0[0])


def test_ci_flags_partial_slip_and_exposes_both_parts():
    pitch = np.zeros(1)
    for slip, flagged in ((0.4, True), (0.3, True), (0.1, False), (0.2, False)):
        st_ = CI.evaluate(forward_currents(CI, np.full((1, 6), slip), pitch)[0], 0.0)
        v = st_.values
        assert st_.flag is flagged, slip
        assert v["total_slip_confidence"] < 0.5                        # far below I_max: Eq. 3-4 do not hold
        assert (v["partial_slip_confidence"] > 0.5) is flagged
        assert st_.confidence == max(v["total_slip_confidence"], v["partial_slip_confidence"])
        assert v["partial_slip_wheels"] == 4
    # full slip: both parts; far above the full-slip current (Eq. 4 is two-sided): neither, the soil
    # model does not explain that current, so those wheels are left out of the partial part
    imax = CI.max_traction_current_a(0.0)
    full = np.zeros(6)
    full[CI._motor_index] = imax
    st_ = CI.evaluate(full, 0.0)
    assert st_.flag and st_.values["total_slip_confidence"] > 0.5 and st_.values["partial_slip_confidence"] > 0.5
    st_ = CI.evaluate(1.5 * full, 0.0)
    assert not st_.flag and np.isnan(st_.values["partial_slip_confidence"])


def test_uncalibrated_terrain_keeps_eq_3_4_only():
    """dry_sand has no [indicators.current.terrain] entry for Fluffy: the thrust-slip curve's scale is
    unmeasured there, so the partial part says nothing (the paper's CI alone)."""
    ci = CurrentIndicator(ROVER, load_soil("dry_sand"))
    assert not ci.partial_applicable
    st_ = ci.evaluate(forward_currents(ci, np.full((1, 6), 0.5), np.zeros(1))[0], 0.0)
    assert not st_.flag and np.isnan(st_.values["partial_slip_confidence"])
    assert st_.confidence == st_.values["total_slip_confidence"]


def test_sigma_from_the_current_noise():
    pitch = np.zeros(3)
    cur = forward_currents(CI, np.array([[0.1] * 6, [0.3] * 6, [0.6] * 6]), pitch)
    _, _, sd = CI.wheel_estimates_with_sigma(cur, pitch)
    noisy = CurrentIndicator(replace(ROVER, current=replace(ROVER.current, current_noise_a=0.02)), SOIL)
    _, _, sd2 = noisy.wheel_estimates_with_sigma(cur, pitch)
    assert np.all(sd > 0) and np.all(sd2 > sd)
    assert np.all(np.diff(sd[:, CI_WHEELS], axis=0) > 0)    # the thrust curve flattens towards full slip
    assert np.all(sd[:, FRONT].min(axis=1) > sd[:, CI_WHEELS].max(axis=1))   # lighter wheels: smaller span
    # sigma^2 = (sigma_I ds/dI)^2 + (model part)^2: the noise part against a numerical derivative
    eps = 1e-6
    s0, _ = CI.wheel_estimates(cur, pitch)
    s1, _ = CI.wheel_estimates(cur + eps, pitch)
    ds_di = (s1 - s0) / eps
    quiet = CurrentIndicator(replace(ROVER, current=replace(ROVER.current, current_noise_a=1e-3)), SOIL)
    _, _, sd_q = quiet.wheel_estimates_with_sigma(cur, pitch)
    np.testing.assert_allclose(np.sqrt(sd ** 2 - sd_q ** 2), math.sqrt(0.01 ** 2 - 1e-3 ** 2) * ds_di, rtol=0.03)


def _scenario(**over):
    from monitor.sim.scenario import scenario_from_dict

    d = {"name": "t", "rover": "fluffy", "soil": "cmu_sandbox", "seed": 5, "duration_s": 40.0,
         "drive": {"speed_m_s": 0.06},
         "terrain": {"profile": "slope", "approach_m": 0.4, "length_m": 3.0, "slope_deg": 7.0},
         "truth": {"aws_threshold": 0.25}}
    d.update(over)
    return scenario_from_dict(copy.deepcopy(d))


def _replay(sc):
    from monitor.sim.world import simulate

    run = simulate(sc)
    conv = {"rover/wheels": WheelStates.from_dict, "rover/imu": ImuSample.from_dict,
            "rover/cmd": DriveCommand.from_dict}
    msgs = [conv[t](d) for t, _, d in run.messages() if t in conv]
    cols = AwsMonitor(sc.rover, sc.soil).replay_columns(msgs)
    truth = run.aws[np.searchsorted(run.t_s, cols.t_s)]
    return cols.flags["current"] == 1.0, truth


def test_end_to_end_partial_slip_is_flagged_and_high_traction_is_not():
    """A simulated 7 deg climb on the CMU sand (all wheels slip ~40 %, ~75 % of I_max: Eq. 3-4 alone
    flag none of it), flat sand, and a run on firm ground."""
    flag, truth = _replay(_scenario())
    assert truth.mean() > 0.4
    assert flag[truth].mean() > 0.9 and flag[~truth].mean() < 0.05
    # flat sand: the wheels roll at ~15 % slip, below the threshold
    flag, truth = _replay(_scenario(duration_s=15.0, terrain={"profile": "flat"}))
    assert not truth.any() and flag.mean() < 0.01
    flag, truth = _replay(_scenario(soil="high_traction", duration_s=15.0, terrain={"profile": "flat"}))
    assert not truth.any() and not flag.any()


def test_skid_steer_motors_share_one_slip_and_its_sigma():
    """The Husky (one motor per side drives two wheels) on a terrain given a traction entry."""
    from monitor.config import TerrainTractionConfig

    husky, soil = load_rover("husky"), load_soil("dry_sand")
    cfg = replace(husky, current=replace(husky.current, terrain=(("dry_sand", TerrainTractionConfig()),)))
    ci = CurrentIndicator(cfg, soil)
    assert ci.partial_applicable and ci.motor_ids == ("left", "right")
    pitch = np.zeros(2)
    cur = forward_currents(ci, np.array([[0.5] * 4, [0.1] * 4]), pitch)
    slip, _, sd = ci.wheel_estimates_with_sigma(cur, pitch)
    np.testing.assert_allclose(slip, [[0.5] * 4, [0.1] * 4], atol=2e-3)
    assert np.all(np.isfinite(sd) & (sd > 0) & (sd < 0.2))
    flags = [ci.evaluate(c, 0.0).flag for c in cur]
    assert flags == [True, False]
