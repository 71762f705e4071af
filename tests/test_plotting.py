"""Figure helpers of mesoscales.plotting."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402

from mesoscales import plotting  # noqa: E402


@pytest.fixture
def footer():
    plotting.FOOTER = "mesoscales: six servo walls (analyses in the core boxes)"
    yield plotting.FOOTER
    plotting.FOOTER = None


def test_the_footer_never_sits_on_an_axis_label(tmp_path, footer):
    """A figure whose x label reaches the canvas' bottom edge (the case of chain_definitions.png,
    where the old footer, drawn inside the canvas, covered the label): the footer must lie wholly
    below every Axes' tight box, labels included, and still be in the saved image (its grey, 0.35
    -> 89 of 255, in the image's bottom rows)."""
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(np.arange(10), np.arange(10))
    ax.set_xlabel(r"$|\varepsilon_{zz}|$ [%]" + " long label " * 6)
    fig.subplots_adjust(bottom=0.06)  # the label now runs to the canvas' edge
    path = tmp_path / "f.png"
    plotting._save(fig, path)
    r = FigureCanvasAgg(fig).get_renderer()  # plt.close left the figure a bare canvas
    foot = [t for t in fig.texts if t.get_text() == footer]
    assert len(foot) == 1
    fb = foot[0].get_window_extent(r)
    assert fb.y1 <= ax.get_tightbbox(r).y0 + 1e-9
    img = plt.imread(path)[..., :3]
    grey = np.all(np.abs(img - 0.35) < 0.03, axis=-1)
    rows = np.nonzero(grey.any(axis=1))[0]
    assert rows.size and rows.max() > 0.9 * img.shape[0]


def test_no_footer_no_cropping(tmp_path):
    """Without a footer the figure is saved at its own size (6 x 4.5 in at 110 dpi)."""
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot([0, 1], [0, 1])
    path = tmp_path / "g.png"
    plotting._save(fig, path)
    assert plt.imread(path).shape[:2] == (495, 660)


def test_fig3_carries_the_footer(tmp_path, footer):
    """Fig. 3 is saved through the same helper as the other figures, so it too says which boundary
    mode made it (it used to be saved on its own, without the footer)."""
    import xarray as xr

    e = np.linspace(0, 0.2, 21)
    macro = xr.Dataset(
        {"axial_strain": (("sample", "step"), np.tile(e, (2, 1))),
         "deviatoric_stress": (("sample", "step"), np.vstack([1e5 * e, 2e5 * e])),
         "volumetric_strain": (("sample", "step"), np.vstack([-0.1 * e, 0.1 * e]))},
        coords={"sample": ["loose", "dense"]})
    path = tmp_path / "fig3.png"
    fig = plotting.fig3(macro, path)
    assert [t.get_text() for t in fig.texts] == [footer]
    assert path.stat().st_size > 0


def test_chain_statistic_draws_q_of_the_chains_samples_only():
    """A study's macro file (three samples) with the chains of one sample: the twin axis carries
    that sample's q alone, in its colour, in kPa against |eps_zz| in % (it used to draw all three,
    so two q curves stood beside chain statistics that were not there)."""
    import xarray as xr

    e = np.linspace(0, 0.2, 21)
    names = ["loose", "medium", "dense"]
    macro = xr.Dataset({"axial_strain": (("sample", "step"), np.tile(e, (3, 1))),
                        "deviatoric_stress": (("sample", "step"), np.vstack([1e5 * e, 2e5 * e, 3e5 * e]))},
                       coords={"sample": names})
    chains = xr.Dataset({"chained_fraction": (("sample", "strain"), [[0.1, 0.2, 0.15]])},
                        coords={"sample": ["medium"], "strain": [0.0, 0.1, 0.2]})
    fig, ax = plt.subplots()
    plotting.plot_chain_statistic(chains, "chained_fraction", macro=macro, ax=ax)
    twin = [a for a in fig.axes if a is not ax]
    assert len(twin) == 1 and len(twin[0].lines) == 1
    q = twin[0].lines[0]
    np.testing.assert_allclose(q.get_xdata(), 100 * e)
    np.testing.assert_allclose(q.get_ydata(), 200 * e)  # medium's 2e5 * e Pa in kPa
    assert q.get_color() == ax.lines[0].get_color()
    np.testing.assert_allclose(ax.lines[0].get_ydata(), [10, 20, 15])
    plt.close(fig)


def test_fig14_colours_each_step_by_the_constriction_it_crosses(tmp_path):
    """Fig. 14's segment colours: the radius of the constriction each step crosses, as
    next_links(return_radius=True) gives it, checked against a dictionary of every constriction by
    its two pores, either way round (the loop fig14 had), with 0 where a path stops; then the
    figure itself."""
    from mesoscales.flow import flow_dataset
    from mesoscales.network import build_network
    from mesoscales.paths import next_links, paths_dataset

    rng = np.random.default_rng(2)
    pos = rng.uniform(0, 10, (400, 3))
    rad = rng.uniform(0.3, 0.8, 400)
    box = np.stack([(pos - rad[:, None]).min(0), (pos + rad[:, None]).max(0)], 1)
    net = build_network(pos, rad, box=box)
    cp, cr = net["constriction_pores"].values, net["constriction_radius"].values
    ref = {}
    for k, (a, b) in enumerate(cp):
        if b >= 0:
            ref[(a, b)] = ref[(b, a)] = cr[k]
    fl = flow_dataset(net, pos, rad, boundary_tol=0.5)
    pa = paths_dataset(net, fl)
    succ, step, crossed = next_links(net, fl, pa["radius"].values[[0, 30]], return_radius=True)
    moves = succ >= 0
    assert moves[0].sum() > 100 and (~moves).any()  # steps to check, and pores where a path stops
    assert crossed[~moves].tolist() == [0.0] * int((~moves).sum())
    assert crossed[moves].tolist() == [ref[(a, b)] for a, b in zip(np.nonzero(moves)[1], succ[moves])]
    assert np.array_equal(next_links(net, fl, pa["radius"].values[[0, 30]])[0], succ)  # the same links without it
    fig = plotting.fig14(net, pa, fl["pore_pressure"].values, box, path=None)
    lc = fig.axes[0].collections[0]
    rm = float(net.attrs["r_mean"])
    c = lc.get_array()  # every step crosses a constriction of the network: a radius of it, in r_mean
    assert c.size > 0 and np.isin(np.round(c * rm, 12), np.round(cr, 12)).all()
    plotting._save(fig, tmp_path / "fig14.png")
    assert (tmp_path / "fig14.png").stat().st_size > 10_000
