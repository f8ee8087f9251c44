"""The run folder: what a standalone ``lmp -in load.lmp`` needs, written for the driver to run too.

:func:`write_run_folder` writes the decks ``load.lmp`` and ``relax*.lmp`` (from the templates of
:mod:`toolkit.lammps.decks`), the generated ``system.lmp`` (:func:`toolkit.dem.dynamics.system_settings`),
the data file ``packing.data`` and ``run_lmp.sh``, the six standalone runs of the load cases. A fresh
``lmp -in load.lmp`` of any one case (plain damped relaxation) gives the stress of the driver's
``coarse=0`` relaxation to round-off, and of its default, coarse-corrected one within the tolerance
(``tests/unit/lammps/test_decks.py``; a slow, staged one in ``tests/integration/test_hard_cases.py``).
:func:`temporary_folder` and :func:`remove_folder` make and remove the run folder a caller does not
keep. Its own module because the folder is a file format (``load --out`` keeps it, the checkpoint
and ``--resume`` rely on it), written once, independently of how the driver then runs it.

Under MPI the dynamics are planned by every rank on its block, the data file is streamed through
rank 0, which writes the small files; an error on rank 0 is raised on every rank.
"""

from __future__ import annotations

import os
import shlex
import shutil
import tempfile
from pathlib import Path

from toolkit.calibration.coefficients import Coefficients
from toolkit.dem import dynamics
from toolkit.dem.protocol import LoadProtocol, strains
from toolkit.dem.stress import CASES
from toolkit.lammps import decks
from toolkit.lammps.datafile import write_data
from toolkit.mpi import blocks, reduce
from toolkit.packing.model import Packing

__all__ = ["RUN_FOLDER_FILES", "write_run_folder", "temporary_folder", "remove_folder"]


def _agree(error: BaseException | None, comm, what: str) -> None:
    """Raise ``error`` of rank 0 (failing to ``what``) on every rank: same class and message."""
    blocks.raise_together(error, comm)


#: the files :func:`write_run_folder` writes (what ``load --out`` refuses to replace without --overwrite)
RUN_FOLDER_FILES = (
    "system.lmp",
    "load.lmp",
    "relax.lmp",
    "relax_stage.lmp",
    "relax_start.lmp",
    "relax_finish.lmp",
    "packing.data",
    "run_lmp.sh",
)


def write_run_folder(
    folder: str | os.PathLike,
    packing: Packing,
    coefficients: Coefficients,
    protocol: LoadProtocol,
    *,
    comm=None,
    operator=None,
):
    """Write load.lmp, relax.lmp (+ relax_start, relax_stage), packing.data, system.lmp, run_lmp.sh.

    Collective with ``comm`` of more than one rank (every rank calls it; a whole packing is
    distributed first): the dynamics are planned together, the data file is streamed through
    rank 0 (:func:`~toolkit.lammps.datafile.write_data`), rank 0 writes the small files, and an
    error on rank 0 is raised on every rank. Without ``comm`` the caller writes everything.

    ``operator``: the static solver's operator of this packing and coefficients, if there is one
    (:func:`~toolkit.dem.dynamics.system_settings` plans with it instead of assembling again).

    Returns the :class:`~toolkit.dem.dynamics.Dynamics` used (the same on every rank).
    """
    packing = blocks.distribute(packing, comm)
    comm = comm if packing.part is not None else None
    root = reduce.is_root(comm)
    folder = Path(folder)
    error = None
    # the settings first: a bad input (coefficients missing a phase) leaves no folder behind
    settings, dyn = dynamics.system_settings(packing, coefficients, protocol, comm=comm, operator=operator)
    if root:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except Exception as exc:  # noqa: BLE001 - every rank must hear of it
            error = exc
    _agree(error, comm, "create the run folder")
    write_data(folder / "packing.data", packing, comm=comm)
    if root:
        try:
            _write_decks(folder, settings, protocol)
        except Exception as exc:  # noqa: BLE001
            error = exc
    _agree(error, comm, "write the run folder")
    return dyn


def _write_decks(folder: Path, settings, protocol: LoadProtocol) -> None:
    (folder / "system.lmp").write_text(decks.render_system(settings))
    deck = decks.render_deck(
        "load",
        tol=protocol.tol,
        force_tol=protocol.force_tol,
        check=protocol.check,
        max_steps=protocol.step_limit,
        strain=protocol.strain,
    )
    (folder / "load.lmp").write_text(deck)
    (folder / "relax.lmp").write_text(decks.template_path("relax").read_text())
    (folder / "relax_stage.lmp").write_text(decks.template_path("relax_stage").read_text())
    for name in ("relax_start", "relax_finish"):
        (folder / f"{name}.lmp").write_text(decks.template_path(name).read_text())
    lines = [
        "#!/bin/sh",
        "# the relaxations toolkit.dem ran, with the wheel's lmp executable: plain damped dynamics,",
        "# without the driver's coarse-scale corrections (the same stress within the tolerance)",
        'cd "$(dirname "$0")"',
    ]
    for case in CASES:
        for e in strains(protocol):
            lines.append(
                shlex.join(
                    ["lmp", "-in", "load.lmp", "-var", "case", case, "-var", "strain", f"{e:.17g}"]
                    + ["-log", f"log.{case}{e:+.0e}.lammps"]
                )
            )
    (folder / "run_lmp.sh").write_text("\n".join(lines) + "\n")


def temporary_folder(comm) -> Path:
    """A new temporary run folder, made by rank 0, its path on every rank (collective).

    An error making it on rank 0 is raised on every rank.
    """
    folder, error = None, None
    if reduce.is_root(comm):
        try:
            folder = Path(tempfile.mkdtemp(prefix="rve-load-"))
        except Exception as exc:  # noqa: BLE001 - every rank must hear of it
            error = exc
    _agree(error, comm, "create a temporary run folder")
    return Path(reduce.broadcast(str(folder) if reduce.is_root(comm) else None, comm))


def remove_folder(folder: Path, comm) -> None:
    """Remove a temporary run folder on rank 0 (no collective: also for an error of one rank)."""
    if reduce.is_root(comm):
        shutil.rmtree(folder, ignore_errors=True)
