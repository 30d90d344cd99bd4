"""The bridge's forwarding thread: raw subscriptions no executor sees, polled in batches."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile

from airdamper_rig.nodes.rclpy_adapter import RawWaitSet, Taken

TICK_SLACK_S = 0.001  # a tick this close is due now: no extra wake for it


class Forwarder:
    """The forwarding loop on its own thread, over a RawWaitSet (raw subscriptions no executor sees).

    Every ``batch_s`` it takes what each subscription holds and hands that batch to the subscription's
    callback in one call, then sleeps: a poll, because a wait set wakes the thread for the first message of
    every batch and each blocking wait costs tens of us of CPU (docs/view.md); the subscriptions' queues
    hold the messages meanwhile. ``batch_s`` 0 forwards every message as it arrives, through the wait set.
    ``on_tick`` runs every ``tick_s`` (the time broadcast). Subscriptions are added and removed on this
    thread (requests from other threads are queued)."""

    def __init__(self, node: Node, on_tick: Callable[[], None], tick_s: float, batch_s: float) -> None:
        self._node, self._on_tick, self._tick_s, self._batch_s = node, on_tick, tick_s, batch_s
        self._lock = threading.Lock()
        self._changes: list[tuple[str, Any]] = []  # (key, (topic, class, qos, forward) or None to remove)
        self._forward: dict[str, Callable[[Taken], None]] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()  # ends a poll's sleep early
        self.error = ""
        self._waitset = RawWaitSet(node)
        self._thread = threading.Thread(target=self._run, name="foxglove-forwarder", daemon=True)
        self._thread.start()

    def add(
        self, key: str, topic: str, msg_class: Any, qos: QoSProfile, forward: Callable[[Taken], None]
    ) -> None:
        """Subscribe ``topic`` under ``key`` (replacing what had that key); thread-safe."""
        self._change(key, (topic, msg_class, qos, forward))

    def remove(self, key: str) -> None:
        self._change(key, None)

    def _change(self, key: str, what: Any) -> None:
        with self._lock:
            self._changes.append((key, what))
        self._interrupt()

    def stop(self) -> None:
        self._stop.set()
        self._interrupt()
        self._thread.join(5)

    def _interrupt(self) -> None:
        self._wake.set()
        self._waitset.wake()

    def _apply_changes(self) -> None:
        with self._lock:
            changes, self._changes = self._changes, []
        for key, what in changes:
            self._forward.pop(key, None)
            if what is None:
                self._waitset.unsubscribe(key)
            else:
                topic, msg_class, qos, forward = what
                self._waitset.subscribe(key, topic, msg_class, qos)
                self._forward[key] = forward

    def _run(self) -> None:
        next_tick = time.monotonic()
        try:
            while not self._stop.is_set() and self._waitset.ok():
                self._apply_changes()
                for key, forward in self._forward.items():
                    if taken := self._waitset.take(key):
                        forward(taken)
                now = time.monotonic()
                if now >= next_tick - TICK_SLACK_S:
                    self._on_tick()
                    next_tick = now + self._tick_s
                self._sleep(next_tick - now)
        except Exception as exc:  # shown on /diagnostics; an RCLError after shutdown is the normal way out
            if self._waitset.ok():
                self.error = f"{type(exc).__name__}: {exc}"
                self._node.get_logger().error(f"forwarding stopped: {self.error}")
        finally:
            self._waitset.destroy()

    def _sleep(self, until_tick_s: float) -> None:
        """Until the next batch (or tick); with ``batch_s`` 0 until a message arrives."""
        if self._batch_s > 0:
            self._wake.wait(min(self._batch_s, until_tick_s))
            self._wake.clear()  # a change that set it is in self._changes, applied next
        else:
            self._waitset.wait(until_tick_s)
