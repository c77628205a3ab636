"""Packing protocols: the paper's single round, and opt-in multi-round schedules that drive a ``Packer``.

Every protocol uses the engine's forces unchanged (SPEC 3); the opt-in ones
only change packing parameters between steps through ``Packer.set_params``:

``paper``
    The paper's model with the SPEC defaults: one round of at most
    ``packing.max_steps`` steps, the net stop criterion, acceptance, the shrink
    end step. This is the reproduction.
``gentle``
    Like ``paper`` but the softshell ratio starts at 0.6 and grows by 0.02
    every 200 steps to 1 before the normal round (a gentle start: the first
    steps no longer fold joints into hairpins).
``rp3``
    ``packing.related_path = 3`` (only balls at most 3 chain steps apart may
    overlap; with the chain spacing r/2 those are exactly the pairs that
    overlap in a straight chain). This is our reading of how the paper's code
    counted the "path length"; it reproduces Table I closely (docs/reproduction.md).
``bending``
    ``rp3`` plus second rounds after the main one: a recover-dominated round
    (``rho = 1``, ``F_max = 0.05 r_min``, up to 5000 steps) that straightens
    the joints the contacts had folded, then a relaxation round back at the
    paper's ``rho = 0.2`` (``F_max = 0.02 r_min``, at least 500 and up to
    3000 steps) so that the recover forces no longer press the balls into
    their neighbours, and, only if that did not converge, the same at the
    honest floor of ``F_max`` (2000 steps). Each round stops on the paper's
    net criterion; then acceptance and the shrink end step.
``orient``
    ``rp3`` with the orientation recover force on (SPEC 3.7) in its polar
    mode (``orientation_force = 0.3``, friction (0.5, 2) degrees: the angle
    of each chord to the orientation axis is held, the fiber may turn about
    the axis) and the collective translation (``translation_gain = 8``: a
    fiber pushed at a contact moves away as a whole instead of bending there).
    Holding orientations alone (the paper's future work) makes the fibers bend
    around each other (kappa1-hat 5.7); the translation gives that back.
``anneal``
    SPEC defaults, but after 3000 steps without convergence ``F_max`` is
    lowered in stages (0.03, 0.01, 0.005 r_min, then the honest floor).
``dense``
    ``anneal`` with ``related_path = 3``: the densest accepted packings.
``fast``
    ``related_path = 3``, a main round of 1000 steps, then a quick ``F_max``
    anneal (0.03, 0.01, 0.003 r_min for 200 steps each, then the honest
    floor): the fewest steps to an accepted packing where the paper's scheme
    does not converge (``chi25-iso``: about 1600 steps).

The *honest floor* of ``F_max`` is ``2 L / (N r_min)`` (``L`` the stop limit,
``N`` the ball count): below it, the summed capped displacement of all balls
would be under the stop limit whatever the forces, so the net criterion would
be met trivially. No protocol goes below it.

A run writes the same files as ``fiberstudio pack`` (``config.toml``,
``report.json``, ``history.csv``, optionally ``state.npz``); ``report.json``
gets two more objects: ``protocol`` (the rounds that ran, their steps and
outcome) and ``independent_check`` (:mod:`fiberstudio.reproduce.check`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from engine.config import Config, save_toml
from engine.packer import Packer
from engine.randomwalk import random_walk
from engine.report import build_report, write_history_csv, write_json
from fiberstudio.reproduce.check import check_system

FLOOR = "floor"


@dataclass(frozen=True)
class Round:
    """A packing round: parameters set before it, a step budget, stop on convergence."""

    steps: int
    params: dict = field(default_factory=dict)
    name: str = ""
    min_steps: int = 0  # steps run before the stop criterion is looked at
    only_if_not_converged: bool = False  # skip when the previous round converged


@dataclass(frozen=True)
class Protocol:
    """A packing schedule. ``overrides`` are dotted ``packing.*`` keys (the random walk is unchanged)."""

    name: str
    title: str
    overrides: dict = field(default_factory=dict)
    grow: tuple[float, float, int] | None = None  # (softshell start, increment, steps per level)
    main_steps: int | None = None  # None: packing.max_steps
    anneal: tuple[Round, ...] = ()  # only if the main round did not converge
    rounds: tuple[Round, ...] = ()  # always, after the main round (and the anneal)

    def describe(self) -> dict:
        def rd(r: Round) -> dict:
            return {"name": r.name, "steps": r.steps, "min_steps": r.min_steps,
                    "only_if_not_converged": r.only_if_not_converged, **r.params}

        return {"name": self.name, "title": self.title, "overrides": dict(self.overrides),
                "grow": list(self.grow) if self.grow else None, "main_steps": self.main_steps,
                "anneal": [rd(r) for r in self.anneal], "rounds": [rd(r) for r in self.rounds]}


_ANNEAL = (Round(1000, {"max_step": 0.03}, "anneal 0.03"), Round(1000, {"max_step": 0.01}, "anneal 0.01"),
           Round(1000, {"max_step": 0.005}, "anneal 0.005"), Round(3000, {"max_step": FLOOR}, "anneal floor"))
_BENDING = (Round(5000, {"rho": 1.0, "max_step": 0.05}, "recover rho=1"),
            Round(3000, {"rho": 0.2, "max_step": 0.02}, "relax rho=0.2", min_steps=500),
            Round(2000, {"rho": 0.2, "max_step": FLOOR}, "relax rho=0.2, floor", only_if_not_converged=True))
_RP3 = {"packing.related_path": 3}
_FAST = (Round(200, {"max_step": 0.03}, "anneal 0.03"), Round(200, {"max_step": 0.01}, "anneal 0.01"),
         Round(200, {"max_step": 0.003}, "anneal 0.003"), Round(3000, {"max_step": FLOOR}, "anneal floor"))
_ORIENT = {"packing.orientation_force": 0.3, "packing.orientation_friction_deg": [0.5, 2.0],
           "packing.orientation_mode": "polar", "packing.translation_gain": 8.0}

PROTOCOLS: dict[str, Protocol] = {
    "paper": Protocol("paper", "paper model, SPEC defaults"),
    "gentle": Protocol("gentle", "gentle start: softshell 0.6 -> 1", grow=(0.6, 0.02, 200)),
    "rp3": Protocol("rp3", "related_path = 3", dict(_RP3)),
    "bending": Protocol("bending", "related_path = 3 + recover rounds", dict(_RP3), rounds=_BENDING),
    "orient": Protocol("orient", "related_path = 3 + polar orientation force 0.3 + translation 8",
                       {**_RP3, **_ORIENT}),
    "anneal": Protocol("anneal", "SPEC forces + F_max anneal", main_steps=3000, anneal=_ANNEAL),
    "dense": Protocol("dense", "related_path = 3 + F_max anneal", dict(_RP3), main_steps=3000, anneal=_ANNEAL),
    "fast": Protocol("fast", "related_path = 3 + quick F_max anneal", dict(_RP3), main_steps=1000, anneal=_FAST),
}


def protocol(name: str) -> Protocol:
    from engine.errors import ConfigError

    if name not in PROTOCOLS:
        raise ConfigError("protocol", name, "unknown protocol; one of " + ", ".join(PROTOCOLS))
    return PROTOCOLS[name]


def honest_floor(packer: Packer) -> float:
    """Smallest ``max_step`` (x r_min) at which the net criterion is not met trivially: ``2 L / (N r_min)``."""
    s = packer.system
    return 2.0 * packer.stop_limit() / (s.n_balls * float(s.r.min()))


@dataclass
class RunResult:
    status: str
    report: dict
    packer: Packer
    out: Path | None
    seconds: float  # wall time of walk + packing + end step (no file writing)


def _resolve(packer: Packer, params: dict) -> dict:
    out = dict(params)
    if out.get("max_step") == FLOOR:
        out["max_step"] = float(honest_floor(packer))
    elif "max_step" in out:
        out["max_step"] = max(float(out["max_step"]), honest_floor(packer))
    return out


def _run_round(pk: Packer, steps: int, callback: Callable | None, chunk: int = 50, min_steps: int = 0) -> bool:
    pk.converged = False
    pk.status = "running"
    end = pk.step_count + int(steps)
    if min_steps > 0:
        factor = pk.params["stop_factor"]
        pk.set_params(stop_factor=1e-300)  # run min_steps steps whatever the forces
        pk.run(callback=callback, max_steps=pk.step_count + int(min(min_steps, steps)), chunk=chunk)
        pk.set_params(stop_factor=factor)
        pk.converged = False
        pk.status = "running"
    if pk.step_count < end:
        pk.run(callback=callback, max_steps=end, chunk=chunk)
    return bool(pk.converged)


def run_protocol(cfg: Config, proto: Protocol | str, out: str | Path | None = None, *, record_every: int = 0,
                 on_step: Callable | None = None, keep_state: bool = False, related_checks: tuple[int, ...] = (5,),
                 extra: dict | None = None, chunk: int = 50) -> RunResult:
    """Random walk, packing with ``proto``, acceptance, end step, independent check, report files.

    Parameters
    ----------
    cfg : Config
        The model (window, fibers, orientation, bending, packing defaults).
    proto : Protocol or str
    out : path, optional
        Folder for ``config.toml``, ``report.json``, ``history.csv`` (and ``state.npz`` with ``keep_state``).
    record_every : int
        ``estimators.every`` for the run (0: estimators only at the start and the end).
    on_step : callable, optional
        ``on_step(packer, record)`` every ``chunk`` steps (progress bars, diagnostics).
    related_checks : tuple of int
        Relations for the independent overlap check (the protocol's own one is always added).
    extra : dict, optional
        Stored in ``report.json`` under ``reproduce``.
    """
    proto = protocol(proto) if isinstance(proto, str) else proto
    cfg = cfg.with_values({**proto.overrides, "estimators.every": int(record_every)})
    t0 = time.perf_counter()
    system = random_walk(cfg)
    t_walk = time.perf_counter() - t0
    pk = Packer(system, cfg)
    initial = dict(pk.history.records[0]) if pk.history.records else None
    rounds: list[dict] = []

    def log(name: str, n0: int, conv: bool, params: dict) -> None:
        last = pk.last
        rounds.append({"name": name, "steps": pk.step_count - n0, "converged": conv,
                       "params": {k: v for k, v in params.items()},
                       "total": last.total if last else None, "repulsion": last.repulsion if last else None,
                       "recover": last.recover if last else None, "max_overlap": last.max_overlap if last else None})

    if system.n_balls and cfg.packing.max_steps > 0:
        if proto.grow:
            s0, ds, per = proto.grow
            n0 = pk.step_count
            sv = s0
            while sv < 1.0 - 1e-9:
                pk.set_params(softshell=round(sv, 6))
                _run_round(pk, per, on_step, chunk)
                sv += ds
            pk.set_params(softshell=1.0)
            log(f"grow {s0}->1 by {ds} every {per}", n0, False, {"softshell": [s0, 1.0]})
        n0 = pk.step_count
        main = int(cfg.packing.max_steps if proto.main_steps is None else proto.main_steps)
        conv = _run_round(pk, main, on_step, chunk)
        log("main", n0, conv, {})
        if not conv:
            for rd in proto.anneal:
                params = _resolve(pk, rd.params)
                pk.set_params(**params)
                n0 = pk.step_count
                conv = _run_round(pk, rd.steps, on_step, chunk)
                log(rd.name, n0, conv, params)
                if conv:
                    break
        for rd in proto.rounds:
            if rd.only_if_not_converged and conv:
                continue
            params = _resolve(pk, rd.params)
            pk.set_params(**params)
            n0 = pk.step_count
            conv = _run_round(pk, rd.steps, on_step, chunk, rd.min_steps)
            log(rd.name, n0, conv, params)
        pk.status = "converged" if pk.converged else "not_converged"
        status = pk.finish()
    else:
        pk.status = "random_walk"
        status = pk.finish()
    seconds = time.perf_counter() - t0
    rp = int(cfg.packing.related_path)
    check = check_system(system, tuple(related_checks) + (rp,), float(cfg.packing.softshell))
    report = build_report(pk, initial=initial, seconds=pk.seconds)
    report["wall_seconds"] = seconds
    report["random_walk_seconds"] = t_walk
    report["protocol"] = {**proto.describe(), "rounds_run": rounds, "honest_floor_max_step": honest_floor(pk)
                          if system.n_balls else None}
    report["independent_check"] = check
    if extra:
        report["reproduce"] = extra
    report = _clean(report)
    outp = None
    if out is not None:
        outp = Path(out)
        outp.mkdir(parents=True, exist_ok=True)
        save_toml(cfg, outp / "config.toml")
        write_json(report, outp / "report.json")
        write_history_csv(pk, outp / "history.csv")
        if keep_state:
            pk.save(str(outp / "state.npz"))
    return RunResult(status, report, pk, outp, seconds)


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v
