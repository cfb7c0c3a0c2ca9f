"""The normal form that proves V̇ − (29) = 0 (verify/remainder.py): sound, and complete for the
relations it knows (a² = a, H² = H, sin² + cos² = 1, Max/Min/Abs as steps)."""

from __future__ import annotations

import json
import math
import re
import time

import numpy as np
import swarmshape.symbolic as symbolic
import sympy as sp
from designs import gains
from hypothesis import given, settings
from hypothesis import strategies as st
from swarmshape.verify.checks import identities
from swarmshape.verify.remainder import identity_normal_form, with_heavisides

from swarmshape import verify
from swarmshape.api import DEFAULT_BUDGET

x, y, t = sp.symbols("x y t", real=True)
a, b = sp.symbols("a b")
S, C = sp.sin(t / 5), sp.cos(t / 5)


def test_max_abs_and_steps_are_exact_off_the_kinks():
    # Max(u, 0) = u H(u); Max(u, 0) H(u) = u H(u)² = u H(u): the product rule of a kink
    assert identity_normal_form(sp.Max(x - 1, 0) * sp.Heaviside(x - 1) - sp.Max(x - 1, 0), []) == 0
    # |u| = u (2 H(u) − 1): |x|² = x², and d|x|/dx = sign(x) squares to 1 off 0
    assert identity_normal_form(sp.Abs(x) ** 2 - x**2, []) == 0
    assert identity_normal_form(sp.sign(x) ** 2 - 1, []) == 0
    # Max(p, q) + Min(p, q) = p + q, and H(−u) = 1 − H(u)
    assert identity_normal_form(sp.Max(x, y) + sp.Min(x, y) - x - y, []) == 0
    assert identity_normal_form(sp.Heaviside(-x) + sp.Heaviside(x) - 1, []) == 0
    # DiracDelta is 0 off its support
    assert identity_normal_form(sp.DiracDelta(x - 1) * y, []) == 0


def test_what_is_not_an_identity_is_left():
    assert identity_normal_form(sp.Max(x, 0) - x, []) != 0  # x H(x) − x: not 0 for x < 0
    assert identity_normal_form(a**2 - a, []) != 0  # not an activation: a is any number
    assert identity_normal_form(a**2 - a, [a]) == 0
    assert identity_normal_form(S**2 + C**2 - 1, []) == 0
    # sin² is the power replaced (by 1 − cos²): x sin³ + x sin cos² = x sin
    assert identity_normal_form(x * S**3 + x * S * C**2, []) == x * S
    assert identity_normal_form(S**2 + sp.cos(t) ** 2 - 1, []) != 0  # different arguments
    # a zero the reduction does not know (double angle): left, for evaluation to judge
    assert identity_normal_form(sp.sin(2 * x) - 2 * sp.sin(x) * sp.cos(x), []) != 0


def test_powers_of_one_base_are_powers_of_one_atom():
    # b⁻¹ and b⁻² of one b, and (1 + x²)^(±1/2), (1 + x²)^(−3/2): one atom per base and root, as a
    # barrier pair potential (1/d², 1/d⁴) and the bounded region potential (its P′ and P″) bring
    b = x**2 + y**2
    assert identity_normal_form(b**-2 - (1 / b) * (1 / b), []) == 0
    e = 1 + x**2
    # d²/dx² √(1 + x²) = (1 + x²)^(−1/2) − x² (1 + x²)^(−3/2), by hand
    assert identity_normal_form(sp.diff(sp.sqrt(e), x, 2) - (1 / sp.sqrt(e) - x**2 * e ** sp.Rational(-3, 2)), []) == 0
    assert identity_normal_form(1 / sp.sqrt(e) - 1, []) != 0
    # one base however it is written: a pair's d² from robot i's side and from robot j's
    assert identity_normal_form(1 / ((x - y) ** 2 + x**2) - 1 / ((y - x) ** 2 + x**2), []) == 0
    assert identity_normal_form(sp.Heaviside(x - y) + sp.Heaviside(y - x) - 1, []) == 0


def test_rational_coefficients_and_exp_atoms_are_exact():
    e = sp.exp(sp.Rational(2, 5) * x * C)
    d = sp.diff(e * y**2, t) - e * y**2 * sp.Rational(2, 5) * x * sp.diff(C, t)
    assert identity_normal_form(d, []) == 0
    assert identity_normal_form(d + sp.Rational(1, 10**30), []) == sp.Rational(1, 10**30)


coefficient = st.integers(-5, 5)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(
    st.lists(coefficient, min_size=8, max_size=8),
    st.lists(coefficient, min_size=3, max_size=3),
    st.lists(coefficient, min_size=3, max_size=3),
    st.lists(coefficient, min_size=3, max_size=3),
)
def test_the_normal_form_of_p_plus_the_ideal_is_p(p, q1, q2, q3):
    """p has degree < 2 in each of a, sin, H (already reduced), so p + q1 (a² − a) + q2 (sin² +
    cos² − 1) + q3 (H² − H) reduces to p itself, whatever the multipliers: the relations form a
    Gröbner basis and the remainder is unique."""
    H = sp.Heaviside(x)
    monomials = [1, a, S, H, a * S, S * H, a * H * C, x * C**3]
    poly = sum((c * m for c, m in zip(p, monomials)), sp.Integer(0))
    qs = [sum((c * m for c, m in zip(q, [1, x, C * y])), sp.Integer(0)) for q in (q1, q2, q3)]
    ideal = qs[0] * (a**2 - a) + qs[1] * (S**2 + C**2 - 1) + qs[2] * (H**2 - H)
    got = identity_normal_form(sp.expand(poly + ideal), [a])
    assert sp.expand(with_heavisides(got) - with_heavisides(poly)) == 0


# ----------------------------------------------------------------------------- the check's verdict


def _hexagon_turning_without_feedforward():
    verts = [(math.cos(math.pi * k / 3), math.sin(math.pi * k / 3)) for k in range(6)]
    return symbolic.derive(symbolic.polygon(verts), motion=symbolic.Motion(2, angle=symbolic.TIME / 2))


def _context(ctrl, **kw):
    return verify.Context(name="t", controller=ctrl, gains=gains(), count=20, alpha=np.full(20, 70.0), states=20, robots=8, **kw)


def test_a_turning_hexagon_fails_at_its_first_case_shown_non_zero_within_the_default_budget(tmp_path):
    """A hexagon turning at 0.5 rad/s without feedforward: (29) keeps a left-over term, and the
    2^13 activation cases of two robots are not all screened once one is shown non-zero."""
    ctx = _context(_hexagon_turning_without_feedforward())
    (c,) = verify.run_checks(ctx, only=["symbolic_vdot_identity"], budget=DEFAULT_BUDGET)
    assert c.status == "failed", c.detail
    assert "of 8,192, [" in c.detail and "is shown non-zero" in c.detail and "N = 3: not run" in c.detail
    assert c.seconds < DEFAULT_BUDGET
    verify.write_report(ctx, [c], tmp_path)
    listed = json.loads((tmp_path / "report.json").read_text())
    (row,) = [r for r in listed["checks"] if r["name"] == "symbolic_vdot_identity"]
    named = set(re.findall(r"symbolic_remainder_\S+?\.txt", c.detail))
    assert named and named <= set(row["files"])
    assert all((tmp_path / name).is_file() for name in named)


def test_a_check_stopped_by_its_budget_keeps_the_files_its_detail_names(monkeypatch, tmp_path):
    def slow(ctx, N, rng, note):
        if N == 3:
            time.sleep(60)  # stopped by the budget
        return "N = 2: undecided, remainder in symbolic_remainder_N2_x.txt", 0, 1, {"symbolic_remainder_N2_x.txt": "0\n"}

    monkeypatch.setattr(identities, "_symbolic_for", slow)
    ctx = _context(symbolic.derive(symbolic.circle()))
    (c,) = verify.run_checks(ctx, only=["symbolic_vdot_identity"], budget=5)
    assert c.status == "inconclusive" and "symbolic_remainder_N2_x.txt" in c.detail, c.detail
    verify.write_report(ctx, [c], tmp_path)
    (row,) = json.loads((tmp_path / "report.json").read_text())["checks"]
    assert row["files"] == ["symbolic_remainder_N2_x.txt"]
    assert (tmp_path / "symbolic_remainder_N2_x.txt").read_text() == "0\n"
