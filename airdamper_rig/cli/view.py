"""`airdamper view [--host H] [--port P] [--window S]`: a local live page of the running graph.

Serves http://HOST:PORT/ (default 127.0.0.1:8780; no internet needed, nothing loaded from elsewhere) with the
two LVDT traces, the tank pressure and its setpoint, the transmissibility curve growing point by point with
95 % intervals against the paper's and the physical theory at the measured operating point, the nodes'
diagnostics, and a target_zeta_a control that shows the controller's refusals. Works against any graph on
this ROS_DOMAIN_ID (`airdamper up --sim`, `airdamper sweep --sim`, the rig). Details: docs/view.md.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import sys
import threading
from typing import Any

from airdamper_rig import contract as c

PRESSURE_CONTROLLER = "/pressure_controller"
CAM_MOTOR = "/cam_motor"
ZETA_PARAM = f"{PRESSURE_CONTROLLER}.target_zeta_a"
EXCITATION_PARAM = f"{CAM_MOTOR}.excitation_hz"
SETTABLE = (ZETA_PARAM,)
SHOWN_PARAMETERS = (ZETA_PARAM, EXCITATION_PARAM)
FLUSH_PERIOD_S = 0.05  # wall time between bulk decodes of the buffered samples


# taken raw and decoded in bulk
SAMPLE_TOPICS = (
    c.LVDT_BASE,
    c.LVDT_SPRUNG,
    c.DAMPER_PRESSURE,
    c.DAMPER_PRESSURE_SETPOINT,
    c.DAMPER_K,
    c.DAMPER_ZETA_A,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8780, help="port of the page (default 8780; 0 = any)")
    parser.add_argument(
        "--window", type=float, default=10.0, help="seconds of trace history on the page (default 10)"
    )


class RosFeed:
    """Feeds a ViewState from the graph through a RosClient: raw samples decoded in bulk every
    FLUSH_PERIOD_S, the curve and diagnostics as messages, parameters polled and set over the services."""

    def __init__(self, client: Any, state: Any) -> None:
        from rclpy.clock import Clock, ClockType

        from airdamper_rig.bag.types import message_class
        from airdamper_rig.nodes.qos import qos_profile

        self.client, self.state = client, state
        self._lock = threading.Lock()
        self._raw: dict[str, list[bytes]] = {}
        node = client.node
        for topic in SAMPLE_TOPICS:
            self._raw[topic.name] = []
            qos = qos_profile(topic.qos.with_depth(1000))
            node.create_subscription(
                message_class(topic.type), topic.name, self._buffer(topic.name), qos, raw=True
            )
        curve, diagnostics = c.TRANSMISSIBILITY_CURVE, c.DIAGNOSTICS
        node.create_subscription(
            message_class(curve.type), curve.name, self._on_curve, qos_profile(curve.qos)
        )
        node.create_subscription(
            message_class(diagnostics.type),
            diagnostics.name,
            self._on_diagnostics,
            qos_profile(diagnostics.qos),
        )
        node.create_timer(FLUSH_PERIOD_S, self.flush, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _buffer(self, topic: str) -> Any:
        buffer = self._raw[topic]

        def on_message(data: bytes) -> None:
            with self._lock:
                buffer.append(data)

        return on_message

    def flush(self) -> None:
        """Decode what was buffered (in bulk, airdamper_rig.cdr) into the state."""
        from airdamper_rig.cdr import (
            CdrError,
            decode_float64,
            decode_joint_states,
            decode_stamped_float64,
        )

        with self._lock:
            taken = {topic: list(msgs) for topic, msgs in self._raw.items()}
            for msgs in self._raw.values():
                msgs.clear()
        try:
            for topic, stream in ((c.LVDT_BASE, "base"), (c.LVDT_SPRUNG, "sprung")):
                if taken[topic.name]:
                    cols = decode_joint_states(taken[topic.name])
                    self.state.add_samples(stream, cols.stamp_s, cols.position)
            for topic, stream in ((c.DAMPER_PRESSURE, "pressure"), (c.DAMPER_PRESSURE_SETPOINT, "setpoint")):
                if taken[topic.name]:
                    self.state.add_samples(stream, *decode_stamped_float64(taken[topic.name]))
            k = decode_float64(taken[c.DAMPER_K.name][-1:])
            zeta_a = decode_float64(taken[c.DAMPER_ZETA_A.name][-1:])
            self.state.set_live_operating_point(
                float(k[-1]) if k.size else None, float(zeta_a[-1]) if zeta_a.size else None
            )
        except CdrError as exc:
            self.client.node.get_logger().warning(f"undecodable samples dropped: {exc}")

    def _on_curve(self, msg: Any) -> None:
        from airdamper_rig.nodes.transmissibility_msgs import msg_to_rows

        try:
            self.state.set_curve(msg_to_rows(msg))
        except ValueError as exc:
            self.client.node.get_logger().warning(f"the transmissibility curve was ignored: {exc}")

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self.state.set_diagnostic(
                status.name, int.from_bytes(status.level, "little"), status.message, values
            )

    # -- parameters (blocking; called from the server's worker threads) ------------------------------------
    def _get(self, node: str, names: list[str], timeout_s: float = 2.0) -> dict[str, Any]:
        from rclpy.parameter import parameter_value_to_python

        params = self.client.parameter_client(node)
        if not params.services_are_ready():
            return {}
        values = self.client.wait_for(params.get_parameters(names), timeout_s).values
        return {n: parameter_value_to_python(v) for n, v in zip(names, values, strict=True)}

    def poll(self) -> None:
        """The rig geometry once (for the theory), then the shown parameters."""
        from airdamper_rig.model.geometry import RigGeometry
        from airdamper_rig.view.params import split_name

        try:
            if (
                self.state.geometry is None
                and self.client.parameter_client(PRESSURE_CONTROLLER).services_are_ready()
            ):
                self.state.set_geometry(
                    RigGeometry.from_mapping(self.client.dump_parameters(PRESSURE_CONTROLLER, 5.0))
                )
            for full in SHOWN_PARAMETERS:
                node, name = split_name(full)
                value = self._get(node, [name]).get(name)
                if value is not None:
                    self.state.set_parameter(full, value)
        except TimeoutError:
            pass  # the node is busy or going away: next poll

    def set(self, full_name: str, value: Any) -> Any:
        """Set one parameter; a SetResult with the node's reason and the value it holds afterwards."""
        from airdamper_rig.view.params import coerce, split_name
        from airdamper_rig.view.server import SetResult

        node, name = split_name(full_name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return SetResult(
                False, f"{name} needs a finite number, got {value!r}", self.state.parameters.get(full_name)
            )
        current = self._get(node, [name]).get(name)
        reason = self.client.set_parameters(node, {name: coerce(value, current)}, timeout_s=5.0)[0]
        after = self._get(node, [name]).get(name)
        return SetResult(not reason, reason, after)


async def _serve(server: Any) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    def ready(port: int) -> None:
        print(f"airdamper view: http://{server.host}:{port}/ (Ctrl-C stops)", file=sys.stderr, flush=True)

    await server.run(stop, ready)


def run(args: argparse.Namespace) -> int:
    if not 0 <= args.port <= 65535:
        print(f"airdamper view: --port must be 0..65535, got {args.port}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.window) and 0.5 <= args.window <= 600):
        print(f"airdamper view: --window must be 0.5..600 s, got {args.window}", file=sys.stderr)
        return 2
    from airdamper_rig.rosclient import RosClient
    from airdamper_rig.view.server import LiveServer
    from airdamper_rig.view.state import ViewState

    state = ViewState(window_s=args.window)
    with RosClient("airdamper_view") as client:
        feed = RosFeed(client, state)
        server = LiveServer(state, feed.set, SETTABLE, feed.poll, host=args.host, port=args.port)
        try:
            asyncio.run(_serve(server))
        except OSError as exc:
            print(
                f"airdamper view: cannot serve on {args.host}:{args.port}: {exc.strerror or exc}",
                file=sys.stderr,
            )
            return 1
    return 0
