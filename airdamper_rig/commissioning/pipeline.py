"""`airdamper commission DIR`'s record (no ROS): which steps are done, whether a calibration is still valid,
how the verification curve compares with the identified model, and the report.

Steps, in order: boards (DIR/ports.yaml, boards.json) -> check (check.json: before calibration only a wrong
vented reading, which calibration fixes, may FAIL) -> calibrate (DIR/calibration.yaml; skipped when a valid
one exists; then check-calibrated.json must have no FAIL) -> tune (DIR/tune/, with fit.json and tune.json
copied to DIR) -> verify (verify.json, DIR/tuned.yaml) -> report (DIR/report.md). DIR/commission.json says
which are done; a rerun skips them and goes on where the last run stopped.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from airdamper_rig.devices.calibration import DEFAULT_CALIBRATION_MAX_AGE_DAYS, SECONDS_PER_DAY, parse_utc
from airdamper_rig.runfolder import utc_now, write_text_atomically

STEPS = ("boards", "check", "calibrate", "tune", "verify", "report")
STATE_FILE = "commission.json"
CALIBRATED_NODES = ("lvdt_base", "lvdt_sprung", "pressure_controller")
FIXED_BY_CALIBRATION = {("pressure", "vented")}  # FAILs a calibration corrects (the transducer's zero)


@dataclass
class CommissionState:
    """DIR/commission.json: per step its status ("done" | "failed" | "interrupted") and what it left."""

    folder: Path
    steps: dict[str, dict[str, Any]] = field(default_factory=dict)
    started: str = field(default_factory=utc_now)

    @classmethod
    def load(cls, folder: Path) -> CommissionState:
        """The state of a previous run in ``folder`` (a fresh one when there is none); ValueError when the
        file is damaged (it is then left as it is)."""
        path = folder / STATE_FILE
        if not path.is_file():
            return cls(folder)
        try:
            doc = json.loads(path.read_text())
            return cls(folder, dict(doc["steps"]), str(doc["started"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{path} is damaged ({exc}): move it away to start afresh") from None

    def done(self, step: str) -> bool:
        return self.steps.get(step, {}).get("status") == "done"

    def mark(self, step: str, status: str, **info: Any) -> None:
        if step not in STEPS:
            raise ValueError(f"unknown step {step!r}")
        self.steps[step] = {"status": status, "at": utc_now(), **info}
        self.save()

    def forget_from(self, step: str) -> None:
        """A step done again invalidates the ones after it."""
        for later in STEPS[STEPS.index(step) + 1 :]:
            self.steps.pop(later, None)
        self.save()

    def save(self) -> None:
        doc = {"started": self.started, "steps": self.steps}
        write_text_atomically(self.folder / STATE_FILE, json.dumps(doc, indent=2) + "\n")


def blocking_failures(
    results: Sequence[Mapping[str, Any]], before_calibration: bool
) -> list[Mapping[str, Any]]:
    """The check's FAILs that stop the commissioning (before calibration, not those it fixes)."""
    fails = [r for r in results if r["level"] == "FAIL"]
    if before_calibration:
        fails = [r for r in fails if (r["part"], r["name"]) not in FIXED_BY_CALIBRATION]
    return fails


def calibration_problems(
    document: Mapping[str, Any], boards: Mapping[str, Mapping[str, Any]], now_s: float
) -> list[str]:
    """Why a calibration file does not fit the boards found (``boards``: node -> {port, idn}); [] = valid:
    every calibrated node has a section made on its port, for its board, within its max age."""
    problems = []
    for node in CALIBRATED_NODES:
        values = (document.get(node) or {}).get("ros__parameters") or {}
        record = values.get("calibration") or {}
        board = boards.get(node, {})
        made_s = parse_utc(str(record.get("date", "")))
        max_age = float(values.get("calibration_max_age_days", DEFAULT_CALIBRATION_MAX_AGE_DAYS))
        if made_s is None:
            problems.append(f"{node}: no calibration")
        elif (now_s - made_s) / SECONDS_PER_DAY > max_age:
            problems.append(f"{node}: calibration of {record['date'][:10]} is older than {max_age:g} days")
        elif record.get("board") != board.get("idn") or record.get("port") != board.get("port"):
            problems.append(f"{node}: calibration made for {record.get('board')} on {record.get('port')}")
    return problems


@dataclass(frozen=True)
class Verification:
    """The verification curve against the identified model at its rows' pressures."""

    points: int
    max_deviation: float  # max |measured / predicted - 1|
    rms_deviation: float
    max_z: float  # max |measured - predicted| / mt1_std

    def as_dict(self) -> dict[str, float]:
        return {
            "points": self.points,
            "max_deviation": self.max_deviation,
            "rms_deviation": self.rms_deviation,
            "max_z": self.max_z,
        }


def verification(
    measured: Sequence[tuple[float, float, float, float]], predicted_mt1: Sequence[float]
) -> Verification:
    """``measured`` rows (frequency [Hz], pressure [Pa], Mt1, mt1_std) against the model's Mt1 there."""
    mt1 = np.array([m[2] for m in measured])
    std = np.array([m[3] for m in measured])
    model = np.asarray(predicted_mt1, dtype=float)
    deviation = mt1 / model - 1.0
    z = np.abs(mt1 - model) / np.where(std > 0, std, math.inf)
    return Verification(
        int(mt1.size),
        float(np.max(np.abs(deviation))) if mt1.size else math.nan,
        float(np.sqrt(np.mean(deviation**2))) if mt1.size else math.nan,
        float(np.max(z)) if mt1.size else math.nan,
    )


def report_markdown(sections: Sequence[tuple[str, str]], figures: Sequence[tuple[str, str]]) -> str:
    """report.md: a title, one section per (heading, body) and the figures (caption, file)."""
    lines = ["# Commissioning report", ""]
    for heading, body in sections:
        lines += [f"## {heading}", "", body.rstrip(), ""]
    if figures:
        lines += ["## Figures", ""]
        lines += [f"![{caption}]({name})" for caption, name in figures]
        lines.append("")
    return "\n".join(lines)
