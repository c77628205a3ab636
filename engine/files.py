"""Writing files atomically: a temporary name next to the target, renamed onto it when complete."""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["atomic_write", "remove_stale_temporaries", "temporary_path", "write_json"]

#: a name :func:`temporary_path` makes: ``.NAME.PID.tmp`` + an optional suffix (``.fibers.vtp.123.tmp.vtp``),
#: and the folder probes of earlier versions (``.pack.PID.probe.tmp``)
_TEMPORARY = re.compile(r"\..+\.(?P<pid>\d+)\.(probe\.)?tmp(\..+)?")


def temporary_path(path: str | Path, suffix: str = "") -> Path:
    """The temporary name of this process for ``path``, next to it: ``.NAME.PID.tmp`` + ``suffix``."""
    p = Path(path)
    return p.with_name(f".{p.name}.{os.getpid()}.tmp{suffix}")


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Remove the temporary files (:func:`temporary_path`'s names, with or without a suffix) of other processes
    from ``folder``; return them.

    A writer killed (SIGKILL, a power cut) inside :func:`atomic_write` leaves its temporary file behind. Call
    this only while no other process writes into ``folder`` (its output lock held); the temporaries of this
    process are kept, since another of its threads may be writing one. Files it cannot remove are left.
    """
    own = str(os.getpid())
    removed = []
    for f in Path(folder).glob(".*.*.tmp*"):
        m = _TEMPORARY.fullmatch(f.name)
        if m is None or m["pid"] == own or not f.is_file():
            continue
        with contextlib.suppress(OSError):
            f.unlink()
            removed.append(f)
    return removed


def atomic_write(path: str | Path, write: Callable[[Path], None], suffix: str = "") -> None:
    """Call ``write(tmp)`` for a temporary name next to ``path``, then rename it to ``path``.

    The temporary name is ``.NAME.PID.tmp`` + ``suffix`` (for writers that insist on an extension;
    :func:`temporary_path`).

    If anything fails (a full disk, a read-only folder, a directory in the way, an interrupt) the temporary
    file is removed and the error is raised; ``path`` itself is then untouched.
    """
    tmp = temporary_path(path, suffix)
    p = Path(path)
    try:
        write(tmp)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON (numpy scalars and arrays as numbers and lists), atomically; return the path."""
    text = json.dumps(obj, indent=2, default=_json_default) + "\n"
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return Path(path)


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
