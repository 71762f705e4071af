"""A reduced study (the `ci` preset, 300 spheres) through the DEM, checked against the physics the
paper reports (Fig. 3) and against independent identities (Love-Weber vs wall stress).

The DEM runs once per session (~5 min on one core); every test below reads its files.
"""
import json
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from mesoscales import schema


@pytest.fixture(scope="session")
def macro(ci_study):
    from mesoscales.dem.study import open_macro

    return open_macro(ci_study[0])


def test_products_validate_and_carry_provenance(ci_study):
    out, cfg = ci_study
    dem = [f for f in sorted(out.glob("*.nc")) if f.name.split("_")[0] in ("preparation.nc", "snapshots", "macro")]
    assert len(dem) == 7
    for f in dem:  # (the analyses of test_study may share this directory)
        with xr.open_dataset(f) as ds:
            schema.validate(ds)
            assert json.loads(ds.attrs["config"]) == json.loads(cfg.to_json())
            assert ds.attrs["lammps_version"].startswith("2024")
    for name in cfg.preparation.names:  # a restart file at every snapshot of each test
        assert len(list((out / "restart" / name).glob("*.restart"))) == round(cfg.triaxial.strain / cfg.triaxial.snapshot_every) + 1
    # and at each prepared state but the last
    assert sorted(f.name for f in (out / "restart" / "_preparation").glob("*.restart")) == ["prepared_loose.restart",
                                                                                          "prepared_medium.restart"]
    assert not list((out / "restart").glob("*/checkpoint.json"))  # finished runs forget their checkpoints


def test_target_void_ratios_reached(ci_study):
    out, cfg = ci_study
    with xr.open_dataset(out / "preparation.nc") as prep:
        e = prep["void_ratio"].values
        assert np.all(np.abs(e - np.array(cfg.preparation.void_ratios)) <= cfg.preparation.void_ratio_tol)
        # the core of a walled sample is denser than the box (loose wall layers)
        assert np.all(prep["core_void_ratio"].values < e)
        assert 1.4 < float(prep["uniformity_coefficient"]) < 1.7


def test_lateral_stress_held(macro):
    """PI servo: the lateral stress is held at 100 kPa on average within 2 % (rms below 12 % for
    300 spheres, where single contacts slip and the wall force jumps)."""
    err = macro["lateral_stress_error"].values
    err = err[np.isfinite(err)]
    assert abs(err.mean()) < 0.02
    assert np.sqrt((err**2).mean()) < 0.12


def _smooth(v, k=9):
    return np.convolve(v, np.ones(k) / k, mode="valid")


def test_dense_stronger_and_more_dilative_than_loose(macro):
    q = {s: _smooth(macro["deviatoric_stress"].sel(sample=s).dropna("record").values) for s in ("loose", "dense")}
    ev = {s: macro["volumetric_strain"].sel(sample=s).dropna("record").values for s in ("loose", "dense")}
    assert q["dense"].max() > q["loose"].max()
    ev_l, ev_d = ev["loose"][-5:].mean(), ev["dense"][-5:].mean()
    assert ev_d - ev_l > 0.2 * abs(ev_l)


def test_volumetric_strain_is_the_volume_change(macro):
    """volumetric_strain is (V - V0)/V0 of the box: with the solid volume constant during the test,
    1 + eps_v = (1 + e) / (1 + e0) to round-off (the void ratio divides by the summed sphere volumes), and
    it is the product, not the sum, of the three engineering strains (they differ by ~1e-2 at 20 %
    axial strain; a sum would fail this by 100x the tolerance)."""
    for s in macro["sample"].values:
        m = macro.sel(sample=s).dropna("record")
        e, ev = m["void_ratio"].values, m["volumetric_strain"].values
        assert ev == pytest.approx((1 + e) / (1 + e[0]) - 1, abs=1e-9)
        prod = (1 + m["strain_xx"]) * (1 + m["strain_yy"]) * (1 + m["strain_zz"]) - 1
        assert ev == pytest.approx(prod.values, abs=1e-12)
        total = (m["strain_xx"] + m["strain_yy"] + m["strain_zz"]).values
        assert np.abs(total - ev)[-1] > 1e-3  # the end of the test: the sum is off


def test_quasi_static(macro):
    assert np.nanmax(macro["inertial_number"].values) < 5e-3
    assert np.nanmedian(macro["kinetic_elastic_ratio"].values) < 0.05


def test_love_weber_equals_wall_stress(ci_study):
    """At the consolidated state the contacts' mean stress (Love-Weber, walls included)
    -1/V sum_c f (x) l equals the wall stress once the out-of-balance term
    1/V sum_p F_net,p (x) (x_p - x_mean) is removed (an exact identity: to 0.1 %), and within 8 %
    without it (300 spheres are never exactly at rest)."""
    from mesoscales.dem.study import open_snapshots
    from mesoscales.snapshots import contacts_of, select

    snaps = open_snapshots(ci_study[0])
    for s in ("loose", "medium", "dense"):
        snap = select(snaps, sample=s, strain=0.0)
        c = contacts_of(snap)
        pos = snap["position"].values
        wp = snap["wall_position"].values.reshape(3, 2)
        V = np.prod(wp[:, 1] - wp[:, 0])
        f = c.force
        lever = np.where((c.j >= 0)[:, None], c.branch, c.point - pos[c.i])
        sigma = -np.einsum("ci,cj->ij", f, lever) / V
        net = np.zeros_like(pos)
        np.add.at(net, c.i, f)
        pp = c.j >= 0
        np.add.at(net, c.j[pp], -f[pp])
        unbalanced = np.einsum("pi,pj->ij", net, pos - pos.mean(0)) / V
        F = snap["wall_force"].values
        L = wp[:, 1] - wp[:, 0]
        area = np.array([L[1] * L[2], L[0] * L[2], L[0] * L[1]])
        wall = 0.5 * (F[0::2] + F[1::2]) / area
        assert np.diag(sigma - unbalanced) == pytest.approx(wall, rel=1e-3)
        # the same from the particle stress tensors of the force-chain analysis: sum V_p sigma_p / V
        from mesoscales.chains import particle_stress

        rad = snap["radius"].values
        sp = particle_stress(len(rad), c.i, c.j, f, c.point, pos, rad)
        mean_p = np.einsum("p,pij->ij", 4 / 3 * np.pi * rad**3, sp) / V
        assert mean_p == pytest.approx(0.5 * (sigma + sigma.T), rel=1e-9, abs=1e-9 * np.abs(sigma).max())
        assert np.diag(sigma) == pytest.approx(wall, rel=0.08)
        assert np.abs(sigma - sigma.T).max() < 0.05 * np.abs(np.diag(sigma)).max()


def _wall_and_contact_stress(snap):
    """(wall stress, Love-Weber stress over all contacts, walls included), diagonals [Pa]."""
    from mesoscales.snapshots import contacts_of

    c = contacts_of(snap)
    pos = snap["position"].values
    wp = snap["wall_position"].values.reshape(3, 2)
    L = wp[:, 1] - wp[:, 0]
    lever = np.where((c.j >= 0)[:, None], c.branch, c.point - pos[c.i])
    sigma = np.diag(-np.einsum("ci,cj->ij", c.force, lever) / np.prod(L))
    F = snap["wall_force"].values
    area = np.array([L[1] * L[2], L[0] * L[2], L[0] * L[1]])
    return 0.5 * (F[0::2] + F[1::2]) / area, sigma


def test_wall_stress_is_the_contact_stress_under_shear(ci_study):
    """While the walls move (every snapshot from 2 % strain), the deviatoric wall stress is the
    contacts' (Love-Weber) one: no body force stands between the walls and the contacts. Cundall's
    local damping (-g |f| sign(v) per component) is the only body force; it is small where it sees
    each sphere's whole force, which is its unbalanced force. Where it saw the pair forces alone (as
    when its fix came before the wall fixes), a sphere pressed on a moving wall was damped by g = 0.2
    times its wall load against the wall's motion: q at the walls was 1.4x the contacts' q. The
    tolerances are what 300 spheres, never quite at rest, allow: within 3 % on average over the
    test, within 8 % at each snapshot (measured: 1 % and 5 %)."""
    from mesoscales.dem.study import open_snapshots
    from mesoscales.snapshots import select

    snaps = open_snapshots(ci_study[0])
    for s in ("loose", "medium", "dense"):
        q_wall, q_contacts = [], []
        for eps in snaps["strain"].values[snaps["strain"].values >= 0.02]:
            wall, sigma = _wall_and_contact_stress(select(snaps, sample=s, strain=float(eps)))
            q_wall.append(wall[2] - 0.5 * (wall[0] + wall[1]))
            q_contacts.append(sigma[2] - 0.5 * (sigma[0] + sigma[1]))
        q_wall, q_contacts = np.array(q_wall), np.array(q_contacts)
        assert len(q_wall) >= 5
        assert q_contacts.mean() == pytest.approx(q_wall.mean(), rel=0.03)
        assert np.all(np.abs(q_contacts / q_wall - 1) < 0.08)


def test_snapshot_contacts_consistent(ci_study):
    """Extraction check: contact points lie between the centres, normal forces are repulsive
    (limit_damping), and the contact list has every snapshot's rows."""
    from mesoscales.dem.study import open_snapshots
    from mesoscales.snapshots import contacts_of, select

    snaps = open_snapshots(ci_study[0])
    assert list(snaps["sample"].values) == ["loose", "medium", "dense"]
    snap = select(snaps, sample="medium", strain=0.1)
    c = contacts_of(snap).particle_pairs()
    pos, rad = snap["position"].values, snap["radius"].values
    d = np.linalg.norm(c.branch, axis=1)
    assert np.allclose(c.branch, pos[c.j] - pos[c.i])
    assert np.all(d < rad[c.i] + rad[c.j] + 1e-12)
    assert np.all((c.normal_force * c.branch).sum(1) <= 0)  # force on i points away from j
    assert int(snaps["contact_count"].sum()) == snaps.sizes["contact"]


def test_fig3_from_files(ci_study, tmp_path):
    png = tmp_path / "fig3.png"
    r = subprocess.run([sys.executable, "-m", "mesoscales.cli", "fig3", str(ci_study[0]), "--out", str(png)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 10_000


def test_triaxial_of_an_external_packing(ci_study, tmp_path):
    """`mesoscales triaxial` on a plain-text packing (as from another DEM code) gives the same
    products. The strain, 3 %, is off the preset's 2 % snapshot grid: the test ends at 3 % with
    a last snapshot there (it stopped at the rounded grid's end, 4 %, before)."""
    src = ci_study[0] / "prepared_dense.txt"
    out = tmp_path / "ext"
    r = subprocess.run([sys.executable, "-m", "mesoscales.cli", "triaxial", str(src), "--out", str(out), "--preset", "ci",
                        "--strain", "0.03", "--name", "external"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    with xr.open_dataset(out / "macro_external.nc") as m:
        schema.validate(m)
        eps = m["axial_strain"].values.ravel()
        assert eps[-1] == pytest.approx(0.03, abs=1e-6) and eps.max() < 0.03 + 1e-6
    with xr.open_dataset(out / "snapshots_external.nc") as s:
        assert s["strain"].values.tolist() == [0.0, 0.02, 0.03]
        assert s["axial_strain"].values.ravel()[-1] == pytest.approx(0.03, abs=1e-6)


def test_triaxial_of_a_snapshot(ci_study, tmp_path, capsys):
    """`mesoscales triaxial` on a snapshot file takes the snapshot that --sample / --at-strain
    name (the shape of a sheared sample is kept) and names the test after its sample; a strain or
    sample the file does not hold, and the options with a text packing, are one-line errors."""
    from mesoscales.cli import _main

    out, _ = ci_study
    snap = out / "snapshots_medium.nc"
    d = tmp_path / "re"
    for argv, words in [([str(snap), "--at-strain", "0.5"], "--at-strain 0.5: strain 0.5 not among the saved strains [0.0, "),
                        ([str(snap), "--sample", "loose"], f"--sample 'loose': {snap} holds medium"),
                        ([str(out / "prepared_medium.txt"), "--sample", "medium"], "not of a text packing")]:
        assert _main(["triaxial", *argv, "--out", str(d), "--preset", "ci"]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, (argv, err)
    assert _main(["triaxial", str(snap), "--at-strain", "0.1", "--strain", "0.02", "--out", str(d), "--preset", "ci"]) == 0
    aspect = lambda box: (box[2, 1] - box[2, 0]) / (box[0, 1] - box[0, 0])  # height / width of the walls
    with xr.open_dataset(d / "snapshots_medium.nc") as s, xr.open_dataset(snap) as src:  # named after its sample
        assert s.sizes["strain"] == 2
        new = aspect(s["wall_position"].isel(strain=0).values.reshape(3, 2))
        at = {e: aspect(src["wall_position"].sel(strain=e).values.reshape(3, 2)) for e in (0.0, 0.1)}
    # `mesoscales network` takes the same options: the network of the snapshot at 10 %, not of the first
    from mesoscales.io import read_packing
    from mesoscales.network import build_network

    assert _main(["network", str(snap), "--at-strain", "0.1", "--out", str(tmp_path / "n.nc")]) == 0
    pk = read_packing(snap, strain=0.1)
    with xr.open_dataset(tmp_path / "n.nc") as n:
        assert np.array_equal(n["pore_radius"].values, build_network(pk.positions, pk.radii, box=pk.box)["pore_radius"].values)
        assert not np.array_equal(n["particle_position"].values, read_packing(snap).positions)
    # the sample sheared to 10 % is ~15 % squatter than at 0; the isotropic consolidation keeps most
    # of that shape (unloading the deviator gives back its elastic part: 0.058 of the 0.149 here;
    # 0.035 of 0.166 in DEM model 2's ci sample)
    assert at[0.1] < 0.9 * at[0.0] and abs(new - at[0.1]) < abs(new - at[0.0])


def test_products_of_another_dem_model_are_not_reused(ci_study, tmp_path):
    """The DEM products carry their DEM model (``dem_model``); a finished test of the same config
    made by another model (the products of mesoscales 0.1.0 have none: model 1) is not taken as
    done: the step stops with an error that names the file and the change, before any LAMMPS run."""
    import shutil

    from mesoscales.dem.engine import DEM_MODEL, DEMError
    from mesoscales.dem.study import run_preparation, run_triaxial
    from mesoscales.io import read_packing_text

    out, cfg = ci_study
    for f in ("preparation.nc", *(f"prepared_{n}.txt" for n in cfg.preparation.names), "macro_dense.nc",
              "snapshots_dense.nc"):
        shutil.copy(out / f, tmp_path / f)
    with xr.open_dataset(tmp_path / "macro_dense.nc") as m:
        assert m.attrs["dem_model"] == str(DEM_MODEL)
        old = m.load()
    del old.attrs["dem_model"]
    old.to_netcdf(tmp_path / "macro_dense.nc")
    assert run_preparation(cfg, tmp_path)  # the same model: skipped
    with pytest.raises(DEMError, match=r"macro_dense.nc was made by DEM model 1 \(Cundall damping saw the pair"):
        run_triaxial(read_packing_text(tmp_path / "prepared_dense.txt"), cfg, tmp_path, "dense")


def test_a_triaxial_knob_changed_reuses_the_preparation(ci_study, tmp_path):
    """The preparation reads the sample, material and preparation sections and, of the triaxial
    one, only the servo chunk: a study rerun with another strain rate, triaxial time step,
    confining stress, servo or snapshot setting keeps its prepared samples (the files are not
    rewritten), and preparing anew with every other triaxial knob changed gives the same packing
    to the last digit (the first sample's, prepared alone), which is what makes the reuse right.
    A changed preparation time step or other preparation knob is another preparation."""
    import os
    import shutil

    from mesoscales.config import load
    from mesoscales.dem.protocol import prepare
    from mesoscales.dem.study import _config_matches, preparation_inputs, run_preparation
    from mesoscales.io import read_packing_text

    out, cfg = ci_study
    names = ("preparation.nc", *(f"prepared_{n}.txt" for n in cfg.preparation.names))
    for f in names:
        shutil.copy2(out / f, tmp_path / f)
    before = {f: os.stat(tmp_path / f).st_mtime_ns for f in names}
    other = {"triaxial.strain_rate": 2.0, "triaxial.confining": 5e4, "triaxial.strain": 0.1, "triaxial.servo_gain": 0.5,
             "triaxial.snapshot_every": 0.05, "triaxial.log_every": 0.005, "triaxial.max_wall_rate": 10.0,
             "triaxial.mass_scaling": 2.0, "triaxial.servo_integral_chunks": 3.0, "triaxial.timestep_factor": 0.45}
    cfg2 = load("ci", overrides=other)
    assert run_preparation(cfg2, tmp_path)
    assert {f: os.stat(tmp_path / f).st_mtime_ns for f in names} == before  # skipped
    # prepared anew to the first target only (as run_all --samples loose does: the growth and the
    # loose stages, 46 % of the steps, the later stages are the same code and the same knobs)
    first = {"preparation.names": list(cfg.preparation.names[:1]),
             "preparation.void_ratios": list(cfg.preparation.void_ratios[:1])}
    anew = prepare(load("ci", overrides={**other, **first}))
    assert [st.name for st in anew.states] == list(cfg.preparation.names[:1])
    for st in anew.states:
        pk = read_packing_text(tmp_path / f"prepared_{st.name}.txt")
        assert np.array_equal(pk.positions, st.packing.positions) and np.array_equal(pk.radii, st.packing.radii)
    prep = tmp_path / "preparation.nc"
    for knob in ({"preparation.timestep_factor": 0.25}, {"triaxial.chunk_steps": 50}, {"preparation.friction_factor": 0.6},
                 {"sample.seed": 2}, {"material.friction_deg": 30.0}):
        assert not _config_matches(prep, load("ci", overrides=knob), inputs=preparation_inputs), knob
    assert not _config_matches(prep, cfg2)  # the triaxial products of cfg2 are not those of cfg


@pytest.mark.parametrize("attrs, refused", [({}, 1), ({"boundary": "walls"}, 1), ({"dem_model": "2"}, 2),
                                            ({"dem_model": "2", "boundary": "periodic"}, None),
                                            ({"boundary": "periodic"}, None), ({"dem_model": "3"}, None),
                                            ({"dem_model": "4"}, None)])
def test_which_dem_models_are_reused(tmp_path, caplog, attrs, refused):
    """Models 2 and 3 changed the walled trajectories only: a periodic product of model 1 or 2
    stays valid (model 1's with a warning about its volumetric strain), a walled one of model 1 or
    2 is refused naming its model; a later model with no entry in DEM_MODEL_AFFECTS changed
    nothing."""
    from mesoscales.dem.engine import DEM_MODEL, DEMError
    from mesoscales.dem.study import _check_model

    assert DEM_MODEL == 3
    p = tmp_path / "macro.nc"
    xr.Dataset(attrs=attrs).to_netcdf(p)
    if refused is None:
        with caplog.at_level("WARNING", logger="mesoscales.dem"):
            _check_model(p)
        assert ("volumetric_strain is the sum" in caplog.text) == ("dem_model" not in attrs)
    else:
        with pytest.raises(DEMError, match=f"DEM model {refused} "):
            _check_model(p)


def test_cli_bad_input_one_line(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("# box 0 1 0 1 0 1\n0.5 0.5 0.5 -0.1\n0.2 0.2 0.2 0.1\n0.3 0.3 0.3 0.1\n0.7 0.7 0.7 0.1\n")
    r = subprocess.run([sys.executable, "-m", "mesoscales.cli", "triaxial", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "line 2" in r.stderr and "radius" in r.stderr
    assert not (tmp_path / "o").exists()
    r = subprocess.run([sys.executable, "-m", "mesoscales.cli", "dem", "--preset", "ci", "--set", "triaxial.strain=1.5",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2 and "triaxial.strain" in r.stderr and r.stderr.count("\n") == 1


def test_run_all_refusals_are_one_line_errors(tmp_path, capsys):
    """run_all refuses, with one line and before anything starts (nothing is created): an --out that
    is a file, cannot be made or may not be written to; --skip-dem where there are no snapshots;
    a directory that another run holds; a --dask scheduler that does not answer. The commands'
    refusal of an --out they may not write to is here too (its stand-in for os.access is
    run_all's); their other refusals of inputs and outputs are test_cli's."""
    import importlib.util
    import os
    from pathlib import Path

    from mesoscales.cli import _main

    empty = tmp_path / "empty"
    empty.mkdir()
    text = tmp_path / "packing.txt"
    text.write_text("0.1 0.1 0.1 0.05\n0.3 0.1 0.1 0.05\n0.1 0.3 0.1 0.05\n0.1 0.1 0.3 0.05\n")

    spec = importlib.util.spec_from_file_location("run_all", Path(__file__).resolve().parents[1] / "workflows" / "run_all.py")
    run_all = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run_all)
    for argv, words in [(["--out", str(text)], "exists and is not a directory"),
                        (["--out", str(text / "sub")], "cannot create the results directory"),
                        (["--skip-dem", "--out", str(empty)], "no snapshots"),
                        (["--skip-dem", "--dry-run", "--out", str(empty)], "no snapshots")]:
        assert run_all.main(["--preset", "ci", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, (argv, err)
    assert sorted(q.name for q in tmp_path.iterdir()) == ["empty", "packing.txt"]
    assert not list(empty.iterdir())

    from mesoscales.io import ResultsLock  # a directory another run holds: refused before anything starts

    busy = tmp_path / "busy"
    busy.mkdir()
    lock = ResultsLock.acquire(busy)
    try:
        assert run_all.main(["--preset", "ci", "--out", str(busy)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "is in use by another run (pid " in err, err
    finally:
        lock.release()
    assert [q.name for q in busy.iterdir()] == [".run_all.lock"]

    ro = tmp_path / "read_only"  # a results directory this user may not write to (as os.access says:
    ro.mkdir()  # root, which runs these tests in CI, may write anywhere, so its answer is stood in for)
    real_access = os.access
    run_all.os.access = lambda path, mode: False if Path(path) == ro else real_access(path, mode)
    try:
        assert run_all.main(["--preset", "ci", "--out", str(ro)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"--out {ro}: the results directory is not writable by this user" in err, err
        for argv in (["network", str(text), "--out", str(ro / "n.nc")], ["dem", "--preset", "ci", "--out", str(ro / "sub")]):
            assert _main(argv) == 2, argv  # the commands: refused before any work
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and f"{ro} is not writable by this user" in err, err
    finally:
        run_all.os.access = real_access
    assert not list(ro.iterdir())

    import dask
    from xarray.backends.locks import get_dask_scheduler

    run_all.DASK_TIMEOUT_S = 1  # a --dask scheduler that does not answer: refused before the DEM starts
    for address, words in [("tcp://127.0.0.1:1", "no dask scheduler answers there (Timed out"),
                            ("not an address", "no dask scheduler answers there")]:
        assert run_all.main(["--preset", "ci", "--out", str(busy), "--dask", address]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"--dask {address}: " + words in err, err
        # and the process is left as it was: the failed client is no dask default (it used to stay one
        # until the garbage collector found it, and a later netCDF write in the process failed on its lock)
        assert dask.config.get("scheduler", None) is None and get_dask_scheduler() != "distributed", address
    assert [q.name for q in busy.iterdir()] == [".run_all.lock"]


def test_cli_dem_commands_hold_their_results_directory(ci_study, tmp_path, capsys):
    """``mesoscales dem`` and ``prepare`` hold the whole results directory, ``triaxial`` its one
    sample (io.ResultsLock): each is refused with one line naming the holder (exit 2) before
    anything starts, where another run holds what it would write; a whole-directory command sweeps
    what a killed run left half-written. A sample name that cannot name files is refused."""
    import shutil

    from mesoscales.cli import _main
    from mesoscales.io import ResultsLock

    out, cfg = ci_study
    d = tmp_path / "res"
    d.mkdir()
    for f in ["preparation.nc", *(f"prepared_{n}.txt" for n in cfg.preparation.names)]:
        shutil.copy(out / f, d / f)
    dense = str(d / "prepared_dense.txt")
    before = sorted(q.name for q in d.iterdir())
    commands = {"dem": ["dem", "--preset", "ci", "--out", str(d)], "prepare": ["prepare", "--preset", "ci", "--out", str(d)],
                "triaxial": ["triaxial", dense, "--preset", "ci", "--out", str(d)]}
    with ResultsLock.acquire(d):  # a run_all there
        for argv in commands.values():
            assert _main(argv) == 2, argv
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and f"{d} is in use by another run (pid " in err, (argv, err)
    with ResultsLock.acquire(d, sample="dense"):  # a `mesoscales triaxial` of the dense sample there
        for argv, words in [(commands["triaxial"], "sample 'dense' is in use by another run (pid "),
                            (commands["dem"], "is in use by another run (mesoscales triaxial of dense: pid ")]:
            assert _main(argv) == 2, argv
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and words in err, (argv, err)
    assert sorted(q.name for q in d.iterdir()) == sorted(before + [".run_all.lock", ".triaxial_dense.lock"])
    for name in ["a b", "../dense"]:
        assert _main(["triaxial", dense, "--preset", "ci", "--out", str(d), "--name", name]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"--name = {name!r} must be 1-64 letters" in err, err

    stale = d / ".preparation.nc.ab12cd34.tmp"  # a writer killed mid-write
    stale.write_bytes(b"half")
    assert _main(commands["prepare"]) == 0  # done already: skipped, and the temporary swept
    assert "removed 1 half-written temporary file(s)" in capsys.readouterr().out
    assert not stale.exists() and ResultsLock.holder(d) is None


def test_cli_full_disk_is_one_line(tmp_path, monkeypatch, capsys):
    """A full file system while a command writes its product: one line naming the file, exit 4
    (the writer's failure and the full disk are stood in for: see tests/test_io.py)."""
    import shutil
    from collections import namedtuple

    from mesoscales.cli import _main
    from mesoscales.io import Packing, write_packing_text

    rng = np.random.default_rng(1)
    write_packing_text(tmp_path / "pk.txt", Packing(rng.uniform(0, 6, (300, 3)), rng.uniform(0.1, 0.5, 300),
                                                    np.array([[0, 6], [0, 6], [0, 6]], float)))

    def failing_write(self, path, **kw):
        raise RuntimeError("NetCDF: HDF error")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", failing_write)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: namedtuple("usage", "total used free")(1 << 30, 1 << 30, 0))
    assert _main(["network", str(tmp_path / "pk.txt"), "--out", str(tmp_path / "net.nc")]) == 4
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mesoscales network: error: no space left on the file system of ")
    assert "to write net.nc" in err and sorted(f.name for f in tmp_path.iterdir()) == ["pk.txt"]


def test_unreachable_loose_target_error_or_nearest(lammps_available, tmp_path):
    """A loose target above what the growth at 35 deg gives (e = 1.2 for 150 spheres): an error
    naming the parameter by default; with preparation.unreachable = nearest the growth end is
    kept and flagged target_reached = 0."""
    from mesoscales.config import load
    from mesoscales.dem.engine import DEMError
    from mesoscales.dem.study import run_preparation

    over = {"sample.n_particles": 150, "preparation.void_ratios": [1.2], "preparation.names": ["loose"]}
    with pytest.raises(DEMError, match=r"preparation\.void_ratios\[0\]"):
        run_preparation(load("ci", overrides=over), tmp_path / "a")
    run_preparation(load("ci", overrides={**over, "preparation.unreachable": "nearest"}), tmp_path / "b")
    with xr.open_dataset(tmp_path / "b" / "preparation.nc") as prep:
        assert int(prep["target_reached"].sel(sample="loose")) == 0
        assert float(prep["void_ratio"].sel(sample="loose")) < 1.2 - 0.005
    assert (tmp_path / "b" / "prepared_loose.txt").exists()


@pytest.mark.parametrize("frame", ["absolute", "affine"])
def test_triaxial_resumes_from_its_checkpoint(ci_study, tmp_path, caplog, frame):
    """A triaxial interrupted after its 2 % checkpoint resumes from the LAMMPS restart file and
    the saved Python state and ends identical to an uninterrupted run with checkpoints (each run
    continues from its own restart file at every checkpoint). Without checkpoints the run differs
    at roundoff level, which this 300-sphere sample amplifies chaotically to ~20 % of q by 6 %
    strain - as much as a 1e-13 perturbation of the positions does; hence the exact comparison.
    With the damping in the walls' affine frame too (its fixes are re-made on the resumed engine)."""
    from conftest import check_resume

    from mesoscales.config import load
    from mesoscales.io import read_packing_text

    out, _ = ci_study
    cfg = load("ci", overrides={"triaxial.strain": 0.06, "triaxial.snapshot_every": 0.02,
                                "triaxial.damping_frame": frame})
    pk = read_packing_text(out / "prepared_dense.txt")
    ref, _ = check_resume(pk, cfg, tmp_path, caplog)
    assert len(ref.snapshots) == 4
    if frame == "affine":  # and the frame acts from the start: at 0.2 and 0.4 % strain q departs from
        # the absolute frame's by 5e-4 and 4e-3 (measured), round-off (a restart at 0 % or not) by 1e-5
        from mesoscales.dem.protocol import triaxial

        other = triaxial(pk, load("ci", overrides={"triaxial.strain": 0.01, "triaxial.snapshot_every": 0.01}))
        qa, qb = (np.asarray(r.records["deviatoric_stress"])[1:3] for r in (ref, other))
        assert np.abs(qa / qb - 1).max() > 1e-4


def test_preparation_resumes_from_its_checkpoint(ci_study, tmp_path, caplog):
    """A preparation killed after its first prepared state (loose) resumes from the checkpoint
    it wrote there (a LAMMPS restart file with the contact history, the state, the stages'
    records) and gives every state of the uninterrupted preparation (the session's ci study,
    which checkpoints too) to the last digit: each run carries on from its own restart file.
    run_preparation resumes it, says so in preparation.nc (resumed_after) and clears the
    checkpoint."""
    import logging

    import xarray as xr
    from conftest import Killed

    from mesoscales.dem.protocol import prepare
    from mesoscales.dem.study import run_preparation
    from mesoscales.io import read_packing_text

    ref_dir, cfg = ci_study
    rdir = tmp_path / "restart" / "_preparation"
    rdir.mkdir(parents=True)

    def kill(line):
        if line.startswith("prepared loose"):
            raise Killed

    with pytest.raises(Killed):
        prepare(cfg, restart_dir=str(rdir), progress=kill)
    assert (rdir / "checkpoint.json").exists() and (rdir / "state_loose.txt").exists()
    with caplog.at_level(logging.INFO, logger="mesoscales.dem"):
        run_preparation(cfg, tmp_path)
    assert any("preparation: resuming" in r.getMessage() for r in caplog.records)
    with xr.open_dataset(tmp_path / "preparation.nc") as prep, xr.open_dataset(ref_dir / "preparation.nc") as ref:
        assert prep.attrs["resumed_after"] == "loose" and "resumed_after" not in ref.attrs
        assert np.array_equal(prep["void_ratio"].values, ref["void_ratio"].values)
        assert np.array_equal(prep["stage_void_ratio"].values, ref["stage_void_ratio"].values)
    for name in cfg.preparation.names:
        a, b = read_packing_text(tmp_path / f"prepared_{name}.txt"), read_packing_text(ref_dir / f"prepared_{name}.txt")
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.radii, b.radii), name
    assert not (rdir / "checkpoint.json").exists() and not list(rdir.glob("state_*.txt"))


def test_a_foreign_or_incomplete_checkpoint_is_not_resumed_and_says_so(tmp_path, caplog):
    """A checkpoint of another identity (packing, config or DEM model: e.g. one written before the
    config gained a field) or one whose restart file is gone is not resumed, and the log says why
    (a killed 1 h reference run once started afresh without a word)."""
    import json
    import logging

    from mesoscales.dem.protocol import CHECKPOINT, _load_checkpoint

    (tmp_path / "strain_0.0100.restart").write_text("x")
    ck = {"identity": "abc", "restart": str(tmp_path / "strain_0.0100.restart"), "snapshot_files": []}
    (tmp_path / CHECKPOINT).write_text(json.dumps(ck))
    with caplog.at_level(logging.WARNING, logger="mesoscales"):
        assert _load_checkpoint(str(tmp_path), "abc")["identity"] == "abc"
        assert not caplog.records
        assert _load_checkpoint(str(tmp_path), "def") is None
        assert "identity differs" in caplog.text
        caplog.clear()
        (tmp_path / "strain_0.0100.restart").unlink()
        assert _load_checkpoint(str(tmp_path), "abc") is None
        assert "lacks" in caplog.text and "strain_0.0100.restart" in caplog.text
    assert _load_checkpoint(None, "abc") is None  # no restart dir: nothing to resume, no warning


def test_density_scaled_triaxial_keeps_the_servo(ci_study):
    """triaxial.mass_scaling = 4: the time step is 4x longer, the servo chunk 4x fewer steps (the
    same physical update interval, servo_chunk), so the test needs about 4x fewer steps, and the
    lateral stress is held to the same bar as the unscaled tests (test_lateral_stress_held). The
    old behaviour, 100-step chunks of the 4x longer step (here: chunk_steps = 400), let the wall
    servo oscillate (N = 10,000: lateral stress error 10 % rms instead of 1.4 %)."""
    from mesoscales.config import load
    from mesoscales.dem.protocol import servo_chunk, triaxial
    from mesoscales.io import read_packing_text

    pk = read_packing_text(ci_study[0] / "prepared_dense.txt")
    over = {"triaxial.strain": 0.03, "triaxial.snapshot_every": 0.03}
    plain = load("ci", overrides=over)
    scaled = load("ci", overrides={**over, "triaxial.mass_scaling": 4.0})
    assert servo_chunk(plain) == 100 and servo_chunk(scaled) == 25
    assert servo_chunk(load("ci", overrides={"triaxial.mass_scaling": 3.0})) == 33
    assert servo_chunk(load("ci", overrides={"preparation.mass_scaling": 2.0}), "preparation") == 50
    # a 1.5x longer step (time step factor 0.45 instead of 0.3): 1.5x fewer steps per chunk
    assert servo_chunk(load("ci", overrides={"triaxial.mass_scaling": 4.0, "triaxial.timestep_factor": 0.45})) == 17
    assert servo_chunk(load("ci", overrides={"preparation.timestep_factor": 0.15}), "preparation") == 200
    a, b = triaxial(pk, plain), triaxial(pk, scaled)
    assert b.steps == pytest.approx(a.steps / 4, rel=0.15)  # consolidation lengths differ a little
    err = b.records["lateral_stress_error"]
    assert abs(err.mean()) < 0.02 and np.sqrt((err**2).mean()) < 0.12


def test_adaptive_rate_law():
    """triaxial.rate_control = "kinetic": the rate is multiplied by (target / K)^(1/4) per log
    point, within [strain_rate, max_strain_rate] (4 x strain_rate when 0); "constant" never
    changes it; a ratio that is not finite and positive keeps it."""
    from mesoscales.config import TriaxialConfig
    from mesoscales.dem.protocol import adapt_rate

    tc = TriaxialConfig(strain_rate=1.0, rate_control="kinetic", kinetic_target=1e-3)
    assert tc.rate_bounds == (1.0, 4.0)
    assert adapt_rate(1.0, 1e-3 / 16, tc) == pytest.approx(2.0)  # 16x quieter than the target: x2
    assert adapt_rate(3.0, 1e-3 / 16, tc) == 4.0  # capped
    assert adapt_rate(2.0, 1e-3 * 16, tc) == pytest.approx(1.0)  # 16x louder: /2, and the floor
    assert adapt_rate(2.0, 1.0, tc) == 1.0
    for bad in (float("nan"), float("inf"), 0.0):
        assert adapt_rate(2.0, bad, tc) == 2.0
    const = TriaxialConfig(strain_rate=1.0, max_strain_rate=8.0)
    assert const.rate_bounds == (1.0, 1.0) and adapt_rate(1.0, 1e-9, const) == 1.0
    assert TriaxialConfig(strain_rate=1.0, rate_control="kinetic", max_strain_rate=8.0).rate_bounds == (1.0, 8.0)


def test_cost_estimate_follows_the_knobs():
    """run_all --dry-run's estimate: the triaxial steps are strain / (rate dt) with dt ~ mass
    scaling; density scaling s cuts the DEM time s-fold, 2 MPI ranks by their measured speed-up,
    and the analyses grow with N and the snapshot count."""
    from mesoscales.config import load
    from mesoscales.dem.study import MPI_EFFICIENCY, estimate_cost

    plain = load("paper", overrides={"preparation.mass_scaling": 1.0, "triaxial.mass_scaling": 1.0})
    fast = load("paper")
    a, b = estimate_cost(plain), estimate_cost(fast)
    assert b["timestep_s"] == pytest.approx(4 * a["timestep_s"])
    assert a["triaxial_steps"] == pytest.approx(plain.triaxial.shear_time() / a["timestep_s"])
    assert b["triaxial_s_per_sample"] == pytest.approx(a["triaxial_s_per_sample"] / 4)
    assert b["preparation_s"] == pytest.approx(a["preparation_s"] / 4)
    two = estimate_cost(fast, ranks=2)
    assert two["triaxial_s_per_sample"] == pytest.approx(b["triaxial_s_per_sample"] / (2 * MPI_EFFICIENCY))
    assert two["analysis_s"] == b["analysis_s"] and b["n_snapshots"] == 63
    half = estimate_cost(load("paper", overrides={"sample.n_particles": 5000}))
    assert half["analysis_s"] == pytest.approx(b["analysis_s"] / 2)


def _timed_studies(cfg) -> list[dict]:
    """Stage times [s] of the timed `run_all.py --cores 2` studies with ``cfg``'s triaxial knobs
    (and its samples' own keys): the runs of benchmarks/results/paper_speed.json, then the
    studies among the ensemble members of against_pool.json (those are `--cores 2` runs too:
    benchmarks/README.md)."""
    from pathlib import Path

    res = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
    t = cfg.triaxial
    table = json.loads(json.dumps(cfg.to_dict()["triaxial_by_sample"]))  # (samples' own keys, as JSON)
    want = (t.strain_rate, t.mass_scaling, t.rate_control, t.timestep_factor, [list(p) for p in t.rate_schedule], table)
    runs = json.loads((res / "paper_speed.json").read_text())["runs"]
    out = [r["stages_s"] for r in runs if "--cores 2" in r["label"] and (
        r["knobs"]["strain_rate"], r["knobs"]["triaxial.mass_scaling"], r["knobs"]["rate_control"],
        r["knobs"].get("timestep_factor", 0.3), r["knobs"].get("rate_schedule", []), {}) == want]
    pool = json.loads((res / "against_pool.json").read_text()) if (res / "against_pool.json").exists() else {}
    for row in pool.values():
        for d, stages in row.get("studies", {}).items():
            study = row.get("study_configs", {}).get(d)  # the whole study's, where stored
            c = (study or row["config"])["triaxial"]
            if (c["strain_rate"], c["mass_scaling"], c["rate_control"], c["timestep_factor"],
                    [list(p) for p in c.get("rate_schedule", [])], (study or {}).get("triaxial_by_sample", {})) == want:
                out.append(stages)
    return out


@pytest.mark.parametrize("preset", ["paper", "paper_peak"])
def test_cost_estimate_matches_the_timed_paper_study(preset):
    """The --dry-run estimate of `run_all.py --preset P --cores 2` (the preparation on 2 ranks,
    the three tests at once on one core each: jobs.triaxial_seconds, the analyses in 2 processes,
    less what a core the tests leave idle analyses meanwhile)
    against the timed run of that command (benchmarks/results), stage by stage: the rates it uses
    were measured on the `paper` preset, so each DEM stage must come within 10 % (the machine's
    own run-to-run spread is ~5 %; `paper_peak` only differs in its shear time) and the analyses
    within 15 % (the same 63 snapshots took 139-168 s in the timed studies); a preset changed
    without a new timed run fails here."""
    from mesoscales.config import load
    from mesoscales.dem.jobs import analyses_left_after_tests, triaxial_seconds
    from mesoscales.dem.study import estimate_cost

    cfg = load(preset)
    timed = _timed_studies(cfg)
    assert timed, f"no timed `--cores 2` run of the {preset} preset's knobs in benchmarks/results"
    st = timed[-1]
    est = estimate_cost(cfg, ranks=2)
    prep = sum(v for k, v in st.items() if k.startswith("preparation "))
    tri, idle = triaxial_seconds(cfg, list(cfg.preparation.names), 2, idle=True)
    assert est["preparation_s"] == pytest.approx(prep, rel=0.1)
    assert tri == pytest.approx(st["triaxial tests (wall time)"], rel=0.1)
    ana = analyses_left_after_tests(est["analysis_s"], idle, len(cfg.preparation.names)) / 2
    assert ana == pytest.approx(st["analyses"], rel=0.15)


def test_adaptive_rate_in_a_triaxial_test(ci_study):
    """rate_control = "kinetic" in a real test: every record's rate is the law applied to the
    previous record's rate and kinetic / elastic energy ratio (exactly), it stays within its
    bounds, it does change, and the time per strain follows the recorded rates."""
    from mesoscales.config import load
    from mesoscales.dem.protocol import adapt_rate, triaxial
    from mesoscales.io import read_packing_text

    pk = read_packing_text(ci_study[0] / "prepared_dense.txt")
    cfg = load("ci", overrides={"triaxial.strain": 0.02, "triaxial.snapshot_every": 0.02, "triaxial.strain_rate": 2.5,
                                "triaxial.rate_control": "kinetic", "triaxial.max_strain_rate": 10.0,
                                "triaxial.kinetic_target": 3e-3})
    r = triaxial(pk, cfg).records
    rate, K = r["axial_strain_rate"], r["kinetic_elastic_ratio"]
    assert rate[0] == 2.5
    for k in range(1, rate.size):
        assert rate[k] == adapt_rate(rate[k - 1], K[k - 1], cfg.triaxial)
    assert rate.min() >= 2.5 and rate.max() <= 10.0 and np.unique(rate).size > 3
    # a record's rate is the one in force since the previous record: strain over time increments
    de = np.diff(r["axial_strain"]) / np.diff(r["time"])
    assert de == pytest.approx(rate[1:], rel=1e-6)


def test_rate_schedule_law_and_errors():
    """rate_control = "schedule": strain_rate x the factor of the last pair reached; its bounds,
    the shear time (sum of segment / rate: 0.04/0.5 + 0.06/1 + 0.1/2 = 0.19 s at 1 /s to 20 %),
    the cost estimate from it, and a clear error for every malformed schedule."""
    from mesoscales.config import ConfigError, TriaxialConfig, load
    from mesoscales.dem.protocol import adapt_rate
    from mesoscales.dem.study import estimate_cost

    sch = ((0.0, 0.5), (0.04, 1.0), (0.10, 2.0))
    tc = TriaxialConfig(strain=0.2, strain_rate=1.0, rate_control="schedule", rate_schedule=sch)
    tc.validate()
    assert tc.rate_bounds == (0.5, 2.0)
    assert [tc.scheduled_rate(e) for e in (0.0, 0.039, 0.04, 0.0999999999999, 0.15)] == [0.5, 0.5, 1.0, 2.0, 2.0]
    assert adapt_rate(0.5, float("nan"), tc, eps=0.05) == 1.0  # the schedule, whatever K
    assert tc.shear_time() == pytest.approx(0.19)
    assert TriaxialConfig(strain=0.2, strain_rate=2.0).shear_time() == pytest.approx(0.1)
    over = {"triaxial.rate_control": "schedule", "triaxial.rate_schedule": [[0.0, 0.5], [0.04, 1.0], [0.1, 2.0]]}
    cfg = load("paper", overrides=over)  # nested TOML lists become tuples; the config round-trips
    assert cfg.triaxial.rate_schedule == sch
    base = load("paper", overrides={"triaxial.rate_control": "constant", "triaxial.rate_schedule": []})
    assert estimate_cost(cfg)["triaxial_steps"] == pytest.approx(
        estimate_cost(base)["triaxial_steps"] * 0.19 / (0.2 / 1.0))  # same strain_rate: 0.19 s against 0.2 s
    bad = [({"triaxial.rate_schedule": [[0.0, 0.5]]}, "rate_control"),  # a schedule that would be ignored
           ({"triaxial.rate_control": "schedule"}, "needs triaxial.rate_schedule"),
           ({**over, "triaxial.rate_schedule": [[0.01, 0.5]]}, "must start at 0"),
           ({**over, "triaxial.rate_schedule": [[0.0, 0.5], [0.0, 1.0]]}, r"rate_schedule\[1\] from_strain"),
           ({**over, "triaxial.rate_schedule": [[0.0, 0.5], [0.3, 1.0]]}, r"rate_schedule\[1\] from_strain"),
           ({**over, "triaxial.rate_schedule": [[0.0, 0.0]]}, r"rate_schedule\[0\] factor"),
           ({**over, "triaxial.rate_schedule": [[0.0, 0.5, 1.0]]}, r"rate_schedule\[0\] = "),
           ({**over, "triaxial.rate_schedule": [0.5]}, r"rate_schedule\[0\] = ")]
    for o, msg in bad:
        with pytest.raises(ConfigError, match=msg):
            load("paper", overrides=o)


def test_rate_schedule_in_a_triaxial_test(ci_study):
    """A scheduled rate in a real test: every record's rate is the schedule's at the previous
    record's strain (the switch is made at the log points), both rates occur, and the strain over
    time between records follows them."""
    from mesoscales.config import load
    from mesoscales.dem.protocol import triaxial
    from mesoscales.io import read_packing_text

    pk = read_packing_text(ci_study[0] / "prepared_dense.txt")
    cfg = load("ci", overrides={"triaxial.strain": 0.02, "triaxial.snapshot_every": 0.02, "triaxial.strain_rate": 5.0,
                                "triaxial.rate_control": "schedule", "triaxial.rate_schedule": [[0.0, 0.5], [0.01, 1.0]]})
    r = triaxial(pk, cfg).records
    rate, eps = r["axial_strain_rate"], r["axial_strain"]
    assert rate[0] == 2.5
    for k in range(1, rate.size):
        assert rate[k] == cfg.triaxial.scheduled_rate(eps[k - 1])
    assert set(np.unique(rate)) == {2.5, 5.0}
    de = np.diff(eps) / np.diff(r["time"])
    assert de == pytest.approx(rate[1:], rel=1e-6)


def test_secant_friction_step_law():
    """preparation.friction_step = "secant": on an exact straight line e = a + b ln(mu) the
    factor lands the next stage on the target (to round-off); it is clipped to
    [friction_factor_min, friction_factor], falls back to the fixed factor with fewer than two
    states or where e did not fall, and "fixed" always gives the fixed factor."""
    import math

    from mesoscales.config import ConfigError, load
    from mesoscales.dem.protocol import friction_step_factor

    pc = load("ci", overrides={"preparation.friction_step": "secant"}).preparation
    line = [(math.log(mu), 0.9 + 0.05 * math.log(mu)) for mu in (0.7, 0.49)]
    f = friction_step_factor(line, 0.9 + 0.05 * math.log(0.2), 0.7, pc)
    assert f == pytest.approx(0.2 / 0.49, rel=1e-12)
    assert friction_step_factor(line, 0.9 + 0.05 * math.log(0.45), 0.7, pc) == 0.7  # nearer than one fixed step
    assert friction_step_factor(line, 0.0, 0.7, pc) == pc.friction_factor_min  # far away: at most 1 / 0.25 per stage
    assert friction_step_factor(line[:1], 0.5, 0.7, pc) == 0.7
    assert friction_step_factor([line[0], (line[1][0], line[0][1] + 0.01)], 0.5, 0.7, pc) == 0.7  # e rose
    fixed = load("ci").preparation
    assert fixed.friction_step == "fixed" and friction_step_factor(line, 0.5, 0.7, fixed) == 0.7
    with pytest.raises(ConfigError, match="preparation.friction_step = 'bisect' must be 'fixed' or 'secant'"):
        load("ci", overrides={"preparation.friction_step": "bisect"})
    with pytest.raises(ConfigError, match="preparation.friction_factor_min"):
        load("ci", overrides={"preparation.friction_factor_min": 0.8})


def test_secant_friction_steps_reach_the_targets_in_fewer_steps(monkeypatch, lammps_available):
    """A ci preparation of the loose and medium samples with friction_step = "secant" reaches
    both targets within the tolerance, in fewer DEM steps than the fixed ladder of the same
    preparation (measured 169k against 251k steps: the secant skips friction stages of the
    medium sample), and at least one of its stages took a factor below the fixed one (the secant
    acted), each within [friction_factor_min, friction_factor]. (The dense target is left out: in
    a 300-sphere box under DEM model 3's walls the secant's frictionless compaction after medium
    stops at e = 0.797, above the ci dense target 0.78 that the fixed ladder reaches at 0.784;
    that the fixed law always gives friction_factor is test_secant_friction_step_law's.)"""
    from mesoscales.config import load
    from mesoscales.dem import protocol

    law, factors = protocol.friction_step_factor, []

    def spy(*a):
        factors.append(law(*a))
        return factors[-1]

    monkeypatch.setattr(protocol, "friction_step_factor", spy)
    two = {"preparation.void_ratios": [0.84, 0.80], "preparation.names": ["loose", "medium"]}
    fixed = protocol.prepare(load("ci", overrides=two))
    assert fixed.states[-1].void_ratio == pytest.approx(0.80, abs=0.005)
    fixed_steps = sum(s["steps"] for s in fixed.stages)
    factors.clear()
    sc = load("ci", overrides={**two, "preparation.friction_step": "secant"})
    sec = protocol.prepare(sc)
    for st, tgt in zip(sec.states, sc.preparation.void_ratios):
        assert abs(st.void_ratio - tgt) <= sc.preparation.void_ratio_tol
    assert sum(s["steps"] for s in sec.stages) < fixed_steps
    assert min(factors) < sc.preparation.friction_factor - 1e-9
    assert all(sc.preparation.friction_factor_min <= f <= sc.preparation.friction_factor for f in factors)


def test_an_unreadable_dem_product_is_not_done_and_bad_jobs_refused(tmp_path):
    """A DEM product that cannot be read back (cut short; a config attribute that is not JSON)
    does not count as done, so `run_dem` would run that step again instead of crashing on it or
    reusing it; and `run_dem` refuses a job count that is not an integer >= 1, naming it, before
    any LAMMPS work (the directory stays empty)."""
    from mesoscales.config import load
    from mesoscales.dem.study import _config_matches, dem_done, run_dem

    cfg = load("ci")
    (tmp_path / "macro_loose.nc").write_bytes(b"CDF\x01 cut short")
    xr.Dataset(attrs={"config": "{not json"}).to_netcdf(tmp_path / "macro_medium.nc")
    for name in ("loose", "medium"):
        xr.Dataset().to_netcdf(tmp_path / f"snapshots_{name}.nc")
        assert not _config_matches(tmp_path / f"macro_{name}.nc", cfg)
    assert dem_done(cfg, tmp_path) == (False, [])
    empty = tmp_path / "empty"
    empty.mkdir()
    for jobs in (0, 1.5, -2):
        with pytest.raises(ValueError, match=rf"jobs = {jobs!r} must be an integer >= 1"):
            run_dem(cfg, empty, jobs=jobs)
    assert not any(empty.iterdir())


def test_triaxial_progress_line(monkeypatch):
    """The triaxial's progress line (run_all's screen and log): strain reached of the target,
    seconds since the test started, and the ETA as the elapsed time scaled by the strain left
    over the strain done (none before any strain)."""
    import time

    from mesoscales.dem.study import _eta_printer

    clock = iter([100.0, 130.0, 160.0])
    monkeypatch.setattr(time, "perf_counter", lambda: next(clock))
    lines: list[str] = []
    report = _eta_printer("medium", 0.2, lines.append)
    report(0.0)
    report(0.05)  # 60 s for 5 %: 15 % left takes 180 s
    assert lines == ["triaxial medium:   0.0 % of 20 %,     30 s elapsed, ETA      ?",
                     "triaxial medium:   5.0 % of 20 %,     60 s elapsed, ETA    180 s"]


def test_stages_that_do_not_converge_are_named(ci_study):
    """A preparation stage or an isotropic consolidation that does not reach its target within
    preparation.max_stage_steps is a DEMError naming the stage, the limit and where it stood
    (the servo may be unstable, or the limit too low), not an endless run or a silent result."""
    from mesoscales.config import load
    from mesoscales.dem.engine import DEMError
    from mesoscales.dem.protocol import prepare, triaxial
    from mesoscales.io import read_packing_text

    out, _ = ci_study
    short = load("ci", overrides={"preparation.max_stage_steps": 1000})
    with pytest.raises(DEMError, match=r"preparation stage 'growth' did not reach equilibrium at 20000 Pa within "
                                       r"preparation.max_stage_steps = 1000 \(p = .* Pa, e = "):
        prepare(short)
    pk = read_packing_text(out / "prepared_dense.txt")
    with pytest.raises(DEMError, match=r"isotropic consolidation to 100000 Pa did not converge within "
                                       r"preparation.max_stage_steps = 1000 \(stresses \[.*\] Pa\); the servo may be "
                                       r"unstable: lower triaxial.servo_gain"):
        triaxial(pk, load("ci", overrides={"preparation.max_stage_steps": 1000, "triaxial.confining": 1e5}))
