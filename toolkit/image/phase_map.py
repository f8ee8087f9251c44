"""Phase maps: an image mapped to phases through a legend, and the phase at a point.

A phase image is a raster whose pixel values (gray levels, label indices or RGB colours) stand for
phases (minerals, pores). A *legend* maps phase names, in order, to those values; the position of a
name in the legend is its phase index. The result is a :class:`PhaseMap`: an integer label array,
the phase names and the physical sample size.

This module holds :class:`PhaseMap`, the legend rules and the mapping of a pixel array to phases
(:func:`phase_map_from_array`, :func:`read_phase_map`), and the periodic point lookup
(:func:`pixel_index`, :func:`phase_at`, eq. 1) and its use along segments (:func:`segments_hit`,
:func:`segments_separated`).
It is the image package's data model: the readers
(:mod:`toolkit.image.read`) feed it arrays, the writers (:mod:`toolkit.image.text`,
:mod:`toolkit.image.preview`) and the later stages (tagging, packing, full field) consume its
PhaseMap.

Conventions (DESIGN.md)
-----------------------
- Row 0 of an image is the TOP of the sample (largest y).
- Eq. (1) of the method: ``dx = Lx / Nx``, ``dy = Ly / Ny``; pixels need not be square.
- Pixel ``(i, j)`` covers ``x in [j dx, (j+1) dx)`` and ``y in [Ly - (i+1) dy, Ly - i dy)``.
- Lengths in metres.

Legend rules
------------
- An ``int`` value is a gray level, a label or (for palette images read by :func:`read_phase_map`
  with an all-integer legend) a palette index.
- A ``str`` value ``"#RRGGBB"`` is a colour. On a single-channel image a gray colour ``"#vvvvvv"``
  matches value ``v``; a non-gray colour there is an error.
- On an RGB image an ``int`` value ``v`` (0..255) matches the gray colour ``(v, v, v)``.
- For a palette image, :func:`read_phase_map` reads palette indices when every legend value is an
  ``int`` and RGB colours otherwise.
- Two phases with the same value or colour are an error; so is a bad colour string.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from toolkit.errors import ImageError, InputError, ToolkitWarning
from toolkit.image.read import _first_negative, _read

__all__ = [
    "PhaseWarning",
    "PhaseMap",
    "read_phase_map",
    "phase_map_from_array",
    "pixel_index",
    "phase_at",
    "segments_hit",
    "segments_separated",
]

LegendValue = int | str

_COLOUR_RE = re.compile(r"#([0-9a-fA-F]{6})")
_EPS = np.finfo(np.float64).eps


class PhaseWarning(ToolkitWarning):
    """A legend phase has no pixels in the image (it is kept, with area fraction 0)."""


# ----------------------------------------------------------------------------------------------
# PhaseMap


def _check_size(size) -> tuple[float, float]:
    """Validate the sample size ``(Lx, Ly)`` in metres."""
    try:
        lx, ly = size
        if isinstance(lx, (bool, np.bool_)) or isinstance(ly, (bool, np.bool_)):
            raise TypeError
        lx, ly = float(lx), float(ly)
    except (TypeError, ValueError):
        raise InputError(f"sample size {size!r} must be a pair (Lx, Ly) of lengths in m") from None
    if not (math.isfinite(lx) and math.isfinite(ly) and lx > 0 and ly > 0):
        raise InputError(f"sample size (Lx, Ly) = ({lx!r}, {ly!r}) m must be positive and finite")
    return lx, ly


@dataclass(frozen=True, eq=False)
class PhaseMap:
    """A phase-labelled image with its physical size.

    Parameters
    ----------
    labels : (Ny, Nx) ndarray of int32
        Phase index of each pixel (position of the phase in ``names``); row 0 is the top of the
        sample. Stored as a read-only copy.
    names : tuple of str
        Phase names in legend order.
    size : (Lx, Ly) tuple of float
        Sample width and height in m.
    source : str
        File the map was read from ("" if made from an array).
    reassigned : int
        Number of pixels whose value matched no legend entry exactly and that were assigned to a
        phase by ``tolerance`` or ``unmatched``.
    """

    labels: np.ndarray
    names: tuple[str, ...]
    size: tuple[float, float]
    source: str = ""
    reassigned: int = 0

    def __post_init__(self) -> None:
        names = tuple(self.names)
        if not names or not all(isinstance(n, str) and n for n in names):
            raise InputError(f"PhaseMap: names {names!r} must be non-empty strings")
        if len(set(names)) != len(names):
            raise InputError(f"PhaseMap: names {names!r} are not unique")
        raw = np.asarray(self.labels)
        if raw.ndim != 2 or 0 in raw.shape:
            raise InputError(f"PhaseMap: labels of shape {raw.shape} must be a non-empty (Ny, Nx) array")
        if raw.dtype.kind not in "iu":
            raise InputError(f"PhaseMap: labels of dtype {raw.dtype} must be integers")
        lo, hi = int(raw.min()), int(raw.max())
        if lo < 0 or hi >= len(names):
            raise InputError(f"PhaseMap: labels in [{lo}, {hi}] must be in [0, {len(names) - 1}]")
        labels = np.array(raw, dtype=np.int32, order="C")
        labels.flags.writeable = False
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "size", _check_size(self.size))
        object.__setattr__(self, "source", str(self.source))
        object.__setattr__(self, "reassigned", int(self.reassigned))

    @property
    def shape(self) -> tuple[int, int]:
        """``(Ny, Nx)``: pixel rows and columns."""
        ny, nx = self.labels.shape
        return int(ny), int(nx)

    @property
    def pixel_size(self) -> tuple[float, float]:
        """``(dx, dy)`` in m, eq. (1): ``dx = Lx / Nx``, ``dy = Ly / Ny``."""
        ny, nx = self.shape
        return self.size[0] / nx, self.size[1] / ny

    @cached_property
    def _counts(self) -> tuple[int, ...]:
        return tuple(int(c) for c in np.bincount(self.labels.ravel(), minlength=len(self.names)))

    @property
    def counts(self) -> dict[str, int]:
        """Pixels per phase, in legend order."""
        return dict(zip(self.names, self._counts, strict=True))

    @property
    def fractions(self) -> dict[str, float]:
        """Area fraction per phase, in legend order (sums to 1)."""
        total = self.labels.size
        return {n: c / total for n, c in zip(self.names, self._counts, strict=True)}

    def to_dict(self) -> dict:
        """JSON-ready summary (lengths in m)."""
        return {
            "source": self.source,
            "shape": list(self.shape),
            "pixel_size": list(self.pixel_size),
            "size": list(self.size),
            "phases": list(self.names),
            "counts": self.counts,
            "fractions": self.fractions,
            "reassigned": self.reassigned,
        }


# ----------------------------------------------------------------------------------------------
# legend mapping


def _legend_keys(legend, rgb: bool, label: str) -> tuple[tuple[str, ...], np.ndarray, list[str]]:
    """Phase names, their integer match codes, and how each value is spelled in messages."""
    if not isinstance(legend, Mapping) or not legend:
        raise ImageError(f"{label}: legend must be a non-empty mapping phase name -> value or '#RRGGBB'")
    names, codes, shown = [], [], []
    seen: dict[int, str] = {}
    for name, value in legend.items():
        if not isinstance(name, str) or not name:
            raise ImageError(f"{label}: legend phase name {name!r} must be a non-empty string")
        where = f"{label}: legend phase {name!r}"
        if isinstance(value, (bool, np.bool_)):
            raise ImageError(f"{where}: value {value!r} must be an integer or a '#RRGGBB' colour")
        if isinstance(value, (int, np.integer)):
            v = int(value)
            if v < 0:
                raise ImageError(f"{where}: value {v} must be >= 0")
            if rgb:
                if v > 255:
                    raise ImageError(f"{where}: gray value {v} cannot occur in an RGB image (0..255)")
                code, text = (v << 16) | (v << 8) | v, f"gray {v}"
            else:
                code, text = v, f"value {v}"
        elif isinstance(value, str):
            m = _COLOUR_RE.fullmatch(value.strip())
            if m is None:
                raise ImageError(f"{where}: colour {value!r} must be '#RRGGBB'")
            c = int(m.group(1), 16)
            r, g, b = c >> 16, (c >> 8) & 255, c & 255
            text = "#" + m.group(1).upper()
            if rgb:
                code = c
            elif r == g == b:
                code = r
            else:
                raise ImageError(
                    f"{where}: colour {text} is not gray but the image has one channel;"
                    " give the pixel value as an integer"
                )
        else:
            raise ImageError(f"{where}: value {value!r} must be an integer or a '#RRGGBB' colour")
        if code in seen:
            raise ImageError(
                f"{label}: legend phases {seen[code]!r} and {name!r} have the same value ({text})"
            )
        seen[code] = name
        names.append(name)
        codes.append(code)
        shown.append(text)
    return tuple(names), np.asarray(codes, dtype=np.int64), shown


def _spell(code: int, rgb: bool) -> str:
    return f"#{code:06X}" if rgb else str(code)


def _distances(codes: np.ndarray, legend_codes: np.ndarray, rgb: bool) -> np.ndarray:
    """(m, n) Euclidean RGB (or absolute gray) distances between pixel codes and legend codes."""
    if not rgb:
        return np.abs(codes[:, None].astype(np.float64) - legend_codes[None, :].astype(np.float64))

    def split(c):
        return np.stack([(c >> 16) & 255, (c >> 8) & 255, c & 255], axis=-1).astype(np.float64)

    a, b = split(codes), split(legend_codes)
    return np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=-1))


def _nearest(codes: np.ndarray, legend_codes: np.ndarray, rgb: bool) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest legend code (first in legend order on ties) and its distance."""
    idx = np.empty(len(codes), dtype=np.int64)
    dist = np.empty(len(codes), dtype=np.float64)
    step = max(1, 4_000_000 // max(1, len(legend_codes)))
    for start in range(0, len(codes), step):
        d = _distances(codes[start : start + step], legend_codes, rgb)
        k = np.argmin(d, axis=1)
        idx[start : start + step] = k
        dist[start : start + step] = d[np.arange(len(k)), k]
    return idx, dist


def _map(raw, legend, size, tolerance, unmatched, source, hint, stacklevel) -> PhaseMap:
    label = source or "image"
    lx, ly = _check_size(size)
    raw = np.asarray(raw)
    if raw.ndim == 3 and raw.shape[2] == 3:
        rgb = True
    elif raw.ndim == 2:
        rgb = False
    else:
        raise ImageError(f"{label}: pixel array of shape {raw.shape} must be (Ny, Nx) or (Ny, Nx, 3)")
    if raw.shape[0] == 0 or raw.shape[1] == 0:
        raise ImageError(f"{label}: image is empty ({raw.shape[1]} x {raw.shape[0]} pixels)")
    if raw.dtype.kind not in "iub":
        raise ImageError(f"{label}: pixel array of dtype {raw.dtype} must hold integers")
    try:
        tol = float(tolerance)
    except (TypeError, ValueError):
        tol = float("nan")
    if not (math.isfinite(tol) and tol >= 0):
        raise InputError(f"tolerance={tolerance!r} must be a finite distance >= 0")
    names, legend_codes, shown = _legend_keys(legend, rgb, label)
    if not isinstance(unmatched, str) or (unmatched not in ("error", "nearest") and unmatched not in names):
        raise InputError(
            f"{label}: unmatched={unmatched!r} must be 'error', 'nearest' or a legend phase name"
            f" ({', '.join(names)})"
        )

    if rgb:
        if raw.size and (raw.min() < 0 or raw.max() > 255):
            raise ImageError(f"{label}: RGB pixel values must be in 0..255")
        px = raw.astype(np.int64)
        codes = (px[..., 0] << 16) | (px[..., 1] << 8) | px[..., 2]
    else:
        codes = raw.astype(np.int64)
        if codes.size and codes.min() < 0:
            _first_negative(label, codes)
    uniq, inverse, ucounts = np.unique(codes.ravel(), return_inverse=True, return_counts=True)

    # exact matches
    order = np.argsort(legend_codes)
    sorted_codes = legend_codes[order]
    pos = np.clip(np.searchsorted(sorted_codes, uniq), 0, len(sorted_codes) - 1)
    exact = sorted_codes[pos] == uniq
    phase_of = np.where(exact, order[pos], -1)

    # tolerance, then the unmatched rule
    miss = np.flatnonzero(~exact)
    if miss.size:
        near, dist = _nearest(uniq[miss], legend_codes, rgb)
        within = dist <= tol if tol > 0 else np.zeros(miss.size, dtype=bool)
        phase_of[miss[within]] = near[within]
        left = ~within
        if left.any():
            if unmatched == "error":
                rest = miss[left]
                top = rest[np.argsort(-ucounts[rest], kind="stable")][:5]
                listed = ", ".join(f"{_spell(int(uniq[k]), rgb)} ({int(ucounts[k])} px)" for k in top)
                more = f" and {rest.size - top.size} more" if rest.size > top.size else ""
                raise ImageError(
                    f"{label}: {int(ucounts[rest].sum())} pixels ({rest.size} distinct values) match no"
                    f" legend phase{hint}: {listed}{more}; add them to the legend or use"
                    " unmatched='nearest' or a phase name"
                )
            if unmatched == "nearest":
                phase_of[miss[left]] = near[left]
            else:
                phase_of[miss[left]] = names.index(unmatched)
    reassigned = int(ucounts[~exact].sum())

    labels = phase_of.astype(np.int32)[inverse.ravel()].reshape(codes.shape)
    pm = PhaseMap(labels=labels, names=names, size=(lx, ly), source=source, reassigned=reassigned)
    for name, text, count in zip(names, shown, pm._counts, strict=True):
        if count == 0:
            warnings.warn(
                f"{label}: phase {name!r} ({text}) has no pixels; kept with area fraction 0",
                PhaseWarning,
                stacklevel=stacklevel,
            )
    return pm


def phase_map_from_array(
    raw,
    legend: Mapping[str, LegendValue],
    size: tuple[float, float],
    *,
    tolerance: float = 0.0,
    unmatched: str = "error",
    source: str = "",
) -> PhaseMap:
    """Map a raw pixel array to phases through a legend.

    Parameters
    ----------
    raw : (Ny, Nx) ndarray of int or (Ny, Nx, 3) ndarray of uint8
        Pixel values (row 0 = top of the sample), e.g. from :func:`~toolkit.image.read.read_image`.
    legend : Mapping[str, int | str]
        Ordered phase name -> pixel value (int) or colour ``"#RRGGBB"``. Phase index = position.
    size : (Lx, Ly)
        Sample width and height in m, positive and finite.
    tolerance : float
        Pixels whose value matches no legend entry exactly but lies within this Euclidean RGB
        distance (absolute difference for one-channel images) of a legend value are assigned to
        the nearest one (first in legend order on a tie). 0 (default): exact matching only.
    unmatched : {"error", "nearest"} or phase name
        What to do with pixels still unmatched after ``tolerance``:

        ===========  ==================================================================
        "error"      raise ImageError listing the 5 most common unmatched values
        "nearest"    assign them to the nearest legend value / colour
        phase name   assign them to that phase (must be a legend name)
        ===========  ==================================================================
    source : str
        File name used in messages and stored in the result.

    Returns
    -------
    PhaseMap
        ``reassigned`` counts the pixels assigned by ``tolerance`` or ``unmatched``.

    Warns
    -----
    PhaseWarning
        For each legend phase without pixels (kept, with area fraction 0).
    """
    return _map(raw, legend, size, tolerance, unmatched, str(source), "", stacklevel=3)


def read_phase_map(
    path,
    legend: Mapping[str, LegendValue],
    size: tuple[float, float],
    *,
    tolerance: float = 0.0,
    unmatched: str = "error",
    allow_large: bool = False,
) -> PhaseMap:
    """Read an image file and map it to phases through a legend.

    Reads with :func:`~toolkit.image.read.read_image` and maps with :func:`phase_map_from_array`
    (see both for the parameters). A palette image is read as palette indices when every legend
    value is an ``int``, and as RGB colours otherwise.
    """
    _check_size(size)
    all_int = isinstance(legend, Mapping) and all(
        isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in legend.values()
    )
    raw, is_index = _read(path, allow_large, "index" if all_int else "rgb")
    hint = " (palette image: integer legend values are palette indices)" if is_index else ""
    return _map(raw, legend, size, tolerance, unmatched, str(path), hint, stacklevel=3)


# ----------------------------------------------------------------------------------------------
# point lookup


def _floor_cell(coord: np.ndarray, step: float) -> np.ndarray:
    """floor(coord / step), unwrapped (float); a coordinate within rounding error of a pixel edge
    (relative 8 eps) counts as on the edge, so k*step and k*L/n both give k."""
    t = coord / step
    r = np.round(t)
    t = np.where(np.abs(t - r) <= 8 * _EPS * np.abs(t), r, t)
    return np.floor(t)


def _cell(coord: np.ndarray, step: float, n: int) -> np.ndarray:
    """:func:`_floor_cell` wrapped into [0, n)."""
    k = np.mod(_floor_cell(coord, step), n)
    return np.clip(k, 0, n - 1).astype(np.intp)


def pixel_index(shape: tuple[int, int], size: tuple[float, float], x, y) -> tuple[np.ndarray, np.ndarray]:
    """Pixel row and column of points, with periodic wrapping.

    Parameters
    ----------
    shape : (Ny, Nx)
        Image shape.
    size : (Lx, Ly)
        Sample size in m.
    x, y : array_like
        Point coordinates in m (broadcast together); must be finite.

    Returns
    -------
    i, j : ndarray of intp
        ``j = floor(x / dx) mod Nx`` and ``i = Ny - 1 - (floor(y / dy) mod Ny)``, so pixel ``(i, j)``
        covers ``x in [j dx, (j+1) dx)``, ``y in [Ly - (i+1) dy, Ly - i dy)``. A point on a vertical
        pixel edge belongs to the pixel on its right, on a horizontal edge to the pixel above;
        points outside ``[0, Lx) x [0, Ly)`` wrap periodically (``x = Lx`` is column 0, a tiny
        negative ``x`` is the last column).
    """
    ny, nx = (int(s) for s in shape)
    lx, ly = _check_size(size)
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("pixel_index: x and y must be finite")
    j = _cell(x, lx / nx, nx)
    i = (ny - 1) - _cell(y, ly / ny, ny)
    return i, j


def phase_at(phase_map: PhaseMap, x, y) -> np.ndarray:
    """Phase index at points ``(x, y)`` (m), vectorised; see :func:`pixel_index` for edges and wrapping.

    Returns
    -------
    ndarray of int32
        Broadcast shape of ``x`` and ``y``; ``phase_map.names[k]`` names phase ``k``.
    """
    i, j = pixel_index(phase_map.shape, phase_map.size, x, y)
    return phase_map.labels[i, j]


#: Sample points per chunk of :func:`segments_hit` (bounds its memory: ~ 50 bytes a point).
SEGMENT_CHUNK = 1 << 21


def segments_hit(phase_map: PhaseMap, x0, y0, dx, dy, phases, *, step: float | None = None) -> np.ndarray:
    """Whether each segment ``(x0, y0) -> (x0 + dx, y0 + dy)`` (m) meets a pixel of ``phases``.

    Each segment is sampled at ``m + 1`` evenly spaced points, both ends included, ``m`` the
    smallest count with spacing <= ``step`` (default: a quarter of the smaller pixel side, so a
    segment that crosses a 1-px line of those pixels, at any angle, has a sample in it; one that
    clips only a pixel's corner over less than ``step`` may be missed). The points wrap
    periodically (:func:`pixel_index`). Vectorised, in chunks of :data:`SEGMENT_CHUNK` points.

    Returns
    -------
    ndarray of bool, one per segment.
    """
    x0, y0, dx, dy = (np.asarray(a, np.float64).ravel() for a in (x0, y0, dx, dy))
    n = len(x0)
    if step is None:
        step = 0.25 * min(phase_map.pixel_size)
    target = np.zeros(len(phase_map.names), bool)
    target[list(phases)] = True
    hit = np.zeros(n, bool)
    if n == 0 or not target.any():
        return hit
    m = np.maximum(np.ceil(np.hypot(dx, dy) / step).astype(np.int64), 1)
    ends = np.cumsum(m + 1)
    start = 0
    while start < n:
        base = ends[start - 1] if start else 0
        stop = max(start + 1, int(np.searchsorted(ends, base + SEGMENT_CHUNK, side="right")))
        mm = m[start:stop]
        seg = np.repeat(np.arange(stop - start), mm + 1)
        first = np.concatenate([[0], np.cumsum(mm + 1)[:-1]])
        t = (np.arange(len(seg)) - first[seg]) / mm[seg]
        k = seg + start
        inside = target[phase_at(phase_map, x0[k] + t * dx[k], y0[k] + t * dy[k])]
        hit[start:stop] = np.bincount(seg[inside], minlength=stop - start) > 0
        start = stop
    return hit


#: Pixels added on each side of a segment's window in :func:`segments_separated`. 1 is the least
#: that lets the solid go round a void pixel the segment clips: at 0 a bond along a pixel row
#: through one void pixel has no other row to go round by, so every clip would cut, as under
#: ``"void_cut"``. A wider window joins the two ends round ever more of the void (round the tip of
#: a crack the segment crosses near its end), so the test is kept as local as a clip allows.
#: Measured against 2: 1 has the smaller DEM error on 5 of 7 thin-crack cases, and both keep the
#: bundled examples within 0.4 points of the centroid rule (docs/accuracy.md, "Thin cracks").
SEPARATION_MARGIN = 1

#: 4-connectivity in the image plane only: the stacked windows of :func:`segments_separated` are
#: labelled at once, without joining one window to the next.
_IN_PLANE_4 = np.zeros((3, 3, 3), bool)
_IN_PLANE_4[1] = [[False, True, False], [True, True, True], [False, True, False]]


def segments_separated(
    phase_map: PhaseMap,
    x0,
    y0,
    dx,
    dy,
    phases,
    *,
    margin: int | None = None,
) -> np.ndarray:
    """Whether the pixels of ``phases`` separate each segment's two ends locally.

    The window of a segment is the box of the pixels of its two ends (which holds the whole
    segment), grown by ``margin`` pixels on every side and wrapped periodically. Only segments
    whose box holds a pixel of ``phases`` are candidates (counted exactly on a summed-area table:
    no sampling along the segment, so a segment through the corner where two void pixels touch
    is tested too). The other pixels of the window are labelled with
    4-connectivity (the FFT reference's convention: pixels that touch only at a corner carry no
    load across it); the segment is separated iff the pixel under its start and the one under its
    end have different labels, or either is in ``phases``.

    Parameters
    ----------
    phase_map : PhaseMap
    x0, y0, dx, dy : array_like
        Segments ``(x0, y0) -> (x0 + dx, y0 + dy)`` in m (one value each per segment); the points
        wrap periodically (:func:`pixel_index`).
    phases : sequence of int
        Phase indices that separate (the void phases).
    margin : int or None
        Pixels added on each side of the window, >= 0; None (default): :data:`SEPARATION_MARGIN`.

    Returns
    -------
    ndarray of bool, one per segment.

    Notes
    -----
    Vectorised: the candidates' windows are stacked, padded to the largest with pixels that join
    nothing, and labelled by one :func:`scipy.ndimage.label` call per chunk of about
    :data:`SEGMENT_CHUNK` pixels. Each segment's answer depends only on its own window.
    """
    from scipy import ndimage

    if margin is None:
        margin = SEPARATION_MARGIN
    if isinstance(margin, (bool, np.bool_)) or not isinstance(margin, (int, np.integer)) or margin < 0:
        raise ValueError(f"segments_separated: margin={margin!r} must be an integer >= 0")
    x0, y0, dx, dy = (np.asarray(a, np.float64).ravel() for a in (x0, y0, dx, dy))
    ny, nx = phase_map.shape
    px, py = phase_map.pixel_size
    solid = np.ones(len(phase_map.names), bool)
    solid[list(phases)] = False
    # unwrapped pixel (row, column) of both ends; rows grow downwards (row 0 is the top)
    c0 = _floor_cell(x0, px).astype(np.int64)
    c1 = _floor_cell(x0 + dx, px).astype(np.int64)
    r0 = (ny - 1) - _floor_cell(y0, py).astype(np.int64)
    r1 = (ny - 1) - _floor_cell(y0 + dy, py).astype(np.int64)
    # candidates: a pixel of ``phases`` in the box of the two end pixels, which holds the whole
    # segment (exact, no sampling: a segment through the corner between two void pixels that
    # touch diagonally is a candidate too), counted on the image's periodic summed-area table
    out = _box_count(~solid[phase_map.labels], np.minimum(r0, r1), np.minimum(c0, c1), r0, r1, c0, c1) > 0
    cand = np.flatnonzero(out)
    if cand.size == 0:
        return out
    c0, c1, r0, r1 = c0[cand], c1[cand], r0[cand], r1[cand]
    top, left = np.minimum(r0, r1) - margin, np.minimum(c0, c1) - margin
    h, w = np.abs(r1 - r0) + 1 + 2 * margin, np.abs(c1 - c0) + 1 + 2 * margin
    big_h, big_w = int(h.max()), int(w.max())
    rows_in, cols_in = np.arange(big_h), np.arange(big_w)
    per = max(1, SEGMENT_CHUNK // (big_h * big_w))
    for start in range(0, cand.size, per):
        s = slice(start, start + per)
        rr = np.mod(top[s, None] + rows_in, ny)
        cc = np.mod(left[s, None] + cols_in, nx)
        win = solid[phase_map.labels[rr[:, :, None], cc[:, None, :]]]
        win &= (rows_in[None, :, None] < h[s, None, None]) & (cols_in[None, None, :] < w[s, None, None])
        lab, _ = ndimage.label(win, structure=_IN_PLANE_4)
        k = np.arange(len(rr))
        a = lab[k, r0[s] - top[s], c0[s] - left[s]]
        b = lab[k, r1[s] - top[s], c1[s] - left[s]]
        out[cand[s]] = (a == 0) | (a != b)
    return out


def _box_count(mask: np.ndarray, top, left, r0, r1, c0, c1) -> np.ndarray:
    """Pixels of ``mask`` in each periodic box of rows ``top .. top + |r1 - r0|`` and columns
    ``left .. left + |c1 - c0|`` (unwrapped indices; boxes no larger than the image), from one
    summed-area table of the mask wrapped by the largest box."""
    ny, nx = mask.shape
    h, w = np.abs(r1 - r0) + 1, np.abs(c1 - c0) + 1
    if len(h) == 0:
        return np.zeros(0, np.int64)
    wrapped = np.pad(mask, ((0, int(h.max())), (0, int(w.max()))), mode="wrap")
    sat = np.zeros((wrapped.shape[0] + 1, wrapped.shape[1] + 1), np.int32 if mask.size < 2**31 else np.int64)
    np.cumsum(np.cumsum(wrapped, axis=0, dtype=sat.dtype), axis=1, out=sat[1:, 1:])
    t, lf = np.mod(top, ny), np.mod(left, nx)
    b, rt = t + h, lf + w
    return sat[b, rt] - sat[t, rt] - sat[b, lf] + sat[t, lf]
