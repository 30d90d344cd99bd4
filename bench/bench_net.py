"""Added latency of the secured network: localhost vs across hosts, plain DDS vs TLS over TCP.

One publisher (250 Hz JointState, the LVDT stream's rate, QoS and type) and one subscriber
(bench/net_latency_peer.py), p50/p99 of the one-way latency over WINDOW_S after WARMUP_S:

- localhost plain: both in one namespace, the project default (LOCALHOST discovery: shared memory);
- localhost TLS: both in one namespace with AIRDAMPER_NET (shared memory: TLS is only between hosts);
- cross-host plain: namespaces ``rig`` and ``ws`` on a bridge, SUBNET discovery (UDP);
- cross-host TLS: the rig's publisher listens on lvdt_base's port, the ws subscriber connects (TCP + TLS).

Needs root (network namespaces, airdamper_rig.net.netns); the machine must be quiet for the numbers.
"""

from __future__ import annotations

import json
import os
import random
import sys
import tempfile
from pathlib import Path

import numpy as np

RATE_HZ = 250.0
WARMUP_S = 8.0
WINDOW_S = 20.0
PEER = Path(__file__).with_name("net_latency_peer.py")


def _env(domain: int, **extra: str) -> dict[str, str]:
    skip = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "AIRDAMPER_NET", "AIRDAMPER_PEERS")
    env = {k: v for k, v in os.environ.items() if k not in skip}
    env.update(ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1", **extra)
    return env


def _secured(env: dict[str, str], node: str | None) -> dict[str, str]:
    from airdamper_rig.net.env import apply_net_environment

    apply_net_environment(env, node)
    return env


def _measure(pub_host, sub_host, pub_env, sub_env, folder: Path) -> dict[str, float]:
    total_s = WARMUP_S + WINDOW_S
    pub = pub_host.start(
        [sys.executable, str(PEER), "pub", str(total_s + 4), str(RATE_HZ)], pub_env, folder / "pub.log"
    )
    sub_log = folder / "sub.log"
    sub = sub_host.start([sys.executable, str(PEER), "sub", str(total_s)], sub_env, sub_log)
    sub.wait(total_s + 60)
    pub.wait(60)
    lines = [line for line in sub_log.read_text().splitlines() if line.startswith("{")]
    latencies = np.array(json.loads(lines[-1])["latencies_ms"]) if lines else np.array([])
    window = latencies[-int(WINDOW_S * RATE_HZ) :]
    if window.size < 0.5 * WINDOW_S * RATE_HZ:
        return {"samples": int(window.size), "p50_ms": float("nan"), "p99_ms": float("nan")}
    return {
        "samples": int(window.size),
        "p50_ms": round(float(np.percentile(window, 50)), 3),
        "p99_ms": round(float(np.percentile(window, 99)), 3),
    }


def run() -> dict:
    from airdamper_rig.net.netns import LabNetwork, available
    from airdamper_rig.net.pki import create_ca, issue_host

    reason = available()
    if reason:
        return {"skipped": reason, "markdown": f"skipped: {reason}"}
    results: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp, LabNetwork(["rig", "ws"]) as lan:
        lab = Path(tmp) / "lab"
        create_ca(lab)
        rig_id, ws_id = issue_host(lab, "rig"), issue_host(lab, "ws")
        rig_spec, ws_spec = str(rig_id.cert_pem.with_suffix("")), str(ws_id.cert_pem.with_suffix(""))
        cases = {
            "localhost plain": ("rig", "rig", {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, {}),
            "localhost TLS": ("rig", "rig", {"AIRDAMPER_NET": rig_spec}, {"AIRDAMPER_NET": rig_spec}),
            "cross-host plain": ("rig", "ws", {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, {}),
            "cross-host TLS": (
                "rig",
                "ws",
                {"AIRDAMPER_NET": rig_spec},
                {"AIRDAMPER_NET": ws_spec, "AIRDAMPER_PEERS": lan["rig"].address},
            ),
        }
        for label, (pub_at, sub_at, pub_extra, sub_extra) in cases.items():
            domain = random.SystemRandom().choice(range(1, 102))
            pub_env, sub_env = _env(domain, **pub_extra), _env(domain, **{**pub_extra, **sub_extra})
            if "AIRDAMPER_NET" in pub_extra:
                pub_env, sub_env = _secured(pub_env, "lvdt_base"), _secured(sub_env, None)
            folder = Path(tmp) / label.replace(" ", "_")
            folder.mkdir()
            results[label] = _measure(lan[pub_at], lan[sub_at], pub_env, sub_env, folder)
            for host in lan.hosts.values():
                host.stop_all()
    rows = [f"| {label} | {r['samples']} | {r['p50_ms']} | {r['p99_ms']} |" for label, r in results.items()]
    markdown = "\n".join(
        [
            f"One-way latency of a {RATE_HZ:.0f} Hz JointState stream (reliable, depth 1000), "
            f"{WINDOW_S:.0f} s window",
            "",
            "| path | samples | p50 [ms] | p99 [ms] |",
            "|---|---|---|---|",
            *rows,
        ]
    )
    return {"cases": results, "rate_hz": RATE_HZ, "window_s": WINDOW_S, "markdown": markdown}
