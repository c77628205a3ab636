"""Record and Stop in the desktop app: the live 3D view written to a movie, read back with imageio.

The Qt-free part (the model's recording state and the actions it enables) runs anywhere; the window tests
need a display (``make test`` runs them under Xvfb).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.gui.marks import gui_test
from tests.gui.window_helpers import WAIT, close_window, make_window


# ------------------------------------------------------------------------------------------- the model
def test_model_keeps_the_recording_state_and_the_actions_follow():
    from fiberstudio.gui.model import AppModel

    m = AppModel()
    assert m.recording is None and m.frames_recorded == 0
    assert m.actions(True, True)["record"] is False  # nothing to record yet
    m.has_system = True
    states = m.actions(True, True)
    assert states["record"] and not states["stoprecord"]
    m.recording_started(Path("a.mp4"))
    m.frame_recorded()
    m.frame_recorded()
    states = m.actions(True, True)
    assert m.recording == Path("a.mp4") and m.frames_recorded == 2
    assert not states["record"] and states["stoprecord"]
    assert m.recording_stopped() == 2
    assert m.recording is None and m.actions(True, True)["record"]


# ------------------------------------------------------------------------------------------- the window
def _window(qtbot, monkeypatch):
    """A smaller window with its system generated, once the worker is ready and the scene is shown."""
    w = make_window(qtbot, monkeypatch, size=(900, 640), generate=True)
    qtbot.waitUntil(lambda: w.worker.ready and w.view.scene is not None, timeout=WAIT)
    return w


@gui_test
@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_record_and_stop_write_the_live_view(qtbot, monkeypatch, tmp_path, suffix):
    import imageio.v3 as iio
    from PySide6 import QtWidgets

    w = _window(qtbot, monkeypatch)
    try:
        movie = tmp_path / f"live{suffix}"
        monkeypatch.setattr(QtWidgets.QFileDialog, "getSaveFileName", staticmethod(lambda *a, **k: (str(movie), "")))
        assert w.act["record"].isEnabled() and not w.act["stoprecord"].isEnabled()
        w.act["record"].trigger()
        assert w.model.recording == movie and w.model.frames_recorded == 1
        assert not w.act["record"].isEnabled() and w.act["stoprecord"].isEnabled()
        w.stepn_spin.setValue(30)
        w.step_n()
        qtbot.waitUntil(lambda: w.worker.packer.step_count >= 30 and not w.worker.running, timeout=WAIT)
        # the first frame and at least the packed one (renders of an unchanged view are not new frames)
        qtbot.waitUntil(lambda: w.model.frames_recorded >= 2, timeout=WAIT)
        assert not movie.exists()  # written to a temporary file until stopped
        n = w.model.frames_recorded
        w.act["stoprecord"].trigger()
        assert w.model.recording is None and w.act["record"].isEnabled()
        frames = np.asarray(iio.imread(movie, index=None))
        assert frames.shape[0] == n
        h, wd = w.view.image().shape[:2]
        assert abs(frames.shape[1] - h) <= 1 and abs(frames.shape[2] - wd) <= 1  # the view's size (even for H.264)
        assert all(f.std() > 5 for f in frames)  # not blank
        assert np.abs(frames[0].astype(int) - frames[-1]).mean() > 0.3  # the fibers moved
        assert [p.name for p in tmp_path.iterdir()] == [movie.name]
    finally:
        close_window(w)


@gui_test
def test_record_to_an_unwritable_path_is_an_error_dialog(qtbot, monkeypatch, tmp_path):
    w = _window(qtbot, monkeypatch)
    try:
        assert not w.start_recording(tmp_path / "missing" / "x.mp4")
        assert w.model.recording is None and w.act["record"].isEnabled()
        assert "does not exist" in w.model.last_error
        assert not w.start_recording(tmp_path / "x.avi")
        assert "unsupported movie format" in w.model.last_error
    finally:
        close_window(w)
