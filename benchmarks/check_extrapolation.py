"""Does a single run at another packing size land where a study's N -> infinity fit says it should?

Re-fits the convergence curves ``C_ij(N) = Cinf_ij + a_ij h^p`` from a ``study.json``'s own
settings and runs (:mod:`toolkit.pipeline.extrapolate`; the stored ``"extrapolation"`` block is not
trusted), then for each ``results.json`` of an ``rve-toolkit run`` (e.g. at 10^6 disks) prints per
entry the measured C_ij (``"dem"`` -> ``"C"``, Pa), the predicted C_ij(N) +- sigma_total and the
difference in sigmas, with ``sigma_total^2 = sigma_fit(N)^2 + scatter(N)^2`` (the fitted curve's
delta-method 1-sigma at N plus the seed scatter of one run at N, ``s_ij sqrt(N_ref / N)``).

Criterion: every entry of every results file within 3 sigma_total (|measured - predicted| <=
3 sigma_total; :data:`SIGMAS` says why not 2); exit status 0 when it holds, 1 when not, 2 on bad
input. The pulls' counts within 1 and 2 sigma and their root mean square are printed beside it.

The packing size a run requested is results.json's ``n_generated`` (``n_particles`` is the disks
kept after tagging); results written before it existed give it through the ``results.h5`` beside
them (``checkpoint`` attribute ``identity``: the run's particles, seed and load protocol), or
``--particles``. Run::

    python benchmarks/check_extrapolation.py case_results/study-001/study.json \\
        case_results/run-004/results.json
    python benchmarks/check_extrapolation.py study.json a/results.json b/results.json \\
        --particles 256000,1000000
    python benchmarks/check_extrapolation.py study.json --fit-max 64000   # the study's 256k runs held out

Compare runs of the same case and load tolerance as the study's fit (a different tolerance is
flagged). ``bench_million.py``'s lattice is another microstructure (6 bonds per disk): not comparable.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from toolkit.pipeline import extrapolate as ex

#: the criterion: every entry within this many sigma_total. Not 2: on synthetic studies that follow
#: the model exactly (3 sizes x 3 seeds fitted, the next size held out, 60 draws), 6 % of the entries
#: fall beyond 2 sigma and 1.1 % beyond 3 (the extrapolation's tails are a little heavier than
#: Gaussian), so all 6 entries of a run are within 2 sigma only 72 % of the time, within 3 sigma 94 %;
#: the root mean square of the pulls was 1.04 (a calibrated sigma gives 1), which is printed too.
SIGMAS = 3.0


def run_identity(results: Path) -> dict | None:
    """The run's identity (particles, seed, protocol, ...) from the results.h5 beside ``results``, or None."""
    h5_path = results.with_name("results.h5")
    if not h5_path.is_file():
        return None
    import h5py

    with h5py.File(h5_path, "r") as h5:
        if "checkpoint" not in h5 or "identity" not in h5["checkpoint"].attrs:
            return None
        return json.loads(h5["checkpoint"].attrs["identity"])


def _gpa(x) -> str:
    return f"{'n/a':>9}" if x is None else f"{x / 1e9:9.4f}"


def held_out(study: dict, fit_max: int) -> list[tuple[str, dict, int, dict]]:
    """The study's own runs above ``fit_max`` disks (tightest tolerance), as results to check."""
    tol, _ = ex.size_data(study["settings"], study["runs"])
    out = []
    for r in study["runs"]:
        if r["particles"] > fit_max and math.isclose(r["tol"], tol, rel_tol=1e-9):
            res = {"case": study.get("case"), "n_particles": r["n_realized"], "dem": {"C": r["C"]}}
            ident = {"seed": r["seed"], "protocol": {"tol": r["tol"]}}
            out.append(("study run (held out of the fit)", res, int(r["particles"]), ident))
    return out


def check(
    study: dict,
    runs: list[tuple[str, dict, int, dict | None]],
    *,
    weights: str = ex.STUDY_WEIGHTS,
    fit_max: int | None = None,
):
    """Lines to print and whether every entry is within :data:`SIGMAS` sigma_total (None: no sigma).

    ``runs``: (name, results.json dictionary, requested particles, identity or None) per results file.
    ``fit_max``: fit only the study's sizes up to this many disks (the others can then be checked).
    """
    tol, sizes = ex.size_data(study["settings"], study["runs"])
    if fit_max is not None:
        sizes = [s for s in sizes if s["particles"] <= fit_max]
    fit, reason = ex.fit_convergence(
        [s["particles"] for s in sizes], [s["C_runs"] for s in sizes], weights=weights
    )
    if fit is None:
        return [f"no extrapolation from this study: {reason}"], None
    sigma_p = fit.sigma_p()
    p = f"{fit.p:.3f}" + (f" +- {sigma_p:.3f}" if sigma_p is not None else "")
    lines = [
        f"re-fitted {ex.MODEL}",
        f"  to {', '.join(str(int(n)) for n in fit.particles)} disks at tol {tol:.2g} "
        f"(seeds {fit.seeds.tolist()}; N_ref {int(fit.n_ref)}); p = {p} ({fit.order}); weights: {fit.noise}",
        f"  uncertainty: {fit.uncertainty}",
    ]
    verdicts, pulls = [], []
    for name, res, n, ident in runs:
        C = np.asarray(res["dem"]["C"], float)
        pred, sig_fit, scatter = fit.predict_parts(n)
        _, total = fit.predict(n)
        where = (
            f"{name}: {n} disks requested ({res.get('n_particles', '?')} kept), {n / fit.n_ref:.3g} x N_ref"
        )
        if ident is not None:
            where += f", seed {ident.get('seed')}"
            run_tol = ident.get("protocol", {}).get("tol")
            if run_tol is not None and not math.isclose(run_tol, tol, rel_tol=1e-9):
                where += f"; WARNING: tol {run_tol:.2g}, the fit's is {tol:.2g}"
        if res.get("case") != study.get("case"):
            where += f"; WARNING: case {res.get('case')!r}, the study's is {study.get('case')!r}"
        lines += [
            "",
            where,
            f"  {'entry':<6}{'measured':>9} {'predicted':>9} {'+-total':>9} {'+-fit':>9} {'+-scatter':>9}"
            f"  {'diff/sigma':>10}   (GPa)",
        ]
        for entry, i, j in ex.ENTRIES:
            s = None if total is None else float(total[i, j])
            d = (C[i, j] - pred[i, j]) / s if s else None
            verdicts.append(None if d is None else abs(d) <= SIGMAS)
            if d is not None:
                pulls.append(d)
            lines.append(
                f"  {entry:<6}{_gpa(C[i, j])} {_gpa(pred[i, j])} {_gpa(s)} "
                f"{_gpa(None if sig_fit is None else sig_fit[i, j])} "
                f"{_gpa(None if scatter is None else scatter[i, j])}  "
                + (f"{d:+10.2f}" if d is not None else f"{'n/a':>10}")
            )
    ok = None if any(v is None for v in verdicts) else all(verdicts)
    if pulls:
        a = np.abs(np.array(pulls))
        lines += [
            "",
            f"pulls |measured - predicted| / sigma_total: within 1 sigma {int((a <= 1).sum())} of {a.size}, "
            f"within 2 sigma {int((a <= 2).sum())}, largest {a.max():.2f}, root mean square "
            f"{math.sqrt(float(np.mean(a**2))):.2f} (1 for a calibrated sigma)",
        ]
    lines += [
        "",
        f"criterion: |measured - predicted| <= {SIGMAS:g} sigma_total for each entry, "
        "sigma_total^2 = sigma_fit(N)^2 + scatter(N)^2",
        f"all {len(verdicts)} entries of {len(runs)} results file(s) within {SIGMAS:g} sigma: "
        + {True: "yes", False: "no", None: "cannot say (no sigma for some entries)"}[ok],
    ]
    return lines, ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", type=Path, help="study.json of rve-toolkit study")
    parser.add_argument("results", type=Path, nargs="*", help="results.json of rve-toolkit run")
    parser.add_argument(
        "--fit-max",
        type=int,
        help="fit only the study's sizes up to this N, and check its runs above it too (held out)",
    )
    parser.add_argument(
        "--particles",
        help="requested packing size of each results file, comma-separated "
        "(default: results.json's n_generated, else results.h5)",
    )
    parser.add_argument(
        "--weights", choices=("seeds", "scatter model"), default=ex.STUDY_WEIGHTS, help="weights of the fit"
    )
    args = parser.parse_args(argv)
    study = json.loads(args.study.read_text())
    given = None
    if args.particles is not None:
        try:
            given = [int(s) for s in args.particles.split(",")]
        except ValueError:
            print(
                f"--particles={args.particles}: give integer packing sizes, comma-separated", file=sys.stderr
            )
            return 2
        if len(given) != len(args.results):
            print(f"--particles: {len(given)} sizes for {len(args.results)} results files", file=sys.stderr)
            return 2
    runs = []
    for k, path in enumerate(args.results):
        ident = run_identity(path)
        res = json.loads(path.read_text())
        n = given[k] if given is not None else res.get("n_generated", (ident or {}).get("particles"))
        if n is None:
            print(
                f"{path}: no n_generated and no results.h5 with the run's identity; give --particles",
                file=sys.stderr,
            )
            return 2
        runs.append((str(path), res, int(n), ident))
    if args.fit_max is not None:
        runs += held_out(study, args.fit_max)
    if not runs:
        print(
            "nothing to check: give results.json files, or --fit-max below the study's largest size",
            file=sys.stderr,
        )
        return 2
    lines, ok = check(study, runs, weights=args.weights, fit_max=args.fit_max)
    print("\n".join(lines))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
