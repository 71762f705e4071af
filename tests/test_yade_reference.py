"""Against YADE (Debian's yade 2023.02a), code we did not write: a 200-sphere packing between six
walls at 100 kPa, made and exported by docs/yade/export_packing.py (tests/data/yade_200; rerun
``yade -n -x docs/yade/export_packing.py tests/data/yade_200 200 1`` to regenerate it). The
export's contacts, read by mesoscales' text reader, must give back YADE's own numbers: the sum
of the contact forces on each sphere (``O.forces.f``) and its stress tensor
(``utils.bodyStressTensors``: (1 / V) sum x f, tension positive). Both are sums of the same
terms in another order, so they agree to round-off (1e-12 of the largest value; measured
2e-14 and 3e-16). And the flow: YADE's FlowEngine (DEM-PFV, docs/yade/flow_reference.py:
``yade_flow.json``, ``yade_conductances.txt``) on that packing and on the `quick` preset's
medium sample (2,000 spheres, tests/data/yade_2000)."""
import json
from pathlib import Path

import numpy as np
import pytest

import mesoscales.flow as flow
from mesoscales.chains import chains_dataset, particle_stress
from mesoscales.io import read_contacts_text, read_packing_text
from mesoscales.network import build_network
from mesoscales.snapshots import from_arrays

DATA = Path(__file__).resolve().parent / "data" / "yade_200"


def _export():
    pk = read_packing_text(DATA / "packing.txt")
    return pk, read_contacts_text(DATA / "contacts.txt", pk)


def test_contact_forces_sum_to_yades_body_forces():
    """The sign convention of the text format (f: the force on i exerted by j, -f on j) is
    YADE's: each sphere's summed contact forces are O.forces.f, walls included."""
    pk, c = _export()
    f = np.zeros((pk.n, 3))
    np.add.at(f, c["i"], c["force"])
    pp = c["j"] >= 0
    np.add.at(f, c["j"][pp], -c["force"][pp])
    ref = np.loadtxt(DATA / "yade_forces.txt")
    assert (c["j"] < 0).sum() == 111 and pp.sum() == 286  # the export: wall and sphere contacts both checked
    assert np.abs(f - ref).max() < 1e-12 * np.abs(c["force"]).max()


def test_particle_stress_is_yades_body_stress():
    """mesoscales' particle stress (compression positive, symmetrised) is minus the symmetric
    part of YADE's bodyStressTensors, sphere by sphere."""
    pk, c = _export()
    ours = particle_stress(pk.n, c["i"], c["j"], c["force"], c["point"], pk.positions, pk.radii)
    y = np.loadtxt(DATA / "yade_body_stress.txt").reshape(-1, 3, 3)
    ref = -0.5 * (y + y.transpose(0, 2, 1))
    assert np.abs(ours - ref).max() < 1e-12 * np.abs(ref).max()
    # at 100 kPa the mean of the spheres' own stresses is compressive, of the order of 100 kPa / (1 - n)
    assert 5e4 < np.trace(ref.mean(0)) / 3 < 1e6


def test_the_export_analyses():
    """The export goes through the analyses as it is: chains and a network with core pores."""
    pk, c = _export()
    snap = from_arrays(pk.positions, pk.radii, pk.bounding_box(), c["i"], c["j"], c["force"], c["point"])
    ch = chains_dataset(snap)
    assert 0.05 < float(ch["chained_fraction"].squeeze()) < 0.5
    net = build_network(pk.positions, pk.radii, box=pk.bounding_box())
    assert net.attrs["n_degenerate"] == 0 and int(net["pore_in_core"].sum()) > 100


@pytest.mark.parametrize("name, tol", [("yade_2000", 0.05), ("yade_200", 0.6)])
def test_permeability_against_yades_flow_engine(name, tol, monkeypatch):
    """The apparent permeability along x, y and z against FlowEngine's on the same packing (no
    clamping, no-slip walls). The two share the regular triangulation (the same cells, power
    centres to 1e-12 r_mean at N = 10,000) and, away from the walls, every conductance
    (test_facet_conductances_are_yades), but not the walls: YADE's cells along a wall have the
    wall as a vertex, ours stop at the spheres' hull, and the inlet and outlet are its wall
    cells, ours the tetrahedra with a sphere within 0.1 r_mean of the wall. That matters less the
    larger the sample: measured -4.5 to +0.7 % at N = 2,000 (tolerance 5 %), +38 to +55 % at
    N = 200 (60 %), -3.8 to +1.9 % at 10,000 (the three `paper` samples, README). Left in, the tetrahedra beyond the walls
    (flow.beyond_walls) short-circuit the flow along the side walls: 3e5 to 1.5e8 times YADE's
    with the facets' hydraulic radii (their double pyramids reach power centres up to 1e5 r_mean
    away), 1.7 to 190 times with the whole cells'."""
    pk = read_packing_text(DATA.parent / name / "packing.txt")
    ref = json.loads((DATA.parent / name / "yade_flow.json").read_text())
    net = build_network(pk.positions, pk.radii, box=pk.bounding_box())
    ours = {ax: float(flow.flow_dataset(net, pk.positions, pk.radii, axis=ax)["permeability"]) for ax in "xyz"}
    for ax in "xyz":
        assert ours[ax] == pytest.approx(ref[ax]["permeability"], rel=tol), ax
    monkeypatch.setattr(flow, "beyond_walls", lambda net: np.zeros(net.sizes["pore"], bool))
    short = [float(flow.flow_dataset(net, pk.positions, pk.radii, axis=ax)["permeability"]) / ref[ax]["permeability"]
             for ax in "xyz"]
    assert max(short) > 1 + 2 * tol  # what the test guards against


def _facet_keys(vertices, n):
    v = np.sort(np.asarray(vertices, np.int64), 1)
    return ((v[:, 0] * n + v[:, 1]) * n + v[:, 2]).tolist()


def test_facet_conductances_are_yades():
    """Every facet of three spheres between two of YADE's cells without a wall vertex (the 1,294
    of the 200-sphere export: yade_conductances.txt, docs/yade/flow_reference.py
    --conductances) is a link of our flow with YADE's DEM-PFV conductance A_f R_h^2 / (8 mu L):
    the fluid area with YADE's segment beyond an edge, the hydraulic radius 2 V / S of the
    facet's share of the two cells (the double pyramid on the two power centres) and the power
    centres' distance. Without our length floor (min_length=0: YADE has none) they agree to
    round-off (1e-9; measured 6e-12 here, 1e-6 over the 100,813 such facets at N = 10,000);
    with it, only floored links differ. The whole cells' hydraulic radius (flow method 2 and
    before, hydraulic_radius='cells') gave a median 0.75x YADE's conductance, 13 % of the links
    within 10 % of it."""
    pk = read_packing_text(DATA / "packing.txt")
    ref = np.loadtxt(DATA / "yade_conductances.txt")
    net = build_network(pk.positions, pk.radii, box=pk.bounding_box())
    index = dict(zip(_facet_keys(net["constriction_vertices"].values, pk.n), range(net.sizes["constriction"])))
    yk = _facet_keys(ref[:, :3], pk.n)
    assert len(yk) == 1294 and all(k in index for k in yk)
    c = np.array([index[k] for k in yk])

    def ratio(**kw):
        fl = flow.flow_dataset(net, pk.positions, pk.radii, axis="x", viscosity=1e-3, **kw)
        return fl["constriction_conductance"].values[c] / ref[:, 3]

    assert np.abs(ratio(min_length=0.0) - 1).max() < 1e-9
    L = np.linalg.norm(np.diff(net["pore_position"].values[net["constriction_pores"].values[c]], axis=1)[:, 0], axis=1)
    floored = L < 0.05 * float(net.attrs["r_mean"])
    assert floored.any() and np.abs(ratio()[~floored] - 1).max() < 1e-9
    old = ratio(min_length=0.0, hydraulic_radius="cells")
    assert np.median(old) < 0.85 and np.mean(np.abs(old - 1) < 0.1) < 0.2


def test_constriction_radii_are_yades():
    """Every facet of three spheres in YADE's triangulation (getConstrictionsFull: the circle in
    the facet tangent to the three spheres, YADE's Compute_EffectiveRadius) is a constriction of
    our network with the same radius, to round-off (1e-10; measured 1.5e-13 over the 19,436
    facets of the 2,000-sphere packing): YADE's and our regular triangulations have the same
    facets there, and two independent closed forms give the same circle."""
    pk = read_packing_text(DATA / "packing.txt")
    ref = np.loadtxt(DATA / "yade_constrictions.txt")
    net = build_network(pk.positions, pk.radii, box=pk.bounding_box())
    ours = dict(zip(_facet_keys(net["constriction_vertices"].values, pk.n), net["constriction_radius"].values))
    yk = _facet_keys(ref[:, :3], pk.n)
    assert len(yk) == 1582 and all(k in ours for k in yk)
    got = np.array([ours[k] for k in yk])
    assert np.abs(got / ref[:, 3] - 1).max() < 1e-10


@pytest.mark.parametrize("wall_group_radius, ok", [("weighted", True), ("centre", False)])
def test_triaxial_start_is_yades(wall_group_radius, ok, lammps_available):
    """The drained triaxial test of our DEM against YADE's on the same 2,000 spheres
    (tests/data/yade_2000, from rest without contact history), up to 0.4 % axial strain, where
    the response is still nearly elastic and both runs follow one deterministic path (the
    slips that make two codes' curves part come later). YADE ran docs/yade/triaxial_reference.py:
    our contact law without its dashpot (FrictPhys; hence restitution = 1 here), walls of
    stiffness 2 E r, NewtonIntegrator damping 0.2, our time step and our wall servo, its
    consolidation stopped after the 10 chunks ours takes (yade_triaxial.json). q over 0.1-0.4 %
    (16 points) must be YADE's within 2 % on average and 3.5 % at every point: our pair law bins
    the radii into 16 types (k_n within 7.5 %, rms 2-3 % over the contacts, of either sign),
    YADE's Cundall damping takes the mid-step velocity and ours the current one, and YADE takes
    one step before its first chunk to find the contacts. Measured: mean -0.7 %, worst -2.0 %.
    With DEM model 2's walls (wall_group_radius = "centre": the wall groups' stiffness from
    their ranges' geometric centres, 24 % softer in sum than the exact law at this packing's
    wall) ours lagged: mean -3.0 %, worst -5.7 %, which the test must refuse."""
    from mesoscales.config import load
    from mesoscales.dem.protocol import triaxial

    ref = json.loads((DATA.parent / "yade_2000" / "yade_triaxial.json").read_text())
    s = ref["settings"]
    pk = read_packing_text(DATA.parent / "yade_2000" / "packing.txt")
    cfg = load("quick", overrides={"material.restitution": 1.0, "material.wall_group_radius": wall_group_radius,
                                   "triaxial.strain": 0.004, "triaxial.log_every": 0.0002,
                                   "triaxial.snapshot_every": 0.004})
    assert (cfg.triaxial.strain_rate, cfg.triaxial.chunk_steps, cfg.triaxial.servo_gain) == (s["rate"], s["chunk"], s["gain"])
    res = triaxial(pk, cfg)
    r = res.records
    dt = ref["dt"]
    shear = int(round(r["time"][-1] / dt))
    assert res.steps - shear == s["consolidation_chunks"] * s["chunk"], "our consolidation took another length"
    yr = ref["records"]
    qy = np.asarray(yr["stress_zz"]) - 0.5 * (np.asarray(yr["stress_xx"]) + np.asarray(yr["stress_yy"]))
    grid = np.arange(0.001, 0.0040001, 0.0002)
    err = np.interp(grid, r["axial_strain"], r["deviatoric_stress"]) / np.interp(grid, yr["axial_strain"], qy) - 1
    assert (abs(err.mean()) < 0.02 and np.abs(err).max() < 0.035) == ok, err
