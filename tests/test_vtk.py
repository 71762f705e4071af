"""Legacy-VTK export, read back with VTK's own reader (the one ParaView uses), not ours."""
import numpy as np
import pytest

from vtkmodules.util.numpy_support import vtk_to_numpy  # the test extra's vtk: a missing one fails, not skips
from vtkmodules.vtkIOLegacy import vtkPolyDataReader

from mesoscales.io import InputError
from mesoscales.vtk import write_polydata


def _read(path):
    reader = vtkPolyDataReader()
    reader.SetFileName(str(path))
    reader.ReadAllScalarsOn()
    reader.Update()
    assert reader.IsFilePolyData() == 1
    return reader.GetOutput()


def _cells(cell_array) -> np.ndarray:
    """The point ids of each cell of a vtkCellArray, as rows (all cells of one size here)."""
    offsets = vtk_to_numpy(cell_array.GetOffsetsArray())
    conn = vtk_to_numpy(cell_array.GetConnectivityArray())
    return conn.reshape(len(offsets) - 1, -1) if len(offsets) > 1 else conn.reshape(0, 0)


def test_points_lines_vertices_and_fields_read_back_by_vtk(tmp_path):
    """Five points, two lines (0-1, 1-2): VTK reads the points to the 9 digits written, the two
    lines, the unlinked points 3 and 4 as vertex cells (visible in ParaView), the point fields
    (NaN kept) and the line field, after NaN on the vertices (VTK's cell order: vertices, lines)."""
    pts = np.array([[0.0, 0, 0], [1e-3, 2e-3, 3e-3], [np.pi, -1.5, 2.25], [7, 8, 9], [-1, -2, -3]])
    lines = np.array([[0, 1], [1, 2]])
    radius = np.array([1e-4, 2e-4, 3e-4, 4e-4, np.nan])
    chain = np.array([0, 0, 0, -1, -1])
    stress = np.array([1.5e5, -2.0e5])
    p = write_polydata(tmp_path / "a.vtk", pts, lines=lines, point_data={"radius": radius, "chain_id": chain},
                       cell_data={"link_stress": stress}, title="two\nlines")
    pd = _read(p)
    assert pd.GetNumberOfPoints() == 5
    np.testing.assert_allclose(vtk_to_numpy(pd.GetPoints().GetData()), pts, rtol=1e-8, atol=1e-300)
    assert _cells(pd.GetLines()).tolist() == [[0, 1], [1, 2]]
    assert _cells(pd.GetVerts()).ravel().tolist() == [3, 4]
    np.testing.assert_allclose(vtk_to_numpy(pd.GetPointData().GetArray("radius")), radius, rtol=1e-8)
    assert vtk_to_numpy(pd.GetPointData().GetArray("chain_id")).tolist() == chain.tolist()
    cd = vtk_to_numpy(pd.GetCellData().GetArray("link_stress"))
    assert np.isnan(cd[:2]).all() and cd[2:].tolist() == stress.tolist()


def test_points_only_are_vertices(tmp_path):
    pts = np.random.default_rng(0).uniform(size=(50, 3))
    pd = _read(write_polydata(tmp_path / "p.vtk", pts, point_data={"r": pts[:, 0]}))
    assert pd.GetNumberOfPoints() == 50 and pd.GetNumberOfLines() == 0
    assert _cells(pd.GetVerts()).ravel().tolist() == list(range(50))
    np.testing.assert_allclose(vtk_to_numpy(pd.GetPointData().GetArray("r")), pts[:, 0], rtol=1e-8)


def test_network_cli_vtk_is_the_network(tmp_path):
    """``mesoscales network --vtk`` on a text packing: VTK finds one point per pore, one line per
    constriction between two pores (those to the hull are left out) with its pores as ends, and
    the fields equal to the netCDF product's."""
    import xarray as xr

    import mesoscales
    from mesoscales.cli import main
    from mesoscales.io import Packing, write_packing_text

    rng = np.random.default_rng(1)
    pos, r = rng.uniform(0, 6, (300, 3)), rng.uniform(0.1, 0.5, 300)
    write_packing_text(tmp_path / "pk.txt", Packing(pos, r, np.array([[0, 6], [0, 6], [0, 6]], float)))
    assert main(["network", str(tmp_path / "pk.txt"), "--out", str(tmp_path / "net.nc"), "--vtk", str(tmp_path / "net.vtk")]) == 0
    net = xr.load_dataset(tmp_path / "net.nc")
    pd = _read(tmp_path / "net.vtk")
    assert (tmp_path / "net.vtk").read_text().splitlines()[1].startswith(f"mesoscales {mesoscales.__version__}: pore network")
    cp = net["constriction_pores"].values
    inner = (cp >= 0).all(1)
    assert pd.GetNumberOfPoints() == net.sizes["pore"] and pd.GetNumberOfLines() == inner.sum() > 0
    assert (_cells(pd.GetLines()) == cp[inner]).all()
    np.testing.assert_allclose(vtk_to_numpy(pd.GetPointData().GetArray("pore_radius")), net["pore_radius"].values, rtol=1e-8)
    n_vert = pd.GetNumberOfVerts()
    np.testing.assert_allclose(vtk_to_numpy(pd.GetCellData().GetArray("constriction_radius"))[n_vert:],
                               net["constriction_radius"].values[inner], rtol=1e-8)


@pytest.mark.parametrize("kw, words", [
    (dict(points=np.zeros((3, 2))), "points: shape (3, 2)"),
    (dict(lines=np.array([[0, 3]])), "lines: indices in [0, 3], points are 0..2"),
    (dict(point_data={"r": np.zeros(2)}), "point_data['r']: shape (2,), expected (3,)"),
    (dict(point_data={"a b": np.zeros(3)}), "without spaces"),
    (dict(lines=np.array([[0, 1]]), cell_data={"c": np.zeros(2)}), "cell_data['c']: shape (2,), expected (1,)"),
])
def test_bad_input_is_named_and_nothing_written(tmp_path, kw, words):
    kw = {"points": np.zeros((3, 3)), **kw}
    with pytest.raises(InputError) as e:
        write_polydata(tmp_path / "x.vtk", kw.pop("points"), **kw)
    assert words in str(e.value)
    assert not list(tmp_path.iterdir())


def test_chains_and_autocorr_cli_vtk_and_figures(ci_study, tmp_path, capsys):
    """``mesoscales chains SNAPSHOTS.nc --vtk DIR --figures DIR --macro RESULTS`` on the `ci`
    study's dense sample: one VTK file per saved strain, which VTK reads as that snapshot's
    particles (positions as saved) with the product's links as lines and chain ids as a field;
    every line joins two particles of one chain (a link is inside a chain by definition, so this
    would catch lines and ids taken from different snapshots); and Figs. 4-7 written as PNGs.
    Then ``mesoscales autocorr SNAPSHOTS.nc CHAINS.nc --figures DIR`` on that product gives the
    library's autocorr_dataset value for value, and Figs. 8-9."""
    import matplotlib.image as mpimg
    import xarray as xr

    from mesoscales.chains import links_of
    from mesoscales.cli import main

    out, _ = ci_study
    snaps = out / "snapshots_dense.nc"
    vdir, fdir = tmp_path / "vtk", tmp_path / "fig"
    assert main(["chains", str(snaps), "--out", str(tmp_path / "ch.nc"), "--vtk", str(vdir),
                 "--figures", str(fdir), "--macro", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"wrote VTK files to {vdir}" in printed and f"wrote figures to {fdir}" in printed
    ch = xr.load_dataset(tmp_path / "ch.nc")
    sn = xr.load_dataset(snaps)
    strains = ch["strain"].values
    assert sorted(p.name for p in vdir.iterdir()) == sorted(f"chains_dense_{e:.3f}.vtk" for e in strains)
    n_lines = 0
    for k, e in enumerate(strains):
        pd = _read(vdir / f"chains_dense_{e:.3f}.vtk")
        np.testing.assert_allclose(vtk_to_numpy(pd.GetPoints().GetData()), sn["position"].values[0, k], rtol=1e-8)
        li, lj = links_of(ch, "dense", float(e))
        lines = _cells(pd.GetLines())
        assert lines.reshape(-1, 2).tolist() == np.stack([li, lj], 1).tolist()
        cid = vtk_to_numpy(pd.GetPointData().GetArray("chain_id"))
        assert cid.tolist() == ch["chain_id"].values[0, k].tolist()
        if len(li):
            assert (cid[li] >= 0).all() and (cid[li] == cid[lj]).all()
        n_lines += len(li)
    assert n_lines > 0  # the dense sample has chains: the checks above were not vacuous
    names = ["fig4_chains_dense.png", "fig5_chain_statistics.png", "fig6_chained_radius_pdf.png", "fig7_lifespan.png"]
    assert sorted(p.name for p in fdir.iterdir()) == sorted(names)
    for n in names:
        img = mpimg.imread(fdir / n)
        assert img.ndim == 3 and min(img.shape[:2]) > 100 and img.std() > 0  # a picture, not a blank canvas

    from mesoscales.autocorr import autocorr_dataset

    adir = tmp_path / "afig"
    assert main(["autocorr", str(snaps), str(tmp_path / "ch.nc"), "--out", str(tmp_path / "a.nc"), "--figures", str(adir)]) == 0
    printed = capsys.readouterr().out
    assert "dense chained: L'/r_mean (x, y, z) at the first strain = " in printed
    got = xr.load_dataset(tmp_path / "a.nc")
    ref = autocorr_dataset(sn, ch)
    assert set(ref.data_vars) <= set(got.data_vars)
    for v in ref.data_vars:
        np.testing.assert_array_equal(got[v].values, ref[v].values, err_msg=v)
    assert np.isfinite(got["autocorrelation_length_normalized"].values).any()
    assert sorted(p.name for p in adir.iterdir()) == ["fig8_autocorrelation.png", "fig9_autocorrelation_lengths.png"]
