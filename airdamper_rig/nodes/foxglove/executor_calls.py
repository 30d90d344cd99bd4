"""Work handed from the Foxglove SDK's threads to the executor thread, waited for with a timeout."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, TypeVar

from rclpy.node import Node

T = TypeVar("T")


class ExecutorCalls:
    """rclpy clients are made and called on the executor thread; an SDK thread waits for their futures."""

    def __init__(self, node: Node, timeout_s: float) -> None:
        self._node, self.timeout_s = node, timeout_s

    def run_soon(self, fn: Callable[[], Any]) -> Any:
        """Schedule ``fn`` on the executor thread (thread-safe); returns the rclpy Task."""
        executor = self._node.executor
        if executor is None:
            raise RuntimeError("the bridge is not spinning")
        return executor.create_task(fn)

    def on_executor(self, fn: Callable[[], T]) -> T:
        """Run ``fn`` on the executor thread and return its result (called from an SDK thread)."""
        return self.wait(self.run_soon(fn))

    def wait(self, future: Any) -> Any:
        """Block (off the executor thread) until an rclpy future is done; TimeoutError otherwise."""
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(self.timeout_s):
            future.cancel()
            raise TimeoutError(f"no answer from the graph in {self.timeout_s:g} s")
        return future.result()
