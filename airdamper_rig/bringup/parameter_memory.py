"""Run-time parameters survive a node restart: the graph remembers every parameter its nodes changed while
running (from /parameter_events, the standard rcl_interfaces/ParameterEvent topic every node publishes) and
hands them to the restarted process as one more params file, so it starts with them: no window in which the
config-file value (a vented tank, a stopped cam) is in force."""

from __future__ import annotations

import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml


class ParameterMemory:
    """Node name -> {parameter: value} changed at run time (thread-safe; values are plain Python)."""

    def __init__(self, nodes: Iterable[str]) -> None:
        self._nodes = {n.lstrip("/") for n in nodes}
        self._values: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()

    def record(self, node: str, changed: Mapping[str, Any]) -> None:
        """Remember ``changed`` parameters of ``node`` ('/cam_motor' or 'cam_motor'); others are ignored."""
        name = node.lstrip("/")
        if name not in self._nodes or not changed:
            return
        with self._lock:
            self._values.setdefault(name, {}).update(changed)

    def values(self, node: str) -> dict[str, Any]:
        with self._lock:
            return dict(self._values.get(node.lstrip("/"), {}))

    def write(self, node: str, directory: Path) -> Path | None:
        """``directory/<node>.yaml``, a ros2 params file of the node's run-time values; None if none."""
        values = self.values(node)
        if not values:
            return None
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / f"{node}.yaml"
        path.write_text(yaml.safe_dump({node: {"ros__parameters": values}}, sort_keys=True))
        return path


def changed_parameters(event: Any) -> dict[str, Any]:
    """{name: python value} of an rcl_interfaces/ParameterEvent's changed parameters (not the new ones a
    starting node declares: those are the files' values)."""
    from rclpy.parameter import parameter_value_to_python

    return {p.name: parameter_value_to_python(p.value) for p in event.changed_parameters}


def describe(values: Mapping[str, Any]) -> str:
    """'target_zeta_a=0.3, excitation_hz=2.0' for a report line."""
    return ", ".join(f"{k}={v!r}" for k, v in sorted(values.items()))
