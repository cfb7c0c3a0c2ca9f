"""Derived results kept on disk, so that a warm run does not derive them again.

Some derivations are deterministic and slow: the same region and seed give the same
:class:`~swarmshape.symbolic.Geometry` (sampled: 0.3 s for the paper's circle), the same
pair terms the same proof of antisymmetry (expanded: 0.1 s).  :func:`stored` keeps such a
result in the cache directory (:func:`cache_dir`, beside the compiled libraries of
:mod:`codegen.cache`), under a name that hashes

* a canonical text of the inputs (:func:`canonical`: SymPy's ``srepr``, which keeps
  every assumption, of each expression; each dataclass field by name; numbers by
  ``repr``), and
* a fingerprint of the code that computes it (the source of ``symbolic`` and
  ``codegen``) and of the libraries it uses (Python, SymPy, NumPy, SciPy, CasADi).

Only results made of numbers, strings and plain containers are stored, not SymPy
expressions: unpickling an expression calls its constructors again, which may
canonicalise it into another (equal, but differently ordered) tree, and code generated
from that would round differently (measured: a derived ``Controller`` came back
structurally different in 5 of its terms).

The canonical text is stored with the result and compared on reading, so a result is
returned only for exactly the inputs it was computed from.  Inputs that have no
canonical text (a callable, an unknown type) are computed and not stored; a file that
cannot be read back (truncated, from an incompatible pickle) is computed again and
replaced; a cache that cannot be written is only not written.  Files are written by
:func:`~swarmshape.symbolic.files.atomic_write`.

The files are pickles, read only from the user's own cache directory, the same trust as
the shared libraries loaded from it.  ``SWARMSHAPE_STORE=0`` turns the store off (every
result computed, nothing read or written).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import pickle
import sys
from collections.abc import Callable, Mapping
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import TypeVar

import numpy as np
import sympy as sp

from .files import atomic_write

T = TypeVar("T")

#: The subdirectory of :func:`cache_dir` holding the derived results.
STORE_DIR = "derived"


def cache_dir() -> Path:
    """The cache directory: ``$SWARMSHAPE_CACHE``, else ``$XDG_CACHE_HOME/swarmshape``, else
    ``~/.cache/swarmshape`` (created by the first write)."""
    env = os.environ.get("SWARMSHAPE_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "swarmshape"


def canonical(obj: object) -> str:
    """A text that determines ``obj``: equal texts for equal inputs of the derivations.

    SymPy objects by :func:`sympy.srepr` (names, assumptions and structure), dataclasses
    by type and fields (not by cached attributes), tuples, lists and mappings by their
    items, NumPy arrays by dtype, shape and bytes, and ``None``, booleans, integers,
    floats (``repr``: every bit) and strings by ``repr``.

    Raises
    ------
    TypeError
        For anything else (a function, an object of unknown type): such an input is not
        stored.
    """
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return f"{type(obj).__name__}:{obj!r}"
    if isinstance(obj, (sp.Basic, sp.MatrixBase)):
        return sp.srepr(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = ",".join(f"{f.name}={canonical(getattr(obj, f.name))}" for f in dataclasses.fields(obj))
        return f"{type(obj).__module__}.{type(obj).__qualname__}({fields})"
    if isinstance(obj, (tuple, list)):
        return f"{type(obj).__name__}[{','.join(canonical(v) for v in obj)}]"
    if isinstance(obj, Mapping):
        items = sorted((canonical(k), canonical(v)) for k, v in obj.items())
        return "{" + ",".join(f"{k}:{v}" for k, v in items) + "}"
    if isinstance(obj, np.ndarray):
        return f"ndarray[{obj.dtype.str},{obj.shape},{np.ascontiguousarray(obj).tobytes().hex()}]"
    if isinstance(obj, np.generic):
        return canonical(obj.item())
    raise TypeError(f"no canonical text for a {type(obj).__name__}")


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "-"


@lru_cache(maxsize=1)
def fingerprint() -> str:
    """A hash of the code the stored results depend on: the ``symbolic`` and ``codegen``
    sources beside this module and the versions of Python and of the libraries they use."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent.parent
    for folder in ("symbolic", "codegen"):
        for path in sorted((root / folder).rglob("*")):
            if path.suffix in (".py", ".c", ".h") and path.is_file():
                h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    h.update(sys.version.encode())
    for dist in ("sympy", "numpy", "scipy", "casadi", "mpmath"):
        h.update(f"{dist}={_version(dist)}\0".encode())
    return h.hexdigest()


def enabled() -> bool:
    """Whether results are read from and written to the store (``SWARMSHAPE_STORE`` is not ``0``)."""
    return os.environ.get("SWARMSHAPE_STORE", "1") != "0"


def location(kind: str, key: str) -> Path:
    """Where the result of ``kind`` for the canonical text ``key`` is kept."""
    digest = hashlib.sha256(f"{kind}\0{fingerprint()}\0{key}".encode()).hexdigest()[:32]
    return cache_dir() / STORE_DIR / f"{kind}-{digest}.pickle"


def stored(kind: str, inputs: object, compute: Callable[[], T]) -> T:
    """``compute()``, or the result it gave before for the same ``inputs`` and code.

    Parameters
    ----------
    kind
        The name of the derivation (a file-name prefix: ``"geometry"``, ``"antisymmetric"``).
    inputs
        Everything the result depends on besides the code (:func:`canonical` of it keys
        the result).
    compute
        The derivation; what it raises propagates and nothing is stored.
    """
    if not enabled():
        return compute()
    try:
        key = canonical(inputs)
    except TypeError:
        return compute()
    path = location(kind, key)
    try:
        with open(path, "rb") as fh:
            kept_key, value = pickle.load(fh)
        if kept_key == key:
            return value
    except Exception:  # noqa: BLE001 - a missing or unreadable file of any kind is computed again
        pass
    value = compute()
    try:
        data = pickle.dumps((key, value), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # noqa: BLE001 - a result holding something unpicklable is only not stored
        return value
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, data)
    except OSError:
        pass
    return value
