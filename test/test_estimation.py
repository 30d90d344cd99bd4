"""Pure tests of the estimation layer on synthetic records with known truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from airdamper_rig.estimation.curve import (
    CURVE_COLUMNS,
    TransmissibilityPoint,
    read_curve_csv,
    write_curve_csv,
)
from airdamper_rig.estimation.pipeline import EstimatorConfig, TransmissibilityPipeline
from airdamper_rig.estimation.plot import operating_point, plot_curve
from airdamper_rig.estimation.sinefit import (
    coarse_frequency_hz,
    fit_sine,
    refine_frequency,
    transfer,
    wrap_phase_rad,
)
from airdamper_rig.estimation.steady_state import cycle_estimates, steady_state_test
from airdamper_rig.estimation.synthetic import (
    Drive,
    SteppedRecord,
    StreamSpec,
    feed_stepped_record,
    sdof_step_record,
    steady_record,
    stepped_record,
)
from airdamper_rig.model.damper import damper_properties
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.poles import frf_polynomials
from airdamper_rig.model.sensors import LvdtSensor, LvdtSensorConfig

F1_HZ = RigGeometry().natural_frequency_hz
DIRTY_BASE = StreamSpec(rate_hz=500.0, drift_m_per_s=5e-6, offset_m=2e-4, harmonics={2: 0.02, 3: 0.01})
DIRTY_SPRUNG = StreamSpec(
    rate_hz=480.0, clock_offset_s=1.3e-3, clock_drift_ppm=60.0, drift_m_per_s=-4e-6, harmonics={3: 0.015}
)


def _transfer(rec, f_hz=None, drift=True):
    f = rec.frequency_hz if f_hz is None else f_hz
    t_ref = 0.5 * (rec.tu[0] + rec.tu[-1])
    return transfer(
        fit_sine(rec.tu, rec.u, f, t_ref, drift=drift), fit_sine(rec.tx, rec.x, f, t_ref, drift=drift)
    )


def test_noise_free_fit_is_exact_with_harmonics_drift_offset_gaps_and_two_clocks() -> None:
    clean = dict(noise_m=0.0, lsb_m=0.0)
    base = StreamSpec(**clean, drift_m_per_s=2e-5, offset_m=1e-3, harmonics={2: 0.05, 5: 0.01})
    sprung = StreamSpec(
        **clean, rate_hz=333.0, clock_offset_s=2.1e-3, harmonics={3: 0.03}, gaps_s=((2.0, 3.5), (6.0, 6.2))
    )
    rec = steady_record(np.random.default_rng(0), base=base, sprung=sprung, ratio=2.5, phase_rad=-2.0)
    tr = _transfer(rec)
    assert tr.ratio == pytest.approx(2.5, rel=1e-9)
    assert tr.phase_rad == pytest.approx(-2.0, abs=1e-9)
    fu = fit_sine(rec.tu, rec.u, rec.frequency_hz)
    assert fu.thd == pytest.approx(math.hypot(0.05, 0.01), rel=1e-6)
    assert fu.offset_m == pytest.approx(1e-3 + 2e-5 * (fu.t_ref_s - rec.tu[0]), rel=1e-6)
    assert fu.drift_m_per_s == pytest.approx(2e-5, rel=1e-6)


def test_covariance_attains_the_cramer_rao_bound_and_intervals_cover() -> None:
    rng = np.random.default_rng(1)
    est, std, phases, inside = [], [], [], 0
    trials = 300
    for _ in range(trials):
        rec = steady_record(rng, duration_s=4.0, base=DIRTY_BASE, sprung=DIRTY_SPRUNG)
        tr = _transfer(rec)
        est.append(tr.ratio)
        std.append(tr.ratio_std)
        phases.append(tr.phase_rad)
        low, high = tr.ratio_ci95
        inside += low <= rec.ratio <= high
    crb = rec.crb_rel_var()
    est, std = np.array(est), np.array(std)
    # reported std equals the bound (deterministic up to the residual-variance estimate)
    assert np.mean(std / rec.ratio) == pytest.approx(math.sqrt(crb), rel=0.03)
    # the scatter over trials matches it (300 trials: the variance ratio has about 8% spread)
    assert 0.75 < np.var(est) / rec.ratio**2 / crb < 1.3
    assert 0.75 < np.var(phases) / crb < 1.3
    assert abs(np.mean(est) / rec.ratio - 1.0) < 4.0 * math.sqrt(crb / trials)
    assert 0.91 <= inside / trials <= 0.99


def _lvdt_reading(rng: np.random.Generator, t: np.ndarray, clean: np.ndarray) -> np.ndarray:
    """``clean`` [m] with the sim's LVDT noise (7 um rms within a 250 Hz bandwidth) and 12-bit steps."""
    sensor = LvdtSensor(LvdtSensorConfig(bandwidth_hz=250.0, nonlinearity_fs=0.0), rng)
    noise = np.array([sensor.measure(ti, 0.0) for ti in t])
    lsb = 50e-3 / 4096
    return np.round((clean + noise) / lsb) * lsb


@pytest.mark.parametrize(("rate_hz", "kappa"), [(250.0, 1.0), (1000.0, 1.40)])
def test_intervals_stay_honest_when_the_lvdt_is_read_faster_than_its_bandwidth(
    rate_hz: float, kappa: float
) -> None:
    """At 1 kHz behind a 250 Hz bandwidth neighbouring samples share noise (lag-1 correlation about 0.17
    with the quantisation): a white-noise variance would be 20 % low in std. The fit's kappa corrects it,
    in the single fit and in the per-cycle fits of the steady-state test."""
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 3.0, 1.0 / rate_hz)
    w = 2.0 * math.pi * 4.0
    amp, std, kappas, inside, cycle_scatter = [], [], [], 0, []
    trials = 300
    for _ in range(trials):
        u = _lvdt_reading(rng, t, 1e-3 * np.cos(w * t))
        x = _lvdt_reading(rng, t, 2e-3 * np.cos(w * t - 0.5))
        fit = fit_sine(t, u, 4.0)
        amp.append(fit.amplitude_m)
        std.append(math.sqrt(fit.amplitude_var_m2))
        kappas.append(fit.noise_correlation)
        inside += abs(fit.amplitude_m - 1e-3) <= 1.959964 * std[-1]
        cycles = cycle_estimates(t, u, t, x, 4.0, 0.0, 3.0)
        cycle_scatter.append((cycles.log_ratio - math.log(2.0)) / cycles.log_ratio_std)
    assert np.mean(kappas) == pytest.approx(kappa, abs=0.04)
    # 300 trials: the std ratio has about 4 % spread; uncorrected, 1 kHz gives 1.20
    assert np.std(amp) / np.mean(std) == pytest.approx(1.0, abs=0.1)
    assert 0.91 <= inside / trials <= 0.99
    assert np.std(np.concatenate(cycle_scatter)) == pytest.approx(1.0, abs=0.08)


def test_drift_column_removes_the_drift_bias() -> None:
    drift = StreamSpec(noise_m=0.0, lsb_m=0.0, drift_m_per_s=1e-4)
    rec = steady_record(
        np.random.default_rng(2), frequency_hz=1.03, duration_s=7.3, base=drift,
        sprung=StreamSpec(noise_m=0.0, lsb_m=0.0, drift_m_per_s=-1e-4, clock_offset_s=0.4e-3),
    )  # fmt: skip
    assert abs(_transfer(rec).ratio / rec.ratio - 1.0) < 1e-9
    assert abs(_transfer(rec, drift=False).ratio / rec.ratio - 1.0) > 1e-4


def test_own_timestamps_handle_clock_offset_that_index_alignment_gets_wrong() -> None:
    sprung = StreamSpec(clock_offset_s=1.5e-3, rate_hz=500.0)
    rec = steady_record(np.random.default_rng(3), frequency_hz=6.0, base=StreamSpec(), sprung=sprung)
    tr = _transfer(rec)
    assert abs(tr.phase_rad - rec.phase_rad) < 4.0 * tr.phase_std_rad
    n = min(rec.tu.size, rec.tx.size)
    naive = _transfer(rec.__class__(**{**rec.__dict__, "tx": rec.tu[:n], "x": rec.x[:n]}))
    skew_rad = 2.0 * math.pi * 6.0 * 1.5e-3
    assert abs(naive.phase_rad - rec.phase_rad) == pytest.approx(skew_rad, rel=0.05)


def test_frequency_from_coarse_search_and_refinement() -> None:
    rec = steady_record(np.random.default_rng(4), frequency_hz=3.217, duration_s=6.0, base=DIRTY_BASE)
    f0 = coarse_frequency_hz(rec.tu, rec.u, 0.2, 20.0)
    assert abs(f0 - 3.217) < 0.05
    f, f_std = refine_frequency(rec.tu, rec.u, f0)
    assert 0 < f_std < 1e-4
    assert abs(f - 3.217) < 5 * f_std


def test_bad_input_is_named() -> None:
    with pytest.raises(ValueError, match="same length"):
        fit_sine([0.0, 1.0], [1.0], 1.0)
    with pytest.raises(ValueError, match="frequency_hz"):
        fit_sine(np.arange(100.0), np.ones(100), -1.0)
    with pytest.raises(ValueError, match="samples must be finite"):
        fit_sine(np.arange(100.0), np.full(100, np.nan), 1.0)
    with pytest.raises(ValueError, match="target_rel_std"):
        EstimatorConfig(natural_frequency_hz=2.5, target_rel_std=0.0)
    with pytest.raises(ValueError, match="max_frequency_hz"):
        EstimatorConfig(natural_frequency_hz=2.5, min_frequency_hz=30.0)
    assert wrap_phase_rad(3.5 * math.pi) == pytest.approx(-0.5 * math.pi)


def test_steady_state_test_rejects_a_transient_and_accepts_steady_state() -> None:
    rec, _ = sdof_step_record(np.random.default_rng(5), frequencies_hz=[1.5, 2.6], dwell_s=[20.0, 20.0])
    t0 = 1000.0

    def verdict(a: float, b: float) -> bool:
        est = cycle_estimates(rec.tu, rec.u, rec.tx, rec.x, 2.6, t0 + a, t0 + b)
        return steady_state_test(est).steady

    assert not verdict(20.5, 23.5)  # right after the step: ringing at the natural frequency
    assert verdict(36.0, 39.0)


def _feed(pipeline, rec, chunk=125, cam_hz=None):
    points = []
    for i in range(0, max(rec.tu.size, rec.tx.size), chunk):
        pipeline.add_base(rec.tu[i : i + chunk], rec.u[i : i + chunk])
        pipeline.add_sprung(rec.tx[i : i + chunk], rec.x[i : i + chunk])
        if cam_hz is not None and i < rec.tu.size:
            t = rec.tu[i : i + chunk : 10]
            pipeline.add_cam(t, 2.0 * math.pi * cam_hz(t))
        points += pipeline.poll()
    return points + pipeline.finish()


@pytest.mark.parametrize("with_cam", [True, False])
def test_pipeline_waits_out_transients_and_meets_each_step(with_cam: bool) -> None:
    freqs, dwell = [1.5, 2.6, 3.5], [25.0, 30.0, 20.0]
    gappy = StreamSpec(**{**DIRTY_SPRUNG.__dict__, "gaps_s": ((12.0, 12.3), (36.0, 36.4), (66.5, 66.7))})
    rec, truth = sdof_step_record(
        np.random.default_rng(6), frequencies_hz=freqs, dwell_s=dwell, base=DIRTY_BASE, sprung=gappy
    )
    edges = 1000.0 + np.cumsum([0.0, *dwell])
    cam = (lambda t: np.asarray(freqs)[np.searchsorted(edges[1:-1], t, side="right")]) if with_cam else None
    pipe = TransmissibilityPipeline(EstimatorConfig(natural_frequency_hz=2.478))
    points = _feed(pipe, rec, cam_hz=cam)
    assert [round(p.frequency_hz, 3) for p in points] == freqs
    for p, h, t_step in zip(points, truth, edges[:-1], strict=True):
        assert p.steady == 1.0 and p.converged == 1.0
        assert p.mt1_std / p.mt1 <= 2e-3
        assert abs(p.mt1 - abs(h)) < 4.5 * p.mt1_std, (p, abs(h))
        assert abs(math.radians(p.phase_deg) - np.angle(h)) < 4.5 * math.radians(p.phase_std_deg)
        assert p.t_start_s > t_step + 3.0  # waited for the ringing (tau = 1.3 s) to die out
        assert p.lambda_ == pytest.approx(p.frequency_hz / 2.478)
    # measuring right after the step instead would be far off, against the point's precision: the test
    # above can fail (the early fit's own std is wide too: its misfit makes the residuals correlated)
    t_step = edges[1]
    su, sx = (rec.tu > t_step) & (rec.tu < t_step + 3.0), (rec.tx > t_step) & (rec.tx < t_step + 3.0)
    early = transfer(
        fit_sine(rec.tu[su], rec.u[su], 2.6, t_step), fit_sine(rec.tx[sx], rec.x[sx], 2.6, t_step)
    )
    assert abs(early.ratio - abs(truth[1])) > 10 * points[1].mt1_std


def test_live_chunking_and_offline_batch_give_identical_points() -> None:
    rec, _ = sdof_step_record(np.random.default_rng(8), frequencies_hz=[2.0, 3.0], dwell_s=[22.0, 18.0])
    cfg = EstimatorConfig(natural_frequency_hz=2.478)
    live = _feed(TransmissibilityPipeline(cfg), rec, chunk=7)
    batch_pipe = TransmissibilityPipeline(cfg)
    batch_pipe.add_base(rec.tu, rec.u)
    batch_pipe.add_sprung(rec.tx, rec.x)
    batch = batch_pipe.poll() + batch_pipe.finish()
    assert len(live) == 2
    assert [p.as_row() for p in live] == [p.as_row() for p in batch]


def test_timeout_finish_operating_point_and_clock_restart() -> None:
    rec = steady_record(np.random.default_rng(9), duration_s=12.0, base=StreamSpec(noise_m=2e-4))
    cfg = EstimatorConfig(natural_frequency_hz=2.478, target_rel_std=1e-5, max_dwell_s=4.0)
    pipe = TransmissibilityPipeline(cfg)
    for t in np.arange(1000.0, 1012.0, 0.5):
        pipe.add_operating_point(t, pressure_pa=2e5 + (t - 1000.0) * 100.0, zeta_a=0.33, k=0.4)
    points = _feed(pipe, rec)
    (p,) = points  # dwell timeout, then idle at the same frequency (finish adds nothing)
    assert p.converged == 0.0 and p.t_end_s - p.t_start_s == pytest.approx(4.0, abs=0.6)
    window = np.arange(1000.0, 1012.0, 0.5)
    window = window[(window >= p.t_start_s) & (window <= p.t_end_s)]
    assert p.pressure_pa == pytest.approx(2e5 + np.mean(window - 1000.0) * 100.0)
    assert (p.zeta_a, p.k) == (0.33, 0.4)
    assert pipe.state == "idle"
    # finish() closes an unconverged measuring window
    short = TransmissibilityPipeline(EstimatorConfig(natural_frequency_hz=2.478, target_rel_std=1e-6))
    (q,) = _feed(short, steady_record(np.random.default_rng(10), duration_s=12.0))
    assert q.converged == 0.0 and q.t_end_s == pytest.approx(1012.0, abs=0.01)
    assert math.isnan(q.pressure_pa)
    # a stream jumping back in time (board restart) resets everything
    short.add_base([5.0], [0.0])
    assert short.state == "idle" and short.poll() == []


def test_curve_csv_roundtrip_and_errors(tmp_path: Path) -> None:
    row = {c: float(i) + 0.5 for i, c in enumerate(CURVE_COLUMNS)}
    point = TransmissibilityPoint.from_row(row)
    assert point.lambda_ == row["lambda"] and point.as_row() == row
    path = tmp_path / "run" / "curve.csv"
    write_curve_csv([point], path)
    assert path.read_text().splitlines()[0] == ",".join(CURVE_COLUMNS)
    assert read_curve_csv(path) == [row]
    bad = tmp_path / "bad.csv"
    bad.write_text("frequency_hz,lambda,mt1,phase_deg,mt1_std\n1,2,x,4,5\n")
    with pytest.raises(ValueError, match=r"bad.csv:2: column 'mt1'"):
        read_curve_csv(bad)
    bad.write_text("frequency_hz,mt1\n1,2\n")
    with pytest.raises(ValueError, match="missing column"):
        read_curve_csv(bad)
    with pytest.raises(ValueError, match="lacks column 'lambda'"):
        TransmissibilityPoint.from_row({"frequency_hz": 1.0})


def test_plot_curve_draws_measured_against_theory(tmp_path: Path) -> None:
    geometry = RigGeometry()
    rows = []
    for lam in (0.6, 1.0, 1.4):
        r = {c: math.nan for c in CURVE_COLUMNS}
        r.update({"lambda": lam, "frequency_hz": lam * F1_HZ, "mt1": 1.2, "phase_deg": -30.0, "mt1_std": 0.01,
                  "phase_std_deg": 0.5, "pressure_pa": 2.0e5})  # fmt: skip
        rows.append(r)
    k, z = operating_point(rows, geometry)  # from the pressure by the design equations
    assert k == pytest.approx(0.4, rel=0.05) and z == pytest.approx(0.33, rel=0.05)
    path = tmp_path / "curve.png"
    plot_curve(rows, geometry, path, title="test")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000
    plot_curve([], geometry, tmp_path / "empty.png")
    assert (tmp_path / "empty.png").exists()


def test_message_layouts_roundtrip() -> None:
    from airdamper_rig.nodes.transmissibility_msgs import curve_to_msg, msg_to_rows, point_to_msg

    a = TransmissibilityPoint.from_row({c: float(i) for i, c in enumerate(CURVE_COLUMNS)})
    b = TransmissibilityPoint.from_row({c: float(-i) for i, c in enumerate(CURVE_COLUMNS)})
    assert msg_to_rows(point_to_msg(a)) == [a.as_row()]
    assert msg_to_rows(curve_to_msg([a, b])) == [a.as_row(), b.as_row()]
    assert msg_to_rows(curve_to_msg([])) == []
    broken = curve_to_msg([a])
    broken.data = list(broken.data)[:-1]
    with pytest.raises(ValueError, match="values"):
        msg_to_rows(broken)


@pytest.mark.parametrize("with_cam", [True, False])
def test_frequency_step_before_convergence_emits_the_point_unconverged(with_cam: bool) -> None:
    freqs, dwell = [2.0, 3.0], [20.0, 14.0]
    rec, truth = sdof_step_record(np.random.default_rng(12), frequencies_hz=freqs, dwell_s=dwell)
    t_step = 1000.0 + dwell[0]
    cam = (lambda t: np.where(t < t_step, freqs[0], freqs[1])) if with_cam else None
    never = dict(natural_frequency_hz=2.478, target_rel_std=1e-6)  # no point converges before the step
    pipe = TransmissibilityPipeline(EstimatorConfig(**never))
    points = _feed(pipe, rec, cam_hz=cam)
    assert [round(p.frequency_hz, 3) for p in points] == freqs  # the first point is not lost
    p = points[0]
    assert p.converged == 0.0 and p.steady == 1.0
    assert p.t_end_s - p.t_start_s >= 10 / 2.0  # min_cycles whole cycles
    assert t_step - 5.0 < p.t_end_s <= t_step  # ends before the step (no sample at 3 Hz in the window)
    assert abs(p.mt1 - abs(truth[0])) < 4.5 * p.mt1_std, (p, abs(truth[0]))
    assert abs(math.radians(p.phase_deg) - np.angle(truth[0])) < 4.5 * math.radians(p.phase_std_deg)
    dwells = pipe.poll_dwells()
    assert [d.point for d in dwells] == [True, True] and pipe.status["dwells_without_point"] == 0
    # a window shorter than min_cycles (30 cycles = 15 s, the dwell leaves less): no point, and why
    short = TransmissibilityPipeline(EstimatorConfig(**never, min_cycles=30.0))
    points = _feed(short, rec, cam_hz=cam)
    assert all(round(q.frequency_hz, 3) != freqs[0] for q in points)
    first = short.poll_dwells()[0]
    assert not first.point and first.frequency_hz == pytest.approx(freqs[0], rel=1e-3)
    assert first.reason.startswith("too short (frequency stepped to") and "15 s needed" in first.reason
    assert short.dwells_without_point == 2 and short.status["dwells_without_point"] == 2  # both too short


def test_stream_buffer_drops_out_of_order_samples_and_stays_bounded() -> None:
    from airdamper_rig.estimation.pipeline import _Stream

    s = _Stream()
    s.append(np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0]))
    s.append(np.array([2.5, 4.0, 3.5, 4.0, 5.0]), np.arange(5.0))
    t, v = s.arrays()
    assert t.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0] and v.tolist() == [10.0, 20.0, 30.0, 1.0, 4.0]
    assert s.dropped == 3
    # a long live run in small chunks: the buffers keep only what open points need
    rec = steady_record(np.random.default_rng(13), duration_s=120.0)
    pipe = TransmissibilityPipeline(EstimatorConfig(natural_frequency_hz=2.478))
    (p,) = _feed(pipe, rec, chunk=250)
    assert p.converged == 1.0
    for stream in (pipe._base, pipe._sprung):
        assert len(stream) < 10_000 and stream._t.size < 30_000  # of 60_000 samples fed


GEOMETRY = RigGeometry()
SWEEP_DRIVE = Drive(ramp_hz_per_s=5.0, motor_time_constant_s=0.3)


def _physical_record(
    seed: int,
    freqs: list[float],
    dwell_s: float,
    rate_hz: float = 1000.0,
    zeta1: float | None = None,
    drive: Drive = SWEEP_DRIVE,
) -> SteppedRecord:
    """Stepped dwells through the physical model at 2 bar (the estimator's model: zeta1 from the geometry
    unless ``zeta1`` says the rig differs), the cam ramped and lagged as in the sim."""
    props = damper_properties(GEOMETRY, 2.0e5)
    z1 = GEOMETRY.system_damping_ratio if zeta1 is None else zeta1
    transfer = frf_polynomials(
        "physical", float(props.k), float(props.zeta_a), z1, GEOMETRY.tank_volume_ratio
    )
    return stepped_record(
        np.random.default_rng(seed), frequencies_hz=freqs, dwell_s=[dwell_s] * len(freqs), transfer=transfer,
        drive=drive, base=StreamSpec(rate_hz=rate_hz), start_hz=0.85 * freqs[0],
        sprung=StreamSpec(rate_hz=rate_hz, clock_offset_s=0.4e-3, clock_drift_ppm=30.0),
    )  # fmt: skip


def _pipeline(**settings: object) -> TransmissibilityPipeline:
    return TransmissibilityPipeline(EstimatorConfig(natural_frequency_hz=F1_HZ, **settings), GEOMETRY)


@pytest.mark.parametrize("transient_fit", [True, False])
def test_five_second_dwells_after_steps_all_give_points_within_a_tenth_of_a_percent(
    transient_fit: bool,
) -> None:
    freqs = [2.0, 2.4, 2.8, 3.2, 3.6, 4.0, 4.4]  # 10-22 cycles each, a transient after every step
    rec = _physical_record(5, freqs, 5.0)
    points, dwells = feed_stepped_record(_pipeline(transient_fit=transient_fit), rec, pressure_pa=2.0e5)
    assert [round(p.frequency_hz, 1) for p in points] == freqs
    assert len(dwells) == len(freqs) and all(d.point for d in dwells)
    for p, h, t_step, d in zip(points, rec.truth, rec.edges_s[:-1], dwells, strict=True):
        assert abs(p.mt1 / abs(h) - 1.0) < 1e-3, (p, abs(h))
        assert abs(math.radians(p.phase_deg) - np.angle(h)) < 4.5 * math.radians(p.phase_std_deg)
        assert p.steady == 1.0 and p.converged == 1.0
        assert p.t_end_s - t_step < 4.5  # the transient, then a few cycles: inside the 5 s
        assert d.settle_predicted_s < 2.5 and d.window_start_s >= d.t_start_s + d.settle_predicted_s - 1e-9


def test_a_dwell_opened_before_the_cam_arrived_fits_its_long_window_at_the_cam_speed() -> None:
    """A slow motor (2-s lag): the dwell opens while the cam is still within a step of where it settles,
    off by more than a long window's lock-in range (1/(4 T): 0.004 Hz at 60 s). With a target it cannot
    reach, the one measurement is at max_dwell_s over the whole window. A fit started at the opening
    frequency gave mt1_std 6 % and SNR -13 dB (as in a fresh-clone tune run); started at the cam's median
    speed it finds the frequency."""
    slow = Drive(ramp_hz_per_s=5.0, motor_time_constant_s=2.0)
    rec = _physical_record(3, [3.9655, 4.709], 75.0, rate_hz=250.0, drive=slow)
    points, _ = feed_stepped_record(_pipeline(target_rel_std=3e-5), rec, pressure_pa=2.0e5)
    p = points[-1]
    assert p.t_end_s - p.t_start_s > 50.0 and not p.converged  # the long window of the failure
    assert abs(p.frequency_hz - 4.709) < 1e-4 and p.snr_base_db > 35.0, p  # before: 0.024 Hz off
    assert abs(p.mt1 / abs(rec.truth[-1]) - 1.0) < 1e-3, (p, abs(rec.truth[-1]))


@pytest.mark.parametrize("motor_lag_s", [0.6, 1.0])
def test_a_slower_motor_gives_one_dwell_per_step_not_a_dwell_per_approach(motor_lag_s: float) -> None:
    """While the motor approaches, the speeds of one cam window can all lie within half a step of their
    median with more than a step still to go: each such opening became a 'too short (frequency stepped)'
    dwell and the next one opened a step further on (6 and 10 dwells for these 3 steps before). A dwell now
    also waits for the speed's trend across the window to flatten."""
    drive = Drive(ramp_hz_per_s=5.0, motor_time_constant_s=motor_lag_s)
    rec = _physical_record(4, [2.0, 2.6, 3.3], 8.0, rate_hz=250.0, drive=drive)
    points, dwells = feed_stepped_record(_pipeline(), rec, pressure_pa=2.0e5)
    assert [round(d.frequency_hz, 2) for d in dwells] == [2.0, 2.6, 3.3], [d.reason for d in dwells]
    assert all(d.point for d in dwells) and len(points) == 3


def test_a_dwell_that_the_data_check_keeps_rejecting_says_so() -> None:
    """A dwell whose steady-state tests fail until its data runs out names that cause, not the settle:
    a rig without structural damping rings longer than the model, and 3.5-s dwells end before it stops."""
    rec = _physical_record(9, [2.2, 2.6, 3.0], 3.5, zeta1=0.0)
    _, dwells = feed_stepped_record(_pipeline(), rec, pressure_pa=2.0e5)
    reasons = [d.reason for d in dwells if not d.point]
    assert reasons and all("failed steady-state test(s) moved on (last: ringing at" in r for r in reasons)


def test_too_short_dwells_are_reported_with_their_reason() -> None:
    freqs = [2.0, 2.8, 3.6]
    points, dwells = feed_stepped_record(_pipeline(), _physical_record(7, freqs, 1.8), pressure_pa=2.0e5)
    assert points == [] and len(dwells) == 3
    for d in dwells:
        assert not d.point and d.reason.startswith("too short (")
        assert "s needed" in d.reason and math.isfinite(d.settle_predicted_s)


def test_live_chunks_and_one_batch_give_identical_points_and_dwells() -> None:
    rec = _physical_record(8, [2.2, 3.1], 4.0, rate_hz=250.0)
    live = feed_stepped_record(_pipeline(), rec, chunk_s=0.037, pressure_pa=2.0e5)
    batch = feed_stepped_record(_pipeline(), rec, chunk_s=100.0, pressure_pa=2.0e5)
    assert len(live[0]) == 2
    assert [p.as_row() for p in live[0]] == [p.as_row() for p in batch[0]]
    assert [d.to_json() for d in live[1]] == [d.to_json() for d in batch[1]]


def test_a_rig_that_rings_longer_than_the_model_is_not_measured_mid_transient() -> None:
    freqs = [2.2, 2.6, 3.0]
    rec = _physical_record(9, freqs, 6.0, zeta1=0.0)  # no structural damping: rings 1.7x longer
    points, dwells = feed_stepped_record(_pipeline(), rec, pressure_pa=2.0e5)
    assert len(points) == len(freqs)
    moved = []
    for p, h, d in zip(points, rec.truth, dwells, strict=True):
        assert abs(p.mt1 - abs(h)) < 4.5 * p.mt1_std, (p, abs(h))
        moved.append(p.t_start_s - (d.t_start_s + d.settle_predicted_s))
    assert sum(m > 0.3 for m in moved) >= 2, moved  # the data check moved the windows near resonance on
    # trusting the model alone would have measured mid-transient: the last point far off
    blind = _pipeline(steady_tolerance=0.1)
    blind._ringing_left = lambda *args: ""  # type: ignore[method-assign]
    p = feed_stepped_record(blind, rec, pressure_pa=2.0e5)[0][-1]
    assert abs(p.mt1 - abs(rec.truth[-1])) > 5.0 * p.mt1_std
