"""Parameters on a node: declared from the pure tables (airdamper_rig/parameters.py) with descriptors,
bad sets refused with a reason, dynamic ones applied; the shared rig geometry."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Generic, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from airdamper_rig.model.geometry import GEOMETRY_PARAMETERS, RigGeometry
from airdamper_rig.parameters import ParameterTable, ParameterValue

C = TypeVar("C")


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
