"""Theory figures (matplotlib, Agg): the paper's design charts and response figures redrawn from the model,
with the corrected and physical curves where they differ, and the `airdamper theory curve` plot/table.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import ArrayLike

from airdamper_rig.model import damper, frf, optima
from airdamper_rig.model.discrepancies import (
    PAPER_EQ5_CONSTANT,
    PAPER_PIPES,
    PAPER_TABLE2,
    PAPER_TABLE3,
    PAPER_TABLE4,
    PAPER_TABLE5,
    PAPER_TABLE6,
    PAPER_ZETA1,
)
from airdamper_rig.model.geometry import RigGeometry

DPI = 110
MODEL_LABELS = {
    "case1": "case 1 (no air damper)",
    "paper": "paper (Maxwell element)",
    "physical": "physical (three-element)",
}
MODEL_STYLES = {"case1": ("0.45", ":"), "paper": ("C0", "-"), "physical": ("C3", "--")}


@dataclass(frozen=True)
class TheoryCurve:
    """Mt1 and phase vs lambda for the three models at one operating point."""

    frequency_ratio: np.ndarray
    frequency_hz: np.ndarray
    k: float
    zeta_a: float
    zeta1: float
    tank_volume_ratio: float
    frf: dict[str, np.ndarray]  # model -> complex X1/U

    def rows(self) -> list[dict[str, float]]:
        """CSV rows: lambda, frequency_hz, then mt1_<model>, phase_<model>_deg per model."""
        cols: dict[str, np.ndarray] = {"lambda": self.frequency_ratio, "frequency_hz": self.frequency_hz}
        for model, h in self.frf.items():
            mag, phase = frf.magnitude_and_phase_deg(h)
            cols[f"mt1_{model}"], cols[f"phase_{model}_deg"] = mag, phase
        return [{name: float(col[i]) for name, col in cols.items()} for i in range(self.frequency_ratio.size)]


def theory_curve(
    geom: RigGeometry,
    k: float,
    zeta_a: float,
    frequency_ratio: np.ndarray,
    tank_volume_ratio: float | None = None,
) -> TheoryCurve:
    """Evaluate case 1, paper and physical FRFs (zeta1 and w1 from ``geom``) on a lambda grid."""
    nt = geom.tank_volume_ratio if tank_volume_ratio is None else tank_volume_ratio
    lam = np.asarray(frequency_ratio, dtype=float)
    z1 = geom.system_damping_ratio
    return TheoryCurve(
        frequency_ratio=lam,
        frequency_hz=geom.frequency_hz(lam),
        k=k,
        zeta_a=zeta_a,
        zeta1=z1,
        tank_volume_ratio=nt,
        frf={m: frf.frf_model(m, lam, k, zeta_a, z1, nt) for m in frf.MODELS},
    )


def write_curve_csv(curve: TheoryCurve, path: Path) -> None:
    """Write the curve table (one row per lambda)."""
    rows = curve.rows()
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def plot_theory_curve(curve: TheoryCurve, path: Path, *, log_y: bool = False, title: str = "") -> None:
    """Report figure: |X1/U| (top) and phase [deg] (bottom) vs lambda, with a frequency [Hz] axis on top."""
    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(7.0, 6.0), sharex=True, height_ratios=[2, 1])
    for model, h in curve.frf.items():
        color, style = MODEL_STYLES[model]
        mag, phase = frf.magnitude_and_phase_deg(h)
        ax_m.plot(curve.frequency_ratio, mag, style, color=color, label=MODEL_LABELS[model])
        ax_p.plot(curve.frequency_ratio, phase, style, color=color)
    ax_m.set_ylabel("motion transmissibility Mt1 = |X1/U| [-]")
    ax_p.set_ylabel("phase of X1/U [deg]")
    ax_p.set_xlabel("frequency ratio lambda = w / w1 [-]")
    if log_y:
        ax_m.set_yscale("log")
    _hz_axis(ax_m, curve.frequency_hz, curve.frequency_ratio)
    ax_m.set_title(
        title
        or f"k = {curve.k:.3g}, zeta_a = {curve.zeta_a:.3g}, zeta1 = {curve.zeta1:.3g}, "
        f"Nt = {curve.tank_volume_ratio:.3g}",
        fontsize=10,
    )
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.35)
    ax_m.legend(fontsize=8)
    _save(fig, path)


def draw_paper_figures(out_dir: Path, geom: RigGeometry) -> list[dict[str, str]]:
    """Redraw Figs 2-4, 6-12 and 14-16 into ``out_dir``; returns [{figure, path, title}]."""
    out_dir.mkdir(parents=True, exist_ok=True)
    drawn = []
    for name, title, draw in _FIGURES:
        path = out_dir / f"{name}.png"
        draw(path, geom, title)
        drawn.append({"figure": name, "path": str(path), "title": title})
    return drawn


def _hz_axis(ax: plt.Axes, frequency_hz: np.ndarray, frequency_ratio: np.ndarray) -> None:
    if frequency_ratio[-1] <= 0:
        return
    scale = float(frequency_hz[-1] / frequency_ratio[-1])

    def to_hz(x: ArrayLike) -> np.ndarray:
        return np.asarray(x) * scale

    def to_ratio(f: ArrayLike) -> np.ndarray:
        return np.asarray(f) / scale

    top = ax.secondary_xaxis("top", functions=(to_hz, to_ratio))
    top.set_xlabel("excitation frequency [Hz]", fontsize=8)


def _save(fig: plt.Figure, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _fig2(path: Path, geom: RigGeometry, title: str) -> None:
    pi_nt = np.linspace(0.0, 6000.0, 200)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    d_c0 = geom.cylinder_bore_m
    ratios = (geom.piston_diameter_m / d_c0, geom.rod_diameter_m / d_c0, geom.cylinder_height_m / d_c0)
    for i, d_c in enumerate((0.010, 0.020, 0.030)):
        g = geom.replace(
            cylinder_bore_m=d_c,
            piston_diameter_m=ratios[0] * d_c,
            rod_diameter_m=ratios[1] * d_c,
            cylinder_height_m=ratios[2] * d_c,
        )
        k = damper.spring_per_pi_over_nt_m(g) * pi_nt / g.spring_rate_n_per_m
        ax.plot(pi_nt, k, color=f"C{i}", label=f"d_c = {d_c * 1e3:.0f} mm (model, Table 1 ratios)")
        ax.plot(
            pi_nt,
            PAPER_EQ5_CONSTANT * d_c * pi_nt,
            ":",
            color=f"C{i}",
            label=f"d_c = {d_c * 1e3:.0f} mm, eq 5 as printed",
        )
    _labels(ax, "pi / Nt [Pa]", "air spring rate ratio k = k_a / k1 [-]", title)
    _save(fig, path)


def _zeta_curves(geom: RigGeometry, pi_nt: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray]]:
    out = []
    for d in (*PAPER_PIPES["pipe_diameters_m"], geom.pipe_diameter_m):
        g = geom.replace(pipe_diameter_m=d, pipe_length_m=PAPER_PIPES["pipe_length_m"])
        p = pi_nt * g.tank_volume_ratio
        props = damper.damper_properties(g, p)
        out.append((f"d_pipe = {d * 1e3:.2f} mm", props.zeta_a, props.k))
    return out


def _optimum_band(ax: plt.Axes) -> None:
    z = optima.zeta_a_opt_lambda1(np.array(optima.TABLE3_K), PAPER_ZETA1)
    ax.axhspan(
        float(z.min()), float(z.max()), color="C2", alpha=0.15, label="optimal zeta_a range (Table 3 k)"
    )


def _fig3(path: Path, geom: RigGeometry, title: str) -> None:
    pi_nt = np.linspace(500.0, 6000.0, 200)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, (label, zeta, _) in enumerate(_zeta_curves(geom, pi_nt)):
        ax.plot(
            pi_nt,
            zeta,
            "--" if i == 3 else "-",
            color=f"C{i}",
            label=label + (" (default rig)" if i == 3 else ""),
        )
    _optimum_band(ax)
    ax.set_yscale("log")
    _labels(ax, "pi / Nt [Pa]", "air damping ratio zeta_a [-]", title)
    _save(fig, path)


def _fig4(path: Path, geom: RigGeometry, title: str) -> None:
    pi_nt = np.geomspace(100.0, 20000.0, 200)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, (label, zeta, k) in enumerate(_zeta_curves(geom, pi_nt)):
        ax.plot(
            k,
            zeta,
            "--" if i == 3 else "-",
            color=f"C{i}",
            label=label + (" (default rig)" if i == 3 else ""),
        )
    ks = np.linspace(0.025, 1.0, 60)
    ax.plot(ks, optima.zeta_a_opt_lambda1(ks, PAPER_ZETA1), "k-", lw=2, label="zeta_a_opt at lambda = 1")
    hinf = [optima.hinf_optimum(float(k), PAPER_ZETA1).zeta_a_opt for k in ks[::4]]
    ax.plot(ks[::4], hinf, "k:", lw=2, label="H-infinity zeta_a_opt")
    ax.set_xlim(0.0, 1.0)
    ax.set_yscale("log")
    _labels(ax, "air spring rate ratio k [-]", "air damping ratio zeta_a [-]", title)
    _save(fig, path)


def _response(
    path: Path,
    geom: RigGeometry,
    title: str,
    points: list[tuple[float, float, str]],
    markers: list[tuple[float, float, str]],
    physical: bool = True,
) -> None:
    lam = np.linspace(0.0, 3.0, 601)
    nt = geom.tank_volume_ratio
    z1 = PAPER_ZETA1
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(lam, np.abs(frf.frf_case1(lam, z1)), ":", color="0.45", label=MODEL_LABELS["case1"])
    for i, (k, zeta_a, label) in enumerate(points):
        ax.plot(
            lam,
            np.abs(frf.frf_maxwell(lam, k, zeta_a, z1)),
            "-",
            color=f"C{i}",
            label=f"{label}, paper model",
        )
        if physical:
            h = frf.frf_three_element(lam, k, zeta_a, z1, nt)
            ax.plot(lam, np.abs(h), "--", color=f"C{i}", label=f"{label}, physical (Nt = {nt:g})")
    for i, (x, y, label) in enumerate(markers):
        ax.plot([x], [y], "o^sv"[i % 4], color="k", mfc="none", ms=7, label=label)
    _labels(ax, "frequency ratio lambda [-]", "Mt1 = |X1/U| [-]", title)
    _save(fig, path)


def _fig6(path: Path, geom: RigGeometry, title: str) -> None:
    rows = [r for r in PAPER_TABLE2 if r[1] == 0.3 and r[0] != 0.3]
    _response(path, geom, title, [(k, z, f"k = {k:g}") for k, z, _, _ in rows], _table2_markers(rows))


def _fig7(path: Path, geom: RigGeometry, title: str) -> None:
    rows = [r for r in PAPER_TABLE2 if r[0] == 0.3]
    _response(path, geom, title, [(k, z, f"zeta_a = {z:g}") for k, z, _, _ in rows], _table2_markers(rows))


def _table2_markers(rows: list[tuple[float, float, float, float]]) -> list[tuple[float, float, str]]:
    return [(lam, m, f"Table 2 (paper): k {k:g}, zeta_a {z:g}") for k, z, m, lam in rows]


def _mt1_vs_zeta(path: Path, geom: RigGeometry, title: str, ks: tuple[float, ...]) -> None:
    zeta = np.geomspace(0.01, 3.0, 300)
    nt = geom.tank_volume_ratio
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, k in enumerate(ks):
        color = f"C{i % 10}"
        ax.plot(
            zeta, np.abs(frf.frf_maxwell(1.0, k, zeta, PAPER_ZETA1)), "-", color=color, label=f"k = {k:g}"
        )
        if len(ks) <= 3:
            h = frf.frf_three_element(1.0, k, zeta, PAPER_ZETA1, nt)
            ax.plot(zeta, np.abs(h), "--", color=color, label=f"k = {k:g}, physical (Nt = {nt:g})")
        z_opt = float(optima.zeta_a_opt_lambda1(k, PAPER_ZETA1))
        ax.plot([z_opt], [float(optima.mt1_min_lambda1(k, PAPER_ZETA1))], "o", color=color)
        if k in PAPER_TABLE3 and len(ks) <= 3:
            m, z = PAPER_TABLE3[k]
            ax.plot([z], [m], "x", color="k", ms=7, label=f"Table 3 (paper), k = {k:g}")
    ax.set_xscale("log")
    _labels(ax, "air damping ratio zeta_a [-] (dots: exact optimum)", "Mt1 at lambda = 1 [-]", title)
    _save(fig, path)


def _fig14(path: Path, geom: RigGeometry, title: str) -> None:
    lam = np.linspace(0.0, 3.0, 601)
    h = np.abs(frf.frf_case1(lam, PAPER_ZETA1))
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(lam, h, color="C0", label="case 1, eq 14 (zeta1 = 0.133)")
    shift = (
        PAPER_TABLE4["experiment_lambda"]
        / optima.peak_transmissibility(1.0, 1.0, PAPER_ZETA1, model="case1")[1]
    )
    ax.plot(
        lam,
        np.abs(frf.frf_case1(lam / shift, PAPER_ZETA1)),
        "--",
        color="C1",
        label=f"eq 14 with w1 x {shift:.3f}",
    )
    t = PAPER_TABLE4
    ax.plot([t["theory_lambda"]], [t["theory_mt1"]], "x", color="k", ms=8, label="Table 4 theory (paper)")
    ax.plot(
        [t["experiment_lambda"]],
        [t["experiment_mt1"]],
        "s",
        color="k",
        mfc="none",
        label="Table 4 experiment",
    )
    _labels(ax, "frequency ratio lambda [-]", "Mt1 = |X1/U| [-]", title)
    _save(fig, path)


def _fig15(path: Path, geom: RigGeometry, title: str) -> None:
    t = PAPER_TABLE5
    markers = [
        (t["theory_lambda"], t["theory_mt1"], "Table 5 theory (paper)"),
        (t["experiment_lambda"], t["experiment_mt1"], "Table 5 experiment"),
    ]
    _response(
        path, geom, title, [(t["k"], t["zeta_a"], f"k = {t['k']:g}, zeta_a = {t['zeta_a']:g}")], markers
    )


def _fig16(path: Path, geom: RigGeometry, title: str) -> None:
    t = PAPER_TABLE6
    hinf = optima.hinf_optimum(t["k"], PAPER_ZETA1)
    points = [
        (t["k"], t["zeta_a"], f"k = {t['k']:g}, zeta_a = {t['zeta_a']:g} (lambda = 1 optimum)"),
        (t["k"], hinf.zeta_a_opt, f"k = {t['k']:g}, zeta_a = {hinf.zeta_a_opt:.3f} (H-infinity)"),
    ]
    markers = [
        (t["lambda"], t["theory_mt1"], "Table 6 theory (paper)"),
        (t["lambda"], t["experiment_mt1"], "Table 6 experiment"),
    ]
    _response(path, geom, title, points, markers)


def _labels(ax: plt.Axes, xlabel: str, ylabel: str, title: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.35)
    ax.legend(fontsize=7)


_FIGURES = (
    ("fig02_k_vs_pi_over_nt", "Fig 2: k vs pi/Nt for d_c = 10, 20, 30 mm", _fig2),
    ("fig03_zeta_a_vs_pi_over_nt", "Fig 3: zeta_a vs pi/Nt, l_pipe = 3 m", _fig3),
    ("fig04_zeta_a_vs_k", "Fig 4: zeta_a vs k, l_pipe = 3 m, with the optima", _fig4),
    ("fig06_mt1_vs_lambda_k", "Fig 6: Mt1 vs lambda for k = 0.2, 0.4, 0.6 (zeta_a = 0.3)", _fig6),
    ("fig07_mt1_vs_lambda_zeta_a", "Fig 7: Mt1 vs lambda for zeta_a = 0.2, 0.3, 0.4 (k = 0.3)", _fig7),
    (
        "fig08_mt1_vs_zeta_a",
        "Fig 8: Mt1(lambda = 1) vs zeta_a, k = 0.025, 0.05, 0.075",
        lambda p, g, t: _mt1_vs_zeta(p, g, t, (0.025, 0.05, 0.075)),
    ),
    (
        "fig09_mt1_vs_zeta_a",
        "Fig 9: Mt1(lambda = 1) vs zeta_a, k = 0.1, 0.2, 0.3",
        lambda p, g, t: _mt1_vs_zeta(p, g, t, (0.1, 0.2, 0.3)),
    ),
    (
        "fig10_mt1_vs_zeta_a",
        "Fig 10: Mt1(lambda = 1) vs zeta_a, k = 0.4, 0.5, 0.6",
        lambda p, g, t: _mt1_vs_zeta(p, g, t, (0.4, 0.5, 0.6)),
    ),
    (
        "fig11_mt1_vs_zeta_a",
        "Fig 11: Mt1(lambda = 1) vs zeta_a, k = 0.7, 0.8, 0.9",
        lambda p, g, t: _mt1_vs_zeta(p, g, t, (0.7, 0.8, 0.9)),
    ),
    (
        "fig12_mt1_vs_zeta_a_all",
        "Fig 12: Mt1(lambda = 1) vs zeta_a, k = 0.025 to 0.9",
        lambda p, g, t: _mt1_vs_zeta(p, g, t, optima.TABLE3_K),
    ),
    ("fig14_case1", "Fig 14: case 1, zeta1 = 0.133", _fig14),
    ("fig15_k02_zeta02", "Fig 15: k = 0.2, zeta_a = 0.2, zeta1 = 0.133", _fig15),
    ("fig16_k04_zeta033", "Fig 16: k = 0.4, zeta_a_opt = 0.33, zeta1 = 0.133", _fig16),
)
