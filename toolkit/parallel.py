"""Which MPI rank this process is, without loading MPI.

The CLI must know whether it may print before any LAMMPS or mpi4py import (commands such as
``pscm`` never load MPI). Launchers export the rank: MPICH's Hydra ``PMI_RANK``, Open MPI
``OMPI_COMM_WORLD_RANK``, PMIx ``PMIX_RANK``, Slurm ``SLURM_PROCID``.
"""

from __future__ import annotations

import os
import sys

__all__ = ["launcher_rank", "is_root", "say", "under_mpi", "root_only"]

_RANK_VARS = ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMIX_RANK", "SLURM_PROCID")


def launcher_rank() -> int:
    """This process's rank as told by the MPI launcher (0 when not launched under MPI)."""
    if "mpi4py.MPI" in sys.modules:
        return sys.modules["mpi4py.MPI"].COMM_WORLD.Get_rank()
    for var in _RANK_VARS:
        value = os.environ.get(var)
        if value is not None and value.isdigit():
            return int(value)
    return 0


def is_root() -> bool:
    return launcher_rank() == 0


def say(*args, file=None, **kwargs) -> None:
    """``print`` on rank 0 only."""
    if is_root():
        print(*args, file=file or sys.stdout, flush=True, **kwargs)


def under_mpi() -> bool:
    """True when started by an MPI launcher (or MPI is already loaded)."""
    return "mpi4py.MPI" in sys.modules or any(var in os.environ for var in _RANK_VARS)


def root_only(fn, comm=None):
    """``fn()`` evaluated on rank 0 only; every rank gets its value (or raises its exception).

    Collective: every rank of the communicator must call it, in the same order.

    For reading inputs once (a case file, a phase image) and sharing them: ranks never read the
    same file side by side, and a bad input raises the same error on every rank. Without MPI (and
    no ``comm``) it is just ``fn()``.
    """
    if comm is None:
        if not under_mpi():
            return fn()
        from .engine import mpi_comm

        comm = mpi_comm()
    if comm.Get_size() == 1:
        return fn()
    value = error = None
    if comm.Get_rank() == 0:
        try:
            value = fn()
        except Exception as exc:  # shared, then raised on every rank
            error = exc
    value, error = comm.bcast((value, error), root=0)
    if error is not None:
        raise error
    return value
