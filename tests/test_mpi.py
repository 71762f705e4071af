"""The DEM under ``mpiexec -n 2`` (the mpich wheel's launcher, a test dependency).

Domain decomposition changes the order of the force sums, so a 2-rank run equals the serial run
to round-off at first and drifts apart chaotically later; the tests compare where the two must
agree (the same state and a short servo sequence) and check that a whole run_all under 2 ranks
writes one complete, valid set of products.
"""
import json
import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]

# a 216-sphere jittered cubic lattice of touching spheres, half-width h (both scripts below)
LATTICE = r'''
import json, os, sys
import numpy as np
from mesoscales.config import load
from mesoscales.io import Packing
from mesoscales.dem.engine import Engine, PeriodicEngine
from mesoscales.dem.protocol import CellServo, WallServo, measure

cfg = load("ci")
m = 6
g = (np.arange(m) - (m - 1) / 2) * 1.97e-3
pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
rng = np.random.default_rng(0)
pos += rng.uniform(-2e-5, 2e-5, pos.shape)
r = 1e-3 * rng.uniform(0.985, 1.0, len(pos))
h = m / 2 * 1.97e-3
'''

# how both scripts end, as run_all and the CLI do: every rank finalizes MPI and exits together
# (a plain interpreter exit lets MPICH's Hydra SIGKILL the slower rank: status 9, seen in CI)
END = r'''
from mesoscales.dem._lammps import end_ranks
sys.exit(end_ranks(0))
'''

ENGINE_SCRIPT = LATTICE + r'''
periodic = len(sys.argv) > 2 and sys.argv[2] == "periodic"
if periodic:  # a cell a little smaller than the lattice: contacts across every face
    eng = PeriodicEngine(Packing(pos, r, np.array([[-0.99 * h, 0.99 * h]] * 3)), cfg.material, cfg.sample.density)
    servo = CellServo((0, 1, 2), np.full(3, 2e5), gain=100.0, max_rate=20.0)
else:
    eng = Engine(Packing(pos, r, np.array([[-h, h]] * 3)), cfg.material, cfg.sample.density)
    servo = WallServo((0, 1, 2), np.full(3, 2e5), gain=0.5, max_rate=20.0)
out = {"rank": eng.rank, "nprocs": eng.nprocs, "bcast": eng.broadcast([1.5, -2.25, float(eng.rank)]).tolist(),
       "stress": [], "unbalanced": []}
for k in range(4):
    mm = measure(eng, cfg, full=True)
    out["stress"].append(mm.stress.tolist())
    out["unbalanced"].append(mm.unbalanced)
    servo.update(eng, 100)
    eng.run(100)
c = eng.contacts(exact=True)  # the snapshot table: recomputed serially under MPI
pp = c.j >= 0
i, j, f = c.i[pp], c.j[pp], c.force[pp]
sw = i > j  # each pair as (min, max) with the force on the first
i, j, f = np.where(sw, j, i), np.where(sw, i, j), np.where(sw[:, None], -f, f)
o = np.lexsort((j, i))
out.update(n_contacts=int(pp.sum()), pairs=np.c_[i, j][o].tolist(), force=f[o].tolist(),
           n_wall=int((~pp).sum()), wall_force=np.sort(np.linalg.norm(c.force[~pp], axis=1)).tolist())
eng.close()
if out["rank"] == 0 or out["nprocs"] == 1:
    with open(sys.argv[1], "w") as fh:
        json.dump(out, fh)''' + END


def _mpiexec() -> str:
    exe = shutil.which("mpiexec", path=os.path.dirname(sys.executable))
    if exe is None:
        pytest.fail("mpiexec not found next to the Python interpreter (pip install mpich, a test dependency)")
    return exe


def _run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, **kw)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.mark.parametrize("mode", ["walls", "periodic"])
def test_two_ranks_match_serial_engine(tmp_path, lammps_available, mode):
    """Same 216-sphere packing, same servo sequence: rank 0's values reach every rank exactly;
    the wall stresses agree to 1e-9 over 400 steps (round-off: 2 ranks sum the forces in another
    order, and the difference grows chaotically from 1e-16); the snapshot contact table after
    those steps (recomputed serially from a restart under MPI) has the same pairs and forces to
    1e-6 of the largest (3e-8 seen; the misreported straddling pairs were off by 5e-2); the
    logged unbalanced-force ratio, from ``compute pair/local`` as it is, within 10 %. The same for a
    periodic cell (fix deform/pressure servo, pair-virial stress, contacts across the faces)."""
    script = tmp_path / "engine_run.py"
    script.write_text(ENGINE_SCRIPT)
    _run([sys.executable, str(script), str(tmp_path / "serial.json"), mode])
    _run([_mpiexec(), "-n", "2", sys.executable, str(script), str(tmp_path / "mpi.json"), mode])
    s = json.loads((tmp_path / "serial.json").read_text())
    m = json.loads((tmp_path / "mpi.json").read_text())
    assert (s["nprocs"], m["nprocs"]) == (1, 2) and m["rank"] == 0
    assert m["bcast"] == [1.5, -2.25, 0.0]  # rank 0's values, exactly
    assert np.allclose(m["stress"], s["stress"], rtol=1e-9)
    assert m["n_contacts"] == s["n_contacts"] > 100 and m["pairs"] == s["pairs"]
    scale = np.abs(s["force"]).max()
    assert np.abs(np.array(m["force"]) - s["force"]).max() < 1e-6 * scale
    if mode == "walls":
        assert m["n_wall"] == s["n_wall"] > 10
        assert np.allclose(m["wall_force"], s["wall_force"], rtol=1e-6)
    else:
        assert m["n_wall"] == s["n_wall"] == 0
    assert np.allclose(m["unbalanced"], s["unbalanced"], rtol=0.1)


ROWS_SCRIPT = LATTICE + r'''
eng = Engine(Packing(pos, r, np.array([[-0.995 * h, 0.995 * h]] * 3)), cfg.material, cfg.sample.density)
out = {"equal": [], "rows": []}
for k in range(3):
    eng.run(50)
    a, b = eng._gathered_pair_rows(), eng._dumped_pair_contacts()
    out["equal"].append(bool(a.shape == b.shape and np.array_equal(a, b)))
    out["rows"].append(int(a.shape[0]))
d = eng._rows_dir
out["shared"] = d is not None
eng.close()
out["removed"] = d is None or not os.path.exists(d)
if eng.rank == 0:
    with open(sys.argv[1], "w") as fh:
        json.dump(out, fh)''' + END


@pytest.mark.parametrize("shared", [True, False])
def test_contact_tables_gathered_in_binary_equal_the_dump(tmp_path, lammps_available, shared):
    """Under 2 ranks the convergence measures' contact table (each rank's ``compute pair/local``
    rows saved in binary to a directory both ranks see, joined on rank 0 in rank order) equals
    the ``write_dump`` table it replaces, row for row and bit for bit, at three instants; the
    directory is removed when the engine closes. Where the ranks see no common temp directory
    (here: a TMPDIR of its own for each rank, as on two nodes) the dump is used, with the same
    rows. A rows directory left by a killed run on this host (its owner's process gone) is removed
    when the next engine makes its own; one of a live process or of another host is not."""
    script = tmp_path / "rows.py"
    script.write_text(ROWS_SCRIPT)
    py = [sys.executable, str(script), str(tmp_path / "rows.json")]
    if shared:  # a temp directory with the rows directories of a killed run, a live one, another host's
        tmp = tmp_path / "tmp"
        owners = {"killed": f"{socket.gethostname()} {_dead_pid()}", "live": f"{socket.gethostname()} {os.getpid()}",
                  "other_host": f"not-{socket.gethostname()} {_dead_pid()}"}
        for name, owner in owners.items():
            (tmp / f"mesoscales_rows_{name}").mkdir(parents=True)
            (tmp / f"mesoscales_rows_{name}" / "owner").write_text(owner + "\n")
        cmd = [_mpiexec(), "-n", "2", "-env", "TMPDIR", str(tmp), *py]
    else:
        for k in (0, 1):
            (tmp_path / f"tmp{k}").mkdir()
        cmd = [_mpiexec(), "-n", "1", "-env", "TMPDIR", str(tmp_path / "tmp0"), *py, ":",
               "-n", "1", "-env", "TMPDIR", str(tmp_path / "tmp1"), *py]
    _run(cmd)
    out = json.loads((tmp_path / "rows.json").read_text())
    assert out["shared"] is shared
    assert out["equal"] == [True, True, True] and min(out["rows"]) > 100
    assert out["removed"]
    if shared:  # the engine removed the killed run's directory only (and its own on close)
        assert sorted(p.name for p in tmp.iterdir()) == ["mesoscales_rows_live", "mesoscales_rows_other_host"]


def _dead_pid() -> int:
    """The process id of a process that has ended."""
    p = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(p.stdout)


def _run_all_mpi(out):
    """``mpiexec -n 2 python workflows/run_all.py``: one loose ci sample to 3 % strain."""
    return [_mpiexec(), "-n", "2", sys.executable, "workflows/run_all.py", "--preset", "ci", "--out", str(out),
            "--samples", "loose", "--set", "triaxial.strain=0.03", "--set", "triaxial.snapshot_every=0.01", "-v"]


@pytest.fixture(scope="module")
def mpi_study(tmp_path_factory, lammps_available):
    """An uninterrupted 2-rank run_all (shared by the two tests below: each run costs ~40 s)."""
    out = tmp_path_factory.mktemp("mpi_study") / "study"
    _run(_run_all_mpi(out))
    return out


def test_run_all_under_two_ranks(mpi_study):
    """``mpiexec -n 2 python workflows/run_all.py``: one loose ci sample to 3 % strain. Rank 0
    writes every product once (valid netCDF, the report), the log names the 2 ranks, and a
    second run finds everything done (idempotent under MPI too)."""
    out = mpi_study
    log = (out / "run_all.log").read_text()
    assert "DEM on 2 MPI ranks" in log
    # the 4 snapshots' networks are shared: rank 0 logs its 2, rank 1 made the other 2, and
    # analyse_study (whose lines read "network loose 1 %: 0.3 s") computed none
    assert "(rank 0 of 2): 2/2" in log and "(rank 0 of 2): 3/" not in log and "(rank 1 of 2)" not in log
    assert len(list((out / "network").glob("network_*.nc"))) == 4
    assert not re.search(r"network loose \d+ %: ", log)
    for f in ("preparation.nc", "snapshots_loose.nc", "macro_loose.nc", "paths.nc", "chains.nc"):
        with xr.open_dataset(out / f) as ds:
            assert ds.attrs["product"]
    with xr.open_dataset(out / "snapshots_loose.nc") as sn:
        assert sn.sizes["strain"] == 4 and sn.sizes["contact"] > 100
    assert (out / "report.md").exists()
    assert not list((out / "restart" / "loose").glob("checkpoint*"))  # cleared after success
    assert not list(out.glob("**/*.tmp*"))  # nothing half-written
    mtimes = {f: f.stat().st_mtime_ns for f in out.glob("*.nc") if f.name not in ("network_stats.nc", "paths.nc")}
    _run(_run_all_mpi(out))
    assert {f: f.stat().st_mtime_ns for f in mtimes} == mtimes


def test_killed_mpi_run_resumes_identically(mpi_study, tmp_path):
    """``mpiexec -n 2 run_all`` killed right after its first triaxial checkpoint (every rank exits
    abruptly) and started again resumes from the restart file and ends with the same records as an
    uninterrupted 2-rank run, value for value. (The preparation is copied from that run: making it
    again is not what this test is about.)"""
    import shutil

    from mesoscales.dem.protocol import KILL_SWITCH

    b = tmp_path / "b"
    b.mkdir()
    for f in [mpi_study / "preparation.nc", *mpi_study.glob("prepared_*.txt")]:
        shutil.copy(f, b / f.name)
    prep = (b / "preparation.nc").stat().st_mtime_ns
    killed = subprocess.run(_run_all_mpi(b), capture_output=True, text=True, timeout=600, cwd=ROOT,
                            env={**os.environ, KILL_SWITCH: "1"})
    assert killed.returncode != 0
    assert (b / "preparation.nc").stat().st_mtime_ns == prep  # the copied preparation was taken
    assert (b / "restart" / "loose" / "checkpoint.json").exists()
    assert not (b / "macro_loose.nc").exists()
    r = _run(_run_all_mpi(b))
    assert "resuming" in r.stderr
    with xr.open_dataset(mpi_study / "macro_loose.nc") as a, xr.open_dataset(b / "macro_loose.nc") as m:
        for v in a.data_vars:
            assert np.array_equal(a[v].values, m[v].values, equal_nan=True), v


def test_cli_triaxial_under_two_ranks_writes_its_products(ci_study, tmp_path):
    """``mpiexec -n 2 mesoscales triaxial``: rank 1 has nothing to write and used to return (and
    exit) first, and under Hydra a rank that exits ends the others, so rank 0 was killed in the
    middle of writing its products (seen at N = 10,000: a half-written temporary file, no
    products). Now every rank waits for rank 0's writes: both products are complete and nothing
    half-written is left. (At this size rank 0's write is short and may win the race even without
    the wait, so this guards the behaviour rather than reproducing the failure every time.)"""
    out = tmp_path / "tri"
    _run([_mpiexec(), "-n", "2", sys.executable, "-m", "mesoscales.cli", "triaxial", str(ci_study[0] / "prepared_dense.txt"),
          "--preset", "ci", "--strain", "0.01", "--set", "triaxial.snapshot_every=0.01", "--out", str(out), "--name", "d"])
    for f in ("snapshots_d.nc", "macro_d.nc"):
        with xr.open_dataset(out / f) as ds:
            assert ds.attrs["product"]
    assert not list(out.glob("**/.*.tmp*"))


def test_a_busy_results_directory_ends_every_rank(ci_study, tmp_path):
    """``mpiexec -n 2 mesoscales triaxial`` into a directory that another run holds: rank 0 finds
    the lock taken while rank 1 waits at the barrier for it, so rank 0 must end the whole job
    (``abort_ranks``), or rank 1 waits forever. Checked: the job ends (well inside the timeout,
    which a hang would reach: with rank 0 raising the error without ``abort_ranks`` the job hung
    until it, 2026-12-25), with exit status 2, the error naming the holder, and nothing written."""
    from mesoscales.io import ResultsLock

    out = tmp_path / "busy"
    out.mkdir()
    lock = ResultsLock.acquire(out)
    try:
        r = subprocess.run([_mpiexec(), "-n", "2", sys.executable, "-m", "mesoscales.cli", "triaxial",
                            str(ci_study[0] / "prepared_dense.txt"), "--preset", "ci", "--strain", "0.01",
                            "--out", str(out), "--name", "d"],
                           capture_output=True, text=True, timeout=120, cwd=ROOT)
    finally:
        lock.release()
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    assert "mesoscales triaxial: error: " in r.stderr and f"pid {os.getpid()} on " in r.stderr
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == []


def test_run_all_on_two_cores(tmp_path, lammps_available):
    """``python workflows/run_all.py --cores 2`` (no mpiexec): the preparation on 2 MPI ranks, the
    three tests at once on one core each, then the analyses in 2 processes. A test run on one
    core is the serial test, value for value (each job
    is the in-process run_triaxial of the prepared packing, in its own process); every product is
    written once and complete; a second run finds everything done. The loose sample, the study's
    first, runs at a sixteenth of the others' rate (triaxial_by_sample): its shear, 16 of the 18
    tests' worth of steps, is longer than their share of the 2 cores (9), so it is pinned to a CPU
    of its own and the other two share the other (jobs.core_groups) until the first of them ends;
    it runs on alone after they end (for about 14 of the others' shears less one consolidation; at
    an eighth of their rate, 6 less one, the DEM model 3 ci samples' longer consolidations left
    that margin at about nothing once: all three tests ended within one poll, and no early
    process started), and the snapshots of those two are analysed on the core it leaves
    idle (EarlyAnalyses; the radius grid, which the first sample sets, from its prepared packing
    while it runs: the same radii to the bit as its snapshots'), and the analyses after the DEM
    keep what those made: the early files are older than the first product of the later stage
    (chains.nc), and that stage makes only the networks still missing. (How many snapshots the
    early process gets through before loose ends depends on the machine; it stops after its
    current one: at least one.)"""
    from mesoscales.config import load
    from mesoscales.dem.study import run_triaxial
    from mesoscales.io import read_packing_text

    out = tmp_path / "study"
    sets = {"triaxial.strain": 0.02, "triaxial.snapshot_every": 0.01, "triaxial_by_sample.loose.strain_rate": 0.3125}
    cmd = [sys.executable, "workflows/run_all.py", "--preset", "ci", "--out", str(out), "--cores", "2"]
    for k, v in sets.items():
        cmd += ["--set", f"{k}={v}"]
    _run(cmd)
    log = (out / "run_all.log").read_text()
    assert "preparation on 2 MPI rank(s)" in log
    assert "triaxial loose on 1 core, medium on 1 core, dense on 1 core" in log
    cpus = sorted(os.sched_getaffinity(0))
    assert (f"pinned until the first test ends: loose on CPU {cpus[0]}, medium on CPU {cpus[1]}, "
            f"dense on CPU {cpus[1]}") in log
    assert "prepared dense" in log and "triaxial loose:   2.0 % of 2 %" in log  # the jobs' lines are relayed
    for f in ("preparation.nc", "snapshots_dense.nc", "macro_medium.nc", "paths.nc", "chains.nc"):
        with xr.open_dataset(out / f) as ds:
            assert ds.attrs["product"]
    assert len(list((out / "network").glob("network_*.nc"))) == 9
    assert "analysing the snapshots of medium, dense on the free core" in log
    assert "early analyses of medium, dense stopped (exit 0)" in log
    later = (out / "chains.nc").stat().st_mtime  # the analyses after the DEM begin with the chains
    nets = list((out / "network").glob("network_*.nc"))
    early = [f.name for f in nets if f.stat().st_mtime < later]
    assert early and all(n.split("_")[1] in ("medium", "dense") for n in early), early
    made = {int(n) for n in re.findall(r"networks \d+/(\d+)", log)}
    assert made == {len(nets) - len(early)}, (made, early)  # nothing the early process made was remade
    with xr.open_dataset(out / "macro_loose.nc") as lo, xr.open_dataset(out / "macro_medium.nc") as m:
        assert float(lo["axial_strain_rate"].max()) == pytest.approx(0.3125) and float(m["axial_strain_rate"].max()) == 5.0
    with xr.open_dataset(out / "snapshots_loose.nc") as sn:  # what the early radius grid relies on
        assert np.array_equal(sn["radius"].values[0, 0], read_packing_text(out / "prepared_loose.txt").radii)
    rep = (out / "report.md").read_text()  # the report says how each test ran
    assert "| loose | constant | 0.3125 | 1.0 |" in rep and "| medium | constant | 5 | 1.0 |" in rep
    assert (out / "report.md").exists()
    assert not list(out.glob("**/.*.tmp*"))
    serial = tmp_path / "serial"  # medium: a one-core job as loose is, at a sixteenth of loose's cost
    cfg = load("ci", overrides=sets)
    run_triaxial(read_packing_text(out / "prepared_medium.txt"), cfg, serial, "medium")
    with xr.open_dataset(out / "macro_medium.nc") as a, xr.open_dataset(serial / "macro_medium.nc") as b:
        for v in a.data_vars:
            assert np.array_equal(a[v].values, b[v].values, equal_nan=True), v
    summaries = ("network_stats.nc", "paths.nc")  # re-assembled from the per-snapshot files every run
    mtimes = {f: f.stat().st_mtime for f in out.glob("*.nc") if f.name not in summaries}
    _run(cmd)
    assert {f: f.stat().st_mtime for f in out.glob("*.nc") if f.name not in summaries} == mtimes
    assert "preparation on" not in (out / "run_all.log").read_text().split("run_all --preset")[-1]  # no job started


def test_a_failed_dem_job_is_a_clear_error(ci_study, tmp_path):
    """A triaxial job that fails (here: its prepared packing is unreadable) ends run_dem_jobs with a
    DEMError naming the sample and its log, which holds the job's own error; the samples that
    were done are not redone."""
    from mesoscales.dem.engine import DEMError
    from mesoscales.dem.jobs import run_dem_jobs

    src, cfg = ci_study
    out = tmp_path / "b"
    out.mkdir()
    for f in ("preparation.nc", "prepared_loose.txt", "prepared_medium.txt", "prepared_dense.txt",
              "snapshots_loose.nc", "macro_loose.nc", "snapshots_dense.nc", "macro_dense.nc"):
        shutil.copy(src / f, out / f)
    (out / "prepared_medium.txt").write_text("# box 0 1 0 1 0 1\nnot a packing\n")
    with pytest.raises(DEMError, match=r"triaxial_medium \(exit 1; see .*dem_triaxial_medium.log\)"):
        run_dem_jobs(cfg, out, cores=2)
    assert "Error" in (out / "dem_triaxial_medium.log").read_text()
    assert not (out / "macro_medium.nc").exists()
    assert not (out / "dem_triaxial_loose.log").exists() and not (out / "dem_prepare.log").exists()  # skipped


def test_dem_job_schedule():
    """With at least as many samples as cores every test gets one core, all at once (3 on 2 cores
    share them); with fewer, the cores are split between them; a core count below 1 is refused."""
    from mesoscales.dem.jobs import schedule

    assert schedule(["loose", "medium", "dense"], 2) == [[("loose", 1), ("medium", 1), ("dense", 1)]]
    assert schedule(["dense"], 2) == [[("dense", 2)]]
    assert schedule(["a", "b"], 5) == [[("a", 2), ("b", 2)]]
    assert schedule([], 2) == []
    with pytest.raises(ValueError, match="cores = 0"):
        schedule(["a"], 0)


def test_a_test_longer_than_the_others_share_gets_a_core_of_its_own():
    """core_groups gives the longest one-core job a core of its own exactly when it takes at least
    the core-seconds of all the jobs left over the cores left (then the round takes the longest
    job's time, the least any schedule can give: McNaughton's bound max(longest, total / cores));
    alike jobs, and jobs that fit one core each, stay one shared group. _share's estimate of
    the pinned round, worked by hand: 1500 s alone on one core, 700 + 600 s at half speed on the
    other; the 600 s one ends at 1200 s (the 700 s one has 100 s left), the pins are released
    and the 700 s one ends at 1300 s: 1500 s in all, one core idle for the last 200 s. Shared by
    all three instead: 2/3 speed to 900 s (the 600 s one ends; 100 and 900 s left), both at full
    speed: 1000 s, then the longest's 800 s alone: 1800 s, 800 idle core-seconds."""
    from mesoscales.dem.jobs import _share, core_groups

    assert core_groups([600.0, 600.0, 600.0], 2) == [0, 0, 0]
    assert core_groups([1500.0, 700.0, 600.0], 2) == [0, 1, 1]
    assert core_groups([700.0, 1500.0, 600.0], 2) == [1, 0, 1]
    assert core_groups([1300.0, 700.0, 600.0], 2) == [0, 1, 1]  # 1300 = 2600 / 2: the bound either way
    assert core_groups([1200.0, 700.0, 600.0], 2) == [0, 0, 0]  # 1200 < 2500 / 2
    assert core_groups([900.0, 100.0], 2) == [0, 0]  # one core each anyway
    assert core_groups([900.0, 800.0, 100.0, 100.0], 3) == [0, 1, 2, 2]  # two alone, then two share one
    assert core_groups([], 2) == []
    with pytest.raises(ValueError, match="cores = 0"):
        core_groups([1.0], 0)
    jobs = [(1500.0, 1), (700.0, 1), (600.0, 1)]
    assert _share(jobs, 2, core_groups([t for t, _ in jobs], 2)) == pytest.approx((1500.0, 200.0), rel=1e-12)
    assert _share(jobs, 2) == pytest.approx((1800.0, 800.0), rel=1e-12)
    # one group: the same as no groups
    assert _share([(600.0, 1)] * 3, 2, [0, 0, 0]) == _share([(600.0, 1)] * 3, 2)


def test_a_study_pins_only_a_test_longer_than_the_others_share():
    """round_cpus of a study's round: the paper preset's three alike tests share both CPUs, and so
    do paper_medium_peak's (its medium test, 4.31e5 steps, is shorter than the three tests'
    5.65e5 steps per core); a loose test at 0.25 /s (2.5 tests' steps at 0.625 /s, more than
    the 4.5 / 2 of all three per core) gets the first CPU alone and the other two share the
    second; a job on more ranks than one is never pinned. And run_all's estimate of that round
    is the longest test's time: 2.5x one test at 0.625 /s."""
    from mesoscales.config import load
    from mesoscales.dem.jobs import round_cpus, triaxial_seconds

    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("pinning two groups needs 2 CPUs; this machine lets this process use 1")
    rnd = [("loose", 1), ("medium", 1), ("dense", 1)]
    assert round_cpus(load("paper"), rnd, 2) is None
    assert round_cpus(load("paper_medium_peak"), rnd, 2) is None
    slow = load("paper", overrides={"triaxial_by_sample.loose.strain_rate": 0.25})
    assert round_cpus(slow, rnd, 2) == {"triaxial_loose": {cpus[0]}, "triaxial_medium": {cpus[1]},
                                        "triaxial_dense": {cpus[1]}}
    assert round_cpus(slow, [("loose", 2)], 2) is None
    one = triaxial_seconds(load("paper"), ["dense"], 1)
    assert triaxial_seconds(slow, ["loose", "medium", "dense"], 2) == pytest.approx(2.5 * one, rel=1e-9)


def test_pinned_jobs_run_on_their_cpus_until_the_first_ends(tmp_path):
    """_run_round with cpus: each job's process (every thread) is on its CPUs while all run, and
    the one still running after the first ends is on every CPU this process may use. Each job
    prints os.sched_getaffinity(0) after 0.5 s (after the pin, set when Popen returns) and the
    long one again after the short one has ended."""
    from mesoscales.dem.jobs import _run_round

    every = sorted(os.sched_getaffinity(0))
    if len(every) < 2:
        pytest.skip("pinning two groups needs 2 CPUs; this machine lets this process use 1")
    show = "import os, time; time.sleep({0}); print(sorted(os.sched_getaffinity(0)), flush=True)"
    long = show.format(0.5) + "; " + show.format(2.5)[len("import os, time; "):]
    _run_round([("short", [sys.executable, "-c", show.format(0.5)]), ("long", [sys.executable, "-c", long])],
               tmp_path, None, cores=2, cpus={"short": {every[0]}, "long": {every[1]}})
    assert (tmp_path / "dem_short.log").read_text().split("\n")[0] == str([every[0]])
    first, second = (tmp_path / "dem_long.log").read_text().split("\n")[:2]
    assert first == str([every[1]]) and second == str(every)


def test_a_round_of_jobs_shares_the_cores():
    """The jobs of a round share the cores fairly: 3 one-core jobs on 2 cores take 1.5x one; 2 on
    2 cores, or one on 2 ranks, take one job's time; of three on 2 cores, a longer one runs on
    alone after the two shorter end (600 + 600 + 800 s: the three at 2/3 speed until 900 s, then
    the 200 s left at full speed; the core-seconds over the cores would say 1000 s)."""
    from mesoscales.dem.jobs import _share, round_seconds

    assert round_seconds([(600.0, 1)] * 3, 2) == 900.0
    assert round_seconds([(600.0, 1), (400.0, 1)], 2) == 600.0
    assert round_seconds([(390.0, 2)], 2) == 390.0
    assert round_seconds([(100.0, 1)] * 4, 1) == 400.0
    assert round_seconds([], 2) == 0.0
    assert round_seconds([(600.0, 1), (800.0, 1), (600.0, 1)], 2) == pytest.approx(1100.0, rel=1e-12)
    assert round_seconds([(600.0, 1), (900.0, 2)], 2) == pytest.approx(1200.0, rel=1e-12)  # 3 ranks on 2 cores
    # the core the two shorter leave idle while the longer runs on alone: 200 core-seconds
    assert _share([(600.0, 1), (800.0, 1), (600.0, 1)], 2) == pytest.approx((1100.0, 200.0), rel=1e-12)
    assert _share([(600.0, 1)] * 3, 2) == (900.0, 0.0)


def test_the_job_entry_point_refuses_bad_arguments(tmp_path, monkeypatch, capsys):
    """`python -m mesoscales.dem.jobs`, which run_dem_jobs starts: a wrong command or argument
    count prints the usage, a sample the config lacks is named (exit 2, nothing run); a job of
    several ranks without any mpiexec is a DEMError that says where it was looked for."""
    from mesoscales.config import load
    from mesoscales.dem import jobs
    from mesoscales.dem.engine import DEMError

    for argv in ([], ["prepare", "c.json"], ["triaxial", "c.json", str(tmp_path)], ["shear", "c.json", str(tmp_path)]):
        assert jobs._main(argv) == 2, argv
        assert "usage: python -m mesoscales.dem.jobs prepare CONFIG.json OUT" in capsys.readouterr().err
    (tmp_path / "c.json").write_text(json.dumps(load("ci").to_dict()))
    assert jobs._main(["triaxial", str(tmp_path / "c.json"), str(tmp_path), "medium_dense"]) == 2
    assert "sample 'medium_dense' is not one of ['loose', 'medium', 'dense']" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]
    monkeypatch.setattr(jobs.shutil, "which", lambda *a, **k: None)
    assert jobs._command(1, "prepare")[1:3] == ["-m", "mesoscales.dem.jobs"]  # one rank: no mpiexec needed
    with pytest.raises(DEMError, match="2 MPI ranks need mpiexec next to .* \\(pip install mpich\\) or on PATH"):
        jobs._command(2, "prepare")
