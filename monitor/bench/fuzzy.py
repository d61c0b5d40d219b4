"""Compiled fuzzy engine vs scikit-fuzzy's ControlSystemSimulation, side by side.

For each system (the EI's Table I, the GI's Table II) both evaluators get the same
random inputs in one run; the report gives the time per evaluation of each, their
ratio, and the worst disagreement (must be < 1e-6). Batch: the compiled evaluator
on one array of ``--batch`` inputs; scalar: one call per input (the daemon's case).

    slipmon bench fuzzy            # or: python -m monitor.bench.fuzzy
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from monitor.argtypes import positive_int

__all__ = ["add_arguments", "run", "main"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--batch", type=positive_int, default=100_000, help="inputs per compiled batch (default: 100000)")
    p.add_argument("--reference", type=positive_int, default=300, help="skfuzzy evaluations timed (default: 300)")
    p.add_argument("--repeat", type=positive_int, default=5, help="best of this many repeats (default: 5)")
    p.add_argument("--json", action="store_true")


def _best(fn: Callable[[], Any], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _systems() -> dict[str, tuple[Any, tuple[str, ...], float]]:
    from monitor.indicators.encoder import EI_INPUTS
    from monitor.indicators.systems import ENCODER_RULES, GYRO_RULES, build_system

    small, large = (0.0, 0.0, 0.2), (0.05, 0.4, 0.4)
    return {
        "encoder (Table I)": (build_system(EI_INPUTS, ENCODER_RULES, small, large), EI_INPUTS, 0.5),
        "gyro (Table II)": (build_system(("front", "center", "rear"), GYRO_RULES, small, large),
                            ("front", "center", "rear"), 0.5),
    }


def run(args: argparse.Namespace) -> int:
    from skfuzzy import control as ctrl

    from monitor.fuzzy import compile_system

    rng = np.random.default_rng(0)
    results = []
    for name, (system, labels, top) in _systems().items():
        evaluate = compile_system(system)
        x = {lb: rng.uniform(0.0, top, args.batch) for lb in labels}
        sim = ctrl.ControlSystemSimulation(system, cache=False)
        n_ref = args.reference

        def reference(sim: Any = sim, x: dict[str, Any] = x, n_ref: int = n_ref,
                      labels: tuple[str, ...] = labels) -> list[float]:
            out = []
            for i in range(n_ref):
                for lb in labels:
                    sim.input[lb] = x[lb][i]
                sim.compute()
                out.append(sim.output["confidence"])
            return out

        ref_values = np.array(reference())
        t_ref = _best(reference, max(1, args.repeat // 2)) / n_ref
        batch_out = evaluate(x)["confidence"]
        t_batch = _best(functools.partial(evaluate, x), args.repeat) / args.batch
        n_scalar = min(2000, args.batch)

        def scalar(evaluate: Any = evaluate, x: dict[str, Any] = x, n: int = n_scalar,
                   labels: tuple[str, ...] = labels) -> None:
            for i in range(n):
                evaluate({lb: float(x[lb][i]) for lb in labels})

        t_scalar = _best(scalar, args.repeat) / n_scalar
        err = float(np.max(np.abs(batch_out[:n_ref] - ref_values)))
        results.append({"system": name, "skfuzzy_s_per_eval": t_ref, "compiled_batch_s_per_eval": t_batch,
                        "compiled_scalar_s_per_call": t_scalar, "batch_speedup": t_ref / t_batch,
                        "scalar_speedup": t_ref / t_scalar, "max_abs_difference": err, "batch": args.batch})
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for r in results:
            print(f"{r['system']}: skfuzzy {r['skfuzzy_s_per_eval'] * 1e3:.3f} ms/eval | compiled batch "
                  f"{r['compiled_batch_s_per_eval'] * 1e6:.2f} us/eval ({r['batch_speedup']:.0f}x) | compiled "
                  f"scalar {r['compiled_scalar_s_per_call'] * 1e6:.0f} us/call ({r['scalar_speedup']:.1f}x) | "
                  f"max |diff| {r['max_abs_difference']:.1e}")
    return 0 if all(r["max_abs_difference"] < 1e-6 for r in results) else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m monitor.bench.fuzzy", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
