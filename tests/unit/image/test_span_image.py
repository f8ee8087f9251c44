"""What the solid of a periodic phase image spans (toolkit.image.span_image, issue 22).

The solid is the non-void pixels joined by edges; each test draws a periodic image whose span is
known by construction (row 0 is the top of the sample, y up).
"""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.fullfield.solver import solve_effective
from toolkit.image.phase_map import PhaseMap
from toolkit.image.shapes import periodic_domains
from toolkit.image.span_image import image_span, solid_span

N = 16
NAMES = ("rock", "pore")
SIZE = (1e-2, 1e-2)


def pmap(void_mask, size=SIZE) -> PhaseMap:
    return PhaseMap(np.asarray(void_mask, np.int32), NAMES, size)


def band(n, a, b, levels) -> np.ndarray:
    """Pixels (i, j) with ``(a i + b j) mod n`` in ``levels``: a band winding (a, b) (x right, y up)."""
    i, j = np.mgrid[0:n, 0:n]
    return np.isin((a * i + b * j) % n, list(levels))


def test_a_round_pore_leaves_a_solid_spanning_both_ways():
    i, j = np.mgrid[0:N, 0:N]
    s = image_span(pmap((i - 7.5) ** 2 + (j - 7.5) ** 2 < 16), ["pore"])
    assert s.rank == 2 and s.spans_x and s.spans_y
    assert s.reason() is None and s.what == "solid"


@pytest.mark.parametrize("rows", [[5], [5, 6, 7], [0, N - 1]], ids=["1px", "3px", "across_the_edge"])
def test_a_horizontal_void_layer_leaves_a_solid_spanning_only_x(rows):
    void = np.zeros((N, N), bool)
    void[rows] = True
    s = image_span(pmap(void), ["pore"])
    assert s.rank == 1 and s.direction == (1, 0) and s.angle == 0.0
    assert s.spans_x and not s.spans_y
    assert s.reason() == "the solid does not span the sample in y: C22 = C33 = C12 = 0, only C11 is carried"


def test_two_void_layers_give_two_slabs_along_x():
    void = np.zeros((N, N), bool)
    void[[2, 9]] = True
    assert periodic_domains(~void).count == 2
    assert image_span(pmap(void), ["pore"]).direction == (1, 0)


def test_a_vertical_void_layer_leaves_a_solid_spanning_only_y():
    void = np.zeros((N, N), bool)
    void[:, 3:5] = True
    s = image_span(pmap(void), ["pore"])
    assert s.direction == (0, 1) and s.angle == 90.0 and not s.spans_x and s.spans_y
    assert "does not span the sample in x: C11 = C33 = C12 = 0" in s.reason()


def test_an_inclined_void_band_leaves_a_solid_along_1_1():
    s = image_span(pmap(band(N, 1, 1, [4, 5])), ["pore"])
    assert s.rank == 1 and s.direction == (1, 1) and s.angle == pytest.approx(45.0)
    assert "only along (1, 1) cells (45.0 deg)" in s.reason()


def test_a_2_1_void_band_two_levels_wide_cuts_the_solid_and_one_level_does_not():
    # edge steps change a i + b j by +-1 (x) or +-2 (y): two levels block them, one does not
    s = image_span(pmap(band(N, 2, 1, [4, 5])), ["pore"])
    assert s.direction == (2, 1) and s.angle == pytest.approx(np.degrees(np.arctan2(1, 2)))
    assert image_span(pmap(band(N, 2, 1, [4])), ["pore"]).rank == 2


def test_the_direction_follows_the_physical_cell_on_a_non_square_sample():
    s = image_span(pmap(band(N, 1, 1, [4, 5]), size=(2e-2, 1e-2)), ["pore"])
    assert s.direction == (1, 1) and s.angle == pytest.approx(np.degrees(np.arctan2(1, 2)))


def test_a_void_line_joined_only_at_corners_cuts_the_edge_connected_solid():
    """A one-pixel anti-diagonal: the void pixels touch only at corners (islands under edge
    connectivity), yet the solid pixels on either side of the line also touch only at corners,
    so with edges the solid is one band along (1, 1). That is what the FFT solves (a corner
    contact carries no load): across the line the stiffness is 0 to solver tolerance, along it
    not. With corner connectivity the solid would wrongly span both ways."""
    void = band(N, 1, 1, [0])
    assert all(not w for w in periodic_domains(void, connectivity=1).windings)  # void: islands
    s = image_span(pmap(void), ["pore"])
    assert s.rank == 1 and s.direction == (1, 1)
    assert solid_span(~void, SIZE).rank == 1
    assert len(periodic_domains(~void, connectivity=2).windings[0]) == 2  # corners: rank 2

    r = solve_effective(void.astype(np.int32), [30e9, 0.0], [18e9, 0.0])
    fr = s.frame(r.C)
    assert fr["along"] > 1e9
    assert max(abs(fr["across"]), abs(fr["shear"]), fr["coupling"]) <= 1e-6 * fr["along"]


def test_islands_only_and_all_void_have_rank_zero():
    solid = np.zeros((N, N), bool)
    solid[2:5, 2:5] = solid[9:12, 8:14] = True
    s = image_span(pmap(~solid), ["pore"])
    assert s.rank == 0 and not s.spans_x and not s.spans_y
    assert s.reason() == "the solid does not span the sample in x or in y: C = 0 (nothing carries load)"
    assert image_span(pmap(np.ones((N, N), bool)), ["pore"]).rank == 0


def test_void_names_select_the_solid():
    void = np.zeros((N, N), bool)
    void[5] = True
    assert image_span(pmap(void), []).rank == 2  # no void phase: all solid
    assert image_span(pmap(void), "pore").rank == 1  # a single name
    assert image_span(PhaseMap(np.zeros((N, N), np.int32), NAMES, SIZE), ["pore"]).rank == 2  # absent
    with pytest.raises(InputError, match="void phase 'crack' is not a phase of the image"):
        image_span(pmap(void), ["crack"])


def test_to_dict_is_json_ready():
    import json

    void = np.zeros((N, N), bool)
    void[5] = True
    d = image_span(pmap(void), ["pore"]).to_dict()
    assert d["rank"] == 1 and d["direction"] == [1, 0] and d["spans_y"] is False
    json.dumps(d, allow_nan=False)
