"""CPU of the Foxglove bridge at the graph's default rates (goal: <= 5 % of one core).

`airdamper up --sim --view`'s graph (bringup.Graph) runs on a private random domain with the cam at 2 Hz.
The bridge process's CPU time (utime + stime from /proc) is read over WINDOW_S of wall time in three states:
no client connected; a client subscribed to the topics of config/foxglove_layout.json (LAYOUT_TOPICS); a
client subscribed to every advertised topic. The client (airdamper_rig.view.foxglove_client) counts what it
receives, so the rates forwarded are part of the result.
"""

from __future__ import annotations

import os
import random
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


def _markdown(states: dict[str, dict[str, Any]]) -> str:
    lines = [
        "| bridge state | CPU [% of one core] | messages/s forwarded | goal |",
        "|---|---|---|---|",
    ]
    for name, s in states.items():
        total = sum(s["rates_hz"].values())
        lines.append(f"| {name} | {s['cpu_percent']:.1f} | {total:.0f} | <= {GOAL_PERCENT:g} |")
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
                ros.set_parameters("/cam_motor", {"excitation_hz": 0.0})
        finally:
            graph.stop()
    return {
        "window_s": WINDOW_S,
        "cam_hz": CAM_HZ,
        "states": states,
        "goal_met": states["layout topics"]["cpu_percent"] <= GOAL_PERCENT,
        "markdown": _markdown(states),
    }


if __name__ == "__main__":
    import json

    result = run()
    print(result.pop("markdown"))
    print(json.dumps(result, indent=2))
