"""Regions: lists of objectives ``f_l(Δx_il) ≤ 0`` in body coordinates, (2)–(3).

An :class:`Objective` is one inequality ``f_l(z) ≤ 0`` written in body coordinates
``x1..xn`` with its weight ``k_l`` of the potential (4) and its reference-point offset
``c_l`` (so ``x_ol = x_o + c_l``).  A :class:`Region` is the intersection of its
objectives; ``a & b`` intersects two regions and ``a | b`` is their smooth union
(:func:`union`).  The built-in shapes are in :data:`SHAPES`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import sympy as sp

from . import potentials
from .errors import ExpressionError, RegionError, positive_number
from .expr import body_symbols
from .smooth import DEFAULT_SHARPNESS, smooth_max, smooth_min


def exact(value: float | int | sp.Expr, field_name: str = "value") -> sp.Expr:
    """A finite float or int as an exact SymPy rational (1.5 -> 3/2)."""
    if isinstance(value, sp.Expr):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RegionError(f"{field_name}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise RegionError(f"{field_name}: expected a finite number, got {value!r}")
    return sp.Integer(value) if isinstance(value, int) else sp.Rational(repr(float(value)))


def _positive(value: object, field_name: str) -> float:
    return positive_number(value, field_name, RegionError)


@dataclass(frozen=True)
class Objective:
    """One objective ``f(z) ≤ 0`` in body coordinates, with weight and offset (2), (4).

    Parameters
    ----------
    expr
        ``f`` as a SymPy expression in :func:`~symbolic.expr.body_symbols`.
    dimension
        2 or 3.
    k
        Weight ``k_l > 0`` of ``(k_l/2) max(0, f_l)²`` in the potential (4).
    offset
        ``c_l``: the objective's reference point is ``x_o(t) + c_l`` (body frame).
    label
        A short name shown in reports.
    potential
        The region potential P(f) taken as P(max(0, f)) in (4): ``"paper"`` ((k/2) f²),
        ``"bounded"`` (k(√(1 + f²) − 1)), or an expression in f and k (a string for the safe
        parser, or SymPy in :data:`~swarmshape.symbolic.potentials.F` and
        :data:`~swarmshape.symbolic.potentials.K`) whose conditions
        (:func:`~swarmshape.symbolic.potentials.region_conditions`) are checked here.
    """

    expr: sp.Expr
    dimension: int
    k: float = 1.0
    offset: tuple[float, ...] = ()
    label: str = ""
    potential: str | sp.Expr = "paper"

    def __post_init__(self) -> None:
        if self.dimension not in (2, 3):
            raise RegionError(f"objective.dimension: expected 2 or 3, got {self.dimension!r}")
        if not isinstance(self.expr, sp.Expr):
            raise RegionError(f"objective.expr: expected a SymPy expression, got {type(self.expr).__name__}")
        object.__setattr__(self, "k", _positive(self.k, "objective.k"))
        offset = tuple(self.offset) if self.offset else (0.0,) * self.dimension
        if len(offset) != self.dimension:
            raise RegionError(f"objective.offset: expected {self.dimension} numbers, got {len(offset)} ({list(offset)!r})")
        for c in offset:
            if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c):
                raise RegionError(f"objective.offset: expected finite numbers, got {list(offset)!r}")
        object.__setattr__(self, "offset", tuple(float(c) for c in offset))
        allowed = set(body_symbols(self.dimension))
        extra = self.expr.free_symbols - allowed
        if extra:
            names = ", ".join(sorted(str(s) for s in extra))
            raise RegionError(
                f"objective.expr: expected only body coordinates {', '.join(map(str, sorted(allowed, key=str)))}"
                f", got also {names} (time dependence goes in the path or motion)"
            )
        if not self.expr.free_symbols:
            raise RegionError(f"objective.expr: expected a function of the body coordinates, got the constant {self.expr}")
        name, P = potentials.region_potential(self.potential, field="objective.potential")
        if name == "expression":
            report = potentials.region_conditions(P, self.k, subject="P(f)")
            if not report.ok:
                raise RegionError(
                    f"objective.potential: expected P(0) = 0, P′(0⁺) = 0, P′(f) > 0 for f > 0 and P C¹ "
                    f"(objective {self.label or self.expr}), got {sp.sstr(P)}: {report.failure()}"
                )
        object.__setattr__(self, "potential", name if name != "expression" else P)

    @property
    def potential_name(self) -> str:
        """``"paper"``, ``"bounded"`` or ``"expression"``."""
        return self.potential if isinstance(self.potential, str) else "expression"

    @property
    def potential_expression(self) -> sp.Expr:
        """P(f) for f > 0, in :data:`~swarmshape.symbolic.potentials.F` and ``K`` (the weight k_l)."""
        if isinstance(self.potential, str):
            return potentials.REGION_POTENTIALS[self.potential]
        return self.potential

    @property
    def symbols(self) -> tuple[sp.Symbol, ...]:
        return body_symbols(self.dimension)

    def _repr_latex_(self) -> str:
        """LaTeX for a notebook (:func:`~swarmshape.symbolic.latex.objective_latex`)."""
        from .latex import objective_latex

        return objective_latex(self)


@dataclass(frozen=True)
class Region:
    """The desired region: the intersection of its objectives, (2).

    Build one from the shape functions in this module (:func:`circle`, :func:`ring`,
    ...) or from :class:`Objective` instances; ``a & b`` is the intersection.
    """

    objectives: tuple[Objective, ...]
    name: str = "region"
    #: What a reader of ``show`` should know about how the objectives approximate the shape
    #: asked for (a polygon's measured distance between its zero set and its boundary).
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        objectives = tuple(self.objectives)
        if not objectives:
            raise RegionError("region.objectives: expected at least one objective, got none")
        dims = {o.dimension for o in objectives}
        if len(dims) != 1:
            raise RegionError(f"region.objectives: expected one dimension, got {sorted(dims)}")
        object.__setattr__(self, "objectives", objectives)

    @property
    def dimension(self) -> int:
        return self.objectives[0].dimension

    def __and__(self, other: Region) -> Region:
        if not isinstance(other, Region):
            return NotImplemented
        return Region(self.objectives + other.objectives, name=f"{self.name} & {other.name}", notes=self.notes + other.notes)

    def __or__(self, other: Region) -> Region:
        """The smooth union of two regions, sharpness :data:`~swarmshape.symbolic.smooth.DEFAULT_SHARPNESS` (:func:`union`)."""
        if not isinstance(other, Region):
            return NotImplemented
        return union(self, other)

    def __len__(self) -> int:
        return len(self.objectives)

    def with_potential(self, potential: str | sp.Expr) -> Region:
        """This region with every objective's potential replaced (see :class:`Objective`)."""
        return Region(tuple(replace(o, potential=potential) for o in self.objectives), self.name, self.notes)

    # ---------------------------------------------------------------------------
    # Built-in shapes

    def _repr_latex_(self) -> str:
        """LaTeX for a notebook (:func:`~swarmshape.symbolic.latex.region_latex`)."""
        from .latex import region_latex

        return region_latex(self)


def _one_objective(region: Region, sharpness: float) -> sp.Expr:
    """The region as one f ≤ 0 in body coordinates: its objective, or the smooth maximum of its objectives (offsets applied)."""
    z = region.objectives[0].symbols
    exprs = [
        o.expr.xreplace({zi: zi - exact(ci) for zi, ci in zip(z, o.offset) if ci != 0}) if any(o.offset) else o.expr
        for o in region.objectives
    ]
    return exprs[0] if len(exprs) == 1 else smooth_max(*exprs, sharpness=sharpness, field="union.sharpness")


def union(*regions: Region, sharpness: float = DEFAULT_SHARPNESS, name: str | None = None) -> Region:
    """The smooth union of regions: one objective, the soft minimum of the regions' objectives.

    ``f = smooth_min(F_1, ..., F_n; c) = −log(Σ exp(−c F_i))/c`` with F_i the region's
    objective (a region of several objectives is first their soft maximum, a rounded
    intersection).  ``min F_i − log(n)/c ≤ f ≤ min F_i``: the union grows by at most
    log(n)/(c |∇f|) beyond the regions (and a rounded intersection shrinks by at most
    log(m)/(c |∇f|)).  ``a | b`` is ``union(a, b)`` with c = 8 (gap log 2/8 = 0.087).

    The union's weight k is the largest of the pieces' and its potential their common one.

    Raises
    ------
    RegionError
        For fewer than two regions, mixed dimensions, a sharpness that is not a positive
        number or pieces with different potentials.
    """
    if len(regions) < 2 or not all(isinstance(r, Region) for r in regions):
        raise RegionError(f"union: expected two or more regions, got {[type(r).__name__ for r in regions]}")
    dims = {r.dimension for r in regions}
    if len(dims) != 1:
        raise RegionError(f"union: expected regions of one dimension, got {sorted(dims)}")
    objectives = [o for r in regions for o in r.objectives]
    pots = {sp.srepr(o.potential) if isinstance(o.potential, sp.Expr) else o.potential for o in objectives}
    if len(pots) != 1:
        raise RegionError(f"union: expected one potential for every piece, got {sorted(pots)}")
    try:
        c = _positive(sharpness, "union.sharpness")
        f = smooth_min(*(_one_objective(r, c) for r in regions), sharpness=c, field="union.sharpness")
    except ExpressionError as exc:
        raise RegionError(str(exc)) from None
    k = max(o.k for o in objectives)
    label = name or " | ".join(r.name for r in regions)
    obj = Objective(f, dims.pop(), k, (), label, objectives[0].potential)
    return Region((obj,), label, tuple(n for r in regions for n in r.notes))


def _sq(z: Sequence[sp.Expr]) -> sp.Expr:
    return sum((zi**2 for zi in z), sp.Integer(0))


def _vector(value: Sequence[float], n: int, field_name: str) -> tuple[float, ...]:
    vals = tuple(value)
    if len(vals) != n:
        raise RegionError(f"{field_name}: expected {n} numbers, got {len(vals)} ({list(vals)!r})")
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise RegionError(f"{field_name}: expected finite numbers, got {list(vals)!r}")
    return tuple(float(v) for v in vals)


def circle(radius: float = 1.5, k: float = 1.0, center: Sequence[float] = (0.0, 0.0)) -> Region:
    """Disk ``‖Δx‖² − R² ≤ 0``, the paper's circle (36)."""
    R = exact(_positive(radius, "circle.radius"))
    z = body_symbols(2)
    return Region((Objective(_sq(z) - R**2, 2, k, _vector(center, 2, "circle.center"), "circle"),), "circle")


def ellipse(a: float = 2.0, b: float = 1.0, angle: float = 0.0, k: float = 1.0) -> Region:
    """Ellipse ``u²/a² + w²/b² − 1 ≤ 0`` with (u, w) the body axes turned by ``angle``."""
    a_, b_ = exact(_positive(a, "ellipse.a")), exact(_positive(b, "ellipse.b"))
    x1, x2 = body_symbols(2)
    th = exact(angle, "ellipse.angle")
    c, s = (sp.Integer(1), sp.Integer(0)) if th == 0 else (sp.cos(th), sp.sin(th))
    u, w = c * x1 + s * x2, -s * x1 + c * x2
    return Region((Objective(u**2 / a_**2 + w**2 / b_**2 - 1, 2, k, (), "ellipse"),), "ellipse")


def _annulus(inner: float, outer: float, k: float, n: int, name: str) -> Region:
    r1, r2 = _positive(inner, f"{name}.inner"), _positive(outer, f"{name}.outer")
    if r1 >= r2:
        raise RegionError(f"{name}.inner: expected a number < {name}.outer = {r2}, got {r1}")
    z = body_symbols(n)
    return Region(
        (Objective(exact(r1) ** 2 - _sq(z), n, k, (), "inner"), Objective(_sq(z) - exact(r2) ** 2, n, k, (), "outer")),
        name,
    )


def ring(inner: float = 0.8, outer: float = 1.7, k: float = 0.1) -> Region:
    """Annulus (3): ``r₁² − ‖Δx‖² ≤ 0`` and ``‖Δx‖² − r₂² ≤ 0`` with r₁ < r₂."""
    return _annulus(inner, outer, k, 2, "ring")


def crescent(outer: float = 1.75, inner: float = 1.1, shift: Sequence[float] = (-0.8, -0.8), k: float = 0.1) -> Region:
    """Crescent (Section 3.3): inside a circle of radius ``outer`` about x_o1 and outside
    a circle of radius ``inner`` about ``x_o2 = x_o1 + shift``."""
    R1, R2 = exact(_positive(outer, "crescent.outer")), exact(_positive(inner, "crescent.inner"))
    z = body_symbols(2)
    return Region(
        (
            Objective(_sq(z) - R1**2, 2, k, (), "outer"),
            Objective(R2**2 - _sq(z), 2, k, _vector(shift, 2, "crescent.shift"), "inner"),
        ),
        "crescent",
    )


def half_plane(normal: Sequence[float] = (1.0, 0.0), distance: float = 1.0, k: float = 1.0) -> Region:
    """Half-space ``n·Δx − d ≤ 0`` (n normalised; dimension from ``len(normal)``).

    A half-plane alone is unbounded; intersect it with other shapes.
    """
    n = _vector(normal, len(tuple(normal)), "half_plane.normal")
    if len(n) not in (2, 3):
        raise RegionError(f"half_plane.normal: expected 2 or 3 numbers, got {len(n)}")
    norm = math.sqrt(sum(v * v for v in n))
    if norm == 0:
        raise RegionError("half_plane.normal: expected a non-zero vector, got zeros")
    z = body_symbols(len(n))
    lin = sum((exact(v) * zi for v, zi in zip(n, z)), sp.Integer(0)) / exact(norm)
    return Region((Objective(lin - exact(distance, "half_plane.distance"), len(n), k, (), "half-plane"),), "half-plane")


def polygon(vertices: Sequence[Sequence[float]], k: float = 1.0, sharpness: float | str | None = None) -> Region:
    """Simple polygon from its vertices, convex or not, in either orientation.

    A convex polygon is one half-plane objective per edge, ``n_e·(Δx − v_e) ≤ 0`` with the
    outward unit normal ``n_e`` (no edge potential is radially unbounded on its own, their
    sum is).  A non-convex one is one C^∞ objective: the polygon is cut into convex pieces
    (a constrained Delaunay triangulation whose triangles are merged while they stay
    convex), each piece the soft maximum of its edges' signed distances and the pieces
    joined by their soft minimum, all of sharpness c (1/length; None or ``"auto"``:
    50/diameter, which rounds a right-angled corner by log 2/c·√2 = 2 % of it).  The
    zero set then lies within log(m)/c of each piece's boundary; the distance between the
    zero set and the polygon's boundary is measured (Hausdorff, sampled) and stated in
    ``show``'s summary (:attr:`Region.notes`).

    Raises
    ------
    RegionError
        For fewer than 3 vertices, repeated vertices, a polygon of zero area, or one whose
        edges cross (naming the edges: edge i runs from vertex i to vertex i + 1).
    """
    pts = [_vector(v, 2, f"polygon.vertices[{i}]") for i, v in enumerate(vertices)]
    if len(pts) < 3:
        raise RegionError(f"polygon.vertices: expected at least 3 vertices, got {len(pts)}")
    m = len(pts)
    crosses = []
    for i in range(m):
        (ax, ay), (bx, by), (cx, cy) = pts[i], pts[(i + 1) % m], pts[(i + 2) % m]
        crosses.append((bx - ax) * (cy - by) - (by - ay) * (cx - bx))
    if all(c > 0 for c in crosses):
        orientation = 1.0
    elif all(c < 0 for c in crosses):
        orientation = -1.0
    else:
        return _nonconvex_polygon(pts, _positive(k, "polygon.k"), sharpness)
    z = body_symbols(2)
    objectives = []
    for i in range(m):
        (ax, ay), (bx, by) = pts[i], pts[(i + 1) % m]
        ex, ey = bx - ax, by - ay
        length = math.hypot(ex, ey)
        # Outward normal of a counter-clockwise edge (ex, ey) is (ey, -ex).
        nx, ny = orientation * ey / length, -orientation * ex / length
        f = exact(nx) * (z[0] - exact(ax)) + exact(ny) * (z[1] - exact(ay))
        objectives.append(Objective(sp.expand(f), 2, k, (), f"edge{i + 1}"))
    return Region(tuple(objectives), "polygon")


#: A non-convex polygon's default sharpness times its diameter: the corner gap log 2/c is 1.4 % of it.
POLYGON_SHARPNESS = 50.0


def _edge_crossing(pts: list[tuple[float, float]]) -> str | None:
    """The first pair of edges that meet other than at a shared end, as text, or None (an STRtree query)."""
    import shapely

    m = len(pts)
    edges = shapely.linestrings([[pts[i], pts[(i + 1) % m]] for i in range(m)])
    tree = shapely.STRtree(edges)
    left, right = tree.query(edges, predicate="intersects")
    for i, j in sorted(zip(left.tolist(), right.tolist())):
        if j <= i:
            continue
        meet = shapely.intersection(edges[i], edges[j])
        if (j - i) % m in (1, m - 1) and meet.geom_type == "Point":
            continue  # neighbours meet at their shared vertex
        where = meet.representative_point()
        return (
            f"edge {i + 1} (vertex {i + 1} to {(i + 1) % m + 1}) and edge {j + 1} (vertex {j + 1} to {(j + 1) % m + 1}) "
            f"meet at [{where.x:.4g}, {where.y:.4g}]"
        )
    return None


def _convex_pieces(pts: list[tuple[float, float]]) -> list[list[int]]:
    """Counter-clockwise convex pieces (vertex indices) covering a simple counter-clockwise polygon.

    Hertel–Mehlhorn: the triangles of a constrained Delaunay triangulation, two pieces
    across a diagonal merged whenever the merged piece is still strictly convex (at most
    4 times as many pieces as the fewest possible).
    """
    import shapely

    index = {p: i for i, p in enumerate(pts)}
    tris = shapely.constrained_delaunay_triangles(shapely.Polygon(pts))
    pieces: list[list[int] | None] = []
    for tri in shapely.get_parts(tris):
        ring = [index[(float(x), float(y))] for x, y in list(tri.exterior.coords)[:-1]]
        if _signed_area([pts[i] for i in ring]) < 0:
            ring.reverse()
        pieces.append(ring)

    def convex(ring: list[int]) -> bool:
        n = len(ring)
        for a in range(n):
            (ax, ay), (bx, by), (cx, cy) = (pts[ring[(a + d) % n]] for d in range(3))
            if (bx - ax) * (cy - by) - (by - ay) * (cx - bx) <= 1e-12 * (1 + abs(ax) + abs(bx) + abs(cx)) ** 2:
                return False
        return True

    merged = True
    while merged:
        merged = False
        owner: dict[tuple[int, int], int] = {}
        for pi, ring in enumerate(pieces):
            if ring is None:
                continue
            for a, b in zip(ring, ring[1:] + ring[:1]):
                q = owner.get((b, a))
                if q is None:
                    owner[(a, b)] = pi
                    continue
                other = pieces[q]
                # ring holds a -> b, other holds b -> a: ring from b round to a, then other's inside of a -> b
                walk = ring[ring.index(b) :] + ring[: ring.index(b)]
                walk = walk[: walk.index(a) + 1]
                back = other[other.index(a) :] + other[: other.index(a)]
                candidate = walk + back[1 : back.index(b)]
                if convex(candidate):
                    pieces[q], pieces[pi] = candidate, None
                    merged = True
                    break
            if merged:
                break
    return [r for r in pieces if r is not None]


def _signed_area(ring: Sequence[tuple[float, float]]) -> float:
    return 0.5 * sum(ax * by - bx * ay for (ax, ay), (bx, by) in zip(ring, list(ring[1:]) + list(ring[:1])))


def _nonconvex_polygon(pts: list[tuple[float, float]], k: float, sharpness: float | str | None) -> Region:
    import shapely

    if len(set(pts)) != len(pts):
        twice = next(p for p in pts if pts.count(p) > 1)
        at = [i + 1 for i, p in enumerate(pts) if p == twice]
        raise RegionError(f"polygon.vertices: expected distinct vertices, got {list(twice)} as vertices {at}")
    crossing = _edge_crossing(pts)
    if crossing is not None:
        raise RegionError(
            f"polygon.vertices: expected a simple polygon (edges that meet only at shared vertices), got {crossing}"
        )
    area = _signed_area(pts)
    if abs(area) <= 1e-12:
        raise RegionError(f"polygon.vertices: expected a polygon of non-zero area, got {pts}")
    if area < 0:
        pts = pts[::-1]
    outline = shapely.Polygon(pts)
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    diameter = math.hypot(max(xs) - min(xs), max(ys) - min(ys))
    c = POLYGON_SHARPNESS / diameter if sharpness in (None, "auto") else _positive(sharpness, "polygon.sharpness")
    z = body_symbols(2)
    vx = [_decimal(p[0]) for p in pts]
    vy = [_decimal(p[1]) for p in pts]
    pieces = []
    for ring in _convex_pieces(pts):
        sides = []
        for a, b in zip(ring, ring[1:] + ring[:1]):
            ex, ey = pts[b][0] - pts[a][0], pts[b][1] - pts[a][1]
            length = math.hypot(ex, ey)
            nx, ny = _decimal(ey / length), _decimal(-ex / length)
            sides.append(nx * (z[0] - vx[a]) + ny * (z[1] - vy[a]))
        pieces.append(smooth_max(*sides, sharpness=c, field="polygon.sharpness"))
    f = pieces[0] if len(pieces) == 1 else smooth_min(*pieces, sharpness=c, field="polygon.sharpness")
    gap = zero_set_distance(f, outline)
    note = (
        f"polygon of {len(pts)} vertices as {len(pieces)} convex pieces, smooth union and rounded corners of sharpness {c:.3g}: "
        f"its zero set lies within {gap:.3g} of the polygon's boundary (Hausdorff distance, sampled)"
    )
    return Region((Objective(f, 2, k, (), "polygon"),), "polygon", (note,))


def _decimal(value: float) -> sp.Expr:
    """A coordinate or normal's component as an exact rational (``show`` prints it rounded: :func:`~swarmshape.symbolic.display.readable`)."""
    return exact(float(value))


def zero_set_distance(f: sp.Expr, outline: object, resolution: int = 500) -> float:
    """Hausdorff distance between the zero set of f(x1, x2) and a shapely polygon's boundary.

    The zero set is the 0-contour of f on a ``resolution``² grid over the polygon's box
    widened by a fifth (contourpy), so the distance is sampled: within about the grid
    spacing squared times the curvature of the true one.
    """
    import contourpy
    import numpy as np
    import shapely

    x1, x2 = body_symbols(2)
    fn = sp.lambdify((x1, x2), f, modules="numpy")
    lo_x, lo_y, hi_x, hi_y = outline.bounds
    pad = 0.2 * max(hi_x - lo_x, hi_y - lo_y)
    gx = np.linspace(lo_x - pad, hi_x + pad, resolution)
    gy = np.linspace(lo_y - pad, hi_y + pad, resolution)
    X, Y = np.meshgrid(gx, gy)
    with np.errstate(all="ignore"):
        F = np.broadcast_to(np.asarray(fn(X, Y), dtype=float), X.shape)
    lines = [ln for ln in contourpy.contour_generator(gx, gy, F).lines(0.0) if len(ln) >= 2]
    if not lines:
        return math.inf
    zero = shapely.multilinestrings([shapely.linestrings(ln) for ln in lines])
    return float(shapely.hausdorff_distance(zero, outline.exterior, densify=0.01))


def triangle(circumradius: float = 1.5, k: float = 1.0) -> Region:
    """Equilateral triangle with the given circumradius, apex up (Fig. 1)."""
    R = _positive(circumradius, "triangle.circumradius")
    verts = [(R * math.cos(math.pi / 2 + 2 * math.pi * i / 3), R * math.sin(math.pi / 2 + 2 * math.pi * i / 3)) for i in range(3)]
    reg = polygon(verts, k)
    return Region(reg.objectives, "triangle")


def square(side: float = 2.5, k: float = 1.0) -> Region:
    """Axis-aligned square of the given side (Fig. 1)."""
    h = _positive(side, "square.side") / 2
    reg = polygon([(-h, -h), (h, -h), (h, h), (-h, h)], k)
    return Region(reg.objectives, "square")


def superellipse(a: float = 1.5, b: float = 1.5, p: float = 4.0, k: float = 1.0) -> Region:
    """Rounded square ``|x1/a|^p + |x2/b|^p − 1 ≤ 0`` with p > 1 (C¹ for p > 1).

    An even integer p gives a polynomial; any other p uses ``Abs`` (still C¹).
    """
    a_, b_ = exact(_positive(a, "superellipse.a")), exact(_positive(b, "superellipse.b"))
    p_ = _positive(p, "superellipse.p")
    if p_ <= 1:
        raise RegionError(f"superellipse.p: expected a number > 1 (C¹ boundary), got {p}")
    x1, x2 = body_symbols(2)
    pe = exact(p_)
    if p_.is_integer() and int(p_) % 2 == 0:
        f = (x1 / a_) ** pe + (x2 / b_) ** pe - 1
    else:
        f = sp.Abs(x1 / a_) ** pe + sp.Abs(x2 / b_) ** pe - 1
    return Region((Objective(f, 2, k, (), "superellipse"),), "superellipse")


def ball(radius: float = 1.5, k: float = 1.0) -> Region:
    """3D ball ``‖Δx‖² − R² ≤ 0``."""
    R = exact(_positive(radius, "ball.radius"))
    return Region((Objective(_sq(body_symbols(3)) - R**2, 3, k, (), "ball"),), "ball")


def shell(inner: float = 1.0, outer: float = 1.5, k: float = 0.1) -> Region:
    """3D spherical shell, the ring (3) in three dimensions."""
    return _annulus(inner, outer, k, 3, "shell")


def ellipsoid(a: float = 2.0, b: float = 1.5, c: float = 1.0, k: float = 1.0) -> Region:
    """3D axis-aligned ellipsoid ``x1²/a² + x2²/b² + x3²/c² − 1 ≤ 0``."""
    ax = [exact(_positive(v, f"ellipsoid.{n}")) for v, n in ((a, "a"), (b, "b"), (c, "c"))]
    z = body_symbols(3)
    f = sum((zi**2 / ai**2 for zi, ai in zip(z, ax)), sp.Integer(0)) - 1
    return Region((Objective(f, 3, k, (), "ellipsoid"),), "ellipsoid")


@dataclass(frozen=True)
class Shape:
    """A built-in shape: its constructor, dimension, and named parameters with defaults."""

    name: str
    build: Callable[..., Region]
    dimension: int
    parameters: dict[str, object] = field(default_factory=dict)
    doc: str = ""

    def __call__(self, *args: object, **kwargs: object) -> Region:
        """The region: ``SHAPES["ellipse"](a=3, b=1)`` is ``ellipse(a=3, b=1)``."""
        return self.build(*args, **kwargs)


def _shape(name: str, fn: Callable[..., Region], dim: int, **params: object) -> Shape:
    summary = (fn.__doc__ or "").strip().split("\n\n")[0]  # the docstring's whole first paragraph
    return Shape(name, fn, dim, params, " ".join(line.strip() for line in summary.splitlines()))


SHAPES: dict[str, Shape] = {
    s.name: s
    for s in (
        _shape("circle", circle, 2, radius=1.5, k=1.0, center=[0.0, 0.0]),
        _shape("ellipse", ellipse, 2, a=2.0, b=1.0, angle=0.0, k=1.0),
        _shape("ring", ring, 2, inner=0.8, outer=1.7, k=0.1),
        _shape("crescent", crescent, 2, outer=1.75, inner=1.1, shift=[-0.8, -0.8], k=0.1),
        _shape("half-plane", half_plane, 2, normal=[1.0, 0.0], distance=1.0, k=1.0),
        _shape("polygon", polygon, 2, vertices=[[-1.0, -1.0], [1.0, -1.0], [0.0, 1.0]], k=1.0, sharpness="auto"),
        _shape("triangle", triangle, 2, circumradius=1.5, k=1.0),
        _shape("square", square, 2, side=2.5, k=1.0),
        _shape("superellipse", superellipse, 2, a=1.5, b=1.5, p=4.0, k=1.0),
        _shape("ball", ball, 3, radius=1.5, k=1.0),
        _shape("shell", shell, 3, inner=1.0, outer=1.5, k=0.1),
        _shape("ellipsoid", ellipsoid, 3, a=2.0, b=1.5, c=1.0, k=1.0),
    )
}
