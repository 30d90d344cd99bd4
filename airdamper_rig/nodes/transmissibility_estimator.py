"""transmissibility_estimator: /lvdt/base + /lvdt/sprung (+ /cam/joint_state, operating point) ->
/transmissibility/point, the latched /transmissibility/curve (layouts in transmissibility_msgs) and one
/transmissibility/dwell record per dwell (its point, or why there is none).

All maths is in airdamper_rig.estimation.pipeline; this node only wires ROS messages to it. The three
JointState streams (900 messages/s at real time) are taken serialized and handed to the pipeline in one
decoded batch per poll (the pipeline's results do not depend on how its samples are chunked).
"""

from __future__ import annotations

import itertools
import math
import struct
import time
from dataclasses import dataclass, field

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from airdamper_rig.bag.cdr import CdrError, decode_joint_states
from airdamper_rig.contract import (
    CAM_JOINT_STATE,
    DAMPER_K,
    DAMPER_PRESSURE,
    DAMPER_ZETA_A,
    LVDT_BASE,
    LVDT_QOS,
    LVDT_SPRUNG,
    TRANSMISSIBILITY_CURVE,
    TRANSMISSIBILITY_DWELL,
    TRANSMISSIBILITY_POINT,
    Level,
    Qos,
    stamp_s,
)
from airdamper_rig.estimation.curve import TransmissibilityPoint
from airdamper_rig.estimation.pipeline import (
    CLOCK_RESTART_S,
    ESTIMATOR_PARAMETERS,
    EstimatorConfig,
    TransmissibilityPipeline,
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


@dataclass
class RawStream:
    """Serialized JointState messages of one stream since the last poll, with receipt times [s, steady]."""

    column: str  # "position" (LVDT) or "velocity" (cam): its first element is the sample
    messages: list[bytes] = field(default_factory=list)
    received_s: list[float] = field(default_factory=list)

    def add(self, raw: bytes) -> None:
        self.messages.append(raw)
        self.received_s.append(time.monotonic())

    def take(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(stamps [s], values, receipt times) of every message since the last take; a message without a
        positive stamp and a finite first value (or not a JointState) has NaN there."""
        messages, received = self.messages, self.received_s
        self.messages, self.received_s = [], []
        try:
            columns = decode_joint_states(messages)
            t, v = columns.stamp_s, getattr(columns, self.column)
        except CdrError:  # one malformed message: decode them one by one
            t, v = np.full(len(messages), np.nan), np.full(len(messages), np.nan)
            for i, raw in enumerate(messages):
                try:
                    one = decode_joint_states([raw])
                except CdrError:
                    continue
                t[i], v[i] = one.stamp_s[0], getattr(one, self.column)[0]
        return t, v, np.asarray(received)


def base_stamp_s(raw: bytes) -> float | None:
    """header.stamp [s] of a serialized JointState, None when it is too short to hold one."""
    if len(raw) < 12:
        return None
    sec, nanosec = struct.unpack_from("<iI", raw, 4)
    return sec + nanosec * 1e-9


def restart_segments(t: np.ndarray) -> list[slice]:
    """The runs of ``t`` between jumps back of more than CLOCK_RESTART_S (each reaches the pipeline alone,
    so a restart inside a batch resets it just as sample by sample)."""
    cuts = [0, *(np.flatnonzero(np.diff(t) < -CLOCK_RESTART_S) + 1).tolist(), t.size]
    return [slice(a, b) for a, b in itertools.pairwise(cuts)]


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
        self.received = {"base": 0, "sprung": 0, "cam": 0}
        self.bad_messages = 0
        self.last_sample_wall = {"base": -math.inf, "sprung": -math.inf, "cam": -math.inf}
        self.raw = {
            "base": RawStream("position"),
            "sprung": RawStream("position"),
            "cam": RawStream("velocity"),
        }
        self._last_base_stamp_s = -math.inf  # of the newest base message received: stamps /damper/zeta_a, k
        stream_qos = qos_profile(LVDT_QOS.with_depth(streams.queue_depth))
        self.create_subscription(JointState, LVDT_BASE.name, self._on_base, stream_qos, raw=True)
        self.create_subscription(JointState, LVDT_SPRUNG.name, self.raw["sprung"].add, stream_qos, raw=True)
        self.create_subscription(
            JointState, CAM_JOINT_STATE.name, self.raw["cam"].add, qos_profile(Qos(200)), raw=True
        )
        self.create_subscription(FluidPressure, DAMPER_PRESSURE.name, self._on_pressure, qos_profile(Qos(50)))
        self.create_subscription(Float64, DAMPER_ZETA_A.name, self._on_zeta_a, qos_profile(Qos(50)))
        self.create_subscription(Float64, DAMPER_K.name, self._on_k, qos_profile(Qos(50)))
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
    def _on_base(self, raw: bytes) -> None:
        self.raw["base"].add(raw)
        stamp = base_stamp_s(raw)
        if stamp is not None and stamp > 0.0:  # the pipeline's newest base time: it restarts on a jump back
            last = self._last_base_stamp_s
            self._last_base_stamp_s = stamp if stamp < last - CLOCK_RESTART_S else max(last, stamp)

    def _feed(self) -> None:
        """Hand every JointState since the last poll to the pipeline (one batch per stream)."""
        adders = {
            "base": self.pipeline.add_base,
            "sprung": self.pipeline.add_sprung,
            "cam": self.pipeline.add_cam,
        }
        for key, stream in self.raw.items():
            t, v, received = stream.take()
            good = (t > 0.0) & np.isfinite(t) & np.isfinite(v)
            n_good = int(np.count_nonzero(good))
            self.bad_messages += t.size - n_good
            if not n_good:
                continue
            self.received[key] += n_good
            self.last_sample_wall[key] = float(received[good][-1])
            t, v = t[good], v[good]
            for part in restart_segments(t):
                adders[key](t[part], v[part])

    def _on_pressure(self, msg: FluidPressure) -> None:
        t = stamp_s(msg.header.stamp)
        self.pipeline.add_operating_point(t if t > 0.0 else None, pressure_pa=msg.fluid_pressure)

    def _on_zeta_a(self, msg: Float64) -> None:  # stamped with the newest base sample, as the pipeline would
        self.pipeline.add_operating_point(self._last_base_stamp_s, zeta_a=msg.data)

    def _on_k(self, msg: Float64) -> None:
        self.pipeline.add_operating_point(self._last_base_stamp_s, k=msg.data)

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
            samples_base=self.received["base"],
            samples_sprung=self.received["sprung"],
            samples_cam=self.received["cam"],
            bad_messages=self.bad_messages,
        )
        if not self.received["base"] or not self.received["sprung"]:
            level, message = Level.WARN, "waiting for /lvdt/base and /lvdt/sprung"
        elif time.monotonic() - min(self.last_sample_wall["base"], self.last_sample_wall["sprung"]) > 2.0:
            level, message = Level.WARN, f"{state}: no LVDT samples for more than 2 s"
        else:
            level, message = Level.OK, f"{state}: {st.get('reason', '')}".rstrip(": ")
        self.diagnostics.set(level, message, **values)


def main(args: list[str] | None = None) -> int:
    return spin(TransmissibilityEstimator, args)


if __name__ == "__main__":
    raise SystemExit(main())
