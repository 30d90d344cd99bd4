"""The real hardware nodes (lvdt_publisher, cam_motor, pressure_controller) as processes over DDS against the
board firmware under simavr (paced to wall time), as they would run against flashed Arduinos."""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest
from conftest import wait_until
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import FluidPressure, JointState
from std_srvs.srv import Trigger
from test_firmware import built
from test_hardware_nodes import DAMPER_TOPICS, STARTUP_S, Isolated, diagnostics_of, values

from airdamper_rig.devices.firmware import FirmwareBoard
from airdamper_rig.model.damper import pressure_for_zeta_a
from airdamper_rig.model.geometry import RigGeometry

pytestmark = pytest.mark.integration


def board_fixture(kind: str):
    @pytest.fixture
    def fixture() -> Iterator[FirmwareBoard]:
        built()
        with FirmwareBoard(kind, seed=3) as board:
            yield board

    return fixture


lvdt_board = board_fixture("lvdt")
cam_board = board_fixture("cam_motor")
pressure_board = board_fixture("pressure")


def positions(messages: list) -> np.ndarray:
    return np.array([m.position[0] for m in messages])


def stamps(messages: list) -> np.ndarray:
    return np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in messages])


def sine_amplitude(x: np.ndarray, rate_hz: float, f_hz: float) -> float:
    """Amplitude of the ``f_hz`` component, samples taken every 1 / ``rate_hz`` (the board's exact period)."""
    t = np.arange(x.size) / rate_hz
    basis = np.column_stack([np.cos(2 * math.pi * f_hz * t), np.sin(2 * math.pi * f_hz * t), np.ones_like(t)])
    (a, b, _), *_ = np.linalg.lstsq(basis, x, rcond=None)
    return math.hypot(a, b)


def test_lvdt_publisher_follows_the_firmware_sine_and_recovers_from_a_board_reset(
    processes, ros_probe, lvdt_board
) -> None:
    rate_hz, f_hz = 500.0, 3.0
    lvdt_board.set_signal(0, "SINE", 2.5, 1.0, f_hz, 0.0)  # 1 V = 10 mm at the conditioner's 100 mV/mm
    iso = Isolated("lvdt_base")
    samples = ros_probe.collect(iso.topic("/lvdt"), JointState, QoSProfile(depth=5000))
    diags = ros_probe.collect("/diagnostics", DiagnosticArray)
    processes.start(
        "lvdt_publisher", "--ros-args", *iso.args, "-p", f"port:={lvdt_board.port}",
        "-p", f"topic:={iso.topic('/lvdt')}", "-p", "joint_name:=base", "-p", f"sample_rate_hz:={rate_hz}",
        name="lvdt",
    )  # fmt: skip
    assert wait_until(lambda: len(samples) > 1500, STARTUP_S), processes.log("lvdt")
    time.sleep(0.5)
    window = list(samples)[-1500:]  # 3 s at 500 Hz, one message per device sample, in order
    assert all(m.name == ["base"] for m in window)
    assert sine_amplitude(positions(window), rate_hz, f_hz) == pytest.approx(0.010, rel=0.005)
    assert abs(np.mean(positions(window))) < 2e-5
    steps = np.diff(stamps(window))
    assert np.all(steps > 0) and np.mean(steps) == pytest.approx(1 / rate_hz, rel=0.01)
    named = [s for s in diagnostics_of(diags, iso.node) if values(s).get("board") == "lvdt"]  # from its IDN
    assert named and int(values(named[-1])["parse_errors"]) == 0
    # reset: the board boots at 250 Hz and announces itself; the node re-sends its rate and carries on
    n = len(samples)
    lvdt_board.reset()
    assert wait_until(
        lambda: any(int(values(s).get("restarts", 0)) >= 1 for s in diagnostics_of(diags, iso.node)), 20.0
    ), [s.message for s in diagnostics_of(diags, iso.node)]
    assert wait_until(lambda: len(samples) > n + 1200, 20.0)
    after = list(samples)[-1000:]
    assert np.mean(np.diff(stamps(after))) == pytest.approx(1 / rate_hz, rel=0.01)
    assert sine_amplitude(positions(after), rate_hz, f_hz) == pytest.approx(0.010, rel=0.005)


def test_cam_motor_node_drives_the_firmware_speed_loop_and_stops_it(processes, ros_probe, cam_board) -> None:
    iso = Isolated("cam_motor", "/cam/joint_state", "/cam/commanded_hz")
    states = ros_probe.collect(iso.topic("/cam/joint_state"), JointState, QoSProfile(depth=1000))
    processes.start(
        "cam_motor", "--ros-args", *iso.args, "-p", f"port:={cam_board.port}", "-p", "ramp_hz_per_s:=4.0",
        "-p", "excitation_hz:=2.0", name="cam_motor",
    )  # fmt: skip
    target = 2 * math.pi * 2.0

    def at_speed() -> bool:
        recent = [m.velocity[0] for m in list(states)[-100:]]  # the last second at 100 Hz
        return len(recent) == 100 and abs(np.mean(recent) - target) < 0.005 * target

    assert wait_until(at_speed, STARTUP_S), (processes.log("cam_motor"), cam_board.outputs())
    assert cam_board.outputs()["omega_rad_s"] == pytest.approx(target, rel=0.02)
    stop = ros_probe.node.create_client(Trigger, f"/{iso.node}/stop")
    assert stop.wait_for_service(20.0)
    assert ros_probe.call(stop.call_async(Trigger.Request())).success
    assert wait_until(lambda: cam_board.outputs()["pwm"] == 0.0, 2.0)
    time.sleep(1.0)
    assert cam_board.outputs()["pwm"] == 0.0  # the node's keepalive is SPEED 0 now


def test_pressure_controller_holds_the_firmware_tank_and_a_dead_host_closes_the_valve(
    processes, ros_probe, pressure_board
) -> None:
    pressure_board.command("TANK 150000")
    iso = Isolated("pressure_controller", *DAMPER_TOPICS)
    filtered = ros_probe.collect(iso.topic("/damper/pressure_filtered"), FluidPressure)
    node = processes.start(
        "pressure_controller", "--ros-args", *iso.args, "-p", f"port:={pressure_board.port}",
        "-p", "target_zeta_a:=0.33", name="pressure_controller",
    )  # fmt: skip
    target_pa = float(pressure_for_zeta_a(RigGeometry(), 0.33))

    def settled() -> bool:
        recent = [m.fluid_pressure for m in filtered[-300:]]  # 3 s at 100 Hz
        return len(recent) == 300 and all(abs(p - target_pa) < 0.01 * target_pa for p in recent)

    assert wait_until(settled, 90.0), (processes.log("pressure_controller"), pressure_board.outputs())
    assert pressure_board.outputs()["p_pa"] == pytest.approx(target_pa, rel=0.01)
    client = ros_probe.parameter_client(iso.node)
    assert client.wait_for_services(20.0)
    (res,) = ros_probe.call(client.set_parameters([Parameter("target_zeta_a", value=0.28)])).results
    assert res.successful, res.reason  # a higher pressure: the controller fills
    assert wait_until(lambda: pressure_board.outputs()["fill"] > 0.0, 10.0)
    node.send_signal(signal.SIGKILL)  # the host dies with the fill valve open: the board's watchdog closes it
    node.wait(10)
    killed_at = pressure_board.outputs()["t_s"]
    assert wait_until(lambda: pressure_board.outputs()["fill"] == 0.0, 5.0)
    assert pressure_board.outputs()["t_s"] - killed_at < 1.5
    assert pressure_board.outputs()["vent"] == 0.0
