"""Export a self-contained C99 controller for one robot (``swarmshape codegen``).

The files: ``PREFIX_controller.h`` (the calling convention, units, control rate, θ̂
integration, clock and neighbour data), ``PREFIX_controller.c`` (CasADi-generated terms,
file-local, and the controller), ``main.c`` (one controller step on numbers it prints), a
``Makefile`` and a ``CMakeLists.txt`` (static library ``PREFIX_controller`` and the
program ``PREFIX_example``).  ``--prefix`` names the files, the functions
``PREFIX_control``, ``PREFIX_region``, ``PREFIX_pair`` and the macros ``PREFIX_DIM``... (upper
case); the default ``swarmshape`` gives functions ``swarmshape_*`` and macros
``SS_*``.  Everything is generated in memory first, then the files
are written as one set (:func:`~swarmshape.symbolic.files.write_set`): an existing DIR holds
the previous export or the new one, never a mix; its other files (a build's objects, a
user's own) are kept.
"""

from __future__ import annotations

import re
from pathlib import Path

import casadi as ca
import numpy as np
from swarmshape.symbolic.escape import c_comment
from swarmshape.symbolic.files import prepare_output_dir, write_set

from .functions import Design, controller_functions
from .rate import control_rate
from .templates import package_c, render
from .translate import CodegenError

CFLAGS = "-std=c99 -Wall -Wextra -Werror -O2"

TEMPLATES = (  # in codegen/c/
    "export_controller.h", "export_prologue.c", "export_wrappers.c", "export_main.c", "export_Makefile",
    "export_CMakeLists.txt",
)  # fmt: skip
DEFAULT_PREFIX = "swarmshape"
_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")


def prefix_names(prefix: str = DEFAULT_PREFIX) -> dict[str, str]:
    """The template names for ``prefix``: ``prefix`` (functions, files, CMake targets),
    ``MACRO`` (macros: ``SS`` for the default, else ``prefix`` upper-cased) and ``PREFIX``.

    Raises
    ------
    CodegenError
        ``prefix`` is not a C identifier of 1 to 32 characters starting with a letter.
    """
    if not isinstance(prefix, str) or not _IDENTIFIER.fullmatch(prefix):
        raise CodegenError(
            f"--prefix: expected a C identifier of 1 to 32 letters, digits and _ starting with a letter, got {prefix!r}"
        )
    return {"prefix": prefix, "MACRO": "SS" if prefix == DEFAULT_PREFIX else prefix.upper(), "PREFIX": prefix.upper()}


def _template(template: str, **values: object) -> str:
    return render(package_c("swarmshape.codegen", template), **values)


def _c_list(values) -> str:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 2:
        return ", ".join("{" + _c_list(row) + "}" for row in arr)
    return ", ".join(repr(float(v)) for v in arr)


def _bounds_note(bounds: dict[str, tuple[float, float]]) -> str:
    """The header's sentence on the projected adaptation law (21); empty for the paper's law."""
    if not bounds:
        return ""
    box = c_comment(", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in bounds.items()))
    return (
        "\n * theta_hat_dot is the adaptation law (21) projected onto the parameter bounds "
        f"{box}:\n * component k is 0 when theta_hat_k >= hi and -L Y^T s pushes it up, or <= lo and it pushes it down."
    )


def _header(design: Design, neighbours: int, name: str, names: dict[str, str]) -> str:
    """The header: calling convention, gains, units, control rate (:mod:`.rate`), θ̂, clock, neighbours.

    Every text that is not a number or a C identifier reaches the header's comment through
    :func:`~swarmshape.symbolic.escape.c_comment`.
    """
    c = design.controller
    gains = c_comment(", ".join(f"{k} = {v:g}" for k, v in c.values(design.gains).items()))
    rate = control_rate(design, neighbours)
    return _template(
        "export_controller.h", name=c_comment(name), n=design.n, p=design.p, m=design.m, K=neighbours,
        rN=f"{design.gains.rN:g}", r=f"{design.gains.r:g}",
        params=c_comment(", ".join(map(str, c.model.parameters))), gains=gains, bounds=_bounds_note(c.bounds),
        hz=f"{rate.hertz:.0f}", region_rate="not estimated (no interior point at t = 0)" if np.isnan(rate.region)
        else f"{rate.region:.3g}", pair_rate=f"{rate.pair:.3g}", contacts=rate.contacts, fastest=f"{rate.fastest:.3g}",
        **names,
    )  # fmt: skip


def export_sources(design: Design, neighbours: int, name: str, seed: int = 0, *, prefix: str = DEFAULT_PREFIX) -> dict[str, str]:
    """The exported files' contents, by file name (nothing is written; ``prefix`` as :func:`prefix_names`)."""
    if isinstance(neighbours, bool) or not isinstance(neighbours, int) or neighbours < 1 or neighbours > 10_000:
        raise CodegenError(f"--neighbours: expected an integer from 1 to 10000, got {neighbours!r}")
    names = prefix_names(prefix)
    control, region = controller_functions(design)
    cg = ca.CodeGenerator(f"{prefix}_controller", {"with_header": False, "casadi_int": "long long int"})
    for fn in (design.pair, region, control):
        cg.add(fn)
    fns = (design.pair, region, control)
    sizes = {
        "sz_arg": max(f.sz_arg() for f in fns),
        "sz_res": max(f.sz_res() for f in fns),
        "sz_iw": max(max(f.sz_iw() for f in fns), 1),
        "sz_w": max(max(f.sz_w() for f in fns), 1),
    }
    source = (
        _template("export_prologue.c", name=c_comment(name), prefix=prefix)
        + cg.dump()
        + _template("export_wrappers.c", **sizes, prefix=prefix, MACRO=names["MACRO"])
    )
    c = design.controller
    rng = np.random.default_rng(seed)
    t = 0.5
    xo = c.path.at(t)[0]
    x = xo + rng.normal(scale=1.5, size=design.n)
    count = min(neighbours, 3)
    nx = x + rng.normal(scale=0.2, size=(count, design.n))
    nv = rng.normal(size=(count, design.n))
    main = _template(
        "export_main.c", t=repr(t), x=_c_list(x), v=_c_list(rng.normal(size=design.n)), th=_c_list(rng.uniform(0, 1, size=design.p)),
        alpha=repr(float(design.gains.alpha[0])), count=count, kk=count, nx=_c_list(nx), nv=_c_list(nv),
        prefix=prefix, MACRO=names["MACRO"],
    )  # fmt: skip
    return {
        f"{prefix}_controller.h": _header(design, neighbours, name, names),
        f"{prefix}_controller.c": source,
        "main.c": main,
        "Makefile": _template("export_Makefile", cflags=CFLAGS, prefix=prefix),
        "CMakeLists.txt": _template("export_CMakeLists.txt", prefix=prefix, PREFIX=names["PREFIX"]),
    }


def export_controller(design: Design, out_dir: Path, neighbours: int, name: str, *, prefix: str = DEFAULT_PREFIX) -> list[Path]:
    """Write the C99 controller for ``design`` into ``out_dir`` (see module docstring).

    Every file is generated before anything is written, then the set is written with
    :func:`~swarmshape.symbolic.files.write_set` (each file mode 0666 less the umask).

    Raises
    ------
    CodegenError
        When ``out_dir`` is a file or cannot be written, naming ``--out``; a bad ``prefix``
        (:func:`prefix_names`).
    """
    files = export_sources(design, neighbours, name, prefix=prefix)
    directory = prepare_output_dir(out_dir, error=CodegenError)
    try:
        return write_set(directory, files)
    except OSError as exc:
        raise CodegenError(f"--out: cannot write to {str(directory)!r}: {exc.strerror or exc}") from None
