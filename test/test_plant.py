"""Plant physics (pure): linearised response vs the FRF models, valves, thermal relaxation, cam, sensors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from airdamper_rig.model import plant_kernel
from airdamper_rig.model.damper import damper_properties
from airdamper_rig.model.frf import frf_maxwell, frf_three_element
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.model.plant import (
    INTEGRATORS,
    N_STATES,
    OMEGA,
    PC1,
    PT2,
    TT1,
    TT2,
    X1,
    Plant,
    PlantConfig,
    PlantInputs,
)
from airdamper_rig.model.plant import steady_state_frf as plant_steady_state_frf
from airdamper_rig.model.pneumatics import (
    DM3_PER_S_BAR_IN_SI,
    capillary_mass_flow_kg_s,
    iso6358_flow_function,
    iso6358_mass_flow_kg_s,
)
from airdamper_rig.model.sensors import (
    FirstOrderLowPass,
    LvdtSensor,
    LvdtSensorConfig,
    PressureSensorConfig,
    PressureTransducer,
)

GEOM = RigGeometry()
# 2 x 0.95 L of tanks (PHYSICS.md "Realistic numbers": the valve times are quoted for 1.9 L)
GEOM_1900ML = GEOM.replace(tank_volume_ratio=0.95e-3 / GEOM.cylinder_volume_m3)


def steady_state_frf(
    model: str,
    lam: float,
    pressure_pa: float,
    stroke_m: float = 1e-5,
    thermal_s: float = 0.0,
    integrator: str = "dopri5",
) -> complex:
    """X1/U of the plant (small stroke by default), fitted over 10 cycles after 15 s of settling."""
    cfg = PlantConfig(
        geometry=GEOM,
        model=model,
        eccentricity_m=stroke_m,
        thermal_time_constant_s=thermal_s,
        integrator=integrator,
    )
    return plant_steady_state_frf(cfg, lam, pressure_pa)


def assert_frf_close(measured: complex, theory: complex) -> None:
    """The 1e-5 level in magnitude (both integrators reach about 2e-6 and 3e-4 deg)."""
    assert abs(measured) / abs(theory) == pytest.approx(1.0, abs=1e-5)
    assert math.degrees(np.angle(measured / theory)) == pytest.approx(0.0, abs=1e-3)


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("pressure_pa", [2.0e5, 4.5e5])
@pytest.mark.parametrize("lam", [0.5, 1.0, 1.4, 2.2])
def test_physical_plant_linearised_matches_three_element_frf(
    lam: float, pressure_pa: float, integrator: str
) -> None:
    d = damper_properties(GEOM, pressure_pa)
    theory = frf_three_element(
        lam, float(d.k), float(d.zeta_a), GEOM.system_damping_ratio, GEOM.tank_volume_ratio
    )
    measured = steady_state_frf("physical", lam, pressure_pa, integrator=integrator)
    assert_frf_close(measured, complex(theory))


@pytest.mark.parametrize("lam", [1.0, 2.2])
def test_default_plant_full_stroke_stays_close_to_linear_theory(lam: float) -> None:
    """U = 1.5 mm with thermal relaxation: nonlinearity and heat exchange shift Mt1 by < 0.1 % here."""
    d = damper_properties(GEOM, 2.0e5)
    theory = frf_three_element(
        lam, float(d.k), float(d.zeta_a), GEOM.system_damping_ratio, GEOM.tank_volume_ratio
    )
    measured = steady_state_frf("physical", lam, 2.0e5, stroke_m=1.5e-3, thermal_s=40.0)
    assert abs(measured) / abs(complex(theory)) == pytest.approx(1.0, abs=1e-3)
    assert math.degrees(np.angle(measured / complex(theory))) == pytest.approx(0.0, abs=0.1)


@pytest.mark.parametrize("lam", [0.5, 1.0, 2.2])
def test_fast_path_matches_lsoda_at_full_stroke(lam: float) -> None:
    """U = 1.5 mm, thermal relaxation on: the nonlinear plant, dopri5 against the LSODA reference."""
    fast = steady_state_frf("physical", lam, 2.0e5, stroke_m=1.5e-3, thermal_s=40.0)
    reference = steady_state_frf("physical", lam, 2.0e5, stroke_m=1.5e-3, thermal_s=40.0, integrator="lsoda")
    assert abs(fast) / abs(reference) == pytest.approx(1.0, abs=1e-6)  # measured <= 1.6e-7
    assert math.degrees(np.angle(fast / reference)) == pytest.approx(0.0, abs=1e-4)


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("lam", [0.5, 1.0, 1.4, 2.2])
def test_paper_plant_matches_maxwell_frf(lam: float, integrator: str) -> None:
    d = damper_properties(GEOM, 2.0e5)
    theory = frf_maxwell(lam, float(d.k), float(d.zeta_a), GEOM.system_damping_ratio)
    assert_frf_close(steady_state_frf("paper", lam, 2.0e5, integrator=integrator), complex(theory))


def chunked_run(integrator: str, pressure_pa: float = 6.0e5, seconds: float = 3.0, **config: object) -> tuple:
    """10 ms chunks with a new valve command every chunk (as the PID gives), the cam stepping from 3 to
    6 Hz, full stroke, 7 samples at random instants per chunk; returns (rows, plant)."""
    plant = Plant(PlantConfig(integrator=integrator, **config), pressure_pa)
    rng = np.random.default_rng(1)
    rows = []
    for i in range(round(seconds / 0.01)):
        t0, t1 = plant.t_s, round(plant.t_s + 0.01, 9)
        speed = 2 * math.pi * (3.0 if i < seconds / 0.02 else 6.0)
        inputs = PlantInputs(cam_speed_command_rad_s=speed, valve_command=float(rng.uniform(-1.0, 1.0)))
        rows.append(plant.advance(t1, inputs, np.sort(rng.uniform(t0, t1, 7))))
    return np.concatenate(rows), plant


def test_fast_path_tracks_lsoda_through_input_changes_every_chunk() -> None:
    fast, plant = chunked_run("dopri5")
    reference, _ = chunked_run("lsoda")
    error = np.abs(fast - reference).max(axis=0)
    assert error[X1] < 1e-8  # m, of a 1.5 mm stroke (measured 1e-9)
    assert np.all(error[PC1 : PT2 + 1] < 0.1)  # Pa at 6 bar (measured 0.014)
    assert np.all(error[TT1 : TT2 + 1] < 1e-5)  # K
    assert error[OMEGA] < 1e-6
    assert plant.lsoda_fallbacks == 0
    assert plant.steps < 2000 * 3.0  # steps per plant second: stable and cheap at 6 bar


def test_sample_instants_do_not_change_the_trajectory() -> None:
    """Dense output: asking for states at any instants leaves the integration itself bit for bit the same."""
    finals = []
    for samples_per_chunk in (0, 1, 50):
        plant = Plant(PlantConfig(), 3.0e5)
        inputs = PlantInputs(cam_speed_command_rad_s=20.0, valve_command=0.2)
        for _ in range(100):
            t0 = plant.t_s
            plant.advance(t0 + 0.01, inputs, np.linspace(t0, t0 + 0.01, samples_per_chunk))
        finals.append(plant.state)
    assert np.array_equal(finals[0], finals[1]) and np.array_equal(finals[0], finals[2])


def air_masses(integrator: str, polytropic_index: float) -> np.ndarray:
    """air_mass_kg every 50 ms over 10 s: full stroke at 6 Hz, 6 bar, valve closed, tank heat exchange on."""
    geometry = GEOM.replace(polytropic_index=polytropic_index)
    plant = Plant(PlantConfig(geometry, integrator=integrator, thermal_time_constant_s=40.0), 6.0e5)
    w = 2 * math.pi * 6.0
    plant.set_cam_speed(w)
    masses = [plant.air_mass_kg]
    for _ in range(200):
        plant.advance(plant.t_s + 0.05, PlantInputs(cam_speed_command_rad_s=w))
        masses.append(plant.air_mass_kg)
    return np.array(masses)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_air_mass_is_conserved_with_the_valve_closed(integrator: str) -> None:
    """Isothermal chambers (n = 1): the model conserves the air mass exactly; the integrators to 1e-9
    (measured 5e-12 dopri5, 1e-10 LSODA)."""
    masses = air_masses(integrator, 1.0)
    assert np.max(np.abs(masses / masses[0] - 1.0)) < 1e-9


def test_fast_path_keeps_the_air_mass_account_of_lsoda() -> None:
    """n = 1.4: air_mass_kg counts chamber gas at T0, so the heat the damper dissipates into the chambers
    shows as an apparent gain (model property, 3.6e-4 here); both integrators agree on it to 1e-9."""
    fast, reference = air_masses("dopri5", 1.4), air_masses("lsoda", 1.4)
    assert fast[-1] / fast[0] - 1.0 > 1e-4
    np.testing.assert_allclose(fast, reference, rtol=1e-9)


def test_a_plant_too_stiff_for_the_fast_path_falls_back_to_lsoda() -> None:
    """A 20 mm capillary (fast pole about 2e6 1/s) exhausts dopri5's step budget: LSODA integrates, and the
    result is LSODA's."""
    stiff = GEOM.replace(pipe_diameter_m=0.02)
    fast, plant = chunked_run("dopri5", 2.0e5, 0.5, geometry=stiff)
    reference, _ = chunked_run("lsoda", 2.0e5, 0.5, geometry=stiff)
    assert plant.lsoda_fallbacks >= 1
    np.testing.assert_allclose(fast, reference, rtol=1e-6, atol=1e-9)


def test_physical_and_paper_plants_differ_where_the_models_do() -> None:
    """At lambda 2.2 the Maxwell and three-element FRFs differ by > 1 %: the plants must too."""
    physical, paper = steady_state_frf("physical", 2.2, 2.0e5), steady_state_frf("paper", 2.2, 2.0e5)
    assert abs(abs(physical) / abs(paper) - 1.0) > 0.01


def time_to_cross(plant: Plant, inputs: PlantInputs, target_pa: float, rising: bool, limit_s: float) -> float:
    """When the operating pressure crosses ``target_pa`` (linear between 10 ms samples)."""
    t_before, p_before = plant.t_s, float(plant.operating_pressure_pa())
    while plant.t_s < limit_s:
        t = plant.t_s + np.linspace(0.01, 0.5, 50)
        p = plant.operating_pressure_pa(plant.advance(t[-1], inputs, t))
        hit = np.nonzero(p >= target_pa if rising else p <= target_pa)[0]
        if hit.size:
            i = hit[0]
            t0, p0 = (t[i - 1], p[i - 1]) if i else (t_before, p_before)
            return float(t0 + (t[i] - t0) * (target_pa - p0) / (p[i] - p0))
        t_before, p_before = t[-1], p[-1]
    raise AssertionError(f"pressure never crossed {target_pa} Pa within {limit_s} s")


@pytest.mark.parametrize(
    ("conductance_dm3_s_bar", "fill_s", "vent_s"), [(0.05, 11.0, 55.0), (0.2, 2.75, 13.75)]
)
def test_valve_fill_and_vent_times_in_physics_ranges(
    conductance_dm3_s_bar: float, fill_s: float, vent_s: float
) -> None:
    """PHYSICS.md: 1.9 L from 1 to 3 bar in 3-11 s, 6 to 1.5 bar in 14-55 s for C = 0.2 .. 0.05 dm^3/(s bar).
    Those are isothermal estimates; the plant's gas is adiabatic over seconds (tau 40 s), which fills and
    vents faster by up to n = 1.4. The fast path's times are the LSODA reference's to 0.1 ms."""
    c = conductance_dm3_s_bar * DM3_PER_S_BAR_IN_SI
    times = {}
    for integrator in INTEGRATORS:
        cfg = PlantConfig(
            geometry=GEOM_1900ML,
            fill_conductance_m3_per_s_pa=c,
            vent_conductance_m3_per_s_pa=c,
            integrator=integrator,
        )
        fill = time_to_cross(Plant(cfg, 1.0e5), PlantInputs(valve_command=1.0), 3.0e5, True, 60.0)
        vent = time_to_cross(Plant(cfg, 6.0e5), PlantInputs(valve_command=-1.0), 1.5e5, False, 120.0)
        assert fill_s / 1.45 <= fill <= fill_s
        assert vent_s / 1.45 <= vent <= vent_s
        times[integrator] = np.array([fill, vent])
    np.testing.assert_allclose(times["dopri5"], times["lsoda"], atol=1e-4)


def test_adiabatic_fill_then_thermal_droop() -> None:
    """After a fast fill the gas is hot; with the valve closed the pressure droops with the thermal tau."""
    cfg = PlantConfig(geometry=GEOM_1900ML, fill_conductance_m3_per_s_pa=2e-9, thermal_time_constant_s=30.0)
    plant = Plant(cfg, 1.0e5)
    time_to_cross(plant, PlantInputs(valve_command=1.0), 3.0e5, True, 30.0)  # stops within 0.5 s after
    hot_k, p_hot = plant.state[TT1], float(plant.operating_pressure_pa())
    assert hot_k > cfg.air_temperature_k + 40.0
    end = plant.t_s + 300.0
    states = plant.advance(end, PlantInputs(), [plant.t_s + 30.0, end])
    p_30, p_end = plant.operating_pressure_pa(states)
    assert plant.state[TT1] == pytest.approx(cfg.air_temperature_k, abs=0.1)
    assert p_end == pytest.approx(p_hot * cfg.air_temperature_k / hot_k, rel=0.01)  # isochoric cooling
    assert (p_30 - p_end) / (p_hot - p_end) == pytest.approx(math.exp(-1.0), abs=0.05)


def test_closed_valve_at_rest_holds_pressure() -> None:
    plant = Plant(PlantConfig(), 3.0e5)
    plant.advance(20.0, PlantInputs())
    assert np.allclose(plant.state[2:6], 3.0e5, rtol=1e-9)
    assert abs(plant.state[X1]) < 1e-12


def test_vent_stops_at_atmosphere_and_fill_at_supply() -> None:
    cfg = PlantConfig(
        fill_conductance_m3_per_s_pa=1e-8, vent_conductance_m3_per_s_pa=1e-8, thermal_time_constant_s=0
    )
    vented, filled = Plant(cfg, 2.0e5), Plant(cfg, 2.0e5)
    vented.advance(60.0, PlantInputs(valve_command=-1.0))
    filled.advance(60.0, PlantInputs(valve_command=1.0))
    assert float(vented.operating_pressure_pa()) == pytest.approx(cfg.atmospheric_pressure_pa, rel=1e-3)
    assert float(filled.operating_pressure_pa()) == pytest.approx(cfg.supply_pressure_pa, rel=1e-3)


def test_cam_speed_first_order_and_stall() -> None:
    cfg = PlantConfig(motor_time_constant_s=0.3)
    plant = Plant(cfg, 2.0e5)
    w = 2 * math.pi * 3.0
    (row,) = plant.advance(0.3, PlantInputs(cam_speed_command_rad_s=w), [0.3])
    assert row[OMEGA] == pytest.approx(w * (1 - math.exp(-1.0)), rel=1e-4)
    plant.advance(3.0, PlantInputs(cam_speed_command_rad_s=w))
    (stalled,) = plant.advance(3.2, PlantInputs(cam_speed_command_rad_s=w, motor_stalled=True), [3.2])
    assert abs(stalled[OMEGA]) < 1e-3 * w


def test_full_stroke_runs_and_stays_physical() -> None:
    """U = 1.5 mm at 6 Hz and 6 bar: nonlinear, but pressures stay positive and the mass bounded."""
    plant = Plant(PlantConfig(thermal_time_constant_s=40.0), 6.0e5)
    w = 2 * math.pi * 6.0
    plant.set_cam_speed(w)
    t = np.linspace(0.01, 5.0, 500)
    states = plant.advance(5.0, PlantInputs(cam_speed_command_rad_s=w), t)
    assert np.all(states[:, 2:6] > 1e5)
    assert np.max(np.abs(states[:, X1])) < 5e-3
    assert np.all(np.isfinite(states))


def test_plant_is_deterministic() -> None:
    runs = []
    for _ in range(2):
        plant = Plant(PlantConfig(), 2.0e5)
        runs.append(
            plant.advance(2.0, PlantInputs(cam_speed_command_rad_s=15.0, valve_command=0.3), [1.0, 2.0])
        )
    assert np.array_equal(runs[0], runs[1])


def test_plant_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="model"):
        PlantConfig(model="maxwell")
    with pytest.raises(ValueError, match="critical_pressure_ratio"):
        PlantConfig(critical_pressure_ratio=1.0)
    with pytest.raises(ValueError, match="initial_pressure_pa"):
        Plant(PlantConfig(), -1.0)
    plant = Plant(PlantConfig())
    plant.advance(1.0, PlantInputs())
    with pytest.raises(ValueError, match="before the plant time"):
        plant.advance(0.5, PlantInputs())
    with pytest.raises(ValueError, match="sample_times_s"):
        plant.advance(2.0, PlantInputs(), [1.5, 1.2])


def test_iso6358_flow_law() -> None:
    b = 0.3
    assert iso6358_flow_function(0.1, b) == 1.0
    assert iso6358_flow_function(b, b) == 1.0
    assert iso6358_flow_function(1.0, b) == 0.0
    # continuous at the laminar edge, monotonic decreasing above b
    assert iso6358_flow_function(0.999 - 1e-9, b) == pytest.approx(
        iso6358_flow_function(0.999 + 1e-9, b), rel=1e-4
    )
    ratios = np.linspace(b, 1.0, 400)
    phis = [iso6358_flow_function(r, b) for r in ratios]
    assert np.all(np.diff(phis) <= 0)
    choked = iso6358_mass_flow_kg_s(7e5, 1e5, 293.15, 293.15, 1e-9, b)
    assert choked == pytest.approx(1e-9 * 1.185 * 7e5)
    assert iso6358_mass_flow_kg_s(1e5, 7e5, 293.15, 293.15, 1e-9, b) == pytest.approx(-choked)


def test_flow_laws_compiled_and_plain_python_agree() -> None:
    """One model, two executions: the plant's numba copies of the flow laws give what the plain-Python
    laws (the pressure controller's safety observer calls those) give, over wide random ranges and at the
    laws' edges (choked, laminar edge, equal pressures, reverse flow)."""
    rng = np.random.default_rng(26)
    n = 4000
    b = rng.uniform(0.0, 0.95, n)
    p_up = 10 ** rng.uniform(3.0, 6.5, n)
    # pressure ratios across every branch, with a share just around the laminar edge and at b itself
    ratio = np.concatenate(
        [
            rng.uniform(0.0, 1.2, n - 600),
            0.999 + rng.uniform(-2e-6, 2e-6, 300),
            np.ones(100),
            b[:200],
        ]
    )
    p_down = p_up * ratio
    t_a, t_b = rng.uniform(200.0, 450.0, (2, n))
    conductance = np.where(rng.random(n) < 0.05, 0.0, 10 ** rng.uniform(-12.0, -6.0, n))
    for i in range(n):
        assert plant_kernel.iso6358_flow_function(ratio[i], b[i]) == pytest.approx(
            iso6358_flow_function(ratio[i], b[i]), rel=1e-13, abs=1e-300
        )
        args = (p_up[i], p_down[i], t_a[i], t_b[i], conductance[i], b[i])
        assert plant_kernel.iso6358_mass_flow_kg_s(*args) == pytest.approx(
            iso6358_mass_flow_kg_s(*args), rel=1e-13, abs=1e-300
        )
        assert plant_kernel.iso6358_mass_flow_kg_s(*args) == pytest.approx(
            -iso6358_mass_flow_kg_s(p_down[i], p_up[i], t_b[i], t_a[i], conductance[i], b[i]),
            rel=1e-13,
            abs=1e-300,
        )
        capillary = (p_up[i], p_down[i], conductance[i], t_a[i])
        assert plant_kernel.capillary_mass_flow_kg_s(*capillary) == pytest.approx(
            capillary_mass_flow_kg_s(*capillary), rel=1e-13, abs=1e-300
        )


def test_capillary_flow_linearises_to_cr_dp() -> None:
    p, dp, c_r, t = 2e5, 10.0, GEOM.capillary_conductance_m3_per_pa_s, 293.15
    mass = capillary_mass_flow_kg_s(p + dp / 2, p - dp / 2, c_r, t)
    volumetric = mass * 287.05 * t / p
    assert volumetric == pytest.approx(c_r * dp, rel=1e-9)


def test_low_pass_matches_continuous_first_order_on_a_sine() -> None:
    bw, f, rate = 250.0, 6.0, 1000.0
    lp = FirstOrderLowPass(bw)
    t = np.arange(0, 1.0, 1 / rate)
    y = np.array([lp.step(ti, math.sin(2 * math.pi * f * ti)) for ti in t])
    h = 1.0 / (1.0 + 1j * f / bw)
    expected = np.abs(h) * np.sin(2 * math.pi * f * t + np.angle(h))
    assert np.max(np.abs(y[500:] - expected[500:])) < 2e-4


def test_lvdt_sensor_noise_offset_nonlinearity() -> None:
    cfg = LvdtSensorConfig(noise_rms_m=7e-6, bandwidth_hz=0.0, offset_m=1e-4, nonlinearity_fs=0.0025)
    sensor = LvdtSensor(cfg, np.random.default_rng(1))
    readings = np.array([sensor.measure(i * 1e-3, 0.0) for i in range(20000)])
    assert readings.mean() == pytest.approx(1e-4, abs=2e-7)
    assert readings.std() == pytest.approx(7e-6, rel=0.03)
    clean = LvdtSensor(LvdtSensorConfig(noise_rms_m=0.0, bandwidth_hz=0.0), np.random.default_rng(1))
    x = np.linspace(-25e-3, 25e-3, 2001)
    error = np.array([clean.measure(i, xi) for i, xi in enumerate(x)]) - x
    assert np.max(np.abs(error)) == pytest.approx(0.0025 * 25e-3, rel=1e-3)
    assert abs(error[0]) < 1e-12 and abs(error[-1]) < 1e-12


@pytest.mark.parametrize("rate_hz", [250.0, 1000.0, 4000.0])
def test_lvdt_noise_is_band_limited_by_the_conditioner(rate_hz: float) -> None:
    """The noise comes out of the conditioner's 250 Hz bandwidth: rms 7 um at any rate, and samples h
    apart share exp(-2 pi 250 h) of it (0.002 at 250 Hz, 0.21 at 1 kHz, 0.68 at 4 kHz)."""
    sensor = LvdtSensor(LvdtSensorConfig(bandwidth_hz=250.0, nonlinearity_fs=0.0), np.random.default_rng(3))
    noise = np.array([sensor.measure(i / rate_hz, 0.0) for i in range(40000)])
    assert noise.std() == pytest.approx(7e-6, rel=0.03)
    lag1 = float(noise[1:] @ noise[:-1] / (noise @ noise))
    assert lag1 == pytest.approx(math.exp(-2.0 * math.pi * 250.0 / rate_hz), abs=0.015)


def test_pressure_transducer_failures_and_determinism() -> None:
    cfg = PressureSensorConfig(noise_rms_pa=250.0)
    a, b = (
        PressureTransducer(cfg, np.random.default_rng(5)),
        PressureTransducer(cfg, np.random.default_rng(5)),
    )
    assert [a.measure(2e5) for _ in range(5)] == [b.measure(2e5) for _ in range(5)]
    last = a.measure(2e5)
    a.set_failure("stuck")
    assert a.measure(3e5) == last
    a.set_failure("zero")
    assert a.measure(3e5) == 0.0
    a.set_failure("silent")
    assert a.measure(3e5) is None
    with pytest.raises(ValueError, match="pressure sensor failure"):
        a.set_failure("melted")
    a.set_failure("")
    assert a.measure(2e7) == cfg.full_scale_pa


def test_advance_takes_any_sequence_of_sample_times_and_any_state_array() -> None:
    a, b = Plant(PlantConfig(), 2.0e5), Plant(PlantConfig(), 2.0e5)
    b.state = list(b.state)  # a list, or a strided view, is converted for the compiled code
    times = np.linspace(0.0, 0.1, 21)
    rows_a = a.advance(0.1, PlantInputs(cam_speed_command_rad_s=10.0), times[::2])
    rows_b = b.advance(0.1, PlantInputs(cam_speed_command_rad_s=10.0), tuple(times[::2]))
    assert np.array_equal(rows_a, rows_b) and rows_a.shape == (11, N_STATES)
    assert np.array_equal(a.state, b.state)
    with pytest.raises(ValueError, match="sample_times_s"):
        a.advance(0.2, PlantInputs(), [0.05])  # before the plant time
    with pytest.raises(ValueError, match="sample_times_s"):
        a.advance(0.2, PlantInputs(), [0.3])  # after t_end
