#!/usr/bin/env python
"""What keeping the near-wall groups over chunks saves (issue 8): the `paper` preset's triaxial
servo loop on a prepared packing, one core, in alternating blocks of chunks with the groups kept
while the travel since their assignment allows it (``Engine.reuse_shells = True``, the default)
and re-assigned before every chunk (the baseline: the engine before this change). Both run on one
engine: the trajectory is the same bit for bit either way (tests/test_engine.py), so the blocks
measure the same physics in turn and the machine's drift is spread over both.

    python benchmarks/dem_shells.py PACKING [--blocks 20] [--chunks 20] [--warmup 50] [--set SECTION.KEY=VALUE ...]

The blocks are short and paired (ABBA order). The whole step's time drifts by up to 2x within
minutes on a virtual machine, more than the effect, so the figure of merit is the share of the
wall time spent in the groups' upkeep (``Engine._set_shells``, timed around each call) in each
mode: their difference is the time saved. The pairs' time ratios (median) and CPU times are
recorded beside it. Writes results/dem_shells.json.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from _servo_loop import cpu_model, sheared_engine

OUT = Path(__file__).parent / "results"


def main() -> None:
    from mesoscales import __version__
    from mesoscales.config import load, parse_override
    from mesoscales.dem.protocol import _advance_axial
    from mesoscales.io import read_packing_text

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packing", help="a prepared packing, e.g. RESULTS/prepared_medium.txt")
    ap.add_argument("--blocks", type=int, default=20, help="blocks per mode (pairs, in ABBA order)")
    ap.add_argument("--chunks", type=int, default=20, help="chunks per block")
    ap.add_argument("--warmup", type=int, default=50, help="chunks of shear before the timed ones")
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args()
    if a.blocks < 1 or a.chunks < 1 or a.warmup < 0:
        ap.error("--blocks and --chunks must be >= 1 and --warmup >= 0")
    cfg = load(a.preset, overrides=dict(parse_override(s) for s in a.set))
    pk = read_packing_text(Path(a.packing))
    eng, M, servo, vz = sheared_engine(pk, cfg, a.warmup)
    rows = {"kept": [], "every chunk": []}
    try:
        inner = eng._set_shells
        spent = [0.0]

        def timed_set_shells(*args, **kw):  # the time the groups' upkeep takes, whatever the drift
            t0 = time.perf_counter()
            inner(*args, **kw)
            spent[0] += time.perf_counter() - t0

        eng._set_shells = timed_set_shells
        for b in range(a.blocks):
            for mode in (list(rows) if b % 2 == 0 else list(rows)[::-1]):
                eng.reuse_shells = mode == "kept"
                n0, t, c, s0 = eng.shell_assignments, time.perf_counter(), time.process_time(), spent[0]
                for _ in range(a.chunks):
                    _advance_axial(eng, servo, M, vz)
                    eng.run(M)
                wall, cpu = time.perf_counter() - t, time.process_time() - c
                rows[mode].append({"wall_s": wall, "cpu_s": cpu, "ms_per_step": 1e3 * wall / (a.chunks * M),
                                   "cpu_ms_per_step": 1e3 * cpu / (a.chunks * M),
                                   "groups_ms_per_chunk": 1e3 * (spent[0] - s0) / a.chunks,
                                   "groups_share": (spent[0] - s0) / wall,
                                   "assignments_per_chunk": (eng.shell_assignments - n0) / a.chunks})
        if not eng.wall_shells:
            raise SystemExit("the near-wall groups were switched off during the run: nothing was measured")
    finally:
        eng.close()
    summary = {}
    for mode, rs in rows.items():
        summary[mode] = {k: float(np.median([r[k] for r in rs]))
                         for k in ("ms_per_step", "cpu_ms_per_step", "groups_ms_per_chunk", "groups_share")}
        summary[mode]["assignments_per_chunk"] = float(np.mean([r["assignments_per_chunk"] for r in rs]))
    ratios = {k: [e[k] / c[k] for e, c in zip(rows["every chunk"], rows["kept"])] for k in ("wall_s", "cpu_s")}
    res = {"cores": os.cpu_count(), "cpu": cpu_model(), "mesoscales": __version__, "packing": a.packing, "n_particles": pk.n,
           "preset": a.preset, "overrides": a.set, "chunk_steps": M, "chunks_per_block": a.chunks,
           "blocks_per_mode": a.blocks, "warmup_chunks": a.warmup, "strain_rate": cfg.triaxial.strain_rate,
           "baseline": "every chunk", "blocks": rows, "summary": summary,
           "pair_speedups_wall": ratios["wall_s"], "pair_speedups_cpu": ratios["cpu_s"],
           "speedup": float(np.median(ratios["wall_s"])), "speedup_cpu": float(np.median(ratios["cpu_s"])),
           "speedup_quartiles": [float(q) for q in np.percentile(ratios["wall_s"], [25, 75])],
           # the step time saved: the baseline's share of time in the groups' upkeep less ours
           "saved_share": summary["every chunk"]["groups_share"] - summary["kept"]["groups_share"]}
    from mesoscales.io import atomic_write_text

    atomic_write_text(OUT / "dem_shells.json", json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
