#!/usr/bin/env python
"""Voxel-size convergence of the autocorrelation lengths: L'_i and run time vs voxel size
(2 r_min, r_min, r_min/2, r_min/4) on a DEM snapshot with its chains. The default voxel is the
coarsest whose L' moves less than 1 % against the next halving.

Usage: python benchmarks/autocorr_voxel.py RESULTS_DIR [SAMPLE] [STRAIN]
Writes benchmarks/results/autocorr_voxel.json and .png.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr


def main(results, sample="dense", strain=0.0):
    from mesoscales import plotting
    from mesoscales.autocorr import analyse_phases
    from mesoscales.dem.study import open_snapshots
    from mesoscales.snapshots import select

    snap = select(open_snapshots(results), sample=sample, strain=strain)
    ch = xr.load_dataset(Path(results) / "chains.nc")["chained"].sel(sample=sample).sel(strain=strain, method="nearest").values.astype(bool)
    pos, rad = snap["position"].values, snap["radius"].values
    box = snap["wall_position"].values.reshape(3, 2)
    rmin = float(rad.min())
    rows = []
    for f in (2.0, 1.0, 0.5, 0.25):
        t = time.perf_counter()
        ds = analyse_phases(pos, rad, box, {"chained": ch, "non_chained": ~ch}, voxel=f * rmin)
        dt = time.perf_counter() - t
        L = ds["autocorrelation_length_normalized"].values
        rows.append({"voxel_over_rmin": f, "time_s": dt, "L_prime_over_rmean": L.tolist()})
        print(rows[-1], flush=True)
    ref = np.array(rows[-1]["L_prime_over_rmean"])
    for r in rows:
        r["max_rel_diff_vs_finest"] = float(np.nanmax(np.abs(np.array(r["L_prime_over_rmean"]) / ref - 1)))
    out = Path(__file__).parent / "results"
    (out / "autocorr_voxel.json").write_text(json.dumps({"n_particles": int(rad.size), "sample": sample, "strain": strain,
                                                         "rows": rows}, indent=1))
    fig, (a1, a2) = plotting.plt.subplots(1, 2, figsize=(9, 3.5))
    v = [r["voxel_over_rmin"] for r in rows]
    a1.semilogx(v, [r["max_rel_diff_vs_finest"] * 100 for r in rows], "o-")
    a1.set_xlabel("voxel / r_min")
    a1.set_ylabel("max |L' / L'_finest - 1| [%]")
    a2.loglog(v, [r["time_s"] for r in rows], "o-")
    a2.set_xlabel("voxel / r_min")
    a2.set_ylabel("time [s]")
    fig.suptitle(f"autocorrelation: voxel convergence (N = {rad.size}, {sample}, {strain:g})")
    fig.tight_layout()
    fig.savefig(out / "autocorr_voxel.png", dpi=100)


if __name__ == "__main__":
    main(sys.argv[1], *(sys.argv[2:3]), *(float(a) for a in sys.argv[3:4]))
