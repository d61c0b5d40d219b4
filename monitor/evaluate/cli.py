"""``slipmon evaluate``, ``slipmon simulate``, ``slipmon import-borealtc``: thin wrappers."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["register"]


def _evaluate(args: argparse.Namespace) -> int:
    from monitor.config import load_rover, load_soil
    from monitor.evaluate.core import evaluate_log, format_table

    rover = load_rover(args.rover) if args.rover else None
    soil = load_soil(args.soil) if args.soil else None
    ev = evaluate_log(
        args.log,
        rover,
        soil,
        keep_values=bool(args.report),
        progress=not args.no_progress and sys.stderr.isatty(),
    )
    if args.report:
        from monitor.evaluate.report import render_report

        render_report(ev, Path(args.report))
    if args.json:
        print(json.dumps(ev.to_dict(), indent=None, sort_keys=True))
    else:
        print(format_table(ev))
        if args.report:
            print(f"report: {Path(args.report) / 'report.md'}")
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from monitor.logs.io import write_log
    from monitor.sim.scenario import load_scenario, shipped_scenarios
    from monitor.sim.world import run_metadata, simulate

    if args.list:
        print("\n".join(shipped_scenarios()))
        return 0
    if not args.scenario or not args.output:
        raise ValueError("give SCENARIO and -o LOG (or --list)")
    sc = load_scenario(args.scenario)
    if args.seed is not None:
        from dataclasses import replace

        sc = replace(sc, seed=args.seed)
    run = simulate(sc)
    n = write_log(args.output, run.messages(), run_metadata(run))
    aws_pct = 100.0 * float(run.aws.mean()) if run.aws.size else 0.0
    print(
        f"{args.output}: scenario {sc.name}, {run.duration_s:.1f} s, {n} messages, "
        f"ground-truth AWS {aws_pct:.1f} % of the time, stalled {100.0 * float(run.stalled.mean()):.1f} %"
    )
    return 0


def _import_borealtc(args: argparse.Namespace) -> int:
    from monitor.logs.borealtc import find_runs, import_run

    base = Path(args.dataset)
    out = Path(args.output)
    runs = find_runs(base)
    if args.terrain:
        runs = [r for r in runs if r.terrain in args.terrain]
    if not runs:
        raise ValueError(f"{base}: no BorealTC runs found (expected <TERRAIN>/pro_XX.csv + imu_XX.csv)")
    out.mkdir(parents=True, exist_ok=True)
    per_terrain: dict[str, list[tuple[float, dict[str, dict[str, float]]]]] = {}
    for r in runs:
        path = out / f"borealtc_{r.terrain.lower()}_{r.run}.mcap"
        n = import_run(r, path, rover=args.rover, soil=args.soil)
        line = f"{path}: {r.terrain} run {r.run}, {n} messages"
        if args.evaluate:
            from monitor.evaluate.core import evaluate_log

            ev = evaluate_log(path)
            per_terrain.setdefault(r.terrain, []).append((ev.duration_s, ev.rates))
            line += "; flagged % " + ", ".join(f"{k} {v['flagged_pct']:.1f}" for k, v in ev.rates.items())
        print(line)
    if args.evaluate:
        print("\nflag rates per terrain (time-weighted over its runs), % of the time:")
        print("| terrain | runs | time s | GI flagged | CI flagged | OR flagged | GI unknown | CI unknown |")
        print("|---|---|---|---|---|---|---|---|")
        for terrain, rows in sorted(per_terrain.items()):
            tot = sum(d for d, _ in rows)

            def avg(name: str, key: str, rows: Any = rows, tot: float = tot) -> float:
                return float(sum(d * rt[name][key] for d, rt in rows)) / tot

            print(
                f"| {terrain} | {len(rows)} | {tot:.0f} | {avg('gyro', 'flagged_pct'):.1f} | "
                f"{avg('current', 'flagged_pct'):.1f} | {avg('fused', 'flagged_pct'):.1f} | "
                f"{avg('gyro', 'unknown_pct'):.1f} | {avg('current', 'unknown_pct'):.1f} |"
            )
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("evaluate", help="replay a log through the AWS monitor and score it against ground truth")
    p.add_argument("log", help="MCAP log (slipmon simulate / slipmon import-borealtc)")
    p.add_argument("--json", action="store_true", help="print one machine-readable JSON object")
    p.add_argument("--report", metavar="DIR", help="write report.md and PNG plots (like the paper's Fig. 12/14)")
    p.add_argument("--rover", help="rover config (default: the one stored in the log)")
    p.add_argument("--soil", help="soil config (default: the one stored in the log)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_evaluate)

    p = sub.add_parser("simulate", help="run a terramechanics world scenario and write an MCAP log")
    p.add_argument("scenario", nargs="?", help="scenario name (configs/scenarios) or TOML path")
    p.add_argument("-o", "--output", help="output MCAP log")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios")
    p.set_defaults(func=_simulate)

    p = sub.add_parser("import-borealtc", help="convert BorealTC CSV runs (Husky) into MCAP logs")
    p.add_argument("dataset", help="the borealtc folder (with <TERRAIN>/pro_XX.csv, imu_XX.csv)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--terrain", action="append", help="only this terrain (repeatable)")
    p.add_argument("--rover", default="husky", help="rover config (default husky)")
    p.add_argument("--soil", default=None, help="soil config for every run (default: per terrain, docs/logs.md)")
    p.add_argument("--evaluate", action="store_true", help="also evaluate each run; print flag rates per terrain")
    p.set_defaults(func=_import_borealtc)
