"""The sparse Cholesky factorisations of the static solves (toolkit.dem.factor)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from toolkit.dem.factor import SingularOperator, cholesky


def _grid_laplacian(n: int, shift: float) -> sp.csc_matrix:
    """A periodic 2D 5-point Laplacian plus ``shift`` x identity, 2 DOFs per node (SPD for shift > 0)."""
    ring = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n)).tolil()
    ring[0, n - 1] = ring[n - 1, 0] = -1.0
    eye = sp.identity(n)
    lap = sp.kron(ring, eye) + sp.kron(eye, ring) + shift * sp.identity(n * n)
    return sp.csc_matrix(sp.kron(lap, np.array([[2.0, 0.5], [0.5, 1.0]])))


@pytest.mark.parametrize("supernodal", [False, True])
def test_solves_to_rounding_one_and_several_columns(supernodal):
    A = _grid_laplacian(30, 1e-3)  # condition number ~1e4
    b = np.random.default_rng(1).standard_normal((A.shape[0], 3))
    f = cholesky(A, supernodal=supernodal)
    x = f.solve(b)
    assert x.shape == b.shape
    # residual: double rounding times the condition number (~1e4), with a factor 100 of slack
    assert np.abs(A @ x - b).max() <= 1e-16 * 1e4 * 100 * np.abs(A).max() * np.abs(x).max()
    assert np.allclose(f.solve(b[:, 1]), x[:, 1], rtol=0, atol=1e-12 * np.abs(x).max())  # one column alone


def test_supernodal_and_simplicial_factors_agree():
    A = _grid_laplacian(40, 1e-2)
    b = np.random.default_rng(2).standard_normal((A.shape[0], 2))
    x1, x2 = cholesky(A).solve(b), cholesky(A, supernodal=True).solve(b)
    assert np.abs(x1 - x2).max() <= 1e-10 * np.abs(x1).max()


@pytest.mark.parametrize("supernodal", [False, True])
def test_an_indefinite_matrix_is_a_singular_operator(supernodal):
    A = _grid_laplacian(10, -0.5)  # the shift makes the smallest eigenvalues negative
    with pytest.raises(SingularOperator, match="singular stiffness matrix"):
        cholesky(A, supernodal=supernodal)
