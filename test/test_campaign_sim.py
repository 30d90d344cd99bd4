"""Issue 31 end to end: `airdamper campaign config/campaigns/paper.yaml --sim`, interrupted after its first
sweep and resumed, on the whole graph against the simulated plant at a higher real-time factor (every
assertion is in plant time or on the measurement). The no-damper sweep's bag shows the valve never opened."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from airdamper_rig.bag.reader import open_bag
from airdamper_rig.cdr import decode_float64
from airdamper_rig.estimation.dwell import read_dwells_csv
from airdamper_rig.estimation.frf_files import read_frf_uff
from airdamper_rig.model.damper import zeta_a_at_pressure
from airdamper_rig.model.geometry import DEFAULT_GEOMETRY

VENV_BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("01-case-i-no-damper", "02-case-ii-k-0-2-zeta-a-0-2", "03-case-iii-k-0-4-zeta-a-0-33")
RTF = "3"  # the graph keeps up at 3-5x on the shared 2-core machine (docs/performance.md)


def campaign(out: Path, *extra: str) -> list[str]:
    return [
        str(VENV_BIN / "airdamper"), "campaign", str(REPO / "config/campaigns/paper.yaml"), "--sim",
        "--real-time-factor", RTF, "--out", str(out), *extra,
    ]  # fmt: skip


def valve_commands(bag: Path) -> np.ndarray:
    with open_bag(bag) as reader:
        return decode_float64([raw for _, _, raw in reader.messages(["/damper/valve_command"])])


def controller_messages(bag: Path) -> set[str]:
    """The pressure controller's /diagnostics messages recorded in ``bag``."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    with open_bag(bag) as reader:
        arrays = [
            deserialize_message(raw, DiagnosticArray) for _, _, raw in reader.messages(["/diagnostics"])
        ]
    return {s.message for a in arrays for s in a.status if "pressure_controller" in s.name}


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_paper_campaign_interrupted_and_resumed_gives_the_paper_table(
    ros_domain: int, tmp_path: Path
) -> None:
    out = tmp_path / "paper"
    first = subprocess.Popen(campaign(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    stderr = first.stderr
    assert stderr is not None
    reader = threading.Thread(target=lambda: lines.extend(iter(stderr.readline, "")), daemon=True)
    reader.start()
    state = out / "campaign.json"
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline and first.poll() is None:  # until the first sweep is recorded
        if state.is_file() and json.loads(state.read_text())["finished"]:
            break
        time.sleep(0.5)
    assert first.poll() is None, "".join(lines)[-4000:]
    first.send_signal(signal.SIGTERM)  # stops like Ctrl-C: the finished sweep stays
    first.wait(timeout=120)
    reader.join(10)
    assert first.returncode == 130, "".join(lines)[-4000:]
    finished = json.loads(state.read_text())["finished"]
    assert list(finished) == ["case (i): no damper"]
    kept = (out / "01-case-i-no-damper" / "curve.csv").read_bytes()

    proc = subprocess.run(campaign(out), capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    assert (out / "01-case-i-no-damper" / "curve.csv").read_bytes() == kept  # resumed, not re-measured
    assert "rig 1 " not in proc.stderr and "rig 2 " in proc.stderr and "rig 3 " in proc.stderr

    summary = json.loads((out / "campaign_summary.json").read_text())
    # plant time per point from each frequency's arrival (at a high real-time factor on a loaded machine the
    # sweep's own wall-time reactions cost plant time too: the 4-minute goal is bench_campaign's, at RTF 1)
    dwells = [d for f in FOLDERS for d in read_dwells_csv(out / f / "dwells.csv") if d.point]
    assert len(dwells) == 51 and sum(d.time_to_point_s for d in dwells) < 200.0
    with (out / "campaign.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 51 and (out / "campaign.png").is_file()
    errors = np.array([float(r["error_rel"]) for r in rows])
    rel_std = np.array([float(r["mt1_std"]) / float(r["mt1"]) for r in rows])
    assert np.all(np.abs(errors) < 4.0 * rel_std + 5e-4), np.max(np.abs(errors) / rel_std)
    assert np.mean(np.abs(errors) <= 2e-3) >= 0.9, np.sort(np.abs(errors))[-6:]

    table = {(r["table"], r["quantity"]): r for r in summary["paper_table"]}
    peak = table[(4, "peak Mt1")]
    assert abs(peak["measured"] / peak["physical_theory"] - 1.0) < 5e-3  # no damper: within 0.5 % of case 1
    assert (peak["paper_theory"], peak["paper_experiment"]) == (3.798, 3.70)
    assert table[(5, "peak Mt1")]["paper_model"] == pytest.approx(3.079, abs=1e-3)
    for key in ((5, "peak Mt1"), (6, "peak Mt1"), (6, "Mt1 at lambda = 1")):
        r = table[key]
        assert abs(r["measured"] / r["physical_theory"] - 1.0) < 4 * r["measured_std"] / r["measured"] + 5e-4
    text = proc.stdout
    assert (
        "paper theory" in text
        and "physical" in text
        and "measured" in text
        and "where the paper is wrong" in text
    )

    # case (i): the controller was told, the valve never opened
    no_damper = out / "01-case-i-no-damper"
    commands = valve_commands(no_damper / "bag")
    assert commands.size > 1000 and np.all(commands == 0.0)
    assert "damper detached: no pressure control, valve closed" in controller_messages(no_damper / "bag")
    for folder in FOLDERS:
        (frf,) = read_frf_uff(out / folder / "frf.uff")
        assert len(frf.rows) == 17 and "mt1_std" in frf.companions
        assert (out / folder / "frf.csv").is_file()

    again = subprocess.run(campaign(out), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "starting the simulated graph" not in again.stderr  # nothing left to do


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_pressure_family_runs_on_one_graph_with_the_pressure_change_between(
    ros_domain: int, tmp_path: Path
) -> None:
    """Two sweeps on one rig (a zeta_a, then an absolute pressure below it: the valve vents between them)
    share one graph; each sweep's points are at its own operating point and match the theory there."""
    import yaml

    family = {
        "name": "family",
        "lambda": [0.9, 1.2],
        "sweeps": [{"label": "zeta_a 0.30", "zeta_a": 0.30}, {"label": "1.8 bar", "pressure_pa": 1.8e5}],
    }
    file = tmp_path / "family.yaml"
    file.write_text(yaml.safe_dump(family))
    out = tmp_path / "family"
    cmd = [
        str(VENV_BIN / "airdamper"), "campaign", str(file), "--sim", "--real-time-factor", RTF, "--no-record",
        "--out", str(out),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=840)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    assert proc.stderr.count("starting the simulated graph") == 1 and "rig 2 " not in proc.stderr
    assert sorted(p.name for p in out.glob("graph-*")) == ["graph-1"]
    with (out / "campaign.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    by_label = {label: [r for r in rows if r["label"] == label] for label in ("zeta_a 0.30", "1.8 bar")}
    assert [len(v) for v in by_label.values()] == [2, 2]
    # the pressure is the one zeta_a 0.30 needs; the rows report the damper as it acted, right after the
    # fill (the tank gas still warm: k up, zeta_a down), and the theory check below holds them to that
    assert all(
        abs(float(zeta_a_at_pressure(DEFAULT_GEOMETRY, float(r["pressure_pa"]))) - 0.30) < 3e-3
        for r in by_label["zeta_a 0.30"]
    )
    assert all(abs(float(r["pressure_pa"]) / 1.8e5 - 1.0) < 1e-2 for r in by_label["1.8 bar"])
    for r in rows:
        assert abs(float(r["error_rel"])) < 4.0 * float(r["mt1_std"]) / float(r["mt1"]) + 5e-4, r
    summary = json.loads((out / "campaign_summary.json").read_text())
    assert list(summary["sweeps"]) == ["zeta_a 0.30", "1.8 bar"]
