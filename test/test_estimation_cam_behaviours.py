"""Property test of the dwell policy over cam behaviours it was not tuned to (issue 25).

Random records from :mod:`foreign_rig` (an independent author: no code of airdamper_rig) go through the
one pipeline that `bag replay`, the estimator node and the sweep share. Each record holds five dwells at
random frequencies (lambda 0.5-2), 2-10 s long, and each dwell's approach to its speed is drawn from:
linear ramps of 0.1-3 s, first-order lags of 0.05-1 s, second-order loops with up to 20 % overshoot, ramps
behind a lag, and plain steps; the first dwell may start with the cam already at speed. The speed signal
carries ripple of 0.1-1 % at the cam frequency and twice it, white noise of 0-0.5 % rms per message, and
in a third of the records encoder-count quantisation, at 50-200 Hz with jitter; the LVDTs run at 250 Hz,
500 Hz or 1 kHz with 5-10 um of noise, 12-bit quantisation, jitter, drift and dropouts; the operating
pressure is 1.4-3.2 bar.

A dwell is *eligible* when, after its true settle (from when on a plain noise-free fit of any window of
2.6 cycles is within the estimator's own ``settle_bias_rel`` of the plant's X1/U), at least such a window
is left. The goals (issue 25), over 400 records (2000 dwells): >= 99.5 % of the eligible dwells give a
point, the points' 95 % intervals of Mt1 cover 94-96 %, and no point is off by more than 5 of its standard
deviations in Mt1 or phase (a point measured mid-transient). A point is judged against the plant's X1/U
at the frequency it reports, so its stated uncertainty must include its frequency's. The phase's standard
deviation is judged by the rms of its z scores (within 15 % of 1: it runs about 7 % low, see
docs/estimator.md).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import foreign_rig as fr
import numpy as np
import pytest

from airdamper_rig.estimation.pipeline import EstimatorConfig, TransmissibilityPipeline
from airdamper_rig.model.geometry import RigGeometry

DWELLS_PER_RECORD = 5
RECORDS = 400
FIRST_SEED = 1000
FEED_S = 0.5  # records are fed as replay feeds a bag: in slices, polling after each
MID_TRANSIENT_SIGMA = 5.0
SETTLE_REL = EstimatorConfig(
    RigGeometry().natural_frequency_hz
).settle_bias_rel  # settled: a window's bias within the estimator's tolerance
MATCH_SLACK_S = 0.05  # a dwell may open on the cam sample before its command (stamps jitter)
MATCH_FREQUENCY_REL = 0.01  # a point is the dwell's when at its frequency (the generator steps >= 3 %)


@dataclass(frozen=True)
class DwellOutcome:
    """What the pipeline made of one true dwell."""

    seed: int
    index: int
    approach: str
    eligible: bool
    point: bool
    z_mt1: float = math.nan  # (mt1 - |H(f)|) / mt1_std at the point's frequency f
    z_phase: float = math.nan  # the same for the phase
    reason: str = ""
    early_s: float = math.nan  # how long before the true settle the point's window started (< 0: after)


def random_record(seed: int) -> fr.Record:
    """One record of the property test's population (module doc)."""
    rng = np.random.default_rng(seed)
    pressure = 2.0e5 * float(rng.uniform(0.7, 1.6))
    dwells, start = fr.random_dwells(rng, DWELLS_PER_RECORD)
    if rng.random() < 0.3:
        start = dwells[0].frequency_hz  # the cam is already at speed
    cam = fr.random_cam_signal(rng)
    rate = float(rng.choice([250.0, 500.0, 1000.0]))
    t_end = dwells[-1].t_end_s
    base, sprung = fr.random_lvdt(rng, rate, t_end), fr.random_lvdt(rng, rate, t_end)
    exact = {"clock_ppm": 0.0, "clock_offset_s": 0.0}  # stamps on one clock: phases comparable to 1e-4 deg
    base = fr.LvdtSignal(**{**base.__dict__, **exact})
    sprung = fr.LvdtSignal(**{**sprung.__dict__, **exact})
    rig = fr.Rig.at_pressure(pressure)
    return fr.simulate(rig, pressure, dwells, cam, base, sprung, rng, start_hz=start, settle_rel=SETTLE_REL)


def run_record(seed: int, geometry: RigGeometry | None = None) -> list[DwellOutcome]:
    """The pipeline over record ``seed``: one outcome per true dwell."""
    record = random_record(seed)
    geometry = geometry or RigGeometry()
    pipe = TransmissibilityPipeline(
        EstimatorConfig(natural_frequency_hz=geometry.natural_frequency_hz), geometry
    )
    points = []
    t_end = record.dwells[-1].t_end_s
    for t0 in np.arange(0.0, t_end + FEED_S, FEED_S):
        for add, t, v in (
            (pipe.add_base, record.base_t, record.base_m),
            (pipe.add_sprung, record.sprung_t, record.sprung_m),
            (pipe.add_cam, record.cam_t, record.cam_speed_rad_s),
        ):
            sel = (t >= t0) & (t < t0 + FEED_S)
            if sel.any():
                add(t[sel], v[sel])
        sel = (record.pressure_t >= t0) & (record.pressure_t < t0 + FEED_S)
        for tp, p in zip(record.pressure_t[sel], record.pressure_meas_pa[sel], strict=True):
            pipe.add_operating_point(float(tp), pressure_pa=float(p))
        points += pipe.poll()
    points += pipe.finish()
    records = pipe.poll_dwells()
    return [_outcome(seed, i, record, points, records) for i in range(len(record.dwells))]


def _outcome(seed: int, i: int, record: fr.Record, points: list, records: list) -> DwellOutcome:
    dwell = record.dwells[i]
    # the cam already at speed (its mean over the pre-roll's first second: ripple cancels)
    start_hz = record.mean_frequency_hz(record.grid_t[0], record.grid_t[0] + 1.0)
    at_speed = i == 0 and math.isclose(start_hz, dwell.frequency_hz, rel_tol=MATCH_FREQUENCY_REL)
    t_from = -math.inf if at_speed else dwell.t_command_s - MATCH_SLACK_S
    mine = [
        p
        for p in points
        if t_from <= p.t_start_s < dwell.t_end_s
        and math.isclose(p.frequency_hz, dwell.frequency_hz, rel_tol=MATCH_FREQUENCY_REL)
    ]
    window = fr.WINDOW_CYCLES / dwell.frequency_hz
    eligible = dwell.t_command_s + record.settle_s[i] + window <= dwell.t_end_s
    reasons = [r.reason for r in records if dwell.t_command_s - 1.0 <= r.t_start_s < dwell.t_end_s]
    if not mine:
        return DwellOutcome(seed, i, dwell.approach.kind, eligible, False, reason="; ".join(reasons))
    p = mine[0]
    h = complex(record.rig.response(p.frequency_hz))
    z_mt1 = (p.mt1 - abs(h)) / p.mt1_std
    z_phase = (p.phase_deg - math.degrees(np.angle(h))) / p.phase_std_deg
    early_s = dwell.t_command_s + record.settle_s[i] - p.t_start_s
    return DwellOutcome(seed, i, dwell.approach.kind, eligible, True, z_mt1, z_phase, early_s=early_s)


@dataclass(frozen=True)
class Summary:
    dwells: int
    eligible: int
    eligible_with_point: int
    points: int
    coverage_mt1: float
    coverage_phase: float
    rms_z_phase: float
    mid_transient: int

    @property
    def eligible_share(self) -> float:
        return self.eligible_with_point / self.eligible if self.eligible else math.nan


def summarise(outcomes: list[DwellOutcome]) -> Summary:
    z_mt1 = np.array([o.z_mt1 for o in outcomes if o.point])
    z_phase = np.array([o.z_phase for o in outcomes if o.point])
    return Summary(
        dwells=len(outcomes),
        eligible=sum(o.eligible for o in outcomes),
        eligible_with_point=sum(o.eligible and o.point for o in outcomes),
        points=int(z_mt1.size),
        coverage_mt1=float(np.mean(np.abs(z_mt1) <= 1.96)),
        coverage_phase=float(np.mean(np.abs(z_phase) <= 1.96)),
        rms_z_phase=float(np.sqrt(np.mean(z_phase**2))),
        mid_transient=int(
            np.sum((np.abs(z_mt1) > MID_TRANSIENT_SIGMA) | (np.abs(z_phase) > MID_TRANSIENT_SIGMA))
        ),
    )


@pytest.fixture(scope="module")
def outcomes() -> list[DwellOutcome]:
    seeds = range(FIRST_SEED, FIRST_SEED + RECORDS)
    with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        return [o for record in pool.map(run_record, seeds, chunksize=10) for o in record]


def _missed(outcomes: list[DwellOutcome]) -> str:
    return "\n".join(
        f"seed {o.seed} dwell {o.index} ({o.approach}): {o.reason}"
        for o in outcomes
        if o.eligible and not o.point
    )


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_every_eligible_dwell_gives_its_point(outcomes: list[DwellOutcome]) -> None:
    s = summarise(outcomes)
    assert s.dwells == RECORDS * DWELLS_PER_RECORD
    assert s.eligible >= 0.7 * s.dwells, s  # the population is mostly measurable dwells
    assert s.eligible_share >= 0.995, f"{s}\n{_missed(outcomes)}"


@pytest.mark.slow
def test_intervals_cover_and_no_point_is_taken_mid_transient(outcomes: list[DwellOutcome]) -> None:
    s = summarise(outcomes)
    assert 0.94 <= s.coverage_mt1 <= 0.96, s
    assert 0.85 <= s.rms_z_phase <= 1.15, s
    worst = sorted((o for o in outcomes if o.point), key=lambda o: -max(abs(o.z_mt1), abs(o.z_phase)))[:3]
    assert s.mid_transient == 0, worst
