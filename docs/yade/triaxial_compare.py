"""Compare triaxial tests of mesoscales' DEM with YADE's on the same packings (the records of
docs/yade/triaxial_reference.py against mesoscales' macro files).

    python docs/yade/triaxial_compare.py --yade y0.json y1.json ... \\
        --ours LABEL o0/macro_medium.nc o1/macro_medium.nc ... [--ours LABEL2 ...] --out DIR

Each set is an ensemble of realizations of one setting (the same packing jittered by 1e-9
r_mean: two codes, or two runs of one code, part after the first slips, so single curves are
compared only where they are still one path). Writes ``DIR/comparison.json`` (window means of q
per run, the ensembles' means and standard errors, each set's excess over YADE's) and
``DIR/triaxial_vs_yade.png`` (q and the volumetric strain against the axial strain), and prints
the Markdown table of the README's "The DEM against YADE".
"""
import argparse
import json
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

WINDOWS = [(0.001, 0.004), (0.004, 0.01), (0.01, 0.04), (0.04, 0.1), (0.1, 0.2)]


def yade_curve(path):
    d = json.loads(Path(path).read_text())
    r = d["records"]
    e = np.asarray(r["axial_strain"])
    q = np.asarray(r["stress_zz"]) - 0.5 * (np.asarray(r["stress_xx"]) + np.asarray(r["stress_yy"]))
    return e, q, np.asarray(r["volumetric_strain"]), d


def ours_curve(path):
    with xr.open_dataset(path) as m:
        m = m.isel(sample=0)
        return (m["axial_strain"].values, m["deviatoric_stress"].values, m["volumetric_strain"].values,
                dict(m.attrs))


def window_means(e, q, top):
    out = []
    for lo, hi in WINDOWS:
        if hi > top + 1e-9:
            out.append(None)
            continue
        g = np.linspace(lo, hi, 301)
        out.append(float(np.interp(g, e, q).mean()))
    return out


def ensemble(rows):
    out = []
    for k in range(len(WINDOWS)):
        v = [r[k] for r in rows if r[k] is not None]
        if not v:
            out.append(None)
            continue
        m = float(np.mean(v))
        se = float(np.std(v, ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("nan")
        out.append({"mean": m, "se": se, "n": len(v)})
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--yade", nargs="+", required=True)
    ap.add_argument("--ours", nargs="+", action="append", required=True, metavar=("LABEL", "MACRO"))
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    sets = {"YADE": [yade_curve(p) for p in a.yade]}
    for label, *files in a.ours:
        sets[label] = [ours_curve(p) for p in files]
    top = min(min(c[0][-1] for c in curves) for curves in sets.values())
    res = {"windows": WINDOWS, "strain_compared": float(top), "sets": {}}
    for name, curves in sets.items():
        rows = [window_means(e, q, top) for e, q, _, _ in curves]
        res["sets"][name] = {"runs": rows, "ensemble": ensemble(rows), "n": len(curves)}
    ref = res["sets"]["YADE"]["ensemble"]
    for name, s in res["sets"].items():
        exc = []
        for k, w in enumerate(s["ensemble"]):
            if w is None or ref[k] is None:
                exc.append(None)
                continue
            d = w["mean"] / ref[k]["mean"] - 1
            se = np.hypot(w["se"] / ref[k]["mean"], ref[k]["se"] * w["mean"] / ref[k]["mean"] ** 2)
            exc.append({"excess": float(d), "se": float(se)})
        s["excess_over_yade"] = exc
    y0 = sets["YADE"][0][3]
    res["yade"] = {"version": y0["yade_version"], "settings": y0["settings"], "dt": y0["dt"],
                   "wall_time_s": [c[3]["wall_time_s"] for c in sets["YADE"]]}
    res["ours_wall_time_s"] = {n: [float(c[3].get("dem_wall_time_s", "nan")) for c in v] for n, v in sets.items() if n != "YADE"}
    Path(a.out, "comparison.json").write_text(json.dumps(res, indent=1) + "\n")

    fig, axs = plt.subplots(1, 3, figsize=(15, 4.2))
    colours = ["k", "C0", "C3", "C2", "C1"]
    for (name, curves), col in zip(sets.items(), colours):
        for k, (e, q, ev, _) in enumerate(curves):
            lab = f"{name} ({len(curves)} run{'s' if len(curves) > 1 else ''})" if k == 0 else None
            axs[0].plot(e * 100, q / 1e3, color=col, lw=0.8, alpha=0.8, label=lab)
            axs[1].plot(e * 100, q / 1e3, color=col, lw=0.8, alpha=0.8, label=lab)
            axs[2].plot(e * 100, ev * 100, color=col, lw=0.8, alpha=0.8, label=lab)
    axs[0].set_xlim(0, 0.5)
    axs[0].set_title("start: one path for every run")
    for ax in axs[:2]:
        ax.set_xlabel("axial strain [%]")
        ax.set_ylabel("q [kPa]")
    axs[1].set_xlim(0, top * 100)
    axs[1].set_title("the whole test")
    axs[2].set_xlim(0, top * 100)
    axs[2].set_xlabel("axial strain [%]")
    axs[2].set_ylabel("volumetric strain (V - V0) / V0 [%]")
    axs[0].legend(fontsize=8)
    fig.suptitle(f"mesoscales (LAMMPS) against YADE {y0['yade_version']}, same packing ({y0['n_spheres']} spheres), "
                 f"same law and servo, {y0['settings']['rate']:g} /s", fontsize=10)
    fig.tight_layout()
    fig.savefig(Path(a.out, "triaxial_vs_yade.png"), dpi=120)

    head = ["set", "runs"] + [f"{lo * 100:g}-{hi * 100:g} %" for lo, hi in WINDOWS]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for name, s in res["sets"].items():
        cells = [name, str(s["n"])]
        for w, x in zip(s["ensemble"], s["excess_over_yade"]):
            if w is None:
                cells.append("-")
            else:
                one = w["n"] < 2 or not np.isfinite(x["se"])  # one run: no spread to give
                cell = f"{w['mean'] / 1e3:.1f}" + ("" if one else f" +- {w['se'] / 1e3:.1f}") + " kPa"
                if name != "YADE":
                    cell += f" ({x['excess'] * 100:+.1f}" + ("" if one else f" +- {x['se'] * 100:.1f}") + " %)"
                cells.append(cell)
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
