"""The static operator: tangent stiffness K of the bonded network and the load of a macroscopic strain.

The DEM's answer is the small-strain linear response of a bonded network (no contacts, no breakage),
so it is the solution of one sparse linear system per load case, K w = f. This module holds that
system: :func:`assemble` builds K (scipy sparse, 3 DOF per disk: ux, uy, theta, disk d at rows
3 d .. 3 d + 2) of a whole periodic packing, :func:`load_vector` the load f of an imposed strain
(exx, eyy, gxy), :func:`bond_forces` and :func:`stress` what a solved state gives back, and
:func:`solve` / :func:`static_tensor` a direct serial solve (one Cholesky factorisation for all cases) for the
tests and the measurements of issue 17. Its own module because it is the one place the linearised
network meets the macroscopic strain; the damped dynamics (:mod:`toolkit.dem.relax`) does not use it.
Not wired into the pipeline yet.

One operator, not a second formula
----------------------------------
The per-bond 6 x 6 blocks are :func:`toolkit.dem.network.bond_stiffness_matrices` of the
minimum-image bond vectors :func:`toolkit.dem.network.ends_vectors` and the per-bond Kr, Ks, Kb of
:func:`toolkit.dem.dynamics.bond_k` (the series rule between phases, as the data file's bond types);
they are summed by :func:`toolkit.dem.network.block_matrix`, the same assembly as the time step's
mass-weighted network operator and the coarse grid's bonds. So K is exactly the operator whose
top frequency sets the time step, without the mass weighting.

What LAMMPS linearises to (``bond_style bpm/rotational``, 2D, ``break no``, ``smooth no``)
------------------------------------------------------------------------------------------
Read from ``src/BPM/bond_bpm_rotational.cpp`` (``elastic_forces``), for a bond d = x1 - x2 = L n,
t = e_z x n, about its stress-free reference (the packing as read: r0 and the reference direction
are taken at the first force evaluation, so there is no prestress and no geometric stiffness):

- normal force Kr (|r| - r0): stretch (u1 - u2).n, stiffness Kr;
- tangential force Ks |r| gamma, gamma the angle of the bond direction relative to particle 2's
  frame, plus the relative-rotation part -Ks |r| (theta1 - theta2) / 2: together the shear
  displacement at the bond centre (u1 - u2).t - L/2 (theta1 + theta2), stiffness Ks. The lever arm
  of the shear couple on each disk is **half the bond length** (the code's ``0.5 * r_mag``), not
  the disk radius: a bond between disks of unequal radii is still split at its midpoint;
- bending couple Kb theta, theta = theta1 - theta2 (the in-plane part of the relative rotation);
  the twist term has no 2D degree of freedom.

Hence K_b = Kr h h^T + Ks g g^T + Kb b b^T per bond, :func:`~toolkit.dem.network.bond_stiffness_matrices`.
The generalised force K u is minus the (force, torque) LAMMPS reports for a small displacement
u of positions and orientations (``tests/unit/dem/test_operator.py`` checks it against ``run 0``).

The load of a strain (the decks' load cases)
--------------------------------------------
``relax_start.lmp`` applies exx and eyy by ``change_box ... scale ... remap`` and gxy by tilting
the box (``xy final gxy * ly``, remap: x += gxy y, a simple shear) **and rotating every disk by
-gxy/2** (``set ... quat``: the material spin of simple shear). Across the periodic images the
affine motion of a bond is therefore u1 - u2 = E d with E = [[exx, gxy], [0, eyy]] and
theta1 = theta2 = -gxy/2 (:func:`affine_bond_motion`); its shear displacement equals that of the
pure shear [[0, gxy/2], [gxy/2, 0]] without rotation, so either reading gives the same K and f.
The periodic fluctuation w then solves K w = f, f = -sum_b P_b^T K_b a_b (a_b the affine motion of
bond b on its 6 DOFs). Positions in the strained state: x + E x + w (the deck's remap plus w);
orientations: -gxy/2 + w_theta.

Stress
------
What ``compute stress/atom NULL virial`` sums (tension positive, per unit thickness):
sigma_ab = -(1/A) sum_b d_a f1_b, f1 the force on the first disk, the xy entry d_x f1_y as LAMMPS
tallies it (no symmetrisation; at equilibrium the sum is symmetric). To first order in the strain
the reference d and area A are used (the central difference of the decks cancels the second-order
term). Bending couples do not enter the virial.

Distributed packings (one rank's block, ``packing.part``)
---------------------------------------------------------
Bonds are stored on the rank of their first end; the second end is an own row or a ghost
(:class:`toolkit.dem.network.BondEnds`). :func:`assemble` then sums this rank's bonds into a
matrix on own-then-ghost slots (``K`` is (3 (rows + ghosts),) square: the ghost rows hold only this
rank's bonds' parts of them). A product y = K w (:func:`matvec`) fetches the ghosts' w (one
``blocks.fetch``), applies the local matrix and sends the sums into ghost rows back to their owners
(one ``blocks.scatter_add``): y is this rank's rows of the whole K w. :func:`load_vector` folds the
same way, :func:`bond_forces` fetches the ghost ends, :func:`stress` sums its bonds and reduces the
three numbers over the ranks in rank order (:func:`toolkit.mpi.reduce.ordered_total`: the same bits
on every rank). A whole packing makes no collective call and its stress is computed exactly as
before. :func:`factorise`, :func:`solve` and :func:`static_tensor` are direct serial solves: whole
packings only (the distributed solve is :mod:`toolkit.dem.twolevel`'s PCG behind
:class:`toolkit.dem.solver.StaticSolver`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.calibration.coefficients import Coefficients
from toolkit.dem.dynamics import bond_k, packing_types
from toolkit.dem.factor import cholesky
from toolkit.dem.network import BondEnds, block_matrix, bond_stiffness_matrices, ends_vectors
from toolkit.dem.stress import CASES
from toolkit.errors import InputError, ToolkitError
from toolkit.mpi import reduce

__all__ = [
    "DistributedNotImplemented",
    "StaticOperator",
    "assemble",
    "matvec",
    "affine_bond_motion",
    "load_vector",
    "bond_forces",
    "stress",
    "factorise",
    "solve",
    "static_tensor",
]


class DistributedNotImplemented(ToolkitError, NotImplementedError):
    """A direct serial solve (:func:`factorise`) was asked of a distributed packing's block."""


@dataclass(frozen=True)
class StaticOperator:
    """The tangent stiffness of a bonded periodic packing (or of one rank's bonds) and its bonds.

    Attributes
    ----------
    K : scipy.sparse.bsr_matrix, (3 N, 3 N)
        Symmetric positive semi-definite; null space the two translations on a connected packing
        with Kb > 0. N/m (translation rows and columns), N (mixed), N m (rotation). For a
        distributed block: this rank's bonds on own-then-ghost slots, (3 (rows + ghosts),) square
        (use :func:`matvec` for the rows of the whole K w).
    blocks : (M, 6, 6) ndarray
        Per-bond stiffness on (u1x, u1y, theta1, u2x, u2y, theta2).
    d : (M, 2) ndarray
        Minimum-image bond vectors x1 - x2, m (first end ``i``, second ``j``).
    i, j : (M,) ndarray
        Rows of the two ends of every bond (distributed: ``i`` own rows, ``j`` own-then-ghost
        slots, :class:`~toolkit.dem.network.BondEnds`).
    k : (M, 3) ndarray
        Kr, Ks (N/m), Kb (N m/rad) per bond.
    area : float
        Cell area, m^2.
    ends : BondEnds, optional
        The bond ends of a distributed block (None for a whole packing).
    """

    K: object
    blocks: np.ndarray
    d: np.ndarray
    i: np.ndarray
    j: np.ndarray
    k: np.ndarray
    area: float
    ends: BondEnds | None = None

    @property
    def distributed(self) -> bool:
        return self.ends is not None

    @property
    def comm(self):
        return None if self.ends is None else self.ends.comm

    @property
    def rows(self) -> int:
        """This rank's disks (all of them for a whole packing)."""
        return self.K.shape[0] // 3 if self.ends is None else self.ends.rows

    @property
    def size(self) -> int:
        """DOFs of this rank's rows (3 per disk)."""
        return 3 * self.rows

    @property
    def slots(self) -> int:
        """Own-then-ghost disks the bond arrays index (``K.shape[0] // 3``)."""
        return self.K.shape[0] // 3

    def extend(self, w: np.ndarray) -> np.ndarray:
        """Per-DOF ``w`` of own rows (3 rows, any trailing shape) followed by its ghost entries."""
        if self.ends is None:
            return w
        w = np.asarray(w)
        return self.ends.extend(w.reshape((self.rows, 3) + w.shape[1:])).reshape((-1,) + w.shape[1:])

    def fold(self, z: np.ndarray) -> np.ndarray:
        """Per-DOF sums on own-then-ghost slots -> own DOFs (the ghost parts sent to their owners).

        ``z`` is (3 slots,) or (3 slots, k): one ``scatter_add`` for all columns.
        """
        if self.ends is None:
            return z[: self.size]
        z = np.asarray(z, float)
        return self.fold_slots(z.reshape((self.slots, 3) + z.shape[1:])).reshape((self.size,) + z.shape[1:])

    def fold_slots(self, values: np.ndarray) -> np.ndarray:
        """Per-disk sums on own-then-ghost slots (slots, ...) -> own rows (rows, ...) (one scatter_add)."""
        values = np.asarray(values, float)
        rows = self.rows
        if self.ends is None:
            return values[:rows]
        return values[:rows] + self.ends.halo.add_back(values[rows:], rows)

    def dofs(self) -> np.ndarray:
        """(M, 6) DOF indices of every bond's block (own-then-ghost slots for a distributed block)."""
        i, j = self.i, self.j
        return np.column_stack([3 * i, 3 * i + 1, 3 * i + 2, 3 * j, 3 * j + 1, 3 * j + 2])


def assemble(packing, coefficients: Coefficients, comm=None) -> StaticOperator:
    """The tangent stiffness of a bonded periodic packing, or of this rank's bonds (module notes).

    Parameters
    ----------
    packing : Packing
        Whole (``part is None``), or this rank's block of a distributed one (then collective over
        ``comm``); bonded, periodic; tagged or untagged (one phase).
    coefficients : Coefficients
        Per-phase Kr, Ks, Kb; bonds between phases by the series rule (as the data file).
    comm : mpi4py communicator, optional
        Needed for a distributed packing.

    Raises
    ------
    InputError
        For a packing without bonds, or a distributed one without ``comm``.
    """
    if not packing.n_bonds:
        raise InputError("packing has no bonds: nothing to load")
    ends = BondEnds(packing, comm)
    _, _, names = packing_types(packing, ends.comm)
    k = bond_k(packing, coefficients.for_packing(names), ends=ends)
    d, _ = ends_vectors(packing, ends)
    H = bond_stiffness_matrices(d, k)
    slots = packing.rows + len(ends.ghosts)
    K = block_matrix(H, ends.i, ends.slot, slots)
    return StaticOperator(
        K=K,
        blocks=H,
        d=d,
        i=ends.i,
        j=ends.slot,
        k=k,
        area=float(packing.area),
        ends=None if ends.comm is None else ends,
    )


def matvec(op: StaticOperator, w: np.ndarray) -> np.ndarray:
    """K w on this rank's rows, ``w`` (3 rows,) or (3 rows, k) (collective for a distributed block)."""
    if op.ends is None:
        return op.K @ w
    return op.fold(op.K @ op.extend(w))


def _strain(strain) -> tuple[float, float, float]:
    e = np.asarray(strain, float).ravel()
    if e.shape != (3,) or not np.all(np.isfinite(e)):
        raise InputError(f"strain {strain!r} must be three finite numbers (exx, eyy, gxy)")
    return float(e[0]), float(e[1]), float(e[2])


def affine_bond_motion(d: np.ndarray, strain) -> np.ndarray:
    """(M, 6) affine motion of every bond on (u1x, u1y, theta1, u2x, u2y, theta2), as the decks apply it.

    u1 - u2 = E d with E = [[exx, gxy], [0, eyy]] (box scaled and tilted, positions remapped; the
    whole relative displacement is put on the first end), theta1 = theta2 = -gxy / 2 (the disks
    rotated with the material spin of the simple shear, ``relax_start.lmp``).
    """
    exx, eyy, gxy = _strain(strain)
    a = np.zeros((len(d), 6))
    a[:, 0] = exx * d[:, 0] + gxy * d[:, 1]
    a[:, 1] = eyy * d[:, 1]
    a[:, 2] = a[:, 5] = -0.5 * gxy
    return a


def load_vector(op: StaticOperator, strain) -> np.ndarray:
    """f = -sum_b P_b^T K_b a_b, (3 N,): the load on the periodic fluctuation of strain (exx, eyy, gxy)."""
    g = np.einsum("mab,mb->ma", op.blocks, affine_bond_motion(op.d, strain))
    if op.ends is None:
        return -np.bincount(op.dofs().ravel(), g.ravel(), op.size)
    return -op.fold(np.bincount(op.dofs().ravel(), g.ravel(), 3 * op.slots))


def bond_forces(op: StaticOperator, w: np.ndarray, strain) -> np.ndarray:
    """(M, 6) generalised bond forces K_b (P_b w + a_b): minus the force and torque on each end.

    ``w`` is the periodic fluctuation (3 N,) (positions and orientations beyond the affine motion
    of ``strain``): this rank's rows of a distributed block (the ghost ends fetched, collective).
    """
    q = op.extend(np.asarray(w, float).ravel())[op.dofs()] + affine_bond_motion(op.d, strain)
    return np.einsum("mab,mb->ma", op.blocks, q)


def stress(op: StaticOperator, w: np.ndarray, strain) -> np.ndarray:
    """Average stress (xx, yy, xy), Pa per unit thickness, tension positive, as compute stress/atom sums it.

    sigma_ab = -(1/A) sum_b d_a f1_b with f1 = -(K_b q_b)[:2] the bond's force on its first disk;
    xy = d_x f1_y (LAMMPS's tally), reference d and A (first order in the strain). A distributed
    block's sums are reduced in rank order (collective; the same bits on every rank).
    """
    g = bond_forces(op, w, strain)
    d = op.d
    sums = np.array([np.sum(d[:, 0] * g[:, 0]), np.sum(d[:, 1] * g[:, 1]), np.sum(d[:, 0] * g[:, 1])])
    if op.ends is not None:
        sums = np.asarray(reduce.ordered_total(sums, op.comm), float)
    return sums / op.area


def factorise(op: StaticOperator, *, pin: int = 0):
    """One sparse factorisation of K with the rigid translations removed: (factor, kept DOFs).

    The translations are removed by fixing ux, uy of disk ``pin`` (and its rotation when no bond has
    a shear stiffness: the rotations are then held by bending alone, which a uniform spin of every
    disk does not load, a third null mode); the reduced matrix is then
    positive definite on a connected packing with Kb > 0. ``factor.solve(f[keep])`` gives w[keep];
    :class:`~toolkit.dem.factor.SingularOperator` when it is not (a floppy network).

    A network of several clusters (slabs that void layers cut apart, each spanning the sample
    along the layers: :mod:`toolkit.packing.spanning`) has two translations per cluster; each
    cluster's first disk is pinned too (``pin`` in its own). The load on each cluster sums to zero
    (its bonds' forces are internal), so the solve is exact and the pins carry no force: a slab
    that cannot resist a strain takes it as a rigid motion, and its stress is zero.

    Raises
    ------
    DistributedNotImplemented
        For a distributed block (solve it with :class:`toolkit.dem.solver.StaticSolver`).
    """
    if op.ends is not None:
        raise DistributedNotImplemented(
            "static operator: a direct factorisation needs the whole packing; a distributed block "
            "is solved by toolkit.dem.solver.StaticSolver (PCG)"
        )
    from toolkit.tagging import _components

    labels = _components(op.size // 3, np.column_stack([op.i, op.j]))
    pins = np.unique(labels, return_index=True)[1]
    pins[labels[pin]] = pin
    keep = np.ones(op.size, bool)
    keep[3 * pins], keep[3 * pins + 1] = False, False
    if not np.any(op.k[:, 1] > 0):  # no shear stiffness: a uniform spin of each cluster costs nothing
        keep[3 * pins + 2] = False
    # CHOLMOD (toolkit.dem.factor), as the PCG blocks: K is SPD on the kept DOFs. Measured on the
    # 16,000-disk oil-shale packing, quiet machine: factorisation 0.62 s against SuperLU's 0.96 s
    # (symmetric mode, MMD), solve of 3 cases 0.012 s against 0.052 s. SuperLU released the GIL,
    # which let the former calibration factorise two points at once in threads; the calibration
    # now factorises only its two anchors and preconditions every other point with them
    # (toolkit.calibration.response), so the triangular solves are what counts.
    lu = cholesky(op.K.tocsc()[keep][:, keep])
    return lu, keep


def solve(op: StaticOperator, strains, *, pin: int = 0) -> list[np.ndarray]:
    """The fluctuations w (3 N,) of K w = f for each strain in ``strains``: one factorisation for all."""
    lu, keep = factorise(op, pin=pin)
    out = []
    for e in strains:
        w = np.zeros(op.size)
        w[keep] = lu.solve(load_vector(op, e)[keep])
        out.append(w)
    return out


def static_tensor(op: StaticOperator) -> np.ndarray:
    """C (3 x 3 Voigt, engineering shear, Pa per unit thickness) of the three unit load cases.

    Column j is the stress of the solved state of a unit strain in component j of :data:`CASES`
    (the response is linear: no amplitude, no central difference needed). Not symmetrised.
    """
    unit = np.eye(len(CASES))
    return np.column_stack([stress(op, w, e) for w, e in zip(solve(op, unit), unit, strict=True)])
