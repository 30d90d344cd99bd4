"""The damper pressure loop without ROS: low-pass filter + PID towards the setpoint, wrapped in the safety
rules that decide what the valve may do (pure; time from the sample stamps, SI units).

States (``LoopState``):
- ``waiting``: no trusted reading yet (valve closed).
- ``control``: PID on the filtered pressure; filling stops while the observer's upper bound is at the limit.
- ``detached``: the damper is unhooked from the sprung mass (``damper_attached`` False, the paper's case (i)):
  nothing to control, the valve stays closed; the observer and the fault checks go on, and a reading above
  ``pressure_max_pa`` still vents (``over_pressure``).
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
from airdamper_rig.control.pid import Pid, PidGains
from airdamper_rig.control.pressure_safety import (
    SAFETY_PARAMETERS,
    VALVE_PARAMETERS,
    FrozenReading,
    SafetyLimits,
    TankPressureBounds,
    ValveModel,
)
from airdamper_rig.model.damper import PressureTarget, plan_pressure_target
from airdamper_rig.model.geometry import RigGeometry, check_positive
from airdamper_rig.parameters import ParameterSpec, ParameterTable, ParameterValue

MAX_GAP_S = 1.0  # a gap in the sample stamps longer than this restarts the filter and the PID history
SETPOINT_BAND = 0.02  # within this fraction of the setpoint the fill budget refills


@dataclass(frozen=True, kw_only=True)
class PressureControllerConfig:
    """What the pressure_controller node runs (SI): the damping target and its pressure window, the loop's
    tuning, the board rate, the valve model (its volumes from the rig geometry) and the safety limits."""

    valve: ValveModel
    pressure_min_pa: float = 101325.0
    target_zeta_a: float = 0.33
    damper_attached: bool = True
    gains: PidGains = field(default_factory=lambda: PidGains(kp=1.5e-5, ki=5e-8, kd=0.0))
    filter_cutoff_hz: float = 0.3
    pressure_timeout_s: float = 0.5
    sample_rate_hz: float = 100.0
    limits: SafetyLimits = field(default_factory=SafetyLimits)

    def __post_init__(self) -> None:
        for name in ("filter_cutoff_hz", "pressure_timeout_s", "sample_rate_hz"):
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
            ParameterSpec("kp", "proportional gain [1/Pa]", 0.0, 1.0, fields=("gains.kp",)),
            ParameterSpec("ki", "integral gain [1/(Pa s)]", 0.0, 1.0, fields=("gains.ki",)),
            ParameterSpec(
                "kd", "derivative gain on the filtered pressure [s/Pa]", 0.0, 1.0, fields=("gains.kd",)
            ),
            ParameterSpec(
                "filter_cutoff_hz",
                "cutoff of the 2nd-order low-pass on the measured pressure [Hz] (well below the excitation)",
                0.01,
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
)
"""pressure_controller's parameters of :class:`PressureControllerConfig`; ``target_zeta_a``, the gains and
the filter cutoff are dynamic; a target is refused by :func:`target_refusal`."""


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

    def __init__(
        self,
        gains: PidGains,
        filter_cutoff_hz: float,
        valve: ValveModel,
        limits: SafetyLimits,
        setpoint_pa: float,
    ) -> None:
        self.pid = Pid(gains)
        self.filter = LowPassFilter(filter_cutoff_hz)
        self.bounds = TankPressureBounds(valve, limits)
        self.limits = limits
        self.setpoint_pa = setpoint_pa
        self.damper_attached = True  # False: no control, valve closed (set_damper_attached)
        self.state = LoopState.WAITING
        self.valve_command = 0.0
        self.fault_reason = ""
        self.faults = 0
        self.over_pressure_events = 0
        self.last_reading_pa = math.nan
        self._frozen = FrozenReading(limits.frozen_s, limits.frozen_change_pa)
        self._moved_pa = 0.0  # how far the pressure certainly moved since the previous reading
        self._last_stamp_s: float | None = None
        self._held_command: float | None = None  # the command before a hold (the valve may have kept it)
        self._state_before_hold = LoopState.WAITING
        self._fill_valve_s = 0.0

    @classmethod
    def from_config(cls, config: PressureControllerConfig, setpoint_pa: float) -> PressureLoop:
        loop = cls(config.gains, config.filter_cutoff_hz, config.valve, config.limits, setpoint_pa)
        loop.set_damper_attached(config.damper_attached)
        return loop

    # ---- inputs -----------------------------------------------------------------------------------------
    def retune(self, gains: PidGains, filter_cutoff_hz: float) -> None:
        """New PID gains (bumpless) and filter cutoff while running."""
        if gains != self.pid.gains:
            self.pid.set_gains(gains)
        self.filter.cutoff_hz = filter_cutoff_hz

    def set_damper_attached(self, attached: bool) -> None:
        """Detached: the valve stays closed from the next reading on (over-pressure still vents)."""
        self.damper_attached = bool(attached)

    def set_setpoint(self, setpoint_pa: float) -> None:
        self.setpoint_pa = setpoint_pa
        self._fill_valve_s = 0.0

    def on_reading(self, stamp_s: float, reading_pa: float, actuate: bool = True) -> LoopStep:
        """One transducer reading at ``stamp_s`` [s]; ``actuate`` False while the node may not drive the
        valve (the command is then 0 and the observer knows it)."""
        if self.state is LoopState.HOLD:
            self.state = self._state_before_hold
        dt = self._advance_time(stamp_s)
        self.last_reading_pa = reading_pa
        filtered = self.filter.update(reading_pa, dt)
        if self.state is not LoopState.FAULT:
            self._check(stamp_s, reading_pa, dt)
        self.valve_command = self._decide(reading_pa, filtered, dt) if actuate else 0.0
        return LoopStep(self.valve_command, filtered)

    def on_silence(self, silent_s: float, timeout_s: float) -> float | None:
        """Watchdog: no reading for ``silent_s`` [s, steady]; returns 0 (close) when a hold starts."""
        if silent_s <= timeout_s or self.state is LoopState.HOLD:
            return None
        self._held_command = self.valve_command
        self._state_before_hold = self.state
        self.state = LoopState.HOLD
        self.valve_command = 0.0
        return 0.0

    def reset_fault(self) -> str:
        """Clear a latched fault; '' on success, else why not. The next reading seeds the observer again."""
        if self.state is not LoopState.FAULT and not self.fault_reason:
            return "no fault to reset"
        if not self.last_reading_pa >= self.limits.plausible_min_pa:
            return f"the transducer still reads {self.last_reading_pa:.6g} Pa, below the plausible minimum"
        self.fault_reason = ""
        self.state = LoopState.WAITING
        self.bounds.clear()
        self._frozen.reset()
        self._fill_valve_s = 0.0
        self.pid.reset()
        return ""

    # ---- internals --------------------------------------------------------------------------------------
    def _advance_time(self, stamp_s: float) -> float:
        """Seconds since the previous reading (0 after a gap), growing the observer over the real interval."""
        last, self._last_stamp_s = self._last_stamp_s, stamp_s
        if last is None:
            return 0.0
        elapsed = stamp_s - last
        held = self._held_command
        commands = (self.valve_command,) if held is None else (held, 0.0)
        self._moved_pa = self.bounds.predict(max(elapsed, 0.0), commands)
        self._held_command = None
        if not 0.0 <= elapsed <= MAX_GAP_S:
            self.filter.reset()
            self.pid.reset(self.pid.integral)
            return 0.0
        return elapsed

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
        self.pid.reset()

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
            self.pid.reset()
            return -1.0
        if not self.damper_attached:
            self.state = LoopState.DETACHED
            self.pid.reset(0.0)
            return 0.0
        if self.state is not LoopState.CONTROL:
            self.pid.reset(self.pid.integral)
            self.state = LoopState.CONTROL
        command = self.pid.update(self.setpoint_pa, filtered_pa, dt)
        if command > 0.0 and not self.bounds.fill_allowed():
            self.pid.reset(min(self.pid.integral, 0.0))
            return 0.0
        return command
