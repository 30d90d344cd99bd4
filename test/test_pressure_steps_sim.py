"""Pressure steps as real processes: sim_plant + pressure_controller over DDS on sim time, the plant at a
real-time factor of 2 (every assertion in plant time). The truth is /sim/ground_truth (the operating pressure
and the tank gas temperatures); the controller's own step report is read from its log and /diagnostics."""

from __future__ import annotations

import math
import uuid
from pathlib import Path

import pytest
from conftest import CONFIG, diagnostic_level, wait_until
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from airdamper_rig.control.pressure_safety import ValveModel
from airdamper_rig.control.valve_transfer import full_opening_transfer, plant_gain_pa_s
from airdamper_rig.model.damper import pressure_for_zeta_a, zeta_a_at_pressure
from airdamper_rig.model.geometry import RigGeometry

pytestmark = pytest.mark.integration
GEOMETRY = RigGeometry()
TOPICS = ("/clock", "/sim/ground_truth", "/diagnostics", "/damper/gas_temperature")
BAND = 0.005  # the goal's +-0.5 %
WALL_K = 293.15


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class StepRig:
    def __init__(self, processes, ros_probe, tmp_path: Path) -> None:
        self.probe, self.processes = ros_probe, processes
        tag = f"t{uuid.uuid4().hex[:8]}"
        devices = tmp_path / "devices"
        overlay = tmp_path / "overlay.yaml"
        overlay.write_text(
            f"sim_plant:\n  ros__parameters:\n    device_dir: {devices}\n    real_time_factor: 2.0\n"
            f"pressure_controller:\n  ros__parameters:\n    port: {devices / 'pressure'}\n"
        )
        files = [CONFIG / "rig.yaml", CONFIG / "sim.yaml", overlay]
        args = ["--ros-args", *(a for f in files for a in ("--params-file", str(f)))]
        args += [a for t in TOPICS for a in ("-r", f"{t}:=/{tag}{t}")]
        self.clock = ros_probe.collect(f"/{tag}/clock", Clock)
        self.truth = ros_probe.collect(f"/{tag}/sim/ground_truth", JointState)
        self.diags = ros_probe.collect(f"/{tag}/diagnostics", DiagnosticArray)
        self.gas = ros_probe.collect(f"/{tag}/damper/gas_temperature", Float64)
        processes.start("sim_plant", *args, name="sim_plant")
        assert wait_until(lambda: (devices / "pressure").exists(), 60.0), processes.log("sim_plant")
        processes.start("pressure_controller", *args, name="pressure_controller")
        assert wait_until(lambda: len(self.gas) > 50 and self.truth and self.clock, 60.0), (
            processes.dump_logs()
        )
        self.params = ros_probe.parameter_client("/pressure_controller")
        assert self.params.wait_for_services(20.0)
        self.last_step = (0.0, 0.0, 0.0)  # plant time of the last change [s], from and to [Pa]

    def now_s(self) -> float:
        return stamp_s(self.clock[-1].clock)

    def truth_after(self, t_s: float, name: str) -> list[tuple[float, float]]:
        out = []
        for msg in list(self.truth):
            if stamp_s(msg.header.stamp) >= t_s:
                names = list(msg.name)
                out.append((stamp_s(msg.header.stamp), msg.position[names.index(name)]))
        return out

    def loop_delays_s(self, after_s: float) -> list[float]:
        """The loop delays [plant s] the controller reported on /diagnostics since plant time ``after_s``."""
        return [
            float(kv.value)
            for d in list(self.diags)
            if stamp_s(d.header.stamp) >= after_s
            for s in d.status
            if s.name.endswith("pressure_controller")
            for kv in s.values
            if kv.key == "loop_delay_s"
        ]

    def step(self, zeta_a: float, duration_s: float) -> tuple[float, float, float]:
        """Set target_zeta_a; after ``duration_s`` of plant time: (seconds until the true operating pressure
        stayed within BAND, overshoot as a fraction of the step, the valve-limited time)."""
        p0 = self.truth_after(self.now_s(), "operating_pressure") or self.truth_after(
            0.0, "operating_pressure"
        )
        p_from, p_to = p0[-1][1], float(pressure_for_zeta_a(GEOMETRY, zeta_a))
        t0 = self.now_s()
        (result,) = self.probe.call(
            self.params.set_parameters([Parameter("target_zeta_a", value=zeta_a)]), 20.0
        ).results
        assert result.successful, result.reason
        assert wait_until(lambda: self.now_s() > t0 + duration_s, 30.0 + 2.0 * duration_s)
        trace = self.truth_after(t0, "operating_pressure")
        outside = [t for t, p in trace if abs(p - p_to) > BAND * p_to]
        settled = (max(outside) - t0) if outside else 0.0
        overshoot = max(0.0, max((p - p_to) * math.copysign(1.0, p_to - p_from) for _, p in trace))
        valve_s = full_opening_transfer(ValveModel.for_rig(GEOMETRY), p_from, p_to).time_s
        self.last_step = (t0, p_from, p_to)
        return settled, overshoot / abs(p_to - p_from), valve_s

    def controller_levels(self) -> list[int]:
        return [
            diagnostic_level(s)
            for d in list(self.diags)
            for s in d.status
            if s.name.endswith("pressure_controller")
        ]


def test_steps_land_fast_and_flat_and_the_gas_temperature_is_observed(
    processes, ros_probe, tmp_path: Path
) -> None:
    rig = StepRig(processes, ros_probe, tmp_path)
    results = {}
    valve = ValveModel.for_rig(GEOMETRY)
    for p_to in (2.41e5, 3.5e5, 1.2e5):  # the campaign's change, a big fill, a long vent near atmosphere
        zeta_a = float(zeta_a_at_pressure(GEOMETRY, p_to))
        settled, overshoot, valve_s = rig.step(zeta_a, 12.0)
        t0, p_from, _ = rig.last_step
        delays = rig.loop_delays_s(t0) or [0.0]
        results[p_to] = (settled, overshoot, valve_s, max(delays))
        # in plant time, the graph adds its loop delay (DDS, the node, the sim's pacing: the controller
        # measures it from the board's applied valve) to the valve-limited time: the first command acts a
        # delay late and the landing's time constant is at least two delays; a loaded host lengthens it
        assert settled <= 1.5 * valve_s + 0.2 + 4.0 * max(delays), results
        # the landing plans with the delay it measured: what a full opening moves in the delay's growth
        # during the step (a loaded host) may come on top of the 1 % of the step
        surprise_pa = plant_gain_pa_s(valve, p_to, p_to - p_from, 1.0, WALL_K) * (max(delays) - min(delays))
        assert overshoot <= 0.01 + surprise_pa / abs(p_to - p_from), results
    assert 2 not in rig.controller_levels(), rig.processes.log("pressure_controller")
    log = rig.processes.log("pressure_controller")
    assert log.count("pressure step") >= 3 and "valve-limited" in log, log
    # the observed gas temperature against the plant's tanks, at the end of the vent (gas 15-20 % cold)
    last = rig.truth[-1]
    names = list(last.name)
    tanks_k = 0.5 * (
        last.position[names.index("tank_1_temperature")] + last.position[names.index("tank_2_temperature")]
    )
    assert tanks_k < 0.9 * WALL_K  # still far from the wall
    assert abs(rig.gas[-1].data - tanks_k) < 1.0, (rig.gas[-1].data, tanks_k)
    print(f"steps (settled s, overshoot, valve-limited s, largest loop delay s): {results}")
