"""The exported NAME_step, NAME_sliding and NAME_lyapunov_share against the Python side, the
header's design and limits, and the shared library (make, CMake, ctypes)."""

from __future__ import annotations

import ctypes
import subprocess
from pathlib import Path

import numpy as np
import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
from conftest import require_program
from swarmshape.codegen.export import CFLAGS, export_sources

from swarmshape import load_scenario
from swarmshape.cli import main

HERE = Path(__file__).parent
_P = ctypes.c_void_p
_D = ctypes.c_double


def _build(tmp_path: Path, design: cg.Design, K: int, *defines: str, name: str = "t", **options) -> ctypes.CDLL:
    """The export of ``design`` with K slots built as a shared library (``-D`` ``defines``), loaded."""
    out = tmp_path / f"export-{name}"
    out.mkdir()
    for fname, text in export_sources(design, K, "test", **options).items():
        (out / fname).write_text(text)
    lib = out / "libswarmshape_controller.so"
    cmd = ["gcc", *CFLAGS.split(), *(f"-D{d}" for d in defines), "-fPIC", "-shared", "-o", str(lib)]
    proc = subprocess.run([*cmd, str(out / "swarmshape_controller.c"), "-lm"], capture_output=True, text=True, check=False)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    so = ctypes.CDLL(str(lib))
    so.swarmshape_step.argtypes = [_D, _D, _P, _P, _P, _D, ctypes.c_int, _P, _P, _P, _P]
    so.swarmshape_sliding.argtypes = [_D, _P, _P, _D, ctypes.c_int, _P, _P, _P]
    so.swarmshape_lyapunov_share.argtypes = [_D, _P, _P, _P, _D, ctypes.c_int, _P, _P, _P]
    so.swarmshape_control.argtypes = [_D, _P, _P, _P, _D, ctypes.c_int, _P, _P, _P, _P]
    return so


def _ptr(a: np.ndarray | None) -> int | None:
    return None if a is None else a.ctypes.data


def _step(so, t, dt, x, v, th, alpha, nx, nv, count=None):
    """(code, u, theta_hat after, saturated) of one NAME_step call; theta_hat is copied."""
    th = np.array(th, dtype=float)
    u = np.full(len(x), 7.25)
    sat = ctypes.c_int(-5)
    nx = np.ascontiguousarray(nx, dtype=float) if nx is not None else None
    nv = np.ascontiguousarray(nv, dtype=float) if nv is not None else None
    count = len(nx) if count is None else count
    x, v = np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(v, dtype=float)
    code = so.swarmshape_step(t, dt, _ptr(x), _ptr(v), _ptr(th), alpha, count, _ptr(nx), _ptr(nv), _ptr(u), ctypes.addressof(sat))
    return code, u, th, sat.value


def _python(design: cg.Design, backend, t, x, v, th, alpha, nx, nv) -> dict[str, np.ndarray]:
    """Robot 0's u, θ̂̇, s, V (θ := θ̂) and ½ γ k_p Σ Q from the backend, its neighbours all passed."""
    X, V = np.vstack([x, nx]), np.vstack([v, nv])
    N = len(X)
    H = np.tile(th, (N, 1))
    pi, pj = np.zeros(N - 1, dtype=np.int64), np.arange(1, N, dtype=np.int64)
    swarm = cg.Swarm(np.full(N, alpha), H.copy())  # the true θ set to θ̂: what a robot can know
    out = backend.all_terms(t, X, V, H, pi, pj, swarm)
    g = design.gains
    return {
        "u": out["u"][0], "thd": out["thetahat_dot"][0], "s": out["s"][0],
        "V": out["V"][0] + 0.5 * g.gamma * g.kp * np.sum(out["pair_Q"]),
    }  # fmt: skip


def _design(name: str) -> cg.Design:
    sc = load_scenario(name)
    return cg.build(sc.controller, sc.gains)


def _random_case(rng, design, count, spread=1.0):
    t = float(rng.uniform(0, 5))
    xo = design.controller.path.at(t)[0]
    x = xo + rng.normal(scale=spread, size=design.n)
    nx = x + rng.normal(scale=0.2, size=(count, design.n))
    return t, x, rng.normal(size=design.n), nx, rng.normal(size=(count, design.n))


@pytest.fixture(scope="module")
def circle() -> cg.Design:
    return _design("paper-circle")


def test_step_is_the_backends_control_saturated_by_norm_and_the_euler_update(tmp_path, rng, circle):
    """paper-circle with max_force = 40 N (norm): u = u_backend, scaled to 40 N along itself when
    |u| > 40, θ̂ ← θ̂ + dt θ̂̇ (no bounds), code 0 for count ≤ K."""
    so = _build(tmp_path, circle, 12, max_force=(40.0,))
    backend = cg.make_backend(circle)
    seen = set()
    for _ in range(40):
        count = int(rng.integers(0, 6))
        t, x, v, nx, nv = _random_case(rng, circle, count, spread=float(rng.choice([0.3, 3.0])))
        th, dt = rng.uniform(0.2, 2, size=circle.p), float(rng.uniform(1e-4, 1e-2))
        want = _python(circle, backend, t, x, v, th, 70.0, nx, nv)
        code, u, th_next, sat = _step(so, t, dt, x, v, th, 70.0, nx, nv)
        assert code == 0
        norm = np.linalg.norm(want["u"])
        expect = want["u"] * (40.0 / norm if norm > 40 else 1.0)
        np.testing.assert_allclose(u, expect, rtol=1e-12, atol=1e-10)
        assert sat == int(norm > 40)
        np.testing.assert_allclose(th_next, th + dt * want["thd"], rtol=1e-13, atol=1e-13)
        seen.add(sat)
    assert seen == {0, 1}  # both sides of the limit were exercised


def test_step_clips_each_axis_to_its_limit(tmp_path, rng, circle):
    so = _build(tmp_path, circle, 12, max_force=(100.0, 20.0))
    backend = cg.make_backend(circle)
    limit, seen = np.array([100.0, 20.0]), set()
    for _ in range(30):
        t, x, v, nx, nv = _random_case(rng, circle, int(rng.integers(0, 3)), spread=float(rng.choice([0.2, 2.0])))
        v = v * 0.1
        th = rng.uniform(0.2, 2, size=circle.p)
        want = _python(circle, backend, t, x, v, th, 70.0, nx, nv)["u"]
        code, u, _, sat = _step(so, t, 1e-3, x, v, th, 70.0, nx, nv)
        assert code == 0
        np.testing.assert_allclose(u, np.clip(want, -limit, limit), rtol=1e-12, atol=1e-10)
        assert sat == int(np.any(np.abs(want) > limit))
        seen.add((bool(abs(want[0]) > 100), bool(abs(want[1]) > 20)))
    assert (False, True) in seen and (False, False) in seen  # one axis clipped alone, and none


def test_step_clamps_the_bounded_parameters_to_their_box(tmp_path, rng):
    """paper-circle-outside-designed bounds its parameters: θ̂ ← clamp(θ̂ + dt θ̂̇, lo, hi) for the
    bounded ones, the projected law (21) from the backend; a large dt leaves the box without the clamp."""
    sc = load_scenario("paper-circle-outside-designed")
    design = cg.build(sc.controller, sc.gains)
    names = [str(p) for p in design.controller.model.parameters]
    box = design.controller.bounds
    assert box, "the scenario has bounds"
    lo = np.array([box.get(k, (-np.inf, np.inf))[0] for k in names])
    hi = np.array([box.get(k, (-np.inf, np.inf))[1] for k in names])
    so = _build(tmp_path, design, 12, estimate=sc.estimate)
    backend = cg.make_backend(design)
    clamped = 0
    for _ in range(30):
        t, x, v, nx, nv = _random_case(rng, design, 2, spread=2.0)
        th = np.where(np.isfinite(lo), lo + rng.uniform(0, 1, size=design.p) * (np.where(np.isfinite(hi), hi, lo + 2) - lo), 1.0)
        dt = 0.05
        want = _python(design, backend, t, x, v, th, float(design.gains.alpha[0]), nx, nv)
        code, _, th_next, _ = _step(so, t, dt, x, v, th, float(design.gains.alpha[0]), nx, nv)
        assert code == 0
        free = th + dt * want["thd"]
        np.testing.assert_allclose(th_next, np.clip(free, lo, hi), rtol=1e-12, atol=1e-12)
        clamped += int(np.any((free < lo) | (free > hi)))
    assert clamped >= 3


def test_more_neighbours_than_slots_uses_the_k_nearest_ties_by_index(tmp_path, circle):
    """K = 3 and six neighbours of robot x at distances 0.125, 0.28125, 0.1875, 0.1875, 0.5, 0.15625
    (exact in binary, along ±x1 and ±x2; all but the 0.5 within r = 0.3): the nearest are #0, #5
    and #2 (before #3 at the same distance).  The code is 1 and u, θ̂ are those of #0, #2, #5 passed."""
    so = _build(tmp_path, circle, 3)
    x, v = np.array([1.0, 0.5]), np.array([0.2, -0.1])
    offsets = [(0.125, 0), (0, 0.28125), (-0.1875, 0), (0, -0.1875), (0, 0.5), (0, 0.15625)]
    nx = x + np.array(offsets, dtype=float)
    nv = np.array([[0.1 * k, -0.05 * k] for k in range(6)])
    th = np.array([0.8, 0.3])
    code, u, th_all, _ = _step(so, 0.7, 1e-3, x, v, th, 70.0, nx, nv)
    assert code == 1
    code3, u3, th3, _ = _step(so, 0.7, 1e-3, x, v, th, 70.0, nx[[0, 2, 5]], nv[[0, 2, 5]])
    assert code3 == 0
    np.testing.assert_array_equal(u, u3)
    np.testing.assert_array_equal(th_all, th3)
    other = _step(so, 0.7, 1e-3, x, v, th, 70.0, nx[[0, 3, 5]], nv[[0, 3, 5]])[1]
    assert not np.allclose(u, other)  # #3 instead of #2 gives another u: the tie is decided
    for fn, out in (("sliding", np.zeros(2)), ("lyapunov_share", np.zeros(1))):
        args = (_ptr(th),) if fn == "lyapunov_share" else ()
        got = getattr(so, f"swarmshape_{fn}")(0.7, _ptr(x), _ptr(v), *args, 70.0, 6, _ptr(nx), _ptr(nv), _ptr(out))
        want = out.copy()
        sub_x, sub_v = np.ascontiguousarray(nx[[0, 2, 5]]), np.ascontiguousarray(nv[[0, 2, 5]])
        assert getattr(so, f"swarmshape_{fn}")(0.7, _ptr(x), _ptr(v), *args, 70.0, 3, _ptr(sub_x), _ptr(sub_v), _ptr(want)) == 0
        assert got == 1
        np.testing.assert_array_equal(out, want)


def test_invalid_input_returns_minus_one_and_writes_nothing(tmp_path, circle):
    so = _build(tmp_path, circle, 4)
    x, v, th = np.array([1.0, 0.5]), np.array([0.2, -0.1]), np.array([0.8, 0.3])
    nx, nv = np.array([[1.1, 0.5]]), np.array([[0.0, 0.0]])
    for dt, count in ((0.0, 1), (-1e-3, 1), (float("nan"), 1), (float("inf"), 1), (1e-3, -1)):
        code, u, th_after, sat = _step(so, 0.1, dt, x, v, th, 70.0, nx, nv, count=count)
        assert (code, sat) == (-1, -5) and np.all(u == 7.25) and np.array_equal(th_after, th), (dt, count)
    assert _step(so, 0.1, 1e-3, x, v, th, 70.0, None, None, count=1)[0] == -1
    assert _step(so, 0.1, 1e-3, x, v, th, 70.0, None, None, count=0)[0] == 0  # no neighbours, no arrays
    u, sat = np.zeros(2), ctypes.c_int(0)
    null_cases = [
        (None, _ptr(v), _ptr(th), _ptr(u), ctypes.addressof(sat)),
        (_ptr(x), _ptr(v), None, _ptr(u), ctypes.addressof(sat)),
        (_ptr(x), _ptr(v), _ptr(th), None, ctypes.addressof(sat)),
        (_ptr(x), _ptr(v), _ptr(th), _ptr(u), None),
    ]
    for px, pv, pth, pu, psat in null_cases:
        assert so.swarmshape_step(0.1, 1e-3, px, pv, pth, 70.0, 1, _ptr(nx), _ptr(nv), pu, psat) == -1
    assert so.swarmshape_sliding(0.1, _ptr(x), _ptr(v), 70.0, -1, None, None, _ptr(u)) == -1
    assert so.swarmshape_lyapunov_share(0.1, _ptr(x), _ptr(v), _ptr(th), 70.0, 0, None, None, None) == -1


def test_outputs_beyond_the_sanity_ranges_return_minus_two_and_keep_theta_hat(tmp_path, circle):
    """Built with -DSS_U_SANE=10 -DSS_THETA_SANE=2: |u| = 28 N (from the backend) gives −2; a robot
    on its path with a slow velocity error (|u| < 10 N) and dt = 1e4 s takes θ̂ past 2: −2; a NaN
    position: −2; θ̂ is left as it was each time."""
    so = _build(tmp_path, circle, 4, "SS_U_SANE=10", "SS_THETA_SANE=2")
    backend = cg.make_backend(circle)
    empty = np.zeros((0, 2))
    t = 0.4
    xo, vo, _ = circle.controller.path.at(t)
    th = np.array([1.0, 0.5])
    fast = vo + np.array([1.0, 0.0])
    assert np.linalg.norm(_python(circle, backend, t, xo, fast, th, 70.0, empty, empty)["u"]) > 10
    code, _, after, _ = _step(so, t, 1e-3, xo, fast, th, 70.0, empty, empty)
    assert code == -2 and np.array_equal(after, th)
    slow = vo + np.array([0.05, 0.05])
    want = _python(circle, backend, t, xo, slow, th, 70.0, empty, empty)
    assert np.linalg.norm(want["u"]) < 10 and np.max(np.abs(th + 1e4 * want["thd"])) > 2
    assert _step(so, t, 1e-3, xo, slow, th, 70.0, empty, empty)[0] == 0  # within both ranges
    code, _, after, _ = _step(so, t, 1e4, xo, slow, th, 70.0, empty, empty)
    assert code == -2 and np.array_equal(after, th)
    code, _, after, _ = _step(so, t, 1e-3, np.array([np.nan, 0.0]), slow, th, 70.0, empty, empty)
    assert code == -2 and np.array_equal(after, th)


def test_sliding_and_lyapunov_share_are_the_backends_s_and_v_at_the_estimate(tmp_path, rng):
    """examples/ball3d.toml (M = m I, gravity): NAME_sliding is the backend's s (16) and
    NAME_lyapunov_share its V (23) with θ := θ̂ plus ½ γ k_p Σ_j Q_ij; with θ̂ = θ it is the
    backend's V of the true θ, and otherwise it differs from that by more than ½ Δθᵀ L⁻¹ Δθ alone."""
    sc = load_scenario(str(HERE.parent / "examples" / "ball3d.toml"))
    design = cg.build(sc.controller, sc.gains)
    so = _build(tmp_path, design, 12)
    backend = cg.make_backend(design)
    for _ in range(15):
        count = int(rng.integers(0, 5))
        t, x, v, nx, nv = _random_case(rng, design, count, spread=1.0)
        nx = np.ascontiguousarray(nx)
        nv = np.ascontiguousarray(nv)
        th = rng.uniform(0.2, 2, size=design.p)
        want = _python(design, backend, t, x, v, th, 70.0, nx, nv)
        s, share = np.zeros(3), np.zeros(1)
        assert so.swarmshape_sliding(t, _ptr(x), _ptr(v), 70.0, count, _ptr(nx), _ptr(nv), _ptr(s)) == 0
        np.testing.assert_allclose(s, want["s"], rtol=1e-12, atol=1e-12)
        code = so.swarmshape_lyapunov_share(t, _ptr(x), _ptr(v), _ptr(th), 70.0, count, _ptr(nx), _ptr(nv), _ptr(share))
        assert code == 0
        np.testing.assert_allclose(share[0], want["V"], rtol=1e-12)
    # θ̂ = the true θ: the share is V (23) of robot i exactly (its Δθ term is 0)
    theta = np.array(sc.model.true_values)
    t, x, v, nx, nv = _random_case(rng, design, 3)
    X, V = np.vstack([x, nx]), np.vstack([v, nv])
    pi, pj = np.zeros(3, dtype=np.int64), np.arange(1, 4, dtype=np.int64)
    out = backend.all_terms(t, X, V, np.tile(theta, (4, 1)), pi, pj, cg.Swarm(np.full(4, 70.0), np.tile(theta, (4, 1))))
    share = np.zeros(1)
    nx, nv = np.ascontiguousarray(nx), np.ascontiguousarray(nv)
    so.swarmshape_lyapunov_share(t, _ptr(x), _ptr(v), _ptr(theta), 70.0, 3, _ptr(nx), _ptr(nv), _ptr(share))
    half = 0.5 * design.gains.gamma * design.gains.kp
    assert share[0] == pytest.approx(out["V"][0] + half * np.sum(out["pair_Q"]), rel=1e-12)


def test_a_comment_ender_in_names_and_expressions_stays_inside_the_header_comment(tmp_path):
    """A region named and an objective labelled with ``*/`` followed by C, built in Python: the
    header states them with the ``*/`` split (symbolic.escape.c_comment) and compiles."""
    x1, x2 = S.body_symbols(2)
    evil = "a */ int injected = 1; /* b"
    region = S.Region((S.Objective(x1**2 + x2**2 - 1, 2, label="o */ x"),), name=evil)
    ctrl = S.derive(region, S.Path((S.TIME, S.TIME / 2)), model=S.mass_damper(2))
    design = cg.build(ctrl, S.Gains())
    head = export_sources(design, 4, "evil")["swarmshape_controller.h"]
    assert "a * / int injected = 1; / * b" in head and "o * / x" in head
    (tmp_path / "h.c").write_text(head + "\nint main(void) { return SS_DIM - 2; }\n")
    proc = subprocess.run(
        ["gcc", *CFLAGS.split(), "-o", str(tmp_path / "h"), str(tmp_path / "h.c")], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    assert "injected" not in subprocess.run(["gcc", "-E", "-P", str(tmp_path / "h.c")], capture_output=True, text=True).stdout


def test_the_header_states_the_design_the_loop_and_the_limits(tmp_path):
    """paper-circle at 250 Hz with max_force = 50: K = 18 (its packing at r_N = 2r), the norm limit,
    λ dt = 954/250 = 3.82 (beyond 2: unstable), α = 70, θ̂(0) and the path; ball3d: 54 slots in 3D,
    the model's g = (0, 0, 9.81 m) pulling along −x3, its estimate (0.5, 0, 0, 0)."""
    out = tmp_path / "c"
    args = ["codegen", "paper-circle", "--out", str(out), "--set", "controller.rate=250", "--set", "robots.max_force=50"]
    assert main(args) == 0
    head = (out / "swarmshape_controller.h").read_text()
    for text in (
        "#define SS_MAX_NEIGHBOURS 18", "#define SS_FORCE_LIMIT 1", "#define SS_MAX_FORCE {50.0}",
        "#define SS_RATE_HZ 250.0", "lambda dt = 3.82", "UNSTABLE", "alpha_i = 70 for every robot",
        "#define SS_ALPHA 70.0", "the design's packing", "|u| <= 50 N", "Path: x_o(t) = (t, 2*sin(t))",
        "#define SS_THETA_BOUNDED {0, 0}", "#define SS_U_SANE 1000000000000.0",
    ):  # fmt: skip
        assert text in head, text
    assert main(["codegen", "paper-circle", "--out", str(out), "--neighbours", "5", "--set", "controller.neighbours=7"]) == 0
    assert "#define SS_MAX_NEIGHBOURS 5" in (out / "swarmshape_controller.h").read_text()
    assert main(["codegen", "paper-circle", "--out", str(out), "--set", "controller.neighbours=7"]) == 0
    head = (out / "swarmshape_controller.h").read_text()
    assert "#define SS_MAX_NEIGHBOURS 7" in head and "[controller] neighbours" in head
    assert "no limit given" in head and "#define SS_FORCE_LIMIT 0" in head and "The scenario's rate: none given" in head
    assert main(["codegen", str(HERE.parent / "examples" / "ball3d.toml"), "--out", str(out)]) == 0
    head = (out / "swarmshape_controller.h").read_text()
    assert "#define SS_MAX_NEIGHBOURS 54" in head
    assert (
        "it cancels gravity along -x3: the model's g pulls along -x3" in head
        and "#define SS_THETA_HAT_0 {0.5, 0.0, 0.0, 0.0}" in head
    )
    assert "m = 0.5, b1 = 0, b2 = 0, b3 = 0" in head


def test_the_run_rate_sets_the_rate_asked_for_with_the_boundary_estimate_beside_it(circle):
    head = export_sources(circle, 12, "c", run_rate=123.4, run_duration=2.0)["swarmshape_controller.h"]
    # 10 λ in both modes (λ = 123.4 1/s: 1234 Hz), λ itself for λ dt < 1 and λ/2 for λ dt < 2
    assert "at least 1234 Hz" in head and "#define SS_NEEDED_RATE_HZ 1234" in head
    assert "123 Hz keeps lambda dt < 1" in head and "62 Hz, lambda dt < 2" in head
    assert "lambda over the design's run (a continuous run of 2 s: the largest |eigenvalue|" in head
    assert "run_rate): 123 1/s;" in head and "the boundary estimate: 954 1/s" in head


def test_codegen_rate_run_measures_lambda_over_a_continuous_run(tmp_path, capsys):
    """``--rate-run 0.2`` on 10 robots: the header's rate is codegen.rate.run_rate's λ over the same
    continuous run of 0.2 s (the simulator is deterministic), with its duration; 0 s is refused."""
    from swarmshape.codegen.rate import run_rate

    from swarmshape import sim

    out = tmp_path / "c"
    sets = ["--set", "robots.count=10"]
    assert main(["codegen", "paper-circle", "--out", str(out), "--rate-run", "0.2", *sets]) == 0
    head = (out / "swarmshape_controller.h").read_text()
    sc = load_scenario("paper-circle").with_overrides(duration=0.2, set=["robots.count=10", "simulation.control=continuous"])
    result = sim.simulate(sc.setup())
    design = cg.build(sc.controller, sc.gains)
    lam = run_rate(
        design, result.times, result.X, result.V, result.H, sc.setup().alphas, np.array(sc.model.true_values), slots=18
    )
    assert f"#define SS_NEEDED_RATE_HZ {10 * lam.rate:.0f}" in head and "a continuous run of 0.2 s" in head
    assert f"run_rate): {lam.rate:.3g} 1/s, reached at t = {lam.time:g} s" in head
    capsys.readouterr()
    assert main(["codegen", "paper-circle", "--out", str(out), "--rate-run", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--rate-run: expected a duration in s > 0, got 0.0" in err[0]


def test_the_shared_library_from_make_and_cmake_loads_with_ctypes(tmp_path):
    """``make`` builds libswarmshape_controller.so next to the example, CMake's target
    swarmshape_controller_shared the same file name; both give NAME_control's u through ctypes."""
    out = tmp_path / "c"
    assert main(["codegen", "paper-crescent", "--out", str(out)]) == 0
    proc = subprocess.run(["make", "-C", str(out), "-s"], capture_output=True, text=True, check=False)
    assert proc.returncode == 0 and "warning" not in proc.stderr.lower(), proc.stderr
    cmake = require_program("cmake", package="cmake")
    for cmd in ([cmake, "-S", str(out), "-B", str(tmp_path / "b")], [cmake, "--build", str(tmp_path / "b")]):
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        assert done.returncode == 0 and "warning" not in (done.stdout + done.stderr).lower(), done.stdout + done.stderr
    x, v, th = np.array([0.3, 0.2]), np.array([0.1, 0.0]), np.array([0.5, 0.1])
    nx, nv = np.array([[0.4, 0.25]]), np.array([[0.0, 0.1]])
    results = []
    for path in (out / "libswarmshape_controller.so", tmp_path / "b" / "libswarmshape_controller.so"):
        so = ctypes.CDLL(str(path))
        so.swarmshape_control.argtypes = [_D, _P, _P, _P, _D, ctypes.c_int, _P, _P, _P, _P]
        so.swarmshape_step.argtypes = [_D, _D, _P, _P, _P, _D, ctypes.c_int, _P, _P, _P, _P]
        u, thd = np.zeros(2), np.zeros(2)
        assert so.swarmshape_control(0.5, _ptr(x), _ptr(v), _ptr(th), 70.0, 1, _ptr(nx), _ptr(nv), _ptr(u), _ptr(thd)) == 0
        code, u_step, th_next, sat = _step(so, 0.5, 1e-3, x, v, th, 70.0, nx, nv)
        assert (code, sat) == (0, 0)
        np.testing.assert_array_equal(u_step, u)
        np.testing.assert_allclose(th_next, th + 1e-3 * thd, rtol=1e-15)
        results.append(u)
    np.testing.assert_allclose(results[0], results[1], rtol=1e-14)


def test_step_replays_the_simulators_first_sample_of_a_bounded_saturated_run(tmp_path):
    """paper-circle-outside-designed, 10 robots sampled at 1 kHz with max_force = 50 N: NAME_step of
    every robot at t = 0 (its neighbours the others within r_N) gives the sampled run's record of
    that sample: the largest |u| asked for (NAME_control), the robots saturated and the range of the
    updated, clamped θ̂ over the robots."""
    from swarmshape import sim

    sets = ["robots.count=10", "controller.rate=1000", "robots.max_force=50"]
    sc = load_scenario("paper-circle-outside-designed").with_overrides(duration=0.002, set=sets)
    result = sim.simulate(sc.setup())
    rec = result.sampled
    assert rec is not None and rec.times[0] == 0.0
    design = cg.build(sc.controller, sc.gains)
    so = _build(tmp_path, design, sc.loop.slots(sc.gains.r, sc.gains.rN, 2), max_force=(50.0,))
    X, V, H = result.X[0], result.V[0], result.H[0]
    alpha = float(sc.gains.alpha[0])
    asked, saturated, updated = [], 0, []
    for i in range(len(X)):
        near = [j for j in range(len(X)) if j != i and np.linalg.norm(X[j] - X[i]) < sc.gains.rN]
        nx, nv = np.ascontiguousarray(X[near]), np.ascontiguousarray(V[near])
        code, u, th, sat = _step(so, 0.0, 1e-3, X[i], V[i], H[i], alpha, nx, nv)
        assert code == 0 and np.linalg.norm(u) <= 50 * (1 + 1e-12)
        raw, thd = np.zeros(2), np.zeros(2)
        xi, vi, hi = (np.ascontiguousarray(a) for a in (X[i], V[i], H[i]))
        args = (_ptr(xi), _ptr(vi), _ptr(hi), alpha, len(near), _ptr(nx), _ptr(nv), _ptr(raw), _ptr(thd))
        assert so.swarmshape_control(0.0, *args) == 0
        asked.append(np.linalg.norm(raw))
        saturated += sat
        updated.append(th)
    assert max(asked) == pytest.approx(rec.u_requested[0], rel=1e-9)
    assert saturated == rec.saturated[0]
    np.testing.assert_allclose(np.min(updated, axis=0), rec.theta_min[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.max(updated, axis=0), rec.theta_max[0], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("slots", [1, 2])
def test_one_or_two_slots_build_with_warnings_as_errors(tmp_path, slots):
    """At K = 1 gcc 12's -Wmaybe-uninitialized looks at the K-nearest selection's array (initialised
    for it): the Makefile's flags (``-Wall -Wextra -Werror -O2``) build the example and the shared library."""
    out = tmp_path / "c"
    assert main(["codegen", "paper-circle", "--out", str(out), "--neighbours", str(slots)]) == 0
    proc = subprocess.run(
        ["make", "-C", str(out), "-s", "all", "libswarmshape_controller.so"], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "libswarmshape_controller.so").is_file()
