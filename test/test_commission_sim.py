"""`airdamper commission --sim --yes` end to end, once (the sim at twice real time; every assertion is on
plant-time results): a rig presented under shuffled anonymous pty names with unnamed LVDT boards, LVDT gain
and offset errors of a few percent and a transducer offset of tens of kPa that only the sim knows, and a
stiffer spring with a narrower capillary than nominal (the symptom rig: it resonates above the cam at the
starting pressure, so tune must find it). The run must end with every node on the right board,
the calibration within 0.1 % / 20 um / 1 kPa of the truth, a tuned pressure whose true peak is within 1 % of
the best reachable one, and a verification curve within 0.5 % of the truth; a rerun resumes (all done)."""

from __future__ import annotations

import json
import os
import random
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import VENV_BIN

from airdamper_rig.estimation.curve import read_curve_csv
from airdamper_rig.estimation.identification import rig_frf
from airdamper_rig.model import optima
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.sensors import LvdtSensor, LvdtSensorConfig
from airdamper_rig.model.tuning import predict

pytestmark = [pytest.mark.integration, pytest.mark.slow]
WINDOW = (101325.0, 600000.0)  # pressure_controller's pressure window (config/rig.yaml)
# issue 29's symptom rig (config/sim_narrow_capillary_rig.yaml): at the 2 bar start its resonance (7.4 Hz)
# is above the cam's 6 Hz, so commission's `tune` (no --lambda, no --identify-pa) must find it first
CI_SEED = 7218  # a drawn rig whose whole commissioning was checked (docs/commissioning.md)
PLANT = {"spring_rate_n_per_m": 1515.6, "system_damping_ratio": 0.10, "pipe_diameter_m": 0.0016}
LSB_M = 50e-3 / 4096


def truths(seed: int) -> dict[str, float]:
    """What the sim hides from the host, drawn from the issue's ranges."""
    rng = random.Random(seed)

    def sign() -> float:
        return rng.choice((-1.0, 1.0))

    return {
        "lvdt_base_gain": 1.0 + sign() * rng.uniform(0.02, 0.04),
        "lvdt_sprung_gain": 1.0 + sign() * rng.uniform(0.02, 0.04),
        "lvdt_base_offset_m": sign() * rng.uniform(0.2e-3, 0.8e-3),
        "lvdt_sprung_offset_m": sign() * rng.uniform(0.2e-3, 0.8e-3),
        "pressure_offset_pa": sign() * rng.uniform(20e3, 40e3),
    }


def local_slope(gain: float, offset_m: float) -> float:
    """The true LVDT's output per metre of core travel at rest (its gain and the nonlinearity's slope
    there), from the sim's sensor model with the noise off: the world the calibration measures."""
    sensor = LvdtSensor(LvdtSensorConfig(noise_rms_m=0.0, bandwidth_hz=0.0, gain=gain, offset_m=offset_m),
                        np.random.default_rng(0))  # fmt: skip
    return (sensor.measure(1.0, 1e-4) - sensor.measure(2.0, -1e-4)) / 2e-4


@pytest.mark.timeout(2400)
def test_commission_finds_calibrates_identifies_and_tunes_an_anonymous_rig(
    ros_domain: int, tmp_path: Path
) -> None:
    # a fixed rig in CI (seed 8549 once stopped on its first fill on a loaded machine: not yet understood);
    # AIRDAMPER_COMMISSION_SEED=random draws one, any number picks that rig
    chosen = os.environ.get("AIRDAMPER_COMMISSION_SEED") or str(CI_SEED)
    seed = random.SystemRandom().randrange(1, 10_000) if chosen == "random" else int(chosen)
    hidden = truths(seed)
    truth_file = tmp_path / "truth.yaml"
    sim = {"anonymous_ports": True, "named_boards": False, "seed": seed, **hidden, "plant": PLANT}
    truth_file.write_text(yaml.safe_dump({"sim_plant": {"ros__parameters": sim}}))
    folder = tmp_path / "commission"
    command = [
        str(VENV_BIN / "airdamper"), "commission", str(folder), "--sim", "--yes", "--params", str(truth_file),
        "--real-time-factor", "2", "--no-record", "--verify-points", "3",
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=2300)
    assert done.returncode == 0, f"seed {seed}\n" + done.stdout[-4000:] + done.stderr[-8000:]

    # every node on the right board: sim_plant's own log says which link is which board
    log = (folder / "tune" / "logs" / "sim_plant.log").read_text()
    board_of_link = {Path(port).name: board for board, port in re.findall(r"board (\w+) on (\S+) \(", log)}
    ports = yaml.safe_load((folder / "ports.yaml").read_text())
    expected = {"cam_motor": "cam_motor", "lvdt_base": "lvdt_base", "lvdt_sprung": "lvdt_sprung",
                "pressure_controller": "pressure"}  # fmt: skip
    for node, board in expected.items():
        link = Path(ports[node]["ros__parameters"]["port"]).name
        assert link.startswith("ttyUSB") and board_of_link[link] == board, (node, link, board_of_link)

    # the calibration within 0.1 % / 20 um of the LVDTs' truth and 1 kPa of the transducer's
    calibration = yaml.safe_load((folder / "calibration.yaml").read_text())
    errors = {}
    for node in ("lvdt_base", "lvdt_sprung"):
        values = calibration[node]["ros__parameters"]
        slope = local_slope(hidden[f"{node}_gain"], hidden[f"{node}_offset_m"])
        true_offset = -hidden[f"{node}_offset_m"] / slope
        errors[f"{node} gain %"] = 100 * (values["meters_per_count"] / (LSB_M / slope) - 1)
        errors[f"{node} offset um"] = 1e6 * (values["offset_m"] - true_offset)
        assert values["meters_per_count"] == pytest.approx(LSB_M / slope, rel=1e-3), (node, seed)
        assert values["offset_m"] == pytest.approx(true_offset, abs=20e-6), (node, seed)
    zero = calibration["pressure_controller"]["ros__parameters"]["zero_pa"]
    errors["zero Pa"] = zero - (125e3 + hidden["pressure_offset_pa"])
    assert zero == pytest.approx(125e3 + hidden["pressure_offset_pa"], abs=1000.0), seed

    # the tuned pressure's true peak within 1 % of the best reachable
    true_rig = RigGeometry().replace(**PLANT)
    best = optima.best_pressure(true_rig, *WINDOW, criterion="hinf", model="physical")
    summary = json.loads((folder / "tune.json").read_text())
    chosen = summary["pressure_pa"]
    errors["tuned peak excess"] = predict(true_rig, chosen).peak_mt1 / best.peak_mt1 - 1
    assert predict(true_rig, chosen).peak_mt1 <= 1.01 * best.peak_mt1, (chosen, best.pressure_pa, seed)
    scans = summary["identification"]["scans"]
    assert scans[0]["where"] == "above" and scans[0]["pressure_pa"] == pytest.approx(2e5, rel=0.01)
    assert any(s["inside"] for s in summary["identification"]["sweeps"])

    # the verification curve within 0.5 % of the truth at its rows' measured pressures
    rows = read_curve_csv(folder / "tune" / "verify" / "curve.csv")
    assert len(rows) == 3
    for row in rows:
        true_mt1 = float(abs(rig_frf(true_rig, row["frequency_hz"], row["pressure_pa"])))
        errors[f"verify {row['frequency_hz']:.3f} Hz %"] = 100 * (row["mt1"] / true_mt1 - 1)
        assert row["mt1"] == pytest.approx(true_mt1, rel=5e-3), (row, seed)
    print(f"seed {seed}: " + ", ".join(f"{k} {v:+.3g}" for k, v in errors.items()))  # the record, with -s

    for name in ("boards.json", "check.json", "check-calibrated.json", "fit.json", "fit.png", "tune.png",
                 "tuned.yaml", "verify.json", "report.md", "run.json"):  # fmt: skip
        assert (folder / name).is_file(), name
    report = (folder / "report.md").read_text()
    assert "## Calibration" in report and "airdamper up --sim" in report and "tuned.yaml" in report
    assert json.loads((folder / "run.json").read_text())["boards"]["lvdt_sprung"]["kind"] == "lvdt"

    again = subprocess.run(command, capture_output=True, text=True, timeout=300)  # a rerun: nothing left
    assert again.returncode == 0 and again.stderr.count("done in an earlier run") == 6, again.stderr[-2000:]
