"""Initial positions: ``inside`` (uniform in the region), ``outside`` (a cluster), or given.

Both generators are random sequential adsorption (RSA): uniform candidates, each kept
only if it is at least d from every robot kept so far (:func:`rsa`).  d starts at the minimum
distance r and shrinks by 10 % until all robots fit: RSA
jams at about 55 % coverage in 2D, well below hexagonal packing, so a region at or near
capacity (the paper's scenarios) gets robots closer than r; :class:`Placement` says
what was reached.  Robots closer than r then repel; near-coincident robots barely do
(the pair force 2k max(0, g)‖Δx‖ vanishes as Δx → 0), which is why they are spread.
"""

from __future__ import annotations

import math
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from swarmshape.symbolic import Region, RegionError, SwarmshapeError, geometry
from swarmshape.symbolic.checks import region_values


@dataclass(frozen=True)
class Placement:
    """Positions in the frame z = A(0)(x − x_o(0)) and the spacing that was reached."""

    points: np.ndarray
    spacing: float
    target: float


def first_come(count: int, pairs: np.ndarray) -> np.ndarray:
    """Which of ``count`` candidates one-at-a-time RSA keeps, given the pairs that conflict.

    Candidate b is kept when no conflicting candidate a < b was kept: a greedy independent
    set in index order.  Decided in rounds rather than candidate by candidate (90,178
    conflicts: 0.03 s, where a Python loop over them takes 0.21 s): a candidate whose
    lower conflicts are all dropped is kept, one with a kept lower conflict is dropped, and
    the lowest undecided candidate is always decidable, so the rounds end, with the same set.

    Parameters
    ----------
    count
        The number of candidates, in the order they were drawn.
    pairs
        (P, 2) integer array of conflicting candidates (either order, no self-pairs).

    Returns
    -------
    numpy.ndarray
        Boolean mask of the candidates kept.
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    lo, hi = pairs.min(axis=1), pairs.max(axis=1)
    state = np.zeros(count, dtype=np.int8)  # 0 undecided, 1 kept, 2 dropped
    state[np.bincount(hi, minlength=count) == 0] = 1
    while True:
        dropped = np.zeros(count, dtype=bool)
        dropped[hi[state[lo] == 1]] = True
        state[dropped & (state == 0)] = 2
        live = np.bincount(hi, weights=state[lo] != 2, minlength=count)
        free = (state == 0) & (live == 0)
        if not free.any():
            break
        state[free] = 1
    return state == 1


#: From this many points :func:`rsa` checks candidates in an occupancy grid, below with a
#: KD-tree (placing the scaled circle's robots, one run each, grid against KD-tree: 0.42 s
#: against 0.32 s at 1,000, 0.64 against 0.70 at 3,000, 1.08 against 2.46 at 10,000, 9.4
#: against 25.1 at 100,000; the same points).
GRID_FROM = 3000
#: Cells of the occupancy grid at most (int32 each); a larger grid (a region far larger than
#: the swarm needs, where RSA does not jam and the KD-tree is cheap) uses the KD-tree.
GRID_MAX_CELLS = 1 << 23


class _Grid:
    """Kept points, at least d apart, in cells of side h < d / sqrt(n): at most one per cell,
    so a candidate's conflicts are among the (2 reach + 1)^n cells around its own."""

    def __init__(self, d: float, lo: np.ndarray, hi: np.ndarray) -> None:
        n = len(lo)
        self.d2 = d * d
        self.h = 0.999 * d / math.sqrt(n)  # diagonal 0.999 d: two kept points never share a cell
        self.reach = math.ceil(d / self.h)
        pad = (self.reach + 1) * self.h
        self.lo = lo - pad
        self.shape = tuple(int(k) for k in np.ceil((hi + pad - self.lo) / self.h).astype(np.int64) + 1)
        offsets = np.stack(np.meshgrid(*[np.arange(-self.reach, self.reach + 1)] * n, indexing="ij"), -1).reshape(-1, n)
        self.offsets = offsets[np.argsort((offsets**2).sum(axis=1), kind="stable")]  # nearest cells first
        self.cells = None if math.prod(self.shape) > GRID_MAX_CELLS else np.full(self.shape, -1, dtype=np.int32)

    def index(self, pts: np.ndarray) -> np.ndarray | None:
        """Cell indices of ``pts``, or None when one lies where its neighbourhood leaves the grid."""
        idx = np.floor((pts - self.lo) / self.h).astype(np.int64)
        inner = (idx >= self.reach) & (idx < np.asarray(self.shape) - self.reach)
        return idx if inner.all() else None

    def add(self, idx: np.ndarray, first: int) -> None:
        self.cells[tuple(idx.T)] = np.arange(first, first + len(idx), dtype=np.int32)

    def conflicts(self, pts: np.ndarray, idx: np.ndarray, kept: np.ndarray) -> np.ndarray:
        """Whether each candidate is closer than d to a kept point."""
        hit = np.zeros(len(pts), dtype=bool)
        live = np.arange(len(pts))  # not yet found in conflict: the nearest cells first drop most
        for off in self.offsets:
            j = self.cells[tuple((idx[live] + off).T)]
            m = np.flatnonzero(j >= 0)
            if len(m):
                diff = pts[live[m]] - kept[j[m]]
                close = m[(diff * diff).sum(axis=1) < self.d2]
                hit[live[close]] = True
                live = np.delete(live, close)
            if not len(live):
                break
        return hit


def rsa(sample, count: int, d: float, n: int, attempts: int, *, index: str = "auto") -> np.ndarray | None:
    """Keep uniform candidates at least d apart until ``count`` are kept (None if not).

    Parameters
    ----------
    sample
        ``sample(k)``: k candidates, (k, n), in the order they were drawn.
    count, d, n
        Points wanted, their minimum distance, the dimension.
    attempts
        Candidates drawn at most.
    index
        How candidates are checked against the points kept so far: ``"grid"`` (an
        occupancy grid of cells smaller than d / sqrt(n), at most one point each, kept
        from batch to batch) or ``"kdtree"`` (a KD-tree of the kept points built for each
        batch: 1.5 s of building and 1.2 s of queries over the 314 batches of placing
        10,000 robots).  Both keep a candidate when its squared distance to every kept
        point is not below d², so both give the same points; the grid falls back to the
        KD-tree when it would exceed :data:`GRID_MAX_CELLS`.  ``"auto"``: the grid from
        :data:`GRID_FROM` points.

    Conflicts within a batch go to the candidate drawn first (:func:`first_come`), so the
    result is that of one-at-a-time RSA.
    """
    if index not in ("auto", "grid", "kdtree"):
        raise ValueError(f"index: expected 'auto', 'grid' or 'kdtree', got {index!r}")
    if index == "auto":
        index = "grid" if count >= GRID_FROM else "kdtree"
    kept = np.zeros((0, n))
    grid: _Grid | None = None
    tried = 0
    while len(kept) < count and tried < attempts:
        batch = sample(int(min(65536, max(512, 2 * (count - len(kept))))))
        tried += len(batch)
        if index == "grid":
            idx = grid.index(batch) if grid is not None else None
            if idx is None:  # first batch, or one reaching past the grid: a grid over both, kept re-entered
                pts = np.vstack([kept, batch])
                grid = _Grid(d, pts.min(axis=0), pts.max(axis=0))
                if grid.cells is None:
                    index = "kdtree"
                else:
                    grid.add(grid.index(kept), 0)
                    idx = grid.index(batch)
        if len(kept):
            if index == "grid":
                free = ~grid.conflicts(batch, idx, kept)
                batch, idx = batch[free], idx[free]
            else:
                dist, _ = cKDTree(kept).query(batch, k=1, distance_upper_bound=d)
                batch = batch[~np.isfinite(dist)]
        if not len(batch):
            continue
        ok = first_come(len(batch), cKDTree(batch).query_pairs(d, output_type="ndarray"))
        ok[np.cumsum(ok) > count - len(kept)] = False
        if index == "grid":
            grid.add(idx[ok], len(kept))
        kept = np.vstack([kept, batch[ok]])
    return kept if len(kept) == count else None


def _spread(sample, count: int, r: float, n: int) -> tuple[np.ndarray, float]:
    d = r
    while True:
        pts = rsa(sample, count, d, n, attempts=30 * count + 20_000)
        if pts is not None:
            return pts, d
        d *= 0.9


def inside(region: Region, count: int, r: float, rng: np.random.Generator) -> Placement:
    """``count`` points uniform in the region, at least the reported spacing apart."""
    geo = geometry(region)
    values = region_values(region)
    n = region.dimension
    c, b = geo.interior_point, geo.bounding_radius * 1.01
    # Proposal: the cells of a grid over the bounding box that hold part of the region,
    # found by sampling; a point is uniform in a uniformly chosen cell, then kept if
    # inside.  All cells are the same size, so accepted points are uniform in the
    # region, and thin regions (the fine ring) are not sampled at 0.3 % acceptance.
    m = 64 if n == 2 else 24
    h = 2 * b / m
    lo = c - b
    probe = rng.uniform(-b, b, size=(400_000, n)) + c
    with np.errstate(all="ignore"):
        hit = np.all(values(probe) <= 0, axis=1)
    # Cell indices are in 0..m: encoded base m + 1 they sort as the rows do, and a 1-D
    # unique is ~10x faster than np.unique(axis=0) on 400,000 rows (same cells, same order).
    idx = np.floor((probe[hit] - lo) / h).astype(np.int64)
    code = np.unique(idx @ ((m + 1) ** np.arange(n - 1, -1, -1, dtype=np.int64)))
    cells = np.stack([(code // (m + 1) ** k) % (m + 1) for k in range(n - 1, -1, -1)], axis=1)

    def sample(k: int) -> np.ndarray:
        out, got = [], 0
        while got < k:
            cand = lo + (cells[rng.integers(len(cells), size=4 * k)] + rng.uniform(size=(4 * k, n))) * h
            with np.errstate(all="ignore"):
                cand = cand[np.all(values(cand) <= 0, axis=1)]
            out.append(cand)
            got += len(cand)
        return np.concatenate(out)[:k]

    pts, d = _spread(sample, count, r, n)
    return Placement(pts, d, r)


def outside(region: Region, count: int, r: float, rng: np.random.Generator) -> Placement:
    """A cluster behind the region (−x1 side), every robot outside it, as in Fig. 5."""
    geo = geometry(region)
    values = region_values(region)
    n = region.dimension
    unit = math.pi if n == 2 else 4 * math.pi / 3
    radius = (count * r**n / (0.5 * unit)) ** (1 / n) / 1.5 + r
    direction = np.zeros(n)
    direction[0] = -1.0
    for extra in np.linspace(0, 10 * geo.bounding_radius, 41):
        centre = geo.interior_point + direction * (geo.bounding_radius + radius + r + extra)

        def sample(k: int, centre=centre) -> np.ndarray:
            cand = rng.normal(size=(2 * k, n))
            cand /= np.linalg.norm(cand, axis=1, keepdims=True)
            cand *= radius * rng.uniform(0, 1, size=(2 * k, 1)) ** (1 / n)
            return (centre + cand)[:k]

        pts, d = _spread(sample, count, r, n)
        with np.errstate(all="ignore"):
            if np.all(np.max(values(pts), axis=1) > 0):
                return Placement(pts, d, r)
    raise RegionError(
        "robots.initial: expected a region with room outside it on its -x1 side, where every f_l is defined, "
        f"got no place for {count} robots there (f_l undefined or the region again, out to "
        f"{11 * geo.bounding_radius:.3g} m beyond it); place them with a CSV file"
    )


# ----------------------------------------------------------------------------- start files


class StartFileError(SwarmshapeError, ValueError):
    """A start file (initial positions, a configuration) is not one to read, or holds a bad value.

    ``expected`` and ``given`` are the message's two parts, for a caller that says where in between.
    """

    def __init__(self, expected: str, given: str) -> None:
        super().__init__(f"expected {expected}, got {given}")
        self.expected, self.given = expected, given

    def __reduce__(self):  # pickled with both parts (a campaign's worker sends it back)
        return type(self), (self.expected, self.given)


#: Bytes a start file may hold: 50 MB is a million robots in 3D at 16 digits a coordinate.
MAX_START_BYTES = 50_000_000
#: Characters a number's cell may hold (a float's 17 digits, sign, point and exponent fit in 30).
MAX_CELL = 64
#: Largest |coordinate| of a start position, m: beyond it the neighbour search and the
#: controller's squared distances lose every digit of a 0.1 m spacing.
MAX_COORDINATE = 1e6
#: Robots closer than this times r in a start are refused: the pair force 2k max(0, g)‖Δx‖
#: vanishes as Δx → 0, so they never part (1e-300 apart would read "ok").
COINCIDENT = 1e-9

_KINDS = {
    stat.S_ISDIR: "a directory",
    stat.S_ISFIFO: "a FIFO (named pipe)",
    stat.S_ISCHR: "a character device",
    stat.S_ISBLK: "a block device",
    stat.S_ISSOCK: "a socket",
}


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS.items() if test(mode)), "not a regular file")


def read_start_text(path: Path, limit: int = MAX_START_BYTES) -> str:
    """The text of a start file: a regular file (by type, not by size) of at most ``limit`` bytes.

    A FIFO would block the open and the read for ever, and a device (``/dev/zero``) reports size 0
    and reads without end: both are refused by their type.  The file is opened without blocking
    (a FIFO put in its place after the first look cannot hang the open), looked at again through
    the open descriptor, and read with a hard cap of ``limit`` + 1 bytes.

    Raises
    ------
    StartFileError
        For anything but a regular file, or one over ``limit`` bytes.
    OSError, UnicodeDecodeError
        When it cannot be opened or read, or is not UTF-8.
    """
    mode = os.stat(path).st_mode
    if not stat.S_ISREG(mode):
        raise StartFileError("a regular file", f"{str(path)!r}, which is {_kind(mode)}")
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    with open(fd, "rb", closefd=True) as fh:
        info = os.fstat(fh.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise StartFileError("a regular file", f"{str(path)!r}, which is {_kind(info.st_mode)}")
        if info.st_size > limit:
            raise StartFileError(f"a CSV of at most {limit // 1_000_000} MB", f"{info.st_size} bytes")
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise StartFileError(f"a CSV of at most {limit // 1_000_000} MB", "more (it grew while read)")
    # utf-8-sig: a byte-order mark (Excel's CSVs have one) is not part of the header
    return data.decode("utf-8-sig")


#: A decimal number as a start file writes one: Python's float() also takes '1_0' (10), 'inf', 'nan'.
_DECIMAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


def start_value(cell: str) -> float:
    """One coordinate of a start file, in metres.

    Raises
    ------
    StartFileError
        With what is wrong ('expected ...'); the caller adds where.
    """
    text = cell.strip()
    if len(text) > MAX_CELL:
        raise StartFileError(f"a number of at most {MAX_CELL} characters", f"{len(text):,}")
    if not _DECIMAL.fullmatch(text):
        try:
            value = float(text)
        except ValueError:
            raise StartFileError("a number", f"{text!r}") from None
        if math.isfinite(value):  # '1_0', ' 1 0'...: float() reads what a person may not mean
            raise StartFileError("a decimal number (digits, '.', an exponent; no '_')", f"{text!r}")
        raise StartFileError("a finite number", f"{text!r}")
    value = float(text)
    if not math.isfinite(value):
        raise StartFileError("a finite number", f"{text!r}")
    if abs(value) > MAX_COORDINATE:
        raise StartFileError(f"a coordinate within ±{MAX_COORDINATE:g} m", f"{text!r}")
    return value


def closest_pair(points: np.ndarray, distance: float) -> tuple[int, int, float] | None:
    """(i, j, ‖x_i − x_j‖) with i < j for the closest pair nearer than ``distance``, None if none is.

    Each point's nearest other point, from a KD-tree (no loop over pairs: N log N for any N,
    even when every point is the same one).
    """
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return None
    dist, idx = cKDTree(points).query(points, k=2)
    own = np.arange(len(points))
    other = np.where(idx[:, 0] == own, idx[:, 1], idx[:, 0])  # duplicates may list the other first
    near = np.where(idx[:, 0] == own, dist[:, 1], dist[:, 0])
    k = int(np.argmin(near))
    if not near[k] < distance:
        return None
    i, j = sorted((k, int(other[k])))
    return i, j, float(near[k])
