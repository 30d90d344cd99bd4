"""Tuning on the identified rig (model/tuning.py): the chosen pressure against the true optimum, the
controller's nominal-terms command, the verification band and the measured peak."""

from __future__ import annotations

import numpy as np
import pytest
from test_identification import FREQUENCIES_HZ, NOMINAL, STIFF

from airdamper_rig.estimation.identification import fit_curves, synthetic_curve
from airdamper_rig.model import damper, optima
from airdamper_rig.model.tuning import (
    commanded_zeta_a,
    measured_peak,
    plan_tuning,
    predict,
    verification_frequencies,
)

WINDOW = (101325.0, 600000.0)
# rigs whose optimum is interior to the window and far from the nominal geometry's choice (at an edge)
TUNING_RIGS = {
    "hinf": NOMINAL.replace(**STIFF, pipe_diameter_m=1.8e-3),  # optimum 226 kPa; nominal picks 101 kPa
    "lambda1": NOMINAL.replace(**STIFF, pipe_diameter_m=2.1e-3),  # optimum 128 kPa; nominal picks 600 kPa
}


def criterion_value(prediction, criterion: str) -> float:
    return prediction.peak_mt1 if criterion == "hinf" else prediction.mt1_at_lambda1


@pytest.mark.parametrize("criterion", ["hinf", "lambda1"])
def test_chosen_pressure_is_within_half_a_percent_of_the_best_true_peak(criterion: str) -> None:
    rig = TUNING_RIGS[criterion]
    best = optima.best_pressure(rig, *WINDOW, criterion=criterion, model="physical")
    assert not best.at_window_edge
    nominal_choice = optima.best_pressure(NOMINAL, *WINDOW, criterion=criterion, model="physical")
    assert nominal_choice.at_window_edge and abs(np.log(nominal_choice.pressure_pa / best.pressure_pa)) > 0.5
    optimum = criterion_value(predict(rig, best.pressure_pa), criterion)
    naive = criterion_value(predict(rig, nominal_choice.pressure_pa), criterion)
    assert naive > 1.05 * optimum  # the nominal choice costs more than 5 %: the test can tell
    rng = np.random.default_rng(5)
    for pressures in ((2e5,), (2e5, 3.5e5)):
        for _ in range(10):
            result = fit_curves([synthetic_curve(rig, p, FREQUENCIES_HZ, rng) for p in pressures], NOMINAL)
            plan = plan_tuning(result.geometry, NOMINAL, *WINDOW, 2e5, criterion=criterion)
            achieved = criterion_value(predict(rig, plan.chosen.pressure_pa), criterion)
            assert achieved <= 1.005 * optimum
            assert plan.objective(plan.chosen) <= plan.objective(plan.start)


def test_commanded_zeta_a_makes_the_nominal_controller_hold_the_chosen_pressure() -> None:
    for pressure in (WINDOW[0], 1.5e5, 2.26e5, WINDOW[1]):
        target = commanded_zeta_a(NOMINAL, pressure, *WINDOW)
        controller = damper.plan_pressure_target(NOMINAL, target, *WINDOW)  # what pressure_controller does
        assert controller.reachable, controller.reason
        assert controller.pressure_pa == pytest.approx(pressure, rel=1e-8)


def test_verification_band_centres_on_the_predicted_peak() -> None:
    rig = TUNING_RIGS["hinf"]
    plan = plan_tuning(rig, NOMINAL, *WINDOW, 2e5, criterion="hinf")
    f = verification_frequencies(plan, count=5, span=0.08)
    assert f[2] == pytest.approx(plan.chosen.peak_frequency_hz)
    assert f[0] == pytest.approx(0.92 * f[2]) and f[-1] == pytest.approx(1.08 * f[2])
    assert max(verification_frequencies(plan, count=5, span=0.08, max_frequency_hz=f[3])) == f[3]
    with pytest.raises(ValueError):
        verification_frequencies(plan, count=0)


def test_measured_peak_interpolates_between_points_and_says_when_it_cannot() -> None:
    f = np.linspace(2.0, 4.0, 9)
    mt1 = 2.0 - 0.5 * (f - 3.1) ** 2
    peak = measured_peak(f[::-1], mt1[::-1])
    assert peak.interior and peak.frequency_hz == pytest.approx(3.1) and peak.mt1 == pytest.approx(2.0)
    assert peak.largest_point_frequency_hz == 3.0
    edge = measured_peak(f[:4], mt1[:4])
    assert not edge.interior and edge.frequency_hz == f[3]


def test_unknown_criterion_is_refused() -> None:
    with pytest.raises(ValueError, match="criterion"):
        plan_tuning(NOMINAL, NOMINAL, *WINDOW, 2e5, criterion="peak")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--criterion", "hinf", "--identify-pa", "2e5,x"],
            "--identify-pa must be comma-separated pressures",
        ),
        (["--criterion", "hinf", "--lambda", "1:0:0.1"], "--lambda"),
        (["--criterion", "hinf", "--verify-points", "0"], "--verify-points must be >= 1"),
        (["--criterion", "peak"], "invalid choice: 'peak'"),
    ],
)
def test_tune_refuses_bad_arguments_with_one_line(tmp_path, args: list[str], message: str) -> None:
    import subprocess
    import sys
    from pathlib import Path

    proc = subprocess.run(
        [str(Path(sys.executable).parent / "airdamper"), "tune", *args, "--out", str(tmp_path / "t")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "t" / "logs").exists()  # no graph was started
