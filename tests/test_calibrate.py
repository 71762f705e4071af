"""The machine-speed calibration of the cost estimate (``run_all.py --dry-run --calibrate``).

What is checked: the estimate scales as 1 / speed and rejects a speed that is no speed; the fixed
workload is the same work every time (two copies at once end in the same state, the dense
contact-carrying state it claims); a measurement that fails or overruns is a clear error; the
reference time is the one benchmarks/machine_speed.py derived from a timed study, on the
workload that still is the one it timed; the CLI wiring. Timing itself is not asserted (a test
cannot know how fast the machine it runs on is).
"""
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_estimate_scales_with_the_speed():
    """Every DEM time of estimate_cost and jobs.triaxial_seconds is the reference one / speed
    (step counts, the time step and the analyses, which the DEM's speed does not measure:
    unchanged); a speed <= 0, NaN or inf is an error naming it."""
    from mesoscales.config import load
    from mesoscales.dem.jobs import triaxial_seconds
    from mesoscales.dem.study import estimate_cost

    cfg = load("paper")
    ref, slow = estimate_cost(cfg, ranks=2), estimate_cost(cfg, ranks=2, speed=0.625)
    for k in ("preparation_s", "triaxial_s_per_sample"):
        assert slow[k] == pytest.approx(ref[k] / 0.625, rel=1e-12)
    for k in ("timestep_s", "triaxial_steps", "n_snapshots", "analysis_s"):
        assert slow[k] == ref[k]
    names = list(cfg.preparation.names)
    t1, i1 = triaxial_seconds(cfg, names, 2, idle=True)
    t2, i2 = triaxial_seconds(cfg, names, 2, idle=True, speed=0.625)
    assert (t2, i2) == pytest.approx((t1 / 0.625, i1 / 0.625), rel=1e-12)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="speed"):
            estimate_cost(cfg, speed=bad)


def test_the_workload_is_fixed_work(lammps_available):
    """Two copies at once (as --calibrate on 2 cores runs them): each ends at the solid fraction
    it was grown to (exact exponential growth between fixed walls: to round-off, 1e-9) with
    contacts carrying it (coordination above 3, as in a prepared packing; a dilute gas has
    ~0), and both in the same state to the last bit: the same seeded work, whatever the
    machine's speed. The speed is the reference time over their mean time."""
    from mesoscales.dem.calibrate import KERNEL_SOLID_FRACTION, REFERENCE_KERNEL_S, machine_speed

    m = machine_speed(cores=2)
    a, b = m["states"]
    assert a["solid_fraction"] == pytest.approx(KERNEL_SOLID_FRACTION, rel=1e-9)
    assert a["coordination"] > 3.0
    assert (a["solid_fraction"], a["coordination"]) == (b["solid_fraction"], b["coordination"])
    assert len(m["kernel_s"]) == 2 and min(m["kernel_s"]) > 0
    assert m["speed"] == pytest.approx(REFERENCE_KERNEL_S / (sum(m["kernel_s"]) / 2), rel=1e-12)


def test_measurement_errors(lammps_available):
    """A bad core count names the parameter; an overrun is a DEMError (the copies are killed,
    not left running)."""
    from mesoscales.dem.calibrate import machine_speed
    from mesoscales.dem.engine import DEMError

    for bad in (0, 1.5, 257):
        with pytest.raises(ValueError, match="cores"):
            machine_speed(cores=bad)
    with pytest.raises(DEMError, match="took more than"):
        machine_speed(cores=1, timeout=0.5)


def test_reference_time_is_the_benchmarks():
    """REFERENCE_KERNEL_S is the last benchmarks/machine_speed.py run's (not a typed-in number),
    that run timed today's workload (the kernel config: a preset change that alters it needs a
    new run; an option added since at its default does not), and with that run's speed the calibrated estimate meets each stage it timed:
    the speed is fitted to the DEM total, so this checks the split (preparation and tests
    within 10 %: the machine's run-to-run spread is ~5 %) and the analyses, which the speed
    does not scale (within 15 %, as the uncalibrated estimate against the timed studies)."""
    from mesoscales.config import from_dict, load
    from mesoscales.dem.calibrate import REFERENCE_KERNEL_S, kernel_config
    from mesoscales.dem.jobs import analyses_left_after_tests, triaxial_seconds
    from mesoscales.dem.study import estimate_cost

    run = json.loads((ROOT / "benchmarks" / "results" / "machine_speed.json").read_text())["runs"][-1]
    assert REFERENCE_KERNEL_S == pytest.approx(run["reference_kernel_s"], rel=1e-3)
    # the recorded workload read back through from_dict, as the study's reuse check does: options
    # added to the package since, at their defaults, leave the workload as it was
    recorded = dict(run["kernel_config"])
    recorded = from_dict(recorded, name=recorded.pop("name", "custom"))
    assert json.loads(json.dumps(kernel_config().to_dict())) == json.loads(json.dumps(recorded.to_dict()))
    cfg, s = load("paper", overrides=run["overrides"]), run["speed"]
    est = estimate_cost(cfg, ranks=2, speed=s)
    tri, idle = triaxial_seconds(cfg, list(cfg.preparation.names), 2, idle=True, speed=s)
    ana = analyses_left_after_tests(est["analysis_s"], idle, 3) / 2
    got = run["measured_s"]
    assert est["preparation_s"] == pytest.approx(got["preparation"], rel=0.1)
    assert tri == pytest.approx(got["triaxial tests (wall time)"], rel=0.1)
    assert ana == pytest.approx(got["analyses"], rel=0.15)


def test_run_all_calibrated_dry_run(tmp_path, lammps_available):
    """--dry-run --calibrate prints the measured speed and scales the total by it; --calibrate
    alone is refused (a run measures its own time)."""
    cmd = [sys.executable, str(ROOT / "workflows" / "run_all.py"), "--preset", "ci", "--out", str(tmp_path / "s")]
    r = subprocess.run([*cmd, "--calibrate"], capture_output=True, text=True)
    assert r.returncode == 2 and "--calibrate goes with --dry-run" in r.stderr
    r = subprocess.run([*cmd, "--dry-run", "--calibrate"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    speed = float(r.stdout.split("runs the DEM at ")[1].split("x")[0])
    assert speed > 0 and f"x {speed:.2f} for this machine's speed" in r.stdout
    assert not (tmp_path / "s").exists()
