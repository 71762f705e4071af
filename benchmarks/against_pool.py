#!/usr/bin/env python
"""One more ensemble against the slow pool stored in ``results/paper_speed.json`` (issue 8).

    python benchmarks/against_pool.py LABEL DIR1 DIR2 ... [--sample medium] [--note "how it was made"]

``paper_speed.py`` pools every slow realization (no density scaling, a constant rate no faster
than the reference's) into one reference per strain window and sets each ensemble's window means
against it. Rerunning it needs every run it compares; this sets the realizations in ``DIR1 DIR2
...`` (``realizations.py`` outputs, or any directories with ``macro_<sample>.nc``) against the pool
as stored, the same way: the excess of their mean over the pool's mean, its standard error (the
pool's sd of one realization, sd sqrt(1/n + 1/K)) and the chance that the true excess is beyond
+-2 % (a normal, flat prior). Windows a member does not reach count without it; with no member
there they are NaN. A member that is a whole ``run_all.py`` study (its ``run_all.log``) also gives
its stage times (``studies``: what ``tests/test_dem_study.py`` sets the cost estimate against)
and its config (``study_configs``, from its ``dem_config.json``).
Writes ``results/against_pool.json`` (one entry per LABEL, others kept).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import paper_speed as ps

OUT = Path(__file__).parent / "results"


def against(pool: dict, members: list[dict], sample: str) -> dict:
    """The window means of ``members`` (curves as :func:`paper_speed.curves` gives them) and
    their mean's excess over the stored ``pool`` of ``sample``, in % of the pool's mean."""
    e = ps.ensemble({}, members)[sample]
    mean = np.array(pool["window_mean_q_kpa"])
    return {"members": e["members"], "window_members": e["window_members"], "window_mean_q_kpa": e["window_mean_q_kpa"],
            "window_mean_q_kpa_mean": e["window_mean_q_kpa_mean"], "pool_window_mean_q_kpa": mean.tolist(),
            **ps.excess_over_pool(mean, np.array(pool["window_members"]), np.array(pool["pooled_sd_kpa"]), e),
            "pairwise_max_error_1pct": e["pairwise_max_error_1pct"], "dem_wall_time_s": e["dem_wall_time_s"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("label")
    ap.add_argument("dirs", nargs="+", help="the ensemble's realizations")
    ap.add_argument("--sample", default="medium")
    ap.add_argument("--note", default="", help="how the ensemble was made (benchmarks/README.md shows it)")
    a = ap.parse_args()
    res = json.loads((OUT / "paper_speed.json").read_text())
    pool = (res.get("slow_pool") or {}).get(a.sample)
    if pool is None:
        raise SystemExit(f"results/paper_speed.json holds no slow pool of sample {a.sample!r}")
    members = [ps.curves(Path(d)) for d in a.dirs]
    missing = [d for d, m in zip(a.dirs, members) if a.sample not in m]
    if missing:
        raise SystemExit(f"no sample {a.sample!r} in {', '.join(missing)}")
    row = against(pool, members, a.sample)
    knobs = members[0][a.sample]["config"]
    studies = {d: st for d in a.dirs if (st := ps.stage_times(Path(d)))}
    # the whole study's config (run_all --cores writes it): its samples may have triaxial keys of
    # their own, which the member's config (that of its sample's test) does not show
    study_configs = {d: json.loads((Path(d) / "dem_config.json").read_text()) for d in studies
                     if (Path(d) / "dem_config.json").exists()}
    row.update(label=a.label, sample=a.sample, dirs=a.dirs, note=a.note, config=knobs, studies=studies,
               study_configs=study_configs, pool_members=[m["label"] for m in pool["members"]])
    path = OUT / "against_pool.json"
    allr = json.loads(path.read_text()) if path.exists() else {}
    allr[a.label] = row
    from mesoscales.io import atomic_write_text

    atomic_write_text(path, json.dumps(allr, indent=1))  # NaN where no member reaches a window, as paper_speed.json
    print(json.dumps({k: row[k] for k in ("window_mean_q_kpa_mean", "excess_pct", "se_pct", "p_beyond_2pct")}, indent=1))


if __name__ == "__main__":
    main()
