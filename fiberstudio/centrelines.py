"""Fiber centre lines as files: CSV (``fiber_id, x, y, z[, radius]``) and VTK XML PolyData (polylines).

Read by ``fiberstudio fit`` (docs/fit.md), written by ``export --csv`` and ``pack --export csv`` (the VTP is
``export --vtp``, `fiberstudio.jobs.export.export_vtp`).

Centre lines are **unwrapped**: each fiber is one continuous polyline through its ball centres, as the state
stores them (SPEC 1), and may leave the window where the fiber crosses the periodic boundary. That is what a
fit needs (the length, chord and bending of a fiber cut at the window faces would be those of its pieces). A
VTP written by Fiber Studio holds the window as the field array ``window``, which the fit uses when no window is
given; a CSV has none (give ``--window``).

CSV
    A header line naming the columns, in any order: ``fiber_id``, ``x``, ``y``, ``z`` and optionally
    ``radius``; then one row per point. The points of a fiber are its rows in file order (the rows of one fiber
    need not be adjacent); fibers are numbered in the order their ids first appear. Lines starting with ``#``
    and blank lines are skipped.
VTP
    Polylines (one per fiber), with an optional per-point ``radius`` array. A ``fiber_id`` point array that
    puts one id on several polylines (an export with ``--wrapped``) is refused.

Every malformed input is a ``ConfigError`` keyed by the file path, with a one-line reason.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from engine.errors import ConfigError
from engine.fitting import Centrelines
from engine.system import FiberSystem

__all__ = ["CSV_COLUMNS", "read_centrelines", "read_csv", "read_vtp", "write_csv"]

CSV_COLUMNS = ("fiber_id", "x", "y", "z", "radius")
_REQUIRED = ("fiber_id", "x", "y", "z")


def read_centrelines(path: str | os.PathLike[str]) -> Centrelines:
    """Read centre lines from a ``.csv`` or ``.vtp`` file (by its suffix)."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(str(p), None, "file not found")
    if p.is_dir():
        raise ConfigError(str(p), None, "is a directory, not a centre-line file")
    if p.stat().st_size == 0:
        raise ConfigError(str(p), None, "empty file")
    suffix = p.suffix.lower()
    if suffix == ".csv":
        return read_csv(p)
    if suffix == ".vtp":
        return read_vtp(p)
    raise ConfigError(str(p), None, f"unknown format {suffix or '(no suffix)'!r}; expected .csv or .vtp")


def read_csv(path: str | os.PathLike[str]) -> Centrelines:
    """Read a CSV of centre-line points (see the module's docstring)."""
    p = Path(path)
    name = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(name, None, f"cannot read: {getattr(e, 'strerror', None) or e}") from None
    rows = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise ConfigError(name, None, "empty file (no header line fiber_id,x,y,z[,radius])")
    head_no, head = rows[0]
    cols = [c.strip().lower() for c in head.split(",")]
    for c in cols:
        if c not in CSV_COLUMNS:
            raise ConfigError(name, None, f"line {head_no}: unknown column {c!r}; the columns are fiber_id, x, y, z "
                                          "and optionally radius")
    for c in cols:
        if cols.count(c) > 1:
            raise ConfigError(name, None, f"line {head_no}: column {c!r} appears twice")
    missing = [c for c in _REQUIRED if c not in cols]
    if missing:
        raise ConfigError(name, None, f"line {head_no}: missing column {missing[0]!r} (the header must name "
                                      "fiber_id, x, y, z[, radius])")
    if len(rows) == 1:
        raise ConfigError(name, None, "no points (only the header line)")
    body = "\n".join(ln for _, ln in rows[1:])
    try:
        data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=np.float64)
    except ValueError as e:
        msg = str(e).splitlines()[0] if str(e) else "cannot parse a number"
        raise ConfigError(name, None, f"cannot read the points: {msg}") from None
    if data.shape[1] != len(cols):
        raise ConfigError(name, None, f"{data.shape[1]} values a row but {len(cols)} columns in the header")
    line_no = np.array([i for i, _ in rows[1:]])
    bad = ~np.isfinite(data)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise ConfigError(name, None, f"line {line_no[i]}: column {cols[j]!r} is {data[i, j]} (NaN or inf)")
    fid = data[:, cols.index("fiber_id")]
    if np.any(fid != np.rint(fid)):
        i = int(np.argmax(fid != np.rint(fid)))
        raise ConfigError(name, None, f"line {line_no[i]}: fiber_id {fid[i]} is not an integer")
    xyz = data[:, [cols.index(c) for c in ("x", "y", "z")]]
    rad = data[:, cols.index("radius")] if "radius" in cols else None
    ids, first = np.unique(fid, return_index=True)
    order = np.argsort(first, kind="stable")  # fibers in the order their ids first appear
    lines, radii, names = [], [], []
    group = np.argsort(fid, kind="stable")  # rows of each id, in file order
    bounds = np.searchsorted(fid[group], ids)
    bounds = np.append(bounds, len(fid))
    for k in order:
        rows_k = group[bounds[k]:bounds[k + 1]]
        lines.append(xyz[rows_k])
        if rad is not None:
            radii.append(rad[rows_k])
        names.append(int(ids[k]))
    return Centrelines.from_arrays(lines, radii if rad is not None else None, name=name, ids=names)


def read_vtp(path: str | os.PathLike[str]) -> Centrelines:
    """Read the polylines of a VTK XML PolyData file (see the module's docstring)."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    from fiberstudio.outputs import vtk_quiet

    p = Path(path)
    name = str(p)
    reader = vtkXMLPolyDataReader()
    reader.SetFileName(name)
    with vtk_quiet():
        ok = reader.CanReadFile(name)
        if ok:
            reader.Update()
    if not ok or reader.GetErrorCode() != 0:
        raise ConfigError(name, None, "not a readable VTK XML PolyData file")
    poly = reader.GetOutput()
    if poly is None or poly.GetNumberOfPoints() == 0:
        raise ConfigError(name, None, "no points (an empty polydata)")
    pts = vtk_to_numpy(poly.GetPoints().GetData()).astype(np.float64).reshape(-1, 3)
    cells = poly.GetLines()
    if cells is None or cells.GetNumberOfCells() == 0:
        raise ConfigError(name, None, "has no polylines (centre lines are VTK lines, one per fiber)")
    offs = vtk_to_numpy(cells.GetOffsetsArray()).astype(np.int64)
    conn = vtk_to_numpy(cells.GetConnectivityArray()).astype(np.int64)
    pd = poly.GetPointData()
    rarr = pd.GetArray("radius")
    r = None if rarr is None else vtk_to_numpy(rarr).astype(np.float64).reshape(-1)
    farr = pd.GetArray("fiber_id")
    fids = None if farr is None else vtk_to_numpy(farr).reshape(-1)
    lines, radii, ids = [], [], []
    for k in range(len(offs) - 1):
        idx = conn[offs[k]:offs[k + 1]]
        lines.append(pts[idx])
        if r is not None:
            radii.append(r[idx])
        ids.append(int(fids[idx[0]]) if fids is not None and len(idx) else k)
    if fids is not None and len(set(ids)) < len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise ConfigError(name, None, f"fiber {dup} is in several polylines (a --wrapped export?); fit reads "
                                      "unwrapped centre lines: export --vtp without --wrapped")
    window = None
    warr = poly.GetFieldData().GetArray("window")
    if warr is not None:
        w = vtk_to_numpy(warr).astype(np.float64).reshape(-1)
        if w.shape == (3,) and np.isfinite(w).all() and np.all(w > 0):
            window = w
    return Centrelines.from_arrays(lines, radii if r is not None else None, name=name, ids=ids, window=window)


def write_csv(system: FiberSystem, path: str | os.PathLike[str]) -> Path:
    """Write a system's unwrapped centre lines as CSV ``fiber_id,x,y,z,radius`` (atomically,
    `fiberstudio.outputs.write_output`: a target that cannot be written is one ConfigError keyed by the path).

    Coordinates and radii are written with 17 significant digits, so a fit reads back the very chains.
    """
    from fiberstudio.outputs import write_output

    data = np.column_stack([system.fiber_id.astype(np.float64), system.x, system.r])

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write("fiber_id,x,y,z,radius\n")
            np.savetxt(fh, data, fmt=["%d", "%.17g", "%.17g", "%.17g", "%.17g"], delimiter=",")

    return write_output(path, write)
