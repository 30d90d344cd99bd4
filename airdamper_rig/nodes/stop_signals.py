"""SIGINT and SIGTERM remembered from a node process's first instant (stdlib only: imported before rclpy).

A node process spends its first 0.3-2 s importing rclpy, numpy and its node module before ``rclpy.init``
installs rclpy's SIGINT/SIGTERM handlers. A SIGTERM then killed it (exit -15) and a SIGINT printed a
KeyboardInterrupt traceback. The entry points (nodes/entry.py) call :func:`catch_stop_signals` first;
``nodes.executors.spin_nodes`` checks :func:`stop_requested` after ``rclpy.init`` and after building its
nodes, and then closes them and returns 0. rclpy chains to these handlers while its own are installed and
puts them back at shutdown, so a signal during the cleanup is only remembered too.
"""

from __future__ import annotations

import signal
from types import FrameType

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_received: list[int] = []


def _remember(signum: int, _frame: FrameType | None) -> None:
    _received.append(signum)


def catch_stop_signals() -> None:
    """Remember SIGINT and SIGTERM instead of dying of them (until rclpy installs its own handlers), then
    unblock them: the graph's supervisor starts its nodes with them blocked (bringup/supervisor.py), so one
    sent before this call is pending, and is remembered now."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, _remember)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


def stop_requested() -> bool:
    """True once a SIGINT or SIGTERM arrived after :func:`catch_stop_signals`."""
    return bool(_received)
