"""numba's ``njit`` with a type mypy can check: compiled at import for an explicit signature, cached on disk.

An explicit signature makes numba compile (or load the machine code from ``__pycache__``) when the module is
imported, never at a first call inside a loop.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit

F = TypeVar("F", bound=Callable[..., Any])


def compiled(signature: Any) -> Callable[[F], F]:
    """Decorator: compile the function with numba for ``signature`` (a numba signature string) at import."""
    return cast(Callable[[F], F], njit(signature, cache=True))
