"""Every parameter of every node on the Foxglove server, as ``/node.param`` (airdamper_rig.view.params):
get and set over the standard parameter services, changes of subscribed ones pushed from /parameter_events.

A refused set returns the unchanged value and an error status carrying the node's reason.
"""

from __future__ import annotations

from typing import Any

import foxglove
from foxglove import StatusLevel
from rcl_interfaces.msg import ParameterEvent
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from airdamper_rig.nodes.foxglove.executor_calls import ExecutorCalls
from airdamper_rig.view import params as fgparams


class ParameterBridge:
    """Remote parameters through one AsyncParameterClient per node (made on the executor thread)."""

    def __init__(self, node: Node, server: foxglove.WebSocketServer, calls: ExecutorCalls) -> None:
        self._node, self._server, self._calls = node, server, calls
        self._clients: dict[str, AsyncParameterClient] = {}
        self.subscribed: set[str] = set()  # Foxglove names of the parameters clients subscribed to
        node.create_subscription(ParameterEvent, "/parameter_events", self.on_parameter_event, 100)

    def _parameter_client(self, node: str) -> AsyncParameterClient:
        if node not in self._clients:
            self._clients[node] = AsyncParameterClient(self._node, node)
        return self._clients[node]

    def _client_for(self, node: str) -> AsyncParameterClient | None:
        """The node's parameter client when its services are up (None otherwise); SDK thread."""
        client = self._calls.on_executor(lambda: self._parameter_client(node))
        return client if client.services_are_ready() else None

    def _parameter_nodes(self) -> list[str]:
        own = self._node.get_fully_qualified_name()
        names = []
        for name, namespace in self._node.get_node_names_and_namespaces():
            full = f"{namespace.rstrip('/')}/{name}"
            if full != own and not name.startswith("_"):
                names.append(full)
        return sorted(set(names))

    def _node_values(self, node: str, names: list[str] | None) -> dict[str, Any]:
        """{name: python value} of ``node`` (every parameter when ``names`` is None); SDK thread."""
        client = self._client_for(node)
        if client is None:
            return {}
        if names is None:
            names = list(self._calls.wait(client.list_parameters([], 0)).result.names)
        values = self._calls.wait(client.get_parameters(names)).values
        return {n: parameter_value_to_python(v) for n, v in zip(names, values, strict=True)}

    def get(self, full_names: list[str]) -> list[foxglove.Parameter]:
        """Foxglove getParameters: every parameter of every node for [], else the named ones."""
        if full_names:
            try:
                wanted: dict[str, list[str] | None] = dict(fgparams.group_by_node(full_names))
            except ValueError as exc:
                self._server.publish_status(str(exc), StatusLevel.Warning)
                return []
        else:
            wanted = dict.fromkeys(self._calls.on_executor(self._parameter_nodes))
        out = []
        for node, names in wanted.items():
            try:
                values = self._node_values(node, names)
            except TimeoutError:
                self._node.get_logger().warning(f"parameters of {node} did not answer")
                continue
            out += [
                fgparams.to_foxglove(fgparams.foxglove_name(node, n), v) for n, v in sorted(values.items())
            ]
        return out

    def set(self, parameters: list[foxglove.Parameter]) -> list[foxglove.Parameter]:
        """Foxglove setParameters: forward each to its node; refusals become error statuses with the reason.

        Returns the values the nodes hold afterwards (the unchanged value where refused)."""
        requested: dict[str, dict[str, Any]] = {}
        for p in parameters:
            try:
                node, name = fgparams.split_name(p.name)
            except ValueError as exc:
                self._server.publish_status(str(exc), StatusLevel.Error)
                continue
            requested.setdefault(node, {})[name] = p.get_value()
        out = []
        for node, values in requested.items():
            try:
                out += self._set_on_node(node, values)
            except TimeoutError as exc:
                self._server.publish_status(f"{node}: set parameters failed: {exc}", StatusLevel.Error)
        return out

    def _set_on_node(self, node: str, values: dict[str, Any]) -> list[foxglove.Parameter]:
        client = self._client_for(node)
        if client is None:
            self._server.publish_status(f"{node} has no parameter services", StatusLevel.Error)
            return []
        names = list(values)
        current = self._node_values(node, names)
        ros = [Parameter(n, value=fgparams.coerce(values[n], current.get(n))) for n in names]
        results = self._calls.wait(client.set_parameters(ros)).results
        for p, result in zip(ros, results, strict=True):
            full = fgparams.foxglove_name(node, p.name)
            if result.successful:
                self._server.remove_status([full])
                self._node.get_logger().info(f"set {full} = {fgparams.describe(p.value)}")
            else:
                reason = result.reason or "refused"
                text = f"{full} = {fgparams.describe(p.value)} refused: {reason}"
                self._server.publish_status(text, StatusLevel.Error, id=full)
                self._node.get_logger().warning(text)
        after = self._node_values(node, names)
        return [fgparams.to_foxglove(fgparams.foxglove_name(node, n), after.get(n)) for n in names]

    def on_parameter_event(self, event: ParameterEvent) -> None:
        """Push changed values of subscribed parameters to the clients (executor thread)."""
        subscribed = self.subscribed
        if not subscribed:
            return
        updates = []
        for p in [*event.new_parameters, *event.changed_parameters]:
            full = fgparams.foxglove_name(event.node, p.name)
            if full in subscribed:
                updates.append(fgparams.to_foxglove(full, parameter_value_to_python(p.value)))
        updates += [
            fgparams.to_foxglove(full, None)
            for p in event.deleted_parameters
            if (full := fgparams.foxglove_name(event.node, p.name)) in subscribed
        ]
        if updates:
            self._server.publish_parameter_values(updates)
