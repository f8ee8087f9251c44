"""Every analytic scheme at and past the percolation of voids (issue 22): finite, never NaN,
never an exception, and zero where the scheme itself says so.

Two families of periodic images, with their shapes measured from the image as the pipeline does
(:func:`toolkit.image.shapes.phase_shapes`):

- void layers along a winding (1, 0), (0, 1), (1, 1), (2, 1) between matrix and stiff layers:
  the solid spans only along the layers (:func:`toolkit.image.span_image.image_span`). Every
  phase is then a layer family, and both shape schemes are the exact laminate: along the layers
  ``sum f E'`` (``E' = 4 k mu / (k + mu)``, uniaxial stress across), zero across, in shear and in
  coupling (to 1e-9 of it: the regularisation of P is 1e-12). The circle schemes see circles and
  give their isotropic values (what they predict for circles; not zero);
- round pores, 10 to 90 %: the self-consistent schemes (pscm, sc_shapes) are zero past their
  threshold (1/3 for circular holes in the PSCM), the matrix-based ones (Mori-Tanaka,
  differential, GSC) stay positive (a coated hole keeps a ring of matrix).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from toolkit import elastic
from toolkit.image.phase_map import PhaseMap
from toolkit.image.shapes import phase_shapes
from toolkit.image.span_image import image_span
from toolkit.meanfield import gsc
from toolkit.meanfield.analytic import SCHEMES, analytic_estimates

NAMES = ("matrix", "stiff", "voids")
K = [elastic.to_2d(40e9, 24e9, "strain")[0], elastic.to_2d(200e9, 120e9, "strain")[0], 0.0]
MU = [24e9, 120e9, 0.0]


def layers(n, winding, pattern) -> np.ndarray:
    """Labels of layers along ``winding`` (cells, x right, y up): pixel (i, j) takes
    ``pattern[(cx i + cy j) mod n]``; each level is a digital line of that winding."""
    cx, cy = winding
    i, j = np.mgrid[0:n, 0:n]
    return np.asarray(pattern, np.int32)[(cx * i + cy * j) % n]


def pores(n, porosity, radius, seed) -> np.ndarray:
    """Random overlapping round pores (periodic) until ``porosity`` is reached: True = pore."""
    rng = np.random.default_rng(seed)
    i, j = np.mgrid[0:n, 0:n] + 0.5
    void = np.zeros((n, n), bool)
    while void.mean() < porosity:
        ci, cj = rng.uniform(0, n, 2)
        di, dj = (i - ci + n / 2) % n - n / 2, (j - cj + n / 2) % n - n / 2
        void |= di * di + dj * dj <= radius * radius
    return void


def estimates(pm, bulk, shear):
    f = [pm.fractions[n] for n in pm.names]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning (divide, invalid) on the way
        return analytic_estimates(
            pm.names, f, bulk, shear, plane="strain", matrix="matrix", shapes=phase_shapes(pm)
        )


def check_finite(est):
    for name in SCHEMES:
        C = est.schemes[name]
        assert np.isfinite(C).all(), name
        assert np.allclose(C, C.T, rtol=0, atol=1e-12 * max(np.abs(C).max(), 1.0)), name
        assert np.linalg.eigvalsh(C).min() >= -1e-9 * max(np.abs(C).max(), 1.0), name


# pattern: 40 levels, two void layers of 3 levels (a standard digital line even at (2, 1)),
# one stiff layer; 40 levels on a 40 x 40 image
PATTERN = [0] * 6 + [2] * 3 + [0] * 8 + [1] * 7 + [0] * 5 + [2] * 3 + [0] * 8


@pytest.mark.parametrize("winding", [(1, 0), (0, 1), (1, 1), (2, 1)])
def test_void_layers_shape_schemes_are_the_exact_laminate_with_zeros_across(winding):
    pm = PhaseMap(layers(40, winding, PATTERN), NAMES, (1e-2, 1e-2))
    span = image_span(pm, ["voids"])
    assert span.rank == 1 and span.direction == winding
    est = estimates(pm, K, MU)
    check_finite(est)
    f = np.array([pm.fractions[n] for n in NAMES])
    along = float(np.sum(f[:2] * 4 * np.array(K[:2]) * MU[:2] / (np.array(K[:2]) + MU[:2])))
    for name in ("sc_shapes", "mori_tanaka_shapes"):
        fr = span.frame(est.schemes[name])
        assert fr["along"] == pytest.approx(along, rel=1e-9), name
        assert max(abs(fr["across"]), abs(fr["shear"]), fr["coupling"]) <= 1e-9 * along, name
    for name in ("pscm", "mori_tanaka", "differential", "gsc"):  # circles: isotropic, not zero
        k, mu = elastic.isotropic_projection(est.schemes[name])
        assert k > 0 and mu >= 0, name


@pytest.mark.parametrize("porosity", [0.1, 0.3, 0.5, 0.7, 0.9])
def test_round_pores_10_to_90_percent_finite_and_zero_past_the_self_consistent_threshold(porosity):
    void = pores(48, porosity, 4.0, seed=3)
    pm = PhaseMap(void.astype(np.int32), ("matrix", "pores"), (1e-2, 1e-2))
    est = estimates(pm, K[::2], MU[::2])
    check_finite(est)
    phi = pm.fractions["pores"]
    if phi >= 1 / 3:  # the PSCM's threshold of circular holes: mu* = 0, and k* = Reuss = 0
        assert not est.schemes["pscm"].any()
    else:
        assert est.schemes["pscm"][2, 2] > 0
    if phi >= 0.5:  # measured: sc_shapes is 0 from 50 % on (its threshold depends on the shapes)
        assert not est.schemes["sc_shapes"].any()
    for name in ("mori_tanaka", "mori_tanaka_shapes", "differential", "gsc"):
        assert est.schemes[name][0, 0] > 0 and est.schemes[name][2, 2] > 0, name


def test_gsc_shear_is_never_negative_as_the_matrix_vanishes():
    """The Christensen-Lo constant term is (1 - c)^4 for a hole, computed as a difference of
    (1 - c)^2 terms: at c = 1 - 1e-6 round-off made it negative and mu = -2e-7 Pa."""
    for e in range(1, 13):
        c = 1 - 10.0**-e
        k, mu = gsc.generalized_self_consistent([1 - c, c], K[::2], MU[::2], matrix=0)
        assert np.isfinite([k, mu]).all() and k > 0 and mu >= 0, e


def test_a_corner_joined_void_line_is_a_void_layer_to_the_shape_schemes_with_void_shapes():
    """A one-pixel void line at 45 degrees cuts the solid (span rank 1), but with edge neighbours
    for every phase its pixels are islands and the shape schemes keep ~75 GPa across it; with
    the voids labelled by corners too (``phase_shapes(..., void=)``, the dual of the solid's
    edges) it is a layer and both schemes give the laminate, 0 across."""
    n = 48
    i, j = np.mgrid[0:n, 0:n]
    lab = np.zeros((n, n), np.int32)
    lab[(i + j) % n == 0] = 2
    lab[np.isin((i + j) % n, range(10, 16))] = 1
    pm = PhaseMap(lab, NAMES, (1e-2, 1e-2))
    span = image_span(pm, ["voids"])
    assert span.rank == 1 and span.direction == (1, 1)
    f = [pm.fractions[n] for n in NAMES]
    plain = analytic_estimates(NAMES, f, K, MU, plane="strain", matrix="matrix", shapes=phase_shapes(pm))
    assert span.frame(plain.schemes["sc_shapes"])["across"] > 50e9
    dual = analytic_estimates(
        NAMES, f, K, MU, plane="strain", matrix="matrix", shapes=phase_shapes(pm, void=["voids"])
    )
    along = float(np.sum(np.array(f[:2]) * 4 * np.array(K[:2]) * MU[:2] / (np.array(K[:2]) + MU[:2])))
    for name in ("sc_shapes", "mori_tanaka_shapes"):
        fr = span.frame(dual.schemes[name])
        assert fr["along"] == pytest.approx(along, rel=1e-9)
        assert max(abs(fr["across"]), abs(fr["shear"]), fr["coupling"]) <= 1e-9 * along
