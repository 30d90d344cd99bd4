"""Start-up of the hardware nodes and of the sim graph: exec to first published sample, and peak memory.

Each hardware node (``lvdt_publisher`` as lvdt_base, ``cam_motor``, ``pressure_controller``) is started
REPEATS times as a real process against its board emulator on a pty (played from this process as in
bench_node_cpu). A probe subscribed before the exec waits for the node's first sample topic; the time from
the exec to the probe's receipt of the first message is the start-up (import, rclpy init, parameters,
lifecycle configure + activate, the board's first frame, DDS discovery of the probe). Beside it, the time
until the probe's graph first lists the node's publisher (``discovered_s``: SPDP and SEDP done on the
probe's side), which tells discovery from the node's own start. Peak RSS is the process's VmHWM, read after
the first message and SETTLE_S of publishing.

Then `airdamper up --sim` (REPEATS_UP times): from the command to every node streaming (a message on
/clock, both LVDT topics, /cam/joint_state, /damper/pressure and the estimator's /diagnostics), and each
process's VmHWM. Goals (issue 26): each hardware node <= 1.5 s and <= 90 MB on a quiet machine; `up --sim`
<= 4 s.
"""

from __future__ import annotations

import os
import random
import statistics
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPEATS = int(os.environ.get("BENCH_STARTUP_REPEATS", "5"))
REPEATS_UP = int(os.environ.get("BENCH_STARTUP_REPEATS_UP", "3"))
SETTLE_S = 2.0
TIMEOUT_S = 60.0
GOAL_NODE_S = 1.5
GOAL_NODE_MB = 90.0
GOAL_UP_S = 4.0
UP_STREAMS = ("/clock", "/lvdt/base", "/lvdt/sprung", "/cam/joint_state", "/damper/pressure")


def peak_rss_mb(pid: int) -> float:
    """VmHWM of a process [MB] (peak resident set size)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmHWM for pid {pid}")


def _interrupt(proc: subprocess.Popen[bytes]) -> int | None:
    """SIGINT, then SIGKILL after 60 s (bench_graph_cpu._stop); the exit code (negative: killed)."""
    from bench.bench_graph_cpu import _stop

    _stop(proc)
    return proc.returncode


def _wait_first(
    received: list[Any],
    proc: subprocess.Popen[bytes],
    what: str,
    log: Path,
    discovered: Callable[[], bool] | None = None,
) -> tuple[float, float | None]:
    """Block until ``received`` has a message: its monotonic receipt time, and the monotonic time at which
    ``discovered()`` first held (polled meanwhile; None without it, or when it never held)."""
    deadline = time.monotonic() + TIMEOUT_S
    seen: float | None = None
    while not received:
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{what}: no first message (exit {proc.poll()}); log {log}")
        if seen is None and discovered is not None and discovered():
            seen = time.monotonic()
        time.sleep(0.002)
    return float(received[0]), seen


def _hardware_nodes(probe: Any, d: Path) -> dict[str, dict[str, Any]]:
    from sensor_msgs.msg import FluidPressure, JointState

    from airdamper_rig.bringup.ament import config_file, resolve_executable
    from airdamper_rig.bringup.graph import write_params_file
    from bench.bench_node_cpu import board_players

    players = board_players(d)
    nodes = {  # name -> (executable, args, first-sample topic, its type)
        "lvdt_base": ("lvdt_publisher", ["-r", "__node:=lvdt_base"], "/lvdt/base", JointState),
        "cam_motor": ("cam_motor", [], "/cam/joint_state", JointState),
        "pressure_controller": ("pressure_controller", [], "/damper/pressure", FluidPressure),
    }
    params = write_params_file(
        {
            "lvdt_base": {"port": str(d / "lvdt_base")},
            "cam_motor": {"port": str(d / "cam_motor"), "excitation_hz": 2.0},
            "pressure_controller": {"port": str(d / "pressure")},
        },
        d / "bench.yaml",
    )
    arrivals: dict[str, list[float]] = {}
    for name, (_, _, topic, kind) in nodes.items():
        arrivals[name] = []
        probe.subscribe(topic, kind, lambda _m, a=arrivals[name]: a.append(time.monotonic()), 1000)
    results: dict[str, dict[str, Any]] = {}
    try:
        for name, (exe, args, _, _) in nodes.items():
            resolved = resolve_executable(exe)
            argv = [
                *resolved.argv,
                "--ros-args",
                "--params-file",
                str(config_file("rig.yaml")),
                "--params-file",
                str(params),
                *args,
            ]
            starts, discovered, peaks, codes = [], [], [], []
            topic = nodes[name][2]
            for i in range(REPEATS):
                log = d / f"{name}-{i}.log"
                arrivals[name].clear()
                with open(log, "wb") as out:
                    t0 = time.monotonic()
                    proc = subprocess.Popen(
                        argv, stdout=out, stderr=subprocess.STDOUT, env=resolved.environment()
                    )
                try:
                    first, seen = _wait_first(
                        arrivals[name], proc, name, log, lambda t=topic: probe.node.count_publishers(t) > 0
                    )
                    starts.append(first - t0)
                    discovered.append(None if seen is None else seen - t0)
                    time.sleep(SETTLE_S)
                    peaks.append(peak_rss_mb(proc.pid))
                finally:
                    codes.append(_interrupt(proc))
            results[name] = {
                "start_s": starts,
                "start_median_s": statistics.median(starts),
                "start_max_s": max(starts),
                "discovered_s": discovered,
                "peak_rss_mb": peaks,
                "peak_rss_max_mb": max(peaks),
                "exit_codes": codes,
            }
    finally:
        for player in players.values():
            player.close()
    return results


def _up(probe: Any, d: Path) -> dict[str, Any]:
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import FluidPressure, JointState

    from airdamper_rig.bringup.ament import resolve_executable

    kinds = {"/clock": Clock, "/damper/pressure": FluidPressure}
    arrivals: dict[str, list[float]] = {}
    for topic in UP_STREAMS:
        arrivals[topic] = []
        probe.subscribe(
            topic,
            kinds.get(topic, JointState),
            lambda _m, a=arrivals[topic]: a.append(time.monotonic()),
            1000,
        )
    estimator: list[float] = []

    def _diagnostics(msg: Any) -> None:
        if any(s.name.endswith("transmissibility_estimator") for s in msg.status):
            estimator.append(time.monotonic())

    probe.subscribe("/diagnostics", DiagnosticArray, _diagnostics, 100)
    streams = {**arrivals, "estimator /diagnostics": estimator}
    runs: list[dict[str, Any]] = []
    for i in range(REPEATS_UP):
        for received in streams.values():
            received.clear()
        resolved = resolve_executable("airdamper")
        log = d / f"up-{i}.log"
        with open(log, "wb") as out:
            t0 = time.monotonic()
            proc = subprocess.Popen(
                [*resolved.argv, "up", "--sim", "--run-dir", str(d / f"up-{i}")],
                stdout=out,
                stderr=subprocess.STDOUT,
                env=resolved.environment(),
                start_new_session=True,
            )
        try:
            firsts = {
                topic: _wait_first(received, proc, f"up: {topic}", log)[0] - t0
                for topic, received in streams.items()
            }
            time.sleep(SETTLE_S)
            peaks = _graph_peaks(proc.pid)
        finally:
            code = _interrupt(proc)
        runs.append(
            {
                "streaming_s": max(firsts.values()),
                "first_message_s": firsts,
                "peak_rss_mb": peaks,
                "exit_code": code,
            }
        )
    return {
        "runs": runs,
        "streaming_median_s": statistics.median(r["streaming_s"] for r in runs),
        "streaming_max_s": max(r["streaming_s"] for r in runs),
    }


def _graph_peaks(up_pid: int) -> dict[str, float]:
    """VmHWM of every child of `up` [MB], by the node it runs (``__node:=``, else its executable)."""
    peaks: dict[str, float] = {}
    for task in Path(f"/proc/{up_pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            argv = [a.decode() for a in Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0") if a]
            renamed = [a.split(":=", 1)[1] for a in argv if a.startswith("__node:=")]
            program = argv[2] if argv[1:2] == ["-m"] else argv[1] if "python" in argv[0] else argv[0]
            name = renamed[0] if renamed else program.rsplit("/", 1)[-1].rsplit(".", 1)[-1]
            peaks[name] = peak_rss_mb(int(child))
    return peaks


def _markdown(nodes: dict[str, dict[str, Any]], up: dict[str, Any]) -> str:
    rows = [
        f"| hardware node (emulated board) | exec -> first sample, median / max of {REPEATS} [s] "
        "| exec -> the probe discovered its publisher, median [s] | peak RSS, max [MB] | exit codes |",
        "|---|---:|---:|---:|---|",
    ]
    for name, r in nodes.items():
        seen = [s for s in r["discovered_s"] if s is not None]
        rows.append(
            f"| {name} | {r['start_median_s']:.2f} / {r['start_max_s']:.2f} "
            f"| {f'{statistics.median(seen):.2f}' if seen else '-'} | {r['peak_rss_max_mb']:.0f} "
            f"| {', '.join(str(c) for c in r['exit_codes'])} |"
        )
    peaks = up["runs"][-1]["peak_rss_mb"]
    load = os.getloadavg()
    return "\n".join(rows) + (
        "\n\n`airdamper up --sim`, the command to every node streaming: "
        f"median {up['streaming_median_s']:.2f} s, "
        f"max {up['streaming_max_s']:.2f} s of {REPEATS_UP}; peak RSS per process (last run): "
        + ", ".join(f"{n} {v:.0f} MB" for n, v in sorted(peaks.items()))
        + f".\n\nGoals: <= {GOAL_NODE_S} s and <= {GOAL_NODE_MB:.0f} MB per hardware node (quiet machine), "
        f"`up --sim` <= {GOAL_UP_S:.0f} s. Load average at the end {load[0]:.2f} / {load[1]:.2f} / "
        f"{load[2]:.2f} (1/5/15 min) on {os.cpu_count()} cores.\n"
    )


def run() -> dict[str, Any]:
    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 101))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from airdamper_rig.rosclient import RosClient

    with (
        tempfile.TemporaryDirectory(prefix="bench_startup_") as tmp,
        RosClient(f"bench_startup_{os.getpid()}") as probe,
    ):
        nodes = _hardware_nodes(probe, Path(tmp))
        up = _up(probe, Path(tmp))
    return {
        "hardware_nodes": nodes,
        "up_sim": up,
        "load_average": os.getloadavg(),
        "markdown": _markdown(nodes, up),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2, default=str))
