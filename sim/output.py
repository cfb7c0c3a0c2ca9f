"""Writing a run: ``result.json``, ``trajectory.npz``, figures and an animation.

The run's files are one set, written with :func:`~swarmshape.symbolic.files.write_set`:
all of them into a staging folder beside the output folder, which then takes the output
folder's place by a rename.  An interrupted or failed write (a full disk, a file size
limit, a second SIGINT or SIGTERM) leaves the previous run's files byte for byte and no
temporary file; a user's own files in the folder are carried over.  Figures are :class:`matplotlib.figure.Figure` objects drawn by the
Agg canvas: nothing here registers a figure with pyplot or changes matplotlib's backend.
"""

from __future__ import annotations

import base64
import contextlib
import html
import io
import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib
import numpy as np
import sympy as sp
from matplotlib.figure import Figure
from matplotlib.ticker import SymmetricalLogLocator
from swarmshape.symbolic import SwarmshapeError
from swarmshape.symbolic.files import prepare_output_dir, write_set

from .certified import premise
from .sigint import HeldSigint

if TYPE_CHECKING:  # annotations only: Result.save and Result._repr_html_ call this module
    from .result import Result

#: The region's objective values max over l of f_l(t, x) at many points: (t, (K, n)) -> (K, m).
RegionFunction = Callable[[float, np.ndarray], np.ndarray]


class OutputError(SwarmshapeError, OSError):
    """The output directory cannot be written."""


def prepare_directory(out_dir: Path) -> Path:
    """Create ``out_dir`` (or accept an existing directory); refuse a file or a read-only place.

    :func:`~swarmshape.symbolic.files.prepare_output_dir` with the simulator's error, which
    the CLI reports as one line naming ``--out``.

    Raises
    ------
    OutputError
        When ``out_dir`` is a file, cannot be created, or is not writable.
    """
    return prepare_output_dir(out_dir, error=OutputError)


def region_grid(
    fn: RegionFunction,
    n: int,
    t: float,
    centre: np.ndarray,
    half: float,
    axes: tuple[int, int] = (0, 1),
    res: int = 220,
    depth: tuple[float, float, int] | None = None,
):
    """max_l f_l on a grid around ``centre`` in the plane of ``axes``.

    In 3D with ``depth = (lo, hi, k)`` its minimum over k values of the third coordinate
    from lo to hi: the region's projection (shadow) on the plane, whose outline holds the
    projection of every robot inside the region (a section through one x3 does not: robots
    inside a tilted torus would be drawn far outside its outline).  Without ``depth``,
    the section through ``centre``.
    """
    a, b = axes
    g1 = np.linspace(centre[a] - half, centre[a] + half, res)
    g2 = np.linspace(centre[b] - half, centre[b] + half, res)
    G1, G2 = np.meshgrid(g1, g2)
    pts = np.tile(np.asarray(centre, dtype=float)[:n], (res * res, 1))
    pts[:, a], pts[:, b] = G1.ravel(), G2.ravel()
    if depth is None or n == 2:
        return G1, G2, np.max(fn(t, pts), axis=1).reshape(res, res)
    other = 3 - a - b
    F = np.full(res * res, np.inf)
    for x in np.linspace(*depth):
        pts[:, other] = x
        F = np.fmin(F, np.max(fn(t, pts), axis=1))
    return G1, G2, F.reshape(res, res)


def _extent(result: Result, k: int) -> tuple[np.ndarray, float]:
    """The region's centre (world frame) at sample k and a radius about it that holds the region."""
    ctrl = result.controller
    t = float(result.times[k])
    geo = _geometry(result)
    A = ctrl.motion.body_map_at(t)
    xo = ctrl.path.at(t)[0]
    return xo + np.linalg.solve(A, geo.interior_point), geo.bounding_radius * float(np.linalg.norm(np.linalg.inv(A), 2))


def _body_outline(result: Result, fn: RegionFunction) -> np.ndarray:
    """Points in body coordinates z = A(t)(x − x_o(t)) whose hull holds the region, (m, n), from a grid at t = 0.

    The vertices of the convex hull of the grid points inside the region, padded by a grid
    step: an affine map takes a hull to the hull of its image, so mapped to the world frame
    at any sample they give the region's extent there.  Tighter than the sphere of the
    bounding radius about the interior point, which for a region whose interior point is off
    its middle (an annulus sector) is up to twice its size and would leave half of the
    animation's frame empty.
    """
    from scipy.spatial import ConvexHull, QhullError

    ctrl = result.controller
    n = ctrl.dimension
    centre, reach = _extent(result, 0)
    res = 120 if n == 2 else 36
    axes = [np.linspace(c - 1.05 * reach, c + 1.05 * reach, res) for c in centre]
    pts = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    with np.errstate(all="ignore"):
        inside = pts[np.max(fn(0.0, pts), axis=1) <= 0]
    A, xo = ctrl.motion.body_map_at(0.0), ctrl.path.at(0.0)[0]
    if len(inside) <= n:  # a region thinner than the grid: the sphere's box
        z = A @ (centre - xo)
        corners = np.stack([g.ravel() for g in np.meshgrid(*[(-reach, reach)] * n, indexing="ij")], axis=1)
        return z + corners
    step = 2.1 * reach / (res - 1)
    Z = (inside - xo) @ A.T
    pad = np.stack([g.ravel() for g in np.meshgrid(*[(-step, step)] * n, indexing="ij")], axis=1)
    try:
        Z = Z[ConvexHull(Z).vertices]
    except QhullError:  # flat (all on a line or plane): its points as they are
        pass
    return (Z[:, None, :] + pad[None, :, :]).reshape(-1, n)


def _view(result: Result, k: int, outline: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Centre and half-width of a view holding the region at sample k and the swarm.

    With ``outline`` (:func:`_body_outline`) the region is those points mapped to the world
    frame at sample k, else the sphere of :func:`_extent`.
    """
    ctrl = result.controller
    X = result.X[k]
    if outline is None:
        centre_region, reach = _extent(result, k)
        lo_r, hi_r = centre_region - reach, centre_region + reach
    else:
        t = float(result.times[k])
        W = ctrl.path.at(t)[0] + np.linalg.solve(ctrl.motion.body_map_at(t), outline.T).T
        lo_r, hi_r = W.min(axis=0), W.max(axis=0)
    lo = np.minimum(X.min(axis=0), lo_r)
    hi = np.maximum(X.max(axis=0), hi_r)
    centre = (lo + hi) / 2
    return centre, float(np.max(hi - lo) / 2 * 1.08 + 0.05)


def _depth(result: Result, k: int, axes: tuple[int, int], count: int) -> tuple[float, float, int]:
    """The third coordinate's range the region spans at sample k, sampled ``count`` times (3D shadows)."""
    centre_region, reach = _extent(result, k)
    other = 3 - axes[0] - axes[1]
    return float(centre_region[other] - reach), float(centre_region[other] + reach), count


def _only_the_start(result: Result) -> str:
    """What a figure of a run with one saved sample says (else it reads as empty panels)."""
    return f"only t = 0 saved: the run stopped at t = {result.t_end:.3g} s, before the first output step"


def _geometry(result: Result):
    from swarmshape.symbolic import geometry

    return geometry(result.controller.region)


def region_function(result: Result) -> RegionFunction:
    """The objectives f_l(t, x) (2) of the run's region, vectorised over points (built once per figure)."""
    ctrl = result.controller
    fl = sp.lambdify([ctrl.t, *ctrl.x], list(ctrl.regional.f), modules="numpy")

    def values(t: float, pts: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            vals = fl(t, *pts.T)
        return np.stack([np.broadcast_to(np.asarray(v, dtype=float), (len(pts),)) for v in vals], axis=1)

    return values


def _path_points(result: Result, t0: float, t1: float) -> np.ndarray:
    ctrl = result.controller
    ts = np.linspace(t0, t1, 400)
    fn = sp.lambdify(ctrl.t, list(ctrl.path.position), modules="numpy")
    return np.stack([np.broadcast_to(np.asarray(c, dtype=float), ts.shape) for c in fn(ts)], axis=1)


def snapshots_figure(result: Result, count: int = 6) -> Figure:
    """The swarm at several times along the path with the region's outline (Figs. 4–8).

    In 3D two projections, on x1–x2 and on x1–x3, each with the outline of the region's
    projection on that plane.  A :class:`matplotlib.figure.Figure` not registered with
    pyplot (save it with ``savefig``).
    """
    S = len(result.times)
    idx = sorted({round(k) for k in np.linspace(0, S - 1, min(count, S))})
    n = result.controller.dimension
    planes = [(0, 1)] if n == 2 else [(0, 1), (0, 2)]
    path = _path_points(result, 0.0, float(result.times[-1]) if S else 0.0)
    fig = Figure(layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(planes), 1))
    colors = matplotlib.colormaps["viridis"](np.linspace(0, 0.9, len(idx)))
    fn = region_function(result)
    aspects = []
    for ax, (a, b) in zip(axes, planes):
        ax.plot(path[:, a], path[:, b], color="0.7", lw=1, zorder=0, label="path $x_o(t)$")
        drawn = [path[:, [a, b]]]
        for c, k in zip(colors, idx):
            t = float(result.times[k])
            X = result.X[k]
            centre, half = _view(result, k)
            depth = _depth(result, k, (a, b), 40) if n == 3 else None
            G1, G2, F = region_grid(fn, n, t, centre, half, (a, b), res=160 if n == 3 else 220, depth=depth)
            if np.nanmin(F) <= 0 <= np.nanmax(F):
                outline = ax.contour(G1, G2, F, levels=[0.0], colors=[c], linewidths=1.2)
                drawn += [p.vertices for p in outline.get_paths() if len(p.vertices)]
            marker = {"s": 6} if S > 1 else {"s": 14, "marker": "o"}
            ax.scatter(X[:, a], X[:, b], color=c, label=f"t = {t:.3g} s", **marker)
            drawn.append(X[:, [a, b]])
        # The limits are what is drawn, not the outline's sampling grid (a 3D grid is the
        # swarm's whole extent: the torus's panels were half empty).
        pts = np.concatenate(drawn)
        lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
        pad = 0.04 * float(np.max(hi - lo)) + 1e-9
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        aspects.append(float((hi[1] - lo[1] + 2 * pad) / (hi[0] - lo[0] + 2 * pad)))
        ax.set_aspect("equal")
        ax.set_xlabel(f"$x_{a + 1}$ (m)")
        ax.set_ylabel(f"$x_{b + 1}$ (m)")
    # The figure sized to the drawings at equal aspect: a panel is 7 in wide and as tall as its
    # aspect makes it (at most 6 in), narrower when taller than that (a tall sector would leave
    # a quarter of a fixed 11 in width blank); the labels, the title and the legend around them.
    widths = [7.0 if 7.0 * r <= 6.0 else max(2.5, 6.0 / r) for r in aspects]
    heights = [max(1.5, w * r) + 0.9 for w, r in zip(widths, aspects)]
    fig.set_size_inches(max(widths) + 3.2, sum(heights) + 0.5)
    axes[0].get_gridspec().set_height_ratios(heights)
    title = f"{result.name}: {result.X.shape[1]} robots, status {result.status}"
    if S == 1:  # nothing but the start was saved: said, not left to an empty-looking panel
        title += "\n" + _only_the_start(result)
    if n == 3:
        title += "\nprojections on $x_1$–$x_2$ and $x_1$–$x_3$; outlines: the region's projection on each plane"
    fig.suptitle(title, fontsize=10)
    # a figure legend outside the panels: constrained layout makes room for it (an axes legend
    # anchored beyond its axes is clipped at the right edge of a 3D figure)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right upper", fontsize=8)
    return fig


#: Where the V̇ panel's symmetric log scale is linear: |V̇| below this.
VDOT_LINEAR = 1e-3


def lyapunov_figure(result: Result) -> Figure:
    """V(t) of (23) and the closed form of V̇ (29) along the run (a Figure not registered with pyplot)."""
    fig = Figure(figsize=(7, 6), layout="constrained")
    a1, a2 = fig.subplots(2, 1, sharex=True)
    V = np.maximum(result.lyapunov, 1e-300)
    seen = V[np.isfinite(V)]
    # one sample is a point, which a line does not draw (a run that diverges before its first output step)
    mark = {"marker": "o"} if len(result.times) == 1 else {}
    if len(seen) and seen.max() < 10 * seen.min():
        # within a decade a log axis labels every tick 3.07×10¹, 3.06×10¹, ...: plain numbers read better
        a1.plot(result.times, V, color="C0", **mark)
        a1.ticklabel_format(axis="y", useOffset=False)
    else:
        a1.semilogy(result.times, V, color="C0", **mark)
    a1.set_ylabel("V (23)")
    title = f"{result.name}: Lyapunov-like function (status {result.status})"
    if len(result.times) == 1:
        title += "\n" + _only_the_start(result)
        if result.t_end > 0:
            a1.set_xlim(-0.05 * result.t_end, 1.05 * result.t_end)  # the span the run did cover
    a1.set_title(title, fontsize=10)
    a2.plot(result.times, result.vdot, color="C3", **mark)
    a2.set_yscale("symlog", linthresh=VDOT_LINEAR)
    # minor ticks at 2..9 of each decade: a plateau at −0.3 between the −10⁰ and −10⁻¹ labels
    # cannot be read otherwise
    a2.yaxis.set_minor_locator(SymmetricalLogLocator(base=10, linthresh=VDOT_LINEAR, subs=np.arange(2, 10)))
    # symlog's band around 0 has no tick but 0: said, or a V̇ of -1e-4 reads as zero
    a2.set_ylabel(f"closed-form V̇ (29)\nlog scale, linear within ±{VDOT_LINEAR:g}")
    if why := premise(result.controller):  # (29) is then not dV/dt: said where the curve is
        # fed forward, a scaling region leaves only the pair term: nothing while no pair is within r
        where = "where pairs overlap" if result.controller.motion.leaves_pair_term else "for this design"
        a2.set_title(f"(29) is not dV/dt {where}: {why.split(':')[0]}", fontsize=9)
    a2.set_xlabel("t (s)")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    return fig


def animation_gif(result: Result, path: Path, frames: int = 120) -> None:
    """An animation of the whole run with the moving region and the path (Pillow GIF).

    In 3D, as the snapshots, two projections (x1–x2 and x1–x3), each with the outline of the
    region's projection on that plane.  The camera follows the swarm and the region at a
    fixed zoom: the largest over the frames of what each frame shows.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    S = len(result.times)
    idx = np.unique(np.linspace(0, S - 1, min(frames, S)).astype(int))
    X = result.X
    fn, n = region_function(result), result.controller.dimension
    planes = [(0, 1)] if n == 2 else [(0, 1), (0, 2)]
    fig = Figure(figsize=(6 * len(planes), 6))  # no layout engine: it would lay out each of the frames again
    axes = np.atleast_1d(fig.subplots(1, len(planes)))
    outline = _body_outline(result, fn)
    views = {int(k): _view(result, int(k), outline) for k in idx}
    half = max(h for _, h in views.values())
    trail = _path_points(result, 0.0, float(result.times[-1]))

    def draw(k: int):
        t = float(result.times[k])
        centre, _ = views[k]
        for ax, (a, b) in zip(axes, planes):
            ax.clear()
            ax.plot(trail[:, a], trail[:, b], color="0.75", lw=1, zorder=0)
            depth = _depth(result, k, (a, b), 24) if n == 3 else None
            G1, G2, F = region_grid(fn, n, t, centre, half, (a, b), res=120, depth=depth)
            if np.nanmin(F) <= 0 <= np.nanmax(F):
                ax.contour(G1, G2, F, levels=[0.0], colors=["C1"])
            ax.scatter(X[k][:, a], X[k][:, b], s=8, color="C0")
            ax.set_xlim(centre[a] - half, centre[a] + half)
            ax.set_ylim(centre[b] - half, centre[b] + half)
            ax.set_aspect("equal")
            ax.set_xlabel(f"$x_{a + 1}$ (m)")
            ax.set_ylabel(f"$x_{b + 1}$ (m)")
            if n == 3:
                ax.set_title(f"projection on $x_{a + 1}$–$x_{b + 1}$ (outline: the region's projection)", fontsize=9)
        if n == 3:
            fig.suptitle(f"{result.name}  t = {t:.2f} s")
        else:
            axes[0].set_title(f"{result.name}  t = {t:.2f} s")
        return []

    anim = FuncAnimation(fig, draw, frames=list(idx), blit=False)
    anim.save(str(path), writer=PillowWriter(fps=15))


#: Every file a run writes (:func:`write_outputs`): an earlier run's that this one does not write go.
RUN_FILES = ("trajectory.npz", "snapshots.png", "lyapunov.png", "animation.gif", "result.json")


def write_outputs(result: Result, out_dir: Path, animate: bool = False, scenario_raw: dict | None = None) -> list[Path]:
    """Write every output of a run into ``out_dir``, as one set (:func:`~swarmshape.symbolic.files.write_set`).

    The folder then holds this run's files and no earlier run's (an ``animation.gif`` of a run
    with ``animate`` is removed by one without); other files in it are kept.  A SIGINT or
    SIGTERM while the files are written is held until the set is in place, then raised as
    :class:`~swarmshape.symbolic.interrupts.Interrupted`; a second one goes through, and the
    previous set stays.

    Raises
    ------
    OutputError
        Naming ``--out`` when the directory cannot be created or written; files already
        there from an earlier run are then left as they were, byte for byte.
    """
    out_dir = prepare_directory(out_dir)
    payload = dict(result.metrics())
    if scenario_raw is not None:
        payload["scenario_table"] = scenario_raw

    def save_npz(p: Path) -> None:
        cost = {} if result.sample_evaluations is None else {"rhs_evaluations": result.sample_evaluations}
        if result.sampled is not None:
            cost.update(result.sampled.arrays())
        with open(p, "wb") as fh:
            np.savez_compressed(
                fh, times=result.times, positions=result.X, velocities=result.V, estimates=result.H,
                lyapunov=result.lyapunov, vdot_closed_form=result.vdot, force_sum=result.force_sum,
                min_pair_distance=result.min_distance, **cost,
            )  # fmt: skip

    def png(make: Callable[[Result], Figure]) -> bytes:
        buf = io.BytesIO()
        make(result).savefig(buf, format="png", dpi=110)
        return buf.getvalue()

    files: dict[str, object] = {"trajectory.npz": save_npz}
    with HeldSigint() as held, _output_errors(out_dir):
        if len(result.times):
            files["snapshots.png"] = png(snapshots_figure)
            files["lyapunov.png"] = png(lyapunov_figure)
            if animate:
                files["animation.gif"] = lambda p: animation_gif(result, p)
        files["result.json"] = json.dumps(payload, indent=2, default=float, allow_nan=False) + "\n"
        written = write_set(out_dir, files, owned=RUN_FILES)
    held.raise_held()  # after the set is in place: the directory holds one run, whole
    return written


@contextlib.contextmanager
def _output_errors(out_dir: Path):
    try:
        yield
    except OSError as exc:
        raise OutputError(f"--out: cannot write to {str(out_dir)!r}: {exc.strerror or exc}") from None


#: The metrics a notebook shows of a run, with their units.
HTML_METRICS = (
    ("status", ""),
    ("reason", ""),
    ("robots", ""),
    ("t_end", "s"),
    ("fraction_inside", ""),
    ("max_region_violation", ""),
    ("min_pair_distance", "m"),
    ("max_velocity_error", "m/s"),
    ("lyapunov_initial", ""),
    ("lyapunov_final", ""),
    ("rhs_evaluations", ""),
    ("integration_wall_s", "s"),
)


def result_html(result: Result) -> str:
    """A run as HTML for a notebook: its status (green only when ``ok`` with no warning), its
    warnings, its key metrics (:meth:`Result.metrics`) and the snapshot figure embedded as a
    base64 PNG (no file, no pyplot)."""
    m = result.metrics()

    def shown(v: object) -> str:
        return "n/a" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)

    rows = "".join(
        f"<tr><th style='text-align:left'>{html.escape(k)}</th><td class='{html.escape(k)}'>{html.escape(shown(m.get(k)))}"
        f"{' ' + unit if unit and m.get(k) is not None else ''}</td></tr>"
        for k, unit in HTML_METRICS
    )
    # green only for a run that is ok with no warning standing (V rising, robots left outside ...)
    colour = "#b00" if result.status != "ok" else "#a60" if result.warnings else "#070"
    said = html.escape(str(result.status)) + (
        f", {len(result.warnings)} warning{'s' if len(result.warnings) != 1 else ''}" if result.warnings else ""
    )
    listed = "".join(
        f"<li class='warning {html.escape(str(w.kind))}'><code>{html.escape(str(w.kind))}</code>: {html.escape(w.message)}</li>"
        for w in result.warnings
    )
    listed = f"<ul class='warnings' style='color:#a60'>{listed}</ul>" if listed else ""
    img = ""
    if len(result.times):
        buf = io.BytesIO()
        snapshots_figure(result).savefig(buf, format="png", dpi=70)
        img = f"<img alt='snapshots' src='data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}'>"
    return (
        f"<div class='swarmshape-result'><p><b>Run {html.escape(result.name)}</b>: "
        f"<span class='status' style='color:{colour};font-weight:bold'>status {said}</span></p>"
        f"{listed}<table>{rows}</table>{img}</div>"
    )
