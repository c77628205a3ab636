"""What the window and the packing worker say to each other: typed commands in, typed events out (no Qt here).

The window asks the worker (:class:`fiberstudio.gui.worker.PackWorker`) for work with a :class:`Command`
(``worker.submit(Command.RUN)``; the plain strings ``"run"``, ``"generate"``, ... still work, a ``Command``
is a ``StrEnum``). The worker answers with the frozen dataclasses below, put on its ``events`` queue and
drained by the window's timer, which hands each to :meth:`fiberstudio.gui.model.AppModel.apply`. Every field
the window acts on is typed: why a run stopped is a :class:`StopReason`, why a step failed a
:class:`FailureKind` decided by the worker where the failure is seen. Nothing downstream reads message text.

=======================  ==================================================================================
event                    posted when
=======================  ==================================================================================
:class:`Ready`           the kernels are warm (also after a failed warm-up, whose :class:`CommandError`
                         follows)
:class:`Generated`       a random walk is the new system (step 0)
:class:`Loaded`          a state file is the new system
:class:`Reset`           the generated state is back (step 0)
:class:`RunStarted`      a Run or Step N began (or a Step N became a Run)
:class:`RunStopped`      it stopped: paused, ended (converged, not converged, ...), failed, interrupted
:class:`Finished`        the schedule ended (a final status), or the end step was applied
:class:`ParamsApplied`   live parameters were handed to the packer (they act from the next step)
:class:`Done`            a ``Command.CALL`` function returned
:class:`CommandError`    a command raised; the worker goes on
=======================  ==================================================================================

The design follows napari's ``GeneratorWorker`` (``napari/_qt/qthreading.py``): one signal per kind of
message, each with a typed payload, and pause / abort as methods of the worker rather than messages.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from enum import StrEnum
from typing import Any, ClassVar

__all__ = ["Command", "CommandError", "Done", "FailureKind", "Finished", "Generated", "Loaded", "NewSystem",
           "ParamsApplied", "Ready", "Reset", "RunKind", "RunStarted", "RunStopped", "StopReason", "WorkerEvent",
           "cli_message"]


def cli_message(e: BaseException) -> str:
    """The one line ``fiberstudio`` prints for a ConfigError / StateError, without the ``error: `` prefix.

    That is the error's own text (``key: reason (got value)``, ``path: reason``: `engine.errors`) on one line.
    """
    return str(e).replace("\n", " ")


class Command(StrEnum):
    """The worker's commands (each has one handler in the worker's command table)."""

    WARMUP = "warmup"  #: load (and, with a cold cache, compile) the kernels; queued by ``start``
    GENERATE = "generate"  #: ``(cfg)``: a new random walk
    LOAD = "load"  #: ``(path)``: a state file (resumable: its schedule position comes with it)
    RESET = "reset"  #: back to the generated state
    RUN = "run"  #: ``(n=None)``: the schedule to its end, or ``n`` more steps of it
    END_STEP = "end_step"  #: the acceptance test and the end step now
    SET_PARAMS = "set_params"  #: ``(values)``: packing parameters from the next step
    SET_CONFIG = "set_config"  #: ``(values)``: other live keys (``estimators.*``)
    CALL = "call"  #: ``(fn, tag=, title=)``: ``fn(packer)`` on the worker thread, answered by :class:`Done`
    REFRESH = "refresh"  #: publish the snapshot again (the per-ball overlap is wanted now)
    SLEEP = "sleep"  #: ``(seconds)``: occupy the worker (tests)
    QUIT = "quit"  #: end the thread (queued by ``abort`` / ``shutdown``)


#: the commands whose failure is a bad parameter value, shown at its field rather than in a dialog
PARAM_COMMANDS = frozenset({Command.SET_PARAMS, Command.SET_CONFIG})


class RunKind(StrEnum):
    """What the user asked for: a Run (to the schedule's end) or Step / Step N (a number of steps)."""

    NONE = ""  #: no run asked for yet
    RUN = "run"
    STEPS = "steps"


class StopReason(StrEnum):
    """Why a run stopped: the run's final statuses (``engine.status.Status``) and the worker's own reasons."""

    PAUSED = "paused"  #: Pause (or a Pause that came after the Run was asked for)
    CONVERGED = "converged"
    NOT_CONVERGED = "not_converged"  #: ``packing.max_steps`` reached
    OVERLAP_TOO_LARGE = "overlap_too_large"
    NUMERICAL_ERROR = "numerical_error"  #: a step failed; :attr:`RunStopped.failure` says how
    RANDOM_WALK = "random_walk"  #: ``packing.max_steps = 0``
    INTERRUPTED = "interrupted"  #: Generate, Load, Reset or End step came during the run
    DONE = "done"  #: Step / Step N packed its steps
    STOPPED = "stopped"  #: no step could be taken (and nothing asked the run to stop)
    ERROR = "error"  #: the run command raised (a :class:`CommandError` comes with it)


class FailureKind(StrEnum):
    """How a packing step failed (``numerical_error``), decided by the worker where it sees the failure."""

    DIVERGED = "diverged"  #: the centres ran away: the neighbour list cannot hold them
    LONG_FIBER = "long_fiber"  #: a fiber spans more window periods than the neighbour list can hold
    NONFINITE = "nonfinite"  #: a step gave NaN or infinite values and was undone
    OTHER = "other"  #: any other reason (shown as the engine words it)


@dataclass(frozen=True, kw_only=True)
class WorkerEvent:
    """Base of the worker's events. ``name`` is the event's name (as in the log and the docs)."""

    name: ClassVar[str] = ""

    @property
    def data(self) -> dict[str, Any]:
        """The fields as a dict (for logs and debugging)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True, kw_only=True)
class Ready(WorkerEvent):
    """The kernels are loaded (or the warm-up failed; the kernels then compile on first use)."""

    name: ClassVar[str] = "ready"
    seconds: float  #: the warm-up's duration


@dataclass(frozen=True, kw_only=True)
class NewSystem(WorkerEvent):
    """A new system is the packer's (base of :class:`Generated`, :class:`Loaded`, :class:`Reset`)."""

    name: ClassVar[str] = "new_system"
    n_fibers: int
    n_balls: int
    config: Any  #: the packer's `engine.config.Config`
    gen: int  #: the worker's system counter (the snapshots' ``gen``)
    step: int
    end_step_done: bool

    @property
    def key(self) -> tuple[int, int, bool]:
        """(gen, step, end step done): the state as saved, opened or generated (compared for unsaved work)."""
        return (self.gen, self.step, self.end_step_done)


@dataclass(frozen=True, kw_only=True)
class Generated(NewSystem):
    name: ClassVar[str] = "generated"
    seconds: float = 0.0  #: the random walk's duration


@dataclass(frozen=True, kw_only=True)
class Loaded(NewSystem):
    name: ClassVar[str] = "loaded"
    path: str  #: the state file


@dataclass(frozen=True, kw_only=True)
class Reset(NewSystem):
    name: ClassVar[str] = "reset"


@dataclass(frozen=True, kw_only=True)
class RunStarted(WorkerEvent):
    name: ClassVar[str] = "run_started"
    kind: RunKind
    step: int


@dataclass(frozen=True, kw_only=True)
class RunStopped(WorkerEvent):
    """A run stopped. ``failure`` is set for :attr:`StopReason.NUMERICAL_ERROR` (``detail``: the engine's words).

    ``max_steps`` is the packer's ``packing.max_steps`` at the stop (the not-converged dialog names it),
    ``warning`` `engine.report.density_warning` of its configuration, for a request no hardcore packing holds
    (more steps will not help), and ``advice`` its `engine.report.related_path_warning` (more steps converge,
    with the fibers stretched).
    """

    name: ClassVar[str] = "run_stopped"
    reason: StopReason
    status: str  #: the runner's status (``engine.status.Status`` value; "" without a runner)
    step: int
    kind: RunKind
    detail: str = ""  #: the packer's ``status_reason`` (why a step failed), for the user
    failure: FailureKind | None = None
    max_steps: int | None = None
    warning: str = ""
    advice: str = ""


@dataclass(frozen=True, kw_only=True)
class Finished(WorkerEvent):
    """The schedule ended with a final status, or the end step was applied."""

    name: ClassVar[str] = "finished"
    status: str
    step: int
    max_overlap_limit: float  #: ``packing.max_overlap`` x the smallest radius
    total: float  #: the last step's total force
    stop_limit: float
    end_step_done: bool
    #: the orientation tensor asked for (``orientation.tensor``, or the beta distribution's) and the one reached
    #: (the fibers' chords, as ``report.json``'s final ``orientation_tensor``), 3 x 3 tuples; None: not measured
    orientation_target: tuple | None = None
    orientation_final: tuple | None = None
    #: what a converged packing kept of its random walk's structure, and the note on a missed band (``pack``'s
    #: lines, ``engine.report.structure_line``); empty otherwise
    structure: str = ""


@dataclass(frozen=True, kw_only=True)
class ParamsApplied(WorkerEvent):
    name: ClassVar[str] = "params_applied"
    values: Mapping[str, Any]  #: key (``rho`` for a packing key, ``estimators.every`` else) -> value
    step: int  #: they act from step ``step + 1``


@dataclass(frozen=True, kw_only=True)
class Done(WorkerEvent):
    """A :attr:`Command.CALL` function returned ``result``."""

    name: ClassVar[str] = "done"
    tag: str
    result: Any = None


@dataclass(frozen=True, kw_only=True)
class CommandError(WorkerEvent):
    """A command raised; ``message`` is the CLI's one line for it, ``key`` the configuration key it names."""

    name: ClassVar[str] = "error"
    title: str  #: the dialog's title ("Generate failed", ...)
    message: str
    command: Command | None = None  #: None: no command (an internal error)
    tag: str | None = None  #: the :attr:`Command.CALL` tag
    key: str = ""  #: ``ConfigError.key`` when the error names one

    @property
    def is_param_error(self) -> bool:
        """A live parameter the packer refused: shown at its field, not in a dialog."""
        return self.command in PARAM_COMMANDS
