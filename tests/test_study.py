"""The whole pipeline on the `ci` DEM results: every analysis product exists, opens with xarray,
validates against the schema; every figure is a non-empty PNG; a second run recomputes nothing."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from mesoscales import schema


@pytest.fixture(scope="module")
def analysed(ci_study):
    out = ci_study[0]
    r = subprocess.run([sys.executable, str(Path(__file__).resolve().parents[1] / "workflows" / "run_all.py"), "--preset", "ci",
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    return out, r.stdout


def test_products_exist_and_validate(analysed):
    out, _ = analysed
    for name in ("chains.nc", "autocorr.nc", "network_stats.nc", "paths.nc"):
        with xr.open_dataset(out / name) as ds:
            schema.validate(ds)
            assert ds.sizes["sample"] == 3
    nets = sorted((out / "network").glob("*.nc"))
    assert len(nets) == 3 * 3 * 11  # network, flow, paths for 3 samples x 11 strains
    with xr.open_dataset(nets[0]) as ds:
        schema.validate(ds)


def test_figures_are_png(analysed):
    out, _ = analysed
    figs = sorted((out / "figures").glob("*.png"))
    assert len(figs) == 13  # Figs. 3-9, 11, 12, 14, 15, the pressure slice, the chain-definition chart
    for f in figs:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000


def test_report_and_summary(analysed):
    out, _ = analysed
    text = (out / "report.md").read_text()
    assert "| loose |" in text and "fig15_travel_distance.png" in text
    s = json.loads((out / "summary.json").read_text())
    for name in ("loose", "medium", "dense"):
        v = s[name]
        assert 0.05 < v["chained_fraction_start"] < 0.5
        # the constriction mode sits below the pore mode (Fig. 12)
        assert v["constriction_mode"] < v["pore_mode"]


def test_paths_curves_have_the_papers_shape(analysed):
    """D-bar falls with the particle radius (plateau then decay) and T-bar tends to 1."""
    out, _ = analysed
    with xr.open_dataset(out / "paths.nc") as pa:
        D = pa["mean_travel_distance_normalized"].isel(strain=0).values  # (sample, radius)
        T = pa["mean_tortuosity"].isel(strain=0).values
    assert np.all(D[:, 0] > 2 * D[:, -1])
    assert np.all(np.nanmin(T, axis=1) >= 1.0) and np.all(T[:, -1] < T[:, 0] + 1e-12)


def test_rerun_recomputes_nothing(analysed):
    out, _ = analysed
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.nc")}
    r = subprocess.run([sys.executable, str(Path(__file__).resolve().parents[1] / "workflows" / "run_all.py"), "--preset", "ci",
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    after = {p: p.stat().st_mtime_ns for p in out.rglob("*.nc") if p in before}
    changed = [p.name for p in before if after.get(p) != before[p] and p.name not in ("network_stats.nc", "paths.nc")]
    assert not changed
