"""curve.png: measured Mt1 and phase with 95% error bars against the paper (Maxwell) and physical
(three-element) theory at the measured operating point."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from airdamper_rig.estimation.curve import TransmissibilityPoint
from airdamper_rig.estimation.sinefit import Z95
from airdamper_rig.model.damper import k_at_pressure, zeta_a_at_pressure
from airdamper_rig.model.frf import frf_case1, frf_maxwell, frf_three_element, magnitude_and_phase_deg
from airdamper_rig.model.geometry import RigGeometry


def _rows(points: Sequence[TransmissibilityPoint | Mapping[str, float]]) -> list[Mapping[str, float]]:
    return [p.as_row() if isinstance(p, TransmissibilityPoint) else p for p in points]


def operating_point(rows: Sequence[Mapping[str, float]], geometry: RigGeometry) -> tuple[float, float] | None:
    """Median measured (k, zeta_a) over the rows; from the pressure via the design equations when k/zeta_a
    were not received; (0, 0) when every row says the damper was detached (k = zeta_a = 0); None when
    neither is known."""
    ks, zs = [], []
    if rows and all(float(r.get("k", math.nan)) == 0.0 == float(r.get("zeta_a", math.nan)) for r in rows):
        return 0.0, 0.0
    for r in rows:
        k, z, p = (float(r.get(c, math.nan)) for c in ("k", "zeta_a", "pressure_pa"))
        if not (math.isfinite(k) and math.isfinite(z)) and math.isfinite(p) and p > 0:
            k, z = float(k_at_pressure(geometry, p)), float(zeta_a_at_pressure(geometry, p))
        if math.isfinite(k) and math.isfinite(z) and k > 0 and z > 0:
            ks.append(k)
            zs.append(z)
    if not ks:
        return None
    return float(np.median(ks)), float(np.median(zs))


def _theories(
    grid: np.ndarray, op: tuple[float, float], geometry: RigGeometry
) -> list[tuple[np.ndarray, str, str]]:
    """(FRF, line style, legend) of the theories to draw at operating point ``op``."""
    k, z = op
    z1, nt = geometry.system_damping_ratio, geometry.tank_volume_ratio
    if k == 0.0 and z == 0.0:
        return [(frf_case1(grid, z1), "-", "case 1: no damper (eq 14)")]
    label = f"k = {k:.3g}, zeta_a = {z:.3g}"
    return [
        (frf_maxwell(grid, k, z, z1), "--", f"paper (Maxwell), {label}"),
        (frf_three_element(grid, k, z, z1, nt), "-", f"physical (three-element), {label}"),
    ]


def plot_curve(
    points: Sequence[TransmissibilityPoint | Mapping[str, float]],
    geometry: RigGeometry,
    path: Path,
    title: str = "",
) -> None:
    """Draw measured points (95% error bars) and both theories at the measured operating point to ``path``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = sorted(_rows(points), key=lambda r: r["lambda"])
    fig = Figure(figsize=(8.0, 7.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax_mag, ax_ph = fig.subplots(2, 1, sharex=True)
    lam = np.array([r["lambda"] for r in rows], dtype=float)
    hi = max(2.2, float(lam.max()) * 1.1) if lam.size else 2.2
    grid = np.linspace(0.05, hi, 600)
    op = operating_point(rows, geometry)
    if op is not None:
        for frf, style, name in _theories(grid, op, geometry):
            mag, ph = magnitude_and_phase_deg(frf)
            ax_mag.plot(grid, mag, style, label=name)
            ax_ph.plot(grid, ph, style)
    else:
        ax_mag.text(0.02, 0.95, "no operating point received: theory not drawn", transform=ax_mag.transAxes)
    if rows:
        mt1 = np.array([r["mt1"] for r in rows])
        ph = np.array([r["phase_deg"] for r in rows])
        ax_mag.errorbar(
            lam,
            mt1,
            yerr=Z95 * np.array([r["mt1_std"] for r in rows]),
            fmt="o",
            color="k",
            capsize=3,
            label="measured (95% interval)",
        )
        ph_std = np.array([r.get("phase_std_deg", math.nan) for r in rows])
        ax_ph.errorbar(lam, ph, yerr=Z95 * ph_std, fmt="o", color="k", capsize=3)
    ax_mag.set_ylabel("Mt1 = |X1/U| [-]")
    ax_mag.grid(True, alpha=0.3)
    if ax_mag.get_legend_handles_labels()[0]:
        ax_mag.legend(fontsize=8)
    ax_ph.set_ylabel("phase of x1 relative to u [deg]")
    ax_ph.set_xlabel("frequency ratio lambda = w / w1 [-]")
    ax_ph.grid(True, alpha=0.3)
    ax_mag.set_title(title or "Motion transmissibility")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
