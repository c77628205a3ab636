"""The runner: one packer through one schedule to its end, acceptance and end step included.

Every front end (``fiberstudio pack``, the GUI worker, sweeps, ``reproduce`` and the warm-up) packs through
:class:`Runner`, and only the runner sets a run's final :class:`~engine.status.Status`.

Step order (each pass of :meth:`Runner.advance` runs it until the schedule ends, the step cap of the call is
reached or ``should_stop()`` is true):

1. the current round starts unless its ``when`` skips it: its parameters are set (``Packer.set_params``),
   the packer's convergence flag is cleared and the observers hear ``round_started``;
2. the round's budget is checked: a round out of steps ends as ``budget``;
3. a ramped parameter is set to its value for this step;
4. one packing step (:meth:`engine.packer.Packer.step`); non-finite forces end the run as
   ``numerical_error``;
5. the round's stop is looked at (after its ``min_steps``): ``net`` (the packer's stop criterion),
   ``overlap`` (the largest overlap of the current configuration below ``target * r_min``) or the stall rule
   (:func:`engine.schedule.stalled`); a round that meets it ends as ``converged`` or ``stalled`` (the
   observers hear ``round_ended``);
6. the observers hear ``step``: first the estimator records (:class:`EstimatorRecords`), then progress bars,
   checkpoints, GUI snapshots, movies; a checkpoint written then resumes at the next step or round;
7. after the last round: the acceptance test and the end step (:meth:`Runner.finish`, SPEC 3.6).

The runner's position (round, its start and parameters, the rounds run so far) is saved with the state
(:meth:`Runner.save`), so a run killed in any round and resumed (:meth:`Runner.load`) gives the same bits as
one that was never interrupted: every decision depends only on the configuration, the saved history and the
state.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from engine.bands import bending_lost, girdle, orientation_lost
from engine.errors import ConfigError
from engine.estimators import beta_mle, chords, kappa_hats
from engine.packer import Packer, StepRecord
from engine.schedule import (
    FLOOR,
    OVERLAP_STALL_WINDOW,
    STALL_CHECKS,
    STALL_EVERY,
    STALL_FIRST,
    Ramp,
    Round,
    Scale,
    Schedule,
    budget_share,
    check_round_values,
    get_schedule,
    overlap_stalled,
    scaled,
    schedule_of,
    stalled,
)
from engine.status import Status

__all__ = ["EstimatorRecords", "Observer", "Runner", "run", "honest_floor"]

RUNNER_STATE_VERSION = 1


class Observer:
    """Hooks a :class:`Runner` calls; subclass and override what you need (each is a no-op here)."""

    def round_started(self, runner: Runner, index: int, rnd: Round) -> None:
        """Round ``index`` starts (its parameters are set)."""

    def step(self, runner: Runner, record: StepRecord) -> None:
        """One packing step was done."""

    def round_ended(self, runner: Runner, entry: dict) -> None:
        """A round ended; ``entry`` is its line of :attr:`Runner.log`."""

    def finished(self, runner: Runner, status: Status) -> None:
        """The run ended with ``status`` (after the acceptance test and the end step)."""


class EstimatorRecords(Observer):
    """Records the estimators every ``estimators.every`` steps (the estimator columns of ``history.csv``, the
    GUI's Fig. 6 curves). Every runner has one, first among its observers, so a checkpoint written after a step
    holds that step's record."""

    def step(self, runner: Runner, record: StepRecord) -> None:
        pk = runner.packer
        every = int(pk.config._data["estimators"]["every"])
        if every > 0 and pk.step_count % every == 0:
            runner.record_estimators()


def honest_floor(packer: Packer) -> float:
    """Smallest ``max_step`` (x r_min) at which the net criterion is not met trivially: ``2 L / (N r_min)``."""
    s = packer.system
    if s.n_balls == 0:
        return 0.0
    return 2.0 * packer.stop_limit() / (s.n_balls * float(s.r.min()))


class Runner:
    """Run ``packer`` through ``schedule`` (default: the one its configuration names).

    Parameters
    ----------
    packer : Packer
        A packer of a fresh random walk, or one loaded with :meth:`load`.
    schedule : Schedule, str or dict, optional
        The schedule (a name, a TOML table or a :class:`~engine.schedule.Schedule`); default
        ``packing.schedule`` of the packer's configuration.
    observers : iterable of Observer
        Called at round starts, after every step, at round ends and at the end.
    auto_finish : bool
        Apply the acceptance test and the end step when the last round ends (else :meth:`finish` does it).
    """

    def __init__(self, packer: Packer, schedule: Schedule | str | dict | None = None,
                 observers: Iterable[Observer] = (), *, auto_finish: bool = True, _state: dict | None = None) -> None:
        self.packer = packer
        self.schedule = schedule_of(packer.config) if schedule is None else get_schedule(schedule)
        self.observers: list[Observer] = list(observers)
        if not any(isinstance(o, EstimatorRecords) for o in self.observers):
            self.observers.insert(0, EstimatorRecords())
        self.auto_finish = bool(auto_finish)
        self.rounds: tuple[Round, ...] = self.schedule.rounds
        self.index = 0
        self.round_start: int | None = None
        self.round_params: dict = {}
        self.log: list[dict] = []
        self.last_converged: bool | None = None
        self.status = Status.RUNNING
        self.reopened = False  # packing on after the run ended (reopen): no more than packing.max_steps in all
        self._ramps: dict[str, Ramp] = {}
        self._target = math.nan
        self.pad = 0.0  # packing.min_gap: the radii are packed this much larger (see _pad)
        if _state is None:
            if packer.step_count == 0 and not packer.end_step_done:
                # a schedule of one's own: every value it sets in this run is checked before the first step
                check_round_values(packer.config.to_dict(), self.schedule)
            if self.schedule.overrides:
                packer.set_params(**dict(self.schedule.overrides))
            self.base = packer.params  # the run's own values: the config with the schedule's overrides
            self.applied: dict = dict(self.schedule.overrides)
            if packer.step_count == 0 and not packer.end_step_done:
                if packer.x_walk is None and any(rd.restart for rd in self.rounds):
                    packer.x_walk = packer.system.x.copy()  # a round starts again from the walk: keep it
                self._pad()
        else:
            self._restore(_state)

    # ------------------------------------------------------------------------------------------ the gap
    def _pad(self) -> None:
        """``packing.min_gap`` g: pack balls ``g / (2 s)`` larger (s the softshell ratio), so that every overlap,
        the acceptance test and the end step count ``s (r_p + r_q) + g - d``; the true radii come back after the
        end step (:meth:`_unpad`). Estimator records see the true radii (:meth:`record_estimators`)."""
        pk = self.packer
        g = float(pk.config.packing.min_gap)
        if g > 0.0 and pk.system.n_balls and self.pad == 0.0:
            self.pad = g / (2.0 * float(pk.config.packing.softshell))
            pk.system.r += self.pad  # in place: r_generated keeps the true radii

    def _true_radii(self) -> np.ndarray:
        """The radii without the gap's pad: the generated radii where the end step left a ball as it was."""
        pk = self.packer
        r, r0 = pk.system.r, pk.r_generated
        return np.where(r == r0 + self.pad, r0, r - self.pad)

    def _unpad(self) -> None:
        if self.pad:
            self.packer.system.r[...] = self._true_radii()
            self.pad = 0.0

    def record_estimators(self) -> dict:
        """The packer's estimator record, of the true radii while the gap's pad is on."""
        pk = self.packer
        if not self.pad:
            return pk.record_estimators()
        s = pk.system
        padded = s.r
        s.r = self._true_radii()
        try:
            return pk.record_estimators()
        finally:
            s.r = padded

    # ------------------------------------------------------------------------------------------ reading
    @property
    def done(self) -> bool:
        """Whether the run has ended (a final status)."""
        return self.status.final

    @property
    def current_round(self) -> Round | None:
        """The round in progress (or the next to start), None after the last."""
        return self.rounds[self.index] if self.index < len(self.rounds) else None

    @property
    def round_name(self) -> str:
        """The name of the round in progress ("" between rounds and after the last)."""
        return self.rounds[self.index].name if self.round_start is not None and self.index < len(self.rounds) else ""

    @property
    def overlap_target(self) -> float:
        """The largest overlap the round in progress stops at (meaningful while a round with stop "overlap" runs)."""
        return self._target

    @property
    def round_steps_left(self) -> int | None:
        """Steps the round in progress may still run (its budget, the shared budget and its ``reserve``); None
        between rounds and after the last."""
        rd = self.current_round
        return None if rd is None or self.round_start is None else max(0, self._left(rd))

    @property
    def max_steps(self) -> int:
        """``packing.max_steps`` as the packer has it now (rounds never set it; it may be raised between calls)."""
        return int(self.packer.config.packing.max_steps)

    def acceptance_limit(self) -> float:
        """The acceptance limit ``max_overlap * r_min`` (SPEC 3.6), with the smallest (true) radius now."""
        s = self.packer.system
        return float(self.packer.config.packing.max_overlap) * (float(s.r.min()) - self.pad) if s.n_balls else 0.0

    def acceptable(self) -> bool:
        """Whether the configuration would pass the acceptance test now."""
        if self.packer.system.n_balls == 0:
            return True
        if not self.last_converged:
            return False
        return self.packer.overlap_now()[0] < self.acceptance_limit()

    def structure_lost(self) -> bool:
        """Whether kappa1-hat or kappa2-hat is now below its band, or beta-hat outside its band, against the
        random walk's (the first record of the history; :func:`engine.bands.bending_lost`,
        :func:`engine.bands.orientation_lost`)."""
        pk = self.packer
        if pk.system.n_balls == 0 or not pk.history.records or pk.history.records[0].get("step") != 0:
            return False
        walk = pk.history.records[0]
        k1, k2 = kappa_hats(pk.system)
        if bending_lost(walk, {"kappa1": k1, "kappa2": k2}):
            return True
        cfg = pk.config
        now = {"beta": beta_mle(chords(pk.system), cfg.axis)}
        return orientation_lost(walk, now, girdle(cfg.orientation.beta, cfg.orientation.tensor))

    # ------------------------------------------------------------------------------------------ running
    def advance(self, max_steps: int | None = None, should_stop: Callable[[], bool] | None = None) -> Status:
        """Run the schedule on (the module's step order) until it ends, ``max_steps`` steps were done in this
        call, or ``should_stop()`` is true (polled between steps).

        Returns
        -------
        Status
            ``running`` if stopped early, else the final status.
        """
        pk = self.packer
        done = 0
        if not self.status.final and pk.failed:
            self._fail()
        if not self.status.final and self.max_steps == 0 and pk.step_count == 0:
            self._conclude(Status.RANDOM_WALK)  # packing.max_steps = 0: the random walk is the result
        while not self.status.final:
            if pk.system.n_balls == 0:
                self.last_converged = True  # an empty window is trivially hardcore and at rest
                self.index = len(self.rounds)
            if self.index >= len(self.rounds):
                if self.auto_finish:
                    self.finish()
                break
            rd = self.rounds[self.index]
            if self.round_start is None and not self._begin(rd):
                continue
            left = self._left(rd)
            if left <= 0:
                self._end_round("budget")
                continue
            if (max_steps is not None and done >= max_steps) or (should_stop is not None and should_stop()):
                break
            if self._ramps:
                self._set_ramps(rd)
            in_round = pk.step_count - int(self.round_start)
            rec = pk.step(1)
            if pk.failed:
                self._fail()
                break
            if rec is None:
                raise RuntimeError("the end step has been applied: nothing to pack (Reset or Generate first)")
            done += 1
            in_round += 1
            if in_round > rd.min_steps:  # the stop is looked at from the step after min_steps on
                if rd.stop == "net":
                    if pk.converged:
                        self._end_round("converged")
                elif rd.stop == "overlap":
                    if rec.max_overlap < self._target and pk.overlap_now()[0] < self._target:
                        self._end_round("converged")
                if self.round_start is not None and rd.stall and self._stall_due(rd, in_round) and self._stalled(rd):
                    self._end_round("stalled")
            # after the stop: a checkpoint written here resumes at the next step or round
            for ob in self.observers:
                ob.step(self, rec)
        return self.status

    def run(self, should_stop: Callable[[], bool] | None = None) -> Status:
        """Run to the end (or until ``should_stop()``): :meth:`advance` without a step cap."""
        return self.advance(None, should_stop)

    def finish(self, *, end_step_anyway: bool = False) -> Status:
        """End the schedule now: the acceptance test and, if it passes, the end step (SPEC 3.6).

        ``converged`` only if the last round that ran met its stop and the largest overlap is below
        ``max_overlap * r_min``; ``overlap_too_large`` if it met its stop with a larger overlap; else
        ``not_converged``. ``end_step_anyway`` applies the end step also to a run that is not accepted (the
        GUI's End step on a packing that did not converge); the status says that it was not.
        """
        pk = self.packer
        if self.status.final:
            return self.status
        if self.round_start is not None:
            self._end_round("stopped")
        if pk.failed:
            self._fail()
            return self.status
        s = pk.system
        if s.n_balls == 0:
            status = Status.CONVERGED
            pk.end_step_done = True
        elif not self.last_converged:
            status = Status.NOT_CONVERGED
            if end_step_anyway:
                pk.end_step()
        else:
            mo = pk.overlap_now()[0]
            if mo >= self.acceptance_limit():
                status = Status.OVERLAP_TOO_LARGE
                if end_step_anyway:
                    pk.end_step()
            else:
                pk.end_step()
                status = Status.NUMERICAL_ERROR if pk.failed else Status.CONVERGED
        self.index = len(self.rounds)
        self._release_walk()
        self._conclude(status)
        return status

    def reopen(self) -> None:
        """Pack on after the run ended without its end step (``not_converged``, ``overlap_too_large``): the last
        round that ran starts again, and the run stops at ``packing.max_steps`` steps in all (raise it first).

        Raises
        ------
        RuntimeError
            For a run that cannot go on (the end step applied, a numerical error, no steps left), with why.
        """
        pk = self.packer
        if not self.status.final:
            return
        if pk.end_step_done:
            raise RuntimeError("the end step has been applied; Reset or Generate to pack again")
        if self.status in (Status.NUMERICAL_ERROR, Status.CONVERGED):
            raise RuntimeError(f"the run ended {self.status}; Reset or Generate to pack again")
        if pk.step_count >= self.max_steps:
            raise RuntimeError(f"packing.max_steps = {self.max_steps} is reached (step {pk.step_count}); "
                               "raise it to pack on")
        ran = [e for e in self.log if e["outcome"] != "skipped"]
        self.index = int(ran[-1]["index"]) if ran else 0
        self.round_start = None
        self.reopened = True
        self.status = Status.RUNNING
        self._pad()

    # ------------------------------------------------------------------------------------------ rounds
    def _resolve(self, rd: Round) -> dict:
        """The round's parameter values for ``Packer.set_params`` (Scale of the run's value, floors, ramps)."""
        out: dict[str, Any] = {}
        floor = honest_floor(self.packer)
        self._ramps = {}
        for k, v in rd.params.items():
            if isinstance(v, Scale):
                out[k] = scaled(k, self.base[k], v.factor)
            elif isinstance(v, Ramp):
                self._ramps[k] = v
                out[k] = v.value(0, self._budget(rd), self.base[k])
            elif v == FLOOR:
                out[k] = float(floor)
            else:
                out[k] = v
        if rd.stop == "net" and "max_step" in out and rd.params.get("max_step") != FLOOR:
            out["max_step"] = max(float(out["max_step"]), floor)  # never below the honest floor
        return out

    def _budget(self, rd: Round) -> int:
        start = int(self.round_start if self.round_start is not None else self.packer.step_count)
        if rd.steps == "max_steps":
            return self.max_steps
        if rd.steps == "rest":
            return max(0, self.max_steps - start)
        if isinstance(rd.steps, str):
            return int(round(budget_share(rd.steps) * self.max_steps))
        return int(rd.steps)

    def _reserve(self, rd: Round) -> int:
        """Steps of the shared budget ``rd`` leaves to the rounds after it (its ``reserve``)."""
        if isinstance(rd.reserve, str):
            return int(round(budget_share(rd.reserve) * self.max_steps))
        return int(rd.reserve)

    def _left(self, rd: Round) -> int:
        pk = self.packer
        left = int(self.round_start) + self._budget(rd) - pk.step_count
        if self.schedule.shared_budget or self.reopened:
            left = min(left, self.max_steps - self._reserve(rd) - pk.step_count)
        return left

    def _begin(self, rd: Round) -> bool:
        """Start round ``self.index``, or skip it (False) as its ``when`` says."""
        pk = self.packer
        skip = ""
        if rd.when == "not_converged" and self.last_converged:
            skip = "the last round converged"
        elif rd.when == "not_accepted" and self.acceptable():
            skip = "accepted"
        elif rd.when == "overlaps_left" and not (self.last_converged and not self.acceptable()):
            skip = "no overlaps left by a converged round"
        elif rd.when == "structure_lost" and ((accepted := self.acceptable()) or not self.structure_lost()):
            skip = "accepted" if accepted else "the structure is within its bands"
        elif (self.schedule.shared_budget or self.reopened) and pk.step_count >= self.max_steps:
            skip = "no steps left"
        elif (self.schedule.shared_budget or self.reopened) and pk.step_count >= self.max_steps - self._reserve(rd):
            skip = f"no steps left before the {self._reserve(rd)} it leaves to the rounds after it"
        elif rd.restart and not self.reopened and (pk.x_walk is None or pk.x_walk.shape != pk.system.x.shape):
            skip = "the random walk's centres were not kept"
        if skip:
            self._log(rd, pk.step_count, "skipped", {}, reason=skip)
            self.index += 1
            self._release_walk()
            return False
        if rd.restart and not self.reopened:  # packing on (reopen) goes on from where the run stopped
            pk.restart_from_walk(self.pad)
            self._release_walk(begun=True)
        params = self._resolve(rd)
        if params:
            pk.set_params(**params)
            self.applied.update(params)
        pk.converged = False
        self.round_start = pk.step_count
        self.round_params = params
        self._set_target(rd)
        for ob in self.observers:
            ob.round_started(self, self.index, rd)
        return True

    def _set_target(self, rd: Round) -> None:
        if rd.stop == "overlap":
            t = rd.target if rd.target is not None else 0.5 * float(self.packer.config.packing.max_overlap)
            s = self.packer.system
            self._target = float(t) * (float(s.r.min()) - self.pad) if s.n_balls else 0.0
        else:
            self._target = math.nan

    def _set_ramps(self, rd: Round) -> None:
        pk = self.packer
        t = pk.step_count - int(self.round_start)
        budget = self._budget(rd)
        change = {}
        for k, rp in self._ramps.items():
            n = rp.length(budget)
            if (t % rp.period(budget) == 0 and t < n) or t == n:  # then held at its end value
                v = rp.value(t, budget, self.base[k])
                if v != pk.config.get(f"packing.{k}"):
                    change[k] = v
        if change:
            pk.set_params(**change)
            self.applied.update(change)

    @staticmethod
    def _stall_due(rd: Round, in_round: int) -> bool:
        """Whether the stall rule is looked at after ``in_round`` steps of the round."""
        if rd.stop == "overlap":
            return in_round >= 2 * OVERLAP_STALL_WINDOW and in_round % OVERLAP_STALL_WINDOW == 0
        return in_round >= STALL_FIRST and (in_round - STALL_FIRST) % STALL_EVERY == 0

    def _stalled(self, rd: Round) -> bool:
        pk = self.packer
        h = pk.history
        a = len(h.step) - (pk.step_count - int(self.round_start))
        if rd.stop == "overlap":
            return overlap_stalled(np.asarray(h.max_overlap[a:], dtype=np.float64))
        if pk.config.packing.stop_on == "net":
            values = np.asarray(h.total[a:], dtype=np.float64)
        else:
            values = np.asarray(h.repulsion[a:], dtype=np.float64) + np.asarray(h.recover[a:], dtype=np.float64)
        # stalled at STALL_CHECKS checks in a row (the earlier ones recomputed from the history: nothing to save)
        floors = []
        for j in range(STALL_CHECKS):
            k = values.shape[0] - j * STALL_EVERY
            hit, floor = stalled(values[:k], pk.stop_limit()) if k >= STALL_FIRST else (False, math.nan)
            if not hit:
                break
            floors.append(floor)
        if len(floors) == STALL_CHECKS:
            self._stall_floor = floors[0]
            return True
        if rd.stall_overlap:
            ov = np.asarray(h.max_overlap[a:], dtype=np.float64)
            # only while the overlap is at least ``stall_overlap_above`` acceptance limits (0: always)
            above = ov.shape[0] >= rd.stall_overlap and (
                ov[-rd.stall_overlap:].min() >= rd.stall_overlap_above * self.acceptance_limit())
            if above and overlap_stalled(ov, rd.stall_overlap):
                self._stall_floor = math.nan  # stalled by the largest overlap (``stall_overlap``), not the force's
                return True
        return False

    def _end_round(self, outcome: str) -> None:
        rd = self.rounds[self.index]
        start = int(self.round_start)
        extra = {}
        if outcome == "stalled":
            extra["force_floor"] = float(getattr(self, "_stall_floor", math.nan))
        self._log(rd, start, outcome, self.round_params, **extra)
        self.last_converged = outcome == "converged"
        self.index += 1
        self._release_walk()
        self.round_start = None
        self.round_params = {}
        self._ramps = {}
        for ob in self.observers:
            ob.round_ended(self, self.log[-1])

    def _release_walk(self, begun: bool = False) -> None:
        """Drop the walk's centres once no round still to begin (after the current one, if ``begun``) can start
        from them: memory, and the state files."""
        ahead = self.rounds[self.index + 1 if begun else self.index:]
        if self.packer.x_walk is not None and not any(rd.restart for rd in ahead):
            self.packer.x_walk = None

    def _log(self, rd: Round, start: int, outcome: str, params: dict, **extra: Any) -> None:
        pk = self.packer
        h = pk.history
        # the round's last step, from the history (the same values as pk.last, which a resumed packer lacks)
        last = len(h) and pk.step_count > start and h.step[-1] == pk.step_count
        entry = {"name": rd.name, "index": self.index, "start": start, "steps": pk.step_count - start,
                 "outcome": outcome, "params": {k: v for k, v in params.items()}}
        if outcome != "skipped" and pk.system.n_balls and not pk.failed:
            rmin = float(pk.system.r.min())
            entry["max_overlap"] = float(pk.overlap_now()[0]) / rmin  # of the configuration it ended with
            entry["total"] = h.total[-1] if last else None
            entry["repulsion"] = h.repulsion[-1] if last else None
            entry["recover"] = h.recover[-1] if last else None
        entry.update(extra)
        self.log.append(entry)

    def _fail(self) -> None:
        if self.round_start is not None:
            self._log(self.rounds[self.index], int(self.round_start), "numerical_error", self.round_params)
            self.round_start = None
        self._conclude(Status.NUMERICAL_ERROR)

    def _conclude(self, status: Status) -> None:
        pk = self.packer
        self.status = status
        self._unpad()
        recs = pk.history.records
        if not recs or recs[-1]["step"] != pk.step_count or pk.end_step_done:
            pk.record_estimators()
        for ob in self.observers:
            ob.finished(self, status)

    # ------------------------------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """The runner's position, JSON values only (saved with the state)."""
        return {"version": RUNNER_STATE_VERSION, "schedule": self.schedule.to_toml(), "index": self.index,
                "round_start": self.round_start, "round_params": _jsonable(self.round_params),
                "applied": _jsonable(self.applied), "base": _jsonable(self.base), "log": _jsonable(self.log),
                "last_converged": self.last_converged, "status": str(self.status), "reopened": self.reopened,
                "pad": self.pad}

    def _restore(self, d: dict) -> None:
        try:
            self.index = int(d["index"])
            rs = d["round_start"]
            self.round_start = None if rs is None else int(rs)
            self.round_params = dict(d.get("round_params") or {})
            self.applied = dict(d.get("applied") or {})
            self.base = dict(d["base"])
            self.log = list(d.get("log") or [])
            lc = d.get("last_converged")
            self.last_converged = None if lc is None else bool(lc)
            self.status = Status(d.get("status", "running"))
            self.reopened = bool(d.get("reopened", False))
            self.pad = float(d.get("pad", 0.0))  # the saved radii carry it
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError("runner", None, f"corrupt runner state in the state file ({e})") from None
        if not 0 <= self.index <= len(self.rounds):
            raise ConfigError("runner", self.index, "corrupt runner state: no such round")
        # the keys the schedule set, as they were when saved (a resumed folder's config.toml has the run's own
        # values; its packing.max_steps counts, so that a run can be resumed with more steps)
        if self.applied:
            self.packer.set_params(**self.applied)
        if self.round_start is not None and self.index < len(self.rounds):
            rd = self.rounds[self.index]
            self._ramps = {k: v for k, v in rd.params.items() if isinstance(v, Ramp)}
            self._set_target(rd)

    def save(self, path: str) -> None:
        """Write the packer's state and the runner's position (an exact resume with :meth:`load`)."""
        self.packer.save(str(path), meta={"status": str(self.status), "runner": self.state_dict()})

    @classmethod
    def load(cls, path: str, config: Any = None, observers: Iterable[Observer] = (), *,
             auto_finish: bool = True) -> Runner:
        """Resume from a state written by :meth:`save` (or by a plain ``Packer.save``: from its step on).

        ``config`` replaces the state's own configuration (a resumed folder's ``config.toml``); its schedule
        must be the one the state was packed with.
        """
        pk = Packer.load(str(path), config)
        meta = pk.loaded_meta
        st = meta.get("runner") if isinstance(meta, dict) else None
        if not isinstance(st, dict):
            r = cls(pk, observers=observers, auto_finish=auto_finish)
            status = meta.get("status") if isinstance(meta, dict) else None
            if status in ("converged", "not_converged", "overlap_too_large", "numerical_error", "random_walk"):
                r.status = Status(status)
            return r
        sched = get_schedule(st.get("schedule")) if isinstance(st.get("schedule"), dict) else schedule_of(pk.config)
        if config is not None:
            want = schedule_of(pk.config)
            if want.to_toml() != sched.to_toml():
                raise ConfigError("resume", str(path),
                                  f"the configuration names schedule {want.name!r} but the checkpoint was packed "
                                  f"with {sched.name!r}; put packing.schedule back, or start a new run")
        return cls(pk, sched, observers, auto_finish=auto_finish, _state=st)


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def run(packer: Packer, schedule: Schedule | str | dict | None = None, observers: Iterable[Observer] = (),
        should_stop: Callable[[], bool] | None = None) -> Runner:
    """Run ``packer`` through ``schedule`` to its end; returns the :class:`Runner` (``.status``, ``.log``)."""
    r = Runner(packer, schedule, observers)
    t0 = time.perf_counter()
    r.run(should_stop)
    r.wall_seconds = time.perf_counter() - t0
    return r
