"""Benchmark of the periodic voxelisation (`engine.voxel`).

A random fiber-like system of about 100,000 balls (radius 1.2 % of the window side, chains of 25 balls spaced
by 1.2 radii, volume fraction about 0.45) is voxelised into a 512^3 labelled image (label = fiber id) and a
512^3 binary image, and its voxel volume fraction is measured; ``quick`` does the same on a 128^3 grid. Each
timing is the median of 3 repeats after a JIT warm-up.
"""

from __future__ import annotations

import numpy as np

from benchmarks.timing import median_seconds
from engine.voxel import volume_fraction, voxelize

BALLS_PER_FIBER = 25
RADIUS = 0.012  # fraction of the window side
SPACING = 1.2  # distance of consecutive balls, in radii
N_FIBERS = 4000


def make_system(n_fibers: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Random bent chains of balls in the unit window (unwrapped centres).

    Returns
    -------
    x : ndarray (N, 3)
        Unwrapped ball centres.
    r : ndarray (N,)
        Radii (all ``RADIUS``).
    labels : ndarray (N,) int64
        Fiber id of every ball.
    box : ndarray (3,)
        The unit window.
    """
    rng = np.random.default_rng(seed)
    k = BALLS_PER_FIBER
    d0 = rng.normal(size=(n_fibers, 1, 3))
    steps = d0 / np.linalg.norm(d0, axis=2, keepdims=True) + 0.3 * rng.normal(size=(n_fibers, k - 1, 3))
    steps *= SPACING * RADIUS / np.linalg.norm(steps, axis=2, keepdims=True)
    start = rng.uniform(0.0, 1.0, size=(n_fibers, 1, 3))
    x = np.concatenate([start, start + np.cumsum(steps, axis=1)], axis=1).reshape(-1, 3)
    r = np.full(x.shape[0], RADIUS)
    labels = np.repeat(np.arange(n_fibers, dtype=np.int64), k)
    return x, r, labels, np.ones(3)


def run(quick: bool = False) -> dict[str, float]:
    """Time the voxelisation; returns seconds per image and the system size.

    Parameters
    ----------
    quick : bool
        Use a 128^3 grid instead of 512^3 (same system).

    Returns
    -------
    dict
        ``voxel_{n}_labels_s``, ``voxel_{n}_binary_s``, ``voxel_{n}_volume_fraction_s`` (median seconds),
        ``voxel_n_balls`` and ``voxel_volume_fraction`` (measured on the grid), with ``n`` = 512 or 128.
    """
    n = 128 if quick else 512
    x, r, labels, box = make_system(N_FIBERS)
    shape = (n, n, n)

    # JIT warm-up on a tiny grid (compiles every kernel and dtype that is timed)
    voxelize(x[:100], r[:100], box, shape=(8, 8, 8))
    voxelize(x[:100], r[:100], box, shape=(8, 8, 8), labels=labels[:100])
    volume_fraction(x[:100], r[:100], box, shape=(8, 8, 8))

    t_lab = median_seconds(lambda: voxelize(x, r, box, shape=shape, labels=labels))
    t_bin = median_seconds(lambda: voxelize(x, r, box, shape=shape))
    t_vf = median_seconds(lambda: volume_fraction(x, r, box, shape=shape))
    phi = volume_fraction(x, r, box, shape=shape)
    return {
        f"voxel_{n}_labels_s": t_lab,
        f"voxel_{n}_binary_s": t_bin,
        f"voxel_{n}_volume_fraction_s": t_vf,
        "voxel_n_balls": float(x.shape[0]),
        "voxel_volume_fraction": phi,
    }


if __name__ == "__main__":
    for key, value in run().items():
        print(f"{key}: {value:.4g}")
