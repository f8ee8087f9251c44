"""The dynamics of a relaxation: masses, damping, time step, and the system settings of the decks.

From a packing, its bond stiffnesses and a :class:`~toolkit.dem.protocol.LoadProtocol`:
:func:`plan_dynamics` returns the :class:`Dynamics` (density-scaled masses, damping per atom type,
time step from the network's highest frequency, :mod:`toolkit.dem.network`), and
:func:`system_settings` everything ``system.lmp`` states (bond and atom types, masses, damping,
cutoffs, the stop criterion's force scale) as a :class:`~toolkit.lammps.decks.SystemSettings`.
Its own module because these are the numbers the decks are written with: choosing them needs the
network, not LAMMPS, and a standalone ``lmp -in load.lmp`` reads them back from ``system.lmp``.

Method
------
- **Density scaling.** The answer is static, so inertia is free. Every disk of a phase gets the
  same mass, the mean local stiffness its disks see (translation: sum of Kr + Ks over its bonds;
  rotation: sum of Ks L^2/4 + Kb over the disc inertia factor R^2/2), so every phase has about
  the same local frequency (1 rad/s; the unit of time is arbitrary). Disk inertia is the disc's,
  m R^2 / 2 (``fix nve/bpm/sphere disc``).
- **Time step** ``dt_safety * 2 / omega_max`` (Lanczos estimate, capped by the Gershgorin bound:
  see :mod:`toolkit.dem.network`).
- **Damping** at a rate ``damping * omega_max`` (default 0.05) for translation, ``fix viscous``
  with gamma = rate x m per phase (the same rate for every disk), and for rotation,
  ``fix viscous/sphere`` with ``damping_rot * omega_max * m <R^2>/2``. Measured on a 4k-disk
  pack (steps of one relaxation to stay below 1e-3 / 1e-4 error in C): rate 0.02: 85/220,
  0.03: 55/125, 0.05: 30/90, 0.08: 30/130, 0.1: 85/435 (with the Gershgorin step), no damping:
  never. 0.05 omega_max is near-critical for the slow non-affine modes; the highest modes stay
  underdamped but carry almost no stress.

A distributed packing (one block per rank, :mod:`toolkit.mpi.blocks`) is planned from per-rank
sums, reductions and the distributed Lanczos iteration: every rank returns the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.calibration.coefficients import BondStiffness, Coefficients
from toolkit.dem.network import BondEnds, Network, ends_vectors, exchange_comm, lanczos_omega
from toolkit.dem.protocol import LoadProtocol
from toolkit.errors import InputError
from toolkit.lammps import decks
from toolkit.lammps.datafile import bond_pair_types
from toolkit.mpi import reduce
from toolkit.packing.model import Packing

__all__ = ["Dynamics", "packing_types", "bond_k", "plan_dynamics", "system_settings"]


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


def packing_types(packing: Packing, comm=None) -> tuple[np.ndarray, int, tuple[str, ...]]:
    """LAMMPS atom types (1-based) per disk, number of phases, phase names, as write_data uses them.

    An untagged packing (phase -1 or no phase names) is one phase, all atoms of type 1. Per-disk
    types are this rank's rows of a distributed packing (collective: two reductions).
    """
    comm = exchange_comm(packing, comm)
    names = tuple(packing.phase_names)
    tagged = len(names) > 0 and reduce.elementwise_min(np.array([packing.phase.min(initial=0)]), comm)[0] >= 0
    if tagged:
        top = int(reduce.maximum(int(packing.phase.max(initial=0)), comm))
        if top >= len(names):
            raise InputError(f"packing: phase index {top} but only {len(names)} phase names")
        return packing.phase.astype(np.int64) + 1, len(names), names
    return np.ones(packing.rows, np.int64), 1, ()


def _pair_types(pi: np.ndarray, pj: np.ndarray, n_phases: int) -> np.ndarray:
    """:func:`bond_pair_types` from the phases of the two ends of each bond."""
    m = len(pi)
    pairs = np.column_stack([np.arange(m), m + np.arange(m)])
    return bond_pair_types(np.concatenate([pi, pj]), pairs, n_phases)


def bond_k(
    packing: Packing, types: list[BondStiffness], comm=None, *, ends: BondEnds | None = None
) -> np.ndarray:
    """Kr, Ks, Kb of each of this rank's bonds, (M, 3), from the bond types of its two phases."""
    ends = ends if ends is not None else BondEnds(packing, comm)
    _, n_phases, names = packing_types(packing, ends.comm)
    if names:
        bt = _pair_types(packing.phase[ends.i], ends.at_j(packing.phase), n_phases)
    else:
        bt = np.ones(len(packing.bonds), np.int64)
    table = np.array([t.as_tuple() for t in types])
    return table[bt - 1]


def plan_dynamics(
    packing: Packing, bond_types: list[BondStiffness], protocol: LoadProtocol, *, comm=None
) -> Dynamics:
    """Density-scaled masses, damping and time step for relaxing ``packing`` (module notes).

    A distributed packing (``packing.part``): collective over ``comm``; per-disk sums meet at the
    rows' owners, per-type means and extremes are reductions, and every rank returns the same
    :class:`Dynamics`.
    """
    ends = BondEnds(packing, comm)
    k = bond_k(packing, bond_types, ends=ends)
    return _plan(packing, ends, k, ends_vectors(packing, ends), protocol)


def _plan(
    packing: Packing, ends: BondEnds, k: np.ndarray, vectors, protocol: LoadProtocol, stiffness=None
) -> Dynamics:
    comm = ends.comm
    d, L = vectors
    atom_type, n_types, _ = packing_types(packing, comm)
    r = packing.radius
    # local stiffness each disk sees: translation trace Kr + Ks, rotation Ks L^2/4 + Kb over I/m = R^2/2
    kt_ = k[:, 0] + k[:, 1]
    kt = ends.add(kt_, kt_)
    kr_ = k[:, 1] * L**2 / 4 + k[:, 2]
    krot = ends.add(kr_, kr_) / (0.5 * r**2)
    local = np.maximum(kt, krot)
    bonded = local > 0
    t0 = atom_type - 1
    # per type: sum and count of the bonded disks' stiffness, count and sum of R^2 of all disks
    stats = reduce.ordered_total(
        np.concatenate(
            [
                np.bincount(t0, np.where(bonded, local, 0.0), n_types),
                np.bincount(t0, bonded.astype(float), n_types),
                np.bincount(t0, None, n_types).astype(float),
                np.bincount(t0, r**2, n_types),
            ]
        ),
        comm,
    ).reshape(4, n_types)
    s_local, c_bonded, c_all, s_r2 = stats
    # omega0 = 1 rad/s: m = stiffness / omega0^2; a phase without bonded disks gets the mean
    default = float(s_local.sum() / c_bonded.sum()) if c_bonded.sum() > 0 else 1.0
    masses = np.where(c_bonded > 0, s_local / np.maximum(c_bonded, 1), default)
    m = masses[t0]
    inertia = 0.5 * m * r**2
    net = Network(packing, ends, d, k, m, inertia, stiffness=stiffness)
    bound = float(np.sqrt(net.gershgorin()))
    omega = lanczos_omega(net, packing, bound)
    dt = protocol.dt_safety * 2.0 / omega
    gamma_t = tuple(float(protocol.damping * omega * mt) for mt in masses)
    r2 = np.where(c_all > 0, s_r2 / np.maximum(c_all, 1), s_r2.sum() / packing.n)
    # fix viscous/sphere is per type, so the rate is damping_rot * omega * <R^2> / R^2 per disk; cap it
    # at 0.5 / dt for the smallest disk of the type (explicit damping needs rate * dt < 2)
    r2_min = np.full(n_types, np.inf)
    np.minimum.at(r2_min, t0, r**2)
    r2_min = reduce.elementwise_min(r2_min, comm)
    r2_min = np.where(c_all > 0, r2_min, r2)
    gamma_r = tuple(
        float(min(protocol.damping_rot * omega * q, 0.5 / dt * q_min) * mt * 0.5)
        for mt, q, q_min in zip(masses, r2, r2_min, strict=True)
    )
    return Dynamics(tuple(float(x) for x in masses), gamma_t, gamma_r, float(dt), omega, bound)


def system_settings(
    packing: Packing, coefficients: Coefficients, protocol: LoadProtocol, *, comm=None, operator=None
) -> tuple:
    """(SystemSettings, Dynamics) for ``packing`` with ``coefficients`` under ``protocol``.

    Collective for a distributed packing (bond lengths and sums are reductions over ranks).
    ``operator``: the static solver's :class:`~toolkit.dem.operator.StaticOperator` of the same
    packing and coefficients, whose bond ends, stiffnesses and assembled K the plan then uses
    instead of building them again.
    """
    ends = operator.ends if operator is not None and operator.ends is not None else BondEnds(packing, comm)
    comm = ends.comm
    atom_type, n_types, names = packing_types(packing, comm)
    bond_types = coefficients.for_packing(names)
    if names:
        labels = [f"{names[a]}-{names[b]}" for a in range(n_types) for b in range(a, n_types)]
        atom_labels = list(names)
    else:
        only = next(iter(coefficients.phases))
        labels, atom_labels = [f"{only}-{only}"], [only]
    if not packing.n_bonds:
        raise InputError("packing has no bonds: nothing to load")
    if operator is None:
        k, vectors, stiffness = bond_k(packing, bond_types, ends=ends), ends_vectors(packing, ends), None
    else:
        k, stiffness = operator.k, (operator.blocks, operator.K)
        vectors = (operator.d, np.hypot(operator.d[:, 0], operator.d[:, 1]))
    L = vectors[1]
    dyn = _plan(packing, ends, k, vectors, protocol, stiffness)
    l_max = float(reduce.maximum(float(L.max(initial=0.0)), comm))
    sums = np.array([np.sum(k[:, 0] * L), np.sum(0.5 * (k[:, 0] + k[:, 1]) * L**2)])
    kl_sum, e_scale = reduce.ordered_total(sums, comm)
    r_mean = packing.mean_radius
    settings = decks.SystemSettings(
        bond_types=bond_types,
        bond_labels=labels,
        masses=dyn.masses,
        gamma_t=dyn.gamma_t,
        gamma_r=dyn.gamma_r,
        timestep=dyn.timestep,
        pair_cutoff=1.02 * l_max,
        skin=0.1 * r_mean,
        comm_cutoff=1.5 * l_max + 0.1 * r_mean,
        kl_mean=float(kl_sum / packing.n_bonds),
        e_scale=float(e_scale),
        r_mean=r_mean,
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
