"""Output files of the jobs: the target check, the atomic writer with one-line errors, VTK kept quiet.

Every file a job writes goes through :func:`write_output`: the data is written to a temporary name next to the
target (:func:`engine.files.atomic_write`) and renamed over it when complete, so that a reader never sees a
half-written file, and a target that cannot be written (a missing directory, no permission, a directory in its
place, a full disk) is one :class:`engine.errors.ConfigError` whose key is the output path.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from engine.errors import ConfigError
from engine.files import atomic_write, temporary_path

__all__ = ["check_target", "probe_folder", "vtk_quiet", "write_output"]


def check_target(path: str | os.PathLike[str], key: str | None = None, probe: bool = False) -> Path:
    """``path`` as a Path, if a file can be created there (its folder exists, it is not a folder itself).

    Parameters
    ----------
    path : str or os.PathLike
        The file to be written.
    key : str, optional
        Key of the error (then its value is the path); default: the path itself.
    probe : bool
        Also create and remove a file in the folder, so that a folder that refuses new files (read-only, no
        permission) fails here, before any work.

    Raises
    ------
    engine.errors.ConfigError
        Key: ``key`` or the path; the folder is missing or not a folder, the path is a folder, or (``probe``)
        the folder takes no new file.
    """
    p = Path(path)
    k, v = (str(path), None) if key is None else (key, str(path))
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise ConfigError(k, v, f"cannot write: directory {str(parent)!r} does not exist")
    if not parent.is_dir():
        raise ConfigError(k, v, f"cannot write: {str(parent)!r} is not a directory")
    if p.is_dir():
        raise ConfigError(k, v, "cannot write: is a directory")
    if probe:
        try:
            probe_folder(parent, p.name)
        except OSError as e:
            raise ConfigError(k, v, f"cannot write in {str(parent)!r}: {e.strerror or e}") from None
    return p


def probe_folder(folder: str | os.PathLike[str], name: str = "probe") -> None:
    """Create and remove a file in ``folder`` (a temporary name, ``.NAME.PID.tmp.probe``); raise the OSError
    if the folder refuses it."""
    probe = temporary_path(Path(folder) / name, ".probe")
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.close(fd)
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()


def write_output(path: str | os.PathLike[str], write: Callable[[str], None], suffix: str | None = None) -> Path:
    """Call ``write(tmp)`` for a temporary name next to ``path``, then rename it to ``path``; return ``path``.

    The temporary name ends with ``suffix`` (default: the target's own suffix), since some writers
    (``vtkPLYWriter``) append their extension to any other name. The folder is tried in Python first, so that
    a folder that cannot be written fails here and not inside a VTK writer.

    Raises
    ------
    engine.errors.ConfigError
        Key: the path; it cannot be written, or the writer produced no file.
    """
    p = check_target(path)

    def checked(tmp: Path) -> None:
        with open(tmp, "wb"):
            pass
        write(str(tmp))
        if not tmp.exists():
            raise OSError(f"the writer produced no file {str(tmp)!r}")

    try:
        atomic_write(p, checked, suffix=p.suffix if suffix is None else suffix)
    except OSError as e:
        raise ConfigError(str(path), None, f"cannot write ({e.strerror or e})") from None
    return p


@contextmanager
def vtk_quiet() -> Iterator[None]:
    """No VTK error or warning output (its log lines and pyvista's copies) inside; the caller reports failures."""
    from vtkmodules.vtkCommonCore import vtkObject

    prev = vtkObject.GetGlobalWarningDisplay()
    vtkObject.GlobalWarningDisplayOff()
    try:
        yield
    finally:
        vtkObject.SetGlobalWarningDisplay(prev)


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """Whether two paths name the same file: the same existing file (links included), or the same resolved name."""
    pa, pb = Path(a), Path(b)
    try:
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
    except OSError:
        pass
    return os.path.normcase(os.path.realpath(pa)) == os.path.normcase(os.path.realpath(pb))
