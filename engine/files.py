"""Writing files atomically: a temporary name next to the target, renamed onto it when complete."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write"]


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` for a temporary name next to ``path``, then rename it to ``path``.

    If anything fails (a full disk, a read-only folder, a directory in the way, an interrupt) the temporary
    file is removed and the error is raised; ``path`` itself is then untouched.
    """
    p = Path(path)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
