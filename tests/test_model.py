"""Robot models (1): regressor extraction (19), linearity, and the structural premises."""

from __future__ import annotations

import pytest
import swarmshape.symbolic as S
import sympy as sp
from swarmshape.symbolic.model import reference_symbols


@pytest.mark.parametrize("build", list(S.MODELS.values()))
@pytest.mark.parametrize("n", [2, 3])
def test_regressor_times_theta_is_the_dynamics(build, n):
    """(19): Y θ = M ẍ_r + C ẋ_r + D ẋ_r + g, symbolically, for every shipped model."""
    m = build(n)
    w, a = (sp.Matrix(s) for s in reference_symbols(n))
    lhs = m.regressor * sp.Matrix(m.parameters)
    rhs = m.M * a + m.C * w + m.D * w + m.g
    assert sp.simplify(lhs - rhs) == sp.zeros(n, 1)
    assert not m.regressor.free_symbols & set(m.parameters)


def test_mass_damper_regressor_is_34():
    # (34): M ẍ_r + β ẋ_r = [ẍ_r, ẋ_r] [M, β]ᵀ.
    w, a = reference_symbols(2)
    assert S.mass_damper().regressor == sp.Matrix([[a[0], w[0]], [a[1], w[1]]])


def test_structural_properties_proved_for_shipped_models():
    for build in S.MODELS.values():
        props = {p.name: p.status for p in build(2).properties()}
        assert props["M symmetric"] == "proved"
        assert props["Mdot - 2C skew-symmetric"] == "proved"
        # proved by Sylvester's criterion at the true parameters, as verify's model_structure does
        # (show said "numeric over 20 random points" of the same model verify proved)
        assert props["M positive definite"] == "proved"
        assert props["D positive semidefinite"] == "proved"


def _toy(M=None, C=None, D=None, g=None, params=("m", "b"), values=(1.0, 0.5)):
    _x, _v = S.robot_symbols(2)
    th = [sp.Symbol(p, real=True) for p in params]
    m, b = th[0], th[1]
    return S.RobotModel(
        "toy",
        2,
        tuple(th),
        values,
        M if M is not None else m * sp.eye(2),
        C if C is not None else sp.zeros(2),
        D if D is not None else b * sp.eye(2),
        g if g is not None else sp.zeros(2, 1),
    )


def test_nonlinear_in_parameters_is_refused_naming_the_term():
    m = sp.Symbol("m", real=True)
    with pytest.raises(S.ModelError, match=r"not linear in them.*m\*\*2|m\*\*2.*not linear"):
        _toy(M=m**2 * sp.eye(2))
    b = sp.Symbol("b", real=True)
    with pytest.raises(S.ModelError, match="m\\*b|b\\*m"):
        _toy(D=m * b * sp.eye(2))
    with pytest.raises(S.ModelError, match="sin"):
        _toy(D=sp.sin(b) * sp.eye(2))


def test_parameter_free_term_is_refused():
    with pytest.raises(S.ModelError, match="parameter-free term 9.81|parameter-free term 981/100"):
        _toy(g=sp.Matrix([0, sp.Rational(981, 100)]))


def test_non_skew_C_is_reported_failed():
    _x, v = S.robot_symbols(2)
    m = sp.Symbol("m", real=True)
    # M constant, so Ṁ − 2C = −2C; C = m·[[0, ẋ1], [ẋ1, 0]] is symmetric, not skew.
    C = m * sp.Matrix([[0, v[0]], [v[0], 0]])
    props = {p.name: p for p in _toy(C=C).properties()}
    assert props["Mdot - 2C skew-symmetric"].status == "failed"


def test_christoffel_C_makes_skew_for_varying_inertia():
    x, v = S.robot_symbols(2)
    m, a = sp.symbols("m a", real=True)
    M = sp.Matrix([[m + a * x[1] ** 2, a * x[0] * x[1]], [a * x[0] * x[1], m + a * x[0] ** 2]])
    C = S.christoffel(M, x, v)
    Mdot = sum((M.diff(x[k]) * v[k] for k in range(2)), sp.zeros(2))
    S_ = Mdot - 2 * C
    assert sp.simplify(S_ + S_.T) == sp.zeros(2)


def test_indefinite_M_and_asymmetric_M_are_reported():
    m = sp.Symbol("m", real=True)
    _x, _ = S.robot_symbols(2)
    props = {p.name: p.status for p in _toy(M=sp.Matrix([[m, m], [0, m]])).properties()}
    assert props["M symmetric"] == "failed"
    props = {p.name: p.status for p in _toy(M=sp.Matrix([[m, 0], [0, -m]])).properties()}
    assert props["M positive definite"] == "failed"


def test_model_shape_and_symbol_validation():
    m = sp.Symbol("m", real=True)
    with pytest.raises(S.ModelError, match="model.M: expected shape 2x2"):
        _toy(M=m * sp.eye(3))
    _, v = S.robot_symbols(2)
    with pytest.raises(S.ModelError, match="model.D: unexpected symbols xdot_i1"):
        _toy(D=sp.Symbol("b", real=True) * v[0] * sp.eye(2))
    with pytest.raises(S.ModelError, match="model.true_values: expected 2 numbers"):
        _toy(values=(1.0,))
    with pytest.raises(S.ModelError, match="finite"):
        _toy(values=(1.0, float("inf")))
