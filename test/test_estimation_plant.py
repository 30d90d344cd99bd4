"""Issue 5 item 4 (estimator part): the pipeline on the physical plant ODE lands within 1% of the
three-element theory at the operating point each point reports (no ROS: the plant and the pipeline only)."""

from __future__ import annotations

import math

import numpy as np

from airdamper_rig.estimation.pipeline import EstimatorConfig, TransmissibilityPipeline
from airdamper_rig.estimation.synthetic import LVDT_LSB_M
from airdamper_rig.model.damper import k_at_pressure, pressure_for_zeta_a, zeta_a_at_pressure
from airdamper_rig.model.frf import frf_three_element
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.plant import X1, Plant, PlantConfig, PlantInputs

RATE_HZ = 250.0


def _lvdt(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    """7 um rms noise and 12-bit quantisation."""
    return np.round((x + rng.normal(0.0, 7e-6, x.size)) / LVDT_LSB_M) * LVDT_LSB_M


def test_short_sweep_on_the_physical_plant_is_within_one_percent_of_theory() -> None:
    geometry = RigGeometry()
    plant = Plant(
        PlantConfig(geometry=geometry), initial_pressure_pa=float(pressure_for_zeta_a(geometry, 0.30))
    )
    pipe = TransmissibilityPipeline(
        EstimatorConfig(natural_frequency_hz=geometry.natural_frequency_hz), geometry
    )
    rng = np.random.default_rng(11)
    lambdas = [0.8, 1.0, 1.15, 1.4]
    points, t = [], 0.0
    for i, lam in enumerate(lambdas):
        w = 2.0 * math.pi * lam * geometry.natural_frequency_hz
        inputs = PlantInputs(cam_speed_command_rad_s=w)  # the motor lag ramps the cam to the new speed
        deadline = t + 40.0
        while len(points) <= i and t < deadline:
            k = np.arange(1, 26)
            tu = t + k / RATE_HZ  # base board
            tx = t + 1.7e-3 + k / (RATE_HZ * (1.0 + 50e-6))  # sprung board: own rate and sample instants
            both = np.sort(np.concatenate([tu, tx]))
            states = plant.advance(both[-1], inputs, both)
            idx_u, idx_x = np.searchsorted(both, tu), np.searchsorted(both, tx)
            pipe.add_base(tu, _lvdt(rng, plant.base_position_m(states[idx_u])))
            pipe.add_sprung(tx, _lvdt(rng, states[idx_x, X1]))
            pipe.add_cam(tu[::5], states[idx_u[::5], 9])
            pipe.add_operating_point(float(both[-1]), pressure_pa=float(plant.operating_pressure_pa()))
            points += pipe.poll()
            t = float(both[-1])
    assert [round(p.lambda_, 2) for p in points] == lambdas
    for p in points:
        k, zeta_a = (
            float(k_at_pressure(geometry, p.pressure_pa)),
            float(zeta_a_at_pressure(geometry, p.pressure_pa)),
        )
        h = frf_three_element(p.lambda_, k, zeta_a, geometry.system_damping_ratio, geometry.tank_volume_ratio)
        assert abs(p.mt1 / abs(h) - 1.0) < 0.01, (p, abs(h))
        assert abs(p.phase_deg - math.degrees(np.angle(h))) < 1.0, (p, h)
        assert p.steady == 1.0 and p.converged == 1.0
