#!/usr/bin/env python
"""DEM throughput: atom-steps per second of our servo-driven engine vs the same physics as a
plain LAMMPS input run by the wheel's `lmp` binary, in the same run (ratio target >= 0.9).

Usage: python benchmarks/dem_bench.py [N ...]   (default 1000; 10000 takes a few minutes)
Writes benchmarks/results/dem.json.
"""
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(ns):
    from mesoscales.config import load
    from mesoscales.dem.engine import Engine, wall_fix_command, wall_region_command
    from mesoscales.dem.protocol import WallServo
    from mesoscales.generate import cloud, radii_uniform

    cfg = load("paper")
    res = {"cores": os.cpu_count(), "runs": []}
    for n in ns:
        r = radii_uniform(n, cfg.sample.r_min, cfg.sample.r_max, seed=1)
        pk = cloud(r, seed=2, solid_fraction=0.12)
        # a moderately dense state: shrink the box around the cloud (walls only, quick)
        steps = 20_000 if n <= 2000 else 3_000
        with Engine(pk, cfg.material, cfg.sample.density) as eng:
            servo = WallServo((0, 1, 2), np.full(3, 2e4), gain=1.0, max_rate=50.0)
            for _ in range(30):
                servo.update(eng, 100)
                eng.run(100)
            t = time.perf_counter()
            done = 0
            while done < steps:
                servo.update(eng, 100)
                eng.run(100)
                done += 100
            ours = n * steps / (time.perf_counter() - t)
            # the same state and physics as a plain input: write data + input, run lmp
            tmp = Path(tempfile.mkdtemp())
            eng.lmp.command(f"write_data {tmp}/state.data pair ij")
            walls = eng.walls.as_vector()
            lines = [
                "units si", "atom_style sphere 1", "boundary m m m", "comm_modify vel yes", f"read_data {tmp}/state.data",
                "pair_style granular",
            ]
            from mesoscales.dem.contact import pair_coeff_commands, representative_radii

            lines += pair_coeff_commands(representative_radii(eng.edges) * eng.scale, young_modulus=cfg.material.young_modulus,
                                         stiffness_ratio=cfg.material.stiffness_ratio, friction=eng.friction,
                                         restitution=cfg.material.restitution)
            lines += [f"neighbor {0.2 * eng.radii().min():.6g} bin", "neigh_modify delay 0 every 1 check yes",
                      "fix integrate all nve/sphere", f"fix cundall all damping/cundall {cfg.material.cundall_damping} {cfg.material.cundall_damping}"]
            per = eng.n_types // eng.n_wall
            kw = eng.wall_stiffness()
            for g in range(eng.n_wall):
                lines.append(f"group wg{g + 1} type {g * per + 1}:{(g + 1) * per}")
            for f, name in enumerate(("xlo", "xhi", "ylo", "yhi", "zlo", "zhi")):
                # the walls move as in ours (equal-style displacement variable, constant speed)
                lines.append(f"variable D{name} equal {'-' if f % 2 else ''}1e-4*time")
                lines.append(wall_region_command(f, walls[f], f"D{name}"))
                lines += [wall_fix_command(f"W{name}{g}", f"wg{g + 1}", kw[g], cfg.material.restitution, f"R{name}")
                          for g in range(eng.n_wall)]
            lines += [f"timestep {eng.dt:.10g}", "thermo 0", "run 100", f"run {steps}"]
            (tmp / "in.bench").write_text("\n".join(lines) + "\n")
        lmp = shutil.which("lmp") or str(Path(sys.executable).parent / "lmp")
        t = time.perf_counter()
        out = subprocess.run([lmp, "-in", "in.bench", "-log", "log.lammps", "-screen", "none"], cwd=tmp, capture_output=True, text=True)
        wall = time.perf_counter() - t
        log = (tmp / "log.lammps").read_text() if (tmp / "log.lammps").exists() else ""
        loop = [float(l.split()[3]) for l in log.splitlines() if l.startswith("Loop time of")]
        plain = n * steps / loop[-1] if loop else float("nan")
        res["runs"].append({"n": n, "steps": steps, "ours_atom_steps_per_s": ours, "plain_lmp_atom_steps_per_s": plain,
                            "ratio": ours / plain, "lmp_rc": out.returncode, "lmp_wall_s": wall})
        print(res["runs"][-1], flush=True)
        shutil.rmtree(tmp, ignore_errors=True)
    (Path(__file__).parent / "results" / "dem.json").write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [1000])
