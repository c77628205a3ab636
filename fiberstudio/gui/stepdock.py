"""The "Step by step" dock: the lesson's caption, the force toggles, the fiber chooser and the history slider.

:class:`StepDock` mirrors the window model's :class:`fiberstudio.gui.stepview.StepView` (Qt-free) in widgets and
draws the glyphs (`fiberstudio.glyphs.ForceGlyphs`) over the 3D view:

* the View menu's checkable actions ``action_force_<kind>`` (repulsion, spring, angle, orientation, net) and
  ``action_overlaps``, also as buttons in the dock; while any is on, the worker computes the forces of the
  current step with every snapshot (``PackWorker.want_forces``; a run then publishes at most one a frame,
  ``worker.FORCES_SECONDS``) and they are drawn live, in place;
* ``fiberSpin``: the fiber whose balls get arrows (``all``: every ball, up to ``stepforces.ALL_BALLS_LIMIT``);
* ``historySlider`` and ``historyLabel``: the recorded centres of a small run (`stepview.PositionHistory`); a
  frame shown gets the forces its next step applied, computed on the worker; Run or Step go live again;
* ``captionLabel``: the caption of the lesson preset loaded (``lesson-*``).

Live while stepping up to ``stepforces.ALL_BALLS_LIMIT`` balls (the forces cost about 10 us a ball, on the worker); a
larger system gets them with the snapshot of each pause or Step. The Step action (F6) does exactly one Jacobi step;
the arrows then show the forces of the next one, so that each Step moves the balls along the arrows (``net``) drawn
before it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from fiberstudio.glyphs import GLYPH_KINDS, KIND_COLORS, ForceGlyphs
from fiberstudio.gui.events import Command

if TYPE_CHECKING:
    from fiberstudio.gui.window import MainWindow

__all__ = ["StepDock"]

_LABELS = {"repulsion": "Repulsion", "spring": "Spring", "angle": "Angle", "orientation": "Orientation",
           "net": "Net step"}


class StepDock:
    """The dock and the glyphs of ``win`` (see the module notes)."""

    def __init__(self, win: MainWindow) -> None:
        self.win = win
        self.glyphs: ForceGlyphs | None = None
        self.gen = -1
        self.drawn: tuple | None = None  # (snapshot seq or frame, choice, mode) on screen
        self.actions: dict[str, QtGui.QAction] = {}
        for kind in GLYPH_KINDS:
            a = QtGui.QAction(_LABELS[kind], win)
            a.setObjectName(f"action_force_{kind}")
            a.setCheckable(True)
            r, g, b = (int(255 * c) for c in KIND_COLORS[kind])
            pm = QtGui.QPixmap(12, 12)
            pm.fill(QtGui.QColor(r, g, b))
            a.setIcon(QtGui.QIcon(pm))
            a.setToolTip(f"Arrows of the {_LABELS[kind].lower()} force of the current step")
            a.toggled.connect(lambda on, k=kind: self.set_kind(k, on))
            self.actions[kind] = a
        ov = QtGui.QAction("Overlapping pairs", win)
        ov.setObjectName("action_overlaps")
        ov.setCheckable(True)
        ov.setToolTip("Links between the centres of every overlapping pair")
        ov.toggled.connect(self.set_overlaps)
        self.actions["overlaps"] = ov

        dock = QtWidgets.QDockWidget("Step by step", win)
        dock.setObjectName("stepDock")
        body = QtWidgets.QWidget()
        lay = QtWidgets.QVBoxLayout(body)
        self.caption = QtWidgets.QLabel("")
        self.caption.setObjectName("captionLabel")
        self.caption.setWordWrap(True)
        self.caption.setStyleSheet("color: #333; padding: 2px;")
        self.caption.setVisible(False)
        lay.addWidget(self.caption)
        row = QtWidgets.QHBoxLayout()
        for key in (*GLYPH_KINDS, "overlaps"):
            b = QtWidgets.QToolButton()
            b.setDefaultAction(self.actions[key])
            b.setToolButtonStyle(QtCore.Qt.ToolButtonStyle.ToolButtonTextBesideIcon)
            b.setObjectName(f"button_force_{key}")
            row.addWidget(b)
        row.addStretch(1)
        lay.addLayout(row)
        frow = QtWidgets.QHBoxLayout()
        frow.addWidget(QtWidgets.QLabel("Fiber"))
        self.fiber_spin = QtWidgets.QSpinBox()
        self.fiber_spin.setObjectName("fiberSpin")
        self.fiber_spin.setRange(-1, 0)
        self.fiber_spin.setSpecialValueText("all")
        self.fiber_spin.setValue(-1)
        self.fiber_spin.setToolTip("The fiber whose balls get arrows (all: every ball of a small system)")
        self.fiber_spin.valueChanged.connect(self._fiber_changed)
        frow.addWidget(self.fiber_spin)
        frow.addSpacing(10)
        frow.addWidget(QtWidgets.QLabel("History"))
        self.slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
        self.slider.setObjectName("historySlider")
        self.slider.setRange(0, 0)
        self.slider.setToolTip("Replay the recorded steps (the right end is the live packing)")
        self.slider.valueChanged.connect(self._scrubbed)
        frow.addWidget(self.slider, 1)
        lay.addLayout(frow)
        self.history_label = QtWidgets.QLabel("")
        self.history_label.setObjectName("historyLabel")
        self.history_label.setStyleSheet("color: #555;")
        lay.addWidget(self.history_label)
        dock.setWidget(body)
        win.addDockWidget(QtCore.Qt.DockWidgetArea.BottomDockWidgetArea, dock)
        dock.hide()  # shown for a lesson preset, or from the View menu
        self.dock = dock
        win.view.mode_combo.currentTextChanged.connect(lambda _m: self.redraw())

    @property
    def view(self) -> Any:
        return self.win.view

    @property
    def state(self) -> Any:
        return self.win.model.steps

    # ------------------------------------------------------------------------------------------ controls
    def set_kind(self, kind: str, on: bool) -> None:
        self.state.choice = self.state.choice.with_kind(kind, on)
        self._want_changed()

    def set_overlaps(self, on: bool) -> None:
        self.state.choice = self.state.choice.with_overlaps(on)
        self._want_changed()

    def set_fiber(self, fiber: int | None) -> None:
        self.fiber_spin.setValue(-1 if fiber is None else int(fiber))

    def _fiber_changed(self, value: int) -> None:
        snap = self.win.model.snap
        fiber = None if value < 0 else value
        if snap is not None and not self.state.fiber_allowed(fiber, snap.n_balls):
            self.win.show_message("arrows on all balls only for small systems: choose a fiber")
            self.fiber_spin.setValue(0)
            return
        self.state.choice = self.state.choice.with_fiber(fiber)
        self.redraw()

    def _want_changed(self) -> None:
        w = self.win
        active = self.state.choice.active
        if active != w.worker.want_forces:
            w.worker.want_forces = active
            if active and w.model.has_system:
                w.worker.submit(Command.REFRESH)  # the forces of the current step, now
        self.redraw()

    def _scrubbed(self, i: int) -> None:
        st = self.state
        frame = st.scrub(i)
        snap = self.win.model.snap
        if snap is None:
            return
        if frame is None:
            self.history_label.setText(st.note)
            self.view.update_snapshot(snap)
            self.drawn = None
            self.draw(snap)
            return
        hist = self.win.worker.history
        if hist is None or frame >= len(hist):
            return
        fr = hist.frame(frame)
        self.history_label.setText(f"step {fr.step} of {hist.frame(len(hist) - 1).step} (replay) — {st.note}")
        if self.view.scene is not None:
            self.view.scene.update(fr.x, r=fr.r)
            self.view.request_render()
        if st.choice.active:
            self.win.call_in_worker(lambda pk, f=fr: frame_forces(pk, f), on_done=lambda fld, k=frame:
                                    self._show_frame(k, fld), title="Forces")

    def _show_frame(self, frame: int, field: Any) -> None:
        if self.state.frame != frame or self.glyphs is None:
            return
        self._apply(field)

    # ------------------------------------------------------------------------------------------ drawing
    def new_system(self, snap: Any) -> None:
        """A new scene: new glyphs (the old ones leave the renderer), the fiber range, the slider."""
        if self.glyphs is not None:
            self.glyphs.remove()
        r = float(np.mean(snap.r)) if snap.n_balls else 1.0
        self.glyphs = ForceGlyphs(snap.n_balls, r)
        self.gen = snap.gen
        self.fiber_spin.blockSignals(True)
        self.fiber_spin.setRange(-1, max(0, snap.n_fibers - 1))
        fiber = self.state.choice.fiber
        self.fiber_spin.setValue(-1 if fiber is None else fiber)
        self.fiber_spin.blockSignals(False)
        self.slider.blockSignals(True)
        self.slider.setRange(0, 0)
        self.slider.blockSignals(False)
        self.drawn = None

    def draw(self, snap: Any) -> None:
        """After the view showed ``snap``: the glyphs of its forces (live), the slider's range and the caption."""
        st = self.state
        if snap.gen != self.gen:
            self.new_system(snap)
        hist = self.win.worker.history
        n = len(hist) if hist is not None and hist.n_balls == snap.n_balls else 0
        st.frames_recorded(n)
        if st.frame is None:
            self.slider.blockSignals(True)
            self.slider.setRange(0, max(0, n - 1))
            self.slider.setValue(max(0, n - 1))
            self.slider.blockSignals(False)
            self.history_label.setText(st.note)
            forces = getattr(snap, "forces", None)
            key = (snap.seq, st.choice, self.view.mode)
            if forces is not None and st.choice.active and key != self.drawn:
                self._apply(forces)
                self.drawn = key
            elif (forces is None or not st.choice.active) and self.glyphs is not None:
                # nothing wanted, or a large system while it runs (its forces come with the snapshot at the stop)
                self.glyphs.show(self.view.plotter, (), False)
                self.drawn = None

    def redraw(self) -> None:
        snap = self.win.model.snap
        self.drawn = None
        if snap is None or self.glyphs is None:
            return
        if not self.state.choice.active:
            self.glyphs.show(self.view.plotter, (), False)
            self.view.request_render()
        elif self.state.frame is None:
            self.draw(snap)
            self.view.request_render()
        else:
            self._scrubbed(self.slider.value())

    def _apply(self, field: Any) -> None:
        g = self.glyphs
        if g is None or field.x.shape[0] != g.n_balls:
            return
        st = self.state
        sc = self.view.scene
        g.update(field, sc.offsets if sc is not None else np.zeros(1, dtype=np.int64),
                 sc.box if sc is not None else np.ones(3), fiber=st.choice.fiber, mode=self.view.mode)
        g.show(self.view.plotter, st.choice.kinds, st.choice.overlaps)
        self.view.request_render()

    def refresh(self) -> None:
        """The caption of the lesson in the panel."""
        text = self.state.caption
        if self.caption.text() != text:
            self.caption.setText(text)
            self.caption.setVisible(bool(text))
            if text:
                self.dock.show()


def frame_forces(packer: Any, frame: Any) -> Any:
    """The forces the step after a recorded frame applied (its centres and radii, its step's parameters): run on
    the worker thread."""
    from dataclasses import replace

    from engine.stepforces import step_forces

    system = replace(packer.system, x=frame.x, r=frame.r)  # every other field the packer's (__post_init__ again)
    cfg = packer.config.with_values({f"packing.{k}": v for k, v in frame.params.items()})
    return step_forces(system, cfg)
