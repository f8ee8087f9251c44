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
from toolkit.cache import read_entry
from toolkit.calibration import table as calibration
from toolkit.dem import tensor as dem_tensor
from toolkit.dem.stress import CASES
from toolkit.errors import CaseError, ConvergenceError, EngineError
from toolkit.fullfield import solver
from toolkit.fullfield.result import FullFieldResult
from toolkit.inputs.case import PLANES, Case
from toolkit.inputs.params import derived_seed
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
    "CALIBRATION_SEED_OFFSET",
    "target_spec",
    "calibration_spec",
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
    key["toolkit"] = __version__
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
    tagged, report = tags.tag_packing(bonded, pmap, voids, comm)
    progress(
        f"[tagging]     {tagged.n} disks kept ({report.removed_void} void, {report.removed_disconnected} "
        f"disconnected removed), {tagged.coordination:.2f} bonds per disk  {elapsed(t_all)}"
    )
    return tagged, report


# -- calibration ----------------------------------------------------------------------------------

#: seed offset of the calibration packing: never the case's own packing
CALIBRATION_SEED_OFFSET = 1_000_003


def target_spec(case: Case, *, particles: int | None = None):
    """Spec of the packing calibrated coefficients are for: the case's, with ``particles`` disks."""
    return case.packing_spec(particles=particles)


def calibration_spec(case: Case, *, particles: int | None = None):
    """Spec of the single-phase calibration packing: the case's statistics, another seed.

    ``particles`` is the size of the packing the coefficients are for (:func:`target_spec`); the
    calibration packing has that size too, at most 16,000 when it is the case's own (the response
    per Kr is size-independent to well under 1% beyond a few thousand disks).
    """
    base = target_spec(case, particles=particles)
    n = base.n if particles is not None else min(base.n, 16000)
    spec = replace(base, n=n, seed=derived_seed(base.seed, CALIBRATION_SEED_OFFSET))
    spec.validate()
    return spec


def case_calibration(
    case: Case,
    *,
    particles: int | None = None,
    plane: str | None = None,
    r_mean: float | None = None,
    cache: Path | None = None,
    comm=None,
    phase_map=None,
    started=None,
):
    """Per-phase bond coefficients of a case (see :mod:`toolkit.calibration.table`).

    The coefficients are for packings of the case with ``particles`` disks (default: the case's
    ``[packing] particles``), measured on a calibration packing of that size (:func:`calibration_spec`).
    ``r_mean`` is the mean disk radius of the packing they are for; default: predicted for that
    packing's spec (:func:`target_spec`), from the calibration packing (Kb = kb Kr r_mean^2, so
    Kb follows the disk size: at fixed Kr it scales as 1 / particles in a given sample).
    ``phase_map`` (default: the case's image, read here) decides that the case has solid.
    ``started()``, if given, is called once every input is checked, before any measuring.
    """
    t0 = time.perf_counter()
    plane = plane or case.plane
    if plane not in PLANES:
        raise CaseError(f"plane={plane!r} must be one of {', '.join(PLANES)}")
    target = target_spec(case, particles=particles)
    spec = calibration_spec(case, particles=particles)
    if phase_map is not None:
        fractions = [phase_map.fractions[n] for n in case.phase_names]
    else:
        fractions = case_fractions(case, require_solid=True)
    check_solid(case, fractions)
    preflight(case, spec, None, particles=particles, comm=comm)
    if started is not None:
        started()
    table, cached = calibration.calibration_table(spec, cache=cache, comm=comm)
    if r_mean is None:
        r_mean = target.nominal_radii()[2] * table.r_mean_ratio
    bulk, shear = case.moduli_2d(plane)
    voids = [p.name for p in case.phases if p.void]
    cal = calibration.calibrate(case.phase_names, bulk, shear, table, r_mean=r_mean, plane=plane, voids=voids)
    return calibration.with_cost(cal, cached=cached, seconds=time.perf_counter() - t0)


def calibration_stage(case: Case, spec, tagged, pmap, state, save, *, cache: Path, comm, t_all: float):
    """The run's calibration: from the checkpoint, or of the case for the tagged packing (and saved)."""
    t0 = time.perf_counter()
    if state.calibration is not None:
        origin = "from the checkpoint"
    else:
        # calibration packing of the same size as this one (the response per Kr has a size effect)
        with stage_errors("calibration"):
            cal = case_calibration(
                case,
                particles=min(spec.n, 16000),
                r_mean=tagged.mean_radius,
                cache=cache,
                comm=comm,
                phase_map=pmap,
            )
        origin = "from cache" if cal.cached else "measured"
        state.calibration = cal
        state.timing["calibration"] = time.perf_counter() - t0
        save()
    cal = state.calibration
    progress(
        f"[calibration] table {origin}; reachable nu2D "
        f"[{cal.table.nu_range[0]:.3f}, {cal.table.nu_range[1]:.3f}]  {elapsed(t_all)}"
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


def mean_field(case: Case, report, cal):
    """PSCM and bounds -> ``(target, realized)``: of the image's fractions and the case's moduli, and
    of the disks' fractions and the moduli the calibration realized (the DEM's like for like)."""
    names = case.phase_names
    bulk, shear = case.moduli_2d()
    f_image = [report.image_fractions[n] for n in names]
    target = analytic_estimates(names, f_image, bulk, shear, plane=case.plane, matrix=case.matrix)
    realized = cal.realized()
    rb = [realized.get(n, (0.0, 0.0))[0] for n in names]
    rs = [realized.get(n, (0.0, 0.0))[1] for n in names]
    f_part = [report.particle_fractions[n] for n in names]
    total = sum(f_part)
    f_part = [f / total for f in f_part]
    return target, analytic_estimates(names, f_part, rb, rs, plane=case.plane, matrix=case.matrix)


def full_field(case: Case, pmap, *, comm, t_all: float):
    """The FFT reference on the pixel image with the case's target moduli.

    The three load cases are independent solves of the same image: under MPI rank r solves
    ``CASES[r::ranks]`` on one FFT thread and the ranks exchange their columns (three 3-vectors
    and their iteration counts, not the fields), so two ranks take the time of two cases instead
    of three, and no rank spins idle in a broadcast while another computes. An error on one rank
    (a case that does not converge) is raised on every rank.
    """
    bulk, shear = case.moduli_2d()
    ranks = reduce.size(comm)
    if ranks == 1:
        ff = solver.fullfield_phase_map(pmap, bulk, shear)
    else:
        mine = CASES[reduce.rank(comm) :: ranks]
        part = None
        with together(comm):
            if mine:
                part = solver.fullfield_phase_map(pmap, bulk, shear, cases=mine, workers=1)
        ff = FullFieldResult.combine([p for p in reduce.gather_all(part, comm) if p is not None])
    progress(f"[fullfield]   FFT reference on the pixel image  {elapsed(t_all)}")
    return ff
