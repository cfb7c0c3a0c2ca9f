"""Verification reports: ``report.json``, ``report.md`` and a self-contained ``report.html``."""

from __future__ import annotations

import base64
import html
import io
import json
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from swarmshape.sim.output import OutputError, prepare_directory
from swarmshape.symbolic.display import display_terms
from swarmshape.symbolic.escape import markdown_text
from swarmshape.symbolic.files import write_set

from .checks import RUN_STOPPED, Check, Context
from .run import errored, passed
from .verdict import Verdict


def headline(checks: list[Check]) -> str:
    """``FAILED`` when a check failed, else ``incomplete`` when one raised, else ``passed``; with
    the checks that could not decide: ``passed (1 inconclusive)``, ``incomplete (1 error)``;
    and, when the checks judged a run that stopped early, where and how it stopped:
    ``passed (3 inconclusive); its trajectory run stopped (budget) at t = 0.12 s``."""
    undecided = [f"{n} {v}" for v in (Verdict.INCONCLUSIVE, Verdict.ERROR) if (n := sum(c.status == v for c in checks))]
    word = "FAILED" if not passed(checks) else "incomplete" if errored(checks) else "passed"
    stop = run_stopped(checks)
    return word + (f" ({', '.join(undecided)})" if undecided else "") + (f"; {stop}" if stop else "")


def run_stopped(checks: list[Check]) -> str | None:
    """How the run the checks judged stopped early (``checks.stopped_short``), or None."""
    return next((c.data[RUN_STOPPED] for c in checks if RUN_STOPPED in c.data), None)


#: The checks that test (29) itself, all of which a moving region's left-over term fails.
IDENTITY_CHECKS = ("vdot_identity", "symbolic_vdot_identity", "vdot_nonpositive_trajectory", "moving_region_identity")


def moving_region_note(checks: list[Check]) -> str | None:
    """One sentence for the top of the report when region motion (33) is why (29) fails.

    When ``moving_region_identity`` failed and its named left-over term explains the
    whole residual of (29) (docs/theory.md §7), the failed identity checks fail for that
    one cause: the note names them and the term, and says what removes it.

    Returns
    -------
    str or None
        The note, or None when region motion is not the cause of a failure.
    """
    by = {c.name: c for c in checks}
    moving = by.get("moving_region_identity")
    if moving is None or moving.status != "failed" or not moving.data.get("explained"):
        return None
    failed = [f"`{n}`" for n in IDENTITY_CHECKS if n in by and by[n].status == "failed"]
    names = ", ".join(failed)
    if moving.data.get("cause") == "scaling":
        remedy = (
            "the material velocity is already fed forward (a rotation would leave nothing); the term is the scaling's "
            "and vanishes once no pair is closer than r (a region of constant scale keeps (29))"
        )
    else:
        remedy = (
            "set `[motion] feedforward = true` (Python: `Motion(..., feedforward=True)`) to feed the region's material "
            "velocity forward in ẋ_r: rotation then keeps (29), scaling leaves only a pair term"
        )
    return (
        f"{names} fail{'s' if len(failed) == 1 else ''} for one cause, the region's motion (33): V̇ differs from (29) by the term `moving_region_identity` "
        f"names, which explains the whole residual; {remedy}."
    )


def loop_note(ctx: Context, checks: list[Check]) -> str | None:
    """What the report says of the robot's loop when the scenario gives a rate or a force limit, else None.

    Plainly: the decrease (29) is the continuous, unsaturated loop's, not claimed while u is
    saturated or between samples; with a sampled run, by how much its V departs from the
    continuous run's (``control_rate``'s measurement).
    """
    loop = ctx.setup.loop if ctx.setup is not None else None
    if loop is None or (loop.rate is None and loop.max_force is None):
        return None
    parts = [
        "The decrease (29), V̇ ≤ 0, and every bound V(t) ≤ V(0) certifies are proved for the continuous loop with u "
        "as (20) asks: they are not claimed while u is saturated to `max_force`, nor between the samples of a sampled loop"
    ]
    by = {c.name: c for c in checks}
    rate = by.get("control_rate")
    if rate is not None and "v_departure" in rate.data:
        dv, at = rate.data["v_departure"], rate.data["v_departure_time"]
        parts.append(
            f"the sampled run's V departs from the continuous run's by {dv:.3g} of it at most (|V_sampled − V_cont| / V_cont, "
            f"at t = {at:.3g} s over the saved times)"
        )
    elif rate is not None and "diverged" in rate.data:
        parts.append(f"the sampled run diverged ({rate.data['diverged']}), so no V of it is compared")
    elif ctx.control == "sampled":
        parts.append("the sampled run's V was not compared (`control_rate` did not run to its end)")
    return "; ".join(parts) + "."


def _cell_for_a_terminal(text: str) -> str:
    """A table cell read on a terminal: one line, and no ``|`` that would end the cell."""
    return " ".join(text.split()).replace("|", "\\|")


def markdown_table(checks: list[Check], *, terminal: bool = False) -> str:
    """The checks as a Markdown table: each detail escaped for Markdown (``report.md``), or,
    with ``terminal``, kept as written except for what would break the row (``swarmshape verify``'s print)."""
    cell = _cell_for_a_terminal if terminal else markdown_text
    rows = ["| check | status | value | tolerance | detail |", "|---|---|---|---|---|"]
    for c in checks:
        v = "" if c.value is None or not math.isfinite(c.value) else f"{c.value:.3g}"
        tol = "" if c.tolerance is None else f"{c.tolerance:g}"
        rows.append(f"| `{c.name}` | {c.status} | {v} | {tol} | {cell(c.detail)} |")
    return "\n".join(rows)


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return base64.b64encode(buf.getvalue()).decode()


def log_plot(ax, t: np.ndarray, y: np.ndarray, label: str) -> int:
    """Plot ``y`` ≥ 0 against ``t`` on a log axis, exact zeros stated in words, never drawn at 1e-300.

    The positive samples are drawn on a logarithmic axis; the samples where ``y`` is exactly
    0 (which a log axis cannot show) are marked as ticks along the bottom of the axes and
    counted in a sentence on it ("exactly 0 at 12 of 40 samples").  When every sample is 0
    the axis is linear and the line lies on 0; when every sample is positive and within a
    decade of the others it is linear too, in plain numbers (a V from 79 to 96 on a log axis
    would be ticked 8×10¹, 9×10¹ only; ``lyapunov.png`` does the same).

    Returns
    -------
    int
        How many samples are exactly 0.
    """
    y = np.asarray(y, dtype=float)
    zero = y == 0
    ax.set_ylabel(label)
    if zero.all():
        ax.plot(t, y)
        ax.set_ylim(-1, 1)
        ax.text(0.02, 0.9, f"{label} = 0 exactly at every sample", transform=ax.transAxes, va="top")
        return int(zero.sum())
    seen = y[np.isfinite(y) & ~zero]
    if not zero.any() and len(seen) and seen.min() > 0 and seen.max() < 10 * seen.min():
        ax.plot(t, y)
        ax.ticklabel_format(axis="y", useOffset=False)
        return 0
    ax.semilogy(np.where(zero, np.nan, t), np.where(zero, np.nan, y))
    if zero.any():
        ax.plot(t[zero], np.zeros(int(zero.sum())), "|", color="C3", markersize=8, transform=ax.get_xaxis_transform())
        ax.text(
            0.02, 0.95, f"{label} = 0 exactly at {int(zero.sum())} of {len(y)} samples (ticks at the bottom)",
            transform=ax.transAxes, va="top", color="C3",
        )  # fmt: skip
    return int(zero.sum())


def trajectory_figure(traj, check: Check | None) -> Figure:
    """V (23) along the run, its change against the integral of (29), and ‖Σ Δρ_i‖.

    With ``vdot_nonpositive_trajectory``'s ``check`` the middle panels show what it judges:
    V(t) − V(t_s) against ∫ (29) from its t_s, and their difference over the change with the
    tolerance.
    """
    judged = check.data if check is not None and "t_s" in check.data else None
    fig = Figure(figsize=(7, 10.5 if judged else 8), layout="constrained")
    a, b, *rest = fig.subplots(4 if judged else 3, 1, sharex=True)
    log_plot(a, traj.times, traj.lyapunov, "V (23)")
    if judged:
        # what vdot_nonpositive_trajectory judges, from its t_s: V(t) − V(t_s) against
        # ∫ (29) from t_s, and their difference over the change; drawn from t = 0 on one
        # symlog axis the curves can hide a failing 48 % gap
        t, V, q, k = judged["t"], judged["V"], judged["integral"], int(judged["t_s"])  # the check's own samples
        drop, integral = V[k:] - V[k], q[k:] - q[k]
        b.plot(t[k:], drop, label="V(t) − V(t_s)")
        b.plot(t[k:], integral, "--", label="∫ V̇ dt from t_s, V̇ from (29)")
        b.set_title(f"from t_s = {t[k]:.3g} s, where vdot_nonpositive_trajectory judges", fontsize=9)
        d = rest[0]
        d.plot(t[k:], (drop - integral) / judged["change"], color="C2")
        for sign in (1, -1):
            d.axhline(sign * judged["tolerance"], color="C3", ls=":", lw=1)
        d.set_ylabel("difference / change\n(tolerance dotted)")
    elif traj.vdot_integral is not None:
        b.plot(traj.times, traj.lyapunov - traj.lyapunov[0], label="V(t) − V(0)")
        b.plot(traj.times, traj.vdot_integral, "--", label="∫ V̇ dt, V̇ from (29)")
        b.set_yscale("symlog", linthresh=1e-3)
    else:
        b.plot(traj.times, np.gradient(traj.lyapunov, traj.times), label="finite-difference dV/dt")
        b.plot(traj.times, traj.vdot, "--", label="closed form (29)")
        b.set_yscale("symlog", linthresh=1e-3)
    b.legend()
    c = rest[-1]
    log_plot(c, traj.times, traj.force_sum, "‖Σ Δρ_i‖")
    c.set_xlabel("t (s)")
    return fig


def report_figures(ctx: Context, checks: list[Check]) -> list[tuple[str, str]]:
    figs = []
    by = {c.name: c for c in checks}
    traj = ctx.run  # only a run the checks made or were given: never simulate for a figure
    if traj is not None and len(traj.times) > 1:
        fig = trajectory_figure(traj, by.get("vdot_nonpositive_trajectory"))
        figs.append(("V(t), its change against the integral of the closed-form V̇, and ‖Σ Δρ_i‖ along the trajectory", _png(fig)))
        from swarmshape.sim.output import snapshots_figure

        figs.append(("Initial and final configuration with the region", _png(snapshots_figure(traj, count=2))))
    vd = by.get("vdot_identity")
    if vd is not None and "residuals" in vd.data:
        fig = Figure(figsize=(6, 3.5), layout="constrained")
        ax = fig.subplots()
        res = np.asarray(vd.data["residuals"], dtype=float)
        exact = int(np.sum(res == 0))
        ax.hist(np.log10(res[res > 0]), bins=40)
        ax.set_xlabel("log10 relative residual of the V̇ identity (over the summed terms)")
        ax.axvline(np.log10(vd.tolerance), color="C3", ls=":", lw=1, label=f"tolerance {vd.tolerance:g}")
        ax.legend(fontsize=8)
        ax.set_ylabel("states")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # counts (not ticks at 0.25, 1.75)
        if exact:
            ax.set_title(f"{exact} of {len(res)} states with residual exactly 0 (not on the log scale)", fontsize=9)
        figs.append(("Residuals of the V̇ identity at random states", _png(fig)))
    return figs


def equation_mathml(tex: str) -> str:
    """A displayed MathML ``<math>`` element for ``tex`` (latex2mathml), the LaTeX source kept as its annotation.

    Browsers render MathML natively, so the report needs no script and no network; the
    ``application/x-tex`` annotation is not displayed and lets a reader copy the source.
    """
    from latex2mathml.converter import convert

    body = convert(tex, display="block")
    inner = body[body.index(">") + 1 : body.rindex("</math>")]
    return (
        f'<math xmlns="http://www.w3.org/1998/Math/MathML" display="block"><semantics><mrow>{inner}</mrow>'
        f'<annotation encoding="application/x-tex">{html.escape(tex)}</annotation></semantics></math>'
    )


#: How each status reads in :func:`summary`.
_SUMMARY_WORDS = (
    (Verdict.FAILED, "Fails", "a premise of the stability argument is shown not to hold"),
    (Verdict.ERROR, "Raised", "the check could not run"),
    (Verdict.INCONCLUSIVE, "Undecided", "the check could not decide"),
    (Verdict.WARNING, "Holds with a caveat", ""),
)


def _first_clause(detail: str, limit: int = 160) -> str:
    """The detail up to its first "; " outside brackets, shortened to ``limit`` characters.

    A "; " inside parentheses belongs to the clause: "200 random states (t random; robots
    in and out ...): largest relative residual 1.4e-05" is one.
    """
    depth, end = 0, len(detail)
    for k, ch in enumerate(detail):
        depth += (ch in "([{") - (ch in ")]}")
        if depth <= 0 and detail.startswith("; ", k):
            end = k
            break
    clause = detail[:end].strip().rstrip(".")
    if len(clause) <= limit:
        return clause
    cut, opened = clause[: limit - 1].rstrip(), []
    for ch in cut:  # brackets the cut leaves open are closed after the ellipsis
        if ch in "([{":
            opened.append({"(": ")", "[": "]", "{": "}"}[ch])
        elif ch in ")]}" and opened:
            opened.pop()
    return cut + "…" + "".join(reversed(opened))


def _reason(c: Check) -> str:
    """What the summary says of a check that did not simply pass: its reason, else its detail's first clause."""
    return _first_clause(c.reason or c.detail)


def summary(checks: list[Check]) -> str:
    """A short paragraph in words: what holds, what fails and why, from the verdicts.

    One sentence for the checks that passed (named), then one per status that needs a
    reader's attention (failed, error, inconclusive, warning), each check named with the
    first clause of its detail; the moving region's note (:func:`moving_region_note`) when it applies.
    """
    if not checks:
        return "No check was run."
    held = [c.name for c in checks if c.status == Verdict.PASSED]
    skipped = [c.name for c in checks if c.status == Verdict.NOT_APPLICABLE]
    if held:
        parts = [f"{len(held)} of {len(checks)} checks hold: {', '.join(held)}."]
    else:
        parts = [f"None of the {len(checks)} checks holds without a caveat."]
    for status, word, why in _SUMMARY_WORDS:
        these = [c for c in checks if c.status == status]
        if these:
            reasons = "; ".join(f"{c.name} ({_reason(c)})" for c in these)
            parts.append(f"{word}{f' ({why})' if why else ''}: {reasons}.")
    if skipped:
        parts.append(f"Not applicable to this design or run: {', '.join(skipped)}.")
    if moving_region_note(checks):
        parts.append("The failed identity checks have one cause, the region's motion (33): see the note.")
    if passed(checks):
        undecided = errored(checks) or any(c.status == Verdict.INCONCLUSIVE for c in checks)
        parts.append(
            "No premise of the paper's argument is shown to fail" + (", but not every check decided." if undecided else ".")
        )
    return " ".join(parts)


#: The report's style: the table wraps in the page's width (no sideways scroll at 1200 px),
#: long equations scroll inside their own box.
_CSS = """body{font-family:sans-serif;max-width:1100px;margin:auto;padding:0 8px}
table{table-layout:fixed;width:100%;border-collapse:collapse}
th:nth-child(1){width:13em} th:nth-child(2){width:7em} th:nth-child(3),th:nth-child(4){width:5.5em}
td{border-top:1px solid #ccc;padding:4px;vertical-align:top;overflow-wrap:anywhere}
td code{white-space:normal;overflow-wrap:anywhere} img{max-width:100%;height:auto}
.equation{overflow-x:auto;overflow-y:hidden;max-width:100%}
tr.failed td:nth-child(2){color:#b00;font-weight:bold} tr.passed td:nth-child(2){color:#070} tr.warning td:nth-child(2){color:#a60}
tr.inconclusive td:nth-child(2){color:#a60;font-weight:bold} tr.error td:nth-child(2){color:#b00}"""


def _code_spans(text: str) -> str:
    """``text`` escaped for HTML, its Markdown `code` spans as <code> (the note is written for report.md too)."""
    parts = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if k % 2 else p for k, p in enumerate(parts)) if len(parts) % 2 else html.escape(text)


def html_page(ctx: Context, checks: list[Check], figs: list[tuple[str, str]]) -> str:
    """The self-contained ``report.html``: no script, no network resource.

    The summary (:func:`summary`), the table, the figures as base64 PNG ``data:`` URIs and
    the derived equations (:func:`~swarmshape.symbolic.display.display_terms`) as MathML
    (:func:`equation_mathml`).
    """
    note = moving_region_note(checks)
    loop = loop_note(ctx, checks)
    rows = "".join(
        f"<tr class='{html.escape(c.status.replace(' ', '-'))}'><td><code>{html.escape(c.name)}</code></td><td>{html.escape(c.status)}</td>"
        f"<td>{'' if c.value is None or not math.isfinite(c.value) else f'{c.value:.3g}'}</td>"
        f"<td>{'' if c.tolerance is None else f'{c.tolerance:g}'}</td><td>{html.escape(c.detail)}</td></tr>"
        for c in checks
    )
    images = "".join(f"<h2>{html.escape(t)}</h2><img alt='{html.escape(t)}' src='data:image/png;base64,{b}'>" for t, b in figs)
    terms = display_terms(ctx.controller, latex=True)
    eqs = "".join(f"<p><b>{html.escape(n)}</b></p><div class='equation'>{equation_mathml(tex)}</div>" for n, tex in terms)
    return f"""<!DOCTYPE html><html><head><meta charset="utf-8"><title>swarmshape verification: {html.escape(ctx.name)}</title>
<style>{_CSS}</style>
</head><body><h1>Verification of {html.escape(ctx.name)}: {html.escape(headline(checks))}</h1>
<p class='summary'><b>Summary.</b> {html.escape(summary(checks))}</p>
{f"<p class='note'><b>Note.</b> {_code_spans(note)}</p>" if note else ""}
{f"<p class='loop'><b>The robot's loop.</b> {_code_spans(loop)}</p>" if loop else ""}
<table><tr><th>check</th><th>status</th><th>value</th><th>tolerance</th><th>detail</th></tr>{rows}</table>
{images}<h2>Derived equations (robot i)</h2>{eqs}</body></html>
"""


#: The files of a report (:func:`write_report`): an earlier report's that this one does not write go.
REPORT_FILES = ("report.json", "report.md", "report.html", "symbolic_remainder_*.txt")


def write_report(ctx: Context, checks: list[Check], out_dir: Path) -> list[Path]:
    """Write report.json, report.md and report.html into ``out_dir``, and the files the checks
    carry in ``data["files"]`` (e.g. ``symbolic_remainder_*.txt``) beside them, as one set
    (:func:`~swarmshape.symbolic.files.write_set`: a failure at any file leaves the previous
    report byte for byte; a user's own files in the folder are kept).

    Raises
    ------
    OutputError
        Naming ``--out`` when the directory cannot be created or written.
    """
    out_dir = prepare_directory(Path(out_dir))
    ok = passed(checks)
    note = moving_region_note(checks)
    loop = loop_note(ctx, checks)
    payload = {
        "scenario": ctx.name,
        "passed": ok,
        "summary": summary(checks),
        "note": note,
        "loop": loop,
        "run_stopped": run_stopped(checks),
        "checks": [c.as_json() for c in checks],
    }
    table = markdown_table(checks)
    md = (
        f"# Verification of {markdown_text(ctx.name)}: {headline(checks)}\n\n"
        + (f"**Note.** {note}\n\n" if note else "")
        + (f"**The robot's loop.** {loop}\n\n" if loop else "")
        + f"**Summary.** {markdown_text(payload['summary'])}\n\n{table}\n"
    )
    page = html_page(ctx, checks, report_figures(ctx, checks))
    text = json.dumps(payload, indent=2, allow_nan=False) + "\n"
    extra = [(name, body) for c in checks for name, body in c.data.get("files", {}).items()]
    try:
        return write_set(
            out_dir, dict([*extra, ("report.json", text), ("report.md", md), ("report.html", page)]), owned=REPORT_FILES
        )
    except OSError as exc:
        raise OutputError(f"--out: cannot write to {str(out_dir)!r}: {exc.strerror or exc}") from None
