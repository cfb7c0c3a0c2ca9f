"""The control rate an exported controller needs: the design's fastest local rate.

The loop (13)–(21) is stiff near the region's boundary and between touching robots.
With the robot tracking its reference (s ≈ 0 in (16)), ẋ_i ≈ ẋ_o − α_i Δξ_i − γ Δρ_i,
so a small displacement e of robot i relaxes at the eigenvalues of
α_i ∂Δξ_i/∂x_i + γ Σ_j ∂Δρ_ij/∂x_i (docs/theory.md §9, "The boundary rate"):

- region: just outside the boundary f_l ≈ |∇f_l| e, and for the paper's potential
  P = (k_l/2) max(0, f_l)² the Jacobian of Δξ (7) is k_l ∇f_l ∇f_lᵀ, rate α k_l |∇f_l|²
  (630 s⁻¹ on the paper's circle: 70 · 1 · (2 · 1.5)²);
- pair: just inside contact (g_ij = r² − d² → 0⁺ in (8)), the Jacobian of robot j's
  term of Δρ_i (12) is k_ij (∂g/∂Δx)(∂g/∂Δx)ᵀ = 4 k_ij Δx Δxᵀ, rate γ · 4 k_ij r² per
  neighbour (54 s⁻¹ with γ = 150, k_ij = 1, r = 0.3 m).

Both are measured here on the generated CasADi functions (so any potential is covered):
the region's along rays from an interior point, just outside where each ray first leaves
the region at t = 0; the pair's at distance r just inside contact.  A robot can touch at
most ``CONTACTS[n]`` neighbours at distance r at once (the kissing number: 6 in 2D, 12 in
3D), so the fastest rate is λ = λ_region + min(K, CONTACTS[n]) λ_pair.  A controller
sampled with period dt and its output held sees e_{k+1} = (1 − λ dt) e_k: stable for
λ dt < 2, without oscillation for λ dt < 1; :data:`STEPS_PER_TIME_CONSTANT` = 10 samples
per 1/λ keeps the discrete loop close to the continuous one, so the rate is 10 λ Hz.
Estimates θ̂ far from θ make the loop faster still (about (M̂/M) λ, docs/theory.md §9).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from swarmshape.symbolic.checks import geometry
from swarmshape.symbolic.rays import sphere_directions

from .functions import Design, controller_functions

CONTACTS = {1: 2, 2: 6, 3: 12}  # kissing numbers: neighbours at distance r all at once
STEPS_PER_TIME_CONSTANT = 10


@dataclass(frozen=True, kw_only=True)
class ControlRate:
    """The fastest local rates of a design and the control rate they need (module docstring).

    Attributes
    ----------
    region
        λ_region, s⁻¹: largest |eigenvalue| of α ∂Δξ/∂x (7), (13) just outside the boundary,
        or ``nan`` when no interior point of the region at t = 0 was found.
    pair
        λ_pair, s⁻¹: largest |eigenvalue| of γ ∂Δρ_ij/∂x_i (12), (13) just inside contact.
    contacts
        Neighbours counted at once, min(K, kissing number).
    """

    region: float
    pair: float
    contacts: int

    @property
    def fastest(self) -> float:
        """λ = λ_region + contacts · λ_pair, s⁻¹."""
        return (0.0 if np.isnan(self.region) else self.region) + self.contacts * self.pair

    @property
    def hertz(self) -> float:
        """The control rate: :data:`STEPS_PER_TIME_CONSTANT` samples per 1/λ, Hz."""
        return STEPS_PER_TIME_CONSTANT * self.fastest


def _largest_eigenvalues(jac: ca.Function, points: np.ndarray) -> np.ndarray:
    """max |eigenvalue| of ``jac(x)`` at each row of ``points``."""
    n = points.shape[1]
    mats = np.asarray(jac.map(len(points))(points.T)).reshape(n, len(points), n).transpose(1, 0, 2)
    return np.max(np.abs(np.linalg.eigvals(mats)), axis=1)


def _region_rate(design: Design, rays: int) -> float:
    """λ_region: α max_i along rays just outside where each first leaves the region, t = 0."""
    n = design.n
    _, region = controller_functions(design)
    ctrl = design.controller
    # The body frame at t = 0 (x = x_o(0) + z when A(0) = I, the shipped motions).
    origin = np.asarray(ctrl.path.at(0.0)[0], dtype=float).ravel()
    geo = geometry(ctrl.region)
    centre = origin + geo.interior_point
    x = ca.SX.sym("x", n)
    f, xi = region(0.0, x)
    worst = ca.Function("worst", [x], [ca.mmax(f)])
    if float(worst(centre)) >= 0:
        return float("nan")
    dirs = sphere_directions(n, rays)
    radii = np.linspace(0.0, 1.05 * geo.bounding_radius, 400)[1:]
    pts = centre[None, None, :] + radii[None, :, None] * dirs[:, None, :]
    vals = np.asarray(worst.map(pts.size // n)(pts.reshape(-1, n).T)).reshape(len(dirs), len(radii))
    first = np.argmax(vals >= 0, axis=1)
    hit = vals[np.arange(len(dirs)), first] >= 0
    lo, hi = radii[np.maximum(first - 1, 0)][hit], radii[first][hit]
    d = dirs[hit]
    for _ in range(50):  # bisection to the crossing max_l f_l = 0
        mid = 0.5 * (lo + hi)
        out = np.asarray(worst.map(len(d))((centre + mid[:, None] * d).T)).ravel() >= 0
        lo, hi = np.where(out, lo, mid), np.where(out, mid, hi)
    step = 1e-7 * max(geo.bounding_radius, 1.0)
    jac = ca.Function("jxi", [x], [ca.jacobian(xi, x)])
    rates = _largest_eigenvalues(jac, centre + (hi + step)[:, None] * d)
    return max(design.gains.alpha) * float(np.max(rates))


def _pair_rate(design: Design) -> float:
    """λ_pair: γ times the largest |eigenvalue| of ∂Δρ_ij/∂x_i at distance r (1 − 10⁻⁷)."""
    n = design.n
    xi = ca.SX.sym("xi", n)
    zero = np.zeros(n)
    force = design.pair(xi, zero, zero, zero)[0]
    jac = ca.Function("jrho", [xi], [ca.jacobian(force, xi)])
    point = np.zeros((1, n))
    point[0, 0] = design.gains.r * (1 - 1e-7)
    return design.gains.gamma * float(_largest_eigenvalues(jac, point)[0])


def control_rate(design: Design, neighbours: int, rays: int | None = None) -> ControlRate:
    """The design's fastest local rates and the control rate they need (module docstring).

    Parameters
    ----------
    design
        The exported design.
    neighbours
        K, the most neighbours one call takes (``--neighbours``).
    rays
        Directions sampled for the boundary (default 360 in 2D, 2000 in 3D).
    """
    n = design.n
    rays = rays or (360 if n <= 2 else 2000)
    return ControlRate(
        region=_region_rate(design, rays),
        pair=_pair_rate(design),
        contacts=min(neighbours, CONTACTS.get(n, 2 * n)),
    )
