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
    "PackingError",
    "CoefficientsError",
    "EngineError",
    "ConvergenceError",
    "CacheWarning",
]


class ToolkitError(Exception):
    """Base class of all toolkit errors."""


class InputError(ToolkitError, ValueError):
    """Bad user input: a file, a case, a parameter. The message is one line."""


class CaseError(InputError):
    """A case file (TOML) is malformed or has an invalid value."""


class ImageError(InputError):
    """A phase image cannot be read or does not match its legend."""


class PackingError(InputError):
    """A stored packing (file or group) is missing, unreadable, or breaks its layout: the message names
    the file, the dataset or attribute, and the first bad row."""


class CoefficientsError(InputError):
    """A bond-coefficients file (COEFFS.toml) or value is unreadable or out of range."""


class EngineError(ToolkitError):
    """LAMMPS failed; the message quotes the failing deck line where known."""


class ConvergenceError(ToolkitError):
    """An iterative solve or relaxation stopped before reaching its tolerance."""


class ToolkitWarning(UserWarning):
    """Base class of the toolkit's warnings: messages for the user, printed on one line by the CLI."""


class CacheWarning(ToolkitWarning):
    """A cache entry was damaged: it was moved aside (the message names it and what was wrong) and is
    computed again."""
