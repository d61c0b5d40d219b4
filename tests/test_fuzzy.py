"""The compiled fuzzy engine against scikit-fuzzy's ControlSystemSimulation (the reference)."""

import numpy as np
import pytest
import skfuzzy as fuzz
from skfuzzy import control as ctrl

from monitor.fuzzy import FuzzyCompileError, compile_system

METHODS = ["centroid", "bisector", "mom", "som", "lom"]


def _mf(rng, u):
    kind = rng.integers(0, 4)
    pts = np.sort(rng.uniform(u[0], u[-1], 4))
    if kind == 0:
        return fuzz.trimf(u, pts[:3])
    if kind == 1:
        return fuzz.trapmf(u, pts)
    if kind == 2:
        return fuzz.gaussmf(u, rng.uniform(u[0], u[-1]), rng.uniform(0.1, 1.0))
    return rng.uniform(0, 1, u.size)  # an arbitrary sampled membership


def random_system(rng, method):
    ants = []
    for i in range(rng.integers(1, 4)):
        lo = rng.uniform(-2, 0)
        u = np.linspace(lo, lo + rng.uniform(0.5, 3), rng.integers(11, 60))
        a = ctrl.Antecedent(u, f"a{i}")
        for j in range(rng.integers(2, 4)):
            a[f"t{j}"] = _mf(rng, u)
        ants.append(a)
    uo = np.linspace(0, rng.uniform(1, 5), rng.integers(11, 120))
    out = ctrl.Consequent(uo, "out", defuzzify_method=method)
    for j in range(rng.integers(2, 5)):
        out[f"o{j}"] = _mf(rng, uo)
    rules = []
    for _ in range(rng.integers(2, 7)):
        def term():
            a = ants[rng.integers(len(ants))]
            t = a[list(a.terms)[rng.integers(len(a.terms))]]
            return ~t if rng.random() < 0.2 else t
        expr = term()
        for _ in range(rng.integers(0, 3)):
            expr = (expr & term()) if rng.random() < 0.5 else (expr | term())
        ct = out[list(out.terms)[rng.integers(len(out.terms))]]
        rules.append(ctrl.Rule(expr, ct % float(rng.uniform(0.3, 1)) if rng.random() < 0.3 else ct))
    return ctrl.ControlSystem(rules)


def reference(system, inputs, n):
    """skfuzzy, one fresh simulation per input (a reused one keeps stale outputs when lenient)."""
    res = []
    for i in range(n):
        sim = ctrl.ControlSystemSimulation(system)
        for lb, v in inputs.items():
            sim.input[lb] = v[i]
        sim.compute()
        res.append(sim.output.get("out", np.nan))
    return np.array(res)


@pytest.mark.parametrize("method", METHODS)
def test_matches_skfuzzy_on_random_systems(method):
    rng = np.random.default_rng(["centroid", "bisector", "mom", "som", "lom"].index(method))
    for _ in range(12):
        system = random_system(rng, method)
        evaluate = compile_system(system)
        # inputs reach 1 beyond each universe on both sides: skfuzzy clips them
        inputs = {a.label: rng.uniform(a.universe.min() - 1, a.universe.max() + 1, 12) for a in system.antecedents}
        got = evaluate(inputs)["out"]
        ref = reference(system, inputs, 12)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
        ok = ~np.isnan(ref)
        np.testing.assert_allclose(got[ok], ref[ok], rtol=0, atol=1e-6)


def _small_system(method="centroid"):
    u = np.linspace(0, 1, 51)
    a = ctrl.Antecedent(u, "x")
    a["lo"] = fuzz.trimf(u, [0, 0, 0.6])
    a["hi"] = fuzz.trimf(u, [0.4, 1, 1])
    o = ctrl.Consequent(np.linspace(0, 10, 101), "y", defuzzify_method=method)
    o["small"] = fuzz.trimf(o.universe, [0, 0, 5])
    o["big"] = fuzz.trimf(o.universe, [5, 10, 10])
    return ctrl.ControlSystem([ctrl.Rule(a["lo"], o["small"]), ctrl.Rule(a["hi"], o["big"])])


def test_scalars_in_scalars_out_and_broadcasting():
    ev = compile_system(_small_system())
    y = ev({"x": 0.2})["y"]
    assert isinstance(y, float)
    batch = ev({"x": np.array([[0.2, 0.9], [0.5, 0.0]])})["y"]
    assert batch.shape == (2, 2)
    assert batch[0, 0] == pytest.approx(y, abs=1e-12)
    assert batch[0, 1] > batch[1, 0] > batch[1, 1]


def test_outside_universe_is_clipped():
    ev = compile_system(_small_system())
    assert ev({"x": 7.0})["y"] == pytest.approx(ev({"x": 1.0})["y"], abs=1e-12)
    assert ev({"x": -3.0})["y"] == pytest.approx(ev({"x": 0.0})["y"], abs=1e-12)


def test_no_rule_fired_is_nan_like_skfuzzy_leaves_it_undefined():
    u = np.linspace(0, 1, 11)
    a = ctrl.Antecedent(u, "x")
    a["mid"] = fuzz.trimf(u, [0.4, 0.5, 0.6])
    a["other"] = fuzz.trimf(u, [0.0, 0.0, 0.1])
    o = ctrl.Consequent(u, "y")
    o["t"] = fuzz.trimf(u, [0, 0.5, 1])
    system = ctrl.ControlSystem([ctrl.Rule(a["mid"], o["t"])])
    sim = ctrl.ControlSystemSimulation(system)
    sim.input["x"] = 0.9
    sim.compute()
    assert "y" not in sim.output
    assert np.isnan(compile_system(system)({"x": 0.9})["y"])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises(bad):
    ev = compile_system(_small_system())
    with pytest.raises(ValueError, match="non-finite"):
        ev({"x": np.array([0.1, bad])})


def test_missing_and_unknown_inputs_raise():
    ev = compile_system(_small_system())
    with pytest.raises(ValueError, match="missing fuzzy input"):
        ev({})
    with pytest.raises(ValueError, match="unknown fuzzy input"):
        ev({"x": 0.1, "z": 0.3})


def test_rejects_non_system():
    with pytest.raises(FuzzyCompileError):
        compile_system("not a system")


def test_a_row_gives_the_same_bits_alone_or_in_a_batch():
    """Live (one sample) and replay (a batch) must agree exactly, not just to rounding."""
    from monitor.indicators.systems import ENCODER_RULES, build_system

    ev = compile_system(build_system(("a", "b", "c"), ENCODER_RULES, (0, 0, 0.3), (0, 0.3, 0.3)))
    rng = np.random.default_rng(5)
    x = {k: rng.uniform(0, 0.4, 3000) for k in "abc"}
    batch = ev(x)["confidence"]
    single = np.array([ev({k: float(v[i]) for k, v in x.items()})["confidence"] for i in range(200)])
    np.testing.assert_array_equal(batch[:200], single)


def test_small_batch_python_path_is_bit_identical_to_numpy_path():
    """Up to _SMALL_ROWS rows take a pure-Python path (the daemon's case); it must give the same bits."""
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(25):
        system = random_system(rng, "centroid")
        ev = compile_system(system)
        assert ev._scalar_ok
        x = {a.label: rng.uniform(a.universe.min() - 0.5, a.universe.max() + 0.5, 60) for a in system.antecedents}
        batch = ev(x)["out"]                                   # numpy path
        for i in range(60):
            one = ev({k: float(v[i]) for k, v in x.items()})["out"]   # Python path
            assert (np.isnan(one) and np.isnan(batch[i])) or one == batch[i]
            checked += 1
    assert checked == 1500


def test_generated_row_rules_match_the_lambda_path_and_custom_aggregation_falls_back():
    """The per-row path runs the rules as one generated function; a rule with a custom
    AND (here the product) cannot be generated and must take the lambda path, with the same bits
    as the numpy path either way."""
    rng = np.random.default_rng(23)
    for custom in (False, True):
        for _ in range(10):
            system = random_system(rng, "centroid")
            if custom:
                for rule in system.rules:
                    rule.and_func = np.multiply
            ev = compile_system(system)
            assert (ev._row_cuts is None) == (custom and any("AND" in str(r.antecedent) for r in system.rules))
            x = {a.label: rng.uniform(a.universe.min(), a.universe.max(), 40) for a in system.antecedents}
            batch = ev(x)["out"]
            for i in range(40):
                one = ev({k: float(v[i]) for k, v in x.items()})["out"]
                assert (np.isnan(one) and np.isnan(batch[i])) or one == batch[i]
