"""benchmarks/rate_ladder.py on synthetic curves with exact answers: a ladder whose q is a known
line in log2(rate) must give that line's slope per halving, the exact difference to the rung 4x
slower, and the pooled sd of members placed at +-delta about their rung's mean."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import paper_speed as ps  # noqa: E402
import rate_ladder as rl  # noqa: E402

TOP = 0.042  # like the loose runs: two windows (0.4-1 %, 1-4 %)


def _curve(q_kpa: float) -> dict:
    g = ps.GRID[ps.GRID <= TOP + 1e-9]
    return {"strain_max": TOP, "q": np.full(g.size, 1e3 * q_kpa), "dem_wall_time_s": 1.0, "config": {}}


def test_line_in_log_rate_gives_its_slope_and_exact_4x_differences():
    a, b, delta = 60.0, 1.5, 0.3  # q = a + b log2(rate) [kPa]; members at +-delta
    rates = [0.625, 0.3125, 0.15625, 0.078125]
    rungs = [("L", r, [_curve(a + b * np.log2(r) + s) for s in (-delta, delta)]) for r in rates]
    res = rl.ladders(rungs)
    assert [tuple(w) for w in res["windows"]] == [(0.004, 0.01), (0.01, 0.04)]
    # two members at +-delta: sd (ddof 1) = delta sqrt 2 in every rung; 4 rungs x 1 dof
    assert res["pooled_sd_kpa"] == pytest.approx([delta * np.sqrt(2)] * 2, rel=1e-9)
    assert res["pooled_sd_dof"] == 4
    lad = res["ladders"][0]
    slowest = a + b * np.log2(rates[-1])
    assert lad["fit"]["per_halving_pct"] == pytest.approx([-100 * b / slowest] * 2, rel=1e-9)
    by = {r["rate"]: r for r in lad["rungs"]}
    assert [r["rate"] for r in lad["rungs"]] == sorted(rates)  # slowest first
    d = by[0.625]["against_4x_slower"]
    assert d["rate"] == 0.15625
    q6, q1 = a + b * np.log2(0.625), a + b * np.log2(0.15625)
    assert d["difference_pct"] == pytest.approx([100 * (q6 / q1 - 1)] * 2, rel=1e-9)
    # se: sd sqrt(1/2 + 1/2) over the slow rung's q
    assert d["se_pct"] == pytest.approx([100 * delta * np.sqrt(2) / q1] * 2, rel=1e-9)
    assert "against_4x_slower" in by[0.3125] and "against_4x_slower" not in by[0.15625]


def test_flat_ladder_is_converged_and_bad_specs_are_named():
    rungs = [("flat", r, [_curve(50.0)]) for r in (0.5, 0.125)]
    lad = rl.ladders(rungs)["ladders"][0]
    assert lad["fit"]["per_halving_pct"] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert lad["rungs"][1]["against_4x_slower"]["difference_pct"] == pytest.approx([0.0, 0.0], abs=1e-12)
    with pytest.raises(SystemExit, match="twice"):
        rl.ladders(rungs + [("flat", 0.5, [_curve(50.0)])])
    for bad in ("L@fast=/x", "L@-1=/x", "@0.5=/x", "L0.5=/x"):
        with pytest.raises(SystemExit, match="--rung"):
            rl.parse_rung(bad)
    assert rl.parse_rung("damping 0, s = 4@0.25=/a,/b") == ("damping 0, s = 4", 0.25, [Path("/a"), Path("/b")])


def test_each_ladder_has_its_own_sd_and_a_ladder_with_too_few_members_borrows_the_pool():
    # ladder "calm" scatters by +-0.1, "rough" by +-1.0; "lone" has one member per rung
    rungs = [("calm", r, [_curve(50.0 + s) for s in (-0.1, 0.1)]) for r in (0.5, 0.125)]
    rungs += [("rough", r, [_curve(40.0 + s) for s in (-1.0, 1.0)]) for r in (0.5, 0.125)]
    rungs += [("lone", r, [_curve(30.0)]) for r in (0.5, 0.125)]
    res = rl.ladders(rungs, min_dof=2)
    by = {lad["label"]: lad for lad in res["ladders"]}
    assert by["calm"]["sd_kpa"] == pytest.approx([0.1 * np.sqrt(2)] * 2, rel=1e-9)
    assert by["rough"]["sd_kpa"] == pytest.approx([1.0 * np.sqrt(2)] * 2, rel=1e-9)
    # the pool over all four two-member rungs: sqrt((2 x 0.02 + 2 x 2) / 4)
    pool = np.sqrt((2 * 0.02 + 2 * 2.0) / 4)
    assert res["pooled_sd_kpa"] == pytest.approx([pool] * 2, rel=1e-9)
    assert by["lone"]["sd_kpa"] == pytest.approx([pool] * 2, rel=1e-9) and by["lone"]["sd_own"] == [False, False]
    assert by["calm"]["sd_own"] == [True, True]
    se = by["rough"]["rungs"][1]["against_4x_slower"]["se_pct"]
    assert se == pytest.approx([100 * np.sqrt(2) / 40.0] * 2, rel=1e-9)
    # by default a ladder's own sd needs 4 degrees of freedom: these have 2, so all borrow the pool
    by = {lad["label"]: lad for lad in rl.ladders(rungs)["ladders"]}
    assert by["calm"]["sd_kpa"] == pytest.approx([pool] * 2, rel=1e-9) and by["calm"]["sd_own"] == [False, False]


def test_curves_from_a_results_directory_equal_their_stored_copy(tmp_path, monkeypatch):
    """A comparison made from a results directory stores its curves (results/paper_curves/) and
    later reruns read that copy: both must see the same q to the last digit, else a rerun moves
    every derived number by round-off (it did: ~1e-6 relative, q was stored to 0.1 Pa)."""
    import xarray as xr

    monkeypatch.setattr(ps, "OUT", tmp_path / "results")
    run = tmp_path / "run"
    run.mkdir()
    e = np.linspace(0.0, TOP, 97)
    q = 6e4 * (1 - np.exp(-e / 0.004)) + np.pi * 1e-3 * np.arange(e.size)  # digits below 0.1 Pa
    ds = xr.Dataset({"axial_strain": (("sample", "record"), e[None]),
                     "deviatoric_stress": (("sample", "record"), q[None]),
                     "lateral_stress_error": (("sample", "record"), np.full((1, e.size), 1e-3))},
                    coords={"sample": ["loose"]}, attrs={"dem_wall_time_s": 1.0, "dem_steps": 10, "config": "{}"})
    ds.to_netcdf(run / "macro_loose.nc")
    direct = ps.curves(run)
    stored = ps.curves(ps.store("a run", run, direct))
    assert np.array_equal(direct["loose"]["q"], stored["loose"]["q"])
    # and that precision is 0.1 Pa: the interpolated q is kept to within 0.05 Pa
    g = ps.GRID[ps.GRID <= TOP + 1e-9]
    assert np.max(np.abs(direct["loose"]["q"] - np.interp(g, e, q))) <= 0.05 + 1e-9
    # storing it again from the same directory refreshes the copy; another directory under the
    # same label (another run whose label repeats, e.g. '<label> realization 1') is refused, not
    # written over the stored curves that earlier sections read
    ps.store("a run", run, direct)
    other = tmp_path / "other"
    other.mkdir()
    with pytest.raises(SystemExit, match="give the run another label"):
        ps.store("a run", other, direct)
    assert ps.curves(ps.OUT / "paper_curves" / "a_run.json")["loose"]["q"].tolist() == stored["loose"]["q"].tolist()
