"""The packing's parameters: :class:`PackingSpec`, validated user input.

A case file's ``[packing]`` table (:meth:`toolkit.inputs.case.Case.packing_spec`, with the CLI
overrides) or a script gives these; :func:`toolkit.packing.generate.make_packing` makes the
packing from them. Its own module, in :mod:`toolkit.inputs`, because it is input to check before
any work starts, and reading a case must not import the packing generator (LAMMPS, MPI).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from toolkit.errors import ParameterError
from toolkit.inputs.params import check_int, check_number, check_particles, check_seed

__all__ = ["PackingSpec", "MAX_SIZE_RATIO", "FTOL_MIN", "SIZINGS"]

#: the ``[packing] sizing`` values (:mod:`toolkit.packing.sizing`)
SIZINGS = ("uniform", "adaptive")


#: Largest r_max / r_min of a packing (typical rock-like packings: 1.2 - 3).
MAX_SIZE_RATIO = 10.0
#: Smallest FIRE force tolerance that round-off lets the quench reach (reduced units).
FTOL_MIN = 1e-10


@dataclass(frozen=True)
class PackingSpec:
    """Parameters of a packing.

    Attributes
    ----------
    n : int
        Number of disks, in [50, 2^31 - 1] (:data:`toolkit.inputs.params.MAX_PARTICLES`). Default 16,000,
        the scale of the method's reference DEM.
    size : (Lx, Ly)
        Periodic cell = sample size, m.
    size_ratio : float
        r_max / r_min, in [1, 10]; radii uniform in [r_min, r_max].
    seed : int
        Seed of the insertion (numpy Generator), in [1, 2^31 - 1] (:data:`toolkit.inputs.params.SEED_MAX`).
        Same seed and rank count: identical packing.
    fraction : float
        Solid fraction at insertion, in (0.5, 0.9]; sets the nominal disk size together with n.
        The final fraction is the jamming fraction of the protocol (~0.84 for size ratio 1.66).
    bond_tolerance : float
        Pairs with gap <= bond_tolerance x the smaller radius (after each disk's shrink by its own
        largest overlap) are bonded; 0.017 gives ~4.16 bonds per disk.
    target_overlap : float
        Mean contact overlap (in mean radii) at which compression stops.
    ftol : float
        FIRE force tolerance: the root mean square of the disks' net forces at which a quench
        stops (the first, far from jamming, stops at 10 x ftol), in units of the contact
        stiffness x mean radius; in [1e-10, target_overlap). The default 8e-6 is the RMS at which
        the former largest-force tolerance 1e-4 ended at 16,000 disks
        (:data:`toolkit.packing.generate.FORCE_NORM`).
    sizing : str
        ``"uniform"``: the method's random packing, one size distribution everywhere.
        ``"adaptive"``: the local disk size follows the image's size field
        (:mod:`toolkit.packing.sizing`): small disks at stiffness boundaries, up to ``size_range``
        times larger far from them, the local size changing by at most ``grading`` radii per
        radius of distance; boundaries are phase edges whose moduli differ by the relative
        ``contrast`` or more. The field itself (``field``) is made from the image by
        :func:`toolkit.pipeline.stages.sized_spec`.
    grading, size_range, contrast : float
        The adaptive field's parameters, in (0, 1], [1, 10] and (0, 1].
    field : SizeField or None
        The adaptive packing's size field (not a case-file key); its digest is part of the cache key.
    """

    n: int = 16000
    size: tuple[float, float] = (0.02, 0.02)
    size_ratio: float = 1.66
    seed: int = 1
    fraction: float = 0.85
    bond_tolerance: float = 0.017
    target_overlap: float = 5e-4
    ftol: float = 8e-6
    max_secant: int = 12
    sizing: str = "uniform"
    grading: float = 0.2
    size_range: float = 3.0
    contrast: float = 0.5
    field: object = None

    def validate(self) -> None:
        """Raise :class:`~toolkit.errors.ParameterError` naming the first invalid field.

        The parameter names are the case file's ``[packing]`` keys (``particles`` for ``n``).
        """
        check_particles(self.n)
        check_seed(self.seed)
        # wider size ratios are not rock-like and cost ~ratio^2 neighbours per small disk
        check_number("size_ratio", self.size_ratio, 1.0, MAX_SIZE_RATIO)
        check_number("fraction", self.fraction, 0.5, 0.9, lo_open=True)
        if len(self.size) != 2 or not all(
            isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in self.size
        ):
            raise ParameterError("size", list(self.size), "must be two positive lengths (m)")
        check_number("bond_tolerance", self.bond_tolerance, 0.0, 0.5)
        check_number("target_overlap", self.target_overlap, 0.0, 0.05, lo_open=True, hi_open=True)
        # FIRE stops when the RMS force is below ftol (contact stiffness 1, mean radius 1): at
        # or above the mean contact force (= target_overlap) the quench stops out of balance;
        # below FTOL_MIN the forces' round-off (~1e-16 x coordinates ~ sqrt(N)) can hide it.
        if not (isinstance(self.ftol, (int, float)) and FTOL_MIN <= self.ftol < self.target_overlap):
            raise ParameterError(
                "ftol",
                self.ftol,
                f"must be a finite number in [{FTOL_MIN:g}, target_overlap={self.target_overlap:g}) "
                "(FIRE force tolerance, in contact stiffness x mean radius)",
            )
        check_int("max_secant", self.max_secant, 1, 1000)
        if self.sizing not in SIZINGS:
            raise ParameterError("sizing", self.sizing, f"must be one of {', '.join(SIZINGS)}")
        check_number("grading", self.grading, 0.0, 1.0, lo_open=True)
        check_number("size_range", self.size_range, 1.0, MAX_SIZE_RATIO)
        check_number("contrast", self.contrast, 0.0, 1.0, lo_open=True)
        r_max = self.nominal_radii()[1]
        if not 2 * r_max < min(self.size):
            raise ParameterError(
                "particles",
                self.n,
                f"is too few: a particle (diameter {2 * r_max:.3g} m) is larger than the domain "
                f"{self.size[0]:.3g} m x {self.size[1]:.3g} m; use more particles",
            )

    def nominal_radii(self) -> tuple[float, float, float]:
        """(r_min, r_max, r_mean) in m such that n disks fill ``fraction`` of the cell."""
        s = self.size_ratio
        # radii uniform in [a, s a]: <r> = a (1 + s) / 2, <r^2> = a^2 (1 + s + s^2) / 3
        area = self.size[0] * self.size[1]
        a = math.sqrt(self.fraction * area / (self.n * math.pi * (1 + s + s * s) / 3))
        return a, s * a, a * (1 + s) / 2
