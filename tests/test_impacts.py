"""The wheel-leg impact simulator: physics sanity, Algorithm 1, sensors, determinism, datasets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from monitor.contact.parameters import slippage_m
from monitor.sim.impacts import ImpactSpec, dataset_specs, load_dataset, save_dataset, simulate_impacts


@pytest.fixture(scope="module")
def feet() -> list:
    specs = [
        ImpactSpec(mode, terr, math.radians(sl), 0.0, 0.15, 40.0)
        for mode in ("planar_foot", "locked_wheel")
        for terr in ("garnet_sand", "desert_sand")
        for sl in (0.0, 10.0)
    ]
    return simulate_impacts(specs, seed=3)


def test_force_control_holds_fg(feet) -> None:
    for imp in feet:
        fz = imp.ft[:, 2] - np.median(imp.ft[:20, 2])
        s, e = imp.segment_start, imp.segment_end
        mid = fz[s + (e - s) // 3 : s + 2 * (e - s) // 3]
        # PID on F_g - F_d keeps the supporting force at the 40 N set-point (noise 0.25 N)
        assert abs(np.mean(mid) - 40.0) < 1.5, imp.spec


def test_sinkage_ordering_and_softer_soil(feet) -> None:
    by = {(i.spec.mode, i.spec.terrain, round(math.degrees(i.spec.slope_rad))): i for i in feet}
    # smaller contact area -> higher pressure -> deeper (locked rim vs planar foot)
    assert by["locked_wheel", "garnet_sand", 0].sinkage_m > by["planar_foot", "garnet_sand", 0].sinkage_m
    # desert sand (k_phi 1.5 MN) is softer than garnet sand (k_phi 2.4 MN)
    assert by["planar_foot", "desert_sand", 0].sinkage_m > by["planar_foot", "garnet_sand", 0].sinkage_m
    # an uphill slope adds backward load: more slippage
    assert by["planar_foot", "desert_sand", 10].d2_m > by["planar_foot", "desert_sand", 0].d2_m
    for imp in feet:
        assert imp.sinkage_m > 0
        assert imp.t_state1_s < imp.t_state2_s < imp.t_state3_s


def test_eq1_consistency(feet) -> None:
    for imp in feet:
        t1 = imp.t_state2_s - imp.t_state1_s
        assert imp.omega_rad_s == 0.0
        assert imp.d1_m == pytest.approx(float(slippage_m(0.0, 0.07, t1, imp.travel1_m)))


def test_sensor_rates_and_shapes(feet) -> None:
    imp = feet[0]
    assert imp.ft.shape[1] == 6 and imp.imu.shape[1] == 6
    assert imp.imu.shape[0] == 2 * imp.ft.shape[0]
    assert imp.ft_rate_hz == 200.0 and imp.imu_rate_hz == 400.0
    # hanging foot before contact: the IMU reads ~ +g on z
    assert abs(np.mean(imp.imu[:40, 5]) - 9.80665) < 0.05


def test_deterministic() -> None:
    spec = [ImpactSpec("planar_foot", "quartz_sand", 0.0, 0.0, 0.1, 30.0)]
    a = simulate_impacts(spec, seed=5)[0]
    b = simulate_impacts(spec, seed=5)[0]
    c = simulate_impacts(spec, seed=6)[0]
    np.testing.assert_array_equal(a.ft, b.ft)
    assert not np.array_equal(a.ft, c.ft)
    assert a.sinkage_m == b.sinkage_m


def test_millet_mode_ordering_from_physics() -> None:
    specs = [ImpactSpec(mode, "millet", 0.0, 0.0, 0.15, 27.0) for mode in ("planar_foot", "locked_wheel")]
    specs.append(ImpactSpec("driving_wheel", "millet", 0.0, 0.0, 0.2, 27.0))
    pf, lw, dw = simulate_impacts(specs, seed=1)
    assert pf.sinkage_m < lw.sinkage_m < dw.sinkage_m
    assert pf.d1_m < lw.d1_m < dw.d1_m
    # both feet slide grossly on millet during the stance (D2 nearly equal); the turning wheel slips most
    assert max(pf.d2_m, lw.d2_m) < dw.d2_m


def test_dataset_sizes_and_io(tmp_path) -> None:
    assert len(dataset_specs("nm")) == 1560
    assert sum(s.mode == "driving_wheel" for s in dataset_specs("nm")) == 360
    assert len(dataset_specs("em")) == 360 and len(dataset_specs("mixture")) == 90
    loads = [s.load_n for s in dataset_specs("em")]
    assert 22.5 <= min(loads) and max(loads) <= 32.0
    assert max(abs(math.degrees(s.slope_rad)) for s in dataset_specs("nm") if s.mode == "driving_wheel") == 5.0
    specs = [s for s in dataset_specs("mixture", repeats=1) if s.mode != "driving_wheel"][:2]
    imps = simulate_impacts(specs, seed=0)
    save_dataset(tmp_path / "d.npz", imps)
    ds = load_dataset(tmp_path / "d.npz")
    assert len(ds) == 2
    np.testing.assert_array_equal(ds.ft_of(1), imps[1].ft)
    assert ds.targets_m()[0, 0] == pytest.approx(imps[0].sinkage_m)
    with pytest.raises(ValueError, match="not"):
        (tmp_path / "bad.npz").write_bytes(b"junk")
        load_dataset(tmp_path / "bad.npz")


def test_spec_validation() -> None:
    with pytest.raises(ValueError, match="mode"):
        ImpactSpec("hopping", "millet", 0, 0, 0.1, 30)
    with pytest.raises(ValueError, match="speed_m_s"):
        ImpactSpec("driving_wheel", "millet", 0, 0, 0.0, 30)
    with pytest.raises(ValueError, match="unknown terrain"):
        simulate_impacts([ImpactSpec("planar_foot", "mud", 0, 0, 0.1, 30)])
