"""The random walk of SPEC 2: the initial soft-core system of chains of balls."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numba import njit, prange
from scipy import special

from engine import distributions, tuning
from engine.config import MAX_BALLS, MAX_BALLS_TEXT, Config, ball_count_key, ball_count_reason
from engine.errors import ConfigError
from engine.lessons import lesson_system
from engine.memory import available_memory
from engine.sampling import beta_orientations, pcg64_fill, pcg64_key
from engine.system import FiberSystem

# Random streams, one per quantity, spawned from the seed: changing how one
# quantity is drawn never changes the others.
STREAM_LENGTH, STREAM_RADIUS, STREAM_ORIENT, STREAM_START, STREAM_WALK, STREAM_RPOINT = range(6)
_CHUNK = 4096


def fiber_volume(length: np.ndarray | float, radius: np.ndarray | float) -> np.ndarray | float:
    """Spherocylinder volume ``pi r^2 l + 4/3 pi r^3`` (SPEC 2.2)."""
    return math.pi * radius**2 * length + 4.0 / 3.0 * math.pi * radius**3


def walk_length(length: np.ndarray | float, radius: np.ndarray | float) -> np.ndarray | float:
    """Polyline length of the walk's chain for a drawn length and a radius fixed along it.

    The walk takes ``floor(2 l / r + 1/2)`` steps of ``r / 2`` (the ball count of :func:`check_ball_count` less
    one), so its chain is up to ``r / 4`` shorter or longer than ``l``, and one ball (length 0) for ``l < r / 4``.
    The count from ``volume_fraction`` sums the spherocylinders of these lengths, the fibers the walk builds.
    """
    return np.floor(2.0 * np.asarray(length, dtype=np.float64) / radius + 0.5) * (0.5 * np.asarray(radius))


def counted_length(length: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """The length the count from ``volume_fraction`` gives a fiber: the walk's (:func:`walk_length`).

    Where that is within a millionth of a radius of the drawn length, the drawn length is kept: the volumes then
    agree to far below anything measured, and the counts of configurations whose lengths the walk already
    builds (every preset, every reproduction, Fig. 7's one-ball fibers of length 1e-6) keep their bits.
    """
    built = walk_length(length, radius)
    return np.where(np.abs(built - length) <= 1e-6 * radius, length, built)


def chain_volume(r: np.ndarray) -> float:
    """Volume of a chain of the walk with ball radii ``r`` (step ``r_{i+1} / 2``): a tube of varying radius.

    ``sum_i pi (r_i^2 + r_{i+1}^2) / 2 * r_{i+1} / 2 + 2/3 pi (r_0^3 + r_k^3)``: the spherocylinder volume of
    SPEC 2.2 (``pi r^2 l + 4/3 pi r^3``) for a fixed radius, and the volume of the smoothly varying tube for
    ``per_point`` radii (``engine.estimators.fiber_volumes`` measures the same on a configuration).
    """
    r = np.asarray(r, dtype=np.float64)
    if r.size == 0:
        return 0.0
    r2 = r * r
    side = float(np.sum(0.5 * (r2[:-1] + r2[1:]) * (0.5 * r[1:]))) if r.size > 1 else 0.0
    return math.pi * side + 2.0 / 3.0 * math.pi * float(r[0] ** 3 + r[-1] ** 3)


def streams(seed: int) -> list[np.random.Generator]:
    """The independent generators of one realization."""
    return [np.random.Generator(np.random.PCG64(s)) for s in np.random.SeedSequence(seed).spawn(6)]


# ----------------------------------------------------------------------------------------------------------------
# size of the random walk

BYTES_PER_BALL = 200  # peak memory of a packing per ball (README: 194 bytes/ball measured)


def ball_limit(available: int | None = None, *, read_meminfo: bool = True) -> tuple[int, str]:
    """The largest ball count a random walk may have, and a text saying where it comes from.

    At most ``MAX_BALLS`` = 2^31 - 1 (32-bit ball indices), and at most the available memory (``available``
    bytes, else ``MemAvailable`` when ``read_meminfo``) over ``BYTES_PER_BALL``: the system and the packing's
    lists of that many balls fit the memory. Without a memory figure only the index bound applies.
    """
    mem = available if available is not None else (available_memory() if read_meminfo else None)
    if mem is None:
        return MAX_BALLS, MAX_BALLS_TEXT
    by_mem = max(0, int(mem) // BYTES_PER_BALL)
    if by_mem >= MAX_BALLS:
        return MAX_BALLS, MAX_BALLS_TEXT
    return by_mem, (f"the available memory, {mem / 2**30:.3g} GiB, at about {BYTES_PER_BALL} bytes per ball; "
                    f"never more than {MAX_BALLS_TEXT}")


def _quiet() -> np.errstate:
    """No floating-point warnings: draws of extreme distributions overflow to inf, and are refused after."""
    return np.errstate(over="ignore", invalid="ignore", divide="ignore")


def _as_limit(limit: tuple[int, str] | int | None) -> tuple[int, str]:
    if limit is None:
        return ball_limit()
    if isinstance(limit, tuple):
        return int(limit[0]), str(limit[1])
    return int(limit), "as given"


def check_ball_count(cfg: Config, lengths: np.ndarray, radii: np.ndarray, *,
                     limit: tuple[int, str] | int | None = None, radius_name: str = "radius",
                     at_least: bool = False) -> np.ndarray:
    """Balls per fiber of the random walk, ``floor(2 l / r + 0.5) + 1`` in float64, checked against a limit.

    Parameters
    ----------
    cfg : Config
        Names the key and value in the error.
    lengths, radii : ndarray
        Per-fiber lengths and radii (the drawn ones; the mean radius for ``per_point`` radii).
    limit : (int, str) or int, optional
        Largest total ball count, with a text saying why; default :func:`ball_limit`.
    radius_name : str
        What ``radii`` are, for the message.
    at_least : bool
        The fibers are the first ones drawn of more (``volume_fraction``), for the message.

    Returns
    -------
    ndarray (F,) float64
        The ball count of every fiber; exact integers (below 2^53) when it returns.

    Raises
    ------
    ConfigError
        If a fiber's count is not finite or the total is above the limit; it names ``fibers.length``,
        ``fibers.radius``, ``fibers.count`` or ``fibers.volume_fraction`` (see ``config.ball_count_key``).
    """
    lengths = np.asarray(lengths, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    with np.errstate(all="ignore"):  # overflow to inf is the answer here, not a warning
        per = np.floor(2.0 * lengths / radii + 0.5) + 1.0
        total = float(per.sum()) if per.size else 0.0
    lim, text = _as_limit(limit)
    if per.size == 0 or (math.isfinite(total) and total <= lim):
        return per
    finite = np.isfinite(per)
    i = int(np.argmax(per)) if finite.all() else int(np.argmin(finite))
    fib = cfg.fibers
    fib_d = {"count": fib.count}
    key = ball_count_key(fib_d, cfg.window.size, float(per.size), float(per[i]), float(lengths[i]), float(radii[i]))
    raise ConfigError(key, cfg.get(key), ball_count_reason(total, float(per.size), float(per[i]), float(lengths[i]),
                                                          float(radii[i]), lim, text, radius_name, at_least))


def _fiber_lengths_radii(cfg: Config, rngs: list[np.random.Generator],
                         limit: tuple[int, str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-fiber length and (mean) radius, and so the fiber count.

    With ``volume_fraction``, fibers are added until the spherocylinders of the chains the walk builds
    (:func:`counted_length`, SPEC 2.2's polyline length) reach ``volume_fraction * |W|``; it stops (ConfigError,
    see :func:`check_ball_count`) as soon as the fibers drawn so far need more balls than ``limit`` allows.
    """
    fib = cfg.fibers
    mode = fib.radius_mode
    rspec = fib.radius

    def radii(n: int) -> np.ndarray:
        if mode == "per_fiber":
            return distributions.sample(rspec, rngs[STREAM_RADIUS], n)
        if mode == "per_point":
            return np.full(n, distributions.mean(rspec))
        return np.full(n, float(rspec if not isinstance(rspec, dict) else distributions.mean(rspec)))

    if fib.count is not None:
        n = int(fib.count)
        return distributions.sample(fib.length, rngs[STREAM_LENGTH], n), radii(n)
    target = float(fib.volume_fraction) * float(np.prod(cfg.window.size))
    lim = _as_limit(limit)
    ls, rs = [], []
    total = 0.0
    balls = 0.0
    while total < target:
        lc = distributions.sample(fib.length, rngs[STREAM_LENGTH], _CHUNK)
        rc = radii(_CHUNK)
        with np.errstate(over="ignore", under="ignore"):  # a tiny radius: a zero volume, caught below
            vc = np.cumsum(fiber_volume(counted_length(lc, rc), rc)) + total
        k = int(np.searchsorted(vc, target, side="left"))
        last = k < _CHUNK
        if last:
            lc = lc[: k + 1]
            rc = rc[: k + 1]
        ls.append(lc)
        rs.append(rc)
        with np.errstate(all="ignore"):
            balls += float(np.sum(np.floor(2.0 * lc / rc + 0.5) + 1.0))
        if not balls <= lim[0]:  # nan too
            check_ball_count(cfg, np.concatenate(ls), np.concatenate(rs), limit=lim, at_least=not last,
                             radius_name="mean radius" if mode == "per_point" else "radius")
        if last:
            break
        total = float(vc[-1])
        if sum(len(a) for a in ls) > 50_000_000:
            raise ConfigError("fibers.volume_fraction", fib.volume_fraction, "needs more than 5e7 fibers")
    if not ls:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(ls), np.concatenate(rs)



@njit(nogil=True, cache=True)
def ar1_filter(xi: np.ndarray, a: float, c: float) -> np.ndarray:
    """The AR(1) recursion ``e[0] = c xi[0]``, ``e[n] = a e[n-1] + c xi[n]``.

    The bits of ``scipy.signal.lfilter([c], [1, -a], xi)`` (its transposed direct form computes the same two
    products and one sum per sample), without importing ``scipy.signal`` (0.7 s at start-up).
    """
    e = np.empty_like(xi)
    prev = 0.0
    for n in range(xi.shape[0]):
        prev = a * prev + c * xi[n]
        e[n] = prev
    return e

class _PointRadii:
    """Draws the smooth radius sequences of ``per_point`` chains, one chain after the other.

    A Gaussian copula of an AR(1) process on each chain: the marginal of every ball radius is the configured
    radius distribution; neighbours along the chain are correlated with correlation length
    ``radius_correlation`` mean radii. Chains are drawn in order from one generator, so drawing them one by one
    (the count from ``volume_fraction``) or all at once (a given ``count``) gives the same sequences.

    A ConfigError (key ``fibers.radius``) stops it once the chains need more than ``limit`` balls in all, or
    one chain's draw needed more than ``limit`` balls (its next, doubled draw would exceed twice the limit).
    """

    def __init__(self, cfg: Config, rng: np.random.Generator, limit: tuple[int, str] | int | None = None,
                 quantile: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.spec = cfg.fibers.radius
        self.rmean = distributions.mean(self.spec)
        # the radius of a Gaussian value e of the copula: ppf(ndtr(e)), or a faster stand-in for an expectation
        self.quantile = quantile or (lambda e: distributions.ppf(self.spec, special.ndtr(e)))
        self.a = math.exp(-0.5 / cfg.fibers.radius_correlation)  # step r/2 over correlation length c * r
        self.rng = rng
        self.lim, self.text = _as_limit(limit)
        self.balls = 0
        self.fibers = 0

    def chain(self, length: float) -> np.ndarray:
        a, rng, lim = self.a, self.rng, self.lim
        n = int(2.0 * length / self.rmean * 1.5) + 8
        while True:
            xi = rng.standard_normal(n)
            xi[0] /= math.sqrt(1.0 - a * a)  # stationary start
            e = ar1_filter(xi, a, math.sqrt(1.0 - a * a))
            r = self.quantile(e)
            steps = np.cumsum(r[1:] * 0.5)
            # number of steps: the count k whose polyline length is closest to l
            k = int(np.searchsorted(steps - r[1:] * 0.25, length, side="left"))
            if k < n - 1:
                self.balls += k + 1
                self.fibers += 1
                if self.balls > lim:
                    raise ConfigError("fibers.radius", self.spec,
                                      f"the random walk would need at least {self.balls:,} balls for the drawn "
                                      f"per_point radii of {self.fibers:,} fibers (mean radius {self.rmean:.6g}); "
                                      f"the limit is {lim:,} balls ({self.text})")
                return r[: k + 1]
            if n - 1 > lim - self.balls:
                raise ConfigError("fibers.radius", self.spec,
                                  f"the random walk would need more than {self.balls + n - 1:,} balls: a chain of "
                                  f"length {float(length):.6g} needed more than {n - 1:,} balls for its drawn "
                                  f"per_point radii (mean radius {self.rmean:.6g}); the limit is {lim:,} balls "
                                  f"({self.text})")
            n *= 2


EXPECTED_CHAINS = 2000  # chains drawn for the expected per_point fiber volume ...
EXPECTED_BALLS = 2_000_000  # ... fewer where they would hold more balls than this in all (at least 200) ...
EXPECTED_CHAIN_BALLS = 20_000  # ... and a longer chain is drawn this many balls long, its volume scaled up
EXPECTED_SEED = 20110310  # a fixed stream: the expectation is the model's, not one realization's


def _tabulated_quantile(spec) -> Callable[[np.ndarray], np.ndarray]:
    """``ppf(ndtr(e))`` of the copula, interpolated on 8193 points of [-8.5, 8.5] (a relative error near 1e-6,
    far below an expectation's sampling error; scipy's gamma quantile costs microseconds a value)."""
    grid = np.linspace(-8.5, 8.5, 8193)
    table = distributions.ppf(spec, special.ndtr(grid))
    return lambda e: np.interp(e, grid, table)


def expected_point_chain_volume(cfg: Config, n: int = EXPECTED_CHAINS) -> float:
    """The expected volume (:func:`chain_volume`) of one ``per_point`` fiber of the configuration, from up to ``n``
    chains drawn as the walk draws them (lengths from ``fibers.length``, radii by :class:`_PointRadii`, with the
    quantile tabulated) on a fixed stream.

    A chain steps ``r_i / 2``, so where its radii are large it has fewer balls: its tube lies between
    ``pi l E[r^2]`` (radii correlated along the whole chain) and ``pi l E[r^3] / E[r]`` (uncorrelated), as the
    correlation length ``fibers.radius_correlation`` compares with the fiber. No closed form covers both.

    The draw is bounded: at most ``EXPECTED_BALLS`` balls in all (at least 200 chains), and a length above
    ``EXPECTED_CHAIN_BALLS`` balls is drawn that long and its volume scaled by the length (a tube that long is
    proportional to it). Cached per length, radius and correlation (the GUI asks on every
    summary).
    """
    fib = cfg.fibers
    key = (repr(fib.length), repr(fib.radius), float(fib.radius_correlation), int(n))
    if key not in _EXPECTED:
        rng = np.random.default_rng(EXPECTED_SEED)
        draw = _PointRadii(cfg, rng, (2**62, "the expectation"), quantile=_tabulated_quantile(fib.radius))
        n = int(min(n, max(200.0, EXPECTED_BALLS / (2.0 * distributions.mean(fib.length) / draw.rmean + 1.0))))
        cap = 0.5 * EXPECTED_CHAIN_BALLS * draw.rmean
        total = 0.0
        for length in distributions.sample(fib.length, rng, n):
            drawn = min(float(length), cap)
            total += chain_volume(draw.chain(drawn)) * (float(length) / drawn)
        if len(_EXPECTED) > 64:
            _EXPECTED.clear()
        _EXPECTED[key] = total / n
    return _EXPECTED[key]


_EXPECTED: dict[tuple, float] = {}


def _per_point_radii(cfg: Config, lengths: np.ndarray, rng: np.random.Generator,
                     limit: tuple[int, str] | int | None = None) -> list[np.ndarray]:
    """The radius sequences of chains of the given lengths (:class:`_PointRadii`).

    Call it after :func:`check_ball_count` of the lengths and the mean radius, which bounds the first draws.
    """
    draw = _PointRadii(cfg, rng, limit)
    return [draw.chain(float(length)) for length in lengths]


def _per_point_by_volume(cfg: Config, rngs: list[np.random.Generator],
                         limit: tuple[int, str] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """Lengths and ``per_point`` radius sequences of fibers added until their summed tube volume
    (:func:`chain_volume`) reaches ``volume_fraction * |W|``: the count follows the radii drawn, not the mean
    radius (the volume of a varying tube is ``pi E[r^2] l``, more than ``pi E[r]^2 l``)."""
    fib = cfg.fibers
    target = float(fib.volume_fraction) * float(np.prod(cfg.window.size))
    draw = _PointRadii(cfg, rngs[STREAM_RPOINT], limit)
    lengths: list[float] = []
    seqs: list[np.ndarray] = []
    total = 0.0
    while total < target:
        for length in distributions.sample(fib.length, rngs[STREAM_LENGTH], _CHUNK):
            if not math.isfinite(float(length)):
                check_ball_count(cfg, np.array([float(length)]), np.array([draw.rmean]), limit=limit,
                                 radius_name="mean radius")
            seq = draw.chain(float(length))
            lengths.append(float(length))
            seqs.append(seq)
            total += chain_volume(seq)
            if not total < target:
                break
        if len(lengths) > 50_000_000:
            raise ConfigError("fibers.volume_fraction", fib.volume_fraction, "needs more than 5e7 fibers")
    return np.asarray(lengths, dtype=np.float64), seqs


@njit(nogil=True, cache=True, error_model="numpy")
def _rotate_chain(xf: np.ndarray, muf: np.ndarray, tx: float, ty: float, tz: float) -> None:
    """Rotate one chain about its first ball so that its chord points along t (Rodrigues).

    ``xf``, ``muf`` are the chain's centres and directions, flat (``3 k`` values, ball-major): the constant
    stride lets the compiler vectorize the loop over the balls.
    """
    e = xf.shape[0] - 3
    cx = xf[e] - xf[0]
    cy = xf[e + 1] - xf[1]
    cz = xf[e + 2] - xf[2]
    n = math.sqrt(cx * cx + cy * cy + cz * cz)
    if n == 0.0:
        return
    cx /= n
    cy /= n
    cz /= n
    vx = cy * tz - cz * ty
    vy = cz * tx - cx * tz
    vz = cx * ty - cy * tx
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    c = cx * tx + cy * ty + cz * tz
    if s < 1e-15:
        if c > 0.0:
            return
        # opposite: half turn about an axis perpendicular to t
        if abs(tx) <= abs(ty) and abs(tx) <= abs(tz):
            px, py, pz = 0.0, -tz, ty
        elif abs(ty) <= abs(tz):
            px, py, pz = tz, 0.0, -tx
        else:
            px, py, pz = -ty, tx, 0.0
        pn = math.sqrt(px * px + py * py + pz * pz)
        kx, ky, kz = px / pn, py / pn, pz / pn
        s = 0.0
        c = -1.0
    else:
        kx, ky, kz = vx / s, vy / s, vz / s
    # R = I + s K + (1 - c) K^2
    omc = 1.0 - c
    r00 = 1.0 + omc * (kx * kx - 1.0)
    r01 = -s * kz + omc * kx * ky
    r02 = s * ky + omc * kx * kz
    r10 = s * kz + omc * kx * ky
    r11 = 1.0 + omc * (ky * ky - 1.0)
    r12 = -s * kx + omc * ky * kz
    r20 = -s * ky + omc * kx * kz
    r21 = s * kx + omc * ky * kz
    r22 = 1.0 + omc * (kz * kz - 1.0)
    ox, oy, oz = xf[0], xf[1], xf[2]
    for i in range(xf.shape[0] // 3):
        px = xf[3 * i] - ox
        py = xf[3 * i + 1] - oy
        pz = xf[3 * i + 2] - oz
        xf[3 * i] = ox + r00 * px + r01 * py + r02 * pz
        xf[3 * i + 1] = oy + r10 * px + r11 * py + r12 * pz
        xf[3 * i + 2] = oz + r20 * px + r21 * py + r22 * pz
        px, py, pz = muf[3 * i], muf[3 * i + 1], muf[3 * i + 2]
        muf[3 * i] = r00 * px + r01 * py + r02 * pz
        muf[3 * i + 1] = r10 * px + r11 * py + r12 * pz
        muf[3 * i + 2] = r20 * px + r21 * py + r22 * pz


@njit(nogil=True, cache=True)
def _chain_geometry(xf: np.ndarray, df: np.ndarray, angf: np.ndarray) -> None:
    """``d_orig``, ``a_orig`` of one chain of ``k`` balls (see :func:`original_geometry`), ends included.

    ``xf`` is the chain's centres, flat (``3 k`` values). The vector parts (cross and dot products, square
    roots) run as loops of their own, ``atan2`` as a scalar loop; ``df`` holds the dot products meanwhile.
    """
    k = df.shape[0]
    if k == 0:
        return
    for i in range(1, k - 1):
        ax = xf[3 * i - 3] - xf[3 * i]
        ay = xf[3 * i - 2] - xf[3 * i + 1]
        az = xf[3 * i - 1] - xf[3 * i + 2]
        bx = xf[3 * i + 3] - xf[3 * i]
        by = xf[3 * i + 4] - xf[3 * i + 1]
        bz = xf[3 * i + 5] - xf[3 * i + 2]
        cx = ay * bz - az * by
        cy = az * bx - ax * bz
        cz = ax * by - ay * bx
        angf[i] = math.sqrt(cx * cx + cy * cy + cz * cz)
        df[i] = ax * bx + ay * by + az * bz
    for i in range(1, k - 1):
        angf[i] = math.atan2(angf[i], df[i])
    angf[0] = math.pi
    angf[k - 1] = math.pi
    for i in range(k - 1):
        dx = xf[3 * i + 3] - xf[3 * i]
        dy = xf[3 * i + 4] - xf[3 * i + 1]
        dz = xf[3 * i + 5] - xf[3 * i + 2]
        df[i] = math.sqrt(dx * dx + dy * dy + dz * dz)
    df[k - 1] = 0.0


WALK_GROUP = 8  # fibers walked in lockstep by one thread (independent chains keep the CPU busy)
_U_EXP_SKIP = 2.0**-29  # for kappa >= 30 and u above this, u + (1-u) exp(-2 kappa) == u exactly


# rows of the per-group lane table (``_walk_group``): one float per lane each
_CMX, _CMY, _CMZ, _M0X, _M0Y, _M0Z, _XX, _XY, _XZ, _MX, _MY, _MZ, _KAP, _U1, _LT, _BASE, _COS, _SIN, _H = range(19)
_LANE_ROWS = 19


@njit(nogil=True, cache=True, error_model="numpy")
def _vmf_means(t, kappa1, kappa2):
    """The vMF mean ``m`` and concentration of every lane: ``kap m = kappa1 mu0 + kappa2 mu_i`` (m = mu0 if 0)."""
    L = WALK_GROUP
    for lane in range(L):
        m0x = t[_M0X * L + lane]
        m0y = t[_M0Y * L + lane]
        m0z = t[_M0Z * L + lane]
        mx = kappa1 * m0x + kappa2 * t[_CMX * L + lane]
        my = kappa1 * m0y + kappa2 * t[_CMY * L + lane]
        mz = kappa1 * m0z + kappa2 * t[_CMZ * L + lane]
        kap = math.sqrt(mx * mx + my * my + mz * mz)
        pos = kap > 0.0
        mx /= kap
        my /= kap
        mz /= kap
        t[_MX * L + lane] = mx if pos else m0x
        t[_MY * L + lane] = my if pos else m0y
        t[_MZ * L + lane] = mz if pos else m0z
        t[_KAP * L + lane] = kap


@njit(nogil=True, cache=True, error_model="numpy")
def _walk_group(g, x0, mu0, offsets, rfib, fill_r, key, kappa1, kappa2, x, mu, r, d_out, ang_out):
    """Random walks of fibers ``g*WALK_GROUP ...``: each step is Wood's vMF draw of ``sampling.vmf_sample_one``
    written out (the same arithmetic, so the same bits); the group's chains advance in lockstep.

    The group's state lives in a lane table ``t[row * L + lane]``. Per step, a scalar loop over the lanes
    makes the calls into libm (``cos``, ``sin``, the logarithm of ``vmf_w``); everything else (``w`` from
    the logarithm, the perpendicular basis, the new direction and centre, the next step's vMF mean) is a
    branch-free loop over the lanes that the compiler turns into SIMD code. SIMD lanes do the same IEEE
    operations as scalar code (no fast-math, no contraction), so the bits are those of the scalar walk.
    ``error_model="numpy"``: a division by a zero that the scalar code never divides by (idle lanes, the
    branch not taken) gives inf/nan in a discarded lane instead of raising.

    Ball ``i`` uses the uniforms ``2i, 2i+1`` of the walk stream (``key``, see ``sampling.pcg64_fill``), i.e.
    row ``i`` of ``Generator.random((N, 2))``; they are drawn here, group by group. With ``fill_r`` the radii
    ``r`` of the group's balls are set to ``rfib`` of their fiber first. Every ball of the group gets its
    ``x``, ``mu``, ``r`` (with ``fill_r``) and, if ``d_out`` has N entries, ``d_out``, ``ang_out``.
    """
    L = WALK_GROUP
    nf = offsets.shape[0] - 1
    f0 = g * L
    f1 = min(nf, f0 + L)
    a0 = offsets[f0]
    u = np.empty((offsets[f1] - a0, 2))
    pcg64_fill(key, 2 * a0, u.reshape(-1))
    t = np.zeros(_LANE_ROWS * L)
    start = np.zeros(L, dtype=np.int64)
    steps = np.zeros(L, dtype=np.int64)  # balls - 1 of each lane (0: idle lane)
    longest = 0
    for f in range(f0, f1):
        lane = f - f0
        a = offsets[f]
        if fill_r:
            r[a:offsets[f + 1]] = rfib[f]
        x[a, 0] = x0[f, 0]
        x[a, 1] = x0[f, 1]
        x[a, 2] = x0[f, 2]
        mu[a, 0] = mu0[f, 0]
        mu[a, 1] = mu0[f, 1]
        mu[a, 2] = mu0[f, 2]
        start[lane] = a
        steps[lane] = offsets[f + 1] - a - 1
        if steps[lane] > longest:
            longest = steps[lane]
        t[_CMX * L + lane] = mu0[f, 0]
        t[_CMY * L + lane] = mu0[f, 1]
        t[_CMZ * L + lane] = mu0[f, 2]
        t[_M0X * L + lane] = mu0[f, 0]
        t[_M0Y * L + lane] = mu0[f, 1]
        t[_M0Z * L + lane] = mu0[f, 2]
        t[_XX * L + lane] = x0[f, 0]
        t[_XY * L + lane] = x0[f, 1]
        t[_XZ * L + lane] = x0[f, 2]
    for lane in range(f1 - f0, L):  # idle lanes: any finite unit direction
        t[_CMZ * L + lane] = 1.0
        t[_M0Z * L + lane] = 1.0
    two_pi = 2.0 * math.pi
    _vmf_means(t, kappa1, kappa2)
    for j in range(longest):
        # --- the transcendental part of sampling.vmf_w(kap, 1 - u[i, 0]) and the azimuth (scalar):
        # w = base + lt / kap, or 2 u - 1 for kap < 1e-12
        for lane in range(L):
            if j >= steps[lane]:
                continue
            i = start[lane] + j
            iu = i - a0
            phi = two_pi * u[iu, 1]
            t[_COS * L + lane] = math.cos(phi)
            t[_SIN * L + lane] = math.sin(phi)
            kap = t[_KAP * L + lane]
            u1 = 1.0 - u[iu, 0]
            t[_U1 * L + lane] = u1
            if kap < 1e-12:
                pass
            elif kap < 30.0:
                t[_BASE * L + lane] = -1.0
                t[_LT * L + lane] = math.log1p(u1 * math.expm1(2.0 * kap))
            else:
                uu = u1 if u1 > 1e-300 else 1e-300
                t[_BASE * L + lane] = 1.0
                if uu >= _U_EXP_SKIP:
                    t[_LT * L + lane] = math.log(uu)
                else:
                    t[_LT * L + lane] = math.log(uu + (1.0 - uu) * math.exp(-2.0 * kap))
            t[_H * L + lane] = 0.5 * r[i + 1]
        # --- the rest of sampling.vmf_sample_one, the step, and the next step's vMF mean (SIMD over lanes)
        for lane in range(L):
            kap = t[_KAP * L + lane]
            wt = 2.0 * t[_U1 * L + lane] - 1.0
            wl = t[_BASE * L + lane] + t[_LT * L + lane] / kap
            w = wt if kap < 1e-12 else wl
            w = 1.0 if w > 1.0 else w
            w = -1.0 if w < -1.0 else w
            sq = math.sqrt(max(0.0, 1.0 - w * w))
            c = sq * t[_COS * L + lane]
            d = sq * t[_SIN * L + lane]
            mx = t[_MX * L + lane]
            my = t[_MY * L + lane]
            mz = t[_MZ * L + lane]
            ax, ay, az = abs(mx), abs(my), abs(mz)
            b1 = (ax <= ay) & (ax <= az)
            b2 = (~b1) & (ay <= az)
            b3 = ~(b1 | b2)
            tx = 1.0 if b1 else 0.0
            ty = 1.0 if b2 else 0.0
            tz = 1.0 if b3 else 0.0
            e1x = my * tz - mz * ty
            e1y = mz * tx - mx * tz
            e1z = mx * ty - my * tx
            nn = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
            e1x /= nn
            e1y /= nn
            e1z /= nn
            e2x = my * e1z - mz * e1y
            e2y = mz * e1x - mx * e1z
            e2z = mx * e1y - my * e1x
            vx = w * mx + c * e1x + d * e2x
            vy = w * my + c * e1y + d * e2y
            vz = w * mz + c * e1z + d * e2z
            nn = math.sqrt(vx * vx + vy * vy + vz * vz)
            vx /= nn
            vy /= nn
            vz /= nn
            t[_CMX * L + lane] = vx
            t[_CMY * L + lane] = vy
            t[_CMZ * L + lane] = vz
            h = t[_H * L + lane]
            t[_XX * L + lane] = t[_XX * L + lane] + h * vx
            t[_XY * L + lane] = t[_XY * L + lane] + h * vy
            t[_XZ * L + lane] = t[_XZ * L + lane] + h * vz
            # next step: kappa m = kappa1 mu0 + kappa2 mu_{i+1}
            m0x = t[_M0X * L + lane]
            m0y = t[_M0Y * L + lane]
            m0z = t[_M0Z * L + lane]
            mx = kappa1 * m0x + kappa2 * vx
            my = kappa1 * m0y + kappa2 * vy
            mz = kappa1 * m0z + kappa2 * vz
            kap = math.sqrt(mx * mx + my * my + mz * mz)
            pos = kap > 0.0
            mx /= kap
            my /= kap
            mz /= kap
            t[_MX * L + lane] = mx if pos else m0x
            t[_MY * L + lane] = my if pos else m0y
            t[_MZ * L + lane] = mz if pos else m0z
            t[_KAP * L + lane] = kap
        for lane in range(L):
            if j >= steps[lane]:
                continue
            i = start[lane] + j + 1
            mu[i, 0] = t[_CMX * L + lane]
            mu[i, 1] = t[_CMY * L + lane]
            mu[i, 2] = t[_CMZ * L + lane]
            x[i, 0] = t[_XX * L + lane]
            x[i, 1] = t[_XY * L + lane]
            x[i, 2] = t[_XZ * L + lane]
    x1 = x.reshape(-1)
    mu1 = mu.reshape(-1)
    for f in range(f0, f1):
        a = offsets[f]
        b = offsets[f + 1]
        if b - a >= 2:
            _rotate_chain(x1[3 * a:3 * b], mu1[3 * a:3 * b], mu0[f, 0], mu0[f, 1], mu0[f, 2])
        if d_out.shape[0] == x.shape[0]:
            _chain_geometry(x1[3 * a:3 * b], d_out[a:b], ang_out[a:b])


@njit(nogil=True, cache=True, parallel=True)
def _walk(x0: np.ndarray, mu0: np.ndarray, offsets: np.ndarray, rfib: np.ndarray, fill_r: bool, key: np.ndarray,
          kappa1: float, kappa2: float, x: np.ndarray, mu: np.ndarray, r: np.ndarray, d: np.ndarray,
          ang: np.ndarray) -> None:
    """Random walks of all fibers; each group of fibers writes only its own balls (see :func:`_walk_group`).

    With ``d``, ``ang`` of N entries it also fills the original geometry (see :func:`original_geometry`);
    pass empty arrays to skip that. The outputs need no initial values.
    """
    ng = (offsets.shape[0] - 1 + WALK_GROUP - 1) // WALK_GROUP
    for g in prange(ng):
        _walk_group(g, x0, mu0, offsets, rfib, fill_r, key, kappa1, kappa2, x, mu, r, d, ang)


@njit(nogil=True, cache=True)
def _walk_ser(x0, mu0, offsets, rfib, fill_r, key, kappa1, kappa2, x, mu, r, d, ang):
    """Serial twin of :func:`_walk` (the same bits; no thread wake-ups for small systems)."""
    ng = (offsets.shape[0] - 1 + WALK_GROUP - 1) // WALK_GROUP
    for g in range(ng):
        _walk_group(g, x0, mu0, offsets, rfib, fill_r, key, kappa1, kappa2, x, mu, r, d, ang)


@njit(nogil=True, cache=True, parallel=True)
def _geometry_par(x, offsets, d, ang):
    """:func:`original_geometry` of every fiber, one fiber per iteration."""
    x1 = x.reshape(-1)
    for f in prange(offsets.shape[0] - 1):
        a = offsets[f]
        b = offsets[f + 1]
        _chain_geometry(x1[3 * a:3 * b], d[a:b], ang[a:b])


@njit(nogil=True, cache=True)
def _geometry_ser(x, offsets, d, ang):
    """Serial twin of :func:`_geometry_par`."""
    x1 = x.reshape(-1)
    for f in range(offsets.shape[0] - 1):
        a = offsets[f]
        b = offsets[f + 1]
        _chain_geometry(x1[3 * a:3 * b], d[a:b], ang[a:b])


def original_geometry(x: np.ndarray, offsets: np.ndarray, parallel: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Edge lengths ``d_orig`` (per starting ball) and joint angles ``a_orig`` (per middle ball).

    ``d_orig[i] = |x[i+1] - x[i]|`` (0 on a fiber's last ball) and
    ``a_orig[i] = angle(x[i-1] - x[i], x[i+1] - x[i])`` in [0, pi] (pi on ends).
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    n = x.shape[0]
    d = np.zeros(n)
    ang = np.full(n, math.pi)
    (_geometry_par if parallel else _geometry_ser)(x, offsets, d, ang)
    return d, ang


def random_walk(cfg: Config) -> FiberSystem:
    """Generate the initial soft-core fiber system of a configuration.

    Parameters
    ----------
    cfg : Config

    Returns
    -------
    FiberSystem
        Chains rotated so that each chord equals its main orientation, with
        ``d_orig`` and ``a_orig`` fixed.

    Raises
    ------
    ConfigError
        If the realized radii make the window smaller than twice the
        interaction distance, or the drawn lengths and radii need more balls
        than :func:`ball_limit` allows (see :func:`check_ball_count`).
    """
    if cfg.get("fibers.initial") != "random_walk":
        return lesson_system(cfg)  # a lesson's hand-placed chains (engine/lessons.py)
    rngs = streams(cfg.seed)
    box = np.asarray(cfg.window.size, dtype=np.float64)
    limit = ball_limit()
    mode = cfg.fibers.radius_mode
    seqs = None
    # extreme distributions overflow to inf (or give nan): the checks below refuse those, without warnings
    with _quiet():
        if mode == "per_point" and cfg.fibers.volume_fraction is not None:
            lengths, seqs = _per_point_by_volume(cfg, rngs, limit)
            rfib = np.full(len(lengths), distributions.mean(cfg.fibers.radius))
        else:
            lengths, rfib = _fiber_lengths_radii(cfg, rngs, limit)
    nf = len(lengths)
    # every allocation below is bounded: the ball count is checked (in float64) before it
    if mode == "per_point":
        if seqs is None:
            check_ball_count(cfg, lengths, rfib, limit=limit, radius_name="mean radius")  # rfib: the mean radius
            with _quiet():
                seqs = _per_point_radii(cfg, lengths, rngs[STREAM_RPOINT], limit)
        counts = np.array([len(s) for s in seqs], dtype=np.int64)
        r = np.concatenate(seqs) if seqs else np.zeros(0)
        r_max = float(r.max()) if len(r) else 0.0
    else:
        counts = check_ball_count(cfg, lengths, rfib, limit=limit).astype(np.int64)
        r = None  # filled by the walk kernel: rfib repeated counts times
        r_max = float(rfib.max()) if nf else 0.0  # every fiber has >= 1 ball
    offsets = np.zeros(nf + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    n = int(offsets[-1])
    rdrawn = rfib if r is None else r
    if len(rdrawn) and not np.isfinite(rdrawn).all():
        bad = float(rdrawn[~np.isfinite(rdrawn)][0])
        raise ConfigError("fibers.radius", cfg.get("fibers.radius"),
                          f"gave a radius of {bad} (beyond the float range): the distribution is too extreme")
    if n > 0:
        # the interaction distance (SPEC 3.1), and the gap kept between surfaces (packing.min_gap)
        reach = cfg.packing.softshell * 2.0 * r_max + cfg.packing.min_gap
        if np.any(box < 2.0 * reach):
            raise ConfigError("window.size", cfg.window.size,
                              f"is below twice the interaction distance softshell x 2 r_max = {reach:.6g} "
                              f"(needs >= {2*reach:.6g}) for the drawn radii (r_max = {r_max:.6g})")
    if cfg.orientation.tensor is not None:
        from engine.tensor import tensor_orientations

        mu0 = tensor_orientations(rngs[STREAM_ORIENT], nf, cfg.orientation.tensor)
    else:
        mu0 = beta_orientations(rngs[STREAM_ORIENT], nf, cfg.orientation.beta, cfg.axis)
    x0 = rngs[STREAM_START].random((nf, 3)) * box
    # the walk draws its uniforms itself: row i of rngs[STREAM_WALK].random((n, 2)) for ball i
    key = pcg64_key(rngs[STREAM_WALK].bit_generator)
    x = np.empty((n, 3))
    mu = np.empty((n, 3))
    fill_r = r is None
    if fill_r:
        r = np.empty(n)
    d_orig = np.empty(n)
    a_orig = np.empty(n)
    if n > 0:
        walk = _walk if n >= tuning.WALK_PARALLEL_MIN_BALLS else _walk_ser
        walk(x0, mu0, offsets, np.ascontiguousarray(rfib, dtype=np.float64), fill_r, key,
             float(cfg.bending.kappa1), float(cfg.bending.kappa2), x, mu, r, d_orig, a_orig)
    return FiberSystem(x, r, mu, offsets, box, mu0, d_orig, a_orig)
