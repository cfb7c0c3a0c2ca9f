"""What a run's samples say that its status does not: warnings, and why a step collapsed.

A run can reach its duration (status ``ok``) and still not be what the theorem describes:
more robots than the region can hold at spacing r, robots driven onto each other, the
adaptive estimates θ̂ of (21) swept far from θ by a stiff transient, robots still outside
at the end.  :func:`run_warnings` finds each of these from the saved samples, as
:class:`RunWarning` s (``Result.warnings``, ``warnings`` in ``result.json``); the status
stays as it was.  :func:`sim.collapse.collapse_reason` says, for a run whose step size collapsed,
which robot was fastest and why, and what a user can change.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree
from swarmshape.symbolic import Controller, Gains, Region, geometry
from swarmshape.symbolic.checks import region_values
from swarmshape.symbolic.store import stored

from .certified import Certificate, premise
from .distance import distance_outside, world_scale
from .initial import inside
from .neighbours import pairs_within

#: Pairs closer than this fraction of r count as near collisions.
NEAR_FRACTION = 0.1
#: An estimate farther from θ than this many times its reference distance has drifted.
DRIFT_FACTOR = 10.0
#: Metres: a robot farther outside than this (:func:`distance_outside`) at the end is outside.  The
#: theorem gives f_l → 0 from outside, so "inside" is a limit; verify's steady_state uses the same.
INSIDE_TOL = 1e-3


class WarningKind(StrEnum):
    """What a :class:`RunWarning` is about (writes to JSON as its lower-case name)."""

    OVER_CAPACITY = "over_capacity"  #: more robots than the region holds at spacing r
    NEAR_COLLISION = "near_collision"  #: pairs closer than r/10 at some sample
    ESTIMATE_DRIFT = "estimate_drift"  #: θ̂ far beyond its initial distance from θ
    OUTSIDE_AT_END = "outside_at_end"  #: robots more than 1 mm outside at the last sample
    LYAPUNOV_INCREASE = "lyapunov_increase"  #: V rose between samples by more than LYAPUNOV_RISE
    EXPLOSIVE_START = "explosive_start"  #: most of the run's evaluations went to its first moments
    CERTIFICATE_BROKEN = "certificate_broken"  #: the run went past a bound V(t) ≤ V(0) certifies
    SATURATED = "saturated"  #: sampled control: u saturated to max_force at some samples
    SLOTS_OVERFLOW = "slots_overflow"  #: sampled control: more neighbours within r_N than slots K
    SAMPLED_RISE = "sampled_rise"  #: sampled control: V rose over the control samples


class SwarmshapeWarning(UserWarning):
    """A warning about a run or a verification, issued through :mod:`warnings` by
    ``Scenario.simulate`` and ``Scenario.verify``; one subclass per kind, to filter by."""

    kind: str = ""


class OverCapacityWarning(SwarmshapeWarning):
    """More robots than the region holds at spacing r (``over_capacity``)."""

    kind = "over_capacity"


class NearCollisionWarning(SwarmshapeWarning):
    """Pairs closer than r/10 at some sample (``near_collision``)."""

    kind = "near_collision"


class EstimateDriftWarning(SwarmshapeWarning):
    """θ̂ far beyond its initial distance from θ (``estimate_drift``)."""

    kind = "estimate_drift"


class OutsideAtEndWarning(SwarmshapeWarning):
    """Robots more than 1 mm outside at the last sample (``outside_at_end``)."""

    kind = "outside_at_end"


class LyapunovIncreaseWarning(SwarmshapeWarning):
    """V rose between samples (``lyapunov_increase``)."""

    kind = "lyapunov_increase"


class ExplosiveStartWarning(SwarmshapeWarning):
    """Most of the run's evaluations went to its first moments (``explosive_start``)."""

    kind = "explosive_start"


class CertificateBrokenWarning(SwarmshapeWarning):
    """The run went past a bound V(t) ≤ V(0) certifies (``certificate_broken``)."""

    kind = "certificate_broken"


class SaturatedWarning(SwarmshapeWarning):
    """Sampled control saturated u to ``max_force`` (``saturated``)."""

    kind = "saturated"


class SlotsOverflowWarning(SwarmshapeWarning):
    """Sampled control found more neighbours within r_N than slots (``slots_overflow``)."""

    kind = "slots_overflow"


class SampledRiseWarning(SwarmshapeWarning):
    """V rose over the control samples of a sampled run (``sampled_rise``)."""

    kind = "sampled_rise"


class CheckWarning(SwarmshapeWarning):
    """A verification check whose status is ``warning`` (``Scenario.verify``)."""

    kind = "check"


#: The :class:`SwarmshapeWarning` subclass of each :class:`WarningKind`.
WARNING_CLASSES: dict[WarningKind, type[SwarmshapeWarning]] = {
    WarningKind(cls.kind): cls
    for cls in (
        OverCapacityWarning, NearCollisionWarning, EstimateDriftWarning, OutsideAtEndWarning,
        LyapunovIncreaseWarning, ExplosiveStartWarning, CertificateBrokenWarning, SaturatedWarning,
        SlotsOverflowWarning, SampledRiseWarning,
    )
}  # fmt: skip


def issue_warnings(found: Sequence[RunWarning], prefix: str = "", stacklevel: int = 2) -> None:
    """Each kind of ``found`` once through :func:`warnings.warn`, as its :data:`WARNING_CLASSES` class
    (the messages of one kind joined), ``prefix`` before each message."""
    by_kind: dict[WarningKind, list[str]] = {}
    for w in found:
        by_kind.setdefault(WarningKind(w.kind), []).append(w.message)
    for kind, messages in by_kind.items():
        warnings.warn(prefix + "; ".join(messages), WARNING_CLASSES[kind], stacklevel=stacklevel + 1)


@dataclass(frozen=True, kw_only=True)
class RunWarning:
    """One warning about a run: its kind and a one-line message with the numbers."""

    kind: WarningKind
    message: str

    def as_dict(self) -> dict[str, str]:
        """``{"kind": ..., "message": ...}``, the form of ``result.json``."""
        return {"kind": str(self.kind), "message": self.message}


def run_warnings(
    *,
    controller: Controller,
    gains: Gains,
    times: np.ndarray,
    X: np.ndarray,
    H: np.ndarray,
    min_distance: np.ndarray,
    completed: bool = True,
    lyapunov: np.ndarray | None = None,
    spacing: float | None = None,
    evaluations: Sequence[int] | None = None,
    certificate: Certificate | None = None,
) -> tuple[RunWarning, ...]:
    """Every warning the saved samples of a run give, in the order of :class:`WarningKind`.

    Parameters
    ----------
    controller, gains
        The design the run used.
    times
        Saved times (S,), s.
    X
        Positions (S, N, n), robots in the caller's numbering.
    H
        Estimates θ̂ of (21) at the samples (S, N, p).
    min_distance
        The smallest pair distance at each sample (S,), m.
    completed
        Whether the run reached its duration; robots outside are only said of a run
        that did (a stopped run's last sample is not its end).
    lyapunov
        V (23) at the samples (S,), if it is to be checked (:func:`lyapunov_increase`).
    spacing
        The closest distance the start placed the robots at, said with an over-capacity warning.
    evaluations
        RHS evaluations so far at each sample (S,), if the run's cost is to be looked at
        (:func:`explosive_start`).
    certificate
        What V(t) ≤ V(0) certifies for the run (:func:`certificate_broken`).

    Returns
    -------
    tuple of RunWarning
        Empty when the run gives no reason for one.
    """
    if not len(times):
        return ()
    t_end = float(times[-1])
    found = [
        over_capacity(controller, gains.r, X.shape[1], t_end, spacing),
        near_collisions(times, X, min_distance, gains.r),
        estimate_drift(controller, H, times),
        outside_at_end(controller, t_end, X[-1]) if completed else None,
        lyapunov_increase(times, lyapunov, premise(controller, t_end)) if lyapunov is not None else None,
        explosive_start(controller, times, evaluations, lyapunov) if evaluations is not None else None,
        certificate_broken(certificate) if certificate is not None else None,
    ]
    return tuple(w for w in found if w is not None)


#: A run is said to start explosively when more than this share of its RHS evaluations went to
#: the samples up to EXPLOSIVE_WINDOW of its duration (and it took EXPLOSIVE_MIN evaluations at least).
EXPLOSIVE_SHARE = 2 / 3
EXPLOSIVE_WINDOW = 0.05
EXPLOSIVE_MIN = 500_000


def explosive_start(
    controller: Controller, times: np.ndarray, evaluations: Sequence[int], lyapunov: np.ndarray | None = None
) -> RunWarning | None:
    """A warning when most of a run's cost went to its first moments (an outside start whose
    region term sweeps the estimates: README, outside starts), with the design's remedies.

    Looked at up to the first sample at or after :data:`EXPLOSIVE_WINDOW` of the run's
    duration; said when that share is above :data:`EXPLOSIVE_SHARE` of at least
    :data:`EXPLOSIVE_MIN` evaluations.
    """
    ev = np.asarray(evaluations, dtype=float)
    if len(ev) < 3 or len(ev) != len(times):
        return None
    total = ev[-1] - ev[0]
    T = float(times[-1] - times[0])
    k = int(np.searchsorted(times, times[0] + EXPLOSIVE_WINDOW * T))
    if not (total >= EXPLOSIVE_MIN and 0 < k < len(ev) - 1 and times[k] - times[0] <= 0.25 * T):
        return None  # (a window of most of the run, from coarse samples, says nothing of its start)
    early = ev[k] - ev[0]
    if not early > EXPLOSIVE_SHARE * total:
        return None
    v0 = f" (V(0) = {lyapunov[0]:.3g})" if lyapunov is not None and len(lyapunov) and np.isfinite(lyapunov[0]) else ""
    return RunWarning(
        kind=WarningKind.EXPLOSIVE_START,
        message=(
            f"{100 * early / total:.3g} % of the RHS evaluations ({int(early):,} of {int(total):,}) went to the first "
            f"{float(times[k] - times[0]):g} s of {T:g} s: an explosive start{v0}, which every method, a stiff one too, "
            f"resolves in tiny steps; {design_remedies(controller, started_inside=False)}"
        ),
    )


def certificate_broken(certificate: Certificate) -> RunWarning | None:
    """A warning when the run went past a bound its own start certifies (:mod:`sim.certified`):
    V(t) ≤ V(0) holds for the exact solution, so the integration's error (an explosive start)
    or a derivation that is not the right-hand side's (``swarmshape verify``)."""
    if not certificate.applies or not certificate.broken:
        return None
    parts = [
        f"{b.quantity} reached {b.observed:.4g} {'above' if b.kind == 'max' else 'below'} its bound {b.bound:.4g}"
        for b in certificate.broken
    ]
    return RunWarning(
        kind=WarningKind.CERTIFICATE_BROKEN,
        message=(
            f"the run went past what V(t) ≤ V(0) certifies: {'; '.join(parts)}. The exact solution cannot: an integration "
            "error (a smaller simulation.rtol, or a design that makes the start milder) or a right-hand side that is not the "
            "derived one (swarmshape verify)"
        ),
    )


#: Relative rise of V between consecutive samples above which a run is warned about.
#: V̇ ≤ 0 (29) along the exact solution, so any rise is the integration's error or a premise
#: that fails; on the paper's scenarios V rises by 0 to rounding, so 0.1 % is far above noise.
LYAPUNOV_RISE = 1e-3


def lyapunov_increase(times: np.ndarray, V: np.ndarray, why: str = "") -> RunWarning | None:
    """A warning when V (23) rose between two samples by more than :data:`LYAPUNOV_RISE` of its value.

    ``why``: the design's reason V may increase (:func:`~swarmshape.sim.certified.premise`:
    a scaling region, a rotating one not fed forward), said instead of guessing at one.
    """
    V = np.asarray(V, dtype=float)
    if V.size < 2:
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = np.where(np.abs(V[:-1]) > 0, (V[1:] - V[:-1]) / np.abs(V[:-1]), 0.0)
    rise = np.where(np.isfinite(rise), rise, 0.0)
    k = int(np.argmax(rise))
    if not rise[k] > LYAPUNOV_RISE:
        return None
    return RunWarning(
        kind=WarningKind.LYAPUNOV_INCREASE,
        message=(
            f"V rose by {100 * rise[k]:.3g} % between t = {float(times[k]):g} and {float(times[k + 1]):g} s "
            f"(from {V[k]:.4g} to {V[k + 1]:.4g}), "
            + (
                f"as this design allows: {why}"
                if why
                else "which V̇ ≤ 0 (29) rules out for the exact solution: an integration error (see whether a smaller "
                "simulation.rtol shrinks it) or a premise of the theorem that fails (swarmshape verify)"
            )
        ),
    )


# ----------------------------------------------------------------------------- capacity


def packing_cell(r: float, n: int) -> float:
    """Area (2D) or volume (3D) per robot at spacing r in the densest packing.

    Hexagonal: √3/2 r², i.e. disks of diameter r at density π/(2√3); FCC: r³/√2, balls
    of diameter r at density π/(3√2).
    """
    return math.sqrt(3) / 2 * r**2 if n == 2 else r**3 / math.sqrt(2)


@lru_cache(maxsize=64)
def grown_measure(region: Region, radius: float) -> float:
    """Area (2D) or volume (3D) of the body-frame region grown by ``radius`` (Monte Carlo).

    Points of a box around the region count when inside it or within ``radius`` of an
    inside point: those of the box, which resolve the boundary of a wide region, and
    2,000 (3D: 4,000) uniform in it by :func:`sim.initial.inside`, which resolve a thin
    one (the fine ring).  Deterministic (fixed seed) and cached per region and radius, in
    memory and on disk (:func:`~swarmshape.symbolic.store.stored`: 0.09 s of a warm run).
    """
    return stored("grown-measure", (region, float(radius)), lambda: _grown_measure(region, radius))


def _grown_measure(region: Region, radius: float) -> float:
    geo = geometry(region)
    values = region_values(region)
    n = region.dimension
    rng = np.random.default_rng(3)
    cloud = inside(region, 2000 if n == 2 else 4000, 1e-6, rng).points
    b = geo.bounding_radius + radius
    box = rng.uniform(-b, b, size=(100_000 if n == 2 else 200_000, n)) + geo.interior_point
    with np.errstate(all="ignore"):
        hit = np.all(values(box) <= 0, axis=1)
    d, _ = cKDTree(np.vstack([cloud, box[hit]])).query(box[~hit], k=1, distance_upper_bound=radius)
    return float((hit.sum() + np.isfinite(d).sum()) / len(box) * (2 * b) ** n)


def region_capacity(controller: Controller, r: float, t: float) -> float:
    """How many robots the region can hold at pairwise distance ≥ r at time t.

    The densest packing's cell (:func:`packing_cell`) into the region grown by r/2: the
    centres must lie in the region (2), so the disks (balls) of diameter r around them
    fill the region and a margin of r/2 around it.  For a convex region in 2D, Steiner's
    formula makes this 2A/(√3 r²) + P/(√3 r) + π/(2√3) (area A, perimeter P), just above
    Oler's bound 2A/(√3 r²) + P/(2r) + 1 on points at mutual distance ≥ r in a convex
    set (for perimeters above 1.2 r), so more robots than this cannot all keep r.  The
    paper's circle (R = 1.5 m, r = 0.3 m): π · 1.65² / (√3/2 · 0.09) = 8.55 / 0.0779 = 110
    (91 without the margin; Oler's bound 107; this Monte Carlo gives 109), against 100
    robots.  One robot always fits, so the result is at least 1.  With scaling (33),
    A(t) = R(t)ᵀ/s(t), the world region is s(t) times the body region, so the margin is
    r/(2s) in the body frame.
    """
    n, s = controller.dimension, world_scale(controller, t)
    return max(1.0, s**n * grown_measure(controller.region, r / (2 * s)) / packing_cell(r, n))


def over_capacity(controller: Controller, r: float, count: int, t: float, spacing: float | None = None) -> RunWarning | None:
    """A warning when ``count`` robots exceed :func:`region_capacity` at time t (with ``spacing``, the
    closest distance the start placed them at, when that is below r)."""
    n, s = controller.dimension, world_scale(controller, t)
    # The region itself (without the margin) is a lower bound of the grown one: below its
    # count there is no need for the Monte Carlo.
    if count <= s**n * geometry(controller.region).area / packing_cell(r, n):
        return None
    cap = region_capacity(controller, r, t)
    if count <= cap:
        return None
    packing = "hexagonal" if n == 2 else "FCC"
    return RunWarning(
        kind=WarningKind.OVER_CAPACITY,
        message=(
            f"{count} robots in a region that holds about {cap:.0f} at spacing r = {r:g} m "
            + ("" if abs(s - 1) < 1e-12 else f"at t = {t:g} s (the region scaled by {s:.3g}) ")
            + f"({packing} packing of the region and a margin of r/2): they cannot all keep r apart"
            + (f"; the start placed them {spacing:.3g} m apart at the closest" if spacing is not None and spacing < r else "")
        ),
    )


# ----------------------------------------------------------------------------- pairs


def near_collisions(times: np.ndarray, X: np.ndarray, min_distance: np.ndarray, r: float) -> RunWarning | None:
    """A warning when some pair came closer than r/10 at some sample: how many pairs, how close, when."""
    limit = NEAR_FRACTION * r
    close = np.flatnonzero(min_distance < limit)
    if not close.size:
        return None
    N = X.shape[1]
    seen: set[int] = set()
    best, best_pair, best_t = math.inf, (0, 0), 0.0
    for k in close:
        P = np.sort(pairs_within(X[k], limit), axis=1)
        if not len(P):
            continue
        seen.update((P[:, 0] * N + P[:, 1]).tolist())
        d = np.linalg.norm(X[k][P[:, 0]] - X[k][P[:, 1]], axis=1)
        j = int(np.argmin(d))
        if d[j] < best:
            best, best_pair, best_t = float(d[j]), (int(P[j, 0]), int(P[j, 1])), float(times[k])
    i, j = best_pair
    return RunWarning(
        kind=WarningKind.NEAR_COLLISION,
        message=(
            f"{len(seen)} pair{'s' if len(seen) != 1 else ''} came closer than r/10 = {limit:g} m, "
            f"from t = {float(times[close[0]]):g} s; closest {best:.3g} m (robots {i + 1} and {j + 1}, t = {best_t:g} s)"
        ),
    )


# ----------------------------------------------------------------------------- estimates


def estimate_drift(controller: Controller, H: np.ndarray, times: np.ndarray) -> RunWarning | None:
    """A warning when some θ̂_j went farther from θ_j than :data:`DRIFT_FACTOR` times its reference.

    The reference distance of parameter j is the larger of its initial distance
    max_i |θ̂_ij(0) − θ_j| and |θ_j|, so an estimate that starts at the true value is judged
    against the size of that value; when both are 0 the reference is 1 (in the parameter's unit).
    The adaptation law (21) only keeps θ̂ bounded, so moderate wandering is expected.
    """
    theta = np.asarray(controller.model.true_values, dtype=float)
    names = [str(p) for p in controller.model.parameters]
    err = np.abs(H - theta)  # (S, N, p)
    initial = np.max(err[0], axis=0)
    ref = np.maximum(initial, np.abs(theta))
    ref = np.where(ref > 0, ref, 1.0)
    worst = np.max(err, axis=(0, 1))
    parts = []
    for j in np.flatnonzero(worst > DRIFT_FACTOR * ref):
        k, i = np.unravel_index(int(np.argmax(err[:, :, j])), err.shape[:2])
        parts.append(
            f"{names[j]} estimate reached {H[k, i, j]:.4g} (robot {int(i) + 1}, t = {float(times[k]):g} s; "
            f"true {theta[j]:g}, initial {H[0, i, j]:g}): {worst[j] / ref[j]:.3g} times its reference distance {ref[j]:.3g}"
        )
    if not parts:
        return None
    return RunWarning(kind=WarningKind.ESTIMATE_DRIFT, message="; ".join(parts))


# ----------------------------------------------------------------------------- region


def outside_at_end(controller: Controller, t: float, X: np.ndarray) -> RunWarning | None:
    """A warning when robots are farther than :data:`INSIDE_TOL` outside the region at time t."""
    _, dist = distance_outside(controller, t, X)
    out = np.flatnonzero(dist > INSIDE_TOL)
    if not out.size:
        return None
    i = int(out[np.argmax(dist[out])])
    return RunWarning(
        kind=WarningKind.OUTSIDE_AT_END,
        message=(
            f"{out.size} robot{'s' if out.size != 1 else ''} more than {INSIDE_TOL * 1e3:g} mm outside the region "
            f"at the end, t = {t:g} s (up to {length_text(float(dist[i]))}, robot {i + 1})"
        ),
    )


def length_text(metres: float) -> str:
    return f"{metres * 1e3:.3g} mm" if metres < 0.1 else f"{metres:.3g} m"


def design_remedies(controller: Controller, started_inside: bool) -> str:
    """The remedies a designer has for a start that is explosive or a step that collapses.

    A start nearer the region, a smaller α (the boundary rate α k_p k_l |∇f_l|² is
    proportional to it, docs/theory.md §9) or L (estimates swept far from θ make the loop
    faster still); from a start outside, also a region potential of bounded slope where an
    objective has the paper's, and bounds on the estimates where there are none (a
    quartic from outside diverges at 1.2 µs and completes in 0.33 s with the first).  A swarm
    that started inside is offered neither a start nearer the region nor these two.
    """
    items = [] if started_inside else ['start nearer the region (robots.initial = "inside")']
    items += ["a smaller controller.alpha", "a smaller controller.L (slower estimates)"]
    if not started_inside:
        if any(isinstance(o.potential, str) and o.potential == "paper" for o in controller.region.objectives):
            items.append(
                'a region potential of bounded slope ([[objective]] potential = "bounded": a pull of at most '
                "α k |∇f| however far out; docs/theory.md §8)"
            )
        if not controller.bounds:
            items.append("bounds on the estimates ([robots] bounds: the adaptation sweeps them there)")
    return "remedies: " + ", ".join(items[:-1]) + ", or " + items[-1]
