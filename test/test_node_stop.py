"""A node process stops cleanly on SIGINT even when a second SIGINT lands while it closes.

rclpy's handler ends the spin at once and Python's handler for the same signal runs later; before
nodes.executors ignored SIGINT during the cleanup, that late KeyboardInterrupt cut a driver's join short:
the actuator was not stopped, the node not destroyed, and a traceback was printed (seen in `up`'s stop).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

NODE = """
import sys, time
from rclpy.node import Node
from airdamper_rig.nodes.executors import spin

class SlowToClose(Node):
    def __init__(self):
        super().__init__("slow_to_close")
        self.create_timer(0.05, lambda: print("spinning", flush=True))

    def close(self):
        print("closing", flush=True)
        time.sleep(2.0)  # like a driver's thread join: interruptible by a signal
        print("closed", flush=True)

sys.exit(spin(SlowToClose, sys.argv))
"""


def _wait_for(proc: subprocess.Popen[str], marker: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if marker in line:
            return
        assert line or proc.poll() is None, f"exited before {marker!r}"
    raise AssertionError(f"no {marker!r} in {timeout_s} s")


@pytest.mark.integration
def test_a_second_sigint_during_close_neither_interrupts_it_nor_prints_a_traceback(ros_domain: int) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", NODE], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        _wait_for(proc, "spinning", 60)
        proc.send_signal(signal.SIGINT)
        _wait_for(proc, "closing", 30)
        proc.send_signal(signal.SIGINT)  # Ctrl-C twice, or Python's late handler of the first one
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "closed" in out and "Traceback" not in err, err


TWO_NODES = """
import sys, time
from rclpy.node import Node
from airdamper_rig.nodes.executors import spin_nodes

class Ticker(Node):
    def __init__(self, name, period_s, action):
        super().__init__(name)
        self.ticks = 0
        self.create_timer(period_s, lambda: action(self))

    def close(self):
        print(f"closed {self.get_name()}", flush=True)

def busy(node):  # a callback that holds its executor for 1.5 s, then reports
    node.ticks += 1
    if node.ticks == 1:
        print("busy start", flush=True)
        time.sleep(1.5)
        print("busy end", flush=True)

def tick(node):
    node.ticks += 1
    print(f"tick {node.ticks}", flush=True)
    if node.ticks == 40 and sys.argv[1] == "raise":
        raise RuntimeError("ticker callback failed")

sys.exit(spin_nodes([lambda: Ticker("busy", 0.05, busy), lambda: Ticker("ticker", 0.05, tick)], sys.argv[:1]))
"""


def _two_nodes(how: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-c", TWO_NODES, how]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.integration
def test_nodes_of_one_process_spin_apart_and_stop_together_on_sigint(ros_domain: int) -> None:
    """As in their own processes: one node's long callback does not hold the other's back."""
    proc = _two_nodes("run")
    try:
        _wait_for(proc, "busy start", 60)
        assert proc.stdout is not None
        during = []
        for line in iter(proc.stdout.readline, ""):
            if "busy end" in line:
                break
            during.append(line)
        assert sum(line.startswith("tick") for line in during) >= 10, during
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "closed busy" in out and "closed ticker" in out and "Traceback" not in err, err


@pytest.mark.integration
def test_a_callback_that_raises_on_any_node_ends_the_process_with_its_traceback(ros_domain: int) -> None:
    proc = _two_nodes("raise")
    try:
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0, out
    assert "RuntimeError: ticker callback failed" in err, err
    assert "closed busy" in out and "closed ticker" in out, out
