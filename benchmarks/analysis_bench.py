#!/usr/bin/env python
"""Analysis cost on a 10,000-sphere packing, one core, each against a baseline in the same run.

* network: whole pore network vs the bare qhull call on the lifted points (target: < 10x, < 1.5 s);
* chains: particle stresses + chains of a synthetic contact list (~25,000 contacts; target < 0.5 s);
* autocorr: both phases, three axes, default voxel (target < 3 s);
* flow + paths: solve + 61 radii (target < 2 s).

The packing is a dense random polydisperse cloud (radii 1:10, overlapping), not a DEM sample: the
costs scale with the number of tetrahedra and contacts, which are of the same order.
With ``python benchmarks/analysis_bench.py RESULTS_DIR [SAMPLE]`` the same costs are also measured
on the first snapshot of a DEM sample (key ``dem_snapshot``).
Writes benchmarks/results/analysis.json.
"""
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, cKDTree


def timed(f, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


def cgal_triangulation(pos, r):
    """CGAL's Regular_triangulation_3 (weights r^2), insertion only (the cell extraction through
    the Python bindings is a per-cell loop, not counted)."""
    from CGAL.CGAL_Kernel import Point_3, Weighted_point_3
    from CGAL.CGAL_Triangulation_3 import Regular_triangulation_3

    pts = [Weighted_point_3(Point_3(*map(float, p)), float(w)) for p, w in zip(pos, r**2)]
    T = Regular_triangulation_3()
    T.insert(pts)
    return T.number_of_finite_cells()


def baselines(pos, r, net):
    """Triangulation baselines in the same run: bare qhull, our regular triangulation, CGAL's."""
    from mesoscales.network import regular_triangulation

    X = pos - pos.mean(0)
    t_q, _ = timed(lambda: ConvexHull(np.c_[X, (X**2).sum(1) - r**2], qhull_options="Qt"))
    t_t, _ = timed(lambda: regular_triangulation(pos, r))
    t_c, n_c = timed(lambda: cgal_triangulation(pos, r))
    assert n_c == net.sizes["pore"], "CGAL and our triangulation differ"
    return {"qhull_baseline_s": t_q, "triangulation_s": t_t, "cgal_triangulation_s": t_c}


def main():
    from mesoscales.autocorr import analyse_phases
    from mesoscales.chains import find_chains
    from mesoscales.flow import flow_dataset
    from mesoscales.network import build_network
    from mesoscales.paths import paths_dataset

    rng = np.random.default_rng(0)
    n = 10_000
    r = rng.uniform(0.1, 1.0, n) * 0.55
    side = 8 * (n / 400) ** (1 / 3)
    pos = rng.uniform(0, side, (n, 3))
    box = np.stack([(pos - r[:, None]).min(0), (pos + r[:, None]).max(0)], 1)
    res = {"cores": os.cpu_count(), "n_particles": n}
    t_n, net = timed(lambda: build_network(pos, r, box=box), repeat=3)
    res["network"] = {"time_s": t_n, "n_pores": net.sizes["pore"], "target_s": 1.5, **baselines(pos, r, net)}
    res["network"]["ratio"] = t_n / res["network"]["qhull_baseline_s"]
    # contacts: touching pairs of a shrunk copy (~2.5 per particle)
    tree = cKDTree(pos)
    pairs = tree.query_pairs(1.2, output_type="ndarray")
    pairs = pairs[np.random.default_rng(1).permutation(len(pairs))[:25_000]]
    i, j = pairs[:, 0], pairs[:, 1]
    b = pos[j] - pos[i]
    f = -b / np.linalg.norm(b, axis=1)[:, None] * rng.uniform(0.1, 1, (len(i), 1))
    pt = pos[i] + 0.5 * b
    t_c, _ = timed(lambda: find_chains(n, i, j, f, pt, pos, r))
    res["chains"] = {"time_s": t_c, "n_contacts": int(len(i)), "target_s": 0.5}
    ch = rng.uniform(size=n) < 0.3
    t_a, _ = timed(lambda: analyse_phases(pos, r, box, {"chained": ch, "non_chained": ~ch}), repeat=1)
    res["autocorr"] = {"time_s": t_a, "voxel": float(r.min() / 2), "target_s": 3.0}
    t_f, fl = timed(lambda: flow_dataset(net, pos, r), repeat=2)
    t_s, fs = timed(lambda: flow_dataset(net, pos, r, solver="superlu"), repeat=1)
    t_p, _ = timed(lambda: paths_dataset(net, fl), repeat=2)
    res["flow_paths"] = {"flow_s": t_f, "paths_s": t_p, "time_s": t_f + t_p, "solver": fl.attrs["solver"], "target_s": 2.0,
                         "flow_superlu_s": t_s, "max_pressure_diff_vs_superlu_pa": float(np.nanmax(np.abs(
                             fl["pore_pressure"].values - fs["pore_pressure"].values)))}
    if len(sys.argv) > 1:
        res["dem_snapshot"] = real(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else None)
    out = Path(__file__).parent / "results" / "analysis.json"
    out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


def real(results, sample=None):
    from mesoscales.autocorr import analyse_phases
    from mesoscales.chains import chains_dataset
    from mesoscales.dem.study import open_snapshots
    from mesoscales.flow import flow_dataset
    from mesoscales.network import build_network
    from mesoscales.paths import paths_dataset
    from mesoscales.snapshots import select, subset

    snaps = open_snapshots(results)
    sample = sample or str(snaps["sample"].values[0])
    snap = select(snaps, sample=sample, strain=float(snaps["strain"].values[0]))
    pos, r = snap["position"].values, snap["radius"].values
    box = snap["wall_position"].values.reshape(3, 2)
    out = {"results": str(results), "sample": sample, "n_particles": int(r.size)}
    out["network_s"], net = timed(lambda: build_network(pos, r, box=box))
    out["n_pores"] = int(net.sizes["pore"])
    out.update(baselines(pos, r, net))
    t = time.perf_counter()
    # (snaps.sel(...) kept every snapshot's contacts: until 2026-12-24 this timed the chains of
    # the first sample's contacts on this sample's spheres)
    ch = chains_dataset(subset(snaps, samples=[sample], strains=[float(snaps["strain"].values[0])]))
    out["chains_s"] = time.perf_counter() - t
    c = ch["chained"].values.reshape(-1)[: r.size].astype(bool)
    out["autocorr_s"], _ = timed(lambda: analyse_phases(pos, r, box, {"chained": c, "non_chained": ~c}), repeat=2)
    out["flow_s"], fl = timed(lambda: flow_dataset(net, pos, r))
    out["flow_solver"] = fl.attrs["solver"]
    out["flow_superlu_s"], _ = timed(lambda: flow_dataset(net, pos, r, solver="superlu"), repeat=1)
    out["paths_s"], _ = timed(lambda: paths_dataset(net, fl))
    out["flow_paths_s"] = out["flow_s"] + out["paths_s"]
    print(json.dumps(out, indent=1), flush=True)
    return out


if __name__ == "__main__":
    main()
