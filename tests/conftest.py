"""Shared fixtures and settings: hypothesis is derandomised so CI is repeatable; compiled
code goes to a per-session cache directory, never to the working tree or ~/.cache."""

from __future__ import annotations

import importlib
import os
import shutil
import tempfile

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, max_examples=60)
settings.load_profile("ci")

# The tests run against the installed package: the source folder swarmshape/ must not
# shadow it, in this process (python -P) or in the ones the tests start.
os.environ["PYTHONSAFEPATH"] = "1"

# One cache for the session, shared by its pytest-xdist workers (they inherit the
# controller's environment): each design is compiled once, not once per worker.  The cache
# is content-hashed with atomic writes, so two workers compiling the same library at once
# is only wasted work.
if os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get("SWARMSHAPE_TEST_CACHE"):
    _CACHE = os.environ["SWARMSHAPE_TEST_CACHE"]
else:
    _CACHE = tempfile.mkdtemp(prefix="swarmshape-test-cache-")
    os.environ["SWARMSHAPE_TEST_CACHE"] = _CACHE
os.environ["SWARMSHAPE_CACHE"] = _CACHE


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def require_program(name: str, *, package: str) -> str:
    """The path of the program ``name``; without it, skip the test, or fail it under ``CI=true``.

    A machine with only Python, pip and gcc runs the suite green: a test that needs
    Chromium or CMake is skipped with one line naming the Debian package.  ``.ci/run``
    installs both and sets ``CI=true``, where a missing program is a failure, so CI
    never skips them.
    """
    path = shutil.which(name)
    if path is not None:
        return path
    if os.environ.get("CI", "").strip().lower() in ("true", "1"):
        pytest.fail(f"{name} is not on PATH under CI=true: .ci/run installs it (apt-get install {package})", pytrace=False)
    pytest.skip(f"{name} is not on PATH (Debian package: {package}; .ci/run installs it)")


def require_module(name: str, *, package: str):
    """The module ``name`` imported; without it, skip the test, or fail it under ``CI=true``.

    As :func:`require_program` for a Python package that is an extra, not a dependency:
    the skip names the PyPI package, and ``.ci/run`` installs it.
    """
    try:
        return importlib.import_module(name)
    except ImportError:
        if os.environ.get("CI", "").strip().lower() in ("true", "1"):
            pytest.fail(f"{name} is not importable under CI=true: .ci/run installs it (pip install {package})", pytrace=False)
        pytest.skip(f"{name} is not importable (PyPI package: {package}; .ci/run installs it)")
