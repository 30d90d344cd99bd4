"""The pressure loop closed on the plant ODE without ROS or boards (pure; plant time): the pressure board's
transducer samples the tank-1 port at its rate, the loop answers each reading, and the valve applies the
answer ``delay_samples`` sample periods later (1: the next period, as the sim plant does at real-time factor
1; more: a loaded host, or the sim at higher factors). For the step benchmarks and the loop's plant-time
tests; the truth (operating pressure, tank gas temperature) is the plant's state, never the reading.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from airdamper_rig.control.pressure_loop import PressureControllerConfig, PressureLoop
from airdamper_rig.model.plant import OMEGA, PT1, PT2, TT1, TT2, Plant, PlantConfig, PlantInputs
from airdamper_rig.model.sensors import PressureSensorConfig, PressureTransducer


@dataclass
class Sample:
    """The truth and the loop at one reading (SI)."""

    t_s: float
    pressure_pa: float  # operating pressure: the mean of the two tanks
    gas_k: float  # mean tank gas temperature
    observed_k: float  # the loop's gas temperature estimate
    applied: float  # the valve opening during the period that ended here


@dataclass
class PressureRig:
    """Plant + transducer + loop, stepped at the board rate (module docstring)."""

    setpoint_pa: float
    p0_pa: float = 2.0e5
    plant: PlantConfig = field(default_factory=PlantConfig)
    loop_config: PressureControllerConfig | None = None
    sensor: PressureSensorConfig = field(default_factory=PressureSensorConfig)
    cam_hz: float = 0.0
    sample_rate_hz: float = 100.0
    delay_samples: int = 1
    seed: int = 0
    t_s: float = 0.0
    samples: list[Sample] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.delay_samples < 1:
            raise ValueError(f"delay_samples must be >= 1, got {self.delay_samples}")
        config = self.loop_config or PressureControllerConfig.for_rig(self.plant.geometry)
        self.loop = PressureLoop(config, self.setpoint_pa)
        self.model = Plant(self.plant, self.p0_pa)
        self.model.set_cam_speed(2.0 * math.pi * self.cam_hz)
        self.transducer = PressureTransducer(self.sensor, np.random.default_rng(self.seed))
        self._pending: deque[float] = deque([0.0] * self.delay_samples)
        self.applied = 0.0
        self.rows = np.empty((0, 11))
        self.last_reading_pa = math.nan

    @property
    def period_s(self) -> float:
        return 1.0 / self.sample_rate_hz

    def set_setpoint(self, setpoint_pa: float) -> None:
        self.setpoint_pa = setpoint_pa
        self.loop.set_setpoint(setpoint_pa)

    def run(self, duration_s: float) -> PressureRig:
        for _ in range(round(duration_s / self.period_s)):
            self.step()
        return self

    def step(self, sample_times_s: np.ndarray | None = None) -> Sample:
        """One sample period: the valve applies the command due now, the plant moves, the loop reads. The
        plant states at ``sample_times_s`` (within the period, sorted) are kept in ``rows``."""
        self.applied = self._pending.popleft()
        inputs = PlantInputs(cam_speed_command_rad_s=2.0 * math.pi * self.cam_hz, valve_command=self.applied)
        self.t_s += self.period_s
        inside = np.asarray([] if sample_times_s is None else sample_times_s, dtype=float)
        times = np.append(np.clip(inside, self.model.t_s, self.t_s), self.t_s)
        states = self.model.advance(self.t_s, inputs, times)
        self.rows, row = states[:-1], states[-1]
        reading = self.transducer.measure(row[PT1])
        self.last_reading_pa = math.nan if reading is None else reading
        if reading is None:
            self._pending.append(0.0 if self.loop.on_silence(math.inf, 0.0) is not None else self.applied)
        else:
            step = self.loop.on_reading(self.t_s, reading, applied=self.applied)
            self._pending.append(step.valve_command)
        sample = Sample(
            self.t_s,
            0.5 * (row[PT1] + row[PT2]),
            0.5 * (row[TT1] + row[TT2]),
            self.loop.gas.temperature_k(),
            self.applied,
        )
        self.samples.append(sample)
        return sample

    def cam_speed_rad_s(self) -> float:
        return float(self.model.state[OMEGA])

    def gas_temperature_ratio(self) -> float:
        """T / T0 of the tank gas now (the truth)."""
        return float(0.5 * (self.model.state[TT1] + self.model.state[TT2]) / self.plant.air_temperature_k)
