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
from toolkit.dem import operator, twolevel
from toolkit.dem.stress import CASES
from toolkit.errors import InputError
from toolkit.mpi import reduce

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
    method : str
        ``"auto"`` (direct for a whole packing, PCG for a distributed block), ``"direct"`` or
        ``"pcg"`` (PCG on a whole packing too: for tests and measurements).
    options : toolkit.dem.twolevel.Options, optional
        The PCG's preconditioner (defaults: the measured choice).
    """

    def __init__(
        self,
        packing,
        coefficients: Coefficients,
        *,
        comm=None,
        rtol: float = RTOL,
        method: str = "auto",
        options: twolevel.Options | None = None,
    ):
        if method not in ("auto", "direct", "pcg"):
            raise InputError(f"static solver: method={method!r} must be 'auto', 'direct' or 'pcg'")
        if not (np.isfinite(rtol) and 0.0 < rtol < 1.0):
            raise InputError(f"static solver: rtol={rtol!r} must be in (0, 1)")
        distributed = packing.part is not None
        if distributed and method == "direct":
            raise operator.DistributedNotImplemented(
                "static solver: method='direct' needs the whole packing; a distributed block is solved by PCG"
            )
        self.packing, self.comm, self.rtol = packing, comm, rtol
        self.iterative = distributed or method == "pcg"
        self.seconds = {"assemble": 0.0, "factorise": 0.0, "solve": 0.0}
        t0 = time.perf_counter()
        self.op = operator.assemble(packing, coefficients, comm if distributed else None)
        self.seconds["assemble"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if self.iterative:
            self.precond = twolevel.TwoLevel(self.op, packing, options or twolevel.Options())
        else:
            self._lu, self._keep = operator.factorise(self.op)
        self.seconds["factorise"] = time.perf_counter() - t0

    def _norm(self, v: np.ndarray) -> np.ndarray:
        """Column norms over all ranks."""
        part = np.einsum("ij,ij->j", v, v)
        return np.sqrt(np.asarray(reduce.ordered_total(part, self.op.comm), float))

    def solve(self, strain) -> Solution:
        """The fluctuation and stress of one strain (exx, eyy, gxy)."""
        return self.solve_many([strain])[0]

    def solve_many(self, strains) -> list[Solution]:
        """:meth:`solve` of every strain; the PCG iterates all of them together (shared products)."""
        t0 = time.perf_counter()
        es = [tuple(float(v) for v in np.asarray(e, float).ravel()) for e in strains]
        f = np.column_stack([operator.load_vector(self.op, e) for e in es])
        if self.iterative:
            # the true residual of f less its mean force (round-off: K w cannot balance it)
            result = twolevel.pcg(self.op, self.precond, f, self.packing.n, rtol=self.rtol)
            w, iterations, residual = result.w, result.iterations, result.residual
        else:
            w = np.zeros_like(f)
            for c in range(f.shape[1]):
                w[self._keep, c] = self._lu.solve(f[self._keep, c])
            iterations = np.zeros(f.shape[1], np.int64)
            residual = self._norm(operator.matvec(self.op, w) - f) / np.maximum(self._norm(f), 1e-300)
        out = [
            Solution(
                strain=e,
                w=w[:, c].reshape(-1, 3),
                stress=operator.stress(self.op, w[:, c], e),
                residual=float(residual[c]),
                iterations=int(iterations[c]),
            )
            for c, e in enumerate(es)
        ]
        self.seconds["solve"] += time.perf_counter() - t0
        return out

    def tensor(self, cases=CASES) -> np.ndarray:
        """C (3 x 3 Voigt, engineering shear, Pa per unit thickness); NaN columns for cases not asked."""
        C = np.full((3, 3), np.nan)
        cases = list(cases)
        for case, sol in zip(cases, self.solve_many([unit_strain(c) for c in cases]), strict=True):
            C[:, CASES.index(case)] = sol.stress
        return C

    def bond_motion(self, w: np.ndarray, strain) -> np.ndarray:
        """(M, 6) total motion of every own bond on (u1x, u1y, theta1, u2x, u2y, theta2).

        ``w`` is this rank's rows (rows, 3); a distributed block's ghost ends are fetched
        (collective).
        """
        w = self.op.extend(np.asarray(w, float).reshape(-1))
        return w[self.op.dofs()] + operator.affine_bond_motion(self.op.d, strain)
