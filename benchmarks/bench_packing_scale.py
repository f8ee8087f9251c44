"""Packing at scale: today's protocol beside the former one, same N and seeds, one run.

    mpirun -np 2 python benchmarks/bench_packing_scale.py                      # 16k x5, 64k x3, 256k x2 seeds
    mpirun -np 2 python benchmarks/bench_packing_scale.py --sizes 16000:3,64000:1 --former-max 64000

Both protocols are toolkit.packing.generate's, on the oil-shale case's sample. The current one inserts
the centres stratified in blocks of ``BLOCK`` disks, stops each FIRE quench on the RMS force per disk
(``FORCE_NORM = "two"``, ftol 8e-6), shrinks each disk by its own largest overlap and bonds gaps <=
0.017 x the smaller radius. The former (the protocol of issue 18's figures): uniform insertion
(``BLOCK = 0``), the largest force on any disk (``"max"``, ftol 1e-4), one shrink factor for all disks
(``SHRINK = "uniform"``), gaps <= 0.02. Runs alternate between the two at each (N, seed), so a slow
phase of the machine hits both. Per run: FIRE steps, packing seconds, jamming fraction (before the
shrink), solid fraction, bonds per disk, rattlers (< 2 bonds), the bond fabric's anisotropy (2 x the
deviator of <n n> = |<exp(2 i theta)>|, 0 when isotropic; B independent random directions give
sqrt(pi / 4B) on average), the structure factor S(k) of the centres at wavelengths of 20-60 diameters (k d in
[0.1, 0.3); mean over up to 150 modes: long-wave density fluctuations, 1 for a Poisson field), the
first peak of the pair correlation g(r), and the single-phase response of the largest cluster
(``measure_point(ks=0.3, kb=1/3)``, isotropic projection, per Kr). Then mean and sample standard
deviation per (protocol, N), the cost exponent d log(seconds) / d log(N) between the smallest and each
larger N (seed means), and the time ratio current / former.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from toolkit.inputs.case import load_case
from toolkit.mpi.ranks import say
from toolkit.packing import generate

KEYS = (
    "steps",
    "seconds",
    "phi_jam",
    "phi",
    "bonds",
    "rattlers_pct",
    "fabric",
    "S_long",
    "g_peak",
    "k_Kr",
    "mu_Kr",
)
FORMER = {"FORCE_NORM": "max", "BLOCK": 0, "SHRINK": "uniform"}


def one(case, n: int, seed: int, norm: str, comm) -> dict:
    from dataclasses import replace

    from toolkit.calibration import response
    from toolkit.elastic import isotropic_projection
    from toolkit.mpi import blocks
    from toolkit.tagging import largest_cluster

    spec = case.packing_spec(particles=n, seed=seed)
    saved = {k: getattr(generate, k) for k in FORMER}
    try:
        if norm == "max":
            for k, v in FORMER.items():
                setattr(generate, k, v)
            spec = replace(spec, ftol=1e-4, bond_tolerance=0.02)
        t0 = time.perf_counter()
        p = generate.make_packing(spec, comm=comm)
        seconds = time.perf_counter() - t0
    finally:
        for k, v in saved.items():
            setattr(generate, k, v)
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
        **structure(p, comm),
        "k_Kr": k / point.kr,
        "mu_Kr": mu / point.kr,
        "max_force": st["residual_force"],
    }


def structure(p, comm) -> dict:
    """Bond fabric anisotropy, S(k) at k d in [0.1, 0.3) and g(r)'s first peak of a (distributed) packing."""
    from toolkit.mpi import blocks, reduce

    lx, ly = p.box[1] - p.box[0], p.box[3] - p.box[2]
    offset = p.part.offset if p.part is not None else 0
    i = p.bonds[:, 0] - offset
    dx = blocks.fetch(comm, p, p.x, p.bonds[:, 1]) - p.x[i]
    dy = blocks.fetch(comm, p, p.y, p.bonds[:, 1]) - p.y[i]
    dx -= np.round(dx / lx) * lx
    dy -= np.round(dy / ly) * ly
    length = np.hypot(dx, dy)
    nx, ny = dx / length, dy / length
    f = reduce.total(np.array([np.sum(nx * nx), np.sum(ny * ny), np.sum(nx * ny), len(nx)]), comm)
    fabric = 2 * math.hypot((f[0] - f[1]) / 2, f[2]) / f[3]
    d = 2 * reduce.total(np.array([p.radius.sum()]), comm)[0] / p.n
    kmax = 0.3 / d
    mx, my = np.meshgrid(
        np.arange(0, int(kmax * lx / (2 * np.pi)) + 1),
        np.arange(-int(kmax * ly / (2 * np.pi)), int(kmax * ly / (2 * np.pi)) + 1),
        indexing="ij",
    )
    mx, my = mx.ravel(), my.ravel()
    kd = 2 * np.pi * np.hypot(mx / lx, my / ly) * d
    keep = (kd >= 0.1) & (kd < 0.3) & ~((mx == 0) & (my <= 0))
    mx, my = mx[keep], my[keep]
    if len(mx) > 150:
        pick = np.random.default_rng(0).choice(len(mx), 150, replace=False)
        mx, my = mx[pick], my[pick]
    phase = (
        2 * np.pi * (np.outer(mx, p.x / lx) + np.outer(my, p.y / ly)) if len(mx) else np.zeros((0, len(p.x)))
    )
    sums = reduce.total(np.concatenate([np.cos(phase).sum(axis=1), np.sin(phase).sum(axis=1)]), comm)
    s_long = float(np.mean(sums[: len(mx)] ** 2 + sums[len(mx) :] ** 2) / p.n) if len(mx) else float("nan")
    # g(r) near contact from the whole packing on rank 0 (analysis only)
    from toolkit.packing.generate import _near_pairs

    xs, ys = comm.gather(p.x, root=0), comm.gather(p.y, root=0)
    g_peak = float("nan")
    if reduce.rank(comm) == 0:
        x, y = np.concatenate(xs), np.concatenate(ys)
        _, dist = _near_pairs(x, y, np.full(len(x), d / 2), p.box, 1.5 * d)
        edges = np.linspace(0.8, 1.5, 71) * d
        h, _ = np.histogram(dist, edges)
        g = 2 * h / (len(x) ** 2 / (lx * ly) * np.pi * np.diff(edges**2))
        g_peak = float(g.max())
    g_peak = comm.bcast(g_peak, root=0)
    return {"fabric": fabric, "S_long": s_long, "g_peak": g_peak}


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
