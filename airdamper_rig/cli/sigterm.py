"""SIGTERM stops a long verb as Ctrl-C does: each verb's own ``KeyboardInterrupt`` path cleans up."""

from __future__ import annotations

import signal
from types import FrameType


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def stop_on_sigterm() -> None:
    """From now on a SIGTERM raises KeyboardInterrupt in the main thread (cam off, graph down, what is
    finished kept, as each verb does on Ctrl-C)."""
    signal.signal(signal.SIGTERM, _raise_interrupt)
