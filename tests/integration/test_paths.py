"""Paths with spaces, non-ASCII characters and shell metacharacters work everywhere.

LAMMPS splits a substituted ``${var}`` at spaces, does not substitute inside quotes and rewrites
non-ASCII characters of an input line, so no path may enter a LAMMPS command: the decks run in
their own folder with relative file names (:mod:`toolkit.lammps.engine`). And every command the tool
prints for the user to copy is shell-quoted. A small seeded case (the method's Fig. 2 image, 600
disks) lives in a folder like ``my run ü/ça va`` and writes to another one.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import FIG2_CASE, make_fig2_case

from toolkit.errors import InputError
from toolkit.lammps import decks, engine

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
CASE = FIG2_CASE.replace('name = "resume"', 'name = "paths"')
#: folder names a new user may well have: spaces, accents, a quote, a dollar, a non-Latin script
HOSTILE = ("my run ü", "ça va", "it's $HOME", "данные")


def make_case(folder: Path) -> Path:
    return make_fig2_case(folder, CASE)


def rel(a, b) -> float:
    return float(np.linalg.norm(np.subtract(a, b)) / np.linalg.norm(b))


def message(err: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith("rve-toolkit")]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One packing and calibration cache for the module, itself in a hostile folder."""
    folder = tmp_path_factory.mktemp("paths") / "cache ü é"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RVE_TOOLKIT_CACHE", str(folder))
        yield folder


@pytest.fixture(scope="module")
def packed(cache, tmp_path_factory):
    """``pack`` and ``calibrate`` of the case, both in a hostile folder: (case file, output folder).

    The calibration's temporary run folders (``tempfile``) are in a hostile folder too.
    """
    import tempfile

    from toolkit.cli import main

    base = tmp_path_factory.mktemp("packed")
    case_file = make_case(base / HOSTILE[0] / HOSTILE[1])
    out = base / HOSTILE[2] / HOSTILE[3]
    tmp = base / "tmp ü" / HOSTILE[2]
    tmp.mkdir(parents=True)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tempfile, "tempdir", str(tmp))
        assert main(["pack", str(case_file), "--out", str(out)]) == 0
        assert main(["calibrate", str(case_file), "--out", str(out)]) == 0
    assert not list(tmp.iterdir())  # the temporary run folders were used and removed
    return case_file, out


# -- pure parts ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "problem"),
    [
        ("packing.data", None),
        ("1e-4*v_nonesuch", None),
        ("/my run/packing.data", "white space"),
        ("/data/ü.data", "non-ASCII"),
        ("tab\there", "white space"),
        ('say"hi', "'\"'"),
        ("a#b", "'#'"),
        ("", "empty"),
    ],
)
def test_word_problem_names_what_lammps_would_split_or_rewrite(value, problem):
    found = engine.word_problem(value)
    assert (found is None) if problem is None else (problem in found)


def test_deck_lines_join_a_continuation_after_a_comment_as_lammps_does():
    # LAMMPS joins a line ending in '&' before it strips the comment: the next line is swallowed
    text = "print one # note &\nprint two\nprint three &\n  four\n"
    assert engine.deck_lines(text) == [(1, "print one"), (3, "print three four")]


def test_phase_names_cannot_change_the_system_file():
    """A newline or a trailing '&' in a phase name must not add or swallow a command of system.lmp."""
    from toolkit.calibration.coefficients import BondStiffness

    def system(labels):
        k = BondStiffness(1e7, 3e6, 1e-2)
        settings = decks.SystemSettings(
            bond_types=[k, k, k],
            bond_labels=[f"{labels[0]}-{labels[0]}", f"{labels[0]}-{labels[1]}", f"{labels[1]}-{labels[1]}"],
            masses=[1.0, 2.0],
            gamma_t=[0.1, 0.2],
            gamma_r=[0.01, 0.02],
            timestep=1e-3,
            pair_cutoff=1e-3,
            skin=1e-4,
            kl_mean=1.0,
            e_scale=1.0,
            r_mean=1e-4,
            atom_labels=labels,
        )
        return engine.deck_lines(decks.render_system(settings))

    hostile = system(["clay&", "quartz\nshell touch pwned ü"])
    plain = system(["clay", "quartz"])
    assert [line for _, line in hostile] == [line for _, line in plain]
    assert all(line.isascii() for _, line in hostile)


def test_render_deck_refuses_a_default_lammps_would_split():
    with pytest.raises(InputError, match=r"variable data='my run/packing.data' must be one word"):
        decks.render_deck("load", data="my run/packing.data")
    with pytest.raises(InputError, match="non-ASCII"):
        decks.render_deck("load", dump="relaxed ü.dump".replace(" ", "_"))


# -- the engine ----------------------------------------------------------------------------------


@pytest.mark.lammps
def test_run_deck_reads_its_files_from_its_own_hostile_folder_and_restores_the_cwd(tmp_path):
    folder = tmp_path / HOSTILE[0] / HOSTILE[2]
    folder.mkdir(parents=True)
    (folder / "inc.lmp").write_text("variable seen equal 42\n")
    (folder / "deck.lmp").write_text("variable file index inc.lmp\ninclude ${file}\n")
    (folder / "bad.lmp").write_text("include inc.lmp\nnonesuch_command\n")
    here = os.getcwd()
    with engine.Engine() as lmp:
        lmp.run_deck(folder / "deck.lmp")
        assert lmp.lmp.extract_variable("seen") == 42
        assert os.getcwd() == here
        with pytest.raises(engine.EngineError, match=r"bad\.lmp:2"):
            lmp.run_deck(folder / "bad.lmp")
        assert os.getcwd() == here  # also after a LAMMPS error
        with pytest.raises(InputError, match=r"deck\.lmp: -var file='/x y/inc\.lmp' must be one word"):
            lmp.run_deck(folder / "deck.lmp", variables={"file": "/x y/inc.lmp"})


@pytest.mark.lammps
def test_lammps_cannot_take_such_a_path_through_a_command(tmp_path):
    """Why no path enters a command (toolkit.lammps.engine notes), pinned on the wheel: a quoted ``${data}``
    is not substituted, and a quoted literal path with a non-ASCII character is rewritten."""
    folder = tmp_path / "ü"
    folder.mkdir()
    (folder / "inc.lmp").write_text("variable seen equal 1\n")
    with engine.Engine() as lmp:
        lmp.command("variable data index packing.data")
        with pytest.raises(engine.EngineError, match=r"Cannot open file \$\{data\}"):
            lmp.command('read_data "${data}"')
        with pytest.raises(engine.EngineError):
            lmp.command(f'include "{folder / "inc.lmp"}"')
        assert "seen" not in set(lmp.lmp.available_ids("variable"))


@pytest.mark.lammps
def test_lammps_joins_a_commented_continuation_like_deck_lines(tmp_path):
    """The fact deck_lines follows, measured on LAMMPS itself (its own include of a file)."""
    (tmp_path / "c.lmp").write_text("variable a equal 1 # note &\nvariable b equal 2\nvariable c equal 3\n")
    with engine.Engine() as lmp:
        lmp.command(f"include {tmp_path / 'c.lmp'}")
        defined = set(lmp.lmp.available_ids("variable"))
    assert {"a", "c"} <= defined and "b" not in defined
    assert [line for _, line in engine.deck_lines((tmp_path / "c.lmp").read_text())] == [
        "variable a equal 1",
        "variable c equal 3",
    ]


@pytest.mark.lammps
def test_a_run_folder_in_a_hostile_path_gives_the_exact_lattice_tensor(tmp_path):
    """write_run_folder + Engine from ``.../my run ü/it's $HOME``: the analytic lattice tensor (1e-4)."""
    from toolkit.calibration.coefficients import Coefficients
    from toolkit.dem.tensor import effective_tensor
    from toolkit.packing.lattice import lattice_stiffness, triangular_lattice

    out = tmp_path / HOSTILE[0] / HOSTILE[2]
    t = effective_tensor(triangular_lattice(8, 8), Coefficients.single(1e7, 3e6, 0.0), out=out)
    assert rel(t.C, lattice_stiffness(1e7, 3e6)) < 1e-4  # the tolerance of tests/unit/dem/test_loading.py
    assert {"load.lmp", "packing.data", "system.lmp", "run_lmp.sh"} <= {p.name for p in out.iterdir()}
    assert t.meta["run_folder"] == str(out)


# -- the CLI -------------------------------------------------------------------------------------


@pytest.mark.lammps
def test_pack_and_calibrate_write_into_a_hostile_folder(packed):
    _, out = packed
    written = {p.name for p in out.iterdir()}
    assert {"packing.h5", "packing.data", "packing.png", "coefficients.toml"} <= written


@pytest.mark.lammps
def test_load_in_a_hostile_folder_and_its_decks_rerun_there(packed, tmp_path, cli):
    """``load --out`` a hostile folder; then the decks it wrote rerun from there, through
    toolkit.lammps.engine.Engine and through the ``lmp`` command line ``run_lmp.sh`` recorded, and give the
    load's own stress for exx at +e.

    Tolerance 3e-3: each relaxation stops when the estimated remaining relative change of the
    stress is below tol = 3e-4 (the driver's with coarse corrections, the reruns plain damped), so
    two of them differ by a few 1e-4; 3e-3 is 10x that and still far below a wrong packing,
    coefficient or strain (percent-level changes or more).
    """
    from toolkit.dem.protocol import LoadProtocol
    from toolkit.dem.tensor import run_case
    from toolkit.lammps.engine import Engine

    _, packing_dir = packed
    out = tmp_path / HOSTILE[3] / HOSTILE[0]
    code, _, err = cli(
        "load", packing_dir / "packing.h5", "--coefficients", packing_dir / "coefficients.toml", "--out", out
    )
    assert code == 0, err
    d = json.loads((out / "results.json").read_text())
    stress = next(r["stress"] for r in d["runs"] if r["case"] == "exx" and r["strain"] > 0)

    with Engine() as lmp:
        rerun = run_case(lmp, out, "exx", 1e-4, LoadProtocol())
    assert rel(rerun.stress, stress) < 3e-3

    first = next(line for line in (out / "run_lmp.sh").read_text().splitlines() if line.startswith("lmp "))
    argv = shlex.split(first)
    assert argv[:5] == ["lmp", "-in", "load.lmp", "-var", "case"] and "exx" in argv
    log = out / argv[argv.index("-log") + 1]
    proc = subprocess.run(
        [str(BIN / "lmp"), "-nocite", "-screen", "none", *argv[1:]], cwd=out, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    num = r"([-+]?[0-9.]+e[-+][0-9]+)"
    m = re.search(rf"tension positive\) xx {num} yy {num} xy {num}", log.read_text())
    assert m, log.read_text()[-2000:]
    assert rel([float(v) for v in m.groups()], stress) < 3e-3


@pytest.mark.lammps
def test_run_in_hostile_folders_and_the_printed_commands_split_back_to_the_paths(
    packed, tmp_path, cli, monkeypatch
):
    """``run --out`` a hostile folder succeeds; the commands it prints give back the exact paths."""
    import toolkit.dem.relax as relax
    import toolkit.dem.static_load as static_load

    case_file, _ = packed
    run_dir = tmp_path / HOSTILE[1] / HOSTILE[2]
    code, out, err = cli("run", case_file, "--out", run_dir)
    assert code == 0, err
    assert {"results.json", "results.h5", "report.md", "packing.png"} <= {p.name for p in run_dir.iterdir()}
    assert (run_dir / "lammps" / "packing.data").exists()
    assert f"results in {run_dir}" in out

    # --out holding that run: the hint's --resume argument splits back to the folder
    code, _, err = cli("run", case_file, "--out", run_dir)
    assert code == 2
    hint = re.search(r"use --resume (.*), another --out, or --overwrite$", message(err))
    assert hint and shlex.split(hint[1]) == [str(run_dir)]

    # an interrupted run: the continue-with command, split as a shell would, is the exact command
    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(relax, "relax_case", interrupt)
    monkeypatch.setattr(static_load, "verify_case", interrupt)  # the static path's load case (default)
    again_dir = tmp_path / HOSTILE[3] / HOSTILE[2]
    code, _, err = cli("run", case_file, "--out", again_dir)
    assert code == 130
    again = err.strip().splitlines()[-1].split("continue with: ", 1)[1]
    assert shlex.split(again) == ["rve-toolkit", "run", str(case_file), "--resume", str(again_dir)]
