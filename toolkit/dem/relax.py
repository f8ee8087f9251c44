"""One relaxation of one load case in a set-up LAMMPS engine, and the result it is checked for.

:func:`setup_engine` runs a run folder's ``load.lmp`` without its relaxation (packing, unstrained
reference, fixes); :func:`relax_case` then relaxes one load case: ``relax_start.lmp`` restores the
reference and applies the strain step, the driver's coarse-corrected cycles run (:func:`coarse_grid_of`,
:mod:`toolkit.dem.coarse`), ``relax_finish.lmp`` relaxes until the deck's stop criterion holds
(:mod:`toolkit.dem.protocol`), and the stress is read from the per-atom virials. Its own module because
it is the only part of the DEM stage that drives LAMMPS (through the :class:`~toolkit.lammps.engine.Engine`'s
named methods); :mod:`toolkit.dem.tensor` runs it six times on one engine.

Method
------
- **Affine start.** Each relaxation starts from the unstrained bonded reference with the strain
  applied through the box with ``remap`` (``change_box``): every disk starts at its affine
  position, and for gxy every disk also starts rotated by the macroscopic spin -e/2. Only the
  non-affine fluctuation has to relax. Every relaxation starts at a multiple of 8 checks, so the
  stop criterion's delay line samples at the same relative steps as in a standalone run.
- **Coarse-scale corrections** (``protocol.coarse``, default a grid of 4 mean diameters;
  :mod:`toolkit.dem.coarse`). Damped dynamics alone needs ~sqrt(N) steps: the non-affine field's
  longest waves span the cell (measured N^0.57 per relaxation, 1440-2960 steps at 16k-64k on the
  oil-shale sample). Between ``relax_start.lmp`` and ``relax_finish.lmp`` the driver runs cycles
  of ``protocol.cycle`` (50) damped steps, each followed by one correction of the long waves on a
  periodic bilinear grid (Voigt stiffness of the bonds per element, one sparse LU per run, exact
  line search on the linear response: a descent step whatever the operator's error). The cycles
  hand over to relax_finish.lmp when their own geometric estimate of the remaining stress change
  is below ``tol`` or when they stall (latest change above half the one four cycles back: at
  1000:1 the Voigt operator's corrections stop helping); the deck's stop criterion, from fresh
  windows, then decides convergence as in a plain relaxation. 16k: 460-610 steps per relaxation
  instead of 1440-2160, C within 2e-4 of a tight reference; 64k: ~450 steps for exx instead of
  2960 (the count no longer grows with N). ``coarse=0`` gives the plain relaxation, step for
  step what a standalone ``lmp -in load.lmp`` of the run folder does.
- **Failures are errors.** Reaching ``max_steps`` raises :class:`~toolkit.errors.ConvergenceError`
  naming the residuals reached; kinetic energy above the elastic energy the strain step put in
  (impossible with damping) or NaN raises it as an instability; lost atoms are a LAMMPS error.

Every rank runs the same calls; LAMMPS distributes the atoms, and every reduction (stress,
residuals) is over all ranks, so all ranks return the same :class:`~toolkit.dem.stress.LoadRun`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from pathlib import Path

import numpy as np

from toolkit.calibration.coefficients import Coefficients
from toolkit.dem.dynamics import Dynamics, bond_k, packing_types
from toolkit.dem.network import BondEnds, ends_vectors
from toolkit.dem.protocol import LoadProtocol
from toolkit.dem.stress import DiskStress, LoadRun, average_stress, disk_stress, tension_positive
from toolkit.errors import ConvergenceError, EngineError, InputError
from toolkit.mpi import blocks, reduce
from toolkit.packing.model import Packing

__all__ = [
    "setup_engine",
    "relax_case",
    "begin_case",
    "start_case",
    "finish_case",
    "blowups",
    "case_result",
    "measured_stress",
    "disk_stresses",
    "coarse_grid_of",
]

log = logging.getLogger(__name__)

#: LAMMPS errors that mean the dynamics blew up (disks moved by more than the ghost cutoff).
_BLOWUP = ("Bond atoms", "Lost atoms", "Out of range atoms", "Non-numeric atom coords", "BPM bond broke")


def setup_engine(engine, folder: str | os.PathLike) -> float:
    """Run ``load.lmp`` of ``folder`` in ``engine`` without its relaxation: packing, reference, fixes.

    The deck runs in ``folder`` and reads its files by their names there, so a folder whose path has
    spaces or non-ASCII characters works (no path enters a LAMMPS command; see :mod:`toolkit.lammps.engine`).
    Returns the wall time, s. All ranks of the engine call it.
    """
    folder = Path(folder)
    reduce.barrier(engine.comm)
    t0 = time.perf_counter()
    # the deck's own file names (packing.data, system.lmp, relax_*.lmp), relative to the folder it
    # runs in: ``cd FOLDER && lmp -in load.lmp -var relax no`` (see toolkit.lammps.engine, file names)
    engine.run_deck(folder / "load.lmp", variables={"relax": "no"})
    reduce.barrier(engine.comm)
    return time.perf_counter() - t0


#: the deck's equal-style variables :func:`relax_case` reads after a relaxation
_RESULT_VARIABLES = (
    "res_f",
    "res_t",
    "unstable",
    "e_kin",
    "sxx",
    "syy",
    "sxy",
    "err_est",
    "converged",
    "dscale",
    "period",
)


def relax_case(
    engine,
    folder: str | os.PathLike,
    case: str,
    strain: float,
    protocol: LoadProtocol,
    *,
    grid=None,
    dynamics: Dynamics | None = None,
    scale: float = 0.0,
) -> LoadRun:
    """Relax one load case in a set-up ``engine`` (:func:`setup_engine`); check the result.

    Runs ``relax_start.lmp`` (reference restored, strain step) and ``relax_finish.lmp`` (damped
    relaxation until the deck's stop criterion holds) of ``folder``: what ``relax.lmp`` and a
    standalone ``lmp -in load.lmp`` do. With a :class:`~toolkit.dem.coarse.CoarseGrid` (and the run's
    ``dynamics``, for the damping per type), cycles of ``protocol.cycle`` damped steps each followed
    by a coarse correction come in between (:func:`_coarse_relax`); the same criterion then holds
    sooner. Any number of relaxations may follow one setup: each starts from the restored reference.
    ``scale`` (Pa per unit strain): the largest stress per unit strain of the loading's earlier
    relaxations (:func:`stress_scale`), which sets the stop criterion's floor (``relax_start.lmp``);
    0 before any.

    Raises
    ------
    ConvergenceError
        Step limit reached (message gives the residuals reached), or the run became unstable.
    """
    folder = Path(folder)
    t0, where = begin_case(engine, case, strain)
    with blowups(protocol, where):
        start_case(engine, folder, case, strain, scale)
        coarse_state = finish_case(engine, folder, protocol, grid=grid, dynamics=dynamics)
    return case_result(engine, case, strain, protocol, t0, where, coarse_state)


def begin_case(engine, case: str, strain: float) -> tuple[float, str]:
    """Ready ``engine`` for a load case (its index variables deleted; collective): (start time, name)."""
    for name in ("case", "strain", "s_scale"):  # index variables: redefining needs a delete first
        engine.command(f"variable {name} delete", where="relax_case")
    reduce.barrier(engine.comm)
    return time.perf_counter(), f"load case {case} at strain {strain:+.3g}"


def start_case(engine, folder: Path, case: str, strain: float, scale: float = 0.0) -> None:
    """``relax_start.lmp``: the unstrained reference restored, the strain applied through the box
    (``remap``: every disk at its affine position; for gxy every disk rotated by -gxy/2); ``scale``
    the stop criterion's stress scale (:func:`relax_case`)."""
    variables = {"case": case, "strain": repr(float(strain)), "s_scale": repr(float(scale))}
    engine.run_deck(Path(folder) / "relax_start.lmp", variables=variables)


def stress_scale(pairs) -> float:
    """The largest stress norm per unit strain of ``(stress, strain)`` pairs, Pa: the stop
    criterion's scale for the next relaxation (0 for none)."""
    return max((_stress_norm(np.asarray(s, float)) / abs(e) for s, e in pairs if e), default=0.0)


def finish_case(engine, folder: Path, protocol: LoadProtocol, *, grid=None, dynamics=None) -> dict | None:
    """Damped dynamics from the current state to the deck's stop criterion: the coarse-corrected
    cycles when ``grid`` (:func:`_coarse_relax`; needs the run's ``dynamics``), then
    ``relax_finish.lmp``. Returns what the cycles did, None without a grid."""
    if grid is not None and dynamics is None:
        raise InputError("relax_case: a coarse grid needs the run's dynamics (damping per atom type)")
    coarse_state = _coarse_relax(engine, grid, dynamics, protocol) if grid is not None else None
    engine.run_deck(Path(folder) / "relax_finish.lmp")
    return coarse_state


@contextlib.contextmanager
def blowups(protocol: LoadProtocol, where: str):
    """A LAMMPS error that means the disks flew apart (``_BLOWUP``) becomes a
    :class:`~toolkit.errors.ConvergenceError` naming ``where``."""
    try:
        yield
    except EngineError as exc:
        if any(sign in str(exc) for sign in _BLOWUP):
            raise ConvergenceError(
                f"{where}: unstable (disks flew apart before the first check): {exc}; the time step is "
                f"too large for the stiffest bond: lower dt_safety ({protocol.dt_safety})"
            ) from exc
        raise


def case_result(
    engine,
    case: str,
    strain: float,
    protocol: LoadProtocol,
    t0: float,
    where: str,
    coarse_state: dict | None,
    **static,
) -> LoadRun:
    """The :class:`~toolkit.dem.stress.LoadRun` of a relaxation that just ended (collective): the
    deck's variables checked (:func:`_check_converged`), the stress read from the per-atom virials.

    ``static``: ``solver``, ``static_residual_force``, ``static_residual_torque`` of a static state
    the relaxation finished from.
    """
    reduce.barrier(engine.comm)
    seconds = time.perf_counter() - t0
    steps = engine.timestep - int(round(engine.variable("step0")))
    var = {name: engine.variable(name) for name in _RESULT_VARIABLES}
    _check_converged(var, steps, protocol, where)
    _log_relaxation(var, coarse_state, where)
    sigma, check = measured_stress(engine)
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
        **static,
    )


def _check_converged(var: dict, steps: int, protocol: LoadProtocol, where: str) -> None:
    """Raise :class:`~toolkit.errors.ConvergenceError` if the relaxation became unstable or stopped
    at the step limit (``var``: the deck's variables after it)."""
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


def _log_relaxation(var: dict, coarse_state: dict | None, where: str) -> None:
    """Debug log of how a relaxation ended: its final damping and sampling, its coarse corrections."""
    log.debug(
        "%s: final damping %.3g x the initial, stop-criterion sampling every %d steps",
        where,
        var["dscale"],
        int(var["period"]),
    )
    if coarse_state is not None:
        log.debug(
            "%s: %d coarse corrections (%s), last line-search length %.3g",
            where,
            coarse_state["corrections"],
            coarse_state["handover"],
            coarse_state["alpha"],
        )


def measured_stress(engine) -> tuple[np.ndarray, float]:
    """The average stress (xx, yy, xy) from the per-atom virials, and its relative difference from
    LAMMPS's own ``compute pressure ... virial`` (a check of the reading; collective)."""
    nlocal = engine.nlocal()
    satom = engine.compute_per_atom("satom")
    area = engine.thermo("vol")  # current (strained) cell area: Cauchy stress, as compute pressure
    sigma = average_stress(np.asarray(satom)[:nlocal] if nlocal else np.zeros((0, 6)), area, comm=engine.comm)
    pvir = engine.compute_vector("pvir")
    from_pressure = tension_positive(pvir[[0, 1, 3]])
    scale = max(float(np.abs(sigma).max()), 1e-300)
    return sigma, float(np.abs(sigma - from_pressure).max() / scale)


def disk_stresses(engine, packing: Packing, case: str, strain: float) -> DiskStress:
    """Each disk's stress in the state LAMMPS holds now (after a run's :func:`measured_stress`), in
    the packing's row order (collective).

    The ``compute stress/atom`` rows of LAMMPS's local atoms, divided by their own areas
    (:func:`~toolkit.dem.stress.disk_stress`), go to the rank whose block holds each disk (atom
    ID - 1 is its global row; :func:`toolkit.mpi.blocks.scatter_add`, the one ``alltoall`` of the
    rows that cross): every rank keeps 3 floats per disk of its own block, and no rank gathers the
    whole packing (the picture streams the blocks to rank 0 as packing.png does).
    """
    ids = engine.local_ids()
    n = len(ids)
    values = np.zeros((0, 3))
    if n:
        satom = np.asarray(engine.compute_per_atom("satom"))[:n]
        values = disk_stress(satom, np.array(engine.atom_array("radius", rows=n)[:n]))
    comm = engine.comm if packing.part is not None else None
    rows = packing.rows
    stress = np.column_stack(
        [blocks.scatter_add(comm, packing, ids - 1, values[:, c], rows) for c in range(3)]
    )
    return DiskStress(case=case, strain=float(strain), stress=stress.reshape(rows, 3))


def _stress_norm(s: np.ndarray) -> float:
    """Norm of a Voigt stress (xx, yy, xy) with the shear counted twice (the deck's s_norm)."""
    return float(np.sqrt(s[0] ** 2 + s[1] ** 2 + 2 * s[2] ** 2))


def _coarse_relax(engine, grid, dyn: Dynamics, protocol: LoadProtocol) -> dict:
    """Cycles of damped dynamics and coarse corrections, up to the hand-over to relax_finish.lmp.

    The hand-over test is the deck's criterion on the cycle scale: the remaining change of the
    average stress, extrapolated geometrically from its changes over the last two cycles
    (d2 / (1 - d2/d1), ratio capped at 0.99), below ``tol``, with the residual force and torque
    below ``force_tol``. Each cycle's change includes its correction, so the estimate follows
    the two-level iteration's own geometric convergence. The cycles also stop when they stall: the
    latest change above half the one four cycles back (at high contrast the Voigt operator's
    corrections stop helping, measured at 1000:1, and the damped dynamics carries on alone), and
    at once when the first correction changes the stress by less than ``tol``: nothing long-wave
    to correct (a single-phase packing: the calibration's; damped dynamics settles it in ~100 steps).
    The deck's own criterion then decides convergence, from fresh windows. Returns what it did.
    """
    from toolkit.dem import coarse

    def stress() -> np.ndarray:
        return np.array([engine.variable(n) for n in ("sxx", "syy", "sxy")])

    step0 = int(round(engine.variable("step0")))
    end = step0 + protocol.step_limit
    floor = engine.variable("s_floor")
    history: list[np.ndarray] = []
    changes: list[float] = []
    state = {"corrections": 0, "alpha": float("nan"), "handover": "step limit"}
    while engine.timestep + protocol.cycle < end:
        engine.command(f"run {protocol.cycle}", where="coarse relaxation")
        if engine.variable("unstable") > 0.5:
            state["handover"] = "unstable"
            break
        fix = coarse.correct(engine, grid, stress, dyn.gamma_t, dyn.gamma_r)
        state["corrections"] += 1
        state["alpha"] = fix.alpha
        if state["corrections"] == 1 and fix.stress_change < protocol.tol:  # no long waves (uniform sample)
            state["handover"] = "nothing to correct"
            break
        history.append(stress())
        if len(history) < 2:
            continue
        scale = max(_stress_norm(history[-1]), floor)  # the deck's floor (relax_start.lmp)
        changes.append(_stress_norm(history[-1] - history[-2]) / (scale + 1e-300))
        if len(changes) >= 5 and changes[-1] > 0.5 * changes[-5]:
            state["handover"] = "stalled"
            break
        if len(changes) >= 2:
            q = min(changes[-1] / (changes[-2] + 1e-300), 0.99)
            res_f, res_t = (engine.variable(n) for n in ("res_f", "res_t"))
            if changes[-1] / (1.0 - q) < protocol.tol and max(res_f, res_t) < protocol.force_tol:
                state["handover"] = "converged"
                break
    return state


def coarse_grid_of(packing: Packing, coefficients: Coefficients, protocol: LoadProtocol, *, comm=None):
    """The :class:`~toolkit.dem.coarse.CoarseGrid` of the bonds (collective for a distributed one)."""
    from toolkit.dem.coarse import coarse_grid

    ends = BondEnds(packing, comm)
    _, _, names = packing_types(packing, ends.comm)
    k = bond_k(packing, coefficients.for_packing(names), ends=ends)
    d, _ = ends_vectors(packing, ends)
    xy = np.column_stack([packing.x[ends.i], packing.y[ends.i]])
    return coarse_grid(
        packing.box,
        xy - 0.5 * d,
        d,
        k,
        diameter=2.0 * packing.mean_radius,
        spacing=protocol.coarse,
        comm=ends.comm,
    )
