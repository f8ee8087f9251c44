"""Which bonded clusters span the periodic cell (toolkit.packing.spanning): winding rank and direction.

Graphs are exact: triangular lattices of touching disks (every cluster's windings follow from
which bonds were removed) and square grids built by hand, so every expected rank, direction and
kept set is known without tolerance.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from toolkit.packing.lattice import triangular_lattice
from toolkit.packing.model import Packing
from toolkit.packing.spanning import spanning_clusters, wound_components


def _cut(p: Packing, crossing) -> Packing:
    """``p`` without the bonds for which ``crossing(near, far_minimum_image)`` is true."""
    xy = np.column_stack([p.x, p.y])
    d = xy[p.bonds[:, 1]] - xy[p.bonds[:, 0]]
    L = np.asarray(p.lengths)
    d -= L * np.round(d / L)
    near = xy[p.bonds[:, 0]]
    return replace(p, bonds=p.bonds[~crossing(near, near + d)])


def _grid(n: int, steps) -> Packing:
    """n x n nodes at pixel centres of a unit-spaced periodic grid, bonded along ``steps``."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    idx = (i * n + j).ravel()
    bonds = [np.column_stack([idx, (((i + a) % n) * n + (j + b) % n).ravel()]) for a, b in steps]
    x, y = (i.ravel() + 0.5), (j.ravel() + 0.5)
    return Packing(x=x, y=y, radius=np.full(n * n, 0.5), box=(0.0, n, 0.0, n), bonds=np.concatenate(bonds))


def test_a_whole_lattice_spans_in_2d():
    p = triangular_lattice(8, 8)
    keep, span = spanning_clusters(p)
    assert keep.all() and span.rank == 2 and span.reason() is None
    assert span.spans_x and span.spans_y


def test_a_lattice_cut_across_y_keeps_both_slabs_along_x():
    """Bonds crossing y = Ly/2 and the cell's y edge removed: two slabs, each winding along x."""
    p = triangular_lattice(8, 8)
    ly = p.lengths[1]
    keep, span = spanning_clusters(
        _cut(p, lambda a, b: ((a[:, 1] < ly / 2) != (b[:, 1] < ly / 2)) | (b[:, 1] < 0))
    )
    assert keep.all()  # both slabs kept
    assert span.rank == 1 and span.direction == (1, 0) and span.angle == 0.0
    assert span.spans_x and not span.spans_y
    assert span.reason() == (
        "the bonded network does not span the sample in y: C22 = C33 = C12 = 0, only C11 is carried"
    )


def test_a_lattice_cut_across_x_spans_only_y():
    p = triangular_lattice(8, 8)
    lx = p.lengths[0]
    keep, span = spanning_clusters(_cut(p, lambda a, b: (a[:, 0] < lx / 2) != (b[:, 0] < lx / 2)))
    assert keep.all() and span.rank == 1 and span.direction == (0, 1) and span.angle == 90.0
    assert "does not span the sample in x" in span.reason()


def test_diagonal_chains_wind_along_one_one():
    """Bonds only to the (+1, +1) neighbour of a 6 x 6 grid: six chains, each winding along (1, 1)."""
    keep, span = spanning_clusters(_grid(6, [(1, 1)]))
    assert keep.all() and span.rank == 1 and span.direction == (1, 1) and span.angle == 45.0
    assert span.reason().startswith("the bonded network spans the sample only along (1, 1) cells (45.0 deg)")
    # (2, 1) steps on a 6 x 6 grid: chains winding along the primitive (2, 1)
    keep, span = spanning_clusters(_grid(6, [(2, 1)]))
    assert span.rank == 1 and span.direction == (2, 1)


def test_islands_only_keep_the_largest_and_span_nothing():
    """Chains of 3 and 2 disks that never wind: rank 0, the larger kept, C = 0 in the reason."""
    x = np.array([1.0, 2.0, 3.0, 6.0, 7.0])
    p = Packing(
        x=x,
        y=np.full(5, 5.0),
        radius=np.full(5, 0.5),
        box=(0.0, 10.0, 0.0, 10.0),
        bonds=np.array([[0, 1], [1, 2], [3, 4]]),
    )
    keep, span = spanning_clusters(p)
    assert keep.tolist() == [True, True, True, False, False]
    assert span.rank == 0 and "C = 0" in span.reason()


def test_offsets_unwrap_every_tree_edge():
    """The unwrapped positions p + o L of every bond's ends differ by the minimum image (or by a
    winding, on the cycles), for a lattice with its bonds across the cell's edges."""
    p = triangular_lattice(6, 6)
    xy = np.column_stack([p.x, p.y])
    L = np.asarray(p.lengths)
    shift = np.rint((xy[p.bonds[:, 1]] - xy[p.bonds[:, 0]]) / L).astype(int)
    labels, off, windings = wound_components(p.n, p.bonds, shift)
    u = xy + off * L
    d = u[p.bonds[:, 1]] - u[p.bonds[:, 0]]
    bond = 2 * p.mean_radius  # touching disks: every minimum image is one spacing long
    assert np.allclose(np.hypot(*(d - L * np.round(d / L)).T), bond, rtol=1e-9)
    direct = np.isclose(np.hypot(*d.T), bond, rtol=1e-9)
    # every tree edge (n - 1 of them) is direct once unwrapped; the others close the cycles
    assert direct.sum() >= p.n - 1 and (~direct).sum() > 0
    assert set(labels) == {0} and len(windings) == 1 and len(windings[0]) >= 2
