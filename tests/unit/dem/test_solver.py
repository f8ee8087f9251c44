"""The static solver (toolkit.dem.solver): the interface the loading and the calibration call."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.calibration.coefficients import Coefficients
from toolkit.dem.operator import static_tensor
from toolkit.dem.solver import StaticSolver, unit_strain
from toolkit.packing.lattice import lattice_stiffness, triangular_lattice

KR = 1e7


@pytest.mark.parametrize("ks", [0.1, 1.0])
def test_solver_tensor_is_the_lattice_closed_form(ks):
    lat = triangular_lattice(8, 6, spacing=1e-3)
    solver = StaticSolver(lat, Coefficients.single(KR, ks * KR, 0.1 * KR * lat.mean_radius**2))
    C = solver.tensor()
    exact = lattice_stiffness(KR, ks * KR)
    # affine is exact on the lattice: round-off (measured 2e-16; test_operator allows 1e-8)
    assert np.abs(C - exact).max() <= 1e-8 * np.abs(exact).max()


def test_solution_is_linear_in_the_strain_and_has_round_off_residual():
    from toolkit.inputs.packing_spec import PackingSpec
    from toolkit.packing.generate import make_packing
    from toolkit.tagging import largest_cluster

    p = make_packing(PackingSpec(n=300, size=(0.003, 0.003), seed=7))
    p = p.subset(largest_cluster(p))
    solver = StaticSolver(p, Coefficients.single(KR, 0.3 * KR, 0.1 * KR * p.mean_radius**2))
    a = solver.solve(unit_strain("gxy", 1e-4))
    b = solver.solve(unit_strain("gxy", -2e-4))
    # direct solve: residual at round-off (measured ~1e-15), linear to round-off
    assert a.residual < 1e-12 and b.residual < 1e-12
    assert np.allclose(b.stress, -2 * a.stress, rtol=1e-10, atol=0)
    assert a.w.shape == (p.n, 3)
    assert np.allclose(solver.tensor(), static_tensor(solver.op), rtol=0, atol=1e-12 * KR)
