"""The force-biased packer (SPEC 3): one object that owns the system.

Step order (each call of :meth:`Packer.step` runs it ``n`` times):

1. wrap the centres into the window and counting-sort them into the cell grid;
2. repulsion per ball (gather over the neighbour cells), with the largest
   overlap and the overlap count;
3. (opt-in) the orientation rotation of each fiber;
4. spring and angle recover forces per ball, ``F = F_rp + rho (F_rs + F_ra)``,
   limited to ``F_max``, all displacements applied together (Jacobi);
5. log ``repulsion = sum |F_rp|``, ``recover = sum |rho F_rec|``,
   ``total = sum |F_final|``, ``max_overlap``, ``overlap_pairs`` and, every
   ``estimators.every`` steps, the estimators;
6. check for NaN/inf (the step is undone and the run stops with status
   ``numerical_error``) and for convergence.

Packing parameters (``rho``, frictions, ``max_step``, ``stop_factor``, ...) can
be changed between any two steps with :meth:`Packer.set_params`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from engine import forces
from engine.cellgrid import build_grid, grid_dims, wrap_into
from engine.config import FIELDS, Config, check_key
from engine.errors import ConfigError
from engine.estimators import ESTIMATOR_KEYS, estimate
from engine.system import FiberSystem

STATUSES = ("running", "converged", "not_converged", "overlap_too_large", "numerical_error", "random_walk")
HISTORY_COLUMNS = ("step", "repulsion", "recover", "total", "max_overlap", "overlap_pairs")
RECORD_COLUMNS = ESTIMATOR_KEYS + ("volume_fraction_analytic", "aspect_ratio")


@dataclass
class StepRecord:
    """Quantities logged for one step (measured on the configuration the step started from)."""

    step: int
    repulsion: float
    recover: float
    total: float
    max_overlap: float
    overlap_pairs: int
    converged: bool = False


@dataclass
class History:
    """Per-step force strengths and every-k-steps estimator records."""

    step: list[int] = field(default_factory=list)
    repulsion: list[float] = field(default_factory=list)
    recover: list[float] = field(default_factory=list)
    total: list[float] = field(default_factory=list)
    max_overlap: list[float] = field(default_factory=list)
    overlap_pairs: list[int] = field(default_factory=list)
    records: list[dict] = field(default_factory=list)  # each: {"step": k, <estimators>...}

    def append(self, rec: StepRecord) -> None:
        self.step.append(rec.step)
        self.repulsion.append(rec.repulsion)
        self.recover.append(rec.recover)
        self.total.append(rec.total)
        self.max_overlap.append(rec.max_overlap)
        self.overlap_pairs.append(rec.overlap_pairs)

    def __len__(self) -> int:
        return len(self.step)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for the state file (``hist_*`` and ``rec_*``)."""
        out = {f"hist_{k}": np.asarray(getattr(self, k)) for k in HISTORY_COLUMNS}
        out["hist_step"] = out["hist_step"].astype(np.int64)
        out["hist_overlap_pairs"] = out["hist_overlap_pairs"].astype(np.int64)
        out["rec_step"] = np.array([r["step"] for r in self.records], dtype=np.int64)
        for k in RECORD_COLUMNS:
            out[f"rec_{k}"] = np.array([r.get(k, math.nan) for r in self.records], dtype=np.float64)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> "History":
        h = cls()
        if "hist_step" not in arrays:
            return h
        for k in HISTORY_COLUMNS:
            v = arrays[f"hist_{k}"]
            getattr(h, k).extend(v.tolist())
        steps = arrays.get("rec_step", np.zeros(0, dtype=np.int64))
        for i, s in enumerate(steps.tolist()):
            rec = {"step": int(s)}
            for k in RECORD_COLUMNS:
                if f"rec_{k}" in arrays:
                    rec[k] = float(arrays[f"rec_{k}"][i])
            h.records.append(rec)
        return h

    def rows(self) -> list[dict]:
        """One dict per step, estimator columns filled on recorded steps (else NaN)."""
        recs = {r["step"]: r for r in self.records}
        rows = []
        for i, s in enumerate(self.step):
            row = {k: getattr(self, k)[i] for k in HISTORY_COLUMNS}
            rec = recs.get(s, {})
            for k in RECORD_COLUMNS:
                row[k] = rec.get(k, math.nan)
            rows.append(row)
        return rows


PACKING_KEYS = tuple(k.split(".", 1)[1] for k in FIELDS if k.startswith("packing."))


class Packer:
    """Force-biased packing of one fiber system.

    Parameters
    ----------
    system : FiberSystem
        The system to pack; the packer owns and modifies it.
    config : Config
        The full configuration (packing parameters, seed, orientation axis,
        estimator settings).
    step : int
        Steps already done (when resuming).
    history : History, optional
        History so far (when resuming).
    r_generated : ndarray, optional
        Radii before any end step (defaults to the current radii).
    status : str
        Status so far (when resuming).
    """

    def __init__(self, system: FiberSystem, config: Config, *, step: int = 0, history: History | None = None,
                 r_generated: np.ndarray | None = None, status: str = "running") -> None:
        self.system = system
        self.config = config.copy()
        self.step_count = int(step)
        self.history = history if history is not None else History()
        self.r_generated = (system.r.copy() if r_generated is None else np.asarray(r_generated, dtype=np.float64))
        self.status = status
        self.converged = status == "converged"
        self.end_step_done = False
        self.end_recover_strength = math.nan
        self.seconds = 0.0
        self.last: StepRecord | None = None
        self._alloc()
        if self.step_count == 0 and not self.history.records:
            self.record_estimators()

    # ------------------------------------------------------------------ params
    @property
    def params(self) -> dict:
        """Current packing parameters (a copy)."""
        return self.config.packing.as_dict()

    def set_params(self, **values: object) -> None:
        """Change packing parameters; they take effect at the next step.

        Raises
        ------
        ConfigError
            For an unknown key or a bad value (named as ``packing.<key>``).
        """
        for k, v in values.items():
            key = f"packing.{k}"
            check_key(key, v)
        self.config = self.config.with_values({f"packing.{k}": v for k, v in values.items()})

    # --------------------------------------------------------------- buffers
    def _alloc(self) -> None:
        s = self.system
        n = s.n_balls
        self._xw = np.empty((n, 3))
        self._xs = np.empty((n, 3))
        self._rs = np.empty(n)
        self._fs = np.empty(n, dtype=np.int64)
        self._cell_of = np.empty(n, dtype=np.int64)
        self._order = np.empty(n, dtype=np.int64)
        self._x_new = np.empty((n, 3))
        self._f_rp = np.empty((n, 3))
        self._ov_max = np.empty(n)
        self._ov_cnt = np.empty(n, dtype=np.int64)
        self._rep_n = np.empty(n)
        self._rec_n = np.empty(n)
        self._tot_n = np.empty(n)
        self._disp = np.empty((n, 3))
        nf = s.n_fibers
        self._rot = np.zeros((nf, 3, 3))
        self._centre = np.zeros((nf, 3))
        self._grid_for_r = None
        self._dims = np.ones(3, dtype=np.int64) * 2
        self._cell_start = np.zeros(9, dtype=np.int64)

    def _ensure_grid(self, softshell: float) -> None:
        s = self.system
        if s.n_balls == 0:
            return
        cutoff = 2.0 * softshell * float(s.r.max())
        if self._grid_for_r != cutoff:
            self._dims = grid_dims(s.box, cutoff)
            self._cell_start = np.empty(int(np.prod(self._dims)) + 1, dtype=np.int64)
            self._grid_for_r = cutoff

    # ----------------------------------------------------------------- kernels
    def _repulsion(self, softshell: float) -> None:
        """Steps 1-2 on the current configuration: grid, sort, repulsion."""
        s = self.system
        p = self.config.packing
        self._ensure_grid(softshell)
        wrap_into(s.x, s.box, self._xw)
        build_grid(self._xw, s.box, self._dims, self._cell_of, self._cell_start, self._order)
        forces.sort_by_cell(self._xw, s.r, s.fiber_id, self._order, self._xs, self._rs, self._fs)
        forces.repulsion(self._xs, self._rs, self._fs, self._order, self._cell_start, self._dims, s.box,
                         float(softshell), int(p.related_path), int(self.config.seed) & 0xFFFFFFFF,
                         self._f_rp, self._ov_max, self._ov_cnt)

    def _move(self, rho: float, orient_weight: float) -> None:
        s = self.system
        p = self.config.packing
        ds, de = p.spring_friction
        as_, ae = (math.radians(v) for v in p.angle_friction_deg)
        r_min = float(s.r.min())
        use_orient = orient_weight > 0.0
        if use_orient:
            os_, oe = (math.radians(v) for v in p.orientation_friction_deg)
            forces.orientation_rotations(s.x, s.offsets, s.mu0, os_, oe, float(orient_weight),
                                         self._rot, self._centre)
        forces.combine_and_move(s.x, self._x_new, s.fiber_id, s.offsets, s.d_orig, s.a_orig, self._f_rp,
                                float(rho), float(ds), float(de), float(as_), float(ae),
                                float(p.max_step) * r_min, use_orient, self._rot, self._centre,
                                self._rep_n, self._rec_n, self._tot_n, self._disp)

    def stop_limit(self) -> float:
        """Convergence limit ``stop_factor * s_W * n`` (s_W the cube root of the window volume)."""
        s = self.system
        return float(self.config.packing.stop_factor) * float(np.prod(s.box)) ** (1.0 / 3.0) * s.n_fibers

    # ------------------------------------------------------------------ step
    def step(self, n: int = 1) -> StepRecord | None:
        """Run ``n`` packing steps (fewer if it converges or a guard trips).

        Returns
        -------
        StepRecord or None
            The record of the last step run (None if none ran).
        """
        s = self.system
        p = self.config.packing
        rec = None
        t0 = time.perf_counter()
        for _ in range(int(n)):
            if s.n_balls == 0 or self.status in ("numerical_error",) or self.end_step_done:
                break
            self._repulsion(p.softshell)
            self._move(p.rho, p.orientation_force)
            rep = forces.det_sum(self._rep_n)
            recv = forces.det_sum(self._rec_n)
            tot = forces.det_sum(self._tot_n)
            mo = forces.det_max(self._ov_max)
            cnt = int(self._ov_cnt.sum())
            if not (math.isfinite(rep) and math.isfinite(recv) and math.isfinite(tot)
                    and bool(np.isfinite(self._x_new).all())):
                self.status = "numerical_error"
                break
            s.x, self._x_new = self._x_new, s.x
            self.step_count += 1
            value = tot if p.stop_on == "net" else rep + recv
            conv = value < self.stop_limit()
            rec = StepRecord(self.step_count, rep, recv, tot, mo, cnt, conv)
            self.history.append(rec)
            self.last = rec
            every = int(self.config.estimators.every)
            if every > 0 and self.step_count % every == 0:
                self.record_estimators()
            self.converged = conv
            if conv:
                self.status = "converged"
                break
            self.status = "running"
        self.seconds += time.perf_counter() - t0
        return rec

    def run(self, callback: Callable[["Packer", StepRecord], None] | None = None,
            should_stop: Callable[[], bool] | None = None, max_steps: int | None = None,
            chunk: int = 1) -> str:
        """Step until converged, ``max_steps`` reached, or ``should_stop()`` is true.

        Parameters
        ----------
        callback : callable, optional
            Called as ``callback(packer, record)`` after every ``chunk`` steps.
        should_stop : callable, optional
            Polled between steps; True pauses the run (status stays ``running``).
        max_steps : int, optional
            Overrides ``packing.max_steps`` (total step count, not additional).
        chunk : int
            Steps between callbacks.

        Returns
        -------
        str
            The status: ``converged``, ``not_converged``, ``running`` (paused),
            ``numerical_error`` or ``random_walk``.
        """
        limit = int(self.config.packing.max_steps if max_steps is None else max_steps)
        if limit == 0 and self.step_count == 0:
            self.status = "random_walk"
            return self.status
        while self.step_count < limit:
            if should_stop is not None and should_stop():
                return self.status
            rec = self.step(min(chunk, limit - self.step_count))
            if rec is not None and callback is not None:
                callback(self, rec)
            if self.converged or self.status == "numerical_error" or rec is None:
                break
        if not self.converged and self.status != "numerical_error" and self.step_count >= limit:
            self.status = "not_converged"
        return self.status

    # ------------------------------------------------------------- estimators
    def record_estimators(self) -> dict:
        """Compute the estimators now and append them to the history."""
        cfg = self.config
        est = estimate(self.system, cfg.axis, cfg.estimators.voxel_size or None)
        rec = {"step": self.step_count}
        rec.update({k: est[k] for k in RECORD_COLUMNS})
        if self.history.records and self.history.records[-1]["step"] == self.step_count:
            self.history.records[-1] = rec
        else:
            self.history.records.append(rec)
        return rec

    def overlap_now(self) -> tuple[float, int]:
        """Largest overlap and overlapping-pair count of the current configuration."""
        if self.system.n_balls == 0:
            return 0.0, 0
        self._repulsion(self.config.packing.softshell)
        return forces.det_max(self._ov_max), int(self._ov_cnt.sum())

    def recover_strength(self) -> float:
        """``sum |rho (F_rs + F_ra)|`` of the current configuration."""
        s = self.system
        if s.n_balls == 0:
            return 0.0
        p = self.config.packing
        ds, de = p.spring_friction
        as_, ae = (math.radians(v) for v in p.angle_friction_deg)
        forces.recover_strengths(s.x, s.fiber_id, s.offsets, s.d_orig, s.a_orig, float(p.rho), float(ds),
                                 float(de), float(as_), float(ae), self._rec_n)
        return forces.det_sum(self._rec_n)

    # -------------------------------------------------------------- end step
    def end_step(self, kind: str | None = None, max_rounds: int = 10000) -> float:
        """Apply the end step now; returns the largest overlap afterwards.

        ``shrink`` (paper): ``r' = r - max_q Overlap(p, q) / (2 s)``, shrunk by a
        relative 1e-12 more so the overlap is exactly 0 in floating point.
        ``repulsion``: repulsion-only rounds (a 1e-6 relative gap) until no overlap
        is left; the remaining recover-force strength is kept in
        ``end_recover_strength``. ``none`` does nothing.
        """
        s = self.system
        p = self.config.packing
        kind = kind or p.end_step
        if s.n_balls == 0 or kind == "none":
            self.end_step_done = kind != "none"
            return self.overlap_now()[0] if s.n_balls else 0.0
        sft = float(p.softshell)
        if kind == "shrink":
            self._repulsion(sft)
            ov = self._ov_max
            shrink = ov > 0
            s.r[shrink] = (s.r[shrink] - ov[shrink] / (2.0 * sft)) * (1.0 - 1e-12)
            self._grid_for_r = None
        elif kind == "repulsion":
            for _ in range(max_rounds):
                mo, _cnt = self.overlap_now()
                if mo <= 0.0:
                    break
                self._repulsion(sft * (1.0 + 1e-6))
                self._move(0.0, 0.0)
                if not np.isfinite(self._x_new).all():
                    self.status = "numerical_error"
                    break
                s.x, self._x_new = self._x_new, s.x
        else:
            raise ConfigError("packing.end_step", kind, "must be one of 'shrink', 'repulsion', 'none'")
        self.end_step_done = True
        self.end_recover_strength = self.recover_strength()
        return self.overlap_now()[0]

    def finish(self) -> str:
        """Acceptance test and end step (SPEC 3.6); sets and returns the final status.

        ``converged`` only if the run converged and the largest overlap is
        below ``max_overlap * r_min``; then the end step is applied.
        """
        s = self.system
        if self.status in ("numerical_error", "random_walk"):
            pass
        elif not self.converged:
            self.status = "not_converged"
        elif s.n_balls:
            mo, _ = self.overlap_now()
            if mo >= float(self.config.packing.max_overlap) * float(s.r.min()):
                self.status = "overlap_too_large"
            else:
                self.end_step()
                self.status = "converged"
        if not self.history.records or self.history.records[-1]["step"] != self.step_count or self.end_step_done:
            self.record_estimators()
        return self.status

    # --------------------------------------------------------------- state io
    def state_arrays(self) -> dict[str, np.ndarray]:
        out = self.history.to_arrays()
        out["r_generated"] = self.r_generated
        return out

    def state_meta(self) -> dict:
        from engine.config import dumps_toml

        return {"step": self.step_count, "seed": int(self.config.seed), "status": self.status,
                "converged": bool(self.converged), "end_step_done": bool(self.end_step_done),
                "seconds": self.seconds, "config_toml": dumps_toml(self.config)}

    def save(self, path: str) -> None:
        """Save the system and everything needed to resume exactly."""
        from engine.state import save_state

        save_state(path, self.system, meta=self.state_meta(), arrays=self.state_arrays())

    @classmethod
    def load(cls, path: str, config: Config | None = None) -> "Packer":
        """Resume a packer from a state file written by :meth:`save`."""
        from engine.config import loads_toml
        from engine.state import load_state

        system, meta, arrays = load_state(path)
        if config is None:
            config = loads_toml(meta["config_toml"], name=str(path)) if "config_toml" in meta else Config()
        pk = cls(system, config, step=int(meta.get("step", 0)), history=History.from_arrays(arrays),
                 r_generated=arrays.get("r_generated"), status=str(meta.get("status", "running")))
        pk.end_step_done = bool(meta.get("end_step_done", False))
        pk.seconds = float(meta.get("seconds", 0.0))
        return pk
