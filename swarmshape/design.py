"""Gains from specifications: a geometric program over the design's gains (docs/guide/design-spec.md).

The program's variables are positive multipliers of the scenario's own gains: ``a`` of α
(every α_i), ``b`` of γ, ``K`` of K_s (every coordinate), ``p`` of k_p and ``l`` of L (every
component).  α and k_l enter every term of (13), (23) and of the certified bounds only as the
product α k_l, and γ and k_ij only as γ k_ij, so k_l and k_ij are kept and α, γ carry the
change.  At the scenario's start (X(0), ẋ(0), θ̂(0) as the simulator places them) every quantity
is a polynomial in the multipliers, found exactly by evaluating the design's robot function at a
few of them:

- s_i = w_i + a S_i + b R_i (16), Δ_i = a S_i + b R_i (13);
- Y_i θ̂_i = y_i + a Y_i^a + b Y_i^b (for a model affine in ẋ_r, ẍ_r: checked);
- V(0) = Σ_i [c₀ + c₁ a + c₂ b + c₃ a² + c₄ b² + c₅ a b]_i + p a C_P + p b C_Q + C_θ / l (23).

Upper bounds with positive coefficients (a negative cross term dropped, the triangle
inequality for |u|) make them posynomials, and the program is a geometric program:

- maximise t, the slowest rate: t ≤ a λ_region,min (α k_l |∇f|² at the flattest boundary
  point), t ≤ n_c b λ_pair (a robot held by its n_c contacts), t ≤ K K_s,min / M_max;
- λ = F ρ (a λ_region + n_c b λ_pair) + K K_s,max / M_min ≤ margin · rate: codegen/rate.py's
  boundary λ (exactly linear in a, b) times the estimates' factor F (max |eig M⁻¹M̂|: the
  bound's over M with bounds, :func:`with_bounds`; 1 without) and ρ, the correction measured on
  the designed run (1 until a run says more: design_runs.py), plus the s-loop, as ``run_rate``
  measures it; the same with the start's own λ (robots outside, pairs closer than r);
  (K K_s,max + p k_p) / M_min ≤ margin · rate (the sampled s-loop);
- the s–θ̂ loop (16), (21) overdamped at the path's stiffest excitation: 4 M l σ_max ≤ (K K_s)²;
- |u_i(0)| ≤ K |K_s w_i| + K a |K_s S_i| + K b |K_s R_i| + p a k_p |S_i| + p b k_p |R_i|
  + |y_i| + a |Y_i^a| + b |Y_i^b| ≤ max_force for every robot;
- separation: V(0) ≤ γ k_p Q(d) at d = separation (sim/certified.py: d_ij ≥ Q⁻¹(V(0)/(γ k_p)));
- outside: V(0) / (α_min k_p) ≤ the level whose set E reaches ``outside`` beyond the region
  (found by bisection on sim/certified.py's own bound);
- settle: t ≥ 3 / settle (e⁻³ ≈ 5 % left);
- k_p ≤ K_s: the damping on s stays ahead of the direct pull k_p Δ (the paper's 1 ≤ 30).

Among the nearly fastest, t (a b K p l)^TIE_BREAK takes each gain as large as the others allow.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import sympy as sp

from swarmshape import codegen
from swarmshape.codegen.rate import control_rate, run_rate
from swarmshape.sim import initial_state
from swarmshape.sim.certified import certify
from swarmshape.sim.neighbours import both_orders, pairs_within
from swarmshape.symbolic import SwarmshapeError
from swarmshape.symbolic.potentials import D, F

from .design_estimates import estimates_factor, excitation

#: λ dt at most this: e_{k+1} = (1 − λ dt) e_k is then monotone with room (codegen/rate.py).
RATE_MARGIN = 0.8
#: The slowest rate must leave e⁻³ ≈ 5 % of a deviation after ``settle`` seconds.
SETTLE_FACTOR = 3.0
#: The gains are solved for with every specification tightened by this fraction (a solver's tolerance, not a margin).
TIGHTEN = 1e-3
#: The weight of a b K p l against the slowest rate t in the program's tie-break, t (a b K p l)^TIE_BREAK.
TIE_BREAK = 1e-3
#: The multipliers (a, b) at which the robot function is evaluated; the last one checks the fit.
POINTS = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0), (2.0, 0.0), (0.0, 2.0), (2.0, 1.5))
REGION_POTENTIALS = ("paper", "bounded")
PAIR_POTENTIALS = ("paper", "barrier")
SPECS = ("rate", "max_force", "separation", "outside", "settle")
UNITS = {"rate": "Hz", "max_force": "N", "separation": "m", "outside": "m", "settle": "s"}


class DesignError(SwarmshapeError, ValueError):
    """A specification that is malformed, or that no gains meet (one line)."""


class Infeasible(DesignError):
    """No gains meet the specification, or the solver failed: said in one line.

    ``sigma`` is the least common relaxation of the specifications (∞ when none was found).
    """

    def __init__(self, message: str, sigma: float = math.inf) -> None:
        super().__init__(message)
        self.sigma = sigma


def not_positive(v) -> str | None:
    """``v`` as said when it is not a finite positive number (a typed −5 as −5), else None."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        return f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else repr(v)
    return None


@dataclass(frozen=True, kw_only=True)
class Spec:
    """What the design must meet; None: not asked (``rate`` is always needed)."""

    rate: float
    max_force: float | None = None
    separation: float | None = None
    outside: float | None = None
    settle: float | None = None
    margin: float = RATE_MARGIN

    def __post_init__(self) -> None:
        for name in (*SPECS, "margin"):
            v = getattr(self, name)
            if (v is not None or name == "rate") and (said := not_positive(v)) is not None:
                raise DesignError(f"design: {name.replace('_', '-')}: expected a finite positive number, got {said}")

    def asked(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in SPECS if getattr(self, k) is not None}


@dataclass(frozen=True, kw_only=True)
class Constants:
    """The start's and the region's numbers for one choice of potentials, at the scenario's gains."""

    region: str
    pair: str
    region_rate: float  # λ_region (codegen.rate) at the scenario's α
    region_rate_min: float  # α k_l |∇f|² at the flattest boundary point
    pair_rate: float  # λ_pair at the scenario's γ
    contacts: int
    mass: tuple[float, float]  # λ_min(M), λ_max(M)
    Ks: tuple[float, float]  # min, max of K_s
    kp: float
    path_speed: float  # |ẋ_o(0)|
    V0: dict[str, float]  # coefficient per monomial of V(0) in (a, b, p), negative ones kept here
    force: np.ndarray  # (N, 8): |vector| per monomial of u_i(0) (FORCE_TERMS)
    V0_measured: float  # V(0) at the scenario's gains, as the simulator computes it
    separation_level: float | None = None  # γ k_p Q(separation) at the scenario's gains
    outside_level: float | None = None  # the largest V(0) at the scenario's α, k_p with E within ``outside``
    why: str = ""  # why a specification cannot be certified with these potentials
    separation_at: Callable[[float], float] | None = field(default=None, repr=False)  # d with γ k_p Q(d) = level
    outside_at: Callable[[float], float | None] | None = field(default=None, repr=False)  # the certified distance at a level
    start_rates: tuple[float, float] = (0.0, 0.0)  # the start's largest α ∂Δξ/∂x and γ Σ_j ∂Δρ_ij/∂x |eig|, scenario's gains
    excitation: tuple[float, float] = (0.0, 0.0)  # λ_min of the mean, λ_max of the largest L^½ YᵀY L^½ along the path
    bounds: tuple[tuple[str, float, float], ...] = ()  # the projection's box (21) of this option; () without
    factor: float = 1.0  # F: the estimates' factor the program charges, max |eig M⁻¹ M̂| (hi/M with bounds)
    correction: float = 1.0  # ρ: λ over the designed run against the program's (design_runs.py), ≥ 1

    @property
    def option(self) -> str:
        """This choice of potentials and bounds, in words."""
        box = ", ".join(f"{n} in [{lo:.3g}, {hi:.3g}]" for n, lo, hi in self.bounds)
        return f"region {self.region}, pair {self.pair}, " + (f"bounds {box}" if box else "no bounds")

    def listed(self) -> dict[str, object]:
        return {
            "region_potential": self.region,
            "pair_potential": self.pair,
            "lambda_region_per_alpha": self.region_rate,
            "lambda_region_min": self.region_rate_min,
            "lambda_pair": self.pair_rate,
            "contacts": self.contacts,
            "mass_min_max": list(self.mass),
            "path_speed_at_start": self.path_speed,
            "V0_terms": self.V0,
            "V0_at_scenario_gains": self.V0_measured,
            "largest_start_force_bound_at_scenario_gains": float(np.max(self.force.sum(axis=1))),
            "lambda_region_and_pair_at_start": list(self.start_rates),
            "excitation_mean_min_and_largest": list(self.excitation),
            "bounds": {n: [lo, hi] for n, lo, hi in self.bounds},
            "estimates_factor": self.factor,
            "measured_correction": self.correction,
        }


V0_TERMS = ("1", "a", "b", "a2", "b2", "ab", "pa", "pb", "il")
FORCE_TERMS = ("K", "Ka", "Kb", "pa", "pb", "1", "a", "b")


def _monomial(name: str, a, b, K, p, l=1.0):
    return {
        "1": 1.0, "a": a, "b": b, "a2": a**2, "b2": b**2, "ab": a * b, "pa": p * a, "pb": p * b,
        "K": K, "Ka": K * a, "Kb": K * b, "il": l**-1,
    }[name]  # fmt: skip


def v0_bound(c: Constants, a: float, b: float, p: float, l: float = 1.0) -> float:
    """The posynomial upper bound of V(0) at the multipliers (negative terms dropped)."""
    return sum(max(v, 0.0) * _monomial(k, a, b, 1.0, p, l) for k, v in c.V0.items())


def force_bound(c: Constants, a: float, b: float, K: float, p: float) -> np.ndarray:
    """The posynomial upper bound of |u_i(0)| at the multipliers, per robot."""
    mono = np.array([_monomial(k, a, b, K, p) for k in FORCE_TERMS])
    return c.force @ mono


def lam(c: Constants, a: float, b: float) -> float:
    """codegen/rate.py's boundary λ at the multipliers: a λ_region + n_c b λ_pair."""
    return a * c.region_rate + c.contacts * b * c.pair_rate


def start_lam(c: Constants, a: float, b: float) -> float:
    """λ's region and pair parts at the start's own states (robots outside, pairs closer than r): a λ_region,0 + b λ_pair,0."""
    return a * c.start_rates[0] + b * c.start_rates[1]


def loop_lambda(c: Constants, a: float, b: float, K: float) -> float:
    """The program's λ of the sampled loop, ``run_rate``'s form: F ρ max(boundary λ, the start's) + K K_s,max / M_min."""
    return c.factor * c.correction * max(lam(c, a, b), start_lam(c, a, b)) + K * c.Ks[1] / c.mass[0]


def with_bounds(c: Constants, sc, box: tuple[tuple[str, float, float], ...]) -> Constants | None:
    """``c`` for the option with the projection onto ``box``: F from :func:`estimates_factor`, None when
    a parameter of M is left unbounded."""
    F = estimates_factor(sc, box)
    return None if F is None else replace(c, bounds=tuple(box), factor=F)


def with_potentials(sc, region: str, pair: str):
    """The scenario with the region potential on every objective and the pair potential ``pair``."""
    raw = sc.raw
    keys = {"pair.potential": pair}
    reg = raw.get("region")
    if isinstance(reg, dict):
        keys["region.potential"] = region
    elif isinstance(reg, list):
        keys.update({f"region.{i + 1}.potential": region for i in range(len(reg))})
    for i in range(len(raw.get("objective", []))):
        keys[f"objective.{i + 1}.potential"] = region
    return sc.with_overrides(set=keys)


def _robot_at(backend, X, V, H, rho, rhod, swarm, a: float, b: float) -> dict[str, np.ndarray]:
    scaled = codegen.Swarm(swarm.alpha * a, swarm.theta)
    return backend.robot_terms(0.0, X, V, H, rho * b, rhod * b, scaled)


def _region_potential_sum(ctrl, gains, f: np.ndarray) -> np.ndarray:
    """Σ_l P_l(max(0, f_l)) per robot."""
    values = ctrl.values(gains)
    total = np.zeros(f.shape[0])
    for l, P in enumerate(ctrl.regional.objective_potentials):
        fn = sp.lambdify(F, P.xreplace(values), modules="numpy")
        total += np.broadcast_to(np.asarray(fn(np.maximum(f[:, l], 0.0)), dtype=float), total.shape)
    return total


def _mass(ctrl, theta: np.ndarray) -> tuple[float, float]:
    lo, hi = math.inf, 0.0
    for row in np.unique(theta, axis=0):
        M = ctrl.plant.M.xreplace(dict(zip(ctrl.theta, (sp.Float(v) for v in row))))
        if M.free_symbols:
            raise DesignError("design: the robot model's M depends on the state: K_s / M has no single value")
        eig = np.linalg.eigvalsh(np.array(M, dtype=float))
        lo, hi = min(lo, float(eig.min())), max(hi, float(eig.max()))
    return lo, hi


def constants(sc, region: str, pair: str, spec: Spec) -> Constants:
    """The numbers of the program for ``sc`` with the potentials ``region`` and ``pair``."""
    sc = with_potentials(sc, region, pair)
    setup = sc.setup()
    ctrl, gains = setup.controller, setup.gains
    design = codegen.build(ctrl, gains)
    backend = codegen.CasadiBackend(design)
    X, V, H, _ = initial_state(setup)
    N, n = X.shape
    swarm = codegen.Swarm(np.asarray(setup.alphas, dtype=float), np.tile(ctrl.model.true_values, (N, 1)))
    pi, pj = both_orders(pairs_within(X, gains.r))
    terms = backend.all_terms(0.0, X, V, H, pi, pj, swarm)
    rho, rhod, Q = terms["rho"], terms["rhodot"], terms["pair_Q"]
    Ks = np.broadcast_to(np.asarray(gains.Ks, dtype=float), (n,))
    PS = _region_potential_sum(ctrl, gains, terms["f"]) * swarm.alpha * gains.kp  # k_p α_i P_i at a = 1
    s, y, vq = [], [], []
    for a, b in POINTS:
        out = _robot_at(backend, X, V, H, rho, rhod, swarm, a, b)
        s.append(out["s"])
        y.append(out["u"] + Ks * out["s"] + gains.kp * out["Delta"])  # Y θ̂ (20)
        vq.append(out["V"] - a * PS)
    s, y, vq = np.array(s), np.array(y), np.array(vq)
    w, Sa, Sb = s[0], s[1] - s[0], s[2] - s[0]
    ya, yb = y[1] - y[0], y[2] - y[0]
    for k, (a, b) in enumerate(POINTS):
        scale = 1.0 + np.abs(s[k]).max() + np.abs(y[k]).max()
        if not (
            np.allclose(s[k], w + a * Sa + b * Sb, atol=1e-9 * scale)
            and np.allclose(y[k], y[0] + a * ya + b * yb, atol=1e-7 * scale)
        ):
            raise DesignError(
                "design: the robot model is not affine in the reference velocity and acceleration: its force has no posynomial bound here"
            )
    basis = np.array([[1.0, a, b, a * a, b * b, a * b] for a, b in POINTS])
    coef, *_ = np.linalg.lstsq(basis, vq, rcond=None)  # (6, N)
    if not np.allclose(basis @ coef, vq, rtol=1e-8, atol=1e-9 * (1.0 + np.abs(vq).max())):
        raise DesignError("design: V(0) is not quadratic in α and γ for this model: no posynomial bound here")
    total = coef.sum(axis=1)
    cQ = 0.5 * gains.gamma * gains.kp * float(np.sum(Q))
    L0 = np.broadcast_to(np.asarray(gains.L, dtype=float), (H.shape[1],))
    dtheta = swarm.theta - H
    c_theta = 0.5 * float(np.sum(dtheta**2 / L0))  # ½ Σ_i Δθ_iᵀ L⁻¹ Δθ_i (23), ∝ 1/l
    total[0] -= c_theta
    V0 = dict(zip(V0_TERMS, [*map(float, total), float(np.sum(PS)), cQ, c_theta]))
    force = np.stack(
        [np.linalg.norm(v, axis=1) for v in (Ks * w, Ks * Sa, Ks * Sb, gains.kp * Sa, gains.kp * Sb, y[0], ya, yb)], axis=1
    )
    rate = control_rate(design, sc.loop.slots(gains.r, gains.rN, n))
    if math.isnan(rate.region):
        raise DesignError("design: no interior point of the region at t = 0: the boundary rate λ_region is not known")
    measured = float(np.sum(terms["V"]) + cQ)
    at_start = run_rate(
        design, np.array([0.0]), X[None], V[None], H[None], swarm.alpha, ctrl.model.true_values,
        slots=sc.loop.slots(gains.r, gains.rN, n),
    )  # fmt: skip
    c = Constants(
        region=region, pair=pair, region_rate=rate.region, region_rate_min=rate.region_min, pair_rate=rate.pair, contacts=rate.contacts,
        mass=_mass(ctrl, swarm.theta), Ks=(float(Ks.min()), float(Ks.max())), kp=gains.kp,
        path_speed=float(np.linalg.norm(ctrl.path.at(0.0)[1])), V0=V0, force=force, V0_measured=measured,
        excitation=excitation(ctrl, L0, sc.duration), start_rates=(at_start.region_max, at_start.pair_max),
    )  # fmt: skip
    return _certified_levels(c, sc, setup, backend, swarm, (X, V, H), spec)


def certificate_at(sc, backend, swarm, start, V0: float):
    """sim/certified.py's bounds for a run that starts at ``start`` with V(0) = ``V0`` (its single sample)."""
    X, V, H = start
    setup = sc.setup()
    return certify(
        controller=setup.controller, gains=setup.gains, backend=backend, swarm=swarm, times=np.array([0.0]),
        X=X[None], V=V[None], H=H[None], lyapunov=np.array([V0]), min_distance=np.array([np.inf]), max_s=np.array([0.0]),
    )  # fmt: skip


def _bound(cert, quantity: str) -> float | None:
    for b in cert.bounds:
        if b.quantity == quantity:
            return b.bound
    return None


def _certified_levels(c: Constants, sc, setup, backend, swarm, start, spec: Spec) -> Constants:
    ctrl, gains = setup.controller, setup.gains
    why, sep_level, out_level = [], None, None
    if spec.separation is not None:
        if not ctrl.pair.unbounded_at_zero:
            why.append(f"the {c.pair} pair potential stays bounded as d → 0: V(0) certifies no separation")
        elif spec.separation >= gains.r:
            why.append(f"separation {spec.separation:g} m is not below r = {gains.r:g} m")
        else:
            Qf = sp.lambdify(D, ctrl.pair.distance_potential.xreplace(ctrl.values(gains)), modules="math")
            sep_level = gains.gamma * gains.kp * float(Qf(spec.separation))

            def separation_at(level: float) -> float:
                lo, hi = 0.0, gains.r
                for _ in range(200):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (lo, mid) if gains.gamma * gains.kp * float(Qf(mid)) < level else (mid, hi)
                return lo

    if spec.outside is not None:
        probe = certificate_at(sc, backend, swarm, start, c.V0_measured)
        if not probe.applies:
            why.append(f"nothing is certified for this design: {probe.reason}")
        else:
            out_level = _outside_level(sc, backend, swarm, start, spec.outside, c.V0_measured)
            if out_level is None:
                why.append(f"no V(0) keeps E within {spec.outside:g} m of the region")

    def outside_at(level: float) -> float | None:
        return _bound(certificate_at(sc, backend, swarm, start, level), "distance outside the region")

    return replace(
        c, separation_level=sep_level, outside_level=out_level, why="; ".join(why),
        separation_at=separation_at if sep_level is not None else None, outside_at=outside_at if out_level is not None else None,
    )  # fmt: skip


def _outside_level(sc, backend, swarm, start, outside: float, V0: float) -> float | None:
    """The largest V(0) (at the scenario's α, k_p) whose certified distance outside is ≤ ``outside``, by bisection in log V."""

    def fits(v: float) -> bool:
        d = _bound(certificate_at(sc, backend, swarm, start, v), "distance outside the region")
        return d is not None and d <= outside

    lo, hi = V0, V0
    while not fits(lo):
        lo /= 10.0
        if lo < 1e-12 * V0:
            return None
    while fits(hi) and hi < 1e12 * V0:
        lo, hi = hi, hi * 10.0
    for _ in range(14):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return lo


@dataclass(frozen=True, kw_only=True)
class Choice:
    """The solution for one choice of potentials: multipliers, the slowest rate, each spec's value."""

    constants: Constants
    a: float
    b: float
    K: float
    p: float
    slowest: float
    values: dict[str, float] = field(default_factory=dict)  # each spec's certified value at the solution
    l: float = 1.0

    @property
    def adaptation(self) -> float:
        """The estimates' convergence rate at the steady state, l λ_min(L^½ Ḡ L^½) / (K K_s,max), 1/s (:func:`adaptation_rate`)."""
        return adaptation_rate(self.constants, self.K, self.l)


def adaptation_rate(c: Constants, K: float, l: float) -> float:
    """The s–θ̂ loop (16), (21) with s fast: Δθ̇ ≈ −L Yᵀ K_s⁻¹ Y Δθ, so the estimates converge at
    l λ_min(L^½ Ḡ L^½) / (K K_s,max), Ḡ the mean of YᵀY along the path (persistent excitation)."""
    return l * c.excitation[0] / (K * c.Ks[1])


def spec_values(c: Constants, spec: Spec, a: float, b: float, K: float, p: float) -> dict[str, float]:
    """What the program certifies at the multipliers, per specification asked (the rate as the loop rate λ needs)."""
    out: dict[str, float] = {}
    M_lo, M_hi = c.mass
    out["rate"] = max(loop_lambda(c, a, b, K), (K * c.Ks[1] + p * c.kp) / M_lo) / spec.margin
    if spec.max_force is not None:
        out["max_force"] = float(np.max(force_bound(c, a, b, K, p)))
    out["settle"] = SETTLE_FACTOR / min(a * c.region_rate_min, c.contacts * b * c.pair_rate, K * c.Ks[0] / M_hi)
    return out


def _program(c: Constants, spec: Spec, relax: frozenset[str] = frozenset(), bounds_of: dict | None = None):
    """The geometric program: (variables, spec constraints by name as g ≤ 1 expressions, t ≤ ... constraints)."""
    import cvxpy as cp

    a, b, K, p, t, l = (cp.Variable(pos=True, name=n) for n in ("a", "b", "K", "p", "t", "l"))
    mono = {
        "1": 1.0,
        "a": a,
        "b": b,
        "a2": a**2,
        "b2": b**2,
        "ab": a * b,
        "pa": p * a,
        "pb": p * b,
        "K": K,
        "Ka": K * a,
        "Kb": K * b,
        "il": l**-1,
    }
    V0 = sum(v * mono[k] for k, v in c.V0.items() if v > 0)
    M_lo, M_hi = c.mass
    mr = spec.margin * spec.rate
    g: dict[str, list] = {
        "rate": [
            (c.factor * c.correction * (a * c.region_rate + c.contacts * c.pair_rate * b) + K * c.Ks[1] / M_lo) / mr,
            (K * c.Ks[1] + p * c.kp) / (M_lo * mr),
        ]
    }
    start = [r * v for r, v in zip(c.start_rates, (a, b)) if r > 0]  # DGP takes positive terms only
    if start:
        g["rate"].append((c.factor * c.correction * sum(start) + K * c.Ks[1] / M_lo) / mr)
    if spec.max_force is not None:
        keep = sorted({int(i) for col in c.force.T for i in np.argsort(col)[-8:]})
        g["max_force"] = [
            sum(c.force[i, j] * mono[name] for j, name in enumerate(FORCE_TERMS) if c.force[i, j] > 0) / spec.max_force
            for i in keep
        ]
    if spec.separation is not None:
        g["separation"] = [V0 / (b * p * c.separation_level)]
    if spec.outside is not None:
        g["outside"] = [V0 / (a * p * c.outside_level)]
    if spec.settle is not None:
        g["settle"] = [SETTLE_FACTOR / (spec.settle * t)]
    rates = [t <= a * c.region_rate_min, t <= c.contacts * c.pair_rate * b, t <= K * c.Ks[0] / M_hi]
    rates.append(p * c.kp <= K * c.Ks[0])  # k_p ≤ K_s: the damping on s stays ahead of the pull k_p Δ (the paper's 1 ≤ 30)
    if c.excitation[1] > 0:
        # the s–θ̂ loop M ṡ = −K_s s + Y Δθ, Δθ̇ = −L Yᵀ s (16), (21) has the modes M λ² + K_s λ + σ = 0,
        # σ an eigenvalue of L^½ YᵀY L^½: not oscillating while K_s² ≥ 4 M σ, at the path's stiffest moment
        rates.append(4 * M_hi * c.excitation[1] * l <= (K * c.Ks[0]) ** 2)
    else:  # nothing excites the estimates along the path: L stays the scenario's
        rates += [l <= 1.0, l >= 1.0]
    rates += [v >= 1e-6 for v in (a, b, K, p, l)] + [v <= 1e6 for v in (a, b, K, p, l)]  # keeps the logs finite
    return (a, b, K, p, t, l), g, rates


def _solve(problem, fallback: bool = True) -> str:
    import cvxpy as cp

    said = ""
    # Clarabel (cvxpy's default), then SCS where Clarabel gives up (``fallback``: SCS takes ~20 s here)
    for solver in (None, "SCS") if fallback else (None,):
        try:
            with warnings.catch_warnings():  # "Solution may be inaccurate": the status says it, and it is checked
                warnings.simplefilter("ignore")
                problem.solve(gp=True, solver=solver)
        except (cp.error.SolverError, ArithmeticError, ValueError) as exc:
            said = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            continue
        if problem.status in ("optimal", "optimal_inaccurate", "infeasible", "unbounded"):
            return problem.status
        said = f"status {problem.status}"
    raise Infeasible(f"design: the solver failed ({said})")


def least_slack(c: Constants, spec: Spec, only: str | None = None) -> tuple[float, dict[str, float]]:
    """min σ with every asked specification's g ≤ σ (``only``: that one relaxed, the others ≤ 1); σ and each g there."""
    import cvxpy as cp

    _, g, rates = _program(c, spec)
    sigma = cp.Variable(pos=True, name="sigma")
    cons = list(rates)
    for name, exprs in g.items():
        cons += [e <= (sigma if only in (None, name) else 1.0) for e in exprs]
    status = _solve(cp.Problem(cp.Minimize(sigma), cons))
    if status not in ("optimal", "optimal_inaccurate"):
        return math.inf, {}
    return float(sigma.value), {name: max(float(e.value) for e in exprs) for name, exprs in g.items()}


def solve(c: Constants, spec: Spec) -> Choice:
    """The gains for ``c`` that meet ``spec`` with the fastest slowest rate (then the largest a b K p), or DesignError."""
    import cvxpy as cp

    if c.why:
        raise Infeasible(f"design: {c.why}")
    (a, b, K, p, t, l), g, rates = _program(c, spec)
    variables = (a, b, K, p, l)

    def attempt(room: float, objective, fallback: bool) -> list[float] | None:
        cons = rates + [e <= room for exprs in g.values() for e in exprs]
        try:
            status = _solve(cp.Problem(cp.Maximize(objective), cons), fallback=fallback)
        except Infeasible:
            return None
        if status in ("optimal", "optimal_inaccurate") and all(v.value is not None for v in variables):
            return [float(v.value) for v in variables]
        return None

    # one problem: the fastest slowest rate t, and among the nearly fastest each gain as large as the
    # others leave room for, t (a b K p l)^ε (the two-stage form, max a b K p l with t ≥ (1 − 10⁻³) t*,
    # stalls Clarabel here); every specification tightened by TIGHTEN (a solver's tolerance)
    found = attempt(1 - TIGHTEN, t * (a * b * K * p * l) ** TIE_BREAK, fallback=False)
    if found is None:  # infeasible, or at the edge of feasibility: the least relaxation decides which
        sigma, _ = least_slack(c, spec)
        if not sigma <= 1 + 1e-6:
            raise Infeasible(explain(c, spec), sigma)
        found = attempt(1 - TIGHTEN if sigma <= 1 - 2 * TIGHTEN else 1.0, t, fallback=True)
        if found is None:
            raise Infeasible("design: the solver did not find the fastest gains (a solver failure)")
    va, vb, vK, vp, vl = found
    slowest = min(va * c.region_rate_min, c.contacts * c.pair_rate * vb, vK * c.Ks[0] / c.mass[1])
    return Choice(constants=c, a=va, b=vb, K=vK, p=vp, l=vl, slowest=slowest, values=spec_values(c, spec, va, vb, vK, vp))


def _safe(value: float, up: bool) -> str:
    """``value`` to 4 significant digits rounded the feasible way (up for "at least", down for "at most"),
    so that the value said is one the program accepts when asked for."""
    if not (math.isfinite(value) and value > 0):
        return f"{value:.4g}"
    scale = 10.0 ** (math.floor(math.log10(value)) - 3)
    return f"{(math.ceil if up else math.floor)(value / scale * (1 + (1e-9 if up else -1e-9))) * scale:.4g}"


def nearest(c: Constants, spec: Spec, name: str, sigma: float) -> str:
    """The value of specification ``name`` that the others leave feasible, σ being its least slack
    (rounded so that asking for it is feasible: :func:`_safe`)."""
    v = getattr(spec, name)
    if name in ("rate", "max_force", "settle"):
        return f"at least {_safe(v * sigma, up=True)} {UNITS[name]}"
    if name == "separation":
        return (
            f"at most {_safe(c.separation_at(c.separation_level * sigma), up=False)} m"
            if c.separation_at
            else "a smaller separation"
        )
    return f"at least {_safe(c.outside_at(c.outside_level * sigma), up=True)} m" if c.outside_at else "a larger distance"


def explain(c: Constants, spec: Spec) -> str:
    """One line: which specifications bind and the nearest value of each that the others leave feasible."""
    sigma, g = least_slack(c, spec)
    if not math.isfinite(sigma):
        return "design: the solver found no gains even with every specification relaxed (a solver failure)"
    binding = [k for k, v in g.items() if v >= sigma * (1 - 1e-3)]
    asked = spec.asked()
    said = " and ".join(f"{k.replace('_', '-')} {asked[k]:g} {UNITS[k]}" for k in binding)
    alone = []
    for k in binding:
        s_k, _ = least_slack(c, spec, only=k)
        if math.isfinite(s_k):
            alone.append(f"{k.replace('_', '-')} {nearest(c, spec, k, s_k)}")
        else:
            alone.append(f"{k.replace('_', '-')}: no value alone")
    fix = "; ".join(alone) if alone else f"relax them together by a factor {sigma:.3g}"
    return (
        f"design: {said} cannot be met together ({c.option}; the least common relaxation is ×{sigma:.3g}): "
        f"the nearest feasible value with the other specifications kept: {fix}"
    )
