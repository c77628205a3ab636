"""Benchmark of the scene builder, the off-screen render and the tube export (`fiberstudio.scene`, ...).

A random system of 100,000 balls (4,000 bent chains of 25 balls, radius 1.2 % of a unit window, spacing half a
radius, so most chains cross a window face) is

* ``tubes_100k_s``: turned into polylines and capped 12-sided tubes (`polylines` + `tubes`), unwrapped;
* ``tubes_wrapped_100k_s``: the same in wrapped mode (chains cut at the window faces);
* ``scene_update_100k_s``: `Scene.update` (points and arrays moved in place) plus the live tube filter
  re-executing, i.e. the per-frame cost of the GUI without drawing;
* ``render_1600x1200_100k_s``: rendered off-screen at 1600 x 1200 (tubes, colour by fiber, iso view), PNG
  written, plotter set-up included;
* ``render_balls_1600x1200_100k_s``: the same with the balls view (Gaussian sphere splats);
* ``stl_wrapped_100k_s``: exported as a closed, wrapped, binary STL (cut, tubes, merge, triangulate, write);
* ``tiff_labels_512_100k_s``: exported as a 512^3 labelled (uint16) ImageJ TIFF (voxelisation + write).

Each timing is the median of 3 repeats after one warm-up; ``quick`` uses 10,000 balls, 800 x 600 and 128^3.
Targets (issue 3): tubes <= 1 s, render <= 3 s, 512^3 labelled image <= 3 s.
"""

from __future__ import annotations

import tempfile
from functools import partial
from pathlib import Path

import numpy as np

from benchmarks.timing import median_seconds
from engine.system import FiberSystem

BALLS_PER_FIBER = 25
RADIUS = 0.012  # fraction of the window side
SPACING = 0.5  # distance of consecutive balls, in radii

#: every figure here is timed after one untimed call (imports, shader compilation)
_median_time = partial(median_seconds, warmup=True)


def make_system(n_fibers: int, seed: int = 0) -> FiberSystem:
    """Random bent chains of ``BALLS_PER_FIBER`` balls in the unit window (unwrapped centres)."""
    rng = np.random.default_rng(seed)
    k = BALLS_PER_FIBER
    d0 = rng.normal(size=(n_fibers, 1, 3))
    steps = d0 / np.linalg.norm(d0, axis=2, keepdims=True) + 0.15 * rng.normal(size=(n_fibers, k - 1, 3))
    steps *= SPACING * RADIUS / np.linalg.norm(steps, axis=2, keepdims=True)
    start = rng.uniform(0.0, 1.0, size=(n_fibers, 1, 3))
    x = np.concatenate([start, start + np.cumsum(steps, axis=1)], axis=1).reshape(-1, 3)
    n = x.shape[0]
    offsets = np.arange(n_fibers + 1, dtype=np.int64) * k
    mu = np.zeros((n, 3))
    mu[:, 2] = 1.0
    d_orig = np.full(n, SPACING * RADIUS)
    d_orig[offsets[1:] - 1] = 0.0
    return FiberSystem(x, np.full(n, RADIUS), mu, offsets, np.ones(3), d0[:, 0, :], d_orig, np.full(n, np.pi))


def run(quick: bool = False) -> dict[str, float]:
    """Time tube building, off-screen rendering, the wrapped STL export and a labelled TIFF export.

    Parameters
    ----------
    quick : bool, default False
        10,000 balls, an 800 x 600 frame and a 128^3 image instead of 100,000 balls, 1600 x 1200 and 512^3.

    Returns
    -------
    dict
        Seconds per operation (median of 3) and the system size (``n_balls``).
    """
    import pyvista as pv

    from fiberstudio.jobs.export import export_tubes, export_voxels
    from fiberstudio.jobs.render import render_system
    from fiberstudio.scene import Scene, polylines, tubes

    pv.OFF_SCREEN = True
    n_fibers = 400 if quick else 4000
    size = (800, 600) if quick else (1600, 1200)
    system = make_system(n_fibers)
    zeros = np.zeros(system.n_balls)
    tag = f"{system.n_balls // 1000}k"
    w, h = size
    out: dict[str, float] = {"n_balls": float(system.n_balls)}
    out[f"tubes_{tag}_s"] = _median_time(lambda: tubes(polylines(system, "unwrapped", overlap=zeros)))
    out[f"tubes_wrapped_{tag}_s"] = _median_time(lambda: tubes(polylines(system, "wrapped", overlap=zeros)))
    scene = Scene(system)
    moved = system.x + 1e-3

    out[f"scene_update_{tag}_s"] = _median_time(lambda: scene.update(moved, overlap=zeros))
    with tempfile.TemporaryDirectory() as d:
        png = Path(d) / "frame.png"
        out[f"render_{w}x{h}_{tag}_s"] = _median_time(lambda: render_system(system, png, size=size))
        out[f"render_balls_{w}x{h}_{tag}_s"] = _median_time(
            lambda: render_system(system, png, size=size, balls=True))
        stl = Path(d) / "tubes.stl"
        out[f"stl_wrapped_{tag}_s"] = _median_time(lambda: export_tubes(system, stl, "stl", wrapped=True))
        n = 128 if quick else 512
        tif = Path(d) / "labels.tif"
        out[f"tiff_labels_{n}_{tag}_s"] = _median_time(
            lambda: export_voxels(system, tif, "tiff", shape=(n, n, n), labels=True))
    return out


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
