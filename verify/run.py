"""Walking the checks: selection, an exception as a check's ``error``, and a time budget per check.

A budget is enforced by running each check in a child process forked from this one and
terminating it when the budget runs out.  The alternative, SIGALRM raising in the main
thread, interrupts pure-Python SymPy but not a long call into C (CasADi, a ctypes
simulation, a compiler the check waits on), works only in the main thread (not in a
campaign's Dask worker), and raises at an arbitrary bytecode of the check; a forked child
is stopped whatever it runs, leaves the parent's state untouched, and a crash in C (a
segmentation fault) becomes that check's ``error`` instead of ending ``verify``.  'fork'
(not 'spawn' or 'forkserver') because the child then inherits the Context as it is, with
the compiled design, and nothing needs pickling but the finished :class:`Check` (and the
trajectory a check simulated, handed back so the next check does not simulate again).

A child dies with its parent: it asks the kernel for SIGKILL when the parent ends
(``prctl(PR_SET_PDEATHSIG)``, Linux; elsewhere a thread of the child watches the parent's
pid), so a ``verify`` killed by SIGKILL leaves no check running, and one stopped by SIGINT
or SIGTERM stops its child before it exits.  The child takes SIGTERM's default action
(``terminate`` ends it) and ignores SIGINT, which a terminal sends the whole process group.
"""

from __future__ import annotations

import ctypes
import difflib
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from swarmshape.symbolic import SwarmshapeError

from swarmshape import sim

from .checks import REGISTRY, Check, Context
from .verdict import Verdict

#: Characters of an exception's message kept in an ``error`` check's detail.
ERROR_MESSAGE_CHARS = 200


class CheckNameError(SwarmshapeError, ValueError):
    """A check named in ``only`` or ``skip`` does not exist, or together they leave no check."""


def check_names() -> list[str]:
    """The names of the registered checks, in the order they run."""
    return [name for name, _ in REGISTRY]


def select_checks(only: list[str] | None = None, skip: list[str] | None = None) -> list[tuple[str, Callable[[Context], Check]]]:
    """The registry's checks named in ``only`` (all when None), less those in ``skip``, in the registry's order.

    Raises
    ------
    CheckNameError
        Naming the unknown check, whether it came in ``only`` or ``skip``, and the valid names.
    """
    names = check_names()
    for field_name, given in (("only", only), ("skip", skip)):
        for name in given or ():
            if name not in names:
                close = difflib.get_close_matches(name, names, n=3, cutoff=0.6)
                hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
                raise CheckNameError(f"{field_name}: unknown check {name!r}{hint}; expected one of: {', '.join(names)}")
    chosen = [(n, fn) for n, fn in REGISTRY if (not only or n in only) and n not in (skip or ())]
    if not chosen:
        raise CheckNameError(f"skip: expected to leave at least one check, got only = {only or 'all'} and skip = {skip}")
    return chosen


def error_check(name: str, exc: BaseException) -> Check:
    """The ``error`` line of a check that raised ``exc``: its type and message, on one line, shortened."""
    msg = " ".join(str(exc).split())
    if len(msg) > ERROR_MESSAGE_CHARS:
        msg = msg[: ERROR_MESSAGE_CHARS - 1] + "…"
    return Check(name, Verdict.ERROR, None, None, f"the check raised {type(exc).__name__}: {msg}" if msg else type(exc).__name__)


def _guarded(ctx: Context, name: str, fn: Callable[[Context], Check]) -> Check:
    try:
        return fn(ctx)
    except Exception as exc:  # noqa: BLE001 - any failure of the check itself is its error, never verify's
        return error_check(name, exc)


def _portable(run):
    """The trajectory without its controller and gains (lambdified SymPy does not pickle); the parent has both."""
    return replace(run, controller=None, gains=None) if isinstance(run, sim.Result) else run


def _restored(ctx: Context, run):
    if isinstance(run, sim.Result) and ctx.setup is not None:
        return replace(run, controller=ctx.setup.controller, gains=ctx.setup.gains)
    return run


#: prctl(2)'s option that sets the signal a process gets when its parent ends.
_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> None:
    """End this process when ``parent`` ends: SIGKILL from the kernel (Linux), else a watching thread."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        held = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):  # no prctl: not Linux
        held = False
    if not held:

        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(0.5)
            os._exit(1)

        threading.Thread(target=watch, name="verify-parent-watch", daemon=True).start()
    if os.getppid() != parent:  # the parent ended before the request: nothing would signal it
        os._exit(1)


def _child(ctx: Context, name: str, fn: Callable[[Context], Check], send, parent: int) -> None:
    _die_with_parent(parent)
    # Ctrl-C reaches the whole process group: the parent stops this child, which must not
    # print a traceback of its own; SIGTERM (the parent's terminate) ends it at once, whatever
    # handler the parent had (the command's raises KeyboardInterrupt).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    had_run, had_sampled = ctx.run is not None, ctx.sampled_run is not None
    ctx.progress = lambda note: send.send((_NOTE, note))  # the parent keeps the last note, for a budget stop
    ctx.keep_files = lambda files: send.send((_FILES, dict(files)))  # and the files a note names
    check = _guarded(ctx, name, fn)
    run = None if had_run else ctx.run
    sampled = None if had_sampled else ctx.sampled_run
    for message in ((check, _portable(run), _portable(sampled)), (check, _portable(run), None), (check, None, None)):
        try:
            send.send(message)
            break
        except Exception:  # noqa: BLE001 - the trajectory does not pickle: send the check alone
            continue
    else:
        send.send((error_check(name, TypeError("its result cannot be sent back (does not pickle)")), None, None))
    send.close()


def _stop(proc) -> None:
    if proc.is_alive():
        proc.terminate()
        proc.join(2.0)
    if proc.is_alive():
        proc.kill()
    proc.join()


#: A message from the child that is a progress note, not the result.
_NOTE = "note"
#: A message from the child that carries files its notes name.
_FILES = "files"


def _receive(recv, deadline: float, notes: list[str], forward: Callable[[str], None] | None, files: dict[str, str] | None = None):
    """The child's result, or None when the deadline passes first; progress notes go to ``notes``
    (and ``forward``), the files they name to ``files``."""
    while True:
        left = deadline - time.perf_counter()
        if left <= 0 or not recv.poll(left):
            return None
        message = recv.recv()
        if isinstance(message[0], str) and message[0] == _FILES:
            if files is not None:
                files.update(message[1])
            continue
        if isinstance(message[0], str) and message[0] == _NOTE:
            notes.append(str(message[1]))
            if forward:
                forward(notes[-1])
            continue
        return message


def _run_budgeted(ctx: Context, name: str, fn: Callable[[Context], Check], budget: float) -> Check:
    """``fn(ctx)`` in a forked child, terminated after ``budget`` seconds (then ``inconclusive``).

    The check's progress notes (``ctx.progress``) come back as it goes: a stopped check's
    detail ends with the last one, so what it had established is not lost, and keeps the
    files those notes name (``ctx.keep_files``).
    """
    mp = multiprocessing.get_context("fork")
    recv, send = mp.Pipe(duplex=False)
    proc = mp.Process(target=_child, args=(ctx, name, fn, send, os.getpid()), name=f"verify-{name}", daemon=True)
    proc.start()
    send.close()
    notes: list[str] = []
    files: dict[str, str] = {}
    try:
        try:
            message = _receive(recv, time.perf_counter() + budget, notes, ctx.progress, files)
        except EOFError:
            proc.join(2.0)
            return Check(
                name, Verdict.ERROR, None, None, f"the check's process ended without a result (exit code {proc.exitcode})"
            )
        if message is None:
            so_far = f"; when stopped: {notes[-1]}" if notes else ""
            return Check(
                name,
                Verdict.INCONCLUSIVE,
                None,
                None,
                f"time budget: {budget:g} s ran out; stopped (raise it with --budget or budget=, or skip {name}){so_far}",
                {"files": files} if files else {},
            )
        check, run, sampled = message
        if run is not None and ctx.run is None:
            ctx.run = _restored(ctx, run)
        if sampled is not None and ctx.sampled_run is None:
            ctx.sampled_run = _restored(ctx, sampled)
        return check
    finally:
        recv.close()
        _stop(proc)


def _warm(ctx: Context) -> None:
    """Build what every child would otherwise build again (the design, its compiled backend)."""
    try:
        _ = ctx.design, ctx.backend
    except Exception:  # noqa: BLE001 - a design that does not build is each check's own error, reported there
        pass


def run_checks(
    ctx: Context,
    only: list[str] | None = None,
    progress: Callable[[str], None] | None = None,
    *,
    skip: list[str] | None = None,
    budget: float | None = None,
    done: Callable[[Check], None] | None = None,
) -> list[Check]:
    """Run the registered checks (those in ``only``, less ``skip``) in the registry's order.

    A check that raises (any :class:`Exception`) is recorded as ``error`` with the
    exception on one line, and the others still run; KeyboardInterrupt and SystemExit
    propagate.

    Parameters
    ----------
    ctx
        The design, its run and the sampling settings.
    only, skip
        Names of checks to run, and to leave out (see :func:`check_names`).
    progress
        Called with a check's name before it runs.
    budget
        Seconds per check: each check then runs in a forked child process, stopped when
        the budget runs out and recorded as ``inconclusive (time budget)``.  None: in this
        process, unbounded.
    done
        Called with each finished check (its ``seconds`` set).

    Raises
    ------
    CheckNameError
        A name in ``only`` or ``skip`` is not a check.
    """
    selected = select_checks(only, skip)
    if budget is not None:
        if not budget > 0:
            raise ValueError(f"budget: expected seconds > 0, got {budget}")
        if len(selected) > 1:
            _warm(ctx)
    out = []
    for name, fn in selected:
        if progress:
            progress(name)
        t0 = time.perf_counter()
        check = _guarded(ctx, name, fn) if budget is None else _run_budgeted(ctx, name, fn, budget)
        check.seconds = time.perf_counter() - t0
        out.append(check)
        if done:
            done(check)
    return out


def passed(checks: list[Check]) -> bool:
    """True when no check failed (warnings, inconclusive, errors and non-applicable checks do not fail a design)."""
    return not any(c.status == Verdict.FAILED for c in checks)


def errored(checks: list[Check]) -> bool:
    """True when a check raised (``error``): the verification is then incomplete."""
    return any(c.status == Verdict.ERROR for c in checks)
