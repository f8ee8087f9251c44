"""The result of the full-field solver: :class:`FullFieldResult` and its JSON summary.

It holds the effective stiffness C of a pixel image with what the solve cost (iterations, residual,
wall time) and the derived numbers a reader wants (isotropic k and mu, engineering constants,
anisotropy). It is its own module because it is the data the solver hands on: the pipeline, the
API, the CLI and the report read it, and none of them needs the staggered grid or the CG of
:mod:`toolkit.fullfield.solver` to do so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from toolkit import elastic
from toolkit._util import json_number

__all__ = ["CASES", "FullFieldResult", "cross_term", "subtract_cross_terms"]

#: Load cases in column order of C: unit E_xx, unit E_yy, unit engineering shear gamma_xy.
CASES = ("exx", "eyy", "gxy")


@dataclass(frozen=True)
class FullFieldResult:
    """Effective stiffness of a pixel image from the full-field solver.

    Attributes
    ----------
    C : (3, 3) ndarray
        Effective 2D stiffness, Voigt (xx, yy, xy) with engineering shear, Pa per unit thickness,
        same plane interpretation as the phase moduli. Column j is the average stress of load
        case ``CASES[j]``; not symmetrised (see ``symmetry_error``).
    iterations : dict
        CG iterations per load case, keys ``"exx"``, ``"eyy"``, ``"gxy"``.
    residual : dict
        Final relative equilibrium residual ``||b - A u|| / ||b||`` per load case (0.0 when b = 0).
    seconds : float
        Wall time of the three solves (s).
    shape : (Ny, Nx) tuple of int
        Image size in pixels.
    tol : float
        Relative residual tolerance used.
    reference : (k0, mu0) tuple of float
        Reference medium of the preconditioner, Pa.
    plane : str or None
        Plane interpretation of the moduli, when the caller knows it (recorded, not used).
    refine : int
        Each pixel was solved as ``refine x refine`` sub-pixels.
    meta : dict
        Extra JSON-ready entries for :meth:`to_dict` (e.g. the case name, the moduli used).
    fields : dict
        Per solved load case, ``(u, r)``: the fluctuation and the true equilibrium residual times
        the modulus scale (Pa), the solver's (2, Ny, Nx) fields. :meth:`combine` needs them for
        the cross terms of C between cases solved apart; not part of :meth:`to_dict`.
    """

    C: np.ndarray
    iterations: dict[str, int]
    residual: dict[str, float]
    seconds: float
    shape: tuple[int, int]
    tol: float
    reference: tuple[float, float]
    plane: str | None = None
    refine: int = 1
    meta: dict = field(default_factory=dict)
    fields: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def combine(cls, parts) -> FullFieldResult:
        """One result of parts that each solved some of the load cases (:func:`solve_effective`'s
        ``cases``): each column from the part that solved it, seconds the longest part's (they ran
        side by side). The parts must be of the same image and settings.

        Entry (i, j) of C is the energy-consistent ``<e_i : C : e_j>``, i.e. the mean stress of
        case j minus the cross term of case i's fluctuation and case j's residual
        (:func:`cross_term`); a part subtracted it for its own pairs, the pairs of cases from two
        parts are subtracted here, so the combined C equals the one of a solve of all cases.
        """
        parts = list(parts)
        first = parts[0]
        C = np.full((3, 3), np.nan)
        iterations: dict[str, int] = {}
        residual: dict[str, float] = {}
        owner: dict[str, int] = {}
        fields: dict = {}
        for n, part in enumerate(parts):
            for case, its in part.iterations.items():
                j = CASES.index(case)
                C[:, j] = part.C[:, j]
                iterations[case], residual[case] = its, part.residual[case]
                owner[case] = n
                fields[case] = part.fields.get(case)
        apart = [(ci, cj) for ci in owner for cj in owner if owner[ci] != owner[cj]]
        subtract_cross_terms(C, fields, [(ci, cj) for ci, cj in apart if fields[ci] and fields[cj]])
        return replace(
            first,
            C=C,
            iterations={c: iterations[c] for c in CASES if c in iterations},
            residual={c: residual[c] for c in CASES if c in residual},
            seconds=max(p.seconds for p in parts),
            fields=fields,
        )

    @property
    def k(self) -> float:
        """Area bulk modulus of the isotropic projection of C, Pa."""
        return float(elastic.isotropic_projection(self.C)[0])

    @property
    def mu(self) -> float:
        """Shear modulus of the isotropic projection of C, Pa."""
        return float(elastic.isotropic_projection(self.C)[1])

    @property
    def anisotropy(self) -> float:
        """Relative distance of C from its isotropic projection (dimensionless)."""
        return float(elastic.anisotropy(self.C))

    @property
    def symmetry_error(self) -> float:
        """``max|C - C^T| / max|C|`` (dimensionless; round-off: C is the energy-consistent tensor,
        symmetric by construction, see :meth:`combine`)."""
        return float(elastic.symmetry_error(self.C))

    def engineering(self) -> dict[str, float | None]:
        """E1, E2, G12 (Pa), nu12, nu21 of C (:func:`toolkit.elastic.engineering_constants`).

        All None when C is singular (e.g. pores that cut the sample).
        """
        keys = ("E1", "E2", "nu12", "nu21", "G12")
        cond = np.linalg.cond(self.C) if np.abs(self.C).max() > 0 else math.inf
        if not cond < 1e12:
            return dict.fromkeys(keys)
        eng = elastic.engineering_constants(self.C)
        return {key: json_number(eng[key]) for key in keys}

    def to_dict(self) -> dict:
        """JSON-ready summary (``rve-toolkit fullfield --json``); non-finite numbers are null."""
        out = {
            "C": self.C.tolist(),
            "k": self.k,
            "mu": self.mu,
            **self.engineering(),
            "anisotropy": self.anisotropy,
            "symmetry_error": self.symmetry_error,
            "iterations": dict(self.iterations),
            "residual": dict(self.residual),
            "seconds": self.seconds,
            "shape": list(self.shape),
            "refine": self.refine,
            "tol": self.tol,
            "reference": {"k": self.reference[0], "mu": self.reference[1]},
            "method": "staggered-grid finite differences, FFT-preconditioned CG",
        }
        if self.plane is not None:
            out["plane"] = self.plane
        out.update(self.meta)
        return out


def subtract_cross_terms(C: np.ndarray, fields: dict, pairs) -> None:
    """C[i, j] -= :func:`cross_term` (u_i, r_j) for each pair of cases (i, j) in ``pairs``, in place;
    ``fields`` maps a case to its (u, r)."""
    for ci, cj in pairs:
        C[CASES.index(ci), CASES.index(cj)] -= cross_term(fields[ci][0], fields[cj][1])


def cross_term(u: np.ndarray, r: np.ndarray) -> float:
    """``u . r / N`` of a fluctuation and a residual field (Pa when ``r`` is): what turns the mean
    stress of one load case into the energy-consistent entry of C against another.

    With ``r_j = b_j - A u_j`` the true residual of case j, ``<e_i C e_j> = E_i . <s_j> - u_i . r_j / N``
    exactly (B^T s_j = -r_j); its error is ``d_i . A d_j / N`` for the errors ``d`` of the
    fluctuations, second order in the residual, where the mean stress alone is first order.
    """
    return float(np.einsum("i,i->", u.ravel(), r.ravel())) / (u.size // 2)
