"""The sparse Cholesky factorisation of the static solves: K = L L^T (CHOLMOD, through cholespy).

The two-level preconditioner's block-Jacobi blocks and its coarse matrix (:mod:`toolkit.dem.twolevel`)
are factorised with :func:`cholesky`: they are symmetric positive definite and solved once per
PCG iteration, so the triangular solves are what counts, and CHOLMOD's supernodal ones are ~3-4 x
faster than SuperLU's. The serial direct solve (:func:`toolkit.dem.operator.factorise`) uses it
too (it kept SuperLU while the calibration factorised two points at once in threads, which
SuperLU allows and CHOLMOD, holding the GIL, does not; the calibration now factorises two anchors
and preconditions its other points with them). Its own module because the library, its error
on a singular matrix (:class:`SingularOperator`, also raised by ``factorise``) and its measured
cost are one thing the solvers share. cholespy bundles the reference BLAS, so the supernodal
factorisation gains less than it could; the triangular solves are what the iterations repeat.

Why CHOLMOD (cholespy), measured on the 16,000-disk oil-shale packing (48k DOFs), quiet machine:

============================  ===========  =====================
factorisation                 factorise s  solve of 3 cases, s
============================  ===========  =====================
SuperLU ``splu`` (MMD, sym)   0.96         0.052
CHOLMOD (cholespy)            0.62         0.012
============================  ===========  =====================

and on one rank's half (the block-Jacobi block on 2 ranks): 0.22 / 0.016 s against 0.20 / 0.0054 s.
The preconditioner applies its block once per PCG iteration, so the solve time is what counts.
``splu`` stays for an explicitly ordered matrix (``ordering = "nd"`` of the two-level options,
where the caller's nested dissection is the ordering; CHOLMOD always reorders).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from toolkit.errors import ToolkitError

__all__ = ["SingularOperator", "Cholesky", "SupernodalCholesky", "cholesky"]


class SingularOperator(ToolkitError, RuntimeError):
    """The matrix is not positive definite (a floppy network: a mechanism the bonds do not hold)."""


class Cholesky:
    """A factorised symmetric positive definite matrix; :meth:`solve` takes (n,) or (n, k)."""

    def __init__(self, A):
        import cholespy

        A = sp.csc_matrix(A)
        self.shape = A.shape
        try:
            self._solver = cholespy.CholeskySolverD(
                A.shape[0],
                A.indptr.astype(np.int32),
                A.indices.astype(np.int32),
                np.ascontiguousarray(A.data, float),
                cholespy.MatrixType.CSC,
            )
        except ValueError as exc:  # cholespy: "Matrix is not positive definite!"
            raise SingularOperator(f"singular stiffness matrix ({exc})") from None

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, float)
        x = np.zeros_like(b)
        self._solver.solve(b, x)
        return x


class SupernodalCholesky:
    """CHOLMOD's supernodal LL^T with OpenBLAS (through cvxopt); :meth:`solve` takes (n,) or (n, k).

    For a matrix factorised once and solved a few times per iteration whose fronts are large: the
    two-level preconditioner's coarse matrix (a periodic 25-point stencil, 2 DOFs per node), every
    rank. Measured on the 1M lattice's coarse matrix (30,294 nodes, 60,586 DOFs, 2.8M nonzeros),
    two processes at once as under ``mpirun -np 2``: factorisation 2.1 s (+0.45 s to hand the
    matrix over) against 17.3 s for cholespy's simplicial one; a solve of 3 columns 0.19 s against
    0.074 s (cvxopt solves one column at a time), so ~20 PCG iterations give back ~2.4 s of the
    15 s. For the block-Jacobi blocks (solved three columns at a time every iteration, smaller
    fronts) the simplicial :class:`Cholesky` stays the faster: a 12.5k-disk block factorises 3-6x
    faster here but solves 3x slower, and the solves dominate.
    """

    def __init__(self, A):
        import cvxopt
        import cvxopt.cholmod as cholmod

        lower = sp.tril(sp.csc_matrix(A)).tocoo()
        self.shape = lower.shape
        n = lower.shape[0]
        M = cvxopt.spmatrix(
            cvxopt.matrix(np.ascontiguousarray(lower.data, float)),
            cvxopt.matrix(lower.row.astype(np.int64)),
            cvxopt.matrix(lower.col.astype(np.int64)),
            size=(n, n),
        )
        saved = dict(cholmod.options)
        cholmod.options["supernodal"] = 2  # always supernodal (CHOLMOD's default picks by flops)
        try:
            self._factor = cholmod.symbolic(M, uplo="L")
            cholmod.numeric(M, self._factor)
        except ArithmeticError as exc:  # cvxopt: the column where it is not positive definite
            raise SingularOperator(
                f"singular stiffness matrix (not positive definite at column {exc})"
            ) from None
        finally:
            cholmod.options.clear()
            cholmod.options.update(saved)

    def solve(self, b: np.ndarray) -> np.ndarray:
        import cvxopt
        import cvxopt.cholmod as cholmod

        b = np.asarray(b, float)
        X = cvxopt.matrix(np.asfortranarray(b.reshape(b.shape[0], -1)))
        cholmod.solve(self._factor, X)
        return np.array(X).reshape(b.shape)


def cholesky(A, *, supernodal: bool = False) -> Cholesky | SupernodalCholesky:
    """The Cholesky factor of the sparse SPD matrix ``A`` (:class:`SingularOperator` if it is not).

    ``supernodal``: :class:`SupernodalCholesky` (a large-front matrix factorised once), else the
    simplicial :class:`Cholesky` (fast multi-column solves).
    """
    return SupernodalCholesky(A) if supernodal else Cholesky(A)
