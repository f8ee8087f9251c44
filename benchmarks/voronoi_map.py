"""The phase map the disks see, solved by the FFT solver, against the image: the tagging's own error.

    python benchmarks/voronoi_map.py examples/oil_shale/case.toml                     # 16k, uniform
    python benchmarks/voronoi_map.py examples/oil_shale/case.toml --sizing adaptive --particles 64000

Makes the case's bonded packing (serial), gives each disk its eq. (1) phase (the pixel under its
centre), spreads it over the disk's power cell (the points nearer to it in d^2 - r^2 than to any
other disk, on a grid twice as fine as the image) and solves that map with the FFT solver under
the case's target moduli. Prints its C11, C22, C12, C33 differences and the relative Frobenius
norm against the image's own FFT tensor: the error a perfect network would still have from eq. (1)
at this disk size. The DEM's difference beyond it is the bonded network's.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

from toolkit.fullfield.solver import fullfield_phase_map
from toolkit.image.phase_map import PhaseMap, phase_at
from toolkit.inputs.case import load_case
from toolkit.packing.generate import make_packing
from toolkit.pipeline.preflight import case_phase_map
from toolkit.pipeline.stages import sized_spec

UP = 2  # power-cell map at twice the image's resolution


def power_cell_map(packing, phase: np.ndarray, shape, size) -> np.ndarray:
    """Labels (row 0 at the top) of a grid UP x ``shape`` by each point's nearest disk in power distance."""
    lx, ly = size
    ny, nx = shape[0] * UP, shape[1] * UP
    gx = (np.arange(nx) + 0.5) * lx / nx
    gy = ly - (np.arange(ny) + 0.5) * ly / ny
    X, Y = np.meshgrid(gx, gy)
    tree = cKDTree(np.column_stack([packing.x % lx, packing.y % ly]), boxsize=[lx, ly])
    d, i = tree.query(np.column_stack([X.ravel(), Y.ravel()]), k=12)  # the power cell's disk is among them
    best = i[np.arange(len(i)), np.argmin(d**2 - packing.radius[i] ** 2, axis=1)]
    return phase[best].reshape(ny, nx).astype(np.int32)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case")
    ap.add_argument("--particles", type=int)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--sizing", choices=("uniform", "adaptive"))
    args = ap.parse_args()
    case = load_case(args.case)
    if args.sizing:
        case = case.with_packing(sizing=args.sizing)
    pmap = case_phase_map(case)
    spec = sized_spec(case, case.packing_spec(particles=args.particles, seed=args.seed), pmap)
    t0 = time.perf_counter()
    p = make_packing(spec)
    seconds = time.perf_counter() - t0
    labels = power_cell_map(p, phase_at(pmap, p.x, p.y), pmap.shape, pmap.size)
    k, mu = case.moduli_2d()
    ref = fullfield_phase_map(pmap, k, mu, plane=case.plane).C
    seen = fullfield_phase_map(PhaseMap(labels, pmap.names, pmap.size), k, mu, plane=case.plane).C
    entries = [(0, 0), (1, 1), (0, 1), (2, 2)]
    diff = [100 * (seen[e] - ref[e]) / ref[e] for e in entries]
    norm = 100 * np.linalg.norm(seen - ref) / np.linalg.norm(ref)
    print(f"{args.case}: {spec.n} disks, sizing {spec.sizing}, seed {spec.seed}; packing {seconds:.1f} s")
    c11, c22, c12, c33 = diff
    print(
        f"phase map the disks see vs the image: C11 {c11:+.2f} C22 {c22:+.2f} C12 {c12:+.2f} "
        f"C33 {c33:+.2f} %; norm {norm:.2f} %"
    )


if __name__ == "__main__":
    main()
