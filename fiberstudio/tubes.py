"""Tube meshes around polylines, computed by a numba kernel (the geometry of the 3D view).

A tube is a sequence of rings of ``n_sides`` points around the polyline, joined by triangles, and closed
at both ends by a flat cap (a triangle fan). The rings sit at every ``stride``-th point of a polyline and at
its last point, so a level of detail costs no change of the line data. Ring ``q`` of a line has the centre
``c``, the radius ``r`` of its source point and the frame ``(u, v, t)``: ``t`` the unit tangent (central
difference of the neighbouring rings' centres), ``u`` the previous ring's ``u`` made perpendicular to ``t``
(a discrete parallel transport, so the tube does not twist) and ``v = t x u``. Side point ``s`` is
``c + r (cos a_s u + sin a_s v)`` with ``a_s = 2 pi s / n_sides``, its normal ``cos a_s u + sin a_s v``.

A one-point line (a fiber of a single ball) is a sphere of its radius instead: ``n_sides - 1`` rings on
one centre, ring ``j`` at the polar angle ``theta_j = pi j / n_sides`` about ``t``, so side point ``s`` is
``c + r (sin theta_j (cos a_s u + sin a_s v) - cos theta_j t)``, closed by the caps of its first and last
ring (``vtkTubeFilter`` would drop such a line; the model has such fibers, so the meshes keep them).

The topology (`TubeTopology`) depends only on the line starts, the stride and ``n_sides``; moving points
only need `tube_geometry`, which writes into the mesh's own point and normal arrays (float32). Triangles
are wound counter-clockwise seen from outside, so back faces can be culled.

The kernels are serial (``nogil``): they may run on the GUI thread while the packer's parallel kernels run
on the worker thread. 20,000 balls take about a millisecond. `chain_tangents` is the ball directions the
scene shows and colours by (the orientation colour mode), computed on every live frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["TubeTopology", "chain_tangents", "ring_stride", "tube_geometry", "tube_topology", "warm_up"]


@dataclass(frozen=True)
class TubeTopology:
    """Rings and triangles of the tubes around a set of polylines.

    Attributes
    ----------
    n_sides : int
        Points per ring.
    ring_src : ndarray of int64, shape (n_rings,)
        The polyline point at the centre of each ring.
    ring_starts : ndarray of int64, shape (n_tubes + 1,)
        Rings ``ring_starts[k]:ring_starts[k + 1]`` belong to tube ``k`` (each has at least two).
    point_src : ndarray of int64, shape (n_mesh_points,)
        The polyline point whose values (colour, scalars) a mesh point takes: the side points of ring ``q``
        are ``q * n_sides + s``, then the start and end cap points of tube ``k`` at
        ``(n_rings + 2 k) * n_sides + s`` and ``(n_rings + 2 k + 1) * n_sides + s``.
    triangles : ndarray of int64, shape (n_triangles, 3)
        Mesh point indices, counter-clockwise seen from outside.
    ring_sin, ring_cos : ndarray of float64, shape (n_rings,)
        Each ring's radius and its offset along the tangent, in units of the point's radius: 1 and 0 for a
        tube's rings, ``sin theta_j`` and ``-cos theta_j`` for a sphere's.
    """

    n_sides: int
    ring_src: np.ndarray
    ring_starts: np.ndarray
    point_src: np.ndarray
    triangles: np.ndarray
    ring_sin: np.ndarray
    ring_cos: np.ndarray

    @property
    def n_points(self) -> int:
        return int(self.point_src.size)


def ring_stride(radius: float, spacing: float, apart: float = 1.0) -> int:
    """A ring stride that keeps rings about ``apart`` radii apart (1 to 4): smooth tubes with fewer triangles.

    Parameters
    ----------
    radius, spacing : float
        A typical ball radius and distance between consecutive balls.
    apart : float, default 1.0
        The wanted distance of consecutive rings, in radii.
    """
    if not (spacing > 0.0 and math.isfinite(spacing) and radius > 0.0 and math.isfinite(radius)
            and apart > 0.0 and math.isfinite(apart)):
        return 1
    return int(min(4, max(1, round(apart * radius / spacing))))


def tube_topology(starts: np.ndarray, n_points: int, n_sides: int = 12, stride: int = 1) -> TubeTopology:
    """Rings and triangles for the polylines ``starts[k]:starts[k + 1]`` (the last one ends at ``n_points``).

    Parameters
    ----------
    starts : array of int
        First point of each polyline; the polylines are contiguous and in order.
    n_points : int
        Total number of polyline points.
    n_sides : int
        Points per ring, at least 3.
    stride : int
        A ring at every ``stride``-th point of a line, and at its last point.
    """
    n_sides = int(n_sides)
    stride = int(stride)
    if n_sides < 3:
        raise ValueError(f"n_sides must be at least 3, got {n_sides}")
    if stride < 1:
        raise ValueError(f"stride must be at least 1, got {stride}")
    st = np.asarray(starts, dtype=np.int64).reshape(-1)
    ends = np.append(st[1:], np.int64(n_points))
    counts = ends - st
    keep = counts >= 1
    st, counts = st[keep], counts[keep]
    ball = counts == 1  # a sphere
    # rings per line: points 0, stride, 2 stride, ... below count - 1, then the last point; a sphere's n_sides - 1
    n_r = np.where(ball, n_sides - 1, (counts - 2) // stride + 2)
    ring_starts = np.zeros(n_r.size + 1, dtype=np.int64)
    np.cumsum(n_r, out=ring_starts[1:])
    n_rings = int(ring_starts[-1])
    line = np.repeat(np.arange(n_r.size, dtype=np.int64), n_r)
    j = np.arange(n_rings, dtype=np.int64) - ring_starts[line]
    last = j == n_r[line] - 1
    on_ball = ball[line]
    ring_src = st[line] + np.where(on_ball, 0, np.where(last, counts[line] - 1, j * stride))
    theta = np.pi * (j + 1) / n_sides
    ring_sin = np.where(on_ball, np.sin(theta), 1.0)
    ring_cos = np.where(on_ball, -np.cos(theta), 0.0)

    s = np.arange(n_sides, dtype=np.int64)
    n_tubes = n_r.size
    first_ring = ring_starts[:-1]
    last_ring = ring_starts[1:] - 1
    point_src = np.concatenate([
        np.repeat(ring_src, n_sides),
        np.repeat(np.stack([ring_src[first_ring], ring_src[last_ring]], axis=1).reshape(-1), n_sides),
    ]) if n_tubes else np.zeros(0, dtype=np.int64)

    # sides: ring q to q + 1 within a tube; (a, b, c) and (b, d, c) face outwards
    q = np.nonzero(~last)[0]
    a = (q[:, None] * n_sides + s[None, :]).reshape(-1)
    b = (q[:, None] * n_sides + ((s + 1) % n_sides)[None, :]).reshape(-1)
    c = a + n_sides
    d = b + n_sides
    side = np.concatenate([np.stack([a, b, c], axis=1), np.stack([b, d, c], axis=1)])
    # caps: fans over each cap ring; the start cap faces -t, the end cap +t
    k = np.arange(n_tubes, dtype=np.int64)
    f = np.arange(n_sides - 2, dtype=np.int64)
    c0 = (n_rings + 2 * k) * n_sides
    c1 = c0 + n_sides
    start_cap = np.stack([np.repeat(c0, f.size), (c0[:, None] + f + 2).reshape(-1), (c0[:, None] + f + 1).reshape(-1)],
                         axis=1)
    end_cap = np.stack([np.repeat(c1, f.size), (c1[:, None] + f + 1).reshape(-1), (c1[:, None] + f + 2).reshape(-1)],
                       axis=1)
    triangles = np.ascontiguousarray(np.concatenate([side, start_cap, end_cap]).astype(np.int64))
    return TubeTopology(n_sides, ring_src, ring_starts, point_src.astype(np.int64), triangles,
                        np.ascontiguousarray(ring_sin, dtype=np.float64),
                        np.ascontiguousarray(ring_cos, dtype=np.float64))


@njit(nogil=True, cache=True)
def _geometry(pts, radius, ring_src, ring_starts, ring_sin, ring_cos, cos_a, sin_a, out_pts,
              out_nrm):  # pragma: no cover - numba
    ns = cos_a.size
    n_rings = ring_src.size
    for k in range(ring_starts.size - 1):
        q0 = ring_starts[k]
        q1 = ring_starts[k + 1]
        ux = 1.0
        uy = 0.0
        uz = 0.0
        tx = 0.0
        ty = 0.0
        tz = 1.0
        for q in range(q0, q1):
            i = ring_src[q]
            ip = ring_src[q - 1] if q > q0 else i
            jn = ring_src[q + 1] if q < q1 - 1 else i
            dx = pts[jn, 0] - pts[ip, 0]
            dy = pts[jn, 1] - pts[ip, 1]
            dz = pts[jn, 2] - pts[ip, 2]
            ln = math.sqrt(dx * dx + dy * dy + dz * dz)
            if ln > 0.0:  # else: keep the previous tangent (two rings on one point)
                tx = dx / ln
                ty = dy / ln
                tz = dz / ln
            # carry u over and make it perpendicular to t; start (or restart) from the axis least along t
            if q > q0:
                p = ux * tx + uy * ty + uz * tz
                ux -= p * tx
                uy -= p * ty
                uz -= p * tz
                lu = math.sqrt(ux * ux + uy * uy + uz * uz)
            else:
                lu = 0.0
            if lu < 1e-6:
                ax = abs(tx)
                ay = abs(ty)
                az = abs(tz)
                if ax <= ay and ax <= az:  # u = e_x x t ... made perpendicular: e - (e.t) t
                    ux, uy, uz = 1.0 - tx * tx, -tx * ty, -tx * tz
                elif ay <= az:
                    ux, uy, uz = -ty * tx, 1.0 - ty * ty, -ty * tz
                else:
                    ux, uy, uz = -tz * tx, -tz * ty, 1.0 - tz * tz
                lu = math.sqrt(ux * ux + uy * uy + uz * uz)
            ux /= lu
            uy /= lu
            uz /= lu
            vx = ty * uz - tz * uy
            vy = tz * ux - tx * uz
            vz = tx * uy - ty * ux
            cx = pts[i, 0]
            cy = pts[i, 1]
            cz = pts[i, 2]
            rr = radius[i]
            first = q == q0
            final = q == q1 - 1
            sr = ring_sin[q]
            cr = ring_cos[q]
            for s in range(ns):
                nx = sr * (cos_a[s] * ux + sin_a[s] * vx) + cr * tx
                ny = sr * (cos_a[s] * uy + sin_a[s] * vy) + cr * ty
                nz = sr * (cos_a[s] * uz + sin_a[s] * vz) + cr * tz
                px = cx + rr * nx
                py = cy + rr * ny
                pz = cz + rr * nz
                m = q * ns + s
                out_pts[m, 0] = px
                out_pts[m, 1] = py
                out_pts[m, 2] = pz
                out_nrm[m, 0] = nx
                out_nrm[m, 1] = ny
                out_nrm[m, 2] = nz
                if first or final:
                    m = (n_rings + 2 * k + (1 if final else 0)) * ns + s
                    out_pts[m, 0] = px
                    out_pts[m, 1] = py
                    out_pts[m, 2] = pz
                    sg = 1.0 if final else -1.0
                    out_nrm[m, 0] = sg * tx
                    out_nrm[m, 1] = sg * ty
                    out_nrm[m, 2] = sg * tz


def tube_geometry(topo: TubeTopology, points: np.ndarray, radius: np.ndarray, out_points: np.ndarray,
                  out_normals: np.ndarray) -> None:
    """Fill the mesh points and normals of ``topo`` for polyline ``points`` with per-point ``radius``.

    Parameters
    ----------
    topo : TubeTopology
        From `tube_topology` for the same lines.
    points : ndarray, shape (n_points, 3)
    radius : ndarray, shape (n_points,)
    out_points, out_normals : ndarray of float32 or float64, shape (topo.n_points, 3)
        Written in place (e.g. numpy views of a mesh's VTK arrays).
    """
    m = topo.n_points
    for name, a in (("out_points", out_points), ("out_normals", out_normals)):
        if a.shape != (m, 3):
            raise ValueError(f"{name} must have shape ({m}, 3), got {a.shape}")
    if m == 0:
        return
    ang = 2.0 * np.pi * np.arange(topo.n_sides) / topo.n_sides
    _geometry(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(radius, dtype=np.float64),
              topo.ring_src, topo.ring_starts, topo.ring_sin, topo.ring_cos, np.cos(ang), np.sin(ang), out_points,
              out_normals)


@njit(nogil=True, cache=True)
def _tangents(x, offsets, fallback, out):  # pragma: no cover - numba
    for f in range(offsets.size - 1):
        a = offsets[f]
        b = offsets[f + 1]
        px = 0.0  # the unit edge before ball i (0 at the fiber's start)
        py = 0.0
        pz = 0.0
        for i in range(a, b):
            ex = 0.0
            ey = 0.0
            ez = 0.0
            if i + 1 < b:
                ex = x[i + 1, 0] - x[i, 0]
                ey = x[i + 1, 1] - x[i, 1]
                ez = x[i + 1, 2] - x[i, 2]
                le = math.sqrt(ex * ex + ey * ey + ez * ez)
                if le > 0.0:
                    ex /= le
                    ey /= le
                    ez /= le
                else:
                    ex = 0.0
                    ey = 0.0
                    ez = 0.0
            tx = ex + px
            ty = ey + py
            tz = ez + pz
            lt = math.sqrt(tx * tx + ty * ty + tz * tz)
            if lt > 1e-12:
                out[i, 0] = tx / lt
                out[i, 1] = ty / lt
                out[i, 2] = tz / lt
            else:  # no edge (a single ball) or two opposite ones: the fallback direction, else +z
                fx = fallback[i, 0]
                fy = fallback[i, 1]
                fz = fallback[i, 2]
                lf = math.sqrt(fx * fx + fy * fy + fz * fz)
                if lf > 0.0:
                    out[i, 0] = fx / lf
                    out[i, 1] = fy / lf
                    out[i, 2] = fz / lf
                else:
                    out[i, 0] = 0.0
                    out[i, 1] = 0.0
                    out[i, 2] = 1.0
            px = ex
            py = ey
            pz = ez


def chain_tangents(x: np.ndarray, offsets: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Unit local tangent of every ball of the chains ``x[offsets[k]:offsets[k + 1]]``.

    An inner ball takes the direction of the sum of its two unit edge vectors, an end ball that of its one
    edge. Where that sum is (almost) zero (a single-ball fiber, or a chain folded back on itself) the ball
    takes its row of ``fallback`` made unit, or +z where that row is zero or ``fallback`` is None.

    Parameters
    ----------
    x : ndarray (N, 3)
        Unwrapped centres.
    offsets : ndarray (F+1,)
        Fiber offsets (``offsets[-1] == N``).
    fallback : ndarray (N, 3), optional

    Returns
    -------
    ndarray (N, 3) float64
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    n = x.shape[0]
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    if offsets.size == 0 or offsets[0] != 0 or offsets[-1] != n or np.any(np.diff(offsets) < 0):
        raise ValueError(f"offsets must rise from 0 to {n}")
    fb = np.zeros((n, 3)) if fallback is None else np.ascontiguousarray(fallback, dtype=np.float64).reshape(n, 3)
    out = np.empty((n, 3))
    _tangents(x.reshape(n, 3), offsets, fb, out)
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels for the arrays the scene passes (float32 output)."""
    chain_tangents(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), np.array([0, 2]), np.zeros((2, 3)))
    topo = tube_topology(np.array([0]), 3, 3, 1)
    out = np.zeros((topo.n_points, 3), dtype=np.float32)
    tube_geometry(topo, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 2.0]]), np.ones(3), out, out.copy())
