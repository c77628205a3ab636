"""The Python API of Fiber Studio: ``import fiberstudio as fs`` (docs/api.md).

Every name here is part of the public API (stable, typed, documented); ``fiberstudio/__init__.py`` loads this
module on first use of one of them, so ``import fiberstudio`` stays as light as the CLI needs. Everything runs
through the same jobs as the command line: a packing is the engine's `engine.runner.Runner` driven by
`fiberstudio.jobs.pack` (the ``pack`` command's job), a sweep is `fiberstudio.jobs.sweep`, a fit is
`fiberstudio.jobs.fit`, and :meth:`Result.save` writes exactly the files of ``fiberstudio pack -o OUT``.

Bad input raises `engine.errors.ConfigError` (``.key``, ``.value``, ``.reason``: the CLI's one-line error).
Nothing here imports Qt.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from engine.config import Config
from engine.errors import ConfigError

if TYPE_CHECKING:
    import pyvista

    from engine.contacts import Contact
    from engine.runner import Runner
    from fiberstudio.jobs.fit import FitResult
    from fiberstudio.jobs.sweep import SweepResult

__all__ = ["Config", "ConfigError", "Result", "System", "fit", "load", "load_config", "pack", "preset", "presets",
           "sweep"]

#: the plot backends of :meth:`Result.plot`
PLOT_BACKENDS = ("image", "trame", "static")


# ------------------------------------------------------------------------------------------------- configs
def preset(name: str) -> Config:
    """The named preset as a `Config` (``fiberstudio presets`` lists them; see :func:`presets`).

    Raises
    ------
    ConfigError
        Key ``preset``: an unknown name (the message lists the known ones).
    """
    from engine.presets import preset as _preset

    return _preset(name)


def presets() -> dict[str, str]:
    """The presets' names and one-line descriptions."""
    from engine.presets import PRESETS

    return {name: desc for name, (desc, _) in PRESETS.items()}


def load_config(path: str | os.PathLike[str]) -> Config:
    """A configuration from a TOML file (the ``fiberstudio pack CONFIG.toml`` format)."""
    from engine.config import load_toml

    return load_toml(path)


def _config(cfg: Config | Mapping[str, Any] | str | os.PathLike[str]) -> Config:
    if isinstance(cfg, Config):
        return cfg
    if isinstance(cfg, Mapping):
        return Config(dict(cfg))
    if isinstance(cfg, (str, os.PathLike)):
        p = Path(cfg)
        if p.suffix.lower() == ".toml" or p.exists():
            return load_config(p)
        return preset(str(cfg))
    raise ConfigError("config", cfg, "must be a Config, a nested dict, a TOML file or a preset name")


# ------------------------------------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class System:
    """The packed fibers as read-only arrays (``N`` balls in ``F`` fibers).

    Attributes
    ----------
    centres : ndarray (N, 3) float64
        Ball centres, unwrapped: each chain is continuous in space (``wrapped_centres()`` puts them in the box).
    radii : ndarray (N,) float64
    offsets : ndarray (F + 1,) int64
        Fiber ``f`` owns balls ``offsets[f]:offsets[f + 1]``.
    fiber_id : ndarray (N,) int64
        The fiber of each ball.
    orientations : ndarray (F, 3) float64
        The main orientation drawn for each fiber (a unit vector).
    box : ndarray (3,) float64
        The window's sides; the window ``[0, box)`` is periodic.
    """

    centres: np.ndarray
    radii: np.ndarray
    offsets: np.ndarray
    fiber_id: np.ndarray
    orientations: np.ndarray
    box: np.ndarray

    @classmethod
    def of(cls, fibers: Any) -> System:
        """Read-only copies of an `engine.system.FiberSystem`'s arrays."""
        arrays = []
        for a in (fibers.x, fibers.r, fibers.offsets, fibers.fiber_id, fibers.mu0, fibers.box):
            c = np.array(a, copy=True)
            c.setflags(write=False)
            arrays.append(c)
        return cls(*arrays)

    @property
    def n_fibers(self) -> int:
        return int(self.offsets.size - 1)

    @property
    def n_balls(self) -> int:
        return int(self.radii.size)

    def fiber(self, f: int) -> tuple[np.ndarray, np.ndarray]:
        """The centres ``(n, 3)`` and radii ``(n,)`` of fiber ``f``'s balls, in chain order."""
        if not -self.n_fibers <= int(f) < self.n_fibers:
            raise IndexError(f"fiber {f} of {self.n_fibers}")
        f = int(f) % self.n_fibers
        s = slice(int(self.offsets[f]), int(self.offsets[f + 1]))
        return self.centres[s], self.radii[s]

    def wrapped_centres(self) -> np.ndarray:
        """The centres wrapped into the window ``[0, box)``."""
        return np.mod(self.centres, self.box)


class Result:
    """One packing: its report, its fibers, and what can be made of them (voxels, meshes, pictures, files).

    Made by :func:`pack` and :func:`load`. ``report`` is the content of ``report.json``; the packing itself
    stays available to the exports (``voxels``, ``mesh``, ``abaqus``, ``save``).
    """

    def __init__(self, runner: Runner, report: dict, error: Exception | None = None) -> None:
        self._runner = runner
        self._report = report
        self._error = error
        self._system: System | None = None
        self._contacts: dict[float, list[Contact]] = {}

    def __repr__(self) -> str:
        r = self._report
        vf = (r.get("final") or {}).get("volume_fraction")
        vf_text = "" if vf is None else f", volume fraction {vf:.4f}"
        return (f"<fiberstudio.Result {r.get('status')}: {r.get('n_fibers')} fibers, {r.get('n_balls')} balls, "
                f"{r.get('steps')} steps{vf_text}>")

    # -------------------------------------------------------------------------------------- what it is
    @property
    def report(self) -> dict:
        """The ``report.json`` content (a dict of plain values; see the README for its keys)."""
        return self._report

    @property
    def status(self) -> str:
        """``converged``, ``random_walk`` (no packing asked), ``not_converged``, ``overlap_too_large`` or
        ``numerical_error``; :attr:`ok` says whether it is a success."""
        return str(self._report["status"])

    @property
    def ok(self) -> bool:
        """A converged hardcore packing (or a plain random walk): ``fiberstudio pack``'s exit code 0."""
        from engine.status import Status

        return Status(self.status).ok

    @property
    def config(self) -> Config:
        """The fully resolved configuration (with its seed and schedule)."""
        return self._runner.packer.config.copy()

    @property
    def system(self) -> System:
        """The fibers as arrays (:class:`System`)."""
        if self._system is None:
            self._system = System.of(self._runner.packer.system)
        return self._system

    # ---------------------------------------------------------------------------------------- analyses
    def contacts(self, distance: float | None = None) -> list[Contact]:
        """The fiber-fiber contacts (`engine.contacts.Contact`: fibers, closest balls, point, gap), surfaces at
        most ``distance`` apart (default ``analysis.contact_distance``, as in the report)."""
        from engine.contacts import find_contacts
        from fiberstudio.labels import check_length, default_contact_distance

        sysm = self._runner.packer.system
        d = check_length("contact_distance", distance)
        d = default_contact_distance(sysm, self._runner.packer.config) if d is None else d
        if d not in self._contacts:
            self._contacts[d] = find_contacts(sysm, d)
        return self._contacts[d]

    def voxels(self, voxel_size: float | None = None, *, shape: Sequence[int] | None = None, labels: bool = True,
               contacts: bool = False, contact_distance: float | None = None,
               contact_radius: float | None = None) -> np.ndarray:
        """The periodic voxel image (a numpy array indexed ``[z, y, x]``).

        Parameters
        ----------
        voxel_size : float, optional
            The voxel edge (the count per axis is ``round(box / voxel_size)``); or ``shape = (nx, ny, nz)``.
            Default: the estimator's grid (the smallest radius / 5, at most 256^3 voxels).
        labels : bool, default True
            Fiber id + 1 in each voxel (0 the matrix), else 1 fiber / 0 matrix (uint8).
        contacts : bool, default False
            Mark the contact zones as their own phase: ``n_fibers + 1`` (2 in a binary image); see
            `fiberstudio.labels` for ``contact_distance`` and ``contact_radius``.
        """
        from fiberstudio.labels import label_image

        pk = self._runner.packer
        return label_image(pk.system, voxel_size=voxel_size, shape=shape, labels=labels, contacts=contacts,
                           contact_distance=contact_distance, contact_radius=contact_radius,
                           config=pk.config).image

    # ------------------------------------------------------------------------------------ geometry, views
    def mesh(self, *, wrapped: bool = False, n_sides: int = 12) -> pyvista.PolyData:
        """The fibers as closed tube surfaces (a `pyvista.PolyData` of triangles, the STL export's mesh).

        ``wrapped`` cuts the chains at the window's faces and shifts the pieces inside (the mesh tiles
        periodically); ``n_sides`` is the tubes' sides (3-256).
        """
        import pyvista as pv

        from fiberstudio.jobs.export import MAX_SIDES, MIN_SIDES, tube_mesh

        if isinstance(n_sides, bool) or not isinstance(n_sides, int) or not MIN_SIDES <= n_sides <= MAX_SIDES:
            raise ConfigError("n_sides", n_sides, f"must be an integer in [{MIN_SIDES}, {MAX_SIDES}]")
        return pv.wrap(tube_mesh(self._runner.packer.system, wrapped=bool(wrapped), n_sides=n_sides))

    def plot(self, *, color_by: str = "fiber", mode: str = "unwrapped", size: tuple[int, int] = (800, 600),
             view: str = "iso", backend: str | None = None) -> Any:
        """Show the fibers.

        Parameters
        ----------
        color_by : str
            ``fiber``, ``orientation``, ``radius``, ``overlap``, ... (`fiberstudio.scene.COLOR_MODES`).
        mode : {"unwrapped", "wrapped"}
        size : (width, height)
        view : {"iso", "x", "y", "z"}
        backend : {None, "image", "trame", "static"}
            ``image``: render off-screen and return the picture as an ``(height, width, 3)`` uint8 array.
            ``trame``: an interactive view in Jupyter (pyvista's trame backend; needs ``pip install
            "pyvista[jupyter]"``). ``static``: a picture shown in the notebook. None picks ``trame`` in a
            Jupyter kernel when trame is installed, ``static`` in a kernel without it, else ``image``.

        Returns
        -------
        ndarray or the notebook's widget
        """
        which = plot_backend(backend)
        if which == "image":
            from fiberstudio.jobs.render import render_image

            return render_image(self._runner.packer.system, color_by=color_by, mode=mode, size=size, view=view)
        import pyvista as pv

        from fiberstudio.jobs.render import check_size, check_view, setup_camera
        from fiberstudio.scene import Scene

        check_view(view)
        w, h = check_size(size)
        scene = Scene(self._runner.packer.system, color_by=color_by, mode=mode)
        plotter = pv.Plotter(notebook=True, window_size=(w, h))
        plotter.set_background("white")
        scene.add_to(plotter)
        setup_camera(plotter, scene, view)
        return plotter.show(jupyter_backend=which, return_viewer=which == "trame")

    # -------------------------------------------------------------------------------------------- files
    def save(self, out: str | os.PathLike[str], *, snapshot: bool = True, exports: Sequence[str] = (),
             contacts: str | os.PathLike[str] | None = None, overwrite: bool = False) -> Path:
        """Write the files of ``fiberstudio pack -o OUT`` into the folder ``out``: ``config.toml``,
        ``state.npz`` (``fiberstudio pack --resume`` and ``fs.load`` read it), ``report.json``,
        ``history.csv``, ``snapshot.png`` (unless ``snapshot=False``), the ``exports`` (any of ``vtp``,
        ``stl``, ``ply``, ``tiff``, ``vti``, ``raw``, as ``--export``) and, with ``contacts``, the contacts CSV
        (``--contacts``: a path, relative to the current folder). The folder is a new or empty one, or a
        finished run's (replaced); one holding a run ``pack --resume`` could continue, or files of no Fiber
        Studio run, only with ``overwrite=True`` (as ``pack --overwrite``): otherwise a ``ConfigError``.
        Returns the folder."""
        from fiberstudio.jobs.pack import parse_exports, save_run

        ex = parse_exports(",".join(exports)) if not isinstance(exports, str) else parse_exports(exports)
        return save_run(self._runner, self._report, out, snapshot=snapshot, exports=ex, contacts=contacts,
                        overwrite=bool(overwrite))

    def abaqus(self, path: str | os.PathLike[str], voxel_size: float | None = None, *,
               shape: Sequence[int] | None = None, fiber_sets: bool = False, contacts: bool = False) -> Path:
        """Write the voxel mesh as an Abaqus input file (C3D8 bricks, element sets ``MATRIX``, ``FIBERS``,
        ``FIBER_<id>`` with ``fiber_sets``, ``CONTACT`` with ``contacts``; the six faces' node sets and the
        periodic node pairs), as ``fiberstudio export --abaqus``. Returns the path."""
        from fiberstudio.fe import export_abaqus

        pk = self._runner.packer
        return export_abaqus(pk.system, path, voxel_size=voxel_size, shape=shape, fiber_sets=fiber_sets,
                             contacts=contacts, config=pk.config)["path"]


# ---------------------------------------------------------------------------------------------- actions
def pack(cfg: Config | Mapping[str, Any] | str | os.PathLike[str], schedule: str | Mapping[str, Any] | None = None,
         progress: bool = True, seed: int | None = None, threads: int | None = None) -> Result:
    """Random walk, packing and end step of a configuration, in memory (nothing is written; see
    :meth:`Result.save`).

    Parameters
    ----------
    cfg : Config, dict, TOML path or preset name
    schedule : str or dict, optional
        ``packing.schedule``: ``auto``, ``paper``, ``dense``, ... or a table of rounds (docs/schedules.md),
        instead of the configuration's own (which is ``auto`` unless set: ``fig7-max`` names ``dense``).
    progress : bool, default True
        A progress bar on stderr (tqdm).
    seed : int, optional
        Replaces the configuration's seed. Same seed, same result, whatever the thread count.
    threads : int, optional
        numba threads for this packing (default: as set).

    Returns
    -------
    Result
        Whatever the status; a failed end step is in ``report["error"]``. A request no hardcore packing holds
        or a ``packing.related_path`` that only stretched fibers can be accepted with is warned of (``UserWarning``,
        `engine.report.packing_warning`) before it is packed.
    """
    from engine import tuning
    from fiberstudio.jobs.pack import pack_config

    c = _config(cfg)
    values: dict[str, Any] = {}
    if schedule is not None:
        values["packing.schedule"] = dict(schedule) if isinstance(schedule, Mapping) else schedule
    if seed is not None:
        values["seed"] = seed
    c = c.with_values(values)
    from engine.report import packing_warning

    if text := packing_warning(c):  # what `fiberstudio pack` warns of
        warnings.warn(text, UserWarning, stacklevel=2)
    with tuning.threads(threads):
        packed = pack_config(c, quiet=not progress)
    return Result(packed.runner, packed.report, packed.error)


def load(path: str | os.PathLike[str]) -> Result:
    """A packing written before: an output folder of ``fiberstudio pack`` (or of :meth:`Result.save`), or a
    ``state.npz``. The report is the folder's ``report.json`` (next to the state), else made anew."""
    from engine.report import build_report
    from engine.runner import Runner

    p = Path(path)
    state = p / "state.npz" if p.is_dir() else p
    if not state.is_file():
        raise ConfigError(str(p), None, "no state.npz here: give a pack output folder or a state file")
    runner = Runner.load(str(state))
    report = None
    rp = state.with_name("report.json")
    if rp.is_file():
        import json

        with contextlib.suppress(OSError, ValueError):
            report = json.loads(rp.read_text(encoding="utf-8"))
    if not isinstance(report, dict) or report.get("steps") != runner.packer.step_count:
        report = build_report(runner)
    return Result(runner, report)


def fit(source: str | os.PathLike[str] | Any, window: Sequence[float] | None = None, *, pack: bool = True,
        seed: int = 0, progress: bool = True) -> FitResult:
    """Fit the model to measured fiber centre lines (``fiberstudio fit``): a VTP of polylines (optional point
    array ``radius``) or a CSV ``fiber_id, x, y, z[, radius]`` (or `engine.fitting.Centrelines`).

    Parameters
    ----------
    source : path or Centrelines
    window : (3,) floats, optional
        The sample's window (default: the centre lines' bounding box).
    pack : bool, default True
        Also pack a realization of the fitted configuration (the table's last column).
    seed : int
        Seed of the fitted configuration.
    progress : bool
        A progress bar on stderr.

    Returns
    -------
    fiberstudio.jobs.fit.FitResult
        ``.config`` (the fitted `Config`), ``.measured``, ``.fitted``, ``.packed`` and ``.table()``.
    """
    from fiberstudio.jobs.fit import fit_centrelines

    return fit_centrelines(source, window, pack=pack, seed=seed, progress=bool(progress))


def sweep(spec: str | os.PathLike[str] | Mapping[str, Any], out: str | os.PathLike[str], *, workers: int | None = 0,
          threads: int | None = None, progress: bool = True, overwrite: bool = False) -> SweepResult:
    """Run a parameter sweep (``fiberstudio sweep``; the file's format is docs/sweeps.md).

    Parameters
    ----------
    spec : path or dict
        A sweep TOML file, or the same as a dict (``{"preset": ..., "grid": {...}, "seeds": ..., "pack": {...}}``).
    out : path
        Output folder: ``OUT/results.csv`` and one ``pack`` folder per realization under ``OUT/runs/``. A rerun
        skips the finished realizations.
    workers : int or None, default 0
        0: run the realizations one after the other in this process (no Dask needed). ``n >= 1``: a Dask
        LocalCluster of ``n`` process workers; None: one per core (needs the ``sweep`` extra).
    threads : int, optional
        numba threads per realization.
    progress : bool
        Progress bar and messages.
    overwrite : bool, default False
        ``sweep --overwrite``: into a folder holding another sweep's results (runs it does not have, or finished
        runs whose config differs), replace ``results.csv`` and ``sweep.toml`` and pack the changed runs again;
        without it that folder is refused (a ``ConfigError``). Old run folders are never deleted.

    Returns
    -------
    fiberstudio.jobs.sweep.SweepResult
        ``.rows`` (the ``results.csv`` rows as dicts), ``.counts`` (realizations per status), ``.out``.
    """
    from fiberstudio.jobs.sweep import load_sweep, parse_sweep, run_sweep

    if isinstance(spec, Mapping):
        sw = parse_sweep(dict(spec))
    else:
        sw = load_sweep(spec)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise ConfigError("workers", workers, "must be an integer >= 0 (0: in this process) or None")
    return run_sweep(sw, out, workers=workers, threads=threads, quiet=not progress, dashboard=None,
                     overwrite=bool(overwrite))


def plot_backend(backend: str | None, *, in_notebook: bool | None = None, have_trame: bool | None = None) -> str:
    """The backend :meth:`Result.plot` uses for ``backend`` (None: decided from where it runs)."""
    if backend is not None:
        if backend not in PLOT_BACKENDS:
            raise ConfigError("backend", backend, "must be one of " + ", ".join(PLOT_BACKENDS) + " (or None)")
        return backend
    nb = _in_notebook() if in_notebook is None else in_notebook
    if not nb:
        return "image"
    if have_trame is None:
        import importlib.util

        have_trame = importlib.util.find_spec("trame") is not None
    return "trame" if have_trame else "static"


def _in_notebook() -> bool:
    """Whether this runs in a Jupyter kernel."""
    import sys

    ip = sys.modules.get("IPython")
    if ip is None:
        return False
    shell = ip.get_ipython() if hasattr(ip, "get_ipython") else None
    return shell is not None and type(shell).__name__ == "ZMQInteractiveShell"
