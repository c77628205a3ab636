"""The ``pack`` job: random walk, packing, end step and every output file.

Shared by the ``pack`` command, sweeps and the reproduction scripts; it never
imports Qt.

Outputs in ``OUT/`` (SPEC 5): ``config.toml`` (fully resolved, with the seed),
``state.npz``, ``report.json``, ``history.csv``, ``snapshot.png``, and with
checkpoints ``checkpoint.npz`` (the state every N steps, written atomically).
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.config import Config, load_toml, save_toml
from engine.errors import ConfigError, StateError
from engine.files import remove_stale_temporaries, write_json
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.report import build_report, density_warning, write_history_csv
from engine.runner import Observer, Runner
from engine.schedule import schedule_of
from engine.status import Status
from fiberstudio.outputs import check_target, probe_folder
from fiberstudio.progress import ProgressBar

EXIT_OK, EXIT_BAD_INPUT, EXIT_NOT_CONVERGED = 0, 2, 3
CHECKPOINT = "checkpoint.npz"
SNAPSHOT = "snapshot.png"
# every snapshot/export file name pack itself writes; stale ones not written by a run are removed by it
CONTACTS = "contacts.csv"  # the contacts CSV's name in a sweep's realization folder
OPTIONAL_OUTPUTS = (SNAPSHOT, "fibers.vtp", "fibers.csv", "fibers.stl", "fibers.ply", "fibers.tif", "fibers.vti",
                    "fibers.raw", "fibers.raw.json", CONTACTS)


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
    """Writes ``checkpoint.npz`` (the state and the runner's position) every ``every`` steps."""

    def __init__(self, path: Path, every: int, start: int) -> None:
        self.path, self.every, self.last = path, int(every), int(start)

    def step(self, runner: Runner, rec) -> None:
        if self.every and runner.packer.step_count - self.last >= self.every:
            _write(self.path, lambda: runner.save(str(self.path)))
            self.last = runner.packer.step_count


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
             contacts: str | Path | None = None, warn: Callable[[str], None] | None = None) -> PackResult:
    """Generate (or resume), pack, finish and write every output.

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
        ``analysis.contact_distance``); checked before the random walk.
    warn : callable, optional
        Told, once the random walk of a fresh run succeeded and before it is packed, of a request no hardcore
        packing holds (`engine.report.density_warning`).
    """
    outp = Path(out)
    if resume and not (outp / "config.toml").exists():  # before creating anything
        raise ConfigError("resume", str(outp), "no config.toml in this folder; nothing to resume")
    outp = prepare_out(outp)
    from fiberstudio.jobs.lock import acquire

    lock = acquire(outp, "fiberstudio pack")  # one writer per folder (fiberstudio/lock.py)
    try:
        return _run_pack_locked(cfg, outp, quiet=quiet, checkpoint_every=checkpoint_every, resume=resume,
                                snapshot=snapshot, exports=exports, on_step=on_step, observers=observers,
                                contacts=contacts, warn=warn)
    finally:
        lock.release()


def _run_pack_locked(cfg: Config | None, outp: Path, *, quiet: bool, checkpoint_every: int, resume: bool,
                     snapshot: bool, exports: tuple[str, ...], on_step: Callable | None,
                     observers: Sequence[Observer] = (), contacts: str | Path | None = None,
                     warn: Callable[[str], None] | None = None) -> PackResult:
    """The body of :func:`run_pack`, run while ``outp`` is locked."""
    t_start = time.perf_counter()
    # nothing in OUT is touched before every output is known to be writable, and (for a fresh run) before
    # the random walk succeeded: a bad config never costs an old run its config.toml or checkpoint
    check_outputs(outp, _output_names(config=not resume, checkpoint=bool(checkpoint_every), snapshot=snapshot,
                                      exports=exports))
    check_contacts_path(contacts)
    remove_stale_temporaries(outp)  # left by a writer killed inside an atomic write (a checkpoint, an export)
    if resume:
        ck = outp / CHECKPOINT
        cfg = load_toml(outp / "config.toml")
        if ck.exists():
            _check_resume_config(cfg, ck)
            runner = Runner.load(str(ck), cfg)
            _restore_last(runner.packer)
        else:
            runner = Runner(Packer(random_walk(cfg), cfg))
    else:
        assert cfg is not None
        schedule_of(cfg)  # an unknown schedule is refused before the random walk
        system = random_walk(cfg)
        runner = Runner(Packer(system, cfg))
        if warn is not None and (text := density_warning(cfg)):
            warn(text)
        ck = outp / CHECKPOINT
        # never resume a new config from an old run's checkpoint
        _write(ck, lambda: ck.unlink(missing_ok=True))
        _write(outp / "config.toml", lambda: save_toml(cfg, outp / "config.toml"))
    packer = runner.packer
    extra: list[Observer] = [_Checkpoints(outp / CHECKPOINT, checkpoint_every, packer.step_count)]
    if on_step is not None:
        extra.append(_Callback(on_step))
    initial, end_error = _drive(runner, quiet, [*extra, *observers])
    status = runner.status
    report = _report(runner, initial, end_error, t_start)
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
    """Write a finished run's files into ``outp``: ``state.npz``, ``report.json``,
    ``history.csv``, and unless the end step failed the snapshot, the exports and the contacts CSV; remove the
    optional outputs of an earlier run that this one did not write; re-raise a failed end step (``raise_error``)."""
    packer = runner.packer
    _write(outp / "state.npz", lambda: runner.save(str(outp / "state.npz")))
    _write(outp / "report.json", lambda: write_json(outp / "report.json", report))
    _write(outp / "history.csv", lambda: write_history_csv(packer, outp / "history.csv"))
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
             contacts: str | Path | None = None, quiet: bool = True) -> Path:
    """Write the files :func:`run_pack` writes for a run done in memory (:func:`pack_config`) into ``out``:
    ``config.toml``, ``state.npz``, ``report.json``, ``history.csv``, the snapshot, the exports and the contacts
    CSV; a checkpoint of an earlier run in the folder is removed. Returns the folder."""
    outp = prepare_out(out)
    from fiberstudio.jobs.lock import acquire

    lock = acquire(outp, "fiberstudio pack")
    try:
        check_outputs(outp, _output_names(config=True, checkpoint=False, snapshot=snapshot, exports=exports))
        check_contacts_path(contacts)
        cfg = runner.packer.config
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


__all__ = ["run_pack", "PackResult", "Packing", "exit_code", "pack_config", "parse_exports", "save_run",
           "write_contacts", "StateError"]
