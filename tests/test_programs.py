"""A test that needs a program the README's machine lacks (Chromium, CMake) skips there, and fails under CI=true."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent

NEEDS_CMAKE = """
from conftest import require_program


def test_needs_cmake():
    print("cmake at", require_program("cmake", package="cmake"))
"""


def _outcome(tmp_path: Path, path: str, ci: str | None) -> subprocess.CompletedProcess:
    (tmp_path / "test_tiny.py").write_text(NEEDS_CMAKE, encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["PATH"] = path
    env["PYTHONPATH"] = str(HERE)  # the tiny test imports the helper from tests/conftest.py
    if ci is not None:
        env["CI"] = ci
    return subprocess.run(
        [sys.executable, "-P", "-m", "pytest", "-q", "-rs", "-s", "-p", "no:cacheprovider", "-p", "no:xdist", "test_tiny.py"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture
def no_programs(tmp_path: Path) -> str:
    """A PATH that holds no program at all."""
    empty = tmp_path / "empty-bin"
    empty.mkdir()
    return str(empty)


def test_a_missing_program_skips_with_its_debian_package(tmp_path, no_programs):
    proc = _outcome(tmp_path, no_programs, ci=None)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 skipped" in proc.stdout
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("SKIPPED")]
    assert "cmake is not on PATH (Debian package: cmake; .ci/run installs it)" in line


@pytest.mark.parametrize("ci", ["true", "TRUE", "1"])
def test_a_missing_program_fails_under_ci(tmp_path, no_programs, ci):
    proc = _outcome(tmp_path, no_programs, ci=ci)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "1 failed" in proc.stdout and "skipped" not in proc.stdout
    assert "cmake is not on PATH under CI=true: .ci/run installs it (apt-get install cmake)" in proc.stdout


@pytest.mark.parametrize("ci", [None, "true"])
def test_a_present_program_runs_the_test(tmp_path, ci):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "cmake"
    fake.write_text("#!/bin/sh\nexit 0\n", encoding="utf-8")
    fake.chmod(0o755)
    proc = _outcome(tmp_path, str(bin_dir), ci=ci)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 passed" in proc.stdout and f"cmake at {fake}" in proc.stdout
