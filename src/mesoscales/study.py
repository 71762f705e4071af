"""The analysis half of a study: every analysis at every saved snapshot of a results directory,
written as netCDF products, then the figures and a report. Steps whose output exists are skipped
(outputs are written atomically, so an existing file is complete)."""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np
import xarray as xr

from . import plotting
from .io import provenance, write_dataset

log = logging.getLogger("mesoscales.study")

PAPER = {
    "chained_fraction_start": "23-31 %",
    "chained_fraction_critical": "24-25 %",
    "L_prime_chained": "(3, 3, 4) r_mean",
    "pore_mode": "~0.5 r_mean",
    "constriction_mode": "0.2-0.25 r_mean",
    "no_transport_above": "~0.5 r_mean",
    "max_travel": "~25 r_mean",
}


def _snap_key(s: str, e: float) -> str:
    return f"{s}_{e:.3f}"


def _cached(path: Path, make, attrs: dict) -> tuple[xr.Dataset, float]:
    """The product at ``path``; computed by ``make()`` and written (with ``attrs``) if missing.
    Returns the dataset and the seconds spent computing (0 when read)."""
    if path.exists():
        return xr.load_dataset(path), 0.0
    t = time.perf_counter()
    ds = make()
    ds.attrs.update(attrs)
    write_dataset(ds, path)
    return xr.load_dataset(path), time.perf_counter() - t


def analyse_study(out: str | Path, *, params: dict | None = None, progress=print) -> dict[str, Path]:
    """Run chains, autocorrelation, network, flow and paths on every snapshot in ``out``."""
    from .autocorr import autocorr_dataset
    from .chains import chains_dataset
    from .dem.study import open_snapshots
    from .flow import flow_dataset
    from .network import build_network, radius_pdfs
    from .paths import paths_dataset
    from .snapshots import select

    out = Path(out)
    params = {"angle_deg": 45.0, "core_autocorr": 0.8, "core_network": 0.83, "axis": "x", "dp": 10.0,
              "conductance": "pfv", "rule": "default", **(params or {})}
    snaps = open_snapshots(out)
    # analyses carry the LAMMPS version of the snapshots they were computed from
    attrs = provenance(params, lammps_version=snaps.attrs.get("lammps_version", "unknown"),
                       dem_config=snaps.attrs.get("config", "{}"))
    samples = [str(s) for s in snaps["sample"].values]
    strains = snaps["strain"].values
    timings: dict[str, float] = {}
    paths: dict[str, Path] = {}

    p = out / "chains.nc"
    if not p.exists():
        t = time.perf_counter()
        ch = chains_dataset(snaps, angle_deg=params["angle_deg"])
        ch.attrs.update(attrs, product="chains")
        write_dataset(ch, p)
        timings["chains"] = time.perf_counter() - t
    chains = xr.load_dataset(p)
    paths["chains"] = p

    p = out / "autocorr.nc"
    if not p.exists():
        t = time.perf_counter()
        ac = autocorr_dataset(snaps, chains, core=params["core_autocorr"])
        ac.attrs.update(attrs, product="autocorr")
        write_dataset(ac, p)
        timings["autocorr"] = time.perf_counter() - t
    paths["autocorr"] = p

    ndir = out / "network"
    pdf_rows, mean_rows = [], []
    rm0 = float(select(snaps, sample=samples[0], strain=float(strains[0]))["radius"].values.mean())
    radii_grid = np.round(np.arange(0, 0.605, 0.01), 10) * rm0  # one grid for the whole study
    t_net = t_flow = t_paths = 0.0
    for s in samples:
        prow, mrow = [], []
        for e in strains:
            key = _snap_key(s, float(e))
            snap = select(snaps, sample=s, strain=float(e))
            pos, rad = snap["position"].values, snap["radius"].values
            box = snap["wall_position"].values.reshape(3, 2)
            net, dt = _cached(ndir / f"network_{key}.nc", lambda: build_network(pos, rad, box=box, core=params["core_network"]),
                              dict(attrs, product="network", sample=s, strain=float(e)))
            t_net += dt
            fl, dt = _cached(ndir / f"flow_{key}.nc", lambda: flow_dataset(net, pos, rad, axis=params["axis"], dp=params["dp"],
                                                                           conductance=params["conductance"]),
                             dict(attrs, product="flow", sample=s, strain=float(e)))
            t_flow += dt
            pa, dt = _cached(ndir / f"paths_{key}.nc", lambda: paths_dataset(net, fl, rule=params["rule"], radii=radii_grid),
                             dict(attrs, product="paths", sample=s, strain=float(e)))
            t_paths += dt
            nonch = chains["chained"].sel(sample=s).sel(strain=e, method="nearest").values == 0
            prow.append(radius_pdfs(net, rad, non_chained=nonch))
            pa = pa.assign_coords(radius_normalized=("radius", pa["radius"].values / rm0))
            mrow.append(pa[["mean_travel_distance", "mean_travel_distance_normalized", "mean_tortuosity",
                            "percolating_fraction", "moving_fraction", "arrest_radius"]])
        pdf_rows.append(xr.concat(prow, dim=xr.DataArray(strains, dims="strain", name="strain")))
        mean_rows.append(xr.concat(mrow, dim=xr.DataArray(strains, dims="strain", name="strain"), combine_attrs="override"))
        if progress:
            progress(f"analysed {s}")
    timings.update(network=t_net, flow=t_flow, paths=t_paths)
    stats = xr.concat(pdf_rows, dim=xr.DataArray(samples, dims="sample", name="sample"))
    stats.attrs.update(attrs, product="network")
    write_dataset(stats, out / "network_stats.nc")
    means = xr.concat(mean_rows, dim=xr.DataArray(samples, dims="sample", name="sample"), combine_attrs="override")
    means.attrs = dict(attrs, product="paths")
    write_dataset(means, out / "paths.nc")
    paths.update(network_stats=out / "network_stats.nc", paths=out / "paths.nc")
    tfile = out / "analysis_timings.json"
    old = json.loads(tfile.read_text()) if tfile.exists() else {}
    old.update({k: v for k, v in timings.items() if v > 0})
    from .io import atomic_write_text

    atomic_write_text(tfile, json.dumps(old, indent=1))
    return paths


def figures(out: str | Path) -> list[Path]:
    """Every figure of the paper that the products support, from the files alone."""
    from .dem.study import open_macro, open_snapshots

    out = Path(out)
    fdir = out / "figures"
    fdir.mkdir(exist_ok=True)
    made = []
    macro = open_macro(out)
    plotting.fig3(macro, fdir / "fig3_stress_strain.png")
    made.append(fdir / "fig3_stress_strain.png")
    chains = xr.load_dataset(out / "chains.nc")
    snaps = open_snapshots(out)
    last = str(chains["sample"].values[-1])
    plotting.fig4(snaps, chains, last, fdir / "fig4_chains.png")
    plotting.fig5(chains, macro, fdir / "fig5_chain_statistics.png")
    plotting.fig6(chains, fdir / "fig6_chained_radius_pdf.png")
    fig, ax = plotting.plt.subplots(figsize=(5, 4))
    plotting.plot_lifespan(chains, ax=ax)
    plotting._save(fig, fdir / "fig7_lifespan.png")
    ac = xr.load_dataset(out / "autocorr.nc")
    plotting.fig8(ac, last, fdir / "fig8_autocorrelation.png")
    plotting.fig9(ac, fdir / "fig9_autocorrelation_lengths.png")
    made += [fdir / f for f in ("fig4_chains.png", "fig5_chain_statistics.png", "fig6_chained_radius_pdf.png",
                                "fig7_lifespan.png", "fig8_autocorrelation.png", "fig9_autocorrelation_lengths.png")]
    strains = chains["strain"].values
    stats = xr.load_dataset(out / "network_stats.nc")
    pdfs = {str(s): [(float(e), stats.sel(sample=s, strain=e)) for e in strains] for s in stats["sample"].values}
    plotting.fig12(pdfs, fdir / "fig12_radius_pdfs.png")
    key = _snap_key(last, float(strains[0]))
    net = xr.load_dataset(out / "network" / f"network_{key}.nc")
    plotting.fig11(net, fdir / "fig11_constrictions.png")
    fl = xr.load_dataset(out / "network" / f"flow_{key}.nc")
    pa = xr.load_dataset(out / "network" / f"paths_{key}.nc")
    plotting.fig14(net, pa, fl["pore_pressure"].values, np.asarray(net.attrs["box"]), path=fdir / "fig14_paths.png")
    means = xr.load_dataset(out / "paths.nc")
    pb = {str(s): [(float(e), means.sel(sample=s, strain=e)) for e in strains] for s in means["sample"].values}
    plotting.fig15(pb, fdir / "fig15_travel_distance.png")
    fig, ax = plotting.plt.subplots(figsize=(6, 5))
    plotting.plot_pressure_slice(net, fl, ax=ax)
    plotting._save(fig, fdir / "pressure_slice.png")
    # how much the chain definition matters (design.md section 2): quasi-linear vs branching, 30/45/60 deg
    from .chains import chains_dataset

    variants = {}
    for branching in (False, True):
        for ang in (30.0, 45.0, 60.0):
            lab = f"{'branching' if branching else 'quasi-linear'} {ang:g} deg"
            variants[lab] = chains_dataset(snaps, angle_deg=ang, branching=branching)
    fig, ax = plotting.plt.subplots(figsize=(6, 4.5))
    plotting.plot_chain_definitions(variants, ax=ax)
    plotting._save(fig, fdir / "chain_definitions.png")
    made += [fdir / "pressure_slice.png", fdir / "chain_definitions.png"]
    made += [fdir / f for f in ("fig11_constrictions.png", "fig12_radius_pdfs.png", "fig14_paths.png", "fig15_travel_distance.png")]
    return made


def summary(out: str | Path) -> dict:
    """Key numbers of the study next to the paper's (design.md section 7)."""
    out = Path(out)
    chains = xr.load_dataset(out / "chains.nc")
    ac = xr.load_dataset(out / "autocorr.nc")
    means = xr.load_dataset(out / "paths.nc")
    stats = xr.load_dataset(out / "network_stats.nc")
    res = {}
    x = stats["bin_centre"].values
    for s in chains["sample"].values:
        s = str(s)
        cf = chains["chained_fraction"].sel(sample=s).values
        L = ac["autocorrelation_length_normalized"].sel(sample=s, phase="chained")
        m = means.sel(sample=s)
        pdf = stats["radius_pdf"].sel(sample=s).isel(strain=0)
        D = m["mean_travel_distance_normalized"].isel(strain=0).values
        res[s] = {
            "chained_fraction_start": float(cf[0]), "chained_fraction_end": float(cf[-1]),
            "L_prime_chained_start": [float(v) for v in L.isel(strain=0).values],
            "L_prime_chained_end": [float(v) for v in L.isel(strain=-1).values],
            "pore_mode": float(x[int(np.argmax(pdf.sel(quantity="pore").values))]),
            "constriction_mode": float(x[int(np.argmax(pdf.sel(quantity="constriction").values))]),
            "arrest_radius_start": float(m["arrest_radius"].isel(strain=0)) / float(chains["radius"].sel(sample=s).isel(strain=0).mean()),
            "max_mean_travel_start": float(np.nanmax(D)) if np.isfinite(D).any() else float("nan"),
        }
    return res


def report(out: str | Path) -> Path:
    """``report.md``: the figures and a table of our numbers next to the paper's."""
    out = Path(out)
    s = summary(out)
    figs = sorted((out / "figures").glob("*.png"))
    lines = ["# mesoscales study report", "", f"Results directory: `{out}`", "",
             "## Key numbers (ours vs the paper, design.md section 7)", "",
             "| sample | chained fraction 0 % / end (paper 23-31 % / 24-25 %) | L'/r_mean chained (x, y, z) at 0 % / end (paper 3, 3, 4) "
             "| pore / constriction mode (paper 0.5 / 0.2-0.25) | no transport above r/r_mean (paper ~0.5) | max D-bar/r_mean (paper ~25) |",
             "|---|---|---|---|---|---|"]
    for name, v in s.items():
        lines.append(
            f"| {name} | {100 * v['chained_fraction_start']:.1f} % / {100 * v['chained_fraction_end']:.1f} % | "
            f"{', '.join(f'{x:.2f}' for x in v['L_prime_chained_start'])} / {', '.join(f'{x:.2f}' for x in v['L_prime_chained_end'])} | "
            f"{v['pore_mode']:.2f} / {v['constriction_mode']:.2f} | {v['arrest_radius_start']:.2f} | {v['max_mean_travel_start']:.1f} |")
    lines += ["", "Small samples (the `ci` and `quick` presets) are dominated by their wall layers: compare with the paper "
              "only at paper scale.", "", "## Figures", ""]
    lines += [f"![{f.stem}](figures/{f.name})" for f in figs]
    from .io import atomic_write_text

    p = out / "report.md"
    atomic_write_text(p, "\n".join(lines) + "\n")
    atomic_write_text(out / "summary.json", json.dumps(s, indent=1))
    return p
