"""The real board firmware (firmware/, ATmega328P) run under simavr: where the images are, how to build them,
and :class:`FirmwareBoard`, one board's harness process (firmware/sim/harness.c) with its pty and its control
channel. No rclpy; the sim plant (sim/firmware_boards.py), the tests and the bench use it.

The harness runs the built ``.elf`` with UART0 on a pty (``port``, or the stable symlink ``link_path``),
either paced to wall time (``real_time_factor``) or in lockstep (``lockstep=True``: AVR time only advances on
``RUN`` commands, with ADC tables sent ahead by ``PTS``). Details: docs/firmware.md.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import os
import select
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

FIRMWARE_BOARDS = ("lvdt", "cam_motor", "pressure")
# Debian packages of the firmware toolchain and the harness (also in sysdeps.txt, which `make test` installs)
FIRMWARE_PACKAGES = (
    "gcc-avr",
    "avr-libc",
    "avrdude",
    "simavr",
    "libsimavr-dev",
    "libsimavrparts1",
    "libelf-dev",
    "gcc",
)
INSTALL_COMMAND = "sudo apt-get update && sudo apt-get install -y --no-install-recommends " + " ".join(
    FIRMWARE_PACKAGES
)
_TOOLS = ("avr-gcc", "avr-objcopy", "avr-size", "avr-nm", "gcc", "make")
_HEADERS = ("/usr/include/simavr/sim_avr.h", "/usr/lib/avr/include/avr/io.h", "/usr/include/libelf.h")
REPLY_TIMEOUT_S = 10.0


class FirmwareUnavailableError(RuntimeError):
    """The toolchain is missing or the images are not built; the message says what to run."""


def source_dir() -> Path:
    """firmware/ of this checkout (``AIRDAMPER_FIRMWARE_DIR`` overrides)."""
    env = os.environ.get("AIRDAMPER_FIRMWARE_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "firmware"


def build_dir() -> Path:
    return source_dir() / "build"


def elf_path(board: str) -> Path:
    return build_dir() / f"{_checked(board)}.elf"


def harness_path(board: str) -> Path:
    return build_dir() / "sim" / f"{_checked(board)}_sim"


def _checked(board: str) -> str:
    if board not in FIRMWARE_BOARDS:
        raise ValueError(f"unknown firmware board {board!r}; choose one of {', '.join(FIRMWARE_BOARDS)}")
    return board


def missing_toolchain() -> list[str]:
    """Tools and headers the build needs that this machine lacks (empty when complete)."""
    missing = [tool for tool in _TOOLS if shutil.which(tool) is None]
    return missing + [header for header in _HEADERS if not Path(header).is_file()]


def build(quiet: bool = True) -> None:
    """``make -C firmware`` (incremental; also checks the images fit an Uno/Nano). Raises
    FirmwareUnavailableError with the exact install command when the toolchain is missing."""
    missing = missing_toolchain()
    if missing:
        raise FirmwareUnavailableError(
            f"the AVR toolchain / simavr is missing ({', '.join(missing)}); install it with:\n"
            f"  {INSTALL_COMMAND}"
        )
    try:
        build_dir().mkdir(parents=True, exist_ok=True)
        lock = open(build_dir() / ".lock", "w")  # noqa: SIM115 - closed below, after make
    except OSError as exc:
        raise FirmwareUnavailableError(
            f"cannot write the firmware build folder {build_dir()}: {exc}"
        ) from exc
    with lock:  # two builds at once (two sim_plants with firmware boards) take turns
        fcntl.flock(lock, fcntl.LOCK_EX)
        proc = subprocess.run(["make", "-C", str(source_dir())], capture_output=quiet, text=True, check=False)
    if proc.returncode != 0:
        output = (proc.stdout or "") + (proc.stderr or "")
        raise FirmwareUnavailableError(f"make -C firmware failed:\n{output[-3000:]}")


def require_built(board: str) -> None:
    for path in (elf_path(board), harness_path(board)):
        if not path.is_file():
            raise FirmwareUnavailableError(
                f"{path} is not built; run `make firmware` (packages: {INSTALL_COMMAND})"
            )


@functools.cache
def data_symbols(elf: Path) -> dict[str, tuple[int, int]]:
    """Variables of an image: name -> (data-memory address, size in bytes), from ``avr-nm``."""
    out = subprocess.run(
        ["avr-nm", "-S", "--defined-only", str(elf)], capture_output=True, text=True, check=True
    )
    symbols: dict[str, tuple[int, int]] = {}
    for line in out.stdout.splitlines():
        fields = line.split()
        if len(fields) == 4 and fields[2] in "bBdD":
            symbols[fields[3]] = (int(fields[0], 16) - 0x800000, int(fields[1], 16))
    return symbols


def parse_fields(reply: str) -> dict[str, float]:
    """``STATUS a=1 b=2.5`` -> {"a": 1.0, "b": 2.5} (non-numeric values are skipped)."""
    fields: dict[str, float] = {}
    for token in reply.split()[1:]:
        key, _, value = token.partition("=")
        with contextlib.suppress(ValueError):
            fields[key] = float(value)
    return fields


class FirmwareBoard:
    """One board's firmware running in its simavr harness (a child process)."""

    def __init__(
        self,
        board: str,
        *,
        link_path: str | os.PathLike[str] | None = None,
        lockstep: bool = False,
        real_time_factor: float = 1.0,
        name: str | None = None,
        seed: int = 1,
        clock_ppm: float = 0.0,
        adc_noise_lsb: float = 0.5,
        service_us: float = 500.0,
        extra_args: Sequence[str] = (),
    ) -> None:
        require_built(board)
        self.board = board
        self.lockstep = lockstep
        self.link_path = Path(link_path) if link_path is not None else None
        if self.link_path is not None:
            self.link_path.parent.mkdir(parents=True, exist_ok=True)
        args = [str(harness_path(board)), "--elf", str(elf_path(board)), "--seed", str(int(seed))]
        args += ["--clock-ppm", repr(float(clock_ppm)), "--adc-noise-lsb", repr(float(adc_noise_lsb))]
        args += ["--service-us", repr(float(service_us))]
        args += ["--lockstep"] if lockstep else ["--rtf", repr(float(real_time_factor))]
        if self.link_path is not None:
            args += ["--link", str(self.link_path)]
        if name:
            args += ["--name", name]
        # simavr's warnings go to a file: a pipe nobody reads could fill and block the harness
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 - closed in close()
        self._proc = subprocess.Popen(
            [*args, *extra_args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._log
        )
        assert self._proc.stdin is not None and self._proc.stdout is not None  # both are pipes
        self._stdin, self._stdout = self._proc.stdin, self._proc.stdout
        self._buffer = b""
        first = self.read_reply()
        if not first.startswith("PTY "):
            self.close()
            raise FirmwareUnavailableError(f"{board} harness did not start: {first!r} {self._stderr()}")
        self.pty_path = first.split(maxsplit=1)[1]

    @property
    def port(self) -> str:
        """What a host driver opens: the stable link when there is one, else the pty."""
        return str(self.link_path) if self.link_path is not None else self.pty_path

    @property
    def alive(self) -> bool:
        return self._proc.poll() is None

    # ---- control channel ---------------------------------------------------------------------------------
    def send(self, line: str) -> None:
        """Write one control line without waiting for a reply (PTS, RUN)."""
        self.send_lines([line])

    def send_lines(self, lines: Sequence[str]) -> None:
        """Write control lines in one write, without waiting for replies."""
        try:
            self._stdin.write("".join(f"{line}\n" for line in lines).encode())
            self._stdin.flush()
        except (BrokenPipeError, ValueError) as exc:
            raise RuntimeError(f"{self.board} harness is gone: {self._stderr()}") from exc

    def read_reply(self, timeout_s: float = REPLY_TIMEOUT_S) -> str:
        """The next reply line (RuntimeError when the harness dies or stays silent ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        fd = self._stdout.fileno()
        while b"\n" not in self._buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RuntimeError(f"{self.board} harness: no reply within {timeout_s} s")
            ready, _, _ = select.select([fd], [], [], remaining)
            if ready:
                chunk = os.read(fd, 65536)
                if not chunk:
                    raise RuntimeError(f"{self.board} harness exited: {self._stderr()}")
                self._buffer += chunk
        line, _, self._buffer = self._buffer.partition(b"\n")
        return line.decode(errors="replace")

    def command(self, line: str, timeout_s: float = REPLY_TIMEOUT_S) -> str:
        """Send a control line and return its reply; ``ERR ...`` raises ValueError."""
        self.send(line)
        reply = self.read_reply(timeout_s)
        if reply.startswith("ERR"):
            raise ValueError(f"{self.board} harness: {reply}")
        return reply

    def status(self) -> dict[str, float]:
        return parse_fields(self.command("STATUS"))

    def outputs(self) -> dict[str, float]:
        """The board's outputs and model state (PWM duty, direction, valves, motor or tank state)."""
        return parse_fields(self.command("OUT"))

    def timebase(self) -> dict[str, float]:
        """AVR cycle at which the firmware started Timer1 (its device-time origin), cycles per second, and the
        wall clock (CLOCK_REALTIME ns) of AVR time 0 in paced mode."""
        return parse_fields(self.command("TIMEBASE"))

    def set_signal(self, channel: int, *spec: float | str) -> None:
        """ADC input [V]: ``set_signal(0, "DC", 2.5)``, ``set_signal(0, "SINE", offset, amp, hz, phase)``."""
        self.command(f"SIG {channel} " + " ".join(str(v) for v in spec))

    def peek(self, variable: str) -> int:
        """A firmware variable's current value (unsigned, little-endian), e.g. ``samples_dropped``."""
        symbols = data_symbols(elf_path(self.board))
        if variable not in symbols:
            raise KeyError(f"{self.board} image has no variable {variable!r}")
        address, size = symbols[variable]
        return int.from_bytes(bytes.fromhex(self.command(f"PEEK {address} {size}").split()[1]), "little")

    def reset(self) -> None:
        """Press the board's reset button."""
        self.command("RESET")

    def _stderr(self) -> str:
        """The tail of the harness's stderr (simavr warnings, the reason it stopped)."""
        with contextlib.suppress(OSError, ValueError):
            self._log.seek(0)
            return self._log.read().decode(errors="replace")[-2000:]
        return ""

    def close(self) -> None:
        if self._proc.poll() is None:
            with contextlib.suppress(OSError, ValueError, RuntimeError):
                self._stdin.write(b"QUIT\n")
                self._stdin.flush()
            try:
                self._proc.wait(2.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(2.0)
        for stream in (self._stdin, self._stdout, self._log):
            with contextlib.suppress(OSError, ValueError):
                if stream is not None:
                    stream.close()

    def __enter__(self) -> FirmwareBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
