"""Random dense packings of bonded disks, generated with LAMMPS (GRANULAR), and phase tagging.

Protocol (chosen for speed at equal quality; figures measured on this project's 2-core machine)
-----------------------------------------------------------------------------------------------
1. **Insertion.** N radii uniform in [r_min, r_max] (r_max / r_min = ``size_ratio``) and N centres
   uniform in a periodic cell of the sample's aspect ratio, at solid fraction ``fraction``
   (default 0.85, just above jamming), from the case seed (``numpy.random.Generator``). The disks
   overlap; nothing else is needed because step 2 removes the overlaps as fast as a sequential
   non-overlapping insertion followed by compression would, without its ~30x cost (a ``fix deform``
   compression + damped relaxation took 64-112 s for 4k disks here).
2. **Quench.** Frictionless linear repulsion, ``pair_style gran/hooke 1.0 0 0 0 0 0`` (force =
   overlap, no damping, no friction), relaxed with ``min_style fire`` (``tmax 20``, timestep 0.05
   in reduced units where the mean radius is 1). FIRE uses forces only, so it works with granular
   styles (which report no energy: ``etol 0``).
3. **Approach to jamming.** A few secant steps in solid fraction (``change_box ... remap`` +
   quench) until the mean contact overlap is ``target_overlap`` (default 5e-4 of the mean radius):
   a force-balanced packing just above jamming.
4. **Size.** All lengths are scaled to the physical sample, then every radius is shrunk by the one
   factor that removes the last overlap, so the bonded reference is exactly stress-free.
5. **Bonds.** Every pair with gap <= ``bond_tolerance`` x the smaller radius is bonded
   (default 0.02: it captures every force-bearing contact of step 3, whose overlaps are below
   ~1% of a radius, and few open neighbours: ~4.15 bonds per disk, the isostatic 4 plus a few).

Tagging (:func:`toolkit.tagging.tag_packing`, re-exported here) gives each disk the phase of the
pixel under its centre, deletes void disks with their bonds, and removes disks not connected to
the largest (spanning) cluster, so that every later relaxation is well posed.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import InputError
from .packing_store import Packing
from .tagging import TagReport, network_stats, tag_packing

__all__ = [
    "PackingSpec",
    "PackingStats",
    "make_packing",
    "bond_pairs",
    "tag_packing",
    "TagReport",
    "network_stats",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PackingSpec:
    """Parameters of a packing.

    Attributes
    ----------
    n : int
        Number of disks (>= 50). Default 16,000, the scale of the method's reference DEM.
    size : (Lx, Ly)
        Periodic cell = sample size, m.
    size_ratio : float
        r_max / r_min (>= 1); radii uniform in [r_min, r_max].
    seed : int
        Seed of the insertion (numpy Generator). Same seed and rank count: identical packing.
    fraction : float
        Solid fraction at insertion, in (0.5, 0.9]; sets the nominal disk size together with n.
        The final fraction is the jamming fraction of the protocol (~0.84 for size ratio 1.66).
    bond_tolerance : float
        Pairs with gap <= bond_tolerance x the smaller radius are bonded.
    target_overlap : float
        Mean contact overlap (in mean radii) at which compression stops.
    ftol : float
        FIRE force tolerance (max force on a disk), in units of the contact stiffness x mean radius.
    """

    n: int = 16000
    size: tuple[float, float] = (0.02, 0.02)
    size_ratio: float = 1.66
    seed: int = 1
    fraction: float = 0.85
    bond_tolerance: float = 0.02
    target_overlap: float = 5e-4
    ftol: float = 1e-4
    max_secant: int = 12

    def validate(self) -> None:
        """Raise InputError naming the first invalid field."""
        if not isinstance(self.n, (int, np.integer)) or self.n < 50:
            raise InputError(f"packing: particles={self.n} must be an integer >= 50")
        if not (math.isfinite(self.size_ratio) and self.size_ratio >= 1):
            raise InputError(f"packing: size_ratio={self.size_ratio} must be >= 1")
        if not 0.5 < self.fraction <= 0.9:
            raise InputError(f"packing: fraction={self.fraction} must be in (0.5, 0.9]")
        if len(self.size) != 2 or not all(math.isfinite(v) and v > 0 for v in self.size):
            raise InputError(f"packing: sample size={list(self.size)} must be two positive lengths (m)")
        if not 0 <= self.bond_tolerance <= 0.5:
            raise InputError(f"packing: bond_tolerance={self.bond_tolerance} must be in [0, 0.5]")
        if not 0 < self.target_overlap < 0.05:
            raise InputError(f"packing: target_overlap={self.target_overlap} must be in (0, 0.05)")
        r_max = self.nominal_radii()[1]
        if 2 * r_max >= min(self.size):
            raise InputError(
                f"packing: a particle (diameter {2 * r_max:.3g} m) is larger than the domain "
                f"{self.size[0]:.3g} m x {self.size[1]:.3g} m; use more particles"
            )

    def nominal_radii(self) -> tuple[float, float, float]:
        """(r_min, r_max, r_mean) in m such that n disks fill ``fraction`` of the cell."""
        s = self.size_ratio
        # radii uniform in [a, s a]: <r> = a (1 + s) / 2, <r^2> = a^2 (1 + s + s^2) / 3
        area = self.size[0] * self.size[1]
        a = math.sqrt(self.fraction * area / (self.n * math.pi * (1 + s + s * s) / 3))
        return a, s * a, a * (1 + s) / 2


@dataclass(frozen=True)
class PackingStats:
    """Quality and cost figures of a generated packing (stored in ``Packing.meta``)."""

    steps: int
    seconds: dict[str, float]
    fraction_jammed: float
    solid_fraction: float
    mean_overlap: float
    max_overlap: float
    contacts_per_disk: float
    residual_force: float
    kinetic_energy: float
    shrink: float
    secant_steps: int
    history: list = field(default_factory=list)


def make_packing(spec: PackingSpec, *, comm=None, progress=None) -> Packing:
    """Generate, settle and bond a packing (steps 1-5 of the module notes). Untagged.

    All ranks of ``comm`` must call it; every rank returns the same packing. ``progress``, if
    given, is called as ``progress(step, overlap, target, seconds)`` after the first quench
    (step 0) and after each secant step, on every rank.

    Returns
    -------
    Packing
        With bonds, phase all -1, and ``meta`` holding the spec, the statistics of
        :class:`PackingStats` and :func:`network_stats`, and versions.
    """
    from . import __version__
    from .engine import Engine

    spec.validate()
    t0 = time.perf_counter()
    rng = np.random.default_rng(spec.seed)
    s = spec.size_ratio
    r_min, r_max = 2.0 / (1 + s), 2.0 * s / (1 + s)  # reduced units: mean radius 1
    radius = rng.uniform(r_min, r_max, spec.n)
    lx_over_ly = spec.size[0] / spec.size[1]
    area = math.pi * float(np.sum(radius**2)) / spec.fraction
    ly = math.sqrt(area / lx_over_ly)
    lx = lx_over_ly * ly
    pos = rng.uniform(0.0, 1.0, (spec.n, 2)) * (lx, ly)

    seconds: dict[str, float] = {}
    with Engine(comm=comm) as eng:
        _setup(eng, radius, pos, lx, ly)
        seconds["insert"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        fraction, history = spec.fraction, []
        steps = _quench(eng, 10 * spec.ftol)  # far from the target state: looser
        x, y, r, box = _gather(eng)
        overlap, _ = _overlaps(x, y, r, box)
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
            steps = _quench(eng, spec.ftol)
            x, y, r, box = _gather(eng)
            overlap, _ = _overlaps(x, y, r, box)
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
        fmax = float(eng.lmp.get_thermo("fmax"))
        ke = float(eng.lmp.get_thermo("ke"))
        total_steps = int(eng.lmp.extract_global("ntimestep"))
        seconds["jam"] = time.perf_counter() - t1

    t1 = time.perf_counter()
    mean_overlap, contacts = _overlaps(x, y, r, box)
    # physical size: scale the reduced cell onto the sample
    factor = spec.size[0] / (box[1] - box[0])
    x = (x - box[0]) * factor
    y = (y - box[2]) * factor
    r = r * factor
    cell = (0.0, spec.size[0], 0.0, spec.size[1])
    pairs, dist = _near_pairs(x, y, r, cell, 2 * r.max() * (1 + spec.bond_tolerance))
    ratio = dist / (r[pairs[:, 0]] + r[pairs[:, 1]])
    shrink = float(min(1.0, ratio.min())) if len(ratio) else 1.0
    r = r * shrink
    bonds = bond_pairs(x, y, r, cell, spec.bond_tolerance, pairs=pairs, dist=dist)
    seconds["bond"] = time.perf_counter() - t1
    seconds["total"] = time.perf_counter() - t0
    mean_force = mean_overlap if mean_overlap > 0 else float("nan")  # unit contact stiffness
    stats = PackingStats(
        steps=total_steps,
        seconds=seconds,
        fraction_jammed=fraction,
        solid_fraction=float(math.pi * np.sum(r**2) / (spec.size[0] * spec.size[1])),
        mean_overlap=mean_overlap,
        max_overlap=float(np.max(1 - ratio) if len(ratio) else 0.0) * 1.0,
        contacts_per_disk=contacts,
        residual_force=fmax / mean_force,
        kinetic_energy=ke,
        shrink=shrink,
        secant_steps=len(history) - 1,
        history=[list(h) for h in history],
    )
    packing = Packing(x=x, y=y, radius=r, box=cell, bonds=bonds)
    meta = {
        "seed": int(spec.seed),
        "N": int(spec.n),
        "size_ratio": float(spec.size_ratio),
        "insertion_fraction": float(spec.fraction),
        "bond_tolerance": float(spec.bond_tolerance),
        "target_overlap": float(spec.target_overlap),
        "ftol": float(spec.ftol),
        "protocol": "random overlapping insertion; FIRE quench of gran/hooke repulsion; secant in fraction; "
        "uniform shrink; gap bonding",
        "mpi_ranks": int(comm.Get_size()) if comm is not None else _world_size(),
        "toolkit_version": __version__,
        "lammps_version": _lammps_version(),
        "stats": _jsonable(stats.__dict__),
    }
    meta["stats"].update(network_stats(packing))
    meta["solid_fraction"] = stats.solid_fraction
    return replace(packing, meta=meta)


# -- LAMMPS part ------------------------------------------------------------------------------------


def _setup(eng, radius: np.ndarray, pos: np.ndarray, lx: float, ly: float) -> None:
    import ctypes

    eng.commands(
        [
            "units lj",
            "dimension 2",
            "boundary p p p",
            "atom_style sphere",
            "atom_modify map array sort 0 0.0",
            "comm_modify vel yes",
            f"region cell block 0 {lx!r} 0 {ly!r} -0.5 0.5",
            "create_box 1 cell",
        ],
        where="packing setup",
    )
    n = len(radius)
    xyz = np.column_stack([pos, np.zeros(n)]).ravel()
    eng.lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, xyz.tolist())
    if eng.lmp.get_natoms() != n:
        from .errors import EngineError

        raise EngineError(f"packing setup: created {eng.lmp.get_natoms()} of {n} disks")
    eng.lmp.scatter_atoms("radius", 1, 1, (ctypes.c_double * n)(*radius))
    eng.commands(
        [
            "set group all density/disc 1.0",
            "pair_style gran/hooke 1.0 0 0 0 0 0",
            "pair_coeff * *",
            "neighbor 0.3 bin",
            "neigh_modify delay 0 every 1 check yes",
            "fix twod all enforce2d",
            "timestep 0.05",
            "min_style fire",
            "min_modify tmax 20 norm max",
            "thermo_style custom step pe ke fmax press",
            "thermo 0",
        ],
        where="packing setup",
    )


def _quench(eng, ftol: float) -> int:
    before = int(eng.lmp.extract_global("ntimestep"))
    eng.command(f"minimize 0 {ftol!r} 1000000 10000000", where="packing quench")
    return int(eng.lmp.extract_global("ntimestep")) - before


def _gather(eng):
    n = eng.lmp.get_natoms()
    x = np.ctypeslib.as_array(eng.lmp.gather_atoms("x", 1, 3)).reshape(n, 3)
    r = np.ctypeslib.as_array(eng.lmp.gather_atoms("radius", 1, 1)).copy()
    lo, hi = eng.lmp.extract_box()[:2]
    return x[:, 0].copy(), x[:, 1].copy(), r, (lo[0], hi[0], lo[1], hi[1])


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


def _overlaps(x, y, r, box) -> tuple[float, float]:
    """(mean overlap of contacts / mean radius, contacts per disk)."""
    pairs, dist = _near_pairs(x, y, r, box, 2 * r.max())
    ov = r[pairs[:, 0]] + r[pairs[:, 1]] - dist
    contact = ov > 0
    mean = float(ov[contact].mean() / r.mean()) if contact.any() else 0.0
    return mean, 2.0 * float(contact.sum()) / len(r)


def bond_pairs(x, y, r, box, tolerance: float, *, pairs=None, dist=None) -> np.ndarray:
    """Pairs (i < j) whose gap is <= ``tolerance`` x the smaller radius, periodic in ``box``."""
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


def _world_size() -> int:
    from .engine import mpi_comm

    return int(mpi_comm().Get_size())


def _lammps_version() -> str:
    from .engine import _dist_version

    return _dist_version("lammps")
