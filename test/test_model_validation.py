"""The paper's discrepancies: corrected values come from the model and match docs/physics.md's numbers."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from airdamper_rig.model import damper, frf, optima
from airdamper_rig.model.discrepancies import (
    PAPER_TABLE3,
    Discrepancy,
    known_discrepancies,
    printed_q2,
)
from airdamper_rig.model.geometry import RigGeometry

GEOM = RigGeometry()
EXPECTED_IDS = {
    "eq5_p1",
    "eq10_q2",
    "eq13",
    "eq15",
    "table3_zeta_a_opt",
    "table2",
    "table4",
    "table5",
    "table6",
    "experiment_natural_frequency",
    "unreachable_pipes",
    "maxwell_topology",
    "maxwell_limit_spring",
}


@pytest.fixture(scope="module")
def by_id() -> dict[str, Discrepancy]:
    items = known_discrepancies(GEOM)
    assert len({d.id for d in items}) == len(items)
    return {d.id: d for d in items}


def test_every_known_discrepancy_is_listed_with_text(by_id: dict[str, Discrepancy]) -> None:
    assert set(by_id) == EXPECTED_IDS
    for d in by_id.values():
        assert d.where and d.paper and d.correct and d.why
        assert d.paper != d.correct


def test_eq10_printed_q2_is_too_large_by_k1_over_pi(by_id: dict[str, Discrepancy]) -> None:
    ratio = by_id["eq10_q2"].values["ratio"]
    assert ratio == pytest.approx(GEOM.spring_rate_n_per_m / math.pi, rel=1e-12)
    assert by_id["eq10_q2"].values["correct_q2"] == pytest.approx(damper.q2_coefficient(GEOM), rel=1e-12)


def test_discrepancies_follow_the_geometry() -> None:
    longer = GEOM.replace(pipe_length_m=6.0)
    assert printed_q2(longer) == pytest.approx(2.0 * printed_q2(GEOM), rel=1e-12)
    moved = {d.id: d for d in known_discrepancies(longer)}
    assert moved["eq10_q2"].values["correct_q2"] == pytest.approx(
        2.0 * damper.q2_coefficient(GEOM), rel=1e-12
    )


def test_eq5_constant_implies_p1_of_one(by_id: dict[str, Discrepancy]) -> None:
    values = by_id["eq5_p1"].values
    assert values["implied_p1"] == pytest.approx(1.0, abs=1e-4)
    s = GEOM.piston_area_m2
    expected = (
        2
        * GEOM.polytropic_index
        * s
        / (GEOM.cylinder_height_m * GEOM.spring_rate_n_per_m * GEOM.cylinder_bore_m)
    )
    assert values["constant_for_table1"] == pytest.approx(expected, rel=1e-12)


def test_printed_eq15_is_wrong_and_corrected_eq15_is_the_frf() -> None:
    lam = np.linspace(0.2, 3.0, 50)
    exact = np.abs(frf.frf_maxwell(lam, 0.4, 0.33, 0.133))
    np.testing.assert_allclose(frf.mt1_eq15_corrected(lam, 0.4, 0.33, 0.133), exact, rtol=1e-12)
    assert np.max(np.abs(frf.mt1_eq15_printed(lam, 0.4, 0.33, 0.133) / exact - 1)) > 0.05
    # only the corrected form reproduces Table 3
    for k, (mt1_min, _) in PAPER_TABLE3.items():
        z = float(optima.zeta_a_opt_lambda1(k, 0.133))
        assert round(float(frf.mt1_eq15_corrected(1.0, k, z, 0.133)), 3) == pytest.approx(mt1_min)


def test_table3_exact_optima_for_large_k(by_id: dict[str, Discrepancy]) -> None:
    values = by_id["table3_zeta_a_opt"].values
    assert values["k"] == [0.5, 0.6, 0.7, 0.8, 0.9]
    np.testing.assert_allclose(values["zeta_a_opt"], [0.396, 0.454, 0.509, 0.563, 0.614], atol=5e-4)


def test_response_tables_against_physics_md(by_id: dict[str, Discrepancy]) -> None:
    t4, t5 = by_id["table4"].values, by_id["table5"].values
    assert t4["peak_mt1"] == pytest.approx(3.921, abs=5e-4) and t4["lambda_peak"] == pytest.approx(
        0.983, abs=5e-4
    )
    assert t5["peak_mt1"] == pytest.approx(3.079, abs=5e-4) and t5["lambda_peak"] == pytest.approx(
        1.025, abs=5e-4
    )
    t6 = by_id["table6"].values
    assert t6["mt1_at_lambda1"] == pytest.approx(2.538, abs=5e-4)
    assert t6["peak_mt1"] > t6["mt1_at_lambda1"] and t6["lambda_peak"] > 1.05
    ratios = by_id["experiment_natural_frequency"].values["frequency_ratio"]
    assert all(1.2 < r < 1.3 for r in ratios)
    t2 = by_id["table2"].values
    for paper, exact in zip(t2["paper_peak_mt1"], t2["peak_mt1"], strict=True):
        assert abs(paper - exact) > 0.05


def test_paper_pipes_are_unreachable(by_id: dict[str, Discrepancy]) -> None:
    values = by_id["unreachable_pipes"].values
    assert values["zeta_a_min"] == pytest.approx(0.41, abs=0.01)
    assert values["zeta_a_max"] == pytest.approx(11.1, abs=0.1)
    assert values["optimum_zeta_a_max"] < values["zeta_a_min"] * 1.6
    assert values["pipe_diameter_m_for_point"] == pytest.approx(2.85e-3, rel=2e-3)


def test_topology_and_maxwell_limit(by_id: dict[str, Discrepancy]) -> None:
    topo = by_id["maxwell_topology"].values
    assert topo["physical_peak_mt1"] < topo["paper_peak_mt1"] - 0.3
    limit = by_id["maxwell_limit_spring"].values
    assert limit["cylinder_spring_k"] == pytest.approx(GEOM.tank_volume_ratio * limit["k"], rel=1e-12)


def test_large_tank_at_fixed_pressure_is_maxwell_of_the_cylinder_spring() -> None:
    # From the geometry: as Nt grows at fixed pressure the three-element FRF tends to a Maxwell element
    # whose spring is K_c (not the vanishing tank spring k_a).
    lam = np.linspace(0.1, 3.0, 60)
    pressure, z1 = 2.0e5, GEOM.system_damping_ratio
    errors = []
    for nt in (1e2, 1e3, 1e4, 1e5):
        props = damper.damper_properties(GEOM.replace(tank_volume_ratio=nt), pressure)
        k, zeta_a = float(props.k), float(props.zeta_a)
        kc = float(props.cylinder_spring_n_per_m) / GEOM.spring_rate_n_per_m
        three = frf.frf_three_element(lam, k, zeta_a, z1, nt)
        maxwell_kc = frf.frf_maxwell(lam, kc, props.alpha / (2 * math.sqrt(kc)), z1)
        maxwell_ka = frf.frf_maxwell(lam, k, zeta_a, z1)
        errors.append(np.max(np.abs(three - maxwell_kc)))
    assert all(a > 5 * b for a, b in itertools.pairwise(errors)) and errors[-1] < 1e-3
    assert np.max(np.abs(three - maxwell_ka)) > 100 * errors[-1]
