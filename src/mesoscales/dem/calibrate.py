"""How fast this machine runs the DEM, against the machine whose rates the cost estimates use.

:func:`~mesoscales.dem.study.estimate_cost` (what ``run_all.py --dry-run`` prints) converts step
counts into seconds with rates measured on this project's reference machine. The same code
takes 28-45 min for the ``paper`` study on the 2-core machines it has met (benchmarks/README.md):
machines, and one machine from one day to the next, differ by more than the estimate's own
error. :func:`machine_speed` times a fixed DEM workload (:func:`run_kernel`: the ``paper``
preset's contact law and size distribution at 2,000 spheres, a seeded cloud grown to a solid
fraction of 0.62 and relaxed, 15,000 steps of ``triaxial``-stage engine) on each of ``cores``
cores at once, as the study's tests share them, and returns the ratio of the reference time to
the measured one; ``run_all.py --dry-run --calibrate`` divides the DEM's estimate by it (not the
analyses': numpy and scipy kept the reference machine's speed where the DEM's fell to 0.70x).

The workload's fixed seed and step counts make it the same work on every machine: only the time
differs. Its reference time is not measured on the reference machine itself (no longer lent) but
derived on a second one from a whole ``paper`` study timed there next to this workload
(:data:`REFERENCE_KERNEL_S`).
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time

from ..config import Config, load
from ._serial_contacts import serial_environment
from .engine import DEMError

KERNEL_N = 2000
KERNEL_GROW_STEPS = 5000
KERNEL_RELAX_STEPS = 10000
KERNEL_SOLID_FRACTION = 0.62
KERNEL_CHUNK = 500  # steps per run: the near-wall groups are re-assigned between runs
# the workload's wall time [s] on one core of the machine of the rates in study.py (each of its
# cores running one, as the paper study's tests do), derived on a 2-core AMD EPYC on 2026-12-23:
# the workload took 11.2-12.7 s there (4 copies, 2 before and 2 after) beside a `paper` study whose
# DEM took 1 / 0.699 of its uncalibrated estimate (benchmarks/results/machine_speed.json)
REFERENCE_KERNEL_S = 8.19


def kernel_config() -> Config:
    """The workload's config: the ``paper`` preset at :data:`KERNEL_N` spheres (its seed)."""
    return load("paper", overrides={"sample.n_particles": KERNEL_N})


def run_kernel() -> dict:
    """The fixed DEM workload on this process's core: :data:`KERNEL_GROW_STEPS` steps of radius
    growth from the seeded cloud to :data:`KERNEL_SOLID_FRACTION`, then
    :data:`KERNEL_RELAX_STEPS` steps at constant radii, with the walls fixed, in runs of
    :data:`KERNEL_CHUNK` steps.

    Returns
    -------
    dict
        ``kernel_s`` (its wall time [s], LAMMPS start-up and the engine's set-up excluded),
        ``solid_fraction`` and ``coordination`` (sphere-sphere contacts per sphere) of the state
        it ends in: a contact-carrying packing, as in a triaxial test.
    """
    from .protocol import initial_cloud, make_engine

    cfg = kernel_config()
    with make_engine(initial_cloud(cfg), cfg, stage="triaxial") as eng:
        volume = math.prod(eng.walls.lengths)
        phi0 = eng.solid_volume() / volume
        t0 = time.perf_counter()
        eng.set_growth_rate(math.log(KERNEL_SOLID_FRACTION / phi0) / 3 / (KERNEL_GROW_STEPS * eng.dt))
        for _ in range(KERNEL_GROW_STEPS // KERNEL_CHUNK):
            eng.run(KERNEL_CHUNK)
        eng.set_growth_rate(0.0)
        for _ in range(KERNEL_RELAX_STEPS // KERNEL_CHUNK):
            eng.run(KERNEL_CHUNK)
        seconds = time.perf_counter() - t0
        c = eng.contacts()
        return {"kernel_s": seconds, "solid_fraction": eng.solid_volume() / volume,
                "coordination": 2 * int((c.j >= 0).sum()) / eng.n}


def machine_speed(*, cores: int = 1, timeout: float = 600.0) -> dict:
    """This machine's DEM speed relative to the reference machine's.

    Parameters
    ----------
    cores : int
        How many copies of the workload run at once, each in a process of its own (the number of
        cores the study's DEM will use: its tests share them so).
    timeout : float
        Seconds before the measurement is abandoned with a :class:`DEMError`.

    Returns
    -------
    dict
        ``kernel_s`` (list of float: each copy's wall time [s]), ``reference_kernel_s`` and
        ``speed`` (reference time / mean measured time: 1 on the reference machine, 0.5 on one
        half as fast) and ``states`` (each copy's :func:`run_kernel` result: the same work
        ends in the same state).
    """
    if int(cores) != cores or not 1 <= cores <= 256:
        raise ValueError(f"cores = {cores!r} must be an integer in [1, 256]")
    cmd = [sys.executable, "-m", "mesoscales.dem.calibrate"]
    env = {**serial_environment(), "OMP_NUM_THREADS": "1"}  # (each a serial LAMMPS, under mpiexec too)
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(int(cores))]
    states = []
    deadline = time.monotonic() + timeout
    try:
        for p in procs:
            out, err = p.communicate(timeout=max(deadline - time.monotonic(), 1.0))
            if p.returncode != 0:
                raise DEMError(f"the speed measurement failed (exit {p.returncode}): {err.strip()[-400:]}")
            states.append(json.loads(out.strip().splitlines()[-1]))
    except subprocess.TimeoutExpired:
        raise DEMError(f"the speed measurement took more than {timeout:g} s") from None
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    times = [float(st["kernel_s"]) for st in states]
    return {"kernel_s": times, "reference_kernel_s": REFERENCE_KERNEL_S, "speed": REFERENCE_KERNEL_S * len(times) / sum(times),
            "states": states}


if __name__ == "__main__":  # one copy of the workload: python -m mesoscales.dem.calibrate
    print(json.dumps(run_kernel()))
