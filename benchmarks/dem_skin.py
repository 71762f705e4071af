#!/usr/bin/env python
"""Neighbour-list skin of the triaxial test (issue 8): time per step of consolidation and shear
against ``triaxial.neighbor_skin`` (units of r_min), one core, the `paper` preset's knobs.

    python benchmarks/dem_skin.py PACKING [--skins 0.2 0.4 0.8] [--repeats 2] [--strain 0.02] \
        [--set SECTION.KEY=VALUE ...]

Each repeat runs one whole triaxial test (consolidation, then shear to ``--strain``) per skin, in
turn (0.2, 0.4, 0.8, 0.2, 0.4, 0.8, ...), in this process, so that a drift of the machine's speed
falls on every skin alike. LAMMPS rebuilds the lists when a sphere has moved half the skin (the
check runs every step), and each list holds the pairs within r_i + r_j + skin: a thin skin
rebuilds often, a thick one carries more pairs through every force loop. The skin changes no
contact and no force (no pair can be missed), only the order of the sums, so each skin's test is
another realization of the same one: its window mean of q before the first slips is recorded as a
check against the realizations' noise (~0.5 kPa there, benchmarks/README.md).

Writes results/dem_skin.json (the baseline: skin 0.2, the value before the knob existed).
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).parent / "results"
BASELINE = 0.2


def one_test(packing, cfg) -> dict:
    """Consolidation and shear of ``packing`` under ``cfg``: wall times (whole, consolidation, shear),
    steps (whole), mean q over 0.4-1 % and at the end, the consolidated void ratio."""
    from mesoscales.dem.protocol import triaxial

    marks = []

    def progress(eps: float) -> None:  # called at every snapshot, the first right after consolidation
        marks.append(time.perf_counter())

    t0 = time.perf_counter()
    res = triaxial(packing, cfg, progress=progress)
    total = time.perf_counter() - t0
    rec = res.records
    eps, q = rec["axial_strain"], rec["deviatoric_stress"]
    sel = (eps >= 0.004 - 1e-9) & (eps <= 0.01 + 1e-9)
    return {"wall_s": total, "consolidation_s": marks[0] - t0, "shear_s": total - (marks[0] - t0), "steps": res.steps,
            "q_mean_0.4_1_kpa": float(q[sel].mean() / 1e3), "q_at_end_kpa": float(q[-1] / 1e3),
            "consolidated_void_ratio": res.consolidated_void_ratio}


def main() -> None:
    from mesoscales import __version__
    from mesoscales.config import load, parse_override
    from mesoscales.io import read_packing_text

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packing", help="a prepared packing, e.g. RESULTS/prepared_medium.txt")
    ap.add_argument("--skins", type=float, nargs="+", default=[0.2, 0.4, 0.8])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--strain", type=float, default=0.02)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args()
    if BASELINE not in a.skins:
        ap.error(f"--skins must include the baseline {BASELINE}")
    if a.repeats < 1:
        ap.error("--repeats: must be >= 1")
    pk = read_packing_text(Path(a.packing))
    over = dict(parse_override(s) for s in a.set)
    runs: dict[float, list[dict]] = {s: [] for s in a.skins}
    for r in range(a.repeats):
        for s in a.skins:
            cfg = load(a.preset, overrides={**over, "triaxial.strain": a.strain, "triaxial.neighbor_skin": s})
            runs[s].append(one_test(pk, cfg))
            x = runs[s][-1]
            print(f"skin {s:g}: {x['wall_s']:.0f} s ({x['consolidation_s']:.0f} consolidation), {x['steps']} steps, "
                  f"q(0.4-1 %) {x['q_mean_0.4_1_kpa']:.2f} kPa", flush=True)
    base_ms = np.mean([x["wall_s"] / x["steps"] for x in runs[BASELINE]]) * 1e3
    rows = []
    for s in a.skins:
        ms = [1e3 * x["wall_s"] / x["steps"] for x in runs[s]]
        rows.append({"skin_r_min": s, "runs": runs[s], "ms_per_step": ms, "ms_per_step_mean": float(np.mean(ms)),
                     "speedup_vs_baseline": float(base_ms / np.mean(ms))})
    res = {"cores": os.cpu_count(), "mesoscales": __version__, "packing": a.packing, "n_particles": pk.n,
           "preset": a.preset, "overrides": a.set, "strain": a.strain, "repeats": a.repeats, "baseline_skin_r_min": BASELINE,
           "rows": rows}
    OUT.mkdir(exist_ok=True)
    tmp = OUT / f".dem_skin.json.{os.getpid()}"
    tmp.write_text(json.dumps(res, indent=1))
    tmp.replace(OUT / "dem_skin.json")
    for row in rows:
        print(f"skin {row['skin_r_min']:g} r_min: {row['ms_per_step_mean']:.2f} ms/step, x{row['speedup_vs_baseline']:.2f}")


if __name__ == "__main__":
    main()
