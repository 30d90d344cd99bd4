"""Pressure steps at the valve's limit and the tank gas temperature observer, closed around the plant ODE
(pure, no ROS, plant time). The truth is the plant: its full-opening transfer, its operating pressure (mean of
the tanks) and its tank gas temperature; the loop only sees the transducer's readings (model/sensors.py) and
the valve opening the board reports. The real world's spread is drawn: the valve's conductance 0.5-2x nominal
(the safety layer's range), the tanks' thermal time constant 20-60 s (docs/physics.md), the transducer's noise
100-400 Pa, a loop delay of 1-3 board samples."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from airdamper_rig.control.pressure_loop import LoopState, PressureControllerConfig
from airdamper_rig.control.pressure_safety import ValveModel
from airdamper_rig.control.pressure_steps import STEP_BAND
from airdamper_rig.control.valve_transfer import full_opening_transfer, plant_gain_pa_s
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.plant import PT1, PT2, TT1, TT2, Plant, PlantConfig, PlantInputs
from airdamper_rig.model.pneumatics import VALVE_CONDUCTANCE_M3_PER_S_PA
from airdamper_rig.model.sensors import PressureSensorConfig
from airdamper_rig.sim.pressure_rig import PressureRig

GEOM = RigGeometry()
VALVE = ValveModel.for_rig(GEOM)
PERIOD_S = 0.01


def plant_config(fill_scale: float = 1.0, vent_scale: float = 1.0, tau_s: float = 40.0) -> PlantConfig:
    c = VALVE_CONDUCTANCE_M3_PER_S_PA
    return PlantConfig(
        geometry=GEOM,
        fill_conductance_m3_per_s_pa=fill_scale * c,
        vent_conductance_m3_per_s_pa=vent_scale * c,
        thermal_time_constant_s=tau_s,
    )


def plant_full_opening(config: PlantConfig, p0: float, p1: float) -> tuple[float, float]:
    """(time [s], mean tank gas temperature [K]) of the plant itself at full opening from p0 until p1."""
    plant, command, t = Plant(config, p0), 1.0 if p1 > p0 else -1.0, 0.0
    while (p1 - float(plant.operating_pressure_pa())) * command > 0.0:
        t += 1e-3
        plant.advance(t, PlantInputs(valve_command=command))
    return t, 0.5 * (plant.state[TT1] + plant.state[TT2])


TRANSFERS = [(2.0e5, 2.41e5, 1.0), (1.2e5, 3.5e5, 0.6), (5.0e5, 1.1e5, 1.7), (3.5e5, 2.26e5, 1.0)]


@pytest.mark.parametrize(("p0", "p1", "scale"), TRANSFERS)
def test_full_opening_transfer_is_the_plants_own(p0: float, p1: float, scale: float) -> None:
    config = plant_config(scale, scale)
    t_plant, gas_plant = plant_full_opening(config, p0, p1)
    transfer = full_opening_transfer(VALVE, p0, p1, scale=scale, relaxation_per_s=1.0 / 40.0)
    assert transfer.time_s == pytest.approx(t_plant, rel=0.01, abs=2e-3)
    assert transfer.gas_k == pytest.approx(gas_plant, abs=0.5)


def test_plant_gain_is_the_plants_pressure_rate_per_opening() -> None:
    for p in (1.1e5, 2.0e5, 3.5e5, 5.0e5):
        plant = Plant(plant_config(), p)
        for command in (1.0, -0.5):
            rate = plant.derivative(plant.state, PlantInputs(valve_command=command))
            truth = 0.5 * (rate[PT1] + rate[PT2])
            model = math.copysign(plant_gain_pa_s(VALVE, p, command, 1.0, VALVE.temperature_k), command)
            assert model * abs(command) == pytest.approx(truth, rel=0.02), (p, command)
    assert plant_gain_pa_s(VALVE, VALVE.atmospheric_pressure_pa, -1.0, 1.0, 293.15) == 0.0  # nothing to vent


def step_report(rig: PressureRig, p1: float, duration_s: float) -> tuple[float, float]:
    """(time [s] from the setpoint change until the true pressure stays within STEP_BAND, overshoot as a
    fraction of the step) of a step from the rig's pressure now to ``p1``."""
    p0 = rig.samples[-1].pressure_pa
    start = len(rig.samples)
    rig.set_setpoint(p1)
    rig.run(duration_s)
    pressure = np.array([s.pressure_pa for s in rig.samples[start:]])
    outside = np.flatnonzero(np.abs(pressure - p1) > STEP_BAND * p1)
    settled = (outside[-1] + 1) * PERIOD_S if outside.size else 0.0
    overshoot = max(0.0, float(np.max((pressure - p1) * math.copysign(1.0, p1 - p0)))) / abs(p1 - p0)
    return settled, overshoot


def draw_rig(rng: np.random.Generator, p0: float, **extra: object) -> PressureRig:
    fill, vent = np.exp(rng.uniform(math.log(0.5), math.log(2.0), 2))
    return PressureRig(
        p0,
        p0_pa=p0,
        plant=plant_config(fill, vent, float(rng.uniform(20.0, 60.0))),
        sensor=PressureSensorConfig(noise_rms_pa=float(rng.uniform(100.0, 400.0))),
        delay_samples=int(rng.integers(1, 4)),
        seed=int(rng.integers(1 << 30)),
        **extra,  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("seed", range(6))
def test_steps_settle_within_1_5x_their_valve_limit_without_overshoot(seed: int) -> None:
    """Steps between 1.1 and 5 bar, either way, on a drawn rig whose valve the loop has not learned yet:
    within +-0.5 % in <= 1.5x the valve-limited time plus the loop's own sample and delay, overshoot <= 0.5 %
    of the step, no fault."""
    rng = np.random.default_rng(seed)
    p0, p1, p2 = rng.uniform(1.1e5, 5.0e5, 3)
    rig = draw_rig(rng, float(p0)).run(3.0)
    for target in (float(p1), float(p2)):
        p_from = rig.samples[-1].pressure_pa
        valve_s, _ = plant_full_opening(rig.plant, p_from, target)
        limit = valve_s + PERIOD_S * (1 + rig.delay_samples)
        settled, overshoot = step_report(rig, target, 3.0 * limit + 3.0)
        assert settled <= 1.5 * limit, (p_from, target, settled, limit)
        assert overshoot <= 0.005, (p_from, target, overshoot)
    assert rig.loop.faults == 0 and rig.loop.state is LoopState.CONTROL, rig.loop.fault_reason


def test_each_step_reports_its_time_beside_its_valve_limit() -> None:
    rig = PressureRig(2.0e5, p0_pa=2.0e5).run(3.0)
    settled, _ = step_report(rig, 3.5e5, 6.0)
    (record,) = rig.loop.take_settled_steps()
    assert record.settled_s == pytest.approx(settled, abs=2 * PERIOD_S)
    assert record.limit_s == pytest.approx(plant_full_opening(rig.plant, 2.0e5, 3.5e5)[0], rel=0.02)
    assert "valve-limited" in record.describe() and record.ratio < 1.5


@pytest.mark.parametrize("delay_samples", [1, 4, 12])
def test_the_loop_delay_is_measured_from_the_boards_applied_valve(delay_samples: int) -> None:
    rig = PressureRig(2.0e5, p0_pa=2.0e5, delay_samples=delay_samples).run(1.0)
    rig.set_setpoint(2.6e5)
    rig.run(3.0)
    assert rig.loop.delay.seconds == pytest.approx(delay_samples * PERIOD_S, abs=1e-9)
    assert rig.loop.faults == 0


@pytest.mark.parametrize("scale", [0.5, 0.8, 1.3, 2.0])
def test_the_valves_conductance_is_learned_from_its_transfers(scale: float) -> None:
    rig = PressureRig(2.0e5, p0_pa=2.0e5, plant=plant_config(scale, 1.0 / scale), seed=3).run(2.0)
    step_report(rig, 4.0e5, 6.0)
    step_report(rig, 1.5e5, 12.0)
    assert rig.loop.conductance.scale(1.0) == pytest.approx(scale, rel=0.01)
    assert rig.loop.conductance.scale(-1.0) == pytest.approx(1.0 / scale, rel=0.01)


def excess_errors(rig: PressureRig, after_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(true T/T0 - 1, observed - true) for the samples after ``after_s`` of the step."""
    t0 = rig.samples[-1].t_s
    start = len(rig.samples)
    rig.run(after_s + 40.0)
    kept = [s for s in rig.samples[start:] if s.t_s - t0 >= after_s]
    wall = rig.plant.air_temperature_k
    true = np.array([s.gas_k / wall - 1.0 for s in kept])
    return true, np.array([(s.observed_k - s.gas_k) / wall for s in kept])


@pytest.mark.parametrize("seed", range(5))
def test_the_gas_temperature_follows_the_plant_after_a_step(seed: int) -> None:
    """A drawn rig (valve unknown to the loop, thermal time constant 20-60 s) after a step: the observed
    excess within 5 % of the step's peak excess (and 1.5e-3) from the landing on, and the heat exchange's
    time constant identified within 10 %."""
    rng = np.random.default_rng(100 + seed)
    p0, p1 = rng.uniform(1.2e5, 5.0e5, 2)
    rig = draw_rig(rng, float(p0)).run(3.0)
    rig.set_setpoint(float(p1))
    true, error = excess_errors(rig, 5.0)
    assert np.max(np.abs(error)) <= max(0.05 * np.max(np.abs(true)), 1.5e-3), (p0, p1)
    identified = rig.loop.gas.relaxation
    assert identified.time_constant_s == pytest.approx(rig.plant.thermal_time_constant_s, rel=0.10)


def test_the_gas_temperature_counts_the_air_while_the_cam_breathes() -> None:
    """A running cam makes the capillaries breathe wall-temperature air into the tanks (the gas relaxes up
    to twice as fast): counting the valve's air needs no model of it."""
    rig = PressureRig(1.6e5, p0_pa=1.6e5, cam_hz=3.1, seed=2).run(3.0)
    rig.set_setpoint(4.6e5)
    true, error = excess_errors(rig, 5.0)
    assert true[0] > 0.15 and true[-1] < 0.6 * true[0]  # relaxing fast
    assert np.max(np.abs(error)) < 0.004


def test_at_rest_the_observer_is_at_the_wall_temperature_however_noisy_its_first_reading() -> None:
    rig = PressureRig(2.0e5, p0_pa=2.0e5, sensor=PressureSensorConfig(noise_rms_pa=400.0), seed=5).run(3.0)
    assert abs(rig.samples[-1].observed_k / rig.plant.air_temperature_k - 1.0) < 3e-4


def test_a_counting_error_does_not_outlive_the_slowest_heat_exchange() -> None:
    """The loop's valve model 8 % off (its learning held back): the count is wrong after the step, but the
    envelope of the slowest wall exchange brings the estimate back to the wall within minutes."""
    rig = PressureRig(2.0e5, p0_pa=2.0e5, plant=plant_config(1.08, 1.08), seed=1)
    rig.loop.conductance.low = rig.loop.conductance.high = 1.0  # it cannot learn the valve
    rig.run(2.0)
    rig.set_setpoint(4.5e5)
    rig.run(10.0)
    wall = rig.plant.air_temperature_k
    early = rig.samples[-1]
    assert abs(early.observed_k - early.gas_k) / wall > 0.005  # the count is off
    rig.run(400.0)
    late = rig.samples[-1]
    assert abs(late.observed_k - late.gas_k) / wall < 1.5e-3


def test_loop_settings_are_refused_with_their_name() -> None:
    config = PressureControllerConfig.for_rig(GEOM)
    with pytest.raises(ValueError, match="landing_time_s"):
        replace(config, landing_time_s=0.0)
    with pytest.raises(ValueError, match="time_constant_s"):
        replace(config, thermal=replace(config.thermal, time_constant_s=math.nan))
