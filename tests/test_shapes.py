"""Shapes a designer draws: smooth unions (smooth_min, smooth_max, ``a | b``), any simple polygon, Min/Max kinks."""

from __future__ import annotations

import math
import os
import subprocess
import time

import mpmath
import numpy as np
import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
import sympy as sp
from designs import close, gains, random_states
from swarmshape.codegen.functions import controller_functions
from swarmshape.symbolic.errors import ExpressionError, RegionError
from swarmshape.symbolic.expr import parse_expression
from swarmshape.symbolic.region import polygon, zero_set_distance
from swarmshape.symbolic.smooth import LogSumExp, smooth_max, smooth_min

from swarmshape import load_scenario
from swarmshape.cli import main

X1, X2 = S.body_symbols(2)
NAMES = {"x1": X1, "x2": X2}
L_SHAPE = [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0)]
IDENTITIES = ["regressor_identity", "vdot_identity", "pair_antisymmetry", "symbolic_vdot_identity"]


def _toml(tmp_path, region: str, *, count: int = 10, duration: float = 0.5, initial: str = "inside") -> str:
    path = tmp_path / "design.toml"
    path.write_text(
        f'name = "design"\ndimension = 2\n{region}\n'
        f'[robots]\ncount = {count}\nmodel = "mass-damper"\nmass = 1.0\ndamping = 0.5\nestimate = [0.5, 0.0]\n'
        f'initial = "{initial}"\ninitial_velocity = "zero"\nseed = 0\n'
        "[controller]\nKs = 30\nkp = 1\nkij = 1\ngamma = 150\nalpha = 70\nL = 0.05\nr = 0.3\nrN = 0.6\n"
        f"[simulation]\nduration = {duration}\n"
    )
    return str(path)


# ----------------------------------------------------------------------------- the soft minimum


def test_the_union_lies_within_its_gap_below_the_min_as_mpmath_computes_it(rng):
    # min f - log(n)/c <= smooth_min <= min f, and the stable form equals -log(sum exp(-c f))/c
    # computed at 60 digits, also where exp(-c f) underflows or overflows in doubles (|f| up to 1e6).
    c = 4
    pieces = [X1, X2, X1 + X2]
    f = smooth_min(*pieces, sharpness=c)
    fn = sp.lambdify((X1, X2), f, modules="numpy")
    pts = np.vstack([rng.normal(scale=3, size=(200, 2)), rng.normal(scale=1e6, size=(50, 2))])
    got = fn(pts[:, 0], pts[:, 1])
    for (a, b), value in zip(pts, got):
        vals = [a, b, a + b]
        with mpmath.workdps(60):
            exact = -mpmath.log(mpmath.fsum(mpmath.exp(-c * mpmath.mpf(v)) for v in vals)) / c
        assert min(vals) - math.log(3) / c - 1e-9 * (1 + abs(min(vals))) <= value <= min(vals) + 1e-12 * (1 + abs(min(vals)))
        assert abs(value - float(exact)) <= 1e-12 * (1 + abs(float(exact)))
    # smooth_max is -smooth_min(-f): max <= smooth_max <= max + log(2)/c; at a tie the gap is attained
    assert float(smooth_max(X1, X2, sharpness=c).subs({X1: 1, X2: 1})) == pytest.approx(1 + math.log(2) / c, rel=1e-15)


def test_the_derivatives_of_the_union_never_take_exp_of_a_large_number():
    # d smooth_min/d f_i is the softmax weight exp(-c (f_i - smooth_min)) <= 1; far out, where
    # the naive exp(-c f_i) over/underflows, gradient and Hessian stay finite and exact:
    # at (0, -1e3) of two unit discs at (0, ±1), f2 is active: grad f = grad f2 = (0, 2 (x2 + 1)).
    f1, f2 = X1**2 + (X2 - 1) ** 2 - 1, X1**2 + (X2 + 1) ** 2 - 1
    f = parse_expression("union(x1**2 + (x2 - 1)**2 - 1, x1**2 + (x2 + 1)**2 - 1, sharpness=4)", NAMES)
    assert isinstance(f, LogSumExp) and f.pieces == (f1, f2)
    grad = sp.Matrix([f]).jacobian([X1, X2])
    hess = sp.hessian(f, (X1, X2))
    g, h = sp.lambdify((X1, X2), [grad, hess], modules="numpy")(0.0, -1e3)
    np.testing.assert_allclose(np.asarray(g, dtype=float).ravel(), [0.0, -1998.0], rtol=1e-14)
    np.testing.assert_allclose(np.asarray(h, dtype=float), [[2.0, 0.0], [0.0, 2.0]], rtol=1e-12)


def test_the_stable_union_of_two_discs_is_accepted():
    # f1 - log(1 + exp(-4 (f2 - f1)))/4 with f2 - f1 = 4 x2: exp overflows for x2 < -44 and the
    # region read "inside again at 1e+06".  The union of two unit discs touching at the origin:
    # its farthest point from either centre is 3 away, its area 2 pi = 6.283 (plus the thin gap).
    f1, f2 = "x1**2 + (x2 - 1)**2 - 1", "x1**2 + (x2 + 1)**2 - 1"
    f = parse_expression(f"{f1} - log(1 + exp(-4*(({f2}) - ({f1}))))/4", NAMES)
    region = S.Region((S.Objective(f, 2),))
    S.check_smoothness(region)
    geo = S.geometry(region)
    assert 2.99 < geo.bounding_radius < 3.1
    assert 6.2 < geo.area < 6.6


def test_the_parser_refuses_a_bad_sharpness_naming_it():
    with pytest.raises(ExpressionError, match=r"objective\[1\]\.expr: union.*sharpness in \(0, 1e6\], got 0"):
        parse_expression("union(x1, x2, sharpness=0)", NAMES, field="objective[1].expr")
    with pytest.raises(ExpressionError, match=r"keyword argument 'width'.*takes sharpness=c only"):
        parse_expression("smooth_max(x1, x2, width=2)", NAMES)
    with pytest.raises(ExpressionError, match="at least 2"):
        parse_expression("union(x1)", NAMES)


# ----------------------------------------------------------------------------- Min / Max kinks

NESTS = [
    "Min(Max(x1 - 2, -1 - x1, x2, -1 - x2), Max(x1, -1 - x1, x2 - 2, -1 - x2))",
    "Min(Max(Abs(x1)-2, Abs(x2)-1), Max(Abs(x1)-1, Abs(x2)-2))",
    "Min(Max(Abs(x1)-2, 0)**2 + Max(Abs(x2)-1, 0)**2 - 0.25, Max(Abs(x1)-1, 0)**2 + Max(Abs(x2)-2, 0)**2 - 0.25)",
]


@pytest.mark.parametrize("expr", NESTS, ids=["two-rectangles", "abs-rectangles", "rounded-rectangles"])
def test_every_min_max_nest_is_refused_in_one_line_within_30_s(tmp_path, expr, capsys):
    spec = _toml(tmp_path, f'[[objective]]\nexpr = "{expr}"\n')
    start = time.perf_counter()
    assert main(["show", spec, "--summary"]) == 2
    assert time.perf_counter() - start < 30
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert "objective[1].expr: expected continuous first partials" in err
    assert "kink of" in err and "where f >= 0" in err and "on one side and" in err
    assert "union(a, b, ..., sharpness=c)" in err or "smooth_max(a, b, ..., sharpness=c)" in err


def test_the_kink_named_is_the_seam_of_the_two_discs_min_with_its_gradients():
    # Min(f1, f2) of two unit discs centred at (±1, 0) (overlapping): the seam x1 = 0 is a kink
    # outside the region for |x2| >= 0 (f = x2^2 there, 0 at the origin, the point nearest the
    # region); the gradients either side are grad f1 = (2 (x1 - 1), 2 x2) -> (-2, 0) and
    # grad f2 -> (2, 0) at the origin.
    f = sp.Min((X1 - 1) ** 2 + X2**2 - 1, (X1 + 1) ** 2 + X2**2 - 1)
    with pytest.raises(RegionError) as info:
        S.check_smoothness(S.Region((S.Objective(f, 2, label="discs"),)))
    text = str(info.value)
    assert "the gradient of discs jumps across the kink of Min(" in text
    point = [float(v) for v in text.split("at body point [")[1].split("]")[0].split(",")]
    assert abs(point[0]) < 1e-6 and abs(point[1]) < 0.05
    assert "grad f = [-2, 0] on one side and [2, 0] on the other" in text or "grad f = [2, 0] on one side and [-2, 0]" in text


# ----------------------------------------------------------------------------- polygons


def test_a_self_intersecting_polygon_is_refused_naming_the_edges():
    # the bow tie (0,0) (2,0) (0,2) (2,2): edge 2 runs (2,0)->(0,2), edge 4 (2,2)->(0,0); they cross at (1,1)
    with pytest.raises(RegionError, match=r"edge 2 \(vertex 2 to 3\) and edge 4 \(vertex 4 to 1\) meet at \[1, 1\]"):
        polygon([(0, 0), (2, 0), (0, 2), (2, 2)])
    with pytest.raises(RegionError, match=r"distinct vertices, got \[2.0, 0.0\] as vertices \[2, 4\]"):
        polygon([(0, 0), (2, 0), (2, 2), (2, 0), (1, 3)])


def test_both_orientations_give_the_same_region_and_the_measured_gap():
    # The L, counter-clockwise and clockwise.  c = 50/diameter = 50/sqrt(8) = 17.68; a right-angled
    # outer corner is rounded to where both edge distances are -d with -d + log(2)/c = 0, at
    # sqrt(2) d = sqrt(2) log(2)/c = 0.0554 from the corner: the zero set's Hausdorff distance.
    ccw, cw = polygon(L_SHAPE), polygon(L_SHAPE[::-1])
    assert ccw == cw
    (obj,) = ccw.objectives
    c = 50 / math.sqrt(8)
    import shapely

    gap = math.sqrt(2) * math.log(2) / c
    assert float(ccw.notes[0].split("lies within ")[1].split(" ")[0]) == pytest.approx(gap, abs=2e-3)
    assert zero_set_distance(obj.expr, shapely.Polygon(L_SHAPE)) == pytest.approx(gap, abs=2e-3)
    # inside the L's arm and in its notch
    fn = sp.lambdify((X1, X2), obj.expr)
    assert fn(0.5, 1.5) < 0 and fn(1.5, 0.5) < 0 and fn(1.5, 1.5) > 0


def test_polygon_vertices_show_as_decimals(tmp_path, capsys):
    # the triangle's normal (cos 30°, sin 30°) = (0.866025, 0.5) printed as 8660253861716607*x1/10000000000000000
    spec = _toml(tmp_path, '[region]\nshape = "triangle"\ncircumradius = 1.5\n')
    assert main(["show", spec, "--summary"]) == 0
    out = capsys.readouterr().out
    assert "0.866025*x1" in out and "8660253861716607" not in out


def test_show_states_the_gaps(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")  # show wraps to COLUMNS: one line per statement here
    spec = _toml(tmp_path, '[region]\nshape = "polygon"\nvertices = [[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]]\n')
    assert main(["show", spec, "--summary"]) == 0
    out = capsys.readouterr().out
    # log(2)/17.68 = 0.0392 for the soft min of the L's 2 pieces, log(4)/17.68 = 0.0784 for its 4-sided piece
    assert "1 smooth_min (min - log(n)/c <= f <= min; log(n)/c <= 0.0392" in out
    assert "2 smooth_max (max <= f <= max + log(n)/c; log(n)/c <= 0.0784" in out
    assert "its zero set lies within 0.055" in out  # sqrt(2) log(2)/17.68 = 0.05545 (the test above)


# ----------------------------------------------------------------------------- whole designs


def _three() -> S.Region:
    return S.circle(0.8, center=(1.2, 0.0)) | S.ellipse(1.2, 0.6) | S.square(1.2)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["three-shapes", "L-polygon"])
def test_the_union_of_three_shapes_and_a_nonconvex_polygon_agree_on_every_backend(name, rng):
    region = _three() if name == "three-shapes" else polygon(L_SHAPE)
    ctrl = S.derive(region)
    design = cg.build(ctrl, gains())
    backends = {b: cg.make_backend(design, b) for b in cg.BACKENDS}
    t, X, V, H, pi, pj, swarm = random_states(ctrl, 24, rng)
    terms = {b: be.all_terms(t, X, V, H, pi, pj, swarm) for b, be in backends.items()}
    assert (terms["numpy"]["f"] > 0).any() and (terms["numpy"]["f"] < 0).any()
    for b in ("casadi", "compiled"):
        for key, val in terms[b].items():
            assert np.all(np.isfinite(val)), (b, key)
            assert close(val, terms["numpy"][key]), (name, b, key, np.max(np.abs(val - terms["numpy"][key])))
    # far out, where exp(-c f) of the naive form underflows in every piece, f and xi stay finite
    _, region_fn = controller_functions(design)
    f, xi = region_fn(0.0, [300.0, -40.0])
    assert np.all(np.isfinite(np.asarray(f))) and np.all(np.isfinite(np.asarray(xi)))


UNIONS = {
    "three-shapes": "[[objective]]\n"
    'expr = "union((x1 - 1.2)**2 + x2**2 - 0.64, x1**2/1.44 + x2**2/0.36 - 1, '
    'smooth_max(x1 - 0.6, -x1 - 0.6, x2 - 0.6, -x2 - 0.6, sharpness=8), sharpness=8)"\n',
    "L-polygon": '[region]\nshape = "polygon"\nvertices = [[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]]\n',
    "superellipses": '[[objective]]\nexpr = "union((x1 - 0.8)**6 + x2**6 - 1, (x1 + 0.8)**6 + (x2/0.7)**6 - 1, sharpness=6)"\n',
    "superellipses-written-out": "[[objective]]\n"
    'expr = "-log(exp(-6*((x1 - 0.8)**6 + x2**6 - 1)) + exp(-6*((x1 + 0.8)**6 + (x2/0.7)**6 - 1)))/6"\n',
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(UNIONS))
def test_smooth_unions_load_simulate_on_every_backend_and_verify(tmp_path, name):
    sc = load_scenario(_toml(tmp_path, UNIONS[name]))
    # numpy's backend agrees with both on random states (the test above); simulating on it takes 80 s here
    for backend in ("compiled", "casadi") if name in ("three-shapes", "L-polygon") else ("compiled",):
        result = sc.with_overrides(set={"simulation.backend": backend}).simulate()
        assert result.status == "ok", (backend, result.status)
    report = sc.verify(only=IDENTITIES, states=40, symbolic_robots=[2], budget=None)
    assert {c.name: c.status for c in report.checks} == dict.fromkeys(IDENTITIES, "passed")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["three-shapes", "L-polygon"])
def test_the_exported_c_of_a_union_matches_the_compiled_functions(tmp_path, name):
    spec = _toml(tmp_path, UNIONS[name])
    out = tmp_path / "ctrl"
    assert main(["codegen", spec, "--out", str(out), "--neighbours", "12"]) == 0
    proc = subprocess.run(["make", "-C", str(out)], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    keys = {"t", "x", "v", "theta_hat", "alpha", "count", "neighbour_x", "neighbour_v", "f", "xi", "u", "theta_hat_dot"}
    got = {}
    for line in proc.stdout.splitlines():  # the example's printout, among make's own lines
        key, _, values = line.partition(":")
        if key in keys:
            got[key] = np.array([float(v) for v in values.split()]) if values.strip() else np.zeros(0)
    sc = load_scenario(spec)
    design = cg.build(sc.controller, sc.gains)
    control, region = controller_functions(design)
    n, k = design.n, int(got["count"][0])
    X = np.vstack([got["x"], got["neighbour_x"].reshape(k, n)])
    V = np.vstack([got["v"], got["neighbour_v"].reshape(k, n)])
    rho, rhod = cg.CasadiBackend(design).interactions(X, V, np.zeros(k, dtype=np.int64), np.arange(1, k + 1))
    u, thd = control(got["t"][0], got["x"], got["v"], got["theta_hat"], rho[0], rhod[0], got["alpha"][0])
    np.testing.assert_allclose(got["u"], np.asarray(u).ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got["theta_hat_dot"], np.asarray(thd).ravel(), rtol=1e-12, atol=1e-12)
    f, xi = region(got["t"][0], got["x"])
    np.testing.assert_allclose(got["f"], np.asarray(f).ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got["xi"], np.asarray(xi).ravel(), rtol=1e-12, atol=1e-12)


def test_the_star_example_loads_with_its_stated_gap():
    here = os.path.dirname(__file__)
    sc = load_scenario(os.path.join(here, "..", "examples", "star.toml"))
    (note,) = sc.region.notes
    assert "polygon of 10 vertices as 4 convex pieces" in note
    gap = float(note.split("lies within ")[1].split(" ")[0])
    # a tip of 36 degrees rounded by log(2)/20/sin(18 deg) = 0.112, the inner corners filled by less
    assert 0.09 < gap < 0.13
