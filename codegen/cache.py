"""Compile generated C into a content-addressed cache, atomically.

Three steps, kept apart (as PyDy does): the caller produces source text; :func:`compile`
writes it into a fresh temporary directory and runs the compiler there; the shared
library is moved into the cache under a name that hashes the source, the compiler's
identity and the flags.  A library is only ever loaded after its recorded SHA-256 digest
matches the bytes read from the descriptor that is then loaded, so a truncated or corrupt
file is rebuilt, never loaded; two processes building the same design at once each
compile privately and the last ``os.replace`` wins with identical bytes.

The cache is ``$SWARMSHAPE_CACHE``, else ``$XDG_CACHE_HOME/swarmshape``, else
``~/.cache/swarmshape``, used only when it is the user's own
(:mod:`swarmshape.symbolic.cachedir`): a library or digest another user could have
written is never loaded.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from swarmshape.symbolic.cachedir import (
    CacheFolder,
    Untrusted,
    cache_folder,
    distrust,
    private_folder,
    refused,
    unwritable,
)
from swarmshape.symbolic.store import cache_dir as cache_dir

from .translate import CodegenError

#: -O3 and not -O2: the same numbers bit for bit (no -ffast-math, no FMA on baseline x86-64,
#: -std=c99 keeps contraction off) and faster whole steps, measured back to back (best of
#: 3-5): paper-circle's DOPRI5 0.355 -> 0.329 s, 1,000 robots DOPRI5 1.53 -> 1.34 s,
#: 10,000 robots multirate 3.54 -> 3.36 s; a design's library takes 1.66 s to compile
#: against 1.28 s.  (-march=native is slower here, and its FMAs round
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
    """A compiled shared library in the cache, checked, and whether this call built it.

    Attributes
    ----------
    path
        Its file in the cache.
    built
        Whether this call compiled it.
    key
        The hash in its name (of the source, the compiler and the flags).
    loadable
        The name to load it by (``ctypes.CDLL``, ``casadi.external``): a link, in this
        process's private folder, to the descriptor whose owner, mode and bytes were
        checked, so the file loaded is the file checked even if the cache's path changes
        meanwhile.  ``path`` itself where ``/proc/self/fd`` does not exist.
    """

    path: Path
    built: bool
    key: str
    loadable: str


#: The checked libraries of this process: (path, digest) -> the name they are loaded by.
#: Their descriptors stay open, so a name never comes to mean another file.
_loadable: dict[tuple[str, str], str] = {}


def _key(source: str, cc: str, flags: tuple[str, ...]) -> str:
    return hashlib.sha256("\0".join([source, _compiler_identity(cc), *flags]).encode()).hexdigest()[:24]


def _load_name(folder: CacheFolder, file: str, fd: int, digest: str) -> str:
    """The name :attr:`Library.loadable` for the checked descriptor ``fd`` (taken over)."""
    memo = (str(folder.path / file), digest)
    if memo in _loadable:
        os.close(fd)  # the same bytes are loaded already, from a descriptor held open
        return _loadable[memo]
    if not os.path.isdir("/proc/self/fd"):
        os.close(fd)
        name = str(folder.path / file)
    else:
        private = private_folder()
        link = f"{Path(file).stem}.fd{fd}.so"  # casadi.external appends .so to a name without it
        os.symlink(f"/proc/self/fd/{fd}", link, dir_fd=private.fd)
        name = str(private.path / link)
    _loadable[memo] = name
    return name


def _checked(folder: CacheFolder, name: str, key: str) -> Library | None:
    """The library ``name`` of ``folder`` if it is the user's own file and matches its recorded digest.

    Raises
    ------
    Untrusted
        When the library or its digest is a link or not the user's own file.
    """
    lib = f"{name}-{key}.so"
    try:
        recorded = folder.read(f"{name}-{key}.sha256")
        fd = folder.open(lib) if recorded is not None else None
    except OSError:
        return None  # unreadable: built again and replaced
    if fd is None:
        return None
    try:
        with open(fd, "rb", closefd=False) as fh:
            digest = hashlib.sha256(fh.read()).hexdigest()
    except BaseException:
        os.close(fd)
        raise
    if recorded.decode("ascii", "replace").strip() != digest:
        os.close(fd)
        return None
    return Library(folder.path / lib, False, key, _load_name(folder, lib, fd, digest))


def _cached(source: str, name: str, cc: str, flags: tuple[str, ...]) -> Library | None:
    """The checked library of these flags in the cache, if there is one."""
    key = _key(source, cc, flags)
    folder = cache_folder()
    try:
        return _checked(folder, name, key)
    except Untrusted as exc:
        distrust(exc)  # raises for $SWARMSHAPE_CACHE; else the private folder, empty
        return None


def compile_shared(source: str, name: str, extra_flags: tuple[str, ...] = (), openmp: bool = False) -> Library:
    """Compile ``source`` into ``<cache>/<name>-<hash>.so`` unless a checked copy exists.

    ``openmp``: with ``-fopenmp`` (the generated C's ``#pragma omp`` loops), or, when the
    compiler refuses it, without (the same loops on one thread); either library in the
    cache is used as it is.

    The cache is :func:`~swarmshape.symbolic.cachedir.cache_folder`: a library is loaded
    only from the user's own folder and file (see :class:`Library`); a cache that cannot
    be written is replaced by a private temporary folder, said once.

    Raises
    ------
    CodegenError
        When no compiler is found, or with the compiler's own message when it fails.
    CacheError
        When ``$SWARMSHAPE_CACHE``, or a file in it, is not the user's own.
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
    key = _key(source, cc, flags)
    with tempfile.TemporaryDirectory(prefix="swarmshape-build-") as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(source, encoding="utf-8")
        out = Path(tmp) / f"{name}.so"
        proc = subprocess.run([cc, *flags, "-o", str(out), str(src), "-lm"], capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            msg = (proc.stderr or proc.stdout).strip()
            raise CodegenError(f"compiler {os.path.basename(cc)} failed (exit {proc.returncode}): {msg[-4000:]}")
        data = out.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    folder = cache_folder()
    for _ in range(2):  # the cache's folder, else (said once) the private one
        try:
            # The library first, then its digest: a digest on disk always describes a complete library.
            folder.write(f"{name}-{key}.so", data)
            folder.write(f"{name}-{key}.sha256", (digest + "\n").encode())
            break
        except OSError as exc:
            folder = unwritable(folder, exc)
    for _ in range(100):
        try:
            lib = _checked(folder, name, key)
        except Untrusted as exc:
            raise refused(exc) from None  # replaced meanwhile by a file that is not the user's own
        if lib is not None:
            return dataclasses.replace(lib, built=True)
        # Another process replaced the library between its digest and our reading of it: read again.
    raise CodegenError(f"{name}: the library in {str(folder.path)!r} changes faster than it can be checked")
