"""Void layers at and past percolation (issue 22): the solid's span, the FFT, the mean-field schemes
and the DEM on layered images whose void layers cut the solid across.

    PYTHONPATH=. python benchmarks/bench_void_layers.py --fft-only            # span, FFT, mean field
    PYTHONPATH=. python benchmarks/bench_void_layers.py --rules centroid void_cut --particles 4000

Images (:func:`layer_image`): 128 x 128 px of a 10 mm x 10 mm sample; a matrix (gray 200,
K = 40, G = 24 GPa) with stiff layers (255, K = 200, G = 120 GPa, 3-12 px thick) and void layers
(0, 1-8 px thick), four of each per 128 px across (fewer on the inclined images, whose period
across is shorter), in a seeded random order and spacing, every layer exactly periodic along
the winding ``(cx, cy)`` in cells: ``(1, 0)`` horizontal, ``(0, 1)`` vertical, ``(1, 1)``
(45 deg) and ``(2, 1)`` (26.6 deg). The void layers cut the solid into slabs along the
winding, so the solid spans the sample only along it
(:func:`toolkit.image.span_image.image_span`, rank 1).

Per image the table prints the span's reason line, then for the FFT reference (solved as the
pipeline does, :func:`toolkit.pipeline.stages.full_field` at :func:`~toolkit.fullfield.solver.reference_tol`)
and each mean-field scheme of :func:`~toolkit.meanfield.analytic.analytic_estimates` (shapes from
the image) the tensor in the span's frame (:meth:`toolkit.span.Span.frame`): the stiffness along
the layers, the ratios across / along, shear / along and the largest coupling / along, and the
FFT's iterations and time. The exact laminate (layers of the pixel fractions, a void layer among
them) is ``C_along = sum_i f_i 4 k_i mu_i / (k_i + mu_i)`` (each layer in uniaxial stress across:
``sigma_nn = 0`` at the free void faces, the 2D plane-strain modulus ``E' = 4 k mu / (k + mu)``)
with every other entry 0; the FFT is exact on it for the aligned windings and first order in the
pixel size at the staircase interfaces of the inclined ones.

Without ``--fft-only`` each image is also run end to end by
:func:`toolkit.pipeline.run.run_case` (packing, calibration, static DEM, FFT reference) under each
``[model] bond_rule`` of ``--rules``. The issue's done line for the DEM: C along the layers within
10 % of the FFT, across and shear below 2 % of it.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

SIDE = 128
LENGTH = 0.01
MATRIX, LAYER, VOID = 200, 255, 0  # gray values
WINDINGS = {"x": (1, 0), "y": (0, 1), "d45": (1, 1), "d27": (2, 1)}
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
sizing = "{sizing}"

[phases.matrix]
K = 40e9
G = 24e9
value = {matrix}

[phases.layers]
K = 200e9
G = 120e9
value = {layer}

[phases.voids]
void = true
value = {void}
"""


def layer_image(
    side: int = SIDE,
    winding: tuple[int, int] = (1, 0),
    thicknesses: tuple[int, int] = (1, 8),
    *,
    stiff: tuple[int, int] = (3, 12),
    count: int | None = None,
    seed: int = 0,
) -> np.ndarray:
    """Gray image of layers exactly periodic along ``winding``: 200 matrix, 255 stiff, 0 void.

    Parameters
    ----------
    side : int
        Image side, px (square image of a square sample).
    winding : (int, int)
        Direction of the layers, cells ``(cx, cy)`` (x right, y up), coprime: each layer closes on
        itself after ``cx`` cells in x and ``cy`` in y.
    thicknesses : (int, int)
        Range of the void layers' thickness, px across the layers (inclusive, uniform integers).
    stiff : (int, int)
        Range of the stiff layers' thickness, px.
    count : int, optional
        Number of void layers and of stiff layers (each); default ``round(4 / |w|)``, at least 1:
        four of each per 128 px across on the horizontal image, the same share of an inclined
        image, whose period across is ``side / |w|`` px.
    seed : int
        Seeds the thicknesses, the order, the matrix gaps and the offset.

    Returns
    -------
    (side, side) ndarray of uint8

    Notes
    -----
    Pixel ``(i, j)`` (row i from the top) sits on level ``s = (cx i + cy j) mod side``: a level set
    is one digital line winding ``(cx, cy)`` (moving ``cx`` columns right and ``cy`` rows up keeps
    s), so any layer made of whole levels is periodic along the winding. One level is
    ``1 / |w|`` px thick across (``|w| = hypot(cx, cy)``); a layer of t px takes ``round(t |w|)``
    levels. Every layer and gap takes at least ``cx + cy`` levels, a *standard* digital line
    (edge-connected along itself): an edge step changes s by ``+-cx`` (a row) or ``+-cy`` (a
    column), so ``max(cx, cy)`` levels (a naive line) already cut the solid, but its pixels touch
    only at corners, and :mod:`toolkit.image.shapes` (edge neighbours for every phase) reads such a
    void layer as a row of one-pixel islands, which sends ``sc_shapes`` to 0 (void islands in
    slabs). A 1 px layer takes 2 levels at (1, 1) (1.41 px), 3 at (2, 1) (1.34 px).
    """
    cx, cy = (int(v) for v in winding)
    if math.gcd(cx, cy) != 1 or cx < 0 or cy < 0:
        raise ValueError(f"winding {winding} must be two coprime non-negative integers")
    rng = np.random.default_rng(seed)
    per_px = math.hypot(cx, cy)
    least = cx + cy
    if count is None:
        count = max(1, round(4 / per_px))
    layers = [
        (VOID, max(least, round(int(t) * per_px)))
        for t in rng.integers(thicknesses[0], thicknesses[1] + 1, count)
    ]
    layers += [(LAYER, max(1, round(int(t) * per_px))) for t in rng.integers(stiff[0], stiff[1] + 1, count)]
    order = rng.permutation(len(layers))
    used = sum(n for _, n in layers)
    spare = side - used - len(layers) * least  # every gap at least `least` levels of matrix
    if spare < 0:
        raise ValueError(f"{len(layers)} layers of {used} levels do not fit in {side} levels")
    cuts = np.sort(rng.integers(0, spare + 1, len(layers) - 1))
    gaps = np.diff(np.concatenate([[0], cuts, [spare]])) + least
    level = np.full(side, MATRIX, np.uint8)
    s = 0
    for idx, gap in zip(order, gaps, strict=True):
        value, n = layers[idx]
        level[s : s + n] = value
        s += n + int(gap)
    level = np.roll(level, int(rng.integers(side)))  # a layer may cross the levels' wrap
    i, j = np.mgrid[0:side, 0:side]
    return level[(cx * i + cy * j) % side]


def write_case(
    folder: Path,
    img: np.ndarray,
    name: str,
    rule: str = "separated",
    n: int = 4000,
    seed: int = 1,
    sizing: str = "uniform",
):
    """``folder/case.toml`` beside ``folder/image.png`` -> the parsed case."""
    from PIL import Image

    from toolkit.inputs.case import parse_case

    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(folder / "image.png")
    text = CASE.format(
        name=name,
        rule=rule,
        L=LENGTH,
        image="image.png",
        n=n,
        seed=seed,
        sizing=sizing,
        matrix=MATRIX,
        layer=LAYER,
        void=VOID,
    )
    (folder / "case.toml").write_text(text)
    return parse_case(text, path=folder / "case.toml")


def laminate_along(case, pmap) -> float:
    """The exact laminate's stiffness along the layers, Pa: ``sum f_i 4 k_i mu_i / (k_i + mu_i)``."""
    bulk, shear = case.moduli_2d()
    total = 0.0
    for name, k, mu in zip(case.phase_names, bulk, shear, strict=True):
        if k + mu > 0:
            total += pmap.fractions[name] * 4 * k * mu / (k + mu)
    return total


def fft_and_meanfield(case, pmap) -> dict:
    """The span, the pipeline's FFT reference and every analytic scheme, in the span's frame."""
    from toolkit.image.shapes import phase_shapes
    from toolkit.image.span_image import image_span
    from toolkit.meanfield.analytic import analytic_estimates
    from toolkit.pipeline import stages

    span = image_span(pmap, [p.name for p in case.phases if p.void])
    t0 = time.perf_counter()
    ff = stages.full_field(case, pmap, comm=None, t_all=t0)
    seconds = time.perf_counter() - t0
    names = case.phase_names
    bulk, shear = case.moduli_2d()
    est = analytic_estimates(
        names,
        [pmap.fractions[n] for n in names],
        bulk,
        shear,
        plane=case.plane,
        matrix="matrix",
        shapes=phase_shapes(pmap),
    )
    tensors = {"fft": np.asarray(ff.C), **{k: np.asarray(v) for k, v in est.schemes.items()}}
    return {
        "span": span,
        "iterations": dict(ff.iterations),
        "seconds": seconds,
        "laminate": laminate_along(case, pmap),
        "fractions": {n: pmap.fractions[n] for n in names},
        "tensors": tensors,
        "frames": {k: span.frame(C) for k, C in tensors.items()},
    }


def dem(case, work: Path, cache: Path) -> dict:
    """The case end to end (packing, calibration, static DEM, FFT): the DEM tensor and its cost."""
    from toolkit.pipeline.run import run_case

    t0 = time.perf_counter()
    result = run_case(case, cache=cache, run_dir=work / "run", overwrite=True)
    return {
        "C_dem": np.asarray(result.dem.C_sym),
        "C_ff": np.asarray(result.fullfield.to_dict()["C"]),
        "disks": result.packing.n,
        "bonds": result.packing.n_bonds,
        "cut": result.tag_report.bonds_cut,
        "network": result.tag_report.span,
        "seconds": time.perf_counter() - t0,
    }


def _ratios(fr: dict) -> str:
    a = fr["along"]
    if a == 0:
        return "   along = 0"
    return f"{a / 1e9:8.2f} {fr['across'] / a:+10.2e} {fr['shear'] / a:+10.2e} {fr['coupling'] / a:10.2e}"


def main() -> None:
    from toolkit.inputs.case import BOND_RULES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windings", nargs="+", default=list(WINDINGS), choices=list(WINDINGS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--fft-only", action="store_true", help="the span, FFT and mean field, no DEM")
    ap.add_argument("--rules", nargs="+", default=["separated", "centroid"], choices=list(BOND_RULES))
    ap.add_argument("--particles", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=1, help="packing seed")
    ap.add_argument("--sizing", choices=("uniform", "adaptive"), default="uniform", help="[packing] sizing")
    ap.add_argument("--cache", type=Path, default=None)
    args = ap.parse_args()
    from toolkit.pipeline.preflight import case_phase_map

    with tempfile.TemporaryDirectory(prefix="bench_void_layers_") as tmp:
        work = Path(tmp)
        cache = args.cache or work / "cache"
        for key in args.windings:
            for image_seed in args.seeds:
                img = layer_image(winding=WINDINGS[key], seed=image_seed)
                name = f"layers {key} seed {image_seed}"
                folder = work / f"{key}_{image_seed}"
                case = write_case(folder, img, name, args.rules[0], args.particles, args.seed)
                pmap = case_phase_map(case)
                r = fft_and_meanfield(case, pmap)
                span, fr = r["span"], r["frames"]
                fracs = ", ".join(f"{n} {100 * f:.1f} %" for n, f in r["fractions"].items())
                print(f"\n{name}: {fracs}")
                print(f"  span: rank {span.rank}, {span.reason()}")
                its = "/".join(str(r["iterations"][c]) for c in ("exx", "eyy", "gxy"))
                lam = r["laminate"]
                dev = fr["fft"]["along"] / lam - 1
                along = fr["fft"]["along"]
                print(
                    f"  FFT {its} iterations (exx/eyy/gxy), {r['seconds']:.1f} s; along {along / 1e9:.2f}"
                    f" GPa, exact laminate {lam / 1e9:.2f} GPa ({100 * dev:+.2f} %)"
                )
                print("  scheme              along GPa  across/al   shear/al  coupl/al")
                for scheme, f in fr.items():
                    print(f"  {scheme:18s} {_ratios(f)}")
                if args.fft_only:
                    continue
                for rule in args.rules:
                    sub = folder / rule
                    case_r = write_case(sub, img, name, rule, args.particles, args.seed, args.sizing)
                    d = dem(case_r, sub, cache)
                    fd, ff = span.frame(d["C_dem"]), span.frame(d["C_ff"])
                    along = fd["along"] / ff["along"] - 1
                    across, shear = fd["across"] / ff["along"], fd["shear"] / ff["along"]
                    ok = abs(along) <= 0.10 and abs(across) < 0.02 and abs(shear) < 0.02
                    print(
                        f"  DEM {rule:9s} {d['disks']} disks, {d['bonds']} bonds ({d['cut']} cut), "
                        f"{d['seconds']:.0f} s: along {100 * along:+.1f} % of the FFT, across "
                        f"{100 * across:+.2f} %, shear {100 * shear:+.2f} % of its along "
                        f"({'meets' if ok else 'misses'} the done line); network rank {d['network'].rank}"
                    )


if __name__ == "__main__":
    main()
