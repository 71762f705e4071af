#!/usr/bin/env python
"""Where the time of a triaxial step goes (issue 8): LAMMPS' own timer breakdown (Pair, Neigh,
Comm, Modify, Output, Other) summed over the chunks of the `paper` preset's servo loop with the
axial walls moving at the preset's strain rate, the neighbour-list builds, and the time spent in
Python between the LAMMPS runs (servo, wall set-up), on a prepared packing, one core; then what
each group of fixes inside `Modify` costs (:func:`fix_costs`).

    python benchmarks/dem_profile.py PACKING [--chunks 800] [--warmup 200] [--fix-chunks 2] \
        [--set SECTION.KEY=VALUE ...]

The engine's runs normally end with ``post no`` (no summary); here each chunk's run is issued
with ``post yes`` and LAMMPS writes its breakdown to a log file, which is parsed and summed.
``post yes`` adds only the summary after each run, outside the loop times summed here. Writes
results/dem_profile.json.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import tempfile
import time
from pathlib import Path

import numpy as np

from _servo_loop import cpu_model, sheared_engine

OUT = Path(__file__).parent / "results"
SECTIONS = ("Pair", "Neigh", "Comm", "Modify", "Output", "Other")


def parse_log(text: str) -> dict:
    """Summed LAMMPS loop times [s] per section, the loop time and the neighbour-list builds of
    every run summary in ``text``. LAMMPS counts the builds from the last set-up on (a run with
    ``pre no`` continues the count), so a run's builds are its count less the run's before it,
    or its whole count after a set-up (the count fell)."""
    out = {s: 0.0 for s in SECTIONS}
    for s in SECTIONS:  # "Pair    | 0.1 | 0.1 | 0.1 |   0.0 | 55.1" (min / avg / max: the avg); "Other   |   | 0.1 |"
        for m in re.finditer(rf"^{s}\s*\|\s*[0-9.eE+-]*\s*\|\s*([0-9.eE+-]+)", text, re.M):
            out[s] += float(m.group(1))
    out["loop"] = sum(float(m.group(1)) for m in re.finditer(r"^Loop time of ([0-9.eE+-]+)", text, re.M))
    out["runs"] = len(re.findall(r"^Loop time of", text, re.M))
    counts = [int(m.group(1)) for m in re.finditer(r"^Neighbor list builds = (\d+)", text, re.M)]
    out["neighbor_builds"] = sum(c - p if c >= p else c for p, c in zip([0] + counts[:-1], counts))
    out["dangerous_builds"] = max([int(m.group(1)) for m in re.finditer(r"^Dangerous builds = (\d+)", text, re.M)] or [0])
    return out


def fix_costs(eng, M: int, servo, vz: float, chunks: int, repeats: int = 40) -> dict:
    """What each group of the triaxial loop's fixes costs [ms per step], found by running a second
    copy of it: the 12 wall fixes again on the same groups and regions with their stiffness x 1e-30
    (the same contact search and force evaluation, forces of no consequence), the Cundall damping
    again with coefficients 1e-30, or two more ``fix store/force``. Removing the walls instead would
    let the packing expand and lose contacts, which would make the pair forces cheaper too; with a
    copy the state stays as it was. Blocks of ``chunks`` servo chunks, the copies' blocks each
    between two without them, ``repeats`` times, in process CPU time; the cost is the median over
    the repeats of a copy's block less the mean of the two blocks around it, with the quartiles of
    those differences. On a shared virtual machine the speed drifts by +-20 % over seconds (other
    guests), more than a fix costs: only short blocks paired with their neighbours cancel it."""
    from mesoscales.dem.engine import WALL_NAMES, wall_fix_command
    from mesoscales.dem.protocol import _advance_axial

    L = eng.lmp
    walls = []
    for name in WALL_NAMES:  # as Engine._place_walls makes them
        for g in range(1, eng.n_wall + 1):
            walls.append(wall_fix_command(f"Dup{name}{g}", eng.wall_fix_group(name, g), 1e-30 * eng._wall_k[g - 1],
                                          eng.mat.restitution, f"R{name}"))
    copies = {"walls": walls, "damping": ["fix dupcundall all damping/cundall 1e-30 1e-30"],
              "store_force": ["fix dupsfa all store/force", "fix dupsfb all store/force"]}

    def block() -> float:
        t = time.process_time()
        for _ in range(chunks):
            _advance_axial(eng, servo, M, vz)
            eng.run(M)
        return 1e3 * (time.process_time() - t) / (chunks * M)

    times = {"none": [], **{k: [] for k in copies}}
    times["none"].append(block())
    for _ in range(repeats):
        for key, cmds in copies.items():
            L.commands_list(cmds)
            eng._needs_setup = True  # a fix added or removed needs a set-up (pre no would crash)
            times[key].append(block())
            L.commands_list([f"unfix {c.split()[1]}" for c in cmds])
            eng._needs_setup = True
            times["none"].append(block())
    none = np.array(times["none"])  # none[0], then after each copy's block one without
    diffs = {}
    for i, key in enumerate(copies):
        idx = np.arange(repeats) * len(copies) + i  # the block without copies before this copy's block
        diffs[key] = np.array(times[key]) - 0.5 * (none[idx] + none[idx + 1])
    return {"chunks_per_block": chunks, "repeats": repeats, "ms_per_step_blocks": times,
            "base_ms_per_step": float(np.median(none)),
            "cost_ms_per_step": {k: float(np.median(v)) for k, v in diffs.items()},
            "cost_quartiles_ms_per_step": {k: np.percentile(v, [25, 75]).tolist() for k, v in diffs.items()}}


def main() -> None:
    from mesoscales import __version__
    from mesoscales.config import load, parse_override
    from mesoscales.dem.protocol import _advance_axial
    from mesoscales.io import read_packing_text

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packing", help="a prepared packing, e.g. RESULTS/prepared_medium.txt")
    ap.add_argument("--chunks", type=int, default=800)
    ap.add_argument("--warmup", type=int, default=200, help="chunks of shear before the timed ones")
    ap.add_argument("--fix-chunks", type=int, default=2, help="servo chunks per block of the fix breakdown (0: none; default 2)")
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args()
    if a.chunks < 1 or a.warmup < 0 or a.fix_chunks < 0:
        ap.error("--chunks must be >= 1, --warmup and --fix-chunks >= 0")
    cfg = load(a.preset, overrides=dict(parse_override(s) for s in a.set))
    pk = read_packing_text(Path(a.packing))
    eng, M, servo, vz = sheared_engine(pk, cfg, a.warmup)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            log = os.path.join(tmp, "profile.log")
            eng.lmp.command(f"log {log}")
            command = eng.lmp.command

            def with_summary(cmd: str) -> None:  # each chunk's run with its timer breakdown
                command(cmd.replace(" post no", " post yes") if cmd.startswith("run ") else cmd)

            eng.lmp.command = with_summary
            t = time.perf_counter()
            for _ in range(a.chunks):
                _advance_axial(eng, servo, M, vz)
                eng.run(M)
            wall = time.perf_counter() - t
            eng.lmp.command = command
            command("log none")
            prof = parse_log(Path(log).read_text())
        steps = a.chunks * M
        fixes = fix_costs(eng, M, servo, vz, a.fix_chunks) if a.fix_chunks else None
    finally:
        eng.close()
    if prof["runs"] != a.chunks:
        raise SystemExit(f"parsed {prof['runs']} run summaries of {a.chunks} chunks: the log format changed?")
    per_step = {s: 1e3 * prof[s] / steps for s in SECTIONS}
    python_ms = 1e3 * (wall - prof["loop"]) / steps
    res = {"cores": os.cpu_count(), "mesoscales": __version__, "packing": a.packing, "n_particles": pk.n,
           "preset": a.preset, "overrides": a.set, "chunk_steps": M, "chunks": a.chunks, "warmup_chunks": a.warmup,
           "steps": steps, "wall_s": wall, "ms_per_step": 1e3 * wall / steps, "section_ms_per_step": per_step,
           "python_ms_per_step": python_ms, "neighbor_builds": prof["neighbor_builds"],
           "steps_per_build": steps / max(prof["neighbor_builds"], 1), "dangerous_builds": prof["dangerous_builds"],
           "strain_rate": cfg.triaxial.strain_rate, "cpu": cpu_model(), "fix_costs": fixes}
    from mesoscales.io import atomic_write_text

    atomic_write_text(OUT / "dem_profile.json", json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
