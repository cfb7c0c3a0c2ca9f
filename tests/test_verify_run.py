"""run_checks: an exception is that check's ``error``, selection by name, a time budget per check;
symbolic_vdot_identity's three verdicts; the CLI's exit statuses for them."""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np
import pytest
import swarmshape.symbolic as S
import sympy as sp
from designs import gains
from swarmshape.verify import checks
from swarmshape.verify.checks import identities
from swarmshape.verify.remainder import judge_remainder, shorten_expression

from swarmshape import verify
from swarmshape.cli import EXIT_CHECK_ERROR, main

NAMES = [n for n, _ in verify.REGISTRY]


def ctx_for(ctrl, **kw) -> verify.Context:
    return verify.Context(name="t", controller=ctrl, gains=gains(), count=20, alpha=np.full(20, 70.0), states=20, robots=8, **kw)


@pytest.fixture
def registry():
    """verify.REGISTRY, restored after the test (the runner holds the list itself)."""
    saved = list(verify.REGISTRY)
    yield verify.REGISTRY
    verify.REGISTRY[:] = saved


def _replace_check(registry, name: str, fn) -> None:
    registry[NAMES.index(name)] = (name, fn)


def _boom(ctx):
    raise RuntimeError("boom: " + "x" * 500)


def test_verdict_is_a_str_enum_and_check_converts_to_it():
    c = verify.Check("n", "not applicable", None, None, "")
    assert c.status is verify.Verdict.NOT_APPLICABLE and c.status == "not applicable"
    with pytest.raises(ValueError, match="bogus"):
        verify.Check("n", "bogus", None, None, "")


@pytest.mark.parametrize("name", NAMES)
def test_every_check_fed_an_exception_is_an_error_not_a_traceback(name):
    # A context whose pieces are not what the checks expect: every check meets an exception.
    ctx = verify.Context(name="broken", controller=None, gains=None, count=3, alpha=np.ones(3), setup=object())
    (c,) = verify.run_checks(ctx, only=[name])
    assert c.status == verify.Verdict.ERROR and c.detail.startswith("the check raised "), c.detail
    assert "\n" not in c.detail and c.seconds is not None


def test_a_raising_check_is_an_error_and_the_others_still_run(registry, monkeypatch, tmp_path):
    _replace_check(registry, "capacity", _boom)
    got = verify.run_checks(ctx_for(S.derive(S.circle())), only=["region_nonempty_bounded", "capacity"])
    assert [(c.name, c.status) for c in got] == [("region_nonempty_bounded", "passed"), ("capacity", "error")]
    assert got[1].detail.startswith("the check raised RuntimeError: boom: xxx") and got[1].detail.endswith("…")
    assert len(got[1].detail) < 250
    assert verify.passed(got) and verify.errored(got) and verify.headline(got) == "incomplete (1 error)"
    verify.write_report(ctx_for(S.derive(S.circle())), got, tmp_path)
    report = json.loads((tmp_path / "report.json").read_text())
    assert [c["status"] for c in report["checks"]] == ["passed", "error"]


#: The order the checks run and are reported in (the report, the documentation's sections and
#: the campaign's columns follow it): the topic modules of verify/checks/ register in this order.
REGISTRY_ORDER = [
    "regressor_identity",
    "skew_symmetry",
    "model_structure",
    "objective_conditions",
    "potential_conditions",
    "region_nonempty_bounded",
    "capacity",
    "vdot_identity",
    "force_cancellation",
    "pair_antisymmetry",
    "symbolic_vdot_identity",
    "vdot_nonpositive_trajectory",
    "certified_bounds",
    "cancellation_certificate",
    "steady_state",
    "moving_region_identity",
    "control_rate",
    "force_limit",
]


def test_the_checks_register_in_the_report_order():
    assert [n for n, _ in verify.REGISTRY] == REGISTRY_ORDER
    assert [n for n, _ in checks.REGISTRY] == REGISTRY_ORDER and checks.REGISTRY is verify.REGISTRY
    # each name is its function's, re-exported by the package
    assert all(getattr(checks, n).__name__ == n for n in REGISTRY_ORDER)


def test_only_and_skip_select_in_registry_order():
    ctx = ctx_for(S.derive(S.circle()))
    got = verify.run_checks(ctx, only=["capacity", "region_nonempty_bounded", "objective_conditions"], skip=["capacity"])
    assert [c.name for c in got] == ["objective_conditions", "region_nonempty_bounded"]
    with pytest.raises(verify.CheckNameError, match="skip: unknown check 'nope'; expected one of: regressor_identity"):
        verify.run_checks(ctx, skip=["nope"])
    with pytest.raises(verify.CheckNameError, match="skip: expected to leave at least one check"):
        verify.run_checks(ctx, only=["capacity"], skip=["capacity"])


def test_a_check_over_its_budget_is_stopped_and_inconclusive(registry, monkeypatch):
    def slow(ctx):
        time.sleep(60)
        return verify.Check("capacity", "passed", None, None, "never")

    _replace_check(registry, "capacity", slow)
    _replace_check(registry, "vdot_identity", _boom)
    ctx = ctx_for(S.derive(S.circle()))
    t0 = time.perf_counter()
    got = verify.run_checks(ctx, only=["region_nonempty_bounded", "capacity", "vdot_identity"], budget=1.5)
    assert time.perf_counter() - t0 < 30
    by = {c.name: c for c in got}
    assert by["capacity"].status == "inconclusive" and by["capacity"].detail.startswith("time budget: 1.5 s")
    assert 1.5 <= by["capacity"].seconds < 10
    assert by["region_nonempty_bounded"].status == "passed"  # before and after the slow one, the others run
    assert by["vdot_identity"].status == "error" and "RuntimeError" in by["vdot_identity"].detail


def test_a_stopped_check_keeps_what_it_had_established(registry):
    """The check's progress notes reach the parent as it runs; the last one ends the detail."""

    def slow(ctx):
        ctx.progress("N = 2: proved")
        ctx.progress("N = 2: proved; N = 3: none of 64 cases non-zero at 3 points; reducing")
        time.sleep(60)
        return verify.Check("capacity", "passed", None, None, "never")

    _replace_check(registry, "capacity", slow)
    seen = []
    ctx = ctx_for(S.derive(S.circle()), progress=seen.append)
    (c,) = verify.run_checks(ctx, only=["capacity"], budget=2.0)
    assert c.status == "inconclusive", c.detail
    assert c.detail.endswith("when stopped: N = 2: proved; N = 3: none of 64 cases non-zero at 3 points; reducing")
    assert seen == ["N = 2: proved", "N = 2: proved; N = 3: none of 64 cases non-zero at 3 points; reducing"]


def test_a_budgeted_check_hands_back_the_trajectory_it_simulated(registry, monkeypatch):
    def simulating(ctx):
        ctx.run = "the run"  # what ctx.trajectory stores after simulating
        return verify.Check("steady_state", "passed", None, None, "")

    _replace_check(registry, "steady_state", simulating)
    ctx = ctx_for(S.derive(S.circle()))
    (c,) = verify.run_checks(ctx, only=["steady_state"], budget=20)
    assert c.status == "passed" and ctx.run == "the run"


# ----------------------------------------------------------------------------- symbolic verdicts


def _flipped_adaptation(ctrl: S.Controller) -> S.Controller:
    return replace(ctrl, layered=replace(ctrl.layered, theta_hat_dot=-ctrl.layered.theta_hat_dot))


def _symbolic(ctx) -> verify.Check:
    (c,) = verify.run_checks(ctx, only=["symbolic_vdot_identity"])
    return c


def test_symbolic_identity_fails_only_on_a_remainder_shown_non_zero(tmp_path):
    ctx = ctx_for(_flipped_adaptation(S.derive(S.circle())), symbolic_robots=(2,))
    c = _symbolic(ctx)
    assert c.status == "failed" and "N = 2: case 1 of 8, [a0_0=0,a1_0=0,b0_1=0], is shown non-zero" in c.detail, c.detail
    (name,) = c.data["files"]
    quoted = c.detail.split(f"(unexpanded, in {name}): ")[1].split(";")[0]
    assert quoted.endswith("…") and quoted.count("(") == quoted.count(")")
    verify.write_report(ctx, [c], tmp_path)
    assert (tmp_path / name).read_text().startswith("# V̇ − (29), N = 2, case [a0_0=0,a1_0=0,b0_1=0]")


def test_symbolic_identity_is_inconclusive_on_a_zero_sympy_cannot_see(monkeypatch):
    x = sp.Symbol("X0_1", real=True)
    zero = sp.sin(2 * x) - 2 * sp.sin(x) * sp.cos(x)  # 0, but sin(2x) is an atom of its own to the reduction
    monkeypatch.setattr(identities, "symbolic_difference", lambda ctx, N: (zero, []))
    c = _symbolic(ctx_for(S.derive(S.circle()), symbolic_robots=(2,)))
    assert c.status == "inconclusive" and "the reduction left a remainder in 1 that evaluates to 0" in c.detail, c.detail
    assert "at 50 digits at 3 random rational points" in c.detail
    # sin² + cos² − 1, which a rotating region brings, is rewritten exactly: proved
    pyth = sp.sin(x) ** 2 + sp.cos(x) ** 2 - 1
    monkeypatch.setattr(identities, "symbolic_difference", lambda ctx, N: (pyth, []))
    assert _symbolic(ctx_for(S.derive(S.circle()), symbolic_robots=(2,))).status == "passed"


def test_judge_remainder_exact_and_at_50_digits(rng):
    x, y = sp.symbols("x y", real=True)
    assert judge_remainder(x * y - y * x + sp.Max(x, 0) * sp.Heaviside(x) - sp.Max(x, 0), rng).value == 0
    shown = judge_remainder(x**2 + 1, rng)
    assert shown.nonzero and shown.exact and shown.value >= 1
    tiny = judge_remainder(sp.exp(x) * sp.Rational(1, 10**40), rng)  # tiny, but far above 50-digit rounding
    assert tiny.nonzero and not tiny.exact


def test_shorten_expression_keeps_parentheses_balanced():
    long = " + ".join(f"a{i}*(b{i} - c{i})" for i in range(100))
    s = shorten_expression(long, 100)
    assert len(s) <= 105 and s.endswith(" + …") and s.count("(") == s.count(")")
    nested = "sin(" + "x*(y + " * 60 + "z" + ")" * 61
    s = shorten_expression(nested, 80)
    assert "…" in s and s.count("(") == s.count(")") and len(s) < 150
    assert shorten_expression("x + y", 100) == "x + y"


# ----------------------------------------------------------------------------- CLI


def test_cli_verify_exits_4_when_a_check_raised_and_writes_the_report(registry, monkeypatch, tmp_path, capsys):
    _replace_check(registry, "capacity", _boom)
    out = tmp_path / "v"
    code = main(["verify", "paper-circle", "--only", "capacity", "region_nonempty_bounded", "--out", str(out)])
    err = capsys.readouterr()
    assert code == EXIT_CHECK_ERROR == 4 and "Traceback" not in err.err + err.out
    assert "paper-circle: incomplete (1 error)" in err.out
    assert [c["status"] for c in json.loads((out / "report.json").read_text())["checks"]] == ["passed", "error"]


def test_cli_verify_names_the_valid_checks_for_an_unknown_one(tmp_path, capsys):
    assert main(["verify", "paper-circle", "--skip", "capacity", "nope", "--out", str(tmp_path / "v")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"swarmshape: error: verify: --skip: unknown check 'nope'; expected one of: {', '.join(NAMES)}"]
    assert not (tmp_path / "v").exists()


def test_a_misspelt_check_name_gets_the_close_ones(tmp_path, capsys):
    # "capacty" is one letter from "capacity": said before the list, from the CLI and from Python.
    assert main(["verify", "paper-circle", "--only", "capacty", "--out", str(tmp_path / "v")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"swarmshape: error: verify: --only: unknown check 'capacty' (did you mean 'capacity'?); "
        f"expected one of: {', '.join(NAMES)}"
    ]
    with pytest.raises(verify.CheckNameError, match=r"only: unknown check 'capacty' \(did you mean 'capacity'\?\)"):
        verify.select_checks(only=["capacty"])


def test_a_selection_that_leaves_no_check_names_the_flags(tmp_path, capsys):
    # The CLI names its flags (--only, --skip), not the Python API's keywords (only=, skip=).
    code = main(["verify", "paper-circle", "--only", "capacity", "--skip", "capacity", "--out", str(tmp_path / "v")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "swarmshape: error: verify: --skip: expected to leave at least one check, got --only capacity and --skip capacity"
    ]
    assert not (tmp_path / "v").exists()


def test_cli_verify_budget_stops_a_slow_check(registry, monkeypatch, tmp_path, capsys):
    _replace_check(registry, "capacity", lambda ctx: time.sleep(60))
    code = main(["verify", "paper-circle", "--only", "capacity", "--budget", "1", "--out", str(tmp_path / "v")])
    assert code == 0 and "| `capacity` | inconclusive |" in capsys.readouterr().out


def test_the_python_verify_has_the_cli_s_budget_by_default(registry):
    # Unbounded, a designer's symbolic identity runs 232 s in Scenario.verify() (the CLI stops
    # a check at 90 s). The default runs each check in a forked child, as the CLI does, stopped at DEFAULT_BUDGET; budget=None runs it here, unbounded.
    import os

    from swarmshape import load_scenario
    from swarmshape.api import DEFAULT_BUDGET

    def where(ctx):
        return verify.Check("capacity", "passed", None, None, f"pid {os.getpid()}")

    _replace_check(registry, "capacity", where)
    sc = load_scenario("paper-circle", ["robots.count=6", "simulation.duration=0.1"])
    (child,) = sc.verify(states=2, only=["capacity"]).checks
    (here,) = sc.verify(states=2, only=["capacity"], budget=None).checks
    assert DEFAULT_BUDGET == 90.0
    assert child.detail != f"pid {os.getpid()}" and here.detail == f"pid {os.getpid()}"


@pytest.mark.parametrize(("count", "robots"), [(1, 2), (8, 8), (100, 20)])
def test_the_random_states_have_the_scenario_s_swarm_up_to_20(count, robots):
    # the random states of an 8-robot scenario hold 8 robots, not 20.
    from swarmshape import load_scenario

    setup = load_scenario("paper-circle", [f"robots.count={count}"]).setup()
    assert verify.Context.from_setup(setup, states=2).robots == robots
