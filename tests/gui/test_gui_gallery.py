"""File > Gallery of runs…: the labelled sheet of a sweep folder, rendered in a child process, shown in a dialog."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.gui.marks import GUI_MARKS
from tests.gui.window_helpers import WAIT, close_window, make_window
from tests.systems import make_sweep_folder

pytestmark = GUI_MARKS
SWEEP = Path(__file__).resolve().parents[1] / "fiberstudio" / "references" / "gallery-2x2.toml"


@pytest.fixture
def window(qtbot, monkeypatch):
    """A smaller window, not waiting for its worker (the gallery runs in a child process)."""
    w = make_window(qtbot, monkeypatch, size=(900, 640))
    yield w
    close_window(w)


def _choose(monkeypatch, folder: Path, sheet: Path) -> None:
    from PySide6 import QtWidgets

    monkeypatch.setattr(QtWidgets.QFileDialog, "getExistingDirectory", staticmethod(lambda *a, **k: str(folder)))
    monkeypatch.setattr(QtWidgets.QFileDialog, "getSaveFileName", staticmethod(lambda *a, **k: (str(sheet), "")))


def test_the_gallery_of_a_sweep_folder_is_written_and_shown(window, qtbot, monkeypatch, tmp_path):
    from PIL import Image

    sweep = make_sweep_folder(tmp_path / "sweep", SWEEP.read_text(encoding="utf-8"))
    sheet = tmp_path / "sheet.png"
    _choose(monkeypatch, sweep, sheet)
    window.act["gallery"].trigger()
    assert window.galleries.running  # in a child process: the window goes on
    qtbot.waitUntil(lambda: not window.galleries.running, timeout=WAIT)
    img = np.asarray(Image.open(sheet).convert("RGB"))
    assert img.shape[0] == img.shape[1] and img.shape[0] % 2 == 0  # 2 x 2 square tiles
    half = img.shape[0] // 2
    tiles = [img[i * half:(i + 1) * half, j * half:(j + 1) * half] for i in range(2) for j in range(2)]
    assert all(t.std() > 10 for t in tiles)  # four pictures, not blank
    assert len({t.tobytes() for t in tiles}) == 4
    viewer = window.galleries.viewer
    assert viewer is not None and viewer.isVisible()
    from PySide6 import QtWidgets

    pix = viewer.findChild(QtWidgets.QLabel, "galleryImage").pixmap()
    assert not pix.isNull() and abs(pix.width() / pix.height() - img.shape[1] / img.shape[0]) < 0.02
    assert not window.dialogs


def test_a_folder_without_runs_is_one_error_dialog(window, qtbot, monkeypatch, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    sheet = tmp_path / "sheet.png"
    _choose(monkeypatch, empty, sheet)
    window.act["gallery"].trigger()
    qtbot.waitUntil(lambda: not window.galleries.running, timeout=WAIT)
    qtbot.waitUntil(lambda: bool(window.dialogs), timeout=WAIT)
    assert not sheet.exists()
    assert window.model.last_error and "\n" not in window.model.last_error
    assert "Traceback" not in window.model.last_error
