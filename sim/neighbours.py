"""Neighbour lists from a KD-tree, reused while they are provably exact.

Only pairs closer than r interact: for ‖x_i − x_j‖ ≥ r, g_ij = r² − ‖Δx_ij‖² ≤ 0 (8), so
max(0, g_ij) = 0 and H(g_ij) = 0, and the pair's force (12) and its time derivative
vanish.  The list holds every ordered pair closer than r_N at the positions X⁰ where it
was built.

Why it may be reused: let δ = max_k ‖x_k − x_k⁰‖ be the largest displacement since the
build.  For a pair (i, j) not in the list, ‖x_i⁰ − x_j⁰‖ ≥ r_N, and by the triangle
inequality ‖x_i − x_j‖ ≥ ‖x_i⁰ − x_j⁰‖ − ‖x_i − x_i⁰‖ − ‖x_j − x_j⁰‖ ≥ r_N − 2δ.  While
δ < (r_N − r)/2 this is > r: every pair missing from the list is farther apart than r
and contributes exactly zero.  The list is therefore exact, not approximate, until some
robot has moved (r_N − r)/2; then it is rebuilt (the check runs at every evaluation of
the right-hand side, inside the compiled code).  Here r_N is the list's radius
(``simulation.list_radius``, by default min(r_N, 1.25 r) of the paper's r_N: see
:func:`sim.setup.list_radius`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class NeighbourList:
    """Ordered neighbour pairs within ``rN``, exact for the pair force of range ``r``."""

    r: float
    rN: float

    def __post_init__(self) -> None:
        if not 0 < self.r < self.rN:
            raise ValueError(f"neighbours: expected 0 < r < rN, got r = {self.r}, rN = {self.rN}")

    @property
    def max_displacement(self) -> float:
        """(r_N − r)/2: the list stays exact while every robot has moved less than this."""
        return (self.rN - self.r) / 2

    def __call__(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ordered pairs (pi, pj), both (i, j) and (j, i), with ‖x_i − x_j‖ < r_N."""
        pairs = cKDTree(X).query_pairs(self.rN, output_type="ndarray")
        if pairs.size == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        pi, pj = both_orders(pairs)
        # Grouped by robot, so the driver accumulates Δρ_i into one place at a time.
        order = np.lexsort((pj, pi))
        return pi[order], pj[order]


def spatial_order(X: np.ndarray, cell: float) -> np.ndarray:
    """A permutation putting robots in Morton (Z-curve) order of cells of size ``cell``.

    Robots that are neighbours in space then sit near each other in memory, so the pair
    loop reads X[j] from cache: measured 1.15x and 1.45x fewer ns per robot and
    evaluation than a random order at N = 10,000 and 100,000.
    """
    N, n = X.shape
    if N == 0:
        return np.zeros(0, dtype=np.int64)
    c = np.floor((X - X.min(axis=0)) / cell).astype(np.int64)
    bits = 63 // n
    c = np.minimum(c, (1 << bits) - 1)
    code = np.zeros(N, dtype=np.int64)
    for b in range(bits):
        for d in range(n):
            code |= ((c[:, d] >> b) & 1) << (b * n + d)
    return np.argsort(code, kind="stable")


def both_orders(pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ordered pairs (pi, pj) listing each unordered pair (P, 2) as (i, j) and (j, i)."""
    pi = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
    pj = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int64)
    return pi, pj


def pairs_within(X: np.ndarray, radius: float) -> np.ndarray:
    """Unordered pairs (P, 2) closer than ``radius`` (for metrics)."""
    return cKDTree(X).query_pairs(radius, output_type="ndarray").reshape(-1, 2)


def min_pair_distance(X: np.ndarray) -> float:
    """Smallest distance between two robots (inf for one robot)."""
    if len(X) < 2:
        return float("inf")
    d, _ = cKDTree(X).query(X, k=2)
    return float(np.min(d[:, 1]))
