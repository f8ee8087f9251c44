"""Load a bonded packing in 2D and relax it: the DEM half of the method.

From a :class:`~toolkit.packing_store.Packing` and per-phase
:class:`~toolkit.coefficients.Coefficients`, :func:`effective_tensor` writes a run folder (the decks
``load.lmp`` and ``relax.lmp``, the data file, the generated ``system.lmp``, ``run_lmp.sh``), runs
the three load cases exx, eyy, gxy at +e and -e through the LAMMPS Python interface, reads the
stress from per-atom virials and returns an :class:`~toolkit.stress.EffectiveTensor`. The six
relaxations share one LAMMPS instance (one ``read_data``): ``relax.lmp`` restores the unstrained
reference exactly before each, and a fresh ``lmp -in load.lmp`` of any one case gives the same
stress to round-off (``tests/test_decks.py``; a slow, staged one in ``tests/test_hard_cases.py``): every
relaxation starts at a multiple of 8 checks, so the delay line samples at the same relative steps.

Protocol (why a relaxation takes ~100 steps)
--------------------------------------------
- **Affine start.** Each relaxation starts from the unstrained bonded reference with the strain
  applied through the box with ``remap`` (``change_box``): every disk starts at its affine
  position, and for gxy every disk also starts rotated by the macroscopic spin -e/2. Only the
  non-affine fluctuation has to relax.
- **Density scaling.** The answer is static, so inertia is free. Every disk of a phase gets the
  same mass, the mean local stiffness its disks see (translation: sum of Kr + Ks over its bonds;
  rotation: sum of Ks L^2/4 + Kb over the disc inertia factor R^2/2), so every phase has about
  the same local frequency (1 rad/s; the unit of time is arbitrary). Disk inertia is the disc's,
  m R^2 / 2 (``fix nve/bpm/sphere disc``).
- **Time step** ``dt_safety * 2 / omega_max``: the critical step of the stiffest bond on the
  lightest disk, computed for the whole network. omega_max is the top eigenvalue of
  M^-1/2 K M^-1/2 (Lanczos, :func:`omega_max_estimate`), K the exact linearised bpm/rotational
  stiffness with the shear-rotation coupling (:func:`bond_stiffness_matrices`); the Gershgorin
  bound :func:`omega_max_bound` caps it. The bound alone is 1.3-1.6 x too high on random
  packings and would cost as many extra steps.
- **Damping** at a rate ``damping * omega_max`` (default 0.05) for translation, ``fix viscous``
  with gamma = rate x m per phase (the same rate for every disk), and for rotation,
  ``fix viscous/sphere`` with ``damping_rot * omega_max * m <R^2>/2``. Measured on a 4k-disk
  pack (steps of one relaxation to stay below 1e-3 / 1e-4 error in C): rate 0.02: 85/220,
  0.03: 55/125, 0.05: 30/90, 0.08: 30/130, 0.1: 85/435 (with the Gershgorin step), no damping:
  never. 0.05 omega_max is near-critical for the slow non-affine modes; the highest modes stay
  underdamped but carry almost no stress.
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
- **Failures are errors.** Reaching ``max_steps`` raises :class:`~toolkit.errors.ConvergenceError`
  naming the residuals reached; kinetic energy above the elastic energy the strain step put in
  (impossible with damping) or NaN raises it as an instability; lost atoms are a LAMMPS error.

Under MPI every rank runs the same calls; rank 0 writes the run folder, all ranks read it after a
barrier, and every reduction (stress, residuals) is an allreduce, so all ranks return the same
tensor.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import decks
from .coefficients import BondStiffness, Coefficients
from .errors import ConvergenceError, EngineError, InputError
from .packing_store import Packing, bond_pair_types, write_data
from .stress import CASES, EffectiveTensor, LoadRun, average_stress, stiffness_from_cases, tension_positive

__all__ = [
    "LoadProtocol",
    "Dynamics",
    "packing_types",
    "bond_vectors",
    "bond_stiffness_matrices",
    "omega_max_bound",
    "omega_max_estimate",
    "plan_dynamics",
    "write_run_folder",
    "setup_engine",
    "relax_case",
    "run_case",
    "effective_tensor",
    "triangular_lattice",
    "lattice_stiffness",
]

log = logging.getLogger(__name__)

#: LAMMPS errors that mean the dynamics blew up (disks moved by more than the ghost cutoff).
_BLOWUP = ("Bond atoms", "Lost atoms", "Out of range atoms", "Non-numeric atom coords", "BPM bond broke")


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

    def __post_init__(self):
        positive = {
            "strain": self.strain,
            "tol": self.tol,
            "force_tol": self.force_tol,
            "dt_safety": self.dt_safety,
        }
        for name, value in positive.items():
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise InputError(f"protocol: {name}={value!r} must be > 0")
        if self.dt_safety >= 1.0:
            raise InputError(
                f"protocol: dt_safety={self.dt_safety} must be < 1 (fraction of the critical step)"
            )
        for name in ("damping", "damping_rot"):
            value = getattr(self, name)
            if not (0 <= value < 1):
                raise InputError(f"protocol: {name}={value} must be in [0, 1) (fraction of omega_max)")
        for name in ("check", "max_steps"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise InputError(f"protocol: {name}={value!r} must be an integer >= 1")
        if self.max_steps < 6 * self.check:
            raise InputError(
                f"protocol: max_steps={self.max_steps} must be >= 6 * check = {6 * self.check} "
                f"(two windows of 3 checks)"
            )
        if self.strain > 1e-2:
            raise InputError(f"protocol: strain={self.strain} must be small (<= 1e-2) for a linear response")

    @property
    def step_limit(self) -> int:
        return -(-self.max_steps // self.check) * self.check


@dataclass(frozen=True)
class Dynamics:
    """Masses, damping and time step of the relaxation (see the module notes).

    Attributes
    ----------
    masses : tuple of float
        Mass of every disk of atom type 1, 2, ..., kg per unit thickness (density-scaled).
    gamma_t, gamma_r : tuple of float
        Per atom type: ``fix viscous`` coefficient (kg/s) and ``fix viscous/sphere`` coefficient
        (kg m^2/s).
    timestep : float
        s (in the time unit the density scaling sets: the local frequency is ~1 rad/s).
    omega_max, omega_bound : float
        Highest angular frequency of the network (Lanczos) and its Gershgorin bound, rad/s.
    """

    masses: tuple[float, ...]
    gamma_t: tuple[float, ...]
    gamma_r: tuple[float, ...]
    timestep: float
    omega_max: float
    omega_bound: float


# -- packing geometry ----------------------------------------------------------------------------


def packing_types(packing: Packing) -> tuple[np.ndarray, int, tuple[str, ...]]:
    """LAMMPS atom types (1-based) per disk, number of phases, phase names, as write_data uses them.

    An untagged packing (phase -1 or no phase names) is one phase, all atoms of type 1.
    """
    tagged = packing.phase.min(initial=0) >= 0 and len(packing.phase_names) > 0
    if tagged:
        if packing.phase.max(initial=0) >= len(packing.phase_names):
            raise InputError(
                f"packing: phase index {packing.phase.max()} but only {len(packing.phase_names)} phase names"
            )
        return packing.phase.astype(np.int64) + 1, len(packing.phase_names), tuple(packing.phase_names)
    return np.ones(packing.n, np.int64), 1, ()


def bond_vectors(packing: Packing) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-image bond vectors x_i - x_j, (M, 2) m, and lengths (M,) m."""
    lx, ly = packing.lengths
    i, j = packing.bonds[:, 0], packing.bonds[:, 1]
    d = np.column_stack([packing.x[i] - packing.x[j], packing.y[i] - packing.y[j]])
    d -= np.array([lx, ly]) * np.round(d / np.array([lx, ly]))
    return d, np.hypot(d[:, 0], d[:, 1])


def bond_stiffness_matrices(d: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Stiffness matrix of each bond on (u1x, u1y, theta1, u2x, u2y, theta2), (M, 6, 6).

    Linearised bpm/rotational in 2D, bond vector d = x1 - x2 = L n, t = e_z x n:
    normal stretch h.q = (u1 - u2).n with stiffness Kr; shear displacement at the bond centre
    g.q = (u1 - u2).t - L/2 (theta1 + theta2) with stiffness Ks; bending b.q = theta1 - theta2
    with stiffness Kb. K = Kr h h^T + Ks g g^T + Kb b b^T.

    Parameters
    ----------
    d : (M, 2) ndarray
        Bond vectors, m.
    k : (M, 3) ndarray
        Kr, Ks (N/m), Kb (N m/rad) per bond.
    """
    L = np.hypot(d[:, 0], d[:, 1])
    n = d / L[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    z = np.zeros(len(L))
    h = np.column_stack([n[:, 0], n[:, 1], z, -n[:, 0], -n[:, 1], z])
    g = np.column_stack([t[:, 0], t[:, 1], -L / 2, -t[:, 0], -t[:, 1], -L / 2])
    b = np.zeros((len(L), 6))
    b[:, 2], b[:, 5] = 1.0, -1.0
    return (
        k[:, 0, None, None] * h[:, :, None] * h[:, None, :]
        + k[:, 1, None, None] * g[:, :, None] * g[:, None, :]
        + k[:, 2, None, None] * b[:, :, None] * b[:, None, :]
    )


def _assembled(packing: Packing, k: np.ndarray, mass: np.ndarray, inertia: np.ndarray):
    """Bond stiffness blocks (M, 6, 6), their DOF indices (M, 6), and the DOF weights M^-1/2 (3N,)."""
    if not len(packing.bonds):
        raise InputError("packing has no bonds: nothing to load")
    d, _ = bond_vectors(packing)
    K = bond_stiffness_matrices(d, k)
    i, j = packing.bonds[:, 0], packing.bonds[:, 1]
    dof = np.column_stack([3 * i, 3 * i + 1, 3 * i + 2, 3 * j, 3 * j + 1, 3 * j + 2])
    w = np.column_stack([mass, mass, inertia]).ravel() ** -0.5
    return K, dof, w


def omega_max_bound(packing: Packing, k: np.ndarray, mass: np.ndarray, inertia: np.ndarray) -> float:
    """Upper bound of the highest angular frequency of the bonded network, rad/s.

    Gershgorin's theorem on M^-1/2 K M^-1/2 (K the assembled bond stiffness of
    :func:`bond_stiffness_matrices`, M the disk masses and disc inertias): the largest
    eigenvalue is at most the largest absolute row sum. Blocks of different bonds are summed in
    absolute value, which only loosens the bound (measured 1.3-1.6 x the true value on random
    packings).

    Parameters
    ----------
    packing : Packing
    k : (M, 3) ndarray
        Kr, Ks, Kb per bond.
    mass, inertia : (N,) ndarray
        kg and kg m^2 (per unit thickness).
    """
    K, dof, w = _assembled(packing, k, mass, inertia)
    H = np.abs(K) * w[dof][:, :, None] * w[dof][:, None, :]
    total = np.zeros(3 * packing.n)
    np.add.at(total, dof, H.sum(axis=2))
    return float(np.sqrt(total.max()))


def omega_max_estimate(packing: Packing, k: np.ndarray, mass: np.ndarray, inertia: np.ndarray) -> float:
    """Highest angular frequency of the bonded network (Lanczos on M^-1/2 K M^-1/2), rad/s.

    Deterministic (fixed start vector), accurate to ~1e-3 (ARPACK tol 1e-2 on the eigenvalue;
    measured within 0.05 % at 4k-64k disks, ~1 s at 64k) and capped by :func:`omega_max_bound`.
    Lanczos approaches the top eigenvalue from below, which the time step's safety factor covers.
    """
    import scipy.sparse as sparse
    from scipy.sparse.linalg import ArpackNoConvergence, eigsh

    bound = omega_max_bound(packing, k, mass, inertia)
    K, dof, w = _assembled(packing, k, mass, inertia)
    rows = np.repeat(dof, 6, axis=1).ravel()
    cols = np.tile(dof, (1, 6)).ravel()
    vals = (K * w[dof][:, :, None] * w[dof][:, None, :]).ravel()
    H = sparse.csr_matrix((vals, (rows, cols)), shape=(3 * packing.n, 3 * packing.n))
    v0 = np.random.default_rng(0).standard_normal(3 * packing.n)
    try:
        lam = eigsh(H, k=1, which="LA", v0=v0, tol=1e-2, return_eigenvectors=False, maxiter=5000)[0]
    except ArpackNoConvergence:  # pragma: no cover - fall back to the bound
        return bound
    return float(min(np.sqrt(max(lam, 0.0)), bound))


def _bond_k(packing: Packing, types: list[BondStiffness]) -> np.ndarray:
    _, n_phases, names = packing_types(packing)
    if names:
        bt = bond_pair_types(packing.phase, packing.bonds, n_phases)
    else:
        bt = np.ones(len(packing.bonds), np.int64)
    table = np.array([t.as_tuple() for t in types])
    return table[bt - 1]


def plan_dynamics(packing: Packing, bond_types: list[BondStiffness], protocol: LoadProtocol) -> Dynamics:
    """Density-scaled masses, damping and time step for relaxing ``packing`` (module notes)."""
    atom_type, n_types, _ = packing_types(packing)
    k = _bond_k(packing, bond_types)
    _, L = bond_vectors(packing)
    r = packing.radius
    i, j = packing.bonds[:, 0], packing.bonds[:, 1]
    # local stiffness each disk sees: translation trace Kr + Ks, rotation Ks L^2/4 + Kb over I/m = R^2/2
    kt = np.bincount(i, k[:, 0] + k[:, 1], packing.n) + np.bincount(j, k[:, 0] + k[:, 1], packing.n)
    kr_ = k[:, 1] * L**2 / 4 + k[:, 2]
    krot = (np.bincount(i, kr_, packing.n) + np.bincount(j, kr_, packing.n)) / (0.5 * r**2)
    local = np.maximum(kt, krot)
    bonded = local > 0
    # omega0 = 1 rad/s: m = stiffness / omega0^2; a phase without bonded disks gets the mean
    masses = np.full(n_types, float(local[bonded].mean()) if bonded.any() else 1.0)
    for t in range(1, n_types + 1):
        sel = (atom_type == t) & bonded
        if sel.any():
            masses[t - 1] = float(local[sel].mean())
    m = masses[atom_type - 1]
    inertia = 0.5 * m * r**2
    omega = omega_max_estimate(packing, k, m, inertia)
    bound = omega_max_bound(packing, k, m, inertia)
    dt = protocol.dt_safety * 2.0 / omega
    gamma_t = tuple(float(protocol.damping * omega * mt) for mt in masses)
    r2 = np.array(
        [
            np.mean(r[atom_type == t] ** 2) if (atom_type == t).any() else np.mean(r**2)
            for t in range(1, n_types + 1)
        ]
    )
    # fix viscous/sphere is per type, so the rate is damping_rot * omega * <R^2> / R^2 per disk; cap it
    # at 0.5 / dt for the smallest disk of the type (explicit damping needs rate * dt < 2)
    r2_min = np.array(
        [
            np.min(r[atom_type == t] ** 2) if (atom_type == t).any() else q
            for t, q in zip(range(1, n_types + 1), r2, strict=True)
        ]
    )
    gamma_r = tuple(
        float(min(protocol.damping_rot * omega * q, 0.5 / dt * q_min) * mt * 0.5)
        for mt, q, q_min in zip(masses, r2, r2_min, strict=True)
    )
    return Dynamics(tuple(float(x) for x in masses), gamma_t, gamma_r, float(dt), omega, bound)


def system_settings(packing: Packing, coefficients: Coefficients, protocol: LoadProtocol) -> tuple:
    """(SystemSettings, Dynamics) for ``packing`` with ``coefficients`` under ``protocol``."""
    atom_type, n_types, names = packing_types(packing)
    bond_types = coefficients.for_packing(names)
    if names:
        labels = [f"{names[a]}-{names[b]}" for a in range(n_types) for b in range(a, n_types)]
        atom_labels = list(names)
    else:
        only = next(iter(coefficients.phases))
        labels, atom_labels = [f"{only}-{only}"], [only]
    dyn = plan_dynamics(packing, bond_types, protocol)
    k = _bond_k(packing, bond_types)
    _, L = bond_vectors(packing)
    settings = decks.SystemSettings(
        bond_types=bond_types,
        bond_labels=labels,
        masses=dyn.masses,
        gamma_t=dyn.gamma_t,
        gamma_r=dyn.gamma_r,
        timestep=dyn.timestep,
        pair_cutoff=1.02 * float(L.max()),
        skin=0.1 * float(packing.radius.mean()),
        comm_cutoff=1.5 * float(L.max()) + 0.1 * float(packing.radius.mean()),
        kl_mean=float(np.mean(k[:, 0] * L)),
        e_scale=float(np.sum(0.5 * (k[:, 0] + k[:, 1]) * L**2)),
        r_mean=float(packing.radius.mean()),
        contacts=protocol.contacts,
        atom_labels=atom_labels,
        damping_rate=protocol.damping,
        damping_step=protocol.damping * dyn.omega_max * dyn.timestep,
        notes={
            "omega_max": dyn.omega_max,
            "omega_max_bound": dyn.omega_bound,
            "dt_safety": protocol.dt_safety,
            "damping": protocol.damping,
            "damping_rot": protocol.damping_rot,
        },
    )
    return settings, dyn


# -- run folder ----------------------------------------------------------------------------------


def _strains(protocol: LoadProtocol) -> tuple[float, ...]:
    return (protocol.strain, -protocol.strain) if protocol.central else (protocol.strain,)


def write_run_folder(
    folder: str | os.PathLike, packing: Packing, coefficients: Coefficients, protocol: LoadProtocol
):
    """Write load.lmp, relax.lmp, packing.data, system.lmp and run_lmp.sh into ``folder`` (rank 0 only).

    Returns the :class:`Dynamics` used.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    settings, dyn = system_settings(packing, coefficients, protocol)
    write_data(folder / "packing.data", packing)
    (folder / "system.lmp").write_text(decks.render_system(settings))
    deck = decks.render_deck(
        "load",
        tol=protocol.tol,
        force_tol=protocol.force_tol,
        check=protocol.check,
        max_steps=protocol.step_limit,
        strain=protocol.strain,
    )
    (folder / "load.lmp").write_text(deck)
    (folder / "relax.lmp").write_text(decks.template_path("relax").read_text())
    (folder / "relax_stage.lmp").write_text(decks.template_path("relax_stage").read_text())
    lines = [
        "#!/bin/sh",
        "# the relaxations toolkit.loading ran, with the wheel's lmp executable",
        'cd "$(dirname "$0")"',
    ]
    for case in CASES:
        for e in _strains(protocol):
            lines.append(
                f"lmp -in load.lmp -var case {case} -var strain {e:.17g} -log log.{case}{e:+.0e}.lammps"
            )
    (folder / "run_lmp.sh").write_text("\n".join(lines) + "\n")
    return dyn


# -- running -------------------------------------------------------------------------------------


def setup_engine(engine, folder: str | os.PathLike) -> float:
    """Run ``load.lmp`` of ``folder`` in ``engine`` without its relaxation: packing, reference, fixes.

    Returns the wall time, s. All ranks of the engine call it.
    """
    folder = Path(folder)
    engine.comm.Barrier()
    t0 = time.perf_counter()
    engine.run_deck(
        folder / "load.lmp",
        variables={
            "data": folder / "packing.data",
            "system": folder / "system.lmp",
            "stage_file": folder / "relax_stage.lmp",
            "relax": "no",
        },
    )
    engine.comm.Barrier()
    return time.perf_counter() - t0


def relax_case(
    engine, folder: str | os.PathLike, case: str, strain: float, protocol: LoadProtocol
) -> LoadRun:
    """Run ``relax.lmp`` of ``folder`` in a set-up ``engine`` (:func:`setup_engine`); check the result.

    Any number of relaxations may follow one setup: each starts from the restored reference.

    Raises
    ------
    ConvergenceError
        Step limit reached (message gives the residuals reached), or the run became unstable.
    """
    from .engine import load_lammps

    lammps = load_lammps()
    folder = Path(folder)
    for name in ("case", "strain"):  # index variables: redefining needs a delete first
        engine.command(f"variable {name} delete", where="relax_case")
    engine.comm.Barrier()
    t0 = time.perf_counter()
    where = f"load case {case} at strain {strain:+.3g}"
    try:
        engine.run_deck(folder / "relax.lmp", variables={"case": case, "strain": repr(float(strain))})
    except EngineError as exc:
        if any(sign in str(exc) for sign in _BLOWUP):
            raise ConvergenceError(
                f"{where}: unstable (disks flew apart before the first check): {exc}; the time step is "
                f"too large for the stiffest bond: lower dt_safety ({protocol.dt_safety})"
            ) from exc
        raise
    engine.comm.Barrier()
    seconds = time.perf_counter() - t0
    lmp = engine.lmp
    steps = int(lmp.extract_global("ntimestep")) - int(round(float(lmp.extract_variable("step0"))))
    var = {
        name: float(lmp.extract_variable(name))
        for name in (
            "res_f",
            "res_t",
            "err_est",
            "converged",
            "unstable",
            "e_kin",
            "sxx",
            "syy",
            "sxy",
            "dscale",
            "period",
        )
    }
    if var["unstable"] > 0.5:
        raise ConvergenceError(
            f"{where}: unstable at step {steps}: kinetic energy {var['e_kin']:.3g} J exceeds the energy the "
            f"strain step put in (or is NaN); the time step is too large for the stiffest bond: lower "
            f"dt_safety ({protocol.dt_safety}) or the damping ({protocol.damping}, {protocol.damping_rot})"
        )
    if var["converged"] < 0.5:
        raise ConvergenceError(
            f"{where}: did not converge in {steps} steps: residual force {var['res_f']:.3g} and torque "
            f"{var['res_t']:.3g} (tolerance {protocol.force_tol:g}), stress error estimate "
            f"{var['err_est']:.3g} (tolerance {protocol.tol:g}); raise max_steps ({protocol.step_limit}) "
            f"or loosen the tolerances"
        )
    log.debug(
        "%s: final damping %.3g x the initial, stop-criterion sampling every %d steps",
        where,
        var["dscale"],
        int(var["period"]),
    )
    nlocal = int(lmp.extract_global("nlocal"))
    satom = lmp.numpy.extract_compute("satom", lammps.LMP_STYLE_ATOM, lammps.LMP_TYPE_ARRAY)
    area = float(lmp.get_thermo("vol"))  # current (strained) cell area: Cauchy stress, as compute pressure
    sigma = average_stress(np.asarray(satom)[:nlocal] if nlocal else np.zeros((0, 6)), area, comm=engine.comm)
    pvir = np.asarray(lmp.numpy.extract_compute("pvir", lammps.LMP_STYLE_GLOBAL, lammps.LMP_TYPE_VECTOR))
    from_pressure = tension_positive(pvir[[0, 1, 3]])
    scale = max(float(np.abs(sigma).max()), 1e-300)
    check = float(np.abs(sigma - from_pressure).max() / scale)
    return LoadRun(
        case=case,
        strain=float(strain),
        steps=steps,
        residual_force=var["res_f"],
        residual_torque=var["res_t"],
        stress_error=var["err_est"],
        stress=tuple(float(s) for s in sigma),
        pressure_check=check,
        seconds=seconds,
    )


def run_case(engine, folder: str | os.PathLike, case: str, strain: float, protocol: LoadProtocol) -> LoadRun:
    """Set up a fresh ``engine`` from ``folder`` and run one relaxation (what ``lmp -in load.lmp`` does)."""
    setup_engine(engine, folder)
    return relax_case(engine, folder, case, strain, protocol)


def effective_tensor(
    packing: Packing,
    coefficients: Coefficients,
    *,
    protocol: LoadProtocol | None = None,
    out: str | os.PathLike | None = None,
    comm=None,
    plane: str = "strain",
    cases: tuple[str, ...] = CASES,
    progress=None,
    completed: Sequence[LoadRun] = (),
) -> EffectiveTensor:
    """Effective 2D stiffness of a bonded packing from the three DEM load cases.

    Parameters
    ----------
    packing : Packing
        Bonded, periodic; tagged (phase names) or untagged (one phase).
    coefficients : Coefficients
        Per-phase Kr, Ks, Kb (per unit thickness); bonds between phases use the series rule.
    protocol : LoadProtocol, optional
        Strain amplitude, tolerance, damping... (defaults: < 0.1 % error in C).
    out : path-like, optional
        Run folder to keep (deck, data file, system file, run_lmp.sh); default a temporary one,
        removed afterwards.
    comm : mpi4py communicator, optional
        Default ``MPI.COMM_WORLD``; every rank must call this function.
    plane : {"strain", "stress"}
        Interpretation of the 2D moduli for the 3D reading in the result.
    progress : callable, optional
        ``progress(run, done, total)`` after each relaxation (a :class:`LoadRun`; ``done`` of ``total``
        relaxations finished), on every rank.
    completed : sequence of LoadRun, optional
        Relaxations already done (a checkpoint of an interrupted run of the same packing, coefficients
        and protocol): they are not run again. Each relaxation starts from the restored reference, so
        skipping some does not change the others.

    Returns
    -------
    EffectiveTensor
        C (Pa, Voigt xx yy xy, engineering shear), with per-run steps, residuals and timings.
    """
    from .engine import Engine, mpi_comm

    protocol = protocol or LoadProtocol()
    comm = comm if comm is not None else mpi_comm()
    if not len(packing.bonds):
        raise InputError("packing has no bonds: bond it before loading")
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        raise InputError(f"load case '{unknown[0]}' must be one of {', '.join(CASES)}")
    temporary = out is None
    if comm.Get_rank() == 0:
        folder = Path(tempfile.mkdtemp(prefix="rve-load-")) if temporary else Path(out)
        try:
            dyn = write_run_folder(folder, packing, coefficients, protocol)
            error = None
        except Exception as exc:  # every rank must learn about it
            dyn, error = None, exc
    else:
        folder, dyn, error = None, None, None
    folder, dyn, failed = comm.bcast((str(folder) if folder else None, dyn, error is not None), root=0)
    if failed:
        if error is not None:
            raise error
        raise InputError("rank 0 failed to write the run folder")
    folder = Path(folder)
    t0 = time.perf_counter()
    done = {(r.case, float(r.strain)): r for r in completed}
    runs: list[LoadRun] = []
    total = len(cases) * len(_strains(protocol))
    todo = [(c, e) for c in cases for e in _strains(protocol) if (c, float(e)) not in done]
    setup_seconds = 0.0
    try:
        with Engine(comm=comm) as engine:
            if todo:
                setup_seconds = setup_engine(engine, folder)
            for case in cases:
                for e in _strains(protocol):
                    if (case, float(e)) in done:
                        runs.append(done[(case, float(e))])
                        continue
                    run = relax_case(engine, folder, case, e, protocol)
                    runs.append(run)
                    log.info(
                        "%s %+.1e: %d steps, residual %.2e/%.2e, %.2f s",
                        case,
                        e,
                        run.steps,
                        run.residual_force,
                        run.residual_torque,
                        run.seconds,
                    )
                    if progress is not None:
                        progress(run, len(runs), total)
    finally:
        comm.Barrier()
        if temporary and comm.Get_rank() == 0:
            shutil.rmtree(folder, ignore_errors=True)
    plus = {r.case: r.stress for r in runs if r.strain > 0}
    minus = {r.case: r.stress for r in runs if r.strain < 0} if protocol.central else None
    if set(cases) != set(CASES):
        C = np.full((3, 3), np.nan)
        for j, c in enumerate(CASES):
            if c in plus:
                C[:, j] = (
                    (np.subtract(plus[c], minus[c]) / (2 * protocol.strain))
                    if minus
                    else (np.asarray(plus[c]) / protocol.strain)
                )
    else:
        C = stiffness_from_cases(plus, protocol.strain, minus)
    meta = {
        "protocol": asdict(protocol),
        "timestep": dyn.timestep,
        "omega_max": dyn.omega_max,
        "omega_max_bound": dyn.omega_bound,
        "n_disks": packing.n,
        "n_bonds": int(len(packing.bonds)),
        "ranks": comm.Get_size(),
        "seconds_setup": setup_seconds,
        "seconds_total": time.perf_counter() - t0,
        "run_folder": None if temporary else str(folder),
    }
    return EffectiveTensor(C=C, runs=tuple(runs), plane=plane, meta=meta)


# -- verification references ----------------------------------------------------------------------


def triangular_lattice(nx: int, ny: int, spacing: float = 1e-3) -> Packing:
    """A periodic triangular lattice of touching disks, every nearest-neighbour pair bonded.

    Parameters
    ----------
    nx, ny : int
        Disks per row and rows (ny even, so the cell is periodic); nx, ny >= 4.
    spacing : float
        Centre distance = disk diameter, m.

    Returns
    -------
    Packing
        Untagged, 3 nx ny bonds (6 per disk); rows along x.
    """
    if nx < 4 or ny < 4 or ny % 2:
        raise InputError(f"triangular_lattice: nx={nx}, ny={ny}: need nx, ny >= 4 and ny even")
    row = spacing * np.sqrt(3.0) / 2.0
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    x = ((i + 0.5 * (j % 2)) * spacing + 0.25 * spacing).ravel()
    y = (j * row + 0.5 * row).ravel()
    index = (j * nx + i).ravel()
    ii, jj = i.ravel(), j.ravel()
    # neighbours: right, and the two in the row above (shifted by half a spacing on odd rows)
    up_left = ii + (jj % 2) - 1
    nbrs = [
        (jj * nx + (ii + 1) % nx),
        (((jj + 1) % ny) * nx + up_left % nx),
        (((jj + 1) % ny) * nx + (up_left + 1) % nx),
    ]
    bonds = np.concatenate([np.column_stack([index, nb]) for nb in nbrs])
    bonds = np.sort(bonds, axis=1)
    return Packing(
        x=x,
        y=y,
        radius=np.full(x.size, spacing / 2.0),
        box=(0.0, nx * spacing, 0.0, ny * row),
        bonds=bonds,
        meta={"kind": "triangular lattice", "spacing": spacing},
    )


def lattice_stiffness(Kr: float, Ks: float = 0.0) -> np.ndarray:
    """Analytic 2D stiffness of the bonded triangular lattice (affine deformation is exact).

    Every disk is a centre of inversion, so a uniform strain moves the disks affinely and rotates
    them with the material (no torque); each bond's normal spring Kr and shear spring Ks act on
    the affine bond displacement. Per unit thickness (Pa, Voigt with engineering shear):

    .. math::

        C_{11} = C_{22} = \\tfrac{\\sqrt 3}{4}(3 K_r + K_s), \\quad
        C_{12} = \\tfrac{\\sqrt 3}{4}(K_r - K_s), \\quad
        C_{33} = \\tfrac{\\sqrt 3}{4}(K_r + K_s),

    i.e. k = sqrt(3)/2 Kr, mu = sqrt(3)/4 (Kr + Ks), nu = (Kr - Ks)/(3 Kr + Ks), independent of the
    spacing and of Kb.
    """
    a = np.sqrt(3.0) / 4.0
    c11, c12, c33 = a * (3 * Kr + Ks), a * (Kr - Ks), a * (Kr + Ks)
    return np.array([[c11, c12, 0.0], [c12, c11, 0.0], [0.0, 0.0, c33]])
