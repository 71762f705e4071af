"""The LAMMPS engine on tiny systems with exact answers (design.md section 1 contact law)."""
import math

import numpy as np
import pytest

from mesoscales.config import MaterialConfig
from mesoscales.io import Packing

E = 356e6
BOX = np.array([[-5e-3, 5e-3]] * 3)


def test_two_spheres_normal_force(engine_factory):
    """Two equal spheres (r = 1 mm) overlapping by 0.1 mm: F_n = k_n delta with k_n = 2E r r/(r + r) = E r,
    exact because both radii sit at the centre of their (single-size) bin."""
    r, delta = 1e-3, 1e-4
    eng = engine_factory([[0, 0, 0], [0, 0, 2 * r - delta]], [r, r])
    c = eng.contacts()
    assert c.n == 1 and c.j[0] == 1
    fn = c.normal_force[0]
    assert fn == pytest.approx([0, 0, -E * r * delta], rel=1e-9)  # pushes 0 away from 1 (-z)
    assert c.branch[0] == pytest.approx([0, 0, 2 * r - delta])
    assert c.point[0] == pytest.approx([0, 0, r - delta / 2])


def test_unequal_spheres_binned_stiffness(engine_factory):
    """Unequal radii: k_n from the bins' geometric-centre radii, within the bound of the binning."""
    from mesoscales.dem.contact import bin_edges, normal_stiffness, representative_radii

    r1, r2, delta = 2e-4, 1.8e-3, 2e-5
    eng = engine_factory([[0, 0, 0], [0, 0, r1 + r2 - delta]], [r1, r2], n_types=8, wall_types=1)
    rep = representative_radii(bin_edges(r1, r2, 8))
    k_binned = normal_stiffness(rep[0], rep[-1], E)
    fn = np.linalg.norm(eng.contacts().normal_force[0])
    assert fn == pytest.approx(k_binned * delta, rel=1e-6)
    assert abs(k_binned / normal_stiffness(r1, r2, E) - 1) < math.sqrt(10 ** (1 / 8)) - 1


def test_sphere_on_wall(engine_factory):
    """A sphere overlapping the zlo wall by delta: F = 2 E r delta on the wall, frictionless, reported as
    wall contact j = -5 with the contact point on the wall plane."""
    r, delta = 1e-3, 5e-5
    box = np.array([[-5e-3, 5e-3], [-5e-3, 5e-3], [0.0, 1e-2]])
    eng = engine_factory([[0, 0, r - delta], [0, 0, 5e-3]], [r, r], box=box)
    F, K = eng.wall_forces()
    assert F[4] == pytest.approx(2 * E * r * delta, rel=1e-9)
    assert np.delete(F, 4) == pytest.approx(np.zeros(5))
    assert K[4] == pytest.approx(2 * E * r)
    c = eng.contacts()
    w = c.j == -5
    assert w.sum() == 1
    assert c.point[w][0] == pytest.approx([0, 0, 0])
    assert c.normal_force[w][0] == pytest.approx([0, 0, 2 * E * r * delta], rel=1e-9)
    assert np.all(c.tangential_force[w] == 0)


def test_coulomb_limit(engine_factory):
    """Sliding contact: |F_t| saturates at tan(35 deg) F_n."""
    r, delta = 1e-3, 1e-4
    eng = engine_factory([[0, 0, 0], [0, 0, 2 * r - delta]], [r, r], restitution=0.9)
    # fix freeze zeroes force and torque, so the top sphere slides at constant velocity without rolling
    eng.lmp.commands_list(["fix hold all freeze", "group top id 2", "velocity top set 0.05 0 0"])
    eng.run(4000)
    c = eng.contacts()
    ft, fn = np.linalg.norm(c.tangential_force[0]), np.linalg.norm(c.normal_force[0])
    assert fn > 0
    assert ft / fn == pytest.approx(math.tan(math.radians(35)), rel=1e-6)


def test_per_atom_arrays_sorted_by_id(engine_factory):
    """Per-atom arrays come back ordered by atom id even after LAMMPS re-sorts its atoms."""
    rng = np.random.default_rng(0)
    g = (np.arange(5) - 2) * 2.5e-3
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + rng.uniform(-1e-4, 1e-4, (125, 3))
    radii = rng.uniform(2e-4, 1e-3, 125)
    eng = engine_factory(pos, radii, box=np.array([[-7e-3, 7e-3]] * 3))
    eng.lmp.command("atom_modify sort 1 1e-3")
    eng.run(3)
    assert np.allclose(eng.radii(), radii, rtol=1e-12)
    assert np.allclose(eng.per_atom("x"), pos, atol=1e-9)


def test_density_scaling_raises_the_time_step(lammps_available):
    """mass_floor = 2 r_min: the small spheres get the mass of a sphere of radius 2 r_min (the others
    keep theirs), and the time step, min sqrt(m / (2 E r)), doubles exactly. Under radius growth
    (fix adapt, over several runs with the growth re-based at each set-up) the floor grows with the
    radii: every mass stays density x volume of max(r, floor x scale), to roundoff."""
    from mesoscales.dem.engine import Engine

    r = np.array([2e-4, 4e-4, 1e-3, 1.5e-3])  # a sphere at the floor radius: the step is exactly 2x
    pos = np.array([[-3e-3, 0, 0], [0, 3e-3, 0], [3e-3, 0, 0], [0, -3e-3, 0.0]])
    mat = MaterialConfig(cundall_damping=0.0, n_types=4, wall_types=1)
    with Engine(Packing(pos, r, BOX), mat, 3000.0) as plain, \
            Engine(Packing(pos, r, BOX), mat, 3000.0, mass_floor=4e-4) as scaled:
        m = scaled.per_atom("rmass")
        vol = 4 / 3 * np.pi * np.maximum(r, 4e-4) ** 3
        assert m == pytest.approx(3000.0 * vol, rel=1e-12)
        assert plain.per_atom("rmass") == pytest.approx(3000.0 * 4 / 3 * np.pi * r**3, rel=1e-12)
        assert scaled.dt / plain.dt == pytest.approx(2.0, rel=1e-12)
        for rate in (40.0, 25.0, -10.0):  # three runs, each re-basing fix adapt's scale
            scaled.set_growth_rate(rate)
            scaled.run(200)
        scaled.set_growth_rate(0.0)
        assert scaled.scale == pytest.approx(np.exp(55.0 * 200 * scaled.dt), rel=1e-12)
        assert scaled.radii() == pytest.approx(r * scaled.scale, rel=1e-12)
        want = 3000.0 * 4 / 3 * np.pi * np.maximum(r, 4e-4) ** 3 * scaled.scale**3
        assert scaled.per_atom("rmass") == pytest.approx(want, rel=1e-12)
        assert scaled.masses(scaled.radii()) == pytest.approx(want, rel=1e-12)
