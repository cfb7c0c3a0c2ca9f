"""SIGINT and SIGTERM held back over work that must not be cut: a run's integration and metrics
(:func:`sim.simulate`), and the writing of its files (:func:`sim.output.save`).

SIGTERM (what ``timeout``, systemd and batch schedulers send) is held as SIGINT is: the run
stops at its next step with what it saved, and its files are written whole.
"""

from __future__ import annotations

import signal
import threading

from swarmshape.symbolic.interrupts import INTERRUPTS, Interrupted


class HeldSigint:
    """While entered, a SIGINT or SIGTERM sets ``hit`` (and ``signum``, the first one's number)
    instead of raising; a second one raises :class:`~swarmshape.symbolic.interrupts.Interrupted`
    (a KeyboardInterrupt) once ``second_passes`` is True (an animation can take a while).

    Held even where SIGINT was ignored (a job that a shell without job control started in the
    background).  In the main thread only: signal handlers cannot be set elsewhere, and there
    nothing is held.
    """

    def __init__(self, *, second_passes: bool = True) -> None:
        self.hit = False
        self.signum: int | None = None
        self.second_passes = second_passes
        self._previous: dict[int, object] = {}

    @property
    def name(self) -> str:
        """The held signal's name, ``SIGINT`` or ``SIGTERM`` (``SIGINT`` when none came)."""
        return signal.Signals(self.signum or signal.SIGINT).name

    def __enter__(self) -> HeldSigint:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in INTERRUPTS}
        return self

    def _handle(self, signum, frame) -> None:
        if self.hit and self.second_passes:
            raise Interrupted(signum)
        if not self.hit:
            self.signum = signum
        self.hit = True

    def __exit__(self, *exc: object) -> None:
        # None: the handler before was not set from Python; the default is the nearest to it
        for s, previous in self._previous.items():
            signal.signal(s, signal.SIG_DFL if previous is None else previous)
        self._previous = {}

    def raise_held(self) -> None:
        """Raise the held interrupt (:class:`~swarmshape.symbolic.interrupts.Interrupted`), if one came."""
        if self.hit:
            raise Interrupted(self.signum or signal.SIGINT)
