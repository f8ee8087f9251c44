"""rve-toolkit study: speed against error over packing sizes, tolerances and seeds (issue 7).

One small seeded study (a 40 x 40 quartz image with a calcite inclusion; 300 and 800 disks, two
seeds) runs once through the CLI for the whole module; the other tests read its files or reuse
its cached packings and calibration tables.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import sys

import numpy as np
import pytest
from PIL import Image

from toolkit.cli import main
from toolkit.inputs.case import load_case

PARTICLES = (300, 800)
SEEDS = 2


def _main(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def _write_case(folder, name="case.toml"):
    labels = np.full((40, 40), 255, np.uint8)
    yy, xx = np.mgrid[:40, :40]
    labels[(xx - 22) ** 2 + (yy - 17) ** 2 < 11**2] = 128  # off-centre inclusion, ~24 % calcite
    Image.fromarray(labels).save(folder / "img.png")
    path = folder / name
    path.write_text(
        'name = "quartz-calcite"\n[sample]\nsize = [0.001, 0.001]\n[image]\npath = "img.png"\n'
        "[packing]\nseed = 5\n"
        '[phases.quartz]\nmineral = "quartz"\nvalue = 255\n'
        '[phases.calcite]\nmineral = "calcite"\nvalue = 128\n'
    )
    return path


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The CLI study with --json: (exit code, stdout, stderr, out folder, case path, cache)."""
    folder = tmp_path_factory.mktemp("study")
    cache = tmp_path_factory.mktemp("cache")
    case = _write_case(folder)
    out = folder / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RVE_TOOLKIT_CACHE", str(cache))
        code, stdout, stderr = _main(
            "study",
            case,
            "--particles",
            ",".join(map(str, PARTICLES)),
            "--seeds",
            SEEDS,
            "--out",
            out,
            "--json",
        )
    assert code == 0, stderr
    return code, stdout, stderr, out, case, cache


@pytest.fixture(scope="module")
def data(study):
    return json.loads((study[3] / "study.json").read_text())


def _csv(path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.lammps
def test_json_flag_prints_study_json_alone_and_progress_goes_to_stderr(study, data):
    _, stdout, stderr, *_ = study
    assert json.loads(stdout) == data  # nothing but the JSON on stdout
    assert "[study]" in stderr and "run 4/4" in stderr


@pytest.mark.lammps
def test_files_exist_and_hold_the_whole_grid(study, data):
    out, case = study[3], study[4]
    assert sorted(p.name for p in out.iterdir()) == ["study.csv", "study.json", "study.png", "study_runs.csv"]
    with Image.open(out / "study.png") as png:
        assert png.format == "PNG" and png.width >= 400
    assert data["grid"] == {"particles": list(PARTICLES), "tolerances": [3e-4], "seeds": [5, 6]}
    assert data["case_text"] == case.read_text() and data["versions"]["lammps"].startswith("2025.7.22")
    assert data["sizing"] == "uniform"  # the case's [packing] sizing (default)
    assert [(s["particles"], s["seeds"]) for s in data["settings"]] == [(n, [5, 6]) for n in PARTICLES]
    assert [(r["particles"], r["seed"]) for r in data["runs"]] == [(n, s) for n in PARTICLES for s in (5, 6)]
    for r in data["runs"]:
        assert 0.8 * r["particles"] < r["n_realized"] <= r["n_generated"] == r["particles"]
        t = r["time"]
        assert set(t) == {"image", "packing", "calibration", "loading", "pscm", "total"}
        assert t["total"] >= t["packing"] + t["calibration"] + t["loading"] and r["time_cold"] >= t["total"]
        # the static solver (default) solved every load case; LAMMPS accepted each state as solved,
        # so no damped dynamics ran (a refused state would show its steps here)
        assert set(r["steps"]) == {"exx", "eyy", "gxy"} and max(r["steps"].values()) == 0
    # every run calibrates on its own packing (issue 17): nothing of it is cached
    assert [r["calibration_cached"] for r in data["runs"]] == [False, False, False, False]
    # the N -> infinity block (toolkit.pipeline.extrapolate; its numerics tested on synthetic data):
    # two sizes fix the order p, and the FFT reference gives the three targets
    ex = data["extrapolation"]
    assert (ex["sizes"], ex["seeds"], ex["order"]["status"]) == (list(PARTICLES), [2, 2], "assumed")
    assert set(ex["targets"]) == {"0.05", "0.03", "0.01"} and ex["e_inf"]["value"] > 0


@pytest.mark.lammps
def test_csv_agrees_with_json(study, data):
    out = study[3]
    rows = _csv(out / "study.csv")
    assert len(rows) == len(data["settings"])
    for row, s in zip(rows, data["settings"], strict=True):
        assert int(row["particles"]) == s["particles"] and float(row["tol"]) == s["tol"]
        assert float(row["time_total_s"]) == s["time"]["total"]
        assert float(row["C11_Pa"]) == s["C"][0][0] and float(row["C23_Pa"]) == s["C"][1][2]
        assert float(row["k_Pa"]) == s["k"] and float(row["mu_Pa"]) == s["mu"]
        assert float(row["spread_k_rel"]) == s["spread"]["k"]
        assert float(row["err_finest_C_rel"]) == s["error_vs_finest"]["C"]
        assert float(row["err_fft_mu_rel"]) == s["error_vs_fullfield"]["mu"]
        assert float(row["dem_vs_pscm_k_rel"]) == s["dem_vs_pscm_realized"]["k"]
    runs = _csv(out / "study_runs.csv")
    assert [(int(r["particles"]), int(r["seed"])) for r in runs] == [
        (r["particles"], r["seed"]) for r in data["runs"]
    ]
    assert [float(r["C33_Pa"]) for r in runs] == [r["C"][2][2] for r in data["runs"]]


@pytest.mark.lammps
def test_settings_are_means_over_seeds_with_their_spread(data):
    for s in data["settings"]:
        runs = [r for r in data["runs"] if r["particles"] == s["particles"]]
        Cs = np.array([r["C"] for r in runs])
        np.testing.assert_allclose(s["C"], Cs.mean(axis=0), rtol=1e-12)
        ks = np.array([r["k"] for r in runs])
        assert s["k"] == pytest.approx(ks.mean(), rel=1e-12)
        assert s["spread"]["k"] == pytest.approx(ks.std(ddof=1) / ks.mean(), rel=1e-12)
        assert s["spread"]["k"] > 0  # two packings of different seeds differ
        errors = [r["error_vs_fullfield"]["C"] for r in runs]
        assert s["spread"]["error_vs_fullfield"] == pytest.approx(np.std(errors, ddof=1), rel=1e-12)
        assert s["time"]["total"] == pytest.approx(np.mean([r["time"]["total"] for r in runs]), rel=1e-12)


@pytest.mark.lammps
def test_error_vs_finest_is_zero_for_the_finest_and_positive_for_the_others(data):
    finest = [s for s in data["settings"] if s["finest"]]
    assert len(finest) == 1 and finest[0]["particles"] == max(PARTICLES)
    assert finest[0]["error_vs_finest"] == {k: 0.0 for k in finest[0]["error_vs_finest"]}
    assert data["references"]["finest"]["C"] == finest[0]["C"]
    C_ref = np.array(finest[0]["C"])
    for s in data["settings"]:
        if not s["finest"]:
            C = np.array(s["C"])
            assert s["error_vs_finest"]["C"] > 0
            assert s["error_vs_finest"]["C"] == pytest.approx(
                np.linalg.norm(C - C_ref) / np.linalg.norm(C_ref), rel=1e-12
            )


@pytest.mark.lammps
def test_error_vs_fft_is_the_relative_norm_of_the_json_tensors(data):
    C_ff = np.array(data["references"]["fullfield"]["C"])
    k_ff = (C_ff[0, 0] + C_ff[1, 1] + 2 * C_ff[0, 1]) / 4
    mu_ff = ((C_ff[0, 0] + C_ff[1, 1] - 2 * C_ff[0, 1]) / 2 + 2 * C_ff[2, 2]) / 4
    for item in data["settings"] + data["runs"]:
        C = np.array(item["C"])
        err = item["error_vs_fullfield"]
        assert err["C"] == pytest.approx(np.linalg.norm(C - C_ff) / np.linalg.norm(C_ff), rel=1e-12)
        assert err["k"] == pytest.approx(item["k"] / k_ff - 1, rel=1e-9, abs=1e-14)
        assert err["mu"] == pytest.approx(item["mu"] / mu_ff - 1, rel=1e-9, abs=1e-14)
        assert err["C11"] == pytest.approx(C[0, 0] / C_ff[0, 0] - 1, rel=1e-9, abs=1e-14)


@pytest.mark.lammps
def test_fft_reference_is_the_full_field_stiffness_run_reports(study, data):
    from toolkit.api import fullfield_case

    ref = fullfield_case(load_case(study[4]))
    np.testing.assert_allclose(data["references"]["fullfield"]["C"], ref.C, rtol=1e-12)
    # quartz stiffer than calcite: the image's stiffness lies between the two phases'
    bulk, shear = load_case(study[4]).moduli_2d()
    assert min(bulk) < data["references"]["fullfield"]["k"] < max(bulk)


@pytest.mark.lammps
def test_dem_vs_pscm_is_relative_to_the_realized_pscm(data):
    for r in data["runs"]:
        C_p = np.array(r["pscm_realized"]["C"])
        assert r["dem_vs_pscm_realized"]["C33"] == pytest.approx(r["C"][2][2] / C_p[2, 2] - 1, rel=1e-9)
    for s in data["settings"]:
        assert s["dem_vs_pscm_realized"]["k"] == pytest.approx(s["k"] / s["pscm_realized"]["k"] - 1, rel=1e-9)


@pytest.mark.lammps
def test_one_seed_has_zero_spread_and_a_looser_tolerance_stops_earlier(study):
    from toolkit.pipeline.study import run_study

    case, cache = load_case(study[4]), study[5]
    lines = []
    res = run_study(
        case, particles=[300], seeds=1, tolerances=[3e-3, 3e-4], cache=cache, progress=lines.append
    )
    d = res.to_dict()
    assert d["grid"] == {"particles": [300], "tolerances": [3e-3, 3e-4], "seeds": [5]}
    assert all(r["packing_cached"] for r in d["runs"])  # from the module's study
    loose, tight = d["settings"]
    assert tight["finest"] and not loose["finest"]
    for s in d["settings"]:
        assert s["spread"]["C"] == s["spread"]["k"] == s["spread"]["mu"] == 0.0
        assert set(s["spread"]["entries"].values()) == {0.0}
        assert s["spread"]["error_vs_finest"] == s["spread"]["error_vs_fullfield"] == 0.0
    # the same packing relaxed the same way: the tight run only continues where the loose one stopped
    assert loose["steps"] <= tight["steps"]
    assert tight["error_vs_finest"]["C"] == 0.0 and loose["error_vs_finest"]["C"] >= 0.0
    assert any(line.startswith("[study]") for line in lines)
    assert "<- finest" in res.table()
    assert d["extrapolation"]["reason"].startswith("one packing size (300 disks)")
    assert "N -> infinity: no extrapolation" in res.table()


@pytest.mark.lammps
def test_per_size_seed_counts_run_the_first_k_seeds_of_each_size(study):
    from toolkit.pipeline.study import parse_particles, parse_seed_counts, run_study

    text = f"{PARTICLES[0]}:2,{PARTICLES[1]}:1"
    assert parse_particles(text) == list(PARTICLES[:2])
    assert parse_seed_counts(text) == {PARTICLES[0]: 2, PARTICLES[1]: 1}
    case, cache = load_case(study[4]), study[5]
    res = run_study(
        case, particles=PARTICLES[:2], seed_counts=parse_seed_counts(text), cache=cache, progress=None
    )
    d = res.to_dict()
    assert [(r["particles"], r["seed"]) for r in d["runs"]] == [
        (PARTICLES[0], 5),
        (PARTICLES[0], 6),
        (PARTICLES[1], 5),
    ]
    assert [s["seeds"] for s in d["settings"]] == [[5, 6], [5]]
    assert d["extrapolation"]["seeds"] == [2, 1]


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--particles", "40", "--particles=40 must be an integer in [50, 2147483647]"),
        ("--particles", "300,abc", "--particles=300,abc: 'abc' is not an integer"),
        ("--particles", "300.5", "'300.5' is not an integer"),
        ("--particles", "300,", "--particles='300,'"),
        ("--particles", ",", "--particles=','"),
        ("--tolerance", "0", "--tolerance=0.0 must be a finite number in [1e-10, 0.1]"),
        ("--tolerance", "1e-3,-1e-4", "--tolerance=-0.0001 must be a finite number in [1e-10, 0.1]"),
        ("--tolerance", "tight", "--tolerance=tight: 'tight' is not a number"),
        ("--particles", "300:0", "--particles=300:0: 300:0 must have a seed count in [1, 1000]"),
        ("--particles", "300:two", "--particles=300:two: 'two' (after 300:) is not an integer count"),
        ("--seeds", "0", "--seeds=0: must be an integer count of seeds in [1, 1000]"),
        ("--seeds", "two", "--seeds=two"),
    ],
)
def test_bad_option_exits_2_with_one_line_and_writes_nothing(tmp_path, option, value, message):
    case = _write_case(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    code, out, err = _main("study", case, option, value, "--out", tmp_path / "o")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and message in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_empty_particles_option_exits_2(tmp_path):
    case = _write_case(tmp_path)
    code, out, err = _main("study", case, "--particles", "")
    assert code == 2 and out == "" and err.count("\n") == 1 and "--particles" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["case.toml", "img.png"]


def test_case_without_image_exits_2_and_writes_nothing(tmp_path):
    case = tmp_path / "c.toml"
    case.write_text('[phases.a]\nmineral = "quartz"\nfraction = 1.0\n')
    code, out, err = _main("study", case, "--particles", "300")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "needs an [image]" in err and "c.toml" in err
    assert [p.name for p in tmp_path.iterdir()] == ["c.toml"]


@pytest.mark.lammps
def test_previous_study_in_out_needs_overwrite(study):
    out, case = study[3], study[4]
    stamp = (out / "study.json").stat().st_mtime_ns
    code, stdout, err = _main("study", case, "--particles", "300", "--out", out)
    assert code == 2 and stdout == "" and "--overwrite" in err and err.count("\n") == 1
    assert (out / "study.json").stat().st_mtime_ns == stamp


@pytest.mark.lammps
def test_without_out_each_study_gets_a_new_folder_beside_the_runs(study):
    case, cache = study[4], study[5]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RVE_TOOLKIT_CACHE", str(cache))
        first = _main("study", case, "--particles", "300")
        second = _main("study", case, "--particles", "300")
    assert first[0] == second[0] == 0, first[2] + second[2]
    results = load_case(case).output_dir
    assert sorted(p.name for p in results.iterdir()) == ["study-001", "study-002"]
    assert (
        f"study in {results / 'study-001'}" in first[1] and f"study in {results / 'study-002'}" in second[1]
    )
    # the table: one line per setting, the finest marked, the FFT reference named
    assert "<- finest" in first[1] and "FFT reference of the image" in first[1]
    a = json.loads((results / "study-001" / "study.json").read_text())
    b = json.loads((results / "study-002" / "study.json").read_text())
    assert a["settings"][0]["C"] == b["settings"][0]["C"]  # same seed, cached packing: same tensor


@pytest.mark.lammps
@pytest.mark.mpi
def test_under_mpirun_two_ranks_print_and_write_once(study, cli_subprocess, tmp_path, monkeypatch):
    case = study[4]
    monkeypatch.setenv("RVE_TOOLKIT_CACHE", str(study[5]))  # the child inherits it
    out = tmp_path / "mpi"
    res = cli_subprocess("study", case, "--particles", "300", "--out", out, "--json", ranks=2, timeout=240)
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)  # one JSON document: rank 1 printed nothing
    assert d["ranks"] == 2 and d == json.loads((out / "study.json").read_text())
    assert res.stderr.count("run 1/1 done") == 1
    assert sorted(p.name for p in out.iterdir()) == ["study.csv", "study.json", "study.png", "study_runs.csv"]


@pytest.mark.lammps
def test_without_matplotlib_the_png_is_skipped_with_one_warning(study, tmp_path, monkeypatch):
    case, cache = study[4], study[5]
    monkeypatch.setenv("RVE_TOOLKIT_CACHE", str(cache))
    monkeypatch.setitem(sys.modules, "matplotlib.backends.backend_agg", None)  # import fails
    code, out, err = _main("study", case, "--particles", "300", "--out", tmp_path / "o")
    assert code == 0, err
    assert [line for line in err.splitlines() if "warning" in line] == [
        "rve-toolkit: warning: matplotlib not installed: study.png skipped (pip install 'rve-toolkit[plot]')"
    ]
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["study.csv", "study.json", "study_runs.csv"]


@pytest.mark.lammps
def test_sizing_option_makes_every_run_adaptive_and_is_recorded(tmp_path, monkeypatch):
    """``--sizing adaptive``: study.json says so, and each run's packing was adaptive (the cache
    holds one adaptive packing per run: its meta names the mode)."""
    from toolkit.packing.store import load_packing

    case = _write_case(tmp_path)
    cache = tmp_path / "cache"
    monkeypatch.setenv("RVE_TOOLKIT_CACHE", str(cache))
    code, stdout, stderr = _main(
        "study", case, "--particles", "300", "--sizing", "adaptive", "--out", tmp_path / "out", "--json"
    )
    assert code == 0, stderr
    assert json.loads(stdout)["sizing"] == "adaptive"
    stored = sorted(cache.glob("packing-*.h5"))
    assert stored and all(load_packing(p).meta["sizing"]["mode"] == "adaptive" for p in stored)
