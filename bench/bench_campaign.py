"""The paper's three experiments in one command (`airdamper campaign config/campaigns/paper.yaml --sim`):
plant time (goal <= 4 min, pressure changes included), every point against the physical theory at its
operating point (goal 0.2 %), the no-damper peak against the case-1 theory (goal 0.5 %), and wall time.

Runs the campaign at real-time factor 1 (the rig's own pace) without bags in a temporary folder on a private
random ROS domain, and reads its campaign_summary.json and campaign.csv.
"""

from __future__ import annotations

import csv
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]


def _campaign(out: Path, extra: list[str]) -> dict[str, Any]:
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(random.SystemRandom().randint(1, 101)),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
    )
    cmd = [
        str(Path(sys.executable).parent / "airdamper"), "campaign", str(REPO / "config/campaigns/paper.yaml"),
        "--sim", "--no-record", "--out", str(out), *extra,
    ]  # fmt: skip
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
    result: dict[str, Any] = {
        "wall_time_s": round(time.perf_counter() - start, 1),
        "exit_code": proc.returncode,
    }
    if not (out / "campaign_summary.json").is_file():
        result["error"] = proc.stderr[-2000:]
        return result
    summary = json.loads((out / "campaign_summary.json").read_text())
    with (out / "campaign.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    table = summary["paper_table"]
    case1_peak = next(r for r in table if r["table"] == 4 and r["quantity"] == "peak Mt1")
    per_sweep = {}
    for label, record in summary["sweeps"].items():
        errors = [abs(float(r["error_rel"])) for r in rows if r["label"] == label]
        per_sweep[label] = {
            "plant_time_s": record["plant_time_s"],
            "wall_s": record["wall_s"],
            "points": record["points"],
            "max_abs_error": max(errors),
        }
    result.update(
        plant_time_s=summary["plant_time_s"],
        points=len(rows),
        max_abs_error=max(abs(float(r["error_rel"])) for r in rows),
        case1_peak_error=case1_peak["measured"] / case1_peak["physical_theory"] - 1.0,
        sweeps=per_sweep,
        table=table,
        report=proc.stdout,
    )
    return result


def run() -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp:
        result = _campaign(Path(tmp) / "paper", [])
    if "plant_time_s" not in result:
        return {"run": result, "markdown": f"campaign failed (exit {result['exit_code']})"}
    lines = [
        "| sweep | points | plant time [s] | wall time [s] | max error vs physical theory |",
        "|---|---|---|---|---|",
    ]
    for label, s in result["sweeps"].items():
        lines.append(
            f"| {label} | {s['points']} | {s['plant_time_s']:.1f} | {s['wall_s']:.0f} | "
            f"{100 * s['max_abs_error']:.3f} % |"
        )
    lines.append(
        f"| **campaign** | {result['points']} | **{result['plant_time_s']:.1f}** (goal <= 240) | "
        f"{result['wall_time_s']:.0f} (3 graph start-ups included) | {100 * result['max_abs_error']:.3f} % |"
    )
    lines.append(
        f"\nNo-damper peak against the case-1 theory: {100 * result['case1_peak_error']:+.3f} % "
        "(goal 0.5 %). "
        "Plant time of a sweep runs from its first pressure sample (before any pressure change) to its last "
        "point's window end, so the pressure and thermal waits are in it; the graphs' start-up is not."
    )
    return {"run": result, "markdown": "\n".join(lines)}
