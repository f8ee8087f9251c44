"""Hard cases end to end (issue 7): 1000:1 contrast, 25% pores, a 0.5 % phase, equal shear moduli, a laminate.

Every case is a small seeded image and case file written to its own tmp directory and run through
the real pipeline, :func:`toolkit.pipeline.run.run_case` (packing, tagging, calibration at the run's own N,
three load cases at +e and -e, PSCM and Hashin-Shtrikman bounds of the *realized* phases at the
disk-area fractions). Each must converge (a :class:`~toolkit.errors.ConvergenceError` fails the
test), stay finite and positive definite, and land inside the HS bounds of its realized phases;
two have exact references (Hill's theorem, the laminate formulas).

Size and cost: 2000 disks on a 64 x 64 pixel image (~1.4 pixels per disk diameter), 4000 for the
laminate (layers 8 disks thick); cases of one size share one calibration table (cached in a
module-scoped directory). About 2-3.5 minutes on two shared cores, most of it the 1000:1 case.

Where the DEM result differs from the continuum references (stated per test):

- *relaxation error*: the load protocol stops at an estimated remaining stress change of 3e-4;
  against an exact sparse static solve of the same linearised networks (measured once, not part
  of the tests) the five cases were within 2.5e-4 of max |C|. Steps per relaxation: 1000:1
  contrast ~4000 (its slowest modes, stiff clusters held by the soft matrix, are ~400x slower
  than the stiffest bond), 25 % pores ~1000, the others 90-320;
- *sample-to-sample scatter*: calibration measures the single-phase response on a packing of
  another seed; at 1500-2000 disks the network's k and mu scatter by ~1-2 % between seeds
  (``tests/unit/calibration/test_calibration.py``), which the realized moduli cannot know;
- *discretisation*: phases are resolved by disks (tagging by the pixel under the centre) and
  bonds across an interface use the series rule, so an interface is rough on the disk scale.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from toolkit import elastic
from toolkit.dem.protocol import LoadProtocol
from toolkit.image.text import write_text_image
from toolkit.inputs.case import load_case
from toolkit.pipeline.run import run_case

pytestmark = [pytest.mark.lammps, pytest.mark.slow]

GPA = 1e9
PIXELS = 64
PARTICLES = 2000
STIFF = {"K": 30e9, "G": 20e9}  # plane strain: k = 36.7 GPa, mu = 20 GPa, nu2D = 0.29


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    """One packing/calibration cache for the module: the cases share one calibration table."""
    return tmp_path_factory.mktemp("hard-cases-cache")


def random_field(seed: int, sigma: float, n: int = PIXELS) -> np.ndarray:
    """A periodic Gaussian random field (correlation length ~ sigma pixels)."""
    return gaussian_filter(np.random.default_rng(seed).standard_normal((n, n)), sigma, mode="wrap")


def blobs(seed: int, fraction: float, sigma: float = 2.0) -> np.ndarray:
    """Label 1 on the top ``fraction`` of a random field, else 0 (periodic blobs)."""
    field = random_field(seed, sigma)
    return (field > np.quantile(field, 1.0 - fraction)).astype(np.int64)


def layers(n_layers: int = 8, n: int = PIXELS) -> np.ndarray:
    """Layers normal to y: image rows alternate labels 0 and 1 in ``n_layers`` equal bands."""
    rows = (np.arange(n) * n_layers // n) % 2
    return np.repeat(rows[:, None], n, axis=1).astype(np.int64)


def write_case(folder: Path, labels: np.ndarray, phases: dict, particles: int = PARTICLES):
    """Image (ImageJ text) and case TOML in ``folder``; cases of one size share a calibration table."""
    folder.mkdir(parents=True, exist_ok=True)
    write_text_image(folder / "image.txt", labels)
    lines = [
        f'name = "{folder.name}"',
        "[sample]",
        "size = [0.01, 0.01]",
        "[image]",
        'path = "image.txt"',
        "[packing]",
        f"particles = {particles}",
        "seed = 1",
    ]
    for name, spec in phases.items():
        lines.append(f"[phases.{name}]")
        lines += [f"{key} = {str(v).lower() if isinstance(v, bool) else repr(v)}" for key, v in spec.items()]
    (folder / "case.toml").write_text("\n".join(lines) + "\n")
    return load_case(folder / "case.toml")


def run(folder: Path, labels, phases, cache: Path, seed: int, particles: int = PARTICLES, solver=None):
    case = write_case(folder, labels, phases, particles)
    return run_case(
        case,
        particles=particles,
        seed=seed,
        cache=cache,
        deck_dir=folder / "deck",
        fullfield=False,
        solver=solver,
    )


def realized(result) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Particle (disk-area) fractions and realized (k, mu) in the case's phase order (voids: 0)."""
    names = result.case.phase_names
    f = np.array([result.tag_report.particle_fractions[n] for n in names])
    moduli = result.calibration.realized()
    k = np.array([moduli.get(n, (0.0, 0.0))[0] for n in names])
    mu = np.array([moduli.get(n, (0.0, 0.0))[1] for n in names])
    return f / f.sum(), k, mu


def check_sound(result, solver: str = "static") -> None:
    """Converged (run_case raises otherwise), finite, symmetric, positive definite, by ``solver``.

    A static state LAMMPS accepted has residuals below force_tol and no stress-change estimate
    (no relaxation windows); a relaxed one both below their tolerances.
    """
    dem = result.dem
    assert dem.solver == solver, dem.meta.get("solver_reason")
    assert np.isfinite(dem.C).all()
    assert dem.positive_definite
    assert dem.symmetry_error < 1e-2
    for case, res in dem.residual().items():
        assert res.get("stress_error", 0.0) < 3e-4 and res["force"] < 1e-2, (case, res)
        if solver == "static":
            assert res["static_force"] < 1e-2 and res["static_torque"] < 1e-2, (case, res)


def check_inside_hs(result, slack: float) -> tuple[float, float]:
    """DEM isotropic k, mu inside the HS bounds of the realized phases (relative ``slack``)."""
    k, mu = result.dem.isotropic
    b = result.pscm_realized.bounds
    (k_lo, mu_lo), (k_hi, mu_hi) = b["hs_lower"], b["hs_upper"]
    assert k_lo * (1 - slack) <= k <= k_hi * (1 + slack), (k_lo, k, k_hi)
    assert mu_lo * (1 - slack) <= mu <= mu_hi * (1 + slack), (mu_lo, mu, mu_hi)
    return k, mu


CONTRAST_PHASES = {"stiff": {**STIFF, "value": 1}, "soft": {"K": 30e6, "G": 20e6, "value": 0}}


@pytest.fixture(scope="module")
def contrast_result(tmp_path_factory, cache):
    """The 1000:1 case by the static solver (the default), in a folder of its own."""
    folder = tmp_path_factory.mktemp("contrast")
    return folder, run(folder, blobs(seed=21, fraction=0.5), CONTRAST_PHASES, cache, seed=21)


def test_contrast_1000_to_1_by_dynamics_matches_the_static_solve(tmp_path, cache, contrast_result):
    """The same case relaxed by damped dynamics (the staged slow-tail protocol: ~4000 steps per
    relaxation here) lands within 3 x tol of max |C| of the static solve of the same network: each
    relaxation stops at an estimated remaining change below tol, the slow-tail estimate measured up
    to ~1.5 x off at high contrast (tests/unit/dem/test_coarse.py), and C is the difference of two.
    Measured 6.3e-4 (C11); the driver's coarse cycles stall at 1000:1 (module notes of dem.relax)."""
    _, static = contrast_result
    result = run(tmp_path, blobs(seed=21, fraction=0.5), CONTRAST_PHASES, cache, seed=21, solver="dynamics")
    check_sound(result, solver="dynamics")
    assert max(result.dem.steps().values()) > 2000  # the slow tail, staged
    scale = np.abs(static.dem.C).max()
    assert np.abs(result.dem.C - static.dem.C).max() < 3 * LoadProtocol().tol * scale


def test_contrast_1000_to_1_at_50_50(contrast_result):
    """Soft matrix and stiff clusters near percolation: the slowest relaxation modes in the toolkit.

    The bounds are 100x apart, so the check is about convergence and sanity; the result must also
    sit well away from both bounds (a stiff phase that did not take load would sit on the lower one,
    a blown-up soft phase on the upper one). Slack 0: the bounds are far apart. Near the
    percolation threshold a 64-pixel sample is strongly anisotropic (measured C11/C22 = 3.5: the
    stiff phase spans x, not y); the bounds, those of isotropic composites, are checked on the
    isotropic projection.
    """
    folder, result = contrast_result
    check_sound(result)
    k, mu = check_inside_hs(result, slack=0.0)
    b = result.pscm_realized.bounds
    # 2D symmetric 50/50 two-phase media at high contrast sit near the geometric mean (Keller-Dykhne):
    # far above the lower HS bound (~2.5x the soft phase here) and far below the upper one
    assert k > 1.5 * b["hs_lower"][0] and k < 0.2 * b["hs_upper"][0]
    assert mu > 1.5 * b["hs_lower"][1] and mu < 0.2 * b["hs_upper"][1]
    # the run folder's deck alone (the wheel's lmp: plain damped relaxation, the staged path of
    # relax.lmp for these slow modes) at +e and -e reaches the static solve's column of C: each run
    # stops within its estimate of tol of equilibrium, the plain one's slow-tail estimate measured
    # up to ~1.5 x off at high contrast (tests/unit/dem/test_coarse.py): 3 x tol of the column's
    # norm. Single runs are not comparable: at 1000:1 the second-order geometric term of the
    # solved (linear) state and of the relaxed (nonlinear) one differ by 5.6e-3 of the stress norm
    # in xx, yy (measured; the soft phase's imbalance is below force_tol, which is relative to the
    # typical, stiff, bond force); the central difference cancels it.
    stress = {}
    for e in ("1e-4", "-1e-4"):
        out = subprocess.run(
            [str(Path(sys.executable).parent / "lmp"), "-in", "load.lmp", "-var", "case", "gxy"]
            + ["-var", "strain", e, "-log", "none"],
            cwd=folder / "deck",
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
        steps = next(
            x for x in out.stdout.splitlines() if x.startswith(f"rve-toolkit load gxy strain {e}: steps")
        )
        assert "converged 1" in steps
        assert int(steps.split()[6]) > 1000  # staged
        line = next(x for x in out.stdout.splitlines() if "stress (Pa per unit thickness" in x).split()
        stress[e] = np.array([float(line[line.index(key) + 1]) for key in ("xx", "yy", "xy")])
    column = (stress["1e-4"] - stress["-1e-4"]) / 2e-4
    static = result.dem.C[:, 2]
    tol = result.dem.meta["protocol"]["tol"]
    assert np.abs(column - static).max() < 3 * tol * np.linalg.norm(static), (column, static)


def test_quarter_pores(tmp_path, cache):
    """25 % pores (void phase, disks removed) in a quartz-like solid: HS upper bound, lower is 0."""
    labels = blobs(seed=22, fraction=0.25)
    phases = {"pores": {"void": True, "value": 1}, "solid": {**STIFF, "value": 0}}
    result = run(tmp_path, labels, phases, cache, seed=22)
    check_sound(result)
    f, _, _ = realized(result)
    assert f[0] == pytest.approx(0.25, abs=0.02)  # disks under pore pixels are removed
    k, mu = check_inside_hs(result, slack=0.0)
    assert k > 0 and mu > 0


def test_phase_at_half_a_percent(tmp_path, cache):
    """0.5 % of a 10x stiffer phase (one blob of ~10 disks) in a matrix.

    The HS bounds are only ~1.7 % apart here, narrower than the sample-to-sample scatter of the
    network: calibration measures the matrix on another seed, and this packing is itself ~1.3 %
    stiffer in shear than that (measured by an exact static solve of this packing as pure matrix).
    So the pipeline's bounds get a slack of 3 %, the calibration tests' 2-sigma scatter at this size.
    The tiny phase's own effect is checked apart, on the same packing, where the scatter cancels:
    loaded again with the matrix coefficients for both phases, the packing must be softer, by an
    amount between half the HS lower-bound increment and the upper-bound increment (measured: k
    +0.75 % against +0.94 % and +2.7 %, mu +0.84 % against +0.91 % and +2.5 %: a 10-disk cluster
    with series-rule bonds to the matrix does not quite reach the bulk stiffness of its phase).
    A lost, voided or matrix-like tiny phase fails.
    """
    from toolkit.calibration.coefficients import Coefficients
    from toolkit.dem.tensor import effective_tensor

    labels = blobs(seed=23, fraction=0.005, sigma=3.0)
    phases = {"matrix": {**STIFF, "value": 0}, "stiff": {"K": 300e9, "G": 200e9, "value": 1}}
    result = run(tmp_path, labels, phases, cache, seed=23)
    check_sound(result)
    f, k, mu = realized(result)
    assert 0.002 < f[1] < 0.01
    check_inside_hs(result, slack=0.03)
    coefficients = result.calibration.coefficients()
    matrix_only = Coefficients({name: coefficients.phases["matrix"] for name in coefficients.phases})
    pure = effective_tensor(result.packing, matrix_only, out=tmp_path / "pure")
    k_m, mu_m = pure.isotropic
    k_c, mu_c = result.dem.isotropic
    b = result.pscm_realized.bounds
    scale = k_m / k[0]  # the bounds' increments over the matrix, for this packing's own matrix
    lower, upper = b["hs_lower"][0] * scale - k_m, b["hs_upper"][0] * scale - k_m
    assert 0.5 * lower < k_c - k_m < upper, (k_c - k_m, lower, upper)
    scale = mu_m / mu[0]
    lower, upper = b["hs_lower"][1] * scale - mu_m, b["hs_upper"][1] * scale - mu_m
    assert 0.5 * lower < mu_c - mu_m < upper, (mu_c - mu_m, lower, upper)


def hill_bulk(f, k, mu: float) -> float:
    """Hill's exact 2D bulk modulus when every phase has the shear modulus mu:
    k_eff = [sum_i f_i / (k_i + mu)]^-1 - mu (both HS bounds coincide)."""
    return 1.0 / float(np.sum(np.asarray(f) / (np.asarray(k) + mu))) - mu


HILL_MU = 10e9


@pytest.fixture(scope="module")
def hill_result(tmp_path_factory, cache):
    """Two phases with mu = 10 GPa, k = 13 and 36 GPa (nu2D 0.13 and 0.57), 50/50 blobs."""
    labels = blobs(seed=24, fraction=0.5)
    phases = {  # plane strain: k2D = K + G/3
        "a": {"K": 13e9 - HILL_MU / 3, "G": HILL_MU, "value": 0},
        "b": {"K": 36e9 - HILL_MU / 3, "G": HILL_MU, "value": 1},
    }
    return run(tmp_path_factory.mktemp("hill"), labels, phases, cache, seed=24)


def test_equal_shear_moduli_follow_hill(hill_result):
    """Hill's theorem makes k exact for any geometry: within 3 %, and C isotropic within 3 %.

    Tolerances (the issue's): the sample-to-sample scatter of the network (~1-2 %) plus the
    interface bonds (see the next test); relaxation error is < 1e-3. Measured: k -0.6 %
    (-1.5 % with the component-wise series rule for interface bonds), anisotropy 0.8 %.
    The test can fail: Voigt and Reuss differ from Hill by +19 % and -7 % here.
    """
    result = hill_result
    check_sound(result)
    f, k, m = realized(result)
    # both reachable: realized is a solve accepted within the fit's tolerance, 1e-3 (measured 1e-7),
    # and the HS bounds of the realized moduli then meet within a like margin (2e-3)
    assert m == pytest.approx([HILL_MU, HILL_MU], rel=1e-3)
    exact = hill_bulk(f, k, HILL_MU)
    b = result.pscm_realized.bounds
    assert b["hs_lower"][0] == pytest.approx(exact, rel=2e-3) and b["hs_upper"][0] == pytest.approx(
        exact, rel=2e-3
    )
    k_dem, _ = result.dem.isotropic
    assert k_dem == pytest.approx(exact, rel=0.03)
    assert result.dem.anisotropy < 0.03
    voigt, reuss = float(f @ k), 1 / float(f @ (1 / k))
    assert abs(voigt / exact - 1) > 0.1 and abs(reuss / exact - 1) > 0.05  # the check discriminates


def test_equal_shear_moduli_keep_the_shear_modulus(hill_result):
    """With equal shear moduli both HS shear bounds collapse to mu: the DEM must give mu within 3 %.

    This holds because interface bonds are calibrated to the series moduli of their two phases
    (toolkit.calibration.fit, module notes, item 4): with the series rule applied per bond component
    instead, mu came out 5.2 % low on this packing.
    """
    _, mu_dem = hill_result.dem.isotropic
    b = hill_result.pscm_realized.bounds
    assert b["hs_lower"][1] == pytest.approx(HILL_MU) and b["hs_upper"][1] == pytest.approx(HILL_MU)
    assert mu_dem == pytest.approx(HILL_MU, rel=0.03)


def laminate_normal_to_y(f, k, mu) -> np.ndarray:
    """Exact 2D stiffness of layers normal to y (fractions f, isotropic layers k, mu).

    In the layers e_xx, s_yy and s_xy are uniform (continuity); per layer C11 = C22 = k + mu,
    C12 = k - mu, C33 = mu. Solving each layer's e_yy, g_xy for the common s_yy, s_xy:

        C22 = <1 / (k + mu)>^-1
        C12 = C22 <(k - mu) / (k + mu)>
        C11 = <(k + mu) - (k - mu)^2 / (k + mu)> + C12^2 / C22   (= <4 k mu / (k + mu)> + C12^2 / C22)
        C33 = <1 / mu>^-1                                          (Reuss in shear)

    (the same formulas as tests/unit/fullfield/test_fullfield.py, which the FFT solver reproduces to 1e-6).
    """
    f, k, mu = (np.asarray(a, float) for a in (f, k, mu))
    c22 = 1 / np.sum(f / (k + mu))
    c12 = c22 * np.sum(f * (k - mu) / (k + mu))
    c11 = np.sum(f * 4 * k * mu / (k + mu)) + c12**2 / c22
    c33 = 1 / np.sum(f / mu)
    return np.array([[c11, c12, 0.0], [c12, c22, 0.0], [0.0, 0.0, c33]])


def test_laminate_of_eight_layers(tmp_path, cache):
    """8 layers of moduli 4:1 (same nu2D), C11, C22, C33 within 5 % of the exact formulas.

    8000 disks: a layer is ~11 disk diameters thick. Tolerance 5 % (the issue's) covers (1) the
    packing's own anisotropy (pure-phase C11, C22, C33 differ from isotropic by 1-2 % at 2000-4000
    disks) and (2) the rough interfaces (a disk takes the phase under its centre; the disk-area
    fractions used in the reference absorb the fraction error, not the roughness), which lower
    C11 and raise C22 and C33 in proportion to disk size / layer thickness. Measured over seeds
    25-32 at 8000 disks: C11 -1.8 to -3.1 % (mean -2.4, sd 0.4), C22 -0.5 to +2.1 %, C33 +0.5 to
    +2.3 %. At 4000 disks C11 was -3.4 +- 1.3 % over seeds 25-36 (-5.5 % at three of them, with the
    protocol before the stratified insertion too): 5 % was little more than one sd away. The test
    can fail: C11 (~Voigt) and C22, C33 (~Reuss) differ by 50-300 %.
    """
    phases = {"a": {**STIFF, "value": 0}, "b": {"K": 7.5e9, "G": 5e9, "value": 1}}
    result = run(tmp_path, layers(8), phases, cache, seed=25, particles=8000)
    check_sound(result)
    f, k, mu = realized(result)
    exact = laminate_normal_to_y(f, k, mu)
    C = result.dem.C_sym
    for i in range(3):
        assert C[i, i] == pytest.approx(exact[i, i], rel=0.05), (i, C[i, i], exact[i, i])
    assert exact[0, 0] / exact[1, 1] > 1.3 and exact[0, 0] / exact[2, 2] > 2  # anisotropic enough
    # HS bounds hold for isotropic composites; this laminate's isotropic projection happens to lie
    # inside them (exact: k 17.6 in [16.1, 18.5], mu 9.5 in [8.7, 10.0] GPa), so the DEM's must too
    ref_k, ref_mu = elastic.isotropic_projection(exact)
    b = result.pscm_realized.bounds
    assert b["hs_lower"][0] < ref_k < b["hs_upper"][0] and b["hs_lower"][1] < ref_mu < b["hs_upper"][1]
    check_inside_hs(result, slack=0.0)
