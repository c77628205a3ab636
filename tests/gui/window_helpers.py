"""The desktop window in tests: opening it, and reaching its widgets by object name (one definition for all of
``tests/gui``; the fixtures ``win`` and ``worker`` are in ``tests/gui/conftest.py``)."""

from __future__ import annotations

SIZE = (1280, 800)
WAIT = 60_000  # ms, generous: the first run may compile kernels and shaders


def make_window(qtbot, monkeypatch, size: tuple[int, int] = SIZE, **kw):
    """The main window at ``size``, shown and exposed (``preset_name`` table1-beta1 and ``generate`` False unless
    given; the other keywords go to `fiberstudio.gui.app.open_window`). Closing with unsaved work asks; here the
    answer is "discard" unless a test patches it otherwise."""
    from PySide6 import QtWidgets

    from fiberstudio.gui.app import make_app, open_window, style_app

    style_app(make_app())
    monkeypatch.setattr(QtWidgets.QMessageBox, "question",
                        staticmethod(lambda *a, **k: QtWidgets.QMessageBox.StandardButton.Discard))
    kw.setdefault("preset_name", "table1-beta1")
    kw.setdefault("generate", False)
    w = open_window(size=size, **kw)
    qtbot.addWidget(w)
    qtbot.waitExposed(w)
    return w


def close_window(w) -> None:
    """Shut the window's worker down and close it."""
    w.shutdown()
    w.close()


def field(w, key: str):
    """The editor of config key ``key`` in the parameter panel (the line edit of an editable combo box)."""
    from PySide6 import QtWidgets

    wid = w.findChild(QtWidgets.QWidget, f"field_{key}")
    assert wid is not None, key
    if isinstance(wid, QtWidgets.QComboBox) and wid.isEditable():
        return wid.lineEdit()
    return wid


def type_into(qtbot, w, key: str, text: str) -> None:
    """Clear the field of ``key`` and type ``text`` (nothing, for an empty text: the field is left cleared)."""
    e = field(w, key)
    e.setFocus()
    e.selectAll()
    e.clear()
    if text:
        qtbot.keyClicks(e, text)


def child(w, name: str):
    from PySide6 import QtCore

    c = w.findChild(QtCore.QObject, name)
    assert c is not None, name
    return c


def label(w, name: str) -> str:
    from PySide6 import QtWidgets

    lab = w.findChild(QtWidgets.QLabel, name)
    assert lab is not None, name
    return lab.text()


def button(w, name: str):
    from PySide6 import QtWidgets

    b = w.findChild(QtWidgets.QAbstractButton, name)
    assert b is not None, name
    return b


def click(qtbot, b) -> None:
    from PySide6 import QtCore

    assert b.isEnabled(), b.objectName()
    qtbot.mouseClick(b, QtCore.Qt.MouseButton.LeftButton)


def generate(qtbot, w) -> None:
    """Click Generate and wait for the new scene at step 0."""
    gen = w.view.gen
    click(qtbot, button(w, "generateButton"))
    qtbot.waitUntil(lambda: w.view.gen != gen and w.view.scene is not None and label(w, "status_step") == "step 0",
                    timeout=WAIT)


def steps(w) -> int:
    return w.worker.packer.step_count


def idle(qtbot, w) -> None:
    """Wait until no run goes on, no event is pending and the last snapshot is on screen."""
    qtbot.waitUntil(lambda: not w._running and w.worker.events.empty() and not w.worker.running, timeout=WAIT)
    qtbot.waitUntil(lambda: w._snap is not None and w._snap.seq == w.worker.latest().seq, timeout=WAIT)
