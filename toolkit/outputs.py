"""Check an output file before anything is read or computed: never write over an input, never
replace an existing file unless asked (``--overwrite``), and fail at once on an unusable place."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterable
from pathlib import Path

from .errors import OutputError
from .inputs import path_reason

__all__ = ["check_output"]


def _same_file(a, b) -> bool:
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):  # either does not exist (or cannot be looked at): not the same
        return False


def check_output(path, inputs: Iterable = (), *, overwrite: bool = False, flag: str = "--overwrite") -> Path:
    """Validate the output file ``path``; raise :class:`~toolkit.errors.OutputError` with one line.

    Parameters
    ----------
    path : path-like
        The file to be written (atomically: a temporary name, then a rename).
    inputs : iterable of path-like
        The command's input files. ``path`` must not be one of them, by any name: the same path,
        a symlink to it or a hard link (:func:`os.path.samefile`). Refused even with ``overwrite``.
    overwrite : bool
        Allow replacing an existing file (never a folder, never an input).
    flag : str
        How the user gives ``overwrite``, for the message.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    out = Path(path)
    for src in inputs:
        if _same_file(out, src):
            raise OutputError(f"{out}: is the input file {src}; write the output to another file")
    try:
        mode = os.stat(out).st_mode
    except FileNotFoundError:
        mode = None
    except (OSError, ValueError) as exc:
        reason = path_reason(exc) if isinstance(exc, OSError) else "invalid file name"
        raise OutputError(f"{out}: cannot write output: {reason}") from None
    if mode is not None and stat.S_ISDIR(mode):
        raise OutputError(f"{out}: cannot write output: is a folder; give a file name")
    if (mode is not None or os.path.lexists(out)) and not overwrite:
        raise OutputError(f"{out}: exists; use {flag} to replace it")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{out}: cannot write output: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: cannot write output: folder {parent} is not writable")
    return out
