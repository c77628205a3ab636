"""Random configurations of the realistic kind that no preset or test holds, packed with the defaults.

``python -m benchmarks.random_configs --seed 101 --n 14`` draws ``n`` configurations from the issue's ranges
(radius 0.5-5, aspect ratio 3-60, windows 20-200 with at most ~20,000 balls, cubic or not, beta 0.05-20 about a
random axis, kappa2 10-1000, kappa1 0-30, the three radius modes with normal, gamma or lognormal radii, fixed or
uniform lengths, volume fraction 0.1-0.5), packs each with the default schedule (``benchmarks.realistic.pack``:
the independent KD-tree check included) and prints one line each: status, seconds, steps, balls, the
independent largest overlap and pair count, kappa1-hat, kappa2-hat and beta-hat over the walk's and the measured
volume fraction's points from the request, the bands missed and the rounds that ran; the configuration itself
(JSON, for ``fiberstudio pack``) where something failed. The last line counts the runs within every band.
docs/schedules.md quotes seeds 101 (14) and 202 (12). ``--outside`` draws beyond those ranges instead
(:func:`draw_outside`; a draw the configuration refuses is listed as refused).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from benchmarks.realistic import pack


def draw(rng: np.random.Generator) -> dict:
    """One configuration (a TOML-like dict) from the ranges above."""
    r = float(np.exp(rng.uniform(np.log(0.5), np.log(5.0))))
    chi = float(np.exp(rng.uniform(np.log(3.0), np.log(60.0))))
    length = max(2.0 * r * (chi - 1.0), r)
    for _ in range(100):
        w = [float(np.exp(rng.uniform(np.log(max(20.0, 8.0 * r)), np.log(200.0)))) for _ in range(3)]
        if rng.random() < 0.5:
            w = [w[0]] * 3
        vf = float(rng.uniform(0.1, 0.5))
        balls = vf * math.prod(w) / (4.0 / 3.0 * math.pi * r**3) * 1.6  # about the walk's ball count
        if balls < 20000 and min(w) > 4.4 * r:
            break
    beta = float(np.exp(rng.uniform(np.log(0.05), np.log(20.0))))
    k2 = float(np.exp(rng.uniform(np.log(10.0), np.log(1000.0))))
    k1 = float(rng.choice([0.0, 3.0, 10.0, 30.0]))
    mode = str(rng.choice(["fixed", "per_fiber", "per_point"]))
    radius: float | dict = r if mode == "fixed" else {
        "dist": str(rng.choice(["lognormal", "gamma", "normal"])), "mean": r, "sd": r * float(rng.uniform(0.05, 0.25))}
    lspec: float | dict = length if rng.random() < 0.6 else {"dist": "uniform", "low": 0.6 * length,
                                                            "high": 1.4 * length}
    d = {"seed": int(rng.integers(1, 10**6)), "window": {"size": [round(x, 2) for x in w]},
         "fibers": {"volume_fraction": round(vf, 3), "length": lspec, "radius": radius},
         "orientation": {"beta": round(beta, 3), "axis": str(rng.choice(["x", "y", "z"]))},
         "bending": {"kappa1": k1, "kappa2": round(k2, 1)}, "estimators": {"every": 0}}
    if mode != "fixed":
        d["fibers"]["radius_mode"] = mode
    return d


def draw_outside(rng: np.random.Generator) -> dict:
    """One configuration beyond :func:`draw`'s ranges, as users bring them too: radius 0.3-6, aspect ratio 2-80,
    windows 12-150 with at most ~15,000 balls, volume fraction 0.05-0.58 or (three times in ten) a fiber count
    instead, lengths fixed or lognormal, gamma, normal or uniform, the three radius modes, an orientation tensor
    (one time in four) or beta 0.02-50, kappa1 0, 1, 10 or 100 and kappa2 3-3000."""
    r = float(np.exp(rng.uniform(np.log(0.3), np.log(6.0))))
    chi = float(np.exp(rng.uniform(np.log(2.0), np.log(80.0))))
    length = max(2.0 * r * (chi - 1.0), r)
    for _ in range(200):
        w = [float(np.exp(rng.uniform(np.log(max(12.0, 6.0 * r)), np.log(150.0)))) for _ in range(3)]
        vf = float(rng.uniform(0.05, 0.58))
        balls = vf * math.prod(w) / (4.0 / 3.0 * math.pi * r**3) * 1.6
        if balls < 15000 and min(w) > 4.4 * r:
            break
    d: dict = {"seed": int(rng.integers(1, 10**6)), "window": {"size": [round(x, 2) for x in w]},
               "estimators": {"every": 0}}
    fib: dict = {}
    ldist = rng.choice(["fixed", "lognormal", "gamma", "normal", "uniform"])
    if ldist == "fixed":
        fib["length"] = round(length, 2)
    elif ldist == "uniform":
        fib["length"] = {"dist": "uniform", "low": round(0.5 * length, 2), "high": round(1.5 * length, 2)}
    else:
        fib["length"] = {"dist": str(ldist), "mean": round(length, 2),
                         "sd": round(length * float(rng.uniform(0.1, 0.4)), 2)}
    mode = str(rng.choice(["fixed", "per_fiber", "per_point"]))
    fib["radius"] = r if mode == "fixed" else {"dist": str(rng.choice(["lognormal", "gamma", "normal"])),
                                               "mean": round(r, 3), "sd": round(r * float(rng.uniform(0.05, 0.3)), 3)}
    if mode != "fixed":
        fib["radius_mode"] = mode
    if rng.random() < 0.3:  # a count instead of a fraction
        vol = math.pi * r * r * length + 4 / 3 * math.pi * r**3
        fib["count"] = max(1, int(vf * math.prod(w) / vol))
    else:
        fib["volume_fraction"] = round(vf, 3)
    d["fibers"] = fib
    if rng.random() < 0.25:  # a random symmetric tensor of trace 1
        ev = rng.dirichlet([1, 1, 1])
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        t = q @ np.diag(ev) @ q.T
        tensor = [[round(float(v), 4) for v in row] for row in t]
        tensor[2][2] = round(tensor[2][2] + 1 - sum(tensor[i][i] for i in range(3)), 4)
        d["orientation"] = {"tensor": tensor}
    else:
        d["orientation"] = {"beta": round(float(np.exp(rng.uniform(np.log(0.02), np.log(50.0)))), 3),
                            "axis": str(rng.choice(["x", "y", "z"]))}
    d["bending"] = {"kappa1": float(rng.choice([0.0, 1.0, 10.0, 100.0])),
                    "kappa2": round(float(np.exp(rng.uniform(np.log(3.0), np.log(3000.0)))), 1)}
    return d


def main(argv: list[str] | None = None) -> int:
    from engine.config import Config
    from engine.errors import ConfigError
    from engine.report import structure_line
    from engine.tuning import set_threads

    ap = argparse.ArgumentParser(prog="python -m benchmarks.random_configs", description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=101, help="the sampler's seed (default 101)")
    ap.add_argument("--n", type=int, default=14, help="configurations to draw (default 14)")
    ap.add_argument("--threads", type=int, default=2, help="numba threads (default 2)")
    ap.add_argument("--outside", action="store_true", help="draw beyond the issue's ranges (draw_outside)")
    args = ap.parse_args(argv)
    set_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    within = 0
    for i in range(args.n):
        d = draw_outside(rng) if args.outside else draw(rng)
        try:
            cfg = Config(d)
        except ConfigError as e:  # an outside draw can ask for what the configuration refuses
            print(i, "refused:", e, json.dumps(d), flush=True)
            continue
        f = pack(cfg)
        st = f["structure"] or {}
        missed = [k for k, ok in (st.get("within") or {}).items() if not ok]
        good = f["status"] == "converged" and f["independent_pairs"] == 0
        within += good and not missed
        print(i, f["status"], f"{f['seconds']:.1f}s", f["steps"], f["n_balls"],
              f"independent max overlap {f['independent_max_overlap']:.2e} ({f['independent_pairs']} pairs)",
              structure_line(st) if st else "no structure", "bands missed", missed, f["rounds"],
              "" if good and not missed else json.dumps(d), flush=True)
    print(f"{within} of {args.n} converged, hardcore and within every band", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
