"""``slipmon rover NAME``: show a rover config as the indicators see it."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser("rover", help="show a rover config: wheels, motors, indicator applicability, I_max")
    p.add_argument("rover", help="rover config name (fluffy, husky) or path")
    p.add_argument("--soil", default="dry_sand", help="soil for the current indicator's I_max (default: dry_sand)")
    p.add_argument("--pitch-deg", type=float, default=0.0, help="pitch for I_max (default: 0)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd)


def _cmd(args: argparse.Namespace) -> int:
    from monitor.config import load_rover, load_soil
    from monitor.indicators import CurrentIndicator, EncoderIndicator, GyroIndicator

    rover, soil = load_rover(args.rover), load_soil(args.soil)
    ei, gi, ci = EncoderIndicator(rover), GyroIndicator(rover), CurrentIndicator(rover, soil)
    imax: Any = ci.max_traction_current_a(math.radians(args.pitch_deg)) if ci.applicable else []
    info = {
        "rover": rover.name,
        "soil": soil.name,
        "wheels": [{"id": w.id, "side": w.side, "axle": w.axle, "motor": w.motor, "radius_m": w.radius_m,
                    "load_fraction": w.load_fraction, "steerable": w.steerable,
                    "current_indicator": w.current_indicator} for w in rover.wheels],
        "indicators": {
            "encoder": {"applicable": ei.applicable, "reason": ei.not_applicable_reason},
            "gyro": {"applicable": gi.applicable, "reason": gi.not_applicable_reason, "pairs": list(gi.pairs)},
            "current": {"applicable": ci.applicable, "reason": ci.not_applicable_reason,
                        "i_max_a": dict(zip(ci.motor_ids, [float(x) for x in imax], strict=True))},
        },
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"rover {rover.name}: {rover.description}")
    print(f"  mass {rover.mass_kg} kg, track {rover.track_width_m} m (Eq. 1 uses {rover.effective_track_width_m} m), "
          f"wheel period {rover.sample_period_s} s")
    for w in rover.wheels:
        print(f"  wheel {w.id:<3} {w.side:<5} {w.axle:<6} motor {w.motor:<5} R {w.radius_m} m  "
              f"load {w.load_fraction:.2f}"
              f"{'  steerable' if w.steerable else ''}{'' if w.current_indicator else '  (excluded from CI)'}")
    for name, d in info["indicators"].items():  # type: ignore[attr-defined]
        state = "applicable" if d["applicable"] else f"NOT APPLICABLE: {d['reason']}"
        print(f"  {name} indicator: {state}")
    if ci.applicable:
        print(f"  I_max on {soil.name} at pitch {args.pitch_deg:g} deg: "
              + ", ".join(f"{m} {i:.3f} A" for m, i in zip(ci.motor_ids, imax, strict=True)))
    return 0
