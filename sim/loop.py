"""The robot a controller runs on: its loop rate, actuator limit, neighbour slots and data age.

A :class:`Loop` is the scenario's ``[controller] rate``, ``[controller] neighbours``,
``[controller] neighbour_delay`` and ``[robots] max_force``.  The continuous closed loop
(1), (13)–(21) knows none of them; sampled control (``simulation.control = "sampled"``)
evaluates the controller every 1/rate with u held between samples, saturated to
``max_force``, from at most K neighbours whose data are ``neighbour_delay`` old, as the
exported ``NAME_step`` does on a robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Largest rate a scenario may ask for, Hz (one sample per 0.1 µs).
MAX_RATE = 1e7
#: Most neighbour slots a scenario (and the export) may ask for.
MAX_SLOTS = 10_000


@dataclass(frozen=True, kw_only=True)
class Loop:
    """The robot's control loop (module docstring).

    Attributes
    ----------
    rate
        The loop rate, Hz, or ``None`` (continuous control only).
    max_force
        The actuator limit, N: one number bounds the norm ‖u_i‖, ``n`` numbers bound each
        axis |u_i,k|; ``None``: no limit.
    neighbours
        K, the neighbour slots of one call: the K nearest robots within r_N are passed;
        ``None``: :func:`packing_slots` of the design.
    neighbour_delay
        The age of the neighbours' positions and velocities, s (0: current).
    """

    rate: float | None = None
    max_force: float | tuple[float, ...] | None = None
    neighbours: int | None = None
    neighbour_delay: float = 0.0

    @property
    def period(self) -> float | None:
        """The sampling period 1/rate, s."""
        return None if self.rate is None else 1.0 / self.rate

    def slots(self, r: float, rN: float, n: int) -> int:
        """K: :attr:`neighbours`, or by default :func:`packing_slots`."""
        return self.neighbours if self.neighbours is not None else packing_slots(r, rN, n)

    def saturate(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """u clipped to :attr:`max_force` (rows are robots) and which rows were clipped.

        One number scales a row whose norm exceeds it back to the limit (the direction
        kept); ``n`` numbers clip each axis.
        """
        u = np.asarray(u, dtype=float)
        if self.max_force is None:
            return u, np.zeros(u.shape[0], dtype=bool)
        if isinstance(self.max_force, tuple) and len(self.max_force) > 1:
            limit = np.asarray(self.max_force, dtype=float)
            clipped = np.clip(u, -limit, limit)
            return clipped, np.any(np.abs(u) > limit, axis=1)
        limit = float(self.max_force[0] if isinstance(self.max_force, tuple) else self.max_force)
        norm = np.linalg.norm(u, axis=1)
        over = norm > limit
        scale = np.where(over, limit / np.where(over, norm, 1.0), 1.0)
        return u * scale[:, None], over


#: Nearest-neighbour lattices with unit spacing: the densest packing of robots kept r apart.
_LATTICES = {
    1: np.array([[1.0]]),
    2: np.array([[1.0, 0.0], [0.5, math.sqrt(3) / 2]]),  # hexagonal
    3: np.array([[1.0, 1.0, 0.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]) / math.sqrt(2),  # face-centred cubic
}


def packing_slots(r: float, rN: float, n: int) -> int:
    """The most robots within r_N of one robot when no two are closer than r.

    Counted on the densest lattice of spacing r (hexagonal in 2D, face-centred cubic in 3D):
    points at distance ≤ r_N, the robot itself left out (18 in 2D and 54 in 3D at r_N = 2r,
    the paper's).  A swarm kept r apart never has more; a start closer than r can.
    """
    basis = _LATTICES[n] * r
    reach = math.ceil(rN / r * 2) + 1
    grid = np.stack(np.meshgrid(*[np.arange(-reach, reach + 1)] * n, indexing="ij"), axis=-1).reshape(-1, n)
    d = np.linalg.norm(grid @ basis, axis=1)
    return int(np.count_nonzero((d > 0) & (d <= rN * (1 + 1e-9))))
