"""``swarmshape design``: the geometric program's terms against the code that measures them, the check, the refusals."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from swarmshape.codegen.rate import control_rate
from swarmshape.sim import initial_state
from swarmshape.sim.diagnose import SwarmshapeWarning
from swarmshape.sim.result import sample_metrics

from swarmshape import codegen
from swarmshape.cli import main
from swarmshape.design import Infeasible, Spec, certificate_at, constants, force_bound, lam, solve, v0_bound
from swarmshape.design_check import check, markdown, start_force, toml_text
from swarmshape.design_runs import designed_scenario
from swarmshape.scenario import load_scenario

EGG = str(Path(__file__).resolve().parents[1] / "examples" / "egg.toml")


@pytest.fixture(scope="module")
def egg():
    return load_scenario(EGG).with_overrides(robots=12, duration=1.0)


@pytest.fixture(scope="module")
def egg_design(egg):
    spec = Spec(rate=60.0, max_force=15.0, separation=0.02)
    c = constants(egg, "paper", "barrier", spec)
    return spec, c, solve(c, spec)


def _start_V(sc) -> float:
    setup = sc.setup()
    ctrl, gains = setup.controller, setup.gains
    X, V, H, _ = initial_state(setup)
    backend = codegen.CasadiBackend(codegen.build(ctrl, gains))
    swarm = codegen.Swarm(np.asarray(setup.alphas, dtype=float), np.tile(ctrl.model.true_values, (len(X), 1)))
    return float(sample_metrics(backend, swarm, gains, 0.0, X, V, H)["V"])


def test_the_programs_lambda_is_control_rates_on_the_designed_scenario(egg, egg_design):
    spec, c, ch = egg_design
    designed = designed_scenario(egg, ch, spec)
    g = designed.gains
    rate = control_rate(codegen.build(designed.controller, g), designed.loop.slots(g.r, g.rN, designed.dimension))
    assert rate.fastest == pytest.approx(lam(c, ch.a, ch.b), rel=1e-5)
    assert rate.fastest <= spec.margin * spec.rate * (1 + 1e-6)


def test_the_programs_V0_and_start_force_bound_the_designed_start(egg, egg_design):
    spec, c, ch = egg_design
    designed = designed_scenario(egg, ch, spec)
    measured = _start_V(designed)
    bound = v0_bound(c, ch.a, ch.b, ch.p, ch.l)
    assert measured <= bound * (1 + 1e-9)
    assert bound <= measured * 1.01  # the dropped cross terms are small at the egg's start
    force = start_force(designed)
    assert force <= float(np.max(force_bound(c, ch.a, ch.b, ch.K, ch.p))) * (1 + 1e-9)
    assert force <= spec.max_force * (1 + 1e-6)


def test_the_designed_run_meets_its_certified_and_measured_specification(egg, tmp_path):
    spec = Spec(rate=60.0, max_force=15.0, separation=0.02, settle=4.0)
    # settle is measured on V(t) of a run that outlasts it (4 s), not at all on a shorter one
    out = check(egg.with_overrides(duration=5.0), spec, tmp_path / "d", checks=("vdot_identity", "pair_antisymmetry"))
    assert out.verify_passed is True
    rows = {r.spec: r for r in out.rows}
    assert set(rows) == {"rate", "max_force", "separation", "settle"}
    assert out.choice.constants.pair == "barrier"  # the paper's pair potential certifies no separation
    sep = rows["separation"]
    assert sep.certified >= 0.02 * (1 - 1e-6) and sep.measured >= sep.certified  # the bound holds on the run
    assert all(r.ok for r in out.rows), out.rows
    # the run stays within the continuous loop's certificate from its start; one that leaves it does not pass
    assert out.run["certificate_broken"] == [] and out.passed
    left = dataclasses.replace(out, run={**out.run, "certificate_broken": ["V(t) reached 5966 against its bound 3081"]})
    assert not left.passed
    # a check verify could not decide is said in design.md's first line, not hidden under "passed"
    assert out.run["verify_inconclusive"] == {}
    budget = dataclasses.replace(
        out, run={**out.run, "verify_inconclusive": {"symbolic_vdot_identity": "stopped at the 90 s budget"}}
    )
    assert (
        "verify: passed; symbolic_vdot_identity inconclusive: stopped at the 90 s budget)"
        in markdown(budget, "egg").splitlines()[2]
    )
    data = json.loads((tmp_path / "d" / "design.json").read_text())
    assert data["rows"][2]["spec"] == "separation" and data["rows"][2]["holds"] is True
    # design.md says where the run ends (what the specifications do not bound), from the run's own metrics
    text = (tmp_path / "d" / "design.md").read_text()
    assert (
        f"At the end of the designed run (t = {out.run['duration']:g} s): max f {out.run['max_region_violation']:.3g}, " in text
    )
    assert (
        f"closest pair {out.run['min_pair_distance']:.3g} m ({out.run['min_pair_distance_over_time']:.3g} m over the run)" in text
    )
    # design.md lists the program's constants: our own numbers read back as written, unescaped
    listed = out.choice.constants.listed()
    md = dict(
        line[2:].split(": ", 1)
        for line in (tmp_path / "d" / "design.md").read_text().splitlines()
        if line.startswith("- ") and ": " in line
    )
    numbers = {k: v for k, v in listed.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    assert numbers and all(json.loads(md[k]) == v for k, v in numbers.items())
    written = tomllib.loads((tmp_path / "d" / "design.toml").read_text())
    assert written["controller"]["rate"] == 60.0 and written["robots"]["max_force"] == 15.0
    assert written["pair"]["potential"] == "barrier"
    assert load_scenario(str(tmp_path / "d" / "design.toml")).gains.gamma == pytest.approx(out.scenario.gains.gamma)


def test_an_impossible_separation_names_itself_and_a_nearest_value_that_is_feasible(egg):
    spec = Spec(rate=60.0, max_force=15.0, separation=0.25)
    c = constants(egg, "paper", "barrier", spec)
    with pytest.raises(Infeasible) as err:
        solve(c, spec)
    message = str(err.value)
    assert "\n" not in message and "separation 0.25 m" in message
    nearest = float(message.split("separation at most ")[1].split(" m")[0])
    assert 0.0 < nearest < 0.25
    relaxed = Spec(rate=60.0, max_force=15.0, separation=nearest)  # the value as said (rounded the feasible way)
    ch = solve(constants(egg, "paper", "barrier", relaxed), relaxed)
    assert ch.slowest > 0


def test_a_rate_too_low_for_the_start_force_names_the_force(egg):
    spec = Spec(rate=60.0, max_force=1e-3)
    c = constants(egg, "paper", "paper", spec)
    with pytest.raises(Infeasible, match=r"max-force 0\.001 N .*max-force at least [0-9.e+-]+ N"):
        solve(c, spec)


@pytest.mark.parametrize(
    "argv, said",
    [
        (["--rate", "-5"], "--rate: expected a finite positive number, got -5\n"),  # as typed, not -5.0
        (["--rate", "100", "--separation", "0"], "--separation: expected a finite positive number, got 0\n"),
        (["--rate", "inf"], "error: design: --rate: expected a finite positive number, got inf\n"),
        (["--rate", "abc"], "error: design: argument --rate: invalid float value: 'abc'\n"),  # the program named once
        ([], "--rate: required"),
        (["--rate", "100", "--separation", "0.3"], "--separation: expected a distance below controller.r = 0.3 m"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, said, capsys, tmp_path):
    assert main(["design", "paper-circle", "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1


def test_design_toml_keeps_a_hostile_name_as_data():
    name = 'x"]\n[controller]\nalpha = 1 # \\'
    text = toml_text({"name": name, "controller": {"alpha": 2.0}}, [f"from the scenario {name}"])
    assert tomllib.loads(text) == {"name": name, "controller": {"alpha": 2.0}}
    assert all(line.startswith("#") for line in text.splitlines()[:1])


def test_scenario_design_needs_a_rate(tmp_path):
    from swarmshape.design import DesignError

    with pytest.raises(DesignError, match=r"rate: required"):
        load_scenario("paper-circle").design(out=tmp_path / "o")
    with pytest.raises(DesignError, match=r"design: max-force: expected a finite positive number, got -1"):
        load_scenario("paper-circle").design(rate=100, max_force=-1, out=tmp_path / "o")


def test_the_outside_constraint_holds_as_sim_certified_bounds_the_designed_start():
    sc = load_scenario("paper-circle").with_overrides(robots=12, duration=1.0)
    spec = Spec(rate=60.0, max_force=15.0, outside=0.7)
    c = constants(sc, "paper", "barrier", spec)
    ch = solve(c, spec)
    designed = designed_scenario(sc, ch, spec)
    setup = designed.setup()
    ctrl, gains = setup.controller, setup.gains
    X, V, H, _ = initial_state(setup)
    backend = codegen.CasadiBackend(codegen.build(ctrl, gains))
    swarm = codegen.Swarm(np.asarray(setup.alphas, dtype=float), np.tile(ctrl.model.true_values, (len(X), 1)))
    cert = certificate_at(designed, backend, swarm, (X, V, H), _start_V(designed))
    (bound,) = [b.bound for b in cert.bounds if b.quantity == "distance outside the region"]
    assert 0.0 < bound <= 0.7 * (1 + 1e-6)


def test_the_offered_bounds_are_the_scenarios_own_or_its_mass_widened_to_the_estimate():
    from swarmshape.design_estimates import BOUNDS_SPREAD, offered_bounds

    # paper-circle: true (M, β) = (1, 0.5), θ̂(0) = (0.5, 0): M within [min(0.5, 1 − 0.5), max(0.5, 1 + 0.5)]
    # = [0.5, 1.5], β within [min(0, 0.25), max(0, 0.75)] = [0, 0.75]
    assert BOUNDS_SPREAD == 0.5
    assert offered_bounds(load_scenario("paper-circle")) == (("M", 0.5, 1.5), ("beta", 0.0, 0.75))
    own = load_scenario("paper-circle-outside-designed")
    assert offered_bounds(own) == (("M", 0.2, 5.0), ("beta", 0.0, 2.0))


def test_the_estimates_factor_is_the_bound_over_the_true_mass_and_holds_on_the_run():
    from swarmshape.codegen.rate import run_rate

    from swarmshape.design import loop_lambda, with_bounds

    # L = 5 (the paper's 0.05 × 100) so that 20 robots' mass estimates wind up within 1 s
    sc = load_scenario("paper-circle").with_overrides(robots=20, duration=1.0, set={"controller.L": 5.0})
    spec = Spec(rate=100.0, max_force=20.0)
    c = constants(sc, "paper", "barrier", spec)
    assert c.factor == 1.0 and c.bounds == ()
    # M̂ ≤ 1.5 and M = 1: max |eig M⁻¹ M̂| = 1.5 / 1
    bounded = with_bounds(c, sc, (("M", 0.5, 1.5),))
    assert bounded.factor == pytest.approx(1.5, rel=1e-12)
    assert with_bounds(c, sc, (("beta", 0.0, 2.0),)) is None  # M left unbounded: F has no bound
    ch = solve(bounded, spec)
    # the program's λ: F (a λ_region + n_c b λ_pair) + K K_s / M
    assert loop_lambda(bounded, ch.a, ch.b, ch.K) == pytest.approx(
        1.5 * lam(bounded, ch.a, ch.b) + ch.K * bounded.Ks[1] / 1.0, rel=1e-12
    )
    designed = designed_scenario(sc, ch, spec)
    assert designed.bounds == (("M", 0.5, 1.5),)
    with pytest.warns(SwarmshapeWarning):  # a 1 s run ends with robots still outside
        res = designed.simulate()
    g = designed.gains
    rr = run_rate(
        codegen.build(designed.controller, g), res.times, res.X, res.V, res.H, designed.alpha,
        np.asarray(designed.model.true_values), slots=designed.loop.slots(g.r, g.rN, designed.dimension),
    )  # fmt: skip
    assert rr.factor_max == pytest.approx(1.5, rel=1e-9)  # the estimates wind up, and the projection holds them at the bound


def test_a_run_beyond_the_programs_rate_charges_the_program_and_the_next_run_holds():
    from swarmshape.design_runs import corrected

    # 20 robots, 1 s, L = 5: without bounds the mass estimates wind up at the start, so λ over the first
    # run exceeds the program's, which charged F = 1 (with the paper's L it takes 100 robots: M̂/M 3.4)
    sc = load_scenario("paper-circle").with_overrides(robots=20, duration=1.0, set={"controller.L": 5.0})
    spec = Spec(rate=100.0, max_force=20.0)
    ch = solve(constants(sc, "paper", "barrier", spec), spec)
    kept, rounds, why = corrected(sc, ch, spec)
    assert why == ""
    assert rounds[0]["lambda_run"] > spec.margin * spec.rate and rounds[0]["correction"] == 1.0
    assert len(rounds) >= 2 and rounds[1]["correction"] > 1.0
    assert kept.rate.rate <= spec.margin * spec.rate and kept.holds(spec)
    assert kept.choice.a < ch.a  # the charged program gives a softer region gain


def test_an_impossible_specification_over_every_option_is_one_line_of_the_nearest_one(egg):
    from swarmshape.design_check import choose, options

    spec = Spec(rate=60.0, max_force=15.0, separation=0.25)
    cands, failed = options(egg, spec)
    assert {c.option.split(", bounds")[0].split(", no bounds")[0] for c in cands} >= {"region paper, pair barrier"}
    with pytest.raises(Infeasible) as err:
        choose(cands, spec, failed)
    message = str(err.value)
    assert "\n" not in message and "separation 0.25 m" in message and "other options" in message
    assert math.isfinite(err.value.sigma) and err.value.sigma > 1


def test_the_excitation_along_the_path_is_the_hand_derived_one_and_bounds_L():
    from swarmshape.design import adaptation_rate
    from swarmshape.design_estimates import excitation

    # paper-circle: x_o = (t, 2 sin t), mass-damper Y = [ẍ_r, ẋ_r] per axis (19), at s = 0: ẋ_r = (1, 2 cos t),
    # ẍ_r = (0, −2 sin t), so YᵀY = [[4 sin²t, −4 sin t cos t], [−4 sin t cos t, 1 + 4 cos²t]]: trace 5, det
    # 4 sin²t, λ_max = (5 + √(25 − 16 sin²t))/2, largest 5 at t = 0; its mean over [0, T] has the entries
    # 4 (½ − sin 2T / 4T), −sin²T / (2T) ... (∫ sin t cos t = sin²T / 2) and 1 + 4 (½ + sin 2T / 4T). × L = 0.05.
    sc = load_scenario("paper-circle")
    T, L0 = 20.0, 0.05
    s2 = 0.5 - math.sin(2 * T) / (4 * T)
    sc_ = 4 * math.sin(T) ** 2 / (2 * T)
    mean = np.array([[4 * s2, -sc_], [-sc_, 1 + 4 * (1 - s2)]]) * L0
    lo, hi = excitation(sc.setup().controller, np.array([L0, L0]), T)
    assert hi == pytest.approx(5 * L0, rel=1e-12)
    assert lo == pytest.approx(float(np.linalg.eigvalsh(mean).min()), rel=2e-2)  # 400 samples against the integral
    spec = Spec(rate=100.0, max_force=20.0)
    c = constants(sc.with_overrides(robots=20), "paper", "barrier", spec)
    ch = solve(c, spec)
    # the s–θ̂ loop stays overdamped at the stiffest moment: 4 M σ_max l ≤ (K K_s)² (M = 1)
    assert 4 * 1.0 * c.excitation[1] * ch.l <= (ch.K * c.Ks[0]) ** 2 * (1 + 1e-6)
    assert ch.l > 1.0  # the tie-break takes L as large as that leaves room for
    assert ch.adaptation == pytest.approx(adaptation_rate(c, ch.K, ch.l)) == pytest.approx(ch.l * lo / (ch.K * 30.0))


@pytest.mark.parametrize(
    "name, robots, acting",
    [("paper-circle-outside", 20, 0), ("paper-circle", 100, 1)],  # robots start outside; 100 start closer than r
)
def test_the_programs_start_rates_are_run_rates_at_the_designed_start(name, robots, acting):
    from swarmshape.codegen.rate import run_rate

    from swarmshape.design import loop_lambda, start_lam

    # both parts of λ at the start are linear in α and γ, so at the designed gains they are a and b times
    # the scenario's
    sc = load_scenario(name).with_overrides(robots=robots, duration=1.0)
    spec = Spec(rate=100.0, max_force=20.0)
    c = constants(sc, "bounded", "barrier", spec)
    assert c.start_rates[acting] > 0
    ch = solve(c, spec)
    designed = designed_scenario(sc, ch, spec)
    setup = designed.setup()
    X, V, H, _ = initial_state(setup)
    g = designed.gains
    rr = run_rate(
        codegen.build(designed.controller, g), np.array([0.0]), X[None], V[None], H[None], designed.alpha,
        np.asarray(designed.model.true_values), slots=designed.loop.slots(g.r, g.rN, designed.dimension),
    )  # fmt: skip
    assert rr.region_max == pytest.approx(ch.a * c.start_rates[0], rel=1e-9)
    assert rr.pair_max == pytest.approx(ch.b * c.start_rates[1], rel=1e-9)
    assert start_lam(c, ch.a, ch.b) <= spec.margin * spec.rate
    assert rr.rate <= loop_lambda(c, ch.a, ch.b, ch.K) * (1 + 1e-9)  # M̂(0) = 0.5 M: the start is within F = 1


def test_a_rate_the_runs_measure_as_not_met_is_refused_with_the_lowest_doubled_rate_that_holds(monkeypatch, tmp_path):
    from types import SimpleNamespace

    import swarmshape.design_check as dc
    from swarmshape.design_check import Outcome, Row, rate_refusal

    spec = Spec(rate=5.0, max_force=20.0)
    rounds = [{"status": "diverged"}, {"status": "ok"}]

    def outcome(rate_measured: float, status: str = "ok") -> Outcome:
        rows = (Row(spec="rate", requested=5.0, certified=4.99, measured=rate_measured, kind="max"),)
        return Outcome(
            spec=spec, choice=None, scenario=None, rows=rows, gains={}, run={"status": status, "rounds": rounds, "lambda": 3e9}
        )

    assert rate_refusal(None, spec, outcome(4.9), tmp_path) is None  # the rate holds as measured: nothing to refuse
    asked = []

    def fake_check(sc, sp, out, verify=True):  # 10 Hz: no gains; 20 Hz: runs but does not hold; 40 Hz holds
        asked.append((sp.rate, Path(out).relative_to(tmp_path), verify))
        if sp.rate == 10:
            raise Infeasible("design: none")
        option = SimpleNamespace(constants=SimpleNamespace(option="region paper, pair barrier, no bounds"))
        rows = (
            Row(
                spec="rate",
                requested=sp.rate,
                certified=0.9 * sp.rate,
                measured=sp.rate * (0.9 if sp.rate == 40 else 2),
                kind="max",
            ),
        )
        return SimpleNamespace(passed=sp.rate == 40, choice=option, rows=rows, run={"status": "ok"})

    monkeypatch.setattr(dc, "check", fake_check)
    line = rate_refusal(None, spec, outcome(3.5e9), tmp_path)
    assert asked == [(10.0, Path("rate-10"), False), (20.0, Path("rate-20"), False), (40.0, Path("rate-40"), False)]
    assert "\n" not in line and line.startswith("design: rate 5 Hz cannot be met, measured: 1 of 2 sampled run(s)")
    assert "3e+09 1/s against 4 1/s" in line
    assert line.endswith(
        "10 Hz has no gains, 20 Hz does not hold either (rate), 40 Hz holds (region paper, pair barrier, no bounds)"
    )


def test_a_run_clipped_beyond_the_starts_bound_is_said_with_its_largest_force():
    from swarmshape.design_check import Outcome, saturation_line

    spec = Spec(rate=100.0, max_force=20.0)

    def line(run):
        return saturation_line(Outcome(spec=spec, choice=None, scenario=None, rows=(), gains={}, run=run))

    assert line({"saturated_share": 0.0, "largest_requested_force": 19.0}) is None  # never clipped: nothing to say
    said = line({"saturated_share": 0.00046, "largest_requested_force": 116.81})
    assert said.startswith("along the run u asked up to 116.8 N against max-force 20 N, clipped in 0.046 % of robot-time")
