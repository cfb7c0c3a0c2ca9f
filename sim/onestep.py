"""The step loop of the one-step methods stepped in Python, behind scipy's ``ode`` interface.

:class:`OdeStepper` is what :class:`sim.multirate.MultirateDopri5` and
:class:`sim.rosenbrock.Rosenbrock` share: landing on each output time, the step-size
bookkeeping, the initial step and the step floor of ``simulation.min_step``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from swarmshape.codegen import CStatus

from .state import FLOOR_ATTEMPTS


class OdeStepper:
    """The part of :class:`scipy.integrate.ode`'s interface that :func:`sim.simulate`
    uses (``set_solout``, ``set_initial_value``, ``integrate``, ``get_return_code``,
    ``successful``, ``t``, ``y``) over a one-step method, so that the method could
    replace scipy's: the step loop, its landing on T and its step-size bookkeeping.

    A subclass sets ``f``, ``rtol``, ``atol``, ``min_step`` and calls :meth:`_reset`,
    and gives :meth:`_attempt` (one try of a step of size H: accepted or not, and the
    next step size; a failure sets ``_code`` < 0) and :meth:`_accept` (the tried step
    becomes the state).  ``f0`` is f(t, y) once the first ``integrate`` has started.
    """

    f: Callable
    rtol: float
    atol: float
    min_step: float
    order = 5  # of the step's error estimate's propagated solution, for the initial step

    def _reset(self, size: int) -> None:
        self._solout: Callable | None = None
        self._code = 1
        self.t = 0.0
        self.y = np.zeros(size)
        self.f0: np.ndarray | None = None
        self._h = 0.0
        self.steps = self.rejected = 0
        self.floor_run = self.floor_steps = 0

    def _floor(self, t: float, h: float) -> bool:
        """True when an attempt of a step h at t ends the run: ``ss_floor_attempt`` of
        ``sim/c/ss_refine.c`` (:data:`sim.state.FLOOR_ATTEMPTS` attempts in a row below
        ``min_step``, or t + h/10 = t), counting in :attr:`floor_run` and :attr:`floor_steps`."""
        if 0.1 * h <= np.finfo(float).eps * abs(t):
            return True
        if h >= self.min_step:
            self.floor_run = 0
            return False
        self.floor_steps += 1
        self.floor_run += 1
        return self.floor_run >= FLOOR_ATTEMPTS

    def set_solout(self, fn: Callable[[float, np.ndarray], int]) -> None:
        self._solout = fn

    def set_initial_value(self, y: np.ndarray, t: float):
        self.y, self.t = np.array(y, dtype=float), float(t)
        self.f0, self._h = None, 0.0
        self.floor_run = 0
        return self

    def get_return_code(self) -> int:
        return self._code

    def successful(self) -> bool:
        return self._code > 0

    def _attempt(self, H: float, after_reject: bool) -> tuple[bool, float]:
        raise NotImplementedError

    def _accept(self, H: float, h_next: float) -> float:
        """Make the tried step the state at the new ``t`` (``steps`` already counts it); the next step size."""
        raise NotImplementedError

    def _rejected(self) -> None:
        """After a rejected try (a hook)."""

    def integrate(self, T: float) -> np.ndarray:
        """Advance to exactly T (the last step is cut short to land there)."""
        self._code = 1
        if self.t >= T:
            return self.y
        if self.f0 is None:
            self.f0 = self.f(self.t, self.y)
            self._h = self._initial_step(T)
        after_reject = False
        while self.t < T:
            # As DOPRI5: a step that would end just short of T is stretched to T, never
            # leaving a sliver of a step behind.
            H = T - self.t if self.t + 1.01 * self._h >= T else self._h
            # a step cut short to land on T is not a collapse of the step size
            if H != T - self.t and self._floor(self.t, H):
                self._code = -CStatus.STEP_TOO_SMALL
                return self.y
            ok, h_next = self._attempt(H, after_reject)
            if self._code < 0:
                return self.y
            if not ok:
                self.rejected += 1
                after_reject = True
                self._h = h_next
                self._rejected()
                continue
            self.t = T if H == T - self.t else self.t + H
            self.steps += 1
            h_next = self._accept(H, h_next)
            if H == self._h or h_next < self._h:  # a step cut to land on T keeps its proposal
                self._h = h_next
            after_reject = False
            if self._solout is not None and self._solout(self.t, self.y) == -1:
                self._code = 2
                return self.y
            if self._code < 0:
                return self.y
        return self.y

    def _initial_step(self, T: float) -> float:
        # Hairer, Nørsett & Wanner, Section II.4 (as DOPRI5's HINIT), with the method's order.
        sc = self.atol + self.rtol * np.abs(self.y)
        d0 = math.sqrt(np.mean((self.y / sc) ** 2))
        d1 = math.sqrt(np.mean((self.f0 / sc) ** 2))
        h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
        h0 = min(h0, T - self.t)
        if not math.isfinite(h0):
            return min(1e-6, T - self.t)
        f1 = self.f(self.t + h0, self.y + h0 * self.f0)
        d2 = math.sqrt(np.mean(((f1 - self.f0) / sc) ** 2)) / h0
        h1 = max(1e-6, h0 * 1e-3) if not max(d1, d2) > 1e-15 else (0.01 / max(d1, d2)) ** (1.0 / self.order)
        return min(100 * h0, h1, T - self.t)
