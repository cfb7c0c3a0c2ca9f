"""``swarmshape design``: the geometric program's terms against the code that measures them, the check, the refusals."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from swarmshape.codegen.rate import control_rate
from swarmshape.sim import initial_state
from swarmshape.sim.result import sample_metrics

from swarmshape import codegen
from swarmshape.cli import main
from swarmshape.design import Infeasible, Spec, certificate_at, constants, force_bound, lam, solve, v0_bound
from swarmshape.design_check import check, designed_scenario, start_force, toml_text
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
    bound = v0_bound(c, ch.a, ch.b, ch.p)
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
    data = json.loads((tmp_path / "d" / "design.json").read_text())
    assert data["rows"][2]["spec"] == "separation" and data["rows"][2]["holds"] is True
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
        (["--rate", "-5"], "rate: expected a positive number, got -5.0"),
        (["--rate", "100", "--separation", "0"], "separation: expected a positive number, got 0.0"),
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
    with pytest.raises(DesignError, match=r"max-force: expected a positive number, got -1"):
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
