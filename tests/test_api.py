"""The Python API: Scenario.from_region / with_overrides / simulate / verify / codegen, α's one source."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import swarmshape.symbolic as S
import sympy as sp
from swarmshape.symbolic.latex import controller_latex, model_latex, objective_latex, region_latex, term_name

from swarmshape import Scenario, ScenarioError, load_scenario, sim, verify
from swarmshape.scenario import scenario_latex

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _gains(alpha):
    return S.Gains(Ks=(30.0,), kp=1.0, kij=1.0, gamma=150.0, alpha=alpha, L=(0.05,), r=0.3, rN=0.6)


def test_alpha_has_one_source_and_a_wrong_length_is_one_line():
    setup = load_scenario("paper-circle", ["robots.count=5"]).setup()
    assert np.array_equal(setup.alphas, np.full(5, 70.0)) and np.array_equal(setup.alpha, setup.alphas)  # controller.alpha = 70
    with pytest.raises(sim.FieldError, match=r"^alpha: expected nothing or gains.alpha's α_i = 70 .*got 1$"):
        replace(setup, alpha=1.0)  # a value that would win silently disagrees out loud
    with pytest.raises(
        sim.FieldError, match=r"^controller.alpha: expected 1 value or count = 5 values \(one per robot\), got 3 values$"
    ):
        replace(setup, gains=_gains((1.0, 2.0, 3.0)))
    with pytest.raises(sim.FieldError, match=r"controller.alpha: expected 1 value or count = 4 values .*got 3 values"):
        verify.Context(name="t", controller=setup.controller, gains=_gains((1.0, 2.0, 3.0)), count=4)
    ctx = verify.Context(name="t", controller=setup.controller, gains=_gains((50.0,)), count=4)
    assert np.array_equal(ctx.alpha, np.full(4, 50.0))
    with pytest.raises(ScenarioError, match=r"controller.alpha: expected 1 number or a list of 5 numbers, got \[1.0, 2.0, 3.0\]"):
        Scenario.from_region(S.circle(), count=5, gains=_gains((1.0, 2.0, 3.0)))


def test_a_shorthand_and_a_set_of_the_same_key_must_agree_in_python_too():
    # As the CLI refuses --robots 3 --set robots.count=5, sc.simulate(robots=7,
    # set={"robots.count": 3}) is refused, and does not run 7 robots without a word.
    sc = load_scenario("paper-circle")
    with pytest.raises(ScenarioError, match=r"^robots.count: expected one value, got robots=7 and set robots.count=3$"):
        sc.with_overrides(robots=7, set={"robots.count": 3})
    with pytest.raises(ScenarioError, match=r"^simulation.duration: expected one value, got duration=0.2 and set"):
        sc.simulate(duration=0.2, set=["simulation.duration=0.1"])
    assert sc.with_overrides(robots=3, set={"robots.count": 3}).count == 3


def test_the_initial_shorthand_takes_a_start_file_or_a_placement_in_python_too(tmp_path):
    start = tmp_path / "start.csv"
    start.write_text("x1,x2\n0.0,0.0\n0.5,0.0\n", encoding="utf-8")
    sc = load_scenario("paper-circle")
    np.testing.assert_array_equal(sc.with_overrides(robots=2, initial=str(start)).initial, [[0.0, 0.0], [0.5, 0.0]])
    assert sc.with_overrides(initial="outside").initial == "outside"


def test_overrides_are_the_clis_and_give_the_same_scenario_as_set():
    base = load_scenario("paper-circle")
    a = base.with_overrides(robots=7, duration=2.5, seed=3, set={"controller.alpha": 50})
    b = load_scenario("paper-circle", ["robots.count=7", "simulation.duration=2.5", "robots.seed=3", "controller.alpha=50"])
    assert a == b and a.gains.alpha == (50.0,) and base.with_overrides() is base
    built = Scenario.from_region(S.circle(), count=4, duration=0.5)
    assert built.with_overrides(set=["controller.alpha=40"]).gains.alpha == (40.0,)
    with pytest.raises(ScenarioError, match=r"region: expected an override of the run .*got 'region'"):
        built.with_overrides(set={"region.radius": 2.0})
    with pytest.raises(ScenarioError, match=r"unknown setting 'rtoll' \(did you mean 'rtol'"):
        Scenario.from_region(S.circle(), count=4, rtoll=1e-6)
    with pytest.raises(ScenarioError, match=r"robots.initial: expected an array of shape \(count, n\) = \(4, 2\)"):
        Scenario.from_region(S.circle(), count=4, initial=np.zeros((3, 2)))


def test_simulate_save_verify_report_and_codegen(tmp_path):
    sc = Scenario.from_region(S.circle(), count=4, duration=0.2, output_step=0.1)
    result = sc.simulate()
    assert result.status == "ok" and "status ok" in sim.output.result_html(result)
    names = {p.name for p in result.save(tmp_path / "run")}
    assert names == {"trajectory.npz", "snapshots.png", "lyapunov.png", "result.json"}
    saved = json.loads((tmp_path / "run" / "result.json").read_text())
    assert saved["robots"] == 4 and saved["scenario_table"]["robots"]["count"] == 4
    report = sc.verify(states=3, only=["skew_symmetry"])
    assert report.passed and [c.name for c in report.checks] == ["skew_symmetry"] and report.exit_status == 0
    assert "color:#070" in report.to_html() and report["skew_symmetry"].status == "passed"
    assert {p.name for p in report.save(tmp_path / "rep")} >= {"report.json", "report.md", "report.html"}
    with pytest.raises(ScenarioError, match=r"verify: states: expected an integer >= 1, got 0"):
        sc.verify(states=0)
    assert "Makefile" in {p.name for p in sc.codegen(tmp_path / "c")}
    # the notebook view carries the report's plots, embedded
    shown = sc.verify(states=5, only=["vdot_identity"]).to_html()  # what _repr_html_ shows
    assert "Residuals of the V̇ identity" in shown and "src='data:image/png;base64," in shown


def test_a_scenario_shows_its_design_in_brief_and_its_controller_in_full():
    """A scenario's notebook LaTeX had been its controller's derived terms, 21 kB for the egg."""
    sc = load_scenario(str(EXAMPLES / "egg.toml"))
    brief = scenario_latex(sc)
    assert len(brief) < 1500 and brief.startswith(r"$$\text{egg}")
    # x1²/a² with a = 9/5 is 25 x1²/81; the path (t, 2 sin t); the turning region fed forward; the swarm
    for part in (r"\frac{25 x_{1}^{2}}{81}", r"x_o(t)", r"\text{angle} = \frac{t}{5}", r"\text{fed forward}", r"N &= 60"):
        assert part in brief, part
    full = controller_latex(sc.controller)
    assert r"\Delta \xi" in full and len(full) > 10 * len(brief)


def test_latex_of_the_design():
    circle = S.circle()  # x1² + x2² − 9/4 ≤ 0 (radius 1.5)
    assert r"x_{1}^{2} + x_{2}^{2} - \frac{9}{4} \le 0" in region_latex(circle)
    assert objective_latex(circle.objectives[0]).startswith("$$") and r"k = 1" in objective_latex(circle.objectives[0])
    assert r"\beta" in model_latex(S.mass_damper(2))
    assert term_name("Delta xi (7)") == r"\Delta \xi\;\text{(7)}"
    assert term_name("d/dt Delta rho_ij") == r"\tfrac{d}{dt} \Delta \rho_{ij}"


def test_gains_default_to_the_papers_and_reprs_are_one_line():
    """A new user builds Gains by hand (found by the new-user check): the paper's circle gains are the
    defaults, a single number stands for one value, a wrong type names its field."""
    g = S.Gains(alpha=50)
    assert g.alpha == (50.0,) and g.Ks == (30.0,) and (g.kp, g.kij, g.gamma, g.L, g.r, g.rN) == (1, 1, 150, (0.05,), 0.3, 0.6)
    assert S.Gains(Ks=30, L=0.1).L == (0.1,)
    with pytest.raises(ValueError, match=r"controller.Ks: expected a number or a list of numbers, got None"):
        S.Gains(Ks=None)
    sc = Scenario.from_region(S.circle(), count=3, duration=0.1, output_step=0.05)
    res = sc.simulate()
    assert repr(res) == f"Result(name={res.name!r}, status='ok', robots=3, samples={len(res.times)}, t_end={res.t_end:g})"
    rep = sc.verify(states=2, only=["skew_symmetry"])
    assert repr(rep).startswith("Report(scenario=") and "\n" not in repr(rep)
    import swarmshape

    names = dir(swarmshape)
    assert len(names) == len(set(names)) and "importlib" not in names and {"symbolic", "Scenario"} <= set(names)


def test_from_region_refuses_what_a_file_would():
    """from_region is "validated as a TOML file would be": a half-plane, a 3D tube and a diamond
    |x1| + |x2| - 1 (kinks where f > 0) are refused there, not at simulate()."""
    x1, x2 = S.body_symbols(2)
    z = S.body_symbols(3)
    for region, said in (
        (S.half_plane(), "expected a bounded region"),
        (S.Region((S.Objective(z[0] ** 2 + z[1] ** 2 - 1, 3),), "tube"), "expected a bounded region"),
        (S.Region((S.Objective(sp.Abs(x1) + sp.Abs(x2) - 1, 2),), "diamond"), "expected continuous first partials"),
    ):
        with pytest.raises(ScenarioError, match=f"^Scenario.from_region: .*{said}"):
            Scenario.from_region(region, count=4)


def test_a_refusal_caused_by_pythons_overrides_says_so_as_the_cli_does():
    """simulate(set={"controller.r": 0.7}) refuses controller.rN (0.6, the scenario's) and says
    the override is why, as the CLI says "(with the command line's ...)"."""
    sc = Scenario.from_region(S.circle(1.5), count=6)
    with pytest.raises(ScenarioError) as err:
        sc.simulate(set={"controller.r": 0.7})
    assert str(err.value).endswith(
        "controller.rN: expected a number > controller.r = 0.7, got 0.6 (with the overrides' controller.r=0.7; "
        "the scenario alone is accepted)"
    )
    with pytest.raises(
        ScenarioError, match=r"controller\.alpha: expected a number > 0, got 0 \(set in Python: controller\.alpha=0\)$"
    ):
        load_scenario("paper-circle").simulate(set={"controller.alpha": 0})


def test_a_scale_that_reaches_zero_or_turns_negative_in_the_run_is_refused():
    """Motion(scale=1 − t/2) over 3 s is refused: run, it would diverge at t = 2 s (A = Rᵀ/s has a
    pole there) with α to lower as the remedy; the 101 sampled times of [0, 3] s miss t = 2 exactly."""
    shrink = S.Motion(2, scale=1 - S.TIME / 2, feedforward=True)
    with pytest.raises(
        ScenarioError, match=r"motion\.scale: expected a scale > 0 for t in \[0, 3\] s, got 1 - t/2 = 0 at t = 2 s"
    ):
        Scenario.from_region(S.circle(1.5), count=4, motion=shrink, duration=3.0)
    sc = Scenario.from_region(S.circle(1.5), count=4, motion=shrink, duration=1.0)  # s ≥ 1/2 over [0, 1] s
    with pytest.raises(ScenarioError, match=r"at t = 2 s"):
        sc.simulate(duration=3.0)
    # the earliest of a pole and a sampled non-positive scale is said: t − 1/2 is −1/2 at t = 0
    with pytest.raises(ScenarioError, match=r"got t - 1/2 = -0.5 at t = 0 s"):
        Scenario.from_region(S.circle(1.5), count=4, motion=S.Motion(2, scale=S.TIME - sp.Rational(1, 2)), duration=1.0)


def test_a_kinked_path_is_refused_inside_the_run_and_runs_outside_it():
    # An Abs/Max/Min in the path has a DiracDelta in its second derivative, which ends in no
    # "NameError: name 'DiracDelta' is not defined". A kink inside the run makes ẋ_o jump: refused, in words;
    # Abs(t + 5) is smooth on [0, T] (ẍ_o's DiracDelta(t + 5) is 0 there) and runs.
    with pytest.raises(ScenarioError, match=r"got a kink of Abs\(t - 1/2\) at t = 0.5 s \(its velocity jumps there\)"):
        Scenario.from_region(S.circle(), path=S.Path((sp.Abs(S.TIME - sp.Rational(1, 2)), sp.Integer(0))), count=3, duration=1.0)
    with pytest.raises(ScenarioError, match=r"motion: .*got a kink of Min\(1, t\) at t = 1 s"):
        Scenario.from_region(S.circle(), motion=S.Motion(2, angle=sp.Min(S.TIME, 1)), count=3, duration=2.0)
    far = Scenario.from_region(S.circle(), path=S.Path((sp.Abs(S.TIME + 5), sp.Integer(0))), count=3, duration=0.5)
    run = far.simulate()
    assert run.status == "ok"
    # the path's velocity there is +1 along x1 (d/dt |t + 5| = 1 for t > -5): the swarm follows it
    assert far.path.at(0.25)[1].tolist() == [1.0, 0.0] and far.path.at(0.25)[2].tolist() == [0.0, 0.0]
