"""Coarse-scale correction of a relaxation: a periodic bilinear grid over the cell.

Why
---
Damped dynamics relaxes a disturbance of wavelength lambda in ~lambda / (d omega_max dt) steps:
the non-affine field of a heterogeneous sample, whose longest waves span the cell, needs ~sqrt(N)
steps (measured: N^0.57, 17,000 steps per relaxation projected at 1M disks). A two-level
iteration removes that growth: every ``cycle`` steps of the damped dynamics (the smoother, which
settles the short waves), the long waves are corrected at once on a coarse grid whose spacing is a
few disk diameters. Measured on the oil-shale packing (2 ranks, six relaxations, tol 3e-4):
16k disks 1440-2160 -> 460-610 steps per relaxation, 64k 2880-4080 -> 510-660: the steps no
longer grow with N (README, "Relaxation cost").

Method
------
- **Grid.** nx x ny nodes, periodic, spacing ~``spacing`` mean diameters, in the fractional
  coordinates of the reference (unstrained) cell. A disk at reference fractional position s moves
  with the bilinear (Q1) interpolation of the nodal displacements U, u(s) = sum_a N_a(s) U_a, and
  turns with the field's local rotation theta = (d u_y / dx - d u_x / dy) / 2 (a disk carried by a
  smooth field spins with it; without it the correction would shear every bond).
- **Coarse operator.** Q1 finite elements (2 x 2 Gauss points) with a constant stiffness per
  element: the affine (Voigt) stiffness of the bonds whose midpoints lie in it,
  C = (1 / A_e) sum L^2 (Kr a a^T + Ks b b^T), a the normal and b the shear strain of a bond of
  direction n (Voigt, engineering shear). Phases, pores (empty elements) and contrasts enter
  through the bonds themselves; no phase moduli are needed. An element's smallest eigenvalue is
  raised to 1e-6 of the mean element stiffness where it is below (an element with one bond, or
  none, is singular), so the operator is never singular beyond the translations. Assembled
  identically on every rank from one reduction of 6 numbers per element, factorised once (sparse
  LU, one node pinned: the periodic problem is defined up to a translation) and used by every
  relaxation of a run.
- **Correction.** The elastic residual (forces and torques plus the damping force, one ``run 0``) is
  restricted to the nodes (P^T r, one reduction of 2 numbers per node), the coarse problem solved,
  and the prolonged step d = P U taken with the exact line-search length
  alpha = r.d / (d.(r - r(d))) of the linear response (a second ``run 0``): the step lowers the
  energy whatever the error of the Voigt operator. The smoother's velocities are kept.

Every rank works on its own LAMMPS atoms only; the reductions carry coarse-grid arrays
(O(N / spacing^2)), never per-atom ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from toolkit.errors import InputError
from toolkit.mpi import reduce

__all__ = ["CoarseGrid", "bilinear_weights", "coarse_grid", "Correction", "correct"]

#: Gauss points of the 2 x 2 rule on [0, 1]
_GAUSS = 0.5 + 0.5 * np.array([-1.0, 1.0]) / np.sqrt(3.0)

#: floor of every element's smallest eigenvalue, relative to the mean element stiffness (coarse_grid)
FLOOR = 1e-6


def bilinear_weights(nx: int, ny: int, box, x: np.ndarray, y: np.ndarray):
    """Periodic Q1 shape functions of an nx x ny grid over ``box``: nodes (M, 4), values (M, 4), x
    and y derivatives (M, 4, 1/m) at positions ``x``, ``y`` (m, any image: wrapped into the cell).

    Node a = ix * ny + iy; the grid geometry :class:`CoarseGrid` and the static solver's coarse
    space (:mod:`toolkit.dem.twolevel`) share.
    """
    xlo, xhi, ylo, yhi = box
    hx, hy = (xhi - xlo) / nx, (yhi - ylo) / ny
    ux = ((np.asarray(x) - xlo) / (xhi - xlo) % 1.0) * nx
    uy = ((np.asarray(y) - ylo) / (yhi - ylo) % 1.0) * ny
    ix = np.minimum(ux.astype(np.int64), nx - 1)
    iy = np.minimum(uy.astype(np.int64), ny - 1)
    fx, fy = ux - ix, uy - iy
    jx, jy = (ix + 1) % nx, (iy + 1) % ny
    nid = np.stack([ix * ny + iy, jx * ny + iy, ix * ny + jy, jx * ny + jy], 1)
    w = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], 1)
    wx = np.stack([-(1 - fy), 1 - fy, -fy, fy], 1) / hx
    wy = np.stack([-(1 - fx), -fx, 1 - fx, fx], 1) / hy
    return nid, w, wx, wy


@dataclass(frozen=True)
class CoarseGrid:
    """A periodic nx x ny bilinear grid over the reference cell and its factorised operator.

    Attributes
    ----------
    nx, ny : int
        Nodes (= elements) along x and y.
    box : (4,) tuple
        Reference cell (xlo, xhi, ylo, yhi), m.
    moduli : (nx ny, 3, 3) ndarray
        Affine (Voigt) stiffness of the bonds of every element e = ix * ny + iy, Pa per unit
        thickness (Voigt xx, yy, xy, engineering shear).
    stiffness : scipy.sparse matrix
        The coarse operator (element eigenvalues floored at ``FLOOR`` of the mean), (2 nx ny,
        2 nx ny), N/m per unit thickness; dof 2a, 2a+1 are the x, y displacements of node
        a = ix * ny + iy. Its only zero modes are the two translations.
    """

    nx: int
    ny: int
    box: tuple[float, float, float, float]
    moduli: np.ndarray
    stiffness: object
    _lu: object

    @property
    def nodes(self) -> int:
        return self.nx * self.ny

    def weights(self, x: np.ndarray, y: np.ndarray):
        """Nodes (M, 4), values (M, 4) and x, y derivatives (M, 4, 1/m) of the shape functions at
        reference positions ``x``, ``y`` (m, any image: wrapped into the cell)."""
        return bilinear_weights(self.nx, self.ny, self.box, x, y)

    def restrict(self, weights, force: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """P^T r of this rank's disks: (nodes, 2) N, the work conjugate of the nodal displacements."""
        nid, w, wx, wy = weights
        rx = w * force[:, :1] - 0.5 * wy * torque[:, None]
        ry = w * force[:, 1:2] + 0.5 * wx * torque[:, None]
        return np.column_stack(
            [
                np.bincount(nid.ravel(), rx.ravel(), self.nodes),
                np.bincount(nid.ravel(), ry.ravel(), self.nodes),
            ]
        )

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Nodal displacements U (nodes, 2) m for nodal forces ``rhs`` (nodes, 2) N (node 0 pinned)."""
        u = np.zeros(2 * self.nodes)
        u[2:] = self._lu.solve(np.ravel(rhs)[2:])
        return u.reshape(self.nodes, 2)

    def prolong(self, weights, u: np.ndarray):
        """Displacement (M, 2) m and rotation (M,) rad of the disks for nodal displacements ``u``."""
        nid, w, wx, wy = weights
        ux, uy = u[:, 0][nid], u[:, 1][nid]
        disp = np.column_stack([(w * ux).sum(1), (w * uy).sum(1)])
        theta = 0.5 * ((wx * uy).sum(1) - (wy * ux).sum(1))
        return disp, theta


def coarse_grid(
    box: tuple[float, float, float, float],
    midpoints: np.ndarray,
    vectors: np.ndarray,
    k: np.ndarray,
    *,
    diameter: float,
    spacing: float,
    comm=None,
) -> CoarseGrid:
    """The coarse grid and operator of a bond network (collective over ``comm``: one reduction).

    Parameters
    ----------
    box : (4,) tuple
        Reference cell (xlo, xhi, ylo, yhi), m.
    midpoints : (M, 2) ndarray
        This rank's bond midpoints, m (any periodic image).
    vectors : (M, 2) ndarray
        Bond vectors, m.
    k : (M, >= 2) ndarray
        Kr, Ks of each bond, N/m per unit thickness.
    diameter : float
        Mean disk diameter, m.
    spacing : float
        Target node spacing in mean diameters (>= 1); at least 2 nodes along each side.
    """
    if not (np.isfinite(spacing) and spacing >= 1.0):
        raise InputError(f"coarse grid: spacing={spacing!r} must be >= 1 mean diameter")
    xlo, xhi, ylo, yhi = box
    lx, ly = xhi - xlo, yhi - ylo
    nx = max(2, int(round(lx / (spacing * diameter))))
    ny = max(2, int(round(ly / (spacing * diameter))))
    hx, hy = lx / nx, ly / ny
    # affine (Voigt) stiffness of the bonds of every element, upper triangle of the 3 x 3 Voigt matrix
    length = np.hypot(vectors[:, 0], vectors[:, 1])
    n = vectors / np.where(length > 0, length, 1.0)[:, None]
    a = np.column_stack([n[:, 0] ** 2, n[:, 1] ** 2, n[:, 0] * n[:, 1]])
    b = np.column_stack([-n[:, 0] * n[:, 1], n[:, 0] * n[:, 1], 0.5 * (n[:, 0] ** 2 - n[:, 1] ** 2)])
    ex = np.minimum((((midpoints[:, 0] - xlo) / lx % 1.0) * nx).astype(np.int64), nx - 1)
    ey = np.minimum((((midpoints[:, 1] - ylo) / ly % 1.0) * ny).astype(np.int64), ny - 1)
    element = ex * ny + ey
    upper = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    kn, ks = k[:, 0] * length**2, k[:, 1] * length**2
    c = np.stack(
        [np.bincount(element, kn * a[:, i] * a[:, j] + ks * b[:, i] * b[:, j], nx * ny) for i, j in upper], 1
    )
    c = reduce.total(c, comm) / (hx * hy)
    cmat = np.empty((nx * ny, 3, 3))
    for col, (i, j) in enumerate(upper):
        cmat[:, i, j] = cmat[:, j, i] = c[:, col]
    # An element with too few bonds (one bond direction, or Ks = 0 on a line) or none (a pore) is
    # singular, and so would be the whole operator beyond its two translations; whether a sparse LU
    # then meets an exactly zero pivot depends on round-off (it did for a single-bond grid with
    # numpy 2.4.6 / scipy 1.17.1 on one machine, not on another). So every element's smallest
    # eigenvalue is raised to FLOOR x the mean element stiffness where it is below (an isotropic
    # addition; elements above the floor, i.e. every element of a bonded solid, are untouched).
    # With every element positive definite, the periodic Q1 operator (2 x 2 Gauss points: full
    # integration, no hourglass modes) has only the two translations as zero modes, which the
    # pinned node removes: the factorised operator is symmetric positive definite. The floor only
    # sets how pores and mechanisms follow their neighbours; the exact line search makes any coarse
    # step a descent step.
    scale = float(np.mean(cmat[:, 0, 0] + cmat[:, 1, 1] + cmat[:, 2, 2])) / 3.0 if nx * ny else 0.0
    if not (np.isfinite(scale) and scale > 0.0):
        scale = 1.0  # no bonds at all: the operator is the floor alone (its right-hand sides are zero)
    lowest = np.linalg.eigvalsh(cmat)[:, 0]
    raise_by = np.maximum(FLOOR * scale - lowest, 0.0)
    floored = cmat + raise_by[:, None, None] * np.eye(3)
    ke = np.zeros((nx * ny, 8, 8))
    for gx in _GAUSS:
        for gy in _GAUSS:
            dx = np.array([-(1 - gy), 1 - gy, -gy, gy]) / hx
            dy = np.array([-(1 - gx), -gx, 1 - gx, gx]) / hy
            bm = np.zeros((3, 8))
            bm[0, 0::2], bm[1, 1::2] = dx, dy
            bm[2, 0::2], bm[2, 1::2] = dy, dx
            ke += np.einsum("ki,ekl,lj->eij", bm, floored, bm) * (hx * hy / 4)
    ix, iy = np.divmod(np.arange(nx * ny), ny)
    jx, jy = (ix + 1) % nx, (iy + 1) % ny
    nodes = np.stack([ix * ny + iy, jx * ny + iy, ix * ny + jy, jx * ny + jy], 1)
    dofs = np.stack([2 * nodes, 2 * nodes + 1], 2).reshape(-1, 8)
    size = 2 * nx * ny
    stiff = sp.coo_matrix(
        (ke.ravel(), (np.repeat(dofs, 8, axis=1).ravel(), np.tile(dofs, (1, 8)).ravel())), shape=(size, size)
    ).tocsc()
    lu = spla.splu(stiff[2:, 2:].tocsc())
    return CoarseGrid(nx, ny, (xlo, xhi, ylo, yhi), cmat, stiff, lu)


@dataclass(frozen=True)
class Correction:
    """One coarse correction: line-search length and the relative stress change it made."""

    alpha: float
    stress_change: float


#: trailing shape of the per-atom arrays read (for a rank without atoms)
_WIDTH = {"type": (), "x": (3,), "v": (3,), "f": (3,), "omega": (3,), "torque": (3,), "quat": (4,)}


class _Atoms:
    """This rank's LAMMPS atoms now (re-read after every run: runs may sort or migrate atoms)."""

    def __init__(self, engine, grid: CoarseGrid, gamma_t: np.ndarray, gamma_r: np.ndarray):
        self.engine = engine
        self.rows = rows = engine.nlocal()
        ref = engine.fix_per_atom("reference") if rows else None
        ref = np.asarray(ref)[:rows] if ref is not None else np.zeros((0, 2))
        self.weights = grid.weights(ref[:, 0], ref[:, 1])
        self.kind = self._get("type") - 1
        self.gamma_t, self.gamma_r = gamma_t, gamma_r

    def _get(self, name: str) -> np.ndarray:
        values = self.engine.atom_array(name) if self.rows else None
        if values is None:  # a rank without atoms: LAMMPS gives no array
            return np.zeros((0,) + _WIDTH[name])
        return values[: self.rows]

    def residual(self):
        """Elastic force (rows, 2) and torque (rows,): the total minus the damping force."""
        force = self._get("f")[:, :2] + self.gamma_t[self.kind, None] * self._get("v")[:, :2]
        torque = self._get("torque")[:, 2] + self.gamma_r[self.kind] * self._get("omega")[:, 2]
        return force, torque

    def move(self, disp: np.ndarray, theta: np.ndarray) -> None:
        x, q = self._get("x"), self._get("quat")
        x[:, :2] += disp
        angle = 2.0 * np.arctan2(q[:, 3], q[:, 0]) + theta  # 2D: rotations about z only
        q[:, 0], q[:, 3] = np.cos(0.5 * angle), np.sin(0.5 * angle)
        q[:, 1:3] = 0.0


def correct(engine, grid: CoarseGrid, stress, gamma_t, gamma_r) -> Correction:
    """Apply one coarse correction to the LAMMPS state of ``engine`` (every rank calls it).

    Parameters
    ----------
    engine : toolkit.lammps.engine.Engine
        Set up with the load deck: ``fix reference`` (store/state x y of the reference positions),
        2D bpm/sphere atoms, ``fix viscous`` / ``viscous/sphere`` with these coefficients.
    grid : CoarseGrid
    stress : callable
        ``stress()`` -> the current average stress (3,), read after a ``run 0``.
    gamma_t, gamma_r : (n_types,) array_like
        Damping coefficients per atom type (kg/s, kg m^2/s) in force now: the elastic residual is
        the total force plus the damping force (the velocities are kept).
    """
    comm = engine.comm
    gamma_t, gamma_r = np.asarray(gamma_t, float), np.asarray(gamma_r, float)
    engine.command("run 0 post no", where="coarse correction")
    before = np.asarray(stress())
    atoms = _Atoms(engine, grid, gamma_t, gamma_r)
    f0, t0 = atoms.residual()
    u = grid.solve(reduce.total(grid.restrict(atoms.weights, f0, t0), comm))
    disp, theta = grid.prolong(atoms.weights, u)
    work0 = np.sum(f0 * disp) + np.sum(t0 * theta)
    atoms.move(disp, theta)
    engine.command("run 0 post no", where="coarse correction")
    atoms = _Atoms(engine, grid, gamma_t, gamma_r)
    f1, t1 = atoms.residual()
    disp, theta = grid.prolong(atoms.weights, u)
    work0, work1 = reduce.total(np.array([work0, np.sum(f1 * disp) + np.sum(t1 * theta)]), comm)
    curvature = work0 - work1  # d.K d of the linear response
    alpha = float(work0 / curvature) if curvature > 0 else 0.0
    atoms.move((alpha - 1.0) * disp, (alpha - 1.0) * theta)
    engine.command("run 0 post no", where="coarse correction")
    after = np.asarray(stress())
    norm = max(float(np.linalg.norm(after)), 1e-300)
    return Correction(alpha, float(np.linalg.norm(after - before) / norm))
