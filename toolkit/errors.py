"""Exceptions of the toolkit.

Every error a user can cause by bad input is an :class:`InputError` whose message is one line
naming what is wrong and where (file, phase, field). The CLI turns it into exit status 2.
"""

from __future__ import annotations

__all__ = [
    "ToolkitError",
    "ToolkitWarning",
    "InputError",
    "CaseError",
    "ImageError",
    "ImageTooLargeError",
    "OutputError",
    "PackingError",
    "CoefficientsError",
    "ParameterError",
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


class ImageTooLargeError(ImageError):
    """A phase image is wider or taller than the reader's limit without permission to read it.

    The message ends with how to give that permission, ``how``, spelled for where the limit came
    from: the API keyword (default), the case file key or the CLI option; a caller rewords it with
    :meth:`spelled`. Picklable (MPI broadcasts errors).
    """

    def __init__(self, name: str, width: int, height: int, limit: int, how: str = "allow_large=True"):
        super().__init__(name, width, height, limit, how)
        self.name, self.width, self.height, self.limit, self.how = name, width, height, limit, how

    def __str__(self) -> str:
        return (
            f"{self.name}: image is {self.width} x {self.height} pixels (width x height), more than"
            f" {self.limit} on a side; allow large images ({self.how}) to read it"
        )

    def spelled(self, how: str) -> ImageTooLargeError:
        """The same error, with the permission spelled ``how`` (e.g. ``"--allow-large"``)."""
        return type(self)(self.name, self.width, self.height, self.limit, how)


class OutputError(InputError):
    """An output cannot be written where asked: not a folder, not writable, an existing output
    without ``--overwrite``, or an input of the command. Raised before anything is computed."""


class PackingError(InputError):
    """A stored packing (file or group) is missing, unreadable, or breaks its layout: the message names
    the file, the dataset or attribute, and the first bad row."""


class CoefficientsError(InputError):
    """A bond-coefficients file (COEFFS.toml) or value is unreadable or out of range."""


class ParameterError(InputError):
    """An argument of an API function (a CLI option) is invalid: wrong type, not finite, out of range.

    The message is ``"<parameter>=<value> <requirement>"``; ``parameter``, ``value`` and
    ``requirement`` are kept so the CLI can name its own option (``--force-tol=0 must be ...``)
    and a case file its table and key (``case.toml: [packing] ftol=0 must be ...``).
    """

    def __init__(self, parameter: str, value, requirement: str):
        self.parameter, self.value, self.requirement = parameter, value, requirement
        super().__init__(f"{parameter}={value!r} {requirement}")

    def __reduce__(self):  # picklable (MPI broadcasts errors from rank 0)
        return type(self), (self.parameter, self.value, self.requirement)


class EngineError(ToolkitError):
    """LAMMPS failed; the message quotes the failing deck line where known."""


class ConvergenceError(ToolkitError):
    """An iterative solve or relaxation stopped before reaching its tolerance."""


class ToolkitWarning(UserWarning):
    """Base class of the toolkit's warnings: messages for the user, printed on one line by the CLI."""


class CacheWarning(ToolkitWarning):
    """A cache entry was damaged: it was moved aside (the message names it and what was wrong) and is
    computed again."""
