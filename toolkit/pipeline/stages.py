"""The stages of a run, one function each: image, packing, tagging, calibration, loading, mean field, FFT.

:func:`toolkit.pipeline.run.run_case` calls them in order. Each takes the values it needs and
returns the stage's value; a stage whose result goes into the checkpoint (packing, calibration,
each relaxation) takes the run's :class:`~toolkit.pipeline.checkpoint.RunState` and a ``save``
callable that writes it, and reads back what the checkpoint already holds. Each prints its
progress line (rank 0, stderr) and names itself in an engine or convergence error
(:func:`stage_errors`). The calibration of a case (:func:`case_calibration`) is also the
``calibrate`` command of :mod:`toolkit.api`.

The costly functions are called through their modules (``generate.make_packing``,
``loading.effective_tensor``, ``solver.fullfield_phase_map``) rather than imported by name: a
test that replaces the module's function (to count relaxations, to refuse any costly stage on
bad input) then replaces it here too.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import sys
import time
from dataclasses import replace
from functools import partial
from pathlib import Path

from toolkit import tagging as tags
from toolkit.cache import cache_dir, read_entry
from toolkit.calibration import fit
from toolkit.dem import tensor as dem_tensor
from toolkit.dem.stress import CASES
from toolkit.errors import CaseError, ConvergenceError, EngineError
from toolkit.fullfield import solver
from toolkit.fullfield.result import FullFieldResult
from toolkit.inputs.case import PLANES, Case
from toolkit.meanfield.analytic import analytic_estimates
from toolkit.mpi import reduce
from toolkit.mpi.ranks import root_only, say, together
from toolkit.packing import generate, store
from toolkit.pipeline.preflight import case_fractions, case_phase_map, check_solid, preflight

__all__ = [
    "progress",
    "elapsed",
    "stage_errors",
    "image",
    "packing_cache_path",
    "read_cached_packing",
    "packing",
    "tagging",
    "calibration_packing",
    "case_calibration",
    "calibration_stage",
    "LoadingProgress",
    "load",
    "mean_field",
    "full_field",
]


def progress(*args) -> None:
    """Progress of long stages: rank 0, on stderr (stdout carries data, e.g. --json)."""
    say(*args, file=sys.stderr)


def elapsed(t0: float) -> str:
    return f"{time.perf_counter() - t0:6.1f} s"


@contextlib.contextmanager
def stage_errors(name):
    """Prefix an engine or convergence error with the stage it happened in (``name`` or ``name()``)."""
    try:
        yield
    except (EngineError, ConvergenceError) as exc:
        label = name() if callable(name) else name
        raise type(exc)(f"{label}: {exc}") from exc


# -- image ----------------------------------------------------------------------------------------


def image(case: Case):
    """The case's phase map, checked to hold solid pixels (rank 0 reads, every rank gets it)."""
    return case_phase_map(case, require_solid=True)


def image_line(pmap, t_all: float) -> None:
    progress(
        f"[image]       {pmap.shape[1]} x {pmap.shape[0]} pixels, {len(pmap.names)} phases  {elapsed(t_all)}"
    )


# -- packing --------------------------------------------------------------------------------------


def sized_spec(case: Case, spec, pmap=None):
    """``spec`` with its size field when its sizing is adaptive (:mod:`toolkit.packing.sizing`).

    The field is made from the case's image (``pmap``, or read from the case) and the phases' 2D
    Young's moduli (0 for pores) under the case's plane. A uniform spec is returned as it is.
    """
    from toolkit.elastic import E_nu_2d
    from toolkit.packing.sizing import spec_field

    if spec.sizing != "adaptive" or spec.field is not None:
        return spec
    if pmap is None:
        from toolkit.pipeline.preflight import case_phase_map

        pmap = case_phase_map(case)  # collective: rank 0 reads the image and broadcasts it
    young = dict(zip(case.phase_names, E_nu_2d(*case.moduli_2d())[0], strict=True))  # pores: 0
    field = spec_field(spec, pmap.labels, [float(young[name]) for name in pmap.names], block=generate.BLOCK)
    return replace(spec, field=field)


def packing_cache_path(spec, folder: Path) -> Path:
    """Cached bonded (untagged) packing for ``spec``: same parameters, same file.

    The rank count is not part of the key: a packing generated on P ranks is deterministic for
    that P, and one generated on other P is an equally valid sample of the same statistics (a
    different trajectory of the same protocol). Reusing it whatever the rank count is what makes
    runs on 1 and on P ranks of the same cached packing agree to the load tolerance.
    """
    from toolkit import __version__

    key = dict(vars(spec))
    key["size"] = list(spec.size)
    if spec.sizing == "uniform":  # the keys of before adaptive sizing: cached uniform packings stay valid
        for name in ("sizing", "grading", "size_range", "contrast", "field"):
            key.pop(name)
    else:
        key["field"] = spec.field.digest if spec.field is not None else None
    key["toolkit"] = __version__
    key["protocol"] = generate.PROTOCOL  # another protocol makes another packing of the seed
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return folder / f"packing-{digest}.h5"


def read_cached_packing(path: Path, comm=None):
    """The cached bonded packing in ``path``, or None when there is none or it is damaged.

    A damaged entry (any :class:`~toolkit.errors.PackingError` of the checks on load) is moved
    aside with a :class:`~toolkit.errors.CacheWarning` (:mod:`toolkit.cache`), so that the caller
    generates the packing again. Collective: every rank reads its block; all take the same decision.
    """
    return read_entry(Path(path), lambda p: store.load_packing(p, comm), comm, collective=True)


def _packing_line(t_all: float, step: int, overlap: float, target: float, seconds: float) -> None:
    """Progress of the packing's secant search: overlap against its target, elapsed, rough ETA."""
    miss = abs(overlap / target - 1.0) if target > 0 else 0.0
    if miss <= 0.3:
        eta = "bonding next"
    else:
        # secant steps converge superlinearly: about one more when within 3x, two otherwise
        left = 1 if miss < 2.0 else 2
        eta = f"ETA ~{seconds / (step + 1) * left:.0f} s"
    progress(
        f"[packing]     {'quench' if step == 0 else f'secant {step}'}: mean overlap {overlap:.2e} "
        f"(target {target:.1e} +-30%), {eta}  {elapsed(t_all)}"
    )


def packing(spec, state, save, *, cache: Path, comm, t_all: float):
    """The bonded, untagged packing of ``spec``: from the checkpoint, the packing cache, or generated.

    A packing not in the checkpoint goes into ``state`` (with its cost) and is saved (``save()``).
    Returns the packing; ``state.packing_cached`` says whether it came from the cache.
    """
    if state.bonded is not None:
        progress(f"[packing]     {state.bonded.n} disks from the checkpoint  {elapsed(t_all)}")
        return state.bonded
    t0 = time.perf_counter()
    path = packing_cache_path(spec, cache)
    bonded = read_cached_packing(path, comm)  # None: not cached, or damaged and set aside
    cached = bonded is not None
    if cached:
        progress(f"[packing]     {spec.n} disks from cache {path.name}  {elapsed(t_all)}")
    else:
        progress(f"[packing]     generating {spec.n} disks (LAMMPS, {reduce.size(comm)} rank(s)) ...")
        with stage_errors("packing"):
            bonded = generate.make_packing(spec, comm=comm, progress=partial(_packing_line, t_all))
        root_only(lambda: path.parent.mkdir(parents=True, exist_ok=True), comm)
        store.save_packing(path, bonded, comm)
        st = bonded.meta["stats"]
        progress(
            f"[packing]     done: fraction {bonded.solid_fraction:.4f}, {st['steps']} FIRE steps  "
            f"{elapsed(t_all)}"
        )
    state.bonded, state.packing_cached = bonded, cached
    state.timing["packing"] = time.perf_counter() - t0
    save()
    return bonded


def tagging(bonded, pmap, case: Case, comm, t_all: float):
    """The packing tagged with the image's phases, void and disconnected disks removed -> (tagged, report)."""
    voids = [p.name for p in case.phases if p.void]
    tagged, report = tags.tag_packing(bonded, pmap, voids, comm, bond_rule=case.bond_rule)
    progress(
        f"[tagging]     {tagged.n} disks kept ({report.removed_void} void, {report.removed_disconnected} "
        f"disconnected removed; {report.bonds_cut} bonds cut by voids, rule {report.bond_rule}), "
        f"{tagged.coordination:.2f} bonds per disk  {elapsed(t_all)}"
    )
    if report.span is not None and report.span.reason():
        progress(f"[tagging]     {report.span.reason()}")
    return tagged, report


# -- calibration ----------------------------------------------------------------------------------


def calibration_packing(
    case: Case, packing=None, *, particles: int | None = None, cache: Path | None = None, comm=None
):
    """The packing a calibration is measured on, and what it is -> ``(packing, description)``.

    ``packing`` (a :class:`~toolkit.packing.model.Packing` or the path of a packing file): that one,
    checked to have bonds and, when tagged, the case's solid phases. Without it, the packing the run
    would use: the case's bonded packing with ``particles`` disks (from the packing cache, or
    generated and cached, as the run's packing stage), before the image cuts the void disks out.

    Why before the voids: the calibration matches the single-phase response of the network to a
    phase's own moduli; a network with the pores cut out answers with the pores in it, and bonds
    calibrated on it would put the pores' softening into every phase (measured on the 16k
    oil-shale packing: its single-phase response is 15-27 % below that of the same packing before
    its 573 void disks were removed). A tagged packing of a case with void phases is therefore
    measured as given but with a warning.

    Raises
    ------
    PackingError
        A missing or damaged packing file.
    InputError
        A packing without bonds, or tagged with phases that are not the case's.
    """
    import warnings

    from toolkit.errors import InputError, ToolkitWarning

    solid = tuple(p.name for p in case.phases if not p.void)
    if packing is None:
        spec = sized_spec(case, case.packing_spec(particles=particles))
        path = packing_cache_path(spec, cache or cache_dir())
        bonded = read_cached_packing(path, comm)
        if bonded is None:
            progress(f"[calibration] generating {spec.n} disks (LAMMPS, {reduce.size(comm)} rank(s)) ...")
            with stage_errors("packing"):
                bonded = generate.make_packing(spec, comm=comm)
            root_only(lambda: path.parent.mkdir(parents=True, exist_ok=True), comm)
            store.save_packing(path, bonded, comm)
        return bonded, f"the case's bonded packing ({spec.n} disks, seed {spec.seed})"
    where = str(packing) if isinstance(packing, (str, Path)) else f"packing of {packing.n} disks"
    if isinstance(packing, (str, Path)):
        packing = store.load_packing(packing, comm)
    if not packing.n_bonds:
        raise InputError(
            f"{where}: the packing has no bonds; calibrate needs a bonded packing (rve-toolkit pack)"
        )
    names = tuple(packing.phase_names)
    if names and names != solid:
        raise InputError(
            f"{where}: tagged with phases {', '.join(names)}, "
            f"but the case's solid phases are {', '.join(solid)}"
        )
    if names and len(solid) < len(case.phases):
        warnings.warn(
            f"{where}: tagged, with the case's void disks cut out: its single-phase response includes "
            "the pores, which the coefficients then absorb; calibrate on the bonded packing instead",
            ToolkitWarning,
            stacklevel=2,
        )
    return packing, where


def case_calibration(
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
    """Per-phase bond coefficients of a case, measured on a packing (:mod:`toolkit.calibration.fit`).

    ``packing`` is the packing (or its file) the coefficients are for; without it, the case's bonded
    packing with ``particles`` disks (default the case's ``[packing] particles``) is made as the run
    makes it (:func:`calibration_packing`). ``phase_map`` (default: the case's image, read here) decides that
    the case has solid. ``started()``, if given, is called once every input is checked, before any
    measuring.
    """
    t0 = time.perf_counter()
    plane = plane or case.plane
    if plane not in PLANES:
        raise CaseError(f"plane={plane!r} must be one of {', '.join(PLANES)}")
    if packing is None:
        spec = case.packing_spec(particles=particles)
        if phase_map is not None:
            fractions = [phase_map.fractions[n] for n in case.phase_names]
        else:
            fractions = case_fractions(case, require_solid=True)
        check_solid(case, fractions)
        preflight(case, spec, None, particles=particles, comm=comm)
    packing, where = calibration_packing(case, packing, particles=particles, cache=cache, comm=comm)
    if started is not None:
        started()
    bulk, shear = case.moduli_2d(plane)
    voids = [p.name for p in case.phases if p.void]
    cal = fit.calibrate_packing(
        packing, case.phase_names, bulk, shear, plane=plane, voids=voids, describe=where, comm=comm
    )
    return replace(cal, seconds=time.perf_counter() - t0)


def calibration_stage(case: Case, bonded, state, save, *, comm, t_all: float):
    """The run's calibration, on its own packing: from the checkpoint, or measured (and saved).

    ``bonded`` is the run's bonded packing before the image cuts its void disks out (the tagged
    packing's disks and bonds plus those; :func:`calibration_packing` says why not the tagged one).
    """
    t0 = time.perf_counter()
    if state.stale_calibration:
        progress(f"[calibration] {state.stale_calibration}: calibrating again on the run's packing")
        state.stale_calibration = ""
    if state.calibration is not None:
        origin = "from the checkpoint"
    else:
        with stage_errors("calibration"):
            cal = case_calibration(case, packing=bonded, comm=comm)
        origin = f"measured on the run's packing ({cal.solves} static solves)"
        state.calibration = replace(cal, seconds=time.perf_counter() - t0)
        state.timing["calibration"] = time.perf_counter() - t0
        save()
    cal = state.calibration
    worst = max((max(abs(e) for e in p.error) for p in cal.phases.values() if p.reachable), default=0.0)
    progress(
        f"[calibration] {origin}; reachable nu2D [{cal.curve.nu_range[0]:.3f}, {cal.curve.nu_range[1]:.3f}], "
        f"largest phase error {100 * worst:.2f}%  {elapsed(t_all)}"
    )
    return cal


# -- loading --------------------------------------------------------------------------------------


class LoadingProgress:
    """What the loading stage reports after each relaxation, and the relaxation it is in.

    Called by :func:`toolkit.dem.tensor.effective_tensor` after each relaxation: the run is added
    to the checkpoint and saved before its progress line (a line seen means its relaxation is in
    the checkpoint). :meth:`pending` names the relaxation still to run, for an error's prefix.
    """

    def __init__(self, state, save, order: list[tuple[str, float]], n_reused: int, t_all: float):
        self.state, self.save, self.order = state, save, order
        self.n_reused, self.t_all = n_reused, t_all
        self.t0 = time.perf_counter()

    def __call__(self, run, done: int, total: int) -> None:
        self.state.runs.append(run)
        self.save()
        spent = time.perf_counter() - self.t0
        eta = spent / max(done - self.n_reused, 1) * (total - done)
        if run.solver == "static":
            how = (
                f"static, LAMMPS residual force {run.static_residual_force:.1e} torque "
                f"{run.static_residual_torque:.1e}"
            )
            how += f", then {run.steps} steps of dynamics" if run.steps else ""
        else:
            how = f"{run.steps} steps, stress error {run.stress_error:.1e}"
        progress(
            f"[loading]     {run.case} {run.strain:+.0e}: {how}; {done}/{total} ({100 * done / total:.0f}%), "
            f"ETA {eta:.0f} s  {elapsed(self.t_all)}"
        )

    def pending(self) -> str:
        done = {(r.case, float(r.strain)) for r in self.state.runs}
        todo = [(c, e) for c, e in self.order if (c, e) not in done]
        return f"loading, case {todo[0][0]} at strain {todo[0][1]:+.0e}" if todo else "loading"


def load(tagged, cal, case: Case, state, save, *, protocol, deck_dir, comm, t_all: float):
    """The DEM effective tensor of the tagged packing: three load cases at +e (and -e).

    Relaxations in the checkpoint are not run again; each new one is saved as it completes.
    Returns ``(tensor, completed)``: the :class:`~toolkit.dem.stress.EffectiveTensor` and the
    relaxations read back from the checkpoint.
    """
    strains = (protocol.strain, -protocol.strain) if protocol.central else (protocol.strain,)
    order = [(c, float(e)) for c in CASES for e in strains]
    completed = [r for r in state.runs if (r.case, float(r.strain)) in order]
    if completed:
        progress(f"[loading]     {len(completed)} of {len(order)} relaxations from the checkpoint")
    how = "static solve, LAMMPS verifies" if protocol.solver == "static" else "damped dynamics"
    progress(f"[loading]     three load cases at +e and -e ({how}) ...")
    report = LoadingProgress(state, save, order, len(completed), t_all)
    with stage_errors(report.pending):
        dem = dem_tensor.effective_tensor(
            tagged,
            cal.coefficients(),
            protocol=protocol,
            out=deck_dir,
            comm=comm,
            plane=case.plane,
            progress=report,
            completed=completed,
        )
    state.runs = list(dem.runs)
    if dem.meta.get("solver_reason"):
        progress(f"[loading]     by damped dynamics: {dem.meta['solver_reason']}")
    return dem, completed


def load_line(dem, t_all: float) -> None:
    """The loading stage's last line: the solver, and its steps or LAMMPS's residuals and costs."""
    static = dem.meta.get("static")
    if dem.solver != "static" or static is None:
        progress(f"[loading]     steps {dem.steps()}  {elapsed(t_all)}")
        return
    s = static["seconds"]
    finished = (
        f", {static['finished_by_dynamics']} finished by dynamics" if static["finished_by_dynamics"] else ""
    )
    progress(
        f"[loading]     static: LAMMPS residual force {static['lammps_residual_force']:.1e}, torque "
        f"{static['lammps_residual_torque']:.1e}{finished}; solve {sum(s.values()):.2f} s, verify "
        f"{static['seconds_verify']:.2f} s  {elapsed(t_all)}"
    )


# -- mean field and full field --------------------------------------------------------------------


def mean_field(case: Case, report, cal, pmap=None):
    """Every mean-field scheme and the bounds -> ``(target, realized)``: of the image's fractions and
    the case's moduli, and of the disks' fractions and the moduli the calibration realized (the
    DEM's like for like). With ``pmap`` the shape schemes use its phases' shape families
    (:func:`toolkit.image.shapes.phase_shapes`) for both."""
    from toolkit.image.shapes import phase_shapes

    names = case.phase_names
    voids = [p.name for p in case.phases if p.void]  # joined at corners too: the solid's dual
    shapes = phase_shapes(pmap, void=voids) if pmap is not None else None
    bulk, shear = case.moduli_2d()
    f_image = [report.image_fractions[n] for n in names]
    target = analytic_estimates(
        names, f_image, bulk, shear, plane=case.plane, matrix=case.matrix, shapes=shapes
    )
    realized = cal.realized()
    rb = [realized.get(n, (0.0, 0.0))[0] for n in names]
    rs = [realized.get(n, (0.0, 0.0))[1] for n in names]
    f_part = [report.particle_fractions[n] for n in names]
    total = sum(f_part)
    f_part = [f / total for f in f_part]
    return target, analytic_estimates(
        names, f_part, rb, rs, plane=case.plane, matrix=case.matrix, shapes=shapes
    )


def full_field(case: Case, pmap, *, comm, t_all: float):
    """The FFT reference on the pixel image with the case's target moduli.

    The three load cases are independent solves of the same image: under MPI rank r solves
    ``CASES[r::ranks]`` on one FFT thread and the ranks exchange their results (columns, iteration
    counts and the (2, Ny, Nx) fields that give C's cross terms between cases, about 1 MB per case
    at 256^2), so two ranks take the time of two cases instead
    of three, and no rank spins idle in a broadcast while another computes. An error on one rank
    (a case that does not converge) is raised on every rank.
    """
    bulk, shear = case.moduli_2d()
    tol = solver.reference_tol(bulk, shear)  # energy-consistent C: 1e-5 costs < 2e-10 of C (measured)
    ranks = reduce.size(comm)
    if ranks == 1:
        ff = solver.fullfield_phase_map(pmap, bulk, shear, tol=tol)
    else:
        mine = CASES[reduce.rank(comm) :: ranks]
        part = None
        with together(comm):
            if mine:
                part = solver.fullfield_phase_map(pmap, bulk, shear, tol=tol, cases=mine, workers=1)
        ff = FullFieldResult.combine([p for p in reduce.gather_all(part, comm) if p is not None])
    progress(f"[fullfield]   FFT reference on the pixel image  {elapsed(t_all)}")
    return ff
