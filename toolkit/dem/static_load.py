"""The load cases by the static solver, with LAMMPS as the physics engine and the judge.

:func:`solve_states` solves the linearised bonded network (:class:`~toolkit.dem.solver.StaticSolver`,
one factorisation for every strain) for each load case at +e and -e; :func:`verify_case` then
hands each solved state to LAMMPS in a set-up engine (:func:`toolkit.dem.relax.setup_engine`):

1. ``relax_start.lmp`` restores the unstrained reference and applies the strain through the box
   (``remap``: every disk at its affine position; for gxy every disk rotated by -gxy/2), as for
   a damped relaxation;
2. the solved fluctuation is added: positions x + w, orientations -gxy/2 + w_theta
   (:meth:`~toolkit.lammps.engine.Engine.set_planar_state`), for each of LAMMPS's local atoms;
3. ``run 0`` evaluates the bonds: the deck's residual force and torque (``res_f``, ``res_t``, relative
   to the typical bond force as the stop criterion defines them) are checked against
   ``force_tol``, and the stress is read from ``compute stress/atom`` as after a relaxation;
4. a residual at or above ``force_tol`` (it cannot be for a correct linearisation at 1e-4 strain)
   makes damped dynamics finish from that state (:func:`toolkit.dem.relax.finish_case`: the
   coarse-corrected cycles, then ``relax_finish.lmp``); the run then records both the static
   residual and the steps.

Its own module because it is the one place where a solved state meets LAMMPS: the solver
(:mod:`toolkit.dem.solver`) knows no LAMMPS, the damped dynamics (:mod:`toolkit.dem.relax`) no
solver, and :mod:`toolkit.dem.tensor` only chooses between the two paths.

Which rows go where (MPI)
-------------------------
The solver's ``w`` holds the rows of this rank's block of the packing (:mod:`toolkit.mpi.blocks`);
LAMMPS owns the atoms of its own sub-domain, another set. Each rank asks for the rows of its
LAMMPS atoms by atom ID - 1 with :func:`toolkit.mpi.blocks.fetch` (one ``alltoall`` of the rows that
cross): no rank gathers the whole field (LAMMPS's ``scatter_atoms`` would need the whole array on
every rank, so it is not used).

When the static solve does not apply (:func:`static_reason`)
-------------------------------------------------------------
K must be non-singular but for the rigid translations: every disk in a bonded cluster that spans
the sample (rattlers and islands are floppy; slabs that void layers cut apart each span along the
layers, and the direct solve pins each: :func:`toolkit.dem.operator.factorise`), and every disk's
rotation held by a bond with a shear or bending stiffness. Otherwise, or when the solver cannot
factorise (a singular network it detects) or has no distributed version yet
(:class:`~toolkit.dem.operator.DistributedNotImplemented`), the load cases are relaxed by damped
dynamics and the reason is given once.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from toolkit.calibration.coefficients import Coefficients
from toolkit.dem import relax
from toolkit.dem import solver as static_solver
from toolkit.dem.dynamics import bond_k, packing_types
from toolkit.dem.network import BondEnds, ends_vectors
from toolkit.dem.operator import DistributedNotImplemented
from toolkit.dem.protocol import LoadProtocol
from toolkit.dem.stress import LoadRun
from toolkit.mpi import blocks, reduce
from toolkit.packing.model import Packing

__all__ = ["StaticStates", "static_reason", "solve_states", "verify_case"]

log = logging.getLogger(__name__)


@dataclass
class StaticStates:
    """The solved states of the load cases still to run, and what they cost.

    Attributes
    ----------
    packing : Packing
        The packing (this rank's block under MPI) whose rows ``w`` of each solution are.
    solutions : dict
        (case, signed strain) -> :class:`~toolkit.dem.solver.Solution`.
    seconds : dict
        The solver's own (assemble, factorise, solve), s.
    operator : StaticOperator or None
        The solver's operator (K and the bond blocks), for the run folder's dynamics plan to use
        instead of assembling them again; the caller drops it once the folder is written.
    """

    packing: Packing
    solutions: dict
    seconds: dict
    operator: object = None
    verify_seconds: float = 0.0
    fallbacks: int = 0
    residuals: list = field(default_factory=list)

    def meta(self) -> dict:
        """What the tensor's meta records of the static path: costs and residuals."""
        res = np.array(self.residuals).reshape(-1, 2) if self.residuals else np.zeros((0, 2))
        solve = [float(s.residual) for s in self.solutions.values()]
        return {
            "seconds": dict(self.seconds),
            "seconds_verify": self.verify_seconds,
            "solve_residual": max(solve) if solve else None,
            "lammps_residual_force": float(res[:, 0].max()) if len(res) else None,
            "lammps_residual_torque": float(res[:, 1].max()) if len(res) else None,
            "finished_by_dynamics": self.fallbacks,
        }


def static_reason(packing: Packing, coefficients: Coefficients, comm=None) -> str | None:
    """Why K of ``packing`` is singular beyond the rigid translations (module notes), or None.

    Collective for a distributed packing (a connected-component search and two reductions).
    """
    from toolkit.packing.spanning import spanning_clusters

    keep, span = spanning_clusters(packing, comm)
    outside = int(reduce.total(float(np.count_nonzero(~keep)), comm))
    if outside:
        return f"{outside} disks are outside the clusters that span the sample (floppy in the operator)"
    if span.rank == 0:
        return "no bonded cluster spans the sample (an island: its rotation is floppy in the operator)"
    if packing.part is not None and span.rank == 1:
        return (
            "the network is slabs that span the sample in one direction only; the distributed static "
            "solver (PCG) needs them joined"
        )
    ends = BondEnds(packing, comm)
    _, _, names = packing_types(packing, ends.comm)
    k = bond_k(packing, coefficients.for_packing(names), ends=ends)
    _, L = ends_vectors(packing, ends)
    rot = k[:, 1] * L**2 / 4 + k[:, 2]  # the rotation stiffness each bond gives both its disks
    free = int(reduce.total(float(np.count_nonzero(ends.add(rot, rot) <= 0)), comm))
    if free:
        return f"{free} disks have no bond with a shear or bending stiffness (their rotation is floppy)"
    return None


#: relative residual of the loading's PCG (a distributed packing; the direct solve reaches ~1e-15).
#: The stress LAMMPS measures of the solved state moves about linearly with it, far below what the
#: loading promises (2e-4 of max |C|). Measured against a 1e-10 solve: the 16k oil-shale packing,
#: 2 ranks, the loading's C (LAMMPS's virial) differs by 1.1e-7 / 1.4e-7 / 6.8e-7 / 2.5e-6 of max |C|
#: at 1e-5 / 3e-5 / 1e-4 / 3e-4, LAMMPS's residual force 1.74e-4 at 1e-10 and 1e-5 (the bonds'
#: nonlinearity at 1e-4 strain, not the solve), 1.85e-4 at 1e-4, 2.5e-4 at 3e-4 (force_tol 1e-2);
#: a tagged 300 x 300 lattice at 1000:1 (bench_static_mpi.py, the operator's C): 3.2e-6 at 1e-4,
#: 2.5e-7 at 1e-5, in 16 / 21 iterations instead of 45-47 at 1e-10. 1e-4 keeps 60x margin on the
#: promise at that contrast; at 10^6 disks each iteration is ~2.5 s of the loading.
LOAD_RTOL = 1e-4


def solve_states(
    packing: Packing, coefficients: Coefficients, todo, *, comm=None
) -> tuple[StaticStates | None, str | None]:
    """Solve every (case, signed strain) of ``todo``: ``(states, None)``, or ``(None, reason)`` when
    the static solve does not apply (:func:`static_reason`, a singular factorisation, no distributed
    solver yet). Collective (every rank calls it with its block)."""
    reason = static_reason(packing, coefficients, comm)
    if reason is not None:
        return None, reason
    try:
        # through the module: a test may hand in another solver of the same interface
        solver = static_solver.StaticSolver(packing, coefficients, comm=comm, rtol=LOAD_RTOL)
    except DistributedNotImplemented:
        return None, "the static solver of a distributed packing is not available yet"
    except RuntimeError as exc:  # SingularOperator (CHOLMOD: not positive definite)
        if "singular" not in str(exc):
            raise
        return None, f"the linear operator is singular ({exc})"
    # one solve of every case at its first strain (the PCG iterates them together); K w = f is
    # linear in the strain, so the state of -e is exactly minus that of +e (no second solve)
    todo = [(case, float(e)) for case, e in todo]
    first = {}
    for case, e in todo:
        first.setdefault(case, e)
    strains = [static_solver.unit_strain(c, e) for c, e in first.items()]
    solved = dict(zip(first, solver.solve_many(strains), strict=True))
    solutions = {(case, e): _scaled(solved[case], e / first[case]) for case, e in todo}
    finite = reduce.minimum(float(all(np.isfinite(s.w).all() for s in solutions.values())), comm)
    if not finite:
        return None, "the static solve gave a non-finite state (a singular network)"
    return StaticStates(packing, solutions, dict(solver.seconds), operator=solver.op), None


def _scaled(sol, factor: float):
    """The solution of ``factor`` times its strain (the state of a linear system scales with its load)."""
    if factor == 1.0:
        return sol
    return replace(
        sol,
        strain=tuple(factor * v for v in sol.strain),
        w=factor * sol.w,
        stress=factor * sol.stress,
    )


def verify_case(
    engine,
    folder: Path,
    case: str,
    strain: float,
    states: StaticStates,
    protocol: LoadProtocol,
    *,
    finish=None,
) -> LoadRun:
    """Write the solved state of (``case``, ``strain``) into the set-up ``engine``, ``run 0``, judge it.

    ``finish()`` returns ``(grid, dynamics)`` for damped dynamics to finish from a state whose
    residual is at or above ``force_tol`` (called only then; collective). Returns the
    :class:`~toolkit.dem.stress.LoadRun` (``solver = "static"``). Collective.
    """
    solution = states.solutions[(case, float(strain))]
    t0, where = relax.begin_case(engine, case, strain)
    with relax.blowups(protocol, where):
        # the solved states' stresses set the floor of any dynamics that must finish this one
        scale = relax.stress_scale((s.stress, e) for (_, e), s in states.solutions.items())
        relax.start_case(engine, folder, case, strain, scale)
        xy, theta = local_state(engine, states.packing, solution, reduce_comm(engine, states.packing))
        engine.set_planar_state(xy, theta)
        engine.command("run 0 post no", where=where)
        res_f, res_t = engine.variable("res_f"), engine.variable("res_t")
        states.residuals.append((res_f, res_t))
        if res_f < protocol.force_tol and res_t < protocol.force_tol:
            sigma, check = relax.measured_stress(engine)
            reduce.barrier(engine.comm)
            seconds = time.perf_counter() - t0
            states.verify_seconds += seconds
            return LoadRun(
                case=case,
                strain=float(strain),
                steps=0,
                residual_force=res_f,
                residual_torque=res_t,
                stress_error=None,
                stress=tuple(float(s) for s in sigma),
                pressure_check=check,
                seconds=seconds,
                solver="static",
                static_residual_force=res_f,
                static_residual_torque=res_t,
            )
        log.warning(
            "%s: LAMMPS residual of the static state force %.3g, torque %.3g (force_tol %g): damped "
            "dynamics finishes",
            where,
            res_f,
            res_t,
            protocol.force_tol,
        )
        states.fallbacks += 1
        grid, dyn = finish() if finish is not None else (None, None)
        coarse_state = relax.finish_case(engine, folder, protocol, grid=grid, dynamics=dyn)
    run = relax.case_result(
        engine,
        case,
        strain,
        protocol,
        t0,
        where,
        coarse_state,
        solver="static",
        static_residual_force=res_f,
        static_residual_torque=res_t,
    )
    states.verify_seconds += run.seconds
    return run


def reduce_comm(engine, packing: Packing):
    """The communicator of the packing's blocks: the engine's for a distributed one, else None."""
    return engine.comm if packing.part is not None else None


def local_state(engine, packing: Packing, solution, comm) -> tuple[np.ndarray, np.ndarray]:
    """Positions (nlocal, 2) and rotations (nlocal,) of LAMMPS's local atoms in the solved state.

    LAMMPS holds them at their affine positions (``relax_start.lmp``); each gets its row of the
    fluctuation w, asked from the row's owner by atom ID - 1 (:func:`toolkit.mpi.blocks.fetch`,
    collective for a distributed packing). The rotation is the total one: the material spin
    -gxy/2 plus w_theta.
    """
    ids = engine.local_ids()
    w = blocks.fetch(comm, packing, np.asarray(solution.w, float), ids - 1)
    w = np.asarray(w, float).reshape(len(ids), 3)
    xy = np.zeros((0, 2))
    if len(ids):
        xy = np.array(engine.atom_array("x", rows=len(ids), dim=3)[: len(ids), :2])
    spin = -0.5 * float(solution.strain[2])
    return xy + w[:, :2], spin + w[:, 2]
