"""Analytic estimates of a composition: PSCM, Voigt/Reuss, Hashin-Shtrikman-Walpole, Mori-Tanaka.

One function, :func:`analytic_estimates`, gathers every closed-form or semi-analytic estimate the
toolkit reports for a set of phases, so the CLI, the end-to-end run and scripts use one code path.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from toolkit import elastic
from toolkit._util import json_number
from toolkit.meanfield import pscm

__all__ = ["Estimates", "analytic_estimates", "default_matrix"]


@dataclass(frozen=True)
class Estimates:
    """Effective 2D moduli of one composition (Pa), all under one plane interpretation.

    ``k`` and ``mu`` are the PSCM estimate; ``bounds`` maps voigt, reuss, hs_lower, hs_upper to
    (k, mu); ``mori_tanaka`` is (k, mu) with the phase ``matrix`` as matrix.
    """

    names: tuple[str, ...]
    fractions: tuple[float, ...]
    bulk: tuple[float, ...]
    shear: tuple[float, ...]
    plane: str
    k: float
    mu: float
    bounds: dict[str, tuple[float, float]]
    matrix: str
    mori_tanaka: tuple[float, float]

    @property
    def C(self) -> np.ndarray:
        """PSCM stiffness, (3, 3) Voigt (xx, yy, xy; engineering shear), Pa."""
        return elastic.stiffness_2d(self.k, self.mu)

    def to_dict(self) -> dict:
        """The JSON form printed by ``rve-toolkit pscm --json``."""
        reading = elastic.plane_reading(self.k, self.mu, self.plane)
        e2, nu2 = elastic.E_nu_2d(self.k, self.mu)
        return {
            "k": self.k,
            "mu": self.mu,
            "E": json_number(reading["E"]),
            "nu": json_number(reading["nu"]),
            "E2d": json_number(e2),
            "nu2d": json_number(nu2),
            "C": self.C.tolist(),
            "plane": self.plane,
            "bounds": {name: {"k": k, "mu": mu} for name, (k, mu) in self.bounds.items()},
            "mori_tanaka": {"matrix": self.matrix, "k": self.mori_tanaka[0], "mu": self.mori_tanaka[1]},
            "phases": {
                n: {"fraction": f, "k": k, "mu": m}
                for n, f, k, m in zip(self.names, self.fractions, self.bulk, self.shear, strict=True)
            },
        }




def default_matrix(fractions: Sequence[float], shear: Sequence[float]) -> int:
    """Index of the matrix phase for Mori-Tanaka: the solid phase with the largest fraction."""
    solid = [(f if m > 0 else -1.0) for f, m in zip(fractions, shear, strict=True)]
    return int(np.argmax(solid))


def analytic_estimates(
    names: Sequence[str],
    fractions: Sequence[float],
    bulk: Sequence[float],
    shear: Sequence[float],
    *,
    plane: str,
    matrix: str | None = None,
) -> Estimates:
    """All analytic estimates of one composition.

    Parameters
    ----------
    names : sequence of str
        Phase names, in the order of the other arguments.
    fractions : (n,) array_like
        Area fractions (sum 1).
    bulk, shear : (n,) array_like
        2D area bulk modulus k and shear modulus mu of each phase, Pa, under ``plane``.
    plane : {"strain", "stress"}
        The plane interpretation the 2D moduli carry (recorded, used for the 3D reading).
    matrix : str, optional
        Matrix phase of the Mori-Tanaka estimate; default :func:`default_matrix`.
    """
    f = np.asarray(fractions, float)
    kb = np.asarray(bulk, float)
    mb = np.asarray(shear, float)
    k, mu = pscm.pscm(f, kb, mb)
    hs = pscm.hashin_shtrikman(f, kb, mb)
    bounds = {
        "voigt": tuple(map(float, pscm.voigt(f, kb, mb))),
        "reuss": tuple(map(float, pscm.reuss(f, kb, mb))),
        "hs_lower": tuple(map(float, hs["lower"])),
        "hs_upper": tuple(map(float, hs["upper"])),
    }
    m = list(names).index(matrix) if matrix is not None else default_matrix(f, mb)
    mt = tuple(map(float, pscm.mori_tanaka(f, kb, mb, matrix=m)))
    return Estimates(
        names=tuple(names),
        fractions=tuple(map(float, f)),
        bulk=tuple(map(float, kb)),
        shear=tuple(map(float, mb)),
        plane=plane,
        k=float(k),
        mu=float(mu),
        bounds=bounds,
        matrix=names[m],
        mori_tanaka=mt,
    )
