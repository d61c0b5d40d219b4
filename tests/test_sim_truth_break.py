"""The feet's state 3 in the impact simulator's truth: the earlier of the supporting force's zero
crossing and the contact break, with the position on the in-contact trajectory (never the
released sole's jump to its spring's equilibrium)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from monitor.sim.impacts import ImpactSpec, simulate_impacts, truth_events

DT = 0.625e-3
T_PEAK = 0.80033  # not on the step grid
T_KNEE = T_PEAK + 0.2
RELEASE_JUMP_M = 0.003  # the released sole's jump (cohesive uphill impacts: 2-5 mm)


def _held_x(t: np.ndarray) -> np.ndarray:
    """The sole's in-contact trajectory: carried at 20 mm/s, then slipping back after state 2."""
    return 0.02 * t - 0.003 * np.maximum(t - T_PEAK, 0.0)


def _traces(t_cross: float, t_break: float, n: int = 4000) -> tuple[np.ndarray, ...]:
    """Synthetic step traces: a parabolic peak of the supporting force at ``T_PEAK``, then linear
    falls of the supporting force through 0 at ``t_cross`` and of the normal force through 0 at
    ``t_break``; from the first step with the normal force <= 0 on, both forces are 0 and the
    position is the released one (as in the simulator)."""
    t = np.arange(n) * DT
    z = 0.01 * (t + DT - 0.40021)
    peak = 40.0 - 160.0 * (t - T_PEAK) ** 2
    f_knee = 40.0 - 160.0 * 0.2**2

    def fall(t_zero: float) -> np.ndarray:
        return np.where(t <= T_KNEE, peak, f_knee * (t_zero - t) / (t_zero - T_KNEE))

    f = np.where(z > 0.0, fall(t_cross), 0.0)
    nn = np.where(z > 0.0, fall(t_break), 0.0)
    x = _held_x(t)
    jb = int(np.flatnonzero((t > T_PEAK) & (nn <= 0.0))[0])
    f[jb:] = 0.0
    nn[jb:] = 0.0
    x[jb:] += RELEASE_JUMP_M
    return f, nn, x, z, jb


def test_break_before_the_crossing_takes_the_break_and_the_held_position() -> None:
    t_break = 1.3 + 0.37 * DT
    t_cross = t_break + 2.6 * DT  # the force would have crossed 1.6 ms later
    f, nn, x, z, jb = _traces(t_cross, t_break)
    ev = truth_events(f, x, z, DT, fg=40.0, normal_n=nn)
    assert ev.t_state3_s == pytest.approx(t_break, abs=1e-12)
    assert ev.x3_m == pytest.approx(float(_held_x(np.array(t_break))), abs=1e-12)
    # the old rule (the force's first step <= 0, interpolated there) took the break step and the
    # released position: 3 mm of post-contact jump in D2
    assert ev.x3_m < x[jb] - 0.9 * RELEASE_JUMP_M


def test_crossing_steps_before_the_break_is_as_before() -> None:
    t_cross = 1.3 + 0.41 * DT
    t_break = t_cross + 5.3 * DT
    f, nn, x, z, jb = _traces(t_cross, t_break)
    assert np.any(f[:jb] < 0.0)  # the force is negative while the sole is still held
    ev = truth_events(f, x, z, DT, fg=40.0, normal_n=nn)
    assert ev.t_state3_s == pytest.approx(t_cross, abs=1e-12)
    assert ev.x3_m == pytest.approx(float(_held_x(np.array(t_cross))), abs=1e-12)
    # the crossing within its step, interpolated between two in-contact steps (the old rule)
    j3 = int(np.flatnonzero((np.arange(f.size) * DT > T_PEAK) & (f <= 0.0))[0])
    assert j3 < jb
    k3 = (j3 - 1) + f[j3 - 1] / (f[j3 - 1] - f[j3])
    assert ev.t_state3_s == pytest.approx(k3 * DT, abs=1e-12)


@pytest.mark.parametrize("cross_first", [True, False])
def test_crossing_and_break_in_the_same_step_the_earlier_wins(cross_first: bool) -> None:
    early, late = 1.3 + 0.21 * DT, 1.3 + 0.74 * DT  # both within the step (1.3 s, 1.3 s + dt]
    t_cross, t_break = (early, late) if cross_first else (late, early)
    f, nn, x, z, jb = _traces(t_cross, t_break)
    assert f[jb - 1] > 0.0 and nn[jb - 1] > 0.0  # both still positive at the last in-contact step
    ev = truth_events(f, x, z, DT, fg=40.0, normal_n=nn)
    assert ev.t_state3_s == pytest.approx(early, abs=1e-12)
    assert ev.x3_m == pytest.approx(float(_held_x(np.array(early))), abs=1e-12)
    assert (jb - 1) * DT <= ev.t_state3_s <= jb * DT


def test_level_case_force_equals_normal_force() -> None:
    # on the level the supporting force is the normal force: the break and the crossing coincide
    t_zero = 1.3 + 0.58 * DT
    f, nn, x, z, jb = _traces(t_zero, t_zero)
    np.testing.assert_array_equal(f, nn)
    for normal in (None, nn):
        ev = truth_events(f, x, z, DT, fg=40.0, normal_n=normal)
        assert ev.t_state3_s == pytest.approx(t_zero, abs=1e-12)
        assert ev.x3_m == pytest.approx(float(_held_x(np.array(t_zero))), abs=1e-12)
    # states 1 and 2 do not depend on the normal force
    ev0 = truth_events(f, x, z, DT, fg=40.0)
    assert ev0.t_state2_s == pytest.approx(T_PEAK, abs=1e-12)
    with pytest.raises(ValueError, match="normal_n"):
        truth_events(f, x, z, DT, fg=40.0, normal_n=nn[:-1])


def test_driving_wheel_state3_ignores_the_normal_force() -> None:
    f, nn, x, z, _ = _traces(1.3, 1.2)
    a = truth_events(f, x, z, DT, fg=40.0, t3_s=1.23456, normal_n=nn)
    b = truth_events(f, x, z, DT, fg=40.0, t3_s=1.23456)
    assert a == b
    assert a.x3_m == pytest.approx(float(np.interp(1.23456 / DT, np.arange(f.size), x)), abs=1e-12)


def test_simulated_uphill_cohesive_feet_state3_on_the_in_contact_trajectory(monkeypatch) -> None:
    import monitor.sim.impacts as sim

    captured: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]] = []
    real = sim.truth_events

    def spy(f, x, z, dt, **kw):  # type: ignore[no-untyped-def]
        captured.append((np.array(f), np.array(x), np.array(kw["normal_n"]), dt))
        return real(f, x, z, dt, **kw)

    monkeypatch.setattr(sim, "truth_events", spy)
    specs = [
        ImpactSpec(mode, terr, math.radians(sl), math.radians(hd), v, 40.0)
        for mode, terr, sl, hd in (
            ("planar_foot", "desert_sand", 5.0, 30.0),
            ("planar_foot", "garnet_sand", 10.0, 60.0),
            ("locked_wheel", "desert_sand", 10.0, 0.0),
        )
        for v in (0.1, 0.24)
    ]
    impacts = simulate_impacts(specs, seed=3)
    assert len(captured) == len(impacts)
    released_jump = []
    for imp, (f, x, nn, dt) in zip(impacts, captured, strict=True):
        k2 = imp.t_state2_s / dt
        k3 = imp.t_state3_s / dt
        jb = int(np.ceil(k2)) + int(np.flatnonzero(nn[int(np.ceil(k2)) :] <= 0.0)[0])
        last = jb - 1  # the last in-contact step
        assert nn[last] > 0.0 and nn[last - 1] > 0.0
        assert k2 < k3 <= jb + 1e-9, imp.spec  # never after the break step
        if k3 <= last:  # interpolated between in-contact steps
            x3 = float(np.interp(k3, np.arange(f.size), x))
        else:  # extrapolated from the last two in-contact steps, within one step
            assert k3 - last <= 1.0 + 1e-9
            x3 = x[last] + (k3 - last) * (x[last] - x[last - 1])
        x2 = float(np.interp(k2, np.arange(f.size), x))
        assert imp.travel2_m == pytest.approx(x3 - x2, abs=1e-12), imp.spec
        assert imp.d2_m == pytest.approx(-(x3 - x2), abs=1e-12), imp.spec
        released_jump.append(abs(x[jb] - x[last]))
    # the released position is mm away on these impacts: the truth would have seen it
    assert max(released_jump) > 1e-3


def test_break_right_after_the_peak_never_puts_state3_before_state2() -> None:
    # a peak at step 30 whose parabola vertex lies after it, the normal force gone at step 31
    n = 60
    f = np.zeros(n)
    f[20:31] = np.linspace(5.0, 40.0, 11)
    f[31] = 39.9
    nn = f.copy()
    nn[29], nn[30], nn[31] = 30.0, 3.0, 0.0
    x = np.linspace(0.0, 0.01, n)
    z = np.where(np.arange(n) >= 20, 0.004, -0.001)
    ev = truth_events(f, x, z, DT, fg=40.0, normal_n=nn)
    assert ev.t_state2_s > 30 * DT  # the vertex moved state 2 forward
    assert ev.t_state3_s == ev.t_state2_s  # no stable phase, not a negative one
    assert ev.x3_m == ev.x2_m
