"""compare.png (matplotlib, Agg): the compared curves overlaid, and each one's difference from the reference.

Top: Mt1 of every curve with 95 % error bars. Bottom: (other - reference) / reference in % at the common
lambdas, with error bars of the pair's significance threshold times the combined std; significant points
filled.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from airdamper_rig.estimation.compare import Comparison, Curve
from airdamper_rig.estimation.sinefit import Z95

DPI = 110


def plot_comparison(curves: Sequence[Curve], comparisons: Sequence[Comparison], path: Path) -> None:
    """Draw the overlay and the differences of ``comparisons`` (each against ``curves[0]``) to ``path``."""
    fig = Figure(figsize=(8.5, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_mag, ax_diff = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    colors = [f"C{i % 10}" for i in range(len(curves))]
    for curve, color in zip(curves, colors, strict=True):
        grid = np.linspace(curve.lam[0], curve.lam[-1], 400)
        ax_mag.plot(grid, curve.at(grid)[0], "-", color=color, lw=0.8, alpha=0.6)
        ax_mag.errorbar(
            curve.lam, curve.mt1, yerr=Z95 * curve.mt1_std, fmt="o", ms=4, capsize=2, color=color,
            label=curve.label,
        )  # fmt: skip
    for comparison, color in zip(comparisons, colors[1:], strict=True):
        lam = np.array([d.lam for d in comparison.points])
        rel = np.array([100 * d.relative for d in comparison.points])
        band = np.array([100 * comparison.threshold_z * d.std / d.reference for d in comparison.points])
        significant = np.array([d.significant for d in comparison.points], dtype=bool)
        ax_diff.errorbar(lam, rel, yerr=band, fmt="none", ecolor=color, capsize=2, alpha=0.7)
        ax_diff.plot(lam[~significant], rel[~significant], "o", mfc="white", color=color, ms=5)
        ax_diff.plot(lam[significant], rel[significant], "o", color=color, ms=5,
                     label=f"{comparison.other}: {int(significant.sum())} significant")  # fmt: skip
    ax_diff.axhline(0.0, color="k", lw=0.8)
    ax_mag.set_ylabel("Mt1 = |X1/U| [-]")
    ax_mag.set_title(f"compared with {curves[0].label} (95 % intervals; lines: template interpolation)")
    ax_mag.legend(fontsize=8)
    ax_diff.set_ylabel("difference from reference [%]")
    ax_diff.set_xlabel("frequency ratio lambda = w / w1 [-]")
    if ax_diff.get_legend_handles_labels()[0]:
        ax_diff.legend(fontsize=8, title="filled: |z| above the threshold; bars: threshold x std",
                       title_fontsize=7)  # fmt: skip
    for ax in (ax_mag, ax_diff):
        ax.grid(True, alpha=0.3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
