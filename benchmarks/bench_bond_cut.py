"""Bond rules on thin cracks (issue 22): the DEM against the FFT tensor under each bond rule.

    PYTHONPATH=. python benchmarks/bench_bond_cut.py          # 4,000 disks, centroid,void_cut,separated
    PYTHONPATH=. python benchmarks/bench_bond_cut.py --particles 16000 --rules centroid,separated
    PYTHONPATH=. python benchmarks/bench_bond_cut.py --rules separated,separated:2  # margin 1 vs 2

Two images, 128 x 128 px of a 10 mm x 10 mm sample, a 30 GPa matrix (K = 30, G = 18 GPa):
``cracked``, with 12 thin inclined cracks (half-width 0.6 px, lengths 15-30 px, random centres and
angles, seeded, not spanning, void), and ``intact``, the same matrix without them. Each is run end
to end by :func:`toolkit.pipeline.run.run_case` (packing, calibration, static DEM, FFT reference)
under each ``[model] bond_rule`` of ``--rules`` (the intact image once: without voids every rule is
the same); ``separated:M`` is the rule ``separated`` with a window margin of ``M`` pixels instead of
:data:`toolkit.image.phase_map.SEPARATION_MARGIN`. The table prints the DEM's error against the FFT
tensor (relative Frobenius norm and each entry), the disks and bonds kept, the bonds cut by voids
and the time. The issue's done line: the cracked error within 1.5 x the intact one at the same N.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from toolkit.inputs.case import BOND_RULES

SIDE = 128
LENGTH = 0.01
CASE = """name = "{name}, {rule}"

[sample]
size = [{L}, {L}]

[image]
path = "{image}"

[model]
plane = "strain"
bond_rule = "{rule}"

[packing]
particles = {n}
seed = {seed}
{sizing}

[phases.matrix]
K = 30e9
G = 18e9
value = 200
{pores}"""
PORES = """
[phases.cracks]
void = true
value = 0
"""


def crack_image(count: int = 12, half_width: float = 0.6, lengths=(15, 30), seed: int = 7) -> np.ndarray:
    """Gray image: 200 matrix, 0 cracks (segments of half-width ``half_width`` px, periodic)."""
    rng = np.random.default_rng(seed)
    img = np.full((SIDE, SIDE), 200, np.uint8)
    jj, ii = np.meshgrid(np.arange(SIDE) + 0.5, np.arange(SIDE) + 0.5)
    for _ in range(count):
        c = rng.uniform(0, SIDE, 2)
        a = rng.uniform(0, np.pi)
        half = rng.uniform(*lengths) / 2
        u = np.array([np.cos(a), np.sin(a)])
        # periodic offsets of every pixel centre from the crack centre
        dx = (jj - c[0] + SIDE / 2) % SIDE - SIDE / 2
        dy = (ii - c[1] + SIDE / 2) % SIDE - SIDE / 2
        s = np.clip(dx * u[0] + dy * u[1], -half, half)
        dist = np.hypot(dx - s * u[0], dy - s * u[1])
        img[dist <= half_width] = 0
    return img


def run(
    name: str,
    img: np.ndarray,
    rule: str,
    n: int,
    seed: int,
    work: Path,
    cache: Path,
    sizing: str = 'sizing = "uniform"',
) -> dict:
    """One image end to end under one rule; ``sizing`` the case's [packing] sizing lines."""
    from PIL import Image

    from toolkit.image import phase_map
    from toolkit.inputs.case import parse_case
    from toolkit.pipeline.outputs import tensor_error
    from toolkit.pipeline.run import run_case

    base, _, margin = rule.partition(":")
    folder = work / f"{name}_{rule.replace(':', '_')}"
    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(folder / "image.png")
    pores = PORES if (img == 0).any() else ""
    text = CASE.format(
        name=name,
        rule=base,
        L=LENGTH,
        image="image.png",
        n=n,
        seed=seed,
        pores=pores,
        sizing=sizing,
    )
    (folder / "case.toml").write_text(text)
    case = parse_case(text, path=folder / "case.toml")
    default = phase_map.SEPARATION_MARGIN
    t0 = time.perf_counter()
    try:
        if margin:
            phase_map.SEPARATION_MARGIN = int(margin)
        result = run_case(case, cache=cache, run_dir=folder / "run", overwrite=True)
    finally:
        phase_map.SEPARATION_MARGIN = default
    seconds = time.perf_counter() - t0
    C_ff = np.asarray(result.fullfield.to_dict()["C"])
    err = tensor_error(result.dem.C_sym, C_ff)
    return {
        "image": name,
        "rule": rule,
        "voids": float((img == 0).mean()),
        "disks": result.packing.n,
        "bonds": result.packing.n_bonds,
        "cut": result.tag_report.bonds_cut,
        "err": err,
        "C_dem": np.asarray(result.dem.C_sym),
        "C_ff": C_ff,
        "seconds": seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--crack-seed", type=int, default=7)
    ap.add_argument(
        "--rules", default="centroid,void_cut,separated", help="comma-separated; separated:M = margin M"
    )
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--sizing", choices=("uniform", "adaptive"), default="uniform", help="[packing] sizing")
    ap.add_argument("--size-range", type=float, default=None, help="[packing] size_range (adaptive)")
    ap.add_argument("--grading", type=float, default=None, help="[packing] grading (adaptive)")
    args = ap.parse_args()
    extra = (("size_range", args.size_range), ("grading", args.grading))
    sizing = "\n".join([f'sizing = "{args.sizing}"'] + [f"{k} = {v}" for k, v in extra if v is not None])
    rules = [r.strip() for r in args.rules.split(",") if r.strip()]
    for r in rules:
        base, _, margin = r.partition(":")
        if base not in BOND_RULES or (margin and (base != "separated" or not margin.isdigit())):
            ap.error(f"--rules: {r!r} must be one of {', '.join(BOND_RULES)}, or separated:M with M >= 0")
    cracked = crack_image(seed=args.crack_seed)
    intact = np.full_like(cracked, 200)
    with tempfile.TemporaryDirectory(prefix="bench_bond_cut_") as tmp:
        work = Path(tmp)
        cache = args.cache or work / "cache"
        rows = [run("intact", intact, "centroid", args.particles, args.seed, work, cache)]
        rows[0]["rule"] = "any"
        for rule in rules:
            rows.append(run("cracked", cracked, rule, args.particles, args.seed, work, cache, sizing))

    def pct(v):
        return "   n/a" if v is None else f"{100 * v:+6.1f}"

    print(f"\nN = {args.particles}, seed {args.seed}, crack seed {args.crack_seed}; errors DEM vs FFT in %")
    head = " image    rule         void %  disks  bonds   cut |"
    print(head + " ||dC||/||C||   C11    C22    C12    C33 |  time s")
    for r in rows:
        e = r["err"]
        print(
            f" {r['image']:8s} {r['rule']:12s} {100 * r['voids']:6.2f} {r['disks']:6d} {r['bonds']:6d}"
            f" {r['cut']:5d} |"
            f"   {100 * e['C']:7.2f}    {pct(e['C11'])} {pct(e['C22'])} {pct(e['C12'])} {pct(e['C33'])} |"
            f" {r['seconds']:7.1f}"
        )
    intact_err = rows[0]["err"]["C"]
    for r in rows[1:]:
        ratio = r["err"]["C"] / intact_err
        verdict = "meets" if ratio <= 1.5 else "misses"
        print(f" {r['rule']}: cracked / intact error = {ratio:.2f} ({verdict} the issue's 1.5 x)")
    for r in rows:
        if r["image"] == "cracked":
            print(f" {r['rule']}: C_dem (GPa) = {np.round(r['C_dem'] / 1e9, 2).tolist()}")
    print(f" FFT cracked (GPa) = {np.round(rows[-1]['C_ff'] / 1e9, 2).tolist()}")


if __name__ == "__main__":
    main()
