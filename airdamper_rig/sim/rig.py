"""The simulated rig: plant ODE + sensor models + the four boards, no rclpy.

The boards are emulated (devices/emulators.py) or the real firmware in lockstep harnesses
(sim/firmware_boards.py); the rig uses only what sim/boards.py says every board has. Each ``step(dt_s)``
reads the host commands (``service``), integrates the plant over the chunk with its states at every board's
sample instants (plant time, at each board's current ``sample_rate_hz``; a rate change, by a host ``RATE``
or a board restart, applies from the chunk's start on), applies the sensor models and emits the frames, and
returns ground-truth samples at ``ground_truth_rate_hz``. Inputs are constant over a chunk, or, with boards
in lockstep, over each of their periods: the plant stops at every multiple of a period, the board runs to
it (``exchange``), and what it then drives holds for the next piece.
The pressure board reports the tank-1 port pressure (Pa abs, with its ripple); the operating pressure of
the theory is the static mean of both tanks (ground truth ``operating_pressure``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from airdamper_rig.devices.emulators import (
    BoardEmulator,
    CamMotorBoard,
    DeviceClock,
    LvdtBoard,
    PressureBoard,
)
from airdamper_rig.devices.protocol import DEVICE_TIME_MODULUS_US
from airdamper_rig.model.damper import damper_properties
from airdamper_rig.model.geometry import (
    ATMOSPHERIC_PRESSURE_PA,
    GEOMETRY_PARAMETERS,
    RigGeometry,
    check_non_negative,
    check_positive,
)
from airdamper_rig.model.plant import (
    ANGLE,
    OMEGA,
    PC1,
    PC2,
    PLANT_PARAMETERS,
    PT1,
    PT2,
    TT1,
    TT2,
    V1,
    X1,
    Plant,
    PlantConfig,
    PlantInputs,
    Y,
)
from airdamper_rig.model.sensors import (
    LVDT_SENSOR_PARAMETERS,
    PRESSURE_FAILURES,
    PRESSURE_SENSOR_PARAMETERS,
    LvdtSensor,
    LvdtSensorConfig,
    PressureSensorConfig,
    PressureTransducer,
)
from airdamper_rig.parameters import ParameterSpec, ParameterTable, replace_paths
from airdamper_rig.sim.boards import (
    CamSimBoard,
    CountedBoard,
    LockstepBoard,
    LvdtSimBoard,
    PressureSimBoard,
    SimBoard,
    SupplyBoard,
)
from airdamper_rig.sim.schedule import Schedule

PLANT_QUANTUM_S = 1e-3  # chunk boundaries (where inputs may change) fall on multiples of this
BOARD_NAMES = ("cam_motor", "lvdt_base", "lvdt_sprung", "pressure")
LVDT_DROPOUTS = ("", "base", "sprung", "both")
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulated rig needs besides its boards (SI units)."""

    plant: PlantConfig = field(default_factory=PlantConfig)
    initial_pressure_pa: float = 2.0e5
    seed: int = 0
    lvdt_base: LvdtSensorConfig = field(default_factory=LvdtSensorConfig)
    lvdt_sprung: LvdtSensorConfig = field(default_factory=LvdtSensorConfig)
    pressure: PressureSensorConfig = field(default_factory=PressureSensorConfig)
    lvdt_clock_drift_ppm: float = 30.0  # each LVDT board draws its drift uniformly in +/- this
    lvdt_sample_rate_hz: float = 500.0
    cam_sample_rate_hz: float = 100.0
    pressure_sample_rate_hz: float = 100.0
    ground_truth_rate_hz: float = 100.0
    garbage_probability: float = 0.05
    anonymous_ports: bool = False  # links ttyUSB0..3 in an order shuffled by the seed (USB enumeration)
    named_boards: bool = True  # each board's IDN names its place (an EEPROM name); else it names its kind
    # plant time between two writes of an LVDT or cam board's frames; the pressure board, in the valve loop,
    # writes every step (docs/sim_plant.md, "Board writes")
    stream_write_period_s: float = 0.02

    def __post_init__(self) -> None:
        check_positive("initial_pressure_pa", self.initial_pressure_pa)
        check_non_negative("lvdt_clock_drift_ppm", self.lvdt_clock_drift_ppm)
        for name in ("lvdt_sample_rate_hz", "cam_sample_rate_hz", "pressure_sample_rate_hz"):
            check_positive(name, getattr(self, name))
        check_positive("ground_truth_rate_hz", self.ground_truth_rate_hz)
        if not 0.0 < self.garbage_probability <= 1.0:
            raise ValueError(f"garbage_probability must be in (0, 1], got {self.garbage_probability!r}")
        check_non_negative("stream_write_period_s", self.stream_write_period_s)


def in_later_period(t_s: float, last_s: float | None, period_s: float) -> bool:
    """Whether plant time ``t_s`` [s] lies in a later period of ``period_s`` [s] than ``last_s`` did (no
    ``last_s``: yes; a period of 0: always). Plant times are multiples of PLANT_QUANTUM_S, in floating
    point."""
    if last_s is None or period_s <= 0.0:
        return True
    half_quantum = 0.5 * PLANT_QUANTUM_S
    return math.floor((t_s + half_quantum) / period_s) > math.floor((last_s + half_quantum) / period_s)


PER_LVDT_SENSOR = ("offset_m", "gain")  # each LVDT's own; the other sensor parameters are shared


def _lvdt_own(board: str) -> ParameterTable:
    return LVDT_SENSOR_PARAMETERS.select(*PER_LVDT_SENSOR).nested(board).mapped(name=lambda n: f"{board}_{n}")


TRUE_GEOMETRY_PARAMETERS = ParameterTable(
    dataclasses.replace(
        spec, description=f"{spec.description}, of the simulated (true) rig; default: the /** value"
    )
    for spec in GEOMETRY_PARAMETERS.mapped(name=lambda n: f"plant.{n}").nested("plant.geometry").values()
)
"""sim_plant's ``plant.<name>``: the geometry the physics integrates. Every other node, and sim_plant's own
``/**`` parameters, keep the nominal geometry; ``sim_config_for(nominal)`` makes it the default."""

SIM_PARAMETERS = (
    TRUE_GEOMETRY_PARAMETERS
    + PLANT_PARAMETERS.nested("plant")
    + ParameterTable(
        [
            ParameterSpec(
                "plant.damper_attached",
                "the damper's rod is hooked to the sprung mass (false: the rig without the damper, the "
                "paper's case (i); the air system stays, its piston does not move)",
                read_only=True,
                fields=("plant.damper_attached",),
            )
        ]
    )
    + ParameterTable(
        ParameterSpec(name, description, minimum, maximum, read_only=True)
        for name, description, minimum, maximum in (
            ("initial_pressure_pa", "initial air pressure [Pa abs]", 1e4, 1e6),
            ("seed", "seed of all sensor noise and clock drifts", 0, 2**31 - 1),
            ("lvdt_clock_drift_ppm", "max |drift| of each LVDT board clock [ppm]", 0.0, 1000.0),
            ("lvdt_sample_rate_hz", "LVDT boards' boot sample rate [Hz]", 1.0, 2000.0),
            ("cam_sample_rate_hz", "cam board boot sample rate [Hz]", 1.0, 2000.0),
            ("pressure_sample_rate_hz", "pressure board boot rate [Hz]", 1.0, 2000.0),
            ("ground_truth_rate_hz", "/sim/ground_truth per plant second", 1.0, 2000.0),
            ("garbage_probability", "garbage fault: chance per frame", 0.001, 1.0),
            (
                "anonymous_ports",
                "board links in device_dir named ttyUSB0..3 in an order the seed shuffles, as USB "
                "enumeration presents them (false: named after the boards)",
                None,
                None,
            ),
            (
                "named_boards",
                "each board's IDN carries its place as its name (an EEPROM name: lvdt_base ...); false: its "
                "kind, as a board without one",
                None,
                None,
            ),
            (
                "stream_write_period_s",
                "plant time between writes of the LVDT and cam boards' frames [s] (0: every step)",
                0.0,
                0.1,
            ),
        )
    )
    + LVDT_SENSOR_PARAMETERS.without(*PER_LVDT_SENSOR).mapped(
        name=lambda n: f"lvdt_{n}", fields=lambda path: (f"lvdt_base.{path}", f"lvdt_sprung.{path}")
    )
    + _lvdt_own("lvdt_base")
    + _lvdt_own("lvdt_sprung")
    + PRESSURE_SENSOR_PARAMETERS.mapped(
        name=lambda n: f"pressure_{n}", fields=lambda path: (f"pressure.{path}",)
    )
)
"""sim_plant's parameters of SimConfig: the true geometry, the plant, the sensors and the boards."""


def sim_config_for(nominal: RigGeometry) -> SimConfig:
    """SimConfig() whose plant geometry, the default of every ``plant.<name>``, is the shared nominal one."""
    return replace_paths(SimConfig(), {"plant.geometry": nominal})


@dataclass(frozen=True)
class Faults:
    """Injected faults (all off by default); settable at run time."""

    lvdt_dropout: str = ""  # LVDT_DROPOUTS: the sensor signal is lost, its board sends nothing
    valve_stuck: bool = False  # the valve freezes at its current opening, whatever the host commands
    pressure_sensor: str = ""  # PRESSURE_FAILURES: reads 0, freezes, or the board goes silent
    serial_garbage: str = ""  # comma-separated board names (or "all"): random bytes on those lines
    motor_stall: bool = False  # the cam jams: speed falls to 0 within ~20 ms whatever the command
    brownout: str = ""  # comma-separated board names (or "all"): supply below the brown-out level (firmware)

    def __post_init__(self) -> None:
        if self.lvdt_dropout not in LVDT_DROPOUTS:
            raise ValueError(f"lvdt_dropout must be one of {LVDT_DROPOUTS}, got {self.lvdt_dropout!r}")
        if self.pressure_sensor not in PRESSURE_FAILURES:
            raise ValueError(
                f"pressure_sensor must be one of {PRESSURE_FAILURES}, got {self.pressure_sensor!r}"
            )
        board_set("serial_garbage", self.serial_garbage)
        board_set("brownout", self.brownout)

    def lvdt_silent(self, board: str) -> bool:
        return self.lvdt_dropout == "both" or board == f"lvdt_{self.lvdt_dropout}"


FAULT_PARAMETERS = ParameterTable(
    [
        ParameterSpec("lvdt_dropout", f"LVDT signal lost: {' | '.join(repr(v) for v in LVDT_DROPOUTS)}"),
        ParameterSpec("valve_stuck", "valve frozen at its current opening"),
        ParameterSpec(
            "pressure_sensor", f"pressure sensor failure: {' | '.join(repr(v) for v in PRESSURE_FAILURES)}"
        ),
        ParameterSpec("serial_garbage", f"random bytes on boards: 'all' or comma list of {BOARD_NAMES}"),
        ParameterSpec("motor_stall", "cam motor jammed (speed falls to 0)"),
        ParameterSpec(
            "brownout",
            "supply below the brown-out level (firmware boards: held in reset): 'all' or comma list of "
            f"{BOARD_NAMES}",
        ),
    ]
).mapped(name=lambda n: f"fault_{n}")
"""sim_plant's fault parameters (``fault_<field of Faults>``), settable at run time."""


@dataclass(frozen=True)
class Fixtures:
    """Calibration fixtures, what a lab does by hand (all off by default; settable at run time). A clamped
    LVDT's core is held at a true position [m] (a gauge block; moving the sprung mass by hand is the same
    for its LVDT); a transducer on its reference sees that pressure [Pa abs] instead of the tank's (a
    pressure calibrator). The sensor errors (gain, offset, noise) still apply: they are what is calibrated."""

    lvdt_base_clamped: bool = False
    lvdt_base_m: float = 0.0
    lvdt_sprung_clamped: bool = False
    lvdt_sprung_m: float = 0.0
    pressure_reference: bool = False
    pressure_reference_pa: float = ATMOSPHERIC_PRESSURE_PA

    def __post_init__(self) -> None:
        for name in ("lvdt_base_m", "lvdt_sprung_m"):
            if not abs(getattr(self, name)) <= 0.1:
                raise ValueError(f"{name} must be within +/-0.1 m, got {getattr(self, name)!r}")
        check_non_negative("pressure_reference_pa", self.pressure_reference_pa)

    def clamp_m(self, board: str) -> float | None:
        """The position [m] an LVDT board's core is held at, None when it follows the plant."""
        return getattr(self, f"{board}_m") if getattr(self, f"{board}_clamped") else None


FIXTURE_PARAMETERS = ParameterTable(
    [
        ParameterSpec("lvdt_base_clamped", "the base LVDT's core is held at fixture_lvdt_base_m"),
        ParameterSpec("lvdt_base_m", "true position of the clamped base LVDT core [m]", -0.1, 0.1),
        ParameterSpec("lvdt_sprung_clamped", "the sprung-mass LVDT's core is held at fixture_lvdt_sprung_m"),
        ParameterSpec("lvdt_sprung_m", "true position of the clamped sprung-mass LVDT core [m]", -0.1, 0.1),
        ParameterSpec("pressure_reference", "the transducer sees fixture_pressure_reference_pa, not tank 1"),
        ParameterSpec("pressure_reference_pa", "the reference pressure [Pa abs]", 0.0, 2e6),
    ]
).mapped(name=lambda n: f"fixture_{n}")
"""sim_plant's calibration fixtures (``fixture_<field of Fixtures>``), settable at run time: the sim's
gauge blocks and pressure calibrator (`airdamper calibrate --sim` sets them; docs/commissioning.md)."""


def board_links(config: SimConfig) -> dict[str, str]:
    """Board -> the name of its link in device_dir: the board's own name, or with ``anonymous_ports``
    ttyUSB0..3 in an order shuffled by the seed."""
    if not config.anonymous_ports:
        return {name: name for name in BOARD_NAMES}
    order = np.random.default_rng([config.seed, 4]).permutation(len(BOARD_NAMES))
    return {name: f"ttyUSB{int(i)}" for name, i in zip(BOARD_NAMES, order, strict=True)}


def board_set(fault: str, spec: str) -> frozenset[str]:
    """Parse a per-board fault spec ('', 'all' or comma-separated board names); raise naming a bad name."""
    names = {n.strip() for n in spec.split(",") if n.strip()}
    if names == {"all"}:
        return frozenset(BOARD_NAMES)
    unknown = sorted(names - set(BOARD_NAMES))
    if unknown:
        raise ValueError(f"{fault}: unknown board(s) {unknown}; use 'all' or any of {BOARD_NAMES}")
    return frozenset(names)


@dataclass(frozen=True)
class GroundTruth:
    """True plant values at one instant; ``positions``, ``velocities`` in GROUND_TRUTH_NAMES order."""

    t_s: float
    positions: tuple[float, ...]
    velocities: tuple[float, ...]


def open_boards(config: SimConfig, device_dir: Path | None = None) -> dict[str, SimBoard]:
    """Create the four boards (links in ``device_dir`` when given: ``board_links``); LVDT clocks drift per
    seed; without ``named_boards`` each board's IDN name is its kind."""
    rng = np.random.default_rng([config.seed, 1])
    drift = config.lvdt_clock_drift_ppm
    links = board_links(config)

    def link(name: str) -> Path | None:
        return None if device_dir is None else Path(device_dir) / links[name]

    def named(name: str, kind: str) -> str:
        return name if config.named_boards else kind

    def lvdt_clock() -> DeviceClock:
        return DeviceClock(
            offset_s=float(rng.uniform(0.0, 10.0)), drift_ppm=float(rng.uniform(-drift, drift))
        )

    boards: dict[str, SimBoard] = {}
    try:
        boards["cam_motor"] = CamMotorBoard(
            "cam_motor", link_path=link("cam_motor"), sample_rate_hz=config.cam_sample_rate_hz
        )
        for name in ("lvdt_base", "lvdt_sprung"):
            boards[name] = LvdtBoard(
                named(name, "lvdt"),
                clock=lvdt_clock(),
                link_path=link(name),
                sample_rate_hz=config.lvdt_sample_rate_hz,
            )
        boards["pressure"] = PressureBoard(
            "pressure", link_path=link("pressure"), sample_rate_hz=config.pressure_sample_rate_hz
        )
    except Exception:
        for board in boards.values():
            board.close()
        raise
    return boards


class SimRig:
    """Plant + sensors + boards, advanced chunk by chunk in plant time."""

    def __init__(self, config: SimConfig, boards: Mapping[str, SimBoard]) -> None:
        missing = sorted(set(BOARD_NAMES) - set(boards))
        if missing:
            raise ValueError(f"SimRig needs boards {BOARD_NAMES}; missing {missing}")
        self.config = config
        self.boards: dict[str, SimBoard] = dict(boards)
        self.cam = cast(CamSimBoard, self.boards["cam_motor"])
        self.valve = cast(PressureSimBoard, self.boards["pressure"])
        self.lvdts = {name: cast(LvdtSimBoard, self.boards[name]) for name in ("lvdt_base", "lvdt_sprung")}
        self._lockstep = {
            name: board for name, board in self.boards.items() if isinstance(board, LockstepBoard)
        }
        self._lockstep_quanta = {
            name: max(1, round(board.lockstep_period_s / PLANT_QUANTUM_S))
            for name, board in self._lockstep.items()
        }
        for board in self.boards.values():
            board.buffer_output = True  # frames are written at once, before their /clock (step)
        self._write_periods = {
            name: 0.0 if name == "pressure" else config.stream_write_period_s for name in BOARD_NAMES
        }
        self._last_write_s: dict[str, float | None] = dict.fromkeys(BOARD_NAMES)
        self.plant = Plant(config.plant, config.initial_pressure_pa)
        rng = np.random.default_rng([config.seed, 2])
        streams = rng.spawn(3)
        self._lvdt = {
            "lvdt_base": LvdtSensor(config.lvdt_base, streams[0]),
            "lvdt_sprung": LvdtSensor(config.lvdt_sprung, streams[1]),
        }
        self._pressure = PressureTransducer(config.pressure, streams[2])
        self._schedules = {name: Schedule(self.boards[name].sample_rate_hz) for name in BOARD_NAMES}
        self._truth_schedule = Schedule(config.ground_truth_rate_hz)
        self._quanta = 0
        self.faults = Faults()
        self.fixtures = Fixtures()
        self.valve_opening = 0.0
        self.samples_emitted = dict.fromkeys(BOARD_NAMES, 0)
        self.ground_truth_wanted = True  # False: step() returns no GroundTruth (nobody would read it)

    @property
    def t_s(self) -> float:
        """Plant time of the loop [s] (a multiple of PLANT_QUANTUM_S)."""
        return self._quanta * PLANT_QUANTUM_S

    @property
    def state(self) -> np.ndarray:
        """Plant state at ``t_s`` (a copy)."""
        return self.plant.state.copy()

    def operating_pressure_pa(self) -> float:
        return float(self.plant.operating_pressure_pa(self.state))

    def set_faults(self, faults: Faults) -> None:
        """Apply a new fault set (board-level garbage and supply on the boards). ValueError: a brown-out of a
        board without a brown-out detector (an emulated one)."""
        old_supply, new_supply = (
            board_set("brownout", self.faults.brownout),
            board_set("brownout", faults.brownout),
        )
        emulated = sorted(n for n in new_supply if not isinstance(self.boards[n], SupplyBoard))
        if emulated:
            raise ValueError(
                f"brownout: only firmware boards have a brown-out detector; emulated: {emulated}"
            )
        old = board_set("serial_garbage", self.faults.serial_garbage)
        new = board_set("serial_garbage", faults.serial_garbage)
        for name in old - new:
            self.boards[name].clear_faults()
        for name in new - old:
            self.boards[name].inject_fault("garbage", probability=self.config.garbage_probability)
        for name in old_supply ^ new_supply:
            cast(SupplyBoard, self.boards[name]).set_supply_low(name in new_supply)
        self._pressure.set_failure(faults.pressure_sensor)
        self.faults = faults

    def set_fixtures(self, fixtures: Fixtures) -> None:
        self.fixtures = fixtures

    def update_faults(self, **changes: Any) -> None:
        self.set_faults(replace(self.faults, **changes))

    def host_backlog_lines(self) -> int:
        """Largest backlog of frames queued for a connected host that is not reading."""
        return max((b.backlog_lines for b in self.boards.values() if b.host_connected), default=0)

    def service(self) -> None:
        """Answer the hosts' commands and write every board's queued frames (while the plant is held)."""
        for board in self.boards.values():
            board.refresh()
            board.service()
            board.flush()

    def inputs(self) -> PlantInputs:
        """Plant inputs from what the boards drive (and the faults)."""
        if not self.faults.valve_stuck:
            self.valve_opening = max(-1.0, min(1.0, float(self.valve.valve_command)))
        return PlantInputs(
            cam_speed_command_rad_s=TWO_PI * float(self.cam.commanded_speed_hz),
            valve_command=self.valve_opening,
            motor_stalled=self.faults.motor_stall,
            bridge_duty=self.cam.bridge_duty,
        )

    def board_counters(self) -> list[tuple[str, int]]:
        """(port, counter [us] wrapped as the protocol carries it) of every board at plant time now whose
        counter the simulation knows (the emulators; the firmware images from their harness's Timer1 origin):
        exact pairs of device and plant time, so that stamping does not depend on a node reading each chunk
        before its /clock (DeferredClockMapper.add_reference)."""
        pairs = []
        for board in self.boards.values():
            if not board.port:
                continue
            if isinstance(board, BoardEmulator):
                pairs.append((board.port, board.clock.counter_us(self.t_s) % DEVICE_TIME_MODULUS_US))
            elif isinstance(board, CountedBoard) and (counter := board.counter_us(self.t_s)) is not None:
                pairs.append((board.port, counter))
        return pairs

    def step(self, dt_s: float) -> list[GroundTruth]:
        """Read commands, advance ``dt_s`` of plant time (rounded to the quantum), emit every sample due,
        and write the frames of each board whose write is due (``stream_write_period_s``)."""
        for board in self.boards.values():
            board.service()  # commands and replies; the frames wait for their board's write
        if not 0.0 <= dt_s < math.inf:
            check_non_negative("dt_s", dt_s)  # raises, naming the bad value
        quanta = self._quanta + round(dt_s / PLANT_QUANTUM_S)
        if quanta == self._quanta:
            self.inputs()  # (what the boards drive is read once per step, moving or not)
            return []
        t_now, t_end = self.t_s, quanta * PLANT_QUANTUM_S
        for name, schedule in self._schedules.items():
            schedule.set_rate(self.boards[name].sample_rate_hz, t_now)
        due = [schedule.take(t_end) for schedule in (*self._schedules.values(), self._truth_schedule)]
        rows = self._advance(quanta, due)
        self._quanta = quanta
        start = 0
        for name, board_times in zip(self._schedules, due, strict=False):
            if board_times.size and name not in self._lockstep:  # lockstep boards had theirs per piece
                self._emit(name, board_times, rows[start : start + board_times.size])
            start += board_times.size
        self._write_due_frames(t_end)
        if not self.ground_truth_wanted:
            return []
        truth_times, truth_rows = due[-1], rows[start:]
        return [self._ground_truth(t, row) for t, row in zip(truth_times.tolist(), truth_rows, strict=True)]

    def _piece_ends(self, quanta: int) -> list[int]:
        """Where the plant stops in this step [quanta]: every multiple of a lockstep board's period, and the
        step's end."""
        ends = {quanta}
        for period in self._lockstep_quanta.values():
            ends.update(range((self._quanta // period + 1) * period, quanta, period))
        return sorted(ends)

    def _advance(self, quanta: int, due: list[np.ndarray]) -> np.ndarray:
        """Integrate to ``quanta`` piece by piece with the inputs the boards drive; the states at the ``due``
        instants (concatenated, in ``due``'s order). Each lockstep board gets its samples of a piece and then
        runs to the piece's end."""
        times = np.concatenate(due)
        order = np.argsort(times, kind="stable")
        sorted_times = times[order]
        position = np.empty(times.size, dtype=int)
        position[order] = np.arange(times.size)  # where each instant sits in the sorted order
        sorted_rows = np.empty((times.size, self.plant.state.size))
        offsets = np.cumsum([0, *(d.size for d in due)])
        names = list(self._schedules)
        emitted = dict.fromkeys(self._lockstep, 0)
        done = 0
        for end in self._piece_ends(quanta):
            t_end = end * PLANT_QUANTUM_S
            stop = times.size if end == quanta else int(np.searchsorted(sorted_times, t_end, side="right"))
            sorted_rows[done:stop] = self.plant.advance(t_end, self.inputs(), sorted_times[done:stop])
            done = stop
            for name, board in self._lockstep.items():
                i = names.index(name)
                mine = position[offsets[i] : offsets[i + 1]]
                upto = int(np.searchsorted(mine, stop))  # this board's samples the plant has reached
                if upto > emitted[name]:
                    got = mine[emitted[name] : upto]
                    self._emit(name, sorted_times[got], sorted_rows[got])
                    emitted[name] = upto
                if end % self._lockstep_quanta[name] == 0 or end == quanta:
                    board.exchange(t_end, self.plant.state)
        rows = np.empty_like(sorted_rows)
        rows[order] = sorted_rows
        return rows

    def _write_due_frames(self, t_s: float) -> None:
        """One write per board whose step ``t_s`` [s] ends in a later period of its write period (pressure:
        every step) than its last write: fewer, larger reads for the hosts, as from a USB-serial adapter's
        latency timer. On the /clock grid (50 Hz, 20 ms: the same sub-chunks), so each write still comes just
        before a /clock and the nodes' tick-clock bounds stay tight."""
        for name, board in self.boards.items():
            if in_later_period(t_s, self._last_write_s[name], self._write_periods[name]):
                board.flush()
                self._last_write_s[name] = t_s

    def _emit(self, name: str, times: np.ndarray, states: np.ndarray) -> None:
        emitted = 0
        if name == "cam_motor":
            for t, angle, omega in zip(
                times.tolist(), states[:, ANGLE].tolist(), states[:, OMEGA].tolist(), strict=True
            ):
                self.cam.emit(t, angle % TWO_PI, omega)
                emitted += 1
        elif name == "pressure":
            pressures = states[:, PT1].tolist()
            if self.fixtures.pressure_reference:
                pressures = [self.fixtures.pressure_reference_pa] * len(pressures)
            for t, p in zip(times.tolist(), pressures, strict=True):
                reading = self._pressure.measure(p)
                self.valve.emit(t, reading)
                emitted += reading is not None
        else:
            positions = self.plant.base_position_m(states) if name == "lvdt_base" else states[:, X1]
            clamp = self.fixtures.clamp_m(name)
            if clamp is not None:
                positions = np.full(times.shape, clamp)
            sensor, board = self._lvdt[name], self.lvdts[name]
            silent = self.faults.lvdt_silent(name)
            for t, x in zip(times.tolist(), positions.tolist(), strict=True):
                value = sensor.measure(t, x)  # the sensor keeps filtering and drawing noise while silent
                if not silent:
                    board.emit(t, value)
                    emitted += 1
        self.samples_emitted[name] += emitted

    def _ground_truth(self, t_s: float, row: np.ndarray) -> GroundTruth:
        base = float(self.plant.base_position_m(row))
        base_velocity = float(self.plant.base_velocity_m_s(row))
        operating = float(self.plant.operating_pressure_pa(row))
        positions = (
            base,
            row[X1],
            row[ANGLE] % TWO_PI,
            row[PC1],
            row[PC2],
            row[PT1],
            row[PT2],
            operating,
            row[TT1],
            row[TT2],
            self.valve_opening,
            row[Y],
            *self._true_rig(operating),
        )
        velocities = (base_velocity, row[V1], row[OMEGA], *([0.0] * (len(positions) - 3)))
        return GroundTruth(t_s, tuple(float(v) for v in positions), tuple(float(v) for v in velocities))

    def _true_rig(self, pressure_pa: float) -> tuple[float, float, float, float]:
        """(f1 [Hz], zeta1, k, zeta_a) of the plant's (true) geometry at an operating pressure."""
        geometry = self.config.plant.geometry
        props = damper_properties(geometry, max(pressure_pa, 1.0))
        return (
            geometry.natural_frequency_hz,
            geometry.system_damping_ratio,
            float(props.k),
            float(props.zeta_a),
        )

    def close(self) -> None:
        for board in self.boards.values():
            board.close()
