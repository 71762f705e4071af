"""Steady pore-network flow (paper section 4.3.1, design.md section 5).

sum_j g_ij (p_i - p_j) = 0 at every interior pore, Dirichlet pressures on the pores touching the
inlet and outlet faces (the hull facets facing -axis / +axis), no flow through the other faces.
Conductance models are pure functions; lengths are floored and conductances optionally clamped,
and the output says by how many.

Between walls, the tetrahedra whose power centre lies beyond a wall are left out of the flow
(:func:`beyond_walls`): they span the gaps between the outermost spheres along the walls, where
the triangulation of the centres alone has no cell bounded by the wall, and their conduits (power
centres up to 1e5 r_mean away, hydraulic radii of tens of r_mean) carried 95 % of the flux of a
10,000-sphere sample along its side walls, a permeability 16-24x YADE's FlowEngine's on the same
packing. The DEM-PFV conductance takes YADE's hydraulic radius, that of each facet's share of its
two cells (``network.facet_hydraulic_radii``), so every link between two cells without a wall
vertex in YADE has YADE's conductance (to 1e-6), and the permeability is within 4 % of YADE's at
N = 10,000; the rest is the walls, which YADE's cells have as vertices (README, "The flow against
YADE").
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import xarray as xr
from scipy.sparse.csgraph import connected_components

from . import _checks, schema
from .schema import Var

#: the version of the method behind this module's product: raise it with any change that alters
#: the product's values, and the study (mesoscales.study) recomputes the products made before it
METHOD_VERSION = 3  # 2: pores beyond the walls left out (beyond_walls); 3: facet hydraulic radii (YADE's)

schema.register("flow", {
    "pore_pressure": Var(("pore",), "Pa", "pore pressure (NaN for pores of dropped clusters and beyond the walls)"),
    "pore_boundary": Var(("pore",), "1", "boundary condition: 1 inlet, 2 outlet, 0 interior, -1 dropped cluster, -2 power centre beyond the walls, left out (periodic cell: 0, or -1 without a conducting link)"),
    "constriction_conductance": Var(("constriction",), "m3 Pa-1 s-1", "hydraulic conductance of the facet (0 on the hull)"),
    "constriction_flux": Var(("constriction",), "m3 s-1", "volume flux from side 0 to side 1"),
    "constriction_length": Var(("constriction",), "m", "conduit length (distance of the power centres, floored)"),
    "inlet_flux": Var((), "m3 s-1", "total flux entering through the inlet pores (periodic cell: through the periodic face)"),
    "outlet_flux": Var((), "m3 s-1", "total flux leaving through the outlet pores (periodic cell: sum of link flux x link length along the axis / cell length)"),
    "permeability": Var((), "m2", "apparent Darcy permeability k = Q mu L / (A dp)"),
    "max_mass_imbalance": Var((), "1", "largest |net flux| at an interior pore over the total flux"),
})


SOLVERS = ("auto", "cholmod", "superlu", "direct", "cg")


class FlowError(ValueError):
    """The network cannot carry the flow problem."""


def conductance_pfv(fluid_area: np.ndarray, hydraulic_radius: np.ndarray, length: np.ndarray, viscosity: float = 1.0) -> np.ndarray:
    """YADE DEM-PFV facet conductance g = A_f R_h^2 / (8 mu L) [m3 / (Pa s)]."""
    return fluid_area * hydraulic_radius**2 / (8 * viscosity * length)


def conductance_poiseuille(radius: np.ndarray, length: np.ndarray, viscosity: float = 1.0) -> np.ndarray:
    """Hagen-Poiseuille conductance pi R_c^4 / (8 mu L) [m3 / (Pa s)]."""
    return np.pi * radius**4 / (8 * viscosity * length)


def beyond_walls(net: xr.Dataset) -> np.ndarray:
    """Pores of a walled network whose power centre lies beyond a wall (1e-9 of the box edge
    allowed), shape (n_pore,) bool; none in a periodic cell. Such a tetrahedron joins outermost
    spheres across a gap along a wall; its orthosphere is cut by the wall, so it is no pore of the
    sample (YADE's FlowEngine has cells with a wall vertex there)."""
    pc = net["pore_position"].values
    if net.attrs.get("boundary") == "periodic":
        return np.zeros(pc.shape[0], bool)
    box = np.asarray(net.attrs["box"]).reshape(3, 2)
    eps = 1e-9 * (box[:, 1] - box[:, 0])
    with np.errstate(invalid="ignore"):
        return ((pc < box[:, 0] - eps) | (pc > box[:, 1] + eps)).any(1)


def boundary_pores(net: xr.Dataset, positions: np.ndarray, radii: np.ndarray, axis: int, *,
                   tol: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Pores touching the inlet (-axis) and outlet (+axis) walls: tetrahedra with a vertex sphere
    whose surface is within ``tol`` r_mean of that wall (YADE: cells with the wall's fictitious
    sphere as a vertex)."""
    box = np.asarray(net.attrs["box"]).reshape(3, 2)
    rm = float(net.attrs["r_mean"])
    near_lo = positions[:, axis] - radii <= box[axis, 0] + tol * rm
    near_hi = positions[:, axis] + radii >= box[axis, 1] - tol * rm
    tv = net["pore_vertices"].values
    inlet = np.flatnonzero(near_lo[tv].any(1))
    outlet = np.flatnonzero(near_hi[tv].any(1))
    return inlet, outlet


def solve_network(n: int, i: np.ndarray, j: np.ndarray, g: np.ndarray, fixed: np.ndarray, values: np.ndarray, *,
                  rtol: float = 1e-12, method: str = "cholmod", rhs: np.ndarray | None = None) -> tuple[np.ndarray, str]:
    """Pressures of a conductance network with Dirichlet pores ``fixed`` at ``values``.

    Every cluster must hold at least one fixed pore (checked by the caller); the interior system
    is then symmetric positive definite.

    Parameters
    ----------
    rhs : ndarray of shape (n,), optional
        Net volume sources [m3/s] at the pores (the pressure jumps of a periodic network).
    method : {"cholmod", "superlu", "cg"}
        ``cholmod``: sparse Cholesky (CHOLMOD through cholespy, fill-reducing ordering), falling
        back to SuperLU if the factorisation finds the matrix not positive definite (round-off
        with extreme conductance contrasts). ``superlu``: scipy's LU. ``cg``:
        Jacobi-preconditioned CG to ``rtol``, with SuperLU as fallback if it does not converge.

    Returns
    -------
    p : ndarray of shape (n,)
        Pressures (NaN on pores without any conducting link).
    used : str
        The solver that produced ``p``.
    """
    if method not in ("cholmod", "superlu", "cg"):
        raise FlowError(f"method = {method!r} must be 'cholmod', 'superlu' or 'cg'")
    p = np.full(n, np.nan)
    p[fixed] = values
    diag = np.bincount(i, g, n) + np.bincount(j, g, n)
    free = diag > 0  # pores without a conducting link stay NaN (the caller drops their clusters)
    free[fixed] = False
    idx = np.full(n, -1, np.int64)
    idx[free] = np.arange(free.sum())
    nf = int(free.sum())
    if nf == 0:
        return p, "none (no free pore)"
    ff = free[i] & free[j]
    A = sp.coo_matrix((np.r_[-g[ff], -g[ff], diag[free]],
                       (np.r_[idx[i[ff]], idx[j[ff]], np.arange(nf)], np.r_[idx[j[ff]], idx[i[ff]], np.arange(nf)])),
                      shape=(nf, nf)).tocsr()
    b = np.zeros(nf)
    fi = free[i] & ~free[j]
    np.add.at(b, idx[i[fi]], g[fi] * p[j[fi]])
    fj = free[j] & ~free[i]
    np.add.at(b, idx[j[fj]], g[fj] * p[i[fj]])
    if rhs is not None:
        b += np.asarray(rhs, float)[free]
    if method == "cholmod":
        try:
            p[free] = _cholmod_solve(A, b)
            return p, "cholmod (cholespy)"
        except ValueError:  # not positive definite in floating point
            p[free] = spla.spsolve(A.tocsc(), b)
            return p, "superlu (after cholmod failed)"
    if method == "superlu":
        p[free] = spla.spsolve(A.tocsc(), b)
        return p, "superlu"
    M = sp.diags(1.0 / A.diagonal())
    x0 = np.full(nf, float(np.mean(values)))
    x, info = spla.cg(A, b, x0=x0, rtol=rtol, atol=0.0, M=M, maxiter=20 * nf)  # rtol: scipy >= 1.12
    used = "cg-jacobi"
    if info != 0 or np.linalg.norm(A @ x - b) > 1e3 * rtol * max(np.linalg.norm(b), 1e-300):
        x = spla.spsolve(A.tocsc(), b)
        used = "superlu (after cg)"
    p[free] = x
    return p, used


def _cholmod_solve(A: sp.csr_matrix, b: np.ndarray) -> np.ndarray:
    """x = A^-1 b for a symmetric positive definite CSR matrix (CHOLMOD's supernodal Cholesky)."""
    from cholespy import CholeskySolverD, MatrixType

    if A.shape[0] == 1:
        return b / A.diagonal()
    A = A.tocsr()
    solver = CholeskySolverD(A.shape[0], A.indptr.astype(np.int32), A.indices.astype(np.int32),
                             np.ascontiguousarray(A.data, dtype=np.float64), MatrixType.CSR)
    x = np.zeros_like(b)
    solver.solve(np.ascontiguousarray(b, dtype=np.float64), x)
    return x


def solve_periodic(n: int, i: np.ndarray, j: np.ndarray, g: np.ndarray, jump: np.ndarray, *, method: str = "cholmod",
                   x: np.ndarray | None = None, slope: float = 0.0) -> tuple[np.ndarray, np.ndarray, str]:
    """Pressures of a periodic conductance network with pressure jumps across the periodic faces.

    A link (i, j) joins pore i to the image of pore j whose pressure is p_j - ``jump``; the flux
    from i to j is q = g (p_i - p_j + jump) and every pore conserves mass:
    sum_j g_ij (p_i - p_j + jump_ij) = 0. The system is singular (p + const solves it too), so one
    pore per connected cluster is fixed; with ``x`` and ``slope`` its pressure is
    -slope * x (the mean field), else 0.

    Parameters
    ----------
    i, j : ndarray of shape (n_link,)
    g : ndarray of shape (n_link,)
        Conductances [m3 / (Pa s)] (links with g = 0 carry nothing).
    jump : ndarray of shape (n_link,)
        Pressure jump [Pa] of each link: dp * (cell shift of j's image along the flow axis).

    Returns
    -------
    p : ndarray of shape (n,)
        Pressures (NaN on pores without any conducting link).
    q : ndarray of shape (n_link,)
        Fluxes from i to j [m3/s].
    used : str
        The solver.
    """
    con = g > 0
    graph = sp.coo_matrix((np.ones(con.sum()), (i[con], j[con])), shape=(n, n))
    _, lab = connected_components(graph, directed=False)
    linked = (np.bincount(i[con], minlength=n) + np.bincount(j[con], minlength=n)) > 0
    first = np.full(lab.max() + 1, n)
    np.minimum.at(first, lab[linked], np.flatnonzero(linked))
    gauge = first[first < n]
    vals = np.zeros(gauge.size) if x is None else -slope * np.asarray(x, float)[gauge]
    rhs = np.bincount(i, -g * jump, n) + np.bincount(j, g * jump, n)
    p, used = solve_network(n, i[con], j[con], g[con], gauge, vals, method=method, rhs=rhs)
    p[~linked] = np.nan
    q = np.zeros(i.size)
    q[con] = g[con] * (p[i[con]] - p[j[con]] + jump[con])
    return p, q, used


def _imbalance(p, i, j, g, n, interior) -> float:
    """Largest |net flux| at an interior pore over the flux scale sum |q| / n_interior."""
    q = g * (p[i] - p[j])
    net = np.bincount(i, q, n) - np.bincount(j, q, n)
    scale = np.abs(q).sum() / max(int(interior.sum()), 1)
    return float(np.abs(net[interior]).max() / max(scale, 1e-300)) if interior.any() else 0.0


def flow_dataset(net: xr.Dataset, positions: np.ndarray, radii: np.ndarray, *, axis: str = "x", dp: float = 10.0,
                 conductance: str = "pfv", viscosity: float = 1e-3, min_length: float = 0.05,
                 clamp: tuple[float, float] | None = None, boundary_tol: float = 0.1, solver: str = "auto",
                 hydraulic_radius: str = "facet") -> xr.Dataset:
    """Solve the flow on a network built by :func:`mesoscales.network.build_network`.

    Parameters
    ----------
    positions, radii : ndarray of shape (n_particle, 3), (n_particle,)
        The packing (to find the pores touching the inlet and outlet walls).
    axis : {"x", "y", "z"}
        Mean flow direction; pressure ``dp`` [Pa] on the inlet pores, 0 on the outlet ones.
    conductance : {"pfv", "poiseuille"}
        ``pfv``: YADE's DEM-PFV g = A_f R_h^2 / (8 mu L) (:func:`conductance_pfv`);
        ``poiseuille``: pi R_c^4 / (8 mu L) on the constriction radius.
    hydraulic_radius : {"facet", "cells"}
        R_h of ``pfv``. ``facet`` (YADE's): 2 V / S of the facet's share of the two cells, the
        double pyramid of the facet and the two power centres (the network's
        ``constriction_hydraulic_radius``; the conductances equal YADE's FlowEngine's to 1e-6,
        tests/test_yade_reference.py). ``cells``: 2 (V_1 + V_2) / (S_1 + S_2) of the two whole
        tetrahedra (flow method 2 and before; per facet 0.33-1.57x YADE's, 10-90 %).
    viscosity : float
        mu [Pa s] (the paths depend only on the field's shape).
    min_length : float
        Conduit lengths are floored at ``min_length * r_mean`` (power centres of neighbouring
        pores can nearly coincide; 0 for none, as YADE). A floored conduit's ``facet`` hydraulic
        radius is that of the two whole cells (``cells``): its share of the cells is a sliver.
    clamp : (lo, hi), optional
        Clamp conductances to [lo, hi] x their median.
    boundary_tol : float
        A pore touches a wall when one of its spheres is within ``boundary_tol`` r_mean of it.
    solver : {"auto", "cholmod", "superlu", "direct", "cg"}
        ``cholmod`` (``auto``): sparse Cholesky (CHOLMOD via cholespy), SuperLU if it finds the
        matrix not positive definite. ``superlu`` (alias ``direct``): scipy's LU, 5-7x slower at
        paper scale. ``cg``: Jacobi-preconditioned CG, redone with SuperLU when the largest
        interior mass imbalance exceeds 1e-10 of the mean link flux: on DEM networks the
        conductances span ~8 decades (flat tetrahedra along the walls) and CG often misses that.
    """
    if axis not in ("x", "y", "z"):
        raise FlowError(f"axis = {axis!r} must be x, y or z")
    if not np.isfinite(dp) or dp <= 0:
        raise FlowError(f"dp = {dp!r} must be a positive pressure difference [Pa]")
    if solver not in SOLVERS:
        raise FlowError(f"solver = {solver!r} must be one of {', '.join(map(repr, SOLVERS))}")
    if conductance not in ("pfv", "poiseuille"):
        raise FlowError(f"conductance = {conductance!r} must be 'pfv' or 'poiseuille'")
    if hydraulic_radius not in ("facet", "cells"):
        raise FlowError(f"hydraulic_radius = {hydraulic_radius!r} must be 'facet' or 'cells'")
    if not (np.isfinite(viscosity) and viscosity > 0):
        raise FlowError(f"viscosity = {viscosity!r} must be > 0 [Pa s]")
    for name, v in (("min_length", min_length), ("boundary_tol", boundary_tol)):
        if not (np.isfinite(v) and v >= 0):
            raise FlowError(f"{name} = {v!r} must be >= 0 (in r_mean)")
    if clamp is not None and not (len(clamp) == 2 and np.isfinite(clamp).all() and 0 < clamp[0] <= clamp[1]):
        raise FlowError(f"clamp = {tuple(clamp)!r} must be (lo, hi) with 0 < lo <= hi, factors of the median conductance")
    positions, radii = _checks.packing(positions, radii)
    if "particle_radius" in net and radii.shape != net["particle_radius"].shape:
        raise FlowError(f"positions, radii: {radii.size} particles, but the network was built on "
                        f"{net.sizes['particle']}: give its packing (net['particle_position'], net['particle_radius'])")
    a = "xyz".index(axis)
    n = net.sizes["pore"]
    periodic = net.attrs.get("boundary") == "periodic"
    box = np.asarray(net.attrs["box"]).reshape(3, 2)
    ext = box[:, 1] - box[:, 0]
    cp = net["constriction_pores"].values
    inner = (cp >= 0).all(1)
    i, j = cp[inner, 0], cp[inner, 1]
    xc = net["pore_position"].values
    rm = float(net.attrs["r_mean"])
    d = xc[j] - xc[i]
    if periodic:  # to the image of j adjacent to i
        shift = net["constriction_shift"].values[inner].astype(np.int64)
        d = d + shift * ext
    L = np.linalg.norm(d, axis=1)
    floored = L < min_length * rm
    n_floored = int(floored.sum())
    L = np.maximum(L, min_length * rm)
    if conductance == "pfv":
        vv = net["pore_void_volume"].values
        ss = net["pore_solid_surface"].values
        rh = 2 * (vv[i] + vv[j]) / np.maximum(ss[i] + ss[j], 1e-300)  # of the two whole cells
        if hydraulic_radius == "facet":
            if "constriction_hydraulic_radius" not in net:
                raise FlowError("the network has no constriction_hydraulic_radius (built before mesoscales' network "
                                "method 2): build it again, or give hydraulic_radius='cells'")
            # where the power centres (nearly) coincide, the facet's share is a sliver whose R_h
            # is lost to round-off (in a lattice's cube, 0 or noise), and the two cells are one
            # pore: there the floored length goes with the whole cells' R_h
            rh = np.where(floored, rh, net["constriction_hydraulic_radius"].values[inner])
        g = conductance_pfv(net["constriction_fluid_area"].values[inner], rh, L, viscosity)
    else:
        g = conductance_poiseuille(net["constriction_radius"].values[inner], L, viscosity)
    hr_rule = hydraulic_radius if conductance == "pfv" else "none"
    beyond = beyond_walls(net)
    excluded = beyond[i] | beyond[j]
    g = np.where(excluded, 0.0, g)  # (the NaN conductance of a flat tetrahedron beyond them as well)
    if not np.isfinite(g).all():
        flat = int(net["pore_degenerate"].sum()) if "pore_degenerate" in net else 0
        raise FlowError(f"{int((~np.isfinite(g)).sum())} non-finite conductances"
                        + (f": the links of the network's {flat} flat (degenerate) tetrahedra, which have no power centre"
                           if flat else " (degenerate facets)"))
    n_clamped = 0
    if clamp is not None:
        med = float(np.median(g[g > 0]))
        lo, hi = clamp[0] * med, clamp[1] * med
        n_clamped = int((((g < lo) | (g > hi)) & ~excluded).sum())
        g = np.where(excluded, 0.0, np.clip(g, lo, hi))
    method = {"auto": "cholmod", "direct": "superlu"}.get(solver, solver)
    if periodic:
        return _periodic_flow(net, i, j, g, L, d, shift, inner, a, dp, method, attrs={
            "axis": axis, "dp": dp, "conductance": conductance, "hydraulic_radius": hr_rule, "viscosity": viscosity, "length_floor": min_length * rm,
            "n_length_floored": n_floored, "n_clamped": n_clamped,
            "clamp": "none" if clamp is None else f"[{clamp[0]:g}, {clamp[1]:g}] x median"})
    inlet, outlet = boundary_pores(net, positions, radii, a, tol=boundary_tol)
    inlet, outlet = inlet[~beyond[inlet]], outlet[~beyond[outlet]]
    both = np.intersect1d(inlet, outlet)
    if inlet.size == 0 or outlet.size == 0:
        raise FlowError(f"no inlet or outlet pores found along {axis} ({inlet.size} inlet, {outlet.size} outlet)")
    inlet = np.setdiff1d(inlet, both)
    outlet = np.setdiff1d(outlet, both)
    pos = g > 0
    graph = sp.coo_matrix((np.ones(pos.sum()), (i[pos], j[pos])), shape=(n, n))
    ncomp, lab = connected_components(graph, directed=False)
    has_in = np.zeros(ncomp, bool)
    has_in[lab[inlet]] = True
    has_out = np.zeros(ncomp, bool)
    has_out[lab[outlet]] = True
    keep_comp = has_in | has_out
    dropped = ~keep_comp[lab]
    lost = np.zeros(ncomp, bool)  # the clusters dropped, pores beyond the walls aside
    lost[lab[dropped & ~beyond]] = True
    if not (has_in & has_out).any():
        raise FlowError(f"no cluster of the network connects the inlet to the outlet along {axis}")
    bc = np.zeros(n, np.int64)
    bc[inlet] = 1
    bc[outlet] = 2
    bc[dropped] = -1
    bc[beyond] = -2
    keep_e = ~dropped[i] & ~dropped[j]
    fixed = np.r_[inlet, outlet]
    vals = np.r_[np.full(inlet.size, dp), np.zeros(outlet.size)]
    ek = (i[keep_e], j[keep_e], g[keep_e])
    p, used = solve_network(n, *ek, fixed, vals, method=method)
    if used == "cg-jacobi" and _imbalance(p, *ek, n, (bc == 0) & ~dropped) > 1e-10:
        p, _ = solve_network(n, *ek, fixed, vals, method="superlu")  # conductance contrasts defeat CG
        used = "superlu (after cg)"
    p[dropped] = np.nan
    q = np.zeros(cp.shape[0])
    qi = g * (p[i] - p[j])
    qi[~keep_e] = 0.0
    q[inner] = qi
    gg = np.zeros(cp.shape[0])
    gg[inner] = g
    ll = np.zeros(cp.shape[0])
    ll[inner] = L
    net_flux = np.bincount(i, qi, n) - np.bincount(j, qi, n)
    interior = (bc == 0)
    q_in = float(net_flux[inlet].sum())
    q_out = float(-net_flux[outlet].sum())
    imb = float(np.abs(net_flux[interior]).max() / max(abs(q_in), 1e-300)) if interior.any() else 0.0
    area = float(np.prod(np.delete(ext, a)))
    k = q_in * viscosity * ext[a] / (area * dp)
    ds = xr.Dataset(
        {
            "pore_pressure": (("pore",), p),
            "pore_boundary": (("pore",), bc),
            "constriction_conductance": (("constriction",), gg),
            "constriction_flux": (("constriction",), q),
            "constriction_length": (("constriction",), ll),
            "inlet_flux": ((), q_in),
            "outlet_flux": ((), q_out),
            "permeability": ((), k),
            "max_mass_imbalance": ((), imb),
        },
        attrs={"axis": axis, "dp": dp, "conductance": conductance, "hydraulic_radius": hr_rule, "viscosity": viscosity,
               "length_floor": min_length * rm, "n_length_floored": n_floored,
               "clamp": "none" if clamp is None else f"[{clamp[0]:g}, {clamp[1]:g}] x median", "n_clamped": n_clamped,
               "n_dropped_clusters": int(lost.sum()), "n_dropped_pores": int((dropped & ~beyond).sum()),
               "n_beyond_walls": int(beyond.sum()),
               "n_inlet": int(inlet.size), "n_outlet": int(outlet.size), "solver": used,
               "boundary_rule": f"inlet/outlet: pores with a sphere within {boundary_tol:g} r_mean of the wall"},
    )
    return ds


def _periodic_flow(net: xr.Dataset, i, j, g, L, d, shift, inner, a: int, dp: float, method: str, *,
                   attrs: dict) -> xr.Dataset:
    """The flow of a periodic network under a pressure drop ``dp`` per cell length along axis
    ``a``: a jump of dp across the periodic face (see :func:`solve_periodic`)."""
    n = net.sizes["pore"]
    box = np.asarray(net.attrs["box"]).reshape(3, 2)
    ext = box[:, 1] - box[:, 0]
    xc = net["pore_position"].values
    jump = dp * shift[:, a]
    x_rel = xc[:, a] - box[a, 1]  # gauge: p = dp at the lower face, 0 at the upper one (as the walled inlet/outlet)
    p, qi, used = solve_periodic(n, i, j, g, jump, method=method, x=x_rel, slope=dp / ext[a])
    net_flux = np.bincount(i, qi, n) - np.bincount(j, qi, n)
    linked = np.isfinite(p)
    scale = np.abs(qi).sum() / max(int(linked.sum()), 1)
    if used == "cg-jacobi" and np.abs(net_flux[linked]).max() > 1e-10 * scale:  # as in the walled case
        p, qi, _ = solve_periodic(n, i, j, g, jump, method="superlu", x=x_rel, slope=dp / ext[a])
        net_flux = np.bincount(i, qi, n) - np.bincount(j, qi, n)
        used = "superlu (after cg)"
    if not linked.any():
        raise FlowError("no conducting link in the periodic network")
    # through the periodic face: links whose second pore is the next cell's image cross it once
    q_face = float((qi * shift[:, a]).sum())
    if not q_face > 0:
        raise FlowError(f"no cluster of the periodic network percolates along {'xyz'[a]} (flux {q_face:.3g} m3/s)")
    # the same from the cell average of the link fluxes, Q = sum q d_a / L_a (a check of conservation)
    q_mean = float((qi * d[:, a]).sum() / ext[a])
    imb = float(np.abs(net_flux[linked]).max() / q_face)
    area = float(np.prod(np.delete(ext, a)))
    k = q_face * attrs["viscosity"] * ext[a] / (area * dp)
    bc = np.where(linked, 0, -1).astype(np.int64)
    m = net.sizes["constriction"]
    full = {}
    for name, v in (("q", qi), ("g", g), ("L", L)):
        full[name] = np.zeros(m)
        full[name][inner] = v
    return xr.Dataset(
        {
            "pore_pressure": (("pore",), p),
            "pore_boundary": (("pore",), bc),
            "constriction_conductance": (("constriction",), full["g"]),
            "constriction_flux": (("constriction",), full["q"]),
            "constriction_length": (("constriction",), full["L"]),
            "inlet_flux": ((), q_face),
            "outlet_flux": ((), q_mean),
            "permeability": ((), k),
            "max_mass_imbalance": ((), imb),
        },
        attrs={**attrs, "boundary": "periodic", "solver": used, "n_dropped_pores": int((~linked).sum()),
               "boundary_rule": f"periodic: pressure jump dp = {dp:g} Pa across the {'xyz'[a]} face (mean gradient dp / L); "
                                "pore_pressure is the total pressure at the pore's position in the cell, an image one "
                                "cell further along the axis has dp less; inlet_flux = flux through the periodic face, "
                                "outlet_flux = sum of link flux x link length along the axis / cell length (equal "
                                "when mass is conserved)"},
    )
