"""CPU of the Foxglove bridge at the graph's default rates (goal: <= 5 % of a core), and of `airdamper view`.

`airdamper up --sim --view`'s graph (bringup.Graph) runs on a private random domain with the cam at 2 Hz.
The bridge process's CPU time (utime + stime from /proc) is read over WINDOW_S of wall time in three states:
no client connected; a client subscribed to the topics of config/foxglove_layout.json (LAYOUT_TOPICS); a
client subscribed to every advertised topic. The client (airdamper_rig.view.foxglove_client) counts what it
receives, so the rates forwarded are part of the result. Then `airdamper view` runs against the same graph
with one WebSocket client reading what a page would get (the page's drawing is the browser's CPU, not ours).
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

WINDOW_S = 20.0
SETTLE_S = 5.0
UP_TIMEOUT_S = 180.0
CAM_HZ = 2.0
GOAL_PERCENT = 5.0


def cpu_seconds(pid: int) -> float:
    """User + system CPU time [s] of a process so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _measure(pid: int, client: Any, sub_ids: dict[str, int]) -> dict[str, Any]:
    """Bridge CPU [% of one core] and the message rate per subscribed topic over WINDOW_S."""
    counts = {t: len(client.state.messages[i]) for t, i in sub_ids.items()} if client else {}
    cpu0, t0 = cpu_seconds(pid), time.monotonic()
    time.sleep(WINDOW_S)
    cpu1, t1 = cpu_seconds(pid), time.monotonic()
    rates = {t: (len(client.state.messages[i]) - counts[t]) / (t1 - t0) for t, i in sub_ids.items()}
    return {"cpu_percent": 100.0 * (cpu1 - cpu0) / (t1 - t0), "rates_hz": rates}


def _measure_view(port: int) -> dict[str, Any]:
    """CPU of an `airdamper view` process with one page-like client, and the samples/s it pushed."""
    from websockets.sync.client import connect

    view = subprocess.Popen(
        [str(Path(sys.executable).parent / "airdamper"), "view", "--port", str(port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                ws = connect(f"ws://127.0.0.1:{port}/ws", open_timeout=5)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        with ws:
            samples = 0
            end_settle = time.monotonic() + SETTLE_S
            while time.monotonic() < end_settle:
                ws.recv(timeout=5)
            cpu0, t0 = cpu_seconds(view.pid), time.monotonic()
            while time.monotonic() < t0 + WINDOW_S:
                msg = json.loads(ws.recv(timeout=5))
                if msg["op"] == "samples":
                    samples += sum(len(t) for t, _ in msg["streams"].values())
            cpu1, t1 = cpu_seconds(view.pid), time.monotonic()
    finally:
        view.send_signal(signal.SIGINT)
        view.wait(30)
    return {"cpu_percent": 100.0 * (cpu1 - cpu0) / (t1 - t0), "samples_per_s": samples / (t1 - t0)}


def _markdown(states: dict[str, dict[str, Any]], view: dict[str, Any]) -> str:
    lines = [
        "| bridge state | CPU [% of one core] | messages/s forwarded | goal |",
        "|---|---|---|---|",
    ]
    for name, s in states.items():
        total = sum(s["rates_hz"].values())
        lines.append(f"| {name} | {s['cpu_percent']:.1f} | {total:.0f} | <= {GOAL_PERCENT:g} |")
    lines.append(
        f"| `airdamper view`, one page | {view['cpu_percent']:.1f} | {view['samples_per_s']:.0f} samples | |"
    )
    layout = states.get("layout topics")
    if layout:
        lines += [
            "",
            "Rates forwarded with the layout's topics subscribed:",
            "",
            "| topic | Hz |",
            "|---|---|",
        ]
        lines += [f"| `{t}` | {r:.1f} |" for t, r in sorted(layout["rates_hz"].items())]
    return "\n".join(lines)


def run() -> dict[str, Any]:
    from airdamper_rig.bringup.graph import Graph
    from airdamper_rig.rosclient import RosClient
    from airdamper_rig.view import free_local_port
    from airdamper_rig.view.foxglove_client import FoxgloveClient
    from airdamper_rig.view.layout import LAYOUT_TOPICS

    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 101))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    port = free_local_port()
    states: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_view_") as tmp:
        graph = Graph(
            Path(tmp),
            sim=True,
            view=True,
            overrides={"foxglove_bridge": {"port": port}},
            report=lambda m: None,
        )
        graph.start()
        try:
            graph.wait_until_up(UP_TIMEOUT_S)
            pid = graph.process("foxglove_bridge").pid
            with RosClient("bench_view") as ros:
                ros.set_parameters("/cam_motor", {"excitation_hz": CAM_HZ})
                time.sleep(SETTLE_S)
                states["no client"] = _measure(pid, None, {})
                with FoxgloveClient(f"ws://127.0.0.1:{port}") as client:
                    subs = {t: client.subscribe(t) for t in LAYOUT_TOPICS}
                    time.sleep(SETTLE_S)
                    states["layout topics"] = _measure(pid, client, subs)
                    every = sorted({c["topic"] for c in client.state.channels.values()} - set(subs))
                    subs |= {t: client.subscribe(t) for t in every}
                    time.sleep(SETTLE_S)
                    states["every topic"] = _measure(pid, client, subs)
                view = _measure_view(free_local_port())
                ros.set_parameters("/cam_motor", {"excitation_hz": 0.0})
        finally:
            graph.stop()
    return {
        "window_s": WINDOW_S,
        "cam_hz": CAM_HZ,
        "states": states,
        "view": view,
        "goal_met": states["layout topics"]["cpu_percent"] <= GOAL_PERCENT,
        "markdown": _markdown(states, view),
    }


if __name__ == "__main__":
    result = run()
    print(result.pop("markdown"))
    print(json.dumps(result, indent=2))
