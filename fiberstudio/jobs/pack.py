"""The ``pack`` job: random walk, packing, end step and every output file.

Shared by the ``pack`` command, sweeps and the reproduction scripts; it never
imports Qt.

Outputs in ``OUT/`` (SPEC 5): ``config.toml`` (fully resolved, with the seed),
``state.npz``, ``report.json``, ``history.csv``, ``snapshot.png``, and with
checkpoints ``checkpoint.npz`` (the state every N steps, written atomically).

The folder never mixes two runs: a fresh run leaves ``OUT`` as it is until it has something to keep (its first
checkpoint, or its results at the end); then, at once, the earlier run's files are removed and this run's
``config.toml`` written (:class:`_NewRun`). An interrupt (SIGINT, or SIGTERM in the ``pack`` command) becomes
:class:`PackInterrupted`, whose text says what ``OUT`` holds and how to resume it.

The ``pack`` command also passes an :class:`OutputGuard`: its rules for the output paths and the folder
(:func:`check_paths`, :func:`check_folder`), which sweeps and the Python API do not need.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shlex
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from engine.config import Config, dumps_toml, load_toml, save_toml
from engine.errors import ConfigError, StateError
from engine.files import remove_stale_temporaries, write_json
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.report import build_report, packing_warning, write_history_csv
from engine.runner import Observer, Runner
from engine.schedule import schedule_of
from engine.status import STATUSES, Status
from fiberstudio.jobs.lock import LOCK_NAME
from fiberstudio.outputs import check_target, probe_folder, same_file
from fiberstudio.progress import ProgressBar

EXIT_OK, EXIT_BAD_INPUT, EXIT_NOT_CONVERGED = 0, 2, 3
CHECKPOINT = "checkpoint.npz"
SNAPSHOT = "snapshot.png"
# every snapshot/export file name pack itself writes; stale ones not written by a run are removed by it
CONTACTS = "contacts.csv"  # the contacts CSV's name in a sweep's realization folder
OPTIONAL_OUTPUTS = (SNAPSHOT, "fibers.vtp", "fibers.csv", "fibers.stl", "fibers.ply", "fibers.tif", "fibers.vti",
                    "fibers.raw", "fibers.raw.json", CONTACTS)
#: the files of a run (besides the optional outputs), in the order a finished run writes them; report.json last
RUN_FILES = ("config.toml", "state.npz", "history.csv", "report.json")
#: every name pack itself writes (or removes) in OUT: no other output path may be one of them
OWN_NAMES = (*RUN_FILES, CHECKPOINT, *OPTIONAL_OUTPUTS, LOCK_NAME)


def exit_code(status: str) -> int:
    """Exit code of a finished run: 0 only for a converged hardcore packing (or a plain random walk)."""
    return EXIT_OK if Status(status).ok else EXIT_NOT_CONVERGED


@dataclass
class PackResult:
    status: str
    report: dict
    out: Path
    packer: Packer
    runner: Runner | None = None


@dataclass(frozen=True)
class OutputGuard:
    """The ``pack`` command's rules for its paths and its output folder (:func:`check_paths`, :func:`check_folder`).

    Attributes
    ----------
    inputs : mapping of str to path
        The files the run reads, by option (``{"config": "my.toml", "schedule": "rounds.toml"}``).
    outputs : mapping of str to path
        The output files given by the user besides ``OUT``, by option (``{"movie": "pack.mp4"}``; ``run_pack``'s
        ``contacts`` is added to them).
    overwrite : bool
        ``--overwrite``: start afresh in a folder that holds a resumable run or files of no Fiber Studio run.
    """

    inputs: Mapping[str, str | Path] = field(default_factory=dict)
    outputs: Mapping[str, str | Path] = field(default_factory=dict)
    overwrite: bool = False


class PackInterrupted(KeyboardInterrupt):
    """A run stopped by an interrupt (SIGINT; SIGTERM in the ``pack`` command), as the interrupt it is.

    Its text (``str(e)``, also :attr:`text`) says where the run stopped and what ``OUT`` holds now, and, when it
    holds a checkpoint to go on from, the ``fiberstudio pack --resume OUT`` command; the original interrupt is
    its ``__cause__``.
    """

    def __init__(self, out: Path, text: str) -> None:
        self.out = out
        self.text = text
        super().__init__(text)


@dataclass
class _Progress:
    """Where a run stands, for the line of an interruption: its runner once the random walk (or the checkpoint)
    is there, whether the earlier run in OUT was replaced by this one, whether the results are being written."""

    runner: Runner | None = None
    started: bool = False
    writing: bool = False


@dataclass
class Packing:
    """A packing done in memory (:func:`pack_config`): the runner (its packer and status), the report, and the
    error of a failed end step (also in ``report["error"]``)."""

    runner: Runner
    report: dict
    error: Exception | None = None


class StepProgress(Observer):
    """The progress bar of a packing (:class:`fiberstudio.progress.ProgressBar` over steps): the round, the total
    force against the stop limit (or the overlap against the round's target), the largest overlap and an estimate
    of the time left."""

    def __init__(self, runner: Runner, quiet: bool) -> None:
        self.runner = runner
        self.bar = ProgressBar(int(runner.max_steps), quiet=quiet, unit="step", initial=runner.packer.step_count)
        self.tail: deque = deque(maxlen=100)
        self._left = ("?", -math.inf)  # the last estimate of time_left and when it was made (it is refreshed 4x a s)

    def time_left(self) -> str:
        """The time the round in progress has left: the running minimum of log(total force) over the last steps,
        fitted by a line and extrapolated to the stop limit, and at most the round's steps left (a round that
        will not meet its stop ends by its budget or its stall rule: "<=Ns")."""
        if len(self.tail) < 20:
            return "?"
        tail = np.asarray(self.tail, dtype=np.float64)
        s, t = tail[:, 0], tail[:, 2]
        f = np.minimum.accumulate(tail[:, 1])
        limit = self.runner.packer.stop_limit()
        if f[-1] <= limit:
            return "0s"
        if not (f[-1] > 0.0 and limit > 0.0 and s[-1] > s[0]):
            return "?"
        per_step = (t[-1] - t[0]) / (s[-1] - s[0])
        x, y = s - s.mean(), np.log(f)
        slope = float(np.dot(x, y - y.mean()) / np.dot(x, x))  # least squares
        left = self.runner.round_steps_left
        need = (math.log(f[-1]) - math.log(limit)) / -slope if slope < 0.0 else math.inf
        if left is not None and need > left:
            return f"<={left * per_step:.0f}s"
        return "?" if not math.isfinite(need) else f"{need * per_step:.0f}s"

    def round_started(self, runner: Runner, index: int, rnd) -> None:
        self.tail.clear()
        self._left = ("?", -math.inf)

    def step(self, runner: Runner, rec) -> None:
        self.tail.append((rec.step, rec.total, time.perf_counter()))
        if self.bar.bar is None:
            return
        pk = runner.packer
        rd = runner.current_round
        name = runner.round_name
        if rd is not None and rd.stop == "overlap" and math.isfinite(runner.overlap_target):
            rmin = float(pk.system.r.min())
            what = f"overlap {rec.max_overlap / rmin:.3g} r_min -> {runner.overlap_target / rmin:.3g}"
        else:
            now = time.perf_counter()
            if now - self._left[1] >= 0.25:
                self._left = (self.time_left(), now)
            what = (f"force {rec.total:.4g}/{pk.stop_limit():.3g}, overlap {rec.max_overlap:.3g}, "
                    f"left~{self._left[0]}")
        self.bar.note(f"{name}: {what}" if name else what, width=200)
        self.bar.set(rec.step)

    def close(self) -> None:
        self.bar.set(self.runner.packer.step_count)
        self.bar.close()


class _Checkpoints(Observer):
    """Writes ``checkpoint.npz`` (the state and the runner's position) every ``every`` steps; before the first one,
    ``begin`` (a fresh run's :class:`_NewRun`) replaces the earlier run in the folder, in one uninterrupted step
    with that checkpoint."""

    def __init__(self, path: Path, every: int, start: int, begin: _NewRun | None = None) -> None:
        self.path, self.every, self.last = path, int(every), int(start)
        self.begin = begin

    def step(self, runner: Runner, rec) -> None:
        if self.every and runner.packer.step_count - self.last >= self.every:
            begin = self.begin if self.begin is not None and not self.begin.done else None
            with _uninterrupted() if begin is not None else contextlib.nullcontext():
                if begin is not None:
                    begin()
                _write(self.path, lambda: runner.save(str(self.path)))
            self.last = runner.packer.step_count


class _NewRun:
    """Replaces the earlier run in ``outp`` by this one, once: removes the earlier run's files (its results, its
    checkpoint, its optional outputs and the user's own output files in the folder, ``extra``), then writes this
    run's ``config.toml``. Called when the run first has something to keep (its first checkpoint, or its
    results), so that an interrupted run before that leaves the folder as it was, and never a mix of the two."""

    def __init__(self, outp: Path, cfg: Config, extra: Sequence[Path] = (), progress: _Progress | None = None) -> None:
        self.outp, self.cfg, self.extra = outp, cfg, tuple(extra)
        self.progress = progress
        self.done = False

    def __call__(self) -> None:
        if self.done:
            return
        with _uninterrupted():
            # report.json first: from then on the folder no longer claims a finished run
            names = ("report.json", "state.npz", "history.csv", CHECKPOINT, *OPTIONAL_OUTPUTS)
            for p in (*(self.outp / n for n in names), *self.extra):
                _remove(p)
            _write(self.outp / "config.toml", lambda: save_toml(self.cfg, self.outp / "config.toml"))
            self.done = True
            if self.progress is not None:
                self.progress.started = True


def _remove(path: Path) -> None:
    """Remove an earlier run's file (a folder of that name is left alone); a file that stays is one error."""
    try:
        if not path.is_dir():
            path.unlink(missing_ok=True)
    except OSError as e:
        raise ConfigError(str(path), None, f"cannot remove the earlier run's file: {e.strerror or e}") from None


@contextlib.contextmanager
def _uninterrupted() -> Iterator[None]:
    """Hold SIGINT and SIGTERM (those a Python handler takes) until the block is done, then raise as their
    handler would: a step of the output folder that must not be cut in two (the earlier run removed, this run's
    config.toml and first checkpoint written). Outside the main thread no handler can be set: the block runs as
    it is. An exception of the block wins over a held signal."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[tuple[int, Any]] = []
    old: dict[int, Callable] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(sig)
        if callable(handler):
            old[sig] = handler
            signal.signal(sig, lambda signum, frame: held.append((signum, frame)))
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if held:
        signum, frame = held[0]
        old[signum](signum, frame)


class _Callback(Observer):
    """``fn(packer, record)`` after every step."""

    def __init__(self, fn: Callable) -> None:
        self.fn = fn

    def step(self, runner: Runner, rec) -> None:
        self.fn(runner.packer, rec)


def prepare_out(out: str | Path) -> Path:
    p = Path(out)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(str(p), None, f"cannot create output folder: {e.strerror}") from None
    return p


def _export_names(fmt: str) -> tuple[str, ...]:
    name = f"fibers.{'tif' if fmt == 'tiff' else fmt}"
    return (name, name + ".json") if fmt == "raw" else (name,)


def _output_names(*, config: bool, checkpoint: bool, snapshot: bool, exports: tuple[str, ...]) -> list[str]:
    names = (["config.toml"] if config else []) + ["state.npz", "report.json", "history.csv"]
    names += [CHECKPOINT] if checkpoint else []
    names += [SNAPSHOT] if snapshot else []
    for fmt in exports:
        names += _export_names(fmt)
    return names


def check_outputs(outp: Path, names: list[str]) -> None:
    """Fail early, before any work, if the folder or one of the output files cannot be written.

    Raises
    ------
    ConfigError
        Keyed by the path: an output name that is an existing directory, or a folder that refuses a new file.
    """
    for name in names:
        p = outp / name
        if p.is_dir():
            raise ConfigError(str(p), None, "is a directory, cannot write the output file")
    try:
        probe_folder(outp, "pack")
    except OSError as e:
        raise ConfigError(str(outp), None, f"cannot write in the output folder: {e.strerror or e}") from None


def _resolved(path: str | Path) -> Path:
    return Path(os.path.realpath(os.path.expanduser(str(path))))


def _option(key: str) -> str:
    return "CONFIG.toml" if key == "config" else f"--{key}"


def check_paths(out: str | Path, inputs: Mapping[str, str | Path | None],
                outputs: Mapping[str, str | Path | None]) -> None:
    """Refuse, before anything is written, an output path that would overwrite an input, another output, or a
    file pack itself writes (or removes) in ``out``.

    Parameters
    ----------
    out : path
        The output folder (it need not exist yet).
    inputs : mapping of str to path or None
        The files the run reads, by option (``config``, ``schedule``); an input may be no file pack writes in
        ``out`` but ``config.toml`` (:func:`check_folder` decides on that one).
    outputs : mapping of str to path or None
        The user's output files, by option (``contacts``, ``movie``); None: not given. ``contacts`` may be
        ``out/contacts.csv``, the name a sweep gives it.

    Raises
    ------
    ConfigError
        Keyed by the option, naming the path and what it would overwrite.
    """
    folder = _resolved(out)
    seen: list[tuple[str, Path]] = []
    for key, path in inputs.items():
        if path is None:
            continue
        p = _resolved(path)
        if p.parent == folder and p.name in OWN_NAMES and p.name != "config.toml":
            raise ConfigError(key, None, f"{path} is {p.name}, a file pack itself writes (or removes) in the output "
                                         f"folder {out}: move it out of the folder, or give another -o folder")
        seen.append((key, p))
    for key, path in outputs.items():
        if path is None:
            continue
        p = _resolved(path)
        for other, q in seen:
            if same_file(p, q):
                what = "the input config" if other == "config" else f"the {_option(other)} file"
                verb = "read by this run" if other in inputs else "written by this run too"
                raise ConfigError(key, None, f"{path} is also {what} ({verb}); give {_option(key)} a path of its own")
        own = tuple(n for n in OWN_NAMES if not (key == "contacts" and n == CONTACTS))
        if p.parent == folder and p.name in own:
            raise ConfigError(key, None, f"{path} would overwrite {p.name}, a file pack itself writes (or removes) "
                                         f"in the output folder {out}; give {_option(key)} another file name")
        seen.append((key, p))


def read_report(folder: str | Path) -> dict | None:
    """``folder/report.json`` as a dict; None where it is missing, unreadable or not a JSON object."""
    try:
        rep = json.loads((Path(folder) / "report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return rep if isinstance(rep, dict) else None


def _run_report(outp: Path) -> dict | None:
    """The ``report.json`` of a pack run in ``outp`` (a JSON object with a known status), else None."""
    rep = read_report(outp)
    return rep if rep is not None and rep.get("status") in STATUSES else None


def _checkpoint_step(ck: Path) -> int | None:
    """The step of a checkpoint (its metadata only), None when it cannot be read."""
    try:
        with np.load(ck, allow_pickle=False) as z:
            meta = json.loads(str(z["meta_json"]))
        return int(meta["step"])
    except Exception:  # any damage: the step is only shown
        return None


def _resumable(outp: Path, rep: dict | None) -> bool:
    """``outp`` holds a checkpoint that a ``--resume`` would go on from: of a run that did not finish (no report,
    or one older than the checkpoint), that failed in its end step, or that ended without a usable result."""
    ck = outp / CHECKPOINT
    if not ck.is_file():
        return False
    if rep is None or "error" in rep or not Status(rep["status"]).ok:
        return True
    try:
        return ck.stat().st_mtime_ns > (outp / "report.json").stat().st_mtime_ns
    except OSError:
        return True


def _foreign_entries(outp: Path, exempt: Sequence[Path]) -> list[str]:
    """The entries of ``outp`` that make it a non-empty folder: all but hidden ones (pack never writes, replaces
    or removes a dot file but its own lock and temporaries) and the run's own inputs and output files."""
    names = []
    for p in sorted(outp.iterdir()):
        if p.name.startswith(".") or any(same_file(_resolved(p), e) for e in exempt):
            continue
        names.append(p.name + ("/" if p.is_dir() else ""))
    return names


def check_folder(outp: Path, cfg: Config | None, guard: OutputGuard, *, resume: bool) -> None:
    """The ``pack`` command's rules for its output folder, checked under its lock before anything is written.

    * ``--resume OUT`` needs ``OUT/checkpoint.npz`` (without one it would pack from the start again).
    * The input config may be ``OUT/config.toml`` only if pack would write it unchanged (a finished run's own
      resolved config, packed again in its folder); its ``--overwrite`` does not change that.
    * Without ``--overwrite``: a folder holding a run to go on from (:func:`_resumable`) is refused, naming
      ``--resume``; so is a non-empty folder (hidden files, the run's inputs and output files aside) with no
      Fiber Studio run in it (no ``report.json`` written by pack). A finished run's folder may be packed into
      again: that run is replaced.

    Raises
    ------
    ConfigError
        Keyed ``resume``, ``config`` or ``out``; one line naming the folder and what to do.
    """
    q = shlex.quote(str(outp))
    if resume:
        if not (outp / CHECKPOINT).is_file():
            rep = _run_report(outp)
            ended = f" (its run ended {rep['status']} after {rep.get('steps')} steps)" if rep else ""
            raise ConfigError("resume", None, f"{outp} has no {CHECKPOINT}, nothing to resume{ended}; to pack its "
                                              f"config again from the start: fiberstudio pack "
                                              f"{shlex.quote(str(outp / 'config.toml'))} -o NEW_FOLDER")
        return
    assert cfg is not None
    src = guard.inputs.get("config")
    target = outp / "config.toml"
    if src is not None and same_file(_resolved(src), _resolved(target)):
        try:
            same = target.read_text(encoding="utf-8") == dumps_toml(cfg)
        except (OSError, UnicodeDecodeError):
            same = False
        if not same:
            raise ConfigError("config", None, f"{src} is the output folder's config.toml, which pack replaces with "
                                              "this run's resolved config: copy it out of the folder, or give "
                                              "another -o folder")
    if guard.overwrite:
        return
    rep = _run_report(outp)
    if _resumable(outp, rep):
        step = _checkpoint_step(outp / CHECKPOINT)
        at = f", step {step}" if step is not None else ""
        what = (f"a run that ended {rep['status']}" + (" with an error" if "error" in rep else "")
                if rep is not None else "an unfinished run")
        raise ConfigError("out", None, f"{outp} holds {what} with a checkpoint to go on from ({CHECKPOINT}{at}): "
                                       f"continue it with: fiberstudio pack --resume {q}, or start afresh with "
                                       "--overwrite (its checkpoint is removed)")
    if rep is None:
        exempt = [_resolved(p) for p in (*guard.inputs.values(), *guard.outputs.values()) if p is not None]
        others = _foreign_entries(outp, exempt)
        if others:
            shown = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
            raise ConfigError("out", None, f"{outp} is not empty ({shown}) and holds no Fiber Studio run (no "
                                           "report.json written by pack): give a new or empty folder, or "
                                           "--overwrite to pack into it (its files named like pack's outputs are "
                                           "replaced or removed, the others kept)")


def _interrupted_text(outp: Path, progress: _Progress, resume: bool) -> str:
    """Where an interrupted run stopped and what ``outp`` holds now (:class:`PackInterrupted`'s text)."""
    runner = progress.runner
    where = (f"at step {runner.packer.step_count}" if runner is not None
             else "while loading the checkpoint" if resume else "before the packing started")
    ck = outp / CHECKPOINT
    step = _checkpoint_step(ck) if ck.is_file() else None
    ck_text = f"{CHECKPOINT} (step {step})" if step is not None else CHECKPOINT
    hint = ck.is_file()
    if progress.writing:
        present = [n for n in (*RUN_FILES, *OPTIONAL_OUTPUTS) if (outp / n).is_file()]
        kept = f"the results were being written: {outp} holds this run's " + ", ".join(present or ["nothing"])
        if hint:
            kept += f" and its {ck_text}"
        else:
            kept += "; the rest was not written" + ("" if "report.json" in present else
                                                    ": pack it again there with --overwrite")
    elif progress.started:
        kept = f"{outp} holds this run's config.toml" + (f" and {ck_text}" if hint else " only")
    else:
        rep = _run_report(outp)
        hint = _resumable(outp, rep)
        if rep is not None or hint:
            kept = f"nothing of this run was written; {outp} still holds its earlier run, unchanged"
        else:
            kept = f"nothing of this run was written in {outp}"
    if hint:
        kept += f"; continue it with: fiberstudio pack --resume {shlex.quote(str(outp))}"
    return f"{where}: {kept}"


def _write(path: Path, write: Callable[[], None]) -> None:
    """Run an (atomic) write of ``path``; an OSError becomes ``ConfigError(path, strerror)``, without a tmp file."""
    try:
        write()  # every writer (save_state, save_toml, engine.files.atomic_write) removes its own tmp file
    except OSError as e:
        raise ConfigError(str(path), None, e.strerror or str(e)) from None


def _check_resume_config(cfg: Config, ck: Path) -> None:
    """The folder's config.toml must agree with the checkpoint's own config in every key that shapes the fibers.

    Packing keys may differ (a run is resumed with more ``packing.max_steps``, say); a changed seed, window or
    fiber key would pack the checkpoint's fibers under a config that does not describe them.

    Raises
    ------
    ConfigError
        Keyed ``resume``, naming the first differing key and both values.
    """
    import json

    import numpy as np

    from engine.config import FIELDS, loads_toml

    # only the metadata member (an npz member is read on access): Packer.load reads and checks the whole file next
    try:
        with np.load(ck, allow_pickle=False) as z:
            meta = json.loads(str(z["meta_json"])) if "meta_json" in z.files else {}
    except Exception:  # unreadable or corrupt: Packer.load reports it, with its own checks
        return
    if not isinstance(meta, dict) or not isinstance(meta.get("config_toml"), str):
        return
    own = loads_toml(meta["config_toml"], name=str(ck))
    for f in FIELDS.values():
        if f.shapes_fibers and own.get(f.key) != cfg.get(f.key):
            raise ConfigError("resume", str(ck.parent),
                              f"config.toml has {f.key} = {cfg.get(f.key)!r} but the checkpoint was packed with "
                              f"{own.get(f.key)!r}; this key shapes the fibers: put it back, or start a new run "
                              "without --resume")


def run_pack(cfg: Config | None, out: str | Path, *, quiet: bool = True, checkpoint_every: int = 0,
             resume: bool = False, snapshot: bool = True, exports: tuple[str, ...] = (),
             on_step: Callable | None = None, observers: Sequence[Observer] = (),
             contacts: str | Path | None = None, warn: Callable[[str], None] | None = None,
             guard: OutputGuard | None = None) -> PackResult:
    """Generate (or resume), pack, finish and write every output.

    A fresh run changes nothing in ``out`` until it has something to keep: its first checkpoint, or its results
    at the end; then the earlier run's files are removed and this run's ``config.toml`` is written, in one
    uninterrupted step (see the module docstring).

    Parameters
    ----------
    cfg : Config or None
        The configuration (ignored, and may be None, when resuming).
    out : path
        Output folder (created).
    quiet : bool
        No progress bar.
    checkpoint_every : int
        Write ``checkpoint.npz`` every this many steps (0: never).
    resume : bool
        Continue from ``out/checkpoint.npz`` with ``out/config.toml``.
    snapshot : bool
        Render ``snapshot.png`` (skipped with a warning if rendering fails).
    exports : tuple of str
        Extra files: any of ``vtp``, ``stl``, ``ply``, ``tiff``, ``vti``, ``raw``.
    on_step : callable, optional
        Extra callback ``(packer, record)``.
    observers : sequence of engine.runner.Observer
        More observers of the runner, after the progress bar and the checkpoints (a movie:
        `fiberstudio.movie.MovieObserver`).
    contacts : path, optional
        Also write the contacts CSV there (`engine.contacts.write_contacts_csv`: one row per contact at
        ``analysis.contact_distance``); checked before the random walk, and never one of pack's own files in
        ``out`` (:func:`check_paths`) but ``contacts.csv``.
    warn : callable, optional
        Told, once the random walk of a fresh run succeeded and before it is packed, of a request no hardcore
        packing holds, or of a ``packing.related_path`` that only stretched fibers can be accepted with
        (`engine.report.packing_warning`).
    guard : OutputGuard, optional
        The ``pack`` command's rules (:func:`check_paths` for its inputs and outputs, :func:`check_folder`),
        checked before anything is written; without it (sweeps, scripts) only ``contacts`` is checked.

    Raises
    ------
    ConfigError
        Bad input (an output path, the folder, the config, the checkpoint), before anything is written.
    PackInterrupted
        SIGINT (or the ``pack`` command's SIGTERM) during the run: its text says what ``out`` holds.
    """
    outp = Path(out)
    if resume and not (outp / "config.toml").exists():  # before creating anything
        raise ConfigError("resume", str(outp), "no config.toml in this folder; nothing to resume")
    outputs = {"contacts": contacts, **(guard.outputs if guard is not None else {})}
    check_paths(outp, guard.inputs if guard is not None else {}, outputs)  # before creating anything
    outp = prepare_out(outp)
    from fiberstudio.jobs.lock import acquire

    progress = _Progress()
    try:
        lock = acquire(outp, "fiberstudio pack")  # one writer per folder (fiberstudio/lock.py)
        try:
            return _run_pack_locked(cfg, outp, quiet=quiet, checkpoint_every=checkpoint_every, resume=resume,
                                    snapshot=snapshot, exports=exports, on_step=on_step, observers=observers,
                                    contacts=contacts, warn=warn, guard=guard, progress=progress,
                                    targets=[Path(p) for p in outputs.values() if p is not None])
        finally:
            lock.release()
    except BaseException as e:  # what the folder holds is read once the lock is gone (it only reads)
        interrupt = interrupt_of(e)
        if interrupt is None or isinstance(e, PackInterrupted):
            raise
        raise PackInterrupted(outp, _interrupted_text(outp, progress, resume)) from interrupt


def interrupt_of(e: BaseException) -> KeyboardInterrupt | None:
    """The interrupt ``e`` is, or that caused it: a signal handler's exception raised inside a numba dispatcher
    comes out as ``SystemError: ... returned a result with an exception set``, the interrupt its cause."""
    seen: BaseException | None = e
    for _ in range(8):
        if seen is None:
            return None
        if isinstance(seen, KeyboardInterrupt):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None


def _run_pack_locked(cfg: Config | None, outp: Path, *, quiet: bool, checkpoint_every: int, resume: bool,
                     snapshot: bool, exports: tuple[str, ...], on_step: Callable | None,
                     observers: Sequence[Observer] = (), contacts: str | Path | None = None,
                     warn: Callable[[str], None] | None = None, guard: OutputGuard | None = None,
                     progress: _Progress | None = None, targets: Sequence[Path] = ()) -> PackResult:
    """The body of :func:`run_pack`, run while ``outp`` is locked."""
    t_start = time.perf_counter()
    progress = progress if progress is not None else _Progress()
    # nothing in OUT is touched before every output is known to be writable, and (for a fresh run) before
    # the run has something to keep: a bad config or an interrupt never costs an old run a file
    check_outputs(outp, _output_names(config=not resume, checkpoint=bool(checkpoint_every), snapshot=snapshot,
                                      exports=exports))
    check_contacts_path(contacts)
    if guard is not None:
        check_folder(outp, cfg, guard, resume=resume)
    remove_stale_temporaries(outp)  # left by a writer killed inside an atomic write (a checkpoint, an export)
    new_run: _NewRun | None = None
    if resume:
        progress.started = True  # the folder's run is this one
        ck = outp / CHECKPOINT
        cfg = load_toml(outp / "config.toml")
        if ck.exists():
            _check_resume_config(cfg, ck)
            runner = Runner.load(str(ck), cfg)
            _restore_last(runner.packer)
        else:  # only without the command's guard, which refuses it
            runner = Runner(Packer(random_walk(cfg), cfg))
    else:
        assert cfg is not None
        schedule_of(cfg)  # an unknown schedule is refused before the random walk
        system = random_walk(cfg)
        runner = Runner(Packer(system, cfg))
        if warn is not None and (text := packing_warning(cfg)):
            warn(text)
        # the earlier run (and its checkpoint: never resume a new config from it) goes when this one has a file
        # to keep; the user's own output files in the folder go with it
        mine = [p for p in targets if _resolved(p).parent == _resolved(outp)]
        new_run = _NewRun(outp, cfg, mine, progress)
    progress.runner = runner
    packer = runner.packer
    extra: list[Observer] = [_Checkpoints(outp / CHECKPOINT, checkpoint_every, packer.step_count, new_run)]
    if on_step is not None:
        extra.append(_Callback(on_step))
    initial, end_error = _drive(runner, quiet, [*extra, *observers])
    status = runner.status
    report = _report(runner, initial, end_error, t_start)
    if new_run is not None:
        new_run()
    progress.writing = True
    _write_results(outp, runner, report, end_error, quiet=quiet, snapshot=snapshot, exports=exports,
                   contacts=contacts, raise_error=True)
    return PackResult(str(status), report, outp, packer, runner)


def _drive(runner: Runner, quiet: bool, observers: Sequence[Observer]) -> tuple[dict | None, Exception | None]:
    """Run the runner (its rounds, the acceptance test and the end step) with the progress bar and ``observers``;
    returns the random walk's estimator record and the error of a failed end step (the packing is kept)."""
    packer = runner.packer
    initial = dict(packer.history.records[0]) if packer.history.records else None
    prog = StepProgress(runner, quiet)
    runner.observers += [prog, *observers]
    end_error: Exception | None = None
    try:
        try:
            runner.run()
        except (ValueError, RuntimeError, ArithmeticError) as e:  # e.g. the end step failed: keep the packing
            end_error = e
    finally:
        prog.close()
    return initial, end_error


def _report(runner: Runner, initial: dict | None, end_error: Exception | None, t_start: float) -> dict:
    report = build_report(runner, initial=initial, seconds=runner.packer.seconds)
    report["wall_seconds"] = time.perf_counter() - t_start
    if end_error is not None:
        report["error"] = _error_text(end_error)
    return report


def _write_results(outp: Path, runner: Runner, report: dict, end_error: Exception | None, *, quiet: bool,
                   snapshot: bool, exports: tuple[str, ...], contacts: str | Path | None,
                   raise_error: bool) -> None:
    """Write a finished run's files into ``outp``: ``state.npz``, ``history.csv``,
    ``report.json``, and unless the end step failed the snapshot, the exports and the contacts CSV; remove the
    optional outputs of an earlier run that this one did not write; re-raise a failed end step (``raise_error``)."""
    packer = runner.packer
    _write(outp / "state.npz", lambda: runner.save(str(outp / "state.npz")))
    _write(outp / "history.csv", lambda: write_history_csv(packer, outp / "history.csv"))
    _write(outp / "report.json", lambda: write_json(outp / "report.json", report))  # last: the run is complete
    written: set[str] = set()
    if end_error is None:
        if snapshot and _snapshot(packer, outp / SNAPSHOT, quiet):
            written.add(SNAPSHOT)
        for fmt in exports:
            _export(packer, outp, fmt)
            written.update(_export_names(fmt))
        if contacts is not None:
            write_contacts(packer, contacts)
            if Path(contacts).resolve() == (outp / CONTACTS).resolve():
                written.add(CONTACTS)
    for name in OPTIONAL_OUTPUTS:  # a snapshot or export of an earlier run in this folder shows another state
        if name not in written:
            with contextlib.suppress(OSError):
                (outp / name).unlink(missing_ok=True)
    if end_error is not None and raise_error:
        if isinstance(end_error, (ConfigError, StateError)):
            raise end_error
        raise ConfigError("finish", None, f"{_error_text(end_error)}; the packed state was written to {outp}") \
            from end_error


def pack_config(cfg: Config, *, quiet: bool = True, observers: Sequence[Observer] = ()) -> Packing:
    """Random walk, packing and end step of ``cfg`` in memory, as :func:`run_pack` does them, writing nothing
    (the Python API's ``fiberstudio.pack``; :func:`save_run` writes the files afterwards)."""
    t_start = time.perf_counter()
    schedule_of(cfg)  # an unknown schedule is refused before the random walk
    runner = Runner(Packer(random_walk(cfg), cfg))
    initial, end_error = _drive(runner, quiet, observers)
    return Packing(runner, _report(runner, initial, end_error, t_start), end_error)


def save_run(runner: Runner, report: dict, out: str | Path, *, snapshot: bool = True, exports: tuple[str, ...] = (),
             contacts: str | Path | None = None, quiet: bool = True, overwrite: bool = False) -> Path:
    """Write the files :func:`run_pack` writes for a run done in memory (:func:`pack_config`) into ``out``:
    ``config.toml``, ``state.npz``, ``report.json``, ``history.csv``, the snapshot, the exports and the contacts
    CSV. The folder rules are ``pack``'s (:func:`check_folder`): a new or empty folder, or a finished run's, which
    is replaced; a folder holding a run ``--resume`` could continue, or files of no Fiber Studio run, only with
    ``overwrite`` (its checkpoint is then removed). Returns the folder."""
    outp = prepare_out(out)
    from fiberstudio.jobs.lock import acquire

    lock = acquire(outp, "fiberstudio pack")
    try:
        check_outputs(outp, _output_names(config=True, checkpoint=False, snapshot=snapshot, exports=exports))
        check_paths(outp, {}, {"contacts": contacts})
        check_contacts_path(contacts)
        cfg = runner.packer.config
        check_folder(outp, cfg, OutputGuard(outputs={"contacts": contacts} if contacts else {},
                                            overwrite=overwrite), resume=False)
        ck = outp / CHECKPOINT
        _write(ck, lambda: ck.unlink(missing_ok=True))
        _write(outp / "config.toml", lambda: save_toml(cfg, outp / "config.toml"))
        error = RuntimeError(report["error"]) if report.get("error") else None
        _write_results(outp, runner, report, error, quiet=quiet, snapshot=snapshot, exports=exports,
                       contacts=contacts, raise_error=False)
    finally:
        lock.release()
    return outp


def check_contacts_path(path: str | Path | None) -> None:
    """A contacts CSV path that cannot be written is refused before any work (key ``contacts``)."""
    if path is None:
        return
    check_target(path, key="contacts")


def write_contacts(packer: Packer, path: str | Path) -> int:
    """The contacts CSV of a packed system (contacts at ``analysis.contact_distance``, as in ``report.json``),
    written atomically; returns the number of contacts."""
    from engine.contacts import find_contacts, write_contacts_csv
    from engine.report import contact_distance

    found = find_contacts(packer.system, contact_distance(packer.config, packer.system))
    _write(Path(path), lambda: write_contacts_csv(found, path))
    return len(found)


def _error_text(e: Exception) -> str:
    if isinstance(e, (ConfigError, StateError)):
        return f"{e.key}: {e.reason}"
    return f"{type(e).__name__}: {e}".replace("\n", " ")


def _restore_last(packer: Packer) -> None:
    """Set ``packer.last`` from the resumed history, so the report's force strengths match an uninterrupted run."""
    h = packer.history
    if packer.last is None and len(h):
        from engine.packer import StepRecord

        packer.last = StepRecord(int(h.step[-1]), h.repulsion[-1], h.recover[-1], h.total[-1], h.max_overlap[-1],
                                 int(h.overlap_pairs[-1]), bool(packer.converged))


def _snapshot(packer: Packer, path: Path, quiet: bool) -> bool:
    """Render ``snapshot.png``; True if written."""
    try:
        from fiberstudio.jobs.render import render_system
    except ImportError:
        return False
    try:
        render_system(packer.system, str(path), size=(800, 600))
    except Exception as e:  # rendering is a convenience; never lose the packing over it
        if not quiet:
            print(f"warning: snapshot.png not written: {e}", file=sys.stderr)
        return False
    return True


EXPORT_FORMATS = ("vtp", "csv", "stl", "ply", "tiff", "vti", "raw")


def parse_exports(text: str | None) -> tuple[str, ...]:
    if not text:
        return ()
    items = tuple(t.strip().lower() for t in text.split(",") if t.strip())
    for t in items:
        if t not in EXPORT_FORMATS:
            raise ConfigError("export", t, "must be a comma-separated list of " + ", ".join(EXPORT_FORMATS))
    return items


def _export(packer: Packer, outp: Path, fmt: str) -> None:
    from fiberstudio.jobs import export as ex

    target = outp / f"fibers.{'tif' if fmt == 'tiff' else fmt}"
    if fmt == "vtp":
        ex.export_vtp(packer.system, str(target))
    elif fmt == "csv":  # unwrapped centre lines fiber_id,x,y,z,radius, as `fiberstudio fit` reads them
        from fiberstudio.centrelines import write_csv

        write_csv(packer.system, target)
    elif fmt in ("stl", "ply"):
        ex.export_tubes(packer.system, str(target), fmt=fmt)
    else:
        ex.export_voxels(packer.system, str(target), fmt=fmt,
                         voxel_size=packer.config.estimators.voxel_size or None)


__all__ = ["run_pack", "PackResult", "Packing", "OutputGuard", "PackInterrupted", "check_folder", "check_paths",
           "interrupt_of", "exit_code", "pack_config", "parse_exports", "read_report", "save_run", "write_contacts",
           "StateError"]
