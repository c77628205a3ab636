"""Model configuration: every parameter of SPEC 5 with the paper's defaults.

The configuration is a plain nested ``dict`` validated against :data:`SCHEMA`,
a table of every key with its type, default, allowed range, unit and a
one-sentence help text. The GUI builds its parameter panel from the same
table, so the CLI and the GUI give the same message for the same bad value.

A :class:`Config` wraps the validated dict and gives attribute access to the
five tables (``cfg.window``, ``cfg.fibers``, ``cfg.orientation``,
``cfg.bending``, ``cfg.packing``) plus ``cfg.estimators`` and ``cfg.seed``.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from engine.errors import ConfigError
from engine.files import atomic_write
from engine.lessons import LESSON_NAMES
from engine.schedule import DEFAULT_SCHEDULE, SCHEDULES

# --------------------------------------------------------------------------
# schema

DIST_PARAMS: dict[str, tuple[str, ...]] = {
    "fixed": ("value",),
    "normal": ("mean", "sd"),
    "lognormal": ("mean", "sd"),
    "gamma": ("mean", "sd"),
    "uniform": ("low", "high"),
    "weibull": ("shape", "scale"),
}

AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class Field:
    """Metadata of one configuration key."""

    key: str
    kind: str  # float | int | str | vec3 | pair | dist | axis | seed | optfloat | optint
    default: Any
    help: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    shapes_fibers: bool = False  # changing it needs a new random walk
    extra: dict = field(default_factory=dict)

    @property
    def group(self) -> str:
        return self.key.split(".")[0] if "." in self.key else "general"

    @property
    def name(self) -> str:
        return self.key.split(".")[-1]

    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lo = "-inf" if self.lo is None else _fmt(self.lo)
        hi = "inf" if self.hi is None else _fmt(self.hi)
        left = "(" if (self.lo_open or self.lo is None) else "["
        right = ")" if (self.hi_open or self.hi is None) else "]"
        return f"{left}{lo}, {hi}{right}"


def _fmt(v: float) -> str:
    if isinstance(v, int) and not isinstance(v, bool):
        return str(v)  # exact, e.g. the seed's 2^63 - 1
    if float(v).is_integer() and abs(v) < 1e15:
        return str(int(v))
    return repr(float(v))


SCHEMA: tuple[Field, ...] = (
    Field("seed", "seed", 0, "Seed of the random generator; the same seed gives the same fibers and packing.",
          lo=0, hi=2**63 - 1, shapes_fibers=True),
    # window
    Field("window.size", "vec3", [100.0, 100.0, 100.0],
          "Side lengths of the periodic window [0,wx)x[0,wy)x[0,wz); a single number makes a cube.",
          unit="length", lo=0.0, lo_open=True, hi=1e9, shapes_fibers=True),
    # fibers
    Field("fibers.count", "optint", 100,
          "Number of fibers; give either this or fibers.volume_fraction.",
          lo=0, hi=10_000_000, shapes_fibers=True),
    Field("fibers.volume_fraction", "optfloat", None,
          "Target analytic volume fraction: fibers are added until their summed spherocylinder volume reaches it.",
          lo=0.0, hi=1.5, shapes_fibers=True),
    Field("fibers.length", "dist", 50.0,
          "Centre-line length of a fiber: a number, or a table {dist = ..., ...} of a distribution truncated to > 0.",
          unit="length", lo=0.0, lo_open=True, hi=1e9, shapes_fibers=True),
    Field("fibers.radius", "dist", 5.0,
          "Ball radius: a number, or a table {dist = ..., ...} of a distribution truncated to > 0.",
          unit="length", lo=0.0, lo_open=True, hi=1e9, shapes_fibers=True),
    Field("fibers.radius_mode", "str", "fixed",
          "How radii vary: one fixed value, one draw per fiber, or a smooth variation along each chain.",
          choices=("fixed", "per_fiber", "per_point"), shapes_fibers=True),
    Field("fibers.initial", "str", "random_walk",
          "Initial chains: the random walk (SPEC 2), or the hand-placed chains of a lesson (engine/lessons.py: only "
          "window.size and fibers.radius are then used of the walk's keys).",
          choices=("random_walk",) + LESSON_NAMES, shapes_fibers=True),
    Field("fibers.radius_correlation", "float", 10.0,
          "Correlation length of the per_point radius variation, in units of the mean radius.",
          unit="x mean radius", lo=0.0, lo_open=True, hi=1e6, shapes_fibers=True),
    # orientation
    Field("orientation.beta", "float", 1.0,
          "Beta orientation parameter: 1 is isotropic, < 1 concentrates on the axis, > 1 on the plane normal to it.",
          lo=0.0, lo_open=True, hi=1e6, shapes_fibers=True),
    Field("orientation.axis", "axis", "z",
          "Axis of the beta distribution: 'x', 'y', 'z' or a 3-vector.", shapes_fibers=True),
    Field("orientation.tensor", "tensor", None,
          "Instead of beta and axis: the main orientations' second-order tensor [[a11, a12, a13], [a12, a22, a23], "
          "[a13, a23, a33]] (symmetric, positive semi-definite, trace 1), drawn from the angular central Gaussian "
          "that has it (engine/tensor.py).", shapes_fibers=True),
    # bending
    Field("bending.kappa1", "float", 10.0,
          "vMF reliability to the main fiber orientation (global bending); 0 leaves the walk free.",
          lo=0.0, hi=1e6, shapes_fibers=True),
    Field("bending.kappa2", "float", 100.0,
          "vMF reliability to the previous step (smoothness of the bending); 0 gives no memory.",
          lo=0.0, hi=1e6, shapes_fibers=True),
    # packing
    Field("packing.rho", "float", 0.2,
          "Weight of the recover forces against the repulsion in each step.", lo=0.0, hi=1.0),
    Field("packing.spring_friction", "pair", [0.05, 0.10],
          "Friction break points (ds, de) of the spring force, as relative length changes.",
          lo=0.0, hi=10.0),
    Field("packing.angle_friction_deg", "pair", [0.1, 0.2],
          "Friction break points (as, ae) of the angle force, as angle changes in degrees.",
          unit="deg", lo=0.0, hi=180.0),
    Field("packing.related_path", "int", 5,
          "Balls of one fiber at most this many steps apart along the chain never repel.",
          lo=0, hi=1000),
    Field("packing.max_step", "float", 0.1,
          "Largest displacement of a ball in one step (F_max), as a fraction of the smallest radius.",
          unit="x r_min", lo=0.0, lo_open=True, hi=100.0),
    Field("packing.stop_factor", "float", 0.002,
          "Converged when the summed force is below stop_factor x window side x fiber count.",
          lo=0.0, lo_open=True, hi=1e3),
    Field("packing.stop_on", "str", "net",
          "Stop on the net displacement (paper) or on the sum of the repulsion and recover strengths (stricter).",
          choices=("net", "strengths")),
    Field("packing.schedule", "schedule", DEFAULT_SCHEDULE,
          "Packing schedule: the paper's scheme alone ('paper'), or 'auto' (the default): the paper's scheme, then "
          "pushes that resolve the overlaps it leaves; or another named schedule, or a table of rounds of one's own.",
          choices=tuple(SCHEDULES)),
    Field("packing.max_steps", "int", 10000,
          "Give up after this many steps (status not_converged); 0 means random walk only.",
          lo=0, hi=100_000_000),
    Field("packing.max_overlap", "float", 0.1,
          "Accept only if the largest overlap is below this fraction of the smallest radius.",
          unit="x r_min", lo=0.0, lo_open=True, hi=10.0),
    Field("packing.end_step", "str", "shrink",
          "Final step: shrink radii by half the overlap (paper), repulsion-only rounds, or none.",
          choices=("shrink", "repulsion", "none")),
    Field("packing.softshell", "float", 1.0,
          "Softshell ratio s: overlap is s(r_p + r_q) - d; s < 1 allows partial overlap, s > 1 keeps a gap.",
          lo=0.0, lo_open=True, hi=10.0),
    Field("packing.min_gap", "float", 0.0,
          "Smallest surface-to-surface distance between non-related balls after packing (a length; 0 = touching "
          "allowed): the acceptance test and the end step keep at least this gap, e.g. for a finite-element mesh.",
          unit="length", lo=0.0, hi=1e9),
    Field("packing.orientation_force", "float", 0.0,
          "Beyond the paper: weight of a force on the fiber ends pulling the chord back toward its main orientation "
          "(0 = off).",
          lo=0.0, hi=10.0),
    Field("packing.orientation_friction_deg", "pair", [0.5, 2.0],
          "Friction break points of the orientation force, as chord angle deviations in degrees.",
          unit="deg", lo=0.0, hi=180.0),
    Field("packing.orientation_mode", "str", "direction",
          "What the orientation force holds: the main orientation itself (direction), or only its angle to the "
          "orientation axis, leaving the fiber free to turn about the axis (polar).",
          choices=("direction", "polar")),
    Field("packing.translation_gain", "float", 0.0,
          "Beyond the paper (opt-in): each fiber also moves by this multiple of its balls' mean displacement of the "
          "step, so a pushed fiber moves away as a whole instead of bending at the contact (0 = the paper's scheme).",
          lo=0.0, hi=100.0),
    Field("packing.momentum", "float", 0.0,
          "Beyond the paper (opt-in): accelerated relaxation, each ball keeps this fraction of its last move while "
          "the force does not oppose it (0 = the paper's scheme; same stop and acceptance tests).",
          lo=0.0, hi=0.99),
    # estimators
    Field("estimators.every", "int", 10,
          "Record the estimators every this many steps (force strengths are recorded every step); "
          "0 = only at the start and end.",
          lo=0, hi=100_000_000),
    Field("estimators.voxel_size", "float", 0.0,
          "Voxel side for the measured volume fraction, at most half the smallest window side; 0 picks the "
          "smallest radius / 5 (at most 256^3 voxels).",
          unit="length", lo=0.0, hi=1e9),
    # analysis of the packed configuration
    Field("analysis.contact_distance", "optfloat", None,
          "Two fibers are in contact where their surfaces are at most this far apart (a length); empty: 5 % of the "
          "mean radius.", unit="length", lo=0.0, hi=1e9),
)

FIELDS: dict[str, Field] = {f.key: f for f in SCHEMA}
GROUPS: tuple[str, ...] = ("window", "fibers", "orientation", "bending", "packing", "estimators", "analysis")


def default_dict() -> dict:
    """Return a fresh nested dict with every default value."""
    out: dict = {}
    for f in SCHEMA:
        _set_dotted(out, f.key, copy.deepcopy(f.default))
    return out


def _set_dotted(d: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    for p in parts[:-1]:
        d = d.setdefault(p, {})
    d[parts[-1]] = value


def _get_dotted(d: dict, key: str) -> Any:
    for p in key.split("."):
        d = d[p]
    return d


# --------------------------------------------------------------------------
# value checking


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(v: float) -> bool:
    """``math.isfinite`` that is False (instead of raising) for integers too large for a float."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _check_range(f: Field, v: float, key: str | None = None) -> None:
    key = key or f.key
    if not _finite(v):
        raise ConfigError(key, v, f"must be a finite number in {f.range_text()}")
    bad = False
    if f.lo is not None and (v < f.lo or (f.lo_open and v == f.lo)):
        bad = True
    if f.hi is not None and (v > f.hi or (f.hi_open and v == f.hi)):
        bad = True
    if bad:
        raise ConfigError(key, v, f"must be in {f.range_text()}")


def _check_float(f: Field, v: Any, key: str | None = None) -> float:
    key = key or f.key
    if not _is_number(v):
        raise ConfigError(key, v, f"must be a number in {f.range_text()}")
    if not _finite(v):
        raise ConfigError(key, v, f"must be a finite number in {f.range_text()}")
    v = float(v)
    _check_range(f, v, key)
    return v


def _check_int(f: Field, v: Any, key: str | None = None) -> int:
    key = key or f.key
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if not isinstance(v, int) or isinstance(v, bool):
        raise ConfigError(key, v, f"must be an integer in {f.range_text()}")
    _check_range(f, v, key)
    return int(v)


def _check_dist(f: Field, v: Any) -> float | dict:
    if _is_number(v):
        return _check_float(f, v)
    if not isinstance(v, dict):
        raise ConfigError(f.key, v, "must be a positive number or a table {dist = ..., ...}")
    if "dist" not in v:
        raise ConfigError(f.key + ".dist", None, "is missing; one of " + ", ".join(DIST_PARAMS))
    name = v["dist"]
    if not isinstance(name, str) or name not in DIST_PARAMS:
        raise ConfigError(f.key + ".dist", name, "must be one of " + ", ".join(repr(d) for d in DIST_PARAMS))
    want = DIST_PARAMS[name]
    out: dict = {"dist": name}
    for k in v:
        if k != "dist" and k not in want:
            raise ConfigError(f"{f.key}.{k}", v[k], f"unknown key for dist {name!r}; expected " + ", ".join(want))
    for k in want:
        if k not in v:
            raise ConfigError(f"{f.key}.{k}", None, f"is required for dist {name!r}")
        val = v[k]
        sub = f"{f.key}.{k}"
        if not _is_number(val) or not _finite(val):
            raise ConfigError(sub, val, "must be a finite number")
        val = float(val)
        if k in ("mean", "value", "shape", "scale", "high") and val <= 0:
            raise ConfigError(sub, val, "must be > 0")
        if k in ("sd", "low") and val < 0:
            raise ConfigError(sub, val, "must be >= 0")
        if val > 1e9:
            raise ConfigError(sub, val, "must be <= 1e9")
        out[k] = val
    if name == "uniform" and out["low"] >= out["high"]:
        raise ConfigError(f"{f.key}.high", out["high"], f"must be greater than low ({out['low']})")
    if name in ("lognormal", "gamma") and out["sd"] <= 0:
        raise ConfigError(f"{f.key}.sd", out["sd"], f"must be > 0 for dist {name!r}")
    return out


def _check_value(f: Field, v: Any) -> Any:
    k = f.kind
    if k == "float":
        return _check_float(f, v)
    if k == "int":
        return _check_int(f, v)
    if k == "seed":
        return _check_int(f, v)
    if k == "optint":
        return None if v is None else _check_int(f, v)
    if k == "optfloat":
        return None if v is None else _check_float(f, v)
    if k == "str":
        if not isinstance(v, str) or v not in f.choices:
            raise ConfigError(f.key, v, f"must be {f.range_text()}")
        return v
    if k == "vec3":
        if _is_number(v):
            v = [v, v, v]
        if not isinstance(v, (list, tuple)) or len(v) != 3:
            raise ConfigError(f.key, v, "must be a number or a list of 3 numbers")
        return [_check_float(f, c) for c in v]
    if k == "pair":
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise ConfigError(f.key, v, "must be a list of 2 numbers [start, end]")
        a, b = (_check_float(f, c) for c in v)
        if not a < b:
            raise ConfigError(f.key, list(v), "start must be smaller than end")
        return [a, b]
    if k == "dist":
        return _check_dist(f, v)
    if k == "schedule":
        from engine.schedule import check_schedule

        return check_schedule(v, f.key)
    if k == "tensor":
        if v is None:
            return None
        from engine.tensor import check_tensor

        return check_tensor(v, f.key)
    if k == "axis":
        if isinstance(v, str):
            if v not in AXES:
                raise ConfigError(f.key, v, "must be 'x', 'y', 'z' or a 3-vector")
            return v
        if not isinstance(v, (list, tuple)) or len(v) != 3 or not all(_is_number(c) and _finite(c) for c in v):
            raise ConfigError(f.key, v, "must be 'x', 'y', 'z' or a 3-vector")
        vv = [float(c) for c in v]
        n = math.sqrt(sum(c * c for c in vv))
        if not math.isfinite(n) or n == 0:
            raise ConfigError(f.key, v, "must be a non-zero finite 3-vector")
        return vv
    raise AssertionError(k)


def validate(d: dict) -> dict:
    """Validate a nested config dict and return a normalized copy.

    Missing keys take their defaults; unknown keys and bad values raise
    :class:`ConfigError` naming the dotted key, the value and the allowed range.
    """
    if not isinstance(d, dict):
        raise ConfigError("config", d, "must be a table")
    # unknown keys
    for top, val in d.items():
        if top == "seed":
            continue
        if top not in GROUPS:
            raise ConfigError(str(top), val, "unknown key; expected seed or one of the tables " + ", ".join(GROUPS))
        if not isinstance(val, dict):
            raise ConfigError(str(top), val, "must be a table")
        for sub in val:
            key = f"{top}.{sub}"
            if key not in FIELDS:
                names = ", ".join(f.name for f in SCHEMA if f.group == top)
                raise ConfigError(key, val[sub], f"unknown key; [{top}] takes {names}")
    out = default_dict()
    fib = d.get("fibers", {})
    if "volume_fraction" in fib and "count" not in fib:
        out["fibers"]["count"] = None
    orient = d.get("orientation", {})
    if orient.get("tensor") is not None:
        # a normalized config with a tensor holds beta = axis = None (Config.to_dict): those are not set
        orient = {k: v for k, v in orient.items() if not (k in ("beta", "axis") and v is None)}
        d = {**d, "orientation": orient}
        both = [k for k in ("beta", "axis") if orient.get(k) is not None]
        if both:
            raise ConfigError("orientation.tensor", orient["tensor"],
                              "give either orientation.tensor or orientation.beta and orientation.axis, not both "
                              f"(orientation.{both[0]} is also set)")
    for f in SCHEMA:
        try:
            v = _get_dotted(d, f.key)
        except KeyError:
            v = _get_dotted(out, f.key)
        _set_dotted(out, f.key, _check_value(f, v))
    if out["orientation"]["tensor"] is not None:  # the tensor replaces beta and the axis
        out["orientation"]["beta"] = None
        out["orientation"]["axis"] = None
    _cross_checks(out)
    return out


def _cross_checks(d: dict) -> None:
    fib = d["fibers"]
    if fib["count"] is None and fib["volume_fraction"] is None:
        raise ConfigError("fibers.count", None, "give fibers.count or fibers.volume_fraction")
    if fib["count"] is not None and fib["volume_fraction"] is not None:
        raise ConfigError("fibers.volume_fraction", fib["volume_fraction"],
                          "give either fibers.count or fibers.volume_fraction, not both")
    if fib["radius_mode"] == "fixed" and isinstance(fib["radius"], dict) and fib["radius"]["dist"] != "fixed":
        raise ConfigError("fibers.radius_mode", "fixed",
                          "is 'fixed' but fibers.radius is a distribution; use 'per_fiber' or 'per_point'")
    pk = d["packing"]
    s = pk["softshell"]
    if pk["end_step"] == "shrink" and pk["max_overlap"] > 2.0 * s:
        # accepted overlaps stay below max_overlap r_min, and shrink takes overlap / (2 softshell) off a radius
        raise ConfigError("packing.max_overlap", pk["max_overlap"],
                          f"must be at most 2 x softshell = {_fmt(2.0 * s)} with end_step = 'shrink' (the radii "
                          "shrunk by half the accepted overlap must stay positive); or use end_step = 'repulsion'")
    rmax = max_radius_bound(fib["radius"])
    reach = 2.0 * s * rmax + pk["min_gap"]
    for i, ax in enumerate("xyz"):
        w = d["window"]["size"][i]
        if w < 2.0 * reach:
            gap = " + min_gap" if pk["min_gap"] else ""
            raise ConfigError(
                "window.size", d["window"]["size"],
                f"side {ax} = {_fmt(w)} is below twice the interaction distance "
                f"2 x (softshell x 2 r_max{gap}) = {_fmt(2*reach)}")
    _check_static_ball_count(d)
    h = d["estimators"]["voxel_size"]
    side = min(d["window"]["size"])
    if h > side / 2.0:  # fewer than two voxels across the window: a 1e6 side measured a volume fraction of 0
        raise ConfigError("estimators.voxel_size", h,
                          f"is larger than half the smallest window side ({_fmt(side)}): the volume-fraction image "
                          "would have fewer than two voxels across it; leave it 0 for the default (the smallest "
                          "radius / 5, coarsened to at most 256^3)")
    if h > 0:  # the same test as voxel.grid_shape, named by its dotted key here
        for i, ax in enumerate("xyz"):
            w = d["window"]["size"][i]
            q = w / h
            if not math.isfinite(q) or q > 2.0**31:
                raise ConfigError("estimators.voxel_size", h,
                                  f"is too small for the window: side {ax} = {_fmt(w)} would have {q:.3g} voxels, "
                                  "more than 2^31 per axis")
        total = math.prod(max(1.0, round(w / h)) for w in d["window"]["size"])
        if total > MAX_ESTIMATOR_VOXELS:
            # every estimator record counts this image (in slabs of bits, no image kept): about a nanosecond a
            # voxel, so 2^32 voxels take seconds a record and 1e15 would never end
            raise ConfigError("estimators.voxel_size", h,
                              f"is too small for the window: the volume-fraction image would have {total:.3g} voxels, "
                              f"more than {MAX_ESTIMATOR_VOXELS:.3g} (2^32, about 1600^3); leave it 0 for the default "
                              "(the smallest radius / 5, coarsened to at most 256^3)")


# --------------------------------------------------------------------------
# size of the random walk

MAX_ESTIMATOR_VOXELS = 2**32  # voxels of the estimators' volume-fraction image, at most (a configured voxel_size)
MAX_BALLS = 2**31 - 1  # the cell and pair lists index balls with 32-bit integers
MAX_BALLS_TEXT = "2^31 - 1: the engine indexes balls with 32-bit integers"


def balls_per_fiber(length: float, radius: float) -> float:
    """Balls of one chain of the random walk, ``floor(2 l / r + 0.5) + 1`` (SPEC 2), as a float.

    It is computed in float64 and never overflows: it is ``inf`` (or ``nan`` for ``inf / inf``) where the count
    would not fit an integer. ``randomwalk.check_ball_count`` is the array version.
    """
    q = 2.0 * float(length) / float(radius) + 0.5
    return float(math.floor(q)) + 1.0 if math.isfinite(q) else q


def _count_text(v: float) -> str:
    if math.isnan(v):
        return "an undefined (nan) number of"
    if math.isinf(v):
        return "infinitely many"
    if v < 1e15:
        return f"{int(v):,}"
    return f"{v:.3g}"


def ball_count_key(fib: dict, window, n_fibers: float, per_fiber: float, length: float, radius: float) -> str:
    """The key to blame for a random walk with too many balls.

    ``per_fiber`` is the ball count of the worst chain (length ``length``, radius ``radius``), ``n_fibers`` the
    fiber count. When the chain's own count is the larger factor (or alone too large, or not finite) the key is
    ``fibers.length`` or ``fibers.radius``: the one that is further from the window's scale (a fiber much longer
    than the window, or a radius tiny against it). Otherwise it is the fiber count: ``fibers.count``, or
    ``fibers.volume_fraction`` when the count follows from it.
    """
    if not (math.isfinite(per_fiber) and per_fiber <= MAX_BALLS and per_fiber < n_fibers):
        if not _finite(length):
            return "fibers.length"
        w = min(float(c) for c in window)
        with_length = length / w
        with_radius = w / radius if radius > 0 else math.inf
        return "fibers.length" if with_length >= with_radius else "fibers.radius"
    return "fibers.count" if fib.get("count") is not None else "fibers.volume_fraction"


def ball_count_reason(total: float, n_fibers: float, per_fiber: float, length: float, radius: float,
                      limit: int, limit_text: str, radius_name: str = "radius", at_least: bool = False) -> str:
    """The reason of the ConfigError for a random walk with too many balls (one line).

    ``at_least``: the counts are those of the fibers drawn so far (a ``volume_fraction`` that needs more).
    """
    nf = _count_text(n_fibers)
    need = "at least " if at_least and math.isfinite(total) else ""
    return (f"the random walk would need {need}{_count_text(total)} balls for {'the first ' if at_least else ''}"
            f"{nf} fiber{'s' if n_fibers != 1 else ''} "
            f"(the largest chain, length {length:.6g} and {radius_name} {radius:.6g}, has "
            f"floor(2 l / r + 0.5) + 1 = {_count_text(per_fiber)} balls); the limit is {limit:,} balls "
            f"({limit_text}); use a larger radius, shorter or fewer fibers")


def _fixed_value(spec: float | dict) -> float | None:
    if not isinstance(spec, dict):
        return float(spec)
    return float(spec["value"]) if spec["dist"] == "fixed" else None


def _check_static_ball_count(d: dict) -> None:
    """Refuse, before any random draw, a fixed length and radius that give more than MAX_BALLS balls.

    Only fixed (non-random) lengths and radii are checked here: the random walk checks the drawn values against
    the same bound and the machine's memory (``randomwalk.check_ball_count``). With ``volume_fraction`` the fiber
    count is estimated from below (target volume / one fiber's volume), so nothing valid is refused.
    """
    fib = d["fibers"]
    length = _fixed_value(fib["length"])
    radius = _fixed_value(fib["radius"])
    if length is None or radius is None:
        return
    if fib["count"] is not None:
        nf = float(fib["count"])
    else:
        vf = float(fib["volume_fraction"])
        if vf <= 0.0:
            return
        vol = math.pi * radius**2 * length + 4.0 / 3.0 * math.pi * radius**3  # randomwalk.fiber_volume
        target = vf * math.prod(d["window"]["size"])
        nf = max(1.0, target / vol) if vol > 0 else math.inf
    if nf <= 0:
        return
    per = balls_per_fiber(length, radius)
    total = nf * per
    if math.isfinite(total) and total <= MAX_BALLS:
        return
    key = ball_count_key(fib, d["window"]["size"], nf, per, length, radius)
    raise ConfigError(key, _get_dotted(d, key),
                      ball_count_reason(total, nf, per, length, radius, MAX_BALLS, MAX_BALLS_TEXT))


def max_radius_bound(radius: float | dict) -> float:
    """Largest radius a radius spec is expected to give (for the window check).

    For unbounded distributions this is mean + 4 sd; the packer checks the
    realized radii again after the random walk.
    """
    if not isinstance(radius, dict):
        return float(radius)
    d = radius["dist"]
    if d == "fixed":
        return radius["value"]
    if d == "uniform":
        return radius["high"]
    if d == "weibull":
        return radius["scale"] * 2.0
    return radius["mean"] + 4.0 * radius["sd"]


def mean_of(spec: float | dict) -> float:
    """Mean of a length/radius spec (before truncation)."""
    if not isinstance(spec, dict):
        return float(spec)
    d = spec["dist"]
    if d == "fixed":
        return spec["value"]
    if d == "uniform":
        return 0.5 * (spec["low"] + spec["high"])
    if d == "weibull":
        return spec["scale"] * math.gamma(1.0 + 1.0 / spec["shape"])
    return spec["mean"]


# --------------------------------------------------------------------------
# Config object


class _Table:
    """Attribute view on one table of the config dict (read and write)."""

    def __init__(self, data: dict, name: str) -> None:
        object.__setattr__(self, "_data", data)
        object.__setattr__(self, "_name", name)

    def __getattr__(self, item: str) -> Any:
        try:
            return self._data[item]
        except KeyError:
            raise AttributeError(f"{self._name}.{item}") from None

    def __setattr__(self, item: str, value: Any) -> None:
        key = f"{self._name}.{item}"
        if key not in FIELDS:
            raise ConfigError(key, value, "unknown key")
        self._data[item] = _check_value(FIELDS[key], value)

    def as_dict(self) -> dict:
        return copy.deepcopy(self._data)

    def __repr__(self) -> str:
        return f"<{self._name} {self._data}>"


class Config:
    """A validated configuration.

    Parameters
    ----------
    data : dict, optional
        Nested config dict (as in TOML); missing keys take their defaults.
    """

    def __init__(self, data: dict | None = None) -> None:
        self._data = validate(data or {})

    # tables
    @property
    def seed(self) -> int:
        return self._data["seed"]

    @seed.setter
    def seed(self, v: int) -> None:
        self._data["seed"] = _check_value(FIELDS["seed"], v)

    def __getattr__(self, item: str) -> _Table:
        if item in GROUPS:
            return _Table(self._data[item], item)
        raise AttributeError(item)

    # conversion
    def to_dict(self) -> dict:
        """Return a deep copy of the normalized nested dict."""
        return copy.deepcopy(self._data)

    def copy(self) -> Config:
        return Config(self.to_dict())

    def get(self, key: str) -> Any:
        """Value of a dotted key (``"packing.rho"``)."""
        if key not in FIELDS:
            raise ConfigError(key, None, "unknown key")
        return copy.deepcopy(_get_dotted(self._data, key))

    def with_values(self, values: dict[str, Any]) -> Config:
        """Return a new config with dotted keys replaced (validated)."""
        d = self.to_dict()
        for k, v in values.items():
            if k not in FIELDS and not is_dist_subkey(k):
                raise ConfigError(k, v, "unknown key")
            if k == "fibers.volume_fraction" and v is not None:
                d["fibers"]["count"] = None
            if k == "fibers.count" and v is not None:
                d["fibers"]["volume_fraction"] = None
            if k == "orientation.tensor" and v is not None:
                d["orientation"]["beta"] = d["orientation"]["axis"] = None
            if k in ("orientation.beta", "orientation.axis") and v is not None:
                d["orientation"]["tensor"] = None
            if is_dist_subkey(k) and not isinstance(_get_dotted(d, k.rsplit(".", 1)[0]), dict):
                parent = k.rsplit(".", 1)[0]
                raise ConfigError(k, v, f"{parent} is a number, not a table; set {parent} = {{dist = ..., ...}}")
            _set_dotted(d, k, v)
        return Config(_strip_none(d))

    @property
    def axis(self) -> tuple[float, float, float]:
        """The orientation axis as a unit 3-vector.

        With ``orientation.tensor`` it is the tensor's most distinct eigenvector (the eigenvalue farthest from
        1/3: the fibers' direction of a uniaxial target, the normal of a planar one), the axis of beta-hat.
        """
        t = self._data["orientation"].get("tensor")
        if t is not None:
            import numpy as np

            w, v = np.linalg.eigh(np.asarray(t, dtype=np.float64))
            c = v[:, int(np.argmax(np.abs(w - 1.0 / 3.0)))]
            c = c if c[int(np.argmax(np.abs(c)))] > 0 else -c
            return (float(c[0]), float(c[1]), float(c[2]))
        a = self._data["orientation"]["axis"]
        v = AXES[a] if isinstance(a, str) else a
        n = math.sqrt(sum(c * c for c in v))
        return (v[0] / n, v[1] / n, v[2] / n)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Config) and self._data == other._data

    def __repr__(self) -> str:
        return f"Config({self._data!r})"


def is_dist_subkey(k: str) -> bool:
    """True for a dotted key into a distribution table, such as ``fibers.length.mean``."""
    parts = k.split(".")
    return len(parts) == 3 and ".".join(parts[:2]) in FIELDS and FIELDS[".".join(parts[:2])].kind == "dist"


def _strip_none(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and k in GROUPS:
            out[k] = {kk: vv for kk, vv in v.items() if vv is not None}
        elif v is not None:
            out[k] = v
    return out


# --------------------------------------------------------------------------
# TOML


def read_input_file(path: str | Path) -> str:
    """The text of an input file (UTF-8); a missing or unreadable file is a ConfigError keyed by its path."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(p), None, "file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(str(p), None, f"cannot read file: {e}") from None


def load_toml(path: str | Path) -> Config:
    """Read and validate a TOML config file."""
    return loads_toml(read_input_file(path), name=str(Path(path)))


def loads_toml(text: str, name: str = "config") -> Config:
    """Parse and validate TOML text."""
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError) as e:  # ValueError: integers beyond the int-string limit
        raise ConfigError(name, None, f"invalid TOML: {e}") from None
    return Config(data)


def dumps_toml(cfg: Config) -> str:
    """Serialize a config to TOML text (round-trips through :func:`loads_toml`)."""
    import tomli_w  # small, pure-python writer; tomllib only reads

    return tomli_w.dumps(_strip_none(cfg.to_dict()))


def save_toml(cfg: Config, path: str | Path) -> None:
    """Write a config as TOML (atomically)."""
    text = dumps_toml(cfg)
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


# --------------------------------------------------------------------------
# overrides


def parse_value(text: str) -> Any:
    """Parse the right-hand side of ``--set key=value`` as a TOML value.

    Bare words that are not valid TOML are taken as strings
    (``packing.end_step=repulsion``).
    """
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, ValueError):
        return text.strip()


def apply_overrides(cfg: Config, items: list[str]) -> Config:
    """Apply ``key=value`` overrides with dotted keys and return a new config."""
    values: dict[str, Any] = {}
    for it in items:
        if "=" not in it:
            raise ConfigError(it, it, "override must look like key=value")
        k, v = it.split("=", 1)
        k = k.strip()
        if not k:
            raise ConfigError(it, it, "override must look like key=value (the key is empty)")
        values[k] = parse_value(v)
    # keys of which a configuration holds one: given together here, one would silently replace the other
    for a, b in (("fibers.count", "fibers.volume_fraction"), ("orientation.tensor", "orientation.beta"),
                 ("orientation.tensor", "orientation.axis")):
        if values.get(a) is not None and values.get(b) is not None:
            raise ConfigError(b, values[b], f"give either {a} or {b}, not both")
    return cfg.with_values(values)


Validator = Callable[[Any], Any]


def check_key(key: str, value: Any) -> Any:
    """Validate a single dotted key's value (used by the GUI for inline checks)."""
    if key not in FIELDS:
        raise ConfigError(key, value, "unknown key")
    return _check_value(FIELDS[key], value)
