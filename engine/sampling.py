"""Samplers of SPEC 2: beta orientations, Wood's vMF sampler, rotations.

All random numbers come from numpy ``Generator`` streams; the numba kernels
here only transform uniforms, so results do not depend on the thread count.
The ``pcg64_*`` kernels reproduce a numpy ``PCG64`` stream's ``random()``
doubles inside numba code, bit for bit, from any position of the stream (so a
parallel kernel can draw each item's uniforms itself, in any order, without a
stored array of uniforms).
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic


def beta_orientations(rng: np.random.Generator, n: int, beta: float,
                      axis: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Draw ``n`` unit vectors from the beta orientation distribution.

    It is exactly the angular central Gaussian with covariance
    ``diag(1, 1, 1/beta^2)`` in a frame whose third axis is ``axis``.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
    beta : float
        > 0; 1 is uniform, small values concentrate on the axis.
    axis : 3-tuple
        Unit vector of the distribution's axis.

    Returns
    -------
    ndarray (n, 3)
    """
    g = rng.standard_normal((n, 3))
    g[:, 2] /= beta
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return _to_axis(g, np.asarray(axis, dtype=np.float64))


def _to_axis(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Rotate vectors given in a frame with third axis z to a frame with third axis ``axis``."""
    axis = axis / np.linalg.norm(axis)
    if np.allclose(axis, (0.0, 0.0, 1.0)):
        return v
    e1, e2 = _perp_basis(axis)
    return v[:, :1] * e1 + v[:, 1:2] * e2 + v[:, 2:3] * axis


def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.zeros(3)
    t[int(np.argmin(np.abs(a)))] = 1.0
    e1 = np.cross(a, t)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    return e1, e2


def beta_cdf_u(u: np.ndarray, beta: float) -> np.ndarray:
    """Closed-form CDF of ``u = cos(theta)`` under the beta distribution."""
    u = np.asarray(u, dtype=np.float64)
    return 0.5 + beta * u / (2.0 * np.sqrt(1.0 + (beta * beta - 1.0) * u * u))


@njit(nogil=True, cache=True)
def vmf_w(kappa: float, u: float) -> float:
    """Wood's (1994) cosine to the mean direction on S^2, exact for kappa in [0, 1e6].

    ``w = 1 + log(u + (1-u) exp(-2 kappa)) / kappa`` with ``u`` in (0, 1],
    rewritten with ``log1p``/``expm1`` for small kappa; kappa = 0 is uniform.
    """
    if kappa < 1e-12:
        w = 2.0 * u - 1.0
    elif kappa < 30.0:
        w = -1.0 + math.log1p(u * math.expm1(2.0 * kappa)) / kappa
    else:
        uu = u if u > 1e-300 else 1e-300
        w = 1.0 + math.log(uu + (1.0 - uu) * math.exp(-2.0 * kappa)) / kappa
    if w > 1.0:
        w = 1.0
    elif w < -1.0:
        w = -1.0
    return w


@njit(nogil=True, cache=True)
def vmf_sample_one(mx: float, my: float, mz: float, kappa: float, u1: float, u2: float) -> tuple:
    """One vMF direction around the unit mean ``(mx, my, mz)`` from two uniforms."""
    w = vmf_w(kappa, u1)
    s = math.sqrt(max(0.0, 1.0 - w * w))
    phi = 2.0 * math.pi * u2
    # orthonormal basis perpendicular to m
    ax, ay, az = abs(mx), abs(my), abs(mz)
    if ax <= ay and ax <= az:
        tx, ty, tz = 1.0, 0.0, 0.0
    elif ay <= az:
        tx, ty, tz = 0.0, 1.0, 0.0
    else:
        tx, ty, tz = 0.0, 0.0, 1.0
    e1x = my * tz - mz * ty
    e1y = mz * tx - mx * tz
    e1z = mx * ty - my * tx
    n = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    e1x /= n
    e1y /= n
    e1z /= n
    e2x = my * e1z - mz * e1y
    e2y = mz * e1x - mx * e1z
    e2z = mx * e1y - my * e1x
    c = s * math.cos(phi)
    d = s * math.sin(phi)
    vx = w * mx + c * e1x + d * e2x
    vy = w * my + c * e1y + d * e2y
    vz = w * mz + c * e1z + d * e2z
    n = math.sqrt(vx * vx + vy * vy + vz * vz)
    return vx / n, vy / n, vz / n


@njit(nogil=True, cache=True)
def vmf_sample(mean: np.ndarray, kappa: float, u: np.ndarray) -> np.ndarray:
    """Draw ``len(u)`` vMF directions around one unit mean from uniforms ``u`` (n, 2)."""
    n = u.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        a, b, c = vmf_sample_one(mean[0], mean[1], mean[2], kappa, 1.0 - u[i, 0], u[i, 1])
        out[i, 0] = a
        out[i, 1] = b
        out[i, 2] = c
    return out


def vmf_mean_cosine(kappa: float) -> float:
    """Closed form ``E[mu . m] = coth(kappa) - 1/kappa`` (0 at kappa = 0)."""
    if kappa < 1e-6:
        return kappa / 3.0
    if kappa > 20:
        return 1.0 - 1.0 / kappa
    return 1.0 / math.tanh(kappa) - 1.0 / kappa


def rotation_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation (Rodrigues) taking unit vector ``a`` to unit vector ``b``.

    Identity if they coincide; a half turn about any perpendicular axis if
    they are opposite.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = float(np.linalg.norm(v))
    if s < 1e-15:
        if c > 0:
            return np.eye(3)
        e1, _ = _perp_basis(a)
        return 2.0 * np.outer(e1, e1) - np.eye(3)
    k = v / s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)


# ----------------------------------------------------------------------------------------------------------------
# numpy's PCG64 (128-bit LCG, XSL-RR output) inside numba kernels

PCG64_MULT = 0x2360ED051FC65DA44385DF649FCCF645  # PCG_DEFAULT_MULTIPLIER_128
_M_HI = np.uint64(PCG64_MULT >> 64)
_M_LO = np.uint64(PCG64_MULT & 0xFFFFFFFFFFFFFFFF)
_U0 = np.uint64(0)
_U1 = np.uint64(1)


@intrinsic
def _umulhi(typingctx, a, b):
    """High 64 bits of the 128-bit product of two uint64."""
    if a != types.uint64 or b != types.uint64:
        return None

    def codegen(context, builder, signature, args):
        i128 = ir.IntType(128)
        p = builder.mul(builder.zext(args[0], i128), builder.zext(args[1], i128))
        return builder.trunc(builder.lshr(p, ir.Constant(i128, 64)), ir.IntType(64))

    return types.uint64(types.uint64, types.uint64), codegen


@njit(nogil=True, cache=True, inline="always")
def _mul128(ah, al, bh, bl):
    """``a * b mod 2^128`` of (hi, lo) uint64 pairs."""
    return _umulhi(al, bl) + al * bh + ah * bl, al * bl


@njit(nogil=True, cache=True, inline="always")
def _add128(ah, al, bh, bl):
    """``a + b mod 2^128`` of (hi, lo) uint64 pairs."""
    lo = al + bl
    return ah + bh + (_U1 if lo < al else _U0), lo


@njit(nogil=True, cache=True)
def pcg64_jump(delta, inc_hi, inc_lo):
    """Affine map ``s -> A s + C`` (mod 2^128) of ``delta`` PCG64 steps (Brown's algorithm).

    Parameters
    ----------
    delta : uint64
    inc_hi, inc_lo : uint64
        The stream's increment.

    Returns
    -------
    tuple of uint64
        ``(A_hi, A_lo, C_hi, C_lo)``.
    """
    amh, aml = _U0, _U1
    aph, apl = _U0, _U0
    cmh, cml = _M_HI, _M_LO
    cph, cpl = inc_hi, inc_lo
    while delta > 0:
        if delta & 1:
            amh, aml = _mul128(amh, aml, cmh, cml)
            th, tl = _mul128(aph, apl, cmh, cml)
            aph, apl = _add128(th, tl, cph, cpl)
        th, tl = _add128(cmh, cml, _U0, _U1)
        cph, cpl = _mul128(th, tl, cph, cpl)
        cmh, cml = _mul128(cmh, cml, cmh, cml)
        delta >>= 1
    return amh, aml, aph, apl


@njit(nogil=True, cache=True, inline="always")
def _pcg64_affine(sh, sl, ah, al, ch, cl):
    th, tl = _mul128(ah, al, sh, sl)
    return _add128(th, tl, ch, cl)


@njit(nogil=True, cache=True, inline="always")
def _pcg64_double(sh, sl):
    """numpy's ``random()`` double of the PCG64 state just stepped to: XSL-RR output, top 53 bits."""
    x = sh ^ sl
    rot = sh >> np.uint64(58)
    o = (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))
    return np.float64(o >> np.uint64(11)) * (1.0 / 9007199254740992.0)


def pcg64_key(bit_generator: np.random.PCG64) -> np.ndarray:
    """The position of a ``PCG64`` for :func:`pcg64_fill`: ``[state_hi, state_lo, inc_hi, inc_lo]`` (uint64).

    The generator itself is not advanced.
    """
    st = bit_generator.state
    if st["bit_generator"] != "PCG64":
        raise TypeError("needs a numpy PCG64 bit generator")
    s, inc = int(st["state"]["state"]), int(st["state"]["inc"])
    m = (1 << 64) - 1
    return np.array([s >> 64, s & m, inc >> 64, inc & m], dtype=np.uint64)


@njit(nogil=True, cache=True)
def pcg64_fill(key, start, out):
    """``out[k]`` = the ``start + k``-th double (0-based) that ``Generator(PCG64).random()`` would give.

    Four interleaved sub-streams (each 4 steps apart) keep the CPU busy; the values are the
    stream's own, in order, whatever ``start``.

    Parameters
    ----------
    key : ndarray (4,) uint64
        :func:`pcg64_key` of the generator.
    start : int
        Position (number of doubles drawn before ``out[0]``), >= 0.
    out : ndarray (n,) float64
    """
    n = out.shape[0]
    if n == 0:
        return
    ih, il = key[2], key[3]
    ah, al, ch, cl = pcg64_jump(np.uint64(start + 1), ih, il)
    s0h, s0l = _pcg64_affine(key[0], key[1], ah, al, ch, cl)  # state after draw `start`
    ah, al, ch, cl = pcg64_jump(np.uint64(1), ih, il)
    s1h, s1l = _pcg64_affine(s0h, s0l, ah, al, ch, cl)
    s2h, s2l = _pcg64_affine(s1h, s1l, ah, al, ch, cl)
    s3h, s3l = _pcg64_affine(s2h, s2l, ah, al, ch, cl)
    ah, al, ch, cl = pcg64_jump(np.uint64(4), ih, il)
    k = 0
    while k + 4 <= n:
        out[k] = _pcg64_double(s0h, s0l)
        out[k + 1] = _pcg64_double(s1h, s1l)
        out[k + 2] = _pcg64_double(s2h, s2l)
        out[k + 3] = _pcg64_double(s3h, s3l)
        s0h, s0l = _pcg64_affine(s0h, s0l, ah, al, ch, cl)
        s1h, s1l = _pcg64_affine(s1h, s1l, ah, al, ch, cl)
        s2h, s2l = _pcg64_affine(s2h, s2l, ah, al, ch, cl)
        s3h, s3l = _pcg64_affine(s3h, s3l, ah, al, ch, cl)
        k += 4
    if k < n:
        out[k] = _pcg64_double(s0h, s0l)
    if k + 1 < n:
        out[k + 1] = _pcg64_double(s1h, s1l)
    if k + 2 < n:
        out[k + 2] = _pcg64_double(s2h, s2l)
