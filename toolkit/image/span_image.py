"""What the solid of a phase image spans: the image's :class:`~toolkit.span.Span` (issue 22).

The solid is every pixel that is not in a void phase. Its periodic domains are labelled with
**edge neighbours only** (4-connectivity, :func:`toolkit.image.shapes.periodic_domains` with
``connectivity=1``), and the winding vectors of all of them give the span
(:func:`toolkit.span.span_of`).

Why edges only: the FFT reference (:mod:`toolkit.fullfield.solver`) gives a node where two solid
pixels touch only at a corner a shear modulus of 0, so a corner contact carries no load, as in the
continuum (two squares meeting at a point). With 8-connectivity a one-pixel void line running
diagonally (its pixels joined only by corners) would leave the solid "connected" across it, and
the span would promise a stiffness across the line that the image's own reference solve gives as
0. With edges, that line cuts the solid, and the span agrees with the FFT.

The span is known before any loading, from the image alone: the run can state which stiffness is
zero and why (:meth:`~toolkit.span.Span.reason`) and check that every solver returns it.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from toolkit.errors import InputError
from toolkit.image.shapes import periodic_domains
from toolkit.span import Span, span_of

__all__ = ["image_span", "solid_span"]


def solid_span(solid, size, *, what: str = "solid") -> Span:
    """The :class:`~toolkit.span.Span` of a boolean solid mask on the periodic cell.

    Parameters
    ----------
    solid : (Ny, Nx) array_like of bool
        The solid pixels; row 0 is the top of the sample.
    size : (Lx, Ly)
        The sample's width and height, m (they orient a winding ``(cx, cy)`` in space).
    what : str, optional
        What spans, for the reason line.

    Returns
    -------
    Span
        Windings of every edge-connected periodic domain of ``solid``; rank 0 when it is empty.
    """
    domains = periodic_domains(np.asarray(solid, dtype=bool), connectivity=1)
    return span_of((w for ws in domains.windings for w in ws), size, what)


def image_span(phase_map, void: Iterable[str]) -> Span:
    """What the solid of a phase map spans: the non-void pixels, joined by edges.

    Parameters
    ----------
    phase_map : PhaseMap
        The periodic phase image with its physical size (:class:`toolkit.image.phase_map.PhaseMap`).
    void : iterable of str
        Names of the void phases (a case's ``[p.name for p in case.phases if p.void]``); every
        other phase is solid, a name absent from the image (no pixels) is allowed.

    Returns
    -------
    Span
        ``what="solid"``; rank 2 when the solid spans both ways, 1 along one winding, 0 when it is
        islands only (or the image is all void).

    Raises
    ------
    InputError
        A void name that is not a phase of ``phase_map``.

    Examples
    --------
    >>> import numpy as np
    >>> from toolkit.image.phase_map import PhaseMap
    >>> labels = np.zeros((8, 8), np.int32)
    >>> labels[3] = 1  # one void row across the width
    >>> pm = PhaseMap(labels, ("rock", "pore"), (1e-3, 1e-3))
    >>> image_span(pm, ["pore"]).reason()
    'the solid does not span the sample in y: C22 = C33 = C12 = 0, only C11 is carried'
    """
    names = tuple(phase_map.names)
    void = [void] if isinstance(void, str) else list(void)
    unknown = [v for v in void if v not in names]
    if unknown:
        raise InputError(
            f"image_span: void phase '{unknown[0]}' is not a phase of the image ({', '.join(names)})"
        )
    void_index = [names.index(v) for v in void]
    solid = ~np.isin(phase_map.labels, void_index)
    return solid_span(solid, phase_map.size)
