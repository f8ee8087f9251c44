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

__all__ = ["ResponsePoint", "ResponseCurve", "PointFamily", "measure_point", "single_phase_coefficients"]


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
    iterations : int
        PCG iterations of its solve (0 for a direct one, or when the first iterate already met
        the tolerance).
    factorised : bool
        Whether the point was factorised (an anchor), else preconditioned by an anchor.
    """

    ks: float
    kr: float
    C: np.ndarray
    dC: np.ndarray
    residual: float = 0.0
    seconds: float = 0.0
    iterations: int = 0
    factorised: bool = True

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
            "iterations": int(self.iterations),
            "factorised": bool(self.factorised),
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
            iterations=int(d.get("iterations", 0)),
            factorised=bool(d.get("factorised", True)),
        )


def single_phase_coefficients(names, kr: float, ks: float, kb: float, r_mean: float) -> Coefficients:
    """Every phase of ``names`` (or one, untagged) with the same bond: the single-phase network."""
    bond = BondStiffness(kr, ks * kr, kb * kr * r_mean**2)
    names = list(names) or ["solid"]
    return Coefficients({n: bond for n in names}, source="<calibration>")


#: relative residual ||K w - f|| / ||f|| of the calibration's solves (module notes: C's error is
#: second order in it)
CALIBRATION_RTOL = 1e-5
#: solved states kept for the Galerkin first iterate (the nearest in log ks are used)
BASIS_POINTS = 4


class PointFamily:
    """The solves of one packing's single-phase network at many ``ks``: anchors and a basis.

    K(ks) = Kr (A + ks B) on one bond graph. An **anchor** point is factorised (one rank: CHOLMOD;
    several: the two-level preconditioner's block LUs and coarse grid); every other point is solved
    by PCG preconditioned with the anchor nearest in log ks (:class:`~toolkit.dem.solver.StaticSolver`
    ``reuse=``): the eigenvalues of K(ks0)^-1 K(ks) lie in [min(1, ks/ks0), max(1, ks/ks0)], so
    between the grid ends (ratio <= 7 from the nearer of 0.02 and 1 on [0.02, 1] in log ks) CG needs
    a handful of iterations and no factorisation. Its first iterate is the Galerkin projection of
    the new system onto the states solved so far (the :data:`BASIS_POINTS` nearest in log ks): a
    point next to measured ones (a phase's Newton step) starts within ~1e-3 of its solution.
    Collective over ``comm`` for a distributed packing.
    """

    def __init__(self, packing, kb: float, *, comm=None):
        self.packing, self.kb, self.comm = packing, float(kb), comm
        self.anchors: dict[float, object] = {}  # ks -> StaticSolver (factorised)
        self.states: dict[float, np.ndarray] = {}  # ks -> (rows * 3, 3) solved fluctuations

    def solver(self, ks: float, kr: float, *, anchor: bool):
        from toolkit.dem.solver import StaticSolver

        coefficients = single_phase_coefficients(
            self.packing.phase_names, kr, ks, self.kb, self.packing.mean_radius
        )
        if anchor or not self.anchors:
            solver = StaticSolver(self.packing, coefficients, comm=self.comm, rtol=CALIBRATION_RTOL)
            self.anchors[float(ks)] = solver
            return solver
        near = min(self.anchors, key=lambda a: abs(math.log(a / ks)))
        return StaticSolver(
            self.packing, coefficients, comm=self.comm, rtol=CALIBRATION_RTOL, reuse=self.anchors[near]
        )

    def guess(self, solver, ks: float):
        """The Galerkin first iterate as a function of the loads f (``solve_many``'s ``guess``):
        V y, (V^T K V) y = V^T f, V the nearest stored states; None before any state."""
        from toolkit.dem import operator

        if not self.states:
            return None
        near = sorted(self.states, key=lambda a: abs(math.log(a / ks)))[:BASIS_POINTS]

        def first(f: np.ndarray) -> np.ndarray:  # called by an iterative solve only
            V = np.column_stack([self.states[a] for a in near])
            comm = solver.op.comm  # None for a whole packing (every rank holds all of it)
            G = np.asarray(reduce.ordered_total(V.T @ operator.matvec(solver.op, V), comm), float)
            b = np.asarray(reduce.ordered_total(V.T @ f, comm), float)
            # the states may be nearly dependent: a least-squares solve on the well-posed part
            return V @ np.linalg.lstsq(0.5 * (G + G.T), b, rcond=1e-12)[0]

        return first

    def keep(self, ks: float, w: np.ndarray) -> None:
        self.states[float(ks)] = w


def measure_point(
    packing,
    ks: float,
    kr: float,
    kb: float,
    *,
    comm=None,
    family: PointFamily | None = None,
    anchor: bool | None = None,
) -> ResponsePoint:
    """Solve the single-phase network of ``packing`` at (Kr, ks Kr, kb Kr r_mean^2) -> value and slope.

    Collective over ``comm`` for a distributed packing (the solver's distributed path; the
    derivative's bond sums are reduced here). With a ``family`` (of this packing and ``kb``), the
    point is solved as its notes say: factorised when ``anchor`` (default: when it is the family's
    first point), else preconditioned by the nearest anchor and started from the stored states.
    """
    from toolkit.dem.network import bond_modes
    from toolkit.dem.solver import unit_strain
    from toolkit.dem.stress import CASES

    t0 = time.perf_counter()
    family = family if family is not None else PointFamily(packing, kb, comm=comm)
    factorised = bool(anchor) if anchor is not None else not family.anchors
    solver = family.solver(ks, kr, anchor=factorised)
    strains = [unit_strain(case) for case in CASES]
    sols = solver.solve_many(strains, guess=family.guess(solver, ks))  # the three cases iterate together
    family.keep(ks, np.column_stack([s.w.reshape(-1) for s in sols]))
    iterations = max(s.iterations for s in sols)
    # C_ij as the network's energy bilinear form sum_b q_ib^T K_b q_jb / A of the solved total
    # motions (module notes): equal to the stresses' columns at equilibrium, and its error is
    # second order in the solution's for every entry (the stress of case j dotted into strain i is
    # first order off the diagonal), so the PCG's residual costs C only its square
    q = [solver.bond_motion(s.w, s.strain) for s in sols]
    kq = [np.einsum("mab,mb->ma", solver.op.blocks, qi) for qi in q]
    energy = np.array([[float(np.sum(q[i] * kq[j])) for j in range(3)] for i in range(3)])
    # summed over the ranks only for a distributed packing: a whole one (every rank solving all of
    # it, e.g. a calibration lattice under MPI) has all its bonds on every rank
    C = reduce.total(energy, solver.op.comm) / float(packing.area)
    # the bond vectors K was assembled from (own bonds, in bond_motion's order): the Ks part of
    # each bond block per unit Ks is g g^T, so dC_ij is the sum of (g . q_i)(g . q_j)
    _, g, _ = bond_modes(solver.op.d)
    gq = np.column_stack([np.einsum("ma,ma->m", g, qi) for qi in q])
    local = gq.T @ gq
    dC = reduce.total(local, solver.op.comm) * kr / float(packing.area)
    residual = max(s.residual for s in sols)
    seconds = time.perf_counter() - t0
    return ResponsePoint(float(ks), float(kr), C, dC, float(residual), seconds, int(iterations), factorised)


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
        """The two interpolants, built once per set of points (every phase's prediction reads them)."""
        key = len(self.points)
        cached = getattr(self, "_spline_cache", None)
        if cached is not None and cached[0] == key:
            return cached[1]
        value = self._build_splines()
        self._spline_cache = (key, value)
        return value

    def _build_splines(self):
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
