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
- ``seconds``: dict of the cost (assemble, factorise, solve), s; for PCG ``factorise`` is the
  block LUs plus the coarse grid (split in ``precond.seconds``: blocks, coarse).
- ``solve_many(strains)``: :meth:`solve` of several strains; PCG iterates them together (one
  product with K, one block solve, one coarse solve per iteration for all), so ``tensor()`` costs
  about one solve's communication. ``Solution.iterations`` is the PCG count (0 for the direct solve).
- ``method="pcg"`` (keyword, optional) forces PCG on a whole packing (tests, measurements);
  ``options`` (:class:`toolkit.dem.twolevel.Options`) its preconditioner.

Which method
------------
A whole packing (one rank): one sparse Cholesky factorisation (CHOLMOD) for all strains
(:func:`toolkit.dem.operator.factorise`). With ``reuse=`` (the calibration's points), PCG
preconditioned by the other solver's factorisation instead. A distributed block:
:func:`toolkit.dem.twolevel.pcg` with block-Jacobi LUs of each rank's block and the Galerkin
coarse grid (module notes there); w is returned with zero mean translation (the direct solve pins
disk 0; the stress does not depend on it).

Measured (``benchmarks/bench_static_mpi.py``, this 2-core machine shared with other jobs, so
seconds are +-30 %; 16k = the oil-shale packing, 15,359 disks, 31,239 bonds, six phases with Kr
spread geometrically 1 .. contrast):

============================  ==========  ==========  =============================================
16k, three unit cases          contrast 1  1000:1      notes
============================  ==========  ==========  =============================================
serial splu, 1 rank            1.3 s       1.1 s       assemble 0.1, LU 0.9-1.1, 3 solves 0.1
PCG, 2 ranks (default)         5.0 s       6.0 s       34-35 / 43-45 iterations; LU + coarse 1.0-1.1 s
============================  ==========  ==========  =============================================

At 1000:1 on 2 ranks (iterations of the three cases): deflation (A-DEF2, the default) 45, 43, 44
and the symmetric coarse-block-coarse product 45, 43, 44 (two more products with K per
iteration: 7.1 s against 4.7 s of solve), additive 63, 62, 62; the field's rotation prolonged to
theta 44 against 50 with theta left to the fine level; coarse spacing 2 / 4 / 8 diameters: 26 /
44 / 72 iterations (3844 / 961 / 225 nodes; spacing 2 costs 1.5 s of coarse set-up for 0.5 s
less solve). Sub-blocks of 2000 disks: 96 iterations (bisection), 61 (index strips), against 44
with one block per rank. C within 1e-10 of the serial splu, true residuals 6e-11 .. 1e-10.

At scale the exact block solves dominate: a tagged 500 x 500 lattice (241,217 disks, oil-shale
image, 1000:1) on 2 ranks: 89 iterations, set-up 33 s (LUs of 7 strips of 20k disks per rank,
nested dissection, fill 180 per DOF), solve 158 s, 2.0 GB per rank. The 1000 x 1000 lattice
(964,737 disks after the image's pores, 2,880,347 bonds, same options, 25 strips per rank,
coarse grid capped at 4096 nodes, i.e. ~16 diameters): 199-211 iterations, assemble 6.4 s, LUs
50 s + coarse 3.7 s, solve 1092 s (5.2 s per iteration for the three cases), 6.4 GB per rank.
The count grows with the coarse spacing, not with N: about 10 iterations per diameter of spacing.

Coarse cap and block size (2026-12-17, CHOLMOD blocks of <= 50k disks, 1000:1, 2 ranks; the
machine was loaded 3-6x, so CPU seconds of both ranks summed, ``/usr/bin/time``, are the cost
figure; ``bench_static_mpi.py --lattice NX --max-nodes M --max-rows B``):

==================  ===========  ===========  ==========  =========================================
lattice             coarse grid  spacing, d   iterations  notes
==================  ===========  ===========  ==========  =========================================
500 x 500 (241k)    3,969        7.9          77          117 CPU-s (the old 4096 cap)
500 x 500           8,281        5.5          53-55       114 CPU-s
500 x 500           15,625       4.0          39-40       104 CPU-s; coarse LU 27 s of 95 s set-up
500 x 500, B 12.5k  15,625       4.0          55-56       108 CPU-s: 10 blocks per rank, not cheaper
1000 x 1000 (965k)  31,684       5.6          56-57       65 nodes in pores dropped; 470 CPU-s
==================  ===========  ===========  ==========  =========================================

The coarse factorisation (CHOLMOD of the periodic 25-point stencil, every rank) grows as
nodes^1.5: 8 CPU-s at 15.6k nodes (31k DOFs, fill ~300 per DOF), 86 s of 389 s set-up at 31.7k
nodes on the loaded machine (blocks 292 s), its solve 0.26 x the blocks' per application; hence
``Options.max_nodes = 32768`` (4 diameters up to ~500k disks, 5.6 at 10^6; 62.5k nodes at
4 diameters would save ~17 iterations for ~3x the coarse factorisation). The blocks' solve costs
~1.7-2.1 CPU-us per disk for 3 cases at any size from 6k to 90k disks, their factorisation 75 /
100 / 144 / 547 CPU-us per disk at 6k / 13k / 30k / 90k, while the iterations rise with smaller
blocks (40 -> 56 at 12.5k-disk blocks, 241k): at 241k 12.5k-disk blocks do not pay, at 1M
(48k-disk blocks at max_rows 50k) 25k ones do: the whole ``bench_million.py --full`` loading
287.8 s against 302.1 s (solver 6.1 s assemble, 79.5 s blocks + coarse, 139.0 s solve; 3.3 GiB
per rank), hence ``max_rows = 25000`` then. Measured again at 1M with the rest fixed (session of
2026-12-17 evening, quiet machine): blocks of 12.5k disks factorise in 41.5 s against 57.5 s at
25k, in 35-38 iterations (25k: 36-39), so ``max_rows = 12500`` (the 16k packing keeps one block
per rank; at 241k the 12.5k blocks cost iterations, as the table says, and it stays one of the
measured trade-offs rather than a rule).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from toolkit.calibration.coefficients import Coefficients
from toolkit.dem import operator, twolevel
from toolkit.dem.stress import CASES
from toolkit.errors import InputError
from toolkit.mpi import reduce

__all__ = ["Factored", "Solution", "StaticSolver", "unit_strain"]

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


class Factored:
    """The preconditioner of a PCG on one rank: another operator's exact factor (``reuse=``).

    ``apply`` solves with the factor of the kept DOFs (the pinned ones get zero: a rigid translation
    is arbitrary); no deflation, zero (or the given guess) as the first iterate.
    """

    deflates = False

    def __init__(self, lu, keep: np.ndarray):
        self._lu, self._keep = lu, keep

    def apply(self, r: np.ndarray) -> np.ndarray:
        z = np.zeros_like(r)
        z[self._keep] = self._lu.solve(np.ascontiguousarray(r[self._keep]))
        return z

    def start(self, f: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
        return np.zeros_like(f) if guess is None else np.array(guess, float).reshape(f.shape)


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
    reuse : StaticSolver, optional
        A solver of the same packing (same bonds, same rows) with other coefficients whose
        factorisation preconditions this one instead of a new one: PCG, on one rank with its exact
        factor (the eigenvalues of K_reuse^-1 K lie between the smallest and the largest ratio of
        the two operators' coefficients, so CG needs about sqrt of that ratio times log(1/rtol)
        iterations), on several with its block-Jacobi LUs and coarse level, combined additively
        (measured on the 16k oil-shale calibration, 2 ranks: 0-4 more iterations than a fresh
        coarse grid with deflation, no set-up, one product with K fewer per iteration). Saves the
        factorisation when several close operators are solved (the calibration's points).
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
        reuse: StaticSolver | None = None,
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
        if reuse is not None and (reuse.packing.n != packing.n or reuse.packing.n_bonds != packing.n_bonds):
            raise InputError("static solver: reuse= needs a solver of the same packing")
        self.packing, self.comm, self.rtol = packing, comm, rtol
        self.iterative = distributed or method == "pcg" or reuse is not None
        self.seconds = {"assemble": 0.0, "factorise": 0.0, "solve": 0.0}
        t0 = time.perf_counter()
        self.op = operator.assemble(packing, coefficients, comm if distributed else None)
        self.seconds["assemble"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if reuse is not None:
            base = reuse.precond if reuse.iterative else Factored(reuse._lu, reuse._keep)
            if isinstance(base, Factored):  # one rank: the other's exact factor
                self.precond = base
            else:  # its block LUs and coarse level, combined additively (twolevel.TwoLevel)
                options = replace(options or base.options, combine="additive")
                self.precond = twolevel.TwoLevel(
                    self.op, packing, options, blocks=base.blocks, coarse=base.coarse
                )

        elif self.iterative:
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

    def solve_many(self, strains, guess=None) -> list[Solution]:
        """:meth:`solve` of every strain; the PCG iterates all of them together (shared products).

        ``guess`` (rows * 3, len(strains)), optional: first iterates of the PCG, or a function of
        the loads f (rows * 3, len(strains)) that returns them (or None); a direct solve ignores it.
        """
        t0 = time.perf_counter()
        es = [tuple(float(v) for v in np.asarray(e, float).ravel()) for e in strains]
        f = np.column_stack([operator.load_vector(self.op, e) for e in es])
        if callable(guess):
            guess = guess(f) if self.iterative else None
        if self.iterative:
            # the true residual of f less its mean force (round-off: K w cannot balance it)
            result = twolevel.pcg(self.op, self.precond, f, self.packing.n, rtol=self.rtol, guess=guess)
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
