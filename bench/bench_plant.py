"""Plant real-time factor on one core, new (dopri5, numba) vs old (LSODA), its accuracy, and the rig loop.

Real-time factor = plant seconds / CPU seconds of this process (pinned to one core), so other load on the
machine does not count against it; wall-clock factors are reported alongside. Goal (issue 10): >= 500x at
10 ms chunks, so the whole graph can run >= 20x. The sample instants (2 x 500 + 3 x 100 Hz, the boards and
the ground truth) are built before the timed loop: only the plant is timed. At 10 ms chunks the valve command
changes every chunk, as the PID loop does, so LSODA restarts every chunk.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from airdamper_rig.model.damper import damper_properties
from airdamper_rig.model.frf import frf_three_element
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.plant import INTEGRATORS, Plant, PlantConfig, PlantInputs, steady_state_frf
from airdamper_rig.sim.rig import SimConfig, SimRig, open_boards

PLANT_SECONDS = {"dopri5": 20.0, "lsoda": 5.0}
SAMPLE_RATES_HZ = (500.0, 500.0, 100.0, 100.0, 100.0)  # two LVDTs, cam, pressure, ground truth
REPO = Path(__file__).resolve().parents[1]


def _sample_times(t0: float, t1: float) -> np.ndarray:
    grids = [np.arange(math.ceil(t0 * r), math.floor(t1 * r) + 1) / r for r in SAMPLE_RATES_HZ]
    times = np.unique(np.concatenate(grids))
    return times[(times > t0) & (times <= t1)]


def _timed(seconds: float, run) -> tuple[float, float]:
    """(RTF on CPU time, RTF on wall time) of ``run()`` covering ``seconds`` of plant time."""
    cpu0, wall0 = time.process_time(), time.perf_counter()
    run()
    return seconds / (time.process_time() - cpu0), seconds / (time.perf_counter() - wall0)


def _plant_case(integrator: str, model: str, pressure_pa: float, chunk_s: float) -> dict:
    """U 1.5 mm at f1; at chunks below 1 s a new valve command (+/- 1e-3, a PID's trim) every chunk."""
    geometry = RigGeometry()
    config = PlantConfig(geometry=geometry, model=model, integrator=integrator)
    plant = Plant(config, pressure_pa)
    w = geometry.natural_frequency_rad_s
    plant.set_cam_speed(w)
    seconds = PLANT_SECONDS[integrator]
    n = round(seconds / chunk_s)
    ends = [(i + 1) * chunk_s for i in range(n)]
    samples = [_sample_times(i * chunk_s, t1) for i, t1 in enumerate(ends)]
    trim = 0.0 if chunk_s >= 1.0 else 1e-3
    inputs = [PlantInputs(cam_speed_command_rad_s=w, valve_command=trim * (-1) ** i) for i in range(n)]

    def run() -> None:
        for t1, u, s in zip(ends, inputs, samples, strict=True):
            plant.advance(t1, u, s)

    rtf_cpu, rtf_wall = _timed(seconds, run)
    valve = ", valve changed every chunk" if trim else ", steady inputs"
    return {
        "integrator": integrator,
        "case": f"{model}, {pressure_pa / 1e5:g} bar, U 1.5 mm at f1, chunk {chunk_s * 1e3:g} ms{valve}",
        "rtf_cpu": rtf_cpu,
        "rtf_wall": rtf_wall,
        "steps_per_s": plant.steps / seconds,
        "lsoda_fallbacks": plant.lsoda_fallbacks,
    }


def _rig_case(integrator: str, chunk_s: float, emit: bool) -> dict:
    """The rig loop (schedules, plant, sensors, the four emulated boards writing to their ptys, no host),
    cam at f1, the valve command changed every chunk."""
    config = SimConfig(plant=PlantConfig(integrator=integrator))
    rig = SimRig(config, open_boards(config, None))
    rig.boards["cam_motor"].commanded_speed_hz = RigGeometry().natural_frequency_hz
    rig.plant.set_cam_speed(RigGeometry().natural_frequency_rad_s)
    if not emit:
        rig._emit = lambda *_: None  # physics + scheduling only
    seconds = PLANT_SECONDS[integrator]

    def run() -> None:
        for i in range(round(seconds / chunk_s)):
            rig.boards["pressure"].valve_command = 1e-3 * (-1) ** i
            rig.step(chunk_s)

    rtf_cpu, rtf_wall = _timed(seconds, run)
    rig.close()
    what = "plant + sensors + 4 boards" if emit else "plant + schedules"
    return {
        "integrator": integrator,
        "case": f"rig loop ({what}), chunk {chunk_s * 1e3:g} ms, valve changed every chunk",
        "rtf_cpu": rtf_cpu,
        "rtf_wall": rtf_wall,
    }


def _accuracy(integrator: str, lam: float) -> dict:
    """Small-stroke steady state vs the three-element FRF at 2 bar."""
    geometry = RigGeometry()
    config = PlantConfig(eccentricity_m=1e-5, thermal_time_constant_s=0.0, integrator=integrator)
    measured = steady_state_frf(config, lam, 2.0e5)
    d = damper_properties(geometry, 2.0e5)
    theory = complex(frf_three_element(lam, float(d.k), float(d.zeta_a), 0.133, geometry.tank_volume_ratio))
    return {
        "integrator": integrator,
        "lambda": lam,
        "magnitude_error": abs(measured) / abs(theory) - 1.0,
        "phase_error_deg": math.degrees(np.angle(measured / theory)),
    }


def _full_stroke_vs_lsoda(lam: float) -> dict:
    """Default plant (U 1.5 mm, thermal relaxation), 2 bar: dopri5's Mt1 against LSODA's."""
    fast, reference = (steady_state_frf(PlantConfig(integrator=i), lam, 2.0e5) for i in ("dopri5", "lsoda"))
    return {
        "lambda": lam,
        "magnitude_error": abs(fast) / abs(reference) - 1.0,
        "phase_error_deg": math.degrees(np.angle(fast / reference)),
    }


_SUBPROCESS_CASE = """
import time
c0 = time.process_time()
from bench.bench_plant import _plant_case
imported = time.process_time() - c0
print(imported, _plant_case("dopri5", "physical", 6.0e5, 0.01)["rtf_cpu"])
"""


def _subprocess(env: dict[str, str]) -> tuple[float, float]:
    """(CPU seconds to import the plant, dopri5 RTF at 10 ms chunks) in a fresh interpreter."""
    out = subprocess.run(
        [sys.executable, "-c", _SUBPROCESS_CASE],
        cwd=REPO,
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return float(out[0]), float(out[1])


def _numba_costs() -> dict:
    """What numba costs and buys: a cold compile (empty cache), a warm import, and the same dopri5 code
    run as plain Python (NUMBA_DISABLE_JIT=1), the best a numpy-free Python stepper could do."""
    with tempfile.TemporaryDirectory() as cache:
        cold_import_s, _ = _subprocess({"NUMBA_CACHE_DIR": cache})
        warm_import_s, warm_rtf = _subprocess({"NUMBA_CACHE_DIR": cache})
    python_import_s, python_rtf = _subprocess({"NUMBA_DISABLE_JIT": "1"})
    return {
        "cold_import_cpu_s": cold_import_s,
        "warm_import_cpu_s": warm_import_s,
        "python_import_cpu_s": python_import_s,
        "rtf_compiled": warm_rtf,
        "rtf_plain_python": python_rtf,
    }


def run() -> dict:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cases = []
    for integrator in INTEGRATORS:
        cases += [
            _plant_case(integrator, "physical", 2.0e5, 0.01),
            _plant_case(integrator, "physical", 6.0e5, 0.01),
            _plant_case(integrator, "physical", 2.0e5, 1.0),
            _plant_case(integrator, "physical", 6.0e5, 1.0),
            _plant_case(integrator, "paper", 2.0e5, 0.01),
            _rig_case(integrator, 0.01, emit=False),
            _rig_case(integrator, 0.01, emit=True),
            _rig_case(integrator, 0.2, emit=True),
        ]
    by_case: dict[str, dict[str, dict]] = {}
    for c in cases:
        by_case.setdefault(c["case"], {})[c["integrator"]] = c
    accuracy = [_accuracy(i, lam) for i in INTEGRATORS for lam in (0.5, 1.0, 2.2)]
    full_stroke = [_full_stroke_vs_lsoda(lam) for lam in (0.5, 1.0, 2.2)]
    costs = _numba_costs()
    lines = [
        f"Plant real-time factor on one core (plant seconds per CPU second; goal >= 500x at 10 ms chunks); "
        f"{PLANT_SECONDS['dopri5']:g} s (dopri5) / {PLANT_SECONDS['lsoda']:g} s (LSODA) of plant, states at "
        "the board instants (2 x 500 + 3 x 100 Hz):",
        "",
        "| case | new: dopri5 (numba) | old: LSODA | dopri5 steps per plant s |",
        "|---|---|---|---|",
        *(
            f"| {name} | {c['dopri5']['rtf_cpu']:.0f}x | {c['lsoda']['rtf_cpu']:.0f}x | "
            f"{c['dopri5'].get('steps_per_s', float('nan')):.0f} |"
            for name, c in by_case.items()
        ),
        "",
        f"numba: a cold compile costs {costs['cold_import_cpu_s']:.1f} CPU s once per checkout (on-disk "
        f"cache), a warm import {costs['warm_import_cpu_s']:.2f} CPU s per process (plain-Python import "
        f"{costs['python_import_cpu_s']:.2f} s). The same dopri5 code run as plain Python "
        f"(NUMBA_DISABLE_JIT=1): {costs['rtf_plain_python']:.1f}x at 6 bar / 10 ms chunks, against "
        f"{costs['rtf_compiled']:.0f}x compiled.",
        "",
        "Accuracy, small stroke (U = 10 um), 2 bar, vs `frf_three_element` (rtol 1e-8):",
        "",
        "| integrator | lambda | magnitude error | phase error [deg] |",
        "|---|---|---|---|",
        *(
            f"| {a['integrator']} | {a['lambda']:g} | {a['magnitude_error']:.1e} | "
            f"{a['phase_error_deg']:.1e} |"
            for a in accuracy
        ),
        "",
        "Full stroke (U = 1.5 mm, thermal relaxation), 2 bar: dopri5's Mt1 vs LSODA's:",
        "",
        "| lambda | magnitude difference | phase difference [deg] |",
        "|---|---|---|",
        *(
            f"| {a['lambda']:g} | {a['magnitude_error']:.1e} | {a['phase_error_deg']:.1e} |"
            for a in full_stroke
        ),
    ]
    return {
        "cases": cases,
        "accuracy": accuracy,
        "full_stroke_vs_lsoda": full_stroke,
        "numba": costs,
        "markdown": "\n".join(lines),
    }


if __name__ == "__main__":
    print(run()["markdown"])
