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


def band(ax, x, y: xr.DataArray, dim: str = "realization", *, color=None, label=None, alpha: float = 0.25):
    """Mean of ``y`` over ``dim`` as a line and +- one standard deviation (ddof = 1) as a shaded
    band; with a single member only the line. Returns the Axes."""
    m = y.mean(dim)
    x = np.asarray(x)
    ax.plot(x, m.values, color=color, label=label)
    if y.sizes[dim] > 1:
        sd = y.std(dim, ddof=1).values
        ax.fill_between(x, m.values - sd, m.values + sd, color=color, alpha=alpha, lw=0)
    return ax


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
    a1.set_xlabel("")  # the shared axis is labelled once, under the bottom panel
    conf = _confining(macro)
    a1.set_title(f"drained triaxial, {conf}" if conf else "drained triaxial")
    fig.tight_layout()
    return _save(fig, path)


def _confining(ds: xr.Dataset) -> str:
    import json

    try:
        c = json.loads(ds.attrs.get("config", "{}"))
        return f"{c['triaxial']['confining'] / 1e3:g} kPa, N = {c['sample']['n_particles']}"
    except Exception:
        return ""


# ---------------------------------------------------------------------------------------------
# force chains (Figs. 4-7)

def _r_mean(ds: xr.Dataset) -> float:
    return float(ds["radius"].isel(strain=0).mean())


def plot_chain_statistic(chains: xr.Dataset, var: str, *, macro: xr.Dataset | None = None, ax=None):
    """One panel of Fig. 5: ``var`` vs |eps_zz| per sample, with q (dotted, right axis) if ``macro``
    is given: that of the samples ``chains`` holds, in their colours (a macro file of a whole study
    with the chains of one sample draws that sample's q only)."""
    ax = ax or plt.gca()
    labels = {"chained_fraction": "chained particles [%]", "chain_count": "number of chains",
              "mean_chain_length": "mean chain length [particles]"}
    for k, s in enumerate(chains["sample"].values):
        y = chains[var].sel(sample=s).values * (100 if var == "chained_fraction" else 1)
        ax.plot(chains["strain"].values * 100, y, "o-", ms=3, color=_color(str(s), k), label=str(s))
    ax.set_xlabel(r"$|\varepsilon_{zz}|$ [%]")
    ax.set_ylabel(labels.get(var, var))
    ax.grid(alpha=0.3)
    if macro is not None:
        ax2 = ax.twinx()
        have = {str(s) for s in macro["sample"].values}
        for k, s in enumerate(chains["sample"].values):
            if str(s) not in have:
                continue
            d = macro.sel(sample=s)
            ax2.plot(d["axial_strain"] * 100, d["deviatoric_stress"] / 1e3, ":", color=_color(str(s), k), lw=1)
        ax2.set_ylabel("q [kPa] (dotted)")
    return ax


def fig5(chains: xr.Dataset, macro: xr.Dataset | None, path=None):
    """Fig. 5: chained fraction, chain count and mean chain length against |eps_zz|, one panel
    each (``macro``, if given, draws q on a twin axis: :func:`plot_chain_statistic`); saved to
    ``path`` if given (and the figure closed). Returns the figure."""
    fig, axs = plt.subplots(1, 3, figsize=(14, 4))
    for ax, v in zip(axs, ("chained_fraction", "chain_count", "mean_chain_length")):
        plot_chain_statistic(chains, v, macro=macro, ax=ax)
    axs[0].legend()
    fig.tight_layout()
    return _save(fig, path)


def plot_chained_radius_pdf(chains: xr.Dataset, sample: str, *, bins: int = 12, ax=None):
    """Fig. 6 panel: PDF of the radius (in r_mean) of chained grains, mean +- std over strains,
    against the PDF of all grains (dashed)."""
    ax = ax or plt.gca()
    d = chains.sel(sample=sample)
    rm = _r_mean(d)
    r = d["radius"].values / rm
    edges = np.linspace(r.min(), r.max(), bins + 1)
    mids = 0.5 * (edges[1:] + edges[:-1])
    pdfs = np.array([np.histogram(r[t][d["chained"].values[t] == 1], edges, density=True)[0] for t in range(r.shape[0])])
    allp = np.histogram(r[0], edges, density=True)[0]
    ax.errorbar(mids, pdfs.mean(0), yerr=pdfs.std(0), fmt="o-", ms=3, capsize=2, label=f"chained ({sample})")
    ax.plot(mids, allp, "k--", label="all grains")
    ax.set_xlabel(r"$r / r_{mean}$")
    ax.set_ylabel("probability density")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return ax


def fig6(chains: xr.Dataset, path=None):
    """Fig. 6: one :func:`plot_chained_radius_pdf` panel per sample."""
    s = list(chains["sample"].values)
    fig, axs = plt.subplots(1, len(s), figsize=(4.5 * len(s), 3.8), squeeze=False)
    for ax, name in zip(axs[0], s):
        plot_chained_radius_pdf(chains, str(name), ax=ax)
    fig.tight_layout()
    return _save(fig, path)


def plot_lifespan(chains: xr.Dataset, *, bins: int = 8, ax=None):
    """Fig. 7: mean lifespan [% strain] of the grains chained at the first strain vs r / r_mean, per sample."""
    ax = ax or plt.gca()
    for k, s in enumerate(chains["sample"].values):
        d = chains.sel(sample=s)
        r = d["radius"].values[0] / _r_mean(d)
        life = d["lifespan"].values
        ok = np.isfinite(life)
        edges = np.linspace(r.min(), r.max(), bins + 1)
        which = np.clip(np.digitize(r[ok], edges) - 1, 0, bins - 1)
        cnt = np.bincount(which, minlength=bins)
        mean = np.bincount(which, weights=life[ok], minlength=bins) / np.maximum(cnt, 1)
        mids = 0.5 * (edges[1:] + edges[:-1])
        m = cnt > 0
        ax.plot(mids[m], mean[m] * 100, "o-", ms=3, color=_color(str(s), k), label=str(s))
    res = chains.attrs.get("lifespan_resolution")
    ax.set_xlabel(r"$r / r_{mean}$")
    ax.set_ylabel("mean lifespan [% strain]")
    if res:
        ax.set_title(f"resolution {float(res) * 100:g} % (snapshot spacing)", fontsize=9)
    ax.legend()
    ax.grid(alpha=0.3)
    return ax


def plot_chains_3d(positions: np.ndarray, link_i: np.ndarray, link_j: np.ndarray, chain_id: np.ndarray, *, ax=None, title="",
                   cell: np.ndarray | None = None):
    """Fig. 4 panel: the chain links as segments in 3-D, coloured by chain. With ``cell`` (the
    periodic cell, shape (3, 2)) a link across a face is drawn as its minimum image from both
    ends instead of a segment across the cell."""
    if ax is None:
        ax = plt.figure().add_subplot(projection="3d")
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    a, b = positions[link_i], positions[link_j]
    cmap = plt.get_cmap("tab20")
    colors = cmap((chain_id[link_i] % 20) / 19.0) if link_i.size else np.zeros((0, 4))
    if cell is not None and link_i.size:
        from .cell import lengths, minimum_image

        d = minimum_image(b - a, lengths(cell))
        wrap = np.abs(d - (b - a)).max(1) > 0
        a = np.concatenate([a, b[wrap]])
        b = np.concatenate([a[: link_i.size] + d, b[wrap] - d[wrap]])
        colors = np.concatenate([colors, colors[wrap]])
    segs = np.stack([a, b], axis=1)
    ax.add_collection3d(Line3DCollection(segs, colors=colors, linewidths=1.5))
    lo, hi = positions.min(0), positions.max(0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.set_title(title)
    return ax


def fig4(snaps: xr.Dataset, chains: xr.Dataset, sample: str, path=None):
    """Fig. 4: the chains of ``sample`` at the first and last strain."""
    from .chains import links_of
    from .snapshots import select

    fig = plt.figure(figsize=(10, 5))
    strains = chains["strain"].values
    for k, e in enumerate((strains[0], strains[-1])):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        snap = select(snaps, sample=sample, strain=float(e))
        li, lj = links_of(chains, sample, float(e))
        cid = chains["chain_id"].sel(sample=sample).isel(strain=int(np.argmin(np.abs(strains - e)))).values
        cell = snap["wall_position"].values.reshape(3, 2) if snaps.attrs.get("boundary") == "periodic" else None
        plot_chains_3d(snap["position"].values, li, lj, cid, ax=ax, title=f"{sample}, |eps_zz| = {e * 100:.0f} %", cell=cell)
    fig.tight_layout()
    return _save(fig, path)


FOOTER: str | None = None
"""A line written at the bottom of every figure saved here (the study sets it to the boundary mode)."""


def _save(fig, path):
    if path is not None:
        extra = {}
        if FOOTER:
            # hung below everything drawn (the canvas' edge, or a label that runs past it), and the
            # saved image's tight box grown to take it: the footer never sits on an axis label
            low = fig.get_tightbbox(fig.canvas.get_renderer()).y0 / fig.get_figheight()
            fig.text(0.995, min(0.0, low), FOOTER, ha="right", va="top", fontsize=7, color="0.35")
            extra = {"bbox_inches": "tight", "pad_inches": 0.06}
        fig.savefig(path, dpi=110, **extra)
        plt.close(fig)
    return fig


# ---------------------------------------------------------------------------------------------
# autocorrelation (Figs. 8-9)

def plot_autocorrelation(ac: xr.Dataset, sample: str, axis: str, *, phase: str = "chained", strains=None, ax=None):
    """Fig. 8 panel: C~ along ``axis`` with its exponential fit and L' for a few strains."""
    ax = ax or plt.gca()
    d = ac.sel(sample=sample, phase=phase, axis=axis)
    strains = d["strain"].values if strains is None else strains
    h = ac["lag_normalized"].values
    for k, e in enumerate(strains):
        dd = d.sel(strain=e, method="nearest")
        line, = ax.plot(h, dd["autocorrelation"], color=f"C{k}", label=f"{float(e) * 100:.0f} %: L' = "
                        f"{float(dd['autocorrelation_length_normalized']):.2f}" + ("" if int(dd["fit_ok"]) else " (fit flagged)"))
        Ln = float(dd["autocorrelation_length_normalized"]) / (2 * np.pi ** (1 / 3))
        if np.isfinite(Ln):
            ax.plot(h, np.exp(-h / Ln), "--", color=line.get_color(), lw=0.8)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel(r"$h / r_{mean}$")
    ax.set_ylabel(rf"$\tilde C$ along $e_{axis}$ ({phase})")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return ax


def fig8(ac: xr.Dataset, sample: str = "dense", path=None):
    """Fig. 8: the autocorrelation along x and z of ``sample`` at up to four strains, with the
    exponential fits (:func:`plot_autocorrelation`)."""
    strains = ac["strain"].values
    pick = strains[np.linspace(0, len(strains) - 1, min(4, len(strains))).astype(int)]
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for ax, a in zip(axs, ("x", "z")):
        plot_autocorrelation(ac, sample, a, strains=pick, ax=ax)
    fig.suptitle(f"{sample} sample (dashed: exponential fits)")
    fig.tight_layout()
    return _save(fig, path)


def fig9(ac: xr.Dataset, path=None):
    """Fig. 9: L'_x, L'_y, L'_z / r_mean vs |eps_zz| per sample, one panel per phase."""
    phases = [str(p) for p in ac["phase"].values]
    fig, axs = plt.subplots(1, len(phases), figsize=(5.5 * len(phases), 4), squeeze=False)
    marks = {"x": "o", "y": "s", "z": "^"}
    for ax, ph in zip(axs[0], phases):
        for k, s in enumerate(ac["sample"].values):
            for a in ("x", "y", "z"):
                d = ac.sel(sample=s, phase=ph, axis=a)
                ok = d["fit_ok"].values.astype(bool)
                y = np.where(ok, d["autocorrelation_length_normalized"].values, np.nan)
                ax.plot(ac["strain"].values * 100, y, marker=marks[a], ms=3, color=_color(str(s), k),
                        ls="-" if a == "z" else ":", label=f"{s} {a}")
        ax.set_xlabel(r"$|\varepsilon_{zz}|$ [%]")
        ax.set_ylabel(r"$L'_i / r_{mean}$")
        ax.set_title(f"{ph} (flagged fits omitted)")
        ax.grid(alpha=0.3)
    axs[0][0].legend(fontsize=6, ncol=3)
    fig.tight_layout()
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------
# pore network, flow and paths (Figs. 11, 12, 14, 15)

def plot_radius_pdfs(pdfs: xr.Dataset, *, ax=None, lw: float = 1.5, alpha: float = 1.0, label_suffix: str = "",
                     modes: bool = True):
    """Fig. 12 panel: PDFs of pore, constriction, grain and non-chained grain radius (r / r_mean);
    with ``modes``, a triangle marks the most probable pore and constriction radii
    (``radius_mode``, where the dataset has it)."""
    ax = ax or plt.gca()
    colors = {"pore": "tab:blue", "constriction": "tab:red", "grain": "k", "non_chained_grain": "tab:green"}
    x = pdfs["bin_centre"].values
    for q in pdfs["quantity"].values:
        y = pdfs["radius_pdf"].sel(quantity=q).values
        ax.plot(x, y, color=colors.get(str(q), None), lw=lw, alpha=alpha,
                ls="--" if "grain" in str(q) else "-", label=f"{q}{label_suffix}")
        if modes and "radius_mode" in pdfs and "grain" not in str(q):  # the most probable radius (network.density_mode)
            m = float(pdfs["radius_mode"].sel(quantity=q))
            if np.isfinite(m):
                ax.plot([m], [np.interp(m, x, y)], "v", color=colors.get(str(q), None), alpha=alpha, ms=5)
    ax.set_xlabel(r"$r / r_{mean}$")
    ax.set_ylabel("probability density")
    ax.grid(alpha=0.3)
    return ax


def plot_constrictions_3d(net: xr.Dataset, *, threshold: float = 0.0, ax=None, max_points: int = 20000):
    """Fig. 11 panel: constriction centres above ``threshold`` r_mean, size and colour by radius."""
    if ax is None:
        ax = plt.figure().add_subplot(projection="3d")
    rm = float(net.attrs["r_mean"])
    r = net["constriction_radius"].values / rm
    cp = net["constriction_pores"].values
    core = net["pore_in_core"].values.astype(bool)
    inner = (cp >= 0).all(1)
    inner[inner] = core[cp[inner, 0]] & core[cp[inner, 1]]  # core constrictions only: hull slivers are huge
    m = inner & (r > threshold)
    x = net["constriction_position"].values[m]
    rr = r[m]
    if x.shape[0] > max_points:
        keep = np.random.default_rng(0).choice(x.shape[0], max_points, replace=False)
        x, rr = x[keep], rr[keep]
    sc = ax.scatter(x[:, 0] / rm, x[:, 1] / rm, x[:, 2] / rm, s=1 + 12 * rr, c=rr, cmap="viridis", vmin=0, vmax=1.0)
    ax.set_xlabel("x / r_mean")
    ax.set_ylabel("y / r_mean")
    ax.set_zlabel("z / r_mean")
    ax.set_title(f"core constrictions > {threshold:g} r_mean ({m.sum()})", fontsize=9)
    return ax, sc


def fig11(net: xr.Dataset, path=None):
    """Fig. 11: the constrictions of one network in 3-D, those above 0, 0.3 and 0.5 r_mean
    (:func:`plot_constrictions_3d`), coloured by r_c / r_mean."""
    fig = plt.figure(figsize=(14, 4.5))
    sc = None
    for k, t in enumerate((0.0, 0.3, 0.5)):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        ax, sc = plot_constrictions_3d(net, threshold=t, ax=ax)
    if sc is not None:
        fig.colorbar(sc, ax=fig.axes, shrink=0.6, label=r"$r_c / r_{mean}$")
    return _save(fig, path)


def fig12(pdfs_by_sample: dict, path=None):
    """Fig. 12: one panel per sample; ``pdfs_by_sample[name]`` is a list of (strain, pdf Dataset)."""
    names = list(pdfs_by_sample)
    fig, axs = plt.subplots(1, len(names), figsize=(5 * len(names), 4), squeeze=False)
    for ax, name in zip(axs[0], names):
        items = pdfs_by_sample[name]
        for k, (e, pdf) in enumerate(items):
            w = 0.6 + 2.4 * k / max(len(items) - 1, 1)
            ends = k in (0, len(items) - 1)  # the labelled first and last strains, with their modes
            plot_radius_pdfs(pdf, ax=ax, lw=w, alpha=0.8, label_suffix=f" {e * 100:.0f}%" if ends else "", modes=ends)
        handles, labels = ax.get_legend_handles_labels()
        keep = [(h, l) for h, l in zip(handles, labels) if l and "%" in l]
        if keep:
            ax.legend(*zip(*keep), fontsize=6)
        ax.set_title(f"{name} (line width grows with strain)")
        ax.set_xlim(0, 2)
    fig.tight_layout()
    return _save(fig, path)


def fig14(net: xr.Dataset, paths: xr.Dataset, pressure: np.ndarray, box: np.ndarray, *, n_paths: int = 60, seed: int = 0,
          path=None, flow: xr.Dataset | None = None):
    """Fig. 14: random paths for the smallest radius, coloured by the constriction radius crossed
    (a periodic network needs its ``flow`` Dataset: the pressure jump across the face)."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    x = net["pore_position"].values
    rm = float(net.attrs["r_mean"])
    start = paths["start_pore"].values
    steps = paths["n_steps"].isel(radius=0).values
    rng = np.random.default_rng(seed)
    moving = np.flatnonzero(steps > 0)
    pick = rng.choice(moving, min(n_paths, moving.size), replace=False) if moving.size else []
    from .paths import next_links

    if flow is None:
        if net.attrs.get("boundary") == "periodic":
            raise ValueError("fig14 of a periodic network needs flow= (the pressure jump across the periodic face)")
        flow = xr.Dataset({"pore_pressure": ("pore", np.asarray(pressure, float))}, attrs={"dp": 0.0, "axis": "x"})
    succ, step, crossed = next_links(net, flow, paths["radius"].values[:1], rule=paths.attrs.get("rule", "default"),
                                     return_radius=True)
    succ, step, crossed = succ[0], step[0], crossed[0]
    segs, cols = [], []
    for s in pick:  # unwrapped: a path through a periodic face carries on outside the cell
        cur = start[s]
        at = x[cur].copy()
        for _ in range(int(min(steps[s], 2000))):
            nx = succ[cur]
            segs.append([at.copy(), at + step[cur]])
            cols.append(crossed[cur] / rm)
            at = at + step[cur]
            cur = nx
    if segs:
        lc = Line3DCollection(np.array(segs), array=np.array(cols), cmap="plasma", linewidths=1.5)
        ax.add_collection3d(lc)
        fig.colorbar(lc, ax=ax, shrink=0.6, label=r"$r_c / r_{mean}$")
    b = np.asarray(box).reshape(3, 2)
    _draw_box(ax, b)
    if segs:  # periodic paths leave the cell: show all of them
        pts = np.array(segs).reshape(-1, 3)
        b = np.stack([np.minimum(b[:, 0], pts.min(0)), np.maximum(b[:, 1], pts.max(0))], 1)
    ax.set_xlim(*b[0])
    ax.set_ylim(*b[1])
    ax.set_zlim(*b[2])
    per = " (periodic cell, paths unwrapped)" if net.attrs.get("boundary") == "periodic" else ""
    ax.set_title(f"{len(pick)} paths, r = {float(paths['radius_normalized'][0]):g} r_mean (flow along +x){per}", fontsize=9)
    return _save(fig, path)


def _draw_box(ax, b):
    import itertools

    for s, e in itertools.combinations(list(itertools.product(*b)), 2):
        if np.sum(np.abs(np.array(s) - np.array(e)) > 0) == 1:
            ax.plot(*zip(s, e), color="0.5", lw=0.6)


def plot_travel(paths_by_strain: list, ax=None, *, grain_range=(0.18, 1.82), min_paths: int = 30):
    """Fig. 15 panel: D-bar / r_mean (solid) and T-bar (dashed, right axis) vs r / r_mean; line
    width grows with strain; the grains' radius range shaded. Radii whose means rest on fewer
    than ``min_paths`` non-percolating paths are not drawn (small radii percolate from almost
    every core pore, so their means are noise)."""
    ax = ax or plt.gca()
    ax2 = ax.twinx()
    masked = False
    kept = "non-percolating"
    for k, (e, pa) in enumerate(paths_by_strain):
        if getattr(pa, "attrs", {}).get("boundary") == "periodic":
            kept = "uncapped"
        w = 0.6 + 2.4 * k / max(len(paths_by_strain) - 1, 1)
        D = np.asarray(pa["mean_travel_distance_normalized"], float)
        T = np.asarray(pa["mean_tortuosity"], float)
        if "n_non_percolating" in pa:
            few = np.asarray(pa["n_non_percolating"]) < min_paths
            masked |= bool(few.any())
            D, T = np.where(few, np.nan, D), np.where(few, np.nan, T)
        ax.plot(pa["radius_normalized"], D, "-", color="tab:blue", lw=w,
                label=f"{e * 100:.0f} %" if k in (0, len(paths_by_strain) - 1) else None)
        ax2.plot(pa["radius_normalized"], T, "--", color="tab:red", lw=w)
    ax.axvspan(grain_range[0], min(grain_range[1], 0.6), color="0.9", zorder=0)
    ax.set_xlabel(r"$r / r_{mean}$" + (f"  (gaps: < {min_paths} {kept} paths)" if masked else ""))
    ax.set_ylabel(r"$\bar D / r_{mean}$ (solid)")
    ax2.set_ylabel(r"$\bar T$ (dashed)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return ax


def fig15(paths_by_sample: dict, path=None, *, min_paths: int = 30):
    """Fig. 15: one :func:`plot_travel` panel per sample (``paths_by_sample[name]``: its list of
    paths Datasets by strain); radii whose means rest on fewer than ``min_paths`` paths are not
    drawn."""
    names = list(paths_by_sample)
    fig, axs = plt.subplots(1, len(names), figsize=(5.2 * len(names), 4), squeeze=False)
    for ax, n in zip(axs[0], names):
        plot_travel(paths_by_sample[n], ax=ax, min_paths=min_paths)
        ax.set_title(n)
    fig.tight_layout()
    return _save(fig, path)


def plot_pressure_slice(net: xr.Dataset, flow: xr.Dataset, *, axis: str = "y", width: float = 2.0, ax=None):
    """Pore pressures of the pores within ``width`` r_mean of the mid-plane normal to ``axis``
    (a sanity view of the flow field: the pressure should fall smoothly along the flow axis)."""
    ax = ax or plt.gca()
    a = "xyz".index(axis)
    x = net["pore_position"].values
    p = flow["pore_pressure"].values
    box = np.asarray(net.attrs["box"]).reshape(3, 2)
    mid = box[a].mean()
    rm = float(net.attrs["r_mean"])
    inside = (np.abs(x - box.mean(1)) <= (box[:, 1] - box[:, 0]) / 2).all(1)
    m = np.isfinite(p) & inside & (np.abs(x[:, a] - mid) < width * rm)
    h, v = [k for k in range(3) if k != a]
    sc = ax.scatter(x[m, h] / rm, x[m, v] / rm, c=p[m], s=6, cmap="coolwarm")
    plt.colorbar(sc, ax=ax, label="pore pressure [Pa]")
    ax.set_xlabel(f"{'xyz'[h]} / r_mean")
    ax.set_ylabel(f"{'xyz'[v]} / r_mean")
    ax.set_aspect("equal")
    ax.set_title(f"pressure on the slice |{axis} - mid| < {width:g} r_mean ({flow.attrs.get('conductance', '')})", fontsize=9)
    return ax


def plot_chain_definitions(variants: dict, ax=None):
    """Chained fraction vs strain under several chain definitions; ``variants[label]`` is a chains Dataset."""
    ax = ax or plt.gca()
    for k, (label, ch) in enumerate(variants.items()):
        y = ch["chained_fraction"].mean("sample").values * 100
        ax.plot(ch["strain"].values * 100, y, "o-" if "quasi" in label else "s--", ms=3, color=f"C{k}", label=label)
    ax.set_xlabel(r"$|\varepsilon_{zz}|$ [%]")
    ax.set_ylabel("chained particles [%] (mean over samples)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return ax
