"""Sensor physics applied before a sample reaches a board emulator (pure; randomness from a seeded Generator).

LVDT: first-order bandwidth (exact discretisation for a piecewise-linear input), gain, 0.25 % FS cubic
nonlinearity, offset, and the conditioner's noise, which comes out of the same bandwidth: samples closer
than its correlation time 1 / (2 pi bandwidth) are correlated (an Ornstein-Uhlenbeck process, sampled
exactly); the board then quantises to its 12-bit ADC.
Pressure transducer: offset, white noise, clamp to its 0..full-scale range, and failure modes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from airdamper_rig.model.geometry import check_non_negative, check_positive
from airdamper_rig.parameters import ParameterSpec, ParameterTable

PRESSURE_FAILURES = ("", "zero", "stuck", "silent")
_CUBIC_PEAK = 1.5 * math.sqrt(3.0)  # max |xi^3 - xi| on [-1, 1] is 2 / (3 sqrt 3)


def band_limited_noise_next(previous_m: float, correlation: float, rms_m: float, z: float) -> float:
    """The next sample of stationary noise of rms ``rms_m`` out of a first-order bandwidth (an
    Ornstein-Uhlenbeck process sampled exactly): ``correlation`` = exp(-h / tau) for samples h apart
    (0 = independent), ``z`` a standard normal draw [m]."""
    return correlation * previous_m + math.sqrt(1.0 - correlation * correlation) * rms_m * z


class FirstOrderLowPass:
    """y' = (x - y) / tau sampled exactly, assuming x linear between samples (first-order hold)."""

    def __init__(self, bandwidth_hz: float) -> None:
        check_non_negative("bandwidth_hz", bandwidth_hz)
        self.tau_s = 1.0 / (2.0 * math.pi * bandwidth_hz) if bandwidth_hz > 0.0 else 0.0
        self._t: float | None = None
        self._x = 0.0
        self._y = 0.0

    def step(self, t_s: float, x: float) -> float:
        """Filter output at time ``t_s`` for input ``x`` (the first sample passes through)."""
        if self._t is None or self.tau_s == 0.0 or t_s <= self._t:
            self._t, self._x, self._y = t_s, x, x
            return x
        h = t_s - self._t
        a = math.exp(-h / self.tau_s)
        slope = (x - self._x) / h
        self._y = a * self._y + x - a * self._x - self.tau_s * slope * (1.0 - a)
        self._t, self._x = t_s, x
        return self._y


@dataclass(frozen=True)
class LvdtSensorConfig:
    """LVDT and signal conditioning (SI). Nonlinearity: max deviation from the endpoint line / full scale.
    ``gain``: the conditioner's output per metre of core travel over its nominal (the span trim's error)."""

    noise_rms_m: float = 7.0e-6  # at the conditioner's output (band-limited by bandwidth_hz)
    bandwidth_hz: float = 250.0
    nonlinearity_fs: float = 0.0025
    full_scale_m: float = 25.0e-3
    offset_m: float = 0.0
    gain: float = 1.0

    def __post_init__(self) -> None:
        check_non_negative("noise_rms_m", self.noise_rms_m)
        check_non_negative("bandwidth_hz", self.bandwidth_hz)
        check_non_negative("nonlinearity_fs", self.nonlinearity_fs)
        check_positive("full_scale_m", self.full_scale_m)
        if not math.isfinite(self.offset_m):
            raise ValueError(f"offset_m must be finite, got {self.offset_m!r}")
        check_positive("gain", self.gain)


LVDT_SENSOR_PARAMETERS = ParameterTable(
    ParameterSpec(name, description, minimum, maximum, read_only=True)
    for name, description, minimum, maximum in (
        ("noise_rms_m", "LVDT noise at the conditioner's output, within its bandwidth [m rms]", 0.0, 1e-3),
        ("bandwidth_hz", "LVDT first-order bandwidth [Hz] (0 = ideal)", 0.0, 1e4),
        ("nonlinearity_fs", "LVDT nonlinearity [fraction of FS]", 0.0, 0.05),
        ("offset_m", "offset [m]", -0.025, 0.025),
        ("gain", "gain: output per metre of core travel over nominal [-]", 0.5, 2.0),
    )
)


class LvdtSensor:
    """True position -> the voltage-equivalent position the LVDT board digitises [m]."""

    def __init__(self, config: LvdtSensorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._filter = FirstOrderLowPass(config.bandwidth_hz)
        self._noise_t: float | None = None
        self._noise_m = 0.0

    def measure(self, t_s: float, position_m: float) -> float:
        c = self.config
        y = c.gain * self._filter.step(t_s, position_m)
        xi = max(-1.0, min(1.0, y / c.full_scale_m))
        y += c.nonlinearity_fs * c.full_scale_m * _CUBIC_PEAK * (xi * xi * xi - xi)
        return y + c.offset_m + self._noise(t_s)

    def _noise(self, t_s: float) -> float:
        """The conditioner's noise at ``t_s`` [m]: stationary, rms noise_rms_m, correlation
        exp(-h / tau) between samples h apart (white when the bandwidth is 0 = ideal)."""
        tau = self._filter.tau_s
        last = self._noise_t
        if last is not None and t_s == last:
            return self._noise_m
        a = math.exp(-(t_s - last) / tau) if tau > 0.0 and last is not None and t_s > last else 0.0
        self._noise_t = t_s
        z = float(self._rng.standard_normal())
        self._noise_m = band_limited_noise_next(self._noise_m, a, self.config.noise_rms_m, z)
        return self._noise_m


@dataclass(frozen=True)
class PressureSensorConfig:
    """Absolute pressure transducer 0..full scale (SI): offset and white noise."""

    noise_rms_pa: float = 250.0
    offset_pa: float = 0.0
    full_scale_pa: float = 1.0e6

    def __post_init__(self) -> None:
        check_non_negative("noise_rms_pa", self.noise_rms_pa)
        check_positive("full_scale_pa", self.full_scale_pa)
        if not math.isfinite(self.offset_pa):
            raise ValueError(f"offset_pa must be finite, got {self.offset_pa!r}")


PRESSURE_SENSOR_PARAMETERS = ParameterTable(
    ParameterSpec(name, description, minimum, maximum, read_only=True)
    for name, description, minimum, maximum in (
        ("noise_rms_pa", "transducer white noise [Pa rms]", 0.0, 1e5),
        ("offset_pa", "transducer offset [Pa]", -1e5, 1e5),
        ("full_scale_pa", "transducer full scale [Pa abs]", 1e5, 2e6),
    )
)


class PressureTransducer:
    """True pressure -> transducer reading [Pa abs]; ``failure`` in PRESSURE_FAILURES ('' = healthy)."""

    def __init__(self, config: PressureSensorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self.failure = ""
        self._last = float("nan")

    def set_failure(self, failure: str) -> None:
        if failure not in PRESSURE_FAILURES:
            raise ValueError(f"pressure sensor failure must be one of {PRESSURE_FAILURES}, got {failure!r}")
        self.failure = failure

    def measure(self, pressure_pa: float) -> float | None:
        """The reading, or None when the sensor is silent (no frame at all)."""
        if self.failure == "silent":
            return None
        if self.failure == "zero":
            return 0.0
        if self.failure == "stuck" and math.isfinite(self._last):
            return self._last
        c = self.config
        reading = pressure_pa + c.offset_pa + c.noise_rms_pa * float(self._rng.standard_normal())
        self._last = min(max(reading, 0.0), c.full_scale_pa)
        return self._last
