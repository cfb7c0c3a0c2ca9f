"""Figures a person reads: 3D snapshots show two projections, and a
campaign's summary never joins one seed to the next with a line."""

from __future__ import annotations

import dataclasses

import numpy as np
import swarmshape.symbolic as S
from designs import gains
from swarmshape.sim.output import lyapunov_figure, region_function, region_grid, snapshots_figure

from swarmshape import sim
from swarmshape.campaign import summary_figure


def test_3d_snapshots_show_the_x1_x2_and_x1_x3_projections():
    ctrl = S.derive(S.ball(1.5), path=S.Path.paper(3))
    setup = sim.Setup(
        name="ball", controller=ctrl, gains=gains(), count=6, estimate=(0.5, 0.0), initial="inside",
        initial_velocity="zero", seed=0, alpha=np.full(6, 70.0), settings=sim.Settings(duration=0.2, output_step=0.1),
    )  # fmt: skip
    fig = snapshots_figure(sim.simulate(setup))
    labels = [(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes]
    assert labels == [("$x_1$ (m)", "$x_2$ (m)"), ("$x_1$ (m)", "$x_3$ (m)")]
    # each projection draws the robots' own coordinates: the x1–x3 panel's points are (x1, x3)
    res_pts = [np.concatenate([c.get_offsets() for c in ax.collections if hasattr(c, "get_offsets")]) for ax in fig.axes]
    assert all(len(p) >= 6 for p in res_pts)


def test_a_3d_outline_is_the_region_s_projection_not_a_section():
    # The robots are projections, so the outlines are too: sections through the swarm's median
    # x3 would draw robots inside a tilted torus far outside every outline. The
    # ball ‖x‖ ≤ 1.5 at the origin: its section at x3 = 1.2 is the disc of radius
    # sqrt(1.5² − 1.2²) = 0.9, its projection on x1–x2 the disc of radius 1.5; (1.4, 0) is in
    # the second only.
    run = _short_circle_run()
    ball = dataclasses.replace(run, controller=S.derive(S.ball(1.5), path=S.Path((S.TIME * 0, S.TIME * 0, S.TIME * 0))))
    fn = region_function(ball)
    centre, half = np.array([0.0, 0.0, 1.2]), 2.0
    G1, G2, section = region_grid(fn, 3, 0.0, centre, half, (0, 1), res=201)
    _, _, shadow = region_grid(fn, 3, 0.0, centre, half, (0, 1), res=201, depth=(-1.6, 1.6, 161))
    at = (np.abs(G1 - 1.4) < 1e-9) & (np.abs(G2) < 1e-9)  # the grid holds (1.4, 0): spacing 0.02
    assert at.sum() == 1 and section[at][0] > 0 > shadow[at][0]
    # where the grid point is off the ball's projection, the shadow says so too
    far = (np.abs(G1 - 1.6) < 1e-9) & (np.abs(G2) < 1e-9)
    assert shadow[far][0] > 0


def test_3d_snapshots_draw_every_robot_inside_within_its_outline():
    # The property the projections' outlines exist for: a robot inside the region at a sample
    # is drawn inside that sample's outline, on both planes (an ellipsoid tumbling about x1).
    from matplotlib.contour import ContourSet
    from matplotlib.path import Path as MplPath

    motion = S.Motion(3, angle=S.TIME, axis=(1, 0, 0), feedforward=True)
    ctrl = S.derive(S.ellipsoid(1.6, 1.0, 0.5), path=S.Path.paper(3), motion=motion)
    setup = sim.Setup(
        name="tumbling", controller=ctrl, gains=gains(), count=12, estimate=(0.5, 0.0), initial="inside",
        initial_velocity="zero", seed=1, alpha=np.full(12, 70.0), settings=sim.Settings(duration=0.6, output_step=0.3),
    )  # fmt: skip
    run = sim.simulate(setup)
    fn = region_function(run)
    checked = 0
    for ax, (a, b) in zip(snapshots_figure(run).axes, [(0, 1), (0, 2)]):
        outline = None
        k = 0
        for c in ax.collections:  # in drawing order: each sample's outline, then its robots
            if isinstance(c, ContourSet):
                outline = [MplPath(v) for p in c.get_paths() for v in p.to_polygons()]
                continue
            X = run.X[k]
            for x in X[np.max(fn(float(run.times[k]), X), axis=1) <= -1e-3]:
                assert any(p.contains_point((x[a], x[b])) for p in outline), (k, x)
                checked += 1
            k += 1
    assert checked >= 30


def _short_circle_run() -> sim.Result:
    """4 robots in the paper's circle for 0.1 s, sampled every 0.05 s."""
    setup = sim.Setup(
        name="c", controller=S.derive(S.circle(1.5)), gains=gains(), count=4, estimate=(0.5, 0.0), initial="inside",
        initial_velocity="zero", seed=0, alpha=np.full(4, 70.0), settings=sim.Settings(duration=0.1, output_step=0.05),
    )  # fmt: skip
    return sim.simulate(setup)


def test_2d_snapshots_have_one_panel():
    assert len(snapshots_figure(_short_circle_run()).axes) == 1


def _rows(key: str) -> list[dict]:
    return [
        {key: s, "status": "ok", "max_region_violation": 0.01 * s, "min_pair_distance": 0.3, "max_velocity_error": 0.1,
         "lyapunov_final": 100.0 + s}
        for s in range(5)
    ]  # fmt: skip


def test_seeds_are_points_with_their_mean_not_a_joined_line():
    fig = summary_figure(_rows("seed"), ["seed"])
    for ax in fig.axes:
        for line in ax.get_lines():
            xs = np.asarray(line.get_xdata(), dtype=float)
            joined = line.get_linestyle() not in ("None", "", " ") and len(set(xs)) > 1 and line.get_label() != "mean over seeds"
            assert not joined, (ax.get_ylabel(), line.get_label())
    # a varied parameter is still drawn as a line through its means
    fig = summary_figure(_rows("controller.alpha"), ["controller.alpha"], name="egg.toml")
    assert any(line.get_label() == "mean" and line.get_linestyle() == "-" for ax in fig.axes for line in ax.get_lines())
    # one legend says what the marks and lines are (the mean's line too),
    # the title names the scenario and a metric its unit
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == ["run", "mean"]
    assert fig.get_suptitle() == "egg.toml: campaign of 5 runs"
    assert "min_pair_distance (m)" in [ax.get_ylabel() for ax in fig.axes]


def test_a_metric_equal_up_to_rounding_is_drawn_flat_without_an_offset():
    # A metric that differs across runs only by rounding is not drawn as a spread with an
    # offset label ("1e-12 + 3e-1"); the panel shows one value, 0.3, in plain ticks.
    # (Spreads below ~1e-15 relative matplotlib itself treats as one value.)
    rows = _rows("controller.alpha")
    for k, r in enumerate(rows):
        r["min_pair_distance"] = 0.3 + k * 1e-12
    fig = summary_figure(rows, ["controller.alpha"])
    fig.canvas.draw()
    (ax,) = [a for a in fig.axes if a.get_ylabel() == "min_pair_distance (m)"]
    lo, hi = ax.get_ylim()
    assert lo < 0.3 * 0.96 and hi > 0.3 * 1.04  # ±5 % of the value, not ±1e-12
    assert ax.yaxis.get_offset_text().get_text() == ""
    # a real spread is left to matplotlib (lyapunov_final 100..104)
    (lv,) = [a for a in fig.axes if a.get_ylabel() == "lyapunov_final"]
    assert 99 < lv.get_ylim()[0] < 100 and 104 < lv.get_ylim()[1] < 105
    # A spread of 1e-7 m/s (here 4e-8 m/s, 4e-7 relative, below the default rtol 1e-6: the
    # runs' integration error) is drawn flat; 4e-5 relative is drawn as a spread.
    for step, flat in ((1e-8, True), (1e-6, False)):
        for k, r in enumerate(rows):
            r["max_velocity_error"] = 0.1 + k * step
        fig = summary_figure(rows, ["controller.alpha"])
        fig.canvas.draw()
        (ax,) = [a for a in fig.axes if a.get_ylabel() == "max_velocity_error (m/s)"]
        lo, hi = ax.get_ylim()
        assert (lo < 0.1 * 0.96 and hi > 0.1 * 1.04) == flat, (step, lo, hi)


def test_v_within_a_decade_is_drawn_on_a_linear_axis_and_otherwise_on_a_log_one():
    # V from 30.7 to 30.6 on a log axis would label each tick 3.07×10¹, 3.06×10¹, ...
    short = _short_circle_run()
    assert short.lyapunov.max() < 10 * short.lyapunov.min()  # the premise: V barely moves in 0.1 s
    fig = lyapunov_figure(short)
    fig.canvas.draw()
    assert fig.axes[0].get_yscale() == "linear" and fig.axes[0].yaxis.get_offset_text().get_text() == ""
    # the same run's V replaced by one that falls from 1000 by e^-50 (what the figure draws is
    # chosen from V alone): a log axis
    falling = dataclasses.replace(short, lyapunov=1000 * np.exp(-500 * short.times))
    assert lyapunov_figure(falling).axes[0].get_yscale() == "log"


def test_the_lyapunov_figure_says_when_29_is_not_v_dot():
    # A rotating region without feedforward: the panel of "closed-form V̇ (29)" says in its
    # title that (29) leaves a term there (verify's moving_region_identity names it).
    run = _short_circle_run()
    assert lyapunov_figure(run).axes[1].get_title() == ""
    # its symmetric log axis says where it is linear (only 0 is ticked there), and has minor
    # ticks at 2..9 of each decade (so a plateau at −0.3 reads at a tick, not between −10⁰ and −10⁻¹)
    vdot_axis = lyapunov_figure(run).axes[1]
    assert vdot_axis.get_ylabel().endswith("log scale, linear within ±0.001")
    lo, hi = vdot_axis.get_ylim()
    minor = [v for v in vdot_axis.yaxis.get_minorticklocs() if lo <= v <= hi]
    assert any(np.isclose(abs(v), 0.3) or np.isclose(abs(v), 3.0) for v in minor), minor
    unfed = dataclasses.replace(run, controller=S.derive(S.ellipse(2.0, 1.0), motion=S.Motion(2, angle=S.TIME / 5)))
    title = lyapunov_figure(unfed).axes[1].get_title()
    assert title == "(29) is not dV/dt for this design: the region rotates without its motion fed forward", title
    # A circle turning about its centre leaves no term (∂f/∂t + ∇f·ẋ_o =
    # 2(x − x_o)ᵀ R Ṙᵀ (x − x_o) = 0, R Ṙᵀ skew), as moving_region_identity computes: no title there
    turning = dataclasses.replace(run, controller=S.derive(S.circle(1.5), motion=S.Motion(2, angle=S.TIME / 5)))
    assert lyapunov_figure(turning).axes[1].get_title() == ""
    # fed forward, a scaling region leaves only the pair term, −2 γ k_p k_ij (ṡ/s) Σ max(0, g_ij) ‖Δx‖²
    # (verify's moving_region_identity): the title says where; without feedforward, for the design
    fed = S.Motion(2, scale=1 + S.TIME / 5, feedforward=True)
    scaling = dataclasses.replace(run, controller=S.derive(S.circle(1.5), motion=fed))
    assert lyapunov_figure(scaling).axes[1].get_title() == "(29) is not dV/dt where pairs overlap: the region scales"
    unfed_scaling = dataclasses.replace(run, controller=S.derive(S.circle(1.5), motion=S.Motion(2, scale=1 + S.TIME / 5)))
    assert lyapunov_figure(unfed_scaling).axes[1].get_title() == "(29) is not dV/dt for this design: the region scales"


def test_a_3d_animation_shows_both_projections(tmp_path):
    # The 3D GIF draws both projections (a rotation about x1 is invisible in x1–x2), with axis labels.
    from PIL import Image
    from swarmshape.sim.output import animation_gif

    ctrl = S.derive(S.ball(1.5), path=S.Path.paper(3))
    setup = sim.Setup(
        name="ball", controller=ctrl, gains=gains(), count=4, estimate=(0.5, 0.0), initial="inside",
        initial_velocity="zero", seed=0, alpha=np.full(4, 70.0), settings=sim.Settings(duration=0.1, output_step=0.05),
    )  # fmt: skip
    animation_gif(sim.simulate(setup), tmp_path / "a.gif", frames=3)
    with Image.open(tmp_path / "a.gif") as im:
        assert im.n_frames == 3 and im.size[0] > 1.8 * im.size[1]  # two square panels side by side
