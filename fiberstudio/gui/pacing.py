"""The frame loop's clock and what holds only while a run goes on (no Qt at import).

:class:`FrameClock` is the window timer's bookkeeping: which snapshot is on screen, when the last frame began
and ended, when Pause was asked for, when the status bar and the curves were last redrawn; its methods are
the timer's decisions (a new frame now? the status bar? the curves?), given the window's constants
(`fiberstudio.gui.window`: ``MIN_FRAME_SECONDS``, ``MIN_IDLE_SECONDS``, ``PAUSE_QUIET_SECONDS``,
``STATUS_SECONDS``, ``PLOT_SECONDS``, whose comments there give the measurements behind them).

:class:`RunSettings` holds the process settings that the window changes while a run goes on or the kernels
warm up: Python's thread switch interval, the text cursors' blinking, automatic garbage collection and the
objects frozen out of it (`gc.freeze`).
"""

from __future__ import annotations

import gc
import sys
from dataclasses import dataclass
from typing import Any

__all__ = ["FrameClock", "RunSettings"]


@dataclass
class FrameClock:
    """The window timer's state (times from `time.perf_counter`)."""

    snap_seq: int = -1  #: the ``seq`` of the snapshot on screen
    frame_start: float = 0.0
    frame_end: float = 0.0
    pause_asked: float | None = None  #: when Pause was asked for, until the run stops
    last_status: float = 0.0
    last_plot: float = 0.0
    plot_stale: bool = False  #: a snapshot came since the curves were drawn

    def frame_due(self, snap: Any, now: float, *, min_frame: float, min_idle: float, pause_quiet: float) -> bool:
        """Whether to draw ``snap`` now.

        A new snapshot is drawn at once while no run goes on. While one does, a frame starts ``min_frame`` after
        the last one began and ``min_idle`` after it ended (the event loop serves input in between), and not at
        all for ``pause_quiet`` after Pause (the renderer leaves the cores to the step that has to finish).
        """
        if snap is None or snap.seq == self.snap_seq:
            return False
        if not snap.running:
            return True
        quiet = self.pause_asked is not None and now - self.pause_asked < pause_quiet
        return not quiet and now - self.frame_start >= min_frame and now - self.frame_end >= min_idle

    def status_due(self, snap: Any, shown_status: str, now: float, every: float) -> bool:
        """Whether the status bar follows ``snap`` (every changed label is a repaint: a few per second)."""
        return not snap.running or shown_status != "running" or now - self.last_status >= every

    def plots_due(self, running: bool, now: float, every: float) -> bool:
        """Whether the curves may be redrawn in this tick (one with no frame in it)."""
        return not running or now - self.last_plot >= every


class RunSettings:
    """What holds only while a run goes on (steady text cursors, a short thread switch interval) and the
    collector's settings of the start (off while the kernels load, the start frozen)."""

    def __init__(self) -> None:
        self.gc_paused = False  # automatic collection off while the kernels load (the warm-up)
        self.gc_gui = False  # automatic collection off for good: the GUI thread collects (collect_due)
        self.gc_froze = False  # objects were frozen (gc.freeze), undone at release
        self.switch_interval: float | None = None  # Python's own while a run has it shortened
        self.flash_ms: int | None = None  # the cursor flash time while a run has it steady

    def run(self, on: bool, switch_interval: float) -> None:
        """Put in place (True) or undo (False) what holds only while a run goes on: steady text cursors and
        a short thread switch interval. A run's start also keeps what exists then out of Python's full
        collections, for good (:meth:`freeze_gc`)."""
        self.steady_cursor(on)
        self.share_gil(on, switch_interval)
        if on:
            self.freeze_gc()

    def steady_cursor(self, on: bool) -> None:
        """Stop (True) or restore (False) the blinking of text cursors.

        While a run goes on a blinking cursor in a focused field repaints it every 0.5 s. With an OpenGL-composed
        window (pyvistaqt 0.13 and later) every repaint recomposed the whole window through software OpenGL,
        stalling the next frame by 40-100 ms twice a second; with the native 3D view it is one repaint less a
        blink. The cursor stays visible, only steady.
        """
        from PySide6 import QtWidgets

        app = QtWidgets.QApplication.instance()
        if app is None:
            return
        if on and self.flash_ms is None:
            self.flash_ms = app.cursorFlashTime()
            app.setCursorFlashTime(0)
        elif not on and self.flash_ms is not None:
            app.setCursorFlashTime(self.flash_ms)
            self.flash_ms = None

    def freeze_gc(self) -> None:
        """Keep the objects that exist now out of Python's full collections (at the start, and at a run's).

        A full (generation 2) collection walks every object of the process, the Qt, VTK and numba
        wrappers included: 80-200 ms on whichever thread allocates, with the GIL held. `gc.freeze` moves
        what exists to the permanent generation, so a full collection only walks what was allocated since
        (the snapshots of a run, a few ms). Nothing is handed back at the run's end: `gc.unfreeze` cannot
        tell the objects of the start from the rest, and would bring back the full walks. What the
        app replaces (a packer, its snapshots, the scene) is freed by reference counting, frozen or not
        (``test_replaced_systems_are_freed``); only cyclic garbage made before a run waits for
        :meth:`release`.
        """
        gc.freeze()
        self.gc_froze = True

    def pause_gc(self) -> None:
        """Turn automatic collection off while the warm-up loads the kernels.

        Loading them makes so many objects that a full collection follows, on the worker thread with the
        GIL held: 0.2 s measured on a first start. :meth:`settle_gc` turns it back on.
        """
        if gc.isenabled():
            gc.disable()
            self.gc_paused = True

    def settle_gc(self) -> None:
        """Once the kernels are ready: freeze the objects of the start (modules, kernels, Qt and VTK
        wrappers, all as long-lived as the app), and from then on collect in the GUI thread only
        (:meth:`collect_in_gui_thread`)."""
        self.freeze_gc()
        self.collect_in_gui_thread()

    def collect_in_gui_thread(self) -> None:
        """Keep automatic collection off while the window lives; the window's timer calls :meth:`collect_due`.

        An automatic collection runs in whichever thread allocates: on the packing worker's thread it may free
        Qt objects (a dropped dialog's, a replaced curve's), and ``~QObject`` there takes an object lock and
        waits for the GIL while the GUI thread, holding the GIL, may wait for that lock: a hang, seen in the GUI
        tests. Collected from the GUI thread, Qt objects are freed where they live (pyqtgraph's
        ``GarbageCollector`` does the same for its apps).
        """
        if gc.isenabled():
            gc.disable()
        self.gc_paused = False  # superseded: release() turns automatic collection back on
        self.gc_gui = True

    def collect_due(self) -> int:
        """Collect the generation whose count is over its threshold, as the automatic collector would (a
        younger one's too), here in the calling (GUI) thread; the generation collected, or -1 for none."""
        if not self.gc_gui:
            return -1
        counts, limits = gc.get_count(), gc.get_threshold()
        due = -1
        for g in range(3):
            if counts[g] > limits[g]:
                due = g
            else:
                break
        if due >= 0:
            gc.collect(due)
        return due

    def resume_gc(self) -> None:
        """Turn automatic collection back on if :meth:`pause_gc` turned it off."""
        if self.gc_paused:
            gc.enable()
            self.gc_paused = False

    def share_gil(self, on: bool, switch_interval: float) -> None:
        """Shorten Python's thread switch interval to ``switch_interval`` (True) or restore it (False)."""
        if on and self.switch_interval is None:
            self.switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(switch_interval)
        elif not on and self.switch_interval is not None:
            sys.setswitchinterval(self.switch_interval)
            self.switch_interval = None

    def release(self) -> None:
        """Undo everything (the window closes): the app's objects go back to the collector as it ends."""
        self.steady_cursor(False)
        self.share_gil(False, 0.0)
        if self.gc_gui:  # what the window leaves is freed here, on the GUI thread, before collection is automatic
            gc.collect()
            gc.enable()
            self.gc_gui = False
        self.resume_gc()
        if self.gc_froze:
            gc.unfreeze()
            self.gc_froze = False
