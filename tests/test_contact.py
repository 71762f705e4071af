"""Binned linear contact law: the stiffness error of the radius binning is bounded and measured."""
import numpy as np
import pytest

from mesoscales.dem.contact import assign_types, bin_edges, binning_error, normal_stiffness, representative_radii


def test_exact_law_values():
    E = 356e6
    assert normal_stiffness(1e-3, 1e-3, E) == pytest.approx(E * 1e-3)  # equal spheres: k = E r
    assert normal_stiffness(1e-3, np.inf, E) == pytest.approx(2 * E * 1e-3)  # sphere on a wall: 2 E r


def test_types_cover_all_radii():
    r = np.random.default_rng(0).uniform(1e-4, 1e-3, 1000)
    e = bin_edges(r.min(), r.max(), 16)
    t = assign_types(r, e)
    assert t.min() == 1 and t.max() == 16
    assert (e[t - 1] <= r).all() and (r <= e[t]).all()


@pytest.mark.parametrize("n_types, bound", [(8, 0.155), (16, 0.075), (32, 0.037)])
def test_binning_error_bound(n_types, bound):
    """The worst case of log bins of ratio rho = 10^(1/n): each radius is off its bin centre by at most
    sqrt(rho), and k_n = 2E r1 r2/(r1+r2) is 1-homogeneous, so |k_binned/k - 1| <= sqrt(rho) - 1 (max);
    the rms over uniform-by-number random pairs is about a third of it (lammps_notes: 5.9/2.9/1.4 %)."""
    rng = np.random.default_rng(1)
    r1, r2 = rng.uniform(1e-4, 1e-3, (2, 20000))
    e = bin_edges(1e-4, 1e-3, n_types)
    err = binning_error(r1, r2, e, 356e6)
    rho = 10 ** (1 / n_types)
    assert err["max"] <= np.sqrt(rho) - 1 + 1e-9
    assert err["max"] < bound
    assert 0.2 * (np.sqrt(rho) - 1) < err["rms"] < 0.6 * (np.sqrt(rho) - 1)


def test_representative_radius_is_geometric_centre():
    e = bin_edges(1.0, 16.0, 4)
    assert np.allclose(representative_radii(e), np.sqrt(e[:-1] * e[1:]))
