"""The whole run under MPI without gathering per-atom arrays, and the same answer on 1, 2 and 3 ranks.

A run (packing, tagging, calibration, three load cases, outputs) goes through a communicator that
records the size of every array it carries in a broadcast, gather, allgather, scatter or reduction,
with LAMMPS's gather functions disabled. Per-atom or per-bond arrays in those calls would be a
gather of the world; only the exchanges of toolkit.mpi.blocks (alltoall of the rows that cross) and the
writers' streams to rank 0 (send/recv, one block at a time) may carry them.

Tolerances: the packing is generated once (2 ranks) and cached, so the 1- and 3-rank runs load the
same packing; their C differ only by where each relaxation stopped (stress error < the protocol's
tol, 3e-4 by default, relative to the stress), so two runs differ by at most 2 x tol = 6e-4
relative to the largest entry. The stored
tagged packing is the same global order on any rank count: equal bit for bit.
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from conftest import run_mpi_script

pytestmark = pytest.mark.lammps

N = 3000

IMAGE = "\n".join(
    " ".join("0" if (i * 7 + j * 3) % 11 == 0 else ("2" if (i // 4) % 2 else "1") for j in range(16))
    for i in range(16)
)

CASE = f"""\
name = "no gather"

[sample]
size = [0.004, 0.004]

[image]
path = "sample.txt"

[packing]
particles = {N}
seed = 5

[phases.pores]
void = true
value = 0

[phases.soft]
mineral = "illite"
value = 1

[phases.stiff]
mineral = "quartz"
value = 2
"""

SCRIPT = r"""
import json, sys
from pathlib import Path
import numpy as np
from mpi4py import MPI
import lammps

def forbidden(*args, **kwargs):
    raise AssertionError("a LAMMPS gather was called")

for name in ("gather_atoms", "gather_atoms_concat", "gather_atoms_subset", "gather", "gather_concat",
             "gather_subset", "gather_bonds"):
    if hasattr(lammps.lammps, name):
        setattr(lammps.lammps, name, forbidden)

from collective_recorder import Recording, largest  # tests/collective_recorder.py

comm = Recording(MPI.COMM_WORLD)
from toolkit.inputs.case import load_case
from toolkit.pipeline.outputs import write_outputs
from toolkit.pipeline.run import run_case

case = load_case("case.toml")
out = Path(sys.argv[1])
result = run_case(case, comm=comm, run_dir=out, deck_dir=out / "lammps", fullfield=False)
write_outputs(result, out, comm)
worst = comm.allreduce(largest["size"], op=MPI.MAX)   # (recorded too: a scalar)
what = comm.gather(largest["what"], root=0)
if comm.Get_rank() == 0:
    print(json.dumps({"largest": worst, "what": what, "C": result.dem.C_sym.tolist(),
                      "n": result.packing.n, "n_bonds": result.packing.n_bonds}))
"""


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("nogather")
    (folder / "sample.txt").write_text(IMAGE + "\n")
    (folder / "case.toml").write_text(CASE)
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RVE_TOOLKIT_CACHE", str(folder / "cache"))
        for ranks in (2, 1, 3):  # 2 first: it generates and caches the packing the others load
            proc = run_mpi_script(SCRIPT, folder, ranks=ranks, args=[f"run{ranks}"], timeout=900)
            out[ranks] = json.loads(proc.stdout.strip().splitlines()[-1]) | {"dir": folder / f"run{ranks}"}
    return out


def test_no_per_atom_array_in_any_collective(runs):
    for ranks in (2, 3):
        r = runs[ranks]
        # per-atom arrays would be ~N long; the largest legitimate payloads are a few hundred
        # (the merged cross-rank cluster pairs, the 16 x 16 image, calibration tables, and the
        # coarse-correction grid's per-node arrays: ~N / 17 rows at a spacing of 4 diameters)
        assert r["largest"] < N / 10, (ranks, r["largest"], r["what"])


def test_same_tensor_and_stored_packing_on_any_rank_count(runs):
    c1 = np.asarray(runs[1]["C"])
    scale = np.abs(c1).max()
    for ranks in (2, 3):
        assert np.abs(np.asarray(runs[ranks]["C"]) - c1).max() / scale < 6e-4, ranks
        assert runs[ranks]["n"] == runs[1]["n"] and runs[ranks]["n_bonds"] == runs[1]["n_bonds"]
        with h5py.File(runs[1]["dir"] / "results.h5") as a, h5py.File(runs[ranks]["dir"] / "results.h5") as b:
            for name in ("x", "y", "radius", "phase", "bonds"):
                assert np.array_equal(a["packing"][name][()], b["packing"][name][()]), (ranks, name)
            for name in ("x", "y", "radius", "bonds"):
                assert np.array_equal(a["checkpoint/bonded"][name][()], b["checkpoint/bonded"][name][()])
        assert (runs[ranks]["dir"] / "packing.png").stat().st_size > 1000
        assert (runs[ranks]["dir"] / "lammps" / "packing.data").read_bytes() == (
            runs[1]["dir"] / "lammps" / "packing.data"
        ).read_bytes()
