#!/usr/bin/env python
"""What the walls cost: the `paper` preset's servo loop on a prepared packing (one core), with

- ours: six moving plane regions (``fix wall/gran/region``, one fix per face and wall group),
  moved continuously, the stress servo reading the wall forces from two ``fix store/force``
  around the fixes; each fix acts on the spheres of its group near its own face (re-assigned
  every chunk, ``Engine._define_shells``);
- whole shells: the same, each fix acting on the spheres of its group near any wall (before the
  face groups; the same trajectory bit for bit);
- all spheres: the same walls acting on the whole wall groups (before the near-wall groups; the
  same trajectory bit for bit, tests/test_engine.py);
- with contacts: the walls as they were before this change, acting on the whole wall groups and
  with the ``contacts`` per-atom output the servo used to read (re-created with it between the
  two ``fix store/force``, so the servo reads the same forces);
- re-created plain walls: the region walls removed, and before every chunk one
  ``fix wall/gran ... {x,y,z}plane lo hi`` per axis and wall group re-created at the new wall
  positions (the walls jump between chunks; no per-contact output, so no servo: the walls close
  in at a fixed speed), as issue 8 suggested (1.6x faster there).

(Without any walls the prepared packing, at 20 kPa, springs apart and LAMMPS loses atoms, so there
is no "no walls" floor here.)

    python benchmarks/dem_walls.py RESULTS_DIR [SAMPLE]

Writes results/dem_walls.json: atom-steps/s of each, and the growth of the process' resident
memory per re-creation (LAMMPS 2024.8.29 leaks when ``fix wall/gran`` is re-created).
"""
import json
import os
import resource
from pathlib import Path

import numpy as np

from _servo_loop import prepared_from_argv, timed_chunks, wall_servo

OUT = Path(__file__).parent / "results"
CHUNKS = 200


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run(pk, cfg, variant: str) -> dict:
    from mesoscales.dem.engine import Engine, wall_fix_command
    from mesoscales.dem.protocol import make_engine, servo_chunk

    Engine.wall_shells = variant in ("ours", "whole shells")
    Engine.use_face_groups = variant == "ours"
    try:
        eng = make_engine(pk, cfg, stage="triaxial")
        eng.wall_shells = Engine.wall_shells
    finally:
        Engine.wall_shells = Engine.use_face_groups = True
    m = servo_chunk(cfg)
    try:
        if variant == "with contacts":
            kw = eng.wall_stiffness()
            eng.lmp.commands_list([f"unfix {fid}" for fid, _ in eng._wall_fixes] + ["unfix wfb"])
            for fid, f in eng._wall_fixes:
                g = int(fid[4:])
                eng.lmp.command(wall_fix_command(fid, f"wg{g}", kw[g - 1], cfg.material.restitution, f"R{fid[1:4]}")
                                + " contacts")
            eng.lmp.command("fix wfb all store/force")
            eng._define_damping()
            eng._needs_setup = True
        eng.run(200)
        if variant == "recreated":
            for fid, _ in eng._wall_fixes:
                eng.lmp.command(f"unfix {fid}")
            eng._wall_fixes = []
        servo = wall_servo(cfg)
        kw = eng.wall_stiffness()
        walls = [eng.walls.lo.copy(), eng.walls.hi.copy()]

        def recreate(k: int) -> None:
            lo, hi = walls
            d = 1e-7 * (hi - lo)  # close in slowly
            walls[:] = [lo + d, hi - d]
            cmds = []
            for a, axis in enumerate("xyz"):
                for g in range(eng.n_wall):
                    fid = f"P{axis}{g}"
                    if k > 0:
                        cmds.append(f"unfix {fid}")
                    cmds.append(f"fix {fid} wg{g + 1} wall/gran granular hooke {kw[g]:.10g} {cfg.material.restitution:.6g} "
                                f"tangential linear_nohistory 0 0 damping coeff_restitution limit_damping "
                                f"{axis}plane {walls[0][a]:.17g} {walls[1][a]:.17g}")
            eng.lmp.commands_list(cmds)
            eng._needs_setup = True

        before = recreate if variant == "recreated" else (lambda k: servo.update(eng, m))
        rss0 = _rss_mb()
        rate = timed_chunks(eng, CHUNKS, m, before)
        return {"variant": variant, "atom_steps_per_s": rate, "steps": CHUNKS * m,
                "rss_growth_mb_per_chunk": (_rss_mb() - rss0) / CHUNKS}
    finally:
        eng.close()


def main() -> None:
    path, cfg, pk = prepared_from_argv()
    rows = []
    for v in ("ours", "whole shells", "all spheres", "with contacts", "recreated") * 2:
        rows.append(run(pk, cfg, v))
        print(rows[-1], flush=True)
    ours = np.mean([r["atom_steps_per_s"] for r in rows if r["variant"] == "ours"])
    for r in rows:
        r["over_ours"] = r["atom_steps_per_s"] / ours
    res = {"cores": os.cpu_count(), "packing": path, "n_particles": pk.n,
           "chunk_steps": rows[0]["steps"] // CHUNKS, "runs": rows}
    OUT.mkdir(exist_ok=True)
    (OUT / "dem_walls.json").write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
