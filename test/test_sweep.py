"""The main job end to end: the whole graph against the simulated plant, a short sweep, the curve.

Issue 5's acceptance: `airdamper sweep --sim --lambda 0.8,1.0,1.15,1.4 --zeta-a 0.30 --out DIR` lands within
1% of the physical three-element theory at every point, at the operating point each row reports.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from airdamper_rig.cli.sweep import parse_lambdas
from airdamper_rig.model import frf
from airdamper_rig.model.geometry import RigGeometry

VENV_BIN = Path(sys.executable).parent


def test_parse_lambdas_list_and_range() -> None:
    assert parse_lambdas("0.8,1.0, 1.15") == [0.8, 1.0, 1.15]
    assert parse_lambdas("0.5:0.8:0.1") == [0.5, 0.6, 0.7, 0.8]
    for bad in ["", "a,b", "1:0:0.1", "0.5:1:0", "nan", "-1"]:
        with pytest.raises(ValueError, match="lambda"):
            parse_lambdas(bad)


def test_sweep_refuses_bad_arguments_without_traceback(tmp_path: Path) -> None:
    proc = subprocess.run(
        [str(VENV_BIN / "airdamper"), "sweep", "--lambda", "x", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "--lambda" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sim_sweep_within_one_percent_of_physical_theory(ros_domain: int, tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            str(VENV_BIN / "airdamper"),
            "sweep",
            "--sim",
            "--lambda",
            "0.8,1.0,1.15,1.4",
            "--zeta-a",
            "0.30",
            "--real-time-factor",
            "2",  # not a timing test: the sim at twice real time (the graph keeps up, bench_graph)
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=840,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    for name in ["curve.csv", "curve.png", "params.yaml"]:
        assert (out / name).is_file(), name
    assert (out / "bag" / "metadata.yaml").is_file()
    with open(out / "curve.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    geom = RigGeometry()
    for row in rows:
        lam, k, zeta_a = float(row["lambda"]), float(row["k"]), float(row["zeta_a"])
        assert zeta_a == pytest.approx(0.30, rel=0.03)
        theory = float(
            np.abs(frf.frf_three_element(lam, k, zeta_a, geom.system_damping_ratio, geom.tank_volume_ratio))
        )
        assert float(row["mt1"]) == pytest.approx(theory, rel=0.01), row
