"""Fiber-level (collective) moves of the packing, beyond the paper (SPEC 3.7, opt-in, off by default).

Two kernels act on whole fibers rather than on single balls:

``orientation_rotations``
    The orientation recover force. Before the force step, each fiber gets a
    small rotation about its centre of mass that turns its chord back toward
    a target direction; the force kernel adds ``(R - I)(x_p - centre)`` to the
    recover force of every ball. ``mode = 0`` ("direction") targets ``mu0``
    itself; ``mode = 1`` ("polar") targets the direction nearest to the chord
    that has ``mu0``'s angle to the orientation axis, so only the polar angle,
    the quantity the beta distribution fixes, is held and the fiber may turn
    freely about the axis.
``fiber_translation``
    The collective translation. After the force step, every ball of a fiber
    moves by ``gain`` times the fiber's mean displacement of that step, so a
    fiber pushed at a contact moves away as a whole instead of bending there.
    The shape change of the step (each ball's displacement minus the fiber's
    mean) is unchanged; only the rigid part is amplified.

Both iterate over fibers; each iteration writes only its own fiber's slots,
and sums run in a fixed order, so results are the same with any thread count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from engine.forces import friction

#: ``packing.orientation_mode`` names -> kernel codes
ORIENTATION_MODES = {"direction": 0, "polar": 1}


@njit(nogil=True, cache=True)
def _orient_one(f, x, offsets, mu0, axis, mode, os_, oe, weight, rot, centre):
    """Rotation (minus identity) and centre of mass of fiber ``f``; see :func:`orientation_rotations`."""
    a = offsets[f]
    b = offsets[f + 1]
    for i in range(3):
        centre[f, i] = 0.0
        for j in range(3):
            rot[f, i, j] = 0.0
    if b - a < 2:
        return
    for i in range(a, b):
        centre[f, 0] += x[i, 0]
        centre[f, 1] += x[i, 1]
        centre[f, 2] += x[i, 2]
    inv = 1.0 / (b - a)
    centre[f, 0] *= inv
    centre[f, 1] *= inv
    centre[f, 2] *= inv
    cx = x[b - 1, 0] - x[a, 0]
    cy = x[b - 1, 1] - x[a, 1]
    cz = x[b - 1, 2] - x[a, 2]
    n = math.sqrt(cx * cx + cy * cy + cz * cz)
    if n == 0.0:
        return
    cx /= n
    cy /= n
    cz /= n
    tx, ty, tz = mu0[f, 0], mu0[f, 1], mu0[f, 2]
    if mode == 1:
        # the direction nearest to the chord with mu0's polar angle: cos(polar) a + sin(polar) (chord's
        # component normal to a, normalised); a chord along the axis keeps the mu0 target
        ca = cx * axis[0] + cy * axis[1] + cz * axis[2]
        px_, py_, pz_ = cx - ca * axis[0], cy - ca * axis[1], cz - ca * axis[2]
        pn = math.sqrt(px_ * px_ + py_ * py_ + pz_ * pz_)
        if pn > 1e-12:
            m0 = abs(tx * axis[0] + ty * axis[1] + tz * axis[2])
            if m0 > 1.0:
                m0 = 1.0
            sn = math.sqrt(1.0 - m0 * m0)
            sg = -1.0 if ca < 0.0 else 1.0
            tx = sg * m0 * axis[0] + sn * px_ / pn
            ty = sg * m0 * axis[1] + sn * py_ / pn
            tz = sg * m0 * axis[2] + sn * pz_ / pn
    dot = cx * tx + cy * ty + cz * tz
    if dot < 0.0:
        tx, ty, tz, dot = -tx, -ty, -tz, -dot
    kx = cy * tz - cz * ty
    ky = cz * tx - cx * tz
    kz = cx * ty - cy * tx
    s = math.sqrt(kx * kx + ky * ky + kz * kz)
    if s < 1e-15:
        return
    theta = math.atan2(s, dot)
    g = weight * friction(theta, os_, oe)
    if g <= 0.0:
        return
    ang = g * theta
    kx /= s
    ky /= s
    kz /= s
    sa = math.sin(ang)
    omc = 1.0 - math.cos(ang)
    # R - I = sin(ang) K + (1 - cos(ang)) K^2, K the cross-product matrix of the unit axis k
    rot[f, 0, 0] = omc * (kx * kx - 1.0)
    rot[f, 0, 1] = -sa * kz + omc * kx * ky
    rot[f, 0, 2] = sa * ky + omc * kx * kz
    rot[f, 1, 0] = sa * kz + omc * kx * ky
    rot[f, 1, 1] = omc * (ky * ky - 1.0)
    rot[f, 1, 2] = -sa * kx + omc * ky * kz
    rot[f, 2, 0] = -sa * ky + omc * kx * kz
    rot[f, 2, 1] = sa * kx + omc * ky * kz
    rot[f, 2, 2] = omc * (kz * kz - 1.0)


@njit(nogil=True, cache=True, parallel=True)
def orientation_rotations(x: np.ndarray, offsets: np.ndarray, mu0: np.ndarray, axis: np.ndarray, mode: int,
                          os_: float, oe: float, weight: float, rot: np.ndarray, centre: np.ndarray) -> None:
    """Per-fiber rotation (minus identity) pulling the chord back toward its target (SPEC 3.7, opt-in).

    The rotation about the fiber's centre of mass turns the end-to-end chord by
    ``weight * f(theta; os, oe) * theta`` toward the target (axially: toward
    whichever of target and -target is nearer), ``theta`` the angle between
    them. Its largest displacements are at the fiber ends.

    Parameters
    ----------
    x : ndarray (N, 3)
        Unwrapped centres.
    offsets : ndarray (F + 1,)
    mu0 : ndarray (F, 3)
        Main orientations.
    axis : ndarray (3,)
        Unit orientation axis (used by ``mode = 1``).
    mode : int
        0: the target is ``mu0``; 1: the direction nearest to the chord with ``mu0``'s polar angle.
    os_, oe : float
        Friction break points in radians.
    weight : float
    rot : ndarray (F, 3, 3)
        Output: ``R - I`` per fiber (zero where no rotation applies).
    centre : ndarray (F, 3)
        Output: centre of mass per fiber.
    """
    for f in prange(offsets.shape[0] - 1):
        _orient_one(f, x, offsets, mu0, axis, mode, os_, oe, weight, rot, centre)


@njit(nogil=True, cache=True)
def orientation_rotations_ser(x, offsets, mu0, axis, mode, os_, oe, weight, rot, centre):
    """Serial twin of :func:`orientation_rotations` (the same bits)."""
    for f in range(offsets.shape[0] - 1):
        _orient_one(f, x, offsets, mu0, axis, mode, os_, oe, weight, rot, centre)


@njit(nogil=True, cache=True)
def _translate_one(f, x, x_new, offsets, gain, x_build, dnew):
    a = offsets[f]
    b = offsets[f + 1]
    dnew[f] = 0.0
    if b <= a:
        return
    mx = 0.0
    my = 0.0
    mz = 0.0
    for i in range(a, b):
        mx += x_new[i, 0] - x[i, 0]
        my += x_new[i, 1] - x[i, 1]
        mz += x_new[i, 2] - x[i, 2]
    s = gain / (b - a)
    mx *= s
    my *= s
    mz *= s
    e_max = 0.0
    for i in range(a, b):
        nx = x_new[i, 0] + mx
        ny = x_new[i, 1] + my
        nz = x_new[i, 2] + mz
        x_new[i, 0] = nx
        x_new[i, 1] = ny
        x_new[i, 2] = nz
        ex = nx - x_build[i, 0]
        ey = ny - x_build[i, 1]
        ez = nz - x_build[i, 2]
        e = ex * ex + ey * ey + ez * ez
        if e > e_max:
            e_max = e
    dnew[f] = e_max


@njit(nogil=True, cache=True, parallel=True)
def fiber_translation(x: np.ndarray, x_new: np.ndarray, offsets: np.ndarray, gain: float, x_build: np.ndarray,
                      dnew: np.ndarray) -> None:
    """Add ``gain`` times each fiber's mean displacement ``x_new - x`` to all its balls, in place.

    Parameters
    ----------
    x : ndarray (N, 3)
        Centres the step started from.
    x_new : ndarray (N, 3)
        Centres after the force step; updated in place.
    offsets : ndarray (F + 1,)
    gain : float
        The multiple of the mean displacement added (``packing.translation_gain``).
    x_build : ndarray (N, 3)
        Centres of the last neighbour-list build.
    dnew : ndarray (F,)
        Output: per fiber, the largest squared distance of a ball from its build position after the move
        (the packer's neighbour-list staleness test).
    """
    for f in prange(offsets.shape[0] - 1):
        _translate_one(f, x, x_new, offsets, gain, x_build, dnew)


@njit(nogil=True, cache=True)
def fiber_translation_ser(x, x_new, offsets, gain, x_build, dnew):
    """Serial twin of :func:`fiber_translation` (the same bits)."""
    for f in range(offsets.shape[0] - 1):
        _translate_one(f, x, x_new, offsets, gain, x_build, dnew)
