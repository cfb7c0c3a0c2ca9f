"""The simulator: neighbour lists, initial positions, invariances, failures, outputs."""

from __future__ import annotations

import importlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import swarmshape.symbolic as S
from designs import PAPER, check_paper_run
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import pdist, squareform
from swarmshape.sim import initial as INITIAL
from swarmshape.sim.initial import first_come, inside, outside, rsa
from swarmshape.sim.neighbours import both_orders, pairs_within
from swarmshape.sim.result import SAMPLE_SERIES
from swarmshape.symbolic.checks import region_values

from swarmshape import codegen, load_scenario, sim
from swarmshape.cli import main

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


def _one_at_a_time(count: int, pairs: np.ndarray) -> np.ndarray:
    """RSA's rule written out: candidate b is kept unless a kept candidate a < b conflicts with it."""
    below = [[] for _ in range(count)]
    for a, b in pairs:
        below[max(a, b)].append(min(a, b))
    kept = np.zeros(count, dtype=bool)
    for b in range(count):
        kept[b] = not any(kept[a] for a in below[b])
    return kept


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 60), st.lists(st.tuples(st.integers(0, 59), st.integers(0, 59)), max_size=200))
def test_first_come_keeps_what_one_at_a_time_rsa_keeps(count, raw):
    pairs = np.array([(a, b) for a, b in raw if a != b and max(a, b) < count], dtype=np.int64).reshape(-1, 2)
    assert np.array_equal(first_come(count, pairs), _one_at_a_time(count, pairs))


def _sampler(seed: int, n: int, widen: bool):
    """Uniform candidates in a box; with ``widen`` the box grows batch by batch (the grid must regrow)."""
    rng = np.random.default_rng(seed)
    calls = [0]

    def sample(k: int) -> np.ndarray:
        calls[0] += 1
        half = 1.0 + (0.5 * calls[0] if widen else 0.0)
        return rng.uniform(-half, half, size=(k, n))

    return sample


@pytest.mark.parametrize(("n", "count", "d", "widen"), [(2, 250, 0.1, False), (2, 150, 0.2, True), (3, 200, 0.25, False)])
def test_the_occupancy_grid_keeps_the_points_the_kd_tree_keeps(monkeypatch, n, count, d, widen):
    # Near jamming (a few hundred batches) the grid and the KD-tree must keep the same candidates,
    # bit for bit: the same rule (squared distance below d^2), the same draws.
    ref = rsa(_sampler(7, n, widen), count, d, n, attempts=200_000, index="kdtree")
    got = rsa(_sampler(7, n, widen), count, d, n, attempts=200_000, index="grid")
    assert ref is not None and np.array_equal(got, ref)
    assert np.min(pdist(ref)) >= d
    monkeypatch.setattr(INITIAL, "GRID_FROM", 1)  # "auto" takes the grid: the same points
    assert np.array_equal(rsa(_sampler(7, n, widen), count, d, n, attempts=200_000), ref)
    monkeypatch.setattr(INITIAL, "GRID_MAX_CELLS", 10)  # too large a grid: the KD-tree, the same points
    assert np.array_equal(rsa(_sampler(7, n, widen), count, d, n, attempts=200_000, index="grid"), ref)


def test_rsa_refuses_an_unknown_index():
    with pytest.raises(ValueError, match=r"index: expected 'auto', 'grid' or 'kdtree', got 'octree'"):
        rsa(_sampler(0, 2, False), 3, 0.1, 2, attempts=10, index="octree")


def _short(name: str, *overrides: str):
    return load_scenario(name, list(overrides)).setup()


@settings(max_examples=6)
@given(perm_seed=st.integers(0, 2**32 - 1))
def test_relabelling_robots_relabels_the_result(perm_seed):
    """Property: robots are anonymous, so permuting the initial rows permutes the trajectory."""
    setup = _short("paper-ring", "robots.count=30", "simulation.duration=1.0", "simulation.output_step=0.5")
    X0, _, _, _ = sim.initial_state(setup)
    perm = np.random.default_rng(perm_seed).permutation(30)
    a = sim.simulate(replace(setup, initial=X0))
    b = sim.simulate(replace(setup, initial=X0[perm]))
    assert a.status == b.status == "ok"
    np.testing.assert_allclose(b.X[-1], a.X[-1][perm], rtol=0, atol=1e-7)
    assert b.lyapunov[-1] == pytest.approx(a.lyapunov[-1], rel=1e-8)


def test_reused_neighbour_list_matches_rebuilding_every_time(monkeypatch):
    """Reusing the list (proof in sim.neighbours) changes nothing beyond rounding."""
    setup = _short("paper-circle", "robots.count=40", "simulation.duration=0.5", "simulation.output_step=0.25")
    X0, _, _, _ = sim.initial_state(setup)
    setup = replace(setup, initial=X0)
    reused = sim.simulate(setup)
    monkeypatch.setattr(sim.NeighbourList, "max_displacement", property(lambda self: 0.0))
    every = sim.simulate(setup)
    # Every evaluation at new positions rebuilds; the robots start at rest, so the first
    # evaluations (at t = 0, HINIT's and the first step's second stage, x + h a21 v = x)
    # are at the positions the list was built at and need none.
    assert every.rebuilds >= every.rhs_evaluations - 3 and reused.rebuilds < reused.rhs_evaluations / 20
    np.testing.assert_allclose(reused.X[-1], every.X[-1], rtol=0, atol=1e-8)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(PAPER))
def test_paper_scenarios_reproduce(name):
    check_paper_run(name, sim.simulate(load_scenario(name).setup()))


@pytest.mark.slow
def test_paper_circle_outside_states_what_is_reached():
    """Fig. 5 start: a cluster of 100 robots outside the circle, with the paper's gains.

    What is reached, measured: every robot ends inside or within 1.3 cm (f ≤ 0.04), V
    never increases and Σ Δρ_i = 0; but the far robots' reference velocities reach
    10⁴ m/s in the first milliseconds, robots are driven through each other, and the
    estimates drift (β̂ from 0 to ~1800, M̂ to ~26).  Robots driven onto each other stay
    paired: 60-65 pairs end closer than 1 mm (the count moves with the rounding of the pair
    sums), already paired at t = 15 s, each in a
    ring of neighbours at 0.26–0.29 m, where the pair force makes the pair attracting
    (r √(2/3) < d < r, derived in the two tests below).  And the swarm is dragged, not
    driven: with β̂ ≫ K_s, M ṡ = −(K_s + β)s − k_p Δ + (M̂ − M)ẍ_r + (β̂ − β)ẋ_r (22)
    keeps ẋ_r ≈ (K_s + β)s/(β̂ − β) ≈ 0.02 s, so Δ ≈ ẋ_o: the robots follow the region
    through the potentials' pull with s ≈ ẋ, and β̂ decays only through
    θ̂̇ = −L Yᵀ s (21) with Y's ẋ_r column ≈ 0, at ~0.01 per second from 1800 (the
    Lyapunov argument's convergence is asymptotic; here its time scale is ~10⁵ s).
    Velocities are not synchronised (~1.6 m/s at 20 s, 2.5 m/s at 80 s).  The paper's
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
    assert m["max_velocity_error"] > 0.5  # not synchronised, stated
    D = squareform(pdist(res.X[-1]))
    np.fill_diagonal(D, np.inf)
    paired = np.argwhere(np.triu(D < 1e-3))
    assert len(paired) >= 30
    earlier = res.X[np.searchsorted(res.times, 15.0)]
    assert np.all(np.linalg.norm(earlier[paired[:, 0]] - earlier[paired[:, 1]], axis=1) < 1e-2)
    # Each pair's six nearest other robots, from the pair's midpoint: mostly in the window.
    r = 0.3
    ring = []
    for i, j in paired:
        dist = np.linalg.norm(res.X[-1] - (res.X[-1, i] + res.X[-1, j]) / 2, axis=1)
        others = np.sort(dist[(dist > 1e-3)])[:6]
        ring.append(np.mean((others > r * math.sqrt(2 / 3)) & (others < r)))
    assert np.median(ring) >= 5 / 6
    # What the status does not say, the warnings do: the pairs, the drift and the cost of the
    # start (about 3/4 of the evaluations before t = 1 s), not capacity.
    kinds = {w.kind for w in res.warnings}
    assert {"near_collision", "estimate_drift", "explosive_start"} <= kinds and "over_capacity" not in kinds
    ev = res.sample_evaluations  # cumulative, at the samples
    k = int(np.searchsorted(res.times, 1.0))
    assert ev[0] <= ev[k] and (ev[k] - ev[0]) > 2 / 3 * (ev[-1] - ev[0]) and ev[-1] == res.rhs_evaluations
    # The drag state at the end: |ẋ_r| small beside |ẋ_o|, Δ carrying the motion.
    design = codegen.build(res.controller, res.gains)
    pi, pj = both_orders(pairs_within(res.X[-1], res.gains.rN))
    out = codegen.make_backend(design, "compiled").all_terms(
        float(res.times[-1]), res.X[-1], res.V[-1], res.H[-1], pi, pj,
        codegen.Swarm(np.full(100, 70.0), np.tile(res.controller.model.true_values, (100, 1))),
    )  # fmt: skip
    xo_dot = np.linalg.norm(res.controller.path.at(float(res.times[-1]))[1])
    assert np.median(np.linalg.norm(res.V[-1] - out["s"], axis=1)) < 0.05 * xo_dot  # ẋ_r = ẋ − s
    assert np.median(np.linalg.norm(out["Delta"], axis=1)) > 0.5 * xo_dot


def _caged_pair(d: float, e: np.ndarray) -> np.ndarray:
    """Six robots on a hexagon of radius d around a pair at ±e/2 (the pair is last)."""
    ang = np.arange(6) * np.pi / 3
    return np.vstack([d * np.stack([np.cos(ang), np.sin(ang)], axis=1), e / 2, -e / 2])


@pytest.mark.parametrize("d", [0.2, 0.24, 0.25, 0.28, 0.299, 0.31])
def test_pair_force_around_a_coincident_pair_equals_hand_derivation(d):
    # Why pairs driven onto each other stay there (paper-circle-outside).  With
    # g = r² − ‖Δx‖² (8), the force (12) on i from a neighbour at c with g > 0 has
    # Jacobian k(∇g∇gᵀ + g∇²g) = k(4 d² uuᵀ − 2(r² − d²) I) at distance d, direction u.
    # For a pair i, j at ±e/2 inside a hexagon of radius d < r (Σ uuᵀ = 3 I), to first
    # order in e:  Δρ_i − Δρ_j = k(−4r² + 12 d² − 12(r² − d²)) e = k(24 d² − 16 r²) e,
    # and without contact (d ≥ r) only the pair's own −4 k r² e.  So ẋ_ri − ẋ_rj =
    # −γ(Δρ_i − Δρ_j) contracts e whenever r √(2/3) < d < r: a near-coincident pair
    # in a ring of neighbours pressed a little closer than r is an attracting state.
    setup = load_scenario("paper-circle").setup()
    r, k = setup.gains.r, setup.gains.kij
    backend = codegen.make_backend(codegen.build(setup.controller, setup.gains), "compiled")
    e = 1e-6 * np.array([0.6, 0.8])
    X = _caged_pair(d, e)
    pi, pj = (a.ravel() for a in np.nonzero(~np.eye(8, dtype=bool)))
    rho, _ = backend.interactions(X, np.zeros_like(X), pi, pj)
    hand = k * (24 * d**2 - 16 * r**2) if d < r else -4 * k * r**2
    assert (rho[6] - rho[7]) @ e / (e @ e) == pytest.approx(hand, rel=1e-6)


def test_coincident_pair_in_a_ring_of_neighbours_is_attracting():
    # The closed loop, paper gains, a circle of radius R = 0.25 m: a hexagon of robots
    # balances the region's pull against the push of its neighbours where
    # α·2(d² − R²)·d = γ·6(r² − d²)·d (two hexagon neighbours at 60°, two centre robots,
    # each 2k(r² − d²)d; k = k_p = 1), i.e. d² = (γ·6r² + 2αR²)/(2α + 6γ) = 0.0863,
    # d = 0.2938 m, inside (r √(2/3), r) = (0.245, 0.3): the pair at the centre closes.
    # Alone, the same pair separates to r.
    R, r, gamma, alpha = 0.25, 0.3, 150.0, 70.0
    d = math.sqrt((gamma * 6 * r**2 + 2 * alpha * R**2) / (2 * alpha + 6 * gamma))
    sets = [f"region.radius={R}", "robots.initial_velocity=path", "robots.estimate=[1.0, 0.5]", "simulation.duration=3"]
    e = 1e-3 * np.array([0.6, 0.8])
    for X, closes in ((_caged_pair(d, e), True), (np.array([e / 2, -e / 2]), False)):
        setup = load_scenario("paper-circle", [*sets, f"robots.count={len(X)}"]).setup()
        res = sim.simulate(replace(setup, initial=X))
        assert res.status == "ok"
        gap = np.linalg.norm(res.X[-1, -2] - res.X[-1, -1])
        if closes:
            assert gap < 1e-5  # from 1e-3 m
            ring = np.linalg.norm(res.X[-1, :6] - res.X[-1, 6:].mean(axis=0), axis=1)
            np.testing.assert_allclose(ring, d, rtol=1e-5)  # the hand equilibrium
        else:
            assert gap >= r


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
        assert set(d.files) >= {"times", "positions", "velocities", "estimates", "lyapunov", "rhs_evaluations"}
        ev = d["rhs_evaluations"]  # the cost so far at each sample: from 0, never falling, to the run's count
        assert ev.shape == (21,) and ev[0] == 0 and np.all(np.diff(ev) >= 0) and ev[-1] == m["rhs_evaluations"]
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
        (["simulation.max_steps=50"], "failed", "step budget exhausted: 50 step attempts ("),
        (["simulation.min_step=0.01"], "diverged", "below the floor 0.01 s"),
        (["simulation.method=multirate", "simulation.max_steps=50"], "failed", "step budget exhausted: 50 "),
        (["simulation.method=multirate", "simulation.min_step=0.01"], "diverged", "below the floor 0.01 s"),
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


@pytest.mark.parametrize("method", ["dopri5", "rkc", "multirate"])
def test_non_finite_objective_is_diverged_not_nan(tmp_path, method):
    # f = ‖x‖² − 2 + log(x1 + 1.2) is not defined for x1 ≤ −1.2; robots start there.
    scen = tmp_path / "logx.toml"
    scen.write_text(
        'dimension = 2\n[[objective]]\nexpr = "x1**2 + x2**2 - 2 + log(x1 + 1.2)"\n[robots]\ncount = 4\ninitial = "start.csv"\n'
    )
    (tmp_path / "start.csv").write_text("0,0\n0.5,0\n-1.5,0.2\n-1.6,-0.3\n")
    out = tmp_path / "o"
    proc = _run("simulate", str(scen), "--duration", "1", "--out", str(out), "--set", f"simulation.method={method}")
    assert proc.returncode == 3, proc.stderr
    m = json.loads((out / "result.json").read_text())
    assert m["status"] == "diverged" and "objective values of robot 3 not finite at t = 0" in m["reason"]  # line 3
    text = (out / "result.json").read_text()
    assert "NaN" not in text and "Infinity" not in text


def test_output_dir_that_is_a_file_is_refused_before_running(tmp_path):
    f = tmp_path / "file"
    f.write_text("keep")
    proc = _run("simulate", "paper-circle", "--out", str(f))
    assert proc.returncode == 2 and "expected a directory" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert f.read_text() == "keep"


def test_sigint_keeps_partial_results(tmp_path):
    # The design's library built first (the child shares the cache): on a loaded machine a
    # cold build took the child past the SIGINT below, which then interrupted the build and
    # left nothing to keep.
    assert main(["simulate", "paper-circle-outside", "--duration", "1e-4", "--out", str(tmp_path / "warm")]) == 0
    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmshape", "simulate", "paper-circle-outside", "--duration", "20", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while not out.is_dir() and time.monotonic() < deadline:  # made before the design is derived
        time.sleep(0.1)
    time.sleep(4)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    m = json.loads((out / "result.json").read_text())
    assert m["status"] == "interrupted" and m["reason"].startswith("interrupted (SIGINT) at t = ")
    # the summary says it once (it read "interrupted (interrupted (SIGINT) at t = ...)")
    assert stdout.startswith(f"paper-circle-outside: {m['reason']}; 100 robots, at the last saved sample"), stdout
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    assert os.path.getsize(out / "trajectory.npz") > 0


def test_sigint_while_the_outputs_are_written_leaves_one_run_whole(tmp_path, monkeypatch, capsys):
    # Ctrl-C during the figures leaves no new run's trajectory.npz beside the previous run's
    # result.json (status ok, the other seed): SIGINT is held back until the last file is
    # written, and the exit status is still 130.
    from swarmshape.sim import output

    out = tmp_path / "o"
    argv = ["simulate", "paper-circle", "--robots", "5", "--duration", "0.2", "--out", str(out)]
    assert main([*argv, "--seed", "2"]) == 0
    figure = output.snapshots_figure

    def interrupted(result):
        os.kill(os.getpid(), signal.SIGINT)  # arrives here, in the middle of the files
        return figure(result)

    monkeypatch.setattr(output, "snapshots_figure", interrupted)
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN where the suite was started in the background
    assert main([*argv, "--seed", "7"]) == 130
    said = capsys.readouterr()
    assert "outputs (ok) were all written to" in said.err
    assert said.out.startswith("paper-circle: ok (completed); 5 robots")  # the run's summary is still said
    m = json.loads((out / "result.json").read_text())
    with np.load(out / "trajectory.npz") as d:
        assert m["lyapunov_final"] == float(d["lyapunov"][-1])  # the same run's files
    assert m["scenario_table"]["robots"]["seed"] == 7
    assert signal.getsignal(signal.SIGINT) is before  # put back


def test_sigint_after_the_last_step_keeps_the_finished_run(tmp_path, monkeypatch, capsys):
    # A SIGINT in the ~0.2 s between the integration's end and the writing (the metrics, the
    # certificate) does not discard the finished run: it is held from the integration's start to simulate's return: the run is kept with
    # its status (ok), written, and the exit status is still 130.
    simulate_module = importlib.import_module("swarmshape.sim.simulate")  # sim.simulate is the function
    certify = simulate_module.certify_or_say_why

    def interrupted(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # arrives after the last step
        return certify(*args, **kwargs)

    monkeypatch.setattr(simulate_module, "certify_or_say_why", interrupted)
    before = signal.getsignal(signal.SIGINT)
    setup = load_scenario("paper-circle", ["robots.count=4", "simulation.duration=0.1"]).setup()
    res = sim.simulate(setup)
    assert res.status == "ok" and res.interrupted_at_end and res.times[-1] == 0.1
    assert signal.getsignal(signal.SIGINT) is before
    out = tmp_path / "o"
    argv = ["simulate", "paper-circle", "--robots", "4", "--duration", "0.1", "--out", str(out)]
    assert main(argv) == 130
    said = capsys.readouterr()
    assert "outputs (ok) were all written to" in said.err and said.out.startswith("paper-circle: ok (completed); 4 robots")
    assert json.loads((out / "result.json").read_text())["status"] == "ok"

    # a second SIGINT after the last step goes through
    def twice(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        return certify(*args, **kwargs)

    monkeypatch.setattr(simulate_module, "certify_or_say_why", twice)
    with pytest.raises(KeyboardInterrupt):
        sim.simulate(setup)
    assert signal.getsignal(signal.SIGINT) is before
    # without a SIGINT the run says none came
    monkeypatch.setattr(simulate_module, "certify_or_say_why", certify)
    assert not sim.simulate(setup).interrupted_at_end


def test_a_start_where_an_objective_is_undefined_has_no_lyapunov_value_and_no_certificate(tmp_path):
    # Two of six robots placed at x1 = -2.5, where log(x1 + 2) has no value.  The run stops
    # at t = 0, with no V(0): not 45 = 6 x 7.5 (max(0, NaN) is 0 in C's fmax, so those robots'
    # region terms would be 0), and no certificate, which would say "distance outside
    # <= 1.3 m, observed 0" for robots 1.5 m outside.
    (tmp_path / "logtip.toml").write_text(
        'name = "logtip"\ndimension = 2\n[[objective]]\nexpr = "x2**2 - log(x1 + 2)"\n[[objective]]\n'
        'expr = "x1 - 1"\n[robots]\ncount = 6\nmodel = "mass-damper"\nmass = 1.0\ndamping = 0.5\n'
        "estimate = [0.5, 0.0]\n[simulation]\nduration = 0.5\n"
    )
    (tmp_path / "left.csv").write_text("x1,x2\n-2.5,0\n-2.5,0.5\n0,0\n0.3,0.2\n-0.3,-0.2\n0.5,-0.4\n")
    out = tmp_path / "o"
    argv = ["simulate", str(tmp_path / "logtip.toml"), "--initial", str(tmp_path / "left.csv"), "--out", str(out)]
    assert main(argv) == 3
    m = json.loads((out / "result.json").read_text())
    assert m["status"] == "diverged" and m["reason"].startswith(
        "objective values of robot 1 not finite at t = 0"
    )  # left.csv line 1
    assert m["lyapunov_initial"] is None and m["fraction_inside"] == pytest.approx(4 / 6)
    assert m["certified"]["applies"] is False
    assert m["certified"]["reason"] == "V(0) is not finite: an f_l is not defined where a robot starts"


def test_spatial_order_is_a_permutation_that_keeps_cells_together():
    from swarmshape.sim.neighbours import spatial_order

    rng = np.random.default_rng(3)
    X = rng.uniform(0, 10, size=(2000, 2))
    perm = spatial_order(X, 0.5)
    assert sorted(perm.tolist()) == list(range(2000))
    # Consecutive robots in the order are close: far closer on average than in a random order.
    step = np.linalg.norm(np.diff(X[perm], axis=0), axis=1)
    assert np.median(step) < 0.1 * np.median(np.linalg.norm(np.diff(X, axis=0), axis=1))
    assert len(spatial_order(np.zeros((0, 3)), 1.0)) == 0


def _result(S: int = 3, N: int = 4, n: int = 2, p: int = 2, **changes) -> sim.Result:
    fields = dict(
        name="t", status="ok", reason="completed", t_end=1.0, times=np.linspace(0, 1, S),
        X=np.zeros((S, N, n)), V=np.zeros((S, N, n)), H=np.zeros((S, N, p)),
        **{name: np.zeros(S) for name in SAMPLE_SERIES},
        placement_spacing=0.3, rhs_evaluations=1, steps=1, rebuilds=1, integration_wall_s=0.0,
    )  # fmt: skip
    return sim.Result(**{**fields, **changes})


def test_result_is_keyword_only_checks_its_shapes_and_takes_its_status_as_a_status():
    assert _result().status is sim.Status.OK
    with pytest.raises(TypeError):
        sim.Result("t", "ok", "completed")  # positional construction is gone
    for field, value, match in [
        ("times", np.zeros((3, 1)), r"times: expected shape \(S,\), got \(3, 1\)"),
        ("X", np.zeros((2, 4, 2)), r"X: expected shape \(S, N, n\) with S = 3, got \(2, 4, 2\)"),
        ("V", np.zeros((3, 4, 3)), r"V: expected shape \(S, N, n\) = \(3, 4, 2\), got \(3, 4, 3\)"),
        ("H", np.zeros((3, 5, 2)), r"H: expected shape \(S, N, p\) with S, N = 3, 4, got \(3, 5, 2\)"),
        ("min_distance", np.zeros(2), r"min_distance: expected shape \(S,\) = \(3,\), got \(2,\)"),
        ("vdot_integral", np.zeros(4), r"vdot_integral: expected shape \(S,\) = \(3,\), got \(4,\)"),
        ("status", "fine", r"status: expected one of ok, diverged, failed, interrupted, got 'fine'"),
    ]:
        with pytest.raises(sim.FieldError, match=match):
            _result(**{field: value})
    assert issubclass(sim.FieldError, ValueError)


def test_setup_is_keyword_only_and_refuses_an_alpha_of_the_wrong_length():
    base = load_scenario("paper-circle", ["robots.count=5"]).setup()
    assert replace(base, alpha=70.0).alpha == 70.0 and len(replace(base, alpha=np.full(1, 70.0)).alpha) == 1
    with pytest.raises(sim.FieldError, match=r"alpha: expected a scalar or count = 5 values \(one per robot\), got 3 values"):
        replace(base, alpha=np.full(3, 70.0))
    with pytest.raises(ValueError, match=r"alpha: .* got shape \(5, 1\)"):
        replace(base, alpha=np.full((5, 1), 70.0))
    with pytest.raises(TypeError):
        sim.Setup(base.name, base.controller)
    with pytest.raises(TypeError):
        sim.Settings(20.0)
