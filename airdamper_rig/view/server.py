"""The live page's server: one local port for the page (HTTP GET of the static files) and its WebSocket
(``/ws``, JSON text frames), on asyncio with the ``websockets`` package. Nothing is fetched from outside.

Server -> page: ``hello``, ``samples`` (new samples per stream every tick), ``curve`` (points, theory; when it
changes), ``diagnostics`` (1 Hz), ``params`` (when polled values change), ``set_result``.
Page -> server: ``{"op": "set", "id": N, "name": "/node.param", "value": V}`` for the parameters in
``settable``; the answer is ``set_result`` with ``ok``, the node's ``reason`` when refused, and the value the
node holds afterwards.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import mimetypes
from collections.abc import Callable, Collection
from dataclasses import dataclass
from importlib import resources
from typing import Any

from websockets.asyncio.server import ServerConnection, broadcast, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from airdamper_rig.view.state import ViewState

STATIC = resources.files("airdamper_rig.view") / "static"
WS_PATH = "/ws"


@dataclass(frozen=True)
class SetResult:
    ok: bool
    reason: str
    value: Any


# (full parameter name, value) -> the node's answer; blocking (runs in a worker thread)
Setter = Callable[[str, Any], SetResult]
# polls the parameters shown on the page (and anything else slow: geometry); blocking
Poller = Callable[[], None]


def static_file(path: str) -> tuple[bytes, str] | None:
    """(body, content type) of a file of the page, '/' = index.html; None when there is no such file."""
    name = "index.html" if path in ("", "/") else path.lstrip("/")
    if "/" in name or name.startswith("."):
        return None
    entry = STATIC / name
    if not entry.is_file():
        return None
    content_type = mimetypes.guess_type(name)[0] or "application/octet-stream"
    if content_type.startswith("text/") or content_type.endswith("javascript"):
        content_type += "; charset=utf-8"
    return entry.read_bytes(), content_type


class LiveServer:
    """Serves ``state`` to any number of pages; ``run(stop)`` until the event is set."""

    def __init__(
        self,
        state: ViewState,
        setter: Setter,
        settable: Collection[str],
        poller: Poller | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 8780,
        tick_s: float = 0.1,
        poll_s: float = 2.0,
    ) -> None:
        self.state, self.setter, self.settable, self.poller = state, setter, frozenset(settable), poller
        self.host, self.port, self.tick_s, self.poll_s = host, port, tick_s, poll_s
        self.clients: set[ServerConnection] = set()
        self.bound_port: int | None = None

    # -- HTTP ------------------------------------------------------------------------------------------------
    def process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        """GET of the page's files; only WS_PATH goes on to the WebSocket handshake."""
        path = request.path.split("?", 1)[0]
        if path == WS_PATH:
            return None
        found = static_file(path)
        if found is None:
            return connection.respond(404, f"no {path} here\n")
        body, content_type = found
        headers = Headers(
            [
                ("Content-Type", content_type),
                ("Content-Length", str(len(body))),
                ("Cache-Control", "no-store"),
            ]
        )
        return Response(200, "OK", headers, body)

    # -- WebSocket -------------------------------------------------------------------------------------------
    async def handle(self, ws: ServerConnection) -> None:
        for message in self.state.snapshot():
            await ws.send(json.dumps(message))
        self.clients.add(ws)
        try:
            async for text in ws:
                reply = await self.answer(text)
                if reply is not None:
                    await ws.send(json.dumps(reply))
        except ConnectionClosed:
            pass
        finally:
            self.clients.discard(ws)

    async def answer(self, text: str | bytes) -> dict[str, Any] | None:
        """The reply to one page message (a set), or None for messages that need none."""
        try:
            msg = json.loads(text)
            op, request_id = msg.get("op"), msg.get("id")
        except (ValueError, AttributeError):
            return {"op": "error", "reason": "not a JSON object"}
        if op != "set":
            return {"op": "error", "id": request_id, "reason": f"unknown op {op!r}"}
        name, value = msg.get("name"), msg.get("value")
        if name not in self.settable:
            reason = f"{name!r} cannot be set from the page (only {', '.join(sorted(self.settable))})"
            return {"op": "set_result", "id": request_id, "name": name, "ok": False, "reason": reason}
        try:
            result = await asyncio.to_thread(self.setter, name, value)
        except (TimeoutError, RuntimeError, ValueError) as exc:
            result = SetResult(False, str(exc), None)
        if result.value is not None:
            self.state.set_parameter(name, result.value)
        return {
            "op": "set_result",
            "id": request_id,
            "name": name,
            "ok": result.ok,
            "reason": result.reason,
            "value": result.value,
        }

    # -- push loop -------------------------------------------------------------------------------------------
    async def _push(self, stop: asyncio.Event) -> None:
        curve_version, diagnostics_due, params_sent = -1, 0.0, None
        loop = asyncio.get_running_loop()
        while not stop.is_set():
            samples = self.state.take_samples()
            if samples:
                broadcast(self.clients, json.dumps({"op": "samples", "streams": samples}))
            if self.state.curve_version != curve_version:
                curve_version = self.state.curve_version
                broadcast(self.clients, json.dumps(self.state.curve_message()))
            now = loop.time()
            if now >= diagnostics_due:
                diagnostics_due = now + 1.0
                broadcast(self.clients, json.dumps(self.state.diagnostics_message()))
            params = self.state.parameters_message()
            if params != params_sent:
                params_sent = params
                broadcast(self.clients, json.dumps(params))
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), self.tick_s)

    async def _poll(self, stop: asyncio.Event) -> None:
        while self.poller is not None and not stop.is_set():
            await asyncio.to_thread(self.poller)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), self.poll_s)

    async def run(self, stop: asyncio.Event, ready: Callable[[int], None] | None = None) -> None:
        """Serve until ``stop`` is set; ``ready(port)`` is called once listening."""
        async with serve(
            self.handle, self.host, self.port, process_request=self.process_request, max_size=2**16
        ) as server:
            self.bound_port = next(iter(server.sockets)).getsockname()[1]
            if ready is not None:
                ready(self.bound_port)
            await asyncio.gather(self._push(stop), self._poll(stop))
