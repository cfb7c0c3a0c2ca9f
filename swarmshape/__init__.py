"""swarmshape: design, verify and simulate region-based shape controllers for swarms.

One namespace, layered one way (docs/architecture.md)::

    swarmshape.symbolic  ->  swarmshape.codegen  ->  swarmshape.sim  ->  swarmshape.verify
    (design, derive)         (CasADi, C)             (integrate)          (checks, reports)

This package itself holds the scenario format, campaigns and the ``swarmshape`` command,
on top of all four.  Its scenario names are loaded on first use, so importing
``swarmshape.symbolic`` does not import the simulator.
"""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path
from typing import Any

__version__ = "0.1.0"

if importlib.util.find_spec(f"{__name__}.symbolic") is None:  # pragma: no cover - a source checkout shadows the install
    raise ImportError(
        f"swarmshape was imported from its source folder {Path(__file__).parent}, which does not hold "
        "the subpackages (they live in the top-level folders symbolic/, codegen/, sim/, verify/). "
        "Install it (pip install -e . or pip install .), or run with python -P from the clone's root"
    )

_SCENARIO_NAMES = ("BUILTIN_SCENARIOS", "Scenario", "ScenarioError", "apply_override", "load_scenario", "parse_scenario")
__all__ = [*_SCENARIO_NAMES, "codegen", "sim", "symbolic", "verify"]


def __dir__() -> list[str]:
    # the public names once each, not this module's own imports (annotations, Any, importlib, Path)
    return sorted({"__version__", *__all__})


def __getattr__(name: str) -> Any:
    if name in _SCENARIO_NAMES:
        return getattr(importlib.import_module(".scenario", __name__), name)
    if name in ("symbolic", "codegen", "sim", "verify"):
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'swarmshape' has no attribute {name!r}")
