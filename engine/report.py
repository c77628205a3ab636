"""``report.json`` and ``history.csv`` (SPEC 5)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

from engine import distributions
from engine.bands import BAND_KAPPA1, BAND_KAPPA2, BAND_VOLUME_FRACTION, beta_within, girdle, ratio
from engine.config import Config
from engine.contacts import contact_summary, find_contacts, smallest_gap
from engine.estimators import ESTIMATOR_KEYS, estimate, orientation_tensor
from engine.files import atomic_write
from engine.packer import HISTORY_COLUMNS, RECORD_COLUMNS, Packer
from engine.runner import Runner


def requested(cfg: Config) -> dict:
    """The requested model parameters of a configuration."""
    fib = cfg.fibers
    if fib.volume_fraction is not None:
        vf = float(fib.volume_fraction)
    else:
        # the expected spherocylinder volume pi r^2 l + 4/3 pi r^3 of lengths and radii drawn independently:
        # E[r^2] and E[r^3], not the volume of the mean fiber (which for spread radii is far below it)
        if fib.radius_mode == "per_point":
            # a per_point chain steps r_i / 2: its balls are fewer where they are large (no closed form)
            from engine.randomwalk import expected_point_chain_volume

            vf = float(fib.count) * expected_point_chain_volume(cfg)
        else:
            r2, r3 = distributions.moment(fib.radius, 2), distributions.moment(fib.radius, 3)
            vf = float(fib.count) * (math.pi * r2 * distributions.mean(fib.length) + 4.0 / 3.0 * math.pi * r3)
        box = cfg.window.size
        vf /= box[0] * box[1] * box[2]
    return {
        "volume_fraction": vf,
        "length": distributions.mean(fib.length),
        "radius": distributions.mean(fib.radius),
        "kappa1": float(cfg.bending.kappa1),
        "kappa2": float(cfg.bending.kappa2),
        "beta": None if cfg.orientation.beta is None else float(cfg.orientation.beta),
        "orientation_tensor": requested_tensor(cfg),
    }


DENSEST_PACKING = math.pi / (2.0 * math.sqrt(3.0))  # parallel cylinders in a hexagonal array: 0.9069
UNION_SHARE = 47.0 / 48.0  # of a long chain's spherocylinder, its balls' union (balls r/2 apart)


def beyond_densest_packing(volume_fraction: float | None) -> bool:
    """Whether fibers asked for at this (spherocylinder) volume fraction have a balls' union (about 47/48 of it)
    above the densest packing of parallel cylinders, ``pi / (2 sqrt 3)`` = 90.7 %: no hardcore packing holds it."""
    return volume_fraction is not None and float(volume_fraction) * UNION_SHARE > DENSEST_PACKING


def density_warning(cfg: Config, q: dict | None = None) -> str:
    """A warning for a request no hardcore packing can hold (:func:`beyond_densest_packing`), or empty. The key
    named is the one that asked for it. ``q``: the configuration's :func:`requested`, when the caller has it.
    Quiet: a configuration whose expectation cannot be taken (an extreme distribution) gets no warning from here."""
    import numpy as np

    try:
        with np.errstate(all="ignore"):
            vq = float((q or requested(cfg))["volume_fraction"])
    except (ArithmeticError, ValueError):
        return ""
    if not beyond_densest_packing(vq):
        return ""
    key = "fibers.volume_fraction" if cfg.fibers.volume_fraction is not None else "fibers.count"
    return (f"{key} = {cfg.get(key)} asks for {100.0 * vq:.1f} % of the window, more than any hardcore packing holds "
            f"(the densest, parallel cylinders in a hexagonal array, fills {100.0 * DENSEST_PACKING:.1f} %): "
            "the packing will end with overlaps")


def related_path_floor(softshell: float, max_overlap: float) -> int:
    """The smallest ``packing.related_path`` with which a straight chain of the walk can be accepted as it is.

    A chain steps ``r / 2`` (SPEC 2.3), so balls ``k`` steps apart start at most ``k r / 2`` apart and overlap
    by at least ``(2 s - k / 2) r`` (softshell ``s``). The first pair that repels is ``k = related_path + 1``
    apart; unstretched, it can be accepted only if that least overlap is below ``max_overlap`` (in r_min):
    ``related_path + 1 > 2 (2 s - max_overlap)``.
    """
    return max(0, math.floor(2.0 * (2.0 * float(softshell) - float(max_overlap))))


def related_path_warning(cfg: Config, q: dict | None = None) -> str:
    """A warning for a ``packing.related_path`` below :func:`related_path_floor`, or empty: the balls that repel
    first along a fiber start closer than their contact distance, so the packing can only be accepted once the
    fibers have stretched, by at least ``(2 s - max_overlap) / (k / 2) - 1`` (the run then converges with its
    chains pulled apart, or ends with overlaps). Exact for fibers of one radius (``fixed`` and ``per_fiber``);
    with ``per_point`` radii, for the mean radius. Fibers too short to hold such a pair (from the mean length
    and radius) get no warning."""
    pk = cfg.packing
    rp, s, mo = int(pk.related_path), float(pk.softshell), float(pk.max_overlap)
    need = related_path_floor(s, mo)
    if rp >= need:
        return ""
    try:
        qq = q or requested(cfg)
        balls = math.floor(2.0 * float(qq["length"]) / float(qq["radius"]) + 0.5) + 1  # the walk's count
    except (ArithmeticError, ValueError, TypeError):
        return ""
    k = rp + 1
    if not balls > k:  # no fiber of the mean length holds two balls k steps apart (also NaN)
        return ""
    least = 2.0 * s - 0.5 * k
    stretch = (2.0 * s - mo) / (0.5 * k) - 1.0
    steps = "step" if k == 1 else "steps"
    return (f"packing.related_path = {rp} lets balls {k} {steps} apart along a fiber repel, but a chain steps r/2, "
            f"so they start at most {0.5 * k:g} r apart, overlapping by at least {least:g} r: to be accepted "
            f"(packing.max_overlap = {mo:g} r_min) the fibers must stretch by at least {100.0 * stretch:.0f} %; "
            f"use at least {need} (the default is 5)")


def packing_warning(cfg: Config, q: dict | None = None) -> str:
    """What ``fiberstudio pack``, the GUI's parameter panel and ``fiberstudio.pack`` warn of before packing (empty
    if nothing): a request no hardcore packing holds (:func:`density_warning`) and a ``related_path`` that only
    stretched fibers can be accepted with (:func:`related_path_warning`), joined by ``"; "``. The requested
    figures (:func:`requested`) are taken once, for both."""
    if q is None:
        import numpy as np

        try:
            with np.errstate(all="ignore"):
                q = requested(cfg)
        except (ArithmeticError, ValueError):
            return ""  # an extreme distribution whose expectation cannot be taken: neither can warn
    return "; ".join(w for w in (density_warning(cfg, q), related_path_warning(cfg, q)) if w)


def contact_distance(cfg: Config, system) -> float:
    """``analysis.contact_distance``, or 5 % of the mean radius when it is not set."""
    d = cfg.get("analysis.contact_distance")
    if d is not None:
        return float(d)
    return 0.05 * float(system.r.mean()) if system.n_balls else 0.0


def requested_tensor(cfg: Config) -> list[list[float]]:
    """The orientation tensor a configuration asks for: ``orientation.tensor``, or the beta distribution's."""
    if cfg.orientation.tensor is not None:
        return [list(r) for r in cfg.orientation.tensor]
    from engine.tensor import beta_tensor

    return beta_tensor(float(cfg.orientation.beta), cfg.axis).tolist()



def structure(initial: dict, final: dict, requested: dict, volume_fraction_requested: bool = True) -> dict:
    """How much of the random walk's structure a packing kept: final / initial of kappa1-hat, kappa2-hat and
    beta-hat, the measured volume fraction against the request, and whether each is within its band.

    The volume fraction has a band only when it was asked for (``fibers.volume_fraction``); with a fiber count
    the "requested" figure is the expected spherocylinder volume, which the union of a chain's balls is about
    2 % below by construction (docs/schedules.md).
    """
    k1, k2, be = (ratio(initial, final, k) for k in ("kappa1", "kappa2", "beta"))
    vf, vq = final.get("volume_fraction"), requested.get("volume_fraction")
    dvf = float(vf) - float(vq) if vf is not None and vq is not None else math.nan
    vc = initial.get("volume_fraction_analytic")
    dvc = float(vc) - float(vq) if vc is not None and vq is not None else math.nan
    planar = _planar(requested)
    ok = {"kappa1": k1 >= BAND_KAPPA1 or _unmeasured(initial, "kappa1"),
          "kappa2": k2 >= BAND_KAPPA2 or _unmeasured(initial, "kappa2"),
          "beta": beta_within(be, planar) or _unmeasured(initial, "beta"),
          "volume_fraction": abs(dvf) <= BAND_VOLUME_FRACTION or not volume_fraction_requested}
    return {"kappa1_ratio": k1, "kappa2_ratio": k2, "beta_ratio": be, "volume_fraction_minus_requested": dvf,
            "counted_volume_fraction_minus_requested": dvc, "within": ok, "within_bands": all(ok.values())}


def _unmeasured(walk: dict, key: str) -> bool:
    """Whether the random walk has no value of ``key`` to keep (chains of one step have no joint, so no
    kappa-hat): that band is not judged. A walk's value lost by the packing is judged, and missed."""
    v = walk.get(key)
    return v is None or not math.isfinite(float(v))


def _planar(requested: dict) -> bool:
    """Whether the requested orientation is girdle-like (:func:`engine.bands.girdle`)."""
    return girdle(requested.get("beta"), requested.get("orientation_tensor"))


def _fmt(v: object, scale: float = 1.0, spec: str = ".2f") -> str:
    """A ratio or difference for the structure lines: ``-`` where it is missing or not finite."""
    return "-" if v is None or not math.isfinite(float(v)) else format(scale * float(v), spec)


def structure_line(st: dict) -> str:
    """One line of what a packing kept of its random walk's structure (``pack``'s output, the GUI's panel)."""
    return (f"kept of the walk's structure: kappa1-hat {_fmt(st.get('kappa1_ratio'))}, kappa2-hat "
            f"{_fmt(st.get('kappa2_ratio'))}, beta-hat {_fmt(st.get('beta_ratio'))}; volume fraction "
            f"{_fmt(st.get('volume_fraction_minus_requested'), 100.0, '+.2f')} points from the request")


def run_structure(packer: Packer) -> dict | None:
    """The ``structure`` block (:func:`structure`) of a packer's current configuration against its random walk
    (the history's step-0 record), or None without that record or fibers. The current estimates are the last
    record's when it is of this step (the runner records the final state when a run ends), else measured."""
    recs = packer.history.records
    if not recs or recs[0].get("step") != 0 or not packer.system.n_fibers:
        return None
    cfg = packer.config
    final = recs[-1] if recs[-1].get("step") == packer.step_count else estimate(
        packer.system, cfg.axis, cfg.estimators.voxel_size or None)
    return structure(recs[0], final, requested(cfg), cfg.fibers.volume_fraction is not None)


def packed_again(runner: Runner) -> bool:
    """Whether a round that starts again from the random walk (auto's ``restart``) ran in ``runner``'s run."""
    return any(e["outcome"] != "skipped" and 0 <= int(e.get("index", -1)) < len(runner.rounds)
               and runner.rounds[int(e["index"])].restart for e in runner.log)


def went_on(runner: Runner) -> bool:
    """Whether a round after the schedule's first one ran (under ``auto``: the paper's round was not accepted)."""
    return any(e["outcome"] != "skipped" and int(e.get("index", 0)) > 0 for e in runner.log)


def run_advice(runner: Runner, st: dict, requested: dict) -> str:
    """:func:`structure_advice` for the run of ``runner``: its schedule, and whether it packed again from the walk
    or went on after its first round (``pack``'s note in ``report.json``, the GUI's Finished text)."""
    return structure_advice(st, requested, runner.schedule.name, packed_again(runner), went_on(runner))


def structure_advice(st: dict, requested: dict, schedule: str = "", restarted: bool = False,
                     beyond_first: bool = False) -> str:
    """One line naming what is outside its band and the schedule that keeps it better (empty when all hold);
    a schedule is not named to a run that used it (``schedule``). ``bending`` is not named where the run
    already packed again from the walk (``restarted``): on such runs it kept less (docs/schedules.md, "What
    auto does not fix"); where ``auto`` went on after the paper's round without packing again
    (``beyond_first``), ``keep`` is named, which does."""
    out = [k for k, v in st["within"].items() if not v]
    if not out:
        return ""
    hints = []
    if not st["within"]["beta"] and schedule != "orient":
        hints.append("schedule orient holds planar orientations (the orientation force, SPEC 3.7)" if _planar(requested)
                     else "schedule orient keeps the orientations closer (the orientation force, SPEC 3.7)")
    if not (st["within"]["kappa2"] and st["within"]["kappa1"]):
        if restarted:
            hints.append("packing again from the random walk (the restart round) did not keep it either: dense "
                         "systems of long stiff fibers bend to fit, and schedule bending kept less on such runs")
        elif beyond_first and schedule == "auto":
            hints.append("schedule keep packs again from the random walk where the paper's round is not accepted "
                         "(more steps)")
        elif schedule != "bending":
            hints.append("schedule bending restores the folded joints (recover rounds)")
        rods = _rod_limit_hint(requested)
        if rods:
            hints.append(rods)
    if not st["within"]["volume_fraction"]:
        hints.append(_volume_fraction_hint(st, requested))
    names = {"kappa1": f"kappa1-hat {_fmt(st['kappa1_ratio'])}", "kappa2": f"kappa2-hat {_fmt(st['kappa2_ratio'])}",
             "beta": f"beta-hat {_fmt(st['beta_ratio'])}",
             "volume_fraction": f"volume fraction {_fmt(st['volume_fraction_minus_requested'], 100.0, '+.2f')} points"}
    kept = ", ".join(names[k] for k in out if k != "volume_fraction")
    parts = ([kept + " of the walk's"] if kept else []) + [names[k] for k in out if k == "volume_fraction"]
    text = "outside the structure bands: " + ", ".join(parts)
    return text + ("; " + "; ".join(hints) if hints else "")


ROD_CONTACT_LIMIT = 5.4  # random packings of long rigid rods: phi x aspect ratio about 5.4 (Philipse 1996)


def _rod_limit_hint(requested: dict) -> str:
    """For straight fibers (their walk's persistence, about kappa1 + kappa2 steps, ten times the fiber's steps) at a
    near-isotropic request (0.5 <= beta <= 2) above the random rod packing's ``phi chi`` of about 5.4 (Philipse,
    Langmuir 12, 1127, 1996): no hardcore isotropic packing keeps them straight. Else empty."""
    try:
        phi, length, r = (float(requested[k]) for k in ("volume_fraction", "length", "radius"))
        beta, stiff = requested.get("beta"), float(requested["kappa1"]) + float(requested["kappa2"])
    except (KeyError, TypeError, ValueError):
        return ""
    if beta is None or not 0.5 <= float(beta) <= 2.0 or not (r > 0.0 and length > 0.0):
        return ""
    chi = (2.0 * r + length) / (2.0 * r)
    if phi * chi <= ROD_CONTACT_LIMIT or stiff < 10.0 * (2.0 * length / r):  # tangents 0.9 correlated end to end
        return ""
    return (f"straight fibers pack at random only up to volume fraction x aspect ratio of about {ROD_CONTACT_LIMIT} "
            f"(Philipse 1996), and this request has {phi * chi:.1f}: they bend to fit, or need a lower "
            f"volume_fraction (about {ROD_CONTACT_LIMIT / chi:.2f}) or aligned orientations (a smaller beta)")


def _volume_fraction_hint(st: dict, requested: dict) -> str:
    """Why the measured volume fraction missed the request, and what comes closer (``structure_advice``)."""
    vq = requested.get("volume_fraction")
    dvf, dvc = st.get("volume_fraction_minus_requested"), st.get("counted_volume_fraction_minus_requested")
    finite = [v is not None and math.isfinite(float(v)) for v in (vq, dvf, dvc)]
    if not (finite[0] and finite[1]):
        return "no measured volume fraction to compare with the request"
    if finite[2] and abs(float(dvc)) > 0.5 * BAND_VOLUME_FRACTION:
        return (f"the whole fibers counted hold {100.0 * (float(vq) + float(dvc)):.2f} % (the count stops at the "
                "fiber that reaches the request): a larger window or shorter fibers come closer")
    if float(dvf) < 0.0 and float(vq) + float(dvf) > 0.0:
        ask = float(vq) * float(vq) / (float(vq) + float(dvf))
        return ("the union of a chain's balls is about 2 % below the spherocylinder volume the count uses, and "
                f"packing presses the chains (docs/schedules.md, section 5): volume_fraction = {ask:.3f} comes closer")
    return "the chains were stretched within the springs' dead band (packing.spring_friction)"


def _clean(v: object) -> object:
    """JSON-safe value: NaN and inf become null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def build_report(runner: Runner, initial: dict | None = None, seconds: float | None = None) -> dict:
    """The report of a finished (or stopped) run.

    Parameters
    ----------
    runner : Runner
        The run (its packer, status and the rounds that ran).
    initial : dict, optional
        Estimators of the random walk; taken from the first history record if omitted.
    seconds : float, optional
        Wall time to report; defaults to the packer's stepping time.
    """
    packer = runner.packer
    cfg = packer.config
    sysm = packer.system
    if initial is None:
        rec0 = packer.history.records[0] if packer.history.records else {}
        initial = {k: rec0.get(k, math.nan) for k in (*ESTIMATOR_KEYS, "volume_fraction_analytic")}
    final = estimate(sysm, cfg.axis, cfg.estimators.voxel_size or None, full=True,
                     softshell=float(cfg.packing.softshell), related_path=int(cfg.packing.related_path))
    last = packer.last
    rep = {
        "status": str(runner.status),
        "steps": packer.step_count,
        "seconds": float(packer.seconds if seconds is None else seconds),
        "n_fibers": sysm.n_fibers,
        "n_balls": sysm.n_balls,
        "seed": int(cfg.seed),
        "requested": requested(cfg),
        "initial": {**{k: initial.get(k, math.nan) for k in ESTIMATOR_KEYS},
                    # what the fiber count holds: the walk's fiber volumes over |W| (SPEC 4's analytic figure)
                    "volume_fraction_analytic": initial.get("volume_fraction_analytic", math.nan),
                    # the walk's chords are its main orientations (SPEC 2.4)
                    "orientation_tensor": orientation_tensor(sysm.mu0).tolist() if sysm.n_fibers else None},
        "final": {
            **{k: final[k] for k in ESTIMATOR_KEYS},
            "volume_fraction_analytic": final["volume_fraction_analytic"],
            "aspect_ratio": final["aspect_ratio"],
            "max_overlap": final["max_overlap"],
            "overlap_pairs": final["overlap_pairs"],
            "orientation_tensor": final["orientation_tensor"],
            # the smallest surface distance of non-related balls, by an independent KD-tree search
            "smallest_gap": smallest_gap(sysm, int(cfg.packing.related_path)),
            "segment_orientation_tensor": final["segment_orientation_tensor"],
        },
        "forces": {
            "stop_limit": packer.stop_limit(),
            "stop_on": cfg.packing.stop_on,
            "repulsion": last.repulsion if last else None,
            "recover": last.recover if last else None,
            "total": last.total if last else None,
            "end_step": cfg.packing.end_step if packer.end_step_done else None,
            "recover_after_end_step": packer.end_recover_strength if packer.end_step_done else None,
        },
    }
    if sysm.n_fibers:
        dist = contact_distance(cfg, sysm)
        rep["contacts"] = contact_summary(find_contacts(sysm, dist), sysm.n_fibers, dist)
    if runner.status == "converged" and sysm.n_fibers:
        rep["structure"] = structure(rep["initial"], rep["final"], rep["requested"],
                                     cfg.fibers.volume_fraction is not None)
        rep["structure"]["note"] = run_advice(runner, rep["structure"], rep["requested"])  # pack's note ("" if none)
    rep["schedule"] = {"name": runner.schedule.name, "title": runner.schedule.title,
                       "rounds": [dict(e) for e in runner.log], "definition": runner.schedule.describe()}
    reason = packer.status_reason
    if reason and runner.status == "numerical_error":
        rep["status_reason"] = reason  # why the packing stopped (a diverging run, non-finite values)
    return _clean(rep)


def write_history_csv(packer: Packer, path: str | Path) -> None:
    """One row per step: ``step, repulsion, recover, total, max_overlap, overlap_pairs`` and the estimators.

    Estimator columns are filled on the steps where they were recorded
    (every ``estimators.every`` steps, and at the start and end) and empty
    elsewhere. Step 0 (the random walk) is the first row when recorded. After an end step the last row's
    estimators are those of the final state (as ``report.json``'s ``final``), while its force and overlap
    columns stay those the last packing step logged, before the end step.
    """
    cols = list(HISTORY_COLUMNS) + list(RECORD_COLUMNS)
    rows = packer.history.rows()
    recs = {r["step"]: r for r in packer.history.records}
    have = {r["step"] for r in rows}
    extra = [s for s in recs if s not in have]  # e.g. step 0 and the end-step record
    out_rows = [{"step": s, **{k: recs[s].get(k, math.nan) for k in RECORD_COLUMNS}} for s in extra]
    out_rows += rows
    out_rows.sort(key=lambda r: r["step"])

    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for r in out_rows:
                w.writerow(["" if (isinstance(r.get(c), float) and math.isnan(r.get(c))) or r.get(c) is None
                            else r.get(c) for c in cols])

    atomic_write(path, write)
