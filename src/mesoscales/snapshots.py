"""Snapshot datasets: particles and contacts of a sample at saved strains.

A snapshot dataset has coordinates ``sample`` and ``strain`` (either may be absent for a single
sample or a single snapshot); particle data have dims ``(sample, strain, particle[, component])``;
contacts are a CF contiguous ragged array along ``contact`` whose per-snapshot counts are
``contact_count(sample, strain)`` (rows in C order of ``(sample, strain)``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

from . import _checks, schema

CONTACT_VARS = ("contact_i", "contact_j", "contact_normal_force", "contact_tangential_force",
                "contact_branch", "contact_point")


@dataclass(frozen=True)
class Contacts:
    """The contact table of one snapshot.

    Attributes
    ----------
    i, j : ndarray of shape (n_contact,)
        0-based particle indices; ``j`` in -1..-6 for the walls xlo..zhi.
    normal_force, tangential_force : ndarray of shape (n_contact, 3)
        Force on i exerted by j [N].
    branch : ndarray of shape (n_contact, 3)
        x_j - x_i [m] (for a wall: twice the vector from x_i to the contact point).
    point : ndarray of shape (n_contact, 3)
        Contact point [m].
    """

    i: np.ndarray
    j: np.ndarray
    normal_force: np.ndarray
    tangential_force: np.ndarray
    branch: np.ndarray
    point: np.ndarray

    @property
    def force(self) -> np.ndarray:
        return self.normal_force + self.tangential_force

    @property
    def n(self) -> int:
        return int(self.i.shape[0])

    def particle_pairs(self) -> "Contacts":
        """Only particle-particle contacts (walls dropped)."""
        m = self.j >= 0
        return Contacts(*(getattr(self, f)[m] for f in ("i", "j", "normal_force", "tangential_force", "branch", "point")))


def snapshot_dataset(*, position: np.ndarray, velocity: np.ndarray, radius: np.ndarray, particle_id: np.ndarray,
                     wall_position: np.ndarray, wall_force: np.ndarray, contacts: Contacts, strain: float,
                     axial_strain: float, time: float, box_void_ratio: float, core_void_ratio: float) -> xr.Dataset:
    """One snapshot as a Dataset with a length-1 ``strain`` dimension (concatenate with :func:`concat_strains`)."""
    n = radius.shape[0]
    ds = xr.Dataset(
        {
            "position": (("strain", "particle", "component"), position[None]),
            "velocity": (("strain", "particle", "component"), velocity[None]),
            "radius": (("strain", "particle"), radius[None]),
            "particle_id": (("particle",), particle_id.astype(np.int64)),
            "wall_position": (("strain", "wall"), np.asarray(wall_position, float).reshape(1, 6)),
            "wall_force": (("strain", "wall"), np.asarray(wall_force, float).reshape(1, 6)),
            "axial_strain": (("strain",), [axial_strain]),
            "time": (("strain",), [time]),
            "box_void_ratio": (("strain",), [box_void_ratio]),
            "core_void_ratio": (("strain",), [core_void_ratio]),
            "contact_count": (("strain",), np.array([contacts.n], dtype=np.int64)),
            "contact_i": (("contact",), contacts.i.astype(np.int64)),
            "contact_j": (("contact",), contacts.j.astype(np.int64)),
            "contact_normal_force": (("contact", "component"), contacts.normal_force),
            "contact_tangential_force": (("contact", "component"), contacts.tangential_force),
            "contact_branch": (("contact", "component"), contacts.branch),
            "contact_point": (("contact", "component"), contacts.point),
        },
        coords={"strain": [strain], "component": ["x", "y", "z"], "wall": list(schema.WALL_NAMES)},
    )
    ds["contact_count"].attrs["sample_dimension"] = "contact"
    assert ds.sizes["particle"] == n
    return ds


def _concat(parts: list[xr.Dataset], dim: str) -> xr.Dataset:
    ragged = [p[list(CONTACT_VARS)] for p in parts]
    rest = [p.drop_vars(list(CONTACT_VARS)) for p in parts]
    out = xr.concat(rest, dim=dim, data_vars="minimal", coords="minimal", compat="override",
                    combine_attrs="override")
    # variables that have no `dim` (particle_id) stay as in the first part
    cont = xr.concat(ragged, dim="contact")
    out = xr.merge([out, cont], combine_attrs="override")
    out["contact_count"].attrs["sample_dimension"] = "contact"
    return out


def concat_strains(parts: list[xr.Dataset]) -> xr.Dataset:
    """Concatenate single-snapshot datasets of one sample along ``strain``."""
    return _concat(parts, "strain")


def concat_samples(parts: list[xr.Dataset], names: list[str]) -> xr.Dataset:
    """Concatenate per-sample datasets (same strains) along a new ``sample`` coordinate."""
    parts = [p.expand_dims(sample=[nm]) if "sample" not in p.dims else p for p, nm in zip(parts, names)]
    # contact variables must not gain the sample dim
    fixed = []
    for p in parts:
        for v in CONTACT_VARS:
            if "sample" in p[v].dims:
                p[v] = p[v].isel(sample=0, drop=True)
        if "sample" in p["particle_id"].dims:
            p["particle_id"] = p["particle_id"].isel(sample=0, drop=True)
        fixed.append(p)
    return _concat(fixed, "sample")


def contact_offsets(ds: xr.Dataset) -> xr.DataArray:
    """Start row of each snapshot's contacts, same dims as ``contact_count``.

    Raises ``ValueError`` where the counts do not add up to the contact table: xarray's
    ``.sel``/``.isel`` along ``sample`` or ``strain`` keeps every snapshot's contacts (the
    ``contact`` dimension has neither), so the offsets of what is left would point into other
    snapshots' rows (use :func:`subset`)."""
    counts = ds["contact_count"]
    starts = _checks.ragged_starts(counts.values, ds.sizes["contact"], count="contact_count", table="contacts",
                                   advice="take snapshots with mesoscales.snapshots.subset(ds, samples=..., "
                                          "strains=...) or select(ds, sample=..., strain=...)")
    return xr.DataArray(starts, dims=counts.dims, coords=counts.coords)


def subset(ds: xr.Dataset, *, samples: list[str] | None = None, strains: list[float] | None = None) -> xr.Dataset:
    """The snapshots of some samples and strains, with their own contacts only (what
    ``ds.sel(sample=..., strain=...)`` cannot do for the ragged contact table).

    ``samples`` are names, ``strains`` saved strains (each matched within 1e-6), in the order
    given; ``None`` keeps all. The result keeps the ``sample``/``strain`` dimensions.
    """
    offsets = contact_offsets(ds)
    idx: dict[str, list[int]] = {}
    if samples is not None:
        names = [str(v) for v in ds["sample"].values]
        missing = [v for v in samples if v not in names]
        if missing:
            raise KeyError(f"samples {missing} not in {names}")
        idx["sample"] = [names.index(v) for v in samples]
    if strains is not None:
        saved = ds["strain"].values
        k = [int(np.argmin(np.abs(saved - e))) for e in strains]
        off = [e for e, j in zip(strains, k) if abs(saved[j] - e) > 1e-6]
        if off:
            raise KeyError(f"strains {off} not among the saved strains {saved.tolist()}")
        idx["strain"] = k
    counts = ds["contact_count"]
    take = [np.asarray(idx.get(d, range(counts.sizes[d]))) for d in counts.dims]
    grid = np.ix_(*take)
    starts, sizes = offsets.values[grid].ravel(), counts.values[grid].ravel()
    rows = (np.concatenate([np.arange(a, a + n) for a, n in zip(starts, sizes)])
            if starts.size else np.zeros(0, np.int64))
    part = ds.drop_vars(list(CONTACT_VARS)).isel(idx)
    cont = ds[list(CONTACT_VARS)].isel(contact=rows)
    return xr.merge([part, cont], combine_attrs="override")


def select(ds: xr.Dataset, *, sample: str | None = None, strain: float | None = None) -> xr.Dataset:
    """One snapshot (no ``sample``/``strain`` dims) with only its own contacts.

    ``strain`` is matched to the nearest saved strain (within 1e-6); ``None`` takes the first.
    """
    offsets = contact_offsets(ds)
    sel: dict[str, int] = {}
    if "sample" in ds["contact_count"].dims:
        names = [str(s) for s in ds["sample"].values]
        if sample is None:
            sel["sample"] = 0
        elif sample in names:
            sel["sample"] = names.index(sample)
        else:
            raise KeyError(f"sample {sample!r} not in {names}")
    if "strain" in ds["contact_count"].dims:
        strains = ds["strain"].values
        if strain is None:
            sel["strain"] = 0
        else:
            k = int(np.argmin(np.abs(strains - strain)))
            if abs(strains[k] - strain) > 1e-6:
                raise KeyError(f"strain {strain!r} not among the saved strains {strains.tolist()}")
            sel["strain"] = k
    start = int(offsets.isel(sel).values)
    count = int(ds["contact_count"].isel(sel).values)
    part = ds.drop_vars(list(CONTACT_VARS)).isel(sel)
    cont = ds[list(CONTACT_VARS)].isel(contact=slice(start, start + count))
    out = xr.merge([part, cont], combine_attrs="override")
    return out


def contacts_of(snap: xr.Dataset) -> Contacts:
    """The :class:`Contacts` of a single snapshot returned by :func:`select`."""
    return Contacts(
        i=snap["contact_i"].values.astype(np.int64),
        j=snap["contact_j"].values.astype(np.int64),
        normal_force=snap["contact_normal_force"].values,
        tangential_force=snap["contact_tangential_force"].values,
        branch=snap["contact_branch"].values,
        point=snap["contact_point"].values,
    )


def contact_table(ds: xr.Dataset, *, sample: str | None = None, strain: float | None = None) -> Contacts:
    """Shortcut: the contact table of one snapshot of a (multi-snapshot) dataset."""
    return contacts_of(select(ds, sample=sample, strain=strain))


def centre_line_points(ri: np.ndarray, rj: np.ndarray, xi: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Contact points of sphere pairs where a table gives none: on the line of centres inside the
    overlap, at r_i - delta/2 from the centre x_i (delta = r_i + r_j - |d|, d the branch vector
    x_j - x_i [m], shape (m, 3)). NaN rows where the centres coincide (no line of centres)."""
    dist = np.linalg.norm(d, axis=1)
    delta = ri + rj - dist
    with np.errstate(invalid="ignore", divide="ignore"):
        return xi + d / np.where(dist > 0, dist, np.nan)[:, None] * (ri - delta / 2)[:, None]


def from_arrays(positions: np.ndarray, radii: np.ndarray, box: np.ndarray, i: np.ndarray, j: np.ndarray,
                force: np.ndarray, point: np.ndarray | None = None, *, periodic: bool = False) -> xr.Dataset:
    """A single-snapshot Dataset from plain arrays (a packing and a contact list from another code).

    The force is stored as ``contact_normal_force`` (other codes' tables need not split it);
    wall contacts (j < 0) get the mirror-image branch 2 (x_c - x_i). With ``periodic`` the box
    is a periodic cell: branch vectors are minimum images and the Dataset says so
    (``attrs["boundary"]``), so that the analyses treat it as periodic. Without ``point``
    (ndarray of shape (n_contact, 3) [m]) the contact points are on the lines of centres
    (:func:`centre_line_points`, as for the text format); a wall contact then needs its own.
    """
    positions, radii = _checks.packing(positions, radii)
    box = _checks.box(box, centres=None if periodic else positions)
    i, j, v = _checks.contacts(radii.size, i, j, force=force, point=point)
    force, point = v["force"], v["point"]
    d = positions[np.maximum(j, 0)] - positions[i]
    if periodic:
        from .cell import lengths, minimum_image

        d = minimum_image(d, lengths(box))
    if point is None:
        if (j < 0).any():
            raise ValueError(f"point: none given, but contact {_checks._first(j < 0)} is on a wall: "
                             "a wall contact needs its contact point")
        point = centre_line_points(radii[i], radii[j], positions[i], d)
        bad = ~np.isfinite(point).all(1)
        if bad.any():
            raise ValueError(f"point: none given, and contact {_checks._first(bad)} joins two spheres with one centre: "
                             "no line of centres to put it on")
    branch = np.where((j >= 0)[:, None], d, 2 * (point - positions[i]))
    c = Contacts(i, j, np.asarray(force, float), np.zeros_like(force, dtype=float), branch, np.asarray(point, float))
    n = radii.shape[0]
    ds = snapshot_dataset(position=positions, velocity=np.zeros((n, 3)), radius=radii, particle_id=np.arange(1, n + 1),
                          wall_position=np.asarray(box, float).ravel(), wall_force=np.full(6, np.nan), contacts=c,
                          strain=0.0, axial_strain=0.0, time=0.0, box_void_ratio=np.nan, core_void_ratio=np.nan)
    ds.attrs["boundary"] = "periodic" if periodic else "walls"
    return ds
