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

from engine.errors import ConfigError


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
    # keep the cell count bounded (memory): at most ~ 4 cells per ball on average is plenty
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
        self.box = np.ascontiguousarray(box, dtype=np.float64)
        self.cutoff = float(cutoff)
        self.dims = grid_dims(self.box, self.cutoff)
        n = x.shape[0]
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
