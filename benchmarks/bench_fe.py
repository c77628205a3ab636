"""Benchmark of the Abaqus voxel mesh (`fiberstudio.fe`): a 256^3 label image as C3D8 elements.

The system is `benchmarks.bench_voxel`'s random fiber-like one (4000 chains of 25 balls, about 100,000 balls,
volume fraction about 0.45), voxelised with the fiber ids into 256^3 voxels (``quick``: 64^3). Timed, each the
median of 3 repeats after a warm-up: building the mesh (`fiberstudio.fe.voxel_mesh`, with the per-fiber element
sets) and writing the ``.inp`` file (`fiberstudio.fe.write_abaqus`), and the file's size. For comparison, meshio's
own Abaqus writer on the 64^3 mesh (the one `write_abaqus` replaced; it formats line by line in Python).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.bench_voxel import N_FIBERS, make_system
from benchmarks.timing import median_seconds
from engine.voxel import voxelize

FULL, QUICK = 256, 64


def run(quick: bool = False) -> dict[str, float]:
    """Time the mesh and its file; returns seconds, the file size in MB and the ratio to meshio's writer."""
    import meshio

    from fiberstudio.fe import voxel_mesh, write_abaqus

    n = QUICK if quick else FULL
    repeats = 1 if quick else 3
    x, r, lab, box = make_system(N_FIBERS)  # label images: fiber id + 1, 0 the matrix
    img = voxelize(x, r, box, shape=(n, n, n), labels=lab)
    spacing = (1.0 / n, 1.0 / n, 1.0 / n)
    small = img if n == QUICK else voxelize(x, r, box, shape=(QUICK,) * 3, labels=lab)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mesh.inp"
        write_abaqus(voxel_mesh(small, (1.0 / QUICK,) * 3), path)  # warm-up: numba kernels from the cache
        t_mesh = median_seconds(lambda: voxel_mesh(img, spacing, fiber_sets=True), repeats)
        mesh = voxel_mesh(img, spacing, fiber_sets=True)
        t_write = median_seconds(lambda: write_abaqus(mesh, path), repeats)
        size = os.path.getsize(path)
        mesh = None  # free the 256^3 mesh before the small ones
        ms = voxel_mesh(small, (1.0 / QUICK,) * 3, fiber_sets=True)
        ref = Path(tmp) / "meshio.inp"
        m = meshio.Mesh(ms.points, [("hexahedron", ms.hexes)], cell_sets={k: [v] for k, v in ms.cell_sets.items()},
                        point_sets=dict(ms.point_sets))
        t_meshio = median_seconds(lambda: meshio.abaqus.write(str(ref), m), 1)
        t_small = median_seconds(lambda: write_abaqus(ms, path), 3)
        size_meshio, size_small = os.path.getsize(ref), os.path.getsize(path)
    return {"voxels": float(n) ** 3, "elements_fiber_fraction": float(np.count_nonzero(img)) / img.size,
            "mesh_s": t_mesh, "write_s": t_write, "total_s": t_mesh + t_write, "file_MB": size / 1e6,
            "bytes_per_element": size / img.size,
            f"meshio_writer_{QUICK}_s": t_meshio, f"write_{QUICK}_s": t_small,
            "speedup_over_meshio": t_meshio / t_small, "size_ratio_to_meshio": size_small / size_meshio}


if __name__ == "__main__":
    for k, v in run(quick=bool(os.environ.get("QUICK"))).items():
        print(f"{k}: {v:.4g}")
