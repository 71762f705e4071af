#!/usr/bin/env python
"""DEM throughput: atom-steps per second of our servo-driven engine vs the same physics as a
plain LAMMPS input run by the wheel's `lmp` binary, in the same run (ratio target >= 0.9), and vs
LIGGGHTS (Debian's `liggghts`, where installed; skipped with a message where not) on the same
state: `pair_style gran model hooke/stiffness tangential history` with the same per-type-pair
k_n, k_t, friction and restitution damping, six fixed primitive plane walls, no Cundall damping
(LIGGGHTS has none), on one core and on 2 ranks (its own Open MPI `/usr/bin/mpiexec`).

Usage: python benchmarks/dem_bench.py [N ...]   (default 1000; 10000 takes a few minutes)
       python benchmarks/dem_bench.py --packing DIR/prepared_medium.txt   (a dense prepared state)
Writes benchmarks/results/dem.json (dem_packed.json with --packing).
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


def liggghts_input(eng, cfg, tmp: Path, walls, steps: int) -> str:
    """A LIGGGHTS 3.8 input of the engine's state (``tmp/state.data``) and contact law."""
    from mesoscales.dem.contact import normal_stiffness, representative_radii

    rep = representative_radii(eng.edges) * eng.scale
    nt = rep.size
    ri, rj = np.meshgrid(rep, rep, indexing="ij")
    kn = normal_stiffness(ri, rj, cfg.material.young_modulus)
    m = cfg.sample.density * 4 / 3 * np.pi * rep**3
    meff = np.outer(m, m) / (m[:, None] + m[None, :])
    e = cfg.material.restitution
    # viscous damping of restitution e: gamma_n m_eff = 2 sqrt(k m_eff) (-ln e) / sqrt(pi^2 + ln^2 e)
    gn = 2 * np.sqrt(kn / meff) * (-np.log(e)) / np.sqrt(np.pi**2 + np.log(e) ** 2)

    def table(name, a):
        return f"fix p_{name} all property/global {name} peratomtypepair {nt} " + " ".join(f"{v:.8g}" for v in a.ravel())

    eng.lmp.command(f"write_data {tmp}/state_liggghts.data nocoeff")
    lines = ["units si", "atom_style granular", "atom_modify map array", "boundary m m m", "newton off",
             "communicate single vel yes", f"read_data {tmp}/state_liggghts.data",
             f"neighbor {0.2 * eng.radii().min():.6g} bin", "neigh_modify delay 0",
             table("kn", kn), table("kt", cfg.material.stiffness_ratio * kn), table("gamman", gn),
             table("gammat", gn), table("coefficientFriction", np.full((nt, nt), eng.friction)),
             "pair_style gran model hooke/stiffness tangential history", "pair_coeff * *"]
    for f, (axis, x) in enumerate(zip("xxyyzz", walls)):
        lines.append(f"fix w{f} all wall/gran model hooke/stiffness tangential history primitive type 1 {axis}plane {x:.10g}")
    lines += ["fix integrate all nve/sphere", f"timestep {eng.dt:.10g}", "thermo 0", "run 100", f"run {steps}"]
    (tmp / "in.liggghts").write_text("\n".join(lines) + "\n")
    return "in.liggghts"


def _loop_rate(log: Path, n: int, steps: int) -> float:
    text = log.read_text() if log.exists() else ""
    loop = [float(l.split()[3]) for l in text.splitlines() if l.startswith("Loop time of")]
    return n * steps / loop[-1] if len(loop) >= 2 else float("nan")


def liggghts(tmp: Path, infile: str, n: int, steps: int) -> dict:
    """Atom-steps/s of LIGGGHTS on one core and on 2 ranks, or the reason it was skipped."""
    exe = shutil.which("liggghts")
    if exe is None:
        msg = "skipped: liggghts not installed (apt install liggghts)"
        print(msg, flush=True)
        return {"liggghts": msg}
    out = {}
    for ranks in (1, 2):
        cmd = [exe, "-in", infile, "-log", f"log.liggghts{ranks}", "-screen", "none"]
        if ranks > 1:  # Debian's liggghts is linked with Open MPI: its own launcher, not the wheel's
            if not Path("/usr/bin/mpiexec").exists():
                continue
            cmd = ["/usr/bin/mpiexec", "--allow-run-as-root", "--oversubscribe", "-n", str(ranks)] + cmd
        r = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True)
        rate = _loop_rate(tmp / f"log.liggghts{ranks}", n, steps)
        out[f"liggghts_{ranks}_rank_atom_steps_per_s"] = rate
        if r.returncode != 0 or not np.isfinite(rate):
            out[f"liggghts_{ranks}_rank_error"] = (r.stderr or r.stdout)[-300:]
    return out


def main(ns, packing=None):
    from mesoscales.config import load
    from mesoscales.dem.engine import Engine, wall_fix_command, wall_region_command
    from mesoscales.dem.protocol import WallServo
    from mesoscales.generate import cloud, radii_uniform
    from mesoscales.io import read_packing_text

    cfg = load("paper")
    out_file = Path(__file__).parent / "results" / ("dem_packed.json" if packing else "dem.json")
    res = {"cores": os.cpu_count(), "runs": [], "state": f"prepared packing {packing}" if packing else
           "a seeded cloud (solid fraction 0.12) squeezed by the wall servo for 3000 steps: a dilute state"}
    for n in ([None] if packing else ns):
        if packing:
            pk = read_packing_text(packing)
            n = pk.n
        else:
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
            from mesoscales.dem.contact import material_pair_coeffs, representative_radii

            lines += material_pair_coeffs(representative_radii(eng.edges) * eng.scale, cfg.material, eng.friction)
            lines += [f"neighbor {0.2 * eng.radii().min():.6g} bin", "neigh_modify delay 0 every 1 check yes",
                      "fix integrate all nve/sphere"]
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
            # damping last: it sees the whole force, walls included (as ours)
            lines.append(f"fix cundall all damping/cundall {cfg.material.cundall_damping} {cfg.material.cundall_damping}")
            lines += [f"timestep {eng.dt:.10g}", "thermo 0", "run 100", f"run {steps}"]
            (tmp / "in.bench").write_text("\n".join(lines) + "\n")
            ligg = liggghts_input(eng, cfg, tmp, walls, steps)
        lmp = shutil.which("lmp") or str(Path(sys.executable).parent / "lmp")
        t = time.perf_counter()
        out = subprocess.run([lmp, "-in", "in.bench", "-log", "log.lammps", "-screen", "none"], cwd=tmp, capture_output=True, text=True)
        wall = time.perf_counter() - t
        plain = _loop_rate(tmp / "log.lammps", n, steps)
        row = {"n": n, "steps": steps, "ours_atom_steps_per_s": ours, "plain_lmp_atom_steps_per_s": plain,
               "ratio": ours / plain, "lmp_rc": out.returncode, "lmp_wall_s": wall}
        row.update(liggghts(tmp, ligg, n, steps))
        res["runs"].append(row)
        print(res["runs"][-1], flush=True)
        shutil.rmtree(tmp, ignore_errors=True)
    out_file.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    args = sys.argv[1:]
    if args[:1] == ["--packing"]:  # a dense prepared state, e.g. a paper run's prepared_medium.txt
        main([], packing=args[1])
    else:
        main([int(a) for a in args] or [1000])
