"""benchmarks/creep_hold.py: its time grid and fit, the layers' stresses, the displacement profiles
and the chain counts on exact inputs (a uniformly stressed cubic lattice, a sphere between two
walls, a uniform strain, hand-made chained sets); on a 300-sphere periodic cell, that its shear is
protocol.triaxial's own test and that its hold holds the axial strain; on a 300-sphere walled
sample, that the layers add up to the walls' stress at rest."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import creep_hold as ch  # noqa: E402


def test_hold_times_are_log_spaced_and_end_at_the_hold_time():
    t = ch.hold_times(1.0, first=1e-3, per_decade=8)
    assert t[0] == pytest.approx(1e-3) and t[-1] == 1.0
    assert np.all(np.diff(t) > 0)
    assert t.size == 3 * 8 + 1  # three decades, 8 per decade, the end included
    assert np.diff(np.log10(t)) == pytest.approx(np.full(t.size - 1, 1 / 8))


def test_relaxation_slope_of_a_log_law_and_too_few_points():
    """y = a + b log10(t) gives b exactly (per decade), whatever lies before the fit range; with
    fewer than 3 points in it, NaN (the summary reports it, nothing is fitted)."""
    t = ch.hold_times(0.5)
    y = 3.0 - 1.7 * np.log10(t)
    y[t < ch.FIT_FROM_S] += 50.0  # the inertial transient is outside the fit
    assert ch.relaxation_slope(t, y) == pytest.approx(-1.7, rel=1e-12)
    assert np.isnan(ch.relaxation_slope(t[t < 0.012], y[t < 0.012]))


def test_q_of_principal_stresses():
    # triaxial state: q = |s_z - s_x|; isotropic: 0
    assert ch.q_of(np.array([1e5, 1e5, 1.6e5])) == pytest.approx(6e4)
    assert ch.q_of(np.full(3, 2e5)) == 0.0


def test_shear_is_the_triaxial_test_and_the_hold_holds(periodic_study):
    """The shear phase reproduces protocol.triaxial's q bit for bit at every log point both make
    (the same chunks, the same set-up runs at the snapshot marks: a loop that skips those differs
    at 1e-7 already), so the hold starts from the test's own state; during the hold the cell's z
    length does not move at all and the lateral stresses stay servo-held (within 2 %: the periodic
    servo's error in a 300-sphere cell)."""
    from mesoscales.config import load
    from mesoscales.dem.protocol import triaxial
    from mesoscales.io import read_packing_text

    out, _ = periodic_study
    pk = read_packing_text(out / "prepared_loose.txt")
    cfg = load("ci_periodic", overrides={"triaxial.strain": 0.006, "triaxial.snapshot_every": 0.003})
    res = triaxial(pk, cfg)
    run = ch.one_run(pk, cfg, 0.006, 0.002)
    ea, qa = res.records["axial_strain"], res.records["deviatoric_stress"]
    eb, qb = np.array(run["shear"]["axial_strain"]), np.array(run["shear"]["q"])
    common = np.isin(ea, eb)
    assert common.sum() == eb.size >= 4
    assert np.array_equal(qa[common], qb)
    h = {k: np.array(v) for k, v in run["hold"].items()}
    assert np.ptp(h["axial_strain"]) == 0.0 and h["axial_strain"][0] == eb[-1]
    assert h["time"][0] == 0.0 and h["time"][-1] == pytest.approx(0.002, abs=run["dt"])
    assert np.all(np.diff(h["time"]) > 0)
    assert np.abs(h["lateral_stress_error"]).max() < 0.02
    s = ch.summary(run)
    # the hold's first record follows the snapshot mark's set-up run, which refreshes the ghosts'
    # velocities in the damping forces (0.1 % of q here)
    assert s["q_start_kpa"] == h["q"][0] / 1e3 == pytest.approx(qb[-1] / 1e3, rel=5e-3)
    assert np.isfinite(s["q_change_pct"]) and np.isnan(s["q_pct_per_decade"])  # 2 ms: nothing to fit


def test_a_label_keeps_one_setting(tmp_path, monkeypatch):
    """Runs under one label share their settings: another hold time under it is an error naming
    --label; a later note is added without touching the runs."""
    monkeypatch.setattr(ch, "OUT", tmp_path)
    monkeypatch.setattr(ch, "JSON", tmp_path / "creep_hold.json")
    meta = {"packing": "p.txt", "preset": "periodic", "overrides": [], "hold_strain": 0.02, "hold_time_s": 1.0,
            "jitter": 1e-9, "note": "", "compare": ""}
    ch._update("L", 0, {"summary": {}}, meta)
    with pytest.raises(SystemExit, match="--label 'L' holds runs of other settings"):
        ch._update("L", 1, {"summary": {}}, {**meta, "hold_time_s": 0.5})
    res = ch._update("L", 0, None, {**meta, "note": "prepared so"})
    assert res["labels"]["L"]["note"] == "prepared so" and list(res["labels"]["L"]["runs"]) == ["0"]
    assert ch._update("L", 0, None, meta)["labels"]["L"]["note"] == "prepared so"  # an empty note keeps it


def test_several_holds_resume_the_shear_between_them(periodic_study):
    """Holds at 0.3 % and 0.6 %: the first is the single hold at 0.3 % (same trajectory up to it,
    same q at its start and end), the shear goes on after it to 0.6 %, and each hold keeps its
    own axial strain fixed."""
    from mesoscales.config import load
    from mesoscales.io import read_packing_text

    out, _ = periodic_study
    pk = read_packing_text(out / "prepared_loose.txt")
    cfg = load("ci_periodic", overrides={"triaxial.snapshot_every": 0.003})
    one = ch.one_run(pk, cfg, 0.003, 0.001)
    two = ch.one_run(pk, cfg, [0.006, 0.003], 0.001)
    assert two["hold"]["q"] == one["hold"]["q"]
    (later,) = two["later_holds"]
    assert np.ptp(later["axial_strain"]) == 0.0 and later["axial_strain"][0] == pytest.approx(0.006, abs=1e-4)
    assert max(two["shear"]["axial_strain"]) == later["axial_strain"][0] > one["hold"]["axial_strain"][0]
    s = ch.summary(two)
    assert s["holds_at_strain"] == [two["hold"]["axial_strain"][0], later["axial_strain"][0]]
    assert s["holds_q_end_kpa"] == [two["hold"]["q"][-1] / 1e3, later["q"][-1] / 1e3]


def test_chains_at_the_start_and_end_of_a_hold(periodic_study):
    """With chains=True each hold carries the force-chain statistics of its start and end
    (mesoscales.chains on the engine's own contact table): fractions within [0, 1], the chained
    particles at least 3 per chain, and the summary lists them per hold; with the fraction of the
    spheres chained at a hold's start still chained at its end, and (from the second hold on)
    at the last hold's start still chained at this one's."""
    from mesoscales.config import load
    from mesoscales.io import read_packing_text

    out, _ = periodic_study
    pk = read_packing_text(out / "prepared_dense.txt")
    cfg = load("ci_periodic", overrides={"triaxial.snapshot_every": 0.003})
    run = ch.one_run(pk, cfg, [0.003, 0.006], 0.001, chains=True)
    holds = [run["hold"], *run["later_holds"]]
    for when in ("start", "end"):
        c = run["hold"][f"chains_{when}"]
        assert 0.0 < c["chained_fraction"] < 1.0 and c["mean_chain_length"] >= 3
    s = ch.summary(run)
    assert s["holds_chained_fraction_end"] == [h["chains_end"]["chained_fraction"] for h in holds]
    assert all(0.0 <= k <= 1.0 for k in s["holds_chained_kept_at_rest"])
    assert np.isnan(s["holds_chained_kept_since_previous"][0]) and 0.0 <= s["holds_chained_kept_since_previous"][1] <= 1.0
    for when in ("start", "end"):  # survival over the two holds: 1 at the first, then at most what was kept
        surv = s[f"chain_survival_{when}"]
        assert surv[0] == 1.0 and 0.0 <= surv[1] <= 1.0
    assert s["chain_survival_start"][1] == s["holds_chained_kept_since_previous"][1]


def test_chain_survival_counts_the_spheres_chained_at_every_strain_so_far():
    """Four spheres chained first: one leaves at the second strain, one at the third (and comes
    back: a lifespan ends at the first loss), two stay; one chained later only does not count."""
    chained = np.array([[1, 1, 1, 1, 0],  # rows: strains; columns: spheres
                        [1, 0, 1, 1, 1],
                        [1, 0, 0, 1, 1],
                        [1, 0, 1, 1, 1]], bool)
    assert ch.chain_survival(chained, np.array([0.01, 0.015, 0.02, 0.025])).tolist() == [1.0, 0.75, 0.5, 0.5]
    assert np.isnan(ch.chain_survival(np.zeros((3, 4), bool), np.array([0.0, 0.1, 0.2]))).all()


def test_kept_counts_the_chained_spheres_that_stay_chained():
    before = np.array([True, True, True, True, False, False])
    after = np.array([True, False, True, False, True, False])
    assert ch.kept(before, after) == 0.5  # 2 of the 4 chained before; the newly chained one does not count
    assert ch.kept(before, before) == 1.0 and np.isnan(ch.kept(np.zeros(6, bool), after))


def _cubic_lattice(n: int, d: float, fz_over_fx: float):
    """n^3 spheres of diameter d on a simple cubic lattice in a box of edge n d (touching the
    walls), every contact along x and y carrying a compressive force 1 N and along z fz_over_fx N,
    the wall contacts too: each sphere is in equilibrium, and the exact stress everywhere is
    diag(1, 1, fz_over_fx) / d^2."""
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = (g + 0.5) * d
    idx = np.arange(n**3).reshape(n, n, n)
    mag = np.array([1.0, 1.0, fz_over_fx])
    i, j, force, point = [], [], [], []
    for a in range(3):
        e = np.eye(3)[a]
        lo = np.take(idx, np.arange(n - 1), axis=a).ravel()
        hi = np.take(idx, np.arange(1, n), axis=a).ravel()
        i.append(lo), j.append(hi)  # pair contact: the force on i (the lower) from j pushes it down
        force.append(np.tile(-mag[a] * e, (lo.size, 1)))
        point.append(pos[lo] + 0.5 * d * e)
        for side, face in ((0, np.take(idx, 0, axis=a).ravel()), (1, np.take(idx, n - 1, axis=a).ravel())):
            i.append(face), j.append(np.full(face.size, -1 - (2 * a + side)))
            sign = 1.0 if side == 0 else -1.0
            force.append(np.tile(sign * mag[a] * e, (face.size, 1)))
            point.append(pos[face] - sign * 0.5 * d * e)
    box = np.array([[0.0, n * d]] * 3)
    return (np.concatenate(i), np.concatenate(j), np.concatenate(force), np.concatenate(point), pos,
            np.full(n**3, d / 2), box)


def test_layer_stress_of_a_uniformly_stressed_cubic_lattice():
    """Every layer of a cubic lattice under a uniform stress (the wall contacts included) has that
    stress exactly: the layers by centre distance 0-1, 1-2, 2+ diameters hold 6^3 - 4^3, 4^3 - 2^3
    and 2^3 spheres, their volumes are the box's shells (exact), and their sum is the box. Round-off
    only: the tolerance is 1e-12."""
    d = 2e-3
    i, j, f, pt, pos, rad, box = _cubic_lattice(6, d, 1.6)
    res = ch.layer_stress(i, j, f, pt, pos, rad, box, np.array([0, 1, 2, np.inf]) * d)
    assert res["count"].tolist() == [6**3 - 4**3, 4**3 - 2**3, 2**3]
    L = 6 * d
    assert res["volume"] == pytest.approx([L**3 - (4 * d) ** 3, (4 * d) ** 3 - (2 * d) ** 3, (2 * d) ** 3], rel=1e-12)
    expect = np.diag([1.0, 1.0, 1.6]) / d**2
    for s in res["sigma"]:
        assert s == pytest.approx(expect, rel=1e-12, abs=1e-9 / d**2)
    assert ch.q_of(np.diagonal(res["sigma"][0])) == pytest.approx(0.6 / d**2, rel=1e-12)


def test_layer_stress_of_a_sphere_between_two_walls_is_the_wall_stress():
    """One sphere pressed by two z walls with 3 N each, in a box of section 4 mm x 5 mm: the
    whole box's mean stress (one layer) is 3 N / 20 mm^2 along z and nothing else; a finite last
    bound leaves the spheres beyond it out, and bad bounds are an error naming them."""
    r = 1e-3
    box = np.array([[-2e-3, 2e-3], [-2.5e-3, 2.5e-3], [-0.99 * r, 0.99 * r]])
    i, j = np.array([0, 0]), np.array([-5, -6])
    f = np.array([[0, 0, 3.0], [0, 0, -3.0]])
    pt = np.array([[0, 0, -0.99 * r], [0, 0, 0.99 * r]])
    pos, rad = np.zeros((1, 3)), np.array([r])
    res = ch.layer_stress(i, j, f, pt, pos, rad, box, np.array([0, np.inf]))
    assert res["sigma"][0] == pytest.approx(np.diag([0, 0, 3.0 / 20e-6]), abs=1e-6)
    res = ch.layer_stress(i, j, f, pt, pos, rad, box, np.array([0.0, 0.5 * r]))  # the centre lies at 0.99 r
    assert res["count"].tolist() == [0] and np.all(res["sigma"] == 0)
    with pytest.raises(ValueError, match="edges"):
        ch.layer_stress(i, j, f, pt, pos, rad, box, np.array([0.1, 1.0]))


def test_column_shells_and_bad_bounds():
    """By the lateral faces only (column shells), the lattice's spheres at 0-1 diameters from x or
    y are the 6^2 - 4^2 columns of 6 each, their volume the box less the 4d x 4d x 6d column; bad
    bounds are an error naming them."""
    d = 1e-3
    i, j, f, pt, pos, rad, box = _cubic_lattice(6, d, 1.6)
    k, vol = ch.layer_index(pos, box, np.array([0, 1, np.inf]) * d, axes=(0, 1))
    assert np.bincount(k).tolist() == [(36 - 16) * 6, 16 * 6]
    assert vol == pytest.approx([(6 * d) ** 3 - 16 * d**2 * 6 * d, 16 * d**2 * 6 * d], rel=1e-12)
    res = ch.layer_stress(i, j, f, pt, pos, rad, box, np.array([0, 1, np.inf]) * d, axes=(0, 1))
    for s in res["sigma"]:
        assert s == pytest.approx(np.diag([1.0, 1.0, 1.6]) / d**2, rel=1e-12, abs=1e-9 / d**2)
    for bad in ([0.1, 1.0], [0.0], [0.0, 2.0, 1.0]):
        with pytest.raises(ValueError, match="edges"):
            ch.layer_index(pos, box, np.array(bad))


def test_nonaffine_displacement_leaves_out_the_walls_motion():
    """Spheres carried by a box stretched 1 % along z and shifted 0.1 mm along x move by nothing
    non-affine; a sphere moved 2 um beyond that moves by exactly 2 um (to round-off of the 2 cm
    coordinates: 1e-15 m)."""
    box0 = np.array([[0.0, 1e-2], [0.0, 1e-2], [0.0, 2e-2]])
    box1 = box0 + np.array([[1e-4, 1e-4], [0, 0], [0, 2e-4]])
    x0 = np.random.default_rng(0).uniform(0, 1e-2, (50, 3)) * [1, 1, 2]
    x1 = box1[:, 0] + (x0 - box0[:, 0]) * (box1[:, 1] - box1[:, 0]) / (box0[:, 1] - box0[:, 0])
    assert np.abs(ch.nonaffine_displacement(x0, box0, x1, box1)).max() < 1e-15
    x1[7, 1] += 2e-6
    u = ch.nonaffine_displacement(x0, box0, x1, box1)
    assert u[7] == pytest.approx([0, 2e-6, 0], abs=1e-15) and np.abs(np.delete(u, 7, 0)).max() < 1e-15


def test_slab_profile_of_a_uniform_strain():
    """Spheres displaced by u_z = 1e-3 (z - z_mid), a uniform strain of 1e-3 about the middle of
    a 2 cm tall box: the mean u_z per slab is 1e-3 times its spheres' mean z less z_mid (exact
    for any spheres), its differences over those of the mean z exactly 1e-3, and over the
    nominal slab spacing 1e-3 within 5 sd of the slab means' scatter (a mean of 200 uniform
    centres in a 2 mm slab: sd 0.041 mm, 2.9 % of the spacing for a difference); u_x, u_y
    nothing; an empty slab NaN."""
    box = np.array([[0.0, 1e-2], [0.0, 1e-2], [0.0, 2e-2]])
    x0 = np.random.default_rng(1).uniform(0, 1, (2000, 3)) * box[:, 1]
    u = np.zeros_like(x0)
    u[:, 2] = 1e-3 * (x0[:, 2] - 1e-2)
    prof = ch.slab_profile(x0, box, u)
    k = np.clip((x0[:, 2] / 2e-2 * ch.N_SLAB).astype(int), 0, ch.N_SLAB - 1)
    zbar = np.array([x0[k == s, 2].mean() for s in range(ch.N_SLAB)])
    assert prof[2] == pytest.approx(1e-3 * (zbar - 1e-2), rel=1e-12, abs=1e-20)
    assert np.diff(prof[2]) / np.diff(zbar) == pytest.approx(np.full(ch.N_SLAB - 1, 1e-3), rel=1e-9)
    assert np.diff(prof[2]) / 2e-3 == pytest.approx(np.full(ch.N_SLAB - 1, 1e-3), rel=0.15)
    assert np.abs(prof[:2]).max() == 0.0
    assert np.isnan(ch.slab_profile(x0[:1], box, u[:1])[2, 5])


def test_profile_strains_of_a_uniform_strain_and_of_end_layers_giving_way():
    """A uniform strain (u = eps (x - x_mid) per axis, slabs of width w) gives it both in the
    middle and at the ends; the two end slabs each moving 0.1 w toward an unmoved middle (their
    gaps to it shortening by 0.1 w) give 0 in the middle and -0.1 at the ends."""
    n, w = 10, np.array([2.0, 2.0, 5.0])
    centre = (np.arange(n) + 0.5 - n / 2) * w[:, None]
    eps = np.array([3e-4, 3e-4, -2e-4])
    st = ch.profile_strains(eps[:, None] * centre, w)
    assert st["middle"] == pytest.approx(eps, rel=1e-12) and st["ends"] == pytest.approx(eps, rel=1e-12)
    u = np.zeros((3, n))
    u[2, 0], u[2, -1] = 0.1 * w[2], -0.1 * w[2]
    st = ch.profile_strains(u, w)
    assert st["middle"][2] == 0.0 and st["ends"][2] == pytest.approx(-0.1, rel=1e-12)


def test_layers_of_a_walled_hold_add_up_to_the_walls_stress(ci_study):
    """A walled 300-sphere sample (the ci preset's loose one) held at 0.3 %: at the hold's end, at
    rest, the layers' stresses summed over the box (the contacts' Love-Weber moments, walls
    included) give the q the walls measure, to 1 % (what is left is the spheres' residual
    out-of-balance force after 5 ms at rest); in motion, at the start, the same to 10 % (the
    accelerating spheres' inertia and damping forces, left out of a static sum, are a few % of
    it at 5 /s); chains are recorded in a walled sample too, with its wall contacts."""
    from mesoscales.config import load
    from mesoscales.io import read_packing_text

    out, _ = ci_study
    pk = read_packing_text(out / "prepared_loose.txt")
    cfg = load("ci", overrides={"triaxial.snapshot_every": 0.003})
    run = ch.one_run(pk, cfg, 0.003, 0.005, layers=True, chains=True)
    h = run["hold"]
    assert h["layers_end"]["q_whole"] == pytest.approx(h["q"][-1], rel=0.01)
    assert h["layers_start"]["q_whole"] == pytest.approx(h["q"][0], rel=0.1)
    assert sum(h["layers_end"]["count"]) == pk.n
    assert 0.0 < h["chains_end"]["chained_fraction"] < 1.0
    s = ch.summary(run)
    assert s["holds_q_whole_end_kpa"] == [h["layers_end"]["q_whole"] / 1e3]
    assert len(s["holds_layer_q_end_kpa"][0]) == len(s["holds_column_q_end_kpa"][0]) == len(ch.LAYER_EDGES) - 1
    assert sum(h["layers_end"]["count_lateral"]) == pk.n
    # the lateral walls move only by the servo's small steps over the hold, and the spheres by much less than a radius
    assert all(0 <= u < 0.5 for u in s["holds_displacement_rmean"][0])
    prof = np.array(h["layers_end"]["slab_displacement_rmean"])
    assert prof.shape == (3, ch.N_SLAB) and np.all(np.abs(prof) < 0.5)
    assert s["holds_q_end_kpa"] == [h["q"][-1] / 1e3]  # the walls' q per hold, as without layers
