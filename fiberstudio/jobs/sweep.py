"""Parameter sweeps: many packings over a grid of config values, run on Dask.

A sweep file (TOML, see ``docs/sweeps.md``) holds a base configuration (a
preset, a ``[base]`` table laid out like a config, or a config file), the
varied keys (``[grid]``: cartesian product; ``[zip]`` / ``[[zip]]``: lists of
equal length varied together), the seeds of every point and options for each
packing (``[pack]``).

Every realization (one point, one seed) is one ``pack`` job: it writes its own
folder ``OUT/runs/<point-id>-seed<k>/`` exactly as ``fiberstudio pack`` does.
``OUT/results.csv`` has one row per realization and is rewritten atomically
each time a result arrives. A rerun skips finished realizations and resumes
unfinished ones from their checkpoint. A sweep is refused (before anything is
written) where it would lose another sweep's results: ``OUT/results.csv``
lists realizations it does not have, or a finished realization's folder holds
another config (:func:`survey`; ``overwrite=True`` / ``--overwrite`` goes on).

The jobs run on ``dask.distributed``: an embedded ``LocalCluster`` of process
workers by default, or an existing cluster given by its scheduler address.
The function the workers run, :func:`run_one`, is importable and returns a
plain dict. Nothing here imports Qt.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import re
import socket
import sys
import time
import tomllib
import traceback
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from engine.config import FIELDS, GROUPS, Config, is_dist_subkey, load_toml, read_input_file
from engine.errors import ConfigError, StateError
from engine.files import remove_stale_temporaries
from engine.tuning import set_threads

SWEEP_KEYS = ("preset", "base", "grid", "zip", "seeds", "pack")
PACK_KEYS = ("checkpoint_every", "exports", "snapshot", "contacts")
FINISHED = ("converged", "not_converged", "overlap_too_large", "numerical_error", "random_walk")
OK_STATUSES = ("converged", "random_walk")
FINAL_KEYS = ("volume_fraction", "volume_fraction_analytic", "length", "radius", "kappa1", "kappa2", "beta",
              "aspect_ratio", "max_overlap", "overlap_pairs")
#: results.csv's columns of what a converged realization kept of its random walk (report.json's ``structure``)
STRUCTURE_COLUMNS = {"kept_kappa1": "kappa1_ratio", "kept_kappa2": "kappa2_ratio", "kept_beta": "beta_ratio",
                     "volume_fraction_minus_requested": "volume_fraction_minus_requested",
                     "within_bands": "within_bands"}
RUN_FILES = ("report.json", "state.npz", "history.csv", "checkpoint.npz", "error.txt", "contacts.csv")
RESULTS = "results.csv"
#: most realizations (points x seeds) in one sweep: each is a full packing, and validating one costs ~0.25 ms
#: and ~7 kB up front, so 10^5 is ~25 s and ~1 GB before the first packing starts
MAX_REALIZATIONS = 100_000


# --------------------------------------------------------------------------
# the sweep file


@dataclass
class Realization:
    """One packing of a sweep: a point of the grid and a seed."""

    point: int  # index of the point in the product order
    point_id: str  # stable id: a hash of the point's (normalized) values
    seed: int
    values: dict[str, Any]  # swept key -> normalized value
    config: Config

    @property
    def run_id(self) -> str:
        return f"{self.point_id}-seed{self.seed}"


@dataclass
class Sweep:
    """A parsed and fully validated sweep."""

    base: Config
    keys: list[str]
    points: list[dict[str, Any]]
    seeds: list[int]
    checkpoint_every: int = 0
    exports: tuple[str, ...] = ()
    snapshot: bool = False
    contacts: bool = False  #: each realization also writes its contacts CSV (``runs/<id>/contacts.csv``)
    realizations: list[Realization] = field(default_factory=list)
    text: str = ""


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file; every generated config is validated up front.

    Raises
    ------
    ConfigError
        Naming the offending key, for a bad file, key or value.
    """
    p = Path(path)
    return loads_sweep(read_input_file(p), name=str(p), base_dir=p.parent)


def loads_sweep(text: str, name: str = "sweep", base_dir: str | Path = ".") -> Sweep:
    """Parse and validate sweep TOML text (``base = "file.toml"`` is relative to ``base_dir``)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(name, None, f"invalid TOML: {e}") from None
    except ValueError as e:  # an integer beyond Python's int-string conversion limit
        raise ConfigError(name, None, f"invalid TOML: {_long_integer(text) or e}") from None
    sw = parse_sweep(data, base_dir=base_dir)
    sw.text = text
    return sw


def _long_integer(text: str) -> str | None:
    """Where a too-long integer literal is (for the error message), or None if none is found."""
    limit = sys.get_int_max_str_digits() or 4300
    m = re.search("[0-9_]{" + str(limit + 1) + ",}", text)
    if m is None:
        return None
    start = text.rfind("\n", 0, m.start()) + 1
    line = text.count("\n", 0, m.start()) + 1
    key = text[start:m.start()].split("=", 1)[0].strip() if "=" in text[start:m.start()] else ""
    digits = sum(c.isdigit() for c in m.group())
    return (f"line {line}: " + (f"{key} = " if key else "")
            + f"an integer of {digits} digits (at most {limit} can be read)")


def parse_sweep(data: dict, base_dir: str | Path = ".") -> Sweep:
    """Validate a sweep given as a dict (the parsed TOML)."""
    if not isinstance(data, dict):
        raise ConfigError("sweep", data, "must be a table")
    for k in data:
        if k not in SWEEP_KEYS:
            hint = " (config tables go under [base])" if k in GROUPS or k == "seed" else ""
            raise ConfigError(str(k), data[k],
                              "unknown key in the sweep file; it takes " + ", ".join(SWEEP_KEYS) + hint)
    base = _base_config(data, Path(base_dir))
    factors: list[tuple[list[str], list[tuple]]] = []
    seen: dict[str, str] = {}
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise ConfigError("grid", grid, "must be a table of dotted config keys, each with a list of values")
    for k, vals in _flatten(grid, "grid").items():
        _check_swept_key(k, vals, "grid", seen, base)
        factors.append(([k], [(v,) for v in vals]))
    zips = data.get("zip", [])
    if isinstance(zips, dict):
        zips = [zips]
    if not isinstance(zips, list) or not all(isinstance(z, dict) for z in zips):
        raise ConfigError("zip", zips, "must be a table [zip] or an array of tables [[zip]] of lists of equal length")
    for i, z in enumerate(zips):
        where = "zip" if len(zips) == 1 else f"zip[{i}]"
        flat = _flatten(z, where)
        if not flat:
            raise ConfigError(where, z, "is empty; give lists of equal length")
        lengths = {k: len(v) for k, v in flat.items() if isinstance(v, list)}
        for k, vals in flat.items():
            _check_swept_key(k, vals, where, seen, base)
        if len(set(lengths.values())) > 1:
            raise ConfigError(where, lengths, "lists must all have the same length")
        keys = list(flat)
        factors.append((keys, list(zip(*(flat[k] for k in keys)))))
    if "fibers.count" in seen and "fibers.volume_fraction" in seen:
        raise ConfigError("fibers.volume_fraction", None, "vary fibers.count or fibers.volume_fraction, not both")
    seeds = _seeds(data.get("seeds"), base)
    ck, exports, snapshot, contacts = _pack_options(data.get("pack", {}))
    keys = [k for ks, _ in factors for k in ks]
    _check_count(factors, seeds)  # before building any point: a product of lists can be astronomically long
    sw = Sweep(base=base, keys=keys, points=[], seeds=seeds, checkpoint_every=ck, exports=exports, snapshot=snapshot,
               contacts=contacts)
    ids: dict[str, int] = {}
    for i, combo in enumerate(itertools.product(*(vals for _, vals in factors))):
        raw = {k: v for (ks, _), tup in zip(factors, combo) for k, v in zip(ks, tup)}
        cfg, values = _point_config(base, raw, i)
        pid = point_id(values)
        if pid in ids:
            raise ConfigError(", ".join(keys) or "grid", label(values),
                              f"points {ids[pid]} and {i} are the same configuration; remove the duplicate value")
        ids[pid] = i
        sw.points.append(values)
        for s in seeds:
            sw.realizations.append(Realization(i, pid, s, values, cfg.with_values({"seed": s})))
    return sw


def _base_config(data: dict, base_dir: Path) -> Config:
    from engine.presets import preset

    cfg = Config()
    base = data.get("base")
    if "preset" in data:
        if not isinstance(data["preset"], str):
            raise ConfigError("preset", data["preset"], "must be the name of a preset (see `fiberstudio presets`)")
        if isinstance(base, str):
            raise ConfigError("base", base, "give preset or a base config file, not both "
                              "(a [base] table can refine a preset)")
        cfg = preset(data["preset"])
    if base is None:
        return cfg
    if isinstance(base, str):
        return load_toml(base_dir / base)
    if not isinstance(base, dict):
        raise ConfigError("base", base, "must be a table laid out like a config, or the path of a config file")
    values: dict[str, Any] = {}
    for top, v in base.items():
        if top == "seed":
            values["seed"] = v
            continue
        if top not in GROUPS:
            hint = ""
            if top in SWEEP_KEYS:
                hint = f"; {top} is a top-level key of the sweep file: write it before the first [table]"
            raise ConfigError(f"base.{top}", v,
                              "unknown key; [base] takes seed or the tables " + ", ".join(GROUPS) + hint)
        if not isinstance(v, dict):
            raise ConfigError(f"base.{top}", v, "must be a table")
        for sub, vv in v.items():
            values[f"{top}.{sub}"] = vv
    if "fibers.count" in values and "fibers.volume_fraction" in values:
        raise ConfigError("fibers.volume_fraction", values["fibers.volume_fraction"],
                          "give either fibers.count or fibers.volume_fraction, not both (in [base])")
    try:
        return cfg.with_values(values)
    except ConfigError as e:
        raise ConfigError(e.key, e.value, f"{e.reason} (in [base])") from None


def _flatten(table: dict, where: str) -> dict[str, Any]:
    """Dotted keys of a [grid]/[zip] table: quoted ("orientation.beta") and nested (orientation.beta) alike."""
    out: dict[str, Any] = {}

    def walk(prefix: str, v: Any) -> None:
        if isinstance(v, dict):
            if not v and prefix:
                raise ConfigError(prefix, v, f"is an empty table in [{where}]; give a list of values")
            for k, vv in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), vv)
        else:
            out[prefix] = v

    walk("", table)
    return out


def _check_swept_key(k: str, vals: Any, where: str, seen: dict[str, str], base: Config) -> None:
    if k == "seed":
        raise ConfigError("seed", vals, f"is not varied in [{where}]; give the seeds with seeds = N or seeds = [..]")
    if k not in FIELDS and not is_dist_subkey(k):
        raise ConfigError(k, vals, f"unknown config key in [{where}]; use dotted names such as orientation.beta")
    if k in seen:
        raise ConfigError(k, vals, f"is varied both in [{seen[k]}] and in [{where}]")
    seen[k] = where
    if not isinstance(vals, list) or not vals:
        raise ConfigError(k, vals, f"must be a non-empty list of values in [{where}]")
    if is_dist_subkey(k):
        parent = ".".join(k.split(".")[:2])
        if not isinstance(base.get(parent), dict):
            raise ConfigError(k, vals, f"needs {parent} to be a distribution table {{dist = ...}} in the base config")


def _point_config(base: Config, raw: dict[str, Any], index: int) -> tuple[Config, dict[str, Any]]:
    from engine.schedule import check_round_values

    try:
        cfg = base.with_values(raw)
        check_round_values(cfg.to_dict())  # a schedule table's values at this point, before any run
    except ConfigError as e:
        raise ConfigError(e.key, e.value, f"{e.reason} (sweep point {index}: {label(raw)})") from None
    values: dict[str, Any] = {}
    for k in raw:
        if is_dist_subkey(k):
            parent, sub = k.rsplit(".", 1)
            values[k] = cfg.get(parent)[sub]
        else:
            values[k] = cfg.get(k)
    return cfg, values


def _seeds(spec: Any, base: Config) -> list[int]:
    hi = FIELDS["seed"].hi
    if spec is None:
        return [int(base.seed)]
    if isinstance(spec, int) and not isinstance(spec, bool):
        if spec < 1:
            raise ConfigError("seeds", _short(spec), "must be >= 1 (seeds = N runs the seeds 1..N) or a list of seeds")
        if spec > MAX_REALIZATIONS:
            raise ConfigError("seeds", _short(spec), f"is too large: a sweep runs at most {MAX_REALIZATIONS} "
                              "realizations (points x seeds); seeds = N runs the seeds 1..N")
        return list(range(1, spec + 1))
    if isinstance(spec, list) and spec:
        out = []
        for s in spec:
            if not isinstance(s, int) or isinstance(s, bool) or s < 0 or s > hi:
                raise ConfigError("seeds", spec, f"every seed must be an integer in [0, {hi}]")
            out.append(int(s))
        if len(set(out)) != len(out):
            raise ConfigError("seeds", spec, "holds the same seed twice")
        return out
    raise ConfigError("seeds", spec, "must be a number N >= 1 (the seeds 1..N) or a non-empty list of integers")


def _short(v: Any) -> Any:
    """``v``, or a short description of an integer too long to print in a one-line error."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**30:
        return f"an integer of {len(str(abs(v)))} digits"
    return v


def _check_count(factors: list[tuple[list[str], list[tuple]]], seeds: list[int]) -> None:
    """Refuse a sweep of more than `MAX_REALIZATIONS` realizations before any of them is built."""
    n_points = math.prod(len(vals) for _, vals in factors)
    total = n_points * len(seeds)
    if total <= MAX_REALIZATIONS:
        return
    if n_points > MAX_REALIZATIONS or len(seeds) == 1:
        where = ", ".join(f"{ks[0]}: {len(vals)}" if len(ks) == 1 else f"{'+'.join(ks)}: {len(vals)}"
                          for ks, vals in factors)
        raise ConfigError("grid", None, f"{n_points} points ({where}) x {len(seeds)} seeds = {total} "
                          f"realizations; a sweep runs at most {MAX_REALIZATIONS}")
    raise ConfigError("seeds", len(seeds), f"{n_points} points x {len(seeds)} seeds = {total} realizations; "
                      f"a sweep runs at most {MAX_REALIZATIONS}")


def _pack_options(pack: Any) -> tuple[int, tuple[str, ...], bool, bool]:
    from fiberstudio.jobs.pack import parse_exports

    if not isinstance(pack, dict):
        raise ConfigError("pack", pack, "must be a table with " + ", ".join(PACK_KEYS))
    for k in pack:
        if k not in PACK_KEYS:
            raise ConfigError(f"pack.{k}", pack[k], "unknown key; [pack] takes " + ", ".join(PACK_KEYS))
    ck = pack.get("checkpoint_every", 0)
    if not isinstance(ck, int) or isinstance(ck, bool) or ck < 0:
        raise ConfigError("pack.checkpoint_every", ck, "must be an integer >= 0 (0: no checkpoints)")
    ex = pack.get("exports", ())
    if isinstance(ex, list):
        if not all(isinstance(t, str) for t in ex):
            raise ConfigError("pack.exports", ex, "must be a list of format names")
        ex = ",".join(ex)
    if not isinstance(ex, (str, tuple)):
        raise ConfigError("pack.exports", ex, "must be a list of format names such as [\"vtp\", \"tiff\"]")
    try:
        exports = parse_exports(ex) if isinstance(ex, str) else ()
    except ConfigError as e:
        raise ConfigError("pack.exports", e.value, e.reason) from None
    snap = pack.get("snapshot", False)
    if not isinstance(snap, bool):
        raise ConfigError("pack.snapshot", snap, "must be true or false")
    contacts = pack.get("contacts", False)
    if not isinstance(contacts, bool):
        raise ConfigError("pack.contacts", contacts, "must be true or false (true: each realization writes "
                          "its contacts.csv)")
    return ck, exports, snap, contacts


def point_id(values: dict[str, Any]) -> str:
    """Stable id of a point: ``p`` and 8 hex digits of a hash of its normalized values."""
    text = json.dumps(values, sort_keys=True, separators=(",", ":"))
    return "p" + hashlib.sha1(text.encode("utf-8")).hexdigest()[:8]


def label(values: dict[str, Any]) -> str:
    """``key=value, ...`` of a sweep point's varied values (``(base)`` for none)."""
    return ", ".join(f"{k}={cell(v)}" for k, v in values.items()) or "(base)"


# --------------------------------------------------------------------------
# one realization (runs on a Dask worker)


def realization_state(run_dir: str | Path, cfg: Config) -> str:
    """Where a realization stands: ``done``, ``resume`` or ``fresh``.

    ``done``: ``config.toml`` equals ``cfg`` and ``report.json`` (with the same
    seed, a final status and no ``error``), ``state.npz`` and ``history.csv`` are present.
    ``resume``: same config, not done, and ``checkpoint.npz`` is present.
    ``fresh``: anything else (no folder, another config, no checkpoint).
    """
    return _realization_state(Path(run_dir), cfg)[0]


def _realization_state(rd: Path, cfg: Config) -> tuple[str, bool]:
    """:func:`realization_state`, and whether the folder holds a finished packing of another config (which a
    fresh run would replace)."""
    try:
        old = load_toml(rd / "config.toml")
    except ConfigError:
        return "fresh", False
    from fiberstudio.jobs.pack import read_report

    rep = read_report(rd)
    if old != cfg:
        return "fresh", rep is not None and rep.get("status") in FINISHED
    # a report with an ``error`` (its end step failed; the packed state was kept) is not a finished run
    if (rep is not None and rep.get("status") in FINISHED and rep.get("seed") == cfg.seed and "error" not in rep
            and (rd / "state.npz").exists() and (rd / "history.csv").exists()):
        return "done", False
    from fiberstudio.jobs.pack import CHECKPOINT

    return ("resume" if (rd / CHECKPOINT).exists() else "fresh"), False


def _held_run_ids(outp: Path) -> tuple[list[str] | None, str | None]:
    """The realizations whose results ``OUT/results.csv`` holds (a row that ran, or whose folder exists), or
    why it is not a sweep's results table; ``([], None)`` without one."""
    table = outp / RESULTS
    if not table.exists():
        return [], None
    try:
        with open(table, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        return None, f"{RESULTS} cannot be read ({getattr(e, 'strerror', None) or e})"
    if rows and not {"run_dir", "status"} <= set(rows[0]):
        return None, f"{RESULTS} is not a sweep's results table (no run_dir or status column)"
    held = []
    for r in rows:
        rd = str(r.get("run_dir") or "")
        name = rd[len("runs/"):] if rd.startswith("runs/") else rd
        if name and (r.get("status") not in ("", "pending", None) or (outp / "runs" / name).is_dir()):
            held.append(name)
    return held, None


def survey(sweep: Sweep, out: str | Path) -> tuple[dict[str, str], str | None]:
    """Each realization's state in ``OUT`` (:func:`realization_state`), and why writing ``sweep`` there would
    lose another sweep's results (None: it would not).

    A rerun of the same sweep, or of the sweep extended (more values, more seeds), loses nothing. Refused:
    ``OUT/results.csv`` lists realizations this sweep does not have (a rerun would drop them from it), a
    finished realization's folder holds another config (it would be packed again from scratch), or
    ``OUT/results.csv`` is not a sweep's results table.
    """
    outp = Path(out)
    runs = outp / "runs"
    states: dict[str, str] = {}
    replaced: list[str] = []
    for rz in sweep.realizations:
        st, other = _realization_state(runs / rz.run_id, rz.config)
        states[rz.run_id] = st
        if other:
            replaced.append(rz.run_id)
    held, bad = _held_run_ids(outp)
    if bad is not None:
        return states, f"{bad}; give another -o OUT, or --overwrite to replace it"
    gone = [rid for rid in held or [] if rid not in states]
    if gone:
        return states, (f"holds the results of another sweep: {len(gone)} of the {len(held or [])} realizations "
                        f"of its {RESULTS} are not in this sweep (e.g. runs/{gone[0]}); give another -o OUT, or "
                        f"--overwrite to replace its {RESULTS} and sweep.toml (the run folders are kept)")
    if replaced:
        return states, (f"holds {len(replaced)} finished realizations of another configuration, which this "
                        f"sweep would pack again from scratch (e.g. runs/{replaced[0]}: its config.toml differs "
                        "from this sweep's); give another -o OUT, or --overwrite to replace them")
    return states, None


def _clean_run_dir(rd: Path) -> None:
    """Remove the outputs of an earlier (stale or unfinished) realization before a fresh start."""
    for name in RUN_FILES:
        try:
            (rd / name).unlink()
        except FileNotFoundError:
            pass


def _clear_done(rd: Path) -> None:
    """Remove the temporary files a kill left in a finished realization's folder (a snapshot's, say; a run
    clears its own in `fiberstudio.jobs.pack.run_pack`), while holding the folder's lock; a folder another
    process is writing is left to it."""
    from fiberstudio.jobs.lock import acquire

    try:
        lock = acquire(rd, "fiberstudio sweep", echo=lambda _text: None)
    except ConfigError:
        return
    with lock:
        remove_stale_temporaries(rd)


def row_from_report(rep: dict) -> dict:
    """The results.csv fields of a report.json."""
    final = rep.get("final") or {}
    row = {
        "status": rep.get("status"),
        "steps": rep.get("steps"),
        "seconds": rep.get("seconds"),
        "n_fibers": rep.get("n_fibers"),
        "n_balls": rep.get("n_balls"),
        "requested_volume_fraction": (rep.get("requested") or {}).get("volume_fraction"),
        "error": "",
    }
    for k in FINAL_KEYS:
        row[f"final_{k}"] = final.get(k)
    st = rep.get("structure") or {}
    for col, k in STRUCTURE_COLUMNS.items():
        row[col] = st.get(k)
    return row


def run_one(config: dict, run_dir: str, *, checkpoint_every: int = 0, exports: tuple[str, ...] = (),
            snapshot: bool = False, threads: int | None = None, contacts: bool = False) -> dict:
    """Run (or skip, or resume) one realization and return its results row as a plain dict.

    This is what the Dask workers execute. It never raises for a failing
    packing: any exception becomes ``status = "error"`` with the message (and
    the traceback in ``run_dir/error.txt``).

    Parameters
    ----------
    config : dict
        The realization's full config (``Config.to_dict()``).
    run_dir : str
        Its output folder (absolute; on a filesystem the workers share).
    checkpoint_every, exports, snapshot
        As for :func:`fiberstudio.jobs.pack.run_pack`.
    threads : int, optional
        numba threads for this packing (results do not depend on it).
    contacts : bool
        Also write ``run_dir/contacts.csv`` (`fiberstudio.jobs.pack.run_pack`'s ``contacts``).
    """
    t0 = time.perf_counter()
    rd = Path(run_dir)
    row: dict[str, Any] = {"host": socket.gethostname(), "pid": os.getpid()}
    action = "ran"
    try:
        set_threads(threads, clamp=True)
        cfg = Config(config)
        from fiberstudio.jobs.pack import read_report, run_pack

        state = realization_state(rd, cfg)
        if state == "done":
            _clear_done(rd)
            rep = read_report(rd) or {}
            action = "skipped"
        else:

            kw = dict(quiet=True, checkpoint_every=int(checkpoint_every), snapshot=bool(snapshot),
                      exports=tuple(exports), contacts=rd / "contacts.csv" if contacts else None)
            res = None
            if state == "resume":
                try:
                    res = run_pack(None, rd, resume=True, **kw)
                    action = "resumed"
                except StateError:  # an unreadable checkpoint: start over
                    res = None
            if res is None:
                rd.mkdir(parents=True, exist_ok=True)
                _clean_run_dir(rd)
                res = run_pack(cfg, rd, **kw)
            rep = res.report
        row.update(row_from_report(rep))
    except Exception as e:  # a failing realization is recorded, never fatal
        row.update(status="error", error=f"{type(e).__name__}: {e}".replace("\n", " "))
        try:
            rd.mkdir(parents=True, exist_ok=True)
            (rd / "error.txt").write_text(traceback.format_exc(), encoding="utf-8")
        except OSError:
            pass
    row["action"] = action
    row["wall_seconds"] = time.perf_counter() - t0
    return row


def worker_info(out_dir: str) -> dict:
    """Probe run on a worker before a sweep on an existing cluster."""
    import numba

    return {"host": socket.gethostname(), "pid": os.getpid(), "out_visible": os.path.isdir(out_dir),
            "numba_threads": int(numba.config.NUMBA_NUM_THREADS), "python": sys.version.split()[0]}


# --------------------------------------------------------------------------
# results.csv


def cell(v: Any) -> Any:
    """A value as a results.csv cell: None and non-finite floats empty, lists and tables as compact JSON."""
    if v is None:
        return ""
    if isinstance(v, float) and not math.isfinite(v):
        return ""
    if isinstance(v, (dict, list, tuple)):
        return json.dumps(v, separators=(",", ":"))
    return v


class ResultsTable:
    """One row per realization, in sweep order; written atomically on every update."""

    def __init__(self, path: Path, sweep: Sweep) -> None:
        self.path = path
        self.sweep = sweep
        self.columns = (["point", "point_id", "seed", *sweep.keys, "status", "action", "steps", "seconds",
                         "wall_seconds", "n_fibers", "n_balls", "requested_volume_fraction"]
                        + [f"final_{k}" for k in FINAL_KEYS] + list(STRUCTURE_COLUMNS) + ["run_dir", "host", "error"])
        self.rows: dict[str, dict] = {}
        for rz in sweep.realizations:
            self.rows[rz.run_id] = {"point": rz.point, "point_id": rz.point_id, "seed": rz.seed, **rz.values,
                                    "status": "pending", "run_dir": f"runs/{rz.run_id}"}

    def set(self, rz: Realization, result: dict) -> None:
        row = self.rows[rz.run_id]
        for k in self.columns[3 + len(self.sweep.keys):]:
            if k in result and k != "run_dir":
                row[k] = result[k]

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.rows.values():
            out[r["status"]] = out.get(r["status"], 0) + 1
        return out

    def write(self) -> None:
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            for r in self.rows.values():
                w.writerow([cell(r.get(c)) for c in self.columns])
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)


# --------------------------------------------------------------------------
# running a sweep


@dataclass
class SweepResult:
    out: Path
    rows: list[dict]
    counts: dict[str, int]
    ran: int  # realizations packed (or resumed) in this call
    skipped: int  # finished before this call

    @property
    def exit_code(self) -> int:
        """0 if every realization converged (or is a plain random walk), else 3."""
        return 0 if all(r["status"] in OK_STATUSES for r in self.rows) else 3


def cpu_count() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _have_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def check_dashboard(address: str | None) -> str | None:
    """The LocalCluster dashboard address ``[HOST]:PORT`` (or ``PORT``) checked, or None for no dashboard.

    ``none``, ``off`` and ``""`` turn the dashboard off; ``:0`` picks a free port. HOST must be a name or
    address of this machine (it is resolved, and a socket bound to it); a port already taken is left to Dask,
    which then picks a free one.

    Raises
    ------
    engine.errors.ConfigError
        Key ``dashboard``: not ``[HOST]:PORT``, a port outside ``[0, 65535]``, a host that is unknown or not
        this machine's.
    """
    if address is None:
        return None
    text = str(address).strip()
    if text.lower() in ("none", "off", ""):
        return None
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "", text
    form = "must be [HOST]:PORT (':8787', ':0' for a free port, 'localhost:8787') or none"
    if not port.isdigit():
        raise ConfigError("dashboard", text, form)
    if int(port) > 65535:
        raise ConfigError("dashboard", text, f"port {int(port)} is not a TCP port (0 to 65535; 0: a free one)")
    if host:
        try:
            family, kind, proto, _name, addr = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)[0]
        except (socket.gaierror, UnicodeError) as e:
            raise ConfigError("dashboard", text, f"unknown host {host!r} ({getattr(e, 'strerror', None) or e}); "
                              "give a name or address of this machine, or :PORT") from None
        try:
            with socket.socket(family, kind, proto) as sk:
                sk.bind((addr[0], 0))
        except OSError as e:
            raise ConfigError("dashboard", text, f"cannot listen on {host!r}, not an address of this machine "
                              f"({e.strerror or e})") from None
    return f"{host}:{int(port)}"


def check_scheduler(address: str | None) -> str | None:
    """``--scheduler``: a scheduler file (``.json``, or any existing file) must exist and be a file; an address
    (``tcp://host:8786``) is left to Dask, which names what is wrong with it when it connects.

    Raises
    ------
    engine.errors.ConfigError
        Key ``scheduler``: a scheduler file that does not exist, or a folder.
    """
    if not address:
        return address
    p = Path(address)
    if p.is_dir():
        raise ConfigError("scheduler", address, "is a folder; give a scheduler file (.json) or an address "
                          "tcp://host:8786")
    if address.endswith(".json") and not p.exists():
        raise ConfigError("scheduler", address, "the scheduler file does not exist (dask scheduler "
                          "--scheduler-file writes it); or give an address tcp://host:8786")
    return address


@contextmanager
def _children_ignore_interrupts() -> Iterator[None]:
    """SIGINT ignored while the LocalCluster starts its worker processes, which inherit that: a Ctrl-C (sent to
    the whole process group) then stops this process alone, which closes the cluster, instead of every worker
    printing its own KeyboardInterrupt traceback. A Ctrl-C during those few seconds of the start is lost. A no-op
    outside the main thread (no signal handling there); workers Dask restarts later (after one died) do not
    inherit it."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def quiet_dask() -> None:
    """No more log lines from ``distributed`` (and tornado, under it) in this process: what it logs while a
    cluster is torn down after a Ctrl-C (closed comms, cancelled tasks) is noise, not news."""
    import logging

    for name in ("distributed", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


@contextmanager
def dask_client(*, workers: int | None = None, scheduler: str | None = None, threads: int | None = None,
                dashboard: str | None = ":8787", echo: Callable[[str], None] = print) -> Iterator[Any]:
    """A ``dask.distributed`` client: on an embedded LocalCluster, or connected to ``scheduler``.

    The LocalCluster has ``workers`` process workers with one Dask thread each
    and ``threads`` numba threads each (``NUMBA_NUM_THREADS`` in the worker
    environment); its workers ignore SIGINT (:func:`_children_ignore_interrupts`). It is closed on exit, after
    a Ctrl-C without Dask's log lines (:func:`quiet_dask`); an external cluster is left running.

    Raises
    ------
    engine.errors.ConfigError
        Key ``dashboard`` (a bad address, :func:`check_dashboard`), ``scheduler`` (a missing scheduler file,
        a scheduler that cannot be reached) or ``dask`` (a LocalCluster that does not start).
    """
    import logging

    from dask.distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        check_scheduler(scheduler)
        try:
            if scheduler.endswith(".json") or os.path.isfile(scheduler):
                client = Client(scheduler_file=scheduler, timeout="30s")
            else:
                client = Client(scheduler, timeout="30s")
        except (OSError, TimeoutError, ValueError) as e:
            raise ConfigError("scheduler", scheduler, f"cannot connect to the Dask scheduler: {e}") from None
        echo(f"dask: connected to {client.scheduler.address}")
        if workers:
            echo(f"dask: waiting for {workers} workers ...")
            client.wait_for_workers(workers)
    else:
        if not _have_bokeh():
            dashboard = None
        env = {"NUMBA_NUM_THREADS": str(threads or 1), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
               "OPENBLAS_NUM_THREADS": "1"}
        dashboard = check_dashboard(dashboard)
        try:
            with _children_ignore_interrupts():
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=dashboard, env=env, silence_logs=logging.ERROR)
        except (RuntimeError, OSError, TimeoutError) as e:  # "Cluster failed to start: ...", from a socket error
            cause = e.__cause__ or e
            if dashboard is not None and isinstance(cause, OSError):
                raise ConfigError("dashboard", dashboard, f"the LocalCluster cannot serve its dashboard there "
                                  f"({cause}); give another address, :0 or none") from None
            raise ConfigError("dask", None, f"the LocalCluster failed to start ({type(cause).__name__}: "
                              f"{cause})") from None
        client = Client(cluster)
        echo(f"dask: LocalCluster with {workers} process workers x {threads or 1} numba threads "
             f"at {cluster.scheduler_address}")
    try:
        n = len(client.scheduler_info().get("workers", {}))
        if scheduler:
            echo(f"dask: {n} workers connected")
        if dashboard is None and not scheduler:
            echo("dask: dashboard off" + ("" if _have_bokeh() else " (install bokeh>=3.1 to get it)"))
        else:
            echo(f"dask: dashboard {client.dashboard_link}")
        yield client
    except KeyboardInterrupt:
        quiet_dask()  # the cluster closes below; the caller says "interrupted"
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_sweep(sweep: Sweep, out: str | Path, *, workers: int | None = None, scheduler: str | None = None,
              threads: int | None = None, dashboard: str | None = ":8787", quiet: bool = False,
              echo: Callable[[str], None] | None = None, overwrite: bool = False) -> SweepResult:
    """Run every unfinished realization of ``sweep`` and write ``OUT/results.csv``.

    Parameters
    ----------
    sweep : Sweep
        From :func:`load_sweep` (already validated).
    out : path
        Output folder; realizations go to ``OUT/runs/<point-id>-seed<k>/``.
    workers : int, optional
        LocalCluster process workers (default: the number of cores). With
        ``scheduler``, wait until this many workers are connected. 0 (without
        ``scheduler``): no Dask, the realizations run one after the other in
        this process (the Python API's default).
    scheduler : str, optional
        Address (``tcp://host:8786``) or scheduler file (``.json``) of an
        existing Dask cluster; no LocalCluster is started then.
    threads : int, optional
        numba threads per realization (LocalCluster default: cores // workers;
        with ``scheduler``: the workers' own setting).
    dashboard : str or None
        Dashboard address of the LocalCluster (``:0`` picks a free port; None: off).
    quiet : bool
        No progress bar and no messages.
    overwrite : bool
        Run even where ``OUT`` holds another sweep's results (:func:`survey`): its ``results.csv`` and
        ``sweep.toml`` are replaced, finished realizations of another config are packed again; the run folders
        of realizations not in ``sweep`` are kept.

    Raises
    ------
    engine.errors.ConfigError
        Key ``out``: ``OUT`` holds another sweep's results (without ``overwrite``); nothing is written then.
    """
    from fiberstudio.jobs.pack import prepare_out

    say = echo or ((lambda s: None) if quiet else (lambda s: print(s, flush=True)))
    outp = prepare_out(out).resolve()
    from fiberstudio.jobs.lock import acquire

    lock = acquire(outp, "fiberstudio sweep", echo=None if quiet else say)  # one writer per folder
    try:
        states, problem = survey(sweep, outp)
        if problem is not None:
            if not overwrite:
                raise ConfigError("out", None, f"{out} {problem}")
            say(f"sweep: --overwrite: {outp} {problem.split(';')[0]}: replacing them")
        return _run_sweep_locked(sweep, outp, say, states, workers=workers, scheduler=scheduler, threads=threads,
                                 dashboard=dashboard, quiet=quiet)
    finally:
        lock.release()


def _run_sweep_locked(sweep: Sweep, outp: Path, say: Callable[[str], None], states: dict[str, str], *,
                      workers: int | None, scheduler: str | None, threads: int | None, dashboard: str | None,
                      quiet: bool) -> SweepResult:
    """The body of :func:`run_sweep`, run while ``outp`` is locked; ``states`` are :func:`survey`'s."""
    from fiberstudio.jobs.pack import read_report

    runs = outp / "runs"
    runs.mkdir(exist_ok=True)
    if sweep.text:
        tmp = outp / ".sweep.toml.tmp"
        tmp.write_text(sweep.text, encoding="utf-8")
        os.replace(tmp, outp / "sweep.toml")
    table = ResultsTable(outp / RESULTS, sweep)
    todo: list[Realization] = []
    n_resume = 0
    for rz in sweep.realizations:
        rd = runs / rz.run_id
        st = states[rz.run_id]
        if st == "done":
            res = row_from_report(read_report(rd) or {})
            res["action"] = "skipped"
            table.set(rz, res)
        else:
            todo.append(rz)
            n_resume += st == "resume"
    table.write()
    n_all = len(sweep.realizations)
    skipped = n_all - len(todo)
    say(f"sweep: {n_all} realizations ({len(sweep.points)} points x {len(sweep.seeds)} seeds); "
        f"{skipped} finished already, {len(todo)} to run"
        + (f" ({n_resume} from a checkpoint)" if n_resume else "") + f" -> {outp}")
    for line in point_warnings(todo):
        say(line)
    if todo and workers == 0 and scheduler is None:
        kw = dict(checkpoint_every=sweep.checkpoint_every, exports=sweep.exports, snapshot=sweep.snapshot,
                  threads=threads, contacts=sweep.contacts)
        say("sweep: in this process (workers = 0)")
        _run_inline(todo, runs, kw, table, n_all, skipped, quiet)
    elif todo:
        if scheduler is None:
            workers = workers or cpu_count()
            workers = min(workers, len(todo))
            threads = threads or max(1, cpu_count() // workers)
        kw = dict(checkpoint_every=sweep.checkpoint_every, exports=sweep.exports, snapshot=sweep.snapshot,
                  threads=threads, contacts=sweep.contacts)
        with dask_client(workers=workers, scheduler=scheduler, threads=threads, dashboard=dashboard,
                         echo=say) as client:
            if scheduler:
                _probe(client, outp)
            _run_futures(client, todo, runs, kw, table, n_all, skipped, quiet)
    counts = table.counts()
    say("sweep: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) + f"; results in {outp / RESULTS}")
    for r in table.rows.values():
        if r["status"] == "error":
            say(f"  {r['run_dir']}: {r.get('error', '')}")
    return SweepResult(outp, list(table.rows.values()), counts, len(todo), skipped)


def point_warnings(todo: list[Realization]) -> list[str]:
    """``sweep: warning: ...`` lines, one per point with realizations to run, of what ``fiberstudio pack`` warns
    of before packing (`engine.report.packing_warning`: a request no hardcore packing holds, a related_path that
    only stretched fibers are accepted with); the point is named by its swept values."""
    from engine.report import packing_warning

    out, seen = [], set()
    for rz in todo:
        if rz.point in seen:
            continue
        seen.add(rz.point)
        if text := packing_warning(rz.config):
            out.append(f"sweep: warning: point {label(rz.values)}: {text}")
    return out


def _probe(client: Any, outp: Path) -> None:
    fut = client.submit(worker_info, str(outp), pure=False, key=f"fiberstudio-probe-{uuid.uuid4().hex[:8]}")
    try:
        info = fut.result()
    except Exception as e:
        raise ConfigError("scheduler", client.scheduler.address,
                          f"the workers cannot run fiberstudio.jobs.sweep ({type(e).__name__}: {e}); "
                          "install fiberstudio in the workers' environment") from None
    if not info["out_visible"]:
        raise ConfigError("out", str(outp), f"is not visible on worker host {info['host']}; "
                          "put OUT on a filesystem shared by the workers, under the same path")


def _run_inline(todo: list[Realization], runs: Path, kw: dict, table: ResultsTable, n_all: int, skipped: int,
                quiet: bool) -> None:
    """Run the realizations one after the other in this process (:func:`run_one`, as a worker would), writing
    ``results.csv`` after each; numba's thread count of this thread is put back afterwards."""
    from engine import tuning
    from fiberstudio.progress import ProgressBar

    bar = ProgressBar(n_all, quiet=quiet, unit="run", initial=skipped)
    try:
        with tuning.threads(None):  # run_one sets each realization's count
            for rz in todo:
                table.set(rz, run_one(rz.config.to_dict(), str(runs / rz.run_id), **kw))
                table.write()
                bar.done()
    finally:
        bar.close()


def _run_futures(client: Any, todo: list[Realization], runs: Path, kw: dict, table: ResultsTable,
                 n_all: int, skipped: int, quiet: bool) -> None:
    from dask.distributed import as_completed

    from fiberstudio.progress import ProgressBar

    token = uuid.uuid4().hex[:8]
    futs = {}
    for rz in todo:
        f = client.submit(run_one, rz.config.to_dict(), str(runs / rz.run_id), **kw, pure=False,
                          key=f"pack-{rz.run_id}-{token}")
        futs[f] = rz
    bar = ProgressBar(n_all, quiet=quiet, unit="run", initial=skipped)
    try:
        for f in as_completed(futs):
            rz = futs[f]
            try:
                res = f.result()
            except Exception as e:  # a worker died (e.g. out of memory) or the task could not run
                res = {"status": "error", "action": "ran", "error": f"{type(e).__name__}: {e}".replace("\n", " ")}
            table.set(rz, res)
            table.write()
            f.release()
            c = table.counts()
            bar.note(", ".join(f"{k} {v}" for k, v in sorted(c.items()) if k != "pending"))
            bar.done()
    finally:
        bar.close()
        pending = [f for f in futs if not f.done()]
        if pending:
            client.cancel(pending)


def dry_run(sweep: Sweep, out: str | Path | None = None) -> list[dict]:
    """The realizations with their state (``done`` / ``resume`` / ``fresh``), without running anything."""
    rows = []
    for rz in sweep.realizations:
        st = "fresh"
        if out is not None:
            st = realization_state(Path(out) / "runs" / rz.run_id, rz.config)
        rows.append({"run_id": rz.run_id, "point": rz.point, "seed": rz.seed, "values": rz.values, "state": st})
    return rows


__all__ = ["Sweep", "Realization", "SweepResult", "load_sweep", "loads_sweep", "parse_sweep", "run_one",
           "run_sweep", "realization_state", "survey", "dask_client", "check_dashboard", "check_scheduler",
           "quiet_dask", "dry_run", "point_id"]
