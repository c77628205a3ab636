"""``fiberstudio pack`` never loses a file: its output paths, its output folder, interrupts and ``--resume``.

* An output path (``--contacts``, ``--movie``) that is the input config, another output, or a file pack itself
  writes in OUT is refused (exit 2, one line naming the option and the path) before anything is written.
* The input config that is ``OUT/config.toml``, a folder holding a run to go on from (its ``checkpoint.npz``) or
  a non-empty folder with no Fiber Studio run in it are refused (``--overwrite`` starts afresh in the last two);
  a finished run's folder is packed into again, as ``make run`` does.
* An interrupted run (SIGINT: exit 130, SIGTERM: exit 143) never leaves a mix of two runs, and says in one line
  what OUT holds and, with a checkpoint, the ``--resume`` command.
* ``--resume`` of a folder without a checkpoint is refused.

Every refused run leaves every file that was there byte-identical, and creates none. The packings are tiny (12
fibers, ~250 balls); most run in process through ``fiberstudio.cli.main``, the real signals in subprocesses of
the console script.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from engine.config import load_toml
from fiberstudio.cli import main
from fiberstudio.jobs import pack as packjob

FIBERSTUDIO = str(Path(sys.executable).with_name("fiberstudio"))
TIMEOUT = 300

# ~250 balls, converges in a few steps
TINY = """\
seed = 1
[window]
size = [20.0, 20.0, 20.0]
[fibers]
volume_fraction = 0.05
length = 10.0
radius = 1.0
[packing]
max_steps = 50
"""
# the same fibers, never converging (the paper's scheme alone, a tiny stop factor): exactly max_steps steps
SLOW = TINY.replace("max_steps = 50", 'max_steps = 20\nstop_factor = 1e-9\nschedule = "paper"')
QUIET = ["--quiet", "--no-snapshot", "--threads", "1"]


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every file (its bytes) and folder (None) under ``root``, by relative path."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def _one_error(capsys, key: str) -> str:
    """The one stderr line of a refused run, ``error: <key>: ...``, without a traceback."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"error: {key}: "), lines[0]
    return lines[0]


def _pack(*args: object) -> int:
    return main(["pack", *map(str, args), *QUIET])


def _report(out: Path) -> dict:
    return json.loads((out / "report.json").read_text(encoding="utf-8"))


@pytest.fixture
def d(tmp_path, one_thread) -> Path:
    """A folder with ``tiny.toml``, ``slow.toml`` and the finished run ``out`` of tiny.toml."""
    (tmp_path / "tiny.toml").write_text(TINY, encoding="utf-8")
    (tmp_path / "slow.toml").write_text(SLOW, encoding="utf-8")
    assert _pack(tmp_path / "tiny.toml", "-o", tmp_path / "out") == 0
    return tmp_path


# ------------------------------------------------------------------------------------- 1. the output paths
PATH_CASES = {
    # name: (extra arguments, the option named in the error), paths relative to the test folder
    "contacts_over_state": (["--contacts", "out/state.npz"], "contacts"),
    "contacts_over_config_toml": (["--contacts", "out/config.toml"], "contacts"),
    "contacts_over_report": (["--contacts", "out/report.json"], "contacts"),
    "contacts_over_history": (["--contacts", "out/history.csv"], "contacts"),
    "contacts_over_checkpoint": (["--contacts", "out/checkpoint.npz"], "contacts"),
    "contacts_over_snapshot": (["--contacts", "out/snapshot.png"], "contacts"),
    "contacts_over_an_export": (["--export", "csv", "--contacts", "out/fibers.csv"], "contacts"),
    "contacts_over_a_stale_export_name": (["--contacts", "out/fibers.vtp"], "contacts"),
    "contacts_over_the_input": (["--contacts", "tiny.toml"], "contacts"),
    "contacts_over_the_input_by_a_link": (["--contacts", "alias.csv"], "contacts"),
    "contacts_over_state_by_a_link": (["--contacts", "state_alias.csv"], "contacts"),
    "contacts_over_the_schedule_file": (["--schedule", "rounds.toml", "--contacts", "rounds.toml"], "contacts"),
    "movie_over_the_contacts": (["--contacts", "m.gif", "--movie", "m.gif"], "movie"),
    "movie_over_the_input_by_a_link": (["--movie", "config_alias.gif"], "movie"),
}


@pytest.mark.parametrize("name", list(PATH_CASES))
def test_an_output_path_over_an_input_or_another_output_is_refused(d, capsys, monkeypatch, name):
    """The audit's ``--contacts out/cc/state.npz`` and friends: exit 2 and one line naming the option and the path,
    before the random walk; every file (the input config and the earlier run in OUT included) as it was."""
    args, key = PATH_CASES[name]
    (d / "rounds.toml").write_text('[[rounds]]\nname = "all"\nsteps = "rest"\n', encoding="utf-8")
    (d / "alias.csv").symlink_to(d / "tiny.toml")
    (d / "config_alias.gif").symlink_to(d / "tiny.toml")
    (d / "state_alias.csv").symlink_to(d / "out" / "state.npz")
    monkeypatch.chdir(d)
    before = _tree(d)

    def no_walk(*a, **kw):
        raise AssertionError("the random walk ran")

    monkeypatch.setattr(packjob, "random_walk", no_walk)
    assert main(["pack", "tiny.toml", "-o", "out", *QUIET, *args]) == 2
    line = _one_error(capsys, key)
    path = args[args.index(f"--{key}") + 1]
    assert path in line, line
    assert _tree(d) == before


def test_an_output_path_is_refused_before_the_folder_is_created(d, capsys, monkeypatch):
    monkeypatch.chdir(d)
    assert main(["pack", "tiny.toml", "-o", "new", *QUIET, "--contacts", "new/report.json"]) == 2
    assert "new/report.json" in _one_error(capsys, "contacts")
    assert not (d / "new").exists()


def test_resume_refuses_a_contacts_path_over_its_config(d, capsys):
    ck = d / "ck"
    assert _pack(d / "slow.toml", "-o", ck, "--checkpoint-every", "5") == 3
    before = _tree(d)
    assert _pack("--resume", ck, "--contacts", ck / "config.toml") == 2
    assert str(ck / "config.toml") in _one_error(capsys, "contacts")
    assert _tree(d) == before


def test_the_contacts_csv_of_out_and_paths_outside_are_written(d, capsys):
    """``--contacts OUT/contacts.csv`` (the README's example, a sweep's name) and a file next to OUT are fine,
    also when packing into the same folder again."""
    from engine.contacts import CONTACTS_CSV_COLUMNS

    header = ",".join(CONTACTS_CSV_COLUMNS)
    for target in (d / "out" / "contacts.csv", d / "c.csv", d / "out" / "contacts.csv"):
        assert _pack(d / "tiny.toml", "-o", d / "out", "--contacts", target) == 0
        assert target.read_text(encoding="utf-8").startswith(header)
    assert (d / "c.csv").is_file()


# ------------------------------------------------------------------------------------- 2. the output folder
def _hand_made(folder: Path) -> None:
    """A user's folder: a hand-written config.toml and files named like pack's optional outputs."""
    folder.mkdir(exist_ok=True)
    (folder / "config.toml").write_text("# my own notes on this config\n" + TINY, encoding="utf-8")
    (folder / "fibers.csv").write_text("fiber_id,x,y,z,radius\n0,1,2,3,1\n", encoding="utf-8")
    (folder / "contacts.csv").write_text("measured contacts\n", encoding="utf-8")
    (folder / "snapshot.png").write_bytes(b"\x89PNG my photo")


@pytest.mark.parametrize("overwrite", [False, True])
def test_the_input_config_that_is_out_config_toml_is_never_replaced(d, capsys, monkeypatch, overwrite):
    """``pack config.toml -o .`` in the user's folder: refused (also with --overwrite), nothing removed."""
    user = d / "user"
    _hand_made(user)
    monkeypatch.chdir(user)
    before = _tree(user)
    assert main(["pack", "config.toml", "-o", ".", *QUIET, *(["--overwrite"] if overwrite else [])]) == 2
    line = _one_error(capsys, "config")
    assert "config.toml" in line and "another -o folder" in line
    assert _tree(user) == before


def test_a_folder_of_no_run_is_refused_unless_overwrite(d, capsys):
    """A non-empty folder without a report.json written by pack: refused, naming --overwrite; with it, pack's
    names are replaced or removed and the other files kept."""
    user = d / "user"
    _hand_made(user)
    (user / "notes.txt").write_text("keep me\n", encoding="utf-8")
    before = _tree(user)
    assert _pack(d / "tiny.toml", "-o", user) == 2
    line = _one_error(capsys, "out")
    assert str(user) in line and "--overwrite" in line and "report.json" in line
    assert _tree(user) == before
    assert _pack(d / "tiny.toml", "-o", user, "--overwrite") == 0
    names = sorted(p.name for p in user.iterdir())
    assert names == ["config.toml", "history.csv", "notes.txt", "report.json", "state.npz"]
    assert (user / "notes.txt").read_text(encoding="utf-8") == "keep me\n"
    assert _report(user)["status"] == "converged"


def test_a_folder_of_only_hidden_files_and_the_input_is_packed_into(d):
    """Hidden files (``.gitkeep``) and the run's own input in OUT do not make it a folder of other files."""
    out = d / "run"
    out.mkdir()
    (out / ".gitkeep").write_text("", encoding="utf-8")
    (out / "in.toml").write_text(TINY, encoding="utf-8")
    assert _pack(out / "in.toml", "-o", out) == 0
    assert sorted(p.name for p in out.iterdir()) == [".gitkeep", "config.toml", "history.csv", "in.toml",
                                                      "report.json", "state.npz"]


@pytest.mark.parametrize("unfinished", [False, True])
def test_a_run_to_go_on_from_is_refused_unless_resume_or_overwrite(d, capsys, unfinished):
    """A not-converged run with its checkpoint (or an unfinished one: no report.json): a fresh run into it is
    refused with the --resume command and --overwrite; --resume goes on; --overwrite starts afresh."""
    out = d / "mix"
    assert _pack(d / "slow.toml", "-o", out, "--checkpoint-every", "5") == 3
    if unfinished:
        (out / "report.json").unlink()
    before = _tree(d)
    assert _pack(d / "tiny.toml", "-o", out) == 2
    line = _one_error(capsys, "out")
    assert f"fiberstudio pack --resume {out}" in line and "--overwrite" in line and "checkpoint.npz" in line
    assert ("unfinished run" in line) == unfinished and ("step 20" in line)
    assert _tree(d) == before
    assert _pack(d / "tiny.toml", "-o", out, "--overwrite") == 0
    assert not (out / "checkpoint.npz").exists() and _report(out)["status"] == "converged"
    assert (out / "config.toml").read_text(encoding="utf-8") != before["mix/config.toml"].decode()


def test_a_finished_run_folder_is_packed_into_again(d, capsys):
    """``make run`` twice: a finished run's folder (also a converged one with its checkpoint) is replaced by the
    new run; a run's own config.toml may be packed again in place, as long as pack writes it unchanged."""
    out = d / "out"
    first = _run_files(out)
    assert _pack(d / "slow.toml", "-o", out) == 3  # not converged, no checkpoint: nothing to go on from
    assert _report(out)["status"] == "not_converged"
    assert _pack(d / "tiny.toml", "-o", out, "--checkpoint-every", "1") == 0
    assert (out / "checkpoint.npz").exists() and _report(out)["status"] == "converged"
    assert _pack(d / "tiny.toml", "-o", out) == 0  # a converged run's checkpoint is no run to go on from
    assert _run_files(out) == first  # the same run again, the checkpoint gone
    assert _pack(out / "config.toml", "-o", out) == 0
    assert _run_files(out) == first
    before = _tree(out)
    capsys.readouterr()
    assert _pack(out / "config.toml", "-o", out, "--seed", "7") == 2  # would replace it with another config
    assert "config.toml" in _one_error(capsys, "config")
    assert _tree(out) == before


def _run_files(out: Path) -> tuple:
    """A run folder's file names, config.toml, the packed balls and the report but its timings."""
    import numpy as np

    with np.load(out / "state.npz") as z:
        balls = z["x"].tobytes() + z["r"].tobytes()
    rep = {k: v for k, v in _report(out).items() if "seconds" not in k}
    return sorted(p.name for p in out.iterdir()), (out / "config.toml").read_bytes(), balls, json.dumps(rep)


# ---------------------------------------------------------------------------------------- 3. interrupts
def _interrupt_at(monkeypatch, step: int) -> None:
    """Ctrl-C right after step ``step`` of the packing (in process)."""
    real = packjob.StepProgress.step

    def step_then_interrupt(self, runner, rec):
        real(self, runner, rec)
        if runner.packer.step_count == step:
            raise KeyboardInterrupt

    monkeypatch.setattr(packjob.StepProgress, "step", step_then_interrupt)


def _interrupted_line(capsys, word: str = "interrupted") -> str:
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in cap.err, cap.err
    assert lines[0].startswith(f"{word} "), lines[0]
    return lines[0]


def test_an_interrupted_rerun_without_checkpoints_leaves_the_earlier_run(d, capsys, monkeypatch):
    out = d / "out"
    before = _tree(d)
    _interrupt_at(monkeypatch, 7)
    assert _pack(d / "slow.toml", "-o", out) == 130
    line = _interrupted_line(capsys)
    assert line == f"interrupted at step 7: nothing of this run was written; {out} still holds its earlier run, " \
                   "unchanged"
    assert _tree(d) == before


def test_an_interrupted_rerun_with_checkpoints_holds_only_the_new_run(d, capsys, monkeypatch):
    """Interrupted after its first checkpoint: OUT holds the new config.toml and checkpoint, none of the earlier
    run's results; the line names the --resume command, which finishes the run."""
    out = d / "out"
    _interrupt_at(monkeypatch, 7)
    assert _pack(d / "slow.toml", "-o", out, "--checkpoint-every", "3") == 130
    line = _interrupted_line(capsys)
    assert line == (f"interrupted at step 7: {out} holds this run's config.toml and checkpoint.npz (step 6); "
                    f"continue it with: fiberstudio pack --resume {out}")
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.npz", "config.toml"]
    assert load_toml(out / "config.toml") == load_toml(d / "slow.toml")  # the new run's, resolved
    monkeypatch.undo()
    assert _pack("--resume", out) == 3
    assert _report(out)["steps"] == 20


def test_an_interrupt_while_the_results_are_written_leaves_no_earlier_file(d, capsys, monkeypatch):
    out = d / "out"

    def interrupted_history(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(packjob, "write_history_csv", interrupted_history)
    assert _pack(d / "slow.toml", "-o", out) == 130
    line = _interrupted_line(capsys)
    assert "the results were being written" in line and "--overwrite" in line
    assert sorted(p.name for p in out.iterdir()) == ["config.toml", "state.npz"]
    assert load_toml(out / "config.toml") == load_toml(d / "slow.toml")  # the new run's, resolved
    assert not list(out.glob(".*tmp*"))


def test_an_interrupt_while_the_lock_is_taken_leaves_no_lock_file(d, capsys, monkeypatch):
    """Ctrl-C inside the lock's fsync (slow on a busy disk): the same one line, and no lock file left behind."""
    from fiberstudio.jobs import lock as lockmod

    def interrupted_fsync(fd):
        raise KeyboardInterrupt

    out = d / "out"
    before = _tree(d)
    monkeypatch.setattr(lockmod.os, "fsync", interrupted_fsync)
    assert _pack(d / "slow.toml", "-o", out) == 130
    line = _interrupted_line(capsys)
    assert line == f"interrupted before the packing started: nothing of this run was written; {out} still holds " \
                   "its earlier run, unchanged"
    assert _tree(d) == before
    monkeypatch.undo()
    assert lockmod.holder(out) is None and lockmod._HELD == {}


def test_an_interrupt_lost_in_a_callback_stops_the_run_at_the_next_step(d, capsys, monkeypatch):
    """A signal whose exception a C callback drops (numba's compiler, through ctypes, prints and ignores it) still
    stops the run, at the end of that step; one raised inside a numba call (a SystemError caused by it) is an
    interrupt."""
    out = d / "out"
    before = _tree(d)
    real = packjob.StepProgress.step

    def swallowing_step(self, runner, rec):
        real(self, runner, rec)
        if runner.packer.step_count == 5:
            with contextlib.suppress(KeyboardInterrupt):  # the callback drops what the command's handler raises
                signal.raise_signal(signal.SIGINT)

    monkeypatch.setattr(packjob.StepProgress, "step", swallowing_step)
    assert _pack(d / "slow.toml", "-o", out) == 130
    # raised again by the command's check after that step (run_pack's on_step, after the progress bar)
    assert _interrupted_line(capsys).startswith("interrupted at step 5: nothing of this run was written")
    assert _tree(d) == before

    def wrapped_step(self, runner, rec):
        real(self, runner, rec)
        if runner.packer.step_count == 3:
            raise SystemError("CPUDispatcher(<function f>) returned a result with an exception set") \
                from KeyboardInterrupt()

    monkeypatch.setattr(packjob.StepProgress, "step", wrapped_step)
    assert _pack(d / "slow.toml", "-o", out) == 130
    assert _interrupted_line(capsys).startswith("interrupted at step 3: nothing of this run was written")
    assert _tree(d) == before


def test_a_lost_sigterm_is_raised_again_as_sigterm():
    from fiberstudio.commands.pack import _Signals, _Terminated

    s = _Signals()
    s.check()  # no signal: nothing
    s.got = signal.SIGTERM
    with pytest.raises(_Terminated):
        s.check()
    s.got = signal.SIGINT
    with pytest.raises(KeyboardInterrupt) as e:
        s.check()
    assert not isinstance(e.value, _Terminated)


def test_an_interrupt_in_the_folder_switch_is_held_to_its_end():
    """SIGINT inside the step that replaces the earlier run by the new one is raised once it is done."""
    code = ("import os, signal\n"
            "from fiberstudio.jobs.pack import _uninterrupted\n"
            "try:\n"
            "    with _uninterrupted():\n"
            "        os.kill(os.getpid(), signal.SIGINT)\n"
            "        print('block done', flush=True)\n"
            "except KeyboardInterrupt:\n"
            "    print('interrupted after', flush=True)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.stdout.split("\n")[:2] == ["block done", "interrupted after"], (proc.stdout, proc.stderr)


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([FIBERSTUDIO, *args], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _wait_for(proc: subprocess.Popen, path: Path) -> None:
    deadline = time.monotonic() + 120
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.005)


@pytest.mark.parametrize("sig,code,word", [(signal.SIGINT, 130, "interrupted"),
                                           (signal.SIGTERM, 143, "terminated (SIGTERM)")])
def test_real_signals_keep_the_earlier_run_or_the_new_checkpoint(d, sig, code, word):
    """The console script under SIGINT and SIGTERM: the exit code, the one line; without checkpoints the earlier
    run is kept byte for byte, with them only the new run's config.toml and checkpoint."""
    long = SLOW.replace("max_steps = 20", "max_steps = 1000000")
    (d / "long.toml").write_text(long, encoding="utf-8")
    out = d / "out"
    before = _tree(out)
    proc = _start(["pack", "long.toml", "-o", "out", *QUIET], d)
    _wait_for(proc, out / ".fiberstudio.jobs.lock")
    time.sleep(1.0)
    proc.send_signal(sig)
    _out, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == code, err
    assert err.startswith(f"{word} ") and len(err.strip().splitlines()) == 1 and "unchanged" in err, err
    assert _tree(out) == before

    proc = _start(["pack", "long.toml", "-o", "out", *QUIET, "--checkpoint-every", "50"], d)
    _wait_for(proc, out / "checkpoint.npz")
    proc.send_signal(sig)
    _out, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{word} at step "), err
    assert lines[0].endswith("continue it with: fiberstudio pack --resume out"), err
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.npz", "config.toml"]


# ------------------------------------------------------------------------------------------- 4. --resume
def test_resume_without_a_checkpoint_is_refused(d, capsys):
    """``--resume`` of a finished run without checkpoint.npz would pack it from the start again: refused."""
    out = d / "out"
    before = _tree(d)
    assert _pack("--resume", out) == 2
    line = _one_error(capsys, "resume")
    assert str(out) in line and "no checkpoint.npz" in line and "converged" in line
    assert _tree(d) == before


def test_resume_with_overwrite_is_a_usage_error(d, capsys):
    before = _tree(d)
    assert _pack("--resume", d / "out", "--overwrite") == 2
    assert "--resume" in _one_error(capsys, "overwrite")
    assert _tree(d) == before


def test_help_says_what_overwrite_does(capsys):
    with pytest.raises(SystemExit):
        main(["pack", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--overwrite start afresh in OUT" in text and "never the input config" in text
