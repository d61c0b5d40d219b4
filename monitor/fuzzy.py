"""A compiled, vectorised evaluator for scikit-fuzzy control systems.

``scikit-fuzzy``'s :class:`~skfuzzy.control.ControlSystemSimulation` walks a graph
of Python objects for every evaluation (about 7 ms each on a small system), far
too slow for six wheels at 100 Hz or for replaying an hour-long log. This module
reads a :class:`~skfuzzy.control.ControlSystem` once and returns a function that
evaluates whole numpy batches with the *same arithmetic*:

* fuzzification: ``np.interp`` of the input, clipped to the antecedent universe,
  on each term's sampled membership array (what ``interp_membership`` does);
* rule antecedents: the rule's own ``and_func`` / ``or_func`` (Mamdani min/max by
  default) and ``1 - x`` for NOT, applied to arrays;
* activation ``firing * weight`` and accumulation with the consequent's
  ``accumulation_method`` (max by default);
* defuzzification on skfuzzy's *upsampled* universe: the universe plus the points
  where each term's membership crosses its cut level, so that centroid, bisector,
  mom, som and lom agree with ``ControlSystemSimulation.compute()`` (tested to
  1e-6 on random systems). Where skfuzzy leaves an output undefined (no rule
  fires, zero area) the compiled evaluator returns NaN.

The centroid, by far the most used method, has a fast path: grid trapezoids for
all rows at once, refined only in the few (row, segment) cells that contain a
cut crossing. The other methods build the full upsampled grid per row.

Example
-------
>>> evaluate = compile_system(system)
>>> evaluate({"error": np.array([0.1, 0.4]), "delta": 0.0})["confidence"]
array([0.17, 0.62])
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["compile_system", "CompiledSystem", "FuzzyCompileError"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
ArrayOrScalar = float | FloatArray

_CHUNK_ROWS = 8192  # rows per block: bounds the memory of the (rows x universe) work arrays
_SMALL_ROWS = 4     # up to this many rows, the per-row Python path is faster than numpy's call overhead


class FuzzyCompileError(ValueError):
    """The control system uses something the compiler does not support."""


# ----------------------------------------------------------------------------- compiled pieces


@dataclass(frozen=True)
class _Antecedent:
    label: str
    universe: FloatArray
    lo: float
    hi: float
    term_mfs: dict[str, FloatArray]  # term label -> membership on universe
    universe_list: list[float] = field(default_factory=list)
    term_lists: dict[str, list[float]] = field(default_factory=dict)


@dataclass(frozen=True)
class _Consequent:
    label: str
    universe: FloatArray
    term_labels: tuple[str, ...]
    term_mfs: FloatArray  # (T, U)
    method: str
    accumulate: Callable[[Any, Any], Any]
    runs: tuple[tuple[tuple[int, int, bool], ...], ...]  # per term: monotone runs (start, end, rising)
    supports: tuple[tuple[int, int], ...]                 # per term: [lo, hi) of its non-zero samples
    weights: FloatArray                                   # (U, 2): trapezoid area / moment weights
    universe_list: list[float] = field(default_factory=list)
    term_lists: list[list[float]] = field(default_factory=list)
    weight_lists: tuple[list[float], list[float]] = field(default_factory=lambda: ([], []))
    run_lists: tuple[tuple[tuple[int, int, bool, list[float]], ...], ...] = ()  # runs with their (sorted) values
    weight_arrays: tuple[FloatArray, ...] = ()   # contiguous copies of weights[:, 0] and weights[:, 1]
    slope_lists: tuple[list[float], ...] = ()    # per term: (m[k+1] - m[k]) / (u[k+1] - u[k]) per segment


# An expression node evaluates to membership arrays given the fuzzified terms.
_Expr = Callable[[Mapping[tuple[str, str], FloatArray]], FloatArray]


@dataclass(frozen=True)
class _Rule:
    expr: _Expr
    consequents: tuple[tuple[str, str, float], ...]  # (consequent label, term label, weight)
    scalar_expr: Callable[[Mapping[tuple[str, str], float]], float] | None = None


def _compile_scalar_expr(node: Any, agg: Any) -> Callable[[Mapping[tuple[str, str], float]], float]:
    """The same antecedent on Python floats (min/max for the default fmin/fmax: identical values)."""
    from skfuzzy.control.term import Term

    if isinstance(node, Term):
        key = (node.parent.label, node.label)
        return lambda mu: mu[key]
    a = _compile_scalar_expr(node.term1, agg)
    if node.kind == "not":
        return lambda mu: 1.0 - a(mu)
    b = _compile_scalar_expr(node.term2, agg)
    f = agg.and_func if node.kind == "and" else agg.or_func
    if f is np.fmin:
        return lambda mu: min(a(mu), b(mu))
    if f is np.fmax:
        return lambda mu: max(a(mu), b(mu))
    return lambda mu: float(f(a(mu), b(mu)))


def _scalar_source(node: Any, agg: Any, slot: Mapping[tuple[str, str], int]) -> str | None:
    """The antecedent as a Python expression over ``m`` (flat list of memberships), or None
    when it uses an aggregation other than the default fmin/fmax (then the lambdas are used)."""
    from skfuzzy.control.term import Term

    if isinstance(node, Term):
        return f"m[{slot[(node.parent.label, node.label)]}]"
    a = _scalar_source(node.term1, agg, slot)
    if a is None:
        return None
    if node.kind == "not":
        return f"(1.0 - {a})"
    b = _scalar_source(node.term2, agg, slot)
    f = agg.and_func if node.kind == "and" else agg.or_func
    if b is None or f not in (np.fmin, np.fmax):
        return None
    return f"{'min' if f is np.fmin else 'max'}({a}, {b})"


def _compile_expr(node: Any, agg: Any) -> _Expr:
    from skfuzzy.control.antecedent_consequent import Antecedent
    from skfuzzy.control.term import Term, TermAggregate

    if isinstance(node, Term):
        if not isinstance(node.parent, Antecedent):
            raise FuzzyCompileError(f"rule antecedent uses a consequent term {node!r}")
        key = (node.parent.label, node.label)
        return lambda mu: mu[key]
    if isinstance(node, TermAggregate):
        a = _compile_expr(node.term1, agg)
        if node.kind == "not":
            return lambda mu: 1.0 - a(mu)
        b = _compile_expr(node.term2, agg)
        if node.kind == "and":
            f_and = agg.and_func
            return lambda mu: np.asarray(f_and(a(mu), b(mu)), dtype=np.float64)
        if node.kind == "or":
            f_or = agg.or_func
            return lambda mu: np.asarray(f_or(a(mu), b(mu)), dtype=np.float64)
        raise FuzzyCompileError(f"unsupported term aggregate kind {node.kind!r}")
    raise FuzzyCompileError(f"unsupported rule antecedent {node!r}")


class CompiledSystem:
    """Callable evaluator of one control system: ``evaluate({label: values}) -> {label: values}``.

    Inputs may be scalars or arrays (broadcast together); outputs have the broadcast
    shape, or are Python floats when every input is a scalar. Inputs outside an
    antecedent's universe are clipped to it, as skfuzzy does; NaN or infinite
    inputs raise ``ValueError``.
    """

    def __init__(self, system: Any) -> None:
        from skfuzzy.control import ControlSystem

        if not isinstance(system, ControlSystem):
            raise FuzzyCompileError(f"expected a skfuzzy ControlSystem, got {type(system).__name__}")
        self._antecedents: dict[str, _Antecedent] = {}
        for ant in system.antecedents:
            uni = np.asarray(ant.universe, dtype=np.float64).ravel()
            if uni.size < 2 or np.any(np.diff(uni) <= 0):
                raise FuzzyCompileError(f"antecedent {ant.label!r}: universe must be strictly increasing, >= 2 points")
            if not ant.terms:
                raise FuzzyCompileError(f"antecedent {ant.label!r} has no terms")
            mfs = {t.label: np.asarray(t.mf, dtype=np.float64).ravel() for t in ant.terms.values()}
            self._antecedents[ant.label] = _Antecedent(
                label=ant.label, universe=uni, lo=float(uni.min()), hi=float(uni.max()), term_mfs=mfs,
                universe_list=uni.tolist(), term_lists={k: v.tolist() for k, v in mfs.items()})
        self._consequents: dict[str, _Consequent] = {}
        for con in system.consequents:
            uni = np.asarray(con.universe, dtype=np.float64).ravel()
            if uni.size < 2 or np.any(np.diff(uni) <= 0):
                raise FuzzyCompileError(f"consequent {con.label!r}: universe must be strictly increasing, >= 2 points")
            method = str(con.defuzzify_method).lower()
            if method not in ("centroid", "bisector", "mom", "som", "lom"):
                raise FuzzyCompileError(f"consequent {con.label!r}: unsupported defuzzify method {method!r}")
            labels = tuple(con.terms)
            self._consequents[con.label] = _Consequent(
                label=con.label, universe=uni, term_labels=labels,
                term_mfs=np.stack([np.asarray(con.terms[lb].mf, dtype=np.float64).ravel() for lb in labels]),
                method=method, accumulate=con.accumulation_method,
                runs=tuple(_monotone_runs(np.asarray(con.terms[lb].mf, dtype=np.float64).ravel())
                           for lb in labels),
                supports=tuple(_support(np.asarray(con.terms[lb].mf, dtype=np.float64).ravel()) for lb in labels),
                weights=np.stack(_trapezoid_weights(uni), axis=1))
            con_c = self._consequents[con.label]
            con_c.universe_list.extend(uni.tolist())
            con_c.term_lists.extend(m.tolist() for m in con_c.term_mfs)
            con_c.weight_lists[0].extend(con_c.weights[:, 0].tolist())
            con_c.weight_lists[1].extend(con_c.weights[:, 1].tolist())
            object.__setattr__(con_c, "weight_arrays", (np.ascontiguousarray(con_c.weights[:, 0]),
                                                        np.ascontiguousarray(con_c.weights[:, 1])))
            object.__setattr__(con_c, "slope_lists", tuple(
                [(m[k + 1] - m[k]) / (con_c.universe_list[k + 1] - con_c.universe_list[k]) for k in range(len(m) - 1)]
                for m in con_c.term_lists))
            object.__setattr__(con_c, "run_lists", tuple(
                tuple((s0, e0, rising, (con_c.term_lists[t][s0:e0 + 1] if rising
                                        else con_c.term_lists[t][s0:e0 + 1][::-1]))
                      for s0, e0, rising in con_c.runs[t]) for t in range(len(labels))))
        self._rules: list[_Rule] = []
        for rule in system.rules:
            expr = _compile_expr(rule.antecedent, rule._aggregation_methods)
            cons = tuple((wt.term.parent.label, wt.term.label, float(wt.weight)) for wt in rule.consequent)
            self._rules.append(_Rule(expr=expr, consequents=cons,
                                     scalar_expr=_compile_scalar_expr(rule.antecedent, rule._aggregation_methods)))
        if not self._rules:
            raise FuzzyCompileError("the control system has no rules")
        # The per-row Python path reproduces the numpy path bit for bit (tested) for the default
        # max accumulation and centroid; anything else always takes the numpy path.
        from skfuzzy.control.antecedent_consequent import accumulation_max

        self._scalar_ok = all(c.method == "centroid" and c.accumulate in (np.fmax, accumulation_max)
                              for c in self._consequents.values())
        self._row_cuts, self._row_plan = self._compile_row_cuts(system)

    def _compile_row_cuts(self, system: Any) -> tuple[Callable[[list[float]], tuple[float, ...]] | None,
                                                       list[tuple[str, _Consequent, list[int], list[int]]]]:
        """The rules of one row as one generated Python function ``m -> cuts`` (flat lists).

        Same operations in the same order as the lambda path (min/max, ``1 - x``, ``f * w``,
        ``max(value, previous)``), without the per-node call and dict overhead. The source is
        built from this system's own term indices only. Returns (None, plan) when a rule uses
        a custom aggregation.
        """
        slot: dict[tuple[str, str], int] = {}
        for lb, ant in self._antecedents.items():
            for tl in ant.term_lists:
                slot[(lb, tl)] = len(slot)
        cut_slot: dict[tuple[str, str], int] = {}
        lines = ["def _cuts(m):"]
        for r, rule in enumerate(system.rules):
            src = _scalar_source(rule.antecedent, rule._aggregation_methods, slot)
            if src is None:
                cut_slot = {}
                break
            lines.append(f"    f{r} = {src}")
            for clabel, tlabel, weight in self._rules[r].consequents:
                key = (clabel, tlabel)
                value = f"f{r} * {weight!r}"
                if key in cut_slot:
                    lines.append(f"    c{cut_slot[key]} = max({value}, c{cut_slot[key]})")
                else:
                    cut_slot[key] = len(cut_slot)
                    lines.append(f"    c{cut_slot[key]} = {value}")
        else:
            lines.append(f"    return ({''.join(f'c{i}, ' for i in range(len(cut_slot)))})")
        plan = []
        for clabel, con in self._consequents.items():
            present = [i for i, tl in enumerate(con.term_labels) if (clabel, tl) in cut_slot]
            plan.append((clabel, con, present, [cut_slot[(clabel, con.term_labels[i])] for i in present]))
        if not cut_slot:
            return None, plan
        namespace: dict[str, Any] = {}
        exec(compile("\n".join(lines), f"<fuzzy rules of {id(self):x}>", "exec"), {"min": min, "max": max}, namespace)
        return namespace["_cuts"], plan

    def _evaluate_row(self, x: Mapping[str, float]) -> dict[str, float]:
        """One input row in pure Python, with exactly the numpy path's arithmetic (small batches)."""
        if self._row_cuts is not None:
            m: list[float] = []
            for lb, ant in self._antecedents.items():
                v = min(max(x[lb], ant.lo), ant.hi)
                for mf in ant.term_lists.values():
                    m.append(_interp1(v, ant.universe_list, mf))
            cut_values = self._row_cuts(m)
            return {clabel: (_centroid_row(con, present, [cut_values[j] for j in slots]) if present else math.nan)
                    for clabel, con, present, slots in self._row_plan}
        mu: dict[tuple[str, str], float] = {}
        for lb, ant in self._antecedents.items():
            v = min(max(x[lb], ant.lo), ant.hi)
            for tl, mf in ant.term_lists.items():
                mu[(lb, tl)] = _interp1(v, ant.universe_list, mf)
        cuts: dict[tuple[str, str], float] = {}
        for rule in self._rules:
            firing = rule.scalar_expr(mu)  # type: ignore[misc]
            for clabel, tlabel, weight in rule.consequents:
                value = firing * weight
                key = (clabel, tlabel)
                cuts[key] = max(value, cuts[key]) if key in cuts else value
        out: dict[str, float] = {}
        for clabel, con in self._consequents.items():
            present = [i for i, tl in enumerate(con.term_labels) if (clabel, tl) in cuts]
            if not present:
                out[clabel] = math.nan
                continue
            out[clabel] = _centroid_row(con, present, [cuts[(clabel, con.term_labels[i])] for i in present])
        return out

    @property
    def input_labels(self) -> tuple[str, ...]:
        return tuple(self._antecedents)

    @property
    def output_labels(self) -> tuple[str, ...]:
        return tuple(self._consequents)

    def __call__(self, inputs: Mapping[str, ArrayOrScalar]) -> dict[str, Any]:
        missing = [lb for lb in self._antecedents if lb not in inputs]
        if missing:
            raise ValueError(f"missing fuzzy input(s): {', '.join(missing)}")
        unknown = [lb for lb in inputs if lb not in self._antecedents]
        if unknown:
            raise ValueError(f"unknown fuzzy input(s): {', '.join(unknown)}; expected {', '.join(self._antecedents)}")
        arrays = {lb: np.asarray(inputs[lb], dtype=np.float64) for lb in self._antecedents}
        if self._scalar_ok:
            small = self._call_small(arrays)
            if small is not None:
                return small
        for lb, a in arrays.items():
            if not np.all(np.isfinite(a)):
                raise ValueError(f"fuzzy input {lb!r}: non-finite value (NaN or inf)")
        scalar = all(a.ndim == 0 for a in arrays.values())
        try:
            bcast = np.broadcast_arrays(*arrays.values())
        except ValueError as e:
            raise ValueError(f"fuzzy inputs do not broadcast together: {e}") from None
        shape = bcast[0].shape
        flat = {lb: b.reshape(-1) for lb, b in zip(arrays, bcast, strict=True)}
        n = int(np.prod(shape)) if shape else 1
        outs = {lb: np.empty(n, dtype=np.float64) for lb in self._consequents}
        for start in range(0, n, _CHUNK_ROWS):
            stop = min(n, start + _CHUNK_ROWS)
            block = self._evaluate_block({lb: v[start:stop] for lb, v in flat.items()})
            for lb, v in block.items():
                outs[lb][start:stop] = v
        if scalar:
            return {lb: float(v[0]) for lb, v in outs.items()}
        return {lb: v.reshape(shape) for lb, v in outs.items()}

    # ------------------------------------------------------------------ internals

    def _call_small(self, arrays: Mapping[str, FloatArray]) -> dict[str, Any] | None:
        """Inputs of one common shape with at most ``_SMALL_ROWS`` elements: the per-row path
        without numpy's per-call overhead (the daemon's case); None for anything else."""
        shape = None
        for a in arrays.values():
            if shape is None:
                shape = a.shape
            elif a.shape != shape:
                return None
        if shape is None:
            return None
        n = math.prod(shape)
        if n > _SMALL_ROWS:
            return None
        lists = {lb: a.ravel().tolist() for lb, a in arrays.items()}
        for lb, values in lists.items():
            for v in values:
                if not math.isfinite(v):
                    raise ValueError(f"fuzzy input {lb!r}: non-finite value (NaN or inf)")
        rows = [self._evaluate_row({lb: v[r] for lb, v in lists.items()}) for r in range(n)]
        if not shape:
            return rows[0] if rows else {lb: math.nan for lb in self._consequents}
        return {lb: np.array([row[lb] for row in rows], dtype=np.float64).reshape(shape) for lb in self._consequents}

    def _evaluate_block(self, inputs: Mapping[str, FloatArray]) -> dict[str, FloatArray]:
        rows = next(iter(inputs.values())).shape[0]
        if rows <= _SMALL_ROWS and self._scalar_ok:
            out = {lb: np.empty(rows) for lb in self._consequents}
            for r in range(rows):
                for lb, v in self._evaluate_row({k: float(x[r]) for k, x in inputs.items()}).items():
                    out[lb][r] = v
            return out
        mu: dict[tuple[str, str], FloatArray] = {}
        for lb, ant in self._antecedents.items():
            x = np.clip(inputs[lb], ant.lo, ant.hi)
            for tl, mf in ant.term_mfs.items():
                mu[(lb, tl)] = np.interp(x, ant.universe, mf)
        rows = next(iter(inputs.values())).shape[0]
        cuts: dict[tuple[str, str], Any] = {}
        for rule in self._rules:
            firing = rule.expr(mu)
            if firing.shape != (rows,):
                firing = np.broadcast_to(firing, (rows,))
            for clabel, tlabel, weight in rule.consequents:
                value = firing * weight
                key = (clabel, tlabel)
                if key in cuts:
                    acc = self._consequents[clabel].accumulate
                    cuts[key] = np.asarray(acc(value, cuts[key]), dtype=np.float64)
                else:
                    cuts[key] = value
        result: dict[str, FloatArray] = {}
        for clabel, con in self._consequents.items():
            present = [i for i, tl in enumerate(con.term_labels) if (clabel, tl) in cuts]
            if not present:
                result[clabel] = np.full(rows, np.nan)
                continue
            c = np.empty((rows, len(present)))
            for j, i in enumerate(present):
                c[:, j] = cuts[(clabel, con.term_labels[i])]
            mfs = con.term_mfs[present]
            if con.method == "centroid":
                result[clabel] = _centroid_fast(con.universe, mfs, c, [con.runs[i] for i in present],
                                                [con.supports[i] for i in present], con.weights)
            else:
                result[clabel] = _defuzz_dense(con.universe, mfs, c, con.method)
        return result


def _interp1(x: float, xp: list[float], fp: list[float]) -> float:
    """``np.interp`` for one point, same arithmetic (numpy's compiled_base interp)."""
    if x <= xp[0]:
        return fp[0]
    if x >= xp[-1]:
        return fp[-1]
    j = bisect_right(xp, x) - 1
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


def _centroid_row(con: _Consequent, present: list[int], c: list[float]) -> float:
    """:func:`_centroid_fast` for one row in plain Python; identical operations and order.

    Exactly the same floating-point operations as the batch path, minus those that cannot
    change the result: grid points outside every present term's support (they add +0.0 to
    the sequential sums), terms that are zero at both ends of a refined segment (their
    clipped line is 0.0 there, never above the running maximum) and the end points of a
    refined segment (overwritten by the grid values).
    """
    u = con.universe_list
    ya = np.zeros(len(u))
    any_positive = False
    ulo, uhi = len(u), 0
    for ci, i in zip(c, present, strict=True):
        lo, hi = con.supports[i]
        if hi > lo:
            seg = ya[lo:hi]
            np.maximum(seg, np.minimum(con.term_mfs[i, lo:hi], ci), out=seg)
            any_positive = any_positive or ci > 0.0   # min(mf, c) > 0 on the support iff c > 0
            ulo, uhi = min(ulo, lo), max(uhi, hi)
    if not any_positive:
        return math.nan
    # Sequential sums (cumsum) over the non-zero span: the zeros around it add exactly +0.0.
    ys_span = ya[ulo:uhi]
    total_area = float(np.cumsum(ys_span * con.weight_arrays[0][ulo:uhi])[-1])
    total_moment = float(np.cumsum(ys_span * con.weight_arrays[1][ulo:uhi])[-1])
    # crossings of positive cuts, grouped by segment
    cells: dict[int, list[float]] = {}
    for ci, i in zip(c, present, strict=True):
        if not ci > 0.0:
            continue
        m = con.term_lists[i]
        for s, e, rising, vals in con.run_lists[i]:
            n = e - s + 1
            cnt = bisect_left(vals, ci) if rising else n - bisect_left(vals, ci)
            if 0 < cnt < n:
                k = s + cnt - 1
                m0 = m[k]
                cells.setdefault(k, []).append(u[k] + (ci - m0) * (u[k + 1] - u[k]) / (m[k + 1] - m0))
    if not cells:
        return total_moment / max(total_area, _EPS)
    d_area_sum = 0.0
    d_moment_sum = 0.0
    ntl = len(present)
    for k in sorted(cells):
        uk, uk1 = u[k], u[k + 1]
        pts = sorted(cells[k])
        xs = [uk, *pts, *([uk1] * (ntl - len(pts))), uk1]
        last = len(xs) - 1
        gy1, gy2 = float(ya[k]), float(ya[k + 1])
        ys = [0.0] * len(xs)
        for ci, i in zip(c, present, strict=True):
            m = con.term_lists[i]
            a0 = m[k]
            if a0 == 0.0 and m[k + 1] == 0.0:
                continue
            slope = con.slope_lists[i][k]
            for p in range(1, last):
                v = a0 + (xs[p] - uk) * slope
                v = v if v < ci else ci
                if v > ys[p]:
                    ys[p] = v
        ys[0] = gy1
        ys[last] = gy2
        sa = 0.0
        sm = 0.0
        for p in range(last):
            sdx = xs[p + 1] - xs[p]
            sy1, sy2 = ys[p], ys[p + 1]
            area = 0.5 * sdx * (sy1 + sy2)
            sa += area
            sm += sdx * sdx * (sy2 + 0.5 * sy1) / 3.0 + xs[p] * area
        gdx = uk1 - uk
        garea = 0.5 * gdx * (gy1 + gy2)
        gmoment = gdx * gdx * (gy2 + 0.5 * gy1) / 3.0 + uk * garea
        d_area_sum += sa - garea
        d_moment_sum += sm - gmoment
    total_area = total_area + d_area_sum
    total_moment = total_moment + d_moment_sum
    return total_moment / max(total_area, _EPS)


_EPS = float(np.finfo(float).eps)


def compile_system(system: Any) -> CompiledSystem:
    """Compile a scikit-fuzzy ``ControlSystem`` into a vectorised evaluator.

    Parameters
    ----------
    system : skfuzzy.control.ControlSystem
        Antecedents/consequents with any sampled membership functions (trimf,
        trapmf, gaussmf, arbitrary arrays), rules with AND / OR / NOT and optional
        consequent weights, defuzzification by centroid, bisector, mom, som or lom.

    Returns
    -------
    CompiledSystem
        ``evaluate({"antecedent_label": array, ...}) -> {"consequent_label": array}``.
    """
    return CompiledSystem(system)


# ----------------------------------------------------------------------------- defuzzification


def _crossings(u: FloatArray, mfs: FloatArray, c: FloatArray) -> tuple[npt.NDArray[np.bool_], FloatArray]:
    """Where each term's membership crosses its cut, per row (skfuzzy ``_interp_universe_fast``).

    Returns ``cross`` (rows, T, U-1) and ``x`` (rows, T, U-1): the crossing abscissa of
    each segment (meaningful where ``cross``).
    """
    cc = c[:, :, None]
    above = np.where(cc == 0.0, mfs[None] > 0.0, mfs[None] >= cc)
    cross = above[:, :, 1:] != above[:, :, :-1]
    m0 = mfs[None, :, :-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = u[:-1] + (cc - m0) * (u[1:] - u[:-1]) / (mfs[None, :, 1:] - m0)
    return cross, x


def _monotone_runs(mf: FloatArray) -> tuple[tuple[int, int, bool], ...]:
    """Split a sampled membership into maximal monotone runs of segments.

    Each run (start, end, rising) covers points start..end; flat segments join the run
    they are in. A cut level crosses a monotone run at most once, so crossings can be
    found with one ``searchsorted`` per run instead of a scan of the whole universe.
    """
    d = np.diff(mf)
    runs: list[tuple[int, int, bool]] = []
    start, direction = 0, 0  # 0: undecided (flat so far), +1 rising, -1 falling
    for k, dk in enumerate(d):
        sgn = 1 if dk > 0 else (-1 if dk < 0 else 0)
        if sgn and direction and sgn != direction:
            runs.append((start, k, direction > 0))
            start, direction = k, sgn
        elif sgn and not direction:
            direction = sgn
    runs.append((start, mf.size - 1, direction >= 0))
    return tuple(runs)


def _run_crossings(mfs: FloatArray, c: FloatArray,
                   runs: list[tuple[tuple[int, int, bool], ...]]) -> tuple[IntArray, IntArray, IntArray]:
    """(row, term, segment) of every crossing of a positive cut, as skfuzzy's ``_interp_universe_fast``.

    skfuzzy marks points ``mf >= c`` and takes the segments where that test changes;
    within a monotone run it changes at most once, so one ``searchsorted`` finds it.
    """
    rs: list[IntArray] = []
    ts: list[IntArray] = []
    ks: list[IntArray] = []
    for t, term_runs in enumerate(runs):
        ct = c[:, t]
        # A zero cut adds points only at the feet of the term (on grid points, to within
        # one ulp): they change no trapezoid sum, so the centroid ignores them.
        positive = ct > 0.0
        for s, e, rising in term_runs:
            vals = mfs[t, s:e + 1]
            n = vals.size
            if rising:
                cnt = np.searchsorted(vals, ct, side="left")            # points with mf < c come first
            else:
                cnt = n - np.searchsorted(vals[::-1], ct, side="left")  # points with mf >= c come first
            hit = np.nonzero((cnt > 0) & (cnt < n) & positive)[0]
            if hit.size:
                rs.append(hit)
                ts.append(np.full(hit.size, t))
                ks.append(s + cnt[hit] - 1)
    if not rs:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty, empty
    return np.concatenate(rs), np.concatenate(ts), np.concatenate(ks)


def _trapezoid_weights(u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Weights w_a, w_m with area = y @ w_a and first moment = y @ w_m for a piecewise-linear y on u.

    Per segment: area = dx (y1 + y2) / 2, moment*area = dx^2 (y2 + y1/2) / 3 + x1 * area,
    the sums skfuzzy's ``centroid`` forms segment by segment.
    """
    dx = u[1:] - u[:-1]
    wa = np.zeros_like(u)
    wm = np.zeros_like(u)
    wa[:-1] += 0.5 * dx
    wa[1:] += 0.5 * dx
    wm[:-1] += dx * dx / 6.0 + u[:-1] * 0.5 * dx
    wm[1:] += dx * dx / 3.0 + u[:-1] * 0.5 * dx
    return wa, wm


def _support(mf: FloatArray) -> tuple[int, int]:
    nz = np.nonzero(mf > 0)[0]
    return (int(nz[0]), int(nz[-1]) + 1) if nz.size else (0, 0)


def _centroid_fast(u: FloatArray, mfs: FloatArray, c: FloatArray,
                   runs: list[tuple[tuple[int, int, bool], ...]],
                   supports: list[tuple[int, int]], weights: FloatArray) -> FloatArray:
    """Centroid on skfuzzy's upsampled universe, refined only where crossings occur.

    ``u`` (U,), ``mfs`` (T, U) term memberships, ``c`` (rows, T) cut levels.
    """
    rows = c.shape[0]
    # Output mf on the grid, stored transposed (U, rows): every operation below runs over
    # contiguous rows, and only over each term's support.
    yt = np.zeros((u.size, rows))
    ct = np.ascontiguousarray(c.T)                                      # (T, rows)
    for i, (lo, hi) in enumerate(supports):
        if hi > lo:
            seg = yt[lo:hi]
            np.maximum(seg, np.minimum(mfs[i, lo:hi, None], ct[i]), out=seg)
    # Column sums accumulate grid point by grid point: each row's result does not depend on
    # how many rows share the batch (a live sample and its replay agree bit for bit).
    # (cumsum accumulates strictly in order, whatever the array shape; ``sum`` would switch
    # to pairwise summation for a single row)
    total_area = np.cumsum(yt * weights[:, 0:1], axis=0)[-1]
    total_moment = np.cumsum(yt * weights[:, 1:2], axis=0)[-1]
    y = yt.T
    r, t, k = _run_crossings(mfs, c, runs)
    if r.size:
        # Crossing abscissae, only where they exist (skfuzzy's formula, same operation order).
        m0 = mfs[t, k]
        xc = u[k] + (c[r, t] - m0) * (u[k + 1] - u[k]) / (mfs[t, k + 1] - m0)
        # Group by (row, segment): each refined cell holds u_k, its crossings (sorted), u_{k+1}.
        cell = r * (u.size - 1) + k
        order = np.argsort(cell, kind="stable")
        cell, xc = cell[order], xc[order]
        starts = np.empty(cell.size, dtype=bool)                       # cells are sorted: group runs
        starts[0] = True
        np.not_equal(cell[1:], cell[:-1], out=starts[1:])
        first = np.flatnonzero(starts)
        uniq = cell[first]
        counts = np.diff(np.append(first, cell.size))
        ntl = mfs.shape[0]
        pts = np.full((uniq.size, ntl), np.nan)
        slot = np.arange(cell.size) - np.repeat(first, counts)
        pts[np.repeat(np.arange(uniq.size), counts), slot] = xc
        pts.sort(axis=1)                                                # NaN padding sorts last
        rr = uniq // (u.size - 1)
        kk = uniq % (u.size - 1)
        uk, uk1 = u[kk], u[kk + 1]
        pts = np.where(np.isnan(pts), uk1[:, None], pts)                # padding: zero-width at the end
        xs = np.concatenate([uk[:, None], pts, uk1[:, None]], axis=1)    # (N, T+2)
        # Output mf at those points: max_t min(c_t, linear interpolation of mf_t on the segment).
        dxs = xs - uk[:, None]                                          # (N, P)
        ys = np.zeros_like(xs)
        for i in range(mfs.shape[0]):
            a0 = mfs[i, kk]
            slope = (mfs[i, kk + 1] - a0) / (uk1 - uk)
            np.maximum(ys, np.minimum(c[rr, i][:, None], a0[:, None] + dxs * slope[:, None]), out=ys)
        ys[:, 0] = y[rr, kk]                                            # exact grid end values
        ys[:, -1] = y[rr, kk + 1]
        sdx = xs[:, 1:] - xs[:, :-1]
        sy1, sy2 = ys[:, :-1], ys[:, 1:]
        sarea = 0.5 * sdx * (sy1 + sy2)
        smoment = sdx * sdx * (sy2 + 0.5 * sy1) / 3.0 + xs[:, :-1] * sarea
        gy1, gy2 = y[rr, kk], y[rr, kk + 1]
        gdx = uk1 - uk
        garea = 0.5 * gdx * (gy1 + gy2)
        gmoment = gdx * gdx * (gy2 + 0.5 * gy1) / 3.0 + uk * garea
        total_area = total_area + np.bincount(rr, weights=sarea.sum(axis=1) - garea, minlength=rows)
        total_moment = total_moment + np.bincount(rr, weights=smoment.sum(axis=1) - gmoment, minlength=rows)

    out = total_moment / np.maximum(total_area, np.finfo(float).eps)
    # skfuzzy: sum of the upsampled output membership == 0 -> EmptyMembershipError -> undefined.
    # A crossing at a cut c > 0 implies a grid point with membership >= c, so the grid decides.
    out[~np.any(y > 0, axis=1)] = np.nan
    return np.asarray(out, dtype=np.float64)


def _upsampled(u: FloatArray, mfs: FloatArray, c: FloatArray) -> tuple[FloatArray, FloatArray]:
    """skfuzzy's upsampled universe per row (sorted, with duplicates) and the output mf on it.

    Duplicates are kept (zero-width segments); callers that care mark them with
    :func:`_dup_mask`. Shapes: (rows, P) with P = (U-1)(T+1)+1.
    """
    rows, t = c.shape
    cross, xc = _crossings(u, mfs, c)
    cand = np.where(cross, xc, -np.inf)                                  # (rows, T, U-1)
    cand = np.sort(np.moveaxis(cand, 1, 2), axis=2)                      # (rows, U-1, T)
    cand = np.where(np.isneginf(cand), u[:-1][None, :, None], cand)
    grid = np.broadcast_to(u[:-1][None, :, None], (rows, u.size - 1, 1))
    body = np.concatenate([grid, cand], axis=2).reshape(rows, -1)
    xs = np.concatenate([body, np.full((rows, 1), u[-1])], axis=1)
    ys = np.zeros_like(xs)
    for i in range(t):
        np.maximum(ys, np.minimum(c[:, i:i + 1], np.interp(xs, u, mfs[i])), out=ys)
    return xs, ys


def _dup_mask(xs: FloatArray) -> npt.NDArray[np.bool_]:
    """True where a point repeats the previous one (what ``np.union1d`` would drop)."""
    dup = np.zeros(xs.shape, dtype=bool)
    dup[:, 1:] = xs[:, 1:] == xs[:, :-1]
    return dup


def _defuzz_dense(u: FloatArray, mfs: FloatArray, c: FloatArray, method: str) -> FloatArray:
    xs, ys = _upsampled(u, mfs, c)
    rows = xs.shape[0]
    keep = ~_dup_mask(xs)
    if method in ("mom", "som", "lom"):
        ymax = np.max(np.where(keep, ys, -np.inf), axis=1, keepdims=True)
        at_max = keep & (ys == ymax)
        if method == "mom":
            return np.asarray(np.sum(np.where(at_max, xs, 0.0), axis=1) / np.sum(at_max, axis=1), dtype=np.float64)
        if method == "som":
            return np.asarray(np.min(np.where(at_max, xs, np.inf), axis=1), dtype=np.float64)
        return np.asarray(np.max(np.where(at_max, xs, -np.inf), axis=1), dtype=np.float64)

    # bisector, replicating skfuzzy.defuzzify.bisector on the de-duplicated grid.
    x1, x2 = xs[:, :-1], xs[:, 1:]
    y1, y2 = ys[:, :-1], ys[:, 1:]
    width = x2 != x1                                          # zero-width: duplicates (absent in skfuzzy)
    nondeg = width & ~((y1 == 0.0) & (y2 == 0.0))
    area = np.where(nondeg, np.where(y1 == y2, (x2 - x1) * y1, 0.5 * (x2 - x1) * (y1 + y2)), 0.0)
    cum = np.cumsum(area, axis=1)
    accum = np.where(nondeg, cum, 0.0)                        # skfuzzy keeps 0 for degenerate segments
    total = cum[:, -1]
    out = np.full(rows, np.nan)
    ok = np.sum(np.where(keep, ys, 0.0), axis=1) != 0          # skfuzzy: mfx.sum() == 0 -> empty
    half = total / 2.0
    hit = accum >= half[:, None]
    hit &= nondeg
    idx = np.argmax(hit, axis=1)
    ok &= hit[np.arange(rows), idx]
    # Previous segment in skfuzzy's (de-duplicated) order: the last segment before idx with width.
    seg = np.arange(x1.shape[1])
    last_width = np.maximum.accumulate(np.where(width, seg[None, :], -1), axis=1)
    prev = np.where(idx > 0, last_width[np.arange(rows), np.maximum(idx - 1, 0)], -1)
    sub_prev = np.where(prev >= 0, accum[np.arange(rows), np.maximum(prev, 0)], 0.0)
    sub = half - sub_prev
    a = np.arange(rows)
    xa, xb, ya, yb = x1[a, idx], x2[a, idx], y1[a, idx], y2[a, idx]
    d = xb - xa
    with np.errstate(divide="ignore", invalid="ignore"):
        rect = sub / ya + xa
        tri_up = xa + np.sqrt(2.0 * sub * d / yb)
        tri_down = xb - np.sqrt(d * d - (2.0 * sub * d / ya))
        m = (yb - ya) / d
        trap = xa - (ya - np.sqrt(ya * ya + 2.0 * m * sub)) / m
    val = np.where(ya == yb, rect, np.where((ya == 0.0) & (yb != 0.0), tri_up,
                                            np.where((yb == 0.0) & (ya != 0.0), tri_down, trap)))
    out[ok] = val[ok]
    return out
