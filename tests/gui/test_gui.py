"""The desktop app, driven through its widgets (pytest-qt, xcb platform under Xvfb: ``make test``).

They skip only when there is no display at all (no DISPLAY / WAYLAND_DISPLAY). Timing is checked
loosely (a 2-core machine with software OpenGL is slow and noisy): a GUI-thread heartbeat must keep
ticking with no gap over 1 s, and a pause must stop the step counter within 1.5 s.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from tests.gui.marks import GUI_MARKS
from tests.gui.window_helpers import (
    SIZE,
    WAIT,
    button,
    child,
    click,
    field,
    generate,
    idle,
    label,
    make_window,
    steps,
    type_into,
)
from tests.systems import poison, stretch_chain

pytestmark = GUI_MARKS  # the window fixture `win` and the xcb switch: tests/gui/conftest.py

ROOT = Path(__file__).resolve().parents[2]
SCREENSHOT = ROOT / "screenshots" / "gui.png"
# Mean absolute difference (0-255, over RGB) between the screenshot and the committed one, after both are
# averaged down 8x8 (160 x 100 pixels). Measured here: the same state in a fresh window 0.00 (the state is
# deterministic: fixed preset and seed, not stepped, fixed size, no timings shown); the nearest wrong states
# are 4.0 (after 20 steps), 6.1 (preset table1-beta10), 6.6 (seed 2) and 10.9 (nothing generated). Another
# machine's font rasterizer or GL driver moves text and edges by a pixel, which the 8x8 averaging keeps
# to about 1-2. 3.0 sits between the two.
SCREENSHOT_THRESHOLD = 3.0


class Heartbeat:
    """A 20 ms QTimer on the GUI thread; records the largest gap between two ticks."""

    def __init__(self) -> None:
        from PySide6 import QtCore

        self.last = time.perf_counter()
        self.max_gap = 0.0
        self.timer = QtCore.QTimer()
        self.timer.timeout.connect(self._beat)
        self.timer.start(20)

    def _beat(self) -> None:
        now = time.perf_counter()
        self.max_gap = max(self.max_gap, now - self.last)
        self.last = now

    def stop(self) -> float:
        self.timer.stop()
        return self.max_gap


# ---------------------------------------------------------------------------------------------------- tests
def test_generate_step_run_pause(win, qtbot):
    beat = Heartbeat()
    type_into(qtbot, win, "fibers.count", "60")
    type_into(qtbot, win, "packing.rho", "0.3")
    type_into(qtbot, win, "seed", "7")
    assert win.panel.valid
    generate(qtbot, win)
    pk = win.worker.packer
    assert pk.system.n_fibers == 60 and pk.params["rho"] == 0.3 and pk.config.seed == 7
    x0 = win.view.points()
    assert x0.shape == (pk.system.n_balls, 3)

    # shape keys are pending until Generate; packing keys act at the next step
    type_into(qtbot, win, "seed", "8")
    assert "seed" in win.panel.pending_keys() and child(win, "pendingLabel").isVisible()
    assert label(win, "label_seed").startswith("●")
    type_into(qtbot, win, "seed", "7")
    assert win.panel.pending_keys() == []

    for i in range(1, 21):
        click(qtbot, button(win, "button_step"))
        qtbot.waitUntil(lambda i=i: label(win, "status_step") == f"step {i}", timeout=WAIT)
    assert steps(win) == 20

    type_into(qtbot, win, "packing.rho", "0.25")
    click(qtbot, button(win, "button_run"))
    qtbot.waitUntil(lambda: steps(win) >= 60 and win._running, timeout=WAIT)
    # the status bar follows the worker's snapshots (a few ms behind the engine's own step counter)
    qtbot.waitUntil(lambda: label(win, "status_state") == "running", timeout=5000)
    t0 = time.perf_counter()
    click(qtbot, button(win, "button_pause"))
    qtbot.waitUntil(lambda: not win.worker.running, timeout=3000)
    assert time.perf_counter() - t0 < 1.5, "pause took too long"
    idle(qtbot, win)
    s = steps(win)
    qtbot.wait(400)
    assert steps(win) == s, "the step counter moved after pause"
    assert pk.params["rho"] == 0.25

    # status bar == engine
    qtbot.waitUntil(lambda: label(win, "status_step") == f"step {s}", timeout=WAIT)
    last = pk.last
    assert label(win, "status_force") == f"force {last.total:.4g} (stop {pk.stop_limit():.3g})"
    assert label(win, "status_rate").endswith(" steps/s") and float(label(win, "status_rate").split()[0]) > 0
    # while paused the label shows the overlap of the last step; if the run converged before the pause (small
    # systems can), the worker finished it and measured the overlap afresh (overlap_too_large keeps it)
    status = win.worker.runner.status
    mo = last.max_overlap if status == "running" else pk.overlap_now()[0]
    assert label(win, "status_overlap") == f"overlap {mo:.4g}"
    vf = [r["volume_fraction"] for r in pk.history.records if np.isfinite(r["volume_fraction"])][-1]
    assert label(win, "status_vf") == f"vf {vf * 100:.2f} %"
    assert label(win, "status_state") == ("paused" if status == "running" else status)
    # the schedule and its round are named in the status bar (the paper's round of auto while it runs)
    assert label(win, "status_round").startswith("auto: paper"), label(win, "status_round")

    # both plots hold the data points of the run
    qtbot.waitUntil(lambda: win.plots.forces.n_points() == len(pk.history.step), timeout=WAIT)
    assert win.plots.forces.n_points() == s
    xs, ys = win.plots.forces.curves["repulsion"].getData()
    assert len(xs) == s and np.isfinite(ys).any()
    assert win.plots.estimators.n_points() == len(pk.history.records) >= 3
    xe, ye = win.plots.estimators.curves["length"].getData()
    assert len(xe) >= 3 and np.nanmax(np.abs(ye - 1.0)) < 0.5  # length / requested length ~ 1

    # the view's points moved, to exactly the engine's positions
    x1 = win.view.points()
    assert np.abs(x1 - x0).max() > 1e-6
    np.testing.assert_array_equal(x1, pk.system.x)

    assert beat.stop() < 1.0, f"the GUI thread was blocked for {beat.max_gap:.2f} s"


def test_invalid_input_marks_field_and_disables_generate(win, qtbot, tmp_path, capsys):
    from fiberstudio.cli import main as cli_main

    gen_button = button(win, "generateButton")
    assert gen_button.isEnabled()
    type_into(qtbot, win, "packing.rho", "2")
    err = child(win, "error_packing.rho")
    assert err.isVisible() and field(win, "packing.rho").property("invalid")
    assert not gen_button.isEnabled() and not win.act["generate"].isEnabled()
    # the very line the CLI prints for the same value
    assert cli_main(["pack", "--preset", "table1-beta1", "--set", "packing.rho=2", "-o", str(tmp_path / "o")]) == 2
    assert err.text() == capsys.readouterr().err.strip()

    type_into(qtbot, win, "packing.rho", "0.3")
    assert not err.isVisible() and gen_button.isEnabled()

    # a distribution table with a missing parameter is marked at its key
    type_into(qtbot, win, "fibers.length", '{dist = "normal", mean = 50}')
    assert "fibers.length.sd: is required for dist 'normal'" in label(win, "error_fibers.length")
    assert not gen_button.isEnabled()
    type_into(qtbot, win, "fibers.length", '{dist = "normal", mean = 50, sd = 5}')
    assert gen_button.isEnabled()
    # a cross check (count and volume fraction both empty) names its key too
    field(win, "fibers.count").clear()
    assert "give fibers.count or fibers.volume_fraction" in label(win, "error_fibers.count")
    assert not gen_button.isEnabled()
    type_into(qtbot, win, "fibers.volume_fraction", "0.3")
    assert gen_button.isEnabled() and win.panel.config().fibers.volume_fraction == 0.3
    # a voxel side so small that every estimator record would count 1e15 voxels (it hung the packing thread)
    type_into(qtbot, win, "estimators.voxel_size", "0.001")
    assert "1e+15 voxels" in label(win, "error_estimators.voxel_size")
    assert not gen_button.isEnabled()
    type_into(qtbot, win, "estimators.voxel_size", "0")
    assert gen_button.isEnabled()


def test_exports_from_the_menu_load_back(win, qtbot, tmp_path, monkeypatch):
    import pyvista as pv
    import tifffile
    from PySide6 import QtGui, QtWidgets

    from engine.packer import Packer
    from engine.state import load_state

    generate(qtbot, win)
    win.stepn_spin.setValue(5)
    click(qtbot, button(win, "button_stepn"))
    qtbot.waitUntil(lambda: label(win, "status_step") == "step 5", timeout=WAIT)
    idle(qtbot, win)
    pk = win.worker.packer
    target = {"path": ""}
    monkeypatch.setattr(QtWidgets.QFileDialog, "getSaveFileName",
                        staticmethod(lambda *a, **k: (target["path"], "")))
    names = {"state": "s.npz", "vtp": "f.vtp", "stl": "f.stl", "ply": "f.ply", "tiff": "f.tif", "vti": "f.vti",
             "png": "view.png", "report": "report.json", "history": "history.csv"}
    menu = win.findChild(QtWidgets.QMenu, "exportMenu")
    actions = {a.objectName(): a for a in menu.actions()}
    for kind, name in names.items():
        target["path"] = str(tmp_path / name)
        actions[f"export_{kind}"].trigger()
        qtbot.waitUntil(lambda p=tmp_path / name: p.exists(), timeout=WAIT)
    idle(qtbot, win)
    assert not win.dialogs, win.last_error

    system, meta, _arrays = load_state(tmp_path / "s.npz")
    np.testing.assert_array_equal(system.x, pk.system.x)
    assert Packer.load(str(tmp_path / "s.npz")).step_count == 5 and not win.state_dirty
    assert pv.read(tmp_path / "f.vtp").n_points == pk.system.n_balls
    assert pv.read(tmp_path / "f.stl").n_cells > 0 and pv.read(tmp_path / "f.ply").n_cells > 0
    img = tifffile.imread(tmp_path / "f.tif")
    assert img.ndim == 3 and img.max() == 1
    assert np.prod(pv.read(tmp_path / "f.vti").dimensions) == img.size
    q = QtGui.QImage(str(tmp_path / "view.png"))
    assert not q.isNull() and q.width() > 100
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["steps"] == 5 and rep["n_balls"] == pk.system.n_balls and "final" in rep
    rows = list(csv.DictReader((tmp_path / "history.csv").open()))
    assert [int(r["step"]) for r in rows] == list(range(0, 6))
    # a name typed without a suffix gets the kind's, so that readers (pyvista) know the file
    target["path"] = str(tmp_path / "nosuffix")
    actions["export_vtp"].trigger()
    qtbot.waitUntil(lambda: (tmp_path / "nosuffix.vtp").exists(), timeout=WAIT)
    assert pv.read(tmp_path / "nosuffix.vtp").n_points == pk.system.n_balls
    assert not (tmp_path / "nosuffix").exists()

    # the saved state opens again (as `fiberstudio gui STATE.npz` does) and packs on from step 5
    gen = win.view.gen
    win.open_path(tmp_path / "s.npz")
    qtbot.waitUntil(lambda: win.view.gen != gen and label(win, "status_step") == "step 5", timeout=WAIT)
    np.testing.assert_array_equal(win.view.points(), system.x)
    assert win.source == "s.npz" and not win.state_dirty

    # the plots save as PNG and CSV
    for name in ("forcePlot_savepng", "forcePlot_savecsv", "estimatorPlot_savepng", "estimatorPlot_savecsv"):
        target["path"] = str(tmp_path / (name + (".png" if name.endswith("png") else ".csv")))
        click(qtbot, button(win, name))
        assert Path(target["path"]).stat().st_size > 0
    rows = list(csv.reader((tmp_path / "forcePlot_savecsv.csv").open()))
    assert rows[0][:4] == ["step", "repulsion", "recover", "total"] and len(rows) == 6
    assert not QtGui.QImage(str(tmp_path / "estimatorPlot_savepng.png")).isNull()

    # a failed export shows a dialog and nothing is lost
    target["path"] = str(tmp_path / "missing" / "f.vtp")
    actions["export_vtp"].trigger()
    qtbot.waitUntil(lambda: bool(win.dialogs), timeout=WAIT)
    assert "does not exist" in win.last_error
    for d in list(win.dialogs):
        d.close()
    click(qtbot, button(win, "button_step"))
    qtbot.waitUntil(lambda: label(win, "status_step") == "step 6", timeout=WAIT)


def test_corrupt_state_and_unconverged_run_show_dialogs(win, qtbot, tmp_path, monkeypatch):
    from PySide6 import QtWidgets

    generate(qtbot, win)
    gen, x = win.view.gen, win.view.points()
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 this is not a state file")
    monkeypatch.setattr(QtWidgets.QFileDialog, "getOpenFileName", staticmethod(lambda *a, **k: (str(bad), "")))
    win.act["open"].trigger()
    qtbot.waitUntil(lambda: bool(win.dialogs), timeout=WAIT)
    assert str(bad) in win.last_error
    assert win.dialogs[-1].objectName() == "errorDialog"
    idle(qtbot, win)
    assert win.view.gen == gen and steps(win) == 0
    np.testing.assert_array_equal(win.view.points(), x)
    for d in list(win.dialogs):
        d.close()

    # a packing that does not converge within max_steps: a dialog, the state stays, packing can go on
    type_into(qtbot, win, "packing.max_steps", "3")
    qtbot.waitUntil(lambda: win.worker.packer.params["max_steps"] == 3, timeout=WAIT)
    click(qtbot, button(win, "button_run"))
    qtbot.waitUntil(lambda: bool(win.dialogs), timeout=WAIT)
    assert "did not converge" in win.last_error and steps(win) == 3
    qtbot.waitUntil(lambda: label(win, "status_state") == "not_converged", timeout=WAIT)
    for d in list(win.dialogs):
        d.close()
    type_into(qtbot, win, "packing.max_steps", "10000")
    click(qtbot, button(win, "button_step"))
    qtbot.waitUntil(lambda: label(win, "status_step") == "step 4", timeout=WAIT)


def test_a_fiber_too_long_for_the_list_is_said_at_generate(win, qtbot):
    """One fiber 140 window periods long: the neighbour list cannot hold its balls' image shifts. Generate says
    so in a dialog that names the keys to change (no exception type), and the window goes on."""
    for key, text in (("window.size", "[2.5, 2.5, 2.5]"), ("fibers.count", "1"), ("fibers.length", "350"),
                      ("fibers.radius", "0.5"), ("orientation.beta", "0.001"), ("bending.kappa1", "10000"),
                      ("bending.kappa2", "10000")):
        type_into(qtbot, win, key, text)
    click(qtbot, button(win, "generateButton"))
    qtbot.waitUntil(lambda: bool(win.dialogs), timeout=60_000)
    assert "fibers.length" in win.last_error and "window.size" in win.last_error
    assert "Error" not in win.last_error
    for d in list(win.dialogs):
        d.close()
    type_into(qtbot, win, "fibers.length", "30")
    generate(qtbot, win)


def test_a_diverging_packing_stops_with_its_reason_in_a_dialog(win, qtbot):
    """A chain stretched over 200 window periods while the run is paused (as a diverging packing leaves it):
    the next step stops with status numerical_error and a dialog that names the keys to lower; the state stays
    and can be reset."""
    generate(qtbot, win)
    w = win.worker

    w.submit("call", stretch_chain)  # fiber 5 over 200 window periods
    click(qtbot, button(win, "button_run"))
    qtbot.waitUntil(lambda: bool(win.dialogs), timeout=60_000)
    assert "diverged" in win.last_error and "packing.translation_gain" in win.last_error
    qtbot.waitUntil(lambda: label(win, "status_state") == "numerical_error", timeout=WAIT)
    assert np.isfinite(win.view.points()).all()
    for d in list(win.dialogs):
        d.close()
    click(qtbot, button(win, "button_reset"))
    qtbot.waitUntil(lambda: steps(win) == 0, timeout=WAIT)


def test_run_flag_and_close_during_run(qtbot, monkeypatch):
    """``fiberstudio gui --run``: generate and pack at once; the GUI thread stays live from the moment the
    window is up (the kernel warm-up runs on the worker meanwhile); closing while it runs ends the worker
    cleanly."""
    w = make_window(qtbot, monkeypatch, run=True)
    beat = Heartbeat()
    qtbot.waitUntil(lambda: w.worker.running and w.worker.packer is not None and steps(w) > 3, timeout=WAIT)
    qtbot.waitUntil(lambda: label(w, "status_state") == "running", timeout=WAIT)
    qtbot.waitUntil(lambda: w.state_dirty, timeout=WAIT)  # the shown snapshot is past step 0
    t0 = time.perf_counter()
    w.close()  # unsaved work: the (patched) question answers "discard"
    assert not w.isVisible()
    assert not w.worker.alive, "the worker thread is still running"
    assert time.perf_counter() - t0 < 10.0
    assert beat.stop() < 1.0, f"the GUI thread was blocked for {beat.max_gap:.2f} s"


def test_unsaved_state_is_offered_on_close(win, qtbot, tmp_path, monkeypatch):
    from PySide6 import QtWidgets

    from engine.packer import Packer

    generate(qtbot, win)
    click(qtbot, button(win, "button_step"))
    qtbot.waitUntil(lambda: label(win, "status_step") == "step 1", timeout=WAIT)
    idle(qtbot, win)
    assert win.state_dirty and win.windowTitle().endswith("*")
    asked = []
    monkeypatch.setattr(QtWidgets.QMessageBox, "question",
                        staticmethod(lambda *a, **k: asked.append(a[2]) or QtWidgets.QMessageBox.StandardButton.Save))
    monkeypatch.setattr(QtWidgets.QFileDialog, "getSaveFileName",
                        staticmethod(lambda *a, **k: (str(tmp_path / "last.npz"), "")))
    win.close()
    qtbot.waitUntil(lambda: not win.isVisible(), timeout=WAIT)
    assert asked and "step 1" in asked[0]
    assert Packer.load(str(tmp_path / "last.npz")).step_count == 1
    assert not win.worker.alive


def test_view_controls_reset_and_end_step(win, qtbot):
    from fiberstudio.scene import COLOR_MODES, DISPLAY_MODES

    generate(qtbot, win)
    x0 = win.view.points()
    win.stepn_spin.setValue(30)
    click(qtbot, button(win, "button_stepn"))
    qtbot.waitUntil(lambda: label(win, "status_step") == "step 30", timeout=WAIT)
    idle(qtbot, win)
    cams = {}
    for name in ("x", "y", "z", "iso"):
        click(qtbot, button(win, f"camera_{name}"))
        cams[name] = tuple(round(c, 6) for c in win.view.plotter.camera.position)
    assert len(set(cams.values())) == 4
    for mode in DISPLAY_MODES:
        win.view.mode_combo.setCurrentText(mode)
        for balls in ("balls", "tubes"):
            win.view.draw_combo.setCurrentText(balls)
            for color in COLOR_MODES:
                win.view.color_combo.setCurrentText(color)
                assert win.view.scene.color_by == color and win.view.scene.mode == mode
    # Space runs and pauses (anywhere but in a text field)
    from PySide6 import QtCore

    win.activateWindow()
    qtbot.waitUntil(lambda: win.isActiveWindow(), timeout=WAIT)
    target = win.plots.forces.widget
    target.setFocus()
    qtbot.keyClick(target, QtCore.Qt.Key.Key_Space)
    qtbot.waitUntil(lambda: win.worker.running and steps(win) > 30, timeout=WAIT)
    qtbot.keyClick(target, QtCore.Qt.Key.Key_Space)
    qtbot.waitUntil(lambda: not win.worker.running, timeout=3000)
    idle(qtbot, win)

    # the per-ball overlap comes from the worker while the overlap colours are shown
    win.view.color_combo.setCurrentText("overlap")
    qtbot.waitUntil(lambda: win._snap.overlap_valid and win.view.scene.overlap.max() > 0, timeout=WAIT)
    win.view.mode_combo.setCurrentText("unwrapped")

    # reset: back to the generated centres, step 0
    click(qtbot, button(win, "button_reset"))
    qtbot.waitUntil(lambda: label(win, "status_step") == "step 0", timeout=WAIT)
    idle(qtbot, win)
    np.testing.assert_array_equal(win.view.points(), x0)
    assert win.plots.forces.n_points() == 0

    # end step on an unconverged packing: applied (no overlap left) but never called converged
    click(qtbot, button(win, "button_step"))
    qtbot.waitUntil(lambda: label(win, "status_step") == "step 1", timeout=WAIT)
    click(qtbot, button(win, "button_endstep"))
    qtbot.waitUntil(lambda: win.worker.packer.end_step_done and label(win, "status_state") == "not_converged",
                    timeout=WAIT)
    idle(qtbot, win)
    assert win.worker.packer.overlap_now()[0] == 0.0
    assert label(win, "status_overlap") == "overlap 0"
    assert not button(win, "button_step").isEnabled() and not button(win, "button_run").isEnabled()


def _small(img: np.ndarray, k: int = 8) -> np.ndarray:
    h, w = (img.shape[0] // k) * k, (img.shape[1] // k) * k
    return img[:h, :w].reshape(h // k, k, w // k, k, 3).mean(axis=(1, 3))


def _qimage_rgb(q) -> np.ndarray:
    from PySide6 import QtGui

    q = q.convertToFormat(QtGui.QImage.Format.Format_RGB888)
    arr = np.frombuffer(q.constBits(), dtype=np.uint8, count=q.sizeInBytes()).reshape(q.height(), q.bytesPerLine())
    return arr[:, : q.width() * 3].reshape(q.height(), q.width(), 3).copy()


def test_screenshot(win, qtbot, tmp_path):
    """Whole window, deterministic state: preset table1-beta1, generated, not stepped, 1280 x 800."""
    from PySide6 import QtCore, QtGui

    assert (win.width(), win.height()) == SIZE
    generate(qtbot, win)
    idle(qtbot, win)
    win.statusBar().clearMessage()
    win.panel.preset_combo.setFocus()
    qtbot.wait(300)
    qtbot.waitUntil(lambda: win.plots.estimators.n_points() == 1, timeout=WAIT)
    shot = win.grab_window()
    img = _qimage_rgb(shot)
    assert img.shape[:2] == (SIZE[1], SIZE[0])
    # not blank: the whole window and the 3D view both have structure, and the view shows coloured fibers
    assert img.std() > 20
    # the 3D view is a native window: the picture of the window has its frame painted in at its place
    wid = win.view.plotter.interactor
    at = wid.mapTo(win, QtCore.QPoint(0, 0))
    view = img[at.y():at.y() + wid.height(), at.x():at.x() + wid.width()]
    own = win.view.image()
    assert view.shape == own.shape
    assert float(np.abs(view.astype(float) - own.astype(float)).mean()) < 2.0
    assert view.std() > 15
    sat = view.max(axis=2).astype(int) - view.min(axis=2).astype(int)
    assert (sat > 60).mean() > 0.05, "no coloured fibers in the 3D view"

    new = tmp_path / "gui.png"
    assert shot.save(str(new), "PNG")
    if SCREENSHOT.exists():
        ref = _qimage_rgb(QtGui.QImage(str(SCREENSHOT)))
        assert ref.shape == img.shape, f"{SCREENSHOT} is {ref.shape[1]}x{ref.shape[0]}"
        diff = float(np.abs(_small(img.astype(float)) - _small(ref.astype(float))).mean())
        if os.environ.get("FIBERSTUDIO_UPDATE_SCREENSHOTS"):
            SCREENSHOT.write_bytes(new.read_bytes())
        assert diff < SCREENSHOT_THRESHOLD, f"{SCREENSHOT} differs by {diff:.2f} (> {SCREENSHOT_THRESHOLD})"
    else:
        SCREENSHOT.parent.mkdir(exist_ok=True)
        SCREENSHOT.write_bytes(new.read_bytes())


def test_live_view_lowers_detail_when_frames_are_slow_and_restores_it(win, qtbot, monkeypatch):
    """The level-of-detail ladder of the live view: tubes -> coarser tubes -> centre lines -> tubes again.

    The frame clock and the frame costs are given (10 frames per second, a third of the frame budget or twice
    it), so the decision logic is tested, not this machine's speed.
    """
    import types

    import fiberstudio.gui.view as view_mod

    generate(qtbot, win)
    idle(qtbot, win)
    v, sc = win.view, win.view.scene
    full_sides, full_tris = sc.n_sides, sc.tube.n_cells
    clock = {"t": 1000.0}

    def tick() -> float:
        clock["t"] += 0.1
        return clock["t"]

    monkeypatch.setattr(view_mod, "time", types.SimpleNamespace(perf_counter=tick))
    v.set_live(True)
    cheap, slow = view_mod.FRAME_BUDGET_SECONDS / 3, view_mod.FRAME_BUDGET_SECONDS * 2
    grace = int(view_mod.LIVE_GRACE_SECONDS / 0.1) - 1
    assert grace >= 6  # enough slow frames, over enough time, to step down if they were judged
    for seq in range(grace):  # the run's first second: slow frames are not judged
        v.note_frame(seq, cost=slow)
    assert not v.coarsened and not v.preview
    window = int(view_mod.LIVE_WINDOW_SECONDS / 0.1)  # frames in the ladder's window
    for seq in range(grace, grace + window + 2):  # cheap frames (slow only because of the packing): no change
        v.note_frame(seq, cost=cheap)
    assert not v.coarsened and not v.preview
    seq = grace + window + 2
    while not v.coarsened and seq < grace + 3 * window:  # slow frames: a step down once most of the window
        v.note_frame(seq, cost=slow)
        seq += 1
    assert v.coarsened and not v.preview
    assert (sc.n_sides, sc.ring_stride) == v.coarse
    assert sc.tube.n_cells < full_tris / 2
    v.note_frame(seq, cost=slow)  # the next frame does not step down again at once
    assert not v.preview
    for later in range(seq + 1, seq + 2 * window):
        v.note_frame(later, cost=slow)
    assert v.preview and bool(v.line_actor.GetVisibility()) and not bool(sc.actor.GetVisibility())
    v.set_live(False)
    assert not v.preview and not v.coarsened and bool(sc.actor.GetVisibility())
    assert (sc.n_sides, sc.tube.n_cells) == (full_sides, full_tris)


def test_run_settings_hold_only_while_a_run_goes_on(win, qtbot):
    """While a run goes on: steady text cursors and a short thread switch interval, which a stop restores; the
    objects that existed at the run's start are kept out of Python's full collections, and stay out."""
    import gc

    from PySide6 import QtWidgets

    import fiberstudio.gui.window as window_mod

    app = QtWidgets.QApplication.instance()
    flash = app.cursorFlashTime()
    # the warm-up has the short interval too, until the window has seen the worker's "ready"
    qtbot.waitUntil(lambda: sys.getswitchinterval() != window_mod.RUN_SWITCH_INTERVAL, timeout=WAIT)
    interval = sys.getswitchinterval()
    assert flash > 0
    assert interval != window_mod.RUN_SWITCH_INTERVAL
    generate(qtbot, win)
    frozen_before = gc.get_freeze_count()
    field(win, "fibers.count").setFocus()
    click(qtbot, button(win, "button_run"))
    qtbot.waitUntil(lambda: app.cursorFlashTime() == 0, timeout=WAIT)
    assert win._running
    assert sys.getswitchinterval() == window_mod.RUN_SWITCH_INTERVAL
    frozen_run = gc.get_freeze_count()
    assert frozen_run > frozen_before
    click(qtbot, button(win, "button_pause"))
    idle(qtbot, win)
    assert app.cursorFlashTime() == flash
    assert sys.getswitchinterval() == interval
    # nothing handed back (a frozen object that dies leaves the count): no full walk over them after the run
    assert gc.get_freeze_count() > 0.9 * frozen_run
    assert not gc.isenabled() and win.settings.gc_gui  # collected by the GUI thread (collect_due), run or not


def test_collection_waits_for_the_kernels_and_the_start_stays_frozen(qtbot, monkeypatch):
    """Automatic collection is off while the kernels load (a full collection there held the GIL for 0.2 s), then
    the GUI thread collects, with the objects of the start frozen; shutdown hands them back and turns automatic
    collection on again."""
    import gc
    import time

    import fiberstudio.warmup as warmup_mod

    assert gc.isenabled()
    gc.unfreeze()
    real = warmup_mod.warm_up_in_background
    monkeypatch.setattr(warmup_mod, "warm_up_in_background", lambda *a, **k: (time.sleep(1.0), real(*a, **k))[1])
    w = make_window(qtbot, monkeypatch)
    try:
        assert not w.worker.ready
        assert not gc.isenabled()
        qtbot.waitUntil(lambda: w.worker.ready and w._gc_froze, timeout=WAIT)
        assert not gc.isenabled() and w.settings.gc_gui
        assert gc.get_freeze_count() > 0
    finally:
        w.shutdown()
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0


def test_a_failed_warm_up_still_ends_the_warm_up_settings(qtbot, monkeypatch):
    """If the warm-up fails, the window says so in a dialog and still turns collection back on and restores
    the thread switch interval (the worker posts "ready" whatever happened)."""
    import gc

    import fiberstudio.gui.window as window_mod
    import fiberstudio.warmup as warmup_mod

    def broken(*a, **k):
        raise RuntimeError("no kernels today")

    monkeypatch.setattr(warmup_mod, "warm_up_in_background", broken)
    w = make_window(qtbot, monkeypatch)
    try:
        qtbot.waitUntil(lambda: w.last_error is not None, timeout=WAIT)
        assert "no kernels today" in w.last_error
        assert not gc.isenabled() and w.settings.gc_gui and w._gc_froze
        assert sys.getswitchinterval() != window_mod.RUN_SWITCH_INTERVAL
    finally:
        w.shutdown()


def test_garbage_made_on_another_thread_is_collected_on_the_gui_thread(win, qtbot):
    """Cyclic garbage is collected by the GUI thread's timer, not by whichever thread allocates: a thread that
    allocates far past the collector's thresholds (as the packing worker does) collects nothing, and the
    cycle's finalizer then runs on the GUI thread. With automatic collection it ran on the allocating thread,
    where freeing Qt objects can deadlock against the GUI thread."""
    import gc
    import threading

    qtbot.waitUntil(lambda: win.worker.ready and win.settings.gc_gui, timeout=WAIT)
    ran_on: list[int] = []

    class Cycle:
        def __init__(self) -> None:
            self.me = self

        def __del__(self) -> None:
            ran_on.append(threading.get_ident())

    kept: list = []

    def churn() -> None:
        Cycle()
        kept.extend([i] for i in range(20 * gc.get_threshold()[0]))  # live objects: gen-0 counts past the threshold

    t = threading.Thread(target=churn)
    t.start()
    t.join()
    assert ran_on == []
    qtbot.waitUntil(lambda: ran_on != [], timeout=WAIT)
    assert ran_on == [threading.main_thread().ident]
    kept.clear()


def test_replaced_systems_are_freed(win, qtbot):
    """With the objects of a run's start frozen, a packer and a scene that Generate replaces are still freed
    (by reference counting: frozen objects are never collected), so a long session does not grow."""
    import gc
    import weakref

    type_into(qtbot, win, "fibers.count", "40")
    generate(qtbot, win)
    click(qtbot, button(win, "button_run"))
    qtbot.waitUntil(lambda: win._running, timeout=WAIT)
    assert gc.get_freeze_count() > 0
    click(qtbot, button(win, "button_pause"))
    idle(qtbot, win)
    old_packer = weakref.ref(win.worker.packer)
    old_scene = weakref.ref(win.view.scene)
    old_snap = weakref.ref(win._snap)
    generate(qtbot, win)
    idle(qtbot, win)
    qtbot.waitUntil(lambda: old_packer() is None and old_scene() is None and old_snap() is None, timeout=10_000)


def test_live_frames_leave_the_event_loop_room(win, qtbot, monkeypatch):
    """While a run goes on, a frame starts at least MIN_IDLE_SECONDS after the last one ended, the curves are
    never redrawn in the same timer tick as a frame, and no live frame starts between Pause and the stop.
    (MIN_FRAME_SECONDS is set to 0, so that the idle gap alone spaces the frames of this small system.)"""
    import fiberstudio.gui.window as window_mod

    monkeypatch.setattr(window_mod, "MIN_FRAME_SECONDS", 0.0)
    type_into(qtbot, win, "packing.stop_factor", "1e-9")  # the packing goes on for the whole test
    generate(qtbot, win)
    tick = [0]
    win.timer.timeout.connect(lambda: tick.__setitem__(0, tick[0] + 1))  # runs after _tick, in the same tick
    frames: list[tuple[int, float, float]] = []
    plots: list[int] = []
    draw, replot = win.view.update_snapshot, win._update_plots

    def timed_draw(snap) -> None:
        t0 = time.perf_counter()
        draw(snap)
        if snap.running:
            frames.append((tick[0], t0, time.perf_counter()))

    def counted_plots(snap) -> None:
        if snap.running:
            plots.append(tick[0])
        replot(snap)

    win.view.update_snapshot = timed_draw
    win._update_plots = counted_plots
    stop_run = win.worker._stop_run

    def slow_stop(reason: str) -> None:  # the last snapshot of the run stays unseen a while before the stop
        time.sleep(0.2)
        stop_run(reason)

    win.worker._stop_run = slow_stop
    click(qtbot, button(win, "button_run"))
    qtbot.waitUntil(lambda: len(frames) >= 12 and len(plots) >= 2, timeout=WAIT)
    t_pause = time.perf_counter()
    click(qtbot, button(win, "button_pause"))
    idle(qtbot, win)
    for (_, _, e0), (_, s1, _) in zip(frames, frames[1:]):
        assert s1 - e0 >= window_mod.MIN_IDLE_SECONDS - 1e-6
    assert not set(plots) & {t for t, _, _ in frames}, "curves redrawn in a frame's tick"
    # after Pause the live view holds its frames until the run has stopped (the renderer leaves the cores free)
    assert all(s0 < t_pause for _, s0, _ in frames)


def test_a_new_scene_and_view_changes_render_in_a_pass_of_their_own(win, qtbot):
    """Building a new scene (Generate) and changing the colour or display mode do not render in the same call:
    the render follows at the event loop's next pass (at 20,000 balls each half costs up to 65 ms)."""
    v = win.view
    seen = []
    draw = v.update_snapshot

    def watched(snap):
        new = v.scene is None or snap.gen != v.gen
        n = v.frame_count
        draw(snap)
        seen.append((new, v.frame_count - n, v.render_pending))

    v.update_snapshot = watched
    generate(qtbot, win)
    assert any(new for new, _, _ in seen)
    assert all(rendered == 0 and pending for new, rendered, pending in seen if new)
    qtbot.waitUntil(lambda: not v.render_pending, timeout=5000)
    for combo in (v.color_combo, v.mode_combo):
        n = v.frame_count
        combo.setCurrentIndex(1)
        assert v.frame_count == n and v.render_pending
        qtbot.waitUntil(lambda n=n: v.frame_count == n + 1 and not v.render_pending, timeout=5000)


def test_schedule_selector_rounds_on_the_plot_and_in_the_status_bar(win, qtbot):
    """A dilute system that the paper's scheme leaves with overlaps: with the schedule selector on paper the run
    ends overlap_too_large (a dialog), with auto (the default) it goes on in further rounds, which the force plot
    marks and the status bar names, and ends converged and hardcore."""
    for key, text in (("window.size", "[40, 200, 60]"), ("fibers.count", "40"), ("fibers.length", "20"),
                      ("fibers.radius", "2"), ("seed", "3")):
        type_into(qtbot, win, key, text)
    combo = child(win, "field_packing.schedule")
    assert [combo.itemText(i) for i in range(combo.count())][:2] == ["auto", "paper"]
    assert combo.currentText() == "auto"
    combo.setCurrentText("paper")
    generate(qtbot, win)
    qtbot.waitUntil(lambda: win.worker.runner is not None and win.worker.runner.schedule.name == "paper",
                    timeout=WAIT)
    click(qtbot, button(win, "button_run"))
    qtbot.waitUntil(lambda: label(win, "status_state") == "overlap_too_large", timeout=WAIT)
    assert "Overlap too large" in (win.dialogs[-1].windowTitle() if win.dialogs else "") or win.last_error
    for d in list(win.dialogs):
        d.close()
    assert label(win, "status_round").startswith("paper: paper")
    combo.setCurrentText("auto")
    click(qtbot, button(win, "button_reset"))
    qtbot.waitUntil(lambda: steps(win) == 0 and win.worker.runner.schedule.name == "auto", timeout=WAIT)
    click(qtbot, button(win, "button_run"))
    qtbot.waitUntil(lambda: label(win, "status_state") == "converged", timeout=WAIT)
    idle(qtbot, win)
    run = win.worker.runner
    ran = [e for e in run.log if e["outcome"] != "skipped"]
    assert len(ran) >= 2 and ran[0]["name"] == "paper"
    assert label(win, "status_round") == f"auto: {ran[-1]['name']} (ended)"
    win._update_plots(win._snap)
    lines = win.plots.forces.round_lines
    assert [ln.value() for ln in lines] == [e["start"] for e in ran[1:]]
    assert [ln.label.toPlainText() for ln in lines] == [e["name"] for e in ran[1:]]
    s = win.worker.packer.system
    from fiberstudio.reproduce.check import overlap_check

    assert overlap_check(s.x, s.r, s.offsets, s.box, 5)["overlap_pairs"] == 0


def test_the_window_acts_on_typed_events_and_never_on_message_text(win, qtbot):
    """The worker's events are typed dataclasses, reduced by the window's model (`fiberstudio.gui.model`); a
    numerical error's dialog follows its kind, whatever the engine's words: here the worker's reason texts are
    swapped for others (a diverged step worded as a holiday, a NaN step worded as a divergence)."""
    import dataclasses

    from fiberstudio.gui.events import FailureKind, Generated, RunStarted, RunStopped, StopReason, WorkerEvent

    seen: list = []
    handle = win._event

    def recorded(ev) -> None:
        seen.append(ev)
        handle(ev)

    win._event = recorded
    w = win.worker
    real = w._stopped
    words = {FailureKind.DIVERGED: "the fibers went on holiday", FailureKind.NONFINITE: "the packing diverged"}

    def reworded(reason, status=None):
        ev = real(reason, status)
        return dataclasses.replace(ev, detail=words[ev.failure]) if ev.failure in words else ev

    w._stopped = reworded
    generate(qtbot, win)
    click(qtbot, button(win, "button_step"))
    qtbot.waitUntil(lambda: label(win, "status_step") == "step 1", timeout=WAIT)
    idle(qtbot, win)
    assert all(isinstance(e, WorkerEvent) and dataclasses.is_dataclass(e) for e in seen)
    kinds = [type(e) for e in seen]
    assert Generated in kinds and RunStarted in kinds and kinds[-1] is RunStopped
    assert seen[-1].reason is StopReason.DONE and seen[-1].step == 1
    assert win._snap is win.model.snap and win.state_dirty == win.model.state_dirty is True
    assert win.windowTitle() == win.model.title

    w.submit("call", stretch_chain)  # fiber 5 over 200 window periods
    click(qtbot, button(win, "button_run"))
    qtbot.waitUntil(lambda: bool(win.dialogs), timeout=WAIT)
    stop = [e for e in seen if isinstance(e, RunStopped)][-1]
    assert stop.reason is StopReason.NUMERICAL_ERROR and stop.failure is FailureKind.DIVERGED
    assert win.dialogs[-1].windowTitle() == "Numerical error"
    assert "the fibers went on holiday" in win.last_error and "step 1" in win.last_error
    qtbot.waitUntil(lambda: label(win, "status_state") == "numerical_error", timeout=WAIT)
    for d in list(win.dialogs):
        d.close()

    click(qtbot, button(win, "button_reset"))
    qtbot.waitUntil(lambda: steps(win) == 0 and label(win, "status_step") == "step 0", timeout=WAIT)
    click(qtbot, button(win, "button_step"))  # a step first: its record, not a fresh overlap search, is published
    qtbot.waitUntil(lambda: label(win, "status_step") == "step 1", timeout=WAIT)
    idle(qtbot, win)

    # ball 3 at NaN: the step undoes non-finite centres (the packer restores the last good ones)
    w.submit("call", poison)
    click(qtbot, button(win, "button_run"))
    qtbot.waitUntil(lambda: bool(win.dialogs), timeout=WAIT)
    stop = [e for e in seen if isinstance(e, RunStopped)][-1]
    assert stop.failure is FailureKind.NONFINITE and stop.detail == "the packing diverged"
    assert win.dialogs[-1].windowTitle() == "Numerical error"
    assert "NaN or infinite" in win.last_error and "diverged" not in win.last_error
    for d in list(win.dialogs):
        d.close()
    click(qtbot, button(win, "button_reset"))
    qtbot.waitUntil(lambda: steps(win) == 0, timeout=WAIT)


def test_the_status_bar_and_actions_follow_the_model(win, qtbot):
    """The status bar shows `fiberstudio.gui.model.status_texts` of the snapshot on screen, and the actions
    are enabled as `AppModel.actions` says, before and after a Step N."""
    from fiberstudio.gui.model import status_texts

    assert not win.act["step"].isEnabled() and not win.model.has_system
    generate(qtbot, win)
    win.stepn_spin.setValue(4)
    click(qtbot, button(win, "button_stepn"))
    qtbot.waitUntil(lambda: label(win, "status_step") == "step 4", timeout=WAIT)
    idle(qtbot, win)
    texts = status_texts(win._snap, win.model.rate, win.view.fps())
    for key, text in texts.text.items():
        if key != "size":
            assert label(win, f"status_{key}") == text, key
    states = win.model.actions(win.worker.ready, win.panel.valid)
    for name, on in states.items():
        if name != "exports":
            assert win.act[name].isEnabled() == on, name
    assert all(a.isEnabled() for a in win.export_actions.values()) and states["exports"]
