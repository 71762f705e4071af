"""Force chains (Peters et al. 2005) on systems with exact answers."""
import math

import numpy as np
import pytest

from mesoscales.chains import chain_statistics, find_chains, find_links, lifespan, particle_stress

F = 10.0


def _column(n, r=1.0, tilt_deg=0.0):
    """A straight column of n touching spheres along a direction tilted from z, plus 3 far isolated spheres."""
    d = np.array([math.sin(math.radians(tilt_deg)), 0, math.cos(math.radians(tilt_deg))])
    pos = np.array([k * 2 * r * d for k in range(n)] + [[50.0, 0, 0], [60.0, 0, 0], [70.0, 0, 0]])
    return pos, np.full(n + 3, r), d


def test_vertical_column_loaded_at_both_ends_is_one_chain():
    n = 6
    pos, rad, d = _column(n)
    i = list(range(n - 1)) + [0, n - 1]
    j = list(range(1, n)) + [-5, -6]
    force = [-F * d] * (n - 1) + [F * d, -F * d]  # on i from j: compression
    point = [pos[k] + d for k in range(n - 1)] + [pos[0] - d, pos[n - 1] + d]
    r = find_chains(n + 3, np.array(i), np.array(j), np.array(force), np.array(point), pos, rad)
    assert (r["chain_id"][:n] == 0).all() and (r["chain_id"][n:] == -1).all()
    # sigma_zz = F * 2r / V for every column particle (two contacts with lever r); the others zero
    V = 4 / 3 * np.pi
    assert r["sigma1"][:n] == pytest.approx(np.full(n, 2 * F / V))
    assert np.all(r["sigma"][n:] == 0)  # a particle with no contact has zero stress
    st = chain_statistics(r["chain_id"])
    assert st == {"chained_fraction": n / (n + 3), "chain_count": 1, "mean_chain_length": n}


@pytest.mark.parametrize("tilt, chained", [(30.0, True), (44.0, True), (46.0, False), (60.0, False)])
def test_tilted_column_under_vertical_principal_stress(tilt, chained):
    """Each particle is squeezed vertically by the z walls (principal direction e_z) and touches its
    neighbours along a line tilted by `tilt` from z with weak normal forces: the links pass the
    45-degree test only below 45 degrees."""
    n = 5
    pos, rad, d = _column(n, tilt_deg=tilt)
    ez = np.array([0, 0, 1.0])
    i, j, f, c = [], [], [], []
    for k in range(n):  # vertical sandwich of every column particle
        i += [k, k]
        j += [-5, -6]
        f += [F * ez, -F * ez]
        c += [pos[k] - ez, pos[k] + ez]
    for k in range(n - 1):  # weak contacts along the tilted line
        i.append(k)
        j.append(k + 1)
        f.append(-0.01 * F * d)
        c.append(pos[k] + d)
    r = find_chains(n + 3, np.array(i), np.array(j), np.array(f), np.array(c), pos, rad)
    assert np.allclose(np.abs(r["direction"][:n, 2]), 1, atol=1e-3)
    assert ((r["chain_id"][:n] >= 0).all()) == chained
    assert ((r["chain_id"][:n] == -1).all()) == (not chained)


def test_simple_cubic_lattice_uniaxial_one_chain_per_column():
    """m x m x m touching spheres, vertical contact force F, horizontal 0.3 F (K0-like), walls on
    every face so every particle has the same stress: m^2 vertical chains of m particles, no
    horizontal ones - for both the quasi-linear and the branching rule."""
    m = 4
    g = np.arange(m) * 2.0
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    idx = np.arange(m**3).reshape(m, m, m)
    i, j, f, c = [], [], [], []
    for ax, mag in ((0, 0.3 * F), (1, 0.3 * F), (2, F)):
        e = np.eye(3)[ax]
        a = np.take(idx, range(m - 1), axis=ax).ravel()
        b = np.take(idx, range(1, m), axis=ax).ravel()
        i += list(a)
        j += list(b)
        f += [-mag * e] * a.size
        c += list(pos[a] + e)
        lo = np.take(idx, 0, axis=ax).ravel()
        hi = np.take(idx, m - 1, axis=ax).ravel()
        i += list(lo) + list(hi)
        j += [-(2 * ax + 1)] * lo.size + [-(2 * ax + 2)] * hi.size
        f += [mag * e] * lo.size + [-mag * e] * hi.size
        c += list(pos[lo] - e) + list(pos[hi] + e)
    args = (m**3, np.array(i), np.array(j), np.array(f), np.array(c), pos, np.ones(m**3))
    for branching in (False, True):
        r = find_chains(*args, branching=branching)
        cid = r["chain_id"]
        assert chain_statistics(cid)["chain_count"] == m * m
        for col in idx.reshape(-1, m):  # last axis is z: each row is a vertical column
            assert len(set(cid[col])) == 1  # each vertical column (fixed x, y) is one chain
        # no horizontal link
        assert np.all(pos[r["link_i"], 2] != pos[r["link_j"], 2])


def test_two_touching_spheres_never_a_chain():
    pos = np.array([[0, 0, 0], [0, 0, 2.0], [9, 9, 9.0]])
    r = find_chains(3, np.array([0, 0, 1]), np.array([1, -5, -6]), np.array([[0, 0, -F], [0, 0, F], [0, 0, -F]]),
                    np.array([[0, 0, 1.0], [0, 0, -1], [0, 0, 3]]), pos, np.ones(3))
    assert (r["chain_id"] == -1).all()


def test_quasi_linear_keeps_best_aligned_link_only():
    """A particle with two aligned neighbours in the same sense keeps only the better aligned one;
    branching keeps both."""
    pos = np.array([[0, 0, 0], [0, 0, 2.0], [0.3, 0, 1.98], [0, 0, -2.0]])
    s1 = np.ones(4)
    v = np.tile([0, 0, 1.0], (4, 1))
    i, j = np.array([0, 0, 0]), np.array([1, 2, 3])
    li, lj = find_links(i, j, pos, s1, v)
    assert sorted(zip(li, lj)) == [(0, 1), (0, 3)]
    li, lj = find_links(i, j, pos, s1, v, branching=True)
    assert len(li) == 3


def test_lifespan():
    strains = np.array([0.0, 0.01, 0.02, 0.03])
    ch = np.array([[1, 1, 0, 1], [1, 0, 0, 1], [1, 0, 1, 1], [0, 0, 1, 1]], bool)
    span, cens = lifespan(ch, strains)
    assert span[0] == pytest.approx(0.03) and span[1] == pytest.approx(0.01)
    assert np.isnan(span[2]) and span[3] == pytest.approx(0.03)
    assert list(cens) == [False, False, False, True]


def test_equal_spheres_match_lammps_stress_atom(lammps_available):
    """For equal spheres the contact point is the midpoint, so -V_p sigma_p (particle-particle
    contacts only) equals LAMMPS' compute stress/atom (a 50/50 split of the centre-centre branch)
    to round-off."""
    from mesoscales.config import MaterialConfig
    from mesoscales.dem.engine import Engine
    from mesoscales.io import Packing

    rng = np.random.default_rng(2)
    g = np.arange(4) * 1.9e-3
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + rng.uniform(-3e-5, 3e-5, (64, 3))
    rad = np.full(64, 1e-3)
    box = np.array([[-2e-3, 8e-3]] * 3)
    with Engine(Packing(pos, rad, box), MaterialConfig(n_types=1, wall_types=1, cundall_damping=0.0), 3000.0) as eng:
        eng.lmp.commands_list(["compute sa all stress/atom NULL pair", "run 0 post no"])
        c = eng.contacts().particle_pairs()
        from mesoscales.dem import _lammps

        K = _lammps.constants()
        sa = np.array(eng.lmp.numpy.extract_compute("sa", K.STYLE_ATOM, K.TYPE_ARRAY))[: eng.nlocal()]
        ids = eng.ids()
        ref = np.empty_like(sa)
        ref[ids - 1] = sa
    assert c.n > 50
    sig = particle_stress(64, c.i, c.j, c.force, c.point, pos, rad) * (4 / 3 * np.pi * 1e-9)
    ours = -np.stack([sig[:, 0, 0], sig[:, 1, 1], sig[:, 2, 2], sig[:, 0, 1], sig[:, 0, 2], sig[:, 1, 2]], 1)
    scale = np.abs(ref).max()
    assert np.abs(ours - ref).max() < 1e-9 * scale


def test_links_of_each_snapshot_and_a_cut_product_refused():
    """links_of reads one snapshot's links from the chains product's ragged table: for two
    samples at two strains (loaded columns of 3, 4, 5 and 6 of 8 spheres) they are the links
    find_chains gives each snapshot alone. A product cut with .sel along sample, which keeps
    every snapshot's links, is refused instead of read at another snapshot's rows; a strain that
    was not saved is an error, not the nearest one."""
    from mesoscales.chains import chains_dataset, links_of
    from mesoscales.snapshots import Contacts, concat_samples, concat_strains, snapshot_dataset

    n, d = 8, np.array([0.0, 0, 1])

    def snap(length, strain):
        pos = np.array([k * 2 * d for k in range(length)] + [[50.0 + 10 * k, 0, 0] for k in range(n - length)])
        i = np.array(list(range(length - 1)) + [0, length - 1])
        j = np.array(list(range(1, length)) + [-5, -6])
        force = np.array([-F * d] * (length - 1) + [F * d, -F * d])
        point = np.array([pos[k] + d for k in range(length - 1)] + [pos[0] - d, pos[length - 1] + d])
        branch = np.where((j >= 0)[:, None], pos[np.maximum(j, 0)] - pos[i], 2 * (point - pos[i]))
        c = Contacts(i, j, force, np.zeros_like(force), branch, point)
        ds = snapshot_dataset(position=pos, velocity=np.zeros((n, 3)), radius=np.ones(n), particle_id=np.arange(1, n + 1),
                              wall_position=np.array([-1.0, 200, -1, 1, -1, 2 * length - 1]), wall_force=np.ones(6),
                              contacts=c, strain=strain, axial_strain=strain, time=strain, box_void_ratio=0.7,
                              core_void_ratio=0.6)
        return ds, find_chains(n, i, j, force, point, pos, np.ones(n))

    made = {(s, e): snap(length, e) for (s, e), length in
            {("a", 0.0): 3, ("a", 0.01): 4, ("b", 0.0): 5, ("b", 0.01): 6}.items()}
    snaps = concat_samples([concat_strains([made[(s, e)][0] for e in (0.0, 0.01)]) for s in "ab"], ["a", "b"])
    ch = chains_dataset(snaps)
    for (s, e), (_, alone) in made.items():
        li, lj = links_of(ch, s, e)
        assert li.size > 0 and np.array_equal(li, alone["link_i"]) and np.array_equal(lj, alone["link_j"])
    with pytest.raises(ValueError, match="link_count sums to .* links, but the table has .*: a .sel/.isel"):
        links_of(ch.sel(sample=["b"]), "b", 0.01)
    with pytest.raises(KeyError, match=r"strain 0\.005 not among the saved strains"):
        links_of(ch, "a", 0.005)
    with pytest.raises(KeyError, match="sample 'c' not in"):
        links_of(ch, "c", 0.0)


def test_chain_parameters_out_of_range_are_refused():
    """The library's own refusals (the CLI's are test_cli's): an angle outside (0, 90) degrees
    (0 admits no link, 90 every one) and chains shorter than two particles."""
    from mesoscales.chains import chains_from_links

    pos = np.array([[0, 0, 0], [0, 0, 2.0], [0, 0, 4.0]])
    i, j = np.array([0, 1]), np.array([1, 2])
    f = np.array([[0, 0, -1.0], [0, 0, -1.0]])
    pt = (pos[i] + pos[j]) / 2
    for angle in (0.0, 90.0, -5.0):
        with pytest.raises(ValueError, match=f"angle_deg = {angle!r} must be in \\(0, 90\\)"):
            find_chains(3, i, j, f, pt, pos, np.ones(3), angle_deg=angle)
    with pytest.raises(ValueError, match="min_length = 1 must be >= 2"):
        chains_from_links(3, i, j, min_length=1)
    assert chains_from_links(3, i, j, min_length=3).tolist() == [0, 0, 0]  # the three-sphere column is one chain
