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
import os

# Parallel regions end in an OpenMP barrier. libgomp's default spin-wait (300000 spins) burns the time slice
# of a waiting thread, which on a busy, shared machine costs more than it saves (measured: the parallel step
# 1.5x slower than the serial one under load; 1.08x with 10000). A user's own setting wins; it must be set
# before the OpenMP runtime starts, i.e. before the first parallel kernel runs.
os.environ.setdefault("GOMP_SPINCOUNT", "10000")

import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402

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


# ---------------------------------------------------------------------------------------------------------
# Verlet neighbour list of runs (used by the packer)
#
# The list of ball p covers every ball q that is *not related* to p (other fiber, or same fiber and more
# than ``related_path`` indices apart) and lies closer than ``rl = cutoff + skin`` (minimum image) when the
# list is built. As long as no ball has moved more than ``skin / 2`` since then, every pair closer than
# ``cutoff`` is in the list.
#
# Fibers are chains, so the partners of p come in runs of consecutive indices (a chain passing by). The
# list stores runs: ``run_q[k]`` the first ball, ``run_m[k]`` its length (bits 0-7) and the periodic image
# of the run relative to p as three biased 8-bit integers (``k_axis + 128`` in bits 8-15, 16-23, 24-31), so
# the step needs no rounding per pair: ``d = (x_p - x_q) - k L`` is bit for bit the minimum-image difference
# of every interacting pair of the run (that needs every window side > 2 rl; the packer caps the skin so).
# Runs of ball p are sorted and disjoint, so a force summed over them visits the partners in ascending index
# whenever the list was built: the list never changes the bits of a result and need not be saved with the
# state. A run may also cover a few balls that are farther than ``rl`` (``RUN_GAP`` merges nearby runs);
# they never interact and add nothing.
#
# Build: a counting sort by cell (cells >= rl, float32 wrapped copies of the centres); then, per cell, the
# balls of its 27 neighbour cells are gathered once into a local buffer shifted to the right periodic image,
# and each ball of the cell scans that buffer without branches, turns its hits into sorted, merged runs and
# writes them to its chunk's part of the run arrays (chunks of cells in parallel; a ball that does not fit
# in its chunk's room goes to a spill area written by a second, small pass).

LIST_BLOCK = 1024
RUN_GAP = 2
MAX_RUN = 255
KBIAS = 128


def list_grid(box: np.ndarray, rl: float, n_balls: int | None = None) -> np.ndarray:
    """Cells per axis for a list radius ``rl``: sides >= rl, or one cell (minimum image per pair) below 3.

    With ``n_balls`` the grid is coarsened (cells only grow) to at most ``max(27, 2 n_balls)`` cells, so a
    few balls in a huge window do not need a huge grid.
    """
    box = np.asarray(box, dtype=np.float64)
    dims = np.floor(box / (rl * (1.0 + 1e-9))).astype(np.int64)
    dims = np.maximum(dims, 1)
    if n_balls is not None:
        limit = max(27, 2 * int(n_balls))
        while float(np.prod(dims.astype(np.float64))) > limit:
            k = int(np.argmax(dims))
            dims[k] = max(1, dims[k] // 2)
    dims[dims < 3] = 1
    return dims


@njit(nogil=True, cache=True)
def _list_sort(x, box, dims, cell_start, order, xs, ns, cell_of, cursor):
    """Counting sort of the centres by periodic cell; ``xs`` wrapped centres, ``ns`` their periods, in that order.

    ``cell_of`` (N) and ``cursor`` (cells) are scratch. Returns the largest ``|x|`` component.
    """
    n = x.shape[0]
    nx, ny = dims[0], dims[1]
    ncell = dims[0] * dims[1] * dims[2]
    for c in range(ncell + 1):
        cell_start[c] = 0
    xmax = 0.0
    for i in range(n):
        c = 0
        for a in range(3):
            if abs(x[i, a]) > xmax:
                xmax = abs(x[i, a])
            na = dims[a]
            w = math.floor(x[i, a] / box[a])
            v = x[i, a] - w * box[a]
            j = int(v / (box[a] / na))
            if j < 0:
                j = 0
            elif j > na - 1:
                j = na - 1
            if a == 0:
                c = j
            elif a == 1:
                c += j * nx
            else:
                c += j * nx * ny
        cell_of[i] = c
        cell_start[c + 1] += 1
    for c in range(ncell):
        cell_start[c + 1] += cell_start[c]
    for c in range(ncell):
        cursor[c] = cell_start[c]
    for i in range(n):
        c = cell_of[i]
        k = cursor[c]
        order[k] = i
        for a in range(3):
            w = math.floor(x[i, a] / box[a])
            xs[k, a] = x[i, a] - w * box[a]
            ns[k, a] = w
        cursor[c] = k + 1
    return xmax


@njit(nogil=True, cache=True)
def _list_chunk(ch, chunks, box, dims, cell_start, order, xs, ns, offsets, fiber_id, related_path, rl,
                mcap, bcap, base, lim, redo, run_q, run_m, rpos, rcnt, need, spill):
    """Runs of the balls in the cells ``chunks[ch]:chunks[ch+1]``, written to ``base[ch]:lim[ch]``.

    A ball whose runs do not fit any more is left out (``rpos[p] = -1``); ``spill[ch]`` counts their runs
    and a second call with ``redo`` set writes only those balls (to the spill area the caller gives).

    For every cell the balls of its (up to 27) neighbour cells are gathered once, shifted to the periodic
    image next to the cell, into a local buffer; every ball of the cell then scans that buffer without
    branches. ``rpos[p]``/``rcnt[p]`` get where ball p's runs are; ``need[ch]`` the number of runs of the
    chunk (written only while they fit), or -1 (image shift beyond 8 bits), -2 (more than ``mcap`` pieces
    for one ball) or -3 (more than ``bcap`` candidates for one cell).
    """
    nx, ny, nz = dims[0], dims[1], dims[2]
    lx, ly, lz = box[0], box[1], box[2]
    ilx, ily, ilz = 1.0 / lx, 1.0 / ly, 1.0 / lz
    fullx, fully, fullz = nx == 1, ny == 1, nz == 1
    rl2 = rl * rl
    bx = np.empty(bcap)
    by = np.empty(bcap)
    bz = np.empty(bcap)
    bs = np.empty(bcap, dtype=np.int64)
    bkx = np.empty(bcap, dtype=np.int64)
    bky = np.empty(bcap, dtype=np.int64)
    bkz = np.empty(bcap, dtype=np.int64)
    d2b = np.empty(bcap)
    hl = np.empty(bcap, dtype=np.int64)
    mq = np.empty(mcap, dtype=np.int64)
    ml = np.empty(mcap, dtype=np.int64)
    mc = np.empty(mcap, dtype=np.int64)
    pos = 0
    total = 0
    unplaced = 0
    flag = 0
    b0 = base[ch]
    cap = lim[ch] - b0
    for c in range(chunks[ch], chunks[ch + 1]):
        if cell_start[c + 1] == cell_start[c]:
            continue
        if redo:
            todo_cell = False
            for sp in range(cell_start[c], cell_start[c + 1]):
                if rpos[order[sp]] == -1:
                    todo_cell = True
            if not todo_cell:
                continue
        ix = c % nx
        iy = (c // nx) % ny
        iz = c // (nx * ny)
        # gather the neighbourhood
        m = 0
        for dz in range(-1, 2):
            if fullz and dz != 0:
                continue
            jzu = iz + dz
            jz = jzu % nz
            wz = (jzu - jz) // nz
            for dy in range(-1, 2):
                if fully and dy != 0:
                    continue
                jyu = iy + dy
                jy = jyu % ny
                wy = (jyu - jy) // ny
                for dx in range(-1, 2):
                    if fullx and dx != 0:
                        continue
                    jxu = ix + dx
                    jx = jxu % nx
                    wx = (jxu - jx) // nx
                    cc = (jz * ny + jy) * nx + jx
                    s0 = cell_start[cc]
                    s1 = cell_start[cc + 1]
                    if m + (s1 - s0) > bcap:
                        flag = -3
                        break
                    sxo = wx * lx
                    syo = wy * ly
                    szo = wz * lz
                    for s in range(s0, s1):
                        bx[m] = np.float64(xs[s, 0]) + sxo
                        by[m] = np.float64(xs[s, 1]) + syo
                        bz[m] = np.float64(xs[s, 2]) + szo
                        bs[m] = s
                        bkx[m] = wx - ns[s, 0]
                        bky[m] = wy - ns[s, 1]
                        bkz[m] = wz - ns[s, 2]
                        m += 1
        if flag != 0:
            break
        for sp in range(cell_start[c], cell_start[c + 1]):
            p = order[sp]
            if redo and rpos[p] != -1:
                continue  # spill pass: written in the first pass
            pxw, pyw, pzw = np.float64(xs[sp, 0]), np.float64(xs[sp, 1]), np.float64(xs[sp, 2])
            npx, npy, npz = ns[sp, 0], ns[sp, 1], ns[sp, 2]
            f = fiber_id[p]
            ex_lo = max(offsets[f], p - related_path)
            ex_hi = min(offsets[f + 1] - 1, p + related_path)
            # distances (no branches), then the hits
            for i in range(m):
                ddx = pxw - bx[i]
                ddy = pyw - by[i]
                ddz = pzw - bz[i]
                if fullx:
                    ddx -= lx * math.floor(ddx * ilx + 0.5)
                if fully:
                    ddy -= ly * math.floor(ddy * ily + 0.5)
                if fullz:
                    ddz -= lz * math.floor(ddz * ilz + 0.5)
                d2b[i] = ddx * ddx + ddy * ddy + ddz * ddz
            nh = 0
            for i in range(m):
                hl[nh] = i
                nh += 1 if d2b[i] < rl2 else 0
            nm = 0
            for h in range(nh):
                i = hl[h]
                q = np.int64(order[bs[i]])
                if q >= ex_lo and q <= ex_hi:
                    continue
                kx = bkx[i] + npx
                ky = bky[i] + npy
                kz = bkz[i] + npz
                if fullx:
                    kx += int(math.floor((pxw - bx[i]) * ilx + 0.5))
                if fully:
                    ky += int(math.floor((pyw - by[i]) * ily + 0.5))
                if fullz:
                    kz += int(math.floor((pzw - bz[i]) * ilz + 0.5))
                if abs(kx) >= KBIAS or abs(ky) >= KBIAS or abs(kz) >= KBIAS:
                    flag = -1
                    continue
                code = (kx + KBIAS) | ((ky + KBIAS) << 8) | ((kz + KBIAS) << 16)
                if nm > 0 and q == mq[nm - 1] + ml[nm - 1] and code == mc[nm - 1] and ml[nm - 1] < MAX_RUN:
                    ml[nm - 1] += 1
                else:
                    if nm == mcap:
                        flag = -2
                        break
                    mq[nm] = q
                    ml[nm] = 1
                    mc[nm] = code
                    nm += 1
            # sort the pieces by first ball (they are disjoint)
            for i in range(1, nm):
                vq, vl, vc = mq[i], ml[i], mc[i]
                j = i - 1
                while j >= 0 and mq[j] > vq:
                    mq[j + 1] = mq[j]
                    ml[j + 1] = ml[j]
                    mc[j + 1] = mc[j]
                    j -= 1
                mq[j + 1] = vq
                ml[j + 1] = vl
                mc[j + 1] = vc
            # merge neighbours (same image, small gap holding no related ball), in place
            nr = 0
            i = 0
            while i < nm:
                cq, cl, cc_ = mq[i], ml[i], mc[i]
                i += 1
                while i < nm:
                    gap_lo = cq + cl
                    gap_hi = mq[i] - 1
                    if (mc[i] != cc_ or gap_hi - gap_lo + 1 > RUN_GAP or mq[i] + ml[i] - cq > MAX_RUN
                            or (gap_hi >= gap_lo and gap_lo <= ex_hi and gap_hi >= ex_lo)):
                        break
                    cl = mq[i] + ml[i] - cq
                    i += 1
                mq[nr] = cq
                ml[nr] = cl
                mc[nr] = cc_
                nr += 1
            total += nr
            if pos + nr > cap:
                rpos[p] = -1  # does not fit: the spill pass writes it
                rcnt[p] = nr
                unplaced += nr
                continue
            rpos[p] = b0 + pos
            rcnt[p] = nr
            for j in range(nr):
                run_q[b0 + pos + j] = mq[j]
                run_m[b0 + pos + j] = ml[j] | (mc[j] << 8)
            pos += nr
    if flag != 0:
        need[ch] = flag
    elif redo:
        need[ch] = pos
    else:
        need[ch] = total
        spill[ch] = unplaced


@njit(nogil=True, cache=True, parallel=True)
def _list_pass_par(todo, chunks, box, dims, cell_start, order, xs, ns, offsets, fiber_id, related_path, rl,
                   mcap, bcap, base, lim, redo, run_q, run_m, rpos, rcnt, need, spill):
    for t in prange(todo.shape[0]):
        _list_chunk(todo[t], chunks, box, dims, cell_start, order, xs, ns, offsets, fiber_id, related_path, rl,
                    mcap, bcap, base, lim, redo, run_q, run_m, rpos, rcnt, need, spill)


@njit(nogil=True, cache=True)
def _list_pass_ser(todo, chunks, box, dims, cell_start, order, xs, ns, offsets, fiber_id, related_path, rl,
                   mcap, bcap, base, lim, redo, run_q, run_m, rpos, rcnt, need, spill):
    for t in range(todo.shape[0]):
        _list_chunk(todo[t], chunks, box, dims, cell_start, order, xs, ns, offsets, fiber_id, related_path, rl,
                    mcap, bcap, base, lim, redo, run_q, run_m, rpos, rcnt, need, spill)


class VerletList:
    """Run-length Verlet list of non-related pairs closer than ``rl`` (see the notes above).

    The runs are stored chunk by chunk as the build made them (chunks of cells, with a little room left at
    the end of each chunk), so there is no second copy: ball p's runs are
    ``run_q[rpos[p] : rpos[p] + rcnt[p]]`` (and ``run_m`` alike).

    Attributes
    ----------
    rpos : ndarray (N,) int32 or int64
        Position of ball p's first run.
    rcnt : ndarray (N,) uint16
        Number of runs of ball p.
    run_q : ndarray int32
        First ball of each run.
    run_m : ndarray uint32
        Run length (bits 0-7) and image shifts (bits 8-31).
    """

    def __init__(self) -> None:
        self.rpos = np.zeros(0, dtype=np.int32)
        self.rcnt = np.zeros(0, dtype=np.uint16)
        self.run_q = np.zeros(0, dtype=np.int32)
        self.run_m = np.zeros(0, dtype=np.uint32)
        self.runs_per_ball = 3.5  # first guess of the room per chunk; then taken from the last build
        self.piece_cap = 64
        self.n_runs = 0
        self.rl = 0.0
        self.builds = 0

    def clear(self) -> None:
        self.run_q = np.zeros(0, dtype=np.int32)
        self.run_m = np.zeros(0, dtype=np.uint32)
        self.rl = 0.0

    def build(self, x: np.ndarray, box: np.ndarray, offsets: np.ndarray, fiber_id: np.ndarray,
              related_path: int, rl: float, parallel: bool = True) -> float:
        """(Re)build the list for centres ``x`` and list radius ``rl``; returns the largest ``|x|`` component.

        Every pair closer than ``rl`` is covered; the cell scan runs on float32 copies of the wrapped centres
        with a margin far above their rounding, so the list may hold a few pairs slightly farther apart.
        """
        n = x.shape[0]
        box = np.ascontiguousarray(box, dtype=np.float64)
        self.clear()  # drop the old runs first (peak memory)
        dims = list_grid(box, rl, n)
        ncell = int(np.prod(dims))
        cell_start = np.empty(ncell + 1, dtype=np.int64)
        order = np.empty(n, dtype=np.int32 if n < 2**31 else np.int64)
        xs = np.empty((n, 3), dtype=np.float32)
        periods = (max(float(x.max()), -float(x.min())) / float(box.min()) + 2.0) if n else 0.0
        ns = np.empty((n, 3), dtype=np.int8 if periods < 120 else (np.int16 if periods < 32000 else np.int32))
        cell_of = np.empty(n, dtype=np.int32)
        cursor = np.empty(ncell, dtype=np.int64)
        xmax = float(_list_sort(x, box, dims, cell_start, order, xs, ns, cell_of, cursor))
        del cell_of, cursor
        rl_scan = float(rl) + 1e-6 * float(box.max())  # float32 wrapped centres are off by <= 6e-8 box
        # chunks of consecutive cells with about LIST_BLOCK balls each
        marks = np.arange(LIST_BLOCK, n, LIST_BLOCK)
        chunks = np.unique(np.concatenate([[0], np.searchsorted(cell_start[1:], marks, side="left") + 1, [ncell]]))
        chunks = chunks.astype(np.int64)
        nch = chunks.shape[0] - 1
        counts = np.diff(cell_start)
        reach_cells = int(np.prod(np.where(dims > 1, 3, 1)))
        bcap = max(1, int(counts.max()) * reach_cells if n else 1)
        need = np.zeros(nch, dtype=np.int64)
        spill = np.zeros(nch, dtype=np.int64)
        balls_per_chunk = np.diff(cell_start[chunks])
        # room per chunk: the mean runs per ball of the last build plus 3 %; balls that do not fit go to a
        # spill area at the end (about 5 %), written by a second, small pass
        caps = (self.runs_per_ball * 1.03 * balls_per_chunk).astype(np.int64) + 8
        self.rcnt = np.zeros(n, dtype=np.uint16)
        self.rpos = np.zeros(0, dtype=np.int32)
        run = _list_pass_par if parallel else _list_pass_ser
        args = (chunks, box, dims, cell_start, order, xs, ns, offsets, fiber_id, int(related_path), rl_scan)
        spill_room = int(0.05 * float(caps.sum())) + 64
        while True:
            base = np.zeros(nch + 1, dtype=np.int64)
            np.cumsum(caps, out=base[1:])
            lim = base[1:].copy()
            spill0 = int(base[-1])
            total = spill0 + spill_room
            if self.rpos.shape[0] != n or (total >= 2**31 and self.rpos.dtype != np.int64):
                self.rpos = np.zeros(n, dtype=np.int32 if total < 2**31 else np.int64)
            run_q = np.empty(max(total, 1), dtype=np.int32)
            run_m = np.empty(max(total, 1), dtype=np.uint32)
            todo = np.arange(nch, dtype=np.int64)
            run(todo, *args, self.piece_cap, bcap, base, lim, False, run_q, run_m, self.rpos, self.rcnt, need, spill)
            if nch and (need == -1).any():
                raise ValueError("ball centres lie 128 or more periods apart; cannot build the neighbour list")
            if nch and (need == -2).any():
                self.piece_cap *= 4
                continue
            if nch and (need == -3).any():  # cannot happen: bcap is an upper bound
                bcap *= 2
                continue
            if int(spill.sum()) <= spill_room:
                break
            # first build, or a much denser state: once more with room (the pass counted every chunk)
            caps = np.maximum(caps, (need * 1.03).astype(np.int64) + 8)
            spill_room = int(0.05 * float(caps.sum())) + 64
            del run_q, run_m
        over = np.nonzero(spill)[0]
        if over.size:
            starts = spill0 + np.concatenate([[0], np.cumsum(spill[over])[:-1]])
            base[over] = starts
            lim[over] = starts + spill[over]
            done = np.zeros(nch, dtype=np.int64)
            _list_pass_ser(over.astype(np.int64), *args, self.piece_cap, bcap, base, lim, True, run_q, run_m,
                           self.rpos, self.rcnt, done, spill)
        self.run_q = run_q
        self.run_m = run_m
        self.n_runs = int(need.sum())
        self.spilled = int(spill.sum())
        if n:
            self.runs_per_ball = self.n_runs / n
        self.rl = float(rl)
        self.builds += 1
        return xmax

    @property
    def nbytes(self) -> int:
        return int(self.rpos.nbytes + self.rcnt.nbytes + self.run_q.nbytes + self.run_m.nbytes)

    def pairs(self) -> np.ndarray:
        """Every (p, q) the list covers, p's partners ascending (for tests)."""
        out = []
        for p in range(self.rpos.shape[0]):
            a = int(self.rpos[p])
            for k in range(a, a + int(self.rcnt[p])):
                q0 = int(self.run_q[k])
                ln = int(self.run_m[k]) & 0xFF
                out.extend((p, q) for q in range(q0, q0 + ln))
        return np.array(out, dtype=np.int64).reshape(-1, 2)
