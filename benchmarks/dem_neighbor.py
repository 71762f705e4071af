#!/usr/bin/env python
"""Neighbour-list style for the 1:10 size ratio: LAMMPS ``neighbor ... bin`` (ours) against
``neighbor ... multi`` (per-type stencils, meant for wide size distributions), on a prepared
packing, one core, the servo loop of a triaxial test at the `paper` preset's time step.

    python benchmarks/dem_neighbor.py RESULTS_DIR [SAMPLE]

Each style runs twice, alternating (bin, multi, bin, multi), 200 warm-up steps then 80 servo
chunks; writes results/dem_neighbor.json.
"""
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).parent / "results"


def rate(packing, cfg, style: str) -> float:
    from mesoscales.dem.protocol import WallServo, make_engine, servo_chunk

    eng = make_engine(packing, cfg, stage="triaxial")
    try:
        if style != "bin":
            eng.lmp.command(f"neighbor {eng.skin:.17g} {style}")
        tc = cfg.triaxial
        servo = WallServo((0, 1, 2), np.full(3, tc.confining), gain=tc.servo_gain, max_rate=tc.max_wall_rate,
                          integral_chunks=tc.servo_integral_chunks)
        m = servo_chunk(cfg)
        eng.run(200)
        t = time.perf_counter()
        for _ in range(80):
            servo.update(eng, m)
            eng.run(m)
        return eng.n * 80 * m / (time.perf_counter() - t)
    finally:
        eng.close()


def main() -> None:
    from mesoscales.config import load
    from mesoscales.io import read_packing_text

    results, sample = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "medium")
    cfg = load("paper")
    pk = read_packing_text(Path(results) / f"prepared_{sample}.txt")
    runs = {"bin": [], "multi": []}
    for style in ("bin", "multi", "bin", "multi"):
        runs[style].append(rate(pk, cfg, style))
        print(style, f"{runs[style][-1]:.3g} atom-steps/s", flush=True)
    res = {"cores": os.cpu_count(), "packing": f"{results}/prepared_{sample}.txt", "n_particles": pk.n,
           "n_types": cfg.material.n_types, "atom_steps_per_s": {k: float(np.mean(v)) for k, v in runs.items()},
           "multi_over_bin": float(np.mean(runs["multi"]) / np.mean(runs["bin"]))}
    OUT.mkdir(exist_ok=True)
    (OUT / "dem_neighbor.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
