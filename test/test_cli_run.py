"""`airdamper run`: resolved like ``ros2 run``, arguments passed through verbatim, the node is the process."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest
from conftest import VENV_BIN, wait_until

AIRDAMPER = str(VENV_BIN / "airdamper")


def airdamper(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([AIRDAMPER, *args], capture_output=True, text=True, timeout=60, env=env)


def test_which_resolves_installed_entry_points() -> None:
    env = {k: v for k, v in os.environ.items() if k != "AMENT_PREFIX_PATH"}
    args = ("run", "--which", "airdamper_rig", "lvdt_publisher", "--ros-args", "-r", "__node:=x")
    done = airdamper(*args, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"venv: {VENV_BIN / 'lvdt_publisher'} --ros-args -r __node:=x"


def test_unknown_executable_and_usage() -> None:
    unknown = airdamper("run", "no_such_node")
    assert unknown.returncode == 2
    assert "no executable 'no_such_node'" in unknown.stderr and "sim_plant" in unknown.stderr
    assert "Traceback" not in unknown.stderr
    usage = airdamper("run")
    assert usage.returncode == 2 and "usage: airdamper run" in usage.stderr
    assert airdamper("run", "--help").returncode == 0


def test_exit_code_and_arguments_pass_through() -> None:
    """The executed program gets the arguments verbatim (here the CLI itself, refusing a bad option)."""
    done = airdamper("run", "airdamper", "up", "--restart-limit", "-1")
    assert done.returncode == 2 and "--restart-limit must be >= 0" in done.stderr


@pytest.mark.integration
def test_runs_a_node_with_ros_args(ros_probe, tmp_path: Path) -> None:
    log = open(tmp_path / "node.log", "wb")  # noqa: SIM115 - closed below
    params = ["-p", f"device_dir:={tmp_path / 'devices'}", "-p", "publish_clock:=false"]
    proc = subprocess.Popen(
        [AIRDAMPER, "run", "sim_plant", "--ros-args", "-r", "__node:=run_plant", *params],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        seen = wait_until(
            lambda: "run_plant" in {n for n, _ in ros_probe.node.get_node_names_and_namespaces()}, 90
        )
        assert seen, (tmp_path / "node.log").read_text()
        # exec: the node is this very process, so signals reach it directly
        assert "sim_plant" in Path(f"/proc/{proc.pid}/cmdline").read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        log.close()
