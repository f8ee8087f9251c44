"""Will a run fit in memory? An estimate of the peak memory per rank against N, checked up front.

The estimate bounds the peaks measured on whole runs (docs/performance.md, "Cost growth" and "One
million disks"): 143 MiB at 4k disks on 1 rank, 156 / 222 MiB per rank at 16k / 64k on 2 ranks
(measured with the damped-dynamics loading), and 5,385 MiB per rank for the whole ``run`` of
1,000,000 disks on 2 ranks (2026-12-18, the static solver; the peak is the calibration's static
solves on the run's own packing, ~3.4 GiB during the loading). Memory per rank grows with N / P:
about :data:`BASE_MIB` of interpreter, numpy, scipy and LAMMPS plus :data:`KIB_PER_DISK` per disk
of the rank's share, which is 2 % above the 1M peak and above every smaller one (by 1.2-2.1x; those
were measured before the static solver, which holds more per disk).

Available memory is the kernel's ``MemAvailable`` (``/proc/meminfo``: free plus reclaimable page
cache), else the free physical pages (``os.sysconf``). Under MPI the ranks on rank 0's node share
its memory; rank 0 decides for every rank (:func:`toolkit.mpi.ranks.root_only`).
"""

from __future__ import annotations

import os

__all__ = ["BASE_MIB", "KIB_PER_DISK", "estimate_mib_per_rank", "available_mib", "memory_shortfall"]

#: Memory of a rank before any disk (MiB): interpreter, numpy, scipy, h5py, LAMMPS.
BASE_MIB = 130.0
#: Peak memory per disk of a rank's share (KiB): arrays, LAMMPS atoms, bonds, neighbour lists,
#: the static solver's block factors and coarse operator (the calibration's two anchors at once).
KIB_PER_DISK = 11.0


def estimate_mib_per_rank(n: int, ranks: int = 1) -> float:
    """Estimated peak memory of one rank (MiB) for a run of ``n`` disks on ``ranks`` ranks."""
    share = -(-int(n) // max(int(ranks), 1))
    return BASE_MIB + KIB_PER_DISK * share / 1024.0


def available_mib() -> float | None:
    """Memory available to new work on this machine (MiB), or None when it cannot be told."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, AttributeError):
        return None


def _size(mib: float) -> str:
    for unit, scale in (("PiB", 2.0**30), ("TiB", 2.0**20), ("GiB", 2.0**10)):
        if mib >= scale:
            return f"{mib / scale:.3g} {unit}"
    return f"{mib:.0f} MiB"


def memory_shortfall(n: int, ranks: int = 1, ranks_here: int | None = None) -> str | None:
    """None if a run of ``n`` disks on ``ranks`` ranks fits, else why not (one clause, no subject).

    ``ranks_here`` ranks (default all) share this machine's available memory.
    """
    per_rank = estimate_mib_per_rank(n, ranks)
    here = ranks if ranks_here is None else ranks_here
    need = per_rank * here
    have = available_mib()
    if have is None or need <= have:
        return None
    if here == 1:
        on = "on 1 rank"
    else:
        node = "this machine" if here == ranks else "this node"
        on = f"{_size(per_rank)} per rank x {here} ranks on {node}"
    return (
        f"needs about {_size(need)} of memory ({on}) but {_size(have)} is available; use fewer "
        f"particles, or ranks on more nodes (memory per rank ~ {BASE_MIB:.0f} MiB + {KIB_PER_DISK:g} KiB "
        "x particles / ranks)"
    )


def check_memory(n: int, comm=None) -> str | None:
    """:func:`memory_shortfall` for ``n`` disks on ``comm``, decided on rank 0 (collective)."""
    from toolkit.mpi import reduce
    from toolkit.mpi.ranks import root_only

    ranks = reduce.size(comm)
    here = reduce.ranks_on_root_node(comm)
    return root_only(lambda: memory_shortfall(n, ranks, here), comm)
