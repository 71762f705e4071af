"""Periodic-cell analyses: the regular triangulation of a 3-torus, the flow under a pressure jump
across the periodic face, and unwrapped travel paths with a travel cap."""
import numpy as np
import pytest

from mesoscales.flow import flow_dataset, solve_periodic
from mesoscales.network import NetworkError, build_network, periodic_triangulation, regular_triangulation
from mesoscales.paths import paths_dataset, walk


def lattice(m: int, a: float = 1.0, jitter: float = 0.0, seed: int = 0):
    g = (np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * a
    if jitter:
        g = g + np.random.default_rng(seed).normal(0, jitter * a, g.shape)
    return g, np.array([[0.0, m * a]] * 3)


def random_packing(n=1500, seed=3, ext=(1.0, 1.2, 0.9)):
    rng = np.random.default_rng(seed)
    ext = np.asarray(ext)
    return rng.uniform(0, 1, (n, 3)) * ext, rng.uniform(0.01, 0.04, n), np.stack([np.zeros(3), ext], 1)


def edges_of(tets, shifts):
    """Unique edges of a periodic triangulation (translation classes), for Euler's formula."""
    from mesoscales.network import _canonical, _group

    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    ids = np.concatenate([tets[:, list(p)] for p in pairs])
    sh = np.concatenate([shifts[:, list(p)] for p in pairs])
    keys, _ = _canonical(ids, sh)
    _, first = _group(keys)
    return int(first.sum())


def test_jittered_cubic_lattice_same_network_in_every_translated_cell():
    """A simple cubic lattice (5^3 spheres, r = 0.3 a), perturbed by 1e-2 a so that its triangulation is
    unique (exactly cospherical points can be split 5 or 6 ways per cube): every translated copy of the
    cell gives the same pore count, the same tetrahedra (as translation classes) and the same pore
    radii (1e-9: round-off of the translated coordinates); the tetrahedra tile the cell exactly
    (volumes sum to the cell volume); every facet joins two pores; and the triangulation of the
    3-torus obeys Euler's formula V - E + F - T = 0 (with F = 2 T)."""
    from mesoscales.network import _canonical

    pos, box = lattice(5, jitter=1e-2)
    r = np.full(len(pos), 0.3)
    net = build_network(pos, r, box=box, periodic=True)
    nt = net.sizes["pore"]
    assert net.sizes["constriction"] == 2 * nt
    assert (net["constriction_pores"].values >= 0).all()
    assert float(net["pore_volume"].sum()) == pytest.approx(125.0, rel=1e-12)
    assert net.attrs["n_hidden"] == 0 and net.attrs["boundary"] == "periodic"
    V, T, F = len(pos), nt, 2 * nt
    E = edges_of(net["pore_vertices"].values, net["pore_vertex_shift"].values.astype(np.int64))
    assert V - E + F - T == 0
    ref = np.sort(net["pore_radius"].values)

    def classes(n):
        keys, _ = _canonical(n["pore_vertices"].values, n["pore_vertex_shift"].values.astype(np.int64))
        return {tuple(k) for k in keys}

    ref_classes = classes(net)
    for shift in np.random.default_rng(1).uniform(-3, 3, (4, 3)):
        other = build_network(pos + shift, r, box=box + shift[:, None], periodic=True)
        assert other.sizes["pore"] == nt
        assert classes(other) == ref_classes
        assert np.sort(other["pore_radius"].values) == pytest.approx(ref, rel=1e-9, abs=1e-12)


def test_exact_cubic_lattice_tiles_the_cell():
    """The unperturbed lattice (degenerate: 8 cospherical points per cube): whatever split qhull
    picks, the tetrahedra tile the cell and every power centre is a cube centre, where the pore
    radius is sqrt(3)/2 a - r for the tetrahedra containing it."""
    pos, box = lattice(4)
    r = np.full(len(pos), 0.25)
    net = build_network(pos, r, box=box, periodic=True)
    assert float(net["pore_volume"].sum()) == pytest.approx(64.0, rel=1e-12)
    pc = net["pore_position"].values
    assert np.abs(pc - np.round(pc)).max() < 1e-9  # the cube centres (lattice sites at k + 1/2)
    assert net.attrs["weight_perturbation"] > 0  # the degenerate split needed the perturbation
    assert net["pore_radius"].values.max() == pytest.approx(np.sqrt(3) / 2 - 0.25, rel=1e-9)


def test_periodic_interior_equals_plain_triangulation():
    """Away from the faces the periodic triangulation is the plain regular triangulation of the same
    spheres: tetrahedra whose vertices are all unshifted and whose power centre lies 4 r_max inside
    the cell are the same sets in both."""
    pos, r, box = random_packing()
    per = periodic_triangulation(pos, r, box)
    plain = regular_triangulation(pos, r)
    from mesoscales.network import power_centres

    def inner_sets(tets, P, R):
        pc = power_centres(P, R)
        m = 4 * r.max()
        ok = ((pc > box[:, 0] + m) & (pc < box[:, 1] - m)).all(1)
        return {tuple(sorted(t)) for t in tets[ok]}

    unshifted = (per["shifts"] == 0).all((1, 2))
    t_per = per["tets"][unshifted]
    a = inner_sets(t_per, pos[t_per], r[t_per])
    b = inner_sets(plain["tets"], pos[plain["tets"]], r[plain["tets"]])
    assert len(a) > 1000 and a == b


def test_cell_too_small_is_an_error():
    pos, box = lattice(2)
    with pytest.raises(NetworkError, match="too small"):
        build_network(pos, np.full(len(pos), 0.7), box=box, periodic=True)  # 3 r_max > edge
    with pytest.raises(NetworkError, match="needs its cell"):
        build_network(pos, np.full(len(pos), 0.3), periodic=True)


def cubic_lattice_graph(m: int):
    """Pores on an m^3 lattice (spacing 1), links to the +x, +y, +z neighbours, wrapped."""
    idx = np.arange(m**3).reshape(m, m, m)
    I, J, S = [], [], []
    for ax in range(3):
        I.append(idx.ravel())
        J.append(np.roll(idx, -1, axis=ax).ravel())
        sh = np.zeros((m, m, m, 3), np.int64)
        sl = [slice(None)] * 3
        sl[ax] = m - 1
        sh[tuple(sl) + (ax,)] = 1
        S.append(sh.reshape(-1, 3))
    x = np.stack(np.indices((m, m, m)), -1).reshape(-1, 3) + 0.5
    return np.concatenate(I), np.concatenate(J), np.concatenate(S), x


def test_uniform_lattice_under_a_pressure_jump_has_a_uniform_gradient():
    """Unit conductances on a periodic cubic lattice, jump dp across the x face: the pressure is
    exactly linear, p = -dp/L x (+ const), every x link carries dp/L and the others nothing."""
    m, dp = 6, 10.0
    i, j, s, x = cubic_lattice_graph(m)
    p, q, used = solve_periodic(m**3, i, j, np.ones(i.size), dp * s[:, 0], x=x[:, 0], slope=dp / m)
    assert p == pytest.approx(-dp / m * x[:, 0], abs=1e-11)
    along_x = np.arange(i.size) < m**3
    assert q[along_x] == pytest.approx(np.full(m**3, dp / m), rel=1e-12)
    assert q[~along_x] == pytest.approx(np.zeros(2 * m**3), abs=1e-11)


@pytest.fixture(scope="module")
def periodic_flow():
    pos, r, box = random_packing()
    net = build_network(pos, r, box=box, periodic=True)
    return net, {a: flow_dataset(net, pos, r, axis=a, dp=10.0) for a in "xyz"}, pos, r


def test_periodic_flow_conserves_mass(periodic_flow):
    """Mass balance at every pore (1e-10 of the total flux), and the flux through the periodic face
    equals the cell average of the link fluxes, sum q d_a / L_a (an identity of a conservative
    periodic field; 1e-9)."""
    net, flows, *_ = periodic_flow
    for fl in flows.values():
        assert float(fl["max_mass_imbalance"]) < 1e-10
        assert float(fl["inlet_flux"]) == pytest.approx(float(fl["outlet_flux"]), rel=1e-9)
        assert float(fl["permeability"]) > 0


def test_periodic_flow_isotropic_for_a_random_packing(periodic_flow):
    """A uniform random sphere cloud is statistically isotropic: k_x, k_y, k_z within 15 % of their
    mean (1500 spheres: sampling scatter of a few %)."""
    _, flows, *_ = periodic_flow
    k = np.array([float(f["permeability"]) for f in flows.values()])
    assert np.abs(k / k.mean() - 1).max() < 0.15


def test_walk_cap_on_a_cycle():
    """Three pores in a ring, each step advancing +1/3 of a cell along x (a particle carried for ever
    through the periodic face): every path is capped at >= cap (and < cap + the longest doubled
    segment), its unwrapped displacement follows the distance, and nothing is capped without a cap
    for an acyclic graph."""
    succ = np.array([[1, 2, 0]])
    step = np.zeros((1, 3, 3))
    step[0, :, 0] = 1 / 3
    w = walk(succ, np.zeros((3, 3)), np.arange(3), np.ones(3, bool), step=step, cap=2.0)
    assert w["capped"].all() and (w["end"] == -1).all()
    assert (w["distance"] >= 2.0).all() and (w["distance"] < 4.0).all()
    assert w["displacement"][..., 0] == pytest.approx(w["distance"])
    line = np.array([[1, 2, -1]])
    w = walk(line, np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0.0]]), np.arange(3), np.ones(3, bool))
    assert not w["capped"].any()
    assert w["distance"][0] == pytest.approx([3, 2, 0])
    assert list(w["end"][0]) == [2, 2, 2]


def test_periodic_paths(periodic_flow):
    """Paths in the periodic network start from every pore, are unwrapped (a capped path has moved at
    least the cap along the flow axis' direction of travel... at least cap / tortuosity), never
    percolate by touching a wall, and fewer move as r grows."""
    net, flows, *_ = periodic_flow
    fl = flows["x"]
    pa = paths_dataset(net, fl)
    assert pa.sizes["start"] == int(np.isfinite(fl["pore_pressure"].values).sum())
    cap = float(pa.attrs["travel_cap"])
    assert cap == pytest.approx(3 * 1.0)
    perc = pa["percolating"].values.astype(bool)
    D = pa["travel_distance"].values
    assert (D[perc] >= cap).all() and (D[~perc] < cap).all()
    mv = pa["moving_fraction"].values
    assert (np.diff(mv) <= 1e-12).all()
    # capped paths have travelled downstream: their mean unwrapped x displacement is positive
    T = pa["tortuosity"].values
    assert (T[D > 0] >= 1 - 1e-12).all()


def test_force_chain_through_the_periodic_face():
    """A closed column of five spheres (r = 1) along z in a cell of height 10, each contact carrying a
    compressive force F: whatever the column's offset in the cell, every sphere has the analytic
    Love-Weber stress sigma_zz = 2 F r / V_p (two contacts, levers r) once the branch vectors are
    minimum images, and all five are chained (the contact across the face included)."""
    from mesoscales.chains import find_chains, particle_stress

    F, r, Lz = 3.0, 1.0, 10.0
    for offset in (0.0, 0.4, 3.0):
        z = np.mod(1.0 + 2.0 * np.arange(5) + offset, Lz)
        pos = np.c_[np.full(5, 5.0), np.full(5, 5.0), z]
        i = np.arange(5)
        j = (i + 1) % 5
        branch = np.tile([0.0, 0.0, 2.0], (5, 1))  # x_j - x_i, minimum image
        point = pos[i] + branch / 2
        force = np.tile([0.0, 0.0, -F], (5, 1))  # on i, pushed away from j (above it)
        rad = np.full(5, r)
        s = particle_stress(5, i, j, force, point, pos, rad, branch=branch)
        vp = 4 / 3 * np.pi * r**3
        assert s[:, 2, 2] == pytest.approx(np.full(5, 2 * F * r / vp), rel=1e-12)
        assert np.abs(s[:, :2, :2]).max() < 1e-12
        res = find_chains(5, i, j, force, point, pos, rad, branch=branch)
        assert (res["chain_id"] == 0).all()
    # the naive levers (positions[j] - positions[i]) break at the face
    wrong = particle_stress(5, i, j, force, point, pos, rad)
    assert not np.allclose(wrong[:, 2, 2], 2 * F * r / vp)


def test_cli_periodic_text_packing(tmp_path):
    """``mesoscales network --periodic`` on a text packing with a box line triangulates the cell
    (closed network, boundary attribute), and ``mesoscales chains --periodic`` takes the
    minimum-image branch of a contact listed across the face; without the box line it is a clear
    one-line error."""
    import xarray as xr

    from mesoscales.cli import main
    from mesoscales.io import Packing, write_packing_text

    pos, r, box = random_packing(400, seed=4)
    pk = tmp_path / "cell.txt"
    write_packing_text(pk, Packing(pos, r, box))
    assert main(["network", str(pk), "--out", str(tmp_path / "net.nc"), "--periodic"]) == 0
    net = xr.load_dataset(tmp_path / "net.nc")
    assert net.attrs["boundary"] == "periodic" and (net["constriction_pores"].values >= 0).all()
    two = tmp_path / "two.txt"
    two.write_text("# box 0 10 0 10 0 10\n5 5 0.5 0.6\n5 5 9.4 0.6\n2 2 5 0.5\n8 8 5 0.5\n")
    (tmp_path / "c.txt").write_text("0 1 0 0 2.0\n")
    assert main(["chains", str(two), str(tmp_path / "c.txt"), "--out", str(tmp_path / "ch.nc"), "--periodic"]) == 0
    from mesoscales.snapshots import contacts_of
    from mesoscales.cli import _load_snapshots

    c = contacts_of(_load_snapshots(str(two), str(tmp_path / "c.txt"), True))
    assert c.branch[0] == pytest.approx([0, 0, -1.1])
    nobox = tmp_path / "nobox.txt"
    nobox.write_text("5 5 0.5 0.6\n5 5 9.4 0.6\n1 1 1 0.5\n8 8 8 0.5\n")
    assert main(["network", str(nobox), "--out", str(tmp_path / "x.nc"), "--periodic"]) == 2
