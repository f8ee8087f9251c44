"""Calibration on a given packing: the measured response curve, its exact slope, and the fit.

Physics checked: the triangular lattice's closed form (the calibrated Kr, Ks are exact to
round-off), the energy derivative dC/dks against a central difference, the realized moduli of a
seeded random packing against an independent solve of its single-phase network
(:func:`toolkit.dem.operator.static_tensor`), the clamp of an unreachable phase, and the state a
run's checkpoint stores.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from toolkit import elastic
from toolkit.calibration.coefficients import Coefficients, parse_coefficients
from toolkit.calibration.fit import (
    TOL,
    Calibration,
    CalibrationStateError,
    ReachabilityWarning,
    calibrate_packing,
)
from toolkit.calibration.response import measure_point
from toolkit.dem.operator import assemble, static_tensor
from toolkit.packing.lattice import lattice_stiffness, triangular_lattice

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

S3 = math.sqrt(3.0)


@pytest.fixture(scope="module")
def random_packing():
    """A seeded 300-disk bonded packing, its largest cluster (a free disk has no stiffness)."""
    from toolkit.inputs.packing_spec import PackingSpec
    from toolkit.packing.generate import make_packing
    from toolkit.tagging import largest_cluster

    p = make_packing(PackingSpec(n=300, size=(0.003, 0.003), seed=7))
    return p.subset(largest_cluster(p))


def _independent(packing, bond) -> tuple[float, float]:
    """(k, mu) of the single-phase network with ``bond``: assembled and solved afresh."""
    C = static_tensor(assemble(packing, Coefficients.single(*bond.as_tuple())))
    k, mu = elastic.isotropic_projection(C)
    return float(k), float(mu)


# -- the lattice: closed form -----------------------------------------------------------------------


def test_lattice_calibration_is_the_closed_form_to_round_off():
    """k = sqrt3/2 Kr, mu = sqrt3/4 (Kr + Ks) on the triangular lattice (affine is exact, Kb inert).

    So a target (k, mu) needs Kr = 2 k / sqrt3 and Ks = 4 mu / sqrt3 - Kr exactly. With tol 1e-12
    the fit's Newton steps (exact slopes) converge to that; 1e-10 relative leaves room for the
    solve's round-off (residual ~1e-15) and the root finder's 1e-14.
    """
    lat = triangular_lattice(8, 6, spacing=1e-3)
    targets = {"a": (40e9, 30e9), "b": (40e9, 21e9)}  # Ks/Kr = 2 mu / k - 1 = 0.5, 0.05: in [0.02, 1]
    names = list(targets)
    bulk, shear = [t[0] for t in targets.values()], [t[1] for t in targets.values()]
    cal = calibrate_packing(lat, names, bulk, shear, plane="strain", tol=1e-12)
    for name, (k, mu) in targets.items():
        c = cal.phases[name].coefficients
        kr, ks = 2 * k / S3, 4 * mu / S3 - 2 * k / S3
        assert c.Kr == pytest.approx(kr, rel=1e-10) and c.Ks == pytest.approx(ks, rel=1e-10)
        assert c.Kb == pytest.approx(c.Kr * lat.mean_radius**2 / 3, rel=1e-14)
        assert max(abs(e) for e in cal.phases[name].error) < 1e-10
    # the reachable range measured at the grid ends: nu = (1 - ks) / (3 + ks)
    lo, hi = cal.curve.nu_range
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.98 / 3.02, rel=1e-10)


def test_lattice_unreachable_phase_is_clamped_with_a_warning_naming_it():
    """nu2D 0.5 > (1 - 0.02) / 3.02: clamped to ks = 0.02, Kr the geometric mean of the two ratios."""
    lat = triangular_lattice(8, 6, spacing=1e-3)
    k, mu = 60e9, 20e9
    with pytest.warns(ReachabilityWarning, match=r"phase 'soft'.*outside the reachable range"):
        cal = calibrate_packing(lat, ["soft"], [k], [mu], plane="strain")
    p = cal.phases["soft"]
    assert not p.reachable and p.ks == 0.02
    k1, m1 = S3 / 2, S3 / 4 * 1.02  # closed form per Kr at ks = 0.02
    assert p.coefficients.Kr == pytest.approx(math.sqrt(k / k1 * mu / m1), rel=1e-10)
    exact = lattice_stiffness(p.coefficients.Kr, p.coefficients.Ks)
    assert p.realized == pytest.approx(elastic.isotropic_projection(exact), rel=1e-10)
    assert p.measured


# -- the exact slope --------------------------------------------------------------------------------


def test_energy_derivative_is_the_central_difference(random_packing):
    """dC/dks = sum_b (g.q_i)(g.q_j) Kr / A against (C(ks + h) - C(ks - h)) / 2h.

    h = 1e-3 ks: the difference's truncation is h^2 C''' / 6 ~ 1e-7 of C' here (C is smooth, of
    scale ks), round-off 1e-15 C / h ~ 1e-12; 1e-5 of max |dC| bounds both with room.
    """
    kr, ks, h = 1e9, 0.2, 2e-4
    p0 = measure_point(random_packing, ks, kr, 1 / 3)
    plus = measure_point(random_packing, ks + h, kr, 1 / 3).C
    minus = measure_point(random_packing, ks - h, kr, 1 / 3).C
    fd = (plus - minus) / (2 * h)
    assert np.abs(p0.dC - fd).max() <= 1e-5 * np.abs(p0.dC).max()
    assert np.abs(p0.dC - p0.dC.T).max() <= 1e-10 * np.abs(p0.dC).max()  # a Hessian: symmetric
    # mu rises with the shear stiffness; all of dC is positive semi-definite (an energy in ks)
    assert np.linalg.eigvalsh(0.5 * (p0.dC + p0.dC.T)).min() >= -1e-10 * np.abs(p0.dC).max()


# -- a random packing -------------------------------------------------------------------------------


def test_realized_is_within_tolerance_by_an_independent_solve(random_packing):
    """Three phases on a seeded packing: each measured realized equals an independent direct solve
    of the single-phase network at its coefficients within 1e-9 relative (the calibration's points
    are PCG solves to CALIBRATION_RTOL = 1e-5, preconditioned by the anchors' factors, and C is
    read as the energy bilinear form, whose error is second order in the residual: 2e-11 measured
    on the 16k oil-shale packing; the stress columns of the same states differ by up to 1.2e-6 here),
    and lies within TOL = 0.1 % of its target (the
    0.5 % the method promises). Interfaces are read off the curve: their independent solve is
    within 0.5 % of their series targets."""
    targets = {"kerogen": (3.8e9, 2.7e9), "illite": (68.5e9, 25.3e9), "pyrite": (191.6e9, 132.5e9)}
    names = ["pores", *targets]
    bulk = [0.0] + [t[0] for t in targets.values()]
    shear = [0.0] + [t[1] for t in targets.values()]
    cal = calibrate_packing(random_packing, names, bulk, shear, plane="strain", voids=["pores"])
    assert list(cal.phases) == list(targets)
    lo, hi = cal.curve.nu_range
    for p in cal.phases.values():
        nu = (p.target[0] - p.target[1]) / (p.target[0] + p.target[1])
        assert p.reachable == (lo <= nu <= hi)
        independent = _independent(random_packing, p.coefficients)
        assert independent == pytest.approx(p.realized, rel=1e-9)
        if p.reachable:
            assert max(abs(e) for e in p.error) <= TOL
    for (a, b), iface in cal.interfaces.items():
        assert not iface.measured
        (ka, ma), (kb_, mb) = cal.phases[a].realized, cal.phases[b].realized
        assert iface.target == pytest.approx((2 * ka * kb_ / (ka + kb_), 2 * ma * mb / (ma + mb)), rel=1e-14)
        k, mu = _independent(random_packing, iface.coefficients)
        assert k == pytest.approx(iface.target[0], rel=5e-3) and mu == pytest.approx(
            iface.target[1], rel=5e-3
        )
    # every solve is a point of the curve: the two grid ends and at least one per phase
    assert cal.solves == len(cal.curve.points) >= 2 + len(targets)

    # the run's checkpoint: the whole state back bit for bit, through JSON
    back = Calibration.from_state(json.loads(json.dumps(cal.to_state())))
    assert back.to_state() == cal.to_state()
    assert back.coefficients().for_packing(list(targets)) == cal.coefficients().for_packing(list(targets))
    json.dumps(cal.to_dict(), allow_nan=False)  # the --json form is strict JSON
    coeffs = parse_coefficients(tomllib.loads(cal.coefficients_toml()))
    assert coeffs.pair("kerogen", "pyrite") == cal.interface("kerogen", "pyrite").coefficients


def test_state_of_the_former_table_layout_is_refused_in_one_line():
    old = {"plane": "strain", "r_mean": 1e-4, "table": {"ks": [0.02, 1.0]}, "phases": {}}
    with pytest.raises(CalibrationStateError, match="former table layout") as info:
        Calibration.from_state(old)
    assert "\n" not in str(info.value)


def test_packing_without_bonds_is_refused(random_packing):
    from dataclasses import replace

    from toolkit.errors import InputError

    bare = replace(random_packing, bonds=np.zeros((0, 2), np.int64))
    with pytest.raises(InputError, match="no bonds"):
        calibrate_packing(bare, ["a"], [40e9], [20e9], plane="strain")
