"""The region-based shape controller of one robot i, (4)–(29), under one name.

Its terms and gains are in :mod:`~swarmshape.symbolic.terms`, their derivation
:func:`derive` in :mod:`~swarmshape.symbolic.derivation` and the parameter bounds of the
projected adaptation law in :mod:`~swarmshape.symbolic.bounds`; this module gathers them.
"""

from __future__ import annotations

from .bounds import Bounds, BoundsWarning, parameter_bounds
from .derivation import derive, max0, step
from .terms import Controller, Gains, Layer, LayeredTerms, PairTerms, PlantTerms, RegionTerms

__all__ = [
    "Bounds",
    "BoundsWarning",
    "Controller",
    "Gains",
    "Layer",
    "LayeredTerms",
    "PairTerms",
    "PlantTerms",
    "RegionTerms",
    "derive",
    "max0",
    "parameter_bounds",
    "step",
]
