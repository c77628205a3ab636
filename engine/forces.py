"""Force kernels of the force-biased packing (SPEC 3).

Every kernel is a *gather*: the iteration for ball ``p`` reads the current
configuration and writes only the slots of ``p``. There are no atomics and no
races, and each ball's sums run in a fixed order, so a step gives the same bits
with any number of threads. Sums over all balls are done in fixed blocks, also
thread-count independent.

The physics is written once. :func:`friction` (SPEC 3.2), :func:`_spring`
(3.3), :func:`angle_pull` and the friction shortcut of :func:`angle_bounds`
(3.4) make up :func:`_recover`, the recover force on one ball, which is inlined
both into the fused packing step (``step_par`` / ``step_ser``, over the
run-length Verlet list of ``engine.verlet``, partners in ascending index) and
into the reporting kernel behind :func:`recover_strengths`. :func:`_pair_add`
is the repulsion of one pair (3.1).

The fused step's inputs come in four named tuples, each documented where it is
defined: :class:`StepSystem` (the configuration it reads), :class:`StepForces`
(the force model's parameters), :class:`StepList` (the neighbour list, its
patch and run skip, as ``engine.neighbours.NeighbourList.view`` gives them)
and the outputs ``x_new`` and ``part``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from engine import tuning
from engine.prefetch import prefetch

# compiled into the kernels below (see engine.tuning: after a change there, delete numba's cache)
BLOCK = tuning.SUM_BLOCK  # values per block of det_sum
RBLOCK = tuning.RBLOCK  # balls per block of the fused step (its sums run in ball order, then in block order)
FASTCAP = tuning.FASTCAP  # fast balls recorded per block
PAIR_BUF = np.uint64(tuning.PAIR_BUF)  # pairs the fused step's scan keeps at a time (whole runs, each <= 255 pairs)
RUN_BITS = np.uint64(tuning.RUN_BITS)
RUN_BUF = np.uint64(1 << tuning.RUN_BITS)  # runs per scan
NO_BALL = np.int64(2**62)  # beyond every ball index
S21, S22, S42, S43 = np.uint64(21), np.uint64(22), np.uint64(42), np.uint64(43)  # the centres' fingerprint



@njit(nogil=True, cache=True)
def compiled_layout() -> tuple:
    """The layout constants this module's cached kernels were compiled with: ``(SUM_BLOCK, RBLOCK, FASTCAP,
    PAIR_BUF, RUN_BITS)`` (``tests/engine/test_tuning.py`` holds them equal to ``engine.tuning``'s)."""
    return BLOCK, RBLOCK, FASTCAP, np.int64(PAIR_BUF), np.int64(RUN_BITS)


#: the fused step's reductions, one row of ``part`` per block (combined by :func:`reduce_parts`): summed |F_rp|,
#: |rho F_rec|, |F_final|; the largest overlap and the overlap count; the largest squared move since the list
#: build of the centres read and of those written; the radius range; a non-finite flag; the most fast balls of one
#: block; the largest squared move of the slow balls written and of those read
NPART = 13
P_REP, P_REC, P_TOT, P_OVMAX, P_OVCNT, P_DCUR, P_DNEW, P_RMAX, P_RMIN, P_BAD, P_NFAST, P_DSLOW, P_DCS = range(NPART)


class StepSystem(NamedTuple):
    """The configuration a fused step reads (``engine.system.FiberSystem``'s arrays, SPEC 1)."""

    x: np.ndarray  #: (N, 3) float64, C-contiguous: the centres the step starts from
    r: np.ndarray  #: (N,) radii
    fiber_id: np.ndarray  #: (N,) int64 fiber of each ball
    offsets: np.ndarray  #: (F + 1,) int64: fiber f owns balls offsets[f]:offsets[f + 1]
    d_orig: np.ndarray  #: (N,) original edge length to the next ball
    a_orig: np.ndarray  #: (N,) original joint angle (pi on fiber ends)
    cot: np.ndarray  #: (N,) cot(a_orig) of every joint (:func:`joint_cot`)
    box: np.ndarray  #: (3,) window sides


class StepForces(NamedTuple):
    """The force model of one step (SPEC 3.1-3.5, and the opt-in terms of 3.7)."""

    softshell: float  #: s: the reach of a pair is s (r_p + r_q)
    seed: int  #: seeds the direction of coincident centres
    rho: float  #: weight of the recover forces
    ds: float  #: spring friction ramp [ds, de] (relative length change)
    de: float
    as_: float  #: angle friction ramp [as, ae] (radians)
    ae: float
    spr_lo: float  #: spring shortcut: friction surely 0 for spr_lo < |d|^2 / D^2 < spr_hi (:func:`spring_bounds`)
    spr_hi: float
    abnd: np.ndarray  #: angle shortcut constants (:func:`angle_bound_consts`, or ``NO_ANGLE_BOUNDS``)
    f_max: float  #: the clamp of each ball's move
    momentum: float  #: opt-in heavy-ball momentum (> 0: ``x_new`` holds the previous centres on entry)
    use_orient: bool  #: add the orientation rotation (opt-in, ``engine.collective``)
    rot: np.ndarray  #: (F, 3, 3) its rotation minus the identity per fiber
    centre: np.ndarray  #: (F, 3) and the centre it turns about


class StepList(NamedTuple):
    """The neighbour list as a fused step reads and updates it (``engine.neighbours.NeighbourList.view``)."""

    rpos: np.ndarray  #: (N,) where ball p's runs start (``engine.verlet.VerletList``)
    rcnt: np.ndarray  #: (N,) uint16 how many runs ball p has
    run_q: np.ndarray  #: int32 first ball of each run
    run_m: np.ndarray  #: uint32 run length (bits 0-7) and image shift (bits 8-31)
    x_build: np.ndarray  #: (N, 3) float32 centres at the build (for the moves since)
    run_d: np.ndarray  #: uint8 per run: its smallest distance at the build in units of 1 / inv_dunit
    fill_d: bool  #: the first step on this list: write run_d (and skip nothing)
    inv_dunit: float  #: 255 / the list radius (0: no run skip)
    skip_base: float  #: reach of the largest partner + the slow balls' move bound (inf: skip nothing)
    half2: float  #: squared half skin (less margins): a ball moved farther is fast (inf: record none)
    fast: np.ndarray  #: (blocks, FASTCAP) int64, out: the fast balls written, per block
    hsh: np.ndarray  #: (blocks, 2) uint64, out: fingerprints of the centres read and written, per block
    pblk: np.ndarray  #: (blocks + 1,) int64 where each block's patch pairs start
    pq: np.ndarray  #: (M, 2) int64 patch pairs (ball, partner), sorted
    ps: np.ndarray  #: (M, 3) their image shifts
    ahead: int  #: prefetch distance in balls (0: no hints)


@njit(nogil=True, cache=True)
def friction(x: float, xs: float, xe: float) -> float:
    """Friction factor f(x; xs, xe) of SPEC 3.2 (0 below xs, 1 above xe, cosine ramp between)."""
    if x < xs:
        return 0.0
    if x > xe:
        return 1.0
    return 0.5 - 0.5 * math.cos(math.pi * (x - xs) / (xe - xs))


@njit(nogil=True, cache=True)
def angle_z0(h1: float, h2: float, alpha0: float) -> float:
    """Height ``z0`` above the line x1 x2 at which the joint angle equals ``alpha0``.

    Solves ``atan(h1/z0) + atan(h2/z0) = alpha0`` (SPEC 3.4), i.e.
    ``z0^2 - c S z0 - P = 0`` with ``S = h1 + h2``, ``P = h1 h2``,
    ``c = cot(alpha0)``, taking the positive root in its stable form.
    """
    if alpha0 >= math.pi:
        return 0.0
    return z0_from_cot(h1, h2, math.cos(alpha0) / math.sin(alpha0))


@njit(nogil=True, cache=True)
def z0_from_cot(h1: float, h2: float, c: float) -> float:
    """:func:`angle_z0` given ``c = cot(alpha0)``: the stable positive root of ``z0^2 - c S z0 - P = 0``."""
    S = h1 + h2
    P = h1 * h2
    disc = c * c * S * S + 4.0 * P
    if disc < 0.0:
        disc = 0.0
    q = math.sqrt(disc)
    if c <= 0.0:
        den = q - c * S
        if den <= 0.0:
            return 0.0
        return 2.0 * P / den
    return 0.5 * (c * S + q)


@njit(nogil=True, cache=True)
def angle_pull(px: float, py: float, pz: float, x1x: float, x1y: float, x1z: float,
               x2x: float, x2y: float, x2z: float, alpha0: float, c: float) -> tuple:
    """Displacement ``T - x`` that puts the joint ``(x1, x, x2)`` back at the angle ``alpha0`` (SPEC 3.4).

    ``c = cot(alpha0)``. When the foot ``m`` of the perpendicular from ``x``
    onto the line ``x1 x2`` lies inside the segment, the target ``T`` is the
    point at the height :func:`angle_z0` above ``m`` on the ray from ``m``
    through ``x``; the returned vector is SPEC's ``(z - z0) (m - x)/|m - x|``.

    When ``m`` lies outside the segment (possible only for a fold sharper than
    90 deg) the equation of :func:`angle_z0` has no solution on that ray and
    moving toward the line would close the joint further. The target is then
    the apex of the isosceles triangle on the current chord with apex angle
    ``alpha0``: the point at height ``(L/2) cot(alpha0/2)`` above the chord's
    midpoint, on the side of ``x``. Both targets have the angle ``alpha0``
    exactly. A ball on the line (``z = 0``) or a degenerate chord gets no pull.
    """
    ux, uy, uz = x2x - x1x, x2y - x1y, x2z - x1z
    L2 = ux * ux + uy * uy + uz * uz
    if L2 <= 0.0:
        return 0.0, 0.0, 0.0
    t = ((px - x1x) * ux + (py - x1y) * uy + (pz - x1z) * uz) / L2
    mx = x1x + t * ux
    my = x1y + t * uy
    mz = x1z + t * uz
    wx, wy, wz = mx - px, my - py, mz - pz
    z = math.sqrt(wx * wx + wy * wy + wz * wz)
    if z <= 0.0:
        return 0.0, 0.0, 0.0
    L = math.sqrt(L2)
    h1 = t * L
    h2 = (1.0 - t) * L
    if h1 > 0.0 and h2 > 0.0:
        z0 = z0_from_cot(h1, h2, c) if alpha0 < math.pi else 0.0
        w = (z - z0) / z
        return w * wx, w * wy, w * wz
    # sharp fold: apex of the isosceles triangle on the chord
    half = 0.5 * alpha0
    zs = 0.0
    if half < 0.5 * math.pi:
        zs = 0.5 * L * math.cos(half) / math.sin(half)
    s = zs / z  # (x - m) / z is the unit normal toward x
    return ((x1x + 0.5 * ux) - px - s * wx, (x1y + 0.5 * uy) - py - s * wy, (x1z + 0.5 * uz) - pz - s * wz)


@njit(nogil=True, cache=True)
def _hash_dir(i: int, j: int, seed: int) -> tuple:
    """Deterministic pseudo-random unit vector for a pair with coincident centres."""
    h = (i * 0x9E3779B97F4A7C15 + j * 0xBF58476D1CE4E5B9 + seed * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    vals = np.empty(3)
    for k in range(3):
        h ^= h >> 30
        h = (h * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
        h ^= h >> 27
        h = (h * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
        h ^= h >> 31
        vals[k] = (h >> 11) * (1.0 / 9007199254740992.0) * 2.0 - 1.0
    n = math.sqrt(vals[0] ** 2 + vals[1] ** 2 + vals[2] ** 2)
    if n < 1e-12:
        return 1.0, 0.0, 0.0
    return vals[0] / n, vals[1] / n, vals[2] / n


@njit(nogil=True, cache=True)
def run_shift(m: int, lx: float, ly: float, lz: float) -> tuple:
    """Decode a Verlet-list run word (``engine.verlet``): its length and the periodic image shift it needs."""
    return (m & 0xFF, lx * float(((m >> 8) & 0xFF) - 128), ly * float(((m >> 16) & 0xFF) - 128),
            lz * float(((m >> 24) & 0xFF) - 128))


# ---------------------------------------------------------------------------------------------------------
# Fused packing step over the run-length Verlet list (engine.verlet.VerletList), used by engine.packer
#
# One kernel does the whole step for a block of balls: the repulsion over the ball's runs (partners in
# ascending index), the spring and angle recover forces, ``F = F_rp + rho F_rec``, the ``F_max`` clamp and
# ``x_new = x + F``. Each block writes only its balls' slots of ``x_new`` and one row of ``part`` (the block's
# sums, in ball order, and maxima), so the result does not depend on the number of threads; the rows are then
# combined in block order.
#
# The per-ball helpers (``_pair_add``, ``_patch_upto``, ``_recover``, ``_spring``) are inlined into the one body
# (``inline="always"``, numba's own IR inlining): the sums run exactly as if written there, and no call pays the
# reference counting that numba calls to helpers taking arrays cost.
#
# Two shortcuts keep the bits of that plain arithmetic. The repulsion first scans the ball's runs without
# branches for the pairs closer than the reach and keeps them, in order; the force is then summed over those
# alone (a dropped pair would add +0.0, which leaves a sum started at +0.0 unchanged). The angle friction is
# exactly 0 or 1 away from its ramp: cosine bounds (``angle_bounds``, with margins far above the rounding)
# decide that without the angle, so atan2 runs only near the ramp. Both the bounds and the pull take
# cot(alpha0) from a per-ball table (``joint_cot``): a sine and a cosine less for most balls.
#
# The patch. When a few balls have moved more than half the skin since the list build, the packer keeps the
# list and hands the kernel a patch instead: every pair within reach that has one of those fast balls
# (``verlet.VerletList.patch_pairs``, sorted by ball, then partner, with the nearest image's shift). Each
# ball's patch partners are summed in their place among its kept list pairs, ascending as ever; one that is
# also a kept list pair is that very pair (an interacting pair has a single image) and counted once. The
# kernel records the balls beyond ``half2`` (``fast``, per block, ``P_NFAST`` counts them) and fingerprints of
# the centres it read and wrote (``hsh``): the list compares them to see centres moved between steps.
#
# The run skip. The first step on a new list (``fill_d``, centres as at the build) writes each run's smallest
# distance from its ball as a byte ``run_d[k]`` in units of ``rl / 255`` (rounded down, so never above it).
# Later steps skip a run whose byte says it lay farther than the reach of the largest partner plus the moves of
# both balls since the build: ball p's own move, and ``skip_base``'s bound on every slow ball's (those within
# ``half2``; the fast ones' pairs are in the patch). Every pair of a skipped run is beyond the reach now, so it
# would have added +0.0: the same bits. The kernel reports the largest move of the slow balls it read
# (``P_DCS``) and the one it wrote (``P_DSLOW``, the next step's bound); the packer scans every run again if a
# ball moved more than the bound assumed.

@njit(nogil=True, cache=True, inline="always")
def _pair_add(dx, dy, dz, reach, p, q, seed, fx, fy, fz, omax_b, cnt_b):
    """Add the repulsion on ball p from q (SPEC 3.1) to p's sums, for ``d = x_p - x_q`` (minimum image) and the
    reach ``s (r_p + r_q)``: the push ``0.5 ov d / |d|`` (a hashed direction for coincident centres), the
    largest overlap, and the overlap count (pairs with q > p). Nothing beyond the reach. Inlined into the fused
    step, so the sums run exactly as if written there."""
    d2 = dx * dx + dy * dy + dz * dz
    inside = d2 < reach * reach
    d = math.sqrt(d2)
    ov = reach - d if inside else 0.0
    if ov > omax_b:
        omax_b = ov
    cnt_b += np.int64((ov > 0.0) & (q > p))  # touching (ov rounded to 0) is not overlapping, as in find_overlaps
    if d > 1e-12 * reach:
        w = 0.5 * ov / d
        fx += w * dx
        fy += w * dy
        fz += w * dz
    elif inside:
        a_ = p if p < q else q
        b_ = q if p < q else p
        ux, uy, uz = _hash_dir(a_, b_, seed)
        sg = 0.5 * ov if p < q else -0.5 * ov
        fx += sg * ux
        fy += sg * uy
        fz += sg * uz
    return fx, fy, fz, omax_b, cnt_b


@njit(nogil=True, cache=True)
def pair_repulsion(x: np.ndarray, r: np.ndarray, box: np.ndarray, p: np.ndarray, q: np.ndarray, softshell: float,
                   seed: int, out: np.ndarray) -> None:
    """Add the repulsion on ball ``p[k]`` from ``q[k]`` to ``out[p[k]]`` for every k, in the order given: the fused
    step's arithmetic of a pair (`_pair_add`, the nearest image by the inverse window), for
    :mod:`engine.stepforces`, which passes each ball's partners in ascending order as the step sums them."""
    lx, ly, lz = box[0], box[1], box[2]
    ib0, ib1, ib2 = 1.0 / lx, 1.0 / ly, 1.0 / lz
    for k in range(p.shape[0]):
        a = p[k]
        b = q[k]
        ex = x[a, 0] - x[b, 0]
        ey = x[a, 1] - x[b, 1]
        ez = x[a, 2] - x[b, 2]
        dx = ex - lx * math.floor(ex * ib0 + 0.5)
        dy = ey - ly * math.floor(ey * ib1 + 0.5)
        dz = ez - lz * math.floor(ez * ib2 + 0.5)
        fx, fy, fz, _o, _c = _pair_add(dx, dy, dz, softshell * (r[a] + r[b]), a, b, seed, out[a, 0], out[a, 1],
                                       out[a, 2], 0.0, np.int64(0))
        out[a, 0] = fx
        out[a, 1] = fy
        out[a, 2] = fz


@njit(nogil=True, cache=True, inline="always")
def _patch_upto(qlim, pp, pe, pq, ps, xf, r, px, py, pz, rp, p, softshell, seed, fx, fy, fz, omax_b, cnt_b):
    """Add ball p's patch pairs ``pp:pe`` with partners below ``qlim`` to its sums, in order; skip one equal to
    ``qlim`` (the list pair there is that very pair: an interacting pair has one image). Inlined into the fused
    step, so the sums run exactly as if written there."""
    while pp < pe and pq[pp, 1] <= qlim:
        qp = pq[pp, 1]
        if qp < qlim:
            fx, fy, fz, omax_b, cnt_b = _pair_add(
                (px - xf[3 * qp]) - ps[pp, 0], (py - xf[3 * qp + 1]) - ps[pp, 1], (pz - xf[3 * qp + 2]) - ps[pp, 2],
                softshell * (rp + r[qp]), p, qp, seed, fx, fy, fz, omax_b, cnt_b)
        pp += 1
    return pp, fx, fy, fz, omax_b, cnt_b


@njit(nogil=True, cache=True, inline="always")
def _spring(px, py, pz, qx, qy, qz, D, spring):
    """The spring recover force (SPEC 3.3) on the ball at ``p`` from its chain neighbour at ``q``, whose original
    distance is ``D``: ``f(|dD| / D; ds, de) dD (p - q) / |p - q|``, ``dD = D - |p - q|``; and whether it was
    added (the friction above 0). ``spring = (ds, de, spr_lo, spr_hi)``: inside ``spr_lo < |p - q|^2 / D^2 <
    spr_hi`` (:func:`spring_bounds`) the friction is surely 0 and nothing is computed."""
    ds, de, spr_lo, spr_hi = spring
    vx = px - qx
    vy = py - qy
    vz = pz - qz
    c2 = vx * vx + vy * vy + vz * vz
    DD = D * D
    if not (c2 > spr_lo * DD and c2 < spr_hi * DD):  # else |dD| / D surely below ds: friction 0
        cur = math.sqrt(c2)
        if D > 0.0 and cur > 0.0:
            dD = D - cur
            fr = friction(abs(dD) / D, ds, de)
            if fr > 0.0:
                w = fr * dD / cur
                return w * vx, w * vy, w * vz, True
    return 0.0, 0.0, 0.0, False


@njit(nogil=True, cache=True, inline="always")
def _recover(px, py, pz, ax, ay, az, bx, by, bz, has_a, has_b, first, carry, cwx, cwy, cwz, da, db, alpha0, c,
             spring, angle):
    """The recover force on a ball at ``p`` (``px, py, pz``): springs to its chain neighbours ``a`` (ball
    ``p - 1``, if ``has_a``) and ``b`` (``p + 1``, if ``has_b``) with original lengths ``da``, ``db`` (SPEC
    3.3), plus the open angle spring at the joint ``(a, p, b)`` of original angle ``alpha0``, ``c = cot(alpha0)``
    (SPEC 3.4). The one copy of both, inlined into the fused step and into the reporting kernel, so the sums run
    exactly as written here. It takes scalars only (an inlined helper that takes arrays pays their reference
    counting per ball); ``spring = (ds, de, spr_lo, spr_hi)``, ``angle = (as, ae, *abnd)`` (:func:`angle_bounds`).

    The edge ``(p - 1, p)`` gives ball ``p`` exactly minus what it gave ball ``p - 1`` (the same arithmetic with
    the difference negated). Unless ``first``, it is taken from ball ``p - 1``'s carry (``carry``, ``cw*``: the
    force of its edge to ``p``, if one was added). Returns ``(rx, ry, rz, carry, cwx, cwy, cwz)``: the force, and
    the carry for ball ``p + 1``.

    The angle friction is exactly 1 or 0 away from its ramp: the cosine bounds of :func:`angle_bounds` decide that
    without the angle itself (atan2) for most joints.
    """
    rx = 0.0
    ry = 0.0
    rz = 0.0
    if has_a:
        if first:  # nothing carried: the edge (p - 1, p) itself
            sx, sy, sz, on = _spring(px, py, pz, ax, ay, az, da, spring)
            if on:
                rx += sx
                ry += sy
                rz += sz
        elif carry:
            rx += -cwx
            ry += -cwy
            rz += -cwz
    carry = False
    if has_b:
        cwx, cwy, cwz, carry = _spring(px, py, pz, bx, by, bz, db, spring)
        if carry:
            rx += cwx
            ry += cwy
            rz += cwz
    if has_a and has_b:
        as_, ae = angle[0], angle[1]
        ax_, ay_, az_ = ax - px, ay - py, az - pz
        bx_, by_, bz_ = bx - px, by - py, bz - pz
        dot = ax_ * bx_ + ay_ * by_ + az_ * bz_
        sab = math.sqrt((ax_ * ax_ + ay_ * ay_ + az_ * az_) * (bx_ * bx_ + by_ * by_ + bz_ * bz_))
        sane = sab > 1e-150 and sab < 1e150
        b1, b0 = _angle_bounds(alpha0, c, angle[2], angle[3], angle[4], angle[5], angle[6], angle[7])
        if sane and dot > b1 * sab:
            fang = 1.0  # the joint is closed by more than ae: friction(alpha0 - alpha) = 1
        elif sane and dot < b0 * sab:
            fang = 0.0  # closed by less than as (or opened)
        else:
            cx = ay_ * bz_ - az_ * by_
            cy = az_ * bx_ - ax_ * bz_
            cz = ax_ * by_ - ay_ * bx_
            alpha = math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), dot)
            fang = friction(alpha0 - alpha, as_, ae)
        if fang > 0.0:
            gx, gy, gz = angle_pull(px, py, pz, ax, ay, az, bx, by, bz, alpha0, c)
            rx += fang * gx
            ry += fang * gy
            rz += fang * gz
    return rx, ry, rz, carry, cwx, cwy, cwz


@njit(nogil=True, cache=True)
def _recover_strength(x, p, fa, fb, d_orig, a_orig, cot, abnd, rho, ds, de, as_, ae, spr_lo, spr_hi):
    """``|rho (F_rs + F_ra)|`` of ball ``p`` of the fiber ``[fa, fb)`` (:func:`_recover`, its neighbours' centres
    and lengths read from the arrays; a plain call per ball, as reports need it once)."""
    has_a = p != fa
    has_b = p != fb - 1
    qa = p - 1 if has_a else p
    qb = p + 1 if has_b else p
    spring = (ds, de, spr_lo, spr_hi)
    angle = (as_, ae, abnd[0], abnd[1], abnd[2], abnd[3], abnd[4], abnd[5])
    rx, ry, rz, _c, _x, _y, _z = _recover(x[p, 0], x[p, 1], x[p, 2], x[qa, 0], x[qa, 1], x[qa, 2], x[qb, 0],
                                          x[qb, 1], x[qb, 2], has_a, has_b, True, False, 0.0, 0.0, 0.0, d_orig[qa],
                                          d_orig[p], a_orig[p], cot[p], spring, angle)
    return rho * math.sqrt(rx * rx + ry * ry + rz * rz)


@njit(nogil=True, cache=True, parallel=True)
def _recover_strengths_par(x, fiber_id, offsets, d_orig, a_orig, cot, abnd, rho, ds, de, as_, ae, spr_lo, spr_hi,
                           out):
    """:func:`_recover_strength` of every ball, balls in parallel."""
    for p in prange(x.shape[0]):
        f = fiber_id[p]
        # the prange index may be unsigned, and p - 1 of an unsigned index is a float: a signed one
        out[p] = _recover_strength(x, np.int64(p), offsets[f], offsets[f + 1], d_orig, a_orig, cot, abnd, rho, ds, de,
                                   as_, ae, spr_lo, spr_hi)


@njit(nogil=True, cache=True)
def _recover_strengths_ser(x, fiber_id, offsets, d_orig, a_orig, cot, abnd, rho, ds, de, as_, ae, spr_lo, spr_hi,
                           out):
    """:func:`_recover_strengths_par`, one ball after the other (the same result)."""
    for p in range(x.shape[0]):
        f = fiber_id[p]
        out[p] = _recover_strength(x, p, offsets[f], offsets[f + 1], d_orig, a_orig, cot, abnd, rho, ds, de, as_, ae,
                                   spr_lo, spr_hi)


def recover_strengths(x: np.ndarray, fiber_id: np.ndarray, offsets: np.ndarray, d_orig: np.ndarray,
                      a_orig: np.ndarray, rho: float, ds: float, de: float, as_: float, ae: float, out: np.ndarray,
                      *, parallel: bool = True) -> None:
    """``|rho (F_rs + F_ra)|`` per ball into ``out``, without moving anything (for reports after an end step).

    The force is the fused step's own (:func:`_recover`, with its exact shortcuts). ``parallel``: the parallel or
    the serial kernel (the same result). Parallel by default whatever the size: it runs once per report, and the
    app's kernel warm-up (on a tiny system) then compiles the kernel every size uses.
    """
    n = x.shape[0]
    cot = np.empty(n)
    joint_cot(np.ascontiguousarray(a_orig, dtype=np.float64), cot)
    lo, hi = spring_bounds(float(ds))
    kern = _recover_strengths_par if parallel else _recover_strengths_ser
    kern(x, fiber_id, offsets, d_orig, a_orig, cot, angle_bound_consts(float(as_), float(ae)), float(rho), float(ds),
         float(de), float(as_), float(ae), lo, hi, out)


@njit(nogil=True, cache=True)
def _recover_parts_ser(x, fiber_id, offsets, d_orig, a_orig, cot, abnd, ds, de, as_, ae, spr_lo, spr_hi, spring_out,
                       angle_out):
    """The spring and the angle force of every ball, apart: :func:`_recover` twice, once with the angle friction
    off (``as = ae = inf``, no bounds) and once with the spring's off (``ds = de = inf``: the shortcut says 0). The
    fused step adds the angle force to the springs' sum last, so ``spring + angle`` is its recover force bit for
    bit."""
    spring = (ds, de, spr_lo, spr_hi)
    no_spring = (math.inf, math.inf, -1.0, math.inf)
    angle = (as_, ae, abnd[0], abnd[1], abnd[2], abnd[3], abnd[4], abnd[5])
    no_angle = (math.inf, math.inf, math.inf, 1.0, 0.0, -math.inf, 1.0, 0.0)
    for p in range(x.shape[0]):
        f = fiber_id[p]
        has_a = p != offsets[f]
        has_b = p != offsets[f + 1] - 1
        qa = p - 1 if has_a else p
        qb = p + 1 if has_b else p
        for k in range(2):
            rx, ry, rz, _c, _x, _y, _z = _recover(x[p, 0], x[p, 1], x[p, 2], x[qa, 0], x[qa, 1], x[qa, 2], x[qb, 0],
                                                  x[qb, 1], x[qb, 2], has_a, has_b, True, False, 0.0, 0.0, 0.0,
                                                  d_orig[qa], d_orig[p], a_orig[p], cot[p],
                                                  spring if k == 0 else no_spring, no_angle if k == 0 else angle)
            out = spring_out if k == 0 else angle_out
            out[p, 0] = rx
            out[p, 1] = ry
            out[p, 2] = rz


def recover_parts(x: np.ndarray, fiber_id: np.ndarray, offsets: np.ndarray, d_orig: np.ndarray, a_orig: np.ndarray,
                  ds: float, de: float, as_: float, ae: float) -> tuple[np.ndarray, np.ndarray]:
    """The spring force ``F_rs`` and the angle force ``F_ra`` of every ball (SPEC 3.3, 3.4; not weighted by rho),
    as (N, 3) arrays, without moving anything: the fused step's own arithmetic (:func:`_recover`), for reports and
    for drawing the forces (``engine.stepforces``). ``as_``, ``ae`` in radians."""
    n = x.shape[0]
    x = np.ascontiguousarray(x, dtype=np.float64)
    a_orig = np.ascontiguousarray(a_orig, dtype=np.float64)
    cot = np.empty(n)
    joint_cot(a_orig, cot)
    lo, hi = spring_bounds(float(ds))
    spring = np.zeros((n, 3))
    angle = np.zeros((n, 3))
    if n:
        _recover_parts_ser(x, np.ascontiguousarray(fiber_id, dtype=np.int64),
                           np.ascontiguousarray(offsets, dtype=np.int64),
                           np.ascontiguousarray(d_orig, dtype=np.float64), a_orig, cot,
                           angle_bound_consts(float(as_), float(ae)), float(ds), float(de), float(as_), float(ae), lo,
                           hi, spring, angle)
    return spring, angle


@njit(nogil=True, cache=True)
def _step_block(bk, sysv, frc, nl, x_new, part):
    """The fused step (see the notes above) of block ``bk``: balls ``bk * RBLOCK`` up to the next block, from the
    configuration ``sysv`` (:class:`StepSystem`) with the forces ``frc`` (:class:`StepForces`) over the list ``nl``
    (:class:`StepList`), into ``x_new`` and the block's row of ``part`` (``P_*``; and the rows ``bk`` of
    ``nl.fast`` and ``nl.hsh``, and ``nl.run_d`` of the block's runs when ``nl.fill_d``)."""
    x, r, fiber_id, offsets, d_orig, a_orig, cot, box = sysv
    softshell, seed, rho, ds, de, as_, ae, spr_lo, spr_hi, abnd, f_max, momentum, use_orient, rot, centre = frc
    rpos, rcnt, run_q, run_m, x_build, run_d, fill_d, inv_dunit, skip_base, half2, fast, hsh, pblk, pq, ps, ahead = nl
    n = x.shape[0]
    spring = (ds, de, spr_lo, spr_hi)
    angle = (as_, ae, abnd[0], abnd[1], abnd[2], abnd[3], abnd[4], abnd[5])
    xbits = x.reshape(n * 3).view(np.uint64)  # the centres' bits, for the fingerprints
    xnbits = x_new.reshape(n * 3).view(np.uint64)
    lo = bk * RBLOCK
    hi = min(n, lo + RBLOCK)
    lx, ly, lz = box[0], box[1], box[2]
    rep_s = 0.0
    rec_s = 0.0
    tot_s = 0.0
    omax_b = 0.0
    cnt_b = 0
    dcur = 0.0
    dnew = 0.0
    dslow = 0.0
    dcs = 0.0
    skipping = inv_dunit > 0.0 and not fill_d
    rmax = 0.0
    rmin = math.inf
    bad = 0
    xf = x.reshape(n * 3)  # the centres as one flat array (unsigned offsets: no wrap-around)
    hit = np.empty(PAIR_BUF, dtype=np.uint64)  # kept pairs: partner << RUN_BITS | run of the scan
    hsx = np.empty(RUN_BUF)  # image shift of each run of the scan
    hsy = np.empty(RUN_BUF)
    hsz = np.empty(RUN_BUF)
    carry = False
    cwx = 0.0
    cwy = 0.0
    cwz = 0.0
    nfast = 0
    hcur = np.uint64(0)
    hnew = np.uint64(0)
    pp = np.int64(pblk[bk])  # the patch: pairs with fast balls the list may miss, sorted by ball then partner
    pbe = np.int64(pblk[bk + 1])
    for p in range(lo, hi):
        if ahead > 0:
            # hints only (large systems, see tuning.PREFETCH_MIN_BALLS): the runs of the ball 2 ``ahead`` places on,
            # and for the ball ``ahead`` places on the first and last cache line of each run's centres and
            # its first radius
            p2 = min(p + 2 * ahead, n - 1)
            k2 = np.int64(rpos[p2])
            prefetch(run_q, k2)
            prefetch(run_m, k2)
            pd = min(p + ahead, n - 1)
            kk = np.int64(rpos[pd])
            ke = kk + np.int64(rcnt[pd])
            while kk < ke:
                qa = np.int64(run_q[kk])
                prefetch(xf, 3 * qa)
                prefetch(xf, 3 * (qa + np.int64(run_m[kk] & 0xFF)) - 1)
                prefetch(r, qa)
                kk += 1
        px, py, pz = x[p, 0], x[p, 1], x[p, 2]
        rp = r[p]
        if rp > rmax:
            rmax = rp
        if rp < rmin:
            rmin = rp
        if not math.isfinite(rp):
            bad = 1  # the branch-free pair test would skip a NaN radius silently
        bx, by, bz = x_build[p, 0], x_build[p, 1], x_build[p, 2]
        ec = (px - bx) * (px - bx) + (py - by) * (py - by) + (pz - bz) * (pz - bz)
        if ec > dcur:
            dcur = ec
        if ec <= half2 and ec > dcs:
            dcs = ec
        kt = (skip_base + softshell * rp + math.sqrt(ec)) * inv_dunit if skipping else math.inf
        # ---- repulsion (SPEC 3.1), partners in ascending index. A scan of the ball's runs keeps the pairs
        # that may add something (closer than the reach; or a distance that overflowed), in order; the force
        # is then summed over those alone. A pair the scan drops would add +0.0 (w = 0), which leaves a sum
        # started at +0.0 unchanged: the result is bit for bit that of the sum over every listed pair.
        fx = 0.0
        fy = 0.0
        fz = 0.0
        while pp < pbe and pq[pp, 0] < p:
            pp += 1
        pe = pp
        while pe < pbe and pq[pe, 0] == p:
            pe += 1
        k = np.int64(rpos[p])
        kend = k + np.int64(rcnt[p])
        while k < kend:
            m = np.uint64(0)
            nrun = np.uint64(0)
            while k < kend and nrun < RUN_BUF:
                if float(run_d[k]) > kt:  # the run lay farther than reach + both moves at the build
                    k += 1
                    continue
                ln, sx, sy, sz = run_shift(np.int64(run_m[k]), lx, ly, lz)
                if m + np.uint64(ln) > PAIR_BUF:
                    break
                hsx[nrun] = sx
                hsy[nrun] = sy
                hsz[nrun] = sz
                q0 = np.uint64(run_q[k])
                tag = (q0 << RUN_BITS) | nrun
                o = q0 * np.uint64(3)
                dmin2 = math.inf
                for i in range(ln):
                    u = np.uint64(i)
                    oi = o + np.uint64(3) * u
                    dx = (px - xf[oi]) - sx
                    dy = (py - xf[oi + np.uint64(1)]) - sy
                    dz = (pz - xf[oi + np.uint64(2)]) - sz
                    d2 = dx * dx + dy * dy + dz * dz
                    reach = softshell * (rp + r[q0 + u])
                    hit[m] = tag + (u << RUN_BITS)
                    m += np.uint64((d2 < reach * reach) | (d2 > 1e300))
                    dmin2 = d2 if d2 < dmin2 else dmin2
                if fill_d:
                    cd = math.floor(math.sqrt(dmin2) * inv_dunit * (1.0 - 1e-9)) if dmin2 < 1e300 else 0.0
                    run_d[k] = np.uint8(cd if cd < 255.0 else 255.0)
                nrun += np.uint64(1)
                k += 1
            for t in range(m):
                h = hit[t]
                uq = h >> RUN_BITS
                j = h & np.uint64(RUN_BUF - 1)
                oi = uq * np.uint64(3)
                q = np.int64(uq)
                if pp < pe:  # patch partners before this one, in ascending order
                    pp, fx, fy, fz, omax_b, cnt_b = _patch_upto(q, pp, pe, pq, ps, xf, r, px, py, pz, rp, p,
                                                                softshell, seed, fx, fy, fz, omax_b, cnt_b)
                fx, fy, fz, omax_b, cnt_b = _pair_add(
                    (px - xf[oi]) - hsx[j], (py - xf[oi + np.uint64(1)]) - hsy[j],
                    (pz - xf[oi + np.uint64(2)]) - hsz[j], softshell * (rp + r[uq]), p, q, seed,
                    fx, fy, fz, omax_b, cnt_b)
        if pp < pe:  # patch partners after the last listed one
            pp, fx, fy, fz, omax_b, cnt_b = _patch_upto(NO_BALL, pp, pe, pq, ps, xf, r, px, py, pz, rp, p, softshell,
                                                        seed, fx, fy, fz, omax_b, cnt_b)
        # ---- spring and angle recover forces (SPEC 3.3, 3.4): the edge to p - 1 carried over from the last ball
        f = fiber_id[p]
        has_a = p != offsets[f]
        has_b = p != offsets[f + 1] - 1
        qa = p - 1 if has_a else p
        qb = p + 1 if has_b else p
        rx, ry, rz, carry, cwx, cwy, cwz = _recover(px, py, pz, x[qa, 0], x[qa, 1], x[qa, 2], x[qb, 0], x[qb, 1],
                                                    x[qb, 2], has_a, has_b, p == lo, carry, cwx, cwy, cwz, d_orig[qa],
                                                    d_orig[p], a_orig[p], cot[p], spring, angle)
        if use_orient:
            ox = px - centre[f, 0]
            oy = py - centre[f, 1]
            oz = pz - centre[f, 2]
            rx += rot[f, 0, 0] * ox + rot[f, 0, 1] * oy + rot[f, 0, 2] * oz
            ry += rot[f, 1, 0] * ox + rot[f, 1, 1] * oy + rot[f, 1, 2] * oz
            rz += rot[f, 2, 0] * ox + rot[f, 2, 1] * oy + rot[f, 2, 2] * oz
        # ---- combine, clamp, move (SPEC 3.5)
        rx *= rho
        ry *= rho
        rz *= rho
        rep_s += math.sqrt(fx * fx + fy * fy + fz * fz)
        rec_s += math.sqrt(rx * rx + ry * ry + rz * rz)
        tx = fx + rx
        ty = fy + ry
        tz = fz + rz
        tn = math.sqrt(tx * tx + ty * ty + tz * tz)
        if tn > f_max:
            sc = f_max / tn
            tx *= sc
            ty *= sc
            tz *= sc
            tn = f_max
        tot_s += tn
        if momentum > 0.0:
            # opt-in accelerated relaxation: x_new still holds where this ball was one step ago
            vx = px - x_new[p, 0]
            vy = py - x_new[p, 1]
            vz = pz - x_new[p, 2]
            if tx * vx + ty * vy + tz * vz > 0.0:
                tx += momentum * vx
                ty += momentum * vy
                tz += momentum * vz
                mn = math.sqrt(tx * tx + ty * ty + tz * tz)
                if mn > 2.0 * f_max:
                    sc = 2.0 * f_max / mn
                    tx *= sc
                    ty *= sc
                    tz *= sc
        nx_ = px + tx
        ny_ = py + ty
        nz_ = pz + tz
        x_new[p, 0] = nx_
        x_new[p, 1] = ny_
        x_new[p, 2] = nz_
        if not (math.isfinite(nx_) and math.isfinite(ny_) and math.isfinite(nz_)):
            bad = 1
        e = (nx_ - bx) * (nx_ - bx) + (ny_ - by) * (ny_ - by) + (nz_ - bz) * (nz_ - bz)
        if e > dnew:
            dnew = e
        if e > half2:  # a fast ball: the next step's patch covers its pairs
            if nfast < FASTCAP:
                fast[bk, nfast] = p
            nfast += 1
        elif e > dslow:
            dslow = e
        # fingerprints of the centres this step read and wrote (changes between steps are seen by them)
        o3 = 3 * p
        wp = np.uint64(2 * p + 1)
        b1 = xbits[o3 + 1]
        b2 = xbits[o3 + 2]
        hcur += (xbits[o3] ^ ((b1 << S21) | (b1 >> S43)) ^ ((b2 << S42) | (b2 >> S22))) * wp
        b1 = xnbits[o3 + 1]
        b2 = xnbits[o3 + 2]
        hnew += (xnbits[o3] ^ ((b1 << S21) | (b1 >> S43)) ^ ((b2 << S42) | (b2 >> S22))) * wp
    part[bk, P_REP] = rep_s
    part[bk, P_REC] = rec_s
    part[bk, P_TOT] = tot_s
    part[bk, P_OVMAX] = omax_b
    part[bk, P_OVCNT] = cnt_b
    part[bk, P_DCUR] = dcur
    part[bk, P_DNEW] = dnew
    part[bk, P_RMAX] = rmax
    part[bk, P_RMIN] = rmin
    part[bk, P_BAD] = bad
    part[bk, P_NFAST] = nfast
    part[bk, P_DSLOW] = dslow
    part[bk, P_DCS] = dcs
    hsh[bk, 0] = hcur
    hsh[bk, 1] = hnew


def thread_groups(n_balls: int, threads: int) -> np.ndarray:
    """Contiguous runs of blocks, one per thread, with about equal numbers of balls: group ``g`` is blocks
    ``groups[g]:groups[g + 1]``. (A parallel loop over the blocks gives the first thread the extra block: for
    ``table1-beta1``'s 2100 balls, 9 blocks of which the last holds 52, that is 1280 balls against 820.)"""
    nblk = (int(n_balls) + RBLOCK - 1) // RBLOCK
    t = max(1, min(int(threads), nblk))
    cuts = np.round(np.arange(t + 1) * (float(n_balls) / (t * RBLOCK))).astype(np.int64)  # ascending, <= nblk
    cuts[-1] = nblk
    return cuts


@njit(nogil=True, cache=True, parallel=True)
def step_par(sysv, frc, nl, x_new, part, groups):
    """The fused step (see the notes above), the blocks in parallel: each thread the blocks of one of ``groups``
    (`thread_groups`). Every block writes only its own rows, so the grouping changes no bit. The arguments are
    those of :func:`_step_block` (:func:`fused_step` passes the named tuples as plain tuples)."""
    for g in prange(groups.shape[0] - 1):
        for bk in range(groups[g], groups[g + 1]):
            _step_block(bk, sysv, frc, nl, x_new, part)


@njit(nogil=True, cache=True)
def step_ser(sysv, frc, nl, x_new, part):
    """The fused step, blocks one after the other (the same bits as :func:`step_par`)."""
    for bk in range(part.shape[0]):
        _step_block(bk, sysv, frc, nl, x_new, part)


def fused_step(sysv: StepSystem, frc: StepForces, nl: StepList, x_new: np.ndarray, part: np.ndarray,
               groups: np.ndarray | None = None) -> None:
    """One fused step into ``x_new`` and ``part``: :func:`step_par` over the thread ``groups``
    (:func:`thread_groups`), or :func:`step_ser` without them (the same bits).

    The named tuples go to the kernels as plain tuples of their fields: numba types a named tuple by its class and
    dispatches it about 3 us slower a call (4 % of a 2000-ball step).
    """
    if groups is None:
        step_ser(tuple(sysv), tuple(frc), tuple(nl), x_new, part)
    else:
        step_par(tuple(sysv), tuple(frc), tuple(nl), x_new, part, groups)


@njit(nogil=True, cache=True)
def joint_cot(a_orig: np.ndarray, out: np.ndarray) -> None:
    """``cot(alpha0)`` of every joint, ``cos(alpha0) / sin(alpha0)`` (the angle pull's ``c``); inf where the
    sine is 0."""
    for i in range(a_orig.shape[0]):
        sn = math.sin(a_orig[i])
        cs = math.cos(a_orig[i])
        out[i] = cs / sn if sn != 0.0 else math.copysign(math.inf, cs)


ANGLE_MARGIN = 1e-10  # rad: the break points of the shortcut sit this much inside the ramp's
COS_MARGIN = 1e-11  # and their cosines this much farther out (the rounding of a . b / (|a| |b|) is ~1e-15)


def angle_bound_consts(as_: float, ae: float) -> np.ndarray:
    """Constants of :func:`angle_bounds` for the friction ramp ``[as, ae]`` (radians).

    ``[ae + m, cos(ae + m), sin(ae + m), as - m, cos(as - m), sin(as - m)]`` with ``m = ANGLE_MARGIN``.
    :data:`NO_ANGLE_BOUNDS` makes the bounds never decide (every joint's angle from atan2).
    """
    e1 = float(ae) + ANGLE_MARGIN
    s0 = float(as_) - ANGLE_MARGIN
    return np.array([e1, math.cos(e1), math.sin(e1), s0, math.cos(s0), math.sin(s0)])


NO_ANGLE_BOUNDS = np.array([math.inf, 1.0, 0.0, -math.inf, 1.0, 0.0])


@njit(nogil=True, cache=True)
def angle_bounds(alpha0: float, c: float, abnd: np.ndarray) -> tuple:
    """Cosine bounds ``(b1, b0)`` that decide the angle friction of a joint without its angle.

    ``friction(alpha0 - alpha; as, ae)`` is 1 for ``alpha < alpha0 - ae`` and 0 for ``alpha > alpha0 - as``.
    With ``c = cot(alpha0)`` and ``sin(alpha0) = 1 / sqrt(1 + c^2)`` (``0 < alpha0 <= pi``),
    ``b1 = cos(alpha0 - ae - m) + COS_MARGIN`` and ``b0 = cos(alpha0 - as + m) - COS_MARGIN`` (``abnd`` from
    :func:`angle_bound_consts`), so ``a . b > b1 |a| |b|`` means the friction is surely exactly 1 and
    ``a . b < b0 |a| |b|`` surely exactly 0: the ``m`` = 1e-10 rad margin is far above the error of the angle
    from atan2. Where a bound cannot hold (a break point outside (0, pi), or ``alpha0`` outside (0, pi]) it is
    2 or -2: the caller takes the angle.
    """
    return _angle_bounds(alpha0, c, abnd[0], abnd[1], abnd[2], abnd[3], abnd[4], abnd[5])


@njit(nogil=True, cache=True, inline="always")
def _angle_bounds(alpha0, c, e1, ce1, se1, s0_, cs0, ss0):
    """:func:`angle_bounds` with the six constants as scalars (inlined into :func:`_recover`)."""
    b1 = 2.0
    b0 = -2.0
    if alpha0 > 0.0 and alpha0 <= math.pi:
        s0 = 1.0 / math.sqrt(1.0 + c * c)
        if alpha0 > e1:
            b1 = s0 * (c * ce1 + se1) + COS_MARGIN
        if alpha0 - s0_ < math.pi:
            b0 = s0 * (c * cs0 + ss0) - COS_MARGIN
    return b1, b0


def spring_bounds(ds: float) -> tuple[float, float]:
    """Squared-length bounds (relative to D^2) inside which the spring friction is surely 0.

    ``f(|dD|/D; ds, de) = 0`` for ``|dD|/D <= ds``; a relative 1e-9 margin keeps the shortcut exact.
    """
    if ds <= 0.0:
        return 2.0, 0.0  # empty interval: always evaluate
    lo = (1.0 - ds) ** 2 * (1.0 + 1e-9) if ds < 1.0 else -1.0
    hi = (1.0 + ds) ** 2 * (1.0 - 1e-9)
    return lo, hi


@njit(nogil=True, cache=True)
def reduce_parts(part, out):
    """Combine block rows in block order: sums (rep, rec, tot, count), maxima, and the minimum radius."""
    for k in range(NPART):
        out[k] = 0.0
    out[P_RMIN] = math.inf
    for bk in range(part.shape[0]):
        out[P_REP] += part[bk, P_REP]
        out[P_REC] += part[bk, P_REC]
        out[P_TOT] += part[bk, P_TOT]
        out[P_OVCNT] += part[bk, P_OVCNT]
        if part[bk, P_OVMAX] > out[P_OVMAX]:
            out[P_OVMAX] = part[bk, P_OVMAX]
        if part[bk, P_DCUR] > out[P_DCUR]:
            out[P_DCUR] = part[bk, P_DCUR]
        if part[bk, P_DNEW] > out[P_DNEW]:
            out[P_DNEW] = part[bk, P_DNEW]
        if part[bk, P_RMAX] > out[P_RMAX]:
            out[P_RMAX] = part[bk, P_RMAX]
        if part[bk, P_BAD] > out[P_BAD]:
            out[P_BAD] = part[bk, P_BAD]
        if part[bk, P_NFAST] > out[P_NFAST]:
            out[P_NFAST] = part[bk, P_NFAST]  # the most fast balls of one block
        if part[bk, P_DSLOW] > out[P_DSLOW]:
            out[P_DSLOW] = part[bk, P_DSLOW]
        if part[bk, P_DCS] > out[P_DCS]:
            out[P_DCS] = part[bk, P_DCS]
        if part[bk, P_RMIN] < out[P_RMIN]:
            out[P_RMIN] = part[bk, P_RMIN]


@njit(nogil=True, cache=True)
def _det_sum_ser(v):
    n = v.shape[0]
    s = 0.0
    for bidx in range((n + BLOCK - 1) // BLOCK):
        b = 0.0
        for i in range(bidx * BLOCK, min(n, (bidx + 1) * BLOCK)):
            b += v[i]
        s += b
    return s


@njit(nogil=True, cache=True)
def _det_max_ser(v):
    s = 0.0
    for i in range(v.shape[0]):
        if v[i] > s:
            s = v[i]
    return s


def det_sum(v: np.ndarray) -> float:
    """Deterministic sum: fixed blocks of ``BLOCK`` values, then the block sums in order."""
    if v.shape[0] == 0:
        return 0.0
    return float(_det_sum_ser(np.ascontiguousarray(v, dtype=np.float64)))


def det_max(v: np.ndarray) -> float:
    """Largest value (0 for an empty array or all values <= 0)."""
    if v.shape[0] == 0:
        return 0.0
    return float(_det_max_ser(np.ascontiguousarray(v, dtype=np.float64)))


_EXP_BITS = np.uint64(0x7FF0000000000000)  # a float64 is inf or NaN exactly when these bits are all set


@njit(nogil=True, cache=True)
def _all_finite_bits(b: np.ndarray) -> bool:
    """True if none of the float64 bit patterns ``b`` (uint64) is inf or NaN: an integer count per chunk of
    8192, which vectorises (a loop of ``math.isfinite`` with an early exit does not: 0.28 ms a step at 50k)."""
    n = b.shape[0]
    for a in range(0, n, 8192):
        bad = 0
        for i in range(a, min(a + 8192, n)):
            bad += (b[i] & _EXP_BITS) == _EXP_BITS
        if bad:
            return False
    return True


def all_finite(x: np.ndarray) -> bool:
    """True if every entry of a float64 array is finite."""
    v = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
    return bool(_all_finite_bits(v.view(np.uint64)))
