"""A campaign: a family of sweeps from one small YAML file, planned and resumed without ROS.

File (every key of a sweep may also stand at the top level as the default of every sweep)::

    name: paper                      # optional: names the default run folder
    description: ...                 # optional
    lambda: [0.5, 0.6, ...]          # list, or "START:STOP:STEP"; default: the sweep's default 17 points
    sweeps:
      - label: "case (i): no damper" # required, unique: the sweep's name in campaign.csv and the figure
        no_damper: true              # exactly one of no_damper: true, zeta_a, pressure_pa [Pa abs]
        params: other_tank.yaml      # optional ROS parameter file(s) after rig.yaml, relative to this file
        target_rel_std: 2e-3         # optional precision (or max_error: every point within it at 95 %)
        paper_table: 4               # optional: the paper's table this sweep reproduces (4, 5 or 6)

Sweeps run in file order. Consecutive sweeps on the same rig (the same parameter files, the damper attached
or not) share one graph; a change of rig is a change of hardware: a new graph on the sim, the operator on the
real rig. ``CampaignState`` (campaign.json in the run folder) records each finished sweep, so an interrupted
campaign resumes where it stopped and keeps what was measured.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from airdamper_rig.estimation.sweep_plan import DEFAULT_LAMBDAS, parse_lambdas

SWEEP_KEYS = frozenset(
    {"label", "no_damper", "zeta_a", "pressure_pa", "lambda", "params", "target_rel_std", "max_error",
     "paper_table"}
)  # fmt: skip
TOP_KEYS = frozenset({"name", "description", "sweeps"}) | (SWEEP_KEYS - {"label", "paper_table"})
PAPER_TABLES = (4, 5, 6)
STATE_FILE = "campaign.json"


class CampaignError(ValueError):
    """A campaign file or run folder that cannot be used: one line naming the file and the key."""


@dataclass(frozen=True)
class SweepSpec:
    """One sweep of a campaign (SI units); exactly one of ``no_damper``, ``zeta_a``, ``pressure_pa``."""

    label: str
    folder: str
    lambdas: tuple[float, ...]
    no_damper: bool = False
    zeta_a: float | None = None
    pressure_pa: float | None = None
    params: tuple[str, ...] = ()
    target_rel_std: float | None = None
    max_error: float | None = None
    paper_table: int | None = None

    @property
    def rig(self) -> tuple[tuple[str, ...], bool]:
        """What makes a different rig: the parameter files and whether the damper is attached."""
        return self.params, not self.no_damper

    def setting(self) -> str:
        """The sweep's damper setting in words."""
        if self.no_damper:
            return "no damper"
        if self.zeta_a is not None:
            return f"target zeta_a {self.zeta_a:g}"
        return f"pressure {self.pressure_pa:.6g} Pa abs"

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Campaign:
    """The planned sweeps, in order."""

    name: str
    description: str
    sweeps: tuple[SweepSpec, ...]
    source: str = ""

    def segments(self) -> list[list[SweepSpec]]:
        """Runs of consecutive sweeps on the same rig (each shares one graph)."""
        out: list[list[SweepSpec]] = []
        for spec in self.sweeps:
            if out and out[-1][-1].rig == spec.rig:
                out[-1].append(spec)
            else:
                out.append([spec])
        return out


def load_campaign(path: Path) -> Campaign:
    """Read and check a campaign file; CampaignError (one line, naming the file and key) on bad input."""
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CampaignError(f"cannot read {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise CampaignError(f"{path}: not YAML ({str(exc).splitlines()[0]})") from None
    return parse_campaign(doc, path)


def parse_campaign(doc: Any, path: Path) -> Campaign:
    """The Campaign of a parsed YAML document; ``path`` resolves the parameter files and names errors."""
    if not isinstance(doc, dict):
        raise CampaignError(f"{path}: expected a mapping with a 'sweeps' list")
    _no_unknown(doc, TOP_KEYS, f"{path}")
    sweeps = doc.get("sweeps")
    if not isinstance(sweeps, list) or not sweeps:
        raise CampaignError(f"{path}: 'sweeps' must be a non-empty list")
    defaults = {k: v for k, v in doc.items() if k in SWEEP_KEYS}
    specs = [
        _spec(i, _with_defaults(defaults, _mapping(s, f"{path}: sweeps[{i}]")), path)
        for i, s in enumerate(sweeps)
    ]
    labels = [s.label for s in specs]
    twice = sorted({label for label in labels if labels.count(label) > 1})
    if twice:
        raise CampaignError(f"{path}: labels must be unique, repeated: {', '.join(twice)}")
    name = str(doc.get("name") or path.stem)
    return Campaign(name, str(doc.get("description") or ""), tuple(specs), str(path))


PRECISION_KEYS = ("target_rel_std", "max_error")


def _with_defaults(defaults: Mapping[str, Any], sweep: Mapping[str, Any]) -> dict[str, Any]:
    """The sweep's keys over the file's defaults; a sweep that states a precision (either key) replaces the
    default precision whole."""
    if any(k in sweep for k in PRECISION_KEYS):
        defaults = {k: v for k, v in defaults.items() if k not in PRECISION_KEYS}
    return {**defaults, **sweep}


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise CampaignError(f"{where}: expected a mapping of keys (label, zeta_a, ...)")
    return value


def _no_unknown(doc: Mapping[str, Any], known: frozenset[str], where: str) -> None:
    unknown = sorted(set(doc) - known)
    if unknown:
        raise CampaignError(
            f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})"
        )


def _spec(index: int, raw: dict[str, Any], path: Path) -> SweepSpec:
    label = raw.get("label")
    where = f"{path}: sweeps[{index}]" + (f" ({label})" if label else "")
    _no_unknown(raw, SWEEP_KEYS, where)
    if not isinstance(label, str) or not label.strip():
        raise CampaignError(f"{where}: 'label' (a non-empty text) is required")
    modes = [k for k in ("no_damper", "zeta_a", "pressure_pa") if raw.get(k) not in (None, False)]
    if len(modes) != 1:
        raise CampaignError(
            f"{where}: give exactly one of no_damper: true, zeta_a, pressure_pa (got {modes})"
        )
    if "no_damper" in raw and not isinstance(raw["no_damper"], bool):
        raise CampaignError(f"{where}: no_damper must be true or false")
    lambdas = _lambdas(raw.get("lambda"), where)
    precision = [k for k in PRECISION_KEYS if raw.get(k) is not None]
    if len(precision) > 1:
        raise CampaignError(f"{where}: give target_rel_std or max_error, not both")
    paper_table = raw.get("paper_table")
    if paper_table is not None and paper_table not in PAPER_TABLES:
        raise CampaignError(f"{where}: paper_table must be one of {PAPER_TABLES}, got {paper_table!r}")
    return SweepSpec(
        label=label.strip(),
        folder=f"{index + 1:02d}-{slug(label)}",
        lambdas=lambdas,
        no_damper=bool(raw.get("no_damper", False)),
        zeta_a=_number(raw, "zeta_a", where, 0.0, math.inf),
        pressure_pa=_number(raw, "pressure_pa", where, 0.0, math.inf),
        params=_params(raw.get("params"), path, where),
        target_rel_std=_number(raw, "target_rel_std", where, 0.0, 0.5),
        max_error=_number(raw, "max_error", where, 0.0, 1.0),
        paper_table=paper_table,
    )


def _number(raw: Mapping[str, Any], key: str, where: str, low: float, high: float) -> float | None:
    value = raw.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not low < float(value) < high:
        raise CampaignError(f"{where}: {key} must be a number in ({low:g}, {high:g}), got {value!r}")
    return float(value)


def _lambdas(value: Any, where: str) -> tuple[float, ...]:
    if value is None:
        return DEFAULT_LAMBDAS
    text = ",".join(str(v) for v in value) if isinstance(value, list) else str(value)
    try:
        return tuple(parse_lambdas(text))
    except ValueError as exc:
        raise CampaignError(f"{where}: lambda: {str(exc).replace('--lambda', 'it')}") from None


def _params(value: Any, path: Path, where: str) -> tuple[str, ...]:
    if value is None:
        return ()
    items = value if isinstance(value, list) else [value]
    if not all(isinstance(v, str) and v for v in items):
        raise CampaignError(f"{where}: params must be a file name or a list of them")
    files = tuple(str((path.parent / v).resolve()) for v in items)
    missing = [f for f in files if not Path(f).is_file()]
    if missing:
        raise CampaignError(f"{where}: params file not found: {', '.join(missing)}")
    return files


def slug(label: str) -> str:
    """A folder name from a label: lower case letters, digits and dashes."""
    return re.sub(r"[^a-z0-9]+", "-", label.lower()).strip("-")[:40] or "sweep"


@dataclass
class CampaignState:
    """campaign.json of a run folder: the plan and each finished sweep (label -> what was recorded)."""

    plan: list[dict[str, Any]]
    finished: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def open(cls, out: Path, campaign: Campaign) -> CampaignState:
        """The folder's state (a new one when there is none); CampaignError when a finished sweep was
        planned differently then (resuming would mix two experiments)."""
        path = Path(out) / STATE_FILE
        plan = json.loads(json.dumps([s.as_dict() for s in campaign.sweeps]))  # as campaign.json holds it
        if not path.is_file():
            return cls(plan)
        try:
            doc = json.loads(path.read_text())
            old = {s["label"]: s for s in doc["plan"]}
            finished = dict(doc["finished"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CampaignError(f"{path}: not a campaign state file ({exc})") from None
        new = {s["label"]: s for s in plan}
        changed = [label for label in finished if new.get(label) != old.get(label)]
        if changed:
            raise CampaignError(
                f"{path}: sweep(s) {', '.join(changed)} were measured with another plan; "
                "resume with the same campaign file or use a new --out folder"
            )
        return cls(plan, finished)

    def is_finished(self, spec: SweepSpec) -> bool:
        return spec.label in self.finished

    def finish(self, spec: SweepSpec, out: Path, **record: Any) -> None:
        """Record a finished sweep and write campaign.json at once (atomically)."""
        self.finished[spec.label] = {"folder": spec.folder, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                     **record}  # fmt: skip
        self.save(out)

    def save(self, out: Path) -> None:
        path = Path(out) / STATE_FILE
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps({"plan": self.plan, "finished": self.finished}, indent=2) + "\n")
        tmp.replace(path)


def sweep_argv(spec: SweepSpec, folder: Path, zeta_a: float | None, extra: Sequence[str] = ()) -> list[str]:
    """`airdamper sweep` arguments for one sweep of a campaign (``zeta_a``: the target to command, from
    ``spec.zeta_a`` or its pressure; None without the damper)."""
    argv = ["--out", str(folder), "--lambda", ",".join(repr(v) for v in spec.lambdas)]
    argv += ["--no-damper"] if spec.no_damper else ["--zeta-a", repr(zeta_a)]
    for path in spec.params:
        argv += ["--params", path]
    if spec.target_rel_std is not None:
        argv += ["--target-rel-std", repr(spec.target_rel_std)]
    if spec.max_error is not None:
        argv += ["--max-error", repr(spec.max_error)]
    return [*argv, *extra]
