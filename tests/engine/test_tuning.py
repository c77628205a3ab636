"""``engine.tuning``: the one module of thresholds and thread policy (issue 20)."""

from __future__ import annotations

import os
import subprocess
import sys

import numba
import numpy as np
import pytest

from engine import forces, randomwalk, tuning, verlet
from engine.config import Config
from engine.errors import ConfigError


def test_kernel_constants_are_compiled_as_tuned():
    """The constants numba compiled into the cached kernels are tuning's (a stale cache would keep old ones)."""
    assert forces.compiled_layout() == (tuning.SUM_BLOCK, tuning.RBLOCK, tuning.FASTCAP, tuning.PAIR_BUF,
                                        tuning.RUN_BITS)
    assert verlet.compiled_layout() == (tuning.RUN_GAP, tuning.RANK_SORT_MAX)


def test_the_walk_reads_its_threshold_from_tuning_and_the_bits_do_not_depend_on_it(monkeypatch):
    """With the threshold at 0 the walk runs its parallel kernel, above the ball count its serial one: the
    same chains either way (the walk has no copy of the threshold of its own)."""
    assert not hasattr(randomwalk, "PARALLEL_MIN_BALLS")
    ran: list[str] = []
    for name in ("_walk", "_walk_ser"):  # record which kernel each walk calls (then call it)
        kernel = getattr(randomwalk, name)
        monkeypatch.setattr(randomwalk, name, lambda *a, _k=kernel, _n=name: (ran.append(_n), _k(*a))[1])
    cfg = Config().with_values({"window.size": [40.0, 40.0, 40.0], "fibers.count": 30, "fibers.length": 30.0,
                                "fibers.radius": 1.0, "seed": 4})
    monkeypatch.setattr(tuning, "WALK_PARALLEL_MIN_BALLS", 0)
    par = randomwalk.random_walk(cfg)
    assert ran == ["_walk"]  # the parallel kernel at threshold 0
    monkeypatch.setattr(tuning, "WALK_PARALLEL_MIN_BALLS", 10**9)
    ser = randomwalk.random_walk(cfg)
    assert ran == ["_walk", "_walk_ser"]  # the serial one above the ball count
    assert par.n_balls > 100
    assert np.array_equal(par.x, ser.x) and np.array_equal(par.r, ser.r)


def test_set_threads_checks_or_clamps_and_none_leaves_the_count():
    saved = numba.get_num_threads()
    top = tuning.max_threads()
    try:
        assert tuning.set_threads(None) is None and numba.get_num_threads() == saved
        assert tuning.set_threads(1) == 1 and numba.get_num_threads() == 1
        assert tuning.set_threads(top) == top
        with pytest.raises(ConfigError, match="threads: must be >= 1"):
            tuning.set_threads(0)
        with pytest.raises(ConfigError, match=rf"threads: must be in \[1, {top}\] on this machine"):
            tuning.set_threads(top + 1)
        assert tuning.set_threads(0, clamp=True) is None  # 0 with clamp: leave it (a sweep's "no setting")
        assert tuning.set_threads(top + 5, clamp=True) == top
        assert tuning.set_threads(-3, clamp=True) == 1
    finally:
        numba.set_num_threads(saved)


def test_threads_sets_the_count_for_a_block_and_puts_it_back():
    saved = numba.get_num_threads()
    top = tuning.max_threads()
    try:
        numba.set_num_threads(top)
        with tuning.threads(1) as n:
            assert n == 1 and numba.get_num_threads() == 1
        assert numba.get_num_threads() == top
        with tuning.threads(None) as n:  # no setting, but what the block changes is undone
            assert n is None and numba.get_num_threads() == top
            numba.set_num_threads(1)
        assert numba.get_num_threads() == top
        with pytest.raises(RuntimeError), tuning.threads(top + 5, clamp=True):
            assert numba.get_num_threads() == top
            numba.set_num_threads(1)
            raise RuntimeError("inside")
        assert numba.get_num_threads() == top
        with pytest.raises(ConfigError, match="threads: must be >= 1"), tuning.threads(0):
            pass
        assert numba.get_num_threads() == top
    finally:
        numba.set_num_threads(saved)


def test_thread_policy_environment():
    """Importing the engine sets libgomp's short spin unless the user set one; the interactive policy adds
    passive waits, again unless set (checked in fresh interpreters: the environment is read once)."""
    code = ("import os, engine.packer; from engine import tuning; a = os.environ.get('GOMP_SPINCOUNT'); "
            "b = os.environ.get('OMP_WAIT_POLICY'); tuning.interactive_thread_policy(); "
            "print(a, b, os.environ.get('OMP_WAIT_POLICY'))")
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == [tuning.GOMP_SPINCOUNT, "None", "PASSIVE"]
    env.update(GOMP_SPINCOUNT="7", OMP_WAIT_POLICY="ACTIVE")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["7", "ACTIVE", "ACTIVE"]
