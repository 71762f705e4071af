#!/usr/bin/env python
"""Convergence of the autocorrelation lengths in the two sampling knobs, on a DEM snapshot with its
chains:

* voxel size (2 r_min, r_min, r_min/2, r_min/4) at the default line spacing (r_mean / 2);
* transverse line spacing (1, 2, 4, 8, 16 voxels; 1 = the whole grid) at the default voxel (r_min / 2).

Each row gives L'_i / r_mean of both phases, the run time, and the largest relative change of L'
against the finest setting of its sweep. A default is the cheapest setting within 1 % of the finest.

Usage: python benchmarks/autocorr_voxel.py RESULTS_DIR [SAMPLE] [STRAIN]
Writes benchmarks/results/autocorr_voxel.json and .png.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr


def sweep(run, values):
    rows = []
    for v in values:
        t = time.perf_counter()
        ds = run(v)
        rows.append({"value": v, "time_s": time.perf_counter() - t,
                     "L_prime_over_rmean": ds["autocorrelation_length_normalized"].values.tolist()})
        print(rows[-1], flush=True)
    ref = np.array(rows[0]["L_prime_over_rmean"])  # finest first
    for r in rows:
        r["max_rel_diff_vs_finest"] = float(np.nanmax(np.abs(np.array(r["L_prime_over_rmean"]) / ref - 1)))
    return rows


def main(results, sample="dense", strain=0.0):
    from mesoscales import plotting
    from mesoscales.autocorr import analyse_phases
    from mesoscales.dem.study import open_snapshots
    from mesoscales.snapshots import select

    snap = select(open_snapshots(results), sample=sample, strain=strain)
    ch = xr.load_dataset(Path(results) / "chains.nc")["chained"].sel(sample=sample).sel(strain=strain, method="nearest").values.astype(bool)
    pos, rad = snap["position"].values, snap["radius"].values
    box = snap["wall_position"].values.reshape(3, 2)
    rmin, rmean = float(rad.min()), float(rad.mean())
    phases = {"chained": ch, "non_chained": ~ch}
    voxel_rows = sweep(lambda f: analyse_phases(pos, rad, box, phases, voxel=f * rmin), [0.25, 0.5, 1.0, 2.0])
    line_rows = sweep(lambda s: analyse_phases(pos, rad, box, phases, voxel=rmin / 2, line_spacing=s * rmin / 2),
                      [1, 2, 4, 8, 16])
    default = analyse_phases(pos, rad, box, phases)
    out = Path(__file__).parent / "results"
    (out / "autocorr_voxel.json").write_text(json.dumps({
        "n_particles": int(rad.size), "sample": sample, "strain": strain, "r_min_over_r_mean": rmin / rmean,
        "default": {"voxel_over_rmin": default.attrs["voxel"] / rmin,
                    "line_spacing_over_rmean": default.attrs["line_spacing"] / rmean},
        "voxel_sweep": {"knob": "voxel / r_min", "line_spacing": "r_mean / 2", "rows": voxel_rows},
        "line_sweep": {"knob": "line spacing / voxel", "voxel": "r_min / 2", "rows": line_rows}}, indent=1))
    fig, ax = plotting.plt.subplots(1, 2, figsize=(9.5, 3.6))
    for a, rows, lab, cur in ((ax[0], voxel_rows, "voxel / r_min (line spacing r_mean/2)", default.attrs["voxel"] / rmin),
                              (ax[1], line_rows, "line spacing / voxel (voxel r_min/2)",
                               default.attrs["line_spacing"] / default.attrs["voxel"])):
        v = [r["value"] for r in rows]
        a.semilogx(v, [r["max_rel_diff_vs_finest"] * 100 for r in rows], "o-", label="max |L'/L'_finest - 1| [%]")
        a.axhline(1.0, color="0.6", ls=":", lw=1)
        a.axvline(cur, color="C3", ls="--", lw=1, label="default")
        a.set_xlabel(lab)
        a.set_ylabel("L' change vs finest [%]")
        t = a.twinx()
        t.loglog(v, [r["time_s"] for r in rows], "s--", color="C1")
        t.set_ylabel("time, both phases [s]", color="C1")
        a.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"autocorrelation sampling convergence (N = {rad.size}, {sample}, strain {strain:g})")
    fig.tight_layout()
    fig.savefig(out / "autocorr_voxel.png", dpi=100)


if __name__ == "__main__":
    main(sys.argv[1], *(sys.argv[2:3]), *(float(a) for a in sys.argv[3:4]))
