"""The whole graph, sweep included, on the real firmware: `airdamper sweep --sim --firmware` with every board
of the sim plant its AVR image under simavr (lockstep with the plant: the cam's speed loop closes through the
plant's DC motor, the valve loop through the pressure image), within 0.2 % of the physical three-element
theory at the operating point each row reports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from test_firmware import built
from test_sweep import check_curve

from airdamper_rig.estimation.dwell import read_dwells_csv

VENV_BIN = Path(sys.executable).parent


@pytest.mark.integration
@pytest.mark.graph
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sim_sweep_on_all_firmware_boards_within_0_2_percent_of_theory(
    ros_domain: int, tmp_path: Path
) -> None:
    built()
    out = tmp_path / "run"
    proc = subprocess.run(
        [str(VENV_BIN / "airdamper"), "sweep", "--sim", "--firmware", "--lambda", "0.9,1.1,1.3",
         "--zeta-a", "0.33", "--real-time-factor", "2", "--no-record", "--out", str(out)],
        capture_output=True, text=True, timeout=840,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    plant_log = (out / "logs" / "sim_plant.log").read_text()
    for board, kind in (
        ("cam_motor", "FirmwareCamBoard"),
        ("lvdt_base", "FirmwareLvdtBoard"),
        ("lvdt_sprung", "FirmwareLvdtBoard"),
        ("pressure", "FirmwarePressureBoard"),
    ):
        assert f"board {board} on" in plant_log and f"({kind})" in plant_log, plant_log[-2000:]
    check_curve(out / "curve.csv", points=3, zeta_a=0.33, rel=0.002)
    dwells = read_dwells_csv(out / "dwells.csv")
    assert all(d.point for d in dwells), [d.reason for d in dwells]  # no dwell lost to the cam
