"""Estimators of SPEC 4: small functions over one configuration.

`estimate` is recorded every ``estimators.every`` packing steps, so its parts are kept cheap: one numba pass
over the balls gives every per-fiber quantity (polyline lengths, chords, the sums of the kappa estimators),
`estimate` computes each of them once, the beta likelihood is maximised by a Newton iteration on its
derivative in numba (no SciPy import at start-up), and the voxel volume fraction counts covered voxels
without an image (`engine.voxel.covered_voxels`). The results are the values of the plain NumPy
formulas documented on each function.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from engine.cellgrid import find_overlaps
from engine.system import FiberSystem


def segment_vectors(system: FiberSystem) -> np.ndarray:
    """Unit segment vectors ``x[i+1] - x[i]`` within each fiber, shape (N - F, 3)."""
    d = np.diff(system.x, axis=0)
    keep = np.ones(system.n_balls - 1 if system.n_balls else 0, dtype=bool)
    ends = system.offsets[1:-1] - 1
    keep[ends] = False
    d = d[keep]
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.maximum(n, 1e-300)


@njit(nogil=True, cache=True)
def _fiber_pass(x, offsets):
    """Per-fiber geometry in one pass over the balls (serial: the lengths follow one running sum).

    Returns
    -------
    lengths : ndarray (F,)
        ``c[b] - c[a]`` with ``c`` the running sum of ``|x[i+1] - x[i]|`` over all balls (``a``, ``b`` the
        fiber's first and last ball): the bits of ``np.cumsum`` in `fiber_lengths`' NumPy formula.
    chords : ndarray (F, 3)
        Unit chords, zero where the chord has length 0.
    s1, s2 : ndarray (F,)
        ``sum_i |mu_i - mubar|^2`` and ``sum_i |mu_i - mu_i+1|^2`` over the fiber's unit segment vectors,
        each summed in segment order (the order of ``np.bincount``).
    """
    n_fib = offsets.shape[0] - 1
    lengths = np.zeros(n_fib)
    chords = np.zeros((n_fib, 3))
    s1 = np.zeros(n_fib)
    s2 = np.zeros(n_fib)
    cum = 0.0  # running polyline length from ball 0 to the current ball
    for f in range(n_fib):
        a = offsets[f]
        b = offsets[f + 1] - 1
        if b < a:
            continue
        c0 = x[b, 0] - x[a, 0]
        c1 = x[b, 1] - x[a, 1]
        c2 = x[b, 2] - x[a, 2]
        cn = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        if cn > 0.0:
            cd = max(cn, 1e-300)
            c0 /= cd
            c1 /= cd
            c2 /= cd
        else:
            c0 = c1 = c2 = 0.0
        chords[f, 0] = c0
        chords[f, 1] = c1
        chords[f, 2] = c2
        if f > 0 and a > 0:  # the jump from the previous fiber's last ball counts in the running sum
            d0 = x[a, 0] - x[a - 1, 0]
            d1 = x[a, 1] - x[a - 1, 1]
            d2 = x[a, 2] - x[a - 1, 2]
            cum += math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        start = cum
        t1 = 0.0
        t2 = 0.0
        p0 = p1 = p2 = 0.0
        for i in range(a, b):
            d0 = x[i + 1, 0] - x[i, 0]
            d1 = x[i + 1, 1] - x[i, 1]
            d2 = x[i + 1, 2] - x[i, 2]
            dn = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            cum += dn
            dd = max(dn, 1e-300)
            m0 = d0 / dd
            m1 = d1 / dd
            m2 = d2 / dd
            e0 = m0 - c0
            e1 = m1 - c1
            e2 = m2 - c2
            t1 += e0 * e0 + e1 * e1 + e2 * e2
            if i > a:
                g0 = m0 - p0
                g1 = m1 - p1
                g2 = m2 - p2
                t2 += g0 * g0 + g1 * g1 + g2 * g2
            p0, p1, p2 = m0, m1, m2
        lengths[f] = cum - start
        s1[f] = t1
        s2[f] = t2
    return lengths, chords, s1, s2


def _fiber_geometry(system: FiberSystem) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(lengths, chords, s1, s2)`` of `_fiber_pass` (empty arrays for an empty system)."""
    if system.n_balls == 0:
        nf = system.n_fibers
        return np.zeros(nf), np.zeros((nf, 3)), np.zeros(nf), np.zeros(nf)
    return _fiber_pass(system.x, system.offsets)


def fiber_lengths(system: FiberSystem) -> np.ndarray:
    """Polyline length of each fiber (unwrapped centres).

    The value of ``c[b] - c[a]``, ``c = [0, cumsum(|diff(x)|)]`` (``a``, ``b`` the fiber's first and last
    ball), computed in one pass.
    """
    return _fiber_geometry(system)[0]


def fiber_mean_radii(system: FiberSystem) -> np.ndarray:
    """Mean ball radius of each fiber."""
    counts = np.diff(system.offsets)
    if system.n_fibers == 0:
        return np.zeros(0)
    return np.add.reduceat(system.r, system.offsets[:-1]) / counts


def chords(system: FiberSystem) -> np.ndarray:
    """Unit chord ``(x_last - x_first)/|...|`` of each fiber (zero for one-ball fibers)."""
    return _fiber_geometry(system)[1]


def mean_length(system: FiberSystem) -> float:
    return float(fiber_lengths(system).mean()) if system.n_fibers else 0.0


def mean_radius(system: FiberSystem) -> float:
    return float(system.r.mean()) if system.n_balls else 0.0


def _aspect_ratio(radii: np.ndarray, lengths: np.ndarray) -> float:
    return float(np.mean((2.0 * radii + lengths) / (2.0 * radii)))


def aspect_ratio(system: FiberSystem) -> float:
    """Mean of ``(2 r + l) / (2 r)`` over fibers (r the fiber's mean radius)."""
    if system.n_fibers == 0:
        return 0.0
    return _aspect_ratio(fiber_mean_radii(system), fiber_lengths(system))


def _kappa_from_sums(s1: np.ndarray, s2: np.ndarray, nseg: np.ndarray) -> tuple[float, float]:
    ok1 = nseg >= 1
    var1 = float(np.mean(s1[ok1] / nseg[ok1])) if ok1.any() else math.nan
    ok2 = nseg >= 2
    var2 = float(np.mean(s2[ok2] / (nseg[ok2] - 1))) if ok2.any() else math.nan
    k1 = math.inf if var1 == 0 else 1.0 / var1
    k2 = math.inf if var2 == 0 else 2.0 / var2
    return k1, k2


def kappa_hats(system: FiberSystem) -> tuple[float, float]:
    """``(kappa1_hat, kappa2_hat)`` of SPEC 4 (approximate by design).

    ``Var1 = mean_j (1/l_j) sum_i |mu_ji - mubar_j|^2``, ``kappa1 = 1/Var1``;
    ``Var2 = mean_j (1/(l_j-1)) sum_i |mu_ji - mu_j,i+1|^2``, ``kappa2 = 2/Var2``,
    with ``l_j`` the number of segments. Fibers with too few segments are
    left out; ``inf`` when the variance is 0 (straight fibers); ``nan`` when no
    fiber has enough segments.
    """
    _, _, s1, s2 = _fiber_geometry(system)
    return _kappa_from_sums(s1, s2, np.diff(system.offsets) - 1)


BETA_LOG_BOUND = 30.0  # |log beta_hat| at most this


def beta_loglik(beta: float, u: np.ndarray) -> float:
    """Log-likelihood (up to a constant) of the beta distribution for ``u = cos(theta)``."""
    return len(u) * math.log(beta) - 1.5 * float(np.sum(np.log1p((beta * beta - 1.0) * u * u)))


@njit(nogil=True, cache=True)
def _beta_score(t: float, u2: np.ndarray, w2: np.ndarray) -> tuple[float, float]:
    """The derivative of the beta log-likelihood in ``t = log beta`` and its own derivative.

    ``d/dt [m t - 3/2 sum log(1 + (e^2t - 1) u^2)] = m - 3 sum f_i`` with
    ``f_i = e^2t u_i^2 / (w_i^2 + e^2t u_i^2)`` in [0, 1] (``w_i^2 = 1 - u_i^2``, the squared sine, passed
    apart so that directions within 1e-6 of the axis keep their digits), increasing in t
    (``df_i/dt = 2 f_i (1 - f_i)``): the score falls monotonically and the likelihood has one maximum. Each
    ``f_i`` is formed so that neither exponential can overflow.
    """
    m = u2.shape[0]
    s = 0.0
    ds = 0.0
    if t >= 0.0:
        e = math.exp(-2.0 * t)
        for i in range(m):
            q = u2[i]
            f = q / (q + w2[i] * e)
            s += f
            ds += f * (1.0 - f)
    else:
        g = math.exp(2.0 * t)
        for i in range(m):
            q = g * u2[i]
            f = q / (w2[i] + q)
            s += f
            ds += f * (1.0 - f)
    return m - 3.0 * s, -6.0 * ds


@njit(nogil=True, cache=True)
def _beta_log_root(u2: np.ndarray, w2: np.ndarray, bound: float) -> float:
    """``log beta_hat``: the root of :func:`_beta_score` in ``[-bound, bound]`` by Newton's method kept inside a
    shrinking bracket (bisection where a Newton step leaves it); an end of the range where the score has one
    sign throughout."""
    lo, hi = -bound, bound
    s_lo = _beta_score(lo, u2, w2)[0]
    if s_lo <= 0.0:
        return lo
    s_hi = _beta_score(hi, u2, w2)[0]
    if s_hi >= 0.0:
        return hi
    t = 0.0
    for _ in range(200):
        s, ds = _beta_score(t, u2, w2)
        if s == 0.0:
            return t
        if s > 0.0:
            lo = t
        else:
            hi = t
        if hi - lo <= 4e-16 * max(1.0, abs(t)):
            break
        nt = t - s / ds if ds < 0.0 else 0.5 * (lo + hi)
        if not (lo < nt < hi):
            nt = 0.5 * (lo + hi)
        if nt == t:
            break
        t = nt
    return t


def beta_mle(directions: np.ndarray, axis: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> float:
    """Maximum-likelihood beta of axial directions with the known axis (SPEC 4).

    Maximises ``n log beta - 3/2 sum log(1 + (beta^2 - 1) u^2)`` over ``log beta`` in
    ``[-BETA_LOG_BOUND, BETA_LOG_BOUND]`` (the config allows beta in [1e-6, 1e6]): the likelihood has one
    maximum, where its derivative (falling monotonically) is zero, found to the last bits by a safeguarded
    Newton iteration in numba (:func:`_beta_log_root`; no SciPy import, tens of microseconds for Table I's
    chords). Directions all exactly on the axis (or all perpendicular to it) have no finite maximum: the
    result is then ``exp(-+BETA_LOG_BOUND)``. For directions sharing one ``u^2`` the maximum is
    ``sqrt((1 - u^2) / (2 u^2))``.
    """
    d = np.asarray(directions, dtype=np.float64)
    n = np.linalg.norm(d, axis=1)
    d = d[n > 0] / n[n > 0, None]
    if d.shape[0] == 0:
        return math.nan
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    u = d @ a
    u2 = np.clip(u * u, 0.0, 1.0)
    w2 = np.clip(np.einsum("ij,ij->i", c := np.cross(d, a), c), 0.0, 1.0)  # sin^2 to its own digits
    return float(math.exp(_beta_log_root(u2, w2, BETA_LOG_BOUND)))


def orientation_tensor(directions: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Second-order orientation tensor ``A2 = mean d d^T`` (optionally weighted)."""
    d = np.asarray(directions, dtype=np.float64)
    if d.shape[0] == 0:
        return np.full((3, 3), math.nan)
    w = np.ones(d.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    return np.einsum("n,ni,nj->ij", w, d, d) / w.sum()


def _chord_tensor(unit_chords: np.ndarray) -> np.ndarray:
    return orientation_tensor(unit_chords[np.linalg.norm(unit_chords, axis=1) > 0])


def chord_orientation_tensor(system: FiberSystem) -> np.ndarray:
    """Orientation tensor of the fibers' unit chords (:func:`chords`), one-ball fibers left out: ``report.json``'s
    ``orientation_tensor`` (:func:`estimate` with ``full=True``). NaN when no fiber has a chord."""
    return _chord_tensor(chords(system))


def segment_orientation_tensor(system: FiberSystem) -> np.ndarray:
    """Length-weighted orientation tensor of the segments."""
    d = np.diff(system.x, axis=0)
    keep = np.ones(max(system.n_balls - 1, 0), dtype=bool)
    keep[system.offsets[1:-1] - 1] = False
    d = d[keep]
    ln = np.linalg.norm(d, axis=1)
    ok = ln > 0
    return orientation_tensor(d[ok] / ln[ok, None], ln[ok])


def overlap_pairs(system: FiberSystem, softshell: float = 1.0, related_path: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping non-related pairs ``(i, j)``, ``i < j``, sorted, and their overlaps
    (``engine.cellgrid.find_overlaps``, the one overlap search)."""
    if system.n_balls < 2:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    ov = find_overlaps(system.x, system.r, system.box, system.offsets, softshell, related_path,
                       fiber_id=system.fiber_id, pairs=True)
    return ov.pairs, ov.pair_overlap


def overlap_stats(system: FiberSystem, softshell: float = 1.0, related_path: int = 5) -> tuple[float, int]:
    """``(largest overlap, number of overlapping non-related pairs)``: the pairs of `overlap_pairs`, counted ball by
    ball without listing them (``engine.cellgrid.find_overlaps``)."""
    if system.n_balls < 2:
        return 0.0, 0
    ov = find_overlaps(system.x, system.r, system.box, system.offsets, softshell, related_path,
                       fiber_id=system.fiber_id)
    return ov.largest, ov.count


def fiber_volumes(system: FiberSystem) -> np.ndarray:
    """Volume of each fiber: the tube of its chain (an upper bound of the union of its balls).

    A fiber whose balls share one radius r is a spherocylinder, ``pi r^2 l + 4/3 pi r^3`` (SPEC 2.2). One
    whose radii vary (``per_point``, or after the shrink end step) is a tube of varying radius:
    ``sum_i pi (r_i^2 + r_{i+1}^2) / 2 |x_{i+1} - x_i| + 2/3 pi (r_0^3 + r_k^3)`` (the same for a fixed
    radius; ``engine.randomwalk.chain_volume`` counts the walk's fibers with it).
    """
    nf = system.n_fibers
    if nf == 0:
        return np.zeros(0)
    rbar = fiber_mean_radii(system)
    lengths = fiber_lengths(system)
    v = math.pi * rbar * rbar * lengths + 4.0 / 3.0 * math.pi * rbar**3
    r, off = system.r, system.offsets
    starts = off[:-1]
    rmin = np.minimum.reduceat(r, starts)
    rmax = np.maximum.reduceat(r, starts)
    vary = rmin != rmax
    if vary.any():
        fid = np.repeat(np.arange(nf), np.diff(off))
        same = fid[1:] == fid[:-1]
        d = np.linalg.norm(np.diff(system.x, axis=0), axis=1)
        r2 = r * r
        side = np.bincount(fid[1:][same], weights=(0.5 * (r2[:-1] + r2[1:]) * d)[same], minlength=nf)
        caps = r[starts] ** 3 + r[off[1:] - 1] ** 3
        tube = math.pi * side + 2.0 / 3.0 * math.pi * caps
        v = np.where(vary, tube, v)
    return v


def analytic_volume_fraction(system: FiberSystem) -> float:
    """Sum of the fiber volumes (:func:`fiber_volumes`) over the window volume (an upper bound)."""
    if system.n_fibers == 0:
        return 0.0
    return float(fiber_volumes(system).sum() / np.prod(system.box))


MAX_DEFAULT_VOXELS = 2**24


def default_voxel_size(system: FiberSystem) -> float:
    """Voxel side used when none is configured: the smallest radius / 5.

    Coarsened where needed so that the image has at most 2^24 (256^3) voxels:
    a large window with thin fibers would otherwise make every estimator
    record cost seconds to minutes. Configure ``estimators.voxel_size`` for
    a finer measurement.
    """
    if not system.n_balls:
        return 1.0
    h = float(system.r.min()) / 5.0
    return max(h, float(np.prod(system.box) / MAX_DEFAULT_VOXELS) ** (1.0 / 3.0))


def voxel_volume_fraction(system: FiberSystem, voxel_size: float | None = None) -> float:
    """Volume fraction of the union of balls on a periodic voxel image (the paper's density)."""
    from engine.voxel import volume_fraction

    if system.n_balls == 0:
        return 0.0
    h = voxel_size if voxel_size and voxel_size > 0 else default_voxel_size(system)
    return float(volume_fraction(system.x, system.r, system.box, voxel_size=h))


ESTIMATOR_KEYS = ("volume_fraction", "length", "radius", "kappa1", "kappa2", "beta")


def estimate(system: FiberSystem, axis: tuple[float, float, float] = (0.0, 0.0, 1.0),
             voxel_size: float | None = None, *, full: bool = False, softshell: float = 1.0,
             related_path: int = 5) -> dict:
    """All model estimators of one configuration.

    Returns a dict with ``volume_fraction`` (voxel), ``length``, ``radius``,
    ``kappa1``, ``kappa2``, ``beta``, ``volume_fraction_analytic``,
    ``aspect_ratio``; with ``full=True`` also ``max_overlap``,
    ``overlap_pairs``, ``orientation_tensor`` and
    ``segment_orientation_tensor``.
    """
    nf = system.n_fibers
    lengths, ch, s1, s2 = _fiber_geometry(system)
    radii = fiber_mean_radii(system)
    k1, k2 = _kappa_from_sums(s1, s2, np.diff(system.offsets) - 1) if nf else (math.nan, math.nan)
    out = {
        "volume_fraction": voxel_volume_fraction(system, voxel_size),
        "length": float(lengths.mean()) if nf else 0.0,
        "radius": mean_radius(system),
        "kappa1": k1,
        "kappa2": k2,
        "beta": beta_mle(ch, axis) if nf else math.nan,
        "volume_fraction_analytic": analytic_volume_fraction(system),
        "aspect_ratio": _aspect_ratio(radii, lengths) if nf else 0.0,
    }
    if full:
        mo, cnt = overlap_stats(system, softshell, related_path)
        out["max_overlap"] = mo
        out["overlap_pairs"] = cnt
        out["orientation_tensor"] = _chord_tensor(ch).tolist()  # chord_orientation_tensor, on the chords above
        out["segment_orientation_tensor"] = segment_orientation_tensor(system).tolist()
    return out
