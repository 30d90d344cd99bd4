"""Identification against the simulated plant, as real processes over DDS: a sim_plant whose plant.*
geometry differs from nominal says so on /sim/ground_truth, and `airdamper sweep --sim` then
`airdamper fit` on such a rig finds its true f1, zeta1, k and zeta_a within the issue's goals."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest
import yaml
from conftest import VENV_BIN, wait_until

from airdamper_rig.estimation.identification import rig_parameters
from airdamper_rig.model.geometry import RigGeometry

pytestmark = [pytest.mark.integration, pytest.mark.graph]

NOMINAL = RigGeometry()
TRUE_PLANT = {"spring_rate_n_per_m": 1515.6, "system_damping_ratio": 0.10, "pipe_diameter_m": 0.0027}
# nominal lambda: the true resonance of this rig sits near 1.32 (25 % stiffer spring, smaller k)
LAMBDAS = "0.7,0.9,1.05,1.15,1.25,1.35,1.45,1.6,1.9"
GOALS = {"natural_frequency_hz": 0.005, "system_damping_ratio": 0.05, "k": 0.03, "zeta_a": 0.03}


def plant_params_file(tmp_path: Path, **plant: float) -> Path:
    path = tmp_path / "true_rig.yaml"
    path.write_text(yaml.safe_dump({"sim_plant": {"ros__parameters": {"plant": plant}}}))
    return path


def test_sim_plant_integrates_the_true_geometry_and_says_so(processes, ros_probe, tmp_path: Path) -> None:
    from sensor_msgs.msg import JointState

    params = plant_params_file(tmp_path, **TRUE_PLANT)
    truths = ros_probe.collect("/sim/ground_truth", JointState)
    processes.start(
        "sim_plant", "--ros-args", "--params-file", str(params), "-p", f"device_dir:={tmp_path / 'devices'}",
    )  # fmt: skip
    assert wait_until(lambda: len(truths) > 20, 60.0), processes.log("sim_plant")
    values = ros_probe.dump_parameters("/sim_plant", timeout_s=20.0)
    for name, value in TRUE_PLANT.items():
        assert values[f"plant.{name}"] == value
        assert values[name] == getattr(NOMINAL, name)  # the shared /** geometry stays nominal
    assert values["plant.tank_volume_ratio"] == NOMINAL.tank_volume_ratio  # default: the shared value
    last = truths[-1]
    named = dict(zip(last.name, last.position, strict=True))
    true = rig_parameters(NOMINAL.replace(**TRUE_PLANT), named["operating_pressure"])
    for name, ground_truth in (
        ("natural_frequency_hz", "natural_frequency"),
        ("system_damping_ratio", "system_damping_ratio"),
        ("k", "k"),
        ("zeta_a", "zeta_a"),
    ):
        assert named[ground_truth] == pytest.approx(true[name]), name


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_sweep_then_fit_identifies_a_rig_that_differs_from_nominal(ros_domain: int, tmp_path: Path) -> None:
    out = tmp_path / "run"
    params = plant_params_file(tmp_path, **TRUE_PLANT)
    sweep = [str(VENV_BIN / "airdamper"), "sweep", "--sim", "--params", str(params), "--lambda", LAMBDAS]
    # Identification precision (the default sweep stops at 2e-3). At 3e-4 zeta1's std is 1.9 % against its
    # 5 % goal (2.6 sigma); at 1.5e-4 it is 1.0 %, and at twice real time the sweep takes 80 s
    # (measured 2026-12-15: 10 sweeps at 3e-4, zeta1 within 2.7 %; 4 at 1.5e-4, within 1.3 %)
    sweep += ["--target-rel-std", "1.5e-4", "--real-time-factor", "2"]
    proc = subprocess.run(
        [*sweep, "--no-record", "--out", str(out)], capture_output=True, text=True, timeout=1100
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    with open(out / "curve.csv") as f:
        rows = list(csv.DictReader(f))
    for row in rows:  # the estimator keeps the nominal geometry: lambda = f / nominal f1
        assert float(row["frequency_hz"]) / float(row["lambda"]) == pytest.approx(
            NOMINAL.natural_frequency_hz
        )

    fit = subprocess.run(
        [str(VENV_BIN / "airdamper"), "fit", str(out / "curve.csv"), "--json", "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert fit.returncode == 0, fit.stderr
    result = json.loads(fit.stdout)
    true_rig = NOMINAL.replace(**TRUE_PLANT)
    truth = rig_parameters(true_rig, result["reference_pressure_pa"])
    report = {name: (result[name]["value"], result[name]["std"], value) for name, value in truth.items()}
    for name, (value, _, true) in report.items():
        assert value == pytest.approx(true, rel=GOALS[name]), report
    assert result["chi2_per_dof"] < 5.0, result["chi2_per_dof"]
    assert result["implied"]["spring_rate_n_per_m"]["value"] == pytest.approx(1515.6, rel=0.01)
    assert result["implied"]["pipe_diameter_m"]["value"] == pytest.approx(2.7e-3, rel=0.01)
    assert "25.0 % above nominal" in result["findings"][0]
    assert (out / "fit.png").is_file()
