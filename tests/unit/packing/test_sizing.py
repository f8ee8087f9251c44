"""The adaptive size field (toolkit.packing.sizing): closed forms, the count, the grading bound, the draw."""

from __future__ import annotations

import math

import numpy as np
import pytest

from toolkit.packing.sizing import SizeField, boundary_distance, size_field, stiffness_boundaries

STIFF, SOFT = 100e9, 5e9  # contrast (S - s) / (S + s) = 0.90


def _laminate(ny: int = 120, nx: int = 64, width: int = 20) -> np.ndarray:
    """Horizontal layers: rows [0, width) soft, [width, 3 width) stiff, repeating (period 3 width)."""
    rows = np.arange(ny) % (3 * width)
    return np.repeat((rows >= width).astype(np.int32)[:, None], nx, axis=1)


def _count(field: SizeField, fraction: float, s: float) -> float:
    """Disks the field holds: fraction / (pi c2) sum over pixels of 1 / h^2 (h in pixels)."""
    c2 = 4 * (1 + s + s * s) / (3 * (1 + s) ** 2)
    h = field.scale * field.params["h_mean"]
    return fraction / (math.pi * c2) * float(np.sum(h**-2.0))


def test_laminate_field_is_the_closed_form():
    """Layers: the boundary rows are at D = 0 and a row j rows deeper at D = j exactly (EDT of a
    straight edge), so h = min(range h_b, h_b + g j) row by row, to round-off."""
    labels = _laminate()
    g, rng = 0.25, 3.0
    f = size_field(labels, [SOFT, STIFF], 3000, fraction=0.85, size_ratio=1.66, grading=g, size_range=rng)
    h = f.scale * f.params["h_mean"]
    hb = f.params["h_b"]
    rows = np.arange(labels.shape[0]) % 60
    # boundary rows: 19|20 (soft|stiff) and 59|0 (stiff|soft); distance in rows to the nearest
    edges = np.array([0, 19, 20, 59])
    d = np.min(np.abs(rows[:, None] - edges[None, :]), axis=1)
    expected = np.minimum(rng * hb, hb + g * d)
    assert np.allclose(h, expected[:, None], rtol=1e-12, atol=0)
    assert f.params["h_max"] / f.params["h_min"] == pytest.approx(rng, rel=1e-12)


def test_field_holds_the_packings_disks():
    """h_b is solved so that the field holds exactly n disks at the insertion fraction (1e-9)."""
    labels = _laminate()
    for n in (500, 3000, 20000):
        f = size_field(labels, [SOFT, STIFF], n, fraction=0.85, size_ratio=1.66)
        assert _count(f, 0.85, 1.66) == pytest.approx(n, rel=1e-9)


def test_disk_inclusion_distance():
    """A disk of radius R of one phase in another: at the disk's centre the distance to the nearest
    boundary pixel is R - 1/2 to within one pixel (boundary pixels straddle the circle), and far
    outside it grows as the distance to the circle."""
    n, r0 = 96, 15.0
    yy, xx = np.mgrid[0:n, 0:n] + 0.5
    rho = np.hypot(xx - n / 2, yy - n / 2)
    labels = (rho < r0).astype(np.int32)
    mask = stiffness_boundaries(labels, [SOFT, STIFF], 0.25)
    d = boundary_distance(mask, cap=1e9)
    centre = d[n // 2, n // 2]
    assert abs(centre - (r0 - 0.5)) <= 1.0
    far = rho > r0 + 3
    assert np.all(np.abs(d[far] - (rho[far] - r0)) <= 1.5)


def test_distance_is_periodic():
    """A boundary at the image's left edge is 1 pixel from the right edge's column (wrap)."""
    labels = np.zeros((16, 32), np.int32)
    labels[:, 0] = 1
    d = boundary_distance(stiffness_boundaries(labels, [SOFT, STIFF], 0.25), cap=100)
    assert d[:, 31].max() == 0.0  # 31 | 0 is a boundary edge: both pixels are on it
    assert d[:, 30].max() == 1.0
    assert d[:, 16].max() == 15.0  # the far middle: 15 columns from both column 1 and column 31


def test_contrast_decides_the_boundaries():
    """An edge is a boundary when |a - b| / (a + b) >= contrast; pores (0) always are."""
    labels = np.array([[0, 1, 2, 3]], np.int32)
    moduli = [100.0, 90.0, 10.0, 0.0]  # contrasts: 0.053, 0.8, 1.0, and 3|0 (wrap): 1.0
    m = stiffness_boundaries(labels, moduli, 0.25)
    assert m.tolist() == [[True, True, True, True]]
    m = stiffness_boundaries(np.array([[0, 1, 0, 1]], np.int32), moduli, 0.25)
    assert not m.any()


def test_grading_and_range_are_bounded():
    """On a random image the measured slope is <= grading and the range <= size_range."""
    rng = np.random.default_rng(3)
    labels = (rng.random((80, 80)) < 0.02).astype(np.int32)
    for g, r in ((0.1, 2.0), (0.3, 3.0), (0.8, 6.0)):
        f = size_field(labels, [STIFF, SOFT], 4000, fraction=0.85, size_ratio=1.66, grading=g, size_range=r)
        assert f.grading() <= g * (1 + 1e-12)
        assert f.scale.max() / f.scale.min() <= r * (1 + 1e-12)


def test_no_boundary_gives_the_uniform_field():
    """One phase (or phases of equal moduli): scale 1 everywhere, h = the uniform packing's radius."""
    labels = np.zeros((40, 50), np.int32)
    f = size_field(labels, [STIFF], 2000, fraction=0.85, size_ratio=1.66)
    assert np.all(f.scale == 1.0)
    assert _count(f, 0.85, 1.66) == pytest.approx(2000, rel=1e-12)


def test_draw_follows_the_density_and_strata():
    """Points drawn with stratified t fall in each half of a two-level field in proportion to its
    weight 1 / h^2: exactly, to one point per stratum, since strata are contiguous in t."""
    scale = np.ones((20, 40))
    scale[:, 20:] = 2.0  # right half: disks twice as large, a quarter of the density
    f = SizeField(scale, {"tile": 20})
    n = 10000
    rng = np.random.default_rng(5)
    t = (np.arange(n) + rng.random(n)) / n
    xu, yu, s = f.draw(t, rng.random(n))
    right = xu >= 0.5
    assert np.all(s[right] == 2.0) and np.all(s[~right] == 1.0)
    expected = n * 0.25 / 1.25
    assert abs(right.sum() - expected) <= 1
    assert np.all((xu >= 0) & (xu < 1) & (yu >= 0) & (yu < 1))
    # the point's pixel is the one its scale came from
    assert np.array_equal(f.at(xu, yu), s)


def test_field_digest_identifies_the_field():
    a = SizeField(np.ones((4, 4)))
    b = SizeField(np.ones((4, 4)))
    c = SizeField(np.full((4, 4), 2.0))
    assert a.digest == b.digest != c.digest
