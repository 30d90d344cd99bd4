"""The Fast DDS XML profile and the OpenSSL configuration that every process of a secured graph loads.

The participant profile (default profile of the process) turns Fast DDS's builtin transports off and uses
three: TCPv4 with TLS between hosts; on one host, UDPv4 bound to 127.0.0.1 only (discovery, as rmw's
LOCALHOST mode does, but unreachable from the network) and shared memory (data). A host either listens
(``listen_port``: the rig's nodes, one port each) or connects to its peers' ports (``peers``). Loopback UDP
is needed because Fast DDS cannot seed shared-memory discovery once initial peers are given (the XML has
no SHM locator) and, with a TCP transport, drops shared-memory unicast discovery locators.

Why an OpenSSL configuration too: Fast DDS 2.14 sets the TLS ``verify_mode`` on each connection's stream
only, and on an accepted connection it does so after the handshake (TCPChannelResourceSecure is built in
SecureSocketAccepted, once TCPAcceptorSecure's handshake has finished), so the listening side never asks
the client for a certificate, whatever the XML says. OpenSSL applies the ``system_default`` section of its
configuration to every SSL_CTX when it is created; ``VerifyMode = Peer, Require`` there makes the
listening side demand a client certificate and verify it against ``verify_file`` (the lab CA) before any
DDS byte flows. See docs/network.md.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

from airdamper_rig.net.pki import HostIdentity

PROFILE_NAME = "airdamper_net"
TLS_TRANSPORT = "airdamper_tls"
SHM_TRANSPORT = "airdamper_shm"
LOOPBACK_TRANSPORT = "airdamper_loopback"
LOOPBACK = "127.0.0.1"
# processes of one host that discover each other on loopback (participant IDs tried), as rmw's LOCALHOST
LOCAL_PARTICIPANTS = 32
XMLNS = "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"
# TLS 1.2+ only, no compression (CRIME), no SSLv2/3
TLS_OPTIONS = ("DEFAULT_WORKAROUNDS", "NO_COMPRESSION", "NO_SSLV2", "NO_SSLV3", "NO_TLSV1", "NO_TLSV1_1")
# participants per peer port that discovery tries (logical RTPS ports on one TCP connection)
MAX_INITIAL_PEERS_RANGE = 8


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrib: str) -> ET.Element:
    element = ET.SubElement(parent, tag, attrib)
    if text is not None:
        element.text = text
    return element


def profile_xml(identity: HostIdentity, *, listen_port: int | None, peers: Sequence[tuple[str, int]]) -> str:
    """The Fast DDS profile: TCPv4/TLS, loopback UDP, SHM; listens on ``listen_port``, connects to ``peers``.

    ``peers`` are (IPv4 address, TCP port) pairs. The TLS side that opens a connection verifies the
    listener's certificate against the lab CA (VERIFY_PEER); the listener's check comes from
    :func:`openssl_conf`.
    """
    dds = ET.Element("dds", xmlns=XMLNS)
    profiles = _sub(dds, "profiles")
    descriptors = _sub(profiles, "transport_descriptors")
    tcp = _sub(descriptors, "transport_descriptor")
    _sub(tcp, "transport_id", TLS_TRANSPORT)
    _sub(tcp, "type", "TCPv4")
    _sub(tcp, "maxInitialPeersRange", str(MAX_INITIAL_PEERS_RANGE))
    _sub(tcp, "enable_tcp_nodelay", "true")  # no Nagle wait: 250 Hz samples of ~100 bytes each
    if listen_port is not None:
        _sub(_sub(tcp, "listening_ports"), "port", str(listen_port))
    tls = _sub(tcp, "tls")
    _sub(tls, "private_key_file", str(identity.key_pem))
    _sub(tls, "cert_chain_file", str(identity.cert_pem))
    _sub(tls, "verify_file", str(identity.ca_pem))
    _sub(_sub(tls, "verify_mode"), "verify", "VERIFY_PEER")
    options = _sub(tls, "options")
    for option in TLS_OPTIONS:
        _sub(options, "option", option)
    _sub(tls, "handshake_role", "DEFAULT")
    loopback = _sub(descriptors, "transport_descriptor")
    _sub(loopback, "transport_id", LOOPBACK_TRANSPORT)
    _sub(loopback, "type", "UDPv4")
    _sub(loopback, "maxInitialPeersRange", str(LOCAL_PARTICIPANTS))
    _sub(_sub(loopback, "interfaceWhiteList"), "address", LOOPBACK)
    shm = _sub(descriptors, "transport_descriptor")
    _sub(shm, "transport_id", SHM_TRANSPORT)
    _sub(shm, "type", "SHM")
    participant = _sub(profiles, "participant", profile_name=PROFILE_NAME, is_default_profile="true")
    rtps = _sub(participant, "rtps")
    transports = _sub(rtps, "userTransports")
    for transport in (TLS_TRANSPORT, LOOPBACK_TRANSPORT, SHM_TRANSPORT):
        _sub(transports, "transport_id", transport)
    _sub(rtps, "useBuiltinTransports", "false")
    builtin = _sub(rtps, "builtin")
    # Explicit discovery locators (no multicast list, so no multicast socket on 0.0.0.0): this host's
    # processes find each other on loopback, other hosts through TCP.
    unicast = _sub(builtin, "metatrafficUnicastLocatorList")
    _sub(_sub(_sub(unicast, "locator"), "udpv4"), "address", LOOPBACK)
    _sub(_sub(_sub(unicast, "locator"), "tcpv4"), "physical_port", str(listen_port or 0))
    initial = _sub(builtin, "initialPeersList")
    _sub(_sub(_sub(initial, "locator"), "udpv4"), "address", LOOPBACK)
    for address, port in peers:
        tcpv4 = _sub(_sub(initial, "locator"), "tcpv4")
        _sub(tcpv4, "address", address)
        _sub(tcpv4, "physical_port", str(port))
    ET.indent(dds)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(dds, encoding="unicode") + "\n"


def openssl_conf() -> str:
    """OpenSSL configuration: every TLS context of the process demands and verifies the peer's certificate.

    ``Peer`` applies to contexts acting as TLS client, ``Require`` (= VERIFY_PEER |
    VERIFY_FAIL_IF_NO_PEER_CERT) to contexts acting as TLS server; TLS 1.2 is the floor.
    """
    return (
        "# generated by airdamper_rig.net: see docs/network.md\n"
        "openssl_conf = airdamper_openssl\n\n"
        "[airdamper_openssl]\n"
        "ssl_conf = airdamper_ssl\n\n"
        "[airdamper_ssl]\n"
        "system_default = airdamper_tls\n\n"
        "[airdamper_tls]\n"
        "MinProtocol = TLSv1.2\n"
        "VerifyMode = Peer, Require\n"
    )


def runtime_dir() -> Path:
    """A folder for generated files, private to this user (``$XDG_RUNTIME_DIR`` or the temp dir)."""
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    path = Path(base) / f"airdamper-net-{os.getuid()}"
    path.mkdir(mode=0o700, exist_ok=True)
    return path


def write_generated(text: str, suffix: str, directory: Path | None = None) -> Path:
    """Write ``text`` to ``<dir>/<sha256 prefix><suffix>`` atomically; same content, same file, no races."""
    directory = directory or runtime_dir()
    path = directory / f"{hashlib.sha256(text.encode()).hexdigest()[:16]}{suffix}"
    if not path.exists() or path.read_text() != text:
        fd, tmp = tempfile.mkstemp(dir=directory, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path
