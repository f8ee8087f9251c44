"""What a periodic solid spans, and which stiffness that forces to zero (issue 22).

A phase image or a bonded network lives on a torus: the periodic sample. Its solid is made of
connected domains (pixels joined by edges, disks joined by bonds), each with a *winding lattice*:
the integer cell vectors ``(cx, cy)`` by which a closed path inside the domain can wind around the
torus (:func:`toolkit.image.shapes.periodic_domains` for pixels, :mod:`toolkit.packing.spanning`
for bonds). In 2D the solid's domains are either

- one domain of **rank 2** (it spans the sample in every direction): every strain is resisted;
- domains of **rank 1**, all winding along the same primitive vector ``w`` (two windings in
  different directions would cross, so they would be one domain): slabs along
  ``t = (cx Lx, cy Ly) / |.|``. Each slab can translate freely, and rotate rigidly relative to
  the others, so it resists only the stretch along ``t``: the effective tensor is
  ``C = c (t x t) x (t x t)``, with c > 0 the slabs' stiffness along ``t`` and zero across and in
  shear (for ``w = (1, 0)``: ``C22 = C33 = C12 = 0``);
- domains of **rank 0** only (islands): the solid carries nothing, ``C = 0``.

:class:`Span` holds that lattice; :meth:`Span.reason` is the one line the run prints and writes
when the span forbids some stiffness, and :meth:`Span.frame` reads a tensor in the frame of the
span's direction (along, across, shear), which is how the zeros are checked.

Tensors are 2D Voigt (xx, yy, xy; engineering shear: ``C[2, 2]`` is the shear modulus), Pa.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import gcd

import numpy as np

__all__ = ["Span", "span_of", "lattice_rank"]


def _primitive(w) -> tuple[int, int]:
    """``w`` divided by the gcd of its entries, sign fixed (first nonzero entry positive)."""
    a, b = int(w[0]), int(w[1])
    g = gcd(a, b) or 1
    a, b = a // g, b // g
    if a < 0 or (a == 0 and b < 0):
        a, b = -a, -b
    return a, b


def lattice_rank(vectors) -> int:
    """Rank (0, 1 or 2) of a set of integer winding vectors."""
    v = np.asarray(list(vectors), float).reshape(-1, 2)
    return int(np.linalg.matrix_rank(v)) if len(v) else 0


@dataclass(frozen=True)
class Span:
    """The winding lattice of a periodic solid and what it resists.

    Parameters
    ----------
    windings : tuple of (int, int)
        Winding vectors ``(cx, cy)`` in cells (x right, y up) of every spanning domain; only their
        rank and, for rank 1, their common primitive direction matter.
    lengths : (float, float)
        The sample's cell ``(Lx, Ly)``, m (the direction of ``(cx, cy)`` is ``(cx Lx, cy Ly)``).
    what : str
        What spans, for the reason line ("solid", "bonded network").
    """

    windings: tuple[tuple[int, int], ...]
    lengths: tuple[float, float]
    what: str = "solid"

    @property
    def rank(self) -> int:
        return lattice_rank(self.windings)

    @property
    def direction(self) -> tuple[int, int] | None:
        """The primitive winding ``(cx, cy)`` of a rank-1 span, else None."""
        if self.rank != 1:
            return None
        return _primitive(next(w for w in self.windings if w != (0, 0)))

    @property
    def angle(self) -> float | None:
        """Angle (degrees, counter-clockwise from x, in [0, 180)) of a rank-1 span's direction."""
        d = self.direction
        if d is None:
            return None
        return float(np.degrees(np.arctan2(d[1] * self.lengths[1], d[0] * self.lengths[0])) % 180.0)

    @property
    def spans_x(self) -> bool:
        """Whether the solid connects the sample's two x faces (some winding has cx != 0)."""
        return any(w[0] != 0 for w in self.windings)

    @property
    def spans_y(self) -> bool:
        return any(w[1] != 0 for w in self.windings)

    def reason(self) -> str | None:
        """One line on the stiffness the span forces to zero, or None when it spans in 2D."""
        rank, what = self.rank, self.what
        if rank == 2:
            return None
        if rank == 0:
            return f"the {what} does not span the sample in x or in y: C = 0 (nothing carries load)"
        d = self.direction
        if d == (1, 0):
            return f"the {what} does not span the sample in y: C22 = C33 = C12 = 0, only C11 is carried"
        if d == (0, 1):
            return f"the {what} does not span the sample in x: C11 = C33 = C12 = 0, only C22 is carried"
        return (
            f"the {what} spans the sample only along ({d[0]}, {d[1]}) cells ({self.angle:.1f} deg): "
            "only the stretch along it is carried, C = c t(x)t(x)t(x)t"
        )

    def frame(self, C) -> dict[str, float]:
        """``C`` in the frame of the span's direction t (rank 1; x for the others): its stiffness
        along t, across it, in shear, and the largest coupling, Pa."""
        theta = np.radians(self.angle or 0.0)
        c, s = np.cos(theta), np.sin(theta)
        r2 = np.sqrt(2.0)
        # Mandel rotation into axes (t, n): strains (e_tt, e_nn, sqrt2 e_tn)
        cs = r2 * c * s
        R = np.array([[c * c, s * s, cs], [s * s, c * c, -cs], [-cs, cs, c * c - s * s]])
        D = np.diag([1.0, 1.0, r2])
        Cm = R @ (D @ np.asarray(C, float) @ D) @ R.T
        Cv = np.linalg.inv(D) @ Cm @ np.linalg.inv(D)
        return {
            "along": float(Cv[0, 0]),
            "across": float(Cv[1, 1]),
            "shear": float(Cv[2, 2]),
            "coupling": float(max(abs(Cv[0, 1]), abs(Cv[0, 2]), abs(Cv[1, 2]))),
        }

    def to_dict(self) -> dict:
        return {
            "rank": self.rank,
            "spans_x": self.spans_x,
            "spans_y": self.spans_y,
            "direction": list(self.direction) if self.direction else None,
            "angle_deg": self.angle,
            "windings": [list(w) for w in self.windings],
            "reason": self.reason(),
        }


def span_of(windings, lengths, what: str = "solid") -> Span:
    """:class:`Span` of the winding vectors of every domain (any iterable of ``(cx, cy)``)."""
    ws = tuple(sorted({(int(a), int(b)) for a, b in windings if (a, b) != (0, 0)}))
    return Span(ws, (float(lengths[0]), float(lengths[1])), what)
