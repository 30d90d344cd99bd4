"""The pressure loop and its transducer-independent safety, closed around the plant ODE (pure, no ROS).

Each scenario runs the physical plant (model/plant.py: tanks, chambers, ISO 6358 valve, thermal relaxation)
at the pressure board's 100 Hz with the transducer model (model/sensors.py) between plant and loop, and
injects the failures of the fault campaign (issue 14): the transducer reads 0, freezes, or goes silent; the
valve sticks. The true tank pressure is the plant state, never the reading.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from airdamper_rig.control.pressure_loop import LoopState, PressureControllerConfig, PressureLoop
from airdamper_rig.control.pressure_safety import SafetyLimits, TankPressureBounds, ValveModel
from airdamper_rig.model.damper import pressure_for_zeta_a
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.plant import PT1, PT2, Plant, PlantConfig, PlantInputs
from airdamper_rig.model.pneumatics import DM3_PER_S_BAR_IN_SI
from airdamper_rig.model.sensors import PressureSensorConfig, PressureTransducer

GEOM = RigGeometry()
PERIOD_S = 0.01  # pressure board at 100 Hz
TIMEOUT_S = 0.5  # pressure_timeout_s
MAX_PA = 6.0e5
LIMITS = SafetyLimits(pressure_max_pa=MAX_PA)
CONFIG = replace(PressureControllerConfig.for_rig(GEOM), limits=LIMITS)  # the defaults (config/rig.yaml)
ALLOWED_PA = 1.02 * MAX_PA  # the goal: never above pressure_max_pa + 2 %
BOARD_WATCHDOG_S = 1.04  # firmware/common/main.c: 1 s, checked at every 32.8 ms timer wrap


@dataclass
class Rig:
    """Plant + transducer + loop, stepped at the board rate; records the truth and the loop's state."""

    setpoint_pa: float
    p0_pa: float = 2.0e5
    conductance_scale: float = 1.0  # the real valve vs the loop's nominal model
    cam_hz: float = 0.0
    seed: int = 0
    valve_stuck: bool = False
    silent: bool = False
    report_applied: bool = False  # the board reports the opening it applied (as the real board does)
    host_died_s: float = math.inf  # the loop runs no more from here; the board's watchdog then closes
    reading_lag_s: float = 0.0  # the loop handles each reading this long after its stamp (a lagging host)
    limits: SafetyLimits = LIMITS
    t_s: float = 0.0
    truth: list[float] = field(default_factory=list)
    states: list[LoopState] = field(default_factory=list)

    def __post_init__(self) -> None:
        c = self.conductance_scale * 0.1 * DM3_PER_S_BAR_IN_SI
        config = PlantConfig(geometry=GEOM, fill_conductance_m3_per_s_pa=c, vent_conductance_m3_per_s_pa=c)
        self.plant = Plant(config, self.p0_pa)
        self.plant.set_cam_speed(2 * math.pi * self.cam_hz)
        self.sensor = PressureTransducer(PressureSensorConfig(), np.random.default_rng(self.seed))
        self.loop = PressureLoop(replace(CONFIG, limits=self.limits), self.setpoint_pa)
        self.applied = 0.0
        self._silent_since: float | None = None
        self._in_transit: deque[tuple[float, float, float | None]] = deque()  # (stamp, reading, applied)
        self._commanded_s = 0.0  # when the board last got a command

    def run(self, duration_s: float) -> Rig:
        for _ in range(round(duration_s / PERIOD_S)):
            self.step()
        return self

    def step(self) -> None:
        inputs = PlantInputs(cam_speed_command_rad_s=2 * math.pi * self.cam_hz, valve_command=self.applied)
        self.t_s += PERIOD_S
        (row,) = self.plant.advance(self.t_s, inputs, [self.t_s])
        self.truth.append(0.5 * (row[PT1] + row[PT2]))
        if self.t_s - self._commanded_s >= BOARD_WATCHDOG_S:  # the board keeps an opening this long
            self.applied = 0.0
        if self.t_s >= self.host_died_s:
            self.states.append(self.loop.state)
            return
        reading = self.sensor.measure(row[PT1])
        if self.silent or reading is None:
            self._silent_since = self.t_s if self._silent_since is None else self._silent_since
            if self.loop.on_silence(self.t_s - self._silent_since, TIMEOUT_S) is not None:
                self._apply(0.0)
        else:
            self._silent_since = None
            self._in_transit.append((self.t_s, reading, self.applied if self.report_applied else None))
        while self._in_transit and self._in_transit[0][0] <= self.t_s - self.reading_lag_s + 1e-9:
            stamp_s, reading, applied = self._in_transit.popleft()
            step = self.loop.on_reading(stamp_s, reading, applied=applied, lag_s=self.t_s - stamp_s)
            self._apply(step.valve_command)
        self.states.append(self.loop.state)

    def _apply(self, command: float) -> None:
        self._commanded_s = self.t_s
        if not self.valve_stuck:
            self.applied = command

    def seconds_until(self, state: LoopState, after_s: float) -> float:
        start = round(after_s / PERIOD_S)
        for i, s in enumerate(self.states[start:]):
            if s is state:
                return i * PERIOD_S
        return math.inf

    @property
    def peak_pa(self) -> float:
        return max(self.truth)


TARGET_PA = float(pressure_for_zeta_a(GEOM, 0.30))  # the campaign's 2.41 bar


def settled_rig(setpoint_pa: float = TARGET_PA, **kwargs) -> Rig:
    rig = Rig(setpoint_pa, **kwargs).run(25.0)
    assert rig.loop.state is LoopState.CONTROL, rig.loop.fault_reason
    assert abs(rig.truth[-1] - setpoint_pa) < 0.01 * setpoint_pa
    return rig


# ---- healthy operation: no false fault -----------------------------------------------------------------
@pytest.mark.parametrize("conductance_scale", [0.5, 1.0, 2.0])
@pytest.mark.parametrize(("setpoint_pa", "duration_s"), [(1.2e5, 75.0), (TARGET_PA, 40.0), (5.9e5, 40.0)])
def test_healthy_rig_reaches_setpoint_without_a_fault(
    conductance_scale: float, setpoint_pa: float, duration_s: float
) -> None:
    """(the vent to 1.2 bar is slow: little pressure difference left across the valve)"""
    rig = Rig(setpoint_pa, conductance_scale=conductance_scale).run(duration_s)
    assert rig.loop.faults == 0, rig.loop.fault_reason
    assert rig.loop.state is LoopState.CONTROL
    assert abs(np.mean(rig.truth[-300:]) - setpoint_pa) < 0.01 * setpoint_pa
    assert rig.peak_pa <= ALLOWED_PA


def test_ripple_noise_and_thermal_droop_raise_no_fault_over_minutes() -> None:
    rig = Rig(5.0e5, p0_pa=1.5e5, cam_hz=2.5, seed=3).run(180.0)  # big fill, then its thermal droop
    assert rig.loop.faults == 0, rig.loop.fault_reason
    rig.loop.set_setpoint(1.5e5)  # and a long vent
    rig.run(90.0)
    assert rig.loop.faults == 0, rig.loop.fault_reason
    assert abs(rig.truth[-1] - 1.5e5) < 0.02 * 1.5e5


def test_setpoint_at_the_limit_settles_just_below_it() -> None:
    rig = Rig(MAX_PA).run(60.0)
    assert rig.loop.faults == 0
    assert MAX_PA - 2 * LIMITS.tolerance_pa < rig.truth[-1] <= MAX_PA
    assert rig.peak_pa <= ALLOWED_PA


# ---- transducer failures: the true tank stays below the limit, ERROR (fault/hold) within 3 s -------------
def test_transducer_reading_zero_closes_the_valve_at_once() -> None:
    rig = settled_rig()
    t_fail = rig.t_s
    rig.sensor.set_failure("zero")
    rig.run(10.0)
    assert rig.seconds_until(LoopState.FAULT, t_fail) <= PERIOD_S
    assert "below the plausible minimum" in rig.loop.fault_reason
    assert rig.applied == 0.0
    assert max(rig.truth[round(t_fail / PERIOD_S) :]) < 1.01 * TARGET_PA  # nothing was filled


@pytest.mark.parametrize("failure", ["zero", "stuck", "silent"])
@pytest.mark.parametrize("fill_fraction", [0.1, 0.5, 0.9])
def test_failure_during_a_full_fill_to_the_limit_never_over_pressurises(
    failure: str, fill_fraction: float
) -> None:
    """The worst case: the loop is filling at full valve towards a setpoint at the limit."""
    rig = Rig(MAX_PA, p0_pa=1.2e5, conductance_scale=2.0)  # the fastest valve the model allows
    while rig.truth[-1:] == [] or rig.truth[-1] < 1.2e5 + fill_fraction * (MAX_PA - 1.2e5):
        rig.step()
    t_fail = rig.t_s
    if failure == "silent":
        rig.silent = True
    else:
        rig.sensor.set_failure(failure)
    rig.run(10.0)
    assert rig.peak_pa <= ALLOWED_PA, (rig.peak_pa, rig.loop.fault_reason)
    error_state = LoopState.HOLD if failure == "silent" else LoopState.FAULT
    assert rig.seconds_until(error_state, t_fail) <= 3.0
    assert rig.applied <= 0.0


@pytest.mark.parametrize("conductance_scale", [1.0, 2.0])
@pytest.mark.parametrize(
    ("setpoint_pa", "p0_pa", "limit_pa"),
    [
        (MAX_PA, 4.0e5, MAX_PA),
        (0.98 * MAX_PA, 2.0e5, MAX_PA),
        (5.0e5, 3.5e5, MAX_PA),
        (3.47e5, 2.98e5, 4.0e5),  # test_firmware_safety_sim's fill: it peaked at 4.31 bar on the firmware
    ],
)
def test_a_host_that_dies_at_any_moment_of_a_fill_leaves_the_tank_below_the_limit(
    conductance_scale: float, setpoint_pa: float, p0_pa: float, limit_pa: float
) -> None:
    """The board keeps the last opening for its watchdog after the host dies: each fill is planned at an
    opening the headroom survives for that long (issue 27 x 28), wherever in the fill the host dies. (Before,
    a full-opening fill left the tank at up to 675 kPa with a 600 kPa limit, 425 kPa with a 400 kPa one.)"""
    limits = replace(LIMITS, pressure_max_pa=limit_pa)
    fill = Rig(setpoint_pa, p0_pa=p0_pa, conductance_scale=conductance_scale, limits=limits).run(30.0)
    # the fill still lands (at the limit: a sensor tolerance below it, where the observer stops filling)
    assert abs(fill.truth[-1] - setpoint_pa) <= LIMITS.tolerance_pa
    reached = next(i for i, p in enumerate(fill.truth) if p > setpoint_pa - LIMITS.tolerance_pa)
    peaks = []
    for died_s in np.linspace(0.2, reached * PERIOD_S + 1.0, 12):
        rig = Rig(
            setpoint_pa, p0_pa=p0_pa, conductance_scale=conductance_scale, limits=limits, host_died_s=died_s
        )
        rig.run(died_s + BOARD_WATCHDOG_S + 1.0)
        peaks.append(rig.peak_pa)
    assert max(peaks) <= limit_pa, [round(p) for p in peaks]


def test_frozen_reading_at_steady_state_is_a_fault_within_3_s() -> None:
    rig = settled_rig()
    t_fail = rig.t_s
    rig.sensor.set_failure("stuck")
    rig.run(5.0)
    assert rig.seconds_until(LoopState.FAULT, t_fail) <= 3.0
    assert "frozen" in rig.loop.fault_reason
    assert rig.applied == 0.0


def test_readings_that_stop_and_return_at_the_same_count_are_not_a_frozen_transducer() -> None:
    """A 3 s gap (a loaded graph's start-up) whose last and first readings round to the same ADC count:
    nothing says the transducer froze (this once latched a false fault and no sweep could fill)."""
    rig = settled_rig()
    t, p = rig.t_s, rig.loop.last_reading_pa
    assert rig.loop.on_silence(3.0, TIMEOUT_S) == 0.0
    for k in range(5):  # the same count again, then more of it: still less than frozen_s of readings
        rig.loop.on_reading(t + 3.0 + k * PERIOD_S, p)
    assert rig.loop.faults == 0, rig.loop.fault_reason
    for k in range(5, 400):  # ... but a count that stays for 4 s of readings coming is frozen
        rig.loop.on_reading(t + 3.0 + k * PERIOD_S, p)
    assert "frozen" in rig.loop.fault_reason


def test_frozen_reading_then_a_higher_setpoint_is_caught_by_the_observer() -> None:
    # the frozen-value check off: the observer alone must catch it
    rig = settled_rig(limits=SafetyLimits(pressure_max_pa=MAX_PA, frozen_s=0.0, frozen_change_pa=0.0))
    rig.sensor.set_failure("stuck")
    t_fail = rig.t_s
    rig.loop.set_setpoint(5.0e5)
    rig.run(10.0)
    assert rig.seconds_until(LoopState.FAULT, t_fail) <= 3.0
    assert "valve stuck" in rig.loop.fault_reason
    assert rig.peak_pa < TARGET_PA + 1.0e5


def test_valve_stuck_closed_is_a_fault_when_the_pressure_does_not_follow() -> None:
    rig = settled_rig()
    rig.valve_stuck = True
    rig.applied = 0.0
    t_fail = rig.t_s
    rig.loop.set_setpoint(3.2e5)
    rig.run(10.0)
    assert rig.seconds_until(LoopState.FAULT, t_fail) <= 3.0
    assert "below the" in rig.loop.fault_reason


def test_valve_stuck_open_is_a_fault_when_the_pressure_rises_against_the_command() -> None:
    rig = Rig(TARGET_PA, p0_pa=1.2e5)
    while rig.truth[-1:] == [] or rig.truth[-1] < 0.9 * TARGET_PA:
        rig.step()
    rig.valve_stuck = True  # stuck at the fill opening it has now
    t_fail = rig.t_s
    rig.run(10.0)
    assert rig.seconds_until(LoopState.FAULT, t_fail) <= 3.0
    assert "above the" in rig.loop.fault_reason


def test_fill_budget_catches_a_transducer_that_reads_low() -> None:
    limits = SafetyLimits(pressure_max_pa=MAX_PA, max_fill_valve_s=3.0)
    rig = Rig(5.5e5, p0_pa=3.0e5, conductance_scale=0.5, limits=limits)
    rig.sensor.config = PressureSensorConfig(
        offset_pa=-1.5e5
    )  # reads 1.5 bar low: the setpoint is beyond supply
    rig.run(30.0)
    assert rig.loop.state is LoopState.FAULT
    assert "valve-seconds" in rig.loop.fault_reason


# ---- latching and reset ----------------------------------------------------------------------------------
def test_fault_is_latched_until_reset_and_reset_needs_a_plausible_reading() -> None:
    rig = settled_rig()
    rig.sensor.set_failure("zero")
    rig.run(1.0)
    assert rig.loop.state is LoopState.FAULT
    assert "below the plausible minimum" in rig.loop.reset_fault()
    rig.sensor.set_failure("")
    rig.run(2.0)
    assert rig.loop.state is LoopState.FAULT  # healthy readings alone do not clear it
    assert rig.loop.reset_fault() == ""
    rig.run(10.0)
    assert rig.loop.state is LoopState.CONTROL
    assert abs(rig.truth[-1] - TARGET_PA) < 0.01 * TARGET_PA


def test_silence_holds_and_control_resumes_when_readings_return() -> None:
    rig = settled_rig()
    rig.silent = True
    rig.run(3.0)
    assert rig.loop.state is LoopState.HOLD and rig.applied == 0.0
    rig.silent = False
    rig.run(5.0)
    assert rig.loop.state is LoopState.CONTROL
    assert rig.loop.faults == 0


@pytest.mark.parametrize("setpoint_pa", [2.0e5, 1.5e5, 4.0e5])
def test_a_step_interrupted_by_holds_resumes_and_settles_at_its_setpoint(setpoint_pa: float) -> None:
    """A loaded host: the watchdog closes the valve for a while every 1.5 s of a step (0.6 s without a
    reading, 0.1 s past the timeout). Each hold resumes what the loop was doing: the step reaches its
    setpoint and is reported (with its holds in its time), the loop delay measured from the board's applied
    valve stays the board's, and nothing faults."""
    rig = Rig(TARGET_PA, report_applied=True).run(20.0)
    rig.loop.take_settled_steps()
    rig.loop.set_setpoint(setpoint_pa)
    holds = 0
    for _ in range(12):
        rig.silent = True
        rig.run(0.6)
        holds += rig.loop.state is LoopState.HOLD
        rig.silent = False
        rig.run(0.9)
    rig.run(40.0)
    assert holds == 12 and rig.loop.faults == 0, rig.loop.fault_reason
    assert rig.loop.state is LoopState.CONTROL
    assert abs(np.mean(rig.truth[-300:]) - setpoint_pa) < 0.005 * setpoint_pa
    (step,) = rig.loop.take_settled_steps()
    assert step.to_pa == setpoint_pa and step.limit_s <= step.settled_s < 30.0
    assert rig.loop.delay.seconds < 0.05  # the board applies a command at the next period here


@pytest.mark.parametrize("conductance_scale", [0.5, 2.0])
@pytest.mark.parametrize("lag_s", [0.6, 1.0])
def test_a_host_lagging_its_board_still_reaches_the_setpoint_without_overshoot(
    conductance_scale: float, lag_s: float
) -> None:
    """Each reading handled ``lag_s`` after its stamp, longer than the watchdog's timeout (a loaded host; in
    CI a graph at 3x real time): the loop plans with that delay, so it neither refuses to fill (it once did,
    and stayed at 2 bar for good) nor overfills on readings the tank is already ahead of."""
    setpoint_pa = 3.47e5
    rig = Rig(setpoint_pa, reading_lag_s=lag_s, conductance_scale=conductance_scale, report_applied=True)
    rig.run(30.0)
    assert rig.loop.faults == 0, rig.loop.fault_reason
    assert rig.peak_pa < 1.005 * setpoint_pa
    assert abs(np.mean(rig.truth[-100:]) - setpoint_pa) < 0.005 * setpoint_pa
    assert rig.loop.planning_delay_s() >= lag_s


def test_readings_seconds_late_never_overfill_and_above_the_limit_still_vent() -> None:
    """A fast valve and readings 3 s late: the loop lands slowly, never 2 % past the setpoint (a loop blind
    to its lag filled a loaded graph to 6 bar on such readings); a reading above the limit still vents."""
    setpoint_pa = 3.47e5
    rig = Rig(setpoint_pa, reading_lag_s=3.0, conductance_scale=2.0, report_applied=True).run(40.0)
    assert rig.peak_pa < 1.02 * setpoint_pa
    assert abs(np.mean(rig.truth[-100:]) - setpoint_pa) < 0.01 * setpoint_pa
    over = rig.loop.on_reading(rig.t_s, 1.001 * MAX_PA, lag_s=3.0)
    assert over.valve_command == -1.0  # vented (a jump the observer cannot explain is a fault: it vents too)


def test_inactive_loop_commands_nothing_and_the_observer_knows_the_valve_is_closed() -> None:
    loop = PressureLoop(CONFIG, TARGET_PA)
    for k in range(200):
        assert loop.on_reading(k * PERIOD_S, 2.0e5 + 50.0 * (-1) ** k, actuate=False).valve_command == 0.0
    assert loop.faults == 0
    assert loop.bounds.low_pa < 2.0e5 < loop.bounds.high_pa


# ---- damper detached (paper case (i)) -------------------------------------------------------------------
def test_detached_damper_never_opens_the_valve_whatever_the_setpoint_and_reattaching_resumes() -> None:
    rig = Rig(5.0e5, p0_pa=2.0e5, cam_hz=2.4, seed=4)  # far below the setpoint: attached, it would fill
    rig.loop.set_damper_attached(False)
    rig.run(20.0)
    assert rig.applied == 0.0 and rig.loop.state is LoopState.DETACHED
    assert rig.loop.faults == 0, rig.loop.fault_reason
    assert abs(rig.truth[-1] - 2.0e5) < 0.01 * 2.0e5  # nothing filled
    rig.loop.set_damper_attached(True)
    rig.run(40.0)
    assert rig.loop.state is LoopState.CONTROL and rig.loop.faults == 0
    assert abs(rig.truth[-1] - 5.0e5) < 0.02 * 5.0e5


def test_a_loop_configured_detached_keeps_the_valve_closed_from_the_first_frame_and_tracks_no_step() -> None:
    """damper_attached false from the start (the node's parameter override, `sweep --no-damper --sim`)."""
    rig = Rig(5.0e5, p0_pa=2.0e5, seed=7)
    rig.loop = PressureLoop(replace(CONFIG, damper_attached=False), rig.setpoint_pa)
    commands = []
    for _ in range(round(5.0 / PERIOD_S)):
        rig.step()
        commands.append(rig.applied)
    rig.loop.set_setpoint(4.0e5)  # a new target while detached: still nothing to do
    for _ in range(round(5.0 / PERIOD_S)):
        rig.step()
        commands.append(rig.applied)
    assert set(commands) == {0.0} and set(rig.states[1:]) == {LoopState.DETACHED}
    assert rig.loop.steps.current is None and rig.loop.take_settled_steps() == []


def test_detached_damper_above_the_limit_still_vents() -> None:
    rig = Rig(2.0e5, p0_pa=1.05 * MAX_PA)
    rig.loop.set_damper_attached(False)
    rig.run(2.0)
    assert rig.loop.over_pressure_events >= 1 and min(rig.truth) < MAX_PA


# ---- the observer alone --------------------------------------------------------------------------------
def test_observer_bounds_contain_the_plant_for_any_valve_within_the_model_range() -> None:
    for scale in (0.5, 1.0, 2.0):
        rig = Rig(MAX_PA, p0_pa=1.2e5, conductance_scale=scale)
        bounds = TankPressureBounds(ValveModel.for_rig(GEOM), LIMITS)
        bounds.seed(1.2e5)
        for command in [1.0] * 300 + [0.0] * 300 + [-1.0] * 300 + [0.4] * 300:
            rig.applied = command
            bounds.predict(PERIOD_S, (command,))
            rig.t_s += PERIOD_S
            (row,) = rig.plant.advance(rig.t_s, PlantInputs(valve_command=command), [rig.t_s])
            assert bounds.low_pa <= row[PT1] <= bounds.high_pa, (scale, command, rig.t_s)


def test_bad_limits_are_refused_with_the_name() -> None:
    with pytest.raises(ValueError, match="conductance scales"):
        SafetyLimits(pressure_max_pa=MAX_PA, conductance_low_scale=0.0)
    with pytest.raises(ValueError, match="frozen_s"):
        SafetyLimits(pressure_max_pa=MAX_PA, frozen_s=math.nan)
    with pytest.raises(ValueError, match="plausible_min_pa"):
        SafetyLimits(pressure_max_pa=MAX_PA, plausible_min_pa=7e5)
