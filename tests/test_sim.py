"""The simulator: neighbour lists, initial positions, invariances, failures, outputs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import pdist, squareform

import sim
import symbolic as S
from sim.initial import inside, outside
from swarmshape import load_scenario
from swarmshape.cli import main
from symbolic.checks import region_values

ROOT = Path(__file__).resolve().parents[1]


@given(
    seed=st.integers(0, 10_000),
    N=st.integers(2, 60),
    frac=st.floats(0.0, 0.999),
)
def test_neighbour_list_is_exact_while_displacements_are_below_the_bound(seed, N, frac):
    """Property: after moves below (r_N − r)/2, every pair closer than r is in the old list."""
    rng = np.random.default_rng(seed)
    nl = sim.NeighbourList(0.3, 0.6)
    X0 = rng.uniform(0, 2.0, size=(N, 2))
    pi, pj = nl(X0)
    listed = set(zip(pi.tolist(), pj.tolist()))
    step = rng.normal(size=(N, 2))
    step *= (frac * nl.max_displacement) / np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-300)
    X = X0 + step
    D = squareform(pdist(X))
    close = {(i, j) for i in range(N) for j in range(N) if i != j and D[i, j] < nl.r}
    assert close <= listed
    assert all((j, i) in listed for i, j in listed)  # symmetric neighbour sets (23)–(29)


def test_neighbour_list_can_miss_pairs_beyond_the_bound():
    """The bound is needed: moving two robots by (r_N − r)/2 each brings an unlisted pair to r."""
    nl = sim.NeighbourList(0.3, 0.6)
    X0 = np.array([[0.0, 0.0], [0.61, 0.0]])
    assert len(nl(X0)[0]) == 0
    X = X0 + np.array([[0.16, 0.0], [-0.16, 0.0]])
    assert np.linalg.norm(X[0] - X[1]) < 0.3


@pytest.mark.parametrize("region", [S.circle(1.5), S.ring(4.77, 4.78), S.crescent(), S.ball(1.5)])
def test_inside_placement_is_in_the_region_and_spaced(region):
    p = inside(region, 100 if region.dimension == 2 else 60, 0.3, np.random.default_rng(3))
    vals = region_values(region)(p.points)
    assert np.all(vals <= 0)
    assert np.min(pdist(p.points)) >= p.spacing - 1e-12
    assert 0.15 < p.spacing <= 0.3


def test_outside_placement_is_outside():
    p = outside(S.circle(1.5), 100, 0.3, np.random.default_rng(0))
    assert np.all(np.max(region_values(S.circle(1.5))(p.points), axis=1) > 0)
    assert np.min(pdist(p.points)) >= p.spacing - 1e-12


def _short(name: str, *overrides: str):
    return load_scenario(name, list(overrides)).setup()


@settings(max_examples=6)
@given(perm_seed=st.integers(0, 2**32 - 1))
def test_relabelling_robots_relabels_the_result(perm_seed):
    """Property: robots are anonymous, so permuting the initial rows permutes the trajectory."""
    setup = _short("paper-ring", "robots.count=30", "simulation.duration=1.0", "simulation.output_step=0.5")
    X0, _, _, _ = sim.initial_state(setup)
    perm = np.random.default_rng(perm_seed).permutation(30)
    a = sim.simulate(_replace_initial(setup, X0))
    b = sim.simulate(_replace_initial(setup, X0[perm]))
    assert a.status == b.status == "ok"
    np.testing.assert_allclose(b.X[-1], a.X[-1][perm], rtol=0, atol=1e-7)
    assert b.lyapunov[-1] == pytest.approx(a.lyapunov[-1], rel=1e-8)


def _replace_initial(setup, X):
    from dataclasses import replace

    return replace(setup, initial=np.asarray(X))


def test_reused_neighbour_list_matches_rebuilding_every_time(monkeypatch):
    """Reusing the list (proof in sim.neighbours) changes nothing beyond rounding."""
    setup = _short("paper-circle", "robots.count=40", "simulation.duration=0.5", "simulation.output_step=0.25")
    X0, _, _, _ = sim.initial_state(setup)
    setup = _replace_initial(setup, X0)
    reused = sim.simulate(setup)
    monkeypatch.setattr(sim.NeighbourList, "max_displacement", property(lambda self: 0.0))
    every = sim.simulate(setup)
    assert every.rebuilds >= every.rhs_evaluations and reused.rebuilds < reused.rhs_evaluations / 20
    np.testing.assert_allclose(reused.X[-1], every.X[-1], rtol=0, atol=1e-8)


# The paper's five scenarios (SPEC.md Section 8), 100 robots, 20 s.  Tolerances, measured
# and documented: "within a margin" is max_l f_l at the final time, converted to metres by
# dividing by |∇f| = 2 x radius.  Capacity: the circle holds ~90-110 robots at 0.3 m
# (hexagonal packing), the fine ring is 100 x 0.3 m around, the crescent holds ~85: they
# are at or over capacity, so a few robots sit a few millimetres outside, pushed out by
# their neighbours, and the spacing ends near, not at, r.
PAPER = {
    # name: (margin on f, min final spacing, max velocity error)
    "paper-circle": (0.02, 0.26, 0.1),  # 0.02 / 3.0 m: 7 mm outside at most
    "paper-ring": (0.02, 0.27, 0.1),  # 0.02 / 3.4: 6 mm
    "paper-fine-ring": (0.002, 0.27, 0.1),  # 0.002 / 9.56: 0.2 mm
    "paper-crescent": (0.06, 0.26, 0.1),  # 0.06 / 2.2: 3 cm into the inner disk at most
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(PAPER))
def test_paper_scenarios_reproduce(name):
    margin, spacing, vel = PAPER[name]
    res = sim.simulate(load_scenario(name).setup())
    m = res.metrics()
    assert m["status"] == "ok" and m["duration"] == 20.0 and m["robots"] == 100
    assert m["max_region_violation"] <= margin
    assert m["min_pair_distance"] >= spacing
    assert m["max_velocity_error"] <= vel
    assert m["lyapunov_max_increase"] <= 1e-6  # V never increases beyond integration error
    assert np.all(np.diff(res.lyapunov) <= 1e-6 * np.abs(res.lyapunov[:-1]))
    assert m["max_force_sum"] <= 1e-12  # Σ Δρ_i = 0 to rounding
    assert m["lyapunov_final"] < m["lyapunov_initial"]


@pytest.mark.slow
def test_paper_circle_outside_states_what_is_reached():
    """Fig. 5 start: a cluster of 100 robots outside the circle, with the paper's gains.

    What is reached, measured: every robot ends inside or within 1.3 cm (f ≤ 0.04), V
    never increases and Σ Δρ_i = 0; but the far robots' reference velocities reach
    10⁴ m/s in the first milliseconds, the estimates drift (β̂ from 0 to ~1800, M̂ to ~26),
    and 20 s are not enough to synchronise (velocity error ~1.6 m/s) or to separate
    pairs that were driven onto each other (minimum distance ~1e-6 m).  The paper's
    steady state is therefore *not* reproduced from this start with these gains.
    """
    res = sim.simulate(load_scenario("paper-circle-outside").setup())
    m = res.metrics()
    assert m["status"] == "ok"
    assert np.all(np.max(region_values(S.circle(1.5))(res.X[0] - np.array([0.0, 0.0])), axis=1) > 0), "starts outside"
    assert m["max_region_violation"] <= 0.05
    assert m["lyapunov_max_increase"] <= 1e-6
    assert m["max_force_sum"] <= 1e-12
    assert m["theta_hat_mean"]["beta"] > 100  # the drift, stated
    assert m["max_velocity_error"] > 0.5 and m["min_pair_distance"] < 0.01  # not reached, stated


def _run(*args: str, cwd: Path | None = None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarmshape", *args], capture_output=True, text=True, cwd=cwd, timeout=600, **kw)


def test_simulate_writes_every_file(tmp_path):
    out = tmp_path / "out"
    proc = _run("simulate", "paper-circle", "--robots", "30", "--duration", "1", "--out", str(out), "--animate")
    assert proc.returncode == 0, proc.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == ["animation.gif", "lyapunov.png", "result.json", "snapshots.png", "trajectory.npz"]
    m = json.loads((out / "result.json").read_text())
    keys = {
        "scenario", "robots", "duration", "status", "max_region_violation", "fraction_inside", "min_pair_distance",
        "min_pair_distance_over_time", "max_velocity_error", "lyapunov_initial", "lyapunov_final", "lyapunov_max_increase",
        "max_force_sum", "theta_hat_mean", "rhs_evaluations", "steps", "integration_wall_s", "total_wall_s",
    }  # fmt: skip
    assert keys <= set(m) and m["status"] == "ok" and m["robots"] == 30 and m["duration"] == 1.0
    with np.load(out / "trajectory.npz") as d:
        assert d["positions"].shape == (21, 30, 2) and d["estimates"].shape == (21, 30, 2)
        assert set(d.files) >= {"times", "positions", "velocities", "estimates", "lyapunov"}
    assert (out / "snapshots.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "animation.gif").read_bytes()[:3] == b"GIF"


def test_simulate_a_3d_user_scenario(tmp_path):
    out = tmp_path / "ball"
    proc = _run("simulate", str(ROOT / "examples" / "ball3d.toml"), "--duration", "1", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "result.json").read_text())
    assert m["status"] == "ok" and m["robots"] == 50
    with np.load(out / "trajectory.npz") as d:
        assert d["positions"].shape[2] == 3


def test_initial_csv_from_the_command_line(tmp_path):
    X = np.column_stack([np.linspace(-1, 1, 10), np.zeros(10)])
    csv = tmp_path / "start.csv"
    np.savetxt(csv, X, delimiter=",")
    out = tmp_path / "o"
    assert (
        main(["simulate", "paper-circle", "--robots", "10", "--duration", "0.1", "--initial", str(csv), "--out", str(out)]) == 0
    )
    with np.load(out / "trajectory.npz") as d:
        np.testing.assert_array_equal(d["positions"][0], X)


@pytest.mark.parametrize(
    ("overrides", "status", "reason"),
    [
        (["simulation.max_steps=50"], "failed", "step budget exhausted: 50 steps"),
        (["simulation.min_step=0.01"], "diverged", "below the floor 0.01 s"),
    ],
)
def test_runs_that_cannot_go_on_say_why(tmp_path, overrides, status, reason):
    out = tmp_path / "o"
    args = ["simulate", "paper-circle", "--robots", "20", "--duration", "2", "--out", str(out)]
    for o in overrides:
        args += ["--set", o]
    proc = _run(*args)
    assert proc.returncode == 3, proc.stderr
    m = json.loads((out / "result.json").read_text())
    assert m["status"] == status and reason in m["reason"] and m["t_end"] < 2.0
    # What was saved is finite and kept.
    with np.load(out / "trajectory.npz") as d:
        assert np.all(np.isfinite(d["positions"])) and d["times"][-1] <= m["t_end"]
    assert all(np.isfinite(v) for v in (m["lyapunov_final"], m["max_force_sum"]))


def test_non_finite_objective_is_diverged_not_nan(tmp_path):
    # f = ‖x‖² − 2 + log(x1 + 1.2) is not defined for x1 ≤ −1.2; robots start there.
    scen = tmp_path / "logx.toml"
    scen.write_text(
        'dimension = 2\n[[objective]]\nexpr = "x1**2 + x2**2 - 2 + log(x1 + 1.2)"\n[robots]\ncount = 4\ninitial = "start.csv"\n'
    )
    (tmp_path / "start.csv").write_text("0,0\n0.5,0\n-1.5,0.2\n-1.6,-0.3\n")
    out = tmp_path / "o"
    proc = _run("simulate", str(scen), "--duration", "1", "--out", str(out))
    assert proc.returncode == 3, proc.stderr
    m = json.loads((out / "result.json").read_text())
    assert m["status"] == "diverged" and "objective values of robot 2 not finite at t = 0" in m["reason"]
    text = (out / "result.json").read_text()
    assert "NaN" not in text and "Infinity" not in text


def test_output_dir_that_is_a_file_is_refused_before_running(tmp_path):
    f = tmp_path / "file"
    f.write_text("keep")
    proc = _run("simulate", "paper-circle", "--out", str(f))
    assert proc.returncode == 2 and "expected a directory" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert f.read_text() == "keep"


def test_sigint_keeps_partial_results(tmp_path):
    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmshape", "simulate", "paper-circle-outside", "--duration", "20", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(6)
    proc.send_signal(signal.SIGINT)
    _stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    m = json.loads((out / "result.json").read_text())
    assert m["status"] == "interrupted" and "SIGINT" in m["reason"]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    assert os.path.getsize(out / "trajectory.npz") > 0


def test_spatial_order_is_a_permutation_that_keeps_cells_together():
    from sim.neighbours import spatial_order

    rng = np.random.default_rng(3)
    X = rng.uniform(0, 10, size=(2000, 2))
    perm = spatial_order(X, 0.5)
    assert sorted(perm.tolist()) == list(range(2000))
    # Consecutive robots in the order are close: far closer on average than in a random order.
    step = np.linalg.norm(np.diff(X[perm], axis=0), axis=1)
    assert np.median(step) < 0.1 * np.median(np.linalg.norm(np.diff(X, axis=0), axis=1))
    assert len(spatial_order(np.zeros((0, 3)), 1.0)) == 0
