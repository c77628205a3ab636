"""Systems and fingerprints that several test modules share (the naive references are in ``tests/naive.py``)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from engine.config import Config
from engine.packer import Packer
from engine.randomwalk import fiber_volume


def bench_like(n_balls: int, seed: int = 11, phi: float = 0.45, every: int = 0) -> Config:
    """Chains of 50 balls, r = 1, spacing r/2, isotropic, at the analytic volume fraction ``phi``."""
    nf = max(1, round(n_balls / 50))
    side = (nf * fiber_volume(24.5, 1.0) / phi) ** (1.0 / 3.0)
    return Config({"seed": seed, "window": {"size": [side, side, side]},
                   "fibers": {"count": nf, "length": 24.5, "radius": 1.0},
                   "orientation": {"beta": 1.0}, "bending": {"kappa1": 10.0, "kappa2": 100.0},
                   "estimators": {"every": every}})


def digest(pk: Packer) -> str:
    h = hashlib.sha1(pk.system.x.tobytes())
    h.update(pk.system.r.tobytes())
    h.update(np.asarray(pk.history.total).tobytes())
    h.update(np.asarray(pk.history.repulsion).tobytes())
    h.update(np.asarray(pk.history.recover).tobytes())
    h.update(np.asarray(pk.history.max_overlap).tobytes())
    return h.hexdigest()


def make_sweep_folder(folder: Path, text: str) -> Path:
    """A sweep's output folder as ``fiberstudio sweep`` writes it, each realization packed by `run_one`."""
    from fiberstudio.jobs.sweep import ResultsTable, loads_sweep, run_one

    sw = loads_sweep(text)
    (folder / "runs").mkdir(parents=True)
    (folder / "sweep.toml").write_text(text, encoding="utf-8")
    table = ResultsTable(folder / "results.csv", sw)
    for rz in sw.realizations:
        table.set(rz, run_one(rz.config.to_dict(), str(folder / "runs" / rz.run_id)))
    table.write()
    return folder


# a dilute system in a long window: the paper's criterion is met with overlaps left (it counts fibers, not balls)
DILUTE = {"seed": 3, "window": {"size": [40.0, 200.0, 60.0]}, "fibers": {"count": 40, "length": 20.0, "radius": 2.0},
          "estimators": {"every": 0}}


def state_digest(s) -> str:
    """SHA-256 of a system's centres and radii (no history: `digest` adds it for a packer)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(s.x).tobytes())
    h.update(np.ascontiguousarray(s.r).tobytes())
    return h.hexdigest()


@contextmanager
def one_numba_thread() -> Iterator[None]:
    """Pack with one numba thread inside the block (for fixtures of any scope; ``conftest.one_thread`` uses it)."""
    import numba

    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(old)


def stretch_chain(pk, fiber: int = 5, periods: float = 200.0) -> str:
    """Stretch one fiber of ``pk``'s system along its chord to ``periods`` times the largest window side (the
    packing then diverges: the neighbour list cannot hold the image shifts). Returns ``"stretched"``."""
    s = pk.system
    a, b = s.offsets[fiber], s.offsets[fiber + 1]
    s.x[a:b] = s.x[a] + (s.x[a:b] - s.x[a]) * (periods * float(np.max(s.box)) / np.linalg.norm(s.x[b - 1] - s.x[a]))
    return "stretched"


def poison(pk, ball: int = 3) -> None:
    """Set one ball centre of ``pk``'s system to NaN (the next step gives non-finite forces)."""
    pk.system.x[ball] = np.nan


def straight_chains(n_fibers: int = 4, balls: int = 12, r: float = 1.0, box=(12.0, 12.0, 12.0)):
    """Straight chains of balls (spacing r / 2) along x, at different y and z: a state file's worth of fibers
    for the commands' tests (``save_state``)."""
    from engine.system import FiberSystem

    box = np.asarray(box, float)
    chains = [np.column_stack([1.0 + np.arange(balls) * r / 2, np.full(balls, 2.0 + 2.5 * i),
                               np.full(balls, 3.0 + 1.5 * i)]) for i in range(n_fibers)]
    x = np.concatenate(chains)
    n = x.shape[0]
    mu = np.tile([1.0, 0.0, 0.0], (n, 1))
    return FiberSystem(x, np.full(n, r), mu, np.arange(n_fibers + 1, dtype=np.int64) * balls, box,
                       np.tile([1.0, 0.0, 0.0], (n_fibers, 1)), np.zeros(n), np.full(n, np.pi))
