"""The cache folder, trusted only when it is the user's own.

The cache holds compiled libraries (:mod:`codegen.cache`) and derived results
(:mod:`symbolic.store`): loading either runs its code as the user.  So nothing is read
from or written to a folder that another user could have written:

* the folder (``$SWARMSHAPE_CACHE``, else ``$XDG_CACHE_HOME/swarmshape``, else
  ``~/.cache/swarmshape``) and its subfolders must be real folders (not symbolic links),
  owned by the effective user and not writable by group or others; the folders swarmshape
  creates get mode 0700, whatever the umask;
* the folder is opened once (``O_NOFOLLOW``), checked on its descriptor (``fstat``), and
  every file in it is opened relative to that descriptor (``dir_fd``), also with
  ``O_NOFOLLOW``, and checked on its own descriptor before a byte is read: renaming or
  replacing a folder on the way after the check changes nothing;
* files are written 0600 (a temporary file and ``os.replace``, both in the checked folder).

A folder or file that fails the checks is refused with one line naming it and the fix
(:class:`CacheError`) when it is ``$SWARMSHAPE_CACHE``; the default location is replaced
by a private temporary folder instead, said once (:class:`CacheWarning`).  A folder that
passes the checks but cannot be written (read-only, no permission, a file in the way)
is also replaced by a private temporary folder, said once: the run compiles there and
the folder is removed at exit.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import os
import secrets
import shutil
import stat
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

from .errors import SwarmshapeError
from .files import atomic_write_at

#: Mode of the folders swarmshape creates in the cache, and of its files.
DIR_MODE = 0o700
FILE_MODE = 0o600

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_DIRECTORY = getattr(os, "O_DIRECTORY", 0)


class CacheError(SwarmshapeError):
    """The cache folder, or a file in it, could have been written by another user."""


class CacheWarning(UserWarning):
    """The cache folder is not used: a private temporary folder is, for this run."""


class Untrusted(Exception):
    """A folder or file that fails the checks: ``reason`` says why, ``fix`` what to do."""

    def __init__(self, path: Path, reason: str, fix: str) -> None:
        super().__init__(f"{str(path)!r}: {reason}")
        self.path, self.reason, self.fix = path, reason, fix


def configured() -> tuple[Path, bool]:
    """The cache folder asked for, and whether ``$SWARMSHAPE_CACHE`` asked for it."""
    env = os.environ.get("SWARMSHAPE_CACHE")
    if env:
        return Path(env), True
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "swarmshape", False


def _owner(uid: int) -> str:
    try:
        import pwd

        return f"{pwd.getpwuid(uid).pw_name} (uid {uid})"
    except (ImportError, KeyError):
        return f"uid {uid}"


def check(path: Path, st: os.stat_result, *, folder: bool) -> None:
    """Raise :class:`Untrusted` unless ``st`` (of ``path``) is the user's own folder or regular file.

    Owned by the effective user, not writable by group or others, and of the expected
    type (a symbolic link is neither).
    """
    kind = "folder" if folder else "file"
    fix = "remove it (swarmshape writes it again)" if not folder else "set SWARMSHAPE_CACHE to a folder of your own"
    if stat.S_ISLNK(st.st_mode):
        raise Untrusted(path, "a symbolic link", f"{fix}, not a link")
    if not (stat.S_ISDIR if folder else stat.S_ISREG)(st.st_mode):
        raise Untrusted(path, f"not a {'folder' if folder else 'regular file'}", fix)
    me = os.geteuid()
    if st.st_uid != me:
        raise Untrusted(path, f"the {kind} is owned by {_owner(st.st_uid)}, not by you (uid {me})", fix)
    if st.st_mode & 0o022:
        mode = stat.S_IMODE(st.st_mode)
        raise Untrusted(path, f"the {kind} is writable by group or others (mode {mode:04o})", f"chmod go-w it, or {fix}")


def _open_folder(name: str | Path, dir_fd: int | None, shown: Path) -> int:
    """A checked descriptor of the folder ``name`` (relative to ``dir_fd``), not following a link.

    Raises
    ------
    Untrusted
        When it is a link or not the user's own folder.
    OSError
        When it cannot be opened (missing, or not a folder).
    """
    try:
        fd = os.open(name, os.O_RDONLY | _DIRECTORY | _NOFOLLOW | _CLOEXEC, dir_fd=dir_fd)
    except OSError as exc:
        # O_NOFOLLOW with O_DIRECTORY refuses a link with ELOOP or ENOTDIR: say which it was.
        if exc.errno in (errno.ELOOP, errno.ENOTDIR) and stat.S_ISLNK(os.lstat(name, dir_fd=dir_fd).st_mode):
            raise Untrusted(shown, "a symbolic link", "set SWARMSHAPE_CACHE to a folder of your own, not a link") from None
        raise
    try:
        check(shown, os.fstat(fd), folder=True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _open_or_create_folder(path: Path) -> int:
    """Open ``path`` as a checked folder, creating the missing folders on the way (0700)."""
    path = Path(os.path.abspath(path))
    missing: list[Path] = []
    probe = path
    while not os.path.lexists(probe) and probe != probe.parent:
        missing.append(probe)
        probe = probe.parent
    for folder in reversed(missing):
        try:
            os.mkdir(folder, DIR_MODE)
        except FileExistsError:
            continue  # made meanwhile by another process: checked below like any folder
        # The folder is new and ours: the umask removed bits, chmod sets exactly DIR_MODE.
        fd = _open_folder(folder, None, folder)
        try:
            os.fchmod(fd, DIR_MODE)
        finally:
            os.close(fd)
    return _open_folder(path, None, path)


@dataclass(frozen=True)
class CacheFolder:
    """A checked, open folder of the cache: every file is opened relative to ``fd``.

    Attributes
    ----------
    path
        The folder's path (for messages and as the files' names).
    fd
        The folder's descriptor, open for the life of the process.
    """

    path: Path
    fd: int

    def subfolder(self, name: str) -> CacheFolder:
        """The checked subfolder ``name``, created (0700) when missing.

        Raises
        ------
        Untrusted
            When it is not the user's own folder.
        OSError
            When it cannot be created.
        """
        with contextlib.suppress(FileExistsError):
            os.mkdir(name, DIR_MODE, dir_fd=self.fd)
            fd = _open_folder(name, self.fd, self.path / name)
            os.fchmod(fd, DIR_MODE)
            return CacheFolder(self.path / name, fd)
        return CacheFolder(self.path / name, _open_folder(name, self.fd, self.path / name))

    def open(self, name: str) -> int | None:
        """A read-only descriptor of the checked file ``name``, or None when there is none.

        Raises
        ------
        Untrusted
            When it is a link, not a regular file, another user's, or writable by group or others.
        OSError
            When it exists but cannot be opened.
        """
        try:
            fd = os.open(name, os.O_RDONLY | _NOFOLLOW | _CLOEXEC | getattr(os, "O_NONBLOCK", 0), dir_fd=self.fd)
        except FileNotFoundError:
            return None
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise Untrusted(self.path / name, "a symbolic link", "remove it (swarmshape writes it again)") from None
            raise
        try:
            check(self.path / name, os.fstat(fd), folder=False)
        except BaseException:
            os.close(fd)
            raise
        return fd

    def read(self, name: str) -> bytes | None:
        """The bytes of the checked file ``name``, read from its descriptor, or None when there is none."""
        fd = self.open(name)
        if fd is None:
            return None
        with os.fdopen(fd, "rb") as fh:
            return fh.read()

    def write(self, name: str, data: bytes, *, exclusive: bool = False) -> None:
        """Write ``name`` (mode 0600): a temporary file in this folder, fsync, then rename.

        ``exclusive``: link it into place only if ``name`` does not exist yet
        (``FileExistsError`` otherwise), so that a reader never sees a partial file and
        two writers never replace each other's.
        """
        atomic_write_at(self.fd, name, data, mode=FILE_MODE, exclusive=exclusive, where=str(self.path))

    def writable(self) -> OSError | None:
        """None when a file can be created in this folder, else the error that prevents it."""
        name = f".probe.{secrets.token_hex(6)}"
        try:
            os.close(os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, FILE_MODE, dir_fd=self.fd))
            os.unlink(name, dir_fd=self.fd)
        except OSError as exc:
            return exc
        return None


_folders: dict[tuple[str, bool], CacheFolder] = {}
_private: CacheFolder | None = None


def _remove(path: Path, creator: int) -> None:
    if os.getpid() == creator:  # a forked child that exits normally leaves its parent's folder
        shutil.rmtree(path, ignore_errors=True)


def private_folder() -> CacheFolder:
    """This process's private temporary folder (``mkdtemp``: 0700, removed at exit)."""
    global _private
    if _private is None:
        path = Path(tempfile.mkdtemp(prefix="swarmshape-cache-"))
        atexit.register(_remove, path, os.getpid())
        _private = CacheFolder(path, _open_folder(path, None, path))
    return _private


def _use_private(message: str) -> CacheFolder:
    """Use the private temporary folder from now on, and say so once."""
    path, explicit = configured()
    memo = (str(path), explicit)
    current = _folders.get(memo)
    if current is not None and current is _private:
        return current
    private = private_folder()
    warnings.warn(
        f"cache: {message}; using the private temporary folder {str(private.path)!r} for this run (removed at exit)",
        CacheWarning,
        stacklevel=4,
    )
    _folders[memo] = private
    return private


def refused(untrusted: Untrusted) -> CacheError:
    """The one-line error for ``untrusted``: the path, why, and the fix."""
    return CacheError(f"cache: refusing {untrusted}; {untrusted.fix}")


def cache_folder() -> CacheFolder:
    """The checked cache folder this process reads and writes, created (0700) when missing.

    The configured one (:func:`configured`) when it is the user's own and writable; else,
    said once, a private temporary folder.

    Raises
    ------
    CacheError
        When ``$SWARMSHAPE_CACHE`` (or a folder on the way that swarmshape creates) is not
        the user's own.
    """
    path, explicit = configured()
    memo = (str(path), explicit)
    if memo in _folders:
        return _folders[memo]
    try:
        fd = _open_or_create_folder(path)
    except Untrusted as exc:
        if explicit:
            raise refused(exc) from None
        return _use_private(f"not using {exc} ({exc.fix} to keep compiled code between runs)")
    except OSError as exc:
        return _use_private(f"cannot create {str(path)!r} ({exc.strerror or exc})")
    folder = CacheFolder(Path(os.path.abspath(path)), fd)
    problem = folder.writable()
    if problem is not None:
        os.close(fd)
        return _use_private(f"cannot write {str(path)!r} ({problem.strerror or problem})")
    _folders[memo] = folder
    return folder


def distrust(untrusted: Untrusted) -> CacheFolder:
    """The folder to use after a file or subfolder of the cache failed the checks.

    Raises
    ------
    CacheError
        When the cache is ``$SWARMSHAPE_CACHE`` (or the private folder itself failed).

    Returns
    -------
    CacheFolder
        For the default location: the private temporary folder, used from now on (said once).
    """
    _, explicit = configured()
    if explicit or (_private is not None and untrusted.path.is_relative_to(_private.path)):
        raise refused(untrusted)
    return _use_private(f"not using {untrusted} ({untrusted.fix})")


def unwritable(folder: CacheFolder, exc: OSError) -> CacheFolder:
    """The folder to use after writing into ``folder`` failed with ``exc``: the private one (said once).

    Raises
    ------
    OSError
        ``exc``, when ``folder`` is the private folder already.
    """
    if folder is _private:
        raise exc
    return _use_private(f"cannot write {str(folder.path)!r} ({exc.strerror or exc})")
