"""Phase tagging of bonded packings, and the network statistics that need the bond graph.

:func:`tag_packing` gives each disk the phase of the pixel under its centre (the images module's
eq. (1) lookup), deletes void disks with their bonds, with the bond rule ``"void_cut"`` also cuts
the bonds whose path crosses a void pixel, with ``"separated"`` only those of them whose two disks
the void separates locally (the default; ``"centroid"`` is the method's pure centroid rule, which
keeps them all), and removes the clusters that do not span the periodic sample (islands, floating:
:mod:`toolkit.packing.spanning`). It keeps every spanning one: a network that void layers cut
into slabs keeps all its slabs, which carry the stretch along them and nothing across (the
report's :class:`~toolkit.span.Span` says so in one line); with no spanning cluster the largest
one is kept.

Why the bond path: a bond stands for the material between two disk centres. Under the centroid
rule only disks whose centre falls in a void are removed, so bonds bridge cracks and pore seams
thinner than a disk and the network carries load where the image has none (issue 22: 12 thin
cracks in a 30 GPa matrix left the DEM 27.8 % from the FFT tensor, against 0.8 % without them).
``"void_cut"`` samples the path at a quarter of the smaller pixel side
(:func:`toolkit.image.phase_map.segments_hit`).
A bond that clips the edge of a round pore, its two disks joined by solid round the clip, is cut by
``"void_cut"`` although the pore is already represented by its removed disks; ``"separated"`` keeps
it (:func:`toolkit.image.phase_map.segments_separated`).

Every function takes a whole packing or one rank's block of a distributed one
(:mod:`toolkit.mpi.blocks`, with its ``comm``); the results agree exactly, for any number of ranks.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from toolkit.errors import InputError
from toolkit.inputs.case import BOND_RULES as _CASE_BOND_RULES
from toolkit.mpi import blocks, reduce
from toolkit.packing.model import Packing
from toolkit.packing.spanning import spanning_clusters
from toolkit.span import Span

__all__ = [
    "tag_packing",
    "TagReport",
    "network_stats",
    "largest_cluster",
    "BOND_RULES",
    "BOND_CUTS",
    "void_bonds",
    "separated_bonds",
]

#: How bonds meet the voids (the case's ``[model] bond_rule``): ``"void_cut"`` cuts a bond whose
#: centre-to-centre segment crosses a void pixel; ``"separated"`` cuts such a bond only when the
#: void separates its two disks in the pixels round it; ``"centroid"`` (the method's rule) keeps
#: every bond between two solid disks.
BOND_RULES = _CASE_BOND_RULES


def network_stats(packing: Packing, comm=None) -> dict:
    """Coordination, rattler fraction (< 2 bonds) and fraction outside the largest cluster.

    Parameters
    ----------
    packing : Packing
        Whole, or this rank's block of a distributed packing (:mod:`toolkit.mpi.blocks`).
    comm : mpi4py communicator or None
        Needed for a distributed packing (collective then); ignored for a whole one.

    Returns
    -------
    dict
        ``coordination`` (mean bonds per disk), ``rattlers`` and ``disconnected`` (fractions of
        all disks), the same on every rank.
    """
    if packing.n == 0:
        return {"coordination": 0.0, "rattlers": 0.0, "disconnected": 0.0}
    if packing.part is None:
        per = packing.bonds_per_disk()
        return {
            "coordination": float(per.mean()),
            "rattlers": float(np.mean(per < 2)),
            "disconnected": float(1 - largest_cluster(packing).mean()),
        }
    _need_comm(comm, "network_stats")
    per = blocks.degrees(packing, comm)
    counts = np.array([np.sum(per < 2), np.sum(largest_cluster(packing, comm))], np.int64)
    rattlers, kept = (int(v) for v in reduce.total(counts, comm))
    return {
        "coordination": float(2 * packing.n_bonds / packing.n),
        "rattlers": float(rattlers / packing.n),
        "disconnected": float(1 - kept / packing.n),
    }


def largest_cluster(packing: Packing, comm=None) -> np.ndarray:
    """Mask of the disks (this rank's rows) in the largest bonded cluster.

    Clusters of equal size: the one holding the smallest global row wins, on every rank and for
    any number of ranks (the whole-packing labelling's choice too).

    Distributed packings (collective): components of the bonds with both ends on this rank are
    found locally; each is named by its smallest global row. Only the bonds that cross ranks go
    further: rank 0 receives the distinct (name, name) pairs they join, with the component sizes,
    merges them, picks the winner and sends each rank the names of its components that belong to
    it. That traffic grows with the rank boundaries when rows are spatially ordered (each rank a
    compact region); for any other order the result is the same, only the traffic is larger.
    """
    if packing.part is None:
        n, b = packing.n, packing.bonds
        labels = _components(n, b)
        return labels == np.argmax(np.bincount(labels))
    _need_comm(comm, "largest_cluster")
    rows, lo = packing.rows, packing.part.offset
    b = packing.bonds
    inside = b[:, 1] < lo + rows
    local = _components(rows, b[inside] - lo)
    # name of each local component: its smallest global row (labels come in order of first row)
    _, first = np.unique(local, return_index=True)
    sizes = np.bincount(local)
    name, size = first[local] + lo, sizes[local]
    cross = b[~inside]
    there = blocks.fetch(comm, packing, np.column_stack([name, size]), cross[:, 1])
    here = np.column_stack([name[cross[:, 0] - lo], size[cross[:, 0] - lo]])
    edges = np.unique(np.column_stack([here[:, 0], there[:, 0], here[:, 1], there[:, 1]]), axis=0)
    # this rank's best component as (size, -name), largest wins; one that crosses ranks may be
    # among them, but its merged cluster is larger, so it never wins in place of that cluster
    best = (0, 0)
    if len(sizes):
        k = np.lexsort((first, -sizes))[0]
        best = (int(sizes[k]), -int(first[k] + lo))
    gathered = reduce.gather_root((edges, best), comm)
    per_rank = None
    if reduce.is_root(comm):
        per_rank = _resolve([g[0] for g in gathered], [g[1] for g in gathered], packing.part.offsets)
    mine = reduce.scatter_root(per_rank, comm)
    return np.isin(name, mine)


def _components(n: int, bonds: np.ndarray) -> np.ndarray:
    """Connected-component label of each of ``n`` nodes (labels in order of the smallest node)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if n == 0:
        return np.zeros(0, np.int64)
    graph = coo_matrix((np.ones(len(bonds)), (bonds[:, 0], bonds[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _resolve(edges: list, best: list, offsets) -> list:
    """On rank 0: merge the crossing components, pick the winner, its component names per rank.

    ``edges[k]`` rows are (name a, name b, size a, size b) from rank k; ``best[k]`` is rank k's
    largest local component as (size, -name).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([np.asarray(x, np.int64).reshape(-1, 4) for x in edges])
    names, index = np.unique(e[:, :2], return_inverse=True)
    index = index.reshape(-1, 2)
    size = np.zeros(len(names), np.int64)
    size[index[:, 0]], size[index[:, 1]] = e[:, 2], e[:, 3]
    winner = max(best)
    members = np.zeros(0, np.int64)
    if len(names):
        m = len(names)
        graph = coo_matrix((np.ones(len(index)), (index[:, 0], index[:, 1])), shape=(m, m))
        _, merged = connected_components(graph, directed=False)
        total = np.bincount(merged, size)
        # names are sorted and labels come in order of first node: first member = smallest name
        lowest = names[np.unique(merged, return_index=True)[1]]
        k = np.lexsort((lowest, -total))[0]
        if (int(total[k]), -int(lowest[k])) > winner:
            members = names[merged == k]
            winner = None
    if winner is not None:
        members = np.array([-winner[1]], np.int64)
    owner = blocks.owner_of(members, offsets)
    return [members[owner == r] for r in range(len(offsets) - 1)]


def _need_comm(comm, what: str) -> None:
    if comm is None:
        raise ValueError(f"{what}: a distributed packing (part set) needs its communicator (comm)")


_largest_cluster = largest_cluster


@dataclass(frozen=True)
class TagReport:
    """What tagging did: fractions by image and by disk area, and what was removed."""

    image_fractions: dict[str, float]
    particle_fractions: dict[str, float]
    removed_void: int
    removed_disconnected: int
    n_before: int
    bonds_cut: int = 0  # bonds between solid disks cut by the bond rule (their path crosses a void)
    bond_rule: str = "separated"
    span: Span | None = None  # what the kept network spans (toolkit.span): its reason line, if any


def _bond_segments(packing: Packing, comm) -> tuple[np.ndarray, np.ndarray]:
    """Start (this rank's end, m, from the box corner) and minimum-image vector (m) of each of this
    rank's bonds, shape (n_bonds, 2) each; collective for a distributed packing (far ends fetched)."""
    b = packing.bonds
    xy = np.column_stack([packing.x - packing.box[0], packing.y - packing.box[2]])
    lo = 0 if packing.part is None else packing.part.offset
    near = xy[b[:, 0] - lo] if len(b) else np.zeros((0, 2))
    far = blocks.fetch(comm, packing, xy, b[:, 1]) if packing.part is not None else xy[b[:, 1]]
    far = np.asarray(far, np.float64).reshape(-1, 2)
    d = far - near
    lx, ly = packing.lengths
    d[:, 0] -= lx * np.round(d[:, 0] / lx)
    d[:, 1] -= ly * np.round(d[:, 1] / ly)
    return near, d


def void_bonds(packing: Packing, phase_map, void_idx, comm=None) -> np.ndarray:
    """Mask of this rank's bonds whose centre-to-centre segment crosses a pixel of ``void_idx``
    (the ``"void_cut"`` rule).

    The segment is the minimum image across the periodic box (a bond across the cell's edge is
    followed through the other side of the image). Collective for a distributed packing (the far
    ends on other ranks are fetched).
    """
    from toolkit.image.phase_map import segments_hit

    if len(void_idx) == 0:
        return np.zeros(len(packing.bonds), bool)
    near, d = _bond_segments(packing, comm)
    return segments_hit(phase_map, near[:, 0], near[:, 1], d[:, 0], d[:, 1], void_idx)


def separated_bonds(packing: Packing, phase_map, void_idx, comm=None) -> np.ndarray:
    """Mask of this rank's bonds whose two disks the pixels of ``void_idx`` separate locally (the
    ``"separated"`` rule).

    A bond (its segment: the minimum image) is cut only if, in the window of pixels round the
    segment, the solid pixel under one centre is not 4-connected to the one under the other
    (:func:`toolkit.image.phase_map.segments_separated`; only bonds with a void pixel in the box of
    their end pixels are tested): a crack across the bond cuts
    it, a pore edge it clips with solid round the clip does not (the pore's own disks are already
    gone). Collective for a distributed packing, as :func:`void_bonds`.
    """
    from toolkit.image.phase_map import segments_separated

    if len(void_idx) == 0:
        return np.zeros(len(packing.bonds), bool)
    near, d = _bond_segments(packing, comm)
    return segments_separated(phase_map, near[:, 0], near[:, 1], d[:, 0], d[:, 1], void_idx)


#: The mask function of each bond rule that cuts bonds between solid disks (``"centroid"`` cuts
#: none); each is collective for a distributed packing and gives the same mask on any ranks.
BOND_CUTS = {"void_cut": void_bonds, "separated": separated_bonds}


def _cut_bonds(
    packing: Packing, tagged: Packing, phase_map, void_idx, solid, comm, rule: str
) -> tuple[Packing, int]:
    """``tagged`` without the bonds that the rule's mask (:data:`BOND_CUTS`) cuts, and how many of
    them join two solid disks (the bonds of void disks go with their disks anyway; counted over
    all ranks)."""
    whole = packing.part is None
    cut = BOND_CUTS[rule](packing, phase_map, void_idx, comm)
    b = packing.bonds
    lo = 0 if whole else packing.part.offset
    far_solid = solid[b[:, 1]] if whole else blocks.fetch(comm, packing, solid, b[:, 1])
    n_cut = int((cut & solid[b[:, 0] - lo] & np.asarray(far_solid, bool)).sum())
    kept = b[~cut]
    part = None
    if not whole:
        part = replace(packing.part, bonds_total=int(reduce.total(len(kept), comm)))
        n_cut = int(reduce.total(n_cut, comm))
    return replace(tagged, bonds=kept, part=part), n_cut


def tag_packing(
    packing: Packing, phase_map, void: tuple | list = (), comm=None, *, bond_rule: str = "separated"
) -> tuple[Packing, TagReport]:
    """Phase of the pixel under each disk centre; void disks, void-crossing bonds, disconnected disks removed.

    Parameters
    ----------
    packing : Packing
        Bonded packing whose box coincides with the phase map's sample (corners at the origin).
    phase_map : toolkit.image.phase_map.PhaseMap
    void : names of void phases (disks there are deleted with their bonds).
    bond_rule : {"centroid", "void_cut", "separated"}
        ``"separated"`` (default): a bond whose segment between the two centres (minimum image)
        crosses a void is cut if the void separates its two disks in the pixels round the
        segment (:func:`separated_bonds`). ``"centroid"``: only the void disks' bonds go.
        ``"void_cut"``: every bond whose segment crosses a void pixel is cut.
    comm : mpi4py communicator or None
        Needed when ``packing`` is distributed (:mod:`toolkit.mpi.blocks`; collective then: every
        rank holds the whole phase map, tags its own rows and gets its block of the result).
        Ignored for a whole packing.

    Returns
    -------
    (Packing, TagReport)
        The tagged packing (``phase`` indices into its ``phase_names``: the phase map's names
        without the void phases; distributed like ``packing``) and the report (fractions over all
        phases, voids included; counts over all ranks, the same on every rank).

    Raises
    ------
    InputError
        When no solid disk remains (a pore phase covering everything); on every rank.
    """
    from toolkit.image.phase_map import phase_at

    whole = packing.part is None
    if not whole:
        _need_comm(comm, "tag_packing")
    if bond_rule not in BOND_RULES:
        raise InputError(f"tagging: bond_rule={bond_rule!r} must be one of {', '.join(BOND_RULES)}")
    names = tuple(phase_map.names)
    unknown = [v for v in void if v not in names]
    if unknown:
        raise InputError(f"tagging: void phase '{unknown[0]}' is not in the phase map ({', '.join(names)})")
    lx, ly = packing.lengths
    if not np.allclose((lx, ly), phase_map.size, rtol=1e-9):
        raise InputError(
            f"tagging: packing cell {lx:.6g} x {ly:.6g} m differs from the sample {phase_map.size[0]:.6g} x "
            f"{phase_map.size[1]:.6g} m"
        )
    phase = np.asarray(phase_at(phase_map, packing.x - packing.box[0], packing.y - packing.box[2]), np.int32)
    tagged = replace(packing, phase=phase, phase_names=names)
    area = np.pi * packing.radius**2
    per_phase = np.bincount(phase, weights=area, minlength=len(names))
    area_sum = area.sum()
    void_idx = [names.index(v) for v in void]
    solid = ~np.isin(phase, void_idx)
    n_void = int((~solid).sum())
    if not whole:
        sums = reduce.total(np.append(per_phase, area_sum), comm)
        per_phase, area_sum = sums[:-1], sums[-1]
        n_void = int(reduce.total(n_void, comm))
    particle_fractions = {n: float(a / area_sum) for n, a in zip(names, per_phase, strict=True)}
    if n_void == packing.n:
        raise InputError("tagging: void phases cover every disk; nothing solid is left to load")
    n_cut = 0
    if bond_rule in BOND_CUTS and void_idx:
        tagged, n_cut = _cut_bonds(packing, tagged, phase_map, void_idx, solid, comm, bond_rule)
    tagged = blocks.subset(tagged, solid, comm)
    # void phases hold no disk any more: drop them from the names so that every listed phase is solid
    solid_names = tuple(n for n in names if n not in void)
    remap = np.full(len(names), -1, np.int32)
    remap[[names.index(n) for n in solid_names]] = np.arange(len(solid_names), dtype=np.int32)
    tagged = replace(tagged, phase=remap[tagged.phase], phase_names=solid_names)
    keep, span = spanning_clusters(tagged, comm)
    removed = int((~keep).sum())
    if not whole:
        removed = int(reduce.total(removed, comm))
    tagged = blocks.subset(tagged, keep, comm)
    report = TagReport(
        image_fractions=dict(phase_map.fractions),
        particle_fractions=particle_fractions,
        removed_void=n_void,
        removed_disconnected=removed,
        n_before=packing.n,
        bonds_cut=n_cut,
        bond_rule=bond_rule,
        span=span,
    )
    meta = dict(tagged.meta)
    meta["tagging"] = {
        "removed_void": report.removed_void,
        "removed_disconnected": removed,
        "bonds_cut": n_cut,
        "bond_rule": bond_rule,
        "span": span.to_dict(),
        "particle_fractions": particle_fractions,
        "image_fractions": report.image_fractions,
    }
    return replace(tagged, meta=meta), report
