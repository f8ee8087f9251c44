"""Cost growth of the DEM stages with the particle count, and the parallel efficiency (a benchmark).

For each N the script runs, in a child process, the stages of a run on the bundled oil-shale
image (``examples/oil_shale``, 20 mm): packing (LAMMPS, FIRE), tagging, and the three load cases
at +e and -e with the default protocol, with the bond coefficients the run calibrates (on its
own bonded packing by static solves; reported apart and left out of the totals).
It prints per N: seconds per stage, FIRE steps, load steps per relaxation, atom-steps per second,
peak memory per rank; then

- the exponent of the total cost in N (least-squares fit of log seconds on log N, runs on
  ``--ranks`` ranks),
- the exponent of the load steps per relaxation in N (plain damped relaxation, ``--coarse 0``:
  about 1/2, the slowest, system-size mode limits it; with the default coarse-grid corrections
  about 0; see the note printed with the result); ``--coarse 4,0`` loads each packing both ways
  and prints the ratio of seconds side by side,
- the parallel efficiency from 1 to 2 ranks at every N in ``--efficiency`` (goal >= 80 % at
  N >= 64k): t1 / (2 t2), both measured in this run, one after the other.

Run::

    python benchmarks/bench_scaling.py                                  # 4k, 16k, 64k; 2 ranks at 64k
    python benchmarks/bench_scaling.py --sizes 4000,16000,64000,256000 --json scaling.json
    python benchmarks/bench_scaling.py --sizes 64000,256000 --ranks 2 --efficiency none  # 256k on 2 ranks
    python benchmarks/bench_scaling.py --sizes 1000000 --ranks 2 --efficiency none

The machine is shared: read the ratios (exponents, efficiency), not the absolute seconds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CASE = REPO / "examples" / "oil_shale" / "case.toml"


def child(
    n: int, seed: int, cases: tuple[str, ...] = ("exx", "eyy", "gxy"), coarse: tuple[float, ...] = (4.0,)
) -> dict:
    """One run of the stages at N disks on every rank of COMM_WORLD; rank 0 returns the figures."""
    import resource

    from toolkit.api import calibrate_case
    from toolkit.dem.protocol import LoadProtocol
    from toolkit.dem.tensor import effective_tensor
    from toolkit.inputs.case import load_case
    from toolkit.lammps.engine import mpi_comm
    from toolkit.mpi.ranks import say
    from toolkit.packing.generate import make_packing
    from toolkit.pipeline.preflight import case_phase_map
    from toolkit.tagging import tag_packing

    comm = mpi_comm()
    case = load_case(CASE)
    pmap = case_phase_map(case)
    spec = case.packing_spec(particles=n, seed=seed)
    t0 = time.perf_counter()
    bonded = make_packing(spec, comm=comm)
    t_pack = time.perf_counter() - t0
    say(f"  N={n}: packing {t_pack:.1f} s, {bonded.n} disks", file=sys.stderr)  # partial figures
    t0 = time.perf_counter()
    voids = [p.name for p in case.phases if p.void]
    tagged, _ = tag_packing(bonded, pmap, voids, comm)
    t_tag = time.perf_counter() - t0
    t0 = time.perf_counter()
    # the run's own calibration: on its bonded packing, before the voids are cut out
    cal = calibrate_case(case, packing=bonded, comm=comm)
    t_cal = time.perf_counter() - t0
    coefficients = cal.coefficients()
    variants = {}
    for spacing in coarse:  # the same packing loaded with each coarse-grid spacing, one after the other
        protocol = replace(LoadProtocol(), coarse=spacing)
        t0 = time.perf_counter()
        dem = effective_tensor(
            tagged, coefficients, comm=comm, plane=case.plane, cases=cases, protocol=protocol
        )
        t_load = time.perf_counter() - t0
        say(
            f"  N={n}: loading (coarse={spacing:g}) {t_load:.1f} s, steps {[r.steps for r in dem.runs]}",
            file=sys.stderr,
        )
        variants[spacing] = (t_load, dem)
    t_load, dem = variants[coarse[0]]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # MiB (Linux: kB)
    peak_max = comm.allreduce(peak, op=_mpi_max())
    load_steps = [r.steps for r in dem.runs]
    fire_steps = int(bonded.meta["stats"]["steps"])
    return {
        "n_requested": n,
        "n_disks": int(tagged.n),
        "n_bonds": int(tagged.n_bonds),
        "ranks": comm.Get_size(),
        "seconds": {"packing": t_pack, "tagging": t_tag, "loading": t_load, "total": t_pack + t_tag + t_load},
        "calibration_seconds": t_cal,
        "calibration_solves": int(cal.solves),
        "fire_steps": fire_steps,
        "load_steps_per_relaxation": float(np.mean(load_steps)),
        "load_steps": load_steps,
        "atom_steps_per_second": {
            "packing": n * fire_steps / t_pack,
            "loading": tagged.n * sum(load_steps) / t_load,
        },
        "peak_memory_mib_per_rank": peak_max,
        "C": dem.C_sym.tolist(),
        "coarse": coarse[0],
        "other_coarse": {
            str(c): {"seconds": t, "load_steps": [r.steps for r in d.runs], "C": d.C_sym.tolist()}
            for c, (t, d) in variants.items()
            if c != coarse[0]
        },
    }


def _mpi_max():
    from mpi4py import MPI

    return MPI.MAX


def run_child(
    n: int, ranks: int, seed: int, timeout: float, cases: str = "exx,eyy,gxy", coarse: str = "4"
) -> dict:
    cmd = [
        sys.executable,
        __file__,
        "--child",
        str(n),
        "--seed",
        str(seed),
        "--cases",
        cases,
        "--coarse",
        coarse,
    ]
    if ranks > 1:
        mpirun = Path(sys.executable).parent / "mpirun"
        cmd = [str(mpirun) if mpirun.exists() else "mpirun", "-np", str(ranks), *cmd]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    # the child's stderr goes straight to ours: its stage lines appear as they happen
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, timeout=timeout, env=env)
    if proc.returncode != 0:
        raise SystemExit(f"N={n} on {ranks} rank(s) failed (exit {proc.returncode}; its messages above)")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def fit_exponent(n: list[float], y: list[float]) -> float:
    """Slope of log y on log n (least squares); NaN with fewer than two points."""
    if len(n) < 2:
        return math.nan
    return float(np.polyfit(np.log(n), np.log(y), 1)[0])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="4000,16000,64000", help="particle counts")
    parser.add_argument("--ranks", type=int, default=1, help="MPI ranks of the --sizes runs (default 1)")
    parser.add_argument("--efficiency", default="64000", help="sizes also run on 2 ranks, or 'none'")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=4 * 3600.0, help="per child run, s")
    parser.add_argument("--json", type=Path, help="write every figure to this file")
    parser.add_argument(
        "--cases",
        default="exx,eyy,gxy",
        help="load cases to run (each at +e and -e); fewer cases time a large N in less time, and "
        "its loading seconds then cover those cases only",
    )
    parser.add_argument(
        "--coarse",
        default="4",
        help="coarse-correction grid spacing(s) in diameters, 0 = plain damped relaxation; a list "
        "(e.g. 4,0) loads the same packing with each, one after the other: the first fills the "
        "table and the fits, the others are printed beside it with the ratio of seconds",
    )
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.child:
        result = child(
            args.child,
            args.seed,
            tuple(args.cases.split(",")),
            tuple(float(c) for c in args.coarse.split(",")),
        )
        from toolkit.mpi.ranks import is_root

        if is_root():
            print(json.dumps(result), flush=True)
        return 0

    sizes = [int(s) for s in args.sizes.split(",")]
    eff_sizes = [] if args.efficiency == "none" else [int(s) for s in args.efficiency.split(",")]
    runs: list[dict] = []
    print(
        f"{'N':>8} {'ranks':>5} {'disks':>8} {'pack s':>8} {'tag s':>6} {'load s':>8} {'FIRE st':>8} "
        f"{'load st':>8} {'Matom-st/s pack':>16} {'load':>6} {'MiB/rank':>9}"
    )
    for n in sorted(set(sizes) | set(eff_sizes)):
        counts = sorted({1, 2} | ({args.ranks} if n in sizes else set())) if n in eff_sizes else [args.ranks]
        for ranks in counts:
            r = run_child(n, ranks, args.seed, args.timeout, args.cases, args.coarse)
            runs.append(r)
            s, a = r["seconds"], r["atom_steps_per_second"]
            print(
                f"{n:8d} {ranks:5d} {r['n_disks']:8d} {s['packing']:8.1f} {s['tagging']:6.2f} "
                f"{s['loading']:8.1f} {r['fire_steps']:8d} {r['load_steps_per_relaxation']:8.0f} "
                f"{a['packing'] / 1e6:16.2f} {a['loading'] / 1e6:6.2f} {r['peak_memory_mib_per_rank']:9.0f}",
                flush=True,
            )
            print(f"{'':>8} load steps per relaxation ({args.cases}, +e -e): {r['load_steps']}", flush=True)
            for c, other in r["other_coarse"].items():
                dc = np.abs(np.subtract(other["C"], r["C"])).max() / np.abs(r["C"]).max()
                print(
                    f"{'':>8} coarse={float(c):g} instead of {r['coarse']:g}: "
                    f"loading {other['seconds']:.1f} s "
                    f"= {other['seconds'] / s['loading']:.2f} x, steps {other['load_steps']}, "
                    f"max |dC| / max |C| = {dc:.1e}",
                    flush=True,
                )

    serial = [r for r in runs if r["ranks"] == args.ranks]
    ns = [r["n_disks"] for r in serial]
    summary = {
        "exponent_total": fit_exponent(ns, [r["seconds"]["total"] for r in serial]),
        "exponent_packing": fit_exponent(ns, [r["seconds"]["packing"] for r in serial]),
        "exponent_loading": fit_exponent(ns, [r["seconds"]["loading"] for r in serial]),
        "exponent_load_steps": fit_exponent(ns, [r["load_steps_per_relaxation"] for r in serial]),
        "exponent_fire_steps": fit_exponent(ns, [r["fire_steps"] for r in serial]),
        "efficiency_1_to_2": {},
    }
    for n in eff_sizes:
        one = next(r for r in runs if r["n_requested"] == n and r["ranks"] == 1)
        two = next(r for r in runs if r["n_requested"] == n and r["ranks"] == 2)
        summary["efficiency_1_to_2"][n] = {
            stage: one["seconds"][stage] / (2.0 * two["seconds"][stage])
            for stage in ("packing", "loading", "total")
        }
    print()
    print(
        f"cost exponent (seconds ~ N^a, {args.ranks} rank(s)): total {summary['exponent_total']:.2f}, "
        f"packing {summary['exponent_packing']:.2f}, loading {summary['exponent_loading']:.2f}"
    )
    a = summary["exponent_load_steps"]
    print(
        f"steps exponent: load steps per relaxation ~ N^{a:.2f}, "
        f"FIRE steps ~ N^{summary['exponent_fire_steps']:.2f}"
    )
    print(
        "  damped relaxation limited by the box-size mode needs steps ~ N^0.5 (slowest frequency "
        "~ 1/L); "
        + (
            "the measured exponent is far below that: the coarse-grid corrections (toolkit.dem.coarse) "
            "take out the long waves, the damped steps only settle waves shorter than a few grid "
            "spacings, whose number does not grow with N"
            if args.coarse.split(",")[0] not in ("0", "0.0") and a < 0.25
            else "the measured exponent is close to it: the box-size mode limits convergence"
            if a >= 0.4
            else "the measured exponent is below that: slow modes set by the microstructure"
        )
    )
    for n, e in summary["efficiency_1_to_2"].items():
        print(
            f"parallel efficiency 1 -> 2 ranks at N={n}: packing {100 * e['packing']:.0f} %, loading "
            f"{100 * e['loading']:.0f} %, total {100 * e['total']:.0f} % (goal >= 80 %)"
        )
    if args.json:
        args.json.write_text(json.dumps({"runs": runs, "summary": summary}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
