"""The exported C controller driving a swarm in MuJoCo (module docstring of the package).

:func:`build_controller` exports a scenario's controller, builds it as the export's shared
library and the swarm loop ``swarm_step.c`` beside it, and loads both; :func:`mjcf` writes the MuJoCo model
of the swarm; :func:`run` samples the controller every 1/rate and steps the physics between
samples with u held.
"""

from __future__ import annotations

import ctypes
import math
import os
import re
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import sympy as sp
from scipy.spatial import cKDTree
from swarmshape.sim.setup import initial_state
from swarmshape.symbolic.errors import SwarmshapeError

import mujoco
from swarmshape.scenario import Scenario

HERE = Path(__file__).resolve().parent
#: The largest physics step, s: the sampling period is split into equal steps no longer than this.
MAX_PHYSICS_STEP = 1e-4
_RATE = re.compile(r"#define SS_NEEDED_RATE_HZ (\S+)")
_DOUBLE = ctypes.POINTER(ctypes.c_double)
_INT = ctypes.POINTER(ctypes.c_int)
_LONG = ctypes.POINTER(ctypes.c_longlong)


class HarnessError(SwarmshapeError, ValueError):
    """A scenario or option the harness cannot run; the message names the field."""


@dataclass(frozen=True)
class Plant:
    """The robot model (1) at the true parameters, as MuJoCo builds it: a point mass on slide joints.

    Attributes
    ----------
    mass
        M = mass · I, kg.
    damping
        D = diag(damping), N s/m: each slide joint's damping.
    gravity
        MuJoCo's gravity, m/s² (3 components), from g = −mass · gravity on the robot's axes.
    """

    mass: float
    damping: tuple[float, ...]
    gravity: tuple[float, float, float]


def plant(sc: Scenario) -> Plant:
    """The scenario's model at its true parameters as a :class:`Plant`.

    Raises
    ------
    HarnessError
        The model is not M = m I, C = 0, D constant diagonal, g constant: a point mass on slide joints
        cannot be it (``robots.model``).
    """
    model, n = sc.model, sc.dimension
    true = dict(zip(model.parameters, model.true_values))
    M, C, D, g = (sp.Matrix(getattr(model, k)).xreplace(true) for k in ("M", "C", "D", "g"))
    constant = all(not m.free_symbols for m in (M, C, D, g))
    if constant:
        M, C, D, g = (np.array(m.tolist(), dtype=float) for m in (M, C, D, g))
        mass = float(M[0, 0])
    if not constant or not np.array_equal(M, mass * np.eye(n)) or np.any(C) or np.any(D - np.diag(np.diag(D))) or mass <= 0:
        raise HarnessError(
            f"robots.model: expected M = m I, C = 0, D diagonal and g constant at the true parameters "
            f"(a point mass on slide joints), got the model {model.name!r}"
        )
    gravity = np.zeros(3)
    gravity[:n] = -g[:, 0] / mass
    return Plant(mass, tuple(float(b) for b in np.diag(D)), (float(gravity[0]), float(gravity[1]), float(gravity[2])))


def mjcf(sc: Scenario, count: int, timestep: float, radius: float | None = None) -> str:
    """The MuJoCo model (MJCF) of ``count`` robots of ``sc``.

    Each robot is a sphere of radius ``radius`` (default r/4: two touch only closer than r/2,
    in a real collision) on n slide joints along the world axes, with the true mass and each
    axis's damping, a ``motor`` actuator per joint (gear 1; ctrlrange ±max_force when the
    scenario gives one) and contacts on.  Gravity is MuJoCo's own, from the model's g.
    """
    p, n = plant(sc), sc.dimension
    radius = sc.gains.r / 4 if radius is None else radius
    limit = sc.loop.max_force
    limit = (limit,) if isinstance(limit, (int, float)) else limit  # one number: the norm's limit, each axis within it
    limits = None if limit is None else (tuple(limit) * n if len(limit) == 1 else tuple(limit))
    bodies, motors = [], []
    for i in range(count):
        joints = "".join(
            f'<joint name="r{i}x{k}" type="slide" axis="{" ".join("1" if a == k else "0" for a in range(3))}" '
            f'damping="{p.damping[k]!r}"/>'
            for k in range(n)
        )
        bodies.append(f'<body name="r{i}">{joints}<geom type="sphere" size="{radius!r}" mass="{p.mass!r}"/></body>')
        for k in range(n):
            rng = "" if limits is None else f' ctrllimited="true" ctrlrange="{-limits[k]!r} {limits[k]!r}"'
            motors.append(f'<motor joint="r{i}x{k}" gear="1"{rng}/>')
    gravity = " ".join(repr(c) for c in p.gravity)
    return (
        f'<mujoco model="swarm"><option timestep="{timestep!r}" gravity="{gravity}"/>'
        f"<worldbody>{''.join(bodies)}</worldbody><actuator>{''.join(motors)}</actuator></mujoco>"
    )


@dataclass
class Controller:
    """The exported controller's shared library and the swarm loop built on it.

    Attributes
    ----------
    library
        ``libswarm_loop.so`` loaded (``swarm_step``).
    export
        The export's ``libswarmshape_controller.so`` loaded by its path (``swarmshape_step``).
    rate
        The rate the exported header asks for, Hz.
    slots
        K, the neighbour slots of the export.
    directory
        Where the export and the libraries are.
    """

    library: ctypes.CDLL
    export: ctypes.CDLL
    rate: float
    slots: int
    directory: Path

    def sampler(self, X, V, H, alpha, U, codes, saturated):
        """A function ``(t, dt, start, index) -> failures`` running ``swarm_step`` on these arrays
        (updated in place: H, U, codes, saturated); ``failures`` counts the negative codes.  The
        arrays are C-contiguous and kept by the caller; their pointers are taken once."""
        lib, N, n = self.library, X.shape[0], X.shape[1]
        step = ctypes.cast(self.export.swarmshape_step, ctypes.c_void_p)
        fixed = [a.ctypes.data_as(_DOUBLE) for a in (X, V, H, alpha)]
        outs = [U.ctypes.data_as(_DOUBLE), codes.ctypes.data_as(_INT), saturated.ctypes.data_as(_INT)]
        scratch = np.empty((2, N, n))  # a robot has at most N - 1 neighbours
        rows = [scratch[0].ctypes.data_as(_DOUBLE), scratch[1].ctypes.data_as(_DOUBLE)]

        def sample(t: float, dt: float, start: np.ndarray, index: np.ndarray) -> int:
            return lib.swarm_step(step, N, t, dt, *fixed, start.ctypes.data_as(_LONG), index.ctypes.data_as(_LONG), *rows, *outs)

        return sample

    def shares(self, t: float, X, V, H, alpha, start, index) -> tuple[np.ndarray, np.ndarray]:
        """Every robot's ``swarmshape_lyapunov_share`` at ``t`` (the part of its share of V (23)
        it can compute) and the codes, from the same neighbour list as the step."""
        N, n = X.shape
        share = ctypes.cast(self.export.swarmshape_lyapunov_share, ctypes.c_void_p)
        scratch, out, codes = np.empty((2, N, n)), np.zeros(N), np.zeros(N, dtype=np.intc)
        arrays = [np.ascontiguousarray(a, dtype=float) for a in (X, V, H, alpha)]
        self.library.swarm_share(
            share, N, t, *(a.ctypes.data_as(_DOUBLE) for a in arrays), start.ctypes.data_as(_LONG),
            index.ctypes.data_as(_LONG), scratch[0].ctypes.data_as(_DOUBLE), scratch[1].ctypes.data_as(_DOUBLE),
            out.ctypes.data_as(_DOUBLE), codes.ctypes.data_as(_INT),
        )  # fmt: skip
        return out, codes


def _built(cmd: list[str], what: str) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        lines = (done.stderr or done.stdout).strip().splitlines() or ["(no message)"]
        raise HarnessError(f"build: {what} failed: {lines[0]}")


def build_controller(sc: Scenario, directory: Path, compiler: str | None = None) -> Controller:
    """Export ``sc``'s controller into ``directory`` (``Scenario.codegen``, K and the limits from the
    scenario's loop), build the export's shared library with its Makefile (``make
    libswarmshape_controller.so``) and ``swarm_step.c``, and load both (each by its path: two
    exports in one process stay apart).

    Raises
    ------
    HarnessError
        No ``make`` or no C compiler, or a build failed (its first error line).
    """
    directory = Path(directory).resolve()
    sc.codegen(directory)
    header = (directory / "swarmshape_controller.h").read_text(encoding="utf-8")
    rate = float(_RATE.search(header).group(1))
    slots = int(re.search(r"#define SS_MAX_NEIGHBOURS (\d+)", header).group(1))
    cc = compiler or os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    make = shutil.which("make")
    if cc is None or make is None:
        raise HarnessError(f"build: expected make and a C compiler (gcc, cc or CC) on PATH, got make {make}, compiler {cc}")
    _built([make, "-s", "-C", str(directory), f"CC={cc}", "libswarmshape_controller.so"], "make libswarmshape_controller.so")
    loop = directory / "libswarm_loop.so"
    _built(
        [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-shared", "-fPIC", f"-I{directory}", "-o", str(loop),
         str(HERE / "swarm_step.c")],
        "compiling swarm_step.c",
    )  # fmt: skip
    export = ctypes.CDLL(os.fspath(directory / "libswarmshape_controller.so"))
    library = ctypes.CDLL(os.fspath(loop))
    library.swarm_step.restype = ctypes.c_int
    library.swarm_share.restype = ctypes.c_int
    library.swarm_share.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, *[_DOUBLE] * 4, _LONG, _LONG, _DOUBLE, _DOUBLE, _DOUBLE, _INT]  # fmt: skip
    library.swarm_step.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_double, *[_DOUBLE] * 4, _LONG, _LONG, _DOUBLE, _DOUBLE, _DOUBLE, _INT, _INT]  # fmt: skip
    return Controller(library, export, rate, slots, directory)


def neighbour_csr(X: np.ndarray, rN: float) -> tuple[np.ndarray, np.ndarray]:
    """Every robot's neighbours within r_N as a CSR list (start of each row, neighbour indices)."""
    pairs = cKDTree(X).query_pairs(rN, output_type="ndarray")
    rows = np.concatenate([pairs[:, 0], pairs[:, 1]])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.argsort(rows)
    start = np.zeros(X.shape[0] + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=X.shape[0]), out=start[1:])
    return start, cols[order].astype(np.int64)


@dataclass
class MujocoRun:
    """A MuJoCo run: the swarm at the output times and what the controller returned at every sample.

    Attributes
    ----------
    times, X, V, H
        Output times (s) and positions, velocities and estimates there: (S,), (S, N, n), (S, N, n), (S, N, p).
    lyapunov
        At the output times, the robots' ``swarmshape_lyapunov_share`` summed: what the swarm can
        monitor of V (23) (without the estimation errors' terms), (S,).
    rate, physics_step, samples
        The control rate (Hz), the physics step (s) and the control samples taken.
    codes
        How many robot-samples returned each code (``{code: count}``: 0, 1 = more neighbours
        than slots, the K nearest used; < 0 = no u).
    saturated
        Robot-samples with u saturated to max_force; ``saturated_robots``: robots saturated at least once.
    estimate_low, estimate_high
        The smallest and largest θ̂_k over the robots after every sample, (samples, p).
    u_finite, max_force_seen
        Every robot's u finite at every sample; the largest ‖u‖ applied, N.
    most_neighbours
        The most robots within r_N of one robot at a sample.
    status, reason
        ``"ok"``, or ``"diverged"`` when the state left the finite numbers (and where).
    """

    times: np.ndarray
    X: np.ndarray
    V: np.ndarray
    H: np.ndarray
    lyapunov: np.ndarray
    rate: float
    physics_step: float
    samples: int
    codes: dict[int, int]
    saturated: int
    saturated_robots: int
    estimate_low: np.ndarray
    estimate_high: np.ndarray
    u_finite: bool
    max_force_seen: float
    most_neighbours: int
    wall_s: float
    status: str = "ok"
    reason: str = ""
    parameters: tuple[str, ...] = field(default=())

    def summary(self) -> str:
        """One line: status, samples at the rate, codes, saturation, neighbours, wall time."""
        codes = ", ".join(f"{k}: {v}" for k, v in sorted(self.codes.items()))
        return (
            f"{self.status}: {self.samples} samples at {self.rate:g} Hz (physics step {self.physics_step:.3g} s) to "
            f"t = {self.times[-1]:g} s; codes {{{codes}}}; saturated {self.saturated} robot-samples "
            f"({self.saturated_robots} robots), max |u| {self.max_force_seen:.4g} N; at most {self.most_neighbours} "
            f"neighbours within r_N; wall {self.wall_s:.1f} s{'; ' + self.reason if self.reason else ''}"
        )


class _Tally:
    """What the controller returned, sample by sample (:class:`MujocoRun`'s counters)."""

    def __init__(self, samples: int, N: int, p: int) -> None:
        self.codes: dict[int, int] = {}
        self.saturated, self.ever = 0, np.zeros(N, dtype=bool)
        self.low, self.high = np.full((samples, p), np.nan), np.full((samples, p), np.nan)
        self.finite, self.max_u, self.most = True, 0.0, 0

    def add(self, k: int, H, U, codes, saturated, start) -> None:
        if codes.min() == codes.max():
            self.codes[int(codes[0])] = self.codes.get(int(codes[0]), 0) + codes.size
        else:
            for c, m in zip(*np.unique(codes, return_counts=True)):
                self.codes[int(c)] = self.codes.get(int(c), 0) + int(m)
        self.saturated += int(np.count_nonzero(saturated))
        self.ever |= saturated != 0
        self.low[k], self.high[k] = H.min(axis=0), H.max(axis=0)
        largest = float(np.sqrt(np.max(np.einsum("ij,ij->i", U, U))))
        self.finite &= math.isfinite(largest)
        self.max_u = max(self.max_u, largest)
        self.most = max(self.most, int(np.max(start[1:] - start[:-1])))


def run(
    sc: Scenario,
    build_dir: Path,
    *,
    duration: float | None = None,
    rate: float | None = None,
    output_step: float | None = None,
    max_physics_step: float = MAX_PHYSICS_STEP,
) -> MujocoRun:
    """Run ``sc``'s swarm in MuJoCo with its exported controller sampled at ``rate``.

    Parameters
    ----------
    sc
        The scenario (its robots, start, model, gains, [controller] loop and [robots] bounds).
    build_dir
        Where the controller is exported and built.
    duration
        Simulated time, s (default the scenario's).
    rate
        The control rate, Hz: default ``[controller] rate``, else the exported header's.
    output_step
        Time between saved states, s (default the scenario's ``simulation.output_step``).
    max_physics_step
        The longest physics step, s: each sampling period is split into equal steps no longer.

    Returns
    -------
    MujocoRun
        The saved states and the controller's codes, saturation and θ̂ range at every sample.

    Raises
    ------
    HarnessError
        A model a point mass cannot be (:func:`plant`), ``neighbour_delay`` other than 0, a
        rate or duration that is not a positive finite number, a failed build.
    """
    if sc.loop.neighbour_delay:
        raise HarnessError(
            f"controller.neighbour_delay: expected 0 (the harness passes current data), got {sc.loop.neighbour_delay!r}"
        )
    duration = float(sc.duration if duration is None else duration)
    for key, value in (("--rate", rate), ("--duration", duration), ("--output-step", output_step)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise HarnessError(f"{key}: expected a positive finite number, got {value!r}")
    ctrl = build_controller(sc, build_dir)
    rate = float(rate if rate is not None else sc.loop.rate or ctrl.rate)
    period = 1.0 / rate
    substeps = math.ceil(period / max_physics_step * (1 - 1e-12))
    samples = max(1, round(duration * rate))
    every = max(1, round((output_step or sc.settings.output_step) * rate))
    X0, V0, H, _ = initial_state(sc.setup())
    N, n, p = X0.shape[0], X0.shape[1], H.shape[1]
    model = mujoco.MjModel.from_xml_string(mjcf(sc, N, period / substeps))
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = X0.ravel(), V0.ravel()
    X, V, H = np.empty((N, n)), np.empty((N, n)), np.ascontiguousarray(H, dtype=float)
    alpha = np.ascontiguousarray(sc.alpha, dtype=float)
    U, codes, sat = np.zeros((N, n)), np.zeros(N, dtype=np.intc), np.zeros(N, dtype=np.intc)
    sample = ctrl.sampler(X, V, H, alpha, U, codes, sat)
    tally, saved = _Tally(samples, N, p), []
    wall0 = time.perf_counter()
    said: list[str] = []  # MuJoCo's warnings (a huge ctrl, a bad state it resets), instead of MUJOCO_LOG.TXT
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(said.append)
    try:
        k, status, reason = _loop(
            model, data, sample, tally, saved, said, X, V, H, U, codes, sat, samples, substeps, period, every, sc.gains.rN
        )
    finally:
        mujoco.set_mju_user_warning(previous)
    times, Xs, Vs, Hs = (np.array(a) for a in zip(*saved))
    lyapunov = np.array(
        [float(np.sum(ctrl.shares(t, x, v, h, alpha, *neighbour_csr(x, sc.gains.rN))[0])) for t, x, v, h in saved]
    )
    return MujocoRun(
        times=times, X=Xs, V=Vs, H=Hs, lyapunov=lyapunov, rate=rate, physics_step=period / substeps, samples=k,
        codes=tally.codes, saturated=tally.saturated, saturated_robots=int(np.count_nonzero(tally.ever)),
        estimate_low=tally.low[:k], estimate_high=tally.high[:k], u_finite=tally.finite, max_force_seen=tally.max_u,
        most_neighbours=tally.most, wall_s=time.perf_counter() - wall0, status=status,
        reason=reason, parameters=tuple(str(s) for s in sc.model.parameters),
    )  # fmt: skip


def _loop(model, data, sample, tally, saved, said, X, V, H, U, codes, sat, samples, substeps, period, every, rN):
    """The sample loop of :func:`run`: (samples taken, status, reason)."""
    N, n = X.shape
    status, reason = "ok", ""
    for k in range(samples + 1):
        X[:], V[:] = data.qpos.reshape(N, n), data.qvel.reshape(N, n)
        if k % every == 0 or k == samples:
            saved.append((k * period, X.copy(), V.copy(), H.copy()))
        if k == samples:
            break
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(V))):
            status, reason = "diverged", f"the state left the finite numbers at t = {k * period:.6g} s"
            break
        start, index = neighbour_csr(X, rN)
        sample(k * period, period, start, index)
        U[codes < 0] = 0.0  # a robot without u pushes nothing until its next sample
        tally.add(k, H, U, codes, sat, start)
        data.ctrl[:] = U.ravel()
        mujoco.mj_step(model, data, nstep=substeps)
        if said:
            status, reason = "diverged", f"MuJoCo at t = {(k + 1) * period:.6g} s: {said[0]}"
            k += 1
            break
    return k, status, reason
