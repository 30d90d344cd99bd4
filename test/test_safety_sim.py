"""Pressure safety as real processes: sim_plant + pressure_controller over DDS on sim time, with the sim's
fault parameters (the fault campaign of issue 14). The true tank pressure comes from /sim/ground_truth; the
transducer reading is never trusted by the test."""

from __future__ import annotations

import math
import uuid
from pathlib import Path

import pytest
from conftest import CONFIG, diagnostic_level, wait_until
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from airdamper_rig.model.damper import pressure_for_zeta_a
from airdamper_rig.model.geometry import RigGeometry

pytestmark = [pytest.mark.integration, pytest.mark.graph]
MAX_PA = 4.0e5  # pressure_max_pa of this test
ALLOWED_PA = 1.02 * MAX_PA  # the goal: never above pressure_max_pa + 2 %
ERROR_WITHIN_S = 3.0
TOPICS = (
    "/clock",
    "/sim/ground_truth",
    "/diagnostics",
    "/damper/valve_command",
    "/damper/pressure_filtered",
    "/damper/pressure",
)
PLAUSIBLE_PA = 0.5e5  # a repaired transducer reads the tank's 1-4 bar abs, far above the plausible minimum


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def sim_args(tmp_path: Path, tag: str, overlay: str, topics: tuple[str, ...]) -> list[str]:
    """--ros-args for every process of a test: rig + sim config, the test's overlay, private topics."""
    path = tmp_path / "overlay.yaml"
    path.write_text(overlay)
    files = [CONFIG / "rig.yaml", CONFIG / "sim.yaml", path]
    return ["--ros-args", *(a for f in files for a in ("--params-file", str(f)))] + [
        a for t in topics for a in ("-r", f"{t}:=/{tag}{t}")
    ]


class SafetyRig:
    """The two processes and what the probe sees of them (sim time throughout)."""

    def __init__(self, processes, ros_probe, tmp_path: Path, sim_parameters: str = "") -> None:
        """``sim_parameters``: more sim_plant parameters, as YAML lines (e.g. its firmware boards)."""
        self.probe = ros_probe
        tag = f"t{uuid.uuid4().hex[:8]}"
        devices = tmp_path / "devices"
        overlay = (
            f"sim_plant:\n  ros__parameters:\n    device_dir: {devices}\n"
            + "".join(f"    {line}\n" for line in sim_parameters.splitlines() if line.strip())
            + f"pressure_controller:\n  ros__parameters:\n    port: {devices / 'pressure'}\n"
            f"    pressure_max_pa: {MAX_PA}\n    target_zeta_a: 0.27\n"
        )
        args = sim_args(tmp_path, tag, overlay, TOPICS)
        self.clock = ros_probe.collect(f"/{tag}/clock", Clock)
        self.truth = ros_probe.collect(f"/{tag}/sim/ground_truth", JointState)
        self.diags = ros_probe.collect(f"/{tag}/diagnostics", DiagnosticArray)
        self.valve = ros_probe.collect(f"/{tag}/damper/valve_command", Float64)
        self.filtered = ros_probe.collect(f"/{tag}/damper/pressure_filtered", FluidPressure)
        self.measured = ros_probe.collect(f"/{tag}/damper/pressure", FluidPressure)
        processes.start("sim_plant", *args, name="sim_plant")
        assert wait_until(lambda: (devices / "pressure").exists(), 60.0), processes.log("sim_plant")
        processes.start("pressure_controller", *args, name="pressure_controller")
        self.processes = processes
        assert wait_until(lambda: len(self.filtered) > 50 and self.truth and self.clock, 60.0), (
            processes.dump_logs()
        )
        self.sim_params = ros_probe.parameter_client("/sim_plant")
        self.controller_params = ros_probe.parameter_client("/pressure_controller")
        assert self.sim_params.wait_for_services(20.0) and self.controller_params.wait_for_services(20.0)

    def now_s(self) -> float:
        return stamp_s(self.clock[-1].clock)

    def tank_pa(self, msg: JointState) -> float:
        names = list(msg.name)
        return max(msg.position[names.index("tank_1_pressure")], msg.position[names.index("tank_2_pressure")])

    def operating_pa(self) -> float:
        msg = self.truth[-1]
        return msg.position[list(msg.name).index("operating_pressure")]

    def set(self, client, name: str, value: object) -> None:
        (result,) = self.probe.call(client.set_parameters([Parameter(name, value=value)]), 20.0).results
        assert result.successful, result.reason

    def controller_level(self) -> int:
        """The controller's latest diagnostic level; STALE (3) before its first status arrives."""
        status = self.controller_status()
        return diagnostic_level(status[-1]) if status else 3

    def controller_status(self) -> list:
        return [s for d in list(self.diags) for s in d.status if s.name.endswith("pressure_controller")]

    def first_error_after(self, t_s: float, words: str) -> float:
        """Sim seconds from ``t_s`` to the first ERROR of the controller containing ``words``."""
        errors = [
            stamp_s(d.header.stamp)
            for d in list(self.diags)
            for s in d.status
            if s.name.endswith("pressure_controller") and diagnostic_level(s) == 2 and words in s.message
        ]
        return min((t - t_s for t in errors if t >= t_s), default=float("inf"))

    def peak_tank_after(self, t_s: float) -> float:
        return max(self.tank_pa(m) for m in list(self.truth) if stamp_s(m.header.stamp) >= t_s)

    def tank_at(self, t_s: float) -> float:
        """True tank pressure [Pa abs] of the first ground-truth sample at or after sim time ``t_s``."""
        return next(self.tank_pa(m) for m in list(self.truth) if stamp_s(m.header.stamp) >= t_s)

    def repaired(self, t_s: float) -> bool:
        """Whether the controller has published a plausible reading stamped at or after sim time ``t_s``:
        the repaired transducer's frames have reached it (on firmware boards they travel a serial link)."""
        return any(
            stamp_s(m.header.stamp) >= t_s and m.fluid_pressure > PLAUSIBLE_PA for m in list(self.measured)
        )

    def reset_fault(self) -> Trigger.Response:
        client = self.probe.node.create_client(Trigger, "/pressure_controller/reset_fault")
        assert client.wait_for_service(20.0)
        return self.probe.call(client.call_async(Trigger.Request()), 20.0)


def test_a_failed_transducer_never_over_pressurises_the_tank(processes, ros_probe, tmp_path: Path) -> None:
    rig = SafetyRig(processes, ros_probe, tmp_path)
    setpoint = float(pressure_for_zeta_a(RigGeometry(), 0.27))  # 2.98 bar, filled from the sim's 2.0 bar

    # reads 0 Pa mid-fill (the campaign's failure: the old loop filled at full valve to 7 bar)
    assert wait_until(lambda: rig.operating_pa() > 2.5e5, 60.0), rig.operating_pa()
    t_fail = rig.now_s()
    rig.set(rig.sim_params, "fault_pressure_sensor", "zero")
    assert wait_until(lambda: rig.now_s() > t_fail + 8.0, 60.0)
    latency = {"zero": rig.first_error_after(t_fail, "plausible minimum")}
    peaks = {"zero": rig.peak_tank_after(t_fail)}
    assert latency["zero"] <= ERROR_WITHIN_S, rig.controller_status()[-1:]
    # nothing filled once the fault is declared (the fill runs on while the test's set call travels)
    t_error = t_fail + latency["zero"]
    assert rig.peak_tank_after(t_error) <= rig.tank_at(t_error) + 0.05e5
    assert peaks["zero"] <= ALLOWED_PA
    assert rig.valve[-1].data == 0.0
    refused = rig.reset_fault()
    assert not refused.success and "plausible minimum" in refused.message

    # the transducer is repaired: the fault stays latched until ~/reset_fault, then control resumes
    rig.set(rig.sim_params, "fault_pressure_sensor", "")
    assert wait_until(lambda: rig.now_s() > t_fail + 10.0, 60.0)
    assert rig.controller_level() == 2
    assert rig.reset_fault().success
    assert wait_until(lambda: abs(rig.operating_pa() - setpoint) < 0.02 * setpoint, 60.0), rig.operating_pa()

    # frozen reading
    t_fail = rig.now_s()
    rig.set(rig.sim_params, "fault_pressure_sensor", "stuck")
    assert wait_until(lambda: rig.now_s() > t_fail + 5.0, 60.0)
    latency["stuck"], peaks["stuck"] = rig.first_error_after(t_fail, "frozen"), rig.peak_tank_after(t_fail)
    assert latency["stuck"] <= ERROR_WITHIN_S, rig.controller_status()[-1:]
    assert peaks["stuck"] <= ALLOWED_PA
    rig.set(rig.sim_params, "fault_pressure_sensor", "")
    assert rig.reset_fault().success

    # silent transducer: hold (not latched: control resumes by itself when readings return)
    assert wait_until(lambda: rig.controller_level() == 0, 30.0), rig.controller_status()[-1:]
    t_fail = rig.now_s()
    rig.set(rig.sim_params, "fault_pressure_sensor", "silent")
    assert wait_until(lambda: rig.now_s() > t_fail + 5.0, 60.0)
    latency["silent"] = rig.first_error_after(t_fail, "no pressure frame")
    peaks["silent"] = rig.peak_tank_after(t_fail)
    assert latency["silent"] <= ERROR_WITHIN_S, rig.controller_status()[-1:]
    assert peaks["silent"] <= ALLOWED_PA
    rig.set(rig.sim_params, "fault_pressure_sensor", "")
    assert wait_until(lambda: rig.controller_level() == 0, 30.0), rig.controller_status()[-1:]

    # valve stuck closed: a higher setpoint that the pressure does not follow is a fault
    rig.set(rig.sim_params, "fault_valve_stuck", True)
    t_fail = rig.now_s()
    rig.set(rig.controller_params, "target_zeta_a", 0.25)  # 3.47 bar
    assert wait_until(lambda: rig.now_s() > t_fail + 5.0, 60.0)
    latency["valve_stuck"] = rig.first_error_after(t_fail, "valve stuck")
    assert latency["valve_stuck"] <= ERROR_WITHIN_S, rig.controller_status()[-1:]
    assert rig.peak_tank_after(0.0) <= ALLOWED_PA
    print(f"ERROR after [sim s]: {latency}; peak true tank after the failure [Pa]: {peaks}")
    assert processes.started[0][1].poll() is None and processes.started[1][1].poll() is None


def test_a_stalled_cam_is_stopped_and_reported(processes, ros_probe, tmp_path: Path) -> None:
    tag = f"t{uuid.uuid4().hex[:8]}"
    devices = tmp_path / "devices"
    overlay = (
        f"sim_plant:\n  ros__parameters:\n    device_dir: {devices}\n"
        f"cam_motor:\n  ros__parameters:\n    port: {devices / 'cam_motor'}\n    ramp_hz_per_s: 2.0\n"
    )
    args = sim_args(tmp_path, tag, overlay, ("/clock", "/diagnostics", "/cam/joint_state"))
    clock = ros_probe.collect(f"/{tag}/clock", Clock)
    diags = ros_probe.collect(f"/{tag}/diagnostics", DiagnosticArray)
    cam = ros_probe.collect(f"/{tag}/cam/joint_state", JointState)
    processes.start("sim_plant", *args, name="sim_plant")
    assert wait_until(lambda: (devices / "cam_motor").exists(), 60.0), processes.log("sim_plant")
    processes.start("cam_motor", *args, name="cam_motor")
    sim_params = ros_probe.parameter_client("/sim_plant")
    cam_params = ros_probe.parameter_client("/cam_motor")
    assert sim_params.wait_for_services(20.0) and cam_params.wait_for_services(30.0)

    def set_param(client, name: str, value: object) -> None:
        (result,) = ros_probe.call(client.set_parameters([Parameter(name, value=value)]), 20.0).results
        assert result.successful, result.reason

    def speed_hz() -> float:
        return cam[-1].velocity[0] / (2 * math.pi) if cam else 0.0

    def stall_errors_after(t_s: float) -> list[float]:
        return [
            stamp_s(d.header.stamp) - t_s
            for d in list(diags)
            for s in d.status
            if s.name == "/cam_motor" and diagnostic_level(s) == 2 and "stalled" in s.message
            and stamp_s(d.header.stamp) >= t_s
        ]  # fmt: skip

    set_param(cam_params, "excitation_hz", 2.0)
    assert wait_until(lambda: abs(speed_hz() - 2.0) < 0.05, 60.0), speed_hz()
    t_stall = stamp_s(clock[-1].clock)
    set_param(sim_params, "fault_motor_stall", True)
    assert wait_until(lambda: stall_errors_after(t_stall), 30.0), [
        s.message for d in diags[-3:] for s in d.status
    ]
    assert min(stall_errors_after(t_stall)) <= ERROR_WITHIN_S
    set_param(sim_params, "fault_motor_stall", False)
    t_cleared = stamp_s(clock[-1].clock)  # the jam is cleared; the motor stays stopped until commanded again
    assert wait_until(lambda: stamp_s(clock[-1].clock) > t_cleared + 1.0, 30.0)
    assert abs(speed_hz()) < 0.05
    set_param(cam_params, "excitation_hz", 2.0)
    assert wait_until(lambda: abs(speed_hz() - 2.0) < 0.05, 60.0), speed_hz()
