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
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
FIGURE = REPO / "docs" / "figures" / "campaign_paper.png"  # the README's figure, from the first run


def _campaign_file(tmp: Path, default_precision: bool) -> Path:
    """paper.yaml as it is, or without its precision (every sweep at the estimator's default; parameter files
    made absolute)."""
    import yaml

    source = REPO / "config/campaigns/paper.yaml"
    if not default_precision:
        return source
    doc = yaml.safe_load(source.read_text())
    doc.pop("max_error", None)
    doc.pop("target_rel_std", None)
    for sweep in doc["sweeps"]:
        if "params" in sweep:
            sweep["params"] = str(source.parent / sweep["params"])
    path = tmp / "paper_default_precision.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _z_score(row: dict[str, str]) -> float:
    """A point's error against the physical theory in its own standard deviation (the project judges the
    default-precision sweep's points so: each is noise-limited, within its stated uncertainty)."""
    mt1 = float(row["mt1"])
    return (mt1 - float(row["theory_mt1"])) / float(row["mt1_std"])


def _campaign(out: Path, file: Path) -> dict[str, Any]:
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(random.SystemRandom().randint(1, 101)),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
    )
    cmd = [
        str(Path(sys.executable).parent / "airdamper"), "campaign", str(file), "--sim", "--no-record",
        "--out", str(out),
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
        mine = [r for r in rows if r["label"] == label]
        per_sweep[label] = {
            "plant_time_s": record["plant_time_s"],
            "wall_s": record["wall_s"],
            "points": record["points"],
            "max_abs_error": max(abs(float(r["error_rel"])) for r in mine),
            "max_abs_z": max(abs(_z_score(r)) for r in mine),
        }
    result.update(
        plant_time_s=summary["plant_time_s"],
        points=len(rows),
        max_abs_error=max(abs(float(r["error_rel"])) for r in rows),
        max_abs_z=max(abs(_z_score(r)) for r in rows),
        rms_z=(sum(_z_score(r) ** 2 for r in rows) / len(rows)) ** 0.5,
        case1_peak_error=case1_peak["measured"] / case1_peak["physical_theory"] - 1.0,
        sweeps=per_sweep,
        table=table,
        report=proc.stdout,
    )
    return result


RUNS = (
    ("paper.yaml as it is (max_error 2e-3)", False),
    ("the estimator's default precision (paper.yaml without max_error)", True),
)


def run() -> dict[str, Any]:
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp:
        for i, (name, default_precision) in enumerate(RUNS):
            file = _campaign_file(Path(tmp), default_precision)
            results.append({"run": name, **_campaign(Path(tmp) / f"run{i}", file)})
            if i == 0 and (Path(tmp) / "run0" / "campaign.png").is_file():
                shutil.copyfile(Path(tmp) / "run0" / "campaign.png", FIGURE)
    lines = [
        "| run | sweep | points | plant time [s] | wall time [s] | max error vs theory | max abs z |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        if "plant_time_s" not in r:
            lines.append(f"| {r['run']} | failed (exit {r['exit_code']}) | | | | | |")
            continue
        for label, sw in r["sweeps"].items():
            lines.append(
                f"| {r['run']} | {label} | {sw['points']} | {sw['plant_time_s']:.1f} | {sw['wall_s']:.0f} | "
                f"{100 * sw['max_abs_error']:.3f} % | {sw['max_abs_z']:.2f} |"
            )
        lines.append(
            f"| {r['run']} | **campaign** | {r['points']} | **{r['plant_time_s']:.1f}** (goal <= 240) | "
            f"{r['wall_time_s']:.0f} (3 graph start-ups) | {100 * r['max_abs_error']:.3f} % (goal 0.2 %) | "
            f"{r['max_abs_z']:.2f} (rms {r['rms_z']:.2f}) |"
        )
        lines.append(
            f"| {r['run']} | no-damper peak vs case-1 theory | | | | {100 * r['case1_peak_error']:+.3f} % "
            "(goal 0.5 %) | |"
        )
    lines.append(
        "\nPlant time of a sweep runs from its first pressure sample (before any pressure change) to its "
        "last "
        "point's window end, so the pressure waits are in it; the graphs' start-up is not. "
        "Real-time factor 1, no bags."
    )
    return {"runs": results, "markdown": "\n".join(lines)}
