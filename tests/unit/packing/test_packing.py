"""Packings: jammed-state quality, reproducibility, bonding statistics, tagging, HDF5 round trip.

Small seeded systems (N = 1000-2000 disks, 1-2 s each). Quality thresholds are those of the
protocol's targets: solid fraction >= 0.80 for size ratio 1.66 (random close packing of such
bidisperse-like 2D mixtures is ~0.84), mean contact overlap below 1e-3 mean radii before the final
shrink, no overlap after it.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import EXAMPLES, run_mpi_script

from toolkit.errors import InputError
from toolkit.inputs.packing_spec import PackingSpec
from toolkit.lammps.datafile import bond_pair_types, write_data
from toolkit.packing.generate import bond_pairs, make_packing
from toolkit.packing.model import Packing
from toolkit.packing.store import load_packing, save_packing
from toolkit.tagging import network_stats, tag_packing

pytestmark = pytest.mark.lammps


SPEC2K = PackingSpec(n=2000, size=(0.02, 0.01), seed=7)


@pytest.fixture(scope="module")
def pack2k():
    return make_packing(SPEC2K)


def _strips(spec: PackingSpec, y: np.ndarray) -> tuple[np.ndarray, int]:
    """Strip of every disk by the documented rule (h ~ one nominal mean diameter), and the count."""
    count = max(1, int(spec.size[1] // (2 * spec.nominal_radii()[2])))
    return np.minimum(np.floor(y / (spec.size[1] / count)).astype(int), count - 1), count


def _in_spatial_order(spec: PackingSpec, x: np.ndarray, y: np.ndarray) -> bool:
    strip, _ = _strips(spec, y)
    return bool(np.all((np.diff(strip) > 0) | ((np.diff(strip) == 0) & (np.diff(x) >= 0))))


def _min_image_gaps(p: Packing) -> np.ndarray:
    lx, ly = p.lengths
    i, j = np.triu_indices(p.n, 1)
    dx = p.x[i] - p.x[j]
    dy = p.y[i] - p.y[j]
    dx -= np.round(dx / lx) * lx
    dy -= np.round(dy / ly) * ly
    return np.hypot(dx, dy) - p.radius[i] - p.radius[j], i, j


def test_jammed_state_quality(pack2k):
    p, stats = pack2k, pack2k.meta["stats"]
    assert p.n == 2000
    assert p.solid_fraction >= 0.80
    assert 0 < stats["mean_overlap"] < 1e-3
    # reduced units (unit contact stiffness, mean radius 1): elastic energy ~ N z/4 overlap^2; FIRE stops
    # with KE orders of magnitude below it
    assert stats["kinetic_energy"] < 1e-4 * stats["mean_overlap"] ** 2 * p.n
    # radii uniform in [r_min, 1.66 r_min]
    assert p.radius.max() / p.radius.min() == pytest.approx(1.66, rel=0.01)
    # cell is the requested sample, centres inside it
    assert p.box == (0.0, 0.02, 0.0, 0.01)
    assert p.x.min() >= 0 and p.x.max() <= 0.02 and p.y.min() >= 0 and p.y.max() <= 0.01


def test_protocol_stops_at_the_target_overlap_in_force_balance(pack2k):
    """Steps 2-3 of the protocol: the secant stops inside its band, force-balanced, near jamming."""
    spec, stats = SPEC2K, pack2k.meta["stats"]
    # the stop rule of _jam: |mean overlap - target| <= 0.3 target, reached within max_secant steps
    assert abs(stats["mean_overlap"] - spec.target_overlap) <= 0.3 * spec.target_overlap
    assert 1 <= stats["secant_steps"] < spec.max_secant
    # FIRE stopped on its force tolerance: RMS force per disk <= ftol (unit contact stiffness, so
    # the mean contact force is the mean overlap); residual_rms is that ratio. The largest force
    # (residual_force) is not bounded by ftol, but it is by the RMS times sqrt(N)
    assert stats["residual_rms"] * stats["mean_overlap"] <= spec.ftol * (1 + 1e-9)
    assert stats["residual_rms"] <= stats["residual_force"] <= stats["residual_rms"] * math.sqrt(pack2k.n)
    # just above jamming: random close packing of 2D disks of size ratio 1.66 is ~0.84 (measured
    # 0.840-0.842 at 2k-16k over seeds); the last secant fraction is jammed at overlap ~5e-4, i.e.
    # phi - phi_J ~ 6e-4, and the insertion fraction 0.85 is an upper bound
    assert 0.835 < stats["fraction_jammed"] < spec.fraction
    # the shrink that removes the last overlap costs at most ~2 x the largest overlap in fraction
    assert stats["fraction_jammed"] * (1 - 2.5 * stats["max_overlap"]) <= pack2k.solid_fraction
    assert pack2k.solid_fraction < stats["fraction_jammed"]


def test_no_overlap_after_shrink_and_bonds_obey_the_gap_rule(pack2k):
    p = pack2k
    gaps, i, j = _min_image_gaps(p)
    r_small = np.minimum(p.radius[i], p.radius[j])
    assert gaps.min() >= -1e-12 * p.radius.mean()  # exactly stress-free reference (rounding only)
    tol = SPEC2K.bond_tolerance
    expected = {(a, b) for a, b in zip(i[gaps <= tol * r_small], j[gaps <= tol * r_small], strict=True)}
    assert {tuple(b) for b in p.bonds.tolist()} == expected  # brute force O(N^2) agrees with the tree


def test_serial_packing_is_in_strip_order(pack2k):
    strip, count = _strips(SPEC2K, pack2k.y)
    assert count >= 20 and np.array_equal(np.unique(strip), np.arange(count))  # strips ~ one diameter
    assert _in_spatial_order(SPEC2K, pack2k.x, pack2k.y)
    assert pack2k.part is None


def _stratified(u, n, cell, block=1024):
    """The stratified centres of n disks from their uniform draws u in [0, 1)^2 (one-shot reference)."""
    count = max(1, round(n / block))
    nby = max(1, round(math.sqrt(count * cell[1] / cell[0])))
    nbx = max(1, round(count / nby))
    b = np.arange(n) * (nbx * nby) // n
    size = np.array(cell) / [nbx, nby]
    return np.column_stack([b % nbx, b // nbx]) * size + u * size


@pytest.mark.parametrize(
    ("n", "cell"), [(2000, (91.5, 45.25)), (70001, (91.5, 45.25)), (256000, (500.0, 500.0))]
)
def test_stratified_insertion_fills_every_block_equally(n, cell):
    from toolkit.packing.generate import BLOCK, _blocks, _insertion_stream

    nbx, nby = _blocks(n, cell)
    assert abs(nbx * nby - n / BLOCK) <= max(nbx, nby) and 0.5 < (cell[0] / nbx) / (cell[1] / nby) < 2
    pos = np.concatenate([c[2] for c in _insertion_stream(7, n, (0.75, 1.25), cell, chunk=5000)])
    assert np.all((pos >= 0) & (pos <= cell))
    bx = np.minimum((pos[:, 0] / (cell[0] / nbx)).astype(int), nbx - 1)
    by = np.minimum((pos[:, 1] / (cell[1] / nby)).astype(int), nby - 1)
    counts = np.bincount(by * nbx + bx, minlength=nbx * nby)
    assert counts.max() - counts.min() <= 1 and counts.sum() == n  # stratified in count
    # inside a block the centres are uniform: the mean and variance of the offsets are those of U(0, 1)
    u = pos / (np.array(cell) / [nbx, nby]) - np.column_stack([bx, by])
    assert np.all(np.abs(u.mean(axis=0) - 0.5) < 5 * math.sqrt(1 / 12 / n))
    assert np.all(np.abs(u.var(axis=0) - 1 / 12) < 5 * math.sqrt(1 / 180 / n))


@pytest.mark.parametrize(("n", "chunk"), [(2000, 128), (2000, 65536), (70001, 1000), (256000, None)])
def test_insertion_stream_in_chunks_equals_the_one_shot_draws(n, chunk):
    from toolkit.packing.generate import _chunk_ranges, _insertion_stream, _radius_totals

    radii, cell = (0.75, 1.25), (91.5, 45.25)
    rng = np.random.default_rng(7)  # the previous insertion: radii, then centres, whole arrays
    radius = rng.uniform(*radii, n)
    pos = _stratified(rng.uniform(0.0, 1.0, (n, 2)), n, cell)
    chunks = list(_insertion_stream(7, n, radii, cell, chunk=chunk))
    limit = chunk or 65536
    assert [c[0] for c in chunks] == [a for a, _ in _chunk_ranges(n, limit)]
    assert all(len(c[1]) <= limit for c in chunks) and (len(chunks) > 1) == (n > limit)
    assert np.array_equal(np.concatenate([c[1] for c in chunks]), radius)
    assert np.array_equal(np.concatenate([c[2] for c in chunks]), pos)
    # bit for bit numpy's pairwise sums of the whole array, so the cell size does not move (adding the
    # chunks' sums in order, or np.sum of fixed 'chunk'-long slices, misses the last bit in 4 of these 6 sums)
    r_max, r_mean, sum_r2 = _radius_totals(7, n, radii, chunk=chunk)
    assert (r_max, r_mean, sum_r2) == (radius.max(), radius.mean(), np.sum(radius**2))


def test_serial_packing_identical_to_the_whole_array_insertion(pack2k, monkeypatch):
    from toolkit.packing import generate

    def whole_array_insertion(eng, seed, n, radii, cell, field=None):  # uniform sizing: field None
        # the insertion before the chunked stream (commit 7524a03): every rank draws all n disks,
        # radii then centres, and passes them all to one create_atoms, which keeps its own
        rng = np.random.default_rng(seed)
        radius = rng.uniform(radii[0], radii[1], n)
        pos = _stratified(rng.uniform(0.0, 1.0, (n, 2)), n, cell)
        xyz = np.column_stack([pos, np.zeros(n)]).ravel()
        eng.create_atoms(list(range(1, n + 1)), [1] * n, xyz.tolist())
        ids = np.asarray(eng.atom_array("id", rows=eng.nlocal()), np.int64)
        eng.atom_array("radius", rows=eng.nlocal())[:] = radius[ids - 1]

    monkeypatch.setattr(generate, "_create_disks", whole_array_insertion)
    reference = make_packing(SPEC2K)
    for name in ("x", "y", "radius", "bonds"):  # bit for bit: the same atoms in the same order
        assert np.array_equal(getattr(pack2k, name), getattr(reference, name)), name
    assert pack2k.meta["stats"]["steps"] == reference.meta["stats"]["steps"]


def test_bonding_statistics(pack2k):
    stats = network_stats(pack2k)
    # isostatic frictionless jamming: z -> 4 for non-rattlers; a few near contacts add bonds
    assert 3.8 < stats["coordination"] < 4.6
    assert stats["rattlers"] < 0.05
    assert stats["disconnected"] < 0.02
    assert pack2k.meta["stats"]["coordination"] == pytest.approx(pack2k.coordination)


def test_same_seed_identical_other_seed_same_statistics(pack2k):
    again = make_packing(PackingSpec(n=2000, size=(0.02, 0.01), seed=7))
    assert np.array_equal(again.x, pack2k.x) and np.array_equal(again.radius, pack2k.radius)
    assert np.array_equal(again.bonds, pack2k.bonds)
    other = make_packing(PackingSpec(n=2000, size=(0.02, 0.01), seed=8))
    assert not np.allclose(other.x, pack2k.x)
    # the statistics criteria: fraction within 0.5%, coordination within 2%
    assert other.solid_fraction == pytest.approx(pack2k.solid_fraction, rel=0.005)
    assert other.coordination == pytest.approx(pack2k.coordination, rel=0.02)


def test_hdf5_round_trip_is_exact(pack2k, tmp_path):
    save_packing(tmp_path / "p.h5", pack2k)
    back = load_packing(tmp_path / "p.h5")
    for name in ("x", "y", "radius", "bonds", "phase"):
        assert np.array_equal(getattr(back, name), getattr(pack2k, name)), name
    assert back.box == pack2k.box
    assert back.meta["seed"] == 7 and back.meta["N"] == 2000 and back.meta["size_ratio"] == 1.66
    assert back.meta["stats"]["steps"] == pack2k.meta["stats"]["steps"]
    import h5py

    with h5py.File(tmp_path / "p.h5") as h5:  # fixed names other tools can read
        assert h5["bonds"].shape == (len(pack2k.bonds), 2) and h5.attrs["units"] == "SI (m)"
        assert "lammps_version" in h5.attrs and "toolkit_version" in h5.attrs


def test_data_file_loads_in_lammps_with_its_bonds(pack2k, tmp_path):
    from toolkit.lammps.engine import Engine

    write_data(tmp_path / "p.data", pack2k)
    with Engine() as eng:
        eng.commands(
            [
                "units si",
                "dimension 2",
                "boundary p p p",
                "atom_style bpm/sphere",
                f"read_data {tmp_path / 'p.data'} extra/special/per/atom 64",
            ]
        )
        assert eng.lmp.get_natoms() == pack2k.n
        assert eng.lmp.extract_global("nbonds") == len(pack2k.bonds)
        radius = np.ctypeslib.as_array(eng.lmp.gather_atoms("radius", 1, 1))
        assert np.allclose(radius, pack2k.radius, rtol=1e-15)


def test_bond_types_enumerate_phase_pairs():
    phase = np.array([0, 1, 2, 2])
    bonds = np.array([[0, 0], [0, 1], [1, 0], [0, 2], [1, 1], [1, 2], [2, 3]])
    # n = 3: (0,0)=1 (0,1)=2 (0,2)=3 (1,1)=4 (1,2)=5 (2,2)=6
    assert bond_pair_types(phase, bonds, 3).tolist() == [1, 2, 2, 3, 4, 5, 6]


def test_each_disk_shrinks_by_its_own_largest_overlap():
    from toolkit.packing.generate import own_overlaps

    # a row of unit disks: 0-1 overlap by 2 % of r_i + r_j, 1-2 by 1 %, 3 apart; the last row is a
    # ghost image of disk 0 beside disk 2 (overlap 3 %): it counts for the local disk 2, not for itself
    x = np.array([0.0, 1.96, 3.94, 8.0, 5.88])
    r = np.ones(5)
    worst = own_overlaps(x, np.zeros(5), r, 4, 2.0)
    assert worst == pytest.approx([0.02, 0.02, 0.03, 0.0], abs=1e-12)
    shrunk = r[:4] * (1 - worst)
    gaps = np.diff(x[:4]) - shrunk[:-1] - shrunk[1:]
    assert gaps[0] == pytest.approx(0.0, abs=1e-12) and gaps.min() >= -1e-12  # 0-1: the largest of both


def test_bond_pairs_periodic_and_tolerance():
    # two disks touching across the periodic x edge, a third 3% of a radius away
    x = np.array([0.05, 0.95, 0.5])
    y = np.array([0.5, 0.5, 0.5 + 0.2 + 0.003])
    r = np.full(3, 0.1)
    box = (0.0, 1.0, 0.0, 1.0)
    assert bond_pairs(x, y, r, box, 0.0).tolist() == [[0, 1]]
    x[2] = 0.5
    y[0] = 0.5 + 0.2 + 0.003
    assert bond_pairs(np.array([0.5, 0.5]), np.array([0.5, 0.703]), r[:2], box, 0.02).tolist() == []
    assert bond_pairs(np.array([0.5, 0.5]), np.array([0.5, 0.703]), r[:2], box, 0.04).tolist() == [[0, 1]]


def test_tagging_on_fig2_gives_each_disk_its_pixel():
    from toolkit.image.phase_map import phase_at
    from toolkit.inputs.case import load_case
    from toolkit.pipeline.preflight import case_phase_map

    case = load_case(EXAMPLES / "fig2" / "case.toml")
    pmap = case_phase_map(case)
    p = make_packing(case.packing_spec(particles=400))
    tagged, report = tag_packing(p, pmap)
    assert tagged.phase_names == ("matrix", "grain")
    assert np.array_equal(tagged.phase, phase_at(pmap, tagged.x, tagged.y))
    # disk-area fractions approach the image's 9/16, 7/16 (400 disks on 16 pixels: ~25 disks per pixel,
    # boundary pixels split disks: a few percent)
    assert report.particle_fractions["grain"] == pytest.approx(7 / 16, abs=0.05)
    assert report.image_fractions == pmap.fractions


def test_tagging_removes_voids_and_disconnected_disks(pack2k):
    from toolkit.image.phase_map import phase_map_from_array

    # left half pore, right half solid: a strip of solid spanning y, disks in the pore half deleted
    raw = np.zeros((8, 16), int)
    raw[:, 8:] = 1
    pmap = phase_map_from_array(raw, {"pore": 0, "solid": 1}, (0.02, 0.01))
    tagged, report = tag_packing(pack2k, pmap, void=["pore"])
    assert tagged.phase_names == ("solid",) and (tagged.phase == 0).all()  # void names dropped
    assert report.removed_void == int(np.sum(pack2k.x < 0.01))
    assert tagged.n == pack2k.n - report.removed_void - report.removed_disconnected
    assert network_stats(tagged)["disconnected"] == 0.0
    assert report.particle_fractions["pore"] == pytest.approx(0.5, abs=0.03)


def test_pores_everywhere_is_an_error(pack2k):
    from toolkit.image.phase_map import phase_map_from_array

    pmap = phase_map_from_array(np.zeros((2, 2), int), {"pore": 0}, (0.02, 0.01))
    with pytest.raises(InputError, match="void phases cover every disk"):
        tag_packing(pack2k, pmap, void=["pore"])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n": 49}, r"particles=49 must be an integer in \[50, 2147483647\]"),
        ({"size_ratio": 0.9}, r"size_ratio=0.9 must be a finite number in \[1, 10\]"),
        ({"fraction": 0.5}, r"fraction=0.5 must be a finite number in \(0.5, 0.9\]"),
        ({"fraction": 0.95}, r"fraction=0.95 must be a finite number in \(0.5, 0.9\]"),
        ({"n": 50, "size": (1.0, 0.01)}, "is larger than the domain"),
        ({"size": (0.0, 1.0)}, "size=.* must be two positive lengths"),
        ({"ftol": 0.0}, r"ftol=0.0 must be a finite number in \[1e-10, target_overlap=0.0005\)"),
        ({"seed": 0}, r"seed=0 must be an integer in \[1, 2147483647\]"),
    ],
)
def test_bad_spec(kwargs, message):
    with pytest.raises(InputError, match=message):
        PackingSpec(**kwargs).validate()


def test_cli_pack_writes_files_and_json(cli, tmp_path):
    code, out, err = cli(
        "pack", EXAMPLES / "two_phase" / "case.toml", "--particles", "1000", "--out", tmp_path, "--json"
    )
    assert code == 0, err
    d = json.loads(out)  # stdout is the JSON object alone
    assert {
        "n_particles",
        "n_bonds",
        "solid_fraction",
        "coordination",
        "fractions",
        "steps",
        "seconds",
    } <= set(d)
    assert set(d["fractions"]) == {"image", "particles"}
    assert d["fractions"]["image"]["pores"] == pytest.approx(0.2205, abs=1e-4)
    for name in ("packing.h5", "packing.data", "packing.png"):
        assert (tmp_path / name).stat().st_size > 0
    stored = load_packing(tmp_path / "packing.h5")
    assert stored.n == d["n_particles"] and stored.phase_names == ("solid",)  # only solid disks kept
    assert (stored.phase == 0).all()


def test_cli_pack_bad_particles_exits_2(cli, tmp_path):
    code, out, err = cli("pack", EXAMPLES / "two_phase" / "case.toml", "--particles", "10", "--out", tmp_path)
    assert code == 2 and "particles=10" in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())  # nothing written


@pytest.mark.mpi
def test_two_ranks_deterministic_and_same_statistics(cli_subprocess, tmp_path, pack2k):
    case = tmp_path / "c.toml"
    case.write_text(
        "[sample]\nsize = [0.02, 0.01]\n[packing]\nseed = 7\n[phases.a]\nmineral = 'quartz'\nfraction = 1.0\n"
    )
    runs = []
    for k in range(2):
        res = cli_subprocess(
            "pack", case, "--particles", "2000", "--out", tmp_path / f"o{k}", "--json", ranks=2
        )
        assert res.returncode == 0, res.stderr
        assert len(res.stdout.splitlines()) == 1  # rank 0 prints the JSON once
        json.loads(res.stdout)
        runs.append(load_packing(tmp_path / f"o{k}" / "packing.h5"))
    assert np.array_equal(runs[0].x, runs[1].x) and np.array_equal(runs[0].bonds, runs[1].bonds)
    assert runs[0].meta["mpi_ranks"] == 2
    assert runs[0].solid_fraction == pytest.approx(pack2k.solid_fraction, rel=0.005)
    assert runs[0].coordination == pytest.approx(pack2k.coordination, rel=0.02)


DISTRIBUTED = r"""
import json, sys
import numpy as np
from mpi4py import MPI
from toolkit.inputs.packing_spec import PackingSpec
from toolkit.packing.generate import make_packing

comm = MPI.COMM_WORLD
p = make_packing(PackingSpec(n=2000, size=(0.02, 0.01), seed=7), comm=comm)
# test only: gather the blocks to build the brute-force reference on rank 0
blocks = comm.gather((p.part.offset, p.x, p.y, p.radius, p.bonds), root=0)
if comm.Get_rank() == 0:
    np.savez("whole.npz", x=np.concatenate([b[1] for b in blocks]), y=np.concatenate([b[2] for b in blocks]),
             r=np.concatenate([b[3] for b in blocks]), bonds=np.concatenate([b[4] for b in blocks]))
    print(json.dumps({"offsets": list(p.part.offsets), "starts": [b[0] for b in blocks],
                      "rows": [len(b[1]) for b in blocks], "n": p.n, "n_bonds": p.n_bonds,
                      "first_bond": [int(b[4][:, 0].min(initial=b[0])) for b in blocks],
                      "last_bond": [int(b[4][:, 0].max(initial=b[0])) for b in blocks],
                      "solid_fraction": p.solid_fraction, "coordination": p.coordination,
                      "meta": p.meta}))
"""


@pytest.mark.mpi
@pytest.mark.parametrize("ranks", [2, 3])
def test_distributed_packing_is_exact_and_spatially_ordered(tmp_path, pack2k, ranks):
    from toolkit.packing.generate import _near_pairs

    proc = run_mpi_script(DISTRIBUTED, tmp_path, ranks=ranks)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    w = np.load(tmp_path / "whole.npz")
    x, y, r, bonds = w["x"], w["y"], w["r"], w["bonds"]
    n, box, st = 2000, (0.0, 0.02, 0.0, 0.01), out["meta"]["stats"]
    # every rank holds one contiguous block, in rank order, its bonds starting in the block
    off = out["offsets"]
    assert out["n"] == n == len(x) and off[0] == 0 and off[-1] == n and len(off) == ranks + 1
    assert out["starts"] == off[:-1] and out["rows"] == np.diff(off).tolist()
    assert all(
        off[k] <= out["first_bond"][k] and out["last_bond"][k] < max(off[k + 1], off[k] + 1)
        for k in range(ranks)
    )
    # rows in the spatial global order; rank k holds strips [k R / P, (k + 1) R / P)
    assert _in_spatial_order(SPEC2K, x, y)
    strip, count = _strips(SPEC2K, y)
    for k in range(ranks):
        mine = strip[off[k] : off[k + 1]]
        assert np.all((mine >= k * count // ranks) & (mine < (k + 1) * count // ranks))
    assert x.min() >= 0 and x.max() < 0.02 and y.min() >= 0 and y.max() < 0.01
    # shrink: the closest pair just touches; bonds: exactly the brute-force rule, each once
    pairs, dist = _near_pairs(x, y, r, box, 2 * r.max() * 1.02)
    ratio = dist / (r[pairs[:, 0]] + r[pairs[:, 1]])
    assert ratio.min() == pytest.approx(1.0, abs=1e-12)
    assert np.all(bonds[:, 0] < bonds[:, 1]) and len(np.unique(bonds, axis=0)) == len(bonds)
    assert {tuple(b) for b in bonds.tolist()} == {
        tuple(b) for b in bond_pairs(x, y, r, box, SPEC2K.bond_tolerance).tolist()
    }
    assert out["n_bonds"] == len(bonds)
    # the shrink of each disk by its own largest overlap: the mean radius ratio is between that of
    # the largest overlap of all and 1 (the pre-shrink geometry itself is not kept)
    assert 1 - st["max_overlap"] < st["shrink"] < 1
    whole = network_stats(Packing(x=x, y=y, radius=r, box=box, bonds=bonds))
    for key in ("coordination", "rattlers", "disconnected"):
        assert st[key] == pytest.approx(whole[key], abs=1e-12), key
    assert out["meta"]["mpi_ranks"] == ranks
    assert out["solid_fraction"] == pytest.approx(np.pi * np.sum(r**2) / 2e-4, rel=1e-12)
    # the same statistics as the serial packing (the tolerances of the two-rank CLI test)
    assert out["solid_fraction"] == pytest.approx(pack2k.solid_fraction, rel=0.005)
    assert out["coordination"] == pytest.approx(pack2k.coordination, rel=0.02)


INSERTION = r"""
import ctypes, json
import numpy as np
from mpi4py import MPI
import toolkit.packing.generate as tp
from toolkit.lammps.engine import Engine

comm = MPI.COMM_WORLD
n, seed, radii, cell = 2000, 7, (0.75, 1.25), (91.5, 45.25)
tp.CHUNK = 300  # several chunks


def state(eng):
    eng.command("run 0")  # setup exchanges the borders: ghosts get radius and mass
    rows = eng.lmp.extract_global("nlocal") + eng.lmp.extract_global("nghost")
    get = eng.lmp.numpy.extract_atom
    return [np.array(get(k, nelem=rows)) for k in ("id", "radius", "rmass")] + [
        np.array(get("x", nelem=rows, dim=3))
    ] + [eng.lmp.extract_global("nlocal")]


def whole(eng, seed, n, radii, cell, field=None):  # the previous insertion: all n disks on every rank
    rng = np.random.default_rng(seed)
    radius = rng.uniform(*radii, n)
    u = rng.uniform(0.0, 1.0, (n, 2))
    nbx, nby = tp._blocks(n, cell)  # stratified: disk i in block i B // n (test_stratified_insertion...)
    b = np.arange(n) * (nbx * nby) // n
    size = np.array(cell) / [nbx, nby]
    pos = np.column_stack([b % nbx, b // nbx]) * size + u * size
    xyz = np.column_stack([pos, np.zeros(n)]).ravel().tolist()
    eng.lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, xyz)
    eng.lmp.scatter_atoms("radius", 1, 1, (ctypes.c_double * n)(*radius))


with Engine(comm=comm) as eng:
    tp._setup(eng, seed, n, radii, *cell, reach=3.0)
    new = state(eng)
    bounds = comm.allgather((eng.lmp.extract_global("sublo")[:2], eng.lmp.extract_global("subhi")[:2]))
streamed = tp._create_disks
tp._create_disks = whole
with Engine(comm=comm) as eng:
    tp._setup(eng, seed, n, radii, *cell, reach=3.0)
    old = state(eng)
# centres exactly on every sub-domain edge and corner, and on the cell's upper edges (wrapped to 0)
edges = [sorted({v for lo, hi in bounds for v in (lo[k], hi[k])}) for k in (0, 1)]
pos = np.array([(x, y) for x in edges[0] + [17.0] for y in edges[1] + [5.0]])
m = len(pos)


def stream(seed, n, radii, cell=None, *, chunk=None, field=None):
    yield 0, np.linspace(0.8, 1.2, m), pos


tp._create_disks, tp._insertion_stream = streamed, stream
with Engine(comm=comm) as eng:
    tp._setup(eng, seed, m, radii, *cell, reach=3.0)
    edge = state(eng)
    natoms = eng.lmp.get_natoms()
ids = np.concatenate(comm.allgather(edge[0][: edge[4]]))
xyz = np.concatenate(comm.allgather(edge[3][: edge[4]]))[np.argsort(ids, kind="stable")]
same = [bool(np.array_equal(a, b)) for a, b in zip(new[:4], old[:4])] + [new[4] == old[4]]
out = comm.gather({"same": same, "nlocal": new[4], "ghosts": len(new[0]) - new[4]}, root=0)
if comm.Get_rank() == 0:
    print(json.dumps({"ranks": out, "edge": {"m": m, "natoms": natoms, "ids": sorted(ids.tolist()),
                      "wrapped": bool(np.all(xyz[:, :2] < cell) and np.all(xyz[:, :2] >= 0)),
                      "at_zero": int(np.sum(xyz[:, 0] == 0.0)), "ny": len(edges[1]) + 1}}))
"""


@pytest.mark.mpi
@pytest.mark.parametrize("ranks", [2, 3])
def test_distributed_insertion_equals_the_whole_array_insertion(tmp_path, ranks):
    out = json.loads(run_mpi_script(INSERTION, tmp_path, ranks=ranks).stdout.strip().splitlines()[-1])
    # each rank's atoms (IDs, radii, masses, coordinates, local order, ghosts too) are those of the
    # previous insertion, which gave every rank all n disks
    assert len(out["ranks"]) == ranks and sum(r["nlocal"] for r in out["ranks"]) == 2000
    for r in out["ranks"]:
        assert r["same"] == [True] * 5 and r["ghosts"] > 0
    # centres exactly on sub-domain edges each land on one rank; those at x = Lx wrap to x = 0
    edge = out["edge"]
    assert edge["natoms"] == edge["m"] and edge["ids"] == list(range(1, edge["m"] + 1))
    assert edge["wrapped"] and edge["at_zero"] == 2 * edge["ny"]
