"""Benchmark of ``fiberstudio fit`` (docs/fit.md): fitting 1,000 fibers.

A random walk of 1,000 fibers (length 50, radius 2.5, so 41 balls a fiber; beta 1, kappa1 10, kappa2 100, window
250^3) is written as a CSV of centre lines; the figures are the medians over the repeats (5, ``quick`` 3) of
reading that CSV, of the whole fit without the packing (`fiberstudio.jobs.fit.fit_centrelines` with
``pack=False``: the measurements, the distribution and orientation fits and the kappa calibration), and of one
calibration walk (`engine.fitting.kappa_map`, 3,000 fibers), after a warm-up fit (the JIT caches).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from benchmarks.timing import median_seconds
from engine.config import Config
from engine.fitting import CALIBRATION_FIBERS, kappa_map
from engine.randomwalk import random_walk
from fiberstudio.centrelines import read_centrelines, write_csv
from fiberstudio.jobs.fit import fit_centrelines

N_FIBERS = 1000
CONFIG = {"seed": 1, "window": {"size": [250.0] * 3}, "fibers": {"count": N_FIBERS, "length": 50.0, "radius": 2.5},
          "orientation": {"beta": 1.0}, "bending": {"kappa1": 10.0, "kappa2": 100.0}, "packing": {"max_steps": 0}}


def run(quick: bool = False) -> dict[str, float]:
    """Time reading and fitting 1,000 fibers; seconds (medians) and the calibration's walk count."""
    repeats = 3 if quick else 5
    system = random_walk(Config(CONFIG))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fibers.csv"
        write_csv(system, path)
        res = fit_centrelines(path, window=CONFIG["window"]["size"], pack=False)  # warm-up
        read_s = median_seconds(lambda: read_centrelines(path), repeats)
        fit_s = median_seconds(lambda: fit_centrelines(path, window=CONFIG["window"]["size"], pack=False), repeats)
    base = Config({**CONFIG, "fibers": {**CONFIG["fibers"], "count": CALIBRATION_FIBERS}})
    walk_s = median_seconds(lambda: kappa_map(base, 10.0, 100.0), repeats)
    return {
        "fibers": float(N_FIBERS),
        "balls": float(system.n_balls),
        "read_csv_s": read_s,
        "fit_s": fit_s,
        "calibration_walks": float(res.fitted["calibration"]["walks"]),
        "calibration_walk_s": walk_s,
        "fitted_kappa1": float(res.fitted["kappa1"]),
        "fitted_kappa2": float(res.fitted["kappa2"]),
    }


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:<22}{v:.4g}")
