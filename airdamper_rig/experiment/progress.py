"""A one-line progress bar on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
from typing import TextIO


class Progress:
    """``total`` steps; :meth:`update` redraws the line with a message, advancing by one when asked."""

    def __init__(self, total: int, stream: TextIO = sys.stderr) -> None:
        self.total, self.done, self.stream = total, 0, stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def update(self, message: str, advance: bool = False) -> None:
        self.done += int(advance)
        width = 24
        filled = int(width * self.done / max(self.total, 1))
        line = f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} {message}"
        if self.tty:
            self.stream.write("\r" + line.ljust(100)[:120])
            if self.done == self.total and advance:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
