"""What the one-core DEM benchmarks on a prepared packing share: reading ``RESULTS_DIR [SAMPLE]``
and timing chunks of the `paper` preset's triaxial servo loop."""
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np


def cpu_model() -> str:
    """The CPU's model name (Linux), or the architecture: these timings depend on the machine."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.machine()


def prepared_from_argv():
    """(packing path, config, packing) from ``sys.argv``: RESULTS_DIR [SAMPLE] (default medium)."""
    from mesoscales.config import load
    from mesoscales.io import read_packing_text

    results, sample = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "medium")
    path = f"{results}/prepared_{sample}.txt"
    return path, load("paper"), read_packing_text(Path(path))


def wall_servo(cfg):
    """The preset's stress servo on all three axes, at the confining stress."""
    from mesoscales.dem.protocol import WallServo

    tc = cfg.triaxial
    return WallServo((0, 1, 2), np.full(3, tc.confining), gain=tc.servo_gain, max_rate=tc.max_wall_rate,
                     integral_chunks=tc.servo_integral_chunks)


def timed_chunks(eng, chunks: int, steps: int, before: Callable[[int], None]) -> float:
    """Atom-steps/s of ``chunks`` runs of ``steps`` steps, ``before(k)`` called ahead of the k-th."""
    t = time.perf_counter()
    for k in range(chunks):
        before(k)
        eng.run(steps)
    return eng.n * chunks * steps / (time.perf_counter() - t)


def sheared_engine(pk, cfg, warmup: int):
    """An engine on the packing ``pk`` consolidated and sheared for ``warmup`` chunks of the
    preset's triaxial servo loop: ``(engine, chunk steps, servo, axial wall speed [m/s])``. The
    caller closes the engine (here on an error)."""
    from mesoscales.dem.protocol import _advance_axial, _servo, consolidate, make_engine, servo_chunk

    eng = make_engine(pk, cfg, stage="triaxial")
    try:
        consolidate(eng, cfg)
        M = servo_chunk(cfg)
        servo = _servo(cfg, (0, 1))
        vz = cfg.triaxial.strain_rate * eng.walls.lengths[2] / 2
        for _ in range(warmup):
            _advance_axial(eng, servo, M, vz)
            eng.run(M)
    except BaseException:
        eng.close()
        raise
    return eng, M, servo, vz
