"""The ``rve-toolkit`` commands: one ``cmd_NAME(args) -> exit status`` per subcommand.

Each parses nothing (:mod:`toolkit.cli.parser` did), checks where it writes before it computes,
calls :mod:`toolkit.api` or :mod:`toolkit.pipeline`, and prints (rank 0). The heavier modules are
imported inside each command, so that a cheap command (``pscm``, ``--help``) loads neither LAMMPS,
MPI nor the numerics of the others.
"""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

from toolkit.cli.format import (
    format_calibration,
    format_estimates,
    format_fullfield,
    format_json,
    format_meanfield,
)
from toolkit.errors import EngineError, InputError
from toolkit.mpi.ranks import is_root, say

__all__ = [
    "cmd_doctor",
    "cmd_pscm",
    "cmd_meanfield",
    "cmd_inspect",
    "cmd_image2text",
    "cmd_pack",
    "cmd_calibrate",
    "cmd_run",
    "cmd_fullfield",
    "cmd_load",
    "cmd_study",
    "cmd_segment",
]


def _pct_of_mean(value) -> str:
    """A residual force as a percentage of the mean contact force ('n/a' without contacts)."""
    return "n/a" if value is None else f"{100 * value:.1f}%"


def _case_inputs(case) -> list[Path]:
    """The files a case reads: never written over by any command."""
    inputs = [case.path] if case.path is not None else []
    if case.image is not None:
        inputs.append(case.image.path)
    return inputs


def _destination(
    args, folder: Path, names, *, inputs=(), hint: str = "", comm=None, option: str | None = None
) -> list[Path]:
    """Check where a command writes before it computes (rank 0 checks, every rank gets the verdict)."""
    from toolkit.mpi.ranks import root_only
    from toolkit.pipeline.destinations import check_destination

    if option is None:
        option = "--out" if getattr(args, "out", None) else "the case's output folder"
    overwrite = bool(getattr(args, "overwrite", False))

    def check() -> list[Path]:
        return check_destination(folder, names, overwrite=overwrite, inputs=inputs, option=option, hint=hint)

    return root_only(check, comm)


def _with_sizing(case, sizing):
    """The case with ``--sizing`` (when given) as its ``[packing] sizing``."""
    return case if sizing is None else case.with_packing(sizing=sizing)


def cmd_doctor(args) -> int:
    from toolkit.lammps import engine

    with engine.Engine() as lmp:
        info = engine.versions(lmp)
        check = engine.check_styles(lmp)
    say(f"rve-toolkit    {info['toolkit']}")
    say(f"LAMMPS         {info['lammps']} (wheel {info['lammps_wheel']})")
    say(f"MPI            {info['mpi_library']} (mpi4py {info['mpi4py']}), {info['mpi_ranks']} rank(s)")
    packages = set(info["lammps_packages"])
    for pkg in ("GRANULAR", "BPM"):
        say(f"package        {pkg:<20} {'ok' if pkg in packages else 'MISSING'}")
    for category, name in engine.REQUIRED_STYLES:
        state = "ok" if (category, name) in check.present else "MISSING"
        say(f"{category + ' style':<14} {name:<20} {state}")
    if not check.ok:
        names = ", ".join(f"{c} style {n}" for c, n in check.missing)
        print(f"rve-toolkit: doctor: missing in this LAMMPS build: {names}", file=sys.stderr)
        return 1
    say("all required styles present")
    return 0


def cmd_pscm(args) -> int:
    from toolkit.api import pscm_case
    from toolkit.inputs.case import load_case

    case = load_case(args.case)
    est = pscm_case(case, plane=args.plane)
    if args.json:
        say(format_json(est.to_dict()))
    else:
        say(format_estimates(case.name, est))
    return 0


def cmd_meanfield(args) -> int:
    from toolkit.api import pscm_case
    from toolkit.inputs.case import load_case

    case = load_case(args.case)
    est = pscm_case(case, plane=args.plane)
    d = est.to_dict()
    if args.json:
        out = {
            "case": case.name,
            "plane": est.plane,
            "matrix": est.matrix,
            "schemes": d["schemes"],
            "bounds": d["bounds"],
            "shapes": d["shapes"],
            "phases": d["phases"],
        }
        say(format_json(out))
    else:
        say(format_meanfield(case.name, d, matrix=est.matrix))
    return 0


def cmd_inspect(args) -> int:
    from toolkit.image.preview import render_preview
    from toolkit.image.shapes import phase_shapes
    from toolkit.inputs.case import load_case
    from toolkit.meanfield.analytic import shapes_dict
    from toolkit.pipeline.preflight import case_phase_map
    from toolkit.pipeline.report import shapes_table

    case = load_case(args.case)
    out_dir = Path(args.out) if args.out else case.output_dir
    (preview,) = _destination(args, out_dir, ["phases.png"], inputs=_case_inputs(case))
    pmap = case_phase_map(case)
    shapes = shapes_dict(phase_shapes(pmap, void=[p.name for p in case.phases if p.void]))
    if is_root():
        out_dir.mkdir(parents=True, exist_ok=True)
        render_preview(pmap, preview)
    if args.json:
        say(format_json({**pmap.to_dict(), "shapes": shapes}))
        return 0
    ny, nx = pmap.shape
    dx, dy = pmap.pixel_size
    say(f"image        {case.image.path} ({nx} x {ny} pixels)")
    say(f"sample       {pmap.size[0]:g} m x {pmap.size[1]:g} m; pixel {dx:.4g} m x {dy:.4g} m")
    if pmap.reassigned:
        say(f"reassigned   {pmap.reassigned} pixels matched no legend entry exactly (tolerance/unmatched)")
    say(f"{'phase':<16} {'legend':>9} {'fraction':>9}")
    for p in case.phases:
        say(f"{p.name:<16} {p.legend_key!s:>9} {pmap.fractions[p.name]:9.4f}")
    say("shapes (periodic domains; the ellipses the shape schemes model each phase by):")
    for line in shapes_table(shapes):
        say("  " + line)
    say(f"preview      {preview}")
    return 0


def cmd_image2text(args) -> int:
    from toolkit.errors import ImageTooLargeError
    from toolkit.image.read import read_image
    from toolkit.image.text import write_text_image
    from toolkit.pipeline.destinations import check_file_destination

    check_file_destination(args.output, inputs=[args.input], overwrite=args.overwrite)
    try:
        raw = read_image(args.input, allow_large=args.allow_large)
    except ImageTooLargeError as exc:
        raise exc.spelled("--allow-large") from None
    if raw.ndim != 2:
        raise InputError(
            f"{args.input}: colour image: image2text writes integer labels; convert to gray levels first"
        )
    if is_root():
        write_text_image(args.output, raw)
    say(f"wrote {args.output} ({raw.shape[1]} x {raw.shape[0]} integers)")
    return 0


def cmd_pack(args) -> int:
    from toolkit.api import PACK_OUTPUTS, pack_case, write_pack_outputs
    from toolkit.inputs.case import load_case
    from toolkit.lammps.engine import mpi_comm
    from toolkit.mpi.ranks import under_mpi

    case = _with_sizing(load_case(args.case), args.sizing)
    n = case.packing_spec(particles=args.particles, seed=args.seed).n
    comm = mpi_comm() if under_mpi() else None
    out_dir = Path(args.out) if args.out else case.output_dir
    _destination(args, out_dir, PACK_OUTPUTS, inputs=_case_inputs(case), comm=comm)
    result = pack_case(  # the progress line once the inputs are checked (stdout stays data)
        case,
        particles=args.particles,
        seed=args.seed,
        comm=comm,
        started=lambda: say(f"packing {case.name}: {n} disks ...", file=sys.stderr),
    )
    paths = write_pack_outputs(result, out_dir, comm, title=case.name)  # collective: rank 0 writes
    summary = result.summary()
    if args.json:
        say(format_json(summary))
        return 0
    say(
        f"disks        {summary['n_particles']} kept of {summary['n_generated']} generated; "
        f"mean diameter {summary['mean_diameter']:.4g} m"
        + (f" = {summary['diameter_pixels']:.2f} pixels" if "diameter_pixels" in summary else "")
    )
    say(
        f"fraction     {summary['solid_fraction']:.4f} solid; mean contact overlap before shrink "
        f"{summary['mean_overlap']:.2e} r; residual force RMS {_pct_of_mean(summary['residual_rms'])}, "
        f"max {_pct_of_mean(summary['residual_force'])} of the mean"
    )
    say(
        f"bonds        {summary['n_bonds']}, {summary['coordination']:.3f} per disk; rattlers (<2 bonds) "
        f"{100 * summary['rattlers']:.2f}%, outside the spanning cluster {100 * summary['disconnected']:.2f}%"
    )
    if "fractions" in summary:
        say(f"{'phase':<16} {'image':>8} {'disks':>8}")
        for name, f in summary["fractions"]["image"].items():
            say(f"{name:<16} {f:8.4f} {summary['fractions']['particles'][name]:8.4f}")
        say(
            f"removed      {summary['removed']['void']} void disks, "
            f"{summary['removed']['disconnected']} disconnected"
        )
    say(f"cost         {summary['steps']} FIRE steps, {summary['seconds']:.1f} s")
    if is_root():
        say(f"wrote        {paths['h5']}, {paths['data'].name}, {paths['png'].name}")
    return 0


def cmd_calibrate(args) -> int:
    from toolkit._util import atomic_open
    from toolkit.api import calibrate_case
    from toolkit.inputs.case import load_case
    from toolkit.lammps.engine import mpi_comm
    from toolkit.mpi.ranks import under_mpi

    case = _with_sizing(load_case(args.case), args.sizing)
    if args.packing is not None and args.particles is not None:
        raise InputError("calibrate: give --packing (calibrate on it) or --particles (make one), not both")
    case.packing_spec(particles=args.particles)  # a bad --particles fails before any output
    comm = mpi_comm() if under_mpi() else None
    out_dir = Path(args.out) if args.out else case.output_dir
    inputs = _case_inputs(case) + ([Path(args.packing)] if args.packing else [])
    _destination(args, out_dir, ["coefficients.toml"], inputs=inputs, comm=comm)
    cal = calibrate_case(
        case,
        packing=Path(args.packing) if args.packing else None,
        particles=args.particles,
        plane=args.plane,
        comm=comm,
        started=lambda: say(f"calibrating {case.name} ...", file=sys.stderr),
    )
    if is_root():
        out_dir.mkdir(parents=True, exist_ok=True)
        with atomic_open(out_dir / "coefficients.toml") as fh:
            fh.write(cal.coefficients_toml())
    d = cal.to_dict()
    if args.json:
        say(format_json(d))
        return 0
    say(format_calibration(d))
    if is_root():
        say(f"wrote {out_dir / 'coefficients.toml'}")
    return 0


def cmd_run(args) -> int:
    import signal

    from toolkit.errors import ConvergenceError
    from toolkit.inputs.case import load_case
    from toolkit.lammps.engine import mpi_comm
    from toolkit.mpi import reduce
    from toolkit.mpi.ranks import abort, root_only
    from toolkit.pipeline.checkpoint import CHECKPOINT_FILE, latest_run_dir
    from toolkit.pipeline.outputs import RUN_OUTPUTS, next_run_dir, write_outputs
    from toolkit.pipeline.report import summary_table
    from toolkit.pipeline.run import run_case

    case = _with_sizing(load_case(args.case), args.sizing)
    comm = mpi_comm()
    resume = args.resume is not None
    if resume:
        if args.out or args.overwrite:
            raise InputError("--resume [DIR] names the run folder to continue: drop --out and --overwrite")
        if args.resume:
            out_dir = Path(args.resume)
        else:
            out_dir = root_only(lambda: latest_run_dir(case.output_dir), comm)
    elif args.out:
        out_dir = Path(args.out)
        previous = root_only(
            lambda: [n for n in ("results.json", CHECKPOINT_FILE) if (out_dir / n).exists()], comm
        )
        if previous and not args.overwrite:
            raise InputError(
                f"{out_dir}: holds a previous run ({previous[0]}); use --resume {shlex.quote(str(out_dir))}, "
                "another --out, or --overwrite"
            )
    else:
        out_dir = next_run_dir(case.output_dir) if is_root() else None
        out_dir = Path(reduce.broadcast(str(out_dir) if out_dir else None, comm))
    # where the run writes, checked before it computes: the previous run in --out stays whole until
    # the new run's first stage is done (run_case replaces it then)
    option = "--resume" if resume else None
    names = [] if resume else RUN_OUTPUTS
    _destination(args, out_dir, names, inputs=_case_inputs(case), comm=comm, option=option)
    store = out_dir / CHECKPOINT_FILE
    found = store.absolute()  # checked in the SIGINT handler, which may run while a deck runs in its folder
    # to copy (quoted), with the options the checkpoint's identity holds: a resume without them is
    # refused as another run
    same = [
        *(["--particles", str(args.particles)] if args.particles is not None else []),
        *(["--seed", str(args.seed)] if args.seed is not None else []),
        *(["--solver", args.solver] if args.solver not in (None, "static") else []),  # not the default
    ]
    again = shlex.join(["rve-toolkit", "run", str(args.case), *same, "--resume", str(out_dir)])

    def report_interrupt() -> None:
        if is_root():
            kept = "nothing completed yet"
            if found.exists():
                kept = f"completed stages are in {store}; continue with: {again}"
            print(f"rve-toolkit run: interrupted; {kept}", file=sys.stderr, flush=True)

    previous_handler = None
    if reduce.size(comm) > 1:
        # Under MPI, Ctrl-C (mpirun forwards it to every rank) is rank 0's to handle: the others
        # ignore it, so no rank leaves the others waiting in a collective; rank 0 reports and stops
        # all ranks as soon as its current LAMMPS command returns. Every checkpoint write is atomic
        # (temporary name, then rename), so stopping anywhere leaves the last checkpoint whole.
        def stop_all(signum, frame) -> None:
            report_interrupt()
            abort(130, comm)

        previous_handler = signal.signal(signal.SIGINT, stop_all if is_root() else signal.SIG_IGN)
    try:
        result = run_case(
            case,
            particles=args.particles,
            seed=args.seed,
            deck_dir=out_dir / "lammps",
            comm=comm,
            run_dir=out_dir,
            resume=resume,
            overwrite=bool(args.overwrite),
            solver=args.solver,
        )
        write_outputs(result, out_dir, comm)  # collective: rank 0 writes, the packing streams by blocks
    except KeyboardInterrupt:
        report_interrupt()
        return 130
    except (EngineError, ConvergenceError) as exc:
        raise type(exc)(f"{exc}; completed stages kept in {store} (continue with: {again})") from exc
    finally:
        if previous_handler is not None:
            signal.signal(signal.SIGINT, previous_handler)
    d = result.to_dict()
    if args.json:
        say(format_json(d))
    else:
        say("")
        say(summary_table(d))
        say(f"results in {out_dir}")
    return 0


def cmd_fullfield(args) -> int:
    from toolkit.api import fullfield_case
    from toolkit.inputs.case import load_case

    case = load_case(args.case)
    result = fullfield_case(case, plane=args.plane, tol=args.tol)
    d = result.to_dict()
    if args.json:
        say(format_json(d))
    else:
        say(format_fullfield(case.name, d))
    return 0


def cmd_load(args) -> int:
    from toolkit._util import atomic_open
    from toolkit.api import load_packing_tensor
    from toolkit.dem.protocol import LoadProtocol
    from toolkit.dem.run_folder import RUN_FOLDER_FILES
    from toolkit.pipeline.preflight import read_load_inputs

    protocol = LoadProtocol(
        strain=args.strain, tol=args.tol, force_tol=args.force_tol, coarse=args.coarse, solver=args.solver
    )
    out_dir = Path(args.out) if args.out else None
    inputs = [Path(args.packing), Path(args.coefficients)]
    if out_dir is not None:
        _destination(args, out_dir, [*RUN_FOLDER_FILES, "results.json"], inputs=inputs)
    packing, coefficients, comm = read_load_inputs(args.packing, args.coefficients)
    say(f"loading {args.packing}: load cases exx, eyy, gxy at +e and -e ({args.solver}) ...", file=sys.stderr)
    tensor = load_packing_tensor(
        packing, coefficients, out=out_dir, protocol=protocol, plane=args.plane, comm=comm
    )
    d = tensor.to_dict()
    if is_root() and out_dir is not None:
        with atomic_open(out_dir / "results.json") as fh:
            json.dump(d, fh, indent=1, allow_nan=False)
    if args.json:
        say(format_json(d))
        return 0
    meta = d["meta"]
    say(f"{args.packing}: {meta['n_disks']} disks, {meta['n_bonds']} bonds, {meta['ranks']} rank(s)")
    say("C (GPa per unit thickness, Voigt xx yy xy, engineering shear):")
    for row in d["C"]:
        say("  " + " ".join(f"{c / 1e9:10.4f}" for c in row))
    say(
        f"E1 {d['E1'] / 1e9:.4f} GPa, E2 {d['E2'] / 1e9:.4f} GPa, nu12 {d['nu12']:.4f}, "
        f"nu21 {d['nu21']:.4f}, G12 {d['G12'] / 1e9:.4f} GPa"
    )
    say(
        f"isotropic k {d['k'] / 1e9:.4f} GPa, mu {d['mu'] / 1e9:.4f} GPa; "
        f"anisotropy {d['anisotropy']:.4f}; symmetry error {d['symmetry_error']:.2e}"
    )
    if d["reading"] is not None:
        r = d["reading"]
        say(f"plane {d['plane']} reading: E {r['E'] / 1e9:.4f} GPa, nu {r['nu']:.4f}")
    say(f"solver {d['solver']}" + (f" ({meta['solver_reason']})" if meta.get("solver_reason") else ""))
    say(f"{'case':<5} {'steps':>6} {'force':>9} {'torque':>9} {'stress':>9} {'seconds':>8}")
    for case, steps in d["steps"].items():
        res = d["residual"][case]
        stress = f"{res['stress_error']:9.2e}" if "stress_error" in res else f"{'-':>9}"
        say(
            f"{case:<5} {steps:6d} {res['force']:9.2e} {res['torque']:9.2e} {stress} "
            f"{d['seconds'][case]:8.2f}"
        )
    if out_dir is not None:
        say(f"wrote {out_dir / 'results.json'} and the decks it ran")
    return 0


def cmd_study(args) -> int:
    from toolkit.inputs.case import load_case
    from toolkit.lammps.engine import mpi_comm
    from toolkit.pipeline import study

    # every option is checked before anything runs or is written
    particles, counts = list(study.DEFAULT_PARTICLES), None
    if args.particles is not None:
        particles = study.parse_particles(args.particles)
        counts = study.parse_seed_counts(args.particles)
    tolerances = study.parse_tolerances(args.tolerance) if args.tolerance is not None else None
    seeds = study.parse_seeds(args.seeds)
    case = _with_sizing(load_case(args.case), args.sizing)
    out_dir = Path(args.out) if args.out else None
    if out_dir is not None:
        _destination(args, out_dir, study.STUDY_OUTPUTS, inputs=_case_inputs(case))
    elif case.output_dir is not None:
        _destination(args, case.output_dir, [])  # a new study-NNN folder is made there
    result = study.run_study(
        case, particles=particles, seeds=seeds, tolerances=tolerances, comm=mpi_comm(), seed_counts=counts
    )
    paths = study.write_study(result, out_dir, overwrite=args.overwrite) if is_root() else {}
    d = result.to_dict()
    if args.json:
        say(format_json(d))
    else:
        say("")
        say(result.table())
        if paths:
            say(f"study in {paths['study.json'].parent}")
    return 0


#: segment's options, by the API parameter they set (to name the option in a refusal)
_SEGMENT_OPTIONS = {
    "n_phases": "phases",
    "denoise_size": "denoise_size",
    "min_size": "min_size",
    "thresholds": "thresholds",
}


def _thresholds(text: str | None) -> list[float] | None:
    """``--thresholds 60,120`` as numbers; one line naming the bad value otherwise."""
    if text is None:
        return None
    values = []
    for token in text.split(","):
        try:
            values.append(float(token))
        except ValueError:
            raise InputError(f"--thresholds={text}: {token.strip()!r} is not a number") from None
    return values


def cmd_segment(args) -> int:
    from toolkit.api import SEGMENT_OUTPUTS, segment_image, write_segment_outputs
    from toolkit.errors import ImageTooLargeError, ParameterError

    image = Path(args.image)
    thresholds = _thresholds(args.thresholds)
    if args.phases is None and thresholds is None:
        raise InputError("--phases N (or --thresholds T1,T2,..) is required")
    out_dir = Path(args.out) if args.out else image.parent / f"{image.name.rsplit('.', 1)[0]}_segmented"
    option = "--out" if args.out else "the default output folder"
    paths = _destination(args, out_dir, SEGMENT_OUTPUTS, inputs=[image], option=option)
    try:
        seg = segment_image(
            image,
            args.phases,
            channel=args.channel,
            denoise=args.denoise,
            denoise_size=args.denoise_size,
            thresholds=thresholds,
            min_size=args.min_size,
            allow_large=args.allow_large,
        )
    except ImageTooLargeError as exc:
        raise exc.spelled("--allow-large") from None
    except ParameterError as exc:
        name = _SEGMENT_OPTIONS.get(exc.parameter)
        if name is None:
            raise
        value = args.thresholds if name == "thresholds" else getattr(args, name)
        raise InputError(f"{image}: --{name.replace('_', '-')}={value} {exc.requirement}") from None
    if is_root():
        write_segment_outputs(seg, out_dir)
    labels, legend, preview = (str(p) for p in paths)
    if args.json:
        d = seg.to_dict()
        say(format_json({"labels": labels, "legend": legend, "preview": preview, **d}))
        return 0
    ny, nx = seg.labels.shape
    noise = "none" if seg.denoise == "none" else f"{seg.denoise} (size {seg.denoise_size} px)"
    if seg.sigma is not None:
        noise += f", estimated noise sigma {seg.sigma:.3g}"
    how = "multi-Otsu" if seg.method == "multi-otsu" else "given"
    say(f"image        {image} ({nx} x {ny} pixels, {seg.gray.dtype})")
    say(f"denoise      {noise}")
    say(f"thresholds   {', '.join(f'{t:g}' for t in seg.thresholds)} ({how}, gray units)")
    say(f"min-size     {seg.min_size} px ({seg.merged} pixels merged)")
    say(f"{'phase':<12} {'value':>5} {'gray':>13} {'fraction':>9}")
    for k, name in enumerate(seg.names):
        r = seg.gray_ranges[k]
        seen = f"{r[0]:g}..{r[1]:g}" if r else "-"
        say(f"{name:<12} {k:>5} {seen:>13} {seg.fractions[name]:9.4f}")
    say(f"labels       {labels}")
    say(f"legend       {legend}")
    say(f"preview      {preview}")
    return 0
