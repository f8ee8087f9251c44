"""The static operator (toolkit.dem.operator): K's structure, K against LAMMPS, the lattice, dynamics."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from toolkit.calibration.coefficients import BondStiffness, Coefficients
from toolkit.dem.operator import assemble, load_vector, solve, static_tensor
from toolkit.packing.lattice import lattice_stiffness, triangular_lattice

KR = 1e7  # N/m per unit thickness


def coefficients(radius: float, ks: float = 0.3, kb: float = 0.1) -> Coefficients:
    return Coefficients.single(KR, ks * KR, kb * KR * radius**2)


@pytest.fixture(scope="module")
def pack300():
    """~300 bonded disks, the disks outside the largest bonded cluster removed (as tagging does)."""
    from toolkit.inputs.packing_spec import PackingSpec
    from toolkit.packing.generate import make_packing
    from toolkit.tagging import largest_cluster

    p = make_packing(PackingSpec(n=300, size=(0.003, 0.003), seed=5))
    return p.subset(largest_cluster(p))


# -- 1. structure ----------------------------------------------------------------------------------


@pytest.mark.lammps
def test_K_is_symmetric_psd_with_exactly_the_two_translations_as_null_space(pack300):
    op = assemble(pack300, coefficients(pack300.mean_radius))
    K = op.K.toarray()
    assert op.K.shape == (3 * pack300.n, 3 * pack300.n)
    scale = np.abs(K).max()
    assert np.abs(K - K.T).max() <= 1e-15 * scale
    # in one unit (N/m): rotations as the arc length r theta, i.e. D^-1 K D^-1, D = diag(1, 1, r)
    scaled = 1.0 / np.tile([1.0, 1.0, pack300.mean_radius], pack300.n)
    lam, vec = np.linalg.eigh(K * scaled[:, None] * scaled[None, :])
    top = lam[-1]
    # two zero eigenvalues to round-off (measured 1e-15 of the largest), the third far away
    # (measured 5e-3; a floppy mode, e.g. a disk with one bond and Kb = 0, would be at round-off)
    assert np.abs(lam[:2]).max() < 1e-12 * top
    assert lam[2] > 1e-3 * top
    # ... and they span the translations (x and y of every disk, no rotation)
    tx = np.zeros(K.shape[0])
    tx[0::3] = 1.0
    ty = np.roll(tx, 1)
    T = np.column_stack([tx, ty]) / np.sqrt(pack300.n)
    null = vec[:, :2]
    assert np.linalg.norm(null - T @ (T.T @ null)) < 1e-8


def test_distributed_block_without_its_communicator_is_refused_clearly():
    from toolkit.errors import InputError
    from toolkit.packing.model import Part

    p = triangular_lattice(4, 4)
    half = p.subset(np.arange(p.n) < p.n // 2)  # rank 0's rows of two (its bonds within them)
    part = Part(
        offsets=(0, half.n, p.n),
        rank=0,
        bonds_total=p.n_bonds,
        radius_sum=float(p.radius.sum()),
        radius_sq_sum=float((p.radius**2).sum()),
        radius_max=float(p.radius.max()),
    )
    with pytest.raises(InputError, match="communicator"):
        assemble(replace(half, part=part), coefficients(p.mean_radius))


def test_whole_packing_matvec_is_K_and_stress_is_unchanged():
    """The serial path of the distributed-aware functions: matvec is K @ w, stress as before."""
    from toolkit.dem.operator import bond_forces, matvec, stress

    p = triangular_lattice(6, 6)
    op = assemble(p, coefficients(p.mean_radius))
    assert op.ends is None and op.rows == p.n and op.slots == p.n
    w = np.random.default_rng(0).normal(size=op.size) * 1e-6
    assert np.array_equal(matvec(op, w), op.K @ w)
    g = bond_forces(op, w, (1e-4, 0.0, 2e-4))
    d = op.d
    # the former expression, bit for bit
    expected = (
        np.array([np.sum(d[:, 0] * g[:, 0]), np.sum(d[:, 1] * g[:, 1]), np.sum(d[:, 0] * g[:, 1])]) / op.area
    )
    assert np.array_equal(stress(op, w, (1e-4, 0.0, 2e-4)), expected)


# -- 2. K against LAMMPS ---------------------------------------------------------------------------


def _lammps_forces(engine, reference: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(3 N,) force x, y and torque z from LAMMPS at reference positions + u, orientations u_theta
    (``run 0``; atoms re-read by ID, LAMMPS may sort them)."""
    n = engine.nlocal()
    ids = engine.atom_array("id")[:n] - 1
    x, q = engine.atom_array("x")[:n], engine.atom_array("quat")[:n]
    U = u.reshape(-1, 3)[ids]
    x[:, :2] = reference[ids] + U[:, :2]
    q[:, 0], q[:, 3] = np.cos(0.5 * U[:, 2]), np.sin(0.5 * U[:, 2])
    q[:, 1:3] = 0.0
    engine.command("run 0 post no")
    n = engine.nlocal()
    ids = engine.atom_array("id")[:n] - 1
    out = np.zeros((len(reference), 3))
    out[ids, :2] = engine.atom_array("f")[:n, :2]
    out[ids, 2] = engine.atom_array("torque")[:n, 2]
    return out.ravel()


@pytest.mark.lammps
def test_minus_K_u_is_the_force_and_torque_lammps_computes(tmp_path, pack300):
    """A random u of 1e-4 of the spacing, central difference: -K u = (F(u) - F(-u)) / 2 within 1e-5.

    Why this size and not smaller: bpm/rotational takes its shear and bending angles from acos of
    a cosine, whose rounding (1e-16) leaves angle noise ~1e-16 / angle: at 1e-9 of the spacing
    the forces are noise (measured relative error 1.6), and at the reference itself the force is
    ~1e-4 of a 1e-4 displacement's. The central difference cancels that constant offset and the
    second-order geometric term; what remains is third order, (1e-4)^2, plus the acos floor
    1e-16 / (1e-4)^2: ~1e-8 each (measured 9e-8; 1e-5 of the spacing: 1e-5, 1e-3: 4e-6).
    """
    from toolkit.dem import relax
    from toolkit.dem.protocol import LoadProtocol
    from toolkit.dem.run_folder import write_run_folder
    from toolkit.lammps.engine import Engine

    p, r = pack300, pack300.mean_radius
    co = coefficients(r)
    op = assemble(p, co)
    write_run_folder(tmp_path, p, co, LoadProtocol())
    rng = np.random.default_rng(1)
    s = 2.0 * r * 1e-4
    u = (rng.normal(size=(p.n, 3)) * np.array([s, s, s / r])).ravel()
    with Engine() as engine:
        relax.setup_engine(engine, tmp_path)  # the deck's reference run 0: the packing is stress free
        n = engine.nlocal()
        reference = np.zeros((p.n, 2))
        reference[engine.atom_array("id")[:n] - 1] = engine.atom_array("x")[:n, :2]
        f = 0.5 * (_lammps_forces(engine, reference, u) - _lammps_forces(engine, reference, -u))
    Ku = op.K @ u
    err = np.abs(-Ku - f).max() / np.abs(Ku).max()
    assert err < 1e-5, f"relative error {err:.2e}"


# -- 3. the lattice --------------------------------------------------------------------------------


@pytest.mark.parametrize("ks", [0.0, 0.3, 1.0])
def test_lattice_static_tensor_is_the_closed_form(ks):
    p = triangular_lattice(8, 6, spacing=1e-3)
    op = assemble(p, coefficients(p.mean_radius, ks=ks))
    C = static_tensor(op)
    exact = lattice_stiffness(KR, ks * KR)
    err = np.abs(C - exact).max() / np.abs(exact).max()
    assert err < 1e-8, f"ks/kr={ks}: relative error {err:.2e}"
    # affine is exact on the lattice: the load of every case is zero to round-off
    for e in np.eye(3):
        assert np.abs(load_vector(op, e)).max() < 1e-9 * KR * 1e-3


def test_solve_fixes_the_pinned_translations_only():
    p = triangular_lattice(6, 6)
    op = assemble(p, coefficients(p.mean_radius))
    (w,) = solve(op, [(1e-4, 0.0, 0.0)], pin=3)
    assert w[9] == 0.0 and w[10] == 0.0


# -- 4. against today's damped dynamics ------------------------------------------------------------


@pytest.mark.lammps
def test_static_tensor_matches_damped_dynamics_on_a_tagged_packing(pack300):
    from toolkit.dem.tensor import effective_tensor

    rng = np.random.default_rng(2)
    p = replace(pack300, phase=rng.integers(0, 2, pack300.n).astype(np.int32), phase_names=("soft", "stiff"))
    r = p.mean_radius
    co = Coefficients(
        {
            "soft": BondStiffness(0.2 * KR, 0.06 * KR, 0.02 * KR * r**2),
            "stiff": BondStiffness(KR, 0.3 * KR, 0.1 * KR * r**2),
        }
    )
    C_static = static_tensor(assemble(p, co))
    C_dyn = effective_tensor(p, co).C
    err = np.abs(C_static - C_dyn).max() / np.abs(C_dyn).max()
    assert err < 2e-4, f"max |C_static - C_dynamics| / max |C| = {err:.2e}"
