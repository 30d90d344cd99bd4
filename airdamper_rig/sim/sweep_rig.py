"""A sweep on the plant ODE without ROS or boards (pure; plant time): the pressure rig (:mod:`.pressure_rig`)
plus the two LVDTs (model.sensors), the cam's ramped speed command (control.cam) and the transmissibility
pipeline fed as the estimator node feeds it (the raw pressure reading, and k and zeta_a the way the pressure
controller reports them: at the filtered pressure and the observed gas temperature). For the benchmarks and
tests of points measured while the tank gas relaxes after a pressure change: each point comes with the truth
of its window (operating pressure and gas temperature), so its error against the theory at the operating
point it reports and at the true one can both be taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from airdamper_rig.control.cam import CamSpeed
from airdamper_rig.estimation.curve import TransmissibilityPoint
from airdamper_rig.estimation.pipeline import EstimatorConfig, TransmissibilityPipeline
from airdamper_rig.model.damper import PressureScaling
from airdamper_rig.model.plant import OMEGA, X1
from airdamper_rig.model.sensors import LvdtSensor, LvdtSensorConfig
from airdamper_rig.model.thermal import warm_operating_point
from airdamper_rig.sim.pressure_rig import PressureRig

LVDT_LSB_M = 50e-3 / 4096  # the boards' 12-bit ADC over +-25 mm
TRUTH_KEPT = 12000  # readings of truth kept for the points' windows (2 minutes at 100 Hz)


@dataclass
class MeasuredPoint:
    """A point and the truth over its window: mean operating pressure [Pa] and gas temperature ratio."""

    point: TransmissibilityPoint
    true_pressure_pa: float
    true_temperature_ratio: float


@dataclass
class SweepRig:
    """See the module docstring. ``pressure`` is the pressure rig (its plant config sets the geometry)."""

    pressure: PressureRig
    lvdt_rate_hz: float = 250.0
    lvdt: LvdtSensorConfig = field(default_factory=LvdtSensorConfig)
    ramp_hz_per_s: float = 5.0
    estimator: EstimatorConfig | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        geometry = self.pressure.plant.geometry
        config = self.estimator or EstimatorConfig(natural_frequency_hz=geometry.natural_frequency_hz)
        self.pipeline = TransmissibilityPipeline(config, geometry)
        rng = np.random.default_rng([self.seed, 7])
        self._base, self._sprung = (LvdtSensor(self.lvdt, r) for r in rng.spawn(2))
        self._scaling = PressureScaling.of(geometry)
        self._cam = CamSpeed(self.ramp_hz_per_s)
        self.target_hz = 0.0
        self._next_lvdt_s = self.pressure.t_s + 1.0 / self.lvdt_rate_hz
        self._truth: list[tuple[float, float, float]] = []  # (t, operating pressure, gas temperature ratio)

    @property
    def t_s(self) -> float:
        return self.pressure.t_s

    def run(self, duration_s: float) -> list[MeasuredPoint]:
        """Advance ``duration_s`` of plant time; the points that came meanwhile."""
        points: list[MeasuredPoint] = []
        for _ in range(round(duration_s / self.pressure.period_s)):
            points += self.step()
        return points

    def step(self) -> list[MeasuredPoint]:
        rig = self.pressure
        rig.cam_hz, _ = self._cam.update(self.target_hz, rig.t_s)
        end = rig.t_s + rig.period_s
        count = max(0, math.floor((end - self._next_lvdt_s) * self.lvdt_rate_hz + 1e-9) + 1)
        times = self._next_lvdt_s + np.arange(count) / self.lvdt_rate_hz
        self._next_lvdt_s += count / self.lvdt_rate_hz
        sample = rig.step(times)
        self._feed_lvdts(times, rig.rows)
        self.pipeline.add_cam(np.array([rig.t_s]), np.array([rig.cam_speed_rad_s()]))
        self._feed_operating_point(rig)
        self._truth.append((rig.t_s, sample.pressure_pa, sample.gas_k / rig.plant.air_temperature_k))
        if len(self._truth) > TRUTH_KEPT:
            del self._truth[: len(self._truth) - TRUTH_KEPT]
        return [self._with_truth(p) for p in self.pipeline.poll()]

    def _feed_lvdts(self, times: np.ndarray, rows: np.ndarray) -> None:
        if not times.size:
            return
        base = self.pressure.model.base_position_m(rows)
        u = [
            self._quantised(self._base.measure(t, x))
            for t, x in zip(times.tolist(), base.tolist(), strict=True)
        ]
        x1 = [
            self._quantised(self._sprung.measure(t, x))
            for t, x in zip(times.tolist(), rows[:, X1].tolist(), strict=True)
        ]
        self.pipeline.add_base(times, np.array(u))
        self.pipeline.add_sprung(times, np.array(x1))

    @staticmethod
    def _quantised(position_m: float) -> float:
        return round(position_m / LVDT_LSB_M) * LVDT_LSB_M

    def _feed_operating_point(self, rig: PressureRig) -> None:
        """What the pressure controller publishes for this reading (nodes/pressure_controller.py)."""
        loop, reading = rig.loop, rig.last_reading_pa
        if not math.isfinite(reading) or loop.filter.value is None:
            return
        pressure = max(loop.filter.value, 1.0)
        ratio = loop.gas.temperature_ratio(pressure)
        k, zeta_a = warm_operating_point(self._scaling.k(pressure), self._scaling.zeta_a(pressure), ratio)
        self.pipeline.add_operating_point(rig.t_s, pressure_pa=reading, zeta_a=zeta_a, k=k)

    def _with_truth(self, point: TransmissibilityPoint) -> MeasuredPoint:
        truth = np.array([row for row in self._truth if point.t_start_s <= row[0] <= point.t_end_s])
        if not truth.size:
            return MeasuredPoint(point, math.nan, math.nan)
        return MeasuredPoint(point, float(truth[:, 1].mean()), float(truth[:, 2].mean()))

    def cam_speed_hz(self) -> float:
        return float(self.pressure.model.state[OMEGA]) / (2.0 * math.pi)
