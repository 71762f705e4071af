"""Autocorrelation: estimator against closed forms (Boolean model, single sphere, lattice), the
non-periodic vs circular estimator, the fit and the REV formula (paper's own example)."""
import math
import re

import numpy as np
import pytest

from mesoscales.autocorr import (analyse_phases, axis_two_point, fit_exponential, full_two_point, integral_range_direct,
                                 line_two_point, normalise, rasterize, rasterize_lines, rev_box)


def lens_volume(h, R):
    """Intersection volume of two spheres of radius R at distance h."""
    h = np.asarray(h, float)
    return np.where(h < 2 * R, np.pi * (4 * R + h) * (2 * R - h) ** 2 / 12, 0.0)


def test_rasterize_volume_and_clipping():
    g = rasterize(np.array([[5.0, 5.0, 5.0], [0.0, 5.0, 5.0]]), np.array([3.0, 2.0]), np.zeros(3), 0.1, (100, 100, 100))
    # sphere 1 whole + half of sphere 2 (cut by the grid face x = 0)
    expected = 4 / 3 * np.pi * (27 + 8 / 2) / 0.1**3
    assert g.sum() == pytest.approx(expected, rel=3e-3)


def test_single_sphere_two_point_equals_lens_volume():
    """Non-periodic estimator on one sphere inside the grid: sum I I(x+h) = lens volume, and the
    overlap count of a full mask is (n - h) n^2 voxels."""
    n, R, vx = 80, 12.0, 1.0
    g = rasterize(np.array([[40.0, 40, 40]]), np.array([R]), np.zeros(3), vx, (n, n, n))
    h = np.arange(30)
    c = axis_two_point(g, 29)
    expected = lens_volume(h, R) / ((n - h) * n * n)
    # voxelisation error grows where the lens gets thin (h -> 2R): compare up to h = 1.5 R
    assert c[0, :19] == pytest.approx(expected[:19], rel=0.03)
    assert c[0, 0] == pytest.approx(g.mean())  # C(0) = phi


def test_boolean_model_covariance():
    """Poisson spheres (radius R, intensity lambda): C(h) = 1 - 2q + q^2 exp(lambda V_lens(h)),
    q = exp(-lambda V_s). Tolerance: 4 standard errors of 4 independent realisations plus 1 %
    voxel discretisation (R = 6 voxels); C(0) = phi and C(h) -> phi^2 at large h."""
    R, n, lam_vol = 6.0, 96, 0.5  # lambda V_s = 0.5: phi = 1 - e^-0.5 = 0.39
    Vs = 4 / 3 * np.pi * R**3
    lam = lam_vol / Vs
    pad = 2 * R
    L = n + 2 * pad
    curves = []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        k = rng.poisson(lam * L**3)
        pos = rng.uniform(-pad, n + pad, (k, 3))
        g = rasterize(pos, np.full(k, R), np.zeros(3), 1.0, (n, n, n))
        curves.append(axis_two_point(g, 40).mean(0))
    curves = np.array(curves)
    h = np.arange(41)
    q = math.exp(-lam_vol)
    expected = 1 - 2 * q + q * q * np.exp(lam * lens_volume(h, R))
    se = curves.std(0, ddof=1) / 2
    assert np.all(np.abs(curves.mean(0) - expected) < 4 * se + 0.01 * expected)
    assert curves[:, 0].mean() == pytest.approx(1 - q, rel=0.02)
    assert curves[:, -1].mean() == pytest.approx((1 - q) ** 2, rel=0.05)


def test_periodic_lattice_shape():
    """Spheres on a cubic lattice of spacing a: C~ returns to ~1 at h = a along every axis."""
    a, R, n = 16, 5.0, 96
    g0 = (np.arange(n // a) + 0.5) * a
    pos = np.stack(np.meshgrid(g0, g0, g0, indexing="ij"), -1).reshape(-1, 3)
    g = rasterize(pos, np.full(len(pos), R), np.zeros(3), 1.0, (n, n, n))
    c = normalise(axis_two_point(g, 2 * a), g.mean())
    assert np.allclose(c[:, a], 1.0, atol=0.02) and np.allclose(c[:, 2 * a], 1.0, atol=0.02)
    assert np.all(c[:, a // 2] < 0)


def test_non_periodic_differs_from_plain_fft_on_a_non_periodic_field():
    """A half-filled grid (I = 1 for x < n/2): the true C(h) along x is (n/2 - h)/(n - h); the circular
    estimator wraps around and gives (n/2 - h)/n for h < n/2 - wrong near the edge of validity."""
    n = 64
    g = np.zeros((n, 8, 8), bool)
    g[: n // 2] = True
    h = np.arange(20)
    c = axis_two_point(g, 19)[0]
    assert c == pytest.approx((n / 2 - h) / (n - h))
    cp = axis_two_point(g, 19, periodic=True)[0]
    assert cp == pytest.approx((n / 2 - h) / n)
    assert np.abs(c - cp).max() / c[-1] > 0.25  # 30 % off at h = 19


def test_fit_exponential_recovers_length_and_flags_bad_fits():
    h = np.arange(0, 30) * 0.5
    f = fit_exponential(h, np.exp(-h / 2.3))
    assert f["L"] == pytest.approx(2.3, rel=1e-6) and f["ok"]
    assert f["L_prime"] == pytest.approx(2 * np.pi ** (1 / 3) * 2.3)
    assert not f["goes_negative"]
    bad = fit_exponential(h, np.cos(h))  # oscillating: poor exponential fit
    assert bad["goes_negative"] and bad["first_negative"] == pytest.approx(2.0)
    assert not bad["ok"] or bad["residual"] > 0.05


def test_fit_exponential_without_data_or_convergence_is_flagged(monkeypatch):
    """Nothing to fit (no finite C~, or one lag: it was an IndexError) and a least-squares fit that
    does not converge (curve_fit's RuntimeError, stood in for) give NaN lengths with ok False, the
    flag that the products carry as fit_ok; mismatched arrays are named."""
    import mesoscales.autocorr as A

    h = np.arange(0, 30) * 0.5
    for ct in (np.full(30, np.nan), np.r_[1.0, np.full(29, np.nan)]):
        f = fit_exponential(h, ct)
        assert not f["ok"] and np.isnan([f["L"], f["L_prime"], f["residual"], f["window"]]).all()
    assert fit_exponential(h[:2], np.exp(-h[:2] / 2.3))["L"] == pytest.approx(2.3, rel=1e-6)  # two lags: a fit

    def no_convergence(*a, **kw):
        raise RuntimeError("Optimal parameters not found: The maximum number of function evaluations is exceeded.")

    monkeypatch.setattr(A, "curve_fit", no_convergence)
    f = fit_exponential(h, np.exp(-h / 2.3))
    assert not f["ok"] and np.isnan(f["L"]) and f["window"] == pytest.approx(h[np.argmax(np.exp(-h / 2.3) < 0.1)])
    monkeypatch.undo()
    with pytest.raises(ValueError, match=r"h and ct have shapes \(30,\) and \(29,\)"):
        fit_exponential(h, np.exp(-h[:29]))


def test_rev_box_paper_example():
    """Paper check (design.md section 3): phi = 0.3, D^2 = 1e-4, L' = (3, 3, 4) r_mean gives V ~ 2100 A3,
    a box of about (38, 38, 50) r_mean."""
    box = rev_box(0.3, np.array([3.0, 3.0, 4.0]), variance=1e-4)
    assert np.prod(box) / 36 == pytest.approx(0.21 / 1e-4)
    assert box == pytest.approx([38.4, 38.4, 51.2], abs=0.2)


def test_integral_range_direct_vs_model():
    """For an exponential C~ on a fine 3-D lag grid the direct integral approaches 8 pi L^3."""
    L, vx = 3.0, 0.25
    x = np.arange(-80, 81) * vx
    r = np.sqrt(x[:, None, None] ** 2 + x[None, :, None] ** 2 + x[None, None, :] ** 2)
    assert integral_range_direct(np.exp(-r / L), vx) == pytest.approx(8 * np.pi * L**3, rel=0.02)


def test_direct_integral_range_of_a_boolean_model():
    """The 3-D C~ of a Boolean model of spheres (radius R, volume fraction ~0.33, a window of 20 R)
    integrated up to the first zero of its shell means (analyse_phases' full3d_voxel) gives the
    model's exact integral range A3 = int 4 pi r^2 C~(r) dr = 3.64 R^3 (C~ from its covariance,
    zero beyond 2 R): measured +0.6 / +3.1 / +7.6 % on three seeds at a voxel of 0.4 R (0.25 R gave
    the same within 0.4 %: the error is the window's sampling, not the grid); each held to 15 %,
    their mean to 8 %. Summed over the whole lag space, as before, it was -1168 / 89 / 1428 R^3.
    The exponential model's A3 = 8 pi L^3 of the fitted L is 3.3-3.5x the exact one here: a
    compact covariance has no exponential tail (the paper's eq. 6 uses the model)."""
    from scipy.integrate import quad

    R, L = 1.0, 20.0
    ratio = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        n = int(0.4 / (4 / 3 * np.pi) * (L + 4) ** 3)
        pos = rng.uniform(-2, L + 2, (n, 3))
        ds = analyse_phases(pos, np.full(n, R), np.array([[0, L]] * 3), {"all": np.ones(n, bool)}, voxel=0.2,
                            core=1.0, max_lag=6.0, full3d_voxel=0.4)
        lam = n / (L + 4) ** 3
        q = math.exp(-lam * 4 / 3 * np.pi * R**3)
        a3 = quad(lambda r: 4 * np.pi * r * r * q * q * np.expm1(lam * lens_volume(r, R)) / (q * (1 - q)), 0, 2 * R)[0]
        assert a3 == pytest.approx(3.64, abs=0.01)
        ratio.append(float(ds["integral_range_direct"].sel(phase="all")) / a3)
        assert 3.0 < float(ds["integral_range"].sel(phase="all")) / a3 < 4.0
    assert all(abs(x - 1) < 0.15 for x in ratio) and abs(np.mean(ratio) - 1) < 0.08, ratio
    # (an exponential C~ never crosses zero: the whole grid is integrated, 8 pi L^3: test_integral_range_direct_vs_model)


def test_full_two_point_matches_axis_estimator():
    rng = np.random.default_rng(3)
    g = rng.uniform(size=(20, 18, 16)) < 0.3
    c3 = full_two_point(g)
    ca = axis_two_point(g, 10)
    cz = np.array([19, 17, 15])
    assert c3[cz[0]:cz[0] + 11, cz[1], cz[2]] == pytest.approx(ca[0])
    assert c3[cz[0], cz[1], cz[2]:cz[2] + 11] == pytest.approx(ca[2])


def test_masked_two_point_matches_brute_force():
    """With a mask M, C(h) = sum I M I(x+h) M(x+h) / sum M M(x+h): the FFT estimators (along the
    axes and on the 3-D lag grid) against the sums over shifted slices, to round-off; a mask of
    ones is no mask."""
    rng = np.random.default_rng(5)
    g = rng.uniform(size=(14, 12, 10)) < 0.35
    m = rng.uniform(size=g.shape) < 0.8
    ca = axis_two_point(g, 6, mask=m)
    c3 = full_two_point(g, mask=m)
    a = g & m
    for ax in range(3):
        for h in range(7):
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[ax], hi[ax] = slice(0, g.shape[ax] - h), slice(h, None)
            ref = (a[tuple(lo)] & a[tuple(hi)]).sum() / (m[tuple(lo)] & m[tuple(hi)]).sum()
            assert ca[ax, h] == pytest.approx(ref, rel=1e-5), (ax, h)  # (float32 FFT)
            at = [n - 1 for n in g.shape]
            at[ax] += h
            assert c3[tuple(at)] == pytest.approx(ref, rel=1e-9), (ax, h)
    assert axis_two_point(g, 6, mask=np.ones_like(g)) == pytest.approx(axis_two_point(g, 6), rel=1e-5)


def test_analyse_phases_boolean_packing():
    """On a Boolean model the fitted length is that of the exact covariance (fit of the same curve)."""
    rng = np.random.default_rng(0)
    R = 1.0
    pos = rng.uniform(-2, 32, (int(0.4 / (4 / 3 * np.pi) * 34**3), 3))
    rad = np.full(len(pos), R)
    box = np.array([[0, 30.0]] * 3)
    ds = analyse_phases(pos, rad, box, {"all": np.ones(len(pos), bool)}, voxel=0.2, core=1.0, max_lag=8.0)
    q = math.exp(-len(pos) / 34**3 * 4 / 3 * np.pi)
    h = ds["lag"].values
    exact = normalise(1 - 2 * q + q * q * np.exp(len(pos) / 34**3 * lens_volume(h, R)), 1 - q)
    ref = fit_exponential(h, exact)
    assert float(ds["volume_fraction"].sel(phase="all")) == pytest.approx(1 - q, rel=0.03)
    assert ds["correlation_length"].sel(phase="all").values == pytest.approx(np.full(3, ref["L"]), rel=0.08)
    assert ds["fit_ok"].values.all()


def test_rasterize_matches_brute_force():
    """Every voxel centre is tested against every nearby sphere (k-d tree): identical indicator."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 6, (500, 3))
    r = rng.uniform(0.1, 0.8, 500)
    vx, shape = 0.1, (60, 55, 50)
    g = rasterize(pos, r, np.zeros(3), vx, shape)
    cen = (np.indices(shape).reshape(3, -1).T + 0.5) * vx
    d, k = cKDTree(pos).query(cen, k=40, distance_upper_bound=0.8)
    inside = np.zeros(len(cen), bool)
    for col in range(40):
        ok = np.isfinite(d[:, col])
        inside[ok] |= d[ok, col] <= r[k[ok, col]]
    assert d[:, -1].min() == np.inf  # 40 neighbours were enough everywhere
    assert np.array_equal(g.ravel(), inside)


def _cloud(seed=0, n=400):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.5, 6.5, (n, 3)), rng.uniform(0.1, 0.8, n)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("stride", [1, 3])
def test_rasterize_lines_is_the_strided_grid(axis, stride):
    """The lines of one axis, every stride-th in both transverse directions, are exactly the
    same voxels of the whole grid (whose brute-force check is above)."""
    pos, r = _cloud()
    shape = (61, 53, 47)
    g = rasterize(pos, r, np.zeros(3), 0.1, shape)
    t1, t2 = (a for a in range(3) if a != axis)
    ref = np.transpose(g, (t2, t1, axis))[::stride, ::stride]
    assert np.array_equal(rasterize_lines(pos, r, np.zeros(3), 0.1, shape, axis=axis, stride=stride), ref)


def test_line_two_point_stride_one_equals_whole_grid():
    pos, r = _cloud(1)
    shape = (50, 44, 40)
    C, phi = line_two_point(pos, r, np.zeros(3), 0.12, shape, 25)
    g = rasterize(pos, r, np.zeros(3), 0.12, shape)
    assert C == pytest.approx(axis_two_point(g, 25), rel=1e-9)
    assert phi == pytest.approx(np.full(3, g.mean()))


def test_line_sampling_boolean_model():
    """Sparse lines (every 4th voxel = 0.67 R apart) are an unbiased sample of the Boolean
    model's covariance: same bound as the whole-grid test (4 standard errors of 4 realisations
    + 1 % voxelisation)."""
    R, n, lam_vol = 6.0, 96, 0.5
    lam = lam_vol / (4 / 3 * np.pi * R**3)
    pad = 2 * R
    curves = []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        k = rng.poisson(lam * (n + 2 * pad) ** 3)
        pos = rng.uniform(-pad, n + pad, (k, 3))
        C, _ = line_two_point(pos, np.full(k, R), np.zeros(3), 1.0, (n, n, n), 40, stride=4)
        curves.append(C.mean(0))
    curves = np.array(curves)
    q = math.exp(-lam_vol)
    expected = 1 - 2 * q + q * q * np.exp(lam * lens_volume(np.arange(41), R))
    se = curves.std(0, ddof=1) / 2
    assert np.all(np.abs(curves.mean(0) - expected) < 4 * se + 0.01 * expected)


def test_bad_autocorr_parameters():
    pos, r = _cloud()
    box = np.array([[0, 6.0]] * 3)
    with pytest.raises(ValueError, match="line_spacing"):
        analyse_phases(pos, r, box, {"all": np.ones(len(r), bool)}, line_spacing=0.0)
    with pytest.raises(ValueError, match="stride"):
        rasterize_lines(pos, r, np.zeros(3), 0.1, (10, 10, 10), stride=0)
    # these divided by zero, or fitted nothing (a floor above 1 ends the window at once)
    with pytest.raises(ValueError, match="variance = 0 must be > 0"):
        analyse_phases(pos, r, box, {"all": np.ones(len(r), bool)}, variance=0)
    with pytest.raises(ValueError, match="variance = -1"):
        rev_box(0.3, np.ones(3), variance=-1)
    with pytest.raises(ValueError, match="floor = 2 must be in \\(0, 1\\)"):
        fit_exponential(np.arange(10.0), np.exp(-np.arange(10.0)), floor=2)
    with pytest.raises(ValueError, match="max_residual = 0 must be > 0"):
        fit_exponential(np.arange(10.0), np.exp(-np.arange(10.0)), max_residual=0)
    with pytest.raises(ValueError, match="axis = 3 must be 0, 1 or 2"):
        rasterize_lines(pos, r, np.zeros(3), 0.1, (10, 10, 10), axis=3)
    for kw, words in [({"voxel": 0.0}, "voxel = 0.0 must be > 0"), ({"max_lag": -1.0}, "max_lag = -1.0 must be > 0"),
                      ({"core": 0.0}, "core fraction = 0.0 must be in \\(0, 1\\]"),
                      ({"core": 1.5}, "core fraction = 1.5 must be in \\(0, 1\\]")]:
        with pytest.raises(ValueError, match=words):
            analyse_phases(pos, r, box, {"all": np.ones(len(r), bool)}, **kw)


def test_periodic_boolean_model_in_a_periodic_cell():
    """Poisson spheres in a periodic, non-cubic cell (30 x 27 x 33 R; the voxel edge is adjusted per
    axis to tile it): the periodic estimator (whole cell, images of the spheres crossing the faces)
    gives the Boolean model's covariance C(h) = 1 - 2q + q^2 exp(lambda V_lens(h)) along every axis:
    normalised, C~(h) within 0.03 (one realisation of ~5,000 spheres, h up to 6 R: its phi is 2 % off
    the model's, which the normalisation by its own phi removes), phi = 1 - q (3 %), and the fitted
    length of the exact curve (8 %, as the walled estimator's test)."""
    rng = np.random.default_rng(5)
    R, lam_vol = 1.0, 0.5
    ext = np.array([30.0, 27.0, 33.0])
    lam = lam_vol / (4 / 3 * np.pi * R**3)
    k = rng.poisson(lam * ext.prod())
    pos = rng.uniform(0, 1, (k, 3)) * ext
    box = np.stack([np.zeros(3), ext], 1)
    ds = analyse_phases(pos, np.full(k, R), box, {"all": np.ones(k, bool)}, voxel=0.2, max_lag=6.0, periodic=True,
                        line_spacing=0.4)
    h = ds["lag"].values
    q = math.exp(-lam_vol)
    exact = 1 - 2 * q + q * q * np.exp(lam * lens_volume(h, R))
    Ct = ds["autocorrelation"].sel(phase="all").values
    assert np.abs(Ct - normalise(exact, 1 - q)).max() < 0.03
    assert float(ds["volume_fraction"].sel(phase="all")) == pytest.approx(1 - q, rel=0.03)
    ref = fit_exponential(h, normalise(exact, 1 - q))
    assert ds["correlation_length"].sel(phase="all").values == pytest.approx(np.full(3, ref["L"]), rel=0.08)
    assert ds.attrs["boundary"] == "periodic" and "circular" in ds.attrs["estimator"]
    with pytest.raises(ValueError, match="full3d_voxel"):
        analyse_phases(pos, np.full(k, R), box, {"all": np.ones(k, bool)}, periodic=True, full3d_voxel=1.0)


def test_periodic_images_cover_the_cell_once():
    """Images of spheres crossing the faces: the rasterised solid volume in the cell equals the total
    sphere volume (each sphere's parts outside the cell come back through the opposite face)."""
    from mesoscales.autocorr import periodic_images

    pos = np.array([[0.2, 5.0, 5.0], [9.9, 9.9, 9.9], [5.0, 5.0, 5.0]])
    rad = np.array([1.0, 1.5, 2.0])
    box = np.array([[0.0, 10.0]] * 3)
    p, r, of = periodic_images(pos, rad, box)
    assert sorted(np.bincount(of)) == [1, 2, 8]
    g = rasterize(p, r, np.zeros(3), 0.05, (200, 200, 200))
    assert g.sum() * 0.05**3 == pytest.approx((4 / 3 * np.pi * rad**3).sum(), rel=2e-3)


def test_chains_of_other_snapshots_are_refused():
    """The chained / non-chained phases come from a chains product: one of other snapshots (another
    sample, strain or particle count) is a ValueError naming what does not match, before any
    voxel is drawn (it was a KeyError from xarray's .sel, or phases of the wrong particles)."""
    from mesoscales.autocorr import autocorr_dataset, check_chains
    from mesoscales.chains import chains_dataset
    from mesoscales.snapshots import concat_samples, concat_strains, from_arrays

    rng = np.random.default_rng(3)
    box = np.array([[0.0, 10.0]] * 3)
    z = np.zeros(0, np.int64)

    def snap(n, e):
        s = from_arrays(rng.uniform(1, 9, (n, 3)), np.full(n, 0.5), box, z, z, np.zeros((0, 3)), np.zeros((0, 3)))
        return s.assign_coords(strain=[e])

    snaps = concat_samples([concat_strains([snap(50, 0.0), snap(50, 0.01)])], ["dense"])
    chains = chains_dataset(snaps)
    check_chains(snaps, chains)  # its own: taken
    for other, words in [(chains.assign_coords(sample=["loose"]), "chains: no sample 'dense' (it has loose)"),
                         (chains.isel(strain=[0]), "chains: no strain 0.01 (it has [0.0])"),
                         (chains.isel(particle=slice(0, 40)), "chains: 40 particles, the snapshots 50")]:
        with pytest.raises(ValueError, match=re.escape(words)):
            autocorr_dataset(snaps, other)


def test_an_empty_phase_is_flagged_not_fitted():
    """A phase without particles (a snapshot without chains) has nothing to correlate: its lengths
    are NaN with fit_ok = 0 (what the report and the CLI mark), its volume fraction 0, and the
    other phase's numbers are those it has alone."""
    rng = np.random.default_rng(3)
    pos, r = rng.uniform(0, 20, (300, 3)), np.full(300, 0.8)
    box = np.array([[0, 20.0]] * 3)
    alone = analyse_phases(pos, r, box, {"all": np.ones(300, bool)})
    out = analyse_phases(pos, r, box, {"chained": np.zeros(300, bool), "all": np.ones(300, bool)})
    e = out["fit_ok"].sel(phase="chained").values
    assert (e == 0).all() and np.isnan(out["autocorrelation_length"].sel(phase="chained").values).all()
    assert float(out["volume_fraction"].sel(phase="chained")) == 0.0
    for k in ("autocorrelation_length", "volume_fraction", "fit_residual"):
        assert np.array_equal(out[k].sel(phase="all").values, alone[k].sel(phase="all").values)
