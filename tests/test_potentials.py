"""User-chosen region potentials P_l(f) (4) and pair potentials Q(d) (11)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
import sympy as sp
from designs import close, exported_control, exported_library, gains, random_states
from swarmshape.symbolic import potentials as P

from swarmshape import load_scenario, sim, verify
from swarmshape.cli import main

# Expressions that break exactly one condition each (by hand):
#   attracting: Q = k_ij (r − d)² (d − r/2)², Q′ = 2 k_ij (r − d)(d − r/2)(3r/2 − 2d); at d = 0.6 r every
#     factor is positive (0.4 r, 0.1 r, 0.3 r), so Q′ > 0 there; Q(r) = Q′(r) = 0 (the factor (r − d)²).
#   decreasing: P = k (f²/2 − f³/3), P′ = k f (1 − f) < 0 for f > 1 (P′(2) = −2k); P(0) = P′(0) = 0.
#   kinked at 0: P = k f, P′(0⁺) = k ≠ 0.
#   not C¹: P = k f²/2 + k max(0, f − 1), P′ = k f + k H(f − 1) jumps by k at f = 1.
ATTRACTING = "kij*(r - d)**2*(d - r/2)**2"
DECREASING = "k*(f**2/2 - f**3/3)"
KINKED_AT_ZERO = "k*f"
NOT_C1 = "k*f**2/2 + k*Max(0, f - 1)"


def _ctx(ctrl: S.Controller, **kw) -> verify.Context:
    return verify.Context(
        name="pot", controller=ctrl, gains=gains(), count=10, alpha=np.full(10, 70.0), states=20, robots=10, **kw
    )


def test_built_in_potentials_are_proved_to_meet_every_condition():
    for name, expr in P.REGION_POTENTIALS.items():
        rep = P.region_conditions(expr)
        assert rep.ok and all(c.how == "proved" for c in rep.conditions), (name, rep.describe())
    for name, expr in P.PAIR_POTENTIALS.items():
        rep = P.pair_conditions(expr)
        proved = [c for c in rep.conditions if not c.name.startswith("Q, Q′ finite")]
        assert rep.ok and all(c.how == "proved" for c in proved), (name, rep.describe())


@pytest.mark.parametrize(
    ("expr", "condition"),
    [(DECREASING, "P′(f) > 0 for f > 0 FAILS"), (KINKED_AT_ZERO, "P′(0⁺) = 0 FAILS"), (NOT_C1, "C¹ with P″ a.e. FAILS")],
)
def test_a_region_potential_that_breaks_a_condition_is_refused_naming_it(expr, condition):
    rep = P.region_conditions(P.region_potential(expr)[1], 1.0)
    assert not rep.ok and condition in rep.failure()
    with pytest.raises(S.RegionError, match=r"objective\.potential: expected P\(0\) = 0.*\(objective circle\)"):
        S.Objective(S.circle().objectives[0].expr, 2, 1.0, (), "circle", expr)


def test_the_sampled_verdict_says_where_and_how_many_points():
    # P′ = f (1 − f) is first negative on the grid just above f = 1, sampled (SymPy cannot decide the sign).
    (cond,) = [c for c in P.region_conditions(P.region_potential(DECREASING)[1], 1.0).conditions if not c.holds]
    assert cond.how == f"sampled at {P.SAMPLES} points" and float(cond.detail.split(" at ")[1].split(" (")[0]) > 1.0
    # and the worst of them, at the grid's far end (P′ = f − f² is most negative at the largest f)
    assert "the worst, -1.0e+18 at 1.0e+9" in cond.detail, cond.detail


def test_an_attracting_pair_potential_is_refused():
    rep = P.pair_conditions(P.pair_potential(ATTRACTING)[1], 1.0, 1.0)
    assert [c.name for c in rep.conditions if not c.holds] == ["Q′(d) ≤ 0 on (0, r)"]
    with pytest.raises(S.DesignError, match=r"pair_potential: expected Q\(r\) = 0.*Q′\(d\) ≤ 0 on \(0, r\) FAILS"):
        S.derive(S.circle(), pair_potential=ATTRACTING)


def test_a_sampled_failure_is_witnessed_by_its_first_and_its_worst_point():
    # Q = k d² (r − d)²: Q′ = 2k d (r − d)(r − 2d) > 0 on (0, r/2). With r = 0.3, k = 1 its
    # maximum solves 6d² − 1.8d + 0.09 = 0: d = (1.8 − √1.08)/12 = 0.0633975, where
    # Q′ = 2 · 0.0633975 · 0.2366025 · 0.1732051 = 0.0051962. (The witness is not the first
    # sample, Q′ ≈ 1e-10 at d = 3e-10, which reads as rounding.)
    rep = P.pair_conditions(P.pair_potential("kij*d**2*(r - d)**2")[1], 0.3, 1.0)
    (bad,) = [c for c in rep.conditions if not c.holds]
    value, at = (float(w) for w in bad.detail.split("the worst, ")[1].rstrip(")").split(" at "))
    assert value == pytest.approx(0.0051962, rel=1e-3) and at == pytest.approx(0.0633975, abs=3e-4)
    assert bad.detail.startswith("it is ") and "(the first of " in bad.detail


def test_undeclared_names_are_refused():
    with pytest.raises(S.ExpressionError, match="unknown name 'x1'"):
        S.Objective(S.circle().objectives[0].expr, 2, potential="k*f**2 + x1")
    with pytest.raises(S.ExpressionError, match="unknown name 'f'"):
        S.derive(S.circle(), pair_potential="kij*(r - d)**2*f")
    with pytest.raises(S.DesignError, match="got also x"):
        S.derive(S.circle(), pair_potential=sp.Symbol("x") * P.D)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (f"objective.2.potential={DECREASING}", "objective[2].potential: expected P(0) = 0"),
        (f"objective.2.potential={KINKED_AT_ZERO}", "P′(0⁺) = 0 FAILS"),
        (f"objective.1.potential={NOT_C1}", "objective[1].potential: expected"),
        ("objective.1.potential=k*f**2 + x1", "objective[1].potential: unknown name 'x1'"),
        # a lone word is taken for a misspelt built-in, with the close names
        (
            "objective.1.potential=cubic",
            "objective[1].potential: expected one of 'paper', 'bounded' or an expression in f, k, got 'cubic'",
        ),
        ("objective.1.potential=bounde", "got 'bounde' (did you mean 'bounded'?)"),
        (
            'pair.potential="barier"',
            "pair.potential: expected one of 'paper', 'barrier' or an expression in d, r, kij, got 'barier' (did you mean 'barrier'?)",
        ),
        (f"pair.potential={ATTRACTING}", "pair.potential: expected Q(r) = 0"),
        ("pair.potential=kij*(r - d)**2*k", "pair.potential: unknown name 'k'"),
        ("pair.strength=2", "unknown key 'pair.strength'"),
    ],
)
def test_bad_potentials_are_one_line_errors_at_load(override, message, capsys):
    assert main(["show", "paper-crescent", "--set", override]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


def test_overrides_choose_the_potentials_and_show_prints_them(capsys):
    sc = load_scenario("paper-crescent", ["objective.1.potential=bounded", "pair.potential=barrier"])
    assert [o.potential_name for o in sc.region.objectives] == ["bounded", "paper"]
    assert sc.controller.pair.potential_name == "barrier" and sc.controller.pair.unbounded_at_zero
    sc = load_scenario("paper-circle", ["region.potential=k*log(1 + f**2)"])
    assert sc.region.objectives[0].potential_name == "expression"
    assert main(["show", "paper-circle", "--set", "region.potential=bounded", "--set", "pair.potential=barrier"]) == 0
    out = capsys.readouterr().out
    assert "Region potential (4) of f_1: bounded, P_1(f) = k_1*(sqrt(f**2 + 1) - 1)" in out
    assert "Pair potential (11): barrier" in out and "Q -> oo as d -> 0" in out


def test_the_paper_default_keeps_its_written_form():
    ctrl = S.derive(S.circle())
    f, grad, k = ctrl.regional.f[0], ctrl.regional.grad_f[0], ctrl.k[0]
    assert ctrl.regional.potential == k / 2 * sp.Max(0, f) ** 2
    assert ctrl.regional.xi == k * sp.Max(0, f) * grad
    g = ctrl.pair.g
    assert (
        ctrl.pair.potential == ctrl.kij / 2 * sp.Max(0, g) ** 2 and ctrl.pair.force == ctrl.kij * sp.Max(0, g) * ctrl.pair.grad_g
    )
    assert not ctrl.pair.unbounded_at_zero and ctrl.pair.potential_name == "paper"


def test_the_interface_the_certified_bounds_build_on():
    ctrl = S.derive(S.crescent().with_potential("bounded"), pair_potential="barrier")
    values = ctrl.values(gains())
    for P_l in ctrl.regional.objective_potentials:
        assert P_l.xreplace(values).free_symbols == {P.F}
    Q = ctrl.pair.distance_potential.xreplace(values)
    assert Q.free_symbols == {P.D} and ctrl.pair.unbounded_at_zero
    # The barrier at r = 0.3, k_ij = 1, d = 0.15: (1/2)(0.09 − 0.0225)² 0.09/0.0225 = 2 · 0.0675² = 0.0091125.
    assert float(Q.subs(P.D, sp.Rational(15, 100))) == pytest.approx(0.0091125, rel=1e-14)


def test_bounded_and_barrier_terms_match_the_hand_derivation():
    ctrl = S.derive(S.circle().with_potential("bounded"), pair_potential="barrier")
    be = cg.make_backend(cg.build(ctrl, gains()), "numpy")
    # Circle R = 1.5 about x_o(0) = (0, 0), robot at (3, 0): f = 9 − 2.25 = 6.75, ∇f = (6, 0),
    # Δξ = P′(f) ∇f = k f/√(1 + f²) ∇f = 6 · 6.75/√46.5625 along x1.
    out = be.robot_terms(0.0, np.array([[3.0, 0.0]]), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)),
                         cg.Swarm(np.ones(1), np.array([[1.0, 0.5]])))  # fmt: skip
    assert out["xi"][0] == pytest.approx([6 * 6.75 / math.sqrt(46.5625), 0.0], rel=1e-14)
    # Pair at Δx = (0.15, 0), r = 0.3, k_ij = 1: force Q′(d)/d Δx = −k_ij r² (r⁴ − d⁴)/d⁴ Δx
    # = −0.09 (0.0081 − 0.00050625)/0.00050625 · 0.15 = −0.09 · 15 · 0.15 = −0.2025 along x1.
    pt = be.pair_terms(np.array([[0.15, 0.0], [0.0, 0.0]]), np.zeros((2, 2)), np.array([0]), np.array([1]))
    assert pt["force"][0] == pytest.approx([-0.2025, 0.0], rel=1e-13)
    assert pt["Q"][0] == pytest.approx(0.0091125, rel=1e-13)


def test_potential_conditions_passes_and_fails_on_a_design_that_breaks_it():
    ctrl = S.derive(S.circle().with_potential("bounded"), pair_potential="barrier")
    (c,) = verify.run_checks(_ctx(ctrl), only=["potential_conditions"])
    assert c.status == "passed" and c.detail.count("(proved)") >= 10 and "pair Q(d)" in c.detail
    # The conditions are checked at definition; replace the stored potentials to show the check notices.
    bad_pair = replace(ctrl.pair, distance_potential=P.pair_potential(ATTRACTING)[1])
    bad_region = replace(ctrl.regional, objective_potentials=(P.region_potential(DECREASING)[1].xreplace({P.K: ctrl.k[0]}),))
    for broken, what in (
        (replace(ctrl, pair=bad_pair), "Q′(d) ≤ 0 on (0, r) FAILS"),
        (replace(ctrl, regional=bad_region), "P′(f) > 0 for f > 0 FAILS"),
    ):
        (c,) = verify.run_checks(_ctx(broken), only=["potential_conditions"])
        assert c.status == "failed" and what in c.detail and "sampled at" in c.detail


DESIGNS = {
    "circle-bounded": lambda: S.derive(S.circle().with_potential("bounded")),
    "circle-barrier": lambda: S.derive(S.circle(), pair_potential="barrier"),
    "ball-bounded": lambda: S.derive(S.ball().with_potential("bounded")),
    "ball-barrier": lambda: S.derive(S.ball(), pair_potential="barrier"),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", DESIGNS)
def test_the_vdot_identity_holds_with_the_new_potentials(name):
    # symbolically on the circle: a potential enters V̇ − (29) through P′(f) ∇f and Q′(d), whatever the
    # dimension, and the 3D algebra is proved on the kinked cylinder (test_kinked_verify.py); the ball's
    # symbolic proofs took 45 s and 22 s of the suite, so in 3D the identity is checked numerically
    ctx = _ctx(DESIGNS[name](), symbolic_robots=(2,))
    names = ["vdot_identity"] + (["symbolic_vdot_identity"] if name.startswith("circle") else [])
    checks = {c.name: c for c in verify.run_checks(ctx, only=names)}
    assert {k: c.status for k, c in checks.items()} == dict.fromkeys(names, "passed"), checks
    if name.startswith("circle"):
        assert "N = 2: all 8 activation cases proved" in checks["symbolic_vdot_identity"].detail


@pytest.mark.slow
@pytest.mark.parametrize("name", DESIGNS)
def test_backends_agree_and_a_short_run_is_ok_everywhere(name, rng):
    ctrl = DESIGNS[name]()
    design = cg.build(ctrl, gains())
    backends = {b: cg.make_backend(design, b) for b in cg.BACKENDS}
    t, X, V, H, pi, pj, swarm = random_states(ctrl, 24, rng)
    terms = {b: be.all_terms(t, X, V, H, pi, pj, swarm) for b, be in backends.items()}
    assert (terms["numpy"]["f"] > 0).any() and len(pi)
    for b in ("casadi", "compiled"):
        for key, val in terms[b].items():
            assert np.all(np.isfinite(val)) and close(val, terms["numpy"][key]), (name, b, key)
    n = ctrl.dimension
    start = np.array([[1.8, 0.0], [0.0, 1.7], [0.1, 0.0], [0.3, 0.1], [-1.0, -1.0], [0.8, 0.8]])[:, :n]
    if n == 3:
        start = np.column_stack([start, np.linspace(-0.5, 0.5, len(start))])
    # The first contacts, where the barrier is stiffest, are in every run: the ball with the
    # barrier takes 8,150 of its 9,758 evaluations over 0.2 s before 0.05 s, and the numpy
    # backend's 3,262 evaluations to 0.01 s take 19 s (40 s to 0.2 s, the suite's slowest), so in 3D
    # the numpy backend is held to the others' terms at the random states above, and runs on the circle
    runs = [(b, d) for b, d in zip(cg.BACKENDS, (0.2, 0.05, 0.01)) if not (n == 3 and b == "numpy")]
    for b, duration in runs:
        setup = sim.Setup(
            name=name, controller=ctrl, gains=gains(), count=6, estimate=(0.5, 0.0), initial=start, initial_velocity="zero",
            seed=0, alpha=np.full(6, 70.0), settings=sim.Settings(duration=duration, output_step=duration / 4, backend=b),
        )  # fmt: skip
        assert sim.simulate(setup).status == sim.Status.OK, (name, b)


TOML = """
name = "designed"
dimension = 2
[region]
shape = "circle"
radius = 1.5
potential = "bounded"
[pair]
potential = "barrier"
[robots]
count = 8
"""


def test_the_exported_controller_matches_the_compiled_backend(tmp_path, rng):
    """The C export's u (20) and θ̂̇ (21) with the bounded and barrier potentials equal the compiled backend's."""
    spec = tmp_path / "designed.toml"
    spec.write_text(TOML)
    out = tmp_path / "ctrl"
    assert main(["codegen", str(spec), "--out", str(out), "--neighbours", "4"]) == 0
    lib = exported_library(out)
    sc = load_scenario(str(spec))
    be = cg.make_backend(cg.build(sc.controller, sc.gains), "compiled")
    for _ in range(3):
        X = np.vstack([[2.5, 0.5], np.array([2.5, 0.5]) + rng.normal(scale=0.15, size=(4, 2))])
        V, H = rng.normal(size=(5, 2)), rng.uniform(0, 1, size=(5, 2))
        ref = be.all_terms(0.0, X, V, H, np.zeros(4, dtype=np.int64), np.arange(1, 5),
                           cg.Swarm(np.full(5, 70.0), np.tile(sc.controller.model.true_values, (5, 1))))  # fmt: skip
        assert np.any(np.linalg.norm(X[1:] - X[0], axis=1) < sc.gains.r)
        flag, u, thd = exported_control(lib, 0.0, X[0], V[0], H[0], 70.0, X[1:], V[1:])
        assert flag == 0
        np.testing.assert_allclose(u, ref["u"][0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(thd, ref["thetahat_dot"][0], rtol=1e-12, atol=1e-12)
