"""transmissibility_estimator: /lvdt/base + /lvdt/sprung (+ /cam/joint_state, operating point) ->
/transmissibility/point and the latched /transmissibility/curve (layouts in transmissibility_msgs).

All maths is in airdamper_rig.estimation.pipeline; this node only wires ROS messages to it.
"""

from __future__ import annotations

import math
import time
from dataclasses import fields, replace

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from airdamper_rig.estimation.curve import TransmissibilityPoint
from airdamper_rig.estimation.pipeline import EstimatorConfig, TransmissibilityPipeline
from airdamper_rig.nodes.common import (
    Diagnostics,
    declare,
    declare_rig_geometry,
    reject_non_finite,
    spin,
    stamp_s,
)
from airdamper_rig.nodes.transmissibility_msgs import curve_to_msg, point_to_msg

# parameter name -> (description, minimum, maximum); defaults come from EstimatorConfig
SETTINGS: dict[str, tuple[str, float, float]] = {
    "target_rel_std": ("a point is done when mt1_std / mt1 reaches this [-]", 1e-5, 0.5),
    "max_dwell_s": ("longest measuring window per point [s]", 0.5, 3600.0),
    "min_cycles": ("shortest measuring window [cycles]", 2.0, 10000.0),
    "harmonics": ("highest harmonic in the sine fit (2..H are nuisance columns)", 1, 10),
    "steady_cycles": ("steady-state test window [cycles]", 4.0, 1000.0),
    "steady_tolerance": ("per-cycle relative change regarded as steady [-]", 1e-6, 0.1),
    "max_settle_s": ("measure anyway (steady = 0) after settling this long [s]", 0.5, 3600.0),
    "frequency_step_rel": ("relative frequency change that starts a new point [-]", 1e-4, 0.5),
    "min_frequency_hz": ("excitation below this is off [Hz]", 0.01, 100.0),
    "max_frequency_hz": ("frequency search limit without the cam [Hz]", 0.1, 500.0),
    "min_base_amplitude_m": ("base amplitude below this is no excitation [m]", 1e-9, 0.1),
    "update_period_s": ("data time between evaluations [s]", 0.01, 60.0),
    "cam_window_s": ("cam speed median window [s]", 0.01, 60.0),
    "cam_timeout_s": ("cam data older than this: frequency from the base signal [s]", 0.1, 600.0),
}


class TransmissibilityEstimator(Node):
    def __init__(self) -> None:
        super().__init__("transmissibility_estimator")
        reject_non_finite(self)
        self.geometry = declare_rig_geometry(self)
        defaults = EstimatorConfig(natural_frequency_hz=self.geometry.natural_frequency_hz)
        values = {
            name: declare(self, name, getattr(defaults, name), desc, minimum=lo, maximum=hi)
            for name, (desc, lo, hi) in SETTINGS.items()
        }
        self.config = replace(defaults, **values)  # validates: a bad combination is a clear startup error
        depth = declare(
            self,
            "queue_depth",
            2000,
            "subscription queue per LVDT stream [samples]",
            minimum=100,
            maximum=100000,
            read_only=True,
        )
        poll_s = declare(
            self,
            "poll_period_s",
            0.2,
            "wall-clock period of pipeline polls [s]",
            minimum=0.01,
            maximum=10.0,
            read_only=True,
        )
        self.pipeline = TransmissibilityPipeline(self.config)
        self.curve: list[TransmissibilityPoint] = []
        self.received = {"base": 0, "sprung": 0, "cam": 0}
        self.bad_messages = 0
        self.last_sample_wall = {"base": -math.inf, "sprung": -math.inf, "cam": -math.inf}
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        stream_qos = QoSProfile(
            depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
        )
        self.create_subscription(JointState, "/lvdt/base", self._on_base, stream_qos)
        self.create_subscription(JointState, "/lvdt/sprung", self._on_sprung, stream_qos)
        self.create_subscription(JointState, "/cam/joint_state", self._on_cam, 200)
        self.create_subscription(FluidPressure, "/damper/pressure", self._on_pressure, 50)
        self.create_subscription(Float64, "/damper/zeta_a", self._on_zeta_a, 50)
        self.create_subscription(Float64, "/damper/k", self._on_k, 50)
        self.point_pub = self.create_publisher(Float64MultiArray, "/transmissibility/point", 50)
        latched = QoSProfile(
            depth=1,
            history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.curve_pub = self.create_publisher(Float64MultiArray, "/transmissibility/curve", latched)
        self.create_service(Trigger, "~/clear_curve", self._clear_curve)
        self.diagnostics = Diagnostics(self, hardware_id="transmissibility_estimator")
        self.diagnostics.set("OK", "idle: waiting for /lvdt/base and /lvdt/sprung", state="idle")
        self.create_timer(poll_s, self._poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.curve_pub.publish(curve_to_msg(self.curve))
        self.get_logger().info(
            f"estimating transmissibility; f1 = {self.geometry.natural_frequency_hz:.4g} Hz, "
            f"target mt1_std/mt1 = {self.config.target_rel_std:g}"
        )

    # ----- parameters -----
    def _config_with(self, parameters: list[Parameter]) -> EstimatorConfig:
        names = {f.name for f in fields(EstimatorConfig)}
        changes = {p.name: p.value for p in parameters if p.name in names and p.name in SETTINGS}
        return replace(self.config, **changes)

    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        try:
            self._config_with(parameters)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, parameters: list[Parameter]) -> None:
        self.config = self._config_with(parameters)
        self.pipeline.config = self.config

    # ----- inputs -----
    def _sample(self, msg: JointState, value: list[float], key: str) -> tuple[float, float] | None:
        t = stamp_s(msg.header.stamp)
        if not value or t <= 0.0 or not math.isfinite(value[0]):
            self.bad_messages += 1
            return None
        self.received[key] += 1
        self.last_sample_wall[key] = time.monotonic()
        return t, float(value[0])

    def _on_base(self, msg: JointState) -> None:
        s = self._sample(msg, list(msg.position), "base")
        if s:
            self.pipeline.add_base(*s)

    def _on_sprung(self, msg: JointState) -> None:
        s = self._sample(msg, list(msg.position), "sprung")
        if s:
            self.pipeline.add_sprung(*s)

    def _on_cam(self, msg: JointState) -> None:
        s = self._sample(msg, list(msg.velocity), "cam")
        if s:
            self.pipeline.add_cam(*s)

    def _on_pressure(self, msg: FluidPressure) -> None:
        t = stamp_s(msg.header.stamp)
        self.pipeline.add_operating_point(t if t > 0.0 else None, pressure_pa=msg.fluid_pressure)

    def _on_zeta_a(self, msg: Float64) -> None:
        self.pipeline.add_operating_point(None, zeta_a=msg.data)

    def _on_k(self, msg: Float64) -> None:
        self.pipeline.add_operating_point(None, k=msg.data)

    def _clear_curve(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        n = len(self.curve)
        self.curve.clear()
        self.curve_pub.publish(curve_to_msg(self.curve))
        response.success, response.message = True, f"cleared {n} point(s)"
        return response

    # ----- output -----
    def _poll(self) -> None:
        try:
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
                + ("" if p.converged else " (dwell timeout)")
                + ("" if p.steady else " (never steady)")
            )
        if points:
            self.curve_pub.publish(curve_to_msg(self.curve))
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
            level, message = "WARN", "waiting for /lvdt/base and /lvdt/sprung"
        elif time.monotonic() - min(self.last_sample_wall["base"], self.last_sample_wall["sprung"]) > 2.0:
            level, message = "WARN", f"{state}: no LVDT samples for more than 2 s"
        else:
            level, message = "OK", f"{state}: {st.get('reason', '')}".rstrip(": ")
        self.diagnostics.set(level, message, **values)


def main(args: list[str] | None = None) -> int:
    return spin(TransmissibilityEstimator, args)


if __name__ == "__main__":
    raise SystemExit(main())
