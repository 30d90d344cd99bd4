"""Stepped-sine records of the quarter-car rig, made by code that shares nothing with ``airdamper_rig``.

The estimator's own test records (``airdamper_rig.estimation.synthetic``) carry its own assumptions about
the cam: a ramp behind a first-order motor lag, a smooth speed signal. This module is a second, independent
author: it imports numpy, scipy and rosbags only, writes the rig's physics from PHYSICS.md's equations
itself, and draws what a real rig varies (the drive's approach to a new speed, speed ripple, speed noise and
encoder quantisation, LVDT noise, clocks, jitter, dropouts) from wide ranges. Tests use it for

- the property test of the dwell policy over cam behaviours (records fed to the pipeline directly), and
- rosbag2 bags (sqlite3 and mcap) written with rosbags' own writer, as another tool would write them.

The plant is the linear three-element model (cylinder air spring K_c in series with the tank spring k_a
parallel to the capillary dashpot c_a, all beside the suspension k1, c1), simulated on a 4 kHz grid by an
exactly discretised (first-order hold) transfer function. Its truth for a dwell is X1/U at the dwell's
final cam frequency. SI units throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import signal

SIM_RATE_HZ = 4000.0  # the plant's integration grid [Hz]
PRE_ROLL_S = 20.0  # simulated before t = 0 at the first frequency, so the record starts in steady state [s]
CAM_AMPLITUDE_M = 1.5e-3  # eccentric cam: u = U sin(theta)
LVDT_COUNT_M = 50e-3 / 4096  # 12-bit ADC over +/-25 mm [m/count]


@dataclass(frozen=True)
class Rig:
    """The quarter-car rig with its air damper, linearised: masses, springs and dashpots [SI]."""

    m1: float = 4.0
    k1: float = 970.0
    zeta1: float = 0.133
    k_a: float = 0.0  # tank air spring [N/m]
    K_c: float = 0.0  # cylinder air spring [N/m]
    c_a: float = 0.0  # capillary dashpot [N s/m]

    @classmethod
    def at_pressure(
        cls,
        pressure_pa: float,
        *,
        bore_free_piston_m: float = 0.02985,
        rod_m: float = 0.010,
        stroke_height_m: float = 0.015,
        pipe_d_m: float = 0.00285,
        pipe_l_m: float = 3.0,
        tank_ratio: float = 60.0,
        n: float = 1.4,
        mu: float = 1.81e-5,
    ) -> Rig:
        """PHYSICS.md: k_a = 2 n p s^2 / v_t, K_c = Nt k_a, c_a = 2 s^2 / c_r, c_r = pi d^4 / (128 mu l)."""
        s = math.pi / 4.0 * (bore_free_piston_m**2 - rod_m**2)
        v_c = s * stroke_height_m
        k_a = 2.0 * n * pressure_pa * s**2 / (tank_ratio * v_c)
        c_r = math.pi * pipe_d_m**4 / (128.0 * mu * pipe_l_m)
        return cls(k_a=k_a, K_c=tank_ratio * k_a, c_a=2.0 * s**2 / c_r)

    @property
    def c1(self) -> float:
        return 2.0 * self.zeta1 * math.sqrt(self.k1 * self.m1)

    @property
    def k(self) -> float:
        return self.k_a / self.k1

    @property
    def zeta_a(self) -> float:
        return self.c_a / (2.0 * self.m1 * math.sqrt(self.k_a / self.m1))

    def polynomials(self) -> tuple[np.ndarray, np.ndarray]:
        """X1/U = N(s)/D(s) in s [rad/s]: the damper's impedance K_c (k_a + c_a s)/(K_c + k_a + c_a s) beside
        k1 + c1 s, cleared of its denominator."""
        inner = np.array([self.c_a, self.K_c + self.k_a])
        suspension = np.array([self.c1, self.k1])
        num = np.polyadd(np.polymul(suspension, inner), self.K_c * np.array([self.c_a, self.k_a]))
        den = np.polyadd(np.polymul([self.m1, 0.0, 0.0], inner), num)
        return num, den

    def response(self, frequency_hz: float | np.ndarray) -> np.ndarray:
        """X1/U at j 2 pi f."""
        num, den = self.polynomials()
        s = 2j * math.pi * np.asarray(frequency_hz, dtype=float)
        return np.polyval(num, s) / np.polyval(den, s)

    def slowest_decay_per_s(self) -> float:
        _, den = self.polynomials()
        return float(-np.roots(den).real.max())

    def simulate(self, t_s: np.ndarray, u_m: np.ndarray) -> np.ndarray:
        """x1 on the uniform grid ``t_s`` for the base ``u_m`` (exact for u linear between grid points),
        starting from rest with u = 0 (the pre-roll makes the start irrelevant)."""
        dt = float(t_s[1] - t_s[0])
        num, den = self.polynomials()
        bd, ad, _ = signal.cont2discrete((num, den), dt, method="foh")
        return signal.lfilter(np.ravel(bd), ad, u_m)


# ----- the cam: speed profiles the drives of real rigs show -----


@dataclass(frozen=True)
class Approach:
    """How the drive moves the cam from one speed to the next.

    kind: ``ramp`` (linear over ``duration_s``: a drive's ramp generator), ``lag`` (first order, time
    constant ``duration_s``), ``second_order`` (natural frequency ``omega_rad_s``, overshoot ``overshoot``),
    ``ramp_lag`` (a ramp of ``duration_s`` behind a first-order lag ``lag_s``) or ``step`` (none)."""

    kind: str
    duration_s: float = 0.0
    overshoot: float = 0.0
    omega_rad_s: float = 0.0
    lag_s: float = 0.0

    def fraction(self, tau_s: np.ndarray) -> np.ndarray:
        """Share of the step done at ``tau_s`` after it began (0 before, -> 1)."""
        tau = np.maximum(np.asarray(tau_s, dtype=float), 0.0)
        if self.kind == "step":
            return (tau > 0).astype(float)
        if self.kind == "ramp":
            return np.clip(tau / self.duration_s, 0.0, 1.0)
        if self.kind == "lag":
            return 1.0 - np.exp(-tau / self.duration_s)
        if self.kind == "ramp_lag":
            return _ramp_through_lag(tau, self.duration_s, self.lag_s)
        if self.kind == "second_order":
            return _second_order_step(tau, self.omega_rad_s, self.overshoot)
        raise ValueError(f"unknown approach {self.kind!r}")

    def settled_after_s(self, rel: float) -> float:
        """Time after the start of the step from which the remaining share stays below ``rel``."""
        tau = np.linspace(0.0, 60.0, 240001)
        off = np.flatnonzero(np.abs(1.0 - self.fraction(tau)) > rel)
        return float(tau[off[-1] + 1]) if off.size else 0.0


def _ramp_through_lag(tau: np.ndarray, ramp_s: float, lag_s: float) -> np.ndarray:
    """A unit ramp over ``ramp_s`` through a first-order lag ``lag_s`` (exact)."""

    def ramp_response(t: np.ndarray) -> np.ndarray:  # response to the unbounded ramp t / ramp_s
        t = np.maximum(t, 0.0)
        return (t - lag_s * (1.0 - np.exp(-t / lag_s))) / ramp_s

    return ramp_response(tau) - ramp_response(tau - ramp_s)


def _second_order_step(tau: np.ndarray, omega: float, overshoot: float) -> np.ndarray:
    """Unit step response of an underdamped second-order loop with the given fractional overshoot."""
    if overshoot <= 0.0:  # critically damped
        return 1.0 - (1.0 + omega * tau) * np.exp(-omega * tau)
    zeta = -math.log(overshoot) / math.sqrt(math.pi**2 + math.log(overshoot) ** 2)
    wd = omega * math.sqrt(1.0 - zeta**2)
    envelope = np.exp(-zeta * omega * tau)
    return 1.0 - envelope * (np.cos(wd * tau) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * tau))


@dataclass(frozen=True)
class Dwell:
    """One stretch of the record: the cam is commanded to ``frequency_hz`` at ``t_command_s`` and held for
    ``length_s`` (from the command to the next one)."""

    frequency_hz: float
    t_command_s: float
    length_s: float
    approach: Approach

    @property
    def t_end_s(self) -> float:
        return self.t_command_s + self.length_s


@dataclass(frozen=True)
class CamSignal:
    """What the cam's encoder channel reports: ripple on the true speed, and how the speed is measured."""

    ripple_1: float = 0.0  # relative speed ripple at the cam frequency
    ripple_2: float = 0.0  # ... and at twice it
    ripple_phase: tuple[float, float] = (0.0, 0.0)
    noise_rel: float = 0.0  # white noise on each reported speed, relative rms
    counts_per_rev: int = 0  # > 0: the speed is a count difference over ``speed_window_s`` (quantised)
    speed_window_s: float = 0.02
    rate_hz: float = 50.0
    jitter_s: float = 0.0


@dataclass(frozen=True)
class LvdtSignal:
    """One LVDT channel: rate, noise, quantisation, clock error of its stamps, and dropouts."""

    rate_hz: float = 250.0
    noise_m: float = 7e-6
    quantise: bool = True
    clock_ppm: float = 0.0  # stamps run this much fast
    clock_offset_s: float = 0.0  # ... and start this much late (the sample instant is the truth)
    jitter_s: float = 0.0  # sample instants scatter around their nominal grid (stamps are exact)
    dropouts: tuple[tuple[float, float], ...] = ()  # (start, length) of lost stretches [s]
    drift_m_s: float = 0.0  # a slow drift of the reading [m/s]


@dataclass
class Record:
    """Everything one run of the rig produced, with the truth."""

    rig: Rig
    pressure_pa: float
    dwells: list[Dwell]
    base_t: np.ndarray
    base_m: np.ndarray
    sprung_t: np.ndarray
    sprung_m: np.ndarray
    cam_t: np.ndarray
    cam_position_rad: np.ndarray
    cam_speed_rad_s: np.ndarray
    pressure_t: np.ndarray
    pressure_meas_pa: np.ndarray
    settle_s: list[float] = field(default_factory=list)  # per dwell: the true settle after its command
    grid_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the simulation grid [s]
    grid_hz: np.ndarray = field(default_factory=lambda: np.zeros(0))  # true cam frequency on it [Hz]

    def mean_frequency_hz(self, t0_s: float, t1_s: float) -> float:
        """The cam's true mean frequency over [t0_s, t1_s] (ripple included, as the base sees it)."""
        sel = (self.grid_t >= t0_s) & (self.grid_t <= t1_s)
        return float(np.mean(self.grid_hz[sel]))

    def truth(self, i: int) -> complex:
        """X1/U at dwell i's final frequency."""
        return complex(self.rig.response(self.dwells[i].frequency_hz))


def true_frequency_hz(t_s: np.ndarray, dwells: list[Dwell], start_hz: float) -> np.ndarray:
    """The cam's mean-speed frequency (no ripple) at ``t_s``: each dwell's approach from where the last
    one had got to when it was commanded."""
    f = np.full(t_s.shape, start_hz, dtype=float)
    for d in dwells:
        mask = t_s >= d.t_command_s
        at_command = float(np.interp(d.t_command_s, t_s, f))
        share = d.approach.fraction(t_s[mask] - d.t_command_s)
        f[mask] = at_command + (d.frequency_hz - at_command) * share
    return f


def simulate(
    rig: Rig,
    pressure_pa: float,
    dwells: list[Dwell],
    cam: CamSignal,
    base: LvdtSignal,
    sprung: LvdtSignal,
    rng: np.random.Generator,
    *,
    start_hz: float | None = None,
    settle_rel: float = 1e-4,
    pressure_rate_hz: float = 50.0,
) -> Record:
    """Run the rig through ``dwells`` (the cam at ``start_hz``, default the first dwell's frequency, before
    the first command) and sample every channel."""
    t_end = dwells[-1].t_end_s
    first = dwells[0].frequency_hz if start_hz is None else start_hz
    grid = np.arange(-PRE_ROLL_S, t_end + 0.5, 1.0 / SIM_RATE_HZ)
    f_mean = true_frequency_hz(grid, dwells, first)
    theta0 = 2.0 * math.pi * np.cumsum(f_mean) / SIM_RATE_HZ
    ripple = cam.ripple_1 * np.sin(theta0 + cam.ripple_phase[0]) + cam.ripple_2 * np.sin(
        2.0 * theta0 + cam.ripple_phase[1]
    )
    f_true = f_mean * (1.0 + ripple)
    theta = 2.0 * math.pi * np.cumsum(f_true) / SIM_RATE_HZ + rng.uniform(0, 2 * math.pi)
    u = CAM_AMPLITUDE_M * np.sin(theta)
    x = rig.simulate(grid, u)

    base_t, base_m = _sample_lvdt(grid, u, base, t_end, rng)
    sprung_t, sprung_m = _sample_lvdt(grid, x, sprung, t_end, rng)
    cam_t, cam_pos, cam_speed = _sample_cam(grid, theta, f_true, cam, t_end, rng)
    p_t = np.arange(0.0, t_end, 1.0 / pressure_rate_hz)
    p_meas = pressure_pa + rng.normal(0.0, 150.0, p_t.size)
    record = Record(
        rig, pressure_pa, dwells, base_t, base_m, sprung_t, sprung_m, cam_t, cam_pos, cam_speed, p_t, p_meas
    )
    record.settle_s = [true_settle_s(grid, u, x, d, rig, settle_rel) for d in dwells]
    record.grid_t, record.grid_hz = grid, f_true
    return record


def _sample_lvdt(
    grid: np.ndarray, signal_m: np.ndarray, lvdt: LvdtSignal, t_end: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Sample instants on the board's grid (with jitter), its stamps (clock error), noise, drift,
    quantisation; dropouts removed."""
    nominal = np.arange(rng.uniform(0, 1.0 / lvdt.rate_hz), t_end, 1.0 / lvdt.rate_hz)
    instants = nominal + rng.normal(0.0, lvdt.jitter_s, nominal.size) if lvdt.jitter_s else nominal
    value = np.interp(instants, grid, signal_m) + lvdt.drift_m_s * instants
    value = value + rng.normal(0.0, lvdt.noise_m, value.size)
    if lvdt.quantise:
        value = np.round(value / LVDT_COUNT_M) * LVDT_COUNT_M
    stamps = instants * (1.0 + lvdt.clock_ppm * 1e-6) + lvdt.clock_offset_s
    keep = np.ones(stamps.size, dtype=bool)
    for start, length in lvdt.dropouts:
        keep &= ~((instants >= start) & (instants < start + length))
    order = np.argsort(stamps[keep], kind="stable")
    return stamps[keep][order], value[keep][order]


def _sample_cam(
    grid: np.ndarray,
    theta: np.ndarray,
    f_true: np.ndarray,
    cam: CamSignal,
    t_end: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cam messages: stamp, angle (wrapped) and speed, measured as the channel measures it."""
    t = np.arange(rng.uniform(0, 1.0 / cam.rate_hz), t_end, 1.0 / cam.rate_hz)
    if cam.jitter_s:
        t = np.sort(t + rng.normal(0.0, cam.jitter_s, t.size))
    angle = np.interp(t, grid, theta)
    if cam.counts_per_rev > 0:
        per_count = 2.0 * math.pi / cam.counts_per_rev
        earlier = np.interp(t - cam.speed_window_s, grid, theta)
        counts_now, counts_then = np.floor(angle / per_count), np.floor(earlier / per_count)
        speed = (counts_now - counts_then) * per_count / cam.speed_window_s
        angle = counts_now * per_count
    else:
        speed = 2.0 * math.pi * np.interp(t, grid, f_true)
    if cam.noise_rel:
        speed = speed * (1.0 + rng.normal(0.0, cam.noise_rel, t.size))
    return t, np.mod(angle, 2.0 * math.pi), speed


def true_settle_s(
    grid: np.ndarray, u: np.ndarray, x: np.ndarray, dwell: Dwell, rig: Rig, settle_rel: float
) -> float:
    """When, after the dwell's command, the record is steady for measuring: from then to the dwell's end,
    every window of WINDOW_CYCLES cycles that a plain least-squares fit at the final frequency (cos, sin,
    offset, trend, harmonics 2-5) makes of the noise-free u and x gives X1/U within ``settle_rel`` of the
    plant's X1/U. inf when no such time leaves a window in the dwell."""
    step = max(1, int(SIM_RATE_HZ / SETTLE_FIT_RATE_HZ))
    mask = (grid >= dwell.t_command_s) & (grid < dwell.t_end_s)
    t, uu, xx = grid[mask][::step], u[mask][::step], x[mask][::step]
    f = dwell.frequency_hz
    window = WINDOW_CYCLES / f
    starts = np.arange(t[0], t[-1] - window, SETTLE_GRID_S)
    if not starts.size:
        return math.inf
    ratio = _sliding_fit_ratios(t, uu, xx, f, starts, window)
    ok = np.abs(ratio / complex(rig.response(f)) - 1.0) <= settle_rel
    if not ok[-1]:
        return math.inf
    bad = np.flatnonzero(~ok)
    first_good = starts[bad[-1] + 1] if bad.size else starts[0]
    return float(first_good - dwell.t_command_s)


WINDOW_CYCLES = 2.6  # the shortest window the truth judges a dwell by [cycles]
SETTLE_FIT_RATE_HZ = 500.0  # the noise-free signals are fitted at this rate [Hz]
SETTLE_GRID_S = 0.05  # window starts tried [s]


def _sliding_fit_ratios(
    t: np.ndarray, u: np.ndarray, x: np.ndarray, f: float, starts: np.ndarray, window: float
) -> np.ndarray:
    """Fitted X1/U of every window [a, a + window] for a in ``starts``: the normal equations of each
    window from running sums of the columns' outer products (the fit does not depend on where the time
    origin is: offset and trend span the same space from any origin)."""
    w = 2.0 * math.pi * f
    tau = t - t[0]
    cols = [np.cos(w * tau), np.sin(w * tau), np.ones_like(tau), tau / window]
    for h in range(2, 6):
        cols += [np.cos(h * w * tau), np.sin(h * w * tau)]
    basis = np.column_stack(cols)
    gram = np.concatenate(
        [
            np.zeros((1, basis.shape[1], basis.shape[1])),
            np.cumsum(basis[:, :, None] * basis[:, None, :], axis=0),
        ]
    )
    rhs = np.concatenate(
        [
            np.zeros((1, basis.shape[1], 2)),
            np.cumsum(basis[:, :, None] * np.column_stack([u, x])[:, None, :], axis=0),
        ]
    )
    lo = np.searchsorted(t, starts)
    hi = np.searchsorted(t, starts + window, side="right")
    coef = np.linalg.solve(gram[hi] - gram[lo], rhs[hi] - rhs[lo])  # (windows, columns, [u, x])
    amp_u = coef[:, 0, 0] - 1j * coef[:, 1, 0]
    amp_x = coef[:, 0, 1] - 1j * coef[:, 1, 1]
    return np.asarray(amp_x / amp_u)


# ----- random records over the behaviours a real cam shows -----


def random_approach(rng: np.random.Generator) -> Approach:
    """One drive behaviour from the ranges the property test covers."""
    kind = rng.choice(["ramp", "lag", "second_order", "ramp_lag", "step"], p=[0.3, 0.25, 0.25, 0.15, 0.05])
    if kind == "ramp":
        return Approach("ramp", duration_s=float(rng.uniform(0.1, 3.0)))
    if kind == "lag":
        return Approach("lag", duration_s=float(rng.uniform(0.05, 1.0)))
    if kind == "ramp_lag":
        return Approach(
            "ramp_lag", duration_s=float(rng.uniform(0.1, 1.5)), lag_s=float(rng.uniform(0.05, 0.5))
        )
    if kind == "second_order":
        return Approach(
            "second_order", overshoot=float(rng.uniform(0.0, 0.2)), omega_rad_s=float(rng.uniform(4.0, 40.0))
        )
    return Approach("step")


def random_cam_signal(rng: np.random.Generator) -> CamSignal:
    quantised = rng.random() < 0.3
    return CamSignal(
        ripple_1=float(rng.uniform(0.001, 0.01)) if rng.random() < 0.5 else 0.0,
        ripple_2=float(rng.uniform(0.001, 0.01)) if rng.random() < 0.5 else 0.0,
        ripple_phase=(float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0, 2 * math.pi))),
        noise_rel=float(rng.uniform(0.0, 0.005)),
        counts_per_rev=int(rng.choice([1024, 2048, 4096, 8192])) if quantised else 0,
        speed_window_s=float(rng.choice([0.02, 0.05, 0.1])),
        rate_hz=float(rng.choice([50.0, 100.0, 200.0])),
        jitter_s=float(rng.uniform(0.0, 2e-3)),
    )


def random_lvdt(rng: np.random.Generator, rate_hz: float, t_end: float) -> LvdtSignal:
    drop = ()
    if rng.random() < 0.2:
        start = float(rng.uniform(0.0, t_end))
        drop = ((start, float(rng.uniform(0.02, 0.3))),)
    return LvdtSignal(
        rate_hz=rate_hz,
        noise_m=float(rng.uniform(5e-6, 10e-6)),
        clock_ppm=float(rng.uniform(-50.0, 50.0)),
        clock_offset_s=float(rng.uniform(-2e-3, 2e-3)),
        jitter_s=float(rng.uniform(0.0, 2e-5)),
        dropouts=drop,
        drift_m_s=float(rng.uniform(-20e-6, 20e-6)),
    )


def random_dwells(
    rng: np.random.Generator, n: int, f_range: tuple[float, float] = (1.25, 4.9)
) -> tuple[list[Dwell], float]:
    """``n`` dwells at random frequencies (steps of at least 3 %), lengths 2-10 s, each with its own
    approach; and the speed the cam had before (already at speed, or from elsewhere)."""
    dwells: list[Dwell] = []
    t = float(rng.uniform(0.0, 1.0))
    previous = float(rng.uniform(*f_range))
    start = previous
    for _ in range(n):
        while True:
            f = float(rng.uniform(*f_range))
            if abs(f / previous - 1.0) >= 0.03:
                break
        length = float(rng.uniform(2.0, 10.0))
        dwells.append(Dwell(f, t, length, random_approach(rng)))
        t += length
        previous = f
    return dwells, start


# ----- rosbag2 bags, as another tool writes them -----


def write_bag(record: Record, path: Path, storage: str, t0_ns: int = 1_765_000_000_000_000_000) -> None:
    """The record as a rosbag2 bag (rosbags' own writer): /lvdt/base, /lvdt/sprung, /cam/joint_state and
    /damper/pressure, stamped from ``t0_ns``, received 0.2-3 ms after their stamps (the bag time)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    JointState = store.types["sensor_msgs/msg/JointState"]
    FluidPressure = store.types["sensor_msgs/msg/FluidPressure"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    rng = np.random.default_rng(7)

    def header(t_s: float, frame: str):
        ns = t0_ns + round(t_s * 1e9)
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame)

    messages: list[tuple[int, str, bytes]] = []

    def add(topic: str, t_s: np.ndarray, make) -> None:
        latency = rng.uniform(2e-4, 3e-3, t_s.size)
        for i, ts in enumerate(t_s):
            raw = store.serialize_cdr(make(i, float(ts)), msgtypes[topic])
            messages.append((t0_ns + round((ts + latency[i]) * 1e9), topic, bytes(raw)))

    empty = np.array([], dtype=float)
    msgtypes = {
        "/lvdt/base": "sensor_msgs/msg/JointState",
        "/lvdt/sprung": "sensor_msgs/msg/JointState",
        "/cam/joint_state": "sensor_msgs/msg/JointState",
        "/damper/pressure": "sensor_msgs/msg/FluidPressure",
    }
    for topic, name, t, v in (
        ("/lvdt/base", "base", record.base_t, record.base_m),
        ("/lvdt/sprung", "sprung_mass", record.sprung_t, record.sprung_m),
    ):
        add(
            topic,
            t,
            lambda i, ts, name=name, v=v: JointState(
                header=header(ts, name), name=[name], position=np.array([v[i]]), velocity=empty, effort=empty
            ),
        )
    add(
        "/cam/joint_state",
        record.cam_t,
        lambda i, ts: JointState(
            header=header(ts, "cam"),
            name=["cam"],
            position=np.array([record.cam_position_rad[i]]),
            velocity=np.array([record.cam_speed_rad_s[i]]),
            effort=empty,
        ),
    )
    add(
        "/damper/pressure",
        record.pressure_t,
        lambda i, ts: FluidPressure(
            header=header(ts, "tank"), fluid_pressure=float(record.pressure_meas_pa[i]), variance=0.0
        ),
    )
    messages.sort(key=lambda m: m[0])
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=8, storage_plugin=plugin) as writer:
        connections = {
            topic: writer.add_connection(topic, msgtype, typestore=store)
            for topic, msgtype in msgtypes.items()
        }
        for ns, topic, raw in messages:
            writer.write(connections[topic], ns, raw)
