"""A stabilised explicit method for the stiff stretches: RKC with the whole step in C.

Why.  Once the explosive start of a run from outside the region is over, its closed loop
(1), (20), (21) is stiff with a spectrum on the negative real axis: at paper-circle-outside's
states from t = 0.1 s to 20 s, ρ(J) is 4.3–4.5·10⁴ 1/s and every eigenvalue of modulus
above 0.1 ρ is real (``benchmarks/diag_stiffness.py --part spectra``; a one-off look at
all of them found no imaginary part above 103 1/s).  DOPRI5 is held there by its stability
boundary (h ≤ 3.3/ρ ≈ 7.5·10⁻⁵ s), not by accuracy, and spends three quarters of that
run's 2.5 million evaluations in it.  The Runge–Kutta–Chebyshev method (Sommeijer,
Shampine and Verwer, J. Comput. Appl. Math. 88 (1998) 315–326; their ``rkc.f``) is
explicit, needs no Jacobian and no linear algebra, and its m stages are stable on the
negative real axis up to ≈ 0.65 m²: the stage count grows like √(hρ), so a step h costs
about √(1.54 h ρ) evaluations instead of h ρ / 3.3 · 6.  A real spectrum is exactly its
case; complex eigenvalues with large imaginary parts (the explosive start: 10⁶ 1/s
pairs) are not, and there DOPRI5 stays.  ``sim/c/ss_rkc.c`` says how it differs from
``rkc.f`` (steps not cut at output times, cubic Hermite output).

The error norm is rkc.f's root mean square over all components, which is DOPRI5's, so
that a run handed from one to the other is held to one tolerance.  Holding every robot
on its own instead, as :mod:`sim.multirate` does, costs more: paper-circle-outside
(T = 20 s, ``auto``) takes 1.52 million evaluations and 31.7 s against 1.28 million and
22.1 s (measured back to back), and over windows of its stiff phase the root-mean-square RKC's worst robot is
2.7–4.5 tolerances against DOPRI5's 1.5–14 (a Python prototype, one run each).

:class:`CompiledRKC` is ``simulation.method = "rkc"``.  :class:`AutoStepper` is what
``"auto"`` runs below :data:`sim.setup.AUTO_MULTIRATE` robots: DOPRI5, handed over to
RKC when dopri5.f's stiffness test fires (15 consecutive steps with h λ > 3.25, tested
from every thousandth accepted step on), and back at an output time when RKC took no step beyond DOPRI5's
stability boundary (h ρ ≤ 3.3) in an interval.  A run that never becomes stiff is
DOPRI5's, bit for bit.
"""

from __future__ import annotations

import numpy as np
from swarmshape.codegen import CStatus

from .dopri5 import DOPRI5_STEP, RKC_STEP, CompiledDopri5
from .rhs import FlatRHS


class CompiledRKC(CompiledDopri5):
    """RKC over a compiled :class:`sim.rhs.FlatRHS`, the whole step in C (``ss_rkc``).

    The parameters, counters and :meth:`advance` are :class:`sim.dopri5.CompiledDopri5`'s,
    ``rtol`` and ``atol`` in DOPRI5's norm.  :attr:`stages` counts the
    stages of every attempted step, :attr:`rho_estimates` the power iterations.
    """

    STEP = RKC_STEP

    @property
    def stages(self) -> int:
        return int(self._ip[self.IP["stages"]])

    @property
    def rho_estimates(self) -> int:
        return int(self._ip[self.IP["rho_count"]])

    def set_initial_value(self, y: np.ndarray, t: float, first_step: float = 0.0) -> CompiledRKC:
        """Start at (t, y): f, ρ and (``first_step`` 0) the first step are computed on the first call."""
        super().set_initial_value(y, t, first_step)
        self._K[:] = 0.0  # the power iteration starts from f(t, y)
        self._dp[self.DP["err_old"]] = self._dp[self.DP["h_old"]] = 0.0
        self._ip[self.IP["rho_age"]] = -1
        return self


class AutoStepper(CompiledRKC):
    """DOPRI5 that hands a stiff stretch over to RKC and takes it back (``method = "auto"``).

    One set of state arrays, two C steps (``ss_dopri5``, ``ss_rkc``).  RKC takes over when
    DOPRI5's stiffness test fires: the C step returns after that step
    (``ip[PAUSE_STIFF]``), so the hand-over is at the step's end whatever the output
    times, or, when the step holds the output time, at its start.  DOPRI5 takes the run
    back at an output time when none of RKC's accepted steps since the last output time
    or hand-over went beyond DOPRI5's stability boundary (h ρ > 3.3), and at once when
    RKC's step collapses (below ``min_step``, or a non-finite error estimate).  A hand-over
    restarts the new method from the last accepted state with its own initial step.
    :attr:`switches` counts hand-overs (:attr:`switch_times`: the times they restarted
    from), :attr:`rkc_steps` the steps RKC accepted.
    """

    def __init__(self, flat: FlatRHS, **kwargs) -> None:
        super().__init__(flat, **kwargs)
        self._dopri5 = flat.backend.c_function(DOPRI5_STEP)
        self._rkc = self._fn
        self._fn = self._dopri5
        self.switches = 0
        self.switch_times: list[float] = []  # where each hand-over restarted the run (s)
        self.rkc_steps = 0
        self._mark = (0, 0, 0)

    @property
    def on_rkc(self) -> bool:
        return self._fn is self._rkc

    def set_initial_value(self, y: np.ndarray, t: float, first_step: float = 0.0) -> AutoStepper:
        super().set_initial_value(y, t, first_step)
        self._ip[self.IP["pause_stiff"]] = 1
        self._set_mark()
        return self

    def _set_mark(self) -> None:
        # what the choice at the next output time compares with: the stiffness count, RKC's
        # steps beyond DOPRI5's boundary and the accepted steps, at the last output time
        # or hand-over
        self._mark = (self.stiff, int(self._ip[self.IP["rkc_stiff"]]), self.accepted)

    def advance(self, T: float) -> int:
        while True:
            on_rkc, accepted = self.on_rkc, self.accepted
            status = super().advance(T)
            if on_rkc:
                self.rkc_steps += self.accepted - accepted
                if status in (CStatus.STEP_TOO_SMALL, CStatus.REFINE_NONFINITE):
                    # RKC's error estimate across a jump of the right-hand side (a pair
                    # reaching r, a robot crossing f = 0: Δρ̇ and Δξ̇ jump with H(g), H(f))
                    # is 0.4 h times the jump, DOPRI5's about a hundredth of that, and its
                    # power iteration's quotients straddle the jump: where RKC's step
                    # collapses, DOPRI5 goes on from the last accepted state.
                    self._hand_over(self._dopri5)
                    continue
            elif status == CStatus.PAUSE and self.stiff > self._mark[0]:
                # the C paused after the step in which the stiffness test fired
                # (ip[PAUSE_STIFF]): RKC goes on from that step's end
                self._hand_over(self._rkc)
                continue
            break
        if status == CStatus.OK and T < self._dp[self.DP["tend"]]:  # T reached: the method of the next interval
            if self.on_rkc:
                beyond = int(self._ip[self.IP["rkc_stiff"]])
                if beyond == self._mark[1] and self.accepted > self._mark[2]:
                    self._hand_over(self._dopri5)
            elif self.stiff > self._mark[0]:  # it fired in the step that holds T
                self._hand_over(self._rkc)
            self._set_mark()
        return status

    def _hand_over(self, fn) -> None:
        dp, ip = self._dp, self._ip
        for name in ("pending", "fsal", "reject", "stage", "iasti", "nonsti", "floor_run"):
            ip[self.IP[name]] = 0
        ip[self.IP["rho_age"]] = -1
        dp[self.DP["h"]] = 0.0  # the new method's own initial step
        dp[self.DP["facold"]] = 1e-4
        dp[self.DP["err_old"]] = dp[self.DP["h_old"]] = 0.0
        self._K[:] = 0.0
        self._fn = fn
        self.switches += 1
        self.switch_times.append(self.t)
        self._set_mark()
