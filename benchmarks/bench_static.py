"""Loading and calibration by the static solver, side by side with damped dynamics, in one run.

Issue 17's figures, measured on the same packing in the same process (this machine is noisy: read
the ratios, not the seconds). On the case's packing (default: the oil-shale example at 16,000
disks; generated once, then from the packing cache):

1. **calibration** on the bonded packing, cold (:func:`toolkit.calibration.fit.calibrate_packing`:
   static solves of the single-phase network): seconds, solves, each phase's realized error;
2. **plain sparse static solve** of the tagged network with those coefficients
   (:class:`toolkit.dem.solver.StaticSolver`: assembly, factorisation or PCG set-up, three cases):
   the reference cost of the linear answer on these cores;
3. **loading, static** (``effective_tensor``, ``solver="static"``: the run's loading stage, run folder,
   LAMMPS setup, the solved states written into LAMMPS, ``run 0``, virial stress);
4. **loading, dynamics** at the default protocol and at a tight one (``tol`` / 10): today's path,
   and the converged reference the static C is compared with.

Prints one JSON object: seconds of each, the ratios (static loading / plain solve, dynamics /
static loading), max |C_static - C_dynamics_tight| / max |C|, the LAMMPS residuals of the solved
states. Run serially or under MPI (then every solve is the distributed one)::

    python benchmarks/bench_static.py                          # 1 rank
    mpirun -np 2 python benchmarks/bench_static.py             # 2 ranks
    python benchmarks/bench_static.py --particles 4000 --no-dynamics

``RVE_TOOLKIT_CACHE`` decides where the packing is cached.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CASE = REPO / "examples" / "oil_shale" / "case.toml"


def rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / np.abs(b).max())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", type=Path, default=CASE)
    parser.add_argument("--particles", type=int, default=16000)
    parser.add_argument("--no-dynamics", action="store_true", help="skip the two damped-dynamics loadings")
    args = parser.parse_args(argv)

    from toolkit.cache import cache_dir
    from toolkit.calibration.fit import calibrate_packing
    from toolkit.dem.protocol import LoadProtocol
    from toolkit.dem.solver import StaticSolver
    from toolkit.dem.tensor import effective_tensor
    from toolkit.inputs.case import load_case
    from toolkit.lammps.engine import mpi_comm
    from toolkit.mpi import blocks, reduce
    from toolkit.mpi.ranks import say
    from toolkit.packing.generate import make_packing
    from toolkit.packing.store import save_packing
    from toolkit.pipeline.preflight import case_phase_map
    from toolkit.pipeline.stages import packing_cache_path, read_cached_packing
    from toolkit.tagging import tag_packing

    comm = mpi_comm()
    case = load_case(args.case)
    pmap = case_phase_map(case)
    spec = case.packing_spec(particles=args.particles)
    path = packing_cache_path(spec, cache_dir())
    bonded = read_cached_packing(path, comm) if path.exists() else None
    if bonded is None:
        bonded = make_packing(spec, comm=comm)
        save_packing(path, bonded, comm)
    bonded = blocks.distribute(bonded, comm)
    voids = [p.name for p in case.phases if p.void]
    tagged, _ = tag_packing(bonded, pmap, voids, comm)
    out: dict = {"case": str(args.case), "ranks": reduce.size(comm), "n_disks": tagged.n}
    out["n_bonds"] = tagged.n_bonds

    def timed(name, fn):
        reduce.barrier(comm)
        t0 = time.perf_counter()
        value = fn()
        reduce.barrier(comm)
        out.setdefault("seconds", {})[name] = round(time.perf_counter() - t0, 3)
        return value

    bulk, shear = case.moduli_2d()
    cal = timed(
        "calibration",
        lambda: calibrate_packing(
            bonded, case.phase_names, bulk, shear, plane=case.plane, voids=voids, comm=comm
        ),
    )
    out["calibration"] = {
        "solves": cal.solves,
        "factorised": sum(p.factorised for p in cal.curve.points),
        "pcg_iterations": [p.iterations for p in cal.curve.points],
        "largest_error": max(max(abs(e) for e in p.error) for p in cal.phases.values()),
    }
    coefficients = cal.coefficients()

    def plain():
        solver = StaticSolver(tagged, coefficients, comm=comm)
        return solver.tensor(), solver

    C_plain, solver = timed("plain static solve", plain)
    out["plain_solve_split"] = {k: round(v, 3) for k, v in solver.seconds.items()}
    static = timed(
        "loading static",
        lambda: effective_tensor(tagged, coefficients, comm=comm, protocol=LoadProtocol(solver="static")),
    )
    keys = ("lammps_residual_force", "lammps_residual_torque", "finished_by_dynamics")
    out["static_meta"] = {k: static.meta["static"][k] for k in keys}
    out["C_static_vs_plain"] = rel(static.C, C_plain)
    out["ratio_static_loading_to_plain_solve"] = round(
        out["seconds"]["loading static"] / out["seconds"]["plain static solve"], 2
    )
    if not args.no_dynamics:
        base = LoadProtocol(solver="dynamics")
        dyn = timed(
            "loading dynamics", lambda: effective_tensor(tagged, coefficients, comm=comm, protocol=base)
        )
        tight = timed(
            "loading dynamics tight",
            lambda: effective_tensor(
                tagged, coefficients, comm=comm, protocol=replace(base, tol=base.tol / 10, max_steps=80000)
            ),
        )
        out["C_static_vs_dynamics_tight"] = rel(static.C, tight.C)
        out["C_dynamics_vs_dynamics_tight"] = rel(dyn.C, tight.C)
        out["ratio_dynamics_to_static_loading"] = round(
            out["seconds"]["loading dynamics"] / out["seconds"]["loading static"], 1
        )
    say(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
