"""The load cases by the static solver, LAMMPS judging each solved state (toolkit.dem.static_load)."""

from __future__ import annotations

import json
from dataclasses import asdict, replace

import numpy as np
import pytest

from toolkit.calibration.coefficients import Coefficients
from toolkit.dem import solver as static_solver
from toolkit.dem.protocol import LoadProtocol
from toolkit.dem.stress import LoadRun
from toolkit.dem.tensor import effective_tensor
from toolkit.errors import ParameterError
from toolkit.packing.lattice import triangular_lattice
from toolkit.packing.store import save_packing

KR = 1e7  # N/m per unit thickness


def rel(a, b) -> float:
    """Relative max-norm difference of two tensors (of max |b|)."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


@pytest.fixture(scope="module")
def pack():
    """~600 bonded disks of one bonded cluster (as tagging leaves them)."""
    from toolkit.inputs.packing_spec import PackingSpec
    from toolkit.packing.generate import make_packing
    from toolkit.tagging import largest_cluster

    p = make_packing(PackingSpec(n=600, size=(0.004, 0.004), seed=13))
    return p.subset(largest_cluster(p))


@pytest.fixture(scope="module")
def coeffs(pack):
    return Coefficients.single(KR, 0.3 * KR, 0.1 * KR * pack.mean_radius**2)


@pytest.fixture(scope="module")
def static(pack, coeffs):
    return effective_tensor(pack, coeffs)


# -- protocol ----------------------------------------------------------------------------------------


def test_solver_is_validated_and_recorded():
    assert LoadProtocol().solver == "static"
    assert asdict(LoadProtocol(solver="dynamics"))["solver"] == "dynamics"  # cache keys, checkpoints
    with pytest.raises(ParameterError, match=r"solver='fast' must be one of static, dynamics"):
        LoadProtocol(solver="fast")


def test_a_run_written_before_the_static_solver_reads_as_dynamics():
    run = LoadRun("gxy", -1e-4, 120, 1e-3, 2e-3, 1e-5, (1.0, 2.0, 3.0), 1e-15, 0.5)
    old = {k: v for k, v in run.to_dict().items() if k not in ("solver", "static_residual_force")}
    old.pop("static_residual_torque")
    assert LoadRun.from_dict(old) == run and run.solver == "dynamics"
    static = replace(run, steps=0, stress_error=None, solver="static", static_residual_force=3e-5)
    static = replace(static, static_residual_torque=1e-5)
    assert LoadRun.from_dict(json.loads(json.dumps(static.to_dict()))) == static


def test_a_checkpoint_without_the_solver_key_was_dynamics(tmp_path):
    from toolkit.errors import InputError
    from toolkit.pipeline.checkpoint import verify

    new = {"case_sha1": "a", "image_sha1": "b", "particles": 1, "seed": 1, "toolkit_version": "x"}
    old_protocol = {k: v for k, v in asdict(LoadProtocol()).items() if k != "solver"}
    previous = {**new, "protocol": old_protocol}
    verify(previous, {**new, "protocol": asdict(LoadProtocol(solver="dynamics"))}, tmp_path)
    with pytest.raises(InputError, match="solver='dynamics', this run solver='static'"):
        verify(previous, {**new, "protocol": asdict(LoadProtocol())}, tmp_path)


# -- static against dynamics -------------------------------------------------------------------------


@pytest.mark.lammps
def test_static_and_tight_dynamics_give_the_same_tensor(pack, coeffs, static):
    """The same C within 2e-4 of max |C| (the issue's bound), and LAMMPS accepts every solved state.

    Dynamics at tol 3e-5 (10x below the default) stops within ~3e-5 of its equilibrium; the static
    state is the exact equilibrium of the linearised network, and the central difference cancels
    the second-order geometric term LAMMPS adds: measured 1.7e-7 on a 1000-disk packing.
    """
    tight = LoadProtocol(solver="dynamics", tol=3e-5, force_tol=1e-3)
    dynamics = effective_tensor(pack, coeffs, protocol=tight)
    assert static.solver == "static" and dynamics.solver == "dynamics"
    assert rel(static.C, dynamics.C) < 2e-4, rel(static.C, dynamics.C)
    assert all(r.solver == "static" and r.steps == 0 for r in static.runs)
    assert all(r.solver == "dynamics" and r.steps > 0 for r in dynamics.runs)
    assert static.symmetry_error < 5e-3 and static.positive_definite


@pytest.mark.lammps
def test_lammps_residual_of_the_solved_state_is_far_below_force_tol(static):
    """``run 0`` on the solved state: residual force and torque ~100x below force_tol.

    What remains is the second-order geometric term of a finite strain (relative ~|e| = 1e-4 of
    the typical bond force) and the acos precision floor of bpm/rotational (~2e-5, LAMMPS_NOTES):
    measured force 4.5-5.5e-5, torque 1e-5 on a 1000-disk packing, 1.1e-4 / 2.2e-5 at 16k.
    Bound: force_tol / 20, still 5x above the worst measured.
    """
    force_tol = LoadProtocol().force_tol
    meta = static.meta["static"]
    assert meta["lammps_residual_force"] < force_tol / 20
    assert meta["lammps_residual_torque"] < force_tol / 20
    assert meta["finished_by_dynamics"] == 0
    assert meta["solve_residual"] < 1e-12  # a direct solve: round-off
    for r in static.runs:
        assert r.residual_force == r.static_residual_force and r.stress_error is None
        assert r.pressure_check < 1e-10  # per-atom virials sum to LAMMPS's pressure: round-off
    assert set(meta["seconds"]) == {"assemble", "factorise", "solve"} and meta["seconds_verify"] > 0


@pytest.mark.lammps
def test_a_perturbed_solved_state_is_finished_by_dynamics(pack, coeffs, static, monkeypatch):
    """A solved state 10 % short of equilibrium (w scaled by 0.9) is refused by LAMMPS (residual
    above force_tol) and damped dynamics finishes from it: the same C within 1e-3 of max |C|, the
    default dynamics protocol's bound (tests/unit/dem/test_loading.py)."""
    real = static_solver.StaticSolver.solve_many

    def short(self, strains):
        return [replace(sol, w=0.9 * sol.w) for sol in real(self, strains)]

    monkeypatch.setattr(static_solver.StaticSolver, "solve_many", short)
    finished = effective_tensor(pack, coeffs, cases=("exx", "gxy"))
    force_tol = LoadProtocol().force_tol
    for r in finished.runs:
        assert r.solver == "static" and r.steps > 0
        assert max(r.static_residual_force, r.static_residual_torque) >= force_tol
        assert r.residual_force < force_tol and r.stress_error < LoadProtocol().tol
    assert finished.meta["static"]["finished_by_dynamics"] == 4
    for j in (0, 2):
        err = np.abs(finished.C[:, j] - static.C[:, j]).max() / np.abs(static.C).max()
        assert err < 1e-3, (j, err)


# -- scenes the static solve does not model ----------------------------------------------------------


@pytest.mark.lammps
def test_contacts_and_floppy_networks_are_relaxed_by_dynamics(caplog):
    """contacts: not in the linear operator; a lattice with Ks = Kb = 0: every rotation is floppy.
    Both fall back to dynamics, and say why once (meta and log)."""
    import logging

    lattice = triangular_lattice(6, 6)
    central = Coefficients.single(KR, 0.0, 0.0)
    with caplog.at_level(logging.INFO, logger="toolkit.dem.tensor"):
        t = effective_tensor(lattice, central, cases=("exx",))
    assert t.solver == "dynamics" and "rotation is floppy" in t.meta["solver_reason"]
    assert sum("relaxed by damped dynamics" in m for m in caplog.messages) == 1
    bent = Coefficients.single(KR, 0.3 * KR, 0.1 * KR * lattice.mean_radius**2)
    t = effective_tensor(lattice, bent, cases=("exx",), protocol=LoadProtocol(contacts=True))
    assert t.solver == "dynamics" and "contacts" in t.meta["solver_reason"]
    assert t.runs[0].solver == "dynamics" and t.runs[0].steps > 0


@pytest.mark.lammps
def test_disks_outside_the_bonded_cluster_are_relaxed_by_dynamics():
    from toolkit.inputs.packing_spec import PackingSpec
    from toolkit.packing.generate import make_packing
    from toolkit.packing.spanning import spanning_clusters

    p = make_packing(PackingSpec(n=600, size=(0.004, 0.004), seed=13))
    outside = int(np.count_nonzero(~spanning_clusters(p)[0]))
    assert outside > 0  # this seed has rattlers
    t = effective_tensor(p, Coefficients.single(KR, 0.3 * KR, 0.1 * KR * p.mean_radius**2), cases=("eyy",))
    assert t.solver == "dynamics"
    assert t.meta["solver_reason"].startswith(f"{outside} disks are outside the clusters that span")


# -- the run folder of a static run ------------------------------------------------------------------


@pytest.mark.lammps
def test_the_dynamics_plan_from_the_solvers_operator_is_the_plan_built_anew(pack, coeffs):
    from toolkit.dem import dynamics, operator

    protocol = LoadProtocol()
    settings, dyn = dynamics.system_settings(pack, coeffs, protocol)
    op = operator.assemble(pack, coeffs)
    shared, dyn_shared = dynamics.system_settings(pack, coeffs, protocol, operator=op)
    # the same stiffness scaled by the same masses: the Lanczos top frequency agrees to rounding
    # (its 2e-3 stopping test is applied to the same iterates, summed in another order)
    assert dyn_shared.omega_max == pytest.approx(dyn.omega_max, rel=1e-12)
    assert dyn_shared.omega_bound == pytest.approx(dyn.omega_bound, rel=1e-12)
    assert dyn_shared.timestep == pytest.approx(dyn.timestep, rel=1e-12)
    assert dyn_shared.masses == pytest.approx(dyn.masses, rel=1e-12)
    assert shared.kl_mean == pytest.approx(settings.kl_mean, rel=1e-12)
    assert shared.pair_cutoff == pytest.approx(settings.pair_cutoff, rel=1e-12)


def test_run_folder_of_a_static_run_reproduces_its_stress_with_lmp(tmp_path, pack, coeffs, static):
    """``lmp -in load.lmp`` of the folder (plain damped dynamics) stops within 2 tol of the norm of
    the static stress: the deck's criterion estimates its remaining change below tol."""
    import subprocess
    import sys
    from pathlib import Path

    kept = effective_tensor(pack, coeffs, out=tmp_path, cases=("gxy",))
    assert kept.meta["run_folder"] == str(tmp_path) and kept.solver == "static"
    run = next(r for r in static.runs if r.case == "gxy" and r.strain > 0)
    out = subprocess.run(
        [str(Path(sys.executable).parent / "lmp"), "-in", "load.lmp", "-var", "case", "gxy"]
        + ["-var", "strain", "1e-4", "-log", "none"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    line = next(x for x in out.stdout.splitlines() if "stress (Pa per unit thickness" in x).split()
    stress = [float(line[line.index(key) + 1]) for key in ("xx", "yy", "xy")]
    assert "converged 1" in next(x for x in out.stdout.splitlines() if x.startswith("rve-toolkit load gxy"))
    scale = np.linalg.norm(stress)
    assert np.abs(np.subtract(stress, run.stress)).max() < 2 * LoadProtocol().tol * scale


# -- MPI: the fetch of w for LAMMPS's local atoms ----------------------------------------------------

# The distributed StaticSolver (toolkit.dem.twolevel's PCG) solves each rank's block; its rows are
# fetched for LAMMPS's local atoms by atom ID - 1 (another partition than the blocks).
TWO_RANKS = """
import json, sys
from mpi4py import MPI
from toolkit.calibration.coefficients import load_coefficients
from toolkit.dem.tensor import effective_tensor
from toolkit.packing.store import load_packing

t = effective_tensor(load_packing(sys.argv[1]), load_coefficients(sys.argv[2]))
if MPI.COMM_WORLD.Get_rank() == 0:
    out = {"C": t.C.tolist(), "solver": t.solver, "ranks": t.meta["ranks"], "static": t.meta["static"]}
    print(json.dumps(out))
"""


@pytest.mark.lammps
@pytest.mark.mpi
def test_two_ranks_fetch_the_solved_state_for_lammps_local_atoms(tmp_path, pack, coeffs, static):
    """Under mpirun -np 2 the solved rows reach LAMMPS's local atoms (another partition than the
    blocks): the same C as serial within 2e-4 of max |C| (the issue's bound; the distributed PCG
    stops at a relative residual of 1e-10, so the states agree to ~1e-9) and LAMMPS's residual
    below force_tol / 20 as serially.
    A wrong row for an atom would leave that disk off equilibrium by a whole fluctuation: residual
    ~0.1-1, C off by per cents."""
    from conftest import run_mpi_script

    save_packing(tmp_path / "p.h5", pack)
    k = next(iter(coeffs.phases.values()))
    (tmp_path / "c.toml").write_text(f"[coefficients.solid]\nKr = {k.Kr!r}\nKs = {k.Ks!r}\nKb = {k.Kb!r}\n")
    proc = run_mpi_script(TWO_RANKS, tmp_path, args=("p.h5", "c.toml"))
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["ranks"] == 2 and result["solver"] == "static"
    assert rel(result["C"], static.C) < 2e-4, rel(result["C"], static.C)
    assert result["static"]["lammps_residual_force"] < LoadProtocol().force_tol / 20
    assert result["static"]["lammps_residual_torque"] < LoadProtocol().force_tol / 20
    assert result["static"]["finished_by_dynamics"] == 0
