"""The desktop app's state model, events and worker without Qt widgets: no display, no QApplication.

`fiberstudio.gui.model.AppModel` reduces the worker's typed events (`fiberstudio.gui.events`) to its state and
the effects the window carries out; these tests feed it events and read the effects. The worker is run
headless on small systems (its events are typed; a failed step's kind comes from the engine's own failures).
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from fiberstudio.gui import effects as fx
from fiberstudio.gui.events import (
    Command,
    CommandError,
    Done,
    FailureKind,
    Generated,
    Loaded,
    ParamsApplied,
    Ready,
    Reset,
    RunKind,
    RunStarted,
    RunStopped,
    StopReason,
    WorkerEvent,
)
from fiberstudio.gui.model import AppModel, action_states, display_status, live_keys, status_texts
from fiberstudio.gui.pacing import FrameClock, RunSettings
from fiberstudio.gui.worker import PackWorker, classify_failure
from tests.gui.headless import Cfg, finished, new_system, snapshot
from tests.gui.headless import wait_events as _events
from tests.systems import poison, stretch_chain

ROOT = Path(__file__).resolve().parents[2]  # the headless `worker` fixture: tests/gui/conftest.py


def stopped(reason: StopReason, **over) -> RunStopped:
    kw = dict(reason=reason, status="running", step=7, kind=RunKind.RUN)
    kw.update(over)
    return RunStopped(**kw)


def dialogs(effects) -> list[fx.ShowDialog]:
    return [e for e in effects if isinstance(e, fx.ShowDialog)]


def messages(effects) -> list[fx.ShowMessage]:
    return [e for e in effects if isinstance(e, fx.ShowMessage)]


# ------------------------------------------------------------------------------------------------- events
def test_events_are_frozen_typed_dataclasses():
    ev = stopped(StopReason.NUMERICAL_ERROR, failure=FailureKind.DIVERGED, detail="x")
    assert isinstance(ev, WorkerEvent) and dataclasses.is_dataclass(ev)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ev.reason = StopReason.PAUSED  # type: ignore[misc]
    assert ev.name == "run_stopped" and ev.data["failure"] is FailureKind.DIVERGED
    assert StopReason("not_converged") is StopReason.NOT_CONVERGED and Command("run") is Command.RUN
    # every final status of the engine is a stop reason (the worker maps a run's end to one)
    from engine.status import FINAL

    assert all(StopReason(str(s)) for s in FINAL)
    assert new_system(Loaded, path="a.npz").key == (1, 0, False)


# -------------------------------------------------------------------------------------------------- model
def test_a_new_system_resets_the_run_state_and_is_the_clean_state():
    m = AppModel(running=True, end_done=True, rate=5.0)
    cfg = Cfg(**{"packing.rho": 0.3})
    out = m.apply(new_system(config=cfg, seconds=1.234))
    assert m.has_system and not m.running and not m.end_done and m.rate == 0.0
    assert m.applied["packing.rho"] == 0.3 and set(m.applied) == set(live_keys())
    assert out == [fx.SystemShown(cfg, fill_panel=False),
                   fx.ShowMessage("generated 100 fibers, 2100 balls in 1.23 s")]
    m.show(snapshot(gen=1, step=0))
    assert not m.state_dirty and m.title == "Fiber Studio — defaults"
    m.show(snapshot(gen=1, step=3))
    assert m.state_dirty and m.title.endswith("*") and m.unsaved() == "packing state"
    m.mark_clean()
    assert not m.state_dirty and m.unsaved() is None
    assert m.apply(new_system(Reset))[-1] == fx.ShowMessage("reset to the generated state")


def test_an_opened_state_names_the_source_and_fills_the_panel():
    m = AppModel()
    cfg = Cfg()
    out = m.apply(new_system(Loaded, config=cfg, gen=2, step=5, path="/tmp/x/s.npz"))
    assert out[0] == fx.SystemShown(cfg, fill_panel=True)
    assert m.source == "s.npz" and m.state_path == Path("/tmp/x/s.npz") and m.folder() == Path("/tmp/x")
    assert m.clean == (2, 5, False)
    m.config_shown(cfg)
    assert m.saved_config is cfg and not m.config_dirty


def test_run_started_and_stopped_switch_the_live_settings():
    m = AppModel(has_system=True)
    m.request_run()
    assert m.running and m.run_kind is RunKind.RUN
    assert m.apply(RunStarted(kind=RunKind.STEPS, step=3)) == [fx.RunActive(True)]
    assert m.running and m.run_kind is RunKind.STEPS
    assert m.apply(stopped(StopReason.PAUSED, step=9)) == [fx.RunActive(False), fx.ShowMessage("paused at step 9")]
    assert not m.running
    assert m.apply(stopped(StopReason.CONVERGED, step=11))[-1] == fx.ShowMessage("converged at step 11")
    assert m.apply(stopped(StopReason.DONE)) == [fx.RunActive(False)]
    assert m.apply(stopped(StopReason.INTERRUPTED)) == [fx.RunActive(False)]


def test_not_converged_asks_for_more_steps_with_the_step_in_the_text():
    m = AppModel(has_system=True, running=True)
    (d,) = dialogs(m.apply(stopped(StopReason.NOT_CONVERGED, step=3, max_steps=3, status="not_converged")))
    assert d.title == "Not converged"
    assert "did not converge within packing.max_steps = 3 steps (step 3)" in d.text
    assert "Nothing is lost" in d.text


def test_not_converged_on_a_request_no_packing_holds_says_more_steps_will_not_help(worker):
    """The worker's RunStopped carries `engine.report.density_warning` of the packer's configuration, and the
    dialog then names the request and asks for fewer fibers instead of more steps."""
    from engine.presets import preset

    cfg = preset("table1-beta1").with_values({"fibers.count": None, "fibers.volume_fraction": 0.95,
                                              "window.size": [30, 30, 30], "fibers.length": 10.0,
                                              "fibers.radius": 2.0, "packing.max_steps": 3,
                                              "estimators.every": 0})
    worker.submit(Command.GENERATE, cfg)
    worker.submit(Command.RUN)
    ev = _events(worker, lambda e: isinstance(e, RunStopped))[-1]
    assert ev.reason is StopReason.NOT_CONVERGED and "fibers.volume_fraction = 0.95" in ev.warning
    m = AppModel(has_system=True, running=True)
    (d,) = dialogs(m.apply(ev))
    assert "90.7 %" in d.text and "More steps will not help" in d.text and "Raise packing.max_steps" not in d.text
    (d,) = dialogs(m.apply(stopped(StopReason.NOT_CONVERGED, step=3, max_steps=3, status="not_converged")))
    assert "Raise packing.max_steps" in d.text and "will not help" not in d.text


def test_not_converged_with_a_small_related_path_says_more_steps_stretch_the_fibers(worker):
    """With ``packing.related_path = 1`` the worker's RunStopped carries its `related_path_warning` as ``advice``:
    the dialog still offers more steps (`auto` converges, stretched) and adds the warning as a note."""
    from engine.presets import preset

    cfg = preset("table1-beta1").with_values({"window.size": [30, 30, 30], "fibers.count": 5, "fibers.length": 10.0,
                                              "fibers.radius": 2.0, "packing.related_path": 1,
                                              "packing.max_steps": 3, "estimators.every": 0})
    worker.submit(Command.GENERATE, cfg)
    worker.submit(Command.RUN)
    ev = _events(worker, lambda e: isinstance(e, RunStopped))[-1]
    assert ev.reason is StopReason.NOT_CONVERGED and ev.warning == ""
    assert ev.advice.startswith("packing.related_path = 1 lets balls 2 steps apart")
    m = AppModel(has_system=True, running=True)
    (d,) = dialogs(m.apply(ev))
    assert "Raise packing.max_steps" in d.text and "will not help" not in d.text
    assert "Note: packing.related_path = 1" in d.text and "stretch by at least 90 %" in d.text


def test_a_numerical_error_is_told_by_its_kind_never_by_its_words():
    m = AppModel(has_system=True)
    # a diverging packing: the engine's reason, whatever its words
    (d,) = dialogs(m.apply(stopped(StopReason.NUMERICAL_ERROR, step=12, failure=FailureKind.DIVERGED,
                                   detail="the centres ran off to the moon")))
    assert d.title == "Numerical error"
    assert d.text.startswith("The packing stopped at step 12: the centres ran off to the moon.")
    # a long fiber names its keys the same way
    (d,) = dialogs(m.apply(stopped(StopReason.NUMERICAL_ERROR, failure=FailureKind.LONG_FIBER,
                                   detail="a fiber spans 140 window periods: use a larger window.size")))
    assert "use a larger window.size" in d.text
    # non-finite values: the NaN advice, even when the words say "diverged"
    (d,) = dialogs(m.apply(stopped(StopReason.NUMERICAL_ERROR, failure=FailureKind.NONFINITE,
                                   detail="it diverged")))
    assert "NaN or infinite" in d.text and "diverged" not in d.text and "packing.max_step" in d.text


def test_finished_overlap_too_large_converged_and_end_step():
    m = AppModel(has_system=True)
    (d,) = dialogs(m.apply(finished("overlap_too_large")))
    assert d.title == "Overlap too large" and "r_min = 0.1235" in d.text and "not applied" in d.text
    assert not m.end_done
    assert m.apply(finished("converged", end_step_done=True)) == [
        fx.ShowMessage("converged at step 40; end step applied")]
    assert m.end_done
    assert m.apply(finished("not_converged", end_step_done=True)) == [
        fx.ShowMessage("end step applied; status not_converged")]
    assert m.apply(finished("not_converged")) == [fx.ShowMessage("status not_converged at step 40")]


def test_params_applied_says_when_they_act():
    out = AppModel().apply(ParamsApplied(values={"rho": 0.25, "estimators.every": 5}, step=20))
    assert out == [fx.ShowMessage("rho = 0.25, estimators.every = 5 — takes effect at step 21", 4000)]


def test_errors_go_to_their_field_or_to_a_dialog():
    m = AppModel()
    out = m.apply(CommandError(title="Parameter not applied", message="packing.rho: must be in [0, 1] (got 2)",
                               command=Command.SET_PARAMS, key="packing.rho"))
    assert out == [fx.MarkField("packing.rho", "packing.rho: must be in [0, 1] (got 2)"),
                   fx.ShowMessage("error: packing.rho: must be in [0, 1] (got 2)")]
    out = m.apply(CommandError(title="Generate failed", message="window.size: too small", command=Command.GENERATE))
    assert out == [fx.ShowDialog("Generate failed", "window.size: too small")]


def test_calls_answer_once_and_a_failed_call_is_forgotten():
    m = AppModel()
    got = []
    tag = m.new_call(got.append, "Export failed")
    other = m.new_call(got.append, "Export failed")
    assert tag != other and set(m.calls) == {tag, other}
    (cb,) = m.apply(Done(tag=tag, result="f.vtp"))
    assert cb == fx.Callback(got.append, "f.vtp")
    cb.fn(cb.result)
    assert got == ["f.vtp"] and m.apply(Done(tag=tag, result="again")) == []
    assert dialogs(m.apply(CommandError(title="Export failed", message="no", command=Command.CALL, tag=other)))
    assert m.calls == {}


def test_ready_ends_the_warm_up():
    m = AppModel()
    assert m.apply(Ready(seconds=2.04)) == [fx.KernelsReady(restore_switch_interval=True),
                                            fx.ShowMessage("packing kernels ready (2.0 s)"),
                                            fx.ViewMessage("Press Generate (Ctrl+G)")]
    m = AppModel(has_system=True, running=True)  # --run: a run may have started during the warm-up
    out = m.apply(Ready(seconds=0.1))
    assert out[0] == fx.KernelsReady(restore_switch_interval=False) and out[-1] == fx.ViewMessage("")


def test_an_event_without_a_handler_is_an_error():
    @dataclasses.dataclass(frozen=True, kw_only=True)
    class Strange(WorkerEvent):
        pass

    with pytest.raises(TypeError, match="Strange"):
        AppModel().apply(Strange())


def test_configuration_sources_and_dirty_flag():
    m = AppModel()
    m.preset_chosen("table1-beta1", "cfgA")
    assert m.source == "table1-beta1" and m.config_path is None and not m.config_dirty
    m.params_edited("cfgB")
    assert m.config_dirty and m.unsaved() == "configuration"
    m.params_edited("cfgA")
    assert not m.config_dirty
    m.params_edited(None)  # a bad field: the panel differs from what was saved
    assert m.config_dirty
    m.config_opened("/tmp/c.toml", "cfgC")
    assert m.source == "c.toml" and m.config_path == Path("/tmp/c.toml") and not m.config_dirty
    m.config_saved("/tmp/d.toml", "cfgD")
    assert m.source == "c.toml" and m.config_path == Path("/tmp/d.toml") and m.saved_config == "cfgD"
    m.show(snapshot(gen=3, step=4))
    m.state_saved("/tmp/s/state.npz")
    assert m.state_path == Path("/tmp/s/state.npz") and m.clean == (3, 4, False) and m.folder() == Path("/tmp/s")


def test_live_changes_are_sent_once_and_split_by_group():
    m = AppModel()
    m.generating(Cfg(**{"packing.rho": 0.3, "estimators.every": 10}))
    assert m.live_changes({"packing.rho": 0.3, "estimators.every": 10}) == ({}, {})
    packing, other = m.live_changes({"packing.rho": 0.25, "estimators.every": 5, "packing.momentum": "bad"})
    assert packing == {"rho": 0.25} and other == {"estimators.every": 5}
    assert m.live_changes({"packing.rho": 0.25}) == ({}, {})


def test_action_states():
    base = dict(ready=True, has_system=True, running=False, run_kind=RunKind.NONE, end_done=False, panel_valid=True)
    s = action_states(**base)
    assert all(v for k, v in s.items() if k not in ("pause", "stoprecord")) and not s["pause"]
    assert not s["stoprecord"]  # nothing is recorded (tests/gui/test_gui_record.py)
    assert not any(v for k, v in action_states(**dict(base, has_system=False)).items()
                   if k not in ("generate", "saveconfig"))
    run = action_states(**dict(base, running=True, run_kind=RunKind.RUN))
    assert run["pause"] and run["runpause"] and not run["run"] and not run["step"]
    steps = action_states(**dict(base, running=True, run_kind=RunKind.STEPS))
    assert steps["step"] and steps["stepn"] and not steps["run"]  # more steps add to a Step N
    done = action_states(**dict(base, end_done=True))
    assert not done["run"] and not done["step"] and not done["endstep"] and done["reset"]
    assert not action_states(**dict(base, ready=False))["run"]
    assert not action_states(**dict(base, panel_valid=False))["generate"]


# ---------------------------------------------------------------------------------------------- status bar
def test_status_texts_of_a_snapshot():
    snap = snapshot(step=20, total=1234.5678, stop_limit=0.0123456, max_overlap=0.5, volume_fraction=0.123456,
                    status="running", rounds=(("paper", 0, 20, "ended"),), round_name="relax")
    t = status_texts(snap, 12.34, 21.0)
    assert t.text == {"step": "step 20", "force": "force 1235 (stop 0.0123)", "overlap": "overlap 0.5",
                      "vf": "vf 12.35 %", "state": "paused", "round": "auto: relax", "rate": "12.3 steps/s",
                      "size": "2100 balls, 100 fibers"}
    assert t.tips["state"] == "Status of the packing: paused (engine status 'running')"
    assert t.tips["round"] == "Schedule auto: paper from step 0 for 20 steps (ended)"
    assert t.state_color == "#555"
    t = status_texts(snapshot(running=True), 0.0, 21.4)
    assert t.text["state"] == "running" and t.text["size"] == "2100 balls · 21 fps"
    assert t.text["force"] == "force – (stop 12.5)" and t.text["vf"] == "vf – %" and t.text["rate"] == "– steps/s"
    t = status_texts(snapshot(status="converged", step=9, round_name="", rounds=(("paper", 0, 9, "stop"),)), 1, 0)
    assert t.text["round"] == "auto: paper (ended)" and t.state_color == "#2e7d32"
    assert status_texts(snapshot(round_name="", rounds=()), 0, 0).text["round"] == "auto"


def test_display_status_and_the_rate_shown():
    assert display_status(snapshot(running=True, status="running")) == "running"
    assert display_status(snapshot(status="running", step=0)) == "generated"
    assert display_status(snapshot(status="running", step=1)) == "paused"
    assert display_status(snapshot(status="not_converged", step=1)) == "not_converged"
    m = AppModel()
    m.note_rate(snapshot(steps_per_second=0.0))
    assert m.rate == 0.0
    m.note_rate(snapshot(steps_per_second=8.0))
    texts = m.status_bar(snapshot(running=False, step=5), 0.0)  # paused: the last run's rate stays
    assert texts.text["rate"] == "8.0 steps/s" and m.status == "paused"


# ----------------------------------------------------------------------------------------------- frame clock
def test_frame_clock_spaces_live_frames_and_holds_them_after_pause():
    c = FrameClock()
    kw = dict(min_frame=0.035, min_idle=0.006, pause_quiet=0.5)
    assert not c.frame_due(None, 1.0, **kw)
    assert c.frame_due(snapshot(seq=1), 1.0, **kw)  # not running: at once
    c.snap_seq, c.frame_start, c.frame_end = 1, 1.0, 1.030
    assert not c.frame_due(snapshot(seq=1), 2.0, **kw)  # already on screen
    live = snapshot(seq=2, running=True)
    assert not c.frame_due(live, 1.034, **kw)  # less than min_frame since the last began
    c2 = FrameClock(snap_seq=1, frame_start=0.0, frame_end=1.0)
    assert not c2.frame_due(live, 1.005, **kw) and c2.frame_due(live, 1.0061, **kw)  # the idle gap
    assert c.frame_due(live, 1.040, **kw)
    c.pause_asked = 1.040
    assert not c.frame_due(live, 1.2, **kw) and c.frame_due(live, 1.6, **kw)
    assert c.frame_due(snapshot(seq=3, running=False), 1.2, **kw)  # the run's last snapshot: at once
    c.last_status = 1.0
    assert not c.status_due(live, "running", 1.1, 0.25) and c.status_due(live, "running", 1.25, 0.25)
    assert c.status_due(snapshot(), "running", 1.1, 0.25) and c.status_due(live, "paused", 1.1, 0.25)
    assert c.plots_due(False, 0.0, 0.5) and not c.plots_due(True, 0.1, 0.5) and c.plots_due(True, 0.6, 0.5)


def test_run_settings_restore_the_switch_interval():
    before = sys.getswitchinterval()
    rs = RunSettings()
    rs.share_gil(True, 0.0005)
    try:
        assert sys.getswitchinterval() == pytest.approx(0.0005)
        rs.share_gil(True, 0.001)  # once only: the first saved value is the one restored
    finally:
        rs.share_gil(False, 0.0005)
    assert sys.getswitchinterval() == before and rs.switch_interval is None


# --------------------------------------------------------------------------------------------------- worker
def test_the_command_table_has_every_command():
    w = PackWorker()
    assert set(w.handlers) == set(Command) - {Command.QUIT}
    assert all(callable(h) and h.__self__ is w for h in w.handlers.values())
    with pytest.raises(ValueError):
        w.submit("no_such_command")


def test_failure_kinds_of_the_engines_words():
    assert classify_failure("ball centres lie more than 127 window periods apart; cannot build the neighbour list "
                            "(the packing diverged: lower packing.translation_gain)") is FailureKind.DIVERGED
    assert classify_failure("a fiber spans 140 window periods (the neighbour list holds image shifts of at most "
                            "127 periods between two balls)") is FailureKind.LONG_FIBER
    assert classify_failure("a packing step gave non-finite forces or radii") is FailureKind.NONFINITE
    assert classify_failure("the state was saved after a failed step") is FailureKind.OTHER


def test_a_headless_worker_posts_typed_events_and_decides_the_failure_kind(worker):
    """Generate, Step N, Pause and failing steps: every event is a typed dataclass, and a failed step's kind is
    the worker's (from the packer's own failure: a chain stretched over 200 periods, centres set to NaN)."""
    from engine.presets import preset

    cfg = preset("table1-beta1").with_values({"fibers.count": 20})
    worker.submit("generate", cfg)
    (gen,) = _events(worker, lambda e: isinstance(e, Generated))
    assert gen.n_fibers == 20 and gen.step == 0 and gen.config.fibers.count == 20
    worker.submit(Command.RUN, 3)
    evs = _events(worker, lambda e: isinstance(e, RunStopped))
    assert all(isinstance(e, WorkerEvent) for e in evs)
    assert evs[0] == RunStarted(kind=RunKind.STEPS, step=0)
    stop = evs[-1]
    assert stop.reason is StopReason.DONE and stop.step == 3 and stop.kind is RunKind.STEPS and stop.failure is None
    assert stop.max_steps == cfg.packing.max_steps

    worker.submit(Command.CALL, stretch_chain, tag="t1")  # fiber 5 over 200 window periods
    assert _events(worker, lambda e: isinstance(e, Done))[-1] == Done(tag="t1", result="stretched")
    worker.submit(Command.RUN)
    stop = _events(worker, lambda e: isinstance(e, RunStopped))[-1]
    assert stop.reason is StopReason.NUMERICAL_ERROR and stop.failure is FailureKind.DIVERGED
    assert stop.status == "numerical_error" and "diverged" in stop.detail

    worker.submit(Command.RESET)
    _events(worker, lambda e: isinstance(e, Reset))
    worker.submit(Command.RUN, 1)
    _events(worker, lambda e: isinstance(e, RunStopped))

    worker.submit(Command.CALL, poison, tag="t2")  # ball 3 at NaN
    worker.submit(Command.RUN)
    stop = _events(worker, lambda e: isinstance(e, RunStopped))[-1]
    assert stop.reason is StopReason.NUMERICAL_ERROR and stop.failure is FailureKind.NONFINITE
    # a command that raises: a typed error naming the command; the thread goes on
    worker.submit(Command.SET_PARAMS, {"rho": 2.0})
    (err,) = [e for e in _events(worker, lambda e: isinstance(e, CommandError))]
    assert err.command is Command.SET_PARAMS and err.is_param_error and err.key == "packing.rho"
    assert err.title == "Parameter not applied" and "packing.rho" in err.message
    worker.submit(Command.SET_PARAMS, {"rho": 0.2})
    assert _events(worker, lambda e: isinstance(e, ParamsApplied))[-1].values == {"rho": 0.2}


def test_a_fiber_too_long_for_the_neighbour_list_is_a_long_fiber(worker):
    """One fiber 140 window periods long: the engine refuses it at Generate or at the first step (as it
    measures it); either way its words are those `classify_failure` calls ``LONG_FIBER``."""
    from engine.presets import preset

    cfg = preset("table1-beta1").with_values({
        "window.size": [2.5, 2.5, 2.5], "fibers.count": 1, "fibers.length": 350, "fibers.radius": 0.5,
        "orientation.beta": 0.001, "bending.kappa1": 10000, "bending.kappa2": 10000})
    worker.submit(Command.GENERATE, cfg)
    ev = _events(worker, lambda e: isinstance(e, (Generated, CommandError)))[-1]
    if isinstance(ev, CommandError):
        assert ev.command is Command.GENERATE and classify_failure(ev.message) is FailureKind.LONG_FIBER
        return
    worker.submit(Command.RUN, 1)
    stop = _events(worker, lambda e: isinstance(e, RunStopped))[-1]
    assert stop.reason is StopReason.NUMERICAL_ERROR and stop.failure is FailureKind.LONG_FIBER, stop.detail
    assert "fibers.length" in stop.detail


def test_pause_before_the_run_starts_and_abort(worker):
    from engine.presets import preset

    worker.submit(Command.GENERATE, preset("table1-beta1").with_values({"fibers.count": 10}))
    _events(worker, lambda e: isinstance(e, Generated))
    worker.submit(Command.SLEEP, 0.2)
    worker.submit(Command.RUN)
    worker.pause()  # after the Run was asked for: it stops before a step
    stop = _events(worker, lambda e: isinstance(e, RunStopped))[-1]
    assert stop.reason is StopReason.PAUSED and stop.step == 0
    worker.submit(Command.RUN)  # a Run after the pause goes on
    _events(worker, lambda e: isinstance(e, RunStarted))
    worker.abort()
    worker._thread.join(30.0)
    assert not worker.alive


# ------------------------------------------------------------------------------------------------- Qt-free
def test_model_events_worker_and_pacing_import_no_qt():
    """The headless modules of the GUI import with a stand-in for PySide6 (the package's ``__init__`` imports
    it to fail early) and no Qt, pyqtgraph or pyvistaqt at all."""
    code = ("import sys, types; sys.modules['PySide6'] = types.ModuleType('PySide6');"
            "[sys.modules.__setitem__(n, None) for n in ('pyvistaqt', 'pyqtgraph', 'qtpy', 'vtk', 'pyvista')];"
            "import fiberstudio.gui.model, fiberstudio.gui.events, fiberstudio.gui.effects, fiberstudio.gui.worker,"
            " fiberstudio.gui.pacing, fiberstudio.gui.exports;"
            "bad = [m for m in sys.modules if m.startswith(('PySide6.', 'shiboken6'))]; print(bad);"
            "sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
