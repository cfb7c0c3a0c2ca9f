"""The runs of a design (docs/guide/design-spec.md, "Runs that correct the program"): the designed
scenario simulated sampled at the rate with the force limit, λ over its run measured, and the program
charged what a run measured beyond it."""

from __future__ import annotations

import importlib.util
import warnings
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from swarmshape import codegen
from swarmshape.codegen.rate import control_rate, run_rate
from swarmshape.sim.diagnose import SwarmshapeWarning

from .design import Choice, Infeasible, Spec, lam, loop_lambda, solve, start_lam, with_potentials

#: Runs of the designed scenario at most, each correcting the program's λ by what the last one measured.
ROUNDS = 3
#: The measured correction is charged with this much room (the run's λ moves with the gains).
CORRECTION_ROOM = 0.05
#: One run charges the program at most this much more: λ over a run can come from one moment (a pair
#: pressed together between samples) that softer gains do not reach, and the next run measures again.
MAX_CHARGE = 4.0
#: A run that diverged charges the program this much more (λ dt ≥ 2 diverges: half the budget).
DIVERGED_CHARGE = 2.0
#: Whether the sampled simulator (sim/sampled.py) is there: without it the check runs continuous control.
SAMPLED = importlib.util.find_spec("swarmshape.sim.sampled") is not None


def designed_scenario(sc, ch: Choice, spec: Spec):
    """``sc`` with the chosen potentials and gains, the rate and the force limit."""
    g = sc.gains
    keys: dict[str, Any] = {
        "controller.alpha": [float(v) * ch.a for v in g.alpha] if len(g.alpha) > 1 else float(g.alpha[0]) * ch.a,
        "controller.gamma": g.gamma * ch.b,
        "controller.Ks": [float(v) * ch.K for v in g.Ks] if len(g.Ks) > 1 else float(g.Ks[0]) * ch.K,
        "controller.kp": g.kp * ch.p,
        "controller.L": [float(v) * ch.l for v in g.L] if len(g.L) > 1 else float(g.L[0]) * ch.l,
        "controller.rate": float(spec.rate),
    }
    if spec.max_force is not None:
        keys["robots.max_force"] = float(spec.max_force)
    box = ch.constants.bounds
    if box or sc.bounds:  # {}: the projection off (the "no bounds" option on a scenario that has bounds)
        keys["robots.bounds"] = {n: [lo, hi] for n, lo, hi in box}
    return with_potentials(sc, ch.constants.region, ch.constants.pair).with_overrides(set=keys)


@dataclass(frozen=True, kw_only=True)
class DesignRun:
    """One designed scenario simulated: the choice, the scenario, its run and λ over the run."""

    choice: Choice
    scenario: Any
    result: Any
    rate: Any  # codegen.rate.RunRate
    status: str  # the run's metrics' status ("ok", "diverged", ...)

    def holds(self, spec: Spec) -> bool:
        return self.rate.rate <= spec.margin * spec.rate * (1 + 1e-6) and self.status == "ok"


def design_run(sc, ch: Choice, spec: Spec) -> DesignRun:
    """Simulate the designed scenario (sampled, at the rate, with the force limit) and measure λ over its run."""
    designed = designed_scenario(sc, ch, spec)
    # saved at every control sample at least: the held loop's e_{k+1} = (1 − λ dt) e_k is judged at the samples
    keys: dict[str, Any] = {"simulation.output_step": min(float(designed.settings.output_step), 1.0 / spec.rate)}
    if not SAMPLED:
        keys["simulation.control"] = "continuous"
    run_sc = designed.with_overrides(set=keys)
    with warnings.catch_warnings():  # the run's warnings are in its metrics, and in design.md
        warnings.simplefilter("ignore", SwarmshapeWarning)
        result = run_sc.simulate()
    design = codegen.build(designed.controller, designed.gains)
    slots = designed.loop.slots(designed.gains.r, designed.gains.rN, designed.dimension)
    # measured: λ over the run's saved states (as verify's control_rate does), the estimates' drift included
    rate = run_rate(
        design, result.times, result.X, result.V, result.H, designed.alpha, np.asarray(designed.model.true_values), slots=slots
    )
    return DesignRun(choice=ch, scenario=designed, result=result, rate=rate, status=str(result.metrics()["status"]))


def corrected(sc, ch: Choice, spec: Spec) -> tuple[DesignRun, list[dict[str, float]], str]:
    """Design, run, and where λ over the run exceeds the program's, charge the program that much more
    (ρ, :attr:`Constants.correction`) and design again, at most :data:`ROUNDS` runs.

    The program's λ linearises at the boundary, at contact and at the start; a run reaches pairs pressed
    closer than r and estimates wound up while u is saturated.  ρ = (λ_run − K_s/M) / the charged part,
    at most :data:`MAX_CHARGE` a run (:data:`DIVERGED_CHARGE` after a divergence).  Returns the kept run
    (the first that holds, else the least λ that did not diverge), a row per run, and why a program failed.
    """
    rounds: list[dict[str, float]] = []
    done: list[DesignRun] = []
    why = ""
    for k in range(ROUNDS):
        t = design_run(sc, ch, spec)
        done.append(t)
        c = ch.constants
        charged = c.factor * c.correction * max(lam(c, ch.a, ch.b), start_lam(c, ch.a, ch.b))
        s_loop = ch.K * c.Ks[1] / c.mass[0]
        status = t.status
        rounds.append(
            {"round": k + 1, "correction": c.correction, "lambda_program": loop_lambda(c, ch.a, ch.b, ch.K),
             "lambda_run": t.rate.rate, "factor_run": t.rate.factor_max, "slowest": ch.slowest, "status": status}
        )  # fmt: skip
        if t.holds(spec) or k == ROUNDS - 1 or not charged > 0:
            break
        if status == "ok":
            rho = min(max((t.rate.rate - s_loop) / charged, 1.0) * (1 + CORRECTION_ROOM), MAX_CHARGE)
        else:  # a run that diverged measures nothing of use beyond it: halve the budget (λ dt ≥ 2 diverges)
            rho = DIVERGED_CHARGE
        try:
            ch = solve(replace(c, correction=c.correction * rho), spec)
        except Infeasible as exc:
            why = f"round {k + 2}: {str(exc).removeprefix('design: ')}"
            break
    best = max(range(len(done)), key=lambda k: (done[k].holds(spec), rounds[k]["status"] == "ok", -rounds[k]["lambda_run"]))
    for k, r in enumerate(rounds):
        r["kept"] = k == best
    return done[best], rounds, why


def boundary_lambda(designed) -> float:
    """codegen.rate.control_rate's λ on the designed scenario (the export header's estimate)."""
    design = codegen.build(designed.controller, designed.gains)
    return control_rate(design, designed.loop.slots(designed.gains.r, designed.gains.rN, designed.dimension)).fastest


def rank(r: DesignRun, spec: Spec, top: float) -> tuple:
    """The measured rate holding, a run that did not diverge, the slowest rate (ties within 0.1 % of ``top``),
    bounds (their F is a bound; without, the program's F = 1 is what a run did not exceed), the largest a b K p l."""
    ch, near = r.choice, r.choice.slowest >= top * (1 - 1e-3)
    ok = r.status == "ok"
    return (r.holds(spec), ok, near, 0.0 if near else ch.slowest, bool(ch.constants.bounds), ch.a * ch.b * ch.K * ch.p * ch.l)


def end_line(run: dict[str, Any]) -> str:
    """Where the designed run ends, from its metrics in ``run`` (the specifications bound the loop, the
    start and the certificate; the end is what a designer also looks at)."""
    return (
        f"at the end of the designed run (t = {run['duration']:g} s): max f {run['max_region_violation']:.3g}, "
        f"{100 * run['fraction_inside']:.0f} % inside, closest pair {run['min_pair_distance']:.3g} m "
        f"({run['min_pair_distance_over_time']:.3g} m over the run), velocity error {run['max_velocity_error']:.3g} m/s"
    )
