"""Lessons: small hand-placed systems in which one mechanism of the packing is seen in isolation (SPEC 3).

A lesson is a named builder of explicit initial chains (the centres as placed, and the original shape whose edge
lengths and joint angles the recover forces restore) with a one-paragraph caption. It is chosen by the
configuration key ``fibers.initial`` (default ``"random_walk"``): :func:`engine.randomwalk.random_walk` hands a
configuration naming a lesson to :func:`lesson_system`, so ``fiberstudio pack``, the GUI's Generate and Reset,
sweeps and a resumed run all build the same chains, and the resolved ``config.toml`` says which. The random
walk's keys (``fibers.count``, ``length``, ``orientation.*``, ``bending.*``, ``seed``) are not used by a lesson;
the window (``window.size``) and the ball radius (``fibers.radius``, a number) are, and the packing keys act as
ever. The presets ``lesson-*`` (``engine.presets``) are these lessons with their packing parameters.

:func:`chains_system` makes a ``FiberSystem`` from any hand-placed chains; it is the mechanism the lessons use
and the one to use for a lesson of one's own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from engine.errors import ConfigError
from engine.system import FiberSystem

__all__ = ["LESSONS", "LESSON_NAMES", "Lesson", "chains_system", "lesson_system"]

Chain = tuple[np.ndarray, np.ndarray]  # (centres as placed, original shape), both (n, 3)


def chains_system(chains: list[Chain], radius: float, box: Any) -> FiberSystem:
    """A ``FiberSystem`` of hand-placed chains.

    Parameters
    ----------
    chains : list of (placed, original)
        Per fiber: the (n, 3) centres as placed (unwrapped) and the (n, 3) original shape, whose edge lengths
        (``d_orig``) and joint angles (``a_orig``) the recover forces restore (only its shape counts, not where it
        lies). ``mu0`` is the original shape's chord direction, ``mu`` the placed chain's segment directions.
    radius : float
        The radius of every ball.
    box : array_like (3,)
        The window.
    """
    counts = [len(c) for c, _o in chains]
    offsets = np.zeros(len(chains) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum(counts)
    n = int(offsets[-1])
    x = np.zeros((n, 3))
    mu = np.zeros((n, 3))
    d_orig = np.zeros(n)
    a_orig = np.full(n, math.pi)
    mu0 = np.zeros((len(chains), 3))
    for f, (placed, orig) in enumerate(chains):
        placed = np.asarray(placed, dtype=np.float64)
        orig = np.asarray(orig, dtype=np.float64)
        if placed.shape != orig.shape or placed.ndim != 2 or placed.shape[1] != 3 or len(placed) < 2:
            raise ValueError("each chain needs placed and original centres of the same shape (n >= 2, 3)")
        o = int(offsets[f])
        m = len(placed)
        x[o:o + m] = placed
        seg = np.diff(placed, axis=0)
        mu[o:o + m - 1] = seg / np.linalg.norm(seg, axis=1)[:, None]
        mu[o + m - 1] = mu[o + m - 2]
        oseg = np.diff(orig, axis=0)
        d_orig[o:o + m - 1] = np.linalg.norm(oseg, axis=1)
        u = oseg / d_orig[o:o + m - 1, None]
        for i in range(1, m - 1):  # the angle between the edges to the two neighbours
            a, b = -u[i - 1], u[i]
            a_orig[o + i] = math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))
        chord = orig[-1] - orig[0]
        mu0[f] = chord / np.linalg.norm(chord)
    return FiberSystem(x, np.full(n, float(radius)), mu, offsets, np.asarray(box, dtype=np.float64), mu0, d_orig,
                       a_orig)


def _line(start: Any, direction: Any, n: int, spacing: float) -> np.ndarray:
    u = np.asarray(direction, dtype=np.float64)
    u = u / np.linalg.norm(u)
    return np.asarray(start, dtype=np.float64) + np.arange(n)[:, None] * spacing * u


def _straight(n: int, spacing: float) -> np.ndarray:
    return _line((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), n, spacing)


# ------------------------------------------------------------------------------------------------- builders
# each takes the window and the radius r and returns the chains; centres are r / 2 apart, as in a random walk

def _crossing(box: np.ndarray, r: float) -> list[Chain]:
    """Two straight fibers of 10 r crossing at the window's centre, their axes 0.8 r apart (overlap 1.2 r)."""
    c = box / 2.0
    n = 21
    a = _line(c - (5.0 * r, 0.0, 0.4 * r), (1, 0, 0), n, 0.5 * r)
    b = _line(c - (0.0, 5.0 * r, -0.4 * r), (0, 1, 0), n, 0.5 * r)
    return [(a, _straight(n, 0.5 * r)), (b, _straight(n, 0.5 * r))]


def _hairpin(box: np.ndarray, r: float) -> list[Chain]:
    """A straight fiber folded into a hairpin: two arms of 3 r, 3 r apart, joined by a half circle."""
    b = 0.5 * r
    rad = 1.5 * r
    arm = 6
    nb = int(round(math.pi * rad / b))
    pts = [(-i * b, rad, 0.0) for i in range(arm, 0, -1)]
    pts += [(rad * math.cos(math.pi / 2 - math.pi * k / nb), rad * math.sin(math.pi / 2 - math.pi * k / nb), 0.0)
            for k in range(nb + 1)]
    pts += [(-i * b, -rad, 0.0) for i in range(1, arm + 1)]
    placed = np.asarray(pts) + box / 2.0
    return [(placed, _straight(len(placed), b))]


def _balance(box: np.ndarray, r: float) -> list[Chain]:
    """Fiber A along x between fiber B (along y, at x = 0) and B's periodic image at x = w_x: A is 2 r shorter
    than the window, so each end overlaps B by r."""
    b = 0.5 * r
    c = box / 2.0
    na = int(round((box[0] - 2.0 * r) / b)) + 1
    nb = int(round(min(8.0 * r, box[1] - 3.0 * r) / b)) + 1
    a = _line((c[0] - (na - 1) * b / 2.0, c[1], c[2]), (1, 0, 0), na, b)
    bb = _line((0.0, c[1] - (nb - 1) * b / 2.0, c[2]), (0, 1, 0), nb, b)
    return [(a, _straight(na, b)), (bb, _straight(nb, b))]


def _planar(box: np.ndarray, r: float) -> list[Chain]:
    """Four straight fibers in two layers 0.8 r apart (overlap 1.2 r at the crossings): two along x above, two
    along y below, crossing near one end of each, so the pushes tilt the chords out of the plane."""
    b = 0.5 * r
    n = 25
    o = (box - np.array([20.0, 20.0, 10.0]) * r) / 2.0  # the template's 20 x 20 x 10 r, centred
    top = [(_line(o + np.array([2.0, y, 5.4]) * r, (1, 0, 0), n, b), _straight(n, b)) for y in (2.5, 5.0)]
    bottom = [(_line(o + np.array([x, 1.5, 4.6]) * r, (0, 1, 0), n, b), _straight(n, b)) for x in (11.5, 14.0)]
    return top + bottom


@dataclass(frozen=True)
class Lesson:
    """One lesson: its builder, the smallest window it fits (in radii), its caption and its preset's settings."""

    name: str
    title: str  #: a line (the preset's description)
    caption: str  #: a paragraph: what is seen and why
    build: Callable[[np.ndarray, float], list[Chain]]
    min_box: tuple[float, float, float]  #: in units of the radius
    config: dict = field(default_factory=dict)  #: the preset (window in units of the radius 1)


LESSONS: dict[str, Lesson] = {lesson.name: lesson for lesson in (
    Lesson("lesson-crossing", "Lesson: two crossing fibers pushed apart by the repulsion",
           "Two straight fibers cross with their axes 0.8 r apart, an overlap of 1.2 r. Only the repulsion acts "
           "at first: every overlapping pair of balls is pushed apart along the line between its centres by half "
           "the overlap (the red arrows). The fibers bend a little at the crossing, and the spring and angle "
           "forces (green, blue) pull the bent joints back, so the whole fiber moves away rather than a dent "
           "forming. The gap between the surfaces opens to zero within about 50 steps; the end step here is "
           "'repulsion', which pushes the last overlap off instead of shrinking the radii.",
           _crossing, (12.0, 12.0, 4.0),
           {"window": {"size": [20.0, 20.0, 20.0]}, "fibers": {"count": 2, "length": 10.0, "radius": 1.0},
            "packing": {"end_step": "repulsion"}}),
    Lesson("lesson-hairpin", "Lesson: a hairpin opened by the angle recover force",
           "A fiber that was straight has been folded into a hairpin: two arms 3 r apart joined by a half circle, "
           "too far apart to overlap, so at first no repulsion acts. Every joint of the bend is more folded than its"
           " original 180 degrees, and the open angle spring (SPEC 3.4, blue arrows) pulls each bent ball toward the"
           " line through its two neighbours. The hairpin opens: the angle between the arms grows from about 37 to "
           "over 160 degrees (where the bend flattens, the arms touch near it for a while and the repulsion helps a "
           "little). The spring is open: a joint that is straighter than it was is left alone, which is why the "
           "fiber stops short of straight once every joint is within the friction's 0.1 degree.",
           _hairpin, (16.0, 16.0, 4.0),
           {"window": {"size": [16.0, 16.0, 8.0]}, "fibers": {"count": 1, "length": 10.0, "radius": 1.0}}),
    Lesson("lesson-fig4a", "Lesson: the paper's Fig. 4a, repulsion and recover forces in balance",
           "Fiber A lies between fiber B and B's periodic image, 2 r shorter than the window, so each of its ends "
           "overlaps B by r. The repulsion pushes A's ends inward (red) and compresses A; its springs push back "
           "(green). After about 40 steps the two cancel on every ball: the net displacement is below the paper's "
           "stop limit 0.002 s_W n, and the paper's criterion stops with an overlap of 0.08 r left, the paper's "
           "Fig. 4a (here the acceptance limit is 0.05 r, so that the scheme `paper` ends overlap_too_large; with "
           "0.1 r the shrink end step would take the overlap off the radii). The default schedule `auto` goes on "
           "because its stop is the overlap itself: the same forces stall at the balance, then its `push` lowers "
           "the weight of the recover forces, the repulsion wins, and the overlap is gone within a few steps.",
           _balance, (6.0, 8.0, 4.0),
           {"window": {"size": [8.0, 12.0, 12.0]}, "fibers": {"count": 2, "length": 6.0, "radius": 1.0},
            "packing": {"max_overlap": 0.05}}),
    Lesson("lesson-planar", "Lesson: the orientation recover force holding a planar system",
           "Four straight fibers lie flat, in two layers 0.8 r apart, the upper ones along x and the lower ones "
           "along y, crossing near one end of each. The repulsion at the crossings pushes those ends up and down, "
           "which tilts the chords out of the plane: without help the planar system drifts (beta-hat falls, the "
           "largest tilt is several degrees). The opt-in orientation force (SPEC 3.7, packing.orientation_force, "
           "purple arrows) turns each chord back toward its main orientation, so the fibers bend at the crossings "
           "instead of tilting and the system stays planar. Set packing.orientation_force = 0 and generate again "
           "to see the drift.",
           _planar, (20.0, 20.0, 10.0),
           {"window": {"size": [20.0, 20.0, 10.0]}, "fibers": {"count": 4, "length": 12.0, "radius": 1.0},
            "orientation": {"beta": 1000.0, "axis": "z"},
            "packing": {"orientation_force": 1.0, "orientation_mode": "direction"}}),
)}

#: the lessons' names, in a stable order (the choices of ``fibers.initial`` after ``random_walk``)
LESSON_NAMES: tuple[str, ...] = tuple(LESSONS)


def lesson_system(cfg: Any) -> FiberSystem:
    """The hand-placed chains of the lesson ``cfg.fibers.initial`` names, in ``cfg``'s window, with its radius.

    Raises
    ------
    ConfigError
        For an unknown lesson, a radius that is not one fixed number, or a window too small for the lesson.
    """
    name = cfg.get("fibers.initial")
    lesson = LESSONS.get(name)
    if lesson is None:
        raise ConfigError("fibers.initial", name, "is no lesson; one of random_walk, " + ", ".join(LESSON_NAMES))
    radius = cfg.get("fibers.radius")
    if cfg.get("fibers.radius_mode") != "fixed" or isinstance(radius, dict) or not isinstance(radius, (int, float)):
        raise ConfigError("fibers.radius", radius, f"must be one number (radius_mode fixed) for the lesson {name}")
    r = float(radius)
    box = np.asarray(cfg.get("window.size"), dtype=np.float64)
    need = np.asarray(lesson.min_box) * r
    if np.any(box < need):
        raise ConfigError("window.size", cfg.get("window.size"),
                          f"is too small for the lesson {name} with radius {r:g} (needs at least "
                          f"{', '.join(f'{v:g}' for v in need)})")
    return chains_system(lesson.build(box, r), r, box)
