"""The bond-path rules of tagging (issue 22): a bond whose centre-to-centre path crosses a void
pixel is cut (``bond_rule = "void_cut"``); ``"separated"`` (the default) cuts it only when the void
separates its two disks in the pixels round it; ``"centroid"`` (the method's rule) keeps it.

Small hand-made phase maps and two-disk bonds (no LAMMPS): a bond across a 1-px void row is cut
and one beside it is not; the path is the minimum image across the periodic edge; the sampling
resolves a 1-px void at any angle (against an exact segment-rectangle clip); chunking and repeated
calls give the same answer. ``"separated"``: a 1-px void line cuts the bonds across it at any
angle, a bond clipping a round pore with solid round the clip is kept, a void layer spanning the
periodic cell (horizontal, and inclined with winding (1, 1)) cuts every bond across it, also across
the cell's edge; under mpirun the distributed masks equal the whole-packing ones.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from toolkit.errors import CaseError, InputError
from toolkit.image import phase_map as pm_module
from toolkit.image.phase_map import PhaseMap, phase_at, segments_hit, segments_separated
from toolkit.inputs.case import parse_case
from toolkit.packing.model import Packing
from toolkit.tagging import separated_bonds, tag_packing, void_bonds

MM = 1e-3


def _map(labels, size=None) -> PhaseMap:
    labels = np.asarray(labels, np.int32)
    ny, nx = labels.shape
    return PhaseMap(labels=labels, names=("solid", "pore"), size=size or (nx * MM, ny * MM))


def _pairs(points_mm, size_mm, extra=()) -> Packing:
    """Disks at ``points_mm`` bonded in consecutive pairs (0-1, 2-3, ...), plus the ``extra`` bonds."""
    p = np.asarray(points_mm, float) * MM
    n = len(p)
    bonds = np.concatenate([np.arange(n).reshape(-1, 2), np.asarray(extra, np.int64).reshape(-1, 2)])
    return Packing(
        x=p[:, 0],
        y=p[:, 1],
        radius=np.full(n, 0.4 * MM),
        box=(0, size_mm[0] * MM, 0, size_mm[1] * MM),
        bonds=bonds,
    )


def _crack_map() -> PhaseMap:
    """8 x 8 px of 1 mm: row 3 (y in [4, 5) mm) void in columns 0-3 only, a crack ending at x = 4 mm."""
    labels = np.zeros((8, 8), np.int32)
    labels[3, :4] = 1
    return _map(labels)


# a bond straight across the crack (0-1), a parallel one beside it past the crack's end (2-3),
# and one above the crack (1-3) that keeps the four disks one cluster
ACROSS_AND_BESIDE = [(2.5, 3.5), (2.5, 5.5), (6.5, 3.5), (6.5, 5.5)]
ABOVE = [(1, 3)]


def test_bond_across_a_1px_void_is_cut_and_one_beside_it_is_not():
    pmap, p = _crack_map(), _pairs(ACROSS_AND_BESIDE, (8, 8), ABOVE)
    assert void_bonds(p, pmap, [1]).tolist() == [True, False, False]
    tagged, report = tag_packing(p, pmap, ["pore"], bond_rule="void_cut")
    assert report.bond_rule == "void_cut" and report.bonds_cut == 1
    assert report.removed_void == 0
    # disk 0 lost its only bond, across the crack: it is disconnected now
    assert tagged.n == 3 and tagged.n_bonds == 2 and report.removed_disconnected == 1
    np.testing.assert_allclose(tagged.y, [5.5 * MM, 3.5 * MM, 5.5 * MM])
    assert tagged.meta["tagging"]["bonds_cut"] == 1 and tagged.meta["tagging"]["bond_rule"] == "void_cut"


def test_centroid_rule_keeps_both_bonds():
    pmap, p = _crack_map(), _pairs(ACROSS_AND_BESIDE, (8, 8), ABOVE)
    tagged, report = tag_packing(p, pmap, ["pore"], bond_rule="centroid")
    assert report.bonds_cut == 0 and report.bond_rule == "centroid"
    assert tagged.n == 4 and tagged.n_bonds == 3
    np.testing.assert_array_equal(tagged.bonds, p.bonds)


def test_no_void_phase_cuts_nothing():
    pmap, p = _crack_map(), _pairs(ACROSS_AND_BESIDE, (8, 8), ABOVE)
    tagged, report = tag_packing(p, pmap, [])  # "pore" not declared void: a solid phase
    assert report.bonds_cut == 0 and tagged.n_bonds == 3


def test_bond_across_the_periodic_edge_follows_the_minimum_image():
    # disks at y = 0.5 and 6.5 mm: the bond is the 2 mm path down through y = 0 (the top row on
    # the other side), not the 6 mm one up through the middle
    p = _pairs([(2.5, 0.5), (2.5, 6.5)], (8, 8))
    top = np.zeros((8, 8), np.int32)
    top[0, :] = 1  # y in [7, 8) mm
    middle = np.zeros((8, 8), np.int32)
    middle[4, :] = 1  # y in [3, 4) mm: only the long way round meets it
    assert void_bonds(p, _map(top), [1]).tolist() == [True]
    assert void_bonds(p, _map(middle), [1]).tolist() == [False]
    # and across x: disks at x = 0.5 and 7.5 mm, a void column 7 (x in [7, 8)) between them the
    # short way; column 3 the long way
    # and across x: disks at x = 1.5 and 7.5 mm; the short path 1.5 -> -0.5 crosses column 0
    # (x in [0, 1) mm), the long one would cross column 4
    q = _pairs([(1.5, 2.5), (7.5, 2.5)], (8, 8))
    left, mid = np.zeros((8, 8), np.int32), np.zeros((8, 8), np.int32)
    left[:, 0], mid[:, 4] = 1, 1
    assert void_bonds(q, _map(left), [1]).tolist() == [True]
    assert void_bonds(q, _map(mid), [1]).tolist() == [False]
    tagged, report = tag_packing(replace_box(p), _map(top), ["pore"], bond_rule="void_cut")
    assert report.bonds_cut == 1 and tagged.n_bonds == 0


def replace_box(p: Packing) -> Packing:
    """``p`` in a box shifted by (-8, -8) mm with its disks moved along: the origin is the box's."""
    from dataclasses import replace

    s = 8 * MM
    return replace(p, x=p.x - s, y=p.y - s, box=(-s, 0.0, -s, 0.0))


def _clip_length(x0, y0, dx, dy, rect) -> float:
    """Length of the segment inside the rectangle ``(xa, xb, ya, yb)`` (Liang-Barsky)."""
    t0, t1 = 0.0, 1.0
    xa, xb, ya, yb = rect
    for p, q in ((-dx, x0 - xa), (dx, xb - x0), (-dy, y0 - ya), (dy, yb - y0)):
        if p == 0:
            if q < 0:
                return 0.0
            continue
        r = q / p
        if p < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
    return max(0.0, t1 - t0) * float(np.hypot(dx, dy))


@pytest.mark.parametrize("shape", [(12, 16), (16, 16)])
def test_sampling_resolves_a_1px_void_at_any_angle(shape):
    """Random segments at random angles, up to 4 px long, inside the box (no wrap): against the exact
    clip on every void pixel. A 1-px void line (row or column) is met iff it is cut (the path through
    it is >= a pixel side > the step); scattered void pixels: cut only if met, and cut whenever the
    path inside a void pixel is longer than the sample spacing (a corner clip shorter than that may
    be missed: the documented limit)."""
    ny, nx = shape
    size = (16 * MM, 16 * MM)
    dx_px, dy_px = size[0] / nx, size[1] / ny
    rng = np.random.default_rng(3)
    maps = []
    row = np.zeros(shape, np.int32)
    row[ny // 2, :] = 1
    col = np.zeros(shape, np.int32)
    col[:, nx // 2] = 1
    maps.append(("row", row))
    maps.append(("col", col))
    scatter = (rng.uniform(size=shape) < 0.08).astype(np.int32)
    maps.append(("scatter", scatter))
    m = 4000
    angle = rng.uniform(0, 2 * np.pi, m)
    length = rng.uniform(0.1, 4.0, m) * min(dx_px, dy_px)
    x0 = rng.uniform(0.3, 0.7, m) * size[0]
    y0 = rng.uniform(0.3, 0.7, m) * size[1]
    ddx, ddy = length * np.cos(angle), length * np.sin(angle)
    step = 0.25 * min(dx_px, dy_px)
    for kind, labels in maps:
        pmap = _map(labels, size)
        hit = segments_hit(pmap, x0, y0, ddx, ddy, [1])
        ii, jj = np.nonzero(labels)
        rects = [
            (j * dx_px, (j + 1) * dx_px, size[1] - (i + 1) * dy_px, size[1] - i * dy_px)
            for i, j in zip(ii, jj, strict=True)
        ]
        longest = np.array(
            [max(_clip_length(x0[k], y0[k], ddx[k], ddy[k], r) for r in rects) for k in range(m)]
        )
        met = longest > 0
        assert not (hit & ~met).any(), kind  # never cut a bond that misses every void pixel
        spacing = length / np.ceil(length / step)
        assert hit[longest > spacing].all(), kind
        if kind != "scatter":
            # bonds join solid disks: with both ends outside the 1-px line, cut iff it is met
            from toolkit.image.phase_map import phase_at

            ends_solid = (phase_at(pmap, x0, y0) == 0) & (phase_at(pmap, x0 + ddx, y0 + ddy) == 0)
            np.testing.assert_array_equal(hit[ends_solid], met[ends_solid])
            assert met[ends_solid].sum() > 150, kind


def test_crossing_a_line_at_any_angle_is_always_cut():
    """Segments that cross a 1-px void row from one side to the other, at angles down to 1 degree
    from it: all cut (the path inside is >= the pixel side >= 4 steps)."""
    labels = np.zeros((10, 10), np.int32)
    labels[5, :] = 1  # y in [4, 5) mm
    pmap = _map(labels)
    rng = np.random.default_rng(4)
    m = 2000
    angle = rng.uniform(np.radians(1), np.radians(179), m)
    y0 = rng.uniform(2.0, 3.99, m) * MM
    y1 = rng.uniform(5.01, 7.0, m) * MM
    x0 = rng.uniform(0, 10, m) * MM
    ddy = y1 - y0
    ddx = ddy / np.tan(angle)  # long and flat near 1 degree: wraps in x, which is fine on a row
    assert segments_hit(pmap, x0, y0, ddx, ddy, [1]).all()


def _random_segments(seed: int, void_fraction: float, m: int = 3000):
    """A 32 x 32 px map with random void pixels and ``m`` random segments (~2 px long) on it."""
    rng = np.random.default_rng(seed)
    pmap = _map((rng.uniform(size=(32, 32)) < void_fraction).astype(np.int32))
    x0, y0 = rng.uniform(0, 32 * MM, (2, m))
    ddx, ddy = rng.normal(0, 2 * MM, (2, m))
    return pmap, x0, y0, ddx, ddy


def test_deterministic_and_independent_of_chunking(monkeypatch):
    m = 3000
    pmap, x0, y0, ddx, ddy = _random_segments(5, 0.05, m)
    first = segments_hit(pmap, x0, y0, ddx, ddy, [1])
    again = segments_hit(pmap, x0, y0, ddx, ddy, [1])
    monkeypatch.setattr(pm_module, "SEGMENT_CHUNK", 37)
    chunked = segments_hit(pmap, x0, y0, ddx, ddy, [1])
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(first, chunked)
    assert 0 < first.sum() < m


def test_bad_bond_rule_is_an_input_error():
    pmap, p = _crack_map(), _pairs(ACROSS_AND_BESIDE, (8, 8), ABOVE)
    with pytest.raises(InputError, match="bond_rule"):
        tag_packing(p, pmap, ["pore"], bond_rule="midpoint")


CASE = """
[sample]
size = [0.01, 0.01]
[model]
{line}
[phases.a]
K = 30e9
G = 18e9
fraction = 1.0
"""


def test_case_bond_rule_key():
    assert parse_case(CASE.format(line="")).bond_rule == "separated"  # the default: docs/accuracy.md
    assert parse_case(CASE.format(line='bond_rule = "void_cut"')).bond_rule == "void_cut"
    assert parse_case(CASE.format(line='bond_rule = "centroid"')).bond_rule == "centroid"
    with pytest.raises(CaseError, match=r"\[model\] bond_rule='midpoint' must be one of"):
        parse_case(CASE.format(line='bond_rule = "midpoint"'))
    with pytest.raises(CaseError, match="bond_rule"):
        parse_case(CASE.format(line="bond_rule = 1"))


# -- the "separated" rule ----------------------------------------------------------------------------


def _segments_across(rng, m, y_lo, y_hi, angles_deg):
    """``m`` segments from y in [y_lo - 2, y_lo - 0.01) mm to y in [y_hi + 0.01, y_hi + 2) mm at the
    given angles to the x axis (one of them each, cycled), random x; as (x0, y0, dx, dy) in m."""
    angle = np.radians(np.resize(np.asarray(angles_deg, float), m))
    y0 = rng.uniform(y_lo - 2.0, y_lo - 0.01, m) * MM
    y1 = rng.uniform(y_hi + 0.01, y_hi + 2.0, m) * MM
    x0 = rng.uniform(0, 10, m) * MM
    ddy = y1 - y0
    return x0, y0, ddy / np.tan(angle), ddy


@pytest.mark.parametrize("margin", [0, 1, 2])
def test_separated_cuts_every_bond_across_a_1px_void_line_at_any_angle(margin):
    labels = np.zeros((10, 10), np.int32)
    labels[5, :] = 1  # y in [4, 5) mm, spanning x
    pmap = _map(labels)
    x0, y0, ddx, ddy = _segments_across(np.random.default_rng(6), 400, 4.0, 5.0, [90, 60, 135, 30, 15, 170])
    assert segments_separated(pmap, x0, y0, ddx, ddy, [1], margin=margin).all()
    # the same across a 1-px column, the segments turned by 90 degrees
    col = np.ascontiguousarray(labels.T[::-1])  # x in [4, 5) mm
    assert segments_separated(_map(col), y0, x0, ddy, ddx, [1], margin=margin).all()


def test_separated_cuts_across_and_keeps_beside_a_crack():
    pmap, p = _crack_map(), _pairs(ACROSS_AND_BESIDE, (8, 8), ABOVE)
    assert separated_bonds(p, pmap, [1]).tolist() == [True, False, False]
    tagged, report = tag_packing(p, pmap, ["pore"], bond_rule="separated")
    assert report.bond_rule == "separated" and report.bonds_cut == 1
    assert tagged.n == 3 and tagged.n_bonds == 2 and report.removed_disconnected == 1
    assert tagged.meta["tagging"]["bond_rule"] == "separated"


def test_separated_keeps_a_bond_round_a_crack_tip_within_the_margin():
    """The crack of :func:`_crack_map` ends at x = 4 mm (its last pixel is column 3). A bond across
    that last pixel has solid round the tip within the 1-px margin: kept (void_cut cuts it); one
    across column 2 has not: cut."""
    pmap = _crack_map()
    p = _pairs([(3.5, 3.5), (3.5, 5.5), (1.5, 3.5), (1.5, 5.5)], (8, 8))
    assert void_bonds(p, pmap, [1]).tolist() == [True, True]
    assert separated_bonds(p, pmap, [1]).tolist() == [False, True]
    x0, y0, dx, dy = p.x[::2], p.y[::2], p.x[1::2] - p.x[::2], p.y[1::2] - p.y[::2]
    assert segments_separated(pmap, x0, y0, dx, dy, [1], margin=0).tolist() == [True, True]


def _round_pore(n=40, centre=(20.0, 20.0), radius=8.0) -> PhaseMap:
    """``n`` x ``n`` px of 1 mm, void where the pixel centre is within ``radius`` mm of ``centre``."""
    jj, ii = np.meshgrid(np.arange(n) + 0.5, np.arange(n) + 0.5)
    x, y = jj, n - ii  # pixel centres in mm; row 0 is the top
    return _map((np.hypot(x - centre[0], y - centre[1]) <= radius).astype(np.int32))


def test_separated_keeps_a_bond_that_clips_a_round_pore():
    """Bonds 7 mm long (7 px) whose two disks lie outside a round pore of radius 8 px, their segment
    clipping its edge (closest approach 7.4 mm from the centre), at angles all round it: void_cut
    cuts them all, separated keeps them all (solid joins the two disks round the clip)."""
    pmap = _round_pore()
    phi = np.radians(np.arange(32) * 11.25 + 3.0)
    mid, half = 7.4, 3.5  # mm
    cx, cy = 20.0 + mid * np.cos(phi), 20.0 + mid * np.sin(phi)
    tx, ty = -np.sin(phi), np.cos(phi)
    a = np.column_stack([cx - half * tx, cy - half * ty])
    b = np.column_stack([cx + half * tx, cy + half * ty])
    p = _pairs(np.stack([a, b], axis=1).reshape(-1, 2), (40, 40))
    # the bonds whose two disks are outside the rasterised pore and whose path clips it
    outside = (phase_at(pmap, p.x, p.y) == 0).reshape(-1, 2).all(axis=1)
    clips = outside & void_bonds(p, pmap, [1])
    assert clips.sum() >= 12
    assert not separated_bonds(p, pmap, [1])[clips].any()
    keep = np.flatnonzero(clips)
    q = _pairs(np.stack([a[keep], b[keep]], axis=1).reshape(-1, 2), (40, 40))
    # (each pair is its own cluster: tagging keeps one; the counts tell the rule)
    _, report = tag_packing(q, pmap, ["pore"], bond_rule="separated")
    assert report.bonds_cut == 0 and report.removed_void == 0
    _, report = tag_packing(q, pmap, ["pore"], bond_rule="void_cut")
    assert report.bonds_cut == len(keep)
    # and through the pore's middle: cut
    r = _pairs([(10.5, 20.5), (29.5, 20.5)], (40, 40))
    assert separated_bonds(r, pmap, [1]).tolist() == [True]


def _layer_maps(n=16):
    """Void layers 2 px thick spanning the periodic n x n px cell (1 mm px): horizontal at rows
    0 and n - 1 (y in [0, 1) and [n - 1, n) mm: across the cell's top/bottom edge), and inclined
    with winding (1, 1): the pixels with (column - y index) mod n in {0, 1}, y index = n - 1 - row
    (4-connected: no corner-only contact to cross through)."""
    horizontal = np.zeros((n, n), np.int32)
    horizontal[[0, n - 1], :] = 1
    ii, jj = np.mgrid[0:n, 0:n]
    inclined = (np.mod(jj - (n - 1 - ii), n) <= 1).astype(np.int32)
    return _map(horizontal), _map(inclined)


def test_a_void_layer_spanning_the_cell_cuts_every_bond_across_it():
    n = 16
    horizontal, inclined = _layer_maps(n)
    rng = np.random.default_rng(8)
    m = 300
    # horizontal layer y in [n-1, n) u [0, 1) mm: bonds from y in (1, 3) mm down across it, ending
    # at y in (n-3, n-1) mm (the minimum image goes through y = 0), at angles 45-135 degrees
    x = rng.uniform(0, n, m)
    y_start = rng.uniform(1.05, 2.5, m)
    drop = y_start - rng.uniform(-2.5, -1.05, m)  # down to below y = 0, i.e. y in (n-2.5, n-1)
    angle = np.radians(rng.uniform(45, 135, m))
    dx, dy = -drop / np.tan(angle), -drop
    end_x, end_y = np.mod(x + dx, n), np.mod(y_start + dy, n)
    pts = np.stack([np.column_stack([x, y_start]), np.column_stack([end_x, end_y])], axis=1).reshape(-1, 2)
    p = _pairs(pts, (n, n))
    assert (phase_at(horizontal, p.x, p.y) == 0).all()
    for rule_mask in (void_bonds, separated_bonds):
        assert rule_mask(p, horizontal, [1]).all(), rule_mask.__name__
    # beside it, parallel: kept
    side = _pairs([(3.0, 5.5), (5.5, 5.5), (15.5, 9.5), (1.5, 9.5)], (n, n))  # the second across x = 0
    assert not separated_bonds(side, horizontal, [1]).any()
    # inclined layer, winding (1, 1): bonds across it in the direction (1, -1), starting on the
    # upper-left side at random points along it (some across the cell's edges)
    # (its pixels cover x - y in (-1, 2) mm, all of [0, 1]: middle line x - y = 0.5 mm, and any
    # point more than 1.5 / sqrt(2) = 1.06 mm from it is solid)
    s = rng.uniform(0, n, m)  # position along the layer
    u = np.array([1.0, 1.0]) / np.sqrt(2)  # along the layer
    v = np.array([1.0, -1.0]) / np.sqrt(2)  # across it
    base = np.column_stack([s, s]) + (0.5 / np.sqrt(2)) * v
    start = base - rng.uniform(1.15, 2.2, m)[:, None] * v
    stop = base + rng.uniform(1.15, 2.2, m)[:, None] * v
    q = _pairs(np.mod(np.stack([start, stop], axis=1).reshape(-1, 2), n), (n, n))
    assert (phase_at(inclined, q.x, q.y) == 0).all()
    crosses_edge = (np.abs(np.diff(q.x.reshape(-1, 2), axis=1)) > n * MM / 2) | (
        np.abs(np.diff(q.y.reshape(-1, 2), axis=1)) > n * MM / 2
    )
    assert crosses_edge.sum() > 10
    for rule_mask in (void_bonds, separated_bonds):
        assert rule_mask(q, inclined, [1]).all(), rule_mask.__name__
    # parallel to the inclined layer, 2.5 mm off its middle line: kept
    along = base[:20] + 2.5 * v
    r = _pairs(np.mod(np.stack([along, along + 1.8 * u], axis=1).reshape(-1, 2), n), (n, n))
    assert not separated_bonds(r, inclined, [1]).any()
    tagged, report = tag_packing(q, inclined, ["pore"], bond_rule="separated")
    assert report.bonds_cut == m and tagged.n_bonds == 0


def test_separated_deterministic_independent_of_chunking_and_within_void_cut(monkeypatch):
    pmap, x0, y0, ddx, ddy = _random_segments(9, 0.12)
    first = segments_separated(pmap, x0, y0, ddx, ddy, [1])
    hit = segments_hit(pmap, x0, y0, ddx, ddy, [1])
    monkeypatch.setattr(pm_module, "SEGMENT_CHUNK", 37)
    chunked = segments_separated(pmap, x0, y0, ddx, ddy, [1])
    np.testing.assert_array_equal(first, chunked)
    assert 0 < first.sum() < hit.sum()
    # every separated segment crosses a void pixel: 2 of these 592 clip a void corner by less than
    # the quarter-pixel sampling (missed by segments_hit, not by the exact box test), none by less
    # than a thousandth of a pixel
    fine = segments_hit(pmap, x0, y0, ddx, ddy, [1], step=MM / 1000)
    assert not (first & ~fine).any() and (first & ~hit).sum() == 2
    # one segment at a time: the answer depends only on the segment's own window
    one = np.array([segments_separated(pmap, x0[k], y0[k], ddx[k], ddy[k], [1])[0] for k in range(200)])
    np.testing.assert_array_equal(one, first[:200])
    # a wider margin never separates more
    wide = segments_separated(pmap, x0, y0, ddx, ddy, [1], margin=2)
    assert not (wide & ~first).any()
    with pytest.raises(ValueError, match="margin"):
        segments_separated(pmap, x0, y0, ddx, ddy, [1], margin=-1)


SCRIPT = r"""
import json, sys
import numpy as np
from mpi4py import MPI
sys.path.insert(0, "TESTS")
import test_bond_cut as t
import test_tagging as tt
from toolkit.mpi import blocks
from toolkit.tagging import separated_bonds, tag_packing, void_bonds

comm = MPI.COMM_WORLD
out = {}

def sorted_rows(b, mask):
    order = np.lexsort((b[:, 1], b[:, 0]))
    return b[order], mask[order]

for shuffle in (False, True):
    whole = tt.lattice_with_islands(shuffle=shuffle)
    pmap = t.crack_and_pore(whole)
    p = blocks.distribute(whole, comm)
    for mask_of in (void_bonds, separated_bonds):
        name = f"{mask_of.__name__}:{shuffle}"
        ref_b, ref = sorted_rows(whole.bonds, mask_of(whole, pmap, [0]))
        got = mask_of(p, pmap, [0], comm)
        b = np.concatenate(comm.allgather(p.bonds))
        g = np.concatenate(comm.allgather(got))
        got_b, g = sorted_rows(b, g)
        out[name] = int(np.array_equal(got_b, ref_b) and np.array_equal(g, ref))
        out[name + ":cut"] = int(ref.sum())
    ref_t, ref_report = tag_packing(whole, pmap, ["pore"], bond_rule="separated")
    got_t, report = tag_packing(p, pmap, ["pore"], comm, bond_rule="separated")
    bonds = np.concatenate(comm.allgather(got_t.bonds))
    bonds = bonds[np.lexsort((bonds[:, 1], bonds[:, 0]))]
    ref_bonds = ref_t.bonds[np.lexsort((ref_t.bonds[:, 1], ref_t.bonds[:, 0]))]
    out[f"tag:{shuffle}"] = int(np.array_equal(bonds, ref_bonds) and report.bonds_cut == ref_report.bonds_cut
                               and got_t.n == ref_t.n)
    # crossing bonds exist and some of them are cut
    out[f"crossing:{shuffle}"] = int(comm.allreduce(int(np.sum(p.bonds[:, 1] >= p.part.offset + p.rows))))
if comm.Get_rank() == 0:
    print(json.dumps(out))
"""


def crack_and_pore(packing: Packing) -> PhaseMap:
    """Phase map on the packing's cell, 0.25 mm pixels, pore = 0: a 1-px crack column between disk
    centres (as test_tagging's thin_crack) over half the height, and a round pore of radius 1.6 mm."""
    from toolkit.image.phase_map import phase_map_from_array

    lx, ly = packing.lengths
    nx, ny = int(round(lx / 0.25e-3)), int(round(ly / 0.25e-3))
    raw = np.ones((ny, nx), int)
    raw[: ny // 2, 45] = 0
    jj, ii = np.meshgrid(np.arange(nx) + 0.5, np.arange(ny) + 0.5)
    raw[np.hypot(jj - 0.7 * nx, ii - 0.5 * ny) * 0.25 <= 1.6] = 0
    return phase_map_from_array(raw, {"pore": 0, "a": 1}, packing.lengths)


def test_crack_and_pore_rules_differ_on_one_rank():
    from test_tagging import lattice_with_islands

    whole = lattice_with_islands()
    pmap = crack_and_pore(whole)
    cut, sep = void_bonds(whole, pmap, [0]), separated_bonds(whole, pmap, [0])
    assert not (sep & ~cut).any() and 0 < sep.sum() < cut.sum()


@pytest.mark.parametrize("ranks", [2, 3])
def test_distributed_masks_equal_whole(tmp_path, ranks):
    from conftest import run_mpi_script

    proc = run_mpi_script(SCRIPT.replace("TESTS", str(Path(__file__).parent)), tmp_path, ranks=ranks)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for shuffle in ("False", "True"):
        for rule in ("void_bonds", "separated_bonds"):
            assert out[f"{rule}:{shuffle}"] == 1, (rule, shuffle)
        assert out[f"separated_bonds:{shuffle}:cut"] > 0
        assert out[f"tag:{shuffle}"] == 1 and out[f"crossing:{shuffle}"] > 0


def test_separated_cuts_through_the_corner_of_a_diagonal_void_line():
    """A void line of pixels touching only at their corners (row i, column i) separates the solid
    (4-connected, as the FFT sees it). The segment between the centres of the two solid pixels
    beside a corner passes exactly through that corner, in no void pixel: every sample of the
    path rule is in solid, yet the void separates its ends, so ``separated`` cuts it."""
    n = 16
    labels = np.zeros((n, n), np.int32)
    labels[np.arange(n), np.arange(n)] = 1
    pmap = _map(labels)
    i = np.arange(2, 12)
    # centres of pixels (row i + 1, column i) and (row i, column i + 1), x right, y up
    x0, y0 = (i + 0.5) * MM, (n - 1.5 - i) * MM
    dx = dy = np.full(len(i), 1.0 * MM)
    assert not segments_hit(pmap, x0, y0, dx, dy, [1]).any()
    assert segments_separated(pmap, x0, y0, dx, dy, [1]).all()
    # along a pixel row, from column i - 1 to i + 1 through the void pixel (i, i): cut by both rules
    xr, yr, dxr, dyr = (i - 0.5) * MM, (n - 0.5 - i) * MM, np.full(len(i), 2 * MM), np.zeros(len(i))
    assert segments_hit(pmap, xr, yr, dxr, dyr, [1]).all()
    assert segments_separated(pmap, xr, yr, dxr, dyr, [1]).all()
    # beside the line: two neighbouring solid pixels of row i, columns i + 2 and i + 3: kept
    assert not segments_separated(pmap, (i + 2.5) * MM, yr, np.full(len(i), 1.0 * MM), dyr, [1]).any()
