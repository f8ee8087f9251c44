"""Packing cost: the toolkit's protocol beside the naive one, on the same N, in one run.

Toolkit protocol (toolkit.packing.generate): random insertion at fraction 0.85 (stratified in blocks of
1024 disks), FIRE quench of the compiled linear repulsion gran/hooke, secant steps in solid fraction to a
mean overlap of 5e-4 radii, shrink of each disk by its own largest overlap, gap bonding.
Naive protocol (the first prototype): the same random insertion at fixed fraction 0.86, FIRE
minimisation of a harmonic overlap energy written as a lepton/sphere expression, ftol 1e-8.

    python benchmarks/bench_packing.py                 # N = 4k, 16k, 64k; naive at 4k only
    python benchmarks/bench_packing.py --naive-max 16000
    mpirun -np 2 python benchmarks/bench_packing.py --sizes 16000,64000

Prints, per N: FIRE steps, seconds per stage, atom-steps per second, and time ratio naive/toolkit.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from toolkit.inputs.packing_spec import PackingSpec
from toolkit.lammps.engine import Engine
from toolkit.mpi.ranks import say
from toolkit.packing.generate import make_packing


def naive(n: int, seed: int) -> tuple[int, float]:
    rng = np.random.default_rng(seed)
    s = 1.66
    radius = rng.uniform(2 / (1 + s), 2 * s / (1 + s), n)
    side = math.sqrt(math.pi * np.sum(radius**2) / 0.86)
    pos = rng.uniform(0, side, (n, 2))
    t0 = time.perf_counter()
    with Engine() as eng:
        import ctypes

        eng.commands(
            [
                "units lj",
                "dimension 2",
                "boundary p p p",
                "atom_style sphere",
                "atom_modify map array",
                "comm_modify vel yes",
                f"region cell block 0 {side} 0 {side} -0.5 0.5",
                "create_box 1 cell",
            ]
        )
        xyz = np.column_stack([pos, np.zeros(n)]).ravel().tolist()
        eng.lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, xyz)
        eng.lmp.scatter_atoms("radius", 1, 1, (ctypes.c_double * n)(*radius))
        eng.commands(
            [
                "set group all density/disc 1.0",
                f"pair_style lepton/sphere {2 * radius.max()}",
                'pair_coeff * * "step(radi+radj-r)*0.5*(radi+radj-r)^2"',
                "fix twod all enforce2d",
                "min_style fire",
                "timestep 0.005",
                "thermo_style custom step pe fmax",
                "minimize 0 1e-8 1000000 10000000",
            ]
        )
        steps = int(eng.lmp.extract_global("ntimestep"))
    return steps, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="4000,16000,64000")
    ap.add_argument("--naive-max", type=int, default=4000, help="run the naive protocol up to this N")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    from toolkit.lammps.engine import mpi_comm

    ranks = mpi_comm().Get_size()
    say(f"packing benchmark, {ranks} rank(s)")
    say(
        f"{'N':>7} {'steps':>7} {'insert':>7} {'quench':>7} {'jam':>7} {'bond':>6} {'total s':>8} "
        f"{'Matom-st/s':>10} {'phi':>6} {'z':>5} {'naive steps':>11} {'naive s':>8} {'naive/toolkit':>13}"
    )
    for n in map(int, args.sizes.split(",")):
        p = make_packing(PackingSpec(n=n, seed=args.seed))
        st = p.meta["stats"]
        sec = st["seconds"]
        rate = n * st["steps"] / (sec["quench"] + sec["jam"]) / 1e6
        line = (
            f"{n:7d} {st['steps']:7d} {sec['insert']:7.2f} {sec['quench']:7.2f} {sec['jam']:7.2f} "
            f"{sec['bond']:6.2f} {sec['total']:8.2f} {rate:10.2f} "
            f"{p.solid_fraction:6.4f} {p.coordination:5.2f}"
        )
        if n <= args.naive_max:
            steps, seconds = naive(n, args.seed)
            line += f" {steps:11d} {seconds:8.1f} {seconds / sec['total']:13.1f}"
        else:
            line += f" {'-':>11} {'-':>8} {'-':>13}"
        say(line)


if __name__ == "__main__":
    main()
