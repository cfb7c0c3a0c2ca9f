"""Readable forms of the derived terms, for a terminal (Unicode) or LaTeX.

Each term is shown as the paper writes it, in the symbols of the terms before it
(:attr:`LayeredTerms.definitions`): ``u = −K_s s − k_p Δ + Y θ̂`` with s, Δ and Y listed above
it.  Region terms are written in the offsets ``Δx_i = x_i − x_o(t)`` with each
objective's value named ``f_l``, so that the circle's Δξ reads
``2 k_1 max(0, f_1) Δx_i`` as in (7) and (36); pair terms in ``Δx_ij = x_i − x_j``.
"""

from __future__ import annotations

from typing import Any

import sympy as sp

# Heaviside is printed θ by SymPy, which reads like a parameter here: show it as H.
_H = sp.Function("H")
_LATEX_LETTERS = {"Δ": r"\Delta ", "ξ": r"\xi ", "θ": r"\theta "}


def readable(expr: sp.Basic) -> sp.Basic:
    """``expr`` for a reader: every rational of more than 6 digits as a 6-digit decimal
    (a polygon's ``8660253861716607*x1/10000000000000000`` is ``0.866025*x1``); display only."""
    long = {r: sp.Float(float(f"{float(r):.6g}")) for r in expr.atoms(sp.Rational) if r.q > 10**6 or abs(r.p) > 10**12}
    return expr.xreplace(long) if long else expr


def display_terms(ctrl: Any, latex: bool = False, *, width: int | None = None) -> list[tuple[str, str]]:
    """(name, formatted term) for the objectives' values and every derived term.

    Parameters
    ----------
    ctrl
        A derived controller (:func:`symbolic.derive`); read through its attributes only, so that
        this module imports nothing of the derivation.
    latex
        LaTeX strings instead of Unicode pretty-printing.
    width
        Wrap the Unicode forms to this many columns (SymPy's line wrapping); ``None``: no wrap.
    """
    n = ctrl.dimension
    dx = [sp.Symbol(f"Δx_i{k + 1}", real=True) for k in range(n)]
    dxij = [sp.Symbol(f"Δx_ij{k + 1}", real=True) for k in range(n)]
    to_offsets = {xk: dk + ok for xk, dk, ok in zip(ctrl.x, dx, ctrl.path.position)}
    to_pair = {xk: dk + xj for xk, dk, xj in zip(ctrl.x, dxij, ctrl.pair.xj)}
    f_sym = [sp.Symbol(f"f_{l + 1}", real=True) for l in range(len(ctrl.region))]
    f_vals = [fl.subs(to_offsets, simultaneous=True) for fl in ctrl.regional.f]

    def in_offsets(expr: sp.Expr | sp.Matrix, offsets: dict, values: list, names: list) -> sp.Expr | sp.Matrix:
        e = expr.subs(offsets, simultaneous=True)
        # Max(0, f) and Heaviside(f, 0) become Max(0, f_l) and H(f_l), matched by value.
        rep = {}
        for node in sp.preorder_traversal(e):
            if isinstance(node, (sp.Max, sp.Heaviside)):
                for fv, fs in zip(values, names):
                    if sp.expand(node.args[-1 if isinstance(node, sp.Max) else 0] - fv) == 0:
                        rep[node] = sp.Max(0, fs) if isinstance(node, sp.Max) else _H(fs)
        e = e.xreplace(rep)
        # every other Heaviside too: SymPy prints it θ(·), which clashes with the parameters θ
        e = e.replace(lambda a: isinstance(a, sp.Heaviside), lambda a: _H(a.args[0]))
        return e.applyfunc(sp.factor_terms) if isinstance(e, sp.MatrixBase) else sp.factor_terms(e)

    def fmt(e: sp.Expr | sp.Matrix) -> str:
        if not latex:
            if width is None:
                return sp.pretty(e, use_unicode=True, wrap_line=False)
            return sp.pretty(e, use_unicode=True, wrap_line=True, num_columns=max(width, 20))
        text = sp.latex(e)
        for letter, command in _LATEX_LETTERS.items():
            text = text.replace(letter, command)
        return text

    out = [(f"f_{l + 1} ({obj.label})", fmt(readable(fv))) for l, (obj, fv) in enumerate(zip(ctrl.region.objectives, f_vals))]
    out.append(("P_G (4)", fmt(in_offsets(ctrl.regional.potential, to_offsets, f_vals, f_sym))))
    for name, _, definition in ctrl.layered.definitions:
        out.append((name, fmt(in_offsets(definition, to_offsets, f_vals, f_sym))))
    g_val = ctrl.pair.g.subs(to_pair, simultaneous=True)
    g_sym = [sp.Symbol("g_ij", real=True)]
    out.append(("g_ij (8)", fmt(g_val)))
    for name, term in (
        ("Delta rho_ij (12)", ctrl.pair.force),
        ("d/dt Delta rho_ij", ctrl.pair.force_dot),
        ("Q_ij (11)", ctrl.pair.potential),
    ):
        out.append((name, fmt(in_offsets(term, to_pair, [g_val], g_sym))))
    return out
