"""campaign.png (matplotlib, Agg): the family of a campaign, each sweep's points (95 % error bars) with its
physical theory at its measured operating point (case 1 for a sweep without the damper), and the points'
relative errors against that theory."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from airdamper_rig.estimation.campaign_results import SweepResult
from airdamper_rig.estimation.sinefit import Z95

DPI = 110


def plot_family(results: Sequence[SweepResult], path: Path, title: str = "") -> None:
    """Draw the family of ``results`` to ``path``."""
    fig = Figure(figsize=(8.5, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_mag, ax_err = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    for i, result in enumerate(results):
        color = f"C{i % 10}"
        lam = np.array([r["lambda"] for r in result.rows])
        mt1 = np.array([r["mt1"] for r in result.rows])
        std = np.array([r["mt1_std"] for r in result.rows])
        k, z = result.operating_point()
        grid = np.linspace(0.3, max(2.2, float(lam.max()) * 1.05), 600)
        op = "no damper" if result.spec.no_damper else f"k {k:.3g}, zeta_a {z:.3g}"
        ax_mag.plot(grid, result.theory(grid, k, z), "-", color=color, lw=1.2, label=f"theory, {op}")
        ax_mag.errorbar(
            lam, mt1, yerr=Z95 * std, fmt="o", ms=4, capsize=2, color=color, label=result.spec.label
        )
        ax_err.errorbar(lam, 100 * result.errors(), yerr=100 * Z95 * std / mt1, fmt="o", ms=3, capsize=2,
                        color=color)  # fmt: skip
    ax_err.axhline(0.0, color="k", lw=0.8)
    for limit in (-0.2, 0.2):
        ax_err.axhline(limit, color="0.5", lw=0.8, ls=":")
    ax_mag.set_ylabel("Mt1 = |X1/U| [-]")
    ax_mag.set_title(title or "Campaign: measured family against the physical theory")
    ax_mag.legend(fontsize=7, ncol=2)
    ax_err.set_ylabel("error vs theory [%]")
    ax_err.set_xlabel("frequency ratio lambda = w / w1 [-]")
    for ax in (ax_mag, ax_err):
        ax.grid(True, alpha=0.3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
