#!/usr/bin/env python
"""Paper-scale time to solution and the accuracy it costs (issue 8).

Compares finished ``run_all`` studies (or single ``mesoscales triaxial`` outputs) of the same
preset made with different cost knobs against a slower reference run:

    python benchmarks/paper_speed.py --reference results/paper_slow --run fast=results/paper_fast \
        [--run noise=DIR ...] [--label-reference "..."] [--note "LABEL::how it was made" ...]

``--reference DIR1,DIR2,...`` names realizations of the reference (``realizations.py``): the
reference is then their mean q, its own noise is theirs (every pair's error, their window means),
and the z-scores below count it as that of a mean of K_ref realizations.

For every sample both have: q(|eps_zz|) on a 0.1 % grid, smoothed by a moving average (1 % and
2 % of strain), the max and rms of the difference over the whole curve relative to the
reference's max q (the measure of issue 8: 2 %), the mean q over 2-20 %, and the lateral stress
error of the servo; every pair of runs is compared the same way. Where a directory holds a
``run_all.log``, the wall time of each stage (preparation per sample, triaxial per sample,
analyses) is read from it; where both hold analyses (``summary.json``, ``paths.nc``), their key
microstructure numbers are set side by side.

``--ensemble LABEL=DIR1,DIR2,...`` names realizations of one setting (the same knobs, packings
differing by round-off or a 1e-9 jitter: ``realizations.py``). They give the noise of one sample:
every pair's error as above, each member against the mean of the others (leave-one-out), and the
mean q over four strain windows (0.4-1 %, before the first slips; 1-4 %; 4-10 %; 10-20 %) with its spread. The reference is then
set against them the same way: its error to the ensemble mean beside the members' leave-one-out
errors, its window means as z-scores (of reference - mean, with the reference's own noise taken
as that of a mean of K_ref realizations of the setting's sd: sd sqrt(1/K_ref + 1/K)), and the
fraction of its curve inside the members' envelope (for one more realization of the same setting
that fraction is (K - 1) / (K + 1) on average; not given for a reference of K_ref > 1).

The slow pool: every realization without density scaling at a constant rate no faster than the
reference's (the reference's own and any ensemble's, e.g. runs 4x slower than the preset, some
only to 5 % strain), pooled per window into one reference; each other setting's window means are
set against it with their standard error and the chance that the true excess is beyond +-2 %.

Writes benchmarks/results/paper_speed.json and paper_speed.png, and each run's curves to
results/paper_curves/<label>.json: a later comparison may name that file instead of a results
directory (``--reference results/paper_curves/unscaled_s_1.json``; no microstructure numbers then).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
from pathlib import Path

import numpy as np
import xarray as xr

OUT = Path(__file__).parent / "results"
GRID = np.round(np.arange(0, 0.2 + 1e-9, 0.001), 6)
WINDOWS = (0.01, 0.02)  # moving-average widths [strain]
# strain windows of the mean q: before the first slips (0.4-1 %: one realization scatters by
# ~0.5 kPa there, so the rate effect shows clearly), the peak (1-4 %), hardening, critical state
MEAN_WINDOWS = ((0.004, 0.01), (0.01, 0.04), (0.04, 0.10), (0.10, 0.20))
WINDOW_NAMES = " / ".join(f"{100 * a:g}-{100 * b:g}" for a, b in MEAN_WINDOWS) + " %"


def labelled_dirs(spec: str, option: str) -> tuple[str, list[Path]]:
    """``LABEL=DIR1,DIR2,...`` -> (label, directories); the last ``=`` splits, so that a label
    may hold one (``s = 4``). Raises ValueError naming ``option`` when either side is empty."""
    label, sep, dirs = spec.rpartition("=")
    ds_ = [Path(x) for x in dirs.split(",") if x]
    if not sep or not label or not ds_:
        raise ValueError(f"{option} {spec!r}: expected LABEL=DIR1,DIR2,...")
    return label, ds_


def _smooth(x: np.ndarray, w: int) -> np.ndarray:
    if w <= 1:
        return x
    k = np.ones(w) / w
    return np.convolve(np.pad(x, (w // 2, w - 1 - w // 2), mode="edge"), k, mode="valid")


def _stored(d: Path) -> dict | None:
    """A run stored by an earlier call (``results/paper_curves/<label>.json``), or None for a
    results directory."""
    return json.loads(d.read_text()) if d.suffix == ".json" else None


def _stored_precision(q: np.ndarray) -> np.ndarray:
    """q [Pa] at the precision :func:`store` keeps (0.1 Pa), so that a comparison made from a
    results directory and its rerun from the stored curves give the same numbers."""
    return np.round(q, 1)


def store(label: str, d: Path, c: dict[str, dict]) -> Path:
    """Write a run's curves, stage times and prepared states to ``results/paper_curves/``, so that
    later comparisons need not keep its results directory (pass the JSON file as its DIR)."""
    slug = re.sub(r"[^A-Za-z0-9]+", "_", label).strip("_").lower()
    path = OUT / "paper_curves" / f"{slug}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():  # another run under this label (or another directory under it): never overwritten
        held = json.loads(path.read_text())
        if held.get("label") != label or held.get("dir") != str(d):
            raise SystemExit(f"{path} holds the run {held.get('label')!r} of {held.get('dir')}, not {label!r} of {d}: "
                             "give the run another label")
    data = {"label": label, "dir": str(d), "stages_s": stage_times(d), "prepared": prepared(d),
            "samples": {s: {**v, "q": _stored_precision(v["q"]).tolist()} for s, v in c.items()}}
    path.write_text(json.dumps(data))
    return path


def curves(d: Path) -> dict[str, dict]:
    """Per sample: q and the lateral stress error on GRID, and the DEM wall time / steps."""
    st = _stored(d)
    if st is not None:
        return {s: {**v, "q": np.array(v["q"])} for s, v in st["samples"].items()}
    out = {}
    for f in sorted(d.glob("macro_*.nc")):
        with xr.open_dataset(f) as ds:
            for s in ds["sample"].values:
                m = ds.sel(sample=s)
                e = m["axial_strain"].values
                ok = np.isfinite(e)
                top = float(e[ok].max())
                g = GRID[GRID <= top + 1e-9]
                out[str(s)] = {
                    "strain_max": top,
                    "q": _stored_precision(np.interp(g, e[ok], m["deviatoric_stress"].values[ok])),
                    "lateral_stress_error_rms": float(np.sqrt(np.nanmean(m["lateral_stress_error"].values ** 2))),
                    "dem_wall_time_s": float(ds.attrs.get("dem_wall_time_s", np.nan)),
                    "dem_steps": int(ds.attrs.get("dem_steps", -1)),
                    "config": json.loads(ds.attrs.get("config", "{}")),
                }
    # a test still running (or killed): its records up to the last checkpoint, labelled partial
    for cp in sorted(d.glob("restart/*/checkpoint.json")):
        if cp.parent.name not in out:
            out[cp.parent.name] = _partial_curve(cp, d)
    if not out:
        raise SystemExit(f"{d}: no macro_*.nc and no restart/*/checkpoint.json: not a triaxial output (yet)")
    return out


def _partial_curve(cp: Path, d: Path) -> dict:
    """The curve of an unfinished triaxial test from its checkpoint (``restart/NAME/checkpoint.json``:
    the records up to the last snapshot); its config is that of the ``realizations.py`` command
    that runs it (``d/../realizations.json``)."""
    import shlex

    from mesoscales.config import load, parse_override

    ck = json.loads(cp.read_text())
    r = ck["records"]
    e, q = np.asarray(r["axial_strain"], float), np.asarray(r["deviatoric_stress"], float)
    top = float(e.max())
    g = GRID[GRID <= top + 1e-9]
    log = json.loads((d.parent / "realizations.json").read_text())
    run = next(v for v in log["runs"].values() if Path(v["dir"]) == d)
    words = shlex.split(run["command"])
    sets = [words[k + 1] for k, w in enumerate(words) if w == "--set"]
    cfg = load(words[words.index("--preset") + 1], overrides=dict(parse_override(x) for x in sets))
    return {"strain_max": top, "q": _stored_precision(np.interp(g, e, q)), "partial": True,
            "lateral_stress_error_rms": float(np.sqrt(np.nanmean(np.asarray(r["lateral_stress_error"], float) ** 2))),
            "dem_wall_time_s": float(ck["wall_time"]), "dem_steps": int(ck["steps"]), "config": json.loads(cfg.to_json())}


def stage_times(d: Path) -> dict[str, float]:
    """Wall time [s] of each stage, from the last complete run in ``d/run_all.log``."""
    st = _stored(d)
    if st is not None:
        return st["stages_s"]
    p = d / "run_all.log"
    if not p.exists():
        return {}
    runs = re.split(r"\n(?=\S+ \S+ \[\s*0\.0 s\] run_all)", p.read_text())
    text = [r for r in runs if "report:" in r]
    if not text:
        return {}
    t: dict[str, float] = {}
    last, open_tri = 0.0, None  # end of the last preparation; the triaxial test under way (name, start)
    # run_all --cores: the tests run as jobs, some at once; each one's time is its own last
    # "triaxial NAME: 20.0 % of 20 %, T s elapsed" line (relayed from the job)
    jobs = re.search(r"\] triaxial \w+ on \d+ (core|MPI ranks)", text[-1]) is not None
    for line in text[-1].splitlines():
        m = re.search(r"\[\s*([\d.]+) s\] (.*)", line)
        if not m:
            continue
        sec, msg = float(m.group(1)), m.group(2)
        words = msg.split()
        el = re.match(r"triaxial (\w+):\s+[\d.]+ % of [\d.]+ %,\s+(\d+) s elapsed", msg)
        if jobs:
            if el:
                t[f"triaxial {el.group(1)}"] = float(el.group(2))
            if el or (words and words[0] == "triaxial"):
                continue
        if open_tri and (msg.startswith("DEM done") or (len(words) == 2 and words[0] == "triaxial")):
            t[f"triaxial {open_tri[0]}"] = sec - open_tri[1]
            open_tri = None
        if msg.startswith("prepared "):
            t[f"preparation {words[1].rstrip(':')}"] = sec - last
            last = sec
        elif len(words) == 2 and words[0] == "triaxial":
            open_tri = (words[1], sec)
        elif msg.startswith("DEM done"):
            if "triaxial tests (wall time)" not in t:
                t["triaxial tests (wall time)"] = sec - last
            t["dem_total"] = sec
            last = sec
        elif msg.startswith("report:"):
            t["analyses"] = sec - last
            t["total"] = sec
    return t


def prepared(d: Path) -> dict:
    """Box and core void ratio of each prepared sample (preparation.nc), where there is one."""
    st = _stored(d)
    if st is not None:
        return st["prepared"]
    p = d / "preparation.nc"
    if not p.exists():
        return {}
    with xr.open_dataset(p) as ds:
        return {str(s): [float(ds["void_ratio"].sel(sample=s)), float(ds["core_void_ratio"].sel(sample=s))]
                for s in ds["sample"].values}


def mean_curves(members: list[dict]) -> dict[str, dict]:
    """Realizations of the reference as one curve per sample that all have: the mean q over the
    strain all cover, the mean lateral stress error and DEM wall time, the first one's config."""
    if len(members) == 1:
        return members[0]
    out = {}
    for s in sorted(set.intersection(*(set(m) for m in members))):
        n = min(m[s]["q"].size for m in members)
        out[s] = {"strain_max": float(GRID[n - 1]), "q": np.mean([m[s]["q"][:n] for m in members], axis=0),
                  "lateral_stress_error_rms": float(np.mean([m[s]["lateral_stress_error_rms"] for m in members])),
                  "dem_wall_time_s": float(np.mean([m[s]["dem_wall_time_s"] for m in members])),
                  "dem_steps": members[0][s]["dem_steps"], "config": members[0][s]["config"]}
    return out


def compare(ref: dict, run: dict) -> dict:
    rows = {}
    for s, r in ref.items():
        if s not in run:
            continue
        n = min(r["q"].size, run[s]["q"].size)
        qa, qb = r["q"][:n], run[s]["q"][:n]
        row = {"strain_compared": float(GRID[n - 1]),
               "q_mean_ref_kpa": float(qa[GRID[:n] >= 0.02].mean() / 1e3),
               "q_mean_kpa": float(qb[GRID[:n] >= 0.02].mean() / 1e3),
               "lateral_stress_error_rms": run[s]["lateral_stress_error_rms"],
               "dem_wall_time_s": run[s]["dem_wall_time_s"], "dem_steps": run[s]["dem_steps"],
               "partial": bool(run[s].get("partial", False))}
        row["window_mean_q_kpa"], row["window_mean_q_kpa_ref"] = _window_means(qb), _window_means(qa)
        for w in WINDOWS:
            row[f"max_error_{100 * w:g}pct"], row[f"rms_error_{100 * w:g}pct"] = _err(qa, qb, int(round(w / 0.001)))
        rows[s] = row
    return rows


def _window_means(q: np.ndarray) -> list[float]:
    """Mean q [kPa] over each of MEAN_WINDOWS that the curve covers (NaN where it does not)."""
    g = GRID[:q.size]
    return [float(q[(g >= a - 1e-9) & (g <= b + 1e-9)].mean() / 1e3) if g[-1] >= b - 1e-9 else float("nan")
            for a, b in MEAN_WINDOWS]


def _err(qa: np.ndarray, qb: np.ndarray, k: int) -> tuple[float, float]:
    """Max and rms of |smooth(qb) - smooth(qa)| / max smooth(qa)."""
    sa, sb = _smooth(qa, k), _smooth(qb, k)
    return float(np.abs(sb - sa).max() / sa.max()), float(np.sqrt(np.mean((sb - sa) ** 2)) / sa.max())


def _nan_stat(f, wm: np.ndarray, nw: np.ndarray, need: int) -> list[float]:
    """``f`` over the members (axis 0) per window, NaN (without a warning) where fewer than
    ``need`` members cover the window."""
    return [float(f(wm[:, j], axis=0)) if nw[j] >= need else float("nan") for j in range(wm.shape[1])]


def ensemble(ref: dict, members: list[dict], *, k_ref: int = 1) -> dict:
    """Per sample every member has: the noise of one realization and where the reference (the mean
    of ``k_ref`` realizations) lies in it."""
    out = {}
    k = int(round(WINDOWS[0] / 0.001))
    for s in sorted(set.intersection(*(set(m) for m in members))):
        n = min(m[s]["q"].size for m in members)
        qs = np.array([m[s]["q"][:n] for m in members])
        K = len(qs)
        sm = np.array([_smooth(q, k) for q in qs])
        pair = [_err(qs[a], qs[b], k) for a in range(K) for b in range(a + 1, K)]
        loo = [_err(np.mean(np.delete(qs, a, axis=0), axis=0), qs[a], k) for a in range(K)]
        # each member's window means over its own curve: a member run only to 5 % still has its 1-4 % mean
        wm = np.array([_window_means(m[s]["q"]) for m in members])
        nw = np.isfinite(wm).sum(axis=0)
        row = {"members": K, "strain_compared": float(GRID[n - 1]),
               "pairwise_max_error_1pct": [p[0] for p in pair], "pairwise_rms_error_1pct": [p[1] for p in pair],
               "leave_one_out_max_error_1pct": [x[0] for x in loo], "leave_one_out_rms_error_1pct": [x[1] for x in loo],
               "window_mean_q_kpa": wm.tolist(), "window_members": nw.tolist(),
               "window_mean_q_kpa_mean": _nan_stat(np.nanmean, wm, nw, 1),
               "window_mean_q_kpa_std": _nan_stat(lambda x, axis: np.nanstd(x, axis=axis, ddof=1), wm, nw, 2),
               "dem_wall_time_s": [m[s]["dem_wall_time_s"] for m in members]}
        if s in ref:
            m = min(n, ref[s]["q"].size)
            qr = ref[s]["q"][:m]
            mx, rms = _err(qr, qs[:, :m].mean(axis=0), k)
            sr = _smooth(qr, k)
            inside = (sr >= sm[:, :m].min(axis=0)) & (sr <= sm[:, :m].max(axis=0))
            wr = np.array(_window_means(qr))
            to_ref = [_err(qr, q[:m], k) for q in qs]
            row["reference"] = {
                "max_error_1pct_to_mean": mx, "rms_error_1pct_to_mean": rms,
                "members_max_error_1pct": [x[0] for x in to_ref], "members_rms_error_1pct": [x[1] for x in to_ref],
                "fraction_inside_envelope": float(inside[GRID[:m] >= 0.01].mean()),
                "fraction_expected": (K - 1) / (K + 1) if k_ref == 1 else None,
                "window_mean_q_kpa": wr.tolist(),
                # z of the difference reference - mean of K, taking the reference's own noise to be
                # that of a mean of k_ref realizations with this setting's sd: var = sd^2 (1/k_ref + 1/K)
                "window_z": ((wr - np.array(row["window_mean_q_kpa_mean"])) / (np.array(row["window_mean_q_kpa_std"])
                             * np.sqrt(1 / k_ref + 1 / np.maximum(nw, 1)))).tolist()}
        out[s] = row
    return out


def pooled_sd(groups: list[dict]) -> tuple[list[float], list[int]]:
    """The sd of one realization's window mean, pooled over ``groups`` (ensembles, each with
    ``window_members`` and ``window_mean_q_kpa_std``; degrees of freedom as weights), and its
    degrees of freedom per window."""
    out, dofs = [], []
    for j in range(len(MEAN_WINDOWS)):
        dof = np.array([g["window_members"][j] - 1 for g in groups if g["window_members"][j] >= 2], float)
        var = np.array([g["window_mean_q_kpa_std"][j] ** 2 for g in groups if g["window_members"][j] >= 2])
        out.append(float(np.sqrt(np.sum(dof * var) / np.sum(dof))) if dof.size else float("nan"))
        dofs.append(int(dof.sum()))
    return out, dofs


def p_beyond(x: float, se: float, bar: float = 2.0) -> float:
    """P(|X| > bar) for X ~ N(x, se^2): the chance that a difference measured as x +- se is truly
    beyond +-bar (a flat prior); NaN where x or se is not a finite number (se > 0)."""
    if not (math.isfinite(x) and math.isfinite(se) and se > 0):
        return float("nan")
    return float(0.5 * math.erfc((bar - x) / (se * math.sqrt(2))) + 0.5 * math.erfc((bar + x) / (se * math.sqrt(2))))


def excess_over_pool(mean: np.ndarray, n: np.ndarray, sd: np.ndarray, ens: dict) -> dict:
    """The excess [%] of an ensemble's window means (``ens``: an :func:`ensemble` row) over a pool's
    (``mean`` [kPa] of ``n`` realizations per window, ``sd`` [kPa] of one realization), its standard
    error sd sqrt(1/n + 1/K) and the chance that the true excess is beyond +-2 %."""
    k = np.array(ens["window_members"])
    ex = 100 * (np.array(ens["window_mean_q_kpa_mean"]) / mean - 1)
    se = 100 * sd * np.sqrt(1 / np.maximum(n, 1) + 1 / np.maximum(k, 1)) / mean
    return {"excess_pct": ex.tolist(), "se_pct": se.tolist(),
            "p_beyond_2pct": [p_beyond(float(x), float(s_)) for x, s_ in zip(ex, se)]}


def _is_slow(k: dict, ref_knobs: dict) -> bool:
    """A realization of the slow kind: no density scaling, a constant rate no faster than the
    reference's, the reference's damping."""
    return (k["triaxial.mass_scaling"] == 1 and k["rate_control"] == "constant"
            and k["strain_rate"] <= ref_knobs["strain_rate"] * (1 + 1e-9) and k["cundall_damping"] == ref_knobs["cundall_damping"])


def slow_pool(res: dict, sample: str, realizations: list[tuple[str, str, dict]]) -> dict | None:
    """Every slow realization (``_is_slow``) pooled into one reference per window, and each other
    ensemble's window means set against it.

    ``realizations``: (dir, label, curves) of the reference's realizations and every ensemble
    member, each dir counted once. Each realization's window means come from its own curve (one run
    only to 5 % counts in the 1-4 % window only). The spread of one realization is taken as the sd
    pooled over every ensemble and the reference (degrees of freedom as weights: one sample's
    noise, the same for every setting within the scatter of the sd), so the excess of a setting's
    mean of K over the pool's mean of n has the standard error sd sqrt(1/n + 1/K); with a flat prior
    the chance that its true excess is beyond +-2 % follows from that normal."""
    ref_kn = res["reference"]["knobs"]
    seen, pool = set(), []
    for d, label, c in realizations:
        if d in seen or sample not in c or not _is_slow(_knobs(c[sample]["config"]), ref_kn):
            continue
        seen.add(d)
        pool.append({"dir": d, "label": label, "rate": c[sample]["config"]["triaxial"]["strain_rate"],
                     "strain_max": c[sample]["strain_max"], "window_mean_q_kpa": _window_means(c[sample]["q"])})
    if not pool:
        return None
    wm = np.array([m["window_mean_q_kpa"] for m in pool])
    n = np.isfinite(wm).sum(axis=0)
    mean = np.array(_nan_stat(np.nanmean, wm, n, 1))
    groups = [e["samples"][sample] for e in res.get("ensembles", []) if sample in e["samples"]]
    noise = (res["reference"].get("noise") or {}).get(sample)
    groups += [noise] if noise else []
    sd = np.array(pooled_sd(groups)[0])
    settings = []
    for e in res.get("ensembles", []):
        v = e["samples"].get(sample)
        if not v or set(e["dirs"]) <= seen:
            continue
        settings.append({"label": e["label"], "members": v["members"], **excess_over_pool(mean, n, sd, v)})
    return {"members": pool, "window_members": n.tolist(), "window_mean_q_kpa": mean.tolist(),
            "pooled_sd_kpa": sd.tolist(), "settings": settings}


KM = "restricted_mean_travel_distance_normalized"


def key_numbers(ref_dir: Path, d: Path) -> dict:
    """The study's key microstructure numbers of both directories side by side (summary.json), and
    the Kaplan-Meier restricted mean travel distance at 0 % (paths.nc), where both have them."""
    out: dict = {}
    fa, fb = ref_dir / "summary.json", d / "summary.json"
    if fa.exists() and fb.exists():
        a, b = json.loads(fa.read_text()), json.loads(fb.read_text())
        for s in a:
            if s not in b:
                continue
            row = {}
            for k in ("chained_fraction_start", "chained_fraction_end", "pore_mode", "constriction_mode"):
                row[k] = [a[s][k], b[s][k]]
            for k in ("L_prime_chained_start", "L_prime_chained_end"):
                row[k] = [float(np.mean(a[s][k])), float(np.mean(b[s][k]))]
            out[s] = row
    pa, pb = ref_dir / "paths.nc", d / "paths.nc"
    if pa.exists() and pb.exists():
        with xr.open_dataset(pa) as a, xr.open_dataset(pb) as b:
            if KM in a and KM in b:
                for s in a["sample"].values:
                    if str(s) not in out or s not in b["sample"].values:
                        continue
                    for key, at in (("km_max_rel_diff_0pct", 0), ("km_max_rel_diff_end", -1)):
                        x = a[KM].sel(sample=s).isel(strain=at).values
                        y = b[KM].sel(sample=s).isel(strain=at).values
                        ok = np.isfinite(x) & np.isfinite(y) & (x > 1.0)  # where the paths travel > 1 r_mean
                        out[str(s)][key] = float(np.max(np.abs(y[ok] / x[ok] - 1))) if ok.any() else None
    return out


def _knobs(c: dict) -> dict:
    t, p = c.get("triaxial", {}), c.get("preparation", {})
    return {"strain_rate": t.get("strain_rate"), "triaxial.mass_scaling": t.get("mass_scaling", 1.0),
            "preparation.mass_scaling": p.get("mass_scaling", 1.0), "chunk_steps": t.get("chunk_steps"),
            "cundall_damping": c.get("material", {}).get("cundall_damping"),
            "rate_control": t.get("rate_control", "constant"), "timestep_factor": t.get("timestep_factor", 0.3),
            "neighbor_skin": t.get("neighbor_skin", 0.2)}


def rate_law(res: dict, sample: str) -> dict:
    """Window-mean q against the strain rate: one point per ensemble of one constant rate (mean,
    standard error sd / sqrt(K)) and the reference (its realizations' mean and standard error),
    grouped by Cundall damping and triaxial density scaling; per group with two or more rates, a
    straight line per window through the ensembles (least squares, weights 1 / se^2 with se =
    sd_pooled / sqrt(K): the spread of one realization is the sample's, not the setting's, and the
    sd of three members is itself uncertain by ~50 %, so it is pooled over the group's ensembles),
    its quasi-static intercept and what it predicts at the reference's rate. The reference is not in
    the fit, so that it tests the line."""
    pts: dict[tuple[float, float], list] = {}
    for e in res.get("ensembles", []):
        v = e["samples"].get(sample)
        kn = e["knobs"]
        rates = {k["strain_rate"] for k in kn}
        if not v or len(rates) != 1 or any(k["rate_control"] != "constant" for k in kn) or v["members"] < 2:
            continue
        g = (kn[0]["cundall_damping"], kn[0]["triaxial.mass_scaling"])
        nw = v.get("window_members", [v["members"]] * len(MEAN_WINDOWS))
        se = np.array(v["window_mean_q_kpa_std"], float) / np.sqrt(nw)
        pts.setdefault(g, []).append({"label": e["label"], "rate": rates.pop(), "mean": v["window_mean_q_kpa_mean"],
                                      "se": se.tolist(), "members": v["members"], "window_members": list(nw)})
    ref = res["reference"]
    r_rate = ref["knobs"]["strain_rate"]
    noise = (ref.get("noise") or {}).get(sample)
    out = {"reference": {"rate": r_rate, "cundall_damping": ref["knobs"]["cundall_damping"]}, "groups": []}
    if noise:
        K = noise["members"]
        out["reference"].update(mean=noise["window_mean_q_kpa_mean"],
                                se=(np.array(noise["window_mean_q_kpa_std"]) / np.sqrt(K)).tolist(), members=K)
    for (g, ms), p in sorted(pts.items()):
        grp = {"cundall_damping": g, "mass_scaling": ms, "points": sorted(p, key=lambda x: x["rate"])}
        fit = []
        for j in range(len(MEAN_WINDOWS)):
            # the ensembles with two or more members over this window (one run only to 5 % has no 4-10 % mean)
            use = [q for q in p if q["window_members"][j] >= 2]
            if len({q["rate"] for q in use}) < 2:
                fit.append(None)
                continue
            x = np.array([q["rate"] for q in use])
            k = np.array([q["window_members"][j] for q in use])
            y = np.array([q["mean"][j] for q in use])
            var = np.array([(q["se"][j] * np.sqrt(q["window_members"][j])) ** 2 for q in use])
            sd = float(np.sqrt(np.sum((k - 1) * var) / np.sum(k - 1)))
            slope, q0 = np.polyfit(x, y, 1, w=np.sqrt(k) / max(sd, 1e-9))
            fit.append({"slope_kpa_s": float(slope), "quasi_static_kpa": float(q0),
                        "at_reference_rate_kpa": float(q0 + slope * r_rate), "pooled_sd_kpa": sd})
        if any(fit):
            grp["fit"] = fit  # None for a window with fewer than two rates
        out["groups"].append(grp)
    # single unscaled runs at a constant rate (the references' kind, not in any fit) and not members of
    # an ensemble (shown there): shown beside them
    in_ens = {x for e in res.get("ensembles", []) for x in e["dirs"]}
    out["single_runs"] = [{"label": r["label"], "rate": r["knobs"]["strain_rate"], "mean": r["samples"][sample]["window_mean_q_kpa"]}
                          for r in res["runs"] if sample in r["samples"] and r["knobs"]["rate_control"] == "constant"
                          and r["dir"] not in in_ens
                          and r["knobs"]["triaxial.mass_scaling"] == 1 and not r["samples"][sample].get("partial")
                          and r["knobs"]["cundall_damping"] == ref["knobs"]["cundall_damping"]]
    return out


def rate_panel(ax, law: dict):
    """Window-mean q vs strain rate: the ensembles (a marker per damping and density scaling;
    filled: the reference's damping), their straight lines to rate 0 (dotted: another damping), and
    the reference (black) with its spread."""
    ref = law["reference"]
    marks = "os^vP"
    for j, (a, b) in enumerate(MEAN_WINDOWS):
        c = f"C{j}"
        for k, grp in enumerate(law["groups"]):
            same = grp["cundall_damping"] == ref["cundall_damping"]
            x = [q["rate"] for q in grp["points"]]
            ax.errorbar(x, [q["mean"][j] for q in grp["points"]], yerr=[q["se"][j] for q in grp["points"]],
                        fmt=marks[k % len(marks)], color=c, mfc=c if same else "none", capsize=2, lw=1)
            if grp.get("fit") and grp["fit"][j]:
                f = grp["fit"][j]
                xx = np.array([0.0, max(x)])
                ax.plot(xx, f["quasi_static_kpa"] + f["slope_kpa_s"] * xx, color=c, lw=0.8, ls="-" if same else ":")
        if "mean" in ref:
            ax.errorbar([ref["rate"]], [ref["mean"][j]], yerr=[ref["se"][j]], fmt="D", color="k", mfc=c, capsize=2)
        for r in law.get("single_runs", []):
            ax.plot([r["rate"]], [r["mean"][j]], "d", color=c, mfc="w", mew=1.2)
        ax.plot([], [], color=c, lw=4, label=f"mean q over {100 * a:g}-{100 * b:g} %")
    for k, grp in enumerate(law["groups"]):
        same = grp["cundall_damping"] == ref["cundall_damping"]
        ax.plot([], [], marks[k % len(marks)], color="0.3", mfc="0.3" if same else "none",
                label=f"ensembles, Cundall {grp['cundall_damping']:g}, density scaling {grp['mass_scaling']:g} (+- sd / sqrt K)")
    if "mean" in ref:
        ax.plot([], [], "D", color="k", mfc="w", label=f"the reference (+- sd / sqrt {ref['members']} of its realizations)")
    if law.get("single_runs"):
        ax.plot([], [], "d", color="0.3", mfc="w", label="single runs without density scaling: "
                + ", ".join(f"{r['rate']:g} /s" for r in law["single_runs"]))
    ax.set_xlim(left=0)
    ax.set_xlabel("axial strain rate [1/s]")
    ax.set_ylabel("window-mean q [kPa]")
    ax.grid(alpha=0.3)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + 0.45 * (hi - lo))  # room above the points for the legend
    ax.legend(fontsize=6, loc="upper left")
    return ax


def _color(i: int):
    """The i-th colour of the runs and ensembles: C0-C9, then those of Dark2, so that more than ten
    of them stay apart."""
    import matplotlib

    return f"C{i}" if i < 10 else matplotlib.colormaps["Dark2"]((i - 10) % 8)


def tradeoff(ax, res: dict, samples: list[str]):
    """Error against the reference vs DEM wall time of every run and realization, beside the noise
    of one sample (the range of the pairwise max errors within each ensemble) and the 2 % bar."""
    import matplotlib.ticker as mticker

    for j, e in enumerate(res.get("ensembles", [])):
        for s in samples:
            v = e["samples"].get(s)
            if not v or v["strain_compared"] < GRID[-1] - 1e-9:  # members only to 5 %: no whole-curve error or time
                continue
            c = _color(len(res["runs"]) + j)
            pm = v["pairwise_max_error_1pct"]
            ax.vlines(np.median(v["dem_wall_time_s"]) / 60 * 0.9, 100 * min(pm), 100 * max(pm), color=c, lw=7,
                      alpha=0.35, label=f"{e['label']}: max error between its realizations (range)")
            if v.get("reference"):
                t = np.array(v["dem_wall_time_s"]) / 60
                ax.plot(t, 100 * np.array(v["reference"]["members_max_error_1pct"]), "o", color=c, mfc="none")
                ax.plot(t, 100 * np.array(v["reference"]["members_rms_error_1pct"]), "x", color=c)
    for j, r in enumerate(res["runs"]):
        for s in samples:
            v = r["samples"].get(s)
            if v and not v.get("partial"):  # an unfinished test has neither the time nor the error of a whole one
                ax.plot(v["dem_wall_time_s"] / 60, 100 * v["max_error_1pct"], "o", color=f"C{j}")
                ax.plot(v["dem_wall_time_s"] / 60, 100 * v["rms_error_1pct"], "x", color=f"C{j}")
    for s in samples:
        t = res["reference"]["dem_wall_time_s"].get(s)
        if t and np.isfinite(t):
            ax.axvline(t / 60, color="k", lw=1.5, label=f"the reference's DEM time ({s})")
    ax.axhline(2.0, color="k", ls="--", lw=1, label="the 2 % bar of issue 8")
    ax.plot([], [], "o", color="0.4", label="max error (filled: runs, open: realizations)")
    ax.plot([], [], "x", color="0.4", label="rms error")
    ax.set_xscale("log")
    lims = ax.get_xlim()
    ax.set_xticks([2, 5, 10, 20, 50, 100, 200])
    ax.set_xlim(lims[0] * 0.9, lims[1] * 1.1)
    ax.xaxis.set_major_formatter(mticker.ScalarFormatter())
    ax.xaxis.set_minor_formatter(mticker.NullFormatter())
    ax.set_xlabel("DEM wall time of the triaxial [min]")
    ax.set_ylabel("q error against the reference [%]")
    ax.set_ylim(0, ax.get_ylim()[1] * 2.3)  # room above the points for the legend
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6, loc="upper right")
    return ax


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reference", required=True,
                    help="the slower reference study (or triaxial output) directory, or DIR1,DIR2,... of its realizations")
    ap.add_argument("--label-reference", default="reference")
    ap.add_argument("--run", action="append", default=[], metavar="LABEL=DIR", help="a run to compare (repeatable)")
    ap.add_argument("--ensemble", action="append", default=[], metavar="LABEL=DIR1,DIR2,...",
                    help="realizations of one setting (repeatable)")
    ap.add_argument("--note", action="append", default=[], metavar="LABEL::TEXT", help="how a run was made (repeatable)")
    ap.add_argument("--reading", default="", help="what the numbers say (stored with them; benchmarks/README.md shows it)")
    args = ap.parse_args()
    notes = dict(n.split("::", 1) for n in args.note)
    ref_dirs = [Path(x) for x in args.reference.split(",") if x]
    ref_members = [curves(x) for x in ref_dirs]
    ref, ref_dir, k_ref = mean_curves(ref_members), ref_dirs[0], len(ref_dirs)
    res = {"cores": os.cpu_count(), "reference": {"label": args.label_reference, "dir": str(ref_dir),
                                                   "stages_s": stage_times(ref_dir), "prepared": prepared(ref_dir),
                                                   "knobs": _knobs(next(iter(ref.values()))["config"]),
                                                   "note": notes.get(args.label_reference, ""),
                                                   "dem_wall_time_s": {s: v["dem_wall_time_s"] for s, v in ref.items()},
                                                   "lateral_stress_error_rms": {s: v["lateral_stress_error_rms"] for s, v in ref.items()},
                                                   "realizations": len(ref_dirs), "dirs": [str(x) for x in ref_dirs]},
           "error_measure": "max and rms over the whole curve of |q - q_ref| / max q_ref after a moving average of "
                            + " / ".join(f"{100 * w:g} %" for w in WINDOWS) + " strain",
           "runs": [], "reading": args.reading}
    if k_ref > 1:  # the reference's own noise, from its realizations
        res["reference"]["noise"] = ensemble({}, ref_members)
    runs = []
    for spec in args.run:
        label, d = spec.rsplit("=", 1)
        c = curves(Path(d))
        runs.append((label, c))
        res["runs"].append({"label": label, "dir": d, "stages_s": stage_times(Path(d)), "prepared": prepared(Path(d)),
                            "note": notes.get(label, ""),
                            "knobs": _knobs(next(iter(c.values()))["config"]), "samples": compare(ref, c),
                            "key_numbers": key_numbers(ref_dir, Path(d))})
    # every pair (the reference included), over the strain range both cover: how far apart runs
    # with the same knobs (a rerun on another rank count) are tells the floor of the error
    everyone = [(args.label_reference, ref)] + runs
    res["pairwise"] = [{"a": la, "b": lb, "samples": compare(ca, cb)}
                       for k, (la, ca) in enumerate(everyone) for lb, cb in everyone[k + 1:]]
    ens = []
    for spec in args.ensemble:
        try:
            label, ds_ = labelled_dirs(spec, "--ensemble")
        except ValueError as exc:
            ap.error(str(exc))
        if len(ds_) < 2:
            ap.error(f"--ensemble {label}: needs at least 2 realizations, got {len(ds_)}")
        members = [curves(x) for x in ds_]
        ens.append((label, ds_, members))
        res.setdefault("ensembles", []).append({
            "label": label, "dirs": [str(x) for x in ds_], "note": notes.get(label, ""),
            "knobs": [_knobs(next(iter(m.values()))["config"]) for m in members],
            "samples": ensemble(ref, members, k_ref=k_ref)})
    OUT.mkdir(exist_ok=True)
    for label, ds_, members in ens:
        for j, (x, m) in enumerate(zip(ds_, members)):
            if _stored(x) is None:
                store(f"{label} realization {j}", x, m)
    refs = ([(args.label_reference, ref_dir, ref)] if k_ref == 1 else
            [(f"{args.label_reference} realization {j}", x, m) for j, (x, m) in enumerate(zip(ref_dirs, ref_members))])
    for label, d, c in refs + [(la, Path(sp.rsplit("=", 1)[1]), c) for sp, (la, c) in zip(args.run, runs)]:
        if _stored(d) is None:
            store(label, d, c)
    res["rate_law"] = {s: rate_law(res, s) for s in ref}
    everyone_realized = ([(str(x), args.label_reference, m) for x, m in zip(ref_dirs, ref_members)]
                         + [(str(x), label, m) for label, ds_, members in ens for x, m in zip(ds_, members)])
    res["slow_pool"] = {s: p for s in ref if (p := slow_pool(res, s, everyone_realized))}
    (OUT / "paper_speed.json").write_text(json.dumps(res, indent=1))
    from mesoscales import plotting

    order = ["loose", "medium", "dense"]
    if (ref_dir / "preparation.nc").exists():
        with xr.open_dataset(ref_dir / "preparation.nc") as prep:
            order = [str(x) for x in prep["sample"].values]
    samples = sorted(ref, key=lambda s: order.index(s) if s in order else len(order))
    w = max(4.2 * len(samples), 7.5)
    laws = [s for s in samples if any("fit" in g for g in res["rate_law"][s]["groups"])]
    extra = [5] + [4.5] * len(laws)
    fig, axes = plotting.plt.subplots(1, len(samples) + len(extra), figsize=(w + sum(extra), 3.8), squeeze=False,
                                      gridspec_kw={"width_ratios": [w / len(samples)] * len(samples) + extra})
    tradeoff(axes[0][len(samples)], res, samples)
    for ax, s in zip(axes[0][len(samples) + 1:], laws):
        rate_panel(ax, res["rate_law"][s])
        ax.set_title(f"{s}: q vs strain rate")
    k = int(round(WINDOWS[0] / 0.001))
    for ax, s in zip(axes[0][:-1], samples):
        q = ref[s]["q"]
        ax.plot(GRID[:q.size] * 100, _smooth(q, k) / 1e3, "k", lw=2,
                label=args.label_reference + (f": mean of {k_ref}" if k_ref > 1 else ""))
        if k_ref > 1:
            for j, m in enumerate(ref_members):
                if s in m:
                    ax.plot(GRID[:m[s]["q"].size] * 100, _smooth(m[s]["q"], k) / 1e3, "k", lw=0.6, ls=":",
                            label=f"{args.label_reference}: its {k_ref} realizations" if j == 0 else None)
        for j, (label, _, members) in enumerate(ens):
            have = [m[s]["q"] for m in members if s in m]
            if len(have) > 1:
                n = min(q.size for q in have)
                sm = np.array([_smooth(q[:n], k) for q in have]) / 1e3
                ax.fill_between(GRID[:n] * 100, sm.min(axis=0), sm.max(axis=0), color=_color(len(runs) + j), alpha=0.25,
                                lw=0, label=f"{label}: envelope of {len(have)}")
                ax.plot(GRID[:n] * 100, sm.mean(axis=0), color=_color(len(runs) + j), lw=1, ls="--",
                        label=f"{label}: mean")
        for j, (label, c) in enumerate(runs):
            if s in c:
                ax.plot(GRID[:c[s]["q"].size] * 100, _smooth(c[s]["q"], k) / 1e3, color=f"C{j}", lw=1,
                        label=label + (f" (unfinished: to {100 * c[s]['strain_max']:.0f} %)" if c[s].get("partial") else ""))
        ax.set_title(s)
        ax.set_xlabel(r"$|\varepsilon_{zz}|$ [%]")
        ax.set_ylabel(f"q [kPa] ({100 * WINDOWS[0]:g} % moving average)")
        ax.grid(alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    for ax in axes[0][1:len(samples)]:  # every run, also those that have only some of the samples
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    rows = -(-len(labels) // 3)
    fig.set_size_inches(fig.get_size_inches()[0], 3.6 + 0.22 * rows)
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 3), fontsize=8)
    fig.tight_layout(rect=(0, 0.22 * rows / (3.6 + 0.22 * rows) + 0.02, 1, 1))
    fig.savefig(OUT / "paper_speed.png", dpi=110)
    print(json.dumps({r["label"]: {s: {k2: round(v, 4) if isinstance(v, float) else v for k2, v in row.items()}
                                   for s, row in r["samples"].items()} for r in res["runs"]}, indent=1))
    for e in res.get("ensembles", []):
        print(e["label"], json.dumps(e["samples"], indent=1))


if __name__ == "__main__":
    main()
