"""LaTeX of a design for notebooks: the ``_repr_latex_`` of regions, objectives, models and controllers.

The controller's terms are those ``swarmshape show --latex`` prints (:func:`display_terms`), each
named as the paper names it: Δξ_i (7), Δ_i (13), ẋ_ri (13), s_i (16), Y_i (19), u_i (20), θ̂̇_i (21).
"""

from __future__ import annotations

import re

import sympy as sp

from .escape import latex_text

#: Words of the term names of :func:`display_terms` and their LaTeX.
_WORDS = {
    "Delta": r"\Delta",
    "xi": r"\xi",
    "rho_ij": r"\rho_{ij}",
    "d/dt": r"\tfrac{d}{dt}",
    "xdot_r": r"\dot{x}_r",
    "xddot_r": r"\ddot{x}_r",
    "thetahat_dot": r"\dot{\hat{\theta}}",
    "tau": r"\tau",
    "Vdot_i": r"\dot{V}_i",
    "P_G": "P_G",
    "g_ij": "g_{ij}",
    "Q_ij": "Q_{ij}",
}


def term_name(name: str) -> str:
    """A term name of :func:`display_terms` (``"Delta xi (7)"``) in LaTeX (``\\Delta \\xi \\;\\text{(7)}``)."""
    words, notes = [], []
    for part in re.split(r"(\([^)]*\))", name):
        if part.startswith("("):
            notes.append(part)
            continue
        for w in part.split():
            words.append(_WORDS.get(w, w if re.fullmatch(r"[A-Za-z]+(_[A-Za-z0-9]+)?", w) else latex_text(w)))
    text = " ".join(words)
    if notes:  # an objective's label among them: (f_1 my label)
        text += r"\;" + latex_text(" ".join(notes).replace("_", " "))
    return text


def _aligned(rows: list[tuple[str, str]]) -> str:
    body = r" \\ ".join(f"{left} &= {right}" for left, right in rows)
    return rf"$$\begin{{aligned}} {body} \end{{aligned}}$$"


def objective_latex(obj) -> str:
    """``f(z) ≤ 0`` with its weight k and offset c (2), (4)."""
    offset = ", ".join(f"{c:g}" for c in obj.offset)
    label = rf"{latex_text(obj.label)}:\; " if obj.label else ""
    from .display import readable

    return rf"$${label}f(z) = {sp.latex(readable(obj.expr), full_prec=False)} \le 0, \quad k = {obj.k:g}, \quad c = ({offset})$$"


def region_latex(region) -> str:
    """Every objective f_l(z) ≤ 0 of the region (2), with z_l = A(t)(x_i − x_o(t)) − c_l."""
    from .display import readable

    rows = [
        (f"f_{{{l + 1}}}(z)", rf"{sp.latex(readable(o.expr), full_prec=False)} \le 0 \quad (k_{{{l + 1}}} = {o.k:g})")
        for l, o in enumerate(region.objectives)
    ]
    return _aligned(rows)


def model_latex(model) -> str:
    """M, C, D, g of model (1) and the true θ."""
    theta = ", ".join(f"{sp.latex(p)} = {v:g}" for p, v in zip(model.parameters, model.true_values))
    rows = [(key, sp.latex(getattr(model, key))) for key in ("M", "C", "D", "g")]
    rows.append((r"\theta", rf"({theta})"))
    return _aligned(rows)


def controller_latex(ctrl) -> str:
    """The derived terms of robot i, as ``swarmshape show --latex`` prints them."""
    from .display import display_terms

    return _aligned([(term_name(name), tex) for name, tex in display_terms(ctrl, latex=True)])
