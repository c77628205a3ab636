"""Named presets: the paper's experiments as ready-made configurations."""

from __future__ import annotations

from engine.config import Config
from engine.errors import ConfigError
from engine.lessons import LESSONS

_TABLE1 = {
    "window": {"size": [100.0, 100.0, 100.0]},
    "fibers": {"count": 100, "length": 50.0, "radius": 5.0},
    "bending": {"kappa1": 10.0, "kappa2": 100.0},
}


def _table1(beta: float) -> dict:
    d = {k: dict(v) for k, v in _TABLE1.items()}
    d["orientation"] = {"beta": beta}
    d["seed"] = 1
    return d


PRESETS: dict[str, tuple[str, dict]] = {
    "fig1": ("Fig. 1: random walks only (10 fibers, l = 300, r = 3, isotropic, kappa1 = 10, kappa2 = 100)", {
        "seed": 1,
        "window": {"size": [100.0, 100.0, 100.0]},
        "fibers": {"count": 10, "length": 300.0, "radius": 3.0},
        "orientation": {"beta": 1.0},
        "bending": {"kappa1": 10.0, "kappa2": 100.0},
        "packing": {"max_steps": 0},
    }),
    "table1-beta0.1": ("Table I, beta = 0.1: 100 fibers, l = 50, r = 5, window 100^3, 44.48 %", _table1(0.1)),
    "table1-beta1": ("Table I, beta = 1 (isotropic): 100 fibers, l = 50, r = 5, window 100^3, 44.48 %", _table1(1.0)),
    "table1-beta10": ("Table I, beta = 10 (girdle): 100 fibers, l = 50, r = 5, window 100^3, 44.48 %", _table1(10.0)),
    # the union of a chain's balls is about 2 % less than its spherocylinder and the shrink end step takes a little
    # more: 74 % of spherocylinder volume is 72.4 % hardcore on the voxels (docs/reproduction.md)
    "fig7-max": ("Fig. 7 maximum: beta = 0.1, aspect ratio 9 (l = 80, r = 5), 74 % fiber volume, schedule dense: "
                 "72.4 % hardcore", {
        "seed": 1,
        "window": {"size": [100.0, 100.0, 100.0]},
        "fibers": {"volume_fraction": 0.74, "length": 80.0, "radius": 5.0},
        "orientation": {"beta": 0.1},
        "bending": {"kappa1": 10.0, "kappa2": 100.0},
        "packing": {"max_steps": 20000, "schedule": "dense"},
    }),
    "chi25-iso": ("The paper's slowest run: aspect ratio 25, isotropic, fiber volume 0.005 s^3, 51.4 %", {
        "seed": 1,
        "window": {"size": [100.0, 100.0, 100.0]},
        # fiber volume pi r^2 l + 4/3 pi r^3 = 5000 with l = 48 r (chi = 25): r = 3.1834
        "fibers": {"volume_fraction": 0.5143, "length": 152.80, "radius": 3.1834},
        "orientation": {"beta": 1.0},
        "bending": {"kappa1": 10.0, "kappa2": 100.0},
    }),
}


def _lesson_presets() -> dict[str, tuple[str, dict]]:
    """The lessons of ``engine.lessons`` as presets: their chains (``fibers.initial``) and settings."""
    out = {}
    for name, lesson in LESSONS.items():
        d = {k: dict(v) for k, v in lesson.config.items()}
        d.setdefault("fibers", {})["initial"] = name
        d["seed"] = 1
        out[name] = (lesson.title, d)
    return out


PRESETS.update(_lesson_presets())


def preset_caption(name: str) -> str:
    """The one-paragraph caption of a lesson preset (``lesson-*``, shown in the GUI); "" for the others."""
    lesson = LESSONS.get(name)
    return lesson.caption if lesson is not None else ""


def preset_names() -> list[str]:
    """Names of every preset, in a stable order."""
    return list(PRESETS)


def preset_description(name: str) -> str:
    return PRESETS[name][0]


def preset(name: str) -> Config:
    """Return the configuration of a named preset.

    Raises
    ------
    ConfigError
        If the name is unknown (key ``preset``).
    """
    if name not in PRESETS:
        raise ConfigError("preset", name, "unknown preset; one of " + ", ".join(PRESETS))
    return Config(PRESETS[name][1])
