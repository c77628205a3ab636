"""The whole packing against what a polymer user would pick instead: a LAMMPS "fast push-off" (issue 23, part 2).

A soft-matter user removes the overlaps of chains with LAMMPS (Auhl et al., J. Chem. Phys. 119, 12718, 2003):
a soft pair repulsion whose prefactor is ramped up, harmonic bonds at the original lengths, angle potentials at
the original angles, and damped dynamics. This module runs that push-off on the very random-walk chains that
Fiber Studio packs (same seed, same walk), with the same exclusions, until the largest overlap is at most
``TARGET`` = 0.1 r_min; then Fiber Studio's default schedule on the same walk to the same point and on to a
converged hardcore state. The two alternate, case by case and repeat by repeat; the figures are medians.

The LAMMPS set-up (:func:`lammps_input`; docs/pushoff.md has the reasons and the runs that chose it):

* lengths in ball diameters (``sigma = 2 r``: the data file has the centres divided by ``2 r``; the window is
  the periodic box; each chain is unwrapped with image flags), ``units lj``, ``atom_style angle``, mass 1;
* ``pair_style soft`` with cut-off ``2 r`` (``E = A [1 + cos(pi d / 2r)]``), its prefactor ramped linearly,
  ``A = rate x step`` (``fix adapt``), until the stop;
* ``bond_style harmonic`` at the walk's edge lengths ``d_orig`` (one type per ``BOND_BIN`` bin, at the bin's
  mean), ``K_BOND``; ``angle_style harmonic`` at the walk's joint angles ``a_orig`` (one type per occupied
  ``ANGLE_BIN_DEG`` bin, at its mean), ``K_ANGLE``;
* exclusions as in Fiber Studio: balls at most ``packing.related_path`` (5) chain steps apart never repel. The
  chain bonds plus ``bond_style zero`` bonds from each ball to the balls 2 ... related_path steps on make all of
  them 1-2 neighbours, and ``special_bonds lj 0.0 1.0 1.0`` drops the 1-2 pairs from the neighbour list (the
  1-3 and 1-4 pairs of that bond graph, farther apart along the chain, repel as any pair). The usual
  ``special_bonds lj 0 0 0`` on the chain bonds alone excludes only 3 steps (``related_path = 3``);
* heavily damped dynamics: ``fix nve/limit`` (a ball moves at most ``XMAX`` = 0.1 r per step, as Fiber
  Studio's F_max) with ``fix viscous`` ``GAMMA``, time step ``DT``;
* the stop: every ``CHECK_EVERY`` steps LAMMPS computes the smallest non-excluded pair distance itself
  (``compute pair/local dist`` on a copy of its neighbour list, which has no excluded pair, then ``compute
  reduce min``), and ``fix halt`` ends the run once it is at least ``2 r - TARGET r_min``. The final centres
  are written once (``write_dump``) and checked independently (``fiberstudio.reproduce.check.overlap_check``,
  the same ``related_path``);
* varied radii (``per_fiber``, ``per_point``; :func:`lammps_input_radii`): lengths in ``2 r_min``, the balls
  typed by radius bins of ``RADIUS_BIN`` r_min with the soft cut-off ``r_I + r_J`` of each pair of types, every
  ball of mass 1 (``atom_style hybrid angle sphere``), and the stop on each ball's own radius: ``compute
  pair/local dist cutoff radius`` on per-ball diameters ``2 r - TARGET r_min`` lists exactly the pairs that
  overlap by more than ``TARGET r_min``, and the run halts once there is none.

``PROTOCOLS`` are the two ramps; each case reports the faster (median time), as the issue's measurement kept
the better of two ramps. LAMMPS runs as ``-sf omp -pk omp 2``, Fiber Studio with 2 numba threads.

Figures (``run(quick)``; ``quick`` runs only the planar case, once), for each case ``{case}``:

* ``{case}_balls``;
* ``{case}_lammps_s``: LAMMPS to the 0.1 r_min point, from just before its ``run`` (set-up included) to the
  halt (process start, reading the data file and the final dump not included); ``{case}_lammps_steps``;
  ``{case}_lammps_wall_s``: the whole LAMMPS process; ``{case}_lammps_loop_s``, ``{case}_lammps_loop_cpu_s``:
  LAMMPS's own loop time and its CPU time (all threads); ``{case}_lammps_ramp``: the faster ramp;
* ``{case}_fs_tenth_s`` / ``_steps``: Fiber Studio to the same point (its largest overlap at most 0.1 r_min;
  the packer's construction included, the random walk not, as for LAMMPS); ``{case}_fs_s`` / ``_steps``: to
  the end (converged, end step applied), ``{case}_fs_cpu_s`` (its CPU time, all threads), ``{case}_fs_status``,
  ``{case}_fs_hardcore`` (no overlapping pair by the independent check, ``related_path`` 5);
* ``{case}_{code}_kappa1`` / ``_kappa2`` / ``_beta``: the estimates at the end over the walk's (1: the walk's
  structure), ``{case}_{code}_bond_strain``: the largest ``|d / d_orig - 1|``, for ``code`` in ``lammps``
  (at the 0.1 r_min point) and ``fs`` (hardcore);
* ``{case}_fs_over_lammps``: the median of the paired ratios of Fiber Studio to hardcore over LAMMPS to
  0.1 r_min (``_process``: over the whole LAMMPS process); ``{case}_target_met``: Fiber Studio to hardcore
  within half of LAMMPS's time to 0.1 r_min (``lammps_s``), and each of kappa1, kappa2, beta at least as
  close to the walk's (``|log ratio|`` not larger).

The table printed to stderr also has the ranges over the repeats and both ramps. Without LAMMPS (``pip install
-e '.[reference]'``, as ``make bench`` does, or ``$FIBERSTUDIO_LAMMPS``) the module returns only a note.
"""

from __future__ import annotations

import math
import re
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.bench_lammps import find_lammps, lammps_env

TARGET = 0.1  # the push-off's end: the largest overlap at most this x r_min
REPEATS = 3
THREADS = 2
CHECK_EVERY = 5  # steps between LAMMPS's own overlap checks (fix halt)
MAX_LAMMPS_STEPS = 100_000
# LAMMPS units: lengths in ball diameters (sigma = 2 r), energies in epsilon, mass 1
K_BOND = 10_000.0  # harmonic bond stiffness (epsilon / sigma^2), E = K (d - d0)^2
K_ANGLE = 200.0  # harmonic angle stiffness (epsilon / rad^2), E = K (theta - theta0)^2
BOND_BIN = 1e-6  # rest lengths binned to this (sigma)
ANGLE_BIN_DEG = 0.5  # rest angles binned to this (degrees)
XMAX = 0.05  # largest move of a ball in one step (sigma): 0.1 r
DT = 0.005
GAMMA = 20.0  # fix viscous (mass / time): velocities relax in 1 / (GAMMA DT) = 10 steps
SKIN = 0.3  # neighbour skin (sigma)
RADIUS_BIN = 0.01  # varied radii: the soft cut-offs of one atom type per bin of this x r_min


@dataclass(frozen=True)
class Protocol:
    """One push-off: the soft prefactor ``A = rate x step`` (epsilon), damped dynamics, the fixed stiffnesses."""

    name: str
    rate: float
    k_bond: float = K_BOND
    k_angle: float = K_ANGLE
    xmax: float = XMAX
    dt: float = DT
    gamma: float = GAMMA


# A reaches 100 epsilon (a contact stiffness pi^2 A of 1000 epsilon / sigma^2) at step 50 or 20
PROTOCOLS = (Protocol("ramp2", 2.0), Protocol("ramp5", 5.0))

CASES: dict[str, dict | None] = {
    "table1": None,  # the table1-beta1 preset
    "ar25": {"seed": 1, "window": {"size": [100.0] * 3},
             "fibers": {"volume_fraction": 0.30, "length": 96.0, "radius": 2.0}},
    "planar": {"seed": 17, "window": {"size": [30.0] * 3},
               "fibers": {"volume_fraction": 0.30, "length": 20.0, "radius": 1.0}, "orientation": {"beta": 10.0}},
}

_LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps with (\d+) atoms")
_CPU = re.compile(r"^([0-9.]+)% CPU use", re.M)
_STAMP = re.compile(r"^PUSHOFF_T([0-9.]+)\s*$", re.M)
_DMIN = re.compile(r"^PUSHOFF (dmin|worst) ([0-9.eE+-]+) step (\d+)", re.M)


def case_config(name: str) -> Any:
    """The :class:`engine.config.Config` of a case of :data:`CASES`."""
    from engine.config import Config
    from engine.presets import preset

    spec = CASES[name]
    return preset("table1-beta1") if spec is None else Config(spec)


# ------------------------------------------------------------------------------------------------ topology
@dataclass
class Topology:
    """Bonds and angles of chains for LAMMPS (ball indices 0-based; the data file has them 1-based).

    Attributes
    ----------
    bonds : ndarray (B, 3) int64
        ``type, i, j``: the chain bonds ``i, i + 1`` first (types ``1 ... len(bond_lengths)``), then the
        exclusion bonds ``i, i + k`` for ``2 <= k <= related_path`` (type ``zero_type``).
    bond_lengths : ndarray
        Rest length of each harmonic bond type (the mean of its bin).
    zero_type : int
        The ``bond_style zero`` type (0: no exclusion bonds).
    angles : ndarray (A, 4) int64
        ``type, i - 1, i, i + 1`` for each joint ``i``.
    angle_values : ndarray
        Rest angle of each angle type in degrees (the mean of its bin).
    related_path : int
        Balls at most this many steps apart are bonded (chain or exclusion bonds), so never repel.
    """

    bonds: np.ndarray
    bond_lengths: np.ndarray
    zero_type: int
    angles: np.ndarray
    angle_values: np.ndarray
    related_path: int

    @property
    def n_bond_types(self) -> int:
        """Harmonic types plus the zero type."""
        return len(self.bond_lengths) + (1 if self.zero_type else 0)


def bin_types(values: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """1-based type of each value, one type per occupied bin ``[(k - 1/2) width, (k + 1/2) width)``, and each
    type's mean (a bin centred on a multiple of ``width``: equal values a rounding apart share their type)."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    keys = np.floor(values / width + 0.5).astype(np.int64)
    _, inv = np.unique(keys, return_inverse=True)
    inv = inv.reshape(-1)
    means = np.bincount(inv, weights=values) / np.bincount(inv)
    return inv.astype(np.int64) + 1, means


def topology(offsets: np.ndarray, d_orig: np.ndarray, a_orig: np.ndarray, related_path: int, scale: float = 1.0,
             bond_bin: float = BOND_BIN, angle_bin_deg: float = ANGLE_BIN_DEG) -> Topology:
    """Bonds, angles and exclusion bonds of the chains ``offsets`` (see :class:`Topology`).

    Parameters
    ----------
    offsets : ndarray (F+1,)
        Fiber ``f`` is balls ``offsets[f]:offsets[f+1]``.
    d_orig, a_orig : ndarray (N,)
        The walk's edge length per starting ball and joint angle per ball (radians), as ``FiberSystem`` has them.
    related_path : int
        Balls of one fiber at most this many steps apart never repel: the exclusion bonds reach that far.
    scale : float
        Lengths are divided by it (the ball diameter, LAMMPS's length unit here).
    bond_bin, angle_bin_deg : float
        Bin widths of the rest lengths (after ``scale``) and of the rest angles (degrees).
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    n = int(offsets[-1]) if offsets.size else 0
    fid = np.repeat(np.arange(offsets.size - 1), np.diff(offsets))
    pos = np.arange(n) - offsets[:-1][fid]  # index within the fiber
    left = (offsets[1:][fid] - 1) - np.arange(n)  # balls after this one in its fiber
    b = np.nonzero(left >= 1)[0]
    btype, blen = bin_types(np.asarray(d_orig, dtype=np.float64)[b] / scale, bond_bin)
    rows = [np.column_stack([btype, b, b + 1])]
    zero_type = len(blen) + 1
    for k in range(2, int(related_path) + 1):
        z = np.nonzero(left >= k)[0]
        rows.append(np.column_stack([np.full(z.size, zero_type, np.int64), z, z + k]))
    bonds = np.concatenate(rows).astype(np.int64).reshape(-1, 3)
    if not np.any(bonds[:, 0] == zero_type):
        zero_type = 0  # related_path < 2 or no chain long enough
    a = np.nonzero((pos >= 1) & (left >= 1))[0]
    atype, aval = bin_types(np.degrees(np.asarray(a_orig, dtype=np.float64)[a]), angle_bin_deg)
    angles = np.column_stack([atype, a - 1, a, a + 1]).astype(np.int64).reshape(-1, 4)
    return Topology(bonds, blen, zero_type, angles, aval, int(related_path))


def _wrapped(x: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unwrapped centres ``x`` wrapped into ``[0, box)`` (a rounding that gives exactly ``box`` becomes 0), and
    their image flags."""
    img = np.floor(x / box).astype(np.int64)
    xw = x - img * box
    over = xw >= box  # rounding can give exactly box
    img += over
    return np.clip(np.where(over, xw - box, xw), 0.0, None), img


def _write_data(path: Path, title: str, n_types: int, box: np.ndarray, topo: Topology, atoms_head: str,
                atoms: np.ndarray, fmt: str) -> None:
    """A LAMMPS data file: the counts, the box, ``atoms_head`` (the Masses section, if any, and the Atoms
    header), the ``atoms`` rows, then the bonds and angles of ``topo``."""
    with open(path, "w") as f:
        f.write(f"{title}\n\n")
        f.write(f"{atoms.shape[0]} atoms\n{len(topo.bonds)} bonds\n{len(topo.angles)} angles\n{n_types} atom types\n"
                f"{max(topo.n_bond_types, 1)} bond types\n{max(len(topo.angle_values), 1)} angle types\n\n")
        for k, ax in enumerate("xyz"):
            f.write(f"0.0 {float(box[k])!r} {ax}lo {ax}hi\n")
        f.write(atoms_head)
        np.savetxt(f, atoms, fmt=fmt)
        for name, rows in (("Bonds", topo.bonds), ("Angles", topo.angles)):
            if len(rows):
                f.write(f"\n{name}\n\n")
                np.savetxt(f, np.column_stack([np.arange(1, len(rows) + 1), rows[:, 0], rows[:, 1:] + 1]), fmt="%d")


def write_pushoff_data(path: Path, x: np.ndarray, offsets: np.ndarray, box: np.ndarray, topo: Topology) -> int:
    """Write chains (centres ``x`` unwrapped, in LAMMPS's units) and ``topo`` as an ``atom_style angle`` data
    file, the coordinates wrapped into ``[0, box)`` with image flags. Returns the number of atoms."""
    x = np.asarray(x, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    n = x.shape[0]
    xw, img = _wrapped(x, box)
    mol = np.repeat(np.arange(1, offsets.shape[0]), np.diff(offsets))
    atoms = np.column_stack([np.arange(1, n + 1), mol, np.ones(n, dtype=np.int64), xw, img])
    _write_data(path, "Fiber Studio push-off chains", 1, box, topo, "\nMasses\n\n1 1.0\n\nAtoms # angle\n\n", atoms,
                "%d %d %d %.12g %.12g %.12g %d %d %d")
    return n


def write_pushoff_data_radii(path: Path, x: np.ndarray, offsets: np.ndarray, box: np.ndarray, topo: Topology,
                             types: np.ndarray, stop_diameter: np.ndarray) -> int:
    """:func:`write_pushoff_data` for varied radii: ``atom_style hybrid angle sphere``, atom type ``types`` (the
    radius bin of each ball, 1-based), per-ball diameter ``stop_diameter`` (what the stop measures against,
    :func:`lammps_input_radii`) and a density that gives every ball mass 1, as with one radius."""
    x = np.asarray(x, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    n = x.shape[0]
    xw, img = _wrapped(x, box)
    mol = np.repeat(np.arange(1, offsets.shape[0]), np.diff(offsets))
    diam = np.asarray(stop_diameter, dtype=np.float64)
    atoms = np.column_stack([np.arange(1, n + 1), types, xw, mol, diam, 6.0 / (math.pi * diam**3), img])
    _write_data(path, "Fiber Studio push-off chains, varied radii", int(types.max(initial=1)), box, topo,
                "\nAtoms # hybrid\n\n", atoms, "%d %d %.12g %.12g %.12g %d %.12g %.12g %d %d %d")
    return n


def coefficient_lines(topo: Topology, proto: Protocol) -> str:
    """The ``bond_style`` / ``bond_coeff`` and ``angle_style`` / ``angle_coeff`` lines of ``topo``."""
    kb, ka = proto.k_bond, proto.k_angle
    lengths = topo.bond_lengths if len(topo.bond_lengths) else np.array([0.25])
    if topo.zero_type:
        lines = ["bond_style hybrid harmonic zero"]
        lines += [f"bond_coeff {t + 1} harmonic {kb!r} {float(d)!r}" for t, d in enumerate(lengths)]
        lines.append(f"bond_coeff {topo.zero_type} zero")
    else:
        lines = ["bond_style harmonic"] + [f"bond_coeff {t + 1} {kb!r} {float(d)!r}" for t, d in enumerate(lengths)]
    values = topo.angle_values if len(topo.angle_values) else np.array([180.0])
    lines.append("angle_style harmonic")
    lines += [f"angle_coeff {t + 1} {ka!r} {float(v)!r}" for t, v in enumerate(values)]
    return "\n".join(lines)


def lammps_input(data: str, dump: str, topo: Topology, proto: Protocol, threads: int, dmin_stop: float,
                 max_steps: int = MAX_LAMMPS_STEPS, check_every: int = CHECK_EVERY) -> str:
    """The push-off input (lengths in ball diameters): read ``data``, ramp the soft prefactor, damped dynamics
    until the smallest non-excluded pair distance is at least ``dmin_stop`` (looked at every ``check_every``
    steps) or ``max_steps``; print the wall clock before and after the run; dump the unwrapped centres."""
    # every excluded pair is a 1-2 pair (a chain bond or an exclusion bond): only those are left out
    stop = (f"compute pd all pair/local dist\ncompute dmin all reduce min c_pd inputs local\nvariable dmin equal "
            f"c_dmin\nfix stop all halt {check_every} v_dmin >= {dmin_stop!r} error continue message no")
    return _input(data, dump, topo, proto, threads, "angle", "pair_style soft 1.0\npair_coeff * * 0.0 1.0", stop,
                  "dmin", max_steps)


def _input(data: str, dump: str, topo: Topology, proto: Protocol, threads: int, atom_style: str, pair: str,
           stop: str, value: str, max_steps: int) -> str:
    """The push-off input around its atom style, ``pair`` lines and ``stop`` lines; prints ``PUSHOFF value``."""
    # every excluded pair is a 1-2 pair (a chain bond or an exclusion bond): only those are left out
    special = "special_bonds lj 0.0 1.0 1.0" if topo.related_path >= 1 else "special_bonds lj 1.0 1.0 1.0"
    return f"""units lj
atom_style {atom_style}
boundary p p p
package omp {threads}
suffix omp
{special}
read_data {data}
{pair}
{coefficient_lines(topo, proto)}
neighbor {SKIN} bin
neigh_modify every 1 delay 0 check yes
variable a equal "{proto.rate!r} * step"
fix ramp all adapt 1 pair soft a * * v_a
fix move all nve/limit {proto.xmax!r}
fix damp all viscous {proto.gamma!r}
timestep {proto.dt!r}
{stop}
thermo_style custom step pe ebond eangle v_a
thermo 0
shell date +PUSHOFF_T%s.%N
run {max_steps}
shell date +PUSHOFF_T%s.%N
print "PUSHOFF {value} ${{{value}}} step $(step)"
write_dump all custom {dump} id xu yu zu modify sort id format float %.12g
"""


def lammps_input_radii(data: str, dump: str, topo: Topology, proto: Protocol, threads: int,
                       type_radii: np.ndarray, max_steps: int = MAX_LAMMPS_STEPS,
                       check_every: int = CHECK_EVERY) -> str:
    """:func:`lammps_input` for varied radii (lengths in ``2 r_min``). Each pair of atom types has the soft
    cut-off ``r_I + r_J`` of its radius bins' means ``type_radii``. The stop: every ``check_every`` steps
    ``compute pair/local dist cutoff radius`` lists the non-excluded pairs closer than the sum of their
    per-ball diameters' halves, which the data file sets to ``r - TARGET r_min / 2`` (each ball's exact radius),
    so it lists exactly the pairs overlapping by more than ``TARGET r_min``; the run halts once there is none
    (``compute reduce max`` gives -1e20 for an empty list). Prints ``PUSHOFF worst`` (that largest distance;
    negative once clear)."""
    rr = np.asarray(type_radii, dtype=np.float64)
    pair = "\n".join([f"pair_style soft {float(2.0 * rr.max())!r}"]
                     + [f"pair_coeff {i + 1} {j + 1} 0.0 {float(rr[i] + rr[j])!r}"
                        for i in range(rr.size) for j in range(i, rr.size)])
    stop = (f"compute pd all pair/local dist cutoff radius\ncompute worst all reduce max c_pd inputs local\n"
            f"variable worst equal c_worst\nfix stop all halt {check_every} v_worst < 0.0 error continue message no")
    return _input(data, dump, topo, proto, threads, "hybrid angle sphere", pair, stop, "worst", max_steps)


def read_dump(path: Path, n: int) -> np.ndarray:
    """Centres (N, 3), in id order, of a ``write_dump ... custom id xu yu zu`` file."""
    lines = Path(path).read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS"))
    arr = np.loadtxt(lines[k + 1:k + 1 + n], ndmin=2)
    if arr.shape[0] != n:
        raise RuntimeError(f"the dump has {arr.shape[0]} atoms, expected {n}")
    return np.ascontiguousarray(arr[np.argsort(arr[:, 0]), 1:4])


def parse_output(stdout: str) -> dict:
    """``run_s`` (the wall clock around the ``run``), ``loop_s``, ``loop_cpu_s`` (the loop's CPU time, all
    threads), ``steps``, and ``dmin`` (one radius) or ``worst`` (varied radii, :func:`lammps_input_radii`) of a
    push-off's output."""
    stamps = [float(v) for v in _STAMP.findall(stdout)]
    loops = _LOOP.findall(stdout)
    cpu = _CPU.findall(stdout)
    m = _DMIN.search(stdout)
    if len(stamps) != 2 or len(loops) != 1 or m is None:
        raise RuntimeError(f"unexpected LAMMPS output: ...{stdout[-1500:]}")
    loop = float(loops[0][0])
    return {"run_s": stamps[1] - stamps[0], "loop_s": loop,
            "loop_cpu_s": loop * float(cpu[0]) / 100.0 if len(cpu) == 1 else math.nan, "steps": int(m.group(3)),
            m.group(1): float(m.group(2))}


def run_lammps(exe: str, system: Any, related_path: int, proto: Protocol, work: Path, threads: int = THREADS,
               target: float = TARGET, max_steps: int = MAX_LAMMPS_STEPS) -> dict:
    """One push-off of ``system`` (a ``FiberSystem``, not changed) in a fresh LAMMPS process in ``work``.

    Returns
    -------
    dict
        ``run_s`` (set-up and run, to the halt), ``loop_s`` and ``loop_cpu_s`` (LAMMPS's loop time and its CPU
        time), ``steps``, ``wall_s`` (the whole process), ``x`` (final centres, unwrapped, in the system's
        units), ``dmin`` (LAMMPS's smallest pair distance at the end, in units of ``2 r``) and ``reached``
        (the stop was met).

    With varied radii the lengths are in ``2 r_min``, the atoms typed by radius bins of ``RADIUS_BIN`` r_min
    and the stop measured on each ball's own radius (:func:`lammps_input_radii`); ``dmin`` is then NaN.
    """
    rmin = float(system.r.min()) if system.n_balls else 1.0
    varied = bool(system.n_balls) and float(system.r.max()) != rmin
    sigma = 2.0 * rmin
    topo = topology(system.offsets, system.d_orig, system.a_orig, related_path, scale=sigma)
    data, dump, inp = work / "chains.data", work / "final.dump", work / f"in.{proto.name}"
    if varied:
        types, type_radii = bin_types(system.r / sigma, RADIUS_BIN * rmin / sigma)
        write_pushoff_data_radii(data, system.x / sigma, system.offsets, system.box / sigma, topo, types,
                                 (2.0 * system.r - target * rmin) / sigma)
        inp.write_text(lammps_input_radii(data.name, dump.name, topo, proto, threads, type_radii, max_steps))
    else:
        write_pushoff_data(data, system.x / sigma, system.offsets, system.box / sigma, topo)
        dmin_stop = (2.0 * rmin - target * rmin) / sigma
        inp.write_text(lammps_input(data.name, dump.name, topo, proto, threads, dmin_stop, max_steps))
    t0 = time.perf_counter()
    p = subprocess.run([exe, "-in", inp.name, "-log", "none", "-echo", "none", "-nocite"], capture_output=True,
                       text=True, cwd=str(work), env=lammps_env(exe, threads), timeout=3600)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"LAMMPS failed ({p.returncode}): {(p.stdout + p.stderr)[-1500:]}")
    out = parse_output(p.stdout)
    out.update(wall_s=wall, x=read_dump(dump, system.n_balls) * sigma)
    if varied:
        out.update(reached=out.pop("worst") < 0.0, dmin=math.nan)
    else:
        out["reached"] = out["dmin"] >= dmin_stop
    return out


# ------------------------------------------------------------------------------------------------ measuring
def bond_strain(x: np.ndarray, offsets: np.ndarray, d_orig: np.ndarray) -> float:
    """Largest ``|d / d_orig - 1|`` over the chains' edges."""
    n = x.shape[0]
    if n < 2:
        return 0.0
    last = np.zeros(n, dtype=bool)
    last[offsets[1:][np.diff(offsets) > 0] - 1] = True
    i = np.nonzero(~last)[0]
    if i.size == 0:
        return 0.0
    d = np.linalg.norm(x[i + 1] - x[i], axis=1)
    return float(np.max(np.abs(d / d_orig[i] - 1.0)))


def structure(system: Any, axis: tuple[float, float, float]) -> dict[str, float]:
    """``kappa1``, ``kappa2``, ``beta`` estimates and the largest bond strain of a ``FiberSystem``."""
    from engine.estimators import beta_mle, chords, kappa_hats

    k1, k2 = kappa_hats(system)
    return {"kappa1": float(k1), "kappa2": float(k2), "beta": float(beta_mle(chords(system), axis)),
            "bond_strain": bond_strain(system.x, system.offsets, system.d_orig)}


def max_overlap(system: Any, x: np.ndarray, related_path: int) -> float:
    """Largest overlap of centres ``x`` with the radii and chains of ``system``, in units of r_min."""
    from fiberstudio.reproduce.check import overlap_check

    res = overlap_check(x, system.r, system.offsets, system.box, related_path=related_path)
    return float(res["max_overlap"]) / float(system.r.min())


def run_fiberstudio(cfg: Any, walk: Any, target: float = TARGET) -> dict:
    """Fiber Studio's default schedule on a copy of ``walk``: the time and steps to the point where its largest
    overlap is at most ``target`` r_min, then to the end (acceptance and end step included)."""
    from engine.packer import Packer
    from engine.runner import Observer, Runner
    from fiberstudio.reproduce.check import overlap_check

    limit = target * float(walk.r.min())

    class Tenth(Observer):
        """Notes the first step that started from a configuration with its largest overlap within the limit."""

        def __init__(self, t0: float) -> None:
            self.t0 = self.prev = t0
            self.hit: tuple[float, int] | None = None

        def step(self, runner: Runner, record: Any) -> None:
            now = time.perf_counter()
            if self.hit is None and record.max_overlap <= limit:  # the configuration the step started from
                self.hit = (self.prev - self.t0, int(record.step) - 1)
            self.prev = now

    system = walk.copy()
    c0 = time.process_time()
    t0 = time.perf_counter()
    pk = Packer(system, cfg)
    ob = Tenth(t0)
    runner = Runner(pk, observers=[ob])
    status = runner.run()
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    s = pk.system
    check = overlap_check(s.x, s.r, s.offsets, s.box, related_path=int(cfg.packing.related_path))
    hit = ob.hit if ob.hit is not None else (math.nan, -1)
    return {"tenth_s": hit[0], "tenth_steps": hit[1], "s": seconds, "cpu_s": cpu, "steps": pk.step_count,
            "status": str(status), "hardcore": check["overlap_pairs"] == 0, "system": s,
            "rounds": [(e["name"], int(e["steps"]), e["outcome"]) for e in runner.log if e["outcome"] != "skipped"]}


def closer(fs: float, lm: float) -> bool:
    """Whether a ratio to the walk's ``fs`` is at least as close to 1 as ``lm`` (``|log|``)."""
    if not (fs > 0 and lm > 0 and math.isfinite(fs) and math.isfinite(lm)):
        return False
    return abs(math.log(fs)) <= abs(math.log(lm)) + 1e-12


def target_met(fs_s: float, lammps_s: float, fs_ratios: dict[str, float], lammps_ratios: dict[str, float]) -> bool:
    """The issue's target: Fiber Studio to hardcore within half of LAMMPS's time to 0.1 r_min, and kappa1, kappa2
    and beta at least as close to the walk's."""
    fast = fs_s <= 0.5 * lammps_s
    return bool(fast and all(closer(fs_ratios[k], lammps_ratios[k]) for k in ("kappa1", "kappa2", "beta")))


# ------------------------------------------------------------------------------------------------ the bench
def bench_case(name: str, exe: str, repeats: int) -> dict:
    """Alternate the push-off (each ramp) and Fiber Studio ``repeats`` times on case ``name``."""
    from engine.randomwalk import random_walk

    cfg = case_config(name)
    walk = random_walk(cfg)
    rp = int(cfg.packing.related_path)
    ref = structure(walk, cfg.axis)
    lm: dict[str, list[dict]] = {p.name: [] for p in PROTOCOLS}
    fs: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="fs-pushoff-") as tmp:
        for rep in range(repeats):
            for proto in PROTOCOLS:
                work = Path(tmp) / f"{proto.name}-{rep}"
                work.mkdir()
                r = run_lammps(exe, walk, rp, proto, work)
                x = r.pop("x")
                r["max_overlap"] = max_overlap(walk, x, rp)
                final = walk.copy()
                final.x = x
                r["structure"] = structure(final, cfg.axis)
                lm[proto.name].append(r)
            f = run_fiberstudio(cfg, walk)
            f["structure"] = structure(f.pop("system"), cfg.axis)
            fs.append(f)
            print(f"[bench_pushoff {name} repeat {rep + 1}: LAMMPS "
                  + ", ".join(f"{k} {v[-1]['run_s']:.2f} s {v[-1]['steps']} steps" for k, v in lm.items())
                  + f"; Fiber Studio 0.1 r_min {f['tenth_s']:.2f} s {f['tenth_steps']} steps, hardcore "
                  f"{f['s']:.2f} s {f['steps']} steps ({f['status']})]", file=sys.stderr, flush=True)
    return {"name": name, "balls": walk.n_balls, "walk": ref, "lammps": lm, "fs": fs}


def summarise(res: dict) -> dict:
    """Medians and ranges of one case of :func:`bench_case`; the faster ramp is LAMMPS's figure."""
    med = statistics.median
    ref = res["walk"]
    best = min(res["lammps"], key=lambda k: med(r["run_s"] for r in res["lammps"][k]))
    lruns, fruns = res["lammps"][best], res["fs"]

    def ratios(runs: list[dict]) -> dict[str, float]:
        out = {k: med(r["structure"][k] / ref[k] for r in runs) for k in ("kappa1", "kappa2", "beta")}
        out["bond_strain"] = med(r["structure"]["bond_strain"] for r in runs)
        return out

    lr, fr = ratios(lruns), ratios(fruns)
    out = {"balls": res["balls"], "lammps_ramp": best,
           "lammps_s": med(r["run_s"] for r in lruns), "lammps_range": _range(r["run_s"] for r in lruns),
           "lammps_steps": med(r["steps"] for r in lruns), "lammps_wall_s": med(r["wall_s"] for r in lruns),
           "lammps_loop_s": med(r["loop_s"] for r in lruns),
           "lammps_overlap": max(r["max_overlap"] for r in lruns),
           "lammps_reached": all(r["reached"] for r in lruns),
           "fs_tenth_s": med(r["tenth_s"] for r in fruns), "fs_tenth_range": _range(r["tenth_s"] for r in fruns),
           "fs_tenth_steps": med(r["tenth_steps"] for r in fruns),
           "fs_s": med(r["s"] for r in fruns), "fs_range": _range(r["s"] for r in fruns),
           "fs_steps": med(r["steps"] for r in fruns), "fs_status": fruns[-1]["status"],
           "fs_hardcore": all(r["hardcore"] for r in fruns),
           "fs_over_lammps": med(f["s"] / lm["run_s"] for f, lm in zip(fruns, lruns)),
           "fs_over_lammps_process": med(f["s"] / lm["wall_s"] for f, lm in zip(fruns, lruns)),
           "lammps_loop_cpu_s": med(r["loop_cpu_s"] for r in lruns), "fs_cpu_s": med(r["cpu_s"] for r in fruns),
           "others": {k: (med(r["run_s"] for r in v), med(r["steps"] for r in v),
                          med(r["structure"]["kappa2"] / ref["kappa2"] for r in v))
                      for k, v in res["lammps"].items() if k != best}}
    for k, v in lr.items():
        out[f"lammps_{k}"] = v
    for k, v in fr.items():
        out[f"fs_{k}"] = v
    out["target_met"] = target_met(out["fs_s"], out["lammps_s"], fr, lr) and out["fs_hardcore"]
    return out


def _range(values: Any) -> tuple[float, float]:
    v = list(values)
    return (min(v), max(v))


def report(rows: dict[str, dict], repeats: int) -> list[str]:
    """The side-by-side table (medians of ``repeats``, ranges in brackets)."""
    lines = [f"LAMMPS fast push-off to {TARGET:g} r_min against Fiber Studio's default schedule (medians of "
             f"{repeats}; LAMMPS: the faster of {', '.join(p.name for p in PROTOCOLS)}; structure: estimate over "
             "the walk's)",
             f"  {'case':8s} {'balls':>6s} | {'LAMMPS to 0.1':>24s} | {'FS to 0.1':>23s} | {'FS to hardcore':>24s} | "
             "FS/LMP | kappa1 LMP FS | kappa2 LMP FS | beta LMP  FS  | strain LMP FS | target"]
    for name, r in rows.items():
        def t(s: float, rng: tuple[float, float]) -> str:
            return f"{s:5.2f} s ({rng[0]:.2f}-{rng[1]:.2f})"
        lines.append(
            f"  {name:8s} {r['balls']:6d} | {t(r['lammps_s'], r['lammps_range'])} {r['lammps_steps']:5.0f} st"
            f" | {t(r['fs_tenth_s'], r['fs_tenth_range'])} {r['fs_tenth_steps']:4.0f} st"
            f" | {t(r['fs_s'], r['fs_range'])} {r['fs_steps']:5.0f} st"
            f" | {r['fs_over_lammps']:6.2f} |   {r['lammps_kappa1']:4.2f} {r['fs_kappa1']:4.2f}"
            f" |   {r['lammps_kappa2']:4.2f} {r['fs_kappa2']:4.2f} |   {r['lammps_beta']:4.2f} {r['fs_beta']:4.2f}"
            f" |  {r['lammps_bond_strain']:4.2f} {r['fs_bond_strain']:4.2f} |"
            f" {'met' if r['target_met'] else 'NOT met'}")
    lines.append("  LAMMPS time: set-up and run to the halt (the whole process, reading the data file included: "
                 + ", ".join(f"{n} {r['lammps_wall_s']:.2f} s, FS/LMP {r['fs_over_lammps_process']:.1f}"
                             for n, r in rows.items())
                 + "); CPU time, all threads (LAMMPS loop / FS to hardcore): "
                 + ", ".join(f"{n} {r['lammps_loop_cpu_s']:.2f} / {r['fs_cpu_s']:.2f} s" for n, r in rows.items())
                 + "; the other ramp: "
                 + ", ".join(f"{n} {k} {v[0]:.2f} s {v[1]:.0f} st kappa2 {v[2]:.2f}"
                             for n, r in rows.items() for k, v in r["others"].items()))
    lines.append("  FS: Fiber Studio (packer construction included, the random walk not, for both); strain: the "
                 "largest |d / d_orig - 1|; target: FS to hardcore <= 0.5 x LAMMPS to 0.1 r_min and kappa1, kappa2, "
                 "beta at least as close to the walk's")
    return lines


NO_LAMMPS = "no LAMMPS found: pip install -e '.[reference]' (as make bench does), or set FIBERSTUDIO_LAMMPS"


def prepare(name: str) -> str | None:
    """LAMMPS's executable for benchmark ``name``, with numba at ``THREADS`` threads and its kernels compiled;
    None (and :data:`NO_LAMMPS` on stderr) without LAMMPS."""
    exe = find_lammps()
    if exe is None:
        print(f"{name}: {NO_LAMMPS}", file=sys.stderr)
        return None
    import numba

    from benchmarks.bench_engine import _warm_up

    numba.set_num_threads(min(THREADS, numba.config.NUMBA_NUM_THREADS))
    _warm_up()
    return exe


def run(quick: bool = False) -> dict[str, float | str]:
    """The side-by-side benchmark (see the module docstring)."""
    exe = prepare("bench_pushoff")
    if exe is None:
        return {"note": NO_LAMMPS}
    import numba

    names = ["planar"] if quick else list(CASES)
    repeats = 1 if quick else REPEATS
    rows = {name: summarise(bench_case(name, exe, repeats)) for name in names}
    for line in report(rows, repeats):
        print(line, file=sys.stderr)
    out: dict[str, float | str] = {"threads": float(numba.get_num_threads())}
    keys = ("lammps_s", "lammps_steps", "lammps_wall_s", "lammps_loop_s", "lammps_loop_cpu_s", "fs_tenth_s",
            "fs_tenth_steps", "fs_s", "fs_steps", "fs_cpu_s", "fs_over_lammps", "fs_over_lammps_process",
            "lammps_kappa1", "fs_kappa1", "lammps_kappa2", "fs_kappa2", "lammps_beta", "fs_beta",
            "lammps_bond_strain", "fs_bond_strain")
    for name, r in rows.items():
        out[f"{name}_balls"] = float(r["balls"])
        out[f"{name}_lammps_ramp"] = r["lammps_ramp"]
        for k in keys:
            out[f"{name}_{k}"] = float(r[k])
        out[f"{name}_fs_status"] = r["fs_status"]
        out[f"{name}_fs_hardcore"] = "yes" if r["fs_hardcore"] else "no"
        out[f"{name}_target_met"] = "yes" if r["target_met"] else "no"
    return out
