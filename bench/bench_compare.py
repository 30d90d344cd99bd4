"""`airdamper compare` on curves the real estimator measured: how often two runs of one rig are called
different (goal: not, in >= 95 % of pairs) and how often a 1 % stiffer true spring is found (goal >= 95 %).

No ROS: the plant ODE (physical model, full stroke, thermal relaxation) sampled like the sim's LVDT boards
(250 Hz, own clocks, 7 um noise, 12-bit quantisation) feeds the estimator pipeline, which knows only the
nominal rig, through the default 17-point sweep at 2 bar; each seed is one run. The stiffer rig has
spring_rate 1.01 x 970 N/m in the plant only. Every pair of runs is compared (pairs share runs, so they are
not independent; the run counts are in the result).
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Any

import numpy as np

RATE_HZ = 250.0
NOMINAL_RUNS = 12
STIFF_RUNS = 6


def measure(seed: int, spring_scale: float) -> list[dict[str, float]]:
    """One sweep's points (curve.csv rows) on a rig whose true spring is ``spring_scale`` x nominal."""
    from airdamper_rig.estimation.pipeline import EstimatorConfig, TransmissibilityPipeline
    from airdamper_rig.estimation.sweep_plan import DEFAULT_LAMBDAS
    from airdamper_rig.estimation.synthetic import LVDT_LSB_M
    from airdamper_rig.model.geometry import RigGeometry
    from airdamper_rig.model.plant import OMEGA, X1, Plant, PlantConfig, PlantInputs

    nominal = RigGeometry()
    true = nominal.replace(spring_rate_n_per_m=spring_scale * nominal.spring_rate_n_per_m)
    plant = Plant(PlantConfig(geometry=true), 2.0e5)
    pipe = TransmissibilityPipeline(
        EstimatorConfig(natural_frequency_hz=nominal.natural_frequency_hz), nominal
    )
    rng = np.random.default_rng(seed)
    drift = 1.0 + rng.uniform(-30e-6, 30e-6)

    def lvdt(x: np.ndarray) -> np.ndarray:
        return np.asarray(np.round((x + rng.normal(0.0, 7e-6, x.size)) / LVDT_LSB_M) * LVDT_LSB_M)

    points: list[Any] = []
    t = 0.0
    for i, lam in enumerate(DEFAULT_LAMBDAS):
        inputs = PlantInputs(cam_speed_command_rad_s=2 * math.pi * lam * nominal.natural_frequency_hz)
        deadline = t + 60.0
        while len(points) <= i and t < deadline:
            k = np.arange(1, 26)
            tu, tx = t + k / RATE_HZ, t + 1.3e-3 + k / (RATE_HZ * drift)
            both = np.sort(np.concatenate([tu, tx]))
            states = plant.advance(both[-1], inputs, both)
            iu, ix = np.searchsorted(both, tu), np.searchsorted(both, tx)
            pipe.add_base(tu, lvdt(plant.base_position_m(states[iu])))
            pipe.add_sprung(tx, lvdt(states[ix, X1]))
            pipe.add_cam(tu[::5], states[iu[::5], OMEGA])
            pressure = float(plant.operating_pressure_pa()) * (1.0 + rng.normal(0.0, 1e-3))
            pipe.add_operating_point(float(both[-1]), pressure_pa=pressure)
            points += pipe.poll()
            t = float(both[-1])
    return [p.as_row() for p in points]


def run() -> dict[str, Any]:
    from airdamper_rig.estimation.compare import Curve, compare

    started = time.perf_counter()
    nominal = [Curve.from_rows(f"n{s}", measure(s, 1.0)) for s in range(NOMINAL_RUNS)]
    stiff = [Curve.from_rows(f"s{s}", measure(100 + s, 1.01)) for s in range(STIFF_RUNS)]
    same = [bool(compare(a, b).significant) for a, b in itertools.combinations(nominal, 2)]
    changed = [bool(compare(a, b).significant) for a, b in itertools.product(nominal, stiff)]
    z_same = [d.z for a, b in itertools.combinations(nominal, 2) for d in compare(a, b).points]
    result = {
        "nominal_runs": NOMINAL_RUNS,
        "stiff_runs": STIFF_RUNS,
        "same_rig_pairs": len(same),
        "same_rig_not_significant": 1.0 - float(np.mean(same)),
        "stiffer_pairs": len(changed),
        "stiffer_significant": float(np.mean(changed)),
        "same_rig_point_z_std": float(np.std(z_same)),
        "cpu_wall_s": round(time.perf_counter() - started, 1),
    }
    result["markdown"] = (
        "| pairs | called different |\n|---|---|\n"
        f"| same rig, different seeds ({len(same)} pairs of {NOMINAL_RUNS} runs) | "
        f"{100 * float(np.mean(same)):.1f} % (goal <= 5 %) |\n"
        f"| true spring 1 % stiffer ({len(changed)} pairs, {NOMINAL_RUNS} x {STIFF_RUNS} runs) | "
        f"{100 * result['stiffer_significant']:.1f} % (goal >= 95 %) |\n\n"
        f"Std of the point z scores between runs of one rig: {result['same_rig_point_z_std']:.2f} (1 if the "
        "estimator's stds are honest)."
    )
    return result
