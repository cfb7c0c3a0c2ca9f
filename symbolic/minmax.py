"""Kinks of ``Min``, ``Max`` and ``Abs`` where f ≥ 0, found numerically and in seconds.

``Min(a, b)`` has a gradient that jumps where a = b and ∇a ≠ ∇b; if that set reaches
f ≥ 0, the region's potential max(0, f)² is not C² there and Δξ (7) is not C¹, against
Section 2.  Here each tie set ``a_i − a_j = 0`` of every Min/Max (and ``u = −u`` of every
``|u|``) is sampled by Newton steps from random points, and the gradient of f itself is
compared on both sides by central differences of f evaluated with NumPy (no symbolic
derivative of the nest: SymPy's Piecewise derivatives of deep nests take minutes and
fail to print).  A jump that keeps its size (shrinks by less than 15 %) from 1e-3 to 1e-6
off the set is a kink, as :func:`~swarmshape.symbolic.checks.smoothness_issues` judges it.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from functools import reduce
from typing import NamedTuple

import numpy as np
import sympy as sp

from .region import Objective
from .wording import kink_set_text, point_text

_MODULES = (
    {
        "Min": lambda *a: reduce(np.minimum, a),
        "Max": lambda *a: reduce(np.maximum, a),
        "Heaviside": lambda x, h0=0.5: np.heaviside(x, h0),
    },
    "numpy",
)


def _numeric(expr: sp.Expr, z: tuple[sp.Symbol, ...]) -> Callable[[np.ndarray], np.ndarray]:
    """``expr`` on points (m, n) as an (m,) array."""
    fn = sp.lambdify(z, expr, modules=_MODULES)

    def call(p: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            return np.broadcast_to(np.asarray(fn(*p.T), dtype=float), p.shape[:1])

    return call


def _gradient(fn: Callable[[np.ndarray], np.ndarray], p: np.ndarray, h: float) -> np.ndarray:
    """Central differences of ``fn`` at points p (m, n), step h: (m, n)."""
    out = np.empty_like(p)
    for k in range(p.shape[1]):
        e = np.zeros(p.shape[1])
        e[k] = h
        out[:, k] = (fn(p + e) - fn(p - e)) / (2 * h)
    return out


class Kink(NamedTuple):
    """A kink of a Min/Max/Abs where f ≥ 0 (:func:`minmax_kink`)."""

    node: sp.Expr  # the Min, Max or Abs
    pieces: tuple[sp.Expr, sp.Expr]  # the two arguments that tie there
    point: np.ndarray
    value: float  # f at the point
    sides: tuple[np.ndarray, np.ndarray]  # ∇f on either side

    def message(self, field: str, label: str) -> str:
        """The refusal in one line: the kink, the point, the gradients and the remedy."""
        a, b = self.pieces
        if isinstance(self.node, sp.Abs):
            set_text = f"{kink_set_text(a)} = 0"
        else:
            set_text = f"{_short(sp.sstr(a), 50)} = {_short(sp.sstr(b), 50)}"
        node = _short(sp.sstr(self.node), 70)
        g1, g2 = (_gradient_text(g) for g in self.sides)
        value = "0, on the boundary f = 0 itself" if abs(self.value) < 1e-8 else f"{self.value:.3g}"
        if isinstance(self.node, sp.Min):
            remedy = (
                "write union(a, b, ..., sharpness=c) (a C^inf soft minimum, within log(n)/c below Min) in place of Min(a, b, ...)"
            )
        elif isinstance(self.node, sp.Max):
            remedy = (
                "write smooth_max(a, b, ..., sharpness=c) (a C^inf soft maximum, within log(n)/c above Max) in place of Max(a, b, ...), "
                'and union(...) in place of a Min around it; a shape of straight edges is one polygon (shape = "polygon")'
            )
        else:
            u = _short(sp.sstr(self.node.args[0]), 40)
            remedy = f"write smooth_max({u}, -({u}), sharpness=c) or sqrt(({u})**2 + e**2) in place of Abs({u})"
        return (
            f"{field}: expected continuous first partials (C¹), but the gradient of {label} jumps across the kink of {node} "
            f"on {set_text}, where f >= 0: at body point {point_text(self.point)} (f = {value}, the "
            f"point of the kink nearest the region found) grad f = {g1} on one side and {g2} on the other; {remedy}"
        )


def _gradient_text(g: np.ndarray) -> str:
    """A gradient to 4 digits, its central differences' rounding (below 1e-6 of its largest part) as 0."""
    scale = float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else 1.0
    return "[" + ", ".join(f"{(0.0 if abs(v) < 1e-6 * scale else v):.4g}" for v in g) + "]"


def _short(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _ties(expr: sp.Expr) -> list[tuple[sp.Expr, sp.Expr, sp.Expr]]:
    """(node, a, b) for every pair of arguments of a Min/Max and (|u|, u, −u) for every Abs with free symbols."""
    out: list[tuple[sp.Expr, sp.Expr, sp.Expr]] = []
    seen: set[sp.Expr] = set()
    for node in sp.preorder_traversal(expr):
        if node in seen or not getattr(node, "free_symbols", None):
            continue
        seen.add(node)
        if isinstance(node, (sp.Min, sp.Max)):
            out.extend((node, a, b) for a, b in itertools.combinations(node.args, 2) if (a - b).free_symbols)
        elif isinstance(node, sp.Abs):
            out.append((node, node.args[0], -node.args[0]))
    return out


def _jump(f: Callable[[np.ndarray], np.ndarray], p: np.ndarray, normal: np.ndarray, eps: float):
    """The relative jump of ∇f between p ± eps·normal, and ∇f on either side."""
    ga = _gradient(f, p + eps * normal, eps * 1e-2)
    gb = _gradient(f, p - eps * normal, eps * 1e-2)
    size = 1.0 + np.linalg.norm(ga, axis=1) + np.linalg.norm(gb, axis=1)
    return np.linalg.norm(ga - gb, axis=1) / size, ga, gb


def _project(u: Callable[[np.ndarray], np.ndarray], q: np.ndarray) -> np.ndarray | None:
    """q moved onto u = 0 by Newton's steps, or None if it does not get there."""
    for _ in range(30):
        uv = float(u(q[None])[0])
        if abs(uv) < 1e-12:
            return q
        du = _gradient(u, q[None], 1e-7)[0]
        nd = float(du @ du)
        if not (np.isfinite(uv) and np.isfinite(nd) and nd > 1e-20):
            return None
        q = q - uv * du / nd
    return q if abs(float(u(q[None])[0])) < 1e-9 else None


def _nearer(f, u, p: np.ndarray, fp: float) -> tuple[np.ndarray, float]:
    """A point of the set u = 0 near p where f is smaller but still >= 0 (steps down f along the set)."""
    step = 0.1
    for _ in range(60):
        du = _gradient(u, p[None], 1e-7)[0]
        nu = du / np.linalg.norm(du)
        g = 0.5 * (_gradient(f, (p + 1e-6 * nu)[None], 1e-8)[0] + _gradient(f, (p - 1e-6 * nu)[None], 1e-8)[0])
        t = g - (g @ nu) * nu
        if not np.all(np.isfinite(t)) or np.linalg.norm(t) < 1e-12:
            break
        q = _project(u, p - step * t / np.linalg.norm(t))
        fq = float(f(q[None])[0]) if q is not None else np.nan
        if q is not None and np.isfinite(fq) and -1e-9 <= fq < fp:
            p, fp, step = q, fq, step * 1.5
        else:
            step /= 2
            if step < 1e-9:
                break
    return p, fp


def minmax_kink(obj: Objective, *, box: float = 3.0, samples: int = 256, seed: int = 0) -> Kink | None:
    """A kink of one of ``obj``'s Min/Max/Abs where f ≥ 0, the sampled one of least f; None if none is found.

    Parameters
    ----------
    obj
        The objective.
    box
        Newton's starts are uniform in [−box, box]^n.
    samples
        Starts per tie set.
    seed
        Of the starts.
    """
    ties = _ties(obj.expr)
    if not ties:
        return None
    z = obj.symbols
    n = len(z)
    f = _numeric(obj.expr, z)
    rng = np.random.default_rng(seed)
    best: Kink | None = None
    for node, a, b in ties:
        u = _numeric(a - b, z)
        p = rng.uniform(-box, box, size=(samples, n))
        for _ in range(60):
            uv = u(p)
            du = _gradient(u, p, 1e-7)
            nd = np.sum(du * du, axis=1)
            ok = np.isfinite(uv) & np.isfinite(nd) & (nd > 1e-20)
            if not ok.any():
                break
            step = np.where(ok[:, None], (np.where(ok, uv, 0.0) / np.where(ok, nd, 1.0))[:, None] * du, 0.0)
            p = p - np.clip(step, -box, box)
            if np.all(np.abs(uv[ok]) < 1e-12):
                break
        uv = u(p)
        du = _gradient(u, p, 1e-7)
        nd = np.sqrt(np.sum(du * du, axis=1))
        on = np.isfinite(uv) & (np.abs(uv) < 1e-9) & np.isfinite(nd) & (nd > 1e-10)
        p, normal = p[on], du[on] / nd[on, None]
        if not len(p):
            continue
        fv = f(p)
        outside = np.isfinite(fv) & (fv >= -1e-9)
        p, normal, fv = p[outside], normal[outside], fv[outside]
        if not len(p):
            continue
        far, _, _ = _jump(f, p, normal, 1e-3)
        near, _, _ = _jump(f, p, normal, 1e-6)
        # as smoothness_issues: a jump that shrinks by 15 % over three decades is continuous (|x1|^1.1)
        kinked = np.isfinite(near) & np.isfinite(far) & (near > 1e-3) & (near >= 0.85 * far)
        if not kinked.any():
            continue
        i = int(np.flatnonzero(kinked)[np.argmin(fv[kinked])])
        q, fq = _nearer(f, u, p[i], float(fv[i]))
        if best is None or fq < best.value:
            dq = _gradient(u, q[None], 1e-7)[0]
            nq = dq / np.linalg.norm(dq) if np.all(np.isfinite(dq)) and np.linalg.norm(dq) > 0 else normal[i]
            _, sa, sb = _jump(f, q[None], nq[None], 1e-6)
            best = Kink(node, (a, b), q, fq, (sa[0], sb[0]))
    return best
