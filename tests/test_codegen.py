"""Generated code: backends agree, switching surfaces, cache reuse, faults, C export."""

from __future__ import annotations

import os
import re
import subprocess
import warnings

import numpy as np
import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
import sympy as sp
from designs import all_designs, gains
from designs import close as _close
from designs import random_states as _states
from swarmshape.codegen.functions import controller_functions
from swarmshape.sim.rhs import FlatRHS, SubsetRHS, closed_loop

DESIGNS = all_designs()


@pytest.mark.slow
@pytest.mark.parametrize(("name", "ctrl"), DESIGNS, ids=[d[0] for d in DESIGNS])
def test_backends_agree_on_random_states(name, ctrl, rng):
    design = cg.build(ctrl, gains())
    backends = {b: cg.make_backend(design, b) for b in cg.BACKENDS}
    for _ in range(2):
        t, X, V, H, pi, pj, swarm = _states(ctrl, 24, rng)
        assert len(pi) > 0
        terms = {b: be.all_terms(t, X, V, H, pi, pj, swarm) for b, be in backends.items()}
        ref = terms["numpy"]
        f = ref["f"]
        assert (f > 0).any() and (f < 0).any(), "states must have robots inside and outside"
        for b in ("casadi", "compiled"):
            for key, val in terms[b].items():
                assert np.all(np.isfinite(val)), (b, key)
                assert _close(val, ref[key]), (name, b, key, np.max(np.abs(val - ref[key])))
        rhs = {b: closed_loop(be, t, X, V, H, pi, pj, swarm) for b, be in backends.items()}
        for b in ("casadi", "compiled"):
            assert _close(rhs[b][0], rhs["numpy"][0]) and _close(rhs[b][1], rhs["numpy"][1]), (name, b)
        # The whole-swarm RHS also returns Σ_i V̇_i (29), for the simulator's quadrature of V̇.
        y = np.concatenate([X.ravel(), V.ravel(), H.ravel()])
        for b in ("compiled", "numpy"):
            flat = FlatRHS(backends[b], swarm, lambda _, pairs=(pi, pj): pairs, np.inf)
            full = flat(t, y)
            assert _close(np.array([flat.vdot]), np.array([np.sum(ref["Vdot"])])), (name, b)
        # The pair list is symmetric, so the driver may take each pair once and scatter ±.
        assert design.antisymmetric, name
        half = FlatRHS(backends["compiled"], swarm, lambda _, pairs=(pi, pj): pairs, np.inf, symmetric=True)
        assert half.half
        assert _close(half(t, y), full), name
        assert half.pairs[0].size == len(pi) // 2


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_subset_rhs_equals_the_full_rhs_of_those_robots(backend, rng):
    """A few robots with their neighbours' states given (the multirate diagnostic's
    refinements) get exactly the rows the whole-swarm right-hand side gives them."""
    ctrl = S.derive(S.circle(1.5))
    be = cg.make_backend(cg.build(ctrl, gains()), backend)
    t, X, V, H, pi, pj, swarm = _states(ctrl, 40, rng)
    N, n, p = 40, 2, 2
    full = FlatRHS(be, swarm, lambda _: (pi, pj), np.inf)(t, np.concatenate([X.ravel(), V.ravel(), H.ravel()]))
    rows = np.concatenate(
        [full[: N * n].reshape(N, n), full[N * n : 2 * N * n].reshape(N, n), full[2 * N * n :].reshape(N, p)], 1
    )
    act = np.array([3, 7, 11, 30])
    mine = np.isin(pi, act)
    halo = np.setdiff1d(pj[mine], act)
    assert len(halo) > 0
    both = np.concatenate([act, halo])
    where = {int(r): k for k, r in enumerate(both)}
    li = np.array([where[int(i)] for i in pi[mine]])
    lj = np.array([where[int(j)] for j in pj[mine]])
    sub = SubsetRHS(be, swarm.alpha[both], swarm.theta[both], len(act), li, lj)
    dy = sub(t, np.concatenate([X[both].ravel(), V[both].ravel(), H[both].ravel()]))
    k = len(act)
    got = np.concatenate([dy[: k * n].reshape(k, n), dy[k * n : 2 * k * n].reshape(k, n), dy[2 * k * n :].reshape(k, p)], 1)
    assert _close(got, rows[act])
    with pytest.raises(cg.CodegenError, match="pairs"):
        SubsetRHS(be, swarm.alpha[both], swarm.theta[both], len(act), lj, li)  # i beyond the robots run


@pytest.mark.parametrize("name", ["egg-rotating-scaling", "shell-3d-added-mass-helix"])
def test_compiled_batches_are_the_compiled_functions_called_one_by_one(name, rng):
    # ss_robot_batch and ss_pair_batch loop over the same compiled ss_robot and ss_pair that CasADi
    # calls as externals: the values must be the same bit for bit, with t one per robot or one for all.
    ctrl = dict(DESIGNS)[name]
    be = cg.make_backend(cg.build(ctrl, gains()), "compiled")
    ext = cg.backends.CasadiBackend(be.design, be.robot, be.pair)  # the externals of the same library
    t, X, V, H, pi, pj, swarm = _states(ctrl, 17, rng)
    assert len(pi) > 0
    pb, pe = be.pair_terms(X, V, pi, pj), ext.pair_terms(X, V, pi, pj)
    assert pb.keys() == pe.keys() and all(np.array_equal(pb[k], pe[k]) for k in pb)
    times = t + rng.uniform(0.0, 3.0, len(X))
    rho, rhod = rng.normal(size=X.shape), rng.normal(size=X.shape)
    for tt in (t, times):
        rb, re_ = be.robot_terms(tt, X, V, H, rho, rhod, swarm), ext.robot_terms(tt, X, V, H, rho, rhod, swarm)
        assert rb.keys() == re_.keys()
        for k in rb:
            assert rb[k].shape == re_[k].shape and np.array_equal(rb[k], re_[k]), k
    # the region moves: each robot's own time is used
    assert not np.array_equal(be.robot_terms(t, X, V, H, rho, rhod, swarm)["f"], rb["f"])
    with pytest.raises(ValueError, match=r"rho: expected shape \(17, \d\), got \(16, \d\)"):
        be.robot_terms(t, X, V, H, rho[:16], rhod, swarm)
    with pytest.raises(ValueError, match=r"pairs: expected robot indices in \[0, 17\)"):
        be.pair_terms(X, V, np.array([0]), np.array([17]))
    empty = be.pair_terms(X, V, pi[:0], pj[:0])
    assert empty["force"].shape == (0, X.shape[1]) and empty["Q"].shape == (0,)


@pytest.mark.parametrize(
    "name", ["egg", "egg-rotating-scaling", "egg-rotating-feedforward", "shell-3d-added-mass-helix", "circle"]
)
def test_the_hoisted_dynamics_are_the_robot_function(name, rng):
    # ss_robot_dyn(..., tau = ss_time(t)) is the robot function's acc, thetahat_dot and f with the
    # terms of t alone computed once: the same values (to rounding: CasADi may order the sums
    # differently) on random states, and on a moving region t reaches them through tau only.
    ctrl = dict(DESIGNS)[name]
    design = cg.build(ctrl, gains())
    time, dyn = cg.robot_dynamics(design)
    t, X, V, H, _, _, swarm = _states(ctrl, 12, rng)
    rho, rhod = rng.normal(size=X.shape), rng.normal(size=X.shape)
    at = [X[0], V[0], H[0], rho[0], rhod[0], swarm.alpha[0], swarm.theta[0]]
    moving = not np.array_equal(design.robot(t, *at)[0].full(), design.robot(t + 1.0, *at)[0].full())
    assert (time.numel_out(0) > 0) == moving  # tau is empty exactly when the region stands still
    for i in range(len(X)):
        ti = t + rng.uniform(0, 3)
        args = [ti, X[i], V[i], H[i], rho[i], rhod[i], swarm.alpha[i], swarm.theta[i]]
        ref = design.robot.call(dict(zip(cg.ROBOT_INPUTS, args)))
        got = dyn.call(dict(zip([*cg.ROBOT_INPUTS, "tau"], [*args, time(ti)])))
        ref = {k: v.full() for k, v in ref.items()}
        got = {k: v.full() for k, v in got.items()}
        for key in ("acc", "thetahat_dot", "f"):
            assert _close(got[key], ref[key]), (name, key)
        if moving:  # a wrong t with the right tau: still the right values
            wrong = dyn.call(dict(zip([*cg.ROBOT_INPUTS, "tau"], [ti + 1.0, *args[1:], time(ti)])))
            assert _close(wrong["acc"].full(), ref["acc"]), name


def test_a_sparse_output_is_made_dense_in_its_rows():
    # The batched C writes an output's nonzeros (CasADi's compressed layout); a column with
    # structural zeros, rows 0 and 2 of 3 here, comes back dense with zeros in row 1.
    import casadi as ca

    x = ca.SX.sym("x", 2)
    out = ca.SX(ca.Sparsity.triplet(3, 1, [0, 2], [0, 0]), x)
    fn = ca.Function("f", [x], [out], ["x"], ["y"])
    dense = cg.backends.dense_outputs(fn, [np.array([[1.0, 2.0], [3.0, 4.0]])], 2)
    assert np.array_equal(dense["y"], [[1.0, 0.0, 2.0], [3.0, 0.0, 4.0]])
    assert np.array_equal(np.asarray(fn(ca.DM([3.0, 4.0]))).ravel(), dense["y"][1])


def test_generated_code_matches_the_hand_written_circle(rng):
    """The generated right-hand side equals sim.reference, derived by hand, for the circle."""
    from swarmshape.sim.reference import CircleGains, circle_rhs

    ctrl = S.derive(S.circle(1.5))
    design = cg.build(ctrl, gains())
    be = cg.make_backend(design, "compiled")
    t, X, V, H, pi, pj, swarm = _states(ctrl, 60, rng)
    swarm = cg.Swarm(np.full(60, 70.0), swarm.theta)
    a, h = circle_rhs(t, X, V, H, pi, pj, CircleGains())
    b, k = closed_loop(be, t, X, V, H, pi, pj, swarm)
    assert _close(b, a) and _close(k, h)


def test_switching_surfaces_are_defined_and_agree():
    # Circle of radius 1.5 at t = 0 (x_o = 0): x = (1.5, 0) has f = 2.25 − 2.25 = 0 exactly
    # in floating point; r = 0.5 and Δx = (0.5, 0) give g = 0.25 − 0.25 = 0 exactly.
    ctrl = S.derive(S.circle(1.5))
    design = cg.build(ctrl, gains(r=0.5))
    X = np.array([[1.5, 0.0], [2.0, 0.0], [0.0, 0.0]])
    V = np.array([[0.3, -0.2], [0.1, 0.4], [0.0, 0.0]])
    H = np.array([[0.5, 0.0]] * 3)
    pi, pj = np.array([0, 1]), np.array([1, 0])
    swarm = cg.Swarm(np.full(3, 70.0), np.tile([1.0, 0.5], (3, 1)))
    terms = {b: cg.make_backend(design, b).all_terms(0.0, X, V, H, pi, pj, swarm) for b in cg.BACKENDS}
    assert terms["numpy"]["f"][0, 0] == 0.0
    for b, out in terms.items():
        for key, val in out.items():
            assert np.all(np.isfinite(val)), (b, key)
            np.testing.assert_array_equal(val, terms["numpy"][key])
    # On the switching surface max(0, f) = 0 and H(0) = 0: no region force, no Δξ̇ jump term.
    assert np.all(terms["compiled"]["xi"][0] == 0.0)
    assert np.all(terms["compiled"]["rho"] == 0.0)


def test_cache_reuses_same_design_and_rebuilds_changed_or_corrupt(tmp_path, monkeypatch):
    monkeypatch.setenv("SWARMSHAPE_CACHE", str(tmp_path))
    ctrl = S.derive(S.ring())
    first = cg.CompiledBackend(cg.build(ctrl, gains()))
    again = cg.CompiledBackend(cg.build(S.derive(S.ring()), gains()))
    assert first.library.built and not again.library.built
    assert first.library.path == again.library.path
    changed = cg.CompiledBackend(cg.build(ctrl, gains(r=0.4)))
    assert changed.library.built and changed.library.path != first.library.path
    # Truncate a cached library (one this process has not loaded: writing into a mapped
    # library would crash it): it is detected by its digest and rebuilt, not loaded.
    source = cg.generate_source(cg.build(ctrl, gains(r=0.35)))
    lib = cg.compile_shared(source, "ss_truncated").path
    size = lib.stat().st_size
    lib.write_bytes(lib.read_bytes()[:1000])
    rebuilt = cg.compile_shared(source, "ss_truncated")
    assert rebuilt.built and rebuilt.path == lib and lib.stat().st_size == size
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "no temporary files left behind"
    assert not list(tmp_path.glob("*.c")), "sources are compiled in a temporary directory"


def test_no_compiler_falls_back_to_the_vm_once(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(cg.cache, "_warned", False)
    design = cg.build(S.derive(S.circle()), gains())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = cg.make_backend(design, "compiled")
        second = cg.make_backend(design, "compiled")
    assert isinstance(first, cg.CasadiBackend) and not isinstance(first, cg.CompiledBackend)
    assert isinstance(second, cg.CasadiBackend)
    msgs = [w for w in caught if issubclass(w.category, cg.CompilerWarning)]
    assert len(msgs) == 1 and "no C compiler found" in str(msgs[0].message)


def test_compiler_failure_shows_the_compilers_message(tmp_path, monkeypatch):
    monkeypatch.setenv("SWARMSHAPE_CACHE", str(tmp_path))
    with pytest.raises(cg.CodegenError, match=r"(?s)compiler gcc failed \(exit 1\): .*error: expected expression"):
        cg.compile_shared("int main(void) { return ; + }\n", "broken")
    assert not list(tmp_path.glob("broken*"))


def _parse(stdout: str) -> dict[str, np.ndarray]:
    out = {}
    keys = {"t", "x", "v", "theta_hat", "alpha", "count", "neighbour_x", "neighbour_v", "f", "xi", "u", "theta_hat_dot"}
    for line in stdout.splitlines():
        key, _, values = line.partition(":")
        if key not in keys:
            continue
        out[key] = np.array([float(v) for v in values.split()]) if values.strip() else np.zeros(0)
    return out


@pytest.mark.parametrize("scenario", ["paper-crescent", "../examples/ball3d.toml", "../examples/stadium.toml"])
def test_exported_controller_compiles_cleanly_and_matches(tmp_path, scenario):
    from swarmshape import load_scenario
    from swarmshape.cli import main

    here = os.path.dirname(__file__)
    spec = os.path.join(here, scenario) if scenario.endswith(".toml") else scenario
    out = tmp_path / "ctrl"
    assert main(["codegen", spec, "--out", str(out), "--neighbours", "12"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "CMakeLists.txt", "Makefile", "main.c", "swarmshape_controller.c", "swarmshape_controller.h",
    ]  # fmt: skip
    header = (out / "swarmshape_controller.h").read_text()
    assert "#define SS_MAX_NEIGHBOURS 12" in header
    proc = subprocess.run(["make", "-C", str(out)], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "warning" not in proc.stderr.lower()
    assert "-std=c99 -Wall -Wextra -Werror -O2" in proc.stdout
    assert not re.search(r"\bmalloc|calloc|realloc\b", (out / "swarmshape_controller.c").read_text())
    got = _parse(proc.stdout)
    sc = load_scenario(spec)
    design = cg.build(sc.controller, sc.gains)
    control, region = controller_functions(design)
    n, p, k = design.n, design.p, int(got["count"][0])
    X = np.vstack([got["x"], got["neighbour_x"].reshape(k, n)])
    V = np.vstack([got["v"], got["neighbour_v"].reshape(k, n)])
    rho, rhod = cg.CasadiBackend(design).interactions(X, V, np.zeros(k, dtype=np.int64), np.arange(1, k + 1))
    u, thd = control(got["t"][0], got["x"], got["v"], got["theta_hat"], rho[0], rhod[0], got["alpha"][0])
    np.testing.assert_allclose(got["u"], np.asarray(u).ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got["theta_hat_dot"], np.asarray(thd).ravel(), rtol=1e-12, atol=1e-12)
    f, xi = region(got["t"][0], got["x"])
    np.testing.assert_allclose(got["f"], np.asarray(f).ravel(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got["xi"], np.asarray(xi).ravel(), rtol=1e-12, atol=1e-12)
    assert len(got["theta_hat"]) == p


def test_export_updates_an_existing_directory_and_refuses_a_file(tmp_path):
    from swarmshape.cli import main

    out = tmp_path / "ctrl"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "main.c").write_text("old")
    assert main(["codegen", "paper-circle", "--out", str(out), "--neighbours", "4"]) == 0
    assert (out / "notes.txt").read_text() == "mine"
    assert "swarmshape_control(" in (out / "main.c").read_text()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    afile = tmp_path / "file"
    afile.write_text("x")
    assert main(["codegen", "paper-circle", "--out", str(afile)]) == 2
    assert main(["codegen", "paper-circle", "--out", str(out), "--neighbours", "0"]) == 2


def test_jacobians_are_exact(rng):
    """The AD Jacobian of the robot function equals central differences of it."""
    ctrl = S.derive(S.crescent(), model=S.added_mass(2))
    design = cg.build(ctrl, gains())
    J = design.robot_jacobian
    args = [0.7, [1.9, 0.4], [0.3, -0.2], [1.0, 0.2, 0.4], [0.5, -0.1], [0.2, 0.3], 50.0, [1.0, 0.2, 0.5]]
    jac = np.asarray(J(*args))
    z0 = np.concatenate([np.ravel(a) for a in args[1:6]])
    sizes = [2, 2, 3, 2, 2]

    def out(z):
        parts = np.split(z, np.cumsum(sizes)[:-1])
        res = design.robot(args[0], *parts, args[6], args[7])
        return np.concatenate([np.asarray(res[0]).ravel(), np.asarray(res[1]).ravel()])

    h = 1e-6
    fd = np.stack([(out(z0 + h * e) - out(z0 - h * e)) / (2 * h) for e in np.eye(len(z0))], axis=1)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6)
    assert design.pair_jacobian.size1_out(0) == 4


def test_free_symbol_in_a_design_is_refused():
    ctrl = S.derive(S.circle())
    q = sp.Symbol("q")
    bad = S.Region((S.Objective(S.body_symbols(2)[0] ** 2 + S.body_symbols(2)[1] ** 2 - 1, 2),))
    assert cg.build(S.derive(bad), gains()).n == 2
    with pytest.raises(cg.CodegenError, match="free symbol q"):
        cg.to_casadi(ctrl.regional.xi[0] + q, {})


def test_two_processes_building_the_same_design_at_once(tmp_path):
    """Both succeed, and the cache holds one verified library, no torn or temporary file."""
    import sys

    code = (
        "import swarmshape.codegen as cg, swarmshape.symbolic as S, numpy as np\n"
        "from designs import gains\n"
        "be = cg.make_backend(cg.build(S.derive(S.crescent()), gains(r=0.45)), 'compiled')\n"
        "print(be.library.path)\n"
    )
    env = {**os.environ, "SWARMSHAPE_CACHE": str(tmp_path), "PYTHONPATH": os.path.dirname(__file__)}
    procs = [
        subprocess.Popen([sys.executable, "-P", "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1] for o in outs]
    paths = {o[0].strip() for o in outs}
    assert len(paths) == 1
    (lib,) = paths
    import hashlib
    from pathlib import Path

    assert (Path(lib).with_suffix(".sha256").read_text().strip()) == hashlib.sha256(Path(lib).read_bytes()).hexdigest()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_the_inline_fmax_and_fmin_give_glibcs_values(tmp_path):
    # codegen/c/ss_libm.c replaces libm's fmax/fmin (a call through the PLT for every
    # pair and robot) in the simulator's library; the trajectories stay the same bit for
    # bit only if they return what glibc returns, signed zeros and NaNs included.
    from swarmshape.codegen.templates import package_c

    program = (
        package_c("swarmshape.codegen", "ss_libm.c")
        + r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
static unsigned long long b(double x) { unsigned long long u; memcpy(&u, &x, 8); return u; }
int main(void) {
  const double s[] = {0.0, -0.0, 1.0, -1.0, 2.5, -2.5, 1e-310, -1e-310, 1e308, INFINITY, -INFINITY, NAN, -NAN};
  const int ns = sizeof s / sizeof s[0];
  long long i, j, bad = 0, seen = 0;
  double x, y;
  srand(7);
  for (i = 0; i < ns * ns + 200000; ++i) {
    if (i < ns * ns) { x = s[i / ns]; y = s[i % ns]; }
    else { x = (rand() % 5 - 2) * 0.5; y = i % 3 ? (rand() % 5 - 2) * 0.5 : x * (double)rand() / RAND_MAX; }
    for (j = 0; j < 2; ++j) {
      const double got = j ? ss_fmin(x, y) : ss_fmax(x, y), want = j ? (fmin)(x, y) : (fmax)(x, y);
      ++seen;
      /* both operands NaN: any NaN */
      if (x != x && y != y ? got == got : b(got) != b(want)) { ++bad; printf("%s(%g, %g) = %g, glibc %g\n", j ? "fmin" : "fmax", x, y, got, want); }
    }
  }
  printf("%lld compared, %lld differ\n", seen, bad);
  return bad != 0;
}
"""
    )
    src = tmp_path / "libm.c"
    src.write_text(program)
    exe = tmp_path / "libm"
    # -O3 as the library is built (cache.CFLAGS), so the comparisons are the compiled ones
    subprocess.run(["gcc", "-O3", "-std=c99", str(src), "-o", str(exe), "-lm"], check=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.endswith(" differ\n"), out.stdout
    assert out.stdout.splitlines()[-1] == f"{2 * (13 * 13 + 200000)} compared, 0 differ"
