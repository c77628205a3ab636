"""The marks every test of the desktop window carries (one definition for all of ``tests/gui``)."""

from __future__ import annotations

import os
import sys

import pytest


def have_display() -> bool:
    """Whether a display is set (``DISPLAY`` or ``WAYLAND_DISPLAY``): the one rule of tests/conftest.py's
    ``gui_platform`` and of `HAVE_DISPLAY`."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


#: a display the window can open on (``make test`` runs the GUI tests under Xvfb); only for the import guards at
#: the top of the GUI modules: whether a test skips or fails is decided by conftest.gui_platform alone
HAVE_DISPLAY = have_display() or sys.platform in ("win32", "darwin")
#: gui; the Qt platform probed in a child process first (conftest.gui_platform: one failing line per test, no
#: abort; without a display skipped with the reason, or failed under FIBERSTUDIO_REQUIRE_GUI, which make test
#: sets when xvfb-run is missing)
GUI_MARKS = [pytest.mark.gui, pytest.mark.usefixtures("gui_platform")]


def gui_test(fn):
    """Mark one test function with `GUI_MARKS` (for modules that also hold tests without a window)."""
    for mark in GUI_MARKS:
        fn = mark(fn)
    return fn
