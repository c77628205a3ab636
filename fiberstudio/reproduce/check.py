"""Independent hardcore check: every non-related pair, found with a periodic KD-tree.

This deliberately uses nothing of the engine's neighbour search or estimators
(scipy's ``cKDTree`` with ``boxsize`` for the periodic minimum image, then
plain numpy), so that a packing the engine calls hardcore is verified by a
second, unrelated code path.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _wrap(x: np.ndarray, box: np.ndarray) -> np.ndarray:
    w = np.mod(x, box)
    # np.mod can return exactly box for tiny negative inputs; cKDTree wants [0, box)
    return np.where(w >= box, w - box, w)


def overlap_check(x: np.ndarray, r: np.ndarray, offsets: np.ndarray, box: np.ndarray,
                  related_path: int = 5, softshell: float = 1.0) -> dict:
    """Largest overlap and number of overlapping pairs among all non-related pairs.

    Two balls are related when they belong to the same fiber and their index
    distance is at most ``related_path`` (SPEC 3.1). Overlap of a pair is
    ``softshell (r_p + r_q) - d`` with ``d`` the periodic minimum-image
    distance; a pair counts when this is > 0.

    Returns
    -------
    dict
        ``max_overlap``, ``overlap_pairs``, ``pairs_checked`` (pairs within the
        interaction distance), ``related_path``, ``method``.
    """
    x = np.asarray(x, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    n = x.shape[0]
    out = {"max_overlap": 0.0, "overlap_pairs": 0, "pairs_checked": 0, "related_path": int(related_path),
           "softshell": float(softshell), "method": "scipy cKDTree(boxsize) + numpy minimum image"}
    if n < 2:
        return out
    fid = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    tree = cKDTree(_wrap(x, box), boxsize=box)
    reach = 2.0 * softshell * float(r.max())
    pairs = tree.query_pairs(reach, output_type="ndarray")
    if pairs.shape[0] == 0:
        return out
    i, j = pairs[:, 0], pairs[:, 1]
    keep = ~((fid[i] == fid[j]) & (np.abs(i - j) <= related_path))
    i, j = i[keep], j[keep]
    d = x[i] - x[j]
    d -= box * np.round(d / box)
    dist = np.sqrt((d * d).sum(axis=1))
    ov = softshell * (r[i] + r[j]) - dist
    pos = ov > 0.0
    out["pairs_checked"] = int(i.size)
    out["overlap_pairs"] = int(pos.sum())
    out["max_overlap"] = float(ov[pos].max()) if pos.any() else 0.0
    return out


def check_system(system, related_paths: tuple[int, ...] = (5,), softshell: float = 1.0) -> dict:
    """:func:`overlap_check` of a ``FiberSystem`` for each relation in ``related_paths``."""
    return {f"related_path_{rp}": overlap_check(system.x, system.r, system.offsets, system.box, rp, softshell)
            for rp in sorted(set(int(v) for v in related_paths))}
