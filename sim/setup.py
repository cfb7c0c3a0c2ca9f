"""What a run is given: the design, the swarm and the integration settings.

:class:`Setup` (``Scenario.setup()`` builds one) holds the controller, the gains, the
robots' count, start and estimates, and the :class:`Settings` of the scenario's
``[simulation]`` table; :func:`initial_state` places the swarm; :func:`list_radius` is the
neighbour list's radius a run uses.  α_i of (13) has one source, ``gains.alpha``
(:func:`alpha_values`, :func:`check_same_alpha`).  A field that does not fit the rest is a
:class:`FieldError` naming it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from swarmshape.symbolic import Controller, Gains, SwarmshapeError

from .collapse import DEFAULT_MIN_STEP
from .dopri5 import PARALLEL_FROM
from .initial import Placement, inside, outside
from .loop import Loop
from .neighbours import min_pair_distance

# From about this many robots the multirate scheme is faster than DOPRI5 (benchmarks/
# bench_sim.py: 1.3x at 1,000, 2.7x at 10,000, 3.6x at 100,000); below, DOPRI5's norm over
# the whole swarm is cheaper than holding every robot to the tolerance.
AUTO_MULTIRATE = 1000


class FieldError(SwarmshapeError, ValueError):
    """A field of a :class:`Setup` or :class:`Result` whose shape, length or value does not fit the rest."""


@dataclass(frozen=True, kw_only=True)
class Settings:
    """Integration and output settings (the scenario's ``[simulation]`` table)."""

    duration: float = 20.0
    output_step: float = 0.05
    rtol: float = 1e-6
    atol: float = 1e-9
    max_steps: int = 5_000_000
    min_step: float = DEFAULT_MIN_STEP
    backend: str = "compiled"
    # "dopri5" (in C on the compiled backend: sim.dopri5), "rkc" (sim.rkc), "multirate" (sim.multirate),
    # "rosenbrock" (sim.rosenbrock), "dopri5-scipy" (scipy's dopri5 over the same right-hand side: the
    # reference the C step is checked against), or "auto": multirate from AUTO_MULTIRATE robots, else
    # dopri5 handing stiff stretches over to rkc (sim.rkc.AutoStepper).
    method: str = "auto"
    threads: int | None = None  # threads of the compiled DOPRI5's right-hand side; None: every core (sim.dopri5)
    # The thread count from which the compiled methods run their parallel loops (sim.dopri5.PARALLEL_FROM).
    parallel_from: int = PARALLEL_FROM
    # Radius of the neighbour list (m), > r: only its cost depends on it, not the forces (sim.neighbours);
    # None: see list_radius.
    list_radius: float | None = None
    # "continuous": the closed loop (1), (13)-(21) integrated as one ODE; "sampled": the controller every
    # 1/rate with u held (sim.sampled); "auto": sampled when the scenario gives controller.rate.
    control: str = "auto"


#: The default list radius in units of r (``Settings.list_radius``): pairs beyond r add nothing, so a
#: list of radius r_N = 2r (the paper's) scans 4 times the pairs that can interact in 2-D.  1.25 r,
#: rebuilt after a robot moves 0.125 r, takes 0.82–0.90 s where 2 r takes 1.16 s (1,000 robots, 1 s,
#: multirate) and 4.3–4.7 s where 2 r takes 6.5 s (10,000 robots, 0.25 s).  The whole-step C methods
#: rebuild the list themselves, so it pays at 100 robots too (the same steps bit for bit):
#: paper-circle-outside, T = 20 s, 9.98–10.54 s against 11.47–11.49 s at r_N (1,906 rebuilds against
#: 473), paper-circle 0.23–0.24 s against 0.25–0.26 s.  A step in Python rebuilds it in Python, a
#: fixed ~0.2 ms that fewer robots do not amortise (scipy's dopri5 on paper-circle: 1.15 s against
#: 1.08–1.09 s at r_N), so there r_N stays below LIST_RADIUS_FROM robots.
LIST_RADIUS = 1.25
LIST_RADIUS_FROM = 1000


def list_radius(gains: Gains, settings: Settings, count: int, c_step: bool = True) -> float:
    """The neighbour list's radius: ``settings.list_radius``, or by default min(r_N, :data:`LIST_RADIUS` r)
    where the step is C (``c_step``: it rebuilds the list itself) or from :data:`LIST_RADIUS_FROM` robots,
    and r_N for a step in Python below that.

    Raises
    ------
    FieldError
        ``settings.list_radius`` is not greater than r.
    """
    if settings.list_radius is None:
        return min(gains.rN, LIST_RADIUS * gains.r) if c_step or count >= LIST_RADIUS_FROM else gains.rN
    if not settings.list_radius > gains.r:
        raise FieldError(f"simulation.list_radius: expected a number > controller.r = {gains.r:g}, got {settings.list_radius!r}")
    return float(settings.list_radius)


@dataclass(frozen=True, kw_only=True)
class Setup:
    """Everything a run needs: the design, the swarm and the settings.

    α_i of (13) has one source, ``gains.alpha`` (the scenario's ``controller.alpha``): one
    number for every robot, or ``count`` of them.  ``alpha`` may also be given, or
    left out (the default); when given it must equal ``gains.alpha`` for every
    robot, so that the two can never disagree silently.  :attr:`alphas` is α_i of every robot.

    Raises
    ------
    FieldError
        ``gains.alpha`` or ``alpha`` is neither one value nor ``count`` of them, or ``alpha``
        differs from ``gains.alpha``; one line naming the field, the expected and the given.
    """

    name: str
    controller: Controller
    gains: Gains
    count: int
    estimate: tuple[float, ...]
    initial: str | np.ndarray
    initial_velocity: str
    seed: int
    alpha: np.ndarray | float | None = None
    settings: Settings = field(default_factory=Settings)
    loop: Loop = field(default_factory=Loop)

    def __post_init__(self) -> None:
        from_gains = alpha_values(self.gains.alpha, self.count)
        if self.alpha is None:
            return
        shape = np.shape(self.alpha)
        if len(shape) > 1 or (len(shape) == 1 and shape[0] not in (1, self.count)):
            given = f"{shape[0]} values" if len(shape) == 1 else f"shape {shape}"
            raise FieldError(f"alpha: expected a scalar or count = {self.count} values (one per robot), got {given}")
        check_same_alpha(self.alpha, from_gains, "alpha")

    @property
    def control(self) -> str:
        """ "continuous" or "sampled": ``settings.control``, with "auto" sampled when ``loop.rate`` is given."""
        if self.settings.control == "auto":
            return "sampled" if self.loop.rate is not None else "continuous"
        return self.settings.control

    @property
    def alphas(self) -> np.ndarray:
        """α_i of (13) for every robot, shape (count,), from ``gains.alpha``."""
        return alpha_values(self.gains.alpha, self.count)


def alpha_values(alpha: object, count: int, key: str = "controller.alpha") -> np.ndarray:
    """α_i of (13) for ``count`` robots from one value for all or one per robot.

    Raises
    ------
    FieldError
        One line naming ``key``, the expected length (1 or ``count``) and the given one,
        instead of numpy's broadcast error.
    """
    a = np.asarray(alpha, dtype=float)
    if a.ndim > 1 or (a.ndim == 1 and a.size not in (1, count)):
        given = f"{a.size} values" if a.ndim == 1 else f"shape {a.shape}"
        raise FieldError(f"{key}: expected 1 value or count = {count} values (one per robot), got {given}")
    return np.full(count, float(a.ravel()[0])) if a.size == 1 else a.astype(float).copy()


def check_same_alpha(given: object, from_gains: np.ndarray, key: str) -> None:
    """Refuse an α_i given beside ``gains.alpha`` that differs from it (α has one source, (13))."""
    a = np.broadcast_to(np.asarray(given, dtype=float), from_gains.shape)
    if not np.array_equal(a, from_gains):

        def shown(v: np.ndarray) -> str:
            return f"{v[0]:g}" if np.all(v == v[0]) else "per-robot values " + ", ".join(f"{x:g}" for x in v[:3]) + ", ..."

        raise FieldError(
            f"{key}: expected nothing or gains.alpha's α_i = {shown(from_gains)} (α has one source: Gains.alpha, "
            f"the scenario's controller.alpha), got {shown(np.asarray(a))}"
        )


def _to_world(ctrl: Controller, t: float, z: np.ndarray) -> np.ndarray:
    """World positions from frame z = A(t)(x − x_o(t)) (33)."""
    return ctrl.path.at(t)[0] + np.linalg.solve(ctrl.motion.body_map_at(t), z.T).T


def initial_state(setup: Setup) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """X(0), ẋ(0), θ̂(0) and the spacing the initial placement reached."""
    ctrl = setup.controller
    rng = np.random.default_rng(setup.seed)
    n, N = ctrl.dimension, setup.count
    if isinstance(setup.initial, np.ndarray):
        X = np.array(setup.initial, dtype=float)
        if X.shape != (N, n):
            raise ValueError(f"initial: expected {N} rows of {n} numbers, got shape {X.shape}")
        spacing = min_pair_distance(X)
    else:
        place: Placement = (inside if setup.initial == "inside" else outside)(ctrl.region, N, setup.gains.r, rng)
        X = _to_world(ctrl, 0.0, place.points)
        spacing = place.spacing
    V = np.tile(ctrl.path.at(0.0)[1], (N, 1)) if setup.initial_velocity == "path" else np.zeros((N, n))
    H = np.tile(np.asarray(setup.estimate, dtype=float), (N, 1))
    return X, V, H, spacing
