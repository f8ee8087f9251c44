"""Uniform against adaptive packings at equal N: the DEM's error against the image's FFT tensor, and cost.

    mpirun -np 2 python benchmarks/bench_sizing.py 2>/dev/null          # all images, 16,000 disks, seeds 1-3
    mpirun -np 2 python benchmarks/bench_sizing.py --images oil_shale,laminae --seeds 1,2 --particles 8000
    mpirun -np 2 python benchmarks/bench_sizing.py --set grading=0.15 --set size_range=3

Images: the bundled examples (``oil_shale``, ``two_phase``), and test images drawn here from a fixed
seed, periodic, 256 x 256, 20 mm x 20 mm:

- ``laminae``: kerogen laminae 2, 3, 4, 5 and 6 px thick in dolomite (one of each per 64 rows);
- ``inclusions``: pyrite disks of radius 4-8 px in illite, 20 % by area;
- ``pores``: round pores of radius 2-6 px in quartz, 15 % by area;
- ``micrograph``: a real SEM tile of a shale (``benchmarks/data/sem/``, MIT licence, see LICENSE
  there) thresholded at its 25th and 97th gray-level percentiles into kerogen (dark), illite
  (mid) and pyrite (bright), at 30 um x 30 um (the source states no pixel size).

For every image, seed and sizing the whole run (packing, tagging, calibration, loading; one cache
per run, nothing reused) on the ranks given; the two sizings alternate at each seed, so a slow phase
of the machine hits both. Printed per image: error of C (relative Frobenius norm of DEM - FFT) as
mean +- sample sd over seeds, the per-entry differences, the cost (packing + calibration + loading,
seconds), and the ratios adaptive / uniform of the mean error and the mean cost.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from toolkit.inputs.case import load_case
from toolkit.mpi.ranks import say

HERE = Path(__file__).resolve().parent
EXAMPLES = HERE.parent / "examples"
IMAGES = ("oil_shale", "two_phase", "laminae", "inclusions", "pores", "micrograph")
SEM_TILE = HERE / "data" / "sem" / "Tile_r1-c1_Chenzh-P7-run1_0003.tif"
SIZE = (0.02, 0.02)
PHASES = {  # name -> case-file entry
    "pores": "void = true",
    "kerogen": 'mineral = "kerogen"',
    "quartz": 'mineral = "quartz"',
    "illite": 'mineral = "illite"',
    "dolomite": 'mineral = "dolomite"',
    "pyrite": 'mineral = "pyrite"',
}


def _disks(rng, shape, fraction, rmin, rmax, inside: int, outside: int) -> np.ndarray:
    """Random periodic disks (radius uniform in [rmin, rmax] px) until ``fraction`` of the area."""
    ny, nx = shape
    labels = np.full(shape, outside, np.uint8)
    yy, xx = np.mgrid[0:ny, 0:nx] + 0.5
    while np.mean(labels == inside) < fraction:
        cx, cy, r = rng.uniform(0, nx), rng.uniform(0, ny), rng.uniform(rmin, rmax)
        dx = (xx - cx + nx / 2) % nx - nx / 2
        dy = (yy - cy + ny / 2) % ny - ny / 2
        labels[dx * dx + dy * dy < r * r] = inside
    return labels


def _test_image(name: str) -> tuple[np.ndarray, list[str], tuple[float, float]]:
    """(labels, phase names in label order, sample size) of a drawn test image."""
    rng = np.random.default_rng(20261221)
    if name == "laminae":
        rows = np.ones(256, np.uint8)  # dolomite
        for period in range(4):
            start = 64 * period
            for width, at in zip((2, 3, 4, 5, 6), (0, 10, 22, 35, 50), strict=True):
                rows[start + at : start + at + width] = 0  # kerogen
        return np.repeat(rows[:, None], 256, axis=1), ["kerogen", "dolomite"], SIZE
    if name == "inclusions":
        return _disks(rng, (256, 256), 0.20, 4, 8, 1, 0), ["illite", "pyrite"], SIZE
    if name == "pores":
        return _disks(rng, (256, 256), 0.15, 2, 6, 0, 1), ["pores", "quartz"], SIZE
    if name == "micrograph":
        from PIL import Image

        gray = np.asarray(Image.open(SEM_TILE).convert("L"), np.float64)
        lo, hi = np.percentile(gray, [25, 97])
        labels = np.where(gray < lo, 0, np.where(gray >= hi, 2, 1)).astype(np.uint8)
        return labels, ["kerogen", "illite", "pyrite"], (30e-6, 30e-6)
    raise ValueError(f"unknown image {name!r}; known: {', '.join(IMAGES)}")


def case_path(name: str, folder: Path) -> Path:
    """The case file of an image: a bundled example's, or one written into ``folder``."""
    if name in ("oil_shale", "two_phase"):
        return EXAMPLES / name / "case.toml"
    from PIL import Image

    labels, names, size = _test_image(name)
    Image.fromarray(labels).save(folder / f"{name}.png")
    lines = [f'name = "{name}"', "", "[sample]", f"size = [{size[0]!r}, {size[1]!r}]", "", "[image]"]
    lines += [f'path = "{name}.png"', "", "[packing]", "particles = 16000", ""]
    for value, phase in enumerate(names):
        lines += [f"[phases.{phase}]", PHASES[phase], f"value = {value}", ""]
    path = folder / f"{name}.toml"
    path.write_text("\n".join(lines))
    return path


def one(case, sizing: str, n: int, seed: int, extra: dict, comm) -> dict:
    from toolkit.pipeline.run import run_case

    case = case.with_packing(sizing=sizing, **(extra if sizing == "adaptive" else {}))
    with tempfile.TemporaryDirectory(prefix="bench_sizing_") as cache:
        cache = comm.bcast(cache if comm.rank == 0 else None)
        t0 = time.perf_counter()
        r = run_case(case, particles=n, seed=seed, cache=Path(cache), comm=comm)
        wall = time.perf_counter() - t0
        comm.Barrier()
    d = r.to_dict()
    C, F = np.array(d["dem"]["C"]), np.array(d["fullfield"]["C"])
    t = d["timing"]
    return {
        "error": float(np.linalg.norm(C - F) / np.linalg.norm(F)),
        "entries": {k: v for k, v in d["difference"]["dem_vs_fullfield"].items() if v is not None},
        "cost": t["packing"] + t["calibration"] + t["loading"],
        "wall": wall,
        "kept": d["n_particles"],
        "sizing": d["sizing"],
    }


def _ms(values) -> str:
    v = np.asarray(values, float)
    sd = v.std(ddof=1) if len(v) > 1 else float("nan")
    return f"{v.mean():.2f}+-{sd:.2f}"


def main() -> None:
    from toolkit.lammps.engine import mpi_comm

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", default=",".join(IMAGES))
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--particles", type=int, default=16000)
    ap.add_argument("--set", action="append", default=[], help="adaptive [packing] key=value (repeatable)")
    ap.add_argument("--json", help="write every run's figures here")
    args = ap.parse_args()
    comm = mpi_comm()
    extra = {k: float(v) for k, v in (s.split("=", 1) for s in args.set)}
    seeds = [int(s) for s in args.seeds.split(",")]
    out = {}
    with tempfile.TemporaryDirectory(prefix="bench_sizing_cases_") as tmp:
        folder = Path(comm.bcast(tmp if comm.rank == 0 else None))
        for name in args.images.split(","):
            path = case_path(name, folder) if comm.rank == 0 else None
            case = load_case(comm.bcast(path))
            runs = {"uniform": [], "adaptive": []}
            for seed in seeds:
                for sizing in ("uniform", "adaptive"):
                    res = one(case, sizing, args.particles, seed, extra, comm)
                    runs[sizing].append(res)
                    say(
                        f"{name:11s} seed {seed} {sizing:8s} error of C {100 * res['error']:6.2f} %  "
                        f"cost {res['cost']:6.1f} s  kept {res['kept']}  "
                        + " ".join(f"{k} {100 * v:+.2f}" for k, v in res["entries"].items())
                    )
            out[name] = runs
            u, a = runs["uniform"], runs["adaptive"]
            eu, ea = [100 * r["error"] for r in u], [100 * r["error"] for r in a]
            cu, ca = [r["cost"] for r in u], [r["cost"] for r in a]
            say(
                f"== {name}: error of C uniform {_ms(eu)} %, adaptive {_ms(ea)} %; "
                f"ratio {np.mean(ea) / np.mean(eu):.2f}; "
                f"cost uniform {_ms(cu)} s, adaptive {_ms(ca)} s; ratio {np.mean(ca) / np.mean(cu):.2f}"
            )
            for key in u[0]["entries"]:
                mu_ = np.mean([100 * r["entries"][key] for r in u])
                ma_ = np.mean([100 * r["entries"][key] for r in a])
                say(f"   {key:4s} uniform {mu_:+7.2f} %  adaptive {ma_:+7.2f} %")
    if args.json and comm.rank == 0:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
