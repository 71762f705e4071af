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


@pytest.mark.parametrize("rule", ["weighted", "centre"])
def test_wall_group_stiffness(engine_factory, rule):
    """One wall group over two radius bins, with three spheres of 1 mm (bin 1) and one of 3 mm
    (bin 2), the small one overlapping the zlo wall by delta: its wall force is 2 E r_g delta,
    r_g = sum n_t r_t^2 / sum n_t r_t over the bins' geometric-centre radii r_t (DEM model 3,
    "weighted"), or the geometric centre of the group's whole range ("centre", model 2)."""
    from mesoscales.dem.contact import bin_edges, representative_radii

    r, R, delta = 1e-3, 3e-3, 4e-5
    box = np.array([[-1e-2, 1e-2], [-1e-2, 1e-2], [0.0, 2e-2]])
    pos = [[0, 0, r - delta], [-6e-3, -6e-3, 1e-2], [6e-3, -6e-3, 1e-2], [0, 5e-3, 1e-2]]
    eng = engine_factory(pos, [r, r, r, R], box=box, n_types=2, wall_types=1, wall_group_radius=rule)
    e = bin_edges(r, R, 2)
    rt = representative_radii(e)
    rg = (3 * rt[0] ** 2 + rt[1] ** 2) / (3 * rt[0] + rt[1]) if rule == "weighted" else np.sqrt(e[0] * e[2])
    F, K = eng.wall_forces()
    assert K[4] == pytest.approx(2 * E * rg, rel=1e-12)
    assert F[4] == pytest.approx(2 * E * rg * delta, rel=1e-9)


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


def _compress(eng, chunks: int, steps: int) -> None:
    for _ in range(chunks):  # walls close in by 0.2 % of the box per chunk: a violent compression
        d = 0.002 * eng.walls.lengths
        eng.set_walls(eng.walls.lo + d, eng.walls.hi - d)
        eng.run(steps)


def _cloud_engine(cls, growth=0.0, wall_types=2):
    from mesoscales.generate import cloud, radii_uniform

    pk = cloud(radii_uniform(300, 2e-4, 2e-3, seed=3), seed=4, solid_fraction=0.3)
    eng = cls(pk, MaterialConfig(n_types=8, wall_types=wall_types, cundall_damping=0.2), 3000.0)
    eng.set_growth_rate(growth)
    return eng


def _group_count(eng, group: str) -> int:
    eng.lmp.command(f"variable mesocount equal count({group})")
    return int(round(eng.lmp.extract_variable("mesocount")))


@pytest.mark.parametrize("growth, wall_types", [(0.0, 2), (30.0, 2), (0.0, 4)])
def test_near_wall_groups_change_nothing(lammps_available, growth, wall_types):
    """The wall fixes act only on the spheres near a wall (re-assigned every chunk): the trajectory is
    bit-for-bit that of walls acting on every sphere (a sphere outside the shell has no wall contact,
    so no force changes and the summation order is the same), through a violent compression of a
    300-sphere cloud, with and without radius growth; and the shells did leave spheres out. With two
    wall groups each face's fixes act on that face's part of the shell (the six parts cover the
    shell); four wall groups would need more than LAMMPS' 32 groups, so their fixes act on whole
    shells, with the same trajectory."""
    from mesoscales.dem.engine import Engine

    class AllSpheres(Engine):
        wall_shells = False

    shell, full = _cloud_engine(Engine, growth, wall_types), _cloud_engine(AllSpheres, growth, wall_types)
    try:
        for eng in (shell, full):
            _compress(eng, 80, 50)
        assert shell.wall_shells and shell._shell_on.all()
        g = f"{wall_types}"
        assert _group_count(shell, "ws" + g) < _group_count(shell, "wg" + g)
        assert shell.face_groups == (wall_types == 2)
        if shell.face_groups:
            faces = [f"f{name}{g}" for name in ("xlo", "xhi", "ylo", "yhi", "zlo", "zhi")]
            shell.lmp.command(f"group mesounion union {' '.join(faces)}")
            assert _group_count(shell, "mesounion") == _group_count(shell, "ws" + g)
            assert max(_group_count(shell, f) for f in faces) < _group_count(shell, "ws" + g)
        assert np.array_equal(shell.per_atom("x"), full.per_atom("x"))
        assert np.array_equal(shell.wall_forces()[0], full.wall_forces()[0])
        assert (shell.wall_forces()[0] > 0).sum() >= 4  # the walls are loaded
    finally:
        shell.close()
        full.close()


def _lattice_engine(cls):
    """125 spheres (radii 0.7-1 mm, seeded) on a simple cubic lattice of spacing 2 mm, at rest,
    the outer layer's largest spheres touching the walls."""
    g = (np.arange(5) - 2) * 2e-3
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = np.random.default_rng(5).uniform(7e-4, 1e-3, len(pos))
    pk = Packing(pos, r, BOX.copy())
    return cls(pk, MaterialConfig(n_types=8, wall_types=2, cundall_damping=0.2), 3000.0)


def test_kept_shells_change_nothing(lammps_available):
    """Near-wall groups kept over chunks while the summed closure bound stays within a quarter of
    the margin give bit-for-bit the trajectory and wall forces of groups re-assigned before every
    chunk: each sphere outside a shell stays out of every wall's reach either way. A lattice
    squeezed by walls closing in at 0.2 m/s until it buckles (spheres up to ~3 m/s), then at
    0.01 m/s (a quarter of the margin r_min is 0.18 mm; a chunk closes in by 9 um plus the
    fastest sphere's travel): the counts check that the groups were kept for several chunks and
    also re-assigned as the travel added up. (Violent compressions, re-assigned at nearly every
    chunk: test_near_wall_groups_change_nothing.)"""
    from mesoscales.dem.engine import Engine

    class EveryChunk(Engine):
        reuse_shells = False

    kept, every = _lattice_engine(Engine), _lattice_engine(EveryChunk)
    try:
        for eng in (kept, every):
            for k, speed in enumerate([0.2] * 60 + [0.01] * 60):
                d = np.full(3, speed * 50 * eng.dt)
                eng.set_walls(eng.walls.lo + d, eng.walls.hi - d)
                eng.run(50)
                if k == 59:
                    assert (eng.wall_forces()[0] > 0).all()  # every face is loaded
        assert every.shell_assignments == 120
        assert 5 <= kept.shell_assignments <= 80
        assert kept._shell_on.all()
        assert np.array_equal(kept.per_atom("x"), every.per_atom("x"))
        assert np.array_equal(kept.per_atom("v"), every.per_atom("v"))
        assert np.array_equal(kept.wall_forces()[0], every.wall_forces()[0])
    finally:
        kept.close()
        every.close()


@pytest.mark.parametrize("end, outcome", [(-1e-5, "error"), (2.5e-5, "warning")])
def test_a_sphere_outside_the_shells_reaching_a_wall(engine_factory, monkeypatch, caplog, end, outcome):
    """A sphere of radius r_hi (its group's largest) starts just outside the shell (width r_hi + m,
    the margin m patched to 0.1 mm) and flies at the xlo wall, alone, at a speed that ends the chunk
    ``end`` from touching it: within reach of the wall (end < 0) is a DEMError, never a sphere that
    silently passes through a wall; within half the margin switches the shells off with a warning,
    so that from then on every wall fix acts on its whole group."""
    import logging

    from mesoscales.dem.engine import DEMError

    m, steps = 1e-4, 100
    eng = engine_factory([[0, 0, 0], [0, 0, 0]], [5e-4, 1e-3])
    r_hi = eng.edges[-1] * eng.scale
    monkeypatch.setattr(eng, "shell_widths", lambda n, speed, **kw: np.array([r_hi + m]))
    d0 = r_hi + m + 1e-5  # centre to wall: outside the shell
    speed = (d0 - (r_hi + end)) / (steps * eng.dt)
    eng.lmp.commands_list(["group mesofly id 2", f"set atom 2 x {eng.walls.lo[0] + d0:.17g}",
                           f"velocity mesofly set {-speed:.17g} 0 0"])
    if outcome == "error":
        with pytest.raises(DEMError, match="reached a wall from outside"):
            eng.run(steps)
        return
    with caplog.at_level(logging.WARNING, logger="mesoscales.dem.engine"):
        eng.run(steps)
    assert eng.per_atom("x")[1, 0] - eng.walls.lo[0] == pytest.approx(r_hi + end, rel=1e-9)
    assert not eng.wall_shells and "act on whole wall groups" in caplog.text
    assert _group_count(eng, "ws1") == 2 and _group_count(eng, "fxlo1") == 2
    eng.run(2 * steps)  # it now hits the wall and comes back
    assert eng.per_atom("v")[1, 0] > 0


def test_store_force_readout_equals_the_wall_fixes_contacts(lammps_available):
    """The face forces and wall contacts read from the two ``fix store/force`` around the wall fixes
    equal what the fixes themselves report with their ``contacts`` output (the readout used before;
    LAMMPS' own per-contact numbers), after a violent compression that loads every face and puts
    spheres on edges (two faces at once): forces to 1e-12 of the largest, the same contacts (also
    those whose force the damping limit cut to exactly 0), the same stiffness sums."""
    from mesoscales.dem.engine import Engine, wall_fix_command

    eng = _cloud_engine(Engine)
    try:
        _compress(eng, 100, 50)
        kw = eng.wall_stiffness()
        # the same fixes again, with contacts, in the same place between wfa and wfb
        eng.lmp.commands_list([f"unfix {fid}" for fid, _ in eng._wall_fixes] + ["unfix wfb"])
        for fid, _ in eng._wall_fixes:
            g = int(fid[4:])
            eng.lmp.command(wall_fix_command(fid, f"ws{g}", kw[g - 1], eng.mat.restitution, f"R{fid[1:4]}") + " contacts")
        eng.lmp.command("fix wfb all store/force")
        eng._define_damping()  # last, as in the engine
        eng._needs_setup = True
        eng.run(1)
        ids, per_face = eng.wall_contacts_raw()
        F, K = eng.wall_forces()
        nl = eng.nlocal()
        F_scale = np.abs(F).max()
        F_fix, K_fix = np.zeros(6), np.zeros(6)
        on_fix = [np.zeros(nl, bool) for _ in range(6)]
        zero_force = 0
        for fid, f in eng._wall_fixes:
            arr = np.asarray(eng.lmp.numpy.extract_fix(fid, eng.K.STYLE_ATOM, eng.K.TYPE_ARRAY))[:nl]
            # touching spheres whose force limit_damping cut to exactly 0 count too (in the servo's
            # stiffness sum), as they did with the fixes' contacts
            zero_force += int(((arr[:, 0] != 0) & ~(arr[:, 1:4] != 0).any(1)).sum())
            on = arr[:, 0] != 0
            a, side = divmod(f, 2)
            F_fix[f] += (1 if side == 0 else -1) * arr[on, 1 + a].sum()
            K_fix[f] += kw[int(fid[4:]) - 1] * on.sum()
            on_fix[f] |= on
            mine = per_face[f][1]
            assert np.allclose(mine[on, 1:7], arr[on, 1:7], rtol=0, atol=1e-12 * F_scale)
        assert (F_fix > 0).sum() >= 4
        assert zero_force > 0  # the violent compression has some
        assert F == pytest.approx(F_fix, rel=1e-12, abs=1e-12 * F_fix.max())
        assert K == pytest.approx(K_fix, rel=1e-12)  # the same contacts, summed in another order
        for f in range(6):
            assert np.array_equal(per_face[f][1][:, 0] != 0, on_fix[f])
        touching = np.array([c[1][:, 0] != 0 for c in per_face])  # (face, sphere)
        assert touching.sum() > touching.any(axis=0).sum()  # some spheres sit on two faces
    finally:
        eng.close()


def test_neighbor_skin_changes_the_cost_not_the_contacts(lammps_available):
    """The neighbour skin (``skin_factor`` x r_min, ``triaxial.neighbor_skin``; the skin of
    LAMMPS' ``neighbor`` command) changes no contact: through the violent compression of a
    300-sphere cloud (4000 steps, some spheres moving 34 r_min), a skin of 0.05 r_min (a list
    rebuilt every few steps) and one of 1.0 r_min (pairs 20x further apart carried along) give
    the same positions and wall forces up to roundoff (measured: 1e-14 r_min on an AMD EPYC,
    2.6e-12 r_min on an Intel Xeon, whose LAMMPS build rounds differently and the compression
    amplifies it; 0.05 and 0.2 bit for bit). A missed pair would shift the positions by an
    overlap (~1e-3 r_min and more, amplified by the compression), not by the 1e-9 r_min allowed
    here for the reordered sums."""
    from mesoscales.dem.engine import Engine
    from mesoscales.generate import cloud, radii_uniform

    pk = cloud(radii_uniform(300, 2e-4, 2e-3, seed=3), seed=4, solid_fraction=0.3)
    mat = MaterialConfig(n_types=8, wall_types=2, cundall_damping=0.2)
    thin, thick = Engine(pk, mat, 3000.0, skin_factor=0.05), Engine(pk, mat, 3000.0, skin_factor=1.0)
    try:
        assert thin.skin == pytest.approx(0.05 * 2e-4, rel=0.02)  # r_min of the drawn radii ~ 2e-4
        assert thick.skin / thin.skin == pytest.approx(20.0, rel=1e-12)
        for eng in (thin, thick):
            _compress(eng, 80, 50)
        fa, fb = thin.wall_forces()[0], thick.wall_forces()[0]
        assert (fa > 0).sum() >= 4  # the walls are loaded
        assert np.abs(thin.per_atom("x") - thick.per_atom("x")).max() < 1e-9 * 2e-4
        assert np.abs(fa - fb).max() < 1e-10 * np.abs(fa).max()
    finally:
        thin.close()
        thick.close()


def _frozen_pair(engine_factory, velocity, steps=10, **mat):
    """Two r = 1 mm spheres overlapping by 0.1 mm under fix freeze (no force moves them), the top
    one moving at ``velocity``: its contact after ``steps`` steps and the overlap then."""
    r, delta = 1e-3, 1e-4
    eng = engine_factory([[0, 0, 0], [0, 0, 2 * r - delta]], [r, r], **mat)
    eng.lmp.commands_list(["fix hold all freeze", "group top id 2", "velocity top set {} {} {}".format(*velocity)])
    eng.run(steps)
    p = eng.per_atom("x")
    return eng.contacts(), 2 * r - (p[1, 2] - p[0, 2]), p[1] - [0, 0, 2 * r - delta]


def test_normal_damping_coefficient(engine_factory):
    """The top sphere pressed in at v: F_n = k_n delta + eta_n v with LAMMPS' hooke + coeff_restitution
    eta_n = 2 sqrt(m_eff k_n) (-ln e) / sqrt(pi^2 + ln^2 e); a sphere in a fix freeze group counts as
    infinitely heavy (pair granular), so m_eff is the other sphere's mass m, not m/2. 1e-6: round-off."""
    r, e, v = 1e-3, 0.5, 0.05
    c, delta, _ = _frozen_pair(engine_factory, (0, 0, -v), restitution=e)
    m = 3000.0 * 4 / 3 * np.pi * r**3
    eta_n = 2 * math.sqrt(m * E * r) * -math.log(e) / math.sqrt(math.pi**2 + math.log(e) ** 2)
    assert -c.normal_force[0][2] - E * r * delta == pytest.approx(eta_n * v, rel=1e-6)


def test_tangential_damping_ratio(engine_factory):
    """A sticking contact sheared at a constant tangential velocity v: F_t = k_t xi + x eta_n v, with
    x = material.tangential_damping, xi the top sphere's displacement and eta_n the normal damping
    coefficient measured the same way (test above). 1e-6: round-off of forces ~0.1 N."""
    r, e, v = 1e-3, 0.5, 0.05
    c, delta, _ = _frozen_pair(engine_factory, (0, 0, -v), restitution=e)
    eta_n = (-c.normal_force[0][2] - E * r * delta) / v
    for x in (0.0, 0.5, 1.0):
        c, _, xi = _frozen_pair(engine_factory, (v, 0, 0), restitution=e, tangential_damping=x)
        ft = c.tangential_force[0]
        assert np.linalg.norm(ft) < math.tan(math.radians(35)) * np.linalg.norm(c.normal_force[0])  # sticking
        # on the bottom sphere, along +x (the top one drags it)
        assert ft[0] == pytest.approx(0.42 * E * r * xi[0] + x * eta_n * v, rel=1e-6)


def _spun_pair(engine_factory, omega, steps, **mat):
    """Two r = 1 mm spheres overlapping by 1 um, frictionless (friction_deg 0: no tangential
    torque), the bottom one frozen, the top one held in place by fix setforce (its torque left
    free) and spun at ``omega`` [rad/s] about x: its angular velocity vector after each of ``steps``."""
    r, delta = 1e-3, 1e-6
    eng = engine_factory([[0, 0, 0], [0, 0, 2 * r - delta]], [r, r], friction_deg=0.0, **mat)
    eng.lmp.commands_list(["group bottom id 1", "group top id 2", "fix hold bottom freeze",
                           "fix pin top setforce 0 0 0", f"set atom 2 omega {omega:.17g} 0 0"])
    out = []
    for n in steps:
        eng.run(n)
        out.append(eng.per_atom("omega")[1])
    return eng, np.array(out)


def test_rolling_resistance_torque(engine_factory):
    """material.rolling_friction mu_r (LAMMPS rolling sds): once the rolling spring has slipped, the
    rolling resistance is mu_r F_n at the effective radius r_eff = r / 2, a constant torque, so a
    sphere spun on a frozen one (no friction, no normal motion: F_n = k_n delta = E r delta) loses
    spin at the constant rate mu_r E r delta (r / 2) / (2/5 m r^2) (3.5e6 rad/s^2 here). Measured
    as |omega(20 steps) - omega(200 steps)| / (180 dt), after the spring's slip (k_r = 0.42 k_n
    loads to the limit within 2 steps at this spin) and before the spin stops; 1e-6: round-off,
    the torque being constant there. (LAMMPS tilts that torque 0.6 deg off -x towards -y here;
    only its magnitude is checked.) Without it (0, the default) the spin stays as it was to the
    last bit: the law then has no rolling term."""
    r, delta, w0, mu_r = 1e-3, 1e-6, 2000.0, 0.1
    m = 3000.0 * 4 / 3 * np.pi * r**3
    alpha = mu_r * E * r * delta * (r / 2) / (0.4 * m * r**2)
    eng, w = _spun_pair(engine_factory, w0, [20, 180], rolling_friction=mu_r)
    assert 0 < w[1][0] < w[0][0] < w0  # slowing, and still spinning the same way
    assert np.linalg.norm(w[0] - w[1]) / (180 * eng.dt) == pytest.approx(alpha, rel=1e-6)
    _, w = _spun_pair(engine_factory, w0, [20, 180])
    assert np.all(w == [w0, 0, 0])


@pytest.mark.parametrize("e", [0.1, 0.5, 0.9])
@pytest.mark.parametrize("timestep_factor, tol", [(0.3, 0.01), (0.03, 0.003)])
def test_restitution_of_a_head_on_collision(lammps_available, e, timestep_factor, tol):
    """Two equal spheres colliding head on rebound at the restitution of a linear spring-dashpot whose
    force is cut at zero (limit_damping: no attraction), which is above the nominal e: the force
    k delta + eta delta' vanishes at omega_d t* = atan2(-2 zeta sqrt(1 - zeta^2), 1 - 2 zeta^2) (mod pi),
    before the overlap does, and the spheres leave at delta'(t*) (0.55 for e = 0.5, 0.25 for 0.1).
    At the runs' time step (factor 0.3) a contact lasts ~10 steps and the rebound is up to 0.008
    off (velocity Verlet's half-step velocities in the damping force, the cut found a step late);
    the error falls ~linearly with the step (0.002 at 0.03), so the tolerance is set per step."""
    from mesoscales.dem.engine import Engine

    r, v = 1e-3, 0.1
    mat = MaterialConfig(cundall_damping=0.0, n_types=4, wall_types=1, restitution=e)
    with Engine(Packing(np.array([[0, 0, -1.01 * r], [0, 0, 1.01 * r]]), np.array([r, r]), BOX), mat, 3000.0,
                timestep_factor=timestep_factor) as eng:
        eng.lmp.commands_list(["group a id 1", "group b id 2", f"velocity a set 0 0 {v}", f"velocity b set 0 0 {-v}"])
        eng.run(round(900 / timestep_factor))
        vz = eng.per_atom("v")[:, 2]
        assert eng.contacts().n == 0
    zeta = -math.log(e) / math.sqrt(math.pi**2 + math.log(e) ** 2)
    s = math.sqrt(1 - zeta**2)
    phase = math.atan2(-2 * zeta * s, 1 - 2 * zeta**2) % math.pi  # omega_d t*, in (pi/2, pi)
    want = -math.exp(-zeta / s * phase) * (math.cos(phase) - zeta / s * math.sin(phase))
    assert (vz[1] - vz[0]) / (2 * v) == pytest.approx(want, abs=tol)
    if e < 0.5:
        assert abs((vz[1] - vz[0]) / (2 * v) - e) > 10 * tol  # the nominal e is not what comes out


@pytest.mark.parametrize("frame, factor", [("absolute", 1 - 0.2), ("affine", 1 + 0.2)])
def test_cundall_damping_frames(engine_factory, frame, factor):
    """One free sphere under a constant force -F z (fix addforce, before the damping), moving down at
    1 m/s between z walls that move at u_lo = 0 and u_hi = -4 m/s: the affine velocity at mid-height
    is -2 m/s. Absolute frame (fix damping/cundall): f v > 0, so the force is cut to (1 - g) F;
    affine frame: f (v - v_a) < 0, so it is raised to (1 + g) F. After one velocity-Verlet step
    the velocity has changed by dt (1 -+ g) F / m exactly (1e-9: round-off on 1 m/s)."""
    r, g, F = 1e-3, 0.2, 1e-3
    box = np.array([[-5e-3, 5e-3], [-5e-3, 5e-3], [0.0, 1e-2]])
    eng = engine_factory([[0, 0, 5e-3]], [r], box=box, cundall_damping=g)
    eng.lmp.commands_list(["fix push all addforce 0 0 %.17g" % -F, "velocity all set 0 0 -1"])
    eng._define_damping()  # again after the push: the damping sees the whole force
    with pytest.raises(ValueError, match="damping frame 'relative' must be one of 'absolute', 'affine'"):
        eng.set_damping_frame("relative")
    eng.set_damping_frame(frame)
    dt = eng.dt
    eng.set_walls(eng.walls.lo, eng.walls.hi + [0, 0, -4.0 * dt])
    eng.run(1)
    m = 3000.0 * 4 / 3 * np.pi * r**3
    assert eng.per_atom("v")[0] == pytest.approx([0, 0, -1 - dt * factor * F / m], rel=1e-9, abs=1e-12)


def test_affine_damping_formula(lammps_available):
    """The affine frame's damping force, read from LAMMPS' atom-style variables after walls moved
    inwards at six different speeds, against the same formula in numpy on the state LAMMPS holds
    (forces, velocities, positions; the walls' planes and speeds): -g f s, s = sign of f (v - v_a)
    with v_a linear between each pair of walls. Exact up to round-off; with the walls at rest the
    affine frame is the absolute one (fix damping/cundall), to round-off over 200 steps."""
    from mesoscales.dem.engine import Engine

    eng = _cloud_engine(Engine, growth=40.0)
    ref = _cloud_engine(Engine, growth=40.0)
    try:
        eng.set_damping_frame("affine")
        for e in (eng, ref):
            e.run(200)  # walls at rest, radii growing
        assert eng.per_atom("x") == pytest.approx(ref.per_atom("x"), rel=0, abs=1e-12)
        assert eng.per_atom("v") == pytest.approx(ref.per_atom("v"), rel=1e-6, abs=1e-9)
        d = np.array([1.0, 2.0, 3.0, 1.5, 2.5, 0.5]) * 1e-3 * eng.walls.lengths.repeat(2)
        eng.set_walls(eng.walls.lo + d[0::2], eng.walls.hi - d[1::2])
        eng.run(100)
        L = eng.lmp
        x, v, f = (eng.per_atom(k) for k in ("x", "v", "f"))
        g = eng.mat.cundall_damping
        flipped = 0
        for a, k in enumerate("xyz"):
            plo, phi = eng.walls.lo[a], eng.walls.hi[a]  # the planes now (the chunk's end)
            ulo, uhi = L.extract_variable(f"u_{k}lo"), L.extract_variable(f"u_{k}hi")
            assert (ulo, uhi) == pytest.approx((d[2 * a] / (100 * eng.dt), -d[2 * a + 1] / (100 * eng.dt)))
            va = ulo + (uhi - ulo) * (x[:, a] - plo) / (phi - plo)
            s = np.where(f[:, a] * (v[:, a] - va) >= 0, 1.0, -1.0)
            flipped += int((s != np.where(f[:, a] * v[:, a] >= 0, 1.0, -1.0)).sum())
            got = L.numpy.extract_variable(f"md{k}", vartype=1)[np.argsort(eng.ids())]
            assert got == pytest.approx(-g * f[:, a] * s, rel=1e-9, abs=1e-15 * np.abs(f).max())
        assert flipped > 0  # the frames differ somewhere in this state: the check is not of the absolute one
    finally:
        eng.close()
        ref.close()


def test_a_sphere_beyond_the_walls_is_lost_particles(engine_factory):
    """A sphere whose centre is beyond a wall by more than its radius (put there by hand, as a
    sphere shot through a soft wall would be) makes the next measure a DEMError naming the lost
    particles, not a stress from an emptied box; inside again, the same measure is fine."""
    from mesoscales import config
    from mesoscales.dem.engine import DEMError
    from mesoscales.dem.protocol import measure

    cfg = config.load("ci")
    r = 1e-3
    eng = engine_factory([[-2e-3, 0, 0], [2e-3, 0, 0], [0, 2e-3, 0], [0, 0, 2e-3]], [r] * 4)
    assert measure(eng, cfg, full=True).void_ratio > 0
    eng.lmp.command(f"set atom 4 z {float(BOX[2, 1]) + 1.5 * r:.9g}")
    with pytest.raises(DEMError, match="lost particles: 1 sphere centres escaped through the walls"):
        measure(eng, cfg)
    eng.lmp.command("set atom 4 z 0.002")
    assert np.isfinite(measure(eng, cfg).void_ratio)
