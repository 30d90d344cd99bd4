"""Run folders (runfolder.py): run.json says what produced a folder, params files are copied, writes are
atomic, and `airdamper runs` lists folders with their key figures, a damaged one with its reason."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from airdamper_rig.cli.main import main
from airdamper_rig.runfolder import (
    board_identities,
    calibration_in_effect,
    find_runs,
    summarise_run,
    write_run_json,
    write_text_atomically,
)

CURVE_HEADER = "frequency_hz,lambda,mt1,phase_deg,mt1_std,k,zeta_a,pressure_pa\n"


def _curve(folder: Path, rows: list[tuple[float, ...]]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    lines = [",".join(f"{v:.9g}" for v in row) for row in rows]
    (folder / "curve.csv").write_text(CURVE_HEADER + "\n".join(lines) + "\n")


def test_run_json_records_software_command_host_params_calibration_and_boards(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    params = tmp_path / "ports.yaml"
    params.write_text("lvdt_base:\n  ros__parameters:\n    port: /dev/ttyUSB1\n")
    date = "2026-01-02T03:04:05Z"
    dump = {
        "/lvdt_base": {
            "meters_per_count": 1.2e-5,
            "offset_m": 1e-4,
            "calibration.date": date,
            "joint_name": "b",
        },
        "/transmissibility_estimator": {"target_rel_std": 0.002},
    }
    folder = tmp_path / "run"
    path = write_run_json(
        folder, started="2026-01-01T00:00:00Z", ended="2026-01-01T00:10:00Z",
        params_files=[params, tmp_path / "gone.yaml"], calibration=calibration_in_effect(dump),
        boards={"lvdt_base": {"kind": "lvdt", "name": "lvdt", "firmware": "avr-1.0"}},
        argv=["airdamper", "sweep", "--sim"], extra={"exit_status": 0},
    )  # fmt: skip
    doc = json.loads(path.read_text())
    assert doc["command"] == ["airdamper", "sweep", "--sim"]
    assert doc["ros_domain_id"] == 42 and doc["host"] and doc["exit_status"] == 0
    assert doc["started"] == "2026-01-01T00:00:00Z" and doc["ended"] == "2026-01-01T00:10:00Z"
    software = doc["software"]
    assert software["airdamper_rig"] and software["python"] == sys.version.split()[0]
    assert software["rclpy"] and software["fastdds"]
    describe = subprocess.run(
        ["git", "-C", str(Path(__file__).parent), "describe", "--always", "--dirty", "--tags"],
        capture_output=True, text=True, check=False,
    ).stdout.strip()  # fmt: skip
    assert software["git"] == (describe or None)
    copied, missing = doc["params_files"]
    assert (folder / copied["copy"]).read_bytes() == params.read_bytes()
    assert copied["sha256"] == hashlib.sha256(params.read_bytes()).hexdigest()
    assert missing["error"].startswith("cannot read")
    assert doc["calibration"] == {
        "lvdt_base": {
            "meters_per_count": 1.2e-5,
            "offset_m": 1e-4,
            "calibration.date": "2026-01-02T03:04:05Z",
        }
    }
    assert doc["boards"]["lvdt_base"]["firmware"] == "avr-1.0"


def test_board_identities_come_from_the_board_idn_of_each_status() -> None:
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    def status(name: str, idn: str) -> DiagnosticStatus:
        return DiagnosticStatus(name=name, values=[KeyValue(key="rate_hz", value="250"),
                                                   KeyValue(key="board_idn", value=idn)])  # fmt: skip

    found = board_identities([status("/lvdt_base", "lvdt,lvdt_base,avr-1.0"), status("/cam_motor", ""),
                              status("/pressure_controller", "garbage")])  # fmt: skip
    assert found == {"lvdt_base": {"kind": "lvdt", "name": "lvdt_base", "firmware": "avr-1.0"}}


def test_an_atomic_write_that_fails_leaves_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "calibration.yaml"
    write_text_atomically(path, "old\n")

    def broken(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError):
        write_text_atomically(path, "new\n")
    assert path.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["calibration.yaml"]


def test_runs_lists_key_figures_and_a_damaged_folder_with_its_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "runs"
    rows = [
        (2.0, 0.8, 1.5, -10.0, 1e-3, 0.40, 0.33, 2.0e5),
        (2.8, 1.1, 2.08, -60.0, 1e-3, 0.40, 0.33, 2.02e5),
        (3.5, 1.4, 1.5, -120.0, 1e-3, 0.41, 0.32, 2.04e5),
    ]
    _curve(root / "a", rows)
    write_run_json(root / "a", started="2026-01-01T00:00:00Z", argv=["airdamper", "sweep"])
    (root / "a" / "dwells.csv").write_text("frequency_hz,point,reason\n2,1,ok\n2.8,1,ok\n4,0,too short\n")
    _curve(root / "b", [(1.0, 0.4, 1.1, -2.0, 1e-3, 0.4, 0.33, 2e5)])
    (root / "b" / "run.json").write_text("{not json")
    a, b = summarise_run(root / "a"), summarise_run(root / "b")
    assert (a.kind, a.points, a.peak_mt1, a.peak_frequency_hz, a.missing) == ("sweep", 3, 2.08, 2.8, 1)
    assert a.pressure_pa == pytest.approx(2.02e5) and a.zeta_a == pytest.approx(0.32667, rel=1e-4)
    assert b.error.startswith("run.json unreadable") and b.points == 1
    assert set(find_runs(root)) == {root / "a", root / "b"}
    assert main(["runs", str(root)]) == 0
    out = capsys.readouterr().out
    assert "sweep" in out and "2.0800" in out and "run.json unreadable" in out
    assert main(["runs", str(tmp_path / "nowhere")]) == 2
