"""The coarse-scale correction (toolkit.dem.coarse): its grid, its operator, the relaxation it speeds up."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from toolkit.calibration.coefficients import BondStiffness, Coefficients
from toolkit.dem.coarse import coarse_grid
from toolkit.dem.protocol import LoadProtocol
from toolkit.dem.relax import coarse_grid_of
from toolkit.dem.tensor import effective_tensor
from toolkit.errors import InputError
from toolkit.packing.lattice import lattice_stiffness, triangular_lattice


def _grid(box=(0.0, 1.0, 0.0, 0.8), nx=5, ny=4):
    """A grid of nx x ny nodes over ``box`` from a single dummy bond (the operator is not used)."""
    h = (box[1] - box[0]) / nx
    return coarse_grid(
        box, np.zeros((1, 2)), np.array([[h / 3, 0.0]]), np.array([[1.0, 0.5]]), diameter=h, spacing=1.0
    )


def test_shape_functions_partition_unity_and_reproduce_a_linear_field():
    grid = _grid()
    assert (grid.nx, grid.ny) == (5, 4)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 1.0, 400), rng.uniform(0, 0.8, 400)
    nid, w, wx, wy = grid.weights(x, y)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-14)  # partition of unity: translations exact
    np.testing.assert_allclose(wx.sum(1), 0.0, atol=1e-12)
    np.testing.assert_allclose(wy.sum(1), 0.0, atol=1e-12)
    # nodal values of u = (a y, b x) away from the periodic seam: Q1 reproduces it and its rotation
    ix, iy = np.divmod(np.arange(grid.nodes), grid.ny)
    xn, yn = ix * 1.0 / grid.nx, iy * 0.8 / grid.ny
    a, b = 2e-4, -3e-4
    u = np.column_stack([a * yn, b * xn])
    inside = (x < 1.0 - 1.0 / grid.nx) & (y < 0.8 - 0.8 / grid.ny)
    disp, theta = grid.prolong(grid.weights(x[inside], y[inside]), u)
    np.testing.assert_allclose(disp[:, 0], a * y[inside], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(disp[:, 1], b * x[inside], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(theta, 0.5 * (b - a), rtol=1e-12)


def test_restriction_is_the_transpose_of_the_prolongation():
    """R.U = f.u + t.theta for any forces and nodal displacements: the line search's work is exact."""
    grid = _grid()
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-1, 2, 300), rng.uniform(-1, 2, 300)  # any periodic image
    weights = grid.weights(x, y)
    f, t = rng.normal(size=(300, 2)), rng.normal(size=300)
    u = rng.normal(size=(grid.nodes, 2))
    disp, theta = grid.prolong(weights, u)
    assert np.sum(grid.restrict(weights, f, t) * u) == pytest.approx(
        np.sum(f * disp) + np.sum(t * theta), rel=1e-12
    )


def test_element_moduli_of_a_triangular_lattice_are_its_exact_stiffness():
    """Affine deformation is exact on the triangular lattice: the bonds' Voigt stiffness per element,
    averaged over the cell, is the closed form to round-off; the operator is symmetric and singular
    only for the two translations."""
    lattice = triangular_lattice(24, 24)
    Kr, Ks = 2e7, 5e6
    grid = coarse_grid_of(lattice, Coefficients.single(Kr, Ks, 0.0), LoadProtocol(coarse=4.0))
    assert (grid.nx, grid.ny) == (6, 5)
    np.testing.assert_allclose(grid.moduli.mean(0), lattice_stiffness(Kr, Ks), rtol=1e-12, atol=1e-6 * Kr)
    K = grid.stiffness.toarray()
    np.testing.assert_allclose(K, K.T, atol=1e-9 * np.abs(K).max())
    eig = np.linalg.eigvalsh(K)
    assert np.sum(eig < 1e-10 * eig.max()) == 2 and eig.min() > -1e-10 * eig.max()


def test_a_bad_spacing_is_refused():
    with pytest.raises(InputError, match="coarse=0.5"):
        LoadProtocol(coarse=0.5)
    with pytest.raises(InputError, match="spacing=0.5"):
        coarse_grid(
            (0, 1, 0, 1), np.zeros((1, 2)), np.ones((1, 2)), np.ones((1, 2)), diameter=0.1, spacing=0.5
        )


def _two_phase_lattice(contrast: float, seed: int):
    """A jiggled 32 x 32 lattice, half its disks (random blobs) a phase `contrast` times softer."""
    lattice = triangular_lattice(32, 32)
    rng = np.random.default_rng(seed)
    jiggle = 0.04 * 1e-3
    x = lattice.x + rng.uniform(-jiggle, jiggle, lattice.n)
    y = lattice.y + rng.uniform(-jiggle, jiggle, lattice.n)
    lx, ly = lattice.lengths
    kx, ky = rng.normal(size=(2, 6))
    field = sum(
        np.cos(2 * np.pi * (a * x / lx + b * y / ly) + c)
        for a, b, c in zip(np.round(kx), np.round(ky), rng.uniform(0, 6.3, 6), strict=True)
    )
    phase = (field > np.median(field)).astype(np.int32)
    packing = replace(lattice, x=x, y=y, phase=phase, phase_names=("hard", "soft"))
    coefficients = Coefficients(
        {
            "hard": BondStiffness(2e7, 5e6, 1e-3),
            "soft": BondStiffness(2e7 / contrast, 5e6 / contrast, 1e-3 / contrast),
        }
    )
    return packing, coefficients


@pytest.mark.lammps
@pytest.mark.parametrize("contrast", [1.0, 100.0])
def test_coarse_correction_gives_the_plain_relaxations_tensor(contrast):
    """Same network, same stop criterion, same tensor: against a tightly converged reference
    (tol / 10; coarse-corrected: the plain relaxation's slow tail at 100:1 does not reach it in
    40,000 steps), the coarse-corrected C is within tol of |C| (its estimate of the remaining
    change is below tol), the plain damped one within 2 x tol (at 100:1 its slow-tail estimate
    stopped at 4.4e-4 in C31, measured). At 100:1 the correction's Voigt operator is far from the
    relaxed response: the line search keeps it a descent step, and the iteration converges."""
    packing, coefficients = _two_phase_lattice(contrast, seed=3)
    base = LoadProtocol(max_steps=40000, solver="dynamics")  # the damped path's own test
    coarse = effective_tensor(packing, coefficients, protocol=base)
    plain = effective_tensor(packing, coefficients, protocol=replace(base, coarse=0))
    tight = effective_tensor(packing, coefficients, protocol=replace(base, tol=base.tol / 10))
    scale = np.abs(tight.C).max()
    assert np.abs(coarse.C - tight.C).max() < base.tol * scale
    assert np.abs(plain.C - tight.C).max() < 2 * base.tol * scale
    assert all(r.residual_force < base.force_tol for r in coarse.runs)


@pytest.mark.parametrize(
    ("vectors", "k"),
    [
        (np.array([[0.05, 0.0]]), np.array([[1.0, 0.5]])),  # one bond: one element of rank 2, pores elsewhere
        (np.array([[0.05, 0.0], [0.0, 0.05]]), np.array([[1.0, 0.0], [1.0, 0.0]])),  # central forces only
        (np.zeros((0, 2)), np.zeros((0, 2))),  # no bond at all
    ],
)
def test_the_operator_is_never_singular_beyond_the_translations(vectors, k):
    """Elements with too few bonds (or none) are singular; the floored operator has exactly the two
    translations as zero modes, and the pinned one is positive definite (Cholesky succeeds) on any
    BLAS, so the sparse LU cannot meet a zero pivot. Solves are finite."""
    midpoints = np.full((len(vectors), 2), 0.1)
    grid = coarse_grid((0.0, 1.0, 0.0, 0.8), midpoints, vectors, k, diameter=0.2, spacing=1.0)
    K = grid.stiffness.toarray()
    eig = np.linalg.eigvalsh(K)
    assert np.sum(eig < 1e-12 * eig.max()) == 2
    np.linalg.cholesky(K[2:, 2:])  # raises LinAlgError unless positive definite
    u = grid.solve(np.random.default_rng(0).normal(size=(grid.nodes, 2)))
    assert np.all(np.isfinite(u)) and np.all(u[0] == 0.0)
