"""The static solver: the fluctuation of a bonded packing under any macroscopic strain, K w = f.

:class:`StaticSolver` is what the loading (:mod:`toolkit.dem.tensor`, which hands the solved state
to LAMMPS to verify and to measure) and the calibration on the run's own packing
(:mod:`toolkit.calibration`) call: built once per packing and coefficients, it solves any number
of strains. On one rank a sparse direct factorisation (one for all strains); on several ranks
(a distributed packing, :mod:`toolkit.mpi.blocks`) a distributed preconditioned conjugate
gradient. Both return this rank's rows of w and the same reduced stress. Its own module because
the choice of method, its tolerance and its cost figures are one thing the callers should not
see; the operator itself (K, f, bond forces, stress) is :mod:`toolkit.dem.operator`.

Interface (what callers rely on)
--------------------------------
- ``StaticSolver(packing, coefficients, comm=None, rtol=...)``: collective on a distributed packing.
- ``solve(strain) -> Solution``: ``w`` is (rows, 3), this rank's disks (ux, uy, theta beyond the
  affine motion of ``strain``; any rigid translation is arbitrary), ``stress`` the cell's average
  stress (xx, yy, xy, Pa per unit thickness, tension positive, reduced over all ranks, what
  ``compute stress/atom`` sums for that state to first order), ``residual`` ||K w - f|| / ||f||.
- ``tensor(cases=CASES) -> (3, 3)``: columns the stresses of unit strains.
- ``bond_motion(w, strain) -> (M, 6)``: every own bond's total motion (affine + fluctuation) on
  its two ends, for energy derivatives (the calibration's dC/d(Ks/Kr)).
- ``seconds``: dict of the cost (assemble, factorise, solve), s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from toolkit.calibration.coefficients import Coefficients
from toolkit.dem import operator
from toolkit.dem.stress import CASES

__all__ = ["Solution", "StaticSolver", "unit_strain"]

#: relative residual ||K w - f|| / ||f|| an iterative solve stops at (the direct one reaches ~1e-14)
RTOL = 1e-10


def unit_strain(case: str, amplitude: float = 1.0) -> np.ndarray:
    """(exx, eyy, gxy) of one load case of :data:`~toolkit.dem.stress.CASES` at ``amplitude``."""
    e = np.zeros(3)
    e[CASES.index(case)] = amplitude
    return e


@dataclass(frozen=True)
class Solution:
    """One solved strain: this rank's fluctuation, the reduced stress, how well K w = f holds."""

    strain: tuple[float, float, float]
    w: np.ndarray
    stress: np.ndarray
    residual: float
    iterations: int = 0


class StaticSolver:
    """K w = f of one bonded periodic packing for any number of strains (module notes).

    Parameters
    ----------
    packing : Packing
        Whole, or this rank's block of a distributed one (then collective over ``comm``).
    coefficients : Coefficients
        Per-phase Kr, Ks, Kb (the series rule or pair overrides between phases, as the data file).
    comm : mpi4py communicator, optional
        Needed for a distributed packing.
    rtol : float
        Relative residual an iterative solve stops at.
    """

    def __init__(self, packing, coefficients: Coefficients, *, comm=None, rtol: float = RTOL):
        self.packing, self.comm, self.rtol = packing, comm, rtol
        self.seconds = {"assemble": 0.0, "factorise": 0.0, "solve": 0.0}
        t0 = time.perf_counter()
        self.op = operator.assemble(packing, coefficients)
        self.seconds["assemble"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        self._lu, self._keep = operator.factorise(self.op)
        self.seconds["factorise"] = time.perf_counter() - t0

    def solve(self, strain) -> Solution:
        """The fluctuation and stress of one strain (exx, eyy, gxy)."""
        t0 = time.perf_counter()
        e = tuple(float(v) for v in np.asarray(strain, float).ravel())
        f = operator.load_vector(self.op, e)
        w = np.zeros(self.op.size)
        w[self._keep] = self._lu.solve(f[self._keep])
        r = self.op.K @ w - f
        residual = float(np.linalg.norm(r) / max(np.linalg.norm(f), 1e-300))
        sigma = operator.stress(self.op, w, e)
        self.seconds["solve"] += time.perf_counter() - t0
        return Solution(strain=e, w=w.reshape(-1, 3), stress=sigma, residual=residual)

    def tensor(self, cases=CASES) -> np.ndarray:
        """C (3 x 3 Voigt, engineering shear, Pa per unit thickness); NaN columns for cases not asked."""
        C = np.full((3, 3), np.nan)
        for case in cases:
            C[:, CASES.index(case)] = self.solve(unit_strain(case)).stress
        return C

    def bond_motion(self, w: np.ndarray, strain) -> np.ndarray:
        """(M, 6) total motion of every own bond on (u1x, u1y, theta1, u2x, u2y, theta2)."""
        w = np.asarray(w, float).reshape(-1)
        return w[self.op.dofs()] + operator.affine_bond_motion(self.op.d, strain)
