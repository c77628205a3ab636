"""Reference screenshots: ``python -m fiberstudio.screenshots [--out screenshots]``.

Renders a fixed list of scenes (`SHOTS`) off-screen to ``OUT/<name>.png`` at `SIZE`. Every scene is rebuilt
deterministically from a preset and its seed: the random walk (`engine.randomwalk.random_walk`) and, for the
packed scenes, the force-biased packing of the paper's Table I systems (`engine.packer.Packer`: ``run()`` then
``finish()``, the same as ``fiberstudio pack``). ``tests/test_screenshots.py`` renders the same scenes again and
compares them with the committed images.

If the packer is not importable, the packed scenes are skipped (reported on stderr) and only the random-walk
scenes are written.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from engine.system import FiberSystem

SIZE = (640, 480)


@dataclass(frozen=True)
class Shot:
    """One reference scene: a preset, packed or not, and the render options."""

    name: str
    preset: str
    packed: bool
    options: dict[str, Any] = field(default_factory=dict)
    description: str = ""


SHOTS: tuple[Shot, ...] = (
    Shot("fig1-walks-unwrapped-fiber", "fig1", False, {"color_by": "fiber", "mode": "unwrapped"},
         "Fig. 1: ten random walks (l = 300, r = 3) as stored, continuous across the window faces"),
    Shot("fig1-walks-wrapped-orientation", "fig1", False, {"color_by": "orientation", "mode": "wrapped"},
         "Fig. 1 walks cut at the window faces, coloured by local direction (x red, y green, z blue)"),
    Shot("table1-beta1-walk-overlap", "table1-beta1", False, {"color_by": "overlap", "mode": "wrapped"},
         "Table I, beta = 1: the soft-core random walk before packing, coloured by overlap"),
    Shot("table1-beta1-walk-balls", "table1-beta1", False, {"color_by": "fiber", "mode": "wrapped", "balls": True},
         "Table I, beta = 1: the random walk as balls"),
    Shot("table1-beta0.1-packed-fiber", "table1-beta0.1", True, {"color_by": "fiber", "mode": "wrapped"},
         "Table I, beta = 0.1 (aligned with z), packed hardcore system"),
    Shot("table1-beta1-packed-fiber", "table1-beta1", True, {"color_by": "fiber", "mode": "wrapped"},
         "Table I, beta = 1 (isotropic), packed hardcore system"),
    Shot("table1-beta10-packed-orientation", "table1-beta10", True,
         {"color_by": "orientation", "mode": "wrapped"},
         "Table I, beta = 10 (girdle in the xy plane), packed, coloured by local direction"),
    Shot("table1-beta1-packed-balls", "table1-beta1", True, {"color_by": "fiber", "mode": "wrapped", "balls": True},
         "Table I, beta = 1, packed, shown as the chain-of-balls model"),
    Shot("table1-beta1-packed-radius", "table1-beta1", True, {"color_by": "radius", "mode": "wrapped"},
         "Table I, beta = 1, packed: radii after the shrink end step"),
)


def packer_available() -> bool:
    """Whether `engine.packer.Packer` can be imported."""
    try:
        from engine.packer import Packer  # noqa: F401
    except ImportError:
        return False
    return True


def build_system(preset: str, packed: bool) -> FiberSystem:
    """The system of a preset: its random walk, packed and finished if ``packed``."""
    from engine.presets import preset as get_preset
    from engine.randomwalk import random_walk

    cfg = get_preset(preset)
    system = random_walk(cfg)
    if packed:
        from engine.packer import Packer

        packer = Packer(system, cfg)
        packer.run()
        packer.finish()
        system = packer.system
    return system


class SystemCache:
    """Systems built once per ``(preset, packed)`` for a series of shots."""

    def __init__(self) -> None:
        self._systems: dict[tuple[str, bool], FiberSystem] = {}

    def get(self, preset: str, packed: bool) -> FiberSystem:
        key = (preset, packed)
        if key not in self._systems:
            self._systems[key] = build_system(preset, packed)
        return self._systems[key]


def render_shot(shot: Shot, cache: SystemCache | None = None, size: tuple[int, int] = SIZE) -> np.ndarray:
    """Render one shot off-screen; returns the (h, w, 3) uint8 frame."""
    from fiberstudio.render import render_image

    system = (cache or SystemCache()).get(shot.preset, shot.packed)
    return render_image(system, size=size, **shot.options)


def main(argv: list[str] | None = None) -> int:
    """Write every reference screenshot; returns the exit code."""
    p = argparse.ArgumentParser(prog="python -m fiberstudio.screenshots", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="screenshots", help="output folder (default screenshots)")
    p.add_argument("--only", nargs="*", metavar="NAME", help="render only these shots")
    p.add_argument("--no-packed", action="store_true", help="skip the packed scenes (no packing)")
    args = p.parse_args(argv)

    from fiberstudio.render import write_png

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shots = [s for s in SHOTS if not args.only or s.name in args.only]
    unknown = set(args.only or ()) - {s.name for s in SHOTS}
    if unknown:
        print(f"error: only: unknown shot(s) {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    can_pack = packer_available()
    if not can_pack and any(s.packed for s in shots):
        print("note: engine.packer is not available; packed scenes skipped", file=sys.stderr)
    cache = SystemCache()
    for shot in shots:
        if shot.packed and (args.no_packed or not can_pack):
            continue
        t0 = time.perf_counter()
        img = render_shot(shot, cache)
        path = write_png(img, out / f"{shot.name}.png")
        print(f"wrote {path} ({time.perf_counter() - t0:.1f} s): {shot.description}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
