"""The force-biased packer (SPEC 3): one object that owns the system.

Step order (each call of :meth:`Packer.step` runs it ``n`` times; :meth:`Packer._advance` runs 1-3b):

1. the neighbour list (:class:`engine.neighbours.NeighbourList`) valid for these centres: it lists, per ball,
   the runs of non-related balls within ``2 s r_max + skin``, and decides by its own rules when it is rebuilt
   or kept with a patch for the few balls beyond half the skin (see ``engine.neighbours``). It runs steps 2-3
   and checks that it held for the centres they read; if not (centres or radii changed between steps) it is
   rebuilt and they run again;
2. (opt-in, ``packing.orientation_force``) the orientation rotation of each fiber (``engine.collective``);
3. one fused kernel per block of balls (``engine.forces.step_par``/``step_ser``): repulsion over the list
   (partners in ascending index), spring and angle recover forces, ``F = F_rp + rho (F_rs + F_ra)`` limited to
   ``F_max``, and ``x_new = x + F`` for every ball from the same configuration (Jacobi);
3b. (opt-in, ``packing.translation_gain`` g > 0) every ball of a fiber also moves by g times the fiber's mean
   displacement of step 3 (``engine.collective.fiber_translation``); the logged strengths are those of step 3;
4. log ``repulsion = sum |F_rp|``, ``recover = sum |rho F_rec|``, ``total = sum |F_final|``, ``max_overlap``,
   ``overlap_pairs`` (block sums in ball order, combined in block order); the estimators are recorded by the
   runner's observer (``engine.runner.EstimatorRecords``);
5. checks: a step with NaN/inf is not taken and the packer is ``failed`` (the runner ends the run as
   ``numerical_error``); else the step is taken and the stop criterion tested.

Every per-ball result is a gather written only to the ball's own slot, and the repulsion visits the interacting
partners in ascending index, so the bits do not depend on the thread count, on serial or parallel kernels, or on
when the neighbour list was built (it is not part of the saved state). Systems below
``tuning.PARALLEL_MIN_BALLS`` run serial kernels; from ``tuning.PREFETCH_MIN_BALLS`` on, the fused kernel also
gives cache prefetch hints (no effect on the bits).

``packing.momentum`` > 0 is an opt-in accelerated relaxation beyond the paper (heavy-ball momentum while the
force does not oppose the last move); the stop and acceptance tests are the paper's. Its last positions are saved
with the state for an exact resume.

Packing parameters (``rho``, frictions, ``max_step``, ``stop_factor``, ...) can be changed between any two steps
with :meth:`Packer.set_params`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numba
import numpy as np

from engine import collective, forces, tuning
from engine.cellgrid import Overlaps, SpreadError, find_overlaps
from engine.config import FIELDS, Config, check_key
from engine.errors import ConfigError
from engine.estimators import ESTIMATOR_KEYS, estimate
from engine.neighbours import NeighbourList
from engine.system import FiberSystem

if TYPE_CHECKING:
    from engine.stepforces import StepForceField

END_GAP = 1e-6  # the repulsion end step pushes balls this much (relative) beyond touching, so none overlaps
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
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> History:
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


class _Workspace:
    """The step kernels' scratch for one system size, and caches of values derived from the system or the
    parameters. None of it is state (nothing here is saved or changes a result)."""

    def __init__(self, n_balls: int, n_fibers: int) -> None:
        nblk = (n_balls + forces.RBLOCK - 1) // forces.RBLOCK
        self.part = np.zeros((nblk, forces.NPART))  # the fused step's per-block reductions
        self.red = np.zeros(forces.NPART)  # and their combination (forces.P_*)
        self.rot = np.zeros((n_fibers, 3, 3))  # the orientation rotation (minus identity) of each fiber
        self.centre = np.zeros((n_fibers, 3))  # and the centre it turns about
        self.dnew_f = np.zeros(n_fibers)  # the collective translation's largest move since the list build
        self._cot = np.empty(n_balls)
        self._cot_of: np.ndarray | None = None
        self._abnd = forces.NO_ANGLE_BOUNDS
        self._abnd_of: tuple | None = None
        self._groups = np.zeros(2, dtype=np.int64)
        self._groups_key: tuple | None = None
        self.limit = math.nan  # the stop limit (Packer.stop_limit) for
        self.limit_key: tuple | None = None

    def joint_cot(self, a_orig: np.ndarray) -> np.ndarray:
        """``cot(alpha0)`` of every joint (``forces.joint_cot``), made again when ``a_orig`` is replaced."""
        if self._cot_of is not a_orig:
            forces.joint_cot(a_orig, self._cot)
            self._cot_of = a_orig
        return self._cot

    def angle_bounds(self, as_: float, ae: float) -> np.ndarray:
        """The constants of the angle friction's shortcut for the ramp ``[as, ae]`` (``forces.angle_bounds``)."""
        if self._abnd_of != (as_, ae):
            self._abnd = forces.angle_bound_consts(as_, ae)
            self._abnd_of = (as_, ae)
        return self._abnd

    def thread_groups(self, n_balls: int) -> np.ndarray:
        """The blocks each thread of the parallel step takes (``forces.thread_groups``, for numba's current
        thread count, which is per calling thread)."""
        key = (n_balls, numba.get_num_threads())
        if key != self._groups_key:
            self._groups = forces.thread_groups(*key)
            self._groups_key = key
        return self._groups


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
    x_walk : ndarray, optional
        The random walk's centres, kept for a schedule round that starts again from the walk
        (:meth:`restart_from_walk`; :class:`engine.runner.Runner` sets it where its schedule has one).

    The packer steps; it does not decide how a run ends. ``converged`` says whether the last step met the
    stop criterion (SPEC 3.6), ``failed`` whether a step gave non-finite values (``status_reason`` says
    why). A run's status, its rounds, the acceptance test and the end step belong to
    :class:`engine.runner.Runner`. ``neighbours`` is the step's neighbour list (its policy and counters are
    public attributes of :class:`engine.neighbours.NeighbourList`).
    """

    def __init__(self, system: FiberSystem, config: Config, *, step: int = 0, history: History | None = None,
                 r_generated: np.ndarray | None = None, x_walk: np.ndarray | None = None) -> None:
        self.system = system
        self.config = config.copy()
        self.step_count = int(step)
        self.history = history if history is not None else History()
        self.r_generated = (system.r.copy() if r_generated is None else np.asarray(r_generated, dtype=np.float64))
        self.x_walk = None if x_walk is None else np.asarray(x_walk, dtype=np.float64)
        self.converged = False
        self.failed = False
        self.status_reason = ""  # why a step failed (``failed``), for the user
        self.loaded_meta: dict = {}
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

    @property
    def parallel(self) -> bool:
        """Whether the kernels run in parallel (large systems) or serially (no thread wake-ups); the same bits."""
        return self.system.n_balls >= tuning.PARALLEL_MIN_BALLS

    # --------------------------------------------------------------- buffers
    def _alloc(self) -> None:
        s = self.system
        self.neighbours = NeighbourList(s.n_balls)
        self._work = _Workspace(s.n_balls, s.n_fibers)
        self._x_next = np.empty((s.n_balls, 3))  # the step's new centres; between steps the previous ones
        self._have_prev = False  # self._x_next holds the centres the last step started from

    def _check_buffers(self) -> None:
        """Re-allocate if the system was swapped for another size; keep ``x`` a C-contiguous float64 array."""
        s = self.system
        x = s.x
        if x.shape[0] != self.neighbours.n_balls:
            self._alloc()
        if not (x.flags.c_contiguous and x.dtype == np.float64):
            s.x = np.ascontiguousarray(x, dtype=np.float64)

    def stop_limit(self) -> float:
        """Convergence limit ``stop_factor * s_W * n`` (s_W the cube root of the window volume)."""
        s = self.system
        w = self._work
        key = (self.config._data["packing"]["stop_factor"], s.box.tobytes(), s.n_fibers)
        if key != w.limit_key:  # the same value, computed once per window and factor (a per-step call)
            w.limit = float(self.config.packing.stop_factor) * float(np.prod(s.box)) ** (1.0 / 3.0) * s.n_fibers
            w.limit_key = key
        return w.limit

    # ------------------------------------------------------------------ step
    def step(self, n: int = 1) -> StepRecord | None:
        """Run ``n`` packing steps (fewer if the stop criterion is met or a step fails); see the module notes.

        Returns
        -------
        StepRecord or None
            The record of the last step run (None if none ran).
        """
        s = self.system
        rec = None
        t0 = time.perf_counter()
        if s.n_balls == 0:
            # an empty window is trivially hardcore and at rest
            if int(n) > 0 and not self.failed and not self.end_step_done:
                self.converged = True
            return None
        if int(n) > 0 and not self.failed and not self.end_step_done:
            self._check_buffers()
            if not forces.all_finite(s.x):
                # centres were set to NaN/inf between steps: restore the last good ones and stop
                self._restore_last_good()
                self._fail("the centres were set to non-finite values between steps")
                self.seconds += time.perf_counter() - t0
                return None
        limit = self.stop_limit()
        for _ in range(int(n)):
            if s.n_balls == 0 or self.failed or self.end_step_done:
                break
            self._check_buffers()
            pk = self.config._data["packing"]
            momentum = float(pk.get("momentum", 0.0)) if self._have_prev else 0.0
            try:
                # 1.-3b.: the list valid for these centres, the rotations, the fused kernel, the translation
                red = self._advance(pk["softshell"], pk["rho"], pk["orientation_force"], momentum)
            except SpreadError as e:
                # the list cannot hold the centres (a diverging packing, or a fiber longer than its 127
                # periods; the reason says which); the last step's centres stay
                self._fail(str(e))
                self.neighbours.invalidate()
                break
            # 4. log: the strengths of the step (measured on the configuration it started from)
            new = StepRecord(self.step_count + 1, float(red[forces.P_REP]), float(red[forces.P_REC]),
                             float(red[forces.P_TOT]), float(red[forces.P_OVMAX]), int(red[forces.P_OVCNT]))
            # 5. checks: a non-finite step is not taken; else it is, and the stop criterion is tested
            if red[forces.P_BAD] != 0.0 or not all(map(math.isfinite, (new.repulsion, new.recover, new.total))):
                self._fail("a packing step gave non-finite forces or radii")
                break
            s.x, self._x_next = self._x_next, s.x
            self._have_prev = True
            self.step_count += 1
            new.converged = (new.total if pk["stop_on"] == "net" else new.repulsion + new.recover) < limit
            self.history.append(new)
            self.last = rec = new
            self.converged = new.converged
            if new.converged:
                break
        self.seconds += time.perf_counter() - t0
        return rec

    def _advance(self, softshell: float, rho: float, orient_weight: float, momentum: float = 0.0, *,
                 grown: float = 1.0) -> np.ndarray:
        """Steps 1-3b of one packing step: the next centres of the current ones into ``self._x_next``; returns the
        reductions (``forces.P_*``: summed |F_rp|, |rho F_rec|, |F_final|, the largest overlap, the overlap count,
        and the bookkeeping of the list: moves since its build, radius range, a non-finite flag).

        ``momentum`` > 0 (opt-in accelerated relaxation) needs ``self._x_next`` to hold the previous centres.
        ``grown`` > 1: ``softshell`` is the configured one grown by that factor (the repulsion end step).
        """
        s = self.system
        pk = self.config._data["packing"]
        gain = float(pk.get("translation_gain", 0.0))
        nl = self.neighbours

        def attempt(view: forces.StepList, k: int) -> np.ndarray:
            if orient_weight > 0.0:
                self._rotations(float(orient_weight))  # 2. about the fibers' centres as they are now
            # 3. a second attempt has no previous centres any more (the first wrote over them)
            return self._fused_kernel(view, softshell, rho, momentum if k == 0 else 0.0, orient_weight > 0.0)

        # 1. the list valid for these centres; it runs 2.-3. (again, on a rebuilt list, if it did not hold)
        red = nl.run(s, attempt, softshell=float(softshell), related_path=int(pk["related_path"]),
                     parallel=self.parallel, allow_patch=gain <= 0.0, grown=grown,
                     x_prev=self._x_next if self._have_prev else None)
        if gain > 0.0:
            # 3b. (opt-in) the collective translation (SPEC 3.7): the rigid part of each fiber's move, amplified
            w = self._work
            move = collective.fiber_translation if self.parallel else collective.fiber_translation_ser
            move(s.x, self._x_next, s.offsets, gain, nl.x_build, w.dnew_f)
            red[forces.P_DNEW] = forces.det_max(w.dnew_f) if w.dnew_f.size else 0.0
        nl.advance(red, self._work.part, self._x_next, s)  # the list for the new centres: kept, patched or stale
        return red

    def _rotations(self, weight: float) -> None:
        """Step 2: the orientation rotation of every fiber (``engine.collective``) into the workspace."""
        s = self.system
        pk = self.config._data["packing"]
        w = self._work
        os_, oe = (math.radians(v) for v in pk["orientation_friction_deg"])
        orient = collective.orientation_rotations if self.parallel else collective.orientation_rotations_ser
        mode = collective.ORIENTATION_MODES[pk.get("orientation_mode", "direction")]
        orient(s.x, s.offsets, s.mu0, np.asarray(self.config.axis, dtype=np.float64), mode, os_, oe, weight, w.rot,
               w.centre)

    def _fused_kernel(self, view: forces.StepList, softshell: float, rho: float, momentum: float,
                      use_orient: bool) -> np.ndarray:
        """Step 3: the fused kernel over the list ``view`` into ``self._x_next``; returns the reductions."""
        s = self.system
        pk = self.config._data["packing"]
        w = self._work
        sf, af = pk["spring_friction"], pk["angle_friction_deg"]
        ds, de = float(sf[0]), float(sf[1])
        as_, ae = math.radians(af[0]), math.radians(af[1])
        spr_lo, spr_hi = forces.spring_bounds(ds)
        sysv = forces.StepSystem(s.x, s.r, s.fiber_id, s.offsets, s.d_orig, s.a_orig, w.joint_cot(s.a_orig), s.box)
        frc = forces.StepForces(float(softshell), int(self.config.seed) & 0xFFFFFFFF, float(rho), ds, de, as_, ae,
                                spr_lo, spr_hi, w.angle_bounds(as_, ae),
                                float(pk["max_step"]) * self.neighbours.r_min, float(momentum), bool(use_orient),
                                w.rot, w.centre)
        if self.parallel:  # the named tuples as plain tuples: see forces.fused_step
            forces.step_par(tuple(sysv), tuple(frc), tuple(view), self._x_next, w.part, w.thread_groups(s.n_balls))
        else:
            forces.step_ser(tuple(sysv), tuple(frc), tuple(view), self._x_next, w.part)
        forces.reduce_parts(w.part, w.red)
        return w.red

    def _fail(self, reason: str) -> None:
        """A step failed: no further steps (the runner ends the run as ``numerical_error``)."""
        self.failed = True
        self.status_reason = reason

    def _restore_last_good(self) -> None:
        """Recompute the centres of the last step from the ones it started from (kept in ``_x_next``).

        The step is deterministic, so this gives back the same bits (unless parameters or radii were changed
        in between). Without a previous step there is nothing to restore from.
        """
        s = self.system
        if not self._have_prev or not forces.all_finite(self._x_next):
            return
        pk = self.config._data["packing"]
        s.x, self._x_next = self._x_next, s.x
        red = self._advance(pk["softshell"], pk["rho"], pk["orientation_force"])
        if red[forces.P_BAD] == 0.0:
            s.x, self._x_next = self._x_next, s.x
        self.neighbours.invalidate()

    def restart_from_walk(self, pad: float = 0.0) -> None:
        """Put every ball back where the random walk had it, with its generated radius plus ``pad``.

        The step count and the history go on (a schedule's restart round); the accelerated mode's memory and
        the neighbour list start again.

        Raises
        ------
        RuntimeError
            Where the walk's centres were not kept (``x_walk``) or the end step has been applied.
        """
        if self.x_walk is None or self.x_walk.shape != self.system.x.shape:
            raise RuntimeError("the random walk's centres were not kept: nothing to start again from")
        if self.end_step_done:
            raise RuntimeError("the end step has been applied; Reset or Generate to pack again")
        self.system.x[...] = self.x_walk
        self.system.r[...] = self.r_generated + pad
        self._have_prev = False
        self.converged = False
        self.neighbours.invalidate(radii=True)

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

    def overlaps(self, softshell: float | None = None) -> Overlaps:
        """The overlaps of the current configuration (``engine.cellgrid.find_overlaps``, the one overlap search):
        per ball and in all, for the configured (or the given) softshell and ``related_path``."""
        s = self.system
        pk = self.config._data["packing"]
        sft = float(pk["softshell"] if softshell is None else softshell)
        return find_overlaps(s.x, s.r, s.box, s.offsets, sft, int(pk["related_path"]), fiber_id=s.fiber_id,
                             parallel=self.parallel)

    def step_forces(self) -> StepForceField:
        """The forces the next step applies, per ball and by kind, and the overlapping pairs
        (:func:`engine.stepforces.step_forces`: for drawing and teaching; reads the packer only)."""
        from engine.stepforces import step_forces

        return step_forces(self)

    def check_list(self) -> None:
        """Build the neighbour list now, as the first step would: a fiber the list cannot hold (one spanning more
        than its 127 window periods) is said at once, with the reason, instead of at the first step.

        Raises
        ------
        SpreadError
            The centres cannot be listed; the message names the keys to change.
        """
        if self.system.n_balls == 0:
            return
        self._check_buffers()
        pk = self.config._data["packing"]
        self.neighbours.ensure(self.system, float(pk["softshell"]), int(pk["related_path"]), self.parallel)

    def overlap_now(self) -> tuple[float, int]:
        """Largest overlap and overlapping-pair count of the current configuration."""
        if self.system.n_balls == 0:
            return 0.0, 0
        self._check_buffers()
        ov = self.overlaps()
        return ov.largest, ov.count

    def recover_strength(self) -> float:
        """``sum |rho (F_rs + F_ra)|`` of the current configuration."""
        s = self.system
        if s.n_balls == 0:
            return 0.0
        p = self.config.packing
        ds, de = p.spring_friction
        as_, ae = (math.radians(v) for v in p.angle_friction_deg)
        out = np.empty(s.n_balls)
        forces.recover_strengths(s.x, s.fiber_id, s.offsets, s.d_orig, s.a_orig, float(p.rho), float(ds),
                                 float(de), float(as_), float(ae), out)
        return forces.det_sum(out)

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
        self._check_buffers()
        if kind == "shrink":
            ov = self.overlaps(sft).per_ball
            shrink = ov > 0
            r_new = (s.r[shrink] - ov[shrink] / (2.0 * sft)) * (1.0 - 1e-12)
            if r_new.size and not float(r_new.min()) > 0.0:
                raise ConfigError("packing.end_step", "shrink",
                                  f"would shrink a ball to radius {float(r_new.min()):.4g} (largest overlap "
                                  f"{float(ov.max()):.4g}, more than 2 x softshell x its radius); pack further "
                                  "or use end_step = 'repulsion'")
            s.r[shrink] = r_new
            self.neighbours.invalidate(radii=True)
            self._have_prev = False
        elif kind == "repulsion":
            for _ in range(max_rounds):
                mo, _cnt = self.overlap_now()
                if mo <= 0.0:
                    break
                red = self._advance(sft * (1.0 + END_GAP), 0.0, 0.0, grown=1.0 + END_GAP)
                if red[forces.P_BAD] != 0.0:
                    self._fail("the repulsion end step gave non-finite centres")
                    break
                s.x, self._x_next = self._x_next, s.x
                self._have_prev = False
        else:
            raise ConfigError("packing.end_step", kind, "must be one of 'shrink', 'repulsion', 'none'")
        self.end_step_done = True
        self.end_recover_strength = self.recover_strength()
        return self.overlap_now()[0]

    # --------------------------------------------------------------- state io
    def state_arrays(self) -> dict[str, np.ndarray]:
        out = self.history.to_arrays()
        out["r_generated"] = self.r_generated
        if self.x_walk is not None:
            out["x_walk"] = self.x_walk
        if float(self.config._data["packing"].get("momentum", 0.0)) > 0.0 and self._have_prev:
            out["x_prev"] = self._x_next  # the accelerated mode's memory: needed for an exact resume
        return out

    def state_meta(self) -> dict:
        from engine.config import dumps_toml

        return {"step": self.step_count, "seed": int(self.config.seed), "converged": bool(self.converged),
                "end_step_done": bool(self.end_step_done), "failed": bool(self.failed),
                "status_reason": self.status_reason, "seconds": self.seconds, "config_toml": dumps_toml(self.config)}

    def save(self, path: str, meta: dict | None = None) -> None:
        """Save the system and everything needed to resume exactly (``meta``: more metadata, e.g. the
        runner's position, see :meth:`engine.runner.Runner.save`)."""
        from engine.state import save_state

        save_state(path, self.system, meta={**self.state_meta(), **(meta or {})}, arrays=self.state_arrays())

    @classmethod
    def load(cls, path: str, config: Config | None = None) -> Packer:
        """Resume a packer from a state file written by :meth:`save`."""
        from engine.state import load_state, state_config

        system, meta, arrays = load_state(path)
        if config is None:
            config = state_config(meta, str(path))
        pk = cls(system, config, step=int(meta.get("step", 0)), history=History.from_arrays(arrays),
                 r_generated=arrays.get("r_generated"), x_walk=arrays.get("x_walk"))
        pk.loaded_meta = meta
        pk.converged = bool(meta.get("converged", False))
        pk.end_step_done = bool(meta.get("end_step_done", False))
        if meta.get("failed") or meta.get("status") == "numerical_error":
            pk._fail(str(meta.get("status_reason", "") or "the state was saved after a failed step"))
        pk.seconds = float(meta.get("seconds", 0.0))
        prev = arrays.get("x_prev")
        if prev is not None and prev.shape == pk._x_next.shape:
            pk._x_next[...] = prev
            pk._have_prev = True
        return pk
