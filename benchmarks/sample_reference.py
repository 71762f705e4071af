#!/usr/bin/env python
"""Runs of one sample set against slow reference realizations of that same sample (issue 8).

    python benchmarks/sample_reference.py SAMPLE --ref LABEL=DIR [--ref ...] --run LABEL=DIR[,DIR...] \
        [--run ...] [--note "how the references were made"] [--tag TAG --title "what it adds"] \
        [--reading "what the numbers say"]

``paper_speed.py`` and ``against_pool.py`` judge the accuracy bar on the medium sample, where the
slow pool is. This sets any runs of another sample (``run_all.py`` studies or ``realizations.py``
outputs: directories with ``macro_<SAMPLE>.nc``, or ``results/paper_curves/*.json``) against the
mean of that sample's own slow references, over the strain windows of ``paper_speed.MEAN_WINDOWS``
that every reference covers: each run's window means (the mean of its realizations where it
names several directories) and their difference to the references' mean in %, with its
standard error (the sd of one realization's window mean pooled over the references and every
run's members, each group about its own mean: sd sqrt(1/K + 1/K_ref)) and the chance that the
true difference is beyond +-2 % (issue 8's bar), and the references' own spread (max - min).
Each directory's curves are stored in ``results/paper_curves/`` (so that it need not be kept:
pass the JSON instead next time). Writes ``results/sample_reference_<SAMPLE>.json`` (with
``--tag``: ``sample_reference_<SAMPLE>_<TAG>.json``, a section of its own, whose heading adds
``--title``) and a chart (``.png``): q against the strain up to the references' end, and each
run's difference per window +- its standard error against the 2 % band.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import paper_speed as ps  # noqa: E402

OUT = Path(__file__).parent / "results"


def _pairs(items: list[str], what: str) -> list[tuple[str, list[Path]]]:
    try:
        return [ps.labelled_dirs(it, f"--{what}") for it in items]
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def compare(sample: str, refs: list[tuple[str, dict]], runs: list[tuple[str, list[dict]]]) -> dict:
    """Window means [kPa] of the references (of ``sample``: curves as :func:`paper_speed.curves`
    gives them) and of each run (the mean over its realizations), over the windows every
    reference covers, and each run's difference to the references' mean [%]."""
    top = min(c["strain_max"] for _, c in refs)
    windows = [w for w in ps.MEAN_WINDOWS if w[1] <= top + 1e-9]
    if not windows:
        raise SystemExit(f"the references of {sample!r} end at {100 * top:.1f} % strain, before the first window "
                         f"({100 * ps.MEAN_WINDOWS[0][1]:g} %)")
    k = len(windows)
    rm = np.array([ps._window_means(c["q"])[:k] for _, c in refs])
    mean = rm.mean(axis=0)
    each = [np.array([ps._window_means(c["q"])[:k] for c in cs]) for _, cs in runs]
    sd, dof = pooled_sd([rm, *each])
    rows = []
    for (label, cs), e in zip(runs, each):
        wm = e.mean(axis=0)
        diff = 100 * (wm / mean - 1)
        se = 100 * sd * np.sqrt(1 / len(cs) + 1 / len(refs)) / mean
        rows.append({"label": label, "members": len(cs), "member_window_mean_q_kpa": e.tolist(),
                     "window_mean_q_kpa": wm.tolist(), "difference_pct": diff.tolist(), "se_pct": se.tolist(),
                     "p_beyond_2pct": [ps.p_beyond(x, s) for x, s in zip(diff, se)],
                     "dem_wall_time_s": [c["dem_wall_time_s"] for c in cs], "config": cs[0]["config"]})
    return {"sample": sample, "windows": [list(w) for w in windows], "strain_compared": top,
            "references": [{"label": lab, "window_mean_q_kpa": m.tolist(), "config": c["config"],
                            "dem_wall_time_s": c["dem_wall_time_s"]} for (lab, c), m in zip(refs, rm)],
            "reference_mean_q_kpa": mean.tolist(), "reference_spread_kpa": (rm.max(axis=0) - rm.min(axis=0)).tolist(),
            "pooled_sd_kpa": sd.tolist(), "pooled_sd_dof": dof, "runs": rows}


def pooled_sd(groups: list[np.ndarray]) -> tuple[np.ndarray, int]:
    """The sd [kPa] of one realization's window means, pooled over ``groups`` (arrays of shape
    (members, windows), each about its own mean) by :func:`paper_speed.pooled_sd`, and its degrees
    of freedom (sum of members - 1 over the groups); NaN where no group has two members."""
    k = groups[0].shape[1]
    pad = [np.nan] * (len(ps.MEAN_WINDOWS) - k)
    sd, dofs = ps.pooled_sd([{"window_members": [len(g)] * len(ps.MEAN_WINDOWS),
                              "window_mean_q_kpa_std": [*(g.std(axis=0, ddof=1) if len(g) > 1 else [np.nan] * k), *pad]}
                             for g in groups])
    return np.array(sd[:k]), dofs[0]


def load_sample(sample: str, dirs: list[Path], label) -> list[dict]:
    """``sample``'s curves (as :func:`paper_speed.curves` gives them) from each of ``dirs``; each
    directory's curves are stored in ``results/paper_curves/`` under ``label(k, len(dirs))``."""
    cs = []
    for k, d in enumerate(dirs):
        c = ps.curves(d)
        if sample not in c:
            raise SystemExit(f"{d}: no sample {sample!r}")
        if d.suffix != ".json":
            ps.store(label(k, len(dirs)), d, c)
        cs.append(c[sample])
    return cs


def chart(res: dict, refs: list[tuple[str, dict]], runs: list[tuple[str, list[dict]]], path: Path) -> None:
    top = res["strain_compared"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.4, 4.8), gridspec_kw={"width_ratios": [1.6, 1]})
    for j, (label, c) in enumerate(refs):
        g = ps.GRID[:c["q"].size]
        ax.plot(100 * g, c["q"] / 1e3, color="k", lw=1.0, alpha=0.7, ls=("-", "--", ":", "-.")[j % 4],
                label=f"reference: {label}")
    for i, (label, cs) in enumerate(runs):
        for j, c in enumerate(cs):
            g = ps.GRID[:c["q"].size]
            m = g <= top + 1e-9
            ax.plot(100 * g[m], c["q"][m] / 1e3, color=f"C{i}", lw=1.2 if j == 0 else 0.8, alpha=1.0 if j == 0 else 0.6,
                    label=label if j == 0 else None)
    for a, b in res["windows"]:
        ax.axvline(100 * b, color="0.8", lw=0.8, zorder=0)
    ax.set_xlabel(r"axial strain $|\varepsilon_{zz}|$ [%]")
    ax.set_ylabel("q [kPa]")
    ax.set_title(f"{res['sample']} sample: runs against its slow references (window ends in grey)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    # each run's difference to the references' mean per window, +- its standard error
    bx.axhspan(-2, 2, color="0.9", zorder=0, label="issue 8's bar, +-2 %")
    bx.axhline(0, color="k", lw=0.8)
    nw = len(res["windows"])
    for i, r in enumerate(res["runs"]):
        x = np.arange(nw) + (i - (len(res["runs"]) - 1) / 2) * 0.8 / max(len(res["runs"]), 1)
        bx.errorbar(x, r["difference_pct"], yerr=r["se_pct"], fmt="o", ms=4, capsize=2, color=f"C{i}",
                    label=f"{r['label']} ({r['members']})")
    bx.set_xticks(range(nw), [f"{100 * a:g}-{100 * b:g} %" for a, b in res["windows"]])
    bx.set_xlabel("strain window")
    bx.set_ylabel("window mean of q against the references' [%]")
    bx.set_title("difference +- standard error (members)", fontsize=9)
    bx.grid(alpha=0.3, axis="y")
    # below the axes, clear of the points; one column where a label is long (two would overflow the
    # figure), and the saved canvas grown to hold it
    ncol = 1 if max(len(r["label"]) for r in res["runs"]) > 40 else 2
    bx.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=ncol)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sample")
    ap.add_argument("--ref", action="append", default=[], metavar="LABEL=DIR", required=True)
    ap.add_argument("--run", action="append", default=[], metavar="LABEL=DIR", required=True)
    ap.add_argument("--note", default="", help="how the references and runs were made (benchmarks/README.md shows it)")
    ap.add_argument("--reading", default="", help="what the numbers say (stored with them; benchmarks/README.md shows it)")
    ap.add_argument("--tag", default="", help="file suffix: results/sample_reference_SAMPLE_TAG.json (letters, digits, _)")
    ap.add_argument("--title", default="", help="what the section's heading adds, e.g. the packing")
    a = ap.parse_args()
    if a.tag and not a.tag.replace("_", "").isalnum():
        raise SystemExit(f"--tag {a.tag!r}: letters, digits and _ only")

    def load(pairs):
        """(label, [sample curve per directory])."""
        return [(label, load_sample(a.sample, dirs, lambda k, n: label if n == 1 else f"{label} realization {k}"))
                for label, dirs in pairs]

    refs = [(lab, cs[0]) for lab, cs in load(_pairs(a.ref, "ref"))]
    runs = load(_pairs(a.run, "run"))
    res = compare(a.sample, refs, runs)
    res.update(note=a.note, reading=a.reading, title=a.title)
    from mesoscales.io import atomic_write_text

    stem = f"sample_reference_{a.sample}" + (f"_{a.tag}" if a.tag else "")
    atomic_write_text(OUT / f"{stem}.json", json.dumps(res, indent=1))
    chart(res, refs, runs, OUT / f"{stem}.png")
    print(json.dumps({r["label"]: [round(x, 1) for x in r["difference_pct"]] for r in res["runs"]}))


if __name__ == "__main__":
    main()
