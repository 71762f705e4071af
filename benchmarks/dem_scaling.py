#!/usr/bin/env python
"""DEM cost against particle count: atom-steps/s at N ~ 1e3, 1e4 and ~1e5 on one core.

    python benchmarks/dem_scaling.py RESULTS_DIR [SAMPLE]      # a paper-scale run's directory

The packings all come from one prepared dense sample (``prepared_<SAMPLE>.txt``, ~1e4 spheres),
so that the contact structure is the same: a sub-cube of it (~1e3), the whole sample, and 2 x 2 x 2
copies of it side by side (~8e4; the copies' wall layers touch but do not overlap). Each runs 200
warm-up steps and servo chunks of 100 steps (4e7 atom-steps, at least 10 chunks). A flat atom-steps/s means a cost linear in N.
Writes ``results/dem_scaling.json`` and ``results/dem_scaling.png``.
"""
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ATOM_STEPS = 4e7  # timed work per packing (at least 10 chunks): ~10 s each, so that timer noise stays small


def packings(path):
    from mesoscales.io import Packing, read_packing_text

    base = read_packing_text(path)
    box = base.box
    span = box[:, 1] - box[:, 0]
    # ~1e3: the spheres inside a centred sub-cube of edge span * (1e3 / n)^(1/3)
    f = (1e3 / base.n) ** (1 / 3)
    lo, hi = box[:, 0] + span * (1 - f) / 2, box[:, 1] - span * (1 - f) / 2
    inside = ((base.positions - base.radii[:, None] >= lo) & (base.positions + base.radii[:, None] <= hi)).all(1)
    yield "sub-cube", Packing(base.positions[inside], base.radii[inside], np.stack([lo, hi], 1))
    yield "sample", base
    shifts = np.array([[i, j, k] for i in range(2) for j in range(2) for k in range(2)]) * span
    pos = np.concatenate([base.positions + s for s in shifts])
    rad = np.tile(base.radii, len(shifts))
    yield "2x2x2 copies", Packing(pos, rad, np.stack([box[:, 0], box[:, 1] + span], 1))


def run(packing, cfg):
    from mesoscales.dem.engine import Engine
    from mesoscales.dem.protocol import WallServo

    tc = cfg.triaxial
    eng = Engine(packing, cfg.material, cfg.sample.density, timestep_factor=tc.timestep_factor)
    try:
        servo = WallServo((0, 1, 2), np.full(3, tc.confining), gain=tc.servo_gain, max_rate=tc.max_wall_rate,
                          integral_chunks=tc.servo_integral_chunks)
        eng.run(200)
        chunks = max(10, int(round(ATOM_STEPS / (100 * eng.n))))
        t = time.perf_counter()
        for _ in range(chunks):
            lo, hi = servo.update(eng, 100)
            eng.set_walls(lo, hi)
            eng.run(100)
        return eng.n * 100 * chunks / (time.perf_counter() - t)
    finally:
        eng.close()


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mesoscales.config import load

    results, sample = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "medium")
    cfg = load("paper")
    rows = []
    for name, pk in packings(Path(results) / f"prepared_{sample}.txt"):
        rates = [run(pk, cfg) for _ in range(2)]
        rows.append({"packing": name, "n_particles": int(pk.n), "atom_steps_per_s": float(np.mean(rates)),
                     "runs_atom_steps_per_s": rates})
        print(rows[-1], flush=True)
    res = {"cores": os.cpu_count(), "ranks": 1, "source": str(results), "runs": rows,
           "max_over_min_rate": max(r["atom_steps_per_s"] for r in rows) / min(r["atom_steps_per_s"] for r in rows)}
    (HERE / "results" / "dem_scaling.json").write_text(json.dumps(res, indent=1))
    fig, ax = plt.subplots(figsize=(5, 3.5))
    n = [r["n_particles"] for r in rows]
    ax.plot(n, [r["atom_steps_per_s"] / 1e6 for r in rows], "o-")
    ax.set_xscale("log")
    ax.set_ylim(0, None)
    ax.set_xlabel("particles N")
    ax.set_ylabel("million atom-steps / s (one core)")
    ax.set_title("DEM throughput vs N (flat = cost linear in N)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(HERE / "results" / "dem_scaling.png", dpi=110)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
