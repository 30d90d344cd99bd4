"""Firmware boards in the simulated rig: the real images under simavr, in lockstep with the plant.

``sim_plant`` with ``firmware_boards: all`` (or a list) swaps the emulators for the board firmware in lockstep
harnesses (firmware/sim/). To the rig each is a board like any (sim/boards.py); the harness's AVR time is
plant time times the board's crystal error (``clock_ppm``), and the host drivers map its device time like
any board's. As for the emulators, the sim plant publishes exact (counter, plant time) pairs of each image
(``counter_us``: from the AVR cycle its Timer1 started at, reported with every run), so a node's clock
mapping does not have to converge from the arrival times (at its 1000 ppm slope limit that took the first
6-10 s of every firmware graph, its stamps running 1e-3 slow meanwhile: the sweep's first points then
reported their frequency 1e-3 low).

- **LVDT** (:class:`FirmwareLvdtBoard`): the rig samples it on a grid (``LVDT_GRID_HZ``) with the LVDT sensor
  model; the board turns each position into the conditioner's voltage and, at the next ``service``, sends
  the points to the harness (``PTS``) and advances the AVR to one grid step short of the last (``RUN``),
  overlapping the plant's next chunk. The firmware samples ADC0 when its own timer says.
- **Cam motor** (:class:`FirmwareCamBoard`): in lockstep every ``CAM_LOCKSTEP_S`` of plant time. The plant's
  DC motor turns the shaft; the board sends the shaft's path (``SHAFT`` points: angle, unwrapped, and speed)
  and the harness puts the encoder's edges on it at their exact cycles; after the run the PWM duty and
  direction drive the plant's H-bridge for the next period.
- **Pressure** (:class:`FirmwarePressureBoard`): in lockstep every ``PRESSURE_LOCKSTEP_S``. The transducer's
  reading (the rig's transducer model: noise, offset, failures) becomes its 0.5-4.5 V output on ADC0
  (``PRESSURE_GRID_HZ`` points); after the run the fill and vent PWM duties are the plant's valve opening. A
  silent transducer is a cut TX line (``MUTE``).

A firmware board's ``set_supply_low`` holds its MCU in reset (brown-out) until the supply is back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from airdamper_rig.devices.firmware import FirmwareBoard, parse_fields
from airdamper_rig.devices.protocol import DEVICE_TIME_MODULUS_US
from airdamper_rig.model.plant import ANGLE, OMEGA
from airdamper_rig.parameters import ParameterSpec, ParameterTable
from airdamper_rig.sim.boards import SimBoard
from airdamper_rig.sim.rig import BOARD_NAMES, SimConfig, board_links, open_boards

LVDT_GRID_HZ = 2000.0  # ADC input points per plant second (linear interpolation error < 5e-5 at 6 Hz)
PRESSURE_GRID_HZ = 1000.0  # transducer points: a 16-conversion burst (1.7 ms) spans two or three
CAM_PATH_HZ = 500.0  # shaft points between the exchanges (cubic Hermite: error far below a count)
CAM_LOCKSTEP_S = 2e-3  # plant time between two cam exchanges: the duty applied is at most this old (the
# image updates it every 2 ms too; 1 ms changed neither the speed error nor the step response)
PRESSURE_LOCKSTEP_S = 0.01  # ... pressure: as the emulator's, which reads the host's command every 10 ms
VOLTS_PER_METER = 100.0  # LVDT conditioner: 5 V over the 50 mm span, 2.5 V at the centre
TRANSDUCER_ZERO_V = 0.5  # pressure transducer: 0.5 V at 0 Pa abs ... (firmware/pressure.c's constants)
TRANSDUCER_SPAN_V = 4.0  # ... 4.5 V at its full scale
FIRMWARE_SIM_BOARDS = BOARD_NAMES
BOARD_GROUPS = {"all": BOARD_NAMES, "lvdt": ("lvdt_base", "lvdt_sprung")}
POINTS_PER_LINE = 200
AVR_CYCLES_PER_DEVICE_US = 16.0  # the firmware's device time: Timer1 at F_CPU / 8 in 0.5 us ticks (16 MHz)
TWO_PI = 2.0 * math.pi


def parse_firmware_boards(spec: str) -> tuple[str, ...]:
    """'' -> (), 'all' -> every board, 'lvdt' -> both LVDTs, or a comma list of board names (in rig order);
    a bad name raises ValueError."""
    names: list[str] = []
    for name in (n.strip() for n in spec.split(",") if n.strip()):
        names += BOARD_GROUPS.get(name, (name,))
    unknown = sorted(set(names) - set(FIRMWARE_SIM_BOARDS))
    if unknown:
        raise ValueError(
            f"firmware_boards: unknown board(s) {unknown}; use '', 'all', 'lvdt' or any of "
            f"{', '.join(FIRMWARE_SIM_BOARDS)}"
        )
    return tuple(n for n in FIRMWARE_SIM_BOARDS if n in names)


@dataclass(frozen=True)
class FirmwareBoardsConfig:
    """Which of the sim plant's boards run as the real firmware (a bad name is refused, naming the others)."""

    firmware_boards: str = ""

    def __post_init__(self) -> None:
        parse_firmware_boards(self.firmware_boards)


FIRMWARE_PARAMETERS = ParameterTable(
    [
        ParameterSpec(
            "firmware_boards",
            "boards run as the real firmware under simavr instead of emulators: '', 'all', 'lvdt' or a "
            f"comma list of {', '.join(FIRMWARE_SIM_BOARDS)} (docs/firmware.md)",
            read_only=True,
        )
    ]
)


def conditioner_volts(position_m: float) -> float:
    """LVDT conditioner output [V] for a core position [m], limited to the ADC's 0..5 V."""
    if not math.isfinite(position_m):
        return 0.0
    return min(5.0, max(0.0, 2.5 + VOLTS_PER_METER * position_m))


def transducer_volts(reading_pa: float, full_scale_pa: float) -> float:
    """Pressure transducer output [V] for its reading [Pa abs]: 0.5 V at 0, 4.5 V at full scale (0..5 V)."""
    if not math.isfinite(reading_pa):
        return 0.0
    return min(5.0, max(0.0, TRANSDUCER_ZERO_V + TRANSDUCER_SPAN_V * reading_pa / full_scale_pa))


def unwrap_angle(angle_rad: float, previous_rad: float, predicted_step_rad: float) -> float:
    """The continuous angle [rad] nearest ``previous_rad + predicted_step_rad`` that equals ``angle_rad``
    modulo 2 pi (the plant wraps its cam angle)."""
    predicted = previous_rad + predicted_step_rad
    return angle_rad + TWO_PI * round((predicted - angle_rad) / TWO_PI)


@dataclass(frozen=True)
class HarnessOptions:
    """How one image's lockstep harness is started: ``link_path`` the host's end of its serial link (None: a
    private one), ``seed`` of its noise, ``clock_ppm`` its crystal's error, ``eeprom_name`` the IDN name
    written to its EEPROM ('' = the board's name; None = none, so the board names its kind)."""

    link_path: str | Path | None = None
    seed: int = 1
    clock_ppm: float = 0.0
    eeprom_name: str | None = ""


class _LockstepHarness:
    """One image in a lockstep harness: its runs (``RUN`` ... ``DONE``), faults and supply."""

    board_kind = ""  # the image (devices/firmware.py FirmwareBoard kind)

    def __init__(self, name: str, options: HarnessOptions = HarnessOptions()) -> None:
        self.name = name
        self.firmware = FirmwareBoard(
            self.board_kind,
            link_path=options.link_path,
            lockstep=True,
            name=name if options.eeprom_name == "" else options.eeprom_name,
            seed=options.seed,
            clock_ppm=options.clock_ppm,
        )
        self.buffer_output = False  # nothing to hold: the harness writes the firmware's UART bytes
        self.backlog_lines = 0
        self.host_connected = False
        self.runs = 0
        self.outputs: dict[str, float] = {}  # the model's report at the end of the last run
        self._running = False
        self._cycles_per_s = self.firmware.timebase()["cycles_per_s"]  # AVR cycles per plant second

    @property
    def port(self) -> str:
        return self.firmware.port

    def service(self) -> None:
        """Nothing between runs: the harness answers the host itself while the AVR runs."""

    def refresh(self) -> None:
        """The host's backlog and presence now, from the harness's ``STATUS``: a held plant runs no ``RUN``,
        whose ``DONE`` would otherwise be the only report (a killed host's unread frames held it for good)."""
        self.finish()
        status = self.firmware.status()
        self.backlog_lines = int(status["backlog_lines"])
        self.host_connected = status["host"] == 1.0

    def flush(self) -> None:
        """Nothing to write: the harness sends the firmware's own UART bytes."""

    def inject_fault(self, fault: str, **options: float) -> None:
        """``garbage`` (random bytes after a line, ``probability`` per line) or ``restart`` (reset)."""
        self.finish()
        if fault == "garbage":
            self.firmware.command(f"GARBAGE {float(options.get('probability', 1.0))!r}")
        elif fault == "restart":
            self.firmware.reset()
        else:
            raise ValueError(f"firmware boards support the faults 'garbage' and 'restart', not {fault!r}")

    def clear_faults(self) -> None:
        self.finish()
        self.firmware.command("GARBAGE 0")

    def set_supply_low(self, low: bool) -> None:
        """Brown-out: the MCU is held in reset (pins inputs) until the supply is back; it then boots."""
        self.finish()
        self.firmware.command("SUPPLY low" if low else "SUPPLY ok")

    def close(self) -> None:
        self.firmware.close()

    def counter_us(self, t_s: float) -> int | None:
        """The image's device-time counter [us, wrapped as the protocol carries it] at plant time ``t_s``:
        exact, from the AVR cycle at which its Timer1 started (the last run's ``t1_cycle``) and the crystal's
        cycles per plant second. None before the first run and while Timer1 does not run (booting, reset)."""
        start_cycle = self.outputs.get("t1_cycle", -1.0)
        if start_cycle < 0:
            return None
        counter = round((t_s * self._cycles_per_s - start_cycle) / AVR_CYCLES_PER_DEVICE_US)
        return counter % DEVICE_TIME_MODULUS_US if counter >= 0 else None

    def start_run(self, t_s: float, lines: list[str] | None = None) -> None:
        """Send ``lines`` (points) and ``RUN t_s`` in one write; the AVR runs while the caller goes on."""
        self.firmware.send_lines([*(lines or []), f"RUN {t_s!r}"])
        self._running = True

    def finish(self) -> None:
        """Wait for the run in flight (the control channel is then free for other commands)."""
        if not self._running:
            return
        reply = self.firmware.read_reply()
        fields = reply.split()
        if len(fields) < 4 or fields[0] != "DONE":
            raise RuntimeError(f"{self.name}: unexpected harness reply {reply!r}")
        self._running = False
        self.runs += 1
        self.backlog_lines = int(fields[2])
        self.host_connected = fields[3] == "1"
        self.outputs = parse_fields(" ".join(["DONE", *fields[4:]]))


def _points_lines(channel: int, points: list[tuple[float, float]]) -> list[str]:
    return [
        f"PTS {channel} " + " ".join(f"{t:.9f} {v:.7f}" for t, v in points[i : i + POINTS_PER_LINE])
        for i in range(0, len(points), POINTS_PER_LINE)
    ]


class FirmwareLvdtBoard(_LockstepHarness):
    """The LVDT firmware in a lockstep harness, its run overlapping the plant's next chunk."""

    board_kind = "lvdt"

    def __init__(
        self, name: str, options: HarnessOptions = HarnessOptions(), *, grid_hz: float = LVDT_GRID_HZ
    ) -> None:
        super().__init__(name, options)
        self.sample_rate_hz = float(grid_hz)  # what the rig schedules: the input grid, not the board's rate
        self.firmware.command("SIG 0 TABLE")
        self._pending: list[tuple[float, float]] = []
        self._last_t: float | None = None

    def refresh(self) -> None:
        """Nothing more: :meth:`service` runs the AVR at every call, held or not, and each run's ``DONE``
        brings the backlog and the host's presence."""

    def emit(self, t_s: float, position_m: float) -> None:
        """The conditioner's output at plant time ``t_s`` (sent to the harness at the next ``service``)."""
        self._pending.append((t_s, conditioner_volts(position_m)))

    def service(self) -> None:
        """Collect the previous run, then start the AVR on the points emitted since (returns at once)."""
        self.finish()
        lines = self._take_points()
        if self._last_t is not None:  # without new points this only refreshes the backlog count
            # one grid step short of the last point: a conversion's sample-and-hold instant (12 us after it
            # starts) then still falls inside the table
            self.start_run(self._last_t - 1.0 / self.sample_rate_hz, lines)

    def _take_points(self) -> list[str]:
        points, self._pending = self._pending, []
        if not points:
            return []
        if self._last_t is not None and points[0][0] - self._last_t > 1.5 / self.sample_rate_hz:
            # the rig stopped emitting (an LVDT dropout fault): the conditioner output is lost meanwhile
            step = 1.0 / self.sample_rate_hz
            points = [(self._last_t + step, 0.0), (points[0][0] - step, 0.0), *points]
        self._last_t = points[-1][0]
        return _points_lines(0, points)


class FirmwareCamBoard(_LockstepHarness):
    """The cam motor firmware in lockstep: the plant's shaft drives its encoder, its PWM the plant's motor."""

    board_kind = "cam_motor"
    lockstep_period_s = CAM_LOCKSTEP_S

    def __init__(self, name: str, options: HarnessOptions = HarnessOptions()) -> None:
        super().__init__(name, options)
        self.sample_rate_hz = CAM_PATH_HZ
        self.commanded_speed_hz = 0.0  # the firmware's speed loop drives the bridge instead
        self._lines: list[str] = []
        self._last: tuple[float, float, float] | None = None  # (t, unwrapped angle, speed) sent last

    @property
    def bridge_duty(self) -> float:
        """The H-bridge's signed duty (-1..1) the image drives at the end of its last run."""
        duty = self.outputs.get("pwm", 0.0)
        return -duty if self.outputs.get("dir", 0.0) else duty

    def emit(self, t_s: float, angle_rad: float, speed_rad_s: float) -> None:
        """A point of the shaft's path (sent with the next exchange)."""
        self._add_point(t_s, angle_rad, speed_rad_s)

    def exchange(self, t_s: float, state: np.ndarray) -> None:
        """The shaft's path up to the plant's state at ``t_s``; the AVR runs to ``t_s``."""
        self._add_point(t_s, float(state[ANGLE]), float(state[OMEGA]))
        lines, self._lines = self._lines, []
        self.start_run(t_s, lines)
        self.finish()

    def _add_point(self, t_s: float, angle_rad: float, speed_rad_s: float) -> None:
        if self._last is None:
            theta = angle_rad
        else:
            t0, theta0, omega0 = self._last
            if t_s <= t0:
                return
            theta = unwrap_angle(angle_rad, theta0, 0.5 * (omega0 + speed_rad_s) * (t_s - t0))
        self._last = (t_s, theta, speed_rad_s)
        self._lines.append(f"SHAFT {t_s!r} {theta!r} {speed_rad_s!r}")


class FirmwarePressureBoard(_LockstepHarness):
    """The pressure firmware in lockstep: the transducer model drives its ADC, its PWM the plant's valve."""

    board_kind = "pressure"
    lockstep_period_s = PRESSURE_LOCKSTEP_S

    def __init__(
        self, name: str, options: HarnessOptions = HarnessOptions(), *, full_scale_pa: float
    ) -> None:
        super().__init__(name, options)
        self.sample_rate_hz = PRESSURE_GRID_HZ
        self.full_scale_pa = full_scale_pa
        self.firmware.command("SIG 0 TABLE")
        self._pending: list[tuple[float, float]] = []
        self._volts = TRANSDUCER_ZERO_V
        self._muted = False
        self._last_t: float | None = None

    @property
    def valve_command(self) -> float:
        """The valve opening the image's PWM gives (fill duty - vent duty; it never opens both)."""
        return self.outputs.get("fill", 0.0) - self.outputs.get("vent", 0.0)

    def emit(self, t_s: float, reading_pa: float | None) -> None:
        """The transducer's output at ``t_s``; a silent transducer (None) is a cut TX line."""
        if (reading_pa is None) != self._muted:
            self._muted = reading_pa is None
            self.firmware.command(f"MUTE {int(self._muted)}")
        if reading_pa is not None:
            self._volts = transducer_volts(reading_pa, self.full_scale_pa)
        self._pending.append((t_s, self._volts))

    def exchange(self, t_s: float, state: np.ndarray) -> None:
        """Send the transducer points and run the AVR to one grid step short of the last one (<= ``t_s``)."""
        points, self._pending = self._pending, []
        if points:
            self._last_t = points[-1][0]
        if self._last_t is None:
            return
        self.start_run(self._last_t - 1.0 / self.sample_rate_hz, _points_lines(0, points))
        self.finish()


def _firmware_board(name: str, config: SimConfig, options: HarnessOptions) -> SimBoard:
    """The rig board ``name`` as its image in a lockstep harness."""
    if name == "cam_motor":
        return FirmwareCamBoard(name, options)
    if name == "pressure":
        return FirmwarePressureBoard(name, options, full_scale_pa=config.pressure.full_scale_pa)
    return FirmwareLvdtBoard(name, options)


def open_sim_boards(
    config: SimConfig, device_dir: Path | None, firmware_boards: str = ""
) -> dict[str, SimBoard]:
    """The rig's four boards (sim/rig.py ``open_boards``) with ``firmware_boards`` run as firmware; each
    firmware board's crystal is off by a drift drawn in +/- ``config.lvdt_clock_drift_ppm`` (per seed)."""
    names = parse_firmware_boards(firmware_boards)
    boards = open_boards(config, device_dir)
    links = board_links(config)
    rng = np.random.default_rng([config.seed, 3])
    drift = config.lvdt_clock_drift_ppm
    try:
        for i, name in enumerate(names):
            boards[name].close()
            options = HarnessOptions(
                link_path=None if device_dir is None else Path(device_dir) / links[name],
                seed=config.seed * 16 + i + 1,
                clock_ppm=float(rng.uniform(-drift, drift)),
                eeprom_name=name if config.named_boards else None,
            )
            boards[name] = _firmware_board(name, config, options)
    except Exception:
        for board in boards.values():
            board.close()
        raise
    return boards
