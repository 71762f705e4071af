#!/usr/bin/env python
"""DEM throughput on 1 and 2 MPI ranks, on a prepared packing (the servo loop as in a test).

    python benchmarks/dem_mpi.py RESULTS_DIR [SAMPLE]      # e.g. a paper-scale run's directory

Runs this file once serially and once under ``mpiexec -n 2`` (the environment's launcher, from the
``mpich`` wheel) on ``RESULTS_DIR/prepared_<SAMPLE>.txt``, with the `paper` preset's triaxial
engine (density scaling 4): 200 warm-up steps, then 80 chunks of its 25 steps with the wall
servo, then one logged measure and one snapshot contact table. Writes
``results/dem_mpi.json`` with the ratio 2 ranks / 1 rank measured in the same run.
"""
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
CHUNKS = 80


def worker(packing_path: str, out: str) -> None:
    import numpy as np

    from mesoscales.config import load
    from mesoscales.dem.protocol import WallServo, make_engine, measure, servo_chunk
    from mesoscales.io import read_packing_text

    cfg = load("paper")
    tc = cfg.triaxial
    eng = make_engine(read_packing_text(packing_path), cfg, stage="triaxial")
    m = servo_chunk(cfg)
    servo = WallServo((0, 1, 2), np.full(3, tc.confining), gain=tc.servo_gain, max_rate=tc.max_wall_rate,
                      integral_chunks=tc.servo_integral_chunks)
    eng.run(200)
    t0, t_servo = time.perf_counter(), 0.0
    for _ in range(CHUNKS):
        t = time.perf_counter()
        servo.update(eng, m)
        t_servo += time.perf_counter() - t
        eng.run(m)
    loop = time.perf_counter() - t0
    t = time.perf_counter()
    measure(eng, cfg, full=True)
    t_measure = time.perf_counter() - t
    t = time.perf_counter()
    c = eng.contacts(exact=True)
    t_snap = time.perf_counter() - t
    if eng.rank == 0:
        Path(out).write_text(json.dumps({
            "ranks": eng.nprocs, "n_particles": eng.n, "steps": CHUNKS * m, "chunk_steps": m,
            "atom_steps_per_s": eng.n * CHUNKS * m / loop, "servo_s_per_chunk": t_servo / CHUNKS,
            "measure_s": t_measure, "snapshot_contacts_s": t_snap,
            "n_contacts": int(c.n)}))
    eng.close()


def main() -> None:
    results, sample = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "medium")
    packing = str(Path(results) / f"prepared_{sample}.txt")
    mpiexec = shutil.which("mpiexec", path=os.path.dirname(sys.executable))
    if mpiexec is None:
        sys.exit("mpiexec not found next to the Python interpreter: pip install mpich")
    runs = []
    for cmd in ([sys.executable], [mpiexec, "-n", "2", sys.executable]):
        out = HERE / "results" / ".dem_mpi_run.json"
        subprocess.run(cmd + [__file__, "--worker", packing, str(out)], check=True)
        runs.append(json.loads(out.read_text()))
        out.unlink()
    res = {"cores": os.cpu_count(), "packing": packing, "runs": runs,
           "speedup_2_ranks": runs[1]["atom_steps_per_s"] / runs[0]["atom_steps_per_s"]}
    (HERE / "results" / "dem_mpi.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        worker(sys.argv[2], sys.argv[3])
    else:
        main()
