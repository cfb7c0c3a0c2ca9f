"""A limit on the processor time of a definition-time symbolic step (SymPy's limits, simplification, solving).

Some steps SymPy takes at definition time have no useful bound on their work: a limit or a
simplification of a nested exponential can run for minutes.  :func:`time_limit` stops such a
step after a number of seconds by raising :class:`TimeLimitReached` inside it, and the caller
turns that into "could not decide": it falls back to its numeric test, or refuses the input
saying so.

The limit counts this process's processor time, not the wall clock, so a busy machine (a
test run on every core) does not turn a valid input into "could not decide".  The
interruption is SIGPROF (``setitimer(ITIMER_PROF)``), which stops pure-Python work, which
SymPy's is; a single long call into C is not interrupted, which is why the parser bounds the
sizes that could make one (:mod:`symbolic.expr`: degree, terms, constants within a float).
Signals reach only the main thread: elsewhere (a campaign's Dask worker) the step runs
without a limit.  Limits nest: an inner one never outlasts an outer one.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

#: Seconds a single definition-time symbolic step may take (a limit, a simplification, a
#: continuity domain) before it counts as not decided.
STEP_SECONDS = 5.0


class TimeLimitReached(BaseException):
    """A step ran past its :func:`time_limit`.

    A ``BaseException`` so that SymPy's own ``except Exception`` handlers, which would read it
    as "this method failed, try the next one", let it through.
    """


_deadlines: list[float] = []


def _raise(signum: int, frame: object) -> None:
    raise TimeLimitReached


@contextmanager
def time_limit(seconds: float = STEP_SECONDS) -> Iterator[None]:
    """Raise :class:`TimeLimitReached` in the block once it has used ``seconds`` of processor time.

    Parameters
    ----------
    seconds
        The limit; an enclosing limit that ends sooner wins.

    Notes
    -----
    In a thread other than the main one, and when another SIGPROF handler is installed (a
    profiler), the block runs without a limit.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGPROF)
    if previous not in (signal.SIG_DFL, signal.SIG_IGN, None, _raise):
        yield
        return
    now = time.process_time()
    deadline = min([now + seconds, *_deadlines])
    _deadlines.append(deadline)
    signal.signal(signal.SIGPROF, _raise)
    try:
        signal.setitimer(signal.ITIMER_PROF, max(deadline - now, 1e-3))
        yield
    finally:
        signal.setitimer(signal.ITIMER_PROF, 0)
        _deadlines.pop()
        if _deadlines:  # the enclosing limit again
            signal.setitimer(signal.ITIMER_PROF, max(_deadlines[-1] - time.process_time(), 1e-3))
        else:
            signal.signal(signal.SIGPROF, previous)


def within(seconds: float, fn, *args, default=None, **kwargs):
    """``fn(*args, **kwargs)``, or ``default`` when it runs past ``seconds`` (:func:`time_limit`)."""
    try:
        with time_limit(seconds):
            return fn(*args, **kwargs)
    except TimeLimitReached:
        return default


def remaining() -> float:
    """Processor seconds left of the innermost limit (inf when there is none)."""
    return _deadlines[-1] - time.process_time() if _deadlines else math.inf


class Budget:
    """Processor seconds that a repeated step (one evaluation in mpmath after another) may
    spend over its life; each use runs under :func:`time_limit` with what is left."""

    def __init__(self, seconds: float) -> None:
        self.left = seconds

    def run(self, fn, *args, default=None):
        """``fn(*args)``, or ``default`` once the budget is spent (by this call or earlier ones)."""
        if self.left <= 0:
            return default
        start = time.process_time()
        try:
            with time_limit(self.left):
                return fn(*args)
        except TimeLimitReached:
            if remaining() <= 0:  # an enclosing step's limit: that step stops
                raise
            return default
        finally:
            self.left -= time.process_time() - start
