"""sim_plant: the simulated rig (airdamper_rig.sim) exposed as four emulated serial boards, /clock and truth.

Every tick of wall time (steady clock) it advances the plant by wall time x ``real_time_factor`` (held while a
connected host leaves more than ``max_backlog_lines`` frames unread; never skipping samples), in sub-chunks
of 1 / ``clock_rate_hz`` of plant time (at most 10 per tick), publishing /clock and /sim/ground_truth as
it goes.
"""

from __future__ import annotations

import time
from pathlib import Path

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from airdamper_rig.model.plant import MODELS, PlantConfig
from airdamper_rig.model.pneumatics import DM3_PER_S_BAR_IN_SI
from airdamper_rig.model.sensors import PRESSURE_FAILURES, LvdtSensorConfig, PressureSensorConfig
from airdamper_rig.nodes.common import (
    Diagnostics,
    declare,
    declare_rig_geometry,
    reject_non_finite,
    spin,
    stamp_msg,
)
from airdamper_rig.sim.pacing import Pacer
from airdamper_rig.sim.rig import (
    BOARD_NAMES,
    GROUND_TRUTH_NAMES,
    LVDT_DROPOUTS,
    PLANT_QUANTUM_S,
    Faults,
    GroundTruth,
    SimConfig,
    SimRig,
    open_boards,
)

MAX_CLOCKS_PER_TICK = 10
FAULT_PARAMETERS = {
    "fault_lvdt_dropout": "lvdt_dropout",
    "fault_valve_stuck": "valve_stuck",
    "fault_pressure_sensor": "pressure_sensor",
    "fault_serial_garbage": "serial_garbage",
    "fault_motor_stall": "motor_stall",
}


class SimPlant(Node):
    """Node ``sim_plant``."""

    def __init__(self) -> None:
        super().__init__("sim_plant")
        config, device_dir, tick_s = self._declare_config()
        self.real_time_factor = declare(
            self, "real_time_factor", 1.0, "plant seconds per wall second", minimum=0.01, maximum=1000.0
        )
        self.publish_clock = declare(self, "publish_clock", True, "publish plant time on /clock")
        self.clock_rate_hz = declare(
            self, "clock_rate_hz", 100.0, "/clock messages per plant second", minimum=1.0, maximum=1000.0
        )
        self.max_backlog_lines = declare(
            self,
            "max_backlog_lines",
            500,
            "hold the plant while a connected host leaves more frames than this unread on a board",
            minimum=10,
            maximum=10000,
        )
        self._declare_faults()
        faults = self._faults_with([])  # start-up faults are allowed; bad values stop here, before any pty
        boards = self._open_boards(config, device_dir)
        self.rig = SimRig(config, boards)
        self.rig.set_faults(faults)
        self.pacer = Pacer(
            self.real_time_factor, max_chunk_s=max(0.05, 20.0 * tick_s) * self.real_time_factor
        )
        self.add_on_set_parameters_callback(self._validate)
        reject_non_finite(self)
        self.add_post_set_parameters_callback(self._apply)
        self.clock_pub = self.create_publisher(ClockMsg, "/clock", 10)
        self.truth_pub = self.create_publisher(JointState, "/sim/ground_truth", 100)
        self.diagnostics = Diagnostics(self, hardware_id="sim_plant")
        self._rate_window = (time.monotonic(), 0.0)
        self.achieved_rtf = 0.0
        self.create_timer(tick_s, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        for name, board in boards.items():
            self.get_logger().info(f"board {name} on {board.port}")
        self.get_logger().info(f"sim_plant up: model {config.plant.model}, seed {config.seed}")

    # ---- parameters -----------------------------------------------------------------------------------
    def _declare_config(self) -> tuple[SimConfig, str, float]:
        geometry = declare_rig_geometry(self)

        def ro(name: str, default: float, description: str, lo: float, hi: float) -> float:
            return declare(self, name, default, description, minimum=lo, maximum=hi, read_only=True)

        model = declare(self, "model", "physical", f"plant model: {' | '.join(MODELS)}", read_only=True)
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        seed = declare(
            self,
            "seed",
            0,
            "seed of all sensor noise and clock drifts",
            minimum=0,
            maximum=2**31 - 1,
            read_only=True,
        )
        device_dir = declare(
            self,
            "device_dir",
            "",
            "folder for the stable board links <device_dir>/<board> ('' = none)",
            read_only=True,
        )
        tick_s = ro("tick_period_s", 0.01, "wall time between plant ticks [s]", 0.001, 0.1)
        plant = PlantConfig(
            geometry=geometry,
            model=model,
            eccentricity_m=ro("eccentricity_m", 1.5e-3, "cam eccentricity U [m]", 1e-6, 0.02),
            motor_time_constant_s=ro("motor_time_constant_s", 0.3, "cam motor speed lag [s]", 0.001, 10.0),
            supply_pressure_pa=ro("supply_pressure_pa", 7.0e5, "fill valve supply [Pa abs]", 1.1e5, 1.0e6),
            atmospheric_pressure_pa=ro("atmospheric_pressure_pa", 101325.0, "vent side [Pa abs]", 5e4, 1.2e5),
            air_temperature_k=ro(
                "air_temperature_k", 293.15, "air, wall and supply temperature [K]", 200.0, 400.0
            ),
            fill_conductance_m3_per_s_pa=ro(
                "fill_conductance_m3_per_s_pa",
                0.1 * DM3_PER_S_BAR_IN_SI,
                "ISO 6358 sonic conductance C of the fill path [m^3/(s Pa)] (1e-8 = 1 dm^3/(s bar))",
                0.0,
                1e-7,
            ),
            vent_conductance_m3_per_s_pa=ro(
                "vent_conductance_m3_per_s_pa",
                0.1 * DM3_PER_S_BAR_IN_SI,
                "ISO 6358 sonic conductance C of the vent path [m^3/(s Pa)]",
                0.0,
                1e-7,
            ),
            critical_pressure_ratio=ro(
                "critical_pressure_ratio", 0.3, "ISO 6358 critical ratio b [-]", 0.0, 0.99
            ),
            thermal_time_constant_s=ro(
                "thermal_time_constant_s",
                40.0,
                "tank heat exchange time constant [s] (0 = tanks at T0)",
                0.0,
                1e4,
            ),
        )
        lvdt = {
            "noise_rms_m": ro("lvdt_noise_rms_m", 7e-6, "LVDT white noise [m rms]", 0.0, 1e-3),
            "bandwidth_hz": ro(
                "lvdt_bandwidth_hz", 250.0, "LVDT first-order bandwidth [Hz] (0 = ideal)", 0.0, 1e4
            ),
            "nonlinearity_fs": ro(
                "lvdt_nonlinearity_fs", 0.0025, "LVDT nonlinearity [fraction of FS]", 0.0, 0.05
            ),
        }
        config = SimConfig(
            plant=plant,
            initial_pressure_pa=ro("initial_pressure_pa", 2.0e5, "initial air pressure [Pa abs]", 1e4, 1e6),
            seed=seed,
            lvdt_base=LvdtSensorConfig(
                **lvdt, offset_m=ro("lvdt_base_offset_m", 0.0, "offset [m]", -0.025, 0.025)
            ),
            lvdt_sprung=LvdtSensorConfig(
                **lvdt, offset_m=ro("lvdt_sprung_offset_m", 0.0, "offset [m]", -0.025, 0.025)
            ),
            pressure=PressureSensorConfig(
                noise_rms_pa=ro("pressure_noise_rms_pa", 250.0, "transducer white noise [Pa rms]", 0.0, 1e5),
                offset_pa=ro("pressure_offset_pa", 0.0, "transducer offset [Pa]", -1e5, 1e5),
                full_scale_pa=ro("pressure_full_scale_pa", 1.0e6, "transducer full scale [Pa abs]", 1e5, 2e6),
            ),
            lvdt_clock_drift_ppm=ro(
                "lvdt_clock_drift_ppm", 30.0, "max |drift| of each LVDT board clock [ppm]", 0.0, 1000.0
            ),
            lvdt_sample_rate_hz=ro(
                "lvdt_sample_rate_hz", 500.0, "LVDT boards' boot sample rate [Hz]", 1.0, 2000.0
            ),
            cam_sample_rate_hz=ro(
                "cam_sample_rate_hz", 100.0, "cam board boot sample rate [Hz]", 1.0, 2000.0
            ),
            pressure_sample_rate_hz=ro(
                "pressure_sample_rate_hz", 100.0, "pressure board boot rate [Hz]", 1.0, 2000.0
            ),
            ground_truth_rate_hz=ro(
                "ground_truth_rate_hz", 100.0, "/sim/ground_truth per plant second", 1.0, 2000.0
            ),
            garbage_probability=ro(
                "garbage_probability", 0.05, "garbage fault: chance per frame", 0.001, 1.0
            ),
        )
        return config, device_dir, tick_s

    def _declare_faults(self) -> None:
        declare(
            self, "fault_lvdt_dropout", "", f"LVDT signal lost: {' | '.join(repr(v) for v in LVDT_DROPOUTS)}"
        )
        declare(self, "fault_valve_stuck", False, "valve frozen at its current opening")
        declare(
            self,
            "fault_pressure_sensor",
            "",
            f"pressure sensor failure: {' | '.join(repr(v) for v in PRESSURE_FAILURES)}",
        )
        declare(
            self, "fault_serial_garbage", "", f"random bytes on boards: 'all' or comma list of {BOARD_NAMES}"
        )
        declare(self, "fault_motor_stall", False, "cam motor jammed (speed falls to 0)")

    def _faults_with(self, parameters: list[Parameter]) -> Faults:
        values = {field: self.get_parameter(name).value for name, field in FAULT_PARAMETERS.items()}
        for p in parameters:
            if p.name in FAULT_PARAMETERS:
                values[FAULT_PARAMETERS[p.name]] = p.value
        return Faults(**values)

    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        try:
            self._faults_with(parameters)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, parameters: list[Parameter]) -> None:
        names = {p.name for p in parameters}
        if names & set(FAULT_PARAMETERS):
            self.rig.set_faults(self._faults_with([]))
            self.get_logger().warning(f"faults now: {self.rig.faults}")
        if "real_time_factor" in names:
            self.real_time_factor = self.get_parameter("real_time_factor").value
            self.pacer.set_real_time_factor(self.real_time_factor)
            self.pacer.max_chunk_s = max(0.05, 20.0 * self.timer_period_s) * self.real_time_factor
        self.publish_clock = self.get_parameter("publish_clock").value
        self.clock_rate_hz = self.get_parameter("clock_rate_hz").value
        self.max_backlog_lines = self.get_parameter("max_backlog_lines").value

    @property
    def timer_period_s(self) -> float:
        return self.get_parameter("tick_period_s").value

    def _open_boards(self, config: SimConfig, device_dir: str) -> dict:
        try:
            return open_boards(config, Path(device_dir) if device_dir else None)
        except OSError as exc:
            raise ValueError(f"device_dir {device_dir!r}: cannot create the board links: {exc}") from exc

    # ---- the loop -------------------------------------------------------------------------------------
    def _tick(self) -> None:
        try:
            self._advance()
        except _rclpy.RCLError:
            if self.context.ok():
                raise  # shutting down (Ctrl-C mid-tick) is the only expected publish failure

    def _advance(self) -> None:
        hold = self.rig.host_backlog_lines() > self.max_backlog_lines
        if hold:
            self.rig.service()
        dt = self.pacer.chunk(time.monotonic(), self.rig.t_s, hold)
        sub = max(1.0 / self.clock_rate_hz, dt / MAX_CLOCKS_PER_TICK, PLANT_QUANTUM_S)
        target = self.rig.t_s + dt
        while target - self.rig.t_s >= 0.5 * PLANT_QUANTUM_S:
            before = self.rig.t_s
            self._publish_truth(self.rig.step(min(sub, target - before)))
            if self.rig.t_s == before:
                break
            if self.publish_clock:
                self.clock_pub.publish(ClockMsg(clock=stamp_msg(self.rig.t_s)))
        self._update_diagnostics()

    def _publish_truth(self, samples: list[GroundTruth]) -> None:
        for sample in samples:
            msg = JointState(
                name=list(GROUND_TRUTH_NAMES),
                position=list(sample.positions),
                velocity=list(sample.velocities),
            )
            msg.header.stamp = stamp_msg(sample.t_s)
            self.truth_pub.publish(msg)

    def _update_diagnostics(self) -> None:
        wall0, plant0 = self._rate_window
        now = time.monotonic()
        if now - wall0 < 1.0:
            return
        self.achieved_rtf = (self.rig.t_s - plant0) / (now - wall0)
        self._rate_window = (now, self.rig.t_s)
        faults = {k: v for k, v in vars(self.rig.faults).items() if v}
        level, message = "OK", "running"
        if self.pacer.held:
            level, message = "WARN", "held: a connected host is not reading its board"
        elif faults:
            level, message = "WARN", f"faults injected: {faults}"
        elif self.achieved_rtf < 0.8 * self.real_time_factor:
            level, message = "WARN", f"slower than real_time_factor ({self.achieved_rtf:.3g}x)"
        self.diagnostics.set(
            level,
            message,
            plant_time_s=self.rig.t_s,
            achieved_real_time_factor=self.achieved_rtf,
            backlog_lines=self.rig.host_backlog_lines(),
            rebases=self.pacer.rebases,
            operating_pressure_pa=self.rig.operating_pressure_pa(),
            integrator_restarts=self.rig.horizon.restarts,
            **{f"samples_{k}": v for k, v in self.rig.samples_emitted.items()},
        )

    def close(self) -> None:
        self.rig.close()


def main(args: list[str] | None = None) -> int:
    return spin(SimPlant, args)


if __name__ == "__main__":
    raise SystemExit(main())
