"""``rve-toolkit calibrate``: on a given packing (``--packing``) or on the case's own (``--particles``).

A small seeded case (the Fig. 2 image, two reachable phases). Checked: the JSON is strict and has,
per phase, target, coefficients, realized, error, reachable; ``--particles N`` calibrates the
case's bonded packing of N disks (the one the run would make, from the packing cache), so
``--packing`` of that very file gives the same coefficients bit for bit; each realized modulus is
an independent solve of that packing's single-phase network at the coefficients, within 0.5 % of
the target. And a run's checkpoint holding a calibration of the former table layout is not read
back: one line says so and the run calibrates again.
"""

from __future__ import annotations

import json

import pytest
from conftest import FIG2_CASE, make_fig2_case

from toolkit import elastic

pytestmark = pytest.mark.lammps

# the Fig. 2 case with dolomite grains (conftest.FIG2_CASE has quartz)
CASE = FIG2_CASE.replace('mineral = "quartz"', 'mineral = "dolomite"')


def test_calibrate_particles_and_packing_agree_and_realize_the_targets(cli, tmp_path, monkeypatch):
    from toolkit.calibration.coefficients import Coefficients
    from toolkit.dem.operator import assemble, static_tensor
    from toolkit.inputs.case import load_case
    from toolkit.packing.store import load_packing
    from toolkit.pipeline.stages import packing_cache_path
    from toolkit.tagging import largest_cluster

    monkeypatch.setenv("RVE_TOOLKIT_CACHE", str(tmp_path / "cache"))
    case_path = make_fig2_case(tmp_path / "case", CASE)
    code, out, err = cli("calibrate", case_path, "--particles", "300", "--json", "--out", tmp_path / "a")
    assert code == 0, err
    made = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))
    assert made["solves"] >= 2 + 2 and made["seconds"] > 0
    assert "300 disks, seed 3" in made["packing"]
    assert set(made["interfaces"]) == {"matrix|grain"}

    case = load_case(case_path)
    path = packing_cache_path(case.packing_spec(particles=300), tmp_path / "cache")
    code, out, err = cli("calibrate", case_path, "--packing", path, "--json", "--out", tmp_path / "b")
    assert code == 0, err
    given = json.loads(out)
    assert given["packing"] == str(path)
    # the same network: the same solves, the same floats
    assert given["phases"] == made["phases"] and given["interfaces"] == made["interfaces"]

    packing = load_packing(path)
    packing = packing.subset(largest_cluster(packing))
    for name, p in made["phases"].items():
        assert set(p) >= {"target", "coefficients", "realized", "error", "reachable"}
        assert p["reachable"]
        c = p["coefficients"]
        C = static_tensor(assemble(packing, Coefficients.single(c["Kr"], c["Ks"], c["Kb"])))
        k, mu = elastic.isotropic_projection(C)
        # the independent solve is the same linear system (direct, the calibration's a PCG to 1e-5
        # read as the energy form, second order in the residual: measured ~1e-11): 1e-9
        assert k == pytest.approx(p["realized"]["k"], rel=1e-9), name
        assert mu == pytest.approx(p["realized"]["mu"], rel=1e-9), name
        # the method's promise, 0.5 % (the fit stops at 0.1 %)
        assert k == pytest.approx(p["target"]["k"], rel=5e-3), name
        assert mu == pytest.approx(p["target"]["mu"], rel=5e-3), name
        # error is realized / target - 1, and realized is the independent solve to 1e-9 (above;
        # the calibration's points are PCG solves to 1e-5, C second order in that: ~1e-11)
        assert p["error"]["k"] == pytest.approx(k / p["target"]["k"] - 1, abs=1e-9)
    text = (tmp_path / "a" / "coefficients.toml").read_text()
    assert "[pairs.matrix.grain]" in text


def test_checkpoint_with_a_former_table_calibration_is_calibrated_again(tmp_path):
    """A results.h5 whose checkpoint/calibration is of the table layout: read back without it, and
    the stage's one line says why it calibrates again."""
    import h5py

    from toolkit.pipeline.checkpoint import RunState, read_checkpoint, save_checkpoint

    path = tmp_path / "results.h5"
    save_checkpoint(path, RunState(identity={"seed": 3}, case_text="x"))
    old = {"plane": "strain", "r_mean": 1e-4, "cached": False, "table": {"ks": [0.02, 1.0]}, "phases": {}}
    with h5py.File(path, "r+") as h5:
        h5["checkpoint"].create_group("calibration").attrs["json"] = json.dumps(old)
    state = read_checkpoint(path)
    assert state.calibration is None and "calibration" not in state.stages
    assert "former table layout" in state.stale_calibration and "\n" not in state.stale_calibration
