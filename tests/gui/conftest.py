"""Fixtures of ``tests/gui``: the main window (``win``) and a headless packing worker (``worker``).

At import, before any GUI module is collected: where there is a display, the 3D widget needs a real platform
(an ``offscreen`` left in the environment would break it), and ``fiberstudio.gui`` binds qtpy and pyqtgraph to
PySide6 and sets ``OMP_WAIT_POLICY``. Whether a window test skips or fails is ``tests/conftest.gui_platform``'s
decision alone (requested by `tests.gui.marks.GUI_MARKS`).
"""

from __future__ import annotations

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


@pytest.fixture
def worker():
    """A started `fiberstudio.gui.worker.PackWorker` without a window (one thread, short chunks, no warm-up)."""
    from fiberstudio.gui.worker import PackWorker

    w = PackWorker(chunk_seconds=0.02, threads=1)
    w.nice = 0
    w.start(warmup=False)
    yield w
    assert w.shutdown(timeout=30.0)
