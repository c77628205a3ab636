"""The Fiber Studio main window: a composition of the actions, the panels, the view and the frame timer.

Layout: the parameter panel on the left (a dock), the 3D view above the two live plots in the middle, the
packing actions in a tool bar, the live numbers in the status bar. All engine work runs on the
:class:`fiberstudio.gui.worker.PackWorker` thread; a timer (40 ms, 2 ms during runs) drains its typed events
(`fiberstudio.gui.events`) into the :class:`fiberstudio.gui.model.AppModel`, carries out the effects the model
returns (`fiberstudio.gui.effects`), and copies the worker's newest snapshot into the scene, the plots (at most
every 0.5 s while running) and the status bar. The widgets are built by `fiberstudio.gui.actions` (tool bar and
menus) and `fiberstudio.gui.panels`; the frame clock and the settings of a run are `fiberstudio.gui.pacing`'s.

Object names used by the tests: ``generateButton`` (in the panel), tool bar actions ``action_generate``,
``action_step``, ``action_stepn``, ``action_run``, ``action_pause``, ``action_endstep``, ``action_reset``
(their buttons are ``button_<name>``), ``stepNSpin``, the status labels ``status_step``, ``status_force``,
``status_overlap``, ``status_vf``, ``status_state``, ``status_rate``; the export actions ``export_<kind>``
with kind in state, vtp, stl, ply, tiff, vti, png, report, history.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6 import QtCore, QtGui, QtWidgets

from fiberstudio.gui import effects as fx
from fiberstudio.gui.actions import ActionBar
from fiberstudio.gui.events import Command, WorkerEvent
from fiberstudio.gui.files import FileActions
from fiberstudio.gui.gallerydialog import GalleryRunner
from fiberstudio.gui.model import AppModel, live_keys
from fiberstudio.gui.pacing import FrameClock, RunSettings
from fiberstudio.gui.panels import StatusPanel, central_splitter, error_dialog, grab_with_view, param_dock
from fiberstudio.gui.params import ParamPanel
from fiberstudio.gui.plots import PlotPanel
from fiberstudio.gui.recorder import Recorder
from fiberstudio.gui.stepdock import StepDock
from fiberstudio.gui.view import FiberView
from fiberstudio.gui.worker import PackWorker

__all__ = ["MainWindow"]

# The GUI timer polls the worker's events and snapshots. Qt restarts an overdue repeating timer a whole
# interval after the late callback, so a 40 ms timer with 45 ms frames gives one frame every 85 ms (12 per
# second). While a run goes on it therefore polls every RUN_POLL_MS and draws a new snapshot as soon as
# MIN_FRAME_SECONDS have passed since the last frame began (at most about 28 frames per second, the rest of
# the time goes to the packing) and MIN_IDLE_SECONDS since it ended: a slow frame is not followed at once by
# the next one, so the event loop serves input and other timers in between. Otherwise it polls every FRAME_MS.
# (With a 12 ms idle gap and a 5 ms poll, frames costing 30 ms came every 47 ms, 20 a second at 20,000 balls;
# with 6 and 2 ms, every 37-41 ms. 6 ms still serves a pass of input and due timers between frames.)
FRAME_MS = 40
RUN_POLL_MS = 2
MIN_FRAME_SECONDS = 0.035
MIN_IDLE_SECONDS = 0.006
# While a run goes on, Python's thread switch interval (5 ms by default). VTK lets go of the GIL inside its
# calls and takes it back for each return and callback; with the worker running Python between its kernels,
# every take-back could wait a whole interval, and a frame makes dozens: 90-150 ms renders were seen.
RUN_SWITCH_INTERVAL = 0.0005
PAUSE_QUIET_SECONDS = 0.5  # the longest the live view holds its frames after a Pause, waiting for the stop
PLOT_SECONDS = 0.5  # the curves are redrawn at most this often while a run goes on
STATUS_SECONDS = 0.25  # and the status bar
DEFAULT_SIZE = (1280, 800)
# imported on the GUI thread before the worker starts (see MainWindow.__init__)
_WORKER_MODULES = ("engine.packer", "engine.randomwalk", "engine.estimators", "engine.report", "fiberstudio.scene",
                   "fiberstudio.tubes", "fiberstudio.warmup", "scipy.spatial")


def _model_field(name: str, doc: str) -> property:
    """A window attribute that is the model's (kept for the callers of the window's old attributes)."""
    return property(lambda self: getattr(self.model, name), lambda self, v: setattr(self.model, name, v), doc=doc)


class MainWindow(QtWidgets.QMainWindow):
    """The app window. ``MainWindow(warmup=True)``; call :meth:`shutdown` (or close it) when done."""

    source = _model_field("source", "Where the parameters came from (title and tool bar).")
    last_error = _model_field("last_error", "The text of the last error dialog.")
    _snap = _model_field("snap", "The snapshot on screen.")
    _running = _model_field("running", "A run goes on (or was asked for).")

    def __init__(self, *, warmup: bool = True, chunk_seconds: float = 0.02) -> None:
        super().__init__()
        self.setObjectName("mainWindow")
        self.resize(*DEFAULT_SIZE)
        self.worker = PackWorker(chunk_seconds=chunk_seconds)
        self.model = AppModel()
        self.files = FileActions(self)
        self.clock = FrameClock()
        self.settings = RunSettings()
        self.discard_on_close = False  # close without offering to save (SIGTERM)
        self.dialogs: list[QtWidgets.QMessageBox] = []
        self._closing = False
        self._closed = False
        self._build()
        # what the warm-up needs is imported here, before the window shows: a first import on the worker
        # thread would hold the GIL through the module's initialisation (scipy.spatial: about 0.2 s)
        for name in _WORKER_MODULES:
            importlib.import_module(name)
        # and numba's machinery starts here too: the first kernel loaded from its cache, whichever, takes
        # 0.3-0.5 s with the GIL held for up to 0.2 s at a time; this one is serial and scalar
        from engine.forces import friction

        friction(0.5, 0.1, 0.2)
        self.worker.start(warmup=warmup)
        if warmup:  # the warm-up runs Python between kernel loads, like a run
            self.settings.share_gil(True, RUN_SWITCH_INTERVAL)
            self.settings.pause_gc()
        else:
            self.settings.settle_gc()
        self.view.set_message("Warming up the packing kernels…")
        self.show_message("warming up the packing kernels…")
        self.timer = QtCore.QTimer(self)
        self.timer.setObjectName("frameTimer")
        self.timer.timeout.connect(self._tick)
        self.timer.start(FRAME_MS)
        self.model.saved_config = self.panel.config()
        self._update_actions()
        self.refresh_title()

    def _build(self) -> None:
        self.panel = ParamPanel()
        self.param_dock = param_dock(self, self.panel)
        self.panel.preset_combo.activated.connect(self._preset_combo)
        self.panel.generate_button.clicked.connect(self.generate)
        self.panel.changed.connect(self._params_changed)
        self.view = FiberView()
        self.recorder = Recorder(self)  # View > Record: the view's frames to a movie (fiberstudio.gui.recorder)
        self.galleries = GalleryRunner(self)  # File > Gallery of runs (fiberstudio.gui.gallerydialog)
        self.plots = PlotPanel()
        self.plots.forces.before_save = self.plots.estimators.before_save = self._flush_plots
        self.setCentralWidget(central_splitter(self.view, self.plots))
        self.step_dock = StepDock(self)  # forces, overlaps, history, lesson captions (before the View menu)
        bar = self.action_bar = ActionBar(self)
        self.act, self.buttons, self.stepn_spin = bar.act, bar.buttons, bar.stepn_spin
        self.toolbar, self.source_label = bar.toolbar, bar.source_label
        self.export_actions, self.export_menu, self.preset_menu = bar.export_actions, bar.export_menu, bar.preset_menu
        self.status_panel = StatusPanel(self.statusBar())
        self.status_labels = self.status_panel.labels
        self.view.color_combo.currentTextChanged.connect(self._color_mode)
        # what the window does for each effect the model asks for (fiberstudio.gui.model)
        self._effects: dict[type, Callable[[Any], None]] = {
            fx.ShowMessage: lambda e: self.show_message(e.text, e.ms),
            fx.ShowDialog: lambda e: self.show_error(e.title, e.text),
            fx.MarkField: lambda e: self.panel.set_external_error(e.key, e.message),
            fx.ViewMessage: lambda e: self.view.set_message(e.text),
            fx.KernelsReady: self._kernels_ready, fx.SystemShown: self._system_shown, fx.RunActive: self._run_active,
            fx.Callback: lambda e: e.fn(e.result),
            fx.ShowOrientation: lambda e: self.panel.set_orientation_text(e.text),
            fx.ShowStructure: lambda e: self.panel.set_structure_text(e.text),
        }

    # -------------------------------------------------------------------------------------------- state
    @property
    def state_dirty(self) -> bool:
        """The shown packing state differs from the last one saved, opened or generated (step 0)."""
        return self.model.state_dirty

    @property
    def _gc_froze(self) -> bool:
        return self.settings.gc_froze

    def show_message(self, text: str, ms: int = fx.MESSAGE_MS) -> None:
        """A status bar message."""
        self.statusBar().showMessage(text, ms)

    def refresh_title(self) -> None:
        """The title and the tool bar's source label (a ``*`` for unsaved work)."""
        self.setWindowTitle(self.model.title)
        self.source_label.setText(self.model.source)
        self.step_dock.refresh()

    def _update_actions(self) -> None:
        self.action_bar.set_enabled(self.model.actions(self.worker.ready, self.panel.valid))
        self.panel.set_generate_allowed(True)

    def _update_status(self, snap: Any) -> None:
        self.status_panel.show(self.model.status_bar(snap, self.view.fps()))

    # -------------------------------------------------------------------------------------------- timer
    def _tick(self) -> None:
        if self._closed:
            return
        while True:
            try:
                ev = self.worker.events.get_nowait()
            except Exception:
                break
            try:
                self._event(ev)
            except Exception as e:  # never let a handler kill the timer
                self.show_error("Internal error", f"{type(e).__name__}: {e}")
        snap = self.worker.latest()
        now = time.perf_counter()
        self.model.note_rate(snap)
        clock = self.clock
        drew = False
        if clock.frame_due(snap, now, min_frame=MIN_FRAME_SECONDS, min_idle=MIN_IDLE_SECONDS,
                           pause_quiet=PAUSE_QUIET_SECONDS):
            self._draw(snap, now)
            drew = True
        elif self.view.render_pending:  # the first frame of a new scene, a tick after the scene was built
            self.view.render()
            clock.frame_end = time.perf_counter()
            drew = True
        # the curves are redrawn in a tick of their own, not straight after a frame (at most every PLOT_SECONDS
        # while a run goes on)
        if not drew and clock.plots_due(self.model.running, time.perf_counter(), PLOT_SECONDS):
            self._flush_plots()
        if not drew:  # Python's collection runs here, in the GUI thread (RunSettings.collect_in_gui_thread)
            self.settings.collect_due()

    def _draw(self, snap: Any, now: float) -> None:
        """Show a new snapshot: the scene, and (a few times a second while running) the status bar."""
        clock = self.clock
        clock.frame_start = now
        clock.snap_seq = snap.seq
        self.model.show(snap)
        if self.model.steps.frame is None or snap.running or snap.gen != self.view.gen:  # not while replaying
            self.view.update_snapshot(snap)
            self.step_dock.draw(snap)
        if snap.running:
            self.view.note_frame(snap.seq)
        if clock.status_due(snap, self.model.status, now, STATUS_SECONDS):
            clock.last_status = now
            self._update_status(snap)
            self.refresh_title()
        clock.plot_stale = True
        clock.frame_end = time.perf_counter()

    def _flush_plots(self) -> None:
        """Redraw the curves if a snapshot came since they were drawn (also before a plot is saved)."""
        if self.clock.plot_stale and self._snap is not None:
            self._update_plots(self._snap)
            self.clock.last_plot = time.perf_counter()
            self.clock.plot_stale = False

    def _update_plots(self, snap: Any) -> None:
        self.plots.show_snapshot(snap, self.model.generated_cfg)

    # ------------------------------------------------------------------------------------------- events
    def _event(self, ev: WorkerEvent) -> None:
        """One worker event: the model's new state, then the effects it asks for on the widgets."""
        for effect in self.model.apply(ev):
            self._effects[type(effect)](effect)
        self._update_actions()
        self.refresh_title()

    def _kernels_ready(self, e: fx.KernelsReady) -> None:
        if e.restore_switch_interval:
            self.settings.share_gil(False, RUN_SWITCH_INTERVAL)
        self.settings.settle_gc()

    def _system_shown(self, e: fx.SystemShown) -> None:
        if e.fill_panel:
            self._fill_panel(e.config)
        self.panel.set_reference(e.config)
        self.plots.clear()
        self._sync_params()

    def _run_active(self, e: fx.RunActive) -> None:
        self.clock.pause_asked = None
        self.timer.setInterval(RUN_POLL_MS if e.on else FRAME_MS)
        self.settings.run(e.on, RUN_SWITCH_INTERVAL)
        self.view.set_live(e.on)

    def _color_mode(self, name: str) -> None:
        """The per-ball overlap is computed by the worker, and only while it is shown."""
        want = name == "overlap"
        if want != self.worker.want_overlap:
            self.worker.want_overlap = want
            if want and self.model.has_system:
                self.worker.submit(Command.REFRESH)

    # ---------------------------------------------------------------------------------------- parameters
    def _params_changed(self) -> None:
        self.model.params_edited(self.panel.config())
        self._sync_params()
        self._update_actions()
        self.refresh_title()

    def _sync_params(self) -> None:
        """Send changed packing (and estimator) values to the packer; they act from the next step."""
        if not self.model.has_system:
            return
        errors = self.panel.errors()
        packing, other = self.model.live_changes(
            {key: self.panel.rows[key].value() for key in live_keys() if key not in errors})
        if packing:
            self.worker.submit(Command.SET_PARAMS, packing)
        if other:
            self.worker.submit(Command.SET_CONFIG, other)

    def _fill_panel(self, cfg: Any) -> None:
        """The panel shows ``cfg``, as opened (so: unchanged)."""
        self.panel.set_config(cfg)
        self.model.config_shown(cfg)

    def _preset_combo(self, index: int) -> None:
        if index > 0:
            self.load_preset(self.panel.preset_combo.itemText(index))

    # the File, Presets and Export menus' work (fiberstudio.gui.files)
    def load_preset(self, name: str) -> None:
        self.files.load_preset(name)

    def load_config(self, path: str | Path) -> bool:
        return self.files.load_config(path)

    def save_config(self, path: str | Path) -> bool:
        return self.files.save_config(path)

    def open_state(self, path: str | Path) -> None:
        self.worker.submit(Command.LOAD, str(path))

    def open_path(self, path: str | Path) -> None:
        self.files.open_path(path)

    def open_dialog(self) -> None:
        self.files.open_dialog()

    def save_config_dialog(self) -> None:
        self.files.save_config_dialog()

    def export_dialog(self, kind: str) -> None:
        self.files.export_dialog(kind)

    def export(self, kind: str, path: str | Path, on_done: Callable[[Any], None] | None = None) -> None:
        """Write one export; the work runs on the worker thread with the CLI's functions."""
        self.files.export(kind, path, on_done)

    # ------------------------------------------------------------------------------------------- packing
    def generate(self) -> None:
        cfg = self.panel.config()
        if cfg is None:
            self.show_message("fix the marked fields first")
            return
        self.worker.pause()
        self.worker.submit(Command.GENERATE, cfg)
        self.model.generating(cfg)
        self.show_message("generating…")

    def step(self) -> None:
        if self.act["step"].isEnabled():
            self.worker.submit(Command.RUN, 1)

    def step_n(self) -> None:
        if self.act["stepn"].isEnabled():
            self.worker.submit(Command.RUN, int(self.stepn_spin.value()))

    def run(self) -> None:
        if self.act["run"].isEnabled():
            self.queue_run()

    def queue_run(self) -> None:
        """Start a run after whatever is queued (used by ``--run``: after the first Generate)."""
        self.worker.submit(Command.RUN)
        self.model.request_run()
        self._update_actions()

    def pause(self) -> None:
        self.worker.pause()
        # no live frames until the worker has stopped (at most PAUSE_QUIET_SECONDS): the renderer's threads
        # would otherwise share the cores with the step that has to finish first
        self.clock.pause_asked = time.perf_counter()

    def toggle_run(self) -> None:
        if self.model.running:
            self.pause()
        else:
            self.run()

    def end_step(self) -> None:
        self.worker.pause()
        self.worker.submit(Command.END_STEP)

    def reset(self) -> None:
        self.worker.pause()
        self.worker.submit(Command.RESET)

    def call_in_worker(self, fn: Callable[[Any], Any], on_done: Callable[[Any], None] | None = None,
                       title: str = "Failed") -> str:
        """Run ``fn(packer)`` on the worker thread; ``on_done(result)`` on this one when it returned."""
        tag = self.model.new_call(on_done, title)
        self.worker.submit(Command.CALL, fn, tag=tag, title=title)
        return tag

    # ---------------------------------------------------------------------------------------- dialogs
    def show_error(self, title: str, text: str) -> QtWidgets.QMessageBox:
        """A non-blocking error dialog (the app goes on; the window stays usable behind it)."""
        self.model.last_error = text
        box = error_dialog(self, title, text, self.dialogs)
        self.show_message(f"{title}: {text.splitlines()[0]}", 8000)
        return box

    def refresh_actions(self) -> None:
        """Enable the actions as the model says (after a change made outside a worker event)."""
        self._update_actions()

    # ---------------------------------------------------------------------------------------- recording
    def record_dialog(self) -> None:
        """View > Record…: ask for a .mp4 or .gif, then record the 3D view."""
        self.recorder.dialog()

    def start_recording(self, path: str | Path) -> bool:
        """Record the 3D view to ``path`` (a frame after each render that changed it); False after an error."""
        return self.recorder.start(path)

    def stop_recording(self) -> Path | None:
        """View > Stop recording: complete the movie; its path (None if it could not be written)."""
        return self.recorder.stop()

    def grab_window(self) -> QtGui.QImage:
        """A picture of the whole window, the 3D view included (`fiberstudio.gui.panels.grab_with_view`)."""
        return grab_with_view(self, self.view)

    # ---------------------------------------------------------------------------------------- closing
    def closeEvent(self, event: QtGui.QCloseEvent) -> None:  # noqa: N802
        what = None if (self._closing or self.discard_on_close) else self.model.unsaved()
        if what is not None and self.files.offer_save(what, self._close_now):
            event.ignore()
            return
        self.shutdown()
        event.accept()

    def _close_now(self) -> None:
        self._closing = True
        QtCore.QTimer.singleShot(0, self.close)

    def shutdown(self) -> None:
        """Stop the worker (joining it) and release the 3D view; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self.timer.stop()
        self.settings.release()
        self.worker.pause()
        self.worker.shutdown(timeout=10.0)
        self.recorder.stop()  # a recording going on is completed, not lost
        self.galleries.stop()
        for b in list(self.dialogs):
            b.close()
        self.view.close_view()
