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
from scipy.spatial import cKDTree
from swarmshape.symbolic.checks import geometry
from swarmshape.symbolic.rays import sphere_directions

from .functions import Design, controller_functions
from .translate import Translator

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
    region_min
        The smallest of the boundary's region rates, s⁻¹ (the flattest crossing; ``nan`` as ``region``).
    """

    region: float
    pair: float
    contacts: int
    region_min: float = float("nan")  # the smallest of those boundary rates: the flattest crossing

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


def _region_rates(design: Design, rays: int) -> tuple[float, float]:
    """(λ_region, its smallest over the rays): α times |eigenvalue| of ∂Δξ/∂x just outside where each
    ray first leaves the region at t = 0, the largest and the smallest ((nan, nan) without an interior point)."""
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
        return float("nan"), float("nan")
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
    rates = max(design.gains.alpha) * _largest_eigenvalues(jac, centre + (hi + step)[:, None] * d)
    return float(np.max(rates)), float(np.min(rates))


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
    region, region_min = _region_rates(design, rays)
    return ControlRate(
        region=region,
        region_min=region_min,
        pair=_pair_rate(design),
        contacts=min(neighbours, CONTACTS.get(n, 2 * n)),
    )


#: Batch size of one mapped CasADi call (bounds the memory of a long run's Jacobians).
_BATCH = 1 << 16


@dataclass(frozen=True, kw_only=True)
class RunRate:
    """The fastest local rate of the sampled loop over the saved states of a run (:func:`run_rate`).

    Attributes
    ----------
    rate
        λ, s⁻¹: the largest |eigenvalue| of M⁻¹(K_s + M̂ A_i) over the samples and robots,
        A_i = α_i ∂Δξ_i/∂x_i + γ Σ_j ∂Δρ_ij/∂x_i (the :func:`run_rate` derivation).  A loop
        sampled at ``rate`` Hz is stable for λ/rate < 2 and does not oscillate for λ/rate < 1.
    time, robot
        Where λ is reached: the saved time (s) and the robot's index.
    term
        The term that sets λ there: ``"region"``, ``"pair"`` or ``"s-loop"``.
    contacts
        Neighbours within r of that robot there (the pair terms counted).
    region, pair
        At that point: largest |eigenvalue| of α_i ∂Δξ_i/∂x_i and of γ Σ_j ∂Δρ_ij/∂x_i, s⁻¹.
    factor
        At that point: the estimates' factor, the largest |eigenvalue| of M(x; θ)⁻¹ M(x; θ̂).
    s_loop
        At that point: the s-loop's rate, the largest eigenvalue of M(x; θ)⁻¹ K_s, s⁻¹.
    region_max, pair_max, factor_max
        The largest of each over the whole run (each possibly at another point).
    pair_contacts
        Neighbours within r where ``pair_max`` is reached.
    times, fastest
        The saved times and λ over the robots at each, s⁻¹ (for plots).
    """

    rate: float
    time: float
    robot: int
    term: str
    contacts: int
    region: float
    pair: float
    factor: float
    s_loop: float
    region_max: float
    pair_max: float
    pair_contacts: int
    factor_max: float
    times: np.ndarray
    fastest: np.ndarray

    @property
    def stable_hertz(self) -> float:
        """The slowest loop rate that is stable, λ/2, Hz (samples per second)."""
        return self.rate / 2.0

    @property
    def hertz(self) -> float:
        """The slowest loop rate that does not oscillate, λ, Hz."""
        return self.rate


def _mapped(fn: ca.Function, *args: np.ndarray) -> list[np.ndarray]:
    """``fn`` over the columns of ``args`` (each (rows, K)), mapped in batches; outputs (K, rows_out, cols_out)."""
    K = args[0].shape[1]
    outs: list[list[np.ndarray]] = [[] for _ in range(fn.n_out())]
    for lo in range(0, K, _BATCH):
        hi = min(K, lo + _BATCH)
        res = fn.map(hi - lo)(*[a[:, lo:hi] for a in args])
        res = res if isinstance(res, (list, tuple)) else [res]
        for k, r in enumerate(res):
            rows, cols = fn.size_out(k)
            outs[k].append(np.asarray(r).reshape(rows, hi - lo, cols).transpose(1, 0, 2))
    return [np.concatenate(o) if o else np.zeros((0, *fn.size_out(k))) for k, o in enumerate(outs)]


def _rate_functions(design: Design) -> tuple[ca.Function, ca.Function, ca.Function]:
    """``jxi(t, x)``: ∂Δξ/∂x (7); ``jrho(xi, xj, vi, vj)``: ∂Δρ_ij/∂x_i (12); ``mass(x, θ̂, θ)``: (M, M̂)."""
    n, p = design.n, design.p
    ctrl = design.controller
    _, region = controller_functions(design)
    t, x = ca.SX.sym("t"), ca.SX.sym("x", n)
    jxi = ca.Function("jxi", [t, x], [ca.jacobian(region(t, x)[1], x)])
    xi, xj, vi, vj = (ca.SX.sym(s, n) for s in ("xi", "xj", "vi", "vj"))
    jrho = ca.Function("jrho", [xi, xj, vi, vj], [ca.jacobian(design.pair(xi, xj, vi, vj)[0], xi)])
    th, theta = ca.SX.sym("thetahat", p), ca.SX.sym("theta", p)
    mapping = {s: x[k] for k, s in enumerate(ctrl.x)}
    mapping.update({s: theta[k] for k, s in enumerate(ctrl.theta)})
    mapping.update({s: ca.SX(val) for s, val in ctrl.values(design.gains).items()})
    to_hat = dict(zip(ctrl.theta, ctrl.theta_hat))
    mapping_hat = {**mapping, **{s: th[k] for k, s in enumerate(ctrl.theta_hat)}}
    M = Translator(mapping)(ctrl.plant.M)
    M_hat = Translator(mapping_hat)(ctrl.plant.M.xreplace(to_hat))
    return jxi, jrho, ca.Function("mass", [x, th, theta], [M, M_hat])


def _contacts(X: np.ndarray, r: float, slots: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ordered pairs (k, i, j) of sample k with d_ij < r, at most ``slots`` nearest per robot."""
    N = X.shape[1]
    ks, ii, jj, dd = [], [], [], []
    for k, Xk in enumerate(X):  # one tree per saved sample; the robots are batched
        pairs = cKDTree(Xk).query_pairs(r * (1 - 1e-12), output_type="ndarray").reshape(-1, 2)
        i, j = np.concatenate([pairs[:, 0], pairs[:, 1]]), np.concatenate([pairs[:, 1], pairs[:, 0]])
        ks.append(np.full(len(i), k))
        ii.append(i)
        jj.append(j)
        dd.append(np.linalg.norm(Xk[i] - Xk[j], axis=1))
    k, i, j, d = (np.concatenate(a) if a else np.zeros(0, dtype=int) for a in (ks, ii, jj, dd))
    k, i, j = k.astype(np.int64), i.astype(np.int64), j.astype(np.int64)
    if slots is not None and len(k):
        order = np.lexsort((d, i, k))
        k, i, j = k[order], i[order], j[order]
        robot = k * N + i
        first = np.searchsorted(robot, robot)  # the first pair of each (sample, robot)
        keep = np.arange(len(robot)) - first < slots
        k, i, j = k[keep], i[keep], j[keep]
    return k, i, j


def run_rate(
    design: Design,
    times: np.ndarray,
    X: np.ndarray,
    V: np.ndarray,
    H: np.ndarray,
    alphas: np.ndarray,
    theta: np.ndarray,
    *,
    slots: int | None = None,
) -> RunRate:
    r"""The fastest local rate λ of the sampled loop over the saved states of a run.

    Per saved sample and robot i at its actual state (outside the region too), with the
    neighbours within r (at most ``slots`` nearest of them, the pair terms (12) vanishing
    at d ≥ r):

        A_i = α_i ∂Δξ_i/∂x_i + γ Σ_j ∂Δρ_ij/∂x_i,   λ_i = max |eig(M(x_i; θ_i)⁻¹ (K_s + M(x_i; θ̂_i) A_i))|,

    the Jacobians from the design's CasADi region and pair functions, evaluated over all
    samples and robots (and all contacts) by ``Function.map``.  λ is the largest λ_i over
    the run; the term that sets it is the largest of F λ_region, F λ_pair and K_s/M at that
    point, F the estimates' factor max |eig(M⁻¹M̂)|.

    Why this λ, and the limits λ dt < 2 and λ dt < 1.  Linearise (1), (16), (20) about a
    robot with ẋ_o = 0 and s ≈ 0, in one dimension first, the region or pair term being
    ẋ_r = −a e (a = α k |∇f|² just outside the paper's circle).  Then s = ė + a e,
    ẍ_r = −a ė, u = −K_s s + M̂ ẍ_r (Coriolis, damping and gravity left out: they act
    continuously and are small beside M̂ a on the shipped designs), and

        M ë + (K_s + M̂ a) ė + K_s a e = 0,

    which for M̂ = M factors as (M s + K_s)(s + a): the s-loop at K_s/M and the region
    mode at a.  With u held over dt (zero-order hold) the state (e, ė) maps by
    Φ = [[1 − c dt²/2, dt − b dt²/2], [−c dt, 1 − b dt]], b = (K_s + M̂ a)/M, c = K_s a/M:
    trace Φ = 2 − b dt − c dt²/2, det Φ = 1 − b dt + c dt²/2.  Jury's test: 1 + trace + det
    = 4 − 2 b dt > 0, 1 − trace + det = c dt² > 0 and |det| < 1 hold, for c ≤ b² (M̂ ≥ M/4
    suffices), exactly when b dt < 2.  So the held loop is stable for λ dt < 2, λ = b =
    (K_s + M̂ a)/M, the sum of both rates; its fast eigenvalue is ≈ 1 − b dt, negative
    (an oscillating, sign-flipping sample sequence) from about b dt > 1.  In n dimensions b
    is the matrix M⁻¹(K_s + M̂ A) above; the fast mode's rate is its largest |eigenvalue|,
    F λ_region,pair + K_s/M when they align.  Estimates far from θ make the loop faster
    (F > 1, docs/theory.md §9).  This is the linearisation at each saved state, not a
    proof for the nonlinear sampled loop; between samples the states the run did not save
    are not looked at.

    Parameters
    ----------
    design
        The run's design.
    times
        The saved times, s, (S,).
    X, V, H
        Positions and velocities (S, N, n) and estimates θ̂ (S, N, p) at the saved times.
    alphas
        α_i per robot, (N,).
    theta
        The true θ_i per robot, (N, p) (or (p,) for all).
    slots
        K: at most K nearest neighbours per robot count (None: all within r).

    Returns
    -------
    RunRate
    """
    times = np.asarray(times, dtype=float)
    S, N = np.shape(X)[:2]
    lam, lam_region, lam_pair, factor, s_loop, contacts = robot_rates(design, times, X, V, H, alphas, theta, slots)
    w = int(np.argmax(np.where(np.isfinite(lam), lam, -np.inf)))
    terms = {"region": factor[w] * lam_region[w], "pair": factor[w] * lam_pair[w], "s-loop": s_loop[w]}
    wp = int(np.argmax(lam_pair))
    return RunRate(
        rate=float(lam[w]),
        time=float(times[w // N]),
        robot=int(w % N),
        term=max(terms, key=terms.__getitem__),
        contacts=int(contacts[w]),
        region=float(lam_region[w]),
        pair=float(lam_pair[w]),
        factor=float(factor[w]),
        s_loop=float(s_loop[w]),
        region_max=float(np.max(lam_region)),
        pair_max=float(lam_pair[wp]),
        pair_contacts=int(contacts[wp]),
        factor_max=float(np.max(factor)),
        times=times,
        fastest=lam.reshape(S, N).max(axis=1),
    )


def robot_rates(design: Design, times, X, V, H, alphas, theta, slots) -> tuple[np.ndarray, ...]:
    """λ_i and its parts (region, pair, the estimates' factor, the s-loop) and the contacts, per sample and robot, flat (S·N,).

    The per-robot values :func:`run_rate` takes the largest of; the arguments are its own.
    """
    X, V, H = (np.asarray(a, dtype=float) for a in (X, V, H))
    S, N, n = X.shape
    p = design.p
    alphas = np.broadcast_to(np.asarray(alphas, dtype=float), (N,))
    theta = np.broadcast_to(np.asarray(theta, dtype=float).reshape(-1, p), (N, p))
    gains = design.gains
    jxi, jrho, mass = _rate_functions(design)
    Ks = np.diag(np.broadcast_to(np.asarray(gains.Ks, dtype=float), (n,)))
    flat_x = X.reshape(S * N, n)
    J_region = _mapped(jxi, np.repeat(times, N)[None, :], flat_x.T)[0] * np.tile(alphas, S)[:, None, None]
    M, M_hat = _mapped(mass, flat_x.T, H.reshape(S * N, p).T, np.tile(theta, (S, 1)).T)
    k, i, j = _contacts(X, gains.r, slots)
    J_pair = np.zeros_like(J_region)
    contacts = np.zeros(S * N, dtype=np.int64)
    if len(k):
        Jp = _mapped(jrho, X[k, i].T, X[k, j].T, V[k, i].T, V[k, j].T)[0]
        np.add.at(J_pair, k * N + i, gains.gamma * Jp)
        np.add.at(contacts, k * N + i, 1)
    A = J_region + J_pair
    Minv = np.linalg.inv(M)
    lam = np.max(np.abs(np.linalg.eigvals(Minv @ (Ks[None] + M_hat @ A))), axis=1)
    lam_region = np.max(np.abs(np.linalg.eigvals(J_region)), axis=1)
    lam_pair = np.max(np.abs(np.linalg.eigvals(J_pair)), axis=1)
    factor = np.max(np.abs(np.linalg.eigvals(Minv @ M_hat)), axis=1)
    s_loop = np.max(np.abs(np.linalg.eigvals(Minv @ Ks[None])), axis=1)
    return lam, lam_region, lam_pair, factor, s_loop, contacts


def masses(design: Design, X: np.ndarray, H: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M(x_i; θ_i) and M(x_i; θ̂_i) at the rows of ``X`` (K × n), ``H`` (K × p), ``theta`` (K × p or p): (K, n, n) each."""
    X = np.asarray(X, dtype=float).reshape(-1, design.n)
    H = np.asarray(H, dtype=float).reshape(-1, design.p)
    theta = np.broadcast_to(np.asarray(theta, dtype=float).reshape(-1, design.p), H.shape)
    M, M_hat = _mapped(_rate_functions(design)[2], X.T, H.T, np.ascontiguousarray(theta).T)
    return M, M_hat
