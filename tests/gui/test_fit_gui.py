"""File > Fit to centre lines…: the fit runs on the worker thread and its config lands in the parameter panel."""

from __future__ import annotations

from tests.gui.marks import GUI_MARKS
from tests.gui.window_helpers import WAIT

pytestmark = GUI_MARKS  # the window fixture `win`: tests/gui/conftest.py


def test_fit_menu_loads_the_fitted_config(win, qtbot, tmp_path, monkeypatch):
    from PySide6 import QtWidgets

    from engine.config import Config
    from engine.randomwalk import random_walk
    from fiberstudio.jobs.export import export_vtp

    cfg = Config({"seed": 2, "window": {"size": [80.0] * 3}, "fibers": {"count": 60, "length": 20.0, "radius": 2.0},
                  "orientation": {"beta": 0.3, "axis": "x"}, "bending": {"kappa1": 8.0, "kappa2": 80.0},
                  "packing": {"max_steps": 0}})
    export_vtp(random_walk(cfg), tmp_path / "c.vtp")  # the VTP holds the window
    act = win.action_bar.act["fit"]
    assert act.text().startswith("&Fit to centre lines")
    monkeypatch.setattr(QtWidgets.QFileDialog, "getOpenFileName",
                        staticmethod(lambda *a, **k: (str(tmp_path / "c.vtp"), "")))
    before = win.panel.config()
    act.trigger()  # the dialog (patched), then the fit on the worker
    qtbot.waitUntil(lambda: win.panel.config() is not None and win.panel.config() != before, timeout=WAIT)
    got = win.panel.config()
    assert got.fibers.length == 20.0 and got.fibers.radius == 2.0
    assert got.window.size == [80.0, 80.0, 80.0]
    assert got.orientation.beta < 1.0 and abs(got.axis[0]) > 0.95
    assert "fit of c.vtp" in win.windowTitle() and win.windowTitle().endswith("*")  # unsaved, fitted


def test_fit_of_a_bad_file_shows_an_error(win, qtbot, tmp_path):
    (tmp_path / "bad.csv").write_text("fiber_id,x,y,z,colour\n0,0,0,0,1\n", encoding="utf-8")
    before = win.panel.config()
    win.files.fit_centrelines(str(tmp_path / "bad.csv"))
    qtbot.waitUntil(lambda: win.model.last_error is not None, timeout=WAIT)
    assert "unknown column 'colour'" in win.model.last_error
    assert win.panel.config() == before
