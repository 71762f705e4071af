"""Shared fixtures. In CI (CI=true) a missing LAMMPS is a failure, not a skip."""
import os

import pytest


def _lammps_ok() -> bool:
    try:
        from mesoscales.dem import _lammps

        _lammps.module()
        return True
    except Exception:
        return False


@pytest.fixture(scope="session")
def lammps_available():
    ok = _lammps_ok()
    if not ok:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("LAMMPS Python module not importable in CI")
        pytest.skip("LAMMPS not installed (pip install lammps)")
    return True


@pytest.fixture(scope="session")
def ci_study(tmp_path_factory, lammps_available):
    """The DEM of the `ci` preset (300 spheres, 3 samples, 20 % strain), run once per session."""
    from mesoscales.config import load
    from mesoscales.dem.study import run_dem

    out = tmp_path_factory.mktemp("ci_study")
    cfg = load("ci")
    run_dem(cfg, out)
    return out, cfg
