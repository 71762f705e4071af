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

#: the version of the method behind this module's product: raise it with any change that alters
#: the product's values, and the study (mesoscales.study) recomputes the products made before it
METHOD_VERSION = 1

schema.register("paths", {
    "radius": Var(("radius",), "m", "particle radius r"),
    "sample": Var(("sample",), None, "sample name"),
    "strain": Var(("strain",), "1", "nominal axial strain |eps_zz|"),
    "radius_normalized": Var(("radius",), "1", "r / r_mean"),
    "start_pore": Var(("start",), "1", "index of the core pore where the path starts"),
    "travel_distance": Var(("radius", "start"), "m", "path length D(n0, r)"),
    "tortuosity": Var(("radius", "start"), "1", "T = D / |x_end - x_0| (unwrapped in a periodic cell; 1 for a particle that cannot move)"),
    "end_pore": Var(("radius", "start"), "1", "pore where the path ends (first non-core pore if percolating; -1 if capped in a periodic cell)"),
    "n_steps": Var(("radius", "start"), "1", "number of constrictions crossed"),
    "percolating": Var(("radius", "start"), None, "1 if the path left the core (percolated); periodic cell: reached the travel cap"),
    "mean_travel_distance": Var(("sample", "strain", "radius"), "m", "D-bar(r): mean path length of the non-percolating paths"),
    "mean_travel_distance_normalized": Var(("sample", "strain", "radius"), "1", "D-bar(r) / r_mean"),
    "mean_tortuosity": Var(("sample", "strain", "radius"), "1", "T-bar(r): mean tortuosity of the non-percolating paths"),
    "percolating_fraction": Var(("sample", "strain", "radius"), "1", "fraction of the paths that percolate, P(r)"),
    "n_non_percolating": Var(("sample", "strain", "radius"), "1", "number of non-percolating paths behind D-bar(r) and T-bar(r)"),
    "restricted_mean_travel_distance": Var(("sample", "strain", "radius"), "m", "Kaplan-Meier restricted mean E[min(D, H)] "
                                           "of the travel distance, censored paths included (H: attribute horizon)"),
    "restricted_mean_travel_distance_normalized": Var(("sample", "strain", "radius"), "1", "restricted mean travel distance / r_mean"),
    "travel_beyond_horizon": Var(("sample", "strain", "radius"), "1", "Kaplan-Meier estimate of P(D > H) (NaN if no path is observed up to H)"),
    "moving_fraction": Var(("sample", "strain", "radius"), "1", "fraction of the core pores from which a particle of radius r moves"),
    "arrest_radius": Var(("sample", "strain"), "m", "smallest radius on the grid for which no core pore lets a particle move"),
    "permeability": Var(("sample", "strain"), "m2", "apparent Darcy permeability of the snapshot's flow along its axis "
                        "(the flow product's; the study's paths only)"),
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
    src, dst = np.r_[i, j], np.r_[j, i]
    drop = p[src] - p[dst]
    length = np.linalg.norm(x[src] - x[dst], axis=1)
    e = choose_links(n, src, dst, np.r_[R, R], drop, length, radii, rule=rule)
    return np.where(e >= 0, dst[np.maximum(e, 0)], -1)


def choose_links(n: int, src: np.ndarray, dst: np.ndarray, R: np.ndarray, drop: np.ndarray, length: np.ndarray,
                 radii: np.ndarray, *, rule: str = "default") -> np.ndarray:
    """The rule of :func:`successors` on directed links: for every radius and pore, the index of the
    link a particle takes (-1: it stops).

    Parameters
    ----------
    src, dst : ndarray of shape (n_link,)
        Directed links (both directions of every constriction).
    R : ndarray of shape (n_link,)
        Constriction radii [m].
    drop : ndarray of shape (n_link,)
        Pressure drop p_src - p_dst [Pa] (links with drop <= 0 or NaN are never taken).
    length : ndarray of shape (n_link,)
        Distance of the two pores [m].

    Returns
    -------
    ndarray of shape (n_radius, n)
    """
    if rule not in ("default", "strict"):
        raise PathError(f"rule = {rule!r} must be 'default' or 'strict'")
    link = np.arange(src.size)
    ok = np.isfinite(drop) & (drop > 0)
    src, link, RR = src[ok], link[ok], R[ok]
    score = drop[ok] / np.maximum(length[ok], 1e-300) * RR**2
    order = np.lexsort((-score, src))  # by source, best score first
    src, link, RR = src[order], link[order], RR[order]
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
            out[k, np.flatnonzero(has)[fit]] = link[first[fit]]
        else:
            cand = np.where(RR > r, pos, E)
            best = np.minimum.reduceat(cand, starts[has])
            good = best < E
            out[k, np.flatnonzero(has)[good]] = link[best[good]]
    return out


def walk(succ: np.ndarray, x: np.ndarray, start: np.ndarray, in_core: np.ndarray, *, step: np.ndarray | None = None,
         cap: float = np.inf) -> dict[str, np.ndarray]:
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
    step : ndarray of shape (n_radius, n, 3), optional
        Displacement of each pore's step [m] (default x[succ] - x); in a periodic network it
        crosses the periodic faces, and the paths are unwrapped.
    cap : float
        Paths longer than ``cap`` [m] are stopped there and flagged (``capped``): in a periodic
        network a particle may travel for ever.

    Returns
    -------
    dict with ``distance``, ``end``, ``steps``, ``percolating`` (left the core), ``capped`` and
    ``displacement`` (end - start, shape (n_radius, n_start, 3)), all of shape (n_radius, n_start).
    For capped paths ``distance`` is only a lower bound (>= cap) and ``end`` is -1.
    """
    nr, n = succ.shape
    nxt = np.where(in_core[None, :], succ, -1)  # non-core pores are terminals
    term = (nxt < 0).ravel()
    it = np.int32 if nr * n < 2**31 else np.int64  # int32 halves the memory traffic of the gathers
    cols = np.broadcast_to(np.arange(n, dtype=it), (nr, n)).ravel()
    base = np.repeat(np.arange(nr, dtype=it) * it(n), n)
    # J, D, S, U live on the flat (radius, pore) index; terminals point at themselves
    J = np.where(term, cols, nxt.ravel().astype(it)) + base
    D = np.zeros(nr * n)
    mv = np.flatnonzero(~term)
    a, b = J[mv] - base[mv], cols[mv]
    # the displacement is accumulated only for explicit (periodic) steps; otherwise it is x_end - x_0
    U = [np.zeros(nr * n) for _ in range(3)] if step is not None else []
    d2 = np.zeros(mv.size)
    for c in range(3):  # 1-D takes: much faster than fancy indexing of (n, 3) rows
        if step is None:
            xc = np.ascontiguousarray(x[:, c])
            dc = xc.take(a) - xc.take(b)
        else:
            dc = np.ascontiguousarray(step[..., c]).ravel().take(mv)
            U[c][mv] = dc
        d2 += dc**2
    D[mv] = np.sqrt(d2)
    S = (~term).astype(it)
    capped = np.zeros(nr * n, bool)
    act = mv[~term.take(J.take(mv))]  # entries whose pointer is not yet a terminal
    rounds = int(np.ceil(np.log2(n + 1))) + 2 if not np.isfinite(cap) else 64
    for _ in range(rounds):
        if np.isfinite(cap):  # longer than the cap already: stop (the rest of the path only adds)
            over = D.take(act) >= cap
            capped[act[over]] = True
            act = act[~over]
        if act.size == 0:
            break
        Ja = J.take(act)
        # every right-hand side is gathered before its scatter: a synchronous doubling round
        D[act] = D.take(act) + D.take(Ja)
        S[act] = S.take(act) + S.take(Ja)
        for u in U:
            u[act] = u.take(act) + u.take(Ja)
        J[act] = J.take(Ja)
        act = act[~term.take(J.take(act))]
    else:  # pragma: no cover - impossible with strictly decreasing pressure
        raise PathError("paths did not terminate (a cycle in the successor graph)")
    capped |= D >= cap
    J = (J - base).reshape(nr, n)
    sel = (slice(None), start)
    end = np.where(capped.reshape(nr, n)[sel], -1, J[sel])
    cap_s = capped.reshape(nr, n)[sel]
    disp = (np.stack([u.reshape(nr, n)[sel] for u in U], -1) if U
            else x[np.maximum(end, 0)] - x[start][None])
    return {"distance": D.reshape(nr, n)[sel], "end": end, "steps": S.reshape(nr, n)[sel],
            "percolating": ~cap_s & ~in_core[np.maximum(end, 0)], "capped": cap_s, "displacement": disp}


def next_links(net: xr.Dataset, flow: xr.Dataset, radii: np.ndarray, *, rule: str = "default",
               with_step: bool = True, return_radius: bool = False) -> tuple[np.ndarray, ...]:
    """Next pore and step displacement of every pore for every radius: shapes (n_radius, n) (-1:
    stops) and (n_radius, n, 3) [m] (0 where it stops; None without ``with_step``: a walled
    network's steps follow from the pore positions, and the array is large). With
    ``return_radius`` a third array, shape (n_radius, n): the radius [m] of the constriction each
    step crosses (0 where it stops).

    In a periodic network the step goes to the image of the next pore adjacent to the current
    one (it crosses the periodic faces), and the pressure drop includes the jump dp of the flow
    across the face: the image of pore j one cell further along the flow axis has dp less.
    """
    cp = net["constriction_pores"].values
    inner = (cp >= 0).all(1) & (net["constriction_closed"].values == 0)
    i, j = cp[inner, 0], cp[inner, 1]
    R = net["constriction_radius"].values[inner]
    p = flow["pore_pressure"].values
    x = net["pore_position"].values
    n = x.shape[0]
    radii = np.asarray(radii, float)
    dv = x[j] - x[i]
    jump = np.zeros(i.size)
    if net.attrs.get("boundary") == "periodic":
        ext = np.diff(np.asarray(net.attrs["box"]).reshape(3, 2), axis=1)[:, 0]
        sh = net["constriction_shift"].values[inner].astype(np.int64)
        dv = dv + sh * ext
        jump = float(flow.attrs["dp"]) * sh[:, "xyz".index(flow.attrs["axis"])]
    src, dst, dv = np.r_[i, j], np.r_[j, i], np.r_[dv, -dv]
    drop = np.r_[p[i] - p[j] + jump, p[j] - p[i] - jump]
    R2 = np.r_[R, R]
    e = choose_links(n, src, dst, R2, drop, np.linalg.norm(dv, axis=1), radii, rule=rule)
    moves = e >= 0
    k = np.maximum(e, 0)  # the chosen link, or link 0 where it stops (masked by moves)
    succ = np.where(moves, dst[k], -1)
    step = dv[k] * moves[..., None] if with_step else None
    if return_radius:
        return succ, step, np.where(moves, R2[k], 0.0)
    return succ, step


def restricted_mean(distance: np.ndarray, censored: np.ndarray, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """Kaplan-Meier restricted mean of right-censored travel distances, row by row.

    A censored path (it left the core, or reached the travel cap) only says that the distance is
    at least the one recorded. The Kaplan-Meier estimate S(d) of P(D > d) uses that information
    instead of dropping the path, and the restricted mean is integral_0^H S(d) dd = E[min(D, H)]:
    unlike the mean over the uncensored paths it does not depend on where the censoring happens
    (the size of the core box, the cap), provided censoring is independent of the distance.

    Parameters
    ----------
    distance : ndarray of shape (n_row, n_path) [m]
    censored : ndarray of bool, same shape
    horizon : float
        H [m].

    Returns
    -------
    mean : ndarray of shape (n_row,)
        E[min(D, H)] [m].
    survival : ndarray of shape (n_row,)
        S(H) (the fraction estimated to travel beyond H); NaN where no path is still observed at H.
    """
    d = np.asarray(distance, float)
    c = np.asarray(censored, bool)
    nrow, npath = d.shape
    # quicksort: 5x faster than a stable sort; the order within ties does not change the estimate
    # (tied events give the same product; a censored path is never at distance 0, where ties are)
    order = np.argsort(d, axis=1)
    ds = np.take_along_axis(d, order, 1)
    cs = np.take_along_axis(c, order, 1)
    at_risk = npath - np.arange(npath)  # paths with D >= the sorted value (ties: sequential = grouped product)
    S = np.cumprod(np.where(cs, 1.0, 1.0 - 1.0 / at_risk), axis=1)  # S just after each sorted path
    t0 = np.minimum(ds, horizon)
    t1 = np.minimum(np.concatenate([ds[:, 1:], np.full((nrow, 1), np.inf)], axis=1), horizon)
    # integral of S over [0, d_(1)) is d_(1) (S = 1), then S after path k over [d_(k), d_(k+1))
    mean = np.minimum(ds[:, 0], horizon) + (S * (t1 - t0)).sum(1)
    # S(H) is known while some path is still observed at H, or once S has dropped to 0
    observed = (ds[:, -1] >= horizon) | (S[:, -1] == 0)
    k = np.clip((ds <= horizon).sum(1) - 1, 0, npath - 1)
    surv = np.where(observed, np.take_along_axis(S, k[:, None], 1)[:, 0], np.nan)
    surv = np.where(ds[:, 0] > horizon, 1.0, surv)
    return mean, surv


def cutoff_radius(radii: np.ndarray, travel: np.ndarray, *, below: float = 1.0) -> float:
    """The particle radius above which a mean travel distance stays below ``below``: the first
    crossing of ``travel`` (a decreasing curve, e.g. the Kaplan-Meier restricted mean
    E[min(D, H)] / r_mean of :func:`restricted_mean`) through ``below`` on the radius grid,
    linearly interpolated. With ``below`` = 1 r_mean (the default) a particle of that size
    travels on average less than one mean grain radius, about one pore-to-pore step (the links
    between core pores are 0.98 r_mean long on average in the `paper` medium sample): the
    paper's "no transport above" radius (about 0.5 r_mean). The strict ``arrest_radius`` (no
    pore lets the particle move at all) lies far above it in a 10,000-sphere sample, where a few
    wide pores pass any particle of the grid.

    Parameters
    ----------
    radii : ndarray of shape (n_radius,)
        Increasing radii (any unit: the result is in it).
    travel : ndarray of shape (n_radius,)
        Travel distance at each radius, in the unit of ``below``; NaN entries are skipped.
    below : float, keyword-only
        Threshold, > 0.

    Returns
    -------
    float
        The crossing radius; ``radii[0]`` if ``travel`` starts below the threshold; ``inf`` if it
        never drops below it on the grid (the radius is beyond the grid's last one).
    """
    r, t = np.asarray(radii, float), np.asarray(travel, float)
    if r.ndim != 1 or r.shape != t.shape:
        raise ValueError(f"radii {r.shape} and travel {t.shape} must be 1-d arrays of one length")
    if not below > 0:
        raise ValueError(f"below = {below!r} must be > 0")
    ok = np.isfinite(t)
    r, t = r[ok], t[ok]
    if r.size and np.any(np.diff(r) <= 0):
        raise ValueError("radii must be increasing")
    under = np.flatnonzero(t < below)
    if under.size == 0:
        return float("inf")
    k = int(under[0])
    if k == 0:
        return float(r[0])
    # t[k - 1] >= below > t[k]
    return float(r[k - 1] + (t[k - 1] - below) / (t[k - 1] - t[k]) * (r[k] - r[k - 1]))


def paths_dataset(net: xr.Dataset, flow: xr.Dataset, *, radii: np.ndarray | None = None, rule: str = "default",
                  r_max: float = 0.6, dr: float = 0.01, cap_cells: float = 3.0, horizon: float = 20.0) -> xr.Dataset:
    """Paths from every core pore for every radius and their means.

    ``radii`` defaults to 0 .. ``r_max`` r_mean in steps of ``dr`` r_mean.

    In a periodic network (``net.attrs["boundary"] == "periodic"``) every pore is a start, the
    paths cross the periodic faces (pressure jump dp of the flow, positions unwrapped), and
    nothing percolates by touching a wall: a path is stopped and flagged (``percolating`` = 1,
    excluded from the means like a percolating one) once it has travelled ``cap_cells`` cell
    lengths along the flow axis.

    Besides D-bar (the mean over the paths that stop), the Kaplan-Meier restricted mean
    E[min(D, H)] with H = ``horizon`` r_mean counts the censored paths too
    (:func:`restricted_mean`), so that walled and periodic samples, or cores of different sizes,
    can be compared.
    """
    for dim in ("pore", "constriction"):
        if flow.sizes.get(dim) != net.sizes.get(dim):
            raise PathError(f"flow: {flow.sizes.get(dim)} {dim}s, but the network has {net.sizes.get(dim)}: "
                            "not this network's flow")
    rm = float(net.attrs["r_mean"])
    if not (np.isfinite(horizon) and horizon > 0):  # (checked after the walk before: refused at its end)
        raise PathError(f"horizon = {horizon!r} must be finite and > 0 (in r_mean)")
    if radii is None:
        if not (np.isfinite(r_max) and r_max > 0 and np.isfinite(dr) and 0 < dr <= r_max):
            raise PathError(f"r_max = {r_max!r}, dr = {dr!r}: the radius grid needs 0 < dr <= r_max (in r_mean)")
        radii = np.round(np.arange(0, r_max + dr / 2, dr), 10) * rm
    radii = np.asarray(radii, float)
    if (radii < 0).any() or not np.isfinite(radii).all():
        raise PathError("particle radii must be finite and >= 0")
    p = flow["pore_pressure"].values
    x = net["pore_position"].values
    in_core = net["pore_in_core"].values.astype(bool) & np.isfinite(p)
    start = np.flatnonzero(in_core)
    if start.size == 0:
        raise PathError("no core pore with a pressure: nothing to start from")
    periodic = net.attrs.get("boundary") == "periodic"
    if periodic and not cap_cells > 0:
        raise PathError(f"cap_cells = {cap_cells!r} must be > 0")
    succ, step = next_links(net, flow, radii, rule=rule, with_step=periodic)
    cap = np.inf
    if periodic:
        ext = np.diff(np.asarray(net.attrs["box"]).reshape(3, 2), axis=1)[:, 0]
        cap = cap_cells * float(ext["xyz".index(flow.attrs["axis"])])
        w = walk(succ, x, start, in_core, step=step, cap=cap)
        w["percolating"] = w["capped"]
    else:
        w = walk(succ, x, start, in_core)
    disp = np.linalg.norm(w["displacement"], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tort = np.where(w["distance"] > 0, w["distance"] / disp, 1.0)
    stay = ~w["percolating"]
    cnt = stay.sum(1)
    with np.errstate(invalid="ignore"):
        dbar = np.where(cnt > 0, (w["distance"] * stay).sum(1) / np.maximum(cnt, 1), np.nan)
        tbar = np.where(cnt > 0, (tort * stay).sum(1) / np.maximum(cnt, 1), np.nan)
    perc = w["percolating"].mean(1)
    rmean, surv = restricted_mean(w["distance"], w["percolating"], horizon * rm)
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
            "restricted_mean_travel_distance": (("radius",), rmean),
            "restricted_mean_travel_distance_normalized": (("radius",), rmean / rm),
            "travel_beyond_horizon": (("radius",), surv),
            "moving_fraction": (("radius",), moving),
            "arrest_radius": ((), arrest),
        },
        coords={"radius": radii, "radius_normalized": ("radius", radii / rm)},
        attrs={"rule": rule, "r_mean": rm, "n_start": int(start.size), "boundary": "periodic" if periodic else "walls",
               "travel_cap": cap if periodic else "none",
               "percolating_note": ("periodic cell: percolating = the path reached the travel cap (cap_cells = "
                                    f"{cap_cells:g} cell lengths along the flow axis) and was stopped there")
               if periodic else "percolating = the path left the core box",
               "means": "over non-percolating paths (NaN where every path percolates: see percolating_fraction)",
               "arrest_radius_note": "inf if particles still move at the largest radius of the grid",
               "horizon": horizon * rm,
               "restricted_mean_note": "Kaplan-Meier E[min(D, H)], H = horizon; percolating (or capped) paths are "
                                       "right-censored at their recorded distance"},
    )
    return ds
