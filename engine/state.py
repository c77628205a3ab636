"""Saving and loading a system (and a packer's progress) as ``.npz``.

Layout (SPEC 5): ``x`` (N,3) float64 unwrapped centres, ``r`` (N,) float64,
``offsets`` (F+1,) int64, ``box`` (3,) float64, plus ``mu``, ``mu0``,
``d_orig``, ``a_orig`` and the packer's progress: ``step``, ``seed``,
``status``, the packing parameters (``packing_json``), the generated radii
``r_generated`` (for the end step and for Reset), the per-step history
(``hist_*``) and the config (``config_toml``). The packing itself uses no
random numbers after the walk, so the positions, radii and step counter are
all the state an exact resume needs.

Files are written atomically (to a temporary file, then renamed), so a kill
at any moment never leaves a truncated state.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from engine.errors import StateError
from engine.files import atomic_write
from engine.system import FiberSystem

FORMAT_VERSION = 1
REQUIRED = ("x", "r", "offsets", "box")


def save_state(path: str | Path, system: FiberSystem, *, meta: dict[str, Any] | None = None,
               arrays: dict[str, np.ndarray] | None = None) -> None:
    """Write a system to ``path`` atomically.

    Parameters
    ----------
    path : str or Path
        Destination ``.npz`` file.
    system : FiberSystem
        The system to save.
    meta : dict, optional
        JSON-serializable metadata (step, seed, status, config text, ...).
    arrays : dict, optional
        Further named arrays (history columns, generated radii, ...).
    """
    p = Path(path)
    data: dict[str, np.ndarray] = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "x": system.x, "r": system.r, "offsets": system.offsets, "box": system.box,
        "mu": system.mu, "mu0": system.mu0, "d_orig": system.d_orig, "a_orig": system.a_orig,
        "meta_json": np.array(json.dumps(meta or {}, sort_keys=True)),
    }
    for k, v in (arrays or {}).items():
        data[k] = np.asarray(v)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **data)
            fh.flush()
            os.fsync(fh.fileno())

    atomic_write(p, write)  # a full disk, an interrupt: no half-written file left behind, the old one kept


def load_state(path: str | Path) -> tuple[FiberSystem, dict[str, Any], dict[str, np.ndarray]]:
    """Read a state file, checking its layout.

    Returns
    -------
    system : FiberSystem
    meta : dict
        The metadata written with it (empty for a foreign minimal file).
    arrays : dict
        Every other array in the file.

    Raises
    ------
    StateError
        If the file is missing, not an npz, truncated, or inconsistent.
    """
    p = Path(path)
    if not p.exists():
        raise StateError(str(p), "file not found")
    if p.is_dir():
        raise StateError(str(p), "is a directory, not a state file")
    try:
        with np.load(p, allow_pickle=False) as z:
            files = {k: z[k] for k in z.files}
    except ValueError as e:  # numpy takes any file that is not an archive or .npy for a pickle
        why = "not an .npz archive" if "pickle" in str(e) else f"{type(e).__name__}: {e}"
        raise StateError(str(p), f"not a readable .npz state file ({why})") from None
    except (zipfile.BadZipFile, OSError, EOFError, KeyError) as e:
        raise StateError(str(p), f"not a readable .npz state file ({type(e).__name__}: {e})") from None
    except Exception as e:  # zlib errors and friends from a truncated member
        raise StateError(str(p), f"corrupt state file ({type(e).__name__}: {e})") from None
    for k in REQUIRED:
        if k not in files:
            raise StateError(str(p), f"missing array {k!r}")
    fv = files.get("format_version")
    if fv is not None:  # a file of a newer Fiber Studio may hold arrays this one would misread
        if fv.shape != () or fv.dtype.kind not in "iu" or not 1 <= int(fv) <= FORMAT_VERSION:
            raise StateError(str(p), f"format_version {fv.tolist()!r} is not one this Fiber Studio reads "
                                     f"(1 to {FORMAT_VERSION}): written by a newer version?")
    x, r, offsets, box = files["x"], files["r"], files["offsets"], files["box"]
    if x.ndim != 2 or x.shape[1] != 3 or x.dtype.kind != "f":
        raise StateError(str(p), f"x must be (N,3) float, got {x.shape} {x.dtype}")
    n = x.shape[0]
    if r.shape != (n,) or r.dtype.kind != "f":
        raise StateError(str(p), f"r must be ({n},) float, got {r.shape} {r.dtype}")
    if offsets.ndim != 1 or offsets.dtype.kind not in "iu" or len(offsets) < 1:
        raise StateError(str(p), "offsets must be a 1-d integer array")
    if offsets[0] != 0 or offsets[-1] != n or np.any(np.diff(offsets) < 1):
        raise StateError(str(p), "offsets must start at 0, end at N and increase")
    if box.shape != (3,) or box.dtype.kind not in "iuf" or not np.all(np.isfinite(box)) or np.any(box <= 0):
        raise StateError(str(p), "box must be 3 positive numbers")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(r))):
        raise StateError(str(p), "x or r holds NaN or inf")
    if np.any(r <= 0):
        raise StateError(str(p), "radii must be > 0")
    nf = len(offsets) - 1
    mu = files.get("mu")
    if mu is None or mu.shape != (n, 3):
        mu = _directions_from_centres(x, offsets)
    mu0 = files.get("mu0")
    if mu0 is None or mu0.shape != (nf, 3):
        mu0 = _chords(x, offsets)
    d_orig = files.get("d_orig")
    a_orig = files.get("a_orig")
    if d_orig is None or d_orig.shape != (n,) or a_orig is None or a_orig.shape != (n,):
        from engine.randomwalk import original_geometry

        d_orig, a_orig = original_geometry(np.ascontiguousarray(x, dtype=np.float64),
                                           np.ascontiguousarray(offsets, dtype=np.int64))
    system = FiberSystem(x, r, mu, offsets, box, mu0, d_orig, a_orig)
    meta: dict[str, Any] = {}
    if "meta_json" in files:
        try:
            meta = json.loads(str(files["meta_json"]))
        except json.JSONDecodeError as e:
            raise StateError(str(p), f"corrupt metadata ({e})") from None
        if not isinstance(meta, dict):
            raise StateError(str(p), "corrupt metadata (not a JSON object)")
        _check_meta(p, meta)
    skip = set(REQUIRED) | {"mu", "mu0", "d_orig", "a_orig", "meta_json", "format_version"}
    arrays = {k: v for k, v in files.items() if k not in skip}
    _check_history(p, arrays)
    return system, meta, arrays


_STRICT: Any = object()


def state_config(meta: Any, name: str = "state", default: Any = _STRICT) -> Any:
    """The configuration a state was packed with: its metadata's ``config_toml`` parsed and validated.

    Parameters
    ----------
    meta : dict
        The metadata of `load_state`.
    name : str, default "state"
        The key of the error for a config that does not parse (the state file's path, usually).
    default : optional
        Without it, a state saved without a config gives the defaults (``Config()``) and a bad config raises.
        With it, both give ``default`` instead (as does ``meta`` that is not a dict).

    Returns
    -------
    engine.config.Config, or ``default``

    Raises
    ------
    ConfigError
        Without ``default``: the saved config is not valid TOML or not a valid config.
    """
    from engine.config import Config, loads_toml
    from engine.errors import ConfigError

    text = meta.get("config_toml") if isinstance(meta, dict) else None
    if default is _STRICT:
        return Config() if text is None else loads_toml(text, name=name)
    if not isinstance(text, str):
        return default
    try:
        return loads_toml(text, name=name)
    except ConfigError:
        return default


def _check_meta(p: Path, meta: dict[str, Any]) -> None:
    """The metadata fields a packer resumes from, when present, must have their types (``Packer.state_meta``)."""
    from engine.status import STATUSES

    def is_int(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    checks = {
        "step": (lambda v: is_int(v) and v >= 0, "a whole number >= 0"),
        "seed": (lambda v: is_int(v) and 0 <= v < 2**63, "a whole number in [0, 2^63)"),
        "status": (lambda v: v in STATUSES, f"one of {', '.join(STATUSES)}"),
        "converged": (lambda v: isinstance(v, bool), "true or false"),
        "end_step_done": (lambda v: isinstance(v, bool), "true or false"),
        "seconds": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v < float("inf"),
                    "a number >= 0"),
        "config_toml": (lambda v: isinstance(v, str), "a string"),
    }
    for key, (ok, what) in checks.items():
        if key in meta and not ok(meta[key]):
            raise StateError(str(p), f"corrupt metadata: {key} must be {what} (got {meta[key]!r})")
    if "runner" in meta:
        _check_runner(p, meta["runner"], is_int)


def _check_runner(p: Path, st: Any, is_int: Any) -> None:
    """The runner's position (``Runner.state_dict``), when present, must have the types it is restored from."""
    from engine.status import STATUSES

    if not isinstance(st, dict):
        raise StateError(str(p), f"corrupt metadata: runner must be a JSON object (got {st!r})")
    checks = {
        "index": (True, lambda v: is_int(v) and v >= 0, "a whole number >= 0"),
        "round_start": (True, lambda v: v is None or (is_int(v) and v >= 0), "a whole number >= 0 or null"),
        "base": (True, lambda v: isinstance(v, dict), "a JSON object"),
        "round_params": (False, lambda v: v is None or isinstance(v, dict), "a JSON object"),
        "applied": (False, lambda v: v is None or isinstance(v, dict), "a JSON object"),
        "log": (False, lambda v: v is None or isinstance(v, list), "a list"),
        "status": (False, lambda v: v in STATUSES, f"one of {', '.join(STATUSES)}"),
        "last_converged": (False, lambda v: v is None or isinstance(v, bool), "true, false or null"),
        "reopened": (False, lambda v: isinstance(v, bool), "true or false"),
        "schedule": (False, lambda v: isinstance(v, dict), "a JSON object"),
    }
    for key, (required, ok, what) in checks.items():
        if key not in st:
            if required:
                raise StateError(str(p), f"corrupt metadata: runner.{key} is missing")
        elif not ok(st[key]):
            raise StateError(str(p), f"corrupt metadata: runner.{key} must be {what} (got {st[key]!r})")


def _check_history(p: Path, arrays: dict[str, np.ndarray]) -> None:
    """A packer history, when present, must be complete 1-d columns of one length (``hist_*``, ``rec_*``)."""
    from engine.packer import HISTORY_COLUMNS

    for prefix, required in (("hist_", HISTORY_COLUMNS), ("rec_", ("step",))):
        cols = {k: v for k, v in arrays.items() if k.startswith(prefix)}
        if f"{prefix}step" not in cols:
            continue
        for c in required:
            if f"{prefix}{c}" not in cols:
                raise StateError(str(p), f"incomplete history: missing array {prefix}{c!s}")
        n = cols[f"{prefix}step"].shape
        for k, v in cols.items():
            if v.ndim != 1 or v.shape != n or v.dtype.kind not in "iuf":
                raise StateError(str(p), f"history array {k} must be 1-d numbers of length {n[0] if n else 0}, "
                                         f"got {v.shape} {v.dtype}")
        step = cols[f"{prefix}step"]
        if step.size and not (np.all(np.isfinite(step)) and np.all(step >= 0) and np.all(step == np.floor(step))):
            raise StateError(str(p), f"history array {prefix}step must hold whole numbers >= 0")


def _directions_from_centres(x: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    mu = np.zeros_like(x, dtype=np.float64)
    mu[:, 2] = 1.0
    for f in range(len(offsets) - 1):
        a, b = offsets[f], offsets[f + 1]
        if b - a >= 2:
            d = np.diff(x[a:b], axis=0)
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
            mu[a + 1:b] = d
            mu[a] = d[0]
    return mu


def _chords(x: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    out = np.zeros((len(offsets) - 1, 3))
    out[:, 2] = 1.0
    for f in range(len(offsets) - 1):
        a, b = offsets[f], offsets[f + 1]
        c = x[b - 1] - x[a]
        n = np.linalg.norm(c)
        if n > 0:
            out[f] = c / n
    return out
