"""Exceptions of the toolkit.

Every error a user can cause by bad input is an :class:`InputError` whose message is one line
naming what is wrong and where (file, phase, field). The CLI turns it into exit status 2.
"""

__all__ = [
    "ToolkitError",
    "ToolkitWarning",
    "InputError",
    "CaseError",
    "ImageError",
    "OutputError",
    "EngineError",
    "ConvergenceError",
]


class ToolkitError(Exception):
    """Base class of all toolkit errors."""


class InputError(ToolkitError, ValueError):
    """Bad user input: a file, a case, a parameter. The message is one line."""


class CaseError(InputError):
    """A case file (TOML) is malformed or has an invalid value."""


class ImageError(InputError):
    """A phase image cannot be read or does not match its legend."""


class OutputError(InputError):
    """An output cannot be written where asked: not a folder, not writable, an existing output
    without ``--overwrite``, or an input of the command. Raised before anything is computed."""


class EngineError(ToolkitError):
    """LAMMPS failed; the message quotes the failing deck line where known."""


class ConvergenceError(ToolkitError):
    """An iterative solve or relaxation stopped before reaching its tolerance."""


class ToolkitWarning(UserWarning):
    """Base class of the toolkit's warnings: messages for the user, printed on one line by the CLI."""
