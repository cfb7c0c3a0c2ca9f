"""Exceptions raised by swarmshape.

Every error subclasses a built-in exception (``ValueError`` for bad input) and the
common base :class:`SwarmshapeError`, so callers can catch either.  Messages name the
field, what was expected and what was given, on one line.
"""

from __future__ import annotations


class SwarmshapeError(Exception):
    """Base class of every error swarmshape raises on purpose."""


class ExpressionError(SwarmshapeError, ValueError):
    """An expression string was refused by the safe parser."""


class RegionError(SwarmshapeError, ValueError):
    """A region or objective does not meet the paper's requirements (Section 2)."""


class ModelError(SwarmshapeError, ValueError):
    """A robot model is malformed or not linear in its parameters (19)."""


class DesignError(SwarmshapeError, ValueError):
    """A controller design (gains, path, motion) is malformed."""


def positive_number(value: object, field: str, cls: type[SwarmshapeError]) -> float:
    """``value`` as a float if it is a finite number > 0, else ``cls`` naming ``field``."""
    import math

    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise cls(f"{field}: expected a finite number > 0, got {value!r}")
    return float(value)
