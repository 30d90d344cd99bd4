"""Physics real-time factor of the plant on one core (goal >= 100x), its accuracy, and the rig loop's speed.

Real-time factor = plant seconds / CPU seconds of this process (pinned to one core), so other load on the
machine does not count against it; wall-clock factors are reported alongside.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from airdamper_rig.model.damper import damper_properties
from airdamper_rig.model.frf import frf_three_element
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.plant import Plant, PlantConfig, PlantInputs, steady_state_frf
from airdamper_rig.sim.rig import SimConfig, SimRig, open_boards

PLANT_SECONDS = 20.0
SAMPLE_RATES_HZ = (500.0, 500.0, 100.0, 100.0, 100.0)  # two LVDTs, cam, pressure, ground truth


def _sample_times(t0: float, t1: float) -> np.ndarray:
    grids = [np.arange(math.ceil(t0 * r), math.floor(t1 * r) + 1) / r for r in SAMPLE_RATES_HZ]
    times = np.unique(np.concatenate(grids))
    return times[(times > t0) & (times <= t1)]


def _plant_case(model: str, pressure_pa: float, chunk_s: float, stroke_m: float = 1.5e-3) -> dict:
    geometry = RigGeometry()
    plant = Plant(PlantConfig(geometry=geometry, model=model, eccentricity_m=stroke_m), pressure_pa)
    w = geometry.natural_frequency_rad_s
    plant.set_cam_speed(w)
    inputs = PlantInputs(cam_speed_command_rad_s=w)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    while plant.t_s < PLANT_SECONDS - 1e-9:
        t1 = plant.t_s + chunk_s
        plant.advance(t1, inputs, _sample_times(plant.t_s, t1))
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return {
        "case": f"{model}, {pressure_pa / 1e5:g} bar, U {stroke_m * 1e3:g} mm at f1, "
        f"chunk {chunk_s * 1e3:g} ms",
        "rtf_cpu": PLANT_SECONDS / cpu,
        "rtf_wall": PLANT_SECONDS / wall,
    }


def _rig_case(chunk_s: float, valve_period_s: float = 0.0, emit: bool = True) -> dict:
    """The rig loop (plant + sensors + the four emulated boards writing frames to their ptys, no host),
    cam at f1; ``valve_period_s`` > 0 changes the valve command that often (as a PID loop would)."""
    config = SimConfig()
    rig = SimRig(config, open_boards(config, None))
    rig.boards["cam_motor"].commanded_speed_hz = RigGeometry().natural_frequency_hz
    rig.plant.set_cam_speed(RigGeometry().natural_frequency_rad_s)
    if not emit:
        rig._emit = lambda *_: None  # physics + scheduling only
    seconds, steps = PLANT_SECONDS, round(PLANT_SECONDS / chunk_s)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for i in range(steps):
        if valve_period_s > 0 and i % max(1, round(valve_period_s / chunk_s)) == 0:
            rig.boards["pressure"].valve_command = 0.01 * math.sin(i * chunk_s)
        rig.step(chunk_s)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    rig.close()
    what = "plant + sensors + 4 boards" if emit else "plant only, rig schedule"
    valve = (
        f", valve command changed every {valve_period_s * 1e3:g} ms" if valve_period_s else ", steady inputs"
    )
    return {
        "case": f"rig loop ({what}), chunk {chunk_s * 1e3:g} ms{valve}",
        "rtf_cpu": seconds / cpu,
        "rtf_wall": seconds / wall,
    }


def _accuracy(lam: float, rtol: float) -> dict:
    """Small-stroke steady state vs the three-element FRF at 2 bar."""
    geometry = RigGeometry()
    config = PlantConfig(eccentricity_m=1e-5, thermal_time_constant_s=0.0, rtol=rtol)
    measured = steady_state_frf(config, lam, 2.0e5)
    d = damper_properties(geometry, 2.0e5)
    theory = complex(frf_three_element(lam, float(d.k), float(d.zeta_a), 0.133, geometry.tank_volume_ratio))
    return {
        "lambda": lam,
        "rtol": rtol,
        "magnitude_error": abs(measured) / abs(theory) - 1.0,
        "phase_error_deg": math.degrees(np.angle(measured / theory)),
    }


def run() -> dict:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cases = [
        _plant_case("physical", 2.0e5, 0.01),
        _plant_case("physical", 6.0e5, 0.01),
        _plant_case("physical", 6.0e5, 1.0),
        _plant_case("paper", 2.0e5, 0.01),
        _rig_case(0.01, emit=False),
        _rig_case(0.01, valve_period_s=0.05, emit=False),
        _rig_case(0.1, emit=False),
        _rig_case(1.0, emit=False),
        _rig_case(0.01),
        _rig_case(0.01, valve_period_s=0.05),
        _rig_case(1.0),
    ]
    accuracy = [_accuracy(lam, 1e-8) for lam in (0.5, 1.0, 2.2)]
    lines = [
        "Physics real-time factor on one core (plant seconds per CPU second; goal >= 100x), "
        f"{PLANT_SECONDS:g} s of plant, outputs at the board rates (2 x 500 + 3 x 100 Hz):",
        "",
        "| case | RTF (CPU) | RTF (wall) |",
        "|---|---|---|",
        *(f"| {c['case']} | {c['rtf_cpu']:.0f}x | {c['rtf_wall']:.0f}x |" for c in cases),
        "",
        "Accuracy, small stroke (U = 10 um), 2 bar, vs `frf_three_element` (LSODA rtol 1e-8):",
        "",
        "| lambda | magnitude error | phase error [deg] |",
        "|---|---|---|",
        *(f"| {a['lambda']:g} | {a['magnitude_error']:.1e} | {a['phase_error_deg']:.1e} |" for a in accuracy),
    ]
    return {"cases": cases, "accuracy": accuracy, "markdown": "\n".join(lines)}


if __name__ == "__main__":
    print(run()["markdown"])
