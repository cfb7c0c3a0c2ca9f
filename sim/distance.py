"""How far robots are outside the region: an upper bound of the distance, exact near the boundary.

Used by the run's warnings (sim/diagnose.py), the certificate's observed distance
(sim/certified.py), verify's steady state and ``swarmshape simulate``'s start check.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree
from swarmshape.symbolic import Controller, Region, geometry
from swarmshape.symbolic.checks import region_values


def world_scale(controller: Controller, t: float) -> float:
    """s(t) = |det A(t)|^(-1/n): the world region is s(t) times the body region (33), and a
    body length s(t) times a world one's (A = Rᵀ/s is a similarity)."""
    return abs(float(np.linalg.det(controller.motion.body_map_at(t)))) ** (-1.0 / controller.dimension)


def distance_outside(controller: Controller, t: float, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """max_l f_l of each robot and its distance outside the region at time t (world positions).

    :func:`body_distance` in the body frame z = A(t)(x − x_o(t)) (33), times
    :func:`world_scale` s(t): A = Rᵀ/s is a similarity, so world lengths are s times the body's.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        max_l f_l (N,) and the distances (N,), m.
    """
    A = controller.motion.body_map_at(t)
    fmax, dist = body_distance(controller.region, (X - controller.path.at(t)[0]) @ A.T)
    return fmax, dist * world_scale(controller, t)


def body_distance(region: Region, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """max_l f_l of each body position and its distance outside the region, in the body frame.

    0 inside (every f_l ≤ 0).  Outside, an upper bound of the distance, exact where the
    gradient points at the nearest point (a circle) and within a grid step of it elsewhere:
    the least of two lengths to a point of the region, each found by bisection along a line
    (50 halvings),
    - along −∇f_l of the objective that gives the first-order estimate max_l f_l/|∇f_l| (2)
      (∇ by central differences), doubling from that estimate, when that line reaches the region;
    - along the segment to the nearest of the region's grid points (:func:`region_points`),
      which always does.

    Batched: positions of many robots and times at once (the certificate's observed distance).
    """
    Z = np.asarray(Z, dtype=float)
    values = region_values(region)
    h = 1e-6 * max(1.0, geometry(region).bounding_radius)
    with np.errstate(all="ignore"):
        f = values(Z)
        grads = [(values(Z + h * e) - values(Z - h * e)) / (2 * h) for e in np.eye(Z.shape[1])]
    G = np.stack(grads, axis=-1)  # (N, m, n): ∇_z f_l as rows
    norm = np.maximum(np.linalg.norm(G, axis=-1), 1e-300)
    first = np.where(f > 0, f / norm, 0.0)
    dist = np.max(first, axis=1)
    out = np.flatnonzero((dist > 0) & np.all(np.isfinite(f), axis=1))
    if not len(out):
        return np.max(f, axis=1), dist
    Zo = Z[out]

    def inside(z: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            return np.all(values(z) <= 0, axis=1)

    def bisect(u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """A length along the unit rows u from Zo to a point inside, between lo (outside) and hi (inside)."""
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            ins = inside(Zo - mid[:, None] * u)
            lo, hi = np.where(ins, lo, mid), np.where(ins, mid, hi)
        return hi

    # f_l/|∇f_l| is first order: where ∇f_l vanishes on the boundary it is far off ((‖x‖² − 1)³
    # reads a third of the distance, 13.4 mm for 40.9 mm), and where the descent line
    # misses the region (a robot in an annulus sector's hole: 6.68 m for 0.93 m) it is
    # no bound at all: it is never the answer.
    l = np.argmax(first[out], axis=1)
    u = G[out, l] / norm[out, l][:, None]
    lo, hi = np.zeros(len(out)), dist[out].copy()
    # a gradient that vanishes (a robot at the centre of a disk's hole) gives 1e300 and overflows:
    # that line finds nothing, and the segment below answers
    with np.errstate(over="ignore", invalid="ignore"):
        found = inside(Zo - hi[:, None] * u)
        for _ in range(30):  # double until inside: 2^30 times the first-order estimate at most
            if found.all():
                break
            lo = np.where(found, lo, hi)
            hi = np.where(found, hi, 2 * hi)
            found = inside(Zo - hi[:, None] * u)
        along = np.where(found, bisect(u, lo, hi), np.inf)
    points, tree = region_points(region)
    to = Zo - points[tree.query(Zo)[1]]
    length = np.linalg.norm(to, axis=1)
    segment = bisect(to / np.maximum(length, 1e-300)[:, None], np.zeros(len(out)), length)
    dist[out] = np.minimum(along, segment)
    return np.max(f, axis=1), dist


@lru_cache(maxsize=16)
def region_points(region: Region) -> tuple[np.ndarray, cKDTree]:
    """Points of the region (body frame) on a grid of 400 × 400 (2D) or 80³ (3D) over the ball of
    its sampled bounding radius about its interior point (``geometry``), and their KD-tree:
    the nearest one is a point of the region within about a grid step of the nearest point."""
    geo = geometry(region)
    k = 400 if region.dimension == 2 else 80
    axes = [np.linspace(c - geo.bounding_radius, c + geo.bounding_radius, k) for c in geo.interior_point]
    pts = np.stack([m.ravel() for m in np.meshgrid(*axes, indexing="ij")], axis=1)
    with np.errstate(all="ignore"):
        pts = pts[np.all(region_values(region)(pts) <= 0, axis=1)]
    pts = np.concatenate([pts, geo.interior_point[None, :]])  # never empty
    return pts, cKDTree(pts)
