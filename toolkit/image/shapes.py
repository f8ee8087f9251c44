"""Per-phase shape descriptors of a periodic phase image: one ellipse per phase.

A mean-field scheme that models every phase as aligned elliptical cylinders needs, per phase, one
ellipse: the direction of its long axis and its aspect ratio. This module measures them from a
phase-labelled image that is periodic (a tile of an infinite medium), in *physical* coordinates:
x to the right, y UP (row 0 of the image is the top of the sample), pixels of ``dx`` by ``dy``
metres (not necessarily square).

Method
------
1. **Periodic domains.** Each phase is labelled once, non-periodically
   (:func:`scipy.ndimage.label`, edge neighbours for ``connectivity=1``, edge and corner neighbours
   for ``connectivity=2``). The components touching across the opposite edges of the image (and,
   with ``connectivity=2``, across the corners) are joined as a graph whose edges carry the
   lattice offset (+-1 cell in x and/or y). A breadth-first search gives every component an
   integer cell offset inside its periodic domain; an edge whose offsets disagree closes a cycle
   that winds around the torus, and its mismatch is a *winding vector* of the domain. The winding
   vectors of a domain generate a sublattice of Z^2: rank 0 is a finite domain (an island), rank 1
   a domain that spans the cell in one direction (a layer), rank 2 one that spans it in two
   (a connected network, e.g. a matrix).
2. **Finite domains.** Unwrapped with their offsets, each has an area and a second-moment tensor
   in metres: the covariance of the pixel centres plus each pixel's own ``diag(dx^2, dy^2) / 12``.
   It is the tensor of the ellipse of equal area and moments (semi-axes ``2 sqrt(eigenvalue)``).
3. **Families.** A rank-1 domain is a *layer* when it is a band: its unwrapped extent across the
   winding direction (pixel width included) is at most half the spacing of its periodic copies
   (``Lx Ly / |w|``); a rank-1 domain that spreads wider is a cluster that closes one way only and
   counts with the networks. Each phase's domains form families, each one ellipse with its share
   of the phase's area (:attr:`PhaseShape.families`, what the mean-field schemes use): layers of
   each winding direction (aspect inf along it), the networks (their mean-intercept-length
   ellipse, below: a straight thick band has no chords along itself and stays inf), the islands
   (the log-Euclidean mean, below).
4. **One ellipse per phase** (the summary, :attr:`PhaseShape.aspect` and ``angle``):

   - if the spanning domains (rank 1 or 2) hold more than half of the phase's area, the phase is
     modelled by them: a phase mostly in layers gets ``aspect = inf`` and the physical direction
     of their winding vector (the winding direction holding the most area); a phase mostly in a
     network that spans both ways (rank 2) has no single spanning direction, and gets the ellipse
     whose mean intercept lengths match the network's (the MIL fabric ellipse: along a unit
     direction ``u`` the mean chord length ``L(u)`` of an ellipse of tensor ``M`` obeys
     ``1 / L(u)^2 = u.Q.u`` with ``Q`` proportional to ``M^-1``; ``Q`` is fitted to the chord counts
     along x, y and the two pixel diagonals; a network with no chords along one direction gets
     ``inf``; a phase filling the whole image is isotropic, aspect 1). In a two-phase image both
     phases have the same chord counts, so this ellipse is the interface's: a matrix inherits the
     alignment of its inclusions;
   - otherwise the finite domains decide, by the area-weighted log-Euclidean mean of their
     unit-determinant shape tensors ``S = M / sqrt(det M)``: ``log S`` is traceless, ``h
     [[cos 2t, sin 2t], [sin 2t, -cos 2t]]`` with ``h = log(aspect)`` and ``t`` the long-axis
     angle, so the mean is the area-weighted mean of the vectors ``h (cos 2t, sin 2t)``; the
     phase's aspect is ``exp(|mean|)`` and its angle half the mean's polar angle.

   Why: the scheme weights phases by area fraction, so the shape that holds most of a phase's
   area is the one to model it by; the moments of a domain that wraps around the cell depend on
   where the cell is cut and say nothing of its shape, which is a layer (or a network) at any
   size. For islands, the unit determinant removes size (a large and a small domain of the same
   shape give that shape), the area weights follow the scheme's, and the log-Euclidean mean is
   symmetric in the two axes: two equal ellipses crossed at 90 degrees average to a disk, and a
   set of equal aligned ellipses averages to that ellipse exactly.

Angles are in radians in ``(-pi/2, pi/2]``, measured from +x counter-clockwise (physical, y up);
an aspect within ``1e-9`` of 1 reports angle 0. A phase absent from the image has fraction 0,
aspect 1, angle 0 and no domains.

Digital topology: one ``connectivity`` applies to every phase. With ``connectivity=2`` two phases
can both cross at a diagonal pixel contact (a checkerboard is one spanning network in each phase);
``connectivity=1`` (default) never lets two phases' domains cross. ``void`` names phases labelled
with corner neighbours too, whatever ``connectivity``: the dual of the solid's edge connectivity
(the 4/8 pair of digital topology, under which a solid and its complement never cross either).
Why: the FFT reference lets no load through a corner contact, so void pixels that touch at a
corner cut the solid there (:mod:`toolkit.image.span_image`); a one-pixel void line at 45 degrees
is then a void layer, as the solid sees it, not a row of one-pixel islands (measured on a
void-layer image: as islands, ``sc_shapes`` gave 0 and ``mori_tanaka_shapes`` 1.5 % below the
laminate).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from toolkit.errors import InputError, ParameterError
from toolkit.span import lattice_basis as _lattice_basis

__all__ = [
    "PhaseShape",
    "Family",
    "PeriodicDomains",
    "periodic_domains",
    "phase_shapes",
    "shapes_from_labels",
]

_STRUCTURES = {c: ndimage.generate_binary_structure(2, c) for c in (1, 2)}
# half of each neighbourhood, as (row step, column step): every unordered neighbour pair once
_HALF_SHIFTS = {1: ((0, 1), (1, 0)), 2: ((0, 1), (1, 0), (1, 1), (1, -1))}
_ISOTROPIC = 1e-9  # |log aspect| below which a shape is round and its angle is reported as 0
_FLAT = 1e-12  # MIL fabric: smallest / largest eigenvalue below which the aspect is inf


@dataclass(frozen=True)
class Family:
    """One kind of domain of a phase, as one ellipse: layers of one direction, a network, islands.

    ``share`` is the fraction of the phase's area in these domains (a phase's families sum to 1);
    ``aspect`` and ``angle`` as in :class:`PhaseShape`; ``kind`` is ``"layers"``, ``"network"`` or
    ``"islands"``.
    """

    kind: str
    share: float
    aspect: float
    angle: float

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "share": float(self.share),
            "aspect": "inf" if math.isinf(self.aspect) else float(self.aspect),
            "angle": float(self.angle),
        }


@dataclass(frozen=True)
class PhaseShape:
    """The ellipse that models one phase, in physical coordinates (x right, y up).

    Attributes
    ----------
    name : str
        Phase name.
    fraction : float
        Area fraction of the phase (its pixel count over the image's).
    aspect : float
        Ratio long / short axis of the phase's ellipse, >= 1; ``math.inf`` for a phase whose area
        is mostly in domains that span the periodic cell in one direction (layers).
    angle : float
        Direction of the ellipse's long axis in radians in ``(-pi/2, pi/2]``, from +x
        counter-clockwise with y up; for layers, the direction they span. 0 when ``aspect`` is 1.
    domains : int
        Number of periodic connected domains of the phase (domains joined across the edges count
        once).
    spanning_fraction : float
        Fraction of the phase's area in domains that wrap around the periodic cell (in one or two
        directions), in [0, 1].
    windings : tuple of (int, int)
        Distinct winding-lattice basis vectors of the phase's spanning domains, in cells
        ``(cx, cy)`` (x right, y up; a domain that closes on itself after ``cx`` cells in x and
        ``cy`` in y), sorted; empty if no domain spans.
    families : tuple of Family
        The phase split by kind of domain, each kind its own ellipse (layers of each direction,
        the spanning network, the islands), with the share of the phase's area it holds: what a
        mean-field scheme models the phase by (:mod:`toolkit.meanfield.aligned`). ``aspect`` and
        ``angle`` above summarise them by the majority rule.
    """

    name: str
    fraction: float
    aspect: float
    angle: float
    domains: int
    spanning_fraction: float
    windings: tuple[tuple[int, int], ...] = ()
    families: tuple[Family, ...] = ()

    def to_dict(self) -> dict:
        """JSON-ready dict; an infinite ``aspect`` is written as the string ``"inf"``.

        ``float(d["aspect"])`` reads either spelling back (``float("inf")`` is ``math.inf``).
        """
        return {
            "name": self.name,
            "fraction": float(self.fraction),
            "aspect": "inf" if math.isinf(self.aspect) else float(self.aspect),
            "angle": float(self.angle),
            "domains": int(self.domains),
            "spanning_fraction": float(self.spanning_fraction),
            "windings": [list(w) for w in self.windings],
            "families": [f.to_dict() for f in self.families],
        }


@dataclass(frozen=True, eq=False)
class PeriodicDomains:
    """Periodic connected domains of a boolean mask on the torus.

    Attributes
    ----------
    labels : (Ny, Nx) ndarray of int32
        Domain of each pixel, 1..n in order of the domains' first pixel (row-major); 0 outside
        the mask.
    offsets : (Ny, Nx, 2) ndarray of int32
        Cell offset ``(ox, oy)`` of each pixel (x right, y up) that unwraps its domain: the pixel
        of physical centre ``(x, y)`` sits at ``(x + ox Lx, y + oy Ly)`` in the unwrapped domain.
        Meaningful for finite domains; 0 outside the mask.
    windings : tuple of tuple of (int, int)
        Per domain (index ``d - 1``), a basis of its winding lattice in cells ``(cx, cy)`` (x right,
        y up), in Hermite normal form: empty for a finite domain, one vector for a domain that
        spans in one direction, two for one that spans in two.
    """

    labels: np.ndarray
    offsets: np.ndarray
    windings: tuple[tuple[tuple[int, int], ...], ...]

    @property
    def count(self) -> int:
        """Number of domains."""
        return len(self.windings)


# ----------------------------------------------------------------------------------------------
# periodic labelling


def _label_periodic(mask: np.ndarray, connectivity: int):
    """Label a mask on the torus.

    Returns
    -------
    comp : (Ny, Nx) ndarray of int32
        Non-periodic components, 1..n (0 outside).
    comp_domain : (n + 1,) ndarray of intp
        Domain 1..m of each component (entry 0 is 0), numbered by their smallest component.
    comp_offset : (n + 1, 2) ndarray of int64
        Cell offset of each component in image lattice units (columns, rows: rows go DOWN).
    windings : list of tuple
        Per domain (index ``d - 1``), its winding-lattice basis in physical cells (x right, y up).
    """
    ny, nx = mask.shape
    comp, n = ndimage.label(mask, structure=_STRUCTURES[connectivity])
    comp = comp.astype(np.int32, copy=False)

    # neighbour pairs across the image edges: (component a, component b, column cells, row cells)
    rows, cols = np.arange(ny), np.arange(nx)
    found = []
    for di, dj in _HALF_SHIFTS[connectivity]:
        starts = []  # pixels whose neighbour (i + di, j + dj) can lie across an edge
        if dj == 1:
            starts.append((rows, np.full(ny, nx - 1)))
        if dj == -1:
            starts.append((rows, np.zeros(ny, dtype=np.intp)))
        if di == 1:
            starts.append((np.full(nx, ny - 1), cols))
        ii, jj = zip(*starts, strict=True)
        i, j = np.concatenate(ii), np.concatenate(jj)
        ti, tj = i + di, j + dj
        cr, cc = np.floor_divide(ti, ny), np.floor_divide(tj, nx)
        a, b = comp[i, j], comp[ti - cr * ny, tj - cc * nx]
        keep = (a > 0) & (b > 0) & ((cr != 0) | (cc != 0))
        found.append(np.stack([a[keep], b[keep], cc[keep], cr[keep]], axis=1).astype(np.int64))
    edges = np.unique(np.concatenate(found), axis=0) if n else np.zeros((0, 4), np.int64)

    root = np.arange(n + 1, dtype=np.intp)
    off = np.zeros((n + 1, 2), dtype=np.int64)
    mismatch: dict[int, set[tuple[int, int]]] = {}
    if len(edges):
        adj: dict[int, list[tuple[int, int, int]]] = {}
        for a, b, c, r in edges.tolist():
            adj.setdefault(a, []).append((b, c, r))
            adj.setdefault(b, []).append((a, -c, -r))
        offc: dict[int, int] = {}
        offr: dict[int, int] = {}
        for start in sorted(adj):  # the first node met of a graph component is its smallest
            if start in offc:
                continue
            offc[start], offr[start] = 0, 0
            wind: set[tuple[int, int]] = set()
            queue = deque([start])
            while queue:
                u = queue.popleft()
                ou, ru = offc[u], offr[u]
                root[u] = start
                for v, c, r in adj[u]:
                    if v not in offc:
                        offc[v], offr[v] = ou + c, ru + r
                        queue.append(v)
                    else:
                        w = (ou + c - offc[v], ru + r - offr[v])
                        if w != (0, 0):
                            wind.add((w[0], -w[1]))  # physical cells: rows go down, y up
            if wind:
                mismatch[start] = wind
        keys = np.fromiter(offc, dtype=np.intp, count=len(offc))
        off[keys, 0] = np.fromiter(offc.values(), dtype=np.int64, count=len(offc))
        off[keys, 1] = np.fromiter(offr.values(), dtype=np.int64, count=len(offr))

    # domains numbered by their smallest component (components are numbered in raster order)
    roots, comp_domain = np.unique(root[1:], return_inverse=True)
    comp_domain = np.concatenate([[0], comp_domain.ravel() + 1]).astype(np.intp)
    windings = [_lattice_basis(mismatch.get(int(r), ())) for r in roots]
    return comp, comp_domain, off, windings


def _check_connectivity(connectivity) -> int:
    if isinstance(connectivity, (bool, np.bool_)) or connectivity not in (1, 2):
        raise ParameterError(
            "connectivity", connectivity, "must be 1 (edge neighbours) or 2 (edge and corner neighbours)"
        )
    return int(connectivity)


def periodic_domains(mask, *, connectivity: int = 1) -> PeriodicDomains:
    """Periodic connected domains of a boolean mask, with unwrapping offsets and winding vectors.

    Parameters
    ----------
    mask : (Ny, Nx) array_like of bool
        Pixels of the set (row 0 = top); the image is a periodic tile.
    connectivity : {1, 2}
        1: pixels sharing an edge are connected; 2: also pixels sharing a corner (also across the
        periodic edges and corners).

    Returns
    -------
    PeriodicDomains
    """
    connectivity = _check_connectivity(connectivity)
    mask = np.asarray(mask)
    if mask.ndim != 2 or 0 in mask.shape:
        raise InputError(f"periodic_domains: mask of shape {mask.shape} must be a non-empty (Ny, Nx) array")
    mask = mask.astype(bool, copy=False)
    comp, comp_domain, off, windings = _label_periodic(mask, connectivity)
    offsets = np.stack([off[:, 0], -off[:, 1]], axis=1).astype(np.int32)[comp]
    offsets[comp == 0] = 0
    return PeriodicDomains(
        labels=comp_domain[comp].astype(np.int32),
        offsets=offsets,
        windings=tuple(windings),
    )


# ----------------------------------------------------------------------------------------------
# shapes


def _axial(theta: float) -> float:
    """An axis direction in (-pi/2, pi/2]."""
    t = math.fmod(theta, math.pi)
    if t > math.pi / 2:
        t -= math.pi
    elif t <= -math.pi / 2:
        t += math.pi
    return t


def _primitive(w: tuple[int, int]) -> tuple[int, int]:
    """Primitive lattice direction of ``w``, signed so that cx > 0 or (cx = 0 and cy > 0)."""
    g = math.gcd(w[0], w[1])
    cx, cy = w[0] // g, w[1] // g
    return (cx, cy) if (cx > 0 or (cx == 0 and cy > 0)) else (-cx, -cy)


def _mil_ellipse(region: np.ndarray, dx: float, dy: float) -> tuple[float, float]:
    """(aspect, angle) of the mean-intercept-length fabric ellipse of a periodic pixel region."""
    n = int(np.count_nonzero(region))
    design, rhs = [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        chords = int(np.count_nonzero(region & ~np.roll(region, (-di, -dj), axis=(0, 1))))
        vx, vy = dj * dx, -di * dy  # a step of one row goes DOWN in y
        step = math.hypot(vx, vy)
        ux, uy = vx / step, vy / step
        design.append([ux * ux, 2 * ux * uy, uy * uy])
        rhs.append((chords / (n * step)) ** 2)  # 1 / L^2, L = n step / chords
    (q11, q12, q22), *_ = np.linalg.lstsq(np.array(design), np.array(rhs), rcond=None)
    m, r = (q11 + q22) / 2, math.hypot((q11 - q22) / 2, q12)
    big, small = m + r, m - r
    if big <= 0:  # no chords at all: the region is the whole image
        return 1.0, 0.0
    long_axis = _axial(0.5 * math.atan2(2 * q12, q11 - q22) + math.pi / 2)  # Q's small eigenvector
    if small <= _FLAT * big:
        return math.inf, long_axis
    aspect = math.sqrt(big / small)
    return (1.0, 0.0) if math.log(aspect) < _ISOTROPIC else (aspect, long_axis)


def _check_labels(labels, names, pixel_size):
    names = tuple(names) if isinstance(names, Sequence) and not isinstance(names, str) else None
    if not names or not all(isinstance(s, str) and s for s in names) or len(set(names)) != len(names):
        raise InputError("shapes_from_labels: names must be a non-empty sequence of unique non-empty strings")
    raw = np.asarray(labels)
    if raw.ndim != 2 or 0 in raw.shape:
        raise InputError(
            f"shapes_from_labels: labels of shape {raw.shape} must be a non-empty (Ny, Nx) array"
        )
    if raw.dtype.kind not in "iu":
        raise InputError(f"shapes_from_labels: labels of dtype {raw.dtype} must be integers")
    lo, hi = int(raw.min()), int(raw.max())
    if lo < 0 or hi >= len(names):
        raise InputError(f"shapes_from_labels: labels in [{lo}, {hi}] must be in [0, {len(names) - 1}]")
    try:
        dx, dy = (float(v) for v in pixel_size)
    except (TypeError, ValueError):
        raise InputError(
            f"shapes_from_labels: pixel_size {pixel_size!r} must be a pair (dx, dy) in m"
        ) from None
    if not (math.isfinite(dx) and math.isfinite(dy) and dx > 0 and dy > 0):
        raise InputError(f"shapes_from_labels: pixel_size ({dx!r}, {dy!r}) m must be positive and finite")
    return raw, names, dx, dy


def _islands(xs, ys, d, nd, rank, count, dx, dy) -> tuple[float, float]:
    """(aspect, angle) of the finite domains: area-weighted log-Euclidean mean of their ellipses.

    ``xs``, ``ys``: every pixel's unwrapped centre in pixel units (x right, y up), ``d`` its domain.
    """
    # second moments, two passes
    cnt = np.bincount(d, minlength=nd + 1).astype(np.float64)
    cnt[0] = 1.0
    mx = np.bincount(d, xs, minlength=nd + 1) / cnt
    my = np.bincount(d, ys, minlength=nd + 1) / cnt
    ux, uy = xs - mx[d], ys - my[d]
    mxx = (np.bincount(d, ux * ux, minlength=nd + 1) / cnt + 1 / 12)[1:] * dx * dx
    myy = (np.bincount(d, uy * uy, minlength=nd + 1) / cnt + 1 / 12)[1:] * dy * dy
    mxy = (np.bincount(d, ux * uy, minlength=nd + 1) / cnt)[1:] * dx * dy
    finite = rank == 0
    mxx, myy, mxy, w = mxx[finite], myy[finite], mxy[finite], count[finite]
    half_diff = (mxx - myy) / 2
    r = np.hypot(half_diff, mxy)
    m = (mxx + myy) / 2
    h = 0.5 * np.log((m + r) / (m - r))  # log of each domain's aspect
    two_t = np.arctan2(mxy, half_diff)  # twice each domain's long-axis angle
    p = float(np.sum(w * h * np.cos(two_t)) / w.sum())
    q = float(np.sum(w * h * np.sin(two_t)) / w.sum())
    hbar = math.hypot(p, q)
    if hbar < _ISOTROPIC:
        return 1.0, 0.0
    return math.exp(hbar), _axial(0.5 * math.atan2(q, p))


def _bands(windings, rank, d, xs, ys, nx, ny, dx, dy) -> np.ndarray:
    """Which domains are layers: rank 1 (wrapping one way) and a band across, (nd,) bool.

    A domain that winds around the cell in one direction w is a layer when its unwrapped extent
    along the normal of w (pixel width included) is at most half the spacing between its periodic
    copies, ``Lx Ly / |w|`` (w in metres): a band, thin against the cell. One that spreads across
    more than that is a connected cluster that happens to close one way only (a percolating
    network), and is modelled as one.
    """
    nd = len(windings)
    band = np.zeros(nd, dtype=bool)
    one = np.flatnonzero(rank == 1)
    if one.size == 0:
        return band
    lx, ly = nx * dx, ny * dy
    w = np.array([windings[k][0] for k in one], dtype=float) * (lx, ly)  # winding vectors, m
    length = np.hypot(w[:, 0], w[:, 1])
    normal = np.zeros((nd + 1, 2))
    normal[one + 1] = np.stack([-w[:, 1], w[:, 0]], axis=1) / length[:, None]
    proj = normal[d, 0] * (xs * dx) + normal[d, 1] * (ys * dy)
    lo = np.full(nd + 1, np.inf)
    hi = np.full(nd + 1, -np.inf)
    np.minimum.at(lo, d, proj)
    np.maximum.at(hi, d, proj)
    extent = (hi - lo)[one + 1] + np.abs(normal[one + 1, 0]) * dx + np.abs(normal[one + 1, 1]) * dy
    band[one] = extent <= 0.5 * lx * ly / length
    return band


def _phase_shape(name, mask, fraction, dx, dy, connectivity) -> PhaseShape:
    ny, nx = mask.shape
    comp, comp_domain, off, windings = _label_periodic(mask, connectivity)
    flat = comp.ravel()
    idx = np.flatnonzero(flat)
    cl = flat[idx]
    i, j = np.divmod(idx, nx)
    d = comp_domain[cl]
    nd = len(windings)
    count = np.bincount(d, minlength=nd + 1)[1:].astype(np.float64)
    total = count.sum()
    rank = np.array([len(w) for w in windings])
    xs = j + 0.5 + off[cl, 0] * nx  # unwrapped pixel centres, pixel units (x right, y up)
    ys = -(i + 0.5) - off[cl, 1] * ny

    families = []
    band = _bands(windings, rank, d, xs, ys, nx, ny, dx, dy)  # rank-1 domains that are layers
    area_of: dict[tuple[int, int], float] = {}  # layers, by primitive winding direction
    for k in np.flatnonzero(band):
        key = _primitive(windings[k][0])
        area_of[key] = area_of.get(key, 0.0) + float(count[k])
    for cx, cy in sorted(area_of, key=lambda w: (-area_of[w], w)):
        angle = _axial(math.atan2(cy * ny * dy, cx * nx * dx))
        families.append(Family("layers", float(area_of[(cx, cy)] / total), math.inf, angle))
    networks = (rank == 2) | ((rank == 1) & ~band)
    net_area = float(count[networks].sum())
    if net_area > 0:
        region = np.isin(comp_domain[comp], np.flatnonzero(networks) + 1)
        families.append(Family("network", float(net_area / total), *_mil_ellipse(region, dx, dy)))
    island_area = float(count[rank == 0].sum())
    if island_area > 0:
        families.append(
            Family(
                "islands",
                float(island_area / total),
                *_islands(xs, ys, d, nd, rank, count, dx, dy),
            )
        )

    # the summary ellipse: the spanning domains when they hold more than half of the area (the
    # larger of layers and network), else the islands
    layer_area = sum(area_of.values())
    if layer_area + net_area > total / 2:
        kind = "layers" if layer_area >= net_area else "network"
    else:
        kind = "islands"
    main = next(f for f in families if f.kind == kind)
    return PhaseShape(
        name=name,
        fraction=fraction,
        aspect=main.aspect,
        angle=main.angle,
        domains=nd,
        spanning_fraction=float((layer_area + net_area) / total),
        windings=tuple(sorted({w for ws in windings for w in ws})),
        families=tuple(families),
    )


def shapes_from_labels(
    labels,
    names: Sequence[str],
    pixel_size: tuple[float, float],
    *,
    connectivity: int = 1,
    void: Sequence[str] = (),
) -> dict[str, PhaseShape]:
    """One ellipse per phase of a periodic label image (see the module docstring for the method).

    Parameters
    ----------
    labels : (Ny, Nx) array_like of int
        Phase index of each pixel (position in ``names``); row 0 is the TOP of the sample.
    names : sequence of str
        Phase names, unique.
    pixel_size : (dx, dy)
        Pixel width and height in m, positive and finite.
    connectivity : {1, 2}
        1 (default): pixels sharing an edge are connected; 2: also pixels sharing a corner. Applies
        across the periodic edges and corners too.
    void : sequence of str, optional
        Void phases: labelled with corner neighbours too (connectivity 2), the dual of the
        solid's edges (module notes). Names not in ``names`` are an InputError.

    Returns
    -------
    dict of str to PhaseShape
        In the order of ``names``; a phase without pixels has fraction 0, aspect 1, angle 0 and
        0 domains.
    """
    connectivity = _check_connectivity(connectivity)
    raw, names, dx, dy = _check_labels(labels, names, pixel_size)
    void = (void,) if isinstance(void, str) else tuple(void)
    unknown = [v for v in void if v not in names]
    if unknown:
        raise InputError(f"shapes_from_labels: void phase '{unknown[0]}' is not one of {', '.join(names)}")
    counts = np.bincount(raw.ravel().astype(np.intp), minlength=len(names))
    out: dict[str, PhaseShape] = {}
    for k, name in enumerate(names):
        fraction = int(counts[k]) / raw.size
        if counts[k] == 0:
            out[name] = PhaseShape(name, 0.0, 1.0, 0.0, 0, 0.0)
        else:
            conn = 2 if name in void else connectivity
            out[name] = _phase_shape(name, raw == k, fraction, dx, dy, conn)
    return out


def phase_shapes(phase_map, *, connectivity: int = 1, void: Sequence[str] = ()) -> dict[str, PhaseShape]:
    """One ellipse per phase of a :class:`~toolkit.image.phase_map.PhaseMap`.

    Parameters
    ----------
    phase_map : PhaseMap
        The periodic phase image with its physical size (``pixel_size`` gives ``(dx, dy)`` in m).
    connectivity : {1, 2}
        See :func:`shapes_from_labels`.
    void : sequence of str, optional
        The void phases (a case's ``[p.name for p in case.phases if p.void]``), labelled with
        corner neighbours too; see :func:`shapes_from_labels`.

    Returns
    -------
    dict of str to PhaseShape
        In legend order.
    """
    return shapes_from_labels(
        phase_map.labels, phase_map.names, phase_map.pixel_size, connectivity=connectivity, void=void
    )
