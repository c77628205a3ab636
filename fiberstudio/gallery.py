"""Batch rendering of many states and galleries of a sweep (off-screen, no Qt).

:func:`collect` turns the inputs of ``fiberstudio render`` (state files, globs, pack folders, sweep folders)
into :class:`Item` s, each with a name for its image and a two-line label:

* line 1: the sweep's varied keys (their last dotted part, ``beta = 0.1, volume_fraction = 0.3``; the seed too
  when the sweep has several), or the state's name; and the number of fibers;
* line 2: from the run's ``report.json`` (next to the state): the status and the achieved volume fraction
  against the requested one.

A sweep folder (``fiberstudio sweep -o OUT``) is read through ``OUT/results.csv``: its rows are the
realizations in sweep order, its columns between ``seed`` and ``status`` the varied keys
(`fiberstudio.jobs.sweep.ResultsTable`). A realization without a state (failed, pending) keeps its place in the
gallery as a grey tile with its status.

:func:`render_batch` renders every state with **the same camera**: fitted to the largest window among the
states (by volume), so that sizes compare across tiles; a chain leaving its window (``--mode unwrapped``) can
be cut at the picture's edge, ``--mode wrapped`` keeps everything in. It writes one image per state into a
folder and/or assembles the labelled grid (:func:`assemble`). Many or large states are rendered on a Dask
LocalCluster, each worker rendering its own states off-screen (:func:`render_tile`); few or small ones
serially in this process, where starting the workers (about 10 s with VTK imported in each) would cost more
than it saves (:func:`pays_to_parallelize`).
"""

from __future__ import annotations

import csv
import glob
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from engine.errors import ConfigError, StateError
from fiberstudio.movie import RenderOptions
from fiberstudio.outputs import check_target
from fiberstudio.progress import ProgressBar

__all__ = ["Batch", "Item", "assemble", "collect", "common_bounds", "draw_label", "label_lines",
           "pays_to_parallelize", "render_batch", "render_tile"]

TILE = (400, 400)
SEPARATOR = 160  # grey level of the lines between tiles
PLACEHOLDER = 225  # grey level of a tile without a state
#: render on Dask workers from this many states, this many balls in all and this many cores (see
#: `pays_to_parallelize`). Measured on 2 shared cores: 30 states of 20,000 balls at 800 x 600 took 14.5 s serially
#: and 23.4 s on 2 workers (6 states: 4.4 against 13.0 s): starting the cluster and importing VTK in every worker
#: costs about 10 s, and two workers on two busy cores render no faster than one process.
PARALLEL_MIN_STATES = 4
PARALLEL_MIN_BALLS = 500_000
PARALLEL_MIN_CORES = 4
#: columns of a sweep's gallery: its innermost factors (seeds x values of the last key) if at most this many
MAX_NATURAL_COLUMNS = 8


@dataclass
class Item:
    """One state to render (``state`` None: a sweep realization without a state, drawn as a grey tile)."""

    state: Path | None
    name: str
    title: str = ""
    report: dict | None = None
    values: dict[str, str] = field(default_factory=dict)
    status: str | None = None
    seed: str | None = None


@dataclass
class Batch:
    """What :func:`collect` found: the items in order, the varied keys of the sweep (if any)."""

    items: list[Item]
    keys: list[str] = field(default_factory=list)
    seeds: int = 1  # distinct seeds of the sweep
    sweep: Path | None = None


# ------------------------------------------------------------------------------------------------- inputs
def _read_json(path: Path) -> dict | None:
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def _state_item(path: Path) -> Item:
    if path.is_dir():
        raise StateError(str(path), "is a directory, not a state file")
    if not path.exists():
        raise StateError(str(path), "file not found")
    stem = path.stem
    name = path.parent.name if stem in ("state", "checkpoint") and path.parent.name else stem
    return Item(path, name, title=name, report=_read_json(path.parent / "report.json"))


def _sweep_items(folder: Path) -> tuple[list[Item], list[str], int]:
    table = folder / "results.csv"
    try:
        with open(table, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            rows = [dict(zip(header, row)) for row in reader]
    except (OSError, StopIteration, csv.Error, UnicodeDecodeError) as e:
        raise ConfigError(str(table), None, f"cannot read the sweep's results: {e}") from None
    if "status" not in header or "seed" not in header or "run_dir" not in header:
        raise ConfigError(str(table), None, "is not a sweep's results.csv (no seed, status or run_dir column)")
    keys = header[header.index("seed") + 1:header.index("status")]
    items = []
    for row in rows:
        rd = folder / row["run_dir"]
        state = rd / "state.npz"
        rep = _read_json(rd / "report.json")
        status = (rep or {}).get("status") or row.get("status") or "pending"
        items.append(Item(state if state.is_file() else None, rd.name, report=rep,
                          values={k: row.get(k, "") for k in keys}, status=status, seed=row.get("seed")))
    return items, keys, len({it.seed for it in items})


def collect(inputs: Sequence[str | os.PathLike[str]]) -> Batch:
    """The states named by ``inputs``: state files, glob patterns, pack folders (``state.npz`` inside) and
    sweep folders (``results.csv`` inside), in the order given (a glob's matches sorted, a sweep's in sweep
    order).

    Raises
    ------
    ConfigError, StateError
        A pattern that matches nothing, a folder that is neither, a missing file, no input at all.
    """
    items: list[Item] = []
    keys: list[str] = []
    seeds = 1
    sweep = None
    for raw in inputs:
        text = str(raw)
        p = Path(text)
        if not p.exists() and glob.has_magic(text):
            matches = sorted(glob.glob(text))
            if not matches:
                raise ConfigError("state", text, "the pattern matches no file")
            for m in matches:
                mp = Path(m)
                if mp.is_dir():
                    items.extend(collect([mp]).items)
                else:
                    items.append(_state_item(mp))
        elif p.is_dir():
            if (p / "results.csv").is_file():
                found, k, s = _sweep_items(p)
                items.extend(found)
                keys += [x for x in k if x not in keys]
                seeds = max(seeds, s)
                sweep = p
            elif (p / "state.npz").is_file():
                items.append(_state_item(p / "state.npz"))
            else:
                raise ConfigError("state", text, "is a folder without state.npz (a pack folder) or results.csv "
                                  "(a sweep folder)")
        else:
            items.append(_state_item(p))
    if not items:
        raise ConfigError("state", None, "no state to render")
    _unique_names(items)
    for it in items:
        it.title = _title(it, keys, seeds)
    return Batch(items, keys, seeds, sweep)


def _unique_names(items: list[Item]) -> None:
    seen: dict[str, int] = {}
    for it in items:
        n = seen.get(it.name, 0) + 1
        seen[it.name] = n
        if n > 1:
            it.name = f"{it.name}-{n}"


def short_keys(keys: Sequence[str]) -> dict[str, str]:
    """Each dotted key by its last part, unless two keys share it (then the whole key)."""
    last = [k.rsplit(".", 1)[-1] for k in keys]
    return {k: (s if last.count(s) == 1 else k) for k, s in zip(keys, last)}


def _value(text: str) -> str:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return str(text)
    return f"{v:g}"


def _title(it: Item, keys: Sequence[str], seeds: int) -> str:
    if not it.values:
        return it.name
    short = short_keys(keys)
    parts = [f"{short[k]} = {_value(it.values[k])}" for k in keys if k in it.values]
    if seeds > 1 and it.seed is not None:
        parts.append(f"seed {it.seed}")
    return ", ".join(parts) or "(base)"


def label_lines(it: Item) -> list[str]:
    """The two lines of an item's label (see the module's docstring)."""
    rep = it.report or {}
    first = it.title
    if rep.get("n_fibers") is not None:
        first += f", {rep['n_fibers']} fibers"
    status = rep.get("status") or it.status
    final = (rep.get("final") or {}).get("volume_fraction")
    target = (rep.get("requested") or {}).get("volume_fraction")
    bits = [str(status)] if status else []
    if isinstance(final, (int, float)) and math.isfinite(final):
        vf = f"vf {100 * final:.1f} %"
        if isinstance(target, (int, float)) and math.isfinite(target):
            vf += f" (target {100 * target:.3g} %)"
        bits.append(vf)
    return [first, ", ".join(bits) if bits else "no report.json"]


# ------------------------------------------------------------------------------------------------- camera
def _box(path: Path) -> np.ndarray:
    try:
        with np.load(path, allow_pickle=False) as z:
            box = np.asarray(z["box"], dtype=np.float64).reshape(3)
    except Exception as e:  # not an npz, no box: load_state gives the precise reason
        from engine.state import load_state

        load_state(path)
        raise StateError(str(path), f"cannot read the window: {e}") from None
    return box


def common_bounds(items: Sequence[Item]) -> tuple[float, ...]:
    """The camera's bounds for all items: the largest window (by volume) among their states, ``[0, box]``."""
    boxes = [_box(it.state) for it in items if it.state is not None]
    if not boxes:
        return (0.0, 1.0, 0.0, 1.0, 0.0, 1.0)
    big = max(boxes, key=lambda b: float(np.prod(b)))
    return (0.0, float(big[0]), 0.0, float(big[1]), 0.0, float(big[2]))


# ---------------------------------------------------------------------------------------------- rendering
def render_tile(state: str, options: dict, bounds: Sequence[float], out: str | None = None,
                thumb: tuple[int, int] | None = None) -> np.ndarray:
    """Render one state off-screen with the given camera bounds (what a Dask worker runs).

    Parameters
    ----------
    state : str
        The state file.
    options : dict
        `RenderOptions` fields.
    bounds : 6 floats
        What the camera is fitted to (the same for every state of a batch).
    out : str, optional
        Also write the picture there (PNG or JPEG, atomically).
    thumb : (int, int), optional
        Return the picture shrunk to fit this size (else at full size).

    Returns
    -------
    ndarray (h, w, 3) uint8
    """
    from engine.state import load_state
    from fiberstudio.jobs.render import tube_sides, write_image
    from fiberstudio.movie import FrameRenderer
    from fiberstudio.scene import state_values

    system, _meta, arrays = load_state(state)
    vals = state_values(system, arrays)
    # the detail and anti-aliasing of `fiberstudio render` (`tube_sides`; pyvista's default samples)
    rend = FrameRenderer(system, RenderOptions(**options), bounds=bounds, n_sides=tube_sides(system.n_balls),
                         multi_samples=None, overlap=vals.get("overlap"), force=vals.get("force"))
    try:
        img = rend.frame()
    finally:
        rend.close()
    if out is not None:
        write_image(img, out)
    return fit_tile(img, thumb) if thumb is not None else img


def fit_tile(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``img`` shrunk (Lanczos) to fit ``size`` = (w, h), keeping its aspect, on a white tile of that size."""
    from PIL import Image

    w, h = size
    if img.shape[:2] == (h, w):
        return img
    im = Image.fromarray(img)
    s = min(w / img.shape[1], h / img.shape[0])
    nw, nh = max(1, round(img.shape[1] * s)), max(1, round(img.shape[0] * s))
    im = im.resize((nw, nh), Image.Resampling.LANCZOS)
    out = np.full((h, w, 3), 255, dtype=np.uint8)
    y0, x0 = (h - nh) // 2, (w - nw) // 2
    out[y0:y0 + nh, x0:x0 + nw] = np.asarray(im, dtype=np.uint8)[..., :3]
    return out


def pays_to_parallelize(items: Sequence[Item], workers: int | None) -> bool:
    """Whether Dask workers are worth starting: asked for (``workers`` > 1), or not said (None) and at least
    `PARALLEL_MIN_STATES` states with `PARALLEL_MIN_BALLS` balls in all on `PARALLEL_MIN_CORES` cores or more."""
    from fiberstudio.jobs.sweep import cpu_count

    if workers is not None:
        if workers > 1 and len(items) > 1:
            try:
                import dask.distributed  # noqa: F401
            except ImportError:
                raise ConfigError("workers", workers, "rendering on Dask workers needs dask[distributed] "
                                  "(pip install 'fiberstudio[sweep]')") from None
            return True
        return False
    states = [it.state for it in items if it.state is not None]
    if len(states) < PARALLEL_MIN_STATES or cpu_count() < PARALLEL_MIN_CORES:
        return False
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        return False
    balls = 0
    for s in states:
        try:
            with np.load(s, allow_pickle=False) as z:
                balls += int(z["r"].shape[0])
        except Exception:
            continue
    return balls >= PARALLEL_MIN_BALLS


def render_batch(batch: Batch, options: RenderOptions, *, out_dir: str | os.PathLike[str] | None = None,
                 gallery: str | os.PathLike[str] | None = None, tile: tuple[int, int] = TILE,
                 columns: int | None = None, workers: int | None = None, quiet: bool = True,
                 echo: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Render every state of ``batch`` with one camera: an image each into ``out_dir``, and/or the grid.

    Returns
    -------
    dict
        ``images`` (the paths written into ``out_dir``), ``gallery`` (its path or None), ``parallel``
        (whether Dask workers rendered), ``bounds`` (the camera's).
    """
    from fiberstudio.jobs.render import check_image_path, write_image

    options = options.checked()
    say = echo or ((lambda s: None) if quiet else (lambda s: print(s, file=sys.stderr, flush=True)))
    if out_dir is None and gallery is None:
        raise ConfigError("output", None, "give an output folder (-o) or a gallery (--gallery)")
    if gallery is not None:
        check_image_path(gallery)
        check_target(Path(gallery))
    outp = None
    if out_dir is not None:
        outp = Path(out_dir)
        try:
            outp.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(str(outp), None, f"cannot create the output folder: {e.strerror or e}") from None
    if columns is not None and (isinstance(columns, bool) or int(columns) < 1):
        raise ConfigError("columns", columns, "must be an integer >= 1")
    items = batch.items
    bounds = common_bounds(items)
    say(f"render: {sum(it.state is not None for it in items)} states, camera fitted to the largest window "
        f"{bounds[1]:g} x {bounds[3]:g} x {bounds[5]:g}")
    thumb = tile if gallery is not None else None
    opts = {k: getattr(options, k) for k in RenderOptions.__dataclass_fields__}
    jobs = [(i, it) for i, it in enumerate(items) if it.state is not None]
    targets = {i: (str(outp / f"{it.name}.png") if outp is not None else None) for i, it in jobs}
    tiles: dict[int, np.ndarray] = {}
    parallel = pays_to_parallelize(items, workers)
    if parallel:
        tiles = _render_dask(jobs, opts, bounds, targets, thumb, workers, quiet, say)
    else:
        bar = ProgressBar(len(jobs), quiet=quiet or len(jobs) < 2, unit="state")
        for i, it in jobs:
            tiles[i] = render_tile(str(it.state), opts, bounds, targets[i], thumb)
            bar.done()
        bar.close()
    out: dict[str, Any] = {"images": [Path(t) for t in targets.values() if t], "gallery": None,
                           "parallel": parallel, "bounds": bounds}
    if gallery is not None:
        sheet = assemble([tiles.get(i) for i in range(len(items))], [label_lines(it) for it in items], tile,
                         columns or default_columns(batch))
        out["gallery"] = write_image(sheet, gallery)
    return out


def _render_dask(jobs: list[tuple[int, Item]], opts: dict, bounds: Sequence[float], targets: dict,
                 thumb: tuple[int, int] | None, workers: int | None, quiet: bool,
                 say: Callable[[str], None]) -> dict[int, np.ndarray]:
    from dask.distributed import as_completed

    from fiberstudio.jobs.sweep import cpu_count, dask_client

    n = min(workers or cpu_count(), len(jobs))
    tiles: dict[int, np.ndarray] = {}
    with dask_client(workers=n, threads=1, dashboard=":0", echo=say) as client:
        futs = {client.submit(render_tile, str(it.state), opts, tuple(bounds), targets[i], thumb, pure=False): i
                for i, it in jobs}
        bar = ProgressBar(len(jobs), quiet=quiet or len(jobs) < 2, unit="state")
        try:
            for f in as_completed(futs):
                tiles[futs[f]] = f.result()
                f.release()
                bar.done()
        finally:
            bar.close()
    return tiles


# ------------------------------------------------------------------------------------------------- sheet
def default_columns(batch: Batch) -> int:
    """A sweep's innermost factors (seeds x the values of its last key) if at most `MAX_NATURAL_COLUMNS`, so
    that a 2-key grid reads as a table; else (and for plain states) the nearest to a square."""
    n = len(batch.items)
    if batch.keys:
        last = batch.keys[-1]
        distinct = len({it.values.get(last) for it in batch.items})
        natural = distinct * max(1, batch.seeds)
        if natural <= MAX_NATURAL_COLUMNS and natural <= n:
            return natural
    return max(1, math.ceil(math.sqrt(n)))


def draw_label(img: np.ndarray, lines: Sequence[str], font_size: int = 15) -> np.ndarray:
    """``img`` with ``lines`` of text in a white band at its upper left (as `screenshots/fig5-gallery.png`)."""
    from PIL import Image, ImageDraw, ImageFont

    im = Image.fromarray(np.ascontiguousarray(img))
    draw = ImageDraw.Draw(im)
    font = ImageFont.load_default(size=font_size)
    room = img.shape[1] - 14
    shown = [_fit_text(draw, t, font, room) for t in lines]
    width = max(draw.textlength(t, font=font) for t in shown) if shown else 0
    step = font_size + 4
    draw.rectangle((0, 0, int(width) + 14, step * len(shown) + 8), fill=(255, 255, 255))
    y = 5
    for text in shown:
        draw.text((7, y), text, fill=(20, 20, 20), font=font)
        y += step
    return np.asarray(im, dtype=np.uint8)


def _fit_text(draw: Any, text: str, font: Any, room: float) -> str:
    if draw.textlength(text, font=font) <= room:
        return text
    while text and draw.textlength(text + "…", font=font) > room:
        text = text[:-1]
    return text + "…"


def assemble(tiles: Sequence[np.ndarray | None], labels: Sequence[Sequence[str]], tile: tuple[int, int],
             columns: int) -> np.ndarray:
    """The grid: tile k at row ``k // columns``, column ``k % columns``, labelled; a missing tile (None) is
    grey; thin grey lines between the tiles. Returns the (h, w, 3) uint8 sheet."""
    w, h = tile
    n = len(tiles)
    cols = max(1, min(int(columns), n))
    rows = max(1, math.ceil(n / cols))
    sheet = np.full((rows * h, cols * w, 3), 255, dtype=np.uint8)
    font = max(10, min(15, round(w / 27)))
    for k, (img, lab) in enumerate(zip(tiles, labels)):
        t = np.full((h, w, 3), PLACEHOLDER, dtype=np.uint8) if img is None else fit_tile(img, (w, h))
        t = draw_label(t, lab, font)
        i, j = divmod(k, cols)
        sheet[i * h:(i + 1) * h, j * w:(j + 1) * w] = t
    sheet[:, ::w][:, 1:] = SEPARATOR
    sheet[::h][1:] = SEPARATOR
    return sheet
