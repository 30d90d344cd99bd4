"""How the pressure loop moves the tank to a new setpoint and holds it there (pure; time from the sample
stamps, SI units). :mod:`.pressure_loop` wraps it in the safety rules.

- **Fast estimate** (:class:`PressureEstimate`). Between readings the pressure moves as the valve model says
  (the applied opening, the learned conductance, the heat exchange); each reading corrects it, by a Kalman
  gain. The landing acts on it: no filter lag, a fraction of the transducer noise.
- **Transfer** (``ValveDrive.mode`` "transfer"), after a setpoint change: the opening that delivers the air
  the approach needs, u = (e / tau - cooling) / K(p, direction). K is the pressure rate of a full opening at
  this pressure, gas temperature and direction (a vent near atmospheric pressure is slow): the loop's gain
  follows the plant's. Far from the setpoint that is the full opening (the valve-limited transfer); within
  K tau it lands on a first-order approach of time constant tau = max(``landing_time_s``, 2 x the loop delay),
  the error e taken where the pressure will be once the command acts (the delay measured from the board's
  applied valve), and towards a point two stds short of the setpoint: the estimate's std and that of what the
  commands still on their way will do (the learned conductance's std). The transducer's noise cannot tell the
  last few tens of pascals in a fraction of a second; the hold closes them without crossing.
- **Hold**, once the estimate stayed within ``HOLD_BAND`` of the setpoint for 3 tau: a PID on the low-passed
  pressure (blind to the tank ripple at the excitation) whose gains ``kp``, ``ki``, ``kd`` are valve command
  per Pa at the reference plant gain (filling at 2 bar abs, nominal valve) and are scaled by the plant gain
  here, plus the feedforward of the heat exchange (the gas temperature observer's cooling). Back to transfer
  when the filtered pressure leaves ``REENTER_BAND``.
- **Step report**: each setpoint change reports when the pressure came within +-``STEP_BAND`` to stay, next
  to the valve-limited time of that step (:func:`.valve_transfer.full_opening_transfer`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from airdamper_rig.control.pid import Pid, PidGains
from airdamper_rig.control.pressure_safety import ValveModel
from airdamper_rig.control.valve_transfer import plant_gain_pa_s

REFERENCE_PRESSURE_PA = 2.0e5  # kp, ki, kd are per Pa at the fill gain here (nominal valve, wall temperature)
HOLD_BAND = 1.5e-3  # relative error under which a transfer hands over to the hold
HOLD_REFERENCE_S = 2.0  # the hold's reference moves from the landing to the setpoint with this time constant
REENTER_BAND = 0.01  # relative error of the filtered pressure that starts a transfer again
STEP_BAND = 5e-3  # a step is settled within this fraction of its setpoint ...
STEP_CONFIRM_S = 1.0  # ... once it stayed there this long
DELAY_MEMORY = 20  # the loop delay is the largest of this many recent measurements
DISTINCT_COMMAND = 5e-3  # a command that differs this much from the previous one can be timed
APPLIED_RESOLUTION = 1.5e-3  # the board reports the applied valve in permille
LANDING_DELAYS = 2.0  # the landing's time constant is at least this many loop delays (the delay is predicted)
SHORT_OF_SETPOINT = 2.0  # a transfer aims this many estimate stds short of the setpoint: the hold, on a
# better-averaged pressure, closes the rest, so noise does not carry a landing past the setpoint
MODEL_REL_STD = 0.02  # the valve's flow law is this uncertain (relative), its conductance aside
NOISE_MEMORY_S = 5.0  # the reading noise is averaged over about this long
INITIAL_NOISE_PA = 1.0e3  # assumed reading noise until two readings came [Pa rms]
MIN_NOISE_PA = 1.0


class PressureEstimate:
    """Scalar Kalman filter of the tank pressure: the valve model's prediction between readings, corrected
    by each reading. The prediction is uncertain in proportion to the pressure change the valve model
    predicts (the learned conductance's std, plus ``MODEL_REL_STD`` for the flow law), plus a slow random
    walk whose size makes the
    filter's time constant ``rest_time_s`` while the valve is still; the reading noise is estimated from
    successive readings (their difference, the model's change taken out). So the estimate follows a transfer
    within tens of milliseconds and is a fraction of the transducer noise at rest."""

    def __init__(self, rest_time_s: float) -> None:
        self.rest_time_s = rest_time_s
        self.value = math.nan
        self.variance = math.inf
        self.noise_var = math.nan
        self._last_reading = math.nan
        self._noise_samples = 0

    def reset(self, pressure_pa: float) -> None:
        self.value = pressure_pa
        self.variance = math.inf
        self._last_reading = math.nan

    def update(self, dt_s: float, reading_pa: float, model_change_pa: float, model_rel_std: float) -> float:
        """The estimate after ``dt_s`` [s] in which the model moved the pressure by ``model_change_pa``,
        that change uncertain by ``model_rel_std`` (relative)."""
        self._learn_noise(dt_s, reading_pa, model_change_pa)
        if not math.isfinite(self.value) or not math.isfinite(self.variance) or dt_s <= 0.0:
            self.value, self.variance = reading_pa, self.noise_var
            return self.value
        rest = self.noise_var * (dt_s / self.rest_time_s) ** 2
        predicted = self.variance + (model_rel_std * model_change_pa) ** 2 + rest
        gain = predicted / (predicted + self.noise_var)
        self.value += model_change_pa + gain * (reading_pa - self.value - model_change_pa)
        self.variance = (1.0 - gain) * predicted
        return self.value

    def _learn_noise(self, dt_s: float, reading_pa: float, model_change_pa: float) -> None:
        last, self._last_reading = self._last_reading, reading_pa
        if not (math.isfinite(last) and dt_s > 0.0):
            if not math.isfinite(self.noise_var):
                self.noise_var = INITIAL_NOISE_PA**2
            return
        sample = 0.5 * (reading_pa - last - model_change_pa) ** 2
        self._noise_samples += 1  # a plain mean of the first samples, then a moving one
        keep = min(math.exp(-dt_s / NOISE_MEMORY_S), 1.0 - 1.0 / self._noise_samples)
        self.noise_var = max(keep * self.noise_var + (1.0 - keep) * sample, MIN_NOISE_PA**2)


class LoopDelay:
    """Seconds from a command's reading stamp to the first reading whose board reports it applied: the
    whole loop (transport, host, board) in sample time. A command is timed only when it differs from the one
    before it (the board reports permille), so saturated stretches and the hold's small moves say nothing."""

    def __init__(self, default_s: float) -> None:
        self.default_s = default_s
        self._sent: deque[tuple[float, float, bool]] = deque(maxlen=200)  # (stamp, command, distinct)
        self._measured: deque[float] = deque(maxlen=DELAY_MEMORY)
        self._applied = math.nan

    @property
    def seconds(self) -> float:
        return max(self._measured) if self._measured else self.default_s

    def recent_commands(self, since_s: float) -> tuple[float, ...]:
        """The distinct commands sent at or after ``since_s`` [s] (the valve may still apply any of them)."""
        return tuple(dict.fromkeys(c for t, c, _ in self._sent if t >= since_s))

    def sent(self, stamp_s: float, command: float, timed: bool = True) -> None:
        """A command sent at ``stamp_s`` [s]; ``timed`` False: it is never used to measure the delay (the
        watchdog's close: its applied report can only come with the reading that ends the silence)."""
        last = self._sent[-1][1] if self._sent else math.nan
        distinct = timed and not abs(command - last) < DISTINCT_COMMAND
        self._sent.append((stamp_s, command, distinct))

    def applied(self, stamp_s: float, applied: float) -> None:
        changed = not abs(applied - self._applied) < APPLIED_RESOLUTION
        self._applied = applied
        if not changed:
            return
        for sent_s, command, distinct in reversed(self._sent):
            if abs(command - applied) < APPLIED_RESOLUTION:
                if distinct and 0.0 <= stamp_s - sent_s <= 1.0:
                    self._measured.append(stamp_s - sent_s)
                return


@dataclass
class StepRecord:
    """One setpoint change [Pa abs, s of sample time]; ``settled_s`` NaN until it settled."""

    from_pa: float
    to_pa: float
    started_s: float
    limit_s: float  # valve-limited time of the step (full opening, the learned conductance)
    settled_s: float = math.nan  # from the change until within +-STEP_BAND to stay

    @property
    def ratio(self) -> float:
        return self.settled_s / self.limit_s if self.limit_s > 0.0 else math.nan

    def describe(self) -> str:
        return (
            f"pressure step {self.from_pa:.6g} -> {self.to_pa:.6g} Pa: within +-{100 * STEP_BAND:g} % after "
            f"{self.settled_s:.2f} s; valve-limited {self.limit_s:.2f} s (ratio {self.ratio:.2f})"
        )


class StepTracker:
    """Follows the current step until it settled (module docstring)."""

    def __init__(self) -> None:
        self.current: StepRecord | None = None
        self.last: StepRecord | None = None
        self._entered_s = math.nan

    def start(self, record: StepRecord) -> None:
        self.current, self._entered_s = record, math.nan

    def abandon(self) -> None:
        self.current = None

    def update(self, stamp_s: float, pressure_pa: float) -> StepRecord | None:
        """The step, once it settled (then it is ``last``); None meanwhile."""
        step = self.current
        if step is None:
            return None
        inside = abs(pressure_pa - step.to_pa) <= STEP_BAND * step.to_pa
        if not inside:
            self._entered_s = math.nan
        elif not math.isfinite(self._entered_s):
            self._entered_s = stamp_s
        elif stamp_s - self._entered_s >= STEP_CONFIRM_S:
            step.settled_s = self._entered_s - step.started_s
            self.current, self.last = None, step
            return step
        return None


@dataclass(frozen=True)
class PlantState:
    """What the drive needs to know of the plant at one reading (SI)."""

    fast_pa: float  # the fast estimate
    fast_std_pa: float  # its uncertainty
    filtered_pa: float  # the low-passed reading
    gas_k: float  # tank gas temperature (observer)
    cooling_pa_s: float  # dp/dt the heat exchange gives now at constant mass
    fill_scale: float  # learned conductance scales ...
    vent_scale: float
    fill_scale_std: float = 0.0  # ... and their stds (relative)
    vent_scale_std: float = 0.0
    fill_limit: float = 1.0  # the widest fill opening allowed now (the headroom to the limit, see
    # PressureLoop.survivable_fill)


class ValveDrive:
    """The transfer and hold laws (module docstring); returns the opening in [-1, 1]."""

    def __init__(self, gains: PidGains, landing_time_s: float, valve: ValveModel) -> None:
        self.valve = valve
        self.landing_time_s = landing_time_s
        self.reference_gain_pa_s = plant_gain_pa_s(
            valve, REFERENCE_PRESSURE_PA, 1.0, 1.0, valve.temperature_k
        )
        self.gains = gains
        self.pid = Pid(self._rate_gains(gains), -1.0, 1.0)
        self.mode = "transfer"
        self._near_s = 0.0
        self._direction = 0.0  # of the current transfer: +1 filling up to the setpoint, -1 venting down
        self._gap_pa = 0.0  # the hold's reference is this far from the setpoint (decaying)

    def _rate_gains(self, gains: PidGains) -> PidGains:
        g = self.reference_gain_pa_s
        return PidGains(gains.kp * g, gains.ki * g, gains.kd * g)

    def retune(self, gains: PidGains) -> None:
        if gains != self.gains:
            self.gains = gains
            self.pid.set_gains(self._rate_gains(gains))

    def start_transfer(self) -> None:
        self.mode, self._near_s, self._direction = "transfer", 0.0, 0.0

    def reset(self) -> None:
        """After a safety state: start over with a transfer, no integral."""
        self.start_transfer()
        self.pid.reset()

    def landing_time(self, delay_s: float) -> float:
        return max(self.landing_time_s, LANDING_DELAYS * delay_s)

    def gain(self, state: PlantState, direction: float) -> float:
        """|dp/dt| of a full opening in ``direction`` here [Pa/s] (never 0: the valve's weakest)."""
        scale = state.fill_scale if direction > 0.0 else state.vent_scale
        return max(plant_gain_pa_s(self.valve, state.fast_pa, direction, scale, state.gas_k), 1.0)

    def rate_of(self, state: PlantState, command: float) -> float:
        """dp/dt [Pa/s] an opening ``command`` gives here, the heat exchange included."""
        return math.copysign(self.gain(state, command), command) * abs(command) + state.cooling_pa_s

    def command(
        self, setpoint_pa: float, state: PlantState, dt_s: float, delay_s: float, last_command: float
    ) -> tuple[float, float]:
        """(opening, the valve's pressure rate it asks for [Pa/s]) for this reading."""
        if self.mode == "hold" and abs(setpoint_pa - state.filtered_pa) > REENTER_BAND * setpoint_pa:
            self.start_transfer()
        if self.mode == "transfer":
            return self._transfer(setpoint_pa, state, dt_s, delay_s, last_command)
        return self._hold(setpoint_pa, state, dt_s)

    def _transfer(
        self, setpoint_pa: float, state: PlantState, dt_s: float, delay_s: float, last_command: float
    ) -> tuple[float, float]:
        tau = self.landing_time(delay_s)
        if self._direction == 0.0:
            nowhere = max(HOLD_BAND * setpoint_pa, SHORT_OF_SETPOINT * state.fast_std_pa)
            if abs(setpoint_pa - state.fast_pa) <= nowhere:  # nothing the readings can tell to go: hold
                self._enter_hold(setpoint_pa - state.fast_pa)
                return self._hold(setpoint_pa, state, dt_s)
            self._direction = 1.0 if setpoint_pa > state.fast_pa else -1.0
        coming = self.rate_of(state, last_command) * delay_s  # what the commands on their way still do
        scale_std = state.fill_scale_std if last_command > 0.0 else state.vent_scale_std
        unsure = math.hypot(state.fast_std_pa, scale_std * (coming - state.cooling_pa_s * delay_s))
        aim = setpoint_pa - self._direction * SHORT_OF_SETPOINT * unsure
        ahead = state.fast_pa + coming
        rate = (aim - ahead) / tau - state.cooling_pa_s
        near = abs(setpoint_pa - state.fast_pa) <= HOLD_BAND * setpoint_pa
        self._near_s = self._near_s + dt_s if near else 0.0
        command = self._open(state, rate)
        if self._near_s >= 3.0 * tau:
            self._enter_hold(setpoint_pa - state.fast_pa)
        return command, rate

    def _enter_hold(self, gap_pa: float) -> None:
        """The hold starts from the heat exchange's feedforward alone (the transfer's last correction is the
        landing's, not a lasting offset), its reference at the pressure now: it moves to the setpoint over
        ``HOLD_REFERENCE_S``, so the PID closes the landing's short gap without crossing."""
        self.mode = "hold"
        self.pid.reset()
        self._gap_pa = gap_pa

    def _hold(self, setpoint_pa: float, state: PlantState, dt_s: float) -> tuple[float, float]:
        self.pid.output_min = -self.gain(state, -1.0) + state.cooling_pa_s
        self.pid.output_max = self.gain(state, 1.0) * state.fill_limit + state.cooling_pa_s
        self._gap_pa *= math.exp(-dt_s / HOLD_REFERENCE_S)
        rate = self.pid.update(setpoint_pa - self._gap_pa, state.filtered_pa, dt_s) - state.cooling_pa_s
        return self._open(state, rate), rate

    def _open(self, state: PlantState, rate_pa_s: float) -> float:
        """The opening that gives ``rate_pa_s`` of valve flow here, within [-1, ``state.fill_limit``]."""
        if rate_pa_s == 0.0:
            return 0.0
        return max(-1.0, min(state.fill_limit, rate_pa_s / self.gain(state, rate_pa_s)))
