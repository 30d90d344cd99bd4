"""Line protocol: round trips, typed errors, a parser that never raises and resynchronises (hypothesis)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from airdamper_rig.devices.protocol import (
    Ack,
    CamSample,
    Fault,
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

seqs = st.integers(0, 65535)
times = st.integers(0, 2**32 - 1)
lvdt = st.builds(LvdtSample, seqs, times, st.integers(-2048, 2047))
pressure = st.builds(
    PressureSample,
    seqs,
    times,
    st.integers(0, 4095),
    st.integers(-1000, 1000).map(lambda v: v * 1e-3),
)
device_frames = st.one_of(lvdt, pressure)


def test_round_trip_of_every_device_frame() -> None:
    frames = [
        LvdtSample(7, 123456, -2048),
        CamSample(65535, 2**32 - 1, 3.141593, -12.345),
        PressureSample(0, 0, 1065, -0.25),
        Identify("lvdt", "lvdt_base", "emu-1.0", 250.0),
        Ack("RATE"),
        Nak("SPEED", "unsupported by lvdt"),
        Fault("overheat", "motor hot"),
    ]
    parser = LineParser("device")
    assert parser.feed(b"".join(encode(f) for f in frames)) == frames
    assert parser.error_count == 0


def test_round_trip_of_every_command() -> None:
    commands = [IdentifyQuery(), SetRate(250.0), SetSpeed(2.5), SetValve(-1.0), Stop(), Ping()]
    parser = LineParser("host")
    assert parser.feed(b"".join(encode(c) for c in commands)) == commands


def test_checksum_is_nmea_xor() -> None:
    assert (
        frame_line("PING")
        == b"$PING*" + f"{ord('P') ^ ord('I') ^ ord('N') ^ ord('G'):02X}".encode() + b"\r\n"
    )


def test_typed_errors_are_counted() -> None:
    parser = LineParser("device")
    good = encode(LvdtSample(1, 2, 3))
    bad_sum = good.replace(good[-4:-2], b"00" if good[-4:-2] != b"00" else b"11")
    assert parser.feed(bad_sum) == []
    assert parser.errors["bad_checksum"] == 1
    assert parser.feed(frame_line("LVD,1,2,5000")) == []  # counts outside the 12-bit ADC range
    assert parser.errors["out_of_range"] == 1
    assert parser.feed(frame_line("LVD,1,2")) == []
    assert parser.feed(frame_line("XYZ,1")) == []
    assert parser.errors["malformed"] == 2
    assert parser.feed(b"$" + b"A" * 300 + b"\n") == []
    assert parser.errors["overlong"] == 1
    assert parser.feed(good) == [LvdtSample(1, 2, 3)]


def test_commands_with_out_of_range_values_are_refused() -> None:
    parser = LineParser("host")
    assert parser.feed(frame_line("VALVE,1.5") + frame_line("RATE,nan") + frame_line("SPEED,-1")) == []
    assert parser.errors["out_of_range"] == 2 and parser.errors["malformed"] == 1


def test_garbage_glued_before_a_frame_costs_only_the_garbage() -> None:
    parser = LineParser("device")
    frame = LvdtSample(9, 10, 11)
    assert parser.feed(b"\x00\xffzz" + encode(frame)) == [frame]
    assert parser.errors["malformed"] == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_random_bytes_never_raise_and_never_hide_the_next_frame(junk: bytes) -> None:
    for direction in ("device", "host"):
        parser = LineParser(direction)
        out = parser.feed(junk)
        for frame in out:  # whatever survives the checksum is a fully typed, in-range frame
            values = [getattr(frame, name) for name in getattr(frame, "__slots__", ())]
            assert not any(isinstance(v, float) and not math.isfinite(v) for v in values)
        marker = encode(LvdtSample(42, 4242, 1)) if direction == "device" else encode(Ping())
        assert parser.feed(b"\n" + marker)[-1:] == LineParser(direction).feed(marker)


@settings(max_examples=300, deadline=None)
@given(st.lists(device_frames, min_size=1, max_size=20), st.data())
def test_mutated_streams_yield_only_sent_frames_and_count_the_rest(frames, data) -> None:
    stream = bytearray(b"".join(encode(f) for f in frames))
    n_mut = data.draw(st.integers(1, 5))
    for _ in range(n_mut):
        pos = data.draw(st.integers(0, len(stream) - 1))
        op = data.draw(st.sampled_from(["flip", "delete", "insert"]))
        if op == "flip":
            stream[pos] ^= data.draw(st.integers(1, 255))
        elif op == "delete":
            del stream[pos]
        else:
            stream.insert(pos, data.draw(st.integers(0, 255)))
    parser = LineParser("device")
    chunks = data.draw(st.integers(1, 7))
    out = []
    step = max(1, len(stream) // chunks)
    for i in range(0, len(stream), step):
        out += parser.feed(bytes(stream[i : i + step]))
    out += parser.feed(b"\n")
    # One byte changed, deleted or inserted cannot pass the XOR checksum, so every frame that comes out was
    # sent. (Two mutations can cancel in an XOR, e.g. deleting two equal digits: that is NMEA's known
    # weakness, which the sequence numbers and range checks back up.)
    if n_mut == 1:
        assert all(frame in frames for frame in out)
    lost = len(frames) - len(out)
    assert lost <= 2 * n_mut
    if lost > 0:
        assert parser.error_count > 0


@settings(max_examples=60, deadline=None)
@given(st.lists(device_frames, min_size=2, max_size=6), st.data())
def test_a_port_opened_at_any_byte_loses_only_the_cut_line_and_counts_nothing(frames, data) -> None:
    """A port's open flushes its input wherever the board is; resync() drops the cut line's tail uncounted."""
    lines = [encode(f) for f in frames]
    stream = b"".join(lines)
    cut = data.draw(st.integers(0, len(stream) - 1))
    parser = LineParser("device")
    parser.feed(b"$LVD,1,2")  # a partial line from before the (re)open
    parser.resync()
    out = parser.feed(stream[cut:])
    starts = [sum(len(line) for line in lines[:i]) for i in range(len(lines))]
    assert out == [f for f, start in zip(frames, starts, strict=True) if start >= cut]
    assert parser.error_count == 0
    parser.feed(b"0*15\r\n")  # after the first line, a line without '$' is an error again
    assert parser.errors["malformed"] == 1
