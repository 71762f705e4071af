"""Pore network from the regular (weighted Delaunay) triangulation (paper section 4.1,
design.md section 4).

Pores are the tetrahedra of the regular triangulation of the sphere centres weighted by r^2
(the lower convex hull of the lifted points (x, y, z, |x|^2 - r^2), scipy/qhull "Qt");
constrictions are their triangular facets. Everything is vectorised over tetrahedra and facets.

Definitions
-----------
* pore position: the power centre (equal power distance to the four spheres);
* pore radius: the largest sphere centred inside the tetrahedron that overlaps none of its four
  spheres, max_{x in T} min_i (|x - p_i| - r_i). Where the sphere tangent to all four has its centre
  inside T the two agree; otherwise the maximum lies on the boundary of T and is found among the
  points of the faces equidistant (in |x - p| - r) to three spheres and the points of the edges
  equidistant to two (see :func:`pore_radius`);
* tangent radius: the unconstrained sphere tangent to the four (NaN where none exists);
* constriction radius: the largest circle in the facet plane externally tangent to the three great
  circles (2x2 linear solve for the centre as a function of R, then a quadratic in R); 0 and
  flagged where the throat is closed;
* fluid area of a facet: triangle area minus the three circular sectors 1/2 theta_i r_i^2, plus the
  circular segment beyond the opposite edge where a sphere's circle crosses it (as YADE);
* hydraulic radius of a facet: 2 V / S of its share of the two cells, the double pyramid of the
  facet and the two power centres (YADE's DEM-PFV, :func:`facet_hydraulic_radii`);
* pore void volume: tetrahedron volume minus the four spherical sectors Omega_i r_i^3 / 3
  (Omega_i the solid angle at vertex i); solid surface: sum Omega_i r_i^2. Overlaps of the spheres
  are neglected (a negative result is clipped to 0 and flagged).
"""
from __future__ import annotations

import itertools

import numpy as np
import xarray as xr
from scipy.spatial import ConvexHull

from . import _checks, schema
from .cell import SHIFTS, wrap
from .schema import Var

#: the version of the method behind this module's product: raise it with any change that alters
#: the product's values, and the study (mesoscales.study) recomputes the products made before it
METHOD_VERSION = 2  # 2: facet hydraulic radii; fluid areas add the segments beyond an edge (YADE's)

schema.register("network", {
    "pore_position": Var(("pore", "component"), "m", "power centre of the tetrahedron"),
    "pore_radius": Var(("pore",), "m", "largest sphere centred inside the tetrahedron overlapping none of its spheres"),
    "pore_tangent_radius": Var(("pore",), "m", "radius of the sphere tangent to the four spheres (NaN where none exists)"),
    "pore_tangent_inside": Var(("pore",), None, "1 if the tangent sphere's centre lies inside the tetrahedron"),
    "pore_centre": Var(("pore", "component"), "m", "centre of the largest inscribed sphere (pore_radius)"),
    "pore_vertices": Var(("pore", "vertex"), "1", "0-based particle indices of the tetrahedron"),
    "pore_in_core": Var(("pore",), None, "1 if the pore position lies in the centred core box"),
    "pore_volume": Var(("pore",), "m3", "tetrahedron volume"),
    "pore_void_volume": Var(("pore",), "m3", "void volume of the tetrahedron (spherical sectors removed)"),
    "pore_solid_surface": Var(("pore",), "m2", "sphere surface inside the tetrahedron"),
    "pore_degenerate": Var(("pore",), None, "1 for a sliver/zero-volume tetrahedron (relative volume < 1e-9)"),
    "constriction_radius": Var(("constriction",), "m", "largest circle in the facet plane tangent to the three great circles (0 if closed)"),
    "constriction_closed": Var(("constriction",), None, "1 if the throat is closed (no tangent circle)"),
    "constriction_pores": Var(("constriction", "side"), "1", "the two pores the facet joins (-1 on the hull)"),
    "constriction_vertices": Var(("constriction", "facet_vertex"), "1", "0-based particle indices of the facet"),
    "constriction_position": Var(("constriction", "component"), "m", "centre of the constriction circle (facet centroid if closed)"),
    "constriction_area": Var(("constriction",), "m2", "facet triangle area"),
    "constriction_fluid_area": Var(("constriction",), "m2", "facet area minus the three circular sectors (plus the segment of a circle "
                                   "beyond the opposite edge)"),
    "constriction_hydraulic_radius": Var(("constriction",), "m", "hydraulic radius 2 V / S of the facet's share of its two cells "
                                         "(YADE's DEM-PFV; V < 0 kept, as YADE does; NaN on the hull)"),
    "hidden_particles": Var(("hidden",), "1", "0-based indices of spheres that are not vertices of the triangulation"),
    "particle_position": Var(("particle", "component"), "m", "sphere centres of the packing"),
    "particle_radius": Var(("particle",), "m", "sphere radii of the packing"),
    "constriction_shift": Var(("constriction", "component"), "1", "periodic cell only: cell shift of the second pore's "
                              "image adjacent to the first (its position is pore_position + shift * cell edge)"),
    "pore_vertex_shift": Var(("pore", "vertex", "component"), "1", "periodic cell only: cell shifts of the tetrahedron's "
                             "vertices (vertex = particle_position + shift * cell edge)"),
    "radius_pdf": Var(("sample", "strain", "quantity", "bin"), "1", "probability density of radius / r_mean"),
    "radius_mode": Var(("sample", "strain", "quantity"), "1", "most probable radius / r_mean: the peak of a Gaussian "
                       "kernel density estimate (Silverman's bandwidth; NaN for fewer than 2 values)"),
    "component": Var(("component",), None, "Cartesian component"),
    "sample": Var(("sample",), None, "sample name"),
    "strain": Var(("strain",), "1", "nominal axial strain |eps_zz|"),
    "bin_centre": Var(("bin",), "1", "radius / r_mean at the bin centre"),
    "quantity": Var(("quantity",), None, "pore, constriction, grain, non_chained_grain"),
})


class NetworkError(ValueError):
    """The packing cannot be triangulated."""


# ---------------------------------------------------------------------------------------------
# triangulation

def regular_triangulation(positions: np.ndarray, radii: np.ndarray) -> dict[str, np.ndarray]:
    """Regular triangulation of spheres (weights r^2) via the lower hull of the lifted points.

    Returns
    -------
    dict with ``tets`` (n_tet, 4) positively oriented, ``hidden`` (k,) sphere indices that are not
    vertices, ``volume`` (n_tet,) signed volumes (> 0), ``degenerate`` (n_tet,) bool.
    """
    if positions.shape[0] < 4:
        raise NetworkError(f"{positions.shape[0]} spheres: a triangulation needs at least 4")
    X = positions - positions.mean(0)  # centre first: the lifted coordinate loses precision far from 0
    scale = np.abs(X).max()
    Xs = X / scale
    lift = (Xs**2).sum(1) - (radii / scale) ** 2
    try:
        hull = ConvexHull(np.c_[Xs, lift], qhull_options="Qt")
    except Exception as exc:  # qhull raises QhullError for flat/degenerate input
        raise NetworkError(f"qhull failed on the lifted points: {str(exc).splitlines()[0]}") from None
    lower = hull.equations[:, 3] < -1e-12
    tets = hull.simplices[lower].astype(np.int64)
    p = positions[tets]
    vol = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6
    neg = vol < 0
    tets[neg] = tets[neg][:, [1, 0, 2, 3]]
    vol = np.abs(vol)
    degenerate = vol < 1e-9 * np.median(vol) if vol.size else np.zeros(0, bool)
    used = np.zeros(positions.shape[0], bool)
    used[tets.ravel()] = True
    return {"tets": tets, "hidden": np.flatnonzero(~used), "volume": vol, "degenerate": degenerate}


def facets(tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique facets and the pores on their two sides.

    Returns
    -------
    verts : ndarray of shape (n_facet, 3) sorted particle indices
    pores : ndarray of shape (n_facet, 2), -1 for a hull facet
    """
    faces = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]], tets[:, [0, 1, 2]]])
    owner = np.tile(np.arange(tets.shape[0]), 4)
    faces = np.sort(faces, axis=1)
    n = int(tets.max()) + 1
    key = (faces[:, 0] * n + faces[:, 1]) * n + faces[:, 2]  # n < 2e6 keeps this inside int64
    ukey, first, inv, cnt = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
    uniq = faces[first]
    if (cnt > 2).any():
        raise NetworkError(f"{int((cnt > 2).sum())} facets shared by more than two tetrahedra (non-manifold triangulation)")
    order = np.argsort(inv, kind="stable")
    starts = np.searchsorted(inv[order], np.arange(uniq.shape[0]))
    pores = np.full((uniq.shape[0], 2), -1, np.int64)
    pores[:, 0] = owner[order[starts]]
    two = cnt == 2
    pores[two, 1] = owner[order[starts[two] + 1]]
    return uniq, pores


# ---------------------------------------------------------------------------------------------
# periodic cells



def _canonical(ids: np.ndarray, shifts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation-invariant keys of simplices given as (particle, cell shift) vertices.

    The vertex with the smallest particle index is the reference: its shift is subtracted from all,
    and the (index, relative shift) codes are sorted. Returns the keys (m, k) and the reference
    vertices' absolute shifts (m, 3).
    """
    rows = np.arange(ids.shape[0])
    ref = np.argmin(ids, axis=1)
    if ((ids == ids[rows, ref][:, None]).sum(1) > 1).any():
        raise NetworkError("periodic cell too small: a simplex holds two images of one sphere (use a larger cell)")
    s0 = shifts[rows, ref]
    rel = shifts - s0[:, None, :] + 3  # relative shifts lie in -2..2 (images of the +-1 layer)
    codes = ids * 343 + (rel[..., 0] * 7 + rel[..., 1]) * 7 + rel[..., 2]
    return np.sort(codes, axis=1), s0


def _group(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows sorted by key and a flag marking the first row of each run of equal keys."""
    order = np.lexsort(keys.T[::-1])
    sk = keys[order]
    first = np.r_[True, (sk[1:] != sk[:-1]).any(1)] if sk.shape[0] else np.zeros(0, bool)
    return order, first


def perturbed_radii(radii: np.ndarray, perturb: float) -> np.ndarray:
    """The radii shifted by a fixed pseudo-random fraction in [-perturb / 2, perturb / 2) of r_mean
    per sphere (Knuth's multiplicative hash of its index: no random state, the same every time).

    Degenerate input (a lattice: 8 cospherical centres per cube) has no unique regular
    triangulation; qhull then triangulates each non-simplicial facet of the lifted hull in its own
    way, with flat (zero-volume) tetrahedra among the pieces. Triangulating with these weights
    makes the input generic; the geometry is computed with the true radii.
    """
    if not perturb:
        return radii
    u = ((np.arange(radii.size, dtype=np.uint64) * np.uint64(2654435761)) % np.uint64(2**32)).astype(float) / 2**32
    return radii + perturb * float(radii.mean()) * (u - 0.5)


def periodic_triangulation(positions: np.ndarray, radii: np.ndarray, box: np.ndarray, *,
                           margin: float | None = None, perturb: float = 0.0) -> dict[str, np.ndarray]:
    """Regular triangulation of a periodic packing (a 3-torus).

    The spheres are wrapped into the cell and replicated in a layer of images ``margin`` thick
    around it; the replicated set is triangulated (:func:`regular_triangulation`) and the
    tetrahedra whose power centre lies in the cell are kept, one per periodic class (duplicates at
    the cell faces removed by translation-invariant keys). The result is exact: a kept tetrahedron
    with orthosphere radius rho could only be invalidated by a sphere closer than
    sqrt(rho^2 + r_max^2) to its power centre, and the margin is enlarged (x 1.5, up to 4 times)
    until every such sphere is among the images.

    Parameters
    ----------
    positions : ndarray of shape (n, 3) [m]
    radii : ndarray of shape (n,) [m]
    box : ndarray of shape (3, 2)
        The periodic cell [[xlo, xhi], ...] [m].
    margin : float, optional
        Initial image-layer thickness [m]; default 3 r_max.
    perturb : float
        Relative size (in r_mean) of a fixed per-sphere radius perturbation used for the
        combinatorics only, for degenerate input (see :func:`build_network`).

    Returns
    -------
    dict with ``tets`` (n_tet, 4) particle indices, ``shifts`` (n_tet, 4, 3) cell shifts of the
    vertices (vertex coordinates = x + shift * L), ``volume`` (n_tet,), ``degenerate`` (n_tet,),
    ``hidden`` (k,), ``margin`` (the layer used).
    """
    box = np.asarray(box, float)
    lo, hi = box[:, 0], box[:, 1]
    Lc = hi - lo
    n = positions.shape[0]
    if n < 4:  # else the error would count the images (a simplex of 4 distinct spheres)
        raise NetworkError(f"{n} sphere{'' if n == 1 else 's'} in the periodic cell: a triangulation needs at least 4")
    pos = wrap(positions, box)
    rmax = float(radii.max())
    margin = 3 * rmax if margin is None else float(margin)
    # degenerate input (a lattice) has no unique triangulation, and qhull may split the images of
    # one cube differently; ``perturb`` (perturbed_radii: the same shift for all images of a
    # sphere) makes the choice generic and the same in every image. The geometry uses the true radii.
    rt = perturbed_radii(radii, perturb)
    for _ in range(5):
        if margin >= Lc.min():
            raise NetworkError(f"periodic cell too small for its spheres: an image layer of {margin:.3g} m is needed, "
                               f"the cell edge is {Lc.min():.3g} m")
        img = pos[None] + SHIFTS[:, None, :] * Lc
        inside = ((img >= lo - margin) & (img <= hi + margin)).all(-1)
        s_idx, p_idx = np.nonzero(inside)
        tri = regular_triangulation(img[s_idx, p_idx], rt[p_idx])
        P = img[s_idx, p_idx][tri["tets"]]
        R = rt[p_idx][tri["tets"]]
        pc = power_centres(P, R)
        eps = 1e-9 * Lc
        keep = np.isfinite(pc).all(1) & ((pc >= lo - eps) & (pc < hi + eps)).all(1)
        rho2 = np.maximum(((pc[keep] - P[keep, 0]) ** 2).sum(1) - R[keep, 0] ** 2, 0)
        room = np.minimum(pc[keep] - (lo - margin), (hi + margin) - pc[keep]).min(1)
        if (np.sqrt(rho2 + rmax**2) <= room).all():
            break
        margin *= 1.5
    else:
        raise NetworkError("periodic triangulation: the image layer did not cover every orthosphere after 4 enlargements")
    tets = p_idx[tri["tets"][keep]]
    shifts = SHIFTS[s_idx[tri["tets"][keep]]]
    keys, _ = _canonical(tets, shifts)
    order, first = _group(keys)
    one = np.sort(order[first])  # one image per class (a centre on a face can be kept twice)
    tets, shifts = tets[one], shifts[one]
    used = np.zeros(pos.shape[0], bool)
    used[tets.ravel()] = True
    return {"tets": tets, "shifts": shifts, "volume": tri["volume"][keep][one],
            "degenerate": tri["degenerate"][keep][one], "hidden": np.flatnonzero(~used), "margin": margin,
            "positions": pos}


def periodic_facets(tets: np.ndarray, shifts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Facets of a periodic triangulation, each shared by exactly two tetrahedra (no hull).

    Returns
    -------
    verts : ndarray of shape (n_facet, 3)
        Particle indices (in the frame of the first pore).
    vshift : ndarray of shape (n_facet, 3, 3)
        Their cell shifts in the first pore's frame.
    pores : ndarray of shape (n_facet, 2)
    pshift : ndarray of shape (n_facet, 3)
        Cell shift of the second pore's image adjacent to the first (its power centre is at
        x_1 + pshift * L).
    """
    F = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
    fid = tets[:, F].reshape(-1, 3)
    fsh = shifts[:, F].reshape(-1, 3, 3)
    owner = np.repeat(np.arange(tets.shape[0]), 4)
    keys, s0 = _canonical(fid, fsh)
    order, first = _group(keys)
    cnt = np.diff(np.r_[np.flatnonzero(first), first.size])
    if (cnt != 2).any():
        raise NetworkError(f"periodic triangulation: {int((cnt != 2).sum())} facets not shared by exactly two "
                           f"tetrahedra (the cell is not closed)")
    a, b = order[0::2], order[1::2]
    return fid[a], fsh[a], np.stack([owner[a], owner[b]], 1), s0[a] - s0[b]


# ---------------------------------------------------------------------------------------------
# geometry kernels (vectorised)

def power_centres(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Power centre of each tetrahedron: equal power |c - p_i|^2 - r_i^2. p (m, 4, 3), r (m, 4)."""
    A = 2 * (p[:, 1:] - p[:, :1])
    b = (p[:, 1:] ** 2).sum(-1) - (p[:, :1] ** 2).sum(-1) - (r[:, 1:] ** 2 - r[:, :1] ** 2)
    return _solve(A, b)


def _inverse(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched closed-form inverse of 2x2 or 3x3 matrices; (inverse, ok) with ok False (and NaN)
    where the matrix is singular relative to its scale."""
    if A.shape[-1] == 2:
        a, b, c, d = A[:, 0, 0], A[:, 0, 1], A[:, 1, 0], A[:, 1, 1]
        det = a * d - b * c
        adj = np.stack([np.stack([d, -b], -1), np.stack([-c, a], -1)], -2)
    else:
        c0, c1, c2 = A[:, :, 0], A[:, :, 1], A[:, :, 2]
        r0, r1, r2 = np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)
        det = (c0 * r0).sum(-1)
        adj = np.stack([r0, r1, r2], -2)  # rows of the inverse times det
    scale = np.abs(A).max(axis=(1, 2)) ** A.shape[-1]
    ok = np.abs(det) > 1e-12 * np.maximum(scale, 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = adj / np.where(ok, det, np.nan)[:, None, None]
    return inv, ok


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched solve of 2x2 / 3x3 systems with NaN for singular ones."""
    inv, _ = _inverse(A)
    return np.einsum("mij,mj->mi", inv, b)


def _smallest_positive_root(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both roots of a R^2 + b R + c = 0 as (m, 2) (NaN where none real), linear where a ~ 0.

    A discriminant within round-off of 0 (|disc| <= 1e-10 (b^2 + |4 a c|)) is a double root: equal
    radii make the edge equations perfect squares, whose computed discriminant is +-1 ulp and
    would otherwise lose the root at random (the candidates are all checked points, so an extra
    root never overestimates a pore radius)."""
    disc = b * b - 4 * a * c
    disc = np.where((disc < 0) & (disc >= -1e-10 * (b * b + np.abs(4 * a * c))), 0.0, disc)
    lin = np.abs(a) < 1e-12 * (np.abs(b) + np.abs(c) + 1e-300)
    sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = (-b - sq) / (2 * a)
        r2 = (-b + sq) / (2 * a)
        rl = -c / b
    roots = np.stack([np.where(lin, rl, r1), np.where(lin, np.nan, r2)], -1)
    return roots, disc


def tangent_spheres(p: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sphere externally tangent to the four spheres: |c - p_i| = r_i + R.

    Returns the smallest positive R (NaN where none) and its centre, shapes (m,) and (m, 3).
    """
    A = 2 * (p[:, 1:] - p[:, :1])
    b0 = (p[:, 1:] ** 2).sum(-1) - (p[:, :1] ** 2).sum(-1) - (r[:, 1:] ** 2 - r[:, :1] ** 2)
    b1 = -2 * (r[:, 1:] - r[:, :1])
    u = _solve(A, b0)
    v = _solve(A, b1)
    w = u - p[:, 0]
    qa = (v * v).sum(-1) - 1
    qb = 2 * ((v * w).sum(-1) - r[:, 0])
    qc = (w * w).sum(-1) - r[:, 0] ** 2
    roots, _ = _smallest_positive_root(qa, qb, qc)
    roots = np.where(roots > 0, roots, np.nan)
    R = np.nanmin(np.where(np.isnan(roots), np.inf, roots), axis=1)
    R = np.where(np.isfinite(R), R, np.nan)
    c = u + v * R[:, None]
    return R, c


def barycentric(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of points x in tetrahedra p (m, 4, 3); x of shape (m, 3) -> (m, 4),
    or (m, k, 3) -> (m, k, 4)."""
    T = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=-1)
    inv, _ = _inverse(T)
    if x.ndim == 2:
        lam = np.einsum("mij,mj->mi", inv, x - p[:, 0])
        return np.concatenate([1 - lam.sum(1, keepdims=True), lam], axis=1)
    lam = np.einsum("mij,mkj->mki", inv, x - p[:, None, 0])
    return np.concatenate([1 - lam.sum(-1, keepdims=True), lam], axis=-1)


def _plane_equidistant(o: np.ndarray, e1: np.ndarray, e2: np.ndarray, q: np.ndarray, rq: np.ndarray):
    """Points x = o + s e1 + t e2 with |x - q_k| - rq_k = R for three spheres k (any position).

    o, e1, e2 (m, 3); q (m, 3, 3); rq (m, 3). Returns candidate points (m, 2, 3) and R (m, 2)
    (NaN where none).
    """
    # |x - q_k|^2 = (R + r_k)^2; subtract k = 0 from k = 1, 2: linear in (s, t, R)
    d = q - o[:, None, :]  # (m, 3, 3)
    dk1 = np.einsum("mkc,mc->mk", d, e1)
    dk2 = np.einsum("mkc,mc->mk", d, e2)
    nk = (d * d).sum(-1)
    # |x - q_k|^2 = s^2 + t^2 - 2 s dk1 - 2 t dk2 + nk
    A = np.stack([np.stack([-2 * (dk1[:, 1] - dk1[:, 0]), -2 * (dk2[:, 1] - dk2[:, 0])], -1),
                  np.stack([-2 * (dk1[:, 2] - dk1[:, 0]), -2 * (dk2[:, 2] - dk2[:, 0])], -1)], 1)
    rhs0 = np.stack([rq[:, 1] ** 2 - rq[:, 0] ** 2 - (nk[:, 1] - nk[:, 0]), rq[:, 2] ** 2 - rq[:, 0] ** 2 - (nk[:, 2] - nk[:, 0])], -1)
    rhs1 = np.stack([2 * (rq[:, 1] - rq[:, 0]), 2 * (rq[:, 2] - rq[:, 0])], -1)
    u = _solve(A, rhs0)
    v = _solve(A, rhs1)
    # substitute into equation k = 0
    w = u - np.stack([dk1[:, 0], dk2[:, 0]], -1)
    h2 = nk[:, 0] - dk1[:, 0] ** 2 - dk2[:, 0] ** 2  # squared distance of q0 from the plane
    qa = (v * v).sum(-1) - 1
    qb = 2 * ((v * w).sum(-1) - rq[:, 0])
    qc = (w * w).sum(-1) + h2 - rq[:, 0] ** 2
    roots, disc = _smallest_positive_root(qa, qb, qc)
    st = u[:, None, :] + v[:, None, :] * roots[:, :, None]
    x = o[:, None, :] + st[..., :1] * e1[:, None, :] + st[..., 1:] * e2[:, None, :]
    return x, roots, disc, st


def constriction_radii(p: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Largest circle in the plane of three sphere centres tangent to their three great circles.

    p (m, 3, 3), r (m, 3). Returns radius (m,) (0 where closed), centre (m, 3), closed (m,) bool.
    """
    o = p[:, 0]
    e1 = p[:, 1] - o
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    n = np.cross(p[:, 1] - o, p[:, 2] - o)
    n /= np.linalg.norm(n, axis=1)[:, None]
    e2 = np.cross(n, e1)
    x, R, disc, _ = _plane_equidistant(o, e1, e2, p, r)
    R = np.where(R > 0, R, np.nan)
    best = np.nanargmin(np.where(np.isnan(R), np.inf, R), axis=1)
    rad = R[np.arange(R.shape[0]), best]
    cen = x[np.arange(R.shape[0]), best]
    closed = ~np.isfinite(rad)
    rad = np.where(closed, 0.0, rad)
    cen = np.where(closed[:, None], p.mean(1), cen)
    return rad, cen, closed


def pore_radius(p: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Largest sphere centred in each tetrahedron overlapping none of its spheres.

    Returns
    -------
    radius : (m,) - may be negative where the four spheres cover the whole tetrahedron
    centre : (m, 3)
    tangent_radius : (m,) unconstrained tangent radius (NaN where none)
    tangent_inside : (m,) bool
    """
    Rt, ct = tangent_spheres(p, r)
    lam = barycentric(p, np.where(np.isfinite(ct), ct, 0.0))
    inside = np.isfinite(Rt) & (lam >= -1e-12).all(1)
    radius = np.where(inside, Rt, np.nan)
    centre = np.where(inside[:, None], ct, np.nan)
    out = np.flatnonzero(~inside)
    if out.size:
        for s in range(0, out.size, 512):  # chunks keep the candidate arrays in cache
            idx = out[s:s + 512]
            rr, cc = _boundary_max(p[idx], r[idx])
            radius[idx] = rr
            centre[idx] = cc
    return radius, centre, Rt, inside


_FACES = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))
_TRIPLES = tuple(itertools.combinations(range(4), 3))
_EDGES = tuple(itertools.combinations(range(4), 2))


_F = np.array(_FACES)  # (4, 3): the vertices of face f (the face opposite vertex f)
_T = np.array(_TRIPLES)  # (4, 3)
_E = np.array(_EDGES)  # (6, 2)
_FTf, _FTt = np.repeat(np.arange(4), 4), np.tile(np.arange(4), 4)  # (face, triple) combinations
_EPe, _EPq = np.repeat(np.arange(6), 6), np.tile(np.arange(6), 6)  # (edge, pair) combinations


def _boundary_max(p: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """max over the boundary of T of the clearance min_k (|x - p_k| - r_k), from its candidate
    points: on each face, the points equidistant (in clearance) from three of the four spheres
    (16 face/triple combinations); on each edge, those equidistant from two (36 edge/pair
    combinations); and the centroid, always admissible. Everything is computed in scalar
    coordinates: the face frames' plane coordinates and heights of the four vertices, and the
    edge parameter t with |a + t (b - a) - p_k|^2 = A t^2 + 2 B_k t + C_k.
    """
    m = p.shape[0]
    # ---- faces: frame (o, e1, e2) of each face and every vertex's plane coordinates
    o = p[:, _F[:, 0]]  # (m, 4, 3)
    f1 = p[:, _F[:, 1]] - o
    f2 = p[:, _F[:, 2]] - o
    l1 = np.sqrt((f1 * f1).sum(-1))  # (m, 4)
    e1 = f1 / l1[..., None]
    nrm = np.cross(f1, f2)
    nrm /= np.sqrt((nrm * nrm).sum(-1))[..., None]
    e2 = np.cross(nrm, e1)
    d = p[:, None, :, :] - o[:, :, None, :]  # (m, face, vertex, 3)
    S = np.einsum("mfkc,mfc->mfk", d, e1)  # plane coordinates of the 4 vertices
    Tt = np.einsum("mfkc,mfc->mfk", d, e2)
    H2 = np.maximum((d * d).sum(-1) - S * S - Tt * Tt, 0.0)  # squared heights over the plane
    NK = S * S + Tt * Tt + H2
    # the (face, triple) combinations, gathered to (m, 16, 3)
    tri = _T[_FTt]  # (16, 3)
    fidx = _FTf[:, None]
    s_k = S[:, fidx, tri]
    t_k = Tt[:, fidx, tri]
    n_k = NK[:, fidx, tri]
    r_k = r[:, tri]
    # |x - q_k|^2 = s^2 + t^2 - 2 s s_k - 2 t t_k + n_k = (R + r_k)^2 ; differences k - 0 linear
    a11 = -2 * (s_k[..., 1] - s_k[..., 0])
    a12 = -2 * (t_k[..., 1] - t_k[..., 0])
    a21 = -2 * (s_k[..., 2] - s_k[..., 0])
    a22 = -2 * (t_k[..., 2] - t_k[..., 0])
    b1 = r_k[..., 1] ** 2 - r_k[..., 0] ** 2 - (n_k[..., 1] - n_k[..., 0])
    b2 = r_k[..., 2] ** 2 - r_k[..., 0] ** 2 - (n_k[..., 2] - n_k[..., 0])
    c1 = 2 * (r_k[..., 1] - r_k[..., 0])
    c2 = 2 * (r_k[..., 2] - r_k[..., 0])
    det = a11 * a22 - a12 * a21
    scale = np.maximum(np.maximum(np.abs(a11), np.abs(a12)), np.maximum(np.abs(a21), np.abs(a22))) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        idet = 1.0 / np.where(np.abs(det) > 1e-12 * np.maximum(scale, 1e-300), det, np.nan)
    us = (a22 * b1 - a12 * b2) * idet
    ut = (a11 * b2 - a21 * b1) * idet
    vs = (a22 * c1 - a12 * c2) * idet
    vt = (a11 * c2 - a21 * c1) * idet
    ws = us - s_k[..., 0]
    wt = ut - t_k[..., 0]
    h2 = n_k[..., 0] - s_k[..., 0] ** 2 - t_k[..., 0] ** 2
    qa = vs * vs + vt * vt - 1
    qb = 2 * (vs * ws + vt * wt - r_k[..., 0])
    qc = ws * ws + wt * wt + h2 - r_k[..., 0] ** 2
    R, _ = _smallest_positive_root(qa, qb, qc)  # (m, 16, 2)
    cs = us[..., None] + vs[..., None] * R  # candidate plane coordinates
    ct = ut[..., None] + vt[..., None] * R
    # inside the face triangle: vertices (0,0), (l1, 0), (a2, b2)
    fa = _F[_FTf]  # the face's own vertices (16, 3)
    a2 = S[:, _FTf, fa[:, 2]][..., None]
    b2f = Tt[:, _FTf, fa[:, 2]][..., None]
    l1f = l1[:, _FTf][..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        lam2 = ct / b2f
        lam1 = (cs - lam2 * a2) / l1f
        okf = (lam1 >= -1e-9) & (lam2 >= -1e-9) & (lam1 + lam2 <= 1 + 1e-9)
    # clearance of each candidate to all 4 spheres, in the face frame
    Sf = S[:, _FTf]
    Tf = Tt[:, _FTf]
    Hf = H2[:, _FTf]
    dmin = None
    for k in range(4):  # a loop over the 4 spheres: reductions over a tiny last axis are slow
        dk = np.sqrt((cs - Sf[..., k, None]) ** 2 + (ct - Tf[..., k, None]) ** 2 + Hf[..., k, None]) - r[:, None, None, k]
        dmin = dk if dmin is None else np.minimum(dmin, dk)
    valf = np.where(okf, dmin, -np.inf)  # (m, 16, 2)
    # ---- edges: x = a + t (b - a); |x - p_k|^2 = A t^2 + 2 B_k t + C_k
    ea = p[:, _E[:, 0]]
    ab = p[:, _E[:, 1]] - ea  # (m, 6, 3)
    A = (ab * ab).sum(-1)  # (m, 6)
    de = ea[:, :, None, :] - p[:, None, :, :]  # (m, 6, 4, 3)
    B = np.einsum("mekc,mec->mek", de, ab)
    C = (de * de).sum(-1)
    pr = _E[_EPq]  # (36, 2) pair of spheres
    ei = _EPe[:, None]
    B0 = B[:, ei, pr[:, :1]][..., 0]
    B1 = B[:, ei, pr[:, 1:]][..., 0]
    C0 = C[:, ei, pr[:, :1]][..., 0]
    C1 = C[:, ei, pr[:, 1:]][..., 0]
    Dr = r[:, pr[:, 0]] - r[:, pr[:, 1]]
    Ae = A[:, _EPe]
    g1 = 2 * (B0 - B1)
    g0 = C0 - C1 - Dr * Dr
    qa = g1 * g1 - 4 * Dr * Dr * Ae
    qb = 2 * g1 * g0 - 8 * Dr * Dr * B1
    qc = g0 * g0 - 4 * Dr * Dr * C1
    te, _ = _smallest_positive_root(qa, qb, qc)  # (m, 36, 2)
    # equal radii: the squared equation is a perfect square whose double root the quadratic only
    # resolves to sqrt(eps); its linear form g1 t + g0 = 0 is exact
    eq = Dr * Dr <= 1e-14 * Ae
    with np.errstate(divide="ignore", invalid="ignore"):
        te[..., 0] = np.where(eq, -g0 / g1, te[..., 0])
    te[..., 1] = np.where(eq, np.nan, te[..., 1])
    oke = (te >= 0) & (te <= 1)
    Be = B[:, _EPe]
    Ce = C[:, _EPe]
    tt = np.where(oke, te, 0.0)
    att = Ae[..., None] * tt * tt
    dmin = None
    for k in range(4):
        dk = np.sqrt(np.maximum(att + 2 * Be[..., k, None] * tt + Ce[..., k, None], 0.0)) - r[:, None, None, k]
        dmin = dk if dmin is None else np.minimum(dmin, dk)
    vale = np.where(oke, dmin, -np.inf)  # (m, 36, 2)
    # ---- centroid (always admissible)
    cen = p.mean(1)
    dc = cen[:, None, :] - p
    valc = (np.sqrt((dc * dc).sum(-1)) - r).min(-1)
    vf = valf.reshape(m, -1)
    ve = vale.reshape(m, -1)
    kf = np.argmax(vf, 1)
    ke = np.argmax(ve, 1)
    rows = np.arange(m)
    bf = vf[rows, kf]
    be = ve[rows, ke]
    best = np.maximum(np.maximum(bf, be), valc)
    # centre of the winner
    fcomb = kf // 2
    fi = _FTf[fcomb]
    xf = o[rows, fi] + cs.reshape(m, -1)[rows, kf][:, None] * e1[rows, fi] + ct.reshape(m, -1)[rows, kf][:, None] * e2[rows, fi]
    ecomb = ke // 2
    eidx = _EPe[ecomb]
    xe = ea[rows, eidx] + te.reshape(m, -1)[rows, ke][:, None] * ab[rows, eidx]
    X = np.where((best == valc)[:, None], cen, np.where((best == bf)[:, None], xf, xe))
    return best, X


def triangle_angles(p: np.ndarray) -> np.ndarray:
    """Interior angles (m, 3) of triangles p (m, 3, 3)."""
    out = np.empty(p.shape[:2])
    for k in range(3):
        a = p[:, (k + 1) % 3] - p[:, k]
        b = p[:, (k + 2) % 3] - p[:, k]
        cosang = (a * b).sum(-1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        out[:, k] = np.arccos(np.clip(cosang, -1, 1))
    return out


def trihedral_angle(o: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Solid angle (m,) [sr] at points o (m, 3) of the trihedra spanned by a, b, c (m, 3) each
    (Van Oosterom & Strackee, IEEE Trans. Biomed. Eng. 30, 125, 1983)."""
    a, b, c = a - o, b - o, c - o
    la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
    num = np.abs(np.einsum("ij,ij->i", a, np.cross(b, c)))
    den = la * lb * lc + (a * b).sum(1) * lc + (a * c).sum(1) * lb + (b * c).sum(1) * la
    return 2 * np.arctan2(num, den)


def solid_angles(p: np.ndarray) -> np.ndarray:
    """Solid angle (m, 4) at each vertex of tetrahedra p (m, 4, 3)."""
    out = np.empty(p.shape[:2])
    for k in range(4):
        a, b, c = (p[:, j] for j in range(4) if j != k)
        out[:, k] = trihedral_angle(p[:, k], a, b, c)
    return out


def fluid_areas(q: np.ndarray, rq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fluid area of facets q (m, 3, 3) of spheres rq (m, 3): the triangle area minus the three
    circular sectors 1/2 theta_i r_i^2, plus, where a sphere's circle crosses the opposite edge
    (its centre projecting between the edge's ends), the circular segment beyond that edge, which
    the sector counted but the triangle does not hold (YADE's ``checkSphereFacetOverlap``, which
    adds the first such segment only; two in one facet, both added here, take two large spheres
    each crossing the edge between the other two).

    Returns the triangle areas (m,) and the signed fluid areas (m,) [m2] (negative where
    overlapping spheres' sectors cover more than the triangle)."""
    area = 0.5 * np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), axis=1)
    fluid = area - 0.5 * (triangle_angles(q) * rq**2).sum(1)
    for k in range(3):
        o, e1, e2 = q[:, k], q[:, (k + 1) % 3], q[:, (k + 2) % 3]
        edge = e2 - e1
        l2 = (edge**2).sum(1)
        along = np.einsum("ij,ij->i", o - e1, edge)
        m = (np.cross(o - e1, edge) ** 2).sum(1) / l2  # squared distance of the centre to the edge's line
        r2 = rq[:, k] ** 2
        cut = (along >= 0) & (along <= l2) & (m < r2)
        theta = 2 * np.arccos(np.sqrt(np.minimum(m / r2, 1.0)))
        chord = 2 * np.sqrt(np.maximum(r2 - m, 0.0))
        fluid = fluid + np.where(cut, 0.5 * (theta * r2 - chord * np.sqrt(m)), 0.0)
    return area, fluid


def facet_hydraulic_radii(q: np.ndarray, rq: np.ndarray, c1: np.ndarray, c2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hydraulic radius R_h = 2 V / S of each facet's share of its two cells (YADE's DEM-PFV:
    ``computeHydraulicRadius``, Chareyre et al., Transp. Porous Media 94, 2012).

    The share is the double pyramid of the facet q (m, 3, 3) and the two power centres c1, c2
    (m, 3), of volume |A . (c1 - c2)| / 3 (A the facet's area vector); it splits into the three
    tetrahedra (x_k, x_l, c1, c2) of the facet's edges. S is the sphere surface inside them,
    sum of Omega r_k^2 over the two tetrahedra at each facet sphere k (Omega the solid angle at
    x_k), and V their volume minus the spherical sectors, sum of Omega r_k^3 / 3.

    Returns R_h (m,) [m] and the void volumes V (m,) [m3]: V < 0 where the spheres fill more than
    the share (the power centres close to the facet), which YADE keeps (its conductance squares
    R_h). NaN where a power centre is NaN (a hull facet's missing side, a flat tetrahedron); 0
    where S is 0.
    """
    area_vec = 0.5 * np.cross(q[:, 0] - q[:, 2], q[:, 1] - q[:, 2])
    vol = np.abs(np.einsum("ij,ij->i", area_vec, c1 - c2)) / 3
    solid_v = np.zeros(q.shape[0])
    solid_s = np.zeros(q.shape[0])
    for k in range(3):
        for o in range(3):
            if o != k:
                om = trihedral_angle(q[:, k], q[:, o], c1, c2)
                solid_v += om * rq[:, k] ** 3 / 3
                solid_s += om * rq[:, k] ** 2
    void = vol - solid_v
    with np.errstate(divide="ignore", invalid="ignore"):
        rh = np.where(solid_s > 0, 2 * void / solid_s, 0.0)
    rh = np.where(np.isfinite(c1).all(1) & np.isfinite(c2).all(1), rh, np.nan)
    return rh, void


# ---------------------------------------------------------------------------------------------
# the network

def build_network(positions: np.ndarray, radii: np.ndarray, *, box: np.ndarray | None = None, core: float = 0.83,
                  periodic: bool = False) -> xr.Dataset:
    """The pore network of a sphere packing as a ``network`` Dataset (see ``data_schema.md``).

    Parameters
    ----------
    positions : ndarray of shape (n, 3) [m]
    radii : ndarray of shape (n,) [m]
    box : ndarray of shape (3, 2), optional
        Walls; defaults to the spheres' bounding box. Defines the core box. With ``periodic``:
        the periodic cell (required).
    core : float
        Core box fraction of each edge (the paper's 0.83); pores whose position lies inside are
        flagged ``pore_in_core``. A periodic network has no core: every pore is in it.
    periodic : bool
        Triangulate the packing as a 3-torus (:func:`periodic_triangulation`): every facet joins
        two pores, ``constriction_shift`` gives the cell shift of the second pore's image across
        the periodic faces and ``pore_vertex_shift`` the vertices' shifts (vertex coordinates
        x + shift * L).
    """
    if not 0 < core <= 1:
        raise ValueError(f"core = {core!r} must be in (0, 1]")
    positions, radii = _checks.packing(positions, radii)
    if box is not None:
        box = _checks.box(box, centres=None if periodic else positions)
    if periodic:
        if box is None:
            raise NetworkError("a periodic network needs its cell: give box")
        Lc = box[:, 1] - box[:, 0]
        for perturb in (0.0, 1e-4):
            # qhull merges the facets of exactly cospherical points (lattices) within its own
            # tolerance and may then split the images of one cell differently, which leaves facets
            # unmatched; a per-sphere perturbation of 1e-4 r_mean (1e-5 was not enough for a cubic
            # lattice) then makes the split the same everywhere
            tri = periodic_triangulation(positions, radii, box, perturb=perturb)
            try:
                fv, fsh, fp, pshift = periodic_facets(tri["tets"], tri["shifts"])
                break
            except NetworkError:
                if perturb:
                    raise
        positions = tri["positions"]
        tets, vsh = tri["tets"], tri["shifts"]
        p = positions[tets] + vsh * Lc
        q = positions[fv] + fsh * Lc
    else:
        perturb = 0.0
        tri = regular_triangulation(positions, radii)
        if tri["degenerate"].any():
            # flat tetrahedra (no power centre, no flow through them) from exactly cospherical
            # centres: triangulate again with weights made generic (perturbed_radii; 1e-4 r_mean,
            # as the periodic cell needs), and keep that if it has fewer
            alt = regular_triangulation(positions, perturbed_radii(radii, 1e-4))
            if alt["degenerate"].sum() < tri["degenerate"].sum():
                tri, perturb = alt, 1e-4
        tets = tri["tets"]
        p = positions[tets]
        fv, fp = facets(tets)
        q = positions[fv]
    r = radii[tets]
    pc = power_centres(p, r)
    prad, pcen, trad, tin = pore_radius(p, r)
    vol = tri["volume"]
    om = solid_angles(p)
    void = vol - (om * r**3).sum(1) / 3
    surf = (om * r**2).sum(1)
    rq = radii[fv]
    crad, ccen, closed = constriction_radii(q, rq)
    area, fluid = fluid_areas(q, rq)
    two = (fp >= 0).all(1)
    c1 = np.full((fp.shape[0], 3), np.nan)
    c2 = np.full((fp.shape[0], 3), np.nan)
    c1[two] = pc[fp[two, 0]]
    c2[two] = pc[fp[two, 1]] + (pshift[two] * Lc if periodic else 0.0)  # the image adjacent to the first pore
    rh, facet_void = facet_hydraulic_radii(q, rq, c1, c2)
    if box is None:
        lo = (positions - radii[:, None]).min(0)
        hi = (positions + radii[:, None]).max(0)
        box = np.stack([lo, hi], 1)
    if periodic:
        in_core = np.isfinite(pc).all(1)
    else:
        c = box.mean(1)
        half = (box[:, 1] - box[:, 0]) * core / 2
        in_core = np.isfinite(pc).all(1) & (np.abs(pc - c) <= half).all(1)
    ds = xr.Dataset(
        {
            "pore_position": (("pore", "component"), pc),
            "pore_radius": (("pore",), prad),
            "pore_centre": (("pore", "component"), pcen),
            "pore_tangent_radius": (("pore",), trad),
            "pore_tangent_inside": (("pore",), tin.astype(np.int8)),
            "pore_vertices": (("pore", "vertex"), tets),
            "pore_in_core": (("pore",), in_core.astype(np.int8)),
            "pore_volume": (("pore",), vol),
            "pore_void_volume": (("pore",), np.clip(void, 0, None)),
            "pore_solid_surface": (("pore",), surf),
            "pore_degenerate": (("pore",), tri["degenerate"].astype(np.int8)),
            "constriction_radius": (("constriction",), crad),
            "constriction_closed": (("constriction",), closed.astype(np.int8)),
            "constriction_pores": (("constriction", "side"), fp),
            "constriction_vertices": (("constriction", "facet_vertex"), fv),
            "constriction_position": (("constriction", "component"), ccen),
            "constriction_area": (("constriction",), area),
            "constriction_fluid_area": (("constriction",), np.abs(fluid)),
            "constriction_hydraulic_radius": (("constriction",), rh),
            "hidden_particles": (("hidden",), tri["hidden"]),
            "particle_position": (("particle", "component"), positions),
            "particle_radius": (("particle",), radii),
        },
        coords={"component": ["x", "y", "z"]},
        attrs={"core_fraction": 1.0 if periodic else core, "box": box.ravel().tolist(), "r_mean": float(radii.mean()),
               "n_particles": int(radii.size), "n_hidden": int(tri["hidden"].size),
               "n_negative_void": int((void < 0).sum()), "n_negative_fluid_area": int((fluid < 0).sum()),
               "n_negative_facet_void": int((facet_void[two] < 0).sum()),
               "n_degenerate": int(tri["degenerate"].sum()), "boundary": "periodic" if periodic else "walls",
               "definitions": "pore radius: max-min sphere centred inside the tetrahedron; constriction: circle tangent "
                              "to the 3 great circles in the facet plane; void volume and fluid area neglect overlaps"},
    )
    if periodic:
        ds["constriction_shift"] = (("constriction", "component"), pshift.astype(np.int8))
        ds["pore_vertex_shift"] = (("pore", "vertex", "component"), vsh.astype(np.int8))
        ds.attrs["image_margin"] = float(tri["margin"])
    ds.attrs["weight_perturbation"] = perturb
    return ds


def density_mode(values: np.ndarray, *, lo: float = 0.0, hi: float = 2.0, points: int = 2000) -> float:
    """The most probable value of a sample: the peak of its Gaussian kernel density estimate.

    The bandwidth is Silverman's rule, 0.9 min(sd, IQR / 1.34) n^(-1/5): robust to the long tail
    of the constriction radii, which inflates the standard deviation. The estimate is binned: a
    histogram on ``points`` bins over [``lo``, ``hi``] convolved with the kernel (O(n), against
    O(n x points) for the kernel sum), which places the peak to within half a bin (5e-4 on the
    default [0, 2]). A histogram's fullest bin, the earlier estimate, is only as fine as its bins
    (0.05 r_mean for 40 bins over [0, 2]).

    Parameters
    ----------
    values : ndarray of shape (n,)
    lo, hi : float
        The range searched; values outside still count in the bandwidth, not in the density.

    Returns
    -------
    float, NaN for fewer than 2 values or none in [lo, hi]; the value itself where all are equal.
    """
    from scipy.ndimage import gaussian_filter1d

    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return float("nan")
    q75, q25 = np.percentile(v, [75, 25])
    spread = min(float(v.std()), float(q75 - q25) / 1.34) or float(v.std())
    if not spread > 0:  # all equal (a monodisperse packing's grains): that value
        return float(v[0]) if lo <= v[0] <= hi else float("nan")
    h = 0.9 * spread * v.size ** -0.2
    counts, edges = np.histogram(v, points, range=(lo, hi))
    if not counts.any():
        return float("nan")
    dens = gaussian_filter1d(counts.astype(float), h / (edges[1] - edges[0]), mode="constant", truncate=5.0)
    k = int(np.argmax(dens))
    return float(0.5 * (edges[k] + edges[k + 1]))


def radius_pdfs(net: xr.Dataset, radii: np.ndarray, *, non_chained: np.ndarray | None = None, bins: int = 40,
                r_max: float = 2.0) -> xr.Dataset:
    """Probability densities of pore (core pores), constriction (interior facets of core pores,
    open throats), grain and non-chained grain radii, in units of r_mean; each integrates to 1.
    With each its most probable radius, ``radius_mode`` (:func:`density_mode`)."""
    rm = float(net.attrs["r_mean"])
    edges = np.linspace(0, r_max, bins + 1)
    core = net["pore_in_core"].values.astype(bool)
    pr = net["pore_radius"].values[core]
    cp = net["constriction_pores"].values
    inner = (cp >= 0).all(1)
    cc = np.zeros(cp.shape[0], bool)
    cc[inner] = core[cp[inner, 0]] & core[cp[inner, 1]]
    cr = net["constriction_radius"].values[cc & (net["constriction_closed"].values == 0)]
    data = {"pore": pr, "constriction": cr, "grain": radii}
    if non_chained is not None:
        data["non_chained_grain"] = radii[np.asarray(non_chained, bool)]
    pdf = np.array([np.histogram(v / rm, edges, density=True)[0] if v.size else np.zeros(bins) for v in data.values()])
    mode = [density_mode(v / rm, hi=r_max) for v in data.values()]
    return xr.Dataset({"radius_pdf": (("quantity", "bin"), pdf), "radius_mode": (("quantity",), mode)},
                      coords={"quantity": list(data), "bin_centre": ("bin", 0.5 * (edges[1:] + edges[:-1]))})


def radius_modes(stats: xr.Dataset) -> xr.DataArray:
    """The most probable radii / r_mean of a ``network_stats`` dataset (``radius_mode``, over its
    other dimensions and ``quantity``); for one written before it had them, the centres of the
    fullest bins of ``radius_pdf`` (0.05 r_mean wide by default)."""
    if "radius_mode" in stats:
        return stats["radius_mode"]
    return stats["bin_centre"].isel(bin=stats["radius_pdf"].argmax("bin")).drop_vars("bin_centre")
