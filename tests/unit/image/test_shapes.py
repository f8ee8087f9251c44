"""Per-phase shape descriptors (toolkit.image.shapes): closed-form geometry on periodic images.

Conventions checked: physical coordinates (x right, y UP; row 0 is the top), pixels of dx by dy,
angles of the long axis in (-pi/2, pi/2]. Shapes are drawn from the physical centres of the pixels,
``X = (j + 1/2) dx``, ``Y = Ly - (i + 1/2) dy``, so the expected angles are the drawn ones.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from toolkit.errors import InputError, ParameterError
from toolkit.image.phase_map import PhaseMap
from toolkit.image.shapes import PhaseShape, periodic_domains, phase_shapes, shapes_from_labels

AB = ["a", "b"]
ME = ["matrix", "grain"]


def centres(ny, nx, dx=1.0, dy=1.0):
    """Physical pixel-centre coordinates X, Y (y up) of an (ny, nx) image."""
    i, j = np.mgrid[0:ny, 0:nx]
    return (j + 0.5) * dx, ny * dy - (i + 0.5) * dy


def ellipse(ny, nx, centre, a, b, theta, dx=1.0, dy=1.0, periodic=True):
    """Boolean mask of the ellipse of semi-axes a, b (long axis at theta from +x, y up), in m,
    with the minimum-image distance on the periodic cell when ``periodic``."""
    x, y = centres(ny, nx, dx, dy)
    ux, uy = x - centre[0], y - centre[1]
    if periodic:
        lx, ly = nx * dx, ny * dy
        ux, uy = ux - lx * np.round(ux / lx), uy - ly * np.round(uy / ly)
    c, s = math.cos(theta), math.sin(theta)
    p, q = ux * c + uy * s, -ux * s + uy * c
    return (p / a) ** 2 + (q / b) ** 2 <= 1


# ----------------------------------------------------------------------------------------------
# spanning phases: layers and networks


def test_horizontal_laminate_is_inf_at_angle_0():
    ny, nx = 60, 90
    labels = (np.arange(ny)[:, None] // 10 % 2) * np.ones((1, nx), dtype=int)
    shapes = shapes_from_labels(labels, AB, (1.0, 2.0))
    for s in shapes.values():
        assert s.aspect == math.inf
        assert s.angle == 0.0
        assert s.domains == 3
        assert s.spanning_fraction == 1.0
        assert s.windings == ((1, 0),)
        assert s.fraction == 0.5


def test_vertical_laminate_is_inf_at_angle_pi_over_2():
    ny, nx = 50, 80
    labels = np.ones((ny, 1), dtype=int) * (np.arange(nx)[None, :] // 20 % 2)
    for s in shapes_from_labels(labels, AB, (0.5, 3.0)).values():
        assert s.aspect == math.inf
        assert s.angle == math.pi / 2  # in (-pi/2, pi/2]: +pi/2, never -pi/2
        assert s.domains == 2
        assert s.windings == ((0, 1),)


@pytest.mark.parametrize(
    ("ci", "sign", "winding"),
    [(1, 1, (1, 1)), (2, 1, (2, 1)), (1, -1, (1, -1))],
)
@pytest.mark.parametrize(("dx", "dy"), [(1.0, 1.0), (1.0, 2.0), (3.0, 0.5)])
def test_inclined_laminate_spans_the_winding_direction(ci, sign, winding, dx, dy):
    """Bands are level sets of j/nx + sign ci i/ny: they close after winding (cx, cy) cells, so
    they run along the physical vector (cx Lx, cy Ly), whatever the pixel shape."""
    ny, nx = 80, 120
    i, j = np.mgrid[0:ny, 0:nx]
    f = (j + 0.5) / nx + sign * ci * (i + 0.5) / ny
    labels = (np.floor(4 * f) % 2).astype(int)
    cx, cy = winding
    expected = math.atan2(cy * ny * dy, cx * nx * dx)
    for s in shapes_from_labels(labels, AB, (dx, dy)).values():
        assert s.aspect == math.inf
        assert s.angle == pytest.approx(expected, abs=1e-12)
        assert s.windings == (winding,)
        assert s.spanning_fraction == 1.0


def test_domain_wrapping_in_x_and_y():
    """A cross-shaped grid wraps both ways: one domain, winding lattice Z^2; the grid is symmetric
    under a quarter turn, so its (mean-intercept) ellipse is a disk; the squares are islands."""
    n, w = 60, 12
    i, j = np.mgrid[0:n, 0:n]
    grid = (i < w) | (j < w)
    labels = grid.astype(int)  # 1 = grid
    dom = periodic_domains(grid)
    assert dom.count == 1
    assert dom.windings == (((1, 0), (0, 1)),)
    s = shapes_from_labels(labels, ["square", "grid"], (1.0, 1.0))
    assert s["grid"].domains == 1
    assert s["grid"].spanning_fraction == 1.0
    assert s["grid"].windings == ((0, 1), (1, 0))
    assert s["grid"].aspect == pytest.approx(1.0, abs=1e-9)
    assert s["grid"].angle == 0.0
    sq = s["square"]
    assert (sq.domains, sq.spanning_fraction, sq.windings) == (1, 0.0, ())
    assert sq.aspect == pytest.approx(1.0, abs=1e-9)


def test_anisotropic_network_is_long_along_its_thick_bands():
    """Thick horizontal bands joined by thin vertical bridges: fewer chords along x than along y,
    so the network's ellipse is long along x (finite: the bridges break the x-layers' rows)."""
    n = 100
    i, j = np.mgrid[0:n, 0:n]
    labels = ((i < 30) | (j < 4)).astype(int)
    s = shapes_from_labels(labels, AB, (1.0, 1.0))["b"]
    assert s.windings == ((0, 1), (1, 0))
    assert 1.0 < s.aspect < math.inf
    assert s.angle == pytest.approx(0.0, abs=1e-12)


def test_diagonal_line_joins_across_the_corner_with_connectivity_2():
    n = 40
    labels = np.eye(n, dtype=int)  # pixels (k, k): down-right in the image, so physical -45 deg
    one = shapes_from_labels(labels, AB, (1.0, 1.0), connectivity=1)["b"]
    assert (one.domains, one.spanning_fraction, one.aspect, one.angle) == (n, 0.0, 1.0, 0.0)
    two = shapes_from_labels(labels, AB, (1.0, 1.0), connectivity=2)["b"]
    assert (two.domains, two.spanning_fraction, two.aspect) == (1, 1.0, math.inf)
    assert two.windings == ((1, -1),)
    assert two.angle == pytest.approx(-math.pi / 4, abs=1e-12)
    # a single column is one domain through the top-bottom edge at either connectivity
    col = np.zeros((n, n), dtype=int)
    col[:, 7] = 1
    for c in (1, 2):
        s = shapes_from_labels(col, AB, (2.0, 1.0), connectivity=c)["b"]
        assert (s.domains, s.aspect, s.angle) == (1, math.inf, math.pi / 2)


def test_whole_image_phase_is_isotropic():
    s = shapes_from_labels(np.zeros((7, 5), dtype=int), AB, (1.0, 2.0))
    assert (s["a"].fraction, s["a"].aspect, s["a"].angle, s["a"].domains) == (1.0, 1.0, 0.0, 1)
    assert s["a"].windings == ((0, 1), (1, 0))
    assert (s["b"].fraction, s["b"].aspect, s["b"].angle, s["b"].domains) == (0.0, 1.0, 0.0, 0)


# ----------------------------------------------------------------------------------------------
# finite domains: ellipses from second moments


def test_axis_aligned_ellipse():
    n = 200
    mask = ellipse(n, n, (100.0, 100.0), 40.0, 10.0, 0.0)
    s = shapes_from_labels(mask.astype(int), ME, (1.0, 1.0))["grain"]
    assert s.aspect == pytest.approx(4.0, rel=0.02)
    assert abs(s.angle) < 1e-9
    assert (s.domains, s.spanning_fraction, s.windings) == (1, 0.0, ())


@pytest.mark.parametrize(("dx", "dy"), [(1.0, 1.0), (1.0, 0.5), (0.4, 1.0)])
@pytest.mark.parametrize("deg", [30.0, -60.0, 90.0])
def test_rotated_ellipse_in_physical_units(deg, dx, dy):
    """Semi-axes 40 and 10 m drawn at ``deg`` in physical coordinates on pixels of dx by dy."""
    lx = ly = 200.0
    nx, ny = round(lx / dx), round(ly / dy)
    mask = ellipse(ny, nx, (100.0, 100.0), 40.0, 10.0, math.radians(deg), dx, dy)
    s = shapes_from_labels(mask.astype(int), ME, (dx, dy))["grain"]
    assert s.aspect == pytest.approx(4.0, rel=0.02)
    diff = (s.angle - math.radians(deg) + math.pi / 2) % math.pi - math.pi / 2  # axial difference
    assert abs(math.degrees(diff)) < 1.0
    assert -math.pi / 2 < s.angle <= math.pi / 2


def test_image_orientation_row_0_is_the_top():
    """A bar from bottom-left to top-right of the image (rows decrease as columns increase) has a
    positive physical angle."""
    n = 100
    i, j = np.mgrid[0:n, 0:n]
    up = n - 1 - i  # rows counted from the bottom
    bar = (np.abs(up - j) <= 2) & (np.abs(up + j - (n - 1)) <= 60)
    s = shapes_from_labels(bar.astype(int), ME, (1.0, 1.0))["grain"]
    assert s.angle == pytest.approx(math.pi / 4, abs=1e-9)
    assert s.aspect > 5


def test_ellipse_across_the_periodic_corner_equals_the_centred_one():
    n = 160
    centred = ellipse(n, n, (80.0, 80.0), 40.0, 10.0, math.radians(30))
    corner = np.roll(centred, (n // 2, n // 2), axis=(0, 1))  # centre on the corner: 4 pieces
    assert corner[0, 0] and corner[-1, -1] and corner[0, -1] and corner[-1, 0]
    a = shapes_from_labels(centred.astype(int), ME, (1.0, 1.0))["grain"]
    b = shapes_from_labels(corner.astype(int), ME, (1.0, 1.0))["grain"]
    assert b.domains == 1 and b.spanning_fraction == 0.0
    assert b.aspect == pytest.approx(a.aspect, rel=1e-9)
    assert b.angle == pytest.approx(a.angle, abs=1e-9)
    # drawn at the corner directly, non-square pixels, 8-connectivity
    dx, dy = 1.0, 0.5
    m = ellipse(400, 200, (0.0, 0.0), 40.0, 10.0, math.radians(-30), dx, dy)
    c = shapes_from_labels(m.astype(int), ME, (dx, dy), connectivity=2)["grain"]
    assert c.domains == 1
    assert c.aspect == pytest.approx(4.0, rel=0.02)
    assert abs(math.degrees(c.angle) + 30) < 1.0


def test_disk_is_round():
    mask = ellipse(120, 120, (37.0, 81.0), 30.0, 30.0, 0.0)
    s = shapes_from_labels(mask.astype(int), ME, (1.0, 1.0))["grain"]
    assert s.aspect == pytest.approx(1.0, abs=0.02)
    # a disk in physical units on non-square pixels
    dx, dy = 0.5, 1.5
    mask = ellipse(80, 240, (60.0, 60.0), 30.0, 30.0, 0.0, dx, dy)
    assert shapes_from_labels(mask.astype(int), ME, (dx, dy))["grain"].aspect == pytest.approx(1.0, abs=0.02)


def test_log_euclidean_mean_of_crossed_and_of_aligned_ellipses():
    """Two equal ellipses crossed at 90 deg average to a disk; aligned ellipses of one aspect and
    different sizes average to that aspect."""
    n = 200
    h = ellipse(n, n, (50.0, 50.0), 40.0, 10.0, 0.0)
    crossed = h | h.T  # the transpose: the same ellipse turned by 90 deg, centred at (150, 150)
    s = shapes_from_labels(crossed.astype(int), ME, (1.0, 1.0))["grain"]
    assert s.domains == 2
    assert (s.aspect, s.angle) == (1.0, 0.0)
    aligned = ellipse(n, n, (60.0, 50.0), 48.0, 16.0, 0.3) | ellipse(n, n, (140.0, 150.0), 24.0, 8.0, 0.3)
    s = shapes_from_labels(aligned.astype(int), ME, (1.0, 1.0))["grain"]
    assert s.domains == 2
    assert s.aspect == pytest.approx(3.0, rel=0.02)
    assert s.angle == pytest.approx(0.3, abs=math.radians(1))


def test_majority_area_decides_between_layers_and_islands():
    n = 100
    i, _ = np.mgrid[0:n, 0:n]
    big = ellipse(n, n, (50.0, 50.0), 30.0, 15.0, 0.0)
    thin = (i < 2) | big  # a 2-row layer (200 px) and a large ellipse (~1400 px)
    s = shapes_from_labels(thin.astype(int), ME, (1.0, 1.0))["grain"]
    assert s.domains == 2
    assert s.spanning_fraction == pytest.approx(200 / thin.sum(), abs=1e-15)
    assert s.aspect == pytest.approx(2.0, rel=0.02)
    assert s.windings == ((1, 0),)
    small = ellipse(n, n, (50.0, 30.0), 6.0, 2.0, 1.0)  # below the layer (rows 0..39: y > 60)
    thick = (i < 40) | small
    s = shapes_from_labels(thick.astype(int), ME, (1.0, 1.0))["grain"]
    assert s.domains == 2 and s.spanning_fraction > 0.5
    assert (s.aspect, s.angle) == (math.inf, 0.0)


# ----------------------------------------------------------------------------------------------
# counts and bookkeeping


def test_fractions_are_the_pixel_fractions_exactly():
    rng = np.random.default_rng(3)
    labels = rng.integers(0, 3, size=(37, 53))
    shapes = shapes_from_labels(labels, ["p", "q", "r"], (1.0, 1.0))
    for k, s in enumerate(shapes.values()):
        assert s.fraction == np.count_nonzero(labels == k) / labels.size


def test_several_domains_are_counted():
    n = 120
    centres_ = [(20, 20), (60, 20), (100, 20), (20, 60), (60, 60), (100, 60)]
    mask = np.zeros((n, n), dtype=bool)
    for c in centres_:
        mask |= ellipse(n, n, c, 8.0, 5.0, 0.0)
    mask |= ellipse(n, n, (0.0, 0.0), 7.0, 7.0, 0.0)  # four pieces at the corners: one domain
    mask |= ellipse(n, n, (0.0, 100.0), 9.0, 4.0, 0.0)  # two pieces across the left/right edge
    dom = periodic_domains(mask)
    assert dom.count == 8
    assert all(w == () for w in dom.windings)
    s = shapes_from_labels(mask.astype(int), ME, (1.0, 1.0))
    assert s["grain"].domains == 8
    assert s["grain"].spanning_fraction == 0.0
    assert s["matrix"].domains == 1 and s["matrix"].spanning_fraction == 1.0
    # the unwrapping offsets put the corner pieces together: one compact ellipse
    k = dom.labels[0, 0]
    sel = dom.labels == k
    x, y = centres(n, n)
    ux = x[sel] + dom.offsets[sel, 0] * n
    uy = y[sel] + dom.offsets[sel, 1] * n
    assert np.ptp(ux) < 15 and np.ptp(uy) < 15


def test_absent_phase():
    labels = np.zeros((10, 10), dtype=int)
    labels[2:5, 3:9] = 2
    s = shapes_from_labels(labels, ["a", "gone", "c"], (1.0, 1.0))["gone"]
    assert s == PhaseShape("gone", 0.0, 1.0, 0.0, 0, 0.0)
    assert s.to_dict()["aspect"] == 1.0


def test_deterministic_and_json():
    rng = np.random.default_rng(11)
    labels = rng.integers(0, 2, size=(64, 48))
    labels[:8] = 1  # a layer
    first = shapes_from_labels(labels, AB, (1.0, 0.7), connectivity=2)
    again = shapes_from_labels(labels.copy(), AB, (1.0, 0.7), connectivity=2)
    assert first == again
    text = json.dumps([s.to_dict() for s in first.values()], allow_nan=False)
    lam = shapes_from_labels(np.arange(6)[:, None] % 2 * np.ones((1, 4), dtype=int), AB, (1.0, 1.0))
    d = lam["a"].to_dict()
    assert d["aspect"] == "inf" and float(d["aspect"]) == math.inf
    assert d["windings"] == [[1, 0]]
    json.dumps(d, allow_nan=False)
    assert json.loads(text)[0]["name"] == "a"


def test_phase_map_entry_point():
    labels = ellipse(50, 100, (40.0, 20.0), 30.0, 12.0, 0.4, 2.0, 1.0).astype(np.int32)
    pm = PhaseMap(labels=labels, names=("m", "g"), size=(200.0, 50.0))
    assert pm.pixel_size == (2.0, 1.0)
    assert phase_shapes(pm) == shapes_from_labels(labels, ["m", "g"], (2.0, 1.0))
    assert list(phase_shapes(pm)) == ["m", "g"]


def test_bad_input():
    labels = np.zeros((4, 4), dtype=int)
    for c in (0, 3, True, 1.5, "1"):
        with pytest.raises(ParameterError, match="connectivity"):
            shapes_from_labels(labels, AB, (1.0, 1.0), connectivity=c)
    with pytest.raises(InputError, match="must be in"):
        shapes_from_labels(labels + 2, AB, (1.0, 1.0))
    with pytest.raises(InputError, match="dtype"):
        shapes_from_labels(labels.astype(float), AB, (1.0, 1.0))
    with pytest.raises(InputError, match="pixel_size"):
        shapes_from_labels(labels, AB, (1.0, 0.0))
    with pytest.raises(InputError, match="names"):
        shapes_from_labels(labels, ["a", "a"], (1.0, 1.0))
    with pytest.raises(InputError, match="shape"):
        shapes_from_labels(np.zeros(4, dtype=int), AB, (1.0, 1.0))


def test_large_blob_image():
    """1000 x 1000 smoothed-noise image, three phases, ~10^4 domains: the domains' shares add up
    (its time is not asserted here: ~0.15 s, see benchmarks/)."""
    rng = np.random.default_rng(0)
    n = 1000
    k = np.fft.fftfreq(n)
    g = np.exp(-(k[:, None] ** 2 + k[None, :] ** 2) * (2 * np.pi * 2.0) ** 2 / 2)
    f = np.real(np.fft.ifft2(np.fft.fft2(rng.standard_normal((n, n))) * g))
    labels = np.digitize(f, np.quantile(f, [0.3, 0.6])).astype(np.int32)
    shapes = shapes_from_labels(labels, ["a", "b", "c"], (1e-6, 1e-6))
    assert sum(s.domains for s in shapes.values()) > 10_000
    assert sum(s.fraction for s in shapes.values()) == pytest.approx(1.0, abs=1e-12)
    for s in shapes.values():
        assert sum(f.share for f in s.families) == pytest.approx(1.0, abs=1e-12)


def test_a_cluster_that_closes_one_way_only_is_a_network_not_a_layer():
    """A domain winding around x that spreads over more than half the cell in y is a percolating
    cluster, modelled by its mean-intercept ellipse, not an infinitely long layer; a straight
    thick band (70 % of the cell) is still infinitely long (no chords along it)."""
    ny, nx = 64, 64
    labels = np.zeros((ny, nx), dtype=int)
    labels[:45] = 1  # a straight band of 45 rows: wraps in x, spreads over 70 % of the height
    s = shapes_from_labels(labels, AB, (1.0, 1.0))
    thick, thin = s["b"], s["a"]
    assert [f.kind for f in thick.families] == ["network"] and thick.families[0].aspect == math.inf
    assert [f.kind for f in thin.families] == ["layers"] and thin.aspect == math.inf
    assert thick.families[0].angle == pytest.approx(0.0, abs=1e-12)
    # a blob cluster: the band broken into a rough front of lobes, still closing in x only
    rng = np.random.default_rng(2)
    rough = np.zeros((ny, nx), dtype=int)
    depth = 40 + np.cumsum(rng.integers(-3, 4, nx))
    depth -= depth[-1] - depth[0]  # periodic front
    for col in range(nx):
        rough[: int(np.clip(depth[col], 34, 60)), col] = 1
    rough[rng.random((ny, nx)) < 0.2] = 0  # holes: chords along x everywhere
    r = shapes_from_labels(rough, AB, (1.0, 1.0))["b"]
    assert (1, 0) in r.windings and (0, 1) not in r.windings  # it closes around x only
    assert r.families[0].kind == "network" and 1.0 <= r.families[0].aspect < 3.0


def test_void_phases_take_corner_neighbours_the_dual_of_the_solids_edges():
    """A one-pixel void line at 45 degrees (pixels joined only at corners) cuts the edge-connected
    solid (toolkit.image.span_image); with ``void`` it is a void layer along it, as the solid sees
    it, instead of a row of one-pixel islands; the other phases keep edge neighbours."""
    n = 24
    i, j = np.mgrid[0:n, 0:n]
    lab = np.zeros((n, n), np.int32)
    lab[(i + j) % n == 0] = 1
    lab[(i + j) % n == 9] = 2  # a corner-joined line of a solid phase: still islands
    names = ["matrix", "pores", "grains"]
    plain = shapes_from_labels(lab, names, (1.0, 1.0))
    assert [f.kind for f in plain["pores"].families] == ["islands"] and plain["pores"].domains == n
    dual = shapes_from_labels(lab, names, (1.0, 1.0), void=["pores"])
    (fam,) = dual["pores"].families
    assert fam.kind == "layers" and math.isinf(fam.aspect) and fam.angle == pytest.approx(math.pi / 4)
    assert dual["pores"].windings == ((1, 1),) and dual["pores"].domains == 1
    assert dual["grains"] == plain["grains"] and dual["matrix"] == plain["matrix"]
    pm = PhaseMap(lab, tuple(names), (1.0, 1.0))
    assert phase_shapes(pm, void="pores") == dual
    with pytest.raises(InputError, match="void phase 'crack' is not one of"):
        shapes_from_labels(lab, names, (1.0, 1.0), void=["crack"])
