"""``report.md`` and the terminal summary of a run, from the ``results.json`` dictionary."""

from __future__ import annotations

import math

__all__ = ["render_report", "summary_table", "schemes_table", "shapes_table", "SCHEME_LABELS"]

SCHEME_LABELS = {
    "pscm": "PSCM (circles)",
    "sc_shapes": "SC (image shapes)",
    "mori_tanaka": "Mori-Tanaka",
    "mori_tanaka_shapes": "MT (image shapes)",
    "differential": "differential",
    "gsc": "GSC (3-phase)",
}


def shapes_table(shapes: dict) -> list[str]:
    """The phases' shape families, a line per phase (``shapes`` as in ``Estimates.to_dict()``)."""
    if not shapes["phases"]:
        return [f"shapes: {shapes['source']}"]
    lines = [f"{'phase':<16} {'fraction':>9} {'domains':>8}  families (share: aspect at angle from x)"]
    for name, p in shapes["phases"].items():
        fams = "; ".join(
            f"{f['kind']} {f['share']:.2f}: "
            + ("inf" if f["aspect"] == "inf" else f"{f['aspect']:.2f}")
            + f" at {math.degrees(f['angle']):.1f} deg"
            for f in p["families"]
        )
        lines.append(f"{name:<16} {p['fraction']:9.4f} {p['domains']:8d}  {fams or '-'}")
    return lines


def schemes_table(schemes: dict) -> list[str]:
    """Every mean-field scheme's C11, C22, C12, C33, k, mu (GPa), a line per scheme."""
    lines = [f"{'scheme':<20}" + "".join(f"{c:>10}" for c in ("C11", "C22", "C12", "C33", "k", "mu"))]
    for name, s in schemes.items():
        C = s["C"]
        vals = (C[0][0], C[1][1], C[0][1], C[2][2], s["k"], s["mu"])
        lines.append(f"{SCHEME_LABELS.get(name, name):<20}" + "".join(f"{v / 1e9:10.3f}" for v in vals))
    return lines


def _g(x: float | None) -> str:
    return "n/a" if x is None else f"{x / 1e9:.3f}"


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:+.2f}%"


def _tensor(C) -> list[str]:
    return ["    " + "  ".join(f"{c / 1e9:9.3f}" for c in row) for row in C]


def summary_table(d: dict) -> str:
    """Side by side: C_dem, C_pscm (realized), C_pscm (target), C_fft if present; differences; costs."""
    cols = [("DEM", d["dem"]), ("PSCM realized", d["pscm_realized"]), ("PSCM target", d["pscm"])]
    if "sc_shapes" in d:
        cols.append(("SC shapes", d["sc_shapes"]))
    if "fullfield" in d:
        cols.append(("FFT (image)", d["fullfield"]))
    lines = [f"{'GPa':<6}" + "".join(f"{name:>15}" for name, _ in cols)]
    for label, (i, j) in (("C11", (0, 0)), ("C22", (1, 1)), ("C12", (0, 1)), ("C33", (2, 2))):
        lines.append(f"{label:<6}" + "".join(f"{c['C'][i][j] / 1e9:15.3f}" for _, c in cols))
    lines.append(f"{'k':<6}" + "".join(f"{c['k'] / 1e9:15.3f}" for _, c in cols))
    lines.append(f"{'mu':<6}" + "".join(f"{c['mu'] / 1e9:15.3f}" for _, c in cols))
    diff = d["difference"]["dem_vs_pscm_realized"]
    lines.append("")
    lines.append("DEM vs PSCM (realized): " + ", ".join(f"{k} {_pct(v)}" for k, v in diff.items()))
    if "dem_vs_sc_shapes_realized" in d["difference"]:
        lines.append(
            "DEM vs SC shapes (r.): "
            + ", ".join(f"{k} {_pct(v)}" for k, v in d["difference"]["dem_vs_sc_shapes_realized"].items())
        )
    if "dem_vs_fullfield" in d["difference"]:
        lines.append(
            "DEM vs FFT:             "
            + ", ".join(f"{k} {_pct(v)}" for k, v in d["difference"]["dem_vs_fullfield"].items())
        )
        lines.append(
            "PSCM vs FFT:            "
            + ", ".join(f"{k} {_pct(v)}" for k, v in d["difference"]["pscm_vs_fullfield"].items())
        )
    if "sc_shapes_vs_fullfield" in d["difference"]:
        lines.append(
            "SC shapes vs FFT:       "
            + ", ".join(f"{k} {_pct(v)}" for k, v in d["difference"]["sc_shapes_vs_fullfield"].items())
        )
    for what, span in (d.get("percolation") or {}).items():
        if span and span.get("reason"):
            lines.append(f"{'DEM network' if what == 'network' else 'Image'}: {span['reason']}")
    b = d["bounds"]
    lines.append(
        f"HS bounds (realized phases): k [{_g(b['hs_lower']['k'])}, {_g(b['hs_upper']['k'])}], "
        f"mu [{_g(b['hs_lower']['mu'])}, {_g(b['hs_upper']['mu'])}] GPa"
    )
    t = d["timing"]
    peak = (d.get("memory") or {}).get("peak_mib_per_rank")
    lines.append(
        "time (s): "
        + ", ".join(f"{k} {v:.2f}" for k, v in t.items())
        + (f"; peak memory {peak:.0f} MiB per rank" if peak else "")
    )
    return "\n".join(lines)


def _sizing_line(s: dict) -> str:
    """The packing's sizing: uniform, or the adaptive field's parameters and what it measured."""
    if s.get("mode") != "adaptive":
        return "Packing sizing: uniform."
    return (
        f"Packing sizing: adaptive (toolkit.packing.sizing): local radius from {_g_px(s.get('h_min'))} px at "
        f"stiffness boundaries (contrast >= {s.get('contrast')}) to {_g_px(s.get('h_max'))} px, range "
        f"{s.get('range', float('nan')):.2f} (at most {s.get('size_range')}), "
        f"|grad h| {s.get('grading_measured', float('nan')):.3f} (at most {s.get('grading')})."
    )


def _g_px(v) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def render_report(d: dict, pictures=()) -> str:
    """The Markdown report of one run; ``pictures``: lines on the run folder's pictures beside
    packing.png (e.g. what stress.png shows, or why it is missing)."""
    dem = d["dem"]
    lines = [
        f"# {d['case']}",
        "",
        f"Plane {d['plane']}; {d['n_particles']} disks, {d['n_bonds']} bonds "
        f"({d['coordination']:.2f} per disk). Moduli in GPa, 2D per unit thickness; "
        "Voigt (xx, yy, xy) with engineering shear.",
        "",
        _sizing_line(d.get("sizing") or {"mode": "uniform"}),
        "",
        "## Effective stiffness side by side",
        "",
        "```",
        summary_table(d),
        "```",
        "",
        "## Mean-field schemes (image fractions, target moduli)",
        "",
        "Each phase modelled by its families of domains measured from the image (toolkit.image.shapes);"
        " the circular schemes ignore them.",
        "",
        "```",
        *schemes_table(d["meanfield"]["target"]),
        "",
        *shapes_table(d["shapes"]),
        "```",
        "",
        "## DEM tensor",
        "",
        "```",
        *_tensor(dem["C"]),
        "```",
        "",
        f"E1 = {_g(dem['E1'])}, E2 = {_g(dem['E2'])} GPa, nu12 = {dem['nu12']:.4f}, "
        f"nu21 = {dem['nu21']:.4f}, "
        f"G12 = {_g(dem['G12'])} GPa; symmetry error {dem['symmetry_error']:.2e}, "
        f"anisotropy {dem['anisotropy']:.3f}.",
        "",
        f"Solver: {dem.get('solver', 'dynamics')}"
        + (f" ({dem['solver_reason']})" if dem.get("solver_reason") else "")
        + ("; every solved state verified by LAMMPS (run 0)" if dem.get("solver") == "static" else "")
        + ".",
        "",
        "Convergence per load case (steps; residual force, torque, stress change relative):",
        "",
        "| case | steps | residual |",
        "| --- | ---: | --- |",
    ]
    for case, steps in dem["steps"].items():
        res = dem["residual"].get(case, {})
        lines.append(f"| {case} | {steps} | {', '.join(f'{k} {v:.1e}' for k, v in res.items())} |")
    lines += [
        "",
        "## Phases",
        "",
        "| phase | image | disks | target k | target mu | realized k | realized mu | reachable |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for name, p in d["phases"].items():
        fi = d["fractions"]["image"].get(name, 0.0)
        fp = d["fractions"]["particles"].get(name, 0.0)
        kind = "void" if p.get("void") else ("yes" if p["reachable"] else "no (clamped)")
        lines.append(
            f"| {name} | {fi:.4f} | {fp:.4f} | {_g(p['target']['k'])} | {_g(p['target']['mu'])} | "
            f"{_g(p['realized']['k'])} | {_g(p['realized']['mu'])} | {kind} |"
        )
    if pictures:
        lines += ["", "## Pictures", "", "- `packing.png`: the tagged packing beside the image."]
        lines += [f"- {line}" for line in pictures]
    lines += ["", "## Cost", "", "| stage | seconds |", "| --- | ---: |"]
    lines += [f"| {k} | {v:.2f} |" for k, v in d["timing"].items()]
    peak = (d.get("memory") or {}).get("peak_mib_per_rank")
    if peak:
        lines += ["", f"Peak memory: {peak:.0f} MiB per rank (the largest of the ranks)."]
    lines.append("")
    return "\n".join(lines)
