"""C¹ objectives written with Max, Min, Abs: derivatives taken almost everywhere.

The stadium, its Abs form, a rotating stadium and a 3D cylinder have Hessians with
DiracDelta terms; derive() removes them (symbolic.kinks), every backend and the C export
evaluate what is left, and a region that is not C¹ is still refused.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
import sympy as sp
from designs import (
    STADIUM_K,
    close,
    exported_control,
    exported_library,
    gains,
    kinked_designs,
    not_c1_square,
    random_states,
    stadium_abs,
    stadium_max,
)

from swarmshape import sim
from swarmshape.cli import main

ROOT = Path(__file__).resolve().parents[1]
STADIUM_TOML = str(ROOT / "examples" / "stadium.toml")
KINKED = kinked_designs()
IDS = [name for name, _ in KINKED]


def _terms(ctrl: S.Controller) -> list[sp.Basic | sp.MatrixBase]:
    """Every derived term of ``ctrl``, the layer definitions included."""
    out = []
    for group in (ctrl.regional, ctrl.layered, ctrl.plant, ctrl.pair):
        for value in vars(group).values():
            items = value if isinstance(value, tuple) else (value,)
            for item in items:
                out.extend(item if isinstance(item, tuple) else (item,))
    return [v for v in out if isinstance(v, (sp.Basic, sp.MatrixBase))]


def test_sympy_differentiates_the_atoms_as_the_docstring_says():
    """What symbolic.kinks relies on: H(u) with H(0) = 1/2 for Max, sign for Abs, 2δ for sign."""
    u = sp.Symbol("u", real=True)
    assert sp.Max(u, 0).diff(u) == sp.Heaviside(u, sp.Rational(1, 2))
    assert sp.Abs(u).diff(u) == sp.sign(u)
    assert sp.sign(u).diff(u) == 2 * sp.DiracDelta(u)
    assert sp.Heaviside(u, 0).diff(u, 2) == sp.DiracDelta(u, 1)
    # δ of any order goes, H and sign stay; an expression without δ comes back as it is.
    e = 2 * sp.DiracDelta(u - 1) * sp.Max(0, u - 1) + sp.Heaviside(u - 1) ** 2 + sp.DiracDelta(u, 1) * u + sp.sign(u)
    assert S.almost_everywhere(e) == sp.Heaviside(u - 1) ** 2 + sp.sign(u)
    assert S.almost_everywhere(sp.Matrix([sp.DiracDelta(u), u])) == sp.Matrix([0, u])
    plain = sp.Heaviside(u, 0) * u
    assert S.almost_everywhere(plain) is plain


@pytest.mark.parametrize(("name", "ctrl"), KINKED, ids=IDS)
def test_kinked_terms_have_no_dirac_delta(name, ctrl, recwarn):
    # The raw Hessian of some objective has δ terms: the removal is what makes them evaluable.
    assert any(sp.hessian(o.expr, o.symbols).has(sp.DiracDelta) for o in ctrl.region.objectives), name
    S.check_smoothness(ctrl.region)  # C¹: neither refused nor warned
    assert not [w for w in recwarn if issubclass(w.category, S.RegionWarning)]
    assert S.deltas_removable(ctrl.region)
    assert not any(term.has(sp.DiracDelta) for term in _terms(ctrl)), name
    assert ctrl.layered.u.has(sp.Heaviside) and ctrl.regional.xi_dot.has(sp.Heaviside)


def test_an_objective_that_is_not_c1_stays_refused():
    # Max(|x1|, |x2|) − 1: a square whose gradient jumps on the diagonals, on the boundary too.
    region = not_c1_square()
    with pytest.raises(S.RegionError, match=r"objective\[1\].expr: expected continuous first partials"):
        S.check_smoothness(region)
    assert not S.deltas_removable(region)
    ctrl = S.derive(region)  # the δ terms stay: nothing justifies dropping them
    assert ctrl.layered.u.has(sp.DiracDelta)
    with pytest.raises(cg.CodegenError, match=r"no translation for DiracDelta.*continuous first partials \(C¹\)"):
        cg.build(ctrl, gains())


def test_stadium_matches_the_hand_derivation():
    # At t = 0, x_o = (0, 0) and ẋ_o = (1, 2 cos 0) = (1, 2); no motion, so z = x.
    # For x1 > a = 1: f = (x1 − 1)² + x2² − 1, ∇f = (2(x1 − 1), 2 x2), ∇²f = 2I.
    # At x = (2, 1): f = 1, ∇f = (2, 2), Δξ = k f ∇f = 2·1·(2, 2) = (4, 4) (7).
    # With ẋ = (0.5, −0.3): ż = ẋ − ẋ_o = (−0.5, −2.3), ḟ = ∇f·ż = −1 − 4.6 = −5.6,
    # d∇f/dt = ∇²f ż = (−1, −4.6), Δξ̇ = k (ḟ ∇f + f d∇f/dt) = 2 (−12.2, −15.8) = (−24.4, −31.6).
    # Mirrored, x = (−2, 1) (x1 < −a): f = 1, ∇f = (2(x1 + 1), 2 x2) = (−2, 2), Δξ = (−4, 4).
    # Inside, x = (1.5, 0.5): f = 0.25 + 0.25 − 1 < 0, Δξ = Δξ̇ = 0.
    for region in (stadium_max(), stadium_abs()):
        c = S.derive(region)

        def at(expr, x, v=(0.5, -0.3), c=c):
            vals = {c.k[0]: STADIUM_K, c.t: 0, **dict(zip(c.x, x)), **dict(zip(c.v, v))}
            return [float(e) for e in expr.xreplace(vals)]

        assert at(c.regional.f, (2, 1)) == [1.0]
        assert at(c.regional.xi, (2, 1)) == [4.0, 4.0]
        assert np.allclose(at(c.regional.xi_dot, (2, 1)), [-24.4, -31.6], rtol=0, atol=1e-14)
        assert at(c.regional.xi, (-2, 1)) == [-4.0, 4.0]
        assert at(c.regional.xi, (1.5, 0.5)) == [0.0, 0.0] and at(c.regional.xi_dot, (1.5, 0.5)) == [0.0, 0.0]
        # The same numbers from the compiled backend's Δ = α Δξ (no neighbours: Δρ = 0).
        be = cg.make_backend(cg.build(c, gains()), "compiled")
        out = be.all_terms(0.0, np.array([[2.0, 1.0]]), np.array([[0.5, -0.3]]), np.zeros((1, 2)), *_no_pairs(), _swarm(1, c))
        assert np.allclose(out["xi"], [[4.0, 4.0]], rtol=0, atol=1e-14)


def _no_pairs() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)


def _swarm(N: int, ctrl: S.Controller) -> cg.Swarm:
    return cg.Swarm(np.full(N, 70.0), np.tile(ctrl.model.true_values, (N, 1)))


def test_max_and_abs_stadiums_are_the_same_function(rng):
    """Property: the Max and the Abs forms give the same f, Δξ, u, θ̂̇ on random states."""
    (_, cmax), (_, cabs) = KINKED[:2]
    bmax, babs = (cg.make_backend(cg.build(c, gains()), "numpy") for c in (cmax, cabs))
    for _ in range(3):
        t, X, V, H, pi, pj, swarm = random_states(cmax, 30, rng)
        a, b = (be.all_terms(t, X, V, H, pi, pj, swarm) for be in (bmax, babs))
        assert (a["f"] > 0).any() and (a["f"] < 0).any()
        for key in ("f", "xi", "Delta", "u", "thetahat_dot", "V", "Vdot", "acc"):
            assert close(b[key], a[key]), (key, np.max(np.abs(b[key] - a[key])))


@pytest.mark.parametrize(("name", "ctrl"), KINKED, ids=IDS)
def test_backends_agree_away_from_the_kinks(name, ctrl, rng):
    """Random states (on a kink with probability 0): every backend's terms agree to 1e-12."""
    design = cg.build(ctrl, gains())
    backends = {b: cg.make_backend(design, b) for b in cg.BACKENDS}
    for _ in range(2):
        t, X, V, H, pi, pj, swarm = random_states(ctrl, 24, rng)
        terms = {b: be.all_terms(t, X, V, H, pi, pj, swarm) for b, be in backends.items()}
        ref = terms["numpy"]
        assert (ref["f"] > 0).any() and (ref["f"] < 0).any()
        for b in ("casadi", "compiled"):
            for key, val in terms[b].items():
                assert np.all(np.isfinite(val)), (b, key)
                assert close(val, ref[key]), (name, b, key, np.max(np.abs(val - ref[key])))


def _on_the_kinks(v1: float) -> tuple[np.ndarray, np.ndarray]:
    """Robots exactly on x1 = ±a at t = 0 (x_o = 0), more than r_N apart, some with f > 0."""
    x2 = np.array([-2.0, -1.0, -0.4, 0.0, 0.7, 1.0, 1.6])
    X = np.concatenate([np.stack([np.full_like(x2, s), x2], axis=1) for s in (1.0, -1.0)])
    V = np.column_stack([np.full(len(X), v1), np.linspace(-1, 1, len(X))])
    return X, V


@pytest.mark.parametrize("form", [0, 1], ids=["stadium-max", "stadium-abs"])
def test_backends_agree_on_the_kinks_with_the_one_sided_values(form):
    # On x1 = ±a the gradient is continuous: f, Δξ and V equal their one-sided limits
    # whatever the velocity.  The second-derivative terms (Δξ̇, so u and θ̂̇ through ẍ_r)
    # use SymPy's H(0) = 1/2 for d Max/du, honoured by every backend.  With
    # ż1 = ẋ1 − ẋ_o1 = 0 (v1 = 1) the Hessian jump 2 n nᵀ meets a tangent velocity, so
    # u is continuous there; with v1 = −0.7 it jumps.  The corners x2 = ±1 also lie on
    # f = 0, where u jumps for the switching of max(0, f): left out of the limits.
    ctrl = KINKED[form][1]
    design = cg.build(ctrl, gains())
    backends = {b: cg.make_backend(design, b) for b in cg.BACKENDS}
    N = 14
    H = np.tile([0.5, 0.1], (N, 1))
    for v1 in (1.0, -0.7):
        X, V = _on_the_kinks(v1)
        terms = {b: be.all_terms(0.0, X, V, H, *_no_pairs(), _swarm(N, ctrl)) for b, be in backends.items()}
        for b in ("casadi", "compiled"):
            for key, val in terms[b].items():
                assert np.all(np.isfinite(val)), (b, key)
                assert val.size == 0 or close(val, terms["numpy"][key]), (b, key, v1)
        on = terms["compiled"]
        eps = np.array([1e-11, 0.0]) * np.sign(X[:, :1])
        outer, inner = (backends["compiled"].all_terms(0.0, X + s * eps, V, H, *_no_pairs(), _swarm(N, ctrl)) for s in (1, -1))
        edge = np.abs(X[:, 1]) != 1.0
        for key in ("f", "xi", "V", "u", "thetahat_dot"):
            for side in (outer, inner):
                if key in ("f", "xi", "V") or v1 == 1.0:
                    assert np.allclose(on[key][edge], side[key][edge], rtol=1e-6, atol=1e-6), (key, v1)
        if v1 != 1.0:
            assert not np.allclose(outer["u"][edge], inner["u"][edge], rtol=1e-3), "the Hessian jump reaches u"
    assert (on["f"] > 0).any() and (on["f"] < 0).any()


def _run(ctrl: S.Controller, backend: str, initial: str | np.ndarray, duration: float = 0.4) -> sim.Result:
    # One integrator for every backend (scipy's dopri5; the compiled backend would otherwise
    # take the C step, whose steps are not cut at the output times): only the backend differs.
    settings = sim.Settings(duration=duration, output_step=0.05, backend=backend, method="dopri5-scipy")
    setup = sim.Setup(
        name="kinked", controller=ctrl, gains=gains(), count=6, estimate=(0.5,) + (0.0,) * (len(ctrl.theta_hat) - 1),
        initial=initial, initial_velocity="zero", seed=3, alpha=np.full(6, 70.0), settings=settings,
    )  # fmt: skip
    return sim.simulate(setup)


# Six robots just outside the stadium (f = 0.21 or 0.25), more than r_N apart, two of them
# beyond the kinks x1 = ±a: (2.1, 0) has f = 1.1² − 1 = 0.21, (1.5, 1) has f = 0.5² + 1 − 1 = 0.25.
OUTSIDE = np.array([[2.1, 0.0], [-2.1, 0.0], [0.0, 1.1], [0.0, -1.1], [1.5, 1.0], [-1.5, -1.0]])


@pytest.mark.parametrize(("name", "ctrl"), KINKED, ids=IDS)
def test_kinked_designs_simulate_alike_on_every_backend(name, ctrl):
    start = OUTSIDE if name == "stadium-max" else "inside"
    runs = {b: _run(ctrl, b, start, 0.1 if name == "stadium-max" else 0.4) for b in cg.BACKENDS}
    for b, res in runs.items():
        assert res.status == sim.Status.OK, (name, b, res.reason)
        if name == "stadium-max":  # they start outside and close in on it
            assert res.max_violation[0] == 0.25 and res.max_violation[-1] < 0.2 * res.max_violation[0], (b, res.max_violation)
        else:  # they start inside and keep up with the moving region
            assert np.max(res.max_violation) < 0.05, (name, b, np.max(res.max_violation))
    ref = runs["compiled"]
    for b in ("casadi", "numpy"):
        assert np.allclose(runs[b].X, ref.X, rtol=0, atol=1e-6), (name, b, np.max(np.abs(runs[b].X - ref.X)))
        assert np.allclose(runs[b].H, ref.H, rtol=0, atol=1e-6), (name, b)


def _export_library(tmp_path: Path) -> ctypes.CDLL:
    """``swarmshape codegen examples/stadium.toml``, its controller built as a shared library."""
    out = tmp_path / "ctrl"
    assert main(["codegen", STADIUM_TOML, "--out", str(out), "--neighbours", "4"]) == 0
    return exported_library(out)


def test_exported_stadium_controller_matches_the_compiled_backend(tmp_path, rng):
    """The C export's u (20) and θ̂̇ (21) equal the compiled backend's, off and on the kinks."""
    from swarmshape import load_scenario

    lib = _export_library(tmp_path)
    sc = load_scenario(STADIUM_TOML)
    be = cg.make_backend(cg.build(sc.controller, sc.gains), "compiled")
    states = [random_states(sc.controller, 5, rng)[1:3] for _ in range(3)] + [_on_the_kinks(v1) for v1 in (1.0, 0.3)]
    for X, V in states:
        H = rng.uniform(0, 1, size=(len(X), 2))
        # Robot 0 with every other robot as a neighbour (the export ignores the farther ones).
        X, V, H = X[:5], V[:5], H[:5]
        X[1:] = X[0] + rng.normal(scale=0.2, size=(4, 2))
        ref = be.all_terms(0.0, X, V, H, np.zeros(4, dtype=np.int64), np.arange(1, 5), _swarm(5, sc.controller))
        flag, u, thd = exported_control(lib, 0.0, X[0], V[0], H[0], 70.0, X[1:], V[1:])
        assert flag == 0
        np.testing.assert_allclose(u, ref["u"][0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(thd, ref["thetahat_dot"][0], rtol=1e-12, atol=1e-12)


def test_stadium_example_simulates_and_exports_from_the_cli(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", STADIUM_TOML, "--robots", "12", "--duration", "0.5", "--out", str(out)]) == 0
    assert (out / "result.json").exists()
    assert main(["codegen", STADIUM_TOML, "--out", str(tmp_path / "ctrl")]) == 0
