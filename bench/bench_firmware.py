"""The board firmware under simavr (paced to wall time): command latency, sample-to-topic latency, CPU load.

- PING -> ACK: a bare pyserial client writes ``$PING*10`` to the LVDT board's pty and waits for the ACK
  (host write, pty, harness, 1 Mbaud UART into the AVR, the firmware's parser, its ACK back out).
- Sample to topic: the real ``lvdt_publisher`` node reads the board; a probe receives its JointStates. The
  instant each sample represents is known exactly from the harness's time base (the wall clock of AVR time
  0, the cycle at which the firmware started its timer, and the board's fixed sampling lattice at its boot
  rate), so latency = probe receipt - that instant; the node's stamp error (stamp - instant: what the clock
  mapping adds) comes with it.
- The firmware's own CPU load (1 - sleeping cycles / cycles) per board and rate, and what one harness costs
  the host per second of real time.
"""

from __future__ import annotations

import os
import random
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

LATENCY_PINGS = 400
TOPIC_SECONDS = 20.0
LOAD_POINTS = (
    ("lvdt", 250.0), ("lvdt", 500.0), ("lvdt", 2000.0), ("cam_motor", 100.0), ("cam_motor", 1000.0),
    ("cam_motor", 2000.0), ("pressure", 100.0), ("pressure", 2000.0),
)  # fmt: skip
BOOT_PERIOD_US = 4000  # the LVDT image boots at 250 Hz; the node asks for the same rate, so the lattice holds
CENTROID_US = 856  # firmware/common/adc.h ADC_CENTROID_TICKS(16) / 2: the stamp is the burst's centroid


def _percentiles(values: list[float], scale: float = 1e3) -> dict[str, float]:
    arr = np.asarray(values) * scale
    return {"p50": round(float(np.percentile(arr, 50)), 3), "p99": round(float(np.percentile(arr, 99)), 3),
            "max": round(float(arr.max()), 3), "n": int(arr.size)}  # fmt: skip


def _ping_latency() -> dict[str, Any]:
    from airdamper_rig.devices.firmware import FirmwareBoard
    from airdamper_rig.devices.protocol import Ack, Ping
    from airdamper_rig.devices.protocol_client import ProtocolClient

    rng = random.Random(1)
    with FirmwareBoard("lvdt") as board, ProtocolClient(board.port) as link:
        link.collect(0.5, keepalive=Ping())
        latencies = []
        for _ in range(LATENCY_PINGS):
            link.read()
            start = time.perf_counter()
            link.send(Ping())
            link.wait_for(lambda f: f == Ack("PING"), 2.0, poll_s=0.0)
            latencies.append(time.perf_counter() - start)
            time.sleep(rng.uniform(0.002, 0.02))  # arrive at any phase of the sampling
        return {**_percentiles(latencies), "rebases": board.status()["rebases"]}


def _topic_latency() -> dict[str, Any]:
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from airdamper_rig.devices.firmware import FirmwareBoard
    from airdamper_rig.rosclient import RosClient

    env = dict(os.environ, ROS_DOMAIN_ID=str(random.SystemRandom().randint(1, 101)))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    received: list[tuple[float, float]] = []  # (receipt wall time, stamp) [s]
    with tempfile.TemporaryDirectory() as tmp, FirmwareBoard("lvdt") as board:
        board.set_signal(0, "SINE", 2.5, 1.0, 2.0, 0.0)
        log = open(Path(tmp) / "lvdt.log", "wb")  # noqa: SIM115 - closed below
        node = subprocess.Popen(
            [str(Path(sys.executable).parent / "lvdt_publisher"), "--ros-args", "-r", "__node:=bench_lvdt",
             "-p", f"port:={board.port}", "-p", "topic:=/bench/lvdt", "-p", "sample_rate_hz:=250.0"],
            env=env, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        try:
            with RosClient(f"bench_firmware_{os.getpid()}") as probe:

                def on_msg(msg: Any) -> None:
                    received.append((time.time(), msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec))

                probe.subscribe("/bench/lvdt", JointState, on_msg, QoSProfile(depth=5000))
                deadline = time.monotonic() + 120.0
                while len(received) < 250 and time.monotonic() < deadline:
                    time.sleep(0.1)
                received.clear()  # from here on: steady state
                time.sleep(TOPIC_SECONDS)
                samples = list(received)
        finally:
            node.terminate()
            node.wait(10)
            log.close()
        timebase, status = board.timebase(), board.status()
    if len(samples) < 100:
        return {"error": "too few JointStates"}
    # the instant each sample represents, on the wall clock: AVR time 0 + timer start + the sampling lattice
    t0_s = timebase["wall0_realtime_ns"] * 1e-9 + timebase["timer1_start_cycle"] / timebase["cycles_per_s"]
    receipts, stamps = np.array(samples).T
    k = np.round((stamps - t0_s - CENTROID_US * 1e-6) / (BOOT_PERIOD_US * 1e-6))
    instants = t0_s + (CENTROID_US + BOOT_PERIOD_US * k) * 1e-6
    stamp_error = stamps - instants
    ambiguous = int(np.sum(np.abs(stamp_error) > 0.4 * BOOT_PERIOD_US * 1e-6))
    return {
        "sample_to_topic_ms": _percentiles(list(receipts - instants)),
        "stamp_error_ms": _percentiles(list(stamp_error)),
        "messages": len(samples),
        "ambiguous_joins": ambiguous,
        "rebases": status["rebases"],
    }


def _cpu_loads() -> list[dict[str, Any]]:
    from airdamper_rig.devices.firmware import FirmwareBoard
    from airdamper_rig.devices.protocol import CamSample, LvdtSample, Ping, PressureSample, SetRate
    from airdamper_rig.devices.protocol_client import ProtocolClient

    rows = []
    for kind, rate in LOAD_POINTS:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        with FirmwareBoard(kind) as board, ProtocolClient(board.port) as link:
            link.send(SetRate(rate))
            link.collect(0.3, keepalive=Ping())
            frames = link.collect(2.0, keepalive=Ping())
            status = board.status()
            wall_s = status["t_s"]
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        seqs = np.array([f.seq for f in frames if isinstance(f, LvdtSample | CamSample | PressureSample)])
        lost = int(np.sum((np.diff(seqs) % 65536) - 1))
        host_cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
        rows.append({"board": kind, "rate_hz": rate, "avr_cpu_load": status["cpu_load"], "lost": lost,
                     "host_cpu_per_s": round(host_cpu / wall_s, 3)})  # fmt: skip
    return rows


def _row(label: str, p: dict[str, float]) -> str:
    return f"| {label} | {p['p50']} | {p['p99']} | {p['max']} | {p['n']} |"


def _markdown(result: dict[str, Any]) -> str:
    ping, topic = result["ping_ack_ms"], result["topic"]
    lines = [
        "Board firmware (firmware/build/*.elf) under simavr, paced to wall time; latencies in ms.",
        "",
        "| what | p50 | p99 | max | n |",
        "|---|---|---|---|---|",
        _row("PING -> ACK (bare pyserial client, LVDT board)", ping),
    ]
    if "sample_to_topic_ms" in topic:
        lines += [
            _row("sample instant -> JointState at a probe (lvdt_publisher)", topic["sample_to_topic_ms"]),
            _row("JointState stamp - sample instant (the clock mapping)", topic["stamp_error_ms"]),
        ]
    lines += ["", "| board | rate [Hz] | firmware CPU load | samples lost | host CPU [core s per s] |",
              "|---|---|---|---|---|"]  # fmt: skip
    for r in result["cpu_load"]:
        load = f"{100 * r['avr_cpu_load']:.1f} %"
        lines.append(f"| {r['board']} | {r['rate_hz']:g} | {load} | {r['lost']} | {r['host_cpu_per_s']} |")
    return "\n".join(lines) + "\n"


def run() -> dict[str, Any]:
    from airdamper_rig.devices import firmware

    firmware.build()
    result: dict[str, Any] = {
        "ping_ack_ms": _ping_latency(),
        "topic": _topic_latency(),
        "cpu_load": _cpu_loads(),
    }
    result["markdown"] = _markdown(result)
    return result


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2, default=str))
