"""Tagging and bond-graph statistics (toolkit.tagging) on whole and distributed packings.

The graphs are built directly (no LAMMPS): a periodic triangular lattice that spans the cell and
crosses the periodic edges and every rank boundary, small bonded islands and lone disks scattered
through the row order, two clusters joined only by a chain whose bonds cross ranks, an exact tie,
and random geometric graphs near percolation, in spatial and in random row order. Under mpirun
the distributed results must equal the whole-packing ones exactly: counts, kept disks (same rows
in the same order), bonds after renumbering; particle fractions (sums in another order) to 1e-12.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import run_mpi_script

from toolkit.errors import InputError
from toolkit.packing.lattice import triangular_lattice
from toolkit.packing.model import Packing, Part
from toolkit.tagging import _largest_cluster, largest_cluster, network_stats, tag_packing

SPACING = 1e-3


def _renumbered(packing: Packing, order: np.ndarray) -> Packing:
    """``packing`` with its rows in ``order`` (row k of the result is row ``order[k]``)."""
    new = np.empty(len(order), np.int64)
    new[order] = np.arange(len(order))
    b = np.sort(new[packing.bonds], axis=1) if len(packing.bonds) else packing.bonds
    return Packing(
        x=packing.x[order],
        y=packing.y[order],
        radius=packing.radius[order],
        box=packing.box,
        bonds=b[np.lexsort((b[:, 1], b[:, 0]))],
        phase=packing.phase[order],
        phase_names=packing.phase_names,
        meta=dict(packing.meta),
    )


def lattice_with_islands(nx: int = 24, ny: int = 20, seed: int = 0, shuffle: bool = False) -> Packing:
    """Triangular lattice (spatial row order: rows along x, then y) plus islands in its gaps.

    Islands: chains of 1, 1, 2, 3 and 7 disks at random places in the cell and in the row order
    (so an island may itself cross a rank boundary). ``shuffle``: all rows in random order.
    """
    lat = triangular_lattice(nx, ny, SPACING)
    rng = np.random.default_rng(seed)
    sizes = [1, 1, 2, 3, 7]
    m = sum(sizes)
    n = lat.n + m
    slots = np.sort(rng.choice(n, m, replace=False))
    is_island = np.zeros(n, bool)
    is_island[slots] = True
    lat_rows = np.flatnonzero(~is_island)
    lx, ly = lat.lengths
    x, y = np.empty(n), np.empty(n)
    x[lat_rows], y[lat_rows] = lat.x, lat.y
    x[slots], y[slots] = rng.uniform(0, lx, m), rng.uniform(0, ly, m)
    bonds = [lat_rows[lat.bonds]]
    start = 0
    for s in sizes:
        members = slots[start : start + s]
        bonds.append(np.column_stack([members[:-1], members[1:]]))
        start += s
    b = np.sort(np.concatenate(bonds), axis=1)
    whole = Packing(
        x=x, y=y, radius=np.full(n, SPACING / 2), box=lat.box, bonds=b[np.lexsort((b[:, 1], b[:, 0]))]
    )
    return _renumbered(whole, rng.permutation(n)) if shuffle else whole


def _grid(rows: np.ndarray, w: int) -> np.ndarray:
    """Bonds of a w-wide grid graph on the given rows (row k at column k % w, line k // w)."""
    k = np.arange(len(rows))
    right = k[(k % w < w - 1) & (k + 1 < len(rows))]
    up = k[k + w < len(rows)]
    return np.concatenate(
        [np.column_stack([rows[right], rows[right + 1]]), np.column_stack([rows[up], rows[up + w]])]
    )


def _graph_packing(n: int, bonds: list, seed: int = 1) -> Packing:
    rng = np.random.default_rng(seed)
    b = np.sort(np.concatenate(bonds), axis=1)
    b = b[np.lexsort((b[:, 1], b[:, 0]))]
    return Packing(
        x=rng.uniform(0, 1, n), y=rng.uniform(0, 1, n), radius=np.full(n, 0.01), box=(0, 1, 0, 1), bonds=b
    )


def bridged() -> Packing:
    """A (rows 0-199) and B (rows 505-704) joined only by a 5-disk chain (rows 200-204); C (rows
    205-504) is larger than A or B alone, smaller than A + chain + B. The chain's bond into B crosses
    from the first rank to the last for 2 and 3 ranks."""
    a, chain, c, b = np.arange(0, 200), np.arange(200, 205), np.arange(205, 505), np.arange(505, 705)
    path = np.concatenate([[a[-1]], chain, [b[0]]])
    return _graph_packing(
        705, [_grid(a, 10), _grid(c, 15), _grid(b, 10), np.column_stack([path[:-1], path[1:]])]
    )


def tied() -> Packing:
    """Three clusters of 60 disks: X = row 0 and rows 141-199 (crosses ranks), Y = rows 1-60 (on the
    first rank alone), Z = rows 61-90 and 111-140 (crosses ranks); rows 91-110 lone disks. X holds the
    smallest row, so X wins, though the first rank's largest piece is Y."""
    x_rows = np.concatenate([[0], np.arange(141, 200)])
    z_rows = np.concatenate([np.arange(61, 91), np.arange(111, 141)])
    return _graph_packing(200, [_grid(x_rows, 10), _grid(np.arange(1, 61), 10), _grid(z_rows, 10)])


def geometric(n: int = 1500, degree: float = 4.0, seed: int = 2, shuffle: bool = False) -> Packing:
    """Random geometric graph in a periodic unit cell near the percolation threshold (many clusters),
    rows in y order (compact stripes per rank) or shuffled."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, 1, n), rng.uniform(0, 1, n)
    order = rng.permutation(n) if shuffle else np.argsort(y)
    x, y = x[order], y[order]
    d = np.sqrt(degree / (np.pi * n))
    b = cKDTree(np.column_stack([x, y]), boxsize=1.0).query_pairs(d, output_type="ndarray")
    return Packing(x=x, y=y, radius=np.full(n, d / 2), box=(0, 1, 0, 1), bonds=np.sort(b, axis=1))


def graphs() -> dict:
    return {
        "lattice": lattice_with_islands(),
        "lattice_shuffled": lattice_with_islands(shuffle=True),
        "bridged": bridged(),
        "tied": tied(),
        "geometric": geometric(),
        "geometric_shuffled": geometric(shuffle=True),
    }


def stripes(packing: Packing):
    """Phase map on the packing's cell: pore columns 0-1 and 5 of 12 (solid splits into a 3- and a
    6-column strip, both spanning y), phases a / b alternating by pixel row."""
    from toolkit.image.phase_map import phase_map_from_array

    raw = np.where(np.arange(6)[:, None] % 2 == 0, 1, 2) * np.ones((6, 12), int)
    raw[:, [0, 1, 5]] = 0
    return phase_map_from_array(raw, {"pore": 0, "a": 1, "b": 2}, packing.lengths)


def thin_crack(packing: Packing):
    """Phase map on the packing's cell, 0.25 mm pixels: one pore column at x in [11.25, 11.5) mm,
    between the lattice's disk centres (multiples of 0.5 mm), cutting the bonds across it."""
    from toolkit.image.phase_map import phase_map_from_array

    lx, ly = packing.lengths
    nx = int(round(lx / 0.25e-3))
    raw = np.ones((8, nx), int)
    raw[:, 45] = 0
    return phase_map_from_array(raw, {"pore": 0, "a": 1}, packing.lengths)


# -- one rank: unchanged results ---------------------------------------------------------------------


def test_whole_packing_statistics():
    lat = triangular_lattice(8, 6, SPACING)
    assert network_stats(lat) == {"coordination": 6.0, "rattlers": 0.0, "disconnected": 0.0}
    p = lattice_with_islands()
    stats = network_stats(p, None)
    assert stats["disconnected"] == pytest.approx(14 / p.n, rel=1e-12)
    assert stats["rattlers"] == pytest.approx(8 / p.n, rel=1e-12)  # 2 lone disks, 2 ends of 3 chains
    assert stats["coordination"] == pytest.approx(2 * p.n_bonds / p.n, rel=1e-15)
    assert _largest_cluster is largest_cluster
    keep = largest_cluster(bridged())
    assert keep.sum() == 405 and keep[:205].all() and not keep[205:505].any()
    keep = largest_cluster(tied())
    assert keep[0] and keep.sum() == 60 and not keep[1:141].any()


def test_whole_tagging_keeps_every_spanning_strip():
    """Pore columns 0-1 and 5 of 12 cut the lattice into a 3- and a 6-column strip, both spanning y:
    both carry load along y, so both are kept (the islands go), and the span says nothing spans x."""
    p = lattice_with_islands()
    tagged, report = tag_packing(p, stripes(p), void=["pore"])
    assert tagged.phase_names == ("a", "b")
    column = np.floor(tagged.x / p.lengths[0] * 12).astype(int)
    assert set(np.unique(column)) == {2, 3, 4, 6, 7, 8, 9, 10, 11}
    assert report.n_before == p.n and tagged.n == p.n - report.removed_void - report.removed_disconnected
    assert 0 < report.removed_disconnected <= 14  # islands (1 + 1 + 2 + 3 + 7 disks) not in a pore
    assert report.span.rank == 1 and report.span.direction == (0, 1)
    assert report.span.reason().startswith("the bonded network does not span the sample in x: C11 = C33")
    assert tagged.meta["tagging"]["span"]["spans_y"] and not tagged.meta["tagging"]["span"]["spans_x"]
    assert network_stats(tagged)["disconnected"] > 0  # two clusters: the smaller strip is outside the largest


def test_a_distributed_packing_needs_its_communicator():
    p = lattice_with_islands()
    # a part as one rank of two would hold it (no MPI needed to build it)
    part = Part(
        offsets=(0, p.n, 2 * p.n),
        rank=0,
        bonds_total=len(p.bonds),
        radius_sum=1.0,
        radius_sq_sum=1.0,
        radius_max=1.0,
    )
    d = Packing(x=p.x, y=p.y, radius=p.radius, box=p.box, bonds=p.bonds, part=part)
    for call in (lambda: network_stats(d), lambda: largest_cluster(d), lambda: tag_packing(d, stripes(p))):
        with pytest.raises(ValueError, match="needs its communicator"):
            call()


def test_pores_everywhere_is_an_error_on_the_whole_packing():
    from toolkit.image.phase_map import phase_map_from_array

    p = lattice_with_islands()
    pmap = phase_map_from_array(np.zeros((2, 2), int), {"pore": 0}, p.lengths)
    with pytest.raises(InputError, match="void phases cover every disk"):
        tag_packing(p, pmap, void=["pore"])


# -- under mpirun: distributed == whole --------------------------------------------------------------

SCRIPT = r"""
import json, sys
import numpy as np
from mpi4py import MPI
sys.path.insert(0, "TESTS")
import test_tagging as t
from toolkit.mpi import blocks
from toolkit.errors import InputError
from toolkit.image.phase_map import phase_map_from_array
from toolkit.tagging import largest_cluster, network_stats, tag_packing

comm = MPI.COMM_WORLD
out = {}

def all_ok(flag):
    return comm.allreduce(int(bool(flag)), op=MPI.MIN) == 1

def gathered(a):   # test only: the reference comparison needs every row
    return np.concatenate(comm.allgather(np.asarray(a)))

def sorted_bonds(b):
    return b[np.lexsort((b[:, 1], b[:, 0]))]

for name, whole in t.graphs().items():
    p = blocks.distribute(whole, comm)
    keep = largest_cluster(p, comm)
    ref = largest_cluster(whole)
    out[name + ":cluster"] = all_ok(np.array_equal(keep, ref[blocks.global_rows(p)]))
    out[name + ":kept"] = int(comm.allreduce(int(keep.sum())))
    out[name + ":stats"] = all_ok(network_stats(p, comm) == network_stats(whole))
    # crossing bonds exist (the case exercises the merge)
    out[name + ":crossing"] = comm.allreduce(int(np.sum(p.bonds[:, 1] >= p.part.offset + p.rows)))

cases = [("lattice", t.lattice_with_islands(), ["pore"], t.stripes, "centroid"),
         ("lattice_none", t.lattice_with_islands(), [], t.stripes, "centroid"),
         ("lattice_shuffled", t.lattice_with_islands(shuffle=True), ["pore"], t.stripes, "void_cut"),
         ("lattice_crack", t.lattice_with_islands(shuffle=True), ["pore"], t.thin_crack, "void_cut")]
for name, whole, void, make_map, rule in cases:
    pmap = make_map(whole)
    ref, ref_report = tag_packing(whole, pmap, void, bond_rule=rule)
    got, report = tag_packing(blocks.distribute(whole, comm), pmap, void, comm, bond_rule=rule)
    same = all(np.array_equal(gathered(getattr(got, k)), getattr(ref, k)) for k in ("x", "y", "radius"))
    same = same and np.array_equal(gathered(got.phase), ref.phase)
    bonds = sorted_bonds(np.concatenate(comm.allgather(got.bonds)))
    same = same and np.array_equal(bonds, sorted_bonds(ref.bonds))
    same = same and got.n == ref.n and got.n_bonds == ref.n_bonds and got.phase_names == ref.phase_names
    same = same and (got.part is not None)
    fr = all(abs(report.particle_fractions[k] - v) <= 1e-12 * max(v, 1e-300)
             for k, v in ref_report.particle_fractions.items())
    counts = (report.removed_void, report.removed_disconnected, report.n_before, report.bonds_cut) == (
        ref_report.removed_void, ref_report.removed_disconnected, ref_report.n_before, ref_report.bonds_cut)
    counts_of = lambda m: {k: v for k, v in m["tagging"].items() if k != "particle_fractions"}
    meta = set(got.meta) == set(ref.meta) and counts_of(got.meta) == counts_of(ref.meta)
    meta = meta and set(got.meta["tagging"]["particle_fractions"]) == set(ref_report.particle_fractions)
    out[name + ":tag"] = all_ok(same and fr and counts and meta
                                and report.image_fractions == ref_report.image_fractions)
    out[name + ":counts"] = [report.removed_void, report.removed_disconnected, got.n, report.bonds_cut]
    out[name + ":tagged_stats"] = all_ok(network_stats(got, comm) == network_stats(ref))

pmap = phase_map_from_array(np.zeros((2, 2), int), {"pore": 0}, t.lattice_with_islands().lengths)
try:
    tag_packing(blocks.distribute(t.lattice_with_islands(), comm), pmap, ["pore"], comm)
    raised = 0
except InputError as e:
    raised = int("void phases cover every disk" in str(e))
out["error_on_every_rank"] = comm.allreduce(raised)
if comm.Get_rank() == 0:
    print(json.dumps(out))
"""


@pytest.mark.parametrize("ranks", [2, 3])
def test_distributed_equals_whole(tmp_path, ranks):
    proc = run_mpi_script(SCRIPT.replace("TESTS", str(Path(__file__).parent)), tmp_path, ranks=ranks)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for name, whole in graphs().items():
        assert out[name + ":cluster"] == 1, name
        assert out[name + ":stats"] == 1, name
        assert out[name + ":kept"] == int(largest_cluster(whole).sum()), name
        assert out[name + ":crossing"] > 0, name
    assert out["bridged:kept"] == 405 and out["tied:kept"] == 60
    for name in ("lattice", "lattice_none", "lattice_shuffled", "lattice_crack"):
        assert out[name + ":tag"] == 1, name
        assert out[name + ":tagged_stats"] == 1, name
    assert out["lattice_none:counts"][:2] == [0, 14]
    assert out["lattice:counts"][0] > 0 and out["lattice:counts"][1] > 0
    assert out["lattice_crack:counts"][3] > 0  # bonds cut by the thin crack, across ranks too
    assert out["error_on_every_rank"] == ranks


def test_thin_crack_cuts_the_bonds_across_it():
    """The lattice's bonds across a 1-px pore column between disk centres are cut (void_cut rule),
    kept under the centroid rule; no disk sits in the column."""
    whole = lattice_with_islands()
    pmap = thin_crack(whole)
    cut, report = tag_packing(whole, pmap, ["pore"], bond_rule="void_cut")
    kept, centroid = tag_packing(whole, pmap, ["pore"], bond_rule="centroid")
    assert report.removed_void == centroid.removed_void
    assert report.bonds_cut > 0 and centroid.bonds_cut == 0
    assert cut.n_bonds < kept.n_bonds
