"""One exception root for the perception package.

Every error this package raises on purpose derives from :class:`PerceptionError`. Input
validation errors also derive from the built-in they stand for, so callers that only know
Python's conventions can still catch them:

- :class:`InvalidInputError` (a ``ValueError``): an argument has the right type but a bad
  value -- wrong shape, a probability outside [0, 1], a non-finite pose, an unknown name.
- :class:`InvalidTypeError` (a ``TypeError``): an argument has the wrong type or dtype --
  a float mask, an integer depth image, a string where a number belongs.

Messages name the argument, say what was expected, and show what was received.
"""

from __future__ import annotations

__all__ = ["PerceptionError", "InvalidInputError", "InvalidTypeError"]


class PerceptionError(Exception):
    """Root of every error raised on purpose by :mod:`perception`."""


class InvalidInputError(PerceptionError, ValueError):
    """An argument has an acceptable type but an invalid value (shape, range, name)."""


class InvalidTypeError(PerceptionError, TypeError):
    """An argument has the wrong type or dtype."""
