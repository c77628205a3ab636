"""A long session, small: the desktop app and a sweep worker do not grow (``benchmarks/bench_session.py``).

Each session runs in a fresh child process (``python -m benchmarks.bench_session gui|worker --json``), as a
user's window or a Dask worker would, so that the memory figures are its own and not the test process's:

* the GUI: 15 Generate + Run (40 steps, then Pause) + Reset cycles on ``table1-beta1`` (2,100 balls) in the
  desktop app on this display (Xvfb under ``make test``), one numba thread (the machine is shared: memory is
  measured here, not speed);
* the worker: 40 realizations through ``fiberstudio.jobs.sweep.run_one``, each with its ``snapshot.png`` (VTK).

The same assertions as the full runs of ``make bench`` (200 cycles, 500 packings), with counts the small runs
support. Resident memory after the warm-up (5 cycles, 10 packings) grows by at most 5 %: the small runs
measure 0.1 % (GUI) and about 1 % (worker, whose allocator still settles after 10 packings). No Qt widget,
PySide6 wrapper, VTK object or packer is left behind: their counts after the warm-up and at the end (each
time after a Reset, or between packings) are equal. Python objects as a whole may differ by a few (caches,
interned strings): fewer than 20 per cycle or packing, where a leaked packer, scene or snapshot would be
thousands.
"""

from __future__ import annotations

from benchmarks.bench_session import QUICK_GUI, QUICK_WORKER, run_child
from tests.gui.marks import gui_test

CYCLES, WARM_CYCLES = QUICK_GUI  # run(quick=True)'s sizes: 15 cycles after 5, 40 packings after 10
PACKINGS, WARM_PACKINGS = QUICK_WORKER


def _session(args: list[str], gui: bool = False) -> dict:
    """bench_session's own child runner (one numba thread; xcb for the GUI): a failed child raises with the tail
    of its stderr."""
    return run_child(args, timeout=1200, gui=gui)


def _no_leftovers(res: dict, n: int) -> None:
    grow = res["objects_growth"]
    assert res["rss_growth_pct"] <= 5.0, res["rss_mb"]
    for kind in ("vtk_objects", "qt_wrappers", "qt_widgets", "packers"):
        assert grow.get(kind, 0) == 0, (kind, res["objects_after_warmup"], res["objects_end"])
    assert abs(grow["gc_objects"]) < 20 * n, grow


@gui_test
def test_gui_session_does_not_grow():
    res = _session(["gui", "--cycles", str(CYCLES), "--warmup", str(WARM_CYCLES), "--steps", "40"], gui=True)
    assert res["cycles"] == 15 and res["n"] == 10
    assert 1500 <= res["n_balls"] <= 2500
    assert res["steps_per_run_min"] >= 40
    assert res["objects_end"]["qt_widgets"] > 100 and res["objects_end"]["vtk_objects"] > 0  # counted, not empty
    _no_leftovers(res, res["n"])


def test_worker_session_does_not_grow():
    res = _session(["worker", "--packings", str(PACKINGS), "--warmup", str(WARM_PACKINGS)])
    assert res["packings"] == 40 and res["n"] == 30
    assert set(res["statuses"]) <= {"converged", "not_converged"}, res["statuses"]  # and no "no_snapshot"
    assert sum(res["statuses"].values()) == 40
    _no_leftovers(res, res["n"])
