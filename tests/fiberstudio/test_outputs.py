"""``fiberstudio.outputs.check_target``: the key of its errors, and the optional write probe of the folder."""

from __future__ import annotations

import errno
import os

import pytest

from engine.errors import ConfigError
from fiberstudio.outputs import check_target


def test_a_writable_target_is_returned_and_the_probe_leaves_nothing(tmp_path):
    assert check_target(tmp_path / "a.png", probe=True) == tmp_path / "a.png"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name,reason", [("missing/a.png", "does not exist"), ("afile/a.png", "is not a directory"),
                                         ("adir", "is a directory")])
def test_the_error_is_keyed_by_the_path_or_the_key(tmp_path, name, reason):
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("not a folder")
    target = str(tmp_path / name)
    with pytest.raises(ConfigError) as e:
        check_target(target)
    assert (e.value.key, e.value.value) == (target, None) and reason in e.value.reason
    with pytest.raises(ConfigError) as e:
        check_target(target, key="out", probe=True)
    assert (e.value.key, e.value.value) == ("out", target) and reason in e.value.reason
    assert str(e.value).startswith("out: cannot write")


def test_the_probe_refuses_a_folder_that_takes_no_new_file(tmp_path, monkeypatch):
    real_open = os.open

    def refuse(path, *args, **kwargs):
        if str(path).startswith(str(tmp_path)):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", refuse)
    assert check_target(tmp_path / "m.mp4") == tmp_path / "m.mp4"  # without the probe: not tried
    with pytest.raises(ConfigError) as e:
        check_target(tmp_path / "m.mp4", key="movie", probe=True)
    assert e.value.key == "movie"
    assert e.value.reason == f"cannot write in {str(tmp_path)!r}: {os.strerror(errno.EACCES)}"
