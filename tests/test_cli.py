"""The ``mesoscales`` command's refusals of bad parameters and inputs: each is one error line that
names the option or file and what is allowed (exit 2), before any work and with nothing written.
The DEM and analysis paths themselves are tested with the library (test_dem_study, test_vtk)."""
import numpy as np
import pytest
import xarray as xr

from mesoscales.cli import _main

PACKING = "0.1 0.1 0.1 0.05\n0.3 0.1 0.1 0.05\n0.1 0.3 0.1 0.05\n0.1 0.1 0.3 0.05\n"


@pytest.fixture
def files(tmp_path):
    """A text packing without a box line, one with it, a netCDF file that is not a snapshot file
    (a network product), a snapshot-like file of two samples, a .nc file that is not netCDF and an
    empty directory."""
    (tmp_path / "packing.txt").write_text(PACKING)
    (tmp_path / "boxed.txt").write_text("# box 0 0.4 0 0.4 0 0.4\n" + PACKING)
    xr.Dataset({"x": ("n", [1.0])}, attrs={"product": "network"}).to_netcdf(tmp_path / "other.nc")
    xr.Dataset({"contact_count": (("sample", "strain"), np.zeros((2, 1), dtype=np.int64))},
               coords={"sample": ["loose", "dense"], "strain": [0.0]}).to_netcdf(tmp_path / "two.nc")
    (tmp_path / "notes.nc").write_text("not netCDF\n")
    (tmp_path / "empty").mkdir()
    return tmp_path


CASES = [
    # (argv with {d} for the directory, words of the error)
    (["chains", "{d}/packing.txt", "--out", "{d}/c.nc", "--angle", "95"], "--angle 95.0 must be in (0, 90) degrees"),
    (["chains", "{d}/packing.txt", "--out", "{d}/c.nc", "--angle", "0"], "--angle 0.0 must be in (0, 90) degrees"),
    (["chains", "{d}/packing.txt", "--out", "{d}/c.nc", "--min-length", "1"], "--min-length 1 must be >= 2"),
    (["chains", "{d}/missing.nc", "--out", "{d}/c.nc"], "missing.nc: no such file"),
    (["chains", "{d}/other.nc", "--out", "{d}/c.nc"], "other.nc: not a snapshot file (no contact_count variable)"),
    (["chains", "{d}/packing.txt", "--out", "{d}/c.nc"], "a text packing needs a CONTACTS file"),
    (["autocorr", "{d}/packing.txt", "--out", "{d}/a.nc", "--voxel", "0"], "--voxel 0.0 must be > 0 [m]"),
    (["autocorr", "{d}/packing.txt", "--out", "{d}/a.nc", "--line-spacing", "-1"], "--line-spacing -1.0 must be > 0 [m]"),
    (["autocorr", "{d}/packing.txt", "--out", "{d}/a.nc", "--core", "1.5"], "--core 1.5 must be in (0, 1]"),
    (["network", "{d}/packing.txt", "--out", "{d}/n.nc", "--core", "0"], "--core 0.0 must be in (0, 1]"),
    (["network", "{d}/two.nc", "--out", "{d}/n.nc"], "holds the samples loose, dense: give --sample"),
    (["network", "{d}/two.nc", "--out", "{d}/n.nc", "--sample", "medium"], "--sample 'medium': "),
    (["network", "{d}/missing.nc", "--out", "{d}/n.nc"], "missing.nc: no such file"),
    (["triaxial", "{d}/packing.txt", "--out", "{d}/t"], "needs a '# box xlo xhi ylo yhi zlo zhi' line"),
    (["triaxial", "{d}/boxed.txt", "--out", "{d}/t", "--name", "a/b"], "--name = 'a/b' must be 1-64 letters"),
    # inputs of the wrong kind, each named
    (["fig3", "{d}/empty"], "macro_<sample>.nc"),
    (["flow", "{d}/notes.nc", "--out", "{d}/f.nc"], "not a readable netCDF"),
    (["autocorr", "{d}/packing.txt", "{d}/other.nc", "--out", "{d}/a.nc"], "not a chains file"),
    # outputs that could not be written at the end: refused before any work
    (["network", "{d}/packing.txt", "--out", "{d}/empty"], "--out {d}/empty: is a directory: give a file name"),
    (["network", "{d}/packing.txt", "--out", "{d}/packing.txt/n.nc"], "{d}/packing.txt is a file, not a directory"),
    (["network", "{d}/packing.txt", "--out", "{d}/n.nc", "--figures", "{d}/packing.txt"],
     "--figures {d}/packing.txt: exists and is not a directory"),
    (["flow", "{d}/other.nc", "--out", "{d}/other.nc"], "is an input of this command: give another file name"),
    (["dem", "--preset", "ci", "--out", "{d}/packing.txt/sub"], "--out {d}/packing.txt/sub: {d}/packing.txt is a file"),
    # an analysis' refusal of its parameters (a ValueError from the library)
    (["autocorr", "{d}/packing.txt", "--out", "{d}/a.nc", "--voxel", "1"], "voxel = 1.0 larger than the box"),
]


@pytest.mark.parametrize("argv, words", CASES, ids=[f"{a[0]}-{k}" for k, (a, _) in enumerate(CASES)])
def test_bad_parameters_and_inputs_are_one_line_errors(files, capsys, argv, words):
    before = sorted(p.name for p in files.iterdir())
    assert _main([a.format(d=files) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"mesoscales {argv[0]}: error: "), err
    assert words.format(d=files) in err, err
    assert sorted(p.name for p in files.iterdir()) == before  # nothing written, not even the output directory


def test_a_dem_that_fails_is_exit_3_naming_the_stage(tmp_path, capsys):
    """The DEM's own failure (here a preparation stage that cannot converge within its step
    limit) is one line 'DEM failed: ...' and exit 3, apart from bad input (2)."""
    assert _main(["dem", "--preset", "ci", "--set", "preparation.max_stage_steps=1000", "--out", str(tmp_path / "d")]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mesoscales dem: DEM failed: preparation stage 'growth' did not "
                                                   "reach equilibrium"), err


def test_network_figures_and_missing_products(tmp_path, capsys):
    """`network --figures` writes Figs. 11 and 12 of the packing's network (PNG files of some
    size); `paths` names a product file that is not there (exit 2)."""
    rng = np.random.default_rng(0)
    pos = rng.uniform(0.05, 0.95, (300, 3))
    lines = "".join(f"{x:.6f} {y:.6f} {z:.6f} {r:.6f}\n" for (x, y, z), r in zip(pos, rng.uniform(0.02, 0.05, 300)))
    (tmp_path / "p.txt").write_text("# box 0 1 0 1 0 1\n" + lines)
    assert _main(["network", str(tmp_path / "p.txt"), "--out", str(tmp_path / "n.nc"), "--figures", str(tmp_path / "f")]) == 0
    for name in ("fig11_constrictions.png", "fig12_radius_pdfs.png"):
        png = tmp_path / "f" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000, name
    capsys.readouterr()
    assert _main(["paths", str(tmp_path / "n.nc"), str(tmp_path / "absent.nc"), "--out", str(tmp_path / "pa.nc")]) == 2
    assert "absent.nc: no such file" in capsys.readouterr().err
