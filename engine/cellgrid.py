"""Periodic cell grid for the neighbour search (SPEC 3.1).

The window is cut into ``n_i = floor(w_i / cutoff)`` cells per axis, so every
cell side is at least the interaction distance ``cutoff = s * 2 r_max`` and
every interacting pair lies in the same or in adjacent cells. Balls are
counting-sorted by cell (stable, so the order is a pure function of the
positions); the force kernels then read neighbours from contiguous memory.

With fewer than 3 cells on an axis the "left" and "right" neighbour cells are
the same cell; the grid lists each distinct neighbour cell once, so every pair
is still found exactly once, and the minimum image picks the right copy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from engine import tuning
from engine.errors import ConfigError

KBIAS = 128  # the Verlet list's image shifts are 8 bits, biased by this (engine.verlet)


class SpreadError(ValueError):
    """The unwrapped centres lie too many window periods apart for the list's 8-bit image shifts (at most
    ``KBIAS - 1`` = 127 periods between two listed balls): centres that ran away (a diverging packing), or a
    fiber that spans that many periods itself. `engine.packer.Packer` first moves whole fibers back by whole
    periods, which SPEC 1 makes the same configuration, and says which of the two it is."""


def grid_dims(box: np.ndarray, cutoff: float) -> np.ndarray:
    """Number of cells per axis, each cell at least ``cutoff`` wide.

    Raises
    ------
    ConfigError
        If a window side is below twice the interaction distance.
    """
    box = np.asarray(box, dtype=np.float64)
    if cutoff <= 0:
        return np.ones(3, dtype=np.int64) * 2
    if np.any(box < 2.0 * cutoff):
        raise ConfigError("window.size", box.tolist(),
                          f"is below twice the interaction distance {cutoff:.6g} (needs >= {2*cutoff:.6g})")
    dims = np.floor(box / cutoff).astype(np.int64)
    # unbounded here: the grids coarsen it for few balls in a huge window (CellGrid, list_grid)
    return np.maximum(dims, 2)


@njit(nogil=True, cache=True)
def wrap_into(x: np.ndarray, box: np.ndarray, out: np.ndarray) -> None:
    """``out = x mod box`` in [0, box)."""
    for i in range(x.shape[0]):
        for k in range(3):
            v = x[i, k] - math.floor(x[i, k] / box[k]) * box[k]
            if v >= box[k]:
                v -= box[k]
            if v < 0.0:
                v = 0.0
            out[i, k] = v


@njit(nogil=True, cache=True)
def build_grid(xw: np.ndarray, box: np.ndarray, dims: np.ndarray,
               cell_of: np.ndarray, cell_start: np.ndarray, order: np.ndarray) -> None:
    """Counting sort of wrapped centres ``xw`` into cells.

    On return ``order[cell_start[c]:cell_start[c+1]]`` are the balls of cell
    ``c = (iz * ny + iy) * nx + ix``, in increasing ball index.
    """
    n = xw.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    ncell = nx * ny * nz
    hx = box[0] / nx
    hy = box[1] / ny
    hz = box[2] / nz
    for c in range(ncell + 1):
        cell_start[c] = 0
    for i in range(n):
        ix = min(int(xw[i, 0] / hx), nx - 1)
        iy = min(int(xw[i, 1] / hy), ny - 1)
        iz = min(int(xw[i, 2] / hz), nz - 1)
        c = (iz * ny + iy) * nx + ix
        cell_of[i] = c
        cell_start[c + 1] += 1
    for c in range(ncell):
        cell_start[c + 1] += cell_start[c]
    # fill (stable): use a running cursor per cell stored temporarily in order's positions
    cursor = cell_start[:-1].copy()
    for i in range(n):
        c = cell_of[i]
        order[cursor[c]] = i
        cursor[c] += 1


@njit(nogil=True, cache=True)
def neighbour_cells(c: int, dims: np.ndarray, out: np.ndarray) -> int:
    """Distinct cells adjacent to (or equal to) cell ``c``, in a fixed order; returns their count."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    ix = c % nx
    iy = (c // nx) % ny
    iz = c // (nx * ny)
    m = 0
    for dz in range(-1, 2):
        jz = (iz + dz) % nz
        if nz == 1 and dz != 0:
            continue
        if nz == 2 and dz == 1:
            continue
        for dy in range(-1, 2):
            jy = (iy + dy) % ny
            if ny == 1 and dy != 0:
                continue
            if ny == 2 and dy == 1:
                continue
            for dx in range(-1, 2):
                jx = (ix + dx) % nx
                if nx == 1 and dx != 0:
                    continue
                if nx == 2 and dx == 1:
                    continue
                out[m] = (jz * ny + jy) * nx + jx
                m += 1
    return m


@njit(nogil=True, cache=True)
def min_image(d: float, L: float, inv_l: float) -> float:
    """Minimum-image component of a difference ``d`` in a period ``L``."""
    return d - L * math.floor(d * inv_l + 0.5)


@njit(nogil=True, cache=True, inline="always")
def related_span(p: int, fiber_id: np.ndarray, offsets: np.ndarray, related_path: int) -> tuple:
    """The related-balls rule (SPEC 3.1), the one copy every kernel uses: ``(lo, hi)`` such that ball ``q`` is
    related to ball ``p`` (same fiber and ``|p - q| <= related_path``; ``p`` itself included) exactly when
    ``lo <= q <= hi``. A fiber is a contiguous range of indices, so the rule is an index range. Inlined into the
    kernels, which test ``q`` against it branch-free or not as they need."""
    f = fiber_id[p]
    return max(offsets[f], p - related_path), min(offsets[f + 1] - 1, p + related_path)


@njit(nogil=True, cache=True, parallel=True)
def _pairs_count(xw, box, dims, cell_of, cell_start, order, cutoff, counts):
    n = xw.shape[0]
    inv = 1.0 / box
    c2 = cutoff * cutoff
    for i in prange(n):
        nb = np.empty(27, dtype=np.int64)
        m = neighbour_cells(cell_of[i], dims, nb)
        k = 0
        for t in range(m):
            c = nb[t]
            for s in range(cell_start[c], cell_start[c + 1]):
                j = order[s]
                if j <= i:
                    continue
                dx = min_image(xw[i, 0] - xw[j, 0], box[0], inv[0])
                dy = min_image(xw[i, 1] - xw[j, 1], box[1], inv[1])
                dz = min_image(xw[i, 2] - xw[j, 2], box[2], inv[2])
                if dx * dx + dy * dy + dz * dz < c2:
                    k += 1
        counts[i] = k


@njit(nogil=True, cache=True, parallel=True)
def _pairs_fill(xw, box, dims, cell_of, cell_start, order, cutoff, start, out):
    n = xw.shape[0]
    inv = 1.0 / box
    c2 = cutoff * cutoff
    for i in prange(n):
        nb = np.empty(27, dtype=np.int64)
        m = neighbour_cells(cell_of[i], dims, nb)
        k = start[i]
        for t in range(m):
            c = nb[t]
            for s in range(cell_start[c], cell_start[c + 1]):
                j = order[s]
                if j <= i:
                    continue
                dx = min_image(xw[i, 0] - xw[j, 0], box[0], inv[0])
                dy = min_image(xw[i, 1] - xw[j, 1], box[1], inv[1])
                dz = min_image(xw[i, 2] - xw[j, 2], box[2], inv[2])
                if dx * dx + dy * dy + dz * dz < c2:
                    out[k, 0] = i
                    out[k, 1] = j
                    k += 1


class CellGrid:
    """A periodic cell grid over a set of centres.

    Parameters
    ----------
    x : ndarray (N, 3)
        Centres (unwrapped is fine; they are wrapped here).
    box : ndarray (3,)
    cutoff : float
        Largest interaction distance; cells are at least this wide.
    """

    def __init__(self, x: np.ndarray, box: np.ndarray, cutoff: float) -> None:
        if not np.all(np.isfinite(x)):
            # a NaN centre has no cell: the kernels would index outside the grid
            raise ValueError("the centres are not all finite; no cell grid can hold them")
        self.box = np.ascontiguousarray(box, dtype=np.float64)
        self.cutoff = float(cutoff)
        self.dims = grid_dims(self.box, self.cutoff)
        if self.cutoff > 0.0:
            # cells a relative 1e-9 wider than the cutoff: the rounding of the wrapped centres never puts two balls
            # closer than the cutoff two cells apart (a window of exactly twice the cutoff: 1 cell on that axis)
            self.dims = np.maximum(np.floor(self.box / (self.cutoff * (1.0 + 1e-9))), 1).astype(np.int64)
        n = x.shape[0]
        # cells only grow: keep the grid at most ~8 cells per ball (a few balls in a huge window)
        while float(np.prod(self.dims.astype(np.float64))) > max(64, 8 * n):
            k = int(np.argmax(self.dims))
            self.dims[k] = max(2, self.dims[k] // 2)
            if np.all(self.dims <= 2):
                break
        self.xw = np.empty((n, 3))
        wrap_into(np.ascontiguousarray(x, dtype=np.float64), self.box, self.xw)
        self.cell_of = np.empty(n, dtype=np.int64)
        self.cell_start = np.empty(int(np.prod(self.dims)) + 1, dtype=np.int64)
        self.order = np.empty(n, dtype=np.int64)
        build_grid(self.xw, self.box, self.dims, self.cell_of, self.cell_start, self.order)

    def pairs(self) -> np.ndarray:
        """All pairs ``(i, j)``, ``i < j``, closer than the cutoff (minimum image), sorted."""
        n = self.xw.shape[0]
        counts = np.zeros(n, dtype=np.int64)
        _pairs_count(self.xw, self.box, self.dims, self.cell_of, self.cell_start, self.order, self.cutoff, counts)
        start = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(counts, out=start[1:])
        out = np.empty((int(start[-1]), 2), dtype=np.int64)
        _pairs_fill(self.xw, self.box, self.dims, self.cell_of, self.cell_start, self.order, self.cutoff,
                    start, out)
        if len(out):
            out = out[np.lexsort((out[:, 1], out[:, 0]))]
        return out


# ---------------------------------------------------------------------------------------------------------
# The one overlap search (SPEC 3.1, 3.6): the largest overlap of every ball with a non-related ball and the
# overlapping pairs, on a cell grid of the current centres. ``Packer.overlap_now`` and the shrink end step,
# ``estimators.overlap_stats``/``overlap_pairs`` and the scene's per-ball overlap all use it. The arithmetic of a
# pair is the fused step's: ``d = (x_p - x_q) - L k`` with ``k`` the nearest image (``floor(e / L + 1/2)``, by the
# inverse), an overlap where ``|d|^2 < (s (r_p + r_q))^2`` and ``s (r_p + r_q) - |d| > 0`` (touching balls, whose
# overlap rounds to 0, are not counted), of ``s (r_p + r_q) - |d|``; so the figures are bit for bit those the step
# logs for the same centres.


@njit(nogil=True, cache=True, inline="always")
def _ball_overlaps(p, x, r, box, fiber_id, offsets, related_path, softshell, dims, cell_of, cell_start, order, nb,
                   pq, pov, at):
    """``(largest overlap, overlapping partners q > p)`` of ball ``p`` over the cells next to its own; with
    ``at >= 0`` the pairs with ``q > p`` are also written to ``pq[at:]``/``pov[at:]`` in the order found."""
    lx, ly, lz = box[0], box[1], box[2]
    ib0, ib1, ib2 = 1.0 / lx, 1.0 / ly, 1.0 / lz
    lo, hi = related_span(p, fiber_id, offsets, related_path)
    px, py, pz = x[p, 0], x[p, 1], x[p, 2]
    rp = r[p]
    best = 0.0
    cnt = 0
    m = neighbour_cells(cell_of[p], dims, nb)
    for t in range(m):
        c = nb[t]
        for k in range(cell_start[c], cell_start[c + 1]):
            q = order[k]
            if q == p or (q >= lo and q <= hi):
                continue  # p itself, or related
            ex = px - x[q, 0]
            ey = py - x[q, 1]
            ez = pz - x[q, 2]
            dx = ex - lx * math.floor(ex * ib0 + 0.5)
            dy = ey - ly * math.floor(ey * ib1 + 0.5)
            dz = ez - lz * math.floor(ez * ib2 + 0.5)
            d2 = dx * dx + dy * dy + dz * dz
            reach = softshell * (rp + r[q])
            if d2 >= reach * reach:
                continue
            ov = reach - math.sqrt(d2)
            if ov <= 0.0:
                continue  # d2 below reach^2 by rounding only: the balls touch, they do not overlap
            if ov > best:
                best = ov
            if q > p:
                if at >= 0:
                    pq[at + cnt] = q
                    pov[at + cnt] = ov
                cnt += 1
    return best, cnt


@njit(nogil=True, cache=True, parallel=True)
def _overlaps_par(x, r, box, fiber_id, offsets, related_path, softshell, dims, cell_of, cell_start, order, start,
                  best, count, pq, pov):
    """`_ball_overlaps` of every ball in parallel; each iteration writes only its own slots (and, with ``start``,
    its own range ``start[p]:start[p + 1]`` of the pairs)."""
    fill = start.shape[0] > 0
    for p in prange(x.shape[0]):
        nb = np.empty(27, dtype=np.int64)
        best[p], count[p] = _ball_overlaps(p, x, r, box, fiber_id, offsets, related_path, softshell, dims, cell_of,
                                           cell_start, order, nb, pq, pov, start[p] if fill else -1)


@njit(nogil=True, cache=True)
def _overlaps_ser(x, r, box, fiber_id, offsets, related_path, softshell, dims, cell_of, cell_start, order, start,
                  best, count, pq, pov):
    """`_overlaps_par` one ball after the other (the same result)."""
    fill = start.shape[0] > 0
    nb = np.empty(27, dtype=np.int64)
    for p in range(x.shape[0]):
        best[p], count[p] = _ball_overlaps(p, x, r, box, fiber_id, offsets, related_path, softshell, dims, cell_of,
                                           cell_start, order, nb, pq, pov, start[p] if fill else -1)


class Overlaps:
    """The overlaps of one configuration (:func:`find_overlaps`).

    Attributes
    ----------
    per_ball : ndarray (N,)
        Largest overlap of each ball with any non-related ball (0 if none).
    partners : ndarray (N,) int64
        Number of overlapping non-related partners ``q > p`` of each ball ``p``.
    pairs : ndarray (M, 2) int64, or None
        With ``pairs=True``: every overlapping non-related pair ``(p, q)``, ``p < q``, sorted.
    pair_overlap : ndarray (M,), or None
        The overlap of each of ``pairs``.
    """

    def __init__(self, per_ball: np.ndarray, partners: np.ndarray, pairs: np.ndarray | None = None,
                 pair_overlap: np.ndarray | None = None) -> None:
        self.per_ball = per_ball
        self.partners = partners
        self.pairs = pairs
        self.pair_overlap = pair_overlap

    @property
    def largest(self) -> float:
        """The largest overlap of any non-related pair (0 if none)."""
        return float(self.per_ball.max()) if self.per_ball.shape[0] else 0.0

    @property
    def count(self) -> int:
        """The number of overlapping non-related pairs."""
        return int(self.partners.sum())


def find_overlaps(x: np.ndarray, r: np.ndarray, box: np.ndarray, offsets: np.ndarray, softshell: float = 1.0,
                  related_path: int = 5, *, fiber_id: np.ndarray | None = None, pairs: bool = False,
                  parallel: bool | None = None) -> Overlaps:
    """Every overlap ``s (r_p + r_q) - d(x_p, x_q) > 0`` of non-related balls (SPEC 3.1): the one overlap search.

    Parameters
    ----------
    x : ndarray (N, 3)
        Centres (unwrapped is fine).
    r : ndarray (N,)
        Radii.
    box : ndarray (3,)
        Window sides.
    offsets : ndarray (F + 1,)
        Fiber f owns balls ``offsets[f]:offsets[f + 1]``.
    softshell, related_path : float, int
        SPEC 3.1's ``s`` and the related-balls distance.
    fiber_id : ndarray (N,), optional
        The fiber of every ball (derived from ``offsets`` if not given).
    pairs : bool
        Also list the overlapping pairs and their overlaps.
    parallel : bool, optional
        Parallel or serial kernel (the same result); by default parallel from ``tuning.PARALLEL_MIN_BALLS`` on.

    Raises
    ------
    ConfigError
        If a window side is below twice the interaction distance ``2 s r_max``.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    r = np.ascontiguousarray(r, dtype=np.float64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    n = x.shape[0]
    if fiber_id is None:
        fiber_id = np.repeat(np.arange(offsets.shape[0] - 1, dtype=np.int64), np.diff(offsets))
    fiber_id = np.ascontiguousarray(fiber_id, dtype=np.int64)
    best = np.zeros(n)
    count = np.zeros(n, dtype=np.int64)
    if n < 2:
        return Overlaps(best, count, np.zeros((0, 2), dtype=np.int64) if pairs else None,
                        np.zeros(0) if pairs else None)
    grid = CellGrid(x, box, 2.0 * float(softshell) * float(r.max()))
    if parallel is None:
        parallel = n >= tuning.PARALLEL_MIN_BALLS
    kern = _overlaps_par if parallel else _overlaps_ser
    args = (x, r, grid.box, fiber_id, offsets, int(related_path), float(softshell), grid.dims, grid.cell_of,
            grid.cell_start, grid.order)
    none_i = np.zeros(0, dtype=np.int64)
    kern(*args, none_i, best, count, none_i, np.zeros(0))
    if not pairs:
        return Overlaps(best, count)
    start = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(count, out=start[1:])
    pq = np.empty(int(start[-1]), dtype=np.int64)
    pov = np.empty(int(start[-1]))
    kern(*args, start, np.empty(n), np.empty(n, dtype=np.int64), pq, pov)
    pp = np.repeat(np.arange(n, dtype=np.int64), count)
    order = np.lexsort((pq, pp))
    return Overlaps(best, count, np.stack([pp[order], pq[order]], axis=1), pov[order])


def periodic_distance(a: np.ndarray, b: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Minimum-image distance between points ``a`` and ``b`` (broadcasting), as in the paper's II.D."""
    d = np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))
    d = np.mod(d, box)
    d = np.minimum(d, box - d)
    return np.sqrt((d * d).sum(axis=-1))


def brute_force_pairs(x: np.ndarray, box: np.ndarray, cutoff: float) -> np.ndarray:
    """Reference: every pair closer than ``cutoff`` by an O(N^2) scan (for tests)."""
    n = x.shape[0]
    out = []
    for i in range(n - 1):
        d = periodic_distance(x[i], x[i + 1:], box)
        js = np.nonzero(d < cutoff)[0] + i + 1
        out.extend((i, int(j)) for j in js)
    return np.array(out, dtype=np.int64).reshape(-1, 2)
