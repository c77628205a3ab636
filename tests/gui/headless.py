"""The GUI's model and worker without Qt widgets: plain events and snapshots, and waiting for the worker's events
(shared by test_gui_model.py and test_model_orientation.py; the ``worker`` fixture is in tests/gui/conftest.py)."""

from __future__ import annotations

import math
import queue
import time

import numpy as np

from fiberstudio.gui.events import Finished, Generated, WorkerEvent
from fiberstudio.gui.worker import PackWorker, Snapshot


def snapshot(**over) -> Snapshot:
    """A snapshot with plain numbers (no packer)."""
    values = dict(seq=1, gen=1, packer=None, step=0, x=np.zeros((0, 3)), r=np.zeros(0), overlap=np.zeros(0),
                  force=np.zeros(0), overlap_valid=False, status="running", running=False, total=math.nan,
                  repulsion=math.nan, recover=math.nan, max_overlap=0.0, stop_limit=12.5, volume_fraction=math.nan,
                  steps_per_second=0.0, n_hist=0, n_rec=0, end_step_done=False, n_fibers=100, n_balls=2100,
                  round_name="paper", rounds=(), schedule="auto")
    values.update(over)
    return Snapshot(**values)


class Cfg:
    """A stand-in for `engine.config.Config`: ``get(key)`` of every live key (``default`` for the others)."""

    def __init__(self, default=0, **values) -> None:
        self.default = default
        self.values = values

    def get(self, key: str):
        return self.values.get(key, self.default)


def new_system(cls=Generated, **over):
    kw = dict(n_fibers=100, n_balls=2100, config=Cfg(), gen=1, step=0, end_step_done=False)
    kw.update(over)
    return cls(**kw)


def finished(status: str, **over) -> Finished:
    kw = dict(status=status, step=40, max_overlap_limit=0.123456, total=1.0, stop_limit=2.0, end_step_done=False)
    kw.update(over)
    return Finished(**kw)


def wait_events(w: PackWorker, until, timeout: float = 120.0) -> list[WorkerEvent]:
    """The worker's events up to and including the first for which ``until(event)`` is true; fails after
    ``timeout`` seconds naming the events seen."""
    out: list[WorkerEvent] = []
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        try:
            ev = w.events.get(timeout=0.1)
        except queue.Empty:
            continue
        out.append(ev)
        if until(ev):
            return out
    raise AssertionError(f"no such event within {timeout} s: {[type(e).__name__ for e in out]}")
