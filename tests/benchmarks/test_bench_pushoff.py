"""Structural tests of the LAMMPS push-off benchmark (``benchmarks/bench_pushoff.py``).

They check what the benchmark writes and measures without running LAMMPS (``make test`` does not install it):
the bonds, exclusion bonds and angles of the topology, the data file, the input's exclusions, ramp and stop, the
parsing of LAMMPS's output and dump, and the overlap and structure measured on hand-built configurations. One
test runs LAMMPS for zero steps where it is installed, to check that its pair list leaves out exactly the pairs
Fiber Studio relates.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from benchmarks import bench_pushoff as B
from engine.randomwalk import original_geometry
from engine.system import FiberSystem


def chains(x: np.ndarray, offsets: list[int], r: float = 1.0, box: float = 20.0) -> FiberSystem:
    """A FiberSystem of the given unwrapped centres, with the walk's geometry taken from them."""
    x = np.asarray(x, dtype=np.float64)
    off = np.asarray(offsets, dtype=np.int64)
    d, a = original_geometry(x, off, parallel=False)
    n, nf = x.shape[0], off.size - 1
    return FiberSystem(x, np.full(n, r), np.tile([0.0, 0.0, 1.0], (n, 1)), off, np.full(3, box),
                       np.tile([0.0, 0.0, 1.0], (nf, 1)), d, a)


def zigzag(n: int, step: float = 0.5, bend_deg: float = 150.0) -> np.ndarray:
    """A planar chain of ``n`` balls ``step`` apart, every joint at ``bend_deg``, turning the same way (it curls)."""
    x = np.zeros((n, 3))
    heading = 0.0
    for i in range(1, n):
        x[i] = x[i - 1] + step * np.array([math.cos(heading), math.sin(heading), 0.0])
        heading += math.radians(180.0 - bend_deg)
    return x


def test_topology_has_the_chain_bonds_exclusion_bonds_and_angles():
    off = np.array([0, 7, 10, 11])  # fibers of 7, 3 and 1 balls
    d = np.zeros(11)
    d[[0, 1, 2, 3, 4, 5, 7, 8]] = 0.5
    d[3] = 0.5 * (1.0 + 2e-16)  # a rounding apart: the same type
    a = np.full(11, math.pi)
    a[1:6] = np.radians([169.9, 170.0, 171.1, 165.1, 170.1])
    a[8] = np.radians(160.1)
    t = B.topology(off, d, a, related_path=5, scale=2.0)
    chain = t.bonds[t.bonds[:, 0] != t.zero_type]
    assert {(i, j) for _, i, j in chain.tolist()} == {(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (7, 8), (8, 9)}
    np.testing.assert_allclose(t.bond_lengths, [0.25])  # one rest length, scaled by the diameter
    assert set(chain[:, 0].tolist()) == {1}
    zero = {(i, j) for ty, i, j in t.bonds.tolist() if ty == t.zero_type}
    want = {(i, i + k) for i in range(7) for k in range(2, 6) if i + k < 7} | {(7, 9)}
    assert zero == want  # 14 in the 7-ball fiber, 1 in the 3-ball one, none across fibers
    assert t.zero_type == 2 and t.n_bond_types == 2
    # every pair of one fiber at most related_path steps apart is bonded (a 1-2 pair), and no other
    bonded = {(i, j) for _, i, j in t.bonds.tolist()}
    fid = np.repeat(np.arange(3), np.diff(off))
    related = {(i, j) for i in range(11) for j in range(i + 1, 11) if fid[i] == fid[j] and j - i <= 5}
    assert bonded == related
    assert [tuple(r[1:]) for r in t.angles.tolist()] == [(0, 1, 2), (1, 2, 3), (2, 3, 4), (3, 4, 5), (4, 5, 6),
                                                         (7, 8, 9)]
    # 0.5-degree bins: 169.9, 170.0 and 170.1 share a type at their mean; 171.1, 165.1 and 160.1 have their own
    theta0 = t.angle_values[t.angles[:, 0] - 1]
    np.testing.assert_allclose(theta0, [170.0, 170.0, 171.1, 165.1, 170.0, 160.1])
    assert len(t.angle_values) == 4


def test_topology_rest_values_are_within_a_bin_of_the_walk():
    from engine.randomwalk import random_walk

    cfg = B.case_config("planar").with_values({"window.size": [12.0] * 3})
    w = random_walk(cfg)
    t = B.topology(w.offsets, w.d_orig, w.a_orig, 5, scale=2.0 * float(w.r.max()))
    joints = t.angles[:, 2]
    theta0 = t.angle_values[t.angles[:, 0] - 1]
    assert np.all(np.abs(theta0 - np.degrees(w.a_orig[joints])) < B.ANGLE_BIN_DEG)
    chain = t.bonds[t.bonds[:, 0] != t.zero_type]
    d0 = t.bond_lengths[chain[:, 0] - 1] * 2.0 * float(w.r.max())
    np.testing.assert_allclose(d0, w.d_orig[chain[:, 1]], rtol=1e-5)
    assert chain.shape[0] == w.n_balls - w.n_fibers
    assert t.angles.shape[0] == w.n_balls - 2 * w.n_fibers


def test_related_path_below_two_has_no_exclusion_bonds():
    off = np.array([0, 6])
    t = B.topology(off, np.r_[np.full(5, 0.5), 0.0], np.full(6, 3.0), related_path=1)
    assert t.zero_type == 0 and t.bonds.shape == (5, 3)
    inp = B.lammps_input("d", "f", t, B.PROTOCOLS[0], 2, 0.95)
    assert "special_bonds lj 0.0 1.0 1.0" in inp and "bond_style harmonic\n" in inp
    t0 = B.topology(off, np.r_[np.full(5, 0.5), 0.0], np.full(6, 3.0), related_path=0)
    assert "special_bonds lj 1.0 1.0 1.0" in B.lammps_input("d", "f", t0, B.PROTOCOLS[0], 2, 0.95)


def _section(text: str, name: str, rows: int) -> np.ndarray:
    lines = text.splitlines()
    k = lines.index(name)
    return np.array([[float(v) for v in ln.split()] for ln in lines[k + 2:k + 2 + rows]])


def test_data_file_wraps_into_the_box_with_image_flags(tmp_path):
    x = zigzag(8) + np.array([9.0, -0.2, 19.8])  # crosses the x and y faces, one ball at z >= box
    x[3, 2] = -1e-17  # wraps to the box side itself: must become 0 with image 0
    s = chains(np.vstack([x, zigzag(3) + 5.0]), [0, 8, 11])
    t = B.topology(s.offsets, s.d_orig, s.a_orig, 5)
    n = B.write_pushoff_data(tmp_path / "c.data", s.x, s.offsets, s.box, t)
    text = (tmp_path / "c.data").read_text()
    assert n == 11
    assert f"{len(t.bonds)} bonds" in text and f"{len(t.angles)} angles" in text
    assert f"{t.n_bond_types} bond types" in text and f"{len(t.angle_values)} angle types" in text
    atoms = _section(text, "Atoms # angle", n)
    np.testing.assert_array_equal(atoms[:, 0], np.arange(1, n + 1))
    np.testing.assert_array_equal(atoms[:, 1], [1] * 8 + [2] * 3)  # molecule = fiber
    xw, img = atoms[:, 3:6], atoms[:, 6:9]
    assert np.all(xw >= 0.0) and np.all(xw < 20.0)
    np.testing.assert_allclose(xw + img * 20.0, s.x, atol=1e-9)
    bonds = _section(text, "Bonds", len(t.bonds)).astype(int)
    np.testing.assert_array_equal(bonds[:, 1:], np.column_stack([t.bonds[:, 0], t.bonds[:, 1:] + 1]))
    angles = _section(text, "Angles", len(t.angles)).astype(int)
    np.testing.assert_array_equal(angles[:, 2:], t.angles[:, 1:] + 1)


def test_input_has_the_exclusions_ramp_dynamics_and_stop():
    off = np.array([0, 8])
    s = chains(zigzag(8), off)
    t = B.topology(s.offsets, s.d_orig, s.a_orig, 5, scale=2.0)
    p = B.Protocol("x", 3.0)
    inp = B.lammps_input("chains.data", "final.dump", t, p, 2, 0.95, max_steps=777)
    lines = inp.splitlines()
    assert lines.index("special_bonds lj 0.0 1.0 1.0") < next(i for i, ln in enumerate(lines)
                                                               if ln.startswith("read_data"))
    assert "pair_style soft 1.0" in lines  # cut-off 2 r in units of 2 r
    assert "bond_style hybrid harmonic zero" in lines
    bc = [ln.split() for ln in lines if ln.startswith("bond_coeff 1 ")]
    assert len(bc) == 1 and bc[0][2] == "harmonic" and float(bc[0][3]) == B.K_BOND
    assert float(bc[0][4]) == pytest.approx(0.25)  # the rest length in units of 2 r
    assert f"bond_coeff {t.zero_type} zero" in lines
    assert sum(ln.startswith("angle_coeff") for ln in lines) == len(t.angle_values)
    for k, v in enumerate(t.angle_values):
        assert f"angle_coeff {k + 1} {B.K_ANGLE!r} {float(v)!r}" in lines
    assert 'variable a equal "3.0 * step"' in lines
    assert "fix ramp all adapt 1 pair soft a * * v_a" in lines
    assert f"fix move all nve/limit {B.XMAX!r}" in lines and f"fix damp all viscous {B.GAMMA!r}" in lines
    assert "compute pd all pair/local dist" in lines
    assert "compute dmin all reduce min c_pd inputs local" in lines
    assert f"fix stop all halt {B.CHECK_EVERY} v_dmin >= 0.95 error continue message no" in lines
    assert "run 777" in lines
    assert lines.count("shell date +PUSHOFF_T%s.%N") == 2
    assert re.search(r"^write_dump all custom final.dump id xu yu zu modify sort id", inp, re.M)


def test_varied_radii_data_file_types_diameters_and_unit_masses(tmp_path):
    """Varied radii: each ball's type is its radius bin, its diameter the stop's ``2 r - 0.1 r_min`` and its mass 1."""
    s = chains(np.vstack([zigzag(6) + 3.0, zigzag(4) + [3.0, 3.0, 12.0]]), [0, 6, 10])
    s.r = np.array([1.0, 1.004, 1.3, 1.3, 1.0, 2.0, 1.5, 1.5, 1.5, 1.5])  # 1.0 and 1.004 share a 0.01 bin
    sigma = 2.0
    types, tr = B.bin_types(s.r / sigma, B.RADIUS_BIN * 1.0 / sigma)
    assert types.max() == 4 and types[0] == types[1] and types[2] != types[0]
    np.testing.assert_allclose(tr[types - 1], s.r / sigma, atol=B.RADIUS_BIN)
    t = B.topology(s.offsets, s.d_orig, s.a_orig, 5, scale=sigma)
    stop = (2.0 * s.r - B.TARGET * 1.0) / sigma
    n = B.write_pushoff_data_radii(tmp_path / "c.data", s.x / sigma, s.offsets, s.box / sigma, t, types, stop)
    text = (tmp_path / "c.data").read_text()
    assert n == 10 and "4 atom types" in text and "Masses" not in text
    atoms = _section(text, "Atoms # hybrid", n)
    np.testing.assert_array_equal(atoms[:, 1], types)
    np.testing.assert_array_equal(atoms[:, 5], [1] * 6 + [2] * 4)  # molecule = fiber
    np.testing.assert_allclose(atoms[:, 2:5] + atoms[:, 8:11] * 10.0, s.x / sigma, atol=1e-9)
    np.testing.assert_allclose(atoms[:, 6], stop, rtol=1e-11)
    np.testing.assert_allclose(atoms[:, 7] * math.pi / 6.0 * atoms[:, 6] ** 3, 1.0, rtol=1e-9)  # mass 1
    inp = B.lammps_input_radii("c.data", "d.dump", t, B.PROTOCOLS[0], 2, tr, max_steps=99)
    lines = inp.splitlines()
    assert "atom_style hybrid angle sphere" in lines
    coeffs = [ln.split() for ln in lines if ln.startswith("pair_coeff")]
    assert len(coeffs) == 4 * 5 // 2  # every pair of types once
    for c in coeffs:
        i, j = int(c[1]), int(c[2])
        assert i <= j and float(c[3]) == 0.0 and float(c[4]) == pytest.approx(tr[i - 1] + tr[j - 1], rel=1e-12)
    assert "compute pd all pair/local dist cutoff radius" in lines
    assert f"fix stop all halt {B.CHECK_EVERY} v_worst < 0.0 error continue message no" in lines
    assert "fix ramp all adapt 1 pair soft a * * v_a" in lines and "run 99" in lines


def test_parse_output_and_read_dump(tmp_path):
    out = ("LAMMPS (22 Jul 2025)\nPUSHOFF_T100.25\nLoop time of 0.4 on 2 procs for 55 steps with 10 atoms\n\n"
           "Performance: 1 tau/day\n150.0% CPU use with 1 MPI tasks x 2 OpenMP threads\n"
           "PUSHOFF_T100.75\nPUSHOFF dmin 0.951234 step 55\n")
    assert B.parse_output(out) == {"run_s": 0.5, "loop_s": 0.4, "loop_cpu_s": pytest.approx(0.6), "steps": 55,
                                   "dmin": 0.951234}
    with pytest.raises(RuntimeError):
        B.parse_output("ERROR: something")
    (tmp_path / "d").write_text("ITEM: TIMESTEP\n55\nITEM: NUMBER OF ATOMS\n3\nITEM: BOX BOUNDS pp pp pp\n0 1\n0 1\n"
                                "0 1\nITEM: ATOMS id xu yu zu\n2 1.5 0 0\n1 -0.25 2 3\n3 4 5 6\n")
    np.testing.assert_array_equal(B.read_dump(tmp_path / "d", 3), [[-0.25, 2, 3], [1.5, 0, 0], [4, 5, 6]])
    with pytest.raises(RuntimeError):
        B.read_dump(tmp_path / "d", 4)


def test_overlap_is_measured_over_non_related_pairs_and_the_periodic_image():
    # a curled chain (a 30-degree turn at every joint): balls 4, 5 and 6 steps apart are closer than 2 r
    x = zigzag(7, bend_deg=150.0) + 5.0
    s = chains(np.vstack([x, np.array([[15.0, 15.0, 15.0], [0.4, 10.0, 10.0]])]), [0, 7, 8, 9], r=1.0)
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    assert np.all(np.diag(d, 4) < 2.0) and np.all(np.diag(d, 5) < 2.0) and np.all(np.diag(d, 6) < 2.0)
    want_curl = 2.0 - float(np.min(np.diag(d, 6)))  # only the pair 6 steps apart is not related
    s.x[7] = [x[0, 0] - 0.3 + 20.0, x[0, 1], x[0, 2]]  # 0.3 from ball 0 through the periodic face: overlap 1.7
    assert B.max_overlap(s, s.x, 5) == pytest.approx(1.7)
    far = s.x.copy()
    far[7] = [15.0, 15.0, 15.0]
    assert B.max_overlap(s, far, 5) == pytest.approx(want_curl)
    i3, j3 = np.triu_indices(7, 4)  # related_path 3: the pairs 4 and more steps apart count
    assert B.max_overlap(s, far, 3) == pytest.approx(2.0 - float(np.min(d[i3, j3])))


def test_structure_and_bond_strain_of_a_hand_built_chain():
    x = np.column_stack([np.arange(6) * 0.5, np.zeros(6), np.zeros(6)])
    s = chains(x, [0, 6])
    st = B.structure(s, (0.0, 0.0, 1.0))
    assert st["bond_strain"] == pytest.approx(0.0, abs=1e-12)
    assert st["kappa1"] == math.inf and st["kappa2"] == math.inf  # straight: no variance
    y = x.copy()
    y[3:] += [0.1, 0.0, 0.0]  # edge 2-3 stretched by 0.1 / 0.5
    assert B.bond_strain(y, s.offsets, s.d_orig) == pytest.approx(0.2)


def test_target_needs_half_the_time_and_structure_at_least_as_close():
    fs = {"kappa1": 0.5, "kappa2": 0.9, "beta": 1.1}
    lm = {"kappa1": 0.4, "kappa2": 0.8, "beta": 0.85}
    assert B.target_met(1.0, 2.0, fs, lm)
    assert not B.target_met(1.01, 2.0, fs, lm)
    assert not B.target_met(1.0, 2.0, {**fs, "beta": 1.3}, lm)  # |log 1.3| > |log 0.85|
    assert B.closer(1 / 0.8, 0.8) and not B.closer(math.nan, 0.8)


def test_run_without_lammps_returns_a_note(monkeypatch):
    monkeypatch.setattr(B, "find_lammps", lambda: None)
    res = B.run(quick=True)
    assert list(res) == ["note"] and "reference" in res["note"]


def test_cases_are_the_issues_configurations():
    from engine.randomwalk import random_walk

    assert B.case_config("table1").fibers.count == 100
    ar = B.case_config("ar25")
    assert (ar.fibers.length + 2 * ar.fibers.radius) / (2 * ar.fibers.radius) == 25.0
    assert B.case_config("planar").orientation.beta == 10.0
    assert random_walk(B.case_config("planar")).n_balls == 4961


def test_lammps_leaves_out_exactly_the_related_pairs(tmp_path):
    """Zero steps in LAMMPS: its smallest pair distance is the smallest one of the non-related pairs."""
    exe = B.find_lammps()
    if exe is None:
        pytest.skip("LAMMPS is not installed (pip install -e '.[reference]'; make test does not install it)")
    from scipy.spatial.distance import cdist

    x = zigzag(7, bend_deg=150.0) + 3.0  # balls 4, 5 and 6 steps apart within 2 r, at different distances
    s = chains(np.vstack([x, zigzag(4) + [3.0, 3.0, 12.0]]), [0, 7, 11])
    d = cdist(s.x, s.x)
    fid = s.fiber_id
    mins = []
    for rp in (3, 5):
        i, j = np.triu_indices(s.n_balls, 1)
        keep = ~((fid[i] == fid[j]) & (j - i <= rp))
        want = float(np.min(d[i[keep], j[keep]]))
        mins.append(want)
        work = tmp_path / f"rp{rp}"
        work.mkdir()
        res = B.run_lammps(exe, s, rp, B.PROTOCOLS[0], work, threads=1, max_steps=0)
        assert res["steps"] == 0
        assert res["dmin"] * 2.0 == pytest.approx(want, rel=1e-9)
        np.testing.assert_allclose(res["x"], s.x, atol=1e-9)
    assert mins[0] < mins[1] < 2.0  # the two relations differ on this chain
    # varied radii: LAMMPS lists exactly the non-related pairs overlapping by more than 0.1 r_min, on each ball's
    # own radius (a zero-step run stops at once only where there is none)
    s.r = np.linspace(0.9, 1.3, s.n_balls)
    i, j = np.triu_indices(s.n_balls, 1)
    keep = ~((fid[i] == fid[j]) & (j - i <= 5))
    over = (s.r[i] + s.r[j] - d[i, j])[keep]
    assert over.max() > B.TARGET * 0.9
    work = tmp_path / "radii"
    work.mkdir()
    res = B.run_lammps(exe, s, 5, B.PROTOCOLS[0], work, threads=1, max_steps=0)
    assert res["steps"] == 0 and not res["reached"]
    np.testing.assert_allclose(res["x"], s.x, atol=1e-9)
    wants = []
    # smaller radii: every pair's overlap falls by shift and r_min by shift / 2, so the second is just clear
    for shift in (0.0, (over.max() - B.TARGET * 0.9) / (1.0 - B.TARGET / 2.0) + 1e-6):
        s.r = np.linspace(0.9, 1.3, s.n_balls) - shift / 2.0
        work = tmp_path / f"radii{shift:.3f}"
        work.mkdir()
        res = B.run_lammps(exe, s, 5, B.PROTOCOLS[0], work, threads=1, max_steps=0)
        want = bool(np.max((s.r[i] + s.r[j] - d[i, j])[keep]) <= B.TARGET * float(s.r.min()))
        assert res["reached"] == want
        wants.append(want)
    assert wants == [False, True]
