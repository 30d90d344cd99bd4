"""Services of the graph on the Foxglove server: CDR request -> typed ROS call -> CDR response.

rclpy clients take messages, not bytes, so the request is deserialized into the request type, called, and
the response serialized back.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import foxglove
from foxglove import Service
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message

from airdamper_rig.bag.types import message_class
from airdamper_rig.nodes.foxglove.executor_calls import ExecutorCalls
from airdamper_rig.view.foxglove_schemas import service_schema
from airdamper_rig.view.schemas import SchemaError


@dataclass
class ServiceEntry:
    """One advertised service: its ROS type and (once called) the rclpy client."""

    srvtype: str
    client: Any = None  # rclpy Client of the service's type (made on first call)
    calls: int = 0


class ServiceBridge:
    """Every service of the graph but the bridge's own, advertised and withdrawn as discovery sees them."""

    def __init__(self, node: Node, server: foxglove.WebSocketServer, calls: ExecutorCalls) -> None:
        self._node, self._server, self._calls = node, server, calls
        self._own_prefix = node.get_fully_qualified_name() + "/"
        self.entries: dict[str, ServiceEntry] = {}
        self.skipped: set[str] = set()  # services whose type has no installed definition

    def discover(self) -> None:
        live = {}
        for name, types in self._node.get_service_names_and_types():
            if name.startswith(self._own_prefix) or not types:
                continue
            live[name] = types[0]
        for name in [n for n in self.entries if n not in live]:
            self._server.remove_services([name])
            del self.entries[name]
        for name, srvtype in live.items():
            if name not in self.entries and name not in self.skipped:
                self._advertise(name, srvtype)

    def _advertise(self, name: str, srvtype: str) -> None:
        try:
            schema = service_schema(srvtype)
            message_class(srvtype)
        except (SchemaError, ValueError) as exc:
            self._node.get_logger().warning(f"not offering service {name} [{srvtype}]: {exc}")
            self.skipped.add(name)
            return
        self.entries[name] = ServiceEntry(srvtype)
        self._server.add_services([Service(name, schema=schema, handler=self._handler(name))])

    def _handler(self, name: str) -> Callable[[foxglove.ServiceRequest], bytes]:
        def handle(request: foxglove.ServiceRequest) -> bytes:
            """SDK thread: CDR request -> ROS call -> CDR response; an exception fails the call (its text)."""
            if request.encoding != "cdr":
                raise ValueError(f"{name}: only cdr requests are supported, got {request.encoding!r}")
            entry = self.entries.get(name)
            if entry is None:
                raise RuntimeError(f"{name} is no longer in the graph")
            srv = message_class(entry.srvtype)
            client = self._calls.on_executor(lambda: self._client(name, srv))
            if not client.service_is_ready():
                raise RuntimeError(f"{name} has no server")
            ros_request = deserialize_message(bytes(request.payload), srv.Request)
            response = self._calls.wait(client.call_async(ros_request))
            entry.calls += 1
            return bytes(serialize_message(response))

        return handle

    def _client(self, name: str, srv: Any) -> Any:
        entry = self.entries[name]
        if entry.client is None:
            entry.client = self._node.create_client(srv, name)
        return entry.client
