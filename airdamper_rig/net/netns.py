"""A lab network on one machine: each host a network namespace on one bridge (tests, benchmarks, trials).

Needs root and iproute2. Every host gets ``eth0`` with 192.0.2.N/24 (TEST-NET-1, never routed), loopback
up, a multicast route, and its own ``/dev/shm`` (a bind mount per host), so Fast DDS's shared-memory
transport cannot join processes of two "hosts" the way it would join processes of one. The bridge lives
in a namespace of its own; nothing is added to the machine's own network namespace. ``down()`` removes
everything, also after a failure half way.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

SUBNET = "192.0.2"
# keep a host from reaching into this machine's shared memory: bind its own folder over /dev/shm
_SHM_WRAPPER = 'mount --bind "$0" /dev/shm && exec "$@"'


def _ip(*args: str) -> None:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise OSError(f"ip {' '.join(args)}: {proc.stderr.strip()}")


@dataclass
class Host:
    """One namespace: its name, address and the processes started in it."""

    name: str
    netns: str
    address: str
    shm_dir: Path
    processes: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` as run inside this host (its network namespace and its /dev/shm)."""
        return ["ip", "netns", "exec", self.netns, "sh", "-c", _SHM_WRAPPER, str(self.shm_dir), *argv]

    def start(self, argv: Sequence[str], env: Mapping[str, str], log: Path) -> subprocess.Popen[bytes]:
        """Start ``argv`` in this host, own process group, output to ``log``; stopped by LabNetwork.down()."""
        with open(log, "wb") as out:
            proc = subprocess.Popen(
                self.command(argv),
                env=dict(env),
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        self.processes.append(proc)
        return proc

    def run(
        self, argv: Sequence[str], env: Mapping[str, str], timeout_s: float
    ) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            self.command(argv), env=dict(env), capture_output=True, text=True, timeout=timeout_s
        )

    def stop_all(self, grace_s: float = 10.0) -> None:
        """SIGINT every process group started here, SIGKILL what is left after ``grace_s``."""
        for proc in self.processes:
            stop_group(proc, grace_s)


def stop_group(proc: subprocess.Popen[bytes], grace_s: float = 10.0) -> int:
    """SIGINT the process group of ``proc`` (started with start_new_session), SIGKILL it after ``grace_s``."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        except ProcessLookupError:
            proc.wait(5)
    return proc.returncode


class LabNetwork:
    """Hosts on one bridged 192.0.2.0/24; namespace names unique per instance (``ad<pid><random>-<host>``)."""

    def __init__(self, hosts: Sequence[str]) -> None:
        self.prefix = f"ad{os.getpid() % 100000}{secrets.token_hex(2)}"
        self.lan = f"{self.prefix}-lan"
        self.tmp = Path(tempfile.mkdtemp(prefix=f"{self.prefix}-"))
        self.hosts = {
            name: Host(name, f"{self.prefix}-{name}", f"{SUBNET}.{i + 1}", self.tmp / f"shm-{name}")
            for i, name in enumerate(hosts)
        }
        self._made: list[str] = []

    def __getitem__(self, name: str) -> Host:
        return self.hosts[name]

    def up(self) -> LabNetwork:
        try:
            self._add_netns(self.lan)
            _ip("-n", self.lan, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
            _ip("-n", self.lan, "link", "set", "br0", "up")
            for i, host in enumerate(self.hosts.values()):
                self._add_netns(host.netns)
                host.shm_dir.mkdir(mode=0o1777)
                port = f"p{i}"
                _ip(
                    "link",
                    "add",
                    "eth0",
                    "netns",
                    host.netns,
                    "type",
                    "veth",
                    "peer",
                    "name",
                    port,
                    "netns",
                    self.lan,
                )
                _ip("-n", self.lan, "link", "set", port, "master", "br0", "up")
                _ip("-n", host.netns, "addr", "add", f"{host.address}/24", "dev", "eth0")
                for dev in ("lo", "eth0"):
                    _ip("-n", host.netns, "link", "set", dev, "up")
                _ip("-n", host.netns, "route", "add", "224.0.0.0/4", "dev", "eth0")
        except BaseException:
            self.down()
            raise
        return self

    def _add_netns(self, name: str) -> None:
        _ip("netns", "add", name)
        self._made.append(name)

    def down(self) -> None:
        """Stop the processes started in the hosts, delete the namespaces (and so the links) and the files."""
        for host in self.hosts.values():
            host.stop_all()
        for name in reversed(self._made):
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
        self._made.clear()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> LabNetwork:
        return self.up()

    def __exit__(self, *exc: object) -> None:
        self.down()


def available() -> str:
    """'' when namespaces can be made here (root, iproute2), else the reason why not."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2 (ip) is not installed"
    return ""
