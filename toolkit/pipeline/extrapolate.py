"""The study's N -> infinity: a convergence fit of the DEM tensor over packing sizes, its limit against
the FFT reference, and the packing size (and wall time) a target error takes.

Model, one curve per tensor entry (C11, C22, C33, C12, C13, C23) with one order ``p`` shared by all:

.. math::

    C_{ij}(N) = C^\\infty_{ij} + a_{ij} h^p, \\qquad h = \\sqrt{N_\\mathrm{ref} / N}

``N`` is the requested packing size (disks), ``N_ref`` the largest size fitted (so ``a_ij`` is the
entry's distance from its limit at ``N_ref``, Pa) and ``h`` the disk diameter relative to the one at
``N_ref``: the interface error of the tagged packing is set by the disk size, ``p = 1`` meaning an
error ~ N^-1/2. :func:`fit_convergence` fits it by weighted nonlinear least squares
(:func:`scipy.optimize.least_squares`) to the mean tensor of each size over its seeds, weighted by
the standard error of that mean (seed-to-seed sample std / sqrt(seeds)); a size run with one seed
takes its std from the scatter model ``std_ij(N) = s_ij (N_ref / N)^(1/2)`` (the scatter of a random
RVE of fixed physical size falls as N^-1/2), whose ``s_ij`` is the pooled variance of the sizes with
two or more seeds. The parameter covariance is ``(J^T W J)^-1``, scaled by ``max(1, chi^2 / dof)``
when there are more data than parameters (residuals beyond the seed noise mean a model error, and
widen the band).

With 2 or 3 seeds per size a size's own sample std is a poor weight (it has 1 or 2 degrees of
freedom): on synthetic studies of 4 sizes x 2 seeds the reported sigma of ``Cinf`` is 1.0-2.1 x too
small and 6 % of the limits fall beyond 3 sigma; ``fit_convergence(..., weights="scatter model")``
weights every size by the pooled scatter model instead (0.9-1.3 x, 1-2 %), at the price of trusting
its N^-1/2 law. The study uses the pooled scatter model (:data:`STUDY_WEIGHTS`): a study has 2-4
seeds per size, and the chi^2 / dof scaling widens the band when the law does not hold.

:func:`study_extrapolation` is the ``"extrapolation"`` block of ``study.json`` (the study's
settings at its tightest tolerance): the limits with their 1-sigma, the limit's error against the
FFT tensor, the packing size and time to reach 5 %, 3 % and 1 %, and the curve ``study.png`` draws;
:func:`table_lines` and :func:`draw` present it. Here, not in :mod:`toolkit.pipeline.study`, so the
study stays what it ran and this module what it infers.

Units: tensor entries in Pa (2D, per unit thickness, the case's plane interpretation; Voigt xx, yy,
xy with engineering shear); times in s (wall clock); errors dimensionless (0.01 = 1 %).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from toolkit.pipeline.outputs import tensor_error

__all__ = [
    "ENTRIES",
    "MODEL",
    "P_BOUNDS",
    "TARGETS",
    "N_MAX",
    "STUDY_WEIGHTS",
    "ConvergenceFit",
    "fit_convergence",
    "size_data",
    "fit_time",
    "particles_to_reach",
    "study_extrapolation",
    "table_lines",
    "draw",
]

#: the fitted entries of the 3 x 3 Voigt tensor: (name, row, column)
ENTRIES = (("C11", 0, 0), ("C22", 1, 1), ("C33", 2, 2), ("C12", 0, 1), ("C13", 0, 2), ("C23", 1, 2))

MODEL = "C_ij(N) = Cinf_ij + a_ij * h**p, h = sqrt(N_ref / N), one p for all entries"

#: the weights of the study's fit (see the module notes): the pooled scatter model
STUDY_WEIGHTS = "scatter model"

#: physically sane range of the convergence order p (p = 1: error ~ N^-1/2, the disk diameter)
P_BOUNDS = (0.25, 3.0)

#: p when fewer than 3 sizes leave it unfittable: the first-order interface error of disks of size h
P_ASSUMED = 1.0

#: target errors of C against the FFT tensor (relative Frobenius norm)
TARGETS = (0.05, 0.03, 0.01)

#: the largest packing size the targets are solved for (disks)
N_MAX = 1e10

#: draws from the parameter covariance for the limit's error and the curve's band; the Generator's seed
SAMPLES, SAMPLE_SEED = 4000, 20261218

#: the standard error of a mean is kept above this fraction of the tensor's largest entry (a zero
#: seed-to-seed std, e.g. an entry that is 0 by symmetry, must not give an infinite weight)
_SE_FLOOR = 1e-12

_OFF_DIAGONAL = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])  # each off-diagonal entry twice in ||C||_F


def _vec(C) -> np.ndarray:
    """(..., 3, 3) -> (..., 6) in :data:`ENTRIES` order."""
    C = np.asarray(C, float)
    return np.stack([C[..., i, j] for _, i, j in ENTRIES], axis=-1)


def _mat(v) -> np.ndarray:
    """(6,) in :data:`ENTRIES` order -> symmetric (3, 3)."""
    out = np.zeros((3, 3))
    for (_, i, j), x in zip(ENTRIES, np.asarray(v, float), strict=True):
        out[i, j] = out[j, i] = x
    return out


def _num(x) -> float | None:
    """A finite float, else None (JSON null)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# -- the convergence fit -------------------------------------------------------------------------


@dataclass(frozen=True)
class ConvergenceFit:
    """The fitted curves ``C_ij(N) = Cinf_ij + a_ij h**p``, ``h = sqrt(n_ref / N)``.

    Attributes
    ----------
    particles : (n,) ndarray
        Requested packing sizes fitted (disks), increasing.
    seeds : (n,) ndarray of int
        Runs per size.
    n_ref : float
        Largest fitted size (disks); the scale of ``h`` and of the scatter model.
    params : (13,) or (12,) ndarray
        ``Cinf`` (6, Pa), ``a`` (6, Pa) in :data:`ENTRIES` order, then ``p`` when it was fitted.
    p : float
        Convergence order (fitted or :data:`P_ASSUMED`).
    cov : (len(params), len(params)) ndarray or None
        Parameter covariance (Pa^2, Pa for the cross terms with p); None when nothing estimates it
        (no seed noise and no residual degrees of freedom).
    order : str
        ``"fitted"``, ``"assumed"`` (fewer than 3 sizes), ``"lower bound"`` or ``"upper bound"``
        (fitted, but on a bound of :data:`P_BOUNDS`).
    noise : str
        Where the weights came from: ``"seeds"`` (every size has >= 2 seeds), ``"seeds + scatter
        model"`` (sizes with one seed use the scatter model), ``"scatter model"`` (every size, with
        ``weights="scatter model"``) or ``"residuals only"`` (no size has 2 seeds: unit weights, the
        covariance scaled by the residuals).
    uncertainty : str
        How ``cov`` was scaled, in words.
    scatter : (6,) ndarray or None
        ``s_ij`` of the scatter model ``std_ij(N) = s_ij sqrt(n_ref / N)`` of a single run (Pa);
        None without seed noise.
    se : (n, 6) ndarray
        Standard error of each size's mean used as the weight (Pa; 1 in units of the largest mean
        entry with ``"residuals only"``).
    residuals : (n, 6) ndarray
        Mean minus fitted curve at each size (Pa).
    chi2 : float
        Sum of the squared weighted residuals.
    dof : int
        Data (6 per size) minus parameters.
    """

    particles: np.ndarray
    seeds: np.ndarray
    n_ref: float
    params: np.ndarray
    p: float
    cov: np.ndarray | None
    order: str
    noise: str
    uncertainty: str
    scatter: np.ndarray | None
    se: np.ndarray
    residuals: np.ndarray
    chi2: float
    dof: int

    @property
    def cinf(self) -> np.ndarray:
        """(3, 3) limit tensor (Pa)."""
        return _mat(self.params[:6])

    @property
    def a(self) -> np.ndarray:
        """(3, 3) amplitudes: ``C(n_ref) - Cinf`` (Pa)."""
        return _mat(self.params[6:12])

    @property
    def p_fitted(self) -> bool:
        return len(self.params) == 13

    def sigma_params(self) -> np.ndarray | None:
        """1-sigma of :attr:`params` (same units), or None."""
        return None if self.cov is None else np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    def sigma_p(self) -> float | None:
        """1-sigma of p; None when p was assumed or no covariance exists."""
        s = self.sigma_params()
        return float(s[12]) if s is not None and self.p_fitted else None

    def _h(self, particles) -> np.ndarray:
        return np.sqrt(self.n_ref / np.asarray(particles, float))

    def entries(self, particles, params=None) -> np.ndarray:
        """The fitted entries at ``particles`` (Pa, :data:`ENTRIES` order).

        ``particles`` a number or (g,) array -> (6,) or (g, 6); with ``params`` of shape (d, 12 or 13)
        (e.g. :meth:`draws`) and (g,) ``particles`` -> (d, g, 6).
        """
        h = self._h(particles)
        params = self.params if params is None else np.asarray(params, float)
        if params.ndim == 1:
            p = params[12] if len(params) == 13 else self.p
            return params[:6] + params[6:12] * h[..., None] ** p
        p = params[:, 12] if params.shape[1] == 13 else np.full(len(params), self.p)
        hp = h[None, :, None] ** p[:, None, None]
        return params[:, None, :6] + params[:, None, 6:12] * hp

    def _gradient(self, particles: float) -> np.ndarray:
        """d entries / d params at one size: (len(params), 6)."""
        h = float(self._h(particles))
        hp = h**self.p
        g = np.zeros((len(self.params), 6))
        g[np.arange(6), np.arange(6)] = 1.0
        g[6 + np.arange(6), np.arange(6)] = hp
        if self.p_fitted:
            g[12] = self.params[6:12] * hp * math.log(h)
        return g

    def sigma_fit(self, particles: float) -> np.ndarray | None:
        """(3, 3) delta-method 1-sigma of the fitted curve at ``particles`` (Pa), or None."""
        if self.cov is None:
            return None
        g = self._gradient(particles)
        var = np.einsum("ak,ab,bk->k", g, self.cov, g)
        return _mat(np.sqrt(np.clip(var, 0.0, None)))

    def scatter_at(self, particles: float) -> np.ndarray | None:
        """(3, 3) seed-to-seed std of a single run at ``particles`` (Pa) by the scatter model, or None."""
        if self.scatter is None:
            return None
        return _mat(self.scatter * math.sqrt(self.n_ref / float(particles)))

    def predict_parts(self, particles: float) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """``(C, sigma_fit, scatter)`` at ``particles``: the curve and its two 1-sigma parts (3, 3, Pa)."""
        return _mat(self.entries(float(particles))), self.sigma_fit(particles), self.scatter_at(particles)

    def predict(self, particles: float) -> tuple[np.ndarray, np.ndarray | None]:
        """What a single run at ``particles`` should measure: ``(C, sigma_total)``, (3, 3), Pa.

        ``sigma_total**2 = sigma_fit**2 + scatter**2``: the curve's uncertainty plus the seed
        scatter of one run at that size. With ``noise == "residuals only"`` the scatter is not
        modelled and ``sigma_total`` is ``sigma_fit`` (whose scale then comes from the residuals);
        None when neither exists.
        """
        C, fit, scatter = self.predict_parts(particles)
        parts = [s for s in (fit, scatter) if s is not None]
        if not parts:
            return C, None
        return C, np.sqrt(sum(s**2 for s in parts))

    def draws(self, n: int = SAMPLES, seed: int = SAMPLE_SEED) -> np.ndarray | None:
        """``n`` parameter vectors drawn from N(params, cov), p clipped to :data:`P_BOUNDS`; or None."""
        if self.cov is None:
            return None
        rng = np.random.default_rng(seed)
        w, V = np.linalg.eigh((self.cov + self.cov.T) / 2)
        L = V * np.sqrt(np.clip(w, 0.0, None))
        out = self.params + rng.standard_normal((n, len(self.params))) @ L.T
        if self.p_fitted:
            out[:, 12] = np.clip(out[:, 12], *P_BOUNDS)
        return out


def size_data(settings: Sequence[dict], runs: Sequence[dict]) -> tuple[float | None, list[dict]]:
    """The study's settings at its tightest tolerance, with their runs' tensors.

    Parameters
    ----------
    settings, runs : sequence of dict
        ``study.json``'s ``"settings"`` and ``"runs"``.

    Returns
    -------
    tol : float or None
        The tightest tolerance (None without settings).
    sizes : list of dict
        Increasing ``particles``: ``{"particles", "C_runs" ((m, 3, 3) ndarray, Pa), "time_cold" (s)}``.
    """
    if not settings:
        return None, []
    tol = min(float(s["tol"]) for s in settings)
    out = []
    for s in sorted((s for s in settings if float(s["tol"]) == tol), key=lambda s: s["particles"]):
        Cs = [r["C"] for r in runs if r["particles"] == s["particles"] and float(r["tol"]) == tol]
        out.append(
            {
                "particles": int(s["particles"]),
                "C_runs": np.asarray(Cs if Cs else [s["C"]], float).reshape(-1, 3, 3),
                "time_cold": float(s["time_cold"]),
            }
        )
    return tol, out


def fit_convergence(
    particles: Sequence[int],
    C_runs: Sequence,
    *,
    p_bounds: tuple[float, float] = P_BOUNDS,
    weights: str = "seeds",
) -> tuple[ConvergenceFit | None, str | None]:
    """Fit ``C_ij(N) = Cinf_ij + a_ij h**p`` to the runs of each packing size.

    Parameters
    ----------
    particles : (n,) sequence of int
        Requested packing size of each group of runs (disks), all distinct.
    C_runs : sequence of (m_k, 3, 3) array_like
        The tensors of the ``m_k >= 1`` runs (seeds) of each size, Pa.
    p_bounds : (float, float)
        Range of the fitted order p.
    weights : {"seeds", "scatter model"}
        Standard error of a size's mean with >= 2 seeds: ``"seeds"``, its own seed-to-seed sample
        std / sqrt(seeds); ``"scatter model"``, the pooled scatter model's std at that size /
        sqrt(seeds) for every size (steadier with 2 or 3 seeds, but it trusts the N^-1/2 law).
        Sizes with one seed use the scatter model either way.

    Returns
    -------
    fit : ConvergenceFit or None
        None with fewer than 2 sizes (nothing to extrapolate).
    reason : str or None
        Why there is no fit, else None.

    Notes
    -----
    With fewer than 3 sizes p is fixed at :data:`P_ASSUMED` (``order == "assumed"``); with 2 sizes the
    12 remaining parameters interpolate the 12 means exactly (dof 0) and the uncertainty is the seed
    noise only. The fit runs in units of the largest mean entry (well scaled), from the best p of a
    grid with ``Cinf`` and ``a`` solved linearly for each p.
    """
    # long: the residual and its Jacobian are closures over the scaled data of this one fit, read
    # top to bottom with it (checks, weights, start, least squares, covariance, order on a bound)
    from scipy.optimize import least_squares

    N = np.asarray(particles, float)
    groups = [np.asarray(c, float).reshape(-1, 3, 3) for c in C_runs]
    if len(groups) != len(N):
        raise ValueError(f"fit_convergence: {len(N)} sizes but {len(groups)} groups of runs")
    if len(set(N.tolist())) != len(N):
        raise ValueError(f"fit_convergence: particles={N.astype(int).tolist()} repeats a size")
    if len(N) < 2:
        where = f" ({int(N[0])} disks)" if len(N) else ""
        return None, (
            f"one packing size{where} at the tightest tolerance: no trend to extrapolate "
            "(give at least 2 sizes, 3 to fit the order p)"
        )
    order_ = np.argsort(N)
    N, groups = N[order_], [groups[k] for k in order_]
    seeds = np.array([len(g) for g in groups])
    Y = np.array([_vec(g.mean(axis=0)) for g in groups])  # (n, 6) means, Pa
    n_ref = float(N[-1])
    S = float(np.max(np.abs(Y)))
    if not S > 0:
        return None, "every mean tensor entry is 0: nothing to fit"

    if weights not in ("seeds", "scatter model"):
        raise ValueError(f"fit_convergence: weights={weights!r} must be 'seeds' or 'scatter model'")
    se, scatter, noise = _standard_errors(N, groups, n_ref, S, pooled=weights == "scatter model")
    fit_p = len(N) >= 3
    h = np.sqrt(n_ref / N)
    y, w = Y / S, 1.0 / (se / S)  # scaled means and weights

    def unpack(x):
        return x[:6], x[6:12], (x[12] if fit_p else P_ASSUMED)

    def fun(x):
        c, a, p = unpack(x)
        return ((y - c - a * h[:, None] ** p) * w).ravel()

    def jac(x):
        c, a, p = unpack(x)
        hp = h[:, None] ** p * np.ones((1, 6))
        J = np.zeros((len(N), 6, len(x)))
        J[:, np.arange(6), np.arange(6)] = -1.0
        J[:, np.arange(6), 6 + np.arange(6)] = -hp
        if fit_p:
            J[:, :, 12] = -a * hp * np.log(h)[:, None]
        return (J * w[:, :, None]).reshape(len(N) * 6, len(x))

    x0 = _start(h, y, w, p_bounds if fit_p else None)
    tight = {"ftol": 1e-15, "xtol": 1e-15, "gtol": 1e-15, "max_nfev": 2000}
    if fit_p:
        x0[12] = min(max(x0[12], p_bounds[0]), p_bounds[1])
        bounds = ([-np.inf] * 12 + [p_bounds[0]], [np.inf] * 12 + [p_bounds[1]])
        res = least_squares(fun, x0, jac=jac, bounds=bounds, method="trf", x_scale="jac", **tight)
    else:
        res = least_squares(fun, x0, jac=jac, method="lm", **tight)
    x = res.x
    chi2 = float(np.sum(res.fun**2))
    dof = 6 * len(N) - len(x)
    J = jac(x)
    cov, uncertainty = _covariance(J, chi2, dof, noise)
    units = np.concatenate([np.full(12, S), [1.0]])[: len(x)]
    params = x * units
    if cov is not None:
        cov = cov * np.outer(units, units)
    p = float(x[12]) if fit_p else P_ASSUMED
    order = "assumed"
    if fit_p:
        span = p_bounds[1] - p_bounds[0]
        order = (
            "lower bound"
            if p - p_bounds[0] < 1e-6 * span
            else "upper bound"
            if p_bounds[1] - p < 1e-6 * span
            else "fitted"
        )
    c, a, _ = unpack(params)
    residuals = Y - c - a * h[:, None] ** p
    fit = ConvergenceFit(
        particles=N,
        seeds=seeds,
        n_ref=n_ref,
        params=params,
        p=p,
        cov=cov,
        order=order,
        noise=noise,
        uncertainty=uncertainty,
        scatter=scatter,
        se=se,
        residuals=residuals,
        chi2=chi2,
        dof=int(dof),
    )
    return fit, None


def _standard_errors(N, groups, n_ref: float, S: float, *, pooled: bool = False):
    """Standard error of each size's mean (n, 6, Pa), the scatter model's s (6,) or None, the noise source.

    Sizes with >= 2 seeds: sample std / sqrt(seeds). Sizes with one seed: the scatter model
    ``s sqrt(n_ref / N)``, ``s**2`` the pooled variance ``sum (m-1) var N / n_ref / sum (m-1)`` of the
    sizes with >= 2 seeds (the maximum-likelihood s of that model). ``pooled``: the scatter model for
    every size. Without any size of >= 2 seeds: ones (in units of ``S``, the residuals set the scale).
    """
    seeds = np.array([len(g) for g in groups])
    multi = seeds >= 2
    if not multi.any():
        return np.full((len(N), 6), S), None, "residuals only"
    var = np.array([_vec(g.var(axis=0, ddof=1)) if len(g) >= 2 else np.zeros(6) for g in groups])
    dof = (seeds - 1)[multi]
    scatter = np.sqrt(np.sum(dof[:, None] * var[multi] * (N[multi] / n_ref)[:, None], axis=0) / dof.sum())
    modelled = scatter[None, :] * np.sqrt(n_ref / N)[:, None]
    std = modelled if pooled else np.where(multi[:, None], np.sqrt(var), modelled)
    se = np.maximum(std / np.sqrt(seeds)[:, None], _SE_FLOOR * S)
    noise = "scatter model" if pooled else "seeds" if multi.all() else "seeds + scatter model"
    return se, scatter, noise


def _start(h, y, w, p_bounds) -> np.ndarray:
    """Starting point: for each p of a grid (or the assumed p), Cinf and a by weighted linear least
    squares (the 2 x 2 normal equations of each entry); the p of the smallest chi^2 with its Cinf, a."""
    grid = np.linspace(*p_bounds, 56) if p_bounds is not None else np.array([P_ASSUMED])
    x = h[None, :, None] ** grid[:, None, None]  # (grid, n, 1)
    W = (w**2)[None]  # (1, n, 6)
    s0, s1, s2 = (np.sum(W * x**k, axis=1) for k in (0, 1, 2))  # (grid, 6)
    sy, sxy = np.sum(W * y, axis=1), np.sum(W * x * y, axis=1)
    det = s0 * s2 - s1**2
    a = (s0 * sxy - s1 * sy) / det
    c = (s2 * sy - s1 * sxy) / det
    chi2 = np.sum(W * (y[None] - c[:, None] - a[:, None] * x) ** 2, axis=(1, 2))
    k = int(np.argmin(chi2))
    return np.concatenate([c[k], a[k]] + ([[grid[k]]] if p_bounds is not None else []))


def _covariance(J: np.ndarray, chi2: float, dof: int, noise: str) -> tuple[np.ndarray | None, str]:
    """``(J^T W J)^-1`` (J already weighted), scaled as the noise source allows; and how, in words."""
    JTJ = J.T @ J
    if np.linalg.cond(JTJ) < 1e14:
        cov = np.linalg.inv(JTJ)
        inverse = "(J^T W J)^-1"
    else:  # a direction the data do not see (e.g. p with every a_ij = 0): its variance is unbounded
        cov = np.linalg.pinv(JTJ)
        inverse = "pseudo-inverse of J^T W J (singular: the data leave a parameter undetermined)"
    if noise == "residuals only":
        if dof <= 0:
            return None, "none: no seed noise and no residual degrees of freedom (as many parameters as data)"
        return cov * chi2 / dof, f"{inverse} with unit weights, scaled by chi^2/dof = {chi2 / dof:.3g}"
    if dof <= 0:
        return cov, f"{inverse}: the seed noise only (dof = 0, the model's own error is not seen)"
    scale = max(1.0, chi2 / dof)
    return cov * scale, f"{inverse} scaled by max(1, chi^2/dof) = {scale:.3g} (chi^2/dof = {chi2 / dof:.3g})"


# -- time, error, targets --------------------------------------------------------------------------


def fit_time(particles: Sequence[int], seconds: Sequence[float]) -> dict | None:
    """``T(N) = c N**q`` by least squares in log-log; None with fewer than 2 sizes of positive time.

    Parameters
    ----------
    particles : sequence of int
        Requested packing sizes (disks).
    seconds : sequence of float
        Mean wall time of a run at each size (s).

    Returns
    -------
    dict or None
        ``"c"`` (s), ``"q"``, ``"rms_log"`` (rms of the natural-log residuals), ``"sizes"``.
    """
    N = np.asarray(particles, float)
    T = np.asarray(seconds, float)
    keep = T > 0
    if len(set(N[keep].tolist())) < 2:
        return None
    x, y = np.log(N[keep]), np.log(T[keep])
    q, logc = np.polyfit(x, y, 1)
    rms = float(np.sqrt(np.mean((y - (logc + q * x)) ** 2)))
    return {"c": float(math.exp(logc)), "q": float(q), "rms_log": rms, "sizes": N[keep].astype(int).tolist()}


def _error_of_entries(v, C_ref) -> np.ndarray:
    """e of (..., 6) entry vectors (off-diagonals counted twice, as in the full tensor's norm)."""
    d = np.asarray(v, float) - _vec(C_ref)
    return np.sqrt(np.sum(_OFF_DIAGONAL * d**2, axis=-1)) / np.linalg.norm(C_ref)


def particles_to_reach(fit: ConvergenceFit, C_ref, target: float, *, n_max: float = N_MAX) -> float | None:
    """The smallest N in [smallest fitted size, ``n_max``] where the curve's e(N) falls to ``target``.

    Solved in log N (:func:`scipy.optimize.brentq`) on the first bracket of a 400-point log grid
    where ``e(N) - target`` changes sign; the smallest fitted size when e is already at or below the
    target there; None when e stays above it up to ``n_max``.
    """
    from scipy.optimize import brentq

    def f(logn: float) -> float:
        return float(_error_of_entries(fit.entries(math.exp(logn)), C_ref)) - target

    grid = np.linspace(math.log(fit.particles[0]), math.log(n_max), 400)
    values = np.array([f(x) for x in grid])
    if values[0] <= 0:
        return float(fit.particles[0])
    below = np.nonzero(values <= 0)[0]
    if not len(below):
        return None
    k = below[0]
    return float(math.exp(brentq(f, grid[k - 1], grid[k], xtol=1e-12, rtol=1e-12)))


def _limit_error(fit: ConvergenceFit, C_ref) -> dict:
    """e_inf with its 1-sigma from draws of the parameters (e is a norm: a delta method fails near 0)."""
    value = float(_error_of_entries(fit.params[:6], C_ref))
    draws = fit.draws()
    sigma = None if draws is None else float(np.std(_error_of_entries(draws[:, :6], C_ref), ddof=1))
    return {
        "value": value,
        "sigma": _num(sigma),
        "method": (
            f"std of e over {SAMPLES} draws of the parameters from N(fit, covariance), "
            f"numpy default_rng({SAMPLE_SEED}), p clipped to {list(P_BOUNDS)}"
            if draws is not None
            else "no covariance: no sigma"
        ),
    }


def _target(
    target: float, fit: ConvergenceFit, C_ref, measured: list[tuple[int, float, float]], e_inf: dict, time
) -> dict:
    """One target's entry: where the data or the curve reach it, its time, or why it is not reachable."""
    for n, t, e in measured:  # smallest measured size at or below the target: nothing to extrapolate
        if e <= target:
            return {
                "particles": int(n),
                "seconds": _num(t),
                "reachable": True,
                "note": f"measured: {n} disks already at {100 * e:.2f} % ({t:.1f} s per run)",
            }
    value, sigma = e_inf["value"], e_inf["sigma"]
    limit = f"{100 * value:.2f} +- {100 * sigma:.2f} %" if sigma is not None else f"{100 * value:.2f} %"
    if value >= target:
        if sigma is not None and value - sigma < target:  # the limit's 1-sigma band spans the target
            return {
                "particles": None,
                "seconds": None,
                "reachable": None,
                "note": (
                    f"undetermined: the DEM converges to {limit} from the FFT tensor, a band that "
                    "spans the target (larger sizes narrow it)"
                ),
            }
        return {
            "particles": None,
            "seconds": None,
            "reachable": False,
            "note": f"not reachable: the DEM converges to {limit} from the FFT tensor",
        }
    n = particles_to_reach(fit, C_ref, target)
    if n is None:
        return {
            "particles": None,
            "seconds": None,
            "reachable": False,
            "note": f"not reachable below {N_MAX:.0e} disks (the limit is {limit}; p = {fit.p:.2f})",
        }
    if sigma is not None and value + sigma >= target:  # the central curve gets there, its limit may not
        return {
            "particles": None,
            "seconds": None,
            "reachable": False,
            "note": (
                f"not reachable within 1 sigma: the DEM converges to {limit} from the FFT tensor "
                f"(the central curve alone would cross it at {n:.3g} disks)"
            ),
        }
    seconds = time["c"] * n ** time["q"] if time is not None else None
    return {
        "particles": _num(n),
        "seconds": _num(seconds),
        "reachable": True,
        "note": f"the fitted curve reaches it at {n:.3g} disks (limit {limit})",
    }


def _curve(fit: ConvergenceFit, C_ref, time, targets: dict) -> dict:
    """e(N) and its 16-84 % band on a log grid from the smallest size to beyond the last target found."""
    found = [t["particles"] for t in targets.values() if t["particles"] is not None]
    n_hi = min(N_MAX, max([100 * fit.n_ref] + [2 * n for n in found]))
    N = np.geomspace(fit.particles[0], n_hi, 60)
    e = _error_of_entries(fit.entries(N), C_ref)
    draws = fit.draws()
    lo = hi = None
    if draws is not None:
        band = _error_of_entries(fit.entries(N, draws), C_ref)  # (draws, grid)
        lo, hi = (np.percentile(band, q, axis=0).tolist() for q in (15.87, 84.13))
    return {
        "particles": N.tolist(),
        "seconds": (time["c"] * N ** time["q"]).tolist() if time is not None else None,
        "error": e.tolist(),
        "error_lo": lo,
        "error_hi": hi,
    }


# -- the study.json block --------------------------------------------------------------------------


def study_extrapolation(
    settings: Sequence[dict], runs: Sequence[dict], *, C_fft=None, ranks: int | None = None
) -> dict:
    """The ``"extrapolation"`` block of ``study.json`` (JSON-ready: no NaN, None where no value exists).

    Parameters
    ----------
    settings, runs : sequence of dict
        ``study.json``'s ``"settings"`` and ``"runs"``; the settings at the tightest tolerance are fitted.
    C_fft : (3, 3) array_like, optional
        FFT reference tensor of the image (Pa); without it no errors and no targets.
    ranks : int, optional
        MPI ranks the study ran on (the time model holds for that many).

    Returns
    -------
    dict
        JSON-ready; every key is always present (None where it has no value):

        - ``model`` (the formula), ``reason`` (why there is no fit, else None), ``tol`` (the
          tightest tolerance, whose settings are fitted), ``sizes`` (disks), ``seeds`` (runs per
          size), ``n_ref`` (the largest size);
        - ``order``: {p, sigma, status (fitted / assumed / lower bound / upper bound), bounds};
        - ``noise`` (see :class:`ConvergenceFit`), ``uncertainty`` (how the covariance was
          scaled), ``chi2``, ``dof``; ``scatter``: {model, s (Pa per entry)} or None;
        - ``entries``: per entry {limit, sigma, a, a_sigma (Pa), fft (Pa), limit_vs_fft,
          residuals: [{particles, Pa, sigmas}]}; ``limit_vs_fft`` says what that is relative to;
        - ``e_inf``: {value, sigma, method}, the limit's error against the FFT tensor;
        - ``time``: {model, c (s), q, rms_log, sizes, ranks}, ``T(N) = c N**q`` per run;
        - ``targets``: {"0.05": {particles, seconds, reachable, note}, "0.03": ..., "0.01": ...}:
          reachable when a measured size already is at or below the target, or when the limit plus
          its 1-sigma is below it (then particles is where the fitted curve first falls to it, and
          seconds the time model's there); reachable None (undetermined) when the limit is above
          the target but its 1-sigma band spans it; else False; particles and seconds are None
          unless reachable, and the note says why;
        - ``curve``: {particles, seconds, error, error_lo, error_hi}, what ``study.png`` draws.
    """
    # long: the docstring is the schema of the JSON block (36 lines); the body fills it in order
    tol, sizes = size_data(settings, runs)
    particles = [s["particles"] for s in sizes]
    C_ref = None if C_fft is None else np.asarray(C_fft, float)
    out = {
        "model": MODEL,
        "reason": None,
        "tol": tol,
        "sizes": particles,
        "seeds": [len(s["C_runs"]) for s in sizes],
        "n_ref": None,
        "order": None,
        "noise": None,
        "uncertainty": None,
        "chi2": None,
        "dof": None,
        "scatter": None,
        "entries": None,
        "limit_vs_fft": "(limit - fft) / ||C_fft||_F (Frobenius norm of the 3 x 3 tensor)",
        "e_inf": None,
        "time": None,
        "targets": None,
        "curve": None,
    }
    time = fit_time(particles, [s["time_cold"] for s in sizes])
    if time is not None:
        time = {"model": "T(N) = c * N**q (s, mean time_cold per run)", **time, "ranks": ranks}
    out["time"] = time
    fit, reason = fit_convergence(particles, [s["C_runs"] for s in sizes], weights=STUDY_WEIGHTS)
    if fit is None:
        out["reason"] = reason
        return out
    sig = fit.sigma_params()
    out.update(
        n_ref=int(fit.n_ref),
        order={"p": fit.p, "sigma": _num(fit.sigma_p()), "status": fit.order, "bounds": list(P_BOUNDS)},
        noise=fit.noise,
        uncertainty=fit.uncertainty,
        chi2=_num(fit.chi2),
        dof=fit.dof,
        scatter=None
        if fit.scatter is None
        else {
            "model": "std_ij(N) = s_ij * (N_ref / N)**0.5 (one run)",
            "s": {name: float(v) for (name, _, _), v in zip(ENTRIES, fit.scatter, strict=True)},
        },
    )
    norm = float(np.linalg.norm(C_ref)) if C_ref is not None else None
    entries = {}
    unit = fit.noise == "residuals only"  # unit weights: a residual in sigmas means nothing
    for k, (name, i, j) in enumerate(ENTRIES):
        limit = float(fit.params[k])
        entries[name] = {
            "limit": limit,
            "sigma": None if sig is None else _num(sig[k]),
            "a": float(fit.params[6 + k]),
            "a_sigma": None if sig is None else _num(sig[6 + k]),
            "fft": None if C_ref is None else float(C_ref[i, j]),
            "limit_vs_fft": None if not norm else (limit - float(C_ref[i, j])) / norm,
            "residuals": [
                {
                    "particles": int(n),
                    "Pa": float(fit.residuals[m, k]),
                    "sigmas": None if unit else _num(fit.residuals[m, k] / fit.se[m, k]),
                }
                for m, n in enumerate(fit.particles)
            ],
        }
    out["entries"] = entries
    if not norm:
        return out
    out["e_inf"] = _limit_error(fit, C_ref)
    measured = [
        (s["particles"], s["time_cold"], tensor_error(s["C_runs"].mean(axis=0), C_ref)["C"])
        for s in sizes
    ]
    out["targets"] = {f"{t:g}": _target(t, fit, C_ref, measured, out["e_inf"], time) for t in TARGETS}
    out["curve"] = _curve(fit, C_ref, time, out["targets"])
    return out


# -- presenting it -------------------------------------------------------------------------------


def _gpa(x: float | None, width: int = 9) -> str:
    return f"{'n/a':>{width}}" if x is None else f"{x / 1e9:{width}.3f}"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "time unknown"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.0f} days"


def table_lines(ex: dict | None) -> list[str]:
    """The terminal table's block of the extrapolation (GPa, %), from the ``study.json`` block."""
    if not ex:
        return []
    if ex["reason"] is not None:
        return [f"N -> infinity: no extrapolation ({ex['reason']})"]
    order = ex["order"]
    p = f"{order['p']:.2f}" + (f" +- {order['sigma']:.2f}" if order["sigma"] is not None else "")
    status = {"assumed": "assumed: fewer than 3 sizes"}.get(order["status"], order["status"])
    sizes = ", ".join(str(n) for n in ex["sizes"])
    lines = [
        f"N -> infinity: C(N) = Cinf + a (N_ref/N)^(p/2), N_ref {ex['n_ref']}; fitted to {sizes} disks "
        f"at tol {ex['tol']:.2g}; weights: {ex['noise']}",
        f"  order p = {p} ({status})",
        f"  {'entry':<6}{'Cinf':>9} {'+-':>8} {'FFT':>9} {'vs FFT':>8}   (GPa; (Cinf - FFT) / ||C_fft||)",
    ]
    for name, e in ex["entries"].items():
        lines.append(
            f"  {name:<6}{_gpa(e['limit'])} {_gpa(e['sigma'], 8)} {_gpa(e['fft'])} "
            + (f"{100 * e['limit_vs_fft']:+7.2f}%" if e["limit_vs_fft"] is not None else f"{'n/a':>8}")
        )
    if ex["e_inf"] is not None:
        e = ex["e_inf"]
        sigma = f" +- {100 * e['sigma']:.2f}" if e["sigma"] is not None else ""
        lines.append(f"  error of C against the FFT tensor as N -> infinity: {100 * e['value']:.2f}{sigma} %")
    time = ex["time"]
    ranks = f" on {time['ranks']} rank(s)" if time is not None and time.get("ranks") else ""
    if time is not None:
        lines.append(f"  time per run T(N) = {time['c']:.3g} s * N^{time['q']:.2f}{ranks} (this machine)")
    for key, t in (ex["targets"] or {}).items():
        head = f"  to reach {100 * float(key):g} %: "
        if t["particles"] is None or t["note"].startswith("measured"):
            lines.append(head + t["note"])
        else:
            when = f", ~{_duration(t['seconds'])} per run{ranks}" if t["seconds"] is not None else ""
            lines.append(head + f"~{t['particles']:.3g} disks{when}")
    return lines


def draw(ax, ex: dict | None) -> bool:
    """Draw the extrapolated e(N) against the modelled T(N) on ``study.png``'s axes (False: nothing to draw).

    A solid line with its 16-84 % band, a dashed line at e_inf and light dotted lines at the targets.
    """
    if not ex or ex.get("curve") is None or ex["curve"]["seconds"] is None:
        return False
    c = ex["curve"]
    t = np.asarray(c["seconds"])
    ax.plot(t, c["error"], "-", color="C3", lw=1.5, label=f"extrapolated vs FFT (p = {ex['order']['p']:.2f})")
    if c["error_lo"] is not None:
        lo = np.maximum(np.asarray(c["error_lo"]), 1e-6)  # a log axis: keep the band above zero
        ax.fill_between(t, lo, c["error_hi"], color="C3", alpha=0.15, lw=0, label="1-sigma band")
    e = ex["e_inf"]
    if e["value"] > 0:
        sigma = f" +- {100 * e['sigma']:.2f}" if e["sigma"] is not None else ""
        ax.axhline(e["value"], color="C3", ls="--", lw=1, label=f"N -> inf: {100 * e['value']:.2f}{sigma} %")
    for key in ex["targets"]:
        ax.axhline(float(key), color="0.6", ls=":", lw=0.8)
        ax.annotate(
            f"{100 * float(key):g} %",
            (1.0, float(key)),
            xycoords=("axes fraction", "data"),
            xytext=(-2, 2),
            textcoords="offset points",
            ha="right",
            fontsize=7,
            color="0.4",
        )
    return True
