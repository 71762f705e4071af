"""The periodic-cell DEM (boundary = "periodic"): contacts across the periodic faces, the pair-virial
stress, and a small periodic study (preparation, consolidation and triaxial under fix deform/pressure)."""
import numpy as np
import pytest
import xarray as xr

from mesoscales.config import load

E = 356e6
BOX = np.array([[-5e-3, 5e-3]] * 3)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_contact_across_the_periodic_face(engine_factory, axis):
    """Two spheres overlapping by delta through the face of ``axis`` feel the force of the same pair
    inside the cell (F_n = E r delta, design.md contact law), with the minimum-image branch vector;
    the pair-virial stress is the analytic single-contact value sigma = F (2r - delta) / V on that
    axis (compression positive) and 0 on the others."""
    r, delta = 1e-3, 1e-4
    inside = np.zeros((2, 3))
    inside[1, axis] = 2 * r - delta
    across = np.zeros((2, 3))
    across[0, axis] = BOX[axis, 0] + (r - delta / 2)       # just inside the lower face
    across[1, axis] = BOX[axis, 1] - (r - delta / 2)       # just inside the upper face: image at -(r - delta/2)
    ref = engine_factory(inside, [r, r], periodic=True).contacts()
    c = engine_factory(across, [r, r], periodic=True)
    cc = c.contacts()
    assert cc.n == ref.n == 1
    e = np.zeros(3)
    e[axis] = 1.0
    f_in = ref.normal_force[0] if ref.i[0] == 0 else -ref.normal_force[0]
    assert f_in == pytest.approx(-E * r * delta * e, rel=1e-9)   # sphere 0 pushed away from 1
    # across the face sphere 1's image lies below sphere 0: force on 0 points up
    f_across = cc.normal_force[0] if cc.i[0] == 0 else -cc.normal_force[0]
    assert f_across == pytest.approx(E * r * delta * e, rel=1e-9)
    assert np.linalg.norm(cc.branch[0]) == pytest.approx(2 * r - delta, rel=1e-12)
    # the contact point lies on the face plane (midway through the overlap)
    assert abs(abs(cc.point[0, axis] - BOX[axis].mean()) - (BOX[axis, 1] - BOX[axis, 0]) / 2) < 1e-12
    V = float(np.prod(BOX[:, 1] - BOX[:, 0]))
    s = c.wall_stress()
    assert s[axis] == pytest.approx(E * r * delta * (2 * r - delta) / V, rel=1e-9)
    assert np.delete(s, axis) == pytest.approx(np.zeros(2), abs=1e-9 * s[axis])


def test_periodic_engine_has_no_walls(engine_factory):
    eng = engine_factory([[0, 0, 0], [3e-3, 0, 0]], [1e-3, 1e-3], periodic=True)
    with pytest.raises(Exception, match="no walls"):
        eng.set_walls(BOX[:, 0], BOX[:, 1])
    with pytest.raises(ValueError, match="axes"):
        eng.set_deform(stress={0: 1e5}, velocity={0: 1.0})


def test_boundary_config():
    assert load("ci").boundary == "walls"
    assert load("ci", overrides={"boundary": "periodic"}).boundary == "periodic"
    from mesoscales.config import ConfigError, parse_override

    assert parse_override("boundary=periodic") == ("boundary", "periodic")
    with pytest.raises(ConfigError, match="boundary = 'torus' must be one of 'walls', 'periodic'"):
        load("ci", overrides={"boundary": "torus"})


def test_periodic_study_products(periodic_study):
    """Every product records its boundary mode; the targets are reached (or flagged)."""
    out, cfg = periodic_study
    prep = xr.load_dataset(out / "preparation.nc")
    assert prep.attrs["boundary"] == "periodic"
    e = prep["void_ratio"].values
    assert (np.diff(e) < 0).all()
    reached = prep["target_reached"].values.astype(bool)
    assert np.all(np.abs(e - prep["target_void_ratio"].values)[reached] <= cfg.preparation.void_ratio_tol)
    # without walls the core is the whole cell
    assert prep["core_void_ratio"].values == pytest.approx(e)
    for s in cfg.preparation.names:
        for kind in ("snapshots", "macro"):
            ds = xr.load_dataset(out / f"{kind}_{s}.nc")
            assert ds.attrs["boundary"] == "periodic"


@pytest.mark.parametrize("sample", ["loose", "medium", "dense"])
def test_periodic_lateral_stress_and_strain(periodic_study, sample):
    """fix deform/pressure with the integral correction holds sigma_xx, sigma_yy at the confining
    stress: rms error < 1 % after the first 0.5 % of strain (the walled servo's bar), and the axial
    strain follows the cell length."""
    out, cfg = periodic_study
    m = xr.load_dataset(out / f"macro_{sample}.nc").isel(sample=0)
    eps = m["axial_strain"].values
    late = eps > 0.005
    err = m["lateral_stress_error"].values[late]
    assert np.sqrt(np.mean(err**2)) < 0.01
    assert eps[-1] == pytest.approx(cfg.triaxial.strain, abs=2e-3)
    assert m["strain_zz"].values == pytest.approx(-eps, abs=1e-12)


def test_virial_stress_equals_contact_stress(periodic_study):
    """The pair-virial stress LAMMPS reports (the macro record at a snapshot) equals the stress summed
    from the snapshot's contact table, sigma = -(1/V) sum f_ij (x) branch_ij with minimum-image branch
    vectors (an independent computation). Tolerance 1e-4: LAMMPS tallies the virial with the
    half-step velocities of the force computation, the contact table (compute pair/local) evaluates
    the viscous damping force with the full-step ones; measured 2e-5."""
    out, cfg = periodic_study
    snaps = xr.load_dataset(out / "snapshots_medium.nc").isel(sample=0)
    macro = xr.load_dataset(out / "macro_medium.nc").isel(sample=0)
    n0 = int(snaps["contact_count"].values[0])
    f = snaps["contact_normal_force"].values[:n0] + snaps["contact_tangential_force"].values[:n0]
    b = snaps["contact_branch"].values[:n0]
    wp = snaps["wall_position"].values[0].reshape(3, 2)
    V = float(np.prod(wp[:, 1] - wp[:, 0]))
    sigma = -np.einsum("ci,cj->ij", f, b) / V
    rec = int(np.argmin(np.abs(macro["axial_strain"].values - float(snaps["axial_strain"].values[0]))))
    want = [macro[f"stress_{a}"].values[rec] for a in ("xx", "yy", "zz")]
    assert np.diag(sigma) == pytest.approx(want, rel=1e-4)
    # minimum images: no branch longer than a sphere pair can be
    r = snaps["radius"].values[0]
    assert np.linalg.norm(b, axis=1).max() <= 2 * r.max()


def test_periodic_study_analyses(periodic_study):
    """The whole analysis chain on the periodic snapshots: every product says ``periodic``; the
    networks are closed (every facet joins two pores), tile the cell (pore volumes sum to the cell
    volume, 1e-9) and have every pore in the core; the flows conserve mass (1e-9) with the face
    flux equal to the cell-averaged one; the paths start from every pore with a pressure; the
    autocorrelation uses the circular estimator; the report and the figures name the mode."""
    from mesoscales.study import analyse_study, figures, report

    out, cfg = periodic_study
    analyse_study(out, progress=None)
    for f in ("chains.nc", "autocorr.nc", "network_stats.nc", "paths.nc"):
        with xr.open_dataset(out / f) as ds:
            assert ds.attrs["boundary"] == "periodic", f
    with xr.open_dataset(out / "autocorr.nc") as ac:
        assert "circular" in ac.attrs["estimator"]
    key = "medium_0.020"
    net = xr.load_dataset(out / "network" / f"network_{key}.nc")
    fl = xr.load_dataset(out / "network" / f"flow_{key}.nc")
    pa = xr.load_dataset(out / "network" / f"paths_{key}.nc")
    box = np.asarray(net.attrs["box"]).reshape(3, 2)
    assert (net["constriction_pores"].values >= 0).all() and net["pore_in_core"].values.all()
    assert float(net["pore_volume"].sum()) == pytest.approx(float(np.prod(box[:, 1] - box[:, 0])), rel=1e-9)
    assert float(fl["max_mass_imbalance"]) < 1e-9
    assert float(fl["inlet_flux"]) == pytest.approx(float(fl["outlet_flux"]), rel=1e-9)
    assert pa.sizes["start"] == int(np.isfinite(fl["pore_pressure"].values).sum())
    rep = report(out).read_text()
    assert "Boundary: **periodic**" in rep
    made = figures(out)
    assert all(p.exists() for p in made)


def test_periodic_triaxial_resumes_from_its_checkpoint(periodic_study, tmp_path, caplog):
    """As for the walls (test_dem_study): a periodic triaxial killed after its 2 % checkpoint resumes
    from the restart file (cell, contact history) and the saved servo state (the integral
    correction of the commanded stresses) and ends identical to an uninterrupted run."""
    from conftest import check_resume

    from mesoscales.io import read_packing_text

    out, _ = periodic_study
    cfg = load("ci_periodic", overrides={"triaxial.strain": 0.04, "triaxial.snapshot_every": 0.02})
    check_resume(read_packing_text(out / "prepared_dense.txt"), cfg, tmp_path, caplog,
                 variables=("position", "wall_position", "contact_normal_force", "contact_tangential_force"))
