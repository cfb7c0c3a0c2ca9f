"""A run's record: the saved samples, how the run ended, and the metrics derived from them.

:class:`Result` is what :func:`sim.simulate` returns; :meth:`Result.metrics` gives the keys
of ``result.json``, and :meth:`Result.save` writes a run's files (:mod:`sim.output`).
:func:`sample_series` evaluates the per-sample fields (:data:`SAMPLE_SERIES`) in batches,
:func:`sample_metrics` those of one state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from swarmshape.symbolic import Controller, Gains
from swarmshape.symbolic.files import finite_or_none

from swarmshape import codegen

from .certified import Certificate
from .diagnose import RunWarning
from .neighbours import both_orders, min_pair_distance, pairs_within
from .setup import FieldError
from .state import Status

#: The Result fields with one value per saved sample, and the key of sample_metrics for each.
SAMPLE_SERIES = {
    "lyapunov": "V",
    "vdot": "Vdot",
    "force_sum": "force_sum",
    "min_distance": "min_distance",
    "fraction_inside": "fraction_inside",
    "max_violation": "max_violation",
}


@dataclass(kw_only=True)
class Result:
    """A run: the saved samples, how it ended, and the derived metrics.

    S samples of N robots in n dimensions with p parameters.

    Raises
    ------
    FieldError
        An array whose shape does not match ``times`` and ``X`` (naming the field, the
        expected shape and the given one), or a status outside :class:`Status`.
    """

    name: str
    status: Status
    reason: str
    t_end: float
    times: np.ndarray  # (S,)
    X: np.ndarray  # (S, N, n)
    V: np.ndarray  # (S, N, n)
    H: np.ndarray  # (S, N, p)
    lyapunov: np.ndarray  # V (23) at the samples
    vdot: np.ndarray  # closed form (29) at the samples
    force_sum: np.ndarray  # ‖Σ_i Δρ_i‖ at the samples
    min_distance: np.ndarray  # smallest pair distance at the samples
    fraction_inside: np.ndarray
    max_violation: np.ndarray  # max over robots and objectives of f_l
    placement_spacing: float
    rhs_evaluations: int
    steps: int
    rebuilds: int
    integration_wall_s: float
    list_radius: float | None = None  # the neighbour list's radius the run used (Settings.list_radius), m
    threads: int | None = None  # threads the whole-step C was given (Settings.threads); None: a step in Python
    sample_evaluations: np.ndarray | None = field(default=None, repr=False)  # RHS evaluations so far at each sample
    total_wall_s: float = 0.0
    controller: Controller | None = field(default=None, repr=False)
    gains: Gains | None = field(default=None, repr=False)
    stiff_restarts: int = 0  # times DOPRI5's stiffness test fired and the run went on
    steps_below_floor: int = 0  # step attempts below min_step (sim.state.FLOOR_ATTEMPTS in a row stop the run)
    vdot_integral: np.ndarray | None = None  # ∫₀ᵗ V̇ (29) dt integrated with the state, if asked for
    method: str = "dopri5"
    method_switches: int = 0  # "auto" below AUTO_MULTIRATE robots: hand-overs between DOPRI5 and RKC (sim.rkc)
    method_switch_times: tuple[float, ...] = ()  # the times those hand-overs restarted the run from (s)
    refined_robot_evaluations: int = 0  # multirate: robot evaluations in refinements (N of them = one full)
    warnings: tuple[RunWarning, ...] = ()  # what the samples say beyond the status (sim.diagnose)
    certified: Certificate | None = None  # what V(t) ≤ V(0) certifies, beside what the run reached (sim.certified)
    scenario_table: dict | None = field(default=None, repr=False)  # the scenario's table, recorded in result.json
    # a SIGINT came after the run's last step, while its metrics were computed: the run is
    # whole (its status stands), and `swarmshape simulate` writes it and exits 130
    interrupted_at_end: bool = field(default=False, repr=False, compare=False)
    # the signal that interrupted the run (status interrupted) or came after its last step: SIGINT 2, SIGTERM 15
    interrupt_signal: int | None = field(default=None, repr=False, compare=False)
    sampled: SampledRecord | None = field(default=None, repr=False)  # sampled control's record (sim.sampled); None: continuous

    def __post_init__(self) -> None:
        try:
            self.status = Status(self.status)
        except ValueError:
            raise FieldError(f"status: expected one of {', '.join(Status)}, got {self.status!r}") from None
        S = _expect_shape("times", self.times, "(S,)", 1)[0]
        _, N, n = _expect_shape("X", self.X, f"(S, N, n) with S = {S}", 3, S)
        _expect_shape("V", self.V, f"(S, N, n) = {(S, N, n)}", 3, S, N, n)
        _expect_shape("H", self.H, f"(S, N, p) with S, N = {S}, {N}", 3, S, N)
        for name in (*SAMPLE_SERIES, *(["vdot_integral"] if self.vdot_integral is not None else [])):
            _expect_shape(name, getattr(self, name), f"(S,) = ({S},)", 1, S)

    def save(self, out_dir: str | Path, animate: bool = False) -> list[Path]:
        """Write what ``swarmshape simulate`` writes into ``out_dir``: ``trajectory.npz``, ``snapshots.png``,
        ``lyapunov.png`` (and ``animation.gif``), ``result.json`` last (:func:`sim.output.write_outputs`)."""
        from .output import write_outputs

        return write_outputs(self, Path(out_dir), animate=animate, scenario_raw=self.scenario_table)

    def _repr_html_(self) -> str:
        from .output import result_html

        return result_html(self)

    def __repr__(self) -> str:
        S = len(self.times)
        robots = self.X.shape[1] if S else 0
        return f"Result(name={self.name!r}, status={str(self.status)!r}, robots={robots}, samples={S}, t_end={self.t_end:g})"

    def metrics(self) -> dict[str, object]:
        """The keys of ``result.json`` (see the README); a non-finite value is None.

        A sampled run (:mod:`sim.sampled`) adds ``control`` ("sampled"), ``saturated_share`` and
        ``sampled`` (:meth:`SampledRecord.as_dict`); a continuous run's keys are those it always had.
        """
        m = self._metrics()
        if self.sampled is not None:
            m.update(control="sampled", saturated_share=self.sampled.saturated_share, sampled=self.sampled.as_dict())
        return finite_or_none(m)

    def _metrics(self) -> dict[str, object]:
        S = len(self.times)
        last = S - 1
        xo_dot = self.controller.path.at(float(self.times[last]))[1] if S else None
        vel_err = float(np.max(np.linalg.norm(self.V[last] - xo_dot, axis=1))) if S else float("nan")
        incr = np.diff(self.lyapunov) / np.maximum(np.abs(self.lyapunov[:-1]), 1e-300) if S > 1 else np.zeros(0)
        names = [str(p) for p in self.controller.model.parameters] if self.controller else []
        return {
            "scenario": self.name,
            "robots": int(self.X.shape[1]) if S else 0,
            "duration": float(self.times[-1] - self.times[0]) if S else 0.0,
            "status": self.status,
            "reason": self.reason,
            "t_end": self.t_end,
            "max_region_violation": float(self.max_violation[last]) if S else None,
            "fraction_inside": float(self.fraction_inside[last]) if S else None,
            "min_pair_distance": float(self.min_distance[last]) if S else None,
            "min_pair_distance_over_time": float(np.min(self.min_distance)) if S else None,
            "initial_spacing": self.placement_spacing,
            "max_velocity_error": vel_err,
            "lyapunov_initial": float(self.lyapunov[0]) if S else None,
            "lyapunov_final": float(self.lyapunov[last]) if S else None,
            "lyapunov_max_increase": float(max(0.0, np.max(incr))) if incr.size else 0.0,
            "max_force_sum": float(np.max(self.force_sum)) if S else None,
            "theta_hat_mean": dict(zip(names, np.mean(self.H[last], axis=0).tolist())) if S else {},
            "rhs_evaluations": self.rhs_evaluations,
            "method": self.method,
            "method_switches": self.method_switches,
            "method_switch_times": list(self.method_switch_times),
            "refined_robot_evaluations": self.refined_robot_evaluations,
            "steps": self.steps,
            "neighbour_rebuilds": self.rebuilds,
            "neighbour_list_radius": self.list_radius,
            "threads": self.threads,
            "stiffness_warnings": self.stiff_restarts,
            "steps_below_floor": self.steps_below_floor,
            "integration_wall_s": self.integration_wall_s,
            "total_wall_s": self.total_wall_s,
            "warnings": [w.as_dict() for w in self.warnings],
            "certified": self.certified.as_dict() if self.certified is not None else None,
        }


@dataclass(kw_only=True)
class SampledRecord:
    """What a sampled run (:mod:`sim.sampled`) saw at each control sample, and per robot.

    S control samples, N robots, p parameters; ``times`` are the samples t_k = k / rate.
    """

    rate: float  # Hz
    slots: int  # K, the neighbour slots
    delay: float  # the neighbours' data age, s
    max_force: float | tuple[float, ...] | None
    parameters: tuple[str, ...]
    times: np.ndarray  # (S,)
    u_requested: np.ndarray  # (S,) max_i ‖u_i‖ the controller asked for, N
    u_applied: np.ndarray  # (S,) max_i ‖u_i‖ after the saturation, N
    saturated: np.ndarray  # (S,) robots saturated
    overflowed: np.ndarray  # (S,) robots with more candidates within r_N than slots
    candidates: np.ndarray  # (S,) the most candidates one robot had
    theta_min: np.ndarray  # (S, p) min over robots of the updated θ̂
    theta_max: np.ndarray  # (S, p)
    lyapunov: np.ndarray  # (S,) V (23) at the sample, over the pairs the controller used
    robot_saturated: np.ndarray  # (N,) samples each robot was saturated at

    @classmethod
    def empty(cls, *, samples: int, robots: int, parameters: tuple[str, ...], **given) -> SampledRecord:
        """A record with room for ``samples`` samples (:meth:`trim` keeps those noted)."""
        S, p = samples, len(parameters)
        counts = {k: np.zeros(S, dtype=np.int64) for k in ("saturated", "overflowed", "candidates")}
        return cls(
            **given, parameters=parameters, times=np.zeros(S), u_requested=np.zeros(S), u_applied=np.zeros(S), **counts,
            theta_min=np.zeros((S, p)), theta_max=np.zeros((S, p)), lyapunov=np.zeros(S),
            robot_saturated=np.zeros(robots, dtype=np.int64),
        )  # fmt: skip

    @property
    def period(self) -> float:
        return 1.0 / self.rate

    def note(self, k: int, t: float, c: dict) -> None:
        """Sample k at time t from the controller's outputs ``c`` (:meth:`sim.sampled._SampledLoop.control`)."""
        if k >= self.times.size:  # a sample the rounding of the duration added
            self.trim(self.times.size, grow=k + 1)
        self.times[k] = t
        self.u_requested[k], self.u_applied[k] = np.max(c["norms"][0]), np.max(c["norms"][1])
        self.saturated[k] = np.count_nonzero(c["saturated"])
        self.robot_saturated += c["saturated"]
        self.overflowed[k], self.candidates[k] = c["over"], c["most"]
        self.theta_min[k], self.theta_max[k] = np.min(c["H"], axis=0), np.max(c["H"], axis=0)
        self.lyapunov[k] = c["V"]

    def trim(self, count: int, grow: int | None = None) -> None:
        """Keep the first ``count`` samples (or make room for ``grow``)."""
        for name in ("times", "u_requested", "u_applied", "saturated", "overflowed", "candidates", "theta_min",
                     "theta_max", "lyapunov"):  # fmt: skip
            a = getattr(self, name)
            if grow is None:
                setattr(self, name, a[:count])
            else:
                setattr(self, name, np.concatenate([a, np.zeros((grow - a.shape[0], *a.shape[1:]), dtype=a.dtype)]))

    @property
    def saturated_share(self) -> float:
        """The share of robot-time u was saturated (samples × robots)."""
        total = self.times.size * self.robot_saturated.size
        return float(np.sum(self.saturated) / total) if total else 0.0

    def as_dict(self) -> dict[str, object]:
        """The record's summary, as ``result.json`` holds it (the per-sample series: :meth:`arrays`)."""
        hit = np.flatnonzero(self.saturated > 0)
        force = None if self.max_force is None else np.atleast_1d(np.asarray(self.max_force, dtype=float)).tolist()
        S = self.times.size
        return {
            "rate": self.rate, "period": self.period, "slots": self.slots, "neighbour_delay": self.delay,
            "max_force": force, "samples": S, "saturated_share": self.saturated_share,
            "saturated_samples": int(hit.size), "saturated_until": float(self.times[hit[-1]] + self.period) if hit.size else None,
            "max_u_requested": float(np.max(self.u_requested)) if S else None,
            "max_u_applied": float(np.max(self.u_applied)) if S else None,
            "overflowed_samples": int(np.count_nonzero(self.overflowed)), "most_candidates": int(np.max(self.candidates)) if S else 0,
            "theta_hat_min": dict(zip(self.parameters, np.min(self.theta_min, axis=0).tolist())) if S else {},
            "theta_hat_max": dict(zip(self.parameters, np.max(self.theta_max, axis=0).tolist())) if S else {},
            "lyapunov_first": float(self.lyapunov[0]) if S else None, "lyapunov_last": float(self.lyapunov[-1]) if S else None,
            "robot_saturated_samples": self.robot_saturated.tolist(),
        }  # fmt: skip

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-sample series, as ``trajectory.npz`` holds them (``sampled_`` before each name)."""
        names = ("times", "u_requested", "u_applied", "saturated", "overflowed", "candidates", "theta_min", "theta_max",
                 "lyapunov", "robot_saturated")  # fmt: skip
        return {f"sampled_{k}": getattr(self, k) for k in names}


def _expect_shape(name: str, value: object, expected: str, ndim: int, *leading: int) -> tuple[int, ...]:
    """The shape of ``value``, refused unless it has ``ndim`` axes that start with ``leading``."""
    shape = np.shape(value)
    if len(shape) != ndim or shape[: len(leading)] != leading:
        raise FieldError(f"{name}: expected shape {expected}, got {shape}")
    return shape


#: Robots (samples × swarm) per batched evaluation of the metrics: one call for many samples (on the
#: compiled backend one C loop, ss_robot_batch; one sample at a time, 401 samples of 100 robots take 802 CasADi calls, 0.62 s),
#: in batches that keep the outputs small.
SERIES_ROBOTS = 1 << 16


def sample_series(backend: codegen.Backend, swarm: codegen.Swarm, gains: Gains, times, X, V, H) -> dict[str, np.ndarray]:
    """The per-sample fields of a Result (:data:`SAMPLE_SERIES`) and ``max_s``: :func:`sample_metrics` at each sample."""
    keys = {**SAMPLE_SERIES, "max_s": "max_s"}  # and max_i ‖s_i‖, for sim.certified
    series = {name: np.zeros(len(times)) for name in keys}
    per = max(1, SERIES_ROBOTS // max(X.shape[1], 1))
    for a in range(0, len(times), per):
        b = min(len(times), a + per)
        m = _metrics(backend, swarm, gains, np.asarray(times[a:b], dtype=float), X[a:b], V[a:b], H[a:b])
        for name, key in keys.items():
            series[name][a:b] = m[key]
    return series


def sample_metrics(backend: codegen.Backend, swarm: codegen.Swarm, gains: Gains, t: float, X, V, H) -> dict[str, float]:
    """V (23), closed-form V̇ (29), ‖Σ Δρ_i‖, spacing and region membership at one state.

    The pair list is every ordered pair closer than r (the only pairs that interact);
    V's pair part is ½ γ k_p Σ_i Σ_j Q_ij over ordered pairs, i.e. each pair once.
    """
    m = _metrics(backend, swarm, gains, np.array([t], dtype=float), X[None], V[None], H[None])
    return {k: float(v[0]) for k, v in m.items()}


def _metrics(backend: codegen.Backend, swarm: codegen.Swarm, gains: Gains, times, X, V, H) -> dict[str, np.ndarray]:
    """:func:`sample_metrics` of K states at once (X, V, H: K × N × ·), in one batched evaluation.

    The K swarms are stacked into one of K N robots with each sample's pairs among its own
    robots, so a state's sums are over the same terms in the same order as one at a time.
    """
    K, N, n = X.shape
    pairs = [both_orders(pairs_within(X[k], gains.r)) for k in range(K)]
    ends = np.cumsum([0, *(len(pi) for pi, _ in pairs)])
    offset = [k * N for k in range(K)]
    pi = np.concatenate([p[0] + o for p, o in zip(pairs, offset)]).astype(np.int64)
    pj = np.concatenate([p[1] + o for p, o in zip(pairs, offset)]).astype(np.int64)
    stacked = codegen.Swarm(np.tile(swarm.alpha, K), np.tile(swarm.theta, (K, 1)))
    flat = (X.reshape(K * N, n), V.reshape(K * N, n), H.reshape(K * N, H.shape[2]))
    out = backend.all_terms(np.repeat(times, N), *flat, pi, pj, stacked)
    f = out["f"].reshape(K, N, -1)
    rho = out["rho"].reshape(K, N, n)
    Vr, Vd, Q = out["V"].reshape(K, N), out["Vdot"].reshape(K, N), out["pair_Q"]
    half = 0.5 * gains.gamma * gains.kp
    # where an f_l is not defined at a robot (log(x1 + 2) at x1 < -2), max(0, f_l) reads
    # NaN as 0 (C's fmax), so V and V-dot would come out finite and wrong: they are NaN
    undefined = np.where(np.all(np.isfinite(f), axis=(1, 2)), 0.0, np.nan)
    return {
        "V": np.array([np.sum(Vr[k]) + half * np.sum(Q[ends[k] : ends[k + 1]]) for k in range(K)]) + undefined,
        "Vdot": np.array([np.sum(Vd[k]) for k in range(K)]) + undefined,
        "force_sum": np.array([np.linalg.norm(np.sum(rho[k], axis=0)) for k in range(K)]),
        "min_distance": np.array([min_pair_distance(X[k]) for k in range(K)]),
        "fraction_inside": np.mean(np.all(f <= 0, axis=2), axis=1),
        "max_violation": np.max(f, axis=(1, 2)),
        "max_s": np.max(np.linalg.norm(out["s"].reshape(K, N, n), axis=2), axis=1),
    }
