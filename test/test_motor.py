"""The cam's DC gearmotor in the plant (pure): its steady state, its step response against an integration of
the textbook motor equations written here, the once-per-revolution load of the base, a jammed cam, and the
lab's motor reaching 6 Hz."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from airdamper_rig.model.motor import CAM_MOTOR_PARAMETERS, CamMotorConfig
from airdamper_rig.model.plant import IA, OMEGA, PLANT_PARAMETERS, Plant, PlantConfig, PlantInputs

G = 9.80665


def random_motor(rng: np.random.Generator) -> CamMotorConfig:
    """A gearmotor from catalogue-wide ranges (6-48 V, 0.2-5 Ohm, 3-50:1 ...)."""
    return CamMotorConfig(
        supply_voltage_v=float(rng.uniform(6.0, 48.0)),
        resistance_ohm=float(rng.uniform(0.2, 5.0)),
        inductance_h=float(rng.uniform(2e-4, 5e-3)),
        torque_constant_nm_per_a=float(rng.uniform(0.01, 0.2)),
        rotor_inertia_kg_m2=float(10 ** rng.uniform(-6, -4)),
        gear_ratio=float(rng.uniform(3.0, 50.0)),
        gear_efficiency=float(rng.uniform(0.5, 1.0)),
        cam_inertia_kg_m2=float(10 ** rng.uniform(-3, -1)),
        viscous_friction_nm_s_per_rad=float(rng.uniform(0.0, 5e-3)),
        coulomb_friction_nm=float(rng.uniform(0.0, 0.2)),
        base_mass_kg=float(rng.uniform(0.0, 5.0)),
    )


def textbook_speed(m: CamMotorConfig, duty: float, t: np.ndarray) -> np.ndarray:
    """Cam speed [rad/s] of the motor alone from rest (no cam load): L i' = d V - R i - k N w,
    J w' = eta N k i - b w - T_c tanh(w / 0.05), integrated by scipy's Radau."""
    inertia = m.gear_ratio**2 * m.rotor_inertia_kg_m2 + m.cam_inertia_kg_m2
    k, n = m.torque_constant_nm_per_a, m.gear_ratio

    def rates(_t: float, y: np.ndarray) -> list[float]:
        i, w = y
        friction = m.viscous_friction_nm_s_per_rad * w + m.coulomb_friction_nm * math.tanh(w / 0.05)
        return [
            (duty * m.supply_voltage_v - m.resistance_ohm * i - k * n * w) / m.inductance_h,
            (m.gear_efficiency * n * k * i - friction) / inertia,
        ]

    sol = solve_ivp(rates, (0.0, float(t[-1])), [0.0, 0.0], method="Radau", t_eval=t, rtol=1e-9, atol=1e-10)
    return np.asarray(sol.y[1])


@pytest.mark.parametrize("seed", range(6))
def test_bridge_driven_cam_follows_the_textbook_motor_equations(seed: int) -> None:
    rng = np.random.default_rng(seed)
    motor = random_motor(rng)
    duty = float(rng.uniform(0.2, 1.0))
    cfg = PlantConfig(eccentricity_m=1e-6, cam_motor=motor)  # no lever: the base puts no load on the cam
    plant = Plant(cfg, 2.0e5)
    t = np.linspace(0.0, 2.0, 201)
    rows = plant.advance(2.0, PlantInputs(bridge_duty=duty), t)
    expected = textbook_speed(motor, duty, t)
    scale = max(float(np.max(np.abs(expected))), 1e-3)
    assert np.max(np.abs(rows[:, OMEGA] - expected)) < 2e-4 * scale  # the 1 um lever: W U ripple


def test_steady_speed_and_current_balance_the_supply_and_the_friction() -> None:
    motor = CamMotorConfig()
    plant = Plant(PlantConfig(eccentricity_m=1e-6, cam_motor=motor), 2.0e5)
    for duty in (0.3, 0.6, 1.0):
        (row,) = plant.advance(plant.t_s + 3.0, PlantInputs(bridge_duty=duty), [plant.t_s + 3.0])
        w, i = row[OMEGA], row[IA]
        # the circuit: d V = R i + k N w; the shaft: eta N k i = b w + T_c (tanh saturated)
        k, n = motor.torque_constant_nm_per_a, motor.gear_ratio
        # (to 1e-3: the weight on the 1 um lever still ripples the torque by 6e-5 N m)
        assert duty * motor.supply_voltage_v == pytest.approx(motor.resistance_ohm * i + k * n * w, rel=1e-5)
        friction = motor.viscous_friction_nm_s_per_rad * w + motor.coulomb_friction_nm
        assert motor.gear_efficiency * n * k * i == pytest.approx(friction, rel=1e-3)
        assert w == pytest.approx(motor.steady_speed_rad_s(duty), rel=1e-4)


def test_the_base_weight_puts_a_once_per_revolution_ripple_on_the_cam() -> None:
    """At 1 Hz the sprung mass barely moves relative to the base (lambda 0.4): the load is the weight W of
    base and sprung mass on the lever U cos(theta), and the speed ripples by W U / |B + j w J| with the
    motor's electrical damping B = eta N^2 k^2 / R + b (the linearised shaft)."""
    motor = CamMotorConfig()
    cfg = PlantConfig(cam_motor=motor)
    plant = Plant(cfg, 2.0e5)
    k, n, w_1hz = motor.torque_constant_nm_per_a, motor.gear_ratio, 2 * math.pi
    current = (motor.viscous_friction_nm_s_per_rad * w_1hz + motor.coulomb_friction_nm) / (
        motor.gear_efficiency * n * k
    )
    duty = (k * n * w_1hz + motor.resistance_ohm * current) / motor.supply_voltage_v  # about 1 Hz
    plant.advance(4.0, PlantInputs(bridge_duty=duty))
    t = np.linspace(4.0, 8.0, 4001)
    rows = plant.advance(8.0, PlantInputs(bridge_duty=duty), t)
    w = rows[:, OMEGA]
    mean_w = float(np.mean(w))
    weight = (motor.base_mass_kg + cfg.geometry.sprung_mass_kg) * G
    damping = (
        motor.gear_efficiency * motor.gear_ratio**2 * motor.torque_constant_nm_per_a**2 / motor.resistance_ohm
        + motor.viscous_friction_nm_s_per_rad
    )
    inertia = motor.gear_ratio**2 * motor.rotor_inertia_kg_m2 + motor.cam_inertia_kg_m2
    expected = weight * cfg.eccentricity_m / abs(damping + 1j * mean_w * inertia)
    measured = 0.5 * float(np.max(w) - np.min(w))
    assert measured == pytest.approx(expected, rel=0.03)


def test_a_jammed_cam_stops_and_the_motor_draws_its_stall_current() -> None:
    motor = CamMotorConfig()
    plant = Plant(PlantConfig(cam_motor=motor), 2.0e5)
    plant.advance(2.0, PlantInputs(bridge_duty=0.5))
    (row,) = plant.advance(2.5, PlantInputs(bridge_duty=0.5, motor_stalled=True), [2.5])
    assert abs(row[OMEGA]) < 1e-3
    assert row[IA] == pytest.approx(0.5 * motor.supply_voltage_v / motor.resistance_ohm, rel=1e-3)


def test_the_lab_motor_reaches_6_hz_with_a_reserve_and_the_emulated_drive_has_no_current() -> None:
    motor = CamMotorConfig()
    assert 7.5 <= motor.no_load_speed_hz() <= 10.0
    six_hz = 2 * math.pi * 6.0
    assert motor.steady_speed_rad_s(0.8) > six_hz  # 6 Hz below 80 % duty, friction included
    assert motor.steady_speed_rad_s(1.0, load_torque_nm=0.1) > six_hz  # and against the weight's peak
    plant = Plant(PlantConfig(), 2.0e5)
    (row,) = plant.advance(1.0, PlantInputs(cam_speed_command_rad_s=six_hz), [1.0])
    assert row[IA] == 0.0
    for spec in CAM_MOTOR_PARAMETERS.values():
        assert spec.read_only and f"cam_motor.{spec.paths[0]}" in PLANT_PARAMETERS[spec.name].paths
    with pytest.raises(ValueError, match="gear_efficiency"):
        CamMotorConfig(gear_efficiency=1.5)
    with pytest.raises(ValueError, match="resistance_ohm"):
        CamMotorConfig(resistance_ohm=0.0)
