#!/usr/bin/env python
"""Speed-accuracy charts: for each method with a cost knob, the error against run time on the same data.

    python benchmarks/speed_accuracy.py dem [--n 300]          # DEM knobs on one prepared sample
                                                               # (results/ holds --n 2000: ~15 min)
    python benchmarks/speed_accuracy.py analysis RESULTS_DIR   # analysis knobs on one snapshot
    python benchmarks/speed_accuracy.py size DIR [DIR ...]     # particle count (summaries of studies)

dem: the dense sample of the `ci` preset (N particles), sheared to 10 % with strain rates 10, 5, 2.5
     /s, Cundall damping 0, 0.2, 0.4, servo chunks 100, 400 steps and density scaling of the
     small spheres (mass_scaling 2, 4: time step x2, x4) and an adaptive strain rate
     (rate_control = "kinetic", between r and 4 r), each against a reference
     4x slower than the preset (rate 1.25 /s). Error: max |q - q_ref| / max q_ref over the whole
     curve after a 1 %-strain moving average (the measure of issue 8), and its rms.
analysis: the network core fraction (0.6-1.0), the conductance model (pfv, poiseuille) and the
     path rule (default, strict) on the dense sample at 0 %: what each changes in the pore and
     constriction modes, D-bar(r) and T-bar(r), and what it costs.
size: the key numbers of studies with different particle counts side by side.

Writes benchmarks/results/speed_accuracy_<part>.json and .png.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).parent / "results"


def _smooth(x, w):
    if w <= 1:
        return x
    k = np.ones(w) / w
    return np.convolve(np.pad(x, (w // 2, w - 1 - w // 2), mode="edge"), k, mode="valid")


def dem(n: int):
    from mesoscales.config import load
    from mesoscales.dem.protocol import triaxial
    from mesoscales.dem.study import run_preparation
    from mesoscales.io import read_packing_text

    over = {"sample.n_particles": n, "preparation.void_ratios": [0.78], "preparation.names": ["dense"],
            "triaxial.strain": 0.1, "triaxial.snapshot_every": 0.05, "triaxial.log_every": 0.002}
    base = load("ci", overrides=over)
    tmp = Path(tempfile.mkdtemp(prefix="speed_acc_"))
    pk = read_packing_text(run_preparation(base, tmp)["dense"])
    grid = np.arange(0, 0.1 + 1e-9, 0.002)

    def run(label, **kw):
        cfg = load("ci", overrides={**over, **kw})
        t = time.perf_counter()
        res = triaxial(pk, cfg)
        dt = time.perf_counter() - t
        q = np.interp(grid, res.records["axial_strain"], res.records["deviatoric_stress"])
        print(f"{label}: {dt:.1f} s", flush=True)
        rec = res.records
        late = rec["axial_strain"] > 0.01
        return {"label": label, "knobs": kw, "time_s": dt, "steps": res.steps, "q": q.tolist(),
                "mean_unbalanced_force_ratio": float(np.mean(rec["unbalanced_force_ratio"][late])),
                "mean_kinetic_elastic_ratio": float(np.mean(rec["kinetic_elastic_ratio"][late])),
                "median_kinetic_elastic_ratio": float(np.median(rec["kinetic_elastic_ratio"][late])),
                "mean_strain_rate": float(res.records["axial_strain"][-1] / res.records["time"][-1]),
                "mean_inertial_number": float(np.mean(rec["inertial_number"][late])),
                "q_mean_2_10": float(np.mean(rec["deviatoric_stress"][rec["axial_strain"] > 0.02]))}

    ref = run("reference: rate 1.25 /s", **{"triaxial.strain_rate": 1.25})
    rows = [run(f"rate {r:g} /s", **{"triaxial.strain_rate": r}) for r in (10.0, 5.0, 2.5)]
    rows += [run(f"Cundall {c:g}, rate 5", **{"triaxial.strain_rate": 5.0, "material.cundall_damping": c}) for c in (0.0, 0.4)]
    rows += [run("chunk 400 steps, rate 5", **{"triaxial.strain_rate": 5.0, "triaxial.chunk_steps": 400})]
    rows += [run(f"mass scaling {m:g}, rate 5", **{"triaxial.strain_rate": 5.0, "triaxial.mass_scaling": m}) for m in (2.0, 4.0)]
    # before servo_chunk: 100 steps per chunk whatever the step, i.e. a 4x longer servo interval
    rows += [run("mass scaling 4, 100-step chunks, rate 5", **{"triaxial.strain_rate": 5.0, "triaxial.mass_scaling": 4.0,
                                                               "triaxial.chunk_steps": 400})]
    # adaptive strain rate (triaxial.rate_control = "kinetic"): between rate r and 4 r, aiming at the
    # median kinetic / elastic energy ratio K that the constant rate 2 r gave (faster than 2 r where
    # the packing is quieter than that run was, slower where it is louder)
    k_med = {float(r["knobs"]["triaxial.strain_rate"]): r["median_kinetic_elastic_ratio"] for r in rows[:3]}
    for lo in (1.25, 2.5):
        target = k_med[2 * lo]
        rows += [run(f"adaptive rate {lo:g}-{4 * lo:g} /s, K target {target:.1e}",
                     **{"triaxial.strain_rate": lo, "triaxial.rate_control": "kinetic", "triaxial.max_strain_rate": 4 * lo,
                        "triaxial.kinetic_target": target})]
    w = int(round(0.01 / 0.002))
    qr = _smooth(np.array(ref["q"]), w)
    for r in rows:
        d = _smooth(np.array(r["q"]), w) - qr
        r["max_error"] = float(np.abs(d).max() / qr.max())
        r["rms_error"] = float(np.sqrt(np.mean(d**2)) / qr.max())
    res = {"cores": os.cpu_count(), "n_particles": n, "sample": "dense (ci preset targets)", "strain": 0.1,
           "preset_rate": base.triaxial.strain_rate, "reference": ref, "rows": rows,
           "error_measure": "max |q - q_ref| / max q_ref after a 1 % moving average"}
    (OUT / "speed_accuracy_dem.json").write_text(json.dumps(res, indent=1))
    plot_dem(res)


def plot_dem(res: dict) -> None:
    """The DEM knobs chart from a ``speed_accuracy_dem.json`` result (``dem --replot`` redraws it)."""
    from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter

    from mesoscales import plotting

    ref, rows, n = res["reference"], res["rows"], res["n_particles"]
    grid = np.arange(0, res["strain"] + 1e-9, 0.002)
    colors = plotting.plt.get_cmap("tab20").colors
    fig, (a1, a2) = plotting.plt.subplots(1, 2, figsize=(11, 5.2))
    a1.plot(grid * 100, np.array(ref["q"]) / 1e3, "k", lw=2, label=ref["label"])
    for k, r in enumerate(rows):
        c = colors[(2 * k) % 20 + (2 * k) // 20]
        a1.plot(grid * 100, np.array(r["q"]) / 1e3, color=c, lw=1)
        a2.loglog(r["time_s"], 100 * r["max_error"], "o", color=c, label=r["label"])
    a2.axvline(ref["time_s"], color="k", ls=":", lw=1, label="reference time")
    a2.axhline(2.0, color="0.5", ls="--", lw=1, label="2 % (issue 8 bar)")
    a1.set_xlabel(r"$|\varepsilon_{zz}|$ [%]")
    a1.set_ylabel("q [kPa]")
    a1.grid(alpha=0.3)
    a2.xaxis.set_major_locator(FixedLocator([10, 20, 50, 100, 200, 500]))
    a2.xaxis.set_major_formatter(ScalarFormatter())
    a2.xaxis.set_minor_formatter(NullFormatter())
    a2.set_xlabel("wall time [s] (one core)")
    a2.set_ylabel("max q error vs reference [%]")
    a2.grid(alpha=0.3, which="both")
    h1, l1 = a1.get_legend_handles_labels()
    h2, l2 = a2.get_legend_handles_labels()
    fig.legend(h1 + h2, l1 + l2, loc="lower center", ncol=4, fontsize=7)
    fig.suptitle(f"DEM knobs: N = {n}, dense, {100 * res['strain']:g} % strain; preset rate {res['preset_rate']:g} /s")
    fig.tight_layout(rect=(0, 0.17, 1, 1))
    fig.savefig(OUT / "speed_accuracy_dem.png", dpi=100)


def analysis(results: str, sample: str = "dense", strain: float = 0.0):
    from mesoscales import plotting
    from mesoscales.dem.study import open_snapshots
    from mesoscales.flow import flow_dataset
    from mesoscales.network import build_network, radius_pdfs
    from mesoscales.paths import paths_dataset
    from mesoscales.snapshots import select

    snap = select(open_snapshots(results), sample=sample, strain=strain)
    pos, rad = snap["position"].values, snap["radius"].values
    box = snap["wall_position"].values.reshape(3, 2)
    rm = float(rad.mean())
    res = {"cores": os.cpu_count(), "n_particles": int(rad.size), "results": str(results), "sample": sample, "strain": strain}

    def modes(net):
        pdf = radius_pdfs(net, rad)
        x = pdf["bin_centre"].values
        out = {q: float(x[int(np.argmax(pdf["radius_pdf"].sel(quantity=q).values))]) for q in ("pore", "constriction")}
        core = net["pore_in_core"].values.astype(bool)
        cp = net["constriction_pores"].values
        inner = (cp >= 0).all(1)
        cc = np.zeros(cp.shape[0], bool)
        cc[inner] = core[cp[inner, 0]] & core[cp[inner, 1]]
        out["pore_mean"] = float(net["pore_radius"].values[core].mean() / rm)
        out["constriction_mean"] = float(net["constriction_radius"].values[cc & (net["constriction_closed"].values == 0)].mean() / rm)
        return out

    core_rows = []
    for c in (0.6, 0.7, 0.83, 0.9, 1.0):
        t = time.perf_counter()
        net = build_network(pos, rad, box=box, core=c)
        tn = time.perf_counter() - t
        fl = flow_dataset(net, pos, rad)
        t = time.perf_counter()
        pa = paths_dataset(net, fl)
        tp = time.perf_counter() - t
        D = pa["mean_travel_distance"].values / rm
        core_rows.append({"core": c, "network_s": tn, "paths_s": tp, "n_core_pores": int(net["pore_in_core"].sum()),
                          **modes(net), "D_bar_0": float(D[0]), "D_bar": D.tolist()})
        print(core_rows[-1]["core"], core_rows[-1]["pore"], core_rows[-1]["constriction"], core_rows[-1]["D_bar_0"], flush=True)
    net = build_network(pos, rad, box=box)
    model_rows = []
    for model in ("pfv", "poiseuille"):
        for rule in ("default", "strict"):
            t = time.perf_counter()
            fl = flow_dataset(net, pos, rad, conductance=model)
            tf = time.perf_counter() - t
            t = time.perf_counter()
            pa = paths_dataset(net, fl, rule=rule)
            tp = time.perf_counter() - t
            model_rows.append({"conductance": model, "rule": rule, "flow_s": tf, "paths_s": tp,
                               "permeability": float(fl["permeability"]),
                               "D_bar": (pa["mean_travel_distance"].values / rm).tolist(),
                               "T_bar": pa["mean_tortuosity"].values.tolist(),
                               "r": pa["radius_normalized"].values.tolist()})
    ref = np.array(model_rows[0]["D_bar"])
    for r in model_rows:
        d = np.array(r["D_bar"])
        ok = np.isfinite(ref) & np.isfinite(d) & (ref > 0.5)
        r["D_bar_max_rel_diff_vs_pfv_default"] = float(np.max(np.abs(d[ok] / ref[ok] - 1))) if ok.any() else float("nan")
    res.update(core=core_rows, models=model_rows)
    (OUT / "speed_accuracy_analysis.json").write_text(json.dumps(res, indent=1))
    fig, axs = plotting.plt.subplots(1, 3, figsize=(14, 4))
    cs = [r["core"] for r in core_rows]
    axs[0].plot(cs, [r["pore_mean"] for r in core_rows], "o-", label="mean pore radius (core pores)")
    axs[0].plot(cs, [r["constriction_mean"] for r in core_rows], "s-", label="mean open constriction radius")
    axs[0].plot(cs, [r["D_bar_0"] / 10 for r in core_rows], "^-", label="D-bar(0) / (10 r_mean) (none: all percolate)")
    axs[0].axvline(0.83, color="k", ls=":", lw=1, label="default 0.83")
    axs[0].set_xlabel("network core fraction")
    axs[0].set_ylabel("/ r_mean")
    axs[0].legend(fontsize=7)
    ax2 = axs[0].twinx()
    ax2.plot(cs, [r["network_s"] + r["paths_s"] for r in core_rows], "k--", lw=0.8)
    ax2.set_ylabel("network + paths time [s] (dashed)")
    for k, r in enumerate(model_rows):
        lab = f"{r['conductance']}, {r['rule']}: {r['flow_s'] + r['paths_s']:.2f} s"
        axs[1].plot(r["r"], r["D_bar"], color=f"C{k}", label=lab)
        axs[2].plot(r["r"], r["T_bar"], color=f"C{k}", label=lab)
    axs[1].set_xlabel(r"$r / r_{mean}$")
    axs[1].set_ylabel(r"$\bar D / r_{mean}$")
    axs[2].set_xlabel(r"$r / r_{mean}$")
    axs[2].set_ylabel(r"$\bar T$")
    for a in axs:
        a.grid(alpha=0.3)
    axs[1].legend(fontsize=7)
    fig.suptitle(f"analysis knobs on {sample} at {strain:g} (N = {rad.size})")
    fig.tight_layout()
    fig.savefig(OUT / "speed_accuracy_analysis.png", dpi=100)


def size(dirs: list[str]):
    import xarray as xr

    from mesoscales import plotting

    rows = []
    for d in dirs:
        d = Path(d)
        s = json.loads((d / "summary.json").read_text())
        with xr.open_dataset(d / "preparation.nc") as prep:
            n = json.loads(prep.attrs["config"])["sample"]["n_particles"]
        t = json.loads((d / "analysis_timings.json").read_text()) if (d / "analysis_timings.json").exists() else {}
        rows.append({"dir": str(d), "n_particles": n, "summary": s, "analysis_s": float(sum(t.values()))})
    rows.sort(key=lambda r: r["n_particles"])
    (OUT / "speed_accuracy_size.json").write_text(json.dumps(rows, indent=1))
    keys = [("chained_fraction_start", 100, "chained fraction at 0 % [%]"), ("pore_mode", 1, "pore mode / r_mean"),
            ("constriction_mode", 1, "constriction mode / r_mean"), ("max_mean_travel_start", 1, "max D-bar / r_mean")]
    fig, axs = plotting.plt.subplots(1, len(keys) + 1, figsize=(4 * (len(keys) + 1), 3.6))
    N = [r["n_particles"] for r in rows]
    names = list(rows[0]["summary"])
    for a, (k, f, lab) in zip(axs, keys):
        for j, s in enumerate(names):
            a.semilogx(N, [r["summary"].get(s, {}).get(k, np.nan) * f for r in rows], "o-", color=plotting._color(s, j), label=s)
        a.set_xlabel("particles")
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
    for j, s in enumerate(names):
        axs[-1].semilogx(N, [r["summary"].get(s, {}).get("L_prime_chained_start", [np.nan] * 3)[2] for r in rows], "o-",
                         color=plotting._color(s, j), label=s)
    axs[-1].set_xlabel("particles")
    axs[-1].set_ylabel("L'_z / r_mean, chained, 0 %")
    axs[-1].grid(alpha=0.3)
    axs[0].legend(fontsize=7)
    fig.suptitle("particle count vs result (walled samples at the presets' targets)")
    fig.tight_layout()
    fig.savefig(OUT / "speed_accuracy_size.png", dpi=100)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="part", required=True)
    p = sub.add_parser("dem")
    p.add_argument("--n", type=int, default=300)
    p.add_argument("--replot", action="store_true", help="redraw the chart from results/speed_accuracy_dem.json")
    p = sub.add_parser("analysis")
    p.add_argument("results")
    p.add_argument("--sample", default="dense")
    p = sub.add_parser("size")
    p.add_argument("dirs", nargs="+")
    a = ap.parse_args()
    OUT.mkdir(exist_ok=True)
    if a.part == "dem" and a.replot:
        plot_dem(json.loads((OUT / "speed_accuracy_dem.json").read_text()))
    elif a.part == "dem":
        dem(a.n)
    elif a.part == "analysis":
        analysis(a.results, a.sample)
    else:
        size(a.dirs)


if __name__ == "__main__":
    main()
