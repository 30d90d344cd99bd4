"""What a campaign gives (pure): campaign.csv (every point with its sweep's label and the theory at its
operating point), the family's summary, and the paper's Tables 4-6 beside this project's theory and
measurement, with the paper's known errors named (model/discrepancies.py)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from airdamper_rig.contract import CURVE_COLUMNS
from airdamper_rig.estimation.campaign_plan import SweepSpec
from airdamper_rig.estimation.compare import Curve, Peak, peak_of
from airdamper_rig.estimation.curve import write_table_csv
from airdamper_rig.estimation.sweep_plan import physical_frf, physical_mt1
from airdamper_rig.model import discrepancies, optima
from airdamper_rig.model.frf import frf_maxwell
from airdamper_rig.model.geometry import RigGeometry

CAMPAIGN_COLUMNS = ("label", "sweep", "damper_attached", *CURVE_COLUMNS, "theory_mt1", "error_rel")
"""campaign.csv: the sweep's label and folder, 1/0, curve.csv's columns, |physical theory| at the row's
operating point (case 1 without the damper) and mt1 / theory - 1."""


@dataclass(frozen=True)
class SweepResult:
    """One finished sweep: its plan, its curve.csv rows, the nominal geometry it ran with, its plant time."""

    spec: SweepSpec
    rows: list[dict[str, float]]
    geometry: RigGeometry
    plant_time_s: float = math.nan

    def theory(
        self, lam: float | np.ndarray, k: float, zeta_a: float, pressure_pa: float = math.nan
    ) -> np.ndarray:
        """|X1/U| of the physical model at ``lam`` (case 1 when k = zeta_a = 0), the spring factor from
        ``pressure_pa`` [Pa abs] when given (sweep_plan.physical_frf)."""
        return np.asarray(np.abs(physical_frf(lam, k, zeta_a, self.geometry, pressure_pa)))

    def operating_point(self) -> tuple[float, float]:
        """Median (k, zeta_a) of the rows; (0, 0) without the damper."""
        if self.spec.no_damper:
            return 0.0, 0.0
        return (
            float(np.nanmedian([r["k"] for r in self.rows])),
            float(np.nanmedian([r["zeta_a"] for r in self.rows])),
        )

    def errors(self) -> np.ndarray:
        """mt1 / theory - 1 of each row, at the row's own operating point."""
        return np.array([r["mt1"] / physical_mt1(r, self.geometry) - 1.0 for r in self.rows])

    def measured_peak(self) -> Peak:
        return peak_of(Curve.from_rows(self.spec.label, self.rows, self.geometry))

    def theory_peak(self) -> tuple[float, float]:
        """(peak Mt1, its lambda) of the physical theory at the measured operating point."""
        k, z = self.operating_point()
        g = self.geometry
        if k == 0.0:
            return optima.peak_transmissibility(1.0, 1.0, g.system_damping_ratio, model="case1")
        return optima.peak_transmissibility(
            k, z, g.system_damping_ratio, model="physical", tank_volume_ratio=g.tank_volume_ratio
        )


def campaign_rows(results: Sequence[SweepResult]) -> list[dict[str, float | str]]:
    """Every point of every sweep, in campaign order, with CAMPAIGN_COLUMNS."""
    out: list[dict[str, float | str]] = []
    for result in results:
        for row, error in zip(result.rows, result.errors(), strict=True):
            theory = row["mt1"] / (1.0 + error)
            out.append(
                {
                    "label": result.spec.label,
                    "sweep": result.spec.folder,
                    "damper_attached": 0.0 if result.spec.no_damper else 1.0,
                    **{c: float(row.get(c, math.nan)) for c in CURVE_COLUMNS},
                    "theory_mt1": float(theory),
                    "error_rel": float(error),
                }
            )
    return out


def write_campaign_csv(results: Sequence[SweepResult], path: Path) -> None:
    write_table_csv(path, CAMPAIGN_COLUMNS, campaign_rows(results))


def family_text(results: Sequence[SweepResult]) -> str:
    """One line per sweep: setting, operating point, points, largest error against theory, peak, time."""
    lines = [
        f"{'sweep':36} {'operating point':26} {'points':>6} {'max |err|':>9}  {'peak (measured)':>28}  "
        f"{'plant s':>7}"
    ]
    for r in results:
        k, z = r.operating_point()
        op = "no damper (case 1)" if r.spec.no_damper else f"k {k:.4f}, zeta_a {z:.4f}"
        peak = r.measured_peak()
        lines.append(
            f"{r.spec.label[:36]:36} {op:26} {len(r.rows):6d} {100 * np.max(np.abs(r.errors())):8.3f}%  "
            f"{peak.mt1:8.4f} +/- {peak.mt1_std:.1e} at {peak.lam:.3f}  {r.plant_time_s:7.1f}"
        )
    total = sum(r.plant_time_s for r in results if math.isfinite(r.plant_time_s))
    lines.append(f"plant time of the sweeps (pressure waits included): {total:.1f} s")
    return "\n".join(lines)


# ---- the paper's Tables 4-6 ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PaperRow:
    """One quantity of one paper table, in five columns (NaN where a column has no value)."""

    table: int
    quantity: str  # "peak Mt1", "lambda at peak", "Mt1 at lambda = 1"
    paper_theory: float
    paper_model: float  # the paper's own model, evaluated correctly
    paper_experiment: float
    physical_theory: float  # this project's model at the measured operating point
    measured: float
    measured_std: float
    flag: str = ""  # why the paper's number is wrong (a discrepancy id), '' when it is not


def paper_rows(result: SweepResult) -> list[PaperRow]:
    """The rows of the paper table that ``result.spec.paper_table`` names."""
    table = result.spec.paper_table
    peak, theory = result.measured_peak(), result.theory_peak()
    z1 = discrepancies.PAPER_ZETA1
    if table == 4:
        model = optima.peak_transmissibility(1.0, 1.0, z1, model="case1")
        return _peak_rows(4, discrepancies.PAPER_TABLE4, model, theory, peak)
    if table == 5:
        t5 = discrepancies.PAPER_TABLE5
        model = optima.peak_transmissibility(t5["k"], t5["zeta_a"], z1, model="paper")
        return _peak_rows(5, t5, model, theory, peak)
    if table != 6:
        return []
    t = discrepancies.PAPER_TABLE6
    model = optima.peak_transmissibility(t["k"], t["zeta_a"], z1, model="paper")
    at_1 = float(np.abs(frf_maxwell(1.0, t["k"], t["zeta_a"], z1)))
    curve = Curve.from_rows(result.spec.label, result.rows, result.geometry)
    k, z = result.operating_point()
    measured_1, std_1 = (float(v[0]) for v in curve.at(np.array([1.0])))
    return [
        PaperRow(6, "Mt1 at lambda = 1", t["theory_mt1"], at_1, t["experiment_mt1"],
                 float(result.theory(1.0, k, z)), measured_1, std_1),
        PaperRow(6, "peak Mt1", math.nan, model[0], math.nan, theory[0], peak.mt1, peak.mt1_std, "table6"),
        PaperRow(6, "lambda at peak", t["lambda"], model[1], t["lambda"], theory[1], peak.lam, peak.lam_std,
                 "table6"),
    ]  # fmt: skip


def _peak_rows(
    table: int,
    printed: Mapping[str, float],
    model: tuple[float, float],
    theory: tuple[float, float],
    peak: Peak,
) -> list[PaperRow]:
    """Table 4 or 5: the peak and its lambda, printed (theory, experiment) against model and measurement."""
    return [
        PaperRow(table, "peak Mt1", printed["theory_mt1"], model[0], printed["experiment_mt1"], theory[0],
                 peak.mt1, peak.mt1_std, f"table{table}"),
        PaperRow(table, "lambda at peak", printed["theory_lambda"], model[1], printed["experiment_lambda"],
                 theory[1], peak.lam, peak.lam_std, "experiment_natural_frequency"),
    ]  # fmt: skip


def paper_table_text(results: Sequence[SweepResult]) -> str:
    """The paper's Tables 4-6 side by side with the correctly evaluated paper model, this project's
    physical theory at the measured operating point and the measurement; notes name the paper's errors."""
    rows = [row for r in sorted(results, key=lambda r: r.spec.paper_table or 0) for row in paper_rows(r)]
    if not rows:
        return ""
    notes = {d.id: d for d in discrepancies.known_discrepancies()}
    order: list[str] = []
    header = (
        f"{'table':5} {'quantity':18} {'paper theory':>13} {'paper model':>11} {'paper exp.':>10} "
        f"{'physical':>9} {'measured':>20}"
    )
    lines = [
        "The paper's Tables 4-6 (printed) beside the paper's own model evaluated correctly, this project's",
        "physical theory at the measured operating point and the measurement ([n]: where the paper errs):",
        header,
    ]
    for row in rows:
        printed = _cell(row.paper_theory)
        if row.flag:
            if row.flag not in order:
                order.append(row.flag)
            printed += f" [{order.index(row.flag) + 1}]"
        measured = f"{row.measured:.4f} +/- {row.measured_std:.1e}"
        lines.append(
            f"{row.table:5d} {row.quantity:18} {printed:>13} {_cell(row.paper_model):>11} "
            f"{_cell(row.paper_experiment):>10} {_cell(row.physical_theory):>9} {measured:>20}"
        )
    lines.append("where the paper is wrong:")
    for i, key in enumerate(order, start=1):
        d = notes[key]
        lines.append(f"  [{i}] {d.where}: paper {d.paper}; correct: {d.correct} ({d.why})")
    return "\n".join(lines)


def _cell(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:.4g}"


def paper_table_data(results: Sequence[SweepResult]) -> list[dict[str, Any]]:
    """The table's rows as plain data (for campaign_summary.json)."""
    return [
        {k: v for k, v in row.__dict__.items()}
        for r in sorted(results, key=lambda r: r.spec.paper_table or 0)
        for row in paper_rows(r)
    ]


def rows_of(results: Sequence[SweepResult]) -> Mapping[str, list[dict[str, float]]]:
    return {r.spec.label: r.rows for r in results}
