"""The distributed static solve: preconditioned conjugate gradient with a two-level preconditioner.

A distributed packing's K w = f (:mod:`toolkit.dem.operator`, one rank's rows) is solved by
conjugate gradient (:func:`pcg`) preconditioned by two levels:

- **Block-Jacobi** (:class:`BlockJacobi`): each rank factorises the own-own block of K (scipy
  ``splu`` in symmetric mode, as :func:`toolkit.dem.operator.factorise`), split into sub-blocks of
  at most ``max_rows`` disks when its block is larger (recursive coordinate bisection, or index
  chunks). Exact inside a block; no communication.
- **Coarse grid** (:class:`CoarseSpace`): the periodic bilinear (Q1) interpolation P of
  :func:`toolkit.dem.coarse.bilinear_weights` from an nx x ny grid of spacing ``spacing`` mean
  diameters (at most ``max_nodes`` nodes) to the disks' ux, uy, and (``rotation=True``) to their
  theta as the interpolated field's rotation (d uy / dx - d ux / dy) / 2. The coarse operator is
  the Galerkin P^T K P of the same per-bond 6 x 6 blocks: each rank sums its bonds' part (P at a
  ghost end is computed from the ghost's position x_i - d, no exchange), the parts are summed over
  the ranks as one (nodes, stencil) array (a coarse-size array: 4 (2 R + 1)^2 numbers per node,
  R the widest node offset a bond couples, 2 when the spacing exceeds the longest bond), and every
  rank factorises the same matrix once. It is exact on what the grid represents: P^T K P U =
  P^T K (P U) for every nodal field U, and P reproduces an affine displacement with its rotation.

The two combine additively (M = B + Q, Q = P A_c^-1 P^T, B the block-Jacobi inverse),
multiplicatively (the symmetric coarse-block-coarse product, error propagator
(I - Q K)(I - B K)(I - Q K); two more products with K per application) or, the default, as the
deflation A-DEF2 of Tang, Nabben, Vuik and Erlangga (2009, J. Sci. Comput. 39: M = B + Q (I - K B)
from the start w0 = Q f, so that every residual has P^T r = 0; one more product with K per
application): the same iterations as the symmetric product for one product fewer. Measured in the
module notes of :mod:`toolkit.dem.solver`.

The rigid translations (K's null space)
---------------------------------------
K w = f is consistent (every bond's load sums to zero, so f is orthogonal to the translations);
f is projected onto their complement (its mean force removed, one reduction), conjugate gradient
then stays in K's range (each residual is f minus products with K), and w is returned with zero
mean translation (one reduction). Only the coarse problem is pinned (its first node with disks
in its support: P maps coarse translations to the fine ones, which K annihilates; nodes with an
empty support, in a pore, are left out of it), and a block that is the whole of a one-rank
packing (no split) is pinned as :func:`~toolkit.dem.operator.factorise` does.

Collectives: every dot product is reduced in rank order (:func:`toolkit.mpi.reduce.ordered_total`:
every rank takes the same stopping decision); the restriction P^T r and the coarse matrix are
coarse-size arrays (leading dimension the node count); nothing per disk is gathered. Its own
module because it is the iterative method and its preconditioner, independent of what K is.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from toolkit.dem.coarse import bilinear_weights
from toolkit.dem.factor import cholesky
from toolkit.errors import ConvergenceError, InputError
from toolkit.mpi import reduce
from toolkit.mpi.ranks import together

__all__ = ["Options", "BlockJacobi", "CoarseSpace", "TwoLevel", "PCGResult", "pcg", "splu_symmetric"]


@dataclass(frozen=True)
class Options:
    """How the two-level preconditioner is built (defaults: the measured choice, solver notes).

    Attributes
    ----------
    max_rows : int
        Largest block-Jacobi sub-block, disks. The factorisation per disk grows with the block,
        the iterations barely fall: 1M lattice at 1000:1, 2 ranks (``bench_static_mpi.py``), block
        factorisations 57.5 / 41.5 / 37.9 s at 25k / 12.5k / 6k disks, iterations 36-39 / 35-38 /
        45-48 (25k and 6k at rtol 1e-7, 12.5k at 1e-6), solve 107 / 74 / 121 s.
    split : str
        ``"geometric"`` (recursive coordinate bisection of the rank's disks) or ``"index"``
        (consecutive rows).
    spacing : float
        Coarse node spacing, mean diameters (raised when the grid would exceed ``max_nodes``).
    max_nodes : int
        Largest coarse grid, nodes. The iterations grow about linearly with the spacing (measured
        on the tagged lattice at 1000:1, 241k disks: 40 / 54 / 77 at 4 / 5.5 / 7.8 diameters), the
        coarse factorisation (CHOLMOD, every rank; simplicial) as nodes^1.5 (8 CPU-s at 15.6k nodes; the
        supernodal factor used since takes 2.1 s at 30.3k, :mod:`toolkit.dem.factor`): 32,768
        keeps 4 diameters up to ~500k disks and ~5.6 at 10^6 (module notes of
        :mod:`toolkit.dem.solver`).
    rotation : bool
        Prolong the field's rotation to the disks' theta (else theta is left to the fine level).
    combine : str
        ``"additive"``, ``"multiplicative"`` (symmetric coarse-block-coarse) or ``"deflation"``
        (A-DEF2: block then coarse, from the start w0 = Q f; one product with K per application).
    ordering : str
        Fill-reducing ordering of the block LUs: ``"mmd"`` (SuperLU's minimum degree on A^T + A)
        or ``"nd"`` (geometric nested dissection of the disks, then SuperLU in natural order).
    coarse : bool
        Use the coarse level at all (False: block-Jacobi alone, for measurements).
    """

    max_rows: int = 12_500
    split: str = "geometric"
    spacing: float = 4.0
    max_nodes: int = 32_768
    rotation: bool = True
    combine: str = "deflation"
    coarse: bool = True
    ordering: str = "mmd"

    def __post_init__(self):
        if self.split not in ("geometric", "index"):
            raise InputError(f"two-level options: split={self.split!r} must be 'geometric' or 'index'")
        if self.ordering not in ("mmd", "nd"):
            raise InputError(f"two-level options: ordering={self.ordering!r} must be 'mmd' or 'nd'")
        if self.combine not in ("additive", "multiplicative", "deflation"):
            raise InputError(
                f"two-level options: combine={self.combine!r} must be 'additive', 'multiplicative' "
                "or 'deflation'"
            )
        if not (self.max_rows >= 1 and self.max_nodes >= 4 and self.spacing >= 1.0):
            raise InputError(
                f"two-level options: max_rows={self.max_rows}, max_nodes={self.max_nodes}, "
                f"spacing={self.spacing}: need >= 1, >= 4 and >= 1"
            )


def splu_symmetric(A, permc_spec: str = "MMD_AT_PLUS_A"):
    """``splu`` of a symmetric positive definite matrix: minimum degree on A^T + A (or ``NATURAL``
    for a matrix already ordered), diagonal pivots (as :func:`toolkit.dem.operator.factorise`)."""
    return spla.splu(
        sp.csc_matrix(A),
        permc_spec=permc_spec,
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )


#: nested dissection stops at parts of this many disks (ordered as they are)
_ND_LEAF = 64


def _nested_dissection(graph, xy: np.ndarray, index: np.ndarray) -> list[np.ndarray]:
    """Disks ``index`` in nested-dissection order: the half below the median of the longer axis
    less its disks bonded to the other half, the other half, then those (the separator) last."""
    if len(index) <= _ND_LEAF:
        return [index]
    pts = xy[index]
    axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
    cut = len(index) // 2
    order = np.argpartition(pts[:, axis], cut)
    low, high = index[order[:cut]], index[order[cut:]]
    touch = np.asarray(graph[low][:, high].sum(axis=1)).ravel() > 0
    return _nested_dissection(graph, xy, low[~touch]) + _nested_dissection(graph, xy, high) + [low[touch]]


def _nd_permutation(A, xy: np.ndarray) -> np.ndarray:
    """DOF permutation of the 3-DOF-per-disk matrix ``A`` (disks at ``xy``) by nested dissection.

    Measured on 5k-20k-disk lattice blocks: LU 4-11 x faster than MMD_AT_PLUS_A, fill 1.2-1.8 x
    lower; on the 16k random packing MMD is better (fill 106 vs 201 per DOF), hence an option.
    """
    n = A.shape[0] // 3
    b = sp.bsr_matrix(A, blocksize=(3, 3))
    graph = sp.csr_matrix((np.ones(len(b.indices)), b.indices, b.indptr), shape=(n, n))
    order = np.concatenate(_nested_dissection(graph, np.asarray(xy, float), np.arange(n)))
    return (3 * order[:, None] + np.arange(3)).ravel()


def _bisect(xy: np.ndarray, index: np.ndarray, parts: int) -> list[np.ndarray]:
    """Recursive coordinate bisection of the points ``xy[index]`` into ``parts`` near-equal parts."""
    if parts <= 1:
        return [np.sort(index)]
    pts = xy[index]
    axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
    first = parts // 2
    cut = int(round(len(index) * first / parts))
    order = np.argpartition(pts[:, axis], cut) if 0 < cut < len(index) else np.arange(len(index))
    return _bisect(xy, index[order[:cut]], first) + _bisect(xy, index[order[cut:]], parts - first)


def _dofs(rows: np.ndarray) -> np.ndarray:
    return (3 * rows[:, None] + np.arange(3)).ravel()


class BlockJacobi:
    """The exact inverse of each (sub-)block of this rank's own-own part of K (module notes).

    Parameters
    ----------
    op : StaticOperator
    xy : (rows, 2) ndarray
        This rank's disk positions, m (for the geometric split).
    options : Options
    """

    def __init__(self, op, xy: np.ndarray, options: Options):
        rows = op.rows
        parts = max(1, -(-rows // options.max_rows))
        if options.split == "geometric":
            self.parts = _bisect(np.asarray(xy, float), np.arange(rows), parts)
        else:
            self.parts = [np.asarray(a) for a in np.array_split(np.arange(rows), parts)]
        own = _own_block(op)
        whole = not op.distributed and parts == 1  # the singular K itself: pin as factorise does
        self._dofs, self._lu = [], []
        with together(op.comm):  # a singular block (a floppy part) on one rank is raised on every rank
            self._factorise(own, xy, options, whole, op.k[:, 1] > 0)
        # nonzeros of the factors where the library tells them (splu); None for CHOLMOD
        fills = [lu.L.nnz + lu.U.nnz for lu in self._lu if hasattr(lu, "L")]
        self.fill = int(sum(fills)) if fills else None

    def _factorise(self, own, xy: np.ndarray, options: Options, whole: bool, own_ks: np.ndarray) -> None:
        for part in self.parts:
            dofs = _dofs(part)
            if options.ordering == "nd":
                dofs = dofs[_nd_permutation(own[dofs][:, dofs], np.asarray(xy, float)[part])]
            if whole:  # pin ux, uy of the first disk as factorise does (and its spin without Ks)
                pinned = 2 if np.any(own_ks) else 3
                dofs = dofs[~np.isin(dofs, dofs[np.argsort(dofs)[:pinned]])]
            self._dofs.append(dofs)
            block = own[dofs][:, dofs]
            # CHOLMOD (toolkit.dem.factor) reorders itself; a nested-dissection order is kept by splu
            self._lu.append(splu_symmetric(block, "NATURAL") if options.ordering == "nd" else cholesky(block))

    def apply(self, r: np.ndarray) -> np.ndarray:
        """B r for ``r`` (3 rows, k): no communication."""
        z = np.zeros_like(r)
        for dofs, lu in zip(self._dofs, self._lu, strict=True):
            z[dofs] = lu.solve(np.ascontiguousarray(r[dofs]))
        return z


def _own_block(op):
    """The own-own block of the whole K (CSR): this rank's bonds, plus the diagonal 3 x 3 blocks
    that other ranks' bonds add to its disks (their second ends; one scatter_add of 9 per ghost)."""
    K = op.K.tocsr()
    if not op.distributed:
        return K
    ghost = op.j >= op.rows
    at_ghost = np.zeros((op.slots, 3, 3))
    np.add.at(at_ghost, op.j[ghost], op.blocks[ghost, 3:, 3:])
    at_ghost[: op.rows] = 0.0
    received = op.fold_slots(at_ghost)  # (rows, 3, 3): the other ranks' bonds' second-end blocks
    # block diagonal as BSR from the (rows, 3, 3) array (scipy's block_diag of a list of 3 x 3
    # matrices took 0.16 s at 8k rows, a quarter of the preconditioner's set-up)
    rows = np.arange(op.rows + 1)
    extra = sp.bsr_matrix((received, rows[:-1], rows), shape=(op.size, op.size)).tocsr()
    return K[: op.size, : op.size] + extra


def _ghost_positions(op, xy: np.ndarray) -> np.ndarray:
    """Own positions followed by every ghost's, x_i - d of one of its bonds (any periodic image)."""
    slots = op.slots
    out = np.empty((slots, 2))
    out[: op.rows] = xy
    if slots > op.rows:
        ghost = op.j >= op.rows
        out[op.j[ghost]] = xy[op.i[ghost]] - op.d[ghost]
    return out


#: a coarse node takes part in the coarse solve when its support holds this many disks' weight
_MIN_SUPPORT = 1.0


class CoarseSpace:
    """The coarse grid: prolongation P (own rows), Galerkin operator P^T K P, its factorisation.

    Parameters
    ----------
    op : StaticOperator
    packing : Packing
        The packing ``op`` was assembled from (box, positions, mean radius).
    options : Options

    Attributes
    ----------
    nx, ny : int
        Nodes along x and y.
    matrix : scipy.sparse.csr_matrix, (2 nodes, 2 nodes)
        P^T K P summed over all ranks; dof 2a, 2a + 1 the x, y displacements of node a.
    reach : int
        R, the widest node offset the coarse matrix couples.
    dropped : int
        Nodes left out of the coarse solve: the bilinear weights of the disks in their support sum
        to less than one (a pore wider than an element empties a node's support, and its rows of
        P^T K P are zero); Q = P A_c^-1 P^T is taken over the other nodes' DOFs.
    """

    def __init__(self, op, packing, options: Options):
        self.comm = op.comm
        lx, ly = packing.lengths
        diameter = 2.0 * packing.mean_radius
        h = options.spacing * diameter
        while max(2, round(lx / h)) * max(2, round(ly / h)) > options.max_nodes:
            h *= 1.05
        self.nx, self.ny = max(2, int(round(lx / h))), max(2, int(round(ly / h)))
        nodes = self.nx * self.ny
        xy = np.column_stack([packing.x, packing.y])
        t0 = time.perf_counter()
        P = self._prolongation(_ghost_positions(op, xy), packing.box, options.rotation)
        local = (P.T @ sp.csr_matrix(op.K @ P)).tocoo()  # this rank's bonds: sum_b P_b^T K_b P_b
        t1 = time.perf_counter()
        self.matrix, self.reach = self._total(local, nodes)
        # nodes with less than one disk's weight in their support (in a pore wider than an element,
        # or at its edge) would make P^T K P singular: their DOFs are left out of the coarse solve
        own = P[: op.size : 3]  # own disks' ux rows: column 2a holds node a's bilinear weights
        support = reduce.total(np.asarray(own.sum(axis=0)).ravel()[0::2], self.comm)
        kept = np.flatnonzero(np.repeat(support >= _MIN_SUPPORT, 2))
        self.dropped = nodes - len(kept) // 2
        self._free = kept[2:]  # the first kept node pinned (the coarse translations)
        t2 = time.perf_counter()
        self._lu = cholesky(self.matrix[self._free][:, self._free], supernodal=True)  # factor.py notes
        #: set-up seconds: P and this rank's P^T K P, the sum over the ranks, the factorisation
        self.seconds = {"galerkin": t1 - t0, "total": t2 - t1, "factorise": time.perf_counter() - t2}
        self.P = P[: op.size].tocsr()
        self.PT = self.P.T.tocsr()

    def _prolongation(self, xy: np.ndarray, box, rotation: bool):
        nid, w, wx, wy = bilinear_weights(self.nx, self.ny, box, xy[:, 0], xy[:, 1])
        slot = np.repeat(np.arange(len(xy)), 4)
        node = nid.ravel()
        rows = [3 * slot, 3 * slot + 1]
        cols = [2 * node, 2 * node + 1]
        vals = [w.ravel(), w.ravel()]
        if rotation:
            rows += [3 * slot + 2, 3 * slot + 2]
            cols += [2 * node + 1, 2 * node]
            vals += [0.5 * wx.ravel(), -0.5 * wy.ravel()]
        shape = (3 * len(xy), 2 * self.nx * self.ny)
        return sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape
        )

    def _offsets(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Periodic node offsets (dx, dy) from nodes ``a`` to ``b``, in -n/2 .. n/2."""
        ax, ay = np.divmod(a, self.ny)
        bx, by = np.divmod(b, self.ny)
        dx = (bx - ax + self.nx // 2) % self.nx - self.nx // 2
        dy = (by - ay + self.ny // 2) % self.ny - self.ny // 2
        return dx, dy

    def _total(self, local, nodes: int):
        """The coarse matrix summed over the ranks as a (nodes, 2, (2R+1)^2, 2) stencil array."""
        ra, rc = local.row // 2, local.col // 2
        dx, dy = self._offsets(ra, rc)
        reach = int(reduce.maximum(int(max(np.abs(dx).max(initial=0), np.abs(dy).max(initial=0))), self.comm))
        width = 2 * reach + 1
        stencil = (dx + reach) * width + (dy + reach)
        flat = ((ra * 2 + local.row % 2) * width * width + stencil) * 2 + local.col % 2
        values = np.bincount(flat, local.data, nodes * 4 * width * width).reshape(nodes, 2, width * width, 2)
        values = reduce.total(values, self.comm)
        # the same pattern on every rank: node a, dof p, offset (dx, dy), dof q -> entry (2a + p, 2b + q)
        a = np.arange(nodes)[:, None, None, None]
        p = np.arange(2)[None, :, None, None]
        s = np.arange(width * width)[None, None, :, None]
        q = np.arange(2)[None, None, None, :]
        ax, ay = np.divmod(a, self.ny)
        bx = (ax + s // width - reach) % self.nx
        by = (ay + s % width - reach) % self.ny
        row = np.broadcast_to(2 * a + p, values.shape).ravel()
        col = np.broadcast_to(2 * (bx * self.ny + by) + q, values.shape).ravel()
        # on a grid narrower than 2R + 1 nodes two offsets name one node: coo -> csr sums them
        matrix = sp.coo_matrix((values.ravel(), (row, col)), shape=(2 * nodes, 2 * nodes)).tocsr()
        matrix.eliminate_zeros()
        return matrix, reach

    def apply(self, r: np.ndarray) -> np.ndarray:
        """Q r = P A_c^-1 P^T r for ``r`` (3 rows, k) (one reduction of a (nodes, 2, k) array)."""
        rc = self.PT @ r
        rc = reduce.total(np.ascontiguousarray(rc.reshape(-1, 2, r.shape[1])), self.comm).reshape(
            -1, r.shape[1]
        )
        u = np.zeros_like(rc)
        u[self._free] = self._lu.solve(np.ascontiguousarray(rc[self._free]))
        return self.P @ u


class TwoLevel:
    """M r of the two levels, additive or multiplicative (module notes)."""

    def __init__(
        self,
        op,
        packing,
        options: Options = Options(),
        *,
        blocks: BlockJacobi | None = None,
        coarse: CoarseSpace | None = None,
    ):
        # ``blocks`` / ``coarse`` of another operator on the same bonds and rows (other
        # coefficients, ``StaticSolver(reuse=)``): any SPD block inverse and coarse correction
        # precondition, but the deflation start (P^T r = 0) needs this K's own coarse operator,
        # so a reused coarse level is combined additively (M = B + Q: SPD for any K)
        if coarse is not None and options.combine == "deflation":
            raise InputError("two-level options: a coarse level of another operator cannot deflate this one")
        self.op, self.options = op, options
        xy = np.column_stack([packing.x, packing.y])
        t0 = time.perf_counter()
        self.blocks = blocks if blocks is not None else BlockJacobi(op, xy, options)
        t1 = time.perf_counter()
        if coarse is None and options.coarse:
            coarse = CoarseSpace(op, packing, options)
        self.coarse = coarse
        self.seconds = {"blocks": t1 - t0, "coarse": time.perf_counter() - t1}
        #: seconds spent in :meth:`apply` so far, by part (blocks, coarse, matvec)
        self.applied: dict[str, float] = {}

    def apply(self, r: np.ndarray) -> np.ndarray:
        """M r for ``r`` (3 rows, k) (collective); its cost is added to ``self.applied``."""
        from toolkit.dem.operator import matvec

        if self.coarse is None:
            return self._timed("blocks", self.blocks.apply, r)
        if self.options.combine == "additive":
            return self._timed("blocks", self.blocks.apply, r) + self._timed("coarse", self.coarse.apply, r)
        if self.options.combine == "deflation":  # A-DEF2: residuals already have P^T r = 0 (start)
            m = self._timed("blocks", self.blocks.apply, r)
            return m + self._timed("coarse", self.coarse.apply, r - self._timed("matvec", matvec, self.op, m))
        y = self._timed("coarse", self.coarse.apply, r)
        m = self._timed("blocks", self.blocks.apply, r - self._timed("matvec", matvec, self.op, y))
        return y + m - self._timed("coarse", self.coarse.apply, self._timed("matvec", matvec, self.op, m))

    def _timed(self, what: str, fn, *args):
        t0 = time.perf_counter()
        out = fn(*args)
        self.applied[what] = self.applied.get(what, 0.0) + time.perf_counter() - t0
        return out

    @property
    def deflates(self) -> bool:
        return self.coarse is not None and self.options.combine == "deflation"

    def start(self, f: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
        """The first iterate: the ``guess`` (default zero), corrected by Q (f - K guess) for the
        deflation variant (so that P^T r = 0)."""
        from toolkit.dem.operator import matvec

        w = np.zeros_like(f) if guess is None else np.array(guess, float).reshape(f.shape)
        if not self.deflates:
            return w
        return w + self.coarse.apply(f - matvec(self.op, w) if guess is not None else f)


@dataclass(frozen=True)
class PCGResult:
    """The solved columns, iterations per column, and each column's recurrence residual ||r|| / ||f||."""

    w: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray


def _dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise local dot products (no BLAS threads: the MPI ranks already fill the cores)."""
    return np.einsum("ij,ij->j", a, b)


def _translation_mean(v: np.ndarray, n: int, comm) -> np.ndarray:
    """(2, k) mean x and y entries of ``v`` (3 rows, k) over all ``n`` disks (one reduction)."""
    part = np.stack([v[0::3].sum(axis=0), v[1::3].sum(axis=0)])
    return np.asarray(reduce.ordered_total(part, comm), float) / n


def _remove_translation(v: np.ndarray, n: int, comm) -> np.ndarray:
    mean = _translation_mean(v, n, comm)
    v = v.copy()
    v[0::3] -= mean[0]
    v[1::3] -= mean[1]
    return v


#: restarts from the true residual f - K w when the recurrence residual drifted from it
_RESTARTS = 3


def pcg(
    op,
    precond: TwoLevel,
    f: np.ndarray,
    n: int,
    *,
    rtol: float,
    maxiter: int = 5000,
    guess: np.ndarray | None = None,
) -> PCGResult:
    """Solve K w = f column by column, all columns sharing each product (collective).

    A column stops when its recurrence residual ||r|| <= rtol ||f||; its true residual f - K w is
    then computed and, if it is above that (rounding in the recurrence), conjugate gradient
    restarts from it (at most ``_RESTARTS`` times): the returned residual is the true one.

    Parameters
    ----------
    op : StaticOperator
    precond : TwoLevel
    f : (3 rows, k) ndarray
        Loads, this rank's rows.
    n : int
        Disks of the whole packing (for the translations' mean).
    rtol : float
        Relative residual to stop at.
    guess : (3 rows, k) ndarray, optional
        A first iterate (e.g. a neighbouring solve's); the stopping test stays relative to ||f||.

    Raises
    ------
    ConvergenceError
        When a column has not converged after ``maxiter`` iterations.
    """
    from toolkit.dem.operator import matvec

    comm = op.comm
    f = _remove_translation(np.asarray(f, float).reshape(op.size, -1), n, comm)
    fnorm = np.sqrt(np.asarray(reduce.ordered_total(_dots(f, f), comm), float))
    goal = rtol * fnorm
    w = precond.start(f, guess)
    # the same decision on every rank
    r = f - matvec(op, w) if (precond.deflates or guess is not None) else f.copy()
    rnorm = np.sqrt(np.asarray(reduce.ordered_total(_dots(r, r), comm), float))
    iterations = np.zeros(f.shape[1], np.int64)
    active = np.flatnonzero(rnorm > goal)
    for _ in range(_RESTARTS + 1):
        if not len(active):
            break
        _iterate(op, precond, w, r, rnorm, goal, iterations, active, maxiter)
        r = f - matvec(op, w)
        rnorm = np.sqrt(np.asarray(reduce.ordered_total(_dots(r, r), comm), float))
        active = np.flatnonzero(rnorm > goal)
        if int(iterations.max(initial=0)) >= maxiter:
            break
    if len(active):
        raise ConvergenceError(
            f"static PCG: {len(active)} load case(s) not converged after {int(iterations.max())} iterations "
            f"(relative residual {float(np.max(rnorm[active] / fnorm[active])):.2e} > rtol {rtol:.1e})"
        )
    w = _remove_translation(w, n, comm)
    return PCGResult(w=w, iterations=iterations, residual=rnorm / np.where(fnorm > 0, fnorm, 1.0))


def _iterate(op, precond, w, r, rnorm, goal, iterations, active, maxiter) -> None:
    """Conjugate gradient on the ``active`` columns from residual ``r``, updating w, r, rnorm,
    iterations in place until each column's ||r|| <= goal or ``maxiter`` iterations in all."""
    from toolkit.dem.operator import matvec

    comm = op.comm
    z = precond.apply(r[:, active])
    p = z.copy()
    rz = np.asarray(reduce.ordered_total(_dots(r[:, active], z), comm), float)
    while len(active) and int(iterations[active].max()) < maxiter:
        q = matvec(op, p)
        pq = np.asarray(reduce.ordered_total(_dots(p, q), comm), float)
        alpha = rz / pq
        w[:, active] += alpha * p
        r[:, active] -= alpha * q
        iterations[active] += 1
        ra = r[:, active]
        z = precond.apply(ra)
        sums = np.asarray(reduce.ordered_total(np.concatenate([_dots(ra, ra), _dots(ra, z)]), comm), float)
        rnorm[active] = np.sqrt(sums[: len(active)])
        going = rnorm[active] > goal[active]
        beta = sums[len(active) :] / rz
        p = (z + beta * p)[:, going]
        rz = sums[len(active) :][going]
        active = active[going]
