"""``fiberstudio pack`` and its output folder: failures never corrupt it, never leave tmp files, never a traceback.

The CLI is called in process (``fiberstudio.cli.main``) so failures can be injected with monkeypatch.
"""

from __future__ import annotations

import csv
import errno
import json
import os
from pathlib import Path

import numpy as np
import pytest

from engine.config import Config, save_toml
from engine.errors import ConfigError
from engine.packer import Packer
from engine.runner import Runner
from engine.state import load_state
from fiberstudio.cli import main
from fiberstudio.jobs.pack import CHECKPOINT, run_pack

# a small version of a preset (~45 fibers): converges in a few dozen steps, writes checkpoints with N = 2
GOOD_ARGS = ["--preset", "table1-beta1", "--set", "fibers.volume_fraction=0.2", "--quiet", "--no-snapshot",
             "--threads", "1"]
BAD_TOML = """\
[window]
size=10
[fibers]
count=100
length=5
radius={dist="weibull",shape=0.5,scale=1}
radius_mode="per_fiber"
"""
TINY_CFG = {
    "seed": 2,
    "window": {"size": 24.0},
    "fibers": {"count": 12, "length": 8.0, "radius": 1.2},
    "estimators": {"every": 5, "voxel_size": 1.0},
}
OUTPUTS = ("config.toml", "state.npz", "report.json", "history.csv")


@pytest.fixture
def tiny_toml(tmp_path) -> Path:
    p = tmp_path / "tiny.toml"
    save_toml(Config(TINY_CFG), p)
    return p


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}


def _tmp_files(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.endswith(".tmp") or ".tmp." in p.name)


def _one_line_error(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


def test_bad_rerun_keeps_the_old_folder(tmp_path, capsys, one_thread):
    """A re-run with a config that fails before packing leaves config.toml and checkpoint.npz untouched."""
    d = tmp_path / "D"
    assert main(["pack", *GOOD_ARGS, "-o", str(d), "--checkpoint-every", "2"]) == 0
    assert (d / CHECKPOINT).exists()
    before = _files(d)
    capsys.readouterr()
    bad = tmp_path / "bad.toml"
    bad.write_text(BAD_TOML, encoding="utf-8")
    assert main(["pack", str(bad), "-o", str(d), "--quiet"]) == 2
    line = _one_line_error(capsys.readouterr().err)
    assert "window.size" in line
    assert _files(d) == before
    assert _tmp_files(d) == []


@pytest.mark.parametrize("target", ["history.csv", "report.json", "state.npz", "config.toml"])
def test_full_disk_is_a_one_line_error_without_tmp_files(tmp_path, tiny_toml, capsys, monkeypatch, one_thread,
                                                        target):
    """ENOSPC while writing an output: one line naming the path, exit 2, no traceback, no ``.*.tmp`` left."""
    d = tmp_path / "out"
    enospc = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    if target == "history.csv":  # fail inside the write itself, after the header
        real_writer = csv.writer

        class Writer:
            def __init__(self, fh, *a, **kw):
                self.w = real_writer(fh, *a, **kw)
                self.n = 0

            def writerow(self, row):
                self.n += 1
                if self.n > 1:
                    raise enospc
                return self.w.writerow(row)

        monkeypatch.setattr(csv, "writer", Writer)
    else:
        real_replace = os.replace

        def replace(src, dst, *a, **kw):
            if Path(dst).name == target:
                raise enospc
            return real_replace(src, dst, *a, **kw)

        monkeypatch.setattr(os, "replace", replace)
    rc = main(["pack", str(tiny_toml), "-o", str(d), "--quiet", "--no-snapshot"])
    line = _one_line_error(capsys.readouterr().err)
    assert rc != 0
    assert line == f"error: {d / target}: {os.strerror(errno.ENOSPC)}"
    assert _tmp_files(d) == []


def test_read_only_folder_fails_before_packing(tmp_path, tiny_toml, capsys, monkeypatch):
    """A folder that refuses new files (EROFS) fails at once with one line, before the random walk."""
    d = tmp_path / "ro"
    d.mkdir()
    real_open = os.open

    def ro_open(path, flags, *a, **kw):
        if Path(path).parent == d and flags & os.O_CREAT:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, flags, *a, **kw)

    def no_walk(*a, **kw):
        raise AssertionError("the random walk ran")

    monkeypatch.setattr(os, "open", ro_open)
    monkeypatch.setattr("fiberstudio.jobs.pack.random_walk", no_walk)
    rc = main(["pack", str(tiny_toml), "-o", str(d), "--quiet"])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 2 and str(d) in line and os.strerror(errno.EROFS) in line
    assert list(d.iterdir()) == []


@pytest.mark.parametrize("name", ["state.npz", "report.json", "history.csv"])
def test_output_path_is_a_directory_fails_before_packing(tmp_path, tiny_toml, capsys, monkeypatch, name):
    d = tmp_path / "out"
    (d / name).mkdir(parents=True)
    (d / "config.toml").write_text("# old\n", encoding="utf-8")

    def no_run(*a, **kw):
        raise AssertionError("the packing ran")

    monkeypatch.setattr(Runner, "run", no_run)
    monkeypatch.setattr("fiberstudio.jobs.pack.random_walk", no_run)
    rc = main(["pack", str(tiny_toml), "-o", str(d), "--quiet", "--no-snapshot"])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 2
    assert line.startswith(f"error: {d / name}: ")
    assert (d / "config.toml").read_text(encoding="utf-8") == "# old\n"
    assert sorted(p.name for p in d.iterdir()) == sorted(["config.toml", name])


def test_resume_of_a_missing_folder_creates_nothing(tmp_path, capsys):
    d = tmp_path / "nonexistent" / "run"
    rc = main(["pack", "--resume", str(d), "--quiet"])
    _one_line_error(capsys.readouterr().err)
    assert rc == 2
    assert not (tmp_path / "nonexistent").exists()


def test_end_step_error_keeps_the_packing(tmp_path, tiny_toml, capsys, monkeypatch, one_thread):
    """An engine error in the end step still writes state.npz, report.json and history.csv of the packed state."""
    def broken_end_step(self, kind=None, max_rounds=10000):
        raise ConfigError("packing.end_step", "shrink", "injected end-step failure")

    monkeypatch.setattr(Packer, "end_step", broken_end_step)
    d = tmp_path / "out"
    rc = main(["pack", str(tiny_toml), "-o", str(d), "--quiet", "--no-snapshot"])
    line = _one_line_error(capsys.readouterr().err)
    assert rc != 0 and "injected end-step failure" in line
    system, meta, _ = load_state(d / "state.npz")
    assert meta["step"] > 0 and system.n_fibers == 12
    rep = json.loads((d / "report.json").read_text(encoding="utf-8"))
    assert rep["steps"] == meta["step"] and "injected end-step failure" in rep["error"]
    with open(d / "history.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][0] == "step" and len(rows) > 2
    assert _tmp_files(d) == []


def test_stale_snapshot_and_exports_are_removed(tmp_path, one_thread):
    """Files named like pack's snapshot/exports that this run does not write are removed; others are kept."""
    d = tmp_path / "out"
    d.mkdir()
    for name in ("snapshot.png", "fibers.vtp", "fibers.raw", "fibers.raw.json", "notes.txt"):
        (d / name).write_bytes(b"old")
    cfg = Config({**TINY_CFG, "packing": {"max_steps": 0}})
    res = run_pack(cfg, d, snapshot=False)
    assert res.status == "random_walk"
    assert sorted(p.name for p in d.iterdir()) == sorted([*OUTPUTS, "notes.txt"])
    assert np.isfinite(res.report["final"]["volume_fraction"])


def test_stale_temporaries_are_removed_and_other_dotfiles_kept(tmp_path, one_thread):
    """A writer killed inside an atomic write leaves its temporary (with the target's suffix for the exports and
    the snapshot); the next run in the folder removes it under the lock and keeps the folder's other files."""
    d = tmp_path / "out"
    d.mkdir()
    for name in (".fibers.vtp.123.tmp.vtp", ".snapshot.png.123.tmp.png", ".checkpoint.npz.123.tmp"):
        (d / name).write_bytes(b"half")
    (d / ".keep-me").write_text("a user's dotfile")
    res = run_pack(Config({**TINY_CFG, "packing": {"max_steps": 0}}), d, snapshot=False)
    assert res.status == "random_walk"
    assert sorted(p.name for p in d.iterdir()) == sorted([*OUTPUTS, ".keep-me"])
