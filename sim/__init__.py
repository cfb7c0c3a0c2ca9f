"""swarmshape's swarm simulator: the paper's scenarios, fast, with metrics and plots.

Sits on ``symbolic`` and ``codegen``.  :func:`simulate` integrates a :class:`Setup`
(``Scenario.setup()`` builds one) and returns a :class:`Result`; :func:`write_outputs`
writes ``result.json``, ``trajectory.npz`` and the figures atomically.  With
``simulation.control = "sampled"`` :func:`simulate` runs the robot's loop instead
(:mod:`sim.sampled`: the controller every 1/rate, u held between samples).
:class:`FlatRHS` is the whole-swarm right-hand side the integrators call, on a backend
from :func:`make_backend` (codegen's, with the simulator's multirate C compiled in).
:mod:`sim.reference` is a hand-written numpy baseline of the paper's circle.
"""

from .certified import Bound, Certificate
from .csource import make_backend
from .diagnose import (
    WARNING_CLASSES,
    CertificateBrokenWarning,
    CheckWarning,
    EstimateDriftWarning,
    ExplosiveStartWarning,
    LyapunovIncreaseWarning,
    NearCollisionWarning,
    OutsideAtEndWarning,
    OverCapacityWarning,
    RunWarning,
    SampledRiseWarning,
    SaturatedWarning,
    SlotsOverflowWarning,
    SwarmshapeWarning,
    WarningKind,
    issue_warnings,
    run_warnings,
)
from .neighbours import NeighbourList, min_pair_distance, pairs_within
from .result import Result, SampledRecord, sample_metrics
from .rhs import FlatRHS, SubsetRHS, closed_loop
from .setup import AUTO_MULTIRATE, FieldError, Settings, Setup, alpha_values, check_same_alpha, initial_state
from .simulate import simulate, swarm_rhs
from .state import StateLayout, Status

__all__ = [
    "AUTO_MULTIRATE",
    "WARNING_CLASSES",
    "Bound",
    "Certificate",
    "CertificateBrokenWarning",
    "CheckWarning",
    "EstimateDriftWarning",
    "ExplosiveStartWarning",
    "FieldError",
    "FlatRHS",
    "LyapunovIncreaseWarning",
    "NearCollisionWarning",
    "NeighbourList",
    "OutsideAtEndWarning",
    "OverCapacityWarning",
    "Result",
    "RunWarning",
    "SampledRecord",
    "SampledRiseWarning",
    "SaturatedWarning",
    "Settings",
    "Setup",
    "SlotsOverflowWarning",
    "StateLayout",
    "Status",
    "SubsetRHS",
    "SwarmshapeWarning",
    "WarningKind",
    "alpha_values",
    "check_same_alpha",
    "closed_loop",
    "initial_state",
    "issue_warnings",
    "make_backend",
    "min_pair_distance",
    "pairs_within",
    "run_warnings",
    "sample_metrics",
    "simulate",
    "swarm_rhs",
    "write_outputs",
]


def __getattr__(name: str):
    # The writer needs matplotlib: loaded on first use, so that simulating does not import it.
    if name == "write_outputs":
        from .output import write_outputs

        return write_outputs
    raise AttributeError(f"module 'swarmshape.sim' has no attribute {name!r}")
