"""The board firmware as built (firmware/build/*.elf) under simavr, spoken to over its pty like a host would.

One harness per board kind for the whole module (paced to wall time). What is checked: the images fit an
Uno/Nano and the .hex is the ELF's flash image; the LVDT image samples on its timer (exact device-time rate,
no gaps) and converts a 1 V sine to counts within 0.5 %; the command parser accepts exactly what the host
parser (protocol.py) accepts and answers like the Python emulator; RATE/SPEED/VALVE take effect, the boards
NAK what they cannot do, the watchdog and STOP make the actuators safe, a reset re-announces the board.
"""

from __future__ import annotations

import functools
import math
import random
import re
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from airdamper_rig.devices import firmware
from airdamper_rig.devices.emulators import LvdtBoard
from airdamper_rig.devices.firmware import FIRMWARE_BOARDS, FirmwareBoard
from airdamper_rig.devices.protocol import (
    Ack,
    CamSample,
    Identify,
    IdentifyQuery,
    LineParser,
    LvdtSample,
    Nak,
    Ping,
    PressureSample,
    SetRate,
    SetSpeed,
    SetValve,
    Stop,
    encode,
    frame_line,
)
from airdamper_rig.devices.protocol_client import ProtocolClient

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[1]
FLASH_MAX_B = 32256  # 32 KiB minus the 512-byte Optiboot bootloader (Uno, Nano)
DATA_MAX_B = 1536
F_CPU_HZ = 16e6


@functools.cache
def built() -> None:
    firmware.build()  # fails with the exact apt-get command when the toolchain is missing


@pytest.fixture(scope="module")
def lvdt() -> Iterator[tuple[FirmwareBoard, ProtocolClient]]:
    yield from _board("lvdt")


@pytest.fixture(scope="module")
def cam() -> Iterator[tuple[FirmwareBoard, ProtocolClient]]:
    yield from _board("cam_motor")


@pytest.fixture(scope="module")
def pressure() -> Iterator[tuple[FirmwareBoard, ProtocolClient]]:
    yield from _board("pressure")


def _board(kind: str) -> Iterator[tuple[FirmwareBoard, ProtocolClient]]:
    built()
    board = FirmwareBoard(kind, seed=7)
    link = ProtocolClient(board.port)
    try:
        link.wait_for(lambda f: isinstance(f, Identify), 3.0)  # the boot announcement
    except TimeoutError:  # sent before the port was open, which flushes it (a loaded machine): ask for it
        link.send(IdentifyQuery())  # not a reset: the tests count the board's resets (watchdog)
        link.wait_for(lambda f: isinstance(f, Identify), 10.0)
    yield board, link
    link.close()
    board.close()


SAMPLES = (LvdtSample, CamSample, PressureSample)


def exchange(link: ProtocolClient, data: bytes, pings: int = 0, service=None, timeout_s: float = 5.0) -> list:
    """Write ``data`` then a PING; the non-sample frames that arrive before that PING's ACK (the
    ``pings + 1``-th ACK PING, when ``data`` holds ``pings`` PINGs itself). ``service`` polls an emulator."""
    link.read()
    link.write(data + encode(Ping()))
    frames: list = []
    deadline = time.monotonic() + timeout_s
    while sum(f == Ack("PING") for f in frames) <= pings:
        if time.monotonic() > deadline:
            raise TimeoutError(f"no answer to {data!r} within {timeout_s} s: {frames}")
        if service is not None:
            service()
        frames += [f for f in link.read() if not isinstance(f, SAMPLES)]
        time.sleep(0.001)
    return frames[:-1]


def avr_samples(link: ProtocolClient, kind: type, seconds: float, keepalive=None) -> list:
    """The ``kind`` samples spanning ``seconds`` of device (AVR) time, sending ``keepalive`` (default PING:
    the board's watchdog) meanwhile. A loaded host runs the AVR slower than the wall clock, and the durations
    the tests mean (a settling time, a sampling window) are the firmware's, not the host's."""
    keepalive = Ping() if keepalive is None else keepalive
    samples: list = []
    deadline = time.monotonic() + 10 * seconds + 5
    while not samples or samples[-1].device_time_us - samples[0].device_time_us < seconds * 1e6:
        if time.monotonic() > deadline:
            raise TimeoutError(f"{len(samples)} {kind.__name__} within {10 * seconds + 5} s")
        samples += [f for f in link.collect(0.1, keepalive=keepalive) if isinstance(f, kind)]
    return samples


def avr_time_when(board: FirmwareBoard, key: str, predicate, timeout_s: float = 5.0) -> float:
    """AVR time [s] at which the board's output ``key`` first satisfies ``predicate`` (polled)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        out = board.outputs()
        if predicate(out[key]):
            return out["t_s"]
        time.sleep(0.005)
    raise TimeoutError(f"{key} never changed: {board.outputs()}")


def bracketed_avr_time(
    board: FirmwareBoard, link: ProtocolClient, data: bytes, replies: list
) -> tuple[float, float]:
    """AVR times [s] read just before and just after an ``exchange`` of ``data`` that must answer ``replies``.

    The board took its last command (the exchange's PING) somewhere between the two: the host reads
    the AVR clock with a latency that grows under load, so one read after the exchange is not that instant."""
    before = board.outputs()["t_s"]
    assert exchange(link, data) == replies
    return before, board.outputs()["t_s"]


def check_watchdog_delay(
    last_command: tuple[float, float], tripped_s: float, watchdog_s: float = 1.0
) -> None:
    """The watchdog tripped ``watchdog_s`` (within one 0.1-s margin) after the bracketed last command."""
    before, after = last_command
    assert tripped_s - before >= watchdog_s, (before, after, tripped_s)
    assert tripped_s - after < watchdog_s + 0.1, (before, after, tripped_s)


# ---- images ------------------------------------------------------------------------------------------------
def section_sizes(elf: Path) -> dict[str, int]:
    out = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\.\S+)\s+(\d+)", out, re.MULTILINE)}


def test_images_fit_an_uno_or_nano_with_bootloader() -> None:
    built()
    for board in FIRMWARE_BOARDS:
        sizes = section_sizes(firmware.elf_path(board))
        flash, ram = sizes[".text"] + sizes.get(".data", 0), sizes.get(".data", 0) + sizes[".bss"]
        print(f"{board}: flash {flash} B, RAM data+bss {ram} B")
        assert flash <= FLASH_MAX_B and ram <= DATA_MAX_B, (board, flash, ram)
        assert ".mmcu" not in sizes  # simavr 1.6 loads .data wrongly from ELFs with an AVR_MCU section


def hex_image(path: Path) -> bytes:
    data: dict[int, int] = {}
    base = 0
    for line in path.read_text().split():
        raw = bytes.fromhex(line[1:])
        count, address, kind, payload = raw[0], int.from_bytes(raw[1:3], "big"), raw[3], raw[4 : 4 + raw[0]]
        assert sum(raw) % 256 == 0 and len(payload) == count
        if kind == 0:
            data.update({base + address + i: b for i, b in enumerate(payload)})
        elif kind in (2, 4):
            base = int.from_bytes(payload, "big") << (4 if kind == 2 else 16)
    assert sorted(data) == list(range(len(data)))  # one contiguous image from 0
    return bytes(data[i] for i in range(len(data)))


def test_hex_is_the_flash_image_the_harness_runs(tmp_path: Path) -> None:
    """What avrdude writes (the .hex) is byte for byte what simavr loads from the .elf (.text + .data)."""
    built()
    for board in FIRMWARE_BOARDS:
        binary = tmp_path / f"{board}.bin"
        subprocess.run(
            [
                "avr-objcopy",
                "-O",
                "binary",
                "-j",
                ".text",
                "-j",
                ".data",
                str(firmware.elf_path(board)),
                binary,
            ],
            check=True,
        )
        assert hex_image(firmware.build_dir() / f"{board}.hex") == binary.read_bytes(), board


def test_toolchain_packages_are_installed_by_make_sysdeps() -> None:
    listed = set(re.sub(r"#.*", "", (REPO / "sysdeps.txt").read_text()).split())
    assert set(firmware.FIRMWARE_PACKAGES) <= listed


def test_a_missing_toolchain_fails_with_the_install_command(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(firmware.FirmwareUnavailableError) as info:
        firmware.build()
    assert firmware.INSTALL_COMMAND in str(info.value) and "avr-gcc" in str(info.value)


# ---- LVDT: timing and conversion ---------------------------------------------------------------------------
def check_timing(samples: list[LvdtSample], rate_hz: float) -> None:
    seqs = np.array([s.seq for s in samples])
    t_us = np.array([s.device_time_us for s in samples], dtype=np.int64)
    assert np.all(np.diff(seqs) % 65536 == 1), "sequence gaps"
    period_us = 1e6 / rate_hz
    steps = np.diff(t_us)
    assert np.max(np.abs(steps - period_us)) <= 1.0, (rate_hz, steps.min(), steps.max())  # jitter <= 1 us
    mean_us = (t_us[-1] - t_us[0]) / (len(t_us) - 1)
    assert abs(mean_us - period_us) <= 1.0 / (len(t_us) - 1) + 1e-6 * period_us  # the exact mean rate


def first_on_period(samples: list[LvdtSample], rate_hz: float, queued_max: int = 10) -> int:
    """Index of the first sample on the new period after a RATE: the ones before were sampled (or queued in
    the firmware's 8-deep ring and the UART) before the ACK; more than ``queued_max`` of them fails."""
    steps = np.diff([s.device_time_us for s in samples])
    on_period = np.flatnonzero(np.abs(steps - 1e6 / rate_hz) <= 1.0)
    assert on_period.size and on_period[0] <= queued_max, (rate_hz, steps[: queued_max + 2])
    return int(on_period[0])


def test_lvdt_samples_on_its_timer_and_converts_a_sine_within_half_a_percent(lvdt) -> None:
    board, link = lvdt
    f_hz, phase = 5.0, 0.3
    board.set_signal(0, "SINE", 2.5, 1.0, f_hz, phase)
    assert exchange(link, encode(SetRate(250.0))) == [Ack("RATE")]
    time.sleep(0.05)
    # the first ones may have been converted before the SIG and held in the 8-deep ring and the UART while
    # the host was slow to read (seen once with a second test process on the machine): as first_on_period
    samples = avr_samples(link, LvdtSample, 2.0)[10:]
    assert len(samples) > 440
    check_timing(samples, 250.0)
    # 1 V at the ADC is 4096 / 5 = 819.2 counts; fit on device time, whose origin is the Timer1 start
    t = np.array([s.device_time_us for s in samples]) * 1e-6
    counts = np.array([s.counts for s in samples], dtype=float)
    w = 2 * math.pi * f_hz
    basis = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)])
    (a, b, c), *_ = np.linalg.lstsq(basis, counts, rcond=None)
    amplitude = math.hypot(a, b)
    assert amplitude == pytest.approx(819.2, rel=0.005)
    assert abs(c) < 1.0  # 2.5 V is count 0
    residual = counts - basis @ np.array([a, b, c])
    assert np.std(residual) < 1.0  # 12 bits from 16 conversions with 0.5 LSB transition noise
    # phase: the stamp is the instant the sample represents (the centroid of the 16 conversions)
    t1 = board.timebase()["timer1_start_cycle"] / F_CPU_HZ
    fitted = math.atan2(a, b)  # counts ~ A sin(w t + fitted)
    offset_s = ((fitted - (phase + w * t1) + math.pi) % (2 * math.pi) - math.pi) / w
    assert abs(offset_s) < 60e-6, offset_s  # simavr skips the ADC-clock sync: ~40 us early vs hardware


def test_lvdt_rates_up_to_2000_hz_are_exact_and_faster_ones_are_refused(lvdt) -> None:
    board, link = lvdt
    board.set_signal(0, "DC", 3.0)
    for rate in (1000.0, 2000.0, 333.333):
        assert exchange(link, encode(SetRate(rate))) == [Ack("RATE")]
        time.sleep(0.01)
        samples = avr_samples(link, LvdtSample, 0.8)
        new_rate = samples[first_on_period(samples, rate) :]
        check_timing(new_rate, rate)
        # 4 conversions above 500 Hz keep the count scale: 3 V -> round(4096 * 0.6) - 2048 = 410
        assert abs(np.mean([s.counts for s in new_rate]) - 409.6) < 0.5
    for rate, reason in [(2500.0, "rate outside 1..2000 Hz"), (0.5, "rate outside 1..2000 Hz")]:
        assert exchange(link, encode(SetRate(rate))) == [Nak("RATE", reason)]
    assert exchange(link, frame_line("RATE,6000")) == []  # outside the protocol's 0.1..5000: not a frame
    assert exchange(link, encode(IdentifyQuery())) == [Identify("lvdt", "lvdt", "avr-1.0", 333.333)]
    assert exchange(link, encode(SetSpeed(1.0))) == [Nak("SPEED", "unsupported by lvdt")]
    assert exchange(link, encode(SetRate(250.0))) == [Ack("RATE")]
    assert board.status()["resets"] == 0  # the hardware watchdog never fired
    assert board.peek("samples_dropped") == 0 and board.peek("adc_overruns") == 0


# ---- the command parser against protocol.py and the emulator ----------------------------------------------
NUMBERS = [
    "250", "+250", "250.", ".5e3", "2.5E2", "2.5e+2", "25e1", "0250", "250.000000", "1e-1", "1E3", "2000",
    "2000.0000001", "0.999999", "1", "4999.99", "5000", "5000.1", "0.1", "0.09", "1e3", "-250", "-0", "0",
    "", ".", "e3", "2.5.0", "--5", "+-5", "5-", "0x10", "1_000", " 250", "250 ", "inf", "nan", "1e400",
    "1e", "1e+", "123456789012345678901234", "1234567890123456789012345", "0.0000000000000000000001e22",
    "00000000000000000000250", "1e-400",
]  # fmt: skip
SPEEDS = ["0", "-0", "20", "20.000001", "-0.000001", "10", "1e1", "21", "2.5"]
VALVES = ["-1", "1", "1.0001", "-1.00001", "0.5", "-0.25", "0"]


def corpus(seed: int = 11) -> list[bytes]:
    """Valid, malformed and corrupted command lines."""
    lines = [
        encode(c) for c in (Ping(), IdentifyQuery(), Stop(), SetRate(250.0), SetSpeed(2.0), SetValve(0.5))
    ]
    lines += [frame_line(f"RATE,{n}") for n in NUMBERS]
    lines += [frame_line(f"SPEED,{n}") for n in SPEEDS] + [frame_line(f"VALVE,{n}") for n in VALVES]
    ping = encode(Ping())
    lines += [
        ping.replace(b"*10", b"*11"),  # bad checksum
        b"$ping*" + f"{0x70 ^ 0x69 ^ 0x6E ^ 0x67:02x}".encode() + b"\r\n",  # unknown (lowercase) type
        b"$RATE,1*1f\r\n",  # lowercase hex digits (RATE,1 is *1F)
        b"$PING\r\n", b"$PING*1\r\n", b"$PING*100\r\n", b"$PING*GG\r\n", b"PING*10\r\n",
        b"garbage$PING*10\r\n", b"$PI$PING*10\r\n", b"$PING*10\n", b"$PING*10\r\r\n", b"\r\n",
        b"x" * 150 + b"$PING*10\r\n", b"$" + b"A" * 120 + b"*00\r\n", b"$PI\x00NG*10\r\n",
        frame_line("PING,"), frame_line("RATE"), frame_line("RATE,1,2"), frame_line("FOO"),
        frame_line("LVD,1,2,3"), frame_line("PI*NG"), frame_line("IDN,x"), frame_line("STOP,1"),
    ]  # fmt: skip
    rng = random.Random(seed)
    for _ in range(40):  # single-byte corruptions of valid lines
        line = bytearray(rng.choice(lines[:6]))
        line[rng.randrange(len(line) - 2)] = rng.randrange(32, 127)
        lines.append(bytes(line))
    return lines


def summary(frames: list) -> list[tuple]:
    return [(type(f).__name__, getattr(f, "command", getattr(f, "board", ""))) for f in frames]


def test_firmware_accepts_exactly_what_the_host_parser_accepts_and_answers_like_the_emulator(
    lvdt, tmp_path: Path
) -> None:
    _, link = lvdt
    emulator = LvdtBoard("lvdt", link_path=tmp_path / "emu")
    emu_link = ProtocolClient(emulator.port)
    try:
        for line in corpus():
            parsed = LineParser("host").feed(line)
            pings = sum(isinstance(f, Ping) for f in parsed)
            answered = exchange(link, line, pings)
            emulated = exchange(emu_link, line, pings, service=emulator.service)
            assert len(answered) == len(parsed), (line, parsed, answered)  # one answer per valid command
            assert summary(answered) == summary(emulated), (line, answered, emulated)
            for mine, theirs in zip(answered, emulated, strict=True):
                if isinstance(mine, Nak):
                    assert mine.reason == theirs.reason, (line, mine, theirs)
        assert exchange(link, encode(SetRate(250.0))) == [Ack("RATE")]
        # and every line the firmware sent all along parsed on the host side
        assert link.parser.error_count == 0, link.parser.errors
    finally:
        emu_link.close()
        emulator.close()


# ---- cam motor -------------------------------------------------------------------------------------------
def test_cam_speed_loop_holds_speed_and_the_watchdog_and_stop_cut_the_motor(cam) -> None:
    board, link = cam
    target = SetSpeed(2.0)
    assert exchange(link, encode(target), timeout_s=5.0) == [Ack("SPEED")]
    avr_samples(link, CamSample, 2.5, target)  # spin up (tau 0.24 s) and settle the PI loop
    samples = avr_samples(link, CamSample, 1.0, target)
    speeds = np.array([s.speed_rad_s for s in samples])
    assert np.mean(speeds) == pytest.approx(2 * math.pi * 2.0, rel=0.005)
    assert np.max(np.abs(speeds - 2 * math.pi * 2.0)) < 0.02 * 2 * math.pi * 2.0
    out = board.outputs()
    assert out["omega_rad_s"] == pytest.approx(4 * math.pi, rel=0.02) and out["dir"] == 0 and out["pwm"] > 0
    angles = np.unwrap([s.angle_rad for s in samples])  # the encoder angle advances at the speed
    t = np.array([s.device_time_us for s in samples]) * 1e-6
    assert np.polyfit(t, angles, 1)[0] == pytest.approx(4 * math.pi, rel=0.005)
    check_timing_frames(samples, 100.0)
    assert exchange(link, frame_line("SPEED,25")) == []  # outside the protocol range: ignored
    # host silence: the firmware's watchdog cuts the motor 1 s (AVR time) after the last command
    last_command = bracketed_avr_time(
        board, link, encode(SetValve(0.5)), [Nak("VALVE", "unsupported by cam_motor")]
    )
    check_watchdog_delay(last_command, avr_time_when(board, "pwm", lambda pwm: pwm == 0.0))
    # a fresh setpoint restarts it; STOP cuts it at once
    assert exchange(link, encode(target)) == [Ack("SPEED")]
    link.collect(0.3, keepalive=target)
    assert board.outputs()["pwm"] > 0
    assert exchange(link, encode(Stop())) == [Ack("STOP")]
    assert board.outputs()["pwm"] == 0.0
    assert link.parser.error_count == 0, link.parser.last_error


def check_timing_frames(samples: list, rate_hz: float) -> None:
    t_us = np.diff([s.device_time_us for s in samples])
    assert np.all(np.diff([s.seq for s in samples]) % 65536 == 1)
    assert np.all(t_us == round(1e6 / rate_hz))


# ---- pressure / valves -------------------------------------------------------------------------------------
def test_pressure_board_measures_drives_the_valves_and_fails_safe(pressure) -> None:
    board, link = pressure
    board.command("TANK 200000")
    readings = avr_samples(link, PressureSample, 1.0)
    assert len(readings) > 80
    # raw counts of the 0.5-4.5 V, 0-10 bar abs transducer on the 5 V 12-bit ADC (305 Pa per count): 2 bar abs
    # plus the 300 Pa ripple
    assert np.mean([r.counts * 5.0 / 4096 * 250e3 - 125e3 for r in readings]) == pytest.approx(2.0e5, abs=400)
    assert all(r.valve_command == 0.0 for r in readings)
    assert exchange(link, encode(SetValve(0.5))) == [Ack("VALVE")]
    out = board.outputs()
    # VALVE 0.5 -> OCR2A 128: the pin is high for 129 of 256 timer counts
    assert out["fill"] == pytest.approx(129 / 256, abs=1e-6) and out["vent"] == 0.0
    readings = [f for f in link.collect(0.3, keepalive=SetValve(0.5)) if isinstance(f, PressureSample)]
    assert readings[-1].valve_command == 0.5 and readings[-1].counts > 1065  # filling: above 2 bar
    assert exchange(link, encode(SetValve(-0.25))) == [Ack("VALVE")]
    out = board.outputs()
    assert out["fill"] == 0.0 and out["vent"] == pytest.approx(65 / 256, abs=1e-6)
    assert exchange(link, frame_line("VALVE,1.5")) == []  # outside the protocol range: ignored
    # watchdog: 1 s (AVR time) without a command closes the valve
    last_command = bracketed_avr_time(
        board, link, encode(SetSpeed(1.0)), [Nak("SPEED", "unsupported by pressure")]
    )
    check_watchdog_delay(last_command, avr_time_when(board, "vent", lambda vent: vent == 0.0))
    time.sleep(0.05)
    readings = [f for f in link.read() if isinstance(f, PressureSample)]
    assert readings[-1].valve_command == 0.0
    # STOP closes it at once
    assert exchange(link, encode(SetValve(1.0))) == [Ack("VALVE")]
    assert board.outputs()["fill"] == 1.0
    assert exchange(link, encode(Stop())) == [Ack("STOP")]
    assert board.outputs()["fill"] == 0.0
    # reset: valve closed, IDN announced unsolicited, numbering restarts
    assert exchange(link, encode(SetValve(1.0))) == [Ack("VALVE")]
    link.read()
    assert link.parser.error_count == 0, link.parser.last_error
    board.reset()
    assert board.outputs()["fill"] == 0.0
    frames = link.wait_for(lambda f: isinstance(f, Identify), 2.0)
    assert frames[-1] == Identify("pressure", "pressure", "avr-1.0", 100.0)
    first = link.wait_for(lambda f: isinstance(f, PressureSample), 2.0)[-1]
    assert first.seq == 0 and board.outputs()["fill"] == 0.0
    assert link.parser.error_count <= 1  # the reset may cut the one line the UART was sending (a fresh clone)
