"""Calibration on the run's own packing: cost, and each phase's realized error checked independently.

Calibrates a case's phases on a packing (:func:`toolkit.calibration.fit.calibrate_packing`), then
solves the single-phase network of every phase and every interface afresh at its calibrated
coefficients (:func:`toolkit.dem.operator.static_tensor`) and prints target, realized and error.
With ``--table FILE`` (a calibration table the toolkit cached before issue 17: HDF5 datasets
``ks``, ``k_over_kr``, ``mu_over_kr``) it also maps the phases through that table the way the
former code did (PCHIP in log ks, Kr from k) and solves what those coefficients really give on
this packing, and compares the ks each method predicts before any solve of a phase.

    python benchmarks/verify_calibration.py examples/oil_shale/case.toml PACKING.h5
    python benchmarks/verify_calibration.py CASE.toml PACKING.h5 --table ~/.cache/rve-toolkit/calibration-X.h5
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np

from toolkit import elastic
from toolkit.calibration.coefficients import BondStiffness, Coefficients
from toolkit.calibration.fit import KB_RATIO, KS_GRID, ReachabilityWarning, calibrate_packing
from toolkit.calibration.response import ResponseCurve
from toolkit.dem.operator import assemble, static_tensor
from toolkit.inputs.case import load_case
from toolkit.mpi.ranks import say
from toolkit.packing.store import load_packing
from toolkit.tagging import largest_cluster


def solved(packing, bond: BondStiffness) -> tuple[float, float]:
    """(k, mu) of the packing's single-phase network with ``bond``, assembled and solved afresh."""
    names = list(packing.phase_names) or ["solid"]
    C = static_tensor(assemble(packing, Coefficients({n: bond for n in names})))
    k, mu = elastic.isotropic_projection(C)
    return float(k), float(mu)


def table_bonds(path, targets: dict, r_mean: float) -> dict:
    """The former table path: PCHIP in log ks of log(k/Kr), log(mu/Kr); nu2D fixes ks, then Kr = k / k1."""
    import h5py
    from scipy.interpolate import PchipInterpolator
    from scipy.optimize import brentq

    with h5py.File(path, "r") as h5:
        ks, k1, m1 = (np.asarray(h5[n][()], float) for n in ("ks", "k_over_kr", "mu_over_kr"))
        measured_seconds = float(h5.attrs.get("seconds", math.nan))
    s = np.log(ks)
    lk, lm = PchipInterpolator(s, np.log(k1)), PchipInterpolator(s, np.log(m1))
    nu_grid = (k1 - m1) / (k1 + m1)
    out = {}
    for name, (k, mu) in targets.items():
        nu = (k - mu) / (k + mu)
        if nu > nu_grid.max() or nu < nu_grid.min():
            x = s[np.argmax(nu_grid)] if nu > nu_grid.max() else s[np.argmin(nu_grid)]
            kr = math.sqrt(k / math.exp(lk(x)) * mu / math.exp(lm(x)))
        else:
            x = brentq(lambda y, t=nu: math.tanh(0.5 * float(lk(y) - lm(y))) - t, s[0], s[-1], xtol=1e-14)
            kr = k / math.exp(lk(x))
        out[name] = (math.exp(x), BondStiffness(kr, math.exp(x) * kr, KB_RATIO * kr * r_mean**2))
    return out, measured_seconds


def row(name, target, realized, extra="") -> str:
    (tk, tm), (rk, rm) = target, realized
    return (
        f"{name:<20} {tk / 1e9:9.3f} {rk / 1e9:9.3f} {100 * (rk / tk - 1):+7.3f}% "
        f"{tm / 1e9:9.3f} {rm / 1e9:9.3f} {100 * (rm / tm - 1):+7.3f}% {extra}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case")
    ap.add_argument("packing")
    ap.add_argument("--table", help="a cached calibration table of the former code, to compare")
    args = ap.parse_args()
    case = load_case(args.case)
    packing = load_packing(args.packing)
    packing = packing.subset(largest_cluster(packing))  # what the calibration measures
    bulk, shear = case.moduli_2d()
    voids = [p.name for p in case.phases if p.void]
    say(
        f"{args.packing}: {packing.n} disks, {packing.n_bonds} bonds, phases {', '.join(packing.phase_names)}"
    )

    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always", ReachabilityWarning)
        cal = calibrate_packing(packing, case.phase_names, bulk, shear, plane=case.plane, voids=voids)
    seconds = time.perf_counter() - t0
    cost = sum(p.seconds for p in cal.curve.points)
    say(
        f"\ncalibration on this packing: {seconds:.2f} s, {cal.solves} factorisations "
        f"(each: assembly + splu + 3 solves, {cost / cal.solves:.2f} s mean); "
        f"reachable nu2D [{cal.curve.nu_range[0]:.4f}, {cal.curve.nu_range[1]:.4f}]"
    )
    for w in seen:
        say(f"  warning: {w.message}")
    head = (
        f"{'phase':<20} {'k target':>9} {'k solve':>9} {'err':>8} {'mu target':>9} {'mu solve':>9} {'err':>8}"
    )
    say(head + " ks, solves, reachable")
    worst = 0.0
    for name, p in cal.phases.items():
        again = solved(packing, p.coefficients)  # independent of the fit's own solve
        assert np.allclose(again, p.realized, rtol=1e-9), (name, again, p.realized)
        if p.reachable:
            worst = max(worst, *(abs(r / t - 1) for r, t in zip(again, p.target, strict=True)))
        say(row(name, p.target, again, f"{p.ks:.5f}, {p.solves}, {'yes' if p.reachable else 'NO (clamped)'}"))
    say(f"worst reachable phase error: {100 * worst:.4f}%")
    iworst = 0.0
    for p in cal.interfaces.values():
        got = solved(packing, p.coefficients)
        if p.reachable:
            iworst = max(iworst, *(abs(r / t - 1) for r, t in zip(got, p.target, strict=True)))
    say(
        f"interfaces ({len(cal.interfaces)}, from the curve, each solved here): "
        f"worst error {100 * iworst:.4f}%"
    )

    # what the first two points alone predict (the grid ends, values and exact slopes)
    ends = ResponseCurve(cal.curve.kb, cal.curve.r_mean, [p for p in cal.curve.points if p.ks in KS_GRID][:2])
    if args.table:
        targets = {n: p.target for n, p in cal.phases.items()}
        bonds, table_seconds = table_bonds(args.table, targets, packing.mean_radius)
        say(f"\nformer table path ({args.table}, measured by damped dynamics in {table_seconds:.1f} s):")
        say(head + " ks table / grid ends / final")
        t_worst = 0.0
        for name, (ks, bond) in bonds.items():
            got = solved(packing, bond)
            p = cal.phases[name]
            if p.reachable:
                t_worst = max(t_worst, *(abs(r / t - 1) for r, t in zip(got, p.target, strict=True)))
            ks_ends = ends.ks_for((p.target[0] - p.target[1]) / (p.target[0] + p.target[1]))[0]
            say(row(name, p.target, got, f"{ks:.5f} / {ks_ends:.5f} / {p.ks:.5f}"))
        say(f"worst table-path error on this packing (phases reachable here): {100 * t_worst:.3f}%")


if __name__ == "__main__":
    main()
