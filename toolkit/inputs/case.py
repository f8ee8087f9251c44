"""Case files: the TOML description of one sample, read into a validated :class:`Case`.

A case names the phases (a library mineral, explicit moduli or a void), optionally a phase image
with its legend and the physical sample size, and the plane interpretation of the 2D model::

    name = "oil shale"

    [sample]
    size = [0.02, 0.02]          # Lx, Ly in metres

    [image]
    path = "sample.png"          # relative to the case file
    tolerance = 0                # colour distance for nearest-colour matching (0: exact)
    unmatched = "error"          # or "nearest" or a phase name
    allow_large = false          # images larger than 8192 px a side

    [model]
    plane = "strain"             # "strain" (circular cylinders, default) or "stress"
    matrix = "illite"            # matrix phase of the Mori-Tanaka estimate (default: largest)
    bond_rule = "separated"      # cut bonds whose two disks a void separates locally (default); "centroid":
                                 # the method's rule, only void disks go; "void_cut": any bond over a void

    [packing]                    # the DEM sample (see toolkit.inputs.packing_spec.PackingSpec)
    particles = 16000            # 50 .. 2^31 - 1, and what this machine's memory holds
    size_ratio = 1.66            # r_max / r_min, 1 .. 10
    seed = 1                     # 1 .. 2^31 - 1
    bond_tolerance = 0.017       # bond pairs with gap <= this x the smaller radius (after the shrink)
    sizing = "uniform"           # or "adaptive": small disks at stiffness boundaries (toolkit.packing.sizing)
    grading = 0.2                # adaptive: largest slope of the local radius (radii per radius)
    size_range = 3.0             # adaptive: largest / smallest local size
    contrast = 0.5               # adaptive: |M_a - M_b| / (M_a + M_b) that makes a boundary

    [phases.quartz]
    mineral = "quartz"           # or E = .., nu = .. or K = .., G = .. (Pa); or void = true
    value = 3                    # gray level / label in the image, or color = "#RRGGBB"
    fraction = 0.2               # used when the case has no image

Every problem is reported as a :class:`~toolkit.errors.CaseError` with one line naming the file,
the table and the field. Unknown keys are errors (they are usually typos). Values are checked for
type, finiteness and range when the case is read (:mod:`toolkit.inputs.params` has the ranges): moduli
in [1, 1e13] Pa (:data:`MODULUS_RANGE`), every ``[packing]`` key by
:class:`~toolkit.inputs.packing_spec.PackingSpec`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from toolkit import elastic
from toolkit.errors import CaseError, InputError, ParameterError
from toolkit.inputs.files import absolute, read_input
from toolkit.inputs.minerals import get_mineral
from toolkit.inputs.params import check_particles, check_seed

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

__all__ = ["PLANES", "BOND_RULES", "Phase", "ImageSpec", "Case", "load_case", "parse_case"]

PLANES = ("strain", "stress")
#: ``[model] bond_rule``: ``"centroid"`` is the method's pure centroid rule (only disks centred in
#: a void go); ``"void_cut"`` also cuts every bond whose centre-to-centre path crosses a void
#: pixel, so thin cracks and pore seams cut the network; ``"separated"`` (the default) cuts such a
#: bond only when the void separates its two disks in the pixels round it (4-connected solid), so
#: a crack or void layer across a bond cuts it and a round pore's edge that a bond clips does not.
#: The default is chosen by measurement (docs/accuracy.md, "Thin cracks"): on thin cracks it
#: removes most of centroid's error, on the bundled examples it moves no entry by more than 0.4
#: points, where void_cut costs up to 9. Same tuple as :data:`toolkit.tagging.BOND_RULES`.
BOND_RULES = ("centroid", "void_cut", "separated")

#: Largest case file read (a case is a few kB; this refuses e.g. an image given as the case).
MAX_CASE_BYTES = 1 << 20

#: Allowed keys of each table; values are the accepted Python types (after TOML parsing).
_NUMBER = (int, float)
_SCHEMA: dict[str, dict[str, tuple[type, ...]]] = {
    "": {"name": (str,), "description": (str,)},
    "sample": {"size": (list,)},
    "image": {"path": (str,), "tolerance": _NUMBER, "unmatched": (str,), "allow_large": (bool,)},
    "model": {"plane": (str,), "matrix": (str,), "bond_rule": (str,)},
    "output": {"dir": (str,)},
    "packing": {
        "particles": (int,),
        "size_ratio": _NUMBER,
        "seed": (int,),
        "fraction": _NUMBER,
        "bond_tolerance": _NUMBER,
        "target_overlap": _NUMBER,
        "ftol": _NUMBER,
        "sizing": (str,),
        "grading": _NUMBER,
        "size_range": _NUMBER,
        "contrast": _NUMBER,
    },
    "phase": {
        "mineral": (str,),
        "E": _NUMBER,
        "nu": _NUMBER,
        "K": _NUMBER,
        "G": _NUMBER,
        "density": _NUMBER,
        "fraction": _NUMBER,
        "void": (bool,),
        "value": (int,),
        "color": (str,),
    },
}
_TABLES = ("sample", "image", "model", "output", "packing", "phases")
_COLOR = re.compile(r"^#[0-9a-fA-F]{6}$")


@dataclass(frozen=True)
class Phase:
    """One phase of a case.

    Attributes
    ----------
    name : str
        Name of the ``[phases.NAME]`` table.
    K, G : float
        3D isotropic bulk and shear moduli in Pa (0 and 0 for a void).
    density : float or None
        kg/m^3, from the mineral library or the case.
    void : bool
        Pores: no stiffness, removed from DEM packings.
    source : str
        Where the moduli came from, e.g. ``"mineral quartz (Mavko et al. ...)"`` or ``"case: E, nu"``.
    fraction : float or None
        Area fraction given in the case (used when there is no image).
    value, color : int or str or None
        The legend entry of the phase in the image.
    """

    name: str
    K: float
    G: float
    density: float | None = None
    void: bool = False
    source: str = ""
    fraction: float | None = None
    value: int | None = None
    color: str | None = None

    def moduli_2d(self, plane: str) -> tuple[float, float]:
        """2D area bulk modulus k and shear modulus mu (Pa) under ``plane`` ("strain"/"stress")."""
        if self.void:
            return 0.0, 0.0
        return elastic.to_2d(self.K, self.G, plane)

    @property
    def legend_key(self) -> int | str | None:
        return self.value if self.value is not None else self.color


@dataclass(frozen=True)
class ImageSpec:
    """The ``[image]`` table: where the phase image is and how its legend is matched."""

    path: Path
    tolerance: float = 0.0
    unmatched: str = "error"
    allow_large: bool = False


@dataclass(frozen=True)
class Case:
    """A validated case. ``text`` is the case file verbatim (stored with every result)."""

    name: str
    phases: tuple[Phase, ...]
    plane: str = "strain"
    sample_size: tuple[float, float] | None = None
    image: ImageSpec | None = None
    matrix: str | None = None
    bond_rule: str = "separated"
    output_dir: Path | None = None
    packing: Mapping[str, object] = field(default_factory=dict)
    path: Path | None = None
    text: str = ""
    description: str = ""
    _index: Mapping[str, int] = field(default_factory=dict, repr=False, compare=False)

    @property
    def phase_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.phases)

    def phase(self, name: str) -> Phase:
        return self.phases[self._index[name]]

    def legend(self) -> dict[str, int | str]:
        """Phase name -> legend entry (gray value or ``#RRGGBB``), in phase order."""
        return {p.name: p.legend_key for p in self.phases}

    def moduli_2d(self, plane: str | None = None) -> tuple[list[float], list[float]]:
        """Lists of 2D (k, mu) in Pa in phase order, under ``plane`` (default: the case's)."""
        pairs = [p.moduli_2d(plane or self.plane) for p in self.phases]
        return [k for k, _ in pairs], [mu for _, mu in pairs]

    def case_fractions(self) -> list[float]:
        """The ``fraction`` fields, in phase order (the case must not need an image)."""
        missing = [p.name for p in self.phases if p.fraction is None]
        if missing:
            raise CaseError(
                f"{self._where()}: phase '{missing[0]}': 'fraction' is required when the case has no [image]"
            )
        return [float(p.fraction) for p in self.phases]

    def packing_spec(self, *, particles: int | None = None, seed: int | None = None):
        """The :class:`toolkit.inputs.packing_spec.PackingSpec` of this case ([packing] table, CLI overrides).

        The cell is the sample size; without one (composition-only case) a unit-free 1 m cell.
        """
        from toolkit.inputs.packing_spec import PackingSpec

        # the overrides are API arguments (CLI options): an error in them names them, not the file
        if particles is not None:
            check_particles(particles)
        if seed is not None:
            check_seed(seed)
        fields = {"particles": "n"}
        kwargs = {fields.get(k, k): v for k, v in self.packing.items()}
        if particles is not None:
            kwargs["n"] = particles
        if seed is not None:
            kwargs["seed"] = seed
        spec = PackingSpec(size=self.sample_size or (1.0, 1.0), **kwargs)
        try:
            spec.validate()
        except ParameterError as exc:
            overridden = {"particles": particles, "seed": seed}.get(exc.parameter) is not None
            if overridden:
                raise
            raise self.parameter_error("packing", exc) from None
        if spec.sizing == "adaptive" and self.image is None:
            raise self.parameter_error(
                "packing",
                ParameterError("sizing", spec.sizing, "needs an [image]: the size field is made from it"),
            )
        return spec

    def with_packing(self, **overrides) -> Case:
        """This case with ``[packing]`` keys replaced (e.g. ``sizing`` from the CLI), checked.

        The case text is unchanged: run identities record the packing spec's overridden values.
        """
        case = replace(self, packing={**self.packing, **overrides})
        case.packing_spec()
        return case

    def parameter_error(self, table: str, exc: ParameterError) -> CaseError:
        """``exc`` (a value of ``[table]``) as a CaseError naming the file, table and key.

        A key the table does not set is marked ``(default)``: the value came from the toolkit.
        """
        given = exc.parameter in (self.packing if table == "packing" else {})
        default = "" if given else " (default)"
        where = f"{self._where()}: [{table}] {exc.parameter}={exc.value!r}{default}"
        return CaseError(f"{where} {exc.requirement}")

    def _where(self) -> str:
        return self.path.name if self.path else "<case>"


def load_case(path: str | Path) -> Case:
    """Read and validate a TOML case file (under MPI rank 0 reads it and broadcasts the text).

    Raises
    ------
    CaseError
        Missing or unreadable file, invalid TOML, or any invalid field (one line, naming it).
    """
    from toolkit.mpi.ranks import root_only

    path = Path(path)

    def read() -> str:
        data = read_input(path, "case file", CaseError, max_bytes=MAX_CASE_BYTES)
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise CaseError(f"{path}: cannot read case file: not UTF-8 text (byte {exc.start})") from None
        return text.replace("\r\n", "\n").replace("\r", "\n")  # as text mode reads it

    return parse_case(root_only(read), path=path)  # under MPI: read on rank 0, text broadcast


def parse_case(text: str, *, path: str | Path | None = None) -> Case:
    """Validate case ``text`` (TOML). Relative paths resolve against ``path``'s folder."""
    path = Path(path) if path is not None else None
    where = path.name if path else "<case>"
    base = path.parent if path else Path.cwd()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{where}: invalid TOML: {exc}") from None

    _check_keys(data, {*_SCHEMA[""], *_TABLES}, where)
    _check_types(data, _SCHEMA[""], where)
    for table in _TABLES:
        if table in data and not isinstance(data[table], dict):
            raise CaseError(f"{where}: '{table}' must be a table ([{table}])")
    tables = {t: data.get(t, {}) for t in ("sample", "image", "model", "output", "packing")}
    for name, table in tables.items():
        _check_keys(table, _SCHEMA[name], f"{where}: [{name}]")
        _check_types(table, _SCHEMA[name], f"{where}: [{name}]")

    model = tables["model"]
    plane = model.get("plane", "strain")
    if plane not in PLANES:
        raise CaseError(f"{where}: [model] plane={plane!r} must be one of {', '.join(map(repr, PLANES))}")

    bond_rule = model.get("bond_rule", "separated")
    if bond_rule not in BOND_RULES:
        raise CaseError(
            f"{where}: [model] bond_rule={bond_rule!r} must be one of {', '.join(map(repr, BOND_RULES))}"
        )

    size = None
    if "size" in tables["sample"]:
        size = _sample_size(tables["sample"]["size"], where)

    image = None
    if tables["image"]:
        img = tables["image"]
        if "path" not in img:
            raise CaseError(f"{where}: [image] 'path' is required")
        if not img["path"].strip():
            raise CaseError(f"{where}: [image] path={img['path']!r} is empty; give the image file")
        tol = float(img.get("tolerance", 0.0))
        if not math.isfinite(tol) or tol < 0:
            raise CaseError(f"{where}: [image] tolerance={tol} must be >= 0")
        image = ImageSpec(
            path=absolute(base / img["path"]),
            tolerance=tol,
            unmatched=img.get("unmatched", "error"),
            allow_large=img.get("allow_large", False),
        )
        if size is None:
            raise CaseError(f"{where}: [sample] size = [Lx, Ly] (m) is required with an [image]")

    phases_table = data.get("phases", {})
    if not phases_table:
        raise CaseError(f"{where}: no phases: add at least one [phases.NAME] table")
    phases = tuple(_phase(name, spec, where, image is not None) for name, spec in phases_table.items())
    index = {p.name: i for i, p in enumerate(phases)}

    if image is not None:
        _check_legend(phases, where)
        if image.unmatched not in ("error", "nearest") and image.unmatched not in index:
            raise CaseError(
                f"{where}: [image] unmatched={image.unmatched!r} must be 'error', 'nearest' or a phase name"
            )
    else:
        _check_fractions(phases, where)

    matrix = model.get("matrix")
    if matrix is not None and matrix not in index:
        raise CaseError(f"{where}: [model] matrix={matrix!r} is not a phase ({', '.join(index)})")

    out = tables["output"].get("dir")
    output_dir = absolute(base / out) if out else (base / f"{path.stem}_results" if path else None)

    case = Case(
        name=data.get("name", path.stem if path else "case"),
        description=data.get("description", ""),
        phases=phases,
        plane=plane,
        sample_size=size,
        image=image,
        matrix=matrix,
        bond_rule=bond_rule,
        output_dir=output_dir,
        packing=dict(tables["packing"]),
        path=path,
        text=text,
        _index=index,
    )
    case.packing_spec()  # every [packing] value checked now, not when a command first packs
    return case


# -- helpers --------------------------------------------------------------------------------------


def _check_keys(table: Mapping, allowed, where: str) -> None:
    unknown = [k for k in table if k not in allowed]
    if unknown:
        import difflib

        hint = difflib.get_close_matches(unknown[0], list(allowed), n=1)
        extra = f" (did you mean '{hint[0]}'?)" if hint else f" (allowed: {', '.join(sorted(allowed))})"
        raise CaseError(f"{where}: unknown key '{unknown[0]}'{extra}")


def _check_types(table: Mapping, schema: Mapping[str, tuple[type, ...]], where: str) -> None:
    for key, value in table.items():
        types = schema.get(key)
        if types is None:
            continue
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if not ok:
            kind = (
                " or ".join(t.__name__ for t in types)
                .replace("float", "number")
                .replace("int or number", "number")
            )
            kind = {"int": "an integer", "str": "a string", "bool": "a boolean (true or false)"}.get(
                kind, f"a {kind}"
            )
            raise CaseError(f"{where}: '{key}' = {value!r} must be {kind}")


def _sample_size(value, where: str) -> tuple[float, float]:
    if (
        len(value) != 2
        or not all(isinstance(v, _NUMBER) and not isinstance(v, bool) for v in value)
        or not all(math.isfinite(v) and v > 0 for v in value)
    ):
        raise CaseError(f"{where}: [sample] size={value!r} must be [Lx, Ly], two positive lengths in metres")
    return float(value[0]), float(value[1])


def _phase(name: str, spec, where: str, has_image: bool) -> Phase:
    at = f"{where}: phase '{name}'"
    if not isinstance(spec, dict):
        raise CaseError(f"{at}: must be a table [phases.{name}]")
    _check_keys(spec, _SCHEMA["phase"], at)
    _check_types(spec, _SCHEMA["phase"], at)
    for key in ("E", "nu", "K", "G", "density", "fraction"):
        if key in spec and not math.isfinite(spec[key]):
            raise CaseError(f"{at}: {key}={spec[key]} must be finite")

    given = [k for k in ("mineral", "E", "nu", "K", "G") if k in spec]
    void = spec.get("void", False)
    density = spec.get("density")
    if density is not None and not 0 < density <= DENSITY_MAX:
        raise CaseError(
            f"{at}: density={density!r} must be in (0, {DENSITY_MAX:g}] kg/m^3 (osmium, the densest "
            "element, is 22,590)"
        )

    if void:
        if given:
            raise CaseError(f"{at}: a void phase takes no moduli (remove '{given[0]}' or 'void')")
        K = G = 0.0
        source = "void"
    elif "mineral" in spec:
        if len(given) > 1:
            raise CaseError(f"{at}: give either 'mineral' or explicit moduli, not both ('{given[1]}')")
        try:
            mineral = get_mineral(spec["mineral"])
        except InputError as exc:
            raise CaseError(f"{at}: {exc}") from None
        K, G = mineral.K, mineral.G
        density = mineral.density if density is None else density
        source = f"mineral {mineral.name} ({mineral.source})"
    else:
        pairs = {frozenset(("E", "nu")), frozenset(("K", "G"))}
        if frozenset(given) not in pairs:
            have = ", ".join(given) if given else "nothing"
            raise CaseError(
                f"{at}: needs 'mineral', or 'E' and 'nu', or 'K' and 'G' (Pa), or 'void = true'; got {have}"
            )
        try:
            K, G = elastic.isotropic_KG(**{k: float(spec[k]) for k in given})
        except InputError as exc:
            raise CaseError(f"{at}: {exc}") from None
        if G <= 0 or K <= 0:
            raise CaseError(
                f"{at}: moduli must be positive (K={K:g}, G={G:g} Pa); use 'void = true' for pores"
            )
        _check_moduli(at, given, spec, K, G)
        source = f"case: {' and '.join(given)}"

    fraction = spec.get("fraction")
    if fraction is not None and not 0 <= fraction <= 1:
        raise CaseError(f"{at}: fraction={fraction} must be in [0, 1]")

    value, color = spec.get("value"), spec.get("color")
    if has_image:
        if (value is None) == (color is None):
            raise CaseError(
                f"{at}: give exactly one of 'value' (gray level / label) or 'color' (\"#RRGGBB\")"
            )
        if value is not None and value < 0:
            raise CaseError(f"{at}: value={value} must be >= 0")
        if color is not None and not _COLOR.match(color):
            raise CaseError(f'{at}: color={color!r} must be "#RRGGBB"')
    return Phase(
        name=name,
        K=float(K),
        G=float(G),
        density=None if density is None else float(density),
        void=bool(void),
        source=source,
        fraction=None if fraction is None else float(fraction),
        value=value,
        color=color.upper() if color else None,
    )


#: Range of a solid phase's moduli (Pa). Every material is inside it: diamond, the stiffest, has
#: K = 443 GPa and E ~ 1.1 TPa; soft gels have ~1 kPa. The bounds, PSCM and Mori-Tanaka estimates
#: multiply two moduli, which overflows a double beyond ~1e154 Pa (E = 1e155 gave NaN bounds).
MODULUS_RANGE = (1.0, 1e13)
#: Densest value accepted (kg/m^3): osmium, the densest element, is 22,590.
DENSITY_MAX = 1e5


def _check_moduli(at: str, given, spec, K: float, G: float) -> None:
    """The given moduli and the derived K, G of a solid phase must lie in :data:`MODULUS_RANGE`."""
    lo, hi = MODULUS_RANGE
    why = f"outside [{lo:g}, {hi:g}] Pa (diamond, the stiffest solid, has E ~ 1.1e12 Pa)"
    for key in given:
        if key != "nu" and not lo <= spec[key] <= hi:
            raise CaseError(f"{at}: {key}={spec[key]!r} is {why}")
    for key, value in (("K", K), ("G", G)):
        if not lo <= value <= hi:
            pair = ", ".join(f"{k}={spec[k]!r}" for k in given)
            raise CaseError(f"{at}: {pair} give {key}={value:.4g} Pa, {why}")


def _check_legend(phases: tuple[Phase, ...], where: str) -> None:
    seen: dict[object, str] = {}
    for p in phases:
        key = p.legend_key
        if key in seen:
            what = "value" if p.value is not None else "color"
            raise CaseError(f"{where}: phases '{seen[key]}' and '{p.name}' have the same {what} {key!r}")
        seen[key] = p.name


def _check_fractions(phases: tuple[Phase, ...], where: str) -> None:
    missing = [p.name for p in phases if p.fraction is None]
    if missing:
        raise CaseError(f"{where}: phase '{missing[0]}': 'fraction' is required when the case has no [image]")
    total = sum(p.fraction for p in phases)
    if abs(total - 1.0) > 1e-6:
        raise CaseError(f"{where}: phase fractions sum to {total:.6g}, not 1 (within 1e-6)")
