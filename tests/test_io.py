"""Plain-text interchange formats: round trip and one-line errors naming the row; atomic writes."""
import os
import subprocess
import sys
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from mesoscales.io import InputError, Packing, read_contacts_text, read_packing, read_packing_text, write_dataset, write_packing_text
from mesoscales import schema


def _write(tmp_path, text, name="p.txt"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_packing_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    pk = Packing(rng.uniform(-1, 1, (10, 3)), rng.uniform(0.1, 0.2, 10), np.array([[-2, 2], [-2, 2], [-3, 3.0]]))
    write_packing_text(tmp_path / "a.txt", pk, header="test")
    back = read_packing(tmp_path / "a.txt")
    assert np.array_equal(back.positions, pk.positions) and np.array_equal(back.radii, pk.radii)
    assert np.array_equal(back.box, pk.box)


def test_packing_comma_and_comments(tmp_path):
    p = _write(tmp_path, "# box 0 1 0 1 0 1\n0.5,0.5,0.5,0.1  # one\n0.2 0.2 0.2 0.1\n0.8 0.8 0.8 0.1\n0.2 0.8 0.5 0.1\n")
    pk = read_packing_text(p)
    assert pk.n == 4 and pk.box.shape == (3, 2)


@pytest.mark.parametrize(
    "text, words",
    [
        ("0 0 0 1\n1 1 1 -1\n2 2 2 1\n3 3 3 1\n", ["line 2", "radius"]),
        ("0 0 0 1\n1 1 1 0\n2 2 2 1\n3 3 3 1\n", ["line 2", "radius"]),
        ("0 0 0 1\n1 nan 1 1\n2 2 2 1\n3 3 3 1\n", ["line 2", "non-finite"]),
        ("0 0 0 1\n1 1 1 1\n", ["2 spheres", "at least 4"]),
        ("# box 0 1 0 1 0 1\n0.5 0.5 0.5 0.1\n0.5 0.5 0.5 0.1\n0.5 0.5 0.5 0.1\n5 0.5 0.5 0.1\n", ["line 5", "outside the box"]),
        ("0 0 0\n", ["line 1", "4 columns"]),
        ("0 0 0 x\n", ["line 1", "not a number"]),
        # the box line: six numbers, finite, lo < hi on every axis
        ("# box 0 1 0 1 0\n0 0 0 1\n", ["line 1", "box line needs 6 numbers, got 5"]),
        ("# box 0 1 0 one 0 1\n0 0 0 1\n", ["line 1", "box line needs 6 numbers"]),
        ("# box 0 1 1 0 0 1\n0.5 0.5 0.5 0.1\n0.5 0.5 0.5 0.1\n0.5 0.5 0.5 0.1\n0.5 0.5 0.5 0.1\n",
         ["box [0.0, 1.0, 1.0, 0.0, 0.0, 1.0]", "lo < hi on every axis"]),
        ("# box 0 1 0 inf 0 1\n0.5 0.5 0.5 0.1\n0.5 0.5 0.5 0.1\n0.5 0.5 0.5 0.1\n0.5 0.5 0.5 0.1\n", ["must be finite"]),
    ],
)
def test_packing_errors(tmp_path, text, words):
    with pytest.raises(InputError) as exc:
        read_packing_text(_write(tmp_path, text))
    msg = str(exc.value)
    assert "\n" not in msg and all(w in msg for w in words)


def test_contacts_default_point_and_errors(tmp_path):
    pk = Packing(np.array([[0, 0, 0], [1.9, 0, 0], [5, 0, 0], [7, 0, 0.0]]), np.array([1.0, 1, 1, 1]),
                 np.array([[-1, 8], [-2, 2], [-2, 2.0]]))
    c = read_contacts_text(_write(tmp_path, "0 1 -10 0 0\n2 -1 1 0 0 4 0 0\n"), pk)
    # overlap 0.1: point at r_i - delta/2 = 0.95 from i along the line of centres
    assert np.allclose(c["point"][0], [0.95, 0, 0])
    assert c["j"][1] == -1
    for text, w in [("0 9 1 0 0\n", "index j"), ("7 1 1 0 0\n", "index i"), ("0 1 nan 0 0\n", "non-finite"),
                    ("0 -1 1 0 0\n", "contact point"), ("0 1 1\n", "5 or 8 columns"), ("0.5 1 1 0 0\n", "integers"),
                    ("0 1 1 zero 0\n", "line 1: not a number in '0 1 1 zero 0'"),
                    ("# both rows of a contact\n0 1 1 0 0\n2 3 1 0 0\n1 0 -1 0 0\n", "lines 2 and 4 both join particles 0 and 1")]:
        with pytest.raises(InputError, match=w):
            read_contacts_text(_write(tmp_path, text, "c.txt"), pk)
    # two spheres with one centre have no line of centres for a default point (it was NaN)
    one = Packing(pk.positions[[0, 0, 2, 3]], pk.radii, pk.box)
    with pytest.raises(InputError, match="line 1: spheres 0 and 1 have one centre: no line of centres"):
        read_contacts_text(_write(tmp_path, "0 1 1 0 0\n", "c.txt"), one)
    assert read_contacts_text(_write(tmp_path, "0 1 1 0 0 0 0 0\n", "c.txt"), one)["point"].tolist() == [[0, 0, 0]]


def test_write_dataset_atomic_and_validated(tmp_path):
    ds = xr.Dataset({"void_ratio": ("sample", [0.8])}, coords={"sample": ["loose"]},
                    attrs={"product": "preparation", "mesoscales_version": "x", "config": "{}"})
    path = write_dataset(ds, tmp_path / "p.nc")
    with xr.open_dataset(path) as back:
        assert back["void_ratio"].attrs["units"] == "1"
    bad = ds.copy()
    bad["void_ratio"] = (("stage",), [0.8])
    with pytest.raises(schema.SchemaError):
        write_dataset(bad, tmp_path / "q.nc")
    assert not (tmp_path / "q.nc").exists()
    nameless = ds.copy()
    del nameless.attrs["product"]  # no product to validate against: refused, not written unchecked
    with pytest.raises(schema.SchemaError, match="dataset has no 'product' attribute"):
        write_dataset(nameless, tmp_path / "r.nc")
    assert write_dataset(nameless, tmp_path / "r.nc", product="preparation").exists()  # or named by the caller
    assert not (tmp_path / "q.nc").exists()
    assert not list(tmp_path.glob(".*tmp"))


def test_write_dataset_compresses_large_integer_arrays_losslessly(tmp_path):
    """Large integer arrays are written with zlib + shuffle and floats as they are (compressing the
    floats too made the per-path tables of a paper-scale snapshot 28 instead of 37 MB, at 5x the
    write time); both read back bit for bit; small arrays stay uncompressed."""
    rng = np.random.default_rng(0)
    steps = rng.integers(0, 50_000, 2000)
    fric = rng.random(2000)
    ds = xr.Dataset({"stage_steps": ("stage", steps), "stage_friction": ("stage", fric),
                     "void_ratio": ("sample", [0.8])}, coords={"sample": ["loose"]},
                    attrs={"product": "preparation", "mesoscales_version": "x", "config": "{}"})
    path = write_dataset(ds, tmp_path / "p.nc")
    with xr.open_dataset(path) as back:
        assert back["stage_steps"].encoding.get("zlib") and back["stage_steps"].encoding.get("shuffle")
        assert not back["stage_friction"].encoding.get("zlib")
        assert not back["void_ratio"].encoding.get("zlib")
        np.testing.assert_array_equal(back["stage_steps"].values, steps)
        np.testing.assert_array_equal(back["stage_friction"].values, fric)


def test_write_dataset_stores_text_as_char_arrays_and_survives_reopening(tmp_path):
    """Text (the ``sample`` names) is written as netCDF ``char`` arrays, not variable-length
    strings, and reads back as the same strings. The reason: with a variable-length string variable
    in the file, netCDF-C/HDF5 crash the interpreter (segmentation fault) when the file is opened
    and closed twice while a lazy ``xr.open_dataset`` of it stays open (Unidata/netcdf4-python#1444;
    seen with netCDF4 1.7.6 on the paper study's macro_*.nc: a notebook holding a product and
    rerunning ``open_study``). That pattern runs in a child process, since a crash would kill pytest;
    its exit status is what is checked."""
    names = ["loose", "médium", ""]  # a non-ASCII and an empty name: the char encoding keeps both
    ds = xr.Dataset({"void_ratio": ("sample", [0.8, 0.7, 0.6])}, coords={"sample": names},
                    attrs={"product": "preparation", "mesoscales_version": "x", "config": "{}"})
    path = write_dataset(ds, tmp_path / "p.nc")
    with netCDF4.Dataset(path) as raw:
        assert raw.variables["sample"].dtype == np.dtype("S1")  # char, with a length dimension
    with xr.open_dataset(path) as back:
        assert list(back["sample"].values) == names
        assert back["sample"].dims == ("sample",)
    code = ("import sys, xarray as xr\n"
            "p = sys.argv[1]\n"
            "held = xr.open_dataset(p)\n"
            "for _ in range(3):\n"
            "    xr.load_dataset(p)\n"
            "assert list(held['sample'].values) == sys.argv[2:]\n"
            "assert held['void_ratio'].values.tolist() == [0.8, 0.7, 0.6]\n")
    r = subprocess.run([sys.executable, "-c", code, str(path), *names], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])


def test_remove_stale_temporaries_of_killed_writers(tmp_path):
    """The temporary files of the atomic writers, named as they name them, are removed when their
    writer is gone: a mkstemp name of write_dataset (here made by tempfile itself, in a
    sub-directory as network/ is, also a realization's) and a checkpoint name of a dead process.
    A checkpoint temporary of a live process (this one), files of other names, and a temporary
    in a directory the writers do not write into (an --out given as a project's directory) stay."""
    import os
    import tempfile

    from mesoscales.io import remove_stale_temporaries

    net = tmp_path / "network"
    net.mkdir()
    fd, stale = tempfile.mkstemp(dir=net, prefix=".paths_dense_0.010.nc.", suffix=".tmp")
    os.close(fd)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)  # a process that has ended (its pid is not reused within this test in practice)
    restart = tmp_path / "restart" / "dense"
    restart.mkdir(parents=True)
    (restart / f".snapshot_003.nc.tmp{dead_pid}").write_text("half")
    (restart / f"checkpoint.json.tmp{dead_pid}").write_text("half")
    live = restart / f"checkpoint.json.tmp{os.getpid()}"
    live.write_text("being written")
    deep = tmp_path / "project" / "src"  # not a directory the writers write into: not walked through
    deep.mkdir(parents=True)
    fd, other = tempfile.mkstemp(dir=deep, prefix=".notes.txt.", suffix=".tmp")
    os.close(fd)
    real = tmp_path / "realization_1" / "network"  # a realization's network/ is one
    real.mkdir(parents=True)
    fd, stale_k = tempfile.mkstemp(dir=real, prefix=".flow_loose_0.000.nc.", suffix=".tmp")
    os.close(fd)
    keep = [tmp_path / "chains.nc", tmp_path / "notes.tmp", tmp_path / ".hidden.nc", net / "x.tmpl", Path(other), live]
    for f in keep[:-2]:
        f.write_text("x")
    gone = remove_stale_temporaries(tmp_path)
    assert sorted(gone) == sorted([Path(stale), Path(stale_k), restart / f".snapshot_003.nc.tmp{dead_pid}",
                                   restart / f"checkpoint.json.tmp{dead_pid}"])
    assert all(not f.exists() for f in gone) and all(f.exists() for f in keep)
    assert remove_stale_temporaries(tmp_path) == [] and remove_stale_temporaries(tmp_path / "absent") == []


def test_results_lock_names_its_holder_and_dies_with_it(tmp_path):
    """One run at a time in a results directory: a second acquire fails naming the holder's pid;
    a holder killed with SIGKILL leaves no stale lock (the system drops an flock with its process)."""
    import os
    import signal

    from mesoscales.io import ResultsBusy, ResultsLock

    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from mesoscales.io import ResultsLock; "
                               f"lock = ResultsLock.acquire({str(tmp_path)!r}); print('held', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ResultsBusy, match=f"in use by another run \\(pid {holder.pid} on "):
            ResultsLock.acquire(tmp_path)
        assert ResultsLock.holder(tmp_path).startswith(f"pid {holder.pid} on ")
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
    assert ResultsLock.holder(tmp_path) is None
    assert ResultsLock.holder(tmp_path / "absent") is None
    lock = ResultsLock.acquire(tmp_path)
    assert lock is not None
    with pytest.raises(ResultsBusy, match=f"pid {os.getpid()} "):  # a second open file of this process
        ResultsLock.acquire(tmp_path)
    lock.release()
    ResultsLock.acquire(tmp_path).release()


def test_sample_locks_share_the_directory_and_exclude_a_whole_run(tmp_path):
    """``mesoscales triaxial`` locks one sample: tests of other samples run beside it in the same
    directory (they write other files), a second test of the same sample and a whole-directory
    run (run_all, ``mesoscales dem``) are refused naming it, and a test is refused while a
    whole-directory run holds the directory. The holders are other open files of this process,
    which flock treats as other holders (tested against a process above)."""
    import os

    from mesoscales.io import ResultsBusy, ResultsLock

    dense = ResultsLock.acquire(tmp_path, sample="dense")
    loose = ResultsLock.acquire(tmp_path, sample="loose")  # another sample: shares the directory
    assert dense is not None and loose is not None
    with pytest.raises(ResultsBusy, match="sample 'dense' is in use by another run \\(pid "):
        ResultsLock.acquire(tmp_path, sample="dense")
    with pytest.raises(ResultsBusy, match=f"in use by another run \\(mesoscales triaxial of dense: pid {os.getpid()} "
                                          f".*; loose: pid {os.getpid()} "):
        ResultsLock.acquire(tmp_path)
    assert ResultsLock.holder(tmp_path).startswith("mesoscales triaxial of dense: pid ")
    dense.release()
    assert ResultsLock.holder(tmp_path).startswith("mesoscales triaxial of loose: pid ")  # dense's file is left, unheld
    ResultsLock.acquire(tmp_path, sample="dense").release()
    loose.release()
    assert ResultsLock.holder(tmp_path) is None
    with ResultsLock.acquire(tmp_path) as whole:  # the files' earlier texts name no current holder
        assert ResultsLock.holder(tmp_path).startswith(f"pid {os.getpid()} on ")
        with pytest.raises(ResultsBusy, match=f"^{tmp_path} is in use by another run \\(pid {os.getpid()} on "):
            ResultsLock.acquire(tmp_path, sample="medium")
    assert whole is not None and ResultsLock.holder(tmp_path) is None
    assert not (tmp_path / ".triaxial_medium.lock").exists()  # refused before its sample's file was made


@pytest.mark.parametrize("free_after", [0, 10 << 30])
def test_a_full_disk_is_named_not_an_hdf_error(tmp_path, monkeypatch, free_after):
    """netCDF-C reports a full file system as "NetCDF: HDF error" (seen on a 2 MB tmpfs). Here the
    writer fails so after writing part of the file, with the file system then full (free 0): the
    error names the file, is an OSError with errno ENOSPC that pickles back from a worker process,
    and no partial file is left. With space left (10 GiB) the original error passes unchanged."""
    import errno
    import pickle
    import shutil
    from collections import namedtuple

    from mesoscales.io import DiskFull

    def failing_write(self, path, **kw):
        Path(path).write_bytes(b"\0" * 1000)
        raise RuntimeError("NetCDF: HDF error")

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(xr.Dataset, "to_netcdf", failing_write)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(1 << 30, (1 << 30) - free_after, free_after))
    ds = xr.Dataset({"void_ratio": ("sample", [0.8])}, coords={"sample": ["loose"]},
                    attrs={"product": "preparation", "mesoscales_version": "x", "config": "{}"})
    with pytest.raises(DiskFull if free_after == 0 else RuntimeError) as e:
        write_dataset(ds, tmp_path / "p.nc")
    assert not list(tmp_path.iterdir())
    if free_after == 0:
        assert e.value.errno == errno.ENOSPC and "to write p.nc (up to 0 MB; 0 MB free" in e.value.strerror
        back = pickle.loads(pickle.dumps(e.value))
        assert type(back) is DiskFull and back.strerror == e.value.strerror
    else:
        assert str(e.value) == "NetCDF: HDF error"


def test_write_dataset_of_a_product_whose_module_is_not_imported():
    """write_dataset of an analysis product (chains) in a fresh interpreter that has imported only
    mesoscales.io: the schema loads the product's module (it raised KeyError 'chains'); an unknown
    product is a SchemaError naming the known ones."""
    code = ("import sys, xarray as xr, tempfile, os\n"
            "from mesoscales.io import write_dataset\n"
            "from mesoscales import schema\n"
            "assert 'mesoscales.chains' not in sys.modules\n"
            "d = tempfile.mkdtemp()\n"
            "ds = xr.Dataset({'chained_fraction': (('sample', 'strain'), [[0.2]])}, coords={'sample': ['loose'], 'strain': [0.0]},\n"
            "                attrs={'mesoscales_version': 'x', 'config': '{}'})\n"
            "write_dataset(ds, os.path.join(d, 'c.nc'), product='chains')\n"
            "print(xr.load_dataset(os.path.join(d, 'c.nc'))['chained_fraction'].attrs['units'])\n"
            "try:\n"
            "    write_dataset(ds, os.path.join(d, 'x.nc'), product='nope')\n"
            "except schema.SchemaError as e:\n"
            "    print(e)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-1500:]
    units, err = r.stdout.splitlines()
    assert units == "1" and err.startswith("unknown product 'nope'; known: ") and "chains" in err


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o027, 0o640)])
def test_products_have_the_permissions_of_ordinary_files(tmp_path, umask, mode):
    """A product is written to a mkstemp file (mode 0600) and renamed: it gets the mode a file
    created under the process's umask has, so the others of a group can read a shared results
    directory (they could not)."""
    code = ("import os, sys, xarray as xr\n"
            f"os.umask({umask:#o})\n"
            "from mesoscales.io import atomic_write_text, write_dataset\n"
            "ds = xr.Dataset({'void_ratio': ('sample', [0.8])}, coords={'sample': ['loose']},\n"
            "                attrs={'mesoscales_version': 'x', 'config': '{}'})\n"
            "write_dataset(ds, sys.argv[1] + '/p.nc', product='preparation')\n"
            "atomic_write_text(sys.argv[1] + '/r.md', 'report')\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-1500:]
    assert {f.name: f.stat().st_mode & 0o777 for f in tmp_path.iterdir()} == {"p.nc": mode, "r.md": mode}


def test_results_lock_on_a_file_system_without_locks(tmp_path, monkeypatch):
    """Where flock fails with ENOLCK (some network file systems), the lock is None (run_all then
    says so and sweeps nothing) and nobody is reported to hold it."""
    import errno
    import fcntl

    from mesoscales.io import ResultsLock

    def no_locks(fh, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    assert ResultsLock.acquire(tmp_path) is None
    assert ResultsLock.acquire(tmp_path, sample="dense") is None
    assert ResultsLock.holder(tmp_path) is None


def test_plain_enospc_is_named_too(tmp_path, monkeypatch):
    """Python's own writes raise OSError(ENOSPC) on a full file system: atomic_write_text turns it
    into DiskFull naming the file (no partial file left), and disk_full_message gives the line
    for any ENOSPC error and None for other errors."""
    import errno
    import io as stdio

    from mesoscales.io import DiskFull, atomic_write_text, disk_full_message

    class Full(stdio.StringIO):
        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")

    real_fdopen = os.fdopen
    monkeypatch.setattr(os, "fdopen", lambda fd, mode: (os.close(fd), Full())[1])
    with pytest.raises(DiskFull, match="to write report.md"):
        atomic_write_text(tmp_path / "report.md", "text")
    monkeypatch.setattr(os, "fdopen", real_fdopen)
    assert not list(tmp_path.iterdir())
    assert disk_full_message(OSError(errno.ENOSPC, "x", "/data/f.nc")) == \
        "no space left on the device of /data/f.nc: free some and run again (what is written is kept)"
    assert disk_full_message(OSError(errno.ENOSPC, "x")).startswith("no space left on a device")
    assert disk_full_message(OSError(errno.EACCES, "x")) is None and disk_full_message(ValueError()) is None
