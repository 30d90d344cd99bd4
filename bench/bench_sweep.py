"""Wall time and accuracy of the default simulated sweep (`airdamper demo`) on this machine.

Runs `airdamper sweep --sim` with the default lambda list (17 points, 0.5-2.0) in a temporary run folder on a
private random ROS domain, at the configured real-time factor and at 2x, and reports the wall time (goal
< 120 s) and each point's error against the physical three-element theory at the operating point it reports.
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

REAL_TIME_FACTORS: tuple[float | None, ...] = (None, 2.0)  # None: config/sim.yaml's value


def _sweep(rtf: float | None, out: Path) -> dict[str, Any]:
    import numpy as np

    from airdamper_rig.model import frf
    from airdamper_rig.model.geometry import RigGeometry

    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(random.SystemRandom().randint(1, 101)),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
    )
    cmd = [str(Path(sys.executable).parent / "airdamper"), "sweep", "--sim", "--out", str(out)]
    if rtf is not None:
        cmd += ["--real-time-factor", str(rtf)]
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
    wall_s = time.perf_counter() - start
    result: dict[str, Any] = {
        "real_time_factor": rtf or "config",
        "wall_time_s": round(wall_s, 1),
        "exit_code": proc.returncode,
    }
    curve = out / "curve.csv"
    if not curve.is_file():
        result["error"] = proc.stderr[-2000:]
        return result
    geom = RigGeometry()
    with open(curve) as f:
        rows = list(csv.DictReader(f))
    errors = []
    for r in rows:
        lam, k, zeta_a = float(r["lambda"]), float(r["k"]), float(r["zeta_a"])
        theory = float(
            np.abs(frf.frf_three_element(lam, k, zeta_a, geom.system_damping_ratio, geom.tank_volume_ratio))
        )
        errors.append(float(r["mt1"]) / theory - 1.0)
    result.update(
        points=len(rows),
        max_abs_error=max(abs(e) for e in errors),
        mean_rel_std=float(np.mean([float(r["mt1_std"]) / float(r["mt1"]) for r in rows])),
    )
    return result


def run() -> dict[str, Any]:
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        for i, rtf in enumerate(REAL_TIME_FACTORS):
            results.append(_sweep(rtf, Path(tmp) / f"run{i}"))
    lines = [
        "| real-time factor | points | wall time [s] | max abs error vs physical theory | mean Mt1 rel std |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        if "points" in r:
            lines.append(
                f"| {r['real_time_factor']} | {r['points']} | {r['wall_time_s']} | "
                f"{100 * r['max_abs_error']:.3f} % | {r['mean_rel_std']:.1e} |"
            )
        else:
            lines.append(
                f"| {r['real_time_factor']} | failed (exit {r['exit_code']}) | {r['wall_time_s']} | | |"
            )
    return {"runs": results, "markdown": "\n".join(lines)}
