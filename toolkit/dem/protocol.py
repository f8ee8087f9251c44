"""How the load cases are applied and when a relaxation stops: :class:`LoadProtocol`.

Two solvers, one physics (``LoadProtocol.solver``): ``"static"`` (the default for the linear
load cases: the linearised bonded network solved as a sparse system, :mod:`toolkit.dem.solver`,
the solved state written into LAMMPS, which judges it by ``run 0`` and measures the stress,
:mod:`toolkit.dem.static_load`) and ``"dynamics"`` (damped relaxation, below). A scene the linear
static solve does not model (``contacts``) is relaxed by dynamics whatever the choice
(:func:`solver_for`).

The protocol is what a caller chooses (strain amplitude, tolerances, damping fractions, coarse grid)
and what a cache key or a checkpoint records (``asdict(protocol)``); the pipeline, the calibration
and the CLI import it without the network operator or the LAMMPS driver, so it is its own module.
Where the rest of the method lives: the masses, damping and time step in :mod:`toolkit.dem.dynamics`
(from the network's highest frequency, :mod:`toolkit.dem.network`), the relaxation driver and its
coarse-scale corrections in :mod:`toolkit.dem.relax`, the six load cases and the tensor in
:mod:`toolkit.dem.tensor`.

Protocol (why a relaxation takes a few hundred steps at any N)
--------------------------------------------------------------
- **Affine start, density scaling, time step, damping**: see :mod:`toolkit.dem.relax` and
  :mod:`toolkit.dem.dynamics`.
- **Stop criterion** on the physics, evaluated inside LAMMPS every ``check`` steps (``fix halt``,
  so the deck stops the same way when run standalone): (1) the RMS elastic force per disk (total
  force minus the damping force) relative to the typical bond force |e| mean(Kr L), and the RMS
  elastic torque relative to that force times the mean radius, below ``force_tol``; (2) the
  remaining change of the average stress, estimated from its changes d1, d2 over two consecutive
  windows of 3 samples as d2 / (1 - d2/d1) (geometric tail; the ratio is capped at 0.99)
  relative to its norm, below ``tol``. The stresses one and two windows back come from a delay
  line of ``fix ave/time`` (see relax.lmp). A plain window change underestimates slow tails: with
  30 x stiffness contrast it stopped at 1.5e-3 error; the extrapolated estimate at 2e-4.
- **Slow tails** (porous, high-contrast networks: the slowest modes ~100-400 x below omega_max).
  Not converged after 20 checks, the relaxation continues in stages (after 20, 40, 80, 160, 320
  checks); at each stage (1) the delay line samples less often (every 2, 4, then 8 checks), so its
  windows follow the slowest decay, not the faster, underdamped modes that oscillate on a 30-step
  window; (2) the damping is lowered to critical for the tail when the tail is an overdamped,
  monotone decay (rate from d2/d1; never below 0.1 x the initial damping). With fixed 30-step
  windows a 1000:1 contrast (2000 disks, two seeds) stopped with 0.7-4 % error in C (the
  oscillating modes made d2 small at the wrong time); staged, within 2.5e-4 of an exact sparse
  static solve of the same network, at 0.95-1.9 x the steps of the early stop. 25 % pores: 0.8-1.1
  x the steps, error 1.9-2.5e-4 -> 0.2-2e-4; cases converging within 20 checks are unchanged.
  Defaults (tol 3e-4, force_tol 1e-2) gave 0.7e-4-2.7e-4 error in C at stop on 4k-16k packs
  with Ks/Kr 0.1-1, Kb > 0 and phase contrasts 0.1-30. Angles below ~1e-8 rad are noise in
  bpm/rotational (acos); the residual floor is ~2e-5 at e = 1e-4 on random packs and ~1e-3 on
  perfect lattices (where a third of the bonds do not rotate at all), well below force_tol.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.errors import ParameterError

__all__ = ["SOLVERS", "LoadProtocol", "solver_for", "strains"]

#: the solvers of the load cases (:attr:`LoadProtocol.solver`)
SOLVERS = ("static", "dynamics")


@dataclass(frozen=True)
class LoadProtocol:
    """How the load cases are applied and relaxed (defaults: < 0.1 % error in C).

    Attributes
    ----------
    strain : float
        Amplitude e (dimensionless; engineering shear for gxy). Keep ~1e-4: below ~1e-5 the
        acos precision floor of bpm/rotational angles shows (shared/LAMMPS_NOTES.md).
    central : bool
        Run +e and -e and difference them (cancels the second-order geometric term).
    tol : float
        Stop when the estimated remaining relative change of the average stress is below ``tol``
        (and the residuals below ``force_tol``). The estimate extrapolates the changes over two
        consecutive windows of 3 checks geometrically (see the module notes).
    force_tol : float
        Bound on the RMS elastic force per disk relative to the typical bond force, and on the
        RMS elastic torque relative to that force times the mean radius.
    check : int
        Steps between checks (``fix halt`` period). A window is 3 checks (fixed in the deck).
    max_steps : int
        Step limit per relaxation (rounded up to a multiple of ``check``).
    dt_safety : float
        Time step as a fraction of the critical step 2 / omega_max (omega_max: Lanczos estimate of
        the network's highest frequency, see :func:`omega_max_estimate`).
    damping, damping_rot : float
        Translational and rotational damping rate as a fraction of omega_max.
    contacts : bool
        Unbonded pairs in contact interact (``pair_style granular``), else ``pair_style zero``.
    coarse : float
        Spacing of the coarse-correction grid (:mod:`toolkit.dem.coarse`) in mean disk diameters;
        0 relaxes by damped dynamics alone (the standalone deck's way: the steps then grow as
        ~sqrt(N)).
    cycle : int
        Steps of damped dynamics between two coarse corrections.
    solver : {"static", "dynamics"}
        ``"static"``: solve the linearised network (K w = f) and let LAMMPS verify the solved state
        (residual by ``run 0`` against ``force_tol``; damped dynamics finishes from it if it is
        above); ``"dynamics"``: damped relaxation from the affine start. The damping, time step
        and coarse-grid settings above apply to dynamics (and to a static state it must finish).
    """

    strain: float = 1e-4
    central: bool = True
    tol: float = 3e-4
    force_tol: float = 1e-2
    check: int = 10
    max_steps: int = 20000
    dt_safety: float = 0.9
    damping: float = 0.05
    damping_rot: float = 0.05
    contacts: bool = False
    coarse: float = 4.0
    cycle: int = 50
    solver: str = "static"

    def __post_init__(self):
        from toolkit.inputs.params import FORCE_TOL_RANGE, STRAIN_RANGE, TOL_RANGE, TOL_WHY, check_number

        lo, hi = STRAIN_RANGE
        if isinstance(self.strain, (int, float)) and not isinstance(self.strain, bool) and self.strain > hi:
            raise ParameterError("strain", self.strain, f"must be small (<= {hi:g}) for a linear response")
        check_number("strain", self.strain, lo, hi, why=" (strain amplitude)")
        if self.solver not in SOLVERS:
            raise ParameterError("solver", self.solver, f"must be one of {', '.join(SOLVERS)}")
        check_number("tol", self.tol, *TOL_RANGE, why=TOL_WHY)
        check_number("force_tol", self.force_tol, *FORCE_TOL_RANGE, why=" (residual force per bond force)")
        check_number("dt_safety", self.dt_safety, 0.0, 1.0, lo_open=True, hi_open=True)
        for name in ("damping", "damping_rot"):
            check_number(name, getattr(self, name), 0.0, 1.0, hi_open=True, why=" (fraction of omega_max)")
        if not (isinstance(self.coarse, (int, float)) and (self.coarse == 0 or 1 <= self.coarse < np.inf)):
            raise ParameterError(
                "coarse", self.coarse, "must be 0 (off) or a finite grid spacing >= 1 mean diameter"
            )
        for name in ("check", "max_steps", "cycle"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ParameterError(name, value, "must be an integer >= 1")
        if self.max_steps < 6 * self.check:
            raise ParameterError(
                "max_steps",
                self.max_steps,
                f"must be >= 6 * check = {6 * self.check} (two windows of 3 checks)",
            )

    @property
    def step_limit(self) -> int:
        return -(-self.max_steps // self.check) * self.check


def solver_for(protocol: LoadProtocol) -> tuple[str, str | None]:
    """The solver the load cases run with, and why it is not the protocol's choice (else None).

    ``contacts``: unbonded pairs interact through a pair style the linear static operator does not
    hold, so the cases are relaxed by dynamics.
    """
    if protocol.solver == "static" and protocol.contacts:
        return "dynamics", "contacts between unbonded disks are not in the linear static operator"
    return protocol.solver, None


def strains(protocol: LoadProtocol) -> tuple[float, ...]:
    """The strains every load case runs at: +e and -e (``central``), or +e alone."""
    return (protocol.strain, -protocol.strain) if protocol.central else (protocol.strain,)
