"""Sample generation: non-overlapping seeded cloud, PSD statistics, sphere-in-box volumes."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from mesoscales.generate import cloud, core_void_ratio, radii_uniform, sphere_volume_in_box, uniformity_coefficient


def test_cloud_non_overlapping_inside_and_seeded():
    r = radii_uniform(2000, 1e-4, 1e-3, seed=3)
    p = cloud(r, seed=4, solid_fraction=0.1)
    tree = cKDTree(p.positions)
    pairs = tree.query_pairs(2 * r.max(), output_type="ndarray")
    d = np.linalg.norm(p.positions[pairs[:, 0]] - p.positions[pairs[:, 1]], axis=1)
    assert (d > r[pairs[:, 0]] + r[pairs[:, 1]]).all()
    assert (p.positions - r[:, None] >= p.box[:, 0]).all() and (p.positions + r[:, None] <= p.box[:, 1]).all()
    q = cloud(r, seed=4, solid_fraction=0.1)
    assert np.array_equal(p.positions, q.positions)
    assert not np.array_equal(p.positions, cloud(r, seed=5, solid_fraction=0.1).positions)


def test_uniformity_coefficient_uniform_by_number():
    # radii uniform by number in [1, 10]: passing mass fraction F(d) = (d^4 - 1)/(10^4 - 1) in units of 2 r_min
    # so D60/D10 = ((0.6 * 9999 + 1) / (0.1 * 9999 + 1))^(1/4) = 1.565 (design.md quotes ~1.57)
    r = radii_uniform(400_000, 1.0, 10.0, seed=0)
    expected = ((0.6 * 9999 + 1) / (0.1 * 9999 + 1)) ** 0.25
    assert uniformity_coefficient(r) == pytest.approx(expected, rel=5e-3)


def test_sphere_volume_in_box_exact_cases():
    lo, hi = np.array([0.0, -5, -5]), np.array([5.0, 5, 5])
    pos = np.array([[2.5, 0, 0], [0.0, 0, 0], [-3.0, 0, 0], [0.4, 0, 0], [0.0, -5, 0], [4.6, 0, 0]])
    r = np.ones(6)
    v = sphere_volume_in_box(pos, r, lo, hi) / (4 / 3 * np.pi)
    h = 1 - 0.4
    cap = np.pi * h * h * (3 - h) / 3 / (4 / 3 * np.pi)
    assert v[0] == 1.0 and v[2] == 0.0
    assert v[1] == pytest.approx(0.5, abs=1e-12)  # grid symmetric about the cut
    assert v[3] == pytest.approx(1 - cap, rel=1e-12)  # one face cuts: exact spherical cap
    assert v[5] == pytest.approx(1 - cap, rel=1e-12)  # same from the hi side
    assert v[4] == pytest.approx(0.25, abs=1e-12)  # two faces through the centre: a quarter (symmetric grid)
    corner = sphere_volume_in_box(np.array([[0.0, -5, -5], [0.0, -5, -4.6]]), np.ones(2), lo, hi) / (4 / 3 * np.pi)
    assert corner[0] == pytest.approx(0.125, abs=1e-12)  # a corner: an eighth
    assert corner[1] == pytest.approx(0.25 * (1 - cap), abs=1e-4)  # + a z face at 0.4 r: the grid in x, y (1e-5 off)


def test_sphere_volume_in_box_near_edges_against_brute_force():
    """Spheres cut by two or three faces (near the edges and corners of a box): the column
    quadrature against a 150^3-point grid of each ball (its own error ~ 0.4 %), within 2 % for any
    sphere and 0.6 % rms."""
    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.1, 0.1, (40, 3)) + rng.integers(0, 2, (40, 3))
    r = rng.uniform(0.05, 0.15, 40)
    lo, hi = np.zeros(3), np.ones(3)
    frac = sphere_volume_in_box(pos, r, lo, hi) / (4 / 3 * np.pi * r**3)
    g = (np.arange(150) + 0.5) / 75 - 1
    P = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    P = P[(P**2).sum(1) <= 1]
    ref = np.array([((pos[k] + r[k] * P >= lo) & (pos[k] + r[k] * P <= hi)).all(1).mean() for k in range(40)])
    assert np.abs(frac - ref).max() < 0.02
    assert np.sqrt(np.mean((frac - ref) ** 2)) < 0.006


def test_core_void_ratio_of_a_lattice():
    # simple cubic lattice of touching spheres: e = 6/pi - 1 for any core that spans whole cells
    a = 1.0
    g = (np.arange(10) + 0.5) * a
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = np.full(len(pos), a / 2)
    box = np.array([[0, 10.0]] * 3)
    assert core_void_ratio(pos, r, box, fraction=0.8) == pytest.approx(6 / np.pi - 1, rel=1e-3)
