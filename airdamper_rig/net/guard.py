"""The fail-closed guard of a graph on the secured network: every node is checked until it passes.

A node passes once its participant exists, it has no UDP socket and, on the listening host, its TCP port
(within ``LISTENER_GRACE_S`` of the participant: Fast DDS may map its shared memory first) speaks TLS,
presents a lab certificate and refuses a client without one (so the OpenSSL configuration that makes the
listener verify clients is in force). After that it is watched for UDP sockets only. A process that
restarts is checked again from the start.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from airdamper_rig.net import NetError
from airdamper_rig.net.check import ListenerMissingError, probe_tls, verify_process

if TYPE_CHECKING:
    from airdamper_rig.net.env import NetConfig

LOOPBACK = "127.0.0.1"
LISTENER_GRACE_S = 10.0  # a participant without its TCP listener this long is off the profile


def verify_listener(config: NetConfig, name: str, port: int) -> None:
    """NetError unless ``port`` on this host is TLS with a lab certificate and demands client certificates."""
    try:
        probe_tls(LOOPBACK, port, config.identity, config.identity.ca_pem, refusal_wait_s=0.0)
    except NetError as exc:
        raise NetError(f"{name} on TCP {port} is not on the TLS profile ({exc}); refusing to run") from None
    try:
        probe_tls(LOOPBACK, port, None, config.identity.ca_pem)
    except NetError:
        return  # refused a client without a certificate: as it must
    raise NetError(
        f"{name} accepts TLS clients without a certificate on TCP {port}: the OpenSSL configuration that "
        "makes it verify clients is not in force; refusing to run"
    )


class NetGuard:
    """Checks the processes of a graph against ``config``; ``check`` raises NetError on the first failure."""

    def __init__(self, config: NetConfig, interval_s: float = 1.0) -> None:
        self.config = config
        self.interval_s = interval_s
        self._passed: dict[str, int] = {}  # node -> pid that passed
        self._unlistened: dict[str, tuple[int, float]] = {}  # node -> (pid, first seen without its listener)
        self._next_s = 0.0
        self._lock = threading.Lock()  # the supervising loop and wait_until_up both check

    def check(self, processes: Iterable[tuple[str, int | None]], *, force: bool = False) -> None:
        """Check (name, pid) pairs, at most once per interval unless ``force``; dead pids are skipped."""
        with self._lock:
            now = time.monotonic()
            if not force and now < self._next_s:
                return
            self._next_s = now + self.interval_s
            self._check(list(processes))

    def _check(self, processes: list[tuple[str, int | None]]) -> None:
        for name, pid in processes:
            if pid is None:
                continue
            port = self.config.listen_port(name)
            try:
                ready = verify_process(pid, name, port)
            except FileNotFoundError:
                continue  # exited meanwhile: the supervisor deals with it
            except ListenerMissingError:
                if self._within_listener_grace(name, pid):
                    continue
                raise
            if ready and self._passed.get(name) != pid:
                if port is not None:
                    verify_listener(self.config, name, port)
                self._passed[name] = pid

    def _within_listener_grace(self, name: str, pid: int) -> bool:
        """Whether ``pid`` was first seen without its listener less than ``LISTENER_GRACE_S`` ago."""
        now = time.monotonic()
        seen_pid, since = self._unlistened.get(name, (None, now))
        if seen_pid != pid:
            self._unlistened[name] = (pid, now)
            since = now
        return now - since < LISTENER_GRACE_S

    def all_passed(self, names: Iterable[str]) -> bool:
        return all(name in self._passed for name in names)


def refuse_off_profile(context: Any, creation_error: Exception | None = None) -> None:
    """With AIRDAMPER_NET: NetError (``context`` shut down) when this process's participant is off profile.

    ``creation_error``: the participant could not even be created, which under the profile's
    FASTDDS_BUILTIN_TRANSPORTS=NONE means the XML profile did not load. A no-op without AIRDAMPER_NET.
    """
    if not os.environ.get("AIRDAMPER_NET"):
        return
    try:
        if creation_error is not None:
            reason = (
                str(creation_error).splitlines()[0] if str(creation_error) else type(creation_error).__name__
            )
            raise NetError(f"the Fast DDS TLS profile did not load ({reason}); refusing to run")
        if not verify_process(os.getpid(), "this process", None):
            raise NetError("this process has no Fast DDS participant on the TLS profile; refusing to run")
    except NetError:
        context.try_shutdown()
        raise


def check_started_process(pid: int, name: str) -> None:
    """With AIRDAMPER_NET: NetError when a process this one started (connect role) is off the profile."""
    if os.environ.get("AIRDAMPER_NET"):
        with contextlib.suppress(FileNotFoundError):  # exited: its owner reports that
            verify_process(pid, name, None)
