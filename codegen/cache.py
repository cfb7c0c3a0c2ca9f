"""Compile generated C into a content-addressed cache, atomically.

Three steps, kept apart (as PyDy does): the caller produces source text; :func:`compile`
writes it into a fresh temporary directory and runs the compiler there; the shared
library is moved into the cache under a name that hashes the source, the compiler's
identity and the flags.  A library is only ever loaded after its recorded SHA-256 digest
matches the bytes on disk, so a truncated or corrupt file is rebuilt, never loaded;
two processes building the same design at once each compile privately and the last
``os.replace`` wins with identical bytes.

The cache is ``$SWARMSHAPE_CACHE``, else ``$XDG_CACHE_HOME/swarmshape``, else
``~/.cache/swarmshape``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from swarmshape.symbolic.files import atomic_write
from swarmshape.symbolic.store import cache_dir

from .translate import CodegenError

#: -O3 and not -O2: the same numbers bit for bit (no -ffast-math, no FMA on baseline x86-64,
#: -std=c99 keeps contraction off) and faster whole steps, measured back to back (session 15,
#: best of 3-5): paper-circle's DOPRI5 0.355 -> 0.329 s, 1,000 robots DOPRI5 1.53 -> 1.34 s,
#: 10,000 robots multirate 3.54 -> 3.36 s; a design's library takes 1.66 s to compile
#: against 1.28 s.  (-march=native was tried in session 14: slower here, and its FMAs round
#: differently.)
CFLAGS = (
    "-O3",
    "-fPIC",
    "-shared",
    "-std=c99",
    "-fno-semantic-interposition",
)  # the last: CasADi's helpers (casadi_sq, ...) inlined


class CompilerWarning(UserWarning):
    """No C compiler: the CasADi virtual machine is used instead."""


def find_compiler() -> str | None:
    """The C compiler to use: ``$CC`` if set, else ``gcc`` or ``cc`` on PATH."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    return shutil.which("gcc") or shutil.which("cc")


@lru_cache(maxsize=8)
def _compiler_identity(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30, check=False)
    except OSError as exc:
        raise CodegenError(f"compiler {cc!r} cannot be run: {exc}") from None
    return f"{os.path.realpath(cc)}\n{out.stdout.splitlines()[0] if out.stdout else ''}"


_warned = False


def warn_no_compiler() -> None:
    """Say once per process that the VM is used for want of a compiler."""
    global _warned
    if not _warned:
        _warned = True
        warnings.warn(
            "no C compiler found (gcc, cc or $CC): using CasADi's virtual machine, which is slower",
            CompilerWarning,
            stacklevel=3,
        )


@dataclass(frozen=True)
class Library:
    """A compiled shared library in the cache, and whether this call built it."""

    path: Path
    built: bool
    key: str


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _location(source: str, name: str, cc: str, flags: tuple[str, ...]) -> tuple[str, Path]:
    key = hashlib.sha256("\0".join([source, _compiler_identity(cc), *flags]).encode()).hexdigest()[:24]
    return key, cache_dir() / f"{name}-{key}.so"


def _cached(source: str, name: str, cc: str, flags: tuple[str, ...]) -> Library | None:
    """The verified library of these flags in the cache, if there is one."""
    key, lib = _location(source, name, cc, flags)
    digest_file = lib.with_suffix(".sha256")
    if lib.exists() and digest_file.exists():
        try:
            if digest_file.read_text().strip() == _digest(lib):
                return Library(lib, False, key)
        except OSError:
            pass
    return None


def compile_shared(source: str, name: str, extra_flags: tuple[str, ...] = (), openmp: bool = False) -> Library:
    """Compile ``source`` into ``<cache>/<name>-<hash>.so`` unless a verified copy exists.

    ``openmp``: with ``-fopenmp`` (the generated C's ``#pragma omp`` loops), or, when the
    compiler refuses it, without (the same loops on one thread); either library in the
    cache is used as it is.

    Raises
    ------
    CodegenError
        When no compiler is found, or with the compiler's own message when it fails.
    """
    cc = find_compiler()
    if cc is None:
        raise CodegenError("no C compiler found (gcc, cc or $CC)")
    if openmp:
        for flags in ((*extra_flags, "-fopenmp"), tuple(extra_flags)):  # the serial one: this compiler refused OpenMP
            cached = _cached(source, name, cc, CFLAGS + flags)
            if cached is not None:
                return cached
        try:
            return compile_shared(source, name, (*extra_flags, "-fopenmp"))
        except CodegenError:
            return compile_shared(source, name, extra_flags)
    flags = CFLAGS + tuple(extra_flags)
    cached = _cached(source, name, cc, flags)
    if cached is not None:
        return cached
    key, lib = _location(source, name, cc, flags)
    root = lib.parent
    digest_file = lib.with_suffix(".sha256")
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="swarmshape-build-") as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(source, encoding="utf-8")
        out = Path(tmp) / f"{name}.so"
        proc = subprocess.run([cc, *flags, "-o", str(out), str(src), "-lm"], capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            msg = (proc.stderr or proc.stdout).strip()
            raise CodegenError(f"compiler {os.path.basename(cc)} failed (exit {proc.returncode}): {msg[-4000:]}")
        data = out.read_bytes()
        # The library first, then its digest: a digest on disk always describes a complete library.
        atomic_write(lib, data)
        atomic_write(digest_file, hashlib.sha256(data).hexdigest() + "\n")
    return Library(lib, True, key)
