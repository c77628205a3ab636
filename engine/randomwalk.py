"""The random walk of SPEC 2: the initial soft-core system of chains of balls."""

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
from scipy import special
from scipy.signal import lfilter

from engine import distributions
from engine.config import Config
from engine.errors import ConfigError
from engine.sampling import beta_orientations
from engine.system import FiberSystem

# Random streams, one per quantity, spawned from the seed: changing how one
# quantity is drawn never changes the others.
STREAM_LENGTH, STREAM_RADIUS, STREAM_ORIENT, STREAM_START, STREAM_WALK, STREAM_RPOINT = range(6)
_CHUNK = 4096


def fiber_volume(length: np.ndarray | float, radius: np.ndarray | float) -> np.ndarray | float:
    """Spherocylinder volume ``pi r^2 l + 4/3 pi r^3`` (SPEC 2.2)."""
    return math.pi * radius**2 * length + 4.0 / 3.0 * math.pi * radius**3


def streams(seed: int) -> list[np.random.Generator]:
    """The independent generators of one realization."""
    return [np.random.Generator(np.random.PCG64(s)) for s in np.random.SeedSequence(seed).spawn(6)]


def _fiber_lengths_radii(cfg: Config, rngs: list[np.random.Generator]) -> tuple[np.ndarray, np.ndarray]:
    """Per-fiber length and (mean) radius, and so the fiber count."""
    fib = cfg.fibers
    mode = fib.radius_mode
    rspec = fib.radius

    def radii(n: int) -> np.ndarray:
        if mode == "per_fiber":
            return distributions.sample(rspec, rngs[STREAM_RADIUS], n)
        if mode == "per_point":
            return np.full(n, distributions.mean(rspec))
        return np.full(n, float(rspec if not isinstance(rspec, dict) else distributions.mean(rspec)))

    if fib.count is not None:
        n = int(fib.count)
        return distributions.sample(fib.length, rngs[STREAM_LENGTH], n), radii(n)
    target = float(fib.volume_fraction) * float(np.prod(cfg.window.size))
    ls, rs = [], []
    total = 0.0
    while total < target:
        lc = distributions.sample(fib.length, rngs[STREAM_LENGTH], _CHUNK)
        rc = radii(_CHUNK)
        vc = np.cumsum(fiber_volume(lc, rc)) + total
        k = int(np.searchsorted(vc, target, side="left"))
        if k < _CHUNK:
            ls.append(lc[: k + 1])
            rs.append(rc[: k + 1])
            break
        ls.append(lc)
        rs.append(rc)
        total = float(vc[-1])
        if sum(len(a) for a in ls) > 50_000_000:
            raise ConfigError("fibers.volume_fraction", fib.volume_fraction, "needs more than 5e7 fibers")
    if not ls:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(ls), np.concatenate(rs)


def _per_point_radii(cfg: Config, lengths: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    """Smooth radius sequences: a Gaussian copula of an AR(1) process on each chain.

    The marginal of every ball radius is the configured radius distribution;
    neighbours along the chain are correlated with correlation length
    ``radius_correlation`` mean radii.
    """
    spec = cfg.fibers.radius
    rmean = distributions.mean(spec)
    a = math.exp(-0.5 / cfg.fibers.radius_correlation)  # step r/2 over correlation length c * r
    out = []
    for length in lengths:
        n = int(2.0 * length / rmean * 1.5) + 8
        while True:
            xi = rng.standard_normal(n)
            xi[0] /= math.sqrt(1.0 - a * a)  # stationary start
            e = lfilter([math.sqrt(1.0 - a * a)], [1.0, -a], xi)
            r = distributions.ppf(spec, special.ndtr(e))
            steps = np.cumsum(r[1:] * 0.5)
            # number of steps: the count k whose polyline length is closest to l
            k = int(np.searchsorted(steps - r[1:] * 0.25, length, side="left"))
            if k < n - 1:
                out.append(r[: k + 1])
                break
            n *= 2
    return out


@njit(nogil=True, cache=True)
def _rotate_fiber(x: np.ndarray, mu: np.ndarray, a: int, b: int, tx: float, ty: float, tz: float) -> None:
    """Rotate balls a..b-1 about x[a] so that the chord points along t (Rodrigues)."""
    cx = x[b - 1, 0] - x[a, 0]
    cy = x[b - 1, 1] - x[a, 1]
    cz = x[b - 1, 2] - x[a, 2]
    n = math.sqrt(cx * cx + cy * cy + cz * cz)
    if n == 0.0:
        return
    cx /= n
    cy /= n
    cz /= n
    vx = cy * tz - cz * ty
    vy = cz * tx - cx * tz
    vz = cx * ty - cy * tx
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    c = cx * tx + cy * ty + cz * tz
    if s < 1e-15:
        if c > 0.0:
            return
        # opposite: half turn about an axis perpendicular to t
        if abs(tx) <= abs(ty) and abs(tx) <= abs(tz):
            px, py, pz = 0.0, -tz, ty
        elif abs(ty) <= abs(tz):
            px, py, pz = tz, 0.0, -tx
        else:
            px, py, pz = -ty, tx, 0.0
        pn = math.sqrt(px * px + py * py + pz * pz)
        kx, ky, kz = px / pn, py / pn, pz / pn
        s = 0.0
        c = -1.0
    else:
        kx, ky, kz = vx / s, vy / s, vz / s
    # R = I + s K + (1 - c) K^2
    omc = 1.0 - c
    r00 = 1.0 + omc * (kx * kx - 1.0)
    r01 = -s * kz + omc * kx * ky
    r02 = s * ky + omc * kx * kz
    r10 = s * kz + omc * kx * ky
    r11 = 1.0 + omc * (ky * ky - 1.0)
    r12 = -s * kx + omc * ky * kz
    r20 = -s * ky + omc * kx * kz
    r21 = s * kx + omc * ky * kz
    r22 = 1.0 + omc * (kz * kz - 1.0)
    ox, oy, oz = x[a, 0], x[a, 1], x[a, 2]
    for i in range(a, b):
        px = x[i, 0] - ox
        py = x[i, 1] - oy
        pz = x[i, 2] - oz
        x[i, 0] = ox + r00 * px + r01 * py + r02 * pz
        x[i, 1] = oy + r10 * px + r11 * py + r12 * pz
        x[i, 2] = oz + r20 * px + r21 * py + r22 * pz
        px, py, pz = mu[i, 0], mu[i, 1], mu[i, 2]
        mu[i, 0] = r00 * px + r01 * py + r02 * pz
        mu[i, 1] = r10 * px + r11 * py + r12 * pz
        mu[i, 2] = r20 * px + r21 * py + r22 * pz


@njit(nogil=True, cache=True)
def _fiber_geometry(f, x, offsets, d, ang):
    a = offsets[f]
    b = offsets[f + 1]
    for i in range(a, b - 1):
        dx = x[i + 1, 0] - x[i, 0]
        dy = x[i + 1, 1] - x[i, 1]
        dz = x[i + 1, 2] - x[i, 2]
        d[i] = math.sqrt(dx * dx + dy * dy + dz * dz)
    for i in range(a + 1, b - 1):
        ax = x[i - 1, 0] - x[i, 0]
        ay = x[i - 1, 1] - x[i, 1]
        az = x[i - 1, 2] - x[i, 2]
        bx = x[i + 1, 0] - x[i, 0]
        by = x[i + 1, 1] - x[i, 1]
        bz = x[i + 1, 2] - x[i, 2]
        cx = ay * bz - az * by
        cy = az * bx - ax * bz
        cz = ax * by - ay * bx
        ang[i] = math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), ax * bx + ay * by + az * bz)


WALK_GROUP = 8  # fibers walked in lockstep by one thread (independent chains keep the CPU busy)
_U_EXP_SKIP = 2.0**-29  # for kappa >= 30 and u above this, u + (1-u) exp(-2 kappa) == u exactly


@njit(nogil=True, cache=True)
def _walk_group(g, x0, mu0, offsets, r, u, kappa1, kappa2, x, mu, d_out, ang_out):
    """Random walks of fibers ``g*WALK_GROUP ...``: each step is Wood's vMF draw of ``sampling.vmf_sample_one``
    written out (the same arithmetic, so the same bits); the group's chains advance in lockstep."""
    nf = offsets.shape[0] - 1
    f0 = g * WALK_GROUP
    f1 = min(nf, f0 + WALK_GROUP)
    longest = 0
    for f in range(f0, f1):
        a = offsets[f]
        x[a, 0] = x0[f, 0]
        x[a, 1] = x0[f, 1]
        x[a, 2] = x0[f, 2]
        mu[a, 0] = mu0[f, 0]
        mu[a, 1] = mu0[f, 1]
        mu[a, 2] = mu0[f, 2]
        if offsets[f + 1] - a > longest:
            longest = offsets[f + 1] - a
    two_pi = 2.0 * math.pi
    for j in range(longest - 1):
        for f in range(f0, f1):
            a = offsets[f]
            if j >= offsets[f + 1] - a - 1:
                continue
            i = a + j
            m0x, m0y, m0z = mu0[f, 0], mu0[f, 1], mu0[f, 2]
            mx = kappa1 * m0x + kappa2 * mu[i, 0]
            my = kappa1 * m0y + kappa2 * mu[i, 1]
            mz = kappa1 * m0z + kappa2 * mu[i, 2]
            kap = math.sqrt(mx * mx + my * my + mz * mz)
            if kap > 0.0:
                mx /= kap
                my /= kap
                mz /= kap
            else:
                mx, my, mz = m0x, m0y, m0z
            # --- sampling.vmf_w(kap, 1 - u[i, 0])
            u1 = 1.0 - u[i, 0]
            if kap < 1e-12:
                w = 2.0 * u1 - 1.0
            elif kap < 30.0:
                w = -1.0 + math.log1p(u1 * math.expm1(2.0 * kap)) / kap
            else:
                uu = u1 if u1 > 1e-300 else 1e-300
                if uu >= _U_EXP_SKIP:
                    w = 1.0 + math.log(uu) / kap
                else:
                    w = 1.0 + math.log(uu + (1.0 - uu) * math.exp(-2.0 * kap)) / kap
            if w > 1.0:
                w = 1.0
            elif w < -1.0:
                w = -1.0
            # --- the rest of sampling.vmf_sample_one
            sq = math.sqrt(max(0.0, 1.0 - w * w))
            phi = two_pi * u[i, 1]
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
            nn = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
            e1x /= nn
            e1y /= nn
            e1z /= nn
            e2x = my * e1z - mz * e1y
            e2y = mz * e1x - mx * e1z
            e2z = mx * e1y - my * e1x
            c = sq * math.cos(phi)
            d = sq * math.sin(phi)
            vx = w * mx + c * e1x + d * e2x
            vy = w * my + c * e1y + d * e2y
            vz = w * mz + c * e1z + d * e2z
            nn = math.sqrt(vx * vx + vy * vy + vz * vz)
            vx, vy, vz = vx / nn, vy / nn, vz / nn
            mu[i + 1, 0] = vx
            mu[i + 1, 1] = vy
            mu[i + 1, 2] = vz
            h = 0.5 * r[i + 1]
            x[i + 1, 0] = x[i, 0] + h * vx
            x[i + 1, 1] = x[i, 1] + h * vy
            x[i + 1, 2] = x[i, 2] + h * vz
    for f in range(f0, f1):
        a = offsets[f]
        b = offsets[f + 1]
        if b - a >= 2:
            _rotate_fiber(x, mu, a, b, mu0[f, 0], mu0[f, 1], mu0[f, 2])
        if d_out.shape[0] == x.shape[0]:
            _fiber_geometry(f, x, offsets, d_out, ang_out)


@njit(nogil=True, cache=True, parallel=True)
def _walk(x0: np.ndarray, mu0: np.ndarray, offsets: np.ndarray, r: np.ndarray, u: np.ndarray,
          kappa1: float, kappa2: float, x: np.ndarray, mu: np.ndarray, d: np.ndarray, ang: np.ndarray) -> None:
    """Random walks of all fibers; each group of fibers writes only its own balls.

    With ``d``, ``ang`` of N entries it also fills the original geometry (see :func:`original_geometry`);
    pass empty arrays to skip that.
    """
    ng = (offsets.shape[0] - 1 + WALK_GROUP - 1) // WALK_GROUP
    for g in prange(ng):
        _walk_group(g, x0, mu0, offsets, r, u, kappa1, kappa2, x, mu, d, ang)


@njit(nogil=True, cache=True)
def _walk_ser(x0, mu0, offsets, r, u, kappa1, kappa2, x, mu, d, ang):
    """Serial twin of :func:`_walk` (the same bits; no thread wake-ups for small systems)."""
    ng = (offsets.shape[0] - 1 + WALK_GROUP - 1) // WALK_GROUP
    for g in range(ng):
        _walk_group(g, x0, mu0, offsets, r, u, kappa1, kappa2, x, mu, d, ang)


@njit(nogil=True, cache=True, parallel=True)
def _geometry_par(x, offsets, d, ang):
    for f in prange(offsets.shape[0] - 1):
        _fiber_geometry(f, x, offsets, d, ang)


@njit(nogil=True, cache=True)
def _geometry_ser(x, offsets, d, ang):
    for f in range(offsets.shape[0] - 1):
        _fiber_geometry(f, x, offsets, d, ang)


def original_geometry(x: np.ndarray, offsets: np.ndarray, parallel: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Edge lengths ``d_orig`` (per starting ball) and joint angles ``a_orig`` (per middle ball).

    ``d_orig[i] = |x[i+1] - x[i]|`` (0 on a fiber's last ball) and
    ``a_orig[i] = angle(x[i-1] - x[i], x[i+1] - x[i])`` in [0, pi] (pi on ends).
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    n = x.shape[0]
    d = np.zeros(n)
    ang = np.full(n, math.pi)
    (_geometry_par if parallel else _geometry_ser)(x, offsets, d, ang)
    return d, ang


# below this many balls the walk runs on one thread (a parallel region costs more than it saves)
PARALLEL_MIN_BALLS = 20_000


def random_walk(cfg: Config) -> FiberSystem:
    """Generate the initial soft-core fiber system of a configuration.

    Parameters
    ----------
    cfg : Config

    Returns
    -------
    FiberSystem
        Chains rotated so that each chord equals its main orientation, with
        ``d_orig`` and ``a_orig`` fixed.

    Raises
    ------
    ConfigError
        If the realized radii make the window smaller than twice the
        interaction distance.
    """
    rngs = streams(cfg.seed)
    box = np.asarray(cfg.window.size, dtype=np.float64)
    lengths, rfib = _fiber_lengths_radii(cfg, rngs)
    nf = len(lengths)
    mode = cfg.fibers.radius_mode
    if mode == "per_point":
        seqs = _per_point_radii(cfg, lengths, rngs[STREAM_RPOINT])
        counts = np.array([len(s) for s in seqs], dtype=np.int64)
        r = np.concatenate(seqs) if seqs else np.zeros(0)
    else:
        steps = np.floor(2.0 * lengths / rfib + 0.5).astype(np.int64)
        counts = steps + 1
        r = np.repeat(rfib, counts)
    offsets = np.zeros(nf + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    n = int(offsets[-1])
    if n > 0:
        reach = cfg.packing.softshell * 2.0 * float(r.max())  # the interaction distance (SPEC 3.1)
        if np.any(box < 2.0 * reach):
            raise ConfigError("window.size", cfg.window.size,
                              f"is below twice the interaction distance softshell x 2 r_max = {reach:.6g} "
                              f"(needs >= {2*reach:.6g}) for the drawn radii (r_max = {float(r.max()):.6g})")
    mu0 = beta_orientations(rngs[STREAM_ORIENT], nf, cfg.orientation.beta, cfg.axis)
    x0 = rngs[STREAM_START].random((nf, 3)) * box
    u = rngs[STREAM_WALK].random((n, 2))
    x = np.empty((n, 3))
    mu = np.empty((n, 3))
    if n > 0:
        d_orig = np.zeros(n)
        a_orig = np.full(n, math.pi)
        walk = _walk if n >= PARALLEL_MIN_BALLS else _walk_ser
        walk(x0, mu0, offsets, r, u, float(cfg.bending.kappa1), float(cfg.bending.kappa2), x, mu, d_orig, a_orig)
    else:
        d_orig, a_orig = np.zeros(0), np.zeros(0)
    return FiberSystem(x, r, mu, offsets, box, mu0, d_orig, a_orig)
