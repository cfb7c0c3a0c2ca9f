"""A campaign's summary: the table of its runs, ``summary.json``'s statistics and ``summary.png``.

Each is computed from the journal's rows (:func:`swarmshape.campaign.read_journal`), so a
summary rewritten after an interruption or a ``--resume`` is the one of every row so far;
:func:`swarmshape.campaign.write_outputs` writes them as one set.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarmshape.sim.state import Status
from swarmshape.symbolic.files import atomic_write

#: Metrics plotted against each varied key in summary.png.
KEY_METRICS = ("max_region_violation", "min_pair_distance", "max_velocity_error", "lyapunov_final", "integration_wall_s")


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    first = ["run", "repetition"]
    seen = dict.fromkeys(first)
    for r in rows:
        seen.update(dict.fromkeys(r))
    return [c for c in seen if any(c in r for r in rows)]


def write_table(rows: list[dict[str, Any]], out: Path) -> Path:
    """``campaign.parquet`` (pyarrow) or ``campaign.csv``, one row per run, atomically."""
    name, writer = table_file(rows)
    return atomic_write(out / name, writer)


def table_file(rows: list[dict[str, Any]]) -> tuple[str, Callable[[Path], None]]:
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
    ("1e-12 + 3e-1"), which reads as a spread of runs that agree to 1e-7 m/s."""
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
    # one legend for all panels: it explains the mean's orange line in each
    shown: dict[str, Any] = {}
    for ax in np.ravel(axes):
        for handle, label in zip(*ax.get_legend_handles_labels()):
            shown.setdefault(label, handle)
    if shown:
        fig.legend(list(shown.values()), list(shown), loc="outside lower center", ncol=len(shown), fontsize=8)
    return fig
