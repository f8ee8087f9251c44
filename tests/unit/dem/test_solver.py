"""The static solver (toolkit.dem.solver): the interface the loading and the calibration call."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.calibration.coefficients import Coefficients
from toolkit.dem.operator import static_tensor
from toolkit.dem.solver import StaticSolver, unit_strain
from toolkit.errors import InputError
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


# -- the PCG pieces on one rank (toolkit.dem.twolevel) -------------------------------------------


def _holey_two_phase(contrast: float = 1000.0):
    """A 24 x 20 lattice with 15 % of its disks removed (largest bonded cluster kept), two random
    phases at ``contrast``: non-affine, so the load is not zero and PCG has work to do."""
    from dataclasses import replace

    from toolkit.calibration.coefficients import BondStiffness
    from toolkit.tagging import largest_cluster

    lat = triangular_lattice(24, 20, spacing=1e-3)
    rng = np.random.default_rng(4)
    p = lat.subset(rng.random(lat.n) >= 0.15)
    p = p.subset(largest_cluster(p))
    p = replace(p, phase=rng.integers(0, 2, p.n).astype(np.int32), phase_names=("soft", "stiff"))
    r = p.mean_radius
    soft = BondStiffness(KR / contrast, 0.3 * KR / contrast, 0.1 * KR * r**2 / contrast)
    return p, Coefficients({"soft": soft, "stiff": BondStiffness(KR, 0.3 * KR, 0.1 * KR * r**2)})


def _coarse(p, co, rotation=True):
    from toolkit.dem import operator, twolevel

    op = operator.assemble(p, co)
    return op, twolevel.CoarseSpace(op, p, twolevel.Options(spacing=3.0, rotation=rotation))


@pytest.mark.parametrize("rotation", [True, False])
def test_coarse_operator_is_the_symmetric_galerkin_product_with_the_translations_as_null_space(rotation):
    p, co = _holey_two_phase()
    op, cs = _coarse(p, co, rotation)
    A = cs.matrix.toarray()
    scale = np.abs(A).max()
    # P^T K P of a symmetric K: symmetric to the round-off of the stencil sums (measured 1e-16)
    assert np.abs(A - A.T).max() <= 1e-13 * scale
    # Galerkin: U^T A V = (P U)^T K (P V) for any nodal fields (round-off, measured 1e-15)
    rng = np.random.default_rng(0)
    U, V = rng.normal(size=(2, A.shape[0]))
    lhs, rhs = U @ A @ V, (cs.P @ U) @ (op.K @ (cs.P @ V))
    assert abs(lhs - rhs) <= 1e-12 * np.sqrt(abs(U @ A @ U) * abs(V @ A @ V))
    # the coarse translations are its null space: P maps them to rigid translations K annihilates
    tx = np.tile([1.0, 0.0], A.shape[0] // 2)
    assert np.abs(A @ tx).max() <= 1e-12 * scale
    assert np.abs(A @ np.roll(tx, 1)).max() <= 1e-12 * scale
    assert cs.reach == 2  # bonds (1 spacing) shorter than a cell (3 diameters): next-but-one nodes


def test_coarse_prolongation_is_exact_on_affine_fields():
    """Bilinear interpolation reproduces a linear field and its rotation wherever the cell does not
    cross the periodic seam (the affine field itself is not periodic)."""
    p, co = _holey_two_phase()
    op, cs = _coarse(p, co)
    E = np.array([[1.0, 0.4], [-0.7, 0.3]]) * 1e-4
    xlo, xhi, ylo, yhi = p.box
    hx, hy = (xhi - xlo) / cs.nx, (yhi - ylo) / cs.ny
    ix, iy = np.divmod(np.arange(cs.nx * cs.ny), cs.ny)
    X = np.column_stack([xlo + ix * hx, ylo + iy * hy])
    u = (cs.P @ (X @ E.T).ravel()).reshape(-1, 3)
    inside = (p.x < xlo + (cs.nx - 1) * hx) & (p.y < ylo + (cs.ny - 1) * hy)
    xy = np.column_stack([p.x, p.y])[inside]
    assert inside.sum() > p.n // 2
    # round-off of the shape functions (measured 1e-19 m against 1e-7 m displacements)
    assert np.abs(u[inside, :2] - xy @ E.T).max() <= 1e-12 * np.abs(xy @ E.T).max()
    assert np.allclose(u[inside, 2], 0.5 * (E[1, 0] - E[0, 1]), rtol=1e-12, atol=0)


@pytest.mark.parametrize(
    "options",
    [
        dict(max_rows=80, split="geometric"),
        dict(max_rows=80, split="index", combine="additive"),
        dict(max_rows=120, rotation=False),
        dict(max_rows=100, coarse=False),
        dict(max_rows=90, combine="multiplicative", ordering="nd"),
        dict(max_rows=80, max_nodes=16),  # the grid coarsened to fit the cap
    ],
)
def test_pcg_with_a_forced_block_split_gives_the_direct_solution(options):
    """PCG on one rank (the blocks of one packing) against splu at 1000:1 contrast.

    rtol 1e-10 on the residual: the stress is first order in it with a factor ~sqrt(kappa) of the
    preconditioned operator (~10-30), so C agrees to ~1e-9 (measured 1e-12 .. 1e-10); 1e-8 allows
    a factor 10. w (modulo the translations) to ~rtol kappa(K)^(1/2): 1e-6 of max |w|.
    """
    from toolkit.dem import twolevel

    p, co = _holey_two_phase()
    direct = StaticSolver(p, co)
    it = StaticSolver(p, co, method="pcg", options=twolevel.Options(**options))
    assert len(it.precond.blocks.parts) >= 3
    C_direct = direct.tensor()
    sols = it.solve_many(np.eye(3))
    C = np.column_stack([s.stress for s in sols])
    assert np.abs(C - C_direct).max() <= 1e-8 * np.abs(C_direct).max()
    for s, e in zip(sols, np.eye(3), strict=True):
        assert s.residual < 1e-10 and s.iterations > 1
        w = direct.solve(e).w
        w = w - np.r_[w[:, :2].mean(axis=0), 0.0]
        assert np.abs(s.w[:, :2].mean(axis=0)).max() <= 1e-12 * np.abs(w).max()  # zero mean translation
        assert np.abs(s.w - w).max() <= 1e-6 * np.abs(w).max()


@pytest.mark.parametrize("max_nodes", [10_000, 30, 16])
def test_coarse_grid_keeps_the_spacing_unless_it_exceeds_the_node_cap(max_nodes):
    """The grid is round(L / h) nodes along each side at h = spacing x mean diameter when that fits
    ``max_nodes``, and otherwise the finest grid of the 5 % coarsening steps that fits."""
    from toolkit.dem import operator, twolevel

    p, co = _holey_two_phase()
    op = operator.assemble(p, co)
    cs = twolevel.CoarseSpace(op, p, twolevel.Options(spacing=2.0, max_nodes=max_nodes))
    lx, ly = p.lengths
    h = 2.0 * 2.0 * p.mean_radius
    asked = (round(lx / h), round(ly / h))
    if asked[0] * asked[1] <= max_nodes:
        assert (cs.nx, cs.ny) == asked
    else:
        assert cs.nx <= asked[0] and cs.ny <= asked[1] and cs.nx * cs.ny <= max_nodes
        # not coarsened beyond need: the first 5 % step below the cap is taken; rounding each side
        # of a few nodes can still drop the count by up to ~2x here, hence a quarter as the bound
        assert cs.nx * cs.ny > max_nodes / 4


def test_coarse_nodes_in_a_pore_are_left_out_and_pcg_still_gives_the_direct_solution():
    """A pore wider than two coarse elements empties a node's support (its rows of P^T K P are
    zero): the node is dropped from the coarse solve and PCG converges to the direct solution."""
    from toolkit.dem import twolevel

    p, co = _holey_two_phase()
    cx, cy = p.box[0] + 0.5 * p.lengths[0], p.box[2] + 0.5 * p.lengths[1]
    p = p.subset((p.x - cx) ** 2 + (p.y - cy) ** 2 > (4.5 * 2.0 * p.mean_radius) ** 2)
    options = twolevel.Options(max_rows=80, spacing=2.0)
    it = StaticSolver(p, co, method="pcg", options=options)
    assert it.precond.coarse.dropped >= 1
    C_direct = StaticSolver(p, co).tensor()
    sols = it.solve_many(np.eye(3))
    C = np.column_stack([s.stress for s in sols])
    # as test_pcg_with_a_forced_block_split_gives_the_direct_solution (rtol 1e-10 -> C to 1e-8)
    assert np.abs(C - C_direct).max() <= 1e-8 * np.abs(C_direct).max()
    assert all(s.residual < 1e-10 for s in sols)


def test_one_block_pcg_is_the_pinned_direct_solve():
    """Without a split, block-Jacobi on a whole packing is the direct solve: PCG needs one step."""
    from toolkit.dem import twolevel

    p, co = _holey_two_phase()
    it = StaticSolver(p, co, method="pcg", options=twolevel.Options(coarse=False))
    s = it.solve(unit_strain("gxy"))
    assert s.iterations == 1 and s.residual < 1e-10


def test_bad_solver_and_preconditioner_options_are_refused():
    from toolkit.dem import twolevel
    from toolkit.errors import InputError

    lat = triangular_lattice(6, 6)
    co = Coefficients.single(KR, 0.3 * KR, 0.1 * KR * lat.mean_radius**2)
    with pytest.raises(InputError, match="method"):
        StaticSolver(lat, co, method="cholesky")
    with pytest.raises(InputError, match="rtol"):
        StaticSolver(lat, co, rtol=0.0)
    with pytest.raises(InputError, match="combine"):
        twolevel.Options(combine="both")
    with pytest.raises(InputError, match="split"):
        twolevel.Options(split="metis")


@pytest.mark.parametrize("method", ["direct", "pcg"])
def test_a_solver_preconditioned_by_another_operator_gives_the_direct_solution(method):
    """``reuse=``: the factorisation of the same network with every Ks halved (and Kb doubled)
    preconditions it. The eigenvalues of K0^-1 K lie in [1/2, 2] (bond by bond the coefficients
    differ by at most 2x), so CG's error falls at least as ((sqrt(4) - 1) / (sqrt(4) + 1))^m = 3^-m:
    rtol 1e-10 within 2 ln(1e10 sqrt(4)) / ln 3 ~ 43 iterations (one rank, exact factor) or the
    two-level preconditioner's own count times ~sqrt(4). C to 1e-8 of the direct solve (as the
    block-split test above). A good first iterate (the direct solution itself) needs no iteration."""
    from toolkit.calibration.coefficients import BondStiffness
    from toolkit.dem import twolevel

    p, co = _holey_two_phase()
    other = Coefficients({n: BondStiffness(b.Kr, 0.5 * b.Ks, 2.0 * b.Kb) for n, b in co.phases.items()})
    options = twolevel.Options(max_rows=120) if method == "pcg" else None
    anchor = StaticSolver(p, other, method=method, options=options)
    solver = StaticSolver(p, co, reuse=anchor)
    assert solver.iterative
    direct = StaticSolver(p, co)
    C_direct = direct.tensor()
    sols = solver.solve_many(np.eye(3))
    C = np.column_stack([s.stress for s in sols])
    assert np.abs(C - C_direct).max() <= 1e-8 * np.abs(C_direct).max()
    plain = StaticSolver(p, co, method="pcg", options=options).solve_many(np.eye(3)) if options else None
    for c, s in enumerate(sols):
        assert s.residual < 1e-10 and s.iterations > 1
        if plain is None:  # the exact factor of the other operator: the bound above
            assert s.iterations <= 45
        else:  # the block LUs of the other operator: at most ~sqrt(4) x the count
            assert s.iterations <= 2 * plain[c].iterations + 2
    guess = np.column_stack([direct.solve(e).w.reshape(-1) for e in np.eye(3)])
    again = solver.solve_many(np.eye(3), guess=guess)
    assert all(s.iterations == 0 and s.residual < 1e-10 for s in again)
    with pytest.raises(InputError, match="same packing"):
        StaticSolver(triangular_lattice(6, 6), Coefficients.single(KR, KR, KR * 1e-8), reuse=anchor)
