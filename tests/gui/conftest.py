"""Fixtures of ``tests/gui``: the main window (``win``) and a headless packing worker (``worker``).

At import, before any GUI module is collected: where there is a display, the 3D widget needs a real platform
(an ``offscreen`` left in the environment would break it), and ``fiberstudio.gui`` binds qtpy and pyqtgraph to
PySide6 and sets ``OMP_WAIT_POLICY``. Whether a window test skips or fails is ``tests/conftest.gui_platform``'s
decision alone (requested by `tests.gui.marks.GUI_MARKS`).
"""

from __future__ import annotations

import gc
import os

import pytest

from tests.gui.marks import HAVE_DISPLAY
from tests.gui.window_helpers import WAIT, close_window, make_window

if HAVE_DISPLAY:
    if os.environ.get("QT_QPA_PLATFORM", "").startswith("offscreen") and os.environ.get("DISPLAY"):
        os.environ["QT_QPA_PLATFORM"] = "xcb"
    try:
        import fiberstudio.gui  # noqa: F401  (binds qtpy/pyqtgraph to PySide6, sets OMP_WAIT_POLICY)
    except ImportError:  # the GUI stack is missing: gui_platform names it in each test's one line
        pass


@pytest.fixture
def win(qtbot, monkeypatch):
    """The main window (`make_window`'s defaults) once its worker is ready; shut down after, its thread ended."""
    w = make_window(qtbot, monkeypatch)
    qtbot.waitUntil(lambda: w.worker.ready, timeout=WAIT)
    yield w
    close_window(w)
    assert not w.worker.alive


def collect_qt_garbage() -> None:
    """Delete what earlier tests left of their windows, here on the main thread while no other thread runs:
    the Qt objects deleteLater scheduled, then Python's cyclic garbage (with the Qt objects it owns).

    Left to a collection that runs in whichever thread allocates, a packing worker's thread freed an earlier
    window's Qt objects: ``~QObject`` there held an object lock and waited for the GIL, while the main thread held
    the GIL and waited for that lock in a deletion shiboken had passed to it. The suite hung.
    """
    try:
        from PySide6 import QtCore, QtWidgets
    except ImportError:  # no GUI stack: nothing of Qt's to free
        QtWidgets = None
    if QtWidgets is not None and QtWidgets.QApplication.instance() is not None:
        QtCore.QCoreApplication.sendPostedEvents(None, QtCore.QEvent.Type.DeferredDelete)
    gc.collect()


@pytest.fixture(autouse=True)
def _collect_after_each_test():
    """Every GUI test's leftovers are freed on the main thread as it ends (:func:`collect_qt_garbage`)."""
    yield
    if HAVE_DISPLAY:
        collect_qt_garbage()


@pytest.fixture
def worker():
    """A started `fiberstudio.gui.worker.PackWorker` without a window (one thread, short chunks, no warm-up),
    started once the earlier tests' Qt garbage is freed on the main thread (:func:`collect_qt_garbage`)."""
    from fiberstudio.gui.worker import PackWorker

    if HAVE_DISPLAY:
        collect_qt_garbage()
    w = PackWorker(chunk_seconds=0.02, threads=1)
    w.nice = 0
    w.start(warmup=False)
    yield w
    assert w.shutdown(timeout=30.0)
