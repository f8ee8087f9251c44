"""Where the disks of an adaptive packing are small: the size field of an image, :class:`SizeField`.

Why
---
At the method's own scale (16,000 disks on the 256 x 256 oil-shale image) a disk is ~2 pixels
across and the thinnest soft layers ~6: the phase map the disks see (eq. 1, each disk's phase over
its Voronoi cell) already loses the thin layers' continuity, and the bonds across an interface add
an error of the same order (issue 19). Resolution must go where the stiffness changes; a uniform
packing spends most disks inside wide uniform regions.

The field
---------
``h(x)`` is the local mean disk radius, in pixels:

    h = min(size_range * h_b, h_b + grading * D)

- ``D``: the distance (pixels, periodic) from a pixel to the nearest *stiffness boundary*: an edge
  between two 4-neighbour pixels whose phases' moduli differ by the relative ``contrast``
  ``|M_a - M_b| / (M_a + M_b)`` or more (``M`` the phase's 2D Young's modulus, 0 for a pore). A
  boundary between quartz and dolomite (0.10) is not one at the default 0.5, between kerogen and
  anything (>= 0.8) or a pore and anything (1) is. Both pixels of such an edge are at ``D = 0``.
- ``grading`` bounds the field's slope: ``|grad h| <= grading`` (``D`` is 1-Lipschitz), so two
  touching disks (centres ~2 h apart) differ in local size by a factor <= ``1 + 2 grading`` on top
  of the packing's own size ratio. :meth:`SizeField.grading` measures it on the grid.
- ``size_range`` bounds the largest to the smallest local size.
- ``h_b``, the size at the boundaries, is solved for (:func:`scipy.optimize.brentq`) so that the
  field holds the packing's ``n`` disks at its solid fraction: ``n = fraction / (pi c2) * sum(1 / h^2)``
  over the pixels (``c2 = <r^2> / <r>^2`` of the size distribution). An image with no stiffness
  boundary gets a uniform field.

The packing (:func:`toolkit.packing.generate.make_packing`) draws disk centres with number density
proportional to ``1 / h^2`` (:meth:`SizeField.draw`) and gives each disk the radius of the uniform
protocol times ``h`` at its centre, so every region is locally a uniform packing of its own scale.
:attr:`SizeField.scale` is ``h`` normalised to a number-mean of 1 over the disks.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SizeField", "size_field", "spec_field", "boundary_distance", "stiffness_boundaries"]


@dataclass(frozen=True, eq=False)
class SizeField:
    """Relative local disk size over the image grid.

    Attributes
    ----------
    scale : (Ny, Nx) ndarray
        Local mean radius / the packing's number-mean radius, pixel by pixel; row 0 is the top of
        the sample (the image's orientation, as :class:`toolkit.image.phase_map.PhaseMap`).
    params : dict
        What made it (grading, size_range, contrast, h_b and the range of ``h`` in pixels).
    """

    scale: np.ndarray
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        s = np.array(self.scale, dtype=np.float64, order="C")
        if s.ndim != 2 or 0 in s.shape or not np.all(np.isfinite(s)) or s.min() <= 0:
            raise ValueError("SizeField: scale must be a non-empty 2D array of positive finite numbers")
        s.flags.writeable = False
        object.__setattr__(self, "scale", s)
        up = s[::-1]  # row iy covers y in [iy dy, (iy + 1) dy): y up
        ny, nx = s.shape
        tile = self.params.get("tile", 0) or max(ny, nx)
        order = _tile_order(ny, nx, int(tile))
        weight = up.ravel()[order] ** -2.0
        object.__setattr__(self, "_up", up)
        object.__setattr__(self, "_order", order)
        object.__setattr__(self, "_weight", weight)
        object.__setattr__(self, "_cdf", np.cumsum(weight))

    @property
    def shape(self) -> tuple[int, int]:
        return self.scale.shape

    @property
    def digest(self) -> str:
        """A hash of the field (the packing cache's key)."""
        h = hashlib.sha1(np.ascontiguousarray(self.scale).tobytes())
        h.update(repr(self.scale.shape).encode())
        return h.hexdigest()[:16]

    def at(self, xu, yu) -> np.ndarray:
        """``scale`` at points in unit coordinates (x / Lx, y / Ly, y up), periodic."""
        ny, nx = self.shape
        ix = np.mod(np.floor(np.asarray(xu) * nx), nx).astype(np.intp)
        iy = np.mod(np.floor(np.asarray(yu) * ny), ny).astype(np.intp)
        return self._up[iy, ix]

    def draw(self, t: np.ndarray, v: np.ndarray):
        """Points with number density proportional to ``scale^-2``: (xu, yu, scale at them).

        ``t`` in [0, 1) picks the point along the cumulative weight of the pixels in tile order
        (tiles of ``params["tile"]`` pixels, row by row inside a tile), so consecutive ``t``
        strata are compact regions; the remainder of ``t`` inside its pixel is the x offset, ``v``
        the y offset. Unit coordinates, y up.
        """
        ny, nx = self.shape
        total = self._cdf[-1]
        u = np.asarray(t, np.float64) * total
        k = np.minimum(np.searchsorted(self._cdf, u, side="right"), len(self._cdf) - 1)
        frac = np.clip((u - (self._cdf[k] - self._weight[k])) / self._weight[k], 0.0, np.nextafter(1.0, 0))
        pix = self._order[k]
        iy, ix = np.divmod(pix, nx)
        return (ix + frac) / nx, (iy + np.asarray(v, np.float64)) / ny, self._up[iy, ix]

    def grading(self) -> float:
        """Largest change of the local radius between 4-neighbour pixels, in radii per pixel.

        In the units of :func:`size_field`'s ``grading`` (the field in pixels is
        ``scale * params["h_mean"]``): at most ``grading`` by construction.
        """
        h = self.scale * float(self.params.get("h_mean", 1.0))
        dx = np.abs(h - np.roll(h, 1, axis=1)).max()
        dy = np.abs(h - np.roll(h, 1, axis=0)).max()
        return float(max(dx, dy))

    def summary(self) -> dict:
        """JSON figures: the parameters and the measured range and grading."""
        out = dict(self.params)
        out.update(
            scale_min=float(self.scale.min()),
            scale_max=float(self.scale.max()),
            range=float(self.scale.max() / self.scale.min()),
            grading_measured=self.grading(),
            digest=self.digest,
        )
        return out


def _tile_order(ny: int, nx: int, tile: int) -> np.ndarray:
    """Flat pixel indices (y-up raster) ordered tile by tile, row by row inside each tile."""
    tile = max(1, tile)
    iy, ix = np.divmod(np.arange(ny * nx), nx)
    key = ((iy // tile) * ((nx + tile - 1) // tile) + ix // tile) * (ny * nx) + (iy % tile) * nx + ix % tile
    return np.argsort(key, kind="stable")


def stiffness_boundaries(labels: np.ndarray, moduli, contrast: float) -> np.ndarray:
    """Pixels on an edge between phases whose moduli differ by the relative ``contrast`` or more.

    ``moduli[k]``: a stiffness of phase k (0 for a pore). Periodic 4-neighbour edges; both pixels
    of a boundary edge are marked. Returns a boolean image of ``labels``' shape.
    """
    m = np.asarray(moduli, np.float64)[np.asarray(labels)]
    mask = np.zeros(m.shape, bool)
    for axis in (0, 1):
        other = np.roll(m, -1, axis=axis)
        s = m + other
        c = np.where(s > 0, np.abs(m - other) / np.where(s > 0, s, 1.0), 0.0)
        edge = c >= contrast
        mask |= edge
        mask |= np.roll(edge, 1, axis=axis)
    return mask


def boundary_distance(mask: np.ndarray, cap: float) -> np.ndarray:
    """Periodic Euclidean distance (pixels) from each pixel to the nearest ``True`` pixel, capped.

    Distances above ``cap`` are returned as ``cap`` (the field is flat beyond it), so the image
    is padded periodically by ``cap`` pixels only. No ``True`` pixel: ``cap`` everywhere.
    """
    from scipy import ndimage

    mask = np.asarray(mask, bool)
    if not mask.any():
        return np.full(mask.shape, float(cap))
    ny, nx = mask.shape
    pad_y, pad_x = min(ny, int(math.ceil(cap)) + 1), min(nx, int(math.ceil(cap)) + 1)
    padded = np.pad(mask, ((pad_y, pad_y), (pad_x, pad_x)), mode="wrap")
    d = ndimage.distance_transform_edt(~padded)[pad_y : pad_y + ny, pad_x : pad_x + nx]
    return np.minimum(d, cap)


def size_field(
    labels: np.ndarray,
    moduli,
    n: int,
    *,
    fraction: float,
    size_ratio: float,
    grading: float = 0.2,
    size_range: float = 3.0,
    contrast: float = 0.5,
    block: int = 1024,
) -> SizeField:
    """The size field of an image for a packing of ``n`` disks (module notes).

    Parameters
    ----------
    labels : (Ny, Nx) int array
        Phase index of each pixel (row 0 at the top).
    moduli : sequence of float
        A stiffness per phase index (the 2D Young's modulus; 0 for a pore).
    n, fraction, size_ratio
        The packing's disk count, insertion solid fraction and r_max / r_min.
    grading : float
        Largest slope of the local radius, radii per radius of distance (> 0).
    size_range : float
        Largest / smallest local size (>= 1; 1 is the uniform packing).
    contrast : float
        Smallest relative modulus difference that makes a boundary, in (0, 1].
    block : int
        Disks per stratum of the insertion (:data:`toolkit.packing.generate.BLOCK`): sets the tile.
    """
    from scipy.optimize import brentq

    labels = np.asarray(labels)
    ny, nx = labels.shape
    s = float(size_ratio)
    c2 = 4 * (1 + s + s * s) / (3 * (1 + s) ** 2)  # <r^2> / <r>^2, radii uniform in [a, s a]
    # uniform radius that fills the image with n disks: the largest h_b can be
    h_uniform = math.sqrt(fraction * nx * ny / (math.pi * c2 * n))
    mask = stiffness_boundaries(labels, moduli, contrast)
    cap = (size_range - 1) / grading * h_uniform if size_range > 1 else 0.0
    d = boundary_distance(mask, cap)

    def field_of(hb):
        return np.minimum(size_range * hb, hb + grading * d)

    def excess(hb):  # disks the field holds / n - 1
        return fraction / (math.pi * c2) * float(np.sum(field_of(hb) ** -2.0)) / n - 1.0

    if size_range <= 1 or not mask.any():
        hb = h_uniform
        h = np.full(labels.shape, hb)
    else:
        lo = h_uniform / size_range  # h <= size_range hb everywhere: holds >= n disks
        hb = brentq(excess, lo * (1 - 1e-12), h_uniform * (1 + 1e-12), xtol=1e-12 * h_uniform, rtol=1e-12)
        h = field_of(hb)
        # the cap of the distance is exact: d >= cap means h = size_range hb already
    w = h**-2.0
    h_mean = float(np.sum(w * h) / np.sum(w))  # number-mean of h over disks drawn with density ~ 1/h^2
    tile = max(1, round(math.sqrt(block * nx * ny / n))) if block > 0 else max(nx, ny)
    params = {
        "grading": float(grading),
        "size_range": float(size_range),
        "contrast": float(contrast),
        "h_b": float(hb),
        "h_min": float(h.min()),
        "h_max": float(h.max()),
        "h_mean": h_mean,
        "h_uniform": float(h_uniform),
        "boundary_pixels": float(mask.mean()),
        "tile": int(tile),
    }
    return SizeField(h / h_mean, params)


def spec_field(spec, labels: np.ndarray, moduli, *, block: int = 1024) -> SizeField:
    """:func:`size_field` with the n and sizing parameters of a packing spec."""
    return size_field(
        labels,
        moduli,
        spec.n,
        fraction=spec.fraction,
        size_ratio=spec.size_ratio,
        grading=spec.grading,
        size_range=spec.size_range,
        contrast=spec.contrast,
        block=block,
    )
