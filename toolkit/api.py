"""The Python API behind the CLI: one function per command, each taking a :class:`~toolkit.inputs.case.Case`.

Scripts call these directly; ``toolkit.cli`` only parses arguments, calls them and prints. The
work is below, in :mod:`toolkit.pipeline` (the checks of :mod:`toolkit.pipeline.preflight`, the
stages of :mod:`toolkit.pipeline.stages`; ``run`` and ``study`` are
:func:`toolkit.pipeline.run.run_case` and :func:`toolkit.pipeline.study.run_study`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from toolkit.errors import CaseError
from toolkit.inputs.case import PLANES, Case
from toolkit.meanfield.analytic import Estimates, analytic_estimates
from toolkit.pipeline.preflight import (
    case_fractions,
    case_phase_map,
    check_solid,
    preflight,
    read_load_inputs,
)

__all__ = [
    "pscm_case",
    "pack_case",
    "PackResult",
    "PACK_OUTPUTS",
    "write_pack_outputs",
    "calibrate_case",
    "fullfield_case",
    "load_packing_tensor",
    "SEGMENT_OUTPUTS",
    "segment_image",
    "write_segment_outputs",
]


def pscm_case(
    case: Case, *, plane: str | None = None, fractions: list[float] | None = None, shapes: bool = True
) -> Estimates:
    """Every mean-field scheme and the bounds for a case (2D moduli under ``plane``, default the case's).

    With an [image] the phases' fractions and (``shapes``) their shape families come from it
    (:func:`toolkit.image.shapes.phase_shapes`); without one, the case's composition and circles.
    ``fractions`` overrides the fractions (the shapes stay the image's).
    """
    plane = plane or case.plane
    if plane not in PLANES:
        raise CaseError(f"plane={plane!r} must be one of {', '.join(PLANES)}")
    bulk, shear = case.moduli_2d(plane)
    found = None
    if case.image is not None and (fractions is None or shapes):
        from toolkit.image.shapes import phase_shapes
        from toolkit.pipeline.preflight import case_phase_map

        pmap = case_phase_map(case, require_solid=True)
        found = phase_shapes(pmap, void=[p.name for p in case.phases if p.void]) if shapes else None
        if fractions is None:
            fractions = [pmap.fractions[n] for n in case.phase_names]
    elif fractions is None:
        fractions = case_fractions(case, require_solid=True)
    check_solid(case, fractions)
    return analytic_estimates(
        case.phase_names, fractions, bulk, shear, plane=plane, matrix=case.matrix, shapes=found
    )


@dataclass(frozen=True)
class PackResult:
    """A generated, bonded packing, tagged with the case's phases when the case has an image."""

    bonded: object  # toolkit.packing.model.Packing, untagged
    tagged: object  # toolkit.packing.model.Packing, tagged (voids and disconnected disks removed) or None
    report: object  # toolkit.tagging.TagReport or None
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
            "residual_force": _finite_or_none(stats["residual_force"]),  # NaN: no contact force
            "residual_rms": _finite_or_none(stats.get("residual_rms", float("nan"))),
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
                "bonds_cut": self.report.bonds_cut,  # bonds between solid disks whose path crosses a void
            }
            out["bond_rule"] = self.report.bond_rule
        return out


def _finite_or_none(x):
    import math

    return float(x) if x is not None and math.isfinite(x) else None


def pack_case(
    case: Case, *, particles: int | None = None, seed: int | None = None, comm=None, started=None
) -> PackResult:
    """Generate and bond the case's packing, and tag it with the case's image if it has one.

    ``started()``, if given, is called once every input is checked, before the packing (the CLI's
    progress line: a bad input is then the only line printed).
    """
    from toolkit.packing.generate import make_packing
    from toolkit.pipeline.stages import sized_spec
    from toolkit.tagging import tag_packing

    t0 = time.perf_counter()
    spec = case.packing_spec(particles=particles, seed=seed)
    pmap = case_phase_map(case, require_solid=True) if case.image is not None else None  # before packing
    fractions = [pmap.fractions[n] for n in case.phase_names] if pmap is not None else None
    preflight(case, spec, fractions, particles=particles, comm=comm)
    spec = sized_spec(case, spec, pmap)
    if started is not None:
        started()
    bonded = make_packing(spec, comm=comm)
    tagged = report = None
    if pmap is not None:
        voids = [p.name for p in case.phases if p.void]
        tagged, report = tag_packing(bonded, pmap, voids, comm, bond_rule=case.bond_rule)
    return PackResult(bonded, tagged, report, pmap, time.perf_counter() - t0)


#: what ``pack`` writes in its output folder
PACK_OUTPUTS = ("packing.h5", "packing.data", "packing.png")


def write_pack_outputs(
    result: PackResult, out_dir: Path, comm=None, *, title: str | None = None
) -> dict[str, Path]:
    """packing.h5, packing.data and packing.png in ``out_dir`` (``title``: the case name, on the picture).

    Collective over ``comm`` (every rank calls it; rank 0 writes, a distributed packing streams
    block by block); without ``comm`` the caller writes.
    """
    from toolkit.lammps.datafile import write_data
    from toolkit.mpi.ranks import root_only
    from toolkit.packing.picture import render_packing
    from toolkit.packing.store import save_packing

    root_only(lambda: out_dir.mkdir(parents=True, exist_ok=True), comm)
    final = result.tagged if result.tagged is not None else result.bonded
    paths = dict(zip(("h5", "data", "png"), (out_dir / name for name in PACK_OUTPUTS), strict=True))
    save_packing(paths["h5"], final, comm)
    write_data(paths["data"], final, comm=comm)
    bonds = final.n <= 2000
    render_packing(final, paths["png"], phase_map=result.phase_map, bonds=bonds, title=title, comm=comm)
    return paths


def calibrate_case(
    case: Case,
    *,
    packing=None,
    particles: int | None = None,
    plane: str | None = None,
    cache: Path | None = None,
    comm=None,
    phase_map=None,
    started=None,
):
    """Per-phase bond coefficients of a case, measured on a packing (``rve-toolkit calibrate``).

    ``packing`` (a :class:`~toolkit.packing.model.Packing` or the path of a packing file, tagged
    with the case's solid phases or untagged): the coefficients are for that packing, each phase's
    realized moduli measured on its network by the static solver
    (:mod:`toolkit.calibration.fit`). Without it, the packing the run would use is made: the
    case's spec with ``particles`` disks (default the case's ``[packing] particles``), from the
    packing cache or generated, tagged with the image. ``phase_map`` skips reading the image
    again. ``started()``, if given, is called once every input is checked, before any measuring.
    The run calibrates its own tagged packing the same way
    (:func:`toolkit.pipeline.stages.calibration_stage`).
    """
    # lazy: the stages' numerics (packing, DEM, FFT) are not loaded by the cheap commands
    from toolkit.pipeline.stages import case_calibration

    return case_calibration(
        case,
        packing=packing,
        particles=particles,
        plane=plane,
        cache=cache,
        comm=comm,
        phase_map=phase_map,
        started=started,
    )


def fullfield_case(
    case: Case,
    *,
    plane: str | None = None,
    moduli="target",
    tol: float = 1e-8,
    phase_map=None,
):
    """Full-field (FFT) effective stiffness of the image -> :class:`toolkit.fullfield.result.FullFieldResult`.

    ``moduli`` is ``"target"`` (the case's phase moduli, 2D under ``plane``, default the case's) or
    a pair ``(bulk, shear)`` of per-phase 2D moduli in Pa in phase order, e.g. the moduli a DEM
    calibration realized. ``phase_map`` skips reading the image again. The result's ``to_dict()`` is
    the JSON of ``rve-toolkit fullfield --json``.
    """
    from dataclasses import replace

    from toolkit.fullfield.solver import check_solver, fullfield_phase_map

    check_solver(tol, 1)  # before the image is read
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


def load_packing_tensor(
    packing, coefficients, *, out=None, protocol=None, plane: str = "strain", comm=None, solver=None
):
    """DEM tensor of a stored packing (``rve-toolkit load``) -> ``toolkit.dem.stress.EffectiveTensor``.

    ``packing`` is a :class:`~toolkit.packing.model.Packing` or the path of an HDF5 packing;
    ``coefficients`` a :class:`~toolkit.calibration.coefficients.Coefficients` or the path of a COEFFS.toml
    (one ``[coefficients.PHASE]`` table per phase, series rule between phases). Both are read
    before LAMMPS starts, so bad input fails fast. ``out`` keeps the run folder (deck, data file,
    system file, run_lmp.sh); ``protocol`` is a :class:`~toolkit.dem.protocol.LoadProtocol`;
    ``solver`` (``"static"``, the default, or ``"dynamics"``) replaces the protocol's.
    """
    from dataclasses import replace

    from toolkit.dem.protocol import LoadProtocol
    from toolkit.dem.tensor import effective_tensor

    protocol = protocol if protocol is not None else LoadProtocol()
    if solver is not None:
        protocol = replace(protocol, solver=solver)
    packing, coefficients, comm = read_load_inputs(packing, coefficients, comm=comm)
    return effective_tensor(packing, coefficients, protocol=protocol, out=out, comm=comm, plane=plane)


#: what ``segment`` writes in its output folder
SEGMENT_OUTPUTS = ("labels.png", "legend.toml", "preview.png")


def segment_image(
    path,
    n_phases: int | None = None,
    *,
    channel: str | None = None,
    denoise: str = "median",
    denoise_size: int | None = None,
    thresholds=None,
    min_size: int = 0,
    allow_large: bool = False,
):
    """Segment a gray BSE SEM image file into phases -> :class:`toolkit.image.segment.Segmentation`.

    Reads the file with :func:`toolkit.image.read.read_image` (8/16-bit PNG/TIFF, ...), takes
    ``channel`` of a colour image (:func:`toolkit.image.segment.gray_channel`; required there) and
    segments it with :func:`toolkit.image.segment.segment` (the other keywords). Nothing is written:
    :func:`write_segment_outputs` does that.
    """
    from toolkit.image.read import read_image
    from toolkit.image.segment import gray_channel, segment

    raw = read_image(path, allow_large=allow_large)
    gray = gray_channel(raw, channel, label=str(path))
    return segment(
        gray,
        n_phases,
        denoise=denoise,
        denoise_size=denoise_size,
        thresholds=thresholds,
        min_size=min_size,
        source=str(path),
    )


def write_segment_outputs(seg, out_dir) -> dict[str, Path]:
    """labels.png, legend.toml and preview.png of a segmentation in ``out_dir`` (made if missing).

    All three are written to temporary files first and renamed only when every one is complete,
    so a failure leaves no half-written output. Returns ``{"labels": .., "legend": .., "preview": ..}``.
    """
    import contextlib

    from toolkit._util import atomic_path
    from toolkit.image.segment import legend_toml, render_segment_preview, write_labels_png

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = dict(zip(("labels", "legend", "preview"), (out_dir / n for n in SEGMENT_OUTPUTS), strict=True))
    with contextlib.ExitStack() as stack:
        tmp = {key: stack.enter_context(atomic_path(p)) for key, p in paths.items()}
        write_labels_png(tmp["labels"], seg.labels)
        tmp["legend"].write_text(legend_toml(seg, paths["labels"].name), encoding="utf-8")
        render_segment_preview(tmp["preview"], seg)
    return paths
