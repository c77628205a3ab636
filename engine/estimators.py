"""Estimators of SPEC 4: small functions over one configuration."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar

from engine.cellgrid import CellGrid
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


def fiber_lengths(system: FiberSystem) -> np.ndarray:
    """Polyline length of each fiber (unwrapped centres)."""
    if system.n_balls == 0:
        return np.zeros(system.n_fibers)
    seg = np.linalg.norm(np.diff(system.x, axis=0), axis=1)
    seg = np.concatenate([[0.0], np.cumsum(seg)])
    a = system.offsets[:-1]
    b = system.offsets[1:] - 1
    return seg[b] - seg[a]


def fiber_mean_radii(system: FiberSystem) -> np.ndarray:
    """Mean ball radius of each fiber."""
    counts = np.diff(system.offsets)
    if system.n_fibers == 0:
        return np.zeros(0)
    return np.add.reduceat(system.r, system.offsets[:-1]) / counts


def chords(system: FiberSystem) -> np.ndarray:
    """Unit chord ``(x_last - x_first)/|...|`` of each fiber (zero for one-ball fibers)."""
    c = system.x[system.offsets[1:] - 1] - system.x[system.offsets[:-1]]
    n = np.linalg.norm(c, axis=1, keepdims=True)
    return np.where(n > 0, c / np.maximum(n, 1e-300), 0.0)


def mean_length(system: FiberSystem) -> float:
    return float(fiber_lengths(system).mean()) if system.n_fibers else 0.0


def mean_radius(system: FiberSystem) -> float:
    return float(system.r.mean()) if system.n_balls else 0.0


def aspect_ratio(system: FiberSystem) -> float:
    """Mean of ``(2 r + l) / (2 r)`` over fibers (r the fiber's mean radius)."""
    if system.n_fibers == 0:
        return 0.0
    r = fiber_mean_radii(system)
    return float(np.mean((2.0 * r + fiber_lengths(system)) / (2.0 * r)))


def kappa_hats(system: FiberSystem) -> tuple[float, float]:
    """``(kappa1_hat, kappa2_hat)`` of SPEC 4 (approximate by design).

    ``Var1 = mean_j (1/l_j) sum_i |mu_ji - mubar_j|^2``, ``kappa1 = 1/Var1``;
    ``Var2 = mean_j (1/(l_j-1)) sum_i |mu_ji - mu_j,i+1|^2``, ``kappa2 = 2/Var2``,
    with ``l_j`` the number of segments. Fibers with too few segments are
    left out; ``inf`` when the variance is 0 (straight fibers).
    """
    seg = segment_vectors(system)
    nseg = np.diff(system.offsets) - 1
    if seg.shape[0] == 0:
        return math.nan, math.nan
    fid = np.repeat(np.arange(system.n_fibers), np.maximum(nseg, 0))
    ch = chords(system)
    dev = ((seg - ch[fid]) ** 2).sum(axis=1)
    s1 = np.bincount(fid, weights=dev, minlength=system.n_fibers)
    ok1 = nseg >= 1
    var1 = float(np.mean(s1[ok1] / nseg[ok1])) if ok1.any() else math.nan
    # consecutive segments within one fiber
    same = fid[1:] == fid[:-1]
    d2 = ((seg[1:] - seg[:-1]) ** 2).sum(axis=1)[same]
    s2 = np.bincount(fid[1:][same], weights=d2, minlength=system.n_fibers)
    ok2 = nseg >= 2
    var2 = float(np.mean(s2[ok2] / (nseg[ok2] - 1))) if ok2.any() else math.nan
    k1 = math.inf if var1 == 0 else 1.0 / var1
    k2 = math.inf if var2 == 0 else 2.0 / var2
    return k1, k2


def beta_loglik(beta: float, u: np.ndarray) -> float:
    """Log-likelihood (up to a constant) of the beta distribution for ``u = cos(theta)``."""
    return len(u) * math.log(beta) - 1.5 * float(np.sum(np.log1p((beta * beta - 1.0) * u * u)))


def beta_mle(directions: np.ndarray, axis: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> float:
    """Maximum-likelihood beta of axial directions with the known axis (SPEC 4).

    Maximises ``n log beta - 3/2 sum log(1 + (beta^2 - 1) u^2)`` over
    ``log beta`` in [-12, 12].
    """
    d = np.asarray(directions, dtype=np.float64)
    n = np.linalg.norm(d, axis=1)
    d = d[n > 0] / n[n > 0, None]
    if d.shape[0] == 0:
        return math.nan
    u = d @ np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    u2 = np.clip(u * u, 0.0, 1.0)

    def neg(t: float) -> float:
        b2 = math.exp(2.0 * t)
        return -(len(u2) * t - 1.5 * float(np.sum(np.log1p((b2 - 1.0) * u2))))

    res = minimize_scalar(neg, bounds=(-12.0, 12.0), method="bounded", options={"xatol": 1e-10})
    return float(math.exp(res.x))


def orientation_tensor(directions: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Second-order orientation tensor ``A2 = mean d d^T`` (optionally weighted)."""
    d = np.asarray(directions, dtype=np.float64)
    if d.shape[0] == 0:
        return np.full((3, 3), math.nan)
    w = np.ones(d.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    return np.einsum("n,ni,nj->ij", w, d, d) / w.sum()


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
    """Overlapping non-related pairs ``(i, j)`` and their overlaps, from the cell grid."""
    if system.n_balls < 2:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    cutoff = 2.0 * softshell * float(system.r.max())
    pairs = CellGrid(system.x, system.box, cutoff).pairs()
    if pairs.shape[0] == 0:
        return pairs, np.zeros(0)
    i, j = pairs[:, 0], pairs[:, 1]
    fid = system.fiber_id
    related = (fid[i] == fid[j]) & (np.abs(i - j) <= related_path)
    i, j = i[~related], j[~related]
    d = np.asarray(system.x[i] - system.x[j])
    d -= system.box * np.floor(d / system.box + 0.5)
    dist = np.sqrt((d * d).sum(axis=1))
    ov = softshell * (system.r[i] + system.r[j]) - dist
    keep = ov > 0
    return np.stack([i[keep], j[keep]], axis=1), ov[keep]


def overlap_stats(system: FiberSystem, softshell: float = 1.0, related_path: int = 5) -> tuple[float, int]:
    """``(largest overlap, number of overlapping non-related pairs)``."""
    _, ov = overlap_pairs(system, softshell, related_path)
    return (float(ov.max()) if ov.size else 0.0), int(ov.size)


def analytic_volume_fraction(system: FiberSystem) -> float:
    """Sum of spherocylinder fiber volumes over the window volume (an upper bound)."""
    if system.n_fibers == 0:
        return 0.0
    r = fiber_mean_radii(system)
    v = math.pi * r * r * fiber_lengths(system) + 4.0 / 3.0 * math.pi * r**3
    return float(v.sum() / np.prod(system.box))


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
    k1, k2 = kappa_hats(system) if system.n_fibers else (math.nan, math.nan)
    ch = chords(system)
    out = {
        "volume_fraction": voxel_volume_fraction(system, voxel_size),
        "length": mean_length(system),
        "radius": mean_radius(system),
        "kappa1": k1,
        "kappa2": k2,
        "beta": beta_mle(ch, axis) if system.n_fibers else math.nan,
        "volume_fraction_analytic": analytic_volume_fraction(system),
        "aspect_ratio": aspect_ratio(system),
    }
    if full:
        mo, cnt = overlap_stats(system, softshell, related_path)
        out["max_overlap"] = mo
        out["overlap_pairs"] = cnt
        out["orientation_tensor"] = orientation_tensor(ch[np.linalg.norm(ch, axis=1) > 0]).tolist()
        out["segment_orientation_tensor"] = segment_orientation_tensor(system).tolist()
    return out
