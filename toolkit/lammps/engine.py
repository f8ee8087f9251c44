"""The LAMMPS engine: the only module of the toolkit that imports ``lammps``.

Loading
-------
The PyPI ``lammps`` wheel links ``libmpi.so.12``, which the ``mpich`` wheel installs in the
environment's ``lib/`` folder, outside the dynamic loader's search path: a bare ``import lammps``
fails there. ``mpi4py`` loads the same MPICH library when ``mpi4py.MPI`` is imported, after which
the wheel's liblammps resolves it. :func:`load_lammps` does exactly that, once.

Running
-------
:class:`Engine` wraps one ``lammps.lammps`` instance as a context manager. Deck lines are sent one
at a time, so a LAMMPS error becomes an :class:`~toolkit.errors.EngineError` that quotes the deck,
the line number and the line that failed, with LAMMPS's own message.

Every MPI rank runs the same driver and the same commands; LAMMPS distributes the atoms.

File names
----------
No path of the user's ever enters a LAMMPS command. :meth:`Engine.run_deck` runs a deck with
the deck's folder as working directory, as ``cd FOLDER && lmp -in deck`` (the run folder's
``run_lmp.sh``) does, and the decks name their files relative to it (``read_data ${data}`` with
``data = packing.data``). Quoting cannot make an arbitrary path safe, measured with LAMMPS
2025.7.22: ``${data}`` splits at spaces after substitution; ``read_data "${data}"`` is not
substituted at all (LAMMPS leaves ``$`` inside quotes alone; only commands such as ``include``
and ``print`` substitute their quoted argument themselves); and LAMMPS rewrites the non-ASCII
characters of an input line to ASCII look-alikes (``utils::utf8_subst``: ``ü`` comes out as a
stray byte), so ``read_data "/my run ü/packing.data"`` names a file that does not exist.
Values of ``-var`` variables given to :meth:`Engine.run_deck` must therefore be one printable
ASCII word (:func:`word_problem`); it refuses anything else.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.errors import EngineError, InputError

__all__ = [
    "REQUIRED_STYLES",
    "Engine",
    "StyleCheck",
    "check_styles",
    "deck_lines",
    "load_lammps",
    "mpi_comm",
    "versions",
    "word_problem",
    "working_directory",
]

log = logging.getLogger(__name__)

#: Styles every toolkit deck relies on, as (category, style) pairs for ``lammps.has_style``.
REQUIRED_STYLES: tuple[tuple[str, str], ...] = (
    ("atom", "bpm/sphere"),
    ("bond", "bpm/rotational"),
    ("pair", "granular"),
    ("pair", "gran/hooke"),
    ("pair", "zero"),
    ("fix", "nve/bpm/sphere"),
    ("fix", "enforce2d"),
    ("fix", "deform"),
    ("fix", "viscous"),
    ("fix", "viscous/sphere"),
    ("compute", "stress/atom"),
)

DEFAULT_CMDARGS = ("-nocite", "-log", "none", "-screen", "none")


@functools.cache
def load_lammps():
    """Import and return the ``lammps`` module (MPI loaded first, see module notes).

    Raises
    ------
    EngineError
        When mpi4py or the LAMMPS wheel cannot be imported; the message says which and why.
    """
    try:
        from mpi4py import MPI  # noqa: F401  (loads libmpi.so.12 for liblammps)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise EngineError(f"cannot import mpi4py ({exc}); install the 'mpich' and 'mpi4py' wheels") from exc
    try:
        import lammps
    except (ImportError, OSError) as exc:  # pragma: no cover - depends on the environment
        raise EngineError(
            f"cannot load the LAMMPS Python module ({exc}); install 'lammps==2025.7.22.*'"
        ) from exc
    return lammps


def mpi_comm():
    """The world communicator (mpi4py), loading MPI the same way as LAMMPS does."""
    load_lammps()
    from mpi4py import MPI

    return MPI.COMM_WORLD


def deck_lines(text: str) -> list[tuple[int, str]]:
    """Split a LAMMPS deck into (line number, command) pairs, as LAMMPS reads a file.

    A line whose last printable character is ``&`` continues on the next one, even when the ``&``
    ends a comment (LAMMPS joins lines before it strips comments: ``a # note &`` swallows the next
    line); comments (``#`` outside quotes) and blank lines are then dropped. The line number is
    that of the command's first line (1-based).
    """
    out: list[tuple[int, str]] = []
    pending: list[str] = []
    start = 0
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip()
        if not pending:
            start = number
        if line.endswith("&"):
            pending.append(line[:-1])
            continue
        pending.append(line)
        command = _strip_comment(" ".join(part.strip() for part in pending)).strip()
        pending = []
        if command:
            out.append((start, command))
    if pending:
        command = _strip_comment(" ".join(part.strip() for part in pending)).strip()
        if command:
            out.append((start, command))
    return out


def word_problem(value: object) -> str | None:
    """Why ``value`` cannot be one argument of a LAMMPS command as it is, or None if it can.

    One printable ASCII word: LAMMPS splits at white space, ends the line at ``#``, takes quotes
    as delimiters and rewrites non-ASCII characters (see the module notes).
    """
    text = str(value)
    if not text:
        return "is empty"
    if any(c.isspace() for c in text):
        return "has white space"
    if not (text.isascii() and text.isprintable()):
        return "has a non-ASCII or non-printable character"
    bad = sorted(set(text) & set("\"'#"))
    if bad:
        return f"has {bad[0]!r}"
    return None


@contextlib.contextmanager
def working_directory(folder: str | os.PathLike) -> Iterator[Path]:
    """Change the process's working directory to ``folder`` for the block, then back.

    The way back is kept as an open descriptor of the current directory, so it works even when that
    directory was renamed meanwhile. The working directory is process-wide: nothing else in the
    toolkit runs while a deck does (one thread; every MPI rank changes its own process's), except
    a signal handler, which runs between two LAMMPS commands: it must not use relative paths
    (``rve-toolkit run``'s Ctrl-C handler under MPI resolves its checkpoint path beforehand).

    Raises
    ------
    InputError
        ``folder`` cannot be entered (the message names it and why).
    """

    flags = getattr(os, "O_PATH", os.O_RDONLY) | getattr(os, "O_DIRECTORY", 0)
    back = os.open(".", flags)
    try:
        try:
            os.chdir(folder)
        except OSError as exc:
            raise InputError(f"{folder}: cannot run a deck in this folder ({exc.strerror})") from exc
        try:
            yield Path(folder)
        finally:
            os.fchdir(back)
    finally:
        os.close(back)


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            return line[:i]
    return line


class Engine:
    """One LAMMPS instance, used as a context manager.

    Parameters
    ----------
    comm : mpi4py communicator, optional
        Communicator LAMMPS runs on (default ``MPI.COMM_WORLD``). All its ranks must make the same
        calls in the same order.
    cmdargs : sequence of str, optional
        LAMMPS command-line arguments; default silences the log and screen.

    Examples
    --------
    >>> with Engine() as lmp:                       # doctest: +SKIP
    ...     lmp.commands(["units si", "dimension 2"])
    ...     lmp.run_deck(Path("load.lmp"), variables={"strain": 1e-4})
    """

    def __init__(self, comm=None, cmdargs: Sequence[str] = DEFAULT_CMDARGS):
        lammps = load_lammps()
        self.comm = comm if comm is not None else mpi_comm()
        try:
            self.lmp = lammps.lammps(comm=self.comm, cmdargs=list(cmdargs))
        except Exception as exc:  # LAMMPS raises plain Exception
            raise EngineError(f"LAMMPS failed to start: {_lammps_message(exc)}") from exc
        self._where = "<command>"

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> Engine:
        return self

    def __exit__(self, kind, value, tb) -> None:
        from toolkit.mpi.ranks import is_shared

        if value is not None and self.size > 1 and not is_shared(value):
            # an error of this rank alone (a LAMMPS Error::one): closing LAMMPS may wait for the
            # other ranks, which are still inside a LAMMPS command; the CLI aborts every rank
            return
        self.close()

    def close(self) -> None:
        if getattr(self, "lmp", None) is not None:
            self.lmp.close()
            self.lmp = None

    # -- commands --------------------------------------------------------------------------
    @property
    def rank(self) -> int:
        return self.comm.Get_rank()

    @property
    def size(self) -> int:
        return self.comm.Get_size()

    def command(self, line: str, *, where: str | None = None) -> None:
        """Run one LAMMPS command; on failure raise EngineError quoting ``where`` and the line."""
        try:
            self.lmp.command(line)
        except Exception as exc:
            error = EngineError(f"{where or self._where}: LAMMPS error in '{line}': {_lammps_message(exc)}")
            if not isinstance(exc, load_lammps().MPIAbortException):
                # LAMMPS's collective errors (Error::all) are raised by every rank at this command;
                # an MPIAbortException (Error::one) is this rank's alone: not shared, so the CLI
                # ends every rank (toolkit.mpi.ranks.report_error)
                from toolkit.mpi.ranks import mark_shared

                mark_shared(error)
            raise error from exc

    def commands(self, lines: Iterable[str], *, where: str = "<commands>") -> None:
        """Run several commands in order."""
        for line in lines:
            self.command(line, where=where)

    def run_deck(self, deck: str | os.PathLike, *, variables: dict[str, object] | None = None) -> None:
        """Run a deck file line by line in its own folder after defining ``variables`` (as ``-var``).

        What ``cd DECK_FOLDER && lmp -in DECK -var NAME VALUE ...`` does: index-style variables are
        defined first, so the deck's own ``variable ... index ...`` defaults are overridden exactly
        as with ``-var``, and the file names in the deck (``read_data``, ``include``...) are
        relative to the deck's folder (the working directory while the deck runs, see the module
        notes), so a folder with spaces or non-ASCII characters never enters a LAMMPS command.

        Raises
        ------
        InputError
            A value in ``variables`` is not one printable ASCII word (:func:`word_problem`): pass
            file names relative to the deck's folder.
        EngineError
            LAMMPS failed on a line (the message names the deck, the line number and the line).
        """
        path = Path(deck)
        values = {name: str(value) for name, value in (variables or {}).items()}
        for name, value in values.items():
            problem = word_problem(value)
            if problem:
                raise InputError(
                    f"{path.name}: -var {name}={value!r} must be one word of printable ASCII ({problem}); "
                    "name files relative to the deck's folder"
                )
        text = path.read_text()
        with working_directory(path.parent):
            for name, value in values.items():
                self.command(f"variable {name} index {value}", where=f"{path.name} (-var {name})")
            for number, line in deck_lines(text):
                self.command(line, where=f"{path.name}:{number}")

    # -- queries ---------------------------------------------------------------------------
    def has_style(self, category: str, name: str) -> bool:
        return bool(self.lmp.has_style(category, name))

    def version(self) -> int:
        return int(self.lmp.version())

    def thermo(self, keyword: str) -> float:
        return float(self.lmp.get_thermo(keyword))

    # -- state: typed accessors (stage code never touches the raw LAMMPS object) -------------
    @property
    def timestep(self) -> int:
        """The current timestep number (``ntimestep``)."""
        return int(self.lmp.extract_global("ntimestep"))

    def natoms(self) -> int:
        """Atoms in the whole system (every rank)."""
        return int(self.lmp.get_natoms())

    def nlocal(self) -> int:
        """Atoms owned by this rank."""
        return int(self.lmp.extract_global("nlocal"))

    def nghost(self) -> int:
        """Ghost atoms this rank holds."""
        return int(self.lmp.extract_global("nghost"))

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """The simulation box: (lo, hi), each (x, y, z)."""
        lo, hi = self.lmp.extract_box()[:2]
        return np.asarray(lo, float), np.asarray(hi, float)

    def subdomain(self) -> tuple[np.ndarray, np.ndarray]:
        """This rank's sub-domain: (lo, hi), each (x, y, z)."""
        lo = self.lmp.extract_global("sublo")
        hi = self.lmp.extract_global("subhi")
        return np.asarray(lo[:3], float), np.asarray(hi[:3], float)

    def variable(self, name: str) -> float:
        """The value of an equal-style variable."""
        return float(self.lmp.extract_variable(name))

    def atom_array(self, name: str, *, rows: int | None = None, dim: int | None = None) -> np.ndarray:
        """A per-atom property as a numpy view (writable: it is LAMMPS's own memory).

        ``rows``: how many rows to expose (``nlocal + nghost`` for ghosts too; default LAMMPS's
        own, the local atoms); ``dim``: columns of a vector property (3 for ``x``).
        """
        kwargs = {} if rows is None else {"nelem": rows}
        if dim is not None:
            kwargs["dim"] = dim
        return self.lmp.numpy.extract_atom(name, **kwargs)

    def create_atoms(self, ids: Sequence[int], types: Sequence[int], xyz: Sequence[float]) -> None:
        """Create atoms with these IDs, types and flat (x, y, z) coordinates (each rank its own)."""
        self.lmp.create_atoms(len(ids), list(ids), list(types), list(xyz))

    def compute_per_atom(self, compute_id: str) -> np.ndarray | None:
        """A per-atom array compute (e.g. ``stress/atom``) as a numpy view; None with no local atoms."""
        lammps = load_lammps()
        return self.lmp.numpy.extract_compute(compute_id, lammps.LMP_STYLE_ATOM, lammps.LMP_TYPE_ARRAY)

    def compute_vector(self, compute_id: str) -> np.ndarray:
        """A global vector compute (e.g. ``pressure ... virial``) as a numpy array."""
        lammps = load_lammps()
        return np.asarray(
            self.lmp.numpy.extract_compute(compute_id, lammps.LMP_STYLE_GLOBAL, lammps.LMP_TYPE_VECTOR)
        )

    def fix_per_atom(self, fix_id: str) -> np.ndarray:
        """A per-atom array of a fix (e.g. ``store/state`` of the reference) as a numpy view."""
        lammps = load_lammps()
        return self.lmp.numpy.extract_fix(fix_id, lammps.LMP_STYLE_ATOM, lammps.LMP_TYPE_ARRAY)

    # -- accessors for toolkit.dem (helper "dem" adds here) ----------------------------------
    def local_ids(self) -> np.ndarray:
        """Atom IDs of this rank's own atoms, in LAMMPS's local order: (nlocal,) int64 (a copy)."""
        n = self.nlocal()
        if not n:
            return np.zeros(0, np.int64)
        return np.array(self.lmp.numpy.extract_atom("id", nelem=n)[:n], np.int64)

    def set_planar_state(self, xy: np.ndarray, theta: np.ndarray) -> None:
        """Place this rank's own atoms: positions x, y (m) and rotations about z (rad), local order.

        Writes ``x`` (z unchanged) and ``quat`` = (cos theta/2, 0, 0, sin theta/2) of the first
        ``nlocal`` atoms in LAMMPS's memory; ghost atoms follow at the next ``run`` (its setup
        exchanges and communicates them). Not collective.

        Raises
        ------
        InputError
            ``xy`` is not (nlocal, 2) or ``theta`` not (nlocal,), or a value is not finite.
        """
        n = self.nlocal()
        xy = np.asarray(xy, float)
        theta = np.asarray(theta, float)
        if xy.shape != (n, 2) or theta.shape != (n,):
            raise InputError(
                f"set_planar_state: positions {xy.shape} and rotations {theta.shape} must be ({n}, 2) "
                f"and ({n},), this rank's atoms"
            )
        if not (np.isfinite(xy).all() and np.isfinite(theta).all()):
            raise InputError("set_planar_state: positions and rotations must be finite")
        if not n:
            return
        x = self.lmp.numpy.extract_atom("x", nelem=n, dim=3)
        x[:n, 0:2] = xy
        quat = self.lmp.numpy.extract_atom("quat", nelem=n, dim=4)
        quat[:n, 0] = np.cos(0.5 * theta)
        quat[:n, 1:3] = 0.0
        quat[:n, 3] = np.sin(0.5 * theta)

    # -- accessors for toolkit.packing (helper "packing" adds here) --------------------------


def _lammps_message(exc: BaseException) -> str:
    """LAMMPS's own error text on one line, without the source location suffix."""
    raw = str(getattr(exc, "message", None) or exc).strip()  # MPIAbortException keeps .message
    text = raw.splitlines()[0] if raw else type(exc).__name__
    if text.startswith("ERROR: "):
        text = text[len("ERROR: ") :]
    one = re.match(r"ERROR on proc (\d+): (.*)$", text)  # Error::one: raised on that rank only
    if one:
        text = f"{one.group(2)} [LAMMPS rank {one.group(1)}]"
    if " (src/" in text:
        text = re.sub(r" \(src/[^)]*\)", "", text)
    return text


@dataclass(frozen=True)
class StyleCheck:
    """Result of :func:`check_styles`: which required styles the LAMMPS build has."""

    present: tuple[tuple[str, str], ...]
    missing: tuple[tuple[str, str], ...]

    @property
    def ok(self) -> bool:
        return not self.missing


def check_styles(engine: Engine, required: Sequence[tuple[str, str]] = REQUIRED_STYLES) -> StyleCheck:
    """Check that the LAMMPS build behind ``engine`` has every style in ``required``."""
    present, missing = [], []
    for category, name in required:
        (present if engine.has_style(category, name) else missing).append((category, name))
    return StyleCheck(tuple(present), tuple(missing))


def _dist_version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"


def versions(engine: Engine | None = None) -> dict[str, object]:
    """Versions of the toolkit, LAMMPS and the MPI library, and the rank count."""
    from toolkit import __version__

    load_lammps()
    from mpi4py import MPI

    info: dict[str, object] = {
        "toolkit": __version__,
        "lammps_wheel": _dist_version("lammps"),
        "mpi4py": __import__("mpi4py").__version__,
        "mpi_library": MPI.Get_library_version().strip().splitlines()[0],
        "mpi_ranks": MPI.COMM_WORLD.Get_size(),
    }
    if engine is not None:
        info["lammps"] = engine.version()
        info["lammps_packages"] = list(engine.lmp.installed_packages)
    return info
