"""The Python API behind the CLI: one function per command, each taking a :class:`~toolkit.case.Case`.

Scripts call these directly; ``toolkit.cli`` only parses arguments, calls them and prints.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from .analytic import Estimates, analytic_estimates
from .case import PLANES, Case
from .errors import CaseError

__all__ = [
    "case_phase_map",
    "case_fractions",
    "pscm_case",
    "pack_case",
    "PackResult",
    "load_packing_tensor",
]


def case_phase_map(case: Case):
    """Read the case's phase image with its legend and sample size -> :class:`toolkit.images.PhaseMap`.

    Under MPI rank 0 reads and decodes the image and broadcasts the phase map (warnings about it
    appear once, on rank 0; an error is raised on every rank).
    """
    from . import images
    from .errors import ImageTooLargeError
    from .parallel import root_only

    where = case.path.name if case.path else "<case>"
    if case.image is None:
        raise CaseError(f"{where}: the case has no [image]")

    def read():
        try:
            return images.read_phase_map(
                case.image.path,
                case.legend(),
                case.sample_size,
                tolerance=case.image.tolerance,
                unmatched=case.image.unmatched,
                allow_large=case.image.allow_large,
            )
        except ImageTooLargeError as exc:  # the permission is a case file key here
            raise exc.spelled(f"allow_large = true in the [image] table of {where}") from None

    return root_only(read)


def case_fractions(case: Case) -> list[float]:
    """Area fraction of each phase (phase order): from the image if the case has one, else the case."""
    if case.image is None:
        return case.case_fractions()
    fractions = case_phase_map(case).fractions
    return [fractions[name] for name in case.phase_names]


def pscm_case(case: Case, *, plane: str | None = None, fractions: list[float] | None = None) -> Estimates:
    """PSCM, bounds and Mori-Tanaka for a case (2D moduli under ``plane``, default the case's)."""
    plane = plane or case.plane
    if plane not in PLANES:
        raise CaseError(f"plane={plane!r} must be one of {', '.join(PLANES)}")
    bulk, shear = case.moduli_2d(plane)
    f = case_fractions(case) if fractions is None else fractions
    return analytic_estimates(case.phase_names, f, bulk, shear, plane=plane, matrix=case.matrix)


@dataclass(frozen=True)
class PackResult:
    """A generated, bonded packing, tagged with the case's phases when the case has an image."""

    bonded: object  # toolkit.packing_store.Packing, untagged
    tagged: object  # toolkit.packing_store.Packing, tagged (voids and disconnected disks removed) or None
    report: object  # toolkit.packing.TagReport or None
    phase_map: object
    seconds: float

    def summary(self) -> dict:
        """The JSON of ``rve-toolkit pack --json``."""
        stats = self.bonded.meta["stats"]
        final = self.tagged if self.tagged is not None else self.bonded
        out = {
            "n_particles": final.n,
            "n_bonds": int(final.n_bonds),
            "solid_fraction": self.bonded.solid_fraction,
            "coordination": final.coordination,
            "rattlers": stats["rattlers"],
            "disconnected": stats["disconnected"],
            "mean_overlap": stats["mean_overlap"],
            "residual_force": stats["residual_force"],
            "steps": stats["steps"],
            "seconds": self.seconds,
            "seconds_by_stage": stats["seconds"],
            "n_generated": self.bonded.n,
            "mean_diameter": 2 * self.bonded.mean_radius,
        }
        if self.phase_map is not None:
            out["diameter_pixels"] = out["mean_diameter"] / min(self.phase_map.pixel_size)
            out["fractions"] = {
                "image": self.report.image_fractions,
                "particles": self.report.particle_fractions,
            }
            out["removed"] = {
                "void": self.report.removed_void,
                "disconnected": self.report.removed_disconnected,
            }
        return out


def pack_case(case: Case, *, particles: int | None = None, seed: int | None = None, comm=None) -> PackResult:
    """Generate and bond the case's packing, and tag it with the case's image if it has one."""
    from .packing import make_packing, tag_packing

    t0 = time.perf_counter()
    spec = case.packing_spec(particles=particles, seed=seed)
    pmap = case_phase_map(case) if case.image is not None else None  # read before the costly part
    bonded = make_packing(spec, comm=comm)
    tagged = report = None
    if pmap is not None:
        voids = [p.name for p in case.phases if p.void]
        tagged, report = tag_packing(bonded, pmap, voids, comm)
    return PackResult(bonded, tagged, report, pmap, time.perf_counter() - t0)


#: what ``pack`` writes in its output folder
PACK_OUTPUTS = ("packing.h5", "packing.data", "packing.png")


def write_pack_outputs(result: PackResult, out_dir: Path, comm=None) -> dict[str, Path]:
    """packing.h5, packing.data and packing.png in ``out_dir``.

    Collective over ``comm`` (every rank calls it; rank 0 writes, a distributed packing streams
    block by block); without ``comm`` the caller writes.
    """
    from .packing_store import save_packing, write_data
    from .parallel import root_only
    from .pictures import render_packing

    root_only(lambda: out_dir.mkdir(parents=True, exist_ok=True), comm)
    final = result.tagged if result.tagged is not None else result.bonded
    paths = dict(zip(("h5", "data", "png"), (out_dir / name for name in PACK_OUTPUTS), strict=True))
    save_packing(paths["h5"], final, comm)
    write_data(paths["data"], final, comm=comm)
    render_packing(final, paths["png"], phase_map=result.phase_map, bonds=final.n <= 2000, comm=comm)
    return paths


#: seed offset of the calibration packing: never the case's own packing
CALIBRATION_SEED_OFFSET = 1_000_003


def calibration_spec(case: Case, *, particles: int | None = None):
    """Spec of the single-phase calibration packing: the case's statistics, another seed.

    Default size: the case's particle count, at most 16,000 (the response per Kr is size-independent
    to well under 1% beyond a few thousand disks).
    """
    base = case.packing_spec()
    n = particles if particles is not None else min(base.n, 16000)
    from dataclasses import replace

    spec = replace(base, n=n, seed=base.seed + CALIBRATION_SEED_OFFSET)
    spec.validate()
    return spec


def calibrate_case(
    case: Case,
    *,
    particles: int | None = None,
    plane: str | None = None,
    r_mean: float | None = None,
    cache: Path | None = None,
    comm=None,
):
    """Per-phase bond coefficients of a case (see :mod:`toolkit.calibration`).

    ``r_mean`` is the mean disk radius of the packing the coefficients are for (default: predicted
    for the case's own packing spec from the calibration packing).
    """
    from .calibration import calibrate, calibration_table, with_cost

    t0 = time.perf_counter()
    plane = plane or case.plane
    spec = calibration_spec(case, particles=particles)
    table, cached = calibration_table(spec, cache=cache, comm=comm)
    if r_mean is None:
        r_mean = case.packing_spec().nominal_radii()[2] * table.r_mean_ratio
    bulk, shear = case.moduli_2d(plane)
    voids = [p.name for p in case.phases if p.void]
    cal = calibrate(case.phase_names, bulk, shear, table, r_mean=r_mean, plane=plane, voids=voids)
    return with_cost(cal, cached=cached, seconds=time.perf_counter() - t0)


def fullfield_case(
    case: Case,
    *,
    plane: str | None = None,
    moduli="target",
    tol: float = 1e-8,
    phase_map=None,
):
    """Full-field (FFT) effective stiffness of the case's image -> :class:`toolkit.fullfield.FullFieldResult`.

    ``moduli`` is ``"target"`` (the case's phase moduli, 2D under ``plane``, default the case's) or
    a pair ``(bulk, shear)`` of per-phase 2D moduli in Pa in phase order, e.g. the moduli a DEM
    calibration realized. ``phase_map`` skips reading the image again. The result's ``to_dict()`` is
    the JSON of ``rve-toolkit fullfield --json``.
    """
    from dataclasses import replace

    from .fullfield import fullfield_phase_map

    plane = plane or case.plane
    if plane not in PLANES:
        raise CaseError(f"plane={plane!r} must be one of {', '.join(PLANES)}")
    if isinstance(moduli, str):
        if moduli != "target":
            raise CaseError(f"moduli={moduli!r} must be 'target' or a pair (bulk, shear) of per-phase lists")
        bulk, shear = case.moduli_2d(plane)
        source = "target"
    else:
        try:
            bulk, shear = moduli
        except (TypeError, ValueError):
            raise CaseError("moduli must be 'target' or a pair (bulk, shear) of per-phase lists") from None
        source = "given"
    pmap = case_phase_map(case) if phase_map is None else phase_map
    if tuple(pmap.names) != case.phase_names:
        raise CaseError(f"phase map phases {pmap.names} are not the case's {case.phase_names}")
    result = fullfield_phase_map(pmap, bulk, shear, tol=tol, plane=plane)
    phases = {
        name: {"fraction": pmap.fractions[name], "k": float(k), "mu": float(m)}
        for name, k, m in zip(case.phase_names, bulk, shear, strict=True)
    }
    meta = {"case": case.name, "moduli": source, "phases": phases}
    return replace(result, meta=meta)


def load_packing_tensor(packing, coefficients, *, out=None, protocol=None, plane: str = "strain", comm=None):
    """DEM effective tensor of a stored packing (``rve-toolkit load``) -> ``toolkit.stress.EffectiveTensor``.

    ``packing`` is a :class:`~toolkit.packing_store.Packing` or the path of an HDF5 packing;
    ``coefficients`` a :class:`~toolkit.coefficients.Coefficients` or the path of a COEFFS.toml
    (one ``[coefficients.PHASE]`` table per phase, series rule between phases). Both are read
    before LAMMPS starts, so bad input fails fast. ``out`` keeps the run folder (deck, data file,
    system file, run_lmp.sh); ``protocol`` is a :class:`~toolkit.loading.LoadProtocol`.
    """
    from .loading import effective_tensor

    packing, coefficients, comm = read_load_inputs(packing, coefficients, comm=comm)
    return effective_tensor(packing, coefficients, protocol=protocol, out=out, comm=comm, plane=plane)


def read_load_inputs(packing, coefficients, *, comm=None):
    """The inputs of :func:`load_packing_tensor`, read and checked against each other.

    Returns ``(packing, coefficients, comm)``: each rank holds its own block of a stored packing
    under MPI (``comm`` is then the world, unless given). Raises an InputError naming the file when
    either cannot be read or the coefficients miss one of the packing's phases; collective.
    """
    from .coefficients import Coefficients, load_coefficients
    from .packing_store import Packing, load_packing
    from .parallel import root_only

    if not isinstance(packing, Packing):  # each rank reads only its own block under MPI
        from .engine import mpi_comm
        from .parallel import under_mpi

        comm = comm if comm is not None else (mpi_comm() if under_mpi() else None)
        packing = load_packing(packing, comm)
    if not isinstance(coefficients, Coefficients):
        path = coefficients
        coefficients = root_only(lambda: load_coefficients(path), comm)
    coefficients.for_packing(packing.phase_names)  # every phase has coefficients (same on all ranks)
    return packing, coefficients, comm
