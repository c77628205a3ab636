"""Every threshold of the engine and its thread policy, in one place, each with the measurement behind it.

Nothing here is physics. The switches and thresholds choose how a result is computed (serial or parallel
kernels, when the neighbour list is rebuilt or patched, which runs of it the step may skip, cache hints), never
what it is: the bits of a packing are the same for any value of them (``tests/engine/test_step_invariants.py``,
``tests/engine/test_neighbours.py``). Two block sizes are the exception and are marked **bits**: they fix the order
of the sums, so they are part of the results' definition.

Readers look a value up at call time (``tuning.X``, not ``from engine.tuning import X``) wherever a test or a
benchmark may change it, so that changing it here (or ``monkeypatch.setattr(tuning, "X", ...)``) takes effect
at the next call.

Compiled constants. The values in the section *compiled into the kernels* are read by numba kernels as
globals, which numba freezes into the compiled code and its on-disk cache. The cache keys on the kernel's own
source file, not on this one: after changing one of them, delete numba's cache (``find engine -name '*.nbi'
-delete``) or the kernels keep the old value. ``tests/engine/test_tuning.py`` compares the compiled values with these.

Thread policy. ``GOMP_SPINCOUNT`` is set (unless the user set it) when this module is imported, which every
kernel module does before numba starts its OpenMP runtime; :func:`interactive_thread_policy` adds the
passive wait an interactive front end wants, and :func:`set_threads` (or, for a block, :func:`threads`) is the
one way to choose the thread count.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

# ----------------------------------------------------------------------------------------------------------------
# thread policy

#: Parallel regions end in an OpenMP barrier. libgomp's default spin-wait (300000 spins) burns the time slice of a
#: waiting thread, which on a busy, shared machine costs more than it saves (measured: the parallel step 1.5x
#: slower than the serial one under load; 1.08x with 10000). A user's own setting wins; it must be set before the
#: OpenMP runtime starts, i.e. before the first parallel kernel runs.
GOMP_SPINCOUNT = "10000"
os.environ.setdefault("GOMP_SPINCOUNT", GOMP_SPINCOUNT)

#: For interactive front ends (the GUI): the kernels' OpenMP threads must not spin-wait between kernels, they
#: would take the cores the GUI thread and the renderer need (and on a small VM slow the packing itself several
#: times over). Read when the OpenMP runtime loads; results do not depend on it.
INTERACTIVE_OMP_WAIT_POLICY = "PASSIVE"


def interactive_thread_policy() -> None:
    """Set the OpenMP environment of an interactive front end (passive waits), unless the user set it.

    Call it before the first parallel kernel runs (the OpenMP runtime reads it once, when it loads).
    """
    os.environ.setdefault("GOMP_SPINCOUNT", GOMP_SPINCOUNT)
    os.environ.setdefault("OMP_WAIT_POLICY", INTERACTIVE_OMP_WAIT_POLICY)


def max_threads() -> int:
    """The most numba threads this process can use (``NUMBA_NUM_THREADS``, by default the cores)."""
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)


def set_threads(n: int | None, *, clamp: bool = False) -> int | None:
    """Set numba's thread count for the calling thread (numba's count is per thread) and return it.

    Parameters
    ----------
    n : int or None
        Threads wanted. None (and with ``clamp`` also 0) leaves the count as it is and returns None.
    clamp : bool
        Clamp ``n`` into ``[1, max_threads()]`` instead of refusing it.

    Raises
    ------
    engine.errors.ConfigError
        Key ``threads``: ``n`` below 1 or above :func:`max_threads` (without ``clamp``).
    """
    if n is None or (clamp and not n):
        return None
    import numba

    top = max_threads()
    n = int(n)
    if clamp:
        n = max(1, min(top, n))
    elif n < 1:
        from engine.errors import ConfigError

        raise ConfigError("threads", n, "must be >= 1")
    elif n > top:
        from engine.errors import ConfigError

        raise ConfigError("threads", n, f"must be in [1, {top}] on this machine; set NUMBA_NUM_THREADS to raise it")
    numba.set_num_threads(n)
    return n


@contextmanager
def threads(n: int | None, *, clamp: bool = False) -> Iterator[int | None]:
    """numba's thread count of the calling thread set to ``n`` for the block (:func:`set_threads`), then put back.

    The count the block found is restored on the way out even with ``n`` None (which leaves the count as it is),
    so that code inside may change it freely. Yields what :func:`set_threads` returned.

    Raises
    ------
    engine.errors.ConfigError
        Key ``threads``: ``n`` refused by :func:`set_threads` (the count is then unchanged).
    """
    import numba

    before = numba.get_num_threads()
    try:
        yield set_threads(n, clamp=clamp)
    finally:
        numba.set_num_threads(before)


# ----------------------------------------------------------------------------------------------------------------
# serial or parallel kernels (the same bits either way)

#: The packing's per-ball kernels (the fused step, the neighbour-list build, the overlap search, the collective
#: moves) run serially below this many balls: for tiny systems the thread wake-ups of a parallel region cost more
#: than they save. With blocks of ``RBLOCK`` balls the parallel step already pays at table1-beta1's 2100 balls on
#: an idle 2-core machine (0.34-0.43 s against 0.52-0.59 s serial to converge).
PARALLEL_MIN_BALLS = 1500
#: The random walk runs on one thread below this many balls: a walk of a few thousand balls takes well under a
#: millisecond, less than waking the threads.
WALK_PARALLEL_MIN_BALLS = 20_000
#: Wrapping the centres for a voxel image runs serially below this many balls (a plain pass over memory).
VOXEL_PARALLEL_MIN_BALLS = 20_000
#: Counting the covered voxels runs serially below this many voxels (nx ny nz; Table I's 10^6 voxels: 1.1-1.3 ms
#: in parallel against 1.5 serial).
VOXEL_PARALLEL_MIN_VOXELS = 2**19
#: The list build's counting sort runs in blocks of balls in parallel from this many balls on, in at most
#: ``LIST_SORT_MAX_BLOCKS`` blocks (the sort is unique, so the same order either way).
LIST_SORT_PARALLEL_MIN_BALLS = 4096
LIST_SORT_MAX_BLOCKS = 8
#: Balls per chunk of lines of cells that the list build gives one thread at a time.
LIST_BLOCK = 1024

# ----------------------------------------------------------------------------------------------------------------
# the neighbour list's policy (engine.neighbours.NeighbourList takes its defaults from here)

#: Verlet skin as a fraction of the interaction distance 2 s r_max: the list holds the pairs within the
#: interaction distance plus the skin, and holds (unpatched) until a ball has moved half the skin. Skins of 0.2-0.5
#: measured flat (158-163 ns a ball-step at 50k): after the first steps the neighbours sit just outside contact.
SKIN_FRACTION = 0.3
#: Keep the list past half the skin with a patch: the pairs of the few balls beyond it (usually well under 1 %),
#: searched on the build's grid. List builds a step fell from 0.23-0.27 to 0.13-0.15; the step 0.80-0.92x at 50k.
PATCH_FAST_BALLS = True
#: With more fast balls than this fraction of the balls plus ``PATCH_EXTRA_BALLS`` the list is rebuilt instead:
#: their search, step after step, then costs more than a build.
PATCH_MAX_FRACTION = 0.005
PATCH_EXTRA_BALLS = 16
#: Skip the runs of the list that lay farther than the reach plus both balls' moves since the build (the first
#: step on a list notes each run's distance, 1 byte a run): skipping 14.5 % of the listed pairs bought 2-3 %.
RUN_SKIP = True

# ----------------------------------------------------------------------------------------------------------------
# cache hints

#: From this many balls on the fused step asks for its partners' centres ahead (``engine.prefetch``): below, the
#: centres stay in the caches and the hints only cost (kernel alone: 0.70-0.73x at 500k, 0.61x at 2M, 0.93x at
#: 150k, 0.98-1.01x at 20k-50k, 1.06x at 5k).
PREFETCH_MIN_BALLS = 100_000
#: How many balls ahead: the runs of the ball twice this far on, the centres of the partners of the ball this far.
PREFETCH_AHEAD = 8

# ----------------------------------------------------------------------------------------------------------------
# compiled into the kernels (see the module's notes: after a change, delete numba's cache)

#: **bits**: balls per block of the fused step. Each block's sums run in ball order and the blocks' sums are then
#: added in block order, so the logged strengths depend on it (the centres do not).
RBLOCK = 256
#: **bits**: values per block of the deterministic sums (``forces.det_sum``).
SUM_BLOCK = 4096
#: Fast balls (moved more than half the skin since the build) the fused step records per block; with more in one
#: block the list is rebuilt rather than patched.
FASTCAP = 16
#: Pairs the fused step's scan keeps at a time (whole runs, each at most 255 pairs), and runs per scan
#: (``1 << RUN_BITS``).
PAIR_BUF = 512
RUN_BITS = 9
#: The list build joins runs of one ball across gaps of at most this many balls (4 or 8: 3.54 runs a ball instead
#: of 3.56, the same kernel time, a dearer build).
RUN_GAP = 2
#: The list build ranks the pieces of a column by a branch-free count up to this many pieces, and sorts beyond.
RANK_SORT_MAX = 64
