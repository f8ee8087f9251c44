"""Packing at scale: the RMS-force quench beside the former largest-force quench, same N and seeds, one run.

    mpirun -np 2 python benchmarks/bench_packing_scale.py                      # 16k x5, 64k x3, 256k x2 seeds
    mpirun -np 2 python benchmarks/bench_packing_scale.py --sizes 16000:3,64000:1 --former-max 64000

Both protocols are toolkit.packing.generate's, on the oil-shale case's sample: the current one stops each
FIRE quench on the RMS force per disk (``FORCE_NORM = "two"``, ftol 8e-6), the former on the largest
force on any disk (``"max"``, ftol 1e-4). Runs alternate between the two at each (N, seed), so a slow
phase of the machine hits both. Per run: FIRE steps, packing seconds, jamming fraction (before the
shrink), solid fraction, bonds per disk, rattlers (< 2 bonds), and the single-phase response of the
largest cluster (``measure_point(ks=0.3, kb=1/3)``, isotropic projection, per Kr). Then mean and sample
standard deviation per (protocol, N), the cost exponent d log(seconds) / d log(N) between the smallest
and each larger N (seed means), and the time ratio current / former.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from toolkit.inputs.case import load_case
from toolkit.mpi.ranks import say
from toolkit.packing import generate

KEYS = ("steps", "seconds", "phi_jam", "phi", "bonds", "rattlers_pct", "k_Kr", "mu_Kr")


def one(case, n: int, seed: int, norm: str, comm) -> dict:
    from dataclasses import replace

    from toolkit.calibration import response
    from toolkit.elastic import isotropic_projection
    from toolkit.mpi import blocks
    from toolkit.tagging import largest_cluster

    spec = case.packing_spec(particles=n, seed=seed)
    saved = generate.FORCE_NORM
    generate.FORCE_NORM = norm
    try:
        if norm == "max":
            spec = replace(spec, ftol=1e-4)
        t0 = time.perf_counter()
        p = generate.make_packing(spec, comm=comm)
        seconds = time.perf_counter() - t0
    finally:
        generate.FORCE_NORM = saved
    st = p.meta["stats"]
    cluster = blocks.subset(p, largest_cluster(p, comm), comm)
    point = response.measure_point(cluster, 0.3, 1.0, 1.0 / 3.0, comm=comm)
    k, mu = isotropic_projection(point.C)
    return {
        "steps": st["steps"],
        "seconds": seconds,
        "phi_jam": st["fraction_jammed"],
        "phi": st["solid_fraction"],
        "bonds": st["coordination"],
        "rattlers_pct": 100 * st["rattlers"],
        "k_Kr": k / point.kr,
        "mu_Kr": mu / point.kr,
        "max_force": st["residual_force"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="examples/oil_shale/case.toml")
    ap.add_argument("--sizes", default="16000:5,64000:3,256000:2", help="N:seeds,... (seeds 1..k)")
    ap.add_argument("--former-max", type=int, default=256000, help="largest N of the former protocol")
    ap.add_argument(
        "--former-seeds", type=int, default=0, help="seeds of the former at N > 16k (default: max(1, k-1))"
    )
    args = ap.parse_args()
    from toolkit.lammps.engine import mpi_comm

    comm = mpi_comm()
    case = load_case(args.case)
    sizes = [(int(a), int(b)) for a, b in (item.split(":") for item in args.sizes.split(","))]
    say(f"packing at scale, {comm.Get_size()} rank(s), case {case.name}")
    head = f"{'protocol':>8} {'N':>7} {'seed':>4} " + " ".join(f"{k:>12}" for k in KEYS)
    say(head)
    rows: dict[tuple[str, int], list[dict]] = {}
    for n, seeds in sizes:
        former_seeds = seeds if n <= 16000 else (args.former_seeds or max(1, seeds - 1))
        for seed in range(1, seeds + 1):
            for norm in ("two", "max"):
                if norm == "max" and (n > args.former_max or seed > former_seeds):
                    continue
                r = one(case, n, seed, norm, comm)
                rows.setdefault((norm, n), []).append(r)
                name = "current" if norm == "two" else "former"
                say(f"{name:>8} {n:7d} {seed:4d} " + " ".join(f"{r[k]:12.5g}" for k in KEYS))
    say("")
    say("mean +- sample sd over seeds")
    say(head.replace(" seed", "    k"))
    for (norm, n), rs in sorted(rows.items(), key=lambda kv: (kv[0][0] != "max", kv[0][1])):
        name = "current" if norm == "two" else "former"
        cells = []
        for k in KEYS:
            v = np.array([r[k] for r in rs], float)
            sd = v.std(ddof=1) if len(v) > 1 else float("nan")
            cells.append(f"{v.mean():.5g}+-{sd:.2g}" if len(v) > 1 else f"{v.mean():.5g}")
        say(f"{name:>8} {n:7d} {len(rs):4d} " + " ".join(f"{c:>12}" for c in cells))
    say("")
    for norm in ("two", "max"):
        ns = sorted(n for (m, n) in rows if m == norm)
        if len(ns) < 2:
            continue
        t = {n: np.mean([r["seconds"] for r in rows[(norm, n)]]) for n in ns}
        s = {n: np.mean([r["steps"] for r in rows[(norm, n)]]) for n in ns}
        name = "current" if norm == "two" else "former"
        for n in ns[1:]:
            e_t = math.log(t[n] / t[ns[0]]) / math.log(n / ns[0])
            e_s = math.log(s[n] / s[ns[0]]) / math.log(n / ns[0])
            say(f"{name}: cost exponent {ns[0]}-{n}: seconds N^{e_t:.3f}, FIRE steps N^{e_s:.3f}")
    for n in sorted({n for (_, n) in rows}):
        if ("two", n) in rows and ("max", n) in rows:
            a = np.mean([r["seconds"] for r in rows[("two", n)]])
            b = np.mean([r["seconds"] for r in rows[("max", n)]])
            say(f"N {n}: seconds current / former = {a / b:.3f} ({a:.1f} s / {b:.1f} s)")


if __name__ == "__main__":
    main()
