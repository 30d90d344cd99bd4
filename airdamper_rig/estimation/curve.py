"""One measured transmissibility point per excitation frequency, and the curve.csv file format.

Columns (SI; phase of the sprung mass relative to the base, negative = lagging):
frequency_hz, lambda (w / w1), mt1 (A_x / A_u), phase_deg, mt1_std, phase_std_deg, mt1_ci95_low/high,
thd_base, thd_sprung (harmonics 2..H over the fundamental), snr_base_db, snr_sprung_db (fundamental over
residual), n_base, n_sprung (samples used), t_start_s, t_end_s (the measured window, input time base),
k, zeta_a, pressure_pa (operating point averaged over the window; NaN when not received), frequency_std_hz,
steady (1 when the steady-state test passed before measuring), converged (1 when mt1_std / mt1 reached the
target before the dwell timeout or a frequency step).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import MISSING, astuple, dataclass, fields
from pathlib import Path

from airdamper_rig.contract import CURVE_COLUMNS


@dataclass(frozen=True)
class TransmissibilityPoint:
    """One point of the curve; one field per CURVE_COLUMNS entry (``lambda_`` for column "lambda")."""

    frequency_hz: float
    lambda_: float
    mt1: float
    phase_deg: float
    mt1_std: float
    phase_std_deg: float
    mt1_ci95_low: float
    mt1_ci95_high: float
    thd_base: float
    thd_sprung: float
    snr_base_db: float
    snr_sprung_db: float
    n_base: float
    n_sprung: float
    t_start_s: float
    t_end_s: float
    k: float
    zeta_a: float
    pressure_pa: float
    frequency_std_hz: float = math.nan
    steady: float = 1.0
    converged: float = 1.0

    def as_row(self) -> dict[str, float]:
        """Column name -> value, in CURVE_COLUMNS order."""
        return {c: float(v) for c, v in zip(CURVE_COLUMNS, astuple(self), strict=True)}

    @classmethod
    def from_row(cls, row: Mapping[str, float]) -> TransmissibilityPoint:
        """Inverse of :meth:`as_row`; columns missing from ``row`` must have defaults."""
        values = {}
        for column, f in zip(CURVE_COLUMNS, fields(cls), strict=True):
            if column in row:
                values[f.name] = float(row[column])
            elif f.default is MISSING:
                raise ValueError(f"transmissibility row lacks column {column!r}")
        return cls(**values)


def write_table_csv(path: Path, columns: Sequence[str], rows: Iterable[Mapping[str, float | str]]) -> None:
    """A CSV file with a header of ``columns`` and one line per row (numbers to 10 significant digits)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for row in rows:
            writer.writerow(v if isinstance(v, str) else f"{v:.10g}" for v in (row[c] for c in columns))


def write_curve_csv(points: Sequence[TransmissibilityPoint], path: Path) -> None:
    """Write curve.csv: a header of CURVE_COLUMNS and one row per point (sorted by frequency)."""
    write_table_csv(path, CURVE_COLUMNS, (p.as_row() for p in sorted(points, key=lambda q: q.frequency_hz)))


def read_curve_csv(path: Path) -> list[dict[str, float]]:
    """Read a curve.csv (any column order, extra columns kept); errors name the file, line and column."""
    path = Path(path)
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        header = reader.fieldnames or []
        missing = [c for c in ("frequency_hz", "lambda", "mt1", "phase_deg", "mt1_std") if c not in header]
        if missing:
            raise ValueError(f"{path}: missing column(s) {', '.join(missing)}")
        rows = []
        for line, raw in enumerate(reader, start=2):
            row = {}
            for column, text in raw.items():
                try:
                    row[column] = float(text)
                except (TypeError, ValueError):
                    raise ValueError(f"{path}:{line}: column {column!r} is not a number: {text!r}") from None
            rows.append(row)
    return rows
