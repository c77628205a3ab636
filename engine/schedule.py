"""Packing schedules (SPEC 3.8): sequences of rounds of packing parameters, each with a budget and a stop.

A :class:`Schedule` is data: a name, optional ``overrides`` (packing keys set for the whole run, such as
``related_path = 3``) and a tuple of :class:`Round` s. :mod:`engine.runner` runs it on a packer; the
acceptance test and the end step follow the last round. HOOMD-blue's ``hoomd.variant`` is the model for the
parameter values that change over a round (:class:`Ramp`).

A round
    ``params``
        packing keys set when the round starts. A value is a plain value (checked like the config key), or
        ``Scale(f)`` (``{scale = f}`` in TOML): f times the run's own value of that key (the configuration
        with the schedule's overrides; held within the key's range, so three times a rho of 0.5 is 1), or
        ``Ramp(a, b)`` (``{ramp = [a, b]}``, optional ``steps``,
        ``every`` and ``relative = true`` for factors of the run's value): linear from a to b over the
        round's budget or ``steps``, then held, or ``"floor"`` for ``max_step``: the honest floor (below).
    ``steps``
        the step budget: a number, ``"max_steps"`` (``packing.max_steps`` steps), ``"P%"`` (that share of
        ``packing.max_steps``) or ``"rest"`` (what ``packing.max_steps`` leaves). With ``shared_budget`` the
        rounds together never run more than ``packing.max_steps`` steps.
    ``stop``
        ``"net"``: the paper's criterion (``packing.stop_on`` against ``stop_factor * s_W * n``, SPEC 3.6);
        ``"overlap"``: the largest overlap of the current configuration is below ``target * r_min``
        (``target`` defaults to half of ``packing.max_overlap``): a stop that does not depend on the window
        size or the radius scale; ``"steps"``: the whole budget.
    ``stall``
        also end the round (outcome ``stalled``) when its stop will not be met: the paper's criterion
        (:func:`stalled`), or the largest overlap no longer falls (:func:`overlap_stalled`).
    ``stall_overlap``
        for a ``net`` round with ``stall``: a number of steps ``w`` > 0. The round is also stalled when the
        largest overlap's minimum over its last ``w`` steps is not below 0.9 of its minimum over the ``w``
        before (:func:`overlap_stalled`), looked at when the paper's rule is.
    ``stall_overlap_above``
        with ``stall_overlap``: a number ``f`` >= 0. The overlap rule ends the round only while that minimum
        over the last ``w`` steps is at least ``f`` acceptance limits (``max_overlap * r_min``); 0 (the
        default) leaves it unconditional. A configuration below the limit may still be accepted by the round's
        own stop, so with ``f = 1`` the rule never ends a round the acceptance test would pass.
    ``min_steps``
        steps run before the stop is looked at.
    ``when``
        ``"always"``; ``"not_converged"``: only if the last round that ran did not meet its stop;
        ``"not_accepted"``: only if the configuration would not pass the acceptance test now (the last round
        that ran did not meet its stop, or the largest overlap is at least ``max_overlap * r_min``);
        ``"overlaps_left"``: only if the last round that ran met its stop with the largest overlap at least
        ``max_overlap * r_min`` (the paper's criterion met with overlaps left); ``"structure_lost"``: only if the
        configuration would not pass the acceptance test now and its kappa1-hat or kappa2-hat is below its
        band against the random walk (``engine.bands.BAND_KAPPA1``, ``BAND_KAPPA2``), or its beta-hat is
        outside its band (``engine.bands.orientation_lost``).
    ``restart``
        start the round from the random walk again (centres and radii as generated; the steps run so far
        still count against the budget). The runner keeps the walk's centres for it.
    ``reserve``
        with ``shared_budget``: steps of ``packing.max_steps`` the round leaves to the rounds after it, a number
        or ``"P%"`` of ``packing.max_steps``. The round ends (``budget``) when only those are left, and is
        skipped when no more are left when it would start.

The *honest floor* of ``max_step`` is ``2 L / (N r_min)`` (``L`` the stop limit, ``N`` the ball count):
below it, the summed capped displacements of all balls are under the stop limit whatever the forces, so
the net criterion would be met trivially. A round that stops on ``net`` never sets ``max_step`` below it.

The named schedules are :data:`SCHEDULES`; ``auto`` is the default (``packing.schedule``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from engine.errors import ConfigError

__all__ = ["FLOOR", "Ramp", "Round", "Scale", "Schedule", "SCHEDULES", "DEFAULT_SCHEDULE", "check_schedule",
           "get_schedule", "schedule_of", "check_round_values", "scaled", "within_range", "stalled", "overlap_stalled",
           "STALL_FIRST", "STALL_EVERY", "STALL_MARGIN", "STALL_CHECKS", "PAPER_OVERLAP_STALL"]

FLOOR = "floor"
STOPS = ("net", "overlap", "steps")
WHENS = ("always", "not_converged", "not_accepted", "overlaps_left", "structure_lost")
BUDGET_WORDS = ("max_steps", "rest")
DEFAULT_SCHEDULE = "auto"
# keys a round may not set: they belong to the run, not to a round
NOT_ROUND_KEYS = ("schedule", "max_steps")

# the stall rule of a round with ``stall = true`` that stops on ``net`` (:func:`stalled`)
STALL_FIRST = 1000  # looked at first after this many steps of the round
STALL_EVERY = 500  # and then every this many steps
STALL_MARGIN = 1.2  # stalled when the extrapolated floor of the force is above this many stop limits ...
STALL_CHECKS = 2  # ... at this many checks in a row
# ... and of one that stops on ``overlap`` (:func:`overlap_stalled`)
OVERLAP_STALL_WINDOW = 100  # the largest overlap's best over the last this many steps
OVERLAP_STALL_GAIN = 0.9  # must be below this fraction of its best over the window before
# auto's push round: its ramp of the recover weight starts at this factor of the run's rho (docs/schedules.md)
PUSH_FROM = 1.0
# auto's continue and push rounds: the springs' friction break points, as this factor of the run's (the paper's
# [0.05, 0.10] becomes [0.01, 0.02]): edges more than 1 % off their walk length are pulled back, where the paper's
# dead band lets the repulsion press the chains by up to 5 % (docs/schedules.md, section 3, "The springs after the
# paper's round")
LATER_SPRING_FRICTION = 0.2
# auto's restart round: the collective translation's gain and the factor of the run's rho
RESTART_GAIN = 16.0
RESTART_RHO = 3.0
RESTART_STEP = 0.3  # ... and of its F_max (smaller steps kink the stiff joints less)
RESTART_OVERLAP_STALL = 250  # ... and it ends once its largest overlap stops falling over this many steps
# auto's paper round: also stalled once its largest overlap stops falling over this many steps while above the
# acceptance limit (docs/schedules.md, section 3, "The paper's round where its overlap stops falling")
PAPER_OVERLAP_STALL = 1000
#: ... and its budget: a share of ``max_steps``, and the steps it leaves to the rounds after it, which resolve the
#: overlaps it leaves (a restart whose force hovered just above the stop limit once ran to the end of the budget)
RESTART_BUDGET = "25%"
RESTART_RESERVE = "10%"


@dataclass(frozen=True)
class Scale:
    """A value that is ``factor`` times the run's own value of the key (the config with the overrides); each of
    the two for a pair key (``spring_friction``, ...)."""

    factor: float

    def to_toml(self) -> dict:
        return {"scale": self.factor}


@dataclass(frozen=True)
class Ramp:
    """A value going linearly from ``start`` to ``end`` (``hoomd.variant.Ramp``), then held at ``end``.

    ``steps``: the length of the ramp (0: the round's budget). ``relative``: ``start`` and ``end`` are factors
    of the run's own value of the key (as :class:`Scale`). The value is set again every ``every`` steps (0:
    every 1 % of the ramp, at least every step).
    """

    start: float
    end: float
    every: int = 0
    steps: int = 0
    relative: bool = False

    def length(self, budget: int) -> int:
        return int(self.steps) if self.steps > 0 else max(0, int(budget))

    def value(self, t: int, budget: int, base: float = 1.0) -> float:
        """The value ``t`` steps into a round of ``budget`` steps (``base``: the run's value, if relative)."""
        n = self.length(budget)
        f = 1.0 if n <= 0 else min(1.0, max(0.0, t / n))
        v = float(self.start + (self.end - self.start) * f)
        return v * float(base) if self.relative else v

    def period(self, budget: int) -> int:
        return int(self.every) if self.every > 0 else max(1, self.length(budget) // 100)

    def to_toml(self) -> dict:
        d: dict = {"ramp": [self.start, self.end]}
        if self.every:
            d["every"] = int(self.every)
        if self.steps:
            d["steps"] = int(self.steps)
        if self.relative:
            d["relative"] = True
        return d


@dataclass(frozen=True)
class Round:
    """One round of a schedule (see the module docstring)."""

    name: str
    steps: int | str = "max_steps"
    params: Mapping[str, Any] = field(default_factory=dict)
    stop: str = "net"
    target: float | None = None
    stall: bool = False
    min_steps: int = 0
    when: str = "always"
    restart: bool = False
    reserve: int | str = 0
    stall_overlap: int = 0
    stall_overlap_above: float = 0.0

    def to_toml(self) -> dict:
        d: dict = {"name": self.name, "steps": self.steps, "stop": self.stop}
        if self.restart:
            d["restart"] = True
        if self.reserve:
            d["reserve"] = self.reserve
        if self.stall_overlap:
            d["stall_overlap"] = int(self.stall_overlap)
        if self.stall_overlap_above:
            d["stall_overlap_above"] = float(self.stall_overlap_above)
        if self.target is not None:
            d["target"] = self.target
        if self.stall:
            d["stall"] = True
        if self.min_steps:
            d["min_steps"] = int(self.min_steps)
        if self.when != "always":
            d["when"] = self.when
        for k, v in self.params.items():
            d[k] = v.to_toml() if isinstance(v, (Scale, Ramp)) else v
        return d


@dataclass(frozen=True)
class Schedule:
    """A named sequence of rounds; ``overrides`` are packing keys set for the whole run."""

    name: str
    rounds: tuple[Round, ...]
    title: str = ""
    overrides: Mapping[str, Any] = field(default_factory=dict)
    shared_budget: bool = False

    def to_toml(self) -> dict:
        """The schedule as a TOML table (what ``packing.schedule`` holds for a schedule of one's own)."""
        d: dict = {"name": self.name}
        if self.title:
            d["title"] = self.title
        if self.shared_budget:
            d["shared_budget"] = True
        if self.overrides:
            d["overrides"] = dict(self.overrides)
        d["rounds"] = [r.to_toml() for r in self.rounds]
        return d

    def describe(self) -> dict:
        """For ``report.json``: the name, the title and the rounds as TOML values."""
        return {"name": self.name, "title": self.title, "overrides": dict(self.overrides),
                "shared_budget": self.shared_budget, "rounds": [r.to_toml() for r in self.rounds]}


# ---------------------------------------------------------------------------------------------- named schedules

_RP3 = {"related_path": 3}
_ANNEAL = (Round("anneal 0.03", 1000, {"max_step": 0.03}, when="not_converged"),
           Round("anneal 0.01", 1000, {"max_step": 0.01}, when="not_converged"),
           Round("anneal 0.005", 1000, {"max_step": 0.005}, when="not_converged"),
           Round("anneal floor", 3000, {"max_step": FLOOR}, when="not_converged"))
_FAST = (Round("anneal 0.03", 200, {"max_step": 0.03}, when="not_converged"),
         Round("anneal 0.01", 200, {"max_step": 0.01}, when="not_converged"),
         Round("anneal 0.003", 200, {"max_step": 0.003}, when="not_converged"),
         Round("anneal floor", 3000, {"max_step": FLOOR}, when="not_converged"))
_BENDING = (Round("recover rho=1", 5000, {"rho": 1.0, "max_step": 0.05}),
            Round("relax rho=0.2", 3000, {"rho": 0.2, "max_step": 0.02}, min_steps=500),
            Round("relax rho=0.2, floor", 2000, {"rho": 0.2, "max_step": FLOOR}, when="not_converged"))
_ORIENT = {"orientation_force": 0.3, "orientation_friction_deg": [0.5, 2.0], "orientation_mode": "polar",
           "translation_gain": 8.0}


def _gentle_rounds() -> tuple[Round, ...]:
    """Softshell 0.6, 0.62, ..., 0.98 for up to 200 steps each (a level ends early when it converges)."""
    out = []
    sv = 0.6
    while sv < 1.0 - 1e-9:
        v = round(sv, 6)
        out.append(Round(f"grow softshell {v:g}", 200, {"softshell": v}))
        sv += 0.02
    out.append(Round("main", "max_steps", {"softshell": 1.0}))
    return tuple(out)


# auto (docs/schedules.md): the paper's round, with the stall rule and at most 80 % of max_steps, so that the later
# rounds have steps left where the force settles just above the stop limit. Where the paper's criterion was met
# with overlaps left (it scales with the window, not with the radii: short fibers in a large window meet it early),
# the same forces go on until the overlap is below half the acceptance limit or stops falling, with the springs'
# break points scaled by LATER_SPRING_FRICTION (and so in the rounds after it). Then, where the
# configuration is still not accepted, a push: the weight of the recover forces falls from the run's rho to 0 over
# 100 steps, so the repulsion wins where the two balance with overlaps left (the paper's Fig. 4a); it ends as soon
# as the largest overlap is below half the acceptance limit (on the realistic suite after 14-83 steps, keeping the
# shape the paper's round restored; from a tenth of the run's rho it ended after 2-12 steps with 0.01-0.09 less
# kappa2-hat). Where balls still rock between neighbours, settle shrinks the cap.
# Where the paper's round is not accepted and has bent the fibers beyond the structure bands (stiff or short fibers:
# its first steps kink joints whose walk angles are a few degrees) or turned them out of their orientation band,
# restart starts again from the random walk with the collective translation (a pushed fiber moves away as a whole)
# and three times the recover weight, before the same continue, push and settle, within a quarter of the budget
# (docs/schedules.md has the runs that chose the gain, the weight and the budget).
_RESTART = Round("restart", RESTART_BUDGET, {"translation_gain": RESTART_GAIN, "rho": Scale(RESTART_RHO),
                                              "max_step": Scale(RESTART_STEP)}, stall=True,
                 when="structure_lost", restart=True, reserve=RESTART_RESERVE, stall_overlap=RESTART_OVERLAP_STALL)
_LATER_SPRINGS = {"spring_friction": Scale(LATER_SPRING_FRICTION)}  # set by continue, and by push where it is skipped
_AUTO = (Round("paper", "80%", stall=True, stall_overlap=PAPER_OVERLAP_STALL, stall_overlap_above=1.0),
         _RESTART,
         Round("continue", "rest", _LATER_SPRINGS, stop="overlap", stall=True, when="overlaps_left"),
         Round("push", 300, {"rho": Ramp(PUSH_FROM, 0.0, steps=100, relative=True), **_LATER_SPRINGS}, stop="overlap",
               when="not_accepted"),
         Round("settle", "rest", {"rho": 0.0, "max_step": Ramp(1.0, 0.1, steps=200, relative=True)}, stop="overlap",
               when="not_accepted"))

# keep (docs/schedules.md, "keep"): auto with its restart wherever the paper's round is not accepted, not only where
# the structure is already outside its bands: from the walk, with the collective translation, the fibers keep more
# of their shape than the push that resolves the paper's overlaps leaves them (kappa1-hat 0.36 -> 0.66 and kappa2-hat
# 0.82 -> 1.10 on the suite's per-fiber-gamma), at the cost of the restart's steps. Runs the paper's round accepts
# are the same as under auto and paper.
_KEEP = tuple(replace(r, when="not_accepted") if r is _RESTART else r for r in _AUTO)

SCHEDULES: dict[str, Schedule] = {s.name: s for s in (
    Schedule("auto", _AUTO, "the paper's scheme; where it leaves overlaps or stalls, pushes that resolve them",
             shared_budget=True),
    Schedule("paper", (Round("paper", "max_steps"),), "the paper's scheme alone (SPEC 3.6)"),
    Schedule("keep", _KEEP, "auto, packing again from the walk wherever the paper's round is not accepted: "
             "more of the walk's shape, more steps", shared_budget=True),
    Schedule("gentle", _gentle_rounds(), "gentle start: softshell 0.6 -> 1, then the paper's scheme"),
    Schedule("rp3", (Round("main", "max_steps"),), "related_path = 3", _RP3),
    Schedule("bending", (Round("main", "max_steps"),) + _BENDING, "related_path = 3 + recover rounds", _RP3),
    Schedule("orient", (Round("main", "max_steps"),),
             "related_path = 3 + polar orientation force 0.3 + translation 8", {**_RP3, **_ORIENT}),
    Schedule("anneal", (Round("main", 3000),) + _ANNEAL, "SPEC forces + F_max anneal"),
    Schedule("dense", (Round("main", 3000),) + _ANNEAL, "related_path = 3 + F_max anneal", _RP3),
    Schedule("fast", (Round("main", 1000),) + _FAST, "related_path = 3 + quick F_max anneal", _RP3),
)}


# ------------------------------------------------------------------------------------------------- the stall rule


def stalled(values: np.ndarray, limit: float, margin: float = STALL_MARGIN) -> tuple[bool, float]:
    """Whether the stop value of a round will not reach ``limit``: the extrapolated floor is above it.

    ``values`` are the round's stop values so far (one per step: the total force, or the sum of the strengths
    with ``stop_on = "strengths"``). With ``m`` their running minimum and ``k`` steps done, the decreases
    ``d1 = m(k/4) - m(k/2)`` and ``d2 = m(k/2) - m(k)`` over two doublings of the run give the floor that
    the same slowing-down leads to (Aitken's extrapolation: ``m(k) - d2^2 / (d1 - d2)``; ``m(k)`` when the
    minimum did not fall at all). A run whose decrease does not slow down (``d2 >= d1``) is never stalled.
    The rule only compares the force with itself and with the limit, so it is free of the window's and the
    radii's scale.

    Returns
    -------
    (bool, float)
        Whether it is stalled, and the extrapolated floor (in units of ``limit``).
    """
    v = np.asarray(values, dtype=np.float64)
    k = v.shape[0]
    if k < 4 or not limit > 0.0:
        return False, math.nan
    m = np.minimum.accumulate(v)
    m1, m2, m3 = float(m[k // 4 - 1]), float(m[k // 2 - 1]), float(m[k - 1])
    d1, d2 = m1 - m2, m2 - m3
    if not (math.isfinite(m1) and math.isfinite(m3)):
        return False, math.nan
    if d2 <= 0.0:
        floor = m3
    elif d2 >= d1:
        return False, math.nan
    else:
        floor = m3 - d2 * d2 / (d1 - d2)
    return floor > margin * limit, floor / limit


def overlap_stalled(values: np.ndarray, window: int = OVERLAP_STALL_WINDOW,
                    gain: float = OVERLAP_STALL_GAIN) -> bool:
    """Whether the largest overlap stopped falling: its smallest value over the last ``window`` steps is not
    below ``gain`` times its smallest over the ``window`` steps before (``values``: the round's per-step largest
    overlaps). Relative, so free of the radius scale and of the window."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape[0] < 2 * window:
        return False
    last, before = float(v[-window:].min()), float(v[-2 * window:-window].min())
    return not last < gain * before


# ------------------------------------------------------------------------------------- a round's values


def within_range(key: str, value: float) -> float:
    """A scaled value held within the closed bounds of ``packing.<key>`` (three times a run's rho of 0.5 is 1)."""
    from engine.config import FIELDS

    f = FIELDS.get(f"packing.{key}")
    if f is None:
        return value
    if f.hi is not None and not f.hi_open:
        value = min(value, f.hi)
    if f.lo is not None and not f.lo_open:
        value = max(value, f.lo)
    return value


def scaled(key: str, base: Any, factor: float) -> Any:
    """``{scale = factor}`` of the run's value ``base`` of ``packing.<key>``: each of the two of a pair, a whole
    number for an integer key, held within the key's closed bounds (:func:`within_range`)."""
    if isinstance(base, (list, tuple)):
        return [float(within_range(key, float(b) * factor)) for b in base]
    val = within_range(key, base * factor)
    return int(round(val)) if isinstance(base, int) and not isinstance(base, bool) else float(val)


def check_round_values(d: dict, schedule: Schedule | None = None) -> None:
    """Check, before any step, every packing value a schedule table of one's own sets in its run.

    A round's ``{scale = f}`` and ramps are checked where the run will meet them: each round's values at its
    start (the rounds before it still in effect), and each ramp's end, with the schedule's overrides, against
    the configuration's own checks (ranges and cross checks such as the window against ``softshell``). A
    named schedule is built within range and not checked here. The run's start does it
    (:class:`engine.runner.Runner`, and ``pack``'s config loading before the random walk), not every
    validation of a configuration: a packer's configuration in the middle of a run holds the values its rounds
    set, which are not the run's own values the scales apply to.

    Parameters
    ----------
    d : dict
        The run's configuration, validated and normalized (``Config.to_dict()``): its packing values are the
        run's own.
    schedule : Schedule, optional
        The schedule the run goes through (default: the one ``d`` names).

    Raises
    ------
    ConfigError
        Naming the round's key (``packing.schedule.rounds[1].softshell``), the value it gives in this run and
        the reason.
    """
    from engine.config import validate

    if schedule is None:
        spec = d["packing"]["schedule"]
        if isinstance(spec, str):
            return
        schedule = parse_schedule(spec)
    if SCHEDULES.get(schedule.name) is schedule:
        return
    sched = schedule
    base = {**d["packing"], **dict(sched.overrides)}
    current = dict(base)
    for i, rd in enumerate(sched.rounds):
        start: dict[str, Any] = {}
        ends: list[tuple[str, Any]] = []
        for k, v in rd.params.items():
            if isinstance(v, Scale):
                start[k] = scaled(k, base[k], v.factor)
            elif isinstance(v, Ramp):
                start[k] = v.value(0, 1, base[k])
                ends.append((k, v.value(1, 1, base[k])))
            elif v != FLOOR:
                start[k] = v
        current.update(start)
        for end in [None, *ends]:
            trial = dict(current)
            if end is not None:
                trial[end[0]] = end[1]
            dd = {**d, "packing": {**trial, "schedule": "paper"}}
            try:
                validate(dd)
            except ConfigError as e:
                k = e.key[len("packing."):] if e.key.startswith("packing.") else e.key
                where = f"packing.schedule.rounds[{i}]"
                mine = [end[0]] if end is not None else list(start)
                sets = ", ".join(f"{m} = {_show(trial[m])}" for m in mine)
                when = "at the end of its ramp" if end is not None else "in this run"
                p = rd.params.get(k)
                raise ConfigError(f"{where}.{k}" if k in rd.params else where,
                                  p.to_toml() if isinstance(p, (Scale, Ramp)) else p,
                                  f"round {rd.name!r} sets {sets} {when}, and then {e.key}: {e.reason}") from None


def _show(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_show(x) for x in v) + "]"
    return repr(v)


# --------------------------------------------------------------------------------------------- parsing, checking


def _round_key(where: str, k: str) -> str:
    return f"{where}.{k}"


def budget_share(steps: str) -> float | None:
    """The share of ``packing.max_steps`` of a budget ``"P%"`` (0 < P <= 100), else None."""
    if not isinstance(steps, str) or not steps.endswith("%"):
        return None
    try:
        p = float(steps[:-1])
    except ValueError:
        return None
    return p / 100.0 if math.isfinite(p) and 0.0 < p <= 100.0 else None


def _param_value(key: str, where: str, v: Any) -> Any:
    from engine.config import FIELDS, check_key

    fk = f"packing.{key}"
    name = _round_key(where, key)
    if fk not in FIELDS or key in NOT_ROUND_KEYS:
        allowed = ", ".join(f.split(".", 1)[1] for f in FIELDS if f.startswith("packing.")
                            and f.split(".", 1)[1] not in NOT_ROUND_KEYS)
        raise ConfigError(name, v, "unknown key for a round; a round takes name, steps, stop, target, stall, "
                                   f"min_steps, when and the packing keys {allowed}")
    if isinstance(v, (Scale, Ramp)):
        return v
    if isinstance(v, dict):
        kind = FIELDS[fk].kind
        if set(v) == {"scale"}:
            f = v["scale"]
            if kind not in ("float", "int", "pair") or not _is_num(f) or not math.isfinite(f) or f < 0:
                raise ConfigError(name + ".scale", f, "must be a finite number >= 0, for a number or pair key")
            return Scale(float(f))
        if "ramp" in v and set(v) <= {"ramp", "every", "steps", "relative"}:
            ab = v["ramp"]
            if kind != "float" or not isinstance(ab, (list, tuple)) or len(ab) != 2:
                raise ConfigError(name + ".ramp", ab, "must be [start, end] of a number key")
            relative = v.get("relative", False)
            if not isinstance(relative, bool):
                raise ConfigError(name + ".relative", relative, "must be true or false")
            if relative:
                for c in ab:
                    if not _is_num(c) or not math.isfinite(c) or c < 0:
                        raise ConfigError(name + ".ramp", ab, "must be [start, end] factors >= 0 (relative = true)")
                a, b = ab
            else:
                try:
                    a, b = (check_key(fk, c) for c in ab)
                except ConfigError as e:
                    raise ConfigError(name + ".ramp", ab, e.reason) from None
            for sub in ("every", "steps"):
                n = v.get(sub, 0)
                if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= 100_000_000:
                    raise ConfigError(f"{name}.{sub}", n, "must be a whole number in [0, 100000000]")
            return Ramp(float(a), float(b), int(v.get("every", 0)), int(v.get("steps", 0)), relative)
        raise ConfigError(name, v, "must be a value, {scale = f} or {ramp = [start, end]}")
    if v == FLOOR:
        if key != "max_step":
            raise ConfigError(name, v, "'floor' is a value of max_step only")
        return FLOOR
    try:
        return check_key(fk, v)
    except ConfigError as e:
        raise ConfigError(name, v, e.reason) from None


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _parse_round(d: Any, where: str) -> Round:
    if isinstance(d, Round):
        return d
    if not isinstance(d, dict):
        raise ConfigError(where, d, "must be a table {name = ..., steps = ..., ...}")
    name = d.get("name", where.rsplit(".", 1)[-1])
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(_round_key(where, "name"), name, "must be a non-empty string")
    steps = d.get("steps", "max_steps")
    if isinstance(steps, float) and steps.is_integer():
        steps = int(steps)
    if isinstance(steps, str):
        if steps not in BUDGET_WORDS and budget_share(steps) is None:
            raise ConfigError(_round_key(where, "steps"), steps,
                              "must be a whole number >= 1, 'max_steps', 'P%' (a share of max_steps, 0 < P <= 100) "
                              "or 'rest'")
    elif not isinstance(steps, int) or isinstance(steps, bool) or not 1 <= steps <= 100_000_000:
        raise ConfigError(_round_key(where, "steps"), steps, "must be a whole number in [1, 100000000], "
                                                             "'max_steps', 'P%' or 'rest'")
    stop = d.get("stop", "net")
    if stop not in STOPS:
        raise ConfigError(_round_key(where, "stop"), stop, "must be one of " + ", ".join(repr(s) for s in STOPS))
    target = d.get("target")
    if target is not None and (not _is_num(target) or not math.isfinite(target) or not 0 < target <= 10):
        raise ConfigError(_round_key(where, "target"), target, "must be a number in (0, 10] (x r_min)")
    if target is not None and stop != "overlap":
        raise ConfigError(_round_key(where, "target"), target, "is for stop = 'overlap' only")
    stall = d.get("stall", False)
    if not isinstance(stall, bool):
        raise ConfigError(_round_key(where, "stall"), stall, "must be true or false")
    min_steps = d.get("min_steps", 0)
    if not isinstance(min_steps, int) or isinstance(min_steps, bool) or min_steps < 0:
        raise ConfigError(_round_key(where, "min_steps"), min_steps, "must be a whole number >= 0")
    when = d.get("when", "always")
    if when not in WHENS:
        raise ConfigError(_round_key(where, "when"), when, "must be one of " + ", ".join(repr(w) for w in WHENS))
    restart = d.get("restart", False)
    if not isinstance(restart, bool):
        raise ConfigError(_round_key(where, "restart"), restart, "must be true or false")
    reserve = d.get("reserve", 0)
    if isinstance(reserve, float) and reserve.is_integer():
        reserve = int(reserve)
    if isinstance(reserve, str):
        if budget_share(reserve) is None or budget_share(reserve) >= 1.0:
            raise ConfigError(_round_key(where, "reserve"), reserve,
                              "must be a whole number >= 0 or 'P%' (a share of max_steps, 0 < P < 100)")
    elif not isinstance(reserve, int) or isinstance(reserve, bool) or not 0 <= reserve <= 100_000_000:
        raise ConfigError(_round_key(where, "reserve"), reserve, "must be a whole number in [0, 100000000] or 'P%'")
    stall_overlap = d.get("stall_overlap", 0)
    if isinstance(stall_overlap, float) and stall_overlap.is_integer():
        stall_overlap = int(stall_overlap)
    if not isinstance(stall_overlap, int) or isinstance(stall_overlap, bool) or not 0 <= stall_overlap <= 10**7:
        raise ConfigError(_round_key(where, "stall_overlap"), stall_overlap, "must be a whole number in [0, 10000000]")
    if stall_overlap and not (stop == "net" and stall):
        raise ConfigError(_round_key(where, "stall_overlap"), stall_overlap,
                          "is for a round with stop = 'net' and stall = true")
    above = d.get("stall_overlap_above", 0.0)
    if not _is_num(above) or not math.isfinite(above) or not 0.0 <= above <= 100.0:
        raise ConfigError(_round_key(where, "stall_overlap_above"), above, "must be a number in [0, 100] "
                                                                             "(acceptance limits)")
    if above and not stall_overlap:
        raise ConfigError(_round_key(where, "stall_overlap_above"), above, "is for a round with stall_overlap")
    params = {}
    for k, v in d.items():
        if k in ("name", "steps", "stop", "target", "stall", "min_steps", "when", "restart", "reserve",
                 "stall_overlap", "stall_overlap_above"):
            continue
        params[k] = _param_value(k, where, v)
    return Round(name.strip(), steps, params, stop, None if target is None else float(target), stall,
                 int(min_steps), when, restart, reserve, int(stall_overlap), float(above))


def parse_schedule(d: Any, key: str = "packing.schedule") -> Schedule:
    """A schedule from a TOML table (``name``, ``title``, ``shared_budget``, ``overrides``, ``rounds``).

    Raises
    ------
    ConfigError
        Naming the key (``packing.schedule.rounds[1].rho``) and the value.
    """
    if isinstance(d, Schedule):
        return d
    if not isinstance(d, dict):
        raise ConfigError(key, d, "must be a schedule name or a table {name = ..., rounds = [...]}")
    known = {"name", "title", "shared_budget", "overrides", "rounds"}
    for k in d:
        if k not in known:
            raise ConfigError(f"{key}.{k}", d[k], "unknown key; a schedule takes " + ", ".join(sorted(known)))
    name = d.get("name", "custom")
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"{key}.name", name, "must be a non-empty string")
    title = d.get("title", "")
    if not isinstance(title, str):
        raise ConfigError(f"{key}.title", title, "must be a string")
    shared = d.get("shared_budget", False)
    if not isinstance(shared, bool):
        raise ConfigError(f"{key}.shared_budget", shared, "must be true or false")
    over = d.get("overrides", {})
    if not isinstance(over, dict):
        raise ConfigError(f"{key}.overrides", over, "must be a table of packing keys")
    overrides = {}
    for k, v in over.items():
        val = _param_value(k, f"{key}.overrides", v)
        if isinstance(val, (Scale, Ramp)) or val == FLOOR:
            raise ConfigError(f"{key}.overrides.{k}", v, "must be a plain value")
        overrides[k] = val
    rounds = d.get("rounds")
    if not isinstance(rounds, (list, tuple)) or not rounds:
        raise ConfigError(f"{key}.rounds", rounds, "must be a non-empty list of round tables")
    if len(rounds) > 1000:
        raise ConfigError(f"{key}.rounds", f"{len(rounds)} rounds", "must be at most 1000 rounds")
    parsed = tuple(_parse_round(r, f"{key}.rounds[{i}]") for i, r in enumerate(rounds))
    return Schedule(name.strip(), parsed, title, overrides, shared)


def check_schedule(v: Any, key: str = "packing.schedule") -> str | dict:
    """The normalized ``packing.schedule`` value: a known name, or a schedule table (as TOML values)."""
    if isinstance(v, str):
        if v not in SCHEDULES:
            raise ConfigError(key, v, "unknown schedule; one of " + ", ".join(SCHEDULES)
                              + ", or a table {name = ..., rounds = [...]}")
        return v
    return parse_schedule(v, key).to_toml()


def get_schedule(spec: str | dict | Schedule) -> Schedule:
    """A :class:`Schedule` from a name, a TOML table or a schedule."""
    if isinstance(spec, Schedule):
        return spec
    if isinstance(spec, str):
        check_schedule(spec)
        return SCHEDULES[spec]
    return parse_schedule(spec)


def schedule_of(cfg: Any) -> Schedule:
    """The schedule a configuration names (``packing.schedule``)."""
    return get_schedule(cfg.get("packing.schedule"))


def load_schedule_file(path: str) -> dict:
    """The schedule table of a TOML file (``pack --schedule FILE``): the file's top level, or its
    ``[schedule]`` or ``[packing.schedule]`` table.

    Raises
    ------
    ConfigError
        Keyed by the file for an unreadable file, else by the offending key.
    """
    import tomllib
    from pathlib import Path

    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(str(p), None, "schedule file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(str(p), None, f"cannot read the schedule file: {e}") from None
    except (tomllib.TOMLDecodeError, ValueError) as e:
        raise ConfigError(str(p), None, f"invalid TOML: {e}") from None
    if "schedule" in data and isinstance(data["schedule"], dict):
        others, data = [k for k in data if k != "schedule"], data["schedule"]
    elif isinstance(data.get("packing"), dict) and isinstance(data["packing"].get("schedule"), dict):
        others = [k for k in data if k != "packing"] + [f"packing.{k}" for k in data["packing"] if k != "schedule"]
        data = data["packing"]["schedule"]
    else:
        others = []
    if others:  # a whole configuration given as a schedule: its other keys would be dropped without a word
        raise ConfigError(str(p), None, "holds keys besides the schedule (" + ", ".join(others) + "): a schedule "
                          "file gives only the schedule; put the other keys in the configuration (or --set them)")
    return parse_schedule(data, key=str(p)).to_toml()
