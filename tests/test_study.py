"""The whole pipeline on the `ci` DEM results: every analysis product exists, opens with xarray,
validates against the schema; every figure is a non-empty PNG; a second run recomputes nothing."""
import json
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from mesoscales import schema


@pytest.fixture(scope="module")
def analysed(ci_study):
    out = ci_study[0]
    r = subprocess.run([sys.executable, str(Path(__file__).resolve().parents[1] / "workflows" / "run_all.py"), "--preset", "ci",
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    return out, r.stdout


def test_products_exist_and_validate(analysed):
    out, _ = analysed
    for name in ("chains.nc", "autocorr.nc", "network_stats.nc", "paths.nc"):
        with xr.open_dataset(out / name) as ds:
            schema.validate(ds)
            assert ds.sizes["sample"] == 3
    nets = sorted((out / "network").glob("*.nc"))
    assert len(nets) == 3 * 3 * 11  # network, flow, paths for 3 samples x 11 strains
    with xr.open_dataset(nets[0]) as ds:
        schema.validate(ds)


def test_figures_are_png(analysed):
    out, _ = analysed
    figs = sorted((out / "figures").glob("*.png"))
    assert len(figs) == 13  # Figs. 3-9, 11, 12, 14, 15, the pressure slice, the chain-definition chart
    for f in figs:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000


def test_report_and_summary(analysed):
    out, _ = analysed
    text = (out / "report.md").read_text()
    assert "| loose |" in text and "fig15_travel_distance.png" in text
    shown = re.findall(r"!\[(\w+)\]", text)  # the figures in the paper's order, then the others
    assert shown[:3] == ["fig3_stress_strain", "fig4_chains", "fig5_chain_statistics"]
    assert shown[-4:] == ["fig14_paths", "fig15_travel_distance", "chain_definitions", "pressure_slice"]
    s = json.loads((out / "summary.json").read_text())
    for name in ("loose", "medium", "dense"):
        v = s[name]
        assert 0.05 < v["chained_fraction_start"] < 0.5
        # the constriction mode sits below the pore mode (Fig. 12)
        assert v["constriction_mode"] < v["pore_mode"]
        # a particle that travels one mean radius on average can move: the cutoff is at most the
        # radius above which no pore passes, and the mean travel falls to 1 r_mean inside the grid
        assert 0 < v["transport_cutoff_start"] <= v["arrest_radius_start"] and v["transport_cutoff_start"] < 0.6
        with xr.open_dataset(out / "autocorr.nc") as ac:
            ok = ac["fit_ok"].sel(sample=name, phase="chained").values
        assert v["L_prime_chained_fit_ok_start"] == list(ok[0] == 1) and v["L_prime_chained_fit_ok_end"] == list(ok[-1] == 1)
    assert ("a flagged fit" in text) == any(not all(s[n][f"L_prime_chained_fit_ok_{at}"]) for n in s for at in ("start", "end"))
    # the permeability of the summary and the report is the one of each snapshot's flow file
    with xr.open_dataset(out / "paths.nc") as pa:
        k = pa["permeability"]
        strains = pa["strain"].values
        assert k.attrs["flow_axis"] == "x" and (k.values > 0).all()
    for name in ("loose", "medium", "dense"):
        for at, e in (("start", strains[0]), ("end", strains[-1])):
            with xr.open_dataset(out / "network" / f"flow_{name}_{e:.3f}.nc") as fl:
                assert s[name][f"permeability_{at}"] == float(fl["permeability"])
    assert "## Permeability (the flow along x, 10 Pa across)" in text


def test_report_cell_flags_unestimated_ratio():
    """A D-bar ratio that is not estimated (nan: fewer than MIN_PATHS paths stop in the core, as in
    a loose rolling-resistant sample at r <= 0.1 r_mean) reads '-' in the report, never 'nan'."""
    from mesoscales.study import _ratio_cell

    assert _ratio_cell(float("nan")) == "-" and _ratio_cell(2.345) == "2.3" and _ratio_cell(0.0) == "0.0"


def test_report_marks_flagged_autocorrelation_fits():
    """An L' whose exponential fit autocorr flagged (fit_ok = 0) is marked in the report's table,
    with the note saying why; the lengths of a summary made before the flags stay unmarked."""
    from mesoscales.study import _lengths

    v = {"L_prime_chained_start": [3.4, 35.1, 4.0], "L_prime_chained_fit_ok_start": [True, False, True]}
    assert _lengths(v, "start") == "3.40, 35.10\\*, 4.00"
    assert _lengths({"L_prime_chained_end": [3.4, 3.4, 4.1]}, "end") == "3.40, 3.40, 4.10"


def test_report_of_a_study_without_permeabilities():
    """A study analysed before the permeability joined its paths.nc: the summary says nan and the
    report has no permeability section (it does not read the files for one)."""
    from mesoscales.study import _permeability_lines

    assert _permeability_lines({"loose": {"permeability_start": float("nan")}, "dense": {}}, Path("/nonexistent")) == []


def test_realization_means_leave_flagged_fits_out():
    """The realizations' report averages L' over the fits that autocorr did not flag, and says how
    many it left out; with one value left there is no spread (nan), never a warning or a crash."""
    from mesoscales.study import _mean_sd_cell

    v = np.array([3.0, 4.0, 50.0])
    assert _mean_sd_cell(v) == "19 +- 27"
    assert _mean_sd_cell(v, [True, True, False]) == "3.5 +- 0.71 (1 flagged fits left out)"
    assert _mean_sd_cell(v, [True, False, False]) == "3 +- nan (2 flagged fits left out)"
    assert _mean_sd_cell(v, [False] * 3) == "nan +- nan (3 flagged fits left out)"
    assert _mean_sd_cell(np.array([0.6, np.inf])) == "inf +- nan"  # infinite arrest radii


def test_report_footnote_only_where_a_ratio_is_unestimated():
    """The scale-separation table's '-' footnote stands under it exactly when one of its cells is
    '-': a table of finite ratios carries no note about missing ones."""
    from mesoscales.study import _scale_separation_lines

    def summary(sep):
        return {"dense": {"scale_separation_start": dict(zip(("0.0", "0.1", "0.2", "0.3", "0.4", "0.5"), sep)),
                          "rev_size_chained_start": [20.0, 20.0, 24.0]}}

    full = _scale_separation_lines(summary([9.0, 8.0, 6.0, 4.0, 2.0, 0.5]))
    gap = _scale_separation_lines(summary([float("nan"), 8.0, 6.0, 4.0, 2.0, 0.5]))
    assert not any("'-': fewer than" in ln for ln in full)
    assert "| dense | 9.0 | 8.0 | 6.0 | 4.0 | 2.0 | 0.5 | 20 x 20 x 24 |" in full
    assert "| dense | - | 8.0 | 6.0 | 4.0 | 2.0 | 0.5 | 20 x 20 x 24 |" in gap
    assert sum("'-': fewer than" in ln for ln in gap) == 1


def test_paths_curves_have_the_papers_shape(analysed):
    """D-bar falls with the particle radius (plateau then decay) and T-bar tends to 1."""
    out, _ = analysed
    with xr.open_dataset(out / "paths.nc") as pa:
        D = pa["mean_travel_distance_normalized"].isel(strain=0).values  # (sample, radius)
        T = pa["mean_tortuosity"].isel(strain=0).values
    assert np.all(D[:, 0] > 2 * D[:, -1])
    assert np.all(np.nanmin(T, axis=1) >= 1.0) and np.all(T[:, -1] < T[:, 0] + 1e-12)


def test_rerun_recomputes_nothing(analysed):
    out, _ = analysed
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.nc")}
    r = subprocess.run([sys.executable, str(Path(__file__).resolve().parents[1] / "workflows" / "run_all.py"), "--preset", "ci",
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    after = {p: p.stat().st_mtime_ns for p in out.rglob("*.nc") if p in before}
    changed = [p.name for p in before if after.get(p) != before[p] and p.name not in ("network_stats.nc", "paths.nc")]
    assert not changed


def test_open_study_and_accessor(analysed):
    """open_study gives every product as a group; ds.meso.plot draws each product's panel."""
    import mesoscales
    from mesoscales import plotting

    out, _ = analysed
    tree = mesoscales.open_study(out)
    groups = ["preparation", "macro", "snapshots", "chains", "autocorr", "network_stats", "paths"]
    assert list(tree.children) == groups  # the same order every time
    assert list(mesoscales.open_study(out, snapshots=False).children) == [g for g in groups if g != "snapshots"]
    assert tree["paths"].to_dataset()["sample"].values.tolist() == ["loose", "medium", "dense"]
    fig, axs = plotting.plt.subplots(1, 5)
    for ax, g in zip(axs, ("macro", "chains", "autocorr", "network_stats", "paths")):
        assert tree[g].to_dataset().meso.product == g
        bare = tree[g].to_dataset()
        bare.attrs.pop("product", None)  # a product written by other code: named from its variables
        assert bare.meso.product == g
        assert tree[g].to_dataset().meso.plot(ax=ax) is ax
        assert ax.lines  # something was drawn
        legend = ax.get_legend()  # and each line is named: the samples, or the four radius PDFs
        assert legend is not None and len(legend.get_texts()) >= 3, g
    assert [t.get_text() for t in axs[3].get_legend().get_texts()] == ["pore", "constriction", "grain", "non_chained_grain"]
    assert axs[3].get_title() == "loose at 0 % strain"
    with pytest.raises(TypeError, match="unknown keyword\\(s\\) sampel; it takes sample, strain"):
        tree["network_stats"].to_dataset().meso.plot(ax=axs[3], sampel="dense")  # not the default panel, silently
    with pytest.raises(ValueError, match="no standard plot for product 'snapshots'"):
        tree["snapshots"].to_dataset().meso.plot()
    # a strain that was not saved (xarray's nearest match drew another one, silently), a sample or
    # phase that is not there (a KeyError from xarray): named, with what there is
    for g, kw, words in [("network_stats", {"strain": 0.55}, "strain = 0.55 is not a saved strain (0, 0.02, "),
                         ("paths", {"strain": 0.01}, "strain = 0.01 is not a saved strain"),
                         ("network_stats", {"sample": "nope"}, "sample = 'nope' is not one of loose, medium, dense"),
                         ("autocorr", {"phase": "all"}, "phase = 'all' is not one of chained, non_chained")]:
        with pytest.raises(ValueError, match=re.escape(words)):
            tree[g].to_dataset().meso.plot(ax=axs[0], **kw)
    assert tree["paths"].to_dataset().meso.plot(ax=axs[0], strain=0.2) is axs[0]
    plotting.plt.close(fig)
    with pytest.raises(ValueError, match="not a mesoscales product"):
        xr.Dataset({"x": ("n", [1.0])}).meso.product
    nets = mesoscales.open_network(out, "dense", 0.0)
    assert set(nets) == {"network", "flow", "paths"}
    with pytest.raises(FileNotFoundError, match="sample names"):
        mesoscales.open_network(out, "nope", 0.0)
    with pytest.raises(FileNotFoundError, match="no realization_1 \\(realizations there: none\\)"):
        mesoscales.open_network(out, "dense", 0.0, realization=1)
    with pytest.raises(NotADirectoryError, match="macro_dense.nc is a file: open_study takes a results directory"):
        mesoscales.open_study(out / "macro_dense.nc")
    with pytest.raises(FileNotFoundError, match="results directory .*absent does not exist"):
        mesoscales.open_study(out / "absent")
    (out / "empty").mkdir(exist_ok=True)  # a directory, but nothing of ours in it
    with pytest.raises(FileNotFoundError, match="no mesoscales products in .*empty"):
        mesoscales.open_study(out / "empty")
    (out / "empty").rmdir()
    from mesoscales.dem.study import open_macro  # mesoscales fig3 FILE said "results directory FILE does not exist"

    with pytest.raises(FileNotFoundError, match="macro_dense.nc is a file, not a results directory"):
        open_macro(out / "macro_dense.nc")


def test_realizations_stack_and_report(analysed, tmp_path):
    """Two realization directories (here copies of one study, so the spread is exactly 0) are
    stacked along `realization`; the realization report and its band figure are written."""
    import shutil

    import mesoscales
    from mesoscales.study import realization_report

    out, _ = analysed
    for k in range(2):
        d = tmp_path / f"realization_{k}"
        d.mkdir()
        for f in list(out.glob("*.nc")) + [out / "summary.json"]:
            shutil.copy(f, d / f.name)
    tree = mesoscales.open_study(tmp_path, snapshots=False)
    pa = tree["paths"].to_dataset()
    assert pa.sizes["realization"] == 2
    # with the snapshots: one group per realization (their ragged contact tables do not stack)
    full = mesoscales.open_study(tmp_path)
    single = mesoscales.open_study(out)["snapshots"].to_dataset()
    for k in range(2):
        xr.testing.assert_equal(full[f"snapshots/realization_{k}"].to_dataset(), single)
    assert "snapshots" not in tree.children
    mean, std = pa.meso.mean_std()
    assert float(np.nanmax(std["mean_travel_distance"].values)) == 0.0
    xr.testing.assert_allclose(mean["mean_travel_distance"], pa["mean_travel_distance"].isel(realization=0, drop=True))
    # a known spread: members x and 2x have mean 1.5x and standard deviation (ddof = 1) x / sqrt(2)
    x = pa["mean_travel_distance"].isel(realization=0, drop=True)
    spread = pa.copy(deep=True)
    spread["mean_travel_distance"].loc[{"realization": 1}] = 2 * x
    spread["arrest_radius"][:] = 1e-4  # finite everywhere (the CI study's loose sample moves at every radius: inf)
    spread["arrest_radius"].loc[{"realization": 1, "sample": "dense"}] = np.inf  # one member inf: spread undefined
    mean, std = spread.meso.mean_std()
    xr.testing.assert_allclose(mean["mean_travel_distance"], 1.5 * x)
    xr.testing.assert_allclose(std["mean_travel_distance"], np.abs(x) / np.sqrt(2))
    assert np.isnan(std["arrest_radius"].sel(sample="dense")).all()
    assert (std["arrest_radius"].sel(sample="loose") == 0).all()
    # a variable without the realization dimension (one value for every member) is kept in every
    # case, as its own mean with a NaN spread (it was dropped with several members, kept with none)
    shared = xr.DataArray(np.arange(spread.sizes["sample"]), dims="sample")
    for d in (spread, spread.isel(realization=[0]), spread.isel(realization=0, drop=True)):
        mean, std = d.assign(shared=shared).meso.mean_std()
        np.testing.assert_array_equal(mean["shared"], shared)
        assert std["shared"].dtype.kind == "f" and np.isnan(std["shared"]).all()
        assert list(mean.data_vars) == list(std.data_vars)
    # one member, or no realization dimension: the mean is the member, the spread NaN (not 0)
    # (integer variables' spread is a float NaN: it was a cast of NaN to int, a garbage number)
    for one in (pa.isel(realization=[0]), pa.isel(realization=0, drop=True)):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            mean, std = one.meso.mean_std()
        xr.testing.assert_allclose(mean["mean_travel_distance"], x)
        assert set(std.data_vars) == set(mean.data_vars) and "mean_travel_distance" in std
        assert all(std[v].dtype.kind == "f" and np.isnan(std[v]).all() for v in std.data_vars)
    # the panels of stacked products: macro draws each sample's mean and its band
    from mesoscales import plotting

    fig, (ax0, ax1) = plotting.plt.subplots(1, 2)
    macro = tree["macro"].to_dataset()
    assert macro.sizes["realization"] == 2 and macro.meso.plot(ax=ax0) is ax0
    assert [t.get_text() for t in ax0.get_legend().get_texts()] == ["loose", "medium", "dense"]
    dense = macro.sel(sample="dense").isel(realization=0)
    np.testing.assert_allclose(ax0.lines[2].get_ydata(), dense["deviatoric_stress"] / 1e3)  # identical copies: the mean
    assert tree["network_stats"].to_dataset().meso.plot(ax=ax1, sample="dense") is ax1
    assert ax1.get_title() == "dense at 0 % strain (mean of 2 realizations)"
    plotting.plt.close(fig)
    with pytest.raises(FileNotFoundError, match=r"a study of 2 realizations: give realization= one of \[0, 1\]"):
        mesoscales.open_network(tmp_path, "dense", 0.0)
    rep = realization_report(tmp_path)
    assert "+-" in rep.read_text()
    k = json.loads((tmp_path / "realization_0" / "summary.json").read_text())["loose"]["permeability_start"]
    assert f"| permeability at 0 % [m2] | {k:.3g} +- 0 |" in rep.read_text()  # two copies: no spread
    png = tmp_path / "figures" / "realizations.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def _data_equal(a: Path, b: Path) -> list[str]:
    """Names of the data variables that differ between two netCDF files (values, not attributes)."""
    with xr.open_dataset(a) as x, xr.open_dataset(b) as y:
        assert set(x.data_vars) == set(y.data_vars)
        return [v for v in x.data_vars if not x[v].equals(y[v])]


def test_killed_run_resumes_to_identical_results(analysed, tmp_path):
    """Kill run_all in the middle of the second sample's triaxial (after its first checkpoint),
    start it again (now with --jobs 2): the second sample resumes from its checkpoint, and every
    DEM and analysis product equals the uninterrupted serial run's, value for value. The
    preparation and the first sample's test are copied from that run before the start (the
    products run_all would have made first; making them again cost 2 of this test's 3 minutes,
    and that they come out the same is test_a_triaxial_knob_changed_reuses_the_preparation's and
    test_run_all_on_two_cores's)."""
    import signal
    import time

    ref, _ = analysed
    script = str(Path(__file__).resolve().parents[1] / "workflows" / "run_all.py")
    out = _copy_study(ref, tmp_path / "killed", ("preparation.nc", "prepared_loose.txt", "prepared_medium.txt",
                                                  "prepared_dense.txt", "snapshots_loose.nc", "macro_loose.nc"))
    copied = {f: f.stat().st_mtime_ns for f in out.iterdir()}
    proc = subprocess.Popen([sys.executable, script, "--preset", "ci", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        t0 = time.time()
        ck = out / "restart" / "medium" / "checkpoint.json"
        while not ck.exists():
            assert proc.poll() is None, "run_all ended before it could be killed"
            assert time.time() - t0 < 900
            time.sleep(0.5)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert (out / "macro_loose.nc").exists() and not (out / "snapshots_medium.nc").exists()
    for f in out.glob("*.nc"):  # files are renamed into place when complete: whatever exists opens
        xr.open_dataset(f).close()
    r = subprocess.run([sys.executable, script, "--preset", "ci", "--out", str(out), "--jobs", "2"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    names = ["preparation.nc"] + [f"{k}_{s}.nc" for k in ("snapshots", "macro") for s in ("loose", "medium", "dense")]
    names += ["chains.nc", "autocorr.nc", "network_stats.nc", "paths.nc"]
    for n in names:
        assert not _data_equal(ref / n, out / n), n
    nets = sorted(p.name for p in (ref / "network").glob("*.nc"))
    assert nets == sorted(p.name for p in (out / "network").glob("*.nc"))
    for n in nets[::7]:
        assert not _data_equal(ref / "network" / n, out / "network" / n), n
    assert {f: f.stat().st_mtime_ns for f in copied} == copied  # taken as done, not made again


def _descendants(pid: int) -> set[int]:
    """The process ids of every descendant of ``pid`` now (Linux /proc)."""
    found, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except OSError:  # ended meanwhile
                continue
            todo += [c for c in kids if c not in found]
            found.update(kids)
    return found


def test_sigterm_ends_the_run_and_every_process_it_started(analysed, tmp_path):
    """SIGTERM to run_all --cores 2 alone (as kill or a scheduler's time limit sends it) while a
    slow sample's DEM job runs and the free core analyses the ended samples' snapshots
    (EarlyAnalyses): run_all exits with 128 + 15, and within seconds none of the processes it
    started is left (before, the early analyses ran on, orphaned, to the end of their samples;
    the DEM job died only when it next wrote a line to its closed pipe). The preparation is the
    finished study's, copied; the tests go to 3 % strain, the loose one 16x slower."""
    import signal
    import time

    ref, _ = analysed
    script = str(Path(__file__).resolve().parents[1] / "workflows" / "run_all.py")
    out = _copy_study(ref, tmp_path / "term", ("preparation.nc", "prepared_loose.txt", "prepared_medium.txt",
                                                "prepared_dense.txt"))
    proc = subprocess.Popen([sys.executable, script, "--preset", "ci", "--cores", "2", "--out", str(out),
                             "--set", "triaxial.strain=0.03", "--set", "triaxial.snapshot_every=0.01",
                             "--set", "triaxial_by_sample.loose.strain_rate=0.3125"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        t0 = time.time()
        log = out / "run_all.log"
        while not (log.exists() and "on the free core" in log.read_text()):
            assert proc.poll() is None, "run_all ended before the early analyses started"
            assert time.time() - t0 < 600
            time.sleep(0.2)
        kids = _descendants(proc.pid)
        assert len(kids) >= 2  # the loose DEM job and the early analyses (and their helpers)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 128 + signal.SIGTERM
        t1 = time.time()
        while [k for k in kids if Path(f"/proc/{k}").exists()] and time.time() - t1 < 10:
            time.sleep(0.1)
        left = [Path(f"/proc/{k}/cmdline").read_bytes().replace(b"\0", b" ")[:100] for k in kids if Path(f"/proc/{k}").exists()]
        assert not left, left
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert "early analyses of medium, dense stopped" in (out / "run_all.log").read_text()


def _same_values(made: list[Path], ref_dir: Path) -> None:
    """Each file of ``made`` has the data of its namesake in ``ref_dir``, value for value (NaN
    equal to NaN)."""
    for f in made:
        with xr.open_dataset(f) as a, xr.open_dataset(ref_dir / f.name) as b:
            for v in a.data_vars:
                assert np.array_equal(a[v].values, b[v].values, equal_nan=a[v].dtype.kind == "f"), (f.name, v)


def test_dask_client_computes_the_same_files(analysed, tmp_path):
    """``analyse_study(client=...)`` on a local dask cluster of 2 worker processes: the
    per-snapshot networks, flows and paths equal the serial run's, value for value."""
    import shutil

    from distributed import Client, LocalCluster

    from mesoscales.study import analyse_study

    out, _ = analysed
    for f in ("preparation.nc", "snapshots_loose.nc", "macro_loose.nc"):
        shutil.copy(out / f, tmp_path / f)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        analyse_study(tmp_path, progress=None, client=client)
    made = sorted((tmp_path / "network").glob("*.nc"))
    assert len(made) == 3 * xr.open_dataset(tmp_path / "snapshots_loose.nc").sizes["strain"]
    _same_values(made, out / "network")


def test_run_all_dask_runs_the_analyses_on_the_cluster(analysed, tmp_path):
    """``run_all.py --dask ADDRESS`` on a study whose DEM is done: a local cluster of 2 worker
    processes (another process than run_all, as a user's scheduler is) computes every per-snapshot
    product, each equal value for value to the serial run's, and the study ends with its report."""
    from distributed import Client, LocalCluster

    out, _ = analysed
    dem = ("preparation", "prepared_", "snapshots_", "macro_", "dem_config")
    d = _copy_study(out, tmp_path / "study", names=tuple(f.name for f in out.iterdir()
                                                          if f.is_file() and f.name.startswith(dem)))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        def transitions():  # the task state changes each worker has made so far
            return sum(client.run(lambda dask_worker: dask_worker.state.transition_counter).values())

        before = transitions()
        r = subprocess.run([sys.executable, str(Path(__file__).resolve().parents[1] / "workflows" / "run_all.py"),
                            "--preset", "ci", "--out", str(d), "--dask", cluster.scheduler_address],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-2000:]
        n_snap = 3 * 11
        assert transitions() - before >= 2 * n_snap  # the workers ran them (each task takes several changes)
    made = sorted((d / "network").glob("*.nc"))
    assert len(made) == len(list((out / "network").glob("*.nc"))) == 3 * 3 * 11
    _same_values(made, out / "network")
    assert (d / "report.md").exists() and not (d / "dem_prepare.log").exists()  # no DEM was run


def test_ranks_share_the_snapshot_analyses(analysed, tmp_path):
    """``analyse_share`` on ranks 0 and 1 of 2 (as every MPI rank runs it after the DEM) splits the
    missing snapshots between them, computes each once (together: all of them, value for value the
    serial run's files) and leaves nothing for :func:`analyse_study` to compute; a rank outside
    [0, n_ranks) is refused."""
    import shutil

    from mesoscales.study import analyse_share, analyse_study

    out, _ = analysed
    for f in ("preparation.nc", "snapshots_loose.nc", "macro_loose.nc"):
        shutil.copy(out / f, tmp_path / f)
    n_snap = xr.open_dataset(tmp_path / "snapshots_loose.nc").sizes["strain"]
    counts = [analyse_share(tmp_path, rank=r, n_ranks=2) for r in (0, 1)]
    assert counts == [(n_snap + 1) // 2, n_snap // 2]
    assert analyse_share(tmp_path, rank=0, n_ranks=2) == 0  # nothing left: nothing recomputed
    made = sorted((tmp_path / "network").glob("*.nc"))
    assert len(made) == 3 * n_snap
    _same_values(made, out / "network")
    lines = []
    analyse_study(tmp_path, progress=lines.append)
    assert not [s for s in lines if s.startswith("network loose")]  # read, not computed
    with pytest.raises(ValueError, match="rank = 2"):
        analyse_share(tmp_path, rank=2, n_ranks=2)


def test_a_computed_product_is_the_file_it_wrote(analysed, tmp_path):
    """The per-snapshot network, flow and paths are returned as computed, not read back from
    their files, and opened lazily when they exist: both ways give identical datasets (values,
    dimensions, coordinates, attributes), so a serial run and one that reads the files a worker
    wrote compute the same summaries."""
    from mesoscales.study import _Plan, _snapshot_products

    out = analysed[0]
    plan = _Plan(out, None)
    args = list(plan.job_args(plan.samples[0], float(plan.strains[-1])))
    args[0] = tmp_path  # a fresh network directory: computed here
    made = _snapshot_products(*args)
    read = _snapshot_products(*args)
    assert all(t > 0 for t in made[3]) and read[3] == [0.0, 0.0, 0.0]
    for a, b in zip(made[:3], read[:3]):
        xr.testing.assert_identical(a, b.load())


def _copy_study(src: Path, out: Path, names: tuple[str, ...] | None = None) -> Path:
    """A copy of a finished study's products (not its figures, report or restart files), or of
    the top-level files ``names`` only."""
    import shutil

    out.mkdir()
    for f in [*src.glob("*.nc"), *src.glob("prepared_*.txt")] if names is None else [src / n for n in names]:
        shutil.copy2(f, out / f.name)
    if names is None:
        shutil.copytree(src / "network", out / "network")
    return out


def _moved_snapshot(out: Path, k: int = 3) -> float:
    """Move five spheres of the medium sample's ``k``-th snapshot by 1e-6 of their position (as a
    DEM rerun with other knobs in the same directory would); returns that snapshot's strain."""
    from mesoscales.io import write_dataset

    snap = xr.load_dataset(out / "snapshots_medium.nc")
    pos = snap["position"].values.copy()
    pos[0, k, :5] *= 1.0 + 1e-6  # five spheres moved by a micrometre in a millimetre
    snap["position"] = (snap["position"].dims, pos, snap["position"].attrs)
    write_dataset(snap, out / "snapshots_medium.nc")
    return float(snap["strain"].values[k])


def test_dry_run_reads_the_digests(analysed, tmp_path):
    """run_all --dry-run says what a run would do, by the same checks: nothing for a finished
    study; after one snapshot changed, the chains, the autocorrelation and that snapshot's
    networks (1 of 33); after a triaxial knob changed, the three tests and every analysis, not the
    preparation; after one sample's own knob changed (triaxial_by_sample), that sample's test. It
    writes nothing."""
    from mesoscales.study import analyses_left

    out = _copy_study(analysed[0], tmp_path / "study")
    files = lambda: {p: p.stat().st_mtime_ns for p in out.rglob("*")}

    def dry(*extra: str) -> str:
        r = subprocess.run([sys.executable, str(Path(__file__).resolve().parents[1] / "workflows" / "run_all.py"),
                            "--preset", "ci", "--out", str(out), "--dry-run", *extra], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-2000:]
        return r.stdout

    assert analyses_left(out) == {"chains": 0, "autocorr": 0, "snapshots": 0, "of_snapshots": 33}
    before = files()
    text = dry()
    assert "preparation done; triaxial done for ['loose', 'medium', 'dense']; analyses done -> about 0.0 min DEM + 0.0 min" in text
    _moved_snapshot(out)
    assert analyses_left(out) == {"chains": 1, "autocorr": 1, "snapshots": 1, "of_snapshots": 33}
    assert "analyses to run: chains, autocorr, networks of 1/33 snapshots" in dry()
    assert "analyses to run: chains, autocorr, networks of 1/33 snapshots" in dry("--skip-dem")
    text = dry("--set", "triaxial.strain_rate=2.0")
    assert "preparation done; triaxial done for none; analyses to run ->" in text
    # a key of one sample's own reruns that test only, and --samples drops the others' keys
    text = dry("--set", "triaxial_by_sample.dense.strain_rate=2.0")
    assert "preparation done; triaxial done for ['loose', 'medium']; analyses to run ->" in text
    assert "dense: time step" in text
    assert "samples loose, 1 realization" in dry("--set", "triaxial_by_sample.dense.strain_rate=2.0", "--samples", "loose")
    after = files()
    assert set(after) == set(before) and {p for p in before if after[p] != before[p]} == {out / "snapshots_medium.nc"}


def test_products_of_changed_inputs_are_recomputed(analysed, tmp_path, monkeypatch):
    """A product is reused only when it was made from the current inputs: after one snapshot's
    positions change (as when the DEM is rerun with other knobs in the same directory), that
    snapshot's network, flow and paths and the study-wide chains and autocorrelation are
    recomputed (and now match a fresh computation), every other snapshot's files are left as
    they were; a flow parameter changed recomputes flows and paths, not networks; a product
    without a digest (written before products carried one) is recomputed; so are the flows (and
    the paths that follow them, not the networks) after the flow method's version is raised."""
    from mesoscales.io import write_dataset
    from mesoscales.study import _Plan, _snap_key, _snapshot_products, analyse_study

    src = analysed[0]
    out = _copy_study(src, tmp_path / "study")
    mtimes = lambda: {p.name: p.stat().st_mtime_ns for p in [*out.glob("*.nc"), *(out / "network").glob("*.nc")]}
    assert not _Plan(out, None).todo()  # a copy of a finished study: nothing to do
    before = mtimes()

    e = _moved_snapshot(out)
    key = _snap_key("medium", e)
    assert _Plan(out, None).todo() == [("medium", e)]
    analyse_study(out, progress=None)
    after = mtimes()
    redone = {n for n in before if after[n] != before[n]} - {"snapshots_medium.nc", "network_stats.nc", "paths.nc"}
    assert redone == {"chains.nc", "autocorr.nc", f"network_{key}.nc", f"flow_{key}.nc", f"paths_{key}.nc"}
    fresh = tmp_path / "fresh"  # the recomputed snapshot's products are those of its new inputs
    fresh.mkdir()
    args = list(_Plan(out, None).job_args("medium", e))
    args[0] = fresh
    _snapshot_products(*args)
    for k in ("network", "flow", "paths"):
        assert not _data_equal(fresh / f"{k}_{key}.nc", out / "network" / f"{k}_{key}.nc"), k
    assert _data_equal(src / "network" / f"network_{key}.nc", out / "network" / f"network_{key}.nc")

    before = mtimes()
    analyse_study(out, params={"dp": 20.0}, progress=None)
    after = mtimes()
    redone = {n for n in before if after[n] != before[n]} - {"network_stats.nc", "paths.nc"}
    assert redone == {p.name for k in ("flow", "paths") for p in (out / "network").glob(f"{k}_*.nc")}

    ch = xr.load_dataset(out / "chains.nc")
    del ch.attrs["input_digest"]
    write_dataset(ch, out / "chains.nc")
    before = mtimes()
    analyse_study(out, params={"dp": 20.0}, progress=None)
    after = mtimes()
    # (the autocorrelation's digest still matches: the chains recomputed from the same inputs are the same)
    assert {n for n in before if after[n] != before[n]} == {"chains.nc", "network_stats.nc", "paths.nc"}

    import mesoscales.flow
    from mesoscales.study import _digest, _product_digest

    import mesoscales.network

    # version 1 adds nothing to the digest: the products made before methods had versions stay current
    with monkeypatch.context() as m:
        m.setattr(mesoscales.network, "METHOD_VERSION", 1)
        assert _product_digest("network", "x", 2.0) == _digest("network", "x", 2.0)
    assert mesoscales.network.METHOD_VERSION >= 2  # 2 since the facets' hydraulic radii
    assert _product_digest("network", "x", 2.0) != _digest("network", "x", 2.0)
    v = mesoscales.flow.METHOD_VERSION  # 2 since the pores beyond the walls are left out
    assert v >= 2 and _product_digest("flow", "x", 2.0) != _digest("flow", "x", 2.0)
    assert xr.open_dataset(out / "network" / f"flow_{key}.nc").attrs["method_version"] == v
    monkeypatch.setattr(mesoscales.flow, "METHOD_VERSION", v + 1)  # a change to the flow method that alters flows
    before = mtimes()
    analyse_study(out, params={"dp": 20.0}, progress=None)
    after = mtimes()
    redone = {n for n in before if after[n] != before[n]} - {"network_stats.nc", "paths.nc"}
    assert redone == {p.name for k in ("flow", "paths") for p in (out / "network").glob(f"{k}_*.nc")}
    with xr.open_dataset(out / "network" / f"flow_{key}.nc") as ds:
        assert ds.attrs["method_version"] == v + 1

    before = mtimes()  # a misspelt key is an error naming it, not a run that silently keeps the default
    with pytest.raises(ValueError, match="params: unknown key\\(s\\) 'angle'; the analyses take angle_deg, "):
        analyse_study(out, params={"angle": 30.0, "dp": 20.0}, progress=None)
    assert mtimes() == before


def test_digest_hashes_text_by_value():
    """A product's input digest hashes text by its characters: the ``sample`` names read from a
    netCDF char array come as str objects (the bytes of an object array are addresses, which
    differ between two reads of the same file), and from a variable-length string as fixed-width
    unicode; both give the digest the unicode text gives, so a rerun finds its products current
    whichever way their inputs were stored. Other objects are refused rather than hashed by address."""
    from mesoscales.study import _digest
    names = ["loose", "medium"]
    as_objects = [np.array([str(n) for n in names], dtype=object) for _ in range(2)]  # two reads: other objects
    assert _digest(as_objects[0]) == _digest(as_objects[1]) == _digest(np.array(names))
    assert _digest(np.array(["loose", "dense"], dtype=object)) != _digest(np.array(names))
    assert _digest(xr.DataArray(as_objects[0], dims="sample")) == _digest(np.array(names))
    with pytest.raises(TypeError, match="object array"):
        _digest(np.array([1, "a"], dtype=object))


def test_an_unreadable_product_is_recomputed(analysed, tmp_path):
    """A per-snapshot product that cannot be read back (cut short, e.g. copied off a full disk by
    another tool: our writers rename only whole files) has no input digest, so the next analysis
    recomputes it, and only it, instead of failing on it or taking it as done: the rewritten file
    holds the values of the original, and the paths made from it are kept (their digest is that of
    the flow's inputs, which are unchanged)."""
    from mesoscales.study import _Plan, _stored_digest, analyse_study

    src = analysed[0]
    out = _copy_study(src, tmp_path / "study")
    victim = sorted((out / "network").glob("flow_*.nc"))[1]
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 2])
    assert _stored_digest(victim) is None  # netCDF-C cannot open it: no digest, not an exception
    todo = _Plan(out, None).todo()
    assert len(todo) == 1  # that snapshot only
    before = {p.name: p.stat().st_mtime_ns for p in (out / "network").glob("*.nc")}
    analyse_study(out, progress=None)
    redone = {p.name for p in (out / "network").glob("*.nc") if p.stat().st_mtime_ns != before[p.name]}
    assert redone == {victim.name}
    assert not _data_equal(src / "network" / victim.name, victim)
    assert _Plan(out, None).todo() == []


def test_analyse_study_and_realization_report_refusals(tmp_path):
    """jobs must be a whole number >= 1 (refused before anything is read); a realization report
    needs realization_<k> directories; the first sample's radius (which sets the radius grid of
    the paths) needs preparation.nc, and then its snapshots or its prepared packing."""
    from mesoscales.study import _first_mean_radius, analyse_study, realization_report

    for jobs in (0, 1.5):
        with pytest.raises(ValueError, match=f"jobs = {jobs!r} must be an integer >= 1"):
            analyse_study(tmp_path, jobs=jobs)
    with pytest.raises(FileNotFoundError, match="no realization_<k> directories in "):
        realization_report(tmp_path)
    with pytest.raises(ValueError, match="no preparation.nc, which names the study's first sample"):
        _first_mean_radius(tmp_path)
    xr.Dataset({"void_ratio": ("sample", [0.7, 0.6])}, coords={"sample": ["loose", "dense"]}).to_netcdf(tmp_path / "preparation.nc")
    with pytest.raises(ValueError, match="neither snapshots_loose.nc nor prepared_loose.txt of the study's first sample"):
        _first_mean_radius(tmp_path)
    (tmp_path / "prepared_loose.txt").write_text("0.1 0.1 0.1 0.05\n0.3 0.1 0.1 0.07\n0.1 0.3 0.1 0.05\n0.1 0.1 0.3 0.07\n")
    assert _first_mean_radius(tmp_path) == pytest.approx(0.06)
