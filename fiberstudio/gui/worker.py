"""The packing worker: one thread that owns the engine while the window is open (no Qt in here).

Every engine call that runs a numba kernel (random walk, packing steps, end step, estimators, voxel
images, overlap) happens on this one thread, because the parallel kernels must not be entered from two
threads at once. The GUI talks to it through

* :meth:`PackWorker.submit` - a command queue (a :class:`~fiberstudio.gui.events.Command`: ``generate``,
  ``load``, ``reset``, ``run``, ``end_step``, ``set_params``, ``set_config``, ``call``, ...), handled in order
  by the handler the worker's command table (:attr:`PackWorker.handlers`) names for it;
* :meth:`PackWorker.pause` - a counter checked between any two packing steps, so a pause takes effect
  within one step; :meth:`PackWorker.abort` ends the thread after the command or step in progress
  (:meth:`PackWorker.shutdown` also waits for it);
* :meth:`PackWorker.latest` - the newest :class:`Snapshot` (a copy of the centres, radii, per-ball overlap
  and force, the last step record, ...), replaced every ``chunk_seconds`` of stepping (or after every step
  if steps are slower; at most every :data:`FORCES_SECONDS` while it carries the step's forces for the GUI);
  the GUI copies it into the scene at its own frame rate;
* :attr:`PackWorker.events` - a queue of typed, frozen events (`fiberstudio.gui.events`: ``Ready``,
  ``Generated``, ``RunStarted``, ``RunStopped``, ``Finished``, ``Done``, ``CommandError``, ...) that the GUI
  drains on a timer. Why a step failed is a ``FailureKind``, read once here from the engine's words
  (:func:`classify_failure`).

The GUI may read ``snapshot.packer.history`` (lists that only grow while a run goes on) up to the lengths
stored in the snapshot; it never calls a packer method.
"""

from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from engine.stepforces import ALL_BALLS_LIMIT
from fiberstudio.gui.events import (
    Command,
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
    cli_message,
)

__all__ = ["PackWorker", "Snapshot", "classify_failure", "cli_message"]

NICE = 10  # extra niceness of the worker thread (Linux)
#: while the GUI draws the step's forces live, a running packing publishes a snapshot (each with its forces) at
#: most this often: the GUI shows a frame at most every 0.035 s (``window.MIN_FRAME_SECONDS``). The gap is also
#: at least the last forces' cost, so that the stepping keeps at least half of the worker's time
FORCES_SECONDS = 0.035


@dataclass
class Snapshot:
    """What the GUI needs to draw one frame and fill the status bar; every array is a private copy."""

    seq: int
    gen: int  # increases with every new system (generate, load, reset)
    packer: Any
    step: int
    x: np.ndarray
    r: np.ndarray
    overlap: np.ndarray
    force: np.ndarray
    overlap_valid: bool
    status: str
    running: bool
    total: float
    repulsion: float
    recover: float
    max_overlap: float
    stop_limit: float
    volume_fraction: float
    steps_per_second: float
    n_hist: int
    n_rec: int
    end_step_done: bool
    n_fibers: int
    n_balls: int
    round_name: str = ""  # the schedule's round in progress ("" between rounds and after the last)
    rounds: tuple = ()  # the rounds that ran so far: (name, start step, steps, outcome) each
    schedule: str = ""  # the schedule's name
    forces: Any = None  # the current step's forces (engine.stepforces.StepForceField) while the GUI draws them

    @property
    def key(self) -> tuple[int, int, bool]:
        """(gen, step, end step done): the state shown, compared with `fiberstudio.gui.events.NewSystem.key`'s
        and a saved one's for unsaved work."""
        return (self.gen, self.step, self.end_step_done)


@dataclass(frozen=True)
class _Request:
    """One queued command: ``handler(*args, **kwargs)`` of the command table."""

    command: Command
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)


class _Quit(Exception):
    pass


def classify_failure(reason: str) -> FailureKind:
    """How a packing step failed, from the packer's ``status_reason`` (the one place that reads its words).

    `engine.packer.Packer` says why a step failed only in words (``status_reason``); the texts come from
    `engine.packer` (a step with non-finite values: "... non-finite ...") and `engine.neighbours.spread_reason`
    (the neighbour list cannot hold the centres: "... the packing diverged ..." when the chains stretched,
    "a fiber spans N window periods ..." when a fiber is that long itself). ``tests/gui/test_gui_model.py`` runs
    the packer into each failure, so a reworded message fails a test instead of changing a dialog.

    Parameters
    ----------
    reason : str
        ``Packer.status_reason``.

    Returns
    -------
    FailureKind
        ``DIVERGED``, ``LONG_FIBER``, ``NONFINITE`` or ``OTHER``.
    """
    text = reason.lower()
    if "diverged" in text or "periods apart" in text:
        return FailureKind.DIVERGED
    if "a fiber spans" in text:
        return FailureKind.LONG_FIBER
    if "non-finite" in text:
        return FailureKind.NONFINITE
    return FailureKind.OTHER


class PackWorker:
    """The engine thread. Create it, :meth:`start` it, :meth:`shutdown` it (always) when done.

    Parameters
    ----------
    chunk_seconds : float
        Stepping time between two snapshots (the pause flag is checked after every step).
    auto_finish : bool
        Apply the acceptance test and the end step (:meth:`engine.runner.Runner.finish`) when the schedule
        ends.
    threads : int, optional
        numba threads of the packing (default: all cores but one, which stays with the GUI).
    """

    def __init__(self, chunk_seconds: float = 0.04, auto_finish: bool = True, threads: int | None = None) -> None:
        self.chunk_seconds = float(chunk_seconds)
        self.threads = threads
        self.nice = NICE
        self.auto_finish = bool(auto_finish)
        self.events: queue.Queue[WorkerEvent] = queue.Queue()
        self._cmds: queue.Queue[_Request] = queue.Queue()
        # pauses are counted: a run stops when a pause came after it was asked for (no lost pause, and a
        # pause never cancels a Run clicked after it)
        self._pauses = 0
        self._run_pauses = 0
        self._quit = threading.Event()
        self._lock = threading.Lock()
        self._snap: Snapshot | None = None
        self._seq = 0
        self._gen = 0
        self.ready = False
        self.packer = None  # touched by the worker thread only
        self.runner = None  # the packer's engine.runner.Runner: its schedule, rounds and status
        self.want_overlap = False  # set by the GUI while it colours by overlap
        self.want_forces = False  # set by the GUI while it draws the step's forces (fiberstudio.gui.stepdock)
        self.history: Any = None  # the recorded centres of a small run (fiberstudio.gui.stepview.PositionHistory)
        self._force: np.ndarray | None = None
        self._forces_at = -math.inf  # perf_counter when the last forces were computed, and what they cost
        self._forces_cost = 0.0
        self._generated = None  # (FiberSystem copy, Config) of the last random walk, for Reset
        self._target: int | None = None  # step count to run to while running; None when idle
        self._run_kind = RunKind.NONE
        self._rate: deque = deque(maxlen=64)
        self._thread = threading.Thread(target=self._main, name="fiberstudio-packer", daemon=True)
        #: the command table: every command but QUIT and its handler (run on the worker thread)
        self.handlers: dict[Command, Callable[..., None]] = {
            Command.WARMUP: self._cmd_warmup, Command.GENERATE: self._cmd_generate, Command.LOAD: self._cmd_load,
            Command.RESET: self._cmd_reset, Command.RUN: self._cmd_run, Command.END_STEP: self._cmd_end_step,
            Command.SET_PARAMS: self._cmd_set_params, Command.SET_CONFIG: self._cmd_set_config,
            Command.CALL: self._cmd_call, Command.REFRESH: self._cmd_refresh, Command.SLEEP: self._cmd_sleep,
        }

    # ------------------------------------------------------------------ GUI side
    def start(self, warmup: bool = True) -> None:
        """Start the thread; with ``warmup`` its first command loads the kernels (then :class:`Ready`)."""
        if warmup:
            self._cmds.put(_Request(Command.WARMUP))
        else:
            self.ready = True
        self._thread.start()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    @property
    def running(self) -> bool:
        return self._target is not None

    def submit(self, name: Command | str, *args: Any, **kw: Any) -> None:
        """Queue a command; it runs on the worker thread after the ones before it.

        Parameters
        ----------
        name : Command or str
            The command (``"run"`` works as well as ``Command.RUN``).
        *args, **kw
            Its handler's arguments.

        Raises
        ------
        ValueError
            For a name that is no command.
        """
        command = Command(name)
        if command is Command.RUN:
            kw = dict(kw, pauses=self._pauses)
        self._cmds.put(_Request(command, args, kw))

    def pause(self) -> None:
        """Stop a run (or Step N) after the current step."""
        self._pauses += 1

    def abort(self) -> None:
        """Stop any run and end the thread after the command or step in progress (without waiting)."""
        self._quit.set()
        self._pauses += 1
        self._cmds.put(_Request(Command.QUIT))

    def latest(self) -> Snapshot | None:
        with self._lock:
            return self._snap

    def shutdown(self, timeout: float = 10.0) -> bool:
        """Stop any run, end the thread and wait for it (:meth:`abort`); True if it ended within ``timeout``."""
        self.abort()
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    # --------------------------------------------------------------- worker side
    def _post(self, event: WorkerEvent) -> None:
        self.events.put(event)

    def _main(self) -> None:
        self._set_threads()
        try:
            while not self._quit.is_set():
                if self._target is not None:
                    try:
                        cmd = self._cmds.get_nowait()
                    except queue.Empty:
                        cmd = None
                    if cmd is not None:
                        self._dispatch(cmd)
                        continue
                    if self._paused():
                        self._stop_run(StopReason.PAUSED)
                        continue
                    self._chunk()
                else:
                    self._dispatch(self._cmds.get())
        except _Quit:
            pass
        finally:
            self._target = None

    def _set_threads(self) -> None:
        """Leave one core to the GUI thread (and a software OpenGL renderer): numba threads are per thread.

        On Linux the worker thread also gets a lower scheduling priority (nice + ``NICE``), so that the GUI
        thread, the renderer and the X server are served first and the packing takes every cycle they leave.
        """
        if self.nice and hasattr(os, "setpriority") and sys.platform.startswith("linux"):
            try:
                tid = threading.get_native_id()
                os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + self.nice))
            except (OSError, AttributeError):
                pass
        from engine.tuning import max_threads, set_threads

        set_threads(self.threads or max(1, max_threads() - 1), clamp=True)

    def _dispatch(self, req: _Request) -> None:
        if req.command is Command.QUIT:
            raise _Quit
        try:
            self.handlers[req.command](*req.args, **req.kwargs)
        except _Quit:
            raise
        except Exception as e:  # an error never kills the thread; the GUI shows it and goes on
            kw = req.kwargs
            self._post(CommandError(title=kw.get("title") or _titles.get(req.command, "Error"), message=_message(e),
                                    command=req.command, tag=kw.get("tag"), key=str(getattr(e, "key", "") or "")))
            if req.command is Command.RUN:
                self._stop_run(StopReason.ERROR)

    # commands --------------------------------------------------------------------
    def _cmd_warmup(self) -> None:
        from fiberstudio.warmup import warm_up_in_background

        t0 = time.perf_counter()
        try:
            # a cold numba cache is filled by a child process (compiling holds the GIL for up to 0.7 s at a
            # time), then the kernels are loaded here
            warm_up_in_background()
        finally:
            # "ready" also after a failed warm-up (whose error follows): the window ends its warm-up
            # settings then, and the kernels compile on first use
            self.ready = True
            self._post(Ready(seconds=time.perf_counter() - t0))

    def _new_packer(self, packer: Any, event: type[NewSystem], /, runner: Any = None, **info: Any) -> None:
        from engine.runner import Runner
        from fiberstudio.gui.stepview import PositionHistory

        packer.check_list()  # a fiber the neighbour list cannot hold is said now (the window keeps what it has)
        self._target = None
        self.packer = packer
        self.history = PositionHistory(packer.system.n_balls)
        self.history.record(packer.step_count, packer.system.x, packer.system.r, packer.params)
        self.runner = runner if runner is not None else Runner(packer, auto_finish=self.auto_finish)
        self._gen += 1
        self._rate.clear()
        self._publish(overlap_now=True)
        self._post(event(n_fibers=packer.system.n_fibers, n_balls=packer.system.n_balls, config=packer.config,
                         gen=self._gen, step=packer.step_count, end_step_done=bool(packer.end_step_done), **info))

    def _cmd_generate(self, cfg: Any) -> None:
        from engine.packer import Packer
        from engine.randomwalk import random_walk

        self._interrupt()
        t0 = time.perf_counter()
        system = random_walk(cfg)
        self._generated = (system.copy(), cfg.copy())
        self._new_packer(Packer(system, cfg), Generated, seconds=time.perf_counter() - t0)

    def _cmd_load(self, path: str) -> None:
        from engine.runner import Runner

        self._interrupt()
        runner = Runner.load(str(path), auto_finish=self.auto_finish)
        self._generated = None
        self._new_packer(runner.packer, Loaded, runner=runner, path=str(path))

    def _cmd_reset(self) -> None:
        from engine.packer import Packer
        from engine.randomwalk import random_walk

        self._interrupt()
        if self.packer is None:
            raise RuntimeError("nothing generated yet")
        if self._generated is None:  # a loaded state: the random walk of its config is the generated state
            cfg = self.packer.config.copy()
            self._generated = (random_walk(cfg), cfg)
        system, cfg = self._generated
        # keep the packing parameters that are in effect now, but those the schedule's rounds set go back to the
        # run's own values (the new run's schedule sets them again)
        own = self.packer.params
        for k in (self.runner.applied if self.runner is not None else {}):
            own[k] = cfg.get(f"packing.{k}")
        cfg = cfg.with_values({f"packing.{k}": v for k, v in own.items()})
        cfg = cfg.with_values({"estimators.every": self.packer.config.estimators.every,
                               "estimators.voxel_size": self.packer.config.estimators.voxel_size})
        self._new_packer(Packer(system.copy(), cfg), Reset)

    def _paused(self) -> bool:
        return self._pauses > self._run_pauses

    def _cmd_run(self, n: int | None = None, pauses: int = 0) -> None:
        """Run the schedule to its end (n None) or ``n`` more steps of it, in chunks."""
        pk = self._need_packer()
        rn = self.runner
        if self._pauses > pauses:  # paused after this was asked for
            if self._target is None:
                self._post(RunStopped(reason=StopReason.PAUSED, status=str(rn.status), step=pk.step_count,
                                      kind=RunKind.RUN))
            return
        if self._target is not None:  # already running: Step / Step N add to it, Run makes it unbounded
            if n is None:
                self._target, self._run_kind = -1, RunKind.RUN
                self._post(RunStarted(kind=RunKind.RUN, step=pk.step_count))
            elif self._target != -1:
                self._target += max(1, int(n))
            return
        if pk.end_step_done:
            raise RuntimeError("the end step has been applied; Reset or Generate to pack again")
        if rn.status.final:
            # a run that ended without the end step packs on in its last round (for example with a raised
            # packing.max_steps); one that may not is refused with the reason
            rn.reopen()
        self._run_pauses = pauses
        if n is None:
            self._target = -1
            self._run_kind = RunKind.RUN
        else:
            self._target = pk.step_count + max(1, int(n))
            self._run_kind = RunKind.STEPS
        self._rate.clear()
        self._rate.append((time.perf_counter(), pk.step_count))
        self._publish()
        self._post(RunStarted(kind=self._run_kind, step=pk.step_count))

    def _cmd_end_step(self) -> None:
        pk = self._need_packer()
        self._interrupt()
        if pk.end_step_done:
            raise RuntimeError("the end step has already been applied")
        rn = self.runner
        if rn.status.final:
            pk.end_step()  # asked for explicitly after the run ended unaccepted: apply it, the status stays
            status = rn.status
        else:  # ends the schedule now; never called converged unless the acceptance test passes
            status = rn.finish(end_step_anyway=True)
        self._publish(overlap_now=True)
        self._post(self._finished(pk, status))

    def _cmd_set_params(self, values: dict) -> None:
        """Packing parameters for the next step; a new ``schedule`` replaces the runner's before the first step,
        later it takes effect at the next Reset or Generate (a run does not change its schedule midway)."""
        from engine.runner import Runner

        pk = self._need_packer()
        pk.set_params(**values)
        if "schedule" in values and self.runner is not None and pk.step_count == 0 and not pk.end_step_done:
            self.runner = Runner(pk, auto_finish=self.auto_finish)
            self._publish()
        self._post(ParamsApplied(values=dict(values), step=pk.step_count))

    def _cmd_set_config(self, values: dict) -> None:
        """Non-packing keys that act on the running packer (``estimators.*``)."""
        pk = self._need_packer()
        pk.config = pk.config.with_values(values)
        self._post(ParamsApplied(values=dict(values), step=pk.step_count))

    def _cmd_call(self, fn: Callable[[Any], Any], tag: str = "", title: str = "") -> None:
        """Run ``fn(packer)`` here (exports, reports, saving) and post its result as :class:`Done`."""
        result = fn(self.packer)
        self._post(Done(tag=tag, result=result))

    def _cmd_refresh(self) -> None:
        """Publish again (e.g. the GUI now wants the per-ball overlap)."""
        self._publish()

    def _cmd_sleep(self, seconds: float) -> None:  # for tests: occupy the worker
        time.sleep(seconds)

    # run loop -------------------------------------------------------------------
    def _need_packer(self) -> Any:
        if self.packer is None:
            raise RuntimeError("nothing generated yet: press Generate first")
        return self.packer

    def _interrupt(self) -> None:
        if self._target is not None:
            self._stop_run(StopReason.INTERRUPTED)

    def _stop_run(self, reason: StopReason) -> None:
        self._target = None
        self._publish()
        self._post(self._stopped(reason))

    def _stopped(self, reason: StopReason, status: Any = None) -> RunStopped:
        """The :class:`RunStopped` of the packer now; a failed step's kind is decided here, once."""
        pk = self.packer
        if status is None:
            status = self.runner.status if self.runner else ""
        detail = str(getattr(pk, "status_reason", "") or "") if pk else ""
        try:
            max_steps = int(pk.config.get("packing.max_steps")) if pk else None
        except (TypeError, ValueError, KeyError):
            max_steps = None
        warning = advice = ""
        if reason is StopReason.NOT_CONVERGED and pk is not None:
            from engine.report import density_warning, related_path_warning, requested

            try:
                q = requested(pk.config)  # once, for both
            except (ArithmeticError, ValueError):
                q = None
            if q is not None:
                warning, advice = density_warning(pk.config, q), related_path_warning(pk.config, q)
        return RunStopped(reason=reason, status=str(status), step=pk.step_count if pk else 0, kind=self._run_kind,
                          detail=detail, max_steps=max_steps, warning=warning, advice=advice,
                          failure=classify_failure(detail) if reason is StopReason.NUMERICAL_ERROR else None)

    def _chunk(self) -> None:
        pk = self.packer
        rn = self.runner
        # steps until the chunk's time is up: the pause flag and the commands are looked at between any two
        # steps, and a snapshot goes out every chunk_seconds however long a step takes
        t0 = time.perf_counter()
        cap = None if self._target == -1 else max(0, int(self._target) - pk.step_count)
        s1 = pk.step_count
        def stop() -> bool:
            return time.perf_counter() - t0 >= self.chunk_seconds or self._paused() or not self._cmds.empty()

        obs = _StepWatch(pk)
        rn.observers.append(obs)
        hrec = None
        if self.history is not None and self.history.enabled:  # every step's centres, for the history slider
            from fiberstudio.gui.stepview import HistoryRecorder

            hrec = HistoryRecorder(self.history)
            rn.observers.append(hrec)
        try:
            status = rn.advance(cap, stop)
        finally:
            rn.observers.remove(obs)
            if hrec is not None:
                rn.observers.remove(hrec)
        if pk.step_count > s1 and obs.x_prev is not None:
            self._force = np.linalg.norm(pk.system.x - obs.x_prev, axis=1) if not pk.end_step_done else \
                np.zeros(pk.system.n_balls)
            self._rate.append((time.perf_counter(), pk.step_count))
        if status.final:
            self._target = None  # the snapshot below is of a run that ended
        if self._target is None or not self._forces_wait():  # a stop below publishes again (with forces)
            self._publish(overlap_now=pk.end_step_done)
        if status == "numerical_error":
            self._stop_run(StopReason.NUMERICAL_ERROR)
        elif status.final:  # the schedule ended: converged, not_converged, overlap_too_large, random_walk
            self._post(self._stopped(StopReason(str(status)), status))
            self._post(self._finished(pk, status))
        elif self._target not in (None, -1) and pk.step_count >= self._target:
            self._stop_run(StopReason.DONE)
        elif pk.step_count == s1 and not stop():
            self._stop_run(StopReason.STOPPED)

    def _finished(self, pk: Any, status: Any) -> Finished:
        last = pk.last
        return Finished(status=str(status), step=pk.step_count,
                        max_overlap_limit=float(pk.config.packing.max_overlap) * float(pk.system.r.min())
                        if pk.system.n_balls else 0.0,
                        total=last.total if last else math.nan, stop_limit=pk.stop_limit(),
                        end_step_done=bool(pk.end_step_done), **_orientation_tensors(pk),
                        structure=_structure_text(self.runner) if str(status) == "converged" else "")

    def _steps_per_second(self) -> float:
        """Steps per second over the last 2 s of the run."""
        if len(self._rate) < 2:
            return 0.0
        now = time.perf_counter()
        pts = [p for p in self._rate if now - p[0] <= 2.0]
        if len(pts) < 2:
            pts = list(self._rate)[-2:]
        (t0, s0), (t1, s1) = pts[0], pts[-1]
        return (s1 - s0) / (t1 - t0) if t1 > t0 else 0.0

    def _publish(self, overlap_now: bool = False) -> None:
        """Replace the snapshot with a copy of the current state (public packer API only).

        ``overlap_now``: the configuration changed without a step (generate, load, end step), so the largest
        overlap is measured afresh. The per-ball overlap (`fiberstudio.scene.per_ball_overlap`) is computed
        only while the GUI shows it (:attr:`want_overlap`); the per-ball force is the length of the last
        step's displacement, which is the force ``F`` the step applied.
        """
        pk = self.packer
        if pk is None:
            return
        s = pk.system
        n = s.n_balls
        last = pk.last
        if overlap_now or last is None:
            mo = float(pk.overlap_now()[0]) if n else 0.0
            self._force = np.zeros(n)
        else:
            mo = float(last.max_overlap)
        ov = None
        if self.want_overlap and n:
            from fiberstudio.scene import per_ball_overlap

            p = pk.config.packing
            ov = per_ball_overlap(s, related_path=int(p.related_path), softshell=float(p.softshell))
        recs = pk.history.records
        vf = math.nan
        for r in reversed(recs):
            v = r.get("volume_fraction", math.nan)
            if v is not None and math.isfinite(v):
                vf = float(v)
                break
        force = self._force if self._force is not None and self._force.shape == (n,) else np.zeros(n)
        self._seq += 1
        snap = Snapshot(
            seq=self._seq, gen=self._gen, packer=pk, step=pk.step_count,
            x=np.array(s.x, copy=True), r=np.array(s.r, copy=True),
            overlap=ov if ov is not None else np.zeros(n), force=force.copy(), overlap_valid=ov is not None,
            status=str(self.runner.status) if self.runner else "running", running=self._target is not None,
            total=last.total if last else math.nan, repulsion=last.repulsion if last else math.nan,
            recover=last.recover if last else math.nan, max_overlap=mo, stop_limit=pk.stop_limit(),
            volume_fraction=vf, steps_per_second=self._steps_per_second(), n_hist=len(pk.history.step),
            n_rec=len(recs), end_step_done=pk.end_step_done, n_fibers=s.n_fibers, n_balls=n,
            round_name=self.runner.round_name if self.runner else "",
            rounds=tuple((e["name"], e["start"], e["steps"], e["outcome"]) for e in self.runner.log
                         if e["outcome"] != "skipped") if self.runner else (),
            schedule=self.runner.schedule.name if self.runner else "", forces=self._step_forces())
        with self._lock:
            self._snap = snap


    def _forces_wait(self) -> bool:
        """While a run goes on with live forces: True until the next snapshot is due (:data:`FORCES_SECONDS`).

        The chunks in between step on without a snapshot, so the forces are computed at most once per frame the
        GUI can show, not after every chunk; every snapshot that goes out has them, and a stop publishes at once.
        """
        pk = self.packer
        if not self.want_forces or pk is None or not 0 < pk.system.n_balls <= ALL_BALLS_LIMIT:
            return False
        return time.perf_counter() - self._forces_at < max(FORCES_SECONDS, self._forces_cost)

    def _step_forces(self) -> Any:
        """The forces of the current step by kind (`engine.stepforces`), while the GUI draws them, else None."""
        pk = self.packer
        if not self.want_forces or pk is None or pk.system.n_balls == 0:
            return None
        if self._target is not None and pk.system.n_balls > ALL_BALLS_LIMIT:
            return None  # about 10 us a ball: a large system gets its forces when the run stops, not every frame
        from engine.stepforces import step_forces

        t0 = time.perf_counter()
        field = step_forces(pk)
        self._forces_at = time.perf_counter()
        self._forces_cost = self._forces_at - t0
        return field


class _StepWatch:
    """An observer that keeps the centres before each step (the per-ball force of the snapshot)."""

    def __init__(self, packer: Any) -> None:
        self.packer = packer
        self.x_prev: np.ndarray | None = None
        self._x = np.array(packer.system.x, copy=True)

    def round_started(self, runner: Any, index: int, rnd: Any) -> None:
        pass

    def step(self, runner: Any, rec: Any) -> None:
        self.x_prev = self._x
        self._x = np.array(self.packer.system.x, copy=True)

    def round_ended(self, runner: Any, entry: dict) -> None:
        pass

    def finished(self, runner: Any, status: Any) -> None:
        pass


_titles: dict[Command, str] = {
    Command.GENERATE: "Generate failed", Command.LOAD: "Cannot open the state", Command.RESET: "Reset failed",
    Command.RUN: "Packing stopped", Command.END_STEP: "End step failed", Command.SET_PARAMS: "Parameter not applied",
    Command.SET_CONFIG: "Parameter not applied", Command.CALL: "Failed",
}


def _message(e: BaseException) -> str:
    """The CLI's one-line text for engine errors (``key: reason (got value)``), else the exception text."""
    from engine.cellgrid import SpreadError
    from engine.errors import ConfigError, StateError

    if isinstance(e, (ConfigError, StateError)):
        return cli_message(e)
    return f"{type(e).__name__}: {e}" if not isinstance(e, (RuntimeError, SpreadError)) else str(e)


def _structure_text(runner: Any) -> str:
    """``Finished``'s structure: what the packing kept of its random walk (``pack``'s line), then the note on a
    missed band (``engine.report.run_advice``); empty without the walk's record."""
    from engine.report import requested, run_advice, run_structure, structure_line

    pk = runner.packer
    st = run_structure(pk)
    if st is None:
        return ""
    advice = run_advice(runner, st, requested(pk.config))
    return structure_line(st) + ("\nnote: " + advice if advice else "")


def _orientation_tensors(pk: Any) -> dict[str, tuple | None]:
    """``Finished``'s orientation tensors: the requested one and the fibers' chords'
    (`engine.estimators.chord_orientation_tensor`, ``report.json``'s ``orientation_tensor``)."""
    from engine.estimators import chord_orientation_tensor
    from engine.report import requested_tensor

    final = chord_orientation_tensor(pk.system)
    if pk.system.n_fibers == 0 or not np.isfinite(final).all():  # no fibers, or no fiber with a chord
        return {"orientation_target": None, "orientation_final": None}
    target = requested_tensor(pk.config)
    return {"orientation_target": tuple(tuple(float(v) for v in r) for r in target),
            "orientation_final": tuple(tuple(float(v) for v in r) for r in final)}
