"""The distributed pipeline at 10^6 disks: memory per rank, cost per step, the whole loading stage.

Every stage of a run at that size except the random packing (FIRE at 10^6 disks is ~1.7 h of a
2-core machine by bench_scaling.py's exponent), on a bonded lattice:

1. a bonded periodic triangular lattice of N disks built block by block (each rank makes only
   its own rows and the bonds of its rows: no rank holds the whole packing);
2. tagging with the oil-shale image (20 mm, laminated, with pores), distributed;
3. ``--full``: the run's loading stage, ``effective_tensor`` with the default protocol (run
   folder, dynamics plan, coarse grid, six relaxations to convergence): C, steps and seconds of
   each relaxation. Without it: the run folder, LAMMPS setup and one relaxation of the first load
   case cut off after ``--steps`` steps (the cost per step alone);
4. seconds of each stage, atom-steps per second of the relaxations, peak memory per rank.

Run::

    mpirun -np 2 python benchmarks/bench_million.py --full          # 1000 x 1000 lattice, converged
    mpirun -np 2 python benchmarks/bench_million.py --steps 500     # cost per step only
    mpirun -np 2 python benchmarks/bench_million.py --nx 500 --ny 500 --full

A lattice has 6 bonds per disk against ~4.15 in the toolkit's random packings: its step cost is
an upper bound for a packing of the same N.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CASE = REPO / "examples" / "oil_shale" / "case.toml"


def lattice_block(nx: int, ny: int, spacing: float, comm):
    """This rank's rows of :func:`toolkit.packing.lattice.triangular_lattice` (same order, bonds)."""
    from toolkit.mpi import blocks

    rank, size = comm.Get_rank(), comm.Get_size()
    rows = blocks.block_offsets(ny, size)
    j0, j1 = rows[rank], rows[rank + 1]
    from toolkit.packing.lattice import lattice_rows

    x, y, bonds = lattice_rows(nx, ny, spacing, j0, j1)
    row = spacing * np.sqrt(3.0) / 2.0
    offsets = tuple(nx * r for r in rows)
    (bonds,) = blocks.route(comm, blocks.owner_of(bonds[:, 0], offsets), bonds)  # to the first disk's rank
    return blocks.make_part(
        comm,
        x,
        y,
        np.full(x.size, spacing / 2.0),
        bonds,
        (0.0, nx * spacing, 0.0, ny * row),
        meta={"kind": "triangular lattice", "spacing": spacing},
    )


def peak_mib(comm) -> float:
    from mpi4py import MPI

    return comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, op=MPI.MAX)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nx", type=int, default=1000)
    parser.add_argument("--ny", type=int, default=1000, help="even")
    parser.add_argument("--steps", type=int, default=2000, help="relaxation steps to time (cut run)")
    parser.add_argument(
        "--full",
        action="store_true",
        help="run the whole loading instead (six converged relaxations with the default protocol, "
        "coarse-scale corrections on) and report C, the steps and the seconds of each relaxation",
    )
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)

    from toolkit.api import calibrate_case
    from toolkit.dem.protocol import LoadProtocol
    from toolkit.dem.relax import relax_case, setup_engine
    from toolkit.dem.run_folder import write_run_folder
    from toolkit.errors import ConvergenceError
    from toolkit.inputs.case import load_case
    from toolkit.lammps.engine import Engine, mpi_comm
    from toolkit.pipeline.preflight import case_phase_map
    from toolkit.tagging import tag_packing

    comm = mpi_comm()
    if comm.Get_rank() != 0:  # under MPI only rank 0 prints (the calibration's warnings too)
        import warnings

        warnings.simplefilter("ignore")
    case = load_case(CASE)
    pmap = case_phase_map(case)
    seconds: dict[str, float] = {}
    memory: dict[str, float] = {"start": peak_mib(comm)}

    t0 = time.perf_counter()
    size = case.packing_spec().size
    spacing = size[0] / args.nx
    lattice = lattice_block(args.nx, args.ny, spacing, comm)
    # the lattice cell onto the sample: stretch y (the image only needs the cell to match)
    scale_y = size[1] / lattice.lengths[1]
    lattice = replace(lattice, y=lattice.y * scale_y, box=(0.0, size[0], 0.0, size[1]))
    seconds["lattice"] = time.perf_counter() - t0
    memory["lattice"] = peak_mib(comm)

    t0 = time.perf_counter()
    voids = [p.name for p in case.phases if p.void]
    tagged, report = tag_packing(lattice, pmap, voids, comm)
    seconds["tagging"] = time.perf_counter() - t0
    memory["tagging"] = peak_mib(comm)

    t0 = time.perf_counter()
    # calibrated on a 100 x 100 lattice of the same spacing (a lattice deforms affinely: its response
    # per Kr does not depend on its size, and Kb = kb Kr r^2 needs this lattice's radius); phases
    # whose Poisson ratio a lattice cannot reach are clamped with a warning (a cost benchmark)
    from toolkit.packing.lattice import triangular_lattice

    cal = calibrate_case(case, packing=triangular_lattice(100, 100, spacing), comm=comm)
    seconds["calibration (100 x 100 lattice)"] = time.perf_counter() - t0

    if args.full:
        return full_loading(tagged, cal.coefficients(), case, comm, seconds, memory, report, args)
    protocol = replace(LoadProtocol(), max_steps=args.steps)
    folder = Path(tempfile.mkdtemp(prefix="rve-million-")) if comm.Get_rank() == 0 else None
    folder = Path(comm.bcast(str(folder) if folder else None, root=0))
    t0 = time.perf_counter()
    dyn = write_run_folder(folder, tagged, cal.coefficients(), protocol, comm=comm)
    seconds["run folder (plan + data file)"] = time.perf_counter() - t0
    memory["run folder"] = peak_mib(comm)

    with Engine(comm=comm) as engine:
        seconds["LAMMPS setup (read_data, reference)"] = setup_engine(engine, folder)
        memory["setup"] = peak_mib(comm)
        t0 = time.perf_counter()
        step0 = int(engine.lmp.extract_global("ntimestep"))
        try:
            relax_case(engine, folder, "exx", protocol.strain, protocol)
            cut = False
        except ConvergenceError:
            cut = True
        steps = int(engine.lmp.extract_global("ntimestep")) - step0
        seconds["relaxation (cut)"] = time.perf_counter() - t0
    memory["relaxation"] = peak_mib(comm)
    rate = tagged.n * steps / seconds["relaxation (cut)"]
    publish(
        tagged,
        comm,
        report,
        args,
        seconds=seconds,
        relaxation_steps=steps,
        relaxation_cut=cut,
        atom_steps_per_second=rate,
        timestep=dyn.timestep,
        peak_memory_mib_per_rank=memory,
    )
    if comm.Get_rank() == 0:
        import shutil

        shutil.rmtree(folder, ignore_errors=True)
    return 0


def publish(tagged, comm, report, args, **figures) -> None:
    """Print the figures as JSON on rank 0 (and write them to ``--json``)."""
    from toolkit.mpi.ranks import say

    out = {
        "n_disks": tagged.n,
        "n_bonds": tagged.n_bonds,
        "ranks": comm.Get_size(),
        "removed": {"void": report.removed_void, "disconnected": report.removed_disconnected},
        **figures,
    }
    say(json.dumps(out, indent=2))
    if args.json and comm.Get_rank() == 0:
        args.json.write_text(json.dumps(out, indent=2))


def full_loading(tagged, coefficients, case, comm, seconds, memory, report, args) -> int:
    """The run's loading stage on the lattice, to convergence: effective_tensor, default protocol."""
    from toolkit.dem.tensor import effective_tensor
    from toolkit.mpi.ranks import say

    def progress(run, done, total):
        say(
            f"  {run.case} {run.strain:+.0e}: {run.steps} steps, {run.seconds:.1f} s ({done}/{total})",
            file=sys.stderr,
        )

    t0 = time.perf_counter()
    dem = effective_tensor(tagged, coefficients, comm=comm, plane=case.plane, progress=progress)
    seconds["loading (6 relaxations, converged)"] = time.perf_counter() - t0
    memory["loading"] = peak_mib(comm)
    steps = [r.steps for r in dem.runs]
    publish(
        tagged,
        comm,
        report,
        args,
        seconds=seconds,
        seconds_per_relaxation=[r.seconds for r in dem.runs],
        load_steps=steps,
        stress_error_estimates=[r.stress_error for r in dem.runs],
        atom_steps_per_second=tagged.n * sum(steps) / sum(r.seconds for r in dem.runs),
        C_GPa=(np.asarray(dem.C_sym) / 1e9).round(4).tolist(),
        protocol=dem.meta["protocol"],
        static_solver=dem.meta.get("static"),
        # the loading's other parts: run folder (dynamics plan, data file, decks) and LAMMPS's set-up
        # (read_data and the reference state), s
        seconds_run_folder=dem.meta["seconds_run_folder"],
        seconds_lammps_setup=dem.meta["seconds_setup"],
        peak_memory_mib_per_rank=memory,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
