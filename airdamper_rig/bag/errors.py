"""The one error type of the bag layer: a message naming what is wrong and what was expected."""

from __future__ import annotations


class BagError(Exception):
    """A bag that cannot be written, opened or replayed; ``str()`` is a complete, user-facing reason."""
