"""Samplers of SPEC 2: beta orientations, Wood's vMF sampler, rotations.

All random numbers come from numpy ``Generator`` streams; the numba kernels
here only transform uniforms, so results do not depend on the thread count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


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
