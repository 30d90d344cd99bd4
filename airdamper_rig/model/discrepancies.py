"""The paper's known errors, as data: what it prints, the correct value (computed from the model), and why.

Only the paper's printed numbers are constants here; every corrected number is computed by the model
(damper, frf, optima), so a change in the model shows up here and in `airdamper theory discrepancies`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import TypedDict

import numpy as np

from airdamper_rig.model import damper, frf, optima
from airdamper_rig.model.geometry import DEFAULT_GEOMETRY, RigGeometry

PAPER_ZETA1 = 0.133
PAPER_TABLE3: dict[float, tuple[float, float]] = {
    # k: (Mt1_min, zeta_a_opt) as printed, zeta1 = 0.133, lambda = 1
    0.025: (3.763, 0.06),
    0.05: (3.642, 0.09),
    0.075: (3.529, 0.11),
    0.1: (3.422, 0.13),
    0.2: (3.054, 0.21),
    0.3: (2.765, 0.27),
    0.4: (2.538, 0.33),
    0.5: (2.356, 0.38),
    0.6: (2.209, 0.44),
    0.7: (2.089, 0.48),
    0.8: (1.989, 0.52),
    0.9: (1.905, 0.57),
}
PAPER_TABLE2: tuple[tuple[float, float, float, float], ...] = (
    # (k, zeta_a, peak Mt1, lambda at peak) as printed, zeta1 = 0.133 (Figs 6 and 7)
    (0.2, 0.3, 3.48, 0.92),
    (0.4, 0.3, 2.89, 0.96),
    (0.6, 0.3, 2.48, 0.98),
    (0.3, 0.2, 2.0, 0.98),
    (0.3, 0.3, 1.55, 1.08),
    (0.3, 0.4, 2.92, 1.15),
)
PAPER_TABLE4 = {"theory_mt1": 3.798, "theory_lambda": 0.98, "experiment_mt1": 3.70, "experiment_lambda": 1.25}
PAPER_TABLE5 = {
    "k": 0.2,
    "zeta_a": 0.2,
    "theory_mt1": 1.89,
    "theory_lambda": 0.98,
    "experiment_mt1": 1.80,
    "experiment_lambda": 1.29,
}
PAPER_TABLE6 = {"k": 0.4, "zeta_a": 0.33, "theory_mt1": 2.55, "experiment_mt1": 2.10, "lambda": 1.0}
PAPER_EQ5_CONSTANT = 0.00403146  # k = C d_c (pi/Nt), SI
PAPER_EQ5_RATIOS = {"p1": 0.985, "p2": 0.333, "p3": 0.5}


class _PaperPipes(TypedDict):
    pipe_length_m: float
    pipe_diameters_m: tuple[float, ...]
    pi_over_nt_pa: tuple[float, float]


PAPER_PIPES: _PaperPipes = {
    "pipe_length_m": 3.0,
    "pipe_diameters_m": (1.5e-3, 2.0e-3, 2.5e-3),
    "pi_over_nt_pa": (500.0, 6000.0),
}
PAPER_POINT = {"k": 0.4, "zeta_a": 0.33}


@dataclass(frozen=True)
class Discrepancy:
    """One error of the paper: where, what it says, the corrected value, why; ``values`` for machines."""

    id: str
    where: str
    paper: str
    correct: str
    why: str
    values: dict[str, float | list[float]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def eq4_constant(
    p1: float, p2: float, p3: float, polytropic_index: float, spring_rate_n_per_m: float
) -> float:
    """Eq 4's constant C in k = C d_c (pi/Nt): n pi (p1^2 - p2^2) / (2 p3 k1) [1/Pa/m]."""
    return polytropic_index * math.pi * (p1**2 - p2**2) / (2.0 * p3 * spring_rate_n_per_m)


def printed_q2(geom: RigGeometry) -> float:
    """Eq 10's Q2 as printed: w1 [(d_p^2 - d_r^2)/4]^2 128 mu l_pipe / d_pipe^4 (wrong by a factor k1/pi)."""
    quarter = (geom.piston_diameter_m**2 - geom.rod_diameter_m**2) / 4.0
    return (
        geom.natural_frequency_rad_s
        * quarter**2
        * 128.0
        * geom.air_viscosity_pa_s
        * geom.pipe_length_m
        / geom.pipe_diameter_m**4
    )


def known_discrepancies(geom: RigGeometry = DEFAULT_GEOMETRY) -> list[Discrepancy]:
    """Every known error of the paper, each corrected value computed from the model for ``geom``."""
    return [
        _eq5(geom),
        _eq10(geom),
        _eq13(),
        _eq15(),
        _table3(),
        _table2(),
        _table4(),
        _table5(),
        _table6(),
        _experiment_frequency(),
        _pipes(geom),
        _topology(geom),
        _maxwell_limit(geom),
    ]


def _peak(model: str, k: float = 1.0, zeta_a: float = 1.0, nt: float | None = None) -> tuple[float, float]:
    return optima.peak_transmissibility(k, zeta_a, PAPER_ZETA1, model=model, tank_volume_ratio=nt)


def _eq5(geom: RigGeometry) -> Discrepancy:
    r = PAPER_EQ5_RATIOS
    n, k1 = geom.polytropic_index, geom.spring_rate_n_per_m
    implied_p1 = math.sqrt(PAPER_EQ5_CONSTANT * 2.0 * r["p3"] * k1 / (n * math.pi) + r["p2"] ** 2)
    stated = eq4_constant(r["p1"], r["p2"], r["p3"], n, k1)
    model = damper.spring_per_pi_over_nt_m(geom) / (k1 * geom.cylinder_bore_m)
    table1_p1 = geom.piston_diameter_m / geom.cylinder_bore_m
    return Discrepancy(
        id="eq5_p1",
        where="eq 5 (and eq 4's ratios)",
        paper=f"k = {PAPER_EQ5_CONSTANT} d_c (pi/Nt), for p1 = {r['p1']}, p2 = {r['p2']}, p3 = {r['p3']}",
        correct=(
            f"the constant implies p1 = {implied_p1:.4f}, not {r['p1']} (which gives {stated:.6g}); "
            f"Table 1 (p1 = d_p/d_c = {table1_p1:.4f}) gives {model:.6g}: compute it from the geometry"
        ),
        why="eq 4 with the stated ratios does not give the printed constant; the text also gives "
        "d_p = 29.95 mm where Table 1 has 29.85 mm",
        values={
            "paper_constant": PAPER_EQ5_CONSTANT,
            "implied_p1": implied_p1,
            "constant_for_stated_p1": stated,
            "constant_for_table1": model,
        },
    )


def _eq10(geom: RigGeometry) -> Discrepancy:
    printed, correct = printed_q2(geom), damper.q2_coefficient(geom)
    return Discrepancy(
        id="eq10_q2",
        where="eq 10",
        paper=f"Q2 = w1 [(d_p^2 - d_r^2)/4]^2 128 mu l_pipe / d_pipe^4 = {printed:.4g} for the default rig",
        correct=f"Q2 = c_a / (2 sqrt(k1 m1)) = pi w1 [(d_p^2 - d_r^2)/4]^2 128 mu l_pipe / (k1 d_pipe^4) "
        f"= {correct:.4g} (ratio {printed / correct:.4g} = k1/pi)",
        why="zeta_a sqrt(k) = c_a / (2 m1 w_a) sqrt(k_a/k1) = c_a / (2 sqrt(k1 m1)); "
        "the printed form drops pi/k1",
        values={"paper_q2": printed, "correct_q2": correct, "ratio": printed / correct},
    )


def _eq13() -> Discrepancy:
    return Discrepancy(
        id="eq13",
        where="eq 13",
        paper="-c_a (y' - x1') - k_a (y' - u) = 0",
        correct="c_a (x1' - y') = k_a (y - u)",
        why="the air spring between the Maxwell node y and the base carries a force proportional to its "
        "deflection y - u, not to a velocity; eq 15 follows only from the corrected form",
    )


def _eq15() -> Discrepancy:
    k, z = PAPER_POINT["k"], PAPER_POINT["zeta_a"]
    printed = float(frf.mt1_eq15_printed(1.0, k, z, PAPER_ZETA1))
    exact = float(np.abs(frf.frf_maxwell(1.0, k, z, PAPER_ZETA1)))
    return Discrepancy(
        id="eq15",
        where="eq 15",
        paper="a2 = 2 (zeta1 + sqrt(k) zeta_a), delta = sqrt(k) / zeta_a",
        correct=f"a2 = 2 zeta1, delta = sqrt(k) / (2 zeta_a); at k = {k}, zeta_a = {z}, lambda = 1: "
        f"Mt1 = {exact:.4f} (as printed: {printed:.4f})",
        why="the corrected eq 15 equals |X1/U| of the Maxwell model's exact complex FRF and reproduces "
        "Table 3; the printed one does neither",
        values={"paper_mt1": printed, "correct_mt1": exact},
    )


def _table3() -> Discrepancy:
    ks = [k for k in PAPER_TABLE3 if k >= 0.5]
    exact = [float(z) for z in optima.zeta_a_opt_lambda1(np.array(ks), PAPER_ZETA1)]
    paper = [PAPER_TABLE3[k][1] for k in ks]
    return Discrepancy(
        id="table3_zeta_a_opt",
        where="Table 3, zeta_a_opt for k >= 0.5",
        paper=", ".join(f"{z:.2f}" for z in paper) + " (k = " + ", ".join(f"{k:g}" for k in ks) + ")",
        correct=", ".join(f"{z:.3f}" for z in exact)
        + " (closed form; its Mt1_min match the paper's to 3 decimals)",
        why="the printed optima drift low as k grows, although the printed Mt1_min are those of the "
        "true optimum",
        values={"k": ks, "paper_zeta_a_opt": paper, "zeta_a_opt": exact},
    )


def _table2() -> Discrepancy:
    peaks = [_peak("paper", k, z) for k, z, _, _ in PAPER_TABLE2]
    paper = "; ".join(f"k {k:g} zeta_a {z:g}: {m:.2f} at {lam:.2f}" for k, z, m, lam in PAPER_TABLE2)
    exact = "; ".join(
        f"k {k:g} zeta_a {z:g}: {m:.3f} at {lam:.3f}"
        for (k, z, _, _), (m, lam) in zip(PAPER_TABLE2, peaks, strict=True)
    )
    return Discrepancy(
        id="table2",
        where="Table 2 (Figs 6, 7): peak Mt1 and its lambda",
        paper=paper,
        correct=exact,
        why="the printed peaks do not follow from the paper's own Maxwell model (zeta1 = 0.133)",
        values={
            "paper_peak_mt1": [row[2] for row in PAPER_TABLE2],
            "peak_mt1": [m for m, _ in peaks],
            "lambda_peak": [lam for _, lam in peaks],
        },
    )


def _table4() -> Discrepancy:
    m, lam = _peak("case1")
    t = PAPER_TABLE4
    return Discrepancy(
        id="table4",
        where="Table 4, theoretical case 1 peak",
        paper=f"{t['theory_mt1']} at lambda {t['theory_lambda']}",
        correct=f"{m:.3f} at lambda {lam:.3f}",
        why="the printed theoretical peak is not the maximum of eq 14 with zeta1 = 0.133",
        values={"paper_mt1": t["theory_mt1"], "peak_mt1": m, "lambda_peak": lam},
    )


def _table5() -> Discrepancy:
    t = PAPER_TABLE5
    m, lam = _peak("paper", t["k"], t["zeta_a"])
    return Discrepancy(
        id="table5",
        where="Table 5, theoretical peak for k = 0.2, zeta_a = 0.2",
        paper=f"{t['theory_mt1']} at lambda {t['theory_lambda']}",
        correct=f"{m:.3f} at lambda {lam:.3f}",
        why="the Maxwell model at k = 0.2, zeta_a = 0.2 barely lowers the case 1 peak; 1.89 is not its value",
        values={"paper_mt1": t["theory_mt1"], "peak_mt1": m, "lambda_peak": lam},
    )


def _table6() -> Discrepancy:
    t = PAPER_TABLE6
    at_1 = float(np.abs(frf.frf_maxwell(1.0, t["k"], t["zeta_a"], PAPER_ZETA1)))
    m, lam = _peak("paper", t["k"], t["zeta_a"])
    return Discrepancy(
        id="table6",
        where="Table 6, theoretical Mt1 for k = 0.4, zeta_a_opt = 0.33",
        paper=f"{t['theory_mt1']} at lambda {t['lambda']} (called the resonant minimum)",
        correct=f"Mt1(lambda = 1) = {at_1:.3f}; the curve's peak is {m:.3f} at lambda {lam:.3f}",
        why="the lambda = 1 optimum minimises Mt1 at lambda = 1 only; the resonant peak lies elsewhere "
        "and is higher",
        values={"paper_mt1": t["theory_mt1"], "mt1_at_lambda1": at_1, "peak_mt1": m, "lambda_peak": lam},
    )


def _experiment_frequency() -> Discrepancy:
    _, lam4 = _peak("case1")
    _, lam5 = _peak("paper", PAPER_TABLE5["k"], PAPER_TABLE5["zeta_a"])
    ratios = [PAPER_TABLE4["experiment_lambda"] / lam4, PAPER_TABLE5["experiment_lambda"] / lam5]
    return Discrepancy(
        id="experiment_natural_frequency",
        where="Tables 4, 5: experimental peak frequency",
        paper="experiment agrees with theory",
        correct=f"the measured peaks sit at {ratios[0]:.3f}x and {ratios[1]:.3f}x the model's peak frequency",
        why="the rig's natural frequency was probably about 25 % above the nominal sqrt(k1/m1) "
        "(stiffer spring or smaller moving mass)",
        values={"frequency_ratio": ratios},
    )


def _pipes(geom: RigGeometry) -> Discrepancy:
    g = geom.replace(pipe_length_m=PAPER_PIPES["pipe_length_m"])
    q1 = damper.q1_coefficient(g)
    p_lo, p_hi = PAPER_PIPES["pi_over_nt_pa"]
    d_lo, d_hi = min(PAPER_PIPES["pipe_diameters_m"]), max(PAPER_PIPES["pipe_diameters_m"])
    zeta_min = q1 * g.pipe_length_m / d_hi**4 / math.sqrt(p_hi)
    zeta_max = q1 * g.pipe_length_m / d_lo**4 / math.sqrt(p_lo)
    optima_z = optima.zeta_a_opt_lambda1(np.array(optima.TABLE3_K), PAPER_ZETA1)
    point = damper.design_point(g, PAPER_POINT["k"], PAPER_POINT["zeta_a"])
    return Discrepancy(
        id="unreachable_pipes",
        where="section 2.2 and Figs 3-4: capillaries",
        paper="l_pipe = 3 m, d_pipe = 1.5-2.5 mm with pi/Nt = 500-6000 Pa give useful damping",
        correct=f"they give zeta_a = {zeta_min:.2f} to {zeta_max:.1f}, far above the optima "
        f"{optima_z.min():.3f}-{optima_z.max():.3f}; k = 0.4, zeta_a = 0.33 needs d_pipe = "
        f"{point.pipe_diameter_for_length_m * 1e3:.2f} mm at l_pipe = 3 m "
        f"(pi/Nt = {point.pi_over_nt_pa:.0f} Pa)",
        why="zeta_a = Q1 (l/d^4) / sqrt(pi/Nt) with Q1 from Table 1; the paper's pipes are too thin",
        values={
            "zeta_a_min": zeta_min,
            "zeta_a_max": zeta_max,
            "optimum_zeta_a_min": float(optima_z.min()),
            "optimum_zeta_a_max": float(optima_z.max()),
            "pipe_diameter_m_for_point": point.pipe_diameter_for_length_m,
        },
    )


def _topology(geom: RigGeometry) -> Discrepancy:
    k, z, nt = PAPER_POINT["k"], PAPER_POINT["zeta_a"], geom.tank_volume_ratio
    m_paper, lam_paper = _peak("paper", k, z)
    m_phys, lam_phys = _peak("physical", k, z, nt)
    return Discrepancy(
        id="maxwell_topology",
        where="Fig 1(b), Fig 5(b), eqs 12-13: damper model",
        paper="tank air spring k_a in series with the capillary dashpot c_a (Maxwell element)",
        correct=f"cylinder spring K_c = Nt k_a in series with (k_a || c_a); static stiffness k Nt/(Nt+1) = "
        f"{k * nt / (nt + 1):.3f} k1, not 0. At k = {k}, zeta_a = {z}, Nt = {nt:g}: peak {m_phys:.3f} at "
        f"lambda {lam_phys:.3f} (Maxwell: {m_paper:.3f} at {lam_paper:.3f})",
        why="a closed air volume is a spring at every frequency: the cylinder air is compressed before "
        "any air flows through the capillary",
        values={
            "paper_peak_mt1": m_paper,
            "paper_lambda_peak": lam_paper,
            "physical_peak_mt1": m_phys,
            "physical_lambda_peak": lam_phys,
        },
    )


def _maxwell_limit(geom: RigGeometry) -> Discrepancy:
    pressure = float(damper.pressure_for_zeta_a(geom, PAPER_POINT["zeta_a"]))
    props = damper.damper_properties(geom, pressure)
    kc = float(props.cylinder_spring_n_per_m) / geom.spring_rate_n_per_m
    return Discrepancy(
        id="maxwell_limit_spring",
        where="the Maxwell idealisation (large tank)",
        paper="the Maxwell element's spring is the tank spring k_a = 2 n pi s^2 / v_t",
        correct=f"as Nt grows at fixed pressure the device tends to a Maxwell element whose spring is the "
        f"CYLINDER spring K_c = 2 n pi s^2 / v_c: {kc:.3g} k1 at {pressure / 1e5:.3g} bar, where k = "
        f"{float(props.k):.3g}",
        why="k_a = K_c / Nt vanishes as Nt grows, leaving K_c in series with c_a",
        values={"pressure_pa": pressure, "k": float(props.k), "cylinder_spring_k": kc},
    )
