"""symbolic.files: atomic writes with ordinary modes, output folders, finite-or-none; and
that importing or writing never changes the process's umask or matplotlib's backend."""

from __future__ import annotations

import json
import math
import os
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from privileges import obey_mode_bits
from swarmshape.symbolic.files import atomic_write, finite_or_none, prepare_output_dir

from swarmshape import codegen, load_scenario, sim, verify

# open(2) asks for 0666 and the kernel removes the umask's bits: 0666 & ~022 = 0644,
# 0666 & ~002 = 0664.  tempfile.mkstemp would give 0600 under either.
MODES = [(0o022, 0o644), (0o002, 0o664)]


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def _leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("."))


@pytest.fixture
def umask():
    """Set the process umask for one test (``umask(value)``) and restore it afterwards."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda value: os.umask(value)
    os.umask(old)


@pytest.fixture(scope="module")
def run() -> tuple[sim.Setup, sim.Result]:
    """A short run of the paper's circle: 12 robots for 0.2 s."""
    setup = load_scenario("paper-circle", ["robots.count=12", "simulation.duration=0.2", "simulation.output_step=0.05"]).setup()
    return setup, sim.simulate(setup)


def _context(setup: sim.Setup, result: sim.Result) -> verify.Context:
    return verify.Context(
        name=setup.name, controller=setup.controller, gains=setup.gains, count=setup.count, alpha=setup.alpha, setup=setup,
        run=result,
    )  # fmt: skip


@pytest.mark.parametrize(("mask", "expected"), MODES)
@pytest.mark.parametrize("kind", ["str", "bytes", "writer"])
def test_atomic_write_gives_the_umasks_mode_and_the_contents(tmp_path, umask, mask, expected, kind):
    target = tmp_path / "a.txt"
    target.write_text("old")
    target.chmod(0o600)  # the mode of the file replaced does not carry over
    umask(mask)
    data = {"str": "név\n", "bytes": "név\n".encode(), "writer": lambda p: p.write_text("név\n", encoding="utf-8")}[kind]
    assert atomic_write(target, data) == target
    assert target.read_text(encoding="utf-8") == "név\n"
    assert _mode(target) == expected
    assert _leftovers(tmp_path) == []


def test_a_writer_that_fails_midway_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "result.json"
    target.write_text('{"old": true}\n')
    seen = []

    def half(p: Path) -> None:
        seen.append(p)
        p.write_text('{"new": ')  # half a document, then the serializer fails
        raise ValueError("Out of range float values are not JSON compliant")

    with pytest.raises(ValueError, match="not JSON compliant"):
        atomic_write(target, half)
    assert target.read_text() == '{"old": true}\n'
    assert _leftovers(tmp_path) == []
    # The temporary file is in the same directory (so os.replace is a rename) and keeps the extension last.
    assert seen[0].parent == tmp_path and seen[0].name.startswith(".result.json.") and seen[0].suffix == ".json"


def test_a_read_only_directory_is_refused_and_the_old_file_kept(tmp_path):
    """Run in a child process that obeys mode bits even as root (tests/privileges.py)."""
    out = tmp_path / "ro"
    out.mkdir()
    (out / "result.json").write_text("old\n")
    code = textwrap.dedent(
        f"""
        from swarmshape.symbolic.files import atomic_write
        try:
            atomic_write({str(out / "result.json")!r}, "new")
        except PermissionError as exc:
            print("refused", exc.errno)
        else:
            print("written")
        """
    )
    out.chmod(0o555)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, preexec_fn=obey_mode_bits(), timeout=120
        )
    finally:
        out.chmod(0o755)
    assert proc.stdout.split() == ["refused", "13"], proc.stdout + proc.stderr
    assert (out / "result.json").read_text() == "old\n"
    assert _leftovers(out) == []


def test_prepare_output_dir_creates_accepts_and_refuses(tmp_path):
    class Refused(ValueError):
        pass

    nested = tmp_path / "a" / "b"
    assert prepare_output_dir(nested) == nested and nested.is_dir()
    assert prepare_output_dir(nested) == nested  # an existing directory is fine
    afile = tmp_path / "file"
    afile.write_text("x")
    with pytest.raises(Refused, match=r"^--dir: expected a directory, got the file '.*file'$"):
        prepare_output_dir(afile, error=Refused, option="--dir")
    with pytest.raises(OSError, match=r"^--out: cannot create '.*file/sub': "):
        prepare_output_dir(afile / "sub")


def test_finite_or_none_replaces_non_finite_numbers_at_any_depth():
    got = finite_or_none({"a": math.nan, "b": [np.float64(np.inf), 1.5], "c": (np.int64(2), {"d": -math.inf}), "e": "x"})
    assert got == {"a": None, "b": [None, 1.5], "c": [2, {"d": None}], "e": "x"}
    assert type(got["c"][0]) is int and type(got["b"][1]) is float


@pytest.mark.parametrize(("mask", "expected"), MODES)
def test_exported_controller_files_are_ordinary_files(tmp_path, umask, mask, expected):
    from swarmshape.codegen.export import export_controller

    sc = load_scenario("paper-circle")
    design = codegen.build(sc.controller, sc.gains)
    umask(mask)
    written = export_controller(design, tmp_path / "ctrl", 4, sc.name)
    names = {p.name for p in written}
    assert names == {"swarmshape_controller.c", "swarmshape_controller.h", "main.c", "Makefile", "CMakeLists.txt"}
    assert {p.name: _mode(p) for p in written} == dict.fromkeys(names, expected)
    assert _leftovers(tmp_path / "ctrl") == []


@pytest.mark.parametrize(("mask", "expected"), MODES)
def test_run_outputs_and_reports_are_ordinary_files(tmp_path, umask, run, mask, expected):
    setup, result = run
    umask(mask)
    out = tmp_path / "out"
    written = sim.output.write_outputs(result, out)
    assert [p.name for p in written] == ["trajectory.npz", "snapshots.png", "lyapunov.png", "result.json"]
    assert json.loads((out / "result.json").read_text())["robots"] == 12
    report = verify.write_report(_context(setup, result), [], tmp_path / "report")
    assert [p.name for p in report] == ["report.json", "report.md", "report.html"]
    files = [*written, *report]
    assert {p.name: _mode(p) for p in files} == {p.name: expected for p in files}
    assert _leftovers(out) == [] and _leftovers(tmp_path / "report") == []


@pytest.mark.parametrize(("mask", "expected"), MODES)
def test_campaign_outputs_are_ordinary_files(tmp_path, umask, mask, expected):
    from swarmshape import campaign as cp

    umask(mask)
    rows = [
        {"run": k, "repetition": 0, "controller.alpha": a, "status": "ok", "max_region_violation": 0.1 * k}
        for k, a in enumerate((50, 70))
    ]
    written = cp.write_outputs(rows, tmp_path, ["controller.alpha"], 2, {})
    assert {p.name for p in written} >= {"summary.json", "summary.png"}
    assert all(_mode(p) == expected for p in written)
    assert (tmp_path / "summary.png").read_bytes()[:4] == b"\x89PNG"


def test_the_cache_writes_private_files_whatever_the_umask(tmp_path, umask, monkeypatch):
    if codegen.find_compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("SWARMSHAPE_CACHE", str(tmp_path))
    umask(0o000)  # would give 0666 to an ordinary file
    lib = codegen.compile_shared("double ss_twice(double x) { return 2.0 * x; }\n", "twice")
    digest = lib.path.with_suffix(".sha256")
    assert lib.built and _mode(lib.path) == 0o600 and _mode(digest) == 0o600
    import hashlib

    assert digest.read_text() == hashlib.sha256(lib.path.read_bytes()).hexdigest() + "\n"
    assert _leftovers(tmp_path) == []
    assert not codegen.compile_shared("double ss_twice(double x) { return 2.0 * x; }\n", "twice").built


_CHILD = """
import json, os, sys
from pathlib import Path

os.umask(0o027)  # not the default, so a change back to 022 would show
import matplotlib

before = matplotlib.get_backend()
import swarmshape.sim.output
import swarmshape.verify.report
import swarmshape.verify.outcome
import swarmshape.api
import swarmshape.symbolic.latex
after_import = (matplotlib.get_backend(), os.umask(0o027))

from swarmshape import load_scenario, sim, verify

sc = load_scenario("paper-circle", ["robots.count=8", "simulation.duration=0.1", "simulation.output_step=0.05"])
setup = sc.setup()
result = sim.simulate(setup)
out = Path(sys.argv[1])
files = sim.output.write_outputs(result, out / "run", animate=True)
ctx = verify.Context(
    name=sc.name, controller=sc.controller, gains=sc.gains, count=sc.count, alpha=sc.alpha, setup=setup, run=result
)
files += verify.write_report(ctx, [], out / "report")
print(json.dumps({
    "before": before,
    "after_import": after_import,
    "after_write": (matplotlib.get_backend(), os.umask(0o027)),
    "pyplot": "matplotlib.pyplot" in sys.modules,
    "sizes": {p.name: p.stat().st_size for p in files},
    "modes": {p.name: p.stat().st_mode & 0o777 for p in files},
    "html": (out / "report" / "report.html").read_text().count("data:image/png;base64,"),
}))
"""


def test_importing_and_writing_keep_the_umask_and_the_backend(tmp_path):
    env = {**os.environ, "MPLBACKEND": "template"}
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(tmp_path)], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["before"] == "template"
    assert got["after_import"] == ["template", 0o027]
    assert got["after_write"] == ["template", 0o027]
    assert not got["pyplot"], "nothing registers figures with pyplot"
    for name in ("snapshots.png", "lyapunov.png", "animation.gif", "report.html"):
        assert got["sizes"][name] > 1000, name
    assert got["html"] == 2  # the V(t) panel and the final configuration
    assert set(got["modes"].values()) == {0o640}  # 0666 & ~027
