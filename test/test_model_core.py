"""Core damper equations and FRFs against docs/physics.md's verified numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from airdamper_rig.model import damper, frf
from airdamper_rig.model.geometry import RigGeometry

GEOM = RigGeometry()


def test_geometry_numbers_match_physics_md() -> None:
    assert GEOM.piston_area_m2 == pytest.approx(6.213e-4, rel=1e-3)
    assert GEOM.cylinder_volume_m3 == pytest.approx(9.32e-6, rel=1e-3)
    assert GEOM.natural_frequency_rad_s == pytest.approx(15.572, rel=1e-4)
    assert GEOM.natural_frequency_hz == pytest.approx(2.478, rel=1e-3)
    assert GEOM.system_damping_n_s_per_m == pytest.approx(16.57, rel=1e-3)
    assert damper.q1_coefficient(GEOM) == pytest.approx(4.18e-10, rel=2e-3)


def test_default_rig_reaches_the_highlighted_point() -> None:
    props = damper.damper_properties(GEOM, 2.0e5)
    assert float(props.k) == pytest.approx(0.4, abs=0.005)
    assert float(props.zeta_a) == pytest.approx(0.33, abs=0.005)


def test_zeta_a_definitions_agree() -> None:
    p = np.array([101325.0, 2e5, 6e5])
    props = damper.damper_properties(GEOM, p)
    eq9 = props.q1 * GEOM.pipe_length_m / GEOM.pipe_diameter_m**4 / np.sqrt(props.pi_over_nt_pa)
    np.testing.assert_allclose(props.zeta_a, eq9, rtol=1e-12)
    np.testing.assert_allclose(props.zeta_a * np.sqrt(props.k), props.q2, rtol=1e-12)
    np.testing.assert_allclose(props.alpha, 2 * np.sqrt(props.k) * props.zeta_a, rtol=1e-12)


def test_inversion_round_trip() -> None:
    zeta = np.array([0.2, 0.33, 0.45])
    p = damper.pressure_for_zeta_a(GEOM, zeta)
    np.testing.assert_allclose(damper.zeta_a_at_pressure(GEOM, p), zeta, rtol=1e-12)
    np.testing.assert_allclose(damper.k_at_pressure(GEOM, p), damper.k_for_zeta_a(GEOM, zeta), rtol=1e-12)


def test_plan_refuses_unreachable_and_nan_with_reason() -> None:
    bad = damper.plan_pressure_target(GEOM, 0.05, 101325.0, 6e5)
    assert not bad.reachable
    assert "needs pressure" in bad.reason and "reachable zeta_a" in bad.reason
    nan = damper.plan_pressure_target(GEOM, math.nan, 101325.0, 6e5)
    assert not nan.reachable and "finite" in nan.reason
    ok = damper.plan_pressure_target(GEOM, 0.33, 101325.0, 6e5)
    assert ok.reachable and ok.pressure_pa == pytest.approx(198973, rel=1e-4)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("sprung_mass_kg", 0.0),
        ("pipe_diameter_m", -1e-3),
        ("system_damping_ratio", -0.1),
        ("sprung_mass_kg", math.nan),
    ],
)
def test_bad_geometry_names_the_parameter(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        GEOM.replace(**{field: value})


def test_bad_pressure_names_the_parameter() -> None:
    with pytest.raises(ValueError, match="pressure_pa"):
        damper.damper_properties(GEOM, 0.0)


def test_corrected_eq15_equals_complex_frf() -> None:
    lam = np.linspace(0.0, 4.0, 401)
    for k, zeta_a in [(0.025, 0.06), (0.4, 0.33), (0.9, 0.614)]:
        np.testing.assert_allclose(
            frf.mt1_eq15_corrected(lam, k, zeta_a, 0.133),
            np.abs(frf.frf_maxwell(lam, k, zeta_a, 0.133)),
            rtol=1e-12,
        )


def test_case1_peak_matches_physics_md() -> None:
    lam = np.linspace(0.5, 1.5, 200001)
    mag = np.abs(frf.frf_case1(lam, 0.133))
    assert mag.max() == pytest.approx(3.921, abs=1e-3)
    assert lam[mag.argmax()] == pytest.approx(0.983, abs=1e-3)


def test_three_element_tends_to_maxwell_of_cylinder_spring_as_tank_grows() -> None:
    # At fixed pressure the tank spring k = K_c / Nt vanishes as Nt grows: the device becomes the Maxwell
    # element of the cylinder spring K_c and the dashpot (docs/physics.md, and the discrepancy it implies).
    lam = np.linspace(0.1, 3.0, 50)
    kc, c_a_alpha = 2.0, 0.5  # cylinder spring and dashpot alpha in k1 units, held fixed
    for nt in [1e3, 1e5]:
        k = kc / nt
        zeta_a = c_a_alpha / (2 * np.sqrt(k))
        three = frf.frf_three_element(lam, k, zeta_a, 0.133, nt)
        maxwell = frf.frf_maxwell(lam, kc, c_a_alpha / (2 * np.sqrt(kc)), 0.133)
        err = np.max(np.abs(three - maxwell))
        assert err < 10.0 / nt


def test_pressure_scaling_equals_the_design_equations() -> None:
    scaling = damper.PressureScaling.of(GEOM)
    for pressure_pa in (1.01325e5, 2e5, 3.5e5, 6e5, 1.9e6):
        props = damper.damper_properties(GEOM, pressure_pa)
        assert scaling.k(pressure_pa) == pytest.approx(float(props.k), rel=1e-13)
        assert scaling.zeta_a(pressure_pa) == pytest.approx(float(props.zeta_a), rel=1e-13)
