"""Shared fixtures. In CI (CI=true) a missing LAMMPS is a failure, not a skip."""
import os

import numpy as np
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


@pytest.fixture(scope="session")
def periodic_study(tmp_path_factory, lammps_available):
    """The DEM of ``ci_periodic`` (300 spheres, 3 samples) to 4 % strain, run once per session."""
    from mesoscales.config import load
    from mesoscales.dem.study import run_dem

    out = tmp_path_factory.mktemp("periodic_study")
    cfg = load("ci_periodic", overrides={"triaxial.strain": 0.04})
    run_dem(cfg, out)
    return out, cfg


@pytest.fixture
def engine_factory(lammps_available):
    """make(positions, radii, box=..., periodic=False, **material): a walled or periodic engine on a
    tiny system (no Cundall damping, 4 radius bins, 1 wall group unless given), closed afterwards."""
    import numpy as np

    from mesoscales.config import MaterialConfig
    from mesoscales.dem.engine import Engine, PeriodicEngine
    from mesoscales.io import Packing

    made = []

    def make(pos, radii, box=None, *, periodic=False, **mat):
        box = np.array([[-5e-3, 5e-3]] * 3) if box is None else box
        mat.setdefault("cundall_damping", 0.0)
        mat.setdefault("n_types", 4)
        mat.setdefault("wall_types", 1)
        cls = PeriodicEngine if periodic else Engine
        eng = cls(Packing(np.asarray(pos, float), np.asarray(radii, float), box), MaterialConfig(**mat), 3000.0)
        made.append(eng)
        return eng

    yield make
    for e in made:
        e.close()


class Killed(Exception):
    """Raised by a progress callback to interrupt a triaxial test."""


def check_resume(pk, cfg, tmp_path, caplog, variables=("position", "velocity", "contact_normal_force",
                                                       "contact_tangential_force")):
    """A triaxial of ``pk`` killed after its first checkpoint (1 %) resumes and ends identical to an
    uninterrupted run with checkpoints: records, step count and snapshot ``variables``."""
    import logging

    import numpy as np

    from mesoscales.dem.protocol import triaxial

    (tmp_path / "a").mkdir()
    ref = triaxial(pk, cfg, restart_dir=str(tmp_path / "a"))

    def kill(eps):
        if eps > 0.01:
            raise Killed

    rdir = tmp_path / "b"
    rdir.mkdir()
    with pytest.raises(Killed):
        triaxial(pk, cfg, restart_dir=str(rdir), progress=kill)
    assert (rdir / "checkpoint.json").exists()
    with caplog.at_level(logging.INFO, logger="mesoscales.dem"):
        res = triaxial(pk, cfg, restart_dir=str(rdir))
    assert any("resuming" in r.getMessage() for r in caplog.records)
    assert res.steps == ref.steps
    for k in ref.records:
        assert np.array_equal(ref.records[k], res.records[k]), k
    assert len(res.snapshots) == len(ref.snapshots)
    for sa, sb in zip(ref.snapshots, res.snapshots):
        for v in variables:
            assert np.array_equal(sa[v].values, sb[v].values), v
    return ref, res


def touching_lattice(kind: str, m: int, a: float = 1e-3):
    """Equal spheres of radius ``a`` [m] on a simple cubic (``"sc"``, m^3 spheres) or
    face-centred cubic (``"fcc"``, 4 m^3) lattice, touching their nearest neighbours, in a box
    whose walls touch the outer layers. Returns positions (n, 3), radii (n,), box (3, 2)."""
    if kind == "sc":
        cell, base = 2 * a, np.zeros((1, 3))
    elif kind == "fcc":
        cell, base = 2 * np.sqrt(2) * a, np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    else:
        raise ValueError(kind)
    ijk = np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 1, 3)
    pos = ((ijk + base) * cell).reshape(-1, 3) + a
    hi = pos.max(0) + a
    return pos, np.full(len(pos), a), np.stack([np.zeros(3), hi], 1)
