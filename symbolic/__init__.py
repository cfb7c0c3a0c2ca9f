"""swarmshape's symbolic design layer: regions, paths, robot models, derived controller.

The design is declared here once and consumed by ``codegen``, ``sim`` and ``verify``;
this package imports none of them.  Equation numbers refer to Cheah, Hou and Slotine,
*Region-based shape control for a swarm of robots*, Automatica 45 (2009).
"""

from . import potentials
from .checks import Geometry, RegionWarning, check_smoothness, geometry
from .controller import (
    Bounds,
    BoundsWarning,
    Controller,
    Gains,
    LayeredTerms,
    PairTerms,
    PlantTerms,
    RegionTerms,
    derive,
    parameter_bounds,
)
from .errors import DesignError, ExpressionError, ModelError, RegionError, SwarmshapeError
from .expr import TIME, body_symbols, parse_expression
from .kinks import almost_everywhere, deltas_removable
from .model import (
    MODELS,
    RobotModel,
    added_mass,
    anisotropic_gravity,
    christoffel,
    mass_damper,
    model_from_matrices,
    robot_symbols,
)
from .motion import Motion, Path, time_kinks
from .region import (
    SHAPES,
    Objective,
    Region,
    ball,
    circle,
    crescent,
    ellipse,
    ellipsoid,
    half_plane,
    polygon,
    ring,
    shell,
    square,
    superellipse,
    triangle,
    union,
)
from .smooth import smooth_max, smooth_min

__all__ = [
    "MODELS",
    "SHAPES",
    "TIME",
    "Bounds",
    "BoundsWarning",
    "Controller",
    "DesignError",
    "ExpressionError",
    "Gains",
    "Geometry",
    "LayeredTerms",
    "ModelError",
    "Motion",
    "Objective",
    "PairTerms",
    "Path",
    "PlantTerms",
    "Region",
    "RegionError",
    "RegionTerms",
    "RegionWarning",
    "RobotModel",
    "SwarmshapeError",
    "added_mass",
    "almost_everywhere",
    "anisotropic_gravity",
    "ball",
    "body_symbols",
    "check_smoothness",
    "christoffel",
    "circle",
    "crescent",
    "deltas_removable",
    "derive",
    "ellipse",
    "ellipsoid",
    "geometry",
    "half_plane",
    "mass_damper",
    "model_from_matrices",
    "parameter_bounds",
    "parse_expression",
    "polygon",
    "potentials",
    "ring",
    "robot_symbols",
    "shell",
    "smooth_max",
    "smooth_min",
    "square",
    "superellipse",
    "time_kinks",
    "triangle",
    "union",
]
