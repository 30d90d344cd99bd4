"""Soak of the sim graph: every process's memory over a long run, and every LVDT sample accounted for.

`airdamper up --sim`'s graph (bringup.Graph, six processes) runs on a private random domain for SOAK_S of
wall time at real-time factor RTF (the highest loss-free factor of bench_graph on this machine), the cam at
lambda = 1 and the pressure held at zeta_a = 0.33 (what a sweep point looks like). Every SAMPLE_S the
resident set (VmRSS) of every node process is read. After WARMUP_S, a least-squares line through each
process's samples gives its growth in MB per hour. A probe takes /lvdt/base and /lvdt/sprung (reliable,
deep queue, as the estimator does); at the end the samples stamped inside the plant-time window between
two sim_plant diagnostics are counted against what the plant's boards emitted (``samples_lvdt_*``), with
bench_graph's edge tolerance, and the drivers' own sequence gaps are added. The node logs are searched for
ERROR lines and C++ aborts.

Environment: BENCH_SOAK_S (default 3600), BENCH_SOAK_RTF (default 3), BENCH_SOAK_WARMUP_S (default 600, at
most a third of the soak). Goal (issue 26): every process < 1 MB per hour after warm-up, 0 samples lost.
"""

from __future__ import annotations

import itertools
import os
import random
import tempfile
import threading
import time
from array import array
from pathlib import Path
from typing import Any

SOAK_S = float(os.environ.get("BENCH_SOAK_S", "3600"))
RTF = float(os.environ.get("BENCH_SOAK_RTF", "3"))
WARMUP_S = min(float(os.environ.get("BENCH_SOAK_WARMUP_S", "600")), SOAK_S / 3.0)
SAMPLE_S = 15.0
UP_TIMEOUT_S = 180.0
GOAL_MB_PER_H = 1.0
LVDT_TOPICS = {"lvdt_base": "/lvdt/base", "lvdt_sprung": "/lvdt/sprung"}
ABORT_MARKERS = ("terminate called", "Aborted", "core dumped", "Segmentation fault")


def rss_mb(pid: int) -> float:
    """VmRSS of a process [MB]."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


def slope_mb_per_h(times_s: list[float], values_mb: list[float]) -> float:
    """Least-squares slope of ``values_mb`` over ``times_s`` [MB per hour]."""
    n = len(times_s)
    if n < 2:
        return float("nan")
    mean_t, mean_v = sum(times_s) / n, sum(values_mb) / n
    var = sum((t - mean_t) ** 2 for t in times_s)
    cov = sum((t - mean_t) * (v - mean_v) for t, v in zip(times_s, values_mb, strict=True))
    return cov / var * 3600.0


class StampPoller:
    """Every stamp [s] of the LVDT topics, taken serialized in bulk on a thread of its own (a RawWaitSet
    and one vectorized decode per poll, as the estimator takes them): a Python callback per message cost the
    probe more CPU than a loaded machine left it at 3x, and the probe, not the graph, lost samples."""

    def __init__(self, node: Any, topics: dict[str, str], qos: Any) -> None:
        from sensor_msgs.msg import JointState

        from airdamper_rig.nodes.rclpy_adapter import RawWaitSet

        self.stamps = {name: array("d") for name in topics}
        self._waitset = RawWaitSet(node)
        for name, topic in topics.items():
            self._waitset.subscribe(name, topic, JointState, qos)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-lvdt", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from airdamper_rig.cdr import decode_joint_states

        try:
            while not self._stop.is_set():
                if self._waitset.wait(0.5):
                    for name, stamps in self.stamps.items():
                        taken = [data for data, _ in self._waitset.take(name)]
                        stamps.extend(decode_joint_states(taken).stamp_s.tolist())
                self._stop.wait(0.05)  # a poll every 50 ms takes what came meanwhile in one go
        finally:
            self._waitset.destroy()

    def close(self) -> None:
        self._stop.set()
        self._waitset.wake()
        self._thread.join(5.0)

    def in_window(self, name: str, start_s: float, end_s: float) -> int:
        return sum(1 for s in self.stamps[name] if start_s < s <= end_s)

    def largest_step_s(self, name: str, start_s: float, end_s: float) -> float:
        inside = [s for s in self.stamps[name] if start_s < s <= end_s]
        return max((b - a for a, b in itertools.pairwise(inside)), default=float("nan"))


def _wait_past(poller: StampPoller, plant_s: float, timeout_s: float) -> float | None:
    """Wall seconds until every topic has a stamp after ``plant_s`` (None: not in time)."""
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        if all(s and s[-1] > plant_s for s in poller.stamps.values()):
            return time.monotonic() - start
        time.sleep(0.05)
    return None


def _log_problems(logs_dir: Path) -> dict[str, list[str]]:
    """ERROR lines and abort markers per node log (the first three of each)."""
    found: dict[str, list[str]] = {}
    for log in sorted(logs_dir.glob("*.log")):
        lines = log.read_text(errors="replace").splitlines()
        bad = [line for line in lines if "[ERROR]" in line or any(m in line for m in ABORT_MARKERS)]
        if bad:
            found[log.stem] = [f"{len(bad)} lines", *bad[:3]]
    return found


def run() -> dict[str, Any]:
    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 101))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from airdamper_rig.bringup.graph import Graph
    from airdamper_rig.model.geometry import RigGeometry
    from airdamper_rig.rosclient import RosClient
    from bench.bench_graph import EDGE_TOLERANCE, _driver_gaps, _plant_snapshot
    from bench.bench_graph_cpu import _excite

    overrides = {"sim_plant": {"real_time_factor": RTF}}
    samples: dict[str, list[tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_soak_") as tmp:
        run_dir = Path(tmp)
        reports: list[str] = []
        with Graph(run_dir, report=reports.append, overrides=overrides) as graph:
            graph.wait_until_up(UP_TIMEOUT_S)
            with RosClient(f"bench_soak_{os.getpid()}") as probe:
                reliable = QoSProfile(depth=50000, reliability=ReliabilityPolicy.RELIABLE)
                poller = StampPoller(probe.node, LVDT_TOPICS, reliable)
                diags: list[Any] = []
                probe.subscribe("/diagnostics", DiagnosticArray, diags.append, 200)
                _excite(probe, RigGeometry().natural_frequency_hz)
                _, plant0, emitted0 = _plant_snapshot(diags)
                gaps0 = {n: _driver_gaps(diags, n) for n in LVDT_TOPICS}
                start = time.monotonic()
                while (elapsed := time.monotonic() - start) < SOAK_S:
                    for p in graph.processes:
                        if p.pid is not None and p.alive():
                            samples.setdefault(p.name, []).append((elapsed, rss_mb(p.pid)))
                    del diags[:-50]  # keep the newest for the snapshots, not an hour of them
                    time.sleep(min(SAMPLE_S, max(0.0, SOAK_S - elapsed)))
                _, plant1, emitted1 = _plant_snapshot(diags)
                catch_up = _wait_past(poller, plant1, 60.0)
                poller.close()
                received = {n: poller.in_window(n, plant0, plant1) for n in LVDT_TOPICS}
                emitted = {n: emitted1[n] - emitted0[n] for n in LVDT_TOPICS}
                lost_topic = {n: emitted[n] - received[n] for n in LVDT_TOPICS}
                lost_driver = {n: _driver_gaps(diags, n) - gaps0[n] for n in LVDT_TOPICS}
                largest_step = {n: poller.largest_step_s(n, plant0, plant1) for n in LVDT_TOPICS}
                diags.clear()
        problems = _log_problems(run_dir / "logs")
    growth = {
        name: slope_mb_per_h([t for t, _ in s if t >= WARMUP_S], [v for t, v in s if t >= WARMUP_S])
        for name, s in samples.items()
    }
    lost = any(abs(v) > EDGE_TOLERANCE for v in lost_topic.values()) or any(lost_driver.values())
    result = {
        "soak_s": SOAK_S,
        "real_time_factor": RTF,
        "plant_window_s": [plant0, plant1],
        "warmup_s": WARMUP_S,
        "rss_growth_mb_per_h": growth,
        "rss_mb_first_last": {n: (s[0][1], s[-1][1]) for n, s in samples.items()},
        "rss_samples": samples,
        "samples_emitted": emitted,
        "samples_received": received,
        "lost_on_topic": lost_topic,
        "lost_in_driver": lost_driver,
        "largest_stamp_step_s": largest_step,
        "catch_up_s": catch_up,
        "log_errors_and_aborts": problems,
        "restarts": [line for line in reports if "restart" in line],
        "lost_any": lost,
        "load_average": os.getloadavg(),
    }
    result["markdown"] = _markdown(result)
    return result


def _markdown(r: dict[str, Any]) -> str:
    plant = r["plant_window_s"][1] - r["plant_window_s"][0]
    rows = [
        f"| process | RSS first -> last [MB] | growth after {r['warmup_s']:.0f} s warm-up [MB/h] |",
        "|---|---:|---:|",
    ]
    for name, growth in r["rss_growth_mb_per_h"].items():
        first, last = r["rss_mb_first_last"][name]
        rows.append(f"| {name} | {first:.1f} -> {last:.1f} | {growth:+.2f} |")
    load = r["load_average"]
    lost = ", ".join(
        f"{n}: {r['samples_received'][n]} of {r['samples_emitted'][n]} received "
        f"(driver gaps {r['lost_in_driver'][n]})"
        for n in LVDT_TOPICS
    )
    return "\n".join(rows) + (
        f"\n\n{r['soak_s']:.0f} s of wall time at real-time factor {r['real_time_factor']:g} "
        f"({plant:.0f} s of plant time), the cam at lambda = 1, zeta_a 0.33. "
        f"LVDT samples: {lost}; largest stamp step "
        + ", ".join(f"{n} {v * 1e3:.1f} ms" for n, v in r["largest_stamp_step_s"].items())
        + f". ERROR lines / aborts in the node logs: {r['log_errors_and_aborts'] or 'none'}. Goal: < "
        f"{GOAL_MB_PER_H:g} MB/h per process after warm-up, 0 lost. Load average at the end {load[0]:.2f} / "
        f"{load[1]:.2f} / {load[2]:.2f} on {os.cpu_count()} cores.\n"
    )


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2, default=str))
