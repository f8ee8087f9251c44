"""Full-field (FFT) reference solver: exact laminates and Hill, bounds, voids, contrast, resolution, CLI/API.

Tolerances: the solver stops at a relative equilibrium residual of 1e-8 (default); the discrete
problem reproduces laminates and the Hill theorem exactly, so those checks are at 1e-6 relative
(the issue's requirement), far above the ~1e-9 the residual leaves. Bounds are checked with a
1e-9 relative slack for the same reason.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image
from scipy.ndimage import gaussian_filter

from toolkit import elastic
from toolkit.api import fullfield_case
from toolkit.errors import CaseError, ConvergenceError, InputError
from toolkit.fullfield.solver import (
    CASES,
    _Grid,
    fullfield_phase_map,
    node_shear,
    solve_effective,
)
from toolkit.image.phase_map import PhaseMap
from toolkit.inputs.case import load_case
from toolkit.meanfield import pscm

GPA = 1e9


def smooth_field(n: int, seed: int, sigma: float) -> np.ndarray:
    """A periodic Gaussian random field on an n x n grid (correlation length ~ sigma pixels)."""
    rng = np.random.default_rng(seed)
    return gaussian_filter(rng.standard_normal((n, n)), sigma, mode="wrap")


def phases_from_field(field: np.ndarray, fractions) -> np.ndarray:
    """Labels 0, 1, ... by thresholding at the quantiles of the cumulative fractions."""
    return np.digitize(field, np.quantile(field, np.cumsum(fractions)[:-1]))


def disk(n: int, fraction: float) -> np.ndarray:
    """A centred disk of the given area fraction (label 1) in an n x n cell, pixels by their centres."""
    c = (np.arange(n) + 0.5) / n - 0.5
    x, y = np.meshgrid(c, c)
    return (x**2 + y**2 < fraction / np.pi).astype(np.int32)


def laminate_normal_to_y(f, k, mu) -> np.ndarray:
    """Exact C of layers normal to y (layer fractions f); continuity of e_xx, s_yy, s_xy."""
    f, k, mu = (np.asarray(a, float) for a in (f, k, mu))
    solid = k + mu > 0
    c22 = 1 / np.sum(f / (k + mu)) if solid.all() else 0.0
    c33 = 1 / np.sum(f / mu) if (mu > 0).all() else 0.0
    ratio = np.where(solid, (k - mu) / np.where(solid, k + mu, 1), 0.0)
    c12 = c22 * np.sum(f * ratio)
    soft = np.where(solid, (k - mu) ** 2 / np.where(solid, k + mu, 1), 0.0)
    c11 = np.sum(f * ((k + mu) - soft)) + (c12**2 / c22 if c22 > 0 else 0.0)
    return np.array([[c11, c12, 0.0], [c12, c22, 0.0], [0.0, 0.0, c33]])


def swap_xy(C: np.ndarray) -> np.ndarray:
    """C of the same medium with x and y exchanged (Voigt xx <-> yy)."""
    p = [1, 0, 2]
    return C[np.ix_(p, p)]


MINERALS_K = np.array([30.0, 8.0, 60.0]) * GPA  # 2D area bulk moduli, Pa
MINERALS_MU = np.array([20.0, 3.0, 30.0]) * GPA


# --- exact references -----------------------------------------------------------------------------


@pytest.mark.parametrize("pixel_size", [(1.0, 1.0), (2e-6, 0.5e-6)])
@pytest.mark.parametrize("normal", ["y", "x"])
def test_laminate_aligned_with_the_grid_matches_the_exact_formulas(normal, pixel_size):
    k = np.array([10.0, 2.0, 5.0]) * GPA
    mu = np.array([4.0, 0.5, 3.0]) * GPA
    rows = np.array([0, 0, 0, 1, 2, 2, 1, 0, 2, 2, 2, 1, 1, 0, 0, 0])  # unequal layer thicknesses
    f = np.bincount(rows, minlength=3) / rows.size
    exact = laminate_normal_to_y(f, k, mu)
    lab = np.repeat(rows[:, None], 12, axis=1)  # image rows of constant phase: layers normal to y
    if normal == "x":
        lab, exact = lab.T.copy(), swap_xy(exact)
    r = solve_effective(lab, k, mu, pixel_size=pixel_size)
    assert np.abs(r.C - exact).max() <= 1e-6 * np.abs(exact).max()
    assert set(r.iterations) == set(CASES) and max(r.residual.values()) <= 1e-8


def test_laminate_with_a_void_layer_is_exact_and_carries_no_shear_across_it():
    k = np.array([10.0, 0.0, 5.0]) * GPA
    mu = np.array([4.0, 0.0, 3.0]) * GPA
    rows = np.array([0, 0, 1, 2, 2, 2, 0, 0])  # one-pixel void layer
    lab = np.repeat(rows[:, None], 8, axis=1)
    exact = laminate_normal_to_y(np.bincount(rows) / rows.size, k, mu)
    r = solve_effective(lab, k, mu)
    assert exact[1, 1] == exact[2, 2] == 0.0
    assert np.abs(r.C - exact).max() <= 1e-6 * np.abs(exact).max()
    assert r.to_dict()["E1"] is None  # singular C: no engineering constants, JSON stays NaN-free


@pytest.mark.parametrize("seed", [0, 1])
def test_equal_shear_moduli_give_hills_exact_isotropic_tensor(seed):
    lab = phases_from_field(smooth_field(64, seed, 2.0), [0.3, 0.45, 0.25])
    k = np.array([40.0, 3.0, 12.0]) * GPA
    mu = np.full(3, 5.0 * GPA)
    f = np.bincount(lab.ravel(), minlength=3) / lab.size
    k_hill = 1 / np.sum(f / (k + mu[0])) - mu[0]  # exact for any geometry
    r = solve_effective(lab, k, mu)
    assert np.abs(r.C - elastic.stiffness_2d(k_hill, mu[0])).max() <= 1e-6 * k_hill
    assert r.anisotropy < 1e-6


def test_single_phase_returns_itself_without_iterating():
    k, mu = 25.0 * GPA, 11.0 * GPA
    r = solve_effective(np.zeros((16, 24), np.int32), [k], [mu])
    np.testing.assert_allclose(r.C, elastic.stiffness_2d(k, mu), rtol=1e-15, atol=0)
    assert r.iterations == {"exx": 0, "eyy": 0, "gxy": 0} and r.residual == dict.fromkeys(CASES, 0.0)
    # an unused phase with other moduli changes nothing
    r2 = solve_effective(np.zeros((16, 24), np.int32), [k, 1.0], [mu, 1.0])
    np.testing.assert_array_equal(r2.C, r.C)


def test_an_all_void_image_has_zero_stiffness():
    r = solve_effective(np.ones((8, 8), np.int32), [1e9, 0.0], [1e9, 0.0])
    assert not r.C.any() and r.to_dict()["G12"] is None
    json.dumps(r.to_dict(), allow_nan=False)


# --- bounds, symmetry, orientation ----------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_images_symmetric_and_within_voigt_reuss_and_hs_bounds(seed):
    lab = phases_from_field(smooth_field(64, seed, 2.5), [0.4, 0.3, 0.3])
    r = solve_effective(lab, MINERALS_K, MINERALS_MU)
    assert r.symmetry_error < 1e-14  # the energy-consistent C is symmetric by construction
    f = np.bincount(lab.ravel(), minlength=3) / lab.size
    C = (r.C + r.C.T) / 2
    scale = np.abs(C).max()
    # Voigt and Reuss hold rigorously for the discrete medium (tensor order: PSD differences)
    voigt = elastic.stiffness_2d(*pscm.voigt(f, MINERALS_K, MINERALS_MU))
    reuss = np.linalg.inv(np.tensordot(f, np.linalg.inv(elastic.stiffness_2d(MINERALS_K, MINERALS_MU)), 1))
    assert np.linalg.eigvalsh(voigt - C).min() >= -1e-9 * scale
    assert np.linalg.eigvalsh(C - reuss).min() >= -1e-9 * scale
    # HS (isotropic statistics): the isotropic projection of these nearly isotropic images
    hs = pscm.hashin_shtrikman(f, MINERALS_K, MINERALS_MU)
    assert hs["lower"][0] < r.k < hs["upper"][0]
    assert hs["lower"][1] < r.mu < hs["upper"][1]
    assert r.anisotropy < 0.05


def test_orientation_row_zero_is_the_top_of_the_sample():
    """Layers along x = y (image rows go down): the xy coupling has the sign of the rotated laminate."""
    n, w = 64, 8
    i, j = np.indices((n, n))
    lab = ((i + j) // w) % 2  # constant on x - y with x = j, y = -i: layers along +45 degrees
    k, mu = np.array([10.0, 1.0]), np.array([6.0, 0.5])
    r = solve_effective(lab, k, mu)
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)  # rotate the exact laminate by +45 degrees
    T = np.array([[c * c, s * s, c * s], [s * s, c * c, -c * s], [-2 * c * s, 2 * c * s, c * c - s * s]])
    exact = T.T @ laminate_normal_to_y([0.5, 0.5], k, mu) @ T
    assert exact[0, 2] > 0 and exact[1, 2] > 0
    # the staircase is not a smooth laminate: 15 % on the entries, but the signs must agree
    np.testing.assert_allclose(r.C, exact, rtol=0.15)
    flipped = solve_effective(lab[::-1], k, mu)  # mirror y: xy coupling changes sign
    sign = np.array([[1, 1, -1], [1, 1, -1], [-1, -1, 1]])
    np.testing.assert_allclose(flipped.C, sign * r.C, rtol=1e-7, atol=1e-7 * np.abs(r.C).max())


def test_transposed_image_with_swapped_pixel_size_swaps_x_and_y():
    lab = phases_from_field(smooth_field(32, 3, 2.0), [0.5, 0.2, 0.3])[:, :24]
    a = solve_effective(lab, MINERALS_K, MINERALS_MU, pixel_size=(2.0, 1.0))
    b = solve_effective(lab.T, MINERALS_K, MINERALS_MU, pixel_size=(1.0, 2.0))
    np.testing.assert_allclose(b.C, swap_xy(a.C), rtol=0, atol=1e-7 * np.abs(a.C).max())
    c = solve_effective(lab, MINERALS_K, MINERALS_MU, pixel_size=(4e-6, 2e-6))  # only dx/dy matters
    np.testing.assert_allclose(c.C, a.C, rtol=1e-12)
    assert np.abs(a.C - solve_effective(lab, MINERALS_K, MINERALS_MU).C).max() > 1e-3 * np.abs(a.C).max()


# --- robustness: voids and contrast ---------------------------------------------------------------


def test_twenty_five_percent_pores_converge():
    lab = phases_from_field(smooth_field(128, 4, 4.0), [0.45, 0.30, 0.25])  # phase 2: pores
    k = np.array([40.0, 10.0, 0.0]) * GPA
    mu = np.array([30.0, 5.0, 0.0]) * GPA
    r = solve_effective(lab, k, mu)
    assert max(r.residual.values()) <= 1e-8
    assert max(r.iterations.values()) < 400  # 178 measured
    assert np.linalg.eigvalsh((r.C + r.C.T) / 2).min() > 0  # solid percolates: positive definite
    f = np.bincount(lab.ravel(), minlength=3) / lab.size
    k_v, mu_v = pscm.voigt(f, k, mu)
    assert 0 < r.k < k_v and 0 < r.mu < mu_v


def test_contrast_1e6_converges_to_the_void_and_rigid_limits():
    lab = np.roll(disk(64, 0.3), (5, 11), axis=(0, 1)) | np.roll(disk(64, 0.05), (32, 32), axis=(0, 1))
    k, mu = np.array([1.0, 0.0]) * GPA, np.array([0.6, 0.0]) * GPA
    void = solve_effective(lab, k, mu)
    soft = solve_effective(lab, [k[0], 1e-6 * k[0]], [mu[0], 1e-6 * mu[0]])
    # a 1e-6 phase changes C by O(1e-6) relative (far from percolation): the void limit
    assert np.abs(soft.C - void.C).max() <= 1e-4 * np.abs(void.C).max()
    stiff = solve_effective(lab, [k[0], 1e6 * k[0]], [mu[0], 1e6 * mu[0]])
    assert max(stiff.residual.values()) <= 1e-8 and max(soft.residual.values()) <= 1e-8
    rigid = solve_effective(lab, [k[0], 1e7 * k[0]], [mu[0], 1e7 * mu[0]])
    assert stiff.C[0, 0] > 1.5 * k[0]  # the rigid inclusions stiffen the matrix
    assert np.abs(rigid.C - stiff.C).max() <= 1e-3 * np.abs(stiff.C).max()  # the rigid limit


def test_resolution_study_pore_disk_converges():
    """A 30 % pore disk at 64^2, 128^2, 256^2 (same geometry, finer pixels).

    Measured trend (max |dC| / max |C|): 64 -> 128: 0.87 %, 128 -> 256: 0.42 %; about first order
    in the pixel size (each halving of the pixel halves the change), as expected from the staircase
    boundary of the disk. C11 0.758 -> 0.765 -> 0.768 GPa (matrix k = 1 GPa, mu = 0.6 GPa);
    18 iterations per case at every resolution.
    """
    k, mu = np.array([1.0, 0.0]) * GPA, np.array([0.6, 0.0]) * GPA
    Cs = [solve_effective(disk(n, 0.3), k, mu).C for n in (64, 128, 256)]
    d1, d2 = (np.abs(b - a).max() / np.abs(b).max() for a, b in zip(Cs, Cs[1:], strict=False))
    assert d2 < 0.7 * d1  # shrinking (measured ratio 0.48)
    assert d2 < 0.01
    for C in Cs:  # the square-symmetric disk: C11 = C22, no xy coupling
        assert abs(C[0, 0] - C[1, 1]) <= 1e-7 * C[0, 0] and abs(C[0, 2]) <= 1e-7 * C[0, 0]


def test_refine_solves_the_upsampled_image():
    lab = phases_from_field(smooth_field(16, 6, 1.5), [0.5, 0.25, 0.25])
    k = np.array([40.0, 10.0, 0.0]) * GPA
    mu = np.array([30.0, 5.0, 0.0]) * GPA
    a = solve_effective(lab, k, mu, refine=2)
    b = solve_effective(np.kron(lab, np.ones((2, 2), int)), k, mu)
    np.testing.assert_allclose(a.C, b.C, rtol=0, atol=1e-12 * np.abs(b.C).max())
    assert a.shape == (16, 16) and a.refine == 2 and a.to_dict()["refine"] == 2


def test_convergence_error_reports_the_residual_reached():
    lab = phases_from_field(smooth_field(32, 7, 2.0), [0.7, 0.3])
    with pytest.raises(
        ConvergenceError, match=r"load case exx: relative equilibrium residual [0-9.e-]+ > tol"
    ):
        solve_effective(lab, [1.0, 0.0], [0.6, 0.0], maxiter=3)


def test_energy_consistent_C_is_second_order_in_the_residual():
    """C_ij = <e_i C e_j> (mean stress minus u_i.r_j / N): its error is d_i.A d_j / N, second order
    in the residual, where the mean stress alone is first order. Measured on this 48^2 image with
    25 % pores against tol 1e-12: 1.5e-8 at tol 1e-4 and 1.9e-10 at 1e-5 (the mean stress alone:
    1.2e-5 and 5.7e-7); the bounds below allow 10x. The diagonal is an upper bound (energy)."""
    lab = phases_from_field(smooth_field(48, 4, 2.0), [0.45, 0.30, 0.25])
    k = np.array([40.0, 10.0, 0.0]) * GPA
    mu = np.array([30.0, 5.0, 0.0]) * GPA
    exact = solve_effective(lab, k, mu, tol=1e-12).C
    scale = np.abs(exact).max()
    for tol, bound in ((1e-4, 2e-7), (1e-5, 2e-9)):
        C = solve_effective(lab, k, mu, tol=tol).C
        assert np.abs(C - exact).max() <= bound * scale
        assert (np.diag(C) >= np.diag(exact) - 1e-14 * scale).all()


def test_reference_tol_is_loose_only_where_it_was_measured():
    from toolkit.fullfield.solver import DEFAULT_TOL, REFERENCE_TOL, reference_tol

    assert reference_tol([40e9, 10e9, 0.0], [30e9, 5e9, 0.0]) == REFERENCE_TOL  # voids ignored
    assert reference_tol([40e9, 1e6], [30e9, 0.5e6]) == DEFAULT_TOL  # contrast 4e4


# --- the discrete operators -----------------------------------------------------------------------


def test_green_operator_inverts_the_homogeneous_operator():
    rng = np.random.default_rng(8)
    grid = _Grid(np.zeros((12, 10), np.intp), np.array([3.0]), np.array([1.0]), 1.0, 1.7)
    r = rng.standard_normal((2, 12, 10))
    r -= r.mean(axis=(1, 2), keepdims=True)  # the range of A: mean-free forces
    np.testing.assert_allclose(grid.apply(grid.precondition(r)), r, atol=1e-12)
    u = rng.standard_normal((2, 12, 10))  # and A is symmetric
    assert np.vdot(u, grid.apply(r)) == pytest.approx(np.vdot(r, grid.apply(u)), rel=1e-12)


@pytest.mark.parametrize(
    ("quarters", "expected"),
    [
        ([[2.0, 2.0], [2.0, 2.0]], 2.0),  # equal: the common value (Hill)
        ([[1.0, 1.0], [3.0, 3.0]], 1.5),  # layers: harmonic mean
        ([[1.0, 3.0], [1.0, 3.0]], 1.5),
        ([[2.0, 0.0], [0.0, 2.0]], 0.0),  # corner contact
        ([[2.0, 2.0], [2.0, 0.0]], 1.0),  # one void quarter: mu / 2
    ],
)
def test_node_shear_rule(quarters, expected):
    mu = np.array(quarters)  # rows from the bottom; node (1, 1) is shared by all four pixels
    assert node_shear(mu)[1, 1] == pytest.approx(expected, rel=1e-15)


@pytest.mark.parametrize(
    ("labels", "bulk", "shear", "kwargs", "match"),
    [
        ([[0, 1]], [1.0, -2.0], [1.0, 1.0], {}, r"bulk: phase 1: -2.0 Pa must be finite and >= 0"),
        ([[0, 1]], [1.0, 2.0], [1.0, float("nan")], {}, r"shear: phase 1: nan"),
        ([[0, 1]], [1.0, 2.0], [1.0], {}, r"bulk and shear: shapes \(2,\) and \(1,\)"),
        ([[0, 2]], [1.0, 2.0], [1.0, 1.0], {}, r"phase index 2 has no moduli"),
        ([[0, -1]], [1.0, 2.0], [1.0, 1.0], {}, r"phase index -1 must be >= 0"),
        ([[0.0, 1.0]], [1.0, 2.0], [1.0, 1.0], {}, r"labels: dtype float64 must be an integer"),
        ([0, 1], [1.0, 2.0], [1.0, 1.0], {}, r"labels: shape \(2,\) must be a non-empty \(Ny, Nx\)"),
        ([[0, 1]], [[1.0, 2.0]], [1.0, 1.0], {}, r"bulk: shape \(1, 2\) must be \(n_phases,\)"),
        ([[0, 1]], [1.0, 2.0], [1.0, 1.0], {"tol": 0.0}, r"tol=0.0 must be a number in \[1e-14, 1\)"),
        ([[0, 1]], [1.0, 2.0], [1.0, 1.0], {"maxiter": 0}, r"maxiter=0 must be a positive integer"),
        ([[0, 1]], [1.0, 2.0], [1.0, 1.0], {"refine": 0}, r"refine=0 must be a positive integer"),
        ([[0, 1]], [1.0, 2.0], [1.0, 1.0], {"pixel_size": (1.0, -1.0)}, r"pixel_size: \(1.0, -1.0\)"),
    ],
)
def test_bad_input_is_an_input_error_naming_the_parameter(labels, bulk, shear, kwargs, match):
    with pytest.raises(InputError, match=match):
        solve_effective(np.asarray(labels), bulk, shear, **kwargs)


def test_phase_map_entry_point_uses_the_pixel_size_and_checks_phase_count():
    lab = phases_from_field(smooth_field(24, 9, 2.0), [0.6, 0.4])[:, :12]
    pmap = PhaseMap(lab, ("a", "b"), (12e-3, 48e-3))  # dx = 1 mm, dy = 2 mm
    r = fullfield_phase_map(pmap, [10e9, 2e9], [6e9, 1e9], plane="strain")
    ref = solve_effective(lab, [10e9, 2e9], [6e9, 1e9], pixel_size=(1.0, 2.0))
    np.testing.assert_allclose(r.C, ref.C, rtol=1e-12)
    assert r.to_dict()["plane"] == "strain"
    with pytest.raises(InputError, match=r"bulk: \(3,\) moduli for 2 phases \(a, b\)"):
        fullfield_phase_map(pmap, [1.0, 2.0, 3.0], [1.0, 1.0])


# --- API and CLI ----------------------------------------------------------------------------------


@pytest.fixture
def case_file(tmp_path):
    """A 48 x 48 quartz/illite/pore image (30 % illite disk, a pore stripe) and its case file."""
    img = np.full((48, 48), 255, np.uint8)
    img[disk(48, 0.3) == 1] = 128
    img[:, 40:44] = 0
    Image.fromarray(img).save(tmp_path / "img.png")
    (tmp_path / "case.toml").write_text(
        'name = "ff test"\n[sample]\nsize = [0.01, 0.01]\n[image]\npath = "img.png"\n'
        "[phases.pores]\nvoid = true\nvalue = 0\n"
        '[phases.illite]\nmineral = "illite"\nvalue = 128\n'
        '[phases.quartz]\nmineral = "quartz"\nvalue = 255\n'
    )
    return tmp_path / "case.toml"


def test_fullfield_case_target_and_given_moduli(case_file):
    case = load_case(case_file)
    r = fullfield_case(case)
    bulk, shear = case.moduli_2d("strain")
    assert r.plane == "strain" and r.meta["moduli"] == "target"
    assert r.meta["phases"]["pores"] == {"fraction": pytest.approx(4 / 48), "k": 0.0, "mu": 0.0}
    # a vertical pore stripe cuts the sample in x: C11 = C12 = 0, yy and shear carried
    assert abs(r.C[0, 0]) < 1e-7 * r.C[1, 1] and r.C[1, 1] > 0
    realized = ([0.9 * b for b in bulk], [0.9 * s for s in shear])  # e.g. DEM-realized moduli
    r2 = fullfield_case(case, moduli=realized)
    np.testing.assert_allclose(r2.C, 0.9 * r.C, rtol=1e-7, atol=1e-7 * np.abs(r.C).max())
    assert r2.meta["moduli"] == "given"
    stress = fullfield_case(case, plane="stress")
    assert stress.plane == "stress" and stress.C[1, 1] < r.C[1, 1]  # plane stress is softer
    with pytest.raises(CaseError, match="moduli='realized' must be 'target' or a pair"):
        fullfield_case(case, moduli="realized")
    with pytest.raises(InputError, match="bulk"):
        fullfield_case(case, moduli=([1.0], [1.0]))


def test_cli_fullfield_json_and_table(cli, case_file):
    code, out, err = cli("fullfield", case_file, "--json")
    assert code == 0, err
    d = json.loads(out)
    for key in ("C", "k", "mu", "E1", "E2", "nu12", "nu21", "G12", "iterations", "residual", "seconds"):
        assert key in d
    assert set(d["iterations"]) == set(d["residual"]) == {"exx", "eyy", "gxy"}
    assert np.asarray(d["C"]).shape == (3, 3) and d["shape"] == [48, 48] and d["plane"] == "strain"
    code, out, err = cli("fullfield", case_file, "--plane", "stress")
    assert code == 0, err
    assert "full-field FFT reference (48 x 48 pixels, plane stress)" in out and "iterations" in out


def test_cli_fullfield_without_an_image_exits_2(cli, tmp_path):
    (tmp_path / "c.toml").write_text('[phases.q]\nmineral = "quartz"\nfraction = 1.0\n')
    code, out, err = cli("fullfield", tmp_path / "c.toml")
    assert code == 2 and out == "" and err.count("\n") == 1 and "no [image]" in err


def test_cases_solved_apart_and_combined_equal_the_whole_solve():
    """The pipeline shares the load cases among MPI ranks: each case's CG does not depend on the
    others in its batch, and combine adds the cross terms of C between cases solved apart, so the
    combined result equals the three-case solve bit for bit (same CG, same data, same sums)."""
    from toolkit.fullfield.result import FullFieldResult

    rng = np.random.default_rng(3)
    lab = rng.integers(0, 3, size=(24, 20))
    k, mu = [3.0, 1.0, 10.0], [1.0, 0.4, 6.0]
    whole = solve_effective(lab, k, mu, pixel_size=(1.0, 1.3))
    parts = [
        solve_effective(lab, k, mu, pixel_size=(1.0, 1.3), cases=("exx", "gxy"), workers=1),
        solve_effective(lab, k, mu, pixel_size=(1.0, 1.3), cases=("eyy",), workers=1),
    ]
    assert np.isnan(parts[1].C[:, 0]).all()
    combined = FullFieldResult.combine(parts)
    assert np.array_equal(combined.C, whole.C)
    assert combined.iterations == whole.iterations
    assert combined.residual == whole.residual
    with pytest.raises(InputError, match="load case 'ezz'"):
        solve_effective(lab, k, mu, cases=("ezz",))
