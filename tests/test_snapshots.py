"""Snapshot datasets: ragged contacts round-trip through netCDF and select back per (sample, strain)."""
import numpy as np
import pytest
import xarray as xr

from mesoscales.io import provenance, write_dataset
from mesoscales.snapshots import (Contacts, concat_samples, concat_strains, contact_table, select, snapshot_dataset,
                                  subset)


def _snap(rng, n, nc, strain):
    c = Contacts(rng.integers(0, n, nc), rng.integers(-6, n, nc), rng.normal(size=(nc, 3)), rng.normal(size=(nc, 3)),
                 rng.normal(size=(nc, 3)), rng.normal(size=(nc, 3)))
    return snapshot_dataset(position=rng.normal(size=(n, 3)), velocity=rng.normal(size=(n, 3)), radius=rng.uniform(1, 2, n),
                            particle_id=np.arange(1, n + 1), wall_position=np.arange(6.0), wall_force=np.ones(6), contacts=c,
                            strain=strain, axial_strain=strain, time=strain, box_void_ratio=0.7, core_void_ratio=0.6), c


def _snapshots(rng, counts_by_sample):
    """Snapshots of samples at strains 0, 0.01, 0.02 with the given contact counts, concatenated
    as a study's; and each snapshot's contacts."""
    per_sample, truth = [], {}
    for s, counts in counts_by_sample:
        parts = []
        for strain, nc in zip((0.0, 0.01, 0.02), counts):
            ds, c = _snap(rng, 10, nc, strain)
            parts.append(ds)
            truth[(s, strain)] = c
        per_sample.append(concat_strains(parts))
    return concat_samples(per_sample, [s for s, _ in counts_by_sample]), truth


def test_ragged_roundtrip(tmp_path):
    ds, truth = _snapshots(np.random.default_rng(0), (("loose", (5, 0, 7)), ("dense", (3, 4, 1))))
    ds.attrs.update(provenance({"test": 1}), product="snapshots")
    path = write_dataset(ds, tmp_path / "snap.nc")
    back = xr.load_dataset(path)
    assert back["contact_count"].attrs["sample_dimension"] == "contact"
    assert back.sizes["contact"] == 20
    for (s, strain), c in truth.items():
        got = contact_table(back, sample=s, strain=strain)
        assert np.array_equal(got.i, c.i) and np.array_equal(got.j, c.j)
        assert np.allclose(got.normal_force, c.normal_force) and np.allclose(got.point, c.point)
    one = select(back, sample="dense", strain=0.01)
    assert one["position"].dims == ("particle", "component")
    with pytest.raises(KeyError):
        select(back, sample="dense", strain=0.5)


def test_from_arrays_without_contact_points():
    """A contact table without points (``point=None``; it was a TypeError) gets them on the lines
    of centres, at r_i - delta/2 from i (two spheres of radii 1 and 2 at distance 2.7: delta 0.3,
    the point 0.85 from i); in a periodic cell along the minimum image across the face. A wall
    contact has no line of centres: it needs its point."""
    from mesoscales.snapshots import from_arrays

    pos, rad = np.array([[1.0, 5, 5], [3.7, 5, 5]]), np.array([1.0, 2.0])
    box = np.array([[0, 10.0]] * 3)
    one = contact_table(from_arrays(pos, rad, box, [0], [1], [[-1.0, 0, 0]]))
    assert one.point == pytest.approx(np.array([[1.85, 5, 5]]), abs=1e-12)
    assert one.branch == pytest.approx(np.array([[2.7, 0, 0]]), abs=1e-12)
    # across the periodic x face: the image of sphere 1 at x = 8.7 - 10 = -1.3 is 2.7 from x = 1.4
    per = np.array([[1.4, 5, 5], [8.7, 5, 5]])
    across = contact_table(from_arrays(per, rad, box, [0], [1], [[1.0, 0, 0]], periodic=True))
    assert across.point == pytest.approx(np.array([[0.55, 5, 5]]), abs=1e-12)
    with pytest.raises(ValueError, match="point: none given, but contact 1 is on a wall"):
        from_arrays(pos, rad, box, [0, 1], [1, -2], np.ones((2, 3)))
    with pytest.raises(ValueError, match="contact 0 joins two spheres with one centre"):
        from_arrays(pos[[0, 0]], rad, box, [0], [1], np.ones((1, 3)))


def test_subset_keeps_each_snapshots_own_contacts():
    """xarray's .sel along sample or strain keeps the whole ragged contact table, whose offsets
    then point into other snapshots' rows (a .sel(sample=["medium"]) of a study read the loose
    sample's contacts: the duplicate-pair check caught it in a benchmark, 2026-12-24). The
    offsets now refuse such a dataset with a message naming the way, and subset() takes
    snapshots with their own contacts: each equals the snapshot of the whole dataset."""
    ds, truth = _snapshots(np.random.default_rng(3),
                           (("loose", (5, 0, 7)), ("medium", (2, 6, 3)), ("dense", (3, 4, 1))))
    with pytest.raises(ValueError, match=r"contact_count sums to 11 contacts, but the table has 31: .*subset"):
        select(ds.sel(sample=["medium"]), sample="medium", strain=0.01)
    sub = subset(ds, samples=["dense", "medium"], strains=[0.02, 0.0])
    assert list(sub["sample"].values) == ["dense", "medium"] and sub["strain"].values.tolist() == [0.02, 0.0]
    assert sub.sizes["contact"] == 1 + 3 + 3 + 2
    for s in ("dense", "medium"):
        for e in (0.02, 0.0):
            got, c = contact_table(sub, sample=s, strain=e), truth[(s, e)]
            assert np.array_equal(got.i, c.i) and np.array_equal(got.j, c.j) and np.allclose(got.point, c.point)
            assert np.array_equal(select(sub, sample=s, strain=e)["position"].values,
                                  select(ds, sample=s, strain=e)["position"].values)
    assert subset(ds).identical(ds.isel(contact=slice(None)))
    with pytest.raises(KeyError, match="samples \\['tight'\\] not in"):
        subset(ds, samples=["tight"])
    with pytest.raises(KeyError, match="strains \\[0.5\\] not among the saved strains"):
        subset(ds, strains=[0.5])
