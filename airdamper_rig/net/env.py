"""What a process needs in its environment to join the secured graph, built from AIRDAMPER_NET / _PEERS.

``AIRDAMPER_NET=DIR/NAME`` selects the host identity (DIR/ca.pem, DIR/NAME.pem, DIR/NAME.key).
``AIRDAMPER_PEERS=ADDR[:PORT][,ADDR...]`` makes this host connect to those hosts; without it the host
listens: each graph node on its own TCP port, ``AIRDAMPER_NET_PORT`` (7410) + the node's slot in
:data:`NODE_PORT_SLOTS`. Processes on one host talk over shared memory; hosts over TCP with TLS.
"""

from __future__ import annotations

import os
import socket
from collections.abc import MutableMapping
from dataclasses import dataclass

from airdamper_rig.contract import GRAPH_NODE_NAMES
from airdamper_rig.net import NetError
from airdamper_rig.net.pki import HostIdentity, PkiError, check_identity
from airdamper_rig.net.profile import openssl_conf, profile_xml, write_generated

NET_VAR = "AIRDAMPER_NET"
PEERS_VAR = "AIRDAMPER_PEERS"
PORT_VAR = "AIRDAMPER_NET_PORT"
DEFAULT_PORT = 7410
# The listening host gives each node its own TCP port (DDS participants are processes; one port each):
# base port + index here. A connecting host tries all of them on every peer.
NODE_PORT_SLOTS = (
    *GRAPH_NODE_NAMES,
    "bag_recorder",
)
# The variables the generated profile owns; anything the user set there would bypass it.
OWNED_VARS = (
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "SKIP_DEFAULT_XML_FILE",
    "FASTDDS_BUILTIN_TRANSPORTS",
    "OPENSSL_CONF",
    "ROS_AUTOMATIC_DISCOVERY_RANGE",
    "RMW_IMPLEMENTATION",
)


@dataclass(frozen=True)
class NetConfig:
    """One host's part in the secured graph."""

    identity: HostIdentity
    peers: tuple[tuple[str, int], ...]  # (IPv4 address, base TCP port) of each host to connect to
    base_port: int

    @property
    def listens(self) -> bool:
        """A host without peers is the listening one (the rig)."""
        return not self.peers

    def listen_port(self, node: str | None) -> int | None:
        """The TCP port ``node`` listens on (listening host, graph node), else None (connect only)."""
        if not self.listens or node not in NODE_PORT_SLOTS:
            return None
        return self.base_port + NODE_PORT_SLOTS.index(node)

    def peer_ports(self) -> list[tuple[str, int]]:
        """Every (address, port) a connecting host tries: each peer's whole node port range."""
        return [(addr, base + i) for addr, base in self.peers for i in range(len(NODE_PORT_SLOTS))]


def _port(text: str, what: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 1 <= port <= 65535 - len(NODE_PORT_SLOTS):
        raise NetError(f"{what} must be a TCP port 1..{65535 - len(NODE_PORT_SLOTS)}, got {text!r}")
    return port


def parse_peers(text: str, default_port: int) -> tuple[tuple[str, int], ...]:
    """'192.0.2.1,rig.lab:7500' -> ((ip, port), ...); names resolved to IPv4 now (NetError if they fail)."""
    peers = []
    for item in (p.strip() for p in text.split(",")):
        if not item:
            continue
        host, _, port_text = item.partition(":")
        port = _port(port_text, f"{PEERS_VAR} port in {item!r}") if port_text else default_port
        try:
            address = str(socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_STREAM)[0][4][0])
        except (socket.gaierror, UnicodeError):
            raise NetError(f"{PEERS_VAR}: cannot resolve {host!r} to an IPv4 address") from None
        peers.append((address, port))
    if not peers:
        raise NetError(f"{PEERS_VAR} is set but names no host: {text!r}")
    return tuple(peers)


def net_config(environ: MutableMapping[str, str] | None = None) -> NetConfig | None:
    """The NetConfig of an environment, or None when AIRDAMPER_NET is unset (plain DDS)."""
    env = os.environ if environ is None else environ
    spec = env.get(NET_VAR, "").strip()
    if not spec:
        if env.get(PEERS_VAR, "").strip():
            raise NetError(f"{PEERS_VAR} needs {NET_VAR}=DIR/NAME (the host's certificate) too")
        return None
    base = _port(env[PORT_VAR], PORT_VAR) if env.get(PORT_VAR) else DEFAULT_PORT
    peers = parse_peers(env[PEERS_VAR], base) if env.get(PEERS_VAR, "").strip() else ()
    return NetConfig(HostIdentity.from_spec(spec), peers, base)


def apply_net_environment(environ: MutableMapping[str, str] | None = None, node: str | None = None) -> bool:
    """Give ``environ`` (default os.environ) the secured profile when AIRDAMPER_NET is set; True if it did.

    ``node`` is the graph node the environment is for (its listening port). The profile files are
    checked and written before anything starts; NetError otherwise. Without ``node``, an environment
    that already carries a profile (a node started by ``airdamper up``) is left as it is.
    """
    env = os.environ if environ is None else environ
    config = net_config(env)
    if config is None:
        return False
    if node is None and env.get("FASTRTPS_DEFAULT_PROFILES_FILE") == env.get("AIRDAMPER_NET_PROFILE", "-"):
        return True
    rmw = env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if rmw != "rmw_fastrtps_cpp":
        raise NetError(f"{NET_VAR} needs RMW_IMPLEMENTATION=rmw_fastrtps_cpp (TLS is Fast DDS's), not {rmw}")
    try:
        check_identity(config.identity)
    except PkiError as exc:
        raise NetError(str(exc)) from None
    xml = write_generated(
        profile_xml(config.identity, listen_port=config.listen_port(node), peers=config.peer_ports()), ".xml"
    )
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = env["AIRDAMPER_NET_PROFILE"] = str(xml)
    env["SKIP_DEFAULT_XML_FILE"] = "1"  # no DEFAULT_FASTRTPS_PROFILES.xml from the working directory
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "NONE"  # a profile that fails to load leaves no transport at all
    env["OPENSSL_CONF"] = str(write_generated(openssl_conf(), ".cnf"))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"  # LOCALHOST/SUBNET would replace the transports
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    for name in ("ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY"):
        env.pop(name, None)
    return True
