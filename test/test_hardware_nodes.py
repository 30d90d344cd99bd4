"""The three hardware nodes as real processes over DDS, against emulated boards on real ptys in this process.

A small plant thread plays each board (a first-order tank for the pressure board, a spinning cam, a scripted
LVDT); the nodes run on the wall clock here (use_sim_time is covered by the sim-plant tests).
"""

from __future__ import annotations

import itertools
import math
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from conftest import BoardPlant, diagnostic_level, wait_until
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from airdamper_rig.devices.emulators import BoardEmulator, CamMotorBoard, LvdtBoard, PressureBoard
from airdamper_rig.model.damper import pressure_for_zeta_a
from airdamper_rig.model.geometry import RigGeometry

pytestmark = pytest.mark.integration
STARTUP_S = 60.0
DAMPER_TOPICS = tuple(
    f"/damper/{t}"
    for t in ("pressure", "pressure_filtered", "pressure_setpoint", "valve_command", "zeta_a", "k")
)  # a loaded 2-core machine can take a while to start rclpy processes


@pytest.fixture
def device_dir(tmp_path: Path) -> Path:
    return tmp_path / "devices"


def plant_fixture(make: Callable[[Path], BoardPlant]):
    @pytest.fixture
    def fixture(device_dir: Path) -> Iterator[BoardPlant]:
        plant = make(device_dir)
        yield plant
        plant.close()

    return fixture


LVDT_LEVELS_M = [k * 1e-3 for k in range(-3, 4)]


def lvdt_script(board: BoardEmulator, t: float, dt: float) -> None:
    board.emit(t, LVDT_LEVELS_M[int(t * 50) % len(LVDT_LEVELS_M)])


class Tank:
    """First-order tank: fills towards 7 bar, vents towards 1 atm, rate proportional to the valve command."""

    def __init__(self, p0_pa: float, tau_s: float = 8.0) -> None:
        self.p = p0_pa
        self.tau_s = tau_s
        self.pinned_pa: float | None = None  # a stuck regulator: the pressure stays here whatever the valve

    def __call__(self, board: BoardEmulator, t: float, dt: float) -> None:
        valve = board.valve_command
        target = 7e5 if valve > 0 else 101325.0
        self.p += abs(valve) * (target - self.p) * dt / self.tau_s
        if self.pinned_pa is not None:
            self.p = self.pinned_pa
        board.emit(t, self.p + 300.0 * math.sin(2 * math.pi * 2.5 * t))  # ripple at the excitation


class Cam:
    def __init__(self) -> None:
        self.angle = 0.0

    def __call__(self, board: BoardEmulator, t: float, dt: float) -> None:
        speed = 2 * math.pi * board.commanded_speed_hz
        self.angle = (self.angle + speed * dt) % (2 * math.pi)
        board.emit(t, self.angle, speed)


lvdt_plant = plant_fixture(
    lambda d: BoardPlant(LvdtBoard("lvdt_base", link_path=d / "lvdt_base"), lvdt_script)
)
pressure_plant = plant_fixture(
    lambda d: BoardPlant(PressureBoard("pressure", link_path=d / "pressure", watchdog_s=1.0), Tank(1.5e5))
)
cam_plant = plant_fixture(lambda d: BoardPlant(CamMotorBoard("cam_motor", link_path=d / "cam_motor"), Cam()))


class Isolated:
    """A unique node name and topic prefix per test: another graph that happens to share the random
    ROS_DOMAIN_ID (other test runs on this machine) can then never be mistaken for the node under test."""

    def __init__(self, node: str, *topics: str) -> None:
        self.node = f"{node}_{uuid.uuid4().hex[:8]}"
        self.topics = topics
        self.args = ["-r", f"__node:={self.node}"]
        for topic in topics:
            self.args += ["-r", f"{topic}:={self.topic(topic)}"]

    def topic(self, name: str) -> str:
        return f"/{self.node}{name}"


def diagnostics_of(messages: list, node: str) -> list:
    return [s for m in list(messages) for s in m.status if s.name.endswith(node)]


level = diagnostic_level


def values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_lvdt_fed_garbage_publishes_only_true_samples_and_reports_it(
    processes, ros_probe, lvdt_plant
) -> None:
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    iso = Isolated("lvdt_base")
    samples = ros_probe.collect(iso.topic("/lvdt"), JointState, qos)
    diags = ros_probe.collect("/diagnostics", DiagnosticArray)
    with lvdt_plant.lock:
        lvdt_plant.board.inject_fault("garbage", probability=0.5, length=40)
        lvdt_plant.board.inject_fault("bad_checksum", probability=0.2)
    offset = 0.5e-3
    node = processes.start(
        "lvdt_publisher", "--ros-args", *iso.args, "-p", f"port:={lvdt_plant.board.port}",
        "-p", f"topic:={iso.topic('/lvdt')}", "-p", "joint_name:=base",
        "-p", f"offset_m:={offset}", "-p", "sample_rate_hz:=200.0", name="lvdt_base",
    )  # fmt: skip
    assert wait_until(lambda: len(samples) > 400, STARTUP_S), processes.log("lvdt_base")
    assert lvdt_plant.board.sample_rate_hz == 200.0  # the node configured the board
    mpc = LvdtBoard.meters_per_count
    truth = {round(level / mpc) * mpc + offset for level in LVDT_LEVELS_M}
    received = list(samples)
    for msg in received:
        assert msg.name == ["base"]
        assert len(msg.position) == 1
        assert min(abs(msg.position[0] - x) for x in truth) < 1e-12, msg.position
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in received]
    assert all(b > a for a, b in itertools.pairwise(stamps))  # one message per device sample
    assert abs(stamps[-1] - time.time()) < 2.0  # stamped on the ROS (here system) clock
    assert wait_until(lambda: any(level(s) == 1 for s in diagnostics_of(diags, iso.node)), 30.0)
    warn = next(s for s in diagnostics_of(diags, iso.node) if level(s) == 1)
    assert "corrupt" in warn.message and int(values(warn)["parse_errors"]) > 0
    assert int(values(warn)["sequence_gaps"]) > 0  # the eaten frames show up as sequence gaps
    assert node.poll() is None


def test_pressure_controller_closes_the_loop_and_refuses_bad_targets(
    processes, ros_probe, pressure_plant
) -> None:
    iso = Isolated("pressure_controller", *DAMPER_TOPICS)
    setpoints = ros_probe.collect(iso.topic("/damper/pressure_setpoint"), FluidPressure)
    filtered = ros_probe.collect(iso.topic("/damper/pressure_filtered"), FluidPressure)
    zeta = ros_probe.collect(iso.topic("/damper/zeta_a"), Float64)
    processes.start(
        "pressure_controller", "--ros-args", *iso.args, "-p", f"port:={pressure_plant.board.port}",
        "-p", "target_zeta_a:=0.33", name="pressure_controller",
    )  # fmt: skip
    target_pa = float(pressure_for_zeta_a(RigGeometry(), 0.33))
    assert wait_until(lambda: len(setpoints) > 0, STARTUP_S), processes.log("pressure_controller")
    assert setpoints[-1].fluid_pressure == pytest.approx(target_pa)
    # the loop fills the tank from 1.5 bar to the setpoint and holds it (despite the 300 Pa ripple)
    history: list[float] = []

    def settled() -> bool:
        history.append(pressure_plant.physics.p)
        recent = [m.fluid_pressure for m in filtered[-300:]]  # the last 3 s at 100 Hz
        return len(recent) == 300 and all(abs(p - target_pa) < 0.01 * target_pa for p in recent)

    assert wait_until(settled, 90.0), (
        pressure_plant.physics.p,
        filtered[-1].fluid_pressure if filtered else None,
    )
    assert abs(pressure_plant.physics.p - target_pa) < 0.01 * target_pa
    assert max(history) < 1.10 * target_pa  # a fast tank (1 -> 3 bar in 3 s) overshoots a little, never a lot
    assert zeta[-1].data == pytest.approx(0.33, rel=0.03)

    client = ros_probe.parameter_client(iso.node)
    assert client.wait_for_services(20.0)
    for bad, words in [(math.nan, "finite"), (0.05, "needs pressure"), (50.0, "needs pressure")]:
        result = ros_probe.call(client.set_parameters([Parameter("target_zeta_a", value=bad)]))
        (res,) = result.results
        assert not res.successful
        assert words in res.reason and "reachable zeta_a is [" in res.reason, res.reason
    (res,) = ros_probe.call(client.set_parameters([Parameter("target_zeta_a", value=0.4)])).results
    assert res.successful, res.reason
    new_pa = float(pressure_for_zeta_a(RigGeometry(), 0.4))
    assert wait_until(lambda: setpoints[-1].fluid_pressure == pytest.approx(new_pa), 20.0)
    (res,) = ros_probe.call(client.set_parameters([Parameter("kp", value=2e-5)])).results
    assert res.successful, res.reason
    (res,) = ros_probe.call(client.set_parameters([Parameter("pressure_max_pa", value=9e5)])).results
    assert not res.successful  # a hardware limit is read-only


def test_pressure_safety_vent_and_hold_on_silence(processes, ros_probe, pressure_plant) -> None:
    iso = Isolated("pressure_controller", *DAMPER_TOPICS)
    valve = ros_probe.collect(iso.topic("/damper/valve_command"), Float64)
    diags = ros_probe.collect("/diagnostics", DiagnosticArray)
    processes.start(
        "pressure_controller", "--ros-args", *iso.args, "-p", f"port:={pressure_plant.board.port}",
        "-p", "pressure_max_pa:=300000.0", "-p", "target_zeta_a:=0.33", name="pressure_controller",
    )  # fmt: skip
    assert wait_until(lambda: len(valve) > 10, STARTUP_S), processes.log("pressure_controller")
    with pressure_plant.lock:
        pressure_plant.physics.pinned_pa = 3.2e5  # above pressure_max_pa
    assert wait_until(lambda: valve[-1].data == -1.0 and pressure_plant.board.valve_command == -1.0, 20.0)
    assert wait_until(lambda: any("venting" in s.message for s in diagnostics_of(diags, iso.node)), 20)
    with pressure_plant.lock:
        pressure_plant.physics.pinned_pa = None
    assert wait_until(lambda: pressure_plant.physics.p < 3.0e5, 30.0)  # it vented
    with pressure_plant.lock:
        pressure_plant.board.inject_fault("silence")
    assert wait_until(lambda: valve[-1].data == 0.0 and pressure_plant.board.valve_command == 0.0, 20.0)
    assert wait_until(
        lambda: any(
            level(s) == 2 and "no pressure frame" in s.message for s in diagnostics_of(diags, iso.node)
        ),
        20.0,
    )
    n = len(valve)
    time.sleep(1.5)
    assert all(v.data == 0.0 for v in valve[n:])  # holds closed
    assert pressure_plant.board.valve_command == 0.0


def test_a_frame_handler_that_raises_closes_the_valve_itself_and_ends_the_node(
    ros_domain: int, device_dir: Path
) -> None:
    """Frames are handled on the read thread: a bug in the control path there closes the valve from that
    thread (the executor is not spun, the board's watchdog is 10 min), and the node's next health check
    ends its spin with the cause, as an exception in an executor callback does."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from airdamper_rig.nodes.pressure_controller import PressureController

    plant = BoardPlant(
        PressureBoard("pressure", link_path=device_dir / "pressure", watchdog_s=600.0), Tank(1.5e5)
    )
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        args = ["--ros-args", "-p", f"port:={plant.board.port}", "-p", "target_zeta_a:=0.33"]
        node = PressureController(cli_args=[*args, "-r", f"__node:=pressure_{uuid.uuid4().hex[:8]}"])
        assert wait_until(lambda: plant.board.valve_command > 0.0, STARTUP_S)  # filling, no spin needed

        def broken_law(*_args: object, **_kwargs: object) -> None:
            raise ZeroDivisionError("injected control-law bug")

        node.loop.on_reading = broken_law  # type: ignore[method-assign]
        assert wait_until(lambda: plant.board.valve_command == 0.0, 10.0)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        with pytest.raises(RuntimeError, match="frame handler failed") as failure:
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)
        assert isinstance(failure.value.__cause__, ZeroDivisionError)
        executor.shutdown()
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
        plant.close()


def test_cam_motor_ramps_limits_and_stops(processes, ros_probe, cam_plant) -> None:
    iso = Isolated("cam_motor", "/cam/joint_state", "/cam/commanded_hz")
    states = ros_probe.collect(iso.topic("/cam/joint_state"), JointState)
    processes.start(
        "cam_motor", "--ros-args", *iso.args, "-p", f"port:={cam_plant.board.port}",
        "-p", "ramp_hz_per_s:=1.0", name="cam_motor",
    )  # fmt: skip
    assert wait_until(lambda: len(states) > 10, STARTUP_S), processes.log("cam_motor")
    client = ros_probe.parameter_client(iso.node)
    assert client.wait_for_services(20.0)
    (res,) = ros_probe.call(client.set_parameters([Parameter("excitation_hz", value=7.0)])).results
    assert not res.successful and "Max: 6.0" in res.reason  # the descriptor range is max_excitation_hz
    (res,) = ros_probe.call(client.set_parameters([Parameter("excitation_hz", value=2.0)])).results
    assert res.successful, res.reason
    seen: list[float] = []
    assert wait_until(lambda: seen.append(cam_plant.board.commanded_speed_hz) or seen[-1] == 2.0, 30.0)
    assert any(0.2 < s < 1.8 for s in seen)  # ramped, not stepped
    assert wait_until(lambda: abs(states[-1].velocity[0] - 2 * math.pi * 2.0) < 1e-2, 10.0)
    assert states[-1].name == ["cam"] and 0 <= states[-1].position[0] < 2 * math.pi
    stop = ros_probe.node.create_client(Trigger, f"/{iso.node}/stop")
    assert stop.wait_for_service(20.0)
    response = ros_probe.call(stop.call_async(Trigger.Request()))
    assert response.success
    assert wait_until(lambda: cam_plant.board.commanded_speed_hz == 0.0, 5.0)  # at once, no ramp down
    (value,) = ros_probe.call(client.get_parameters(["excitation_hz"])).values
    assert value.double_value == 0.0
    time.sleep(1.0)
    assert cam_plant.board.commanded_speed_hz == 0.0 and cam_plant.board.host_connected


def test_nodes_refuse_a_missing_port_with_a_clear_error(processes) -> None:
    proc = processes.start("lvdt_publisher", name="noport")  # no port given
    assert proc.wait(60) == 2
    assert "parameter 'port'" in processes.log("noport")
    assert "Traceback" not in processes.log("noport")


def test_lifecycle_without_autostart_keeps_the_motor_off_until_activated(
    processes, ros_probe, cam_plant
) -> None:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    iso = Isolated("cam_motor", "/cam/joint_state", "/cam/commanded_hz")
    processes.start(
        "cam_motor", "--ros-args", *iso.args, "-p", f"port:={cam_plant.board.port}", "-p", "autostart:=false",
        "-p", "excitation_hz:=1.0", "-p", "ramp_hz_per_s:=5.0", name="cam_motor",
    )  # fmt: skip
    get_state = ros_probe.node.create_client(GetState, f"/{iso.node}/get_state")
    change = ros_probe.node.create_client(ChangeState, f"/{iso.node}/change_state")
    assert get_state.wait_for_service(STARTUP_S) and change.wait_for_service(20.0)
    assert ros_probe.call(get_state.call_async(GetState.Request())).current_state.label == "unconfigured"
    time.sleep(1.0)
    assert not cam_plant.board.host_connected and cam_plant.board.commanded_speed_hz == 0.0
    for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        request = ChangeState.Request(transition=Transition(id=transition))
        assert ros_probe.call(change.call_async(request), timeout_s=60.0).success
    assert wait_until(lambda: cam_plant.board.commanded_speed_hz == 1.0, 20.0)
    request = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE))
    assert ros_probe.call(change.call_async(request), timeout_s=60.0).success
    assert wait_until(lambda: cam_plant.board.commanded_speed_hz == 0.0, 15.0)  # inactive = motor stopped
    time.sleep(0.5)
    assert cam_plant.board.commanded_speed_hz == 0.0


def start_lvdt_node(processes, ros_probe, name: str, link: Path, *extra: str) -> tuple[Isolated, list, list]:
    """An lvdt_publisher on ``link`` under a unique name; returns it with its samples and /diagnostics."""
    iso = Isolated(name)
    samples = ros_probe.collect(iso.topic("/lvdt"), JointState, QoSProfile(depth=1000))
    diags = ros_probe.collect("/diagnostics", DiagnosticArray)
    processes.start(
        "lvdt_publisher", "--ros-args", *iso.args, "-p", f"port:={link}",
        "-p", f"topic:={iso.topic('/lvdt')}", *extra, name="lvdt",
    )  # fmt: skip
    return iso, samples, diags


def test_lvdt_node_survives_unplug_and_replug(processes, ros_probe, device_dir: Path) -> None:
    link = device_dir / "lvdt_sprung"
    plant = BoardPlant(LvdtBoard("lvdt_sprung", link_path=link), lvdt_script)
    try:
        iso, samples, diags = start_lvdt_node(processes, ros_probe, "lvdt_sprung", link)
        assert wait_until(lambda: len(samples) > 100, STARTUP_S), processes.log("lvdt")
        plant.close()  # cable pulled
        assert wait_until(lambda: any(level(s) == 2 for s in diagnostics_of(diags, iso.node)), 30.0), [
            s.message for s in diagnostics_of(diags, iso.node)
        ]
        plant = BoardPlant(LvdtBoard("lvdt_sprung", link_path=link), lvdt_script)  # plugged back in
        n = len(samples)
        assert wait_until(lambda: len(samples) > n + 200, 30.0)
        assert wait_until(
            lambda: any(
                level(s) == 0 and int(values(s).get("reconnects", 0)) >= 1
                for s in diagnostics_of(diags, iso.node)
            ),
            30.0,
        )
    finally:
        plant.close()


def test_lvdt_diagnostics_tell_the_truth_and_the_clock_choice_is_fixed(
    processes, ros_probe, device_dir
) -> None:
    """Issue 14: a board that only answers keepalives is stale, a reboot is a WARN and gets its rate back,
    and use_sim_time cannot be toggled on a running node."""
    link = device_dir / "lvdt_base"
    plant = BoardPlant(LvdtBoard("lvdt_base", link_path=link, sample_rate_hz=500.0), lvdt_script)
    try:
        iso, samples, diags = start_lvdt_node(
            processes, ros_probe, "lvdt_base", link, "-p", "sample_rate_hz:=200.0"
        )
        assert wait_until(lambda: len(samples) > 100 and plant.board.sample_rate_hz == 200.0, STARTUP_S)
        assert wait_until(lambda: any(level(s) == 0 for s in diagnostics_of(diags, iso.node)), 30.0)

        def statuses_since(n: int) -> list:
            return diagnostics_of(diags[n:], iso.node)

        n = len(diags)
        with plant.lock:
            plant.board.inject_fault("restart")  # back at its 500 Hz boot rate
        assert wait_until(lambda: any("board restarted" in s.message for s in statuses_since(n)), 30.0)
        assert wait_until(lambda: plant.board.sample_rate_hz == 200.0, 10.0)  # the node's RATE was re-sent
        warn = next(s for s in statuses_since(n) if "board restarted" in s.message)
        assert level(warn) == 1 and values(warn)["boots"] == "1"

        n = len(diags)
        with plant.lock:
            plant.board.inject_fault("drop", probability=1.0)  # no samples; keepalives are still ACKed
        assert wait_until(
            lambda: any(level(s) == 2 and "sent no sample" in s.message for s in statuses_since(n)), 30.0
        ), [s.message for s in statuses_since(n)]

        client = ros_probe.parameter_client(iso.node)
        assert client.wait_for_services(20.0)
        (res,) = ros_probe.call(client.set_parameters([Parameter("use_sim_time", value=True)])).results
        assert not res.successful and "use_sim_time cannot change while the node runs" in res.reason
        (value,) = ros_probe.call(client.get_parameters(["use_sim_time"])).values
        assert value.bool_value is False
    finally:
        plant.close()
