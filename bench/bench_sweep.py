"""The default simulated sweep (`airdamper demo`) on this machine: plant time against its physical limit,
wall time, and accuracy; plus a sweep after a pressure change (--zeta-a 0.30).

Runs `airdamper sweep --sim` in a temporary run folder on a private random ROS domain and reads its
curve.csv and dwells.csv:
- plant time: data (plant) time from the first dwell's start to the last point's window end, and per point
  after the first (the time between successive windows' ends); goal <= 50 s for the 17-point demo;
- physical limit per point: settle time predicted from the poles + the minimum window (dwells.csv), next to
  the time the point took from the frequency's arrival (window end - dwell start), and their ratio;
- wall time of the whole command (graph start-up included; also depends on the graph's CPU use, issue 10);
- each point's error against the physical three-element theory at the operating point it reports.

The last run asks for the accuracy goal by construction (`--max-error 1e-3`: target_rel_std 3.4e-4 for 17
points); at the default target the minimum window's noise (mt1_std/mt1 4e-4 to 1.2e-3) decides the error.
"""

from __future__ import annotations

import csv
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

RUNS: tuple[tuple[str, list[str]], ...] = (
    ("default demo (zeta_a 0.33)", []),
    ("default demo at real-time factor 2", ["--real-time-factor", "2"]),
    ("after a pressure change (--zeta-a 0.30)", ["--zeta-a", "0.30"]),
    ("every point within 0.1 % at 95 % (--max-error 1e-3)", ["--max-error", "1e-3"]),
)


def _read(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return list(csv.DictReader(f))


def _sweep(extra: list[str], out: Path) -> dict[str, Any]:
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(random.SystemRandom().randint(1, 101)),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
    )
    cmd = [str(Path(sys.executable).parent / "airdamper"), "sweep", "--sim", "--out", str(out), *extra]
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
    wall_s = time.perf_counter() - start
    return {"args": extra, **summarise(out, proc.returncode, wall_s, proc.stderr)}


def summarise(out: Path, exit_code: int, wall_s: float, stderr: str) -> dict[str, Any]:
    """A sweep's run folder: its points against the physical theory, plant time, the dwells' limits."""
    import numpy as np

    from airdamper_rig.estimation.dwell import read_dwells_csv
    from airdamper_rig.model import frf
    from airdamper_rig.model.geometry import RigGeometry

    result: dict[str, Any] = {"wall_time_s": round(wall_s, 1), "exit_code": exit_code}
    if not (out / "curve.csv").is_file():
        result["error"] = stderr[-2000:]
        return result
    geom = RigGeometry()
    rows = sorted(_read(out / "curve.csv"), key=lambda r: float(r["t_end_s"]))
    errors = []
    for r in rows:
        lam, k, zeta_a = float(r["lambda"]), float(r["k"]), float(r["zeta_a"])
        theory = float(
            np.abs(frf.frf_three_element(lam, k, zeta_a, geom.system_damping_ratio, geom.tank_volume_ratio))
        )
        errors.append(float(r["mt1"]) / theory - 1.0)
    dwells = [d for d in read_dwells_csv(out / "dwells.csv") if d.point]
    ends = [float(r["t_end_s"]) for r in rows]
    limits = [d.physical_limit_s for d in dwells]
    took = [d.time_to_point_s for d in dwells]
    result.update(
        points=len(rows),
        dwells_without_point=len(read_dwells_csv(out / "dwells.csv")) - len(dwells),
        plant_time_s=ends[-1] - dwells[0].t_start_s if dwells else float("nan"),
        per_point_after_first_s=float(np.mean(np.diff(ends))) if len(ends) > 1 else float("nan"),
        physical_limit_per_point_s=float(np.mean(limits)) if limits else float("nan"),
        time_to_point_s=float(np.mean(took)) if took else float("nan"),
        settle_predicted_median_s=float(np.median([d.settle_predicted_s for d in dwells]))
        if dwells
        else float("nan"),
        max_abs_error=max(abs(e) for e in errors),
        errors=errors,
        mean_rel_std=float(np.mean([float(r["mt1_std"]) / float(r["mt1"]) for r in rows])),
    )
    return result


def run() -> dict[str, Any]:
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        for i, (name, extra) in enumerate(RUNS):
            results.append({"run": name, **_sweep(extra, Path(tmp) / f"run{i}")})
    lines = [
        "| run | points | plant time [s] | per point after the first [s] | arrival to point [s] "
        "| physical limit [s] | ratio | wall time [s] | max error vs physical theory | mean Mt1 rel std |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        if "points" in r:
            lines.append(
                f"| {r['run']} | {r['points']} | {r['plant_time_s']:.1f} | "
                f"{r['per_point_after_first_s']:.2f} | {r['time_to_point_s']:.2f} | "
                f"{r['physical_limit_per_point_s']:.2f} | "
                f"{r['time_to_point_s'] / r['physical_limit_per_point_s']:.2f} | {r['wall_time_s']} | "
                f"{100 * r['max_abs_error']:.3f} % | {r['mean_rel_std']:.1e} |"
            )
        else:
            lines.append(
                f"| {r['run']} | failed (exit {r['exit_code']}) | | | | | | {r['wall_time_s']} | | |"
            )
    lines.append(
        "\nPlant time runs from the first dwell's start to the last point; the physical limit is the settle "
        "time the model predicts plus the minimum window, per point (dwells.csv); arrival to point is the "
        "measured counterpart. Wall time includes bringing the graph up and, after a pressure change, the "
        "wait for the tank gas to cool back to the wall temperature."
    )
    return {"runs": results, "markdown": "\n".join(lines)}
