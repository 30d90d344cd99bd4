"""PID controller: derivative on the measurement, output clamp, back-calculation anti-windup, bumpless
gain changes. Time steps come from the sample stamps (sim or hardware time), never from a wall clock."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PidGains:
    """u = kp e + ki integral(e) dt - kd d(measurement)/dt, e = setpoint - measurement (u per unit of e)."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")


class Pid:
    """Positional PID with output limits [output_min, output_max].

    Anti-windup by back-calculation: the integral is pulled back by (u_clamped - u_raw) / tracking_time_s, so
    it never winds up while the output is saturated. The derivative acts on the measurement (no kick on
    setpoint steps). Changing gains keeps the output continuous (the integral absorbs the difference).
    """

    def __init__(
        self,
        gains: PidGains,
        output_min: float = -1.0,
        output_max: float = 1.0,
        tracking_time_s: float | None = None,
    ) -> None:
        if not output_min < output_max:
            raise ValueError(f"output_min ({output_min}) must be < output_max ({output_max})")
        self.gains = gains
        self.output_min = output_min
        self.output_max = output_max
        self.tracking_time_s = tracking_time_s
        self.integral = 0.0
        self.output = 0.0
        self._last_measurement: float | None = None
        self._last_error = 0.0
        self._last_derivative = 0.0

    def _tracking_time(self) -> float:
        if self.tracking_time_s is not None:
            return self.tracking_time_s
        g = self.gains
        if g.ki > 0 and g.kp > 0:
            ti = g.kp / g.ki
            td = g.kd / g.kp
            return math.sqrt(ti * td) if td > 0 else ti
        return 1.0

    def reset(self, integral: float = 0.0) -> None:
        """Forget history (e.g. after a safety hold); the next update starts from ``integral``."""
        self.integral = integral
        self._last_measurement = None
        self._last_derivative = 0.0

    def set_gains(self, gains: PidGains) -> None:
        """Bumpless: the integral is adjusted so that the output is unchanged by the new gains."""
        old = self.gains
        self.integral += (old.kp - gains.kp) * self._last_error + (gains.kd - old.kd) * self._last_derivative
        self.gains = gains

    def update(self, setpoint: float, measurement: float, dt_s: float) -> float:
        """One control step ``dt_s`` [s] after the previous one; returns the clamped output."""
        g = self.gains
        error = setpoint - measurement
        derivative = 0.0
        if self._last_measurement is not None and dt_s > 0:
            derivative = (measurement - self._last_measurement) / dt_s
        raw = g.kp * error + self.integral - g.kd * derivative
        output = min(self.output_max, max(self.output_min, raw))
        if dt_s > 0:
            self.integral += g.ki * error * dt_s + (output - raw) * min(1.0, dt_s / self._tracking_time())
        self._last_measurement = measurement
        self._last_error = error
        self._last_derivative = derivative
        self.output = output
        return output
