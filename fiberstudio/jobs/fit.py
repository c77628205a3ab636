"""The ``fit`` job: centre lines in, a config that reproduces them out (issue 21, section 4; docs/fit.md).

`fit_centrelines` reads the centre lines (a ``.csv`` or ``.vtp`` file, or arrays), estimates the model's
parameters with `engine.fitting.fit` (the kappa calibration included), and, unless ``pack=False``, packs the
fitted config with the default schedule in memory (`fiberstudio.jobs.pack.pack_config`) and measures the packed
system with the same estimators. The ``fit`` command, the GUI's "Fit to centre lines…" and the Python API
(``fiberstudio.fit``) all run this function. It never imports Qt.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from engine.config import Config
from engine.errors import ConfigError
from engine.fitting import Centrelines, FitEstimates, fit, measure, system_lines
from engine.tensor import beta_tensor

__all__ = ["FitResult", "StageBar", "fit_centrelines", "load_source"]

Progress = Callable[[str, float], None]


@dataclass
class FitResult:
    """The outcome of :func:`fit_centrelines`.

    Attributes
    ----------
    config : engine.config.Config
        The fitted configuration (``fibers.volume_fraction``, ``length``, ``radius``, ``radius_mode``, the
        orientation as ``beta``/``axis`` or ``tensor``, the calibrated ``kappa1``/``kappa2``, the window, the seed).
    measured : dict
        The estimators of the input centre lines (`engine.fitting.measure`).
    fitted : dict
        The fitted model parameters (`engine.fitting.FitEstimates.fitted`).
    packed : dict or None
        The same estimators on a packed realization of ``config`` (default schedule ``auto``), with its
        ``status`` and ``steps``; None when not packed.
    walk : dict
        The estimators of the kappa calibration's random walk at the fitted parameters.
    source : str
        What was fitted (a path, or ``"arrays"``).
    """

    config: Config
    measured: dict
    fitted: dict
    packed: dict | None
    walk: dict = field(default_factory=dict)
    source: str = "arrays"

    def table(self) -> str:
        """The printed table: measured against fitted against the walk and the packed realization."""
        return format_table(self)


class StageBar:
    """A progress bar on stderr for :func:`fit_centrelines`: one `fiberstudio.progress.ProgressBar` (percent)
    per long stage (the kappa calibration, the packing)."""

    def __init__(self) -> None:
        self.bar: Any = None
        self.stage = ""

    def __call__(self, stage: str, fraction: float) -> None:
        from fiberstudio.progress import ProgressBar

        if stage in ("measuring", "fitted", "done"):  # instant stages: no bar of their own
            self.close()
            return
        if stage != self.stage or self.bar is None:
            self.close()
            self.stage = stage
            self.bar = ProgressBar(100, desc=f"fit: {stage}", unit="%")
        self.bar.set(int(round(100 * min(1.0, max(0.0, fraction)))))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self.stage = ""


def load_source(source: Any) -> Centrelines:
    """Centre lines from a path, a `Centrelines`, a list of ``(n_i, 3)`` arrays, or of ``(points, radii)`` pairs."""
    if isinstance(source, Centrelines):
        return source
    if isinstance(source, (str, os.PathLike)):
        from fiberstudio.centrelines import read_centrelines

        try:
            return read_centrelines(source)
        except ConfigError as e:
            if not e.reason.startswith("cannot read the points:"):
                raise
            # numpy's parser: a row counted without the header and blank lines, and numpy's own advice
            problem = _csv_problem(source)
            reason = f"cannot read the points: {problem}" if problem else e.reason.split("; use `usecols`")[0]
            raise ConfigError(e.key, e.value, reason) from None
    items = list(source)
    pairs = [isinstance(it, tuple) and len(it) == 2 for it in items]
    if items and all(pairs):
        return Centrelines.from_arrays([it[0] for it in items], [it[1] for it in items], name="centrelines")
    return Centrelines.from_arrays(items, name="centrelines")


def _csv_problem(path: str | os.PathLike[str]) -> str | None:
    """The first row of a centre-line CSV that numpy cannot parse, as ``line N: ...`` (lines counted in the file,
    blank and ``#`` lines included, as `fiberstudio.centrelines.read_csv` counts them); None if none is found."""
    try:
        with open(path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except (OSError, UnicodeDecodeError):
        return None
    rows = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if len(rows) < 2:
        return None
    n_cols = len(rows[0][1].split(","))
    for no, ln in rows[1:]:
        cells = ln.split(",")
        if len(cells) != n_cols:
            return (f"line {no}: {len(cells)} values where the header names {n_cols} columns (a truncated or "
                    "malformed row)")
        for c in cells:
            try:
                float(c)
            except ValueError:
                return f"line {no}: {c.strip()!r} is not a number"
    return None


def fit_centrelines(source: str | os.PathLike[str] | Sequence | Centrelines, window: Sequence[float] | None = None,
                    *, pack: bool = True, seed: int = 0, progress: Progress | bool | None = None,
                    radius: float | None = None) -> FitResult:
    """Fit the model to measured centre lines.

    Parameters
    ----------
    source : path, Centrelines, or list of arrays
        A ``.csv`` (``fiber_id,x,y,z[,radius]``) or ``.vtp`` (polylines, optional ``radius`` point array) file,
        or a list of ``(n_i, 3)`` point arrays (or of ``(points, radii)`` pairs).
    window : 3 floats, optional
        The sample's window; default the file's (a VTP written by Fiber Studio), else the bounding box.
    pack : bool
        Also pack the fitted config (schedule ``auto``) and measure it (``FitResult.packed``).
    seed : int
        Seed of the calibration walks, of the fitted config and so of the packing.
    progress : callable (stage, fraction), or bool, optional
        Called with the stage (``measuring``, ``calibrating kappa``, ``fitted``, ``packing``, ``done``) and its
        fraction; True: a progress bar on stderr (:class:`StageBar`); None or False: none.
    radius : float, optional
        The fibers' radius for a source without radii (default: twice the median point spacing); refused for a
        source with radii, where it would change nothing.

    Returns
    -------
    FitResult

    Raises
    ------
    engine.errors.ConfigError
        Malformed input (one line naming the file and the reason), or a fitted config that is not valid.
    """
    if progress is True:
        progress = StageBar()
    elif progress is False:
        progress = None
    lines = load_source(source)
    if radius is not None and lines.r is not None:
        raise ConfigError("radius", radius, f"{lines.name} has radii of its own (a radius column or point array); "
                          "the radius applies only to centre lines without them: leave it out")
    est: FitEstimates = fit(lines, window, seed=seed, radius=radius, progress=progress)
    packed = _pack(est, progress) if pack else None
    if progress is not None:
        progress("done", 1.0)
        if isinstance(progress, StageBar):
            progress.close()
    src = str(source) if isinstance(source, (str, os.PathLike)) else "arrays"
    return FitResult(est.config, est.measured, est.fitted, packed, est.walk, src)


def _pack(est: FitEstimates, progress: Progress | None) -> dict:
    """Pack the fitted config in memory and measure the result about the fitted axis."""
    from engine.errors import ConfigError, StateError
    from engine.runner import Observer, Runner
    from fiberstudio.jobs.pack import pack_config

    cfg = est.config
    budget = max(1, int(cfg.packing.max_steps))

    class PackingProgress(Observer):
        """``progress("packing", fraction of the step budget)`` after every packing step."""

        def step(self, runner: Runner, record: Any) -> None:
            if progress is not None:
                progress("packing", min(1.0, runner.packer.step_count / budget))

    p = pack_config(cfg, observers=[PackingProgress()])
    if p.error is not None:  # a failed end step, as run_pack raises it
        if isinstance(p.error, (ConfigError, StateError)):
            raise p.error
        raise ConfigError("finish", None, str(p.report["error"])) from p.error
    system = p.runner.packer.system
    out = measure(system_lines(system, "packed"), system.box, axis=np.asarray(est.measured["axis"]))
    out.pop("_lengths", None)
    out.pop("_radii", None)
    out["status"] = str(p.runner.status)
    out["steps"] = int(p.report.get("steps", 0))
    return out


# ----------------------------------------------------------------------------------------------------------------
# the table


def _eig(t: Any) -> list[float]:
    return sorted(float(c) for c in np.linalg.eigvalsh(np.asarray(t, dtype=np.float64)))


def _spec_text(spec: Any) -> str:
    if not isinstance(spec, dict):
        return f"fixed {spec:.6g}"
    args = ", ".join(f"{k}={v:.6g}" for k, v in spec.items() if k != "dist")
    return f"{spec['dist']}({args})"


def _num(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf"
    return f"{v:.4g}"


def format_table(res: FitResult) -> str:
    """Text of :meth:`FitResult.table`."""
    m, f, w, p = res.measured, res.fitted, res.walk, res.packed or {}
    fitted_eig = _eig(f["orientation_tensor"] if f["use_tensor"] else beta_tensor(f["beta"], f["axis"]))
    rows = [
        ("fibers", m["n_fibers"], f["n_fibers"], None, p.get("n_fibers")),
        ("volume fraction", m["volume_fraction"], f["volume_fraction"], None, p.get("volume_fraction")),
        ("length mean", m["length"], f["length"], w.get("length"), p.get("length")),
        ("length sd", m["length_sd"], f["length_sd"], w.get("length_sd"), p.get("length_sd")),
        ("radius mean", m["radius"], f["radius"], w.get("radius"), p.get("radius")),
        ("radius sd", m["radius_sd"], f["radius_sd"], w.get("radius_sd"), p.get("radius_sd")),
        ("beta", m["beta"], None if f["use_tensor"] else f["beta"], w.get("beta"), p.get("beta")),
        ("kappa1", m["kappa1"], f["kappa1"], w.get("kappa1"), p.get("kappa1")),
        ("kappa2", m["kappa2"], f["kappa2"], w.get("kappa2"), p.get("kappa2")),
    ]
    for i in range(3):
        rows.append((f"A2 eigenvalue {i + 1}", _eig(m["orientation_tensor"])[i], fitted_eig[i],
                     _eig(w["orientation_tensor"])[i] if w else None,
                     _eig(p["orientation_tensor"])[i] if p else None))
    cal = f["calibration"]
    win = f["window"]
    axis = ", ".join(f"{c:.4f}" for c in f["axis"])
    orient = (f"tensor (the ACG beats beta about an axis: likelihood ratio {m['tensor_lr']:.3g} > 13.8)"
              if f["use_tensor"] else f"beta about the axis [{axis}] (tensor likelihood ratio "
              f"{_num(m['tensor_lr'])} <= 13.8)")
    head = [
        f"fit of {res.source}: {m['n_fibers']} fibers, window {' x '.join(f'{c:.6g}' for c in win)} "
        f"({f['window_source']})",
        f"length {_spec_text(f['length_spec'])}; radius {_spec_text(f['radius_spec'])}, {f['radius_mode']}"
        + (f", correlation {f['radius_correlation']:.4g} radii" if f.get("radius_correlation") else "")
        + ("" if f["radius_source"] == "points" else f" ({f['radius_source']})"),
        f"orientation {orient}",
        (f"kappa calibrated on {cal['walks']} random walks: hats within "
         f"{100 * (math.exp(cal['residual']) - 1):.2g} %" if not cal["at_bound"] else
         f"kappa calibrated on {cal['walks']} random walks: no walk has both hats (kappa1-hat {m['kappa1']:.4g} "
         f"against {cal['hats'][0]:.4g} at kappa1 = {cal['kappa1']:.4g}, the range's end; a packed sample?): "
         "kappa2-hat matched alone"),
    ]
    packed_head = "packed" if res.packed is None else f"packed ({p.get('status')}, {p.get('steps')} steps)"
    cols = ("", "measured", "fitted", "walk", packed_head)
    width = max(12, len(packed_head) + 2)
    lines = [f"{cols[0]:<18}{cols[1]:>12}{cols[2]:>12}{cols[3]:>12}{cols[4]:>{width}}"]
    for name, a, b, c, d in rows:
        lines.append(f"{name:<18}{_num(a):>12}{_num(b):>12}{_num(c):>12}{_num(d):>{width}}")
    notes = ["measured, walk, packed: the estimators of SPEC 4 (kappa: the hats; radius sd: of the fibers' mean "
             "radii); fitted: the model's parameters"
             + (" (radius sd: of the per-point marginal)" if f["radius_mode"] == "per_point" else ""),
             "walk: the random walk of the fitted config (the calibration's)"
             + ("" if res.packed is not None else "; not packed (--no-pack)")]
    return "\n".join(head + lines + notes)
