"""benchmarks/creep_hold.py: its time grid and fit on exact inputs, and on a 300-sphere periodic
cell that its shear is protocol.triaxial's own test and that its hold holds the axial strain."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import creep_hold as ch  # noqa: E402


def test_hold_times_are_log_spaced_and_end_at_the_hold_time():
    t = ch.hold_times(1.0, first=1e-3, per_decade=8)
    assert t[0] == pytest.approx(1e-3) and t[-1] == 1.0
    assert np.all(np.diff(t) > 0)
    assert t.size == 3 * 8 + 1  # three decades, 8 per decade, the end included
    assert np.diff(np.log10(t)) == pytest.approx(np.full(t.size - 1, 1 / 8))


def test_relaxation_slope_of_a_log_law_and_too_few_points():
    """y = a + b log10(t) gives b exactly (per decade), whatever lies before the fit range; with
    fewer than 3 points in it, NaN (the summary reports it, nothing is fitted)."""
    t = ch.hold_times(0.5)
    y = 3.0 - 1.7 * np.log10(t)
    y[t < ch.FIT_FROM_S] += 50.0  # the inertial transient is outside the fit
    assert ch.relaxation_slope(t, y) == pytest.approx(-1.7, rel=1e-12)
    assert np.isnan(ch.relaxation_slope(t[t < 0.012], y[t < 0.012]))


def test_q_of_principal_stresses():
    # triaxial state: q = |s_z - s_x|; isotropic: 0
    assert ch.q_of(np.array([1e5, 1e5, 1.6e5])) == pytest.approx(6e4)
    assert ch.q_of(np.full(3, 2e5)) == 0.0


def test_shear_is_the_triaxial_test_and_the_hold_holds(periodic_study):
    """The shear phase reproduces protocol.triaxial's q bit for bit at every log point both make
    (the same chunks, the same set-up runs at the snapshot marks: a loop that skips those differs
    at 1e-7 already), so the hold starts from the test's own state; during the hold the cell's z
    length does not move at all and the lateral stresses stay servo-held (within 2 %: the periodic
    servo's error in a 300-sphere cell)."""
    from mesoscales.config import load
    from mesoscales.dem.protocol import triaxial
    from mesoscales.io import read_packing_text

    out, _ = periodic_study
    pk = read_packing_text(out / "prepared_loose.txt")
    cfg = load("ci_periodic", overrides={"triaxial.strain": 0.006, "triaxial.snapshot_every": 0.003})
    res = triaxial(pk, cfg)
    run = ch.one_run(pk, cfg, 0.006, 0.002)
    ea, qa = res.records["axial_strain"], res.records["deviatoric_stress"]
    eb, qb = np.array(run["shear"]["axial_strain"]), np.array(run["shear"]["q"])
    common = np.isin(ea, eb)
    assert common.sum() == eb.size >= 4
    assert np.array_equal(qa[common], qb)
    h = {k: np.array(v) for k, v in run["hold"].items()}
    assert np.ptp(h["axial_strain"]) == 0.0 and h["axial_strain"][0] == eb[-1]
    assert h["time"][0] == 0.0 and h["time"][-1] == pytest.approx(0.002, abs=run["dt"])
    assert np.all(np.diff(h["time"]) > 0)
    assert np.abs(h["lateral_stress_error"]).max() < 0.02
    s = ch.summary(run)
    # the hold's first record follows the snapshot mark's set-up run, which refreshes the ghosts'
    # velocities in the damping forces (0.1 % of q here)
    assert s["q_start_kpa"] == h["q"][0] / 1e3 == pytest.approx(qb[-1] / 1e3, rel=5e-3)
    assert np.isfinite(s["q_change_pct"]) and np.isnan(s["q_pct_per_decade"])  # 2 ms: nothing to fit


def test_a_label_keeps_one_setting(tmp_path, monkeypatch):
    """Runs under one label share their settings: another hold time under it is an error naming
    --label; a later note is added without touching the runs."""
    monkeypatch.setattr(ch, "OUT", tmp_path)
    monkeypatch.setattr(ch, "JSON", tmp_path / "creep_hold.json")
    meta = {"packing": "p.txt", "preset": "periodic", "overrides": [], "hold_strain": 0.02, "hold_time_s": 1.0,
            "jitter": 1e-9, "note": "", "compare": ""}
    ch._update("L", 0, {"summary": {}}, meta)
    with pytest.raises(SystemExit, match="--label 'L' holds runs of other settings"):
        ch._update("L", 1, {"summary": {}}, {**meta, "hold_time_s": 0.5})
    res = ch._update("L", 0, None, {**meta, "note": "prepared so"})
    assert res["labels"]["L"]["note"] == "prepared so" and list(res["labels"]["L"]["runs"]) == ["0"]
    assert ch._update("L", 0, None, meta)["labels"]["L"]["note"] == "prepared so"  # an empty note keeps it


def test_several_holds_resume_the_shear_between_them(periodic_study):
    """Holds at 0.3 % and 0.6 %: the first is the single hold at 0.3 % (same trajectory up to it,
    same q at its start and end), the shear goes on after it to 0.6 %, and each hold keeps its
    own axial strain fixed."""
    from mesoscales.config import load
    from mesoscales.io import read_packing_text

    out, _ = periodic_study
    pk = read_packing_text(out / "prepared_loose.txt")
    cfg = load("ci_periodic", overrides={"triaxial.snapshot_every": 0.003})
    one = ch.one_run(pk, cfg, 0.003, 0.001)
    two = ch.one_run(pk, cfg, [0.006, 0.003], 0.001)
    assert two["hold"]["q"] == one["hold"]["q"]
    (later,) = two["later_holds"]
    assert np.ptp(later["axial_strain"]) == 0.0 and later["axial_strain"][0] == pytest.approx(0.006, abs=1e-4)
    assert max(two["shear"]["axial_strain"]) == later["axial_strain"][0] > one["hold"]["axial_strain"][0]
    s = ch.summary(two)
    assert s["holds_at_strain"] == [two["hold"]["axial_strain"][0], later["axial_strain"][0]]
    assert s["holds_q_end_kpa"] == [two["hold"]["q"][-1] / 1e3, later["q"][-1] / 1e3]


def test_chains_at_the_start_and_end_of_a_hold(periodic_study):
    """With chains=True each hold carries the force-chain statistics of its start and end
    (mesoscales.chains on the engine's own contact table): fractions within [0, 1], the chained
    particles at least 3 per chain, and the summary lists them per hold."""
    from mesoscales.config import load
    from mesoscales.io import read_packing_text

    out, _ = periodic_study
    pk = read_packing_text(out / "prepared_dense.txt")
    cfg = load("ci_periodic", overrides={"triaxial.snapshot_every": 0.003})
    run = ch.one_run(pk, cfg, 0.003, 0.001, chains=True)
    for when in ("start", "end"):
        c = run["hold"][f"chains_{when}"]
        assert 0.0 < c["chained_fraction"] < 1.0 and c["mean_chain_length"] >= 3
    s = ch.summary(run)
    assert s["holds_chained_fraction_end"] == [run["hold"]["chains_end"]["chained_fraction"]]
