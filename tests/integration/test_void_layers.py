"""Void layers that cut the sample (issue 22), end to end: the zeros, the one-line reason, both solvers.

A 64 x 64 px image, 8 mm square, of a matrix (K 40, G 24 GPa) with two stiff layers (K 200, G 120
GPa) and two void layers, 1 and 3 px thick, spanning x: the solid does not span y. Physics: the
slabs between the void layers translate and rotate freely against each other, so only the
stretch along the layers is carried, C22 = C33 = C12 = 0, and C11 is the sum of the slabs'
uniaxial moduli (the FFT's, exact for layers on the grid). Run by the real pipeline at 2,000
disks (about 1.3 px a diameter) with the void_cut bond rule, so that the 1-px layer is cut where
the centroid rule would let bonds bridge it.

Tolerances: the zeros are structural (the network falls into slabs, the static solve pins each),
so C22, C33 and |C12| must be below 2 % of C11 (the issue's figure; the static solve gives ~1e-15,
damped dynamics stops on an absolute stress change of 1e-2 tol of the network's stress scale).
C11 against the FFT: within 20 %, the measured error of this resolution (thin slabs lose the bonds
to their removed neighbours, a dead layer of about a disk radius per face that shrinks with the
disk size: -16 % at 2 px a diameter, -9 % at 1 px, benchmarks/bench_void_layers.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from toolkit.image.text import write_text_image
from toolkit.inputs.case import load_case
from toolkit.pipeline.outputs import write_outputs
from toolkit.pipeline.run import run_case

pytestmark = [pytest.mark.lammps, pytest.mark.slow]

PIXELS = 64
PHASES = {"matrix": (1, 40e9, 24e9), "layer": (2, 200e9, 120e9)}
REASON_Y = "does not span the sample in y: C22 = C33 = C12 = 0, only C11 is carried"


def void_layer_labels() -> np.ndarray:
    """Rows (y down in the image): matrix, a 4-px stiff layer, a 1-px void, matrix, a 3-px stiff
    layer, a 3-px void, matrix; labels 0 void, 1 matrix, 2 layer."""
    rows = np.ones(PIXELS, np.int64)
    rows[8:12], rows[20], rows[40:43], rows[52:55] = 2, 0, 2, 0
    return np.repeat(rows[:, None], PIXELS, axis=1)


def run(folder: Path, labels: np.ndarray, cache: Path, solver=None):
    folder.mkdir(parents=True, exist_ok=True)
    write_text_image(folder / "image.txt", labels)
    lines = [
        'name = "void layers"',
        "[sample]",
        "size = [0.008, 0.008]",
        "[image]",
        'path = "image.txt"',
        "[model]",
        'plane = "strain"',
        'bond_rule = "void_cut"',
        "[packing]",
        "particles = 2000",
        "seed = 3",
        "[phases.gap]",
        "void = true",
        "value = 0",
    ]
    for name, (value, K, G) in PHASES.items():
        lines += [f"[phases.{name}]", f"K = {K}", f"G = {G}", f"value = {value}"]
    (folder / "case.toml").write_text("\n".join(lines) + "\n")
    case = load_case(folder / "case.toml")
    result = run_case(case, cache=cache, run_dir=folder / "run", overwrite=True, solver=solver)
    write_outputs(result, folder / "run")
    return result, json.loads((folder / "run" / "results.json").read_text())


@pytest.mark.parametrize("solver", ["static", "dynamics"])
def test_layers_across_y_carry_only_c11(tmp_path, solver):
    result, out = run(tmp_path / "case", void_layer_labels(), tmp_path / "cache", solver=solver)
    C = np.asarray(out["dem"]["C"])
    C_ff = np.asarray(out["fullfield"]["C"])
    assert out["dem"]["solver"] == solver
    assert max(C[1, 1], C[2, 2], abs(C[0, 1])) < 0.02 * C[0, 0]
    assert abs(C[0, 0] / C_ff[0, 0] - 1) < 0.20
    assert max(C_ff[1, 1], C_ff[2, 2], abs(C_ff[0, 1])) < 1e-6 * C_ff[0, 0]  # the FFT's exact zeros
    net, img = out["percolation"]["network"], out["percolation"]["image"]
    assert net["rank"] == 1 and net["direction"] == [1, 0] and not net["spans_y"]
    assert img["rank"] == 1 and img["direction"] == [1, 0]
    assert net["reason"] == "the bonded network " + REASON_Y and img["reason"] == "the solid " + REASON_Y
    report = (tmp_path / "case" / "run" / "report.md").read_text()
    assert (
        f"DEM network: the bonded network {REASON_Y}" in report and f"Image: the solid {REASON_Y}" in report
    )
    assert out["difference"]["dem_vs_fullfield"]["C22"] is None  # against an exact zero: no ratio, no NaN


def test_layers_across_x_carry_only_c22(tmp_path):
    """The same image turned by 90 degrees: the zeros move to C11, C33, C12."""
    _, out = run(tmp_path / "case", void_layer_labels().T.copy(), tmp_path / "cache")
    C = np.asarray(out["dem"]["C"])
    assert max(C[0, 0], C[2, 2], abs(C[0, 1])) < 0.02 * C[1, 1]
    assert out["percolation"]["network"]["direction"] == [0, 1]
    assert "does not span the sample in x" in out["percolation"]["network"]["reason"]
