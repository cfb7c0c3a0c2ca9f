"""How a kink set and a point are written in a refusal (symbolic.checks, symbolic.minmax)."""

from __future__ import annotations

import numpy as np
import sympy as sp


def kink_set_text(u: sp.Expr) -> sp.Expr:
    """A kink set's expression as a person reads it: (x1 − 1/2)² − (x1 + 1/2)² is −2 x1."""
    return sp.factor_terms(sp.expand(u))


def point_text(p: np.ndarray) -> str:
    """A body point to 4 digits, with the rounding Newton's steps leave (1.11e-16, -5.17e-26) shown as 0."""
    scale = max(1.0, float(np.max(np.abs(p))))
    return "[" + ", ".join(f"{(0.0 if abs(v) < 1e-12 * scale else v):.4g}" for v in p) + "]"
