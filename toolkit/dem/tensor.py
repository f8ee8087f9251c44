"""The effective tensor of a bonded packing: six load-case runs on one LAMMPS instance, one tensor.

:func:`effective_tensor` writes a run folder (:mod:`toolkit.dem.run_folder`), runs the three load
cases exx, eyy, gxy at +e and -e through the LAMMPS Python interface, reads the stress from
per-atom virials and returns an :class:`~toolkit.dem.stress.EffectiveTensor`. Two solvers
(``protocol.solver``, :mod:`toolkit.dem.protocol`): ``static`` (default) solves the linearised
network once for all strains and LAMMPS verifies each solved state by ``run 0``
(:mod:`toolkit.dem.static_load`; damped dynamics finishes a state it does not accept);
``dynamics`` relaxes each case by damped dynamics (:mod:`toolkit.dem.relax`). A scene the static
solve does not model falls back to dynamics, said once in the log and in ``meta["solver_reason"]``.
The six runs share one LAMMPS instance (one ``read_data``): ``relax_start.lmp`` restores the
unstrained reference exactly before each, so runs already done (a checkpoint) can be skipped
without changing the others. :func:`run_case` is one relaxation on a fresh engine, what
``lmp -in load.lmp`` of the run folder does. Its own module because it is the DEM stage's entry point
(the pipeline, the calibration and ``rve-toolkit load`` call it), above everything else in
:mod:`toolkit.dem`.

Under MPI every rank runs the same calls on its own block of the packing (:mod:`toolkit.mpi.blocks`;
a whole packing is distributed first, so one mechanism serves both): the dynamics are planned
from per-rank sums, reductions and a distributed Lanczos iteration, the data file is streamed
through rank 0, which writes the run folder; all ranks read it (LAMMPS distributes the atoms
itself), and every reduction (stress, residuals) is over all ranks, so all ranks return the same
tensor. No per-disk or per-bond array is gathered on one rank.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from toolkit.calibration.coefficients import Coefficients
from toolkit.dem import relax, static_load
from toolkit.dem.protocol import LoadProtocol, solver_for, strains
from toolkit.dem.run_folder import remove_folder, temporary_folder, write_run_folder
from toolkit.dem.stress import CASES, PICTURE_CASE, EffectiveTensor, LoadRun, stiffness_from_cases
from toolkit.errors import InputError
from toolkit.mpi import blocks, reduce
from toolkit.mpi.ranks import is_shared
from toolkit.packing.model import Packing

__all__ = ["effective_tensor", "run_case"]

log = logging.getLogger(__name__)


def run_case(engine, folder: str | os.PathLike, case: str, strain: float, protocol: LoadProtocol) -> LoadRun:
    """Set up a fresh ``engine`` from ``folder`` and run one relaxation (what ``lmp -in load.lmp`` does)."""
    relax.setup_engine(engine, folder)
    return relax.relax_case(engine, folder, case, strain, protocol)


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
        Solver, strain amplitude, tolerances, damping... (defaults: the static solver, LAMMPS
        verifying every solved state; < 0.1 % error in C by dynamics).
    out : path-like, optional
        Run folder to keep (deck, data file, system file, run_lmp.sh); default a temporary one,
        removed afterwards.
    comm : mpi4py communicator, optional
        Default ``MPI.COMM_WORLD``; every rank must call this function.
    plane : {"strain", "stress"}
        Interpretation of the 2D moduli for the 3D reading in the result.
    progress : callable, optional
        ``progress(run, done, total)`` after each load case and strain (a :class:`LoadRun`;
        ``done`` of ``total`` finished), on every rank.
    completed : sequence of LoadRun, optional
        Runs already done (a checkpoint of an interrupted run of the same packing, coefficients
        and protocol): they are not run again. Each run starts from the restored reference, so
        skipping some does not change the others.

    Returns
    -------
    EffectiveTensor
        C (Pa, Voigt xx yy xy, engineering shear), with per-run steps, residuals and timings;
        ``meta["solver"]`` says which solver produced it (``meta["solver_reason"]`` why dynamics
        ran when static was asked for), ``meta["static"]`` the static solver's costs and LAMMPS's
        residuals of the solved states.
    """
    from toolkit.lammps.engine import mpi_comm

    protocol = protocol or LoadProtocol()
    comm = comm if comm is not None else mpi_comm()
    packing = blocks.distribute(packing, comm)  # one mechanism: a block per rank (whole on one rank)
    _check_inputs(packing, cases)
    t_all = time.perf_counter()
    done = {(r.case, float(r.strain)): r for r in completed}
    todo = [(c, float(e)) for c in cases for e in strains(protocol) if (c, float(e)) not in done]
    method, reason = solver_for(protocol)
    states = None
    if method == "static" and todo:
        states, reason = static_load.solve_states(packing, coefficients, todo, comm=comm)
        method = "static" if states is not None else "dynamics"
    if reason is not None:
        log.info("load cases relaxed by damped dynamics: %s", reason)
    temporary = out is None
    folder = temporary_folder(comm) if temporary else Path(out)
    t0 = time.perf_counter()
    try:
        operator = states.operator if states is not None else None
        dyn = write_run_folder(folder, packing, coefficients, protocol, comm=comm, operator=operator)
    except BaseException:
        if temporary:
            remove_folder(folder, comm)
        raise
    folder_seconds = time.perf_counter() - t0
    if states is not None:
        states.operator = None  # its memory back before LAMMPS reads the packing
    t0 = time.perf_counter()
    plan = _Plan(packing, coefficients, folder, protocol, dyn, cases, done, comm)
    runs, pictured, setup_seconds = _load_cases(plan, states, progress, temporary=temporary)
    meta = {
        "protocol": asdict(protocol),
        "solver": method,
        "solver_reason": reason,
        "timestep": dyn.timestep,
        "omega_max": dyn.omega_max,
        "omega_max_bound": dyn.omega_bound,
        "n_disks": packing.n,
        "n_bonds": int(packing.n_bonds),
        "ranks": reduce.size(comm),
        "seconds_run_folder": folder_seconds,
        "seconds_setup": setup_seconds,
        "seconds_total": time.perf_counter() - t0,
        "seconds_all": time.perf_counter() - t_all,
        "run_folder": None if temporary else str(folder),
    }
    if states is not None:
        meta["static"] = states.meta()
    C = _stiffness(runs, cases, protocol)
    return EffectiveTensor(C=C, runs=tuple(runs), plane=plane, meta=meta, disk_stress=pictured)


def _check_inputs(packing: Packing, cases: tuple[str, ...]) -> None:
    """Refuse a packing without bonds and unknown load cases (before any folder is made)."""
    if not packing.n_bonds:
        raise InputError("packing has no bonds: bond it before loading")
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        raise InputError(f"load case '{unknown[0]}' must be one of {', '.join(CASES)}")


@dataclass(frozen=True)
class _Plan:
    """What every run of one :func:`effective_tensor` shares: packing, folder, protocol, the runs done."""

    packing: Packing
    coefficients: Coefficients
    folder: Path
    protocol: LoadProtocol
    dyn: object
    cases: tuple[str, ...]
    done: dict
    comm: object

    def grid(self):
        """The coarse grid of damped dynamics (None when ``protocol.coarse`` is 0; collective)."""
        if self.protocol.coarse <= 0:
            return None
        return relax.coarse_grid_of(self.packing, self.coefficients, self.protocol, comm=self.comm)


def _load_cases(plan: _Plan, states, progress, *, temporary: bool) -> tuple[list[LoadRun], object, float]:
    """Every run of ``plan.cases`` in a written run folder, on one engine: (runs, the per-disk
    stresses of :data:`~toolkit.dem.stress.PICTURE_CASE` at +e or None, setup seconds).

    The runs done are reused, not run; with ``states`` (the solved states) each is verified by
    LAMMPS (:func:`toolkit.dem.static_load.verify_case`), else relaxed by damped dynamics. A
    temporary folder is removed afterwards, also on an error (after every rank has left LAMMPS
    when the error is shared by all ranks).
    """
    from toolkit.lammps.engine import Engine

    comm = plan.comm
    todo = any((c, float(e)) not in plan.done for c in plan.cases for e in strains(plan.protocol))
    try:
        with Engine(comm=comm) as engine:
            setup_seconds = relax.setup_engine(engine, plan.folder) if todo else 0.0
            runs, pictured = _run_all(engine, plan, states, progress)
    except BaseException as exc:
        if is_shared(exc):  # every rank is here: none still reads the folder
            reduce.barrier(comm)
        if temporary:  # an error of one rank: no collective (see parallel)
            remove_folder(plan.folder, comm)
        raise
    reduce.barrier(comm)
    if temporary:
        remove_folder(plan.folder, comm)
    return runs, pictured, setup_seconds


def _run_all(engine, plan: _Plan, states, progress) -> tuple[list[LoadRun], object]:
    """The runs of ``plan.cases`` at every strain, in order, on the set-up ``engine``; the done reused.

    Returns the runs and the per-disk stresses of :data:`~toolkit.dem.stress.PICTURE_CASE` at +e,
    read right after that run (:func:`toolkit.dem.relax.disk_stresses`); None when that run was
    reused (a checkpoint holds no per-disk stresses) or not asked for.

    The coarse grid of damped dynamics is built once, when a run first needs it (never for static
    states LAMMPS accepts).
    """
    runs: list[LoadRun] = []
    protocol = plan.protocol
    total = len(plan.cases) * len(strains(protocol))
    grid: list = []
    pictured = None

    def finish():
        if not grid:
            grid.append(plan.grid())
        return grid[0], plan.dyn

    for case in plan.cases:
        for e in strains(protocol):
            if (case, float(e)) in plan.done:
                runs.append(plan.done[(case, float(e))])
                continue
            if states is not None:
                run = static_load.verify_case(engine, plan.folder, case, e, states, protocol, finish=finish)
            else:
                g, dyn = finish()
                scale = relax.stress_scale((r.stress, r.strain) for r in runs)
                run = relax.relax_case(
                    engine, plan.folder, case, e, protocol, grid=g, dynamics=dyn, scale=scale
                )
            runs.append(run)
            if case == PICTURE_CASE and e > 0:  # the state is still the solved one: read it now
                pictured = relax.disk_stresses(engine, plan.packing, case, e)
            log.info(
                "%s %+.1e (%s): %d steps, residual %.2e/%.2e, %.2f s",
                case,
                e,
                run.solver,
                run.steps,
                run.residual_force,
                run.residual_torque,
                run.seconds,
            )
            if progress is not None:
                progress(run, len(runs), total)
    return runs, pictured


def _stiffness(runs: Sequence[LoadRun], cases: tuple[str, ...], protocol: LoadProtocol) -> np.ndarray:
    """C from the relaxations' stresses: central differences (or +e alone); NaN columns for the load
    cases not run."""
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
        return C
    return stiffness_from_cases(plus, protocol.strain, minus)
