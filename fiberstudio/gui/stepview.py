"""The step-by-step mode's state, without Qt: which forces are drawn, on which fiber, and the replayed history.

* :class:`GlyphChoice` - the force kinds shown as arrows (`fiberstudio.glyphs`), the overlapping pairs as links,
  and the fiber they are drawn on (``None``: all balls, allowed up to ``engine.stepforces.ALL_BALLS_LIMIT``);
* :class:`PositionHistory` - the centres after every step of a small run (recorded only up to
  :data:`HISTORY_BALL_LIMIT` balls and :data:`HISTORY_MAX_FRAMES` frames), with the packing parameters each
  step ran with, so a replayed frame's forces are those its next step applied. The worker records it (an observer
  of the runner, :class:`HistoryRecorder`); the window's slider reads it;
* :class:`StepView` - the above, the frame the slider shows (``None``: live), and the caption of the lesson
  preset loaded. The window's widgets only mirror it (``tests/gui/test_gui_glyphs.py``; the state is tested
  without Qt there too).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from engine.errors import ConfigError
from engine.stepforces import ALL_BALLS_LIMIT, GLYPH_KINDS

__all__ = ["HISTORY_BALL_LIMIT", "HISTORY_MAX_FRAMES", "Frame", "GlyphChoice", "HistoryRecorder", "PositionHistory",
           "StepView", "history_note"]

#: positions are recorded per step only for systems of at most this many balls (24 bytes a ball a step, plus 8 for
#: the radii of a step that changed them: frames with equal radii share one array); that of the live forces
HISTORY_BALL_LIMIT = ALL_BALLS_LIMIT
#: and at most this many frames (the first ones are kept: a lesson is watched from its start)
HISTORY_MAX_FRAMES = 2000


def history_note(n_balls: int) -> str:
    """What the history slider says about recording (shown next to it)."""
    if n_balls > HISTORY_BALL_LIMIT:
        return (f"history: not recorded ({n_balls} balls; positions are recorded per step up to "
                f"{HISTORY_BALL_LIMIT} balls)")
    return (f"history: every step recorded (up to {HISTORY_BALL_LIMIT} balls, the first {HISTORY_MAX_FRAMES} "
            "steps)")


@dataclass(frozen=True)
class GlyphChoice:
    """What is drawn over the fibers (immutable: the window compares the one drawn with the one wanted)."""

    kinds: tuple[str, ...] = ()
    overlaps: bool = False
    fiber: int | None = None

    @property
    def active(self) -> bool:
        """Anything to draw (the worker computes the step's forces only then)."""
        return bool(self.kinds) or self.overlaps

    def with_kind(self, kind: str, on: bool) -> GlyphChoice:
        if kind not in GLYPH_KINDS:  # the words of fiberstudio.glyphs.check_kinds (which imports VTK)
            raise ConfigError("forces", kind, "unknown force kind; one of " + ", ".join(GLYPH_KINDS) + " or all")
        kinds = set(self.kinds) | {kind} if on else set(self.kinds) - {kind}
        return GlyphChoice(tuple(k for k in GLYPH_KINDS if k in kinds), self.overlaps, self.fiber)

    def with_overlaps(self, on: bool) -> GlyphChoice:
        return GlyphChoice(self.kinds, bool(on), self.fiber)

    def with_fiber(self, fiber: int | None) -> GlyphChoice:
        return GlyphChoice(self.kinds, self.overlaps, None if fiber is None else int(fiber))


@dataclass(frozen=True)
class Frame:
    """One recorded configuration: after ``step`` steps, and the packing parameters of the next step."""

    step: int
    x: np.ndarray
    r: np.ndarray
    params: dict


class PositionHistory:
    """The frames of one system (appended by the worker thread, read by the GUI thread)."""

    def __init__(self, n_balls: int) -> None:
        self.n_balls = int(n_balls)
        self.enabled = self.n_balls <= HISTORY_BALL_LIMIT
        self._frames: list[Frame] = []
        self._lock = threading.Lock()

    def record(self, step: int, x: np.ndarray, r: np.ndarray, params: dict) -> bool:
        """Keep a copy of the centres after ``step`` steps (if enabled and not full); True if kept.

        ``params`` are the packing parameters the step ``step`` ran with: they become those of the frame before
        (its next step), and this frame's until the next step is recorded (a round's new values are set just
        before its first step)."""
        if not self.enabled:
            return False
        with self._lock:
            last = self._frames[-1] if self._frames else None
            if last is not None and last.step == step - 1:
                self._frames[-1] = replace(last, params=dict(params))
            if len(self._frames) >= HISTORY_MAX_FRAMES or (last is not None and last.step >= step):
                return False
            # the radii change only at a walk restart or the end step: frames with equal radii share one array
            rr = last.r if last is not None and np.array_equal(r, last.r) else np.array(r, copy=True)
            self._frames.append(Frame(int(step), np.array(x, copy=True), rr, dict(params)))
        return True

    def __len__(self) -> int:
        with self._lock:
            return len(self._frames)

    def frame(self, i: int) -> Frame:
        with self._lock:
            return self._frames[int(i)]

    def steps(self) -> list[int]:
        with self._lock:
            return [f.step for f in self._frames]


class HistoryRecorder:
    """A runner observer that records every step's centres into a :class:`PositionHistory`."""

    def __init__(self, history: PositionHistory) -> None:
        self.history = history

    def round_started(self, runner: Any, index: int, rnd: Any) -> None:
        pass

    def step(self, runner: Any, record: Any) -> None:
        pk = runner.packer
        self.history.record(pk.step_count, pk.system.x, pk.system.r, pk.params)

    def round_ended(self, runner: Any, entry: dict) -> None:
        pass

    def finished(self, runner: Any, status: Any) -> None:
        pass


@dataclass
class StepView:
    """The step-by-step mode: the glyphs wanted, the frame replayed (None: live) and the lesson's caption."""

    choice: GlyphChoice = field(default_factory=GlyphChoice)
    frame: int | None = None  #: the history frame shown (None: the live packing)
    caption: str = ""  #: the caption of the lesson preset in the panel ("" for other configurations)
    n_frames: int = 0
    note: str = ""  #: what the slider says about recording

    def preset_chosen(self, name: str) -> None:
        from engine.presets import preset_caption

        self.caption = preset_caption(name)

    def config_opened(self) -> None:
        self.caption = ""

    def new_system(self, n_balls: int, n_fibers: int) -> None:
        """A new system: live again, the fiber kept if it still exists, the recording note."""
        self.frame = None
        self.n_frames = 0
        if self.choice.fiber is not None and self.choice.fiber >= n_fibers:
            self.choice = self.choice.with_fiber(None if n_balls <= ALL_BALLS_LIMIT else 0)
        self.note = history_note(n_balls)

    def frames_recorded(self, n: int) -> None:
        self.n_frames = int(n)

    def scrub(self, i: int | None) -> int | None:
        """Show frame ``i`` (clamped; the last frame or None is live); returns the frame shown."""
        if i is None or self.n_frames == 0 or int(i) >= self.n_frames - 1:
            self.frame = None
        else:
            self.frame = max(0, int(i))
        return self.frame

    def run_started(self) -> None:
        """A run or step goes on: the view is live."""
        self.frame = None

    def fiber_allowed(self, fiber: int | None, n_balls: int) -> bool:
        """Arrows on every ball only for small systems."""
        return fiber is not None or n_balls <= ALL_BALLS_LIMIT
