"""Bad arrays given to the analyses' plain-array entry points (a packing, its box and a contact
list from any DEM code) are one-line ValueErrors naming the parameter and its first bad row
(mesoscales._checks), not an IndexError, a broadcast error, a LinAlgError from a NaN force, or
a result built on a negative radius: each case below was one of those before the checks."""
import numpy as np
import pytest

from mesoscales.autocorr import analyse_phases
from mesoscales.chains import find_chains, particle_stress
from mesoscales.network import build_network
from mesoscales.snapshots import from_arrays

RNG = np.random.default_rng(0)
P = RNG.random((60, 3))
R = np.full(60, 0.05)
BOX = np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]])
I = np.array([0, 1, 2])
J = np.array([1, 2, 3])
F = RNG.random((3, 3))
C = RNG.random((3, 3))


def _with(a, row, value):
    a = np.array(a, float)
    a[row] = value
    return a


PACKINGS = [
    (lambda p, r: (p[:, :2], r), "positions has shape (60, 2): must be (n, 3)"),
    (lambda p, r: (p, r[:5]), "radii has shape (5,): must be (60,)"),
    (lambda p, r: (_with(p, 5, np.nan), r), "positions: row 5 is not finite"),
    (lambda p, r: (p, -r), "radii: row 0 (and 59 more) is -0.05: every radius must be finite and > 0"),
    (lambda p, r: (p, _with(r, 7, 0.0)), "radii: row 7 is 0.0"),
]


@pytest.mark.parametrize("bad, words", PACKINGS)
@pytest.mark.parametrize("entry", ["network", "chains", "snapshot", "autocorr"])
def test_bad_packing(entry, bad, words):
    p, r = bad(P, R)
    calls = {"network": lambda: build_network(p, r, box=BOX),
             "chains": lambda: find_chains(60, I, J, F, C, p, r),
             "snapshot": lambda: from_arrays(p, r, BOX, I, J, F, C),
             "autocorr": lambda: analyse_phases(p, r, BOX, {"all": np.ones(60, bool)})}
    with pytest.raises(ValueError) as exc:
        calls[entry]()
    assert words in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("box, words", [
    (BOX.T, "box has shape (2, 3): must be (3, 2), [[xlo, xhi], [ylo, yhi], [zlo, zhi]]"),  # lo row, hi row
    (BOX[:, ::-1], "box = [[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]: must be finite, with hi > lo on every axis"),
    (_with(BOX, (1, 1), np.inf), "box = [[0.0, 1.0], [0.0, inf], [0.0, 1.0]]: must be finite"),
])
@pytest.mark.parametrize("entry", ["network", "snapshot", "autocorr"])
def test_bad_box(entry, box, words):
    calls = {"network": lambda: build_network(P, R, box=box),
             "snapshot": lambda: from_arrays(P, R, box, I, J, F, C),
             "autocorr": lambda: analyse_phases(P, R, box, {"all": np.ones(60, bool)})}
    with pytest.raises(ValueError) as exc:
        calls[entry]()
    assert words in str(exc.value)


@pytest.mark.parametrize("entry", ["network", "snapshot"])
def test_walls_must_hold_the_centres(entry):
    """Walls beside the packing (here shifted by 2 edges) gave a network without one core pore,
    silently: every sphere centre must lie between its walls. The autocorrelation takes its box
    as a window into which spheres beyond it may cut, and a periodic cell its spheres unwrapped:
    neither is held to it."""
    far = BOX + 2.0
    calls = {"network": lambda b, **kw: build_network(P, R, box=b, **kw),
             "snapshot": lambda b, **kw: from_arrays(P, R, b, I, J, F, C, **kw)}
    with pytest.raises(ValueError, match=r"positions: row 0 \(and 59 more\) at .* lies outside the box \[\[2.0, 3.0\]"):
        calls[entry](far)
    one = _with(P, 4, [0.5, 0.5, 1.2])
    with pytest.raises(ValueError, match=r"positions: row 4 at \[0.5, 0.5, 1.2\] lies outside"):
        (build_network(one, R, box=BOX) if entry == "network" else from_arrays(one, R, BOX, I, J, F, C))
    calls[entry](far, periodic=True)  # unwrapped spheres of a periodic cell
    analyse_phases(P, R, far, {"all": np.ones(60, bool)})


@pytest.mark.parametrize("i, j, f, c, words", [
    (I, [1, 2, 70], F, C, "j: contact 2 names particle 70: must be in [0, 60) or < 0 (a wall)"),
    ([0, -1, 2], J, F, C, "i: contact 1 names particle -1: must be in [0, 60)"),
    ([0, 2, 2], J, F, C, "contact 1 joins particle 2 to itself"),
    (I, J[:2], F, C, "i has 3 contacts and j 2: must be as many"),
    (I + 0.5, J, F, C, "i has dtype float64: must hold particle indices"),
    (I, J, _with(F, 1, np.nan), C, "force: contact 1 is not finite"),
    (I, J, F[:, :2], C, "force has shape (3, 2): must be (3, 3)"),
    (I, J, F, _with(C, 2, np.inf), "point: contact 2 is not finite"),
    # each contact listed twice (its i-j and j-i rows): stresses doubled and no chains, silently
    ([0, 1, 2, 1, 2], [1, 2, 3, 0, 1], _with(np.ones((5, 3)), [3, 4], -1), np.ones((5, 3)),
     "contacts 0 and 3 both join particles 0 and 1 (1 more such pairs): list each contact once"),
    ([0, 4, 1, 4], [1, -2, 2, -2], np.ones((4, 3)), np.ones((4, 3)), "contacts 1 and 3 both join particle 4 and wall -2: list"),
])
@pytest.mark.parametrize("entry", ["stress", "snapshot"])
def test_bad_contacts(entry, i, j, f, c, words):
    with pytest.raises(ValueError) as exc:
        if entry == "stress":
            particle_stress(60, i, j, f, c, P, R)
        else:
            from_arrays(P, R, BOX, i, j, f, c)
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_good_contacts_are_taken_as_they_are():
    """Wall contacts (j < 0) and whole-number float indices (a text table's columns) pass, and
    give the same stresses as int64 indices."""
    j = np.array([1, -3, 3])
    # one sphere on two walls, and two spheres on one wall, are no duplicates
    particle_stress(60, np.array([0, 0, 1, 5]), np.array([-1, -3, -1, 6]), np.ones((4, 3)), np.ones((4, 3)), P, R)
    a = particle_stress(60, I, j, F, C, P, R)
    b = particle_stress(60, I.astype(float), j.astype(float), F, C, P, R)
    assert np.array_equal(a, b) and np.abs(a[[0, 1, 2, 3]]).sum() > 0
    with pytest.raises(ValueError, match="n = 61 particles, but positions has 60 rows"):
        particle_stress(61, I, j, F, C, P, R)
    with pytest.raises(ValueError, match=r"phases\['x'\] has shape \(59,\): must be \(60,\)"):
        analyse_phases(P, R, BOX, {"x": np.ones(59, bool)})
