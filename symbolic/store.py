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
replaced; a cache that cannot be written is only not written.

A pickle runs code when it is loaded, so a file is unpickled only when three things
hold, checked on its bytes first (:func:`unseal`): it is read from a descriptor of the
user's own file in the user's own folder (:mod:`~swarmshape.symbolic.cachedir`), its key
text is the inputs' canonical text, and its HMAC-SHA256 (over its name and bytes, with a
per-user secret kept 0600 beside the results, :data:`KEY_FILE`) is right.  A file that
fails the last two is computed again and replaced; one that fails the first is refused
(see :func:`~swarmshape.symbolic.cachedir.distrust`).  ``SWARMSHAPE_STORE=0`` turns the
store off (every result computed, nothing read or written).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import hmac
import os
import pickle
import secrets
import sys
from collections.abc import Callable, Mapping
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import TypeVar

import numpy as np
import sympy as sp

from .cachedir import CacheFolder, Untrusted, cache_folder, configured, distrust, private_folder

T = TypeVar("T")

#: The subdirectory of :func:`cache_dir` holding the derived results.
STORE_DIR = "derived"


def cache_dir() -> Path:
    """The cache directory asked for: ``$SWARMSHAPE_CACHE``, else ``$XDG_CACHE_HOME/swarmshape``,
    else ``~/.cache/swarmshape`` (:func:`~swarmshape.symbolic.cachedir.configured`; the
    folder used is :func:`~swarmshape.symbolic.cachedir.cache_folder`, created by the first
    use, or a private one when this is not the user's own)."""
    return configured()[0]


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


#: The first bytes of a stored result; then its MAC, the length and text of its key, the pickle.
MAGIC = b"swarmshape-derived-1\n"
#: The per-user secret of the MACs, in :data:`STORE_DIR` (mode 0600, created once).
KEY_FILE = "hmac.key"
_MAC_SIZE = 32


def file_name(kind: str, key: str) -> str:
    """The file name of the result of ``kind`` for the canonical text ``key`` (in :data:`STORE_DIR`)."""
    digest = hashlib.sha256(f"{kind}\0{fingerprint()}\0{key}".encode()).hexdigest()[:32]
    return f"{kind}-{digest}.pickle"


def location(kind: str, key: str) -> Path:
    """Where the result of ``kind`` for the canonical text ``key`` is kept (in the configured cache)."""
    return cache_dir() / STORE_DIR / file_name(kind, key)


def _secret(folder: CacheFolder) -> bytes:
    """The MAC key of ``folder``: read, or made (32 random bytes, 0600) by the first process to need it."""
    for _ in range(3):
        kept = folder.read(KEY_FILE)
        if kept is not None and len(kept) == _MAC_SIZE:
            return kept
        if kept is not None:  # damaged: only this user can write here, so replace it
            os.unlink(KEY_FILE, dir_fd=folder.fd)
        with contextlib.suppress(FileExistsError):
            folder.write(KEY_FILE, secrets.token_bytes(_MAC_SIZE), exclusive=True)
    raise OSError(f"{str(folder.path / KEY_FILE)!r}: cannot be made")


def _mac(secret: bytes, name: str, body: bytes) -> bytes:
    return hmac.new(secret, name.encode() + b"\0" + body, hashlib.sha256).digest()


def seal(secret: bytes, name: str, key: str, data: bytes) -> bytes:
    """The file ``name`` holding ``data`` (a pickle) for the canonical text ``key``, MAC'd with ``secret``."""
    text = key.encode()
    body = len(text).to_bytes(8, "big") + text + data
    return MAGIC + _mac(secret, name, body) + body


def unseal(secret: bytes, name: str, key: str, blob: bytes) -> bytes | None:
    """The pickle in ``blob`` when it is the file ``name`` for ``key`` and its MAC is right, else None.

    Nothing in ``blob`` is unpickled: the key is compared as text and the MAC over the
    bytes, so only a file this user's processes wrote for exactly these inputs passes.
    """
    if not blob.startswith(MAGIC) or len(blob) < len(MAGIC) + _MAC_SIZE + 8:
        return None
    mac, body = blob[len(MAGIC) : len(MAGIC) + _MAC_SIZE], blob[len(MAGIC) + _MAC_SIZE :]
    size = int.from_bytes(body[:8], "big")
    if body[8 : 8 + size] != key.encode():
        return None
    if not hmac.compare_digest(mac, _mac(secret, name, body)):
        return None
    return body[8 + size :]


def _folder() -> CacheFolder:
    """The checked :data:`STORE_DIR` of the cache (the private folder after a refusal, said once)."""
    for _ in range(2):
        root = cache_folder()
        try:
            return root.subfolder(STORE_DIR)
        except Untrusted as exc:
            distrust(exc)
    return private_folder().subfolder(STORE_DIR)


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

    Raises
    ------
    CacheError
        When ``$SWARMSHAPE_CACHE``, its :data:`STORE_DIR` or the file is not the user's own.
    """
    if not enabled():
        return compute()
    try:
        key = canonical(inputs)
    except TypeError:
        return compute()
    name = file_name(kind, key)
    try:
        folder: CacheFolder | None = _folder()
    except OSError:
        folder = None  # the store's folder cannot be made: computed, not stored
    data = secret = None
    for _ in range(2):  # the cache's folder, else (a file refused, said once) the private one
        if folder is None:
            break
        try:
            secret = _secret(folder)
            blob = folder.read(name)
            data = unseal(secret, name, key, blob) if blob is not None else None
            break
        except Untrusted as exc:
            folder, secret = distrust(exc).subfolder(STORE_DIR), None
        except OSError:
            break  # unreadable (or no secret can be made): computed again
    if data is not None:
        try:
            return pickle.loads(data)
        except Exception:  # noqa: BLE001 - this user's own file from an incompatible pickle: computed again
            pass
    value = compute()
    if folder is None or secret is None:
        return value
    try:
        data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # noqa: BLE001 - a result holding something unpicklable is only not stored
        return value
    try:
        folder.write(name, seal(secret, name, key, data))
    except OSError:
        pass  # a cache that cannot be written is only not written
    return value
