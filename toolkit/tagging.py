"""Phase tagging of bonded packings, and the network statistics that need the bond graph.

:func:`tag_packing` gives each disk the phase of the pixel under its centre (the images module's
eq. (1) lookup), deletes void disks with their bonds, and removes disks not connected to the
largest (spanning) cluster, so that every later relaxation is well posed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .errors import InputError
from .packing_store import Packing

__all__ = ["tag_packing", "TagReport", "network_stats"]


def network_stats(packing: Packing, comm=None) -> dict:
    """Coordination, rattler fraction (< 2 bonds) and fraction outside the largest cluster."""
    if packing.n == 0:
        return {"coordination": 0.0, "rattlers": 0.0, "disconnected": 0.0}
    per = packing.bonds_per_disk()
    return {
        "coordination": float(per.mean()),
        "rattlers": float(np.mean(per < 2)),
        "disconnected": float(1 - _largest_cluster(packing).mean()),
    }


def _largest_cluster(packing: Packing) -> np.ndarray:
    """Mask of the disks in the largest bonded cluster."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n, b = packing.n, packing.bonds
    graph = coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels == np.argmax(np.bincount(labels))


@dataclass(frozen=True)
class TagReport:
    """What tagging did: fractions by image and by disk area, and what was removed."""

    image_fractions: dict[str, float]
    particle_fractions: dict[str, float]
    removed_void: int
    removed_disconnected: int
    n_before: int


def tag_packing(
    packing: Packing, phase_map, void: tuple[str, ...] | list[str] = ()
) -> tuple[Packing, TagReport]:
    """Phase of the pixel under each disk centre; void disks and disconnected disks removed.

    Parameters
    ----------
    packing : Packing
        Bonded packing whose box coincides with the phase map's sample (corners at the origin).
    phase_map : toolkit.images.PhaseMap
    void : names of void phases (disks there are deleted with their bonds).

    Returns
    -------
    (Packing, TagReport)
        The tagged packing (``phase`` indices into its ``phase_names``: the phase map's names
        without the void phases) and the report (fractions over all phases, voids included).

    Raises
    ------
    InputError
        When no solid disk remains (a pore phase covering everything).
    """
    from .images import phase_at

    names = tuple(phase_map.names)
    unknown = [v for v in void if v not in names]
    if unknown:
        raise InputError(f"tagging: void phase '{unknown[0]}' is not in the phase map ({', '.join(names)})")
    lx, ly = packing.lengths
    if not np.allclose((lx, ly), phase_map.size, rtol=1e-9):
        raise InputError(
            f"tagging: packing cell {lx:.6g} x {ly:.6g} m differs from the sample {phase_map.size[0]:.6g} x "
            f"{phase_map.size[1]:.6g} m"
        )
    phase = np.asarray(phase_at(phase_map, packing.x - packing.box[0], packing.y - packing.box[2]), np.int32)
    tagged = replace(packing, phase=phase, phase_names=names)
    area = np.pi * packing.radius**2
    per_phase = np.bincount(phase, weights=area, minlength=len(names))
    particle_fractions = {n: float(a / area.sum()) for n, a in zip(names, per_phase, strict=True)}
    void_idx = [names.index(v) for v in void]
    solid = ~np.isin(phase, void_idx)
    if not solid.any():
        raise InputError("tagging: void phases cover every disk; nothing solid is left to load")
    tagged = tagged.subset(solid)
    # void phases hold no disk any more: drop them from the names so that every listed phase is solid
    solid_names = tuple(n for n in names if n not in void)
    remap = np.full(len(names), -1, np.int32)
    remap[[names.index(n) for n in solid_names]] = np.arange(len(solid_names), dtype=np.int32)
    tagged = replace(tagged, phase=remap[tagged.phase], phase_names=solid_names)
    keep = _largest_cluster(tagged)
    removed = int((~keep).sum())
    tagged = tagged.subset(keep)
    report = TagReport(
        image_fractions=dict(phase_map.fractions),
        particle_fractions=particle_fractions,
        removed_void=int((~solid).sum()),
        removed_disconnected=removed,
        n_before=packing.n,
    )
    meta = dict(tagged.meta)
    meta["tagging"] = {
        "removed_void": report.removed_void,
        "removed_disconnected": removed,
        "particle_fractions": particle_fractions,
        "image_fractions": report.image_fractions,
    }
    return replace(tagged, meta=meta), report
