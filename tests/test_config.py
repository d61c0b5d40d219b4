import math
import tomllib

import pytest

from monitor.config import (
    ConfigError,
    config_dir,
    load_rover,
    load_soil,
    rover_from_dict,
    soil_from_dict,
)


def _fluffy_dict():
    with open(config_dir() / "rovers" / "fluffy.toml", "rb") as f:
        return tomllib.load(f)


def test_shipped_rovers_load(fluffy, husky):
    assert fluffy.wheel_ids == ("fl", "cl", "rl", "fr", "cr", "rr")
    assert len(fluffy.motors) == 6
    assert math.isclose(sum(w.load_fraction for w in fluffy.wheels), 1.0)
    front = [w.load_fraction for w in fluffy.wheels if w.axle == "front"]
    center = [w.load_fraction for w in fluffy.wheels if w.axle == "center"]
    assert max(front) < min(center), "rocker-bogie: little load on the front axle"
    assert husky.motor_ids == ("left", "right")
    assert {w.motor for w in husky.wheels} == {"left", "right"}
    assert husky.effective_track_width_m > husky.track_width_m  # skid-steer track inflation
    assert fluffy.current.c_theta_a_rad == pytest.approx(0.004 * 180 / math.pi)


def test_configs_are_frozen(fluffy):
    with pytest.raises(AttributeError):
        fluffy.mass_kg = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("name", ["dry_sand", "loose_sand", "lunar_regolith", "high_traction"])
def test_shipped_soils_load(name):
    s = load_soil(name)
    assert 0 < s.friction_angle_rad < math.pi / 2
    assert s.cohesion_pa >= 0 and s.shear_modulus_m > 0 and s.source


def test_soil_degrees_converted():
    s = soil_from_dict({"name": "x", "cohesion_pa": 0, "friction_angle_deg": 30, "shear_modulus_m": 0.01,
                        "sinkage_exponent": 1, "k_c": 0, "k_phi": 1e6, "bulk_density_kg_m3": 1500})
    assert s.friction_angle_rad == pytest.approx(math.pi / 6)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.pop("mass_kg"), "mass_kg: missing"),
        (lambda d: d.update(sample_period_s=-0.1), "sample_period_s: must be > 0"),
        (lambda d: d.update(bogus=1), "unknown key(s) bogus"),
        (lambda d: d["wheels"][0].update(side="middle"), "wheels[0].side: must be one of"),
        (lambda d: d["wheels"][0].update(load_fraction=0.5), "load_fraction must sum to 1"),
        (lambda d: d["wheels"][1].update(id="fl"), "duplicate wheel id 'fl'"),
        (lambda d: d["wheels"][0].update(position_m=[0.2, -0.1, 0.0]), "a left wheel must have y > 0"),
        (lambda d: d["wheels"][0].update(radius_m=float("nan")), "radius_m: must be finite"),
        (lambda d: d["motor"].update(efficiency=1.5), "efficiency: must be <= 1.0"),
        (lambda d: d["indicators"]["encoder"].update(small=[0.3, 0.1, 0.2]), "non-decreasing"),
        (lambda d: d["indicators"]["current"].update(membership=[1.2, 1.5]), "u_full < 1 < u_zero"),
        (lambda d: d["indicators"]["current"].update(max_traction_current_a={"zz": 1.0}), "unknown motor id 'zz'"),
        (lambda d: d["indicators"]["current"]["terrain"]["cmu_sandbox"].update(traction_factor=0.0),
         "terrain.cmu_sandbox.traction_factor: must be > 0.0"),
        (lambda d: d["indicators"]["current"]["terrain"]["cmu_sandbox"].update(rear_contact_ratio=0.95),
         "terrain.cmu_sandbox.rear_contact_ratio: must be <= 0.9"),
        (lambda d: d["indicators"]["current"]["terrain"]["cmu_sandbox"].update(grip=1), "unknown key(s) grip"),
        (lambda d: d["indicators"]["current"]["terrain"].update(sand=3), "terrain.sand: expected a table"),
        (lambda d: d["indicators"]["current"].update(load_transfer="yes"), "load_transfer"),
        (lambda d: d["indicators"]["current"].update(slip_threshold=0.0), "current.slip_threshold: must be > 0.0"),
        (lambda d: d["indicators"]["current"].update(slip_threshold=1.0), "current.slip_threshold: must be < 1"),
        (lambda d: d["indicators"]["current"].update(slip_threshold="25 %"), "slip_threshold: expected a number"),
    ],
)
def test_rover_validation_names_the_field(mutate, message):
    d = _fluffy_dict()
    mutate(d)
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        rover_from_dict(d, "fluffy")


def test_measured_imax_override():
    d = _fluffy_dict()
    d["indicators"]["current"]["max_traction_current_a"] = {"cl": 0.5}
    r = rover_from_dict(d)
    assert r.current.max_traction_current_a == {"cl": 0.5}


def test_slip_threshold_reaches_the_current_indicator():
    from monitor.config import load_soil
    from monitor.indicators.current import CurrentIndicator

    d = _fluffy_dict()
    assert d["indicators"]["current"]["slip_threshold"] == 0.25     # shipped, stated in the config
    d["indicators"]["current"]["slip_threshold"] = 0.4
    ci = CurrentIndicator(rover_from_dict(d, "fluffy"), load_soil("cmu_sandbox"))
    assert ci.slip_threshold == 0.4


def test_current_indicator_terrain_section(fluffy):
    """Fluffy's front motors are out of the CI (Reina et al. Sec. IV-A) and the CMU sand is calibrated."""
    assert [w.id for w in fluffy.wheels if not w.current_indicator] == ["fl", "fr"]
    t = fluffy.current.traction("cmu_sandbox")
    assert t.rear_contact_ratio == pytest.approx(0.6)
    assert 0.9 < t.traction_factor < 1.1 and "calibrate-current" in t.source
    other = fluffy.current.traction("dry_sand")  # not calibrated: the plain model
    assert (other.rear_contact_ratio, other.traction_factor) == (0.0, 1.0)
    assert fluffy.current.load_transfer is True
    hash(fluffy)  # configs stay hashable (cached by the indicators' tests and helpers)


def test_unknown_config_name_lists_shipped():
    with pytest.raises(ConfigError, match="shipped: .*fluffy"):
        load_rover("no_such_rover")
