"""The window's panels: the parameter dock, the central view-and-curves splitter, the status bar labels.

The widgets themselves are `fiberstudio.gui.params.ParamPanel`, `fiberstudio.gui.view.FiberView` and
`fiberstudio.gui.plots.PlotPanel`; here they are placed in the window. Also the window's error dialogs and
its picture with the 3D view in it. Object names: ``paramDock``, ``presetCombo`` (in the panel),
``centralSplitter``, ``statusBar`` with the labels ``status_<key>`` (step, force, overlap, vf, state, round,
rate, size), ``errorDialog``.
"""

from __future__ import annotations

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from engine.presets import PRESETS
from fiberstudio.gui.model import StatusTexts
from fiberstudio.gui.params import ParamPanel
from fiberstudio.gui.view import FiberView

__all__ = ["STATUS_KEYS", "StatusPanel", "central_splitter", "error_dialog", "grab_with_view", "param_dock"]

STATUS_KEYS = ("step", "force", "overlap", "vf", "state", "round", "rate", "size")
_TIPS = {"step": "Packing steps done",
         "force": "Total force Σ|F| of the last step (the net displacements) and the stop limit "
                  "stop_factor × window side × fiber count",
         "overlap": "Largest overlap of non-related balls (last step)",
         "vf": "Volume fraction (voxel estimate, last record)", "state": "Status of the packing",
         "round": "The packing schedule and its round in progress (packing.schedule)",
         "rate": "Packing steps per second (of the last run while paused)",
         "size": "Balls and fibers; frames per second of the 3D view while running"}
_WIDTHS = {"force": 180, "state": 110, "round": 120, "rate": 100, "size": 140}


def param_dock(win: QtWidgets.QMainWindow, panel: ParamPanel) -> QtWidgets.QDockWidget:
    """The parameter panel in a dock on the left, its preset combo filled (a first "(choose a preset)")."""
    panel.setMinimumWidth(300)
    dock = QtWidgets.QDockWidget("Parameters", win)
    dock.setObjectName("paramDock")
    dock.setFeatures(QtWidgets.QDockWidget.DockWidgetFeature.DockWidgetMovable
                     | QtWidgets.QDockWidget.DockWidgetFeature.DockWidgetFloatable)
    dock.setWidget(panel)
    win.addDockWidget(QtCore.Qt.DockWidgetArea.LeftDockWidgetArea, dock)
    combo = panel.preset_combo
    for name in PRESETS:
        combo.addItem(name)
    combo.insertItem(0, "(choose a preset)")
    combo.setCurrentIndex(0)
    for i, name in enumerate(PRESETS, start=1):
        combo.setItemData(i, PRESETS[name][0], QtCore.Qt.ItemDataRole.ToolTipRole)
    return dock


def central_splitter(*widgets: QtWidgets.QWidget) -> QtWidgets.QSplitter:
    """The 3D view above the curves (3 : 2)."""
    split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical)
    split.setObjectName("centralSplitter")
    for w in widgets:
        split.addWidget(w)
    split.setStretchFactor(0, 3)
    split.setStretchFactor(1, 2)
    split.setSizes([470, 270])
    split.setChildrenCollapsible(False)
    return split


class StatusPanel:
    """The live numbers: permanent labels ``status_<key>`` in the window's status bar."""

    def __init__(self, bar: QtWidgets.QStatusBar) -> None:
        bar.setObjectName("statusBar")
        self.labels: dict[str, QtWidgets.QLabel] = {}
        for key in STATUS_KEYS:
            lab = QtWidgets.QLabel("–")
            lab.setObjectName(f"status_{key}")
            lab.setToolTip(_TIPS[key])
            lab.setMinimumWidth(_WIDTHS.get(key, 80))
            lab.setStyleSheet("padding: 0 6px;")
            bar.addPermanentWidget(lab)
            self.labels[key] = lab

    def show(self, texts: StatusTexts) -> None:
        """Show the texts of `fiberstudio.gui.model.status_texts`."""
        for key, text in texts.text.items():
            self.labels[key].setText(text)
        for key, tip in texts.tips.items():
            self.labels[key].setToolTip(tip)
        self.labels["state"].setStyleSheet(f"padding: 0 6px; font-weight: bold; color: {texts.state_color};")


def error_dialog(parent: QtWidgets.QWidget, title: str, text: str,
                 open_dialogs: list[QtWidgets.QMessageBox]) -> QtWidgets.QMessageBox:
    """A non-modal warning ``errorDialog``, shown; it stays in ``open_dialogs`` until it is closed."""
    box = QtWidgets.QMessageBox(QtWidgets.QMessageBox.Icon.Warning, title, text,
                                QtWidgets.QMessageBox.StandardButton.Ok, parent)
    box.setObjectName("errorDialog")
    box.setWindowModality(QtCore.Qt.WindowModality.NonModal)
    box.setAttribute(QtCore.Qt.WidgetAttribute.WA_DeleteOnClose, True)
    box.finished.connect(lambda _r, b=box: open_dialogs.remove(b) if b in open_dialogs else None)
    open_dialogs.append(box)
    box.show()
    return box


def grab_with_view(win: QtWidgets.QWidget, view: FiberView) -> QtGui.QImage:
    """A picture of the whole window ``win``, the 3D view included.

    The 3D view is a native window that VTK draws into itself (`QWidget.grab` sees only its
    background), so its own frame (`FiberView.image`) is painted over it at its place in the window.
    """
    img = win.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
    widget = view.plotter.interactor
    frame = np.ascontiguousarray(view.image())
    h, w = frame.shape[:2]
    qframe = QtGui.QImage(frame.data, w, h, 3 * w, QtGui.QImage.Format.Format_RGB888)
    top_left = widget.mapTo(win, QtCore.QPoint(0, 0))
    target = QtCore.QRectF(top_left.x(), top_left.y(), widget.width(), widget.height())
    painter = QtGui.QPainter(img)
    try:
        painter.drawImage(target, qframe)
    finally:
        painter.end()
    return img
