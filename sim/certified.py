"""What V(t) ≤ V(0) certifies for a whole run, from its start alone (docs/theory.md §6).

V (23) is a sum of non-negative terms, and V̇ = (29) ≤ 0 (or V̇ ≤ (29) with parameter
projection), so every term stays below V(0) for the whole run:

- ½ s_iᵀ M s_i ≤ V(0), so ‖s_i‖ ≤ √(2 V(0) / λ_min(M));
- ½ (θ̂_i − θ_i)ᵀ L⁻¹ (θ̂_i − θ_i) ≤ V(0), so ‖θ̂_i − θ_i‖ ≤ √(2 V(0) max_k L_k);
- α_i k_p P_l(f_l) ≤ α_i k_p P_Gi ≤ V(0), so f_l ≤ P_l⁻¹(V(0) / (α_min k_p)) for a P_l
  increasing on f > 0 (the paper's (4): f_l ≤ √(2 V(0) / (α_min k_p k_l)));
- γ k_p Q(d_ij) ≤ V(0) for each pair (V's pair part is ½ γ k_p Σ_i Σ_j Q_ij over ordered
  pairs), so with a Q that grows without bound as d → 0 and decreases on (0, r),
  d_ij ≥ Q⁻¹(V(0) / (γ k_p)).

The f_l bounds together confine every robot to E = ∩_l {f_l ≤ f̄_l}; how far E reaches
outside the region is measured on rays and a grid (its spacing added, so it errs on the
safe side; in the world's metres, times the largest s(t)), with no value of f_l read from
an overflow and an undecided one counted in E (:func:`_distance_outside`).  The bounds
need V non-increasing, which the derivation gives unless the region scales (fed forward: unless it shrinks during
the run), or rotates without its motion fed forward (moving_region_identity's left-over
terms): then nothing is certified, and :class:`Certificate` says why.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import sympy as sp
from scipy.spatial import cKDTree
from swarmshape.symbolic import Controller, Gains, body_symbols, geometry
from swarmshape.symbolic.motion import GROWTH_SAMPLES
from swarmshape.symbolic.numeric import robust_lambdify
from swarmshape.symbolic.potentials import D, F
from swarmshape.symbolic.rays import FAR, sphere_directions

from swarmshape import codegen

from .distance import body_distance, world_scale
from .neighbours import both_orders, pairs_within

#: An observed value may exceed its bound by this fraction (integration error in V(t) ≤ V(0)).
SLACK = 1e-6
#: Grid points per axis for the distance of E from the region (2D, 3D).
GRID = {2: 400, 3: 70}


@dataclass(frozen=True, kw_only=True)
class Bound:
    """One certified bound and what the run reached.

    ``kind`` is ``"max"`` (the quantity never exceeds ``bound``) or ``"min"`` (it never goes
    below it); ``bound`` is None when V(0) bounds nothing here, with ``how`` saying why.
    """

    quantity: str
    kind: str
    bound: float | None
    observed: float
    how: str

    @property
    def broken(self) -> bool:
        """The run went past the bound (beyond :data:`SLACK`): a derivation or integration error."""
        if self.bound is None or not math.isfinite(self.observed):
            return False
        if self.kind == "max":
            return self.observed > self.bound * (1 + SLACK) + 1e-12
        return self.observed < self.bound * (1 - SLACK) - 1e-12

    @property
    def looseness(self) -> float | None:
        """bound / observed (max) or observed / bound (min): 1 is tight (None when not a ratio of positives)."""
        if self.bound is None or not self.observed > 0 or not self.bound > 0:
            return None
        return self.bound / self.observed if self.kind == "max" else self.observed / self.bound

    def as_dict(self) -> dict[str, object]:
        return {
            "quantity": self.quantity,
            "kind": self.kind,
            "bound": self.bound,
            "observed": self.observed,
            "looseness": self.looseness,
            "broken": self.broken,
            "how": self.how,
        }


@dataclass(frozen=True, kw_only=True)
class Certificate:
    """The bounds V(0) certifies for a run (the module's docstring), or why there are none."""

    lyapunov_initial: float
    applies: bool
    reason: str
    bounds: tuple[Bound, ...] = ()

    @property
    def broken(self) -> tuple[Bound, ...]:
        return tuple(b for b in self.bounds if b.broken)

    def as_dict(self) -> dict[str, object]:
        return {
            "lyapunov_initial": self.lyapunov_initial,
            "applies": self.applies,
            "reason": self.reason,
            "bounds": [b.as_dict() for b in self.bounds],
            "broken": [b.quantity for b in self.broken],
        }


def premise(ctrl: Controller, duration: float | None = None) -> str:
    """Why V may increase for this design ('' when the derivation gives V̇ ≤ (29) ≤ 0).

    With ``duration``, over a run of that length: a scaling region fed forward leaves
    V̇ = (29) + γ k_p (ṡ/s) Σ_pairs Q′(d_ij) d_ij (docs/theory.md §7, the paper's Q giving
    −2 γ k_p k_ij (ṡ/s) Σ max(0, g_ij) d_ij²), each term ≤ 0 while ṡ ≥ 0 since Q′ ≤ 0 on
    (0, r) (which ``derive`` requires), so a region that grows over the whole run
    (:meth:`~swarmshape.symbolic.Motion.grows_over`) keeps V̇ ≤ (29) ≤ 0.
    """
    m = ctrl.motion
    if m.scale != 1 and not sp.diff(m.scale, ctrl.t).is_zero:
        if m.feedforward:  # the region's part cancels; the pairs' (verify's SCALING_TERM) is left
            if duration is not None and m.grows_over(duration):
                return ""
            return "the region scales: (29) keeps a left-over term where pairs overlap, V may increase while it shrinks"
        return "the region scales: (29) keeps a left-over term, V may increase"
    # a region symmetric about its rotation (a circle turning about its centre) leaves no term:
    # decided from the term itself, as verify's moving_region_identity
    if not m.feedforward and not sp.diff(m.angle, ctrl.t).is_zero and not ctrl.rotation_leaves_nothing:
        return "the region rotates without its motion fed forward: (29) keeps a left-over term, V may increase"
    return ""


def _outside_bounds(ctrl: Controller, swarm) -> str:
    """Why the projection's share Π of V̇ may be positive: a true parameter outside its bounds."""
    names = [str(p) for p in ctrl.theta]
    theta = np.asarray(swarm.theta)
    for name, (lo, hi) in ctrl.bounds.items():
        k = names.index(name)
        out = theta[(theta[:, k] < lo) | (theta[:, k] > hi), k]
        if len(out):
            return (
                f"the true {name} = {out[0]:g} is outside its bounds [{lo:g}, {hi:g}]: the projection's share Π of V̇ "
                "may be positive, V may increase"
            )
    return ""


def certify_or_say_why(**run) -> Certificate:
    """:func:`certify`, or a Certificate that says why it could not be computed (the run is kept either way)."""
    try:
        return certify(**run)
    except (ArithmeticError, ValueError, TypeError, RuntimeError, np.linalg.LinAlgError) as exc:
        V0 = float(run["lyapunov"][0]) if len(run["lyapunov"]) else float("nan")
        return Certificate(lyapunov_initial=V0, applies=False, reason=f"not computed: {type(exc).__name__}: {exc}")


def certify(
    *,
    controller: Controller,
    gains: Gains,
    backend: codegen.Backend,
    swarm: codegen.Swarm,
    times: np.ndarray,
    X: np.ndarray,
    V: np.ndarray,
    H: np.ndarray,
    lyapunov: np.ndarray,
    min_distance: np.ndarray,
    max_s: np.ndarray | None = None,
) -> Certificate:
    """The bounds certified by V(t) ≤ V(0) for a run, each beside what the run reached.

    Parameters
    ----------
    controller, gains
        The design.
    backend, swarm
        A backend of the design and the swarm's α_i and θ_i (for s_i at the samples).
    times, X, V, H, lyapunov, min_distance
        The run's samples (``Result`` fields).
    max_s
        max_i ‖s_i‖ at each sample, if the caller has it (:func:`sim.simulate.sample_metrics`
        computes it with V); else computed here from the samples.

    Returns
    -------
    Certificate
        With ``applies`` False (and no bounds) when the design's V may increase.
    """
    V0 = float(lyapunov[0]) if len(lyapunov) else float("nan")
    why = premise(controller, float(times[-1]) if len(times) else None) or _outside_bounds(controller, swarm)
    if why or not math.isfinite(V0):
        if not why:
            why = "V(0) is not finite: an f_l is not defined where a robot starts" if len(lyapunov) else "no samples"
        return Certificate(lyapunov_initial=V0, applies=False, reason=why)
    values = controller.values(gains)
    alpha_min = float(np.min(swarm.alpha))
    fbar = [_inverse_increasing(_potential(P, values), V0 / (alpha_min * gains.kp)) for P in _region_potentials(controller)]
    objective = _objective_values(controller)
    # s(t) is constant or growing (the premise's cases), so the samples' largest is that of the run
    reached, outside, scale, to_world = _reach(controller, objective, times, X)
    observed = _observed_outside(controller, outside, scale)
    to_world = 1.0 if abs(to_world - 1.0) < 1e-12 else to_world  # a rotation's, to rounding
    bounds = [
        *_objective_bounds(controller, fbar, reached),
        _distance_outside(controller, objective, fbar, _body(controller, float(times[0]), X[0]), observed, to_world),
        _s_bound(controller, backend, swarm, gains, V0, times, X, V, H, max_s),
        _theta_bound(gains, swarm, V0, H),
        _pair_bound(controller, values, gains, V0, min_distance),
        _lyapunov_bound(V0, lyapunov),
    ]
    reason = "V(t) ≤ V(0): V̇ ≤ (29) ≤ 0"
    if controller.motion.scales:
        reason += (
            f" (the region grows over [0, {float(times[-1]):g}] s, ṡ ≥ 0 {_growth_how(controller)}: the pairs' "
            "left-over term, fed forward, is ≤ 0)"
        )
    return Certificate(lyapunov_initial=V0, applies=True, reason=reason, bounds=tuple(bounds))


def _growth_how(ctrl: Controller) -> str:
    return "proved" if ctrl.motion.scale.diff(ctrl.t).is_nonnegative else f"at {GROWTH_SAMPLES:,} times, sampled"


def _lyapunov_bound(V0: float, lyapunov: np.ndarray) -> Bound:
    """V(t) ≤ V(0) itself, at the samples: every other bound rests on it, so a run whose V
    rises past V(0) (an integration error, e.g. 1.9 % on an explosive start) says so here."""
    finite = np.asarray(lyapunov, dtype=float)
    finite = finite[np.isfinite(finite)]
    return Bound(
        quantity="V(t)", kind="max", bound=V0, observed=float(np.max(finite)) if len(finite) else float("nan"),
        how="V̇ ≤ (29) ≤ 0 for the exact solution; past V(0) at a sample: the integration's error",
    )  # fmt: skip


def _region_potentials(ctrl: Controller) -> tuple[sp.Expr, ...]:
    return ctrl.regional.objective_potentials


def _potential(expr: sp.Expr, values: dict) -> Callable[[float], float]:
    fn = sp.lambdify(F, expr.xreplace(values), modules="math")
    return lambda f: float(fn(f))


def _inverse_increasing(P: Callable[[float], float], level: float) -> float | None:
    """The f > 0 with P(f) = level for P increasing from P(0) = 0 (None if P stays below level)."""
    if level <= 0:
        return 0.0
    hi = 1.0
    while _safe(P, hi) < level:
        hi *= 4.0
        if hi > 1e300:
            return None
    return _bisect(lambda f: _safe(P, f) < level, 0.0, hi)[1]  # the smallest double with P >= level


def _bisect(holds: Callable[[float], bool], lo: float, hi: float) -> tuple[float, float]:
    """Adjacent doubles lo < hi with ``holds(lo)`` and not ``holds(hi)``, from such a bracket.

    Bisection to the last bit (about 60 halvings from a bracket that starts at 0 or a power
    of 2 below its end), not scipy's brentq: importing scipy.optimize takes 0.15 s of each
    warm run, and the bracket's ends are bounds exact to the last bit on the side that
    keeps the certificate conservative, where brentq stops within 1e-14 of the crossing.
    """
    while (mid := 0.5 * (lo + hi)) > lo and mid < hi:
        if holds(mid):
            lo = mid
        else:
            hi = mid
    return lo, hi


def _safe(P: Callable[[float], float], f: float) -> float:
    try:
        v = P(f)
    except OverflowError:
        return math.inf
    return v if math.isfinite(v) else math.inf


def _objective_values(ctrl: Controller):
    """f_l of body positions rel = A(t)(x − x_o(t)) (before each objective's offset), vectorised."""
    n = ctrl.dimension
    zs = body_symbols(n)
    fns = [robust_lambdify(obj.expr, zs) for obj in ctrl.region.objectives]
    offsets = [np.array(obj.offset) for obj in ctrl.region.objectives]

    def values(rel: np.ndarray, unknown: bool = False):
        """f_l at ``rel`` (L × K), and with ``unknown`` where no evaluation decides it (L × K).

        Where f_l is not defined (log(x1) at x1 < 0 on the grid) it is NaN, which no
        comparison takes into E; where numpy overflows it is evaluated again
        (:func:`~swarmshape.symbolic.numeric.robust_lambdify`), and where that does not
        decide it either it is unknown.
        """
        out = np.empty((len(fns), rel.shape[0]))
        unk = np.zeros(out.shape, dtype=bool)
        for l, (fn, c) in enumerate(zip(fns, offsets)):
            z = rel - c
            v, u = fn.evaluate(*z.T)
            out[l], unk[l] = np.broadcast_to(v, rel.shape[0]), np.broadcast_to(u, rel.shape[0])
        return (out, unk) if unknown else out

    return values


def _body(ctrl: Controller, t: float, x: np.ndarray) -> np.ndarray:
    return (ctrl.motion.body_map_at(t) @ (x - ctrl.path.at(t)[0]).T).T


#: At most this many outside positions are measured for the observed distance (the farthest by f).
OUTSIDE_POINTS = 100_000


def _reach(ctrl: Controller, values, times, X) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The largest f_l reached, per objective; the body positions of robots outside at any
    sample (the :data:`OUTSIDE_POINTS` farthest by f) and s(t) (:func:`world_scale`) at their
    samples; the largest s(t) of the samples."""
    top = np.full(len(ctrl.region.objectives), -np.inf)
    outside, scale, worst, largest = [np.zeros((0, ctrl.dimension))], [np.zeros(0)], [np.zeros(0)], 0.0
    for k, t in enumerate(times):
        s = world_scale(ctrl, float(t))
        largest = max(largest, s)
        f = values(rel := _body(ctrl, float(t), X[k]))
        top = np.maximum(top, f.max(axis=1))
        out = np.any(f > 0, axis=0)
        outside.append(rel[out])
        scale.append(np.full(int(out.sum()), s))
        worst.append(f.max(axis=0)[out])
    pts, s, w = np.concatenate(outside), np.concatenate(scale), np.concatenate(worst)
    if len(pts) > OUTSIDE_POINTS:
        keep = np.argsort(w)[-OUTSIDE_POINTS:]
        pts, s = pts[keep], s[keep]
    return top, pts, s, largest


def _objective_bounds(ctrl: Controller, fbar, reached: np.ndarray) -> list[Bound]:
    out = []
    for l, obj in enumerate(ctrl.region.objectives):
        how = "α_min k_p P_l(f_l) ≤ V(0)" if fbar[l] is not None else "P_l stays below V(0) / (α_min k_p): f_l is not bounded"
        out.append(Bound(quantity=f"f_{l + 1} ({obj.label})", kind="max", bound=fbar[l], observed=float(reached[l]), how=how))
    return out


def _grid(lo: np.ndarray, hi: np.ndarray, n: int) -> tuple[np.ndarray, float, tuple[int, ...]]:
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1), float(np.max((hi - lo) / (n - 1))), tuple([n] * len(lo))


def _in_e(values, pts: np.ndarray, fb: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(f at ``pts``, whether each is in E, how many of them are counted in E unevaluated)."""
    f, unknown = values(pts, unknown=True)
    return f, np.all((f <= fb) | unknown, axis=0), int(np.any(unknown, axis=0).sum())


#: Radii per ray from the region's interior point at which E is looked for beyond the grid.
RAY_RADII = 400


def _rays_in_e(ctrl: Controller, values, fb: np.ndarray) -> tuple[np.ndarray, int]:
    """The points of E on rays from the region's interior point, out to 10⁶ times the region's reach
    (720 rays in 2D, 2,000 in 3D, :data:`RAY_RADII` radii on each), and how many were counted unevaluated."""
    g = geometry(ctrl.region)
    n = ctrl.dimension
    dirs = sphere_directions(n, 720 if n == 2 else 2000)
    reach = max(g.bounding_radius, 1e-6)
    radii = np.geomspace(1e-3 * reach, FAR[-1] * reach, RAY_RADII)
    pts = (g.interior_point + radii[None, :, None] * dirs[:, None, :]).reshape(-1, n)
    _, in_e, unknown = _in_e(values, pts, fb)
    return pts[in_e], unknown


def _distance_outside(ctrl: Controller, values, fbar, start: np.ndarray, observed: float, to_world: float) -> Bound:
    """How far E = ∩ {f_l ≤ f̄_l} reaches outside the region: an upper bound, as far as sampling can tell.

    E is found in the body frame z = A(x − x_o), where f_l is evaluated with no value read
    from an overflow (:func:`~swarmshape.symbolic.numeric.robust_lambdify`: a stable
    log-sum-exp, then mpmath where numpy is not finite), and a point where f_l still has no
    decided value is counted *in* E, so that a part of E cannot be lost to the evaluation:

    1. rays from the region's interior point out to 10⁶ times its reach (:func:`_rays_in_e`)
       find the points of E along them, a part of E far from the start among them;
    2. a grid around the start grows until E does not touch its faces, then a grid of
       :data:`GRID` points per axis over E (and over the points of step 1 outside it) gives
       E's points;
    3. the bound is the largest distance from the region (sampled on a grid of its own) of
       E's points on the grid and of step 1's beyond it, plus both grids' diagonals.

    A region whose E reaches the box's faces at every size, or whose f_l cannot be
    evaluated there, certifies nothing (``bound`` None, ``how`` says why).  ``to_world``, the
    largest s(t), turns the body frame's distance into the world's: exactly s for A = Rᵀ/s,
    and the largest s(t) of the run where the region grows (the premise leaves a constant
    scale or a growing one), so it holds at every t.
    """
    quantity = "distance outside the region"
    if any(f is None for f in fbar):
        return Bound(quantity=quantity, kind="max", bound=None, observed=observed, how="an objective is not bounded")
    fb = np.array(fbar)[:, None]
    n = ctrl.dimension
    on_rays, unknown_rays = _rays_in_e(ctrl, values, fb)
    centre = start.mean(axis=0)
    half = float(np.max(np.abs(start - centre))) + 1.0
    for _ in range(40):  # grow the box until E does not touch its faces
        pts, h, shape = _grid(centre - half, centre + half, GRID[n] // 2)
        _, inside_e, unknown = _in_e(values, pts, fb)
        inside_e = inside_e.reshape(shape)
        faces = [np.take(inside_e, i, axis=a) for a in range(n) for i in (0, -1)]
        if not any(f.any() for f in faces):
            break
        half *= 2.0
    else:
        why = "E reaches beyond 1e12 m"
        if unknown:
            why += f" (or f_l could not be evaluated at {unknown:,} grid points, counted in E)"
        return Bound(quantity=quantity, kind="max", bound=None, observed=observed, how=f"not certified: {why}")
    e_pts = pts[inside_e.ravel()]
    lo, hi = e_pts.min(axis=0) - 2 * h, e_pts.max(axis=0) + 2 * h
    # a part of E the rays find beyond the grid (far from the start, cut off by an overflow)
    missed = on_rays[np.any((on_rays < lo) | (on_rays > hi), axis=1)]
    if len(missed):
        lo, hi = np.minimum(lo, missed.min(axis=0) - 2 * h), np.maximum(hi, missed.max(axis=0) + 2 * h)
    pts, h, _ = _grid(lo, hi, GRID[n])
    f, in_e, unknown = _in_e(values, pts, fb)
    region, hr = _region_samples(values, pts, f, h)
    if not len(region):
        return Bound(quantity=quantity, kind="max", bound=None, observed=observed, how="the region has no grid point")
    # dist(·, region) has no local maximum outside the region: its max over E is on E's boundary.
    # A grid point of E inside the region is at distance 0 (exactly, not the distance to the
    # nearest sample), so only E's points outside it are looked up (paper-circle: 0.12 s -> 0.09 s).
    beyond = np.vstack([pts[in_e & ~np.all(f <= 0, axis=0)], missed])
    far = cKDTree(region).query(beyond)[0] if len(beyond) else np.zeros(1)
    diag = (h + hr) * math.sqrt(n)
    how = (
        f"the farthest point of E = ∩ {{f_l ≤ f̄_l}} from the region, on grids of spacing {h:.2g} m (E) "
        f"and {hr:.2g} m (the region), plus their diagonals, and on rays from its interior point"
    )
    if unknown or unknown_rays:
        how += f" ({unknown + unknown_rays:,} points where f_l could not be evaluated counted in E)"
    if to_world != 1.0:
        how += f", in the body frame, times s = {to_world:.6g} into the world's metres"
    return Bound(quantity=quantity, kind="max", bound=(float(np.max(far)) + diag) * to_world, observed=observed, how=how)


#: Grid points the region is sampled with at least, for the distance of E (zooming in on a small region).
REGION_POINTS = 2000


def _region_samples(values, pts: np.ndarray, f: np.ndarray, h: float) -> tuple[np.ndarray, float]:
    """Grid points inside the region, on a finer grid of its own when E's grid holds few of them."""
    inside = pts[np.all(f <= 0, axis=0)]
    n = pts.shape[1]
    for _ in range(6):
        if len(inside) >= REGION_POINTS:
            break
        seed = inside if len(inside) else pts[[int(np.argmin(f.max(axis=0)))]]
        lo, hi = seed.min(axis=0) - 2 * h, seed.max(axis=0) + 2 * h
        pts, h, _ = _grid(lo, hi, GRID[n])
        f = values(pts)
        inside = pts[np.all(f <= 0, axis=0)]
    return inside, h


def _observed_outside(ctrl: Controller, outside: np.ndarray, scale: np.ndarray) -> float:
    """The largest distance of a robot from the region at a sample: the run warnings' measure
    (:func:`~swarmshape.sim.distance.body_distance`, exact near the boundary, else at most a
    grid step of the region above), in one batch, times s(t) into the world's metres."""
    if not len(outside):
        return 0.0
    return float(np.max(body_distance(ctrl.region, outside)[1] * scale))


def _s_bound(ctrl: Controller, backend, swarm, gains: Gains, V0: float, times, X, V, H, max_s=None) -> Bound:
    if max_s is None:
        max_s = []
        for k, t in enumerate(times):
            pi, pj = both_orders(pairs_within(X[k], gains.r))
            s = backend.all_terms(float(t), X[k], V[k], H[k], pi, pj, swarm)["s"]
            max_s.append(float(np.max(np.linalg.norm(s, axis=1))))
    reached = max(0.0, float(np.max(max_s))) if len(max_s) else 0.0
    lam = _min_eigenvalue(ctrl, swarm)
    if lam is None:
        return Bound(quantity="‖s_i‖", kind="max", bound=None, observed=reached, how="M depends on the state")
    how = f"½ s_iᵀ M s_i ≤ V(0), λ_min(M) = {lam:.4g}"
    return Bound(quantity="‖s_i‖", kind="max", bound=math.sqrt(2 * V0 / lam), observed=reached, how=how)


def _min_eigenvalue(ctrl: Controller, swarm) -> float | None:
    lam = math.inf
    for row in np.unique(np.asarray(swarm.theta), axis=0):
        M = ctrl.plant.M.xreplace(dict(zip(ctrl.theta, (sp.Float(v) for v in row))))
        if M.free_symbols:
            return None
        lam = min(lam, float(np.min(np.linalg.eigvalsh(np.array(M, dtype=float)))))
    return lam


def _theta_bound(gains: Gains, swarm, V0: float, H) -> Bound:
    reached = float(np.max(np.linalg.norm(H - np.asarray(swarm.theta)[None], axis=2))) if len(H) else 0.0
    how = f"½ (θ̂_i − θ_i)ᵀ L⁻¹ (θ̂_i − θ_i) ≤ V(0), max L_k = {max(gains.L):g}"
    return Bound(quantity="‖θ̂_i − θ_i‖", kind="max", bound=math.sqrt(2 * V0 * max(gains.L)), observed=reached, how=how)


def _pair_bound(ctrl: Controller, values: dict, gains: Gains, V0: float, min_distance) -> Bound:
    reached = float(np.min(min_distance)) if len(min_distance) else float("nan")
    if not ctrl.pair.unbounded_at_zero:
        how = "Q stays bounded as d → 0: V(0) does not keep robots apart"
        return Bound(quantity="pair distance", kind="min", bound=None, observed=reached, how=how)
    Q = sp.lambdify(D, ctrl.pair.distance_potential.xreplace(values), modules="math")
    level = V0 / (gains.gamma * gains.kp)
    r = gains.r
    if Q(r * (1 - 1e-12)) >= level:
        return Bound(quantity="pair distance", kind="min", bound=r, observed=reached, how="γ k_p Q(d) ≤ V(0)")
    lo = r / 2
    while _safe(Q, lo) < level:
        lo /= 2
        if lo < 1e-300:
            return Bound(quantity="pair distance", kind="min", bound=0.0, observed=reached, how="γ k_p Q(d) ≤ V(0)")
    d = _bisect(lambda x: _safe(Q, x) >= level, lo, r)[0]  # the largest double with Q >= level: d_ij stays above it
    return Bound(
        quantity="pair distance", kind="min", bound=d, observed=reached, how="γ k_p Q(d_ij) ≤ V(0), Q decreasing on (0, r)"
    )
