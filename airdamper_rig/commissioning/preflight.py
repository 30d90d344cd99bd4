"""The pre-flight check (no ROS): before the first fill, does the rig do what the software assumes?

Each check gives PASS, WARN or FAIL with a reason, and names its part (board, lvdt, valve, cam, pressure):

- board: every board answers with the kind its node expects; each streams at the commanded rate (samples
  per second of its own clock) without losing samples; each device clock runs within spec of the host's
  (the clock mapping tolerates 1000 ppm, devices/clock_mapping.py);
- lvdt: noise at rest within spec, no core near the end of its travel, a reading at all (dead: FAIL);
- pressure: vented, the calibrated reading is the barometer's value; the safety observer
  (control/pressure_safety.py) explains every reading of the valve tests;
- valve: a short fill pulse raises the pressure as the valve model predicts (nominal conductance, adiabatic
  into the tanks), within the factor the safety observer allows for the valve (0.5-2x); a vent brings it
  back;
- cam: a low speed, the encoder within 2 % of it; STOP stops it.

Every wait counts the board's own device time (plant time on the sim). The session closes with STOP to
every board, on any way out: the valve is never left open, the cam never left turning.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from airdamper_rig.commissioning.boards import node_kind
from airdamper_rig.commissioning.session import BoardSession, Received, SessionError, device_seconds
from airdamper_rig.control.pressure_safety import SafetyLimits, TankPressureBounds, ValveModel
from airdamper_rig.devices.calibration import LvdtCalibration, PressureCalibration
from airdamper_rig.devices.protocol import (
    CamSample,
    LvdtSample,
    PressureSample,
    SetSpeed,
    SetValve,
    Stop,
)

PARTS = ("board", "lvdt", "valve", "cam", "pressure")
LEVELS = ("PASS", "WARN", "FAIL")
LVDT_COUNTS_LIMIT = 2048  # |counts| at the ADC's ends (LVD: -2048..2047)


@dataclass(frozen=True)
class CheckSpec:
    """What the check accepts (SI; fractions are relative)."""

    identity_timeout_s: float = 8.0
    rest_s: float = 2.0  # device seconds at rest: rates, LVDT noise and travel
    rate_tolerance: float = 0.005
    drift_warn_ppm: float = 500.0
    drift_fail_ppm: float = 1000.0  # ClockMapper(max_drift_ppm=1000)
    lvdt_noise_warn_m: float = 25e-6
    lvdt_noise_fail_m: float = 100e-6
    travel_warn: float = 0.8  # |counts| / 2048
    travel_fail: float = 0.9
    vented_warn_pa: float = 2000.0
    vented_fail_pa: float = 5000.0
    fill_pulse_s: float = 0.3
    fill_ratio_range: tuple[float, float] = (
        0.5,
        2.0,
    )  # measured / predicted rise (SafetyLimits' conductance)
    vent_back_pa: float = 3000.0
    vent_back_s: float = 30.0
    cam_speed_hz: float = 1.0
    cam_tolerance: float = 0.02
    cam_spin_up_s: float = 3.0
    cam_measure_s: float = 2.0
    stop_s: float = 2.0
    stop_fraction: float = 0.05
    timeout_s: float = 60.0  # wall seconds any one wait may take


@dataclass(frozen=True)
class CheckResult:
    part: str
    name: str
    level: str
    reason: str
    values: dict[str, float] = field(default_factory=dict)

    def line(self) -> str:
        return f"{self.level:4} {self.part:8} {self.name:24} {self.reason}"

    def as_dict(self) -> dict[str, Any]:
        return {
            "part": self.part,
            "name": self.name,
            "level": self.level,
            "reason": self.reason,
            "values": self.values,
        }


@dataclass(frozen=True)
class RigUnderTest:
    """What the check knows of the rig: each node's port and calibration in effect, the rates it commands,
    the valve model and safety limits of the pressure controller, and the barometer's value [Pa abs]."""

    ports: Mapping[str, str]
    lvdt: Mapping[str, LvdtCalibration]
    transducer: PressureCalibration
    valve: ValveModel
    limits: SafetyLimits
    rates_hz: Mapping[str, float]
    barometer_pa: float = 101325.0


ClockPairs = Callable[[str], Sequence[tuple[int, float]]]
"""port -> (device counter [us], host time [s]) pairs of that board (the sim's exact /sim/board_clock)."""


class Preflight:
    """One run of the check (see the module docstring); ``report`` gets each result as it comes."""

    def __init__(
        self,
        session: BoardSession,
        rig: RigUnderTest,
        spec: CheckSpec = CheckSpec(),
        *,
        clock_pairs: ClockPairs | None = None,
        report: Callable[[CheckResult], None] = lambda result: None,
    ) -> None:
        self.session, self.rig, self.spec = session, rig, spec
        self.clock_pairs = clock_pairs
        self.report = report
        self.results: list[CheckResult] = []
        self.vented_pa = math.nan

    def _add(self, part: str, name: str, level: str, reason: str, **values: float) -> CheckResult:
        result = CheckResult(part, name, level, reason, {k: float(v) for k, v in values.items()})
        self.results.append(result)
        self.report(result)
        return result

    @property
    def failed(self) -> bool:
        return any(r.level == "FAIL" for r in self.results)

    def run(self) -> list[CheckResult]:
        try:
            answering = self.check_boards()
            streaming = self.check_rest(answering)
            if "pressure_controller" in streaming:
                self.check_pressure()
            if "cam_motor" in streaming:
                self.check_cam()
            self.check_drift(streaming)
        finally:
            self.session.stop_all()
        return self.results

    # ---- board ----------------------------------------------------------------------------------------
    def check_boards(self) -> list[str]:
        answering = []
        for node, port in self.rig.ports.items():
            identity = self.session.wait_identity(node, self.spec.identity_timeout_s)
            expected = node_kind(node)
            if identity is None:
                reason = self.session.stats(node).last_error or "no IDN"
                self._add("board", node, "FAIL", f"no answer on {port} ({reason})")
            elif identity.board != expected:
                self._add(
                    "board",
                    node,
                    "FAIL",
                    f"{port} answers as a {identity.board} board ({identity.name}), not {expected}: "
                    "the wrong port (run `airdamper boards --write`)",
                )
            else:
                answering.append(node)
                self._add(
                    "board", node, "PASS", f"{identity.board} {identity.name} {identity.firmware} on {port}"
                )
        return answering

    def check_rest(self, nodes: Sequence[str]) -> list[str]:
        """A few seconds at rest: each board's rate and losses, each LVDT's noise and travel."""
        self.session.stop_all()
        marks = {node: self.session.count(node) for node in nodes}
        reference = next((n for n in nodes if node_kind(n) == "pressure"), nodes[0] if nodes else None)
        if reference is None:
            return []
        with contextlib.suppress(SessionError):  # a silent reference board: its own check below says so
            self.session.wait_device_time(reference, self.spec.rest_s, self.spec.timeout_s, marks[reference])
        streaming = []
        for node in nodes:
            received = self.session.since(node, marks[node])
            if self._check_stream(node, received):
                streaming.append(node)
            if node_kind(node) == "lvdt" and node in streaming:
                self._check_lvdt(node, [r.sample for r in received])
        return streaming

    def _check_stream(self, node: str, received: Sequence[Received]) -> bool:
        if len(received) < 3:
            if node_kind(node) == "lvdt":
                self._add(
                    "lvdt",
                    node,
                    "FAIL",
                    f"no samples in {self.spec.rest_s:g} s, but the board answers IDN: the LVDT or its "
                    "conditioner is dead or unplugged",
                )
            else:
                self._add("board", f"{node} rate", "FAIL", f"streams no samples in {self.spec.rest_s:g} s")
            return False
        samples = [r.sample for r in received]
        t = device_seconds(samples)
        rate = (len(samples) - 1) / float(t[-1]) if t[-1] > 0 else math.nan
        commanded = self.rig.rates_hz.get(node, math.nan)
        gaps = int(np.sum((np.diff([s.seq for s in samples]) % 65536) - 1))
        error = rate / commanded - 1.0
        if not abs(error) <= self.spec.rate_tolerance:
            self._add(
                "board",
                f"{node} rate",
                "FAIL",
                f"{rate:.5g} Hz, commanded {commanded:g} Hz",
                rate_hz=rate,
                commanded_hz=commanded,
            )
        elif gaps:
            self._add(
                "board",
                f"{node} rate",
                "WARN",
                f"{rate:.5g} Hz as commanded, but {gaps} samples lost",
                rate_hz=rate,
                lost=gaps,
            )
        else:
            self._add(
                "board",
                f"{node} rate",
                "PASS",
                f"{rate:.5g} Hz (commanded {commanded:g} Hz), none lost",
                rate_hz=rate,
            )
        return True

    def _check_lvdt(self, node: str, samples: Sequence[Any]) -> None:
        counts = np.array([s.counts for s in samples if isinstance(s, LvdtSample)], dtype=float)
        calibration = self.rig.lvdt.get(node, LvdtCalibration())
        noise_m = float(counts.std()) * calibration.meters_per_count
        spec = self.spec
        travel = float(np.max(np.abs(counts))) / LVDT_COUNTS_LIMIT
        position_mm = 1e3 * calibration.to_meters(float(counts.mean()))
        if counts.std() == 0.0 and travel >= 2047 / 2048:
            self._add(
                "lvdt",
                f"{node} travel",
                "FAIL",
                f"reads {int(counts[0])} counts, the end of the ADC: core out of range or conditioner "
                "saturated",
                counts=counts[0],
            )
            return
        level = _level(travel, spec.travel_warn, spec.travel_fail)
        self._add(
            "lvdt",
            f"{node} travel",
            level,
            f"at {position_mm:.3f} mm, {100 * travel:.0f} % of the way to the end of travel",
            position_m=position_mm / 1e3,
            travel=travel,
        )
        if counts.std() == 0.0:
            self._add(
                "lvdt",
                f"{node} noise",
                "WARN",
                "not a single count of noise: an oversampled ADC needs some (docs/firmware.md, dither)",
            )
        else:
            level = _level(noise_m, spec.lvdt_noise_warn_m, spec.lvdt_noise_fail_m)
            self._add(
                "lvdt",
                f"{node} noise",
                level,
                f"{1e6 * noise_m:.1f} um rms at rest (spec {1e6 * spec.lvdt_noise_warn_m:g} um)",
                noise_m=noise_m,
            )

    # ---- pressure and valve ---------------------------------------------------------------------------
    def _pressures(self, samples: Sequence[Any]) -> np.ndarray:
        return np.array(
            [self.rig.transducer.to_pa(s.counts) for s in samples if isinstance(s, PressureSample)]
        )

    def check_pressure(self) -> None:
        """Vent, pulse the fill valve, vent back; then judge the vented reading, which only means
        something once the valve is shown to vent (a valve stuck closed leaves the tank where it was)."""
        node = "pressure_controller"
        mark = self.session.count(node)
        self.session.command(node, SetValve(-1.0))
        vented = self._wait_steady(node)
        self.vented_pa = vented
        pulse = self._fill_pulse(node)
        vents = self._vent_back(node, vented, pulse)
        zero = self._judge_vented(vented, valve_works=pulse.level == "PASS" and vents)
        self._observer(self.session.samples(node, mark), zero_off=zero == "FAIL")

    def _judge_vented(self, vented: float, valve_works: bool) -> str:
        """The vented reading's check; returns its level."""
        spec = self.spec
        offset = vented - self.rig.barometer_pa
        text = (
            f"vented reads {vented / 1e3:.2f} kPa, {offset / 1e3:+.2f} kPa from the barometer's "
            f"{self.rig.barometer_pa / 1e3:.2f} kPa (tolerance {spec.vented_fail_pa / 1e3:g} kPa)"
        )
        if not valve_works:
            return self._add(
                "pressure", "vented", "WARN", f"not judged: the valve did not work ({text})"
            ).level
        level = _level(abs(offset), spec.vented_warn_pa, spec.vented_fail_pa)
        advice = ": calibrate the transducer (airdamper calibrate pressure)" if level != "PASS" else ""
        return self._add("pressure", "vented", level, text + advice, offset_pa=offset).level

    def _wait_steady(self, node: str, max_s: float = 60.0) -> float:
        """Mean pressure [Pa] of the first 1 s that differs from the one before by < 100 Pa (at most
        ``max_s``)."""
        previous = math.nan
        for _ in range(int(max_s)):
            mean = float(np.mean(self._pressures(self.session.collect(node, 1.0, self.spec.timeout_s))))
            if abs(mean - previous) < 100.0:
                return mean
            previous = mean
        return previous

    def _fill_pulse(self, node: str) -> CheckResult:
        spec = self.spec
        self.session.command(node, Stop())
        self.session.wait_device_time(node, 0.3, spec.timeout_s)
        mark = self.session.count(node)
        self.session.command(node, SetValve(1.0))
        self.session.wait_device_time(node, spec.fill_pulse_s, spec.timeout_s)
        self.session.command(node, SetValve(0.0))
        self.session.wait_device_time(node, 0.6, spec.timeout_s)
        samples = [s for s in self.session.samples(node, mark) if isinstance(s, PressureSample)]
        t = device_seconds(samples)
        opened = [s.valve_command > 0 for s in samples]
        if not any(opened):
            return self._add("valve", "fill pulse", "FAIL", "the board never applied the fill command")
        last_open = max(i for i, o in enumerate(opened) if o)
        after = self._pressures(
            [s for s, ti in zip(samples, t, strict=True) if t[last_open] + 0.3 <= ti <= t[last_open] + 0.6]
        )
        start = self._pressures(samples[: max(1, opened.index(True))])
        rise = float(np.mean(after) - np.mean(start)) if after.size and start.size else math.nan
        predicted = predicted_rise_pa(self.rig.valve, float(np.mean(start)), samples)
        ratio = rise / predicted if predicted > 0 else math.nan
        low, high = spec.fill_ratio_range
        open_s = float(np.sum(np.diff(t)[np.array(opened[:-1])])) if len(t) > 1 else 0.0
        text = (
            f"a {open_s:.2f} s fill pulse raised the pressure by {rise / 1e3:.2f} kPa; the valve model "
            f"predicts {predicted / 1e3:.2f} kPa (x{ratio:.2f}, allowed x{low:g}..x{high:g})"
        )
        if low <= ratio <= high:
            return self._add("valve", "fill pulse", "PASS", text, rise_pa=rise, predicted_pa=predicted)
        why = (
            ": the valve does not open or the supply is off" if not ratio >= low else ": check the valve data"
        )
        return self._add("valve", "fill pulse", "FAIL", text + why, rise_pa=rise, predicted_pa=predicted)

    def _vent_back(self, node: str, vented: float, pulse: CheckResult) -> bool:
        """Vent until back within vent_back_pa of the vented reading; whether the vent was shown to work
        (it cannot be when the fill pulse raised nothing to vent)."""
        spec = self.spec
        self.session.command(node, SetValve(-1.0))
        waited, last = 0.0, math.nan
        try:
            while waited < spec.vent_back_s:
                last = float(np.mean(self._pressures(self.session.collect(node, 0.5, spec.timeout_s))))
                waited += 0.5
                if abs(last - vented) <= spec.vent_back_pa:
                    break
        finally:
            self.session.command(node, Stop())
        rise = pulse.values.get("rise_pa", math.nan)
        if not rise > 2.0 * spec.vent_back_pa:
            self._add("valve", "vent", "WARN", "not checked: the fill pulse raised no pressure to vent")
            return False
        if abs(last - vented) <= spec.vent_back_pa:
            self._add(
                "valve",
                "vent",
                "PASS",
                f"back within {spec.vent_back_pa / 1e3:g} kPa of vented in {waited:.1f} s",
            )
            return True
        self._add(
            "valve",
            "vent",
            "FAIL",
            f"still {(last - vented) / 1e3:+.2f} kPa from vented after {spec.vent_back_s:g} s of venting",
        )
        return False

    def _observer(self, samples: Sequence[Any], zero_off: bool) -> None:
        """Replay the valve tests through the safety observer: every reading must be explained. With the
        transducer's zero off (the vented check FAILed) a reading below the atmosphere cannot be explained
        by any tank, so unexplained readings are then a WARN, not judged: calibrate and check again."""
        readings = [s for s in samples if isinstance(s, PressureSample)]
        if len(readings) < 2:
            return
        bounds = TankPressureBounds(self.rig.valve, self.rig.limits)
        t = device_seconds(readings)
        unexplained = []
        for i, sample in enumerate(readings):
            p = self.rig.transducer.to_pa(sample.counts)
            if i == 0:
                bounds.seed(p)
                continue
            bounds.predict(float(t[i] - t[i - 1]), (readings[i - 1].valve_command,))
            if bounds.explains(p):
                bounds.correct(p)
            else:
                unexplained.append((float(t[i]), p, bounds.low_pa, bounds.high_pa))
                bounds.seed(p)
        if unexplained:
            at, p, lo, hi = unexplained[0]
            what = (
                f"{len(unexplained)} readings the valve and tank cannot explain, first {p / 1e3:.1f} kPa "
                f"outside [{lo / 1e3:.1f}, {hi / 1e3:.1f}] kPa at {at:.2f} s"
            )
            if zero_off:
                text = f"not judged while the transducer's zero is off ({what}): calibrate, then check again"
                self._add("pressure", "safety observer", "WARN", text, unexplained=len(unexplained))
            else:
                text = f"{what}: transducer, valve or supply"
                self._add("pressure", "safety observer", "FAIL", text, unexplained=len(unexplained))
        else:
            self._add(
                "pressure",
                "safety observer",
                "PASS",
                f"explains all {len(readings)} readings of the valve tests",
            )

    # ---- cam ------------------------------------------------------------------------------------------
    def check_cam(self) -> None:
        node, spec = "cam_motor", self.spec
        self.session.command(node, SetSpeed(spec.cam_speed_hz))
        self.session.wait_device_time(node, spec.cam_spin_up_s, spec.timeout_s)
        samples = [
            s
            for s in self.session.collect(node, spec.cam_measure_s, spec.timeout_s)
            if isinstance(s, CamSample)
        ]
        speed_hz = float(np.mean([s.speed_rad_s for s in samples])) / (2 * math.pi)
        angle_hz = angle_rate_hz(samples)
        worst = max(abs(speed_hz / spec.cam_speed_hz - 1), abs(angle_hz / spec.cam_speed_hz - 1))
        text = f"commanded {spec.cam_speed_hz:g} Hz: encoder speed {speed_hz:.4f} Hz, angle {angle_hz:.4f} Hz"
        if worst <= spec.cam_tolerance:
            self._add(
                "cam", "speed", "PASS", f"{text} (within {100 * spec.cam_tolerance:g} %)", speed_hz=speed_hz
            )
        else:
            why = ": the motor does not turn" if abs(speed_hz) < 0.1 * spec.cam_speed_hz else ""
            self._add(
                "cam",
                "speed",
                "FAIL",
                f"{text}, more than {100 * spec.cam_tolerance:g} % off{why}",
                speed_hz=speed_hz,
            )
        self.session.command(node, Stop())
        self.session.wait_device_time(node, spec.stop_s, spec.timeout_s)
        last = [s for s in self.session.collect(node, 0.3, spec.timeout_s) if isinstance(s, CamSample)]
        still = abs(float(np.mean([s.speed_rad_s for s in last]))) / (2 * math.pi)
        if still <= spec.stop_fraction * spec.cam_speed_hz:
            self._add("cam", "stop", "PASS", f"{still:.3f} Hz {spec.stop_s:g} s after STOP")
        else:
            self._add("cam", "stop", "FAIL", f"still turning at {still:.3f} Hz {spec.stop_s:g} s after STOP")

    # ---- clocks ---------------------------------------------------------------------------------------
    def check_drift(self, nodes: Sequence[str]) -> None:
        spec = self.spec
        for node in nodes:
            port = self.rig.ports[node]
            if self.clock_pairs is not None:
                pairs = list(self.clock_pairs(port))
                source = "the sim's clock pairs"
            else:
                pairs = [(r.sample.device_time_us, r.receipt_s) for r in self.session.since(node)]
                source = "receipt times"
            drift = clock_drift_ppm(pairs)
            if drift is None:
                self._add("board", f"{node} clock", "WARN", f"drift not measured (too few {source})")
                continue
            ppm, std = drift
            level = _level(abs(ppm), spec.drift_warn_ppm, spec.drift_fail_ppm)
            self._add(
                "board",
                f"{node} clock",
                level,
                f"device clock {ppm:+.0f} +/- {std:.0f} ppm against the host's (from {source}; spec "
                f"{spec.drift_warn_ppm:g} ppm)",
                drift_ppm=ppm,
            )


def _level(value: float, warn: float, fail: float) -> str:
    return "FAIL" if value > fail else "WARN" if value > warn else "PASS"


def predicted_rise_pa(valve: ValveModel, start_pa: float, samples: Sequence[PressureSample]) -> float:
    """The pressure rise [Pa] the valve model predicts for the commands the board applied at ``samples``
    (each held until the next), nominal conductance, adiabatic into the tanks (their fast response)."""
    t = device_seconds(samples)
    p = start_pa
    for i in range(len(samples) - 1):
        command = samples[i].valve_command
        if command == 0.0:
            continue
        _, fast = valve.pressure_rate_bounds_pa_s(p, command, (1.0, 1.0))
        p += fast * float(t[i + 1] - t[i])
    return p - start_pa


def angle_rate_hz(samples: Sequence[CamSample]) -> float:
    """Revolutions per second of device time from the unwrapped encoder angle."""
    if len(samples) < 2:
        return math.nan
    angle = np.unwrap([s.angle_rad for s in samples])
    t = device_seconds(samples)
    return float((angle[-1] - angle[0]) / (2 * math.pi) / t[-1]) if t[-1] > 0 else math.nan


def clock_drift_ppm(pairs: Sequence[tuple[int, float]], bucket_s: float = 1.0) -> tuple[float, float] | None:
    """(drift, its std) [ppm] of a device clock against the host's from (device counter [us], host time
    [s]) pairs: a line through the lower envelope (the least-delayed pair of each ``bucket_s`` of device
    time). Positive: the host's clock gains on the device's (the device runs slow). None: under 3 buckets."""
    if len(pairs) < 3:
        return None
    raw = np.array([d for d, _ in pairs], dtype=np.int64)
    device = np.concatenate(([0.0], np.cumsum(np.diff(raw) % (1 << 32)) * 1e-6))
    offset = np.array([h for _, h in pairs]) - device
    buckets = np.floor(device / bucket_s)
    xs, ys = [], []
    for b in np.unique(buckets):
        sel = buckets == b
        i = int(np.argmin(offset[sel]))
        xs.append(float(device[sel][i]))
        ys.append(float(offset[sel][i]))
    if len(xs) < 3:
        return None
    (slope, _), cov = np.polyfit(xs, ys, 1, cov=True)
    return 1e6 * float(slope), 1e6 * math.sqrt(max(float(cov[0, 0]), 0.0))


def summary_line(results: Sequence[CheckResult]) -> str:
    counts = {level: sum(r.level == level for r in results) for level in LEVELS}
    return f"{counts['PASS']} PASS, {counts['WARN']} WARN, {counts['FAIL']} FAIL"
