#!/usr/bin/env python
"""DEM throughput on 1 and 2 MPI ranks, on a prepared packing (the servo loop as in a test).

    python benchmarks/dem_mpi.py RESULTS_DIR [SAMPLE]      # e.g. a paper-scale run's directory

Runs this file once serially and once under ``mpiexec -n 2`` (the environment's launcher, from the
``mpich`` wheel) on ``RESULTS_DIR/prepared_<SAMPLE>.txt``, with the `paper` preset's triaxial
engine (density scaling 4): 200 warm-up steps, then 80 chunks of its 25 steps with the wall
servo, then one logged measure and one snapshot contact table. Writes
``results/dem_mpi.json`` with the ratio 2 ranks / 1 rank measured in the same run.

Then, on 2 ranks, the preparation's loop (growth servo, 25-step chunks, a full convergence
measure every 10 chunks, as ``protocol._relax_growth``) on the same packing, 400 chunks, with the
contact rows of the measures gathered in binary (ours) and through ``write_dump`` and ``loadtxt``
(the baseline, as before 2026-12-17), alternately, twice each.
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


def prep_worker(packing_path: str, out: str) -> None:
    from mesoscales.config import load
    from mesoscales.dem.engine import Engine
    from mesoscales.dem.protocol import growth_servo, make_engine, measure, servo_chunk
    from mesoscales.io import read_packing_text

    cfg = load("paper")
    pk = read_packing_text(packing_path)
    m = servo_chunk(cfg, "preparation")
    ours = Engine._gathered_pair_rows
    times: dict[str, list[float]] = {"binary rows (ours)": [], "write_dump + loadtxt": []}
    measures: dict[str, list[float]] = {k: [] for k in times}  # seconds per full measure
    rank = 0
    for label in [*times, *times]:
        Engine._gathered_pair_rows = ours if label.startswith("binary") else Engine._dumped_pair_contacts
        eng = make_engine(pk, cfg, stage="preparation", friction=0.3)
        rank = eng.rank
        eng.run(50)
        t0, t_full = time.perf_counter(), 0.0
        for k in range(400):
            t = time.perf_counter()
            mm = measure(eng, cfg, full=(k % 10 == 0))
            if k % 10 == 0:
                t_full += time.perf_counter() - t
            growth_servo(eng, mm.pressure, cfg.preparation.growth_pressure, cfg.material.young_modulus, m)
            eng.run(m)
        times[label].append(time.perf_counter() - t0)
        measures[label].append(t_full / 40)
        eng.close()
    Engine._gathered_pair_rows = ours
    if rank == 0:
        Path(out).write_text(json.dumps({"chunks": 400, "chunk_steps": m, "measure_every": 10, "times_s": times,
                                    "full_measure_s": measures}))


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
    out = HERE / "results" / ".dem_mpi_prep.json"
    subprocess.run([mpiexec, "-n", "2", sys.executable, __file__, "--prep-worker", packing, str(out)], check=True)
    prep = json.loads(out.read_text())
    out.unlink()
    t = {k: sum(v) / len(v) for k, v in prep["times_s"].items()}
    prep["speedup"] = t["write_dump + loadtxt"] / t["binary rows (ours)"]
    fm = {k: sum(v) / len(v) for k, v in prep["full_measure_s"].items()}
    prep["measure_share_baseline"] = 40 * fm["write_dump + loadtxt"] / t["write_dump + loadtxt"]
    prep["measure_share_ours"] = 40 * fm["binary rows (ours)"] / t["binary rows (ours)"]
    res = {"cores": os.cpu_count(), "packing": packing, "runs": runs,
           "speedup_2_ranks": runs[1]["atom_steps_per_s"] / runs[0]["atom_steps_per_s"], "preparation_loop": prep}
    (HERE / "results" / "dem_mpi.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        worker(sys.argv[2], sys.argv[3])
    elif len(sys.argv) > 1 and sys.argv[1] == "--prep-worker":
        prep_worker(sys.argv[2], sys.argv[3])
    else:
        main()
