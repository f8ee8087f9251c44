"""Calibration on a given packing: per-phase bond coefficients whose network has each phase's moduli.

For every solid phase with 2D target (k, mu) find ``ks = Ks / Kr`` and ``Kr`` (``Kb = kb Kr
r_mean^2``, r_mean this packing's mean radius, ``kb = 1/3``) such that the single-phase response
of THIS packing's network (every bond given the phase's coefficients) is (k, mu). The response is
``Kr C1(ks)`` (:mod:`toolkit.calibration.response`), so the phase's 2D Poisson ratio
``nu2D = (k - mu) / (k + mu)`` fixes ``ks`` and then ``Kr = k / k1(ks)``.

Method (what is measured where)
-------------------------------
1. The grid ends ``ks = 0.02`` and ``1.0`` are solved first: they bound the reachable nu2D of this
   packing (``nu2D(ks)`` decreases: the bonds' shear stiffness stiffens mu more than k) and are
   the first two points of the curve.
2. Each phase: ``ks`` from the cubic Hermite interpolant of the measured points (values and exact
   slopes), ``Kr = k / k1(ks)``, then a static solve **at these final coefficients**; its moduli
   are the phase's ``realized`` (measured, never interpolated) and ``error = realized / target - 1``.
   When an error exceeds ``tol`` the point joins the curve (a Newton step with the exact slope, in
   effect) and the phase is solved again; every measured point serves every later phase. Phases
   are taken farthest first from the measured points, so the curve fills evenly: measured on the
   16k oil-shale packing, four of its six phases cost one solve and two cost two. Only the grid
   ends are factorised; every other point is a PCG preconditioned by them
   (:class:`toolkit.calibration.response.PointFamily`), so a phase's second solve, next to its
   first, takes 0-3 iterations.
3. A phase whose nu2D is outside the measured range at the grid ends keeps the former clamp: the
   nearest end's ``ks``, ``Kr`` matching the target in the least-squares log sense (geometric mean
   of the k and mu ratios), a :class:`ReachabilityWarning` and ``reachable = False``; its realized
   moduli are still a solve at its coefficients.
4. Interfaces: a bond between phases a and b is calibrated like a phase of its own to the series
   (Reuss) moduli of the two realized ones, ``k_ab = 2 k_a k_b / (k_a + k_b)`` (and mu likewise);
   its nu2D lies between the two phases' (``k_ab / mu_ab`` is a weighted harmonic mean of theirs),
   hence between two measured points, and its ``ks`` and ``Kr`` come from the interpolant there
   (no solve: there are n (n - 1) / 2 of them). The component-wise series rule of
   :func:`toolkit.calibration.coefficients.series` is softer in shear than either phase when their
   Poisson ratios differ (``tests/integration/test_hard_cases.py``), hence this rule.

The former cached table is gone
-------------------------------
Before issue 17 a table of (k1, mu1) over seven ``ks`` was measured by damped dynamics on a
separate calibration packing (another seed, at most 16,000 disks), cached, and every phase
interpolated through it. Measured on the 16k oil-shale packing (``benchmarks/verify_calibration.py
--table``): what the table's coefficients really give on the run's packing is -0.15 .. -0.21 %
off in k and up to -2.3 % in mu, and the table cost 309 s to measure. As a starting guess it
would save no solve: the grid ends must be measured anyway (the reachable range), and with their
exact slopes they predict each phase's ks as well as the table does (within 0.2-2.4 % of the
final ks, the table 0-6 %), and a point's miss is corrected by one Newton step either way.
So the table, its cache, the calibration packing, its seed offset and its 16,000 cap went.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from toolkit.calibration import response
from toolkit.calibration.coefficients import BondStiffness, Coefficients
from toolkit.calibration.response import ResponseCurve
from toolkit.errors import CoefficientsError, InputError, ToolkitWarning
from toolkit.mpi import reduce

__all__ = [
    "KS_GRID",
    "KB_RATIO",
    "TOL",
    "STATE_FORMAT",
    "ReachabilityWarning",
    "PhaseCalibration",
    "Calibration",
    "calibrate_packing",
]

log = logging.getLogger(__name__)

#: the ends of the Ks / Kr range measured (nu2D from ~0.65 down to ~0.05 on random packings)
KS_GRID = (0.02, 1.0)
#: Kb / (Kr r_mean^2) of a parallel bond of width 2 r_mean (area 2R, second moment (2R)^3 / 12)
KB_RATIO = 1.0 / 3.0
#: a phase's measured |realized / target - 1| in k and mu at most this, else solved again: a
#: fifth of the 0.5 % the method promises, the rest left to the interfaces' interpolation
TOL = 1e-3
#: most solves of one phase (Newton with exact slopes converges in two or three)
MAX_SOLVES = 6
#: the calibration's state layout (``to_state``); 1 was the table's, before issue 17
STATE_FORMAT = 2


class ReachabilityWarning(ToolkitWarning):
    """A phase's 2D Poisson ratio is outside what the bonded network can represent."""


class CalibrationStateError(ValueError):
    """A stored calibration of another layout (the former table's): calibrate again."""


@dataclass(frozen=True)
class PhaseCalibration:
    """Calibration of one phase (or interface): target, coefficients, realized moduli (Pa, 2D).

    ``measured`` says whether ``realized`` is a static solve at ``coefficients`` (every phase) or
    read off the curve's interpolant (interfaces); ``solves`` is the number of solves it took.
    """

    name: str
    target: tuple[float, float]
    coefficients: BondStiffness
    realized: tuple[float, float]
    reachable: bool
    ks: float
    measured: bool = True
    solves: int = 0

    @property
    def error(self) -> tuple[float, float]:
        """Relative error realized / target - 1 of (k, mu)."""
        return tuple(r / t - 1.0 for r, t in zip(self.realized, self.target, strict=True))

    def to_dict(self) -> dict:
        tk, tm = self.target
        rk, rm = self.realized
        return {
            "target": {"k": tk, "mu": tm, "nu2d": (tk - tm) / (tk + tm)},
            "coefficients": {
                "Kr": self.coefficients.Kr,
                "Ks": self.coefficients.Ks,
                "Kb": self.coefficients.Kb,
            },
            "realized": {"k": rk, "mu": rm, "nu2d": (rk - rm) / (rk + rm)},
            "error": {"k": self.error[0], "mu": self.error[1]},
            "reachable": self.reachable,
            "measured": self.measured,
            "solves": self.solves,
        }

    def to_state(self) -> dict:
        return {
            "target": [float(v) for v in self.target],
            "coefficients": list(self.coefficients.as_tuple()),
            "realized": [float(v) for v in self.realized],
            "reachable": bool(self.reachable),
            "ks": float(self.ks),
            "measured": bool(self.measured),
            "solves": int(self.solves),
        }

    @classmethod
    def from_state(cls, name: str, p: dict) -> PhaseCalibration:
        return cls(
            name=name,
            target=tuple(float(v) for v in p["target"]),
            coefficients=BondStiffness(*p["coefficients"]),
            realized=tuple(float(v) for v in p["realized"]),
            reachable=bool(p["reachable"]),
            ks=float(p["ks"]),
            measured=bool(p["measured"]),
            solves=int(p["solves"]),
        )


@dataclass(frozen=True)
class Calibration:
    """Calibrated coefficients of every solid phase and interface, with the curve they came from.

    Attributes
    ----------
    plane : str
    phases : dict of str to PhaseCalibration
    interfaces : dict of (str, str) to PhaseCalibration
        Every pair of phases (in phase order), calibrated to their series moduli.
    curve : ResponseCurve
        The measured points of the packing's single-phase response.
    r_mean : float
        Mean disk radius of the packing, m (Kb = kb Kr r_mean^2).
    packing : str
        What the packing was (its file, or the spec it was generated from).
    seconds : float
    voids : tuple of str
    """

    plane: str
    phases: dict
    interfaces: dict
    curve: ResponseCurve
    r_mean: float
    packing: str = ""
    seconds: float = 0.0
    voids: tuple = field(default_factory=tuple)

    @property
    def solves(self) -> int:
        """Factorisations (static solves of three load cases) the calibration took."""
        return len(self.curve.points)

    @property
    def kb_ratio(self) -> float:
        return self.curve.kb

    def coefficients(self) -> Coefficients:
        """Every phase, and every pair as a pair override (its series-moduli calibration)."""
        pairs = {pair: p.coefficients for pair, p in self.interfaces.items()}
        return Coefficients({n: p.coefficients for n, p in self.phases.items()}, pairs, source="calibration")

    def interface(self, a: str, b: str) -> PhaseCalibration:
        return self.interfaces[(a, b)] if (a, b) in self.interfaces else self.interfaces[(b, a)]

    def realized(self) -> dict[str, tuple[float, float]]:
        return {n: p.realized for n, p in self.phases.items()}

    def to_dict(self) -> dict:
        """The report of ``rve-toolkit calibrate --json`` (see :meth:`to_state` for the exact state)."""
        lo, hi = self.curve.nu_range
        return {
            "plane": self.plane,
            "packing": self.packing,
            "phases": {n: p.to_dict() for n, p in self.phases.items()},
            "interfaces": {f"{a}|{b}": p.to_dict() for (a, b), p in self.interfaces.items()},
            "voids": list(self.voids),
            "r_mean": self.r_mean,
            "nu_range": [lo, hi],
            "kb_ratio": self.curve.kb,
            "solves": self.solves,
            "curve": {
                "ks": self.curve.ks.tolist(),
                "k_over_kr": self.curve.k_over_kr.tolist(),
                "mu_over_kr": self.curve.mu_over_kr.tolist(),
            },
            "seconds": self.seconds,
        }

    def to_state(self) -> dict:
        """Everything of the calibration, JSON-ready, floats exact (JSON writes ``repr``)."""
        return {
            "format": STATE_FORMAT,
            "plane": self.plane,
            "packing": self.packing,
            "r_mean": float(self.r_mean),
            "seconds": float(self.seconds),
            "voids": list(self.voids),
            "curve": self.curve.to_state(),
            "phases": {n: p.to_state() for n, p in self.phases.items()},
            "interfaces": [[a, b, p.to_state()] for (a, b), p in self.interfaces.items()],
        }

    @classmethod
    def from_state(cls, d: dict) -> Calibration:
        """The calibration of :meth:`to_state` (bit-identical).

        Raises
        ------
        CalibrationStateError
            A state of another layout (the former table's, before issue 17).
        """
        if not isinstance(d, Mapping) or d.get("format") != STATE_FORMAT:
            raise CalibrationStateError(
                "the stored calibration is of the former table layout (before issue 17), "
                "not one measured on the run's packing"
            )
        return cls(
            plane=d["plane"],
            phases={n: PhaseCalibration.from_state(n, p) for n, p in d["phases"].items()},
            interfaces={(a, b): PhaseCalibration.from_state(f"{a}|{b}", p) for a, b, p in d["interfaces"]},
            curve=ResponseCurve.from_state(d["curve"]),
            r_mean=float(d["r_mean"]),
            packing=str(d["packing"]),
            seconds=float(d["seconds"]),
            voids=tuple(d["voids"]),
        )

    def coefficients_toml(self) -> str:
        """A COEFFS.toml for ``rve-toolkit load --coefficients`` (per unit thickness)."""
        from toolkit.calibration.coefficients import coefficients_toml

        coefficients = self.coefficients()
        comments = [
            "Bond coefficients from rve-toolkit calibrate, measured on " + (self.packing or "the packing"),
            "per unit thickness: Kr, Ks in N/m, Kb in N m/rad",
            f"plane {self.plane}; Kb = {self.curve.kb:.6g} Kr r_mean^2, r_mean = {self.r_mean!r} m",
        ]
        if coefficients.overrides:
            comments.append("[pairs.A.B]: bonds between A and B, calibrated to their series (Reuss) moduli")
        return coefficients_toml(coefficients, comments)


# -- fitting --------------------------------------------------------------------------------------


def _bond(name: str, target, kr: float, ks: float, kb: float, r_mean: float) -> BondStiffness:
    try:
        return BondStiffness(kr, ks * kr, kb * kr * r_mean**2)
    except CoefficientsError as exc:
        k, mu = target
        raise CoefficientsError(f"phase '{name}': target k={k:g}, mu={mu:g} Pa needs bond {exc}") from None


def _check_target(name: str, k: float, mu: float) -> None:
    if not (k > 0 and mu > 0 and math.isfinite(k) and math.isfinite(mu)):
        raise InputError(f"phase '{name}': target k={k:g}, mu={mu:g} must be positive to calibrate")


def _clamped(name, target, curve: ResponseCurve, packing, comm, family) -> PhaseCalibration:
    """A phase outside the reachable range: the nearest grid end, Kr the log least-squares fit."""
    k, mu = target
    nu_t = (k - mu) / (k + mu)
    ks, _ = curve.ks_for(nu_t)
    k1, m1 = curve.response(ks)
    kr = math.sqrt((k / k1) * (mu / m1))
    bond = _bond(name, target, kr, ks, curve.kb, curve.r_mean)
    (point,) = _measure_all(packing, [(ks, bond.Kr)], family, comm)
    curve.add(point)
    rk, rm = point.moduli
    lo, hi = curve.nu_range
    warnings.warn(
        f"phase '{name}': target nu2D={nu_t:.4f} (k={k / 1e9:.4g}, mu={mu / 1e9:.4g} GPa) is outside the "
        f"reachable range [{lo:.3f}, {hi:.3f}] of this packing; clamped to nu2D={(rk - rm) / (rk + rm):.4f} "
        f"(realized k={rk / 1e9:.4g}, mu={rm / 1e9:.4g} GPa)",
        ReachabilityWarning,
        stacklevel=3,
    )
    return PhaseCalibration(name, (k, mu), bond, (rk, rm), False, ks, True, 1)


def _predict(name, target, curve: ResponseCurve) -> tuple[float, BondStiffness]:
    k, mu = target
    ks, _ = curve.ks_for((k - mu) / (k + mu))
    k1, _ = curve.response(ks)
    return ks, _bond(name, target, k / k1, ks, curve.kb, curve.r_mean)


def _measure_all(packing, jobs: list, family: response.PointFamily, comm, anchor: bool = False) -> list:
    """Points of ``jobs`` [(ks, Kr), ...], one after the other (collective under MPI); ``anchor``:
    each is factorised (the grid ends), else preconditioned by the nearest anchor."""
    return [
        response.measure_point(packing, ks, kr, family.kb, comm=comm, family=family, anchor=anchor)
        for ks, kr in jobs
    ]


def _fit_phases(packing, targets: dict, curve: ResponseCurve, tol: float, comm, family) -> dict:
    """Reachable phases, farthest from the measured points first; each solved at its final bond.

    Each round predicts every phase left from the curve, solves the one farthest from the measured
    points at its predicted bond, adds the point, and accepts the phase when its measured error is
    within ``tol`` (else it is predicted again, from a curve that now has a point next to it).
    """
    done: dict[str, PhaseCalibration] = {}
    solves = dict.fromkeys(targets, 0)
    todo = dict(targets)
    while todo:
        guesses = {n: _predict(n, t, curve) for n, t in todo.items()}
        name = max(guesses, key=lambda n: curve.nearest(guesses[n][0]))
        ks, bond = guesses[name]
        (point,) = _measure_all(packing, [(ks, bond.Kr)], family, comm)
        curve.add(point)
        solves[name] += 1
        pc = PhaseCalibration(name, todo[name], bond, point.moduli, True, ks, True, solves[name])
        err = max(abs(e) for e in pc.error)
        log.info(
            "calibration %s: ks=%.5g, error k %.2e mu %.2e (%d PCG iterations)",
            name,
            ks,
            *pc.error,
            point.iterations,
        )
        if err <= tol or solves[name] >= MAX_SOLVES:
            if err > tol:
                log.warning("calibration %s: error %.2e after %d solves", name, err, solves[name])
            done[name] = pc
            del todo[name]
    return done


def _interface(a: PhaseCalibration, b: PhaseCalibration, curve: ResponseCurve) -> PhaseCalibration:
    (ka, ma), (kb, mb) = a.realized, b.realized
    target = (2 * ka * kb / (ka + kb), 2 * ma * mb / (ma + mb))
    name = f"{a.name}|{b.name}"
    k, mu = target
    ks, reachable = curve.ks_for((k - mu) / (k + mu))
    k1, m1 = curve.response(ks)
    kr = k / k1 if reachable else math.sqrt((k / k1) * (mu / m1))
    bond = _bond(name, target, kr, ks, curve.kb, curve.r_mean)
    return PhaseCalibration(name, target, bond, (kr * k1, kr * m1), reachable, ks, False, 0)


def calibrate_packing(
    packing,
    names: Sequence[str],
    bulk: Sequence[float],
    shear: Sequence[float],
    *,
    plane: str,
    voids: Sequence[str] = (),
    kb: float = KB_RATIO,
    tol: float = TOL,
    describe: str = "",
    comm=None,
) -> Calibration:
    """Calibrate every non-void phase (2D moduli in Pa under ``plane``) on ``packing`` (module notes).

    Parameters
    ----------
    packing : Packing
        Bonded, whole or this rank's block of a distributed one (then collective over ``comm``).
        Measured on its largest bonded cluster (rattlers make K singular).
    names, bulk, shear : sequences
        The phases and their 2D target moduli, Pa.
    tol : float
        Largest |realized / target - 1| a phase is accepted at (else solved again).
    describe : str
        What the packing is (its file or spec), for the report.

    Raises
    ------
    InputError
        A packing without bonds, or a target that is not positive.
    """
    t0 = time.perf_counter()
    if not packing.n_bonds:
        raise InputError(f"{describe or 'packing'}: has no bonds; calibrate needs a bonded packing")
    targets = {}
    for name, k, mu in zip(names, bulk, shear, strict=True):
        if name in voids:
            continue
        _check_target(name, float(k), float(mu))
        targets[name] = (float(k), float(mu))
    # a disk or cluster bonded to nothing else has no stiffness (K singular): its largest cluster
    from toolkit.mpi import blocks
    from toolkit.tagging import largest_cluster

    keep = largest_cluster(packing, comm)
    if reduce.total(int((~keep).sum()), comm):
        packing = blocks.subset(packing, keep, comm)
    curve = ResponseCurve(float(kb), float(packing.mean_radius))
    family = response.PointFamily(packing, curve.kb, comm=comm)
    # the reachable range, measured (unit Kr: the response scales with it); both ends factorised
    for point in _measure_all(packing, [(ks, 1.0) for ks in KS_GRID], family, comm, anchor=True):
        curve.add(point)
    lo, hi = curve.nu_range
    reach = {n: t for n, t in targets.items() if lo <= (t[0] - t[1]) / (t[0] + t[1]) <= hi}
    phases = _fit_phases(packing, reach, curve, tol, comm, family)
    for name, target in targets.items():
        if name not in reach:
            phases[name] = _clamped(name, target, curve, packing, comm, family)
    phases = {n: phases[n] for n in targets}  # phase order
    order = list(phases)
    interfaces = {
        (a, b): _interface(phases[a], phases[b], curve) for i, a in enumerate(order) for b in order[i + 1 :]
    }
    return Calibration(
        plane=plane,
        phases=phases,
        interfaces=interfaces,
        curve=curve,
        r_mean=float(packing.mean_radius),
        packing=describe,
        seconds=time.perf_counter() - t0,
        voids=tuple(voids),
    )
