"""airdamper_rig.net without ROS processes: certificates, the generated profile, the environment, the checks.

The end-to-end proofs (two hosts, intruders, sweep) are in test/test_net_netns.py.
"""

from __future__ import annotations

import datetime as dt
import os
import socket
import subprocess
import sys
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from airdamper_rig.net import NetError
from airdamper_rig.net import guard as net_guard
from airdamper_rig.net.check import ListenerMissingError, _address, process_sockets, verify_process
from airdamper_rig.net.env import DEFAULT_PORT, NODE_PORT_SLOTS, apply_net_environment, net_config
from airdamper_rig.net.isolation import DISCOVERY_PROFILE, ensure_dds_isolation
from airdamper_rig.net.pki import HostIdentity, PkiError, check_identity, create_ca, issue_host
from airdamper_rig.net.profile import openssl_conf, profile_xml

VENV_BIN = Path(sys.executable).parent
NS = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"


@pytest.fixture
def lab(tmp_path: Path) -> Path:
    lab_dir = tmp_path / "lab"
    create_ca(lab_dir)
    issue_host(lab_dir, "rig")
    issue_host(lab_dir, "ws")
    return lab_dir


def test_ca_and_host_certificates(lab: Path) -> None:
    for name in ("ca.key", "rig.key", "ws.key"):
        assert (lab / name).stat().st_mode & 0o777 == 0o600, name
    ca = x509.load_pem_x509_certificate((lab / "ca.pem").read_bytes())
    rig = x509.load_pem_x509_certificate((lab / "rig.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert not rig.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    usages = rig.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert {u.dotted_string for u in usages} == {"1.3.6.1.5.5.7.3.1", "1.3.6.1.5.5.7.3.2"}  # server + client
    rig.verify_directly_issued_by(ca)
    cert = check_identity(HostIdentity.from_spec(lab / "rig"))
    assert cert.not_valid_after_utc - cert.not_valid_before_utc >= dt.timedelta(days=365)


def test_nothing_is_overwritten(lab: Path) -> None:
    before = (lab / "rig.key").read_bytes()
    with pytest.raises(PkiError, match="already exist"):
        issue_host(lab, "rig")
    with pytest.raises(PkiError, match="already exist"):
        create_ca(lab)
    assert (lab / "rig.key").read_bytes() == before
    with pytest.raises(PkiError, match="host name"):
        issue_host(lab, "../evil")
    with pytest.raises(PkiError, match="net ca"):
        issue_host(lab.parent / "nolab", "rig")


def test_identity_check_refuses_what_peers_would_refuse(lab: Path, tmp_path: Path) -> None:
    past = dt.datetime.now(dt.UTC) - dt.timedelta(days=30)
    issue_host(lab, "old", days=2, not_before=past)
    with pytest.raises(PkiError, match=r"old\.pem expired on .* issue a new one: airdamper net issue"):
        check_identity(HostIdentity.from_spec(lab / "old"))
    other = tmp_path / "other"
    create_ca(other)
    issue_host(other, "evil")
    (lab / "evil.pem").write_bytes((other / "evil.pem").read_bytes())
    os.link(other / "evil.key", lab / "evil.key")
    with pytest.raises(PkiError, match="not issued by the lab CA"):
        check_identity(HostIdentity.from_spec(lab / "evil"))
    mixed = HostIdentity(lab / "ca.pem", lab / "rig.pem", lab / "ws.key")
    with pytest.raises(PkiError, match="not the private key"):
        check_identity(mixed)
    (lab / "ws.key").chmod(0o644)
    with pytest.raises(PkiError, match="readable by others"):
        check_identity(HostIdentity.from_spec(lab / "ws"))
    with pytest.raises(PkiError, match="not found"):
        check_identity(HostIdentity.from_spec(lab / "nobody"))


def test_encrypted_key_is_refused(lab: Path) -> None:
    key = serialization.load_pem_private_key((lab / "rig.key").read_bytes(), password=None)
    locked = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.BestAvailableEncryption(b"secret"),
    )
    (lab / "rig.key").write_bytes(locked)
    with pytest.raises(PkiError, match="cannot read"):
        check_identity(HostIdentity.from_spec(lab / "rig"))


def _transports(xml: str) -> dict[str, ET.Element]:
    root = ET.fromstring(xml)
    return {d.findtext(f"{NS}transport_id"): d for d in root.iter(f"{NS}transport_descriptor")}


def test_profile_has_tls_between_hosts_and_loopback_only_within_one(lab: Path) -> None:
    identity = HostIdentity.from_spec(lab / "ws")
    xml = profile_xml(identity, listen_port=None, peers=[("192.0.2.1", 7410), ("192.0.2.1", 7411)])
    root = ET.fromstring(xml)
    transports = _transports(xml)
    assert sorted(d.findtext(f"{NS}type") for d in transports.values()) == ["SHM", "TCPv4", "UDPv4"]
    udp = next(d for d in transports.values() if d.findtext(f"{NS}type") == "UDPv4")
    assert [a.text for a in udp.iter(f"{NS}address")] == ["127.0.0.1"]  # bound to loopback only
    participant = root.find(f"{NS}profiles/{NS}participant")
    assert participant is not None and participant.get("is_default_profile") == "true"
    assert participant.findtext(f"{NS}rtps/{NS}useBuiltinTransports") == "false"
    used = [t.text for t in participant.iterfind(f"{NS}rtps/{NS}userTransports/{NS}transport_id")]
    assert sorted(used) == sorted(transports)
    tcp = next(d for d in transports.values() if d.findtext(f"{NS}type") == "TCPv4")
    assert tcp.find(f"{NS}listening_ports") is None
    assert tcp.findtext(f"{NS}enable_tcp_nodelay") == "true"
    assert tcp.findtext(f"{NS}tls/{NS}verify_file") == str(identity.ca_pem)
    assert tcp.findtext(f"{NS}tls/{NS}cert_chain_file") == str(identity.cert_pem)
    assert tcp.findtext(f"{NS}tls/{NS}private_key_file") == str(identity.key_pem)
    assert tcp.findtext(f"{NS}tls/{NS}verify_mode/{NS}verify") == "VERIFY_PEER"
    peers = [
        (loc.findtext(f"{NS}address"), loc.findtext(f"{NS}physical_port"))
        for loc in participant.iter(f"{NS}tcpv4")
    ]
    assert peers == [(None, "0"), ("192.0.2.1", "7410"), ("192.0.2.1", "7411")]  # announced, then peers
    builtin = participant.find(f"{NS}rtps/{NS}builtin")
    assert builtin is not None and builtin.find(f"{NS}metatrafficMulticastLocatorList") is None
    udp_peers = [a.text for a in builtin.iterfind(f".//{NS}udpv4/{NS}address")]
    assert udp_peers == ["127.0.0.1", "127.0.0.1"]  # discovery on this host: loopback only
    listener = _transports(profile_xml(identity, listen_port=7412, peers=[]))
    ports = [p.text for p in listener[next(iter(listener))].iter(f"{NS}port")]
    assert ports == ["7412"]


def test_openssl_conf_makes_every_context_verify_its_peer() -> None:
    conf = openssl_conf()
    assert "system_default = airdamper_tls" in conf
    assert "VerifyMode = Peer, Require" in conf
    assert "MinProtocol = TLSv1.2" in conf


def test_environment_of_the_listening_and_the_connecting_host(lab: Path) -> None:
    env = {"AIRDAMPER_NET": str(lab / "rig"), "ROS_STATIC_PEERS": "10.0.0.9", "ROS_LOCALHOST_ONLY": "1"}
    assert apply_net_environment(env, node="cam_motor")
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert env["FASTDDS_BUILTIN_TRANSPORTS"] == "NONE"
    assert env["SKIP_DEFAULT_XML_FILE"] == "1"
    assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    assert "ROS_STATIC_PEERS" not in env and "ROS_LOCALHOST_ONLY" not in env
    assert "VerifyMode" in Path(env["OPENSSL_CONF"]).read_text()
    xml = Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).read_text()
    assert f"<port>{DEFAULT_PORT + NODE_PORT_SLOTS.index('cam_motor')}</port>" in xml
    profile = env["FASTRTPS_DEFAULT_PROFILES_FILE"]
    apply_net_environment(env)  # a node's own ensure_dds_isolation keeps the profile it was started with
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == profile
    ws = {"AIRDAMPER_NET": str(lab / "ws"), "AIRDAMPER_PEERS": "192.0.2.1, 192.0.2.7:7500"}
    config = net_config(ws)
    assert config is not None and not config.listens and config.listen_port("cam_motor") is None
    ports = config.peer_ports()
    assert len(ports) == 2 * len(NODE_PORT_SLOTS)
    assert ports[0] == ("192.0.2.1", 7410) and ports[-1] == ("192.0.2.7", 7500 + len(NODE_PORT_SLOTS) - 1)
    apply_net_environment(ws, node="transmissibility_estimator")
    assert "<listening_ports>" not in Path(ws["FASTRTPS_DEFAULT_PROFILES_FILE"]).read_text()


def test_every_graph_node_has_a_port_slot() -> None:
    from airdamper_rig.bringup.graph import graph_nodes

    assert {n.name for n in graph_nodes(sim=True)} <= set(NODE_PORT_SLOTS)


RIG = "{lab}/rig"


@pytest.mark.parametrize(
    ("env", "message"),
    [
        ({"AIRDAMPER_PEERS": "192.0.2.1"}, "needs AIRDAMPER_NET"),
        ({"AIRDAMPER_NET": RIG, "AIRDAMPER_PEERS": " , "}, "names no host"),
        ({"AIRDAMPER_NET": RIG, "AIRDAMPER_PEERS": "192.0.2.1:http"}, "must be a TCP port"),
        ({"AIRDAMPER_NET": RIG, "AIRDAMPER_NET_PORT": "0"}, "must be a TCP port"),
        ({"AIRDAMPER_NET": RIG, "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}, "needs RMW_IMPLEMENTATION"),
        ({"AIRDAMPER_NET": "/nonexistent/rig"}, "not found"),
    ],
)
def test_bad_network_settings_fail_closed(lab: Path, env: dict[str, str], message: str) -> None:
    environ = {key: value.format(lab=lab) for key, value in env.items()}
    with pytest.raises(NetError, match=message):
        ensure_dds_isolation(environ)
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in environ


def test_plain_dds_stays_localhost_by_default() -> None:
    env: dict[str, str] = {}
    ensure_dds_isolation(env)
    assert env == {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(DISCOVERY_PROFILE),
    }


def test_the_discovery_profile_announces_every_half_second_and_yields_to_a_users_profile() -> None:
    """Fast DDS's defaults but the SPDP announcement period (3 s -> 0.5 s); a profile file the user set, or
    another RMW, is left alone; a secured graph gets its own profile instead."""
    root = ET.parse(DISCOVERY_PROFILE).getroot()
    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    participant = root.find("f:profiles/f:participant", ns)
    assert participant is not None and participant.get("is_default_profile") == "true"
    announcement = participant.find("f:rtps/f:builtin/f:discovery_config/f:leaseAnnouncement", ns)
    assert announcement is not None
    period_s = (
        int(announcement.findtext("f:sec", "", ns)) + int(announcement.findtext("f:nanosec", "", ns)) * 1e-9
    )
    assert period_s == 0.5
    # nothing else: participant, rtps, builtin, discovery_config, leaseAnnouncement, sec, nanosec
    assert len(list(participant.iter())) == 7
    mine = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my_profile.xml"}
    ensure_dds_isolation(mine)
    assert mine["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/etc/my_profile.xml"
    cyclone = {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    ensure_dds_isolation(cyclone)
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in cyclone


def test_cli_ca_issue_and_refusals(tmp_path: Path) -> None:
    airdamper = str(VENV_BIN / "airdamper")
    lab = tmp_path / "lab"
    ok = subprocess.run([airdamper, "net", "ca", str(lab)], capture_output=True, text=True)
    assert ok.returncode == 0 and (lab / "ca.pem").is_file(), ok.stderr
    ok = subprocess.run([airdamper, "net", "issue", str(lab), "rig"], capture_output=True, text=True)
    assert ok.returncode == 0 and "valid until" in ok.stdout, ok.stderr
    again = subprocess.run([airdamper, "net", "issue", str(lab), "rig"], capture_output=True, text=True)
    assert again.returncode == 2 and again.stderr.count("\n") == 1 and "already exist" in again.stderr
    issue_host(lab, "old", days=1, not_before=dt.datetime.now(dt.UTC) - dt.timedelta(days=3))
    env = {**os.environ, "AIRDAMPER_NET": str(lab / "old")}
    up = subprocess.run([airdamper, "up", "--sim"], capture_output=True, text=True, env=env, timeout=60)
    assert up.returncode == 2, up.stderr
    assert up.stderr.count("\n") == 1 and "expired on" in up.stderr and "Traceback" not in up.stderr
    env["AIRDAMPER_NET"] = str(lab / "rig")
    bad = subprocess.run([airdamper, "up", "--only", "nope"], capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and "--only names nodes not in the graph: nope" in bad.stderr


def test_address_decoding() -> None:
    assert _address("0100007F:1CF2") == ("127.0.0.1", 7410)
    assert _address("00000000000000000000000001000000:0016") == ("::1", 22)


def test_socket_check_sees_udp_and_listeners() -> None:
    """The check on a real process: a UDP socket is refused, a TCP listener is seen."""
    code = (
        "import socket, sys, time\n"
        "t = socket.socket(); t.bind(('127.0.0.1', 0)); t.listen()\n"
        "u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
        "if sys.argv[1] == 'udp': u.bind(('0.0.0.0', 0))\n"
        "if sys.argv[1] == 'loopback': u.bind(('127.0.0.1', 0))\n"
        "print(t.getsockname()[1], flush=True); time.sleep(30)\n"
    )
    for mode in ("udp", "loopback", "tcp"):
        proc = subprocess.Popen([sys.executable, "-c", code, mode], stdout=subprocess.PIPE, text=True)
        try:
            port = int(proc.stdout.readline())  # type: ignore[union-attr]
            sockets = process_sockets(proc.pid)
            assert port in sockets.tcp_listen and sockets.has_participant  # a listener: judged at once
            if mode == "udp":
                assert len(sockets.udp) == 1 and sockets.udp[0][0] == "0.0.0.0"
                with pytest.raises(NetError, match=r"UDP sockets open to the network .* not on the TLS"):
                    verify_process(proc.pid, "probe", None)
            elif mode == "loopback":
                assert len(sockets.udp) == 1 and sockets.udp[0][0] == "127.0.0.1"
                assert verify_process(proc.pid, "probe", port)  # loopback UDP is unreachable from the network
            else:
                assert sockets.udp == []
                assert verify_process(proc.pid, "probe", port)
                with pytest.raises(NetError, match=f"does not listen on TCP {port + 1}"):
                    verify_process(proc.pid, "probe", port + 1)
        finally:
            proc.kill()
            proc.wait()
    with pytest.raises(FileNotFoundError):
        process_sockets(proc.pid)


def test_socket_check_of_this_process() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.bind(("127.0.0.1", 0))
        assert udp.getsockname() in process_sockets(os.getpid()).udp


def test_run_gives_a_node_its_port(lab: Path) -> None:
    from airdamper_rig.bringup.graph import node_name_of

    assert node_name_of("lvdt_publisher", ["--ros-args", "-r", "__node:=lvdt_sprung"]) == "lvdt_sprung"
    assert node_name_of("cam_motor", ["--ros-args", "-p", "port:=/dev/ttyUSB0"]) == "cam_motor"
    env = {**os.environ, "AIRDAMPER_NET": str(lab / "rig")}
    which = subprocess.run(
        [
            str(VENV_BIN / "airdamper"),
            "run",
            "--which",
            "lvdt_publisher",
            "--ros-args",
            "-r",
            "__node:=lvdt_sprung",
        ],
        capture_output=True,
        text=True,
        env=env,
    )
    assert which.returncode == 0, which.stderr


def test_the_guard_gives_a_participant_its_grace_for_the_listener_then_refuses(monkeypatch) -> None:
    """Fast DDS may map its shared memory (the participant exists) before its TCP listener is up: the guard
    waits LISTENER_GRACE_S for it, then refuses; a restarted process (another pid) gets a grace of its own."""
    clock = [100.0]

    def no_listener(pid: int, name: str, port: int | None) -> bool:
        raise ListenerMissingError(f"{name} (pid {pid}) does not listen on TCP {port}")

    monkeypatch.setattr(net_guard, "verify_process", no_listener)
    monkeypatch.setattr(net_guard, "time", types.SimpleNamespace(monotonic=lambda: clock[0]))
    guard = net_guard.NetGuard(types.SimpleNamespace(listen_port=lambda name: 7412))  # type: ignore[arg-type]
    guard.check([("lvdt_base", 42)], force=True)
    clock[0] += net_guard.LISTENER_GRACE_S - 0.5
    guard.check([("lvdt_base", 42)], force=True)
    clock[0] += 1.0
    with pytest.raises(NetError, match="does not listen on TCP 7412"):
        guard.check([("lvdt_base", 42)], force=True)
    guard.check([("lvdt_base", 43)], force=True)
    assert not guard.all_passed(["lvdt_base"])
