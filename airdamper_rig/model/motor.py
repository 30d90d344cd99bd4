"""The cam's drive as the lab would buy it (pure, SI): a brushed DC gearmotor on a PWM H-bridge, the cam shaft
with its flywheel, friction, and the load the cam feels from the base it lifts.

Armature: L di/dt = V - R i - k N w, V = duty x supply (a sign-magnitude H-bridge; at duty 0 it shorts the
motor, e.g. the Cytron MD10C: the motor brakes on its own back-EMF). The PWM (7.8 kHz) is far faster than
L / R (0.6 ms), so the duty is averaged. Shaft (at the cam, w the cam's speed):
J(theta) w' = eta N k i - b w - T_c tanh(w / W_SMOOTH) - T_load,
with J = N^2 J_rotor + J_cam + m_b U^2 cos^2(theta) (the base's mass moves with the cam) and the load from
the follower, T_load = U cos(theta) [W + m1 x1'' - m_b U sin(theta) w^2]: the cam lifts the weight W of the
base and the sprung mass, and accelerates both (the suspension's force on the base is m1 x1'' plus the
sprung mass's weight). The weight alone puts a once-per-revolution torque of W U (0.088 N m) on the cam,
which is why the shaft carries a flywheel (docs/sim_plant.md, "Cam drive").

The plant integrates these equations (model/plant_kernel.py) when a board drives the H-bridge (the cam motor
firmware); the emulated board stays an ideal speed-controlled drive (a first-order lag).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from airdamper_rig.model.geometry import check_non_negative, check_positive
from airdamper_rig.parameters import ParameterSpec, ParameterTable

GRAVITY_M_S2 = 9.80665
W_SMOOTH_RAD_S = 0.05  # Coulomb friction as T_c tanh(w / W_SMOOTH): full within a few 0.05 rad/s of rest


@dataclass(frozen=True)
class CamMotorConfig:
    """The cam drive's constants (SI).

    Where they come from: a 24 V brushed DC motor of the 60 W class (6000 rpm and 0.3 A without load, 15 A
    and 0.57 N m stalled, 1 mH) with a two-stage 12:1 planetary gearhead (80 %), as lab suppliers sell for
    12-24 V: 500 rpm (8 Hz with the friction) at the cam without load, so 6 Hz leaves the speed loop a
    quarter of the supply in reserve. The cam shaft carries a 160 mm x 40 mm steel flywheel (6.3 kg,
    0.02 kg m^2) beside the cam disc; friction is the gearhead's and the bearings' (the no-load current),
    the base platform (spring seat, cylinder, LVDT cores) weighs 2 kg.
    """

    supply_voltage_v: float = 24.0
    resistance_ohm: float = 1.6
    inductance_h: float = 1.0e-3
    torque_constant_nm_per_a: float = 0.0382  # = the back-EMF constant [V s/rad] in SI
    rotor_inertia_kg_m2: float = 3.0e-5
    gear_ratio: float = 12.0
    gear_efficiency: float = 0.8
    cam_inertia_kg_m2: float = 0.021  # cam disc, shaft and flywheel
    viscous_friction_nm_s_per_rad: float = 2.0e-3  # at the cam
    coulomb_friction_nm: float = 0.10  # at the cam
    base_mass_kg: float = 2.0  # what moves with the cam besides the sprung mass

    def __post_init__(self) -> None:
        for name in (
            "supply_voltage_v",
            "resistance_ohm",
            "inductance_h",
            "torque_constant_nm_per_a",
            "rotor_inertia_kg_m2",
            "gear_ratio",
            "cam_inertia_kg_m2",
        ):
            check_positive(name, getattr(self, name))
        for name in ("viscous_friction_nm_s_per_rad", "coulomb_friction_nm", "base_mass_kg"):
            check_non_negative(name, getattr(self, name))
        if not 0.0 < self.gear_efficiency <= 1.0:
            raise ValueError(f"gear_efficiency must be in (0, 1], got {self.gear_efficiency!r}")

    @property
    def shaft_inertia_kg_m2(self) -> float:
        """Inertia at the cam without the base: N^2 J_rotor + J_cam [kg m^2]."""
        return self.gear_ratio**2 * self.rotor_inertia_kg_m2 + self.cam_inertia_kg_m2

    @property
    def torque_per_amp_at_cam(self) -> float:
        """eta N k: cam torque per armature ampere [N m/A]."""
        return self.gear_efficiency * self.gear_ratio * self.torque_constant_nm_per_a

    def steady_speed_rad_s(self, duty: float, load_torque_nm: float = 0.0) -> float:
        """Cam speed [rad/s] at a steady duty (0..1) against a constant load at the cam (forward, w > 0):
        k N w = duty V - R i with eta N k i = b w + T_c + T_load (the tanh saturated)."""
        n, k = self.gear_ratio, self.torque_constant_nm_per_a
        torque = self.coulomb_friction_nm + load_torque_nm
        # duty V - R (b w + torque) / (eta N k) = k N w
        r_per = self.resistance_ohm / self.torque_per_amp_at_cam
        damping = k * n + r_per * self.viscous_friction_nm_s_per_rad
        return (duty * self.supply_voltage_v - r_per * torque) / damping

    def no_load_speed_hz(self) -> float:
        """Cam speed at full duty without load (friction only) [Hz]."""
        return self.steady_speed_rad_s(1.0) / (2.0 * math.pi)

    def mechanical_time_constant_s(self) -> float:
        """J R / (eta N^2 k^2 + R b): how fast the cam speed follows the duty alone [s]."""
        electrical_damping = self.torque_per_amp_at_cam * self.gear_ratio * self.torque_constant_nm_per_a
        damping = electrical_damping / self.resistance_ohm + self.viscous_friction_nm_s_per_rad
        return self.shaft_inertia_kg_m2 / damping


CAM_MOTOR_PARAMETERS = ParameterTable(
    ParameterSpec(name, description, minimum, maximum, read_only=True)
    for name, description, minimum, maximum in (
        ("supply_voltage_v", "cam motor H-bridge supply [V]", 1.0, 100.0),
        ("resistance_ohm", "cam motor armature resistance [Ohm]", 0.01, 100.0),
        ("inductance_h", "cam motor armature inductance [H]", 1e-5, 1.0),
        ("torque_constant_nm_per_a", "cam motor torque (= back-EMF) constant [N m/A]", 1e-3, 10.0),
        ("rotor_inertia_kg_m2", "cam motor rotor inertia [kg m^2]", 1e-8, 1.0),
        ("gear_ratio", "cam motor gearhead ratio (motor turns per cam turn) [-]", 1.0, 1000.0),
        ("gear_efficiency", "cam motor gearhead efficiency [-]", 0.05, 1.0),
        ("cam_inertia_kg_m2", "cam disc, shaft and flywheel inertia [kg m^2]", 1e-6, 10.0),
        ("viscous_friction_nm_s_per_rad", "cam drive viscous friction at the cam [N m s/rad]", 0.0, 10.0),
        ("coulomb_friction_nm", "cam drive Coulomb friction at the cam [N m]", 0.0, 10.0),
        ("base_mass_kg", "mass of the base platform the cam lifts [kg]", 0.0, 100.0),
    )
).mapped(name=lambda n: f"cam_motor_{n}")
"""sim_plant's ``cam_motor_<field>`` parameters of :class:`CamMotorConfig` (read-only)."""
