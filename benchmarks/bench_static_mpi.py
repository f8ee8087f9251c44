"""The static solver's cost: serial splu against the distributed PCG, a stored packing or a 10^6 lattice.

Prints one JSON object per solver: seconds (assemble, factorise = block LUs + coarse grid, solve of
the three unit load cases together), PCG iterations, true relative residuals, C, peak memory per
rank (MiB), and for a stored packing C's largest difference to the serial direct solve.

Coefficients (synthetic, so that no calibration runs): phase k of n gets Kr = KR c^(k / (n - 1)),
Ks = 0.3 Kr, Kb = 0.1 Kr r^2, c the ``--contrast`` (1: one material; 1000: the hard case). An
untagged packing is one phase.

Run::

    python benchmarks/bench_static_mpi.py --packing pack16k.h5 --contrast 1000   # serial splu
    mpirun -np 2 python benchmarks/bench_static_mpi.py --packing pack16k.h5 --contrast 1000
    mpirun -np 2 python benchmarks/bench_static_mpi.py --lattice 1000 --contrast 1000

``--lattice NX`` builds the NX x NX triangular lattice block by block (bench_million.py's
``lattice_block``) and tags it with the oil-shale image (a lattice untagged is affine: its load
is zero and PCG has nothing to do). Options: ``--combine``, ``--max-rows``, ``--spacing``,
``--split``, ``--no-rotation``, ``--no-coarse`` (the preconditioner, toolkit.dem.twolevel.Options).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
KR = 1e7


def peak_mib(comm) -> float:
    from toolkit.mpi import reduce

    return float(reduce.maximum(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, comm))


def coefficients(names, radius: float, contrast: float):
    from toolkit.calibration.coefficients import BondStiffness, Coefficients

    names = tuple(names) or ("solid",)
    n = len(names)
    out = {}
    for k, name in enumerate(names):
        kr = KR * contrast ** (k / (n - 1) if n > 1 else 0.0)
        out[name] = BondStiffness(kr, 0.3 * kr, 0.1 * kr * radius**2)
    return Coefficients(out)


def tagged_lattice(nx: int, comm):
    sys.path.insert(0, str(HERE))
    from bench_million import CASE, lattice_block

    from toolkit.inputs.case import load_case
    from toolkit.pipeline.preflight import case_phase_map
    from toolkit.tagging import tag_packing

    case = load_case(CASE)
    size = case.packing_spec().size
    lattice = lattice_block(nx, nx, size[0] / nx, comm)
    lattice = replace(lattice, y=lattice.y * size[1] / lattice.lengths[1], box=(0.0, size[0], 0.0, size[1]))
    tagged, _ = tag_packing(lattice, case_phase_map(case), [p.name for p in case.phases if p.void], comm)
    return tagged


def _default_options():
    """The preconditioner's defaults (toolkit.dem.twolevel.Options), so that the flags follow them."""
    from toolkit.dem.twolevel import Options

    return Options()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--packing", type=Path)
    where.add_argument("--lattice", type=int, metavar="NX")
    parser.add_argument("--contrast", type=float, default=1000.0)
    parser.add_argument("--rtol", type=float, default=1e-10)
    parser.add_argument("--combine", default="deflation")
    parser.add_argument("--split", default="geometric")
    default = _default_options()
    parser.add_argument("--max-rows", type=int, default=default.max_rows)
    parser.add_argument("--spacing", type=float, default=default.spacing)
    parser.add_argument("--max-nodes", type=int, default=default.max_nodes)
    parser.add_argument("--no-rotation", action="store_true")
    parser.add_argument("--no-coarse", action="store_true")
    parser.add_argument("--ordering", default="mmd")
    parser.add_argument("--pcg", action="store_true", help="one rank: PCG on the whole packing too")
    args = parser.parse_args(argv)

    from toolkit.dem import twolevel
    from toolkit.dem.solver import StaticSolver
    from toolkit.lammps.engine import mpi_comm
    from toolkit.mpi import reduce
    from toolkit.packing.store import load_packing

    comm = mpi_comm()
    ranks = reduce.size(comm)
    t0 = time.perf_counter()
    if args.packing:
        packing = load_packing(args.packing, comm if ranks > 1 else None)
    else:
        packing = tagged_lattice(args.lattice, comm)
    built = time.perf_counter() - t0
    options = twolevel.Options(
        max_rows=args.max_rows,
        split=args.split,
        spacing=args.spacing,
        max_nodes=args.max_nodes,
        rotation=not args.no_rotation,
        combine=args.combine,
        coarse=not args.no_coarse,
        ordering=args.ordering,
    )
    co = coefficients(packing.phase_names, packing.mean_radius, args.contrast)
    runs = [("direct", "auto")] if ranks == 1 and packing.part is None else []
    if ranks > 1 or args.pcg:
        runs.append(("pcg", "pcg"))
    reference = None
    for label, method in runs:
        solver = StaticSolver(packing, co, comm=comm, rtol=args.rtol, method=method, options=options)
        sols = solver.solve_many(np.eye(3))
        C = np.column_stack([s.stress for s in sols])
        out = {
            "solver": label,
            "ranks": ranks,
            "n": packing.n,
            "bonds": int(packing.part.bonds_total if packing.part else packing.n_bonds),
            "contrast": args.contrast,
            "seconds": {k: round(v, 3) for k, v in solver.seconds.items()},
            "total": round(sum(solver.seconds.values()), 3),
            "iterations": [s.iterations for s in sols],
            "residual": [float(f"{s.residual:.2e}") for s in sols],
            "C": C.tolist(),
            "peak_mib": round(peak_mib(comm), 1),
            "build_packing_s": round(built, 2),
        }
        if method == "pcg":
            pre = solver.precond
            out["preconditioner"] = {
                "options": vars(options),
                "blocks_per_rank": len(pre.blocks.parts),
                "lu_fill": None if pre.blocks.fill is None else int(reduce.total(pre.blocks.fill, comm)),
                "coarse_nodes": pre.coarse.nx * pre.coarse.ny if pre.coarse else 0,
                "coarse_dropped_nodes": pre.coarse.dropped if pre.coarse else 0,
                "coarse_spacing_diameters": round(
                    packing.lengths[0] / pre.coarse.nx / (2.0 * packing.mean_radius), 2
                )
                if pre.coarse
                else None,
                "seconds": {k: round(v, 3) for k, v in pre.seconds.items()},
                "coarse_seconds": {
                    k: round(v, 3) for k, v in (pre.coarse.seconds if pre.coarse else {}).items()
                },
                "applied_seconds": {k: round(v, 3) for k, v in pre.applied.items()},
            }
        if reference is not None:
            out["C_vs_direct"] = float(np.abs(C - reference).max() / np.abs(reference).max())
        reference = C if label == "direct" else reference
        if reduce.is_root(comm):
            print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
