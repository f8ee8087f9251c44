"""Fractional ("fibre bundle") bonds on thin cracks (issue 22): an experiment on the static operator.

    PYTHONPATH=. python benchmarks/exp_fractional_bonds.py                      # 4,000 disks, crack seed 7
    PYTHONPATH=. python benchmarks/exp_fractional_bonds.py --particles 16000 --crack-seeds 7
    PYTHONPATH=. python benchmarks/exp_fractional_bonds.py --case examples/oil_shale/case.toml

Measures the DEM's error against the FFT tensor on the thin-crack image of
``benchmarks/bench_bond_cut.py`` (128 x 128 px, 10 mm, 30 GPa matrix, 12 void cracks of half-width
0.6 px) under the binary bond rules (``centroid``, ``void_cut``, ``separated``) and under
fractional rules, against the uncracked image at the same N (the issue's target: cracked error
<= 1.5 x intact). With ``--case`` the same rules on a case's own image (no intact reference).

A fractional rule treats a bond as a bundle of F parallel fibres spread uniformly across a width
w (fibre f at offset w ((f + 1/2) / F - 1/2) perpendicular to the bond, each the centre-to-centre
minimum-image segment shifted by it). A fibre is cut if its path meets a void pixel
(``hit``: :func:`toolkit.image.phase_map.segments_hit` at ``--step`` pixels) or if the void
separates its two ends (``sep``: :func:`toolkit.image.phase_map.segments_separated`, margin 1).
The bond's Kr, Ks, Kb (``all``) or Kr, Ks only (``rs``) are multiplied by the intact fraction of
its fibres; a bond with none left is removed before tagging (which then removes disconnected
clusters as usual). Widths: ``dmin`` the smaller disk's diameter, ``rsum`` r_i + r_j, ``cal``
2 r_mean of the packing (the parallel bond the calibration's Kb / (Kr r_mean^2) = 1/3 assumes,
:data:`toolkit.calibration.fit.KB_RATIO`; the toolkit's coefficients define no bond radius).

What is and is not the pipeline: the packing (packing cache, LAMMPS if not cached), the
calibration (:func:`toolkit.calibration.fit.calibrate_packing` on the bonded packing), the tagging
(:func:`toolkit.tagging.tag_packing`) and the FFT reference are the pipeline's own calls; the DEM
tensor is :func:`toolkit.dem.operator.static_tensor` of the tagged packing with per-bond k
scaled (operator rebuilt from its blocks), not a LAMMPS run: LAMMPS has one stiffness per bond
type, and the static operator is what it verifies to ~1e-7. The binary rules' rows check this
path against ``bench_bond_cut.py``'s figures. No production code is changed.

``--split`` adds, per variant, ``on_sep`` (the fibre fractions only on the bonds that binary
``separated`` cuts, i.e. the bonds the crack really crosses; every other bond whole) and ``sep0``
(those bonds cut, the fibre fractions on the rest: bonds that run beside a crack or clip it).

Measured on 2026-12-21 (issue 22): no variant meets cracked <= 1.5 x intact at 4,000, 16,000 or
64,000 disks; at 64,000 every fibre rule is worse than ``void_cut``/``separated`` (1.6 against
0.6 %), because a bond across a crack that keeps one fibre of eight still bridges it; on the
oil-shale example the fibre rules raise the error of C from 11.2 to 12.5-13.8 %.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.bench_bond_cut import CASE, LENGTH, PORES, crack_image
from toolkit.calibration.fit import calibrate_packing
from toolkit.dem import operator as op
from toolkit.dem.network import block_matrix, bond_stiffness_matrices
from toolkit.fullfield.solver import fullfield_phase_map, reference_tol
from toolkit.image.phase_map import segments_hit, segments_separated
from toolkit.inputs.case import load_case, parse_case
from toolkit.pipeline.outputs import tensor_error
from toolkit.pipeline.preflight import case_phase_map
from toolkit.pipeline.stages import calibration_packing
from toolkit.tagging import separated_bonds, tag_packing

BINARY = ("centroid", "void_cut", "separated")
WIDTHS = ("dmin", "rsum", "cal")
TESTS = ("hit", "sep")
SCALES = ("all", "rs")


def segments(p) -> tuple[np.ndarray, np.ndarray]:
    """First end (m from the box corner) and minimum-image vector to the second end of every bond."""
    b = p.bonds
    near = np.column_stack([p.x[b[:, 0]] - p.box[0], p.y[b[:, 0]] - p.box[2]])
    d = np.column_stack([p.x[b[:, 1]] - p.x[b[:, 0]], p.y[b[:, 1]] - p.y[b[:, 0]]])
    lx, ly = p.lengths
    d[:, 0] -= lx * np.round(d[:, 0] / lx)
    d[:, 1] -= ly * np.round(d[:, 1] / ly)
    return near, d


def bond_width(p, name: str) -> np.ndarray:
    r = p.radius[p.bonds]
    if name == "dmin":
        return 2 * r.min(axis=1)
    if name == "rsum":
        return r.sum(axis=1)
    return np.full(len(r), 2 * p.radius.mean())


def intact_fraction(p, pmap, void_idx, width: np.ndarray, test: str, fibres: int, step: float) -> np.ndarray:
    """Fraction of each bond's ``fibres`` fibres that the void leaves intact (module notes)."""
    near, d = segments(p)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None]
    intact = np.zeros(len(d))
    for f in range(fibres):
        s = width * ((f + 0.5) / fibres - 0.5)
        start = near + s[:, None] * normal
        if test == "hit":
            cut = segments_hit(pmap, start[:, 0], start[:, 1], d[:, 0], d[:, 1], void_idx, step=step)
        else:
            cut = segments_separated(pmap, start[:, 0], start[:, 1], d[:, 0], d[:, 1], void_idx, step=step)
        intact += ~cut
    return intact / fibres


def scaled_tensor(tagged, coefficients, scale: np.ndarray | None, which: str = "all") -> np.ndarray:
    """C of ``tagged`` by the static operator, every bond's k times ``scale`` (Kr, Ks, Kb or Kr, Ks)."""
    o = op.assemble(tagged, coefficients)
    if scale is not None:
        factor = np.repeat(scale[:, None], 3, axis=1)
        if which == "rs":
            factor[:, 2] = 1.0
        k = o.k * factor
        H = bond_stiffness_matrices(o.d, k)
        o = replace(o, K=block_matrix(H, o.i, o.j, o.slots), blocks=H, k=k)
    return op.static_tensor(o)


def tagged_scale(bonded, tagged, frac: np.ndarray) -> np.ndarray:
    """``frac`` (per bond of ``bonded``) of each bond of ``tagged`` (disks matched by position)."""
    where = {(x, y): k for k, (x, y) in enumerate(zip(bonded.x, bonded.y, strict=True))}
    ids = np.array([where[(x, y)] for x, y in zip(tagged.x, tagged.y, strict=True)])
    n = bonded.n
    table = dict(zip((bonded.bonds[:, 0] * n + bonded.bonds[:, 1]).tolist(), frac.tolist(), strict=True))
    i, j = ids[tagged.bonds[:, 0]], ids[tagged.bonds[:, 1]]
    return np.array([table[a * n + b] for a, b in zip(np.minimum(i, j), np.maximum(i, j), strict=True)])


class Setup:
    """A case's phase map, bonded packing, calibrated coefficients and FFT tensor."""

    def __init__(self, case, cache: Path):
        self.case = case
        self.pmap = case_phase_map(case, require_solid=True)
        self.bonded, _ = calibration_packing(case, cache=cache)
        self.voids = [p.name for p in case.phases if p.void]
        self.void_idx = [self.pmap.names.index(v) for v in self.voids]
        bulk, shear = case.moduli_2d()
        cal = calibrate_packing(
            self.bonded, case.phase_names, bulk, shear, plane=case.plane, voids=self.voids
        )
        self.coefficients = cal.coefficients()
        self.C_ff = fullfield_phase_map(self.pmap, bulk, shear, tol=reference_tol(bulk, shear)).C

    def binary(self, rule: str) -> dict:
        tagged, report = tag_packing(self.bonded, self.pmap, self.voids, bond_rule=rule)
        C = scaled_tensor(tagged, self.coefficients, None)
        return {"rule": rule, "bonds": tagged.n_bonds, "cut": report.bonds_cut, "partial": 0, "C": C}

    def fractional(
        self, width: str, test: str, which: str, fibres: int, step: float, split: str = ""
    ) -> dict:
        """The fibre rule; ``split``: ``"on_sep"`` fibre fractions only on the bonds the binary
        ``separated`` cuts (every other bond whole), ``"sep0"`` those bonds cut, the rest fractional."""
        frac = intact_fraction(
            self.bonded, self.pmap, self.void_idx, bond_width(self.bonded, width), test, fibres, step
        )
        if split:
            sep = separated_bonds(self.bonded, self.pmap, self.void_idx)
            frac = np.where(sep, frac, 1.0) if split == "on_sep" else np.where(sep, 0.0, frac)
        pre = replace(self.bonded, bonds=self.bonded.bonds[frac > 0])
        tagged, _ = tag_packing(pre, self.pmap, self.voids, bond_rule="centroid")
        scale = tagged_scale(pre, tagged, frac[frac > 0])
        C = scaled_tensor(tagged, self.coefficients, scale, which)
        solid = ~np.isin(self._phase(), self.void_idx)
        both = solid[self.bonded.bonds].all(axis=1)
        return {
            "rule": f"F{fibres} {width} {test} {which}" + (f" {split}" if split else ""),
            "bonds": tagged.n_bonds,
            "cut": int(((frac == 0) & both).sum()),
            "partial": int(((frac > 0) & (frac < 1) & both).sum()),
            "C": C,
        }

    def _phase(self) -> np.ndarray:
        from toolkit.image.phase_map import phase_at

        p = self.bonded
        return np.asarray(phase_at(self.pmap, p.x - p.box[0], p.y - p.box[2]))


def crack_case(img: np.ndarray, n: int, seed: int, folder: Path):
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(folder / "image.png")
    pores = PORES if (img == 0).any() else ""
    text = CASE.format(name="exp", rule="centroid", L=LENGTH, image="image.png", n=n, seed=seed, pores=pores)
    (folder / "case.toml").write_text(text)
    return parse_case(text, path=folder / "case.toml")


def pct(v) -> str:
    return "   n/a" if v is None else f"{100 * v:+6.2f}"


def table(title: str, rows: list[dict], C_ff, intact: float | None) -> None:
    print(f"\n{title}; DEM (static operator) vs FFT, %")
    print(f" {'rule':22s}  bonds   cut  part | ||dC||/||C||    C11     C22     C12     C33 | / intact")
    for r in rows:
        e = tensor_error(0.5 * (r["C"] + r["C"].T), C_ff)
        ratio = "" if intact is None else f"{e['C'] / intact:6.2f}"
        print(
            f" {r['rule']:22s} {r['bonds']:6d} {r['cut']:5d} {r['partial']:5d} |    {100 * e['C']:7.2f}"
            f"   {pct(e['C11'])}  {pct(e['C22'])}  {pct(e['C12'])}  {pct(e['C33'])} | {ratio}",
            flush=True,
        )


def variants(args) -> list[tuple[str, str, str]]:
    out = []
    for w in args.widths.split(","):
        for t in args.tests.split(","):
            for s in args.scales.split(","):
                out.append((w, t, s))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", type=Path, help="a case's own image instead of the crack images")
    ap.add_argument("--particles", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=1, help="packing seed (crack images)")
    ap.add_argument("--crack-seeds", default="7")
    ap.add_argument("--fibres", type=int, default=8)
    ap.add_argument("--step", type=float, default=0.125, help="fibre sample spacing, pixels")
    ap.add_argument("--widths", default=",".join(WIDTHS))
    ap.add_argument("--tests", default=",".join(TESTS))
    ap.add_argument("--scales", default=",".join(SCALES))
    ap.add_argument(
        "--split", action="store_true", help="also: fractions on separated bonds only / those bonds cut"
    )
    ap.add_argument("--cache", type=Path, default=None, help="packing cache (default the toolkit's)")
    args = ap.parse_args()
    from toolkit.cache import cache_dir

    cache = args.cache or cache_dir()
    t0 = time.perf_counter()

    def rows_of(s: Setup) -> list[dict]:
        step = args.step * min(s.pmap.pixel_size)
        rows = [s.binary(r) for r in BINARY]
        rows += [s.fractional(w, t, x, args.fibres, step) for w, t, x in variants(args)]
        if args.split:
            for w, t, x in variants(args):
                rows += [s.fractional(w, t, x, args.fibres, step, split) for split in ("on_sep", "sep0")]
        return rows

    if args.case is not None:
        s = Setup(load_case(args.case), cache)
        table(f"{args.case}, {s.bonded.n} disks", rows_of(s), s.C_ff, None)
        print(f" FFT C (GPa) = {np.round(s.C_ff / 1e9, 2).tolist()}; {time.perf_counter() - t0:.0f} s")
        return
    with tempfile.TemporaryDirectory(prefix="exp_fractional_") as tmp:
        cracked0 = crack_image(seed=7)
        intact = Setup(
            crack_case(np.full_like(cracked0, 200), args.particles, args.seed, Path(tmp) / "i"), cache
        )
        C0 = intact.binary("centroid")["C"]
        e0 = tensor_error(0.5 * (C0 + C0.T), intact.C_ff)
        print(
            f"\nN = {args.particles}, packing seed {args.seed}: intact error {100 * e0['C']:.2f} % "
            f"(C11 {pct(e0['C11'])} C22 {pct(e0['C22'])} C12 {pct(e0['C12'])} C33 {pct(e0['C33'])})"
        )
        for cs in (int(c) for c in args.crack_seeds.split(",")):
            s = Setup(
                crack_case(crack_image(seed=cs), args.particles, args.seed, Path(tmp) / f"c{cs}"), cache
            )
            soft = np.linalg.norm(s.C_ff - intact.C_ff) / np.linalg.norm(s.C_ff)
            title = f"N = {args.particles}, crack seed {cs} (FFT: the cracks change C by {100 * soft:.1f} %)"
            table(title, rows_of(s), s.C_ff, e0["C"])
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
