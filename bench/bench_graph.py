"""Highest real-time factor the whole simulated graph sustains with zero lost LVDT samples.

`airdamper up --sim`'s graph (bringup.Graph) runs on a private random domain; a probe subscribes to
/lvdt/base and /lvdt/sprung (reliable, deep queue, like the estimator) and to /diagnostics. The sim_plant's
``real_time_factor`` is raised step by step at run time. At each step, after a settling period, two
sim_plant diagnostics snapshots WINDOW_S apart give the plant time and the number of samples each LVDT
board emitted (``samples_lvdt_*``, the ground truth); the samples that arrived on /lvdt/* with stamps in
that plant-time window are counted (stamps are device time mapped to ROS time, one message per sample):

- lost on topic = emitted - received. The driver's device-clock -> ROS-time mapping jitters by up to half a
  sample period, and after a change of real-time factor its bias wanders until its 30 s fit window holds only
  the new regime (hence the settling of SETTLE_PLANT_S plant seconds), so samples at the window edges may be
  counted on the wrong side: |lost| <= EDGE_TOLERANCE (5 samples, in windows of
  2500 * RTF samples) counts as none. Real overload losses (DDS history overflow) grow with the window;
- lost in driver = the drivers' own sequence gaps plus frames they could not stamp (lvdt_* /diagnostics
  ``sequence_gaps`` + ``unclocked``, exact);
- lag = wall time from the second snapshot until every stream delivered a sample stamped after it (the
  window's samples are counted only then, so late samples are not counted as lost);
- achieved real-time factor = plant-time advance / wall time between the snapshots (the plant slows down
  rather than dropping samples).

A step is sustained when nothing was lost, the lag is <= MAX_LAG_S (a growing backlog ends in losses) and
the achieved factor is >= 90 % of the requested one.
"""

from __future__ import annotations

import importlib.util
import os
import random
import tempfile
import time
from pathlib import Path
from typing import Any

RTF_LADDER = (1.0, 2.0, 3.0, 5.0, 8.0, 13.0, 20.0, 35.0, 50.0, 100.0)
SETTLE_S = 6.0  # wall seconds, at least
SETTLE_PLANT_S = 35.0  # plant seconds: the drivers' clock mapping fits over the last 30 s of device time
WINDOW_S = 10.0
EDGE_TOLERANCE = 5  # samples: window edges (jitter and bias drift of the device-clock mapping)
UP_TIMEOUT_S = 180.0
CATCH_UP_TIMEOUT_S = 30.0  # wall seconds to wait for the window's last samples to arrive
MAX_LAG_S = 2.0  # a step whose samples arrive later than this (wall) after the plant made them is not kept up
LVDT_NODES = ("lvdt_base", "lvdt_sprung")
TOPICS = {"lvdt_base": "/lvdt/base", "lvdt_sprung": "/lvdt/sprung"}


def _stamp_s(msg: Any) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _collect(client: Any, topic: str, msg_type: Any, qos: Any) -> list[Any]:
    received: list[Any] = []
    client.subscribe(topic, msg_type, received.append, qos)
    return received


def _missing_nodes() -> list[str]:
    from airdamper_rig.bringup.graph import graph_nodes

    modules = {f"airdamper_rig.nodes.{n.executable}" for n in graph_nodes(sim=True)}
    return sorted(m for m in modules if importlib.util.find_spec(m) is None)


def _latest_values(diagnostics: list[Any], node: str, start: int = 0) -> dict[str, str] | None:
    """Key/values of ``node``'s newest status on /diagnostics among messages[start:], or None."""
    for array in reversed(diagnostics[start:]):
        for status in array.status:
            if status.name.lstrip("/") == node:
                return {kv.key: kv.value for kv in status.values}
    return None


def _plant_snapshot(diagnostics: list[Any], timeout_s: float = 30.0) -> tuple[float, float, dict[str, int]]:
    """(wall time, plant time, samples emitted per LVDT board) from the next sim_plant diagnostics."""
    start = len(diagnostics)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        values = _latest_values(diagnostics, "sim_plant", start)
        if values is not None and "plant_time_s" in values:
            emitted = {n: int(float(values[f"samples_{n}"])) for n in LVDT_NODES}
            return time.monotonic(), float(values["plant_time_s"]), emitted
        time.sleep(0.02)
    raise TimeoutError("no sim_plant diagnostics with plant_time_s and samples_lvdt_* in time")


def _driver_gaps(diagnostics: list[Any], node: str) -> int:
    values = _latest_values(diagnostics, node) or {}
    return int(float(values.get("sequence_gaps", 0))) + int(float(values.get("unclocked", 0)))


def _wait_for_stamps(streams: dict[str, list[Any]], plant_s: float, timeout_s: float) -> float | None:
    """Wall seconds until every stream delivered a sample stamped after ``plant_s`` (None: not in time)."""
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        if all(msgs and _stamp_s(msgs[-1]) > plant_s for msgs in streams.values()):
            return time.monotonic() - start
        time.sleep(0.05)
    return None


def _measure_step(probe: Any, streams: dict[str, list[Any]], diags: list[Any], rtf: float) -> dict[str, Any]:
    from rclpy.parameter import Parameter

    client = probe.parameter_client("/sim_plant")
    result = probe.wait_for(client.set_parameters([Parameter("real_time_factor", value=rtf)]), 30.0)
    if not result.results[0].successful:
        return {"requested_rtf": rtf, "error": result.results[0].reason}
    time.sleep(max(SETTLE_S, SETTLE_PLANT_S / rtf))
    arrived0 = {n: len(streams[n]) for n in LVDT_NODES}
    gaps0 = {n: _driver_gaps(diags, n) for n in LVDT_NODES}
    wall0, plant0, emitted0 = _plant_snapshot(diags)
    time.sleep(WINDOW_S)
    wall1, plant1, emitted1 = _plant_snapshot(diags)
    catch_up_s = _wait_for_stamps(streams, plant1, CATCH_UP_TIMEOUT_S)
    received = {n: sum(plant0 < _stamp_s(m) <= plant1 for m in list(streams[n])) for n in LVDT_NODES}
    emitted = {n: emitted1[n] - emitted0[n] for n in LVDT_NODES}
    lost_topic = {n: emitted[n] - received[n] for n in LVDT_NODES}
    lost_driver = {n: _driver_gaps(diags, n) - gaps0[n] for n in LVDT_NODES}
    achieved = (plant1 - plant0) / (wall1 - wall0)
    lost = any(abs(v) > EDGE_TOLERANCE for v in lost_topic.values()) or any(lost_driver.values())
    lagging = catch_up_s is None or catch_up_s > MAX_LAG_S
    last = {n: round(_stamp_s(streams[n][-1]), 3) if streams[n] else None for n in LVDT_NODES}
    return {
        "requested_rtf": rtf,
        "achieved_rtf": round(achieved, 3),
        "plant_window_s": [round(plant0, 3), round(plant1, 3)],
        "wall_window_s": round(wall1 - wall0, 3),
        "arrived_during_step": {n: len(streams[n]) - arrived0[n] for n in LVDT_NODES},
        "last_stamp_s": last,
        "catch_up_s": None if catch_up_s is None else round(catch_up_s, 3),
        "samples_emitted": emitted,
        "samples_received": received,
        "lost_on_topic": lost_topic,
        "lost_in_driver": lost_driver,
        "sustained": not lost and not lagging and achieved >= 0.9 * rtf,
    }


def _markdown(steps: list[dict[str, Any]], best: float | None, rate_hz: float, one_process: bool) -> str:
    rows = [
        "| RTF asked | achieved | emitted (base/sprung) | received | lost: topic | lost: driver | lag | ok |",
        "|---:|---:|---:|---:|---:|---:|---:|:-:|",
    ]
    for s in steps:
        if "error" in s:
            rows.append(f"| {s['requested_rtf']:g} | - | - | - | - | - | - | refused: {s['error']} |")
            continue
        em, rx, lt, ld = (
            s[k] for k in ("samples_emitted", "samples_received", "lost_on_topic", "lost_in_driver")
        )
        lag = f"{s['catch_up_s']:.2g} s" if s["catch_up_s"] is not None else f"> {CATCH_UP_TIMEOUT_S:g} s"
        rows.append(
            f"| {s['requested_rtf']:g} | {s['achieved_rtf']:.3g} | {em['lvdt_base']}/{em['lvdt_sprung']} | "
            f"{rx['lvdt_base']}/{rx['lvdt_sprung']} | {lt['lvdt_base']}/{lt['lvdt_sprung']} | "
            f"{ld['lvdt_base']}/{ld['lvdt_sprung']} | {lag} | {'yes' if s['sustained'] else 'no'} |"
        )
    verdict = f"**{best:g}x**" if best else "none of the steps"
    mode = "up --sim --one-process`, one process" if one_process else "up --sim`, six processes"
    head = (
        f"Whole simulated graph (`airdamper {mode}), "
        f"LVDT boards at {rate_hz:g} Hz, "
        f"{WINDOW_S:g} s wall window per step. Highest real-time factor sustained with zero lost LVDT "
        f"samples (sim_plant's emitted count vs /lvdt/* arrivals, +/-{EDGE_TOLERANCE} for the window edges; "
        f"driver sequence gaps exact): {verdict}."
    )
    return head + "\n\n" + "\n".join(rows) + "\n"


def run() -> dict[str, Any]:
    missing = _missing_nodes()
    if missing:
        reason = f"skipped: node modules not written yet: {', '.join(missing)}"
        return {"skipped": reason, "markdown": reason + "\n"}
    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(102, 200))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from airdamper_rig.bringup.graph import Graph
    from airdamper_rig.rosclient import RosClient

    one_process = os.environ.get("BENCH_ONE_PROCESS", "") == "1"  # `up --one-process`
    options = {"one_process": True} if one_process else {}
    steps: list[dict[str, Any]] = []
    with (
        tempfile.TemporaryDirectory(prefix="bench_graph_") as tmp,
        Graph(Path(tmp), report=lambda _m: None, **options) as graph,
    ):
        graph.wait_until_up(UP_TIMEOUT_S)
        with RosClient(f"bench_graph_{os.getpid()}") as probe:
            reliable = QoSProfile(depth=50000, reliability=ReliabilityPolicy.RELIABLE)
            streams = {n: _collect(probe, TOPICS[n], JointState, reliable) for n in LVDT_NODES}
            diags = _collect(probe, "/diagnostics", DiagnosticArray, 200)
            for node in ("/lvdt_base", "/sim_plant"):
                probe.wait_for_parameter_services(node, 60.0)
            rate = probe.wait_for(
                probe.parameter_client("/lvdt_base").get_parameters(["sample_rate_hz"]), 30.0
            )
            rate_hz = float(rate.values[0].double_value)
            for rtf in RTF_LADDER:
                step = _measure_step(probe, streams, diags, rtf)
                steps.append(step)
                if not step.get("sustained"):
                    break
    sustained = [s["requested_rtf"] for s in steps if s.get("sustained")]
    best = max(sustained) if sustained else None
    load = os.getloadavg()
    markdown = _markdown(steps, best, rate_hz, one_process) + (
        f"\nLoad average at the end: {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1/5/15 min) on "
        f"{os.cpu_count()} cores; other work on the machine lowers the result.\n"
    )
    return {
        "one_process": one_process,
        "max_sustained_rtf": best,
        "lvdt_sample_rate_hz": rate_hz,
        "window_s": WINDOW_S,
        "edge_tolerance_samples": EDGE_TOLERANCE,
        "steps": steps,
        "load_average": load,
        "markdown": markdown,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2, default=str))
