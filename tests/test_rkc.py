"""RKC in C (sim.rkc, sim/c/ss_rkc.c) and ``method = "auto"``'s hand-over between DOPRI5 and RKC.

The stiff problem: paper-circle with 12 robots and α = 7000 (100x the paper's).  A robot
outside the circle has the region rate α k_p k |∇f|² = 7000 · 1 · 1 · 3² = 63,000 1/s
(f = ‖Δx‖² − R², |∇f| = 2R = 3 on the boundary), a real eigenvalue, so DOPRI5's step is
held near 3.3/63,000 ≈ 5e-5 s while the robots it concerns stay on the boundary; RKC's
m stages are stable up to h ρ ≈ 0.65 m².

* The recursion (Sommeijer, Shampine & Verwer 1998, rkc.f) written here in numpy from the
  paper: its stability polynomial is second order (R(z) = 1 + z + z²/2 + O(z³)), bounded by 1
  on the interval the stage rule relies on (to 0.653 m² for large m), and its last stage is
  at t + h; the C's step sequence on the stiff problem is this reference's.
* The C holds its tolerance against a tight reference; ``auto`` is DOPRI5 bit for bit when
  no stretch is stiff, and otherwise hands the stiff stretches to RKC and back.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from designs import scipy_dopri5
from swarmshape.codegen import CStatus
from swarmshape.sim.dopri5 import CompiledDopri5
from swarmshape.sim.rkc import CompiledRKC

from swarmshape import load_scenario, sim

UROUND = 2.220446049250313e-16
STIFF = ["robots.count=12", "controller.alpha=7000"]


def coefficients(m: int):
    """(mu, nu, mus, gam, c) of the m-stage damped Chebyshev recursion, eps = 2/13 (rkc.f's step)."""
    w0 = 1 + 2 / (13 * m * m)
    t1 = w0 * w0 - 1
    t2 = math.sqrt(t1)
    arg = m * math.log(w0 + t2)
    w1 = math.sinh(arg) * t1 / (math.cosh(arg) * m * t2 - w0 * math.sinh(arg))
    mu, nu, mus, gam, c = (np.zeros(m + 1) for _ in range(5))
    # b_j = T_j''(w0) / T_j'(w0)^2 with b_0 = b_1 = b_2; the T_j by their three-term recursion
    T, dT, d2T = [1.0, w0], [0.0, 1.0], [0.0, 0.0]
    b = [1 / (4 * w0 * w0)] * 2
    mus[1] = c[1] = w1 * b[1]
    for j in range(2, m + 1):
        T.append(2 * w0 * T[-1] - T[-2])
        dT.append(2 * w0 * dT[-1] - dT[-2] + 2 * T[-2])
        d2T.append(2 * w0 * d2T[-1] - d2T[-2] + 4 * dT[-2])
        b.append(d2T[j] / dT[j] ** 2)
        a_prev = 1 - T[j - 1] * b[j - 1]
        mu[j], nu[j] = 2 * w0 * b[j] / b[j - 1], -b[j] / b[j - 2]
        mus[j] = mu[j] * w1 / w0
        gam[j] = -a_prev * mus[j]
        c[j] = mu[j] * c[j - 1] + nu[j] * c[j - 2] + mus[j] * (1 - a_prev)
    return mu, nu, mus, gam, c


def stability_polynomial(m: int, z: np.ndarray) -> np.ndarray:
    """R(z) = Y_m for y' = λ y, y_0 = 1, z = h λ."""
    mu, nu, mus, gam, _ = coefficients(m)
    y_prev, y = np.ones_like(z), 1 + mus[1] * z
    for j in range(2, m + 1):
        y_prev, y = y, (1 - mu[j] - nu[j]) + mu[j] * y + nu[j] * y_prev + mus[j] * z * y + gam[j] * z
    return y


def stability_boundary(m: int) -> float:
    """The largest β with |R(z)| <= 1 on [−β, 0], on a grid of 0.8 m² / 200,000."""
    z = np.linspace(-0.8 * m * m, 0.0, 200_001)
    return float(-z[np.argmax(np.abs(stability_polynomial(m, z)) <= 1.0)])


@pytest.mark.parametrize("m", [2, 3, 8, 40, 256])
def test_the_recursion_is_second_order_stable_where_the_stage_rule_needs_and_ends_at_t_plus_h(m):
    z = np.array([1e-3, -1e-3, 1e-2])
    # second order: R(z) − (1 + z + z²/2) = O(z³) (for m = 2, R is that polynomial)
    assert np.all(np.abs(stability_polynomial(m, z) - (1 + z + z * z / 2)) < np.abs(z) ** 3)
    # ss_rkc takes m = 1 + floor(sqrt(1 + 1.54 h ρ)) stages, so h ρ < ((m − 1)² − 1)/1.54 must be stable
    beta = stability_boundary(m)
    assert beta > ((m - 1) ** 2 - 1) / 1.54
    if m >= 40:  # the damped boundary (eps = 2/13) approaches 0.653 m² (Sommeijer et al. 1998)
        assert abs(beta / m**2 - 0.653) < 0.002
    assert math.isclose(coefficients(m)[4][m], 1.0, rel_tol=1e-12)


def rkc_reference(flat: sim.FlatRHS, y0: np.ndarray, t0: float, tend: float, rtol: float, atol: float):
    """rkc.f's integration from (t0, y0) as ss_rkc takes it, in numpy: (accepted times, stage counts, y(tend))."""
    S = y0.size
    mmax = min(256, max(2, math.floor(math.sqrt(rtol / (10 * UROUND)) + 0.5)))
    norm = np.linalg.norm
    t, y, h, fn = t0, y0.copy(), 0.0, flat(t0, y0)
    v = fn.copy()
    rho, rho_age, err_old, h_old, rejected = 0.0, -1, 0.0, 0.0, False
    times, stages = [], []
    while True:
        if rho_age < 0 or rho_age >= 25:  # nonlinear power iteration, 1.2 x the estimate
            ynrm, vnrm = norm(y), norm(v)
            dynrm = ynrm * math.sqrt(UROUND)
            w = y + v * (dynrm / vnrm)
            sigma = 0.0
            for it in range(1, 51):
                d = flat(t, w) - fn
                sigma_prev, sigma = sigma, norm(d) / dynrm
                if it >= 2 and abs(sigma - sigma_prev) <= max(sigma, 1 / (tend - t)) * 0.01:
                    break
                w = y + d * (dynrm / norm(d))
            prev, rho, v, rho_age = rho, 1.2 * sigma, w - y, 0
            scale = 1.0
            for _ in range(3):  # an estimate 100x above the last one: a jump of f within dynrm?
                if not (prev > 0 and rho > 100 * prev):
                    break
                scale *= 100
                wide = norm(flat(t, y + v * scale) - fn) / (dynrm * scale)
                if not wide < 0.1 * sigma:
                    break
                sigma, rho = wide, 1.2 * wide
        if h <= 0.0:
            h = tend - t
            if rho * h > 1:
                h = 1 / rho
            est = h * math.sqrt(np.mean(((flat(t + h, y + h * fn) - fn) / (atol + rtol * np.abs(y))) ** 2))
            if 0.1 * h < (tend - t) * math.sqrt(est):
                h = 0.1 * h / math.sqrt(est)
        last = t + 1.01 * h >= tend
        if last:
            h = tend - t
        m = max(2, 1 + int(math.sqrt(1 + 1.54 * h * rho)))
        if m > mmax:
            m, h = mmax, (mmax * mmax - 1) / (1.54 * rho)
        mu, nu, mus, gam, c = coefficients(m)
        y_prev, y_j = y, y + h * mus[1] * fn
        for j in range(2, m + 1):
            f_j = flat(t + c[j - 1] * h, y_j)
            y_prev, y_j = y_j, (1 - mu[j] - nu[j]) * y + mu[j] * y_j + nu[j] * y_prev + h * mus[j] * f_j + h * gam[j] * fn
        fn1 = flat(t + h, y_j)
        est = 0.8 * (y - y_j) + 0.4 * h * (fn + fn1)
        err = math.sqrt(np.sum((est / (atol + rtol * np.maximum(np.abs(y), np.abs(y_j)))) ** 2) / S)
        stages.append(m)
        if not err <= 1.0:  # at most 10x smaller; half when not finite
            h = (max(0.1, 0.8 / err ** (1 / 3)) if math.isfinite(err) else 0.5) * h
            rho_age, rejected = -1, True
            continue
        rho_age += 1
        fac = 10.0
        if err_old <= 0:
            if 0.8 < fac * err ** (1 / 3):
                fac = 0.8 / err ** (1 / 3)
        elif 0.8 * h * err_old ** (1 / 3) < fac * h_old * err ** (2 / 3):
            fac = 0.8 * h * err_old ** (1 / 3) / (h_old * err ** (2 / 3))
        if rejected:
            fac = min(fac, 1.0)
        rejected, err_old, h_old = False, err, h
        t, y, fn = t + h, y_j, fn1
        times.append(t)
        if t >= tend:
            return times, stages, y
        h = max(0.1, fac) * h


def _stiff(duration: float, *sets: str):
    setup = load_scenario("paper-circle", [*STIFF, f"simulation.duration={duration!r}", *sets]).setup()
    flat, y0 = sim.swarm_rhs(setup)
    return setup, flat, y0


def _rkc(flat, st, duration: float, y0, t0=0.0, call_steps=None, call_seconds=0.0) -> CompiledRKC:
    return CompiledRKC(
        flat, rtol=st.rtol, atol=st.atol, min_step=st.min_step, max_steps=st.max_steps, duration=duration,
        threads=1, call_steps=call_steps, call_seconds=call_seconds,
    ).set_initial_value(y0, t0)  # fmt: skip


def test_the_c_step_sequence_is_the_numpy_references():
    # From the stiff problem's state at t = 0.1 s over [0.1, 0.3] s.  (From t = 0 the
    # window would hold the first robot's crossing of the boundary at t = 0.011 s, where
    # Δξ̇ jumps with H(f): there the power iteration's difference quotients straddle the
    # jump, and which of two roundings is taken decides the steps.)
    setup, flat, y0 = _stiff(0.3)
    st = setup.settings
    ya = scipy_dopri5(flat, y0, 0.0, 0.1, st.rtol, st.atol)
    times, stages, y_ref = rkc_reference(flat, ya, 0.1, 0.3, st.rtol, st.atol)
    assert max(stages) >= 10 and len(times) > 50  # stiff: up to 17 stages a step
    solver = _rkc(flat, st, 0.3, ya, t0=0.1, call_steps=1)  # one attempt per call
    c_times, c_stages = [], []
    while True:
        code = solver.advance(0.3)
        c_stages.append(int(solver.stages) - sum(c_stages))
        if code != CStatus.PAUSE:
            break
        if solver.t > (c_times[-1] if c_times else 0.1):
            c_times.append(solver.t)
    assert code == CStatus.OK
    assert c_stages == stages  # the same attempts with the same stage counts
    # The C sums each robot's pairs in another order than numpy: rounding, which the pairs
    # reaching r inside a step (where Δρ̇ jumps with H(g)) amplify to ~1e-5 in the step sizes.
    np.testing.assert_allclose([*c_times, 0.3], times, rtol=1e-4)
    np.testing.assert_allclose(solver.y_out, y_ref, rtol=1e-5, atol=1e-9)


def test_rkc_s_error_follows_its_tolerance_in_a_fraction_of_dopri5_s_evaluations():
    # Local error control: over [0.1, 0.5] s of the stiff problem (after the first robot's
    # crossing of the boundary at 0.011 s: there Δξ̇ jumps with H(f), and at rtol 1e-7 RKC,
    # whose error estimate across a jump is 0.4 h times it, can be held below the step
    # floor, where ``auto`` hands the run to DOPRI5), the global error at rtol 1e-6
    # (atol 1e-9) and at 1e-7 (1e-10) against a tight reference, in units of the looser
    # tolerance.  Per unit step an order-2 method's error goes like tol^(2/3), so a tenth
    # of the tolerance should cut it by ~4.6.  DOPRI5 at 1e-6 is far more accurate here
    # than asked: its step is held to 3.3/ρ by stability, well below what its error
    # estimate would allow, which is the work RKC saves.
    setup, flat, y0 = _stiff(0.5)
    st = setup.settings
    ya = scipy_dopri5(flat, y0, 0.0, 0.1, 1e-12, 1e-14)
    ref = scipy_dopri5(flat, ya, 0.1, 0.5, 1e-12, 1e-14)
    tol = st.atol + st.rtol * np.abs(ref)
    errors, evals = [], []
    for scale in (1.0, 0.1):
        flat.evaluations = 0
        solver = CompiledRKC(
            flat, rtol=st.rtol * scale, atol=st.atol * scale, min_step=st.min_step, max_steps=st.max_steps,
            duration=0.5, threads=1,
        ).set_initial_value(ya, 0.1)  # fmt: skip
        assert solver.advance(0.5) == CStatus.OK
        errors.append(math.sqrt(np.mean(((solver.y_out - ref) / tol) ** 2)))
        evals.append(flat.evaluations)
    flat.evaluations = 0
    dopri5 = CompiledDopri5(
        flat, rtol=st.rtol, atol=st.atol, min_step=st.min_step, max_steps=st.max_steps, duration=0.5, threads=1
    ).set_initial_value(ya, 0.1)
    assert dopri5.advance(0.5) == CStatus.OK
    dopri5_evals = flat.evaluations
    # measured: errors 590 and 172 (3.4x), 1,921 and 2,794 evaluations against DOPRI5's 27,344
    assert errors[0] / errors[1] > 2.5, errors
    assert evals[0] < dopri5_evals / 5 and evals[1] < dopri5_evals / 2, (evals, dopri5_evals)


def test_a_call_pauses_after_its_time_slice_and_the_run_is_the_same():
    setup, flat, y0 = _stiff(0.1)
    whole = _rkc(flat, setup.settings, 0.1, y0)
    assert whole.advance(0.1) == CStatus.OK
    sliced = _rkc(flat, setup.settings, 0.1, y0, call_seconds=1e-6)
    calls = 1
    while (code := sliced.advance(0.1)) == CStatus.PAUSE:
        calls += 1
    assert code == CStatus.OK and calls >= whole.accepted > 5
    assert np.array_equal(sliced.y_out, whole.y_out) and sliced.stages == whole.stages


def _run(sets):
    res = sim.simulate(load_scenario("paper-circle", sets).setup())
    assert res.status == sim.Status.OK, res.reason
    return res


def test_auto_is_dopri5_bit_for_bit_on_a_run_that_is_never_stiff():
    a, b = (_run(["robots.count=12", "simulation.duration=2", f"simulation.method={m}"]) for m in ("auto", "dopri5"))
    assert a.method == "dopri5" and a.method_switches == 0
    assert a.rhs_evaluations == b.rhs_evaluations and np.array_equal(a.X, b.X) and np.array_equal(a.H, b.H)


def test_auto_hands_the_stiff_stretches_to_rkc_and_takes_them_back():
    # α = 2000: stiff (the stiffness test fires) while robots are pushed back from the moving
    # boundary in the first second, then ρ(J) falls to ~37 1/s and RKC's steps stay within
    # DOPRI5's stability (h ρ ≤ 3.3), then the boundary pushes again.
    sets = ["robots.count=12", "controller.alpha=2000", "simulation.duration=6"]
    auto = _run([*sets, "simulation.method=auto"])
    dopri5 = _run([*sets, "simulation.method=dopri5"])
    tight = _run([*sets, "simulation.method=dopri5", "simulation.rtol=1e-10", "simulation.atol=1e-13"])
    assert auto.method == "dopri5+rkc" and auto.method_switches >= 3  # to RKC, back, and to RKC again
    assert auto.rhs_evaluations < 0.8 * dopri5.rhs_evaluations  # 0.65x measured
    v = tight.lyapunov
    assert np.max(np.abs(auto.lyapunov - v) / v) < 1e-4  # the bound on V the docs state, at every sample
    assert np.max(np.abs(auto.X - tight.X)) < 1e-4  # metres


def test_auto_hands_over_where_the_stiffness_test_fires_whatever_the_output_times():
    # DOPRI5 does not cut its steps at the output times, so up to the first firing of the
    # stiffness test its steps are the same at any output_step, and the C returns after
    # the step that fired it: RKC starts at that step's end (0.3089 s measured), not at
    # the next output time (0.35 s, 1.5 s), where a run whose output times are far apart
    # would spend its whole step budget on DOPRI5.
    sets = ["robots.count=12", "controller.alpha=2000", "simulation.duration=3", "simulation.method=auto"]
    runs = [_run([*sets, f"simulation.output_step={step}"]) for step in (0.05, 1.5)]
    first = runs[0].method_switch_times[0]
    assert runs[1].method_switch_times[0] == first
    assert 0.25 < first < 0.35 and all(abs(first / s - round(first / s)) > 1e-3 for s in (0.05, 1.5))


@pytest.mark.parametrize(("duration", "output_step"), [(1, 0.05), (2, 1.0)])
def test_auto_hands_over_nothing_at_the_end_of_a_run(duration, output_step):
    # No choice of the next interval's method is made at the last output time, where there
    # is no next interval: no hand-back to DOPRI5 at t = 0.999 s (2 s with output_step 1)
    # that integrates nothing.  paper-circle at
    # alpha = 7000 is stiff from 0.094 s to its end: one hand-over.
    sets = ["robots.count=12", "controller.alpha=7000", f"simulation.duration={duration}"]
    res = _run([*sets, f"simulation.output_step={output_step}", "simulation.method=auto"])
    assert res.method == "dopri5+rkc" and res.method_switches == 1
    assert 0.09 < res.method_switch_times[0] < 0.1


def test_rkc_trajectories_do_not_depend_on_the_thread_count():
    # as test_dopri5's: 1,000 robots, the parallel right-hand side on 2 threads against the serial one
    runs = []
    for sets in ([], ["simulation.threads=2", "simulation.parallel_from=1"]):
        sets = [*sets, "robots.count=1000", "region.radius=4.75", "simulation.duration=0.01", "simulation.method=rkc"]
        runs.append(_run(["simulation.threads=1", *sets, "simulation.list_radius=0.302"]))
    a, b = runs
    assert a.rhs_evaluations == b.rhs_evaluations and a.steps == b.steps and a.rebuilds == b.rebuilds > 0
    for name in ("X", "V", "H", "lyapunov"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize(
    ("method", "seed", "v_ref"),
    # V(2) of DOPRI5 runs at rtol 1e-10, atol 1e-13 (the same to 9 digits at 1e-8): 442.243832, 442.304994
    [("auto", 1, 442.243832), ("rkc", 1, 442.243832), ("dopri5", 1, 442.243832), ("dopri5", 0, 442.304994)],
)
def test_a_robot_reaching_the_boundary_of_a_stiff_3d_ball_is_passed_by_every_method(method, seed, v_ref):
    # 20 robots in examples/ball3d.toml, α = 5000, rtol 1e-4.  With seed 1 robot 10 reaches
    # the boundary near t = 0.96 s, where its region term (rate α k |∇f|², ~4.5e4 1/s)
    # switches on.  RKC's spectral radius from the step before does not see it: the next
    # stages overflow (an error of ~1e48), and the rule h·0.8/err^(1/3) alone would take the
    # step to 1e-18 s and the run "diverged" (auto too).  With seed 0 DOPRI5's own stages
    # overflow at t = 0.58 s ("non-finite error estimate").  A non-finite stage or error is
    # a rejected step and an RKC rejection cuts the step at most tenfold, so
    # every method passes, to the reference's V within the tolerance.
    res = sim.simulate(
        load_scenario(
            str(Path(__file__).resolve().parents[1] / "examples" / "ball3d.toml"),
            ["robots.count=20", f"robots.seed={seed}", "controller.alpha=5000", "simulation.duration=2",
             "simulation.rtol=1e-4", "simulation.atol=1e-7", f"simulation.method={method}"],
        ).setup()
    )  # fmt: skip
    assert res.status == sim.Status.OK, res.reason
    # at rtol 1e-4 within 2e-4 relative (measured: seed 1 auto 1.4e-5, rkc 1.6e-5, dopri5 8.0e-5; seed 0 dopri5 1.5e-5)
    assert abs(float(res.lyapunov[-1]) - v_ref) / v_ref < 2e-4


def test_rkc_off_the_compiled_backend_is_refused_naming_the_field():
    setup = load_scenario("paper-circle", ["robots.count=4", "simulation.method=rkc", "simulation.backend=numpy"]).setup()
    with pytest.raises(
        ValueError, match=r"simulation.method: 'rkc' runs on simulation.backend = 'compiled' only.*got backend 'numpy'"
    ):
        sim.simulate(setup)


def test_the_cli_names_the_method_and_its_hand_overs(tmp_path):
    out = tmp_path / "o"
    proc = subprocess.run(
        [sys.executable, "-m", "swarmshape", "simulate", "paper-circle", "--robots", "12", "--duration", "6",
         "--set", "controller.alpha=2000", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "result.json").read_text())
    assert m["method"] == "dopri5+rkc" and m["method_switches"] == len(m["method_switch_times"]) >= 3
    assert 0 < m["method_switch_times"][0] < m["method_switch_times"][1] < 6
    assert (
        f"(auto: dopri5+rkc, {m['method_switches']} hand-overs at t = " in proc.stdout
        and "neighbour list 0.375 m)" in proc.stdout
    )


def test_rkc_without_a_c_compiler_is_refused_and_auto_runs_scipys_dopri5(tmp_path, monkeypatch):
    monkeypatch.setenv("SWARMSHAPE_CACHE", str(tmp_path))  # nothing compiled to reuse
    monkeypatch.setenv("PATH", "/nonexistent")
    monkeypatch.delenv("CC", raising=False)
    sets = ["robots.count=4", "simulation.duration=0.1"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no C compiler found", said once per process
        with pytest.raises(ValueError, match=r"simulation.method: 'rkc' needs the compiled backend .*no C compiler"):
            sim.simulate(load_scenario("paper-circle", [*sets, "simulation.method=rkc"]).setup())
        res = sim.simulate(load_scenario("paper-circle", sets).setup())
    assert res.status == sim.Status.OK and res.method == "dopri5-scipy"
