"""What simulate says beyond its status (sim.diagnose): warnings, and why a step collapsed."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import swarmshape.symbolic as S
import sympy as sp
from swarmshape.sim.diagnose import (
    INSIDE_TOL,
    LYAPUNOV_RISE,
    WarningKind,
    distance_outside,
    estimate_drift,
    explosive_start,
    lyapunov_increase,
    over_capacity,
    region_capacity,
)

from swarmshape import load_scenario, sim
from swarmshape.campaign import Run, Source, run_one
from swarmshape.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _setup(name: str, *overrides: str) -> sim.Setup:
    return load_scenario(name, list(overrides)).setup()


def _by_kind(result: sim.Result) -> dict[str, str]:
    return {w.kind: w.message for w in result.warnings}


def _sunflower(count: int, radius: float) -> np.ndarray:
    """``count`` points spread over a disk of ``radius`` (Vogel's spiral), all inside it."""
    k = np.arange(count)
    rho = radius * np.sqrt((k + 0.5) / count)
    phi = k * math.pi * (3 - math.sqrt(5))
    return np.stack([rho * np.cos(phi), rho * np.sin(phi)], axis=1)


# ----------------------------------------------------------------------------- capacity


# Hexagonal packing at r = 0.3 m gives each robot √3/2 · 0.09 = 0.077942 m²; the centres
# lie in the region, so the disks of diameter r fill it grown by r/2 = 0.15 m.  A disk of
# radius R then holds π (R + 0.15)² / 0.077942: 109.7 for R = 1.5 (the paper's circle: 100
# robots barely fit), 2.52 for R = 0.1, 399.9 for the circle scaled by 2 (radius 3 m); for
# R = 1 mm it would be 0.919, but one robot always fits.
# FCC at r = 0.3 gives r³/√2 = 0.019092 m³ each: a ball of radius 1.5 holds
# 4/3 π 1.65³ / 0.019092 = 985.6.
@pytest.mark.parametrize(
    ("ctrl", "expected", "rel"),
    [
        (S.derive(S.circle(1.5)), 109.7, 0.02),
        (S.derive(S.circle(0.1)), 2.52, 0.05),
        (S.derive(S.circle(1.5), motion=S.Motion(2, scale=2)), 399.9, 0.02),
        (S.derive(S.ball(1.5), path=S.Path((sp.Integer(0),) * 3)), 985.6, 0.05),
    ],
    ids=["paper-circle", "10-cm-disk", "scaled-by-2", "ball"],
)
def test_capacity_is_the_densest_packing_of_the_region_grown_by_half_r(ctrl, expected, rel):
    assert region_capacity(ctrl, 0.3, 0.0) == pytest.approx(expected, rel=rel)


def test_one_robot_always_fits():
    ctrl = S.derive(S.circle(0.001))
    assert region_capacity(ctrl, 0.3, 0.0) == 1.0
    assert over_capacity(ctrl, 0.3, 1, 0.0) is None
    assert over_capacity(ctrl, 0.3, 2, 0.0).message.startswith("2 robots in a region that holds about 1 at spacing r = 0.3 m")


def test_sixty_robots_in_a_millimetre_disk_are_over_capacity_and_near_each_other():
    """``ok`` with 60 robots in a 1 mm disk says why it is not fine."""
    setup = _setup(
        "paper-circle", "robots.count=60", "region.radius=0.001", "simulation.duration=0.002", "simulation.output_step=0.001"
    )
    res = sim.simulate(replace(setup, initial=_sunflower(60, 0.0009)))  # x_o(0) = 0
    w = _by_kind(res)
    assert res.status == "ok"
    assert w[WarningKind.OVER_CAPACITY].startswith("60 robots in a region that holds about 1 at spacing r = 0.3 m")
    # and how close the start put them (the warning says it, not only result.json's initial_spacing)
    spacing = res.metrics()["initial_spacing"]
    assert spacing < 1e-3 and w[WarningKind.OVER_CAPACITY].endswith(
        f"; the start placed them {spacing:.3g} m apart at the closest"
    )
    # Every pair is within the disk's diameter, 1.8 mm < r/10, at t = 0: all 60 · 59 / 2 of them.
    assert w[WarningKind.NEAR_COLLISION].startswith("1770 pairs came closer than r/10 = 0.03 m, from t = 0 s; closest ")
    rows = res.metrics()["warnings"]
    assert {"kind": "over_capacity", "message": w[WarningKind.OVER_CAPACITY]} in rows
    assert json.loads(json.dumps(rows)) == rows


def test_the_paper_ring_gives_no_capacity_collision_or_drift_warning():
    """100 robots in the ring (about 120 fit with the margin), 2 s: none of the three warnings.

    Robots pushed a few millimetres out by their neighbours are said (the capacity caveat
    of docs/theory.md §9), and only that.
    """
    res = sim.simulate(_setup("paper-ring", "simulation.duration=2"))
    assert res.status == "ok"
    assert set(_by_kind(res)) <= {WarningKind.OUTSIDE_AT_END}
    assert region_capacity(res.controller, 0.3, 2.0) > 100


# ----------------------------------------------------------------------------- pairs


def _ring_start(pair_gap: float | None) -> np.ndarray:
    """Six robots on the ring's mid-circle (radius 1.25 m, 1.25 m apart); with ``pair_gap``,
    robot 1 sits that far from robot 0 instead."""
    phi = np.arange(6) * math.pi / 3
    X = 1.25 * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    if pair_gap is not None:
        X[1] = X[0] + [0.0, pair_gap]
    return X


def test_a_pair_closer_than_a_tenth_of_r_is_a_near_collision():
    setup = _setup("paper-ring", "robots.count=6", "simulation.duration=0.2", "simulation.output_step=0.1")
    setup = replace(setup, initial_velocity="path")
    close = sim.simulate(replace(setup, initial=_ring_start(1e-3)))
    message = _by_kind(close)[WarningKind.NEAR_COLLISION]
    assert (
        message.startswith("1 pair came closer than r/10 = 0.03 m, from t = 0 s; closest ")
        and "(robots 1 and 2, t = " in message  # rows 0 and 1, numbered from 1
    )
    closest = float(re.search(r"closest (\S+) m", message).group(1))
    assert closest == pytest.approx(float(np.min(close.min_distance)), rel=1e-3) and closest <= 1e-3
    # The same six robots, spread: nothing to say at all.
    apart = sim.simulate(replace(setup, initial=_ring_start(None)))
    assert apart.status == "ok" and apart.warnings == ()


# ----------------------------------------------------------------------------- estimates, outside


def test_an_outside_start_drifts_the_estimates_and_ends_outside():
    """10 robots metres outside, 2 ms: β̂ is swept from 0 far past 10 times 0.5, and no robot is in yet."""
    res = sim.simulate(
        _setup("paper-circle-outside", "robots.count=10", "simulation.duration=0.002", "simulation.output_step=0.001")
    )
    w = _by_kind(res)
    assert res.status == "ok"
    # β: true 0.5, initial 0, so its reference distance is max(|0 − 0.5|, 0.5) = 0.5.
    worst = float(np.max(np.abs(res.H[:, :, 1] - 0.5)))
    assert worst > 10 * 0.5
    assert "beta estimate reached " in w[WarningKind.ESTIMATE_DRIFT]
    assert f"true 0.5, initial 0): {worst / 0.5:.3g} times its reference distance 0.5" in w[WarningKind.ESTIMATE_DRIFT]
    assert w[WarningKind.OUTSIDE_AT_END].startswith(
        f"10 robots more than {INSIDE_TOL * 1e3:g} mm outside the region at the end, t = 0.002 s"
    )


def test_drift_of_an_estimate_that_starts_exact_is_judged_against_the_true_value():
    """θ̂(0) = θ: the reference distance is |θ_j| (M: 1), so 5 away is wandering, 11 away is drift."""
    ctrl = S.derive(S.circle(1.5))  # mass–damper, θ = (M, β) = (1, 0.5)
    theta = np.asarray(ctrl.model.true_values, dtype=float)
    H = np.tile(theta, (3, 4, 1))  # 3 samples, 4 robots, all exact at t = 0
    times = np.array([0.0, 0.5, 1.0])
    H[1, 2, 0] = 1 + 5.0
    assert estimate_drift(ctrl, H, times) is None
    H[2, 3, 0] = 1 + 11.0
    w = estimate_drift(ctrl, H, times)
    assert (
        w.message == "M estimate reached 12 (robot 4, t = 1 s; true 1, initial 1): 11 times its reference distance 1"
    )  # H[:, 3]: the fourth robot


def test_warnings_in_the_cli_and_the_campaign_row(tmp_path, capsys):
    csv = tmp_path / "tight.csv"
    np.savetxt(csv, _sunflower(60, 0.0009), delimiter=",")
    out = tmp_path / "o"
    argv = ["simulate", "paper-circle", "--robots", "60", "--duration", "0.002", "--initial", str(csv), "--out", str(out)]
    assert main([*argv, "--set", "region.radius=0.001", "--set", "simulation.output_step=0.001"]) == 0
    lines = capsys.readouterr().out.splitlines()
    saved = json.loads((out / "result.json").read_text())
    assert saved["status"] == "ok"
    assert [ln for ln in lines if ln.startswith("warning: ")] == [f"warning: {w['message']}" for w in saved["warnings"]]
    assert {"over_capacity", "near_collision"} <= {w["kind"] for w in saved["warnings"]}
    row = run_one(Source.load("paper-circle-outside", []), Run(0, 0, {}, ("robots.count=10", "simulation.duration=0.002")))
    assert row["status"] == "ok" and row["warnings"] == 2 and row["warning_kinds"] == "estimate_drift,outside_at_end"


# ----------------------------------------------------------------------------- V


def test_a_rise_of_v_beyond_a_thousandth_is_warned_about_and_rounding_is_not():
    t = np.array([0.0, 0.05, 0.1, 0.15])
    # 9 -> 9.0095 is a rise of 0.0095/9 = 0.1056 % (> 0.1 %); 9 -> 9.008 is 0.0889 % (< 0.1 %)
    w = lyapunov_increase(t, np.array([10.0, 9.0, 9.0095, 8.0]))
    assert w.kind == WarningKind.LYAPUNOV_INCREASE and "V rose by 0.106 % between t = 0.05 and 0.1 s" in w.message
    assert lyapunov_increase(t, np.array([10.0, 9.0, 9.008, 8.0])) is None
    assert lyapunov_increase(t, np.array([10.0, 10.0 * (1 + 1e-15), 9.0, 8.0])) is None  # rounding
    assert lyapunov_increase(t, np.array([0.0, 1.0, np.nan, 2.0])) is None  # nothing to compare against
    assert LYAPUNOV_RISE == 1e-3


def test_a_rise_of_v_in_a_design_that_allows_one_says_why_not_a_guess():
    # A shrinking circle (scale 1 - 0.2 t, fed forward): the design's scaling term is known to
    # let V rise (its certificate says so), so the warning says the design allows the rise, not
    # "which V̇ ≤ 0 (29) rules out ...: an integration error or a premise that fails".
    ctrl = S.derive(S.circle(1.5), motion=S.Motion(2, scale=1 - S.TIME / 5, feedforward=True))
    setup = sim.Setup(
        name="shrink", controller=ctrl, gains=S.Gains(), count=40, estimate=(0.5, 0.0), initial="inside",
        initial_velocity="zero", seed=0, alpha=np.full(40, 70.0), settings=sim.Settings(duration=3.0),
    )  # fmt: skip
    res = sim.simulate(setup)
    (w,) = [w for w in res.warnings if w.kind == WarningKind.LYAPUNOV_INCREASE]
    said = "the region scales: (29) keeps a left-over term where pairs overlap, V may increase while it shrinks"
    assert w.message.endswith(f"as this design allows: {said}")
    assert "rules out" not in w.message and res.certified.reason == said


def test_v_rising_through_an_explosive_outside_start_is_warned_about(tmp_path):
    # 12 robots outside a rounded square x⁴/a⁴ + y⁴/a⁴ ≤ 1 (a = 1.4): V goes from 1.232e10
    # to 1.240e10 over the first 0.05 s (+0.66 %), through an explosive, ill-conditioned
    # start, and the summary says so (+0.657 % here).
    scen = tmp_path / "rsq.toml"
    scen.write_text(
        'dimension = 2\n[path]\nx = ["t", "2*sin(t)"]\n[constants]\na = 1.4\n'
        '[[objective]]\nexpr = "x1**4/a**4 + x2**4/a**4 - 1"\n'
        '[robots]\ncount = 12\ninitial = "outside"\nseed = 2\n[simulation]\nduration = 0.05\n'
    )
    res = sim.simulate(load_scenario(str(scen)).setup())
    assert res.status == "ok"
    assert "V rose by 0.657 % between t = 0 and 0.05 s" in _by_kind(res)[WarningKind.LYAPUNOV_INCREASE]


# ----------------------------------------------------------------------------- collapse


@pytest.mark.parametrize("method", ["dopri5", "rkc", "multirate", "rosenbrock"])
def test_a_floor_above_the_needed_step_is_named_as_the_cause(method):
    """min_step = 0.01 s on a swarm whose fastest local rate is ~30 1/s: the floor stops it at once."""
    res = sim.simulate(
        _setup(
            "paper-circle",
            "robots.count=20",
            "simulation.duration=0.5",
            "simulation.min_step=0.01",
            f"simulation.method={method}",
        )
    )
    assert res.status == "diverged"
    assert re.search(r"fastest robot \d+: local rate \S+ 1/s", res.reason)
    assert res.reason.count("t = ") == 1 and "a smaller simulation.min_step" in res.reason
    assert "the floor simulation.min_step = 0.01 s" in res.reason  # said against the floor it is measured by


def test_a_raised_floor_is_named_even_where_the_rate_would_allow_it():
    """12 robots outside the superellipse with α = 1000 and a floor
    of 1e-11 s.  The fastest robot's rate says steps of ~4e-13 s are needed, below any floor
    worth having, yet at the default floor 1e-12 s the run completes (the rate is a stability
    estimate, pessimistic here): a floor raised above the default that held the steps is
    what to lower, and the reason says so."""
    res = sim.simulate(
        load_scenario(
            str(EXAMPLES / "superellipse-outside.toml"),
            ["simulation.duration=1e-5", "controller.alpha=1e3", "simulation.min_step=1e-11"],
        ).setup()
    )
    assert res.status == "diverged" and "stayed below the floor 1e-11 s for 100 attempts" in res.reason
    assert "the floor simulation.min_step = 1e-11 s is above the default 1e-12 s: a smaller simulation.min_step" in res.reason


def test_the_outside_start_that_diverges_says_which_robot_and_what_to_change(tmp_path, capsys):
    """12 robots outside a superellipse (x⁴/a⁴ + y⁴/b⁴ ≤ 1, examples/) with α = 10⁵: the
    region term's local rate α k_p k |∇f|² is ~10¹⁵ 1/s there (|∇f| ≈ 31 at 0.8 m outside,
    α k|∇f|² ≈ 10⁸ and the adaptive terms multiply it), so DOPRI5's stable step 3.3/ρ is
    ~10⁻¹⁵ s and it stays below the floor 1e-12 s: a collapse, held for 100 attempts.

    (At rtol 1e-10 the example's step crosses 1e-12 s only briefly, at a jump at 8.5 µs, and
    the run goes on: test_a_step_that_dips_below_the_floor_...)"""
    out = tmp_path / "o"
    argv = ["simulate", str(EXAMPLES / "superellipse-outside.toml"), "--duration", "0.01", "--out", str(out)]
    code = main([*argv, "--set", "controller.alpha=1e5", "--set", "simulation.method=dopri5"])
    assert code == 3
    reason = json.loads((out / "result.json").read_text())["reason"]
    assert reason.startswith("step size stayed below the floor 1e-12 s for 100 attempts in a row, to t = ")
    assert float(re.match(r"step size stayed .* to t = (\S+) s", reason).group(1)) < 1e-9
    assert reason.count("t = ") == 1 and re.search(r"fastest robot \d+: local rate \S+ 1/s", reason)
    rate = float(re.search(r"local rate (\S+) 1/s", reason).group(1))
    assert rate > 3.3 / 1e-12  # the rate the floor cannot resolve: why this is a collapse
    assert 'robots.initial = "inside"' in reason and "controller.alpha" in reason and "controller.L" in reason
    # from outside, the design's own remedies too (for a quartic, 1.2 µs diverges, 0.33 s with the first)
    assert 'potential = "bounded"' in reason and "[robots] bounds" in reason
    # The summary's metrics are those of the last saved sample, and it says so.
    assert "at the last saved sample, t = 0 s;" in capsys.readouterr().out


def test_an_explosive_start_is_said_with_the_designs_remedies():
    """explosive_start on made-up counts: 21 samples over 1 s, the window 5 % of it ends at the
    first sample (0.05 s); 900,000 there of 900,000 + 19 · 5,000 = 995,000 is 90.45 % > 2/3."""
    ctrl = S.derive(S.circle(1.5))
    times = np.linspace(0.0, 1.0, 21)
    ev = np.concatenate([[0], 900_000 + 5_000 * np.arange(20)]) + 7  # a count that did not start at 0
    w = explosive_start(ctrl, times, ev, np.full(21, 4.0e9))
    assert w is not None and w.kind == "explosive_start"
    assert w.message.startswith("90.5 % of the RHS evaluations (900,000 of 995,000) went to the first 0.05 s of 1 s: ")
    assert "(V(0) = 4e+09)" in w.message and 'potential = "bounded"' in w.message and "[robots] bounds" in w.message
    # 60 % (1.8 of 3 million) is not more than 2/3; 99,500 evaluations in all are not worth a warning
    assert explosive_start(ctrl, times, np.concatenate([[0], np.linspace(1.8e6, 3e6, 20)]), None) is None
    assert explosive_start(ctrl, times, ev // 10, None) is None
    # a design with the remedies already in it is not told to take them
    bounded = S.Region((S.Objective(S.circle(1.5).objectives[0].expr, 2, 1.0, potential="bounded"),), "circle")
    told = explosive_start(S.derive(bounded, bounds={"M": (0.1, 10.0)}), times, ev, None).message
    assert "potential" not in told and "[robots] bounds" not in told and "start nearer the region" in told


def test_an_explosive_start_through_a_run_and_a_bounded_potential_that_removes_it():
    """superellipse-outside (12 robots 0.8 m outside a quartic, T = 3 s): 97 % of 1.6 million
    evaluations in its first 0.15 s; with the bounded potential the start is mild."""
    res = sim.simulate(load_scenario(str(EXAMPLES / "superellipse-outside.toml")).setup())
    said = _by_kind(res)[WarningKind.EXPLOSIVE_START]
    share = float(re.match(r"(\S+) % of the RHS evaluations", said).group(1))
    assert share > 90 and "went to the first 0.15 s of 3 s" in said, said
    mild = sim.simulate(load_scenario(str(EXAMPLES / "superellipse-outside.toml"), ["objective.1.potential=bounded"]).setup())
    assert WarningKind.EXPLOSIVE_START not in _by_kind(mild) and mild.rhs_evaluations < res.rhs_evaluations / 5


def test_a_step_budget_spent_in_tiny_steps_says_which_robot_and_what_to_change():
    """A run that spends its step budget in tiny steps (a rounded rectangle with α = 1e5 spends
    it by t = 3.6e-7 s) names the robot: the same account as a collapse, and the budget as one
    more remedy:
    superellipse-outside (12 robots 0.8 m outside a quartic), α = 1e3, 300 steps."""
    sets = ["simulation.duration=1e-3", "controller.alpha=1e3", "simulation.max_steps=300", "simulation.method=dopri5"]
    res = sim.simulate(load_scenario(str(EXAMPLES / "superellipse-outside.toml"), sets).setup())
    assert res.status == "failed" and res.reason.startswith("step budget exhausted: 300 step attempts ("), res.reason
    said = re.search(r"fastest robot (\d+): local rate (\S+) 1/s", res.reason)
    assert said, res.reason
    # the rate is a stability estimate: 3.3/rate is about the step DOPRI5 can take, and 300
    # such steps do not reach t = 1 ms (why the budget ran out)
    assert 300 * 3.3 / float(said.group(2)) < 1e-3
    assert 1 <= int(said.group(1)) <= 12 and "controller.alpha" in res.reason
    assert res.reason.endswith("; or a larger simulation.max_steps (now 300)")


@pytest.mark.parametrize("method", ["dopri5", "dopri5-scipy"])
def test_a_step_that_dips_below_the_floor_to_pass_a_jump_goes_on(method):
    """The superellipse example at rtol 1e-10: at t = 8.5 µs a robot's step must pass a jump of
    the right-hand side and dips below the floor 1e-12 s for a few attempts (19 in all here,
    at most 21 in a row over the whole 3 s run); no such attempt ends the run ``diverged``.
    The floor only decides whether a run stops, never which steps it
    takes: the run equals, bit for bit, the one whose floor (1e-20 s) it never reaches."""
    sets = ["simulation.rtol=1e-10", "simulation.duration=1e-5", "simulation.output_step=5e-6", f"simulation.method={method}"]
    scen = load_scenario(str(EXAMPLES / "superellipse-outside.toml"), sets)
    res = sim.simulate(scen.setup())
    low = sim.simulate(load_scenario(str(EXAMPLES / "superellipse-outside.toml"), [*sets, "simulation.min_step=1e-20"]).setup())
    assert res.status == low.status == "ok", res.reason
    assert 0 < res.steps_below_floor < 100 and low.steps_below_floor == 0
    assert res.metrics()["steps_below_floor"] == res.steps_below_floor
    assert np.array_equal(res.X, low.X) and np.array_equal(res.H, low.H) and res.rhs_evaluations == low.rhs_evaluations


@pytest.mark.parametrize("method", ["dopri5", "auto"])
def test_a_step_that_plunges_to_the_rounding_of_t_is_a_collapse_with_the_designs_remedies(method):
    """paper-circle with α = 10¹⁴ (10¹² times the paper's): the swarm starts inside, where the
    region term is zero, and the first robot pushed across the boundary meets a local rate of
    ~10⁸ 1/s and a jump of the region term's Hessian term α k_p ∇²P of that size: the step
    falls from ~10⁻³ s past the floor to the rounding of t (10 ε t ≈ 2.4e-17 s at t = 0.011 s)
    in fewer than 100 attempts.  The floor is not what stopped it, so a smaller one is not
    offered; the robots started inside, so neither is a start nearer the region."""
    res = sim.simulate(
        _setup(
            "paper-circle", "robots.count=20", "simulation.duration=0.5", "controller.alpha=1e14", f"simulation.method={method}"
        )
    )
    assert res.status == "diverged"
    assert res.reason.startswith("step size reached the rounding of t (t + h/10 = t) at t = ")
    assert res.reason.count("t = ") == 1 and re.search(r"fastest robot \d+: local rate \S+ 1/s", res.reason)
    assert "remedies: a smaller controller.alpha, or a smaller controller.L" in res.reason
    assert "robots.initial" not in res.reason and "simulation.min_step" not in res.reason
    assert res.steps_below_floor < 100
    # The robot named is the fastest at the last accepted state; its rate allows far longer
    # steps than the one that collapsed, and the reason says so rather than blaming it.
    assert re.search(r"that rate allows steps of about \S+ s, far longer than the step that collapsed", res.reason)


def test_a_raised_floor_below_which_no_floor_helps_comes_with_the_designs_remedies():
    """α = 10⁵ and a floor of 1e-11 s.  Lowering the floor to the default
    does not save this run (its rate asks for steps of ~5e-16 s, and at 1e-12 s it collapses at
    the same t), so the floor's remedy comes with the design's."""
    res = sim.simulate(
        load_scenario(
            str(EXAMPLES / "superellipse-outside.toml"),
            ["simulation.duration=1e-5", "controller.alpha=1e5", "simulation.min_step=1e-11"],
        ).setup()
    )
    assert res.status == "diverged" and "a smaller simulation.min_step; that rate asks for steps of about" in res.reason
    assert "below the default floor as well: if a smaller floor does not do, start nearer the region" in res.reason


def test_a_collapse_under_rkc_points_to_auto():
    """RKC alone cannot pass the superellipse's explosive start at rtol 1e-10 (its stability
    region is a strip around the real axis; the eigenvalues there are complex); ``auto`` can."""
    sets = ["simulation.duration=1e-5", "simulation.rtol=1e-10"]
    res = sim.simulate(load_scenario(str(EXAMPLES / "superellipse-outside.toml"), [*sets, "simulation.method=rkc"]).setup())
    assert res.status == "diverged" and 'or simulation.method = "auto"' in res.reason
    assert sim.simulate(load_scenario(str(EXAMPLES / "superellipse-outside.toml"), sets).setup()).status == "ok"


def test_a_step_that_collapses_at_the_edge_of_an_objectives_domain_names_the_robot_there(recwarn):
    # sqrt(x1) + x2² − 1 is not defined for x1 < 0 (body frame); the region moves along x1 at
    # 1 m/s, so a robot started 7.7 mm inside that edge reaches it at about 7.6 ms, where the
    # step collapses: the reason names the robot at that edge, and α is not among its remedies.
    x1, x2 = S.body_symbols(2)
    region = S.Region((S.Objective(sp.sqrt(x1) + x2**2 - 1, 2),), "sqrt")
    setup = sim.Setup(
        name="sqrt", controller=S.derive(region, path=S.Path((S.TIME, sp.Integer(0)))), gains=S.Gains(), count=20,
        estimate=(0.5, 0.0), initial="inside", initial_velocity="zero", seed=0, alpha=np.full(20, 70.0),
        settings=sim.Settings(duration=0.05),
    )  # fmt: skip
    res = sim.simulate(setup)
    assert res.status == "diverged", res.reason
    said = re.search(r"robot (\d+) \(at x = \[([-\d.e]+), ", res.reason)
    assert said and "is about to leave where the objectives are defined" in res.reason, res.reason
    i = int(said.group(1))
    # that robot is the one nearest the edge at the start: smallest body x1 = x1 − t at t = 0
    assert i == int(np.argmin(res.X[0][:, 0])) + 1, (i, res.X[0][:, 0].min())  # numbered from 1
    assert "controller.alpha" not in res.reason


def test_the_distance_outside_is_the_distance_where_the_gradient_vanishes_on_the_boundary():
    # f = (‖x‖² − 1)³ has ∇f = 0 on its boundary, and f/|∇f| = (r² − 1)/(6r) would read
    # a robot 40.9 mm out (r = 1.0409) as 13.4 mm. The distance along −∇f to the region is
    # r − 1 by hand; for the paper's circle f = ‖x‖² − R² the first-order value
    # (r² − R²)/(2r) = 0.05 · 3.05/3.1 = 0.04919 for r = 1.55, R = 1.5 becomes r − R = 0.05.
    x1, x2 = S.body_symbols(2)
    still = S.Path((sp.Integer(0), sp.Integer(0)))
    cubed = S.derive(S.Region((S.Objective((x1**2 + x2**2 - 1) ** 3, 2),), "cubed"), path=still)
    X = np.array([[1.0409, 0.0], [0.0, -1.2], [0.3, 0.2]])  # two outside, one inside
    fmax, dist = distance_outside(cubed, 0.0, X)
    assert dist == pytest.approx([0.0409, 0.2, 0.0], abs=1e-9) and fmax[2] < 0
    circle = S.derive(S.circle(1.5), path=still)
    assert distance_outside(circle, 0.0, np.array([[1.55, 0.0]]))[1] == pytest.approx([0.05], abs=1e-12)


def test_the_distance_outside_where_the_descent_line_misses_the_region():
    # In the upper half of the annulus 1 ≤ ‖x‖ ≤ 2.2, a robot in the hole below the x1 axis
    # walks along −∇(1 − ‖x‖²), radially outwards in the lower half-plane, which never reaches
    # the region; the first-order f/|∇f| there says 6.68 m where 0.93 m is right.
    # By hand, the nearest point of the region is a corner of the sector for a robot below the
    # axis and inside the hole: from (0.2, −0.3) the corner (1, 0) at √(0.8² + 0.3²) = 0.8544; from
    # (−0.074, −0.002) the corner (−1, 0) at √(0.926² + 0.002²) = 0.92600; from the centre, where
    # ∇(1 − ‖x‖²) = 0, every point of the unit half-circle at 1; from (3, 0) the point (2.2, 0) at
    # 0.8. The result is an upper bound (a length to a point of the region), within a grid step
    # (2 × bounding radius / 399, here < 0.03) of the distance.
    x1, x2 = S.body_symbols(2)
    still = S.Path((sp.Integer(0), sp.Integer(0)))
    sector = S.Region(
        (S.Objective(1 - x1**2 - x2**2, 2), S.Objective(x1**2 + x2**2 - sp.Rational(121, 25), 2), S.Objective(-x2, 2)), "sector"
    )
    ctrl = S.derive(sector, path=still)
    X = np.array([[0.2, -0.3], [-0.074, -0.002], [0.0, 0.0], [3.0, 0.0], [0.0, 1.5]])
    exact = np.array([np.hypot(0.8, 0.3), np.hypot(0.926, 0.002), 1.0, 0.8, 0.0])
    _, dist = distance_outside(ctrl, 0.0, X)
    assert np.all(dist >= exact - 1e-12) and np.all(dist <= exact + 0.03), dist
    assert dist[2:] == pytest.approx(exact[2:], abs=1e-12)  # along −∇f exact for (3, 0), and the centre's segment
    # the same sector turned by 90° and moved: the distance is a world distance, the same numbers
    turned = S.derive(sector, path=S.Path((S.TIME, sp.Integer(2))), motion=S.Motion(2, angle=sp.pi / 2))
    R = np.array([[0.0, -1.0], [1.0, 0.0]])
    _, moved = distance_outside(turned, 0.5, X @ R.T + [0.5, 2.0])
    assert moved == pytest.approx(dist, abs=1e-9)


# ----------------------------------------------------------------------------- in Python


def _drifting_start() -> tuple[sim.Result, list]:
    """10 robots metres outside the paper's circle for 2 ms, simulated through the Python API, and its warnings."""
    sc = load_scenario("paper-circle-outside")
    with pytest.warns(sim.SwarmshapeWarning) as record:
        res = sc.simulate(robots=10, duration=0.002, set=["simulation.output_step=0.001"])
    return res, list(record)


def test_simulate_issues_each_run_warning_once_through_python_warnings():
    res, record = _drifting_start()
    kinds = {w.kind for w in res.warnings}
    assert {WarningKind.ESTIMATE_DRIFT, WarningKind.OUTSIDE_AT_END} <= kinds
    issued = [w.category for w in record if issubclass(w.category, sim.SwarmshapeWarning)]
    # one per kind of the run, each its own class, with the message the CLI prints
    assert sorted(c.__name__ for c in issued) == sorted(sim.WARNING_CLASSES[k].__name__ for k in kinds)
    assert sim.EstimateDriftWarning in issued and sim.OutsideAtEndWarning in issued
    drift = next(w for w in record if w.category is sim.EstimateDriftWarning)
    assert str(drift.message) == f"paper-circle-outside: {_by_kind(res)[WarningKind.ESTIMATE_DRIFT]}"
    assert all(issubclass(c, UserWarning) for c in sim.WARNING_CLASSES.values())
    assert len(set(sim.WARNING_CLASSES.values())) == len(WarningKind)


def test_a_run_warning_is_filterable_by_its_class():
    import warnings

    sc = load_scenario("paper-circle-outside")
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        warnings.filterwarnings("ignore", category=sim.EstimateDriftWarning)
        sc.simulate(robots=10, duration=0.002, set=["simulation.output_step=0.001"])
    issued = {w.category for w in record}
    assert sim.EstimateDriftWarning not in issued and sim.OutsideAtEndWarning in issued


def test_the_notebook_view_of_a_run_with_warnings_is_not_green_and_lists_them():
    res, _ = _drifting_start()
    page = res._repr_html_()
    status = re.search(r"<span class='status' style='color:(#[0-9a-f]+)", page).group(1)
    assert status != "#070" and "status ok, " in page
    for w in res.warnings:
        assert f"<code>{w.kind}</code>" in page
    # a run without warnings stays green
    clean = replace(res, warnings=())
    assert "color:#070" in clean._repr_html_()


def test_verify_issues_a_check_warning_and_its_report_is_not_green():
    from swarmshape import verify

    sc = load_scenario("paper-circle")  # 100 robots in a circle that holds about 110: capacity is tight
    with pytest.warns(sim.CheckWarning, match="capacity: tight"):
        report = sc.verify(only=["capacity"], budget=None)
    assert report["capacity"].status == "warning"
    page = report._repr_html_()
    assert re.search(r"<span class='headline' style='color:(#[0-9a-f]+)'", page).group(1) != "#070"
    assert "<li class='warning'><code>capacity</code>: tight" in page
    passed = verify.Report(context=report.context, checks=[replace(report["capacity"], status="passed")])
    assert "class='headline' style='color:#070'" in passed._repr_html_()
