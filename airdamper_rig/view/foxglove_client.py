"""A small synchronous client of the Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``, the one
foxglove-sdk servers speak): server info, channel and service advertisements, subscriptions with message
data, time, parameters, service calls and status messages. Used by the tests, the bench and scripts.

A reader thread files every server message; the methods wait on what they asked for with a timeout.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect
from websockets.typing import Subprotocol

T = TypeVar("T")
SUBPROTOCOL = "foxglove.sdk.v1"
# binary opcodes, server -> client
MESSAGE_DATA, TIME, SERVICE_CALL_RESPONSE = 0x01, 0x02, 0x03
# binary opcodes, client -> server
SERVICE_CALL_REQUEST = 0x02


class ServiceCallError(RuntimeError):
    """The server answered a service call with serviceCallFailure (its message is the text)."""


@dataclass
class Message:
    """One message on a subscription: log time [ns] and the payload bytes as sent (CDR for ROS topics)."""

    log_time_ns: int
    payload: bytes


@dataclass
class ClientState:
    server_info: dict[str, Any] | None = None
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)  # by channel id
    services: dict[str, dict[str, Any]] = field(default_factory=dict)  # by service name
    messages: dict[int, list[Message]] = field(default_factory=dict)  # by subscription id
    statuses: list[dict[str, Any]] = field(default_factory=list)
    parameter_values: list[dict[str, Any]] = field(default_factory=list)  # every parameterValues message
    service_answers: dict[int, bytes | ServiceCallError] = field(default_factory=dict)  # by call id
    time_ns: int | None = None


class FoxgloveClient:
    """Connect to ``url`` (ws://host:port); use as a context manager."""

    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        self.url, self.timeout_s = url, timeout_s
        self._stack = contextlib.ExitStack()  # websockets wants its connection used as a context manager
        self.ws = self._stack.enter_context(
            connect(url, subprotocols=[Subprotocol(SUBPROTOCOL)], open_timeout=timeout_s, max_size=None)
        )
        self.state = ClientState()
        self._cond = threading.Condition()
        self._ids = itertools.count(1)
        self.closed_reason = ""
        self._reader = threading.Thread(target=self._read, name="foxglove-client", daemon=True)
        self._reader.start()
        self.wait_for(lambda s: s.server_info is not None, "serverInfo")

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stack.close()
        self._reader.join(5)

    # -- receiving -----------------------------------------------------------------------------------------
    def _read(self) -> None:
        try:
            for frame in self.ws:
                with self._cond:
                    if isinstance(frame, str):
                        self._on_text(json.loads(frame))
                    else:
                        self._on_binary(frame)
                    self._cond.notify_all()
        except ConnectionClosed as exc:
            self.closed_reason = str(exc)
        with self._cond:
            self.closed_reason = self.closed_reason or "closed"
            self._cond.notify_all()

    def _on_text(self, msg: dict[str, Any]) -> None:
        op, s = msg.get("op"), self.state
        if op == "serverInfo":
            s.server_info = msg
        elif op == "advertise":
            s.channels.update({c["id"]: c for c in msg["channels"]})
        elif op == "unadvertise":
            for channel_id in msg["channelIds"]:
                s.channels.pop(channel_id, None)
        elif op == "advertiseServices":
            s.services.update({svc["name"]: svc for svc in msg["services"]})
        elif op == "unadvertiseServices":
            gone = set(msg["serviceIds"])
            s.services = {n: svc for n, svc in s.services.items() if svc["id"] not in gone}
        elif op == "status":
            s.statuses.append(msg)
        elif op == "parameterValues":
            s.parameter_values.append(msg)
        elif op == "serviceCallFailure":
            s.service_answers[msg["callId"]] = ServiceCallError(msg.get("message", "service call failed"))

    def _on_binary(self, frame: bytes) -> None:
        opcode = frame[0]
        if opcode == MESSAGE_DATA:
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            self.state.messages.setdefault(sub_id, []).append(Message(log_time, bytes(frame[13:])))
        elif opcode == TIME:
            self.state.time_ns = struct.unpack_from("<Q", frame, 1)[0]
        elif opcode == SERVICE_CALL_RESPONSE:
            _service_id, call_id, n = struct.unpack_from("<III", frame, 1)
            self.state.service_answers[call_id] = bytes(frame[13 + n :])

    def wait_for(
        self, predicate: Callable[[ClientState], T | None], what: str, timeout_s: float | None = None
    ) -> T:
        """Wait until ``predicate(state)`` is truthy and return it; TimeoutError naming ``what``."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        with self._cond:
            while True:
                value = predicate(self.state)
                if value:
                    return value
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (self.closed_reason and not value):
                    why = f" (connection {self.closed_reason})" if self.closed_reason else ""
                    raise TimeoutError(f"{self.url}: no {what}{why}")
                self._cond.wait(remaining)

    # -- requests ------------------------------------------------------------------------------------------
    def _send(self, op: str, **fields: Any) -> None:
        self.ws.send(json.dumps({"op": op, **fields}))

    def channel(self, topic: str, timeout_s: float | None = None) -> dict[str, Any]:
        """The advertisement of ``topic`` (waits for it)."""

        def find(s: ClientState) -> dict[str, Any] | None:
            return next((c for c in s.channels.values() if c["topic"] == topic), None)

        return self.wait_for(find, f"advertisement of {topic}", timeout_s)

    def subscribe(self, topic: str, timeout_s: float | None = None) -> int:
        """Subscribe to ``topic``; returns the subscription id (messages in ``state.messages[id]``)."""
        channel = self.channel(topic, timeout_s)
        sub_id = next(self._ids)
        with self._cond:
            self.state.messages[sub_id] = []
        self._send("subscribe", subscriptions=[{"id": sub_id, "channelId": channel["id"]}])
        return sub_id

    def unsubscribe(self, sub_id: int) -> None:
        self._send("unsubscribe", subscriptionIds=[sub_id])

    def messages(self, sub_id: int, count: int = 1, timeout_s: float | None = None) -> list[Message]:
        """Wait until the subscription has at least ``count`` messages; returns them all."""
        return self.wait_for(
            lambda s: list(s.messages[sub_id]) if len(s.messages[sub_id]) >= count else None,
            f"{count} messages on subscription {sub_id}",
            timeout_s,
        )

    def _parameter_request(self, op: str, timeout_s: float | None, **fields: Any) -> list[dict[str, Any]]:
        request_id = f"{op}-{next(self._ids)}"
        self._send(op, id=request_id, **fields)
        answer = self.wait_for(
            lambda s: next((m for m in s.parameter_values if m.get("id") == request_id), None),
            f"answer to {op}",
            timeout_s,
        )
        params: list[dict[str, Any]] = answer["parameters"]
        return params

    def get_parameters(self, names: list[str], timeout_s: float | None = None) -> dict[str, Any]:
        """{full name: value} of the named parameters (every parameter for [])."""
        params = self._parameter_request("getParameters", timeout_s, parameterNames=names)
        return {p["name"]: p.get("value") for p in params}

    def set_parameters(self, values: dict[str, Any], timeout_s: float | None = None) -> dict[str, Any]:
        """Set parameters; returns {full name: value the server reports afterwards}."""
        params = [{"name": n, "value": v} for n, v in values.items()]
        answer = self._parameter_request("setParameters", timeout_s, parameters=params)
        return {p["name"]: p.get("value") for p in answer}

    def subscribe_parameter_updates(self, names: list[str]) -> None:
        self._send("subscribeParameterUpdates", parameterNames=names)

    def call_service(self, name: str, payload: bytes, timeout_s: float | None = None) -> bytes:
        """Call an advertised service with a CDR request; the CDR response, or ServiceCallError."""
        service = self.wait_for(lambda s: s.services.get(name), f"advertisement of service {name}", timeout_s)
        call_id = next(self._ids)
        encoding = b"cdr"
        header = struct.pack("<BIII", SERVICE_CALL_REQUEST, service["id"], call_id, len(encoding))
        self.ws.send(header + encoding + payload)
        self.wait_for(lambda s: call_id in s.service_answers, f"answer to the call of {name}", timeout_s)
        answer = self.state.service_answers[call_id]
        if isinstance(answer, ServiceCallError):
            raise answer
        return answer
