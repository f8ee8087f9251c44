"""Under mpirun, an error on any one rank ends every rank: exit 2 (bad input) or 1, one line, no hang.

Two layers (toolkit.mpi.ranks): ranks that work on their own data between collectives agree on
errors (``together``: the first failing rank's error is raised on every rank, rank 0 prints it),
and an error that escapes on one rank only makes the CLI abort every rank with its exit status.
Every child runs with a timeout: a hang fails the test instead of blocking the suite. The systems
are a 192-disk bonded lattice, so each child takes a few seconds.
"""

from __future__ import annotations

import sys

import h5py
import numpy as np
import pytest
from conftest import run_mpi_script

from toolkit.mpi.blocks import block_offsets
from toolkit.packing.store import save_packing

pytestmark = [pytest.mark.mpi, pytest.mark.lammps]

TIMEOUT = 120  # s; a 192-disk load under -np 3 takes under 10 s on a shared 2-core machine


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A valid two-phase packing.h5 (192 disks, 576 bonds) and its coefficients.toml."""
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_loading_mpi import jittered_lattice

    folder = tmp_path_factory.mktemp("mpi_errors")
    packing = jittered_lattice()
    save_packing(folder / "packing.h5", packing)
    r2 = packing.mean_radius**2
    (folder / "coefficients.toml").write_text(
        "[coefficients.soft]\nKr = 1e7\nKs = 3e6\n"
        f"Kb = {1e6 * r2!r}\n"
        "[coefficients.hard]\nKr = 8e7\nKs = 2e7\n"
        f"Kb = {5e6 * r2!r}\n"
    )
    return folder, packing


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("rve-toolkit load: ")]


def assert_one_line(proc, code: int, *words: str) -> None:
    assert proc.returncode == code, proc.stderr[-3000:]
    lines = error_lines(proc.stderr)
    assert len(lines) == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr and "Abort(" not in proc.stderr, proc.stderr[-3000:]
    for word in words:
        assert word in lines[0], lines[0]


@pytest.mark.parametrize("ranks", [2, 3])
@pytest.mark.parametrize("where", ["first", "last"])
def test_load_of_a_packing_with_one_bad_bond_exits_2_on_every_rank(
    files, cli_subprocess, tmp_path, ranks, where
):
    folder, packing = files
    bad = tmp_path / "bad.h5"
    bad.write_bytes((folder / "packing.h5").read_bytes())
    m = packing.n_bonds
    row = 0 if where == "first" else m - 1
    share = block_offsets(m, ranks)
    reader = int(np.searchsorted(share, row, side="right")) - 1
    assert reader == (0 if where == "first" else ranks - 1)  # only this rank reads the bad row
    with h5py.File(bad, "r+") as h5:
        h5["bonds"][row, 1] = packing.n + 5 if where == "last" else -1
    proc = cli_subprocess(
        "load", bad, "--coefficients", folder / "coefficients.toml", ranks=ranks, timeout=TIMEOUT
    )
    assert_one_line(proc, 2, "error:", str(bad), f"dataset 'bonds' row {row}:", "out of range")


# A launcher: patch one stage so that only rank 1 fails there, then run the CLI's main.
SCRIPT = r"""
import sys
from mpi4py import MPI
import toolkit.dem.dynamics, toolkit.dem.relax, toolkit.packing.store
from toolkit import cli
from toolkit.errors import InputError

rank = MPI.COMM_WORLD.Get_rank()
mode = sys.argv[1]

def fail(kind):
    raise kind(f"injected on rank {rank} ({mode})")

if mode == "agreed":  # inside a block the ranks agree on: rank 1's check of its bond share fails
    import toolkit.packing.check
    check = toolkit.packing.check.check_bonds
    def check_bonds(*args, **kwargs):
        if rank == 1:
            return (99, 0, f"injected on rank {rank} ({mode})")
        return check(*args, **kwargs)
    toolkit.packing.check.check_bonds = check_bonds
elif mode in ("input", "bug"):  # between collectives, outside any agreement: only the net helps
    settings = toolkit.dem.dynamics.system_settings
    def system_settings(*args, **kwargs):
        if rank == 1:
            fail(InputError if mode == "input" else RuntimeError)
        return settings(*args, **kwargs)
    toolkit.dem.dynamics.system_settings = system_settings
elif mode == "lammps":  # a LAMMPS Error::one on the last rank only (it holds atom N)
    import toolkit.dem.static_load
    def injected(run):  # before a load case, static (the default) or dynamics
        def wrapped(engine, *args, **kwargs):
            n = engine.lmp.get_natoms()
            engine.commands([f"variable bad atom 1.0/(id-{n})", "compute bad all reduce sum v_bad",
                             "thermo_style custom step c_bad"], where="inject")
            engine.command("run 0", where="relax_start.lmp:3")
            return run(engine, *args, **kwargs)
        return wrapped
    toolkit.dem.relax.relax_case = injected(toolkit.dem.relax.relax_case)
    toolkit.dem.static_load.verify_case = injected(toolkit.dem.static_load.verify_case)
sys.exit(cli.main(sys.argv[2:]))
"""


def launch(files, tmp_path, mode: str, ranks: int):
    folder, _ = files
    args = (mode, "load", folder / "packing.h5", "--coefficients", folder / "coefficients.toml")
    return run_mpi_script(SCRIPT, tmp_path, ranks=ranks, timeout=TIMEOUT, args=args, check=False)


@pytest.mark.parametrize("ranks", [2, 3])
def test_an_error_in_rank_1s_own_block_reaches_every_rank_and_rank_0_prints_it(files, tmp_path, ranks):
    proc = launch(files, tmp_path, "agreed", ranks)
    assert_one_line(proc, 2, "error: injected on rank 1 (agreed)")


@pytest.mark.parametrize("ranks", [2, 3])
def test_an_input_error_on_rank_1_alone_between_collectives_ends_every_rank_with_2(files, tmp_path, ranks):
    proc = launch(files, tmp_path, "input", ranks)
    assert_one_line(proc, 2, "error: injected on rank 1 (input)")


@pytest.mark.parametrize("ranks", [2, 3])
def test_an_uncaught_bug_on_rank_1_alone_ends_every_rank(files, tmp_path, ranks):
    proc = launch(files, tmp_path, "bug", ranks)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert proc.stderr.count("RuntimeError: injected on rank 1 (bug)") == 1, proc.stderr[-3000:]


@pytest.mark.parametrize("ranks", [2, 3])
def test_a_lammps_error_on_one_rank_ends_every_rank_with_1_and_the_deck_line(files, tmp_path, ranks):
    proc = launch(files, tmp_path, "lammps", ranks)
    assert_one_line(
        proc, 1, "EngineError", "relax_start.lmp:3", "Divide by 0 in variable formula", f"rank {ranks - 1}"
    )
