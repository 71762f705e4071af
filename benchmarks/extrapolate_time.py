#!/usr/bin/env python
"""The `paper` study's wall time under the current preset, extrapolated from a timed run of an
earlier preset by ratios measured in one run on one machine (issue 8).

    python benchmarks/extrapolate_time.py --timed LABEL --paired NAME --base SETTING --new SETTING \
        [--label TEXT] [--note TEXT]

Where a preset changes only triaxial knobs whose cost is a step count times a cost per step, its
study differs from the timed one (``--timed``: a run of ``results/paper_speed.json`` with its
stages) only in the triaxial stage: the preparation reads the same config (checked here:
``preparation_inputs``), and the analyses see the same snapshots (N, count). The triaxial stage
then scales by

- the step ratio, from the configs (``estimate_cost``: shear time / time step, the same
  consolidation), and
- the ratio of the wall time per step, measured on this machine in one run of realizations of
  the two settings (``--paired NAME``: ``results/paired_NAME.json`` of ``paired_settings.py``,
  settings ``--base`` with the timed run's triaxial knobs and ``--new`` with the preset's time
  step; their members' mean DEM wall time over DEM steps; each member ran on one core, two at
  once, as the three tests of ``run_all --cores 2`` do),

so that the machine's own speed (which varies between machines by up to ~3x) cancels. Writes
``results/paper_time_extrapolated.json``: the stages of the timed run, the triaxial ones scaled,
labelled as an extrapolation, with the knobs of the current preset and the ratios used.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from paper_speed import _knobs

OUT = Path(__file__).parent / "results"


def main() -> None:
    from mesoscales.config import from_dict, load
    from mesoscales.dem.study import estimate_cost, preparation_inputs

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--timed", required=True, help="label of a timed run in results/paper_speed.json")
    ap.add_argument("--paired", required=True, help="NAME of results/paired_NAME.json")
    ap.add_argument("--base", required=True, help="its setting with the timed run's time step")
    ap.add_argument("--new", required=True, help="its setting with the preset's time step")
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--label", default="paper, --cores 2 (current preset): extrapolated")
    ap.add_argument("--note", default="")
    ap.add_argument("--supersedes", default="", help="what the preset of the timed runs was (make_readme.py says it)")
    a = ap.parse_args()
    speed = json.loads((OUT / "paper_speed.json").read_text())
    timed = next((r for r in speed["runs"] if r["label"] == a.timed), None)
    if timed is None or not timed["stages_s"]:
        raise SystemExit(f"--timed {a.timed!r}: no run with stages of that label in paper_speed.json")
    paired = json.loads((OUT / f"paired_{a.paired}.json").read_text())
    sets = {s["label"]: s for s in paired["settings"]}
    for k in (a.base, a.new):
        if k not in sets:
            raise SystemExit(f"setting {k!r} not in paired_{a.paired}.json ({', '.join(sets)})")
    # the timed run's config: its tests' (every sample shares the preset), with its overrides
    old = from_dict(next(iter(json.loads((OUT / "paper_curves" / f"{_slug(a.timed)}.json").read_text())["samples"].values()))["config"])
    cfg = load(a.preset, overrides={"preparation.unreachable": old.preparation.unreachable})
    if dataclasses.replace(preparation_inputs(old), name="") != dataclasses.replace(preparation_inputs(cfg), name=""):
        raise SystemExit(f"the preparation of {a.preset!r} differs from the timed run's: time it, do not extrapolate")
    if (old.sample.n_particles, old.triaxial.strain, old.triaxial.snapshot_every) != (
            cfg.sample.n_particles, cfg.triaxial.strain, cfg.triaxial.snapshot_every):
        raise SystemExit("N, the strain or the snapshot interval changed: the analyses differ; time it, do not extrapolate")

    def per_step(s: dict) -> float:
        return float(np.mean([m["dem_wall_time_s"] / m["dem_steps"] for m in s["members"]]))

    r_step = per_step(sets[a.new]) / per_step(sets[a.base])
    r_steps = estimate_cost(cfg)["triaxial_steps"] / estimate_cost(old)["triaxial_steps"]
    st = dict(timed["stages_s"])
    tri = [k for k in st if k.startswith("triaxial")]
    for k in tri:
        st[k] = timed["stages_s"][k] * r_steps * r_step
    dt_tri = st["triaxial tests (wall time)"] - timed["stages_s"]["triaxial tests (wall time)"]
    for k in ("dem_total", "total"):
        st[k] = timed["stages_s"][k] + dt_tri
    res = {"cores": os.cpu_count(), "label": a.label, "extrapolated": True, "timed_run": a.timed,
           "note": a.note, "supersedes": a.supersedes, "knobs": _knobs(json.loads(cfg.to_json())), "stages_s": st,
           "step_ratio": r_steps, "wall_per_step_ratio": r_step,
           "wall_per_step_s": {a.base: per_step(sets[a.base]), a.new: per_step(sets[a.new])},
           "paired": a.paired, "members": {a.base: len(sets[a.base]["members"]), a.new: len(sets[a.new]["members"])}}
    (OUT / "paper_time_extrapolated.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


def _slug(label: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9]+", "_", label).strip("_").lower()


if __name__ == "__main__":
    main()
