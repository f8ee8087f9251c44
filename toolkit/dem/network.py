"""The bonded network as a linear operator: bond vectors, bond stiffness, highest frequency.

What the time step needs from the geometry of a packing, and nothing of LAMMPS: the minimum-image
bond vectors, the exact linearised bpm/rotational stiffness of every bond
(:func:`bond_stiffness_matrices`), the mass-weighted network operator M^-1/2 K M^-1/2 of this
rank's bonds (``Network``), its Gershgorin bound (:func:`omega_max_bound`) and its top eigenvalue
by a distributed Lanczos iteration (:func:`omega_max_estimate`). Its own module because it is the
one distributed linear-algebra kernel of the DEM stage (:mod:`toolkit.dem.dynamics` plans the
masses and damping with it; :mod:`toolkit.dem.relax` builds the coarse grid from its bond ends).

Time step (why Lanczos, not the bound)
--------------------------------------
``dt_safety * 2 / omega_max``: the critical step of the stiffest bond on the lightest disk,
computed for the whole network. omega_max is the top eigenvalue of M^-1/2 K M^-1/2 (Lanczos,
:func:`omega_max_estimate`), K the exact linearised bpm/rotational stiffness with the
shear-rotation coupling (:func:`bond_stiffness_matrices`); the Gershgorin bound
:func:`omega_max_bound` caps it. The bound alone is 1.3-1.6 x too high on random packings and
would cost as many extra steps.

Distributed packings
--------------------
Every function takes a whole packing or this rank's block of a distributed one
(:mod:`toolkit.mpi.blocks`) and the same code serves both: per-disk arrays are this rank's rows,
per-bond arrays this rank's bonds, the remote end of a bond is read and sums into it go back through
the bond ends' fixed exchange pattern (``BondEnds.halo``, :class:`toolkit.mpi.blocks.Halo`: one
``Alltoallv`` per exchange). Whole packings make no collective call (``comm`` is
not used). The Lanczos reductions are in rank order, so every rank takes the same decisions; no
per-disk or per-bond array is gathered on one rank.
"""

from __future__ import annotations

import logging

import numpy as np

from toolkit.errors import InputError
from toolkit.mpi import blocks, reduce
from toolkit.packing.model import Packing

__all__ = [
    "BondEnds",
    "Network",
    "exchange_comm",
    "ends_vectors",
    "lanczos_omega",
    "bond_vectors",
    "bond_stiffness_matrices",
    "block_matrix",
    "omega_max_bound",
    "omega_max_estimate",
]

log = logging.getLogger(__name__)


def exchange_comm(packing: Packing, comm):
    """The communicator the exchanges of ``packing`` use: None for a whole packing."""
    if packing.part is None:
        return None
    if comm is None:
        raise InputError("a distributed packing (one rank's block) needs its communicator: pass comm")
    return comm


class BondEnds:
    """Both ends of this rank's bonds: the first is an own row, the second an own row or a ghost.

    ``i`` are own rows; ``slot`` indexes own rows followed by ``ghosts``, the distinct remote
    second ends (global rows). :meth:`extend` appends the ghosts' values to per-row values (one
    fetch), :meth:`add` returns the per-row sums of per-bond weights at both ends (one
    scatter_add). Collective for a distributed packing, plain numpy for a whole one.
    """

    def __init__(self, packing: Packing, comm):
        self.packing, self.comm = packing, exchange_comm(packing, comm)
        self._halo = None
        b = packing.bonds
        offset = packing.part.offset if packing.part is not None else 0
        self.rows = packing.rows
        self.i = b[:, 0] - offset
        self.j = b[:, 1]
        if self.comm is None:
            self.ghosts = np.zeros(0, np.int64)
            self.slot = self.j
        else:
            own = (self.j >= offset) & (self.j < offset + self.rows)
            self.ghosts, inverse = np.unique(self.j[~own], return_inverse=True)
            self.slot = np.empty(len(b), np.int64)
            self.slot[own] = self.j[own] - offset
            self.slot[~own] = self.rows + inverse.ravel()

    @property
    def halo(self) -> blocks.Halo:
        """The fixed exchange pattern of the ghosts (built at first use: collective)."""
        if self._halo is None:
            self._halo = blocks.Halo(self.comm, self.packing.part.offsets, self.ghosts)
        return self._halo

    def extend(self, values: np.ndarray) -> np.ndarray:
        """``values`` (own rows, any trailing shape) followed by their values at the ghosts."""
        values = np.asarray(values)
        if self.comm is None:
            return values
        return np.concatenate([values, self.halo.fetch(values)])

    def at_j(self, values: np.ndarray) -> np.ndarray:
        """Per-disk ``values`` (own rows) at the second end of every bond."""
        return self.extend(values)[self.slot]

    def add(self, at_i: np.ndarray, at_j: np.ndarray) -> np.ndarray:
        """Per own row: the sum of ``at_i`` over its bonds as first end plus ``at_j`` as second."""
        rows = self.rows
        first = np.bincount(self.i, at_i, rows) if len(self.i) else np.zeros(rows)
        second = np.bincount(self.slot, at_j, rows + len(self.ghosts)) if len(self.i) else np.zeros(rows)
        if self.comm is not None:
            second = second[:rows] + self.halo.add_back(second[rows:], rows)
        return first + second[:rows]

    def dof_offsets(self) -> tuple[int, ...]:
        return tuple(3 * o for o in self.packing.part.offsets)

    def ghost_dofs(self) -> np.ndarray:
        return (3 * self.ghosts[:, None] + np.arange(3)).ravel()


def ends_vectors(packing: Packing, ends: BondEnds) -> tuple[np.ndarray, np.ndarray]:
    """:func:`bond_vectors` with the bond ends already known (no second exchange set-up)."""
    lx, ly = packing.lengths
    xy = np.column_stack([packing.x, packing.y])
    d = xy[ends.i] - ends.at_j(xy)
    d -= np.array([lx, ly]) * np.round(d / np.array([lx, ly]))
    return d, np.hypot(d[:, 0], d[:, 1])


def bond_vectors(packing: Packing, comm=None) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-image bond vectors x_i - x_j, (M, 2) m, and lengths (M,) m (this rank's bonds)."""
    return ends_vectors(packing, BondEnds(packing, comm))


def bond_modes(d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The normal, shear and bending vectors h, g, b of each bond, (M, 6) each (see
    :func:`bond_stiffness_matrices`: K = Kr h h^T + Ks g g^T + Kb b b^T)."""
    L = np.hypot(d[:, 0], d[:, 1])
    n = d / L[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    z = np.zeros(len(L))
    h = np.column_stack([n[:, 0], n[:, 1], z, -n[:, 0], -n[:, 1], z])
    g = np.column_stack([t[:, 0], t[:, 1], -L / 2, -t[:, 0], -t[:, 1], -L / 2])
    b = np.zeros((len(L), 6))
    b[:, 2], b[:, 5] = 1.0, -1.0
    return h, g, b


def bond_stiffness_matrices(d: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Stiffness matrix of each bond on (u1x, u1y, theta1, u2x, u2y, theta2), (M, 6, 6).

    Linearised bpm/rotational in 2D, bond vector d = x1 - x2 = L n, t = e_z x n:
    normal stretch h.q = (u1 - u2).n with stiffness Kr; shear displacement at the bond centre
    g.q = (u1 - u2).t - L/2 (theta1 + theta2) with stiffness Ks; bending b.q = theta1 - theta2
    with stiffness Kb. K = Kr h h^T + Ks g g^T + Kb b b^T.

    Parameters
    ----------
    d : (M, 2) ndarray
        Bond vectors, m.
    k : (M, 3) ndarray
        Kr, Ks (N/m), Kb (N m/rad) per bond.
    """
    h, g, b = bond_modes(d)
    return (
        k[:, 0, None, None] * h[:, :, None] * h[:, None, :]
        + k[:, 1, None, None] * g[:, :, None] * g[:, None, :]
        + k[:, 2, None, None] * b[:, :, None] * b[:, None, :]
    )


def block_matrix(H: np.ndarray, i: np.ndarray, s: np.ndarray, n: int):
    """The (3 n, 3 n) sum of per-bond 6 x 6 blocks ``H`` on disks ``i`` and ``s``, as scipy BSR.

    One 3 x 3 block per disk (the sum of its bonds' diagonal blocks) and two per bond (3 x faster
    products than applying the bonds' 6 x 6 blocks one by one). DOFs 3 d .. 3 d + 2 of disk d are
    (ux, uy, theta). :class:`Network` (mass-weighted, own-or-ghost disks) and
    :func:`toolkit.dem.operator.assemble` (the tangent stiffness itself) both assemble with it.
    """
    import scipy.sparse as sparse

    diag = np.empty((n, 3, 3))
    for a in range(3):
        for c in range(3):
            diag[:, a, c] = np.bincount(i, H[:, a, c], n) + np.bincount(s, H[:, 3 + a, 3 + c], n)
    row = np.concatenate([np.arange(n), i, s])
    col = np.concatenate([np.arange(n), s, i])
    order = np.lexsort((col, row))
    data = np.concatenate([diag, H[:, :3, 3:], H[:, 3:, :3]])[order]
    indptr = np.searchsorted(row[order], np.arange(n + 1))
    return sparse.bsr_matrix((data, col[order], indptr), shape=(3 * n, 3 * n))


def _scaled(K, w: np.ndarray):
    """diag(w) K diag(w) for the 3 x 3 block-sparse ``K`` of :func:`block_matrix` (same pattern)."""
    import scipy.sparse as sparse

    K = sparse.bsr_matrix(K, blocksize=(3, 3))
    w3 = w.reshape(-1, 3)
    rows = np.repeat(np.arange(len(K.indptr) - 1), np.diff(K.indptr))
    data = K.data * w3[rows][:, :, None] * w3[K.indices][:, None, :]
    return sparse.bsr_matrix((data, K.indices, K.indptr), shape=K.shape)


class Network:
    """M^-1/2 K M^-1/2 of this rank's bonds: blocks (M, 6, 6) on own-or-ghost DOFs (3 per disk).

    The matrix-vector product of the whole network is distributed: each rank applies its bonds'
    blocks to its own entries and its ghosts' (one fetch), keeps the sums into its own rows and
    sends those into remote rows to their owners (one exchange through the ends' Halo).
    """

    def __init__(
        self, packing: Packing, ends: BondEnds, d: np.ndarray, k: np.ndarray, mass, inertia, *, stiffness=None
    ):
        # ``stiffness``: (blocks (M, 6, 6), K) of these bonds on these ends, as the static solver's
        # operator holds them (toolkit.dem.operator.assemble: the same bond_stiffness_matrices and
        # block_matrix), scaled here instead of built again (at 10^6 disks 5-6 s of the plan)
        if not packing.n_bonds:
            raise InputError("packing has no bonds: nothing to load")
        self.ends, self.rows = ends, packing.rows
        w = ends.extend(np.column_stack([mass, mass, inertia]) ** -0.5).ravel()
        i, s = ends.i, ends.slot
        self.dof = np.column_stack([3 * i, 3 * i + 1, 3 * i + 2, 3 * s, 3 * s + 1, 3 * s + 2])
        wd = w[self.dof]
        H = bond_stiffness_matrices(d, k) if stiffness is None else stiffness[0]
        self.H = H * wd[:, :, None] * wd[:, None, :]
        self.size = 3 * (self.rows + len(ends.ghosts))
        self.flat = self.dof.ravel()
        self.matrix = self._blocks(i, s) if stiffness is None else _scaled(stiffness[1], w)

    def _blocks(self, i: np.ndarray, s: np.ndarray):
        """The 3 x 3 block-sparse matrix of the bonds on own-or-ghost disks (:func:`block_matrix`)."""
        return block_matrix(self.H, i, s, self.size // 3)

    def _own(self, z: np.ndarray) -> np.ndarray:
        """Per-DOF sums over own-or-ghost slots -> own DOFs (ghost parts sent to their owners)."""
        own = 3 * self.rows
        if self.ends.comm is None:
            return z[:own]
        # the ends' fixed Halo (one Alltoallv of the ghost rows), not a scatter_add that works the
        # pattern out again on every one of the Lanczos products
        ghosts = np.ascontiguousarray(z[own:]).reshape(-1, 3)
        return z[:own] + self.ends.halo.add_back(ghosts, self.rows).reshape(own)

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """H x for x this rank's DOFs (3 rows,) (collective)."""
        xe = self.ends.extend(x.reshape(-1, 3)).ravel()
        return self._own(self.matrix @ xe)  # scipy's own loops, not BLAS: no threads to oversubscribe

    def gershgorin(self) -> float:
        """Largest absolute row sum of H over all ranks (blocks of different bonds added in |.|)."""
        rowsum = np.abs(self.H).sum(axis=2)
        total = self._own(np.bincount(self.flat, rowsum.ravel(), self.size))
        return float(reduce.maximum(float(total.max(initial=0.0)), self.ends.comm))


def omega_max_bound(
    packing: Packing, k: np.ndarray, mass: np.ndarray, inertia: np.ndarray, *, comm=None
) -> float:
    """Upper bound of the highest angular frequency of the bonded network, rad/s.

    Gershgorin's theorem on M^-1/2 K M^-1/2 (K the assembled bond stiffness of
    :func:`bond_stiffness_matrices`, M the disk masses and disc inertias): the largest
    eigenvalue is at most the largest absolute row sum. Blocks of different bonds are summed in
    absolute value, which only loosens the bound (measured 1.3-1.6 x the true value on random
    packings). A distributed packing's row sums meet at the rows' owners; the maximum is over
    all ranks (collective).

    Parameters
    ----------
    packing : Packing
        Whole, or this rank's block (then ``comm``).
    k : (M, 3) ndarray
        Kr, Ks, Kb per bond (this rank's bonds).
    mass, inertia : (N,) ndarray
        kg and kg m^2 (per unit thickness), this rank's rows.
    """
    ends = BondEnds(packing, comm)
    net = Network(packing, ends, ends_vectors(packing, ends)[0], k, mass, inertia)
    return float(np.sqrt(net.gershgorin()))


#: Lanczos steps before the first convergence test (ARPACK's ncv for eigsh(k=1): 20)
_LANCZOS_FIRST = 20
_LANCZOS_MAX = 1000
#: residual tolerance of the top Ritz value, relative. The eigsh call this replaces had tol 1e-2 but
#: tested only at the end of each 20-step cycle (21-31 products). Tested at every step, 2e-3 is as
#: accurate or more on every packing measured (1k and 4k disks, Ks/Kr 0-1, Kb 0-R^2/3 Kr: error
#: 8e-6-1.4e-3, eigsh 4e-5-3.0e-3) at 21-48 products; 3e-3 stopped on a localised top mode's
#: neighbour 3e-3 low, as eigsh did
_LANCZOS_TOL = 2e-3


def _start_vector(first: int, count: int) -> np.ndarray:
    """Entries ``first .. first + count - 1`` of ``default_rng(0).standard_normal(3 N)``.

    The start vector does not depend on the number of ranks; no rank draws more than a chunk at
    a time (the draws before ``first`` are skipped chunk by chunk).
    """
    rng = np.random.default_rng(0)
    while first > 0:
        step = min(first, 1 << 20)
        rng.standard_normal(step)
        first -= step
    return rng.standard_normal(count)


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """This rank's part of a dot product, without BLAS (whose threads oversubscribe the cores MPI
    ranks already fill: 4 x slower at 2 ranks on 2 cores)."""
    return float(np.einsum("i,i->", a, b))


def _lanczos_top(net: Network, v: np.ndarray, size: int, *, tol: float = _LANCZOS_TOL) -> float:
    """Largest eigenvalue of the symmetric ``net`` by Lanczos from ``v``; nan if not converged.

    ARPACK's acceptance test of ``eigsh(k=1, which="LA", tol=tol)``, applied at every step after
    ``_LANCZOS_FIRST`` steps (ARPACK's first factorisation): the top Ritz value theta of the
    tridiagonal T_m is accepted when its residual beta_m |s_m| <= tol * theta, s the Ritz vector
    of T_m. The
    Krylov space is not restarted (three vectors are kept, no reorthogonalisation: lost
    orthogonality only duplicates converged Ritz values, the top one still approaches the
    largest eigenvalue from below). An invariant subspace (beta ~ 0, or m = size) ends it with
    the exact value. Reductions are in rank order, so every rank takes the same decisions.
    """
    from scipy.linalg import eigh_tridiagonal

    comm = net.ends.comm
    v = v / np.sqrt(reduce.ordered_total(_dot(v, v), comm))
    v_prev = np.zeros_like(v)
    alphas: list[float] = []
    betas: list[float] = []
    beta = scale = 0.0
    floor = np.finfo(float).eps ** (2.0 / 3.0)
    for m in range(1, _LANCZOS_MAX + 1):
        w = net.matvec(v) - beta * v_prev
        alpha = reduce.ordered_total(_dot(w, v), comm)
        w -= alpha * v
        beta = float(np.sqrt(reduce.ordered_total(_dot(w, w), comm)))
        alphas.append(alpha)
        betas.append(beta)
        scale = max(scale, abs(alpha) + beta)
        broke = beta <= 1e-13 * scale
        if broke or m >= min(_LANCZOS_FIRST, size):
            if m == 1:
                theta, last = alpha, 1.0
            else:
                ev, vec = eigh_tridiagonal(alphas, betas[:-1], select="i", select_range=(m - 1, m - 1))
                theta, last = float(ev[0]), abs(float(vec[-1, 0]))
            if broke or m >= size or beta * last <= tol * max(abs(theta), floor):
                log.debug("Lanczos: top eigenvalue %.6g after %d steps", theta, m)
                return theta
        v_prev, v = v, w / beta
    return float("nan")  # pragma: no cover - the caller falls back to the bound


def lanczos_omega(net: Network, packing: Packing, bound: float) -> float:
    """Top angular frequency of ``net`` by Lanczos, capped by (and falling back to) ``bound``."""
    first = 3 * (packing.part.offset if packing.part is not None else 0)
    lam = _lanczos_top(net, _start_vector(first, 3 * packing.rows), 3 * packing.n)
    if not np.isfinite(lam):  # pragma: no cover - not converged: fall back to the bound
        return bound
    return float(min(np.sqrt(max(lam, 0.0)), bound))


def omega_max_estimate(
    packing: Packing, k: np.ndarray, mass: np.ndarray, inertia: np.ndarray, *, comm=None
) -> float:
    """Highest angular frequency of the bonded network (Lanczos on M^-1/2 K M^-1/2), rad/s.

    Deterministic (fixed start vector, the same for any number of ranks: the one the former
    ``eigsh`` call used) and accurate to ~1e-3: Lanczos with ARPACK's acceptance test on the
    eigenvalue (tol 2e-3, see ``_LANCZOS_TOL``; measured 8e-6-1.4e-3 below the exact value on 1k
    and 4k random packings, as accurate as the former ``eigsh(tol=1e-2)`` or more in every case,
    21-48 matrix-vector products); capped by :func:`omega_max_bound`. The
    matrix-vector product is distributed for a distributed packing (collective, every rank
    calls it with its rows and bonds); nothing is gathered. Lanczos approaches the top eigenvalue
    from below, which the time step's safety factor covers.
    """
    ends = BondEnds(packing, comm)
    net = Network(packing, ends, ends_vectors(packing, ends)[0], k, mass, inertia)
    return lanczos_omega(net, packing, float(np.sqrt(net.gershgorin())))
