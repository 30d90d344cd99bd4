"""What every node shares: parameters declared from the pure tables, QoS from the contract,
/diagnostics publishing, and a clean spin/shutdown entry point."""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any, Generic, TypeVar

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from airdamper_rig.contract import (
    DIAGNOSTICS,
    DIAGNOSTICS_PERIOD_S,
    DiagnosticValue,
    Level,
    Qos,
)
from airdamper_rig.model.geometry import GEOMETRY_PARAMETERS, RigGeometry
from airdamper_rig.net.isolation import ensure_dds_isolation
from airdamper_rig.nodes.rclpy_adapter import RCLError, StoppableSpin
from airdamper_rig.nodes.stop_signals import stop_requested
from airdamper_rig.parameters import ParameterTable, ParameterValue

C = TypeVar("C")


def qos_profile(qos: Qos) -> QoSProfile:
    """The rclpy profile of a contract QoS (KEEP_LAST)."""
    return QoSProfile(
        depth=qos.depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE if qos.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if qos.transient_local else DurabilityPolicy.VOLATILE,
    )


def matching_qos(offered: Iterable[QoSProfile], depth: int) -> QoSProfile:
    """A subscription QoS that matches every offered publisher QoS: reliable / transient_local only when
    every publisher offers it (a stricter request would not match)."""
    offered = list(offered)
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


# ---- parameters ------------------------------------------------------------------------------------------
def declare(
    node: Node,
    name: str,
    default: Any,
    description: str,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    read_only: bool = False,
    constraints: str = "",
) -> Any:
    """Declare one parameter with a descriptor (description, range, read_only) and return its value.

    Integer defaults get an IntegerRange, float defaults a FloatingPointRange; ROS itself then rejects
    out-of-range sets with a reason. Non-finite floats are refused by :func:`non_finite_reason`.
    """
    descriptor = ParameterDescriptor(
        description=description, read_only=read_only, additional_constraints=constraints
    )
    if isinstance(default, list | tuple) and not default:
        # an empty default names no element type: a string array, the one list a ParameterValue holds
        value = node.declare_parameter(name, Parameter.Type.STRING_ARRAY, descriptor).value
        return [] if value is None else value
    if minimum is not None and maximum is not None:
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(minimum), to_value=int(maximum), step=0)]
        elif isinstance(default, float):
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(minimum), to_value=float(maximum), step=0.0)
            ]
    return node.declare_parameter(name, default, descriptor).value


def non_finite_reason(parameters: Iterable[Parameter]) -> str:
    """A reason naming the first NaN/inf float parameter, or '' when all are finite."""
    for p in parameters:
        value = p.value
        if isinstance(value, float) and not math.isfinite(value):
            return f"{p.name} must be finite, got {value}"
    return ""


def use_sim_time_reason(node: Node, parameters: Iterable[Parameter]) -> str:
    """Why a set that changes use_sim_time of a running node is refused ('' when it does not change it).

    The stamps, the device-clock mapping and the timers all hang on the clock chosen at start-up; switching
    it while running corrupted the stamps for good, so the clock is a start-up choice."""
    for p in parameters:
        if p.name == "use_sim_time" and p.value != node.get_parameter("use_sim_time").value:
            return "use_sim_time cannot change while the node runs: restart the node with the new value"
    return ""


def guard_parameter_sets(node: Node) -> None:
    """Install an on-set callback that refuses NaN/inf for every float parameter and any change of
    use_sim_time (every node calls this)."""

    def check(parameters: list[Parameter]) -> SetParametersResult:
        reason = non_finite_reason(parameters) or use_sim_time_reason(node, parameters)
        return SetParametersResult(successful=not reason, reason=reason)

    node.add_on_set_parameters_callback(check)


class DeclaredParameters(Generic[C]):
    """A node's parameters declared from a :class:`ParameterTable`, holding the typed config.

    Declares every spec (default from ``base``; a range's maximum from another parameter when the spec names
    one) and builds ``config`` (a ValueError here is a start-up error, exit 2). A set is refused with the
    first reason of: ``check(values)`` (every parameter of the table by name, the new ones included), a
    NaN/inf value, the config's own validation. After an accepted set of the table's parameters ``config`` is
    rebuilt and ``on_change(config, names)`` called.
    """

    def __init__(
        self,
        node: Node,
        table: ParameterTable,
        base: C,
        *,
        check: Callable[[Mapping[str, ParameterValue]], str] | None = None,
        on_change: Callable[[C, set[str]], None] | None = None,
    ) -> None:
        self.table = table
        defaults = table.values_of(base)
        values: dict[str, ParameterValue] = {}
        for spec in table.values():
            maximum = spec.maximum
            if isinstance(maximum, str):  # the range ends at another parameter's value
                bound = values[maximum]
                if isinstance(bound, bool) or not isinstance(bound, int | float):
                    raise ValueError(f"{spec.name}: its maximum {maximum} is not a number")
                maximum = float(bound)
            values[spec.name] = declare(
                node,
                spec.name,
                defaults[spec.name],
                spec.description,
                minimum=spec.minimum,
                maximum=maximum,
                read_only=spec.read_only,
            )
        reason = check(values) if check is not None else ""
        if reason:
            raise ValueError(f"{node.get_name()}: {reason}")
        self.config: C = table.build(base, values)
        self._values = values
        self._check = check
        self._on_change = on_change
        if any(spec.dynamic for spec in table.values()):
            node.add_on_set_parameters_callback(self._validate)
            node.add_post_set_parameters_callback(self._apply)

    def _mine(self, parameters: list[Parameter]) -> dict[str, ParameterValue]:
        return {p.name: p.value for p in parameters if p.name in self.table}

    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        mine = self._mine(parameters)
        if not mine:
            return SetParametersResult(successful=True)
        reason = self._check({**self._values, **mine}) if self._check is not None else ""
        reason = reason or non_finite_reason(p for p in parameters if p.name in mine)
        if not reason:
            try:
                self.table.build(self.config, mine)
            except (ValueError, TypeError) as exc:
                reason = str(exc) or f"{', '.join(mine)} refused"
        return SetParametersResult(successful=not reason, reason=reason)

    def _apply(self, parameters: list[Parameter]) -> None:
        mine = self._mine(parameters)
        if not mine:
            return
        self._values.update(mine)
        self.config = self.table.build(self.config, mine)
        if self._on_change is not None:
            self._on_change(self.config, set(mine))


def declare_parameters(node: Node, table: ParameterTable, base: C) -> C:
    """Declare a table's parameters on ``node`` and return the typed config (no run-time changes)."""
    return DeclaredParameters(node, table, base).config


def declare_rig_geometry(node: Node) -> RigGeometry:
    """Declare the shared rig geometry (read-only hardware constants, set under /** in rig.yaml)."""
    return declare_parameters(node, GEOMETRY_PARAMETERS, RigGeometry())


# ---- diagnostics -----------------------------------------------------------------------------------------
class Diagnostics:
    """Publishes one DiagnosticStatus for this node on /diagnostics every ``period_s`` (node clock).
    Thread-safe: a board node sets it from its read thread too."""

    def __init__(self, node: Node, hardware_id: str = "", period_s: float = DIAGNOSTICS_PERIOD_S) -> None:
        self._node = node
        self._hardware_id = hardware_id
        self._level = Level.OK
        self._message = "starting"
        self._values: dict[str, DiagnosticValue] = {}
        self._lock = threading.Lock()
        self._publisher = node.create_publisher(
            DiagnosticArray, DIAGNOSTICS.name, qos_profile(DIAGNOSTICS.qos)
        )
        self._timer = node.create_timer(period_s, self.publish)

    def set(self, level: Level | str, message: str, **values: DiagnosticValue) -> None:
        """Set the current level, message and key/values (kept until changed)."""
        try:
            checked = Level(level)
        except ValueError:
            raise ValueError(
                f"diagnostic level must be one of {[v.value for v in Level]}, got {level!r}"
            ) from None
        with self._lock:
            self._level, self._message = checked, message
            self._values.update(values)

    @property
    def level(self) -> Level:
        return self._level

    def publish(self) -> None:
        with self._lock:
            level, message, values = self._level, self._message, sorted(self._values.items())
        status = DiagnosticStatus(
            level=bytes([level.code]),  # a ROS byte field
            name=self._node.get_fully_qualified_name(),
            message=message,
            hardware_id=self._hardware_id,
            values=[KeyValue(key=str(k), value=_format_value(v)) for k, v in values],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(msg)


def _format_value(value: DiagnosticValue) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


# ---- entry point -----------------------------------------------------------------------------------------
def spin(node_factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Entry point body of every executable: init, build the node, spin until Ctrl-C/SIGTERM, clean up.

    A ValueError or ParameterException (bad parameters) is printed as a one-line error, exit code 2.
    """
    return spin_nodes([node_factory], args)


def spin_nodes(node_factories: Sequence[Callable[[], Node]], args: list[str] | None = None) -> int:
    """:func:`spin` for several nodes in one process, built in order, each on its own executor
    (:class:`NodeExecutors`, nodes/container.py).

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
