"""Packings distributed over MPI ranks: each rank holds one contiguous block of rows.

At scale no rank holds the whole packing. A distributed packing is a
:class:`~toolkit.packing.model.Packing` whose ``part`` (a :class:`~toolkit.packing.model.Part`) says
which rows this rank holds: rank k holds the disks with global
indices ``offsets[k] .. offsets[k+1]-1`` (in global index order) and the bonds ``(i, j)``, i < j,
whose first disk i is one of them (``bonds`` are global, zero-based indices). The global order is
the one the store and the LAMMPS data file use (row g is atom ID g + 1), so a part written rank
after rank is the same file as the whole packing.

Everything a stage needs across blocks goes through three exchanges, each one ``alltoall`` of
only the rows that cross: :func:`route` (send rows to given ranks), :func:`fetch` (values of
remote rows by global index) and :func:`scatter_add` (sums into remote rows). Per-atom arrays are
never gathered on one rank; writers stream blocks through rank 0 one at a time.

With one rank (or ``comm=None``) a packing is whole (``part is None``) and every function here
reduces to plain numpy on it.

Its own module, under :mod:`toolkit.mpi`, because these are the exchanges of packing rows between
ranks; it builds on :mod:`toolkit.mpi.reduce` and imports only the value
(:mod:`toolkit.packing.model`) from the packing, so the store, the data file and the stages that
use both sit above it.
"""

from __future__ import annotations

import numpy as np

from toolkit.mpi import reduce
from toolkit.packing.model import Packing, Part

__all__ = [
    "make_part",
    "distribute",
    "block_offsets",
    "owner_of",
    "route",
    "fetch",
    "scatter_add",
    "Halo",
    "global_rows",
    "subset",
    "degrees",
    "stream_to_root",
    "raise_together",
    "require_comm",
    "size_of",
]


def size_of(comm) -> int:
    """:func:`toolkit.mpi.reduce.size`; kept only for :mod:`toolkit.pipeline.run`, which still calls it."""
    return reduce.size(comm)


def block_offsets(total: int, ranks: int) -> tuple[int, ...]:
    """Offsets of ``ranks`` near-equal contiguous blocks of ``total`` rows."""
    return tuple(int(total * k // ranks) for k in range(ranks + 1))


def owner_of(index: np.ndarray, offsets) -> np.ndarray:
    """Rank holding each global row of ``index``."""
    return np.searchsorted(np.asarray(offsets[1:-1], np.int64), np.asarray(index, np.int64), side="right")


def make_part(comm, x, y, radius, bonds, box, *, phase=None, phase_names=(), meta=None):
    """A packing of this rank's rows, already in global order (rank k holds block k), bonds global.

    Bonds are sorted by (i, j) within the block, so blocks written one after the other give one
    sorted bond list. Collective. With one rank the packing is whole (bonds as given).
    """
    meta = dict(meta or {})
    x, y, radius = (np.asarray(a, float) for a in (x, y, radius))
    bonds = np.asarray(bonds, np.int64).reshape(-1, 2)
    if reduce.size(comm) > 1 and len(bonds):  # canonical order: blocks written in turn are sorted by (i, j)
        bonds = bonds[np.lexsort((bonds[:, 1], bonds[:, 0]))]
    part = None
    if reduce.size(comm) > 1:
        counts = reduce.gather_all(len(x), comm)
        stats = reduce.total(np.array([len(bonds), radius.sum(), (radius**2).sum()], float), comm)
        part = Part(
            offsets=tuple(int(v) for v in np.concatenate([[0], np.cumsum(counts)])),
            rank=reduce.rank(comm),
            bonds_total=int(round(stats[0])),
            radius_sum=float(stats[1]),
            radius_sq_sum=float(stats[2]),
            radius_max=float(reduce.maximum(float(radius.max(initial=0.0)), comm)),
        )
    return Packing(
        x=x,
        y=y,
        radius=radius,
        box=tuple(box),
        bonds=bonds,
        phase=phase,
        phase_names=phase_names,
        meta=meta,
        part=part,
    )


def distribute(packing, comm):
    """This rank's block of a whole packing held by every rank (no exchange: a slice).

    A packing already distributed, or any packing with one rank, is returned as it is.
    """
    if packing.part is not None or reduce.size(comm) == 1:
        return packing
    offsets = block_offsets(packing.n, reduce.size(comm))
    lo, hi = offsets[reduce.rank(comm)], offsets[reduce.rank(comm) + 1]
    b = packing.bonds
    mine = b[(b[:, 0] >= lo) & (b[:, 0] < hi)] if len(b) else b
    return make_part(
        comm,
        packing.x[lo:hi],
        packing.y[lo:hi],
        packing.radius[lo:hi],
        mine,
        packing.box,
        phase=packing.phase[lo:hi],
        phase_names=packing.phase_names,
        meta=packing.meta,
    )


def global_rows(packing) -> np.ndarray:
    """Global indices of this rank's rows."""
    start = packing.part.offset if packing.part is not None else 0
    return np.arange(start, start + packing.rows, dtype=np.int64)


def route(comm, dest: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Send row k of every array to rank ``dest[k]``; returns the rows this rank received.

    Received rows come ordered by source rank, then in their order on the source. Collective.
    """
    if reduce.size(comm) == 1:
        return tuple(np.asarray(a) for a in arrays)
    ranks = reduce.size(comm)
    dest = np.asarray(dest, np.int64)
    order = np.argsort(dest, kind="stable")
    cuts = np.searchsorted(dest[order], np.arange(ranks + 1))
    out = []
    for a in arrays:
        a = np.asarray(a)[order]
        sent = [a[cuts[k] : cuts[k + 1]] for k in range(ranks)]
        got = comm.alltoall(sent)
        out.append(np.concatenate(got) if got else a[:0])
    return tuple(out)


def fetch(comm, packing_or_offsets, values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``values`` (this rank's rows of a distributed per-disk array) at the global rows ``index``.

    Collective: every rank asks for its own indices. Whole packings: ``values[index]``.
    """
    offsets = _offsets(packing_or_offsets)
    index = np.asarray(index, np.int64)
    values = np.asarray(values)
    if offsets is None or reduce.size(comm) == 1:
        return values[index]
    rank, ranks = reduce.rank(comm), reduce.size(comm)
    uniq, inverse = np.unique(index, return_inverse=True)
    dest = owner_of(uniq, offsets)
    order = np.argsort(dest, kind="stable")
    cuts = np.searchsorted(dest[order], np.arange(ranks + 1))
    asked = [uniq[order[cuts[k] : cuts[k + 1]]] for k in range(ranks)]
    requests = comm.alltoall(asked)
    answers = comm.alltoall([values[r - offsets[rank]] for r in requests])
    got = np.empty((len(uniq),) + values.shape[1:], values.dtype)
    for k in range(ranks):
        got[order[cuts[k] : cuts[k + 1]]] = answers[k]
    return got[inverse]


def scatter_add(comm, packing_or_offsets, index: np.ndarray, weights: np.ndarray, rows: int) -> np.ndarray:
    """Per local row, the sum of ``weights[k]`` over every rank's entries with ``index[k]`` = that row.

    ``index`` are global rows; ``rows`` is this rank's row count. Collective. Whole packings:
    ``np.bincount``.
    """
    offsets = _offsets(packing_or_offsets)
    index = np.asarray(index, np.int64)
    weights = np.asarray(weights, float)
    if offsets is None or reduce.size(comm) == 1:
        return np.bincount(index, weights, minlength=rows)[:rows] if len(index) else np.zeros(rows)
    # combine locally first: one entry per distinct row crosses
    uniq, inverse = np.unique(index, return_inverse=True)
    summed = np.bincount(inverse, weights, minlength=len(uniq))
    got_index, got_weight = route(comm, owner_of(uniq, offsets), uniq, summed)
    local = got_index - offsets[reduce.rank(comm)]
    return np.bincount(local, got_weight, minlength=rows)[:rows] if len(local) else np.zeros(rows)


class Halo:
    """A fixed exchange pattern: this rank's ghost rows and the rows other ranks ask of it.

    :func:`fetch` and :func:`scatter_add` work out who holds what on every call (``np.unique``, a
    pickled ``alltoall`` of the requests, another of the answers). An iteration that exchanges
    the same ghosts hundreds of times (the static solver's products with K) builds a ``Halo``
    once (one ``alltoall`` of the ghost lists) and then moves float64 values with one
    ``Alltoallv`` of numpy buffers per exchange: measured 9 ms -> 0.3 ms per exchange at 16,000
    disks on 2 ranks. Only the rows that cross move, as in the other exchanges. Collective.

    Parameters
    ----------
    comm : mpi4py communicator
    offsets : tuple of int
        The blocks' row offsets (``packing.part.offsets``).
    ghosts : (G,) ndarray of int
        Sorted distinct global rows this rank needs from others (none of its own).
    """

    def __init__(self, comm, offsets, ghosts):
        self.comm, self.offsets = comm, tuple(offsets)
        self.ghosts = np.asarray(ghosts, np.int64)
        ranks, rank = reduce.size(comm), reduce.rank(comm)
        if len(self.ghosts) > 1 and np.any(np.diff(self.ghosts) <= 0):
            raise ValueError("Halo: ghosts must be sorted and distinct")
        dest = owner_of(self.ghosts, self.offsets)  # non-decreasing: ghosts are sorted
        self.recv_counts = np.bincount(dest, minlength=ranks).astype(np.int64)
        asked = comm.alltoall([self.ghosts[dest == k] for k in range(ranks)])
        self.send_counts = np.array([len(a) for a in asked], np.int64)
        self.send_rows = np.concatenate(asked).astype(np.int64) - self.offsets[rank]

    def fetch(self, values: np.ndarray) -> np.ndarray:
        """``values`` (this rank's rows, any trailing shape) at the ghosts, in ghost order."""
        values = np.asarray(values)
        if values.dtype != np.float64:
            return fetch(self.comm, self.offsets, values, self.ghosts)
        tail = values.shape[1:]
        width = int(np.prod(tail, dtype=np.int64))
        send = np.ascontiguousarray(values[self.send_rows]).reshape(-1)
        recv = np.empty(len(self.ghosts) * width)
        self._exchange(send, self.send_counts * width, recv, self.recv_counts * width)
        return recv.reshape((len(self.ghosts),) + tail)

    def add_back(self, values: np.ndarray, rows: int) -> np.ndarray:
        """Per own row (``rows``, trailing shape), the sums of every rank's ghost ``values`` for it.

        ``values`` is (G, ...) in ghost order: the inverse of :meth:`fetch`.
        """
        values = np.ascontiguousarray(values, float)
        tail = values.shape[1:]
        width = int(np.prod(tail, dtype=np.int64))
        recv = np.empty(len(self.send_rows) * width)
        self._exchange(values.reshape(-1), self.recv_counts * width, recv, self.send_counts * width)
        index = (self.send_rows[:, None] * width + np.arange(width)).ravel()
        out = np.bincount(index, recv, minlength=rows * width) if len(index) else np.zeros(rows * width)
        return out.reshape((rows,) + tail)

    def _exchange(self, send: np.ndarray, send_counts, recv: np.ndarray, recv_counts) -> None:
        from mpi4py import MPI

        def displacements(counts):
            return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)

        self.comm.Alltoallv(
            [send, (send_counts, displacements(send_counts)), MPI.DOUBLE],
            [recv, (recv_counts, displacements(recv_counts)), MPI.DOUBLE],
        )


def degrees(packing, comm) -> np.ndarray:
    """Bonds per disk of this rank's rows (collective for a distributed packing)."""
    b = packing.bonds
    if packing.part is None:
        return np.bincount(b.ravel(), minlength=packing.n)
    ends = b.ravel()
    return scatter_add(comm, packing, ends, np.ones(len(ends)), packing.rows).astype(np.int64)


def subset(packing, keep: np.ndarray, comm):
    """The packing restricted to this rank's rows where ``keep`` is true; bonds renumbered.

    Bonds with a dropped end go. Collective for a distributed packing (new offsets, and the new
    index of every remote bond end, are exchanged).
    """
    if packing.part is None:
        return packing.subset(keep)
    keep = np.asarray(keep, bool)
    counts = reduce.gather_all(int(keep.sum()), comm)
    start = int(np.sum(counts[: reduce.rank(comm)]))
    new_index = np.full(packing.rows, -1, np.int64)
    new_index[keep] = start + np.arange(int(keep.sum()))
    b = packing.bonds
    lo = packing.part.offset
    i_new = new_index[b[:, 0] - lo]
    local = (b[:, 1] >= lo) & (b[:, 1] < lo + packing.rows)
    j_new = np.empty(len(b), np.int64)
    j_new[local] = new_index[b[local, 1] - lo]
    j_new[~local] = fetch(comm, packing, new_index, b[~local, 1])  # only the ends on other ranks
    ok = (i_new >= 0) & (j_new >= 0)
    bonds = np.column_stack([i_new[ok], j_new[ok]])
    return make_part(
        comm,
        packing.x[keep],
        packing.y[keep],
        packing.radius[keep],
        bonds,
        packing.box,
        phase=packing.phase[keep],
        phase_names=packing.phase_names,
        meta=packing.meta,
    )


def stream_to_root(comm, block):
    """Yield, on rank 0, every rank's ``block`` in rank order (one in memory at a time).

    Collective: every rank calls it and iterates it to the end (other ranks get nothing but must
    still exhaust the generator). Without MPI it yields ``block`` once.
    """
    if reduce.size(comm) == 1:
        yield block
        return
    rank = reduce.rank(comm)
    for k in range(reduce.size(comm)):
        if k == 0:
            if rank == 0:
                yield block
        elif rank == k:
            comm.send(block, dest=0, tag=7301)
        elif rank == 0:
            yield comm.recv(source=k, tag=7301)
        reduce.barrier(comm)


def require_comm(packing, comm, where: str) -> None:
    """Raise ValueError when ``packing`` is one rank's block and ``comm`` is not its communicator."""
    part = getattr(packing, "part", None)
    if part is not None and reduce.size(comm) != part.ranks:
        raise ValueError(
            f"{where}: the packing is one block of {part.ranks} ranks; pass their communicator (comm=) "
            f"and call it on every rank"
        )


def raise_together(error: BaseException | None, comm, root: int = 0) -> None:
    """Raise ``error`` (known on ``root`` only) on every rank; collective. Nothing without MPI.

    For rank-0 writers fed by every rank: rank 0 keeps receiving after a failure, then all ranks
    stop here with the same exception (class and message) instead of the others waiting forever.
    The error is shared (:func:`toolkit.mpi.ranks.is_shared`). For errors any rank may hold, see
    :func:`toolkit.mpi.ranks.agree`.
    """
    from toolkit.mpi.ranks import _portable, mark_shared

    if reduce.size(comm) == 1:
        if error is not None:
            raise error
        return
    shared = reduce.broadcast(None if error is None else _portable(error), comm, root=root)
    if shared is None:
        return
    raise mark_shared(error if error is not None else shared)


def _offsets(packing_or_offsets):
    if packing_or_offsets is None:
        return None
    if isinstance(packing_or_offsets, (tuple, list, np.ndarray)):
        return tuple(packing_or_offsets)
    part = getattr(packing_or_offsets, "part", None)
    return None if part is None else part.offsets
