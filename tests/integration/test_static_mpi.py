"""The distributed static solver (PCG) under ``mpirun -np 2`` against the serial direct solve.

Three packings, each solved once serially (splu, the whole packing, in this process) and once
distributed on 2 ranks (``blocks.distribute``: each rank its block, bonds on the rank of their
first end): (a) a random packing tagged with two phases at 1000:1 stiffness contrast, (b) a random
packing with 25 % of its disks removed (the largest bonded cluster kept, as tagging does), (c) the
triangular lattice against its closed form. Only the solver gets a communicator that records the
leading dimension of every array in a broadcast, gather, allgather, scatter or reduction (the
mechanism of test_no_gather.py): the ghost exchanges of toolkit.mpi.blocks (alltoall of the rows
that cross) are the only per-disk traffic allowed.

Tolerances: PCG stops at a true relative residual rtol = 1e-10. The stress is a linear functional
of w whose error is f_i^T K^+ r / A, first order in the residual, with a factor of the
conditioning (sqrt(kappa) of the preconditioned operator, ~10-30 here): ~1e-9 at worst, measured
1e-11 .. 1e-10 relative to max |C|. So 1e-8 is a bound with a margin of 10 over the worst case;
the lattice's affine solution is exact (load zero to round-off), 1e-8 as test_operator. w is
compared modulo the translations (the serial solve pins disk 0, PCG returns zero mean): its error
is that of an energy-norm residual, bounded by rtol kappa(K)^(1/2) ~ 1e-7 of max |w| (measured
~1e-9).
"""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
from conftest import run_mpi_script

from toolkit.calibration.coefficients import BondStiffness, Coefficients
from toolkit.dem.solver import StaticSolver
from toolkit.packing.lattice import lattice_stiffness, triangular_lattice
from toolkit.packing.store import save_packing

pytestmark = pytest.mark.lammps  # the random packings are made by LAMMPS

KR = 1e7
N = 2000
RTOL = 1e-10

SCRIPT = r"""
import json, pickle, sys
import numpy as np
from mpi4py import MPI
from toolkit.dem.solver import StaticSolver
from toolkit.mpi import blocks
from toolkit.packing.store import load_packing

from collective_recorder import Recording, largest  # tests/collective_recorder.py

world = MPI.COMM_WORLD
with open("coefficients.pickle", "rb") as fh:
    co = pickle.load(fh)
whole = load_packing("packing.h5")
part = blocks.distribute(whole, world)
comm = Recording(world)
solver = StaticSolver(part, co, comm=comm, rtol=float(sys.argv[1]))
sols = solver.solve_many(np.eye(3))
mine = {"rows": [part.part.offset, part.part.offset + part.rows],
        "w": [s.w.tolist() for s in sols]}
C = np.column_stack([s.stress for s in sols])
motion = solver.bond_motion(sols[2].w, (0.0, 0.0, 1.0))
out = {"C": C.tolist(), "residual": [s.residual for s in sols],
       "iterations": [s.iterations for s in sols], "largest": largest["size"], "what": largest["what"],
       "nodes": solver.precond.coarse.nx * solver.precond.coarse.ny, "ghosts": len(solver.op.ends.ghosts),
       "bond_motion": motion.tolist(), "bonds": part.bonds.tolist()}
every = world.gather(out | mine, root=0)
if world.Get_rank() == 0:
    print(json.dumps(every))
"""


def _random(seed: int, pores: float = 0.0):
    from toolkit.inputs.packing_spec import PackingSpec
    from toolkit.packing.generate import make_packing
    from toolkit.tagging import largest_cluster

    p = make_packing(PackingSpec(n=N, size=(0.006, 0.006), seed=seed))
    if pores:
        rng = np.random.default_rng(seed)
        p = p.subset(rng.random(p.n) >= pores)
    return p.subset(largest_cluster(p))


def _phases(r: float, contrast: float = 1000.0) -> Coefficients:
    soft = BondStiffness(KR / contrast, 0.3 * KR / contrast, 0.1 * KR * r**2 / contrast)
    return Coefficients({"soft": soft, "stiff": BondStiffness(KR, 0.3 * KR, 0.1 * KR * r**2)})


def _case(name: str):
    """(packing, coefficients) of one of the three packings."""
    from dataclasses import replace

    if name == "lattice":
        p = triangular_lattice(40, 36, spacing=1e-4)
        return p, Coefficients.single(KR, 0.3 * KR, 0.1 * KR * p.mean_radius**2)
    p = _random(11) if name == "contrast" else _random(12, pores=0.25)
    rng = np.random.default_rng(3)
    p = replace(p, phase=rng.integers(0, 2, p.n).astype(np.int32), phase_names=("soft", "stiff"))
    return p, _phases(p.mean_radius)


@pytest.fixture(scope="module", params=["contrast", "pores", "lattice"])
def solved(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(f"static_{request.param}")
    p, co = _case(request.param)
    save_packing(folder / "packing.h5", p)
    (folder / "coefficients.pickle").write_bytes(pickle.dumps(co))
    serial = StaticSolver(p, co)
    proc = run_mpi_script(SCRIPT, folder, ranks=2, timeout=600, args=[RTOL])
    ranks = json.loads(proc.stdout.strip().splitlines()[-1])
    return request.param, p, co, serial, ranks


def test_distributed_tensor_is_the_serial_one(solved):
    name, p, co, serial, ranks = solved
    C_serial = serial.tensor()
    scale = np.abs(C_serial).max()
    for r in ranks:
        C = np.asarray(r["C"])
        assert np.abs(C - C_serial).max() <= 1e-8 * scale, (name, np.abs(C - C_serial).max() / scale)
        assert np.array_equal(C, np.asarray(ranks[0]["C"]))  # reduced in rank order: the same bits
    if name == "lattice":
        exact = lattice_stiffness(KR, 0.3 * KR)
        assert np.abs(np.asarray(ranks[0]["C"]) - exact).max() <= 1e-8 * np.abs(exact).max()


def test_distributed_residual_is_below_rtol_and_w_is_the_serial_one(solved):
    name, p, co, serial, ranks = solved
    for c, e in enumerate(np.eye(3)):
        w_serial = serial.solve(e).w
        w_serial = w_serial - np.r_[w_serial[:, :2].mean(axis=0), 0.0]
        w = np.concatenate([np.asarray(r["w"][c]) for r in ranks])
        if name == "lattice":
            # affine is exact: w is the response to the load's round-off (both solvers sum it in
            # another order), ~1e-11 of the affine motion of a bond at unit strain (one spacing,
            # 2 r); measured 7.6e-12
            assert np.abs(w).max() <= 1e-9 * 2 * p.mean_radius
        else:
            scale = np.abs(w_serial).max()
            assert np.abs(w - w_serial).max() <= 1e-6 * scale, (name, c, np.abs(w - w_serial).max() / scale)
        for r in ranks:
            assert r["residual"][c] < RTOL, (name, c, r["residual"][c])
            assert r["iterations"][c] >= 0


def test_no_per_disk_array_in_any_collective(solved):
    name, p, co, serial, ranks = solved
    for r in ranks:
        # the largest payloads are coarse-grid arrays: (nodes, ...) leading dimension, ~N / 20 at a
        # spacing of 4 diameters; a per-disk array would be ~N (or 3 N) rows
        assert r["largest"] <= r["nodes"] < p.n / 10, (name, r["largest"], r["what"], r["nodes"], p.n)
    assert sum(r["ghosts"] for r in ranks) > 0  # the split cuts bonds: the exchanges were exercised


def test_bond_motion_of_a_distributed_block_is_the_serial_one(solved):
    name, p, co, serial, ranks = solved
    e = (0.0, 0.0, 1.0)
    sol = serial.solve(e)
    w = sol.w - np.r_[sol.w[:, :2].mean(axis=0), 0.0]
    whole = serial.bond_motion(w, e)
    motion = np.concatenate([np.asarray(r["bond_motion"]) for r in ranks])
    bonds = np.concatenate([np.asarray(r["bonds"], np.int64) for r in ranks])
    assert np.array_equal(bonds, p.bonds)  # the same bonds in the same order, block after block
    scale = np.abs(whole).max()
    assert np.abs(motion - whole).max() <= 1e-6 * scale


CALIBRATE = r"""
import json, sys
import numpy as np
from mpi4py import MPI
from toolkit.calibration.fit import calibrate_packing
from toolkit.calibration.response import single_phase_coefficients
from toolkit.dem.solver import StaticSolver
from toolkit.mpi import blocks
from toolkit.packing.store import load_packing

world = MPI.COMM_WORLD
whole = load_packing("packing.h5")
part = blocks.distribute(whole, world)
names = ["pores", "kerogen", "illite", "pyrite"]
bulk = [0.0, 3.8e9, 68.5e9, 191.6e9]
shear = [0.0, 2.7e9, 25.3e9, 132.5e9]
cal = calibrate_packing(part, names, bulk, shear, plane="strain", voids=["pores"], comm=world)
# the whole packing on every rank (as bench_million's calibration lattice): nothing to sum
whole_cal = calibrate_packing(whole, names, bulk, shear, plane="strain", voids=["pores"], comm=world)
# one point preconditioned by another operator's blocks and coarse level (additive)
co = lambda ks: single_phase_coefficients(whole.phase_names, 1.0, ks, 1 / 3, whole.mean_radius)
anchor = StaticSolver(part, co(1.0), comm=world, rtol=1e-10)
reused = StaticSolver(part, co(0.3), comm=world, rtol=1e-10, reuse=anchor)
sols = reused.solve_many(np.eye(3))
out = {"phases": {n: {"ks": p.ks, "realized": list(p.realized), "error": list(p.error),
                      "reachable": p.reachable} for n, p in cal.phases.items()},
       "whole": {n: [p.coefficients.Kr, p.coefficients.Ks] for n, p in whole_cal.phases.items()},
       "factorised": sum(p.factorised for p in cal.curve.points),
       "iterations": [p.iterations for p in cal.curve.points],
       "C": np.column_stack([s.stress for s in sols]).tolist(),
       "residual": [s.residual for s in sols], "combine": reused.precond.options.combine}
if world.Get_rank() == 0:
    print(json.dumps(out))
"""


def test_distributed_calibration_and_reused_preconditioner_agree_with_serial(tmp_path):
    """The calibration on 2 ranks (distributed PCG: the grid ends factorised, every other point
    preconditioned by their block LUs and coarse level, combined additively) realizes the same
    moduli as on one rank (the exact factors) within 1e-7 relative (both read C as the energy
    form of solves to 1e-5, whose error is second order in the residual, rtol^2 times a
    conditioning factor: measured up to 1.1e-8 here, 2e-11 on the 16k packing; 1e-7 is 1e-4 of the
    fit's TOL), each within TOL; and a distributed solve preconditioned by another operator's
    levels is the serial solve to 1e-8 of max |C| (rtol 1e-10, as the other tests here). A whole
    packing calibrated with a communicator (every rank solving all of it) gives the serial
    coefficients (the same direct solves: 1e-9); it gave half the Kr when the energy sums were
    reduced over the ranks."""
    from toolkit.calibration.fit import TOL, calibrate_packing
    from toolkit.calibration.response import single_phase_coefficients

    p = _random(13)
    save_packing(tmp_path / "packing.h5", p)
    proc = run_mpi_script(CALIBRATE, tmp_path, ranks=2, timeout=600)
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    names = ["pores", "kerogen", "illite", "pyrite"]
    bulk, shear = [0.0, 3.8e9, 68.5e9, 191.6e9], [0.0, 2.7e9, 25.3e9, 132.5e9]
    serial = calibrate_packing(p, names, bulk, shear, plane="strain", voids=["pores"])
    assert got["factorised"] == 2 and sum(q.factorised for q in serial.curve.points) == 2
    assert got["combine"] == "additive"
    for name, ph in serial.phases.items():
        mpi = got["phases"][name]
        assert mpi["reachable"] == ph.reachable
        assert mpi["realized"] == pytest.approx(ph.realized, rel=1e-7), name
        # a whole packing under MPI is solved on every rank (direct): the serial coefficients
        # (with C summed over the ranks its realized looked right at half the Kr)
        assert got["whole"][name] == pytest.approx([ph.coefficients.Kr, ph.coefficients.Ks], rel=1e-9), name
        if ph.reachable:
            assert max(abs(e) for e in mpi["error"]) <= TOL, name
    co = single_phase_coefficients(p.phase_names, 1.0, 0.3, 1 / 3, p.mean_radius)
    C_serial = StaticSolver(p, co).tensor()
    C = np.asarray(got["C"])
    assert np.abs(C - C_serial).max() <= 1e-8 * np.abs(C_serial).max()
    assert max(got["residual"]) < 1e-10
