"""swarmshape's code generation: SymPy terms to CasADi functions, compiled C, and C export.

Imports only ``symbolic``.  :func:`build` makes the per-robot and per-pair CasADi
functions of a design; :func:`make_backend` evaluates the pair and robot terms of the
whole swarm on the compiled, CasADi-VM or numpy backend (the compiled one also holds the
C driver ``ss_swarm_rhs``, :mod:`.driver`); :func:`export_controller` writes a
self-contained C99 controller for a robot.
"""

from .backends import BACKENDS, Backend, CasadiBackend, CompiledBackend, NumpyBackend, Swarm, make_backend
from .cache import CompilerWarning, cache_dir, compile_shared, find_compiler
from .driver import SWARM_RHS, CSignature, CStatus, c_defines, generate_source, package_c
from .export import export_controller
from .functions import (
    PAIR_INPUTS,
    PAIR_OUTPUTS,
    ROBOT_INPUTS,
    ROBOT_OUTPUTS,
    Design,
    build,
    projection_function,
    robot_dynamics,
)
from .translate import CodegenError, TimeHoisting, Translator, to_casadi

__all__ = [
    "BACKENDS",
    "PAIR_INPUTS",
    "PAIR_OUTPUTS",
    "ROBOT_INPUTS",
    "ROBOT_OUTPUTS",
    "SWARM_RHS",
    "Backend",
    "CSignature",
    "CStatus",
    "CasadiBackend",
    "CodegenError",
    "CompiledBackend",
    "CompilerWarning",
    "Design",
    "NumpyBackend",
    "Swarm",
    "TimeHoisting",
    "Translator",
    "build",
    "c_defines",
    "cache_dir",
    "compile_shared",
    "export_controller",
    "find_compiler",
    "generate_source",
    "make_backend",
    "package_c",
    "projection_function",
    "robot_dynamics",
    "to_casadi",
]
