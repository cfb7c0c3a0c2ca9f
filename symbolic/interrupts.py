"""The signals that interrupt a command (SIGINT, SIGTERM) and what they make of it.

SIGTERM (what ``timeout``, systemd and Slurm send) is handled as SIGINT: both raise
:class:`Interrupted`, a ``KeyboardInterrupt`` that carries the signal's number, and a
command ends with :func:`exit_status`, 128 plus that number (130, 143) as a shell reports it.
:func:`deferred` holds both while a set of files is swapped into place (:mod:`symbolic.files`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator

#: The signals that interrupt a command: a terminal's Ctrl-C, and what ``timeout``, systemd and Slurm send.
INTERRUPTS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The KeyboardInterrupt of a SIGINT or a SIGTERM, with the signal's number in ``signum``."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def exit_status(interrupt: BaseException | int) -> int:
    """The exit status of a command an interrupt ended: 128 plus the signal's number.

    Parameters
    ----------
    interrupt
        A KeyboardInterrupt (an :class:`Interrupted` names its signal; any other is SIGINT's)
        or a signal's number.

    Returns
    -------
    int
        130 for SIGINT, 143 for SIGTERM: what a shell reports of a process the signal ended.
    """
    signum = interrupt if isinstance(interrupt, int) else getattr(interrupt, "signum", signal.SIGINT)
    return 128 + int(signum)


def raise_interrupted(signum: int, frame: object) -> None:
    """A signal handler that raises :class:`Interrupted` (SIGTERM as SIGINT's KeyboardInterrupt)."""
    raise Interrupted(signum)


def in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """SIGTERM raises :class:`Interrupted` in the block where it would end the process at once
    (its default action), so that the block cleans up; the process then ends as by SIGTERM.
    A SIGTERM someone handles or ignores is left to them."""
    if not in_main_thread() or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, raise_interrupted)
    try:
        yield
    except Interrupted as exc:
        if exc.signum != signal.SIGTERM:
            raise
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)  # the end the signal would have given, its cleanup done
        raise
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """SIGINT and SIGTERM held over the block and delivered again to their own handlers after it."""
    if not in_main_thread():
        yield
        return
    came: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: came.append(signum)) for s in INTERRUPTS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        if came:
            signal.raise_signal(came[0])


# ----------------------------------------------------------------------------- sets of files
