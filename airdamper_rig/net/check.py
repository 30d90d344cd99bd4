"""Fail-closed check of a running process: does its DDS participant really use the secured profile?

Read from /proc (Linux): the socket inodes among ``/proc/<pid>/fd`` matched against the tables of the
process's network namespace (``/proc/<pid>/net/{tcp,tcp6,udp,udp6}``), and its mapped Fast DDS
shared-memory segments (``/dev/shm/fastrtps_*`` in ``/proc/<pid>/maps``), which say that its participant
exists. A process on the secured profile has no UDP socket outside loopback (the builtin UDP transports
are off; the profile's own UDP is bound to 127.0.0.1) and, on the listening host, a TCP listener on its
node port.
"""

from __future__ import annotations

import ipaddress
import os
import socket
import ssl
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from airdamper_rig.net import NetError

if TYPE_CHECKING:
    from airdamper_rig.net.pki import HostIdentity

TCP_LISTEN = 0x0A
SHM_PREFIX = "/dev/shm/fastrtps_"
# how long a TLS listener gets to refuse our certificate after the handshake (TLS 1.3 alerts come late)
REFUSAL_WAIT_S = 3.0


@dataclass
class ProcessSockets:
    """What a process has open: sockets by kind and whether a Fast DDS participant lives in it."""

    tcp_listen: set[int] = field(default_factory=set)  # local ports
    tcp_other: list[tuple[str, int, str, int]] = field(default_factory=list)  # local addr/port, remote
    udp: list[tuple[str, int]] = field(default_factory=list)  # local addr/port
    has_participant: bool = False  # Fast DDS shared memory mapped, or a TCP listener open


def _address(hex_addr: str) -> tuple[str, int]:
    """'0100007F:1CF2' (/proc/net: 32-bit words, little-endian) -> ('127.0.0.1', 7410)."""
    host, port = hex_addr.split(":")
    raw = bytes.fromhex(host)
    swapped = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
    return str(ipaddress.ip_address(swapped)), int(port, 16)


def process_sockets(pid: int) -> ProcessSockets:
    """Sockets and shared-memory files of process ``pid`` (OSError if it is gone or not ours to read)."""
    inodes: set[int] = set()
    result = ProcessSockets()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in os.listdir(fd_dir):
        try:
            target = os.readlink(fd_dir / fd)
        except OSError:
            continue  # closed meanwhile
        if target.startswith("socket:["):
            inodes.add(int(target[8:-1]))
    for table in ("tcp", "tcp6", "udp", "udp6"):
        lines = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        for line in lines:
            cols = line.split()
            if int(cols[9]) not in inodes:
                continue
            local = _address(cols[1])
            if table.startswith("udp"):
                result.udp.append(local)
            elif int(cols[3], 16) == TCP_LISTEN:
                result.tcp_listen.add(local[1])
            else:
                result.tcp_other.append((*local, *_address(cols[2])))
    # a participant exists once its transports are up: our profile's shared memory, or any DDS listener
    result.has_participant = bool(result.tcp_listen) or SHM_PREFIX in Path(f"/proc/{pid}/maps").read_text()
    return result


class ListenerMissingError(NetError):
    """A participant exists but does not listen on its TCP port (yet: its shared memory may come first)."""


def verify_process(pid: int, name: str, listen_port: int | None) -> bool:
    """Raise NetError when process ``pid`` (node ``name``) is off the secured profile.

    Returns False while its participant does not exist yet (nothing to judge), True once it passed.
    """
    sockets = process_sockets(pid)
    exposed = [(a, p) for a, p in sockets.udp if not ipaddress.ip_address(a).is_loopback]
    if exposed:
        shown = ", ".join(f"{a}:{p}" for a, p in sorted(exposed)[:4])
        raise NetError(
            f"{name} (pid {pid}) has UDP sockets open to the network ({shown}): it came up on the "
            "default DDS transports, not on the TLS profile; refusing to run"
        )
    if not sockets.has_participant:
        return False
    if listen_port is not None and listen_port not in sockets.tcp_listen:
        raise ListenerMissingError(
            f"{name} (pid {pid}) does not listen on TCP {listen_port}: the TLS profile did not load; "
            "refusing to run"
        )
    return True


def _await_refusal(tls: ssl.SSLSocket, wait_s: float, where: str) -> None:
    """Read for ``wait_s``: a refusal (alert or close) raises, silence means the listener accepted us."""
    tls.settimeout(wait_s)
    try:
        if tls.recv(1) == b"":
            raise NetError(f"{where} closed the TLS connection at once")
    except TimeoutError:
        pass


def probe_tls(
    address: str,
    port: int,
    identity: HostIdentity | None,
    ca_pem: Path,
    *,
    refusal_wait_s: float = REFUSAL_WAIT_S,
    timeout_s: float = 5.0,
) -> str:
    """TLS handshake with the listener at address:port, as a client holding ``identity`` (or no certificate).

    Verifies the listener's certificate against ``ca_pem`` and returns its common name once the listener
    kept the connection open for ``refusal_wait_s`` (it accepted us). Raises NetError with the TLS reason
    when the handshake fails or the listener refuses our certificate (in TLS 1.3 that alert comes after
    the handshake, hence the read).
    """
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    context.check_hostname = False  # host certificates name hosts, not addresses; the CA is the boundary
    context.load_verify_locations(cafile=str(ca_pem))
    if identity is not None:
        context.load_cert_chain(str(identity.cert_pem), str(identity.key_pem))
    try:
        with (
            socket.create_connection((address, port), timeout=timeout_s) as raw,
            context.wrap_socket(raw) as tls,
        ):
            cert = tls.getpeercert() or {}
            if refusal_wait_s > 0:
                _await_refusal(tls, refusal_wait_s, f"{address}:{port}")
    except ssl.SSLError as exc:
        raise NetError(f"TLS with {address}:{port} failed: {exc.reason or exc}") from None
    except TimeoutError:
        raise NetError(f"no TLS answer from {address}:{port} within {timeout_s:g} s") from None
    except OSError as exc:
        raise NetError(f"cannot reach {address}:{port}: {exc.strerror or exc}") from None
    subject: Any = cert.get("subject", ())
    names = [pair[1] for rdn in subject for pair in rdn if pair[0] == "commonName"]
    return str(names[0]) if names else "?"
