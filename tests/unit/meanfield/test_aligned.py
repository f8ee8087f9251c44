"""Aligned elliptical phases: the Hill polarization tensor (toolkit.meanfield.ellipse) and the
self-consistent and Mori-Tanaka estimates built on it (toolkit.meanfield.aligned).

References and tolerances:
- the quadrature against the closed-form 2D Eshelby tensor of an ellipse in an isotropic medium
  (Mura 1987 eq. 11.36), to 1e-13 relative: both are double-precision evaluations of one formula;
- circles reproduce the isotropic PSCM and Mori-Tanaka (toolkit.meanfield.pscm) to 1e-10, the
  issue's figure: the two solve the same equations by different iterations, each to 1e-12;
- layers of one normal give the exact laminate (continuity of sigma_yy, sigma_xy, eps_xx across
  the layers) to 1e-10 for any number of layers and phases, and rotated layers its rotation;
- Hill's equal-shear composition gives Hill's exact k and an isotropic tensor for any shapes, to 1e-10.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import laminate_stiffness

from toolkit import elastic
from toolkit.errors import InputError
from toolkit.meanfield import pscm
from toolkit.meanfield.aligned import mori_tanaka_shapes, sc_shapes
from toolkit.meanfield.ellipse import eshelby_isotropic, polarization, polarization_mandel, to_mandel

GPA = 1e9


def rotation(theta: float) -> np.ndarray:
    """Mandel rotation of a 2D second-order tensor by theta (counter-clockwise)."""
    c, s = np.cos(theta), np.sin(theta)
    r2 = np.sqrt(2.0)
    cs = r2 * c * s
    return np.array([[c * c, s * s, -cs], [s * s, c * c, cs], [cs, -cs, c * c - s * s]])


def orthotropic() -> np.ndarray:
    """A positive definite orthotropic medium with xy coupling after rotation (Voigt, Pa)."""
    C = np.array([[60.0, 14.0, 0.0], [14.0, 25.0, 0.0], [0.0, 0.0, 9.0]]) * GPA
    Q = rotation(0.4)
    W = np.diag([1, 1, 1 / np.sqrt(2)])
    return W @ (Q @ to_mandel(C) @ Q.T) @ W


# --- the polarization tensor --------------------------------------------------------------------


@pytest.mark.parametrize("aspect", [1.0, 1.7, 6.0, 40.0, 400.0])
@pytest.mark.parametrize("k, mu", [(30 * GPA, 12 * GPA), (5 * GPA, 20 * GPA)])
def test_quadrature_equals_the_isotropic_closed_form(aspect, k, mu):
    Cm = to_mandel(elastic.stiffness_2d(k, mu))
    ref = eshelby_isotropic(k, mu, aspect, 1.0) @ np.linalg.inv(Cm)
    P = polarization_mandel(Cm, aspect, 0.0)
    np.testing.assert_allclose(P, ref, rtol=0, atol=1e-13 * np.abs(ref).max())


@pytest.mark.parametrize("theta", [0.3, np.pi / 2, -1.1])
def test_rotated_ellipse_is_the_rotated_tensor(theta):
    k, mu = 30 * GPA, 12 * GPA
    Cm = to_mandel(elastic.stiffness_2d(k, mu))
    Q = rotation(theta)
    ref = Q @ (eshelby_isotropic(k, mu, 3.5, 1.0) @ np.linalg.inv(Cm)) @ Q.T
    np.testing.assert_allclose(polarization_mandel(Cm, 3.5, theta), ref, atol=1e-13 * np.abs(ref).max())


def test_covariance_in_an_anisotropic_medium():
    """P(Q C Q^T, angle + alpha) = Q P(C, angle) Q^T: the quadrature has no preferred frame."""
    Cm = to_mandel(orthotropic())
    Q = rotation(0.7)
    P = polarization_mandel(Cm, 4.0, 0.2)
    P_rot = polarization_mandel(Q @ Cm @ Q.T, 4.0, 0.9)
    np.testing.assert_allclose(P_rot, Q @ P @ Q.T, atol=1e-13 * np.abs(P).max())


def test_layer_is_a_projection_and_the_long_ellipse_limit():
    """A layer's P satisfies P C P = P (Gamma-hat of one direction is a C-projection); a long
    ellipse approaches it as 1/aspect."""
    Cm = to_mandel(orthotropic())
    P = polarization_mandel(Cm, np.inf, 0.5)
    np.testing.assert_allclose(P @ Cm @ P, P, atol=1e-14 * np.abs(P).max())
    gaps = [np.abs(polarization_mandel(Cm, a, 0.5) - P).max() / np.abs(P).max() for a in (50.0, 500.0)]
    assert gaps[1] < gaps[0] / 8  # ~ 1/aspect
    assert gaps[1] < 1e-2


def test_polarization_voigt_form_and_bad_shapes():
    C = elastic.stiffness_2d(30 * GPA, 12 * GPA)
    P = polarization(C, 2.0, 0.0)
    # Voigt form: engineering strain = P_v tau_v, i.e. P_v = W P_mandel W with W = diag(1, 1, sqrt 2)
    W = np.diag([1, 1, np.sqrt(2)])
    np.testing.assert_allclose(P, W @ polarization_mandel(to_mandel(C), 2.0, 0.0) @ W)
    with pytest.raises(InputError, match="aspect"):
        polarization(C, 0.5)
    with pytest.raises(InputError, match="angle"):
        polarization(C, 2.0, np.nan)


# --- the schemes ----------------------------------------------------------------------------------


def random_compositions(rng, m: int, n: int, void: bool = False):
    f = rng.dirichlet(np.ones(n), size=m)
    k = rng.uniform(2, 80, (m, n)) * GPA
    mu = rng.uniform(1, 45, (m, n)) * GPA
    if void:
        f[:, 0] = rng.uniform(0.05, 0.3, m)  # below the 2D SC percolation point of holes, 1/3
        f[:, 1:] *= ((1 - f[:, 0]) / f[:, 1:].sum(axis=1))[:, None]
        k[:, 0] = mu[:, 0] = 0.0
    return f, k, mu


@pytest.mark.parametrize("void", [False, True])
def test_circles_reproduce_pscm_and_mori_tanaka(void):
    rng = np.random.default_rng(5)
    f, k, mu = random_compositions(rng, 12, 4, void)
    ones, zeros = np.ones(4), np.zeros(4)
    C = sc_shapes(f, k, mu, ones, zeros)
    kp, mp = pscm.pscm(f, k, mu)
    ref = elastic.stiffness_2d(kp, mp)
    scale = np.abs(ref).max(axis=(1, 2))[:, None, None]
    np.testing.assert_allclose(C / scale, ref / scale, rtol=0, atol=1e-10)
    Cm = mori_tanaka_shapes(f, k, mu, ones, zeros, matrix=2)
    km, mm = pscm.mori_tanaka(f, k, mu, matrix=2)
    np.testing.assert_allclose(Cm / scale, elastic.stiffness_2d(km, mm) / scale, rtol=0, atol=1e-10)
    # a batch is its rows
    one = sc_shapes(f[3], k[3], mu[3], ones, zeros)
    np.testing.assert_allclose(one, C[3], rtol=1e-12, atol=1e-12 * np.abs(one).max())


@pytest.mark.parametrize("n", [2, 3, 5])
@pytest.mark.parametrize("theta", [0.0, np.pi / 2, np.pi / 6])
def test_layers_give_the_exact_laminate(n, theta):
    rng = np.random.default_rng(n)
    f = rng.dirichlet(np.ones(n))
    k, mu = rng.uniform(2, 80, n) * GPA, rng.uniform(1, 45, n) * GPA
    Q = rotation(theta)
    W = np.diag([1, 1, 1 / np.sqrt(2)])
    ref = W @ Q @ to_mandel(laminate_stiffness(f, k, mu)) @ Q.T @ W
    for C in (
        sc_shapes(f, k, mu, np.full(n, np.inf), np.full(n, theta)),
        mori_tanaka_shapes(f, k, mu, np.full(n, np.inf), np.full(n, theta), matrix=0),
    ):
        np.testing.assert_allclose(C, ref, rtol=0, atol=1e-10 * np.abs(ref).max())


def test_a_void_layer_cuts_the_laminate_across():
    f, k, mu = [0.2, 0.8], [0.0, 40 * GPA], [0.0, 20 * GPA]
    C = sc_shapes(f, k, mu, [np.inf, np.inf], [0.0, 0.0])
    assert np.isfinite(C).all()
    assert C[0, 0] == pytest.approx(0.8 * 4 * 40 * 20 / 60 * GPA, rel=1e-9)  # 0.8 x the 2D Young's modulus
    assert abs(C[1, 1]) < 1e-9 * C[0, 0] and abs(C[2, 2]) < 1e-9 * C[0, 0]


SHAPES = [((3, 3, 3), (0, 0, 0)), ((1, 4, 2), (0, 0.5, 1)), ((np.inf, 2, np.inf), (0, 0, 1))]


@pytest.mark.parametrize("shapes", SHAPES)
def test_hill_equal_shear_any_shapes(shapes):
    f, k = np.array([0.3, 0.5, 0.2]), np.array([10, 50, 30.0]) * GPA
    mu = np.full(3, 8 * GPA)
    k_hill = 1 / np.sum(f / (k + mu)) - mu[0]
    ref = elastic.stiffness_2d(k_hill, mu[0])
    for C in (sc_shapes(f, k, mu, *shapes), mori_tanaka_shapes(f, k, mu, *shapes, matrix=1)):
        np.testing.assert_allclose(C, ref, rtol=0, atol=1e-10 * np.abs(ref).max())


def test_ellipses_stiffen_along_their_axis_and_stay_in_the_bounds():
    """Stiff elongated inclusions along x: C11 > C22, C between the HS bounds' isotropic envelope
    in the direction averages (Voigt above, Reuss below), symmetric, positive definite."""
    f, k, mu = [0.3, 0.7], [60 * GPA, 10 * GPA], [40 * GPA, 5 * GPA]
    C = sc_shapes(f, k, mu, [8.0, 1.0], [0.0, 0.0])
    assert C[0, 0] > 1.2 * C[1, 1]
    assert np.allclose(C, C.T) and np.linalg.eigvalsh(C).min() > 0
    kv, mv = pscm.voigt(f, k, mu)
    kr, mr = pscm.reuss(f, k, mu)
    Cv, Cr = elastic.stiffness_2d(kv, mv), elastic.stiffness_2d(kr, mr)
    for e in np.eye(3):  # strain energy between Reuss and Voigt for every strain direction
        assert e @ Cr @ e <= e @ C @ e <= e @ Cv @ e
    raw = mori_tanaka_shapes(f, k, mu, [8.0, 1.0], [0.0, 0.0], matrix=1, raw=True)
    assert elastic.symmetry_error(raw) < 1e-12  # one inclusion shape: Mori-Tanaka is symmetric


def test_voids_past_percolation_give_zero_not_nan():
    C = sc_shapes([0.5, 0.5], [0.0, 30 * GPA], [0.0, 12 * GPA], [1.0, 1.0], [0.0, 0.0])
    assert np.array_equal(C, np.zeros((3, 3)))


def test_rigid_inclusions_stay_finite():
    f, k, mu = [0.3, 0.7], [1e6 * 30 * GPA, 30 * GPA], [1e6 * 12 * GPA, 12 * GPA]
    C = sc_shapes(f, k, mu, [3.0, 1.0], [0.2, 0.0])
    assert np.isfinite(C).all() and np.linalg.eigvalsh(C).min() > 0
    big = sc_shapes(f, [1e8 * 30 * GPA, 30 * GPA], [1e8 * 12 * GPA, 12 * GPA], [3.0, 1.0], [0.2, 0.0])
    np.testing.assert_allclose(C, big, rtol=1e-4, atol=1e-4 * np.abs(C).max())  # the rigid limit is reached


def test_bad_inputs_name_the_phase():
    with pytest.raises(InputError, match="phase 1: aspect"):
        sc_shapes([0.5, 0.5], [1.0, 2.0], [1.0, 1.0], [1.0, 0.5], [0.0, 0.0])
    with pytest.raises(InputError, match="aspect: shape"):
        sc_shapes([0.5, 0.5], [1.0, 2.0], [1.0, 1.0], [1.0], [0.0, 0.0])
    with pytest.raises(InputError, match="matrix phase 0"):
        mori_tanaka_shapes([0.5, 0.5], [0.0, 2.0], [0.0, 1.0], [1.0, 1.0], [0.0, 0.0], matrix=0)


def test_one_phase_returns_it_exactly():
    C = elastic.stiffness_2d(37 * GPA, 22 * GPA)
    for shapes in (([3.0], [0.4]), ([np.inf], [1.0])):
        np.testing.assert_allclose(sc_shapes([1.0], [37 * GPA], [22 * GPA], *shapes), C, rtol=1e-14)
    two = sc_shapes([1.0, 0.0], [37 * GPA, 0.0], [22 * GPA, 0.0], [1.0, 6.0], [0.0, 0.3])
    np.testing.assert_allclose(two, C, rtol=1e-14)  # a phase of zero fraction has no effect


@pytest.mark.parametrize("aspect, angle", [(4.0, 0.5), (np.inf, 0.2)])
def test_dilute_limit_is_one_isolated_ellipse(aspect, angle):
    """At inclusion fraction f -> 0 both schemes move by f (C_i - C_m) A_i, A_i the strain
    concentration of one ellipse in the matrix (Eshelby): the slope to 1e-4 at f = 1e-6."""
    f = 1e-6
    km, mm, ki, mi = 30 * GPA, 12 * GPA, 80 * GPA, 45 * GPA
    Cm, Ci = (to_mandel(elastic.stiffness_2d(k, m)) for k, m in ((km, mm), (ki, mi)))
    A = np.linalg.inv(np.eye(3) + polarization_mandel(Cm, aspect, angle) @ (Ci - Cm))
    slope = (Ci - Cm) @ A
    slope = 0.5 * (slope + slope.T)
    for C in (
        sc_shapes([1 - f, f], [km, ki], [mm, mi], [1.0, aspect], [0.0, angle]),
        mori_tanaka_shapes([1 - f, f], [km, ki], [mm, mi], [1.0, aspect], [0.0, angle], matrix=0),
    ):
        got = to_mandel(C - elastic.stiffness_2d(km, mm)) / f
        np.testing.assert_allclose(got, slope, rtol=0, atol=1e-4 * np.abs(slope).max())


# --- void layers: past the percolation of the solid across them (issue 22) -------------------


def in_frame(C, theta):
    """Voigt ``C`` read in axes turned by ``theta``: along, across, shear, the largest coupling."""
    from toolkit.meanfield.ellipse import from_mandel

    R = rotation(-theta)
    Cf = from_mandel(R @ to_mandel(C) @ R.T)
    coupling = max(abs(Cf[0, 1]), abs(Cf[0, 2]), abs(Cf[1, 2]))
    return {"along": Cf[0, 0], "across": Cf[1, 1], "shear": Cf[2, 2], "coupling": coupling}


ANGLES = [0.0, np.pi / 4, np.arctan2(1, 2), np.pi / 6, 0.3, np.pi / 2]


@pytest.mark.parametrize("theta", ANGLES)
def test_an_inclined_void_layer_gives_the_exact_laminate_with_zeros_across(theta):
    """Layers at any angle with a void layer among them: both schemes give the exact laminate,
    ``sum f E'`` along (each layer in uniaxial stress, ``E' = 4 k mu / (k + mu)``) and 0 across,
    in shear and in coupling, to 1e-9 of it. (At 45 degrees the self-consistent solve in the
    grid axes wandered at 1e-5 and did not converge: it is solved in the layers' axes.)"""
    f = np.array([0.6, 0.15, 0.25])
    k, mu = np.array([48.0, 240.0, 0.0]) * GPA, np.array([24.0, 120.0, 0.0]) * GPA
    along = float(np.sum(f[:2] * 4 * k[:2] * mu[:2] / (k[:2] + mu[:2])))
    shapes = (np.full(3, np.inf), np.full(3, theta))
    for C in (sc_shapes(f, k, mu, *shapes), mori_tanaka_shapes(f, k, mu, *shapes, matrix=0)):
        assert np.isfinite(C).all()
        fr = in_frame(C, theta)
        assert fr["along"] == pytest.approx(along, rel=1e-9)
        assert max(abs(fr["across"]), abs(fr["shear"]), fr["coupling"]) <= 1e-9 * along


@pytest.mark.parametrize("theta", ANGLES)
def test_void_layers_with_void_islands_give_zero_self_consistently(theta):
    """Void layers leave slabs (fibres along the layers); a void circle in that medium cuts the
    fibres through it, its strain concentration along them is unbounded and the self-consistent
    stiffness is 0 (aligned.sc_shapes notes). Iterated, the answer depended on the angle (17 GPa
    at 0, 0 at 0.46 rad, no convergence at 0.3). Mori-Tanaka keeps the matrix as reference:
    finite, the same at every angle, still 0 across."""
    f = [0.6, 0.2, 0.1, 0.1]
    k, mu = [48 * GPA, 0.0, 0.0, 240 * GPA], [24 * GPA, 0.0, 0.0, 120 * GPA]
    aspect, angle = [np.inf, np.inf, 1.0, np.inf], [theta, theta, 0.0, theta]
    assert not sc_shapes(f, k, mu, aspect, angle).any()
    fr = in_frame(mori_tanaka_shapes(f, k, mu, aspect, angle, matrix=0), theta)
    assert fr["along"] == pytest.approx(58.666666666667 * GPA, rel=1e-9)
    assert max(abs(fr["across"]), abs(fr["shear"]), fr["coupling"]) <= 1e-9 * fr["along"]


@pytest.mark.parametrize("theta", ANGLES)
def test_void_layers_with_stiff_circles_do_not_depend_on_the_angle(theta):
    """Stiff circles in the slabs: the self-consistent estimate is solved in the layers' axes
    with the circles' quadrature nodes fixed in them, so the same composition turned by any
    angle gives the same tensor turned (before: 87.01 GPa along at 0, 86.75 at 0.3 rad)."""
    f = [0.6, 0.2, 0.1, 0.1]
    k, mu = [48 * GPA, 0.0, 500 * GPA, 240 * GPA], [24 * GPA, 0.0, 300 * GPA, 120 * GPA]
    ref = sc_shapes(f, k, mu, [np.inf, np.inf, 1.0, np.inf], [0.0] * 4)
    fr = in_frame(sc_shapes(f, k, mu, [np.inf, np.inf, 1.0, np.inf], [theta, theta, 0.0, theta]), theta)
    assert fr["along"] == pytest.approx(ref[0, 0], rel=1e-9)
    assert max(abs(fr["across"]), abs(fr["shear"]), fr["coupling"]) <= 1e-9 * fr["along"]
