#!/usr/bin/env python
"""How small may a periodic sample be? Periodic studies of several sizes against a walled one.

    python workflows/periodic_comparison.py --walled DIR --periodic DIR [DIR ...] --out docs/periodic
                                            [--times times.json]

``--periodic`` also takes an earlier ``comparison.json``: its stored periodic summaries are compared
with a new walled study (as docs/periodic was after the DEM model 2 fix).

Every directory is a finished study (``run_all.py``: DEM, analyses). For each sample present in
the walled study and in a periodic one, the report compares the chained fraction, the chained
autocorrelation lengths L'_i, the pore and constriction radius PDFs, D-bar(r) and q, at the start
and at the end of the test, and gives the run times (DEM wall times from the products; total
and preparation wall times from ``--times``, a JSON ``{directory: {"total": s, "preparation": s,
"analyses": s}}``, where given: products written before the preparation recorded its wall time
lack it, and the analysis timings of an MPI run lack the networks). Writes
``report.md``, ``comparison.json`` and ``periodic_vs_walled.png`` to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import xarray as xr

MIN_PATHS = 30
HORIZON = 20.0  # r_mean: the Kaplan-Meier restricted mean E[min(D, H)] of the travel distance


def km_travel(d: Path, sample: str, strain: float) -> tuple[np.ndarray, np.ndarray]:
    """Kaplan-Meier restricted mean travel distance / r_mean per radius, from one snapshot's paths."""
    from mesoscales.paths import restricted_mean

    pa = xr.load_dataset(d / "network" / f"paths_{sample}_{strain:.3f}.nc")
    rm = float(pa.attrs["r_mean"])
    m, _ = restricted_mean(pa["travel_distance"].values, pa["percolating"].values.astype(bool), HORIZON * rm)
    return pa["radius_normalized"].values, m / rm


def _attr_float(ds: xr.Dataset, key: str) -> float:
    try:
        return float(json.loads(ds.attrs[key]) if isinstance(ds.attrs[key], str) else ds.attrs[key])
    except (KeyError, ValueError, TypeError):
        return float("nan")


def run_all_log(path: Path) -> tuple[str | None, float]:
    """The command and the elapsed seconds at the last line of a ``run_all.py`` log (lines
    ``DATE TIME [  123.4 s] message``, the first message the command); (None, nan) where the
    file is missing or has no such lines."""
    import re

    pat = re.compile(r"^\S+ \S+ \[\s*([0-9.]+) s\] (.*)$")
    try:
        rows = [m.groups() for m in map(pat.match, path.read_text().splitlines()) if m]
    except OSError:
        return None, float("nan")
    if not rows:
        return None, float("nan")
    cmd = rows[0][1].strip()
    return (cmd if cmd.startswith("run_all") else None), float(rows[-1][0])


def _minutes(seconds: float) -> str:
    """``seconds`` in minutes for a table cell; '-' where it is not known."""
    return f"{seconds / 60:.1f}" if np.isfinite(seconds) else "-"


def load_study(d: Path) -> dict:
    """The products of one study and its per-sample key numbers."""
    from mesoscales.dem.study import open_macro
    from mesoscales.network import radius_modes

    chains = xr.load_dataset(d / "chains.nc")
    ac = xr.load_dataset(d / "autocorr.nc")
    stats = xr.load_dataset(d / "network_stats.nc")
    paths = xr.load_dataset(d / "paths.nc")
    macro = open_macro(d)
    prep = xr.load_dataset(d / "preparation.nc")
    modes = radius_modes(stats).isel(strain=0)
    out = {"dir": str(d), "boundary": chains.attrs.get("boundary", "walls"), "n": int(chains.sizes["particle"]),
           "prep_s": _attr_float(prep, "dem_wall_time_s"), "samples": {}}
    out["command"], out["total_s"] = run_all_log(d / "run_all.log")
    timings = json.loads((d / "analysis_timings.json").read_text()) if (d / "analysis_timings.json").exists() else {}
    out["analysis_s"] = float(sum(timings.values())) if timings else float("nan")
    for s in [str(v) for v in chains["sample"].values]:
        cf = chains["chained_fraction"].sel(sample=s)
        L = ac["autocorrelation_length_normalized"].sel(sample=s, phase="chained")
        pdf = stats["radius_pdf"].sel(sample=s)
        m = paths.sel(sample=s)
        D = m["mean_travel_distance_normalized"].where(m["n_non_percolating"] >= MIN_PATHS)
        mac = macro.sel(sample=s)
        ok = np.isfinite(mac["axial_strain"].values)
        k = int(list(prep["sample"].values).index(s))
        row = {
            "void_ratio": float(prep["core_void_ratio"].values[k]),
            "strain": chains["strain"].values.tolist(),
            "chained_fraction": cf.values.tolist(),
            "L_prime": L.values.tolist(),  # (strain, axis)
            "pdf_pore": pdf.sel(quantity="pore").isel(strain=0).values.tolist(),
            "pdf_constriction": pdf.sel(quantity="constriction").isel(strain=0).values.tolist(),
            "pore_mode": float(modes.sel(sample=s, quantity="pore")),
            "constriction_mode": float(modes.sel(sample=s, quantity="constriction")),
            "radius": m["radius_normalized"].values.tolist(),
            "D_bar": D.isel(strain=0).values.tolist(),
            "D_bar_end": D.isel(strain=-1).values.tolist(),
            "eps_q": mac["axial_strain"].values[ok].tolist(),
            "q": mac["deviatoric_stress"].values[ok].tolist(),
            "triaxial_s": _attr_float(xr.load_dataset(d / f"macro_{s}.nc"), "dem_wall_time_s"),
        }
        strains = chains["strain"].values
        row["km"] = km_travel(d, s, float(strains[0]))[1].tolist()
        row["km_end"] = km_travel(d, s, float(strains[-1]))[1].tolist()
        row["D_bar_max"] = float(np.nanmax(row["D_bar"])) if np.isfinite(row["D_bar"]).any() else float("nan")
        row["q_peak"] = float(np.max(row["q"]))
        out["samples"][s] = row
    out["bin_centre"] = stats["bin_centre"].values.tolist()
    return out


def _q_late(row: dict) -> float:
    """Mean q over 10-20 % axial strain (the critical state) [Pa]."""
    e, q = np.asarray(row["eps_q"]), np.asarray(row["q"])
    return float(q[(e >= 0.1) & (e <= 0.2)].mean())


def _rel(a: float, b: float) -> float:
    return float(a / b - 1) if np.isfinite(a) and np.isfinite(b) and b != 0 else float("nan")


def compare(walled: dict, periodic: list[dict]) -> dict:
    """Relative differences of the key numbers of every periodic study from the walled one."""
    rows = []
    for st in periodic:
        for s, p in st["samples"].items():
            w = walled["samples"].get(s)
            if w is None:
                continue
            Lp0, Lw0 = np.nanmean(p["L_prime"][0]), np.nanmean(w["L_prime"][0])
            Lpz, Lwz = p["L_prime"][-1][2], w["L_prime"][-1][2]
            # D-bar(r) over the radii where both are defined (r >= 0.2 r_mean: the small-r means rest
            # on the few paths that stop before leaving the core or reaching the cap)
            r = np.asarray(p["radius"])
            a, b = np.asarray(p["D_bar"], float), np.asarray(w["D_bar"], float)
            sel = (r >= 0.2) & np.isfinite(a) & np.isfinite(b)
            dbar = float(np.sqrt(np.mean((a[sel] - b[sel]) ** 2)) / np.mean(b[sel])) if sel.any() else float("nan")
            ka, kb = np.asarray(p["km"]), np.asarray(w["km"])
            km = float(np.sqrt(np.mean((ka - kb) ** 2)) / np.mean(kb))
            kae, kbe = np.asarray(p["km_end"]), np.asarray(w["km_end"])
            km_end = float(np.sqrt(np.mean((kae - kbe) ** 2)) / np.mean(kbe))
            rows.append({
                "n": st["n"], "sample": s, "void_ratio": p["void_ratio"], "walled_void_ratio": w["void_ratio"],
                "chained_fraction_0": p["chained_fraction"][0], "walled_chained_fraction_0": w["chained_fraction"][0],
                "chained_fraction_end": p["chained_fraction"][-1], "walled_chained_fraction_end": w["chained_fraction"][-1],
                "L_prime_0": Lp0, "walled_L_prime_0": Lw0, "L_prime_z_end": Lpz, "walled_L_prime_z_end": Lwz,
                "pore_mode": p["pore_mode"], "walled_pore_mode": w["pore_mode"],
                "constriction_mode": p["constriction_mode"], "walled_constriction_mode": w["constriction_mode"],
                "pdf_l1_pore": float(np.sum(np.abs(np.subtract(p["pdf_pore"], w["pdf_pore"])))
                                     * np.diff(walled["bin_centre"][:2])[0] / 2),
                "pdf_l1_constriction": float(np.sum(np.abs(np.subtract(p["pdf_constriction"], w["pdf_constriction"])))
                                             * np.diff(walled["bin_centre"][:2])[0] / 2),
                "D_bar_rel_rms": dbar, "D_bar_max": p["D_bar_max"], "walled_D_bar_max": w["D_bar_max"],
                "km_rel_rms": km, "km_rel_rms_end": km_end, "km_0": float(p["km"][0]), "walled_km_0": float(w["km"][0]),
                "km_02": float(np.interp(0.2, r, p["km"])), "walled_km_02": float(np.interp(0.2, r, w["km"])),
                "q_peak": p["q_peak"], "walled_q_peak": w["q_peak"], "q_cs": _q_late(p), "walled_q_cs": _q_late(w),
                "err_chained_fraction_0": _rel(p["chained_fraction"][0], w["chained_fraction"][0]),
                "err_L_prime_0": _rel(Lp0, Lw0), "err_L_prime_z_end": _rel(Lpz, Lwz),
                "triaxial_s": p["triaxial_s"],
            })
    return {"rows": rows}


def figure(walled: dict, periodic: list[dict], path: Path, sample: str = "medium") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(2, 3, figsize=(15, 8.5))
    x = np.asarray(walled["bin_centre"])
    cmap = plt.get_cmap("viridis")
    studies = [(f"periodic N = {st['n']}", st, cmap(0.15 + 0.7 * k / max(len(periodic) - 1, 1)), "-")
               for k, st in enumerate(periodic)]
    studies.append((f"walled N = {walled['n']} (core)", walled, "k", "--"))
    for lab, st, col, ls in studies:
        row = st["samples"].get(sample)
        if row is None:
            continue
        e = 100 * np.asarray(row["strain"])
        axs[0, 0].plot(e, 100 * np.asarray(row["chained_fraction"]), ls, color=col, label=lab)
        Lp = np.asarray(row["L_prime"])
        axs[0, 1].plot(e, Lp[:, 2], ls, color=col, label=f"{lab}: z")
        axs[0, 1].plot(e, Lp[:, :2].mean(1), ls, color=col, alpha=0.45, lw=1)
        axs[0, 2].plot(x, row["pdf_pore"], ls, color=col, label=f"{lab}")
        axs[0, 2].plot(x, row["pdf_constriction"], ls, color=col, lw=1)
        axs[1, 0].plot(row["radius"], row["km"], ls, color=col, lw=2, label=lab)
        axs[1, 0].plot(row["radius"], row["D_bar"], ls, color=col, lw=0.8, alpha=0.5)
        axs[1, 1].plot(100 * np.asarray(row["eps_q"]), np.asarray(row["q"]) / 1e3, ls, color=col, lw=1, label=lab)
    axs[0, 0].set(xlabel=r"$|\varepsilon_{zz}|$ [%]", ylabel="chained fraction [%]", title=f"{sample}: chained fraction")
    axs[0, 1].set(xlabel=r"$|\varepsilon_{zz}|$ [%]", ylabel=r"$L'_i / r_{mean}$ (chained)",
                  title=r"$L'_z$ (bold) and mean of $L'_x, L'_y$ (faint)")
    axs[0, 2].set(xlabel=r"$r / r_{mean}$", ylabel="PDF", xlim=(0, 1.5),
                  title="pore (bold) and constriction (thin) radius PDFs, 0 %")
    axs[1, 0].set(xlabel=r"$r / r_{mean}$", ylabel=r"travel distance / $r_{mean}$",
                  title=rf"0 %: KM E[min(D, {HORIZON:g} $r_{{mean}}$)] (bold), $\bar D$ (faint)", ylim=(0, 35))
    axs[1, 1].set(xlabel=r"$|\varepsilon_{zz}|$ [%]", ylabel="q [kPa]", title=f"{sample}: deviatoric stress")
    for ax in axs.ravel()[:5]:
        ax.grid(alpha=0.3)
    axs[0, 0].legend(fontsize=7)
    axs[1, 1].legend(fontsize=7)
    # the speed-accuracy answer: error of the key numbers vs size, and the time
    cmp = compare(walled, periodic)["rows"]
    ax = axs[1, 2]
    keys = (("err_chained_fraction_0", "chained fraction, 0 %", "o"), ("err_L_prime_0", "L' (mean), 0 %", "s"),
            ("err_L_prime_z_end", "L'_z, end", "^"), ("km_rel_rms", "KM travel E[min(D, H)] rms, 0 %", "D"),
            ("D_bar_rel_rms", r"$\bar D(r)$ rms, r $\geq$ 0.2 (censoring-dependent)", "v"))
    for c, (key, lab, mk) in enumerate(keys):
        for s, ls in (("loose", ":"), ("medium", "-"), ("dense", "--")):
            pts = sorted((r["n"], abs(r[key])) for r in cmp if r["sample"] == s and np.isfinite(r[key]))
            if pts:
                ax.plot(*zip(*pts), ls, marker=mk, color=f"C{c}", label=lab if s == "medium" else None)
    ax.set(xscale="log", yscale="log", ylim=(1e-3, 5), xlabel="periodic sample size N",
           ylabel="|relative difference| from the walled sample", title="how small may a periodic sample be")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6.5, title="solid: medium, dotted: loose, dashed: dense", title_fontsize=6.5, loc="upper right")
    ax2 = ax.twinx()
    per_n: dict[int, list[float]] = {}
    for st in periodic:  # one size may come in several directories (samples run separately)
        per_n.setdefault(st["n"], []).extend(r["triaxial_s"] for r in st["samples"].values())
    tn = sorted((n, float(np.mean(v)) / 60) for n, v in per_n.items())
    ax2.plot(*zip(*tn), "k-", marker="x", alpha=0.5)
    ax2.set_ylabel("triaxial wall time per sample [min] (black x)")
    fig.suptitle(f"periodic cells against the walled N = {walled['n']} samples (walled: core boxes)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(walled: dict, periodic: list[dict], out: Path, times: dict) -> Path:
    cmp = compare(walled, periodic)
    lines = ["# Periodic cells vs the walled paper samples", "",
             f"Walled reference: `{walled['dir']}` (N = {walled['n']}, analyses in the core boxes). Periodic: "
             + ", ".join(f"`{st['dir']}` (N = {st['n']})" for st in periodic) + ".", "",
             "Each periodic sample is prepared to the walled sample's *core* void ratio (the walled analyses only "
             "see the core). Differences are periodic / walled - 1.", "",
             "| N | sample | e (periodic / walled core) | chained fraction 0 % | chained fraction end | L'/r_mean 0 % (mean) "
             "| L'_z/r_mean end | pore / constriction mode | PDF L1 distance pore / constriction "
             f"| KM E[min(D, {HORIZON:g})]/r_mean at r = 0 / 0.2 | KM rms diff 0 % / end | D-bar rms diff (r >= 0.2) "
             "| max D-bar/r_mean | q peak [kPa] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in cmp["rows"]:
        lines.append(
            f"| {r['n']} | {r['sample']} | {r['void_ratio']:.3f} / {r['walled_void_ratio']:.3f} | "
            f"{100 * r['chained_fraction_0']:.1f} / {100 * r['walled_chained_fraction_0']:.1f} % | "
            f"{100 * r['chained_fraction_end']:.1f} / {100 * r['walled_chained_fraction_end']:.1f} % | "
            f"{r['L_prime_0']:.2f} / {r['walled_L_prime_0']:.2f} | {r['L_prime_z_end']:.2f} / {r['walled_L_prime_z_end']:.2f} | "
            f"{r['pore_mode']:.2f}, {r['constriction_mode']:.2f} / {r['walled_pore_mode']:.2f}, {r['walled_constriction_mode']:.2f} | "
            f"{r['pdf_l1_pore']:.3f} / {r['pdf_l1_constriction']:.3f} | "
            f"{r['km_0']:.1f}, {r['km_02']:.1f} / {r['walled_km_0']:.1f}, {r['walled_km_02']:.1f} | "
            f"{100 * r['km_rel_rms']:.0f} / {100 * r['km_rel_rms_end']:.0f} % | {100 * r['D_bar_rel_rms']:.0f} % | "
            f"{r['D_bar_max']:.1f} / {r['walled_D_bar_max']:.1f} | {r['q_peak'] / 1e3:.0f} / {r['walled_q_peak'] / 1e3:.0f} |")
    lines += ["", "PDF L1 distance: half the integral of |PDF_periodic - PDF_walled| (0: identical, 1: disjoint). "
              "KM: the Kaplan-Meier restricted mean travel distance, which counts the paths censored by the core "
              "boundary (walled) or the travel cap (periodic); D-bar, the mean over the uncensored paths, depends on "
              "where the censoring happens (the periodic cap is 3 cell lengths, so it grows with N), which is why "
              "D-bar differs by 100-400 % while KM agrees.", "",
              "## Largest difference from the walled samples, per size (over the samples)", "",
              "| N | chained fraction 0 % | L' 0 % | L'_z end | KM travel 0 % / end | PDF L1 pore / constriction |",
              "|---|---|---|---|---|---|"]
    for n in sorted({r["n"] for r in cmp["rows"]}):
        rr = [r for r in cmp["rows"] if r["n"] == n]

        def worst(key):
            return max(abs(r[key]) for r in rr)
        lines.append(f"| {n} | {100 * worst('err_chained_fraction_0'):.0f} % | {100 * worst('err_L_prime_0'):.0f} % | "
                     f"{100 * worst('err_L_prime_z_end'):.0f} % | {100 * worst('km_rel_rms'):.0f} / {100 * worst('km_rel_rms_end'):.0f} % | "
                     f"{worst('pdf_l1_pore'):.3f} / {worst('pdf_l1_constriction'):.3f} |")
    qd = [r["q_peak"] / r["walled_q_peak"] - 1 for r in cmp["rows"]]
    qc = [r["q_cs"] / r["walled_q_cs"] - 1 for r in cmp["rows"]]
    lines += ["", f"q, periodic / walled - 1, over every row: {100 * min(qc):+.0f} to {100 * max(qc):+.0f} % in the mean "
              f"over 10-20 % strain (the critical state), {100 * min(qd):+.0f} to {100 * max(qd):+.0f} % in the peak (the "
              "raw maximum, which carries each sample's fluctuations). The two boundary models measure "
              "the stress independently (pair virial of the cell; wall forces over the wall areas). Until DEM model 2 "
              "(mesoscales 0.2.0) the walled q was about twice the periodic one, because Cundall damping, acting on "
              "the pair forces alone, damped the spheres on a moving wall by 0.2 x their wall load (README, Damping; "
              "the periodic cell has no walls and was not affected). What remains is not explained here; candidates: the "
              "walled box's wall layers (its stress is the whole box's, its analyses the core's), the walled preset's "
              "density scaling (4) against none in the periodic one.", "",
              "## Run times (2 cores)", "",
              "The studies may have run on different machines (the machines lent to sessions differ by up to 2x in "
              "speed). Periodic studies: one process (the other core busy with another job for most of the time). The walled "
              "study: " + (f"`{walled['command']}`" if walled.get("command") else "as its report says") + ". Totals from "
              "`--times` or the study's run_all.log ('-': neither has one). Analyses: summed over worker processes.", "",
              "| study | N | preparation [min] | triaxial per sample [min] | analyses [min] | total [min] |",
              "|---|---|---|---|---|---|"]
    for st in [*periodic, walled]:
        tri = [r["triaxial_s"] for r in st["samples"].values()]
        t = times.get(st["dir"], {})
        tot = float(t.get("total", st.get("total_s", float("nan"))))
        prep = st["prep_s"] if np.isfinite(st["prep_s"]) else float(t.get("preparation", float("nan")))
        ana = float(t.get("analyses", st["analysis_s"]))  # (the timings file of an MPI run lacks the networks)
        tri_s = float(np.mean(tri)) if tri and np.all(np.isfinite(tri)) else float("nan")
        lines.append(f"| {st['boundary']} | {st['n']} | {_minutes(prep)} | {_minutes(tri_s)} | "
                     f"{_minutes(ana)} | {_minutes(tot)} |")
    lines += ["", "![comparison](periodic_vs_walled.png)", ""]
    p = out / "report.md"
    from mesoscales.io import atomic_write_text

    atomic_write_text(p, "\n".join(lines) + "\n")
    atomic_write_text(out / "comparison.json", json.dumps({"walled": walled, "periodic": periodic, **cmp}, indent=1))
    return p


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--walled", required=True, help="finished walled study")
    ap.add_argument("--periodic", nargs="+", required=True,
                    help="finished periodic studies, or an earlier comparison.json (its periodic summaries)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--times", help="JSON {directory: total wall seconds}")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    walled = load_study(Path(args.walled))
    if walled["boundary"] != "walls":
        print(f"periodic_comparison: error: {args.walled} is a {walled['boundary']} study, not a walled one", file=sys.stderr)
        return 2
    periodic = []
    for d in args.periodic:
        if d.endswith(".json"):  # the stored summaries of an earlier comparison (its comparison.json)
            periodic += json.loads(Path(d).read_text())["periodic"]
        else:
            periodic.append(load_study(Path(d)))
    periodic.sort(key=lambda st: st["n"])
    bad = [st["dir"] for st in periodic if st["boundary"] != "periodic"]
    if bad:
        print(f"periodic_comparison: error: not periodic studies: {', '.join(bad)}", file=sys.stderr)
        return 2
    times = json.loads(Path(args.times).read_text()) if args.times else {}
    figure(walled, periodic, out / "periodic_vs_walled.png")
    print(report(walled, periodic, out, times))
    return 0


if __name__ == "__main__":
    sys.exit(main())
