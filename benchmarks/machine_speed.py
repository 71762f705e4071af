#!/usr/bin/env python
"""The speed calibration of ``run_all.py --dry-run --calibrate`` (issue 8): a whole timed study
beside the fixed DEM workload of ``mesoscales.dem.calibrate``, on the same machine, the same hour.

    python benchmarks/machine_speed.py --out DIR [--cores 2] [-- run_all options ...]
        (times the workload on --cores cores at once, runs run_all.py --preset paper --cores N
        --out DIR [options], times the workload again)
    python benchmarks/machine_speed.py --study DIR --kernel-s 11.4,11.2,... [--cores 2]
        (a study timed by hand: its run_all.log and the workload times measured around it)
    python benchmarks/machine_speed.py --check --out DIR [--preset P] [-- run_all options ...]
        (a test of the calibration: the calibrated estimate of each stage left to run, made
        before the run, against the run's measured times; appended to "checks")

For the study it reads each stage's wall time (``paper_speed.stage_times``) and sets beside it
the uncalibrated estimate of ``run_all.py --cores N --dry-run`` (the reference machine's rates:
``estimate_cost``, ``jobs.triaxial_seconds``, the analyses less those the idle cores do). The
machine's speed is the estimated DEM time (preparation + tests) over the measured one; times
the workload's measured mean time it gives the workload's time on the reference machine, the
``REFERENCE_KERNEL_S`` of ``mesoscales.dem.calibrate``. Each call appends a run to
benchmarks/results/machine_speed.json (with the machine's CPU model and core count).
"""
import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from _servo_loop import cpu_model
from paper_speed import stage_times

here = Path(__file__).parent


def estimate(preset: str, cores: int, overrides: dict, *, speed: float = 1.0) -> dict:
    """The --dry-run estimate [s] of `run_all.py --preset P --cores N` per stage at ``speed``
    (1: uncalibrated)."""
    from mesoscales.config import load
    from mesoscales.dem.jobs import analyses_left_after_tests, triaxial_seconds
    from mesoscales.dem.study import estimate_cost

    cfg = load(preset, overrides=overrides)
    est = estimate_cost(cfg, ranks=cores, speed=speed)
    tri, idle = triaxial_seconds(cfg, list(cfg.preparation.names), cores, idle=True, speed=speed)
    ana = analyses_left_after_tests(est["analysis_s"], idle, len(cfg.preparation.names)) / cores
    return {"preparation": est["preparation_s"], "triaxial tests (wall time)": tri, "analyses": ana}


def measured_stages(d: Path) -> dict:
    st = stage_times(d)
    if "total" not in st:
        sys.exit(f"{d}/run_all.log has no complete run")
    return {"preparation": sum(v for k, v in st.items() if k.startswith("preparation ")),
            "triaxial tests (wall time)": st["triaxial tests (wall time)"], "analyses": st["analyses"]}


def run_study(a, d: Path, extra: list[str]) -> None:
    cmd = [sys.executable, str(here.parent / "workflows" / "run_all.py"), "--preset", a.preset,
           "--cores", str(a.cores), "--out", str(d), *extra]
    t = time.perf_counter()
    subprocess.run(cmd, check=True)
    print(f"study: {time.perf_counter() - t:.0f} s", flush=True)


def append(key: str, row: dict) -> None:
    """Add ``row`` to the list ``key`` of benchmarks/results/machine_speed.json (written whole)."""
    from mesoscales.io import atomic_write_text

    f = here / "results" / "machine_speed.json"
    res = json.loads(f.read_text()) if f.exists() else {}
    res.setdefault(key, []).append(row)
    atomic_write_text(f, json.dumps(res, indent=1) + "\n")
    print(json.dumps(row, indent=1))


def check(a, extra: list[str], overrides: dict) -> None:
    """The calibrated estimate made before a run against the run's times (stages it ran)."""
    from mesoscales.dem.calibrate import REFERENCE_KERNEL_S, machine_speed
    from mesoscales.dem.study import dem_done
    from mesoscales.config import load

    d = Path(a.out)
    before = machine_speed(cores=a.cores)
    prep_done = dem_done(load(a.preset, overrides=overrides), d)[0] if d.exists() else False
    pred = estimate(a.preset, a.cores, overrides, speed=before["speed"])
    if prep_done:
        pred["preparation"] = 0.0
    run_study(a, d, extra)
    after = machine_speed(cores=a.cores)
    got = measured_stages(d)
    row = {"label": a.label or f"{a.preset} --cores {a.cores}", "date": time.strftime("%Y-%m-%d"), "cpu": cpu_model(),
           "cores": os.cpu_count(), "study": str(d), "reference_kernel_s": REFERENCE_KERNEL_S,
           "kernel_s_before": before["kernel_s"], "kernel_s_after": after["kernel_s"], "speed_before": before["speed"],
           "preparation_reused": bool(prep_done), "predicted_s": pred, "measured_s": got,
           "uncalibrated_s": estimate(a.preset, a.cores, overrides), "overrides": overrides}
    if prep_done:
        row["uncalibrated_s"]["preparation"] = 0.0
    append("checks", row)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", help="results directory of the study to run")
    ap.add_argument("--study", help="an already timed run_all directory (with --kernel-s)")
    ap.add_argument("--kernel-s", help="comma-separated workload times [s] measured around --study")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--label", default="")
    ap.add_argument("--check", action="store_true", help="test the calibration on a study to run (--out)")
    ap.add_argument("rest", nargs=argparse.REMAINDER, help="-- then more run_all.py options (e.g. --set k=v)")
    a = ap.parse_args()
    from mesoscales.config import parse_override
    from mesoscales.dem.calibrate import kernel_config, machine_speed

    extra = [x for x in a.rest if x != "--"]
    sets = [extra[k + 1] for k, x in enumerate(extra) if x == "--set"]
    overrides = dict(parse_override(s) for s in sets)
    if a.check:
        if not a.out:
            ap.error("--check needs --out")
        return check(a, extra, overrides)
    if a.study:
        if not a.kernel_s:
            ap.error("--study needs --kernel-s")
        d, kernel = Path(a.study), [float(x) for x in a.kernel_s.split(",")]
    else:
        if not a.out:
            ap.error("give --out (a study to run) or --study")
        d = Path(a.out)
        kernel = machine_speed(cores=a.cores)["kernel_s"]
        run_study(a, d, extra)
        kernel += machine_speed(cores=a.cores)["kernel_s"]
    measured = measured_stages(d)
    est = estimate(a.preset, a.cores, overrides)
    dem = [k for k in ("preparation", "triaxial tests (wall time)") if measured[k] > 0]  # (a reused preparation: 0)
    speed = sum(est[k] for k in dem) / sum(measured[k] for k in dem)
    k_mean = sum(kernel) / len(kernel)
    run = {"label": a.label or f"{a.preset} --cores {a.cores}", "date": time.strftime("%Y-%m-%d"),
           "cpu": cpu_model(), "cores": os.cpu_count(), "study": str(d), "kernel_s": kernel,
           "measured_s": measured, "estimate_at_reference_s": est,
           "speed_by_stage": {k: est[k] / measured[k] if measured[k] > 0 else None for k in measured},
           "speed": speed, "reference_kernel_s": speed * k_mean, "overrides": overrides,
           "kernel_config": kernel_config().to_dict()}
    append("runs", run)


if __name__ == "__main__":
    main()
