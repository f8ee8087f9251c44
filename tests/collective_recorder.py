"""A communicator that records the largest array any collective carries (for MPI test scripts).

Imported by the scripts that ``run_mpi_script`` runs (tests/ is on their PYTHONPATH):
``Recording(MPI.COMM_WORLD)`` is a communicator whose broadcasts, gathers, scatters and reductions
note the leading length of every array (or long list of numbers) they carry, walking into lists,
dicts and objects; ``largest`` holds the biggest seen and the call that carried it. Per-disk or
per-bond arrays in those calls would be a gather of the world; the exchanges of
``toolkit.mpi.blocks`` (alltoall / Alltoallv of the rows that cross) are not recorded.
"""

import numpy as np
from mpi4py import MPI

largest = {"size": 0, "what": ""}


def note(what, obj):
    sizes = []

    def walk(o, depth=0):
        if depth > 6:
            return
        if isinstance(o, np.ndarray):
            sizes.append(o.shape[0] if o.ndim else 1)
        elif isinstance(o, (list, tuple)):
            if len(o) > 64 and all(isinstance(v, (int, float)) for v in o[:64]):
                sizes.append(len(o))
            for v in o[:64]:
                walk(v, depth + 1)
        elif isinstance(o, dict):
            for v in list(o.values())[:256]:
                walk(v, depth + 1)
        elif hasattr(o, "__dict__") and not isinstance(o, type):
            walk(vars(o), depth + 1)

    walk(obj)
    if sizes and max(sizes) > largest["size"]:
        largest.update(size=int(max(sizes)), what=what)


class Recording(MPI.Intracomm):
    def bcast(self, obj, root=0):
        note("bcast", obj)
        return super().bcast(obj, root)

    def allgather(self, obj):
        note("allgather", obj)
        return super().allgather(obj)

    def gather(self, obj, root=0):
        note("gather", obj)
        return super().gather(obj, root)

    def scatter(self, obj, root=0):
        note("scatter", obj)
        return super().scatter(obj, root)

    def allreduce(self, obj, op=MPI.SUM):
        note("allreduce", obj)
        return super().allreduce(obj, op)

    def Allreduce(self, a, b, op=MPI.SUM):
        note("Allreduce", a)
        return super().Allreduce(a, b, op)

    def Bcast(self, buf, root=0):
        note("Bcast", buf)
        return super().Bcast(buf, root)

    def Allgather(self, a, b):
        note("Allgather", a)
        return super().Allgather(a, b)

    def Gather(self, a, b, root=0):
        note("Gather", a)
        return super().Gather(a, b, root)
