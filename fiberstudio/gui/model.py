"""What the window shows and what is pending, without Qt: :class:`AppModel`, the reducer of worker events.

The window (`fiberstudio.gui.window`) owns the widgets; this module owns the state behind them:

* where the parameters came from (``source``, ``config_path``, ``state_path``), whether they changed since
  (``config_dirty``), and the live parameters the packer has been given (``applied``);
* the system shown: whether there is one, its snapshot on screen (``snap``), the state last saved, opened or
  generated (``clean``: what "unsaved" is measured against), whether its end step was applied;
* the run: going on or not (``running``, from the click on Run until the worker says it stopped), its kind,
  the steps per second of the last run (``rate``) and the status word in the status bar;
* what is pending: the ``Command.CALL`` s waiting for their results (``calls``), the last error shown.

:meth:`AppModel.apply` reduces one worker event (`fiberstudio.gui.events`) to the model's new state and a
list of *effects* (`fiberstudio.gui.effects`: ``ShowMessage``, ``ShowDialog``, ``MarkField``, ...), small
frozen dataclasses that the window carries out on its widgets. One handler per event type; none reads message
text. :func:`status_texts` formats the status bar from a snapshot, :func:`action_states` decides which actions
are enabled. All of it is tested without Qt (``tests/gui/test_gui_model.py``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fiberstudio.gui.effects import (
    Callback,
    Effect,
    KernelsReady,
    MarkField,
    RunActive,
    ShowDialog,
    ShowMessage,
    ShowOrientation,
    ShowStructure,
    SystemShown,
    ViewMessage,
)
from fiberstudio.gui.events import (
    CommandError,
    Done,
    FailureKind,
    Finished,
    Generated,
    Loaded,
    NewSystem,
    ParamsApplied,
    Ready,
    Reset,
    RunKind,
    RunStarted,
    RunStopped,
    StopReason,
    WorkerEvent,
)
from fiberstudio.gui.stepview import StepView

__all__ = ["STATUS_COLORS", "AppModel", "OrientationTensors", "PendingCall", "StatusTexts", "action_states",
           "display_status", "inactive_keys", "live_keys", "not_converged_text", "numerical_error_text",
           "orientation_text", "overlap_text", "status_texts"]

STATUS_COLORS = {"running": "#1565c0", "paused": "#555", "generated": "#555", "converged": "#2e7d32",
                 "not_converged": "#c62828", "overlap_too_large": "#c62828", "numerical_error": "#c62828",
                 "random_walk": "#555"}


@dataclass
class PendingCall:
    """A ``Command.CALL`` waiting for its result."""

    on_done: Callable[[Any], None] | None
    title: str


# --------------------------------------------------------------------------------------------- status bar
@dataclass(frozen=True)
class StatusTexts:
    """The status bar: ``text[key]`` for each label ``status_<key>``, the tool tips that change, the state's
    colour."""

    text: Mapping[str, str]
    tips: Mapping[str, str]
    state_color: str


def _fmt(v: float | None, spec: str = ".4g") -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def display_status(snap: Any) -> str:
    """The status word shown: the engine's status, except "paused" / "generated" for a run not going on."""
    if snap.running:
        return "running"
    if snap.status == "running":
        return "paused" if snap.step > 0 else "generated"
    return snap.status


def status_texts(snap: Any, rate: float, fps: float) -> StatusTexts:
    """The status bar's texts for a snapshot.

    Parameters
    ----------
    snap : fiberstudio.gui.worker.Snapshot
    rate : float
        Steps per second to show (the run's; 0: unknown).
    fps : float
        Frames per second of the 3D view (shown while running).
    """
    vf = snap.volume_fraction
    st = display_status(snap)
    done = [n for n, _s, _k, _o in snap.rounds]
    text = {
        "step": f"step {snap.step}",
        "force": f"force {_fmt(snap.total)} (stop {_fmt(snap.stop_limit, '.3g')})",
        "overlap": f"overlap {_fmt(snap.max_overlap)}",
        "vf": f"vf {_fmt(vf * 100 if math.isfinite(vf) else math.nan, '.2f')} %",
        "state": st,
        "round": (f"{snap.schedule}: {snap.round_name}" if snap.round_name else
                  f"{snap.schedule}: {done[-1]} (ended)" if done else f"{snap.schedule}"),
        "rate": f"{rate:.1f} steps/s" if rate else "– steps/s",
        "size": (f"{snap.n_balls} balls · {fps:.0f} fps" if snap.running
                 else f"{snap.n_balls} balls, {snap.n_fibers} fibers"),
    }
    tips = {
        "state": f"Status of the packing: {st} (engine status {snap.status!r})",
        "round": "Schedule " + snap.schedule + (": " + ", ".join(
            f"{n} from step {s} for {k} steps ({o})" for n, s, k, o in snap.rounds) if snap.rounds else ""),
    }
    return StatusTexts(text, tips, STATUS_COLORS.get(st, "#333"))


# ----------------------------------------------------------------------------------------------- dialogs
def not_converged_text(max_steps: Any, step: int, warning: str = "", advice: str = "") -> str:
    """The "Not converged" dialog: more steps, or (``warning``: a request no hardcore packing holds) fewer fibers;
    ``advice`` (`engine.report.related_path_warning`) is added to the first."""
    head = f"The packing did not converge within packing.max_steps = {max_steps} steps (step {step}).\n\n"
    if warning:
        return (head + warning[0].upper() + warning[1:] + ". More steps will not help: lower the volume fraction "
                "(or the fiber count) and Generate again, or apply the End step anyway (the status stays "
                "not_converged). Nothing is lost.")
    note = f"\n\nNote: {advice}." if advice else ""
    return (head + "Raise packing.max_steps and press Run to go on, or apply the End step anyway "
            "(the status stays not_converged). Nothing is lost." + note)


def numerical_error_text(failure: FailureKind | None, step: int, detail: str) -> str:
    """The "Numerical error" dialog: the engine's reason when the list could not hold the centres (or it is
    not a NaN), the NaN advice when a step gave non-finite values."""
    if failure is FailureKind.NONFINITE:
        return ("A step produced NaN or infinite values and was undone; the packing stopped. Try a "
                "smaller packing.max_step.")
    return (f"The packing stopped at step {step}: {detail}. The last step's centres are kept; "
            "Reset, change the parameters, and run again.")


def overlap_text(limit: float) -> str:
    return (f"The packing converged, but the largest overlap is not below packing.max_overlap × "
            f"r_min = {limit:.4g}; status overlap_too_large. "
            "The end step was not applied. You can step on or change the packing parameters.")


# ---------------------------------------------------------------------------------------------- the model
# ------------------------------------------------------------------------------------- orientation tensors
#: keys that do not apply while another is given: beta and the axis while orientation.tensor is (Config refuses both)
INACTIVE_WHEN = {"orientation.tensor": ("orientation.beta", "orientation.axis")}


def inactive_keys(values: Mapping[str, Any]) -> set[str]:
    """The keys that do not apply given the panel's ``values`` (key -> value; None or missing: not given): the
    panel greys them out and leaves them out of the configuration."""
    out: set[str] = set()
    for key, others in INACTIVE_WHEN.items():
        if values.get(key) is not None:
            out.update(others)
    return out


@dataclass(frozen=True)
class OrientationTensors:
    """The orientation tensor a packing was asked for and the one it reached (3 x 3 tuples)."""

    target: tuple
    achieved: tuple

    @property
    def difference(self) -> float:
        """The largest entry of ``|achieved - target|``."""
        return max(abs(a - t) for ra, rt in zip(self.achieved, self.target) for a, t in zip(ra, rt))

    def html(self) -> str:
        """The panel's display: two 3 x 3 tables side by side, then the largest difference of an entry."""

        def cells(r: tuple[float, ...]) -> str:
            return "".join(f"<td align='right'>{v:.3f}</td>" for v in r)

        head = "<tr><th colspan='3'>target</th><th></th><th colspan='3'>achieved</th></tr>"
        body = "".join(f"<tr>{cells(rt)}<td>&nbsp;&nbsp;</td>{cells(ra)}</tr>" for rt, ra in zip(self.target,
                                                                                               self.achieved))
        return (f"<table cellspacing='2'>{head}{body}</table>"
                f"max |achieved - target| {self.difference:.3f} (the fibers' chords, after the packing)")


def _rows(t: Any) -> tuple[tuple[float, ...], ...]:
    rows = tuple(tuple(float(v) for v in r) for r in t)
    if len(rows) != 3 or any(len(r) != 3 for r in rows):
        raise ValueError(f"an orientation tensor is 3 x 3, got {rows!r}")
    return rows


def orientation_text(target: Any, achieved: Any) -> str:
    """The panel's display of the target against the achieved orientation tensor (HTML: two 3 x 3 tables side by
    side, then the largest difference of an entry: :meth:`OrientationTensors.html`)."""
    return OrientationTensors(_rows(target), _rows(achieved)).html()


@functools.lru_cache(maxsize=1)
def live_keys() -> tuple[str, ...]:
    """Keys that act on a running packer (no new random walk needed)."""
    from engine.config import SCHEMA

    return tuple(f.key for f in SCHEMA if not f.shapes_fibers and f.group in ("packing", "estimators"))


def action_states(*, ready: bool, has_system: bool, running: bool, run_kind: RunKind, end_done: bool,
                  panel_valid: bool, recording: bool = False) -> dict[str, bool]:
    """Which actions are enabled (the keys of ``MainWindow.act``, ``exports`` for the export menu)."""
    ok = has_system and ready and not running
    steps_ok = has_system and ready and not end_done and not (running and run_kind == RunKind.RUN)
    return {"step": steps_ok, "stepn": steps_ok,  # during Step N, more steps add to it
            "run": ok and not end_done, "pause": running, "runpause": running or (ok and not end_done),
            "endstep": has_system and not end_done, "reset": has_system, "generate": panel_valid,
            "exports": has_system, "savestate": has_system, "saveconfig": panel_valid,
            "record": has_system and not recording, "stoprecord": recording}


@dataclass
class AppModel:
    """The window's state (see the module's docstring); :meth:`apply` reduces the worker's events."""

    source: str = "defaults"
    config_path: Path | None = None
    state_path: Path | None = None
    config_dirty: bool = False
    saved_config: Any = None  #: the configuration last opened, saved or chosen as a preset
    applied: dict[str, Any] = field(default_factory=dict)  #: live key -> the value the packer has
    generated_cfg: Any = None  #: the configuration of the system shown (as the worker made it)
    clean: tuple | None = None  #: (gen, step, end step done) of the last saved / reproducible state
    snap: Any = None  #: the snapshot on screen
    has_system: bool = False
    running: bool = False
    run_kind: RunKind = RunKind.NONE
    end_done: bool = False
    status: str = ""  #: the status word shown
    rate: float = 0.0  #: steps per second of the last run
    calls: dict[str, PendingCall] = field(default_factory=dict)
    call_id: int = 0
    last_error: str | None = None
    steps: StepView = field(default_factory=StepView)  #: the step-by-step mode (`fiberstudio.gui.stepview`)
    orientation: OrientationTensors | None = None  #: the target and achieved tensors of the packing shown
    structure: str = ""  #: what the packing shown kept of its random walk's structure (``Finished.structure``)
    recording: Path | None = None  #: the movie the 3D view is recorded to (`fiberstudio.gui.recorder`)
    frames_recorded: int = 0  #: frames of it so far

    # ------------------------------------------------------------------------------------ derived state
    @property
    def state_dirty(self) -> bool:
        """The shown packing state differs from the last one saved, opened or generated (step 0)."""
        snap = self.snap
        return snap is not None and self.has_system and snap.key != self.clean

    @property
    def title(self) -> str:
        star = "*" if (self.state_dirty or self.config_dirty) else ""
        return f"Fiber Studio — {self.source}{star}"

    def unsaved(self) -> str | None:
        """What closing would lose: "packing state", "configuration" or None."""
        if not (self.state_dirty or self.config_dirty):
            return None
        return "packing state" if self.state_dirty and self.has_system else "configuration"

    def actions(self, ready: bool, panel_valid: bool) -> dict[str, bool]:
        return action_states(ready=ready, has_system=self.has_system, running=self.running,
                             run_kind=self.run_kind, end_done=self.end_done, panel_valid=panel_valid,
                             recording=self.recording is not None)

    # --------------------------------------------------------------------------- what the window reports
    def show(self, snap: Any) -> None:
        """``snap`` is now on screen."""
        self.snap = snap

    def note_rate(self, snap: Any) -> None:
        """The run's rate (the snapshot that ends a run carries it too), kept for the paused status bar."""
        if snap is not None and snap.steps_per_second > 0:
            self.rate = snap.steps_per_second

    def status_bar(self, snap: Any, fps: float) -> StatusTexts:
        """The status bar for ``snap`` (which becomes the status word shown; the rate is :meth:`note_rate`'s)."""
        texts = status_texts(snap, self.rate, fps)
        self.status = texts.text["state"]
        return texts

    def mark_clean(self) -> None:
        """The snapshot on screen was saved."""
        if self.snap is not None:
            self.clean = self.snap.key

    def request_run(self) -> None:
        """Run was asked for: running until the worker says otherwise."""
        self.running = True
        self.run_kind = RunKind.RUN

    def generating(self, cfg: Any) -> None:
        """Generate was asked for with ``cfg``: its live values are those the new packer gets."""
        self.applied = {key: cfg.get(key) for key in live_keys()}

    def config_shown(self, cfg: Any) -> None:
        """The panel now holds ``cfg`` as opened, saved or chosen (so: unchanged)."""
        self.saved_config = cfg
        self.config_dirty = False

    def preset_chosen(self, name: str, cfg: Any) -> None:
        self.steps.preset_chosen(name)  # a lesson's caption
        self.config_shown(cfg)
        self.source = name
        self.config_path = None

    def config_opened(self, path: str | Path, cfg: Any) -> None:
        self.steps.config_opened()
        self.config_shown(cfg)
        self.config_path = Path(path)
        self.source = self.config_path.name

    def config_saved(self, path: str | Path, cfg: Any) -> None:
        self.config_shown(cfg)
        self.config_path = Path(path)

    def config_fitted(self, path: str | Path, cfg: Any) -> None:
        """The panel holds ``cfg``, fitted to the centre lines ``path`` (File > Fit to centre lines…): not saved."""
        self.saved_config = None
        self.config_dirty = True
        self.config_path = None
        self.source = f"fit of {Path(path).name}"

    def state_saved(self, path: str | Path) -> None:
        """The snapshot on screen was saved to ``path``."""
        self.state_path = Path(path)
        self.mark_clean()

    def folder(self) -> Path:
        """Where file dialogs start: the folder of the state, else of the configuration, else the current one."""
        for p in (self.state_path, self.config_path):
            if p is not None:
                return p.parent
        return Path.cwd()

    def params_edited(self, cfg: Any) -> None:
        """The panel's values changed (``cfg`` None while a field is bad)."""
        self.config_dirty = True if cfg is None else (self.saved_config is None or cfg != self.saved_config)

    def live_changes(self, values: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        """The live values (key -> the panel's value, fields with errors left out) the packer does not have yet.

        Returns
        -------
        packing, other : dict
            ``{name: value}`` of changed ``packing.*`` keys (for ``Command.SET_PARAMS``) and ``{key: value}``
            of the others (``Command.SET_CONFIG``); both are recorded as applied.
        """
        from engine.config import check_key
        from engine.errors import ConfigError

        packing: dict[str, Any] = {}
        other: dict[str, Any] = {}
        for key, raw in values.items():
            try:
                v = check_key(key, raw)
            except ConfigError:
                continue
            if v != self.applied.get(key):
                self.applied[key] = v
                if key.startswith("packing."):
                    packing[key.split(".", 1)[1]] = v
                else:
                    other[key] = v
        return packing, other

    def recording_started(self, path: str | Path) -> None:
        """Record: the 3D view goes to the movie ``path`` from now on."""
        self.recording = Path(path)
        self.frames_recorded = 0

    def frame_recorded(self) -> None:
        """One more frame of the view was recorded."""
        self.frames_recorded += 1

    def recording_stopped(self) -> int:
        """Stop (or a failed frame): no more recording; the number of frames recorded."""
        n = self.frames_recorded
        self.recording = None
        self.frames_recorded = 0
        return n

    def new_call(self, on_done: Callable[[Any], None] | None, title: str) -> str:
        """A ``Command.CALL`` goes out: its tag."""
        self.call_id += 1
        tag = f"call{self.call_id}"
        self.calls[tag] = PendingCall(on_done, title)
        return tag

    # ---------------------------------------------------------------------------------- the worker's events
    def apply(self, event: WorkerEvent) -> list[Effect]:
        """The model after ``event``, and what the window has to do for it."""
        for cls in type(event).__mro__:
            handler = _HANDLERS.get(cls)
            if handler is not None:
                return handler(self, event)
        raise TypeError(f"no handler for the worker event {type(event).__name__}")

    def _on_ready(self, ev: Ready) -> list[Effect]:
        return [KernelsReady(restore_switch_interval=not self.running),
                ShowMessage(f"packing kernels ready ({ev.seconds:.1f} s)"),
                ViewMessage("" if self.has_system else "Press Generate (Ctrl+G)")]

    def _on_new_system(self, ev: NewSystem) -> list[Effect]:
        self.has_system = True
        self.steps.new_system(ev.n_balls, ev.n_fibers)
        self.running = False
        self.end_done = False
        cfg = ev.config
        self.generated_cfg = cfg
        self.rate = 0.0
        self.applied = {key: cfg.get(key) for key in live_keys()}
        self.clean = ev.key
        loaded = isinstance(ev, Loaded)
        if loaded:
            self.state_path = Path(ev.path)
            self.source = self.state_path.name
            msg = f"opened {ev.path}"
        elif isinstance(ev, Reset):
            msg = "reset to the generated state"
        else:
            seconds = ev.seconds if isinstance(ev, Generated) else 0.0
            msg = f"generated {ev.n_fibers} fibers, {ev.n_balls} balls in {seconds:.2f} s"
        out: list[Effect] = [SystemShown(cfg, fill_panel=loaded), ShowMessage(msg)]
        if self.orientation is not None:  # the tensors shown were another system's packing
            self.orientation = None
            out.append(ShowOrientation(None))
        if self.structure:  # and so was the structure kept
            self.structure = ""
            out.append(ShowStructure(None))
        return out

    def _on_run_started(self, ev: RunStarted) -> list[Effect]:
        self.running = True
        self.run_kind = ev.kind
        self.steps.run_started()
        return [RunActive(True)]

    def _on_run_stopped(self, ev: RunStopped) -> list[Effect]:
        self.running = False
        out: list[Effect] = [RunActive(False)]
        if ev.reason is StopReason.NOT_CONVERGED:
            out.append(ShowDialog("Not converged", not_converged_text(ev.max_steps, ev.step, ev.warning, ev.advice)))
        elif ev.reason is StopReason.NUMERICAL_ERROR:
            out.append(ShowDialog("Numerical error", numerical_error_text(ev.failure, ev.step, ev.detail)))
        elif ev.reason is StopReason.CONVERGED:
            out.append(ShowMessage(f"converged at step {ev.step}"))
        elif ev.reason is StopReason.PAUSED:
            out.append(ShowMessage(f"paused at step {ev.step}"))
        return out

    def _on_finished(self, ev: Finished) -> list[Effect]:
        self.end_done = ev.end_step_done
        out = self._finished_message(ev)
        if ev.orientation_target is not None and ev.orientation_final is not None:
            self.orientation = OrientationTensors(_rows(ev.orientation_target), _rows(ev.orientation_final))
            out.append(ShowOrientation(self.orientation.html()))
        if ev.structure or self.structure:
            self.structure = ev.structure
            out.append(ShowStructure(ev.structure or None))
        return out

    def _finished_message(self, ev: Finished) -> list[Effect]:
        if ev.status == "overlap_too_large":
            return [ShowDialog("Overlap too large", overlap_text(ev.max_overlap_limit))]
        if ev.status == "converged":
            return [ShowMessage(f"converged at step {ev.step}; end step applied")]
        if ev.end_step_done:
            return [ShowMessage(f"end step applied; status {ev.status}")]
        return [ShowMessage(f"status {ev.status} at step {ev.step}")]

    def _on_params_applied(self, ev: ParamsApplied) -> list[Effect]:
        vals = ", ".join(f"{key} = {v}" for key, v in ev.values.items())
        return [ShowMessage(f"{vals} — takes effect at step {ev.step + 1}", 4000)]

    def _on_done(self, ev: Done) -> list[Effect]:
        call = self.calls.pop(ev.tag, None)
        return [Callback(call.on_done, ev.result)] if call is not None and call.on_done is not None else []

    def _on_error(self, ev: CommandError) -> list[Effect]:
        if ev.tag:
            self.calls.pop(ev.tag, None)
        if ev.is_param_error:
            return [MarkField(ev.key, ev.message), ShowMessage("error: " + ev.message)]
        return [ShowDialog(ev.title or "Error", ev.message)]


_HANDLERS: dict[type, Callable[[AppModel, Any], list[Effect]]] = {
    Ready: AppModel._on_ready, NewSystem: AppModel._on_new_system, RunStarted: AppModel._on_run_started,
    RunStopped: AppModel._on_run_stopped, Finished: AppModel._on_finished,
    ParamsApplied: AppModel._on_params_applied, Done: AppModel._on_done, CommandError: AppModel._on_error,
}
