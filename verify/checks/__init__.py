"""The verification checks: small named functions of a design, walked by the report.

Each check returns a :class:`Check` with a :class:`~swarmshape.verify.Verdict` (``passed``,
``failed``, ``warning``, ``not applicable``, ``inconclusive``), the measured value, its
tolerance and a one-paragraph detail.  The checks live in one module per topic, over the
shared :mod:`.registry` (``Check``, ``Context``, ``@check`` and :data:`REGISTRY`) and
:mod:`.vdot` (V̇ by automatic differentiation at random states):

- :mod:`.model`: ``regressor_identity``, ``skew_symmetry``, ``model_structure``;
- :mod:`.region`: ``objective_conditions``, ``potential_conditions``, ``region_nonempty_bounded``, ``capacity``;
- :mod:`.identities`: ``vdot_identity``, ``force_cancellation``, ``pair_antisymmetry``, ``symbolic_vdot_identity``;
- :mod:`.trajectory`: ``vdot_nonpositive_trajectory``;
- :mod:`.certificate`: ``certified_bounds``, ``cancellation_certificate``;
- :mod:`.steady`: ``steady_state``;
- :mod:`.moving`: ``moving_region_identity``;
- :mod:`.loop`: ``control_rate``, ``force_limit``.

``@check`` appends to :data:`REGISTRY` as a module is imported, so the order of the imports
below is the order the checks run and are reported in.
"""

from .registry import (
    DESIGN_ONLY,
    REGISTRY,
    ROUNDING_TOL,
    RUN_STOPPED,
    STATE_ROBOTS,
    TRAJECTORY_DURATION,
    TRAJECTORY_OUTPUT_STEP,
    VDOT_TOL,
    Check,
    Context,
    check,
    identity_horizon,
    run_duration,
    seeded_rng,
    stopped,
    stopped_short,
    trajectory_setup,
)
from .vdot import (
    FAR,
    NEAR,
    REGION_TERM,
    SCALING_TERM,
    VdotEvaluator,
    moving_left_over,
    on_the_bounds,
    random_state,
    spread_of_state,
)

# isort: off
# The registration order: keep these imports in this order.
from .model import model_structure, regressor_identity, sampled_horizon, skew_symmetry
from .region import capacity, objective_conditions, potential_conditions, region_nonempty_bounded
from .identities import (
    SYMBOLIC_POINTS,
    bounds_violations,
    force_cancellation,
    pair_antisymmetry,
    symbolic_difference,
    symbolic_vdot_identity,
    vdot_identity,
)
from .trajectory import vdot_nonpositive_trajectory
from .certificate import cancellation_certificate, certified_bounds
from .steady import INSIDE_TOL, steady_state
from .moving import grows_fed_forward, moving_region_identity
from .loop import control_rate, force_limit

# isort: on

__all__ = [
    "DESIGN_ONLY",
    "FAR",
    "INSIDE_TOL",
    "NEAR",
    "REGION_TERM",
    "REGISTRY",
    "ROUNDING_TOL",
    "RUN_STOPPED",
    "SCALING_TERM",
    "STATE_ROBOTS",
    "SYMBOLIC_POINTS",
    "TRAJECTORY_DURATION",
    "TRAJECTORY_OUTPUT_STEP",
    "VDOT_TOL",
    "Check",
    "Context",
    "VdotEvaluator",
    "bounds_violations",
    "cancellation_certificate",
    "capacity",
    "certified_bounds",
    "check",
    "control_rate",
    "force_cancellation",
    "force_limit",
    "grows_fed_forward",
    "identity_horizon",
    "model_structure",
    "moving_left_over",
    "moving_region_identity",
    "objective_conditions",
    "on_the_bounds",
    "pair_antisymmetry",
    "potential_conditions",
    "random_state",
    "region_nonempty_bounded",
    "regressor_identity",
    "run_duration",
    "sampled_horizon",
    "seeded_rng",
    "skew_symmetry",
    "spread_of_state",
    "steady_state",
    "stopped",
    "stopped_short",
    "symbolic_difference",
    "symbolic_vdot_identity",
    "trajectory_setup",
    "vdot_identity",
    "vdot_nonpositive_trajectory",
]
