"""The fuzzy inference systems of the encoder and gyro indicators, built with scikit-fuzzy.

Rule tables are data (Table I and Table II of Reina et al. 2006); the systems are
ordinary ``skfuzzy.control.ControlSystem`` objects, evaluated through
:func:`monitor.fuzzy.compile_system`.

Memberships (Fig. 3 of the paper is triangular): each input has ``small`` and
``large`` triangles from the rover config, on a dimensionless universe from 0 to
the largest break point (inputs beyond it are clipped, so ``large`` stays at its
top); the output "confidence in AWS" has Low / Med / High triangles on [0, 1].
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "ENCODER_RULES",
    "GYRO_RULES",
    "GYRO_RULES_TWO_PAIRS",
    "GYRO_RULES_ONE_PAIR",
    "OUTPUT_TERMS",
    "build_system",
]

S, L = "small", "large"

# Table I: inputs (front-center, front-rear, center-rear) -> confidence in AWS.
ENCODER_RULES: tuple[tuple[tuple[str, ...], str], ...] = (
    ((S, S, S), "low"),
    ((S, S, L), "high"),
    ((S, L, S), "med"),
    ((S, L, L), "high"),
    ((L, S, S), "low"),
    ((L, S, L), "med"),
    ((L, L, S), "med"),
    ((L, L, L), "high"),
)

# Table II: inputs |w_enc,i - w_gyro| for (front, center, rear) pairs.
# Rule 5's output is printed "Small" in the paper, which is not an output term: it is
# a typo for Low (a lone large front-pair error is discounted, like rule 5 of Table I,
# because the front axle carries little load).
GYRO_RULES: tuple[tuple[tuple[str, ...], str], ...] = (
    ((S, S, S), "low"),
    ((S, S, L), "med"),
    ((S, L, S), "med"),
    ((S, L, L), "high"),
    ((L, S, S), "low"),
    ((L, S, L), "high"),
    ((L, L, S), "high"),
    ((L, L, L), "high"),
)

# Our extension for rovers with fewer wheel pairs (e.g. a four-wheel skid-steer):
# the same reading of Table II (one disagreeing pair: Med, all: High), without the
# front-axle discount, since such rovers load their axles evenly.
GYRO_RULES_TWO_PAIRS: tuple[tuple[tuple[str, ...], str], ...] = (
    ((S, S), "low"),
    ((S, L), "med"),
    ((L, S), "med"),
    ((L, L), "high"),
)
GYRO_RULES_ONE_PAIR: tuple[tuple[tuple[str, ...], str], ...] = (
    ((S,), "low"),
    ((L,), "high"),
)

OUTPUT_TERMS: dict[str, tuple[float, float, float]] = {
    "low": (0.0, 0.0, 0.5),
    "med": (0.25, 0.5, 0.75),
    "high": (0.5, 1.0, 1.0),
}

INPUT_POINTS = 201   # samples of each input universe
OUTPUT_POINTS = 101  # samples of the confidence universe (resolution 0.01)


def build_system(input_labels: Sequence[str], rules: Sequence[tuple[tuple[str, ...], str]],
                 small: Sequence[float], large: Sequence[float], output_label: str = "confidence") -> Any:
    """A Mamdani system: ``len(input_labels)`` inputs with small/large triangles, AND rules, centroid.

    Parameters
    ----------
    input_labels : names of the antecedents, in the order of the rule tuples.
    rules : ((term per input, ...), output term) rows of a rule table.
    small, large : triangle break points (a, b, c) of the two input terms (dimensionless).
    """
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    if any(len(r[0]) != len(input_labels) for r in rules):
        raise ValueError("every rule must name one term per input")
    top = max(max(small), max(large))
    if top <= 0:
        raise ValueError("membership break points must reach above 0")
    universe = np.linspace(0.0, top, INPUT_POINTS)
    antecedents = []
    for label in input_labels:
        a = ctrl.Antecedent(universe, label)
        a["small"] = fuzz.trimf(universe, list(small))
        a["large"] = fuzz.trimf(universe, list(large))
        antecedents.append(a)
    out = ctrl.Consequent(np.linspace(0.0, 1.0, OUTPUT_POINTS), output_label, defuzzify_method="centroid")
    for term, abc in OUTPUT_TERMS.items():
        out[term] = fuzz.trimf(out.universe, list(abc))
    compiled_rules = []
    for terms, result in rules:
        expr = antecedents[0][terms[0]]
        for a, t in zip(antecedents[1:], terms[1:], strict=True):
            expr = expr & a[t]
        compiled_rules.append(ctrl.Rule(expr, out[result]))
    return ctrl.ControlSystem(compiled_rules)
