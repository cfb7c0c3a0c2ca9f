"""Box bounds on the robot parameters θ of the projected adaptation law (21).

:func:`parameter_bounds` validates ``{name: (lo, hi)}`` against a robot model;
:class:`BoundsWarning` says that a true parameter lies outside its bounds.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence

from .errors import DesignError, SwarmshapeError
from .model import RobotModel

Bounds = dict[str, tuple[float, float]]
"""Parameter bounds of the projected adaptation law (21): ``{name: (lo, hi)}``, keyed by the
model's parameter names (the strings of ``RobotModel.parameters``, e.g. ``"M"``, ``"beta"``)."""


def parameter_bounds(
    bounds: Mapping[str, Sequence[float]] | None,
    model: RobotModel,
    field: str = "bounds",
    error: type[SwarmshapeError] = DesignError,
    warn: bool = False,
) -> Bounds:
    """Validate box bounds ``{name: (lo, hi)}`` on the parameters θ of ``model`` (19)–(21).

    Parameters
    ----------
    bounds
        Keys are parameter names (strings, as in ``model.parameters``), any subset; each
        value two finite numbers lo < hi.  None or empty: no projection.
    model
        The robot model whose parameters are bounded.
    field
        The name the messages give the table (``robots.bounds`` in a scenario).
    error
        The exception class raised (a :class:`SwarmshapeError` subclass).
    warn
        Warn (:class:`BoundsWarning`) of a true parameter outside its bounds, as
        :func:`derive` does.

    Returns
    -------
    dict
        ``{name: (lo, hi)}`` as floats, in the model's parameter order.

    Raises
    ------
    error
        Naming ``field.name`` for an unknown name, a value that is not two finite
        numbers, or lo >= hi.
    """
    if bounds is None:
        return {}
    if not isinstance(bounds, Mapping):
        raise error(f"{field}: expected a table of parameter names to [lo, hi], got {bounds!r}")
    names = [str(s) for s in model.parameters]
    out: dict[str, tuple[float, float]] = {}
    for key, value in bounds.items():
        if not isinstance(key, str) or key not in names:
            raise error(f"{field}.{key}: expected a parameter of the model {model.name} ({', '.join(names)}), got {key!r}")
        pair = tuple(value) if isinstance(value, (list, tuple)) else (value,)
        if len(pair) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pair):
            raise error(f"{field}.{key}: expected [lo, hi], two finite numbers, got {value!r}")
        lo, hi = float(pair[0]), float(pair[1])
        if not lo < hi:
            raise error(f"{field}.{key}: expected lo < hi, got [{lo:g}, {hi:g}]")
        out[key] = (lo, hi)
    for name, true in zip(names, model.true_values):
        if warn and name in out and not out[name][0] <= true <= out[name][1]:
            lo, hi = out[name]
            # a design one may want to study (verify's vdot_identity fails it, named), but a
            # run of it must not read as a sound one: said when derive() takes the bounds
            warnings.warn(
                f"{field}.{name}: the true {name} = {true:g} is outside [{lo:g}, {hi:g}]: the projection of the law (21) keeps θ̂ "
                "from θ there, and V̇ ≤ 0 (29) is not guaranteed",
                BoundsWarning,
                stacklevel=3,  # the line that called derive(), not derive's own
            )
    return {name: out[name] for name in names if name in out}


class BoundsWarning(UserWarning):
    """Parameter bounds of the projected law (21) that leave a true parameter outside."""
