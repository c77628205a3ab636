"""The forces of a packing step and the overlapping pairs, drawn: arrows per force kind and highlighted links.

:class:`ForceGlyphs` draws, for the balls of one chosen fiber or for every ball of a small system, the vectors of
`engine.stepforces.StepForceField` as arrows (a ``vtkGlyph3D`` of an arrow per ball and kind, one colour per
kind, the arrow's length ``scale`` times the vector's) and the overlapping pairs as links between the two
centres (magenta; the periodic minimum image: a pair across a window face gets a short link sticking out of it). The
pipeline is built once; :meth:`ForceGlyphs.update` writes the new anchors and vectors into the arrays in place
(``points[:] = ...``, ``Modified()``), so the glyphs follow a live packing at the scene's frame rate. The links'
count changes from step to step: their polydata gets new points and cells, the actor stays.

Shown kinds are added to a plotter's renderer, hidden ones removed (:meth:`ForceGlyphs.show`), so that with
everything off the renderer holds exactly the actors it held before. The colours are :data:`KIND_COLORS`. The
anchors follow the scene's display mode: the stored (unwrapped) centres, or wrapped into the window.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import pyvista as pv
from vtkmodules.vtkFiltersCore import vtkGlyph3D
from vtkmodules.vtkFiltersSources import vtkArrowSource
from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper

from engine.errors import ConfigError
from engine.stepforces import ALL_BALLS_LIMIT, FORCE_KINDS, GLYPH_KINDS, StepForceField
from engine.system import FiberSystem

__all__ = ["ALL_BALLS_LIMIT", "GLYPH_KINDS", "KIND_COLORS", "OVERLAP_COLOR", "ForceGlyphs", "check_fiber",
           "check_kinds", "parse_kinds", "state_overlay", "system_overlay"]

# GLYPH_KINDS (the kinds that can be drawn: engine.stepforces.FORCE_KINDS and the step's net displacement) and
# ALL_BALLS_LIMIT (arrows on every ball only up to this many balls, else on one fiber) are engine.stepforces's
KIND_COLORS = {"repulsion": (0.84, 0.15, 0.16), "spring": (0.17, 0.63, 0.17), "angle": (0.12, 0.47, 0.71),
               "orientation": (0.58, 0.40, 0.74), "net": (0.2, 0.2, 0.2)}
OVERLAP_COLOR = (0.95, 0.0, 0.75)
ARROW_LENGTH_RADII = 3.0  # the automatic scale draws the largest vector this many mean radii long


def parse_kinds(text: str | Iterable[str]) -> tuple[str, ...]:
    """Force kinds from ``"repulsion,spring"`` (or a list); ``"all"`` is every force kind."""
    items = [t.strip() for t in (text.split(",") if isinstance(text, str) else text) if t.strip()]
    if items == ["all"]:
        return FORCE_KINDS
    return check_kinds(items)


def check_kinds(kinds: Iterable[str]) -> tuple[str, ...]:
    """The kinds, checked against :data:`GLYPH_KINDS` (a ``ConfigError`` on ``forces`` names a bad one)."""
    out = tuple(kinds)
    for k in out:
        if k not in GLYPH_KINDS:
            raise ConfigError("forces", k, "unknown force kind; one of " + ", ".join(GLYPH_KINDS) + " or all")
    return out


def check_fiber(fiber: int | None, n_fibers: int, n_balls: int) -> int | None:
    """The fiber whose balls get arrows (None: all balls, allowed up to :data:`ALL_BALLS_LIMIT`)."""
    if fiber is None:
        if n_balls > ALL_BALLS_LIMIT:
            raise ConfigError("fiber", None, f"arrows on all {n_balls} balls would hide the fibers (more than "
                                             f"{ALL_BALLS_LIMIT}); choose one fiber with --fiber I")
        return None
    if not 0 <= int(fiber) < n_fibers:
        raise ConfigError("fiber", fiber, f"no such fiber; 0 to {n_fibers - 1}")
    return int(fiber)


class _Arrows:
    """One kind's arrows: a point set with its vectors, glyphed by an arrow, in an actor."""

    def __init__(self, color: tuple[float, float, float]) -> None:
        self.source = pv.PolyData(np.zeros((1, 3)))
        self.source.point_data["vectors"] = np.zeros((1, 3))
        self.source.point_data.active_vectors_name = "vectors"
        arrow = vtkArrowSource()
        arrow.SetTipResolution(10)
        arrow.SetShaftResolution(8)
        arrow.SetTipLength(0.3)
        arrow.SetTipRadius(0.12)
        arrow.SetShaftRadius(0.045)
        self.glyph = vtkGlyph3D()
        self.glyph.SetInputData(self.source)
        self.glyph.SetSourceConnection(arrow.GetOutputPort())
        self.glyph.SetVectorModeToUseVector()
        self.glyph.SetScaleModeToScaleByVector()
        self.glyph.OrientOn()
        self.glyph.SetInputArrayToProcess(1, 0, 0, 0, "vectors")  # the vectors that orient and scale
        mapper = vtkPolyDataMapper()
        mapper.SetInputConnection(self.glyph.GetOutputPort())
        mapper.ScalarVisibilityOff()
        self.actor = vtkActor()
        self.actor.SetMapper(mapper)
        self.actor.GetProperty().SetColor(*color)
        self.actor.GetProperty().SetAmbient(0.3)

    def set(self, anchors: np.ndarray, vectors: np.ndarray, scale: float) -> None:
        src = self.source
        m = anchors.shape[0]
        if src.n_points != m:  # a new ball set (another fiber): new arrays, once
            src.points = np.zeros((max(m, 1), 3))
            src.point_data["vectors"] = np.zeros((max(m, 1), 3))
            src.point_data.active_vectors_name = "vectors"
        if m:
            src.points[:] = anchors
            src.point_data["vectors"][:] = vectors
        else:
            src.point_data["vectors"][:] = 0.0
        src.GetPoints().Modified()
        src.GetPointData().GetArray("vectors").Modified()
        src.Modified()
        self.glyph.SetScaleFactor(float(scale))


class ForceGlyphs:
    """Arrows of the step's forces and links of the overlapping pairs (see the module notes).

    Parameters
    ----------
    n_balls : int
        Balls of the system shown.
    radius : float
        Their mean radius (the automatic scale's unit).
    scale : float, optional
        Arrow length per unit of force. Default: set at the first :meth:`update` with a nonzero force, so that
        the largest vector of the shown kinds is ``ARROW_LENGTH_RADII`` mean radii long; then kept, so arrows
        shrink as the packing settles (the forces are far shorter than a radius: they are drawn elongated).
    """

    def __init__(self, n_balls: int, radius: float = 1.0, scale: float | None = None) -> None:
        self.n_balls = int(n_balls)
        self.radius = float(radius)
        self.scale = None if scale is None else float(scale)
        self.fiber: int | None = None
        self.mode = "unwrapped"
        self.arrows = {k: _Arrows(KIND_COLORS[k]) for k in GLYPH_KINDS}
        self.links = pv.PolyData()
        link_mapper = vtkPolyDataMapper()
        link_mapper.SetInputData(self.links)
        link_mapper.ScalarVisibilityOff()
        self.link_actor = vtkActor()
        self.link_actor.SetMapper(link_mapper)
        prop = self.link_actor.GetProperty()
        prop.SetColor(*OVERLAP_COLOR)
        prop.SetLineWidth(5.0)
        prop.SetRenderLinesAsTubes(True)
        prop.LightingOff()
        self.kinds: tuple[str, ...] = ()  # shown
        self.overlaps = False
        self._plotter: Any = None
        self.field: StepForceField | None = None
        self.balls = np.arange(0)
        self.pairs = np.zeros((0, 2), dtype=np.int64)

    # ------------------------------------------------------------------------------------------ data
    def select(self, fiber: int | None, offsets: np.ndarray) -> None:
        """Arrows on fiber ``fiber``'s balls, or on every ball (None)."""
        offsets = np.asarray(offsets, dtype=np.int64)
        self.fiber = None if fiber is None else int(fiber)
        self.balls = (np.arange(self.n_balls) if fiber is None else
                      np.arange(int(offsets[int(fiber)]), int(offsets[int(fiber) + 1])))

    def update(self, field: StepForceField, offsets: np.ndarray, box: np.ndarray, *, fiber: int | None = None,
               mode: str = "unwrapped") -> None:
        """Show the forces of ``field`` (anchored at its centres) on ``fiber``'s balls (None: all), in place."""
        if field.x.shape[0] != self.n_balls:
            raise ValueError(f"the force field has {field.x.shape[0]} balls, the glyphs {self.n_balls}")
        if fiber != self.fiber or self.balls.shape[0] == 0:
            self.select(fiber, offsets)
        self.mode = mode
        self.field = field
        box = np.asarray(box, dtype=np.float64)
        x = field.x if mode == "unwrapped" else np.mod(field.x, box)
        idx = self.balls
        if self.scale is None:
            peak = max((float(np.linalg.norm(field.kind(k)[idx], axis=1).max(initial=0.0)) for k in GLYPH_KINDS),
                       default=0.0)
            if peak > 0.0:
                self.scale = ARROW_LENGTH_RADII * self.radius / peak
        scale = self.scale if self.scale is not None else 1.0
        for k, arrows in self.arrows.items():
            arrows.set(x[idx], field.kind(k)[idx], scale)
        # the overlapping pairs: all of them with arrows on all balls, else those with a ball of the fiber
        pairs = field.pairs
        if fiber is not None and pairs.shape[0]:
            lo, hi = int(idx[0]), int(idx[-1])
            keep = ((pairs[:, 0] >= lo) & (pairs[:, 0] <= hi)) | ((pairs[:, 1] >= lo) & (pairs[:, 1] <= hi))
            pairs = pairs[keep]
        self.pairs = pairs
        m = pairs.shape[0]
        if m:
            a = x[pairs[:, 0]]
            d = field.x[pairs[:, 1]] - field.x[pairs[:, 0]]
            d -= box * np.floor(d / box + 0.5)  # to the nearest image of the partner
            pts = np.empty((2 * m, 3))
            pts[0::2] = a
            pts[1::2] = a + d
            cells = np.empty((m, 3), dtype=np.int64)
            cells[:, 0] = 2
            cells[:, 1] = np.arange(0, 2 * m, 2)
            cells[:, 2] = cells[:, 1] + 1
            self.links.points = pts
            self.links.lines = cells.ravel()
        else:
            self.links.points = np.zeros((1, 3))
            self.links.lines = np.zeros(0, dtype=np.int64)
        self.links.Modified()

    def vectors(self, kind: str) -> np.ndarray:
        """The vectors the arrows of ``kind`` show (a copy; the arrows are ``scale`` times as long)."""
        return np.array(self.arrows[kind].source.point_data["vectors"], copy=True)[: self.balls.shape[0]]

    def anchors(self, kind: str) -> np.ndarray:
        """Where the arrows of ``kind`` start (a copy)."""
        return np.array(self.arrows[kind].source.points, copy=True)[: self.balls.shape[0]]

    def link_ends(self) -> np.ndarray:
        """The links' end points, (M, 2, 3)."""
        m = self.pairs.shape[0]
        return np.asarray(self.links.points, dtype=np.float64)[: 2 * m].reshape(m, 2, 3)

    # ------------------------------------------------------------------------------------------ display
    def actors(self) -> list[Any]:
        """The actors shown now."""
        out = [self.arrows[k].actor for k in self.kinds]
        if self.overlaps:
            out.append(self.link_actor)
        return out

    def show(self, plotter: Any, kinds: Iterable[str] = (), overlaps: bool = False) -> None:
        """Show these kinds (and the links) in ``plotter``; the others are removed from its renderer."""
        kinds = check_kinds(kinds)
        ren = plotter.renderer
        want = {self.arrows[k].actor for k in kinds} | ({self.link_actor} if overlaps else set())
        for a in [self.arrows[k].actor for k in GLYPH_KINDS] + [self.link_actor]:
            has = bool(ren.HasViewProp(a))
            if a in want and not has:
                ren.AddActor(a)
            elif a not in want and has:
                ren.RemoveActor(a)
        self.kinds = tuple(k for k in GLYPH_KINDS if k in kinds)
        self.overlaps = bool(overlaps)
        self._plotter = plotter

    def remove(self) -> None:
        """Take every glyph actor out of the plotter it was shown in."""
        if self._plotter is not None:
            self.show(self._plotter, (), False)


def state_overlay(state_path: str, kinds: Iterable[str] = (), overlaps: bool = False, fiber: int | None = None,
                  mode: str = "unwrapped") -> Any:
    """For ``fiberstudio render STATE --forces ... --overlaps --fiber I``: a function ``overlay(plotter)`` that adds
    the glyphs of the forces the state's next step would apply (with the packing parameters saved in it) to an
    off-screen plotter. Loads the state file; `system_overlay` is the same for a state already loaded.

    Raises
    ------
    ConfigError
        For an unknown kind (key ``forces``), a fiber that does not exist or all balls of a large system
        (key ``fiber``).
    StateError
        For a state file that cannot be read.
    """
    from engine.state import load_state

    kinds = check_kinds(kinds)
    system, meta, _arrays = load_state(state_path)
    return system_overlay(system, meta, kinds, overlaps, fiber, mode, name=str(state_path))


def system_overlay(system: FiberSystem, meta: dict, kinds: Iterable[str] = (), overlaps: bool = False,
                   fiber: int | None = None, mode: str = "unwrapped", *, name: str = "state") -> Any:
    """`state_overlay` of a loaded state: its ``system`` and ``meta`` (`engine.state.load_state`); ``name`` keys
    the error of a saved config that does not parse (the file's path)."""
    from engine.state import state_config
    from engine.stepforces import step_forces

    kinds = check_kinds(kinds)
    fiber = check_fiber(fiber, system.n_fibers, system.n_balls)
    cfg = state_config(meta, name)
    field = step_forces(system, cfg)
    glyphs = ForceGlyphs(system.n_balls, float(np.mean(system.r)) if system.n_balls else 1.0)
    glyphs.update(field, system.offsets, system.box, fiber=fiber, mode=mode)

    def overlay(plotter: Any) -> None:
        glyphs.show(plotter, kinds, overlaps)

    overlay.glyphs = glyphs  # type: ignore[attr-defined]  (for checks)
    return overlay
