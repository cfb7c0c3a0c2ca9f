"""Automatic derivation of every controller term, (4)–(29).

:func:`derive` turns a region, a path, an optional region motion and a robot model into
a :class:`Controller`: symbolic per-robot terms in ``(t, x_i, ẋ_i, θ̂_i, Δρ_i, Δρ̇_i)``
and per-pair terms in ``(x_i, x_j, ẋ_i, ẋ_j)``.  The swarm is assembled numerically by
summing pair terms over a neighbour list; there is never a graph over all N² pairs.

Gains stay symbols (``K_s1``, ``k_p``, ``gamma``, ``alpha_i``, ``L_1``, ``k_1``, ``r``,
``k_ij``) so terms read like the paper; :meth:`Controller.values` maps a
:class:`Gains` to numbers for them.

Conventions: ``max(0, f)`` is ``Max(0, f)``; its time derivative is
``Heaviside(f, 0) ḟ``, taking the value 0 on the switching surface f = 0.  Δξ, Δρ, u
and V are continuous across f = 0 and g = 0; Δ̇ (15), and through ẍ_r also u (20) and
θ̂̇ (21), jump there by the bounded amount ``k_l ḟ ∇f_l`` (the one-sided limits
differ), which is why (15) is piecewise and why the integrator needs step control.

The whole-swarm V (23) is ``Σ_i V_i + ½ γ k_p Σ_i Σ_{j∈N_i} Q_ij``, and the closed
form (29) is ``Σ_i V̇_i``.  With parameter bounds (``derive(..., bounds=...)``) the
adaptation law (21) is projected onto the box and V̇ = (29) + Π with Π ≤ 0
(:func:`_adaptive_law_layers`, :attr:`LayeredTerms.projection`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace

import sympy as sp

from . import potentials
from .bounds import Bounds, parameter_bounds
from .errors import DesignError
from .expr import TIME, body_symbols
from .kinks import almost_everywhere, deltas_removable
from .model import RobotModel, mass_damper, reference_symbols, robot_symbols
from .motion import Motion, Path
from .region import Region
from .terms import Controller, Layer, LayeredTerms, PairTerms, PlantTerms, RegionTerms


def max0(f: sp.Expr) -> sp.Expr:
    """``max(0, f)`` of (5) and (11)."""
    return sp.Max(sp.Integer(0), f)


def step(f: sp.Expr) -> sp.Expr:
    """d max(0, f)/df with the value 0 at f = 0."""
    return sp.Heaviside(f, sp.Integer(0))


def _vec(prefix: str, n: int) -> sp.Matrix:
    return sp.Matrix([sp.Symbol(f"{prefix}{k + 1}", real=True) for k in range(n)])


def derive(
    region: Region,
    path: Path | None = None,
    motion: Motion | None = None,
    model: RobotModel | None = None,
    moving_offsets: dict[int, sp.Matrix] | None = None,
    pair_potential: str | sp.Expr = "paper",
    bounds: Mapping[str, Sequence[float]] | None = None,
) -> Controller:
    """Derive every controller term for ``region`` along ``path`` (Sections 2–6).

    Parameters
    ----------
    region
        The objectives f_l ≤ 0 (2).
    path
        x_o(t); default the paper's (t, 2 sin t).
    motion
        Rotation and scaling of the region, remark (33), and whether its material velocity
        is fed forward in ẋ_r (docs/theory.md §7); default none.
    model
        Robot model (1); default the mass–damper (34).
    moving_offsets
        Time-dependent extra offsets c_l(t) by objective index.  They break the premise
        ẋ_ol = ẋ_o of (24)–(29); the verifier uses them to show that it notices.
    pair_potential
        Q(d) of the pair term (11): ``"paper"`` ((k_ij/2)(r² − d²)²), ``"barrier"``
        ((k_ij/2)(r² − d²)² r²/d², unbounded as d → 0) or an expression in d, r and kij
        (a string for the safe parser or SymPy in :mod:`~swarmshape.symbolic.potentials`'
        symbols), taken for d < r; its conditions are checked here with r = k_ij = 1 where
        SymPy cannot prove them for every r, k_ij > 0.  The objectives' region potentials
        are each :class:`~swarmshape.symbolic.region.Objective`'s.
    bounds
        ``{parameter name: (lo, hi)}`` (names as in ``model.parameters``, e.g.
        ``{"M": (0.2, 5.0)}``; any subset): the adaptation law (21) becomes its projection
        onto the box, V̇ ≤ (29) (:func:`parameter_bounds`, :func:`_adaptive_law_layers`).
        Default none: the paper's law.

    Returns
    -------
    Controller
        Per-robot terms (7), (13)–(21), (23), (29) and per-pair terms (8)–(12).  When
        every objective is C¹ the derivatives of ``Max``, ``Min``, ``Abs``, ``Heaviside``
        and ``sign`` inside f_l are taken almost everywhere (no ``DiracDelta``: see
        :func:`~swarmshape.symbolic.kinks.almost_everywhere`); otherwise the
        ``DiracDelta`` terms stay and code generation refuses them.
    """
    n = region.dimension
    path = path or Path.paper(n)
    motion = motion or Motion(n)
    model = model or mass_damper(n)
    for what, dim in (("path", path.dimension), ("motion", motion.dimension), ("model", model.dimension)):
        if dim != n:
            raise DesignError(f"{what}.dimension: expected {n} (the region's), got {dim}")
    box = parameter_bounds(bounds, model, warn=True)
    sym = _Symbols.of(region, model)
    bodies = _body_coordinates(region, path, motion, sym.x, moving_offsets)
    regional = _region_terms(region, bodies, sym)
    layered = _layered_terms(path, motion, model, sym, regional, box)
    plant = PlantTerms(M=model.M, force=layered.u - model.C * sym.v - model.D * sym.v - model.g)
    pair = _pair_terms(sym, pair_potential)
    ctrl = Controller(
        region=region,
        path=path,
        motion=motion,
        model=model,
        **sym.as_kwargs(),
        regional=regional,
        layered=layered,
        plant=plant,
        pair=pair,
        bounds=box,
    )
    return _almost_everywhere_terms(ctrl)


@dataclass(frozen=True, kw_only=True)
class _Symbols:
    """The symbols every term is written in: the per-robot inputs, parameters and gains."""

    t: sp.Symbol
    x: sp.Matrix
    v: sp.Matrix
    theta_hat: sp.Matrix
    rho: sp.Matrix
    rho_dot: sp.Matrix
    alpha: sp.Symbol
    theta: sp.Matrix
    Ks: sp.Matrix
    kp: sp.Symbol
    gamma: sp.Symbol
    L: sp.Matrix
    k: sp.Matrix
    r: sp.Symbol
    kij: sp.Symbol

    @classmethod
    def of(cls, region: Region, model: RobotModel) -> _Symbols:
        n, p = region.dimension, len(model.parameters)
        xs, vs = robot_symbols(n, "i")
        alpha, kp, gamma = sp.symbols("alpha_i k_p gamma", positive=True)
        r, kij = sp.symbols("r k_ij", positive=True)
        return cls(
            t=TIME,
            x=sp.Matrix(xs),
            v=sp.Matrix(vs),
            theta_hat=sp.Matrix([sp.Symbol(f"{s.name}hat", real=True) for s in model.parameters]),
            rho=_vec("rho_i", n),
            rho_dot=_vec("rhodot_i", n),
            alpha=alpha,
            theta=sp.Matrix(model.parameters),
            Ks=sp.Matrix([sp.Symbol(f"K_s{k + 1}", positive=True) for k in range(n)]),
            kp=kp,
            gamma=gamma,
            L=sp.Matrix([sp.Symbol(f"L_{k + 1}", positive=True) for k in range(p)]),
            k=sp.Matrix([sp.Symbol(f"k_{k + 1}", positive=True) for k in range(len(region))]),
            r=r,
            kij=kij,
        )

    def as_kwargs(self) -> dict[str, sp.Symbol | sp.Matrix]:
        """The symbols by name, as :class:`Controller` takes them."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _body_coordinates(
    region: Region, path: Path, motion: Motion, x: sp.Matrix, moving_offsets: dict[int, sp.Matrix] | None
) -> tuple[sp.Matrix, ...]:
    """z_il = A(t)(x_i − x_o(t)) − c_l per objective, with the body map of (33)."""
    rel = motion.body_map * (x - path.position)
    bodies = []
    for l, obj in enumerate(region.objectives):
        z = rel - sp.Matrix(obj.offset).applyfunc(lambda c: sp.Rational(repr(c)))
        if moving_offsets and l in moving_offsets:
            z = z - sp.Matrix(moving_offsets[l])
        bodies.append(z)
    return tuple(bodies)


def _region_terms(region: Region, bodies: tuple[sp.Matrix, ...], sym: _Symbols) -> RegionTerms:
    """f_l (2), ∇f_l, P_G (4)–(5), Δξ (6)–(7) and dΔξ/dt along the motion.

    With P_l the objective's potential, P_G = Σ_l P_l(max0 f_l), Δξ = Σ_l P_l′(max0 f_l) ∇f_l and
    dΔξ/dt = Σ_l P_l″(max0 f_l) H(f_l) ḟ_l ∇f_l + P_l′(max0 f_l) d∇f_l/dt, right for f_l ≤ 0 too
    since P_l(0) = P_l′(0) = 0.  The paper's P_l = (k_l/2) f² keeps its own written form.
    """
    n, t, x, v, kl = region.dimension, sym.t, sym.x, sym.v, sym.k
    zsym = body_symbols(n)
    fs = [obj.expr.subs(dict(zip(zsym, z)), simultaneous=True) for obj, z in zip(region.objectives, bodies)]
    grads = [sp.Matrix([fl]).jacobian(x).T for fl in fs]
    pots = tuple(obj.potential_expression.xreplace({potentials.K: kl[l]}) for l, obj in enumerate(region.objectives))
    P, xi, xi_dot = [], [], []
    for l, obj in enumerate(region.objectives):
        # ḟ = ∂f/∂t + ∇f·ẋ and d∇f/dt = ∂∇f/∂t + ∇²f ẋ.
        fdot = fs[l].diff(t) + (grads[l].T * v)[0]
        grad_dot = grads[l].diff(t) + grads[l].jacobian(x) * v
        m = max0(fs[l])
        if obj.potential_name == "paper":
            P.append(kl[l] / 2 * m**2)
            xi.append(kl[l] * m * grads[l])
            xi_dot.append(kl[l] * (step(fs[l]) * fdot * grads[l] + m * grad_dot))
            continue
        d1, d2 = (sp.diff(pots[l], potentials.F, q).xreplace({potentials.F: m}) for q in (1, 2))
        P.append(pots[l].xreplace({potentials.F: m}))
        xi.append(d1 * grads[l])
        xi_dot.append(d2 * step(fs[l]) * fdot * grads[l] + d1 * grad_dot)
    return RegionTerms(
        body=bodies,
        f=sp.Matrix(fs),
        grad_f=tuple(grads),
        potential=sum(P, sp.Integer(0)),
        xi=sum(xi, sp.zeros(n, 1)),
        xi_dot=sum(xi_dot, sp.zeros(n, 1)),
        objective_potentials=pots,
    )


@dataclass(frozen=True, kw_only=True)
class _Placeholders:
    """Symbols standing for the layers Δξ, Δξ̇, Δ, Δ̇, w, ẇ, ẋ_r, ẍ_r and s in the later layers."""

    xi: sp.Matrix
    xi_dot: sp.Matrix
    Delta: sp.Matrix
    Delta_dot: sp.Matrix
    w: sp.Matrix
    w_dot: sp.Matrix
    xr_dot: sp.Matrix
    xr_ddot: sp.Matrix
    s: sp.Matrix

    @classmethod
    def of(cls, n: int) -> _Placeholders:
        w_sym, a_sym = reference_symbols(n)
        return cls(
            xi=_vec("Δξ_i", n),
            xi_dot=_vec("Δξdot_i", n),
            Delta=_vec("Δ_i", n),
            Delta_dot=_vec("Δdot_i", n),
            w=_vec("w_i", n),
            w_dot=_vec("wdot_i", n),
            xr_dot=sp.Matrix(w_sym),
            xr_ddot=sp.Matrix(a_sym),
            s=_vec("s_i", n),
        )


def _reference_layers(path: Path, motion: Motion, sym: _Symbols, regional: RegionTerms, ph: _Placeholders) -> list[Layer]:
    """Δξ (7), Δ (13), the reference velocity ẋ_r (13), its rate ẍ_r (15) and s (16).

    With ``motion.feedforward`` the reference velocity carries the region's material
    velocity at the robot instead of the path's, ẋ_ri = w(x_i, t) − Δ_i, and its rate
    ẍ_ri = ẇ − Δ̇_i with ẇ = ∂w/∂t + (∂w/∂x_i) ẋ_i along the motion (docs/theory.md §7):
    velocities only, as for Δ̇_i.
    """
    layers: list[Layer] = [
        ("Delta xi (7)", ph.xi, regional.xi),
        ("d/dt Delta xi", ph.xi_dot, regional.xi_dot),
        ("Delta (13)", ph.Delta, sym.alpha * ph.xi + sym.gamma * sym.rho),
        ("d/dt Delta", ph.Delta_dot, sym.alpha * ph.xi_dot + sym.gamma * sym.rho_dot),
    ]
    if motion.feedforward:
        w = motion.material_velocity(path, sym.x)
        layers += [
            ("w (material velocity, 33)", ph.w, w),
            ("d/dt w", ph.w_dot, almost_everywhere(w.diff(sym.t)) + w.jacobian(sym.x) * sym.v),  # as Path.acceleration
            ("xdot_r (13)", ph.xr_dot, ph.w - ph.Delta),
            ("xddot_r (15)", ph.xr_ddot, ph.w_dot - ph.Delta_dot),
        ]
    else:
        layers += [
            ("xdot_r (13)", ph.xr_dot, path.velocity - ph.Delta),
            ("xddot_r (15)", ph.xr_ddot, path.acceleration - ph.Delta_dot),
        ]
    return [*layers, ("s (16)", ph.s, sym.v - ph.xr_dot)]


def _adaptive_law_layers(model: RobotModel, sym: _Symbols, ph: _Placeholders, bounds: Bounds) -> list[Layer]:
    """The regressor Y (19), the control law u (20) and the adaptation law θ̂̇ (21).

    Without bounds θ̂̇ = τ = −L Yᵀ s (21).  With bounds [lo_k, hi_k] on some θ_k the law is
    the discontinuous projection of τ onto the box (L is diagonal, so per component):

        θ̂̇_k = τ_k (1 − H(θ̂_k − hi_k; 1) H(τ_k; 0) − H(lo_k − θ̂_k; 1) H(−τ_k; 0)),

    i.e. θ̂̇_k = 0 when θ̂_k ≥ hi_k and τ_k > 0 or θ̂_k ≤ lo_k and τ_k < 0, else τ_k; H(u; h0)
    is ``Heaviside(u, h0)``, with the value h0 at u = 0 (on the bound the step counts).  The
    two switches exclude each other (lo_k < hi_k), so at most one is 1.

    What the projection adds to V̇, by hand from V (23): θ is constant, so the parameter
    part ½ (θ − θ̂)ᵀ L⁻¹ (θ − θ̂) changes at −(θ − θ̂)ᵀ L⁻¹ θ̂̇.  The closed loop (1), (20)
    with Y θ = M ẍ_r + C ẋ_r + D ẋ_r + g (19) is M ṡ + (C + D) s = −K_s s − k_p Δ − Y (θ − θ̂),
    so (with Ṁ − 2C skew) d(½ sᵀ M s)/dt = −sᵀ(K_s + D)s − k_p sᵀΔ − sᵀ Y (θ − θ̂), and the
    steps (24)–(28) turn the rest into (29) exactly as in the paper.  Hence

        V̇ = (29) − sᵀ Y (θ − θ̂) − (θ − θ̂)ᵀ L⁻¹ θ̂̇ = (29) − (θ − θ̂)ᵀ L⁻¹ (θ̂̇ − τ) = (29) + Π,

    using sᵀ Y (θ − θ̂) = −(θ − θ̂)ᵀ L⁻¹ τ.  Per component θ̂̇_k − τ_k = −τ_k A_k with A_k
    the active switch, so Π = Σ_k (θ_k − θ̂_k) τ_k A_k / L_k: at the upper bound θ̂_k ≥ hi_k ≥ θ_k
    and τ_k > 0, at the lower θ̂_k ≤ lo_k ≤ θ_k and τ_k < 0; each term is ≤ 0 when the true
    θ_k lies in [lo_k, hi_k], so V̇ ≤ (29).  The last layer, ``projection`` Π, is robot i's share.
    """
    Y = model.regressor  # in (x_i, ẋ_i, ẋ_ri, ẍ_ri)
    tau = -sp.diag(*sym.L) * Y.T * ph.s
    layers: list[Layer] = [
        ("Y (19)", None, Y),
        ("u (20)", None, -sp.diag(*sym.Ks) * ph.s - sym.kp * ph.Delta + Y * sym.theta_hat),
    ]
    if not bounds:
        return [*layers, ("thetahat_dot (21)", None, tau)]
    tau_ph = _vec("tau_i", len(sym.theta_hat))
    law, projection = [], sp.Integer(0)
    for theta, th, tk, Lk in zip(sym.theta, sym.theta_hat, tau_ph, sym.L):
        if str(theta) not in bounds:
            law.append(tk)
            continue
        lo, hi = (sp.Rational(repr(b)) for b in bounds[str(theta)])
        up = sp.Heaviside(th - hi, sp.Integer(1)) * sp.Heaviside(tk, sp.Integer(0))
        down = sp.Heaviside(lo - th, sp.Integer(1)) * sp.Heaviside(-tk, sp.Integer(0))
        law.append(tk * (1 - up - down))
        # −(θ_k − θ̂_k)(θ̂̇_k − τ_k)/L_k with θ̂̇_k − τ_k = −τ_k (up + down), written without
        # the cancellation τ_k − τ_k, so that its sign is exact in floating point.
        projection += (theta - th) * tk * (up + down) / Lk
    return [
        *layers,
        ("tau (21)", tau_ph, tau),
        ("thetahat_dot (21), projected", None, sp.Matrix(law)),
        ("projection Pi: Vdot = (29) + Pi", None, projection),
    ]


def _lyapunov_layers(model: RobotModel, sym: _Symbols, regional: RegionTerms, ph: _Placeholders) -> list[Layer]:
    """Robot i's share of V (23) and of its closed-form derivative (29)."""
    s, dtheta = ph.s, sym.theta - sym.theta_hat
    V = (s.T * model.M * s)[0] / 2 + (dtheta.T * sp.diag(*sym.L).inv() * dtheta)[0] / 2 + sym.alpha * sym.kp * regional.potential
    Vdot = -(s.T * sp.diag(*sym.Ks) * s)[0] - (s.T * model.D * s)[0] - sym.kp * (ph.Delta.T * ph.Delta)[0]
    return [("V_i (23)", None, V), ("Vdot_i (29)", None, Vdot)]


def _back_substitute(layers: list[Layer]) -> list[sp.Expr | sp.Matrix]:
    """Each layer's definition in the inputs, substituting the layers before it."""
    explicit = []
    back: dict[sp.Symbol, sp.Expr] = {}
    for _, sym, definition in layers:
        value = definition.xreplace(back) if back else definition
        explicit.append(value)
        if sym is not None:
            back.update(dict(zip(sym, value)))
    return explicit


def _layered_terms(
    path: Path, motion: Motion, model: RobotModel, sym: _Symbols, regional: RegionTerms, bounds: Bounds
) -> LayeredTerms:
    """(13)–(29) as the paper writes them, layer on layer, and explicitly."""
    ph = _Placeholders.of(len(sym.x))
    layers = _reference_layers(path, motion, sym, regional, ph) + _adaptive_law_layers(model, sym, ph, bounds)
    layers += _lyapunov_layers(model, sym, regional, ph)
    explicit = dict(zip((name for name, _, _ in layers), _back_substitute(layers)))
    if bounds:
        explicit["thetahat_dot (21)"] = explicit["thetahat_dot (21), projected"]
    projection = explicit.get("projection Pi: Vdot = (29) + Pi", sp.Integer(0))
    Delta, Delta_dot, xr_dot, xr_ddot, s, Y, u, theta_hat_dot, V, Vdot = (
        explicit[name]
        for name in (
            "Delta (13)",
            "d/dt Delta",
            "xdot_r (13)",
            "xddot_r (15)",
            "s (16)",
            "Y (19)",
            "u (20)",
            "thetahat_dot (21)",
            "V_i (23)",
            "Vdot_i (29)",
        )
    )
    return LayeredTerms(
        Delta=Delta,
        Delta_dot=Delta_dot,
        xr_dot=xr_dot,
        xr_ddot=xr_ddot,
        s=s,
        Y=Y,
        u=u,
        theta_hat_dot=theta_hat_dot,
        V=V,
        Vdot=Vdot,
        projection=projection,
        definitions=tuple(layers),
    )


def _pair_terms(sym: _Symbols, pair_potential: str | sp.Expr = "paper") -> PairTerms:
    """g_ij (8), the pair force (12), its time derivative and the pair potential (11).

    For a pair potential Q(d) other than the paper's, with d = ‖Δx_ij‖: the force is
    ∂Q/∂x_i = H(g_ij) Q′(d)/d Δx_ij (the paper's k_ij max(0, g)(−2Δx) is this for its Q),
    its rate H(g_ij) times the derivative of the smooth Q′(d)/d Δx_ij along ẋ_i, ẋ_j, and
    the potential H(g_ij) Q(d): the switching stays written through g_ij = r² − d² (8).
    """
    x, v, r, kij = sym.x, sym.v, sym.r, sym.kij
    xjs, vjs = robot_symbols(len(x), "j")
    xj, vj = sp.Matrix(xjs), sp.Matrix(vjs)
    dx, dv = x - xj, v - vj
    g = r**2 - (dx.T * dx)[0]
    grad_g = -2 * dx
    gdot = (grad_g.T * dv)[0]
    name, Q = potentials.pair_potential(pair_potential, field="pair_potential")
    if name == "expression":
        report = potentials.pair_conditions(Q, subject="Q(d)")
        if not report.ok:
            raise DesignError(
                f"pair_potential: expected Q(r) = 0, Q′(r) = 0, Q′(d) ≤ 0 on (0, r) and Q C¹ on (0, r], "
                f"got {sp.sstr(Q)}: {report.failure()}"
            )
    common = dict(
        xi=x, xj=xj, vi=v, vj=vj, g=g, grad_g=grad_g, distance_potential=Q,
        unbounded_at_zero=potentials.unbounded_at_zero(Q), potential_name=name,
    )  # fmt: skip
    if name == "paper":
        return PairTerms(
            **common,
            force=kij * max0(g) * grad_g,
            force_dot=kij * (step(g) * gdot * grad_g + max0(g) * (-2 * dv)),
            potential=kij / 2 * max0(g) ** 2,
        )
    dist = {potentials.D: sp.sqrt((dx.T * dx)[0])}
    smooth = (sp.diff(Q, potentials.D) / potentials.D).xreplace(dist) * dx
    smooth_dot = smooth.jacobian(x) * v + smooth.jacobian(xj) * vj
    return PairTerms(**common, force=step(g) * smooth, force_dot=step(g) * smooth_dot, potential=step(g) * Q.xreplace(dist))


def _terms_almost_everywhere(value: object) -> object:
    """``value`` (a term, a tuple of terms or of layers) without ``DiracDelta``."""
    if isinstance(value, (sp.Basic, sp.MatrixBase)):
        return almost_everywhere(value)
    if isinstance(value, tuple):
        return tuple(_terms_almost_everywhere(v) for v in value)
    return value


def _almost_everywhere_terms(ctrl: Controller) -> Controller:
    """The derived terms with their ``DiracDelta`` removed, when the C¹ premise holds.

    A post-processing step on the finished terms (every group, the layer definitions
    included); a design whose terms have no ``DiracDelta`` is returned unchanged.
    """
    groups = {name: getattr(ctrl, name) for name in ("regional", "layered", "plant", "pair")}
    has = {name: any(_has_delta(getattr(g, f.name)) for f in fields(g)) for name, g in groups.items()}
    if not any(has.values()) or not deltas_removable(ctrl.region):
        return ctrl
    cleaned = {
        name: replace(g, **{f.name: _terms_almost_everywhere(getattr(g, f.name)) for f in fields(g)})
        for name, g in groups.items()
        if has[name]
    }
    return replace(ctrl, **cleaned)


def _has_delta(value: object) -> bool:
    if isinstance(value, (sp.Basic, sp.MatrixBase)):
        return value.has(sp.DiracDelta)
    return isinstance(value, tuple) and any(_has_delta(v) for v in value)
