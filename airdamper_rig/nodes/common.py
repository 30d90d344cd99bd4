"""What every node shares: DDS isolation defaults, parameter declaration with descriptors and validation,
the rig geometry under ``/**``, /diagnostics publishing, and a clean spin/shutdown entry point."""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable, Iterable
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time as RosTime

from airdamper_rig.model.geometry import GEOMETRY_PARAMETERS, RigGeometry

RCLError = rclpy_implementation.RCLError

DIAGNOSTIC_LEVELS = {
    "OK": DiagnosticStatus.OK,
    "WARN": DiagnosticStatus.WARN,
    "ERROR": DiagnosticStatus.ERROR,
    "STALE": DiagnosticStatus.STALE,
}


def ensure_dds_isolation(environ: dict[str, str] | None = None) -> None:
    """Default ROS_AUTOMATIC_DISCOVERY_RANGE to LOCALHOST unless the user chose otherwise."""
    env = os.environ if environ is None else environ
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def stamp_msg(t_s: float) -> Time:
    """A builtin_interfaces/Time for a time in seconds (sim or system time base)."""
    return RosTime(nanoseconds=round(t_s * 1e9)).to_msg()


def stamp_s(stamp: Time) -> float:
    """Seconds of a builtin_interfaces/Time (e.g. msg.header.stamp)."""
    return stamp.sec + 1e-9 * stamp.nanosec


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
    """Declare a parameter with a descriptor (description, range, read_only) and return its value.

    Integer defaults get an IntegerRange, float defaults a FloatingPointRange; ROS itself then rejects
    out-of-range sets with a reason. Non-finite floats are rejected by :func:`reject_non_finite`.
    """
    descriptor = ParameterDescriptor(
        description=description, read_only=read_only, additional_constraints=constraints
    )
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


def declare_rig_geometry(node: Node) -> RigGeometry:
    """Declare the shared rig geometry (read-only hardware constants, set under /** in rig.yaml)."""
    defaults = RigGeometry().as_dict()
    values = {
        name: declare(
            node,
            name,
            defaults[name],
            spec.description,
            minimum=spec.minimum,
            maximum=spec.maximum,
            read_only=True,
        )
        for name, spec in GEOMETRY_PARAMETERS.items()
    }
    return RigGeometry.from_mapping(values)


def non_finite_reason(parameters: Iterable[Parameter]) -> str:
    """A reason naming the first NaN/inf float parameter, or '' when all are finite."""
    for p in parameters:
        value = p.value
        if isinstance(value, float) and not math.isfinite(value):
            return f"{p.name} must be finite, got {value}"
    return ""


def reject_non_finite(node: Node) -> None:
    """Install an on-set callback that refuses NaN/inf for every float parameter of the node."""

    def check(parameters: list[Parameter]) -> SetParametersResult:
        reason = non_finite_reason(parameters)
        return SetParametersResult(successful=not reason, reason=reason)

    node.add_on_set_parameters_callback(check)


class Diagnostics:
    """Publishes one DiagnosticStatus for this node on /diagnostics every ``period_s`` (node clock)."""

    def __init__(self, node: Node, hardware_id: str = "", period_s: float = 1.0) -> None:
        self._node = node
        self._hardware_id = hardware_id
        self._level = "OK"
        self._message = "starting"
        self._values: dict[str, Any] = {}
        self._publisher = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._timer = node.create_timer(period_s, self.publish)

    def set(self, level: str, message: str, **values: Any) -> None:
        """Set the current level ('OK', 'WARN', 'ERROR', 'STALE'), message and key/values."""
        if level not in DIAGNOSTIC_LEVELS:
            raise ValueError(f"diagnostic level must be one of {sorted(DIAGNOSTIC_LEVELS)}, got {level!r}")
        self._level, self._message = level, message
        self._values.update(values)

    @property
    def level(self) -> str:
        return self._level

    def publish(self) -> None:
        status = DiagnosticStatus(
            level=DIAGNOSTIC_LEVELS[self._level],
            name=f"{self._node.get_fully_qualified_name()}",
            message=self._message,
            hardware_id=self._hardware_id,
            values=[KeyValue(key=str(k), value=_format_value(v)) for k, v in sorted(self._values.items())],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(msg)


def _format_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def spin(node_factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Entry point body of every executable: init, build the node, spin until Ctrl-C/SIGTERM, clean up.

    A ValueError or ParameterException (bad parameters) is printed as a one-line error, exit code 2.
    """
    ensure_dds_isolation()
    try:
        rclpy.init(args=sys.argv if args is None else args)
    except RCLError as exc:  # e.g. an unparsable --ros-args
        print(f"error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    node: Node | None = None
    executor = SingleThreadedExecutor()
    try:
        try:
            node = node_factory()
        except (ValueError, ParameterException) as exc:  # bad parameters at startup: one line, exit 2
            print(f"error: {exc}", file=sys.stderr)
            return 2
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise  # a real bug in a callback: keep its traceback
        # else a callback caught mid-publish by Ctrl-C/SIGTERM saw the invalid context: a clean stop
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    return 0
