"""The package as a user installs it: one top-level name, the tests run against the
installed copy (a regular install's site-packages, or an editable install's clone), and
the source folder never shadows a regular install."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

import swarmshape

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("symbolic", "codegen", "sim", "verify")


def _editable() -> bool:
    """Whether the running swarmshape is an editable install (PEP 610's direct_url.json says so)."""
    text = metadata.distribution("swarmshape").read_text("direct_url.json")
    return bool(text) and bool(json.loads(text).get("dir_info", {}).get("editable", False))


def _layer_files() -> dict[str, Path]:
    import importlib

    return {name: Path(importlib.import_module(f"swarmshape.{name}").__file__).resolve() for name in LAYERS}


def test_the_tests_import_the_installed_package():
    files = _layer_files()
    top = Path(swarmshape.__file__).resolve()
    if _editable():
        # pip install -e: the installed package is the clone's folders, mapped into one namespace.
        url = json.loads(metadata.distribution("swarmshape").read_text("direct_url.json"))["url"]
        clone = Path(url.removeprefix("file://")).resolve()
        assert top == clone / "swarmshape" / "__init__.py"
        assert files == {name: clone / name / "__init__.py" for name in LAYERS}
    else:
        site = Path(sysconfig.get_paths()["purelib"]).resolve()
        assert top.is_relative_to(site) and not top.is_relative_to(ROOT / "swarmshape")
        assert files == {name: site / "swarmshape" / name / "__init__.py" for name in LAYERS}


@pytest.mark.parametrize("name", ["symbolic", "codegen", "sim", "verify"])
def test_no_bare_top_level_packages(name, tmp_path):
    """Only ``swarmshape`` is importable at the top; the layers live under it."""
    proc = subprocess.run([sys.executable, "-P", "-c", f"import {name}"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 1 and f"No module named '{name}'" in proc.stderr
    proc = subprocess.run(
        [sys.executable, "-P", "-c", f"import swarmshape.{name} as m; print(m.__name__)"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"swarmshape.{name}"


def test_importing_a_layer_does_not_import_the_ones_above(tmp_path):
    """The flow runs one way: symbolic -> codegen -> sim -> verify -> cli/campaign."""
    code = (
        "import sys, swarmshape.symbolic, swarmshape.codegen\n"
        "print(sorted(m for m in sys.modules if m.startswith('swarmshape')))\n"
    )
    proc = subprocess.run([sys.executable, "-P", "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    loaded = proc.stdout
    for above in ("swarmshape.sim", "swarmshape.verify", "swarmshape.scenario", "swarmshape.campaign", "swarmshape.cli"):
        assert f"'{above}" not in loaded, loaded


def test_source_folder_import_is_refused_with_a_hint():
    """From the clone's root without -P, the folder swarmshape/ shadows a regular install."""
    if _editable():
        pytest.skip("an editable install maps the subpackages from the clone: its source folder cannot shadow it")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONSAFEPATH"}  # so the working directory comes first
    proc = subprocess.run([sys.executable, "-c", "import swarmshape"], cwd=ROOT, capture_output=True, text=True, env=env)
    assert proc.returncode == 1
    assert "imported from its source folder" in proc.stderr and "pip install ." in proc.stderr


def _dependencies_only(tmp_path: Path) -> Path:
    """A folder of links to the running environment's packages, less swarmshape's own install."""
    deps = tmp_path / "deps"
    deps.mkdir()
    for entry in Path(sysconfig.get_paths()["purelib"]).iterdir():
        if entry.name.startswith(("swarmshape", "__editable__", "__pycache__")) or entry.suffix == ".pth":
            continue
        (deps / entry.name).symlink_to(entry)
    return deps


def _fresh_venv(tmp_path: Path) -> Path:
    """A venv without pip whose site-packages sees the running environment's dependencies."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, capture_output=True)
    python = venv / "bin" / "python"
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    (Path(purelib) / "dependencies.pth").write_text(f"{_dependencies_only(tmp_path)}\n", encoding="utf-8")
    return python


def _pip(python: Path, *args: str, cwd: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("PIP_USER", "PYTHONPATH")}
    proc = subprocess.run(
        [str(python), "-m", "pip", "--disable-pip-version-check", "-q", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.slow
def test_a_regular_install_is_shadowed_by_the_source_folder_with_a_hint(tmp_path):
    """A regular install into a throwaway venv: from the clone's root without -P, one line says what to do."""
    python = _fresh_venv(tmp_path)
    _pip(python, "install", "--no-deps", str(ROOT), cwd=tmp_path)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONSAFEPATH", "PYTHONPATH")}
    proc = subprocess.run([str(python), "-c", "import swarmshape"], cwd=ROOT, capture_output=True, text=True, env=env)
    assert proc.returncode == 1
    (last,) = proc.stderr.strip().splitlines()[-1:]
    assert last.startswith("ImportError: swarmshape was imported from its source folder")
    assert "pip install -e . or pip install ." in last and "python -P" in last
    # Elsewhere, or with -P from the root, the same install imports.
    for cwd, flags in ((tmp_path, []), (ROOT, ["-P"])):
        code = "import swarmshape.sim as m; print(m.__file__)"
        proc = subprocess.run([str(python), *flags, "-c", code], cwd=cwd, capture_output=True, text=True, env=env)
        assert proc.returncode == 0, proc.stderr
        assert Path(proc.stdout.strip()).is_relative_to(tmp_path / "venv")


@pytest.mark.slow
def test_an_editable_install_imports_the_clones_folders_and_runs_a_test_file(tmp_path):
    python = _fresh_venv(tmp_path)
    _pip(python, "install", "--no-deps", "-e", str(ROOT), cwd=tmp_path)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    code = (
        "import json, swarmshape, swarmshape.symbolic, swarmshape.codegen, swarmshape.sim, swarmshape.verify\n"
        "print(json.dumps([swarmshape.__file__] + [getattr(swarmshape, n).__file__ for n in "
        f"{list(LAYERS)!r}]))\n"
    )
    proc = subprocess.run([str(python), "-P", "-c", code], cwd=tmp_path, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    want = [str(ROOT / "swarmshape" / "__init__.py")] + [str(ROOT / name / "__init__.py") for name in LAYERS]
    assert [str(Path(f).resolve()) for f in json.loads(proc.stdout)] == want
    # From the clone's root without -P too: the editable finder maps the layers, nothing shadows them.
    proc = subprocess.run([str(python), "-c", "import swarmshape.verify"], cwd=ROOT, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    proc = subprocess.run(
        [str(python), "-P", "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", str(ROOT / "tests" / "test_files.py")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout and "failed" not in proc.stdout


@pytest.mark.slow
def test_wheel_holds_one_top_level_package(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path), str(ROOT)],
        check=True,
        capture_output=True,
        cwd=tmp_path,
    )
    (wheel,) = tmp_path.glob("swarmshape-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"swarmshape", next(t for t in tops if t.endswith(".dist-info"))}
    for sub in ("symbolic", "codegen", "sim", "verify"):
        assert f"swarmshape/{sub}/__init__.py" in names
    assert "swarmshape/scenarios/paper-circle.toml" in names
