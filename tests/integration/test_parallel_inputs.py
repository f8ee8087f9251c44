"""Under MPI the case and the image are read once, on rank 0, and every rank gets the same values."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import EXAMPLES, mpirun_path

from toolkit.mpi.ranks import root_only

CHILD = r"""
import json, os, sys
from pathlib import Path
from PIL import Image

reads = {"case": 0, "image": 0}
_os_open, _open = os.open, Image.open

def os_open(path, *a, **k):  # toolkit.inputs.files opens every input file with os.open
    if Path(path).name in ("case.toml", "missing.toml"):  # not the mineral library, read by every rank
        reads["case"] += 1
    return _os_open(path, *a, **k)

def image_open(*a, **k):
    reads["image"] += 1
    return _open(*a, **k)

os.open, Image.open = os_open, image_open

from mpi4py import MPI
from toolkit.pipeline.preflight import case_phase_map
from toolkit.inputs.case import load_case
from toolkit.errors import CaseError

case = load_case(sys.argv[1])
pmap = case_phase_map(case)
try:
    load_case(sys.argv[2])
    error = None
except CaseError as exc:
    error = str(exc)
comm = MPI.COMM_WORLD
out = {"rank": comm.Get_rank(), "reads": reads, "labels": int(pmap.labels.sum()),
       "fractions": pmap.fractions, "error": error}
everyone = comm.gather(out)  # collective: every rank calls it
print(json.dumps(everyone) if comm.Get_rank() == 0 else "", flush=True)
"""


@pytest.mark.mpi
def test_case_and_image_are_read_on_rank_0_and_broadcast(tmp_path):
    (tmp_path / "child.py").write_text(CHILD)
    proc = subprocess.run(
        [
            mpirun_path(),
            "-np",
            "2",
            sys.executable,
            str(tmp_path / "child.py"),
            str(EXAMPLES / "two_phase" / "case.toml"),
            str(tmp_path / "missing.toml"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    ranks = json.loads(proc.stdout.strip())
    assert [r["reads"]["case"] for r in ranks] == [2, 0]  # rank 0 read both case files, rank 1 none
    assert ranks[0]["reads"]["image"] >= 1 and ranks[1]["reads"]["image"] == 0
    assert ranks[0]["labels"] == ranks[1]["labels"] and ranks[0]["fractions"] == ranks[1]["fractions"]
    assert ranks[0]["error"] == ranks[1]["error"] and "case file not found" in ranks[0]["error"]


def test_root_only_without_mpi_is_a_plain_call():
    assert root_only(lambda: 41 + 1) == 42
    with pytest.raises(ZeroDivisionError):
        root_only(lambda: 1 / 0)


@pytest.mark.mpi
def test_verbose_log_lines_are_printed_by_rank_0_only(tmp_path):
    """--verbose under mpirun: each log line once (every rank runs the same calls; only rank 0 prints)."""
    from conftest import run_mpi_script

    case = EXAMPLES / "two_phase" / "case.toml"
    script = "import sys\nfrom toolkit import cli\nsys.exit(cli.main(sys.argv[1:]))\n"
    proc = run_mpi_script(script, tmp_path, args=("--verbose", "fullfield", case, "--json"))
    head = "toolkit.fullfield.solver: fullfield exx"
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith(head)]
    assert len(lines) == 1, proc.stderr
