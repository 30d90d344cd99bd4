"""One record per dwell (a stretch of data at one excitation frequency): its point, or why there is none.

The pipeline closes a dwell when the frequency steps, the excitation stops or the data ends, and says what
came of it. dwells.csv (beside curve.csv) has one row per dwell, in time order (SI, input time base):
frequency_hz, lambda, t_start_s (the frequency arrived), t_end_s (the dwell closed), settle_predicted_s
(transient settle time the model predicts at the operating point, NaN without a model), min_window_s
(shortest window the precision and harmonic separation allow), window_start_s, window_end_s (the
measured window, NaN without one), point (1 = gave a point), converged, mt1, mt1_std (NaN without a
point), reason (what happened, e.g. "point converged" or "too short: 0.61 s of steady data after
settling, 0.81 s needed").
The physical limit of a dwell is settle_predicted_s + min_window_s; the time a point took is
window_end_s - t_start_s.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import astuple, dataclass, fields
from pathlib import Path

from airdamper_rig.estimation.curve import write_table_csv

DWELL_COLUMNS: tuple[str, ...] = (
    "frequency_hz",
    "lambda",
    "t_start_s",
    "t_end_s",
    "settle_predicted_s",
    "min_window_s",
    "window_start_s",
    "window_end_s",
    "point",
    "converged",
    "mt1",
    "mt1_std",
    "reason",
)


@dataclass(frozen=True)
class DwellRecord:
    """One closed dwell; one field per DWELL_COLUMNS entry (``lambda_`` for column "lambda")."""

    frequency_hz: float
    lambda_: float
    t_start_s: float
    t_end_s: float
    settle_predicted_s: float
    min_window_s: float
    window_start_s: float
    window_end_s: float
    point: bool
    converged: bool
    mt1: float
    mt1_std: float
    reason: str

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    @property
    def physical_limit_s(self) -> float:
        """Predicted settle time plus the minimum window [s] (NaN without a model)."""
        return self.settle_predicted_s + self.min_window_s

    @property
    def time_to_point_s(self) -> float:
        """From the frequency's arrival to the end of the point's window [s] (NaN without a point)."""
        return self.window_end_s - self.t_start_s if self.point else math.nan

    def as_row(self) -> dict[str, float | str]:
        """Column name -> value (flags as 1.0/0.0), in DWELL_COLUMNS order."""
        out: dict[str, float | str] = {}
        for column, value in zip(DWELL_COLUMNS, astuple(self), strict=True):
            out[column] = value if isinstance(value, str) else float(value)
        return out

    @classmethod
    def from_row(cls, row: Mapping[str, float | str]) -> DwellRecord:
        """Inverse of :meth:`as_row` (numbers may be strings, as read from a CSV file)."""
        values: dict[str, object] = {}
        for column, f in zip(DWELL_COLUMNS, fields(cls), strict=True):
            if column not in row:
                raise ValueError(f"dwell row lacks column {column!r}")
            raw = row[column]
            if column == "reason":
                values[f.name] = str(raw)
            elif column in ("point", "converged"):
                values[f.name] = float(raw) == 1.0
            else:
                values[f.name] = float(raw)
        return cls(**values)  # type: ignore[arg-type]

    def to_json(self) -> str:
        """One JSON object (NaN as null), the /transmissibility/dwell message text."""
        row = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in self.as_row().items()
        }
        return json.dumps(row, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> DwellRecord:
        try:
            row = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"dwell record is not JSON: {exc}") from None
        if not isinstance(row, dict):
            raise ValueError("dwell record must be a JSON object")
        return cls.from_row({k: (math.nan if v is None else v) for k, v in row.items()})


def write_dwells_csv(dwells: Sequence[DwellRecord], path: Path) -> None:
    """Write dwells.csv: a header of DWELL_COLUMNS and one row per dwell (in time order)."""
    write_table_csv(path, DWELL_COLUMNS, (d.as_row() for d in sorted(dwells, key=lambda r: r.t_start_s)))


def read_dwells_csv(path: Path) -> list[DwellRecord]:
    """Read a dwells.csv; errors name the file and line."""
    path = Path(path)
    with path.open(newline="") as fh:
        out = []
        for line, raw in enumerate(csv.DictReader(fh), start=2):
            try:
                out.append(DwellRecord.from_row(raw))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{path}:{line}: {exc}") from None
    return out


def missing_points_text(dwells: Sequence[DwellRecord]) -> str:
    """One line per dwell without a point (frequency, time, length, reason); '' if every dwell gave one."""
    lines = [
        f"  {d.frequency_hz:7.4f} Hz (lambda {d.lambda_:.3f}) at t = {d.t_start_s:.2f} s, "
        f"{d.duration_s:.2f} s long: {d.reason}"
        for d in dwells
        if not d.point
    ]
    if not lines:
        return ""
    return f"{len(lines)} dwell(s) gave no point:\n" + "\n".join(lines)
