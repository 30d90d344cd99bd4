"""The operator at the terminal: a request to do something to the rig, confirmed with Enter or ``--yes``."""

from __future__ import annotations

import sys
from typing import TextIO


def ask_operator(request: str, assume_yes: bool, stream: TextIO = sys.stdin) -> None:
    """Wait for the operator to do ``request`` and press Enter (skipped with ``assume_yes``); ValueError
    when there is no terminal to ask on or the input ends."""
    if assume_yes:
        return
    if not (hasattr(stream, "isatty") and stream.isatty()):
        raise ValueError(f"{request}: confirm with --yes (no terminal to ask on)")
    print(f"{request}. Press Enter when it is done (Ctrl-C to stop): ", end="", file=sys.stderr, flush=True)
    if stream.readline() == "":
        raise ValueError(f"{request}: no confirmation (end of input)")


def confirm_damper(attached: bool, assume_yes: bool, stream: TextIO = sys.stdin) -> None:
    """Hardware: the operator confirms the damper is attached/detached as the sweep needs (Enter), or has
    done so with ``assume_yes``. ValueError when nobody can be asked (no terminal) or they decline."""
    state = "hooked to the sprung mass" if attached else "unhooked from the sprung mass (case (i))"
    ask_operator(f"this sweep needs the damper {state}", assume_yes, stream)
