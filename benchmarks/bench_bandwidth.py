"""How close the packing step is to this machine's memory bandwidth (issue 23).

Figures (``run(quick)``; medians over repeats, after a warm-up):

* ``stream_copy_numba_gbs``: a STREAM-like copy, ``b[i] = a[i]`` over two float64 arrays of
  ``COPY_MB`` MB each (far beyond the caches), a numba ``prange`` kernel on the numba threads (2 in
  ``make bench``); counted as STREAM counts its copy, 16 bytes an element (one read, one write).
  ``stream_copy_numpy_gbs``: ``np.copyto`` of the same arrays (one thread; memcpy, which may use
  non-temporal stores), ``stream_copy_numpy_2threads_gbs`` the two halves in two threads;
  ``stream_copy_gbs`` the best of the three, the bandwidth the bound below uses.
* ``step_bytes_per_ball_step``: the bytes one packing step moves per ball, from the step's own arrays at
  ``BALLS`` balls (the centres and list of a bench system after ``WARM`` steps): the arrays read once per
  ball (``step_streamed_bytes_per_ball``: centres, radii, fiber ids, original lengths and angles, their
  cotangents, the build centres, the list's run offsets, counts, first balls, words and distance bytes)
  and written (new centres, counted twice: write-allocate), plus the partners' centres and radii gathered
  run by run (``step_gathered_bytes_per_ball``: the distinct 64-byte lines the runs of each block of 256
  balls span, which stay in the caches while the block runs; ``step_gathered_no_reuse_bytes_per_ball``
  the lines of every run counted anew, an upper bound).
* ``step_ns_per_ball_step``: the full packing step at ``BALLS`` balls (``Packer.step(1)``, ``TIMED`` steps);
  ``step_bandwidth_bound_ns_per_ball_step`` the time those bytes take at the copy bandwidth, and
  ``step_fraction_of_bandwidth_bound`` their ratio: the share of the machine's bandwidth the step uses
  (1 would be a step limited by memory alone).
"""

from __future__ import annotations

import statistics
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit, prange

from engine.tuning import RBLOCK  # balls per block of the step

COPY_MB = 256
BALLS = 2_000_000
QUICK_BALLS = 500_000
WARM = 10
TIMED = 10
LINE = 64


@njit(nogil=True, cache=True, parallel=True)
def _copy_par(a, b):
    for i in prange(a.shape[0]):
        b[i] = a[i]


def stream_copy(mb: int = COPY_MB, repeats: int = 7) -> dict[str, float]:
    """The copy bandwidth in GB/s (16 bytes an element) of the numba kernel and of numpy."""
    n = mb * 1024 * 1024 // 8
    a = np.random.default_rng(1).random(n)
    b = np.zeros_like(a)
    _copy_par(a, b)
    half = n // 2

    def two(k: int) -> None:
        sl = slice(0, half) if k == 0 else slice(half, n)
        np.copyto(b[sl], a[sl])

    t_numba, t_numpy, t_numpy2 = [], [], []
    with ThreadPoolExecutor(2) as ex:
        for _ in range(repeats):
            t0 = time.perf_counter()
            _copy_par(a, b)
            t_numba.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            np.copyto(b, a)
            t_numpy.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            list(ex.map(two, (0, 1)))
            t_numpy2.append(time.perf_counter() - t0)
    moved = 16.0 * n
    out = {"stream_copy_numba_gbs": moved / statistics.median(t_numba) / 1e9,
           "stream_copy_numpy_gbs": moved / statistics.median(t_numpy) / 1e9,
           "stream_copy_numpy_2threads_gbs": moved / statistics.median(t_numpy2) / 1e9}
    out["stream_copy_gbs"] = max(out.values())
    return out


def step_bytes(pk) -> dict[str, float]:
    """The bytes per ball of one step of the packer ``pk`` (see the module notes), from its current list."""
    s = pk.system
    nl = pk.neighbours
    vl = nl.runs
    n = s.n_balls
    runs = int(np.asarray(vl.rcnt, dtype=np.int64).sum())
    streamed = (s.x.itemsize * 3 + s.r.itemsize + s.fiber_id.itemsize + s.d_orig.itemsize + s.a_orig.itemsize
                + 8 + nl.x_build.itemsize * 3 + vl.rpos.itemsize + vl.rcnt.itemsize) * n
    streamed += (vl.run_q.itemsize + vl.run_m.itemsize + 1) * runs
    streamed += 2 * 24 * n  # the new centres (written, and read for ownership)
    q0 = np.asarray(vl.run_q[:runs], dtype=np.int64)
    ln = np.asarray(vl.run_m[:runs], dtype=np.int64) & 0xFF
    owner = np.repeat(np.arange(n, dtype=np.int64) // RBLOCK, np.asarray(vl.rcnt, dtype=np.int64))
    lines = {}
    for name, size, base in (("x", 24, 0), ("r", 8, 1 << 40)):
        first = (q0 * size) // LINE
        count = ((q0 + ln) * size - 1) // LINE - first + 1
        lines[name] = (first, count, base)
    no_reuse = float(sum(c.sum() for _, c, _ in lines.values())) * LINE
    # distinct lines per block of RBLOCK balls (a block's partners stay in the caches while it runs)
    keys = []
    for first, count, base in lines.values():
        rep = np.repeat(np.arange(runs, dtype=np.int64), count)
        off = np.arange(rep.shape[0], dtype=np.int64) - np.repeat(np.cumsum(count) - count, count)
        keys.append(owner[rep] * (1 << 42) + base + first[rep] + off)
    distinct = float(np.unique(np.concatenate(keys)).shape[0]) * LINE
    return {"step_streamed_bytes_per_ball": streamed / n, "step_gathered_bytes_per_ball": distinct / n,
            "step_gathered_no_reuse_bytes_per_ball": no_reuse / n,
            "step_bytes_per_ball_step": (streamed + distinct) / n, "step_runs_per_ball": runs / n}


def run(quick: bool = False) -> dict[str, float]:
    """The copy bandwidth, the step's bytes per ball-step and the fraction of the bandwidth bound it reaches."""
    import numba

    from benchmarks.bench_engine import _warm_up, bench_config, time_steps
    from engine.packer import Packer
    from engine.randomwalk import random_walk

    out: dict[str, float] = {"threads": float(numba.get_num_threads())}
    out.update(stream_copy(64 if quick else COPY_MB))
    _warm_up()
    n = QUICK_BALLS if quick else BALLS
    cfg = bench_config(n)
    pk = Packer(random_walk(cfg), cfg)
    pk.step(WARM)
    wall, _ = time_steps(pk, TIMED, repeats=3)
    out.update(step_bytes(pk))
    ns = statistics.median(wall) / pk.system.n_balls * 1e9
    bw = out["stream_copy_gbs"]
    out["step_balls"] = float(pk.system.n_balls)
    out["step_ns_per_ball_step"] = ns
    out["step_bandwidth_bound_ns_per_ball_step"] = out["step_bytes_per_ball_step"] / bw
    out["step_gbs"] = out["step_bytes_per_ball_step"] / ns
    out["step_fraction_of_bandwidth_bound"] = out["step_bandwidth_bound_ns_per_ball_step"] / ns
    return out
