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
    "ParameterError",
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
