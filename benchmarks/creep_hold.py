#!/usr/bin/env python
"""Stress relaxation at a held axial strain: is the rate dependence of q a creep of the packing? (issue 8)

    python benchmarks/creep_hold.py PACKING --label LABEL --seeds 0 1 [--preset periodic] \
        [--hold-strain 0.02 [0.025 ...]] [--hold-time 0.5] [--chains] [--layers] [--jitter 1e-9] \
        [--note TEXT] [--compare LADDER_JSON=LADDER] [--reading TEXT] [--set SECTION.KEY=VALUE ...]

The rate ladders (rate_ladder.py) find q in the peak window falling by 2-3 % per halving of the
strain rate, with no plateau within their noise down to the paper's 0.01 /s (loose). A material whose
stress depends on the logarithm of the rate, q = q0 + A ln(rate), relaxes at a held strain as
q(t) ~ q(0) - A ln(1 + t / t_c): its q falls by as much per decade of hold time as it falls per
decade of the rate. This runs the test that tells the two readings apart. Each seed's packing
(PACKING with centres jittered by ``jitter`` r_mean, as realizations.py does; seed 0 = PACKING)
is consolidated and sheared at ``triaxial.strain_rate`` to ``--hold-strain`` with the triaxial
test's own servo loop (chunks landing on every ``triaxial.snapshot_every`` of strain, as
``protocol.triaxial``'s, whose q it then reproduces at each log point: a test checks it); then
the axial strain is held (the z walls or the cell's z length fixed) and the lateral stresses stay
servo-held at the confining stress for ``--hold-time`` seconds. It records q, p, the volumetric
strain, the kinetic / elastic energy ratio and the coordination numbers every
``triaxial.log_every`` of strain in the shear and at log-spaced times in the hold. Several
``--hold-strain`` values hold at each, the shear going on in between; ``--chains`` adds the force
chains (mesoscales.chains) at each hold's start, in motion, and end, at rest, and ``--layers``
(walled samples) the stresses of the layers along the walls and of the core there (layer_q).

Every invocation adds its seeds' runs under ``LABEL`` to ``results/creep_hold.json`` (under a
lock: invocations for other seeds may run at once, one core each) and redraws
``results/creep_hold.png``. A finished (label, seed) is skipped.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
from mesoscales.dem.protocol import deviatoric_stress as q_of  # q [Pa] of principal stresses (3,)
from realizations import jittered, update_json

OUT = Path(__file__).parent / "results"
JSON = OUT / "creep_hold.json"
# a decade of hold time, fitted from here to the end (after the inertial transient of the stop)
FIT_FROM_S = 0.01
# what a later invocation for a label may add or change (the runs' settings it may not)
DESCRIPTIVE = ("note", "compare")
SETTINGS = ("packing", "preset", "overrides", "hold_strain", "hold_time_s", "jitter")


def hold_times(t_end: float, *, first: float = 2e-4, per_decade: int = 8) -> np.ndarray:
    """Log-spaced times [s] from ``first`` to ``t_end`` (included), ``per_decade`` per decade."""
    n = max(1, int(math.ceil(per_decade * math.log10(t_end / first))))
    return np.unique(np.r_[first * (t_end / first) ** (np.arange(n) / n), t_end])


def chain_stats(eng, c) -> tuple[dict[str, float], np.ndarray]:
    """Force chains of the engine's present state, its contact table ``c``
    (``eng.contacts(exact=True)``; :func:`mesoscales.chains.find_chains`, the defaults of the
    analyses): chained fraction, chain count, mean chain length; and which spheres are chained
    (ndarray of shape (n,) of bool, by id)."""
    from mesoscales.chains import chain_statistics, find_chains

    res = find_chains(eng.n, c.i, c.j, c.force, c.point, eng.per_atom("x"), eng.radii(), branch=c.branch)
    return chain_statistics(res["chain_id"]), res["chain_id"] >= 0


def chain_survival(chained: np.ndarray, strains: np.ndarray) -> np.ndarray:
    """Of the spheres chained at the first of ``strains``, the fraction chained at every one up to
    each (ndarray of shape (n_strain,), 1 at the first): the survival function of the chain
    lifespans that :func:`mesoscales.chains.lifespan` measures over snapshots at ``strains``,
    from ``chained`` (ndarray of shape (n_strain, n) of bool); NaN where none was chained first."""
    from mesoscales.chains import lifespan

    strains = np.asarray(strains, float)
    span, censored = lifespan(chained, strains)
    first = np.isfinite(span)
    if not first.any():
        return np.full(strains.size, np.nan)
    alive = censored[first][:, None] | (span[first][:, None] > (strains - strains[0])[None, :] + 1e-12)
    return alive.mean(0)


def kept(before: np.ndarray, after: np.ndarray) -> float:
    """Of the spheres chained ``before`` (bool, shape (n,)), the fraction chained ``after`` too
    (what a chain lifespan counts); NaN where none was chained."""
    return float((before & after).sum() / before.sum()) if before.any() else float("nan")


#: layers of a walled sample by the distance of a sphere's centre to its nearest wall [r_mean]
LAYER_EDGES = (0.0, 2.0, 4.0, 8.0, math.inf)


def layer_index(positions: np.ndarray, box: np.ndarray, edges: np.ndarray, *,
                axes: tuple[int, ...] = (0, 1, 2)) -> tuple[np.ndarray, np.ndarray]:
    """Layers of a box by the distance of each centre to the nearest of the faces of ``axes``.

    Parameters
    ----------
    positions : ndarray of shape (n, 3) [m]
    box : ndarray of shape (3, 2) [m]
        The faces (lo, hi) per axis.
    edges : ndarray of shape (n_layer + 1,) [m]
        Layer bounds, from 0 up; the last may be inf. A centre beyond a face (a sphere pressed
        into a wall) counts at distance 0.
    axes : the axes whose faces count: (0, 1, 2) all six; (0, 1) the lateral ones (column shells)

    Returns
    -------
    layer : ndarray of shape (n,) of int, 0 .. n_layer - 1, or n_layer beyond the last bound
    volume : ndarray of shape (n_layer,) [m^3], exact: the box less the box shrunk by the bounds
    """
    edges = np.asarray(edges, float)
    if edges.size < 2 or edges[0] != 0 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"edges = {edges}: must start at 0 and increase")
    ax = list(axes)
    lo, hi = box[:, 0], box[:, 1]
    d = np.clip(np.minimum(positions[:, ax] - lo[ax], hi[ax] - positions[:, ax]).min(axis=1), 0.0, None)
    nl = edges.size - 1
    layer = np.minimum(np.searchsorted(edges, d, side="right") - 1, nl)
    lat = np.isin(np.arange(3), ax)
    inner = np.array([np.prod(np.clip(np.where(lat, (hi - lo) - 2 * e, hi - lo), 0.0, None)) for e in edges])
    return layer, inner[:-1] - inner[1:]


def layer_stress(i: np.ndarray, j: np.ndarray, force: np.ndarray, point: np.ndarray, positions: np.ndarray,
                 radii: np.ndarray, box: np.ndarray, edges: np.ndarray, *, axes: tuple[int, ...] = (0, 1, 2),
                 branch: np.ndarray | None = None) -> dict:
    """Mean stress of the layers of a box (:func:`layer_index`: by the distance of each sphere's
    centre to the nearest face of ``axes``).

    Parameters
    ----------
    i, j, force, point, branch
        The contact table as :func:`mesoscales.chains.particle_stress` takes it (``j < 0``: walls).
    positions : ndarray of shape (n, 3) [m]
    radii : ndarray of shape (n,) [m]
    box, edges, axes
        As :func:`layer_index` takes them.

    Returns
    -------
    dict with ``sigma`` (ndarray of shape (n_layer, 3, 3) [Pa], compression positive): the
    Love-Weber moments sum_p V_p sigma_p of the spheres whose centres lie in the layer, over the
    layer's volume; ``volume`` [m^3] and ``count`` per layer. Summed over the layers with their
    volumes it is the whole box's sum_c f (x) x_c / V over the wall contacts where every sphere is
    in equilibrium: the walls' stress. The centres crowd at some distances from a wall and thin
    out at others (layering), so a layer's stress scales with its share of the centres; ratios
    of one layer's stresses (at two times) do not.
    """
    return _layer_means(_moments(i, j, force, point, positions, radii, branch), positions, box, edges, axes)


def _moments(i, j, force, point, positions, radii, branch) -> np.ndarray:
    """Love-Weber moments V_p sigma_p of every sphere (ndarray of shape (n, 3, 3) [N m])."""
    from mesoscales.chains import particle_stress

    n = positions.shape[0]
    return particle_stress(n, i, j, force, point, positions, radii, branch=branch) * (4 / 3 * np.pi * radii**3)[:, None, None]


def _layer_means(moment: np.ndarray, positions: np.ndarray, box: np.ndarray, edges: np.ndarray,
                 axes: tuple[int, ...]) -> dict:
    """:func:`layer_stress` of the spheres' moments."""
    n = positions.shape[0]
    k, volume = layer_index(positions, box, edges, axes=axes)
    nl = volume.size
    sums = np.stack([np.bincount(k, weights=moment.reshape(n, 9)[:, c], minlength=nl + 1)[:nl] for c in range(9)], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        sigma = np.where(volume[:, None] > 0, sums / volume[:, None], np.nan).reshape(nl, 3, 3)
    return {"sigma": sigma, "volume": volume, "count": np.bincount(k, minlength=nl + 1)[:nl]}


def nonaffine_displacement(x0: np.ndarray, box0: np.ndarray, x1: np.ndarray, box1: np.ndarray) -> np.ndarray:
    """Displacements from ``x0`` to ``x1`` (ndarray of shape (n, 3) [m]) less the affine map of
    the box ``box0`` onto ``box1`` (shapes (3, 2)): what the spheres moved beyond the walls' own
    motion (ndarray of shape (n, 3) [m])."""
    lo0, lo1 = box0[:, 0], box1[:, 0]
    stretch = (box1[:, 1] - lo1) / (box0[:, 1] - lo0)
    return x1 - (lo1 + (x0 - lo0) * stretch)


#: slabs along each axis for the displacement profiles of a hold
N_SLAB = 10


def slab_profile(x0: np.ndarray, box0: np.ndarray, u: np.ndarray, *, n_slab: int = N_SLAB) -> np.ndarray:
    """Mean displacement component a of the spheres in each of ``n_slab`` equal slabs along
    axis a (by their centres ``x0`` in the box ``box0``), for a = x, y, z: ndarray of shape
    (3, n_slab), in the units of ``u`` (ndarray of shape (n, 3)); NaN for an empty slab. Its
    differences over the slab spacing are the strain profile along each axis."""
    frac = (x0 - box0[:, 0]) / (box0[:, 1] - box0[:, 0])
    k = np.clip((frac * n_slab).astype(np.int64), 0, n_slab - 1)
    out = np.empty((3, n_slab))
    for a in range(3):
        cnt = np.bincount(k[:, a], minlength=n_slab)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[a] = np.bincount(k[:, a], weights=u[:, a], minlength=n_slab) / cnt
    return out


def layer_q(eng, c, *, since: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, list]:
    """The walled engine's layers at its present state, its contact table ``c``
    (``eng.contacts(exact=True)``), :data:`LAYER_EDGES` in units of its
    spheres' mean radius: per layer by the nearest wall, q [Pa] (of the diagonal stresses xx, yy,
    zz), the diagonal stresses and the sphere count; per column shell by the nearest lateral
    wall (x, y), q (``q_lateral``); the whole box's q (all layers together, ``q_whole``). With
    ``since`` (positions, box) of an earlier state: per layer by the nearest wall, the spheres'
    mean non-affine displacement since then in r_mean (``displacement_rmean``), and its profiles
    along x, y and z (:func:`slab_profile`, r_mean, ``slab_displacement_rmean``; the slabs
    ``slab_width_rmean`` wide per axis)."""
    box = eng.walls.box
    x, r = eng.per_atom("x"), eng.radii()
    r_mean = float(np.mean(r))
    edges = np.asarray(LAYER_EDGES) * r_mean
    moment = _moments(c.i, c.j, c.force, c.point, x, r, c.branch)
    res = _layer_means(moment, x, box, edges, (0, 1, 2))
    col = _layer_means(moment, x, box, edges, (0, 1))
    diag = np.diagonal(res["sigma"], axis1=1, axis2=2)
    whole = np.einsum("lab,l->ab", np.nan_to_num(res["sigma"]), res["volume"]) / np.prod(box[:, 1] - box[:, 0])
    out = {"q": [q_of(s) for s in diag], "diagonal": diag.tolist(), "count": res["count"].tolist(),
           "q_lateral": [q_of(s) for s in np.diagonal(col["sigma"], axis1=1, axis2=2)],
           "count_lateral": col["count"].tolist(), "q_whole": q_of(np.diag(whole)), "r_mean": r_mean}
    if since is not None:
        disp = nonaffine_displacement(since[0], since[1], x, box) / r_mean
        out["slab_displacement_rmean"] = slab_profile(since[0], since[1], disp).tolist()
        out["slab_width_rmean"] = ((since[1][:, 1] - since[1][:, 0]) / N_SLAB / r_mean).tolist()
        u = np.linalg.norm(disp, axis=1)
        k, _ = layer_index(x, box, edges)
        nl = len(LAYER_EDGES) - 1
        out["displacement_rmean"] = (np.bincount(k, weights=u, minlength=nl + 1)[:nl]
                                     / np.maximum(np.bincount(k, minlength=nl + 1)[:nl], 1)).tolist()
    return out


def one_run(packing, cfg, hold_strain, hold_time: float, *, chains: bool = False, layers: bool = False) -> dict:
    """Consolidate ``packing``, shear it at the config's rate to ``hold_strain`` (one strain, or
    several in ascending order: the shear goes on after each hold), holding the axial strain for
    ``hold_time`` s at each; the shear records, the first hold's (``hold``), the later ones'
    (``later_holds``, where several) and the wall time. With ``chains`` each hold also records
    the force chains at its start (in motion) and end (at rest), ``chains_start`` /
    ``chains_end``, and over several holds ``chain_survival`` (:func:`chain_survival` of the
    chained spheres at their starts, ``start``, and at their ends, ``end``); with ``layers``
    (walled samples) the stresses of the layers along the walls and of the core,
    :func:`layer_q`, ``layers_start`` / ``layers_end``."""
    from mesoscales.dem.protocol import _advance_axial, _servo, consolidate, make_engine, measure, servo_chunk

    holds_at = sorted(np.atleast_1d(np.asarray(hold_strain, float)).tolist())
    t_wall = time.perf_counter()
    eng = make_engine(packing, cfg, stage="triaxial")
    try:
        consolidate(eng, cfg)
        L0 = eng.walls.lengths.copy()
        M = servo_chunk(cfg)
        servo = _servo(cfg, (0, 1))
        rate = cfg.triaxial.strain_rate
        vz = rate * L0[2] / 2
        keys = ("axial_strain", "time", "q", "p", "volumetric_strain", "kinetic_elastic_ratio",
                "unbalanced_force_ratio", "coordination_number", "mechanical_coordination_number", "lateral_stress_error")
        shear: dict[str, list] = {k: [] for k in keys}
        holds: list[dict[str, list]] = []
        chained_at: dict[str, list[np.ndarray]] = {"start": [], "end": []}  # which spheres, at each hold's start and end

        def record(into, t0):
            m = measure(eng, cfg, full=True)
            L = eng.walls.lengths
            vals = (float((L0[2] - L[2]) / L0[2]), eng.time - t0, q_of(m.stress), float(m.stress.mean()),
                    float(np.prod(L / L0) - 1), m.ke_ratio, m.unbalanced, m.z, m.zm,
                    float(0.5 * (m.stress[0] + m.stress[1]) / cfg.triaxial.confining - 1))
            for k, v in zip(keys, vals):
                into[k].append(float(v))

        def hold():
            h: dict[str, list] = {k: [] for k in keys}
            t_hold = eng.time
            record(h, t_hold)
            c = eng.contacts(exact=True) if chains or layers else None  # one table for both
            if chains:
                h["chains_start"], at_start = chain_stats(eng, c)
                if chained_at["start"]:  # the turnover over the shear since the last hold's start, for scale
                    h["chains_start"]["kept_since_previous_hold"] = kept(chained_at["start"][-1], at_start)
                chained_at["start"].append(at_start)
            if layers:
                h["layers_start"] = layer_q(eng, c)
                start = (eng.per_atom("x"), eng.walls.box.copy())
            for t_next in hold_times(hold_time):
                while eng.time - t_hold < t_next - 0.5 * eng.dt:
                    steps = int(min(M, max(1, math.ceil((t_next - (eng.time - t_hold)) / eng.dt - 1e-9))))
                    _advance_axial(eng, servo, steps, 0.0)
                    eng.run(steps)
                record(h, t_hold)
            c = eng.contacts(exact=True) if chains or layers else None
            if chains:
                h["chains_end"], at_end = chain_stats(eng, c)
                h["chains_end"]["kept_from_start"] = kept(at_start, at_end)  # over the hold, at rest
                chained_at["end"].append(at_end)
            if layers:
                h["layers_end"] = layer_q(eng, c, since=start)
            holds.append(h)

        t0 = eng.time
        tc = cfg.triaxial
        top = holds_at[-1]
        marks = np.round(np.arange(0, int(top / tc.snapshot_every + 1e-9) + 1) * tc.snapshot_every, 10)
        marks = np.unique(np.r_[marks[marks < top - 1e-12], holds_at])
        logs = np.round(np.arange(0, int(top / tc.log_every + 1e-9) + 1) * tc.log_every, 10)
        logs = np.unique(np.r_[logs, holds_at])
        k_log, k_mark, k_hold = 0, 0, 0
        while True:
            eps = (L0[2] - eng.walls.lengths[2]) / L0[2]
            while k_log < len(logs) and eps >= logs[k_log] - 1e-12:
                if k_log == len(logs) - 1 or eps < logs[k_log + 1] - 1e-12:
                    record(shear, t0)
                k_log += 1
            while k_mark < len(marks) and eps >= marks[k_mark] - 1e-12:
                if eng.nprocs > 1 or eng.periodic:  # as a snapshot of protocol.triaxial does: a set-up run
                    eng.contacts(exact=True)
                k_mark += 1
            if k_hold < len(holds_at) and eps >= holds_at[k_hold] - 1e-12:
                hold()
                k_hold += 1
            if k_mark >= len(marks):
                break
            remaining = marks[k_mark] - eps
            steps = int(min(M, max(1, math.ceil(remaining * L0[2] / (2 * vz * eng.dt) - 1e-9))))
            _advance_axial(eng, servo, steps, vz)
            eng.run(steps)
        out = {"shear": shear, "hold": holds[0], "wall_s": time.perf_counter() - t_wall, "steps": eng.steps,
               "dt": eng.dt, "rate": rate}
        if len(holds) > 1:
            out["later_holds"] = holds[1:]
            if chains:  # the chain lifespans' survival over the holds, read in motion (their starts) and at rest (ends)
                out["chain_survival"] = {when: chain_survival(np.array(m), holds_at).tolist() for when, m in chained_at.items()}
        return out
    finally:
        eng.close()


def relaxation_slope(t: np.ndarray, y: np.ndarray, *, t_from: float = FIT_FROM_S) -> float:
    """Slope of ``y`` against log10(t) over t >= ``t_from`` (least squares): the change per decade
    of hold time; NaN where fewer than 3 points lie in the fit range."""
    sel = t >= t_from
    if sel.sum() < 3:
        return float("nan")
    return float(np.polyfit(np.log10(t[sel]), y[sel], 1)[0])


def summary(run: dict) -> dict:
    """Per run: q and the volumetric strain when the (first) hold starts and ends, their changes,
    and their slopes per decade of hold time from FIT_FROM_S on; q at the start and end of every
    hold, and its chains' and layers' figures where recorded."""
    every = [run["hold"], *run.get("later_holds", [])]
    h = {k: np.asarray(v) for k, v in run["hold"].items()}
    q0, ev0 = h["q"][0], h["volumetric_strain"][0]
    t = h["time"]
    return {"q_start_kpa": q0 / 1e3, "q_end_kpa": h["q"][-1] / 1e3, "q_change_pct": 100 * (h["q"][-1] / q0 - 1),
            "q_pct_per_decade": relaxation_slope(t[1:], 100 * (h["q"][1:] / q0 - 1)),
            "volumetric_strain_change_pct": 100 * (h["volumetric_strain"][-1] - ev0),
            "volumetric_strain_pct_per_decade": relaxation_slope(t[1:], 100 * (h["volumetric_strain"][1:] - ev0)),
            "kinetic_elastic_ratio_end": float(h["kinetic_elastic_ratio"][-1]), "hold_time_s": float(t[-1]),
            # every hold (the first and any later ones): where, q in motion when it starts and at rest when it ends
            "holds_at_strain": [float(x["axial_strain"][0]) for x in every],
            "holds_q_start_kpa": [x["q"][0] / 1e3 for x in every], "holds_q_end_kpa": [x["q"][-1] / 1e3 for x in every],
            **({f"holds_{k}_{when}": [x[f"chains_{when}"][k] for x in every] for k in ("chained_fraction", "mean_chain_length")
                for when in ("start", "end")} if "chains_start" in run["hold"] else {}),
            # of the spheres chained when a hold starts, the fraction still chained at its end (at rest), and of
            # those chained at the last hold's start, the fraction chained at this one's (sheared in between)
            **({"holds_chained_kept_at_rest": [x["chains_end"]["kept_from_start"] for x in every],
                "holds_chained_kept_since_previous": [x["chains_start"].get("kept_since_previous_hold", float("nan"))
                                                      for x in every]}
               if "kept_from_start" in run["hold"].get("chains_end", {}) else {}),
            # the layers' q and the whole box's Love-Weber q per hold (lists of one list per layer)
            **({f"holds_{name}_{when}_kpa": [(np.asarray(x[f"layers_{when}"][k]) / 1e3).tolist() for x in every]
                for k, name in (("q", "layer_q"), ("q_lateral", "column_q"), ("q_whole", "q_whole"))
                for when in ("start", "end")}
               if "layers_start" in run["hold"] else {}),
            **({"holds_displacement_rmean": [x["layers_end"]["displacement_rmean"] for x in every]}
               if "layers_end" in run["hold"] else {}),
            **({f"chain_survival_{when}": run["chain_survival"][when] for when in ("start", "end")}
               if "chain_survival" in run else {}),
            **({f"holds_slab_{k}_rmean": [x["layers_end"][f"slab_{k}_rmean"] for x in every] for k in ("displacement", "width")}
               if "slab_displacement_rmean" in run["hold"].get("layers_end", {}) else {})}


def _update(label: str, seed: int, entry: dict | None, meta: dict, *, reading: str = "") -> dict:
    """Under a lock: re-read the results, set ``runs[seed]`` of ``label`` (where ``entry``), the
    descriptive fields ``meta`` gives (note, compare) and the section's ``reading`` (where given),
    write them atomically; returns them."""
    OUT.mkdir(exist_ok=True)

    def change(res: dict) -> bool:
        res["fit_from_s"] = FIT_FROM_S
        lab = res["labels"].setdefault(label, {**meta, "runs": {}})
        other = {k: (lab.get(k), meta[k]) for k in SETTINGS if lab.get(k) != meta[k]}
        if other:
            raise SystemExit(f"--label {label!r} holds runs of other settings in {JSON} (theirs, these: {other}): "
                             "give these runs a label of their own")
        described = {k: meta[k] for k in DESCRIPTIVE if meta.get(k) and lab.get(k) != meta[k]}
        lab.update(described)
        if reading and res.get("reading") != reading:
            res["reading"] = described["reading"] = reading
        if entry is not None:
            lab["runs"][str(seed)] = entry
        return entry is not None or bool(described)

    return update_json(JSON, {"cores": os.cpu_count(), "labels": {}}, change)


def plot(res: dict, path: Path) -> None:
    """Left and middle: q(t) / q(0) - 1 and the change of the volumetric strain against the hold
    time, each run a thin line, each label's mean a thick one (dotted: the time a 1 % strain takes
    at the ladders' rates). Right: q when the hold starts (in motion, open) and ends (at rest,
    filled) against the rate of the shear before it, mean +- standard error over the members (labels
    with two or more). Labels held at one strain only (those held at several are in the table)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 5.6), gridspec_kw={"width_ratios": [1, 1, 0.8]})
    rates: set[float] = set()
    single = [(label, lab) for label, lab in res["labels"].items() if not isinstance(lab["hold_strain"], list)]
    cmap = plt.get_cmap("tab10" if len(single) <= 10 else "tab20")
    for k, (label, lab) in enumerate(single):
        col = cmap(k)
        curves, q_ends = [], []
        for run in lab["runs"].values():
            h = {n: np.asarray(v) for n, v in run["hold"].items()}
            t = h["time"][1:]
            dq = 100 * (h["q"][1:] / h["q"][0] - 1)
            dv = 100 * (h["volumetric_strain"][1:] - h["volumetric_strain"][0])
            axes[0].semilogx(t, dq, color=col, lw=0.6, alpha=0.4)
            axes[1].semilogx(t, dv, color=col, lw=0.6, alpha=0.4)
            curves.append((t, dq, dv))
            q_ends.append((h["q"][0] / 1e3, h["q"][-1] / 1e3))
        if not curves:
            continue
        n = min(len(c[0]) for c in curves)
        t = curves[0][0][:n]
        axes[0].semilogx(t, np.mean([c[1][:n] for c in curves], 0), color=col, lw=2, label=f"{label} ({len(curves)})")
        axes[1].semilogx(t, np.mean([c[2][:n] for c in curves], 0), color=col, lw=2)
        qe = np.array(q_ends)
        if len(qe) < 2:  # single runs: no standard error (their values are in the table)
            continue
        se = qe.std(0, ddof=1) / np.sqrt(len(qe))
        rates.add(lab["strain_rate"])
        r = lab["strain_rate"] * (1 + 0.04 * (k % 3 - 1))  # labels at one rate side by side
        axes[2].errorbar([r], [qe[:, 0].mean()], yerr=[se[0]], fmt="o", mfc="none", color=col, capsize=3)
        axes[2].errorbar([r], [qe[:, 1].mean()], yerr=[se[1]], fmt="o", color=col, capsize=3)
    for ax in axes[:2]:
        for r in (0.625, 0.15625, 0.0390625, 0.009765625):
            ax.axvline(0.01 / r, color="0.6", ls=":", lw=0.8)
            ax.text(0.01 / r, 1.0, f"1 % at {r:.3g} /s", transform=ax.get_xaxis_transform(), rotation=90,
                    va="top", ha="right", fontsize=7, color="0.4")
        ax.set_xlabel("time since the axial strain was held [s]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("q / q(hold start) - 1 [%]")
    axes[1].set_ylabel("change of volumetric strain [%] (contraction < 0)")
    axes[2].set_xscale("log")
    axes[2].set_xticks(sorted(rates), [f"{r:.3g}" for r in sorted(rates)])
    axes[2].minorticks_off()
    axes[2].set_xlabel("strain rate of the shear before the hold [1/s]")
    axes[2].set_ylabel("q [kPa]: open in motion (hold start), filled at rest (end)")
    axes[2].grid(alpha=0.3)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle("Relaxation at a held axial strain, lateral stresses servo-held", fontsize=10)
    fig.tight_layout(rect=(0, 0.05 + 0.03 * math.ceil(len(single) / 3), 1, 1))
    tmp = path.with_suffix(f".{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def window(summary: dict) -> np.ndarray:
    """Which holds of a run (its :func:`summary`) lie within 1-4 % strain, the peak window the
    tables and charts average over: ndarray of bool, one per hold."""
    at = np.asarray(summary["holds_at_strain"])
    return (at >= 0.01 - 1e-9) & (at <= 0.04 + 1e-9)


def profile_strains(slab_u: np.ndarray, width: np.ndarray) -> dict[str, np.ndarray]:
    """Strains of a hold's displacement profiles (:func:`slab_profile`: ``slab_u`` of shape
    (3, n_slab) and the slab widths ``width`` of shape (3,), in one length unit), extension
    positive: ``middle`` (shape (3,)), between the mean displacements of the second and the
    second-to-last slab along each axis over their distance (the middle of the sample, its end
    slabs left out), and ``ends`` (shape (3,)), the mean of the first and the last slab pair's."""
    u = np.asarray(slab_u, float)
    w = np.asarray(width, float)
    n = u.shape[1]
    middle = (u[:, n - 2] - u[:, 1]) / ((n - 3) * w)
    ends = 0.5 * ((u[:, 1] - u[:, 0]) + (u[:, n - 1] - u[:, n - 2])) / w
    return {"middle": middle, "ends": ends}


def plot_profiles(res: dict, path: Path) -> None:
    """The mean non-affine displacement over a hold (at rest) per slab against the slab's
    position, along z (left) and x, y (right, their mean), per label with profiles: the mean
    over its holds within 1-4 % and its members, +- the standard error over the members. A
    straight line through the middle is a uniform strain; flat in the middle and steep at the
    ends, the end layers giving way."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharey=True)
    drawn = 0
    for label, lab in res["labels"].items():
        sm = [r["summary"] for r in lab["runs"].values() if "holds_slab_displacement_rmean" in r["summary"]]
        if not sm:
            continue
        col = f"C{drawn}"
        drawn += 1
        win = window(sm[0])
        prof = np.array([np.asarray(s["holds_slab_displacement_rmean"])[win].mean(0) for s in sm])  # (member, 3, n_slab)
        n = prof.shape[2]
        centre = (np.arange(n) + 0.5) / n
        for ax, y in ((axes[0], prof[:, 2]), (axes[1], prof[:, :2].mean(1))):
            se = y.std(0, ddof=1) / np.sqrt(len(y)) if len(y) > 1 else np.zeros(n)
            ax.errorbar(centre, y.mean(0), yerr=se, marker="o", ms=3, capsize=2, color=col, label=f"{label} ({len(y)})")
    for ax, name in zip(axes, ("slab centre z / height (axial: the strain is held)",
                               "slab centre x / width, y / width, mean (lateral: the stress is held)")):
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set_xlabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean non-affine displacement over the hold [r_mean]")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=1, fontsize=8, frameon=False)
    fig.suptitle("Where a walled sample gives way at rest: displacement profiles over a hold", fontsize=10)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    tmp = path.with_suffix(f".{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def main() -> None:
    from mesoscales import __version__
    from mesoscales.config import load, parse_override
    from mesoscales.io import read_packing_text

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packing", help="a prepared packing, e.g. RESULTS/prepared_loose.txt")
    ap.add_argument("--label", required=True, help="the runs' setting, e.g. 'loose, periodic cell of 2,000'")
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--preset", default="periodic")
    ap.add_argument("--hold-strain", type=float, nargs="+", default=[0.02],
                    help="the axial strain(s) to hold at; several: a hold at each, the shear going on in between")
    ap.add_argument("--hold-time", type=float, default=0.5, help="seconds of simulated time")
    ap.add_argument("--jitter", type=float, default=1e-9, help="of the mean radius (0 < jitter <= 1e-3)")
    ap.add_argument("--note", default="", help="how the packing was made")
    ap.add_argument("--compare", default="", metavar="LADDER_JSON=LADDER",
                    help="the rate ladder of the same setting, e.g. 'rate_ladder_loose_periodic2000.json=A periodic "
                         "cell of 2,000 spheres' (results/): its q per decade of the rate beside the hold's per decade of time")
    ap.add_argument("--chains", action="store_true", help="force chains at the start and end of each hold")
    ap.add_argument("--layers", action="store_true",
                    help="walled samples: the stresses of the layers along the walls and of the core at each hold's start and end")
    ap.add_argument("--reading", default="", help="what the runs say (the benchmarks/README.md section's reading)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args()
    if not all(0 < h <= 0.2 for h in a.hold_strain) or len(set(a.hold_strain)) < len(a.hold_strain):
        ap.error(f"--hold-strain {a.hold_strain}: each must be in (0, 0.2], none twice")
    if not 1e-3 <= a.hold_time <= 100:
        ap.error(f"--hold-time {a.hold_time}: must be in [1e-3, 100] s")
    if not 0 < a.jitter <= 1e-3:
        ap.error(f"--jitter {a.jitter}: must be in (0, 1e-3] (a fraction of the mean radius)")
    if min(a.seeds) < 0:
        ap.error("--seeds: must be >= 0")
    if a.compare:
        f, sep, lad = a.compare.partition("=")
        if not sep or not (OUT / f).exists():
            ap.error(f"--compare {a.compare!r}: expected LADDER_JSON=LADDER with LADDER_JSON a file in {OUT}")
        if lad not in [x["label"] for x in json.loads((OUT / f).read_text())["ladders"]]:
            ap.error(f"--compare {a.compare!r}: {f} has no ladder {lad!r}")
    over = dict(parse_override(s) for s in a.set)
    cfg = load(a.preset, overrides=over)
    if a.layers and cfg.boundary == "periodic":
        ap.error("--layers: only for a walled sample (a periodic cell has no walls to measure the layers from)")
    base = read_packing_text(Path(a.packing))
    meta = {"packing": a.packing, "n_particles": base.n, "preset": a.preset, "overrides": a.set,
            "hold_strain": a.hold_strain[0] if len(a.hold_strain) == 1 else sorted(a.hold_strain), "hold_time_s": a.hold_time, "strain_rate": cfg.triaxial.strain_rate,
            "jitter": a.jitter, "chains": a.chains, "layers": a.layers, "note": a.note, "compare": a.compare, "mesoscales": __version__}
    for seed in a.seeds:
        done = _update(a.label, seed, None, meta, reading=a.reading)["labels"][a.label]["runs"]
        if str(seed) in done:
            print(f"{a.label}, seed {seed}: done before", flush=True)
            continue
        run = one_run(jittered(base, seed, a.jitter), cfg, a.hold_strain, a.hold_time, chains=a.chains, layers=a.layers)
        run["summary"] = summary(run)
        res = _update(a.label, seed, run, meta)
        s = run["summary"]
        print(f"{a.label}, seed {seed}: {run['wall_s']:.0f} s; q {s['q_start_kpa']:.1f} -> {s['q_end_kpa']:.1f} kPa "
              f"({s['q_change_pct']:+.1f} %, {s['q_pct_per_decade']:+.2f} % per decade), volumetric strain "
              f"{s['volumetric_strain_change_pct']:+.3f} % ({s['volumetric_strain_pct_per_decade']:+.3f} % per decade)",
              flush=True)
        plot(res, OUT / "creep_hold.png")
        if "holds_slab_displacement_rmean" in s:
            plot_profiles(res, OUT / "creep_hold_profiles.png")


if __name__ == "__main__":
    main()
