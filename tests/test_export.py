"""The C export: CMake build, ``--prefix``, two exports in one program, the header's notes."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import swarmshape.codegen as cg
from conftest import require_program
from swarmshape.codegen.functions import controller_functions

from swarmshape import load_scenario
from swarmshape.cli import main

HERE = Path(__file__).parent
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2"]


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "warning" not in (proc.stdout + proc.stderr).lower()
    return proc


def _lines(stdout: str) -> dict[str, np.ndarray]:
    return {k: np.array([float(v) for v in rest.split()]) for k, _, rest in (ln.partition(":") for ln in stdout.splitlines())}


def test_cmake_builds_the_library_and_the_example_as_make_does(tmp_path):
    """CMake's example prints what make's prints (the numbers test_codegen checks against CasADi)."""
    out = tmp_path / "ctrl"
    assert main(["codegen", "paper-crescent", "--out", str(out)]) == 0
    assert (out / "CMakeLists.txt").exists()
    cmake = require_program("cmake", package="cmake")
    by_make = _run(["make", "-C", str(out), "-s", "run"]).stdout
    _run([cmake, "-S", str(out), "-B", str(tmp_path / "build")])
    _run([cmake, "--build", str(tmp_path / "build")])
    assert (tmp_path / "build" / "libswarmshape_controller.a").exists()
    by_cmake = _run([str(tmp_path / "build" / "swarmshape_example")]).stdout
    got, want = _lines(by_cmake), _lines(by_make)
    assert got.keys() == want.keys() and {"u", "theta_hat_dot", "f", "xi"} <= got.keys()
    for key in want:
        np.testing.assert_allclose(got[key], want[key], rtol=1e-14, atol=1e-14, err_msg=key)


def test_the_makefile_uses_gcc_unless_told_and_prints_no_negative_zero(tmp_path, monkeypatch):
    # "CC ?= gcc" alone never applies (make's built-in CC is cc), and the example prints no
    # "xi: -0 -0" (the region term of a robot inside the circle is -0.0 * gradient).
    out = tmp_path / "ctrl"
    assert main(["codegen", "paper-circle", "--out", str(out)]) == 0
    monkeypatch.delenv("CC", raising=False)
    assert _run(["make", "-s", "-C", str(out), "-n", "example"]).stdout.lstrip().startswith("gcc ")
    assert _run(["make", "-s", "-C", str(out), "-n", "example", "CC=cc"]).stdout.lstrip().startswith("cc ")
    printed = _run(["make", "-C", str(out), "-s", "run"]).stdout
    assert "xi:" in printed and "-0 " not in printed + " " and not re.search(r"-0(\s|$)", printed), printed


def test_default_prefix_keeps_todays_names_and_a_prefix_renames_every_symbol(tmp_path):
    default, named = tmp_path / "default", tmp_path / "named"
    assert main(["codegen", "paper-circle", "--out", str(default)]) == 0
    assert main(["codegen", "paper-circle", "--out", str(named), "--prefix", "fleet_a"]) == 0
    head = (default / "swarmshape_controller.h").read_text()
    for name in ("int swarmshape_control(", "int swarmshape_region(", "int swarmshape_pair(", "#define SS_DIM 2"):
        assert name in head
    assert "#ifndef SWARMSHAPE_CONTROLLER_H" in head
    assert sorted(p.name for p in named.iterdir()) == [
        "CMakeLists.txt", "Makefile", "fleet_a_controller.c", "fleet_a_controller.h", "main.c",
    ]  # fmt: skip
    for fname in ("fleet_a_controller.h", "fleet_a_controller.c", "main.c", "CMakeLists.txt", "Makefile"):
        text = (named / fname).read_text()
        assert not re.findall(r"\b(?:swarmshape_\w+|SS_\w+|SWARMSHAPE_\w+)", text), fname
    head = (named / "fleet_a_controller.h").read_text()
    assert "int fleet_a_control(" in head and "#define FLEET_A_DIM 2" in head and "#define FLEET_A_MAX_NEIGHBOURS 18" in head
    proc = _run(["make", "-C", str(named), "-s", "run"])
    assert "u:" in proc.stdout
    # only the prefixed wrappers and CasADi's helpers under <prefix>_controller_ are global
    obj = tmp_path / "named.o"
    _run(["gcc", *CFLAGS, "-c", "-o", str(obj), str(named / "fleet_a_controller.c")])
    ours = {ln.split()[-1] for ln in _run(["nm", "-g", "--defined-only", str(obj)]).stdout.splitlines()}
    assert {"fleet_a_control", "fleet_a_region", "fleet_a_pair"} <= ours
    assert all(s.startswith("fleet_a_") for s in ours), ours


@pytest.mark.parametrize("prefix", ["9lives", "a-b", "", "x" * 33, "_hidden"])
def test_a_prefix_that_is_not_a_c_identifier_is_refused(tmp_path, prefix, capsys):
    assert main(["codegen", "paper-circle", "--out", str(tmp_path / "c"), "--prefix", prefix]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--prefix: expected a C identifier" in err[0] and repr(prefix) in err[0]
    assert not (tmp_path / "c").exists()


def test_two_prefixes_link_into_one_program_each_with_its_own_numbers(tmp_path):
    dirs = {}
    for prefix, scenario in (("circle", "paper-circle"), ("crescent", "paper-crescent")):
        dirs[prefix] = tmp_path / prefix
        assert main(["codegen", scenario, "--out", str(dirs[prefix]), "--prefix", prefix]) == 0
    exe = tmp_path / "both"
    _run(
        [
            "gcc",
            *CFLAGS,
            "-I",
            str(dirs["circle"]),
            "-I",
            str(dirs["crescent"]),
            "-o",
            str(exe),
            str(HERE / "c" / "two_prefixes.c"),
        ]
        + [str(dirs[p] / f"{p}_controller.c") for p in dirs]
        + ["-lm"]
    )
    got = _lines(_run([str(exe)]).stdout)
    # the numbers of tests/c/two_prefixes.c
    t, x, v, th = 0.5, np.array([2.1, 1.2]), np.array([0.3, -0.4]), np.array([0.5, 0.1])
    X, V = np.array([x, [2.3, 1.25]]), np.array([v, [-0.2, 0.1]])
    for prefix, scenario in (("circle", "paper-circle"), ("crescent", "paper-crescent")):
        sc = load_scenario(scenario)
        design = cg.build(sc.controller, sc.gains)
        control, _ = controller_functions(design)
        rho, rhod = cg.CasadiBackend(design).interactions(X, V, np.zeros(1, dtype=np.int64), np.ones(1, dtype=np.int64))
        u, thd = control(t, x, v, th, rho[0], rhod[0], 70.0)
        np.testing.assert_allclose(got[f"{prefix}_u"], np.asarray(u).ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got[f"{prefix}_theta_hat_dot"], np.asarray(thd).ravel(), rtol=1e-12, atol=1e-12)
    assert not np.allclose(got["circle_u"], got["crescent_u"])  # two designs, two answers


def test_header_documents_units_rate_adaptation_clock_and_neighbours(tmp_path):
    """The paper's circle: region rate α k |∇f|² = 70 · 1 · (2 · 1.5)² = 630 s⁻¹ at the boundary
    (f = |Δx|² − 1.5², |∇f| = 2 |Δx| = 3); pair rate γ · 4 k_ij r² = 150 · 4 · 1 · 0.3² = 54 s⁻¹;
    6 neighbours touch at once in 2D: λ = 630 + 6 · 54 = 954 s⁻¹, 10 λ = 9540 Hz."""
    out = tmp_path / "c"
    assert main(["codegen", "paper-circle", "--out", str(out)]) == 0
    head = (out / "swarmshape_controller.h").read_text()
    assert "u is a\n * force in N" in head
    assert "at least 9540 Hz" in head
    assert "region 630 1/s" in head and "pair 54 1/s per neighbour" in head and "6 at once; lambda = 954 1/s" in head
    assert "theta_hat[k] += theta_hat_dot[k] * dt" in head
    assert "Common clock: every robot passes the same t" in head
    assert "position AND velocity" in head
    # Halving α halves the region rate: 315 + 324 = 639 s⁻¹, 6390 Hz.  With 2 neighbours at most:
    # 630 + 2 · 54 = 738 s⁻¹, 7380 Hz.
    assert main(["codegen", "paper-circle", "--out", str(out), "--set", "controller.alpha=35"]) == 0
    assert "at least 6390 Hz" in (out / "swarmshape_controller.h").read_text()
    assert main(["codegen", "paper-circle", "--out", str(out), "--neighbours", "2"]) == 0
    assert "at least 7380 Hz" in (out / "swarmshape_controller.h").read_text()


def test_the_3d_rate_counts_twelve_touching_neighbours():
    """examples/ball3d.toml: the unit-k ball of radius 1.5 has the circle's 630 s⁻¹ at its boundary
    (|∇f| = 3 again); 12 neighbours touch at once in 3D: λ = 630 + 12 · 54 = 1278 s⁻¹."""
    from swarmshape.codegen.rate import control_rate

    sc = load_scenario(str(HERE.parent / "examples" / "ball3d.toml"))
    rate = control_rate(cg.build(sc.controller, sc.gains), 12)
    assert rate.contacts == 12
    assert rate.region == pytest.approx(630, rel=1e-5) and rate.pair == pytest.approx(54, rel=1e-5)
    assert rate.fastest == pytest.approx(1278, rel=1e-5)
