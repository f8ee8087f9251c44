"""The ``rve-toolkit`` command line (also ``python -m toolkit``): a thin layer over :mod:`toolkit.api`.

Exit status: 0 success, 1 a check failed or the engine failed, 2 bad input (one line on stderr
naming what is wrong and where).

This module holds :func:`main` and how an error becomes that one line and exit status, under MPI
too (:mod:`toolkit.mpi.ranks`); the arguments are in :mod:`toolkit.cli.parser`, the commands in
:mod:`toolkit.cli.commands`, the printed tables in :mod:`toolkit.cli.format`.
"""

from __future__ import annotations

import logging
import sys
import warnings
from collections.abc import Sequence

from toolkit.cli.parser import UsageError, build_parser
from toolkit.errors import EngineError, InputError, ParameterError, ToolkitError, ToolkitWarning
from toolkit.mpi.ranks import abort_on_uncaught, is_root, open_error_channel, report_error, under_mpi

__all__ = ["main"]


def _as_option(exc: InputError, args) -> str:
    """The message of ``exc``; a bad API argument given as an option is named as that option."""
    if isinstance(exc, ParameterError) and getattr(args, exc.parameter, None) is not None:
        return f"--{exc.parameter.replace('_', '-')}={exc.value!r} {exc.requirement}"
    return str(exc)


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    if is_root():
        print(f"rve-toolkit: warning: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        if is_root():
            print(f"rve-toolkit: error: {exc}", file=sys.stderr)
        return 2
    # under MPI only rank 0 prints: the other ranks log nothing below an error (each rank runs the
    # same calls, so --verbose would print every line once per rank)
    level = logging.INFO if args.verbose else logging.WARNING
    logging.basicConfig(level=level if is_root() else logging.ERROR, format="%(name)s: %(message)s")
    # the toolkit's own warnings (e.g. a phase with no pixels) are one-line messages for the user
    warnings.showwarning = _one_line_warning
    warnings.simplefilter("always", ToolkitWarning)
    if under_mpi():  # an uncaught exception (a bug) on one rank must not leave the others waiting
        abort_on_uncaught()
        open_error_channel()  # collective: every rank starts here
    try:
        return int(args.func(args) or 0)
    except InputError as exc:  # under MPI, an error only this rank holds ends every rank
        return report_error(f"rve-toolkit {args.command}: error: {_as_option(exc, args)}", exc, 2)
    except (EngineError, ToolkitError) as exc:
        return report_error(f"rve-toolkit {args.command}: {type(exc).__name__}: {exc}", exc, 1)
    except KeyboardInterrupt:
        if is_root():
            print(f"rve-toolkit {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
