"""Pore network: closed forms (regular tetrahedron, three touching circles), fallbacks, closed
throats, slivers; the pore radius against a brute-force optimiser; the triangulation against the
empty-orthosphere property checked by brute force and against CGAL's Regular_triangulation_3."""
import numpy as np
import pytest
from scipy.optimize import minimize

from mesoscales.network import (barycentric, build_network, constriction_radii, facet_hydraulic_radii, facets,
                                fluid_areas, pore_radius, power_centres, regular_triangulation, solid_angles)


def regular_tet(edge=2.0):
    return np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) * edge / np.sqrt(8)


def test_regular_tetrahedron_closed_forms():
    """Four equal touching spheres (R) on a regular tetrahedron: pore radius = circumradius - R =
    (sqrt(6)/2 - 1) R; each facet's constriction = (2/sqrt(3) - 1) R; solid angle at a vertex
    = 3 arccos(1/3) - pi."""
    R = 1.0
    p = regular_tet(2 * R)[None]
    r = np.full((1, 4), R)
    rad, cen, trad, inside = pore_radius(p, r)
    assert rad[0] == pytest.approx((np.sqrt(6) / 2 - 1) * R, rel=1e-12)
    assert inside[0] and trad[0] == pytest.approx(rad[0])
    assert cen[0] == pytest.approx([0, 0, 0], abs=1e-12)
    cr, cc, closed = constriction_radii(p[:, :3], r[:, :3])
    assert cr[0] == pytest.approx((2 / np.sqrt(3) - 1) * R, rel=1e-12) and not closed[0]
    assert solid_angles(p)[0] == pytest.approx(np.full(4, 3 * np.arccos(1 / 3) - np.pi))
    assert power_centres(p, r)[0] == pytest.approx([0, 0, 0], abs=1e-12)


def test_tangent_centre_outside_uses_constrained_radius():
    """A flat-ish tetrahedron with one big and three small spheres: the tangent sphere's centre
    falls outside; the constrained radius is smaller and its centre inside."""
    p = np.array([[0, 0, 0], [4.0, 0, 0], [0, 4.0, 0], [1.2, 1.2, 0.8]])[None]
    r = np.array([[0.3, 0.3, 0.3, 0.2]])
    rad, cen, trad, inside = pore_radius(p, r)
    assert not inside[0]
    assert rad[0] < trad[0] or np.isnan(trad[0])
    assert (barycentric(p, cen)[0] >= -1e-9).all()


def test_closed_throat():
    """Three overlapping circles cover their triangle: no tangent circle, radius 0, flagged."""
    q = np.array([[[0, 0, 0], [1.0, 0, 0], [0.5, 0.866, 0]]])
    cr, cc, closed = constriction_radii(q, np.full((1, 3), 0.7))
    assert closed[0] and cr[0] == 0


_GRID = None


def _bary_grid(m=36):
    """All barycentric coordinates with denominator m (~8,400 points)."""
    global _GRID
    if _GRID is None:
        pts = [(a, b, c, m - a - b - c) for a in range(m + 1) for b in range(m + 1 - a) for c in range(m + 1 - a - b)]
        _GRID = np.array(pts, float) / m
    return _GRID


def _brute_pore_radius(p, r, rng, starts=6):
    """max t s.t. |x - p_i| - r_i >= t, x = w @ p, w >= 0, sum w = 1: exhaustive barycentric grid,
    then SLSQP polish from the best grid points and a few random starts."""
    W = _bary_grid()
    X = W @ p
    f = (np.linalg.norm(X[:, None, :] - p[None], axis=-1) - r).min(1)
    best = f.max()
    cons = [{"type": "ineq", "fun": (lambda z, i=i: np.linalg.norm(z[:4] @ p - p[i]) - r[i] - z[4])} for i in range(4)]
    cons.append({"type": "eq", "fun": lambda z: z[:4].sum() - 1})
    seeds = list(W[np.argsort(-f)[:starts]]) + [rng.dirichlet(np.ones(4)) for _ in range(starts)]
    for w in seeds:
        z0 = np.r_[w, (np.linalg.norm(w @ p - p, axis=1) - r).min()]
        res = minimize(lambda z: -z[4], z0, method="SLSQP", constraints=cons, bounds=[(0, 1)] * 4 + [(None, None)],
                       options={"ftol": 1e-15, "maxiter": 500})
        if res.success and (res.x[:4] >= -1e-12).all():
            x = res.x[:4] @ p
            best = max(best, (np.linalg.norm(x - p, axis=1) - r).min())
    return best


def _packing(n=400, seed=0):
    """A dense random polydisperse packing (radii 1:10) made without the DEM: random sequential
    placement of overlapping spheres is enough for geometry tests."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.1, 1.0, n)
    pos = rng.uniform(0, 8, (n, 3))
    return pos, r * 0.55


@pytest.mark.parametrize("slow", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_pore_radius_against_brute_force(slow):
    """On 80 tetrahedra of a random packing whose tangent centre lies outside (the hard case) and
    20 where it lies inside: within 1e-6 relative of a multi-start SLSQP optimum (run with
    `-m slow` for 400 + 100)."""
    pos, rad = _packing()
    net = build_network(pos, rad)
    tets = net["pore_vertices"].values
    inside = net["pore_tangent_inside"].values.astype(bool)
    ours = net["pore_radius"].values
    rng = np.random.default_rng(1)
    n_out, n_in = (80, 20) if not slow else (400, 100)
    pick = np.r_[rng.choice(np.flatnonzero(~inside), n_out, replace=False), rng.choice(np.flatnonzero(inside), n_in, replace=False)]
    worst = 0.0
    for k in pick:
        ref = _brute_pore_radius(pos[tets[k]], rad[tets[k]], rng)
        worst = max(worst, abs(ours[k] - ref) / max(abs(ref), 1e-12))
    assert worst < 1e-6


def test_triangulation_is_regular_empty_orthosphere():
    """Every tetrahedron's orthosphere (centre c, power w) is empty: no sphere j has
    |c - p_j|^2 - r_j^2 < w (brute force over all spheres)."""
    pos, rad = _packing(300, seed=3)
    tri = regular_triangulation(pos, rad)
    tets = tri["tets"]
    c = power_centres(pos[tets], rad[tets])
    w = ((c - pos[tets[:, 0]]) ** 2).sum(1) - rad[tets[:, 0]] ** 2
    pw = ((c[:, None, :] - pos[None]) ** 2).sum(-1) - rad[None] ** 2
    scale = np.abs(w).max()
    assert (pw >= w[:, None] - 1e-9 * scale).all()
    # the tetrahedra tile the convex hull of the used centres
    from scipy.spatial import ConvexHull

    used = np.setdiff1d(np.arange(len(rad)), tri["hidden"])
    assert tri["volume"].sum() == pytest.approx(ConvexHull(pos[used]).volume, rel=1e-9)


def test_triangulation_matches_cgal():
    """Our lifted-hull regular triangulation against CGAL's Regular_triangulation_3 (weights r^2),
    code we did not write, on 10,000 random spheres whose radii (1:10) hide ~10 % of them: the
    same tetrahedra (as vertex sets) and the same hidden spheres, exactly."""
    from CGAL.CGAL_Kernel import Point_3, Weighted_point_3
    from CGAL.CGAL_Triangulation_3 import Regular_triangulation_3

    rng = np.random.default_rng(1)
    pos = rng.random((10_000, 3))
    rad = rng.uniform(0.005, 0.05, 10_000)
    tri = regular_triangulation(pos, rad)
    T = Regular_triangulation_3()
    T.insert([Weighted_point_3(Point_3(*map(float, p)), float(w)) for p, w in zip(pos, rad**2)])
    index = {tuple(p): k for k, p in enumerate(pos.tolist())}

    def vid(v):
        q = v.point().point()
        return index[(q.x(), q.y(), q.z())]

    cgal = {tuple(sorted(vid(c.vertex(k)) for k in range(4))) for c in T.finite_cells()}
    ours = {tuple(t) for t in np.sort(tri["tets"], 1).tolist()}
    assert len(ours) == len(tri["tets"]) > 50_000
    assert ours == cgal
    cgal_vertices = {vid(v) for v in T.finite_vertices()}
    assert len(tri["hidden"]) > 500
    assert set(tri["hidden"].tolist()) == set(range(len(rad))) - cgal_vertices


def test_hidden_sphere_reported():
    """A small sphere inside the power cell of big overlapping ones is not a vertex: reported."""
    pos = np.array([[0, 0, 0], [3.0, 0, 0], [0, 3.0, 0], [0, 0, 3.0], [3, 3, 3.0], [0.8, 0.8, 0.8]])
    rad = np.array([2.9, 2.9, 2.9, 2.9, 2.9, 0.05])
    tri = regular_triangulation(pos, rad)
    assert list(tri["hidden"]) == [5]


def test_sliver_flagged_not_fatal():
    """Five points with four nearly coplanar: the flat tetrahedron is flagged, nothing crashes."""
    pos = np.array([[0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [1, 1, 1e-9], [0.5, 0.5, 1.0]])
    net = build_network(pos, np.full(5, 0.1))
    assert net.sizes["pore"] >= 2
    assert np.isfinite(net["pore_radius"].values).all()


def test_facets_pair_up():
    pos, rad = _packing(200, seed=4)
    tri = regular_triangulation(pos, rad)
    fv, fp = facets(tri["tets"])
    # Euler-type count: each tet has 4 faces, interior faces counted twice
    assert 2 * (fp[:, 1] >= 0).sum() + (fp[:, 1] < 0).sum() == 4 * tri["tets"].shape[0]


def test_density_mode_finds_a_known_mode():
    """The most probable value of a gamma(k = 3, theta = 0.1) sample (mode (k - 1) theta = 0.2,
    skewed with a long tail as the constriction radii are). n = 1e5: Silverman's bandwidth is
    ~0.014, and a Gaussian kernel shifts a skewed density's peak by ~h^2 / theta ~ 0.002; the
    binning adds < 5e-4: 0.005 allows twice that."""
    from mesoscales.network import density_mode

    v = np.random.default_rng(0).gamma(3.0, 0.1, 100_000)
    assert abs(density_mode(v) - 0.2) < 0.005
    # a histogram's fullest bin of 40 over [0, 2] (the earlier estimate) is a bin centre: 0.175 or 0.225
    h, e = np.histogram(v, 40, range=(0, 2))
    assert abs(0.5 * (e[h.argmax()] + e[h.argmax() + 1]) - 0.2) == pytest.approx(0.025)


def test_density_mode_is_the_peak_of_the_kernel_sum():
    """Against the unbinned kernel density (scipy's gaussian_kde, the same bandwidth) evaluated
    on a fine grid: the binned peak lies within a bin (1e-3) of it."""
    from scipy.stats import gaussian_kde

    from mesoscales.network import density_mode

    v = np.random.default_rng(1).lognormal(np.log(0.4), 0.5, 3000)
    q75, q25 = np.percentile(v, [75, 25])
    h = 0.9 * min(v.std(), (q75 - q25) / 1.34) * v.size ** -0.2
    kde = gaussian_kde(v, bw_method=h / v.std(ddof=1))
    x = np.linspace(0, 2, 20001)
    assert abs(density_mode(v) - x[np.argmax(kde(x))]) <= 1e-3


def test_density_mode_edge_cases():
    """Too few values: NaN (flagged, not a crash); all equal (a monodisperse packing's grains): that
    value; none in the searched range: NaN."""
    from mesoscales.network import density_mode

    assert np.isnan(density_mode(np.array([]))) and np.isnan(density_mode(np.array([0.3])))
    assert density_mode(np.full(50, 1.0)) == 1.0
    assert np.isnan(density_mode(np.full(50, 3.0)))
    assert np.isnan(density_mode(np.array([5.0, 6.0, 7.0])))  # beyond hi = 2


def test_radius_modes_of_new_and_old_network_stats():
    """radius_pdfs gives each quantity's density_mode; radius_modes reads them, and for a
    network_stats written before they existed falls back to the fullest bin's centre."""
    from mesoscales.network import density_mode, radius_modes, radius_pdfs

    pos, rad = _packing(400, seed=2)
    net = build_network(pos, rad)
    st = radius_pdfs(net, rad)
    assert float(st["radius_mode"].sel(quantity="grain")) == density_mode(rad / net.attrs["r_mean"])
    assert (radius_modes(st) == st["radius_mode"]).all()
    old = radius_modes(st.drop_vars("radius_mode"))
    fullest = st["bin_centre"].values[st["radius_pdf"].values.argmax(1)]
    assert old.dims == ("quantity",) and np.array_equal(old.values, fullest)


@pytest.mark.parametrize("kind", ["sc", "fcc"])
def test_lattices_triangulate_without_flat_tetrahedra(kind):
    """Touching equal spheres (radius a) on a simple cubic or FCC lattice: each cube's 8 centres
    (SC), each octahedral hole's 6 (FCC), are cospherical, and qhull's own split of such a cell
    leaves flat tetrahedra without a power centre (no flow could cross them). The network
    triangulates again with weights made generic (1e-4 r_mean, for the combinatorics only) and
    then has none. The geometry keeps the true radii, so the closed forms hold to round-off (rel
    1e-9): SC pores centred on their cube's centre, pore radius (sqrt 3 - 1) a where the tetrahedron
    holds that centre, each half of a cube face a constriction of (sqrt 2 - 1) a (its circle tangent
    to the three spheres is centred on the face's centre), with the closed-form fluid area and
    hydraulic radius of a face triangle (below); FCC tetrahedral holes (sqrt(3/2) - 1) a,
    octahedral ones (sqrt 2 - 1) a, each octahedron split into 4 pieces with one power centre."""
    from conftest import touching_lattice

    a = 1e-3
    pos, rad, box = touching_lattice(kind, 5 if kind == "sc" else 3, a)
    plain = regular_triangulation(pos, rad)
    assert plain["degenerate"].any()  # what the retry is for: qhull's split of the cospherical cells
    net = build_network(pos, rad, box=box)
    assert net.attrs["n_degenerate"] == 0 and net.attrs["weight_perturbation"] == 1e-4
    pc = net["pore_position"].values
    assert np.isfinite(pc).all()
    prad = net["pore_radius"].values / a
    crad = net["constriction_radius"].values / a
    if kind == "sc":
        assert np.abs((pc - a) / (2 * a) - np.round((pc - a) / (2 * a) - 0.5) - 0.5).max() < 1e-9
        assert np.unique(pc.round(9), axis=0).shape[0] == 4**3  # one power centre per cube
        assert np.isclose(prad, np.sqrt(3) - 1, rtol=1e-9).any()
        # every face triangle of a cube: 2 per face, 6 faces per cube, interior faces shared
        n_face = 2 * (3 * 4 * 4 * 3 + 6 * 4 * 4)
        face = np.isclose(crad, np.sqrt(2) - 1, rtol=1e-9)
        assert face.sum() == n_face
        # a face triangle between two cubes: its share is the double pyramid on the two cube
        # centres, volume (2a)^3 / 6, and its spheres' solid angles in it sum to 2 pi / 3
        # (pi / 6 at each end of the hypotenuse, pi / 3 at the right angle), so
        # R_h = 2 (4/3 - 2 pi / 9) a^3 / (2 pi / 3 a^2) = (4 / pi - 2 / 3) a; its fluid area is
        # (2 - pi / 2) a^2 (half a face less a quarter of each corner circle, twice)
        inner = face & (net["constriction_pores"].values >= 0).all(1)
        assert inner.sum() == 2 * 3 * 4 * 4 * 3
        assert np.allclose(net["constriction_hydraulic_radius"].values[inner] / a, 4 / np.pi - 2 / 3, rtol=1e-6)
        assert np.allclose(net["constriction_fluid_area"].values[face] / a**2, 2 - np.pi / 2, rtol=1e-9)
    else:
        tet, octa = np.sqrt(1.5) - 1, np.sqrt(2) - 1
        assert (np.isclose(prad, tet, rtol=1e-9) | np.isclose(prad, octa, rtol=1e-9)).all()
        assert np.isclose(prad, tet, rtol=1e-9).any() and np.isclose(prad, octa, rtol=1e-9).any()
        oct_centres = pc[np.isclose(prad, octa, rtol=1e-9)]
        _, pieces = np.unique(oct_centres.round(9), axis=0, return_counts=True)
        assert set(pieces) <= {1, 2, 4} and 4 in pieces  # 4 inside, fewer where the hull cuts one


def test_fluid_area_of_a_sphere_crossing_the_opposite_edge():
    """Triangle (0, 0), (4, 0), (2, 1.2) with circles 0.5, 0.5, 1.5: the large circle crosses
    the opposite edge (1.2 < 1.5, its chord from x = 1.1 to 2.9, clear of the small circles), so
    its sector counts a segment the triangle does not hold; the three sectors then exceed the
    triangle (2.4535 against 2.4). The fluid area adds the segment back (YADE's
    checkSphereFacetOverlap) and is the triangle's area outside the circles, counted here on a
    2,000 x 600 grid (error ~ 2e-3 of the area, well inside the 1 % tolerance)."""
    q = np.array([[[0.0, 0, 0], [4, 0, 0], [2, 1.2, 0]]])
    rq = np.array([[0.5, 0.5, 1.5]])
    area, fluid = fluid_areas(q, rq)
    assert area[0] == pytest.approx(2.4, rel=1e-12)
    x, y = np.meshgrid(np.linspace(0, 4, 2001)[:-1] + 1e-3, np.linspace(0, 1.2, 601)[:-1] + 1e-3)
    inside = (y <= 0.6 * x) & (y <= 0.6 * (4 - x))
    free = inside & (x**2 + y**2 > 0.25) & ((x - 4) ** 2 + y**2 > 0.25) & ((x - 2) ** 2 + (y - 1.2) ** 2 > 2.25)
    brute = free.sum() * (4 / 2000) * (1.2 / 600)
    assert fluid[0] == pytest.approx(brute, rel=0.01)
    assert fluid[0] == pytest.approx(0.3144, abs=1e-4)  # 2.4 - 2.4535 + the segment 0.3679


def test_facet_hydraulic_radius_against_monte_carlo():
    """Five disjoint spheres, a facet of three and one on each side: R_h = 2 V / S of the facet's
    share of its two cells (the double pyramid on the two tetrahedra's power centres) against a
    Monte Carlo count, V from 4e5 points in the double pyramid outside all five spheres, S from
    2e6 points on the three facet spheres' surfaces inside it. The sectors that the formula
    removes are exact for power centres (each sphere's cone stays inside its own edge
    tetrahedra), so only the sampling errs: ~0.3 % in V and ~0.5 % in S (one sigma); tolerance
    3 %."""
    rng = np.random.default_rng(7)
    x = np.array([[0.0, 0, 0], [3.0, 0.2, 0], [1.2, 2.8, 0.1], [1.3, 1.0, 2.2], [1.5, 1.1, -2.4]])
    r = np.array([1.0, 0.9, 1.1, 0.8, 0.95])
    d = np.linalg.norm(x[:, None] - x[None], axis=2) + np.eye(5) * 10
    assert (d > r[:, None] + r[None]).all()  # disjoint
    c1 = power_centres(x[[0, 1, 2, 3]][None], r[[0, 1, 2, 3]][None])[0]
    c2 = power_centres(x[[0, 1, 2, 4]][None], r[[0, 1, 2, 4]][None])[0]
    assert c1[2] > 0 > c2[2]  # on the two sides of the facet (nearly the plane z = 0)
    rh, void = facet_hydraulic_radii(x[None, :3], r[None, :3], c1[None], c2[None])
    tets = np.stack([np.vstack([x[:3], c1]), np.vstack([x[:3], c2])])
    vols = np.abs(np.linalg.det(tets[:, 1:] - tets[:, :1])) / 6
    m = 400_000
    which = rng.random(m) < vols[0] / vols.sum()
    w = rng.dirichlet(np.ones(4), m)
    pts = np.einsum("mk,mkc->mc", w, tets[which.astype(int) ^ 1])
    outside = (np.linalg.norm(pts[:, None] - x[None], axis=2) > r).all(1)
    V = vols.sum() * outside.mean()
    S = 0.0
    for k in range(3):
        u = rng.normal(size=(2_000_000 // 3, 3))
        on = x[k] + r[k] * u / np.linalg.norm(u, axis=1)[:, None]
        held = np.zeros(on.shape[0], bool)
        for t in tets:
            held |= (barycentric(np.repeat(t[None], on.shape[0], 0), on) >= 0).all(1)
        S += 4 * np.pi * r[k] ** 2 * held.mean()
    assert void[0] == pytest.approx(V, rel=0.03)
    assert rh[0] == pytest.approx(2 * V / S, rel=0.03)


def test_triangulation_refusals_are_named():
    """Fewer than four spheres (in a periodic cell too), spheres all in one plane (qhull finds no 3-D hull), a core fraction
    out of (0, 1], a periodic network without its cell and a periodic cell so small that one
    tetrahedron holds two images of one sphere: each a clear error, not a qhull traceback or an
    IndexError."""
    from mesoscales.network import NetworkError

    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 10, (30, 3))
    r = np.full(30, 0.5)
    with pytest.raises(NetworkError, match="3 spheres: a triangulation needs at least 4"):
        regular_triangulation(pos[:3], r[:3])
    flat = pos.copy()
    flat[:, 2] = 5.0
    with pytest.raises(NetworkError, match="qhull failed on the lifted points: "):
        regular_triangulation(flat, r)
    for core in (0.0, 1.5):
        with pytest.raises(ValueError, match=f"core = {core!r} must be in \\(0, 1\\]"):
            build_network(pos, r, core=core)
    with pytest.raises(NetworkError, match="a periodic network needs its cell: give box"):
        build_network(pos, r, periodic=True)
    one = np.array([[0.5, 0.5, 0.5]])  # its own count, not its images' (it said "2 spheres")
    with pytest.raises(NetworkError, match="1 sphere in the periodic cell: a triangulation needs at least 4"):
        build_network(one, np.full(1, 0.05), box=np.array([[0, 1.0]] * 3), periodic=True)
    few = np.random.default_rng(1).uniform(0, 1, (4, 3))  # four spheres a cell: their images meet in one simplex
    with pytest.raises(NetworkError, match="periodic cell too small: a simplex holds two images of one sphere"):
        build_network(few, np.full(4, 0.05), box=np.array([[0, 1.0]] * 3), periodic=True)
