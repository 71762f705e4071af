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
from pathlib import Path

import numpy as np

from _servo_loop import prepared_from_argv, timed_chunks, wall_servo

OUT = Path(__file__).parent / "results"


def rate(packing, cfg, style: str) -> float:
    from mesoscales.dem.protocol import make_engine, servo_chunk

    eng = make_engine(packing, cfg, stage="triaxial")
    try:
        if style != "bin":
            eng.lmp.command(f"neighbor {eng.skin:.17g} {style}")
        servo = wall_servo(cfg)
        m = servo_chunk(cfg)
        eng.run(200)
        return timed_chunks(eng, 80, m, lambda k: servo.update(eng, m))
    finally:
        eng.close()


def main() -> None:
    path, cfg, pk = prepared_from_argv()
    runs = {"bin": [], "multi": []}
    for style in ("bin", "multi", "bin", "multi"):
        runs[style].append(rate(pk, cfg, style))
        print(style, f"{runs[style][-1]:.3g} atom-steps/s", flush=True)
    res = {"cores": os.cpu_count(), "packing": path, "n_particles": pk.n,
           "n_types": cfg.material.n_types, "atom_steps_per_s": {k: float(np.mean(v)) for k, v in runs.items()},
           "multi_over_bin": float(np.mean(runs["multi"]) / np.mean(runs["bin"]))}
    OUT.mkdir(exist_ok=True)
    (OUT / "dem_neighbor.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
