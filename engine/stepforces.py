"""The forces of one packing step, per ball and by kind, for drawing and teaching (SPEC 3).

:func:`step_forces` evaluates, on the current centres and with the current packing parameters, what the next
Jacobi step (``Packer.step``) will apply to every ball, split by kind:

==================  ===================================================================================
``repulsion``       ``F_rp`` (SPEC 3.1): the overlaps with non-related balls
``spring``          ``rho F_rs`` (3.3): the distance springs to the chain neighbours
``angle``           ``rho F_ra`` (3.4): the open angle spring of the ball's joint
``orientation``     ``rho (R - I)(x - c)`` (3.7, opt-in ``packing.orientation_force``): the fiber's rotation
``total``           ``F = F_rp + rho (F_rs + F_ra + F_or)``
``net``             ``F`` limited to ``F_max`` (3.5): the step's displacement of the ball
==================  ===================================================================================

and the overlapping pairs with their overlaps. Every vector is the one it adds to ``F``: the recover kinds come
weighted by ``rho``. The spring and angle forces are the fused step's own arithmetic
(``engine.forces.recover_parts``: ``spring + angle`` is its recover force bit for bit); the repulsion sums the
pairs of the one overlap search (``engine.cellgrid.find_overlaps``) in ascending partner order, as the step does,
so ``net`` equals the step's displacement to rounding. Two opt-in extras of the step are not forces of a ball and
are left out: ``packing.momentum`` (the heavy-ball memory) and ``packing.translation_gain`` (the collective
translation). Nothing here changes the packer or its bits; it reads ``system`` and ``config`` only.

The cost is that of a step or two (the overlap search, two recover passes), serial kernels: meant for small
systems and one fiber at a time, once per frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from engine import collective, forces
from engine.cellgrid import find_overlaps
from engine.system import FiberSystem

__all__ = ["ALL_BALLS_LIMIT", "FORCE_KINDS", "GLYPH_KINDS", "StepForceField", "step_forces"]

#: the kinds of force a ball gets, in the order they are added
FORCE_KINDS = ("repulsion", "spring", "angle", "orientation")
#: the kinds that can be drawn (`fiberstudio.glyphs`): the forces and the step's net displacement
GLYPH_KINDS = FORCE_KINDS + ("net",)
#: forces of every ball only up to this many balls (else of one fiber): :func:`step_forces` costs about 10 us a
#: ball (serial kernels), so 5000 balls take about 50 ms a call, and more arrows than this are a hedgehog
ALL_BALLS_LIMIT = 5000


@dataclass(frozen=True)
class StepForceField:
    """The forces the next step applies, per ball (see the module notes).

    Attributes
    ----------
    x : ndarray (N, 3)
        The centres they act on (a copy).
    repulsion, spring, angle, orientation : ndarray (N, 3)
        Each kind's contribution to ``F`` (the recover kinds weighted by ``rho``; ``orientation`` zero when the
        orientation force is off).
    total : ndarray (N, 3)
        ``F``, their sum.
    net : ndarray (N, 3)
        ``F`` limited to ``f_max``: the step's displacement.
    pairs : ndarray (M, 2) int64
        The overlapping non-related pairs ``(p, q)``, ``p < q``, sorted.
    pair_overlap : ndarray (M,)
        Their overlaps ``s (r_p + r_q) - d``.
    rho, f_max : float
        The recover weight and the step's limit (``packing.max_step x r_min``).
    """

    x: np.ndarray
    repulsion: np.ndarray
    spring: np.ndarray
    angle: np.ndarray
    orientation: np.ndarray
    total: np.ndarray
    net: np.ndarray
    pairs: np.ndarray
    pair_overlap: np.ndarray
    rho: float
    f_max: float

    def kind(self, name: str) -> np.ndarray:
        """The (N, 3) vectors of one kind (``FORCE_KINDS``, ``total`` or ``net``)."""
        if name not in FORCE_KINDS + ("total", "net"):
            raise KeyError(f"no force kind {name!r}; one of {', '.join(FORCE_KINDS + ('total', 'net'))}")
        return getattr(self, name)

    def strengths(self) -> dict[str, float]:
        """``sum_p |F_kind(p)|`` of every kind (``repulsion`` and ``net`` are the history's ``repulsion`` and
        ``total``; the history's ``recover`` is ``sum |spring + angle + orientation|``)."""
        out = {k: float(np.linalg.norm(self.kind(k), axis=1).sum()) for k in FORCE_KINDS + ("total", "net")}
        out["recover"] = float(np.linalg.norm(self.spring + self.angle + self.orientation, axis=1).sum())
        return out


def _repulsion(system: FiberSystem, softshell: float, related_path: int, seed: int) -> tuple[np.ndarray, ...]:
    """``F_rp`` of every ball from the overlapping pairs, partners in ascending order; and the pairs."""
    s = system
    n = s.n_balls
    ov = find_overlaps(s.x, s.r, s.box, s.offsets, softshell, related_path, fiber_id=s.fiber_id, pairs=True,
                       parallel=False)
    pairs = ov.pairs if ov.pairs is not None else np.zeros((0, 2), dtype=np.int64)
    pov = ov.pair_overlap if ov.pair_overlap is not None else np.zeros(0)
    rep = np.zeros((n, 3))
    if pairs.shape[0] == 0:
        return rep, pairs, pov
    # both directions, sorted by ball then partner: the order the step sums them in, with the step's pair arithmetic
    p = np.concatenate([pairs[:, 0], pairs[:, 1]])
    q = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.lexsort((q, p))
    forces.pair_repulsion(np.ascontiguousarray(s.x), s.r, s.box, p[order], q[order], float(softshell), int(seed),
                          rep)
    return rep, pairs, pov


def step_forces(source: Any, config: Any = None) -> StepForceField:
    """The forces the next packing step applies, per ball and by kind (see the module notes).

    Parameters
    ----------
    source : Packer or FiberSystem
        A packer (its system and its current configuration), or a system.
    config : Config, optional
        The configuration whose packing parameters apply (required with a system; with a packer, default its
        own ``config``, which holds the parameters a schedule's round set).

    Returns
    -------
    StepForceField
    """
    if isinstance(source, FiberSystem):
        if config is None:
            raise TypeError("step_forces(system, config): the configuration is needed with a system")
        system = source
    else:
        system = source.system
        config = source.config if config is None else config
    pk = config.packing
    s = system
    n = s.n_balls
    rho = float(pk.rho)
    softshell = float(pk.softshell)
    f_max = float(pk.max_step) * (float(s.r.min()) if n else 0.0)
    rep, pairs, pov = _repulsion(s, softshell, int(pk.related_path), int(config.seed) & 0xFFFFFFFF) if n > 1 else \
        (np.zeros((n, 3)), np.zeros((0, 2), dtype=np.int64), np.zeros(0))
    ds, de = (float(v) for v in pk.spring_friction)
    as_, ae = (math.radians(float(v)) for v in pk.angle_friction_deg)
    spring, angle = forces.recover_parts(s.x, s.fiber_id, s.offsets, s.d_orig, s.a_orig, ds, de, as_, ae)
    orient = np.zeros((n, 3))
    weight = float(pk.orientation_force)
    if weight > 0.0 and n:
        nf = s.n_fibers
        rot = np.zeros((nf, 3, 3))
        centre = np.zeros((nf, 3))
        os_, oe = (math.radians(float(v)) for v in pk.orientation_friction_deg)
        mode = collective.ORIENTATION_MODES[pk.orientation_mode]
        collective.orientation_rotations_ser(np.ascontiguousarray(s.x), s.offsets, s.mu0,
                                             np.asarray(config.axis, dtype=np.float64), mode, os_, oe, weight, rot,
                                             centre)
        rel = s.x - centre[s.fiber_id]
        orient = np.einsum("nij,nj->ni", rot[s.fiber_id], rel)
    rec = (spring + angle) + orient  # the step's order: springs, angle, then the rotation; then rho
    total = rep + rho * rec
    norm = np.linalg.norm(total, axis=1)
    scale = np.where(norm > f_max, f_max / np.where(norm > 0, norm, 1.0), 1.0)
    return StepForceField(x=np.array(s.x, copy=True), repulsion=rep, spring=rho * spring, angle=rho * angle,
                          orientation=rho * orient, total=total, net=total * scale[:, None], pairs=pairs,
                          pair_overlap=pov, rho=rho, f_max=f_max)
