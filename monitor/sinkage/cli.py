"""``slipmon sinkage IMAGE --calib CALIB.toml`` and ``slipmon evaluate-sinkage DIR``."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["register"]


def _sinkage(args: argparse.Namespace) -> int:
    import cv2

    from monitor.cli import CliError
    from monitor.sinkage.calibration import load_calibration
    from monitor.sinkage.estimator import VisualSinkageEstimator, decode_image

    calib = load_calibration(args.calib)
    if args.method:
        calib = calib.with_settings(method=args.method)
    est = VisualSinkageEstimator(calib)  # ConfigError (a ValueError) -> one line, exit 2
    path = Path(args.image)
    try:
        payload = path.read_bytes()
    except OSError as e:
        raise CliError(f"cannot read {path}: {e.strerror or e}") from e
    img, why = decode_image(payload)
    if img is None:
        raise CliError(f"{path}: {why}")
    estimate, analysis = est.analyse(img, travel_direction=-1 if args.reverse else 1)
    if args.debug_image:
        if img is None or img.dtype != "uint8":
            raise CliError(f"no debug image: {estimate.reason}")
        from monitor.sinkage.debug import draw_debug

        out = draw_debug(img, est, estimate, analysis, -1 if args.reverse else 1)
        if not cv2.imwrite(str(args.debug_image), out):
            raise CliError(f"cannot write {args.debug_image}")
    if args.json:
        print(json.dumps(estimate.to_dict(), indent=2))
    elif not estimate.level.usable:
        print(f"slipmon sinkage: {estimate.level.name}: {estimate.reason}", file=sys.stderr)
    else:

        def fmt(x: float | None, scale: float = 1.0, unit: str = "") -> str:
            return "-" if x is None else f"{x * scale:.4g}{unit}"

        print(f"level           {estimate.level.name}")
        if estimate.reason:
            print(f"reason          {estimate.reason}")
        print(f"sinkage_m       {fmt(estimate.sinkage_m)}  ({fmt(estimate.sinkage_m, 1e3, ' mm')})")
        print(
            f"entry_angle_rad {fmt(estimate.entry_angle_rad)}  "
            f"({fmt(estimate.entry_angle_rad, 180 / math.pi, ' deg')})"
        )
        print(
            f"exit_angle_rad  {fmt(estimate.exit_angle_rad)}  "
            f"({fmt(estimate.exit_angle_rad, 180 / math.pi, ' deg')})"
        )
        print(f"confidence      {estimate.confidence:.3f}")
    return 0 if estimate.level.usable else 1


def _evaluate(args: argparse.Namespace) -> int:
    from monitor.sinkage.evaluate import (
        evaluate_directory,
        format_confidence_table,
        format_table,
        score_by_confidence,
        score_frames,
    )

    frames = evaluate_directory(args.directory, method=args.method)
    scores = score_frames(frames)
    by_conf = score_by_confidence(frames)
    if args.json:
        print(
            json.dumps(
                {
                    "scores": [s.to_dict() for s in scores],
                    "by_confidence": [s.to_dict() for s in by_conf],
                    "frames": [
                        {
                            "name": f.name,
                            "level": f.level,
                            "true_sinkage_m": f.true_sinkage_m,
                            "sinkage_m": f.sinkage_m,
                            "error_pct_r": f.error_pct_r,
                            "confidence": f.confidence,
                            "reason": f.reason,
                            "conditions": f.conditions,
                        }
                        for f in frames
                    ],
                },
                indent=1,
            )
        )
    else:
        print(f"{len(frames)} frames from {args.directory} (errors: |z_est - z_true| in % of wheel radius)")
        print(format_table(scores))
        print()
        print("Usable frames by confidence (does the confidence predict the error?):")
        print(format_confidence_table(by_conf))
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("sinkage", help="estimate wheel sinkage from one wheel-camera image (VSE)")
    p.add_argument("image", help="PNG or JPEG image")
    p.add_argument("--calib", required=True, help="calibration TOML (see docs/sinkage.md)")
    p.add_argument("--json", action="store_true", help="print the estimate as JSON")
    p.add_argument(
        "--debug-image", metavar="OUT.png", help="write the image with ROI, lines and angles drawn"
    )
    p.add_argument("--reverse", action="store_true", help="the wheel drives backwards (entry on the -x side)")
    p.add_argument(
        "--method",
        choices=("rings", "edges"),
        default=None,
        help="override estimator.method (edges = the paper's line classification)",
    )
    p.set_defaults(func=_sinkage)
    q = sub.add_parser("evaluate-sinkage", help="score the VSE on a directory of images with ground truth")
    q.add_argument("directory", help="directory written by 'slipmon sim wheel-images'")
    q.add_argument("--json", action="store_true")
    q.add_argument("--method", choices=("rings", "edges"), default=None)
    q.set_defaults(func=_evaluate)
