"""examples/mujoco: the exported controller (``swarmshape_step``) drives a swarm in MuJoCo.

Needs the PyPI package mujoco (the ``mujoco`` extra; .ci/run installs it): without it the
tests skip, under CI=true they fail.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import require_module
from swarmshape.sim import OutsideAtEndWarning
from swarmshape.symbolic.model import added_mass

from swarmshape import load_scenario

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "swarmshape_mujoco_example"


@pytest.fixture
def example():
    """examples/mujoco loaded from the clone (it is not installed) as a package: (harness, run)."""
    require_module("mujoco", package="mujoco")
    if PACKAGE not in sys.modules:
        folder = ROOT / "examples" / "mujoco"
        spec = importlib.util.spec_from_file_location(PACKAGE, folder / "__init__.py", submodule_search_locations=[str(folder)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[PACKAGE] = module
        spec.loader.exec_module(module)
    return importlib.import_module(f"{PACKAGE}.harness"), importlib.import_module(f"{PACKAGE}.run")


def _hexagonal_patch(rings: int, spacing: float) -> np.ndarray:
    """The hexagonal lattice points within ``rings`` steps of the origin: 1 + 3 rings (rings + 1) robots."""
    a, b = np.array([1.0, 0.0]), np.array([0.5, math.sqrt(3) / 2])
    pts = [i * a + j * b for i in range(-rings, rings + 1) for j in range(-rings, rings + 1) if abs(i + j) <= rings]
    return spacing * np.array(pts)


def test_the_plant_is_the_scenarios_model_at_its_true_parameters(example):
    """ball3d: m = 1, b = (0.5, 0.8, 1.1), g = m 9.81 e_3 -> MuJoCo's gravity (0, 0, -9.81), one motor per axis."""
    harness, _ = example
    import mujoco

    sc = load_scenario(str(ROOT / "examples" / "ball3d.toml")).with_overrides(set={"robots.max_force": 20})
    model = mujoco.MjModel.from_xml_string(harness.mjcf(sc, 4, 1e-4))
    assert (model.nbody, model.njnt, model.nu) == (5, 12, 12)
    np.testing.assert_array_equal(model.body_mass[1:], 1.0)
    np.testing.assert_array_equal(model.dof_damping, np.tile([0.5, 0.8, 1.1], 4))
    np.testing.assert_array_equal(model.opt.gravity, [0.0, 0.0, -9.81])
    np.testing.assert_array_equal(model.actuator_ctrlrange, np.tile([-20.0, 20.0], (12, 1)))
    np.testing.assert_array_equal(model.geom_size[:, 0], 0.3 / 4)
    assert model.opt.timestep == 1e-4


def test_a_model_no_point_mass_is_refused_naming_the_key(example):
    harness, _ = example
    sc = dataclasses.replace(load_scenario("paper-circle"), model=added_mass(2))
    with pytest.raises(harness.HarnessError, match=r"^robots\.model: expected M = m I.*got the model 'added-mass'$"):
        harness.plant(sc)


def test_the_neighbour_list_holds_every_robot_within_rN(example, rng):
    harness, _ = example
    X = rng.uniform(0, 2, size=(40, 2))
    start, index = harness.neighbour_csr(X, 0.6)
    D = np.linalg.norm(X[:, None] - X[None], axis=2)
    for i in range(40):
        expected = np.flatnonzero((D[i] <= 0.6) & (np.arange(40) != i))
        np.testing.assert_array_equal(np.sort(index[start[i] : start[i + 1]]), expected)


def test_two_exports_in_one_process_keep_their_own_controllers(example, tmp_path):
    """K = 18 (paper-ring's packing) and K = 12 (paper-circle with controller.neighbours = 12): 14
    neighbours within r_N are 'more than K' for the second only, each library loaded by its path."""
    harness, _ = example
    ring = harness.build_controller(load_scenario("paper-ring"), tmp_path / "ring")
    circle = harness.build_controller(load_scenario("paper-circle", ["controller.neighbours=12"]), tmp_path / "circle")
    assert (ring.slots, circle.slots) == (18, 12)
    X = np.vstack([[0.0, 0.0], 0.45 * np.column_stack([np.cos(np.arange(14) / 2.3), np.sin(np.arange(14) / 2.3)])])
    start, index = harness.neighbour_csr(X, 0.6)
    assert start[1] == 14
    for ctrl, code in ((ring, 0), (circle, 1)):
        V, H, U = np.zeros_like(X), np.tile([0.5, 0.0], (15, 1)), np.zeros_like(X)
        codes, sat = np.zeros(15, dtype=np.intc), np.zeros(15, dtype=np.intc)
        assert ctrl.sampler(X, V, H, np.full(15, 70.0), U, codes, sat)(0.0, 1e-3, start, index) == 0
        assert codes[0] == code and np.all(np.isfinite(U))


@pytest.mark.slow
def test_paper_ring_in_mujoco_matches_the_sampled_simulation_to_a_millimetre(example, tmp_path):
    """2 s at the header's rate (about 4 kHz: 3 physics steps per sample) on 50 robots: every
    robot within 1 mm of ``simulate`` in sampled mode at the same rate (measured: 0.10 mm)."""
    harness, _ = example
    sc = load_scenario("paper-ring").with_overrides(robots=50, duration=2.0)
    wall = time.perf_counter()
    res = harness.run(sc, tmp_path / "ctrl")
    wall = time.perf_counter() - wall
    assert res.status == "ok" and res.codes.keys() == {0} and res.u_finite
    assert res.samples == round(2.0 * res.rate) and res.times[-1] == pytest.approx(2.0, abs=1e-12)
    assert res.physics_step <= 1e-4
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutsideAtEndWarning)  # the paper's ring is full: a few robots end mm out
        ref = sc.with_overrides(set={"controller.rate": res.rate, "simulation.control": "sampled"}).simulate()
    assert ref.status == "ok" and ref.times[-1] == pytest.approx(2.0, abs=1e-12)
    moved = np.linalg.norm(res.X[-1] - res.X[0], axis=1)
    assert moved.min() > 1.0  # the swarm travels along x_o(t): the comparison is not of a standing start
    deviation = np.linalg.norm(res.X[-1] - ref.X[-1], axis=1)
    assert deviation.max() <= 1e-3, (deviation.max(), np.argmax(deviation))
    # the monitored V: at t = 0 each robot at rest, inside and r apart has 1/2 M_hat |xdot_o(0)|^2 = 1/2 0.5 (1 + 4)
    assert res.lyapunov[0] == pytest.approx(50 * 1.25, rel=1e-12) and res.lyapunov[-1] < 1e-2 * res.lyapunov[0]
    print(f"MuJoCo run {wall:.1f} s wall, {res.samples} samples; largest deviation {1e3 * deviation.max():.3f} mm")


@pytest.mark.slow
def test_ball3d_under_mujocos_gravity_matches_the_sampled_simulation(example, tmp_path):
    """examples/ball3d.toml: MuJoCo's own gravity along -x3, cancelled by the controller's model g;
    10 robots, 0.2 s at the header's rate, every robot within 1 mm of sampled ``simulate``."""
    harness, _ = example
    sc = load_scenario(str(ROOT / "examples" / "ball3d.toml")).with_overrides(robots=10, duration=0.2)
    res = harness.run(sc, tmp_path / "ctrl")
    assert res.status == "ok" and res.codes.keys() == {0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutsideAtEndWarning)
        ref = sc.with_overrides(set={"controller.rate": res.rate, "simulation.control": "sampled"}).simulate()
    assert ref.times[-1] == pytest.approx(res.times[-1], abs=1e-12)
    fell = 0.5 * 9.81 * res.times[-1] ** 2  # what gravity alone would do in that time: 0.2 m
    deviation = np.linalg.norm(res.X[-1] - ref.X[-1], axis=1)
    assert deviation.max() <= 1e-3 < fell, deviation.max()
    print(f"ball3d at {res.rate:g} Hz: largest deviation {1e3 * deviation.max():.3f} mm")


@pytest.mark.slow
def test_designed_outside_start_keeps_every_estimate_in_its_bounds_in_mujoco(example, tmp_path):
    """paper-circle-outside-designed, 0.5 s at the header's rate: θ̂ clamped by ``swarmshape_step``
    stays in M ∈ [0.2, 5], β ∈ [0, 2] at every sample, and the start drives it to the bounds."""
    harness, _ = example
    sc = load_scenario("paper-circle-outside-designed").with_overrides(robots=40, duration=0.5)
    res = harness.run(sc, tmp_path / "ctrl")
    assert res.status == "ok" and res.u_finite and min(res.codes) >= 0
    assert res.estimate_low.shape == (res.samples, 2) and not np.isnan(res.estimate_low).any()
    lo, hi = np.array([0.2, 0.0]), np.array([5.0, 2.0])
    assert np.all(res.estimate_low >= lo) and np.all(res.estimate_high <= hi)
    # the unclamped update leaves the box in one step (β̂ 6.7, M̂ -5.7e16): here it is held at an edge
    assert np.any(res.estimate_low == lo) or np.any(res.estimate_high == hi)


def test_eighteen_neighbours_with_twelve_slots_leave_no_robot_without_u(example, tmp_path):
    """A hexagonal patch 0.29 m apart (37 robots; the inner ones have 18 within r_N = 0.6 m) with
    K = 12 from the command line: every code ≥ 0, the K nearest said by code 1, u finite."""
    _, cli = example
    start = tmp_path / "patch.csv"
    patch = _hexagonal_patch(3, 0.29)
    start.write_text("x1,x2\n" + "".join(f"{float(x)!r},{float(y)!r}\n" for x, y in patch), encoding="utf-8")
    out = tmp_path / "run"
    argv = ["paper-circle", "--robots", str(len(patch)), "--initial", str(start), "--duration", "0.1", "--out", str(out)]
    assert cli.main([*argv, "--set", "controller.neighbours=12"]) == 0
    table = json.loads((out / "result.json").read_text(encoding="utf-8"))
    assert table["robots"] == 37 and table["most_neighbours"] >= 18
    codes = {int(k): v for k, v in table["codes"].items()}
    assert min(codes) >= 0 and codes.get(1, 0) > 0 and table["u_finite"]
    assert sum(codes.values()) == 37 * table["samples"]
    np.testing.assert_allclose(table["positions"][0], patch, rtol=0, atol=1e-15)


def test_the_command_line_refuses_a_bad_rate_in_one_line(example, tmp_path, capsys):
    _, cli = example
    assert cli.main(["paper-ring", "--rate", "-5", "--duration", "0.1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == "mujoco: error: --rate: expected a positive finite number, got -5.0\n"
