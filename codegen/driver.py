"""The C of the compiled backend: the swarm driver's source, its status codes and its
calling convention, each described once.

The hand-written C lives in ``codegen/c/ss_driver.c`` (package data).  The compiled
library of a design is the design's CasADi functions, a short generated prelude of
``#define`` s (dimensions, work sizes, output indices, :class:`CStatus`) and the
declaration of every exported function from its :class:`CSignature`, then the driver
verbatim, then any extra sources a higher layer supplies (the simulator's multirate
refinement, ``sim/c/ss_refine.c``).  Since every C function is declared from the same
table that builds its ctypes signature, a definition that disagrees with the table is
a compile error, not a crash.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum

import casadi as ca

from .functions import ROBOT_OUTPUTS, Design, robot_dynamics
from .templates import package_c
from .translate import CodegenError


class CStatus(IntEnum):
    """Return codes of the generated C (``SS_<NAME>`` in the C).

    Codes that concern one robot or one pair also write its indices into the caller's
    ``where`` out-parameter, so that no code carries an index.  The refinement's codes
    (the simulator's multirate C) are here too, so that all the C shares one vocabulary.
    """

    OK = 0
    STALE = 1  #: a robot moved too far since the neighbour list was built: rebuild it
    ROBOT_NONFINITE = 2  #: robot where[0]'s objective values f_l are not finite
    STEP_TOO_SMALL = 3  #: refinement: a half step would fall below the step floor
    ROBOT_FAILED = 4  #: the CasADi robot function reported a failure for robot where[0]
    REFINE_NONFINITE = 5  #: refinement: a non-finite right-hand side or error estimate
    NO_MEMORY = 6  #: refinement: malloc failed
    BUDGET = 7  #: refinement: the budget of refinement steps is spent
    PAIR_FAILED = 8  #: the CasADi pair function reported a failure for the pair where[0], where[1]
    PAIR_NONFINITE = 9  #: the force or force_dot of the pair (where[0], where[1]) is not finite
    PAUSE = 10  #: the whole-step integrator took its steps per call without reaching T: call again


_CTYPES = {"double": ctypes.c_double, "long long": ctypes.c_longlong, "int": ctypes.c_int}


@dataclass(frozen=True)
class CSignature:
    """An exported C function: its name, return type and ``(C type, name)`` arguments.

    The one description of a calling convention: :meth:`declaration` is written into
    the generated source before the definition, and :meth:`bind` sets the ctypes
    ``argtypes`` from it (every pointer is passed as an address, ``c_void_p``).
    """

    name: str
    restype: str
    args: tuple[tuple[str, str], ...]

    def ctypes_args(self) -> list[type]:
        """The ctypes ``argtypes``: ``c_double``, ``c_longlong``, ``c_int``, or ``c_void_p`` for a pointer."""
        return [ctypes.c_void_p if ctype.endswith("*") else _CTYPES[ctype.removeprefix("const ")] for ctype, _ in self.args]

    def declaration(self) -> str:
        """``CASADI_SYMBOL_EXPORT int name(double t, ...);``"""
        params = ", ".join(f"{ctype} {name}" for ctype, name in self.args)
        return f"CASADI_SYMBOL_EXPORT {self.restype} {self.name}({params});\n"

    def bind(self, lib: ctypes.CDLL) -> Callable[..., int]:
        """The function ``name`` of ``lib`` with this signature.

        Raises
        ------
        CodegenError
            When the library does not export ``name``.
        """
        try:
            fn = getattr(lib, self.name)
        except AttributeError:
            raise CodegenError(f"{self.name}: expected in the compiled library, not found (not among its sources)") from None
        fn.argtypes = self.ctypes_args()
        fn.restype = _CTYPES[self.restype]
        return fn


#: ``ss_swarm_rhs`` of ``codegen/c/ss_driver.c``: dy = f(t, y) of the swarm.
SWARM_RHS = CSignature(
    "ss_swarm_rhs",
    "int",
    (
        ("double", "t"),
        ("long long", "N"),
        ("const double*", "y"),  # [X, V, H], N (2n + p)
        ("long long", "P"),
        ("const long long*", "pairs"),  # [pi, pj], 2 P
        ("const double*", "alpha"),  # N
        ("const double*", "theta"),  # N p
        ("double*", "work"),  # 2 N n + 1: rho, rhodot, then the sum of Vdot (29)
        ("double*", "dy"),  # N (2n + p)
        ("const double*", "X0"),  # N n positions of the list, or NULL: no staleness check
        ("double", "max_disp2"),
        ("int", "half"),
        ("long long", "nrun"),
        ("long long*", "where"),  # 2: the robot or pair a status concerns, or NULL
    ),
)


#: ``ss_robot_batch``: every output of ss_robot for many robots (one row of inputs each).
ROBOT_BATCH = CSignature(
    "ss_robot_batch",
    "int",
    (
        ("long long", "count"),
        ("const double*", "t"),  # count
        ("const double*", "x"),  # count n
        ("const double*", "v"),  # count n
        ("const double*", "thetahat"),  # count p
        ("const double*", "rho"),  # count n
        ("const double*", "rhodot"),  # count n
        ("const double*", "alpha"),  # count
        ("const double*", "theta"),  # count p
        ("double* const*", "out"),  # one array per output: count x its nonzeros
        ("long long*", "where"),  # 2
    ),
)

#: ``ss_pair_batch``: every output of ss_pair for a list of pairs.
PAIR_BATCH = CSignature(
    "ss_pair_batch",
    "int",
    (
        ("long long", "P"),
        ("const long long*", "pi"),  # P
        ("const long long*", "pj"),  # P
        ("const double*", "X"),  # N n
        ("const double*", "V"),  # N n
        ("double* const*", "out"),  # one array per output: P x its nonzeros
        ("long long*", "where"),  # 2
    ),
)


def c_defines(values: Mapping[str, int | float]) -> str:
    """``#define SS_<NAME> value`` lines (floats written to read back exactly)."""
    return "".join(f"#define SS_{name} {v!r}\n" for name, v in values.items())


def _prelude(design: Design, time: ca.Function, dyn: ca.Function) -> str:
    robot = design.robot
    fns = (robot, design.pair, time, dyn)
    constants = {
        "N": design.n,
        "P": design.p,
        "M": design.m,
        "R2": float(design.gains.r) ** 2,
        "SZ_ARG": max(fn.sz_arg() for fn in fns),
        "SZ_RES": max(fn.sz_res() for fn in fns),
        "SZ_IW": max(*(fn.sz_iw() for fn in fns), 1),
        "SZ_W": max(*(fn.sz_w() for fn in fns), 1),
        "NOUT": robot.n_out(),
        "NTAU": time.nnz_out(0),
        "NPOUT": design.pair.n_out(),
        "FIDX": ROBOT_OUTPUTS.index("f"),
        "VDIDX": ROBOT_OUTPUTS.index("Vdot"),
    }
    status = {s.name: int(s) for s in CStatus}
    return (
        "\n/* ---- swarmshape driver prelude: generated ---- */\n"
        + c_defines(constants)
        + c_defines(status)
        + SWARM_RHS.declaration()
        + ROBOT_BATCH.declaration()
        + PAIR_BATCH.declaration()
    )


def generate_source(design: Design, extra: Sequence[str] = ()) -> str:
    """C source of the design's robot and pair functions, the swarm driver, and ``extra``.

    Parameters
    ----------
    design
        The design whose functions are generated.
    extra
        Further C appended after the driver (it may use the driver's ``SS_`` constants,
        ``ss_robot`` and ``ss_pair``); the simulator passes its multirate refinement.
    """
    cg = ca.CodeGenerator("ss_design", {"with_header": False, "casadi_int": "long long int"})
    cg.add(design.robot)
    cg.add(design.pair)
    time, dyn = robot_dynamics(design)
    cg.add(time)
    cg.add(dyn)
    parts = [
        f"/* swarmshape design {design.key}: generated, do not edit */\n",
        package_c(__package__, "ss_libm.c"),
        cg.dump(),
        _prelude(design, time, dyn),
    ]
    parts.append(package_c(__package__, "ss_driver.c"))
    return "".join([*parts, *extra])
