"""The commissioning record (commissioning/pipeline.py): resumable steps, which check FAILs calibration fixes,
when a calibration still fits the boards, the verification figures and the report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from airdamper_rig.commissioning.pipeline import (
    CommissionState,
    blocking_failures,
    calibration_problems,
    report_markdown,
    verification,
)
from airdamper_rig.devices.calibration import parse_utc


def test_the_state_survives_a_restart_and_a_redone_step_forgets_the_later_ones(tmp_path: Path) -> None:
    state = CommissionState.load(tmp_path)
    assert not state.done("boards")
    state.mark("boards", "done", ports="ports.yaml")
    state.mark("check", "done")
    state.mark("calibrate", "interrupted")
    again = CommissionState.load(tmp_path)
    assert again.done("boards") and again.done("check") and not again.done("calibrate")
    assert again.steps["boards"]["ports"] == "ports.yaml" and again.started == state.started
    again.forget_from("boards")
    assert list(CommissionState.load(tmp_path).steps) == ["boards"]
    with pytest.raises(ValueError, match="unknown step"):
        again.mark("fly", "done")
    (tmp_path / "commission.json").write_text("{broken")
    with pytest.raises(ValueError, match="damaged"):
        CommissionState.load(tmp_path)
    assert (tmp_path / "commission.json").read_text() == "{broken"  # left for the user to look at


def test_only_the_vented_reading_may_fail_before_calibration() -> None:
    results = [
        {"part": "pressure", "name": "vented", "level": "FAIL", "reason": "+30 kPa"},
        {"part": "board", "name": "lvdt_base", "level": "PASS", "reason": ""},
        {"part": "valve", "name": "fill pulse", "level": "WARN", "reason": ""},
    ]
    assert blocking_failures(results, before_calibration=True) == []
    assert blocking_failures(results, before_calibration=False) == [results[0]]
    stuck = [*results, {"part": "valve", "name": "fill pulse", "level": "FAIL", "reason": "stuck"}]
    assert blocking_failures(stuck, before_calibration=True) == [stuck[-1]]


def _section(date: str, board: str, port: str) -> dict:
    return {"ros__parameters": {"offset_m": 0.0, "calibration": {"date": date, "board": board, "port": port}}}


def test_a_calibration_fits_only_the_boards_and_ports_it_was_made_for() -> None:
    now = parse_utc("2026-06-01T00:00:00Z")
    assert now is not None
    boards = {
        "lvdt_base": {"port": "/d/a", "idn": "lvdt,lvdt,avr-1.0"},
        "lvdt_sprung": {"port": "/d/b", "idn": "lvdt,lvdt,avr-1.0"},
        "pressure_controller": {"port": "/d/c", "idn": "pressure,pressure,avr-1.0"},
    }
    doc = {node: _section("2026-05-30T00:00:00Z", b["idn"], b["port"]) for node, b in boards.items()}
    assert calibration_problems(doc, boards, now) == []
    swapped = dict(doc, lvdt_base=doc["lvdt_sprung"], lvdt_sprung=doc["lvdt_base"])
    assert [p.split(":")[0] for p in calibration_problems(swapped, boards, now)] == [
        "lvdt_base",
        "lvdt_sprung",
    ]
    old = dict(doc, pressure_controller=_section("2024-01-01T00:00:00Z", "pressure,pressure,avr-1.0", "/d/c"))
    assert calibration_problems(old, boards, now) == [
        "pressure_controller: calibration of 2024-01-01 is older than 365 days"
    ]
    assert calibration_problems({}, boards, now)[0] == "lvdt_base: no calibration"


def test_verification_figures_and_the_report() -> None:
    rows = [(3.0, 2e5, 1.101, 1e-3), (3.2, 2e5, 1.2, 1e-3), (3.4, 2e5, 1.099, 1e-3)]
    result = verification(rows, [1.1, 1.2, 1.1])
    assert result.points == 3
    assert result.max_deviation == pytest.approx(0.001 / 1.1) and result.max_z == pytest.approx(1.0)
    text = report_markdown([("Boards", "| a |"), ("Tuning", "- x")], [("fit", "fit.png")])
    assert text.startswith("# Commissioning report") and "## Boards" in text and "![fit](fit.png)" in text
    assert json.dumps(result.as_dict())
