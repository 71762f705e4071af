"""Sample generation: radii uniform by number and a random non-overlapping cloud in a cube."""
from __future__ import annotations

import numpy as np

from ._portable import cube, sphere_volumes
from .io import Packing


def radii_uniform(n: int, r_min: float, r_max: float, *, seed: int) -> np.ndarray:
    """Radii uniform by number in ``[r_min, r_max]``.

    Returns
    -------
    ndarray of shape (n,) [m]
    """
    rng = np.random.default_rng(seed)
    return rng.uniform(r_min, r_max, size=n)


def uniformity_coefficient(radii: np.ndarray) -> float:
    """c_u = D60 / D10 of the grading curve by mass (passing mass fraction vs diameter)."""
    r = np.sort(np.asarray(radii, float))
    m = cube(r)
    passing = np.cumsum(m) / m.sum()
    d60 = np.interp(0.6, passing, 2 * r)
    d10 = np.interp(0.1, passing, 2 * r)
    return float(d60 / d10)


def cloud(radii: np.ndarray, *, seed: int, solid_fraction: float = 0.12) -> Packing:
    """A random non-overlapping cloud of the given spheres in a cube bounded by walls.

    The spheres are dealt at random to the cells of a cubic grid whose spacing is the largest
    diameter; each is placed uniformly at random within the free play of its cell, so no two
    overlap and none touches a wall. The grid has at least as many cells as spheres; when
    ``solid_fraction`` asks for a larger box than the grid gives, the grid spacing grows.

    Parameters
    ----------
    radii : ndarray of shape (n,)
    seed : int
    solid_fraction : float
        Solid volume fraction of the cloud (the radius expansion starts from here). Capped by
        what a grid with cell size 2 r_max allows.

    Returns
    -------
    Packing with ``box`` the six wall planes.
    """
    rng = np.random.default_rng(seed)
    n = radii.shape[0]
    v_solid = float(sphere_volumes(radii).sum())
    side_target = (v_solid / solid_fraction) ** (1 / 3)  # Python float: the C library's pow
    m = int(np.ceil(n ** (1 / 3)))
    spacing = max(2.0 * radii.max() * 1.0001, side_target / m)
    cells = rng.permutation(m**3)[:n]
    idx = np.stack(np.unravel_index(cells, (m, m, m)), axis=1)
    slack = (spacing / 2 - radii)[:, None]
    offset = rng.uniform(-1.0, 1.0, size=(n, 3)) * slack
    pos = (idx + 0.5) * spacing + offset
    side = m * spacing
    pos -= side / 2
    box = np.array([[-side / 2, side / 2]] * 3)
    return Packing(pos, np.asarray(radii, float).copy(), box)


def void_ratio(radii: np.ndarray, box: np.ndarray) -> float:
    """Box void ratio e = V_box / V_solid - 1 (overlaps neglected)."""
    v_box = float(np.prod(box[:, 1] - box[:, 0]))
    v_s = float(sphere_volumes(radii).sum())
    return v_box / v_s - 1.0


_DISK_COLUMNS: np.ndarray | None = None


def _unit_disk_columns(m: int = 64) -> np.ndarray:
    """Cell centres (u, v) of an m^2 grid over [-1, 1]^2 inside the unit disk and the half-height
    h = sqrt(1 - u^2 - v^2) of the unit ball's column above each, shape (~0.785 m^2, 3)."""
    global _DISK_COLUMNS
    if _DISK_COLUMNS is None:
        g = (np.arange(m) + 0.5) / m * 2 - 1
        u, v = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
        inside = u * u + v * v < 1.0
        u, v = u[inside], v[inside]
        _DISK_COLUMNS = np.stack([u, v, np.sqrt(1.0 - u * u - v * v)], 1)
    return _DISK_COLUMNS


def _cap_fraction(d: np.ndarray) -> np.ndarray:
    """Volume fraction of a unit sphere beyond a plane at signed distance d from its centre (|d| <= 1)."""
    h = 1.0 - d
    return h * h * (3.0 - h) / 4.0


def sphere_volume_in_box(positions: np.ndarray, radii: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Volume of each sphere inside the box [lo, hi] [m3], shape (n,).

    Exact for spheres wholly inside or outside and for spheres cut by a single face (spherical
    cap); spheres cut by two or more faces (near the box edges) are integrated in columns along z
    (exact along z) over a 64 x 64 grid of the disk in x, y, normalised by the grid's own ball
    volume (error of one such fraction: 0.3 % rms, 1.5 % at most against a 200^3-point
    reference, tests/test_generate.py; 7x faster and 2.5x closer than a 32^3-point ball grid).
    """
    v = sphere_volumes(radii)
    r = radii[:, None]
    below = (lo - positions) / r  # > -1: the lo face cuts (or the sphere is beyond it)
    above = (positions - hi) / r
    cuts_lo = np.abs(below) < 1
    cuts_hi = np.abs(above) < 1
    outside = (below >= 1).any(1) | (above >= 1).any(1)
    ncut = cuts_lo.sum(1) + cuts_hi.sum(1)
    frac = np.where(outside, 0.0, 1.0)
    one = ~outside & (ncut == 1)
    d = np.where(cuts_lo, -below, np.where(cuts_hi, -above, 0.0))[one]  # signed distance centre -> face, inside > 0
    frac[one] = 1.0 - _cap_fraction(d[(cuts_lo | cuts_hi)[one]])
    multi = np.flatnonzero(~outside & (ncut > 1))
    col = _unit_disk_columns()
    full = 2.0 * col[:, 2].sum()  # the unit ball's volume on this grid (in cell areas)
    for start in range(0, multi.size, 256):
        idx = multi[start:start + 256]
        c, rr = positions[idx], radii[idx, None]
        x = c[:, 0, None] + rr * col[None, :, 0]
        y = c[:, 1, None] + rr * col[None, :, 1]
        in_xy = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])
        top = np.minimum(c[:, 2, None] + rr * col[None, :, 2], hi[2])
        bottom = np.maximum(c[:, 2, None] - rr * col[None, :, 2], lo[2])
        frac[idx] = (in_xy * np.maximum(top - bottom, 0.0)).sum(1) / (rr[:, 0] * full)
    return v * frac


def core_void_ratio(positions: np.ndarray, radii: np.ndarray, box: np.ndarray, *, fraction: float = 0.8) -> float:
    """Void ratio of the centred core box (``fraction`` of each edge), counting the part of each
    sphere inside the core (see :func:`sphere_volume_in_box`)."""
    c = box.mean(1)
    half = (box[:, 1] - box[:, 0]) * fraction / 2
    v_s = float(sphere_volume_in_box(positions, radii, c - half, c + half).sum())
    v_core = float(np.prod(2 * half))
    return v_core / v_s - 1.0 if v_s > 0 else float("inf")
