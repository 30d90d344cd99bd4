"""Run folders (pure, no ROS): what produced them (run.json), atomic writes, the list `airdamper runs` prints.

Every verb that writes a run folder (sweep, tune, commission, bag replay, campaigns) calls
:func:`write_run_json` when it ends (and once at its start, so a killed run still says what it was):

- ``software``: the package version, ``git describe`` when run from a checkout, Python, rclpy and Fast DDS;
- ``command`` (argv), ``host``, ``ros_domain_id``, ``started`` and ``ended`` (UTC, ISO 8601);
- ``params_files``: every params file in effect, each copied into ``params_in_effect/`` (with its sha256);
- ``calibration``: the calibration in effect per node (from the params or the nodes);
- ``boards``: each board's IDN (kind, name, firmware) per node;
- anything the writer adds (``extra``).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

RUN_JSON = "run.json"
PARAMS_COPY_DIR = "params_in_effect"
FORMAT = 1
CALIBRATION_KEYS = (
    "meters_per_count",
    "offset_m",
    "pa_per_count",
    "zero_pa",
    "calibration.date",
    "calibration.board",
    "calibration.port",
)


def utc_now() -> str:
    """Now in UTC, ISO 8601 to the second (``2026-12-25T10:00:00Z``)."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def write_text_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename: a reader (or a crash) never sees
    half a file, and a write that fails leaves the old file as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def software_versions(checkout: Path | None = None) -> dict[str, str | None]:
    """Package version, git describe (None outside a checkout), Python, rclpy and Fast DDS versions."""
    return {
        "airdamper_rig": _version("airdamper_rig"),
        "git": git_describe(checkout or Path(__file__).resolve().parent.parent),
        "python": sys.version.split()[0],
        "rclpy": _version("rclpy"),
        "fastdds": _version("ros-fastrtps"),
    }


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def git_describe(directory: Path) -> str | None:
    """``git describe --always --dirty --tags`` of the checkout at ``directory``, None if there is none."""
    if not (directory / ".git").exists():
        return None
    try:
        done = subprocess.run(
            ["git", "-C", str(directory), "describe", "--always", "--dirty", "--tags"],
            capture_output=True, text=True, timeout=10, check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() or None if done.returncode == 0 else None


def copy_params_files(folder: Path, params_files: Sequence[Path]) -> list[dict[str, str]]:
    """Copy each params file into ``folder/params_in_effect/NN-name`` (in load order); their records."""
    copies = []
    target = folder / PARAMS_COPY_DIR
    for i, source in enumerate(params_files):
        source = Path(source)
        record = {"source": str(source.resolve())}
        try:
            data = source.read_bytes()
        except OSError as exc:
            copies.append({**record, "error": f"cannot read: {exc.strerror}"})
            continue
        target.mkdir(parents=True, exist_ok=True)
        copy = target / f"{i:02d}-{source.name}"
        copy.write_bytes(data)
        copies.append(
            {**record, "copy": str(copy.relative_to(folder)), "sha256": hashlib.sha256(data).hexdigest()}
        )
    return copies


def calibration_in_effect(parameters: Mapping[str, Mapping[str, object]]) -> dict[str, dict[str, object]]:
    """Per node, the calibration parameters among ``parameters`` (node -> {name: value}, e.g. a dump)."""
    found = {}
    for node, values in parameters.items():
        chosen = {key: values[key] for key in CALIBRATION_KEYS if key in values}
        if chosen:
            found[node.lstrip("/")] = chosen
    return found


def board_identities(statuses: Sequence[Any]) -> dict[str, dict[str, str]]:
    """Node -> its board's IDN ({kind, name, firmware}) from /diagnostics statuses (a DiagnosticArray's
    ``status``): each hardware node reports its board's IDN as the ``board_idn`` value, once it answered."""
    found = {}
    for status in statuses:
        idn = next((kv.value for kv in status.values if kv.key == "board_idn"), "")
        if idn.count(",") == 2:
            kind, name, firmware = idn.split(",")
            found[status.name.lstrip("/")] = {"kind": kind, "name": name, "firmware": firmware}
    return found


def write_run_json(
    folder: Path,
    *,
    started: str,
    ended: str | None = None,
    params_files: Sequence[Path] = (),
    calibration: Mapping[str, Mapping[str, object]] = {},
    boards: Mapping[str, Mapping[str, object]] = {},
    argv: Sequence[str] | None = None,
    extra: Mapping[str, object] = {},
) -> Path:
    """Write ``folder/run.json`` (see the module docstring); returns its path."""
    doc: dict[str, Any] = {
        "format": FORMAT,
        "command": list(sys.argv if argv is None else argv),
        "host": socket.gethostname(),
        "ros_domain_id": _domain_id(),
        "started": started,
        "ended": ended,
        "software": software_versions(),
        "params_files": copy_params_files(folder, params_files),
        "calibration": {node: dict(values) for node, values in calibration.items()},
        "boards": {node: dict(values) for node, values in boards.items()},
        **extra,
    }
    path = Path(folder) / RUN_JSON
    write_text_atomically(path, json.dumps(doc, indent=2, default=str) + "\n")
    return path


def _domain_id() -> int | None:
    text = os.environ.get("ROS_DOMAIN_ID", "")
    return int(text) if text.isdigit() else None


# ---- airdamper runs ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunSummary:
    """One run folder's key figures (NaN / '' where the folder does not have them)."""

    folder: Path
    kind: str  # the verb that wrote it (run.json's command), else what its files say
    started: str
    points: int
    peak_mt1: float
    peak_frequency_hz: float
    pressure_pa: float
    zeta_a: float
    k: float
    missing: int  # dwells without a point
    error: str  # why the folder could not be read, or ''


def summarise_run(folder: Path) -> RunSummary:
    """The key figures of a run folder: points, peak, operating point (means of the curve's rows), dwells
    without a point; a damaged file gives ``error`` and loses nothing else."""
    info: dict[str, Any] = {}
    error = ""
    try:
        loaded = json.loads((folder / RUN_JSON).read_text())
        info = loaded if isinstance(loaded, dict) else {}
    except FileNotFoundError:
        pass
    except (OSError, ValueError) as exc:
        error = f"run.json unreadable: {exc}"
    rows, curve_error = _curve_rows(folder / "curve.csv")
    error = error or curve_error
    command = info.get("command") or []
    kind = str(command[1]) if isinstance(command, list) and len(command) > 1 else _kind_of(folder)
    peak = max(rows, key=lambda r: r.get("mt1", -math.inf), default={})
    return RunSummary(
        folder=folder,
        kind=kind,
        started=str(info.get("started") or _mtime(folder)),
        points=len(rows),
        peak_mt1=peak.get("mt1", math.nan),
        peak_frequency_hz=peak.get("frequency_hz", math.nan),
        pressure_pa=_mean(rows, "pressure_pa"),
        zeta_a=_mean(rows, "zeta_a"),
        k=_mean(rows, "k"),
        missing=_missing_dwells(folder / "dwells.csv"),
        error=error,
    )


def _curve_rows(path: Path) -> tuple[list[dict[str, float]], str]:
    if not path.is_file():
        return [], ""
    try:
        with open(path, newline="") as f:
            return [{k: _float(v) for k, v in row.items() if k} for row in csv.DictReader(f)], ""
    except (OSError, csv.Error, UnicodeDecodeError) as exc:
        return [], f"curve.csv unreadable: {exc}"


def _float(text: str | None) -> float:
    try:
        return float(text) if text is not None else math.nan
    except ValueError:
        return math.nan


def _mean(rows: list[dict[str, float]], name: str) -> float:
    values = [r[name] for r in rows if math.isfinite(r.get(name, math.nan))]
    return sum(values) / len(values) if values else math.nan


def _missing_dwells(path: Path) -> int:
    if not path.is_file():
        return 0
    try:
        with open(path, newline="") as f:
            return sum(1 for row in csv.DictReader(f) if _float(row.get("point")) == 0.0)
    except (OSError, csv.Error, UnicodeDecodeError):
        return 0


def _kind_of(folder: Path) -> str:
    for name, kind in (("commission.json", "commission"), ("tune.json", "tune"), ("curve.csv", "sweep")):
        if (folder / name).is_file():
            return kind
    return "?"


def _mtime(folder: Path) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(folder.stat().st_mtime))


def find_runs(root: Path) -> list[Path]:
    """Run folders under ``root`` (itself included): folders holding run.json or curve.csv, oldest first."""
    found = {p.parent for name in (RUN_JSON, "curve.csv") for p in root.rglob(name)}
    return sorted(found, key=lambda p: (p.stat().st_mtime, str(p)))


def runs_table(summaries: Sequence[RunSummary], root: Path) -> str:
    """The table `airdamper runs` prints."""
    lines = [
        f"{'run':40} {'kind':10} {'started':20} {'points':>6} {'peak Mt1':>9} {'at Hz':>7} "
        f"{'p [kPa]':>8} {'zeta_a':>7} {'k':>6} {'missing':>7}"
    ]
    for s in summaries:
        name = (
            str(s.folder.relative_to(root))
            if s.folder != root and s.folder.is_relative_to(root)
            else str(s.folder)
        )
        lines.append(
            f"{name[-40:]:40} {s.kind:10} {s.started:20} {s.points:6d} {s.peak_mt1:9.4f} "
            f"{s.peak_frequency_hz:7.3f} {s.pressure_pa / 1e3:8.1f} {s.zeta_a:7.4f} {s.k:6.3f} {s.missing:7d}"
            + (f"  ! {s.error}" if s.error else "")
        )
    return "\n".join(lines).replace(" nan", "   -")
