"""swarmshape's verification: does the paper's stability argument apply to a design?

Sits on top of the other layers (it runs ``sim`` for the trajectory checks).  Checks are
small named functions in :data:`verify.checks.REGISTRY`, each returning a :class:`Check`
with a :class:`Verdict`; :func:`run_checks` walks them (an exception becomes that check's
``error``; with a time budget each runs in a child process) and :func:`write_report`
writes ``report.json``, ``report.md`` and ``report.html``.
"""

from .checks import REGISTRY, TRAJECTORY_DURATION, TRAJECTORY_OUTPUT_STEP, Check, Context, trajectory_setup
from .outcome import EXIT_CHECK_ERROR, Report
from .report import headline, markdown_table, moving_region_note, write_report
from .run import CheckNameError, check_names, errored, passed, run_checks, select_checks
from .verdict import Verdict

__all__ = [
    "EXIT_CHECK_ERROR",
    "REGISTRY",
    "TRAJECTORY_DURATION",
    "TRAJECTORY_OUTPUT_STEP",
    "Check",
    "CheckNameError",
    "Context",
    "Report",
    "Verdict",
    "check_names",
    "errored",
    "headline",
    "markdown_table",
    "moving_region_note",
    "passed",
    "run_checks",
    "select_checks",
    "trajectory_setup",
    "write_report",
]
