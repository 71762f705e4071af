"""Force chains after Peters et al., Phys. Rev. E 72, 041307 (2005) (design.md section 2).

Plain functions on arrays (particle stress, principal stress, chain finding, lifespans) and thin
xarray wrappers over snapshot datasets.

Definitions (defaults; the alternatives are keyword options):

* particle stress sigma_p = -(1/V_p) sum_c sym(f_c (x) l_c), l_c = x_c - x_p, f_c the force on p,
  V_p the particle's own volume, wall contacts included; compression positive;
* sigma1_p = largest (most compressive) principal stress, v_p its unit direction;
* highly stressed: sigma1_p >= the mean of sigma1 over all particles;
* link p-q: they touch, both highly stressed, v_p and v_q within ``angle_deg`` of the branch line
  (either sense);
* quasi-linear chains (default): in each sense of v_p a particle keeps only its best-aligned link;
  a link survives if both ends keep it. ``branching=True`` keeps every link;
* chains: connected components of the surviving links with >= ``min_length`` particles.
"""
from __future__ import annotations

import numpy as np
import xarray as xr
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from . import _checks, schema
from .schema import Var

#: the version of the method behind this module's product: raise it with any change that alters
#: the product's values, and the study (mesoscales.study) recomputes the products made before it
METHOD_VERSION = 1

schema.register("chains", {
    "sample": Var(("sample",), None, "sample name"),
    "strain": Var(("strain",), "1", "nominal axial strain |eps_zz|"),
    "component": Var(("component",), None, "Cartesian component"),
    "principal_stress": Var(("sample", "strain", "particle"), "Pa", "largest compressive principal stress of the particle"),
    "principal_direction": Var(("sample", "strain", "particle", "component"), "1", "unit direction of the largest compressive principal stress"),
    "mean_stress_particle": Var(("sample", "strain", "particle"), "Pa", "mean stress tr(sigma_p)/3 of the particle"),
    "chained": Var(("sample", "strain", "particle"), None, "particle belongs to a force chain (1) or not (0)"),
    "chain_id": Var(("sample", "strain", "particle"), "1", "index of the particle's chain within its snapshot, -1 if none"),
    "radius": Var(("sample", "strain", "particle"), "m", "particle radius"),
    "chained_fraction": Var(("sample", "strain"), "1", "fraction of particles that are chained"),
    "chain_count": Var(("sample", "strain"), "1", "number of force chains"),
    "mean_chain_length": Var(("sample", "strain"), "1", "mean number of particles per chain"),
    "chained_volume_fraction": Var(("sample", "strain"), "1", "volume of chained spheres over the box volume"),
    "stress_threshold": Var(("sample", "strain"), "Pa", "mean of sigma1 over all particles (the highly-stressed threshold)"),
    "link_count": Var(("sample", "strain"), "1", "number of chain links of the snapshot (ragged count)"),
    "link_i": Var(("link",), "1", "first particle of a chain link"),
    "link_j": Var(("link",), "1", "second particle of a chain link"),
    "lifespan": Var(("sample", "particle"), "1", "strain interval during which a particle chained at the first strain stays chained (NaN if not chained there)"),
    "lifespan_censored": Var(("sample", "particle"), None, "1 if the particle was still chained at the last snapshot (lifespan is a lower bound)"),
})
schema.DIMENSIONS.setdefault("link", "chain link (ragged over snapshots)")


# ---------------------------------------------------------------------------------------------
# arrays

def particle_stress(n: int, i: np.ndarray, j: np.ndarray, force: np.ndarray, point: np.ndarray,
                    positions: np.ndarray, radii: np.ndarray, *, branch: np.ndarray | None = None) -> np.ndarray:
    """Love-Weber stress of every particle, compression positive.

    Parameters
    ----------
    n : int
        Number of particles.
    i, j : ndarray of shape (n_contact,)
        Particle indices; ``j < 0`` for walls (then only i receives the contact).
    force : ndarray of shape (n_contact, 3)
        Force on i exerted by j [N] (normal + tangential).
    point : ndarray of shape (n_contact, 3)
        Contact points [m].
    positions : ndarray of shape (n, 3) [m]
    radii : ndarray of shape (n,) [m]
    branch : ndarray of shape (n_contact, 3), optional
        x_j - x_i [m]; in a periodic cell the minimum image, so that j's lever is taken from its
        image next to i (default positions[j] - positions[i]).

    Returns
    -------
    ndarray of shape (n, 3, 3) [Pa], symmetric: -(1/V_p) sum_c sym(f_c (x) (x_c - x_p)).
    A particle with no contact has zero stress.

    Raises
    ------
    ValueError
        For arrays of the wrong shape, a contact index out of range or of a particle with
        itself, and a force, contact point, branch, position or radius that is not finite.
    """
    return _stress(*_checked(n, i, j, force, point, positions, radii, branch))


def _checked(n, i, j, force, point, positions, radii, branch) -> tuple:
    """The arguments of :func:`particle_stress`, checked (mesoscales._checks) and as arrays."""
    positions, radii = _checks.packing(positions, radii)
    if positions.shape[0] != n:
        raise ValueError(f"n = {n} particles, but positions has {positions.shape[0]} rows")
    i, j, v = _checks.contacts(n, i, j, force=force, point=point, branch=branch)
    return n, i, j, v["force"], v["point"], positions, radii, v["branch"]


def _stress(n, i, j, force, point, positions, radii, branch) -> np.ndarray:
    """:func:`particle_stress` of checked arrays."""
    pp = j >= 0
    # contributions to i (force f, lever x_c - x_i) and to j (force -f, lever x_c - x_j)
    owner = np.concatenate([i, j[pp]])
    f = np.concatenate([force, -force[pp]])
    xj = positions[j[pp]] if branch is None else positions[i[pp]] + np.asarray(branch)[pp]
    lever = np.concatenate([point - positions[i], point[pp] - xj])
    outer = f[:, :, None] * lever[:, None, :]
    outer = 0.5 * (outer + outer.transpose(0, 2, 1))
    flat = outer.reshape(-1, 9)
    s = np.empty((n, 9))
    for k in range(9):  # 9 tensor components, each a vectorised bincount over contacts
        s[:, k] = np.bincount(owner, weights=flat[:, k], minlength=n)
    vol = 4.0 / 3.0 * np.pi * radii**3
    return -(s / vol[:, None]).reshape(n, 3, 3)


def principal(sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest (compressive) principal stress and its unit direction.

    Parameters
    ----------
    sigma : ndarray of shape (n, 3, 3), symmetric, compression positive

    Returns
    -------
    sigma1 : ndarray of shape (n,) [Pa]
    direction : ndarray of shape (n, 3), unit vectors (sign arbitrary)
    """
    w, v = np.linalg.eigh(sigma)
    return w[:, -1], v[:, :, -1]


def find_links(i: np.ndarray, j: np.ndarray, positions: np.ndarray, sigma1: np.ndarray, direction: np.ndarray, *,
               angle_deg: float = 45.0, branching: bool = False, threshold: float | None = None,
               branch: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Chain links among particle-particle contacts (``branch``: x_j - x_i per contact, the
    minimum image in a periodic cell; default from ``positions``).

    Returns
    -------
    link_i, link_j : ndarray of shape (n_link,)
    """
    _check_angle(angle_deg)
    i, j, v = _checks.contacts(np.asarray(positions).shape[0], i, j, branch=branch)
    return _links(i, j, positions, sigma1, direction, angle_deg, branching, threshold, v["branch"])


def _check_angle(angle_deg: float) -> None:
    if not 0 < angle_deg < 90:
        raise ValueError(f"angle_deg = {angle_deg!r} must be in (0, 90)")


def _links(i, j, positions, sigma1, direction, angle_deg, branching, threshold, branch) -> tuple[np.ndarray, np.ndarray]:
    """:func:`find_links` of checked contacts."""
    m = j >= 0
    i, j = i[m], j[m]
    br = None if branch is None else np.asarray(branch)[m]
    if threshold is None:
        threshold = float(sigma1.mean()) if sigma1.size else 0.0
    # "higher than the mean": at least the mean, with a round-off margin so that equal stresses pass
    high = sigma1 >= threshold - 1e-12 * abs(threshold)
    high &= sigma1 > 0
    keep = high[i] & high[j]
    i, j = i[keep], j[keep]
    b = positions[j] - positions[i] if br is None else br[keep].copy()
    b /= np.linalg.norm(b, axis=1)[:, None]
    ci = np.einsum("ck,ck->c", direction[i], b)  # v_i . b_ij
    cj = -np.einsum("ck,ck->c", direction[j], b)  # v_j . b_ji
    cmin = np.cos(np.radians(angle_deg))
    ok = (np.abs(ci) >= cmin) & (np.abs(cj) >= cmin)
    i, j, ci, cj = i[ok], j[ok], ci[ok], cj[ok]
    if branching or i.size == 0:
        return i, j
    # each particle keeps, in each sense of its direction, only its best-aligned link
    nl = i.size
    owner = np.concatenate([i, j])
    sense = np.concatenate([ci > 0, cj > 0]).astype(np.int64)
    score = np.abs(np.concatenate([ci, cj]))
    key = owner * 2 + sense
    order = np.lexsort((-score, key))
    first = np.ones(order.size, bool)
    first[1:] = key[order[1:]] != key[order[:-1]]
    kept = np.zeros(2 * nl, bool)
    kept[order[first]] = True
    both = kept[:nl] & kept[nl:]
    return i[both], j[both]


def chains_from_links(n: int, link_i: np.ndarray, link_j: np.ndarray, *, min_length: int = 3) -> np.ndarray:
    """Chain index of every particle (connected components of the links with >= ``min_length``
    particles, numbered 0.. by decreasing size); -1 for particles in no chain. Shape (n,)."""
    if min_length < 2:
        raise ValueError(f"min_length = {min_length!r} must be >= 2")
    g = coo_matrix((np.ones(link_i.size), (link_i, link_j)), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    size = np.bincount(lab)
    good = size[lab] >= min_length
    out = np.full(n, -1, np.int64)
    if good.any():
        labs = np.unique(lab[good])
        order = labs[np.argsort(-size[labs], kind="stable")]
        remap = np.full(size.size, -1, np.int64)
        remap[order] = np.arange(order.size)
        out[good] = remap[lab[good]]
    return out


def find_chains(n: int, i: np.ndarray, j: np.ndarray, force: np.ndarray, point: np.ndarray, positions: np.ndarray,
                radii: np.ndarray, *, angle_deg: float = 45.0, min_length: int = 3, branching: bool = False,
                branch: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The whole analysis of one snapshot (``branch``: x_j - x_i per contact, the minimum image in
    a periodic cell).

    Returns
    -------
    dict with ``sigma`` (n, 3, 3), ``sigma1`` (n,), ``direction`` (n, 3), ``chain_id`` (n,),
    ``link_i``, ``link_j`` (n_link,) (only links inside chains), ``threshold`` (float).
    """
    _check_angle(angle_deg)
    # checked once, for both steps
    n, i, j, force, point, positions, radii, branch = _checked(n, i, j, force, point, positions, radii, branch)
    sigma = _stress(n, i, j, force, point, positions, radii, branch)
    s1, v = principal(sigma)
    thr = float(s1.mean())
    li, lj = _links(i, j, positions, s1, v, angle_deg, branching, thr, branch)
    cid = chains_from_links(n, li, lj, min_length=min_length)
    inchain = cid[li] >= 0
    return {"sigma": sigma, "sigma1": s1, "direction": v, "chain_id": cid, "link_i": li[inchain], "link_j": lj[inchain],
            "threshold": thr}


def chain_statistics(chain_id: np.ndarray) -> dict[str, float]:
    """chained_fraction, chain_count and mean_chain_length (particles per chain; NaN if no chain)."""
    n = chain_id.size
    c = chain_id[chain_id >= 0]
    count = int(c.max() + 1) if c.size else 0
    return {"chained_fraction": c.size / n if n else float("nan"), "chain_count": count,
            "mean_chain_length": c.size / count if count else float("nan")}


def lifespan(chained: np.ndarray, strains: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lifespan of the particles chained at the first strain.

    Parameters
    ----------
    chained : ndarray of shape (n_strain, n) of bool
    strains : ndarray of shape (n_strain,)

    Returns
    -------
    lifespan : ndarray of shape (n,)
        Strain at the first snapshot where the particle is no longer chained minus the first
        strain (resolution: the snapshot spacing); NaN for particles not chained at the first
        strain.
    censored : ndarray of shape (n,) of bool
        Still chained at the last snapshot (the lifespan is then a lower bound: last - first).
    """
    chained = np.asarray(chained, bool)
    start = chained[0]
    lost = ~chained
    lost[0] = False
    any_lost = lost.any(0)
    first_lost = np.argmax(lost, axis=0)
    span = np.where(any_lost, strains[first_lost] - strains[0], strains[-1] - strains[0])
    span = np.where(start, span, np.nan)
    return span, start & ~any_lost


# ---------------------------------------------------------------------------------------------
# xarray wrappers

def analyse_snapshot(snap: xr.Dataset, **kw) -> dict[str, np.ndarray]:
    """:func:`find_chains` on one snapshot Dataset (see :func:`mesoscales.snapshots.select`)."""
    from .snapshots import contacts_of

    c = contacts_of(snap)
    pos = snap["position"].values
    rad = snap["radius"].values
    return find_chains(pos.shape[0], c.i, c.j, c.force, c.point, pos, rad, branch=c.branch, **kw)


def chains_dataset(snaps: xr.Dataset, *, angle_deg: float = 45.0, min_length: int = 3, branching: bool = False) -> xr.Dataset:
    """Force chains of every snapshot of a snapshot Dataset (dims sample, strain; either optional).

    Returns a ``chains`` product Dataset with per-particle and per-snapshot variables, the chain
    links as a ragged array and the lifespans of the particles chained at the first strain.
    """
    from .snapshots import select

    samples = [str(s) for s in snaps["sample"].values] if "sample" in snaps.dims else [None]
    strains = snaps["strain"].values if "strain" in snaps.dims else np.array([0.0])
    n = snaps.sizes["particle"]
    S, T = len(samples), len(strains)
    s1 = np.zeros((S, T, n))
    direc = np.zeros((S, T, n, 3))
    pmean = np.zeros((S, T, n))
    cid = np.zeros((S, T, n), np.int64)
    rad = np.zeros((S, T, n))
    stats = {k: np.zeros((S, T)) for k in ("chained_fraction", "chain_count", "mean_chain_length",
                                          "chained_volume_fraction", "stress_threshold")}
    counts = np.zeros((S, T), np.int64)
    li_all, lj_all = [], []
    for a, s in enumerate(samples):
        for b, e in enumerate(strains):
            snap = select(snaps, sample=s, strain=float(e) if "strain" in snaps.dims else None)
            r = analyse_snapshot(snap, angle_deg=angle_deg, min_length=min_length, branching=branching)
            s1[a, b], direc[a, b], cid[a, b] = r["sigma1"], r["direction"], r["chain_id"]
            pmean[a, b] = np.trace(r["sigma"], axis1=1, axis2=2) / 3
            rad[a, b] = snap["radius"].values
            st = chain_statistics(r["chain_id"])
            for k, v in st.items():
                stats[k][a, b] = v
            wp = snap["wall_position"].values.reshape(3, 2)
            vbox = float(np.prod(wp[:, 1] - wp[:, 0]))
            stats["chained_volume_fraction"][a, b] = float((4 / 3 * np.pi * rad[a, b][r["chain_id"] >= 0] ** 3).sum()) / vbox
            stats["stress_threshold"][a, b] = r["threshold"]
            counts[a, b] = r["link_i"].size
            li_all.append(r["link_i"])
            lj_all.append(r["link_j"])
    chained = cid >= 0
    life = np.full((S, n), np.nan)
    cens = np.zeros((S, n), np.int8)
    if T > 1:
        for a in range(S):
            life[a], c = lifespan(chained[a], strains)
            cens[a] = c
    ds = xr.Dataset(
        {
            "principal_stress": (("sample", "strain", "particle"), s1),
            "principal_direction": (("sample", "strain", "particle", "component"), direc),
            "mean_stress_particle": (("sample", "strain", "particle"), pmean),
            "chained": (("sample", "strain", "particle"), chained.astype(np.int8)),
            "chain_id": (("sample", "strain", "particle"), cid),
            "radius": (("sample", "strain", "particle"), rad),
            **{k: (("sample", "strain"), v) for k, v in stats.items()},
            "link_count": (("sample", "strain"), counts),
            "link_i": (("link",), np.concatenate(li_all).astype(np.int64)),
            "link_j": (("link",), np.concatenate(lj_all).astype(np.int64)),
            "lifespan": (("sample", "particle"), life),
            "lifespan_censored": (("sample", "particle"), cens),
        },
        coords={"sample": [s if s is not None else "sample" for s in samples], "strain": strains, "component": ["x", "y", "z"]},
        attrs={"angle_deg": angle_deg, "min_length": min_length, "branching": int(branching),
               "threshold_rule": "sigma1 >= mean of sigma1 over all particles",
               "lifespan_resolution": float(np.diff(strains).min()) if T > 1 else float("nan")},
    )
    ds["link_count"].attrs["sample_dimension"] = "link"
    ds["chained"].attrs["flag_values"] = [0, 1]
    ds["chained"].attrs["flag_meanings"] = "not_chained chained"
    return ds


def links_of(ds: xr.Dataset, sample: str, strain: float) -> tuple[np.ndarray, np.ndarray]:
    """Chain links (link_i, link_j) of one snapshot of a chains Dataset.

    ``strain`` must be a saved strain (within 1e-6). A Dataset cut with ``.sel``/``.isel`` along
    sample or strain (which keeps every snapshot's links) is refused: give the whole product.
    """
    counts = ds["link_count"]
    starts = _checks.ragged_starts(counts.values, ds.sizes["link"], count="link_count", table="links",
                                   advice="give links_of the whole chains product")
    names = [str(s) for s in ds["sample"].values]
    if sample not in names:
        raise KeyError(f"sample {sample!r} not in {names}")
    saved = ds["strain"].values
    b = int(np.argmin(np.abs(saved - strain)))
    if abs(saved[b] - strain) > 1e-6:
        raise KeyError(f"strain {strain!r} not among the saved strains {saved.tolist()}")
    a = names.index(sample)
    s0, c = int(starts[a, b]), int(counts.values[a, b])
    return ds["link_i"].values[s0:s0 + c], ds["link_j"].values[s0:s0 + c]
