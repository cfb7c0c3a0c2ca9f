"""Files written safely: atomic replacement, output folders, JSON-safe numbers.

A leaf module: it imports nothing else of swarmshape, so every layer that writes files
(the code-generation cache and C export, the simulator's outputs, verification reports,
campaigns) shares it without an import running upward.

:func:`atomic_write` writes to a temporary file in the destination's own directory,
flushes it to disk and moves it into place with ``os.replace``: a reader sees the old
file or the new one, never a half-written one, and a failed write leaves the old file
and no temporary file behind.  The new file gets the mode any ordinary ``open(path,
"w")`` gives, 0666 less the process umask (0644 under the usual umask 022), read
without changing the umask.
"""

from __future__ import annotations

import contextlib
import math
import os
import secrets
from collections.abc import Callable
from pathlib import Path

import numpy as np

#: Requested mode of a new file; the kernel removes the umask's bits (open(2)).
FILE_MODE = 0o666

Writer = Callable[[Path], None]


def _create_temporary(path: Path) -> tuple[int, Path]:
    """A new, empty, exclusively created file next to ``path``, and its descriptor.

    The temporary name starts with a dot and keeps ``path``'s extension last, because
    some writers (matplotlib, Pillow) infer the format from it.
    """
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp{path.suffix}")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), FILE_MODE), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name next to {str(path)!r}")


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_directory(directory: Path) -> None:
    # Makes the rename itself durable; some file systems refuse to open or sync a directory.
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str | os.PathLike[str], data: bytes | str | Writer, *, encoding: str = "utf-8") -> Path:
    """Write ``path`` atomically: a temporary file in the same directory, fsync, ``os.replace``.

    Parameters
    ----------
    path
        The file to create or replace; its directory must exist.
    data
        The contents (``str`` is encoded with ``encoding``), or a function that writes
        the contents to the temporary path it is given (for writers such as
        ``Figure.savefig`` or ``pyarrow.parquet.write_table`` that want a path).  Such a
        function should write into the file it is given, not replace it.
    encoding
        Encoding of a ``str``.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OSError
        When the directory cannot be written or the write fails (also whatever ``data``
        raises); the old file, if any, is then untouched and no temporary file is left.
    """
    path = Path(path)
    fd, tmp = _create_temporary(path)
    try:
        if callable(data):
            os.close(fd)
            fd = -1
            data(tmp)
            _fsync_file(tmp)
        else:
            payload = data.encode(encoding) if isinstance(data, str) else bytes(data)
            with os.fdopen(fd, "wb") as fh:
                fd = -1  # owned by fh from here on
                fh.write(payload)
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        tmp.unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)
    return path


def prepare_output_dir(path: str | os.PathLike[str], *, error: type[Exception] = OSError, option: str = "--out") -> Path:
    """Create the output directory ``path`` (or accept an existing one) before any work is done.

    Parameters
    ----------
    path
        The directory; missing parents are created.
    error
        The exception class raised (each layer passes its own, e.g. a ``SwarmshapeError``
        that the CLI reports as one line).
    option
        The option named in the message.

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Raises
    ------
    error
        When ``path`` is a file, cannot be created, or is not writable.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise error(f"{option}: expected a directory, got the file {str(path)!r}")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise error(f"{option}: cannot create {str(path)!r}: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise error(f"{option}: cannot write to {str(path)!r}: permission denied")
    return path


def finite_or_none(value: object) -> object:
    """Replace non-finite numbers by None, in nested dicts, lists and tuples too, and numpy
    scalars by Python ones: a NaN is never reported as a result, and JSON can hold it.

    Parameters
    ----------
    value
        A number, or a dict, list or tuple of them (nested); tuples become lists.

    Returns
    -------
    object
        The same structure with every NaN and ±inf replaced by None.
    """
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    if isinstance(value, np.generic):
        return finite_or_none(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
