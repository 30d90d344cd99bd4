"""The whole graph, sweep included, on the real LVDT firmware: `airdamper sweep --sim` with the sim plant's
two LVDT boards run as the LVDT image under simavr (lockstep with the plant), within 0.2 % of the physical
three-element theory at the operating point each row reports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from test_firmware import built
from test_sweep import check_curve

VENV_BIN = Path(sys.executable).parent


@pytest.mark.integration
@pytest.mark.graph
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sim_sweep_on_firmware_lvdt_boards_within_0_2_percent_of_theory(
    ros_domain: int, tmp_path: Path
) -> None:
    built()
    params = tmp_path / "firmware_boards.yaml"
    params.write_text(
        yaml.safe_dump({"sim_plant": {"ros__parameters": {"firmware_boards": "lvdt_base,lvdt_sprung"}}})
    )
    out = tmp_path / "run"
    proc = subprocess.run(
        [str(VENV_BIN / "airdamper"), "sweep", "--sim", "--lambda", "0.9,1.1,1.3", "--zeta-a", "0.33",
         "--params", str(params), "--no-record", "--out", str(out)],
        capture_output=True, text=True, timeout=840,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    plant_log = (out / "logs" / "sim_plant.log").read_text()
    for board in ("lvdt_base", "lvdt_sprung"):
        assert f"board {board} on" in plant_log and "(FirmwareLvdtBoard)" in plant_log, plant_log[-2000:]
    check_curve(out / "curve.csv", points=3, zeta_a=0.33, rel=0.002)
