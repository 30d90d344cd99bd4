"""transmissibility_estimator: /lvdt/base + /lvdt/sprung (+ /cam/joint_state, operating point) ->
/transmissibility/point, the latched /transmissibility/curve (layouts in transmissibility_msgs) and one
/transmissibility/dwell record per dwell (its point, or why there is none).

The maths is in airdamper_rig.estimation (the pipeline, and the feeder that decodes and cleans its inputs as
bag replay does); this node subscribes and publishes. No input message wakes the executor: the six input
topics are raw subscriptions (rclpy_adapter.RawWaitSet) that the ``poll_period_s`` steady timer drains,
handing each poll's messages to the feeder (estimation.feeder.InputFeeder). With sim time the poll takes
/clock too (the newest tick sets the node clock).
"""

from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType, ROSClock
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from airdamper_rig.contract import (
    CLOCK,
    FLOAT64,
    FLUID_PRESSURE,
    JOINT_STATE,
    LVDT_QOS,
    NS_PER_S,
    TRANSMISSIBILITY_CURVE,
    TRANSMISSIBILITY_DWELL,
    TRANSMISSIBILITY_POINT,
    Level,
    Qos,
)
from airdamper_rig.estimation.curve import TransmissibilityPoint
from airdamper_rig.estimation.feeder import (
    INPUTS,
    SMALL_QUEUE_DEPTH,
    STREAM_PARAMETERS,
    InputFeeder,
    StreamSettings,
)
from airdamper_rig.estimation.pipeline import ESTIMATOR_PARAMETERS, EstimatorConfig, TransmissibilityPipeline
from airdamper_rig.nodes.diagnostics import Diagnostics
from airdamper_rig.nodes.executors import spin
from airdamper_rig.nodes.node_parameters import (
    DeclaredParameters,
    declare_parameters,
    declare_rig_geometry,
    guard_parameter_sets,
)
from airdamper_rig.nodes.qos import qos_profile
from airdamper_rig.nodes.rclpy_adapter import RawWaitSet, clock_tick_qos, set_sim_time, take_over_clock
from airdamper_rig.nodes.transmissibility_msgs import curve_to_msg, point_to_msg

MESSAGE_CLASSES = {JOINT_STATE: JointState, FLUID_PRESSURE: FluidPressure, FLOAT64: Float64}


class TransmissibilityEstimator(Node):
    def __init__(self, cli_args: list[str] | None = None) -> None:
        super().__init__("transmissibility_estimator", cli_args=cli_args)
        guard_parameter_sets(self)
        self.geometry = declare_rig_geometry(self)
        defaults = EstimatorConfig(natural_frequency_hz=self.geometry.natural_frequency_hz)
        self.parameters = DeclaredParameters(self, ESTIMATOR_PARAMETERS, defaults, on_change=self._on_change)
        self.config = self.parameters.config  # a bad combination is a clear startup error
        streams = declare_parameters(self, STREAM_PARAMETERS, StreamSettings())
        self.pipeline = TransmissibilityPipeline(self.config, self.geometry)
        self.curve: list[TransmissibilityPoint] = []
        self.inputs = InputFeeder(self.pipeline)
        self.waitset = RawWaitSet(self)  # drained by _poll; no executor waits on it
        stream_qos = qos_profile(LVDT_QOS.with_depth(streams.queue_depth))
        for key, source in INPUTS.items():
            lvdt = key in ("base", "sprung")
            self.waitset.subscribe(
                key,
                source.topic.name,
                MESSAGE_CLASSES[source.topic.type],
                stream_qos if lvdt else qos_profile(Qos(SMALL_QUEUE_DEPTH)),
            )
        self.sim_clock = self._drain_clock()
        self.point_pub = self.create_publisher(
            Float64MultiArray, TRANSMISSIBILITY_POINT.name, qos_profile(TRANSMISSIBILITY_POINT.qos)
        )
        self.curve_pub = self.create_publisher(
            Float64MultiArray, TRANSMISSIBILITY_CURVE.name, qos_profile(TRANSMISSIBILITY_CURVE.qos)
        )
        self.dwell_pub = self.create_publisher(
            String, TRANSMISSIBILITY_DWELL.name, qos_profile(TRANSMISSIBILITY_DWELL.qos)
        )
        self.create_service(Trigger, "~/clear_curve", self._clear_curve)
        self.diagnostics = Diagnostics(self, hardware_id="transmissibility_estimator")
        self.diagnostics.set(Level.OK, "idle: waiting for /lvdt/base and /lvdt/sprung", state="idle")
        self.create_timer(streams.poll_period_s, self._poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.curve_pub.publish(curve_to_msg(self.curve))
        self.get_logger().info(
            f"estimating transmissibility; f1 = {self.geometry.natural_frequency_hz:.4g} Hz, "
            f"target mt1_std/mt1 = {self.config.target_rel_std:g}"
        )

    # ----- parameters -----
    def _on_change(self, config: EstimatorConfig, names: set[str]) -> None:
        self.config = config
        self.pipeline.config = config

    # ----- inputs -----
    def _drain_clock(self) -> ROSClock | None:
        """With sim time, /clock is taken by the poll (the newest tick sets the node clock, which only
        stamps /diagnostics and runs its timer) instead of by rclpy's TimeSource on the executor."""
        clock = take_over_clock(self)
        if clock is not None:
            self.waitset.subscribe("clock", CLOCK.name, ClockMsg, clock_tick_qos())
        return clock

    def _feed(self) -> None:
        """Hand every message since the last poll to the pipeline (operating points taken first)."""
        if self.sim_clock is not None and (ticks := self.waitset.take("clock")):
            set_sim_time(self.sim_clock, ticks[-1][0])
        self.inputs.feed({key: self.waitset.take(key) for key in INPUTS})

    def close(self) -> None:
        """Destroy the raw subscriptions (called by executors.spin before the node is destroyed)."""
        self.waitset.destroy()

    def _clear_curve(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        n = len(self.curve)
        self.curve.clear()
        self.curve_pub.publish(curve_to_msg(self.curve))
        response.success, response.message = True, f"cleared {n} point(s)"
        return response

    # ----- output -----
    def _poll(self) -> None:
        try:
            self._feed()
            points = self.pipeline.poll()
        except ValueError as exc:  # bad samples must not kill the node
            self.get_logger().error(f"estimator: {exc}")
            self.pipeline.reset()
            points = []
        for p in points:
            self.point_pub.publish(point_to_msg(p))
            self.curve.append(p)
            self.get_logger().info(
                f"point: f = {p.frequency_hz:.4f} Hz, lambda = {p.lambda_:.4f}, Mt1 = {p.mt1:.5f} "
                f"+/- {p.mt1_std:.2g}, phase = {p.phase_deg:.3f} deg"
                + ("" if p.converged else " (did not reach target_rel_std)")
                + ("" if p.steady else " (never steady)")
            )
        if points:
            self.curve_pub.publish(curve_to_msg(self.curve))
        for d in self.pipeline.poll_dwells():
            self.dwell_pub.publish(String(data=d.to_json()))
            if not d.point:
                self.get_logger().warn(f"dwell at {d.frequency_hz:.4f} Hz gave no point: {d.reason}")
        self._update_diagnostics()

    def _update_diagnostics(self) -> None:
        st = self.pipeline.status
        state = self.pipeline.state
        values = {k: v for k, v in st.items() if isinstance(v, int | float | str)}
        values.update(
            state=state,
            points=len(self.curve),
            samples_base=self.inputs.received["base"],
            samples_sprung=self.inputs.received["sprung"],
            samples_cam=self.inputs.received["cam"],
            bad_messages=self.inputs.bad_messages,
        )
        received, last_ns = self.inputs.received, self.inputs.last_arrival_ns
        if not received["base"] or not received["sprung"]:
            level, message = Level.WARN, "waiting for /lvdt/base and /lvdt/sprung"
        elif time.time_ns() - min(last_ns["base"], last_ns["sprung"]) > 2 * NS_PER_S:
            level, message = Level.WARN, f"{state}: no LVDT samples for more than 2 s"
        else:
            level, message = Level.OK, f"{state}: {st.get('reason', '')}".rstrip(": ")
        self.diagnostics.set(level, message, **values)


def main(args: list[str] | None = None) -> int:
    return spin(TransmissibilityEstimator, args)


if __name__ == "__main__":
    raise SystemExit(main())
