"""What a run produced and the run folder it writes: :class:`RunResult`, results.json, results.h5.

:class:`RunResult` holds the values of a run (:func:`toolkit.pipeline.run.run_case` returns it);
its :meth:`~RunResult.to_dict` is ``results.json``. :func:`write_outputs` writes the run folder
(results.json, results.h5, report.md, packing.png; the decks that ran are written by the loading
stage into ``lammps/``). :func:`tensor_error` is the relative-difference table of two stiffness
tensors that results.json and study.json report.

Its own module because the formats are what a user keeps: the stages compute, this module
decides what of it is stored and how, and the checkpoint (:mod:`toolkit.pipeline.checkpoint`)
lives in the same results.h5.
"""

from __future__ import annotations

import json
import shutil
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from toolkit import __version__, elastic
from toolkit._util import atomic_open, json_default, rel
from toolkit.errors import InputError
from toolkit.inputs.case import Case
from toolkit.lammps.engine import _dist_version, mpi_comm
from toolkit.meanfield.analytic import scheme_dict, shapes_dict
from toolkit.mpi import reduce
from toolkit.mpi.blocks import raise_together
from toolkit.mpi.ranks import say
from toolkit.packing.picture import render_packing
from toolkit.packing.store import root_h5, write_names, write_packing_group
from toolkit.pipeline import checkpoint, stress_picture
from toolkit.pipeline.report import render_report

__all__ = [
    "RunResult",
    "tensor_error",
    "RUN_OUTPUTS",
    "clear_previous_run",
    "next_run_dir",
    "write_outputs",
]


@dataclass
class RunResult:
    """Everything a run produced (values, not files)."""

    case: Case
    phase_map: object
    packing: object  # tagged Packing
    tag_report: object
    calibration: object
    dem: object  # EffectiveTensor
    pscm_target: object  # Estimates
    pscm_realized: object  # Estimates
    timing: dict[str, float]
    packing_cached: bool
    fullfield: object = None
    extra: dict = field(default_factory=dict)
    checkpoint: object = None  # toolkit.pipeline.checkpoint.RunState: what results.h5 stores for --resume

    def percolation(self) -> dict:
        """``{"network": Span dict, "image": Span dict}`` (:meth:`toolkit.span.Span.to_dict`); the
        image's span is found once (a labelling of the whole image) and kept in ``extra``."""
        from toolkit.image.span_image import image_span

        if "percolation" not in self.extra:
            span = getattr(self.tag_report, "span", None)
            voids = [p.name for p in self.case.phases if p.void]
            image = image_span(self.phase_map, voids).to_dict() if self.phase_map is not None else None
            network = span.to_dict() if span is not None else None
            self.extra["percolation"] = {"network": network, "image": image}
        return self.extra["percolation"]

    def to_dict(self) -> dict:
        """``results.json`` (moduli in Pa; C as 3 lists of 3, Voigt xx yy xy, engineering shear)."""
        dem = self.dem
        k, mu = dem.isotropic
        cons = dem.constants()
        bounds = self.pscm_realized.bounds
        diff = tensor_error(dem.C_sym, self.pscm_realized.C, norm=False)
        out = {
            "case": self.case.name,
            "plane": self.case.plane,
            "n_particles": int(self.packing.n),
            "n_generated": int(self.tag_report.n_before),  # the packing size asked for, before tagging
            "n_bonds": int(self.packing.n_bonds),
            "coordination": float(self.packing.coordination),
            # the packing's sizing: {"mode": "uniform"}, or the adaptive field's parameters and measured range
            "sizing": dict((getattr(self.packing, "meta", None) or {}).get("sizing", {"mode": "uniform"})),
            # what the solid spans (toolkit.span): the image's (the FFT's and the mean-field schemes'
            # solid) and the tagged bonded network's; "reason" is the one line on the stiffness a
            # direction without a spanning path forces to zero (None when it spans in 2D)
            "percolation": self.percolation(),
            "fractions": {
                "image": dict(self.tag_report.image_fractions),
                "particles": dict(self.tag_report.particle_fractions),
            },
            "phases": {
                name: {
                    "target": {"k": kt, "mu": mt},
                    "realized": _realized(self.calibration, name),
                    "reachable": _reachable(self.calibration, name),
                    "void": self.case.phase(name).void,
                }
                for name, kt, mt in zip(self.case.phase_names, *self.case.moduli_2d(), strict=True)
            },
            "dem": {
                "C": dem.C_sym.tolist(),
                "C_raw": dem.C.tolist(),
                **cons,
                "k": k,
                "mu": mu,
                "symmetry_error": dem.symmetry_error,
                "anisotropy": dem.anisotropy,
                "converged": True,
                "solver": dem.solver,
                "solver_reason": dem.meta.get("solver_reason"),
                "residual": dem.residual(),
                "steps": dem.steps(),
                "static": dem.meta.get("static"),
            },
            "pscm": _pscm_dict(self.pscm_target),
            "pscm_realized": _pscm_dict(self.pscm_realized),
            # every mean-field scheme, of the image's phases (target) and of the disks' (realized);
            # sc_shapes (the self-consistent estimate with the image's shapes) also on its own
            "sc_shapes": scheme_dict(self.pscm_target.schemes["sc_shapes"]),
            "meanfield": {
                "target": {n: scheme_dict(C) for n, C in self.pscm_target.schemes.items()},
                "realized": {n: scheme_dict(C) for n, C in self.pscm_realized.schemes.items()},
            },
            "shapes": shapes_dict(self.pscm_target.shapes),
            "bounds": {
                "hs_lower": {"k": bounds["hs_lower"][0], "mu": bounds["hs_lower"][1]},
                "hs_upper": {"k": bounds["hs_upper"][0], "mu": bounds["hs_upper"][1]},
            },
            "difference": {
                "dem_vs_pscm_realized": diff,
                "dem_vs_sc_shapes_realized": tensor_error(
                    dem.C_sym, self.pscm_realized.schemes["sc_shapes"], norm=False
                ),
            },
            "timing": self.timing,
            "memory": {
                "peak_mib_per_rank": self.extra.get("peak_mib_per_rank"),
                "note": "largest peak resident set of any rank, MiB (getrusage ru_maxrss)",
            },
            "packing_cached": self.packing_cached,
            "resumed": list(self.extra.get("resumed", [])),
        }
        if self.fullfield is not None:
            ff = self.fullfield
            out["fullfield"] = ff.to_dict() if hasattr(ff, "to_dict") else ff
            C_ff = np.asarray(out["fullfield"]["C"])
            out["difference"]["dem_vs_fullfield"] = tensor_error(dem.C_sym, C_ff, norm=False)
            out["difference"]["pscm_vs_fullfield"] = tensor_error(self.pscm_target.C, C_ff, norm=False)
            out["difference"]["sc_shapes_vs_fullfield"] = tensor_error(
                self.pscm_target.schemes["sc_shapes"], C_ff, norm=False
            )
        return out


def _realized(cal, name: str) -> dict:
    if name in cal.phases:
        k, mu = cal.phases[name].realized
        return {"k": k, "mu": mu}
    return {"k": 0.0, "mu": 0.0}


def _reachable(cal, name: str) -> bool:
    return bool(cal.phases[name].reachable) if name in cal.phases else True


def _pscm_dict(est) -> dict:
    d = est.to_dict()
    return {"C": d["C"], "k": d["k"], "mu": d["mu"], "E": d["E"], "nu": d["nu"]}


def tensor_error(C, ref, *, norm: bool = True) -> dict[str, float | None]:
    """Relative difference of a 2D stiffness ``C`` from ``ref``.

    Parameters
    ----------
    C, ref : (3, 3) array_like
        Stiffness tensors, Voigt (xx, yy, xy) with engineering shear, Pa.
    norm : bool
        Include ``"C"``, the relative Frobenius norm (study.json has it, results.json does not).

    Returns
    -------
    dict
        ``"C"`` (with ``norm``): relative Frobenius norm ``||C - ref|| / ||ref||`` (>= 0); ``"C11"``,
        ``"C22"``, ``"C12"``, ``"C33"``: signed relative differences of those entries; ``"k"``,
        ``"mu"``: signed relative differences of the isotropic projections (area bulk and shear
        modulus). Dimensionless; None where the reference value is 0 (within 1e-9 of the
        reference's largest entry) and ``C``'s is not.
    """
    C = np.asarray(C, float)
    ref = np.asarray(ref, float)
    out = {}
    if norm:
        size = float(np.linalg.norm(ref))
        out["C"] = float(np.linalg.norm(C - ref)) / size if size > 0 else None
    k, mu = elastic.isotropic_projection(C)
    kr, mr = elastic.isotropic_projection(ref)
    # a reference entry within round-off of zero (1e-9 of the tensor's largest: the FFT's zeros
    # across void layers come out ~1e-16) is zero, and has no relative difference
    zero = 1e-9 * float(np.abs(ref).max(initial=0.0))
    for name, i, j in (("C11", 0, 0), ("C22", 1, 1), ("C12", 0, 1), ("C33", 2, 2)):
        r = ref[i, j] if abs(ref[i, j]) > zero else 0.0
        out[name] = rel(C[i, j], r) if r != 0 else (0.0 if abs(C[i, j]) <= zero else None)
    out["k"] = rel(float(k), float(kr))
    out["mu"] = rel(float(mu), float(mr))
    return out


#: what a run writes in its folder (results.h5 is also the checkpoint; lammps/ the decks that ran)
RUN_OUTPUTS = ("results.json", "results.h5", "report.md", "packing.png", stress_picture.STRESS_PNG, "lammps")


def clear_previous_run(run_dir: Path) -> None:
    """Remove a replaced run's outputs (``--overwrite``) other than its checkpoint, which the new
    checkpoint replaces atomically: nothing stale stays beside the new run."""
    for name in RUN_OUTPUTS:
        path = run_dir / name
        if name == "results.h5":
            continue
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


def next_run_dir(base: Path) -> Path:
    """``base/run-001``, ``run-002``, ...: the first that does not exist (never overwrite a run)."""
    for i in range(1, 10000):
        candidate = base / f"run-{i:03d}"
        if not candidate.exists():
            return candidate
    raise InputError(f"{base}: 9999 runs already; clean it up")


# -- writing the run folder ------------------------------------------------------------------------


def write_outputs(result: RunResult, out_dir: Path, comm=None) -> dict[str, Path]:
    """results.json, results.h5, report.md, packing.png, stress.png in ``out_dir``. Atomic writes.

    stress.png (:mod:`toolkit.pipeline.stress_picture`) needs the run's per-disk stresses and its
    FFT reference; without them (a resumed run whose exx +e relaxation came from the checkpoint, a
    run without the FFT reference) it is skipped with a one-line note on stderr.

    Collective over ``comm`` (every rank calls it, rank 0 writes): a distributed packing streams
    into results.h5 and packing.png block by block. ``comm`` defaults to MPI's world for the result
    of a run on several ranks (as :func:`~toolkit.pipeline.run.run_case`'s); a one-rank result is
    written by the caller.
    """
    if comm is None and result.packing.part is not None:  # a distributed run: its world, as run_case's
        comm = mpi_comm()
    root = reduce.is_root(comm)
    paths = {name: out_dir / name for name in ("results.json", "results.h5", "report.md", "packing.png")}
    error = None
    if root:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            error = exc
    raise_together(error, comm)
    d = result.to_dict()
    # results.h5 first: a results.json on disk means the checkpoint is complete too
    _write_h5(paths["results.h5"], result, d, comm)
    if root:
        try:
            with atomic_open(paths["results.json"]) as fh:
                json.dump(d, fh, indent=2, allow_nan=False, default=json_default)
                fh.write("\n")
            with atomic_open(paths["report.md"]) as fh:
                fh.write(render_report(d, pictures=[stress_picture.describe(result)]))
        except Exception as exc:  # noqa: BLE001 - raised on every rank below
            error = exc
    raise_together(error, comm)
    png, pmap = paths["packing.png"], result.phase_map
    render_packing(result.packing, png, phase_map=pmap, title=result.case.name, comm=comm)
    stress_png = out_dir / stress_picture.STRESS_PNG
    if stress_picture.render_stress(result, stress_png, comm=comm):
        paths[stress_picture.STRESS_PNG] = stress_png
    else:
        say(f"[outputs]     {stress_png.name} skipped: {stress_picture.skip_reason(result)}", file=sys.stderr)
    return paths


def _write_h5(path: Path, result: RunResult, d: dict, comm=None) -> None:
    p = result.packing
    with root_h5(path, comm) as h5:
        if result.checkpoint is not None:  # the completed run stays a valid checkpoint (--resume)
            checkpoint.write_state(h5, result.checkpoint, status="complete", comm=comm)
        elif h5 is not None:
            h5.attrs["status"] = "complete"
            h5.attrs["units"] = "SI: m, Pa (2D moduli per unit thickness)"
            h5.attrs["toolkit_version"] = __version__
            h5.attrs["lammps_version"] = _dist_version("lammps")
            h5.attrs["case_text"] = result.case.text
            h5.attrs["seed"] = int(p.meta.get("seed", -1))
        error = None
        if h5 is not None:
            try:
                _write_results(h5, result, d)
            except Exception as exc:  # noqa: BLE001 - raised on every rank below
                error = exc
        raise_together(error, comm)
        group = h5.create_group("packing") if h5 is not None else None
        write_packing_group(group, replace(p, meta={}), comm)


def _write_results(h5, result: RunResult, d: dict) -> None:
    """The small result groups of results.h5 (rank 0); every dataset with its ``units`` attribute."""
    h5.attrs["results_json"] = json.dumps(d, default=json_default)
    g = h5.create_group("image")
    _dataset(g, "labels", np.asarray(result.phase_map.labels), "1", compression="gzip")
    g.attrs["size"] = list(result.phase_map.size)
    g.attrs["size_units"] = "m"
    write_names(g, "phase_names", result.phase_map.names)  # what each label is
    g = h5.create_group("dem")
    _dataset(g, "C", result.dem.C_sym, "Pa")
    _dataset(g, "C_raw", result.dem.C, "Pa")
    g = h5.create_group("pscm")
    _dataset(g, "C_target", result.pscm_target.C, "Pa")
    _dataset(g, "C_realized", result.pscm_realized.C, "Pa")
    g = h5.create_group("calibration")
    # the measured response curve: ks = Ks / Kr, and k / Kr, mu / Kr (Pa per N/m of bond stiffness,
    # both per unit thickness: a pure number), the anisotropy a ratio
    for name in ("ks", "k_over_kr", "mu_over_kr", "anisotropy"):
        _dataset(g, name, getattr(result.calibration.curve, name), "1")
    if result.fullfield is not None:
        _dataset(h5.create_group("fullfield"), "C", np.asarray(d["fullfield"]["C"]), "Pa")


def _dataset(group, name: str, data, units: str, **kwargs) -> None:
    """``group[name] = data`` with the attribute ``units`` ("Pa", "m", "1" for pure numbers)."""
    group.create_dataset(name, data=data, **kwargs).attrs["units"] = units
