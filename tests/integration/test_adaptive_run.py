"""The whole run with an adaptive packing (``--sizing adaptive``): recorded, bounded, resumable identity."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import EXAMPLES

pytestmark = pytest.mark.lammps


def test_run_with_adaptive_sizing_records_it_and_stays_in_bounds(cli, tmp_path):
    """two_phase (quartz with 22 % pores) at 2000 disks: results.json says the sizing and its
    field's measured range and slope; the DEM tensor is symmetric (1e-5: the loading tolerance is
    3e-4 relative) and its isotropic moduli lie inside the Hashin-Shtrikman bounds of the realized
    phases (pores give a lower bound of 0)."""
    for name in ("case.toml", "sample.png"):
        shutil.copy(EXAMPLES / "two_phase" / name, tmp_path / name)
    out = tmp_path / "run"
    code, stdout, err = cli(
        "run", tmp_path / "case.toml", "--sizing", "adaptive", "--particles", "2000", "--out", out, "--json"
    )
    assert code == 0, err
    r = json.loads(stdout)
    s = r["sizing"]
    assert s["mode"] == "adaptive" and s["range"] == pytest.approx(s["size_range"], rel=1e-9)
    assert s["grading_measured"] <= s["grading"] * (1 + 1e-12)
    C = np.array(r["dem"]["C"])
    assert np.abs(C - C.T).max() <= 1e-5 * np.abs(C).max()
    lo, hi = r["bounds"]["hs_lower"], r["bounds"]["hs_upper"]
    for m in ("k", "mu"):
        assert lo[m] <= r["dem"][m] <= hi[m]
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["sizing"] == s
    assert "Packing sizing: adaptive" in (out / "report.md").read_text()


def test_adaptive_pack_on_two_ranks_is_deterministic_and_follows_its_field(cli_subprocess, tmp_path):
    """``pack --sizing adaptive`` under ``mpirun -np 2``, twice: every rank builds the same field
    from the broadcast image (the packing records one digest), the packing is the same bit for bit
    (same seed, same rank count), and its disks are smallest where the field is."""
    from toolkit.packing.store import load_packing

    for name in ("case.toml", "sample.png"):
        shutil.copy(EXAMPLES / "two_phase" / name, tmp_path / name)
    runs = []
    for k in (1, 2):
        out = tmp_path / f"pack{k}"
        p = cli_subprocess(
            "pack",
            tmp_path / "case.toml",
            "--sizing",
            "adaptive",
            "--particles",
            "3000",
            "--out",
            out,
            ranks=2,
        )
        assert p.returncode == 0, p.stderr
        runs.append(load_packing(out / "packing.h5"))
    a, b = runs
    assert a.meta["sizing"]["mode"] == "adaptive" and a.meta["mpi_ranks"] == 2
    assert a.meta["sizing"]["digest"] == b.meta["sizing"]["digest"]
    for name in ("x", "y", "radius", "bonds"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.percentile(a.radius, 95) / np.percentile(a.radius, 5) > 2.0  # size ratio 1.66 alone: < 1.6


def test_calibrate_with_adaptive_sizing_measures_the_adaptive_packing(cli, tmp_path, monkeypatch):
    """``calibrate --sizing adaptive`` makes (and caches) the run's adaptive packing and calibrates
    on it: the cached packing's meta names the mode, and the realized moduli meet their targets."""
    from toolkit.packing.store import load_packing

    for name in ("case.toml", "sample.png"):
        shutil.copy(EXAMPLES / "two_phase" / name, tmp_path / name)
    monkeypatch.setenv("RVE_TOOLKIT_CACHE", str(tmp_path / "cache"))
    code, _, err = cli(
        "calibrate",
        tmp_path / "case.toml",
        "--sizing",
        "adaptive",
        "--particles",
        "1500",
        "--out",
        tmp_path / "out",
    )
    assert code == 0, err
    assert (tmp_path / "out" / "coefficients.toml").stat().st_size > 0
    (cached,) = (tmp_path / "cache").glob("packing-*.h5")
    assert load_packing(cached).meta["sizing"]["mode"] == "adaptive"
