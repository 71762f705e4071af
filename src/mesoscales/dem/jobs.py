"""The DEM of a study as jobs on several cores, run from a driver outside MPI (issue 8).

Under ``mpiexec -n N`` every DEM step runs on the N ranks, one after the other. A triaxial test
splits badly over the ranks of a small machine: on 2 cores the paper preset's test runs 1.5x as
fast on 2 ranks as on one core (the time stepping splits, the per-chunk servo, logging and
snapshot work does not), so two tests at once, one core each, get through 1.3x as much. Here:

1. the preparation runs on the N ranks (``mpiexec -n N``; one chain of states, which cannot be
   split), so its states are those of ``mpiexec -n N ... run_all.py``;
2. the triaxial tests run as jobs, all at once on one core each (N // samples ranks each with
   fewer samples than cores; :func:`schedule`): 3 tests on 2 cores share them and end together,
   which beats two on one core each and then the third on both ranks by the third's idle share.
   Where one test is longer than the others' share of the cores (a sample slowed at its peak,
   ``[triaxial_by_sample.<name>]``), it gets a core of its own and the others share the rest
   (:func:`core_groups`, Linux CPU affinity) until the first test ends: the round then takes
   the longest test's time, not that plus its time at a shared core's speed.

Which sample runs on how many ranks follows from the number of samples and N alone, so a
command gives the same results every time. A test on one core is the serial test; on another
rank count it differs from that by round-off, which a granular packing amplifies: another
realization of the same test (benchmarks/README.md). Each job is ``python -m
mesoscales.dem.jobs prepare|triaxial ...`` in a subprocess, which writes its products (and
checkpoints) exactly as :func:`~mesoscales.dem.study.run_dem` does, so finished steps are
skipped and a killed run resumes.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

from ..config import Config, from_dict
from ..io import atomic_write_text
from .engine import DEMError


def schedule(names: list[str], cores: int) -> list[list[tuple[str, int]]]:
    """Rounds of triaxial jobs ``(sample, ranks)`` for ``cores`` cores. With at least as many
    samples as cores, one round: every sample on one core, all at once (more jobs than cores
    share them; the tests of a study take about as long, so they end together, and a core's work
    on one rank is 1.3x that on two); with fewer, each sample on ``cores // samples`` ranks.

    >>> schedule(["loose", "medium", "dense"], 2)
    [[('loose', 1), ('medium', 1), ('dense', 1)]]
    >>> schedule(["dense"], 2)
    [[('dense', 2)]]
    """
    if int(cores) != cores or cores < 1:
        raise ValueError(f"cores = {cores!r} must be an integer >= 1")
    if not names:
        return []
    return [[(n, 1 if len(names) >= cores else cores // len(names)) for n in names]]


def core_groups(seconds: list[float], cores: int) -> list[int]:
    """Which group of cores each one-core job of a round runs on (0, 1, ...; the group of index
    g < G - 1 is one core held by one job alone, the last group the cores left, shared by the
    other jobs), for ``seconds`` the jobs' times alone: the longest job gets a core of its own
    while it takes at least the others' core-seconds over the cores left (with sharing, the
    shortest makespan of jobs that cannot split is max(longest, total / cores): McNaughton
    1959), and so on down. Jobs that all fit one core each, or that are alike, stay one group:
    ``[0] * len(seconds)``.

    >>> core_groups([600.0, 600.0, 600.0], 2)
    [0, 0, 0]
    >>> core_groups([1500.0, 700.0, 600.0], 2)  # 1500 >= 2800 / 2: a core of its own
    [0, 1, 1]
    """
    if int(cores) != cores or cores < 1:
        raise ValueError(f"cores = {cores!r} must be an integer >= 1")
    order = sorted(range(len(seconds)), key=lambda k: -seconds[k])
    alone, left = [], cores
    while left > 1 and len(order) - len(alone) > left:
        rest = order[len(alone):]
        if seconds[rest[0]] < sum(seconds[k] for k in rest) / left:
            break
        alone.append(rest[0])
        left -= 1
    group = [len(alone)] * len(seconds)
    for g, k in enumerate(alone):
        group[k] = g
    return group


def round_seconds(jobs: list[tuple[float, int]], cores: int) -> float:
    """Wall time [s] of a round of jobs started at once, each ``(seconds, ranks)`` (its time on
    those ranks alone), sharing the ``cores`` fairly: while the running jobs hold more ranks
    than cores each runs at cores / ranks held of its own speed, and a job that ends leaves its
    share to the others (3 one-core tests on 2 cores: 1.5x one test; measured 17.2 min against
    11.4 alone, benchmarks/README.md; two of 600 s and one of 800 s: 900 s for the first two,
    then 200 s alone).

    >>> round_seconds([(600.0, 1)] * 3, 2)
    900.0
    >>> round_seconds([(600.0, 1), (800.0, 1), (600.0, 1)], 2)
    1100.0
    """
    return _share(jobs, cores)[0]


def _share(jobs: list[tuple[float, int]], cores: int, groups: list[int] | None = None) -> tuple[float, float]:
    """(wall time, idle core-seconds) of :func:`round_seconds`' round: the idle ones are those
    that ended jobs leave while others run on fewer ranks than cores. With ``groups``
    (:func:`core_groups` of one-core jobs), the jobs of each group share its cores (one for each
    group but the last, which has the rest) until the first job ends, and all the cores after."""
    left = {k: float(t) for k, (t, _) in enumerate(jobs) if t > 0}
    ranks = {k: r for k, (_, r) in enumerate(jobs)}
    pinned = groups is not None and len(set(groups)) > 1
    if pinned:
        n_groups = max(groups) + 1
        width = {g: 1 if g < n_groups - 1 else cores - (n_groups - 1) for g in range(n_groups)}
    clock = idle = 0.0
    while left:
        if pinned:
            held = {g: sum(ranks[k] for k in left if groups[k] == g) for g in range(n_groups)}
            speed = {k: min(1.0, width[groups[k]] / held[groups[k]]) for k in left}
            spare = sum(max(0, width[g] - held[g]) for g in range(n_groups))
        else:
            held = sum(ranks[k] for k in left)
            speed = dict.fromkeys(left, min(1.0, cores / held))
            spare = max(0, cores - held)
        step = min(t / speed[k] for k, t in left.items())
        clock += step
        idle += spare * step
        n = len(left)
        left = {k: t - step * speed[k] for k, t in left.items() if t - step * speed[k] > 1e-9 * max(1.0, t)}
        pinned = pinned and len(left) == n  # a job has ended: the pins are released
    return clock, idle


def triaxial_seconds(cfg: Config, names: list[str], cores: int, *, idle: bool = False,
                     speed: float = 1.0) -> float | tuple[float, float]:
    """Estimated wall time [s] of the triaxial tests of ``names`` run as :func:`schedule` says on
    ``cores`` cores (:func:`~mesoscales.dem.study.estimate_cost` of each sample's config per
    job, at ``speed``, :func:`round_seconds` per round): what ``run_all.py --cores N --dry-run``
    reports. With ``idle``, also the core-seconds the rounds leave idle after their first tests
    end (where :class:`mesoscales.study.EarlyAnalyses` works)."""
    rounds = []
    for rnd in schedule(names, cores):
        jobs = _round_jobs(cfg, rnd, speed=speed)
        rounds.append(_share(jobs, cores, _round_groups(jobs, cores)))
    wall, spare = sum(w for w, _ in rounds), sum(i for _, i in rounds)
    return (wall, spare) if idle else wall


def _round_jobs(cfg: Config, rnd: list[tuple[str, int]], *, speed: float = 1.0) -> list[tuple[float, int]]:
    """``(estimated seconds, ranks)`` of each ``(sample, ranks)`` triaxial job of a round
    (:func:`~mesoscales.dem.study.estimate_cost` of the sample's config on its ranks)."""
    from .study import estimate_cost

    return [(estimate_cost(cfg.for_sample(n), ranks=r, speed=speed)["triaxial_s_per_sample"], r) for n, r in rnd]


def _round_groups(jobs: list[tuple[float, int]], cores: int) -> list[int] | None:
    """:func:`core_groups` of a round of ``(seconds, ranks)`` jobs where it has more than one
    group and this machine can pin processes to cores (Linux; at least ``cores`` CPUs allowed);
    else None: the jobs share every core."""
    if not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < cores or any(r != 1 for _, r in jobs):
        return None
    groups = core_groups([t for t, _ in jobs], cores)
    return groups if len(set(groups)) > 1 else None


def round_cpus(cfg: Config, jobs: list[tuple[str, int]], cores: int) -> dict[str, set[int]] | None:
    """The CPUs of each ``(sample, ranks)`` triaxial job of a round (label ``triaxial_<sample>``)
    as :func:`_round_groups` splits them (the estimated times of the whole tests: a resumed one
    counts as whole), or None where it does not."""
    groups = _round_groups(_round_jobs(cfg, jobs), cores)
    if groups is None:
        return None
    allowed = sorted(os.sched_getaffinity(0))[:cores]
    n_groups = max(groups) + 1
    sets = [{allowed[g]} for g in range(n_groups - 1)] + [set(allowed[n_groups - 1:])]
    return {f"triaxial_{n}": sets[g] for (n, _), g in zip(jobs, groups)}


def pin_words(cpus: dict[str, set[int]], jobs: list[tuple[str, int]]) -> str:
    """What :func:`round_cpus` gives, in words: 'loose on CPU 0, medium on CPU 1, ...'."""
    return ", ".join(f"{n} on CPU {','.join(map(str, sorted(cpus[f'triaxial_{n}'])))}" for n, _ in jobs)


def _pin(pid: int, cpus: set[int]) -> None:
    """Every thread of process ``pid`` to ``cpus`` (a process that has ended is left alone)."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        tids = [pid]
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:  # (ended meanwhile)
            pass


def analyses_left_after_tests(analysis_s: float, idle_s: float, n_samples: int) -> float:
    """Core-seconds of the analyses (``analysis_s`` in all) left when the tests end, the
    :class:`mesoscales.study.EarlyAnalyses` having used the ``idle_s`` core-seconds that the
    rounds of tests left idle (:func:`triaxial_seconds` with ``idle``) on the snapshots of the
    tests that ended first: at most the share of all but the last sample."""
    return analysis_s - min(idle_s, analysis_s * (n_samples - 1) / n_samples) if n_samples else analysis_s


def _command(ranks: int, *args: str) -> list[str]:
    py = [sys.executable, "-m", "mesoscales.dem.jobs", *args]
    if ranks == 1:
        return py
    mpiexec = shutil.which("mpiexec", path=os.path.dirname(sys.executable)) or shutil.which("mpiexec")
    if mpiexec is None:
        raise DEMError(f"{ranks} MPI ranks need mpiexec next to {sys.executable} (pip install mpich) or on PATH")
    return [mpiexec, "-n", str(ranks), *py]


def _run_round(jobs: list[tuple[str, list[str]]], out: Path, progress: Callable[[str], None] | None, *,
               cores: int = 1, ranks: dict[str, int] | None = None,
               on_end: Callable[[list[str], int], None] | None = None,
               cpus: dict[str, set[int]] | None = None) -> None:
    """Start every ``(label, command)`` at once and wait for all; each one's output goes to
    ``out/dem_<label>.log`` (and its lines to ``progress``). Raises DEMError if any failed.
    Whenever a job ends well while others run, ``on_end(labels ended well so far, cores left
    idle)`` is called, each job holding ``ranks[label]`` (default 1) of the ``cores``. With
    ``cpus``, job ``label`` runs on the CPUs ``cpus[label]`` until the first job ends, then on
    all that this process may use."""
    lock = threading.Lock()
    procs, threads = [], []
    for label, cmd in jobs:
        log = open(out / f"dem_{label}.log", "a")
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        if cpus:
            _pin(p.pid, cpus[label])  # (before it has imported anything, so before its threads)

        def relay(p=p, log=log):
            for line in p.stdout:
                log.write(line)
                log.flush()
                if progress:
                    with lock:
                        progress(line.rstrip())
            log.close()

        t = threading.Thread(target=relay, daemon=True)
        t.start()
        procs.append((label, p))
        threads.append(t)
    try:
        if on_end is None and not cpus:
            codes = [(label, p.wait()) for label, p in procs]
        else:
            codes, running = [], dict(procs)
            while running:
                ended = [(label, p.returncode) for label, p in running.items() if p.poll() is not None]
                for label, rc in ended:
                    codes.append((label, rc))
                    del running[label]
                if ended and cpus:  # the pins are released
                    every = os.sched_getaffinity(0)
                    for p in running.values():
                        _pin(p.pid, every)
                    cpus = None
                if ended and running and on_end is not None:
                    held = sum((ranks or {}).get(label, 1) for label in running)
                    on_end([label for label, rc in codes if rc == 0], cores - held)
                time.sleep(0.5)
    except BaseException:  # the driver is stopped: stop the jobs too (their checkpoints stay)
        for _, p in procs:
            p.terminate()
        raise
    for t in threads:
        t.join()
    bad = [f"{label} (exit {rc}; see {out / f'dem_{label}.log'})" for label, rc in codes if rc != 0]
    if bad:
        raise DEMError("DEM job(s) failed: " + ", ".join(bad))


def run_dem_jobs(cfg: Config, out: str | Path, *, cores: int, progress: Callable[[str], None] | None = None,
                 on_test_end: Callable[[list[str], int], None] | None = None) -> list[str]:
    """Preparation and triaxial tests of every sample on ``cores`` cores (the module docstring);
    the same files as :func:`~mesoscales.dem.study.run_dem`. Call it outside ``mpiexec``.
    ``on_test_end(samples whose test has ended, idle cores)`` is called whenever a test ends
    while others still run (e.g. :class:`mesoscales.study.EarlyAnalyses`). Returns the sample
    names."""
    from . import _lammps
    from .study import _config_matches, _triaxial_current, preparation_inputs

    if _lammps.world()[1] > 1:
        raise DEMError("run_dem_jobs starts its own MPI jobs: run it outside mpiexec")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = list(cfg.preparation.names)
    cfg_path = out / "dem_config.json"
    atomic_write_text(cfg_path, cfg.to_json())
    t0 = time.perf_counter()
    prep = out / "preparation.nc"
    if not (prep.exists() and all((out / f"prepared_{n}.txt").exists() for n in names)
            and _config_matches(prep, cfg, inputs=preparation_inputs)):
        if progress:
            progress(f"preparation on {cores} MPI rank(s)")
        _run_round([("prepare", _command(cores, "prepare", str(cfg_path), str(out)))], out, progress)
    for rnd in schedule(names, cores):
        todo = [(n, r) for n, r in rnd if not _triaxial_current(cfg, out, n)]
        if not todo:
            continue
        if progress:
            progress("triaxial " + ", ".join(f"{n} on {r} {'core' if r == 1 else 'MPI ranks'}" for n, r in todo)
                     + f" [{time.perf_counter() - t0:.0f} s]")
        done = [n for n, r in rnd if (n, r) not in todo]  # (products of an earlier run)
        hook = None if on_test_end is None else (
            lambda labels, free: on_test_end(done + [lb[len("triaxial_"):] for lb in labels], free))
        cpus = round_cpus(cfg, todo, cores)
        if cpus and progress:
            progress("pinned until the first test ends: " + pin_words(cpus, todo))
        _run_round([(f"triaxial_{n}", _command(r, "triaxial", str(cfg_path), str(out), n)) for n, r in todo], out, progress,
                   cores=cores, ranks={f"triaxial_{n}": r for n, r in todo}, on_end=hook, cpus=cpus)
    return names


def _main(argv: list[str]) -> int:
    """``prepare CONFIG.json OUT`` or ``triaxial CONFIG.json OUT SAMPLE``: one job of :func:`run_dem_jobs`."""
    from . import _lammps
    from .study import _prepared, _triaxial_job

    if len(argv) < 3 or argv[0] not in ("prepare", "triaxial") or len(argv) != (3 if argv[0] == "prepare" else 4):
        print("usage: python -m mesoscales.dem.jobs prepare CONFIG.json OUT | triaxial CONFIG.json OUT SAMPLE",
              file=sys.stderr)
        return 2
    data = json.loads(Path(argv[1]).read_text())
    cfg = from_dict(data, name=str(data.pop("name", "custom")))
    out = Path(argv[2])
    say = (lambda m: print(m, flush=True)) if _lammps.is_root() else None  # one rank reports
    if argv[0] == "prepare":
        _prepared(cfg, out, progress=say)
        return 0
    name = argv[3]
    if name not in cfg.preparation.names:
        print(f"sample {name!r} is not one of {list(cfg.preparation.names)}", file=sys.stderr)
        return 2
    _triaxial_job(str(out / f"prepared_{name}.txt"), cfg, str(out), name, True)  # (rank 0 reports)
    return 0


if __name__ == "__main__":
    from ._lammps import end_ranks

    sys.exit(end_ranks(_main(sys.argv[1:])))
