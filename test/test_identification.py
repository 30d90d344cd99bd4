"""Identification of the rig from measured curves (estimation/identification.py): accuracy on rigs that differ
from nominal, 95 % interval coverage by Monte Carlo, identifiability checks and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from airdamper_rig.estimation.identification import (
    DEFAULT_FREE,
    JOINT_FREE,
    PARAMETERS,
    IdentificationError,
    MeasuredCurve,
    check_experiment,
    curve_from_rows,
    fit_curves,
    model_curve,
    rig_frf,
    rig_parameters,
    synthetic_curve,
)
from airdamper_rig.model import damper
from airdamper_rig.model.geometry import RigGeometry

NOMINAL = RigGeometry()
SWEEP_LAMBDAS = (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.3, 1.4, 1.6, 1.8, 2.0)
FREQUENCIES_HZ = np.array(SWEEP_LAMBDAS) * NOMINAL.natural_frequency_hz  # the default sweep, nominal lambda
STIFF = {"spring_rate_n_per_m": 1515.6, "system_damping_ratio": 0.10}  # spring +56 %: f1 25 % above nominal
RIGS = {
    "spring +56 %, zeta1 0.10": NOMINAL.replace(**STIFF),
    "... and a 2.7 mm capillary": NOMINAL.replace(**STIFF, pipe_diameter_m=2.7e-3),
    "... and a 1.8 mm capillary": NOMINAL.replace(**STIFF, pipe_diameter_m=1.8e-3),
}
GOALS = {"natural_frequency_hz": 0.005, "system_damping_ratio": 0.05, "k": 0.03, "zeta_a": 0.03}


truth = rig_parameters


def exact_curve(geometry: RigGeometry, pressure_pa: float) -> MeasuredCurve:
    return model_curve(geometry, pressure_pa, FREQUENCIES_HZ)


@pytest.mark.parametrize("name", RIGS)
def test_noise_free_curve_gives_back_the_true_rig(name: str) -> None:
    rig = RIGS[name]
    result = fit_curves([exact_curve(rig, 2e5)], NOMINAL)
    assert result.free == DEFAULT_FREE
    assert result.chi2 < 1e-8
    for parameter, value in truth(rig, 2e5).items():
        assert result.parameters[parameter].value == pytest.approx(value, rel=1e-6), parameter
    assert result.implied["spring_rate_n_per_m"].value == pytest.approx(rig.spring_rate_n_per_m, rel=1e-6)
    assert result.implied["pipe_diameter_m"].value == pytest.approx(rig.pipe_diameter_m, rel=1e-6)


@pytest.mark.parametrize(
    ("name", "pressures"),
    [(name, pressures) for name in RIGS for pressures in ((2e5,), (2e5, 3.5e5))],
)
def test_noisy_curves_meet_the_accuracy_goals(name: str, pressures: tuple[float, ...]) -> None:
    """f1 within 0.5 %, zeta1 within 5 %, k and zeta_a within 3 % at 0.03 % noise, 20 curves each. Exception,
    by physics: on the 1.8 mm rig the dashpot is ten times c1, so a joint fit that also frees k pins zeta1 to
    only 2.6 % (1 std); there the error must stay within 4 std instead."""
    rig = RIGS[name]
    rng = np.random.default_rng(12)
    for _ in range(20):
        result = fit_curves([synthetic_curve(rig, p, FREQUENCIES_HZ, rng) for p in pressures], NOMINAL)
        for parameter, value in truth(rig, 2e5).items():
            estimate = result.parameters[parameter]
            tolerance = GOALS[parameter] * value
            if "1.8 mm" in name and len(pressures) > 1 and parameter == "system_damping_ratio":
                tolerance = 4.0 * estimate.std
            assert abs(estimate.value - value) <= tolerance, (parameter, estimate)


def test_jacobian_intervals_cover_95_percent_by_monte_carlo() -> None:
    """1000 synthetic curves (deterministic seed): every parameter's 95 % interval holds the truth 93-97 %,
    and the normalised errors have unit spread (the Jacobian std is the real one)."""
    rig = RIGS["... and a 2.7 mm capillary"]
    true = truth(rig, 2e5)
    rng = np.random.default_rng(2026)
    z = {name: [] for name in PARAMETERS}
    for _ in range(1000):
        result = fit_curves([synthetic_curve(rig, 2e5, FREQUENCIES_HZ, rng)], NOMINAL)
        for name in PARAMETERS:
            e = result.parameters[name]
            z[name].append((e.value - true[name]) / e.std)
    for name in PARAMETERS:
        errors = np.array(z[name])
        coverage = float(np.mean(np.abs(errors) <= 1.959963984540054))
        assert 0.93 <= coverage <= 0.97, (name, coverage)
        assert 0.9 < float(np.std(errors)) < 1.1, name


def test_joint_fit_intervals_cover_95_percent() -> None:
    rig = RIGS["spring +56 %, zeta1 0.10"]
    true = truth(rig, 2e5)
    rng = np.random.default_rng(7)
    hits = dict.fromkeys(PARAMETERS, 0)
    runs = 400
    for _ in range(runs):
        curves = [synthetic_curve(rig, p, FREQUENCIES_HZ, rng) for p in (2e5, 3.5e5)]
        result = fit_curves(curves, NOMINAL)
        assert result.free == JOINT_FREE
        for name in PARAMETERS:
            lo, hi = result.parameters[name].ci95
            hits[name] += lo <= true[name] <= hi
    for name, count in hits.items():
        assert 0.93 <= count / runs <= 0.97, (name, count / runs)


def test_all_four_free_on_one_curve_is_refused_as_singular() -> None:
    curve = exact_curve(RIGS["spring +56 %, zeta1 0.10"], 2e5)
    with pytest.raises(IdentificationError, match="singular") as info:
        fit_curves([curve], NOMINAL, free=PARAMETERS)
    message = str(info.value)
    assert "\n" not in message
    for name in ("natural_frequency_hz", "system_damping_ratio", "k"):
        assert name in message
    assert "zeta_a," not in message  # the dashpot is determined: not named as part of the singular set


def test_fixed_parameters_keep_their_nominal_values() -> None:
    rig = RIGS["spring +56 %, zeta1 0.10"]
    result = fit_curves([exact_curve(rig, 2e5)], NOMINAL, free=["natural_frequency_hz", "zeta_a"])
    assert result.parameters["system_damping_ratio"].value == NOMINAL.system_damping_ratio
    assert result.parameters["system_damping_ratio"].std == 0.0
    assert result.covariance_scaled and result.chi2_per_dof > 10  # the nominal zeta1 cannot explain it
    with pytest.raises(IdentificationError, match="ran system_damping_ratio off to 0 or infinity") as info:
        fit_curves([exact_curve(rig, 2e5)], NOMINAL, free=["system_damping_ratio", "zeta_a"])
    assert "with natural_frequency_hz fixed; free more parameters" in str(info.value)


def test_a_planned_experiment_is_checked_before_measuring() -> None:
    assert check_experiment(FREQUENCIES_HZ, [2e5], NOMINAL) == DEFAULT_FREE
    assert check_experiment(FREQUENCIES_HZ, [2e5, 3.5e5], NOMINAL) == JOINT_FREE
    assert check_experiment(FREQUENCIES_HZ[:7], [2e5], NOMINAL) == DEFAULT_FREE  # the truth may peak later
    with pytest.raises(IdentificationError, match="singular"):
        check_experiment(FREQUENCIES_HZ, [2e5], NOMINAL, free=PARAMETERS)
    with pytest.raises(IdentificationError, match="too few points"):
        check_experiment(FREQUENCIES_HZ[:3], [2e5], NOMINAL)


def test_curves_at_two_pressures_separate_k_from_the_natural_frequency() -> None:
    rig = RIGS["spring +56 %, zeta1 0.10"]
    result = fit_curves([exact_curve(rig, 2e5), exact_curve(rig, 3.5e5)], NOMINAL)
    assert "k" in result.free and result.parameters["k"].free
    assert result.parameters["k"].std / result.parameters["k"].value < 2e-3
    assert [c.k.value for c in result.curves] == pytest.approx([truth(rig, p)["k"] for p in (2e5, 3.5e5)])
    assert result.curves[1].zeta_a.value == pytest.approx(truth(rig, 3.5e5)["zeta_a"], rel=1e-6)


def test_a_different_air_spring_is_found_by_a_joint_fit_and_kept_in_the_identified_geometry() -> None:
    """Half-isothermal air (n = 1.2): k_a is 14 % below the geometry's; joint curves identify it, and the
    identified geometry reproduces the fitted model at any pressure."""
    rig = NOMINAL.replace(polytropic_index=1.2, system_damping_ratio=0.09)
    result = fit_curves([exact_curve(rig, 2e5), exact_curve(rig, 4e5)], NOMINAL)
    assert result.implied["air_spring_ratio"].value == pytest.approx(1.2 / 1.4, rel=1e-5)
    assert any("air spring" in line for line in result.findings())
    for p in (1.5e5, 3e5, 5.5e5):
        assert rig_frf(result.geometry, FREQUENCIES_HZ, p) == pytest.approx(rig_frf(rig, FREQUENCIES_HZ, p))


def test_the_papers_25_percent_shift_is_reported_with_the_spring_rate_it_implies() -> None:
    rig = RIGS["spring +56 %, zeta1 0.10"]
    result = fit_curves([synthetic_curve(rig, 2e5, FREQUENCIES_HZ, np.random.default_rng(3))], NOMINAL)
    findings = result.findings()
    assert "25.0 % above nominal" in findings[0]
    assert "spring rate is 151" in findings[0] and "not 970 N/m" in findings[0]
    assert any("resonance" in line and "above the nominal model" in line for line in findings)
    assert result.implied["spring_rate_n_per_m"].value == pytest.approx(1515.6, rel=2e-3)


def test_a_nominal_rig_is_said_to_agree_with_nominal() -> None:
    result = fit_curves([synthetic_curve(NOMINAL, 2e5, FREQUENCIES_HZ, np.random.default_rng(4))], NOMINAL)
    assert result.findings() == ["the rig agrees with the nominal geometry within the uncertainties"]


def test_paper_model_fits_a_maxwell_rig() -> None:
    rig = RIGS["... and a 2.7 mm capillary"]
    h = rig_frf(rig, FREQUENCIES_HZ, 2e5, model="paper")
    curve = exact_curve(rig, 2e5)
    curve = MeasuredCurve(
        curve.frequency_hz, np.abs(h), np.degrees(np.angle(h)), 3e-4 * np.abs(h), curve.phase_std_deg,
        curve.pressure_pa, curve.frequency_std_hz,
    )  # fmt: skip
    result = fit_curves([curve], NOMINAL, model="paper")
    for name, value in truth(rig, 2e5).items():
        assert result.parameters[name].value == pytest.approx(value, rel=1e-6)


def test_frequency_uncertainty_widens_the_intervals() -> None:
    curve = exact_curve(RIGS["spring +56 %, zeta1 0.10"], 2e5)
    sharp = fit_curves([curve], NOMINAL)
    blurred = MeasuredCurve(*(getattr(curve, f) for f in ("frequency_hz", "mt1", "phase_deg", "mt1_std",
                                                          "phase_std_deg", "pressure_pa")),
                            frequency_std_hz=np.full(curve.size, 2e-3))  # fmt: skip
    wide = fit_curves([blurred], NOMINAL)
    assert wide.parameters["system_damping_ratio"].std > 1.2 * sharp.parameters["system_damping_ratio"].std


def test_too_few_points_get_one_clear_line() -> None:
    rig = RIGS["spring +56 %, zeta1 0.10"]
    curve = synthetic_curve(rig, 2e5, FREQUENCIES_HZ[:4], np.random.default_rng(0), label="run/curve.csv")
    with pytest.raises(IdentificationError) as info:
        fit_curves([curve], NOMINAL)
    assert str(info.value).startswith("run/curve.csv: too few points: 4 usable")
    assert "\n" not in str(info.value)


NARROW = NOMINAL.replace(**STIFF, pipe_diameter_m=1.6e-3)  # resonance at 7.4 Hz at 2 bar: above the cam


@pytest.mark.parametrize(
    ("rig", "frequencies", "rel_std"),
    [
        (RIGS["spring +56 %, zeta1 0.10"], FREQUENCIES_HZ[:9], 3e-4),  # below its 3.3 Hz resonance
        (RIGS["spring +56 %, zeta1 0.10"], np.linspace(3.6, 5.5, 6), 3e-4),  # above it
        (NARROW, np.geomspace(1.24, 6.0, 8), 2e-3),  # the coarse scan of `tune` on a rig beyond the cam
    ],
)
def test_a_curve_without_its_peak_is_fitted_on_its_flank_with_honest_intervals(
    rig: RigGeometry, frequencies: np.ndarray, rel_std: float
) -> None:
    rng = np.random.default_rng(21)
    true = truth(rig, 2e5)
    inside = dict.fromkeys(DEFAULT_FREE, 0)
    trials = 120
    for _ in range(trials):
        curve = synthetic_curve(rig, 2e5, frequencies, rng, mt1_rel_std=rel_std, label="flank")
        result = fit_curves([curve], NOMINAL)
        for name in DEFAULT_FREE:
            lo, hi = result.parameters[name].ci95
            inside[name] += lo <= true[name] <= hi
    for name, hits in inside.items():  # 95 %: 114 of 120 expected, 106 is 3 sigma low
        assert hits >= 106, (name, hits)
    assert any("no curve crosses its resonance" in line for line in result.findings())


def test_bad_free_names_and_models_are_refused() -> None:
    curve = exact_curve(NOMINAL, 2e5)
    for free in (["f1"], [], ["zeta_a", "zeta_a"]):
        with pytest.raises(IdentificationError, match="free parameters must be"):
            fit_curves([curve], NOMINAL, free=free)
    with pytest.raises(IdentificationError, match="model must be"):
        fit_curves([curve], NOMINAL, model="maxwell")


def test_curve_rows_keep_usable_points_and_find_the_pressure() -> None:
    k_nominal = float(damper.k_at_pressure(NOMINAL, 2.5e5))
    rows = [
        {"frequency_hz": 2.0, "lambda": 0.8, "mt1": 1.5, "phase_deg": -10.0, "mt1_std": 3e-4, "k": k_nominal},
        {"frequency_hz": 2.5, "lambda": 1.0, "mt1": 2.0, "phase_deg": -30.0, "mt1_std": 4e-4,
         "pressure_pa": 2.4e5, "phase_std_deg": 0.02},
        {"frequency_hz": 3.0, "lambda": 1.2, "mt1": math.nan, "phase_deg": -50.0, "mt1_std": 4e-4},
        {"frequency_hz": 3.5, "lambda": 1.4, "mt1": 1.0, "phase_deg": -60.0, "mt1_std": 0.0},
    ]  # fmt: skip
    curve = curve_from_rows(rows, NOMINAL)
    assert curve.size == 2
    assert curve.pressure_pa.tolist() == pytest.approx([2.5e5, 2.4e5])
    assert curve.phase_std_deg[0] == pytest.approx(math.degrees(3e-4 / 1.5))
    assert curve.phase_std_deg[1] == 0.02
    assert curve_from_rows(rows, NOMINAL, pressure_pa=3e5).pressure_pa.tolist() == [3e5, 3e5]
    with pytest.raises(IdentificationError, match="without an operating pressure"):
        curve_from_rows([{k: v for k, v in rows[0].items() if k != "k"}], NOMINAL)


def warm_rows(rig: RigGeometry, pressure_pa: float, temperature_ratios: np.ndarray) -> list[dict[str, float]]:
    """The rows of a sweep measured while the tank gas relaxes (T/T0 per row): the true rig's warm-tank FRF,
    and the k and zeta_a the pressure controller reports with the nominal geometry at that gas temperature."""
    from airdamper_rig.model.thermal import warm_operating_point, warm_tank_frf

    true = damper.damper_properties(rig, pressure_pa)
    reported = damper.damper_properties(NOMINAL, pressure_pa)
    rows = []
    for f, ratio in zip(FREQUENCIES_HZ, temperature_ratios, strict=True):
        lam = f / rig.natural_frequency_hz
        h = complex(
            warm_tank_frf(
                lam, float(true.k), float(true.zeta_a), rig.system_damping_ratio, rig.tank_volume_ratio, ratio
            )
        )
        k, zeta_a = warm_operating_point(float(reported.k), float(reported.zeta_a), float(ratio))
        rows.append(
            {"frequency_hz": float(f), "mt1": abs(h), "phase_deg": math.degrees(math.atan2(h.imag, h.real)),
             "mt1_std": 3e-4 * abs(h), "pressure_pa": pressure_pa, "k": k, "zeta_a": zeta_a}
        )  # fmt: skip
    return rows


def test_rows_measured_while_the_gas_relaxes_fit_the_true_rig_with_their_spring_factors() -> None:
    """After 1.2 -> 3.5 bar the tank gas starts 20 % warm and relaxes during the sweep (tau 40 s, about 6 s
    a point): each row's k over the nominal k at its pressure is its spring factor, and with it the fit gives
    back the true rig as if the gas had been at the wall; without it the air spring comes out stiff."""
    rig = RIGS["... and a 2.7 mm capillary"]
    ratios = 1.0 + 0.2 * np.exp(-6.0 * np.arange(FREQUENCIES_HZ.size) / 40.0)
    warm = curve_from_rows(warm_rows(rig, 3.5e5, ratios), NOMINAL)
    assert warm.spring_factors == pytest.approx(0.5 * (1.0 + ratios), rel=1e-9)  # rows in frequency order
    curves = [exact_curve(rig, 2e5), warm]
    result = fit_curves(curves, NOMINAL)
    assert result.chi2 < 1e-8
    for parameter, value in truth(rig, 2e5).items():
        assert result.parameters[parameter].value == pytest.approx(value, rel=1e-6), parameter
    blind = MeasuredCurve(**{**warm.__dict__, "spring_factor": None})
    wrong = fit_curves([curves[0], blind], NOMINAL)
    assert wrong.chi2_per_dof > 10.0
    assert abs(wrong.parameters["k"].value / truth(rig, 2e5)["k"] - 1.0) > 0.005


def test_a_spring_factor_no_gas_temperature_explains_counts_as_one() -> None:
    """k of another geometry (a row whose k is twice the nominal at its pressure) is not a warm tank."""
    k = float(damper.k_at_pressure(NOMINAL, 2e5))
    row = {"frequency_hz": 2.0, "mt1": 1.5, "phase_deg": -10.0, "mt1_std": 3e-4, "pressure_pa": 2e5}
    assert curve_from_rows([{**row, "k": 1.1 * k}], NOMINAL).spring_factors.tolist() == pytest.approx([1.1])
    assert curve_from_rows([{**row, "k": 2.0 * k}], NOMINAL).spring_factors.tolist() == [1.0]
    assert curve_from_rows([row], NOMINAL).spring_factors.tolist() == [1.0]
