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

__all__ = ["SingularOperator", "Cholesky", "cholesky"]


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


def cholesky(A) -> Cholesky:
    """The Cholesky factor of the sparse SPD matrix ``A`` (:class:`SingularOperator` if it is not)."""
    return Cholesky(A)
