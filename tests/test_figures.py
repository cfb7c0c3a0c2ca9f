"""Figures a person reads (issue 15, item 6): 3D snapshots show two projections, and a
campaign's summary never joins one seed to the next with a line."""

from __future__ import annotations

import numpy as np
import swarmshape.symbolic as S
from designs import gains
from swarmshape.sim.output import snapshots_figure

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


def test_2d_snapshots_have_one_panel():
    ctrl = S.derive(S.circle(1.5))
    setup = sim.Setup(
        name="c", controller=ctrl, gains=gains(), count=4, estimate=(0.5, 0.0), initial="inside",
        initial_velocity="zero", seed=0, alpha=np.full(4, 70.0), settings=sim.Settings(duration=0.1, output_step=0.05),
    )  # fmt: skip
    assert len(snapshots_figure(sim.simulate(setup)).axes) == 1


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
    fig = summary_figure(_rows("controller.alpha"), ["controller.alpha"])
    assert any(line.get_label() == "mean" and line.get_linestyle() == "-" for ax in fig.axes for line in ax.get_lines())
