"""Flow and travel paths on networks with exact answers, and on a real pore network (mass balance)."""
import numpy as np
import pytest

from mesoscales.flow import FlowError, conductance_pfv, conductance_poiseuille, flow_dataset, solve_network
from mesoscales.network import build_network
from mesoscales.paths import PathError, paths_dataset, successors, walk


def test_chain_pressure_linear_in_resistance():
    """1-D chain of pores 0-1-2-3-4 with conductances g: p drops by q/g_k across each link."""
    g = np.array([1.0, 2.0, 0.5, 4.0])
    p, _ = solve_network(5, np.arange(4), np.arange(1, 5), g, np.array([0, 4]), np.array([10.0, 0.0]))
    q = 10.0 / (1 / g).sum()
    assert np.diff(p) == pytest.approx(-q / g, rel=1e-10)


def test_cubic_lattice_linear_pressure_and_flux():
    """m^3 lattice of equal conductances, inlet plane x = 0 at 10 Pa, outlet x = m-1 at 0: p linear
    in x, total flux = g m^2 dp / (m - 1)."""
    m, gval = 6, 3.0
    idx = np.arange(m**3).reshape(m, m, m)
    i, j = [], []
    for ax in range(3):
        i.append(np.take(idx, range(m - 1), axis=ax).ravel())
        j.append(np.take(idx, range(1, m), axis=ax).ravel())
    i, j = np.concatenate(i), np.concatenate(j)
    inlet, outlet = idx[0].ravel(), idx[-1].ravel()
    p, _ = solve_network(m**3, i, j, np.full(i.size, gval), np.r_[inlet, outlet], np.r_[np.full(m * m, 10.0), np.zeros(m * m)])
    x = np.indices((m, m, m))[0].ravel()
    assert p == pytest.approx(10.0 * (1 - x / (m - 1)), abs=1e-9)
    flux_in = gval * (p[idx[0]] - p[idx[1]]).sum()
    assert flux_in == pytest.approx(gval * m * m * 10.0 / (m - 1))


def _two_channels():
    """Pores: 0 (start) -> 1 -> 3 (wide channel, R = 0.5) and 0 -> 2 -> 3 (narrow, R = 0.2);
    p0 = 10, p1 = p2 = 5, p3 = 0; positions make |grad p| equal in both channels."""
    x = np.array([[0, 0, 0], [1, 1, 0], [1, -1, 0], [2, 0, 0.0]])
    i = np.array([0, 0, 1, 2])
    j = np.array([1, 2, 3, 3])
    R = np.array([0.5, 0.2, 0.5, 0.2])
    p = np.array([10.0, 5.0, 5.0, 0.0])
    return x, i, j, R, p


def test_two_parallel_channels_particle_takes_the_wider():
    x, i, j, R, p = _two_channels()
    radii = np.array([0.0, 0.3, 0.6])
    s = successors(4, i, j, R, p, x, radii)
    assert s[0, 0] == 1 and s[1, 0] == 1  # wider channel (larger |grad p| R^2), also for r above the narrow one
    assert s[2, 0] == -1  # too big for both: stops
    w = walk(s, x, np.array([0]), np.ones(4, bool))
    assert w["distance"][0, 0] == pytest.approx(2 * np.sqrt(2))
    assert w["end"][0, 0] == 3 and w["steps"][0, 0] == 2


def test_strict_rule_stops_at_a_too_narrow_best_throat():
    x, i, j, R, p = _two_channels()
    R = np.array([0.5, 0.2, 0.5, 0.2])
    s = successors(4, i, j, R, p, x, np.array([0.55]), rule="strict")
    assert s[0, 0] == -1
    s = successors(4, i, j, R, p, x, np.array([0.3]), rule="strict")
    assert s[0, 0] == 1
    with pytest.raises(PathError):
        successors(4, i, j, R, p, x, np.array([0.3]), rule="sideways")


def test_dead_end_and_percolation():
    """Pore 0 -> 1 dead end: T = 1 for a particle that cannot move; a path into a non-core pore percolates."""
    x = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]])
    s = successors(3, np.array([0, 1]), np.array([1, 2]), np.array([0.5, 0.1]), np.array([3.0, 2.0, 1.0]), x,
                   np.array([0.0, 0.2]))
    in_core = np.array([True, True, False])
    w = walk(s, x, np.array([0, 1]), in_core)
    assert w["percolating"][0].tolist() == [True, True]  # r = 0 reaches pore 2 (outside the core)
    assert w["percolating"][1].tolist() == [False, False]
    assert w["steps"][1].tolist() == [1, 0] and w["distance"][1, 1] == 0


def test_conductance_models():
    assert conductance_poiseuille(np.array([2.0]), np.array([1.0]), 1.0)[0] == pytest.approx(np.pi * 16 / 8)
    assert conductance_pfv(np.array([3.0]), np.array([2.0]), np.array([0.5]), 2.0)[0] == pytest.approx(3 * 4 / 8)


@pytest.fixture(scope="module")
def real_network():
    """A jittered cubic arrangement of polydisperse spheres (12^3, radii 0.3-0.95 of the half
    spacing): an irregular network with flat faces, so that the inlet/outlet layers are clean."""
    rng = np.random.default_rng(0)
    m = 12
    g = np.arange(m) * 2.0
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + rng.uniform(-0.25, 0.25, (m**3, 3))
    r = rng.uniform(0.3, 0.95, m**3)
    box = np.stack([(pos - r[:, None]).min(0), (pos + r[:, None]).max(0)], 1)
    return pos, r, build_network(pos, r, box=box)


@pytest.mark.parametrize("model", ["pfv", "poiseuille"])
def test_flow_on_a_real_network_conserves_mass(real_network, model):
    pos, r, net = real_network
    fl = flow_dataset(net, pos, r, conductance=model, boundary_tol=0.5)
    # R^4 conductances span ~1e20 (near-closed throats): the direct solve then balances to ~1e-6
    # of the total flux; clamping to 1e+-6 x the median restores 1e-10
    clamped = flow_dataset(net, pos, r, conductance=model, boundary_tol=0.5, clamp=(1e-6, 1e6))
    assert float(fl["max_mass_imbalance"]) < (1e-8 if model == "pfv" else 1e-5)
    assert float(clamped["max_mass_imbalance"]) < 1e-9
    assert float(clamped["permeability"]) == pytest.approx(float(fl["permeability"]), rel=1e-3)
    assert float(fl["inlet_flux"]) == pytest.approx(float(fl["outlet_flux"]), rel=1e-8 if model == "pfv" else 1e-5)
    assert float(clamped["inlet_flux"]) == pytest.approx(float(clamped["outlet_flux"]), rel=1e-8)
    assert float(fl["permeability"]) > 0
    pp = fl["pore_pressure"].values
    ok = np.isfinite(pp)
    assert (pp[ok] >= -1e-9).all() and (pp[ok] <= 10 + 1e-9).all()  # maximum principle
    # the mean pressure falls along x
    x = net["pore_position"].values[ok & (net["pore_in_core"].values == 1), 0]
    assert np.corrcoef(x, pp[ok & (net["pore_in_core"].values == 1)])[0, 1] < -0.9


def test_paths_on_a_real_network(real_network):
    pos, r, net = real_network
    fl = flow_dataset(net, pos, r, boundary_tol=0.5)
    pa = paths_dataset(net, fl)
    assert pa.sizes["radius"] == 61
    P = pa["percolating_fraction"].values
    assert P[0] >= P[-1]  # small particles percolate at least as often
    assert (pa["moving_fraction"].values[:-1] >= pa["moving_fraction"].values[1:] - 1e-12).all()
    T = pa["mean_tortuosity"].values
    assert np.nanmin(T) >= 1.0 - 1e-12
    for kw in ({"r_max": -1.0}, {"dr": 0.0}, {"dr": 1.0}):  # dr = 0 divided by zero; r_max < 0 gave no radii
        with pytest.raises(PathError, match="the radius grid needs 0 < dr <= r_max"):
            paths_dataset(net, fl, **kw)
    for kw, words in [({"horizon": 0.0}, "horizon = 0.0 must be finite and > 0"),
                      ({"horizon": np.inf}, "horizon = inf must be finite and > 0"),
                      ({"radii": np.array([0.0, -0.1])}, "particle radii must be finite and >= 0"),
                      ({"radii": np.array([np.nan])}, "particle radii must be finite and >= 0")]:
        with pytest.raises(PathError, match=words):
            paths_dataset(net, fl, **kw)
    # a flow whose core pores have no pressure (every one outside the conducting clusters): no start
    dry = fl.assign(pore_pressure=fl["pore_pressure"].where(~net["pore_in_core"].astype(bool)))
    with pytest.raises(PathError, match="no core pore with a pressure: nothing to start from"):
        paths_dataset(net, dry)


@pytest.mark.parametrize("model", ["pfv", "poiseuille"])
def test_solvers_agree(real_network, model):
    """CHOLMOD (the default), SuperLU and CG (with its SuperLU fallback) give the same field: the
    pressures to 1e-8 of dp with the PFV conductances; Poiseuille's R^4 spans ~1e20, where two
    direct solvers agree only to ~1e-6 of dp (round-off on the near-closed throats)."""
    pos, r, net = real_network
    runs = {s: flow_dataset(net, pos, r, boundary_tol=0.5, solver=s, conductance=model)
            for s in ("auto", "superlu", "cg")}
    assert runs["auto"].attrs["solver"].startswith(("cholmod", "superlu (after cholmod"))
    assert runs["superlu"].attrs["solver"] == "superlu"
    assert runs["cg"].attrs["solver"] in ("cg-jacobi", "superlu (after cg)")
    ref = runs["superlu"]["pore_pressure"].values
    ok = np.isfinite(ref)
    tol = 1e-8 if model == "pfv" else 1e-6
    for s in ("auto", "cg"):
        assert np.isfinite(runs[s]["pore_pressure"].values) .sum() == ok.sum()
        assert np.abs(runs[s]["pore_pressure"].values[ok] - ref[ok]).max() < tol * 10


def test_cholmod_falls_back_when_not_positive_definite(monkeypatch):
    """A factorisation that reports 'not positive definite' is redone by SuperLU, and says so."""
    import mesoscales.flow as F

    def refuse(A, b):
        raise ValueError("Matrix is not positive definite!")

    monkeypatch.setattr(F, "_cholmod_solve", refuse)
    g = np.array([1.0, 2.0, 0.5, 4.0])
    p, used = F.solve_network(5, np.arange(4), np.arange(1, 5), g, np.array([0, 4]), np.array([10.0, 0.0]))
    assert used == "superlu (after cholmod failed)"
    assert np.diff(p) == pytest.approx(-(10.0 / (1 / g).sum()) / g, rel=1e-10)


@pytest.mark.parametrize("model,clamp", [("pfv", None), ("poiseuille", (1e-6, 1e6))])
def test_pressures_match_openpnm(real_network, model, clamp):
    """Cross-check of the assembly and the solve against code we did not write: OpenPNM's
    StokesFlow on the same pores, throats, conductances and Dirichlet pores gives the same
    pressures to 1e-8 of dp and the same inlet flux to 1e-8. (Unclamped Poiseuille conductances
    span ~1e20, where any two direct solvers differ by ~1e-7 of dp, hence the clamp there.)"""
    import openpnm as op

    pos, r, net = real_network
    fl = flow_dataset(net, pos, r, boundary_tol=0.5, conductance=model, clamp=clamp)
    bc = fl["pore_boundary"].values
    keep = bc >= 0
    new = np.cumsum(keep) - 1
    cp = net["constriction_pores"].values
    inner = (cp >= 0).all(1)
    inner[inner] = keep[cp[inner]].all(1)
    pn = op.network.Network(coords=net["pore_position"].values[keep], conns=new[cp[inner]])
    water = op.phase.Phase(network=pn)
    water["throat.hydraulic_conductance"] = fl["constriction_conductance"].values[inner]
    sf = op.algorithms.StokesFlow(network=pn, phase=water)
    inlet, outlet = np.flatnonzero(bc[keep] == 1), np.flatnonzero(bc[keep] == 2)
    sf.set_value_BC(pores=inlet, values=float(fl.attrs["dp"]))
    sf.set_value_BC(pores=outlet, values=0.0)
    sf.run()
    ours = fl["pore_pressure"].values[keep]
    assert np.abs(sf["pore.pressure"] - ours).max() < 1e-8 * float(fl.attrs["dp"])
    assert float(sf.rate(pores=inlet)[0]) == pytest.approx(float(fl["inlet_flux"]), rel=1e-8)


def test_flow_errors(real_network):
    pos, r, net = real_network
    with pytest.raises(FlowError, match="axis"):
        flow_dataset(net, pos, r, axis="w")
    with pytest.raises(FlowError, match="dp"):
        flow_dataset(net, pos, r, dp=-1)
    with pytest.raises(FlowError, match="conductance"):
        flow_dataset(net, pos, r, conductance="magic")
    with pytest.raises(FlowError, match="solver"):
        flow_dataset(net, pos, r, solver="amg")
    with pytest.raises(FlowError, match="hydraulic_radius = 'mean' must be 'facet' or 'cells'"):
        flow_dataset(net, pos, r, hydraulic_radius="mean")
    # a network file written before the facets' hydraulic radii: named, with the way out
    old = net.drop_vars("constriction_hydraulic_radius")
    with pytest.raises(FlowError, match="no constriction_hydraulic_radius .* build it again, or give hydraulic_radius='cells'"):
        flow_dataset(old, pos, r)
    assert float(flow_dataset(old, pos, r, hydraulic_radius="cells")["permeability"]) > 0
    for kw, words in [({"viscosity": 0.0}, "viscosity = 0.0 must be > 0"),  # was "non-finite conductances"
                      ({"min_length": -1.0}, "min_length = -1.0 must be >= 0"),
                      ({"boundary_tol": -1.0}, "boundary_tol = -1.0 must be >= 0")]:  # was "no inlet or outlet pores"
        with pytest.raises(FlowError, match=words):
            flow_dataset(net, pos, r, **kw)
    for clamp in [(10.0, 0.1), (-1.0, 10.0), (0.1, np.inf)]:  # were taken: an inverted clamp set every conductance
        with pytest.raises(FlowError, match=r"clamp = .* must be \(lo, hi\) with 0 < lo <= hi"):
            flow_dataset(net, pos, r, clamp=clamp)
    # another packing than the network's: named, not an IndexError while finding the wall pores
    with pytest.raises(FlowError, match=f"positions, radii: 100 particles, but the network was built on {r.size}"):
        flow_dataset(net, pos[:100], r[:100])
    with pytest.raises(ValueError, match="radii: row 3 is nan"):
        flow_dataset(net, pos, np.where(np.arange(r.size) == 3, np.nan, r))


def test_paths_refuse_another_networks_flow(real_network):
    """The flow of another network: named, not a broadcast error inside the walk."""
    pos, r, net = real_network
    other = build_network(pos[:600], r[:600])
    fl = flow_dataset(other, pos[:600], r[:600])
    with pytest.raises(PathError, match=f"flow: {other.sizes['pore']} pores, but the network has {net.sizes['pore']}: "
                                        "not this network's flow"):
        paths_dataset(net, fl)


def test_restricted_mean_without_censoring_is_the_mean_of_min_d_h():
    """No censored path: the Kaplan-Meier restricted mean is exactly mean(min(D, H)) and S(H) the
    fraction beyond H."""
    from mesoscales.paths import restricted_mean

    d = np.array([[0.0, 1.0, 2.0, 3.0, 10.0], [5.0, 5.0, 6.0, 7.0, 8.0]])
    m, s = restricted_mean(d, np.zeros_like(d, bool), 4.0)
    assert m == pytest.approx(np.minimum(d, 4.0).mean(1), rel=1e-12)
    assert s == pytest.approx([0.2, 1.0])


def test_cutoff_radius_is_the_first_crossing():
    """A straight line 3 - 5 r crosses 1 at r = 0.4 exactly (interpolation is exact on a line);
    the first crossing counts where the curve comes back above; NaNs are skipped; a curve never
    below gives inf, one below from the start the first radius; bad input names the parameter."""
    from mesoscales.paths import cutoff_radius

    r = np.linspace(0, 0.6, 61)
    assert cutoff_radius(r, 3 - 5 * r) == pytest.approx(0.4, abs=1e-12)
    assert cutoff_radius(r, 3 - 5 * r, below=2.0) == pytest.approx(0.2, abs=1e-12)
    bumpy = np.where(r > 0.5, 1.5, 3 - 5 * r)  # back above 1 beyond 0.5: the first crossing stands
    assert cutoff_radius(r, bumpy) == pytest.approx(0.4, abs=1e-12)
    gaps = (3 - 5 * r).copy()
    gaps[[0, 40, 41]] = np.nan  # the crossing's grid points gone: interpolated between 0.39 and 0.42
    assert cutoff_radius(r, gaps) == pytest.approx(0.4, abs=1e-12)
    assert cutoff_radius(r, np.full_like(r, 2.0)) == np.inf
    assert cutoff_radius(r, np.full_like(r, 0.5)) == 0.0
    with pytest.raises(ValueError, match="below"):
        cutoff_radius(r, r, below=0.0)
    with pytest.raises(ValueError, match="increasing"):
        cutoff_radius(r[::-1], r)
    with pytest.raises(ValueError, match="one length"):
        cutoff_radius(r, r[:-1])


def test_restricted_mean_recovers_censored_exponential_distances():
    """Exponential travel distances (mean 10) censored at independent uniform distances on [0, 20] (about 40 %
    censored): the Kaplan-Meier restricted mean recovers the true E[min(D, H)] = 10 (1 - e^(-H/10))
    for H = 15 within 3 % (20,000 paths: its standard error is ~0.6 %), where the mean over the
    uncensored paths is 30 % low; S(H) within 0.02 of e^(-1.5)."""
    from mesoscales.paths import restricted_mean

    rng = np.random.default_rng(2)
    D = rng.exponential(10.0, 20_000)
    C = rng.uniform(0, 20, D.size)
    obs = np.minimum(D, C)
    cens = C < D
    assert 0.3 < cens.mean() < 0.7
    m, s = restricted_mean(obs[None], cens[None], 15.0)
    truth = 10 * (1 - np.exp(-1.5))
    assert m[0] == pytest.approx(truth, rel=0.03)
    assert s[0] == pytest.approx(np.exp(-1.5), abs=0.02)
    naive = np.minimum(obs[~cens], 15.0).mean()
    assert naive < 0.8 * truth  # dropping the censored paths biases the mean low


def test_flow_and_paths_on_an_exact_cubic_lattice():
    """Touching equal spheres (radius a) on a simple cubic lattice, exactly: without the network's
    generic re-triangulation (test_network) flat tetrahedra left 260 conductances non-finite and
    the flow refused. Now the flow conserves mass (inlet = outlet flux to round-off) and its
    pressure falls from cube layer to cube layer; and the paths have exact answers: every pore
    of a cube sits at its centre, the cubes join only through their faces, whose constrictions
    are (sqrt 2 - 1) a, so a particle below that radius travels in steps of exactly 2 a (the
    cubes' spacing) and one above it cannot leave its cube: D = 0 (to round-off, 1e-9 a)."""
    from conftest import touching_lattice

    a = 1e-3
    pos, rad, box = touching_lattice("sc", 5, a)
    net = build_network(pos, rad, box=box)
    fl = flow_dataset(net, pos, rad)
    assert float(fl["inlet_flux"]) == pytest.approx(float(fl["outlet_flux"]), rel=1e-10)
    p = fl["pore_pressure"].values
    assert np.isfinite(p).all() and float(fl["permeability"]) > 0
    layer = np.round((net["pore_position"].values[:, 0] - 2 * a) / (2 * a)).astype(int)  # cube layers 0-3 along x
    mean = [p[layer == k].mean() for k in range(4)]
    assert mean[0] == 10.0 and mean[3] == 0.0 and mean[0] > mean[1] > mean[2] > mean[3]
    pa = paths_dataset(net, fl, radii=np.array([0.3, 0.5]) * a)
    D = pa["travel_distance"].values / (2 * a)
    assert np.abs(D[0] - np.round(D[0])).max() < 1e-9 and D[0].max() >= 1
    assert np.abs(D[1]).max() < 1e-9


def test_periodic_cubic_lattice_permeability_closed_form():
    """Touching spheres (radius a) on a periodic simple cubic lattice (4^3 cubes of edge
    s = 2a): every half of a cube face has the closed-form fluid area A_f = (2 - pi/2) a^2 and
    facet hydraulic radius R_h = (4/pi - 2/3) a (test_network), here across the periodic faces
    too (the second power centre's image), and the power centres of two cubes are s apart. With
    the tetrahedra inside a cube joined without resistance, the cubes form a cubic network of
    links 2 A_f R_h^2 / (8 mu s) (two triangles per face), whose permeability is
    mu G / s = A_f R_h^2 / (4 s^2) = 9.87e-3 a^2. The links inside a cube have floored lengths
    (their power centres coincide) and so a finite conductance, which can only lower it: measured
    1.2 % below; tolerance 3 %. The whole cells' hydraulic radius (hydraulic_radius='cells') gave
    34 % below."""
    from conftest import touching_lattice

    a = 1e-3
    pos, rad, box = touching_lattice("sc", 4, a)
    net = build_network(pos, rad, box=box, periodic=True)
    face = np.isclose(net["constriction_radius"].values, (np.sqrt(2) - 1) * a, rtol=1e-9)
    assert face.sum() == 4**3 * 3 * 2
    assert np.allclose(net["constriction_hydraulic_radius"].values[face], (4 / np.pi - 2 / 3) * a, rtol=1e-6)
    s = 2 * a
    closed = (2 - np.pi / 2) * a**2 * ((4 / np.pi - 2 / 3) * a) ** 2 / (4 * s**2)
    for axis in "xyz":
        k = float(flow_dataset(net, pos, rad, axis=axis)["permeability"])
        assert 0.97 * closed < k <= closed, axis
    assert float(flow_dataset(net, pos, rad, hydraulic_radius="cells")["permeability"]) < 0.8 * closed


def test_flat_tetrahedra_left_in_a_network_are_named(monkeypatch):
    """Where flat tetrahedra remain (here: the generic re-triangulation switched off, as on the
    exact lattice before it), the flow refuses with an error naming them, not a NaN field."""
    import mesoscales.network as network
    from conftest import touching_lattice

    monkeypatch.setattr(network, "perturbed_radii", lambda radii, perturb: radii)
    pos, rad, box = touching_lattice("sc", 5)
    net = build_network(pos, rad, box=box)
    assert net.attrs["n_degenerate"] > 0 and net.attrs["weight_perturbation"] == 0.0
    with pytest.raises(FlowError, match=r"non-finite conductances: the links of the network's \d+ flat"):
        flow_dataset(net, pos, rad)


def test_network_flow_paths_commands_give_the_library_products(tmp_path, capsys):
    """`mesoscales network`, `flow` and `paths`, chained on the files as the README shows, write
    the products the library functions make from the same inputs (the pressures, the D-bar curve:
    value for value) and print the permeability and D-bar of those products; `paths` given the
    flow of another network is one error line naming both files (exit 2), with nothing written."""
    import xarray as xr

    from mesoscales.cli import main
    from mesoscales.io import Packing, write_packing_text

    box = np.array([[0, 6], [0, 6], [0, 6]], float)
    for name, seed in (("a", 3), ("b", 4)):
        rng = np.random.default_rng(seed)
        write_packing_text(tmp_path / f"{name}.txt", Packing(rng.uniform(0, 6, (300, 3)), rng.uniform(0.2, 0.5, 300), box))
        assert main(["network", str(tmp_path / f"{name}.txt"), "--out", str(tmp_path / f"net_{name}.nc")]) == 0
    net, fl_p, pa_p = tmp_path / "net_a.nc", tmp_path / "flow.nc", tmp_path / "paths.nc"
    assert main(["flow", str(net), "--out", str(fl_p), "--axis", "y", "--dp", "20"]) == 0
    assert main(["paths", str(net), str(fl_p), "--out", str(pa_p), "--rule", "strict"]) == 0
    printed = capsys.readouterr().out
    n = xr.load_dataset(net)
    ref_fl = flow_dataset(n, n["particle_position"].values, n["particle_radius"].values, axis="y", dp=20.0)
    fl, pa = xr.load_dataset(fl_p), xr.load_dataset(pa_p)
    assert fl.attrs["axis"] == "y" and float(fl.attrs["dp"]) == 20.0
    np.testing.assert_array_equal(fl["pore_pressure"].values, ref_fl["pore_pressure"].values)
    ref_pa = paths_dataset(n, ref_fl, rule="strict")
    np.testing.assert_array_equal(pa["mean_travel_distance"].values, ref_pa["mean_travel_distance"].values)
    assert f"permeability {float(ref_fl['permeability']):.4g} m2" in printed
    assert f"D-bar/r_mean at r = 0: {ref_pa['mean_travel_distance_normalized'].values[0]:.2f}" in printed
    other = tmp_path / "paths_other.nc"
    assert main(["paths", str(tmp_path / "net_b.nc"), str(fl_p), "--out", str(other)]) == 2
    err = capsys.readouterr().err
    assert f"{fl_p}: " in err and f"but {tmp_path / 'net_b.nc'} has" in err and "not its flow" in err
    assert not other.exists()


def test_solve_network_edge_cases(monkeypatch):
    """The chain 0-1-2 with its ends fixed has one free pore, at the conductance-weighted mean of
    its neighbours (exact); a system with no free pore returns the fixed values; an unknown method
    is named; CG that does not converge is redone by SuperLU and says so."""
    import mesoscales.flow as F

    g = np.array([1.0, 3.0])
    for method in ("cholmod", "superlu", "cg"):  # (CHOLMOD's one-unknown shortcut among them)
        p, used = solve_network(3, np.array([0, 1]), np.array([1, 2]), g, np.array([0, 2]), np.array([8.0, 0.0]), method=method)
        assert p[1] == pytest.approx((1 * 8.0 + 3 * 0.0) / 4, rel=1e-12), method
    p, used = solve_network(2, np.array([0]), np.array([1]), np.array([1.0]), np.array([0, 1]), np.array([5.0, 1.0]))
    assert p.tolist() == [5.0, 1.0] and used == "none (no free pore)"
    with pytest.raises(FlowError, match="method = 'lu' must be 'cholmod', 'superlu' or 'cg'"):
        solve_network(3, np.array([0, 1]), np.array([1, 2]), g, np.array([0, 2]), np.array([8.0, 0.0]), method="lu")
    monkeypatch.setattr(F.spla, "cg", lambda A, b, x0=None, **kw: (x0, 1))  # 'did not converge'
    g = np.array([1.0, 2.0, 0.5, 4.0])
    p, used = F.solve_network(5, np.arange(4), np.arange(1, 5), g, np.array([0, 4]), np.array([10.0, 0.0]), method="cg")
    assert used == "superlu (after cg)"
    assert np.diff(p) == pytest.approx(-(10.0 / (1 / g).sum()) / g, rel=1e-10)


def test_flow_without_inlet_outlet_or_a_connecting_cluster_is_named(real_network):
    """A network whose walls touch no sphere (its box attribute widened by 10 r_mean: a network
    of another box) has no inlet or outlet pores; one clogged across a plane (every link that
    crosses x = mid given no fluid area) has no cluster joining them. Each is a FlowError naming
    it, not a permeability of 0 or NaN."""
    pos, r, net = real_network
    box = np.asarray(net.attrs["box"]).reshape(3, 2)
    wide = net.assign_attrs(box=(box + np.array([-10, 10]) * float(net.attrs["r_mean"])).ravel())
    with pytest.raises(FlowError, match=r"no inlet or outlet pores found along x \(0 inlet, 0 outlet\)"):
        flow_dataset(wide, pos, r)
    cp = net["constriction_pores"].values
    x = net["pore_position"].values[:, 0]
    mid = box[0].mean()
    inner = (cp >= 0).all(1)
    cut = np.zeros(cp.shape[0], bool)
    cut[inner] = (x[cp[inner, 0]] < mid) != (x[cp[inner, 1]] < mid)
    clogged = net.copy()
    clogged["constriction_fluid_area"] = net["constriction_fluid_area"].where(~cut, 0.0)
    with pytest.raises(FlowError, match="no cluster of the network connects the inlet to the outlet along x"):
        flow_dataset(clogged, pos, r)
    assert float(flow_dataset(clogged, pos, r, axis="y")["permeability"]) > 0  # along the cut plane it still flows


def test_periodic_flow_without_conduction_or_percolation_is_named():
    """The periodic simple cubic lattice: with no fluid area anywhere there is no conducting link;
    with none on the links through the periodic faces normal to x, nothing crosses the cell along
    x (flux 0), while it still does along y. Each is a FlowError naming it."""
    from conftest import touching_lattice

    pos, rad, box = touching_lattice("sc", 3, 1e-3)
    net = build_network(pos, rad, box=box, periodic=True)
    area = net["constriction_fluid_area"]
    with pytest.raises(FlowError, match="no conducting link in the periodic network"):
        flow_dataset(net.assign(constriction_fluid_area=area * 0.0), pos, rad)
    through_x = net["constriction_shift"].values[:, 0] != 0
    cut = net.assign(constriction_fluid_area=area.where(~through_x, 0.0))
    with pytest.raises(FlowError, match=r"no cluster of the periodic network percolates along x \(flux 0 m3/s\)"):
        flow_dataset(cut, pos, rad, axis="x")
    assert float(flow_dataset(cut, pos, rad, axis="y")["permeability"]) > 0
    with pytest.raises(PathError, match="cap_cells = 0 must be > 0"):  # the periodic paths' cap
        paths_dataset(net, flow_dataset(net, pos, rad), cap_cells=0)
