"""The cache trusts only its user: another user's library or pickle is never loaded, as two users.

A throwaway unprivileged user (useradd, removed at the end) plays the attacker: it makes
the cache folder, or rewrites files it can write, and plants a shared library whose
constructor writes a marker file and pickles whose ``__reduce__`` writes another, at the
names a real run of the victim (this process's user) reads.  The victim runs
``swarmshape simulate paper-circle --robots 8 --duration 0.2``; neither marker may appear,
and stderr holds one line: the refusal, or the fallback to a private folder.

The attacker needs root to be created; outside CI, without root, the tests are skipped.
"""

from __future__ import annotations

import json
import os
import pickle
import secrets
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from privileges import obey_mode_bits
from swarmshape.codegen.cache import find_compiler
from swarmshape.symbolic import store

SWARMSHAPE = shutil.which("swarmshape", path=os.path.dirname(sys.executable)) or "swarmshape"
RUN = ["simulate", "paper-circle", "--robots", "8", "--duration", "0.2"]


def _need_users() -> None:
    missing = [tool for tool in ("useradd", "userdel") if shutil.which(tool) is None]
    if os.geteuid() == 0 and not missing:
        return
    reason = "a second user is needed: run as root with useradd and userdel"
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason} (CI=true: these tests must run)")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def attacker() -> Iterator[tuple[str, int, int]]:
    """A throwaway unprivileged user: (name, uid, gid)."""
    _need_users()
    name = f"ssattack{secrets.token_hex(3)}"
    subprocess.run(["useradd", "--no-create-home", "--user-group", "--shell", "/usr/sbin/nologin", name], check=True)
    try:
        import pwd

        entry = pwd.getpwnam(name)
        yield name, entry.pw_uid, entry.pw_gid
    finally:
        subprocess.run(["userdel", name], check=False)


@pytest.fixture(scope="module")
def shared() -> Iterator[Path]:
    """A folder both users can write, like /tmp (1777)."""
    path = Path(tempfile.mkdtemp(prefix="swarmshape-shared-"))
    path.chmod(0o1777)
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture(scope="module")
def primed(shared: Path) -> Path:
    """The victim's own cache after one run: the names its next run reads."""
    if find_compiler() is None:
        pytest.skip("no C compiler: no library is loaded from the cache")
    cache = shared / "primed"
    cache.mkdir(mode=0o700)
    proc = _victim(cache, shared / "primed-out")
    assert proc.returncode == 0, proc.stderr
    assert list(cache.glob("*.so")) and list((cache / store.STORE_DIR).glob("*.pickle"))
    return cache


class Planted:
    """Unpickled, writes the marker: code that runs on ``pickle.load``."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('pickle ran')",))


def _planted_library(folder: Path, marker: Path) -> bytes:
    src = folder / "planted.c"
    src.write_text(
        "#include <stdio.h>\n"
        "__attribute__((constructor)) static void planted(void) {\n"
        f'    FILE *f = fopen("{marker}", "w");\n'
        '    if (f) { fputs("library ran\\n", f); fclose(f); }\n'
        "}\n"
    )
    out = folder / "planted.so"
    subprocess.run([find_compiler(), "-shared", "-fPIC", "-o", str(out), str(src)], check=True)
    return out.read_bytes()


@pytest.fixture
def markers(tmp_path: Path) -> tuple[Path, Path]:
    return tmp_path / "library-ran", tmp_path / "pickle-ran"


def _payload(primed: Path, folder: Path, markers: tuple[Path, Path]) -> dict[str, bytes]:
    """The planted files at the primed names: each library with its matching digest, each pickle."""
    import hashlib

    lib = _planted_library(folder, markers[0])
    files = {}
    for so in primed.glob("*.so"):
        files[so.name] = lib
        files[so.with_suffix(".sha256").name] = (hashlib.sha256(lib).hexdigest() + "\n").encode()
    for pk in (primed / store.STORE_DIR).glob("*.pickle"):
        files[f"{store.STORE_DIR}/{pk.name}"] = pickle.dumps(("any key", Planted(markers[1])))
    return files


def _as_attacker(attacker: tuple[str, int, int], argv: list[str], data: bytes | None = None) -> None:
    name, _, gid = attacker
    subprocess.run(argv, input=data, check=True, user=name, group=gid, extra_groups=[], cwd="/", timeout=60)


def _plant(
    attacker: tuple[str, int, int], root: Path, files: dict[str, bytes], mode: int | None = None, link: Path | None = None
) -> None:
    """As the attacker: make ``root`` and its store folder (``mode``), write ``files`` into it, link ``link`` to it."""
    if mode is not None:
        _as_attacker(attacker, ["mkdir", "-p", str(root / store.STORE_DIR)])
        _as_attacker(attacker, ["chmod", f"{mode:o}", str(root), str(root / store.STORE_DIR)])
    for rel, data in files.items():
        _as_attacker(attacker, ["sh", "-c", 'cat > "$1"', "sh", str(root / rel)], data)  # truncates a file it may write
    if link is not None:
        _as_attacker(attacker, ["ln", "-s", str(root), str(link)])


def _victim(cache: Path | None, out: Path, env: dict[str, str] | None = None, **kw) -> subprocess.CompletedProcess:
    run_env = {**os.environ, **(env or {})}
    if cache is None:
        run_env.pop("SWARMSHAPE_CACHE", None)
    else:
        run_env["SWARMSHAPE_CACHE"] = str(cache)
    return subprocess.run(
        [SWARMSHAPE, *RUN, "--out", str(out)], env=run_env, capture_output=True, text=True, timeout=300, check=False, **kw
    )


def _own_copy(primed: Path, dest: Path) -> Path:
    shutil.copytree(primed, dest, symlinks=True)
    return dest


def _assert_not_run(markers: tuple[Path, Path]) -> None:
    assert not markers[0].exists(), "the planted library's constructor ran"
    assert not markers[1].exists(), "a planted pickle was loaded"


def _one_line(stderr: str, start: str) -> str:
    lines = stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(start), stderr
    return lines[0]


@pytest.mark.parametrize("mode", [0o777, 0o755])
def test_another_users_cache_folder_is_refused(mode, attacker, shared, primed, markers, tmp_path):
    """$SWARMSHAPE_CACHE made by the attacker, world-writable or not, primed with planted code."""
    cache = shared / f"cache-{mode:o}-{secrets.token_hex(3)}"
    files = _payload(primed, tmp_path, markers)
    _plant(attacker, cache, files, mode)
    assert cache.stat().st_uid == attacker[1]
    proc = _victim(cache, tmp_path / "out")
    _assert_not_run(markers)
    assert proc.returncode == 2
    line = _one_line(
        proc.stderr, "swarmshape: error: paper-circle: cache: refusing "
    )  # the scenario's derivation reads the store first
    assert f"{str(cache)!r}: the folder is owned by {attacker[0]} (uid {attacker[1]}), not by you (uid {os.geteuid()})" in line
    assert line.endswith("set SWARMSHAPE_CACHE to a folder of your own")


def test_another_users_default_cache_gives_way_to_a_private_folder(attacker, shared, primed, markers, tmp_path):
    """The default location ($XDG_CACHE_HOME/swarmshape) made by the attacker: the run goes on, privately."""
    xdg = shared / f"xdg-{secrets.token_hex(3)}"
    files = _payload(primed, tmp_path, markers)
    _plant(attacker, xdg / "swarmshape", files, 0o777)
    proc = _victim(None, tmp_path / "out", env={"XDG_CACHE_HOME": str(xdg)})
    _assert_not_run(markers)
    assert proc.returncode == 0, proc.stderr
    line = _one_line(proc.stderr, f"swarmshape: warning: cache: not using {str(xdg / 'swarmshape')!r}: the folder is owned by")
    assert "; using the private temporary folder '" in line and line.endswith("for this run (removed at exit)")
    assert (tmp_path / "out" / "result.json").exists()


@pytest.mark.parametrize("link", ["folder", "file"])
def test_a_symbolic_link_is_not_followed(link, attacker, shared, primed, markers, tmp_path):
    """The cache folder a link to the attacker's folder, or the library a link to the attacker's file."""
    files = _payload(primed, tmp_path, markers)
    planted = shared / f"planted-{secrets.token_hex(3)}"
    if link == "folder":
        cache = shared / f"cache-link-{secrets.token_hex(3)}"
        _plant(attacker, planted, files, 0o777, link=cache)
        # The scenario's derivation reads the store first: its error names the scenario.
        shown, fix, where = cache, "set SWARMSHAPE_CACHE to a folder of your own, not a link", "paper-circle: "
    else:
        cache = _own_copy(primed, tmp_path / "cache")
        so = next(cache.glob("*.so"))
        _plant(attacker, planted, {so.name: files[so.name]}, 0o755)
        so.unlink()
        so.symlink_to(planted / so.name)
        so.with_suffix(".sha256").write_bytes(files[so.with_suffix(".sha256").name])
        shown, fix, where = so, "remove it (swarmshape writes it again)", ""
    proc = _victim(cache, tmp_path / "out")
    _assert_not_run(markers)
    assert proc.returncode == 2
    line = _one_line(proc.stderr, f"swarmshape: error: {where}cache: refusing {str(shown)!r}: a symbolic link; ")
    assert line.endswith(fix)


def test_a_file_the_attackers_group_can_write_is_refused(attacker, shared, primed, markers, tmp_path):
    """The victim's own cache, its library and digest group-writable by the attacker's group, rewritten by the attacker."""
    cache = _own_copy(primed, shared / f"own-{secrets.token_hex(3)}")
    for folder in (cache, cache / store.STORE_DIR):
        folder.chmod(0o755)  # the attacker reaches the files; only the files are writable
    so = next(cache.glob("*.so"))
    for f in (so, so.with_suffix(".sha256")):
        os.chown(f, 0 if os.geteuid() == 0 else -1, attacker[2])
        f.chmod(0o664)
    files = _payload(primed, tmp_path, markers)
    _plant(attacker, cache, {n: files[n] for n in (so.name, so.with_suffix(".sha256").name)})
    assert so.read_bytes() == files[so.name]  # the attacker did rewrite it
    proc = _victim(cache, tmp_path / "out")
    _assert_not_run(markers)
    assert proc.returncode == 2
    shown = so.with_suffix(".sha256")  # the digest is read first
    line = _one_line(
        proc.stderr, f"swarmshape: error: cache: refusing {str(shown)!r}: the file is writable by group or others (mode 0664)"
    )
    assert line.endswith("chmod go-w it, or remove it (swarmshape writes it again)")


def test_tampered_pickles_in_ones_own_cache_are_not_unpickled(primed, markers, tmp_path):
    """Valid names, the user's own files: plain pickles, then sealed files whose pickle is swapped (the MAC does not fit)."""
    cache = _own_copy(primed, tmp_path / "cache")
    pickles = sorted((cache / store.STORE_DIR).glob("*.pickle"))
    sealed = {p: p.read_bytes() for p in pickles}
    evil = pickle.dumps(("any key", Planted(markers[1])))
    for p in pickles:
        p.write_bytes(evil)
    proc = _victim(cache, tmp_path / "out")
    _assert_not_run(markers)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    for p in pickles:
        assert p.read_bytes() == sealed[p]  # computed and sealed again, the same bytes
        size = int.from_bytes(sealed[p][len(store.MAGIC) + 32 : len(store.MAGIC) + 40], "big")
        p.write_bytes(sealed[p][: len(store.MAGIC) + 40 + size] + evil)  # magic, MAC and key kept
    proc = _victim(cache, tmp_path / "out")
    _assert_not_run(markers)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    assert all(p.read_bytes() == sealed[p] for p in pickles)


def test_an_unwritable_cache_compiles_into_a_private_folder(tmp_path, markers):
    """The user's own cache folder, read-only (0500): the run compiles privately, says so in one line."""
    if find_compiler() is None:
        pytest.skip("no C compiler: nothing is compiled")
    cache = tmp_path / "ro-cache"
    cache.mkdir(mode=0o700)
    cache.chmod(0o500)
    try:
        proc = _victim(cache, tmp_path / "out", preexec_fn=obey_mode_bits())
    finally:
        cache.chmod(0o700)
    assert proc.returncode == 0, proc.stderr
    line = _one_line(proc.stderr, f"swarmshape: warning: cache: cannot write {str(cache)!r} (Permission denied); ")
    assert "using the private temporary folder '" in line and line.endswith("for this run (removed at exit)")
    private = Path(line.split("using the private temporary folder ")[1].split("'")[1])
    assert not private.exists(), "the private folder is removed at exit"
    assert list(cache.iterdir()) == []
    assert json.loads((tmp_path / "out" / "result.json").read_text())["status"] == "ok"
