"""``swarmshape design``: choose the gains (:mod:`swarmshape.design`), then run and verify the designed scenario.

Writes ``DIR/design.toml`` (the scenario with the chosen gains, ``[controller] rate``,
``[robots] max_force`` and a comment block of the specification), then ``design.md`` and
``design.json`` as one set: per specification the requested value, the certified value,
the measured value and the margin, and the chosen gains beside the scenario's.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from swarmshape import codegen
from swarmshape.sim import initial_state
from swarmshape.sim.certified import certify_or_say_why
from swarmshape.sim.diagnose import SwarmshapeWarning
from swarmshape.sim.neighbours import both_orders, pairs_within
from swarmshape.symbolic.escape import markdown_text
from swarmshape.symbolic.files import write_set

from .design import (
    PAIR_POTENTIALS,
    REGION_POTENTIALS,
    SETTLE_FACTOR,
    UNITS,
    Choice,
    Constants,
    DesignError,
    Infeasible,
    Spec,
    constants,
    not_positive,
    solve,
    with_bounds,
)
from .design_estimates import BOUNDS_SPREAD, offered_bounds
from .design_runs import SAMPLED, boundary_lambda, corrected, end_line, rank

#: A choice with the barrier pair potential is kept over a faster one with the paper's down to this fraction of its slowest rate.
PREFER_BARRIER = 0.75


def options(sc, spec: Spec) -> tuple[list[Constants], list[str]]:
    """The program's numbers for every offered option: the potentials, each without and with bounds
    (:func:`~swarmshape.design.offered_bounds`), and a line per option whose numbers cannot be had."""
    box = offered_bounds(sc)
    found, failed = [], []
    for region in REGION_POTENTIALS:
        for pair in PAIR_POTENTIALS:
            try:
                c = constants(sc, region, pair, spec)
            except DesignError as exc:
                failed.append(f"region {region}, pair {pair}: {str(exc).removeprefix('design: ')}")
                continue
            found.append(c)
            bounded = with_bounds(c, sc, box) if box else None
            if bounded is not None:
                found.append(bounded)
    return found, failed


def choose(
    cands: list[Constants], spec: Spec, failed: list[str] | None = None, own: str | None = None
) -> tuple[Choice, list[str]]:
    """The best feasible choice among ``cands``, and a line per choice that failed (Infeasible if none:
    the line of the option that needs the least relaxation, the others counted)."""
    tried, failed, refused = solved(cands, spec, failed)
    if not tried:
        raise refusal(failed, refused)
    return pick(tried, own), failed


def refusal(failed: list[str], refused: list[Infeasible]) -> Infeasible:
    """No option met the specification: the line of the one that needs the least relaxation, the others counted."""
    if not refused:
        return Infeasible("design: " + "; ".join(failed))
    best = min(refused, key=lambda e: e.sigma)
    others = f" ({len(refused) - 1} other options of potentials and bounds need more)" if len(refused) > 1 else ""
    return Infeasible(str(best) + others, best.sigma)


def solved(
    cands: list[Constants], spec: Spec, failed: list[str] | None = None
) -> tuple[list[Choice], list[str], list[Infeasible]]:
    """Each option's program solved once: the choices, a line per option that failed, and their refusals."""
    tried, failed, refused = [], list(failed or []), []
    for c in cands:
        try:
            tried.append(solve(c, spec))
        except Infeasible as exc:
            refused.append(exc)
            failed.append(f"{c.option}: {str(exc).removeprefix('design: ')}")
    return tried, failed, refused


def pick(tried: list[Choice], own: str | None = None) -> Choice:
    """The best of the solved choices ``tried`` (not empty)."""
    # the barrier first while its slowest rate is within PREFER_BARRIER of the best: it certifies a closest
    # pair and keeps soft-gained pairs apart, where the paper's Q lets them close (docs/theory.md,
    # "Pairs that close"; measured: 2.5e-6 m on paper-circle); then the region's own potential
    best = max(ch.slowest for ch in tried)
    near = [ch for ch in tried if ch.slowest >= best * PREFER_BARRIER]
    return max(near, key=lambda ch: (ch.constants.pair == "barrier", ch.constants.region == own, ch.slowest))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: \\ \" \n \uXXXX, nothing a name could break out of
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, np.ndarray):
        return _toml_value(v.tolist())
    if isinstance(v, dict):  # an inline table, e.g. robots.bounds = { M = [0.5, 1.5] }
        return "{ " + ", ".join(f"{_key(str(k))} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise DesignError(f"design: a scenario value of type {type(v).__name__} cannot be written as TOML")


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() and k.isascii() else json.dumps(k)


def toml_text(raw: dict[str, Any], comment: list[str]) -> str:
    """``raw`` as TOML, after a comment block (each line escaped as a JSON string's content, on one line)."""
    head = [f"# {json.dumps(line)[1:-1]}" for line in comment]
    top, tables = [], []
    for k, v in raw.items():
        if isinstance(v, dict):
            tables.append(f"\n[{_key(k)}]")
            tables += [f"{_key(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for entry in v:
                tables.append(f"\n[[{_key(k)}]]")
                tables += [f"{_key(kk)} = {_toml_value(vv)}" for kk, vv in entry.items()]
        else:
            top.append(f"{_key(k)} = {_toml_value(v)}")
    return "\n".join([*head, "", *top, *tables]) + "\n"


@dataclass(frozen=True, kw_only=True)
class Row:
    spec: str
    requested: float
    certified: float | None
    measured: float | None
    kind: str  # "max": the value must be at most the requested; "min": at least

    def holds(self, value: float | None) -> bool:
        if value is None or not math.isfinite(value):
            return False
        return value <= self.requested * (1 + 1e-6) if self.kind == "max" else value >= self.requested * (1 - 1e-6)

    @property
    def margin(self) -> float | None:
        m = self.measured
        if m is None or not m > 0:
            return None
        return self.requested / m if self.kind == "max" else m / self.requested

    @property
    def ok(self) -> bool:
        return self.holds(self.certified) and self.holds(self.measured)


@dataclass(frozen=True, kw_only=True)
class Outcome:
    """What ``design`` chose, certified and measured."""

    spec: Spec
    choice: Choice = field(repr=False)
    scenario: Any = field(repr=False)
    rows: tuple[Row, ...]
    gains: dict[str, tuple[object, object]]  # name: (scenario's, chosen)
    failed: tuple[str, ...] = ()
    run: dict[str, object] = field(default_factory=dict)
    verify_passed: bool | None = None
    files: tuple[Path, ...] = ()
    scenario_bounds: tuple[tuple[str, float, float], ...] = ()  # the scenario's own [robots] bounds

    @property
    def passed(self) -> bool:
        """Every row holds, no check failed, the run completed and stayed within its certificate."""
        return (
            all(r.ok for r in self.rows)
            and self.verify_passed is not False
            and self.run.get("status") == "ok"
            and not self.run.get("certificate_broken")
        )

    @property
    def bounds_said(self) -> str:
        """Where the chosen option's bounds come from, in words."""
        if not self.choice.constants.bounds:
            return "the adaptation law unprojected"
        if tuple(self.scenario_bounds) == tuple(self.choice.constants.bounds):
            return "the scenario's [robots] bounds"
        return (
            f"bounds assumed: the scenario's parameters × (1 ∓ {BOUNDS_SPREAD:g}), widened to hold θ̂(0); "
            "give [robots] bounds to state the robot's own"
        )


def start_force(sc) -> float:
    """max_i |u_i(0)| at the scenario's start, by its own robot function."""
    setup = sc.setup()
    ctrl, gains = setup.controller, setup.gains
    X, V, H, _ = initial_state(setup)
    backend = codegen.CasadiBackend(codegen.build(ctrl, gains))
    swarm = codegen.Swarm(np.asarray(setup.alphas, dtype=float), np.tile(ctrl.model.true_values, (len(X), 1)))
    pi, pj = both_orders(pairs_within(X, gains.r))
    u = backend.all_terms(0.0, X, V, H, pi, pj, swarm)["u"]
    return float(np.max(np.linalg.norm(u, axis=1)))


def _start_certificate(sc, result):
    """sim/certified.py's bounds from the run's V(0), each beside what the run's samples reached."""
    setup = sc.setup()
    ctrl, gains = setup.controller, setup.gains
    backend = codegen.CasadiBackend(codegen.build(ctrl, gains))
    swarm = codegen.Swarm(np.asarray(setup.alphas, dtype=float), np.tile(ctrl.model.true_values, (setup.count, 1)))
    return certify_or_say_why(
        controller=ctrl, gains=gains, backend=backend, swarm=swarm, times=result.times, X=result.X, V=result.V,
        H=result.H, lyapunov=result.lyapunov, min_distance=result.min_distance,
    )  # fmt: skip


def settle_time(times: np.ndarray, lyapunov: np.ndarray) -> float:
    """The first sample after which V(t) − V(T) stays below 5 % of V(0) − V(T)."""
    drop = lyapunov - lyapunov[-1]
    above = np.nonzero(drop > 0.05 * max(drop[0], 1e-300))[0]
    return float(times[min(above[-1] + 1, len(times) - 1)]) if len(above) else float(times[0])


def _bound(cert, quantity: str):
    if cert is None or not cert.applies:
        return None, None
    for b in cert.bounds:
        if b.quantity == quantity:
            return b.bound, b.observed
    return None, None


def _rows(spec: Spec, ch: Choice, designed, result, cert, rate) -> list[Row]:
    """Per specification asked: requested, certified (the program's, or sim/certified.py's on the run) and measured."""
    rows = [Row(spec="rate", requested=spec.rate, certified=ch.values["rate"], measured=rate / spec.margin, kind="max")]
    if spec.max_force is not None:
        rows.append(
            Row(
                spec="max_force",
                requested=spec.max_force,
                certified=ch.values["max_force"],
                measured=start_force(designed),
                kind="max",
            )
        )
    if spec.separation is not None:
        bound, _ = _bound(cert, "pair distance")
        rows.append(
            Row(
                spec="separation",
                requested=spec.separation,
                certified=bound,
                measured=float(np.min(result.min_distance)),
                kind="min",
            )
        )
    if spec.outside is not None:
        bound, observed = _bound(cert, "distance outside the region")
        rows.append(Row(spec="outside", requested=spec.outside, certified=bound, measured=observed, kind="max"))
    if spec.settle is not None:
        rows.append(
            Row(
                spec="settle",
                requested=spec.settle,
                certified=ch.values["settle"],
                # V(T) stands for the settled value only when the run outlasts the settle time
                measured=settle_time(result.times, result.lyapunov) if result.times[-1] > spec.settle else None,
                kind="max",
            )
        )
    return rows


def check(sc, spec: Spec, out: str | Path, *, verify: bool = True, checks: tuple[str, ...] | None = None) -> Outcome:
    """Design, write ``design.toml``, simulate and verify it, and write ``design.md`` / ``design.json``.

    The best choice without bounds and the best with them (when offered) are each run and corrected
    (:func:`corrected`); the one whose measured rate holds with the faster slowest rate is kept.
    """
    cands, failed = options(sc, spec)
    own = _potential_name(sc)
    tried, failed, refused = solved(cands, spec, failed)  # each option's program once
    if not tried:
        raise refusal(failed, refused)
    picks = [pick(tried, own)]  # the best, and the best of the other kind (with bounds or without)
    other = [ch for ch in tried if bool(ch.constants.bounds) != bool(picks[0].constants.bounds)]
    if other:
        picks.append(pick(other, own))
    runs = [corrected(sc, ch, spec) for ch in picks]
    top = max(r[0].choice.slowest for r in runs)

    t, rounds, why = max(runs, key=lambda r: rank(r[0], spec, top))
    for r in runs:
        if r[0] is not t:
            failed.append(
                f"{r[0].choice.constants.option}: slowest rate {r[0].choice.slowest:.4g} 1/s after {len(r[1])} run(s), "
                f"λ over the run {r[0].rate.rate:.4g} 1/s against {spec.margin * spec.rate:.4g} 1/s at the margin"
            )
    ch, designed, result, rate = t.choice, t.scenario, t.result, t.rate
    out = Path(out)
    comment = [
        f"Designed by swarmshape design from the scenario {sc.name}",
        "Specification: " + ", ".join(f"{k.replace('_', '-')} {v:g} {UNITS[k]}" for k, v in spec.asked().items()),
        f"lambda dt <= {spec.margin:g} at the rate; {ch.constants.option}",
        f"slowest rate {ch.slowest:.4g} 1/s, run {next(r['round'] for r in rounds if r.get('kept'))} of {len(rounds)} (docs/guide/design-spec.md)",
    ]
    raw = dict(designed.raw)
    robots = dict(raw.get("robots", {}))
    start = robots.get("initial")
    if isinstance(start, str) and start not in ("inside", "outside") and designed.base_dir is not None:
        robots["initial"] = str((Path(designed.base_dir) / start).resolve())  # read from DIR, the file stays where it is
        raw["robots"] = robots
    toml = toml_text(raw, comment)
    m = result.metrics()
    # the continuous loop's certificate from the designed start (a sampled run's own does not apply: (29) is
    # not claimed with u held between samples), the run's V(0) as the simulator computed it
    cert = result.certified if result.certified is not None and result.certified.applies else _start_certificate(designed, result)
    rows = _rows(spec, ch, designed, result, cert, rate.rate)
    passed, verdicts, undecided = None, {}, {}
    unmet = rate_unmet(rows, m["status"])
    if verify and not unmet:  # a rate the run measures as not met is refused (:func:`rate_refusal`): verify would not change it
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SwarmshapeWarning)
            report = designed.verify(**({"only": list(checks)} if checks else {}))
        passed = bool(report.passed)
        verdicts = {c.name: str(c.status.value) for c in report.checks}
        undecided = {c.name: (c.reason or c.detail)[:300] for c in report.checks if c.status.value == "inconclusive"}
    g0, g1 = sc.gains, designed.gains
    gains = {k: (_plain(getattr(g0, k)), _plain(getattr(g1, k))) for k in ("Ks", "kp", "kij", "gamma", "alpha", "L", "r", "rN")}
    gains["region potential"] = (_potential_name(sc), ch.constants.region)
    gains["pair potential"] = (str(sc.pair_potential), ch.constants.pair)
    run = {
        "control": "sampled" if SAMPLED else "continuous (the sampled simulator is not in this build)",
        "status": str(m["status"]), "duration": m["duration"], "fraction_inside": m["fraction_inside"],
        "max_region_violation": m["max_region_violation"], "min_pair_distance": m["min_pair_distance"],
        "min_pair_distance_over_time": m["min_pair_distance_over_time"], "max_velocity_error": m["max_velocity_error"],
        "largest_requested_force": float(result.sampled.u_requested.max()) if result.sampled is not None else None,
        "saturated_share": m.get("saturated_share"),
        "lambda": rate.rate, "lambda_boundary": boundary_lambda(designed), "rounds": rounds, "rounds_stopped": why,
        "verify": verdicts, "verify_inconclusive": undecided, "verify_not_run": "not run (the rate is not met as measured)" if verify and unmet else "not run",
        "warnings": m.get("warnings", []), "certificate": cert.as_dict() if cert is not None else None,
        "certificate_of": "the continuous loop (29) from the designed start and its V(0): the bounds the separation and outside rows read; the sampled run's own certificate does not apply",
        "certificate_broken": [
            f"{b.quantity} reached {b.observed:.4g} against its bound {b.bound:.4g}" for b in (cert.bounds if cert is not None and cert.applies else ()) if b.broken
        ],
    }  # fmt: skip
    outcome = Outcome(
        spec=spec,
        choice=ch,
        scenario=designed,
        rows=tuple(rows),
        gains=gains,
        failed=tuple(failed),
        run=run,
        verify_passed=passed,
        scenario_bounds=tuple(sc.bounds),
    )
    files = write_set(
        out,
        {
            "design.toml": toml,
            "design.md": markdown(outcome, sc.name),
            "design.json": json.dumps(as_dict(outcome, sc.name), indent=2) + "\n",
        },
        owned=("rate-*",),  # a refusal's designs at higher rates (:func:`rate_refusal`) belong to the set before
    )
    return Outcome(**{**outcome.__dict__, "files": tuple(files)})


def _short(v) -> str:
    """A gain for design.md: floats to 5 significant digits (design.toml and design.json keep them whole)."""
    if isinstance(v, float):
        return f"{v:.5g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return str(v)


def rate_unmet(rows, status) -> bool:
    """Whether the run measures the asked rate as not met: beyond its row's requested value, or a run not ``ok``."""
    row = next((r for r in rows if r.spec == "rate"), None)
    return row is not None and not (row.holds(row.measured) and status == "ok")


def saturation_line(o: Outcome) -> str | None:
    """What the run's force did beyond the start's bound, when it was clipped (None otherwise)."""
    share, largest = o.run.get("saturated_share"), o.run.get("largest_requested_force")
    if not share or o.spec.max_force is None or largest is None:
        return None
    return (
        f"along the run u asked up to {largest:.4g} N against max-force {o.spec.max_force:g} N, clipped in {100 * share:.3g} % "
        "of robot-time (the specification bounds the start's force; verify's force_limit warns on any clipping)"
    )


def _cell(v) -> str:
    """A gain's table cell: our own numbers as they are, anything else (a potential's name, the user's) escaped."""
    return _short(v) if _numeric(v) else markdown_text(_short(v))


def _numeric(v) -> bool:
    if isinstance(v, (list, tuple)):
        return all(_numeric(x) for x in v)
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _listed(v) -> str:
    """A program constant as JSON: numbers as they are, anything holding a string (a potential's name,
    the user's parameter names) escaped."""
    return json.dumps(v) if _numeric(v) else markdown_text(json.dumps(v))


def _plain(v):
    return [float(x) for x in v] if isinstance(v, (tuple, list)) else float(v)


def _potential_name(sc) -> str:
    names = {str(o.potential) for o in sc.region.objectives}
    return names.pop() if len(names) == 1 else ", ".join(sorted(names))


def _num(v) -> str:
    return "—" if v is None else f"{v:.4g}"


def as_dict(o: Outcome, name: str) -> dict[str, object]:
    c = o.choice.constants
    return {
        "scenario": name,
        "passed": o.passed,
        "specification": o.spec.asked() | {"margin": o.spec.margin},
        "rows": [
            {"spec": r.spec, "unit": UNITS[r.spec], "requested": r.requested, "certified": r.certified, "measured": r.measured,
             "margin": r.margin, "holds": r.ok}
            for r in o.rows
        ],
        "slowest_rate": o.choice.slowest,
        "multipliers": {"alpha": o.choice.a, "gamma": o.choice.b, "Ks": o.choice.K, "kp": o.choice.p, "L": o.choice.l},
        "adaptation_rate": o.choice.adaptation,
        "gains": {k: {"scenario": v[0], "designed": v[1]} for k, v in o.gains.items()},
        "constants": c.listed(),
        "not_chosen": list(o.failed),
        "run": o.run,
        "verify_passed": o.verify_passed,
    }  # fmt: skip


def markdown(o: Outcome, name: str) -> str:
    c = o.choice.constants
    lines = [
        f"# Design of {markdown_text(name)}",
        "",
        f"{'Every specification holds' if o.passed else 'Not every specification holds'}, as certified and as measured "
        f"({o.run['control']} control, {o.run['duration']} s; verify: "
        f"{'passed' if o.verify_passed else o.run.get('verify_not_run', 'not run') if o.verify_passed is None else 'failed'}"
        f"{''.join(f'; {markdown_text(k)} inconclusive: {markdown_text(v)}' for k, v in o.run.get('verify_inconclusive', {}).items())}).",
        "",
        "| specification | requested | certified | measured | margin | holds |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in o.rows:
        word = "at most" if r.kind == "max" else "at least"
        lines.append(
            f"| {r.spec.replace('_', '-')} ({UNITS[r.spec]}) | {word} {r.requested:g} | {_num(r.certified)} | {_num(r.measured)} | "
            f"{_num(r.margin)} | {'yes' if r.ok else 'no'} |"
        )
    for said in (end_line(o.run), saturation_line(o)):  # the command's lines, as sentences
        if said is not None:
            lines += ["", said[0].upper() + said[1:] + "."]
    lines += ["", "| gain | scenario | designed |", "| --- | --- | --- |"]
    lines += [f"| {k} | {_cell(v[0])} | {_cell(v[1])} |" for k, v in o.gains.items()]
    lines += ["", f"Chosen: {markdown_text(c.option)} ({markdown_text(o.bounds_said)})."]
    rounds = o.run.get("rounds") or []
    if rounds:
        lines += [
            "",
            "Runs of the designed scenario (λ over the run against the program's; ρ, the correction charged, "
            "grows by what a run measured beyond the program):",
            "",
            "| run | ρ | program's λ (1/s) | λ over the run (1/s) | M̂/M over the run | slowest rate (1/s) | status | kept |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        lines += [
            f"| {r['round']} | {r['correction']:.4g} | {r['lambda_program']:.4g} | {r['lambda_run']:.4g} | {r['factor_run']:.3g} | "
            f"{r['slowest']:.4g} | {markdown_text(str(r['status']))} | {'yes' if r.get('kept') else ''} |"
            for r in rounds
        ]
        if o.run.get("rounds_stopped"):
            lines += ["", f"The runs stopped: {markdown_text(str(o.run['rounds_stopped']))}"]
    if o.run.get("verify"):
        lines += ["", "verify: " + ", ".join(f"{markdown_text(k)} {v}" for k, v in o.run["verify"].items())]
    lines += ["", f"Slowest rate {o.choice.slowest:.4g} 1/s (docs/guide/design-spec.md); the constants the program used:", ""]
    lines += [f"- {k}: {_listed(v)}" for k, v in c.listed().items()]
    said = [w.get("message", str(w)) if isinstance(w, dict) else str(w) for w in o.run.get("warnings") or []]
    if said:
        lines += ["", "The run's warnings:", ""] + [f"- {markdown_text(w)}" for w in said]
    if o.failed:
        lines += ["", "Options not chosen:", ""] + [f"- {markdown_text(f)}" for f in o.failed]
    lines += [
        "",
        f"The rate row's measured value is λ / margin, λ over the designed run's saved states (codegen.rate.run_rate, as verify's control_rate); settle is measured on V(t) (SETTLE_FACTOR {SETTLE_FACTOR:g}), and not at all when the run is shorter than it.",
        "The max-force row is the start's force, max_i ‖u_i(0)‖ (what the program bounds); "
        + (
            f"along the run u asked for up to {o.run['largest_requested_force']:.4g} N, saturated {100 * o.run['saturated_share']:.3g} % of the robot-time."
            if o.run.get("largest_requested_force") is not None
            else "the run's later forces are not bounded by the program."
        ),
    ]
    return "\n".join(lines) + "\n"


def spec_for(sc, rate, max_force, separation, outside, settle, *, flags: bool = False) -> Spec:
    """The specification for ``sc``, checked (DesignError naming the field, or the option with ``flags``)."""
    name = (lambda k: f"--{k}") if flags else (lambda k: k)
    rate = sc.loop.rate if rate is None else rate
    if rate is None:
        raise DesignError(f"design: {name('rate')}: required (Hz; or [controller] rate in the scenario), got none")
    given = {"rate": rate, "max-force": max_force, "separation": separation, "outside": outside, "settle": settle}
    for k, v in given.items():
        if v is not None and (said := not_positive(v)) is not None:
            raise DesignError(f"design: {name(k)}: expected a finite positive number, got {said}")
    spec = Spec(rate=rate, max_force=max_force, separation=separation, outside=outside, settle=settle)
    if spec.separation is not None and not spec.separation < sc.gains.r:
        raise DesignError(
            f"design: {name('separation')}: expected a distance below controller.r = {sc.gains.r:g} m (pairs farther "
            f"apart than r do not interact), got {spec.separation:g}"
        )
    return spec


def design_scenario(sc, rate, max_force, separation, outside, settle, out, verify: bool = True, checks=None) -> Outcome:
    """:meth:`Scenario.design <swarmshape.scenario.Scenario.design>`: the specification checked, designed and checked."""
    spec = spec_for(sc, rate, max_force, separation, outside, settle)
    return check(sc, spec, out, verify=verify, checks=tuple(checks) if checks else None)


#: When the runs measure the asked rate as not met, the design is made again at twice the rate, at most this many times.
RATE_DOUBLINGS = 3


def rate_refusal(sc, spec: Spec, outcome: Outcome, out: str | Path) -> str | None:
    """One line when the design's runs measure the asked rate as not met (λ over the run beyond margin · rate,
    or a run that diverged), with the lowest of rate · 2, 4, 8 whose design holds, measured; None otherwise.

    The program bounds λ at the boundary, at contact and at the start only; a slow loop lets robots lag
    the region and press together where the region and the barrier are stiffer, so the refusal is measured.
    Each rate is designed again without verify, its files written under ``out/rate-<Hz>``.
    """
    if not rate_unmet(outcome.rows, outcome.run.get("status")):
        return None
    rounds = outcome.run.get("rounds", [])
    diverged = sum(r["status"] != "ok" for r in rounds)
    how = f"λ over the kept run {outcome.run['lambda']:.4g} 1/s against {spec.margin * spec.rate:.4g} 1/s at the margin"
    if diverged:
        how = f"{diverged} of {len(rounds)} sampled run(s) of the designed gains diverged, {how}"
    tried = []
    for k in range(1, RATE_DOUBLINGS + 1):
        rate = spec.rate * 2**k
        try:
            o = check(sc, replace(spec, rate=rate), Path(out) / f"rate-{rate:g}", verify=False)
        except Infeasible:
            tried.append(f"{rate:g} Hz has no gains")
            continue
        if o.passed:
            tried.append(f"{rate:g} Hz holds ({o.choice.constants.option})")
            break
        failing = [r.spec.replace("_", "-") for r in o.rows if not r.ok]
        if o.run.get("status") != "ok":
            failing.append(f"the run {o.run.get('status')}")
        failing = failing or ["the run left its certificate"]
        tried.append(f"{rate:g} Hz does not hold either ({', '.join(failing)})")
    return (
        f"design: rate {spec.rate:g} Hz cannot be met, measured: {how} (the program bounds λ at the boundary, "
        f"at contact and at the start only); designed again: {', '.join(tried)}"
    )
