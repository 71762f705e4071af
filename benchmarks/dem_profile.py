#!/usr/bin/env python
"""Where the time of a triaxial step goes (issue 8): LAMMPS' own timer breakdown (Pair, Neigh,
Comm, Modify, Output, Other) summed over the chunks of the `paper` preset's servo loop with the
axial walls moving at the preset's strain rate, the neighbour-list builds, and the time spent in
Python between the LAMMPS runs (servo, wall set-up), on a prepared packing, one core.

    python benchmarks/dem_profile.py PACKING [--chunks 800] [--warmup 200] [--set SECTION.KEY=VALUE ...]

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

from _servo_loop import sheared_engine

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


def main() -> None:
    from mesoscales import __version__
    from mesoscales.config import load, parse_override
    from mesoscales.dem.protocol import _advance_axial
    from mesoscales.io import read_packing_text

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packing", help="a prepared packing, e.g. RESULTS/prepared_medium.txt")
    ap.add_argument("--chunks", type=int, default=800)
    ap.add_argument("--warmup", type=int, default=200, help="chunks of shear before the timed ones")
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args()
    if a.chunks < 1 or a.warmup < 0:
        ap.error("--chunks must be >= 1 and --warmup >= 0")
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
           "strain_rate": cfg.triaxial.strain_rate}
    from mesoscales.io import atomic_write_text

    atomic_write_text(OUT / "dem_profile.json", json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
