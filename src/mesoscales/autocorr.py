"""Autocorrelation of a phase made of spheres, its exponential fit, integral range and REV
(paper section 3.2, design.md section 3).

* :func:`rasterize` - indicator of a union of spheres on a voxel grid (loop over radius classes,
  vectorised over spheres and voxels; no Python loop per voxel or per sphere).
* :func:`axis_two_point` - two-point probability C(h) along x, y, z with the non-periodic (masked,
  zero-padded) estimator C(h) = sum I M I M(x+h) / sum M M(x+h); :func:`full_two_point` the same
  on the whole 3-D lag space; ``periodic=True`` gives the circular (plain FFT) estimator.
* :func:`fit_exponential` - C~(h) = exp(-h/L) on a stated window, L' = 2 pi^(1/3) L.
* :func:`rev_box` - REV for a target variance D^2 of the volume fraction: V = phi (1 - phi) A3 / D^2.
"""
from __future__ import annotations

import math

import numpy as np
import xarray as xr
from scipy import fft as sfft
from scipy.optimize import curve_fit

from . import _checks, schema
from .schema import Var

#: the version of the method behind this module's product: raise it with any change that alters
#: the product's values, and the study (mesoscales.study) recomputes the products made before it
METHOD_VERSION = 1

AXES = ("x", "y", "z")

schema.register("autocorr", {
    "phase": Var(("phase",), None, "phase (chained, non_chained, or all)"),
    "axis": Var(("axis",), None, "lag direction"),
    "lag": Var(("lag",), "m", "lag distance h"),
    "lag_normalized": Var(("lag",), "1", "lag h / r_mean"),
    "sample": Var(("sample",), None, "sample name"),
    "strain": Var(("strain",), "1", "nominal axial strain |eps_zz|"),
    "autocorrelation": Var(("sample", "strain", "phase", "axis", "lag"), "1", "normalised autocorrelation (C(h) - phi^2)/(phi - phi^2)"),
    "two_point_probability": Var(("sample", "strain", "phase", "axis", "lag"), "1", "two-point probability C(h) = P(x and x+h in the phase)"),
    "volume_fraction": Var(("sample", "strain", "phase"), "1", "volume fraction phi of the phase in the core box"),
    "correlation_length": Var(("sample", "strain", "phase", "axis"), "m", "fitted length L_i of exp(-h/L_i)"),
    "autocorrelation_length": Var(("sample", "strain", "phase", "axis"), "m", "L'_i = 2 pi^(1/3) L_i"),
    "autocorrelation_length_normalized": Var(("sample", "strain", "phase", "axis"), "1", "L'_i / r_mean"),
    "integral_range": Var(("sample", "strain", "phase"), "m3", "integral range A3 = 8 pi Lx Ly Lz of the fitted model"),
    "integral_range_direct": Var(("sample", "strain", "phase"), "m3", "integral range by direct integration of the 3-D C~(h) up to the first zero of its shell means (NaN if not computed)"),
    "rev_size": Var(("sample", "strain", "phase", "axis"), "m", "REV box edge for the target variance (eq. 6)"),
    "fit_window": Var(("sample", "strain", "phase", "axis"), "m", "upper end of the fit window [0, h_fit]"),
    "fit_residual": Var(("sample", "strain", "phase", "axis"), "1", "rms residual of the exponential fit in its window"),
    "fit_ok": Var(("sample", "strain", "phase", "axis"), None, "1 if the fit converged with a small residual, else 0"),
    "first_negative_lag": Var(("sample", "strain", "phase", "axis"), "m", "first lag where C~ < 0 (the maximum lag + 1 voxel if none)"),
    "goes_negative": Var(("sample", "strain", "phase", "axis"), None, "1 if C~ turns negative within the maximum lag"),
})


# ---------------------------------------------------------------------------------------------
# rasterisation

def grid_shape(lo: np.ndarray, hi: np.ndarray, voxel: float) -> tuple[int, int, int]:
    """Number of whole voxels of edge ``voxel`` [m] along each axis of the box [lo, hi] (shapes
    (3,), [m]); a voxel larger than an edge is a ValueError."""
    n = np.floor((np.asarray(hi) - np.asarray(lo)) / voxel + 1e-9).astype(int)
    if (n < 1).any():
        raise ValueError(f"voxel = {voxel!r} larger than the box {np.asarray(hi) - np.asarray(lo)}")
    return tuple(int(v) for v in n)  # type: ignore[return-value]


def _expand(lo_f: np.ndarray, hi_f: np.ndarray, n: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """For each row q, the multiples k = stride m of the grid indices 0..n-1 with lo_f <= k <= hi_f:
    returns (row index, m) of every (row, line) pair."""
    m0 = np.ceil(np.maximum(lo_f, 0) / stride).astype(np.int64)
    m1 = np.floor(np.minimum(hi_f, n - 1) / stride).astype(np.int64)
    cnt = np.maximum(m1 - m0 + 1, 0)
    q = np.repeat(np.arange(cnt.size), cnt)
    m = m0[q] + (np.arange(q.size) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    return q, m


def rasterize_lines(positions: np.ndarray, radii: np.ndarray, lo: np.ndarray, voxel: float,
                    shape: tuple[int, int, int], *, axis: int = 0, stride: int = 1,
                    slab_voxels: int = 20_000_000) -> np.ndarray:
    """Indicator of the union of spheres on the grid lines parallel to ``axis`` whose two
    transverse voxel indices are multiples of ``stride`` (``stride=1``: the whole grid).

    Voxel centres are lo + (k + 1/2) voxel. Run-length rasterisation: each sphere is cut into
    rows along ``axis``; a row is the interval [k0, k1] of the voxels whose centre lies in the
    sphere; intervals are filled with a difference array and a cumulative sum, slab by slab (no
    Python loop over voxels or spheres; memory ~ 10 bytes per voxel of a slab).

    Parameters
    ----------
    positions : ndarray of shape (n, 3) [m]
    radii : ndarray of shape (n,) [m]
    lo : ndarray of shape (3,)
        Grid origin (corner) [m].
    voxel : float or ndarray of shape (3,)
        Voxel edge [m] (one per axis for a grid that tiles a periodic cell exactly).
    shape : tuple of 3 ints
        Voxel counts of the whole grid along x, y, z.
    axis : int
        Direction of the lines (0, 1, 2).
    stride : int
        Transverse spacing of the lines, in voxels.

    Returns
    -------
    ndarray of bool, shape (n_t2, n_t1, shape[axis])
        t1 < t2 are the other two axes; n_t = ceil(shape[t] / stride). Each last-axis row is one line.
    """
    if axis not in (0, 1, 2):
        raise ValueError(f"axis = {axis!r} must be 0, 1 or 2")
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride = {stride!r} must be an integer >= 1")
    t1, t2 = (a for a in range(3) if a != axis)
    nx, ny, nz = shape[axis], shape[t1], shape[t2]
    oy, oz = (ny - 1) // stride + 1, (nz - 1) // stride + 1
    out = np.zeros((oz, oy, nx), bool)
    if radii.size == 0:
        return out
    v = np.broadcast_to(np.asarray(voxel, float), (3,))[[axis, t1, t2]]  # voxel edges in line order
    c = (positions - np.asarray(lo, float))[:, [axis, t1, t2]] / v - 0.5  # index units
    # (sphere, z-line) pairs, then (sphere, z, y) rows; squared half-chords in m^2
    sph, mz = _expand(c[:, 2] - radii / v[2], c[:, 2] + radii / v[2], nz, stride)
    rz2 = radii[sph] ** 2 - ((mz * stride - c[sph, 2]) * v[2]) ** 2
    ok = rz2 >= 0
    sph, mz, rz2 = sph[ok], mz[ok], rz2[ok]
    rz = np.sqrt(rz2) / v[1]
    row, my = _expand(c[sph, 1] - rz, c[sph, 1] + rz, ny, stride)
    hx2 = rz2[row] - ((my * stride - c[sph[row], 1]) * v[1]) ** 2
    ok = hx2 >= 0
    row, my, hx = row[ok], my[ok], np.sqrt(hx2[ok]) / v[0]
    cx = c[sph[row], 0]
    x0 = np.maximum(np.ceil(cx - hx), 0).astype(np.int64)
    x1 = np.minimum(np.floor(cx + hx), nx - 1).astype(np.int64)
    ok = x1 >= x0
    mz, my, x0, x1 = mz[row[ok]], my[ok], x0[ok], x1[ok]
    # fill intervals slab by slab along z
    per = max(1, slab_voxels // (oy * (nx + 1)))
    order = np.argsort(mz, kind="stable")
    mz, my, x0, x1 = mz[order], my[order], x0[order], x1[order]
    bounds = np.searchsorted(mz, np.arange(0, oz + per, per))
    for s, zs in enumerate(range(0, oz, per)):
        a, b = bounds[s], bounds[s + 1]
        if a == b:
            continue
        ze = min(zs + per, oz)
        size = (ze - zs) * oy * (nx + 1)
        base = ((mz[a:b] - zs) * oy + my[a:b]) * (nx + 1)
        d = np.bincount(base + x0[a:b], minlength=size) - np.bincount(base + x1[a:b] + 1, minlength=size)
        out[zs:ze] = np.cumsum(d.reshape(ze - zs, oy, nx + 1), axis=2)[:, :, :nx] > 0
    return out


def rasterize(positions: np.ndarray, radii: np.ndarray, lo: np.ndarray, voxel: float, shape: tuple[int, int, int],
              *, slab_voxels: int = 20_000_000) -> np.ndarray:
    """Indicator of the union of spheres, sampled at voxel centres lo + (k + 1/2) voxel, on the
    whole grid (:func:`rasterize_lines` with ``stride=1``).

    Returns
    -------
    ndarray of bool, shape ``shape`` (index order x, y, z)
    """
    return rasterize_lines(positions, radii, lo, voxel, shape, axis=0, stride=1, slab_voxels=slab_voxels).transpose(2, 1, 0)


# ---------------------------------------------------------------------------------------------
# two-point probability

def line_correlation(rows: np.ndarray, max_lag: int, *, periodic: bool = False,
                     slab_bytes: int = 128 << 20) -> np.ndarray:
    """sum over lines and positions of a(x) a(x + h) for h = 0..max_lag, along the last axis.

    Parameters
    ----------
    rows : ndarray of shape (..., n)
        Lines (bool or float); converted to float32 a slab at a time, so that the padded
        transform stays under ``slab_bytes``.
    max_lag : int
    periodic : bool
        Circular correlation along the line instead of zero padding.

    Returns
    -------
    ndarray of shape (max_lag + 1,)
    """
    n = rows.shape[-1]
    rows = rows.reshape(-1, n)
    m = n if periodic else sfft.next_fast_len(n + max_lag + 1, real=True)
    per = max(1, slab_bytes // (8 * m))
    total = np.zeros(max_lag + 1)
    for s in range(0, rows.shape[0], per):
        f = sfft.rfft(rows[s:s + per].astype(np.float32), n=m, axis=-1, workers=-1)
        c = sfft.irfft(f.real**2 + f.imag**2, n=m, axis=-1, workers=-1)
        total += c[:, : max_lag + 1].sum(0, dtype=np.float64)
    return total


def _corr_along(a: np.ndarray, axis: int, max_lag: int, periodic: bool) -> np.ndarray:
    return line_correlation(np.moveaxis(a, axis, -1), max_lag, periodic=periodic)


def axis_two_point(indicator: np.ndarray, max_lag: int, *, mask: np.ndarray | None = None,
                   periodic: bool = False) -> np.ndarray:
    """Two-point probability C(h) along the three axes, h = 0..max_lag voxels.

    Non-periodic (default): zero padding and division by the overlap count of the mask,
    C(h) = sum I M I M(x+h) / sum M M(x+h). ``periodic=True``: circular correlation over the
    whole grid divided by the voxel count (a plain FFT).

    Returns
    -------
    ndarray of shape (3, max_lag + 1)
    """
    a = indicator
    if mask is not None:
        msk = mask.astype(np.float32)
        a = indicator * msk
    out = np.empty((3, max_lag + 1))
    for ax in range(3):
        lag = min(max_lag, indicator.shape[ax] - 1)
        num = _corr_along(a, ax, lag, periodic)
        if mask is None:  # full mask: the overlap count is known exactly
            n = indicator.shape[ax]
            lines = indicator.size // n
            den = (np.full(lag + 1, n) if periodic else n - np.arange(lag + 1)) * float(lines)
        else:
            den = _corr_along(msk, ax, lag, periodic)
        out[ax, : lag + 1] = num / den
        out[ax, lag + 1:] = np.nan
    return out


def line_two_point(positions: np.ndarray, radii: np.ndarray, lo: np.ndarray, voxel: float,
                   shape: tuple[int, int, int], max_lag: int, *, stride: int = 1,
                   periodic: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Two-point probability of a union of spheres along x, y, z from grid lines.

    For each axis the lines of the voxel grid parallel to it, ``stride`` voxels apart in both
    transverse directions, are rasterised (:func:`rasterize_lines`) and correlated along their
    length: C_i(h) = sum I(x) I(x + h e_i) / overlap count. Every line set is an unbiased sample
    of the same stationary field, so ``stride`` trades variance for time (stride s costs 1/s^2 of
    the whole grid); ``stride=1`` equals :func:`axis_two_point` on :func:`rasterize`.

    Returns
    -------
    C : ndarray of shape (3, max_lag + 1)
        NaN beyond an axis' length.
    phi : ndarray of shape (3,)
        Volume fraction on each axis' line set (= C_i(0)).
    """
    C = np.full((3, max_lag + 1), np.nan)
    phi = np.zeros(3)
    for ax in range(3):
        rows = rasterize_lines(positions, radii, lo, voxel, shape, axis=ax, stride=stride)
        n = shape[ax]
        lines = rows.size // n
        lag = min(max_lag, n - 1)
        den = (np.full(lag + 1, n) if periodic else n - np.arange(lag + 1)) * float(lines)
        C[ax, : lag + 1] = line_correlation(rows, lag, periodic=periodic) / den
        phi[ax] = C[ax, 0]
    return C, phi


def full_two_point(indicator: np.ndarray, *, mask: np.ndarray | None = None) -> np.ndarray:
    """Non-periodic two-point probability on the whole 3-D lag space, shape (2 nx - 1, 2 ny - 1, 2 nz - 1)
    with zero lag at the centre (memory ~ 8 x the padded grid: use a coarse grid)."""
    a = indicator.astype(np.float64)
    msk = np.ones_like(a) if mask is None else mask.astype(np.float64)
    a = a * msk
    shp = [sfft.next_fast_len(2 * n - 1, real=True) for n in a.shape]
    fa = sfft.rfftn(a, shp, workers=-1)
    num = sfft.irfftn(fa * np.conj(fa), shp, workers=-1)
    fm = sfft.rfftn(msk, shp, workers=-1)
    den = sfft.irfftn(fm * np.conj(fm), shp, workers=-1)
    n = a.shape
    idx = [np.r_[np.arange(-(k - 1), 0) % s, np.arange(k)] for k, s in zip(n, shp)]
    num = num[np.ix_(*idx)]
    den = den[np.ix_(*idx)]
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(den > 0.5, num / np.maximum(den, 1e-300), np.nan)
    return c


def normalise(c: np.ndarray, phi: float) -> np.ndarray:
    """C~ = (C - phi^2) / (phi - phi^2)."""
    return (c - phi**2) / (phi - phi**2)


# ---------------------------------------------------------------------------------------------
# fit, integral range, REV

def fit_exponential(h: np.ndarray, ct: np.ndarray, *, floor: float = 0.1, max_residual: float = 0.05) -> dict[str, float]:
    """Fit C~(h) = exp(-h/L) on the window [0, h_fit], h_fit = the first lag where C~ < ``floor``
    (or the largest lag).

    Returns
    -------
    dict with ``L``, ``L_prime`` = 2 pi^(1/3) L, ``window`` (h_fit), ``residual`` (rms in the
    window), ``ok`` (converged and residual < ``max_residual``), ``first_negative`` (first lag
    with C~ < 0, or h[-1] + dh if none) and ``goes_negative``. With fewer than two finite values
    of C~ there is nothing to fit: every length is NaN and ``ok`` False.
    """
    if not 0 < floor < 1:
        raise ValueError(f"floor = {floor!r} must be in (0, 1): the C~ level that ends the fit window")
    if not max_residual > 0:
        raise ValueError(f"max_residual = {max_residual!r} must be > 0")
    h = np.asarray(h, float)
    ct = np.asarray(ct, float)
    if h.shape != ct.shape or h.ndim != 1:
        raise ValueError(f"h and ct have shapes {h.shape} and {ct.shape}: must be one and the same (n_lag,)")
    good = np.isfinite(ct)
    h, ct = h[good], ct[good]
    if h.size < 2:  # (an IndexError here before)
        nan = float("nan")
        return {"window": nan, "first_negative": nan, "goes_negative": False, "L": nan, "L_prime": nan,
                "residual": nan, "ok": False}
    dh = h[1] - h[0]
    below = np.flatnonzero(ct < floor)
    end = int(below[0]) if below.size else h.size - 1
    end = max(end, min(2, h.size - 1))
    neg = np.flatnonzero(ct < 0)
    first_neg = float(h[neg[0]]) if neg.size else float(h[-1] + dh)
    hw, cw = h[: end + 1], ct[: end + 1]
    out = {"window": float(hw[-1]), "first_negative": first_neg, "goes_negative": bool(neg.size)}
    try:
        # start from the lag where C~ crosses 1/e
        guess = float(np.interp(-1.0, -np.log(np.clip(cw, 1e-12, None)), hw))  # (cw has >= 2 lags)
        (L,), _ = curve_fit(lambda x, L: np.exp(-x / L), hw, cw, p0=[max(guess, 0.1 * dh)], bounds=(1e-12 * dh, np.inf))
        res = float(np.sqrt(np.mean((np.exp(-hw / L) - cw) ** 2)))
        ok = bool(np.isfinite(L) and res < max_residual)
    except (RuntimeError, ValueError):
        L, res, ok = float("nan"), float("nan"), False
    out.update(L=float(L), L_prime=2 * math.pi ** (1 / 3) * float(L), residual=res, ok=ok)
    return out


def integral_range_model(L: np.ndarray) -> float:
    """A3 = 8 pi Lx Ly Lz of the anisotropic exponential model (= L'x L'y L'z)."""
    return float(8 * math.pi * np.prod(L))


def integral_range_direct(ct3: np.ndarray, voxel: float) -> float:
    """A3 = integral of C~(h) over the lags |h| up to the first zero of its spherical mean.

    ``ct3`` is C~ on the whole 3-D lag grid with zero lag at the centre (as from
    :func:`full_two_point`), NaN where undefined. Beyond the first zero the estimator is noise
    over a volume that grows as |h|^3: summed over the whole lag space, a Boolean model of A3 =
    3.6 R^3 gave anything from -1200 to +1400 R^3; cut at the first zero of the shell means it
    gives 3.7-3.9 R^3 (voxel 0.4 R, test_autocorr). Without a zero crossing the whole grid is
    integrated (a C~ that stays positive, as an exponential on a grid of several L).
    """
    ct3 = np.asarray(ct3, float)
    centre = [(k - 1) / 2 for k in ct3.shape]
    g = np.ogrid[tuple(slice(0, k) for k in ct3.shape)]
    r = np.sqrt(sum((gk - c) ** 2 for gk, c in zip(g, centre)))  # |h| in voxels
    shell = np.rint(r).astype(np.int64).ravel()
    ok = np.isfinite(ct3).ravel()
    n_shell = int(shell.max()) + 1
    total = np.bincount(shell[ok], ct3.ravel()[ok], minlength=n_shell)
    count = np.bincount(shell[ok], minlength=n_shell)
    with np.errstate(invalid="ignore"):
        mean = total / count
    below = np.flatnonzero((count > 0) & (mean < 0))
    cut = below[0] if below.size else n_shell
    return float(total[:cut].sum() * voxel**3)


def _check_variance(variance: float) -> None:
    if not (np.isfinite(variance) and variance > 0):
        raise ValueError(f"variance = {variance!r} must be > 0 (the target variance D^2 of the volume fraction)")


def rev_box(phi: float, L_prime: np.ndarray, *, variance: float = 1e-4) -> np.ndarray:
    """REV box edges for a target variance ``variance`` of the volume fraction (eq. 6):
    V = phi (1 - phi) A3 / D^2 with A3 = L'x L'y L'z, edges proportional to L'."""
    _check_variance(variance)
    L_prime = np.asarray(L_prime, float)
    a3 = float(np.prod(L_prime))
    V = phi * (1 - phi) * a3 / variance
    return L_prime * (V / a3) ** (1 / 3)


# ---------------------------------------------------------------------------------------------
# one snapshot

def core_box(box: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """The core of ``box`` (shape (3, 2): lo, hi per axis [m]): the box of the same centre whose
    edges are ``fraction`` (0, 1] of the box's; returns (lo, hi), shapes (3,)."""
    if not 0 < fraction <= 1:
        raise ValueError(f"core fraction = {fraction!r} must be in (0, 1]")
    c = box.mean(1)
    half = (box[:, 1] - box[:, 0]) * fraction / 2
    return c - half, c + half


def analyse_phases(positions: np.ndarray, radii: np.ndarray, box: np.ndarray, phases: dict[str, np.ndarray], *,
                   voxel: float | None = None, line_spacing: float | None = None, core: float = 0.8,
                   max_lag: float | None = None, r_mean: float | None = None, variance: float = 1e-4,
                   full3d_voxel: float | None = None, periodic: bool = False) -> xr.Dataset:
    """Autocorrelation analysis of each phase (a boolean mask over the particles) in the core box.

    With ``periodic`` the packing fills the periodic cell ``box``: the whole cell is voxelised
    (the images of the spheres that cross its faces included), on a grid that tiles it exactly
    (the voxel edge adjusted per axis by < 1/n), and C(h) is the circular (plain FFT) estimator,
    exact for a periodic field, at lags up to half the cell (beyond, C(h) = C(L - h) adds
    nothing); ``core`` is not used. Each axis' C(h) is interpolated from its own voxel edge onto
    the common lag grid.

    Parameters
    ----------
    voxel : float, optional
        Voxel edge [m]; default r_min / 2 (see ``benchmarks/autocorr_voxel.py`` for the
        convergence study behind it).
    line_spacing : float, optional
        Transverse spacing of the grid lines C(h) is sampled on [m], rounded to a whole number
        of voxels (at least 1 = the whole grid); default r_mean / 2, where L' is within 1 % of
        the whole grid's at 1/30 of its cost (``benchmarks/autocorr_voxel.py``).
    max_lag : float, optional
        Largest lag [m]; default 15 r_mean.
    full3d_voxel : float, optional
        If given, also compute the 3-D C~(h) on a grid of this voxel and integrate it for the
        direct integral range (:func:`integral_range_direct`; memory ~ 8 x the padded core grid).
        A check of the model's A3, not a replacement: on the dense sample of ``docs/paper``'s
        packing (core 0.8) it was voxel-converged (0.36 and 0.18 r_mean within 3 %) but swung with
        where the shell means first cross zero, 14.7 / 98 / 580 r_mean^3 for the chained phase at
        0 / 2 / 4 % strain against the model's 36 / 47 / 49.
    """
    positions, radii = _checks.packing(positions, radii)
    box = _checks.box(box)  # an observation window: spheres beyond it may cut into it (a Boolean model's window)
    for name, mask in phases.items():
        if np.shape(mask) != radii.shape:
            raise ValueError(f"phases[{name!r}] has shape {np.shape(mask)}: must be ({radii.size},), one flag per particle")
    r_mean = float(radii.mean()) if r_mean is None else r_mean
    voxel = float(radii.min()) / 2 if voxel is None else float(voxel)
    if not voxel > 0:
        raise ValueError(f"voxel = {voxel!r} must be > 0")
    line_spacing = r_mean / 2 if line_spacing is None else float(line_spacing)
    if not line_spacing > 0:
        raise ValueError(f"line_spacing = {line_spacing!r} must be > 0")
    stride = max(1, int(round(line_spacing / voxel)))
    max_lag = 15 * r_mean if max_lag is None else float(max_lag)
    if not max_lag > 0:
        raise ValueError(f"max_lag = {max_lag!r} must be > 0")
    _check_variance(variance)
    if periodic and full3d_voxel is not None:
        raise ValueError("full3d_voxel: over a whole periodic cell the circular C~(h) integrates to exactly 0, so the "
                         "direct integral range is not defined there; leave full3d_voxel = None with periodic = True")
    if periodic:
        lo, hi = box[:, 0].astype(float), box[:, 1].astype(float)
        shape = tuple(int(max(1, round(v))) for v in (hi - lo) / voxel)
        vox = (hi - lo) / np.array(shape)  # tiles the cell exactly
        positions, radii, img_of = periodic_images(positions, radii, box)
        phases = {k: np.asarray(v, bool)[img_of] for k, v in phases.items()}
    else:
        lo, hi = core_box(box, core)
        shape = grid_shape(lo, hi, voxel)
        vox = voxel
    nlag = int(round(max_lag / voxel))  # lags beyond an axis' length are NaN
    h = np.arange(nlag + 1) * voxel
    names = list(phases)
    P = len(names)
    C = np.full((P, 3, nlag + 1), np.nan)
    CT = np.full_like(C, np.nan)
    phi = np.zeros(P)
    L = np.full((P, 3), np.nan)
    win = np.full((P, 3), np.nan)
    res = np.full((P, 3), np.nan)
    ok = np.zeros((P, 3), np.int8)
    fneg = np.full((P, 3), np.nan)
    gneg = np.zeros((P, 3), np.int8)
    a3d = np.full(P, np.nan)
    for p, name in enumerate(names):
        sel = np.asarray(phases[name], bool)
        if periodic:
            c = np.full((3, nlag + 1), np.nan)
            phi_ax = np.zeros(3)
            for a in range(3):
                half = shape[a] // 2
                ca, pa = line_two_point(positions[sel], radii[sel], lo, vox, shape, half, stride=stride, periodic=True)
                ha = np.arange(half + 1) * vox[a]
                c[a] = np.interp(h, ha, ca[a, : half + 1], right=np.nan)
                phi_ax[a] = pa[a]
        else:
            c, phi_ax = line_two_point(positions[sel], radii[sel], lo, voxel, shape, nlag, stride=stride)
        phi[p] = float(phi_ax.mean())
        if not (0 < phi_ax).all() or not (phi_ax < 1).all():
            continue  # empty or full phase: nothing to correlate (fit_ok stays 0)
        C[p] = c
        # each axis is normalised by its own line set's phi, so that C~(0) = 1 exactly
        CT[p] = normalise(c, phi_ax[:, None])
        for a in range(3):
            f = fit_exponential(h, CT[p, a])
            L[p, a], win[p, a], res[p, a], ok[p, a] = f["L"], f["window"], f["residual"], f["ok"]
            fneg[p, a], gneg[p, a] = f["first_negative"], f["goes_negative"]
        if full3d_voxel is not None:
            shp3 = grid_shape(lo, hi, full3d_voxel)
            ind3 = rasterize(positions[sel], radii[sel], lo, full3d_voxel, shp3)
            ph3 = float(ind3.mean())
            a3d[p] = integral_range_direct(normalise(full_two_point(ind3), ph3), full3d_voxel)
    Lp = 2 * math.pi ** (1 / 3) * L
    a3 = np.array([integral_range_model(L[p]) for p in range(P)])
    rev = np.array([rev_box(phi[p], Lp[p], variance=variance) for p in range(P)])
    ds = xr.Dataset(
        {
            "autocorrelation": (("phase", "axis", "lag"), CT),
            "two_point_probability": (("phase", "axis", "lag"), C),
            "volume_fraction": (("phase",), phi),
            "correlation_length": (("phase", "axis"), L),
            "autocorrelation_length": (("phase", "axis"), Lp),
            "autocorrelation_length_normalized": (("phase", "axis"), Lp / r_mean),
            "integral_range": (("phase",), a3),
            "integral_range_direct": (("phase",), a3d),
            "rev_size": (("phase", "axis"), rev),
            "fit_window": (("phase", "axis"), win),
            "fit_residual": (("phase", "axis"), res),
            "fit_ok": (("phase", "axis"), ok),
            "first_negative_lag": (("phase", "axis"), fneg),
            "goes_negative": (("phase", "axis"), gneg),
        },
        coords={"phase": names, "axis": list(AXES), "lag": h, "lag_normalized": ("lag", h / r_mean)},
        attrs={"voxel": voxel, "line_spacing": stride * voxel, "core_fraction": 1.0 if periodic else core, "r_mean": r_mean,
               "target_variance": variance, "boundary": "periodic" if periodic else "walls",
               "fit_rule": "exp(-h/L) least squares on [0, first lag with C~ < 0.1]; fit_ok needs rms residual < 0.05",
               "estimator": ("periodic: circular (plain FFT) over the whole periodic cell, on grid lines line_spacing apart, "
                             "lags up to half the cell; voxel edges per axis "
                             + ", ".join(f"{v:.6g}" for v in np.broadcast_to(vox, (3,))) + " m, interpolated onto the lag grid")
               if periodic else
               ("non-periodic: zero padding, divided by the overlap count of the core box, on grid lines "
                "line_spacing apart; volume_fraction is the mean of the three line sets'")},
    )
    return ds


def periodic_images(positions: np.ndarray, radii: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The spheres wrapped into the periodic cell ``box`` plus the images of those that cross its
    faces (every sphere part inside the cell then comes from exactly one of them).

    Returns positions (m, 3), radii (m,) and the original index of each (m,).
    """
    from .cell import SHIFTS, lengths, wrap

    lo, hi = box[:, 0], box[:, 1]
    img = wrap(positions, box)[None] + SHIFTS[:, None, :] * lengths(box)
    near = ((img + radii[:, None] > lo) & (img - radii[:, None] < hi)).all(-1)  # (27, n)
    s_idx, p_idx = np.nonzero(near)
    return img[s_idx, p_idx], radii[p_idx], p_idx


def _snapshot_grid(snaps: xr.Dataset) -> tuple[bool, bool, list[str], np.ndarray]:
    has_s = "sample" in snaps.dims
    has_e = "strain" in snaps.dims
    samples = [str(s) for s in snaps["sample"].values] if has_s else ["sample"]
    strains = snaps["strain"].values if has_e else np.array([0.0])
    return has_s, has_e, samples, strains


def check_chains(snaps: xr.Dataset, chains: xr.Dataset) -> None:
    """Raise ``ValueError`` where ``chains`` is not the chains product of ``snaps``: a sample or
    strain of the snapshots that it lacks (strains matched within 1e-6), or another particle count."""
    _, _, samples, strains = _snapshot_grid(snaps)
    have = [str(s) for s in np.atleast_1d(chains["sample"].values)]
    missing = [s for s in samples if s not in have]
    if missing:
        raise ValueError(f"chains: no sample {', '.join(map(repr, missing))} (it has {', '.join(have)}): "
                         "not the chains of these snapshots")
    cs = np.atleast_1d(chains["strain"].values)
    off = [float(e) for e in strains if np.min(np.abs(cs - e)) > 1e-6]
    if off:
        raise ValueError(f"chains: no strain {off[0]:g} (it has {cs.tolist()}): not the chains of these snapshots")
    n = int(snaps.sizes["particle"])
    if chains.sizes.get("particle") != n:
        raise ValueError(f"chains: {chains.sizes.get('particle')} particles, the snapshots {n}: "
                         "not the chains of these snapshots")


def autocorr_dataset(snaps: xr.Dataset, chains: xr.Dataset | None = None, **kw) -> xr.Dataset:
    """:func:`analyse_phases` on every snapshot: phases ``chained``/``non_chained`` from a chains
    Dataset (:func:`check_chains`: those of these snapshots), or one phase ``all`` without it.
    Returns dims (sample, strain, phase, axis, lag)."""
    from .snapshots import select

    has_s, has_e, samples, strains = _snapshot_grid(snaps)
    if chains is not None:
        check_chains(snaps, chains)
    # one voxel, lag grid and r_mean for the whole study, so that the snapshots line up
    first = select(snaps, sample=samples[0] if has_s else None, strain=float(strains[0]) if has_e else None)
    r0 = first["radius"].values
    kw = dict(kw)
    if kw.get("voxel") is None:
        kw["voxel"] = float(r0.min()) / 2
    kw.setdefault("max_lag", 15 * float(r0.mean()))
    kw.setdefault("r_mean", float(r0.mean()))
    rows = []
    for s in samples:
        cols = []
        for e in strains:
            snap = select(snaps, sample=s if has_s else None, strain=float(e) if has_e else None)
            pos, rad = snap["position"].values, snap["radius"].values
            box = snap["wall_position"].values.reshape(3, 2)
            kw["periodic"] = snaps.attrs.get("boundary") == "periodic"
            if chains is not None:
                ch = chains["chained"].sel(sample=s).sel(strain=e, method="nearest").values.astype(bool)
                phases = {"chained": ch, "non_chained": ~ch}
            else:
                phases = {"all": np.ones(rad.size, bool)}
            cols.append(analyse_phases(pos, rad, box, phases, **kw))
        rows.append(xr.concat(cols, dim=xr.DataArray(strains, dims="strain", name="strain"), combine_attrs="override"))
    ds = xr.concat(rows, dim=xr.DataArray(samples, dims="sample", name="sample"), combine_attrs="override")
    return ds
