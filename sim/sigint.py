"""SIGINT held back over work that must not be cut: a run's integration and metrics
(:func:`sim.simulate`), and the writing of its files (:func:`sim.output.save`)."""

from __future__ import annotations

import signal
import threading


class HeldSigint:
    """While entered, a SIGINT sets ``hit`` instead of raising; a second one raises
    KeyboardInterrupt once ``second_passes`` is True (an animation can take a while).

    Held even where SIGINT was ignored (a job that a shell without job control started in the
    background).  In the main thread only: signal handlers cannot be set elsewhere, and there
    nothing is held.
    """

    def __init__(self, *, second_passes: bool = True) -> None:
        self.hit = False
        self.second_passes = second_passes
        self._entered = False
        self._previous = None

    def __enter__(self) -> HeldSigint:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
            self._entered = True
        return self

    def _handle(self, signum, frame) -> None:
        if self.hit and self.second_passes:
            raise KeyboardInterrupt
        self.hit = True

    def __exit__(self, *exc: object) -> None:
        if self._entered:
            # None: the handler before was not set from Python; the default is the nearest to it
            signal.signal(signal.SIGINT, signal.SIG_DFL if self._previous is None else self._previous)
            self._entered = False
