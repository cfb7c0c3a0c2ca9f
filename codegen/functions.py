"""Numeric functions of a design: per-robot and per-pair CasADi functions.

:func:`build` turns a :class:`symbolic.Controller` and its :class:`symbolic.Gains` into
a :class:`Design` holding two CasADi functions, the only graphs ever built:

* ``robot(t, x, v, thetahat, rho, rhodot, alpha, theta)`` →
  ``(acc, thetahat_dot, u, Delta, s, V, Vdot, f, xi)``: the closed loop of one robot,
  (1) with (13)–(21), its share of V (23) and of the closed form (29), its objective
  values and Δξ (7).  ``acc`` solves ``M(x; θ) ẍ = u − C ẋ − D ẋ − g`` with the true θ.
* ``pair(xi, xj, vi, vj)`` → ``(force, force_dot, Q)``: robot j's contribution to Δρ_i
  (12), its time derivative, and the pair potential (11).

The swarm is assembled from a neighbour list of ordered pairs (i, j): Δρ_i is the sum
of ``force`` over the pairs whose first index is i.  Gains are numbers in the graph;
α_i and θ_i are inputs so that robots may differ.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import sympy as sp
from swarmshape.symbolic import Controller, Gains
from swarmshape.symbolic.controller import PairTerms
from swarmshape.symbolic.store import stored

from .translate import TimeHoisting, Translator

ROBOT_INPUTS = ("t", "x", "v", "thetahat", "rho", "rhodot", "alpha", "theta")
ROBOT_OUTPUTS = ("acc", "thetahat_dot", "u", "Delta", "s", "V", "Vdot", "f", "xi")
PAIR_INPUTS = ("xi", "xj", "vi", "vj")
PAIR_OUTPUTS = ("force", "force_dot", "Q")


@dataclass(frozen=True, eq=False)
class Design:
    """CasADi functions of one design (controller + gains), with a content key.

    ``key`` hashes the serialised functions, so two designs share compiled code only
    when their numeric functions are identical.
    """

    controller: Controller = field(repr=False)
    gains: Gains
    robot: ca.Function = field(repr=False)
    pair: ca.Function = field(repr=False)
    key: str
    antisymmetric: bool = False  # force and force_dot of (j, i) are minus those of (i, j), proved

    @property
    def n(self) -> int:
        return self.controller.dimension

    @property
    def p(self) -> int:
        return len(self.controller.model.parameters)

    @property
    def m(self) -> int:
        return len(self.controller.region)

    @cached_property
    def robot_jacobian(self) -> ca.Function:
        """∂(acc, θ̂̇)/∂(x, v, θ̂, Δρ, Δρ̇) of one robot, exact (CasADi AD)."""
        ins = self.robot.sx_in()
        outs = self.robot.call(ins)
        y = ca.vertcat(outs[0], outs[1])
        z = ca.vertcat(*ins[1:6])
        return ca.Function("ss_robot_jac", ins, [ca.jacobian(y, z)], list(ROBOT_INPUTS), ["jac"])

    @cached_property
    def pair_jacobian(self) -> ca.Function:
        """∂(force, force_dot)/∂(xi, xj, vi, vj) of one pair, exact (CasADi AD)."""
        ins = self.pair.sx_in()
        outs = self.pair.call(ins)
        return ca.Function(
            "ss_pair_jac", ins, [ca.jacobian(ca.vertcat(outs[0], outs[1]), ca.vertcat(*ins))], list(PAIR_INPUTS), ["jac"]
        )


def _sx(name: str, rows: int) -> ca.SX:
    return ca.SX.sym(name, rows)


def robot_expressions(ctrl: Controller) -> dict[str, sp.Expr | sp.Matrix]:
    """The SymPy expressions behind each output of the robot function."""
    return {
        "acc": ctrl.plant.M.LUsolve(ctrl.plant.force),
        "thetahat_dot": ctrl.layered.theta_hat_dot,
        "u": ctrl.layered.u,
        "Delta": ctrl.layered.Delta,
        "s": ctrl.layered.s,
        "V": ctrl.layered.V,
        "Vdot": ctrl.layered.Vdot,
        "f": ctrl.regional.f,
        "xi": ctrl.regional.xi,
    }


def build(ctrl: Controller, gains: Gains) -> Design:
    """CasADi functions for ``ctrl`` with the numbers of ``gains`` (Sections 2–6).

    Parameters
    ----------
    ctrl
        A derived controller (:func:`symbolic.derive`).
    gains
        The numeric gains; α is an input of the robot function (one value per robot).

    Returns
    -------
    Design
    """
    n = ctrl.dimension
    ins, tr = _robot_translator(ctrl, gains)
    M = ca.sparsify(tr(ctrl.plant.M))
    acc = ca.solve(M, tr(ctrl.plant.force))
    outs = [acc] + [tr(e) for k, e in robot_expressions(ctrl).items() if k != "acc"]
    robot = ca.Function("ss_robot", ins, outs, list(ROBOT_INPUTS), list(ROBOT_OUTPUTS))

    pt = ctrl.pair
    xi, xj, vi, vj = _sx("xi", n), _sx("xj", n), _sx("vi", n), _sx("vj", n)
    pmap: dict[sp.Symbol, ca.SX] = {}
    for syms, sx in ((pt.xi, xi), (pt.xj, xj), (pt.vi, vi), (pt.vj, vj)):
        pmap.update({s: sx[k] for k, s in enumerate(syms)})
    pmap.update({s: ca.SX(val) for s, val in ctrl.values(gains).items()})
    ptr = Translator(pmap)
    pair = ca.Function(
        "ss_pair",
        [xi, xj, vi, vj],
        [ptr(pt.force), ptr(pt.force_dot), ptr(pt.potential)],
        list(PAIR_INPUTS),
        list(PAIR_OUTPUTS),
    )
    key = hashlib.sha256((robot.serialize() + pair.serialize()).encode()).hexdigest()[:20]
    return Design(ctrl, gains, robot, pair, key, pair_antisymmetric(pt))


def _robot_translator(ctrl: Controller, gains: Gains) -> tuple[list[ca.SX], Translator]:
    """The robot function's inputs (:data:`ROBOT_INPUTS`) and a translator over them, gains as numbers."""
    n, p = ctrl.dimension, len(ctrl.model.parameters)
    t, x, v, th = _sx("t", 1), _sx("x", n), _sx("v", n), _sx("thetahat", p)
    rho, rhod, alpha, theta = _sx("rho", n), _sx("rhodot", n), _sx("alpha", 1), _sx("theta", p)
    mapping: dict[sp.Symbol, ca.SX] = {ctrl.t: t, ctrl.alpha: alpha}
    for syms, sx in ((ctrl.x, x), (ctrl.v, v), (ctrl.theta_hat, th), (ctrl.rho, rho), (ctrl.rho_dot, rhod), (ctrl.theta, theta)):
        mapping.update({s: sx[k] for k, s in enumerate(syms)})
    mapping.update({s: ca.SX(val) for s, val in ctrl.values(gains).items()})
    return [t, x, v, th, rho, rhod, alpha, theta], Translator(mapping)


def robot_dynamics(design: Design) -> tuple[ca.Function, ca.Function]:
    """What an integrator needs of a robot, with the terms of t alone computed once per time.

    Returns ``(ss_time, ss_robot_dyn)``: ``ss_time(t) -> tau``, the largest subexpressions
    of the robot's dynamics that depend on t alone (the region's path: :class:`TimeHoisting`),
    and ``ss_robot_dyn(t, x, v, thetahat, rho, rhodot, alpha, theta, tau) -> (acc,
    thetahat_dot, f)``, the robot function's (1), (20), (21) and objective values without
    V, V̇ and the other outputs, which CasADi would otherwise compute at every stage (129
    of its 179 instructions on the paper's circle).  On the paper's circle ``tau`` holds the
    centre's path, so ``sin`` and ``cos`` run once per evaluation of the swarm instead of
    once per robot.  ``tau`` is empty on a fixed region.
    """
    ctrl, gains = design.controller, design.gains
    ins, tr = _robot_translator(ctrl, gains)
    hoist = TimeHoisting(tr.mapping, ctrl.t, set(ctrl.values(gains)))
    M = ca.sparsify(hoist(ctrl.plant.M))
    outs = [ca.solve(M, hoist(ctrl.plant.force)), hoist(ctrl.layered.theta_hat_dot), hoist(ctrl.regional.f)]
    tau = ca.vertcat(*hoist.tau) if hoist.tau else ca.SX(0, 1)
    time = ca.Function(
        "ss_time", [ins[0]], [ca.vertcat(*[tr(e) for e in hoist.terms]) if hoist.terms else ca.SX(0, 1)], ["t"], ["tau"]
    )
    dyn = ca.Function(
        "ss_robot_dyn", [*ins, tau], outs, [*ROBOT_INPUTS, "tau"], ["acc", "thetahat_dot", "f"]
    )  # fmt: skip
    return time, dyn


def projection_function(design: Design) -> ca.Function:
    """``ss_projection(t, x, v, thetahat, rho, rhodot, alpha, theta) -> projection``: robot i's Π.

    Π = −(θ_i − θ̂_i)ᵀ L⁻¹ (θ̂̇_i − τ_i), what the projected adaptation law (21) adds to V̇,
    V̇ = (29) + Π (:attr:`~swarmshape.symbolic.LayeredTerms.projection`; 0 without bounds).
    A function of its own, so the robot function, the compiled driver and the C export
    are the same with or without it; ``vdot_identity`` evaluates it.
    """
    ins, tr = _robot_translator(design.controller, design.gains)
    out = tr(sp.Matrix([design.controller.layered.projection]))
    return ca.Function("ss_projection", ins, [out], list(ROBOT_INPUTS), ["projection"])


def pair_antisymmetric(pt: PairTerms) -> bool:
    """Whether Δρ_ji = −Δρ_ij and its time derivative too, proved symbolically ((9)–(10)).

    Swapping (x_i, ẋ_i) with (x_j, ẋ_j) and adding must expand to zero entry by entry.
    When it does, the swarm driver evaluates each unordered pair once and scatters ±.
    The verdict is kept on disk (:func:`symbolic.store.stored`): expanding takes 0.1 s of
    every run of the paper's design.
    """
    return stored("antisymmetric", pt, lambda: _proved_antisymmetric(pt))


def _proved_antisymmetric(pt: PairTerms) -> bool:
    swap = {**dict(zip(pt.xi, pt.xj)), **dict(zip(pt.xj, pt.xi)), **dict(zip(pt.vi, pt.vj)), **dict(zip(pt.vj, pt.vi))}
    for term in (pt.force, pt.force_dot):
        for e in term:
            if sp.expand(e + e.xreplace(swap)) != 0:
                return False
    return True


def controller_functions(design: Design) -> tuple[ca.Function, ca.Function]:
    """The on-robot functions: control (20)–(21) and region terms (2), (7).

    ``ss_control(t, x, v, thetahat, rho, rhodot, alpha) -> (u, thetahat_dot)`` needs
    nothing a robot cannot know (no true θ: CasADi refuses a free input otherwise);
    ``ss_region(t, x) -> (f, xi)``.
    """
    ins = design.robot.sx_in()
    named = dict(zip(ROBOT_OUTPUTS, design.robot.call(ins)))
    control = ca.Function(
        "ss_control", ins[:7], [named["u"], named["thetahat_dot"]], list(ROBOT_INPUTS[:7]), ["u", "thetahat_dot"]
    )
    region = ca.Function("ss_region", ins[:2], [named["f"], named["xi"]], ["t", "x"], ["f", "xi"])
    return control, region


def plant_function(design: Design) -> ca.Function:
    """``ss_plant(x, v, u, theta) -> acc``: robot i's true dynamics (1) under a given force u.

    ``acc`` solves M(x; θ) ẍ = u − C(x, ẋ; θ) ẋ − D(θ) ẋ − g(x; θ) with the true θ, as the
    robot function's ``acc`` does with u the law (20); sampled control holds u between
    samples and integrates this (:mod:`sim.sampled`).
    """
    ctrl = design.controller
    ins, tr = _robot_translator(ctrl, design.gains)
    u = _sx("u", design.n)
    rest = ctrl.plant.force - ctrl.layered.u  # −C ẋ − D ẋ − g
    acc = ca.solve(ca.sparsify(tr(ctrl.plant.M)), u + tr(rest))
    x, v, theta = ins[1], ins[2], ins[7]
    return ca.Function("ss_plant", [x, v, u, theta], [acc], ["x", "v", "u", "theta"], ["acc"])
