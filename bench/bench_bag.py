"""Bag benchmarks: offline replay throughput, the recorder's CPU on the rig's traffic, and its highest
loss-free record rate.

Replay: a synthetic stepped-sine sweep bag (both storages), timed for decoding alone (MCAP bulk path and
the generic rosbags reader) and for the whole replay (decode + estimator pipeline, curve not plotted).

Recorder CPU: a real ``bag_recorder`` process (use_sim_time, the topics ``airdamper sweep`` records) and
this process publishing the traffic of ``make demo`` at real-time factor 1 (RIG_TRAFFIC_HZ: LVDTs, cam,
pressure loop, ground truth, /clock, /diagnostics); the recorder's user + system CPU seconds
(/proc/PID/stat) over MEASURE_S of wall time after discovery, as a share of one core.

Loss-free rate: the same recorder recording every topic, and this process publishing reliable
JointState messages (serialized once, then only the position patched) on TOPICS_PER_STEP topics at each
aggregate rate of RATES_HZ for RECORD_S; the bag's count per topic against what was published.
"""

from __future__ import annotations

import os
import random
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

RATES_HZ = (2000, 5000, 10000, 20000, 30000, 40000)
TOPICS_PER_STEP = 4
RECORD_S = 3.0
MEASURE_S = 20.0
SETTLE_S = 3.0
# make demo's traffic at real-time factor 1 [messages/s]: sim_plant's 10 ms ticks, the 250 Hz LVDT boards,
# the 100 Hz cam and pressure boards and the pressure loop's outputs, 1 Hz /diagnostics from 7 nodes
RIG_TRAFFIC_HZ = {
    "/lvdt/base": 250.0,
    "/lvdt/sprung": 250.0,
    "/cam/joint_state": 100.0,
    "/damper/pressure": 100.0,
    "/damper/pressure_setpoint": 100.0,
    "/damper/valve_command": 100.0,
    "/damper/zeta_a": 100.0,
    "/damper/k": 100.0,
    "/sim/ground_truth": 100.0,
    "/clock": 100.0,  # the sim's rate before 2026-12-15 (50 Hz now): kept, a little more than the demo
    "/diagnostics": 7.0,
}
SWEEP_TOPICS = (*RIG_TRAFFIC_HZ, "/transmissibility/point", "/transmissibility/curve")


def _best(fn: Callable[[], Any], repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def replay_throughput(root: Path) -> list[dict]:
    from airdamper_rig.bag.replay import load_streams, run_pipeline
    from airdamper_rig.bag.synthetic import write_sweep_bag
    from airdamper_rig.estimation.pipeline import EstimatorConfig

    rows = []
    freqs = [1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0]
    for storage in ("mcap", "sqlite3"):
        bag = root / f"sweep_{storage}"
        write_sweep_bag(bag, storage=storage, frequencies_hz=freqs, dwell_s=[40.0] * len(freqs), cam=True)
        n = load_streams(bag).n_samples
        config = EstimatorConfig(natural_frequency_hz=2.478)
        t_fast = _best(lambda b=bag: load_streams(b))
        t_generic = _best(lambda b=bag: load_streams(b, fast=False), repeats=1)
        t_full = _best(lambda b=bag, c=config: run_pipeline(load_streams(b), c), repeats=1)
        rows.append(
            {
                "storage": storage,
                "samples": n,
                "bag_mb": round(sum(p.stat().st_size for p in bag.iterdir()) / 1e6, 1),
                "decode_samples_per_s": round(n / t_fast),
                "decode_generic_samples_per_s": round(n / t_generic),
                "replay_samples_per_s": round(n / t_full),
            }
        )
    return rows


def cpu_seconds(pid: int) -> float:
    """User + system CPU time [s] of a process (/proc/PID/stat, clock ticks)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _Traffic:
    """Publishers of pre-serialized messages (CDR bytes; JointState position[0] patched with a counter)."""

    def __init__(self, node: Any, rates_hz: dict[str, float]) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from airdamper_rig.bag.types import message_class

        self.rates_hz = rates_hz
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.templates = {t: _template(t) for t in rates_hz}
        self.publishers = {
            t: node.create_publisher(message_class(msgtype), t, qos)
            for t, (msgtype, _, _) in self.templates.items()
        }
        self.sent = dict.fromkeys(rates_hz, 0)

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() for p in self.publishers.values()):
                return True
            time.sleep(0.1)
        return False

    def run(self, duration_s: float) -> float:
        """Publish every topic at its rate for ``duration_s`` (paced in 2 ms slots); returns the wall time."""
        t0 = time.monotonic()
        n_total = {t: int(r * duration_s) for t, r in self.rates_hz.items()}
        done = dict.fromkeys(self.rates_hz, 0)
        while any(done[t] < n_total[t] for t in done):
            elapsed = time.monotonic() - t0
            for topic, rate in self.rates_hz.items():
                due = min(n_total[topic], int(elapsed * rate) + 1)
                _, buf, offset = self.templates[topic]
                publish = self.publishers[topic].publish
                for i in range(done[topic], due):
                    if offset:
                        struct.pack_into("<d", buf, offset, float(i))
                    publish(bytes(buf))
                done[topic] = max(done[topic], due)
            time.sleep(0.002)
        for topic, n in done.items():
            self.sent[topic] += n
        return time.monotonic() - t0


def _template(topic: str) -> tuple[str, bytearray, int]:
    """(type, CDR bytes, offset of position[0] to patch or 0) of a representative message on ``topic``."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    from airdamper_rig.cdr import joint_state_layout

    if topic == "/sim/ground_truth":
        msg: Any = JointState(name=["base", "sprung_mass", "p_chamber", "p_tank", "p_op", "cam"])
        msg.position = [0.0] * 6
    elif topic.startswith("/cam/"):
        msg = JointState(name=["cam"], position=[0.0], velocity=[0.0])
    elif topic.startswith(("/lvdt/", "/bench/")):
        msg = JointState(name=["base"], position=[0.0])
    elif topic == "/clock":
        msg = Clock()
    elif topic == "/diagnostics":
        values = [KeyValue(key=f"key{i}", value="1.234") for i in range(8)]
        msg = DiagnosticArray(status=[DiagnosticStatus(name="/node", message="streaming", values=values)])
    elif topic.startswith("/damper/pressure"):
        msg = FluidPressure(fluid_pressure=2e5)
    else:
        msg = Float64()
    raw = serialize_message(msg)
    msgtype = type(msg).__module__.split(".")[0] + "/msg/" + type(msg).__name__
    offset = joint_state_layout(raw).position if isinstance(msg, JointState) else 0
    return msgtype, bytearray(raw), offset


class _Recorder:
    """A bag_recorder process on a private domain; SIGINT at exit."""

    def __init__(self, bag: Path, params: list[str], env: dict[str, str]) -> None:
        exe = Path(sys.executable).parent / "bag_recorder"
        args = [str(exe), "--ros-args", "-p", f"output:={bag}"]
        for p in params:
            args += ["-p", p]
        self.proc = subprocess.Popen(
            args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
        )

    def stop(self) -> float:
        """SIGINT and wait; returns the seconds the clean stop took."""
        start = time.monotonic()
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5)
        return time.monotonic() - start


def _ros(env: dict[str, str]) -> tuple[Any, Any]:
    import rclpy

    os.environ.update(env)
    context = rclpy.Context()
    rclpy.init(context=context)
    return context, rclpy.create_node("bench_publisher", context=context)


def _env() -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.SystemRandom().randint(120, 200)))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def recorder_cpu(root: Path, extra_params: tuple[str, ...] = ()) -> dict:
    """The recorder's CPU share on make demo's traffic (sweep topics, use_sim_time)."""
    env = _env()
    bag = root / f"rig_{len(list(root.iterdir()))}"
    topics = "[" + ",".join(f"'{t}'" for t in SWEEP_TOPICS) + "]"
    recorder = _Recorder(bag, [f"topics:={topics}", "use_sim_time:=true", *extra_params], env)
    context, node = _ros(env)
    try:
        traffic = _Traffic(node, RIG_TRAFFIC_HZ)
        if not traffic.wait_for_subscribers(60):
            raise RuntimeError("the recorder did not subscribe within 60 s")
        traffic.run(SETTLE_S)
        cpu0 = cpu_seconds(recorder.proc.pid)
        wall = traffic.run(MEASURE_S)
        cpu = cpu_seconds(recorder.proc.pid) - cpu0
        time.sleep(1.0)
    finally:
        stop_s = recorder.stop()
        node.destroy_node()
        context.try_shutdown()
    from airdamper_rig.bag.reader import bag_info

    counts = {t.name: t.count for t in bag_info(bag).topics}
    return {
        "messages_per_s": round(sum(RIG_TRAFFIC_HZ.values())),
        "cpu_core_share": round(cpu / wall, 4),
        "cpu_us_per_message": round(1e6 * cpu / (wall * sum(RIG_TRAFFIC_HZ.values())), 1),
        "recorded_all": all(counts.get(t, 0) == n for t, n in traffic.sent.items()),
        "clean_stop_s": round(stop_s, 2),
        "params": list(extra_params),
    }


def record_rates(root: Path, extra_params: tuple[str, ...] = ()) -> list[dict]:
    """Bag count against published count at each aggregate rate (TOPICS_PER_STEP topics each)."""
    from airdamper_rig.bag.reader import bag_info

    env = _env()
    bag = root / f"record_{len(list(root.iterdir()))}"
    recorder = _Recorder(bag, ["all_topics:=true", *extra_params], env)
    context, node = _ros(env)
    steps = {}
    try:
        for rate in RATES_HZ:
            topics = {f"/bench/r{rate}_{j}": rate / TOPICS_PER_STEP for j in range(TOPICS_PER_STEP)}
            steps[rate] = _Traffic(node, topics)
        if not all(t.wait_for_subscribers(60) for t in steps.values()):
            raise RuntimeError("the recorder did not subscribe within 60 s")
        walls, cpus = {}, {}
        for rate, traffic in steps.items():
            cpu0 = cpu_seconds(recorder.proc.pid)
            walls[rate] = traffic.run(RECORD_S)
            cpus[rate] = cpu_seconds(recorder.proc.pid) - cpu0
            time.sleep(1.0)
        time.sleep(1.0)
    finally:
        recorder.stop()
        node.destroy_node()
        context.try_shutdown()
    counts = {t.name: t.count for t in bag_info(bag).topics}
    rows = []
    for rate, traffic in steps.items():
        published = sum(traffic.sent.values())
        recorded = sum(counts.get(t, 0) for t in traffic.sent)
        rows.append(
            {
                "rate_hz": rate,
                "achieved_publish_hz": round(published / walls[rate]),
                "published": published,
                "recorded": recorded,
                "lossless": recorded == published,
                "recorder_cpu_core_share": round(cpus[rate] / walls[rate], 3),
            }
        )
    return rows


def run() -> dict:
    with tempfile.TemporaryDirectory(prefix="bench_bag_") as tmp:
        replay = replay_throughput(Path(tmp))
        cpu = recorder_cpu(Path(tmp))
        record = record_rates(Path(tmp))
    lossless = [
        r["rate_hz"] for r in record if r["lossless"] and r["achieved_publish_hz"] >= 0.95 * r["rate_hz"]
    ]
    lines = [
        "Replay (synthetic sweep: base + sprung LVDT at 500 Hz each, cam at 50 Hz, 8 dwells of 40 s):",
        "",
        "| storage | LVDT samples | bag MB | decode (bulk) samples/s | decode (rosbags reader) samples/s "
        "| replay incl. estimator samples/s |",
        "|---|---|---|---|---|---|",
        *(
            f"| {r['storage']} | {r['samples']} | {r['bag_mb']} | {r['decode_samples_per_s']:,} "
            f"| {r['decode_generic_samples_per_s']:,} | {r['replay_samples_per_s']:,} |"
            for r in replay
        ),
        "",
        f"Recorder CPU on make demo's traffic ({cpu['messages_per_s']} messages/s on {len(RIG_TRAFFIC_HZ)} "
        f"topics, use_sim_time, {MEASURE_S:.0f} s): {100 * cpu['cpu_core_share']:.1f} % of a core "
        f"({cpu['cpu_us_per_message']} us per message); every message recorded: "
        f"{'yes' if cpu['recorded_all'] else 'no'}; clean stop took {cpu['clean_stop_s']} s.",
        "",
        f"Record (bag_recorder process, reliable JointState on {TOPICS_PER_STEP} topics, {RECORD_S:.0f} s "
        "per "
        "aggregate rate):",
        "",
        "| aggregate rate Hz | achieved publish Hz | published | recorded | lossless | recorder CPU (core) |",
        "|---|---|---|---|---|---|",
        *(
            f"| {r['rate_hz']} | {r['achieved_publish_hz']} | {r['published']} | {r['recorded']} "
            f"| {'yes' if r['lossless'] else 'no'} | {100 * r['recorder_cpu_core_share']:.0f} % |"
            for r in record
        ),
        "",
        f"Highest loss-free record rate: {max(lossless) if lossless else 'none'} Hz aggregate "
        f"(of {list(RATES_HZ)}; a rate counts only when the publisher reached 95 % of it).",
    ]
    return {"replay": replay, "recorder_cpu": cpu, "record": record, "markdown": "\n".join(lines)}


if __name__ == "__main__":
    print(run()["markdown"])
