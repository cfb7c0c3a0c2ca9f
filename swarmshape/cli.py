"""The ``swarmshape`` command: one thin subcommand per use.

Exit status: 0 on success, 2 on bad input (one line on stderr, no traceback); ``simulate``
and ``verify`` add their own (3: a run diverged or failed; 1: a check failed, 4: no check
failed but one raised).  An interrupt is 128 plus its signal's number, 130 for SIGINT and
143 for SIGTERM (what ``timeout``, systemd and batch schedulers send), and SIGTERM is handled
as SIGINT everywhere: a run stops with what it saved and its files are written as a set,
``verify`` stops its check (whose child process dies with it) and writes no report, a
campaign keeps its journal and writes its summary (:mod:`swarmshape.symbolic.files`).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import warnings
from collections.abc import Iterator, Sequence
from importlib import metadata
from pathlib import Path
from typing import NoReturn

from swarmshape.sim.diagnose import SwarmshapeWarning
from swarmshape.sim.state import Status
from swarmshape.symbolic import SwarmshapeError
from swarmshape.symbolic.interrupts import exit_status, raise_interrupted

from .api import DEFAULT_BUDGET
from .scenario import (
    SHORTHANDS,
    Scenario,
    ScenarioError,
    distinct_assignments,
    load_scenario,
    one_value,
    parse_assignment,
    suggest,
)
from .show import shapes_command, show_command


class UsageError(SwarmshapeError, ValueError):
    """The command line itself was malformed."""


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        # no abbreviations: "--max-forc 20" is a typo, not --max-force (every subcommand's parser is one of these)
        super().__init__(*args, **{"allow_abbrev": False, **kwargs})

    def error(self, message: str) -> NoReturn:
        # a subcommand's errors name it ("verify: ..."), after the "swarmshape: error: " they are printed with
        raise UsageError(message if self.prog == "swarmshape" else f"{self.prog.removeprefix('swarmshape ')}: {message}")


def _codegen(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario, args.set)
    written = sc.codegen(Path(args.out), args.neighbours, prefix=args.prefix, rate_run=args.rate_run)
    print(f"wrote {len(written)} files to {args.out}: " + ", ".join(p.name for p in written))
    print(f"build and run the example with: make -C {args.out}")
    return 0


def _design(args: argparse.Namespace) -> int:
    from .design import UNITS, Infeasible
    from .design_check import check, rate_refusal, saturation_line, spec_for
    from .design_runs import end_line

    sc = _scenario(args)
    spec = spec_for(sc, args.rate, args.max_force, args.separation, args.outside, args.settle, flags=True)
    out = Path(args.out) if args.out else default_out(sc.name, "-design")

    try:
        outcome = check(sc, spec, out)
    except Infeasible as exc:  # no gains meet it, or the solver failed: said in one line
        print(f"swarmshape: {exc}", file=sys.stderr)
        return 1
    if not outcome.passed and (line := rate_refusal(sc, spec, outcome, out)):
        print(f"swarmshape: {line}; {out / 'design.md'} lists the runs", file=sys.stderr)
        return 1
    print(f"chose {outcome.choice.constants.option} ({outcome.bounds_said}); {len(outcome.run['rounds'])} run(s) of the design")
    for r in outcome.rows:
        what = {"rate": " (the loop rate λ/0.8 needs, Hz)", "max_force": " (at the start, N)"}.get(r.spec, f" ({UNITS[r.spec]})")
        print(
            f"{r.spec.replace('_', '-')}{what}: requested {r.requested:g}, certified "
            f"{'n/a' if r.certified is None else format(r.certified, '.4g')}, measured "
            f"{'n/a' if r.measured is None else format(r.measured, '.4g')}: {'holds' if r.ok else 'does not hold'}"
        )
    print(end_line(outcome.run))
    if along := saturation_line(outcome):
        print(along)
    if outcome.run.get("certificate_broken"):
        print(
            "the run left the continuous loop's certificate from its start: "
            + "; ".join(outcome.run["certificate_broken"])
            + " (u saturated or held between samples: (29) is not claimed there)"
        )
    if outcome.verify_passed is False:
        bad = [k for k, v in outcome.run.get("verify", {}).items() if v == "failed"]
        print(f"verify: failed on the designed scenario: {', '.join(bad)} (swarmshape verify {out / 'design.toml'} says why)")
    for name, why in outcome.run.get("verify_inconclusive", {}).items():  # neither passed nor failed: said, not hidden
        print(
            f"verify: {name} inconclusive on the designed scenario: {why} (swarmshape verify {out / 'design.toml'} --budget SECONDS gives it longer)"
        )
    print(f"wrote {', '.join(p.name for p in outcome.files)} to {out}")
    return 0 if outcome.passed else 1


def _assigned(assignment: str) -> tuple[str, object, str] | None:
    """``--set KEY=VALUE`` as (KEY, VALUE, ``--set KEY=VALUE``); None for a malformed one,
    which load_scenario refuses in its own words."""
    try:
        return (*parse_assignment(assignment), f"--set {assignment}")
    except ScenarioError:
        return None


def _overrides(args: argparse.Namespace) -> list[str]:
    """``--set`` plus the command's shorthands (--robots, --duration, --seed, --initial) as overrides;
    a shorthand and a --set of the same key with different values are refused (:func:`one_value`)."""
    out = list(args.set)
    assigned = [a for a in map(_assigned, args.set) if a is not None]
    distinct_assignments(assigned)
    value_of = {"duration": float, "initial": lambda v: str(Path(v).resolve())}
    for option, key in SHORTHANDS.items():
        if (given := getattr(args, option, None)) is None:
            continue
        value = value_of.get(option, lambda v: v)(given)
        # argparse has made "--duration 1" the float 1.0: echoed in errors as typed, "1", not "1.0"
        written = repr(value).removesuffix(".0") if isinstance(value, float) else repr(value)
        one_value(assigned, key, value, f"--{option} " + written.strip("'"))
        out.append(f"{key}={written}")
    return out


def _scenario(args: argparse.Namespace) -> Scenario:
    """The scenario with ``--set`` and the command's shorthands (--robots, --duration, --seed, --initial),
    validated once with all of them: ``--duration 40 --set simulation.min_step=30`` is a valid pair."""
    return load_scenario(args.scenario, _overrides(args))


def default_out(name: str, suffix: str = "") -> Path:
    """The default output folder ``out/<name><suffix>``, refused unless it resolves inside ``out/``.

    A scenario's name is a label (no ``/``, not ``..``), so only a symbolic link already at
    ``out/<name>`` could lead elsewhere; the check does not trust the name to be one.

    Raises
    ------
    UsageError
        Naming the folder and where it resolves to.
    """
    base, out = Path("out"), Path("out") / f"{name}{suffix}"
    where = out.resolve()
    if where == base.resolve() or not where.is_relative_to(base.resolve()):
        raise UsageError(
            f"--out: expected the default folder {str(out)!r} inside out/, got one that resolves to {str(where)!r}; "
            "give --out DIR"
        )
    return out


def _simulate(args: argparse.Namespace) -> int:
    from swarmshape.sim.output import prepare_directory

    sc = _scenario(args)
    out = Path(args.out) if args.out else default_out(sc.name)
    prepare_directory(out)  # refuse a bad DIR before minutes of work
    _warn_over_capacity(sc)
    _warn_rosenbrock_outside(sc)
    bar = _progress(sc.duration, f"{sc.name} ({sc.count} robots)")
    try:
        with warnings.catch_warnings():  # the summary prints the run's warnings, each on its line
            warnings.simplefilter("ignore", SwarmshapeWarning)
            result = sc.simulate(progress=bar.update if bar else None)
    finally:
        if bar:
            bar.close()

    def interrupted(signum: int) -> int:
        said = "" if signum == signal.SIGINT else f" ({signal.Signals(signum).name})"
        print(
            f"swarmshape: interrupted{said}; {result.name}'s outputs ({result.status}) were all written to {out}", file=sys.stderr
        )
        return exit_status(signum)

    try:
        written = result.save(out, animate=args.animate)
    except KeyboardInterrupt as exc:  # held back until the run's files are all written (sim.output)
        _summary(sc, result)  # the run is whole: its summary and warnings, then the interrupt
        return interrupted(getattr(exc, "signum", signal.SIGINT))
    _summary(sc, result)
    if result.interrupted_at_end:  # after the last step: held back by sim.simulate, the run kept
        return interrupted(result.interrupt_signal or signal.SIGINT)
    print(f"wrote {', '.join(p.name for p in written)} to {out}")
    if result.status == Status.INTERRUPTED:
        return exit_status(result.interrupt_signal or signal.SIGINT)
    return 0 if result.status == Status.OK else 3


def _warn_over_capacity(sc: Scenario) -> None:
    """Say before the run, not only after it, that the region cannot hold the swarm at spacing r
    (3,000 robots in a region for about 53 run for minutes before the end says so)."""
    from swarmshape.sim.diagnose import over_capacity

    setup = sc.setup()
    said = over_capacity(setup.controller, setup.gains.r, setup.count, 0.0)
    if said is not None:
        print(f"swarmshape: warning: at t = 0, {said.message}", file=sys.stderr)


def _warn_rosenbrock_outside(sc: Scenario) -> None:
    """Say before the run that ``rosenbrock`` will crawl through an outside start (25 robots:
    170 s for 1.4e-4 s of a run DOPRI5 finishes in 0.5 s, and no progress bar off a terminal)."""
    setup = sc.setup()
    if setup.settings.method != "rosenbrock":
        return
    from swarmshape.sim import initial_state
    from swarmshape.sim.diagnose import distance_outside

    fmax, _ = distance_outside(setup.controller, 0.0, initial_state(setup)[0])
    if (out := int((fmax > 0).sum())) > 0:
        print(
            f'swarmshape: warning: simulation.method = "rosenbrock" with {out} of {setup.count} robots starting '
            "outside the region: its steps crawl through the start's first milliseconds (explosive, not stiff; "
            'README, Benchmarks), which method = "auto" passes',
            file=sys.stderr,
        )


def _summary(sc: Scenario, result) -> None:
    """The run's one-line summary and a line per warning (``simulate``'s output)."""
    m = result.metrics()

    def num(key: str, spec: str = ".3g", unit: str = "") -> str:
        return "n/a" if m[key] is None else format(m[key], spec) + unit  # "n/a", not "n/a m"

    # A run that stopped reports its metrics at the last saved sample, not at the stop (its reason has that time).
    when = (
        f"t = {num('t_end', 'g')} s" if result.status == Status.OK else f"at the last saved sample, t = {num('duration', 'g')} s"
    )
    # "interrupted (SIGINT) at t = 2 s" is said once, not as "interrupted (interrupted ...)"
    said = m["reason"] if m["reason"].startswith(m["status"]) else f"{m['status']} ({m['reason']})"
    print(
        f"{sc.name}: {said}; {m['robots']} robot{'s' if m['robots'] != 1 else ''}, {when}; "
        f"inside {num('fraction_inside', '.0%')}, max violation {num('max_region_violation')}, "
        f"min distance {num('min_pair_distance', unit=' m')}, velocity error {num('max_velocity_error', unit=' m/s')}; "
        f"V {num('lyapunov_initial', '.4g')} -> {num('lyapunov_final', '.4g')}; "
        + (f"{m['rhs_evaluations']} control samples (" if "sampled" in m else f"{m['rhs_evaluations']} RHS evaluations (")
        + f"{'auto: ' if sc.settings.method == 'auto' and 'sampled' not in m else ''}{_method_said(m)}, "
        f"neighbour list {num('neighbour_list_radius', 'g', ' m')}), integration {num('integration_wall_s', '.3g', ' s')}"
    )
    for w in result.warnings:
        print(f"warning: {w.message}")


def _method_said(m: dict) -> str:
    """The integrator of a run for its summary line: "dopri5", "dopri5+rkc, 2 hand-overs at t = 0.1, 1 s"."""
    if "sampled" in m:  # sim.sampled: the controller evaluations are the samples
        return f"sampled control at {m['sampled']['rate']:g} Hz, plant {m['method']}"
    times = m.get("method_switch_times") or []
    if not times:
        return str(m["method"])
    at = ", ".join(format(t, ".3g") for t in times[:5]) + (", ..." if len(times) > 5 else "")
    return f"{m['method']}, {len(times)} hand-over{'s' if len(times) != 1 else ''} at t = {at} s"


class ProgressBar:
    """A tqdm bar over simulated time (``unit="s"``) or over counted items (``unit="checks"``)."""

    def __init__(self, total: float, label: str, unit: str = "s") -> None:
        from tqdm import tqdm

        amount = "{n:.2f}/{total:.2f} s" if unit == "s" else f"{{n:.0f}}/{{total:.0f}} {unit}"
        self._bar = tqdm(
            total=total, desc=label, unit=unit, bar_format=f"{{l_bar}}{{bar}}| {amount} [{{elapsed}}<{{remaining}}{{postfix}}]"
        )
        self._last = 0.0

    def update(self, t: float) -> None:
        self._bar.update(t - self._last)
        self._last = t

    def write(self, text: str) -> None:
        """Print ``text`` on a line of its own above the bar."""
        self._bar.write(text, file=sys.stderr)

    def set_label(self, text: str) -> None:
        """Show ``text`` after the bar (what is being done now)."""
        self._bar.set_postfix_str(text)

    def close(self) -> None:
        self._bar.close()


def _progress(total: float, label: str) -> ProgressBar | None:
    return ProgressBar(total, label) if sys.stderr.isatty() else None


#: Exit status of ``verify`` when no check failed but one raised (its line says ``error``): ``Report.exit_status``'s,
#: verify.EXIT_CHECK_ERROR, repeated so that the command starts without importing the verifier.
EXIT_CHECK_ERROR = 4


def _check_selection(args: argparse.Namespace, names: list[str]) -> None:
    for flag, given in (("--only", args.only), ("--skip", args.skip)):
        for name in given or ():
            if name not in names:
                raise UsageError(
                    f"verify: {flag}: unknown check {name!r}{suggest(name, names)}; expected one of: {', '.join(names)}"
                )
    left = [n for n in names if (not args.only or n in args.only) and n not in (args.skip or ())]
    if not left:
        raise UsageError(
            f"verify: --skip: expected to leave at least one check, got --only {' '.join(args.only or ['(all)'])} "
            f"and --skip {' '.join(args.skip)}"
        )
    if args.budget < 0:
        raise UsageError(f"verify: --budget: expected seconds >= 0 (0: no budget), got {args.budget:g}")


def _verify(args: argparse.Namespace) -> int:
    from swarmshape import verify
    from swarmshape.scenario import read_positions_csv
    from swarmshape.sim.output import prepare_directory

    sc = _scenario(args)
    out = Path(args.out) if args.out else default_out(sc.name, "-verify")
    config = read_positions_csv(Path(args.configuration), sc.dimension, None, "--configuration") if args.configuration else None
    if args.states < 1:
        raise UsageError(f"verify: --states: expected an integer >= 1, got {args.states}")
    _check_selection(args, verify.check_names())
    prepare_directory(out)  # only once every input is known good: nothing written otherwise
    count = len(verify.select_checks(args.only, args.skip))
    bar = ProgressBar(count, f"verify {sc.name}", unit="checks") if sys.stderr.isatty() else None
    finished = [0]

    def done(check) -> None:
        finished[0] += 1
        if bar:
            bar.update(finished[0])
            bar.write(f"  {check.name}: {check.status} ({check.seconds:.1f} s)")

    try:
        with warnings.catch_warnings():  # the table says each check's status, warnings among them
            warnings.simplefilter("ignore", SwarmshapeWarning)
            report = sc.verify(
            states=args.states, configuration=config, symbolic_robots=tuple(args.symbolic_robots), only=args.only,
                skip=args.skip, budget=args.budget or None, progress=bar.set_label if bar else None, done=done,
            )  # fmt: skip
    finally:
        if bar:
            bar.close()
    report.save(out)
    print(report.markdown(terminal=True))
    if report.note:
        print(f"note: {report.note}")
    print(f"{sc.name}: {report.headline}; wrote report.json, report.md, report.html to {out}")
    return report.exit_status


def _campaign(args: argparse.Namespace) -> int:
    from swarmshape import campaign as cp

    overrides = _overrides(args)
    if args.workers is not None and (args.workers < 1 or args.scheduler):
        raise UsageError(f"campaign: --workers: expected an integer >= 1 and no --scheduler, got {args.workers}")
    if args.scheduler:
        cp.check_scheduler(args.scheduler)
    c = cp.load_campaign(args.scenario, overrides, args.runs, args.vary, args.verify, args.states)
    name = c.name
    out = Path(args.out) if args.out else default_out(name, "-campaign")
    done = cp.prepare(c, out, args.resume)
    w = args.workers or os.cpu_count() or 1
    where = args.scheduler or f"a local Dask cluster of {w} worker{'s' if w > 1 else ''}"
    print(f"{name}: {len(c.runs)} runs ({len(done)} already done), on {where}; rows go to {out / cp.JOURNAL}", flush=True)
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=len(c.runs), initial=len(done), desc=f"campaign {name}", unit="run")
    bad = [0]

    def row_done(row: dict) -> None:
        bad[0] += row.get("status") != Status.OK
        if bar:
            bar.update(1)
            bar.set_postfix_str(f"not ok {bad[0]}")

    rows, facts, interrupted = list(done), {"scenario": c.spec, "varied": c.varied, "verify": c.check}, None
    try:
        rows, facts = cp.execute(c, out, done, scheduler=args.scheduler, workers=args.workers, on_row=row_done)
    except KeyboardInterrupt as exc:
        interrupted = exc
        rows = cp.read_journal(out)
    finally:
        if bar:
            bar.close()
    facts["interrupted"] = interrupted is not None
    written = cp.write_outputs(rows, out, c.varied, len(c.runs), facts)
    ok = sum(r.get("status") == Status.OK for r in rows)
    rate = facts.get("runs_per_minute")
    speed = f", {rate:.1f} runs/min" if rate else ""
    print(
        f"{name}: {len(rows)} of {len(c.runs)} runs done, {ok} ok, {len(rows) - ok} not ok{speed}; wrote {', '.join(p.name for p in written)} to {out}"
    )
    if interrupted is not None:
        said = "" if exit_status(interrupted) == exit_status(signal.SIGINT) else f" ({interrupted})"
        print(f"swarmshape: interrupted{said}; {len(c.runs) - len(rows)} runs left, continue with --resume", file=sys.stderr)
        return exit_status(interrupted)
    return 0


class _Version(argparse.Action):
    """``--version``: the installed version, looked up only when asked (not on every start)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, help="print the installed version and exit")

    def __call__(self, parser: argparse.ArgumentParser, namespace, values, option_string=None) -> NoReturn:
        try:
            version = metadata.version("swarmshape")
        except metadata.PackageNotFoundError:  # run from a source tree that was never installed
            version = "unknown"
        print(f"swarmshape {version}")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="swarmshape", description="Region-based shape control for robot swarms (Cheah, Hou & Slotine 2009).")
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("shapes", help="list built-in shapes, robot models and scenarios")
    p.set_defaults(run=shapes_command)
    p = sub.add_parser("show", help="print a scenario's objectives and every derived controller term")
    p.add_argument("scenario", help="built-in scenario name or path to a .toml file")
    p.add_argument("--latex", action="store_true", help="print the terms as LaTeX")
    p.add_argument("--summary", action="store_true", help="the design only, without the derived terms")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.set_defaults(run=show_command)
    p = sub.add_parser("codegen", help="write a C99 controller for one robot, with an example and a Makefile")
    p.add_argument("scenario", help="built-in scenario name or path to a .toml file")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created or updated)")
    p.add_argument(
        "--neighbours", type=int, default=None, metavar="K",
        help="neighbour slots per call (default: controller.neighbours, else the design's packing: 18 in 2D, 54 in 3D at rN = 2r)",
    )  # fmt: skip
    p.add_argument(
        "--rate-run", type=float, default=None, metavar="T",
        help="simulate T s of the design (continuous) and state the control rate from lambda over that run",
    )  # fmt: skip
    p.add_argument(
        "--prefix", default="swarmshape", metavar="NAME",
        help="names the files, functions NAME_control... and macros NAME_DIM... (default swarmshape: macros SS_*)",
    )  # fmt: skip
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.set_defaults(run=_codegen)
    p = sub.add_parser("simulate", help="simulate a scenario and write results, figures and (optionally) an animation")
    p.add_argument("scenario", help="built-in scenario name or path to a .toml file")
    p.add_argument("--robots", type=int, metavar="N", help="number of robots (robots.count)")
    p.add_argument("--duration", type=float, metavar="T", help="simulated time in s (simulation.duration)")
    p.add_argument("--seed", type=int, metavar="S", help="seed of the initial positions (robots.seed)")
    p.add_argument("--initial", metavar="FILE.csv", help="initial positions, one row x1,..,xn per robot")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--out", metavar="DIR", help="output directory (default out/<scenario name>)")
    p.add_argument("--animate", action="store_true", help="also write animation.gif")
    p.set_defaults(run=_simulate)
    p = sub.add_parser("verify", help="check the paper's stability argument on a design and write a report")
    p.add_argument("scenario", help="built-in scenario name or path to a .toml file")
    p.add_argument("--out", metavar="DIR", help="output directory (default out/<scenario name>-verify)")
    p.add_argument("--states", type=int, default=200, metavar="K", help="random states for the numeric identities (default 200)")
    p.add_argument("--robots", type=int, metavar="N", help="number of robots (robots.count)")
    p.add_argument("--configuration", metavar="FILE.csv", help="a configuration for cancellation_certificate")
    p.add_argument(
        "--symbolic-robots",
        type=int,
        nargs="+",
        default=[2, 3],
        choices=[2, 3],
        metavar="N",
        help="swarm sizes for symbolic_vdot_identity (default 2 3)",
    )
    p.add_argument("--only", nargs="+", metavar="CHECK", help="run only these checks (names as in the report)")
    p.add_argument("--skip", nargs="+", metavar="CHECK", help="leave these checks out")
    p.add_argument(
        "--budget",
        type=float,
        default=DEFAULT_BUDGET,
        metavar="SECONDS",
        help=f"time per check, after which it is stopped and inconclusive (default {DEFAULT_BUDGET:g}; 0: no budget)",
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.set_defaults(run=_verify)
    p = sub.add_parser("design", help="choose the gains for a loop rate, a force limit and spacing; run and verify them")
    p.add_argument("scenario", help="built-in scenario name or path to a .toml file")
    p.add_argument("--rate", type=float, metavar="HZ", help="the robot's loop rate (default [controller] rate)")
    p.add_argument("--max-force", type=float, metavar="N", help="largest |u| at the start")
    p.add_argument("--separation", type=float, metavar="M", help="certified closest pair, at least")
    p.add_argument("--outside", type=float, metavar="M", help="certified distance outside the region, at most")
    p.add_argument("--settle", type=float, metavar="S", help="time to settle to 5 %%, at most")
    p.add_argument("--robots", type=int, metavar="N", help="number of robots (robots.count)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--out", metavar="DIR", help="output directory (default out/<scenario name>-design)")
    p.set_defaults(run=_design)
    p = sub.add_parser("campaign", help="run many simulations (and verifications) of a scenario on Dask")
    p.add_argument("scenario", help="built-in scenario name or path to a .toml file")
    p.add_argument("--runs", type=int, default=1, metavar="N", help="runs per point of the --vary grid (default 1)")
    p.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="KEY=SPEC",
        help="seed (seed + k for repetition k), KEY=V1,V2,... or KEY=START:STOP:STEP (STOP included); repeat for a grid",
    )
    p.add_argument("--verify", action="store_true", help="also run every verification check on each run")
    p.add_argument("--states", type=int, default=100, metavar="K", help="random states for the numeric identities with --verify")
    p.add_argument(
        "--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, tcp://HOST:PORT (default: a local cluster)"
    )
    p.add_argument("--workers", type=int, metavar="W", help="workers of the local cluster (default: one per core)")
    p.add_argument("--robots", type=int, metavar="N", help="number of robots (robots.count)")
    p.add_argument("--duration", type=float, metavar="T", help="simulated time in s (simulation.duration)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    p.add_argument("--out", metavar="DIR", help="output directory (default out/<scenario name>-campaign)")
    p.add_argument("--resume", action="store_true", help="continue the campaign in DIR: run only what is not done yet")
    p.set_defaults(run=_campaign)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status.

    SIGTERM raises :class:`~swarmshape.symbolic.interrupts.Interrupted` as SIGINT raises
    KeyboardInterrupt, for as long as this runs (in the main thread; a SIGTERM someone
    ignores or handles already is left so).
    """
    with _sigterm_as_sigint():
        return _main(argv)


@contextlib.contextmanager
def _sigterm_as_sigint() -> Iterator[None]:
    """SIGTERM raises :class:`~swarmshape.symbolic.interrupts.Interrupted` for the block; outside it, its default action."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, raise_interrupted)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _main(argv: Sequence[str] | None) -> int:
    try:
        args = build_parser().parse_args(argv)
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = _one_line_warning  # type: ignore[assignment]
            return int(args.run(args))
    except SwarmshapeError as exc:
        print(f"swarmshape: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        said = "" if exit_status(exc) == exit_status(signal.SIGINT) else f" ({exc})"
        print(f"swarmshape: interrupted{said}", file=sys.stderr)
        return exit_status(exc)
    except BrokenPipeError:  # `swarmshape show ... | head`: the reader has all it wanted
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not fail again
        return 0


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"swarmshape: warning: {message}", file=sys.stderr)
