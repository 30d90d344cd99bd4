"""sim_plant: the simulated rig (airdamper_rig.sim) exposed as four emulated serial boards, /clock and truth.

Stepping, pacing and the backlog hold are :class:`airdamper_rig.sim.stepping.SimStepper`; this node ticks it
on the steady clock and publishes what it yields.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, TimeReference

from airdamper_rig.contract import CLOCK, GROUND_TRUTH_NAMES, SIM_BOARD_CLOCK, SIM_GROUND_TRUTH, stamp_parts
from airdamper_rig.devices import firmware
from airdamper_rig.devices.firmware import FirmwareUnavailableError
from airdamper_rig.nodes.diagnostics import Diagnostics
from airdamper_rig.nodes.executors import spin
from airdamper_rig.nodes.node_parameters import (
    DeclaredParameters,
    declare_parameters,
    declare_rig_geometry,
    guard_parameter_sets,
)
from airdamper_rig.nodes.qos import qos_profile
from airdamper_rig.nodes.rclpy_adapter import RCLError
from airdamper_rig.sim.boards import SimBoard
from airdamper_rig.sim.firmware_boards import (
    FIRMWARE_PARAMETERS,
    FirmwareBoardsConfig,
    open_sim_boards,
    parse_firmware_boards,
)
from airdamper_rig.sim.rig import (
    FAULT_PARAMETERS,
    FIXTURE_PARAMETERS,
    SIM_PARAMETERS,
    Faults,
    Fixtures,
    GroundTruth,
    SimConfig,
    SimRig,
    sim_config_for,
)
from airdamper_rig.sim.stepping import RUN_PARAMETERS, SimRunConfig, SimStepper

BOARD_CLOCK_PERIOD_S = 0.25  # plant time between two /sim/board_clock pairs of each board [s]


class SimPlant(Node):
    """Node ``sim_plant``."""

    def __init__(self, cli_args: list[str] | None = None) -> None:
        super().__init__("sim_plant", cli_args=cli_args)
        guard_parameter_sets(self)
        # the shared /** geometry stays nominal; plant.<name> (default: the /** value) is the rig simulated
        config = declare_parameters(self, SIM_PARAMETERS, sim_config_for(declare_rig_geometry(self)))
        self.run = DeclaredParameters(self, RUN_PARAMETERS, SimRunConfig(), on_change=self._on_run_change)
        # start-up faults are allowed; bad values stop here, before any pty is made
        self.faults = DeclaredParameters(self, FAULT_PARAMETERS, Faults(), on_change=self._on_faults)
        self.fixtures = DeclaredParameters(self, FIXTURE_PARAMETERS, Fixtures(), on_change=self._on_fixtures)
        firmware = declare_parameters(self, FIRMWARE_PARAMETERS, FirmwareBoardsConfig())
        boards = self._open_boards(config, self.run.config.device_dir, firmware.firmware_boards)
        self.rig = SimRig(config, boards)
        self.rig.set_faults(self.faults.config)
        self.rig.set_fixtures(self.fixtures.config)
        self.stepper = SimStepper(self.rig, self.run.config)
        self.clock_pub = self.create_publisher(ClockMsg, CLOCK.name, qos_profile(CLOCK.qos))
        self.truth_pub = self.create_publisher(
            JointState, SIM_GROUND_TRUTH.name, qos_profile(SIM_GROUND_TRUTH.qos)
        )
        # one message of each kind, refilled per sample (publish copies it)
        self._truth_msg = JointState(name=list(GROUND_TRUTH_NAMES))
        self._clock_msg = ClockMsg()
        self.board_clock_pub = self.create_publisher(
            TimeReference, SIM_BOARD_CLOCK.name, qos_profile(SIM_BOARD_CLOCK.qos)
        )
        self._next_board_clock_s = 0.0  # plant time of the next /sim/board_clock pairs [s]
        self.diagnostics = Diagnostics(self, hardware_id="sim_plant")
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.run.config.tick_period_s, self._tick, clock=steady)
        for name, board in boards.items():
            self.get_logger().info(f"board {name} on {board.port} ({type(board).__name__})")
        self.get_logger().info(f"sim_plant up: model {config.plant.model}, seed {config.seed}")

    @staticmethod
    def _open_boards(config: SimConfig, device_dir: str, firmware_boards: str) -> dict[str, SimBoard]:
        try:
            if parse_firmware_boards(firmware_boards):
                firmware.build()  # incremental: the images the harnesses run are those of this checkout
            return open_sim_boards(config, Path(device_dir) if device_dir else None, firmware_boards)
        except FirmwareUnavailableError as exc:
            raise ValueError(f"firmware_boards: {exc}") from exc
        except OSError as exc:
            raise ValueError(f"device_dir {device_dir!r}: cannot create the board links: {exc}") from exc

    def _on_run_change(self, config: SimRunConfig, names: set[str]) -> None:
        self.stepper.configure(config)

    def _on_faults(self, faults: Faults, names: set[str]) -> None:
        self.rig.set_faults(faults)
        self.get_logger().warning(f"faults now: {self.rig.faults}")

    def _on_fixtures(self, fixtures: Fixtures, names: set[str]) -> None:
        self.rig.set_fixtures(fixtures)
        self.get_logger().info(f"fixtures now: {fixtures}")

    # ---- the loop -------------------------------------------------------------------------------------
    def _tick(self) -> None:
        try:
            self._advance()
        except RCLError:
            if self.context.ok():
                raise  # shutting down (Ctrl-C mid-tick) is the only expected publish failure

    def _advance(self) -> None:
        wall_s = time.monotonic()
        publish_clock = self.run.config.publish_clock
        # volatile: while no one subscribes there is nothing to keep, so none is even computed
        self.rig.ground_truth_wanted = self.truth_pub.get_subscription_count() > 0
        for step in self.stepper.advance(wall_s):
            self._publish_truth(step.truth)
            if step.clock and publish_clock:
                clock = self._clock_msg.clock
                clock.sec, clock.nanosec = stamp_parts(step.t_s)
                self.clock_pub.publish(self._clock_msg)
            if step.advanced and step.t_s >= self._next_board_clock_s:
                self._publish_board_clocks(step.t_s)
        status = self.stepper.status(wall_s)
        if status is not None:
            self.diagnostics.set(status.level, status.message, **status.values)

    def _publish_board_clocks(self, t_s: float) -> None:
        """Each emulated board's counter at plant time ``t_s`` (the step just taken), BOARD_CLOCK_PERIOD_S
        apart: the board nodes map device time to sim time through these exact pairs."""
        self._next_board_clock_s = (math.floor(t_s / BOARD_CLOCK_PERIOD_S) + 1) * BOARD_CLOCK_PERIOD_S
        msg = TimeReference()
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_parts(t_s)
        for port, counter_us in self.rig.board_counters():
            msg.time_ref.sec, msg.time_ref.nanosec = divmod(counter_us, 1_000_000)
            msg.time_ref.nanosec *= 1000
            msg.source = port
            self.board_clock_pub.publish(msg)

    def _publish_truth(self, samples: list[GroundTruth]) -> None:
        """The step's ground-truth samples (none while no one subscribes: ``_advance``)."""
        msg = self._truth_msg
        stamp = msg.header.stamp
        for sample in samples:
            stamp.sec, stamp.nanosec = stamp_parts(sample.t_s)
            msg.position = sample.positions
            msg.velocity = sample.velocities
            self.truth_pub.publish(msg)

    def close(self) -> None:
        self.rig.close()


def main(args: list[str] | None = None) -> int:
    return spin(SimPlant, args)


if __name__ == "__main__":
    raise SystemExit(main())
