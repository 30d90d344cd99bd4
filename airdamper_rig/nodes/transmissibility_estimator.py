"""transmissibility_estimator: /lvdt/base + /lvdt/sprung (+ /cam/joint_state, operating point) ->
/transmissibility/point, the latched /transmissibility/curve (layouts in transmissibility_msgs) and one
/transmissibility/dwell record per dwell (its point, or why there is none).

All maths is in airdamper_rig.estimation.pipeline; this node only wires ROS messages to it. No input message
wakes the executor: the six input topics (about 1000 messages/s at real time) are raw subscriptions
(rclpy_adapter.RawWaitSet) that the ``poll_period_s`` steady timer drains, handing the pipeline each poll's
messages as bag replay hands it a bag's (InputFeeder; the pipeline's results do not depend on how its
samples are chunked). With sim time the poll takes /clock too (the newest tick sets the node clock).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from rclpy.clock import Clock, ClockType, ROSClock
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from airdamper_rig.bag.cdr import CdrError, decode_float64, decode_joint_states, decode_stamped_float64
from airdamper_rig.contract import (
    CAM_JOINT_STATE,
    CLOCK,
    DAMPER_K,
    DAMPER_PRESSURE,
    DAMPER_ZETA_A,
    LVDT_BASE,
    LVDT_QOS,
    LVDT_SPRUNG,
    NS_PER_S,
    TRANSMISSIBILITY_CURVE,
    TRANSMISSIBILITY_DWELL,
    TRANSMISSIBILITY_POINT,
    Level,
    Qos,
)
from airdamper_rig.estimation.curve import TransmissibilityPoint
from airdamper_rig.estimation.pipeline import (
    CLOCK_RESTART_S,
    ESTIMATOR_PARAMETERS,
    EstimatorConfig,
    TransmissibilityPipeline,
    latest_base_time,
)
from airdamper_rig.nodes.common import (
    DeclaredParameters,
    Diagnostics,
    declare_parameters,
    declare_rig_geometry,
    guard_parameter_sets,
    qos_profile,
    spin,
)
from airdamper_rig.nodes.rclpy_adapter import RawWaitSet, Taken, detach_clock_subscription, set_sim_time
from airdamper_rig.nodes.transmissibility_msgs import curve_to_msg, point_to_msg
from airdamper_rig.parameters import ParameterSpec, ParameterTable


@dataclass(frozen=True)
class StreamSettings:
    """How the node takes its inputs: LVDT subscription depth and the wall-clock poll period (a point is
    published at most that late)."""

    queue_depth: int = 2000
    poll_period_s: float = 0.05


STREAM_PARAMETERS = ParameterTable(
    [
        ParameterSpec(
            "queue_depth", "subscription queue per LVDT stream [samples]", 100, 100000, read_only=True
        ),
        ParameterSpec("poll_period_s", "wall-clock period of pipeline polls [s]", 0.01, 10.0, read_only=True),
    ]
)

Decoder = Callable[[Sequence[bytes]], tuple[np.ndarray, np.ndarray]]
"""(stamp [s], value) per serialized message; raises CdrError when one is not the expected type."""


def _joint_column(column: str) -> Decoder:
    def decode(messages: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
        columns = decode_joint_states(messages)
        return columns.stamp_s, getattr(columns, column)

    return decode


def _unstamped(messages: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(len(messages)), decode_float64(messages)  # no header: stamped by arrival (0)


# key: (topic, message class, decoder); JointState: the first element of position (LVDT) or velocity (cam)
JOINT_INPUTS: dict[str, tuple[str, type, Decoder]] = {
    "base": (LVDT_BASE.name, JointState, _joint_column("position")),
    "sprung": (LVDT_SPRUNG.name, JointState, _joint_column("position")),
    "cam": (CAM_JOINT_STATE.name, JointState, _joint_column("velocity")),
}
# key = the pipeline's operating-point argument
OPERATING_INPUTS: dict[str, tuple[str, type, Decoder]] = {
    "pressure_pa": (DAMPER_PRESSURE.name, FluidPressure, decode_stamped_float64),
    "zeta_a": (DAMPER_ZETA_A.name, Float64, _unstamped),
    "k": (DAMPER_K.name, Float64, _unstamped),
}
SMALL_QUEUE_DEPTH = 1000
"""Queue of the 100 Hz inputs (cam, operating point) [messages]: 10 s at real time, 5 s at the tests'
real-time factor 2, where one poll (50 ms) takes 10."""


def decode_taken(decode: Decoder, messages: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """``decode`` of every message at once; when one is malformed, each alone (its stamp and value NaN)."""
    try:
        return decode(messages)
    except CdrError:
        pass
    t, v = np.full(len(messages), np.nan), np.full(len(messages), np.nan)
    for i, raw in enumerate(messages):
        try:
            one = decode([raw])
        except CdrError:
            continue
        t[i], v[i] = one[0][0], one[1][0]
    return t, v


def restart_segments(t: np.ndarray) -> list[slice]:
    """The runs of ``t`` between jumps back of more than CLOCK_RESTART_S (each reaches the pipeline alone,
    so a restart inside a batch resets it just as sample by sample)."""
    cuts = [0, *(np.flatnonzero(np.diff(t) < -CLOCK_RESTART_S) + 1).tolist(), t.size]
    return [slice(a, b) for a, b in itertools.pairwise(cuts)]


class InputFeeder:
    """Hands the messages of each poll to the pipeline the way bag replay hands it a bag's (bag/replay.py):
    the valid JointState samples (a positive stamp and a finite value) per stream, then the operating-point
    samples of each topic in arrival order, stamped with their own header stamp when positive, else with
    the latest valid base sample that had arrived with them (``latest_base_time``, on receipt times)."""

    def __init__(self, pipeline: TransmissibilityPipeline) -> None:
        self.pipeline = pipeline
        self.received = dict.fromkeys(JOINT_INPUTS, 0)
        self.bad_messages = 0
        self.last_arrival_ns = dict.fromkeys(JOINT_INPUTS, 0)  # receipt of the newest [ns, system clock]
        # valid base samples (times [s], receipts [ns]) of the poll before, and the latest one before those:
        # an operating point taken now arrived after that poll's operating-point take, and so after every
        # base sample of the polls before it, but maybe before some of that poll's own
        self._base_before_s = -math.inf
        self._last_base: tuple[np.ndarray, np.ndarray] = (np.empty(0), np.empty(0, dtype=np.int64))

    def feed(self, taken: Mapping[str, Taken]) -> None:
        """One poll's messages per input key, oldest first, with their receipt times [ns, system clock; 0 =
        none]. The operating-point topics must have been taken before the JointStates: then every base
        sample that arrived before one of them has been taken (in this poll or an earlier one)."""
        adders = {
            "base": self.pipeline.add_base,
            "sprung": self.pipeline.add_sprung,
            "cam": self.pipeline.add_cam,
        }
        operating = {
            key: self._decode(decode, taken.get(key, [])) for key, (_, _, decode) in OPERATING_INPUTS.items()
        }
        base_t, base_ns = self._last_base
        for key, (_, _, decode) in JOINT_INPUTS.items():
            t, v, arrival_ns = self._decode(decode, taken.get(key, []))
            good = (t > 0.0) & np.isfinite(t) & np.isfinite(v)
            n_good = int(np.count_nonzero(good))
            self.bad_messages += t.size - n_good
            if not n_good:
                continue
            t, v, arrival_ns = t[good], v[good], arrival_ns[good]
            self.received[key] += n_good
            self.last_arrival_ns[key] = int(arrival_ns[-1])
            if key == "base":
                self._base_before_s = float(base_t[-1]) if base_t.size else self._base_before_s
                self._last_base = (t, arrival_ns)
                base_t, base_ns = np.concatenate([base_t, t]), np.concatenate([base_ns, arrival_ns])
            for part in restart_segments(t):
                adders[key](t[part], v[part])
        for key, (t, v, arrival_ns) in operating.items():
            ok = np.isfinite(t)
            self.bad_messages += t.size - int(np.count_nonzero(ok))
            t = np.where(t > 0.0, t, latest_base_time(base_t, base_ns, arrival_ns, self._base_before_s))
            for t_s, value in zip(t[ok].tolist(), v[ok].tolist(), strict=True):
                self.pipeline.add_operating_point(t_s, **{key: value})

    @staticmethod
    def _decode(decode: Decoder, taken: Taken) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(stamps [s], values, receipt times [ns]; a missing receipt time is now: the operating points are
        decoded before the JointStates, as they were taken)."""
        t, v = decode_taken(decode, [raw for raw, _ in taken])
        arrival_ns = np.array([ns for _, ns in taken], dtype=np.int64)
        arrival_ns[arrival_ns == 0] = time.time_ns()
        return t, v, arrival_ns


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
        for key, (topic, msg_class, _) in {**OPERATING_INPUTS, **JOINT_INPUTS}.items():
            lvdt = key in ("base", "sprung")
            self.waitset.subscribe(
                key, topic, msg_class, stream_qos if lvdt else qos_profile(Qos(SMALL_QUEUE_DEPTH))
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
        if not detach_clock_subscription(self):
            return None
        self.waitset.subscribe("clock", CLOCK.name, ClockMsg, qos_profile(Qos(1, reliable=False)))
        return cast(ROSClock, self.get_clock())

    def _feed(self) -> None:
        """Hand every message since the last poll to the pipeline (operating points taken first)."""
        if self.sim_clock is not None and (ticks := self.waitset.take("clock")):
            set_sim_time(self.sim_clock, ticks[-1][0])
        self.inputs.feed({key: self.waitset.take(key) for key in [*OPERATING_INPUTS, *JOINT_INPUTS]})

    def close(self) -> None:
        """Destroy the raw subscriptions (called by common.spin before the node is destroyed)."""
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
