"""`airdamper tune --sim` as a process: identification sweep, fit, pressure choice, command, verification,
on a simulated rig whose optimum is interior to the pressure window and far from the nominal choice."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from conftest import SIM_REAL_TIME_FACTOR, VENV_BIN
from test_identification_sim import plant_params_file

from airdamper_rig.model import optima
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.tuning import predict

pytestmark = [pytest.mark.integration, pytest.mark.graph]

NOMINAL = RigGeometry()
TRUE_PLANT = {"spring_rate_n_per_m": 1515.6, "system_damping_ratio": 0.10, "pipe_diameter_m": 0.0018}
WINDOW = (101325.0, 600000.0)  # pressure_controller's pressure_min_pa / pressure_max_pa in config/rig.yaml


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_tune_sim_chooses_a_pressure_within_half_a_percent_of_the_best(
    ros_domain: int, tmp_path: Path
) -> None:
    true_rig = NOMINAL.replace(**TRUE_PLANT)
    best = optima.best_pressure(true_rig, *WINDOW, criterion="hinf", model="physical")
    nominal_choice = optima.best_pressure(NOMINAL, *WINDOW, criterion="hinf", model="physical")
    assert not best.at_window_edge and nominal_choice.pressure_pa < 0.5 * best.pressure_pa

    out = tmp_path / "tune"
    params = plant_params_file(tmp_path, **TRUE_PLANT)
    proc = subprocess.run(
        [
            str(VENV_BIN / "airdamper"), "tune", "--sim", "--criterion", "hinf", "--params", str(params),
            "--identify-pa", "200000", "--lambda", "0.6,0.8,0.95,1.05,1.15,1.25,1.4,1.6,1.9",
            "--verify-points", "3", "--no-record", "--out", str(out),
            "--real-time-factor", str(SIM_REAL_TIME_FACTOR),  # not a timing test: plant time throughout
        ],
        capture_output=True, text=True, timeout=1400,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    summary = json.loads((out / "tune.json").read_text())
    chosen = predict(true_rig, summary["pressure_pa"])
    assert chosen.peak_mt1 <= 1.005 * best.peak_mt1, (summary["pressure_pa"], best.pressure_pa)
    assert predict(true_rig, nominal_choice.pressure_pa).peak_mt1 > 1.03 * best.peak_mt1  # it matters

    tuned = summary["tuned"]
    assert tuned["measured_peak"]["interior"], tuned
    assert tuned["measured_peak"]["mt1"] == pytest.approx(tuned["predicted_peak"]["mt1"], rel=0.01)
    assert summary["start"]["measured_peak"]["mt1"] == pytest.approx(
        summary["start"]["predicted_peak"]["mt1"], rel=0.01
    )
    identified = summary["identified"]
    assert identified["natural_frequency_hz"]["value"] == pytest.approx(
        true_rig.natural_frequency_hz, rel=0.005
    )
    assert identified["implied"]["pipe_diameter_m"]["value"] == pytest.approx(1.8e-3, rel=0.01)
    for name in ("tune.png", "fit.json", "fit.png", "identify-1/curve.csv", "verify/curve.csv"):
        assert (out / name).is_file(), name
    assert f"tuned (hinf): pressure {summary['pressure_pa']:.6g} Pa abs" in proc.stdout


@pytest.mark.timeout(300)
def test_tune_sim_refuses_an_identification_pressure_outside_the_window(
    ros_domain: int, tmp_path: Path
) -> None:
    proc = subprocess.run(
        [
            str(VENV_BIN / "airdamper"), "tune", "--sim", "--criterion", "lambda1",
            "--identify-pa", "200000,700000", "--no-record", "--out", str(tmp_path / "tune"),
        ],
        capture_output=True, text=True, timeout=280,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert (
        "airdamper tune: --identify-pa 700000 Pa outside the controller's window [101325, 600000]"
        in proc.stderr
    )
    assert not (tmp_path / "tune" / "identify-1").exists()  # refused before any sweep
