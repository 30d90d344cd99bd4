"""The cam motor's speed setpoint (pure): the excitation frequency ramped on the node clock."""

from __future__ import annotations

from dataclasses import dataclass, field

from airdamper_rig.control.cam_supervision import StallLimits
from airdamper_rig.control.filters import RateLimiter
from airdamper_rig.model.geometry import check_positive
from airdamper_rig.parameters import ParameterSpec, ParameterTable


@dataclass(frozen=True)
class CamMotorConfig:
    """What the cam_motor node drives: target, limit and ramp of the excitation frequency [Hz]."""

    max_excitation_hz: float = 6.0
    excitation_hz: float = 0.0
    ramp_hz_per_s: float = 5.0  # fast: a sweep step is over in well under a cycle (docs/estimator.md)
    sample_rate_hz: float = 100.0
    control_rate_hz: float = 20.0
    stall: StallLimits = field(default_factory=StallLimits)

    def __post_init__(self) -> None:
        for name in ("ramp_hz_per_s", "sample_rate_hz", "control_rate_hz"):
            check_positive(name, getattr(self, name))
        if not 0.0 <= self.excitation_hz <= self.max_excitation_hz:
            raise ValueError(
                f"excitation_hz must be in [0, max_excitation_hz = {self.max_excitation_hz}], "
                f"got {self.excitation_hz!r}"
            )


CAM_MOTOR_PARAMETERS = ParameterTable(
    [
        ParameterSpec(
            "max_excitation_hz", "highest excitation frequency the rig allows [Hz]", 0.0, 20.0, read_only=True
        ),
        ParameterSpec(
            "excitation_hz", "commanded excitation (cam) frequency [Hz]; 0 stops", 0.0, "max_excitation_hz"
        ),
        ParameterSpec("ramp_hz_per_s", "how fast the cam frequency may change [Hz/s]", 0.01, 20.0),
        ParameterSpec("sample_rate_hz", "encoder feedback rate [Hz]", 1.0, 1000.0, read_only=True),
        ParameterSpec("control_rate_hz", "ramp update rate [Hz, node clock]", 1.0, 200.0, read_only=True),
        ParameterSpec(
            "stall_timeout_s",
            "measured speed below half the command for this long [s] is a stall: motor stopped, ERROR",
            0.1,
            60.0,
            read_only=True,
            fields=("stall.timeout_s",),
        ),
    ]
)


class CamSpeed:
    """The speed setpoint [Hz]: moves towards the target at ``ramp_hz_per_s`` of node time."""

    def __init__(self, ramp_hz_per_s: float) -> None:
        self.ramp = RateLimiter(ramp_hz_per_s)
        self.sent_hz: float | None = None  # the last speed sent to the board
        self._last_s: float | None = None

    def idle(self, now_s: float | None) -> None:
        """A tick while the motor may not be driven (inactive, no clock yet): time passes, speed holds."""
        self._last_s = now_s

    def update(self, target_hz: float, now_s: float) -> tuple[float, bool]:
        """The ramped speed at ``now_s`` and whether it differs from what was last sent (then it is sent)."""
        dt_s = 0.0 if self._last_s is None else max(0.0, now_s - self._last_s)
        self._last_s = now_s
        speed = self.ramp.step(target_hz, dt_s)
        changed = speed != self.sent_hz
        self.sent_hz = speed
        return speed, changed

    def stop(self) -> None:
        """Stopped at once (no ramp down): the board has been told STOP."""
        self.ramp.value = 0.0
        self.sent_hz = 0.0
