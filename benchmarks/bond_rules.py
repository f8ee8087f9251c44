"""An experiment on bond stiffness rules, by static solves only: graded against uniform packings.

    python benchmarks/bond_rules.py                         # single-phase response, 2000 disks, 4 seeds
    python benchmarks/bond_rules.py --case examples/oil_shale/case.toml \
        --particles 16000 --seeds 1,2 --composite

Rules (the factor every bond's Kr, Ks and Kb are multiplied by, on top of its phase pair's):

- ``current``: 1 (the toolkit's: one stiffness per phase pair, whatever the disks' sizes);
- ``facet``: l_f / L, l_f the length of the bond's facet in the Voronoi diagram of the disk
  centres (periodic) and L the bond length: the rigid-body-spring rule (Kr = E A_facet / L), for
  which sum_b Kr_b L_b^2 = 2 E A whatever the sizes. A bonded pair with no shared facet
  (a few in 10^4) keeps 0.05.

Part 1: the dimensionless single-phase response (isotropic k / Kr, mu / Kr of the largest cluster
at ks = 0.3, kb = 1/3) of adaptive packings against uniform ones of the same N and seeds, on the
size field of ``--case`` (default: a 64 x 64 laminate of stiff and soft layers, the field of
``tests/unit/packing/test_adaptive_packing.py``): mean, and the difference in standard errors.
Part 2 (``--composite``, with ``--case``): the error of C against the image's FFT tensor when the
case is calibrated on its bonded packing and solved on its tagged one, under each rule and sizing.

The rules are applied by replacing ``toolkit.dem.operator.bond_k`` for the duration of a solve:
LAMMPS is not involved (its bond types know no per-bond factor), so this measures the linear
network only. Measured on 2026-12-21: see docs/accuracy.md, "Adaptive sizing".
"""

from __future__ import annotations

import argparse
import contextlib
from dataclasses import replace

import numpy as np
from scipy.spatial import Voronoi

from toolkit.calibration import response
from toolkit.dem import dynamics
from toolkit.dem import operator as op
from toolkit.elastic import isotropic_projection
from toolkit.inputs.packing_spec import PackingSpec
from toolkit.packing.generate import make_packing
from toolkit.packing.sizing import spec_field
from toolkit.tagging import largest_cluster

RULES = ("current", "facet")


def facets(p) -> dict:
    """Voronoi facet length of every neighbouring pair of disk centres (periodic): {(i, j): l}."""
    lx, ly = p.lengths
    pts = np.column_stack([p.x % lx, p.y % ly])
    pad = 4 * p.max_radius
    every, index = [pts], [np.arange(p.n)]
    for i in (-1, 0, 1):
        for j in (-1, 0, 1):
            if i or j:
                q = pts + [i * lx, j * ly]
                keep = (q[:, 0] > -pad) & (q[:, 0] < lx + pad) & (q[:, 1] > -pad) & (q[:, 1] < ly + pad)
                every.append(q[keep])
                index.append(np.arange(p.n)[keep])
    every, index = np.concatenate(every), np.concatenate(index)
    vor = Voronoi(every)
    out = {}
    for (a, b), rv in zip(vor.ridge_points, vor.ridge_vertices, strict=True):
        if -1 in rv or (a >= p.n and b >= p.n):
            continue
        v = vor.vertices[rv]
        out[(min(index[a], index[b]), max(index[a], index[b]))] = float(np.hypot(*(v[0] - v[1])))
    return out


def facet_factors(p, table: dict, ids: np.ndarray) -> np.ndarray:
    """l_f / L of each bond of ``p``; ``ids`` map p's disks to the indices ``table`` was built on."""
    b = p.bonds
    lx, ly = p.lengths
    dx = p.x[b[:, 0]] - p.x[b[:, 1]]
    dy = p.y[b[:, 0]] - p.y[b[:, 1]]
    length = np.hypot(dx - np.round(dx / lx) * lx, dy - np.round(dy / ly) * ly)
    i, j = ids[b[:, 0]], ids[b[:, 1]]
    lf = np.array([table.get((min(u, v), max(u, v)), 0.0) for u, v in zip(i, j, strict=True)])
    return np.maximum(lf / length, 0.05)


@contextlib.contextmanager
def rule(name: str, factor_of):
    """Every static solve inside uses ``bond_k`` x ``factor_of(packing)`` (``current``: unchanged)."""
    original = dynamics.bond_k

    def scaled(packing, types, comm=None, *, ends=None):
        return original(packing, types, comm, ends=ends) * factor_of(packing)[:, None]

    op.bond_k = original if name == "current" else scaled
    try:
        yield
    finally:
        op.bond_k = original


def _laminate_field(spec: PackingSpec):
    rows = np.arange(64) % 32
    labels = np.repeat((rows >= 8).astype(np.int32)[:, None], 64, axis=1)
    return spec_field(spec, labels, [5e9, 100e9])


def _ids_into(whole):
    where = {(x, y): k for k, (x, y) in enumerate(zip(whole.x, whole.y, strict=True))}
    return lambda p: np.array([where[(x, y)] for x, y in zip(p.x, p.y, strict=True)])


def single_phase(case, n: int, seeds) -> None:
    from toolkit.pipeline.stages import sized_spec

    rows = {}
    for seed in seeds:
        for sizing in ("uniform", "adaptive"):
            if case is not None:
                spec = sized_spec(case, case.with_packing(sizing=sizing).packing_spec(particles=n, seed=seed))
            else:
                spec = PackingSpec(n=n, size=(0.02, 0.02), seed=seed)
                spec = (
                    replace(spec, sizing="adaptive", field=_laminate_field(spec))
                    if sizing == "adaptive"
                    else spec
                )
            p = make_packing(spec)
            c = p.subset(largest_cluster(p))
            table, ids = facets(p), _ids_into(p)
            for name in RULES:
                with rule(name, lambda q, t=table, f=ids: facet_factors(q, t, f(q))):
                    pt = response.measure_point(c, 0.3, 1.0, 1.0 / 3.0)
                k, mu = isotropic_projection(pt.C)
                rows.setdefault((name, sizing), []).append((k / pt.kr, mu / pt.kr))
    for name in RULES:
        u, a = np.array(rows[(name, "uniform")]), np.array(rows[(name, "adaptive")])
        m = len(seeds)
        se = np.sqrt(u.var(0, ddof=1) / m + a.var(0, ddof=1) / m) if m > 1 else np.full(2, np.nan)
        d = 100 * (a.mean(0) / u.mean(0) - 1)
        pull = (a.mean(0) - u.mean(0)) / se
        print(
            f"{name:8s} k/Kr uniform {u[:, 0].mean():.4f} adaptive {a[:, 0].mean():.4f} ({d[0]:+.2f} %, "
            f"{pull[0]:+.1f} se); mu/Kr uniform {u[:, 1].mean():.4f} adaptive {a[:, 1].mean():.4f} "
            f"({d[1]:+.2f} %, {pull[1]:+.1f} se)"
        )


def composite(case, n: int, seeds) -> None:
    from toolkit.calibration.fit import calibrate_packing
    from toolkit.fullfield.solver import fullfield_phase_map
    from toolkit.pipeline.preflight import case_phase_map
    from toolkit.pipeline.stages import sized_spec
    from toolkit.tagging import tag_packing

    pmap = case_phase_map(case)
    k2, mu2 = case.moduli_2d()
    F = fullfield_phase_map(pmap, k2, mu2, plane=case.plane).C
    voids = [p.name for p in case.phases if p.void]
    for seed in seeds:
        for sizing in ("uniform", "adaptive"):
            spec = sized_spec(
                case, case.with_packing(sizing=sizing).packing_spec(particles=n, seed=seed), pmap
            )
            bonded = make_packing(spec)
            tagged, _ = tag_packing(bonded, pmap, voids, None)
            table, ids = facets(bonded), _ids_into(bonded)
            for name in RULES:
                with rule(name, lambda q, t=table, f=ids: facet_factors(q, t, f(q))):
                    cal = calibrate_packing(bonded, case.phase_names, k2, mu2, plane=case.plane, voids=voids)
                    C = op.static_tensor(op.assemble(tagged, cal.coefficients()))
                e = [100 * (C[i] - F[i]) / F[i] for i in ((0, 0), (1, 1), (0, 1), (2, 2))]
                err = 100 * np.linalg.norm(C - F) / np.linalg.norm(F)
                print(
                    f"seed {seed} {sizing:8s} {name:8s}: error of C {err:.2f} %"
                    f"  C11 {e[0]:+.2f} C22 {e[1]:+.2f} C12 {e[2]:+.2f} C33 {e[3]:+.2f}",
                    flush=True,
                )


def main() -> None:
    from toolkit.inputs.case import load_case

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case")
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--seeds", default="1,2,3,4")
    ap.add_argument("--composite", action="store_true")
    args = ap.parse_args()
    case = load_case(args.case) if args.case else None
    seeds = [int(s) for s in args.seeds.split(",")]
    single_phase(case, args.particles, seeds)
    if args.composite:
        if case is None:
            raise SystemExit("--composite needs --case")
        composite(case, args.particles, seeds)


if __name__ == "__main__":
    main()
