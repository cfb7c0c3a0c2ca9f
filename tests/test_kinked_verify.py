"""verify on designs written with non-smooth atoms: the C¹ stadium in its Max and
Abs forms, a rotating stadium fed forward, and a 3D cylinder (tube ∩ slab).

Every premise of the paper's argument holds for them (f_l C¹, radially unbounded summed
potential, M constant, pairs symmetric; the rotation fed forward keeps (29), docs/theory.md
§7), so no check may fail; each check's verdict is asserted.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import swarmshape.symbolic as S
import sympy as sp
from designs import cylinder, gains, stadium_abs, stadium_max

from swarmshape import sim, verify
from swarmshape.cli import main

DESIGNS = {
    "stadium-max": lambda: S.derive(stadium_max()),
    "stadium-abs": lambda: S.derive(stadium_abs()),
    "stadium-rotating": lambda: S.derive(stadium_max(), motion=S.Motion(2, angle=S.TIME / 5, feedforward=True)),
    "cylinder-3d": lambda: S.derive(cylinder(), path=S.Path.paper(3)),
}
#: The verdict of every check but the symbolic identity and the moving region's on each design.
EXPECTED = {
    "control_rate": "not applicable",  # no [controller] rate
    "force_limit": "not applicable",  # no [robots] max_force
    "regressor_identity": "passed",
    "skew_symmetry": "passed",
    "model_structure": "passed",
    "objective_conditions": "passed",
    "potential_conditions": "passed",
    "region_nonempty_bounded": "passed",
    "capacity": "passed",
    "vdot_identity": "passed",
    "force_cancellation": "passed",
    "pair_antisymmetry": "passed",
    "vdot_nonpositive_trajectory": "passed",
    "cancellation_certificate": "passed",
    "steady_state": "passed",
    "certified_bounds": "passed",
}


def _context(name: str) -> verify.Context:
    ctrl = DESIGNS[name]()
    count = 10
    setup = sim.Setup(
        name=name, controller=ctrl, gains=gains(), count=count, estimate=(0.5, 0.0), initial="inside",
        initial_velocity="zero", seed=0, alpha=np.full(count, 70.0), settings=sim.Settings(duration=5.0),
    )  # fmt: skip
    return verify.Context.from_setup(setup, states=20, symbolic_robots=(2,))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(DESIGNS))
def test_no_check_fails_on_a_sound_kinked_design(name):
    ctx = _context(name)
    checks = {c.name: c for c in verify.run_checks(ctx)}
    moving = "passed" if name == "stadium-rotating" else "not applicable"
    got = {k: str(c.status) for k, c in checks.items()}
    expected = {**EXPECTED, "moving_region_identity": moving, "symbolic_vdot_identity": "passed"}
    assert got == expected, {k: c.detail for k, c in checks.items()}
    # Max, Abs and Heaviside written as steps (exact off the kinks), the rotation's sin² + cos²
    # reduced: V̇ − (29) reduces to 0 in every activation case (two robots' objectives, one pair)
    cases = 2 ** (2 * len(ctx.controller.k) + 1)
    assert f"N = 2: all {cases} activation cases proved" in checks["symbolic_vdot_identity"].detail
    assert ctx.run is not None and ctx.run.status == sim.Status.OK


def test_the_symbolic_identity_of_a_rounded_square_in_max_and_abs_is_proved():
    """Max(|x1| − a, 0)² + Max(|x2| − a, 0)² − R² (a C¹ rounded square, f < 0 at its kinks
    x1 = 0, x2 = 0) is proved within symbolic_vdot_identity's default budget (without the
    lowering below it takes 2.5 minutes and is inconclusive): the steps H(u) of its Max and
    Abs, squared in the expansion, are lowered (H² = H) on every product as it is formed
    (``verify.remainder._to_ring``), the same normal form."""
    x1, x2 = S.body_symbols(2)
    a, R = sp.Rational(4, 5), sp.Rational(1, 2)
    f = sp.Max(sp.Abs(x1) - a, 0) ** 2 + sp.Max(sp.Abs(x2) - a, 0) ** 2 - R**2
    ctrl = S.derive(S.Region((S.Objective(f, 2, 2.0),), "rounded-square"), path=S.Path((S.TIME / 2, sp.Integer(0))))
    ctx = verify.Context(name="rsq", controller=ctrl, gains=gains(), count=4, alpha=np.full(4, 70.0), symbolic_robots=(2,))
    (check,) = verify.run_checks(ctx, only=["symbolic_vdot_identity"])
    assert check.status == "passed" and "N = 2: all 8 activation cases proved" in check.detail, check.detail


def test_the_unfed_rotation_fails_only_where_its_premise_breaks():
    """Without feedforward the rotation leaves a term in (29): the identity checks fail for that
    one cause (named by moving_region_identity), the others still pass."""
    ctrl = S.derive(stadium_max(), motion=S.Motion(2, angle=S.TIME / 5))
    ctx = verify.Context(name="unfed", controller=ctrl, gains=gains(), count=10, alpha=np.full(10, 70.0), states=20, robots=10)
    checks = {c.name: c for c in verify.run_checks(ctx, only=["vdot_identity", "moving_region_identity", "force_cancellation"])}
    assert checks["vdot_identity"].status == "failed" and checks["moving_region_identity"].status == "failed"
    assert checks["force_cancellation"].status == "passed"
    assert "feedforward" in verify.moving_region_note(list(checks.values()))


EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
ROTATION = '\n[motion]\nangle = "t/5"\nfeedforward = true\n'


def _toml(name: str, tmp_path: Path) -> Path:
    """The four designs as a user writes them: the two shipped examples and two variants of the stadium."""
    if name in ("stadium", "cylinder"):
        return EXAMPLES / f"{name}.toml"
    text = (EXAMPLES / "stadium.toml").read_text()
    if name == "stadium-abs":
        text = text.replace('expr = "Max(x1 - a, 0)**2 + Max(-x1 - a, 0)**2', 'expr = "Max(Abs(x1) - a, 0)**2')
    else:
        text = text.replace("\n[robots]", ROTATION + "\n[robots]")
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace('name = "stadium"', f'name = "{name}"'))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("name", ["stadium", "stadium-abs", "stadium-rotating", "cylinder"])
def test_user_designs_simulate_export_and_verify_from_the_cli(name, tmp_path):
    """From TOML and the CLI alone: the compiled and CasADi backends simulate, the C controller exports, and
    ``verify`` finds no failed check (the symbolic identity, ~15 s each, is proved in Python above)."""
    toml = str(_toml(name, tmp_path))
    short = ["--robots", "8", "--duration", "0.5"]
    # numpy's backend simulates these designs alike in test_kinks.py::test_kinked_designs_simulate_alike_on_every_backend
    for backend in ("compiled", "casadi"):
        out = tmp_path / backend
        assert main(["simulate", toml, *short, "--set", f"simulation.backend={backend}", "--out", str(out)]) == 0, backend
        assert json.loads((out / "result.json").read_text())["status"] == "ok"
    assert main(["codegen", toml, "--out", str(tmp_path / "ctrl")]) == 0
    assert (tmp_path / "ctrl" / "swarmshape_controller.c").exists()
    cmd = [sys.executable, "-m", "swarmshape", "verify", toml, "--robots", "8", "--states", "10"]
    cmd += ["--skip", "symbolic_vdot_identity", "--set", "simulation.duration=1", "--out", str(tmp_path / "v")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    checks = {c["name"]: c["status"] for c in json.loads((tmp_path / "v" / "report.json").read_text())["checks"]}
    assert "failed" not in checks.values() and "error" not in checks.values(), checks
    assert checks["moving_region_identity"] == ("passed" if name == "stadium-rotating" else "not applicable"), checks


def test_the_terminal_names_the_one_cause_of_failing_identities(tmp_path, capsys):
    """The moving-region note is printed, not only written to report.json and report.md."""
    egg = str(EXAMPLES / "egg.toml")
    args = ["verify", egg, "--set", "motion.feedforward=false", "--only", "vdot_identity", "moving_region_identity"]
    assert main([*args, "--states", "10", "--budget", "0", "--out", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert out.count("note: ") == 1 and "feedforward" in out.split("note: ")[1].splitlines()[0]
