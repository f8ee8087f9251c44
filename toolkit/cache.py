"""The toolkit's cache of derived data (bonded packings) and its damaged entries.

A cache entry is never the user's fault: one that cannot be read back (a truncated file after a
full disk or a kill, garbage bytes, arrays of the wrong shape, NaN, a key that is not the one its
name stands for) is moved aside to ``NAME.corrupt-YYYYmmddTHHMMSS`` (kept for a post-mortem, no
longer found under its name), a :class:`~toolkit.errors.CacheWarning` names the file and what was
wrong, and the caller computes the entry again as if it had never been cached.
"""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path

from toolkit.errors import CacheWarning

__all__ = ["cache_dir", "CorruptEntry", "DAMAGE", "read_entry", "set_aside"]


class CorruptEntry(Exception):
    """Raised by a cache reader: the entry is damaged (the message says how)."""


#: what a reader raises on a damaged entry (h5py raises OSError, KeyError, ValueError, TypeError;
#: :class:`~toolkit.errors.PackingError` is a ValueError)
DAMAGE = (CorruptEntry, OSError, KeyError, ValueError, TypeError)


def cache_dir() -> Path:
    """Where cached entries live: ``$RVE_TOOLKIT_CACHE`` or ``~/.cache/rve-toolkit``."""
    return Path(os.environ.get("RVE_TOOLKIT_CACHE") or Path.home() / ".cache" / "rve-toolkit")


def read_entry(path: Path, read, comm=None, *, collective: bool = False):
    """``read(path)`` of a cache entry; ``None`` when there is none, or it was damaged (set aside).

    Parameters
    ----------
    path : Path
    read : callable
        Reads the entry; raises one of :data:`DAMAGE` when it is damaged.
    comm : MPI communicator, optional
        Every rank calls this (collective) and takes the same decision.
    collective : bool
        False: rank 0 reads and shares the value (small entries). True: every rank calls
        ``read`` (e.g. :func:`toolkit.packing.store.load_packing`, which reads per-rank blocks),
        which must then raise on all ranks or none.
    """
    from toolkit.mpi.ranks import root_only
    from toolkit.packing.check import one_line

    def attempt():
        if not path.is_file():
            return None, None
        try:
            return read(path), None
        except DAMAGE as exc:
            return None, one_line(exc)

    value, problem = attempt() if collective else root_only(attempt, comm)
    if problem is not None:
        set_aside(path, problem, comm)
    return value


def set_aside(path: Path, problem: str, comm=None) -> Path | None:
    """Move the damaged entry ``path`` aside (rank 0) and warn once, naming it and ``problem``.

    Collective over ``comm``. Returns the new name (None when it could not be moved: the entry is
    then simply overwritten by the recomputed one).
    """
    from toolkit.mpi.ranks import root_only

    def move():
        aside = path.with_name(f"{path.name}.corrupt-{time.strftime('%Y%m%dT%H%M%S')}")
        k = 1
        while aside.exists():
            aside, k = path.with_name(f"{path.name}.corrupt-{time.strftime('%Y%m%dT%H%M%S')}-{k}"), k + 1
        try:
            os.replace(path, aside)
        except OSError as exc:
            return None, f"could not move it aside ({exc.strerror or exc})"
        return aside, f"moved it to {aside.name}"

    aside, done = root_only(move, comm)
    warnings.warn(
        f"cache entry {path} is damaged ({problem}); {done}, computing it again", CacheWarning, stacklevel=3
    )
    return aside
