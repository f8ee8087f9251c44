"""The bonded network's clusters with their windings: which ones span the periodic sample.

A bond joins two disks by their minimum image across the periodic cell. Following bonds from
disk to disk, a closed path may come back to the start in another periodic copy of it: the
cluster then *winds* around the torus by that integer cell vector (``(cx, cy)``, x right, y up).
Each cluster's winding vectors span a lattice of rank 0 (an island, floating), 1 (a slab along
one direction: it carries only the stretch along it) or 2 (the network spans the sample in 2D);
see :mod:`toolkit.span` for what each means for the stiffness.

How (:func:`wound_components`, one routine for any graph with integer edge shifts): the bond's
shift is ``s = round((p_j - p_i) / L)``, so that ``p_j - s L`` is j's minimum image next to i.
A breadth-first tree of each component (scipy.sparse.csgraph, from a virtual root joined to the
first node of every component) gives every node a cell offset ``o`` unwrapping it: ``o_j = o_i - s``
along tree edges, summed to the root by pointer jumping (``log2`` of the tree depth numpy steps).
Every other edge then closes a cycle whose mismatch ``o_i - s - o_j`` is a winding of its
component. Distributed packings (collective) run the same routine twice: on each rank's own
bonds, then on rank 0 over the graph whose nodes are the ranks' local components and whose edges
are the bonds that cross ranks, each with the shift between the two components' offsets (the
traffic is that of :func:`toolkit.tagging.largest_cluster`: the rank boundaries, not the disks).

:func:`spanning_clusters` keeps every cluster that spans (rank >= 1: one of rank 2, or parallel
slabs of rank 1; a cluster of rank 2 and one of rank 1 cannot both exist on a torus). When none
spans, the largest cluster is kept, and the span says that nothing carries load.
"""

from __future__ import annotations

import numpy as np

from toolkit.mpi import blocks, reduce
from toolkit.packing.model import Packing
from toolkit.span import Span, lattice_rank, span_of

__all__ = ["wound_components", "spanning_clusters", "bond_shifts"]


def bond_shifts(packing: Packing, comm=None) -> np.ndarray:
    """Integer cell shift ``round((p_j - p_i) / L)`` of each of this rank's bonds (M, 2), x and y."""
    b = packing.bonds
    xy = np.column_stack([packing.x, packing.y])
    lo = 0 if packing.part is None else packing.part.offset
    near = xy[b[:, 0] - lo] if len(b) else np.zeros((0, 2))
    far = blocks.fetch(comm, packing, xy, b[:, 1]) if packing.part is not None else xy[b[:, 1]]
    d = np.asarray(far, np.float64).reshape(-1, 2) - near
    return np.rint(d / np.asarray(packing.lengths)).astype(np.int64)


def wound_components(n: int, edges: np.ndarray, shift: np.ndarray):
    """Components of a graph on a torus with their unwrapping offsets and winding vectors.

    Parameters
    ----------
    n : int
        Nodes.
    edges : (M, 2) int
        Edges ``(i, j)``.
    shift : (M, 2) int
        Cell shift of each edge: node j seen from node i sits at ``p_j - shift`` cells.

    Returns
    -------
    labels : (n,) int64
        Component of each node (numbered in order of their smallest node).
    offsets : (n, 2) int64
        Cell offset of each node that unwraps its component (the first node of each: 0).
    windings : list of list of (int, int)
        Per component, the distinct mismatches of the edges that close cycles around the torus.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    shift = np.asarray(shift, np.int64).reshape(-1, 2)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2), np.int64), []
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    labels = labels.astype(np.int64)
    first = np.unique(labels, return_index=True)[1]
    # a virtual root n joined to every component's first node: one tree for the whole forest
    rows = np.concatenate([edges[:, 0], edges[:, 1], np.full(count, n)])
    cols = np.concatenate([edges[:, 1], edges[:, 0], first])
    tree = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n + 1, n + 1)).tocsr()
    _, pred = breadth_first_order(tree, n, directed=True, return_predecessors=True)
    pred = pred[:n].astype(np.int64)
    # the shift of each tree edge pred -> node: look the edge up in either orientation
    key = np.concatenate([edges[:, 0] * (n + 1) + edges[:, 1], edges[:, 1] * (n + 1) + edges[:, 0]])
    val = np.concatenate([shift, -shift])
    order = np.argsort(key, kind="stable")
    key, val = key[order], val[order]
    step = np.zeros((n, 2), np.int64)
    child = np.flatnonzero(pred != n)
    at = np.searchsorted(key, pred[child] * (n + 1) + child)
    step[child] = -val[at]  # o_node = o_pred - s(pred, node)
    # pointer jumping: offset = sum of the steps up to the component's first node
    up = np.where(pred == n, np.arange(n), pred)
    off = step.copy()
    while True:
        nxt = up[up]
        if np.array_equal(nxt, up):
            break
        off = off + np.where((up != np.arange(n))[:, None], off[up], 0)
        up = nxt
    off = off + np.where((up != np.arange(n))[:, None], off[up], 0)
    mismatch = off[edges[:, 0]] - shift - off[edges[:, 1]] if len(edges) else np.zeros((0, 2), np.int64)
    windings: list[list[tuple[int, int]]] = [[] for _ in range(count)]
    wound = np.flatnonzero(np.any(mismatch != 0, axis=1))
    if len(wound):
        pairs = np.unique(np.column_stack([labels[edges[wound, 0]], mismatch[wound]]), axis=0)
        for c, a, b in pairs:
            windings[int(c)].append((int(a), int(b)))
    return labels, off, windings


def _keep_spanning(sizes: np.ndarray, windings: list) -> tuple[np.ndarray, list]:
    """Which components to keep (every spanning one, else the largest) and their windings."""
    ranks = np.array([lattice_rank(w) for w in windings], np.int64)
    keep = ranks >= 1
    if not keep.any():
        keep = np.zeros(len(sizes), bool)
        if len(sizes):
            keep[int(np.argmax(sizes))] = True
    kept = [w for c in np.flatnonzero(keep) for w in windings[c]]
    return keep, kept


def spanning_clusters(
    packing: Packing, comm=None, *, what: str = "bonded network"
) -> tuple[np.ndarray, Span]:
    """Mask of this rank's disks in the clusters that span the sample, and the network's :class:`Span`.

    Every cluster of winding rank >= 1 is kept (module notes); when none spans, the largest one
    (ties: the one holding the smallest global row), whose span is then of rank 0. Collective for a
    distributed packing; the same mask and span for any number of ranks.
    """
    lengths = packing.lengths
    if packing.part is None:
        labels, _, windings = wound_components(packing.n, packing.bonds, bond_shifts(packing))
        keep, kept = _keep_spanning(np.bincount(labels, minlength=len(windings)), windings)
        return keep[labels], span_of(kept, lengths, what)
    blocks.require_comm(packing, comm, "spanning_clusters")
    rows, lo = packing.rows, packing.part.offset
    b = packing.bonds
    s = bond_shifts(packing, comm)
    inside = b[:, 1] < lo + rows
    inside &= b[:, 1] >= lo
    labels, off, windings = wound_components(rows, b[inside] - lo, s[inside])
    count = len(windings)
    first = np.unique(labels, return_index=True)[1]
    name = first + lo  # each local component named by its smallest global row
    sizes = np.bincount(labels, minlength=count)
    cross = np.flatnonzero(~inside)
    info = np.column_stack([name[labels], off])  # per row: component name, offset
    there = blocks.fetch(comm, packing, info, b[cross, 1])
    here = info[b[cross, 0] - lo]
    # component edge here -> there: shift between the two components' unwrapped frames
    cshift = s[cross] - here[:, 1:] + there[:, 1:]
    local = (name, sizes, [tuple(map(tuple, w)) for w in windings])
    gathered = reduce.gather_root((local, here[:, 0], there[:, 0], cshift), comm)
    answer = None
    if reduce.is_root(comm):
        answer = _resolve(gathered, packing.part.offsets)
    mine, kept = reduce.broadcast(answer, comm)
    keep_names = mine[reduce.rank(comm)]
    return np.isin(name[labels], keep_names), span_of(kept, lengths, what)


def _resolve(gathered, offsets) -> tuple[list, list]:
    """On rank 0: merge the ranks' components along the crossing bonds; names kept, per rank."""
    names = np.concatenate([np.asarray(g[0][0], np.int64) for g in gathered])
    sizes = np.concatenate([np.asarray(g[0][1], np.int64) for g in gathered])
    local_w = [w for g in gathered for w in g[0][2]]
    a = np.concatenate([np.asarray(g[1], np.int64) for g in gathered])
    c = np.concatenate([np.asarray(g[2], np.int64) for g in gathered])
    sh = np.concatenate([np.asarray(g[3], np.int64).reshape(-1, 2) for g in gathered])
    order = np.argsort(names)
    names, sizes = names[order], sizes[order]
    local_w = [local_w[k] for k in order]
    ia, ic = np.searchsorted(names, a), np.searchsorted(names, c)
    labels, off, merged = wound_components(len(names), np.column_stack([ia, ic]), sh)
    # a local winding is a cycle inside one component: the same vector in the merged cluster
    for k, ws in enumerate(local_w):
        merged[labels[k]].extend(ws)
    merged = [sorted(set(w)) for w in merged]
    keep, kept = _keep_spanning(np.bincount(labels, weights=sizes, minlength=len(merged)), merged)
    chosen = names[keep[labels]]
    owner = blocks.owner_of(chosen, offsets)
    return [chosen[owner == r] for r in range(len(offsets) - 1)], kept
