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
    """``value`` as a float if it is a finite real number > 0 (a Python, numpy or SymPy number:
    ``sp.Rational(1, 10)``, ``sp.sqrt(2)``), else ``cls`` naming ``field``."""
    import math
    import numbers

    import sympy as sp

    if isinstance(value, bool):
        number = None
    elif isinstance(value, numbers.Real):
        number = float(value)
    elif isinstance(value, sp.Basic) and value.is_number and value.is_extended_real:
        number = float(value)
    else:
        number = None
    if number is None or not math.isfinite(number) or number <= 0:
        shown = f"the {type(value).__name__} {value!r}" if number is None and not isinstance(value, (bool, str)) else repr(value)
        raise cls(f"{field}: expected a finite number > 0, got {shown}")
    return number
