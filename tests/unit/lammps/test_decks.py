"""Deck templates, the generated system file, bond coefficients and the series rule."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toolkit.calibration.coefficients import (
    BondStiffness,
    Coefficients,
    load_coefficients,
    parse_coefficients,
    series,
)
from toolkit.dem.protocol import LoadProtocol
from toolkit.dem.tensor import effective_tensor
from toolkit.errors import InputError
from toolkit.lammps import decks
from toolkit.lammps.engine import deck_lines
from toolkit.packing.lattice import triangular_lattice

# -- coefficients ------------------------------------------------------------------------------


def test_series_rule_is_the_harmonic_mean_of_half_bonds():
    a, b = BondStiffness(1e9, 4e8, 2.0), BondStiffness(3e9, 0.0, 6.0)
    ab = series(a, b)
    # two half-bonds of stiffness 2 K in series: 1/K = 1/(2 Ka) + 1/(2 Kb)
    assert ab.Kr == pytest.approx(1 / (1 / 2e9 + 1 / 6e9), rel=1e-15)
    assert ab.Ks == 0.0  # a zero half-bond holds nothing
    assert ab.Kb == pytest.approx(2 * 2.0 * 6.0 / 8.0, rel=1e-15)
    assert series(a, a) == a


def test_coefficients_per_bond_type_follow_the_packing_store_order():
    c = Coefficients({"q": BondStiffness(4e9, 1e9), "c": BondStiffness(1e9, 2e8), "k": BondStiffness(2e9)})
    types = c.for_packing(("q", "c", "k"))
    # bond_pair_types order: (0,0) (0,1) (0,2) (1,1) (1,2) (2,2)
    expected = [("q", "q"), ("q", "c"), ("q", "k"), ("c", "c"), ("c", "k"), ("k", "k")]
    assert types == [c.pair(a, b) for a, b in expected]
    assert types[1].Kr == pytest.approx(2 * 4e9 * 1e9 / 5e9)


def test_pair_override_replaces_the_series_rule_either_order():
    c = parse_coefficients(
        {
            "coefficients": {"q": {"Kr": 4e9, "Ks": 1e9, "Kb": 0.0}, "c": {"Kr": 1e9, "Ks": 2e8, "Kb": 0.0}},
            "pairs": {"c": {"q": {"Kr": 7e8, "Ks": 1e8, "Kb": 0.0}}},
        }
    )
    assert c.pair("q", "c") == c.pair("c", "q") == BondStiffness(7e8, 1e8, 0.0)
    assert c.pair("q", "q") == BondStiffness(4e9, 1e9, 0.0)


def test_coefficients_file_round_trip_and_errors(tmp_path):
    f = tmp_path / "coeffs.toml"
    f.write_text("[coefficients.quartz]\nKr = 4.1e10\nKs = 1.2e10\nKb = 0.0\n")
    c = load_coefficients(f)
    assert c.for_packing(()) == [BondStiffness(4.1e10, 1.2e10, 0.0)]  # untagged: the only phase
    f.write_text("[coefficients.quartz]\nKr = 4.1e10\nKs = 1.2e10\n")
    with pytest.raises(InputError, match=r"coeffs\.toml: \[coefficients\.quartz\]: missing Kb"):
        load_coefficients(f)
    f.write_text("[coefficients.quartz]\nKr = -1.0\nKs = 0\nKb = 0\n")
    with pytest.raises(InputError, match=r"\[coefficients\.quartz\]: Kr=-1 must be in \[1e-06, 1e\+18\] N/m"):
        load_coefficients(f)
    f.write_text("[coefficients.quartz]\nKr = 1.0\nKs = 0\nKb = 0\nKt = 3\n")
    with pytest.raises(InputError, match="unknown key 'Kt'"):
        load_coefficients(f)
    with pytest.raises(InputError, match="not found"):
        load_coefficients(tmp_path / "missing.toml")


def test_coefficients_must_cover_the_packing_phases():
    c = Coefficients({"q": BondStiffness(1e9), "c": BondStiffness(2e9)}, source="c.toml")
    with pytest.raises(InputError, match="c.toml: no coefficients for phase 'kerogen'"):
        c.for_packing(("q", "kerogen"))
    with pytest.raises(InputError, match="untagged .* 2 phases"):
        c.for_packing(())


# -- templates ---------------------------------------------------------------------------------


def test_load_template_declares_every_variable_the_driver_sets():
    names = decks.template_variables(decks.template_path("load").read_text())
    assert {"data", "system", "case", "strain", "tol", "force_tol", "check", "max_steps"} <= set(names)
    assert names["case"] == "exx"


def test_load_template_models_only_its_scene():
    text = decks.template_path("load").read_text()
    commands = [line for _, line in deck_lines(text)]
    joined = "\n".join(commands)
    for needed in ("dimension       2", "atom_style      bpm/sphere", "nve/bpm/sphere disc", "enforce2d"):
        assert needed in joined
    assert not any(c.startswith(("dump ", "minimize")) for c in commands)  # no dumps, no minimisation


def test_render_deck_replaces_defaults_only(tmp_path):
    text = decks.render_deck("load", strain=2.5e-4, case="gxy", check=5)
    names = decks.template_variables(text)
    assert names["strain"] == "0.00025" and names["case"] == "gxy" and names["check"] == "5"
    original = decks.template_path("load").read_text()
    assert len(text.splitlines()) == len(original.splitlines())
    with pytest.raises(InputError, match="no index variable 'strian'"):
        decks.render_deck("load", strian=1e-4)
    with pytest.raises(InputError, match="must be one word"):
        decks.render_deck("load", data="my packing.data")
    with pytest.raises(InputError, match="template 'nope' not found"):
        decks.template_path("nope")


def test_bond_coeff_line_is_elastic_bpm_rotational():
    line = decks.bond_coeff_line(3, BondStiffness(2e9, 5e8, 1.5))
    words = line.split()
    assert words[:2] == ["bond_coeff", "3"] and len(words) == 14
    kr, ks, kt, kb, fcr, fcs, tct, tcb, *damp = map(float, words[2:])
    assert (kr, ks, kt, kb) == (2e9, 5e8, 0.0, 1.5)
    # critical values = Kr x 1 m: max(Fcr/Kr) sizes LAMMPS's ghost cutoff, so it must be ~1
    assert fcr / kr == fcs / kr == tct / kr == tcb / kr == 1.0
    assert damp == [0.0, 0.0, 0.0, 0.0]


def _settings(**kw):
    base = dict(
        bond_types=[BondStiffness(1e9, 2e8), BondStiffness(2e9, 4e8), BondStiffness(4e9, 8e8)],
        bond_labels=["a-a", "a-b", "b-b"],
        masses=[1.0, 2.0],
        gamma_t=[0.1, 0.2],
        gamma_r=[1e-9, 2e-9],
        timestep=0.5,
        pair_cutoff=1e-3,
        skin=1e-5,
        kl_mean=1.0,
        e_scale=2.0,
        r_mean=3.0,
        atom_labels=["a", "b"],
    )
    base.update(kw)
    return decks.SystemSettings(**base)


def test_render_system_writes_types_masses_damping():
    text = decks.render_system(_settings())
    assert "pair_style      zero 0.001" in text
    assert text.count("bond_coeff ") == 3 and "# a-b" in text
    assert "set             type 2 mass 2.0" in text
    assert 'variable        damp_t string "scale 1 0.1 scale 2 0.2"' in text
    assert "variable        gam_t atom (type==1)*0.1+(type==2)*0.2" in text
    granular = decks.render_system(_settings(contacts=True))
    assert "pair_style      granular" in granular and granular.count("pair_coeff      ") == 3
    with pytest.raises(ValueError, match="different lengths"):
        decks.render_system(_settings(gamma_r=[1.0]))


# -- standalone -----------------------------------------------------------------------------------


@pytest.mark.lammps
def test_run_folder_deck_runs_standalone_with_lmp_and_matches_the_driver(tmp_path):
    """The folder the toolkit writes reproduces its result with the wheel's ``lmp`` alone.

    The driver runs all six relaxations in one LAMMPS instance, restoring the reference before
    each; gxy +e is the fifth. A fresh ``lmp`` run of that case alone must give the same stress:
    step for step with the driver's plain damped relaxation (``coarse=0``), and within the stop
    tolerance of the driver's default, coarse-corrected relaxation.
    """
    from dataclasses import replace

    lattice = triangular_lattice(8, 8)
    rng = np.random.default_rng(7)  # a jiggled lattice: non-affine relaxation, bonds not all alike
    packing = replace(
        lattice,
        x=lattice.x + rng.uniform(-2e-5, 2e-5, lattice.n),
        y=lattice.y + rng.uniform(-2e-5, 2e-5, lattice.n),
    )
    coefficients = Coefficients.single(1e7, 3e6, 1e-3)
    dynamics = LoadProtocol(solver="dynamics")  # the driver's damped relaxations, step for step
    tensor = effective_tensor(packing, coefficients, out=tmp_path, protocol=replace(dynamics, coarse=0))
    default = effective_tensor(packing, coefficients, protocol=dynamics)
    assert {p.name for p in tmp_path.iterdir()} >= {
        "load.lmp",
        "relax.lmp",
        "relax_start.lmp",
        "relax_stage.lmp",
        "system.lmp",
        "packing.data",
        "run_lmp.sh",
    }
    run = next(r for r in tensor.runs if r.case == "gxy" and r.strain > 0)
    lmp = Path(sys.executable).parent / "lmp"
    out = subprocess.run(
        [str(lmp), "-in", "load.lmp", "-var", "case", "gxy", "-var", "strain", "1e-4", "-log", "none"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    line = next(x for x in out.stdout.splitlines() if "stress (Pa per unit thickness" in x)
    words = line.split()
    stress = [float(words[words.index(k) + 1]) for k in ("xx", "yy", "xy")]
    steps = next(x for x in out.stdout.splitlines() if x.startswith("rve-toolkit load gxy"))
    assert f"steps {run.steps} converged 1" in steps
    # same state, same steps: equal but for the summation order of a differently sorted atom list
    np.testing.assert_allclose(stress, run.stress, rtol=1e-9, atol=1e-9 * abs(run.stress[2]))
    # the coarse-corrected relaxation stops on the same criterion: within 2 x tol (each side's
    # remaining change is estimated below tol) of the norm of the stress
    coarse_run = next(r for r in default.runs if r.case == "gxy" and r.strain > 0)
    scale = np.linalg.norm(stress)
    assert np.abs(np.subtract(coarse_run.stress, stress)).max() < 2 * LoadProtocol().tol * scale
    assert json.dumps(run.to_dict())  # plain values
