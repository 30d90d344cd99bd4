"""The entry point body of every executable: init, build the node(s), spin until Ctrl-C/SIGTERM, clean up;
one executor per node when several share a process."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from airdamper_rig.net.isolation import ensure_dds_isolation
from airdamper_rig.nodes.rclpy_adapter import RCLError, StoppableSpin
from airdamper_rig.nodes.stop_signals import stop_requested


def spin(node_factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Entry point body of every executable: init, build the node, spin until Ctrl-C/SIGTERM, clean up.

    A ValueError or ParameterException (bad parameters) is printed as a one-line error, exit code 2.
    """
    return spin_nodes([node_factory], args)


def spin_nodes(node_factories: Sequence[Callable[[], Node]], args: list[str] | None = None) -> int:
    """:func:`spin` for several nodes in one process, built in order, each on its own executor
    (:class:`NodeExecutors`; nodes/container.py runs a graph this way).

    A node that cannot be built stops the start-up (exit 2); the ones built before it are closed.
    """
    ensure_dds_isolation()
    try:
        rclpy.init(args=sys.argv if args is None else args)
    except RCLError as exc:  # e.g. an unparsable --ros-args
        print(f"error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    nodes: list[Node] = []
    executors = NodeExecutors()
    try:
        try:
            for factory in node_factories:
                if stop_requested():  # SIGINT/SIGTERM while starting (nodes/stop_signals.py)
                    break
                nodes.append(factory())
        except (ValueError, ParameterException) as exc:  # bad parameters at startup: one line, exit 2
            if stop_requested():
                return 0
            print(f"error: {exc}", file=sys.stderr)
            return 2
        for node in nodes:
            if stop_requested() or not node.context.ok():  # stopped while starting: nothing to spin
                break  # (an executor built on a shut-down context prints a traceback when collected)
            executors.add_node(node)
        if not stop_requested():
            executors.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise  # a real bug in a callback: keep its traceback
        # else a callback caught mid-publish by Ctrl-C/SIGTERM saw the invalid context: a clean stop
    finally:
        with _interrupts_ignored():
            for node in reversed(nodes):
                close = getattr(node, "close", None)
                if callable(close):
                    close()
                node.destroy_node()
            executors.shutdown()
            rclpy.try_shutdown()
    return 0


class NodeExecutors:
    """One SingleThreadedExecutor per node: the first node's spins on the calling thread, every other on a
    thread of its own (rclcpp's component_container_isolated). A wake-up then rebuilds the wait set of one
    node, not of every node in the process: the one-process sim graph costs about 20 % less CPU than six
    processes, where one executor for all cost 27 % more (docs/performance.md). Each node's callbacks run
    one at a time, as in its own process. A callback that raises stops every executor and is raised again
    by :meth:`spin`, so the process ends with its traceback, as a node's own process would.

    rclpy's EventsExecutor (7.1.6) was evaluated and is not used: it refuses nodes that own a guard
    condition, its create_task deadlocks from another thread, and SIGINT/SIGTERM do not end its spin()
    (docs/performance.md).
    """

    JOIN_TIMEOUT_S = 5.0  # for a callback still running when the spin stops

    def __init__(self) -> None:
        self._spins: list[tuple[str, StoppableSpin]] = []
        self._failure: BaseException | None = None

    def add_node(self, node: Node) -> None:
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        self._spins.append((node.get_name(), StoppableSpin(executor)))

    def spin(self) -> None:
        """Spin every node until Ctrl-C/SIGTERM or a callback raises (raised again here)."""
        if not self._spins:
            return
        threads = [
            threading.Thread(target=self._spin_on_thread, args=(spin,), name=f"executor {name}", daemon=True)
            for name, spin in self._spins[1:]
        ]
        for thread in threads:
            thread.start()
        try:
            self._spins[0][1].spin()
        finally:
            self._stop()
            for thread in threads:
                thread.join(self.JOIN_TIMEOUT_S)
        if self._failure is not None:
            raise self._failure

    def shutdown(self) -> None:
        for _, spin in self._spins:
            spin.executor.shutdown()

    def _spin_on_thread(self, spin: StoppableSpin) -> None:
        try:
            spin.spin()
        except ExternalShutdownException:
            pass
        except BaseException as exc:
            if rclpy.ok() and self._failure is None:  # not a callback caught mid-publish by Ctrl-C/SIGTERM
                self._failure = exc
        finally:
            self._stop()

    def _stop(self) -> None:
        for _, spin in self._spins:
            spin.stop()


@contextlib.contextmanager
def _interrupts_ignored() -> Iterator[None]:
    """SIGINT ignored while the nodes stop: rclpy's own handler ends the spin at once, and Python's handler
    for the same signal runs later, so its KeyboardInterrupt would land inside close() (a driver's join),
    leaving the actuator unstopped and the node undestroyed, with a traceback. Ignoring also drops that
    pending interrupt. The supervisor's SIGKILL after its grace still ends a cleanup that hangs."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
