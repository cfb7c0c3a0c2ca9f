"""A verification's outcome as one object: what ``Scenario.verify`` returns.

:class:`Report` wraps the checks and their :class:`~swarmshape.verify.Context` with what
``swarmshape verify`` prints and writes (:func:`~swarmshape.verify.report.write_report`,
:func:`~swarmshape.verify.report.markdown_table`, :func:`~swarmshape.verify.report.headline`),
and shows itself in a notebook: the table coloured by status.  Importing it changes no
matplotlib state (figures are drawn only by :meth:`Report.save`).
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from pathlib import Path

from .checks import Check, Context
from .report import headline, markdown_table, moving_region_note, report_figures, write_report
from .run import errored, passed

#: Exit status of ``swarmshape verify`` when no check failed but one raised (its line says ``error``).
EXIT_CHECK_ERROR = 4

#: The colour of each status in :meth:`Report._repr_html_` (as in report.html).
STATUS_COLOURS = {"passed": "#070", "failed": "#b00", "warning": "#a60", "inconclusive": "#a60", "error": "#b00"}


@dataclass(kw_only=True)
class Report:
    """The checks of one verification (does the argument of Sections 4–5, (23)–(29), hold?).

    ``checks`` are in the order they ran; ``context`` is what they looked at.
    """

    context: Context
    checks: list[Check]

    @property
    def passed(self) -> bool:
        """No check failed (an ``error`` or ``inconclusive`` check does not fail the design)."""
        return passed(self.checks)

    @property
    def errored(self) -> bool:
        """A check raised instead of deciding."""
        return errored(self.checks)

    @property
    def headline(self) -> str:
        """``passed``, ``FAILED`` or ``incomplete``, with the undecided checks (:func:`headline`)."""
        return headline(self.checks)

    @property
    def note(self) -> str | None:
        """Why (29) fails when the region's motion (33) is the one cause, else None."""
        return moving_region_note(self.checks)

    @property
    def exit_status(self) -> int:
        """``swarmshape verify``'s exit status: 1 when a check failed, 4 when none failed but one raised, else 0."""
        return 1 if not self.passed else EXIT_CHECK_ERROR if self.errored else 0

    def __getitem__(self, name: str) -> Check:
        """The check called ``name``."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(f"check {name!r}: expected one of {', '.join(c.name for c in self.checks)}")

    def markdown(self, *, terminal: bool = False) -> str:
        """The checks' table (:func:`markdown_table`): as in ``report.md``, or as ``swarmshape verify`` prints it."""
        return markdown_table(self.checks, terminal=terminal)

    def save(self, out_dir: str | Path) -> list[Path]:
        """Write ``report.json``, ``report.md`` and ``report.html`` (and the checks' files) into ``out_dir``,
        as ``swarmshape verify`` does (:func:`write_report`); returns the files written."""
        return write_report(self.context, self.checks, Path(out_dir))

    def __repr__(self) -> str:
        return f"Report(scenario={self.context.name!r}, {self.headline}, checks={len(self.checks)})"

    def _repr_html_(self) -> str:
        return self.to_html()

    def to_html(self) -> str:
        """The headline (green only when every check passed or does not apply and no warning stands),
        the warnings (checks whose status is ``warning``, and the judged run's), the table (each status
        coloured) and the report's plots, as HTML (what a notebook shows)."""
        rows = []
        for c in self.checks:
            colour = STATUS_COLOURS.get(str(c.status), "#000")
            value = "" if c.value is None or not math.isfinite(c.value) else f"{c.value:.3g}"
            tol = "" if c.tolerance is None else f"{c.tolerance:g}"
            rows.append(
                f"<tr class='{html.escape(str(c.status))}'><td><code>{html.escape(c.name)}</code></td>"
                f"<td style='color:{colour};font-weight:bold'>{html.escape(str(c.status))}</td><td>{value}</td><td>{tol}</td>"
                f"<td style='text-align:left'>{html.escape(c.detail)}</td></tr>"
            )
        note = f"<p><b>Note.</b> {html.escape(self.note)}</p>" if self.note else ""
        run = self.context.run
        standing = [f"<code>{html.escape(c.name)}</code>: {html.escape(c.detail)}" for c in self.checks if c.status == "warning"]
        standing += [
            f"<code>{html.escape(str(w.kind))}</code> (the run judged): {html.escape(w.message)}"
            for w in getattr(run, "warnings", ())
        ]
        warned = (
            "<ul class='warnings' style='color:#a60'>" + "".join(f"<li class='warning'>{w}</li>" for w in standing) + "</ul>"
            if standing
            else ""
        )
        # green only when every check passed or does not apply and no warning stands
        clean = all(str(c.status) in ("passed", "not applicable") for c in self.checks) and not standing
        colour = "#b00" if not self.passed or self.errored else "#070" if clean else "#a60"
        plots = "".join(
            f"<p>{html.escape(title)}</p><img alt='{html.escape(title)}' src='data:image/png;base64,{png}'>"
            for title, png in report_figures(self.context, self.checks)
        )
        return (
            f"<div class='swarmshape-report'><p><b><span class='headline' style='color:{colour}'>"
            f"Verification of {html.escape(self.context.name)}: {html.escape(self.headline)}</span>"
            f"{f', {len(standing)} warning' + ('s' if len(standing) != 1 else '') if standing else ''}</b></p>{note}{warned}<table><tr><th>check</th><th>status</th><th>value</th>"
            f"<th>tolerance</th><th>detail</th></tr>{''.join(rows)}</table>{plots}</div>"
        )
