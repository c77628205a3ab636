"""Periodic voxelisation of a system of balls (binary union or labels) and the voxel volume fraction.

The window ``[0, box)`` is periodic on all three axes and is cut into ``nx * ny * nz`` voxels of size
``(hx, hy, hz) = box / (nx, ny, nz)``. Voxel ``(iz, iy, ix)`` has its centre at
``((ix + 0.5) hx, (iy + 0.5) hy, (iz + 0.5) hz)`` and lies inside a ball when that centre is within distance
``r`` of the ball centre under the periodic minimum image. Images are returned in C order with axes
``(z, y, x)``, the layout of a TIFF stack.

Algorithm
---------
Ball centres are wrapped into the window and every ball is binned (counting sort) into the z-planes it
touches, each plane entry keeping the *unwrapped* plane index so that periodic images are explicit. The
planes are then processed in parallel (``prange``), each plane by exactly one iteration that writes only that
plane, so the result does not depend on the number of threads. Within a plane, for every ball and every row
``iy`` the x-range of covered voxels is computed analytically (span filling) and its two end points are
checked against the exact predicate ``dx^2 + dy^2 + dz^2 <= r^2``.

Inclusion under the minimum image is the same as inclusion in the union of all periodic images of the ball,
and the minimum-image depth ``r - d`` is the largest depth over all images. Per axis, the minimum-image offset
lies in ``[-L/2, L/2]``, so it is enough to visit the unwrapped indices within ``min(r, L/2)`` (plus one voxel
of slack) of the centre. A ball with a radius larger than half the window is therefore handled exactly: its
rows that would span more than half the window fall back to testing every voxel of the clamped range.
"""

from __future__ import annotations

import math
from numbers import Integral, Real

import numpy as np
from numba import njit, prange

from engine.errors import ConfigError

__all__ = ["grid_shape", "voxelize", "volume_fraction"]


# ----------------------------------------------------------------------------------------------------------------
# grid


def _check_box(box) -> np.ndarray:
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (3,) or not np.all(np.isfinite(b)) or np.any(b <= 0.0):
        raise ConfigError("box", box, "the window must be 3 finite positive side lengths")
    return b


def grid_shape(
    box, voxel_size: float | None = None, shape=None
) -> tuple[tuple[int, int, int], tuple[float, float, float]]:
    """Voxel counts and spacing of the periodic grid over the window.

    Parameters
    ----------
    box : array_like (3,)
        Window sides ``(wx, wy, wz)``.
    voxel_size : float, optional
        Target voxel edge (> 0). The counts are ``n_i = max(1, round(box_i / voxel_size))``, so the actual
        spacing ``box_i / n_i`` is as close to ``voxel_size`` as an integer count allows.
    shape : sequence of 3 int, optional
        Voxel counts ``(nx, ny, nz)`` (all > 0), given in x, y, z order.

    Returns
    -------
    (nx, ny, nz) : tuple of int
        Voxel counts along x, y and z.
    (hx, hy, hz) : tuple of float
        Spacing ``box / n``.

    Raises
    ------
    ConfigError
        Exactly one of ``voxel_size`` and ``shape`` must be given (key ``"voxel_size"`` when neither or both
        are given); a bad ``voxel_size`` names ``"voxel_size"``, a bad ``shape`` names ``"shape"``, a bad
        ``box`` names ``"box"``.
    """
    b = _check_box(box)
    if (voxel_size is None) == (shape is None):
        raise ConfigError("voxel_size", (voxel_size, shape), "give exactly one of voxel_size and shape")
    if voxel_size is not None:
        if isinstance(voxel_size, bool) or not isinstance(voxel_size, Real):
            raise ConfigError("voxel_size", voxel_size, "must be a number > 0")
        v = float(voxel_size)
        if not math.isfinite(v) or v <= 0.0:
            raise ConfigError("voxel_size", voxel_size, "must be a finite number > 0")
        q = b / v
        if not np.all(np.isfinite(q)) or np.any(q > 2.0**31):
            raise ConfigError("voxel_size", voxel_size, "is too small for the window (more than 2^31 voxels per axis)")
        n = tuple(max(1, int(round(float(qi)))) for qi in q)
    else:
        try:
            items = list(shape)
        except TypeError:
            raise ConfigError("shape", shape, "must be 3 positive integers (nx, ny, nz)") from None
        if len(items) != 3 or any(isinstance(s, bool) or not isinstance(s, Integral) or s <= 0 for s in items):
            raise ConfigError("shape", shape, "must be 3 positive integers (nx, ny, nz)")
        if any(s > 2**31 for s in items):
            raise ConfigError("shape", shape, "at most 2^31 voxels per axis")
        n = tuple(int(s) for s in items)
    h = tuple(float(b[i] / n[i]) for i in range(3))
    return (n[0], n[1], n[2]), (h[0], h[1], h[2])


# ----------------------------------------------------------------------------------------------------------------
# numba kernels


@njit(nogil=True, cache=True)
def _axis_range(c, hw, h):
    """Unwrapped voxel indices whose centres may lie within ``hw`` of ``c`` (one voxel of slack each side)."""
    lo = math.ceil((c - hw) / h - 0.5) - 1
    hi = math.floor((c + hw) / h - 0.5) + 1
    return lo, hi


@njit(nogil=True, cache=True)
def _bin_planes(cz, r, hz, nz, lz):
    """Counting sort of (ball, unwrapped z index) entries by the wrapped z-plane they touch."""
    n = cz.shape[0]
    half = 0.5 * lz
    counts = np.zeros(nz + 1, dtype=np.int64)
    for b in range(n):
        lo, hi = _axis_range(cz[b], min(r[b], half), hz)
        for k in range(lo, hi + 1):
            counts[k % nz + 1] += 1
    starts = np.zeros(nz + 1, dtype=np.int64)
    for i in range(nz):
        starts[i + 1] = starts[i] + counts[i + 1]
    fill = starts[:nz].copy()
    ent_ball = np.empty(starts[nz], dtype=np.int64)
    ent_k = np.empty(starts[nz], dtype=np.int64)
    for b in range(n):
        lo, hi = _axis_range(cz[b], min(r[b], half), hz)
        for k in range(lo, hi + 1):
            iz = k % nz
            p = fill[iz]
            ent_ball[p] = b
            ent_k[p] = k
            fill[iz] = p + 1
    return starts, ent_ball, ent_k


@njit(nogil=True, cache=True)
def _x_span(cx, dyz2, r2, hx, half_x):
    """Covered unwrapped x-range ``[a, b]`` of one row, and whether the row must be tested voxel by voxel.

    When the half chord is at least half the window the range is clamped to ``half_x`` (plus slack) and the
    caller has to test every voxel (``exact`` False). Otherwise both end points satisfy the exact predicate.
    """
    w = math.sqrt(r2 - dyz2)
    if w >= half_x:
        a, b = _axis_range(cx, half_x, hx)
        return a, b, False
    a = math.ceil((cx - w) / hx - 0.5)
    b = math.floor((cx + w) / hx - 0.5)
    # make both ends agree with the exact predicate dx^2 + dyz2 <= r2 (the sqrt estimate may be off by an ulp)
    while a <= b:
        dx = (a + 0.5) * hx - cx
        if dx * dx + dyz2 <= r2:
            break
        a += 1
    while True:
        dx = (a - 0.5) * hx - cx
        if dx * dx + dyz2 > r2:
            break
        a -= 1
    while b >= a:
        dx = (b + 0.5) * hx - cx
        if dx * dx + dyz2 <= r2:
            break
        b -= 1
    while True:
        dx = (b + 1.5) * hx - cx
        if dx * dx + dyz2 > r2:
            break
        b += 1
    return a, b, True


@njit(nogil=True, cache=True)
def _plane_binary(plane, iz, starts, ent_ball, ent_k, cx, cy, cz, r, h, n, half):
    """Union of all balls binned into plane ``iz``; sets covered voxels of ``plane`` (ny, nx) to 1."""
    hx, hy, hz = h[0], h[1], h[2]
    nx, ny = n[0], n[1]
    for e in range(starts[iz], starts[iz + 1]):
        bi = ent_ball[e]
        rb = r[bi]
        r2 = rb * rb
        dz = (ent_k[e] + 0.5) * hz - cz[bi]
        dz2 = dz * dz
        if dz2 > r2:
            continue
        cyb = cy[bi]
        cxb = cx[bi]
        y0, y1 = _axis_range(cyb, min(math.sqrt(r2 - dz2), half[1]), hy)
        for ky in range(y0, y1 + 1):
            dy = (ky + 0.5) * hy - cyb
            dyz2 = dy * dy + dz2
            if dyz2 > r2:
                continue
            row = plane[ky % ny]
            a, b, exact = _x_span(cxb, dyz2, r2, hx, half[0])
            if exact:
                if b - a + 1 >= nx:
                    row[:] = 1
                    continue
                ix = a % nx
                for _ in range(b - a + 1):
                    row[ix] = 1
                    ix += 1
                    if ix == nx:
                        ix = 0
            else:
                ix = a % nx
                for kx in range(a, b + 1):
                    dx = (kx + 0.5) * hx - cxb
                    if dx * dx + dyz2 <= r2:
                        row[ix] = 1
                    ix += 1
                    if ix == nx:
                        ix = 0


@njit(nogil=True, cache=True)
def _plane_labels(plane, best, iz, starts, ent_ball, ent_k, cx, cy, cz, r, lab1, h, n, half):
    """Deepest-ball labels of plane ``iz``: ``plane`` (ny, nx) must be zero on entry; ``best`` is scratch."""
    hx, hy, hz = h[0], h[1], h[2]
    nx, ny = n[0], n[1]
    for e in range(starts[iz], starts[iz + 1]):
        bi = ent_ball[e]
        rb = r[bi]
        r2 = rb * rb
        dz = (ent_k[e] + 0.5) * hz - cz[bi]
        dz2 = dz * dz
        if dz2 > r2:
            continue
        lab = lab1[bi]
        cyb = cy[bi]
        cxb = cx[bi]
        y0, y1 = _axis_range(cyb, min(math.sqrt(r2 - dz2), half[1]), hy)
        for ky in range(y0, y1 + 1):
            dy = (ky + 0.5) * hy - cyb
            dyz2 = dy * dy + dz2
            if dyz2 > r2:
                continue
            iy = ky % ny
            row = plane[iy]
            brow = best[iy]
            a, b, exact = _x_span(cxb, dyz2, r2, hx, half[0])
            ix = a % nx
            for kx in range(a, b + 1):
                dx = (kx + 0.5) * hx - cxb
                d2 = dx * dx + dyz2
                if exact or d2 <= r2:
                    depth = rb - math.sqrt(d2)
                    cur = row[ix]
                    if cur == 0 or depth > brow[ix] or (depth == brow[ix] and lab < cur):
                        row[ix] = lab
                        brow[ix] = depth
                ix += 1
                if ix == nx:
                    ix = 0


@njit(nogil=True, cache=True, parallel=True)
def _voxelize_binary(out, starts, ent_ball, ent_k, cx, cy, cz, r, h, n, half):
    for iz in prange(out.shape[0]):
        _plane_binary(out[iz], iz, starts, ent_ball, ent_k, cx, cy, cz, r, h, n, half)


@njit(nogil=True, cache=True, parallel=True)
def _voxelize_labels(out, starts, ent_ball, ent_k, cx, cy, cz, r, lab1, h, n, half):
    ny, nx = out.shape[1], out.shape[2]
    for iz in prange(out.shape[0]):
        if starts[iz + 1] > starts[iz]:
            best = np.empty((ny, nx), dtype=np.float64)
            _plane_labels(out[iz], best, iz, starts, ent_ball, ent_k, cx, cy, cz, r, lab1, h, n, half)


@njit(nogil=True, cache=True, parallel=True)
def _count_union(nz, starts, ent_ball, ent_k, cx, cy, cz, r, h, n, half):
    """Covered voxels per z-plane, with one (ny, nx) scratch plane per iteration instead of the whole image."""
    counts = np.zeros(nz, dtype=np.int64)
    for iz in prange(nz):
        if starts[iz + 1] > starts[iz]:
            plane = np.zeros((n[1], n[0]), dtype=np.uint8)
            _plane_binary(plane, iz, starts, ent_ball, ent_k, cx, cy, cz, r, h, n, half)
            c = 0
            for iy in range(n[1]):
                for ix in range(n[0]):
                    c += plane[iy, ix]
            counts[iz] = c
    return counts


# ----------------------------------------------------------------------------------------------------------------
# public API


def _prepare(x, r, box, voxel_size, shape):
    b = _check_box(box)
    (nx, ny, nz), (hx, hy, hz) = grid_shape(b, voxel_size=voxel_size, shape=shape)
    x = np.asarray(x, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"x must have shape (N, 3), got {x.shape}")
    if r.shape != (x.shape[0],):
        raise ValueError(f"r must have shape ({x.shape[0]},), got {r.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("x must be finite")
    if not np.all(np.isfinite(r)) or np.any(r < 0.0):
        raise ValueError("r must be finite and >= 0")
    xw = np.mod(x, b)  # wrap the unwrapped centres into [0, box]
    cx = np.ascontiguousarray(xw[:, 0])
    cy = np.ascontiguousarray(xw[:, 1])
    cz = np.ascontiguousarray(xw[:, 2])
    n = np.array([nx, ny, nz], dtype=np.int64)
    h = np.array([hx, hy, hz], dtype=np.float64)
    half = 0.5 * n * h  # half of the periodic length of the voxel lattice along each axis
    starts, ent_ball, ent_k = _bin_planes(cz, r, hz, nz, float(nz * hz))
    return (nx, ny, nz), (starts, ent_ball, ent_k, cx, cy, cz, r, h, n, half)


def voxelize(
    x: np.ndarray,
    r: np.ndarray,
    box,
    *,
    voxel_size: float | None = None,
    shape=None,
    labels: np.ndarray | None = None,
) -> np.ndarray:
    """Periodic voxel image of a system of balls.

    Parameters
    ----------
    x : ndarray (N, 3) float64
        Ball centres; they may lie outside the window (unwrapped chains) and are wrapped periodically.
    r : ndarray (N,) float64
        Ball radii (>= 0). A radius larger than half the window is allowed.
    box : array_like (3,)
        Window sides; the window is ``[0, box)`` and periodic.
    voxel_size : float, optional
        Target voxel edge; see `grid_shape`. Exactly one of ``voxel_size`` and ``shape`` is required.
    shape : sequence of 3 int, optional
        Voxel counts ``(nx, ny, nz)``.
    labels : ndarray (N,) int, optional
        Non-negative label of every ball (e.g. its fiber id).

    Returns
    -------
    ndarray (nz, ny, nx)
        Without ``labels``: uint8, 1 inside the union of the balls and 0 in the matrix. With ``labels``: the
        voxel value is ``labels[ball] + 1`` (0 = matrix), dtype uint16 if ``labels.max() + 1 < 65536`` else
        uint32. Where balls of different labels overlap, a voxel takes the label of the ball that contains it
        most deeply (largest ``r - distance``), ties to the smaller label, so the image is deterministic and
        independent of the ball order and the number of threads.

    Raises
    ------
    ConfigError
        Bad ``voxel_size``, ``shape`` or ``box`` (see `grid_shape`).
    ValueError
        Arrays of the wrong shape, non-finite values, negative radii or bad labels.
    """
    (nx, ny, nz), args = _prepare(x, r, box, voxel_size, shape)
    if labels is None:
        out = np.zeros((nz, ny, nx), dtype=np.uint8)
        _voxelize_binary(out, *args)
        return out
    lab = np.asarray(labels)
    n_balls = args[3].shape[0]
    if lab.shape != (n_balls,):
        raise ValueError(f"labels must have shape ({n_balls},), got {lab.shape}")
    if n_balls and not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"labels must be integers, got dtype {lab.dtype}")
    top = int(lab.max()) + 1 if n_balls else 1
    if n_balls and int(lab.min()) < 0:
        raise ValueError("labels must be >= 0 (0 in the image is the matrix)")
    if top >= 2**32:
        raise ValueError(f"labels must be < 2^32 - 1, got max {top - 1}")
    dtype = np.uint16 if top < 65536 else np.uint32
    lab1 = (lab.astype(np.int64) + 1).astype(dtype)
    out = np.zeros((nz, ny, nx), dtype=dtype)
    starts, ent_ball, ent_k, cx, cy, cz, rr, h, n, half = args
    _voxelize_labels(out, starts, ent_ball, ent_k, cx, cy, cz, rr, lab1, h, n, half)
    return out


def volume_fraction(x: np.ndarray, r: np.ndarray, box, voxel_size: float | None = None, shape=None) -> float:
    """Fraction of the voxels of the periodic grid that lie inside the union of the balls.

    This is the measured volume fraction (the paper's "density"). The image is never allocated as a whole:
    every z-plane is rasterised into its own scratch plane and counted.

    Parameters
    ----------
    x, r, box, voxel_size, shape
        As in `voxelize`.

    Returns
    -------
    float
        Covered voxels divided by ``nx * ny * nz``; equals ``voxelize(...).mean()``.
    """
    (nx, ny, nz), args = _prepare(x, r, box, voxel_size, shape)
    counts = _count_union(nz, *args)
    return float(counts.sum()) / float(nx * ny * nz)
