"""Points measured while the tank gas relaxes (plant time, no ROS): the pressure loop, the plant ODE, the
LVDTs and the estimator pipeline (sim/sweep_rig.py) measure from the moment 1.2 -> 3.5 bar has landed, the gas
still 16-20 % warm. Each point must agree with the physical theory at the operating point it reports (k and
zeta_a of the damper as it acted, from the controller's gas temperature observer); at the pressure alone,
the gas taken at the wall, the same points are many stds off."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from airdamper_rig.estimation.sweep_plan import matches, physical_mt1
from airdamper_rig.model.damper import k_at_pressure, zeta_a_at_pressure
from airdamper_rig.model.geometry import DEFAULT_GEOMETRY as GEOMETRY
from airdamper_rig.model.plant import PlantConfig
from airdamper_rig.model.thermal import operating_point_frf
from airdamper_rig.sim.pressure_rig import PressureRig
from airdamper_rig.sim.sweep_rig import MeasuredPoint, SweepRig

LAMBDAS = (1.2, 1.4, 0.9, 1.0)  # above resonance first: the most sensitive to the gas temperature
STROKE_M = 0.5e-3  # linear enough for the estimator's own accuracy to be the test


def sweep_after_a_fill(seed: int) -> tuple[float, list[MeasuredPoint]]:
    """(plant s from the target change to the landing, the points) of 1.2 -> 3.5 bar."""
    plant = replace(PlantConfig(), eccentricity_m=STROKE_M)
    rig = SweepRig(PressureRig(1.2e5, p0_pa=1.2e5, plant=plant, seed=seed), seed=seed)
    rig.run(3.0)
    changed = rig.t_s
    rig.pressure.set_setpoint(3.5e5)
    while rig.pressure.loop.steps.last is None:
        assert rig.t_s < changed + 30.0, "the pressure did not land"
        rig.step()
    landed, points = rig.t_s - changed, []
    for lam in LAMBDAS:
        rig.target_hz = lam * GEOMETRY.natural_frequency_hz
        deadline, got = rig.t_s + 30.0, None
        while got is None:
            assert rig.t_s < deadline, f"no point at lambda {lam}"
            got = next((m for m in rig.step() if matches(m.point.frequency_hz, rig.target_hz)), None)
        points.append(got)
    assert points[0].point.t_end_s - changed < 10.0  # the goal: the first point within 45 s
    return landed, points


def z_scores(measured: MeasuredPoint) -> tuple[float, float]:
    """(error in stds against the theory at the reported operating point, against that at the pressure
    with the gas at the wall)."""
    p = measured.point
    lam = p.frequency_hz / GEOMETRY.natural_frequency_hz
    theory = physical_mt1(
        {"lambda": lam, "k": p.k, "zeta_a": p.zeta_a, "pressure_pa": p.pressure_pa}, GEOMETRY
    )
    k0 = float(k_at_pressure(GEOMETRY, p.pressure_pa))
    z0 = float(zeta_a_at_pressure(GEOMETRY, p.pressure_pa))
    wall = float(
        np.abs(operating_point_frf(lam, k0, z0, GEOMETRY.system_damping_ratio, GEOMETRY.tank_volume_ratio))
    )
    return (p.mt1 - theory) / p.mt1_std, (p.mt1 - wall) / p.mt1_std


def test_points_measured_while_the_gas_relaxes_agree_with_the_theory_at_their_operating_point() -> None:
    z, z_wall = [], []
    for seed in range(3):
        landed, points = sweep_after_a_fill(seed)
        assert landed < 5.0, landed  # valve-limited about 3 s
        assert all(m.true_temperature_ratio > 1.15 for m in points)  # all measured in the relaxation
        for m in points:
            a, b = z_scores(m)
            z.append(a)
            z_wall.append(b)
    assert max(abs(v) for v in z) < 3.5, z
    assert float(np.mean(np.abs(z_wall))) > 5.0, z_wall
