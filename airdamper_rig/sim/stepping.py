"""Stepping the simulated rig in real time (pure): pacing against wall time, /clock sub-chunks, backlog hold,
and the achieved real-time factor that sim_plant reports on /diagnostics.

Every wall-clock tick the rig advances by wall time x ``real_time_factor`` (held while a connected host leaves
more than ``max_backlog_lines`` frames unread on a board; never skipping samples), in sub-chunks of at most
MAX_SUB_CHUNK_S and 1 / ``clock_rate_hz`` of plant time. The plant reads the host's commands once per
sub-chunk, so the sub-chunk, not the /clock rate, sets how fast the valve loop acts. A tick has at most
MAX_SUB_CHUNKS_PER_TICK sub-chunks, so they grow beyond 10 ms only where a tick covers more than 0.2 s of
plant time (real-time factors above 20, or a catch-up after a stall above real-time factor 1). A /clock is
due after a sub-chunk that ends in a later period of 1 / ``clock_rate_hz`` than the last /clock did (the
first one at once); a new rate applies from the next sub-chunk.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from airdamper_rig.contract import DiagnosticValue, Level
from airdamper_rig.model.geometry import check_positive
from airdamper_rig.parameters import ParameterSpec, ParameterTable
from airdamper_rig.sim.pacing import Pacer
from airdamper_rig.sim.rig import PLANT_QUANTUM_S, GroundTruth, SimRig, in_later_period

MAX_SUB_CHUNKS_PER_TICK = 20  # 20 x 10 ms covers RTF 20, and a whole catch-up chunk at RTF 1
MAX_SUB_CHUNK_S = 0.01  # plant time between two reads of the host's commands (20 ms cost accuracy)
RATE_WINDOW_S = 1.0  # wall time over which the achieved real-time factor is measured


@dataclass(frozen=True)
class SimRunConfig:
    """How sim_plant runs the rig: tick, speed, /clock rate, backlog hold, where the board links go."""

    tick_period_s: float = 0.01  # commands act within 10 ms; 20 ms cost accuracy (docs/performance.md)
    real_time_factor: float = 1.0
    publish_clock: bool = True
    clock_rate_hz: float = 50.0  # 100 Hz cost 7-10 % more CPU, no accuracy (docs/performance.md)
    max_backlog_lines: int = 50  # 0.5 s of the pressure board, 0.2 s of an LVDT at 250 Hz
    device_dir: str = ""

    def __post_init__(self) -> None:
        for name in ("tick_period_s", "real_time_factor", "clock_rate_hz", "max_backlog_lines"):
            check_positive(name, getattr(self, name))

    @property
    def max_chunk_s(self) -> float:
        """The most plant time one tick may advance (catching up after a stall, bounded) [s]."""
        return max(0.05, 20.0 * self.tick_period_s) * self.real_time_factor


RUN_PARAMETERS = ParameterTable(
    [
        ParameterSpec("tick_period_s", "wall time between plant ticks [s]", 0.001, 0.1, read_only=True),
        ParameterSpec("real_time_factor", "plant seconds per wall second", 0.01, 1000.0),
        ParameterSpec("publish_clock", "publish plant time on /clock"),
        ParameterSpec("clock_rate_hz", "/clock messages per plant second", 1.0, 1000.0),
        ParameterSpec(
            "max_backlog_lines",
            "hold the plant while a connected host leaves more frames than this unread on a board",
            10,
            10000,
        ),
        ParameterSpec(
            "device_dir", "folder for the stable board links <device_dir>/<board> ('' = none)", read_only=True
        ),
    ]
)


@dataclass(frozen=True)
class Step:
    """One sub-chunk: the ground truth it produced, the plant time after it, whether the plant moved
    (``advanced``) and whether a /clock is due (``clock``: it ends in a later period of 1 / clock_rate_hz
    than the last /clock)."""

    t_s: float
    truth: list[GroundTruth]
    advanced: bool
    clock: bool


@dataclass(frozen=True)
class SimStatus:
    """What /diagnostics says about the sim, once per RATE_WINDOW_S of wall time."""

    level: Level
    message: str
    values: dict[str, DiagnosticValue]


class SimStepper:
    """Advances a :class:`SimRig` against wall time; see the module docstring."""

    def __init__(self, rig: SimRig, config: SimRunConfig) -> None:
        self.rig = rig
        self.config = config
        self.pacer = Pacer(config.real_time_factor, max_chunk_s=config.max_chunk_s)
        self.achieved_rtf = 0.0
        self._rate_window: tuple[float, float] | None = None  # (wall s, plant s) at the window's start
        self._last_clock_s: float | None = None  # plant time of the last /clock [s]

    def configure(self, config: SimRunConfig) -> None:
        """Apply changed run settings (a new real-time factor restarts the pacing reference)."""
        if config.real_time_factor != self.config.real_time_factor:
            self.pacer.set_real_time_factor(config.real_time_factor)
        self.pacer.max_chunk_s = config.max_chunk_s
        self.config = config

    def advance(self, wall_s: float) -> Iterator[Step]:
        """Advance the rig to where wall time ``wall_s`` says, one sub-chunk per yielded Step."""
        rig = self.rig
        hold = rig.host_backlog_lines() > self.config.max_backlog_lines
        if hold:
            rig.service()
        dt = self.pacer.chunk(wall_s, rig.t_s, hold)
        clock_period_s = 1.0 / self.config.clock_rate_hz
        sub = max(min(clock_period_s, MAX_SUB_CHUNK_S), dt / MAX_SUB_CHUNKS_PER_TICK, PLANT_QUANTUM_S)
        target = rig.t_s + dt
        while target - rig.t_s >= 0.5 * PLANT_QUANTUM_S:
            before = rig.t_s
            truth = rig.step(min(sub, target - before))
            advanced = rig.t_s != before
            clock = advanced and in_later_period(rig.t_s, self._last_clock_s, clock_period_s)
            if clock:
                self._last_clock_s = rig.t_s
            yield Step(rig.t_s, truth, advanced, clock)
            if not advanced:
                return

    def status(self, wall_s: float) -> SimStatus | None:
        """The status over the last RATE_WINDOW_S of wall time, or None while that window is still open."""
        rig = self.rig
        if self._rate_window is None:
            self._rate_window = (wall_s, rig.t_s)
        wall0, plant0 = self._rate_window
        if wall_s - wall0 < RATE_WINDOW_S:
            return None
        self.achieved_rtf = (rig.t_s - plant0) / (wall_s - wall0)
        self._rate_window = (wall_s, rig.t_s)
        faults = {k: v for k, v in vars(rig.faults).items() if v}
        level, message = Level.OK, "running"
        if self.pacer.held:
            level, message = Level.WARN, "held: a connected host is not reading its board"
        elif faults:
            level, message = Level.WARN, f"faults injected: {faults}"
        elif self.achieved_rtf < 0.8 * self.config.real_time_factor:
            level, message = Level.WARN, f"slower than real_time_factor ({self.achieved_rtf:.3g}x)"
        values: dict[str, DiagnosticValue] = {
            "plant_time_s": rig.t_s,
            "achieved_real_time_factor": self.achieved_rtf,
            "backlog_lines": rig.host_backlog_lines(),
            "rebases": self.pacer.rebases,
            "operating_pressure_pa": rig.operating_pressure_pa(),
            "integrator_steps": rig.plant.steps,
            "integrator_lsoda_fallbacks": rig.plant.lsoda_fallbacks,
            **{f"samples_{k}": v for k, v in rig.samples_emitted.items()},
        }
        return SimStatus(level, message, values)
