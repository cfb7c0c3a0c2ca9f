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

from .scenario import ScenarioError, apply_override, parse_toml_value, parse_with_overrides, read_toml, split_key

JOURNAL = "runs.jsonl"
SPEC = "campaign.json"
MAX_RUNS = 100_000
#: Metrics plotted against each varied key in summary.png.
KEY_METRICS = ("max_region_violation", "min_pair_distance", "max_velocity_error", "lyapunov_final", "integration_wall_s")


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
    if key == "seed":  # seed=0,1 is the seeds' own key (a trial's read "unknown key 'seed'")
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


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    first = ["run", "repetition"]
    seen = dict.fromkeys(first)
    for r in rows:
        seen.update(dict.fromkeys(r))
    return [c for c in seen if any(c in r for r in rows)]


def write_table(rows: list[dict[str, Any]], out: Path) -> Path:
    """``campaign.parquet`` (pyarrow) or ``campaign.csv``, one row per run, atomically."""
    name, writer = _table(rows)
    return atomic_write(out / name, writer)


def _table(rows: list[dict[str, Any]]) -> tuple[str, Callable[[Path], None]]:
    """The table's file name, ``campaign.parquet`` (pyarrow) or ``campaign.csv``, and its writer."""
    rows = sorted(rows, key=lambda r: r["run"])
    cols = _columns(rows)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        import csv

        def write_csv(tmp: Path) -> None:
            with open(tmp, "w", newline="", encoding="utf-8") as fh:
                w = csv.DictWriter(fh, fieldnames=cols)
                w.writeheader()
                for r in rows:
                    w.writerow({c: "" if r.get(c) is None else r.get(c) for c in cols})

        return "campaign.csv", write_csv

    def column(c: str) -> list:
        vals = [r.get(c) for r in rows]
        kinds = {type(v) for v in vals if v is not None}
        if kinds <= {int, float} and float in kinds:
            return [None if v is None else float(v) for v in vals]
        if len(kinds) > 1:  # a varied key with numbers and strings: keep it as text
            return [None if v is None else str(v) for v in vals]
        return vals

    table = pa.table({c: column(c) for c in cols})
    return "campaign.parquet", lambda tmp: pq.write_table(table, tmp)


def _order(value: Any) -> tuple:
    """Numbers first, in numeric order, then everything else as text."""
    return (0, value, "") if isinstance(value, (int, float)) and not isinstance(value, bool) else (1, 0, str(value))


def success(row: dict[str, Any]) -> bool:
    """A run succeeded: status ok and, with --verify, no check failed."""
    from swarmshape.verify.verdict import Verdict

    return row.get("status") == Status.OK and not any(v == Verdict.FAILED for k, v in row.items() if k.startswith("check."))


def summarise(rows: list[dict[str, Any]], varied: Sequence[str], planned: int, extra: dict[str, Any]) -> dict[str, Any]:
    """Counts by status, success rate overall and per varied value, key metric statistics."""
    from swarmshape.verify.verdict import Verdict

    ok = success
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[str(r.get("status"))] = statuses.get(str(r.get("status")), 0) + 1
    per_key = {}
    for key in varied:
        groups: dict[str, list[dict[str, Any]]] = {}
        for r in rows:
            groups.setdefault(json.dumps(r.get(key)), []).append(r)
        order = sorted(groups, key=lambda v: _order(json.loads(v)))
        per_key[key] = [
            {"value": json.loads(v), "runs": len(groups[v]), "success_rate": sum(map(ok, groups[v])) / len(groups[v])}
            for v in order
        ]
    metrics = {}
    for m in KEY_METRICS:
        vals = [float(r[m]) for r in rows if isinstance(r.get(m), (int, float))]
        if vals:
            metrics[m] = {"min": min(vals), "mean": float(np.mean(vals)), "max": max(vals)}
    checks = sorted({k for r in rows for k in r if k.startswith("check.")})
    return {
        "planned_runs": planned,
        "completed_runs": len(rows),
        "statuses": statuses,
        "success_rate": sum(map(ok, rows)) / len(rows) if rows else None,
        "success": "status ok and, with --verify, no check failed",
        "by_varied_key": per_key,
        "metrics": metrics,
        "checks_failed": {c[6:]: sum(r.get(c) == Verdict.FAILED for r in rows) for c in checks},
        **extra,
    }


#: Runs whose metric agrees to this (relative) are drawn as one value: the default rtol, below
#: which two runs' metrics differ by their integration error, not by what was varied.
SAME_METRIC = 1e-6


def _no_noise_zoom(ax, ys: list[float]) -> None:
    """A metric equal across runs to :data:`SAME_METRIC` (relative) is drawn as one value:
    matplotlib would zoom into the difference and label the axis with an offset
    ("1e-12 + 3e-1"), and a trial read a spread of 1e-7 m/s as a spread."""
    ys = [y for y in ys if math.isfinite(y)]
    if not ys:
        return
    lo, hi = min(ys), max(ys)
    scale = max(abs(lo), abs(hi))
    if hi - lo <= SAME_METRIC * scale:
        pad = 0.05 * scale if scale > 0 else 1.0
        ax.set_ylim(lo - pad, hi + pad)
    ax.ticklabel_format(axis="y", useOffset=False)


#: The units of the summary's metric panels (max_region_violation is a value of f_l, V has its own).
METRIC_UNITS = {"min_pair_distance": "m", "max_velocity_error": "m/s", "integration_wall_s": "s"}


def summary_figure(rows: list[dict[str, Any]], varied: Sequence[str], name: str | None = None):
    """Success rate and the key metrics against each varied key (one column per key).

    Seeds are repetitions, not a parameter: against ``seed`` the runs are points, with the
    mean over all seeds as a horizontal line, never a line joining one seed to the next.
    One legend for every panel, below them; ``name`` (the scenario) in the title.
    A :class:`matplotlib.figure.Figure` not registered with pyplot (save it with ``savefig``).
    """
    from matplotlib.figure import Figure

    keys = list(varied) or ["run"]
    panels = ["success rate", *KEY_METRICS[:4]]
    fig = Figure(figsize=(4.2 * len(keys), 2.1 * len(panels)), layout="constrained")
    axes = fig.subplots(len(panels), len(keys), squeeze=False)
    for j, key in enumerate(keys):
        xs = sorted({r.get(key) for r in rows if r.get(key) is not None}, key=_order)
        numeric = all(isinstance(v, (int, float)) for v in xs)
        pos = {v: (v if numeric else k) for k, v in enumerate(xs)}
        seeds = key in ("seed", "robots.seed")
        for i, panel in enumerate(panels):
            ax = axes[i][j]
            if panel == "success rate":
                rate = []
                for v in xs:
                    g = [r for r in rows if r.get(key) == v]
                    rate.append(sum(map(success, g)) / len(g))
                ax.plot([pos[v] for v in xs], rate, "o" if seeds else "o-")
                if seeds and rate:
                    ax.axhline(float(np.mean(rate)), color="C1", lw=1, label="mean over seeds")
                ax.set_ylim(-0.05, 1.05)
            else:
                pts = [(pos[r[key]], r[panel]) for r in rows if r.get(key) in pos and isinstance(r.get(panel), (int, float))]
                bad = [
                    (pos[r[key]], r[panel])
                    for r in rows
                    if r.get(key) in pos and not success(r) and isinstance(r.get(panel), (int, float))
                ]
                if pts:
                    ax.plot(*zip(*pts), "o", alpha=0.5, label="run")
                    if seeds:
                        ax.axhline(float(np.mean([y for _, y in pts])), color="C1", lw=1, label="mean over seeds")
                    else:
                        means = [(x, float(np.mean([y for px, y in pts if px == x]))) for x in sorted({px for px, _ in pts})]
                        ax.plot(*zip(*means), "-", color="C1", label="mean")
                if bad:
                    ax.plot(*zip(*bad), "x", color="C3", label="not ok")
                if pts:
                    _no_noise_zoom(ax, [y for _, y in pts])
            ax.set_ylabel(f"{panel} ({METRIC_UNITS[panel]})" if panel in METRIC_UNITS else panel, fontsize=8)
            if not numeric:
                ax.set_xticks(list(pos.values()), [str(v) for v in xs], fontsize=7)
            elif all(isinstance(v, int) for v in xs):
                ax.xaxis.get_major_locator().set_params(integer=True)
            if i == len(panels) - 1:
                ax.set_xlabel(key)
    fig.suptitle(f"{name + ': ' if name else ''}campaign of {len(rows)} run{'s' if len(rows) != 1 else ''}")
    # one legend for all panels (a trial found the mean's orange line unexplained)
    shown: dict[str, Any] = {}
    for ax in np.ravel(axes):
        for handle, label in zip(*ax.get_legend_handles_labels()):
            shown.setdefault(label, handle)
    if shown:
        fig.legend(list(shown.values()), list(shown), loc="outside lower center", ncol=len(shown), fontsize=8)
    return fig


def write_outputs(
    rows: list[dict[str, Any]], out: Path, varied: Sequence[str], planned: int, extra: dict[str, Any]
) -> list[Path]:
    """The table, ``summary.json`` and ``summary.png`` from the journal's rows, as one set
    (:func:`~swarmshape.symbolic.files.write_set`; the journal and ``campaign.json`` are kept)."""
    files: dict[str, Any] = {}
    if rows:
        name, writer = _table(rows)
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
    # a terminal's Ctrl-C reaches the whole process group, and each worker printed a
    # KeyboardInterrupt traceback while this process stopped the campaign and closed them.
    with _sigint(signal.SIG_IGN):
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, preload=[__name__]
        )  # preload: dask_setup below, in each worker
    with cluster, Client(cluster) as client:
        yield client


def dask_setup(worker: object) -> None:
    """Dask's preload hook, run in each local worker (``LocalCluster(preload=[...])``): its
    logger is held to CRITICAL.  On an interrupt the scheduler closes first, and a worker's
    heartbeat in between printed "Failed to communicate with scheduler during heartbeat" and
    a traceback beside the one line a campaign says (seen in CI); a run's own failure reaches
    the client as its future's exception, not through this log."""
    import logging

    logging.getLogger("distributed.worker").setLevel(logging.CRITICAL)


@contextlib.contextmanager
def _sigint(handler):
    """SIGINT handled by ``handler`` (``signal.SIG_IGN``, ``signal.default_int_handler``) for the
    block, then as before; in the main thread only (signal handlers cannot be set elsewhere)."""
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

    Returns the rows (done before and now) and run facts for summary.json; on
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
    # each is validated once here (a trial's seed=0,x ran, and recorded a failed row)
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
