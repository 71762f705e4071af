#!/usr/bin/env python
"""Settings compared on one packing by their ensembles' window means of q (issue 8).

    python benchmarks/paired_settings.py NAME --baseline LABEL --setting LABEL=DIR1,DIR2,... \
        [--setting ...] [--sample medium] [--note LABEL::TEXT ...] [--reading TEXT]

Each setting is an ensemble of realizations of one packing (``realizations.py``: the same
prepared packing, centres jittered by 1e-9 r_mean; seed 0 is the packing itself), each member
a ``mesoscales triaxial`` output directory (finished or still running: its curve up to the last
checkpoint) or a stored curve (``results/paper_curves/*.json``). A cost knob is judged here by
what it changes on average, not on one curve: from 1 % strain on one realization's q is a train
of slips and its window means scatter by ~1 kPa, while before the first slips (0.4-1 %) they
scatter by ~0.5 kPa.

For every setting: each member's mean q over the windows of ``paper_speed.MEAN_WINDOWS`` (from
its own curve: a run only to 5 % counts in the first two), their mean, sd and count, and the
members' DEM wall time. Each setting is set against the baseline: the difference of the means in
% of the baseline's, its standard error (the sd of one realization pooled over every setting,
and with ``--pool-sd-with results/paper_speed.json`` over that file's ensembles of another
packing too, degrees of freedom as weights, times sqrt(1/K + 1/K_base)), and the chance, a
normal with a flat prior, that the true difference is beyond +-2 % (the bar of issue 8).

Writes results/paired_NAME.json and results/paired_NAME.png; ``make_readme.py`` renders every
paired_*.json as a section.
"""
from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import numpy as np

from paper_speed import (GRID, MEAN_WINDOWS, WINDOW_NAMES, _knobs, _window_means, curves, labelled_dirs, p_beyond,
                         pooled_sd, store)

OUT = Path(__file__).parent / "results"


def member_stats(dirs: list[str], sample: str, label: str) -> dict:
    """Window means of each member (``dirs``) and their mean / sd / count per window."""
    rows = []
    for k, d in enumerate(dirs):
        c = curves(Path(d))
        if sample not in c:
            raise SystemExit(f"{d}: no sample {sample!r} (has {', '.join(c)})")
        v = c[sample]
        rows.append({"dir": d, "strain_max": v["strain_max"], "partial": bool(v.get("partial", False)),
                     "dem_wall_time_s": v["dem_wall_time_s"], "dem_steps": v["dem_steps"], "knobs": _knobs(v["config"]),
                     "window_mean_q_kpa": _window_means(v["q"]), "q": v["q"]})
        if not Path(d).suffix == ".json":  # keep the curve, so that the results dirs may go
            store(f"{label} realization {k}", Path(d), {sample: v})
    wm = np.array([r["window_mean_q_kpa"] for r in rows])
    n = np.isfinite(wm).sum(axis=0)
    mean = [float(np.nanmean(wm[:, j])) if n[j] else float("nan") for j in range(wm.shape[1])]
    sd = [float(np.nanstd(wm[:, j], ddof=1)) if n[j] >= 2 else float("nan") for j in range(wm.shape[1])]
    return {"members": rows, "window_members": n.tolist(), "window_mean_q_kpa_mean": mean, "window_mean_q_kpa_std": sd}


def other_ensembles(path: Path, sample: str) -> list[dict]:
    """The ensembles of a ``paper_speed.json`` (another packing of the same protocol), for the
    pooled sd: one realization's scatter is a property of the protocol and N, which a few
    members of one setting estimate poorly."""
    d = json.loads(path.read_text())
    return [e["samples"][sample] for e in d.get("ensembles", []) if sample in e["samples"]]


def against(base: dict, s: dict, sd: list[float]) -> dict:
    """``s``'s window means against ``base``'s: difference [% of base], its standard error, P(beyond 2 %)."""
    diff, se, pb = [], [], []
    for j in range(len(MEAN_WINDOWS)):
        kb, ks = base["window_members"][j], s["window_members"][j]
        mb, ms = base["window_mean_q_kpa_mean"][j], s["window_mean_q_kpa_mean"][j]
        if not (kb and ks and math.isfinite(sd[j])):
            diff.append(float("nan")), se.append(float("nan")), pb.append(float("nan"))
            continue
        diff.append(100 * (ms / mb - 1))
        se.append(100 * sd[j] * math.sqrt(1 / kb + 1 / ks) / mb)
        pb.append(p_beyond(diff[-1], se[-1]))
    return {"difference_pct": diff, "se_pct": se, "p_beyond_2pct": pb}


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 5.4))
    for i, s in enumerate(res["settings"]):
        col = f"C{i}"
        for k, m in enumerate(s["members"]):
            q = np.asarray(m["q"])
            a1.plot(100 * GRID[:q.size], q / 1e3, color=col, lw=0.8, alpha=0.7, label=s["label"] if k == 0 else None)
        x = np.arange(len(MEAN_WINDOWS)) + (i - (len(res["settings"]) - 1) / 2) * 0.12
        mean = np.array(s["window_mean_q_kpa_mean"])
        base = np.array(res["settings"][0]["window_mean_q_kpa_mean"])
        se = np.array(res["pooled_sd_kpa"]) / np.sqrt(np.maximum(s["window_members"], 1))
        a2.errorbar(x, 100 * (mean / base - 1), yerr=100 * se / base, fmt="o", color=col, capsize=3,
                    label=f"{s['label']} (K = {max(s['window_members'])})")
    a1.set_xlabel("|eps_zz| [%]"), a1.set_ylabel("q [kPa]"), a1.set_title(f"{res['sample']}: every member")
    a1.legend(fontsize=7)
    a2.axhspan(-2, 2, color="0.9", label="+-2 % (issue 8)")
    a2.axhline(0, color="0.5", lw=0.8)
    a2.set_xticks(range(len(MEAN_WINDOWS)), [f"{100 * a:g}-{100 * b:g} %" for a, b in MEAN_WINDOWS])
    a2.set_ylabel(f"window mean q vs {res['baseline']} [%]")
    a2.set_title("ensemble means, +- 1 standard error")
    a2.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("name", help="results/paired_NAME.json")
    ap.add_argument("--setting", action="append", required=True, metavar="LABEL=DIR1,DIR2,...")
    ap.add_argument("--baseline", help="the LABEL the others are set against (default: the first)")
    ap.add_argument("--sample", default="medium")
    ap.add_argument("--note", action="append", default=[], metavar="LABEL::TEXT")
    ap.add_argument("--reading", default="")
    ap.add_argument("--pool-sd-with", metavar="PAPER_SPEED_JSON",
                    help="pool the sd of one realization with that file's ensembles too (another packing)")
    a = ap.parse_args()
    if not a.name.replace("_", "").isalnum():
        ap.error(f"NAME {a.name!r}: letters, digits and _ only")
    pairs = []
    for s in a.setting:
        try:
            label, dirs = labelled_dirs(s, "--setting")
        except ValueError as exc:
            ap.error(str(exc))
        pairs.append((label, [str(d) for d in dirs]))
    labels = [p[0] for p in pairs]
    if len(set(labels)) != len(labels):
        ap.error("--setting: the labels must differ")
    base = a.baseline or labels[0]
    if base not in labels:
        ap.error(f"--baseline {base!r}: not one of the settings ({', '.join(labels)})")
    notes = dict(n.split("::", 1) for n in a.note)
    pairs.sort(key=lambda p: p[0] != base)  # the baseline first
    settings = [{"label": label, "note": notes.get(label, ""), **member_stats(dirs, a.sample, label)}
                for label, dirs in pairs]
    extra = other_ensembles(Path(a.pool_sd_with), a.sample) if a.pool_sd_with else []
    sd, dof = pooled_sd(settings + extra)
    own_sd, _ = pooled_sd(settings)
    for s in settings[1:]:
        s["against_baseline"] = against(settings[0], s, sd)
    res = {"cores": os.cpu_count(), "sample": a.sample, "baseline": base, "windows": [list(w) for w in MEAN_WINDOWS],
           "window_names": WINDOW_NAMES, "pooled_sd_kpa": sd, "pooled_sd_dof": dof, "own_sd_kpa": own_sd,
           "sd_pooled_with": a.pool_sd_with or "", "settings": settings, "reading": a.reading}
    OUT.mkdir(exist_ok=True)
    plot(res, OUT / f"paired_{a.name}.png")
    for s in settings:
        for m in s["members"]:
            m["q"] = np.asarray(m["q"]).tolist()
    (OUT / f"paired_{a.name}.json").write_text(json.dumps(res, indent=1))
    for s in settings:
        ab = s.get("against_baseline")
        txt = "" if ab is None else "  vs baseline " + " / ".join(
            f"{x:+.1f}+-{e:.1f} %" for x, e in zip(ab["difference_pct"], ab["se_pct"]))
        print(s["label"], [round(x, 2) for x in s["window_mean_q_kpa_mean"]], s["window_members"], txt)


if __name__ == "__main__":
    main()
