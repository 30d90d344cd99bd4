"""The damper pressure loop without ROS: valve-limited transfers to the setpoint and a PID that holds it
(:mod:`.pressure_steps`), the tank gas temperature observer (:mod:`.gas_temperature`), and around them the
safety rules that decide what the valve may do (pure; time from the sample stamps, SI units).

States (``LoopState``):
- ``waiting``: no trusted reading yet (valve closed).
- ``control``: transfer or hold (``ValveDrive.mode``); filling stops while the safety observer's upper bound
  is at the limit.
- ``detached``: the damper is unhooked from the sprung mass (``damper_attached`` False, the paper's case (i)):
  nothing to control, the valve stays closed and no step is tracked; the observers and the fault checks go
  on, and a reading above ``pressure_max_pa`` still vents (``over_pressure``).
- ``over_pressure``: a trusted reading above ``pressure_max_pa``: vent fully.
- ``hold``: no reading for the timeout: valve closed until readings return.
- ``fault``: latched. The transducer reads below the plausible minimum, is frozen, or reads what the valve
  and tank cannot explain (sensor failed, valve stuck, supply lost), or the fill budget ran out. The valve
  is closed (vented while any reading is above the limit: venting can never over-pressurise) until
  :meth:`PressureLoop.reset_fault`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum

from airdamper_rig.control.filters import LowPassFilter
from airdamper_rig.control.gas_temperature import THERMAL_PARAMETERS, GasTemperatureObserver, ThermalConfig
from airdamper_rig.control.pid import Pid, PidGains
from airdamper_rig.control.pressure_safety import (
    SAFETY_PARAMETERS,
    VALVE_PARAMETERS,
    FrozenReading,
    SafetyLimits,
    TankPressureBounds,
    ValveModel,
)
from airdamper_rig.control.pressure_steps import (
    MODEL_REL_STD,
    STEP_BAND,
    LoopDelay,
    PlantState,
    PressureEstimate,
    StepRecord,
    StepTracker,
    ValveDrive,
)
from airdamper_rig.control.valve_transfer import (
    ConductanceScale,
    full_opening_transfer,
    plant_gain_pa_s,
    pressure_rate_pa_s,
)
from airdamper_rig.model.damper import PressureTarget, plan_pressure_target
from airdamper_rig.model.geometry import RigGeometry, check_positive
from airdamper_rig.parameters import ParameterSpec, ParameterTable, ParameterValue

MAX_GAP_S = 1.0  # a gap in the sample stamps longer than this restarts the filter and the PID history
LEARN_OPENING = 0.1  # the valve teaches its conductance while open at least this far
SETPOINT_BAND = 0.02  # within this fraction of the setpoint the fill budget refills
SURVIVAL_STDS = 3.0  # the survivable fill takes the pressure and the fill conductance this many stds high


@dataclass(frozen=True, kw_only=True)
class PressureControllerConfig:
    """What the pressure_controller node runs (SI): the damping target and its pressure window, the loop's
    tuning, the board rate, the valve model (its volumes from the rig geometry) and the safety limits."""

    valve: ValveModel
    pressure_min_pa: float = 101325.0
    target_zeta_a: float = 0.33
    damper_attached: bool = True
    gains: PidGains = field(default_factory=lambda: PidGains(kp=3.5e-6, ki=4.4e-7, kd=0.0))
    filter_cutoff_hz: float = 0.3
    landing_time_s: float = 0.02
    estimate_time_s: float = 0.3
    thermal: ThermalConfig = field(default_factory=ThermalConfig)
    pressure_timeout_s: float = 0.5
    sample_rate_hz: float = 100.0
    limits: SafetyLimits = field(default_factory=SafetyLimits)

    def __post_init__(self) -> None:
        for name in (
            "filter_cutoff_hz",
            "pressure_timeout_s",
            "sample_rate_hz",
            "landing_time_s",
            "estimate_time_s",
        ):
            check_positive(name, getattr(self, name))
        if not isinstance(self.damper_attached, bool):
            raise ValueError(f"damper_attached must be true or false, got {self.damper_attached!r}")

    @classmethod
    def for_rig(cls, geometry: RigGeometry) -> PressureControllerConfig:
        """The defaults, with the valve model of this rig's tanks and chambers."""
        return cls(valve=ValveModel.for_rig(geometry))

    def plan(self, geometry: RigGeometry) -> PressureTarget:
        """``target_zeta_a`` inverted to a pressure setpoint, checked against the pressure window."""
        return plan_pressure_target(
            geometry, self.target_zeta_a, self.pressure_min_pa, self.limits.pressure_max_pa
        )


def target_refusal(geometry: RigGeometry, values: Mapping[str, ParameterValue]) -> str:
    """Why the ``target_zeta_a`` among PRESSURE_CONTROLLER_PARAMETERS ``values`` is refused (it needs a
    pressure outside [pressure_min_pa, pressure_max_pa], or is not a positive number), or ''."""
    target, low, high = (
        value if isinstance(value, float | int) else math.nan
        for value in (values[n] for n in ("target_zeta_a", "pressure_min_pa", "pressure_max_pa"))
    )
    return plan_pressure_target(geometry, target, low, high).reason


PRESSURE_CONTROLLER_PARAMETERS = (
    ParameterTable(
        [
            ParameterSpec(
                "pressure_min_pa", "lowest pressure the rig may be set to [Pa abs]", 0.0, 2e6, read_only=True
            )
        ]
    )
    + SAFETY_PARAMETERS.select("pressure_max_pa").nested("limits")
    + ParameterTable(
        [
            ParameterSpec(
                "target_zeta_a",
                "commanded air damping ratio zeta_a [-]; refused (with the pressure it needs and the "
                "reachable interval) unless its pressure lies in [pressure_min_pa, pressure_max_pa]",
            ),
            ParameterSpec(
                "damper_attached",
                "the damper is hooked to the sprung mass; false (the rig without it, paper case (i)): no "
                "pressure control, the valve stays closed (it vents only above pressure_max_pa)",
            ),
            ParameterSpec(
                "kp",
                "holding PID: proportional gain [1/Pa] at the reference plant gain (filling at 2 bar abs); "
                "scaled by the plant gain at the pressure and direction",
                0.0,
                1.0,
                fields=("gains.kp",),
            ),
            ParameterSpec(
                "ki", "holding PID: integral gain [1/(Pa s)], scaled as kp", 0.0, 1.0, fields=("gains.ki",)
            ),
            ParameterSpec(
                "kd",
                "holding PID: derivative gain on the filtered pressure [s/Pa], scaled as kp",
                0.0,
                1.0,
                fields=("gains.kd",),
            ),
            ParameterSpec(
                "filter_cutoff_hz",
                "cutoff of the 2nd-order low-pass on the measured pressure before the holding PID [Hz] (well "
                "below the excitation)",
                0.01,
                10.0,
            ),
            ParameterSpec(
                "landing_time_s",
                "time constant of a transfer's landing on the setpoint [s] (at least 2x the loop delay)",
                0.005,
                10.0,
            ),
            ParameterSpec(
                "estimate_time_s",
                "time constant of the pressure estimate the transfer lands on, with the valve still [s] (a "
                "transfer's own uncertainty makes it faster)",
                0.001,
                10.0,
            ),
            ParameterSpec(
                "pressure_timeout_s",
                "no pressure frame for this long [s] -> valve closed, hold",
                0.05,
                60.0,
                read_only=True,
            ),
            ParameterSpec("sample_rate_hz", "pressure board sample rate [Hz]", 1.0, 1000.0, read_only=True),
        ]
    )
    + VALVE_PARAMETERS.nested("valve")
    + SAFETY_PARAMETERS.without("pressure_max_pa").nested("limits")
    + THERMAL_PARAMETERS.mapped(name=lambda n: f"thermal_{n}", fields=lambda path: (f"thermal.{path}",))
)
"""pressure_controller's parameters of :class:`PressureControllerConfig`; ``target_zeta_a``, the gains, the
filter cutoff, the landing and estimate time constants are dynamic; a target is refused by
:func:`target_refusal`."""


class LoopState(Enum):
    WAITING = "waiting"
    CONTROL = "control"
    DETACHED = "detached"
    OVER_PRESSURE = "over_pressure"
    HOLD = "hold"
    FAULT = "fault"


@dataclass(frozen=True)
class LoopStep:
    """What one reading produced: the valve command to apply and the filtered pressure [Pa abs]."""

    valve_command: float
    filtered_pa: float


class PressureLoop:
    """See the module docstring. Feed :meth:`on_reading` per transducer sample, :meth:`on_silence` from a
    steady-clock watchdog; apply the returned valve command."""

    def __init__(self, config: PressureControllerConfig, setpoint_pa: float) -> None:
        self.config = config
        self.valve = config.valve
        self.limits = limits = config.limits
        self.filter = LowPassFilter(config.filter_cutoff_hz)
        self.estimate = PressureEstimate(config.estimate_time_s)
        self.drive = ValveDrive(config.gains, config.landing_time_s, config.valve)
        self.bounds = TankPressureBounds(config.valve, limits)
        self.gas = GasTemperatureObserver(config.valve, config.thermal, limits.conductance_high_scale)
        self.conductance = ConductanceScale(limits.conductance_low_scale, limits.conductance_high_scale)
        self.delay = LoopDelay(2.0 / config.sample_rate_hz)
        self.steps = StepTracker()
        self.setpoint_pa = setpoint_pa
        self.damper_attached = config.damper_attached  # False: no control, valve closed
        self.state = LoopState.WAITING
        self.valve_command = 0.0
        self.fault_reason = ""
        self.faults = 0
        self.over_pressure_events = 0
        self.last_reading_pa = math.nan
        self.lag_s = 0.0  # how long after its stamp the latest reading was handled [s]
        self._frozen = FrozenReading(limits.frozen_s, limits.frozen_change_pa, MAX_GAP_S)
        self._moved_pa = 0.0  # how far the pressure certainly moved since the previous reading
        self._last_stamp_s: float | None = None
        self._held_command: float | None = None  # the command before a hold (the valve may have kept it)
        self._hold_stamp_s = math.nan  # when the hold closed the valve [s of sample time]
        self._interval_had_hold = False  # the valve changed mid-interval: it teaches no conductance
        self._state_before_hold = LoopState.WAITING
        self._fill_valve_s = 0.0
        self._settled: list[StepRecord] = []

    @property
    def pid(self) -> Pid:
        """The holding PID (in pressure-rate units: its output is the dp/dt asked for [Pa/s])."""
        return self.drive.pid

    # ---- inputs -----------------------------------------------------------------------------------------
    def retune(self, config: PressureControllerConfig) -> None:
        """The dynamic settings while running: PID gains (bumpless), filter cutoff, landing and estimate
        time constants."""
        self.drive.retune(config.gains)
        self.drive.landing_time_s = config.landing_time_s
        self.filter.cutoff_hz = config.filter_cutoff_hz
        self.estimate.rest_time_s = config.estimate_time_s

    def set_damper_attached(self, attached: bool) -> None:
        """Detached: the valve stays closed from the next reading on (over-pressure still vents) and a step
        in progress is dropped; attached again: a transfer to the setpoint starts."""
        self.damper_attached = bool(attached)
        if not attached:
            self.steps.abandon()

    def set_setpoint(self, setpoint_pa: float) -> None:
        """A new setpoint: a transfer starts, and a step record that says when it settled."""
        moved = abs(setpoint_pa - self.setpoint_pa) > 0.5 * STEP_BAND * setpoint_pa
        self.setpoint_pa = setpoint_pa
        self._fill_valve_s = 0.0
        if not moved:
            return
        self.drive.start_transfer()
        self.steps.abandon()
        start = self.estimate.value
        if self.state is LoopState.CONTROL and math.isfinite(start) and self._last_stamp_s is not None:
            self.steps.start(StepRecord(start, setpoint_pa, self._last_stamp_s, self.step_limit_s(start)))

    def step_limit_s(self, from_pa: float) -> float:
        """The valve-limited time [s] from ``from_pa`` to the setpoint: full opening at the learned
        conductance, from the gas temperature now, with the heat exchange as identified."""
        direction = 1.0 if self.setpoint_pa > from_pa else -1.0
        return full_opening_transfer(
            self.valve,
            from_pa,
            self.setpoint_pa,
            scale=self.conductance.scale(direction),
            gas_k=self.gas.temperature_k(from_pa),
            relaxation_per_s=self.gas.relaxation.rate_per_s,
        ).time_s

    def take_settled_steps(self) -> list[StepRecord]:
        """The steps that settled since the last call (to report them)."""
        settled, self._settled = self._settled, []
        return settled

    def on_reading(
        self,
        stamp_s: float,
        reading_pa: float,
        actuate: bool = True,
        applied: float | None = None,
        lag_s: float = 0.0,
    ) -> LoopStep:
        """One transducer reading at ``stamp_s`` [s]; ``actuate`` False while the node may not drive the
        valve (the command is then 0 and the observer knows it). ``applied``: the opening the board reports
        applying (None if it does not), the valve's state since the previous reading. ``lag_s``: how long
        after its stamp the reading is handled [s of sample time] (a host lagging its board): the command
        decided on it acts that much later, so the loop plans with at least that delay
        (:meth:`planning_delay_s`): the landing slows to it, and the fill a host death must survive
        shrinks."""
        self.lag_s = lag_s if lag_s > 0.0 and math.isfinite(lag_s) else 0.0
        if self.state is LoopState.HOLD:
            self.state = self._state_before_hold
        opening = self._opening_since_last(stamp_s, applied)
        elapsed, dt = self._advance_time(stamp_s, applied)
        self.last_reading_pa = reading_pa
        filtered = self.filter.update(reading_pa, dt)
        if self.state is not LoopState.FAULT:
            self._check(stamp_s, reading_pa, dt)
            self._observe(stamp_s, reading_pa, elapsed, opening, applied)
        self.valve_command = self._decide(reading_pa, filtered, dt) if actuate else 0.0
        self.delay.sent(stamp_s, self.valve_command)
        return LoopStep(self.valve_command, filtered)

    def planning_delay_s(self) -> float:
        """The delay [s] from a reading to its command acting, as the loop plans with it: the one measured
        from the board's reports (:class:`LoopDelay`), or, if longer, this reading's lag plus a period (the
        board applies a command at its next sample; a lag of seconds is beyond what LoopDelay measures)."""
        return max(self.delay.seconds, self.lag_s + 1.0 / self.config.sample_rate_hz)

    def on_silence(self, silent_s: float, timeout_s: float) -> float | None:
        """Watchdog: no reading for ``silent_s`` [s of the time the tank moves in: steady on hardware, plant
        time on sim time]; returns 0 (close) when a hold starts. The hold keeps what the loop was doing: the
        next reading resumes it (the transfer, or the holding PID with its integral; a gap of more than
        ``MAX_GAP_S`` starts a new transfer), towards the same setpoint, and the step in progress goes on
        (its settle time includes the hold). The closing command is recorded, untimed: the board's report
        of it comes only when the readings return, and an older closed command must not be timed by it."""
        if silent_s <= timeout_s or self.state is LoopState.HOLD:
            return None
        self._held_command = self.valve_command
        self._state_before_hold = self.state
        self.state = LoopState.HOLD
        self.valve_command = 0.0
        if self._last_stamp_s is not None:
            self._hold_stamp_s = self._last_stamp_s + silent_s
            self.delay.sent(self._hold_stamp_s, 0.0, timed=False)
        return 0.0

    def reset_fault(self) -> str:
        """Clear a latched fault; '' on success, else why not. The next reading seeds the observers again
        (the gas assumed at the wall temperature)."""
        if self.state is not LoopState.FAULT and not self.fault_reason:
            return "no fault to reset"
        if not self.last_reading_pa >= self.limits.plausible_min_pa:
            return f"the transducer still reads {self.last_reading_pa:.6g} Pa, below the plausible minimum"
        self.fault_reason = ""
        self.state = LoopState.WAITING
        self.bounds.clear()
        self.gas.clear()
        self._frozen.reset()
        self._fill_valve_s = 0.0
        self.drive.reset()
        return ""

    # ---- internals --------------------------------------------------------------------------------------
    def _opening_since_last(self, stamp_s: float, applied: float | None) -> float:
        """The valve's mean opening since the previous reading: as the board reports it, else as commanded.
        An interval the watchdog's hold cut in two had the command before the hold until the hold, then
        what the board reports (else closed): the time-weighted mean (the flow is linear in the opening)."""
        self._interval_had_hold = self._held_command is not None
        after = max(-1.0, min(1.0, applied)) if applied is not None and math.isfinite(applied) else None
        if self._held_command is None:
            return self.valve_command if after is None else after
        last = self._last_stamp_s
        if last is None or not stamp_s > last or not math.isfinite(self._hold_stamp_s):
            return 0.0 if after is None else after
        before = min(max((self._hold_stamp_s - last) / (stamp_s - last), 0.0), 1.0)
        return before * self._held_command + (1.0 - before) * (0.0 if after is None else after)

    def _advance_time(self, stamp_s: float, applied: float | None) -> tuple[float, float]:
        """(seconds since the previous reading, the same or 0 after a gap), growing the safety observer over
        the real interval."""
        last, self._last_stamp_s = self._last_stamp_s, stamp_s
        if last is None:
            return 0.0, 0.0
        elapsed = max(stamp_s - last, 0.0)
        self._moved_pa = self.bounds.predict(elapsed, self._commands_in_effect(last, applied))
        self._held_command = None
        if not elapsed <= MAX_GAP_S:
            self.filter.reset()
            self.estimate.reset(math.nan)
            self.drive.reset()
            return elapsed, 0.0
        return elapsed, elapsed

    def _commands_in_effect(self, last_s: float, applied: float | None) -> tuple[float, ...]:
        """Every opening the valve may have applied since the reading at ``last_s``: the command sent then,
        those sent within the loop delay before it (the board applies a command that late), what the board
        reports it applied (a host or simulator stall can hold an older command longer); closed too, after
        a hold. The safety observer grows its interval by all of them."""
        window = self.planning_delay_s() + 1.0 / self.config.sample_rate_hz
        commands = (*self.delay.recent_commands(last_s - window), self.valve_command)
        if applied is not None and math.isfinite(applied):
            commands = (*commands, max(-1.0, min(1.0, applied)))
        if self._held_command is not None:
            commands = (*commands, self._held_command, 0.0)
        return tuple(dict.fromkeys(commands))

    def _observe(
        self, stamp_s: float, reading_pa: float, elapsed_s: float, opening: float, applied: float | None
    ) -> None:
        """The fast estimate, the gas temperature, the valve's conductance and the loop delay, from a
        trusted reading after ``elapsed_s`` [s] with the valve at ``opening``."""
        if self.state is LoopState.FAULT or not self.bounds.seeded:
            return
        if applied is not None:
            self.delay.applied(stamp_s, applied)
        if not self.gas.seeded:
            self.gas.seed(reading_pa)
        before = self.estimate.value if math.isfinite(self.estimate.value) else reading_pa
        scale = self.conductance.scale(opening)
        middle = self._midpoint_pa(before, opening, scale, elapsed_s)
        gas_k = self.gas.temperature_k(middle)
        cooling = self.gas.cooling_rate_pa_s(middle)
        valve_rate = pressure_rate_pa_s(self.valve, middle, opening, scale, gas_k)
        model_std = MODEL_REL_STD + (self.conductance.std(opening) if opening != 0.0 else 0.0)
        fast = self.estimate.update(elapsed_s, reading_pa, (valve_rate + cooling) * elapsed_s, model_std)
        holding = self.filter.value if self.drive.mode == "hold" and self.state is LoopState.CONTROL else None
        variance = self.estimate.variance
        counted = self.gas.advance(
            elapsed_s,
            fast,
            opening,
            scale,
            scale_std=self.conductance.std(opening),
            pressure_std_pa=math.sqrt(variance) if math.isfinite(variance) else math.inf,
            holding_pressure_pa=holding,
        )
        nominal = valve_rate / scale * elapsed_s
        self._learn_conductance(elapsed_s, reading_pa, opening, nominal, middle, counted, scale)
        settled = self.steps.update(stamp_s, fast) if self.state is LoopState.CONTROL else None
        if settled is not None:
            self._settled.append(settled)

    def _midpoint_pa(self, before_pa: float, opening: float, scale: float, elapsed_s: float) -> float:
        """The pressure half-way through the interval, as the model moves it (the flows of the interval are
        taken there: second-order exact, as the plant's own integration)."""
        gas_k = self.gas.temperature_k(before_pa)
        rate = pressure_rate_pa_s(self.valve, before_pa, opening, scale, gas_k)
        return before_pa + 0.5 * (rate + self.gas.cooling_rate_pa_s(before_pa)) * elapsed_s

    def _learn_conductance(
        self,
        elapsed_s: float,
        reading_pa: float,
        opening: float,
        nominal_pa: float,
        middle_pa: float,
        counted_kg: float,
        scale: float,
    ) -> None:
        """Feed the conductance learner while the valve is well open (the nominal valve's pressure change
        over the interval, a unit heat exchange's, the air counted at ``scale``); when a stretch ends, the
        gas observer gets the air its count missed at the scale the stretch taught."""
        if (
            abs(opening) < LEARN_OPENING
            or self.state is not LoopState.CONTROL
            or elapsed_s > MAX_GAP_S
            or self._interval_had_hold
        ):
            self._close_stretch()
            return
        relaxation = self.gas.relaxation
        heat = -self.gas.cooling_rate_pa_s(middle_pa) / relaxation.rate_per_s * elapsed_s  # p (T-T0)/T dt
        missed = self.conductance.add(
            1 if opening > 0.0 else -1,
            reading_pa,
            nominal_pa,
            heat,
            (relaxation.rate_per_s, relaxation.std_per_s),
            counted_kg / scale,
            counted_kg,
        )
        self.gas.add_mass(missed)

    def _close_stretch(self) -> None:
        self.gas.add_mass(self.conductance.close())

    def _check(self, stamp_s: float, reading_pa: float, dt: float) -> None:
        """Latch a fault when the reading cannot be trusted; else narrow the observer with it."""
        limits = self.limits
        frozen = self._frozen.update(stamp_s, reading_pa, self._moved_pa)
        if not reading_pa >= limits.plausible_min_pa:
            self._fault(
                f"transducer reads {reading_pa:.6g} Pa abs, below the plausible minimum "
                f"{limits.plausible_min_pa:.6g} Pa: sensor failed or disconnected"
            )
        elif frozen:
            self._fault(frozen)
        elif not self.bounds.seeded:
            self.bounds.seed(reading_pa)
        elif not self.bounds.explains(reading_pa):
            self._fault(self._unexplained(reading_pa))
        else:
            self.bounds.correct(reading_pa)
            self._spend_fill_budget(dt)

    def _unexplained(self, reading_pa: float) -> str:
        b = self.bounds
        side = "above" if reading_pa > b.high_pa else "below"
        return (
            f"transducer reads {reading_pa:.6g} Pa, {side} the [{b.low_pa:.6g}, {b.high_pa:.6g}] Pa that "
            "the valve and tank allow: sensor failed, valve stuck or supply lost"
        )

    def _spend_fill_budget(self, dt: float) -> None:
        filtered = self.filter.value
        if filtered is not None and abs(filtered - self.setpoint_pa) <= SETPOINT_BAND * self.setpoint_pa:
            self._fill_valve_s = 0.0
            return
        self._fill_valve_s += max(self.valve_command, 0.0) * dt
        budget = self.limits.max_fill_valve_s
        if budget > 0.0 and self._fill_valve_s > budget:
            self._fault(
                f"filled for {self._fill_valve_s:.1f} valve-seconds without reaching the setpoint: supply "
                "lost, a leak, or a transducer reading low"
            )

    def _fault(self, reason: str) -> None:
        self.state = LoopState.FAULT
        self.fault_reason = reason
        self.faults += 1
        self.drive.reset()
        self._close_stretch()
        self.steps.abandon()

    def _plant_state(self, filtered_pa: float) -> PlantState:
        fast = self.estimate.value if math.isfinite(self.estimate.value) else filtered_pa
        variance = self.estimate.variance
        std = math.sqrt(variance) if math.isfinite(variance) else 0.0
        gas_k, cooling = self.gas.temperature_k(fast), self.gas.cooling_rate_pa_s(fast)
        return PlantState(
            fast_pa=fast,
            fast_std_pa=std,
            filtered_pa=filtered_pa,
            gas_k=gas_k,
            cooling_pa_s=cooling,
            fill_scale=self.conductance.scale(1.0),
            vent_scale=self.conductance.scale(-1.0),
            fill_scale_std=self.conductance.std(1.0),
            vent_scale_std=self.conductance.std(-1.0),
            fill_limit=self.survivable_fill(max(fast, filtered_pa) + SURVIVAL_STDS * std, gas_k, cooling),
        )

    def survivable_fill(self, pressure_pa: float, gas_k: float, cooling_pa_s: float) -> float:
        """The widest fill opening [0, 1] the headroom from ``pressure_pa`` to ``pressure_max_pa`` survives
        if the host dies now: the board keeps it for its watchdog (``board_watchdog_s``) after the last
        command, and the pressure is a loop delay ahead of the reading. The valve's rate at the learned
        conductance plus ``SURVIVAL_STDS`` stds (within the safety range), at this pressure (a fill slows
        as the pressure rises), the gas warming towards the wall counted too. 1 with the watchdog off."""
        exposure_s = self.limits.board_watchdog_s
        if exposure_s <= 0.0:
            return 1.0
        exposure_s += self.planning_delay_s() + 1.0 / self.config.sample_rate_hz
        scale = min(
            self.conductance.scale(1.0) + SURVIVAL_STDS * self.conductance.std(1.0),
            self.limits.conductance_high_scale,
        )
        rate = plant_gain_pa_s(self.valve, pressure_pa, 1.0, scale, gas_k)
        headroom = self.limits.pressure_max_pa - pressure_pa - max(cooling_pa_s, 0.0) * exposure_s
        if rate <= 0.0:
            return 1.0
        return min(1.0, max(0.0, headroom / (rate * exposure_s)))

    def _decide(self, reading_pa: float, filtered_pa: float, dt: float) -> float:
        limit = self.limits.pressure_max_pa
        if self.state is LoopState.FAULT:
            return -1.0 if reading_pa > limit else 0.0
        if not self.bounds.seeded:
            self.state = LoopState.WAITING
            return 0.0
        if reading_pa > limit:
            if self.state is not LoopState.OVER_PRESSURE:
                self.over_pressure_events += 1
            self.state = LoopState.OVER_PRESSURE
            self.drive.reset()
            return -1.0
        if not self.damper_attached:
            self.state = LoopState.DETACHED
            self.drive.reset()
            return 0.0
        if self.state is not LoopState.CONTROL:
            self.drive.start_transfer()
            self.state = LoopState.CONTROL
        state = self._plant_state(filtered_pa)
        was_transfer = self.drive.mode == "transfer"
        delay_s = self.planning_delay_s()
        command, _ = self.drive.command(self.setpoint_pa, state, dt, delay_s, self.valve_command)
        if was_transfer and self.drive.mode == "hold":
            self.filter.reset(state.fast_pa)  # the hold starts from the estimate, not from a lagging filter
        if command > 0.0 and not self.bounds.fill_allowed():
            self.drive.pid.reset(min(self.drive.pid.integral, 0.0))
            return 0.0
        return command
