"""CPU per node of the simulated graph at real-time factor 1, measured on the real processes.

`airdamper up --sim`'s graph (bringup.Graph) runs on a private random domain with the cam turning at
lambda = 1 and the pressure loop holding target_zeta_a (what a sweep point looks like). After SETTLE_S, the
CPU time (user + system, /proc/<pid>/stat, all threads) each node process used over WINDOW_S of wall time
is read; % is of one core. Scenarios: the graph alone, then with a bag recorder of every topic (what
`airdamper sweep` adds besides its own light client). The goal (issue 10): graph <= 35 % of a core in total,
with the recorder <= 50 %.
"""

from __future__ import annotations

import os
import random
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

SETTLE_S = 15.0
WINDOW_S = 30.0
UP_TIMEOUT_S = 180.0
CLOCK_TICKS_S = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_S


def measure(pids: dict[str, int], window_s: float) -> dict[str, float]:
    """% of one core per process over ``window_s`` of wall time."""
    start = {name: cpu_s(pid) for name, pid in pids.items()}
    t0 = time.monotonic()
    time.sleep(window_s)
    wall = time.monotonic() - t0
    return {name: 100.0 * (cpu_s(pid) - start[name]) / wall for name, pid in pids.items()}


def _excite(probe: Any, geometry_hz: float) -> None:
    for node, values in (
        ("/pressure_controller", {"target_zeta_a": 0.33}),
        ("/cam_motor", {"excitation_hz": geometry_hz}),
    ):
        reasons = probe.set_parameters(node, values, timeout_s=60.0)
        if any(reasons):
            raise RuntimeError(f"{node} refused {values}: {reasons}")


def _recorder(run_dir: Path) -> subprocess.Popen[bytes]:
    from airdamper_rig.bringup.ament import resolve_executable

    recorder = resolve_executable("bag_recorder")
    argv = [*recorder.argv, "--ros-args", "-r", "__node:=bench_recorder", "-p", f"output:={run_dir / 'bag'}"]
    argv += ["-p", "all_topics:=true", "-p", "use_sim_time:=true"]
    log = open(run_dir / "recorder.log", "wb")  # noqa: SIM115 - lives as long as the recorder
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=recorder.environment())


def _markdown(rows: dict[str, dict[str, float]]) -> str:
    names = sorted({n for r in rows.values() for n in r}, key=lambda n: (n == "total", n))
    scenarios = list(rows)
    lines = [
        "| process | " + " | ".join(f"{s} [% of a core]" for s in scenarios) + " |",
        "|---|" + "---|" * len(scenarios),
    ]
    for name in names:
        cells = [f"{rows[s][name]:.1f}" if name in rows[s] else "" for s in scenarios]
        lines.append(f"| {'**total**' if name == 'total' else name} | " + " | ".join(cells) + " |")
    load = os.getloadavg()
    lines.append(
        f"\nRTF 1, cam at lambda = 1, pressure held at zeta_a = 0.33; {WINDOW_S:.0f} s windows after "
        f"{SETTLE_S:.0f} s settling. Load average at the end {load[0]:.2f} on {os.cpu_count()} cores."
    )
    return "\n".join(lines) + "\n"


def run() -> dict[str, Any]:
    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 101))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from airdamper_rig.bringup.graph import Graph
    from airdamper_rig.model.geometry import RigGeometry
    from airdamper_rig.rosclient import RosClient

    rows: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_graph_cpu_") as tmp:
        run_dir = Path(tmp)
        with Graph(run_dir, report=lambda _m: None) as graph:
            graph.wait_until_up(UP_TIMEOUT_S)
            pids = {p.name: p.pid for p in graph.processes if p.pid is not None}
            with RosClient(f"bench_graph_cpu_{os.getpid()}") as probe:
                _excite(probe, RigGeometry().natural_frequency_hz)
            time.sleep(SETTLE_S)
            alone = measure(pids, WINDOW_S)
            rows["graph"] = {**alone, "total": sum(alone.values())}
            recorder = _recorder(run_dir)
            try:
                time.sleep(SETTLE_S)
                with_recorder = measure({**pids, "bag_recorder": recorder.pid}, WINDOW_S)
            finally:
                recorder.send_signal(2)
                recorder.wait(30)
            rows["graph + recorder"] = {**with_recorder, "total": sum(with_recorder.values())}
    return {"cpu_percent_of_one_core": rows, "window_s": WINDOW_S, "markdown": _markdown(rows)}


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2, default=str))
