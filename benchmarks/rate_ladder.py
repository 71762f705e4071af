#!/usr/bin/env python
"""How q of one sample converges as the strain rate falls, per model setting (issue 8).

    python benchmarks/rate_ladder.py SAMPLE --rung "LADDER@RATE=DIR[,DIR...]" [--rung ...] \
        [--note "how the runs were made"] [--reading "what they say"]

Issue 8's accuracy bar compares a run with one 4x slower. This asks it of each rung of a ladder
of constant-rate runs of one sample that differ only in the rate (RATE, 1/s), for one or more
ladders (LADDER: a model setting, e.g. "Cundall damping 0.2"). DIR is as in
``sample_reference.py``: a ``realizations.py`` or ``run_all.py`` output with ``macro_<SAMPLE>.nc``,
or its curves stored in ``results/paper_curves/*.json``; several directories are the rung's
realizations. Over the strain windows of ``paper_speed.MEAN_WINDOWS`` that every member covers it
gives, per ladder and window:

- each rung's window mean of q (the mean over its members) +- its standard error (the sd of one
  realization, pooled over the ladder's rungs, each about its own mean, over sqrt K: the settings
  of two ladders may scatter differently; where that sd has fewer than 4 degrees of freedom, the
  sd pooled over every ladder's rungs instead);
- the change of q per halving of the rate [% of the slowest rung's q]: the slope of a straight
  line in log2(rate) through the rungs, weighted by their members, +- its standard error; a ladder
  that has reached its quasi-static limit has a slope within noise of 0;
- each rung's difference to the rung 4x slower in the same ladder, where there is one, +- its
  standard error (sd sqrt(1/K + 1/K_slow)), and the chance that it is truly beyond +-2 %.

Writes ``results/rate_ladder_<SAMPLE>.json`` and a chart (``.png``); with ``--tag T``
``results/rate_ladder_<SAMPLE>_<T>.json`` (another packing, other settings: a section of its own,
headed by ``--title``).
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import paper_speed as ps  # noqa: E402
from sample_reference import load_sample, pooled_sd  # noqa: E402

OUT = Path(__file__).parent / "results"


def parse_rung(spec: str) -> tuple[str, float, list[Path]]:
    """``LADDER@RATE=DIR1,DIR2`` -> (ladder, rate [1/s], directories); SystemExit naming --rung
    where a part is missing or the rate is not a number > 0."""
    try:
        head, dirs = ps.labelled_dirs(spec, "--rung")
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    ladder, sep, rate = head.rpartition("@")
    try:
        r = float(rate)
    except ValueError:
        r = float("nan")
    if not sep or not ladder or not (math.isfinite(r) and r > 0):
        raise SystemExit(f"--rung {spec!r}: expected LADDER@RATE=DIR1,DIR2,... with RATE a strain rate > 0 [1/s]")
    return ladder, r, dirs


def ladders(rungs: list[tuple[str, float, list[dict]]], *, min_dof: int = 4) -> dict:
    """The analysis described in the module docstring, for ``rungs`` (ladder, rate, [a curve per
    member, as :func:`paper_speed.curves` gives them for one sample]); a ladder's own sd is used
    where it has at least ``min_dof`` degrees of freedom, else the sd pooled over every ladder."""
    seen = {}
    for lad, rate, _ in rungs:
        if (lad, rate) in seen:
            raise SystemExit(f"ladder {lad!r} has the rate {rate:g} /s twice: give each rate's members in one --rung")
        seen[(lad, rate)] = True
    top = min(c["strain_max"] for _, _, cs in rungs for c in cs)
    windows = [w for w in ps.MEAN_WINDOWS if w[1] <= top + 1e-9]
    if not windows:
        raise SystemExit(f"a member ends at {100 * top:.1f} % strain, before the first window "
                         f"({100 * ps.MEAN_WINDOWS[0][1]:g} %)")
    k = len(windows)
    each = [np.array([ps._window_means(c["q"])[:k] for c in cs]) for _, _, cs in rungs]
    sd_all, dof_all = pooled_sd(each)
    out = {"windows": [list(w) for w in windows], "strain_compared": top, "pooled_sd_kpa": sd_all.tolist(),
           "pooled_sd_dof": dof_all, "min_dof": min_dof, "ladders": []}
    for lad in dict.fromkeys(r[0] for r in rungs):
        idx = sorted((i for i, r in enumerate(rungs) if r[0] == lad), key=lambda i: rungs[i][1])
        rates = np.array([rungs[i][1] for i in idx])
        K = np.array([len(rungs[i][2]) for i in idx], float)
        mean = np.array([each[i].mean(axis=0) for i in idx])  # (rung, window)
        base = mean[0]  # the slowest rung
        sd, dof = pooled_sd([each[i] for i in idx])
        own = np.isfinite(sd) & (dof >= min_dof)
        sd = np.where(own, sd, sd_all)
        rows = []
        for j, i in enumerate(idx):
            row = {"rate": float(rates[j]), "members": int(K[j]), "member_window_mean_q_kpa": each[i].tolist(),
                   "window_mean_q_kpa": mean[j].tolist(), "se_kpa": (sd / np.sqrt(K[j])).tolist(),
                   "dem_wall_time_s": [c["dem_wall_time_s"] for c in rungs[i][2]], "config": rungs[i][2][0]["config"]}
            slow = np.flatnonzero(np.isclose(rates, rates[j] / 4, rtol=1e-6))
            if slow.size:
                s = slow[0]
                d = 100 * (mean[j] / mean[s] - 1)
                se = 100 * sd * np.sqrt(1 / K[j] + 1 / K[s]) / mean[s]
                row["against_4x_slower"] = {"rate": float(rates[s]), "difference_pct": d.tolist(), "se_pct": se.tolist(),
                                            "p_beyond_2pct": [ps.p_beyond(x, e) for x, e in zip(d, se)]}
            rows.append(row)
        fit = None
        if len(idx) >= 2:
            x = np.log2(rates)
            xb = np.sum(K * x) / K.sum()
            sxx = np.sum(K * (x - xb) ** 2)
            slope = np.array([np.sum(K * (x - xb) * mean[:, w]) / sxx for w in range(k)])  # kPa per doubling
            fit = {"per_halving_pct": (-100 * slope / base).tolist(),
                   "per_halving_se_pct": (100 * sd / np.sqrt(sxx) / base).tolist(),
                   "rates_span": [float(rates[0]), float(rates[-1])]}
        out["ladders"].append({"label": lad, "rungs": rows, "fit": fit, "sd_kpa": sd.tolist(), "sd_dof": dof,
                               "sd_own": own.tolist()})
    return out


def chart(res: dict, path: Path) -> None:
    labels = [[f"{lad['label']}, {100 * a:g}-{100 * b:g} %" for a, b in res["windows"]] for lad in res["ladders"]]
    ncol = 2 if max(len(t) for row in labels for t in row) <= 90 else 1  # two columns of ~90 7-point characters fit
    legend_in = 0.17 * -(-sum(map(len, labels)) // ncol) + 0.15  # the legend's height [in] below both panels
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.4, 5.0 + legend_in))
    mk = ("o", "s", "^", "D")
    for li, lad in enumerate(res["ladders"]):
        r = np.array([x["rate"] for x in lad["rungs"]])
        q = np.array([x["window_mean_q_kpa"] for x in lad["rungs"]])
        se = np.array([x["se_kpa"] for x in lad["rungs"]])
        for w in range(len(res["windows"])):
            ax.errorbar(r, q[:, w], yerr=se[:, w], fmt=mk[w % 4] + "-", ms=4, capsize=2, color=f"C{li}",
                        mfc="white" if w == 0 else f"C{li}", label=labels[li][w])
        for row in lad["rungs"]:
            s = row.get("against_4x_slower")
            if s:
                for w in range(len(res["windows"])):
                    off = 0.05 * (w - 0.5) + 0.14 * (li - (len(res["ladders"]) - 1) / 2)  # ladders side by side
                    bx.errorbar(row["rate"] * 2 ** off, s["difference_pct"][w], yerr=s["se_pct"][w],
                                fmt=mk[w % 4], ms=4, capsize=2, color=f"C{li}", mfc="white" if w == 0 else f"C{li}")
    rates = sorted({x["rate"] for lad in res["ladders"] for x in lad["rungs"]})
    for a in (ax, bx):
        a.set_xscale("log", base=2)
        a.set_xticks(rates, [f"{r:.3g}" for r in rates], fontsize=7)
        a.minorticks_off()
        a.set_xlim(rates[0] / 1.45, rates[-1] * 1.45)
        a.set_xlabel("axial strain rate [1/s]")
        a.grid(alpha=0.3)
    ax.set_ylabel("window mean of q [kPa] (+- standard error)")
    ax.set_title(f"{res['sample']} sample: q against the rate (open: first window)", fontsize=9)
    bx.axhspan(-2, 2, color="0.9", zorder=0)
    bx.axhline(0, color="k", lw=0.8)
    bx.set_ylabel("against the rung 4x slower [%]")
    bx.set_title("issue 8's bar (grey, +-2 %), colours as left", fontsize=9)
    h, lab = ax.get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=ncol, fontsize=7)  # below both panels: clear of the points
    fig.tight_layout(rect=(0, legend_in / (5.0 + legend_in), 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sample")
    ap.add_argument("--rung", action="append", default=[], metavar="LADDER@RATE=DIR", required=True)
    ap.add_argument("--note", default="", help="how the runs were made (benchmarks/README.md shows it)")
    ap.add_argument("--reading", default="", help="what the numbers say (stored with them; benchmarks/README.md shows it)")
    ap.add_argument("--tag", default="", help="file suffix: results/rate_ladder_SAMPLE_TAG.json (letters, digits, _)")
    ap.add_argument("--title", default="", help="what the section's heading adds, e.g. the packing")
    a = ap.parse_args()
    if a.tag and not a.tag.replace("_", "").isalnum():
        ap.error(f"--tag {a.tag!r}: letters, digits and _ only")
    rungs = []
    for spec in a.rung:
        lad, rate, dirs = parse_rung(spec)
        name = f"{lad}, {rate:g} /s, {a.sample}"
        rungs.append((lad, rate, load_sample(a.sample, dirs, lambda k, n: f"{name}, realization {k}")))
    res = {"sample": a.sample, **ladders(rungs), "note": a.note, "reading": a.reading, "title": a.title}
    from mesoscales.io import atomic_write_text

    stem = f"rate_ladder_{a.sample}" + (f"_{a.tag}" if a.tag else "")
    atomic_write_text(OUT / f"{stem}.json", json.dumps(res, indent=1))
    chart(res, OUT / f"{stem}.png")
    for lad in res["ladders"]:
        f = lad["fit"]
        print(lad["label"], "per halving [%]:", f and [f"{x:+.1f} +- {e:.1f}" for x, e in zip(f["per_halving_pct"], f["per_halving_se_pct"])])


if __name__ == "__main__":
    main()
