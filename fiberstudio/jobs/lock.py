"""Output-folder locks: one writer per folder, whatever the timing.

``fiberstudio pack`` and ``fiberstudio sweep`` hold ``OUT/.fiberstudio.jobs.lock`` while they write ``OUT``. The
lock is an exclusive ``flock`` on that file, taken without waiting; the file holds who took it (pid, host,
start time, command) as one JSON object. A second writer gets :class:`~engine.errors.ConfigError` keyed by the
folder, which the command line prints as one line::

    error: OUT: in use by fiberstudio pack (pid 1234 on host1, since 2025-01-31 12:00:00)

Why ``flock`` on an open file rather than creating the file with ``O_CREAT | O_EXCL``: the kernel releases a
``flock`` when its process dies in any way (``kill -9`` included), so a lock can never outlive its holder, and
two processes starting at the same moment cannot both win. A file created with ``O_EXCL`` would survive a
killed holder and need a liveness guess (a pid that may have been reused, a host that cannot be asked). The
file a killed holder leaves behind is recognised by its content: the next writer takes the lock over and says
so (``note: OUT: took over the lock of process 1234 (fiberstudio pack, since ...; no longer running)``).
Released, the file is removed; a writer that opened the file just before its holder removed it sees that the
path no longer names the file it locked, and starts again with a new one. On NFS, Linux emulates ``flock``
with POSIX byte-range locks over the lock manager, which the workers of one sweep share correctly.

A process may take the lock of a folder it already holds (``run_one`` resuming a realization, nested calls):
the lock is counted and released by the last :meth:`OutputLock.release`. A sweep locks its own folder; the
realization folders under ``OUT/runs/`` are locked by the ``pack`` job of each worker, so the workers are not
second writers of ``OUT``.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from engine.errors import ConfigError

__all__ = ["LOCK_NAME", "OutputLock", "acquire", "holder", "locked"]

LOCK_NAME = ".fiberstudio.jobs.lock"
#: seconds a refused writer waits for the holder's record to appear (it is written right after the flock)
READ_WAIT = 1.0
_HELD: dict[str, OutputLock] = {}
_GUARD = threading.Lock()


def _stamp(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    except OSError:
        return False
    return True


def _read(fd: int) -> dict[str, Any] | None:
    """The holder record in the lock file open as ``fd`` (None: empty or not a record)."""
    try:
        data = os.pread(fd, 65536, 0)
    except OSError:
        return None
    try:
        rec = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None
    return rec if isinstance(rec, dict) and isinstance(rec.get("pid"), int) else None


def _describe(rec: dict[str, Any] | None) -> str:
    if rec is None:
        return "another process"
    host = rec.get("host")
    where = f" on {host}" if host and host != socket.gethostname() else ""
    since = rec.get("since")
    since_text = f", since {_stamp(since)}" if isinstance(since, (int, float)) else ""
    return f"{rec.get('command') or 'another process'} (pid {rec['pid']}{where}{since_text})"


class OutputLock:
    """The held lock of one output folder (see the module docstring); made by :func:`acquire`.

    Attributes
    ----------
    out : Path
        The locked folder.
    path : Path
        The lock file, ``out / LOCK_NAME``.
    record : dict
        What the lock file says about this holder (pid, host, since, command, argv).
    took_over : dict or None
        The record a killed (or otherwise vanished) holder had left in the file, if any.
    """

    def __init__(self, out: Path, fd: int, record: dict[str, Any], took_over: dict[str, Any] | None) -> None:
        self.out = out
        self.path = out / LOCK_NAME
        self.fd: int | None = fd
        self.record = record
        self.took_over = took_over
        self.depth = 1
        self.pid = os.getpid()

    @property
    def held(self) -> bool:
        """Whether this process still holds the lock."""
        return self.fd is not None and self.pid == os.getpid()

    def release(self) -> None:
        """Release one hold; the last one removes the lock file and drops the ``flock`` (safe to call again)."""
        with _GUARD:
            if self.fd is None:
                return
            self.depth -= 1
            if self.depth > 0:
                return
            fd, self.fd = self.fd, None
            _HELD.pop(_key(self.out), None)
            if self.pid == os.getpid():  # a forked child never removes its parent's lock file
                with contextlib.suppress(OSError):
                    if os.path.samestat(os.fstat(fd), os.stat(self.path)):
                        os.unlink(self.path)
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> OutputLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _key(out: Path) -> str:
    return os.path.realpath(out)


def holder(out: str | Path) -> dict[str, Any] | None:
    """The record of the process holding ``out``'s lock now, or None when the folder is free."""
    p = Path(out) / LOCK_NAME
    try:
        fd = os.open(p, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _read(fd) or {"pid": -1, "command": "another process"}
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def acquire(out: str | Path, command: str, *, echo: Callable[[str], None] | None = None) -> OutputLock:
    """Lock the output folder ``out`` (which must exist) for ``command``, without waiting.

    Parameters
    ----------
    out : path
        The output folder.
    command : str
        Who writes, as a person should read it (``"fiberstudio pack"``).
    echo : callable, optional
        Where the note about a taken-over stale lock goes (default: one line on stderr).

    Returns
    -------
    OutputLock
        Release it with :meth:`OutputLock.release` (or use it as a context manager).

    Raises
    ------
    ConfigError
        Keyed by the folder: ``in use by <command> (pid N, since ...)`` when another process holds it, or
        ``cannot write in the output folder: ...`` when the lock file cannot be created.
    """
    outp = Path(out)
    key = _key(outp)
    with _GUARD:
        mine = _HELD.get(key)
        if mine is not None and mine.held:
            mine.depth += 1
            return mine
    path = outp / LOCK_NAME
    for _ in range(100):  # a new attempt each time the file was removed or replaced under us
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as e:
            raise ConfigError(str(outp), None, f"cannot write in the output folder: {e.strerror or e}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise ConfigError(str(outp), None, f"cannot lock the output folder: {e.strerror or e}") from None
            rec = _wait_for_record(fd)
            os.close(fd)
            raise ConfigError(str(outp), None, f"in use by {_describe(rec)}") from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except OSError:
            same = False
        if same:
            break
        os.close(fd)  # locked a file its holder had just removed: start again with the new one
    else:
        raise ConfigError(str(outp), None, "cannot lock the output folder: the lock file keeps changing")
    try:
        lock = _hold(outp, fd, command, key)
    except BaseException:  # an interrupt (Ctrl-C) before the caller has the lock: leave no lock file behind
        _drop(path, fd, key)
        raise
    if lock.took_over is not None:
        rec = lock.took_over
        local = rec.get("host") in (None, socket.gethostname())
        state = "no longer running" if (local and not _alive(int(rec["pid"]))) else "it no longer holds it"
        (echo or _stderr)(f"note: {outp}: took over the lock of process {rec['pid']} "
                          f"({rec.get('command') or 'another process'}{_since(rec)}; {state})")
    return lock


def _hold(outp: Path, fd: int, command: str, key: str) -> OutputLock:
    """Write this holder's record into the locked file ``fd`` and register the lock (:func:`acquire`)."""
    old = _read(fd)
    record = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time(), "command": command,
              "argv": list(sys.argv)}
    data = json.dumps(record).encode("utf-8")
    with contextlib.suppress(OSError):  # the record is for people; a full disk must not cost the lock
        os.ftruncate(fd, 0)
        os.pwrite(fd, data, 0)
        os.fsync(fd)  # may take a while on a busy disk: an interrupt is often here
    lock = OutputLock(outp, fd, record, old if old and old.get("pid") != os.getpid() else None)
    with _GUARD:
        _HELD[key] = lock
    return lock


def _drop(path: Path, fd: int, key: str) -> None:
    """Undo a half-taken lock: forget it, remove the lock file (if it is still the one locked) and close it."""
    with _GUARD:
        mine = _HELD.get(key)
        if mine is not None and mine.fd == fd:
            _HELD.pop(key, None)
            mine.fd = None
    with contextlib.suppress(OSError):
        if os.path.samestat(os.fstat(fd), os.stat(path)):
            os.unlink(path)
    with contextlib.suppress(OSError):
        os.close(fd)


def _since(rec: dict[str, Any]) -> str:
    since = rec.get("since")
    return f", since {_stamp(since)}" if isinstance(since, (int, float)) else ""


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _wait_for_record(fd: int) -> dict[str, Any] | None:
    """The holder's record; it writes it right after its ``flock``, so wait a moment for a live one."""
    deadline = time.monotonic() + READ_WAIT
    rec = _read(fd)
    while time.monotonic() < deadline:
        if rec is not None and (rec.get("host") != socket.gethostname() or _alive(int(rec["pid"]))):
            return rec
        time.sleep(0.02)
        rec = _read(fd)
    return rec


@contextlib.contextmanager
def locked(out: str | Path, command: str, *, echo: Callable[[str], None] | None = None) -> Iterator[OutputLock]:
    """``with locked(OUT, "fiberstudio pack"):`` - :func:`acquire`, released on the way out."""
    lock = acquire(out, command, echo=echo)
    try:
        yield lock
    finally:
        lock.release()
