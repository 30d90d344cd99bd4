"""Stopping a spin from another thread (nodes.rclpy_adapter.StoppableSpin), as RosClient and
`up --one-process` (nodes.executors.NodeExecutors) do, and RosClient closing mid-callback."""

from __future__ import annotations

import threading
import time

import pytest

from airdamper_rig.rosclient import RosClient

pytestmark = pytest.mark.integration
TOPIC = "/rosclient_close_test"


def test_stop_ends_a_spin_that_waits_for_work_and_then_the_executor_shuts_down(ros_domain: int) -> None:
    """Executor.wake() alone would not end the wait (rclpy 7.1.6 waits again); the queued task does."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from airdamper_rig.nodes.rclpy_adapter import StoppableSpin

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("stoppable_spin_test", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spin = StoppableSpin(executor)
    thread = threading.Thread(target=spin.spin, daemon=True)
    try:
        thread.start()
        time.sleep(0.3)  # waiting: the node has no timer and nothing arrives
        assert thread.is_alive()
        spin.stop()
        thread.join(5.0)
        assert not thread.is_alive()
        spin.stop()  # a second stop is harmless
        executor.shutdown()
    finally:
        node.destroy_node()
        context.try_shutdown()


def test_close_during_a_callback_ends_the_spin_thread_without_an_error(ros_domain: int) -> None:
    from std_msgs.msg import Float64

    failures: list[BaseException | None] = []
    previous_hook = threading.excepthook
    threading.excepthook = lambda args: failures.append(args.exc_value)
    in_callback = threading.Event()

    def slow(_msg: Float64) -> None:
        in_callback.set()
        time.sleep(0.5)

    try:
        with RosClient("rosclient_talker") as talker:
            publisher = talker.node.create_publisher(Float64, TOPIC, 10)
            listener = RosClient("rosclient_listener")
            listener.subscribe(TOPIC, Float64, slow, 10)
            deadline = time.monotonic() + 30.0
            while not in_callback.is_set() and time.monotonic() < deadline:
                publisher.publish(Float64(data=1.0))
                time.sleep(0.05)
            assert in_callback.is_set(), "the listener received nothing"
            listener.close()  # while slow() runs
            assert not listener._thread.is_alive()
    finally:
        threading.excepthook = previous_hook
    assert failures == []
