"""Random dense packings of bonded disks, generated with LAMMPS (GRANULAR), and phase tagging.

Protocol (chosen for speed at equal quality; figures measured on this project's 2-core machine)
-----------------------------------------------------------------------------------------------
1. **Insertion.** N radii uniform in [r_min, r_max] (r_max / r_min = ``size_ratio``) and N centres
   in a periodic cell of the sample's aspect ratio, at solid fraction ``fraction`` (default 0.85,
   just above jamming), from the case seed (``numpy.random.Generator``). The centres are
   stratified: the cell is cut into blocks of about :data:`BLOCK` disks, each block receives its
   share of the disks (counts differ by at most one), uniform inside it. The disks overlap;
   nothing else is needed because step 2 removes the overlaps as fast as a sequential
   non-overlapping insertion followed by compression would, without its ~30x cost (a ``fix deform``
   compression + damped relaxation took 64-112 s for 4k disks here). Every rank reads the random
   stream in chunks and creates only the disks of its own LAMMPS sub-domain, so no rank holds
   all N disks; the chunks reproduce the one-shot draws and numpy's sums bit for bit.
2. **Quench.** Frictionless linear repulsion, ``pair_style gran/hooke 1.0 0 0 0 0 0`` (force =
   overlap, no damping, no friction), relaxed with ``min_style fire`` (``tmax 20``, timestep 0.05
   in reduced units where the mean radius is 1). FIRE uses forces only, so it works with granular
   styles (which report no energy: ``etol 0``). It stops when the root mean square of the disks'
   net forces is below ``ftol`` (``min_modify norm two``, LAMMPS tolerance ``ftol sqrt(N)``): see
   :data:`FORCE_NORM` for why not the largest force. The atoms are sorted spatially every
   :data:`SORT_EVERY` steps (memory locality: ~0.6 x the time per step, the same statistics).
3. **Approach to jamming.** A few secant steps in solid fraction (``change_box ... remap`` +
   quench) until the mean contact overlap is ``target_overlap`` (default 5e-4 of the mean radius):
   a force-balanced packing just above jamming.
4. **Size.** All lengths are scaled to the physical sample, then every disk is shrunk by its own
   largest overlap (:func:`own_overlaps`), so no overlap is left and the bonded reference is exactly
   stress-free. See :data:`SHRINK` for why not one factor for all disks.
5. **Bonds.** Every pair with gap <= ``bond_tolerance`` x the smaller radius after the shrink is
   bonded (default 0.017: it captures every force-bearing contact of step 3, whose overlaps are
   below ~1% of a radius, and few open neighbours: ~4.16 bonds per disk, the isostatic 4 plus a
   few; with the former uniform shrink the same network took 0.02).
6. **Order.** Disks are numbered by horizontal strip (about one mean diameter high), then by x:
   a spatial order independent of the rank count. Under MPI each rank keeps a contiguous range
   of strips (a distributed packing, :mod:`toolkit.mpi.blocks`); nothing per atom is ever gathered.

Tagging (:func:`toolkit.tagging.tag_packing`) gives each disk the phase of the
pixel under its centre, deletes void disks with their bonds, and removes disks not connected to
the largest (spanning) cluster, so that every later relaxation is well posed.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from toolkit.inputs.packing_spec import PackingSpec
from toolkit.mpi import blocks, reduce
from toolkit.packing.model import Packing
from toolkit.tagging import network_stats

__all__ = [
    "PROTOCOL",
    "PackingStats",
    "make_packing",
    "bond_pairs",
    "own_overlaps",
]

log = logging.getLogger(__name__)

#: spatial sort of the atoms every this many steps (LAMMPS bins of half the neighbour cutoff). The
#: insertion creates the disks in random order, so without it neighbours lie far apart in memory.
#: Measured on the oil-shale case, 16,000 disks, 2 ranks, seeds 1-5 run one after the other (mean
#: +- sample sd): 1.8-2.6 ms per FIRE step sorted against 2.9-4.6 unsorted, packing 8.7 +- 1.7 s
#: against 16.3 +- 4.8 s, and the same network: FIRE steps 3,939 +- 780 against 4,584 +- 1,100,
#: bonds per disk 4.166 +- 0.006 against 4.169 +- 0.008, rattlers 1.35 +- 0.13 % against
#: 1.37 +- 0.14 %, single-phase response of the largest cluster (``measure_point``, ks 0.3,
#: kb 1/3) k / Kr 0.4876 +- 0.0017 against 0.4881 +- 0.0019, mu / Kr 0.2844 +- 0.0008 against
#: 0.2847 +- 0.0008. Sorting is deterministic, so a seed and rank count still give one packing;
#: the forces are summed in another order, so it is not the unsorted packing of that seed.
SORT_EVERY = 100

#: disks per block of the stratified insertion (step 1 of the module notes). A uniform insertion
#: has the density fluctuations of a Poisson field at every wavelength, which the quench can only
#: even out by moving disks across the cell; at 256k, when the RMS criterion was met, the state was
#: less relaxed than at 16k: 0.99 % rattlers against 1.33 +- 0.11 %, the overlaps' 99th
#: percentile 3.6 x their mean against 3.2, four times as many disks on one unbalanced contact.
#: Blocks of 1024 disks (about 30 diameters) remove the fluctuations above that size and leave the
#: smaller ones as they were: 1.34 % rattlers at 256k, 16k unchanged; blocks of 16 also lowered
#: the jamming fraction and left an imprint (docs/performance.md, "Packing at scale").
#: 0: no blocks (the former insertion, for the benchmark).
BLOCK = 1024

#: FIRE's stopping norm: ``two``, the Euclidean norm of the global force vector, i.e. the RMS
#: force per disk times sqrt(N). The largest force on any disk (``max``, used before) is an
#: extreme value over N disks: near jamming a few disks rearrange at any time, so the quench
#: waited for the last of them, ever longer as N grows. Measured on the oil-shale case, seed 1,
#: 2 ranks: FIRE steps 3,743 / 8,098 / 12,343 at 16k / 64k / 256k with ``max`` (1e-4), 3,907 /
#: 4,306 / 5,404 with the RMS criterion at 8e-6, which is where the ``max`` quench of 16k ended
#: (RMS 8.1-8.5e-6); same bonds per disk, rattlers and single-phase moduli within the seed
#: scatter (docs/performance.md, "Packing at scale").
FORCE_NORM = "two"

#: how step 4 removes the overlaps: ``each`` disk by its own largest overlap, or all by one
#: ``uniform`` factor, the largest overlap of the N disks (the former rule, kept for
#: ``benchmarks/bench_packing_scale.py``). The uniform factor is an extreme value over N disks, so the
#: solid fraction it leaves falls as N grows (0.8389 at 16k, 0.8380 at 256k, 0.8340 at 1M, from
#: jamming fractions 0.8416-0.8419) and the bond gaps open by it; the shrink of each disk depends on
#: its own contacts only, the same at every N (docs/performance.md, "Packing at scale").
SHRINK = "each"

#: what the packing's meta calls the protocol; part of the packing cache's key (another protocol,
#: another packing of the same seed)
PROTOCOL = (
    f"random overlapping insertion stratified in blocks of {BLOCK} disks; FIRE quench of gran/hooke "
    f"repulsion to an RMS force, atoms sorted every {SORT_EVERY} steps; "
    "secant in fraction; shrink of each disk by its largest overlap; gap bonding"
)


@dataclass(frozen=True)
class PackingStats:
    """Quality and cost figures of a generated packing (stored in ``Packing.meta``).

    ``max_overlap`` is the largest overlap of the jammed state, ``shrink`` the ratio of the radii's
    sums after and before step 4 (each disk shrinks by its own largest overlap).
    """

    steps: int
    seconds: dict[str, float]
    fraction_jammed: float
    solid_fraction: float
    mean_overlap: float
    max_overlap: float
    contacts_per_disk: float
    residual_force: float
    residual_rms: float
    kinetic_energy: float
    shrink: float
    secant_steps: int
    history: list = field(default_factory=list)


def make_packing(spec: PackingSpec, *, comm=None, progress=None) -> Packing:
    """Generate, settle and bond a packing (steps 1-5 of the module notes). Untagged.

    All ranks of ``comm`` (default: the world communicator LAMMPS then runs on) must call it.
    ``progress``, if given, is called as ``progress(step, overlap, target, seconds)`` after the
    first quench (step 0) and after each secant step, on every rank.

    No array of all disks exists on any rank: each rank creates only the disks of its LAMMPS
    sub-domain, reading the seeded stream in chunks of :data:`CHUNK`; overlaps, each disk's shrink
    and the bonds are found by each rank from its own atoms and the ghost atoms LAMMPS holds (each
    pair counted on one rank; ``run 0`` sends the shrunk radii to the ghosts), and only sums,
    minima and maxima are reduced. The disks are then
    redistributed into the global order, which is spatial and does not depend on the rank count:
    by horizontal strip about one mean diameter high (``floor(y / h)``, y in the cell), then by x.
    Rank k of P holds the strips ``[k R / P, (k + 1) R / P)`` of the R strips, so the bond graph
    is mostly local to a rank. The same order holds on one rank (insertion order is not kept).
    Same seed and same rank count: identical packing; another rank count gives another packing of
    the same statistics (the quench sums forces in another order).

    Returns
    -------
    Packing
        With bonds, phase all -1, and ``meta`` holding the spec, the statistics of
        :class:`PackingStats` and :func:`network_stats`, and versions. With more than one rank,
        this rank's block of a distributed packing (``part`` set, :mod:`toolkit.mpi.blocks`);
        otherwise the whole packing.
    """
    from toolkit.lammps.engine import Engine

    spec.validate()
    if spec.sizing == "adaptive" and spec.field is None:
        from toolkit.errors import ParameterError

        raise ParameterError(
            "sizing", spec.sizing, "needs the image's size field (toolkit.pipeline.stages.sized_spec)"
        )
    t0 = time.perf_counter()
    radii, r_max, r_mean, lx, ly = _reduced_cell(spec)
    seconds: dict[str, float] = {}
    with Engine(comm=comm) as eng:
        comm = eng.comm  # the communicator LAMMPS runs on (world when None was given)
        reach = 2 * r_max * (1 + spec.bond_tolerance)  # farthest pair any later step looks at
        _setup(eng, spec.seed, spec.n, radii, lx, ly, reach=reach, field=spec.field)
        seconds["insert"] = time.perf_counter() - t0
        jam = _jam(eng, spec, r_max, r_mean, seconds, progress, t0)
        t1 = time.perf_counter()
        shrink, max_overlap = _shrink_each(eng, comm, r_max)
        atoms = _atoms(eng)
        box = eng.box()
    packing = _bonded(spec, atoms, box, r_max, comm)
    seconds["bond"] = time.perf_counter() - t1
    seconds["total"] = time.perf_counter() - t0
    mean_force = jam.overlap if jam.overlap > 0 else float("nan")  # unit contact stiffness
    stats = PackingStats(
        steps=jam.steps,
        seconds=seconds,
        fraction_jammed=jam.fraction,
        solid_fraction=packing.solid_fraction,
        mean_overlap=jam.overlap,
        max_overlap=max_overlap,
        contacts_per_disk=jam.contacts,
        residual_force=jam.fmax / mean_force,
        residual_rms=jam.frms / mean_force,
        kinetic_energy=jam.ke,
        shrink=shrink,
        secant_steps=len(jam.history) - 1,
        history=[list(h) for h in jam.history],
    )
    return replace(packing, meta=_meta(spec, stats, packing, comm))


def _reduced_cell(spec: PackingSpec):
    """Step 1's sizes in reduced units (mean radius 1): (radii range, r_max, r_mean, lx, ly).

    The cell holds the spec's n radii at the insertion fraction, with the sample's aspect ratio.
    """
    s = spec.size_ratio
    radii = (2.0 / (1 + s), 2.0 * s / (1 + s))  # reduced units: mean radius 1
    r_max, r_mean, sum_r2 = _radius_totals(spec.seed, spec.n, radii, field=spec.field)
    lx_over_ly = spec.size[0] / spec.size[1]
    area = math.pi * sum_r2 / spec.fraction
    ly = math.sqrt(area / lx_over_ly)
    lx = lx_over_ly * ly
    return radii, r_max, r_mean, lx, ly


class _Jammed(NamedTuple):
    """State at the end of steps 2-3 (:func:`_jam`)."""

    fraction: float  # solid fraction of the last quench
    history: list  # (fraction, mean overlap) of every quench
    overlap: float  # mean contact overlap, mean radii
    contacts: float  # contacts per disk
    fmax: float  # largest force on a disk (thermo fmax)
    frms: float  # RMS force per disk (thermo fnorm / sqrt(N))
    ke: float  # kinetic energy (thermo ke)
    steps: int  # timesteps of the whole run


def _jam(eng, spec: PackingSpec, r_max: float, r_mean: float, seconds: dict, progress, t0: float) -> _Jammed:
    """Steps 2-3: the first quench, then secant steps in solid fraction to the target overlap.

    Adds the "quench" and "jam" times to ``seconds``; calls ``progress`` as :func:`make_packing`
    says. Collective.
    """
    comm = eng.comm
    t1 = time.perf_counter()
    fraction, history = spec.fraction, []
    steps = _quench(eng, 10 * spec.ftol, spec.n)  # far from the target state: looser
    overlap, contacts = _overlaps(eng, comm, r_max, r_mean)
    history.append((fraction, overlap))
    log.info("quench at fraction %.4f: mean overlap %.3g (%d steps)", fraction, overlap, steps)
    if progress is not None:
        progress(0, overlap, spec.target_overlap, time.perf_counter() - t0)
    seconds["quench"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    for _ in range(spec.max_secant):
        if overlap > 0 and abs(overlap - spec.target_overlap) <= 0.3 * spec.target_overlap:
            break
        new = _next_fraction(history, spec.target_overlap)
        scale = math.sqrt(fraction / new)
        eng.command(f"change_box all x scale {scale!r} y scale {scale!r} remap")
        fraction = new
        steps = _quench(eng, spec.ftol, spec.n)
        overlap, contacts = _overlaps(eng, comm, r_max, r_mean)
        history.append((fraction, overlap))
        log.info("secant to fraction %.5f: mean overlap %.3g (%d steps)", fraction, overlap, steps)
        if progress is not None:
            progress(len(history) - 1, overlap, spec.target_overlap, time.perf_counter() - t0)
    else:
        log.warning(
            "packing: mean overlap %.3g after %d secant steps (target %.3g)",
            overlap,
            spec.max_secant,
            spec.target_overlap,
        )
    fmax, ke, total_steps = eng.thermo("fmax"), eng.thermo("ke"), eng.timestep
    frms = eng.thermo("fnorm") / math.sqrt(spec.n)
    seconds["jam"] = time.perf_counter() - t1
    return _Jammed(fraction, history, overlap, contacts, fmax, frms, ke, total_steps)


def _shrink_each(eng, comm, r_max: float) -> tuple[float, float]:
    """Step 4's shrink: every disk by its own largest overlap. (mean radius ratio, largest overlap).

    A disk i whose contacts overlap by delta_ij = 1 - d_ij / (r_i + r_j) becomes
    r_i (1 - max_j delta_ij); then r_i' + r_j' <= (r_i + r_j)(1 - delta_ij) = d_ij for every
    pair, so no overlap is left, and a pair that is the largest overlap of both its disks just
    touches. Each rank shrinks its local disks (their neighbours are all among its local and
    ghost atoms: the ghost cutoff exceeds 2 r_max); ``run 0`` then sends the new radii to the
    ghosts. Collective.
    """
    x, y, r, tag, nlocal = _atoms(eng)
    worst = own_overlaps(x, y, r, nlocal, 2 * r_max)
    largest = float(reduce.maximum(float(worst.max(initial=0.0)), comm))
    if SHRINK == "uniform":  # the former rule, kept for benchmarks/bench_packing_scale.py
        worst[:] = largest
    if nlocal:
        eng.atom_array("radius", rows=nlocal)[:] = r[:nlocal] * (1 - worst)
    eng.command("run 0 post no")  # the ghosts' radii, from their owners
    before, after = reduce.total(np.array([r[:nlocal].sum(), (r[:nlocal] * (1 - worst)).sum()]), comm)
    return float(after / before) if before > 0 else 1.0, largest


def own_overlaps(x, y, r, nlocal: int, cutoff: float) -> np.ndarray:
    """Each of the first ``nlocal`` disks' largest overlap 1 - d / (r_i + r_j) over its contacts (0: none).

    The other rows are ghosts (images: no periodic wrap here); ``cutoff`` >= the largest r_i + r_j.
    """
    from scipy.spatial import cKDTree

    worst = np.zeros(nlocal)
    if nlocal == 0:
        return worst
    pairs = cKDTree(np.column_stack([x, y])).query_pairs(cutoff, output_type="ndarray")
    a, b = pairs[:, 0], pairs[:, 1]
    delta = 1 - np.hypot(x[a] - x[b], y[a] - y[b]) / (r[a] + r[b])
    for end in (a, b):
        hit = (end < nlocal) & (delta > 0)
        np.maximum.at(worst, end[hit], delta[hit])
    return worst


def _bonded(spec: PackingSpec, atoms, box, r_max: float, comm):
    """Steps 5-6 on this rank's atoms (shrunk, :func:`_shrink_each`): the packing in the global order.

    ``atoms`` are :func:`_atoms` of the jammed state, ``box`` the reduced cell (lo, hi). Collective.
    """
    lo, hi = box
    # physical size: scale the reduced cell onto the sample (ghosts too: they stay images)
    x, y, r, tag, nlocal = atoms
    factor = spec.size[0] / (hi[0] - lo[0])
    x = (x - lo[0]) * factor
    y = (y - lo[1]) * factor
    r = r * factor
    cell = (0.0, spec.size[0], 0.0, spec.size[1])
    a, b, dist = _pairs_once(x, y, tag, nlocal, 2 * r_max * factor * (1 + spec.bond_tolerance))
    ri, rj = r[a], r[b]
    bonded = dist - ri - rj <= spec.bond_tolerance * np.minimum(ri, rj)
    bond_tags = np.column_stack([tag[a[bonded]], tag[b[bonded]]])
    strip = 2 * spec.nominal_radii()[2]  # about one mean diameter, from the spec alone
    x, y, r, bonds = _spatial_order(
        comm, x[:nlocal], y[:nlocal], r[:nlocal], tag[:nlocal], bond_tags, spec.size, strip, spec.n
    )
    return blocks.make_part(comm, x, y, r, bonds, cell)


def _meta(spec: PackingSpec, stats: PackingStats, packing: Packing, comm) -> dict:
    """``Packing.meta`` of a generated packing: the spec, the protocol, versions, statistics."""
    from toolkit import __version__

    meta = {
        "seed": int(spec.seed),
        "N": int(spec.n),
        "size_ratio": float(spec.size_ratio),
        "insertion_fraction": float(spec.fraction),
        "bond_tolerance": float(spec.bond_tolerance),
        "target_overlap": float(spec.target_overlap),
        "ftol": float(spec.ftol),
        "protocol": PROTOCOL,
        "mpi_ranks": reduce.size(comm),
        "toolkit_version": __version__,
        "lammps_version": _lammps_version(),
        "stats": _jsonable(stats.__dict__),
    }
    meta["sizing"] = {"mode": spec.sizing}
    if spec.field is not None:
        meta["sizing"].update(_jsonable(spec.field.summary()))
    meta["stats"].update(network_stats(packing, comm))
    meta["solid_fraction"] = stats.solid_fraction
    return meta


# -- LAMMPS part ------------------------------------------------------------------------------------


SKIN = 0.3  # neighbour skin, reduced units (mean radius 1)


def _setup(
    eng, seed: int, n: int, radii: tuple[float, float], lx: float, ly: float, *, reach: float, field=None
) -> None:
    """Box, this rank's disks (:func:`_create_disks`) and FIRE settings. Collective.

    Ghost atoms reach ``reach`` + skin beyond each subdomain. With that ghost cutoff every pair
    closer than ``reach`` with one atom local is among this rank's local + ghost atoms at any
    time, not only right after reneighbouring: atoms move less than skin / 2 between
    neighbour-list builds (``check yes`` every step).
    """
    eng.commands(
        [
            "units lj",
            "dimension 2",
            "boundary p p p",
            "atom_style sphere",
            f"atom_modify map array sort {SORT_EVERY} 0.0",
            f"comm_modify vel yes cutoff {reach + SKIN!r}",
            f"region cell block 0 {lx!r} 0 {ly!r} -0.5 0.5",
            "create_box 1 cell",
        ],
        where="packing setup",
    )
    _create_disks(eng, seed, n, radii, (lx, ly), field=field)
    eng.commands(
        [
            "set group all density/disc 1.0",
            "pair_style gran/hooke 1.0 0 0 0 0 0",
            "pair_coeff * *",
            f"neighbor {SKIN!r} bin",
            "neigh_modify delay 0 every 1 check yes",
            "fix twod all enforce2d",
            "timestep 0.05",
            "min_style fire",
            f"min_modify tmax 20 norm {FORCE_NORM}",
            "thermo_style custom step pe ke fmax press",
            "thermo 0",
        ],
        where="packing setup",
    )
    if field is not None:
        _scaled_masses(eng, field, (lx, ly))


def _scaled_masses(eng, field, cell: tuple[float, float]) -> None:
    """Adaptive sizing: each disk the mass of its unscaled size, pi (r / h)^2 (h the field at it).

    FIRE's stable step is set by the lightest disks; with mass ~ r^2 the small disks of an adaptive
    packing would cut it by the field's range squared. The masses are a minimiser's parameter
    only (the jammed state does not depend on them); with h = 1 they are the uniform protocol's.
    """
    nlocal = eng.nlocal()
    if not nlocal:
        return
    xyz = eng.atom_array("x", rows=nlocal)
    scale = field.at(xyz[:, 0] / cell[0], xyz[:, 1] / cell[1])
    radius = eng.atom_array("radius", rows=nlocal)
    eng.atom_array("rmass", rows=nlocal)[:] = math.pi * (np.asarray(radius) / scale) ** 2


def _create_disks(
    eng, seed: int, n: int, radii: tuple[float, float], cell: tuple[float, float], field=None
) -> None:
    """Create this rank's disks of the insertion stream, IDs 1..n in stream order, with their radii.

    Every rank reads the stream (:func:`_insertion_stream`) one chunk at a time but passes
    ``create_atoms`` only the disks whose centre lies in its sub-domain widened by a hair;
    LAMMPS keeps those the rank owns by its own rule (``lo <= x < hi`` after the periodic
    remap), so a centre on a sub-domain boundary lands on exactly one rank, and every rank ends
    with the coordinates, IDs and local order that one call with all n disks on every rank
    gives. The radii are written into the new local atoms by ID; ghosts receive them from the
    border exchange of the first minimisation's setup, before its first force evaluation. No
    array of all n disks exists on any rank. Collective: ``create_atoms`` counts atoms over
    the ranks, and every rank makes one call per chunk.
    """
    hair = 1e-9 * max(cell)
    sublo, subhi = eng.subdomain()
    lo, hi = sublo[:2] - hair, subhi[:2] + hair
    for first, radius, pos in _insertion_stream(seed, n, radii, cell, field=field):
        wrapped = np.where(pos >= cell, pos - cell, pos)  # u L can round to L, which LAMMPS maps to 0
        mine = np.flatnonzero(np.all((wrapped >= lo) & (wrapped < hi), axis=1))
        xyz = np.column_stack([pos[mine], np.zeros(len(mine))]).ravel()
        before = eng.nlocal()
        eng.create_atoms((first + 1 + mine).tolist(), [1] * len(mine), xyz.tolist())
        after = eng.nlocal()
        if after > before:
            ids = np.asarray(eng.atom_array("id", rows=after)[before:], np.int64)
            eng.atom_array("radius", rows=after)[before:] = radius[ids - 1 - first]
    if eng.natoms() != n:
        from toolkit.errors import EngineError

        raise EngineError(f"packing setup: created {eng.natoms()} of {n} disks")


def _quench(eng, ftol: float, n: int) -> int:
    """FIRE until the RMS force per disk is below ``ftol`` (norm :data:`FORCE_NORM`); its step count.

    (With ``FORCE_NORM = "max"``, the former criterion kept for ``benchmarks/bench_packing_scale.py``,
    ``ftol`` is the largest force on a disk instead.)
    """
    before = eng.timestep
    scale = math.sqrt(n) if FORCE_NORM == "two" else 1.0  # LAMMPS's two-norm is over all N disks
    eng.command(f"minimize 0 {ftol * scale!r} 1000000 10000000", where="packing quench")
    return eng.timestep - before


def _next_fraction(history: list[tuple[float, float]], target: float) -> float:
    """Next solid fraction: secant on overlap(fraction), bracketed; mean overlap ~ 0.8 (phi - phi_J)."""
    slope_guess = 1.0
    phi, ov = history[-1]
    jammed = [(p, o) for p, o in history if o > 0]
    loose = [p for p, o in history if o <= 0]
    if ov <= 0:  # unjammed: compress, but not past any jammed state seen
        step = phi + 0.01
        upper = min((p for p, _ in jammed), default=1.0)
        return min(step, 0.5 * (phi + upper)) if jammed else step
    if len(jammed) >= 2:
        (p1, o1), (p2, o2) = sorted(jammed[-2:])
        slope = (o2 - o1) / (p2 - p1) if p2 != p1 and o2 != o1 else slope_guess
        slope = slope if slope > 0 else slope_guess
    else:
        slope = slope_guess
    new = phi + (target - ov) / slope
    if loose:
        new = max(new, 0.5 * (max(loose) + phi))
    return new


# -- insertion stream (numpy) ----------------------------------------------------------------------


CHUNK = 65536  # disks drawn at a time at insertion: memory per rank O(CHUNK + N / P), not O(N)


def _chunk_ranges(n: int, limit: int, lo: int = 0):
    """Index ranges [a, b) covering ``lo .. lo + n - 1`` in order, each at most ``limit`` (>= 128) long.

    They are the blocks of numpy's pairwise summation of n contiguous values (halve, the first
    half rounded down to a multiple of 8, until a block has at most 128 values) at the first
    level where they are no longer than ``limit``: :func:`_pairwise_combine` of their
    ``np.sum`` is ``np.sum`` of the whole, bit for bit (tested against this numpy).
    """
    if limit < 128:
        raise ValueError(f"chunk limit={limit} must be >= 128 (numpy's pairwise block)")
    if n <= limit:
        yield lo, lo + n
        return
    half = n // 2 - (n // 2) % 8
    yield from _chunk_ranges(half, limit, lo)
    yield from _chunk_ranges(n - half, limit, lo + half)


def _pairwise_combine(n: int, limit: int, sums) -> float:
    """``np.sum`` of n values from the sums of their :func:`_chunk_ranges` blocks (an iterator, in order)."""
    if n <= limit:
        return float(next(sums))
    half = n // 2 - (n // 2) % 8
    first = _pairwise_combine(half, limit, sums)
    return first + _pairwise_combine(n - half, limit, sums)


def _insertion_stream(
    seed: int, n: int, radii: tuple[float, float], cell=None, *, chunk: int | None = None, field=None
):
    """The insertion's random numbers one chunk at a time: (first index, radii, centres or None).

    One ``numpy.random.default_rng(seed)`` stream holds the n radii, uniform in ``radii``, then
    the n centres, a disk's x and y consecutive (the layout of ``uniform(0, 1, (n, 2))``),
    stratified: the cell is cut into :func:`_blocks` blocks of about :data:`BLOCK` disks, disk i
    goes into block floor(i B / n) (so the counts differ by at most one) and is uniform inside it.
    Each value takes one 64-bit PCG64 output, so the centres are read by a second generator
    advanced by n. The chunks are the :func:`_chunk_ranges` blocks of
    at most ``chunk`` (default :data:`CHUNK`) disks; concatenated they equal the one-shot draws
    bit for bit, whatever the chunk size. Without ``cell`` only the radii are drawn.

    With a size ``field`` (:class:`toolkit.packing.sizing.SizeField`, adaptive sizing) the same
    two numbers per disk place it by :meth:`~toolkit.packing.sizing.SizeField.draw`: the first,
    stratified as ``(floor(i B / n) + u) / B``, along the field's cumulative weight ``1 / h^2`` in
    tile order (each stratum holds the same number of disks, ±1, in a compact region), the second
    as the y offset in its pixel; the radius is the uniform draw times the field at the centre.
    The radii then depend on the centres, which are drawn even without ``cell`` (unit cell).
    """
    chunk = CHUNK if chunk is None else chunk
    radius_rng = np.random.default_rng(seed)
    centre_rng = None
    if cell is not None or field is not None:
        centre_rng = np.random.default_rng(seed)
        centre_rng.bit_generator.advance(n)
    if cell is not None and field is None:
        nbx, nby = _blocks(n, cell)
        size = np.array([cell[0] / nbx, cell[1] / nby])
    strata = max(1, round(n / BLOCK)) if BLOCK > 0 else 1
    for a, b in _chunk_ranges(n, chunk):
        radius = radius_rng.uniform(radii[0], radii[1], b - a)
        pos = None
        if field is not None:
            draws = centre_rng.uniform(0.0, 1.0, (b - a, 2))
            stratum = (np.arange(a, b, dtype=np.int64) * strata) // n
            xu, yu, scale = field.draw((stratum + draws[:, 0]) / strata, draws[:, 1])
            radius = radius * scale
            if cell is not None:
                pos = np.column_stack([xu * cell[0], yu * cell[1]])
        elif centre_rng is not None:
            block = (np.arange(a, b, dtype=np.int64) * (nbx * nby)) // n  # disk i -> block floor(i B / n)
            corner = np.column_stack([block % nbx, block // nbx]) * size
            pos = corner + centre_rng.uniform(0.0, 1.0, (b - a, 2)) * size
        yield a, radius, pos


def _blocks(n: int, cell: tuple[float, float]) -> tuple[int, int]:
    """Blocks (nbx, nby) of the stratified insertion: about :data:`BLOCK` disks each, about square."""
    lx, ly = cell
    if BLOCK <= 0:  # one block: the former uniform insertion (benchmarks/bench_packing_scale.py)
        return 1, 1
    count = max(1, round(n / BLOCK))
    nby = max(1, round(math.sqrt(count * ly / lx)))
    return max(1, round(count / nby)), nby


def _radius_totals(seed: int, n: int, radii: tuple[float, float], *, chunk: int | None = None, field=None):
    """(max, mean, sum of squares) of the n insertion radii, equal to numpy's on the whole array.

    Read chunk by chunk; the sums combine the chunks' sums as numpy's pairwise summation does,
    so the cell size (and with it the packing) is bit for bit the one-shot computation's.
    """
    chunk = CHUNK if chunk is None else chunk
    top, sums, squares = -math.inf, [], []
    for _, radius, _ in _insertion_stream(seed, n, radii, chunk=chunk, field=field):
        top = max(top, float(radius.max()))
        sums.append(np.sum(radius))
        squares.append(np.sum(radius**2))
    total = _pairwise_combine(n, chunk, iter(sums))
    return top, total / n, _pairwise_combine(n, chunk, iter(squares))


def _atoms(eng):
    """This rank's atoms, then its ghost atoms: x, y, radius, ID (reduced units), and the local count.

    Ghosts are copies of other ranks' atoms, or periodic images (of this rank's own atoms too),
    with the positions of the last force evaluation (a minimisation ends on one).
    """
    nlocal = eng.nlocal()
    rows = nlocal + eng.nghost()
    if rows == 0:
        empty = np.zeros(0)
        return empty, empty, empty, np.zeros(0, np.int64), 0
    xyz = eng.atom_array("x", rows=rows, dim=3)
    radius = eng.atom_array("radius", rows=rows)
    tag = eng.atom_array("id", rows=rows)
    return xyz[:, 0].copy(), xyz[:, 1].copy(), np.array(radius, float), np.array(tag, np.int64), nlocal


def _pairs_once(x, y, tag, nlocal, cutoff):
    """Pairs of rows (a, b) closer than ``cutoff``, a local, and their distances; each pair once over ranks.

    Rows ``< nlocal`` are local, the others ghosts (images: no periodic wrap here). A pair of
    local atoms is kept as (a < b); a local atom and a ghost only if the local atom's ID is the
    smaller, so the rank holding the other atom (or, for a periodic image of one of this rank's
    own atoms, the other local atom) drops it.
    """
    from scipy.spatial import cKDTree

    if nlocal == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    pairs = cKDTree(np.column_stack([x, y])).query_pairs(cutoff, output_type="ndarray")  # a < b
    a, b = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
    keep = (a < nlocal) & ((b < nlocal) | (tag[a] < tag[b]))
    a, b = a[keep], b[keep]
    return a, b, np.hypot(x[a] - x[b], y[a] - y[b])


def _overlaps(eng, comm, r_max: float, r_mean: float) -> tuple[float, float]:
    """(mean overlap of contacts / mean radius, contacts per disk), reduced over ranks."""
    x, y, r, tag, nlocal = _atoms(eng)
    a, b, dist = _pairs_once(x, y, tag, nlocal, 2 * r_max)
    ov = r[a] + r[b] - dist
    contact = ov > 0
    total = reduce.total(np.array([ov[contact].sum(), contact.sum(), nlocal], float), comm)
    mean = float(total[0] / total[1] / r_mean) if total[1] > 0 else 0.0
    return mean, 2.0 * float(total[1]) / float(total[2])


def _wrap(v: np.ndarray, length: float) -> np.ndarray:
    """Coordinates wrapped into [0, length)."""
    v = np.mod(v, length)
    v[v >= length] = 0.0  # a tiny negative value rounds to length
    return v


def _spatial_order(comm, x, y, r, tag, bond_tags, size, strip: float, n: int):
    """This rank's block of the packing in the global spatial order, and its bonds (global indices).

    Global order: by horizontal strip (``floor(y / h)``, h ~ ``strip``, y wrapped into the cell),
    then by x, then by ID (ties), whatever the rank count. Rank k of P gets the strips
    ``[k R / P, (k + 1) R / P)`` of the R strips. Bond ends come as atom IDs (``bond_tags``, found
    on this rank) and leave as global indices (i < j) on the rank holding i. Collective.

    Parameters
    ----------
    x, y, r, tag : (n_local,) ndarray
        This rank's atoms (LAMMPS's distribution), physical units, IDs 1..n.
    bond_tags : (m, 2) ndarray
        Bonds found on this rank, as pairs of IDs.

    Returns
    -------
    x, y, r : (rows,) ndarray
        This rank's rows in the global order.
    bonds : (m', 2) ndarray of int64
        Bonds (i, j), i < j, whose i is one of these rows, sorted.
    """
    lx, ly = size
    ranks, rank = reduce.size(comm), reduce.rank(comm)
    x, y = _wrap(np.asarray(x, float), lx), _wrap(np.asarray(y, float), ly)
    n_strips = max(1, int(ly // strip))
    band = np.minimum((y / (ly / n_strips)).astype(np.int64), n_strips - 1)
    first_strip = [k * n_strips // ranks for k in range(ranks + 1)]
    band, x, y, r, tag = blocks.route(comm, blocks.owner_of(band, first_strip), band, x, y, r, tag)
    order = np.lexsort((tag, x, band))
    x, y, r, tag = x[order], y[order], r[order], tag[order]
    counts = reduce.gather_all(len(x), comm)
    start = int(sum(counts[:rank]))
    offsets = tuple(int(v) for v in np.concatenate([[0], np.cumsum(counts)]))
    # new index of every ID, held by ID blocks (rank k: IDs of block k), then looked up by ID
    id_blocks = blocks.block_offsets(n, ranks)
    ids, index = blocks.route(comm, blocks.owner_of(tag - 1, id_blocks), tag - 1, start + np.arange(len(x)))
    by_id = np.empty(id_blocks[rank + 1] - id_blocks[rank], np.int64)
    by_id[ids - id_blocks[rank]] = index
    ends = np.asarray(bond_tags, np.int64).reshape(-1) - 1
    ends = blocks.fetch(comm, id_blocks, by_id, ends).reshape(-1, 2)
    i, j = ends.min(axis=1), ends.max(axis=1)
    i, j = blocks.route(comm, blocks.owner_of(i, offsets), i, j)
    # sorted; unique: in a cell narrower than two pair reaches one pair can touch through two images
    bonds = np.unique(np.column_stack([i, j]).astype(np.int64).reshape(-1, 2), axis=0)
    return x, y, r, bonds


# -- geometry (numpy / scipy) ----------------------------------------------------------------------


def _near_pairs(x, y, r, box, cutoff):
    from scipy.spatial import cKDTree

    lx, ly = box[1] - box[0], box[3] - box[2]
    pts = np.column_stack([np.mod(x - box[0], lx), np.mod(y - box[2], ly)])
    pts = np.minimum(pts, np.nextafter([lx, ly], 0))  # cKDTree needs points strictly inside
    tree = cKDTree(pts, boxsize=[lx, ly])
    pairs = tree.query_pairs(cutoff, output_type="ndarray")
    pairs = np.sort(pairs, axis=1)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    d = pts[pairs[:, 0]] - pts[pairs[:, 1]]
    d -= np.round(d / [lx, ly]) * [lx, ly]
    return pairs, np.hypot(d[:, 0], d[:, 1])


def bond_pairs(x, y, r, box, tolerance: float, *, pairs=None, dist=None) -> np.ndarray:
    """Pairs (i < j) whose gap is <= ``tolerance`` x the smaller radius, periodic in ``box``.

    Whole arrays (one rank); :func:`make_packing` applies the same rule to each rank's local and
    ghost atoms instead. Kept as the brute-force reference of the tests.
    """
    if pairs is None:
        pairs, dist = _near_pairs(x, y, r, box, 2 * r.max() * (1 + tolerance))
    ri, rj = r[pairs[:, 0]], r[pairs[:, 1]]
    gap = dist - ri - rj
    return pairs[gap <= tolerance * np.minimum(ri, rj)].astype(np.int64)


# -- small helpers --------------------------------------------------------------------------------


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out[k] = _jsonable(v)
        elif isinstance(v, (np.floating, np.integer)):
            out[k] = v.item()
        else:
            out[k] = v
    return out


def _lammps_version() -> str:
    from toolkit.lammps.engine import _dist_version

    return _dist_version("lammps")
