"""The FFT reference at and past the percolation of the solid (issue 22): void layers along any
periodic winding, bridges at the threshold, islands. Never NaN, never a hang (iterations far
below the limit), and the stiffness the solid's span forbids is 0: across the layers, in shear
and in coupling, in the span's frame (:meth:`toolkit.span.Span.frame`), at the pipeline's
tolerance (:func:`toolkit.fullfield.solver.reference_tol`, 1e-5 for these moduli).

Moduli: a matrix K = 40, G = 24 GPa and stiff layers K = 200, G = 120 GPa (plane strain), voids.
"""

from __future__ import annotations

import numpy as np
import pytest

from toolkit import elastic
from toolkit.fullfield.solver import reference_tol, solve_effective
from toolkit.image.phase_map import PhaseMap
from toolkit.image.span_image import image_span

K = [elastic.to_2d(40e9, 24e9, "strain")[0], elastic.to_2d(200e9, 120e9, "strain")[0], 0.0]
MU = [24e9, 120e9, 0.0]
TOL = reference_tol(K, MU)
NAMES = ("matrix", "stiff", "voids")


def layers(n, winding, pattern) -> np.ndarray:
    """Pixel (i, j) takes ``pattern[(cx i + cy j) mod n]``: layers exactly periodic along
    ``winding = (cx, cy)`` cells (x right, y up)."""
    cx, cy = winding
    i, j = np.mgrid[0:n, 0:n]
    return np.asarray(pattern, np.int32)[(cx * i + cy * j) % n]


def solve(labels):
    pm = PhaseMap(labels, NAMES, (1e-2, 1e-2))
    r = solve_effective(labels, K, MU, pixel_size=pm.pixel_size, tol=TOL)
    assert np.isfinite(r.C).all()
    assert max(r.iterations.values()) <= 100  # of DEFAULT_MAXITER = 20,000
    return image_span(pm, ["voids"]), r


# 48 levels: two void layers, of 3 levels (a standard digital line: edge-joined along itself)
# and of 2 (at (2, 1) a naive line: corner-joined, yet it cuts the edge-connected solid), and a
# stiff layer
PATTERN = [0] * 7 + [2] * 3 + [0] * 9 + [1] * 8 + [0] * 9 + [2] * 2 + [0] * 10


@pytest.mark.parametrize("winding", [(1, 0), (0, 1), (1, 1), (2, 1)])
def test_void_layers_along_any_winding_carry_only_the_stretch_along_them(winding):
    span, r = solve(layers(48, winding, PATTERN))
    assert span.rank == 1 and span.direction == winding
    fr = span.frame(r.C)
    assert fr["along"] > 50e9
    assert max(abs(fr["across"]), abs(fr["shear"]), fr["coupling"]) <= 1e-8 * fr["along"]
    if winding in ((1, 0), (0, 1)):  # aligned with the grid: the exact laminate
        f = np.bincount(np.asarray(PATTERN), minlength=3) / len(PATTERN)
        along = sum(f[p] * 4 * K[p] * MU[p] / (K[p] + MU[p]) for p in range(2))
        assert fr["along"] == pytest.approx(along, rel=1e-9)


def test_a_one_pixel_bridge_at_the_threshold_spans_and_a_corner_bridge_does_not():
    lab = np.zeros((48, 48), np.int32)
    lab[20] = 2
    edge = lab.copy()
    edge[20, 7] = 0  # one solid pixel joins the rows above and below by its edges
    span, r = solve(edge)
    assert span.rank == 2 and r.C[1, 1] > 1e-3 * r.C[0, 0] and r.C[2, 2] > 0
    corner = np.zeros((48, 48), np.int32)
    corner[20:22] = 2
    corner[20, 7] = corner[21, 8] = 0  # two solid pixels that touch only at a corner
    span, r = solve(corner)
    assert span.rank == 1 and span.direction == (1, 0)
    fr = span.frame(r.C)
    assert max(abs(fr["across"]), abs(fr["shear"]), fr["coupling"]) <= 1e-8 * fr["along"]


def test_solid_islands_carry_nothing():
    i, j = np.mgrid[0:48, 0:48]
    lab = np.full((48, 48), 2, np.int32)
    lab[((i % 12) < 7) & ((j % 16) < 9)] = 0  # matrix blocks in a void network
    lab[((i % 12) < 3) & ((j % 16) < 3)] = 1
    span, r = solve(lab)
    assert span.rank == 0
    assert np.abs(r.C).max() <= 1e-8 * K[0]
