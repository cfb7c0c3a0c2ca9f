"""The SIGINT hold of a run and of its files (sim/sigint.py); the runs themselves are
interrupted in test_sim.py (test_sigint_*)."""

from __future__ import annotations

import os
import signal
import threading

import pytest
from swarmshape.sim.sigint import HeldSigint


def _interrupt() -> None:
    os.kill(os.getpid(), signal.SIGINT)


def test_the_first_sigint_is_held_and_a_second_passes_once_allowed():
    before = signal.getsignal(signal.SIGINT)
    with HeldSigint(second_passes=False) as held:
        _interrupt()
        _interrupt()  # still held: the integration has not ended
        assert held.hit
        held.second_passes = True
        with pytest.raises(KeyboardInterrupt):
            _interrupt()
    assert signal.getsignal(signal.SIGINT) is before


def test_nothing_is_held_outside_the_main_thread():
    seen = []

    def work() -> None:
        with HeldSigint() as held:
            seen.append((held.hit, signal.getsignal(signal.SIGINT)))

    before = signal.getsignal(signal.SIGINT)
    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert seen == [(False, before)]
