"""The single-phase response curve of one packing's network: measured points and their interpolant.

Give every bond of a packing the same coefficients ``Kr``, ``Ks = ks Kr``, ``Kb = kb Kr r_mean^2``
(``kb`` fixed, ``r_mean`` this packing's mean radius). The static system K w = f is then
homogeneous of degree one in Kr: the fluctuation w does not depend on Kr and the stiffness is
``C = Kr C1(ks)`` exactly, so the network's response is one curve ``C1(ks)`` per packing. This
module measures points of that curve with :class:`toolkit.dem.solver.StaticSolver` (one
factorisation per point, three solves) and interpolates between them. Its own module because the
curve is the one object every phase and interface of a calibration reads
(:mod:`toolkit.calibration.fit` decides where to measure).

Exact derivative
----------------
For the minimising states q_i (total bond motions of the unit strains e_i, affine plus
fluctuation), ``C_ij = sum_b q_ib^T K_b q_jb / A``: the stress of case j dotted into the affine
motion of case i, the fluctuation part dropping out because K w_j = f_j holds at equilibrium.
Differentiating in ``ks`` with q_i varying, the terms of dq are again zero by equilibrium, so

    dC_ij / dks = sum_b (g_b . q_ib) (g_b . q_jb) Kr / A,

g_b the shear vector of bond b (:func:`toolkit.dem.network.bond_stiffness_matrices` with only
Ks = 1: the Ks part of each bond block per unit Ks). Every measured point thus carries the value
and the slope of the curve at the cost of the solve alone.

Interpolant
-----------
``log(k1)`` and ``log(mu1)`` (the isotropic reading of C1, :func:`toolkit.elastic.isotropic_projection`,
the same as the former table's) are piecewise cubic Hermite in ``log ks`` through the measured
values and exact slopes (scipy ``CubicHermiteSpline``): fourth-order accurate in the spacing, so a
few points over the grid serve any phase; no extrapolation beyond the measured ends.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from toolkit import elastic
from toolkit.calibration.coefficients import BondStiffness, Coefficients
from toolkit.mpi import reduce

__all__ = ["ResponsePoint", "ResponseCurve", "measure_point", "single_phase_coefficients"]


@dataclass(frozen=True)
class ResponsePoint:
    """One measured point of the curve: a static solve of the single-phase network.

    Attributes
    ----------
    ks : float
        Ks / Kr of the solve.
    kr : float
        Kr of the solve, N/m (the response is exactly proportional to it).
    C : (3, 3) ndarray
        The solved stiffness, Pa (Voigt xx yy xy, engineering shear), not symmetrised.
    dC : (3, 3) ndarray
        Its exact derivative dC / dks at fixed Kr, Pa (module notes).
    residual : float
        Largest relative residual ||K w - f|| / ||f|| of the three solves.
    seconds : float
        Cost of the point (assembly, factorisation, solves), s.
    """

    ks: float
    kr: float
    C: np.ndarray
    dC: np.ndarray
    residual: float = 0.0
    seconds: float = 0.0

    @property
    def moduli(self) -> tuple[float, float]:
        """(k, mu) of the solve, Pa: the isotropic reading of C."""
        k, mu = elastic.isotropic_projection(self.C)
        return float(k), float(mu)

    @property
    def unit(self) -> tuple[float, float, float, float]:
        """(k / Kr, mu / Kr, d(k / Kr)/dks, d(mu / Kr)/dks): the curve's value and slope here."""
        k, mu = self.moduli
        dk, dmu = elastic.isotropic_projection(self.dC)
        return k / self.kr, mu / self.kr, float(dk) / self.kr, float(dmu) / self.kr

    def to_state(self) -> dict:
        return {
            "ks": float(self.ks),
            "kr": float(self.kr),
            "C": np.asarray(self.C, float).tolist(),
            "dC": np.asarray(self.dC, float).tolist(),
            "residual": float(self.residual),
            "seconds": float(self.seconds),
        }

    @classmethod
    def from_state(cls, d: dict) -> ResponsePoint:
        return cls(
            ks=float(d["ks"]),
            kr=float(d["kr"]),
            C=np.asarray(d["C"], float),
            dC=np.asarray(d["dC"], float),
            residual=float(d["residual"]),
            seconds=float(d["seconds"]),
        )


def single_phase_coefficients(names, kr: float, ks: float, kb: float, r_mean: float) -> Coefficients:
    """Every phase of ``names`` (or one, untagged) with the same bond: the single-phase network."""
    bond = BondStiffness(kr, ks * kr, kb * kr * r_mean**2)
    names = list(names) or ["solid"]
    return Coefficients({n: bond for n in names}, source="<calibration>")


#: relative residual of the calibration's iterative solves (see :func:`measure_point`)
CALIBRATION_RTOL = 1e-7


def measure_point(packing, ks: float, kr: float, kb: float, *, comm=None) -> ResponsePoint:
    """Solve the single-phase network of ``packing`` at (Kr, ks Kr, kb Kr r_mean^2) -> value and slope.

    Collective over ``comm`` for a distributed packing (the solver's distributed path; the
    derivative's bond sums are reduced here).
    """
    from toolkit.dem.network import bond_stiffness_matrices
    from toolkit.dem.solver import StaticSolver, unit_strain
    from toolkit.dem.stress import CASES

    t0 = time.perf_counter()
    coefficients = single_phase_coefficients(packing.phase_names, kr, ks, kb, packing.mean_radius)
    # PCG (a distributed packing) to 1e-7: C is the energy of the solved state, its error second
    # order in the solution's; measured on the 16k oil-shale packing, 2 ranks: C within 7e-10 of the
    # 1e-10 solve (the fit's tolerance is 1e-3), 23 iterations instead of 34. A direct solve ignores it.
    solver = StaticSolver(packing, coefficients, comm=comm, rtol=CALIBRATION_RTOL)
    sols = solver.solve_many([unit_strain(case) for case in CASES])  # the three cases iterate together
    C = np.column_stack([s.stress for s in sols])
    d = solver.op.d  # the bond vectors K was assembled from (own bonds, in bond_motion's order)
    unit_ks = np.zeros((len(d), 3))
    unit_ks[:, 1] = 1.0
    G = bond_stiffness_matrices(d, unit_ks)  # Ks part of each bond block per unit Ks
    q = [solver.bond_motion(s.w, s.strain) for s in sols]
    gq = [np.einsum("mab,mb->ma", G, qi) for qi in q]
    local = np.array([[float(np.sum(q[i] * gq[j])) for j in range(3)] for i in range(3)])
    dC = reduce.total(local, comm) * kr / float(packing.area)
    residual = max(s.residual for s in sols)
    return ResponsePoint(float(ks), float(kr), C, dC, float(residual), time.perf_counter() - t0)


@dataclass
class ResponseCurve:
    """The measured points of one packing's single-phase curve (in the order measured).

    Attributes
    ----------
    kb : float
        Kb / (Kr r_mean^2) of every point.
    r_mean : float
        Mean disk radius of the packing, m.
    points : list of ResponsePoint
    """

    kb: float
    r_mean: float
    points: list = field(default_factory=list)

    def add(self, point: ResponsePoint) -> None:
        self.points.append(point)

    # -- the measured points, sorted by ks -----------------------------------------------------

    def _sorted(self) -> list:
        best: dict[float, ResponsePoint] = {}
        for p in self.points:  # a ks measured twice (two phases at one ks): either point serves
            best.setdefault(p.ks, p)
        return [best[k] for k in sorted(best)]

    @property
    def ks(self) -> np.ndarray:
        return np.array([p.ks for p in self._sorted()])

    @property
    def k_over_kr(self) -> np.ndarray:
        return np.array([p.unit[0] for p in self._sorted()])

    @property
    def mu_over_kr(self) -> np.ndarray:
        return np.array([p.unit[1] for p in self._sorted()])

    @property
    def anisotropy(self) -> np.ndarray:
        return np.array([float(elastic.anisotropy(p.C)) for p in self._sorted()])

    @property
    def nu2d(self) -> np.ndarray:
        k, mu = self.k_over_kr, self.mu_over_kr
        return (k - mu) / (k + mu)

    @property
    def nu_range(self) -> tuple[float, float]:
        """(min, max) 2D Poisson ratio over the measured points (the grid ends bound it)."""
        nu = self.nu2d
        return float(nu.min()), float(nu.max())

    @property
    def seconds(self) -> float:
        return float(sum(p.seconds for p in self.points))

    # -- interpolation -------------------------------------------------------------------------

    def _splines(self):
        from scipy.interpolate import CubicHermiteSpline

        pts = self._sorted()
        if len(pts) < 2:
            raise ValueError("the response curve needs two measured points to interpolate")
        s = np.log([p.ks for p in pts])
        u = np.array([p.unit for p in pts])  # k, mu, dk/dks, dmu/dks (per Kr)
        ks = np.exp(s)
        # d log k / d log ks = ks (dk/dks) / k
        lk = CubicHermiteSpline(s, np.log(u[:, 0]), ks * u[:, 2] / u[:, 0], extrapolate=False)
        lm = CubicHermiteSpline(s, np.log(u[:, 1]), ks * u[:, 3] / u[:, 1], extrapolate=False)
        return lk, lm

    def response(self, ks: float) -> tuple[float, float]:
        """Interpolated (k / Kr, mu / Kr) at ``ks`` (within the measured range)."""
        lk, lm = self._splines()
        s = math.log(ks)
        k, mu = float(np.exp(lk(s))), float(np.exp(lm(s)))
        if not (math.isfinite(k) and math.isfinite(mu)):
            raise ValueError(f"ks={ks:g} is outside the measured range [{self.ks[0]:g}, {self.ks[-1]:g}]")
        return k, mu

    def ks_for(self, nu2d: float) -> tuple[float, bool]:
        """Shear ratio whose interpolated 2D Poisson ratio is ``nu2d``, and whether it is reachable.

        Out of the measured range: the measured point of the nearest nu2D (a grid end) and False.
        """
        from scipy.optimize import brentq

        lk, lm = self._splines()
        pts = self._sorted()
        s = np.log([p.ks for p in pts])
        nu = self.nu2d
        lo, hi = float(nu.min()), float(nu.max())
        if nu2d > hi or nu2d < lo:
            end = int(np.argmax(nu)) if nu2d > hi else int(np.argmin(nu))
            return float(pts[end].ks), False

        def f(x: float) -> float:
            return math.tanh(0.5 * float(lk(x) - lm(x))) - nu2d

        for a, b, fa, fb in zip(s[:-1], s[1:], nu[:-1] - nu2d, nu[1:] - nu2d, strict=True):
            if fa == 0.0:
                return float(math.exp(a)), True
            if fb == 0.0:
                return float(math.exp(b)), True
            if fa * fb < 0:
                return float(math.exp(brentq(f, a, b, xtol=1e-14, rtol=1e-14))), True
        raise AssertionError("unreachable: a target inside the measured range has a bracket")

    def nearest(self, ks: float) -> float:
        """|log(ks / ks_m)| to the nearest measured point."""
        return float(np.min(np.abs(np.log(self.ks) - math.log(ks))))

    # -- state ---------------------------------------------------------------------------------

    def to_state(self) -> dict:
        return {
            "kb": float(self.kb),
            "r_mean": float(self.r_mean),
            "points": [p.to_state() for p in self.points],
        }

    @classmethod
    def from_state(cls, d: dict) -> ResponseCurve:
        return cls(float(d["kb"]), float(d["r_mean"]), [ResponsePoint.from_state(p) for p in d["points"]])
