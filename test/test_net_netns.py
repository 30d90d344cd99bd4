"""Two hosts, one graph, across network namespaces: the secured (TLS) graph with a sweep and four intruders,
and the plain multi-host path (SUBNET discovery, ROS_STATIC_PEERS).

Hosts are namespaces on one bridge (airdamper_rig.net.netns): ``rig`` 192.0.2.1 runs sim_plant and the
drivers (``airdamper up --sim --only ...``), ``ws`` 192.0.2.2 (the lab workstation) runs the estimator and
the sweep, ``intruder`` 192.0.2.3 is anyone else on the lab network. Each host has its own /dev/shm, so
only the network joins them. Needs root (CI has it); one set of namespaces per module, removed at the end.
"""

from __future__ import annotations

import csv
import datetime as dt
import json
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from airdamper_rig.model import frf
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.net.check import process_sockets
from airdamper_rig.net.env import DEFAULT_PORT, NODE_PORT_SLOTS
from airdamper_rig.net.netns import Host, LabNetwork, available, stop_group
from airdamper_rig.net.pki import HostIdentity, create_ca, issue_host
from airdamper_rig.net.profile import profile_xml

VENV_BIN = Path(sys.executable).parent
PROBE = Path(__file__).with_name("net_probe.py")
RIG_NODES = "sim_plant,cam_motor,lvdt_base,lvdt_sprung,pressure_controller"
RIG_ADDRESS = "192.0.2.1"
INTRUDER_ZETA_A = 0.25  # what an intruder tries to command; the sweep runs at SWEEP_ZETA_A
# the graph's own target (config/rig.yaml, the sim's initial 2 bar): the sweep then has no thermal wait for
# the tank gas (105 s of plant after a change to 0.30; that wait is test_sweep's). The control probe's set of
# it still crosses TLS, and an intruder's 0.25 would show in every row's zeta_a.
SWEEP_ZETA_A = 0.33
DDS_VARS = (
    "ROS_AUTOMATIC_DISCOVERY_RANGE",
    "ROS_STATIC_PEERS",
    "ROS_LOCALHOST_ONLY",
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_BUILTIN_TRANSPORTS",
    "SKIP_DEFAULT_XML_FILE",
    "OPENSSL_CONF",
    "AIRDAMPER_NET",
    "AIRDAMPER_PEERS",
    "AIRDAMPER_NET_PROFILE",
)

pytestmark = [
    pytest.mark.integration,
    pytest.mark.graph,
    pytest.mark.skipif(bool(available()), reason=available() or "ok"),
]


@pytest.fixture(scope="module")
def lan() -> Iterator[LabNetwork]:
    with LabNetwork(["rig", "ws", "intruder"]) as network:
        yield network


@pytest.fixture(scope="module")
def domain() -> int:
    """One random domain for the module: the intruders know it (a domain ID is no secret)."""
    return random.SystemRandom().choice(range(1, 102))


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, HostIdentity]:
    """The lab's CA and hosts, plus every identity an intruder may hold."""
    root = tmp_path_factory.mktemp("pki")
    lab, other = root / "lab", root / "other"
    create_ca(lab)
    identities = {name: issue_host(lab, name) for name in ("rig", "ws")}
    past = dt.datetime.now(dt.UTC) - dt.timedelta(days=10)
    identities["expired"] = issue_host(lab, "expired", days=1, not_before=past)  # lab CA, but expired
    create_ca(other, common_name="some other CA")
    evil = issue_host(other, "evil")
    identities["other_ca"] = HostIdentity(lab / "ca.pem", evil.cert_pem, evil.key_pem)  # trusts the lab CA
    identities["self_signed"] = _self_signed(root / "self", lab / "ca.pem")
    return identities


def _self_signed(folder: Path, trusted_ca: Path) -> HostIdentity:
    """A self-signed certificate that even claims to be the rig (create_ca makes exactly that)."""
    create_ca(folder, common_name="rig")
    return HostIdentity(trusted_ca, folder / "ca.pem", folder / "ca.key")


def base_env(domain: int, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in DDS_VARS}
    env.update(ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1", **extra)
    return env


def rig_peer_ports() -> list[tuple[str, int]]:
    return [(RIG_ADDRESS, DEFAULT_PORT + i) for i in range(len(NODE_PORT_SLOTS))]


def intruder_env(variant: str, pki: dict[str, HostIdentity], domain: int, folder: Path) -> dict[str, str]:
    """The environment of one intruder: how it tries to join the rig's graph."""
    if variant == "plain_discovery":  # what a neighbour's ROS graph does: multicast + unicast to the rig
        return base_env(domain, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", ROS_STATIC_PEERS=RIG_ADDRESS)
    profile = folder / f"{variant}.xml"
    if variant == "plain_tcp":  # DDS over TCP without TLS to the rig's ports
        locators = "".join(
            f"<locator><tcpv4><address>{a}</address><physical_port>{p}</physical_port></tcpv4></locator>"
            for a, p in rig_peer_ports()
        )
        profile.write_text(
            '<?xml version="1.0" encoding="UTF-8"?><dds><profiles><transport_descriptors>'
            "<transport_descriptor><transport_id>t</transport_id><type>TCPv4</type>"
            "<maxInitialPeersRange>8</maxInitialPeersRange></transport_descriptor></transport_descriptors>"
            '<participant profile_name="p" is_default_profile="true"><rtps><userTransports>'
            "<transport_id>t</transport_id></userTransports><useBuiltinTransports>false</useBuiltinTransports>"
            f"<builtin><initialPeersList>{locators}</initialPeersList></builtin></rtps></participant>"
            "</profiles></dds>"
        )
    else:  # TLS with its own certificate, trusting the lab CA (so only the rig's check can stop it)
        profile.write_text(profile_xml(pki[variant], listen_port=None, peers=rig_peer_ports()))
    return base_env(
        domain, ROS_AUTOMATIC_DISCOVERY_RANGE="SYSTEM_DEFAULT", FASTRTPS_DEFAULT_PROFILES_FILE=str(profile)
    )


def start_probe(
    host: Host, env: dict[str, str], log: Path, seconds: float, zeta_a: float
) -> subprocess.Popen:
    return host.start([sys.executable, str(PROBE), str(seconds), str(zeta_a)], env, log)


def probe_result(proc: subprocess.Popen, log: Path, timeout_s: float) -> dict:
    proc.wait(timeout_s)
    lines = [line for line in log.read_text(errors="replace").splitlines() if line.startswith("{")]
    assert lines, f"probe printed no result:\n{log.read_text(errors='replace')[-3000:]}"
    return {**json.loads(lines[-1]), "exit_code": proc.returncode}


def start_up(host: Host, env: dict[str, str], nodes: str, run_dir: Path) -> subprocess.Popen:
    argv = [str(VENV_BIN / "airdamper"), "up", "--sim", "--quiet", "--only", nodes, "--run-dir", str(run_dir)]
    return host.start(argv, env, run_dir.with_suffix(".log"))


def wait_graph_up(proc: subprocess.Popen, log: Path, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = log.read_text(errors="replace") if log.exists() else ""
        if "graph up in" in text:
            return
        if proc.poll() is not None:
            break
        time.sleep(0.5)
    pytest.fail(f"graph not up (exit {proc.poll()}):\n{log.read_text(errors='replace')[-4000:]}")


def node_pids(log: Path) -> dict[str, int]:
    """node -> pid from the '[graph] started NODE (pid N)' lines of an `up` log (latest start wins)."""
    pids = {}
    for line in log.read_text(errors="replace").splitlines():
        if line.startswith("[graph] started "):
            words = line.split()
            pids[words[2]] = int(words[4].rstrip("),"))
    return pids


def ss(host: Host, *args: str) -> list[str]:
    out = host.run(["ss", "-H", *args], {"PATH": os.environ.get("PATH", "/usr/bin:/bin")}, 10)
    return [line for line in out.stdout.splitlines() if line.strip()]


def assert_within_one_percent_of_theory(curve: Path, count: int) -> None:
    with open(curve) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == count, rows
    geom = RigGeometry()
    for row in rows:
        lam, k, zeta_a = float(row["lambda"]), float(row["k"]), float(row["zeta_a"])
        assert zeta_a == pytest.approx(SWEEP_ZETA_A, rel=0.03), row
        theory = abs(frf.frf_three_element(lam, k, zeta_a, geom.system_damping_ratio, geom.tank_volume_ratio))
        assert float(row["mt1"]) == pytest.approx(float(np.asarray(theory)), rel=0.01), row
        window_s = float(row["t_end_s"]) - float(row["t_start_s"])
        for stream in ("n_base", "n_sprung"):  # 250 Hz per LVDT: every sample of the window arrived
            assert float(row[stream]) == pytest.approx(250.0 * window_s, abs=2.0), (stream, row)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_tls_graph_across_hosts_sweeps_and_keeps_intruders_out(
    lan: LabNetwork, pki: dict[str, HostIdentity], domain: int, tmp_path: Path
) -> None:
    rig, ws, intruder = lan["rig"], lan["ws"], lan["intruder"]
    rig_env = base_env(domain, AIRDAMPER_NET=str(pki["rig"].cert_pem.with_suffix("")))
    ws_env = base_env(
        domain, AIRDAMPER_NET=str(pki["ws"].cert_pem.with_suffix("")), AIRDAMPER_PEERS=RIG_ADDRESS
    )
    try:
        rig_up = start_up(rig, rig_env, RIG_NODES, tmp_path / "rig")
        ws_up = start_up(ws, ws_env, "transmissibility_estimator", tmp_path / "ws")
        wait_graph_up(rig_up, tmp_path / "rig.log")
        wait_graph_up(ws_up, tmp_path / "ws.log")

        # the rig listens on one TCP port per node; no UDP socket in either host outside loopback
        listening = {int(line.split()[3].rsplit(":", 1)[1]) for line in ss(rig, "-tln")}
        assert {DEFAULT_PORT + NODE_PORT_SLOTS.index(n) for n in RIG_NODES.split(",")} <= listening
        for host in (rig, ws):
            udp = [line.split()[3] for line in ss(host, "-uan")]
            assert all(address.startswith("127.0.0.1:") for address in udp), (host.name, udp)
        for name, pid in node_pids(tmp_path / "rig.log").items():
            sockets = process_sockets(pid)
            assert sockets.has_participant, (name, sockets)
            assert all(address == "127.0.0.1" for address, _ in sockets.udp), (name, sockets)
            assert DEFAULT_PORT + NODE_PORT_SLOTS.index(name) in sockets.tcp_listen, (name, sockets)

        # the workstation's own check: a TLS handshake with every port of the rig, both certificates accepted
        check = ws.run([str(VENV_BIN / "airdamper"), "net", "check"], ws_env, timeout_s=60)
        assert check.returncode == 0, check.stdout + check.stderr
        for name in RIG_NODES.split(","):
            port = DEFAULT_PORT + NODE_PORT_SLOTS.index(name)
            assert f"peer {RIG_ADDRESS}:{port}: TLS ok, certificate 'rig'" in check.stdout, check.stdout

        # four intruders (and an expired lab certificate) try while the lab's own probe shows what works
        variants = ["plain_discovery", "plain_tcp", "self_signed", "other_ca", "expired"]
        probes = {
            v: start_probe(
                intruder, intruder_env(v, pki, domain, tmp_path), tmp_path / f"{v}.log", 25, INTRUDER_ZETA_A
            )
            for v in variants
        }
        control = start_probe(ws, ws_env, tmp_path / "control.log", 25, SWEEP_ZETA_A)
        sweep_args = ["--lambda", "0.9,1.1", "--zeta-a", str(SWEEP_ZETA_A), "--no-record"]
        sweep = ws.run(
            [str(VENV_BIN / "airdamper"), "sweep", *sweep_args, "--out", str(tmp_path / "sweep")],
            ws_env,
            timeout_s=420,
        )
        seen = probe_result(control, tmp_path / "control.log", 60)
        results = {v: probe_result(p, tmp_path / f"{v}.log", 60) for v, p in probes.items()}
    finally:
        for host in (intruder, ws, rig):
            host.stop_all()

    assert sweep.returncode == 0, sweep.stdout[-2000:] + sweep.stderr[-4000:]
    assert_within_one_percent_of_theory(tmp_path / "sweep" / "curve.csv", 2)
    assert {"sim_plant", "pressure_controller", "lvdt_base"} <= set(seen["nodes"]), seen
    assert seen["samples"] > 0 and seen["param"] == "set", seen
    for variant, got in results.items():
        # Fast DDS 2.14's plain-TCP client may abort ("local_endpoint: Bad file descriptor") when the TLS
        # listener drops it: such an intruder got nothing up to its death, which is what is checked
        exit_code = got.pop("exit_code")
        assert exit_code == 0 or (variant == "plain_tcp" and exit_code == -signal.SIGABRT), (
            variant,
            exit_code,
        )
        assert got == {"nodes": [], "samples": 0, "param": "unreachable"}, (variant, got)


@pytest.mark.timeout(300)
def test_plain_multi_host_subnet_discovery_and_static_peers(
    lan: LabNetwork, domain: int, tmp_path: Path
) -> None:
    """Without AIRDAMPER_NET: SUBNET discovery (multicast) and ROS_STATIC_PEERS (unicast) both reach the rig,
    and so does anyone else on the subnet: the reason for the secured mode."""
    rig, ws, other = lan["rig"], lan["ws"], lan["intruder"]
    plain = base_env(domain + 100, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    multicast_off = ["ip", "link", "set", "eth0", "multicast", "off"]
    assert other.run(multicast_off, {"PATH": os.environ.get("PATH", "")}, 10).returncode == 0
    try:
        rig_up = start_up(rig, plain, RIG_NODES, tmp_path / "rig")
        wait_graph_up(rig_up, tmp_path / "rig.log")
        by_multicast = start_probe(ws, plain, tmp_path / "subnet.log", 15, SWEEP_ZETA_A)
        by_static_peer = start_probe(
            other, {**plain, "ROS_STATIC_PEERS": RIG_ADDRESS}, tmp_path / "static.log", 15, INTRUDER_ZETA_A
        )
        results = {
            "subnet": probe_result(by_multicast, tmp_path / "subnet.log", 60),
            "static_peers": probe_result(by_static_peer, tmp_path / "static.log", 60),
        }
        assert stop_group(rig_up) == 0
    finally:
        multicast_on = ["ip", "link", "set", "eth0", "multicast", "on"]
        other.run(multicast_on, {"PATH": os.environ.get("PATH", "")}, 10)
        for host in (other, ws, rig):
            host.stop_all()
    for how, got in results.items():
        assert {"sim_plant", "pressure_controller", "lvdt_base"} <= set(got["nodes"]), (how, got)
        assert got["samples"] > 0 and got["param"] == "set", (how, got)


GUARD_CHECK = """
import sys, time
from airdamper_rig.net import NetError
from airdamper_rig.net.env import net_config
from airdamper_rig.net.guard import NetGuard
guard = NetGuard(net_config())
deadline = time.monotonic() + 30
while True:
    try:
        guard.check([(sys.argv[1], int(sys.argv[2]))], force=True)
    except NetError as exc:
        print(exc)
        sys.exit(2)
    if guard.all_passed([sys.argv[1]]) or time.monotonic() > deadline:
        print("passed" if guard.all_passed([sys.argv[1]]) else "no participant")
        sys.exit(0)
    time.sleep(0.5)
"""


@pytest.mark.timeout(300)
def test_guard_refuses_processes_off_the_profile(
    lan: LabNetwork, pki: dict[str, HostIdentity], domain: int, tmp_path: Path
) -> None:
    """The check `up` runs on every node, on real Fast DDS processes in the rig host: a participant on the
    default transports (what a profile that fails to parse gives) and one listening on plain TCP are
    refused; the profile itself passes, TLS and client verification included."""
    rig = lan["rig"]
    rig_env = base_env(domain + 50, AIRDAMPER_NET=str(pki["rig"].cert_pem.with_suffix("")))
    plain_tcp_listener = tmp_path / "plain_tcp_listener.xml"
    port = DEFAULT_PORT + NODE_PORT_SLOTS.index("cam_motor")
    plain_tcp_listener.write_text(
        '<?xml version="1.0" encoding="UTF-8"?><dds><profiles><transport_descriptors>'
        f"<transport_descriptor><transport_id>t</transport_id><type>TCPv4</type><listening_ports><port>{port}"
        "</port></listening_ports></transport_descriptor></transport_descriptors>"
        '<participant profile_name="p" is_default_profile="true"><rtps><userTransports>'
        "<transport_id>t</transport_id></userTransports><useBuiltinTransports>false</useBuiltinTransports>"
        "</rtps></participant></profiles></dds>"
    )
    from airdamper_rig.net.env import apply_net_environment

    cases = {
        "default transports": base_env(domain + 50, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET"),
        "plain TCP": base_env(
            domain + 50,
            ROS_AUTOMATIC_DISCOVERY_RANGE="SYSTEM_DEFAULT",
            FASTRTPS_DEFAULT_PROFILES_FILE=str(plain_tcp_listener),
        ),
        "profile": dict(rig_env),
    }
    apply_net_environment(cases["profile"], node="cam_motor")
    verdicts = {}
    try:
        for label, env in cases.items():
            node = start_probe(rig, env, tmp_path / f"{label}.log", 40, SWEEP_ZETA_A)
            check = rig.run([sys.executable, "-c", GUARD_CHECK, "cam_motor", str(node.pid)], rig_env, 60)
            verdicts[label] = (check.returncode, check.stdout.strip() + check.stderr[-500:])
            stop_group(node)
    finally:
        rig.stop_all()
    assert verdicts["default transports"][0] == 2, verdicts
    assert "UDP sockets open to the network" in verdicts["default transports"][1], verdicts
    assert verdicts["plain TCP"][0] == 2, verdicts
    assert "cam_motor on TCP 7411 is not on the TLS profile (no TLS answer" in verdicts["plain TCP"][1], (
        verdicts
    )
    assert verdicts["profile"] == (0, "passed"), verdicts
