"""numba's ``njit`` with a type mypy can check: compiled at import for an explicit signature, cached on disk.

An explicit signature makes numba compile (or load the machine code from ``__pycache__``) when the module is
imported, never at a first call inside a loop. Only ``model/plant_kernel.py`` imports this module, so numba
and LLVM load only in the processes that integrate the plant.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any, TypeVar, cast

from numba import njit

F = TypeVar("F", bound=Callable[..., Any])


def compiled(signature: Any) -> Callable[[F], F]:
    """Decorator: compile the function with numba for ``signature`` (a numba signature string) at import."""
    return cast(Callable[[F], F], njit(signature, cache=True))


def compiled_copy(function: F, signature: Any, **compiled_callees: Callable[..., Any]) -> F:
    """A compiled execution of a plain-Python ``function`` that stays plain Python where it is defined.

    ``compiled_callees`` name the functions of its module that it calls (by their global names), each given
    as its compiled copy: numba can call only compiled functions.
    """
    scope = dict(function.__globals__, **compiled_callees)
    clone = types.FunctionType(
        function.__code__, scope, function.__name__, function.__defaults__, function.__closure__
    )
    clone.__qualname__ = function.__qualname__
    clone.__module__ = function.__module__
    clone.__doc__ = function.__doc__
    return cast(F, njit(signature, cache=True)(clone))
