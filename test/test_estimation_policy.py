"""Pure tests of the dwell policy: poles and settle prediction, the drive and decay models of the
transient-aware fit, dwell records, and the sweep's stepping logic (no ROS, fast)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from airdamper_rig.estimation.dwell import DwellRecord, missing_points_text, read_dwells_csv, write_dwells_csv
from airdamper_rig.estimation.pipeline import EstimatorConfig, TransmissibilityPipeline
from airdamper_rig.estimation.settle import (
    DriveTail,
    DwellTransient,
    PlantModel,
    fit_drive_tail,
    mode_inflation,
)
from airdamper_rig.estimation.sinefit import Decay, Modulation, fit_sine, refine_frequency
from airdamper_rig.estimation.sweep_plan import (
    NodeStarts,
    PressureChange,
    accepts_point,
    first_point_timing,
    matches,
    missing_reasons,
    parse_lambdas,
    physical_mt1,
    plant_time_per_point,
    pressure_settled,
    select_points,
    target_rel_std_for,
    timing_text,
)
from airdamper_rig.estimation.synthetic import Drive, frequency_trajectory
from airdamper_rig.model import frf
from airdamper_rig.model.damper import damper_properties
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.poles import (
    frf_polynomials,
    leftover_bias,
    poles_rad_s,
    settle_time_s,
    step_free_response,
)
from airdamper_rig.model.thermal import (
    fill_temperature_ratio,
    relaxation_time_s,
    temperature_sensitivity,
    warm_tank_frf,
)

GEOMETRY = RigGeometry()
PROPS = damper_properties(GEOMETRY, 2.0e5)
K, ZETA_A = float(PROPS.k), float(PROPS.zeta_a)
Z1, NT = GEOMETRY.system_damping_ratio, GEOMETRY.tank_volume_ratio
W1 = GEOMETRY.natural_frequency_rad_s


def test_polynomials_are_the_frfs_and_the_default_rig_rings_at_the_issue_pole() -> None:
    lam = np.array([0.3, 0.9, 1.1, 2.5])
    for model in ("case1", "paper", "physical"):
        num, den = frf_polynomials(model, K, ZETA_A, Z1, NT)
        h = np.polyval(num, 1j * lam) / np.polyval(den, 1j * lam)
        np.testing.assert_allclose(h, frf.frf_model(model, lam, K, ZETA_A, Z1, NT), rtol=1e-12)
    poles = poles_rad_s("physical", K, ZETA_A, Z1, W1, NT)
    assert poles[0] == pytest.approx(-5.237 + 17.678j, abs=2e-3)  # slowest mode first
    assert poles[1].imag == 0.0 and poles[1].real < -800.0  # the damper's internal node
    with pytest.raises(ValueError, match="tank_volume_ratio"):
        frf_polynomials("physical", K, ZETA_A, Z1)


def _simulated_transient(from_ratio: float, to_ratio: float, phase: float) -> tuple[np.ndarray, np.ndarray]:
    """x - steady x after a phase-continuous step at t = 0 (lsim of the physical model), t [s]."""
    num, den = frf_polynomials("physical", K, ZETA_A, Z1, NT)
    scale = W1 ** np.arange(den.size - 1, -1, -1)
    plant = signal.lti(num / W1 ** np.arange(num.size - 1, -1, -1), den / scale).to_ss()
    w_a, w_b = from_ratio * W1, to_ratio * W1
    a, b = np.asarray(plant.A), np.asarray(plant.B)[:, 0]
    x0 = np.imag(np.linalg.solve(1j * w_a * np.eye(a.shape[0]) - a, b) * np.exp(1j * phase))
    t = np.arange(0.0, 2.0, 1e-4)
    _, x, _ = signal.lsim(plant, np.sin(w_b * t + phase), t, X0=x0)
    h_b = np.polyval(num, 1j * to_ratio) / np.polyval(den, 1j * to_ratio)
    return t, x - np.imag(h_b * np.exp(1j * (w_b * t + phase)))


def test_step_free_response_matches_a_simulated_step() -> None:
    num, den = frf_polynomials("physical", K, ZETA_A, Z1, NT)
    free = step_free_response(num, den, W1, 1.0, 1.1)
    h_b = abs(np.polyval(num, 1.1j) / np.polyval(den, 1.1j))
    worst = 0.0
    for phase in np.linspace(0.0, math.pi, 16, endpoint=False):
        t, transient = _simulated_transient(1.0, 1.1, phase)
        late = t > 0.1  # past the fast real mode
        envelope = np.max(np.abs(transient[late]) * np.exp(-free.poles_rad_s[0].real * t[late]))
        worst = max(worst, envelope / h_b)
    assert worst == pytest.approx(free.amplitude_rel[0], rel=0.03)
    # from rest: the whole forced response rings down
    assert step_free_response(num, den, W1, 0.0, 1.0).amplitude_rel[0] == pytest.approx(1.0, abs=0.1)


def test_settle_time_is_where_the_window_averaged_leftover_meets_the_tolerance() -> None:
    num, den = frf_polynomials("physical", K, ZETA_A, Z1, NT)
    free = step_free_response(num, den, W1, 1.0, 1.05)
    t = settle_time_s(free, 5e-5, window_s=0.8)
    assert leftover_bias(free, t, 0.8) == pytest.approx(5e-5, rel=1e-6)
    assert 1.0 < t < 1.6  # about ln(a / tol) / 5.24 1/s
    assert settle_time_s(free, 5e-4, 0.8) < t < settle_time_s(free, 5e-5, 0.0)
    assert settle_time_s(free, 10.0) == 0.0


def test_drive_tail_fit_and_its_phase() -> None:
    t = np.arange(0.0, 2.0, 0.01)
    f = 2.5 + 0.2 * np.exp(-(t - 0.1) / 0.3)
    f = np.round(f * 2 * math.pi / 1e-3) * 1e-3 / (2 * math.pi)  # the board's mrad/s
    fit = fit_drive_tail(t, f, 0.1, 5e-4, float(np.median(f[-25:])))
    tail = fit.tail
    assert tail is not None and fit.final_hz == pytest.approx(2.5, abs=1e-4)
    assert tail.rate_per_s == pytest.approx(1 / 0.3, rel=0.02)
    assert tail.delta_hz * math.exp(-tail.rate_per_s * (0.1 - tail.t0_s)) == pytest.approx(0.2, rel=0.02)
    # only the first half second seen: the final frequency is still fitted, not the last samples' median
    early = fit_drive_tail(t[:50], f[:50], 0.1, 5e-4, float(np.median(f[25:50])))
    assert early.tail is not None and early.final_hz == pytest.approx(2.5, abs=2e-3)
    # dtheta is the phase still to be gained on the final sinusoid: -2 pi integral of the excess frequency
    tt = np.linspace(0.5, 8.0, 20001)
    excess = 2 * math.pi * np.trapezoid(tail.delta_hz * np.exp(-tail.rate_per_s * (tt - tail.t0_s)), tt)
    assert float(tail.phase_rad(0.5)) == pytest.approx(-excess, rel=1e-4)
    steady = fit_drive_tail(t, np.full_like(t, 2.5), 0.0, 5e-4, 2.5)  # arrived: nothing to model
    assert steady.tail is None and steady.arrived_s == 0.0
    wobbly = 2.5 + 0.01 * np.sin(2 * math.pi * t) * np.exp(-t)  # not one exponential: wait it out
    odd = fit_drive_tail(t, wobbly, 0.0, 5e-4, 2.5)
    assert odd.tail is None and 1.0 < odd.arrived_s < 2.0


def test_modulated_and_decaying_fits_recover_the_steady_sine_exactly() -> None:
    t = np.arange(0.0, 1.5, 1 / 250.0)
    f, amp, phi = 2.7, 1.5e-3, 0.4
    tail = DriveTail(0.0, 0.15, 1 / 0.3)
    theta = tail.phase_rad(t)
    ringing = 4e-4 * np.exp(-5.2 * t) * np.cos(17.7 * t + 1.0)
    y = amp * np.cos(2 * math.pi * f * (t - 0.75) + phi + theta) + ringing + 2e-5
    plain = fit_sine(t, y, f, 0.75, 3)
    aware = fit_sine(t, y, f, 0.75, 3, decays=[Decay(5.2, 17.7, 0.0)], modulation=Modulation(tail.phase_rad))
    assert abs(plain.amplitude_m / amp - 1.0) > 1e-3  # the transient biases a plain fit
    assert aware.amplitude_m == pytest.approx(amp, rel=1e-9)
    assert aware.phase_rad == pytest.approx(phi, abs=1e-9)
    f_fit, _ = refine_frequency(
        t, y, f * 1.0005, 3, decays=[Decay(5.2, 17.7, 0.0)], modulation=Modulation(tail.phase_rad)
    )
    assert f_fit == pytest.approx(f, rel=1e-9)
    # the covariance carries the cost of the extra columns: the inflation is > 1 and honest
    assert aware.variance_inflation > plain.variance_inflation


def test_transient_plan_models_the_drive_and_chooses_the_faster_window() -> None:
    plant = PlantModel.at(GEOMETRY, GEOMETRY.natural_frequency_hz, K, ZETA_A)
    f = 1.05 * GEOMETRY.natural_frequency_hz
    tail = DriveTail(0.0, -0.12, 1 / 0.3)
    tr = DwellTransient(f, 0.0, plant, plant.step(GEOMETRY.natural_frequency_hz, f), tail)
    window = 2.59 / f
    plain = tr.plan(False, 5e-5, window, 1.1)
    aware = tr.plan(True, 5e-5, window, 1.1)
    assert aware.settle_s < plain.settle_s - 0.4  # the drive tail no longer has to die out
    # near resonance a free ringing column costs too much variance over a short window: wait instead
    assert not aware.fit_modes and mode_inflation(plant_pole(), f, window) > 1.1
    # the x gain: with rho = 1 (no dynamics) the drive is a pure phase modulation
    _, mx = DwellTransient(f, 0.0, None, None, tail).modulations()
    assert mx is not None and mx.gain is not None
    np.testing.assert_allclose(mx.gain(np.array([0.0, 0.3])), 1.0, atol=1e-5)  # the series' remainder


def plant_pole() -> complex:
    return complex(poles_rad_s("physical", K, ZETA_A, Z1, W1, NT)[0])


def test_config_minimum_window_follows_the_inflation_limit() -> None:
    cfg = EstimatorConfig(natural_frequency_hz=2.478)
    assert cfg.min_window_cycles == pytest.approx(math.sqrt(24 / (4 * math.pi**2) / (1 - 1 / 1.1)))
    assert EstimatorConfig(natural_frequency_hz=2.478, min_cycles=5.0).min_window_cycles == 5.0
    for bad, match in [
        ({"transient_fit": 1}, "transient_fit must be true or false"),
        ({"max_variance_inflation": 1.0}, "max_variance_inflation must be > 1"),
        ({"min_cycles": 0.5}, "min_cycles must be >= 1"),
    ]:
        with pytest.raises(ValueError, match=match):
            EstimatorConfig(natural_frequency_hz=2.478, **bad)


def test_frequency_trajectory_ramps_then_lags() -> None:
    grid = np.arange(0.0, 3.0, 1e-3)
    commands = np.where(grid < 1.0, 2.0, 2.5)
    f = frequency_trajectory(grid, commands, Drive(ramp_hz_per_s=5.0, motor_time_constant_s=0.3), 2.0)
    assert f[grid < 1.0] == pytest.approx(2.0)
    assert f[-1] == pytest.approx(2.5, abs=1e-3)
    i = np.searchsorted(grid, 1.1)  # the 0.5 Hz ramp takes 0.1 s; the lag trails it
    assert 2.0 < f[i] < 2.5 - 0.3 * (1 - math.exp(-0.1 / 0.3)) * 0.5 * 0.1


def test_warm_tank_is_a_stiffer_tank_spring() -> None:
    assert fill_temperature_ratio(2.0e5, 2.41e5, 1.4) == pytest.approx(2.41 / (2.0 + 0.41 / 1.4))
    assert fill_temperature_ratio(2.41e5, 2.0e5, 1.4) == pytest.approx((2.0 / 2.41) ** (0.4 / 1.4))
    assert fill_temperature_ratio(2.0e5, 2.0e5, 1.4) == 1.0
    lam = np.array([0.5, 0.9, 1.4])
    np.testing.assert_allclose(
        warm_tank_frf(lam, K, ZETA_A, Z1, NT, 1.0), frf.frf_three_element(lam, K, ZETA_A, Z1, NT)
    )
    sens = temperature_sensitivity(lam, K, ZETA_A, Z1, NT)
    assert sens[0] < 0 and sens[1] < 0  # below resonance a stiffer tank lowers Mt1 (the plant measured so)
    assert relaxation_time_s(0.05, 0.04, 1e-4, 40.0) == pytest.approx(40.0 * math.log(0.05 * 0.04 / 1e-4))
    assert relaxation_time_s(0.001, 0.04, 1e-4, 40.0) == 0.0


def _dwell(f: float, point: bool, reason: str, t: float = 0.0) -> DwellRecord:
    nan = math.nan
    return DwellRecord(f, f / 2.478, t, t + 5.0, 1.5, 1.0, nan, nan, point, point, nan, nan, reason)


def test_dwell_records_roundtrip_and_say_why(tmp_path: Path) -> None:
    dwells = [_dwell(2.0, True, "point converged", 10.0), _dwell(3.0, False, "too short, 0.4 s", 20.0)]
    path = tmp_path / "dwells.csv"
    write_dwells_csv(dwells, path)
    back = read_dwells_csv(path)
    assert [d.reason for d in back] == ["point converged", "too short, 0.4 s"]
    assert [d.point for d in back] == [True, False] and back[1].physical_limit_s == 2.5
    assert DwellRecord.from_json(dwells[1].to_json()).reason == "too short, 0.4 s"
    text = missing_points_text(dwells)
    assert text.startswith("1 dwell(s) gave no point") and "3.0000 Hz" in text and "too short" in text
    assert missing_points_text(dwells[:1]) == ""
    path.write_text("frequency_hz,lambda\n1,2\n")
    with pytest.raises(ValueError, match=r"dwells\.csv:2: dwell row lacks column"):
        read_dwells_csv(path)


def test_sweep_plan_matches_points_and_explains_the_missing() -> None:
    assert parse_lambdas("0.8,1.0, 1.15") == [0.8, 1.0, 1.15]
    assert parse_lambdas("0.5:0.8:0.1") == [0.5, 0.6, 0.7, 0.8]
    for bad in ["", "a,b", "1:0:0.1", "0.5:1:0", "nan", "-1"]:
        with pytest.raises(ValueError, match="lambda"):
            parse_lambdas(bad)
    assert matches(2.03, 2.0) and not matches(2.05, 2.0)
    rows = [
        {"lambda": 1.0, "t_end_s": 10.0},
        {"lambda": 0.8, "t_end_s": 7.0},
        {"lambda": 1.0, "t_end_s": 12.5},
    ]
    chosen = select_points([0.8, 1.0, 1.2], rows)
    assert chosen == [rows[1], rows[0]]
    assert plant_time_per_point(chosen) == [3.0]
    dwells = [_dwell(1.2 * 2.478, False, "not steady (frequency stepped to 3 Hz): trend of 4.0 sigma")]
    why = missing_reasons([0.8, 1.0, 1.2, 1.4], 2.478, chosen, dwells)
    assert why == {1.2: dwells[0].reason, 1.4: "no dwell at this frequency was recorded"}
    done = _dwell(2.0, True, "point converged")
    done = DwellRecord(**{**done.__dict__, "window_start_s": 1.5, "window_end_s": 3.0})
    assert timing_text([done, dwells[0]]).endswith("3.00 s; physical limit (settle from the poles + "
                                                   "minimum window): 2.50 s; ratio 1.20")  # fmt: skip
    assert timing_text(dwells) == ""
    samples = [(t, 2.0e5 + (1000.0 if t < 1.0 else 0.0)) for t in np.arange(0.0, 3.5, 0.01)]
    assert pressure_settled(samples, 2.0e5, 2.0, 1e-3)
    assert not pressure_settled(samples, 2.0e5, 3.0, 1e-3) and not pressure_settled([], 2.0e5, 2.0, 1e-3)


def test_a_pressure_has_landed_when_both_halves_of_the_window_sit_on_the_setpoint() -> None:
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 2.0, 0.01)
    noisy = [(ti, 1.1e5 + 250.0 * rng.standard_normal()) for ti in t]  # 250 Pa is half of a 0.5 % band
    assert pressure_settled(noisy, 1.1e5, 0.5, 5e-3)
    ramp = [(ti, 1.1e5 * (1.0 - 0.018 * (2.0 - ti))) for ti in t]  # still on its way: the first half is off
    assert not pressure_settled(ramp, 1.1e5, 0.5, 5e-3)
    assert not pressure_settled(noisy[-20:], 1.1e5, 0.5, 5e-3)  # 0.2 s do not span the window


def test_the_way_to_the_first_point_is_reported_beside_its_physical_limit() -> None:
    change = PressureChange(2.0e5, 2.41e5, changed_s=10.0, landed_s=11.2, valve_limited_s=0.48)
    assert "landed" in change.describe() and change.landing_s == pytest.approx(1.2)
    first = DwellRecord(**{**_dwell(1.24, True, "point converged").__dict__, "t_start_s": 11.8,
                           "settle_predicted_s": 1.6, "min_window_s": 2.1, "window_end_s": 15.9})  # fmt: skip
    timing = first_point_timing(change, first)
    assert timing["first_point_s"] == pytest.approx(5.9)
    assert timing["first_point_limit_s"] == pytest.approx(0.48 + 3.7)
    assert timing["ratio"] == pytest.approx(5.9 / 4.18) and timing["cam_arrival_s"] == pytest.approx(0.6)
    assert math.isnan(first_point_timing(change, None)["ratio"])


def test_physical_theory_at_a_warm_operating_point() -> None:
    """A row that reports the damper as it acted (k, zeta_a at the gas temperature) gets the warm-tank
    theory; a row at the wall temperature the plain three-element model."""
    lam = np.array([0.6, 1.0, 1.4])
    warm = warm_tank_frf(lam, K, ZETA_A, Z1, NT, 1.08)
    c = 0.5 * (1.0 + 1.08)
    for i, lam_i in enumerate(lam):
        row = {"lambda": lam_i, "k": c * K, "zeta_a": ZETA_A / math.sqrt(c), "pressure_pa": 2.0e5}
        assert physical_mt1(row, GEOMETRY) == pytest.approx(abs(warm[i]), rel=1e-12)
        cold = {"lambda": lam_i, "k": K, "zeta_a": ZETA_A, "pressure_pa": 2.0e5}
        assert physical_mt1(cold, GEOMETRY) == pytest.approx(
            abs(frf.frf_three_element(lam_i, K, ZETA_A, Z1, NT))
        )


def test_a_node_start_is_a_new_endpoint_of_a_measuring_node_seen_before() -> None:
    starts = NodeStarts()
    starts.observe([("cam_motor", b"a"), ("lvdt_base", b"b"), ("foxglove_bridge", b"c")])
    assert starts.take() == []  # the first look is the baseline
    starts.observe([("lvdt_base", b"b"), ("late_node", b"x"), ("transmissibility_estimator", b"e")])
    assert starts.take() == []  # gone (cam_motor) or first seen (the estimator): no restart yet
    starts.observe([("cam_motor", b"a2"), ("cam_motor", b"a"), ("foxglove_bridge", b"c2")])
    starts.observe([("/rig/cam_motor", b"a2"), ("lvdt_base", b"b")])
    assert starts.take() == ["cam_motor"]  # a new GID, once, even while the old one is still listed
    assert starts.take() == []


def test_after_a_restart_only_a_window_that_starts_later_answers_the_step() -> None:
    point = {"frequency_hz": 2.48, "t_start_s": 100.0}
    assert accepts_point(point, 2.478, -math.inf)
    assert accepts_point(point, 2.478, 100.0)
    assert not accepts_point(point, 2.478, 100.5)  # measured (partly) before the restart
    assert not accepts_point(point, 2.8, -math.inf)


def test_the_precision_for_a_joint_error_bound_follows_sidak_over_the_points() -> None:
    assert target_rel_std_for(1e-3, 1) == pytest.approx(1e-3 / 1.959964, rel=1e-6)
    assert target_rel_std_for(1e-3, 17) == pytest.approx(3.37e-4, rel=5e-3)  # z = 2.97
    rng = np.random.default_rng(7)
    sigma = target_rel_std_for(1e-3, 17)
    errors = rng.normal(0.0, sigma, size=(20000, 17))
    joint = np.mean(np.all(np.abs(errors) <= 1e-3, axis=1))
    assert joint == pytest.approx(0.95, abs=0.005)  # the bound holds for all 17 at once, 95 % of sweeps
    for bad in (0.0, -1e-3, 1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="maximum error"):
            target_rel_std_for(bad, 17)


def test_a_detached_damper_gives_the_case_1_model_whatever_the_tank_pressure() -> None:
    """The controller reports k = zeta_a = 0 with the damper detached while the tank still holds its
    pressure: the settle prediction and the frequency-error slopes must then use case 1 (eq 14), whose
    peak is sharper than the damper's at that pressure (a sweep's points were 3-4.5 std off with it)."""
    f1 = GEOMETRY.natural_frequency_hz
    case1 = PlantModel.at(GEOMETRY, f1, 0.0, 0.0)
    for lam in (0.5, 1.0, 1.05, 2.0):
        assert case1.response(2j * math.pi * lam * f1) == pytest.approx(complex(frf.frf_case1(lam, Z1)))
    pipeline = TransmissibilityPipeline(EstimatorConfig(natural_frequency_hz=f1), GEOMETRY)
    for t in np.arange(0.0, 10.0, 0.1):
        pipeline.add_operating_point(float(t), pressure_pa=2.0e5, zeta_a=0.0, k=0.0)
    model = pipeline._plant_model(10.0)
    assert model is not None
    assert model.slopes(1.05 * f1) == pytest.approx(case1.slopes(1.05 * f1))
    attached = PlantModel.at_pressure(GEOMETRY, f1, 2.0e5)
    assert abs(case1.slopes(1.05 * f1)[0]) > 1.5 * abs(attached.slopes(1.05 * f1)[0])
    pipeline.add_operating_point(10.5, pressure_pa=2.0e5, zeta_a=ZETA_A, k=K)  # reattached: the damper again
    for t in np.arange(10.6, 20.0, 0.1):
        pipeline.add_operating_point(float(t), pressure_pa=2.0e5, zeta_a=ZETA_A, k=K)
    model = pipeline._plant_model(20.0)
    assert model is not None and model.slopes(1.05 * f1) == pytest.approx(attached.slopes(1.05 * f1))
