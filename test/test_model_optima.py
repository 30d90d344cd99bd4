"""Optima: Table 3 reproduced, closed form = numeric, H-infinity and fixed-geometry pressure optima."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from airdamper_rig.model import damper, frf, optima
from airdamper_rig.model.discrepancies import PAPER_TABLE3
from airdamper_rig.model.geometry import RigGeometry, geometry_from_params_file

ZETA1 = 0.133
GEOM = RigGeometry()
REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("k", optima.TABLE3_K)
def test_table3_mt1_min_to_three_decimals(k: float) -> None:
    assert round(float(optima.mt1_min_lambda1(k, ZETA1)), 3) == pytest.approx(PAPER_TABLE3[k][0], abs=1e-9)


def test_table3_vectorised_matches_scalar() -> None:
    ks = np.array(optima.TABLE3_K)
    vec = optima.zeta_a_opt_lambda1(ks, ZETA1)
    assert vec.shape == ks.shape
    np.testing.assert_allclose(vec, [float(optima.zeta_a_opt_lambda1(k, ZETA1)) for k in ks], rtol=1e-14)


@pytest.mark.parametrize("zeta1", [0.02, ZETA1, 0.4])
@pytest.mark.parametrize("k", [0.025, 0.2, 0.5, 0.9, 2.0])
def test_closed_form_equals_numeric_minimum(k: float, zeta1: float) -> None:
    closed = float(optima.zeta_a_opt_lambda1(k, zeta1))
    numeric = optima.zeta_a_opt_lambda1_numeric(k, zeta1)
    assert numeric == pytest.approx(closed, rel=1e-6)
    at_opt = abs(frf.frf_maxwell(1.0, k, closed, zeta1))
    for factor in (0.999, 1.001):
        assert abs(frf.frf_maxwell(1.0, k, closed * factor, zeta1)) > at_opt


@pytest.mark.parametrize(
    ("k", "model", "nt"),
    [
        (0.025, "paper", None),
        (0.4, "paper", None),
        (0.9, "paper", None),
        (0.4, "physical", 60.0),
        (0.1, "physical", 5.0),
    ],
)
def test_hinf_optimum_is_a_true_minimum_of_the_peak(k: float, model: str, nt: float | None) -> None:
    best = optima.hinf_optimum(k, ZETA1, model=model, tank_volume_ratio=nt)
    peak, lam = optima.peak_transmissibility(k, best.zeta_a_opt, ZETA1, model=model, tank_volume_ratio=nt)
    assert peak == pytest.approx(best.peak_mt1, rel=1e-12) and lam == pytest.approx(
        best.lambda_peak, abs=1e-6
    )
    # the reported peak is the maximum of the curve
    grid = np.linspace(0.0, 6.0, 60001)
    curve = np.abs(frf.frf_model(model, grid, k, best.zeta_a_opt, ZETA1, nt))
    assert curve.max() <= best.peak_mt1 * (1 + 1e-12)
    for factor in (0.999, 1.001, 0.9, 1.1):
        perturbed = optima.peak_transmissibility(
            k, best.zeta_a_opt * factor, ZETA1, model=model, tank_volume_ratio=nt
        )[0]
        assert perturbed > best.peak_mt1


@pytest.mark.parametrize("k", [0.1, 0.4, 0.9])
def test_hinf_without_system_damping_is_the_fixed_point_seed(k: float) -> None:
    # zeta1 = 0: every curve crosses one fixed point of height 1 + 2/k; the optimum peaks there.
    best = optima.hinf_optimum(k, 0.0)
    assert best.zeta_a_opt == pytest.approx(float(optima.hinf_seed_zeta_a(k)), rel=1e-6)
    assert best.peak_mt1 == pytest.approx(1.0 + 2.0 / k, rel=1e-8)


def test_lambda1_optimum_overdamps_at_large_k() -> None:
    # docs/physics.md: at k = 0.9 the lambda = 1 optimum peaks near lambda 1.29, ~20 % above the H-inf one.
    z1_opt = float(optima.zeta_a_opt_lambda1(0.9, ZETA1))
    peak, lam = optima.peak_transmissibility(0.9, z1_opt, ZETA1)
    best = optima.hinf_optimum(0.9, ZETA1)
    assert lam == pytest.approx(1.29, abs=0.01)
    assert peak / best.peak_mt1 == pytest.approx(1.20, abs=0.01)
    assert best.zeta_a_opt < z1_opt


def test_peak_search_reaches_the_stiff_cylinder_resonance() -> None:
    # Locked tank (huge zeta_a): physical device = cylinder spring Nt k, resonance at sqrt(1 + Nt k) > 6.
    k, nt = 0.4, 400.0
    peak, lam = optima.peak_transmissibility(k, 1e4, ZETA1, model="physical", tank_volume_ratio=nt)
    assert lam == pytest.approx(math.sqrt(1 + k * nt / (1 + 1 / nt)), rel=0.02)
    assert peak > 3.0


def test_best_pressure_interior_optimum_is_a_minimum() -> None:
    best = optima.best_pressure(GEOM, 1.0e3, 1.0e8, criterion="hinf", model="physical")
    assert not best.at_window_edge
    assert best.zeta_a * math.sqrt(best.k) == pytest.approx(damper.q2_coefficient(GEOM), rel=1e-9)
    for factor in (0.99, 1.01):
        props = damper.damper_properties(GEOM, best.pressure_pa * factor)
        peak = optima.peak_transmissibility(
            float(props.k),
            float(props.zeta_a),
            ZETA1,
            model="physical",
            tank_volume_ratio=GEOM.tank_volume_ratio,
        )[0]
        assert peak > best.peak_mt1


@pytest.mark.parametrize("criterion", optima.CRITERIA)
def test_best_pressure_paper_model_in_the_rig_window(criterion: str) -> None:
    # With the paper's model, alpha = c_a w1 / k1 is fixed by the pipe: more pressure always helps here.
    best = optima.best_pressure(GEOM, 101325.0, 6.0e5, criterion=criterion, model="paper")
    assert best.at_window_edge and best.pressure_pa == pytest.approx(6.0e5, rel=1e-6)
    grid = np.geomspace(101325.0, 6.0e5, 40)
    props = damper.damper_properties(GEOM, grid)
    if criterion == "lambda1":
        values = np.abs(frf.frf_maxwell(1.0, props.k, props.zeta_a, ZETA1))
        assert best.mt1_at_lambda1 <= values.min() + 1e-12
    else:
        values = [
            optima.peak_transmissibility(float(k), float(z), ZETA1)[0]
            for k, z in zip(props.k, props.zeta_a, strict=True)
        ]
        assert best.peak_mt1 <= min(values) + 1e-9


def test_best_pressure_single_point_window() -> None:
    best = optima.best_pressure(GEOM, 2.0e5, 2.0e5, criterion="lambda1")
    assert best.pressure_pa == pytest.approx(2.0e5) and best.k == pytest.approx(
        float(damper.k_at_pressure(GEOM, 2e5))
    )


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: optima.zeta_a_opt_lambda1(0.0, ZETA1), "k"),
        (lambda: optima.zeta_a_opt_lambda1(math.nan, ZETA1), "k"),
        (lambda: optima.zeta_a_opt_lambda1(0.4, -0.1), "zeta1"),
        (lambda: optima.hinf_optimum(-0.4, ZETA1), "k"),
        (lambda: optima.zeta_a_opt_lambda1_numeric(0.4, 0.0), "no minimum"),
        (lambda: optima.hinf_optimum(0.4, math.nan), "zeta1"),
        (lambda: optima.hinf_optimum(0.4, ZETA1, model="voigt"), "model"),
        (lambda: optima.hinf_optimum(0.4, ZETA1, model="physical"), "tank_volume_ratio"),
        (
            lambda: optima.hinf_optimum(0.4, ZETA1, model="physical", tank_volume_ratio=0.0),
            "tank_volume_ratio",
        ),
        (lambda: optima.peak_transmissibility(0.4, 0.0, ZETA1), "zeta_a"),
        (lambda: optima.peak_transmissibility(0.4, 0.3, ZETA1, lambda_max=-1.0), "lambda_max"),
        (lambda: optima.best_pressure(GEOM, 0.0, 6e5), "pressure_min_pa"),
        (lambda: optima.best_pressure(GEOM, 1e5, math.inf), "pressure_max_pa"),
        (lambda: optima.best_pressure(GEOM, 6e5, 1e5), "pressure_max_pa"),
        (lambda: optima.best_pressure(GEOM, 1e5, 6e5, criterion="rms"), "criterion"),
        (lambda: damper.design_point(GEOM, 0.0, 0.3), "k"),
        (lambda: damper.design_point(GEOM, 0.4, -0.3), "zeta_a"),
        (lambda: damper.design_point(GEOM, 0.4, 0.3, pipe_length_m=0.0), "pipe_length_m"),
        (lambda: damper.design_point(GEOM, 0.4, 0.3, pressure_pa=math.nan), "pressure_pa"),
        (lambda: frf.frf_model("maxwell", 1.0, 0.4, 0.3, ZETA1), "model"),
    ],
)
def test_bad_input_names_the_parameter(call, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        call()


def test_design_point_round_trip() -> None:
    k, zeta_a = 0.3, 0.25
    point = damper.design_point(GEOM, k, zeta_a)
    by_diameter = GEOM.replace(pipe_diameter_m=point.pipe_diameter_for_length_m)
    by_length = GEOM.replace(pipe_length_m=point.pipe_length_for_diameter_m)
    for geom in (by_diameter, by_length):
        props = damper.damper_properties(geom, point.pressure_pa)
        assert float(props.k) == pytest.approx(k, rel=1e-12)
        assert float(props.zeta_a) == pytest.approx(zeta_a, rel=1e-12)
        assert float(props.dashpot_n_s_per_m) == pytest.approx(point.dashpot_n_s_per_m, rel=1e-12)
    at_3bar = damper.design_point(GEOM, k, zeta_a, pressure_pa=3.0e5)
    geom = by_diameter.replace(tank_volume_ratio=at_3bar.tank_volume_ratio)
    assert float(damper.k_at_pressure(geom, 3.0e5)) == pytest.approx(k, rel=1e-12)


def test_design_point_finds_the_default_rig_pipe() -> None:
    point = damper.design_point(GEOM, 0.4, 0.33)
    assert point.pipe_diameter_for_length_m == pytest.approx(2.85e-3, rel=2e-3)
    assert point.pressure_pa == pytest.approx(2.0e5, rel=5e-3)


def test_geometry_from_params_file(tmp_path: Path) -> None:
    assert geometry_from_params_file(REPO / "config" / "rig.yaml") == GEOM
    custom = tmp_path / "p.yaml"
    custom.write_text(
        "/**:\n  ros__parameters:\n    pipe_length_m: 2.0\nx:\n  ros__parameters:\n    sprung_mass_kg: 5.0\n"
    )
    assert geometry_from_params_file(custom).pipe_length_m == 2.0
    assert geometry_from_params_file(custom, "x").sprung_mass_kg == 5.0
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    pipe_diameter_m: -1.0\n")
    with pytest.raises(ValueError, match="pipe_diameter_m"):
        geometry_from_params_file(bad)
    with pytest.raises(ValueError, match=r"missing\.yaml"):
        geometry_from_params_file(tmp_path / "missing.yaml")
    junk = tmp_path / "junk.yaml"
    junk.write_text("[1, 2")
    with pytest.raises(ValueError, match=r"junk\.yaml"):
        geometry_from_params_file(junk)
