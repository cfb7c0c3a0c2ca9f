"""Derivatives of C¹ objectives with non-smooth atoms, taken almost everywhere.

An objective may be written with ``Max``, ``Min``, ``Abs`` (or ``Heaviside``, ``sign``)
and still be C¹: the stadium ``Max(x1 − a, 0)² + Max(−x1 − a, 0)² + x2² − R²`` is.
SymPy differentiates those atoms as distributions: d Max(u, 0)/du = ``Heaviside(u)``
(H(0) = 1/2), d|u|/du = ``sign(u)``, d sign(u)/du = ``2 DiracDelta(u)``, dH(u)/du =
``DiracDelta(u)``.  The Hessians in Δξ̇ (15) and, through ẍ_r, in u (20) and θ̂̇ (21)
then carry ``DiracDelta`` terms, which no backend can evaluate.
:func:`almost_everywhere` removes them, and :func:`deltas_removable` says when that is
right (docs/theory.md §2).
"""

from __future__ import annotations

import sympy as sp

from .checks import smoothness_issues
from .region import Region


def almost_everywhere(expr: sp.Basic | sp.MatrixBase) -> sp.Basic | sp.MatrixBase:
    """``expr`` with every ``DiracDelta`` (of any order) replaced by 0.

    Right when every objective f_l is C¹ (:func:`deltas_removable`), for three reasons.

    1. *No singular part.*  Across a kink set S (a zero set of a non-smooth atom's
       argument) the distributional Hessian of a piecewise-C² f is the pointwise one
       plus ``[∇f] ⊗ n δ_S``, with ``[∇f]`` the jump of ∇f across S.  f is C¹, so the
       jump is 0: the δ terms SymPy writes add up to the zero distribution (each is
       multiplied by a factor that vanishes on its support, as ``DiracDelta(x1 − a)
       Max(0, x1 − a)`` for the stadium, or they cancel), and dropping them changes
       the term only on S, a set of measure zero.  What is left is bounded and
       piecewise continuous: the ``Heaviside`` and ``sign`` factors stay, and each
       backend evaluates them with the H(0) written in the term.
    2. *Exact along almost every time.*  ∇f is continuous, so its tangential
       derivative along S is the same from both sides and the two one-sided Hessians
       differ by c n nᵀ.  Along a trajectory, d∇f(x(t))/dt = ∇²f ẋ therefore holds with
       either one-sided Hessian (so with any H(0)) except at the instants the robot
       crosses S with n·ẋ ≠ 0, which are isolated: Δξ̇, Δ̇ and ẍ_r are the true
       derivatives of Δξ, Δ and ẋ_r for almost every t.
    3. *The Lyapunov argument needs no more.*  P_G (4) is C¹ (max(0, f)² of a C¹ f)
       and Δξ (7) is locally Lipschitz, so V (23) is locally Lipschitz in the state and
       V(t) is absolutely continuous along the (Carathéodory) closed-loop solutions.
       V(t) − V(0) = ∫ V̇ dt with V̇ the almost-everywhere derivative, which is (29) ≤ 0:
       V is non-increasing, as §6 concludes, exactly as for the switching of
       max(0, f) itself.

    Parameters
    ----------
    expr
        A SymPy expression or matrix.

    Returns
    -------
    sympy.Basic or sympy.MatrixBase
        ``expr`` itself when it has no ``DiracDelta``.
    """
    deltas = expr.atoms(sp.DiracDelta)
    if not deltas:
        return expr
    return expr.xreplace(dict.fromkeys(deltas, sp.Integer(0)))


def deltas_removable(region: Region) -> bool:
    """Whether every objective's gradient is continuous where it reaches Δξ (7).

    The premise of :func:`almost_everywhere`: the C¹ check of
    :func:`~swarmshape.symbolic.check_smoothness` finds no discontinuity of ∇f_l where
    f_l ≥ 0.  A kink where f_l < 0 is masked: max(0, f_l) and H(f_l, 0) vanish on a
    neighbourhood of it, and so does every term it could reach.
    """
    return all(issue.masked for obj in region.objectives for issue in smoothness_issues(obj))
