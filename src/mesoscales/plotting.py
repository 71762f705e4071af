"""Figures, drawn from the netCDF products alone. Every function takes ``ax=None`` and returns the Axes."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

SAMPLE_STYLE = {"loose": "tab:blue", "medium": "tab:orange", "dense": "tab:red"}


def _color(name: str, k: int) -> str:
    return SAMPLE_STYLE.get(name, f"C{k}")


def plot_deviatoric(macro: xr.Dataset, ax=None):
    """q [kPa] vs |eps_zz| for every sample (Fig. 3, top)."""
    ax = ax or plt.gca()
    for k, s in enumerate(macro["sample"].values):
        d = macro.sel(sample=s)
        ax.plot(d["axial_strain"] * 100, d["deviatoric_stress"] / 1e3, color=_color(str(s), k), label=str(s))
    ax.set_xlabel(r"$|\varepsilon_{zz}|$ [%]")
    ax.set_ylabel("q [kPa]")
    ax.legend()
    ax.grid(alpha=0.3)
    return ax


def plot_volumetric(macro: xr.Dataset, ax=None):
    """eps_v [%] (dilation positive) vs |eps_zz| for every sample (Fig. 3, bottom)."""
    ax = ax or plt.gca()
    for k, s in enumerate(macro["sample"].values):
        d = macro.sel(sample=s)
        ax.plot(d["axial_strain"] * 100, d["volumetric_strain"] * 100, color=_color(str(s), k), label=str(s))
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel(r"$|\varepsilon_{zz}|$ [%]")
    ax.set_ylabel(r"$\varepsilon_v$ [%] (dilation > 0)")
    ax.grid(alpha=0.3)
    return ax


def fig3(macro: xr.Dataset, path=None):
    """Fig. 3: stress (top) and volumetric (bottom) responses of the samples; saved to ``path`` if given."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(5.5, 6.5), sharex=True)
    plot_deviatoric(macro, ax=a1)
    plot_volumetric(macro, ax=a2)
    conf = _confining(macro)
    a1.set_title(f"drained triaxial, {conf}" if conf else "drained triaxial")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def _confining(ds: xr.Dataset) -> str:
    import json

    try:
        c = json.loads(ds.attrs.get("config", "{}"))
        return f"{c['triaxial']['confining'] / 1e3:g} kPa, N = {c['sample']['n_particles']}"
    except Exception:
        return ""
