"""Shared fixtures: JIT warm-up once per session, small systems."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")


@pytest.fixture(scope="session", autouse=True)
def warm_kernels():
    """Compile (or load from cache) the engine kernels once, before any timing-sensitive test."""
    from fiberstudio.warmup import warm_up

    warm_up()
    yield


@pytest.fixture(scope="session", autouse=True)
def offscreen_rendering():
    """VTK's off-screen rendering, probed once in a child process (`fiberstudio.sysprobe.probe_vtk`, on the
    display when there is one, as the renders here will run). Where it cannot work (its GL libraries missing:
    VTK then crashes the process), every render raises instead, with one line naming what is missing, so
    that the tests which render fail and the run goes on."""
    from fiberstudio.sysprobe import probe_vtk

    res = probe_vtk(use_display=bool(os.environ.get("DISPLAY")))
    if res.ok:
        yield
        return
    from pyvista.plotting.plotter import BasePlotter

    def refuse(self, *a, **kw):
        raise RuntimeError(f"VTK off-screen rendering cannot work here: {res.line()}")

    render = BasePlotter.render
    BasePlotter.render = refuse
    try:
        yield
    finally:
        BasePlotter.render = render


@pytest.fixture
def one_thread():
    """Pack with one numba thread (far faster on a shared, loaded machine; results do not depend on it)."""
    from tests.systems import one_numba_thread

    with one_numba_thread():
        yield


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def gui_platform():
    """Probe, before any QApplication exists, that the desktop app can start here (`fiberstudio.sysprobe`:
    Qt's xcb platform and VTK on the display, each in a child process). If it cannot, every test that uses
    this fixture fails with one line naming what is missing, instead of Qt aborting the whole run.

    ``FIBERSTUDIO_REQUIRE_GUI`` (set by ``make test`` when it has no ``xvfb-run``) turns "no display" from a
    skip into that failure. This is the one place that decides skip or fail (`tests.gui.marks.GUI_MARKS` only
    requests this fixture): "no display" means neither ``DISPLAY`` nor ``WAYLAND_DISPLAY`` is set
    (`tests.gui.marks.have_display`); a Wayland session without ``DISPLAY`` fails here with the probe's line, as
    the app needs Qt's xcb platform.
    """
    import sys

    if sys.platform in ("win32", "darwin"):
        return
    from fiberstudio.sysprobe import gui_problem, static_problem
    from tests.gui.marks import have_display

    if not have_display():
        need = os.environ.get("FIBERSTUDIO_REQUIRE_GUI")
        if need:
            libs = static_problem()
            pytest.fail(f"the GUI cannot start here: no display (DISPLAY is not set): {need}"
                        + (f"; {libs}" if libs else ""), pytrace=False)
        pytest.skip("no display (DISPLAY is not set): run the GUI tests under xvfb-run, as `make test` does")
    why = gui_problem()
    if why:
        pytest.fail(f"the GUI cannot start here: {why}", pytrace=False)
