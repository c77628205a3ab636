"""Shared fixtures: JIT warm-up once per session, small systems."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")


@pytest.fixture(scope="session", autouse=True)
def warm_kernels():
    """Compile (or load from cache) the engine kernels once, before any timing-sensitive test."""
    from engine.config import Config
    from engine.packer import Packer
    from engine.randomwalk import random_walk

    cfg = Config({"seed": 3, "window": {"size": 40.0}, "fibers": {"count": 4, "length": 10.0, "radius": 2.0},
                  "estimators": {"every": 1}})
    pk = Packer(random_walk(cfg), cfg)
    pk.step(2)
    pk.finish()
    yield


@pytest.fixture
def one_thread():
    """Pack with one numba thread (far faster on a shared, loaded machine; results do not depend on it)."""
    import numba

    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
