"""The 3D view: a pyvistaqt ``QtInteractor`` showing a `fiberstudio.scene.Scene`, with its controls.

The scene is built once per system (``Scene(system, ...)``) and then moved in place with
``Scene.update(x, r, overlap, force)`` from the worker's snapshots; the GUI thread never computes the
per-ball overlap itself (it comes with the snapshot). While a run goes on and full-detail frames are slow
(large systems on software OpenGL), the view shows the live centre lines instead of the tubes or balls, in
the same colours; full detail comes back as soon as the run stops.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np
from PySide6 import QtWidgets

__all__ = ["FiberView"]

VIEW_NAMES = (("iso", "Iso"), ("x", "X"), ("y", "Y"), ("z", "Z"))
LIVE_SIDES_BALLS = 10_000  # above this many balls the live tubes have 8 sides instead of 12
PREVIEW_SECONDS = 0.05  # frames slower than this (< 20 per second) during a run, GUI-bound: line preview
COLOR_LABELS = {"fiber": "fiber", "orientation": "orientation", "overlap": "overlap", "force": "force",
                "radius": "radius"}


class FiberView(QtWidgets.QWidget):
    """Controls row (colour, display, tubes/balls, camera) above the interactor."""

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        from pyvistaqt import QtInteractor

        from fiberstudio.scene import COLOR_MODES, DISPLAY_MODES

        self.setObjectName("fiberView")
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(2)
        bar = QtWidgets.QHBoxLayout()
        bar.setContentsMargins(4, 2, 4, 0)
        bar.setSpacing(4)

        bar.addWidget(QtWidgets.QLabel("Colour"))
        self.color_combo = QtWidgets.QComboBox()
        self.color_combo.setObjectName("colorCombo")
        self.color_combo.addItems([COLOR_LABELS.get(c, c) for c in COLOR_MODES])
        self.color_combo.setToolTip("Colour by fiber, local orientation (|x| red, |y| green, |z| blue), "
                                    "largest overlap, force or radius")
        bar.addWidget(self.color_combo)
        bar.addSpacing(6)
        bar.addWidget(QtWidgets.QLabel("Display"))
        self.mode_combo = QtWidgets.QComboBox()
        self.mode_combo.setObjectName("modeCombo")
        self.mode_combo.addItems(list(DISPLAY_MODES))
        self.mode_combo.setToolTip("unwrapped: the chains as stored (continuous, may leave the window); "
                                   "wrapped: cut at the window faces and shifted inside")
        bar.addWidget(self.mode_combo)
        bar.addSpacing(6)
        self.draw_combo = QtWidgets.QComboBox()
        self.draw_combo.setObjectName("drawCombo")
        self.draw_combo.addItems(["tubes", "balls"])
        self.draw_combo.setToolTip("Draw tubes around the centre lines, or the balls of the model")
        bar.addWidget(self.draw_combo)
        bar.addStretch(1)
        bar.addWidget(QtWidgets.QLabel("View"))
        self.camera_buttons: dict[str, QtWidgets.QToolButton] = {}
        for name, label in VIEW_NAMES:
            b = QtWidgets.QToolButton()
            b.setText(label)
            b.setObjectName(f"camera_{name}")
            b.setToolTip(f"Camera: {'isometric' if name == 'iso' else 'along ' + name}")
            b.clicked.connect(lambda _c=False, n=name: self.set_camera(n))
            bar.addWidget(b)
            self.camera_buttons[name] = b
        lay.addLayout(bar)

        self.plotter = QtInteractor(self, off_screen=False, auto_update=False, multi_samples=0)
        self.plotter.setObjectName("plotter")
        self.plotter.set_background("white", top="#dde4ec")
        try:
            self.plotter.add_axes(interactive=False, line_width=2, labels_off=False)
        except Exception:  # the orientation marker is a convenience
            pass
        lay.addWidget(self.plotter.interactor, 1)

        self.placeholder = self.plotter.add_text("", position="upper_left", font_size=10, color="#333333")

        from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper

        self.line_mapper = vtkPolyDataMapper()
        self.line_actor = vtkActor()
        self.line_actor.SetMapper(self.line_mapper)
        self.line_actor.GetProperty().SetLineWidth(3.0)
        self.line_actor.GetProperty().LightingOff()
        self.line_actor.SetVisibility(False)
        self.preview = False

        self.scene: Any = None
        self.gen = -1
        self._box: np.ndarray | None = None
        self.frame_times_full: deque = deque(maxlen=64)
        self.frame_times: deque = deque(maxlen=30)
        self.frames: deque = deque(maxlen=60)
        self.frame_count = 0
        self.live = False

        self.color_combo.currentTextChanged.connect(self._color_changed)
        self.mode_combo.currentTextChanged.connect(self._mode_changed)
        self.draw_combo.currentTextChanged.connect(self._draw_changed)

    # ----------------------------------------------------------------------------- state
    @property
    def color_by(self) -> str:
        return self.color_combo.currentText()

    @property
    def mode(self) -> str:
        return self.mode_combo.currentText()

    @property
    def balls(self) -> bool:
        return self.draw_combo.currentText() == "balls"

    def set_message(self, text: str, render: bool = True) -> None:
        try:
            self.placeholder.SetText(2, text)  # upper left corner
        except Exception:
            pass
        if render:
            self.render()

    def set_system(self, snap: Any) -> None:
        """Build a new scene for the system of a snapshot (arrays from the snapshot, topology from the system)."""
        from engine.system import FiberSystem
        from fiberstudio.scene import Scene

        s = snap.packer.system
        system = FiberSystem(snap.x, snap.r, s.mu, s.offsets, s.box, s.mu0, s.d_orig, s.a_orig)
        if self.scene is not None:
            for a in (self.scene.actor, self.scene.outline_actor, self.scene.scalar_bar):
                self.plotter.remove_actor(a, render=False)
        # fewer tube sides for big systems: a third fewer triangles per frame, the same look at that density
        sides = 12 if system.n_balls <= LIVE_SIDES_BALLS else 8
        self.scene = Scene(system, color_by=self.color_by, mode=self.mode, balls=self.balls,
                           overlap=snap.overlap, force=snap.force, n_sides=sides)
        self.scene.add_to(self.plotter)
        self.plotter.add_actor(self.line_actor, reset_camera=False, name="fiberstudio-preview", render=False)
        self._set_preview(False)
        self.gen = snap.gen
        box = np.asarray(s.box, dtype=np.float64)
        if self._box is None or not np.array_equal(box, self._box):
            self._box = box.copy()
            self.set_camera("iso", render=False)
        self.set_message("")

    def update_snapshot(self, snap: Any) -> None:
        if self.scene is None or snap.gen != self.gen:
            self.set_system(snap)
        else:
            self.scene.update(snap.x, r=snap.r, overlap=snap.overlap, force=snap.force)
        self.render()

    def set_live(self, live: bool) -> None:
        """A run started (True) or stopped (False); full detail comes back when it stops."""
        self.live = live
        if not live and self.preview:
            self._set_preview(False)
            self.render()

    def note_frame(self, seq: int) -> None:
        """A frame of snapshot ``seq`` was drawn while a run goes on.

        If, over the last second, fewer than 20 frames were drawn while the worker published clearly more
        snapshots than that (so the GUI, not the packing, is the bottleneck), the live view switches to the
        centre lines (same colours) until the run stops. On a GPU the tubes of 20,000 balls render in a few
        ms and this never triggers; with software OpenGL (Mesa llvmpipe under Xvfb) it does.
        """
        if self.scene is None or not self.live or self.preview:
            return
        now = time.perf_counter()
        fr = self.frame_times_full
        fr.append((now, seq))
        while len(fr) > 2 and now - fr[0][0] > 1.0:
            fr.popleft()
        if len(fr) < 4 or now - fr[0][0] < 0.6:
            return
        dt = now - fr[0][0]
        fps = (len(fr) - 1) / dt
        published = (fr[-1][1] - fr[0][1]) / dt
        if fps < 1.0 / PREVIEW_SECONDS and published > 1.25 * fps:
            self._set_preview(True)

    def _set_preview(self, on: bool) -> None:
        """Swap the tube/ball actor for a centre-line actor on the same live polylines and colours."""
        sc = self.scene
        self.preview = on
        self.frame_times_full.clear()
        if sc is None:
            return
        if on:
            m = self.line_mapper
            m.SetInputData(sc.lines)
            src = sc.tube_mapper
            m.SetLookupTable(src.GetLookupTable())
            m.SetScalarVisibility(src.GetScalarVisibility())
            m.SetScalarMode(src.GetScalarMode())
            m.SelectColorArray(src.GetArrayName())
            m.SetColorMode(src.GetColorMode())
            m.SetUseLookupTableScalarRange(src.GetUseLookupTableScalarRange())
            m.Modified()
            sc.actor.SetVisibility(False)
            self.line_actor.SetVisibility(True)
            self.set_message("live preview: centre lines (full detail when paused)")
        else:
            sc.actor.SetVisibility(True)
            self.line_actor.SetVisibility(False)
            self.set_message("", render=False)

    def render(self) -> None:
        if getattr(self.plotter, "_closed", False):
            return
        t0 = time.perf_counter()
        self.plotter.render()
        now = time.perf_counter()
        self.frame_times.append(now - t0)
        self.frames.append(now)
        self.frame_count += 1

    def fps(self) -> float:
        if len(self.frames) < 2:
            return 0.0
        now = time.perf_counter()
        recent = [t for t in self.frames if now - t < 1.5]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / (recent[-1] - recent[0]) if recent[-1] > recent[0] else 0.0

    # ---------------------------------------------------------------------------- controls
    def set_camera(self, name: str, render: bool = True) -> None:
        from fiberstudio.render import setup_camera

        if self.scene is None:
            return
        setup_camera(self.plotter, self.scene, name)
        self.plotter.camera.Zoom(1.25 if name == "iso" else 1.1)  # the window fills the view; chains may stick out
        if render:
            self.render()

    def _refresh(self) -> None:
        if self.preview:
            self._set_preview(True)
        self.render()

    def _color_changed(self, name: str) -> None:
        if self.scene is not None:
            self.scene.set_color_by(name)
            self._refresh()

    def _mode_changed(self, name: str) -> None:
        if self.scene is not None:
            self.scene.set_mode(name)
            self._refresh()

    def _draw_changed(self, _name: str) -> None:
        if self.scene is not None:
            self.scene.set_balls(self.balls)
            self._refresh()

    def points(self) -> np.ndarray | None:
        """The centres now shown (a copy), for checks."""
        return None if self.scene is None else np.array(self.scene.x, copy=True)

    def image(self) -> np.ndarray:
        """The view as an (h, w, 3) uint8 array."""
        img = self.plotter.screenshot(return_img=True)
        return np.ascontiguousarray(np.asarray(img)[..., :3], dtype=np.uint8)

    def save_png(self, path: str) -> None:
        from fiberstudio.render import write_png

        write_png(self.image(), path)

    def close_view(self) -> None:
        try:
            self.plotter.close()
        except Exception:
            pass
