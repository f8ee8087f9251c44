"""Self-consistent and Mori-Tanaka estimates for phases of aligned elliptical cylinders.

Each phase r is isotropic (2D area bulk modulus k_r, shear modulus mu_r) and shaped as aligned
ellipses of aspect ratio a_r = long / short semi-axis (``inf`` for layers that span the sample)
with their long axis at ``angle_r`` from +x; the shapes come from the image
(:mod:`toolkit.image.shapes`). The effective medium C is anisotropic in general. Both schemes
are built from the strain concentration of one ellipse of phase r in a reference medium C0,

.. math::

    A_r(C_0) = \\big[I + P_r(C_0) (C_r - C_0)\\big]^{-1},

with P_r the Hill polarization tensor of the ellipse in C0 (:mod:`toolkit.meanfield.ellipse`),
and the effective stiffness

.. math::

    C = \\Big(\\sum_r f_r C_r A_r\\Big)\\Big(\\sum_r f_r A_r\\Big)^{-1}.

*Mori-Tanaka* takes C0 = the matrix phase (Benveniste 1987, Mech. Mater. 6:147); *self-consistent*
takes C0 = C itself and solves that fixed point (Hill 1965, J. Mech. Phys. Solids 13:213; Willis
1977 for anisotropic media and aligned ellipsoids). With circles (a_r = 1) they are exactly the
isotropic :func:`~toolkit.meanfield.pscm.mori_tanaka` and :func:`~toolkit.meanfield.pscm.pscm`.
When every phase is a layer of the same normal, both give the exact laminate stiffness, whatever
the reference (the layer polarization makes the formula independent of C0).

*Void layers.* A void layer's direction has lost all stiffness: the fixed point is the rank-one
tensor of slabs along the layers (:mod:`toolkit.span`), whose acoustic tensor along the layer
normal is zero; the reference medium of P is regularised by :data:`_REGULARISE` for it, so that
P there is of size 1 / (1e-12 |C|) and round-off in C0 is amplified by 1e12. In the grid axes
the zeros are exact (a normal (0, 1) meets no round-off); at 45 degrees they are not: the plain
self-consistent solve wandered at 1e-5 relative and did not converge, and Mori-Tanaka's
stiffness along the layers moved by 1e-5 with the angle (measured on a (1, 1) void-layer image).
So both schemes solve in the axes of each composition's largest layer family of zero shear
modulus and turn the result back: the schemes are objective (isotropic phases), and the layers'
zeros stay zeros (across / along 1e-12, the regularisation). A composition without such a layer
is solved in the grid axes, as before (bit for bit).

Tensors are Mandel matrices inside; inputs and the returned stiffness are Voigt (xx, yy, xy,
engineering shear), Pa per unit thickness, as everywhere in the toolkit. Mori-Tanaka with
phases of different shapes can be asymmetric (a known property of the scheme, Benveniste, Dvorak
& Chen 1991); the symmetric part is returned and the asymmetry is left to
:func:`toolkit.elastic.symmetry_error` of the raw form, :func:`mori_tanaka_shapes` ``raw=True``.
"""

from __future__ import annotations

import numpy as np

from toolkit import elastic
from toolkit.errors import ConvergenceError, InputError
from toolkit.meanfield.ellipse import directions, from_mandel, gamma_mean, to_mandel
from toolkit.meanfield.pscm import _matrix, _matrix_index, _phases

__all__ = ["sc_shapes", "mori_tanaka_shapes"]

_MAXITER = 500
_DEPTH = 4  # Anderson mixing: the number of previous iterates combined
_EYE = np.eye(3)
_REGULARISE = 1e-12  # relative stiffness added to the reference medium of P, so a direction
# that has lost all stiffness (a void layer) leaves the acoustic tensor invertible


def _shapes(aspect, angle, m: int, n: int):
    a = np.asarray(aspect, dtype=float)
    t = np.asarray(angle, dtype=float)
    for name, x in (("aspect", a), ("angle", t)):
        if x.shape not in ((n,), (m, n)):
            raise InputError(f"{name}: shape {x.shape} must be (n,) or (m, n) = {(n,)} or {(m, n)}")
    bad = np.isnan(a) | (a < 1)
    if bad.any():
        j = np.argwhere(bad)[0][-1]
        raise InputError(f"phase {j}: aspect={a[bad].flat[0]:g} must be >= 1 (inf for layers)")
    if not np.isfinite(t).all():
        raise InputError("angle: every entry must be finite (radians)")
    return np.broadcast_to(a, (m, n)), np.broadcast_to(t, (m, n))


def _inputs(fractions, bulk, shear, aspect, angle, matrix=None):
    w, k, mu, single = _phases(fractions, bulk, shear)
    m, n = w.shape
    a, t = _shapes(aspect, angle, m, n)
    if matrix is not None:
        _matrix(k, mu, matrix)  # a matrix phase with k > 0 and mu > 0 (the message names it)
    Cr = to_mandel(elastic._iso(k, mu))  # (m, n, 3, 3)
    return w, Cr, a, t, single


def _estimate(w, Cr, xi, C0):
    """(sum f C_r A_r)(sum f A_r)^-1 with A_r in the reference C0 (m, 3, 3); Mandel. ``xi`` are
    the phases' quadrature directions (m, n, q, 2), :func:`~toolkit.meanfield.ellipse.directions`."""
    scale = np.trace(C0, axis1=-2, axis2=-1)[..., None, None] / 3
    P = gamma_mean((C0 + _REGULARISE * scale * _EYE)[:, None], xi)  # (m, n, 3, 3)
    A = np.linalg.inv(_EYE + P @ (Cr - C0[:, None]))
    ww = w[..., None, None]
    num = np.where(ww > 0, ww * (Cr @ A), 0.0).sum(axis=1)
    den = np.where(ww > 0, ww * A, 0.0).sum(axis=1)
    return num @ np.linalg.inv(den)


def _anderson_step(f, g, dF, dG):
    """The next iterate: Anderson mixing of the last images g with residuals f (type II, depth
    :data:`_DEPTH`), falling back to the plain image g where the mixed one is not positive
    definite (near percolation, where the fixed point is C = 0) or not finite."""
    if dF is None:
        return g
    # least-squares weights from the normal equations (depth <= 4), regularised relative to
    # their scale so that a rank-deficient history does not blow up
    dFt = np.swapaxes(dF, -1, -2)
    A = dFt @ dF
    lam = 1e-12 * np.trace(A, axis1=-2, axis2=-1)[:, None, None] + np.finfo(float).tiny
    with np.errstate(invalid="ignore", over="ignore"):
        gamma = np.linalg.solve(A + lam * np.eye(A.shape[-1]), dFt @ f.reshape(-1, 9, 1))
        mixed = _sym(g - (dG @ gamma).reshape(-1, 3, 3))
        # positive definite by the leading principal minors of the 3 x 3 (Sylvester)
        a, b, d = mixed[:, 0, 0], mixed[:, 0, 1], mixed[:, 1, 1]
        ok = (
            (a > 0) & (a * d - b * b > 0) & (np.linalg.det(mixed) > 0) & np.isfinite(mixed).all(axis=(-2, -1))
        )
    return np.where(ok[:, None, None], mixed, g)


def _sym(M):
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def _layer_frame(w, Cr, a, t) -> np.ndarray:
    """Per composition, the angle of its largest layer family (``aspect = inf``) of zero shear
    modulus (a void layer, or a fluid's), 0 without one, (m,)."""
    layer_w = np.where(np.isinf(a) & (w > 0) & (Cr[..., 2, 2] == 0), w, -1.0)
    pick = np.argmax(layer_w, axis=1)
    rows = np.arange(w.shape[0])
    return np.where(layer_w[rows, pick] > 0, t[rows, pick], 0.0)


def _frame_angles(a, t, theta) -> np.ndarray:
    """The shapes' angles in the axes turned by ``theta`` (m,); a circle's stays 0, so that its
    quadrature nodes keep their place against the layers whatever their angle."""
    return np.where(a == 1, 0.0, t - theta[:, None])


def _rotation(theta: np.ndarray) -> np.ndarray:
    """Mandel matrices (m, 3, 3) taking tensors into axes turned by ``theta``: ``M' = R M R^T``."""
    c, s = np.cos(theta), np.sin(theta)
    cs = np.sqrt(2.0) * c * s
    R = np.empty(theta.shape + (3, 3))
    R[..., 0, :] = np.stack([c * c, s * s, cs], -1)
    R[..., 1, :] = np.stack([s * s, c * c, -cs], -1)
    R[..., 2, :] = np.stack([-cs, cs, c * c - s * s], -1)
    return R


def _out(M: np.ndarray, single: bool) -> np.ndarray:
    C = from_mandel(M)
    return C[0] if single else C


def mori_tanaka_shapes(fractions, bulk, shear, aspect, angle, *, matrix: int, raw: bool = False):
    """Mori-Tanaka estimate for aligned elliptical phases in the phase ``matrix``.

    Parameters
    ----------
    fractions : (n,) or (m, n) array_like
        Area fractions (sum 1 within 1e-6), one row per composition.
    bulk, shear : (n,) or (m, n) array_like
        2D area bulk and shear modulus of each phase, Pa per unit thickness (void: 0, 0).
    aspect : (n,) or (m, n) array_like
        Long over short semi-axis of each phase's ellipses, >= 1; ``inf`` for layers. The matrix
        phase's own shape does not enter.
    angle : (n,) or (m, n) array_like
        Direction of each phase's long axis, radians from +x.
    matrix : int
        Index of the matrix phase (k > 0, mu > 0).
    raw : bool, optional
        Return the unsymmetrised estimate (it is asymmetric when phases differ in shape).

    Returns
    -------
    C : (3, 3) or (m, 3, 3) ndarray
        Effective stiffness, Voigt (xx, yy, xy; engineering shear), Pa per unit thickness.
    """
    w, Cr, a, t, single = _inputs(fractions, bulk, shear, aspect, angle, matrix)
    i = _matrix_index(matrix, w.shape[1])
    theta = _layer_frame(w, Cr, a, t)  # the void layers' axes, as in sc_shapes (module notes)
    M = _estimate(w, Cr, directions(a, _frame_angles(a, t, theta)), Cr[:, i])
    if theta.any():
        R = _rotation(theta)
        M = np.swapaxes(R, -1, -2) @ M @ R
    return _out(M if raw else _sym(M), single)


def sc_shapes(fractions, bulk, shear, aspect, angle, *, tol: float = 1e-12):
    """Self-consistent estimate for aligned elliptical phases in an anisotropic effective medium.

    Parameters
    ----------
    fractions, bulk, shear, aspect, angle : see :func:`mori_tanaka_shapes`
    tol : float, optional
        Relative change of C (tensor norm) between iterates at which the solve stops.

    Returns
    -------
    C : (3, 3) or (m, 3, 3) ndarray
        Effective stiffness, Voigt (xx, yy, xy; engineering shear), Pa per unit thickness,
        symmetric. Zero past the percolation point of the soft phases (never NaN); zero with
        void layers and void islands together (Notes).

    Raises
    ------
    InputError
        Bad shapes or values (the message names the phase).
    ConvergenceError
        Not converged in 500 iterations (not expected away from a percolation point).

    Notes
    -----
    *Solver.* The fixed point C = F(C) of the module's formula, iterated from the Voigt average
    (the stiffest admissible medium; with circles this is the PSCM's own starting point), with
    Anderson mixing of the last four iterates (Walker & Ni 2011, SIAM J. Numer. Anal. 49:1715),
    each mixed iterate kept only if positive definite (else the plain step F(C)). Each step
    costs one polarization per phase family; 8-12 steps on the oil-shale example against 20 with
    the plain iteration. Stops when the relative change is below ``tol``, or when ``|C|`` has
    fallen below 1e-12 of the Voigt average: past percolation of voids (and of phases of zero
    shear) the fixed point is C = 0 and the iterates decay to it geometrically.

    *Void layers with void islands.* A void layer family forces the effective medium to the
    rank-one tensor of slabs along the layers (module notes): stiff only along them, like
    unconnected fibres. A void island (any finite ellipse of zero stiffness) embedded in that
    medium cuts every fibre through it, and its strain concentration along the fibres is
    unbounded: with the medium regularised by r, ``1 - c P_tt = O(sqrt(r / c))``, so A_tt grows
    like ``(c / r)^(1/2)`` and the estimate's stiffness along falls to 0. The scheme's answer is
    therefore C = 0 exactly, returned without iterating. Iterated, the quadrature of P cannot
    resolve the ``sqrt(r / c)`` peak: the result depended on whether a node fell on it (17 GPa
    against 0 for the same composition turned by 0.46 rad) or stalled at ~1e-7 of the start
    (measured, 60/20/10/10 % matrix / void layers / void circles / stiff layers).

    *Existence.* For circles this is the PSCM, whose fixed point exists and is unique (see
    :func:`toolkit.meanfield.pscm.pscm`). For ellipses uniqueness is not proven; the iteration
    from the Voigt side selects the stiffest fixed point, which is the physical branch for the
    circular case.
    """
    if not (isinstance(tol, (int, float)) and 0 < tol < 1):
        raise InputError(f"tol={tol!r} must be a number in (0, 1)")
    tol = max(float(tol), 8 * np.finfo(float).eps)
    w, Cr, a, t, single = _inputs(fractions, bulk, shear, aspect, angle)
    # solve in the axes of the largest void layer family: there its normal is exactly (0, 1), and
    # the zeros of a laminate cut by a void layer stay exact zeros (module notes)
    theta = _layer_frame(w, Cr, a, t)
    xi = directions(a, _frame_angles(a, t, theta))  # the shapes' quadrature, once
    ww = w[..., None, None]
    C = np.where(ww > 0, ww * Cr, 0.0).sum(axis=1)  # Voigt average
    scale = np.linalg.norm(C, axis=(-2, -1))
    out = np.zeros_like(C)
    # void layers and void islands: C = 0 exactly, the scheme's limit (Notes); not iterated
    void = (w > 0) & ~Cr.any(axis=(-2, -1))
    live = ~((void & np.isinf(a)).any(axis=1) & (void & ~np.isinf(a)).any(axis=1))
    if not live.any():
        return _out(out, single)
    rows = np.flatnonzero(live)
    w, Cr, xi, C, scale, ww = (x[live] for x in (w, Cr, xi, C, scale, ww))
    dF = dG = None  # Anderson history: differences of residuals and of images, (m, 9, depth)
    f_prev = g_prev = None
    for _ in range(_MAXITER):
        g = _sym(_estimate(w, Cr, xi, C))
        if not np.isfinite(g).all():
            raise ConvergenceError("sc_shapes: non-finite iterate in the self-consistent solve")
        f = g - C  # the fixed-point residual
        step = np.linalg.norm(f, axis=(-2, -1))
        size = np.linalg.norm(g, axis=(-2, -1))
        zero = size <= 1e-12 * scale
        done = zero | (step <= tol * size)
        g[zero] = 0.0
        if done.any():
            out[rows[done]] = g[done]
            keep = ~done
            if not keep.any():
                if theta.any():  # back from the layers' axes
                    R = _rotation(theta)
                    out = _sym(np.swapaxes(R, -1, -2) @ out @ R)
                return _out(out, single)
            rows, w, Cr, xi, C, g, f, scale, ww = (x[keep] for x in (rows, w, Cr, xi, C, g, f, scale, ww))
            if dF is not None:
                dF, dG, f_prev, g_prev = dF[keep], dG[keep], f_prev[keep], g_prev[keep]
        if f_prev is not None:
            df, dg = (f - f_prev).reshape(-1, 9, 1), (g - g_prev).reshape(-1, 9, 1)
            dF = df if dF is None else np.concatenate([dF, df], axis=2)[..., -_DEPTH:]
            dG = dg if dG is None else np.concatenate([dG, dg], axis=2)[..., -_DEPTH:]
        C = _anderson_step(f, g, dF, dG)
        f_prev, g_prev = f, g
    raise ConvergenceError(f"sc_shapes: {rows.size} composition(s) not converged in {_MAXITER} iterations")
