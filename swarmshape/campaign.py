"""Campaigns: many runs of one scenario over varied keys and seeds, on Dask.

A campaign is a grid, the Cartesian product of the ``--vary KEY=...`` lists and ranges,
times ``--runs`` repetitions of each point; ``--vary seed`` gives repetition k the
seed ``robots.seed + k``, so every grid point sees the same initial positions
(common random numbers: a difference between points is the varied key's, not the
seed's).  Each run is one Dask task (:func:`run_one`) that simulates, and with
``verify`` checks, one scenario and returns a flat row of its metrics.  A run that
diverges or raises is a row with that status and reason; a worker that dies has its
task rescheduled by the Dask scheduler.

Nothing is lost: the client appends every finished row to ``runs.jsonl`` (flushed and
fsynced) as it arrives, so ``--resume`` reruns only what is missing;
``campaign.parquet`` (CSV without pyarrow), ``summary.json`` and ``summary.png`` are
rewritten from the journal at the end, also after an interruption (SIGINT or SIGTERM), as
one set (:func:`~swarmshape.symbolic.files.write_set`): a failure at any of them leaves
the previous summary byte for byte, and the journal and ``campaign.json`` are carried over.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import itertools
import json
import math
import os
import re
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from swarmshape.sim.state import Status
from swarmshape.symbolic import SwarmshapeError
from swarmshape.symbolic.files import atomic_write, finite_or_none, write_set

from .campaign_summary import (
    KEY_METRICS,
    METRIC_UNITS,
    SAME_METRIC,
    success,
    summarise,
    summary_figure,
    table_file,
    write_table,
)
from .scenario import ScenarioError, apply_override, parse_toml_value, parse_with_overrides, read_toml, split_key

__all__ = [
    "JOURNAL",
    "KEY_METRICS",
    "MAX_RUNS",
    "METRIC_UNITS",
    "SAME_METRIC",
    "SPEC",
    "SUMMARY_FILES",
    "Campaign",
    "CampaignError",
    "Journal",
    "Run",
    "Source",
    "Vary",
    "check_scheduler",
    "dask_setup",
    "execute",
    "load_campaign",
    "parse_vary",
    "plan",
    "prepare",
    "read_journal",
    "run_one",
    "success",
    "summarise",
    "summary_figure",
    "write_outputs",
    "write_table",
]

JOURNAL = "runs.jsonl"
SPEC = "campaign.json"
MAX_RUNS = 100_000


class CampaignError(SwarmshapeError, ValueError):
    """A malformed campaign request (``--runs``, ``--vary``, ``--resume``, ``--scheduler``)."""


@dataclass(frozen=True)
class Vary:
    """One ``--vary``: a scenario key and its values, or ``seed`` (``values`` None)."""

    key: str
    values: tuple[tuple[str, Any], ...] | None  # (TOML text for --set, parsed value)


_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


def parse_vary(spec: str) -> Vary:
    """Parse ``seed``, ``KEY=V1,V2,...`` or ``KEY=START:STOP:STEP`` (STOP included); ``seed=...`` is ``robots.seed=...``.

    Raises
    ------
    CampaignError
        Naming the ``--vary`` and what was expected.
    """
    spec = spec.strip()
    if spec == "seed":
        return Vary("seed", None)
    if "=" not in spec:
        raise CampaignError(f"--vary: expected seed, KEY=V1,V2,... or KEY=START:STOP:STEP, got {spec!r}")
    key, text = (s.strip() for s in spec.split("=", 1))
    if key == "seed":  # seed=0,1 is the seeds' own key (not an unknown key 'seed')
        key = "robots.seed"
    try:
        split_key(key, option="--vary")
    except ScenarioError as exc:
        raise CampaignError(str(exc)) from None
    if ":" in text and "," not in text:
        parts = text.split(":")
        if len(parts) != 3 or not all(_NUMBER.match(p.strip()) for p in parts):
            raise CampaignError(f"--vary {key}: expected a range START:STOP:STEP of three numbers, got {text!r}")
        start, stop, step = (float(p) for p in parts)
        if not step > 0 or stop < start:
            raise CampaignError(f"--vary {key}: expected STEP > 0 and STOP >= START, got {text!r}")
        count = math.floor((stop - start) / step + 1e-9) + 1
        if count > MAX_RUNS:
            raise CampaignError(f"--vary {key}: expected at most {MAX_RUNS} values, got {count}")
        integral = all(re.fullmatch(r"[+-]?\d+", p.strip()) for p in parts)
        values = [int(start) + k * int(step) if integral else start + k * step for k in range(count)]
        return Vary(key, tuple((repr(v), v) for v in values))
    items = [s.strip() for s in text.split(",")]
    if not items or any(not s for s in items):
        raise CampaignError(f"--vary {key}: expected a comma-separated list of values, got {text!r}")
    if len(set(items)) != len(items):
        raise CampaignError(f"--vary {key}: expected distinct values, got {text!r}")
    return Vary(key, tuple((s, parse_toml_value(s)) for s in items))


@dataclass(frozen=True)
class Run:
    """One run of a campaign: its index, repetition, varied values and ``--set`` overrides."""

    index: int
    repetition: int
    values: dict[str, Any]
    overrides: tuple[str, ...]


def plan(runs: int, varies: Sequence[Vary], base_seed: int) -> list[Run]:
    """Every run of the campaign, in a fixed order (see the module docstring)."""
    if not isinstance(runs, int) or runs < 1:
        raise CampaignError(f"--runs: expected an integer >= 1, got {runs!r}")
    keys = [v.key for v in varies]
    dup = {k for k in keys if keys.count(k) > 1}
    if dup:
        raise CampaignError(f"--vary: expected each key once, got {sorted(dup)[0]!r} more than once")
    seeded = "seed" in keys
    if seeded and "robots.seed" in keys:
        raise CampaignError("--vary: expected either seed or robots.seed, got both")
    if runs > 1 and not seeded:
        raise CampaignError(
            f"--runs: {runs} repetitions of a point without --vary seed would be {runs} identical runs "
            "(a run is deterministic); add --vary seed"
        )
    grid_keys = [v for v in varies if v.values is not None]
    points = list(itertools.product(*(v.values for v in grid_keys)))
    total = len(points) * runs
    if total > MAX_RUNS:
        raise CampaignError(f"--runs: expected at most {MAX_RUNS} runs in all, got {total}")
    out = []
    for point in points:
        for rep in range(runs):
            values = {v.key: val for v, (_, val) in zip(grid_keys, point)}
            overrides = [f"{v.key}={text}" for v, (text, _) in zip(grid_keys, point)]
            if seeded:
                values["seed"] = base_seed + rep
                overrides.append(f"robots.seed={base_seed + rep}")
            out.append(Run(len(out), rep, values, tuple(overrides)))
    return out


@dataclass(frozen=True)
class Source:
    """The scenario as parsed TOML (picklable, so a remote worker needs no files)."""

    raw: dict[str, Any]
    name: str
    base_dir: str | None
    file_raw: dict[str, Any] | None = None  # the file before the command line's --set and shorthands
    overrides: tuple[str, ...] = ()  # those, applied to raw

    @classmethod
    def load(cls, spec: str, overrides: Sequence[str]) -> Source:
        raw, source, base = read_toml(spec)
        file_raw = copy.deepcopy(raw)
        for assignment in overrides:
            apply_override(raw, assignment)
        return cls(raw, source, str(base) if base else None, file_raw, tuple(overrides))

    def scenario(self, overrides: Sequence[str] = ()):
        base = Path(self.base_dir) if self.base_dir else None
        if self.file_raw is None:  # built from a table with nothing set on the command line
            return parse_with_overrides(self.raw, overrides, self.name, base)
        return parse_with_overrides(self.file_raw, (*self.overrides, *overrides), self.name, base)

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(self.raw, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    else:
        out[prefix] = value


# Design-only checks already run on this worker: they depend on the design and the
# sampling settings, not on the run, so a campaign computes each once per worker.
_DESIGN_MEMO: dict[tuple, list] = {}


def _verify(setup, trajectory, states: int) -> dict[str, str]:
    """``check.<name>`` verdicts of one run; ``trajectory`` is the run the trajectory checks
    judge if already simulated (else the context simulates it)."""
    from swarmshape import verify
    from swarmshape.verify.checks import DESIGN_ONLY, sampled_horizon

    ctx = verify.Context.from_setup(setup, states=states, symbolic_robots=(2,), run=trajectory)
    # model_structure samples the path over the run's duration beyond 10 s
    key = (
        ctx.design.key, np.asarray(setup.gains.alpha, dtype=float).tobytes(), states, ctx.robots, ctx.seed, (2,),
        sampled_horizon(ctx),
    )  # fmt: skip
    if key not in _DESIGN_MEMO:
        _DESIGN_MEMO[key] = verify.run_checks(ctx, only=sorted(DESIGN_ONLY))
    rest = verify.run_checks(ctx, only=[n for n, _ in verify.REGISTRY if n not in DESIGN_ONLY])
    by = {c.name: c.status for c in [*_DESIGN_MEMO[key], *rest]}
    return {f"check.{n}": by[n] for n, _ in verify.REGISTRY}


def _judges_run(setup) -> bool:
    """Whether verify's trajectory (:func:`verify.trajectory_setup`) of ``setup`` is ``setup`` itself."""
    from swarmshape.verify import trajectory_setup

    return trajectory_setup(setup).settings == setup.settings


def run_one(source: Source, run: Run, check: bool = False, states: int = 100) -> dict[str, Any]:
    """Simulate (and with ``check`` verify) one run; never raises for a bad run.

    Returns
    -------
    dict
        ``run``, ``repetition``, the varied values, every metric of ``result.json``
        (nested ones flattened: ``theta_hat_mean.M``), ``check.<name>`` statuses with
        ``check``, ``wall_s`` and ``worker``.  A run that raised has status "failed"
        and the exception as its reason.
    """
    from swarmshape import sim

    wall0 = time.perf_counter()
    row: dict[str, Any] = {"run": run.index, "repetition": run.repetition, **run.values}
    try:
        setup = source.scenario(run.overrides).setup()
        if setup.settings.threads is None:  # the workers share the cores: one each unless the scenario says otherwise
            setup = replace(setup, settings=replace(setup.settings, threads=1))
        # With check, the run is simulated once when it already is the trajectory verify
        # judges (a scenario of at most 5 s saved every 2 ms or finer), else verify runs its own.
        judged = check and _judges_run(setup)
        result = sim.simulate(setup, vdot_integral=judged)
        _flatten("", result.metrics(), row)
        # Table-friendly: the number of warnings and their kinds (the messages are in result.warnings).
        row.update(warnings=len(result.warnings), warning_kinds=",".join(w.kind for w in result.warnings))
        if check:
            row.update(_verify(setup, result if judged else None, states))
    except Exception as exc:  # noqa: BLE001 - a bad run is a row, not a crashed campaign
        row.update(status=Status.FAILED, reason=f"{type(exc).__name__}: {exc}")
    row["wall_s"] = time.perf_counter() - wall0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


# ----------------------------------------------------------------------------- journal


def read_journal(out: Path) -> list[dict[str, Any]]:
    """Rows persisted so far; a torn last line (a crash mid-write) is ignored."""
    path = out / JOURNAL
    if not path.exists():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and isinstance(row.get("run"), int):
            rows.append(row)
    return rows


class Journal:
    """Append-only ``runs.jsonl``: one JSON row per finished run, flushed and fsynced."""

    def __init__(self, out: Path) -> None:
        self.path = out / JOURNAL
        # A torn last line from a crash would glue onto the next row: end it first.
        if self.path.exists() and self.path.stat().st_size:
            with open(self.path, "rb") as fh:
                fh.seek(-1, os.SEEK_END)
                torn = fh.read(1) != b"\n"
            if torn:
                with open(self.path, "ab") as fh:
                    fh.write(b"\n")
        self._fh = open(self.path, "a", encoding="utf-8")  # closed in close()

    def append(self, row: dict[str, Any]) -> None:
        self._fh.write(json.dumps(finite_or_none(row), sort_keys=True) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


# ----------------------------------------------------------------------------- outputs


def write_outputs(
    rows: list[dict[str, Any]], out: Path, varied: Sequence[str], planned: int, extra: dict[str, Any]
) -> list[Path]:
    """The table, ``summary.json`` and ``summary.png`` from the journal's rows, as one set
    (:func:`~swarmshape.symbolic.files.write_set`; the journal and ``campaign.json`` are kept)."""
    files: dict[str, Any] = {}
    if rows:
        name, writer = table_file(rows)
        files[name] = writer
    summary = summarise(rows, varied, planned, extra)
    files["summary.json"] = json.dumps(finite_or_none(summary), indent=2) + "\n"
    if rows:
        spec = extra.get("scenario")
        fig = summary_figure(rows, varied, name=Path(str(spec)).name if spec else None)
        files["summary.png"] = lambda tmp: fig.savefig(tmp, dpi=100)
    try:
        return write_set(out, files, owned=SUMMARY_FILES)
    except OSError as exc:
        raise CampaignError(f"--out: cannot write to {str(out)!r}: {exc.strerror or exc}") from None


#: The files of a campaign's summary (:func:`write_outputs`); the journal and campaign.json are not among them.
SUMMARY_FILES = ("campaign.parquet", "campaign.csv", "summary.json", "summary.png")


# ----------------------------------------------------------------------------- running


@dataclass
class Campaign:
    """What ``swarmshape campaign`` runs: the scenario, the plan and the settings."""

    spec: str
    name: str  # the scenario's name
    source: Source
    runs: list[Run]
    varies: list[Vary]
    check: bool = False
    states: int = 100

    @property
    def varied(self) -> list[str]:
        return [v.key for v in self.varies]

    def fingerprint(self) -> dict[str, Any]:
        """What must match for ``--resume`` to continue this campaign."""
        return {
            "scenario": self.spec,
            "scenario_sha256": self.source.fingerprint(),
            "runs": len(self.runs),
            "plan": [list(r.overrides) for r in self.runs],
            "verify": self.check,
            "states": self.states,
        }


def prepare(campaign: Campaign, out: Path, resume: bool) -> list[dict[str, Any]]:
    """Create or reopen DIR; return the rows already done (only with ``resume``)."""
    from swarmshape.sim.output import prepare_directory

    prepare_directory(out)
    spec_path = out / SPEC
    mine = campaign.fingerprint()
    if spec_path.exists() or (out / JOURNAL).exists():
        if not resume:
            raise CampaignError(
                f"--out: {str(out)!r} already holds a campaign; pass --resume to continue it or choose another DIR"
            )
        try:
            theirs = json.loads(spec_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            theirs = None
        if theirs != mine:
            what = "no readable campaign.json" if theirs is None else "a different campaign (scenario, plan or --verify differ)"
            raise CampaignError(f"--resume: {str(out)!r} holds {what}; rerun with its original arguments or choose another DIR")
        done = {r["run"]: r for r in read_journal(out) if 0 <= r["run"] < len(campaign.runs)}
        return list(done.values())
    text = json.dumps(mine, indent=1) + "\n"
    atomic_write(out / SPEC, text)
    return []


def check_scheduler(address: str) -> str:
    """Refuse what is not a Dask scheduler address before anything is written."""
    if not re.fullmatch(r"(tcp|tls|inproc|ucx|ws|wss)://[^\s/]+(:\d+)?/?", address):
        raise CampaignError(f"--scheduler: expected an address such as tcp://HOST:8786, got {address!r}")
    return address


@contextlib.contextmanager
def _client(scheduler: str | None, workers: int | None):
    """A Dask client of the given scheduler, or of a local cluster (closed afterwards)."""
    import logging

    # Dask's INFO and WARNING lines (a cancelled task on interrupt, ...) would bury the
    # progress bar; local workers inherit the setting through the environment.
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")
    from dask.distributed import Client, LocalCluster

    for name in ("distributed", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.ERROR)
    if scheduler:
        check_scheduler(scheduler)
        try:
            client = Client(scheduler, timeout="15s")
        except OSError as exc:
            raise CampaignError(f"--scheduler: cannot reach {scheduler}: {exc}") from None
        with client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    # The workers start with SIGINT ignored (a started process keeps an ignored signal):
    # a terminal's Ctrl-C reaches the whole process group, and each worker would print a
    # KeyboardInterrupt traceback while this process stops the campaign and closes them.
    with _sigint(signal.SIG_IGN):
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, preload=[__name__]
        )  # preload: dask_setup below, in each worker
    with cluster, Client(cluster) as client:
        yield client


def dask_setup(worker: object) -> None:
    """Dask's preload hook, run in each local worker (``LocalCluster(preload=[...])``): its
    logger is held to CRITICAL.  On an interrupt the scheduler closes first, and a worker's
    heartbeat in between would print "Failed to communicate with scheduler during heartbeat"
    and a traceback beside the one line a campaign says; a run's own failure reaches
    the client as its future's exception, not through this log."""
    import logging

    logging.getLogger("distributed.worker").setLevel(logging.CRITICAL)


@contextlib.contextmanager
def _sigint(handler):
    """SIGINT handled by ``handler`` (``signal.SIG_IGN``, ``signal.default_int_handler``) for the
    block, then the handler it had; in the main thread only (signal handlers cannot be set elsewhere)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def execute(
    campaign: Campaign,
    out: Path,
    done: list[dict[str, Any]],
    scheduler: str | None = None,
    workers: int | None = None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run what is not done yet on Dask, journalling each row as it finishes.

    Returns the rows (those the journal holds and those run now) and run facts for summary.json; on
    KeyboardInterrupt the journal keeps every finished row and the exception propagates.
    """
    from dask.distributed import as_completed

    rows = list(done)
    todo = [r for r in campaign.runs if r.index not in {d["run"] for d in done}]
    wall0 = time.perf_counter()  # reset once the cluster is up: start-up is not throughput
    facts: dict[str, Any] = {"scenario": campaign.spec, "varied": campaign.varied, "verify": campaign.check}
    journal = Journal(out)
    try:
        if todo:
            # SIGINT raises KeyboardInterrupt while the campaign runs, also in a process that
            # inherited it ignored (started with & by a non-interactive shell), as simulate's
            # own handler makes a run stop: kill -INT stops either
            with _sigint(signal.default_int_handler), _client(scheduler, workers) as client:
                facts["workers"] = len(client.scheduler_info().get("workers", {}))
                facts["scheduler"] = scheduler or "local"
                wall0 = time.perf_counter()
                token = hashlib.sha256(f"{out.resolve()}{time.time_ns()}".encode()).hexdigest()[:12]
                futures = [
                    client.submit(
                        run_one,
                        campaign.source,
                        run,
                        campaign.check,
                        campaign.states,
                        key=f"swarmshape-{token}-{run.index}",
                        pure=False,
                    )
                    for run in todo
                ]
                by_key = {f.key: run for f, run in zip(futures, todo)}
                try:
                    for fut in as_completed(futures):
                        run = by_key[fut.key]
                        try:
                            row = fut.result()
                        except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker after repeated worker deaths
                            row = {"run": run.index, "repetition": run.repetition, **run.values}
                            row.update(status=Status.FAILED, reason=f"{type(exc).__name__}: {exc}")
                        journal.append(row)
                        rows.append(row)
                        if on_row:
                            on_row(row)
                finally:
                    client.cancel(futures)
    finally:
        journal.close()
        elapsed = time.perf_counter() - wall0
        facts["wall_s"] = elapsed
        new = len(rows) - len(done)
        facts["runs_per_minute"] = 60.0 * new / elapsed if new and elapsed > 0 else None
    return rows, facts


def load_campaign(spec: str, overrides: Iterable[str], runs: int, varies: Sequence[str], check: bool, states: int) -> Campaign:
    """Parse and validate a whole campaign before any run starts.

    Every grid point's scenario is validated here, so a bad ``--vary`` value is an
    error naming it (exit 2), not a column of failed runs.
    """
    if states < 1:
        raise CampaignError(f"--states: expected an integer >= 1, got {states}")
    source = Source.load(spec, list(overrides))
    base = source.scenario()
    vs = [parse_vary(v) for v in varies]
    runs_ = plan(runs, vs, base.seed)
    # given seeds are left out of the points below (a seed changes no validation but its own):
    # each is validated once here, so seed=0,x is refused before any run, not a failed row
    for v in vs:
        if v.key == "robots.seed":
            for text, _ in v.values or ():
                try:
                    source.scenario((f"robots.seed={text}",))
                except ScenarioError as exc:
                    raise CampaignError(f"--vary: {exc}") from None
    seen: set[tuple[str, ...]] = set()
    for r in runs_:
        point = tuple(o for o in r.overrides if not o.startswith("robots.seed="))
        if point in seen:
            continue
        seen.add(point)
        try:
            sc = source.scenario(point)
        except ScenarioError as exc:
            raise CampaignError(f"--vary: {exc}") from None
        if "seed" in r.values and runs > 1 and not isinstance(sc.initial, str):
            # the seed draws nothing but the initial placement (sim.initial_state)
            given = sc.raw.get("robots", {}).get("initial")
            raise CampaignError(
                f"--vary seed: expected a scenario whose robots the seed places, got robots.initial = {given!r} "
                f"(positions from a file{' at ' + ', '.join(point) if point else ''}): its {runs} runs would be identical"
            )
    return Campaign(spec, base.name, source, runs_, vs, check, states)
