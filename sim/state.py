"""The simulator's shared vocabulary: run statuses and the layout of the flat state.

A leaf module (it imports nothing of the project), so the integrators, the right-hand
side adapters, the output writer, campaigns and the CLI all name the same things.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

#: The step floor ``simulation.min_step`` is a condition that must persist: a run stops when
#: its step has been below the floor for this many attempts in a row (every method; scipy's
#: dopri5, whose rejected attempts are not seen, in accepted steps), or when t + h/10 = t.
#: Passing a jump of f (a pair crossing r, a robot crossing f_l = 0) can take a step below
#: the floor for a few attempts: 12 robots outside a superellipse at rtol 1e-10 dip below
#: 1e-12 s for at most 21 attempts in a row (325 in all, atol 1e-9) and complete; a step held
#: below the floor by a rate the floor cannot resolve stays there.
FLOOR_ATTEMPTS = 100


class Status(StrEnum):
    """How a run ended.  A :class:`~enum.StrEnum`: it compares equal to, and writes to JSON and
    parquet as, its lower-case name (``"ok"``, ...)."""

    OK = "ok"  #: the run reached its duration
    DIVERGED = "diverged"  #: the state or the step size left the finite world
    FAILED = "failed"  #: a budget ran out or the right-hand side raised
    INTERRUPTED = "interrupted"  #: SIGINT; what was saved is kept


@dataclass(frozen=True, kw_only=True)
class StateLayout:
    """The flat state ``y = [X, V, H]`` of N robots in n dimensions with p parameters.

    ``X`` (N, n) positions x_i, ``V`` (N, n) velocities ẋ_i, ``H`` (N, p) estimates θ̂_i,
    each stored row-major one after the other.  The views returned share memory with
    ``y``; a leading batch axis (samples) is kept.
    """

    N: int
    n: int
    p: int

    @property
    def size(self) -> int:
        """Length of y: N (2n + p)."""
        return self.N * (2 * self.n + self.p)

    @property
    def per_robot(self) -> int:
        """Components of one robot: 2n + p."""
        return 2 * self.n + self.p

    def slices(self) -> tuple[slice, slice, slice]:
        """The slices of X, V and H in y."""
        Nn = self.N * self.n
        return slice(0, Nn), slice(Nn, 2 * Nn), slice(2 * Nn, self.size)

    def split(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views (X, V, H) of y, shape (..., N, n), (..., N, n), (..., N, p)."""
        lead = y.shape[:-1]
        sx, sv, sh = self.slices()
        return (
            y[..., sx].reshape(*lead, self.N, self.n),
            y[..., sv].reshape(*lead, self.N, self.n),
            y[..., sh].reshape(*lead, self.N, self.p),
        )

    def join(self, X: np.ndarray, V: np.ndarray, H: np.ndarray) -> np.ndarray:
        """The flat state of (X, V, H)."""
        return np.concatenate([np.asarray(X, float).ravel(), np.asarray(V, float).ravel(), np.asarray(H, float).ravel()])

    def per_robot_sq_norm(self, e: np.ndarray) -> np.ndarray:
        """Σ of e² over each robot's 2n + p components: (N,)."""
        X, V, H = self.split(e)
        return (X**2).sum(-1) + (V**2).sum(-1) + (H**2).sum(-1)
