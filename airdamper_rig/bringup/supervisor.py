"""Process supervision for the node graph: one process group per node, prefixed logs, bounded restarts.

Each child runs in its own session (process group), so a terminal Ctrl-C reaches only the supervisor, which
then stops the children in order: SIGINT to each group, then SIGKILL to any group still alive after the grace
period. On Linux each child also gets PR_SET_PDEATHSIG(SIGTERM), so even a SIGKILLed supervisor leaves no
node behind.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from airdamper_rig.nodes.stop_signals import STOP_SIGNALS

Reporter = Callable[[str], None]
ROS_LOG_NODE = re.compile(rb"^\[[A-Z]+\] \[[0-9.]+\] \[([A-Za-z0-9_./]+)\]")
"""The logger (node) name of an rclpy console log line ``[INFO] [<stamp>] [<node>]: ...``."""


def _die_with_parent() -> None:
    """preexec_fn: SIGTERM this child when the thread that started it dies (Linux only)."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _node_child() -> None:
    """preexec_fn of a node executable: as :func:`_die_with_parent`, with SIGINT and SIGTERM blocked (the
    mask survives exec) until the node catches them (nodes/stop_signals.catch_stop_signals unblocks them). A
    stop in the interpreter's first 0.1 s (more under load), before any of the node's code runs, is then
    delivered to the node's handler instead of killing it (exit -15, an empty log)."""
    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    _die_with_parent()


@dataclass(frozen=True)
class RestartPolicy:
    """At most ``limit`` restarts; delay ``initial_backoff_s`` doubling up to ``max_backoff_s``; the count
    resets after the process stayed up ``stable_after_s``."""

    limit: int = 3
    initial_backoff_s: float = 1.0
    max_backoff_s: float = 10.0
    stable_after_s: float = 30.0

    def backoff_s(self, attempt: int) -> float:
        """Delay before restart number ``attempt`` (1-based)."""
        return min(self.max_backoff_s, self.initial_backoff_s * 2.0 ** max(0, attempt - 1))


class ManagedProcess:
    """One supervised child: started in its own process group, output prefixed and logged to a file.

    A child that hosts several nodes (``nodes``; the one-process graph) also gets one log per node next to
    ``log_path`` (``<node>.log``: that node's log lines), and its echoed lines carry the node's name.
    """

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        env: dict[str, str],
        log_path: Path,
        *,
        echo: bool = False,
        echo_stream: IO[str] | None = None,
        echo_lock: threading.Lock | None = None,
        nodes: Sequence[str] = (),
        node_executable: bool = False,
    ) -> None:
        """``node_executable``: the child is one of the package's executables (nodes/entry.py), which
        unblocks the stop signals it starts with blocked (:func:`_node_child`)."""
        self.name = name
        self.nodes = tuple(nodes) or (name,)
        self.node_executable = node_executable
        self.argv = list(argv)
        self.env = env
        self.log_path = log_path
        self.echo = echo
        self._echo_stream = echo_stream or sys.stdout
        self._echo_lock = echo_lock or threading.Lock()
        self.proc: subprocess.Popen[bytes] | None = None
        self.started_at = 0.0
        self.starts = 0
        self._reader: threading.Thread | None = None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def start(self) -> None:
        """Start (or restart) the child; its output goes to the log file (appended) and, if echo, stdout."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            self.argv,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=self.env,
            start_new_session=True,
            preexec_fn=self._child_setup(),
        )
        self.started_at = time.monotonic()
        self.starts += 1
        self._reader = threading.Thread(target=self._pump, args=(self.proc,), daemon=True)
        self._reader.start()

    def _child_setup(self) -> Callable[[], None] | None:
        if not sys.platform.startswith("linux"):
            return None
        return _node_child if self.node_executable else _die_with_parent

    def _pump(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        header = f"----- {self.name} start #{self.starts} pid {proc.pid}: {' '.join(self.argv)}\n".encode()
        hosted = len(self.nodes) > 1
        paths = {self.name: self.log_path}
        if hosted:
            paths.update({node: self.log_path.parent / f"{node}.log" for node in self.nodes})
        with contextlib.ExitStack() as stack:
            logs = {key: stack.enter_context(open(path, "ab")) for key, path in paths.items()}
            for log in logs.values():
                log.write(header)
                log.flush()
            for raw in iter(proc.stdout.readline, b""):
                source = self.name
                if hosted:
                    match = ROS_LOG_NODE.match(raw)
                    if match and match.group(1).decode() in logs:
                        source = match.group(1).decode()
                for key in {self.name, source}:
                    logs[key].write(raw)
                    logs[key].flush()
                if self.echo:
                    line = raw.decode(errors="replace").rstrip("\n")
                    with self._echo_lock:
                        print(f"[{source}] {line}", file=self._echo_stream, flush=True)
        proc.stdout.close()

    def poll(self) -> int | None:
        """Exit code if the child has exited, else None (also None before the first start)."""
        return None if self.proc is None else self.proc.poll()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal_group(self, sig: int) -> None:
        """Send ``sig`` to the child's whole process group (ignored when it is already gone)."""
        if self.proc is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, sig)

    def kill_leftovers(self) -> None:
        """SIGKILL whatever is left of the process group (grandchildren of an exited child); call it right
        after the child exited, before its group id could be reused."""
        self.signal_group(signal.SIGKILL)

    def join_output(self, timeout_s: float = 2.0) -> None:
        if self._reader is not None:
            self._reader.join(timeout_s)


def stop_all(
    processes: Sequence[ManagedProcess], grace_s: float = 10.0, report: Reporter | None = None
) -> None:
    """SIGINT every process group, wait up to ``grace_s``, then SIGKILL the groups still alive."""
    running = [p for p in processes if p.alive()]
    for p in running:
        p.signal_group(signal.SIGINT)
    deadline = time.monotonic() + grace_s
    for p in running:
        assert p.proc is not None
        try:
            p.proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            if report:
                report(f"{', '.join(p.nodes)} did not stop within {grace_s:.0f} s after SIGINT; killing it")
            p.signal_group(signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.proc.wait(5.0)
    for p in running:  # only groups whose leader we just reaped: their ids cannot have been reused yet
        p.kill_leftovers()
    for p in processes:
        p.join_output()


class Supervisor:
    """Watches a set of ManagedProcess in a background thread and restarts the ones that exit."""

    def __init__(
        self,
        processes: Sequence[ManagedProcess],
        policy: RestartPolicy,
        report: Reporter,
        before_restart: Callable[[ManagedProcess], None] | None = None,
    ) -> None:
        self.processes = list(processes)
        self.before_restart = before_restart  # e.g. hand the restarted node its run-time parameters
        self.policy = policy
        self.report = report
        self.restarts: dict[str, int] = {p.name: 0 for p in self.processes}
        self.failed: dict[str, str] = {}  # node -> why it was given up
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: dict[str, float] = {}  # node -> monotonic time of the scheduled restart

    def start(self) -> None:
        self._thread = threading.Thread(target=self._watch, name="airdamper-supervisor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop watching (no restart after this returns)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def _watch(self) -> None:
        while not self._stop.wait(0.2):
            for p in self.processes:
                if self._stop.is_set():
                    return
                try:
                    self._check(p)
                except OSError as exc:  # e.g. the executable vanished: give this node up, keep the rest
                    self._give_up(p, f"cannot be restarted: {exc}", f"cannot be restarted: {exc}; giving up")

    def _give_up(self, p: ManagedProcess, why: str, report: str) -> None:
        for node in p.nodes:
            self.failed[node] = why
            self.report(f"{node} {report}")

    def _check(self, p: ManagedProcess) -> None:
        now = time.monotonic()
        if p.nodes[0] in self.failed:
            return
        if p.name in self._pending:
            if now >= self._pending[p.name]:
                del self._pending[p.name]
                if self.before_restart is not None:
                    self.before_restart(p)
                p.start()
                for node in p.nodes:
                    self.report(f"{node} restarted (pid {p.pid})")
            return
        code = p.poll()
        if code is None:
            if self.restarts[p.name] and now - p.started_at > self.policy.stable_after_s:
                self.restarts[p.name] = 0
            return
        p.kill_leftovers()  # right away, while the group id cannot have been reused
        p.join_output(0.5)
        how = f"killed by signal {-code}" if code < 0 else f"exited with code {code}"
        attempt = self.restarts[p.name] + 1
        if attempt > self.policy.limit:
            limit = f"{how}; restart limit ({self.policy.limit}) reached"
            self._give_up(p, limit, f"{limit}, giving up")
            return
        self.restarts[p.name] = attempt
        delay = self.policy.backoff_s(attempt)
        self._pending[p.name] = now + delay
        for node in p.nodes:
            self.report(f"{node} {how}; restarting in {delay:.1f} s (attempt {attempt}/{self.policy.limit})")
