"""Particle travel paths in the pore network (paper sections 4.3.1-4.3.2, design.md section 6).

A particle of radius r in pore i moves to the downstream neighbour k (p_k < p_i) whose
constriction admits it (R_ik > r) and that maximises |grad p|_ik R_ik^2, with
|grad p|_ik = |p_i - p_k| / |x_i - x_k|; it stops when there is none. ``rule="strict"`` is the
literal reading of eq. 12: the best downstream neighbour regardless of r, and the particle stops
if that one is too narrow. Paths leaving the core box are *percolating*: counted, excluded from
the means.

All pores and all radii advance in lock-step with numpy (a path never revisits a pore because
the pressure strictly decreases along it), so the cost is one gather per step of the longest path.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from . import schema
from .schema import Var

schema.register("paths", {
    "radius": Var(("radius",), "m", "particle radius r"),
    "sample": Var(("sample",), None, "sample name"),
    "strain": Var(("strain",), "1", "nominal axial strain |eps_zz|"),
    "radius_normalized": Var(("radius",), "1", "r / r_mean"),
    "start_pore": Var(("start",), "1", "index of the core pore where the path starts"),
    "travel_distance": Var(("radius", "start"), "m", "path length D(n0, r)"),
    "tortuosity": Var(("radius", "start"), "1", "T = D / |x_end - x_0| (1 for a particle that cannot move)"),
    "end_pore": Var(("radius", "start"), "1", "pore where the path ends (first non-core pore if percolating)"),
    "n_steps": Var(("radius", "start"), "1", "number of constrictions crossed"),
    "percolating": Var(("radius", "start"), None, "1 if the path left the core (percolated)"),
    "mean_travel_distance": Var(("sample", "strain", "radius"), "m", "D-bar(r): mean path length of the non-percolating paths"),
    "mean_travel_distance_normalized": Var(("sample", "strain", "radius"), "1", "D-bar(r) / r_mean"),
    "mean_tortuosity": Var(("sample", "strain", "radius"), "1", "T-bar(r): mean tortuosity of the non-percolating paths"),
    "percolating_fraction": Var(("sample", "strain", "radius"), "1", "fraction of the paths that percolate, P(r)"),
    "n_non_percolating": Var(("sample", "strain", "radius"), "1", "number of non-percolating paths behind D-bar(r) and T-bar(r)"),
    "moving_fraction": Var(("sample", "strain", "radius"), "1", "fraction of the core pores from which a particle of radius r moves"),
    "arrest_radius": Var(("sample", "strain"), "m", "smallest radius on the grid for which no core pore lets a particle move"),
})
schema.DIMENSIONS.setdefault("start", "core pore where a path starts")
schema.DIMENSIONS.setdefault("radius", "particle radius of the travel-path grid")


class PathError(ValueError):
    pass


def successors(n: int, i: np.ndarray, j: np.ndarray, R: np.ndarray, p: np.ndarray, x: np.ndarray, radii: np.ndarray, *,
               rule: str = "default") -> np.ndarray:
    """Next pore of every pore for every particle radius, shape (n_radius, n); -1 = stops.

    Parameters
    ----------
    i, j : ndarray of shape (n_edge,)
        Pores joined by each open constriction.
    R : ndarray of shape (n_edge,)
        Constriction radii [m].
    p : ndarray of shape (n,)
        Pore pressures [Pa] (NaN pores are never entered).
    x : ndarray of shape (n, 3)
        Pore positions [m].
    radii : ndarray of shape (n_radius,)
    """
    if rule not in ("default", "strict"):
        raise PathError(f"rule = {rule!r} must be 'default' or 'strict'")
    src = np.r_[i, j]
    dst = np.r_[j, i]
    RR = np.r_[R, R]
    ok = np.isfinite(p[src]) & np.isfinite(p[dst]) & (p[dst] < p[src])
    src, dst, RR = src[ok], dst[ok], RR[ok]
    grad = (p[src] - p[dst]) / np.maximum(np.linalg.norm(x[src] - x[dst], axis=1), 1e-300)
    score = grad * RR**2
    order = np.lexsort((-score, src))  # by source, best score first
    src, dst, RR = src[order], dst[order], RR[order]
    starts = np.searchsorted(src, np.arange(n))
    has = np.zeros(n, bool)
    has[src] = True
    out = np.full((radii.size, n), -1, np.int64)
    E = src.size
    if E == 0:
        return out
    pos = np.arange(E)
    for k, r in enumerate(radii):
        if rule == "strict":
            first = starts[has]
            fit = RR[first] > r
            out[k, np.flatnonzero(has)[fit]] = dst[first[fit]]
        else:
            cand = np.where(RR > r, pos, E)
            best = np.minimum.reduceat(cand, starts[has])
            good = best < E
            out[k, np.flatnonzero(has)[good]] = dst[best[good]]
    return out


def walk(succ: np.ndarray, x: np.ndarray, start: np.ndarray, in_core: np.ndarray) -> dict[str, np.ndarray]:
    """Follow all paths at once by pointer jumping.

    A path stops where its pore has no successor or where it enters a pore outside the core
    (percolating). Each pore's (distance, steps, end) to its terminal is computed for all pores
    and radii by doubling: J <- J[J], D <- D + D[J], S <- S + S[J], about log2(longest path)
    rounds of whole-array gathers (paths that merge downstream share the work).

    Parameters
    ----------
    succ : ndarray of shape (n_radius, n)
    x : ndarray of shape (n, 3)
    start : ndarray of shape (n_start,)
    in_core : ndarray of shape (n,) of bool

    Returns
    -------
    dict with ``distance``, ``end``, ``steps``, ``percolating`` of shape (n_radius, n_start).
    """
    nr, n = succ.shape
    nxt = np.where(in_core[None, :], succ, -1)  # non-core pores are terminals
    term = (nxt < 0).ravel()
    it = np.int32 if nr * n < 2**31 else np.int64  # int32 halves the memory traffic of the gathers
    cols = np.broadcast_to(np.arange(n, dtype=it), (nr, n)).ravel()
    base = np.repeat(np.arange(nr, dtype=it) * it(n), n)
    # J, D, S live on the flat (radius, pore) index; terminals point at themselves
    J = np.where(term, cols, nxt.ravel().astype(it)) + base
    D = np.zeros(nr * n)
    mv = np.flatnonzero(~term)
    a, b = J[mv] - base[mv], cols[mv]
    d2 = np.zeros(mv.size)
    for c in range(3):  # 1-D takes: much faster than fancy indexing of (n, 3) rows
        xc = np.ascontiguousarray(x[:, c])
        d2 += (xc.take(a) - xc.take(b)) ** 2
    D[mv] = np.sqrt(d2)
    S = (~term).astype(it)
    act = mv[~term.take(J.take(mv))]  # entries whose pointer is not yet a terminal
    for _ in range(int(np.ceil(np.log2(n + 1))) + 2):
        if act.size == 0:
            break
        Ja = J.take(act)
        # every right-hand side is gathered before its scatter: a synchronous doubling round
        D[act] = D.take(act) + D.take(Ja)
        S[act] = S.take(act) + S.take(Ja)
        J[act] = J.take(Ja)
        act = act[~term.take(J.take(act))]
    else:  # pragma: no cover - impossible with strictly decreasing pressure
        raise PathError("paths did not terminate (a cycle in the successor graph)")
    J = (J - base).reshape(nr, n)
    D = D.reshape(nr, n)
    S = S.reshape(nr, n)
    end = J[:, start]
    return {"distance": D[:, start], "end": end, "steps": S[:, start], "percolating": ~in_core[end]}


def paths_dataset(net: xr.Dataset, flow: xr.Dataset, *, radii: np.ndarray | None = None, rule: str = "default",
                  r_max: float = 0.6, dr: float = 0.01) -> xr.Dataset:
    """Paths from every core pore for every radius and their means.

    ``radii`` defaults to 0 .. ``r_max`` r_mean in steps of ``dr`` r_mean.
    """
    rm = float(net.attrs["r_mean"])
    if radii is None:
        radii = np.round(np.arange(0, r_max + dr / 2, dr), 10) * rm
    radii = np.asarray(radii, float)
    if (radii < 0).any() or not np.isfinite(radii).all():
        raise PathError("particle radii must be finite and >= 0")
    cp = net["constriction_pores"].values
    inner = (cp >= 0).all(1) & (net["constriction_closed"].values == 0)
    i, j = cp[inner, 0], cp[inner, 1]
    R = net["constriction_radius"].values[inner]
    p = flow["pore_pressure"].values
    x = net["pore_position"].values
    n = x.shape[0]
    in_core = net["pore_in_core"].values.astype(bool) & np.isfinite(p)
    start = np.flatnonzero(in_core)
    if start.size == 0:
        raise PathError("no core pore with a pressure: nothing to start from")
    succ = successors(n, i, j, R, p, x, radii, rule=rule)
    w = walk(succ, x, start, in_core)
    disp = np.linalg.norm(x[w["end"]] - x[start][None], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tort = np.where(w["distance"] > 0, w["distance"] / disp, 1.0)
    stay = ~w["percolating"]
    cnt = stay.sum(1)
    with np.errstate(invalid="ignore"):
        dbar = np.where(cnt > 0, (w["distance"] * stay).sum(1) / np.maximum(cnt, 1), np.nan)
        tbar = np.where(cnt > 0, (tort * stay).sum(1) / np.maximum(cnt, 1), np.nan)
    perc = w["percolating"].mean(1)
    moving = (w["steps"] > 0).mean(1)
    none = np.flatnonzero(moving == 0)
    arrest = float(radii[none[0]]) if none.size else np.inf
    ds = xr.Dataset(
        {
            "start_pore": (("start",), start),
            "travel_distance": (("radius", "start"), w["distance"]),
            "tortuosity": (("radius", "start"), tort),
            "end_pore": (("radius", "start"), w["end"]),
            "n_steps": (("radius", "start"), w["steps"]),
            "percolating": (("radius", "start"), w["percolating"].astype(np.int8)),
            "mean_travel_distance": (("radius",), dbar),
            "mean_travel_distance_normalized": (("radius",), dbar / rm),
            "mean_tortuosity": (("radius",), tbar),
            "percolating_fraction": (("radius",), perc),
            "n_non_percolating": (("radius",), cnt.astype(np.int64)),
            "moving_fraction": (("radius",), moving),
            "arrest_radius": ((), arrest),
        },
        coords={"radius": radii, "radius_normalized": ("radius", radii / rm)},
        attrs={"rule": rule, "r_mean": rm, "n_start": int(start.size),
               "means": "over non-percolating paths (NaN where every path percolates: see percolating_fraction)",
               "arrest_radius_note": "inf if particles still move at the largest radius of the grid"},
    )
    return ds
