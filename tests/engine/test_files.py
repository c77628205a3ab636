"""``engine.files``: the temporary names of atomic writes, and the clean-up of the ones a killed writer left."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from engine.files import atomic_write, remove_stale_temporaries, temporary_path


def test_atomic_write_uses_the_temporary_name_and_leaves_only_the_target(tmp_path):
    seen = []

    def write(tmp: Path) -> None:
        seen.append(tmp.name)
        tmp.write_text("data")

    atomic_write(tmp_path / "fibers.vtp", write, suffix=".vtp")
    assert seen == [f".fibers.vtp.{os.getpid()}.tmp.vtp"] == [temporary_path(tmp_path / "fibers.vtp", ".vtp").name]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fibers.vtp"]


def test_a_failed_write_leaves_no_temporary(tmp_path):
    def write(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError):
        atomic_write(tmp_path / "state.npz", write)
    assert list(tmp_path.iterdir()) == []


def test_stale_temporaries_with_and_without_a_suffix_go_other_dotfiles_stay(tmp_path):
    stale = [".fibers.vtp.123.tmp.vtp", ".snapshot.png.4242.tmp.png", ".fibers.stl.77.tmp.stl",
             ".checkpoint.npz.99999.tmp", ".state.npz.5.tmp", ".pack.99999.probe.tmp", ".movie.mp4.8.tmp.mp4",
             ".fibers.raw.json.3.tmp.raw.json"]
    kept = [".fiberstudio.jobs.lock", ".hidden", ".notes.tmp", ".a.b.tmpfile", ".x.12.tmpgz", "fibers.vtp",
            "x.123.tmp", ".abc.tmp.vtp", f".state.npz.{os.getpid()}.tmp"]  # the last: this process's own
    for name in stale + kept:
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / ".dir.1.tmp").mkdir()  # a folder named like one is not a file to remove
    removed = remove_stale_temporaries(tmp_path)
    assert sorted(p.name for p in removed) == sorted(stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*kept, ".dir.1.tmp"])
    assert remove_stale_temporaries(tmp_path) == []
    assert remove_stale_temporaries(tmp_path / "missing") == []
