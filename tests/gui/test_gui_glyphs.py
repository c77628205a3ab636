"""The step-by-step mode in the app: force toggles, the fiber chooser, Step, the history slider, lesson captions.

Run under Xvfb like tests/gui/test_gui.py (the window fixture `win` is tests/gui/conftest.py's). The Qt-free state
(`fiberstudio.gui.stepview`) is tested without a window at the end.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.gui.marks import gui_test as needs_gui
from tests.gui.window_helpers import WAIT, close_window, make_window


@pytest.fixture
def lesson_win(qtbot, monkeypatch):
    w = make_window(qtbot, monkeypatch, preset_name="lesson-crossing", generate=True)
    qtbot.waitUntil(lambda: w.worker.ready and w.model.snap is not None and w.view.scene is not None, timeout=WAIT)
    yield w
    close_window(w)


def _forces_of(w):
    """The engine's forces of the configuration on screen (computed here, independently of the window)."""
    from engine.stepforces import step_forces

    snap = w.model.snap
    s = snap.packer.system
    from engine.system import FiberSystem

    return step_forces(FiberSystem(snap.x, snap.r, s.mu, s.offsets, s.box, s.mu0, s.d_orig, s.a_orig),
                       snap.packer.config)


@needs_gui
def test_caption_toggles_step_and_history(lesson_win, qtbot):
    from PySide6 import QtGui, QtWidgets

    from engine.presets import preset_caption

    w = lesson_win
    cap = w.findChild(QtWidgets.QLabel, "captionLabel")
    assert cap.text() == preset_caption("lesson-crossing") and cap.isVisibleTo(w)
    assert w.findChild(QtWidgets.QDockWidget, "stepDock").isVisibleTo(w)  # shown for a lesson
    ren = w.view.plotter.renderer
    before = ren.GetViewProps().GetNumberOfItems()
    points = w.view.points()
    # arrows of the repulsion and of the net step, and the overlapping pairs
    for name in ("action_force_repulsion", "action_force_net", "action_overlaps"):
        w.findChild(QtGui.QAction, name).setChecked(True)
    qtbot.waitUntil(lambda: w.worker.want_forces and w.model.snap.forces is not None
                    and w.step_dock.glyphs is not None and w.step_dock.glyphs.field is not None, timeout=WAIT)
    g = w.step_dock.glyphs
    ref = _forces_of(w)
    np.testing.assert_allclose(g.vectors("repulsion"), ref.repulsion, atol=1e-12)
    assert np.abs(ref.repulsion).max() > 0.1
    assert ren.GetViewProps().GetNumberOfItems() == before + 3
    assert g.pairs.shape[0] == ref.pairs.shape[0] > 0
    # one fiber only
    w.findChild(QtWidgets.QSpinBox, "fiberSpin").setValue(1)
    qtbot.waitUntil(lambda: g.fiber == 1, timeout=WAIT)
    sl = w.model.snap.packer.system.fiber(1)
    np.testing.assert_allclose(g.vectors("repulsion"), ref.repulsion[sl], atol=1e-12)
    w.findChild(QtWidgets.QSpinBox, "fiberSpin").setValue(-1)
    qtbot.waitUntil(lambda: g.fiber is None, timeout=WAIT)
    # Step: exactly one Jacobi step, which moves the balls by the net arrows drawn before it
    net_before = g.vectors("net").copy()
    x_before = w.model.snap.x.copy()
    w.step()
    qtbot.waitUntil(lambda: w.model.snap.step == 1 and not w.model.running, timeout=WAIT)
    np.testing.assert_allclose(w.model.snap.x - x_before, net_before, atol=1e-12)
    qtbot.waitUntil(lambda: np.allclose(g.anchors("net"), w.model.snap.x), timeout=WAIT)  # the next step's
    np.testing.assert_allclose(g.vectors("net"), _forces_of(w).net, atol=1e-12)
    # a few more steps, then replay the first frame from the history slider
    w.worker.submit("run", 4)
    qtbot.waitUntil(lambda: w.model.snap.step == 5 and not w.model.running, timeout=WAIT)
    slider = w.findChild(QtWidgets.QSlider, "historySlider")
    qtbot.waitUntil(lambda: slider.maximum() == 5, timeout=WAIT)  # frames of steps 0..5
    label = w.findChild(QtWidgets.QLabel, "historyLabel")
    assert "5000 balls" in label.text()
    slider.setValue(0)
    assert w.model.steps.frame == 0
    np.testing.assert_allclose(w.view.scene.x, points)  # the generated centres
    qtbot.waitUntil(lambda: np.allclose(g.anchors("repulsion"), points), timeout=WAIT)
    np.testing.assert_allclose(g.vectors("net"), net_before, atol=1e-12)  # the first step's forces again
    slider.setValue(slider.maximum())
    assert w.model.steps.frame is None
    # everything off: the renderer holds what it held before
    for name in ("action_force_repulsion", "action_force_net", "action_overlaps"):
        w.findChild(QtGui.QAction, name).setChecked(False)
    assert ren.GetViewProps().GetNumberOfItems() == before
    assert not w.worker.want_forces


@needs_gui
def test_other_presets_have_no_caption(win):
    from PySide6 import QtWidgets

    win.load_preset("lesson-hairpin")
    cap = win.findChild(QtWidgets.QLabel, "captionLabel")
    assert "hairpin" in cap.text()
    win.load_preset("table1-beta1")
    assert cap.text() == "" and not cap.isVisibleTo(win)



def test_step_view_state_without_qt():
    from fiberstudio.gui.stepview import HISTORY_BALL_LIMIT, GlyphChoice, PositionHistory, StepView, history_note

    st = StepView()
    assert not st.choice.active
    st.choice = st.choice.with_kind("angle", True).with_overlaps(True).with_fiber(3)
    assert st.choice == GlyphChoice(("angle",), True, 3) and st.choice.active
    st.preset_chosen("lesson-fig4a")
    assert "Fig. 4a" in st.caption
    st.preset_chosen("fig1")
    assert st.caption == ""
    st.new_system(n_balls=100, n_fibers=2)  # fiber 3 no longer exists: all balls (a small system)
    assert st.choice.fiber is None and st.frame is None
    st.frames_recorded(10)
    assert st.scrub(4) == 4 and st.scrub(9) is None and st.scrub(-3) == 0
    st.run_started()
    assert st.frame is None
    big = PositionHistory(HISTORY_BALL_LIMIT + 1)
    assert not big.record(1, np.zeros((HISTORY_BALL_LIMIT + 1, 3)), np.ones(HISTORY_BALL_LIMIT + 1), {})
    assert "not recorded" in history_note(HISTORY_BALL_LIMIT + 1)
    h = PositionHistory(2)
    x = np.zeros((2, 3))
    assert h.record(0, x, np.ones(2), {"rho": 0.2})
    x[0, 0] = 5.0  # a copy was kept
    assert h.frame(0).x[0, 0] == 0.0 and not h.record(0, x, np.ones(2), {})  # one frame per step
    from engine.errors import ConfigError

    with pytest.raises(ConfigError):
        st.choice.with_kind("gravity", True)
