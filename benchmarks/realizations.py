#!/usr/bin/env python
"""Realizations of one triaxial test: the noise floor of a stress-strain curve (issue 8).

    python benchmarks/realizations.py PACKING OUT --seeds 1 2 3 [--preset paper] [--ranks 2] \
        [--jitter 1e-9] [--set SECTION.KEY=VALUE ...]

A granular packing amplifies any perturbation chaotically, so two triaxial tests of the same
packing with the same knobs give two different q(eps) curves once the shear has rearranged the
contacts. Their difference is the noise of one sample, which no cost knob can remove. For each
seed this writes ``OUT/seed_<k>/packing.txt``: PACKING with every centre moved by a Gaussian of
``jitter`` x the mean radius per coordinate (default 1e-9: the overlaps change by ~1e-7 of
themselves, far below anything the test resolves), and runs
``mpiexec -n RANKS mesoscales triaxial --preset PRESET`` on it into ``OUT/seed_<k>``. A finished
seed is skipped and a killed one resumes from its checkpoint (the CLI's), so the script can be
rerun; invocations for other seeds may run at once on one OUT (one core each: ``--ranks 1``), the
log ``OUT/realizations.json`` is updated under a lock. Seed 0 means no jitter: PACKING itself.

Compare the realizations with ``paper_speed.py --ensemble LABEL=OUT/seed_*``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from mesoscales.io import Packing, read_packing_text, write_packing_text


def jittered(packing: Packing, seed: int, jitter: float) -> Packing:
    """``packing`` with its centres moved by N(0, (jitter r_mean)^2) per coordinate (seed 0: none)."""
    if seed == 0:
        return packing
    rng = np.random.default_rng(seed)
    return Packing(packing.positions + rng.normal(0.0, jitter * packing.r_mean, packing.positions.shape),
                   packing.radii, packing.box)


def update_json(path: Path, default: dict, change: Callable[[dict], bool]) -> dict:
    """Under a lock (``path`` with suffix .lock): re-read the JSON ``path`` (``default`` where there
    is none), apply ``change`` to it and, where it returns True, replace the file atomically, so
    that invocations that run at once keep each other's entries; returns the data."""
    import fcntl

    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        data = json.loads(path.read_text()) if path.exists() else default
        if change(data):
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(json.dumps(data, indent=1))
            tmp.replace(path)
    return data


def _log_run(path: Path, packing: str, seed: int, entry: dict) -> None:
    """Set ``runs[seed]`` of the log ``path`` to ``entry`` (:func:`update_json`: two invocations on
    one OUT, other seeds at once, keep each other's entries)."""

    def change(log: dict) -> bool:
        log["runs"][str(seed)] = entry
        return True

    update_json(path, {"packing": packing, "runs": {}}, change)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packing", help="a prepared packing, e.g. RESULTS/prepared_medium.txt")
    ap.add_argument("out")
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--jitter", type=float, default=1e-9, help="of the mean radius (0 < jitter <= 1e-3)")
    ap.add_argument("--name", help="sample name (default: from the file name, prepared_<name>.txt)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args()
    if not 0 < a.jitter <= 1e-3:
        ap.error(f"--jitter {a.jitter}: must be in (0, 1e-3] (a fraction of the mean radius)")
    if min(a.seeds) < 0:
        ap.error("--seeds: must be >= 0")
    bindir = os.path.dirname(sys.executable)
    mpiexec, cli = shutil.which("mpiexec", path=bindir), shutil.which("mesoscales", path=bindir)
    if cli is None or (a.ranks > 1 and mpiexec is None):
        sys.exit(f"mesoscales / mpiexec not found in {bindir}: pip install -e . mpich")
    src = Path(a.packing)
    name = a.name or src.stem.removeprefix("prepared_")
    base = read_packing_text(src)
    header = "".join(line[2:] for line in src.read_text().splitlines(keepends=True)[:1] if line.startswith("# "))
    out = Path(a.out)
    log_p = out / "realizations.json"
    out.mkdir(parents=True, exist_ok=True)
    for seed in a.seeds:
        d = out / f"seed_{seed}"
        d.mkdir(parents=True, exist_ok=True)
        pk = d / "packing.txt"
        if not pk.exists():
            write_packing_text(pk, jittered(base, seed, a.jitter),
                               header=header.strip() + ("\nnot jittered (seed 0)" if seed == 0 else
                                                        f"\njittered: seed {seed}, {a.jitter:g} x r_mean"))
        cmd = ([mpiexec, "-n", str(a.ranks)] if a.ranks > 1 else []) + [
            cli, "triaxial", "--preset", a.preset, "--out", str(d), "--name", name, str(pk)]
        for s in a.set:
            cmd += ["--set", s]
        entry = {"dir": str(d), "jitter": 0.0 if seed == 0 else a.jitter, "ranks": a.ranks, "command": " ".join(cmd)}
        # the command is logged before it runs, so that paper_speed.py can read an unfinished
        # test's config (its curve up to the last checkpoint); its wall time once it has finished
        _log_run(log_p, str(src), seed, {**entry, "running": True})
        t = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t
        _log_run(log_p, str(src), seed, {**entry, "wall_s": wall})
        print(f"seed {seed}: {d} ({wall:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
