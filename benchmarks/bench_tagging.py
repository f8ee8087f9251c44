"""Tagging time under each bond rule, on a case's own bonded packings (one rank).

    PYTHONPATH=. python benchmarks/bench_tagging.py examples/oil_shale/case.toml --sizes 16000,64000

The bonded packing of each size is read from the packing cache (``$RVE_TOOLKIT_CACHE``) or made and
cached as ``rve-toolkit run`` would; then :func:`toolkit.tagging.tag_packing` is timed under each
rule (best of ``--repeat``), with the candidate bonds (path through a void pixel, the ``void_cut``
mask) and the bonds each rule cuts between solid disks.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def bonded_packing(case, n: int, cache: Path):
    from toolkit.packing import generate, store
    from toolkit.pipeline.stages import packing_cache_path, read_cached_packing, sized_spec

    spec = sized_spec(case, case.packing_spec(particles=n))
    path = packing_cache_path(spec, cache)
    bonded = read_cached_packing(path)
    if bonded is None:
        bonded = generate.make_packing(spec)
        path.parent.mkdir(parents=True, exist_ok=True)
        store.save_packing(path, bonded)
    return bonded


def main() -> None:
    from toolkit.cache import cache_dir
    from toolkit.inputs.case import BOND_RULES, load_case
    from toolkit.pipeline.preflight import case_phase_map
    from toolkit.tagging import tag_packing, void_bonds

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", type=Path)
    ap.add_argument("--sizes", default="16000,64000")
    ap.add_argument("--rules", default=",".join(BOND_RULES))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    case = load_case(args.case)
    pmap = case_phase_map(case, require_solid=True)
    voids = [p.name for p in case.phases if p.void]
    void_idx = [pmap.names.index(v) for v in voids]
    print(f"{args.case}: {pmap.shape[1]} x {pmap.shape[0]} px, voids {', '.join(voids) or 'none'}")
    print(f"   disks    bonds  candidates | rule        cut   tag s (best of {args.repeat})")
    for n in (int(v) for v in args.sizes.split(",")):
        bonded = bonded_packing(case, n, cache_dir())
        candidates = int(void_bonds(bonded, pmap, void_idx).sum())
        for rule in args.rules.split(","):
            best = np.inf
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                _, report = tag_packing(bonded, pmap, voids, bond_rule=rule)
                best = min(best, time.perf_counter() - t0)
            row = f" {bonded.n:7d} {bonded.n_bonds:8d} {candidates:11d} |"
            print(f"{row} {rule:10s} {report.bonds_cut:5d}   {best:6.3f}")


if __name__ == "__main__":
    main()
