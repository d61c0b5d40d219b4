"""Evaluation report: Markdown + PNG plots like the paper's Fig. 12/14 (matplotlib, Agg backend).

Panels over time: (1) the EI inputs (longitudinal speed differences per side), (2) the GI
inputs (encoder turn rates per pair vs the gyro), (3) the CI input (one motor's current vs
its maximum traction current and the band of Eq. 4), (4) the confidences, (5) each flag
(dots) against the ground-truth AWS flag (line).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from monitor.evaluate.core import FLAG_NAMES, INDICATORS, Evaluation, format_table

__all__ = ["render_report"]


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


def render_report(ev: Evaluation, out_dir: Path) -> Path:
    """Write ``report.md``, ``indicators.png`` and ``evaluation.json`` into ``out_dir``; returns report.md."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    res = ev.replay
    if res is None:
        raise ValueError("evaluation has no replay arrays; evaluate with keep_values=True")
    t = res.t_s
    fig, axes = plt.subplots(5, 1, figsize=(10, 13), sharex=True)
    ax = axes[0]
    enc = res.values.get("encoder", {})
    side = "left"
    styles = {"front_center": ("k", "-"), "front_rear": ("k", ":"), "center_rear": ("0.5", "-")}
    for k, (c, ls) in styles.items():
        key = f"dv_{k}_{side}_m_s"
        if key in enc:
            ax.plot(t, enc[key], color=c, ls=ls, lw=0.8, label=k.replace("_", "-"))
    ax.set_ylabel(f"EI: dV' {side} [m/s]")
    ax.set_title("Encoder indicator inputs" + ("" if enc else " (not applicable / no data)"))
    if enc:
        ax.legend(fontsize=7, loc="upper right")
    ax = axes[1]
    gyr = res.values.get("gyro", {})
    if "w_gyro_rad_s" in gyr:
        ax.plot(t, np.degrees(gyr["w_gyro_rad_s"]), "k", lw=1.6, label="gyro")
    for key, c in zip(sorted(k for k in gyr if k.startswith("w_enc_")), ("0.5", "0.3", "k"), strict=False):
        ax.plot(
            t,
            np.degrees(gyr[key]),
            color=c,
            lw=0.7,
            ls=":" if c == "k" else "-",
            label=key[len("w_enc_") : -len("_rad_s")],
        )
    ax.set_ylabel("GI: turn rate [deg/s]")
    ax.set_title("Gyro indicator inputs (bold: gyro)")
    if gyr:
        ax.legend(fontsize=7, loc="upper right")
    ax = axes[2]
    cur = res.values.get("current", {})
    motors = [k[len("current_") : -2] for k in cur if k.startswith("current_") and k.endswith("_a")]
    pick = next((m for m in motors if m.startswith("c")), motors[0] if motors else None)
    if pick is not None:
        i_max = cur.get(f"i_max_{pick}_a")
        ax.plot(t, cur[f"current_{pick}_a"], "k", lw=0.7, label=f"I {pick}")
        if i_max is not None:
            ax.plot(t, i_max, "0.4", lw=1.0, ls="--", label="I_max")
            margin = cur.get(f"margin_{pick}")
            if margin is not None:
                with np.errstate(invalid="ignore", divide="ignore"):
                    band = np.abs(i_max - cur[f"current_{pick}_a"]) / margin
                ax.fill_between(t, i_max - band, i_max + band, color="0.85", label="Eq. 4 band")
        ax.legend(fontsize=7, loc="upper right")
    ax.set_ylabel("CI: current [A]")
    ax.set_title("Current indicator input" + (f" (motor {pick})" if pick else " (no data)"))
    ax = axes[3]
    for name, c in zip(FLAG_NAMES, ("k", "0.35", "0.6", "tab:red"), strict=True):
        ax.plot(t, res.confidence[name], color=c, lw=0.7, label=name)
    ax.plot(t, res.smoothed_confidence, color="tab:red", lw=1.8, alpha=0.6, label="fused (smoothed)")
    ax.axhline(0.5, color="0.7", lw=0.5)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("confidence in AWS")
    ax.legend(fontsize=7, loc="upper right", ncol=3)
    ax = axes[4]
    if ev.truth_at_eval is not None:
        ax.plot(t, np.where(ev.truth_at_eval, 4.5, 4.0), color="0.5", lw=2.0, label="ground truth (4.5 = AWS)")
    for i, name in enumerate(FLAG_NAMES):
        f = res.flags[name]
        y = np.where(f == 1.0, 3 - i + 0.3, np.nan)
        ax.plot(t, y, ".", ms=2, color="k")
        ax.plot(t, np.where(np.isnan(f), 3 - i, np.nan), "|", ms=3, color="0.75")
    ax.set_yticks([0, 1, 2, 3, 4.25], ["fused", "current", "gyro", "encoder", "truth"])
    ax.set_xlabel("time [s]")
    ax.set_title("AWS flags (dots raised, grey ticks unknown) vs ground truth")
    fig.tight_layout()
    png = out_dir / "indicators.png"
    fig.savefig(png, dpi=80)
    plt.close(fig)

    lines = [
        f"# Evaluation of `{Path(ev.log).name}`",
        "",
        f"Rover `{ev.rover}`, soil `{ev.soil}`, scenario `{ev.scenario or '-'}`, {ev.duration_s:.1f} s.",
        "",
    ]
    if ev.has_truth:
        lines += [
            "| indicator | correct % | false positives % (of no-AWS time) | false positives % (of all) "
            "| flagged % | unknown % |",
            "|---|---|---|---|---|---|",
        ]
        for name in FLAG_NAMES:
            s = ev.scores[name]
            lines.append(
                f"| {name} | {_pct(s.correct_pct)} | {_pct(s.false_positive_pct)} | "
                f"{_pct(s.false_positive_of_all_pct)} | {_pct(s.flagged_pct)} | {_pct(s.unknown_pct)} |"
            )
        s = ev.scores["fused"]
        lines += ["", f"Ground-truth AWS time {s.aws_time_s:.1f} s, no-AWS time {s.no_aws_time_s:.1f} s."]
    else:
        lines += [
            "No ground truth: flag rates only.",
            "",
            "| indicator | flagged % | unknown % |",
            "|---|---|---|",
        ]
        for name in FLAG_NAMES:
            r = ev.rates[name]
            lines.append(f"| {name} | {r['flagged_pct']:.1f} | {r['unknown_pct']:.1f} |")
    if ev.estimate_errors:
        lines += ["", "| estimate | mean abs error | worst abs error | samples |", "|---|---|---|---|"]
        for e in ev.estimate_errors.values():
            lines.append(f"| {e.name} | {e.mean_abs} {e.unit} | {e.worst_abs} {e.unit} | {e.samples} |")
    lines += ["", "Indicator levels (evaluation instants):", ""]
    for name in INDICATORS:
        lines.append(f"- {name}: " + ", ".join(f"{k} {v}" for k, v in sorted(res.levels[name].items())))
    if ev.notes:
        lines += ["", "Notes:", ""] + [f"- {n}" for n in ev.notes]
    lines += ["", "![indicators](indicators.png)", "", "```", format_table(ev), "```", ""]
    md = out_dir / "report.md"
    md.write_text("\n".join(lines))
    (out_dir / "evaluation.json").write_text(json.dumps(ev.to_dict(), indent=1, sort_keys=True))
    return md
