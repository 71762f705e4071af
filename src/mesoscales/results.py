"""Open a results directory as labelled xarray objects, and the ``ds.meso`` accessor.

:func:`open_study` returns an :class:`xarray.DataTree` with one group per product::

    /preparation  /macro  /snapshots  /chains  /autocorr  /network_stats  /paths

A study run with several realizations (``run_all.py --realizations K``) keeps each one in
``realization_<k>/``; :func:`open_study` then stacks every product along a ``realization``
dimension (snapshots stay one group per realization, since their contact lists differ in length).
The per-snapshot networks, flows and paths (``network/``) are opened with :func:`open_network`.

``import mesoscales`` registers the accessor: ``ds.meso.plot()`` draws the standard figure of a
product (mean and +- one standard deviation band where there is a ``realization`` dimension),
``ds.meso.mean_std()`` gives the two moments over realizations.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

PRODUCTS = ("preparation", "chains", "autocorr", "network_stats", "paths")
GROUPS = ("preparation", "macro", "snapshots", "chains", "autocorr", "network_stats", "paths")  # open_study's order


def realization_dirs(out: str | Path) -> list[Path]:
    """The realization sub-directories of a study, in order (empty for a single-realization study)."""
    out = Path(out)
    dirs = [d for d in out.glob("realization_*") if d.is_dir() and d.name.split("_")[-1].isdigit()]
    return sorted(dirs, key=lambda d: int(d.name.split("_")[-1]))


def _open_one(out: Path, snapshots: bool = True) -> dict[str, xr.Dataset]:
    from .dem.study import open_macro, open_snapshots

    groups: dict[str, xr.Dataset] = {}
    for name in GROUPS:
        if name == "macro" and list(out.glob("macro_*.nc")):
            groups["macro"] = open_macro(out)
        elif name == "snapshots" and snapshots and list(out.glob("snapshots_*.nc")):
            groups["snapshots"] = open_snapshots(out)
        elif name in PRODUCTS and (out / f"{name}.nc").exists():
            groups[name] = xr.load_dataset(out / f"{name}.nc")
    return groups


def open_study(out: str | Path, *, snapshots: bool = True) -> xr.DataTree:
    """Every product of a results directory as one DataTree (groups named after the products).

    Parameters
    ----------
    out : path
        A results directory of ``run_all.py`` (or of the ``mesoscales`` commands).
    snapshots : bool
        Include the snapshots (the largest product; ``False`` opens the rest only).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out} is a file: open_study takes a results directory (open one product with xarray.open_dataset)")
    if not out.is_dir():
        raise FileNotFoundError(f"results directory {out} does not exist")
    reals = realization_dirs(out)
    if not reals:
        groups = _open_one(out, snapshots)
        if not groups:
            raise FileNotFoundError(f"no mesoscales products in {out}")
        return xr.DataTree.from_dict({f"/{k}": v for k, v in groups.items()})
    parts = [_open_one(d, snapshots) for d in reals]
    tree: dict[str, xr.Dataset] = {}
    k_idx = [int(d.name.split("_")[-1]) for d in reals]
    present = set().union(*parts)
    for name in [g for g in GROUPS if g in present]:  # the order of a single study's tree
        if name == "snapshots":
            if snapshots:
                for k, p in zip(k_idx, parts):
                    if name in p:
                        tree[f"/snapshots/realization_{k}"] = p[name]
            continue
        have = [(k, p[name]) for k, p in zip(k_idx, parts) if name in p]
        tree[f"/{name}"] = xr.concat([d for _, d in have], dim=xr.DataArray([k for k, _ in have], dims="realization",
                                                                              name="realization"),
                                     join="outer", combine_attrs="drop_conflicts")
    return xr.DataTree.from_dict(tree)


def open_network(out: str | Path, sample: str, strain: float, *, realization: int | None = None) -> dict[str, xr.Dataset]:
    """The pore network, flow and paths of one snapshot: ``{"network", "flow", "paths"}``."""
    reals = [int(d.name.split("_")[-1]) for d in realization_dirs(out)]
    if realization is None and reals:
        raise FileNotFoundError(f"{out} holds a study of {len(reals)} realizations: give realization= one of {reals}")
    if realization is not None and realization not in reals:
        raise FileNotFoundError(f"{out}: no realization_{realization} (realizations there: {reals or 'none'})")
    out = Path(out) if realization is None else Path(out) / f"realization_{realization}"
    key = f"{sample}_{float(strain):.3f}"
    res = {}
    for name in ("network", "flow", "paths"):
        p = out / "network" / f"{name}_{key}.nc"
        if not p.exists():
            raise FileNotFoundError(f"{p} not found (strains are saved every snapshot_every; sample names: "
                                    f"{sorted({q.stem.split('_')[1] for q in (out / 'network').glob('network_*.nc')})})")
        res[name] = xr.load_dataset(p)
    return res


# the keywords of ds.meso.plot() by product
_PLOT_KEYS = {"macro": (), "chains": ("var",), "autocorr": ("phase", "axis"), "paths": ("strain",),
              "network_stats": ("sample", "strain")}


@xr.register_dataset_accessor("meso")
class MesoAccessor:
    """``ds.meso``: plots and realization statistics of a mesoscales product."""

    def __init__(self, ds: xr.Dataset):
        self._ds = ds

    @property
    def product(self) -> str:
        """The product name (attribute ``product``, or guessed from the variables)."""
        ds = self._ds
        if "product" in ds.attrs:
            p = str(ds.attrs["product"])
            return "network_stats" if p == "network" and "radius_pdf" in ds else p
        for var, p in (("deviatoric_stress", "macro"), ("chained_fraction", "chains"), ("autocorrelation", "autocorr"),
                       ("radius_pdf", "network_stats"), ("mean_travel_distance", "paths")):
            if var in ds:
                return p
        raise ValueError("not a mesoscales product (no 'product' attribute)")

    def mean_std(self, dim: str = "realization") -> tuple[xr.Dataset, xr.Dataset]:
        """Mean and standard deviation (ddof = 1) over ``dim`` of the numeric variables; std is NaN
        (float, also for integer flags) with one realization or none (no ``dim``), and where a
        member is infinite (``arrest_radius`` is inf where spheres still move at the largest radius
        of the grid): a spread of infinities is undefined, not 0. A numeric variable without
        ``dim`` (one value shared by every member) is its own mean, with a NaN spread, in every case."""
        ds = self._ds
        numeric = [v for v in ds.data_vars if np.issubdtype(ds[v].dtype, np.number)]
        stacked = [v for v in numeric if dim in ds[v].dims]
        shared = ds[[v for v in numeric if v not in stacked]]
        d = ds[stacked]
        if dim in ds.dims and ds.sizes[dim] > 1:
            with np.errstate(invalid="ignore"):  # inf - inf inside the std: NaN, as documented
                mean, std = d.mean(dim), d.std(dim, ddof=1)
        else:  # one member or none: itself, and no spread (float NaN, also for integer flags)
            mean = d.mean(dim) if dim in ds.dims else d
            std = xr.full_like(mean, np.nan, dtype=float)
        std = xr.merge([std, xr.full_like(shared, np.nan, dtype=float)])
        return xr.merge([mean, shared])[numeric], std[numeric]

    def plot(self, ax=None, **kw):
        """The standard figure panel of the product; returns the Axes.

        macro: q vs |eps_zz| per sample; chains: ``var`` (default chained_fraction) vs strain;
        autocorr: L'_``axis`` (default z) / r_mean vs strain, ``phase`` (default chained);
        network_stats: the four radius PDFs of ``sample`` at ``strain`` (default: first of each);
        paths: D-bar / r_mean vs r / r_mean at ``strain`` (default the first), per sample.
        A ``strain`` must be a saved one (within 1e-6), a ``sample``, ``phase`` or ``axis`` one
        the product has: else a ValueError lists them.
        """
        from . import plotting

        p = self.product
        allowed = _PLOT_KEYS.get(p)
        if allowed is None:
            raise ValueError(f"no standard plot for product {p!r}")
        unknown = sorted(set(kw) - set(allowed))
        if unknown:  # a misspelt keyword would silently draw the default panel
            raise TypeError(f"{p}.meso.plot(): unknown keyword(s) {', '.join(unknown)}; it takes "
                            f"{', '.join(allowed) or 'none but ax'}")
        ax = ax or plotting.plt.gca()
        ds = self._ds
        if p == "macro":
            if "realization" in ds.dims:
                for k, s in enumerate(ds["sample"].values):
                    d = ds.sel(sample=s)
                    x = d["axial_strain"].mean("realization")
                    plotting.band(ax, x * 100, d["deviatoric_stress"] / 1e3, "realization", color=plotting._color(str(s), k), label=str(s))
                ax.set_xlabel(r"$|\varepsilon_{zz}|$ [%]")
                ax.set_ylabel("q [kPa]")
                ax.legend()
                return ax
            return plotting.plot_deviatoric(ds, ax=ax)
        if p == "chains":
            var = kw.get("var", "chained_fraction")
            return self._per_sample(ax, ds["strain"] * 100, ds[var] * (100 if var == "chained_fraction" else 1),
                                    r"$|\varepsilon_{zz}|$ [%]", var + (" [%]" if var == "chained_fraction" else ""))
        if p == "autocorr":
            d = ds["autocorrelation_length_normalized"].sel(phase=self._at("phase", kw.get("phase", "chained")),
                                                            axis=self._at("axis", kw.get("axis", "z")))
            return self._per_sample(ax, ds["strain"] * 100, d, r"$|\varepsilon_{zz}|$ [%]",
                                    rf"$L'_{kw.get('axis', 'z')} / r_{{mean}}$ ({kw.get('phase', 'chained')})")
        if p == "paths":
            d = ds["mean_travel_distance_normalized"].sel(strain=self._at("strain", kw.get("strain")))
            return self._per_sample(ax, ds["radius_normalized"], d, r"$r / r_{mean}$", r"$\bar D / r_{mean}$")
        if p == "network_stats":
            d = ds.sel(sample=self._at("sample", kw.get("sample")), strain=self._at("strain", kw.get("strain")))
            n_real = d.sizes.get("realization", 1)
            if "realization" in d.dims:
                d = d.mean("realization")
            plotting.plot_radius_pdfs(d, ax=ax)
            ax.set_title(f"{d['sample'].item()} at {float(d['strain']) * 100:.0f} % strain"
                         + (f" (mean of {n_real} realizations)" if n_real > 1 else ""), fontsize=9)
            ax.legend(fontsize=8)
            return ax
        raise AssertionError(f"_PLOT_KEYS names {p!r}, which plot() does not draw")

    def _at(self, dim: str, value):
        """``value`` of coordinate ``dim`` (default: the first); a name that is not there, or a
        strain not within 1e-6 of a saved one, is a ValueError listing what there is (xarray's
        nearest match would draw another strain without a word)."""
        have = self._ds[dim].values
        if value is None:
            return have[0]
        if dim == "strain":
            k = int(np.argmin(np.abs(have - float(value))))
            if abs(have[k] - float(value)) > 1e-6:
                raise ValueError(f"strain = {value!r} is not a saved strain ({', '.join(f'{v:g}' for v in have)})")
            return have[k]
        if str(value) not in [str(v) for v in have]:
            raise ValueError(f"{dim} = {value!r} is not one of {', '.join(str(v) for v in have)}")
        return value

    def _per_sample(self, ax, x, y: xr.DataArray, xlabel: str, ylabel: str):
        from . import plotting

        for k, s in enumerate(y["sample"].values):
            ys = y.sel(sample=s)
            kwargs = dict(color=plotting._color(str(s), k), label=str(s))
            if "realization" in ys.dims:
                plotting.band(ax, x, ys, "realization", **kwargs)
            else:
                ax.plot(np.asarray(x), ys.values, "o-", ms=3, **kwargs)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        return ax
