"""swarmshape: design, verify and simulate region-based shape controllers for swarms.

This small package holds the scenario format and the ``swarmshape`` command; the work
is done by the top-level packages ``symbolic`` (design and derivation), ``codegen``,
``sim`` and ``verify``.
"""

from .scenario import BUILTIN_SCENARIOS, Scenario, ScenarioError, apply_override, load_scenario, parse_scenario

__all__ = ["BUILTIN_SCENARIOS", "Scenario", "ScenarioError", "apply_override", "load_scenario", "parse_scenario"]
__version__ = "0.1.0"
