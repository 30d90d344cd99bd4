"""The bag of one experiment: a ``bag_recorder`` process on the run's topics, started, watched, stopped."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from airdamper_rig import contract

if TYPE_CHECKING:
    from airdamper_rig.rosclient import RosClient

RECORDER_NODE = "sweep_recorder"
RECORDER_START_TIMEOUT_S = 30.0  # the recorder process's start to its subscriptions, on a loaded machine [s]
RECORDED_TOPICS = tuple(
    t.name
    for t in (
        contract.LVDT_BASE,
        contract.LVDT_SPRUNG,
        contract.CAM_JOINT_STATE,
        contract.DAMPER_PRESSURE,
        contract.DAMPER_PRESSURE_SETPOINT,
        contract.DAMPER_VALVE_COMMAND,
        contract.DAMPER_ZETA_A,
        contract.DAMPER_K,
        contract.TRANSMISSIBILITY_POINT,
        contract.TRANSMISSIBILITY_CURVE,
        contract.TRANSMISSIBILITY_DWELL,
        contract.SIM_GROUND_TRUTH,
        contract.CLOCK,
        contract.DIAGNOSTICS,
    )
)


class RunRecorder:
    """``bag_recorder`` as ``sweep_recorder`` writing ``out/bag`` (its output in ``out/recorder.log``)."""

    def __init__(self, out: Path, sim_time: bool) -> None:
        self.out, self.sim_time = out, sim_time
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        """Start the process; ValueError when the bag folder exists already."""
        from airdamper_rig.bringup.ament import resolve_executable

        bag = self.out / "bag"
        recorder = resolve_executable("bag_recorder")
        topics = "[" + ",".join(f"'{t}'" for t in RECORDED_TOPICS) + "]"
        cmd = [
            *recorder.argv,
            "--ros-args",
            "-r",
            f"__node:={RECORDER_NODE}",
            "-p",
            f"output:={bag}",
            "-p",
            f"topics:={topics}",
            "-p",
            f"use_sim_time:={'true' if self.sim_time else 'false'}",
        ]
        if bag.exists():
            raise ValueError(f"{bag} exists already: choose a new --out folder or remove it")
        print(f"recording to {bag}", file=sys.stderr)
        with open(self.out / "recorder.log", "wb") as log:
            self.process = subprocess.Popen(
                cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=recorder.environment()
            )

    def wait_until_listening(self, client: RosClient) -> None:
        """Return once the recorder subscribes to every recorded topic, so the bag holds the whole run (on a
        loaded machine the recorder can take seconds to start, and the first dwell was lost)."""
        try:
            client.wait_for_subscriber(RECORDER_NODE, RECORDED_TOPICS, RECORDER_START_TIMEOUT_S)
        except TimeoutError as exc:
            raise RuntimeError(f"bag recorder not ready: {exc} (see {self.out / 'recorder.log'})") from None

    def check(self) -> None:
        """RuntimeError when the recorder exited; with AIRDAMPER_NET, NetError when it is off the profile."""
        from airdamper_rig.net.guard import check_started_process

        if self.process is None:
            return
        if self.process.poll() is not None:
            raise RuntimeError(
                f"the bag recorder exited with code {self.process.returncode} "
                f"(see {self.out / 'recorder.log'})"
            )
        check_started_process(self.process.pid, RECORDER_NODE)

    def stop(self) -> None:
        """SIGINT (the recorder closes the bag), then kill after 15 s."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGINT)
        try:
            self.process.wait(15)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(5)
