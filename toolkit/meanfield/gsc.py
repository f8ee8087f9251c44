"""Generalized self-consistent (three-phase) estimate for aligned circular cylinders in 2D.

Same arguments, shapes and conventions as :mod:`toolkit.meanfield.pscm`: area ``fractions``, the
2D area bulk modulus ``bulk`` (k) and shear modulus ``shear`` (mu) of n isotropic phases, Pa per
unit thickness, read in the transverse plane of aligned circular cylinders (one plane
interpretation for all phases; the result carries the same one). A void is k = mu = 0.

The model (Christensen & Lo 1979, J. Mech. Phys. Solids 27:315, cylinder case; its 2D transverse
form as evaluated in Christensen 1990, J. Mech. Phys. Solids 38:379): a circular inclusion of
radius a coated by a ring of matrix of outer radius b, (a/b)^2 = c the inclusion fraction,
embedded in the unknown effective medium; the effective moduli are those for which the coated
cylinder, under a uniform far-field strain, does not perturb the medium's far field (its dipole
coefficient vanishes; Christensen and Lo's energy condition amounts to the same).

Everything depends on the phases only through the 2D k and mu: with
eta = 1 + 2 mu / k (= 3 - 4 nu in plane strain, (3 - nu)/(1 + nu) in plane stress: the
Kolosov constant), the in-plane fields are the same for any plane interpretation.
"""

from __future__ import annotations

import numpy as np

from toolkit.errors import ConvergenceError, InputError
from toolkit.meanfield.pscm import _extremes, _matrix, _matrix_index, _phases, _result, _shifted, _sum, _z

__all__ = ["generalized_self_consistent"]

_MAXITER = 200


# --- the composite cylinder (bulk) and the Christensen-Lo quadratic (shear, two phases) ---------


def _coated_bulk(c, ki, km, mm):
    """Bulk modulus of a core ki (fraction c) coated by matrix (km, mm): Hashin's composite cylinder.

    k = k_m + c / (1/(k_i - k_m) + (1 - c)/(k_m + mu_m)), written without the division by k_i - k_m.
    """
    d = ki - km
    return km + c * d * (km + mm) / ((km + mm) + (1 - c) * d)  # denominator c k_m + mu_m + (1-c) k_i > 0


def _q(k, mu):
    """1/eta = k / (k + 2 mu), in [0, 1]; 1 for a void (where eta drops out of every formula)."""
    d = k + 2 * mu
    return np.divide(k, d, out=np.ones_like(d), where=d > 0)


def _christensen_lo(c, ki, mi, km, mm):
    """mu/mu_m of one inclusion phase (fraction c) in the matrix: the positive root of
    A x^2 + 2 B x + C = 0 (Christensen & Lo 1979; Christensen 1990, eqs. for mu_23).

    With gamma = mu_i/mu_m and eta = 1 + 2 mu/k, the coefficients are multiplied through by
    1/eta_i (which keeps them finite for a core of zero bulk modulus; a void has gamma = 0 and
    then eta_i is a common factor, so any value serves).
    """
    g = mi / mm
    em = 1 + 2 * mm / km
    qi = _q(ki, mi)
    gi = g * qi + 1  # (gamma + eta_i) / eta_i
    hi = g * em * qi - 1  # (gamma eta_m - eta_i) / eta_i
    c3 = c**3
    s = 3 * c * (1 - c) ** 2 * (g - 1) * gi
    p = em * g + (g - 1) * c + 1
    A = s + (g * em * qi + em - hi * c3) * (c * em * (g - 1) - (g * em + 1))
    B = -s + 0.5 * p * ((em - 1) * gi - 2 * hi * c3) + 0.5 * c * (em + 1) * (g - 1) * (gi + hi * c3)
    C = s + p * (gi + hi * c3)
    # A < 0 <= C (checked for random phases, voids and rigid phases): one root >= 0, one < 0; the
    # physical root is the non-negative one, x = 1 at c = 0. Computed without cancellation:
    # with D = B^2 - AC >= B^2, x = C / (sqrt(D) - B) when B <= 0, else (-B - sqrt(D)) / A.
    sq = np.sqrt(np.maximum(B * B - A * C, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(B <= 0, C / (sq - B), (-B - sq) / A)
    # C >= 0 in exact arithmetic, but near c = 1 it is a difference of terms far larger than it
    # (a void: C = (1 - c)^4 from terms of (1 - c)^2): at c = 1 - 1e-6 it came out -1e-22 and
    # the shear modulus -2e-7 Pa. The root is non-negative: round-off below 0 is 0.
    return np.maximum(x, 0.0)


# --- the n-phase generalisation: dipoles of coated cylinders in the effective medium -------------


def _basis(r, q):
    """Rows (2 mu u_r, 2 mu u_theta, sigma_rr, sigma_rtheta) of the four cos/sin 2-theta solutions
    (a, b', c, d') at radius r for a material with 1/eta = q; shape (..., 4, 4).

    From the Kolosov-Muskhelishvili potentials psi = a z, phi = b z^3, psi = c / z^3, phi = d / z,
    with b' = eta b and d' = eta d so that every entry stays finite for eta -> infinity.
    """
    r = np.broadcast_to(np.asarray(r, float), np.shape(q))
    one = np.ones_like(q)
    r3, ri, ri2, ri3, ri4 = r**3, 1 / r, 1 / r**2, 1 / r**3, 1 / r**4
    cols = [
        [-r, r, -one, one],  # a
        [(1 - 3 * q) * r3, (1 + 3 * q) * r3, 0 * one, 6 * q * r * r],  # b'
        [-ri3, -ri3, 3 * ri4, 3 * ri4],  # c
        [(1 + q) * ri, -(1 - q) * ri, -4 * q * ri2, -2 * q * ri2],  # d'
    ]
    return np.stack([np.stack(col, axis=-1) for col in cols], axis=-1)


def _ratio(mu_p, mu_o):
    """Scale factors min(mu_p, mu_o)/mu_p and min/mu_o of the displacement rows (1 for the min)."""
    lo = np.minimum(mu_p, mu_o)
    rp = np.divide(lo, mu_p, out=np.ones_like(lo), where=mu_p > lo)
    ro = np.divide(lo, mu_o, out=np.ones_like(lo), where=mu_o > lo)
    return rp, ro


def _coated_system(c, ki, mi, km, mm):
    """The medium-independent part of the coated-cylinder shear problem: (M, scale).

    A core (ki, mi) of area fraction c coated by matrix (km, mm) to radius b = 1: eight unknowns
    (core a, b'; ring a, b', c, d'; medium c, d'), eight continuity conditions at r = sqrt(c) and
    r = 1. Rows 0-3 (at the core) and the ring's columns of rows 4-7 do not depend on the medium;
    the medium's columns 6-7 and the right-hand side are filled by :func:`_shear_dipole`. The
    displacement rows are scaled by 2 min(mu) of the two sides, so voids (mu = 0) and rigid phases
    stay regular. All arguments broadcast to one shape S; M is (S, 8, 8).
    """
    ki, mi, km, mm, c = np.broadcast_arrays(*(np.asarray(x, float) for x in (ki, mi, km, mm, c)))
    S = ki.shape
    a = np.sqrt(c)
    core, ring_a = _basis(a, _q(ki, mi)), _basis(a, _q(km, mm))
    ring_b = _basis(np.ones(S), _q(km, mm))
    M = np.zeros(S + (8, 8))
    r1, r2 = _ratio(mi, mm)
    disp, stress = slice(0, 2), slice(2, 4)
    M[..., 0:2, 0:2] = r1[..., None, None] * core[..., disp, [0, 1]]
    M[..., 0:2, 2:6] = -r2[..., None, None] * ring_a[..., disp, :]
    M[..., 2:4, 0:2] = core[..., stress, [0, 1]]
    M[..., 2:4, 2:6] = -ring_a[..., stress, :]
    M[..., 4:6, 2:6] = ring_b[..., disp, :]  # scaled by r3 in _shear_dipole
    M[..., 6:8, 2:6] = ring_b[..., stress, :]
    return M


def _shear_dipole(M0, mm, ke, me):
    """Far-field dipole coefficient d' (per unit b^2, unit far-field shear stress) of the coated
    cylinders of :func:`_coated_system` ``M0`` (matrix shear ``mm``) in the medium (ke, me).

    Arguments broadcast to M0's leading shape S; returns S.
    """
    ke, me = np.broadcast_arrays(np.asarray(ke, float), np.asarray(me, float))
    S = M0.shape[:-2]
    ke, me, mm = (np.broadcast_to(x, S) for x in (ke, me, mm))
    out = _basis(np.ones(S), _q(ke, me))
    r3, r4 = _ratio(mm, me)
    disp, stress = slice(0, 2), slice(2, 4)
    M = M0.copy()
    M[..., 4:6, 2:6] *= r3[..., None, None]
    M[..., 4:6, 6:8] = -r4[..., None, None] * out[..., disp, 2:4]
    M[..., 6:8, 6:8] = -out[..., stress, 2:4]
    # the medium's a = 1 (far-field sigma_rr = -cos 2 theta) moves to the right-hand side
    rhs = np.zeros(S + (8,))
    rhs[..., 4:6] = r4[..., None] * out[..., disp, 0]
    rhs[..., 6:8] = out[..., stress, 0]
    return np.linalg.solve(M, rhs[..., None])[..., 7, 0]


def _residual(M0, w, keq, mm, s):
    """F(s) = <d'_r(s)> over the coated cylinders, with k*(s) from the bulk condition; (m,).

    ``keq`` (m, n) are the coated cylinders' bulk moduli (:func:`_coated_bulk`)."""
    ke = _shifted(w, keq, s)  # <(k_eq + s)^-1>^-1 - s: zero weighted bulk dipole
    d = _shear_dipole(M0, mm[:, None], ke[:, None], s[:, None])
    return _sum(np.where(w > 0, w * d, 0.0)), ke


def _solve(M0, w, keq, mm, lo, hi, tol):
    """Root of F on [lo, hi] for every row: Illinois regula falsi, vectorised over rows."""
    flo, _ = _residual(M0, w, keq, mm, lo)
    fhi, _ = _residual(M0, w, keq, mm, hi)
    if (((flo > 0) == (fhi > 0)) & (flo != 0) & (fhi != 0)).any():
        raise ConvergenceError("generalized_self_consistent: the shear condition is not bracketed")
    x = np.where(flo == 0, lo, np.where(fhi == 0, hi, 0.5 * (lo + hi)))
    done = (flo == 0) | (fhi == 0)
    side = np.zeros_like(lo)
    for _ in range(_MAXITER):
        if done.all():
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            new = (lo * fhi - hi * flo) / (fhi - flo)
        new = np.where(np.isfinite(new) & (new > lo) & (new < hi), new, 0.5 * (lo + hi))
        fn, _ = _residual(M0, w, keq, mm, new)
        conv = (fn == 0) | (np.abs(new - x) <= tol * new) | (hi - lo <= tol * hi)
        x = np.where(done, x, new)
        left = (fn > 0) == (flo > 0)  # the root is right of new
        lo, flo, fhi = (
            np.where(left, new, lo),
            np.where(left, fn, flo),
            np.where(left & (side > 0), fhi / 2, fhi),
        )
        hi, fhi, flo = (
            np.where(left, hi, new),
            np.where(left, fhi, fn),
            np.where(~left & (side < 0), flo / 2, flo),
        )
        side = np.where(left, 1.0, -1.0)
        done = done | conv
    else:
        raise ConvergenceError(f"generalized_self_consistent: not converged in {_MAXITER} iterations")
    return x


def generalized_self_consistent(fractions, bulk, shear, *, matrix: int, tol: float = 1e-13):
    """Generalized self-consistent (three-phase, coated cylinder) estimate in 2D.

    Parameters
    ----------
    fractions : (n,) or (m, n) array_like
        Area fractions of the n phases (sum 1 within 1e-6; renormalised), one row per composition.
    bulk : (n,) or (m, n) array_like
        2D area bulk modulus k of each phase, Pa per unit thickness (>= 0).
    shear : (n,) or (m, n) array_like
        2D shear modulus mu of each phase, Pa per unit thickness (>= 0). A void is k = mu = 0.
    matrix : int
        Index of the matrix (coating) phase, with k > 0 and mu > 0.
    tol : float, optional
        Relative tolerance of the numerical shear solve (more than one inclusion phase only).

    Returns
    -------
    k_eff, mu_eff : float or (m,) ndarray
        Effective 2D area bulk and shear modulus, Pa per unit thickness, with the plane
        interpretation of the inputs. Floats for 1-D ``fractions``.

    Raises
    ------
    InputError
        Bad shapes; a NaN, infinite or negative fraction or modulus (message names the phase);
        fractions not summing to 1; a bad matrix index or a matrix with k or mu = 0; tol not in
        (0, 1).
    ConvergenceError
        The numerical shear solve failed (not expected).

    Notes
    -----
    *One inclusion phase* (fraction c = 1 - f_m, other phases of zero fraction allowed): the bulk
    modulus is Hashin's composite cylinder value, exact for the composite cylinder assemblage,

    .. math::

        k = k_m + \\frac{c}{1/(k_i - k_m) + (1 - c)/(k_m + \\mu_m)},

    which equals the 2D HS bound with the matrix as reference (the lower one for a softer matrix,
    the upper for a stiffer). The shear modulus is x mu_m with x the root of the Christensen-Lo
    quadratic A x^2 + 2 B x + C = 0, gamma = mu_i/mu_m, eta = 1 + 2 mu/k,

    .. math::

        A &= 3c(1-c)^2(\\gamma-1)(\\gamma+\\eta_i) + [\\gamma\\eta_m + \\eta_i\\eta_m
             - (\\gamma\\eta_m - \\eta_i)c^3][c\\eta_m(\\gamma-1) - (\\gamma\\eta_m + 1)], \\\\
        B &= -3c(1-c)^2(\\gamma-1)(\\gamma+\\eta_i) + \\tfrac12[\\eta_m\\gamma + (\\gamma-1)c + 1]
             [(\\eta_m-1)(\\gamma+\\eta_i) - 2(\\gamma\\eta_m - \\eta_i)c^3] \\\\
          &\\quad + \\tfrac{c}{2}(\\eta_m+1)(\\gamma-1)
             [\\gamma + \\eta_i + (\\gamma\\eta_m - \\eta_i)c^3], \\\\
        C &= 3c(1-c)^2(\\gamma-1)(\\gamma+\\eta_i) + [\\eta_m\\gamma + (\\gamma-1)c + 1]
             [\\gamma + \\eta_i + (\\gamma\\eta_m - \\eta_i)c^3].

    A < 0 <= C, so the roots have opposite signs (product C/A <= 0) and the physical root is the
    non-negative one (x = 1 at c = 0, where the other root is -1/eta_m). The coefficients were
    checked against an independent solve of the coated-cylinder problem (below): agreement to
    2e-12 relative over 300 random phase pairs (contrasts 1e-3 to 1e3, voids).

    *Several inclusion phases* (a generalisation, not in the papers): every inclusion phase r
    becomes a core coated by matrix at the same core fraction c = 1 - f_m (the matrix shared in
    proportion), present with weight w_r = f_r / (1 - f_m); the effective medium is the one in
    which the w-weighted far-field dipoles of these coated cylinders vanish, in bulk and in shear.
    The bulk dipole of cylinder r is proportional to (k_r^cc - k)/(k_r^cc + mu), k_r^cc its
    composite-cylinder modulus, so the bulk condition gives k*(mu) = <(k^cc + mu)^-1>_w^-1 - mu
    for a trial mu. The shear dipole comes from the coated cylinder under far-field pure shear
    (Airy / Kolosov-Muskhelishvili cos 2 theta solution, an 8 x 8 linear system per cylinder); the
    scalar condition F(mu) = <d'_r(mu, k*(mu))>_w = 0 is bracketed by the 2D HS shear bounds
    (widened by 1e-9; the lower bound 0 of a void is replaced by 1e-300 mu_m) and solved by
    Illinois regula falsi, vectorised over compositions, to tol relative. For one inclusion phase
    this is the Christensen-Lo root (tested).

    *Limits.* One phase (matrix or not) returns it exactly. Voids give finite moduli, > 0 while matrix remains
    (a coated hole always has a ring of matrix); rigid phases give finite moduli.
    """
    # long: the docstring carries the scheme's formulas with their sources; the code is ~35 lines
    if isinstance(tol, bool) or not (isinstance(tol, (int, float)) and 0 < tol < 1):
        raise InputError(f"tol={tol!r} must be a number in (0, 1)")
    tol = max(float(tol), 4 * np.finfo(float).eps)
    w, k, mu, single = _phases(fractions, bulk, shear)
    km, mm = _matrix(k, mu, matrix)
    i = _matrix_index(matrix, w.shape[1])
    inc = w.copy()
    inc[:, i] = 0.0
    pos = inc > 0
    c = 1.0 - w[:, i]
    nin = pos.sum(axis=1)

    # one inclusion phase (or none): closed forms; j = that phase (the matrix itself if none)
    j = np.where(nin > 0, np.argmax(pos, axis=1), i)
    rows = np.arange(w.shape[0])
    ki, mi = k[rows, j], mu[rows, j]
    k_eff = _coated_bulk(c, ki, km, mm)
    mu_eff = np.where(nin > 0, mm * _christensen_lo(c, ki, mi, km, mm), mm)
    alone = (nin == 1) & (w[:, i] == 0)  # only the inclusion phase: returned exactly
    k_eff, mu_eff = np.where(alone, ki, k_eff), np.where(alone, mi, mu_eff)

    many = np.flatnonzero(nin > 1)
    if many.size:
        wi = np.divide(inc[many], c[many, None])
        ws, ks, ms, kms, mms, cs = wi, k[many], mu[many], km[many], mm[many], c[many]
        lo, hi = _hs_shear(w[many], ks, ms)
        lo = np.maximum(lo * (1 - 1e-9), 1e-300 * mms)
        hi = hi * (1 + 1e-9)
        M0 = _coated_system(cs[:, None], ks, ms, kms[:, None], mms[:, None])  # once: medium-free
        keq = _coated_bulk(cs[:, None], ks, kms[:, None], mms[:, None])
        s = _solve(M0, ws, keq, mms, lo, hi, tol)
        _, ke = _residual(M0, ws, keq, mms, s)
        k_eff[many], mu_eff[many] = ke, s
    return _result(k_eff, single), _result(mu_eff, single)


def _hs_shear(w, k, mu):
    """2D HS lower and upper shear bounds (pscm.hashin_shtrikman's, from the (m, n) arrays)."""
    (kmin, kmax), (mmin, mmax) = _extremes(w, k), _extremes(w, mu)
    return _shifted(w, mu, _z(kmin, mmin)), _shifted(w, mu, _z(kmax, mmax))
