"""Identification that finds the rig (estimation/identification_plan.py): from a coarse scan at the starting
pressure, over rigs drawn from wide ranges (spring, structural damping, capillary), the plan puts at least one
sweep's true resonance inside the cam's range, the tuned pressure's true peak is within 1 % of the best
reachable one, and a rig whose resonance is beyond the cam at every pressure is told so in one line."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from airdamper_rig.estimation.identification import fit_curves, peak_frequency_hz, synthetic_curve
from airdamper_rig.estimation.identification_plan import (
    COARSE_LOW_RATIO,
    NextScan,
    Scan,
    UnidentifiableRigError,
    band_frequencies,
    coarse_frequencies,
    locate_response,
    plan_identification,
)
from airdamper_rig.model import optima
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.tuning import plan_tuning, predict

NOMINAL = RigGeometry()
WINDOW = (101325.0, 600000.0)  # pressure_controller's pressure_min_pa / pressure_max_pa (config/rig.yaml)
CAM_MAX_HZ = 6.0  # cam_motor's max_excitation_hz
BAND = (COARSE_LOW_RATIO * NOMINAL.natural_frequency_hz, CAM_MAX_HZ)
START_PA = 2e5
NARROW = NOMINAL.replace(spring_rate_n_per_m=1515.6, system_damping_ratio=0.10, pipe_diameter_m=1.6e-3)


def find_and_tune(rig: RigGeometry, rng: np.random.Generator) -> tuple[float, list, list[Scan]]:
    """What `airdamper tune` does without --lambda / --identify-pa, on synthetic curves of ``rig``:
    coarse scans until a plan, the planned sweeps (3e-4), a joint fit, the hinf choice. Returns the
    chosen pressure, the plan and the scans."""
    scans, curves, pressure = [], [], START_PA
    for _ in range(4):
        curve = synthetic_curve(rig, pressure, coarse_frequencies(*BAND), rng, mt1_rel_std=2e-3)
        curves.append(curve)
        scans.append(locate_response(curve))
        preliminary = fit_curves(curves, NOMINAL)
        plan = plan_identification(preliminary.geometry, WINDOW, BAND, START_PA, scans)
        if not isinstance(plan, NextScan):
            break
        pressure = plan.pressure_pa
    else:
        raise AssertionError("no plan after 4 scans")
    measured = [synthetic_curve(rig, s.pressure_pa, s.frequencies_hz, rng, mt1_rel_std=3e-4) for s in plan]
    identified = fit_curves(measured, NOMINAL)
    chosen = plan_tuning(identified.geometry, NOMINAL, *WINDOW, START_PA, criterion="hinf")
    return chosen.chosen.pressure_pa, plan, scans


def test_the_symptom_rig_is_found_above_the_cam_at_the_start_and_tuned() -> None:
    """Stiffer spring, narrower capillary: at 2 bar its resonance (7.4 Hz) is beyond the cam's 6 Hz."""
    assert peak_frequency_hz(NARROW, START_PA) > CAM_MAX_HZ
    chosen, plan, scans = find_and_tune(NARROW, np.random.default_rng(4))
    assert scans[0].where == "above"
    inside = [s for s in plan if BAND[0] < peak_frequency_hz(NARROW, s.pressure_pa) < BAND[1]]
    assert inside and all(BAND[0] <= f <= BAND[1] for s in plan for f in s.frequencies_hz)
    assert max(s.pressure_pa for s in plan) / min(s.pressure_pa for s in plan) >= 1.3  # a joint fit
    best = optima.best_pressure(NARROW, *WINDOW, criterion="hinf", model="physical")
    assert predict(NARROW, chosen).peak_mt1 <= 1.01 * best.peak_mt1


def test_a_rig_whose_resonance_is_inside_at_the_start_is_swept_there() -> None:
    rig = NOMINAL.replace(spring_rate_n_per_m=1515.6, system_damping_ratio=0.10, pipe_diameter_m=1.8e-3)
    _, plan, scans = find_and_tune(rig, np.random.default_rng(2))
    assert scans[0].where == "inside" and len(scans) == 1
    assert plan[0].pressure_pa == pytest.approx(START_PA, rel=0.03) and plan[0].inside
    peak = peak_frequency_hz(rig, START_PA)
    below, above = (
        [f for f in plan[0].frequencies_hz if f < peak],
        [f for f in plan[0].frequencies_hz if f > peak],
    )
    assert len(below) >= 5 and len(above) >= 4  # the band follows the resonance


def test_rigs_from_wide_ranges_are_tuned_or_told_why_not() -> None:
    rng = np.random.default_rng(2026)
    tuned = refused = 0
    for _ in range(14):
        rig = NOMINAL.replace(
            spring_rate_n_per_m=float(rng.uniform(700.0, 2600.0)),
            system_damping_ratio=float(rng.uniform(0.05, 0.15)),
            pipe_diameter_m=float(rng.uniform(1.5e-3, 3.0e-3)),
        )
        peaks = [peak_frequency_hz(rig, p) for p in np.geomspace(*WINDOW, 25)]
        reachable = any(BAND[0] * 1.15 < f < BAND[1] / 1.15 for f in peaks)
        try:
            chosen, _, _ = find_and_tune(rig, rng)
        except UnidentifiableRigError as exc:
            assert not reachable, (rig, exc)
            assert "\n" not in str(exc)
            refused += 1
            continue
        best = optima.best_pressure(rig, *WINDOW, criterion="hinf", model="physical")
        assert predict(rig, chosen).peak_mt1 <= 1.01 * best.peak_mt1, rig
        tuned += 1
    assert tuned >= 10 and tuned + refused == 14, (tuned, refused)


def test_a_rig_beyond_the_cam_everywhere_scans_the_window_ends_then_says_why() -> None:
    rig = NOMINAL.replace(spring_rate_n_per_m=6500.0, system_damping_ratio=0.1)  # f1 6.4 Hz: above the cam
    rng = np.random.default_rng(9)
    with pytest.raises(UnidentifiableRigError) as caught:
        find_and_tune(rig, rng)
    message = str(caught.value)
    assert message.startswith("the rig cannot be identified within the cam's range (1.24-6 Hz)")
    assert "scans at 200, 600, 101.3 kPa all rise to 6 Hz" in message
    assert "above the range at every reachable pressure (raise max_excitation_hz" in message


def test_the_band_follows_the_peak_and_stays_inside_the_range() -> None:
    band = band_frequencies(3.0, 1.24, 6.0)
    assert band[0] == pytest.approx(0.5 / 1.1 * 3.0) and max(band) <= 6.0
    assert sum(abs(f / 3.0 - 1) < 0.1 for f in band) >= 5  # dense around the resonance
    near_top = band_frequencies(5.0, 1.24, 6.0)
    assert max(near_top) <= 6.0 and sum(f > 5.0 for f in near_top) >= 2
    beyond = band_frequencies(8.0, 1.24, 6.0)  # a flank sweep over the whole range
    assert beyond[0] == pytest.approx(1.24) and beyond[-1] == pytest.approx(6.0)
    assert all(b / a > 1.015 for a, b in itertools.pairwise(beyond))


def test_locate_response_says_where_the_peak_is() -> None:
    f = np.geomspace(1.24, 6.0, 8)
    inside = locate_response(synthetic_curve(NOMINAL, 2e5, f, np.random.default_rng(1), mt1_rel_std=1e-4))
    assert inside.where == "inside" and inside.frequency_hz == pytest.approx(
        peak_frequency_hz(NOMINAL, 2e5), rel=0.08
    )
    above = locate_response(synthetic_curve(NARROW, 2e5, f, np.random.default_rng(1)))
    assert (above.where, above.frequency_hz) == ("above", pytest.approx(6.0))
