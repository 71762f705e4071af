"""The DEM's inputs are the same bits on every CPU (mesoscales._portable).

numpy computes float64 ``power`` (``x**3``), ``exp``, ``log``... with Intel SVML kernels on AVX-512
hosts and with the C library elsewhere; the two differ by an ulp on some inputs, and a packing
amplifies an ulp into another packing. Two checks that do not need a second machine, and one that
does:

- every numpy ufunc the radii meet on their way into LAMMPS (the cloud, the masses, the time step,
  the radius bins and the void ratios the preparation steers by) is one IEEE 754 rounds exactly
  (it fails on the code before mesoscales._portable, and on ``x**3`` inside ``cube``);
- a short LAMMPS run (cloud, growth, compression) gives the same bits with numpy's run-time
  dispatch switched off (``NPY_DISABLE_CPU_FEATURES``: baseline kernels). On an AVX-512 host the
  two processes run different kernels (SVML against baseline code), so a dispatched ufunc on the
  DEM's inputs shows there; on a host without AVX-512 both already run the C library's, and the
  first check is the one that can fail;
- slow: the ``ci`` preparation gives the sha1s recorded on another machine (run it on a CPU of the
  other vendor or instruction sets).
"""
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from mesoscales._portable import cube, geomspace, sphere_volumes

# ufuncs whose float64 result is the exactly rounded one (or exact) in every numpy kernel
EXACT = {"add", "subtract", "multiply", "divide", "true_divide", "negative", "positive", "absolute", "sqrt",
         "square", "maximum", "minimum", "fmax", "fmin", "less", "less_equal", "greater", "greater_equal",
         "equal", "not_equal", "logical_and", "logical_or", "logical_not", "isnan", "isinf", "isfinite",
         "floor", "ceil", "rint", "trunc", "clip", "sign", "floor_divide", "remainder", "fmod"}


class _Traced(np.ndarray):
    """An array that records the name of every ufunc applied to it (and to what it gives)."""

    seen: set = set()

    def __array_ufunc__(self, ufunc, method, *inputs, out=None, **kw):
        _Traced.seen.add(ufunc.__name__)
        args = [x.view(np.ndarray) if isinstance(x, _Traced) else x for x in inputs]
        if out is not None:
            kw["out"] = tuple(o.view(np.ndarray) if isinstance(o, _Traced) else o for o in out)
        res = getattr(ufunc, method)(*args, **kw)
        if isinstance(res, (np.ndarray, np.floating)) and res.dtype.kind == "f":
            return np.asarray(res).view(_Traced)  # scalars too: 0-d, so that the trace goes on
        return res


def test_cube_and_geomspace():
    """cube is x*x*x (within an ulp of the exact cube); geomspace keeps its end points exactly and
    is within a few ulps of numpy's."""
    x = np.array([1e-4, 3.3e-4, 2.0])
    assert np.array_equal(cube(x), x * x * x)
    assert cube(x) == pytest.approx(x**3, rel=3e-16)
    g = geomspace(2e-4, 2e-3, 9)
    assert g[0] == 2e-4 and g[-1] == 2e-3 and np.all(np.diff(g) > 0)
    assert g == pytest.approx(np.geomspace(2e-4, 2e-3, 9), rel=1e-14)
    assert sphere_volumes(np.array([1.0]))[0] == pytest.approx(4 / 3 * math.pi, rel=1e-15)
    with pytest.raises(ValueError, match="start > 0"):
        geomspace(0.0, 1.0, 3)
    with pytest.raises(ValueError, match="num >= 2"):
        geomspace(1.0, 2.0, 1)


def test_the_radii_reach_lammps_through_exact_operations_only():
    """The preparation's inputs from the radii: cloud positions, masses (with density scaling), the
    time step, radius bins and types, pair coefficients and the void ratios it steers by."""
    from mesoscales.config import MaterialConfig
    from mesoscales.dem.contact import assign_types, bin_edges, pair_coeff_commands, representative_radii
    from mesoscales.dem.engine import Engine
    from mesoscales.generate import cloud, core_void_ratio, radii_uniform, uniformity_coefficient, void_ratio

    r = radii_uniform(500, 1e-4, 1e-3, seed=0).view(_Traced)
    _Traced.seen = set()
    pk = cloud(r * 0.7, seed=1, solid_fraction=0.12)
    ns = SimpleNamespace(density=2650.0, mass_floor=2e-4, scale=1.0, mat=MaterialConfig())
    ns.masses = lambda radii: Engine.masses(ns, radii)
    m = ns.masses(r)
    dt = Engine._timestep(ns, r, 0.3)
    edges = bin_edges(np.asarray(r.min()).view(_Traced), np.asarray(r.max()).view(_Traced), 8)
    types = assign_types(r, edges)
    lines = pair_coeff_commands(representative_radii(edges), young_modulus=3.56e8, stiffness_ratio=0.42,
                                friction=0.7, restitution=0.5, tangential_damping=1.0)
    e = void_ratio(r, pk.box), core_void_ratio(pk.positions.view(_Traced), r, pk.box)
    uniformity_coefficient(r)
    assert _Traced.seen, "the tracer saw nothing: the test no longer follows the radii"
    assert _Traced.seen <= EXACT, f"numpy ufuncs with CPU-dependent kernels on the DEM's inputs: {_Traced.seen - EXACT}"
    assert m.shape == (500,) and dt > 0 and types.min() >= 1 and len(lines) == 36 and all(np.isfinite(e))


_RUN = r"""
import hashlib, json, sys
import numpy as np
try:
    from numpy._core._multiarray_umath import __cpu_features__
except ImportError:  # numpy < 2
    from numpy.core._multiarray_umath import __cpu_features__
from mesoscales.config import MaterialConfig
from mesoscales.dem.engine import Engine
from mesoscales.generate import cloud, radii_uniform

pk = cloud(radii_uniform(300, 2e-4, 2e-3, seed=3), seed=4, solid_fraction=0.3)
with Engine(pk, MaterialConfig(n_types=8, wall_types=2, cundall_damping=0.2), 3000.0, mass_floor=4e-4) as eng:
    eng.set_growth_rate(30.0)
    for _ in range(6):
        d = 0.002 * eng.walls.lengths
        eng.set_walls(eng.walls.lo + d, eng.walls.hi - d)
        eng.run(150)
    h = hashlib.sha1()
    for a in (eng.per_atom("x"), eng.per_atom("v"), eng.per_atom("rmass"), eng.wall_stress()):
        h.update(np.ascontiguousarray(a).tobytes())
print(json.dumps({"digest": h.hexdigest(), "dt": eng.dt,
                  "features": {k: bool(v) for k, v in __cpu_features__.items()}}))
"""


def _dispatched_features() -> list[str]:
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    return [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]


def _run(env_extra: dict[str, str]) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
    env.update(env_extra, OMP_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-c", _RUN], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_a_lammps_run_does_not_depend_on_numpys_cpu_dispatch(lammps_available):
    off = _dispatched_features()
    plain = _run({})
    base = _run({"NPY_DISABLE_CPU_FEATURES": " ".join(off)}) if off else plain
    assert not any(base["features"][f] for f in off), "NPY_DISABLE_CPU_FEATURES did not switch the kernels off"
    assert base["dt"] == plain["dt"]
    assert base["digest"] == plain["digest"], f"the run changed with numpy's kernels for {off} switched off"


RECORDED = Path(__file__).with_name("data") / "ci_preparation_bits.json"


def preparation_bits(out: Path) -> dict[str, str]:
    """sha1 of each prepared state's text file (positions and radii written with 17 digits)."""
    return {p.stem.replace("prepared_", ""): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(out.glob("prepared_*.txt"))}


@pytest.mark.slow
def test_the_ci_preparation_is_the_recorded_one(tmp_path, lammps_available):
    """The check across machines the tests above cannot make alone: the `ci` preset's preparation
    (one process, ~1 min) gives, bit for bit, the states recorded on the machine named in
    tests/data/ci_preparation_bits.json. Run it on a CPU of another vendor or with the other
    instruction sets (AVX-512 or not): a failure there means some input of the DEM still depends
    on the CPU (or that numpy, LAMMPS or the C library changed what they compute)."""
    from mesoscales.config import load
    from mesoscales.dem.study import run_preparation

    rec = json.loads(RECORDED.read_text())
    run_preparation(load("ci"), tmp_path)
    got = preparation_bits(tmp_path)
    assert got == rec["sha1"], (f"the ci preparation differs from the one recorded on {rec['machine']} "
                                f"(this machine: {platform.processor() or platform.machine()})")
