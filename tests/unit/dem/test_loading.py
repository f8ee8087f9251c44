"""DEM loading: lattice against the analytic tensor, random packings, protocol, errors, MPI."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from toolkit.calibration.coefficients import BondStiffness, Coefficients
from toolkit.dem.dynamics import plan_dynamics
from toolkit.dem.network import bond_stiffness_matrices, omega_max_bound, omega_max_estimate
from toolkit.dem.protocol import LoadProtocol
from toolkit.dem.run_folder import write_run_folder
from toolkit.dem.tensor import effective_tensor, run_case
from toolkit.errors import ConvergenceError, InputError
from toolkit.packing.lattice import lattice_stiffness, triangular_lattice
from toolkit.packing.model import Packing
from toolkit.packing.store import save_packing

KR = 1e7  # N/m per unit thickness


def rel(a, b) -> float:
    """Relative max-norm difference of two tensors."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


@pytest.fixture(scope="module")
def pack1k():
    from toolkit.inputs.packing_spec import PackingSpec
    from toolkit.packing.generate import make_packing

    return make_packing(PackingSpec(n=1000, size=(0.005, 0.005), seed=11))


@pytest.fixture(scope="module")
def coeffs1k(pack1k):
    r = float(np.mean(pack1k.radius))
    return Coefficients.single(KR, 0.3 * KR, 0.1 * KR * r**2)


# -- pure parts ----------------------------------------------------------------------------------


def test_protocol_validation_names_the_parameter():
    with pytest.raises(InputError, match=r"strain=0 must be a finite number in \[1e-07, 0.01\]"):
        LoadProtocol(strain=0)
    with pytest.raises(InputError, match=r"dt_safety=1.2 must be a finite number in \(0, 1\)"):
        LoadProtocol(dt_safety=1.2)
    with pytest.raises(InputError, match=r"damping=1.5 must be a finite number in \[0, 1\)"):
        LoadProtocol(damping=1.5)
    with pytest.raises(InputError, match="max_steps=40 must be >= 6 \\* check = 60"):
        LoadProtocol(max_steps=40)
    with pytest.raises(InputError, match="strain=0.1 must be small"):
        LoadProtocol(strain=0.1)


def test_bond_stiffness_has_the_rigid_modes_of_a_pair():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(5, 2))
    k = np.abs(rng.normal(size=(5, 3)))
    K = bond_stiffness_matrices(d, k)
    np.testing.assert_allclose(K, np.swapaxes(K, 1, 2), atol=1e-14)
    assert np.linalg.eigvalsh(K).min() > -1e-12  # positive semi-definite
    for m in range(5):
        x1, x2 = d[m], np.zeros(2)  # bond vector x1 - x2
        for q in (
            [1, 0, 0, 1, 0, 0],  # translation x
            [0, 1, 0, 0, 1, 0],  # translation y
            # rigid rotation by 1 rad about the origin: u = e_z x x, theta = 1
            [-x1[1], x1[0], 1, -x2[1], x2[0], 1],
        ):
            assert np.abs(K[m] @ np.array(q, float)).max() < 1e-12


def _two_disks(L=1e-3):
    return Packing(
        x=np.array([0.01, 0.01 + L]),
        y=np.array([0.01, 0.01]),
        radius=np.full(2, L / 2),
        box=(0.0, 0.02, 0.0, 0.02),
        bonds=np.array([[0, 1]]),
    )


def test_omega_estimate_is_exact_for_two_disks_and_below_the_bound():
    p = _two_disks()
    m, inertia = np.full(2, 3.0), np.full(2, 3.0 * (0.5e-3) ** 2 / 2)
    k = np.array([[KR, 0.0, 0.0]])
    # normal spring between two masses m: omega^2 = 2 Kr / m
    assert omega_max_estimate(p, k, m, inertia) == pytest.approx(np.sqrt(2 * KR / 3.0), rel=1e-6)
    k = np.array([[KR, 0.4 * KR, 1e-3]])
    est, bound = omega_max_estimate(p, k, m, inertia), omega_max_bound(p, k, m, inertia)
    assert est <= bound * (1 + 1e-12)
    # the top mode of the pair from the dense 6x6 problem
    K = bond_stiffness_matrices(np.array([[-1e-3, 0.0]]), k)[0]
    w = np.array([3.0, 3.0, inertia[0]] * 2) ** -0.5
    assert est == pytest.approx(np.sqrt(np.linalg.eigvalsh(K * np.outer(w, w)).max()), rel=1e-6)


def test_omega_estimate_is_within_its_tolerance_below_the_exact_top_frequency(pack1k, coeffs1k):
    """Lanczos (the distributed-ready estimate) against the exact top eigenvalue of M^-1/2 K M^-1/2.

    Stated accuracy ~1e-3 (measured <= 1.4e-3), from below (Lanczos); the former eigsh(tol=1e-2)
    call was 3.0e-3 low on this packing at Ks = 0.3 Kr (a localised top mode).
    """
    import scipy.sparse as sparse
    from scipy.sparse.linalg import eigsh

    from toolkit.dem.dynamics import bond_k
    from toolkit.dem.network import bond_vectors

    for ks, kb in ((0.3, 0.1), (0.0, 0.0)):
        r = pack1k.mean_radius
        k = bond_k(pack1k, Coefficients.single(KR, ks * KR, kb * KR * r**2).for_packing(()))
        m = np.full(pack1k.n, 3.0)
        inertia = 0.5 * m * pack1k.radius**2
        d, _ = bond_vectors(pack1k)
        i, j = pack1k.bonds.T
        dof = np.column_stack([3 * i, 3 * i + 1, 3 * i + 2, 3 * j, 3 * j + 1, 3 * j + 2])
        w = np.column_stack([m, m, inertia]).ravel() ** -0.5
        H = bond_stiffness_matrices(d, k) * w[dof][:, :, None] * w[dof][:, None, :]
        rows, cols = np.repeat(dof, 6, axis=1).ravel(), np.tile(dof, (1, 6)).ravel()
        A = sparse.csr_matrix((H.ravel(), (rows, cols)), shape=(3 * pack1k.n,) * 2)
        exact = np.sqrt(eigsh(A, k=1, which="LA", tol=1e-12, ncv=60, return_eigenvectors=False)[0])
        est = omega_max_estimate(pack1k, k, m, inertia)
        assert -1.5e-3 < est / exact - 1 <= 1e-12, f"ks={ks}: {est / exact - 1:.2e}"
        assert omega_max_bound(pack1k, k, m, inertia) >= exact


def _data_file_as_before(path, p):
    """The committed writer's loop (before distributed packings), as the format reference."""
    from toolkit.lammps.datafile import bond_pair_types

    n_phases = len(p.phase_names)
    types, btypes = p.phase + 1, bond_pair_types(p.phase, p.bonds, n_phases)
    half = float(np.mean(p.radius))
    (xlo, xhi, ylo, yhi), lines = p.box, []
    lines.append(f"rve-toolkit packing: {p.n} disks, {len(p.bonds)} bonds (SI units, 2D)\n\n")
    lines.append(f"{p.n} atoms\n{n_phases} atom types\n")
    lines.append(f"{len(p.bonds)} bonds\n{n_phases * (n_phases + 1) // 2} bond types\n")
    lines.append(f"# max bonds per atom: {int(p.bonds_per_disk().max())}\n\n")
    lines.append(f"{xlo:.17g} {xhi:.17g} xlo xhi\n{ylo:.17g} {yhi:.17g} ylo yhi\n")
    lines.append(f"{-half:.17g} {half:.17g} zlo zhi\n\n")
    lines.append("Atoms # bpm/sphere\n\n")
    rows = np.column_stack([np.arange(1, p.n + 1), types, 2.0 * p.radius, p.x, p.y])
    for i, t, d, x, y in rows:
        lines.append(f"{int(i)} 0 {int(t)} {d:.17g} 1.0 {x:.17g} {y:.17g} 0.0\n")
    lines.append("\nBonds\n\n")
    for k, ((i, j), t) in enumerate(zip(p.bonds, btypes, strict=True), start=1):
        lines.append(f"{k} {int(t)} {int(i) + 1} {int(j) + 1}\n")
    path.write_text("".join(lines))


def test_exact_mean_is_correctly_rounded_for_any_split():
    from fractions import Fraction

    from toolkit.mpi.reduce import exact_mean

    rng = np.random.default_rng(6)
    for v in (rng.uniform(0.8e-4, 1.33e-4, 4001), rng.normal(0, 1, 999) * 10.0 ** rng.integers(-5, 5, 999)):
        v[::7] = 0.0
        exact = float(sum(Fraction(float(a)) for a in v) / len(v))
        assert exact_mean(v, len(v)) == exact
    assert exact_mean(np.zeros(3), 3) == 0.0


def test_data_file_is_written_as_before(tmp_path, pack1k):
    """Same bytes as the former per-line writer, but for the z extent: the exactly rounded mean
    radius now (the same for any number of ranks) where numpy's mean may differ by an ulp."""
    from toolkit.lammps.datafile import write_data

    rng = np.random.default_rng(5)
    p = replace(pack1k, phase=rng.integers(0, 3, pack1k.n).astype(np.int32), phase_names=("a", "b", "c"))
    write_data(tmp_path / "new.data", p)
    _data_file_as_before(tmp_path / "old.data", p)
    new = (tmp_path / "new.data").read_text().splitlines()
    old = (tmp_path / "old.data").read_text().splitlines()
    assert len(new) == len(old)
    differ = [k for k, (a, b) in enumerate(zip(new, old, strict=True)) if a != b]
    assert all(new[k].endswith("zlo zhi") for k in differ)
    for k in differ:
        a, b = (float(v) for v in new[k].split()[1:2]), (float(v) for v in old[k].split()[1:2])
        assert next(a) == pytest.approx(next(b), rel=3e-16)
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".")]  # nothing left behind


def test_density_scaling_equalises_phases_and_damping_rates(pack1k):
    rng = np.random.default_rng(1)
    p = replace(pack1k, phase=(rng.random(pack1k.n) < 0.4).astype(np.int32), phase_names=("soft", "hard"))
    c = Coefficients({"soft": BondStiffness(KR, 0.3 * KR), "hard": BondStiffness(20 * KR, 6 * KR)})
    protocol = LoadProtocol()
    dyn = plan_dynamics(p, c.for_packing(p.phase_names), protocol)
    # hard disks see 20x stiffer own bonds and ~2x stiffer mixed ones: heavier by a factor 5-20
    assert 5 < dyn.masses[1] / dyn.masses[0] < 20
    rates = np.array(dyn.gamma_t) / np.array(dyn.masses)
    np.testing.assert_allclose(rates, protocol.damping * dyn.omega_max, rtol=1e-12)
    assert dyn.timestep == pytest.approx(protocol.dt_safety * 2 / dyn.omega_max, rel=1e-12)
    assert dyn.omega_max <= dyn.omega_bound


# -- lattice: the analytic reference ---------------------------------------------------------------


@pytest.mark.lammps
@pytest.mark.parametrize("ks", [0.0, 0.3])
def test_lattice_matches_the_analytic_affine_tensor(ks):
    """C11 = 3 sqrt(3)/4 Kr at Ks = 0; nu = (Kr - Ks)/(3 Kr + Ks); units per unit thickness (Pa)."""
    t = effective_tensor(triangular_lattice(12, 12), Coefficients.single(KR, ks * KR, 0.0))
    exact = lattice_stiffness(KR, ks * KR)
    assert rel(t.C, exact) < 1e-4
    if ks == 0.0:
        assert t.C[0, 0] == pytest.approx(3 * np.sqrt(3) / 4 * KR, rel=1e-4)
    c = t.constants()
    assert c["nu12"] == pytest.approx((1 - ks) / (3 + ks), rel=1e-4)
    assert all(r.pressure_check < 1e-10 for r in t.runs)


@pytest.mark.lammps
def test_lattice_tensor_is_independent_of_spacing_and_bending():
    """Per-unit-thickness 2D moduli do not depend on the disk size; Kb is idle under uniform strain."""
    c = Coefficients.single(KR, 0.5 * KR, 0.0)
    small = effective_tensor(triangular_lattice(8, 8, spacing=1e-3), c).C
    large = effective_tensor(triangular_lattice(8, 8, spacing=0.05), c).C
    # a realistic bending stiffness, Kb = Kr R^2 / 2 (much stiffer bending lifts the angle-noise floor
    # of bpm/rotational above the default tolerances: a did-not-converge error, not a wrong C)
    bent = effective_tensor(
        triangular_lattice(8, 8, spacing=1e-3), Coefficients.single(KR, 0.5 * KR, KR * 0.5e-3**2 / 2)
    )
    bent = bent.C
    exact = lattice_stiffness(KR, 0.5 * KR)
    assert rel(small, exact) < 1e-4 and rel(large, exact) < 1e-4 and rel(bent, exact) < 1e-4


@pytest.mark.lammps
def test_series_rule_on_a_lattice_of_alternating_rows():
    """Rows alternate phases a and b: row bonds are a-a or b-b, all others a-b.

    Central springs, affine (every disk is still a centre of inversion):
    C22 = 3 sqrt(3)/4 k_ab, C11 = (2/sqrt 3)(k_row + k_ab/8) with k_row the mean row stiffness.
    """
    lat = triangular_lattice(8, 8)
    rows = np.round((lat.y / (1e-3 * np.sqrt(3) / 2)) - 0.5).astype(int)
    p = replace(lat, phase=(rows % 2).astype(np.int32), phase_names=("a", "b"))
    ka, kb = KR, 9 * KR
    c = Coefficients({"a": BondStiffness(ka), "b": BondStiffness(kb)})
    k_ab = 2 * ka * kb / (ka + kb)
    C = effective_tensor(p, c).C
    assert C[1, 1] == pytest.approx(3 * np.sqrt(3) / 4 * k_ab, rel=1e-4)
    assert C[0, 0] == pytest.approx(2 / np.sqrt(3) * ((ka + kb) / 2 + k_ab / 8), rel=1e-4)
    override = Coefficients(c.phases, {("b", "a"): BondStiffness(3 * KR)})
    C2 = effective_tensor(p, override).C
    assert C2[1, 1] == pytest.approx(3 * np.sqrt(3) / 4 * 3 * KR, rel=1e-4)


# -- random packings -------------------------------------------------------------------------------


@pytest.mark.lammps
def test_random_packing_tensor_is_accurate_symmetric_positive_and_near_isotropic(pack1k, coeffs1k):
    """Default protocol vs a 100x tighter one: < 0.1 % apart; C symmetric (< 0.5 %) and PD."""
    default = LoadProtocol(solver="dynamics")  # the damped protocol's accuracy (static: test_static_load)
    t = effective_tensor(pack1k, coeffs1k, protocol=default)
    tight = effective_tensor(
        pack1k, coeffs1k, protocol=replace(default, tol=default.tol / 100, force_tol=default.force_tol / 100)
    )
    err = rel(t.C, tight.C)
    assert err < 1e-3, f"default protocol error {err:.2e} in C"
    assert t.symmetry_error < 5e-3 and t.positive_definite
    # a single-phase random packing is close to isotropic; 1000 disks leave ~1-2 % anisotropy
    assert t.anisotropy < 0.05, f"anisotropy {t.anisotropy:.3f}"
    # two relaxations per case, each at least 3 coarse cycles of 50 steps and the deck's 6 checks
    # (plain damped dynamics alone: ~150-200 at this size; the cycles pay off from ~16k disks)
    assert max(t.steps().values()) <= 500
    res = t.residual()
    assert all(r["force"] < default.force_tol and r["stress_error"] < default.tol for r in res.values())


@pytest.mark.lammps
def test_tensor_is_linear_in_the_strain_amplitude(pack1k, coeffs1k):
    """C from 5e-5 to 1e-3 agrees within 0.1 % (precision floor below, geometry above)."""
    Cs = {
        e: effective_tensor(pack1k, coeffs1k, protocol=LoadProtocol(strain=e)).C for e in (5e-5, 1e-4, 1e-3)
    }
    for e in (5e-5, 1e-3):
        assert rel(Cs[e], Cs[1e-4]) < 1e-3, f"strain {e}: {rel(Cs[e], Cs[1e-4]):.2e}"


@pytest.mark.lammps
def test_tagged_packing_with_equal_phases_equals_untagged(tmp_path, pack1k, coeffs1k):
    rng = np.random.default_rng(2)
    tagged = replace(pack1k, phase=rng.integers(0, 3, pack1k.n).astype(np.int32), phase_names=("a", "b", "c"))
    k = next(iter(coeffs1k.phases.values()))
    same = Coefficients({"a": k, "b": k, "c": k})
    a = effective_tensor(tagged, same, cases=("exx",), out=tmp_path).C[:, 0]
    b = effective_tensor(pack1k, coeffs1k, cases=("exx",)).C[:, 0]
    # six bond types (a-a ... c-c), all with the one phase's values
    coeff_lines = [
        x.split("#")[0].split()[2:]
        for x in (tmp_path / "system.lmp").read_text().splitlines()
        if x.startswith("bond_coeff")
    ]
    assert len(coeff_lines) == 6 and all(line == coeff_lines[0] for line in coeff_lines)
    # the runs differ only in the per-phase masses of density scaling: equal within the tolerance
    assert np.abs(a - b).max() / np.abs(b).max() < LoadProtocol().tol


# -- failures are errors -------------------------------------------------------------------------


@pytest.mark.lammps
def test_step_limit_raises_did_not_converge_with_the_residual(pack1k, coeffs1k):
    with pytest.raises(
        ConvergenceError,
        match=r"exx at strain \+0.0001: did not converge in 60 steps: "
        r"residual force [0-9.e-]+ and torque",
    ):
        effective_tensor(pack1k, coeffs1k, protocol=LoadProtocol(max_steps=60, tol=1e-9, force_tol=1e-9))


@pytest.mark.lammps
def test_instability_is_detected_not_returned(tmp_path, pack1k, coeffs1k):
    protocol = LoadProtocol()
    write_run_folder(tmp_path, pack1k, coeffs1k, protocol)
    system = tmp_path / "system.lmp"
    lines = system.read_text().splitlines()
    lines = [f"timestep {3 * float(x.split()[1])}" if x.startswith("timestep") else x for x in lines]
    system.write_text("\n".join(lines) + "\n")
    from toolkit.lammps.engine import Engine

    with Engine() as engine, pytest.raises(ConvergenceError, match="unstable"):
        run_case(engine, tmp_path, "exx", 1e-4, protocol)


def test_inputs_are_checked(pack1k, coeffs1k):
    with pytest.raises(InputError, match="no bonds"):
        effective_tensor(replace(pack1k, bonds=np.zeros((0, 2), int)), coeffs1k)
    with pytest.raises(InputError, match="load case 'exy' must be one of exx, eyy, gxy"):
        effective_tensor(pack1k, coeffs1k, cases=("exy",))
    two = Coefficients({"a": BondStiffness(KR), "b": BondStiffness(KR)})
    with pytest.raises(InputError, match="untagged"):
        effective_tensor(pack1k, two)


# -- MPI -------------------------------------------------------------------------------------------

CHILD = """
import json, sys
from toolkit.calibration.coefficients import load_coefficients
from toolkit.dem.tensor import effective_tensor
from toolkit.packing.store import load_packing
from mpi4py import MPI
t = effective_tensor(load_packing(sys.argv[1]), load_coefficients(sys.argv[2]))
if MPI.COMM_WORLD.Get_rank() == 0:
    print(json.dumps({"C": t.C.tolist(), "steps": t.steps(), "ranks": t.meta["ranks"]}))
"""


@pytest.mark.lammps
@pytest.mark.mpi
def test_two_ranks_agree_with_serial(tmp_path, pack1k, coeffs1k):
    from conftest import mpirun_path

    save_packing(tmp_path / "p.h5", pack1k)
    k = next(iter(coeffs1k.phases.values()))
    (tmp_path / "c.toml").write_text(f"[coefficients.solid]\nKr = {k.Kr!r}\nKs = {k.Ks!r}\nKb = {k.Kb!r}\n")
    (tmp_path / "child.py").write_text(CHILD)
    out = subprocess.run(
        [mpirun_path(), "-np", "2", sys.executable, str(tmp_path / "child.py"), "p.h5", "c.toml"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["ranks"] == 2
    serial = effective_tensor(pack1k, coeffs1k)
    # same protocol, same stop checks: only the summation order differs
    assert rel(result["C"], serial.C) < LoadProtocol().tol


# -- CLI -------------------------------------------------------------------------------------------


@pytest.mark.lammps
def test_cli_load_prints_json_and_keeps_the_run_folder(tmp_path, cli):
    save_packing(tmp_path / "lattice.h5", triangular_lattice(8, 8))
    coeffs = tmp_path / "coeffs.toml"
    coeffs.write_text("[coefficients.solid]\nKr = 1e7\nKs = 0.0\nKb = 0.0\n")
    code, out, err = cli("load", tmp_path / "lattice.h5", "--coefficients", coeffs, "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["C"][0][0] == pytest.approx(3 * np.sqrt(3) / 4 * 1e7, rel=1e-4)
    assert d["nu12"] == pytest.approx(1 / 3, rel=1e-4) and d["G12"] == pytest.approx(
        np.sqrt(3) / 4 * 1e7, rel=1e-4
    )
    assert set(d["steps"]) == set(d["residual"]) == set(d["seconds"]) == {"exx", "eyy", "gxy"}
    code, out, err = cli("load", tmp_path / "lattice.h5", "--coefficients", coeffs, "--out", tmp_path / "run")
    assert code == 0, err
    assert "E1 " in out and "gxy" in out
    kept = json.loads((tmp_path / "run" / "results.json").read_text())
    np.testing.assert_allclose(kept["C"], d["C"], rtol=1e-6, atol=1e-6 * abs(d["C"][0][0]))
    assert (tmp_path / "run" / "load.lmp").exists() and (tmp_path / "run" / "run_lmp.sh").exists()


def test_cli_load_bad_coefficients_is_a_one_line_input_error(tmp_path, cli):
    save_packing(tmp_path / "lattice.h5", triangular_lattice(4, 4))
    coeffs = tmp_path / "coeffs.toml"
    coeffs.write_text("[coefficients.solid]\nKr = 1e7\nKs = 0.0\n")
    code, out, err = cli("load", tmp_path / "lattice.h5", "--coefficients", coeffs)
    assert code == 2
    expected = "rve-toolkit load: error: coeffs.toml: [coefficients.solid]: missing Kb (need Kr, Ks, Kb"
    assert err.strip().splitlines()[-1].startswith(expected)  # after the progress line: one line


@pytest.mark.lammps
def test_completed_relaxations_are_reused_and_progress_is_reported(pack1k, coeffs1k):
    """Resume: relaxations handed in as completed are not rerun, and the tensor is unchanged.

    Each relaxation starts from the exactly restored reference, so skipping the first three
    cannot change the last three: C agrees to round-off (1e-12 relative), not just to the
    convergence tolerance.
    """
    seen = []
    full = effective_tensor(pack1k, coeffs1k, progress=lambda run, done, total: seen.append((done, total)))
    assert seen == [(i, 6) for i in range(1, 7)]
    again = []
    resumed = effective_tensor(
        pack1k, coeffs1k, completed=full.runs[:3], progress=lambda run, done, total: again.append(run.case)
    )
    assert len(again) == 3 and set(again) <= {"eyy", "gxy"}
    assert resumed.runs[:3] == full.runs[:3]
    assert rel(resumed.C, full.C) < 1e-12


def test_cli_load_bad_coarse_spacing_is_a_one_line_input_error(tmp_path, cli):
    save_packing(tmp_path / "lattice.h5", triangular_lattice(4, 4))
    coeffs = tmp_path / "coeffs.toml"
    coeffs.write_text("[coefficients.solid]\nKr = 1e7\nKs = 0.0\nKb = 0.0\n")
    code, out, err = cli("load", tmp_path / "lattice.h5", "--coefficients", coeffs, "--coarse", "0.5")
    assert code == 2
    last = err.strip().splitlines()[-1]
    assert last.startswith("rve-toolkit load: error: --coarse=0.5 must be 0 (off) or a finite grid spacing")
