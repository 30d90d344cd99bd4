"""The logic the nodes delegate to, without DDS: link health, the sim stepper, the cam speed ramp, the
driver's command-with-keepalive, and the pressure controller's target refusal."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import BoardPlant, wait_until

from airdamper_rig.contract import Level
from airdamper_rig.control.cam import CamSpeed
from airdamper_rig.control.pressure_loop import (
    PRESSURE_CONTROLLER_PARAMETERS,
    PressureControllerConfig,
    target_refusal,
)
from airdamper_rig.devices.driver import BoardDriver, DriverStats
from airdamper_rig.devices.emulators import BoardEmulator, PressureBoard
from airdamper_rig.devices.link import LinkMonitor, link_health
from airdamper_rig.devices.protocol import Identify, SetValve
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.sim.rig import PLANT_QUANTUM_S, SimConfig, SimRig, open_boards
from airdamper_rig.sim.stepping import MAX_SUB_CHUNKS_PER_TICK, SimRunConfig, SimStepper


def stats(**changes: object) -> DriverStats:
    base = DriverStats(
        port="/dev/x", connected=True, frames=100, samples=100, dropped=0, restarts=0, clock_resets=0,
        reconnects=0, write_errors=0, unclocked=0, seconds_since_data=0.01, seconds_since_sample=0.01,
        last_sample_stamp_s=10.0, commanded_rate_hz=100.0,
    )  # fmt: skip
    return dataclasses.replace(base, **changes)


def test_link_health_levels() -> None:
    assert link_health(stats(connected=False, last_error="open: no such file"), None, 1.0) == (
        Level.ERROR,
        "board not connected (open: no such file); retrying",
    )
    level, message = link_health(stats(seconds_since_data=2.5, seconds_since_sample=2.5), None, 1.0)
    assert level is Level.ERROR and message == "stale: no frame for 2.5 s"
    previous = stats()
    one_second_later = {"samples": 200, "last_sample_stamp_s": 11.0}  # 100 samples in 1 s: as commanded
    assert link_health(stats(**one_second_later), previous, 1.0) == (Level.OK, "streaming")
    level, message = link_health(stats(unclocked=5), previous, 1.0)  # frames came, none could be stamped
    assert level is Level.WARN and "no ROS time yet" in message
    level, message = link_health(
        stats(**one_second_later, parse_errors={"bad_checksum": 3}, last_parse_error="bad checksum"),
        previous,
        1.0,
    )
    assert level is Level.WARN and message.startswith("3 corrupt lines")
    level, message = link_health(stats(**one_second_later, dropped=4), previous, 1.0)
    assert level is Level.WARN and "4 samples lost" in message
    level, message = link_health(stats(**one_second_later, last_nak="RATE: out of range"), previous, 1.0)
    assert level is Level.WARN and "refused a command: RATE: out of range" in message


def test_link_health_stale_means_no_sample_even_while_the_board_answers() -> None:
    """The campaign's board that sent no samples but ACKed every keepalive showed 'streaming'."""
    level, message = link_health(stats(seconds_since_data=0.05, seconds_since_sample=3.0), stats(), 1.0)
    assert level is Level.ERROR and message == "stale: the board answers but sent no sample for 3.0 s"


@pytest.mark.parametrize(
    ("samples_per_s", "expected"),
    [
        (100, Level.OK),
        (108, Level.OK),
        (115, Level.WARN),
        (85, Level.WARN),
        (45, Level.ERROR),
        (500, Level.ERROR),
    ],
)
def test_link_health_checks_the_rate_on_sample_time(samples_per_s: int, expected: Level) -> None:
    # sample time, not wall time: at a real-time factor of 5, 5 s of plant time pass in one health period
    previous = stats()
    now = stats(samples=100 + 5 * samples_per_s, last_sample_stamp_s=15.0)
    level, message = link_health(now, previous, 1.0)
    assert level is expected, message
    if expected is not Level.OK:
        assert message == f"sample rate {samples_per_s:.4g} Hz, commanded 100 Hz"


def test_link_health_reports_a_board_restart_with_its_count() -> None:
    previous = stats(boots=1, restarts=1)
    level, message = link_health(
        stats(samples=200, last_sample_stamp_s=11.0, boots=2, restarts=2), previous, 1.0
    )
    assert (
        level is Level.WARN and message == "board restarted (2 since start); its setup (RATE) was sent again"
    )


def test_link_monitor_reports_the_rate_over_one_period_and_the_board() -> None:
    monitor = LinkMonitor()
    level, _, values = monitor.update(stats(), 1.0)
    assert level is Level.OK and values["rate_hz"] == 0.0 and values["board"] == ""
    identity = Identify(board="lvdt", name="lvdt_base", firmware="1.0", sample_rate_hz=250.0)
    later = stats(samples=350, last_sample_stamp_s=11.0, identity=identity, parse_errors={"malformed": 2})
    _, _, values = monitor.update(later, 1.0)
    assert values["rate_hz"] == 250.0 and values["board"] == "lvdt_base"
    assert values["parse_errors"] == 2 and values["parse_errors.malformed"] == 2


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[SimRig]:
    config = SimConfig(seed=1)
    sim = SimRig(config, open_boards(config, None))
    yield sim
    sim.close()


def test_stepper_sub_chunks_are_clock_ticks_and_follow_wall_time(rig: SimRig) -> None:
    stepper = SimStepper(rig, SimRunConfig(real_time_factor=2.0, clock_rate_hz=100.0))
    assert list(stepper.advance(10.0)) == []  # the first tick sets the wall-time reference
    steps = list(stepper.advance(10.05))  # 50 ms of wall time at 2x: 100 ms of plant time in 10 ms ticks
    assert [round(s.t_s, 6) for s in steps] == [round(0.01 * k, 6) for k in range(1, 11)]
    assert all(s.advanced and s.clock for s in steps)
    assert sum(len(s.truth) for s in steps) == 11  # ground truth at 100 Hz of plant time: t = 0 ... 0.1
    assert rig.t_s == pytest.approx(0.1)


def test_a_slower_clock_keeps_10_ms_sub_chunks_and_ticks_on_its_own_grid(rig: SimRig) -> None:
    """The plant reads the host's commands once per sub-chunk: /clock at 50 Hz must not make that 20 ms."""
    stepper = SimStepper(rig, SimRunConfig(real_time_factor=1.0, clock_rate_hz=50.0))
    list(stepper.advance(0.0))
    steps = [step for k in range(1, 11) for step in stepper.advance(0.01 * k)]
    assert [round(s.t_s, 6) for s in steps] == [round(0.01 * k, 6) for k in range(1, 11)]
    clocks = [round(s.t_s, 6) for s in steps if s.clock]
    assert clocks == [0.01] + [round(0.02 * k, 6) for k in range(1, 6)]  # the first at once, then the grid
    stepper.configure(SimRunConfig(real_time_factor=1.0, clock_rate_hz=30.0))  # a new grid: 1/30 s
    steps = [step for k in range(11, 21) for step in stepper.advance(0.01 * k)]
    assert [round(s.t_s, 6) for s in steps if s.clock] == [0.14, 0.17, 0.2]
    stepper.configure(SimRunConfig(real_time_factor=1.0, clock_rate_hz=1.0))  # 1 Hz, then 1000 Hz:
    steps = [step for k in range(21, 61) for step in stepper.advance(0.01 * k)]
    assert not any(s.clock for s in steps)  # no /clock in 0.2-0.6 s of plant time
    stepper.configure(SimRunConfig(real_time_factor=1.0, clock_rate_hz=1000.0))
    assert [s.clock for s in stepper.advance(0.61)] == [True] * 10  # the new rate at once


def test_stepper_caps_sub_chunks_per_tick_and_holds_on_backlog(rig: SimRig) -> None:
    stepper = SimStepper(rig, SimRunConfig(real_time_factor=20.0, clock_rate_hz=1000.0))
    list(stepper.advance(0.0))
    steps = list(stepper.advance(0.01))  # 0.2 s of plant time: 1 kHz would be 200 /clock messages
    assert len(steps) == MAX_SUB_CHUNKS_PER_TICK and rig.t_s == pytest.approx(0.2)
    assert all(s.clock for s in steps)  # 10 ms sub-chunks, each a /clock
    stepper.configure(SimRunConfig(real_time_factor=20.0, clock_rate_hz=1000.0, max_backlog_lines=10))
    rig.host_backlog_lines = lambda: 11  # type: ignore[method-assign]  # a connected host stopped reading
    assert list(stepper.advance(0.02)) == [] and stepper.pacer.held
    assert rig.t_s == pytest.approx(0.2)


def test_stepper_status_once_per_window_with_the_achieved_rate(rig: SimRig) -> None:
    stepper = SimStepper(rig, SimRunConfig(real_time_factor=1.0))
    assert stepper.status(0.0) is None
    list(stepper.advance(0.0))
    for k in range(1, 51):
        list(stepper.advance(0.01 * k))
        assert stepper.status(0.01 * k) is None  # inside the first 1 s window
    status = stepper.status(1.0)  # 0.5 s of plant time in 1 s of wall time: too slow
    assert (
        status is not None and status.level is Level.WARN and "slower than real_time_factor" in status.message
    )
    assert status.values["achieved_real_time_factor"] == pytest.approx(0.5, abs=PLANT_QUANTUM_S)
    rig.update_faults(motor_stall=True)
    for k in range(101, 201):
        list(stepper.advance(0.01 * k))
    status = stepper.status(2.0)
    assert status is not None and status.message == "faults injected: {'motor_stall': True}"


def test_cam_speed_ramps_on_node_time_and_stops_at_once() -> None:
    speed = CamSpeed(ramp_hz_per_s=1.0)
    speed.idle(None)  # no clock yet
    assert speed.update(2.0, 10.0) == (0.0, True)  # the first tick only sets the time base (sent once)
    assert speed.update(2.0, 10.5) == (0.5, True)
    assert speed.update(2.0, 10.5) == (0.5, False)  # unchanged: nothing new to send
    speed.idle(20.0)  # inactive for 9.5 s: no catching up afterwards
    assert speed.update(2.0, 20.25) == (0.75, True)
    speed.stop()
    assert speed.ramp.value == 0.0 and speed.sent_hz == 0.0


def hold_valve(board: BoardEmulator, t_s: float, dt_s: float) -> None:
    board.emit(t_s, 2e5)


def test_driver_command_sends_and_keeps_alive(tmp_path: Path) -> None:
    plant = BoardPlant(PressureBoard("pressure", link_path=tmp_path / "pressure", watchdog_s=0.5), hold_valve)
    driver = BoardDriver(plant.board.port, lambda frame, stamp: None, keepalive_s=0.1).start()
    try:
        assert wait_until(lambda: driver.connected, 20.0)
        assert driver.command(SetValve(0.4))
        assert wait_until(lambda: plant.board.valve_command == 0.4, 20.0)
        # the keepalive re-sends it: past the board's 0.5 s watchdog the valve is still open
        assert not wait_until(lambda: plant.board.valve_command != 0.4, 1.5)
    finally:
        driver.close()
        plant.close()


def test_pressure_controller_target_refusal_names_the_reachable_interval() -> None:
    geometry = RigGeometry()
    config = PressureControllerConfig.for_rig(geometry)
    values = PRESSURE_CONTROLLER_PARAMETERS.values_of(config)
    assert target_refusal(geometry, values) == "" and config.plan(geometry).reachable
    window = "reachable zeta_a is [0.19, 0.4624] for pressure [101325, 600000] Pa abs"
    for bad in (math.nan, 0.1, -0.2):
        reason = target_refusal(geometry, {**values, "target_zeta_a": bad})
        assert reason.startswith("target_zeta_a") and reason.endswith(window), reason
    narrowed = PRESSURE_CONTROLLER_PARAMETERS.build(config, {"pressure_max_pa": 3e5, "kp": 2e-5})
    assert narrowed.limits.pressure_max_pa == 3e5 and narrowed.gains.kp == 2e-5
    assert target_refusal(geometry, {**values, "pressure_max_pa": 3e5, "target_zeta_a": 0.25})


def test_estimator_raw_streams_decode_like_the_typed_messages() -> None:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from airdamper_rig.estimation.feeder import JOINT_INPUTS, decode_taken, restart_segments

    messages = []
    for stamp_s, value in ((1.25, 0.5), (1.5, math.nan), (0.0, 0.2), (2.0, -3.0)):
        msg = JointState(name=["cam"], position=[1.0], velocity=[value])
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp_s), round(stamp_s % 1 * 1e9)
        messages.append(serialize_message(msg))
    messages.append(serialize_message(JointState(name=["cam"])))  # no velocity: a bad message
    messages.append(b"\x00\x01\x00\x00junk")  # not a JointState
    t, v = decode_taken(JOINT_INPUTS["cam"].decode, messages)
    assert t[:4].tolist() == [1.25, 1.5, 0.0, 2.0] and v[0] == 0.5 and v[3] == -3.0
    assert math.isnan(v[1]) and math.isnan(v[4]) and math.isnan(t[5]) and t.size == 6
    assert restart_segments(np.array([5.0, 6.0, 0.1, 0.2, 7.0])) == [slice(0, 2), slice(2, 5)]


def test_rmw_timestamps_count_only_when_plausibly_on_this_hosts_clock() -> None:
    from airdamper_rig.contract import NS_PER_S
    from airdamper_rig.nodes.rclpy_adapter import on_this_clock_ns, tick_reference_s

    now = 10 * NS_PER_S
    assert on_this_clock_ns(now - 5_000, now) == now - 5_000
    assert on_this_clock_ns(0, now) == now  # the rmw gave none
    assert on_this_clock_ns(now + 1, now) == now  # ahead of this clock: another host's
    assert on_this_clock_ns(now - NS_PER_S, now) == now  # a second or more behind: not this clock either
    tick = {"received_timestamp": now, "source_timestamp": now - 2_000}
    assert tick_reference_s(tick) == pytest.approx((now - 2_000) * 1e-9, abs=1e-12)
    assert tick_reference_s({"received_timestamp": now, "source_timestamp": 0}) == pytest.approx(10.0)


class RecordingPipeline:
    """Stands in for the TransmissibilityPipeline: what the live node's InputFeeder hands it, in order."""

    def __init__(self) -> None:
        self.samples: dict[str, list[tuple[float, float]]] = {"base": [], "sprung": [], "cam": []}
        self.operating: list[tuple[str, float, float]] = []  # (key, t_s, value) in call order

    def add_base(self, t: np.ndarray, v: np.ndarray) -> None:
        self.samples["base"] += zip(t.tolist(), v.tolist(), strict=True)

    def add_sprung(self, t: np.ndarray, v: np.ndarray) -> None:
        self.samples["sprung"] += zip(t.tolist(), v.tolist(), strict=True)

    def add_cam(self, t: np.ndarray, v: np.ndarray) -> None:
        self.samples["cam"] += zip(t.tolist(), v.tolist(), strict=True)

    def add_operating_point(self, t_s: float, **value: float) -> None:
        ((key, v),) = value.items()
        self.operating.append((key, t_s, v))


def test_estimator_polls_feed_every_message_as_bag_replay_does(tmp_path: Path) -> None:
    """The live node's inputs (InputFeeder, polled in batches) and bag replay of the same messages with the
    same arrival times give the pipeline the same samples: none lost, none added, each operating point in
    arrival order with the same stamp (its own, or the latest base sample that had arrived with it)."""
    from rclpy.serialization import serialize_message
    from rclpy.time import Time
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    from airdamper_rig.bag.replay import load_streams
    from airdamper_rig.bag.types import message_definition
    from airdamper_rig.bag.writer import BagWriter
    from airdamper_rig.estimation.feeder import JOINT_INPUTS, OPERATING_INPUTS, InputFeeder

    rng = np.random.default_rng(3)
    topics = {key: source.topic.name for key, source in {**JOINT_INPUTS, **OPERATING_INPUTS}.items()}
    rates_hz = {
        "base": 250.0,
        "sprung": 250.0,
        "cam": 100.0,
        "pressure_pa": 100.0,
        "zeta_a": 100.0,
        "k": 100.0,
    }
    sent: list[tuple[int, str, bytes]] = []  # (arrival [ns], key, CDR)
    base_arrival_ns = np.empty(0, dtype=np.int64)
    for key, rate in rates_hz.items():
        start_s = 10.0 if key in JOINT_INPUTS else 9.97  # the first operating points come before any base
        t_s = start_s + np.arange(0.0, 3.0, 1.0 / rate) + rng.uniform(0, 1e-3)
        arrival_ns = np.round((t_s + rng.uniform(1e-4, 3e-3, t_s.size)) * 1e9).astype(np.int64)
        if key == "base":
            base_arrival_ns = arrival_ns = np.maximum.accumulate(arrival_ns)
        if key == "zeta_a":  # ties: a base sample that arrived at the same ns counts as arrived
            arrival_ns[5::50] = base_arrival_ns[np.searchsorted(base_arrival_ns, arrival_ns[5::50])]
        arrival_ns = np.maximum.accumulate(arrival_ns)  # one subscription delivers in order
        for i, (t, ns) in enumerate(zip(t_s.tolist(), arrival_ns.tolist(), strict=True)):
            stamp = Time(nanoseconds=round(t * 1e9)).to_msg()
            if key in JOINT_INPUTS:
                msg = JointState(name=[key], position=[float(np.sin(t))], velocity=[float(np.cos(t))])
                msg.header.stamp = stamp
            elif key == "pressure_pa":
                msg = FluidPressure(fluid_pressure=2.0e5 + i)
                if i % 7:  # every seventh unstamped: stamped by arrival, like a Float64
                    msg.header.stamp = stamp
            else:
                msg = Float64(data=(0.3 if key == "zeta_a" else 0.4) + 1e-4 * i)
            sent.append((ns, key, serialize_message(msg)))
    sent.sort(key=lambda m: m[0])

    writer = BagWriter(tmp_path / "bag", storage="mcap")
    channels = {}
    for key, source in {**JOINT_INPUTS, **OPERATING_INPUTS}.items():
        msgtype = source.topic.type
        msgdef, rihs01 = message_definition(msgtype)
        channels[key] = writer.add_topic(source.topic.name, msgtype, msgdef=msgdef, rihs01=rihs01)
    for ns, key, raw in sent:
        writer.write(channels[key], ns, raw)
    writer.close()
    replayed = load_streams(tmp_path / "bag")

    live = RecordingPipeline()
    feeder = InputFeeder(live)  # type: ignore[arg-type]
    queues = {key: [(raw, ns) for ns, k, raw in sent if k == key] for key in topics}
    taken = dict.fromkeys(topics, 0)
    ops_cut = sent[0][0]
    while any(taken[key] < len(queue) for key, queue in queues.items()):
        joint_cut = ops_cut + int(
            rng.uniform(0, 2e6)
        )  # a poll takes the JointStates after the operating points
        batch = {}
        for key, queue in queues.items():
            cut = joint_cut if key in JOINT_INPUTS else ops_cut
            end = taken[key]
            while end < len(queue) and queue[end][1] <= cut:
                end += 1
            batch[key], taken[key] = queue[taken[key] : end], end
        feeder.feed(batch)
        ops_cut += int(rng.uniform(20e6, 80e6))  # 50 ms polls, some late

    for key in JOINT_INPUTS:
        stream = getattr(replayed, key)
        assert live.samples[key] == list(zip(stream.t_s.tolist(), stream.value.tolist(), strict=True)), key
    for key in OPERATING_INPUTS:
        stream = replayed.operating[key]
        fed = [(t, v) for k, t, v in live.operating if k == key]
        assert fed == list(zip(stream.t_s.tolist(), stream.value.tolist(), strict=True)), key
    unstamped = [t for k, t, _ in live.operating if k != "pressure_pa"]
    assert len(set(unstamped)) > 100 and unstamped[0] == -math.inf  # by arrival; before any base: -inf
    assert feeder.received == {"base": 750, "sprung": 750, "cam": 300} and feeder.bad_messages == 0
