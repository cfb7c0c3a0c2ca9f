"""Files written safely: atomic replacement of a file and of a set of files, output folders, JSON-safe numbers.

A leaf module: it imports nothing else of swarmshape, so every layer that writes files
(the code-generation cache and C export, the simulator's outputs, verification reports,
campaigns) shares it without an import running upward.

:func:`atomic_write` writes to a temporary file in the destination's own directory,
flushes it to disk and moves it into place with ``os.replace``: a reader sees the old
file or the new one, never a half-written one, and a failed write leaves the old file
and no temporary file behind.  The new file gets the mode any ordinary ``open(path,
"w")`` gives, 0666 less the process umask (0644 under the usual umask 022), read
without changing the umask.

:func:`write_set` replaces a *set* of files (a run's ``result.json``, ``trajectory.npz``
and figures; a report's three files; an exported controller; a campaign's summary) as
one: the new set is written whole into a staging folder beside the output folder, then
the two folders are swapped by renames, so the output folder holds the previous set or
the new one, never a mix.  In order:

1. A lock file ``.DIR.XXXXXXXXXXXX.lock`` (a random token) is created in DIR's parent and
   held with ``flock`` while the set is written; leftovers of writers that died (their lock
   is free: a killed process holds no lock) are removed first, and an output folder a
   killed writer had renamed away is put back.
2. Every file of the set is written into the staging folder ``.DIR.new-XXXXXXXXXXXX``
   (mode 0700 while written, DIR's own mode once complete), each fsynced.
3. Everything else in DIR is carried over into the staging folder: files by hard link
   (a copy where the file system refuses a link), symbolic links as links, folders
   recreated with their files linked.  Only the writer's own names (``owned``: the files
   of its earlier sets, e.g. an ``animation.gif`` the new run does not write) are left out.
   A user's file in DIR is therefore kept, never deleted; a FIFO, socket or device in DIR
   is refused before anything is written.
4. The folders are swapped atomically with ``renameat2(RENAME_EXCHANGE)`` (Linux), else by
   two renames (DIR to ``.DIR.old-XXXXXXXXXXXX``, the staging folder to DIR); SIGINT and
   SIGTERM are held over the swap.  The old folder, which now holds only the previous set
   and links to what was carried, is removed, then the lock.

A failure at any step before the swap (a full disk, ``RLIMIT_FSIZE``, a writer that
raises, SIGINT or SIGTERM) removes the staging folder and the lock and leaves DIR byte for
byte as it was.  A process killed outright (SIGKILL) cannot clean up: its staging folder
and lock are left in DIR's parent and the next :func:`write_set` of DIR removes them (and
restores DIR if it was killed between the two fallback renames).  DIR is refused when it
is a mount point or is (or holds) the working directory, which a rename would move.

SIGTERM, which ``timeout``, systemd and batch schedulers send, is handled as SIGINT:
:class:`~symbolic.interrupts.Interrupted` is the KeyboardInterrupt it raises, and :func:`~symbolic.interrupts.exit_status` is the
exit status of an interrupted command, 128 plus the signal's number (130 for SIGINT, 143
for SIGTERM), what a shell reports of a process the signal ended.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import fcntl
import fnmatch
import math
import os
import secrets
import shutil
import stat
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import numpy as np

from .interrupts import deferred, sigterm_raises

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


def atomic_write_at(dir_fd: int, name: str, data: bytes, *, mode: int, exclusive: bool = False, where: str = "") -> None:
    """Write ``name`` in the folder open as ``dir_fd`` (no path is looked up again): a temporary
    file there, created without following links and with ``mode`` whatever the umask, fsync,
    then a rename into place.

    ``exclusive``: link it into place only if ``name`` does not exist yet (``FileExistsError``
    otherwise), so that a reader never sees a partial file and two writers never replace each
    other's.  ``where`` names the folder in an error.
    """
    for _ in range(100):
        tmp = f".{name}.{secrets.token_hex(6)}.tmp{Path(name).suffix}"
        try:
            fd = os.open(
                tmp,
                os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0),
                mode,
                dir_fd=dir_fd,
            )
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"no free temporary name in {where!r}")
    try:
        try:
            os.fchmod(fd, mode)
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        if exclusive:
            os.link(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd, follow_symlinks=False)
        else:
            os.replace(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp, dir_fd=dir_fd)
    with contextlib.suppress(OSError):
        os.fsync(dir_fd)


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
    try:
        _replaceable(path)
    except OSError as exc:
        raise error(f"{option}: {exc}") from None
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


# ----------------------------------------------------------------------------- interrupts

#: A file of a set: its contents, or a function that writes them to the path it is given.
Member = bytes | str | Writer

#: The temporary names :func:`atomic_write` gives: leftovers of a killed writer, never carried over.
_ATOMIC_LEFTOVER = ".*.[0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f][0-9a-f].tmp*"

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _renameat2() -> Callable[..., int] | None:
    """libc's renameat2, or None where it has none (not Linux, a C library before glibc 2.28)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    except OSError:
        return None
    return getattr(libc, "renameat2", None)


def _exchange(a: Path, b: Path) -> bool:
    """Swap the folders ``a`` and ``b`` atomically; False where the system or file system cannot."""
    fn = _renameat2()
    if fn is None:
        return False
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _swap(staging: Path, target: Path, old: Path) -> None:
    """Put ``staging`` in ``target``'s place; the previous ``target`` ends at ``staging`` or ``old``."""
    if _exchange(staging, target):
        return
    os.rename(target, old)
    try:
        os.rename(staging, target)
    except BaseException:
        os.rename(old, target)
        raise


def _replaceable(path: Path) -> None:
    """Refuse an output folder that a rename cannot replace, in words for ``--out``.

    Raises
    ------
    OSError
        ``path`` is (or holds) the working directory, is a mount point, or its parent
        (where the set is staged) cannot be written.
    """
    real = Path(path).resolve()
    try:
        cwd = Path.cwd().resolve()
    except OSError:  # a deleted working directory holds nothing
        cwd = None
    if cwd is not None and (cwd == real or real in cwd.parents):
        raise OSError(
            f"{str(path)!r} is (or holds) the working directory, which replacing the output folder would move: "
            "choose a folder of its own, e.g. out/NAME"
        )
    parent = real.parent
    if parent == real or (real.exists() and os.stat(real).st_dev != os.stat(parent).st_dev):
        raise OSError(f"{str(path)!r} is a mount point, which a rename cannot replace: choose a folder inside it")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OSError(
            f"cannot write to {str(parent)!r}, where the new output set is staged beside {str(path)!r}: permission denied"
        )


class _Lock:
    """The lock file of one :func:`write_set` in the output folder's parent, held with flock while it writes."""

    def __init__(self, parent: Path, base: str) -> None:
        self.parent, self.base = parent, base
        clean_leftovers(parent / base)
        for _ in range(100):
            self.token = secrets.token_hex(6)
            self.path = parent / f".{base}.{self.token}.lock"
            try:
                self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o600)
                break
            except FileExistsError:
                continue
        else:
            raise FileExistsError(f"no free lock name beside {str(parent / base)!r}")
        fcntl.flock(self.fd, fcntl.LOCK_EX)

    @property
    def staging(self) -> Path:
        return self.parent / f".{self.base}.new-{self.token}"

    @property
    def old(self) -> Path:
        return self.parent / f".{self.base}.old-{self.token}"

    def release(self) -> None:
        """Remove the staging and old folders and the lock file (the target is never touched)."""
        for folder in (self.staging, self.old):
            _remove_tree(folder)
        self.path.unlink(missing_ok=True)
        os.close(self.fd)


def _remove_tree(folder: Path) -> None:
    if os.path.lexists(folder):
        shutil.rmtree(folder, ignore_errors=True)


def clean_leftovers(directory: str | os.PathLike[str]) -> list[Path]:
    """Remove what writers of ``directory``'s sets that were killed (SIGKILL, a power cut) left.

    A writer's lock file that nobody holds marks its staging and old folders as
    leftovers; when the output folder itself is missing (killed between the two fallback
    renames), the old folder is the previous set and is put back first.

    Returns
    -------
    list of Path
        The folders and lock files removed.
    """
    target = Path(directory)
    parent, base = target.parent, target.name
    removed: list[Path] = []
    try:
        with os.scandir(parent) as entries:
            locks = [e.name for e in entries if e.name.startswith(f".{base}.") and e.name.endswith(".lock")]
    except OSError:
        return removed
    for name in locks:
        token = name[len(base) + 2 : -len(".lock")]
        if len(token) != 12 or any(c not in "0123456789abcdef" for c in token):
            continue
        lock = parent / name
        try:
            fd = os.open(lock, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            continue
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # a live writer holds it
                continue
            old, new = parent / f".{base}.old-{token}", parent / f".{base}.new-{token}"
            if not os.path.lexists(target) and old.is_dir():
                os.rename(old, target)
            for folder in (new, old):
                if os.path.lexists(folder):
                    _remove_tree(folder)
                    removed.append(folder)
            lock.unlink(missing_ok=True)
            removed.append(lock)
        finally:
            os.close(fd)
    return removed


def write_member(path: Path, data: Member, encoding: str) -> None:
    """One file of a set, written whole into the staging folder and fsynced."""
    if callable(data):
        data(path)
        _fsync_file(path)
        return
    payload = data.encode(encoding) if isinstance(data, str) else bytes(data)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, FILE_MODE)
    with os.fdopen(fd, "wb") as fh:
        fh.write(payload)
        fh.flush()
        os.fsync(fh.fileno())


def _carry(src: str, dst: Path) -> None:
    """``src`` into the new folder as ``dst``: a file by hard link (a copy where none can be made),
    a symbolic link as a link, a folder recreated with its entries carried."""
    st = os.lstat(src)
    if stat.S_ISLNK(st.st_mode):
        os.symlink(os.readlink(src), dst)
    elif stat.S_ISREG(st.st_mode):
        try:
            os.link(src, dst, follow_symlinks=False)
        except OSError:
            shutil.copy2(src, dst, follow_symlinks=False)
    elif stat.S_ISDIR(st.st_mode):
        os.mkdir(dst, 0o700)
        with os.scandir(src) as entries:
            for entry in entries:
                _carry(entry.path, dst / entry.name)
        os.chmod(dst, stat.S_IMODE(st.st_mode))
    else:
        raise OSError(f"{src!r} is not a file, a link or a folder, and cannot be carried into the new output set: move it out")


def write_set(
    directory: str | os.PathLike[str],
    files: Mapping[str, Member],
    *,
    owned: Iterable[str] = (),
    encoding: str = "utf-8",
) -> list[Path]:
    """Replace the set of files in ``directory`` by ``files``, as one (see the module docstring).

    Parameters
    ----------
    directory
        The output folder; created (with its parents) when missing.
    files
        The new set: file name -> contents (``str`` is encoded with ``encoding``) or a
        function that writes the file at the path it is given.  Written in this order.
    owned
        Names (shell patterns) of files of the writer's earlier sets that this set does not
        write (e.g. ``animation.gif``): left out of the new folder.  Every other entry of
        ``directory`` is carried over.
    encoding
        Encoding of a ``str``.

    Returns
    -------
    list of Path
        ``directory / name`` for each file of ``files``.

    Raises
    ------
    OSError
        When a file cannot be written (a full disk, a file size limit, permissions), an entry
        cannot be carried, or ``directory`` cannot be replaced by a rename (:func:`_replaceable`);
        also whatever a writer raises, and :class:`~symbolic.interrupts.Interrupted`.  ``directory`` is then as it
        was, and no staging folder or lock is left.
    """
    names = list(files)
    for name in names:
        if not name or name in (".", "..") or "/" in name or os.sep in name:
            raise ValueError(f"files: expected plain file names, got {name!r}")
    target = Path(directory)
    target.mkdir(parents=True, exist_ok=True)
    real = target.resolve()
    _replaceable(real)
    left_out = [*names, *owned, _ATOMIC_LEFTOVER]
    with sigterm_raises():
        lock = _Lock(real.parent, real.name)
        try:
            staging = lock.staging
            os.mkdir(staging, 0o700)
            for name in names:
                write_member(staging / name, files[name], encoding)
            with os.scandir(real) as entries:
                for entry in entries:
                    if not any(fnmatch.fnmatchcase(entry.name, p) for p in left_out):
                        _carry(entry.path, staging / entry.name)
            os.chmod(staging, stat.S_IMODE(os.stat(real).st_mode))
            _fsync_directory(staging)
            with deferred():
                _swap(staging, real, lock.old)
                _fsync_directory(real.parent)
        finally:
            lock.release()
    return [target / name for name in names]
