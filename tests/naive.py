"""Slow, obviously right references that the tests compare the engine against (stumpy's ``tests/naive.py``).

Each is plain numpy over all pairs or a closed form, written from SPEC's text and sharing no code with the engine.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

__all__ = ["reference_step", "friction", "angle_target", "pair_overlaps", "max_overlap", "reference_shrink",
           "stop_limit", "fiber_ids", "pairs_within", "smallest_gap", "kappa_ratios"]


def fiber_ids(offsets: np.ndarray) -> np.ndarray:
    """The fiber of every ball."""
    return np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))


def pair_overlaps(x: np.ndarray, r: np.ndarray, offsets: np.ndarray, box: np.ndarray, related_path: int = 5,
                  softshell: float = 1.0) -> np.ndarray:
    """The (N, N) matrix of ``Overlap(p, q) = softshell (r_p + r_q) - d(p, q)`` (minimum image), 0 on the diagonal
    and for related pairs (same fiber, index distance <= related_path); negative where they are apart."""
    n = x.shape[0]
    fid = fiber_ids(offsets)
    d = x[:, None, :] - x[None, :, :]
    d -= box * np.floor(d / box + 0.5)
    dist = np.sqrt((d * d).sum(-1))
    idx = np.arange(n)
    related = (fid[:, None] == fid[None, :]) & (np.abs(idx[:, None] - idx[None, :]) <= related_path)
    return np.where(related, 0.0, softshell * (r[:, None] + r[None, :]) - dist)


def max_overlap(x, r, offsets, box, related_path: int = 5, softshell: float = 1.0) -> tuple[float, int]:
    """The largest positive overlap (0 if none) and the number of overlapping pairs."""
    ov = pair_overlaps(np.asarray(x), np.asarray(r), np.asarray(offsets), np.asarray(box), related_path, softshell)
    iu = np.triu_indices(ov.shape[0], 1)
    pos = ov[iu][ov[iu] > 0]
    return (float(pos.max()) if pos.size else 0.0), int(pos.size)


def reference_shrink(x, r, offsets, box, related_path: int = 5, softshell: float = 1.0) -> np.ndarray:
    """SPEC 3.6's shrink end step: ``r' = r - max_q Overlap(p, q) / (2 softshell)`` on overlapping balls."""
    ov = np.maximum(pair_overlaps(np.asarray(x), np.asarray(r), np.asarray(offsets), np.asarray(box),
                                  related_path, softshell), 0.0)
    m = ov.max(axis=1)
    return np.where(m > 0, r - m / (2.0 * softshell), r)


def stop_limit(box, n_fibers: int, stop_factor: float = 0.002) -> float:
    """SPEC 3.6: ``stop_factor * s_W * n``, ``s_W`` the cube root of the window volume."""
    return stop_factor * float(np.prod(np.asarray(box, dtype=np.float64))) ** (1.0 / 3.0) * n_fibers


def friction(v, xs, xe):
    v = np.asarray(v, dtype=np.float64)
    out = np.where(v < xs, 0.0, np.where(v > xe, 1.0, 0.5 - 0.5 * np.cos(np.pi * (v - xs) / max(xe - xs, 1e-300))))
    return out


def angle_target(h1, h2, alpha0):
    """Solve atan(h1/z0) + atan(h2/z0) = alpha0 for z0 > 0 by bisection (independent of the engine)."""
    if alpha0 >= math.pi:
        return 0.0
    g = lambda z: math.atan(h1 / z) + math.atan(h2 / z) - alpha0  # noqa: E731  decreasing in z
    lo, hi = 1e-300, 1.0
    while g(hi) > 0:
        hi *= 2.0
    return brentq(g, lo, hi, xtol=1e-300, rtol=4 * np.finfo(float).eps, maxiter=500)


def reference_step(x, r, offsets, d_orig, a_orig, box, *, softshell, related_path, rho, ds, de, as_deg, ae_deg,
                   max_step):
    """One Jacobi step of SPEC 3, in plain numpy over all pairs."""
    n = x.shape[0]
    fid = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    # repulsion: every non-related pair, minimum image
    d = x[:, None, :] - x[None, :, :]
    d -= box * np.floor(d / box + 0.5)
    dist = np.sqrt((d * d).sum(-1))
    idx = np.arange(n)
    related = (fid[:, None] == fid[None, :]) & (np.abs(idx[:, None] - idx[None, :]) <= related_path)
    reach = softshell * (r[:, None] + r[None, :])
    ov = np.where(related, 0.0, np.maximum(0.0, reach - dist))
    assert not np.any((ov > 0) & (dist < 1e-9)), "the reference does not do coincident centres"
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(ov > 0, 0.5 * ov / dist, 0.0)
    f_rp = (w[:, :, None] * d).sum(axis=1)
    # springs and angles
    f_rec = np.zeros_like(x)
    sharp_folds = 0
    as_, ae = math.radians(as_deg), math.radians(ae_deg)
    for f in range(len(offsets) - 1):
        a, b = offsets[f], offsets[f + 1]
        for p in range(a, b):
            for q, D in ((p - 1, d_orig[p - 1] if p > a else None), (p + 1, d_orig[p] if p < b - 1 else None)):
                if D is None:
                    continue
                v = x[p] - x[q]
                cur = np.linalg.norm(v)
                dD = D - cur
                f_rec[p] += friction(abs(dD) / D, ds, de) * dD * v / cur
            if a < p < b - 1:
                x1, xp, x2 = x[p - 1], x[p], x[p + 1]
                u1, u2 = x1 - xp, x2 - xp
                alpha = math.atan2(np.linalg.norm(np.cross(u1, u2)), float(u1 @ u2))
                fa = float(friction(a_orig[p] - alpha, as_, ae))
                if fa > 0:
                    u = x2 - x1
                    t = float((xp - x1) @ u / (u @ u))
                    m = x1 + t * u
                    L = np.linalg.norm(u)
                    h1, h2 = t * L, (1 - t) * L
                    z = np.linalg.norm(m - xp)
                    if h1 > 0 and h2 > 0:
                        z0 = angle_target(h1, h2, a_orig[p])
                        f_rec[p] += fa * (z - z0) * (m - xp) / z
                    else:  # sharp fold: toward the apex of the isosceles triangle with angle alpha0 on x1 x2
                        apex = 0.5 * (x1 + x2) + (xp - m) / z * (0.5 * L / math.tan(0.5 * a_orig[p]))
                        f_rec[p] += fa * (apex - xp)
                        sharp_folds += 1
    F = f_rp + rho * f_rec
    fn = np.linalg.norm(F, axis=1)
    f_max = max_step * r.min()
    scale = np.where(fn > f_max, f_max / np.maximum(fn, 1e-300), 1.0)
    Fc = F * scale[:, None]
    iu = np.triu_indices(n, 1)
    return {"x": x + Fc, "repulsion": np.linalg.norm(f_rp, axis=1).sum(),
            "recover": np.linalg.norm(rho * f_rec, axis=1).sum(), "total": np.linalg.norm(Fc, axis=1).sum(),
            "max_overlap": ov.max(initial=0.0), "overlap_pairs": int((ov[iu] > 0).sum()),
            "sharp_folds": sharp_folds}


def pairs_within(x, offsets, box, dist: float, related_path: int = 5) -> np.ndarray:
    """Every ordered pair ``(p, q)`` of non-related balls (not the same, not of one fiber at most ``related_path``
    indices apart) closer than ``dist`` (minimum image), sorted by ``p`` then ``q``: what a neighbour list of
    radius ``dist`` must hold."""
    x = np.asarray(x, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    n = x.shape[0]
    fid = fiber_ids(np.asarray(offsets))
    idx = np.arange(n)
    out = []
    for a in range(0, n, 512):  # rows in slabs: the full (N, N, 3) difference would not fit for large N
        d = x[a:a + 512, None, :] - x[None, :, :]
        d -= box * np.floor(d / box + 0.5)
        dd = np.sqrt((d * d).sum(-1))
        rows = idx[a:a + 512]
        related = (fid[rows][:, None] == fid[None, :]) & (np.abs(rows[:, None] - idx[None, :]) <= related_path)
        p, q = np.nonzero((dd < dist) & ~related & (rows[:, None] != idx[None, :]))
        out.append(np.stack([rows[p], q], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2), dtype=np.int64)


def smallest_gap(s, related_path: int = 5) -> float:
    """The smallest surface gap ``d - r_p - r_q`` over every non-related pair of ``s`` (minimum image), without a
    tree."""
    ov = pair_overlaps(s.x, s.r, s.offsets, s.box, related_path)  # r_p + r_q - d, 0 for related pairs
    n = s.n_balls
    iu = np.triu_indices(n, 1)
    fid = np.repeat(np.arange(s.n_fibers), np.diff(s.offsets))
    related = (fid[iu[0]] == fid[iu[1]]) & (np.abs(iu[0] - iu[1]) <= related_path)
    return float((-ov[iu])[~related].min())


def kappa_ratios(x: np.ndarray, offsets: np.ndarray, walk_x: np.ndarray) -> tuple[float, float]:
    """kappa1-hat and kappa2-hat of ``x`` over the walk's, from SPEC 4's formulas written out per fiber."""
    def hats(xx):
        v1, v2 = [], []
        for a, b in zip(offsets[:-1], offsets[1:]):
            d = np.diff(xx[a:b], axis=0)
            mu = d / np.linalg.norm(d, axis=1)[:, None]
            chord = xx[b - 1] - xx[a]
            chord = chord / np.linalg.norm(chord)
            v1.append(((mu - chord) ** 2).sum(axis=1).mean())
            if len(mu) > 1:
                v2.append(((mu[1:] - mu[:-1]) ** 2).sum(axis=1).sum() / (len(mu) - 1))
        return 1.0 / np.mean(v1), 2.0 / np.mean(v2)

    k, w = hats(x), hats(walk_x)
    return k[0] / w[0], k[1] / w[1]


def beta_ratio(x: np.ndarray, offsets: np.ndarray, walk_x: np.ndarray, axis) -> float:
    """beta-hat of ``x`` over the walk's: SPEC 4's likelihood ``n log b - 3/2 sum log(1 + (b^2 - 1) u^2)`` of the
    chords maximised on a fine grid of log b (0.1 % apart, 1e-4 to 1e4), with no optimiser of the engine's."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    grid = np.exp(np.linspace(np.log(1e-4), np.log(1e4), 18421))

    def hat(xx):
        ch = np.array([xx[e - 1] - xx[s] for s, e in zip(offsets[:-1], offsets[1:]) if e - s > 1])
        u2 = ((ch @ a) / np.linalg.norm(ch, axis=1)) ** 2
        ll = [len(u2) * np.log(b) - 1.5 * np.log1p((b * b - 1.0) * u2).sum() for b in grid]
        return grid[int(np.argmax(ll))]

    return float(hat(x) / hat(walk_x))
