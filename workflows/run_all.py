#!/usr/bin/env python
"""The whole study in one command: DEM (preparation + triaxial tests), every analysis at every
snapshot, every figure and the report. Steps whose outputs exist (with the same config) are
skipped, so a killed run started again carries on and ends with the same files.

    python workflows/run_all.py [--preset paper|quick|ci] [--out DIR] [--samples loose,dense]
                                [--seed S] [--realizations K] [--jobs N] [--set section.key=value ...]
                                [--dry-run [--calibrate]]

With ``--realizations K`` the study is run K times with seeds S, S+1, ... in
``DIR/realization_<k>/``; ``mesoscales.open_study(DIR)`` stacks them along ``realization`` and the
report shows means +- one standard deviation. ``--jobs N`` runs the samples' triaxial tests and
the per-snapshot analyses in N processes. Under ``mpiexec -n N python workflows/run_all.py`` the DEM
runs LAMMPS on the N ranks (every rank runs it; rank 0 writes the files); then the ranks share the
per-snapshot networks, flows and paths, and rank 0 does the rest of the analyses. ``--cores N``
(without mpiexec) is the fastest on a small machine: the preparation on N MPI ranks, then the
triaxial tests all at once on one core each, then the analyses in N processes
(``mesoscales.dem.jobs``; the tests run on one core differ from those of ``mpiexec -n N`` by
round-off: other realizations of the same tests); a core that the tests still running leave
idle analyses the snapshots of those that have ended (``mesoscales.study.EarlyAnalyses``).

One run at a time in a directory (a lock, ``DIR/.run_all.lock``). Exit status: 0 done; 2 a bad
argument or a refused directory; 3 the DEM failed; 4 the disk is full; 143 stopped by SIGTERM
(after 4 or 143 the same command resumes).
"""
from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from pathlib import Path


def _fmt(s: float) -> str:
    return f"{s / 60:.1f} min" if s < 5400 else f"{s / 3600:.1f} h"


DASK_TIMEOUT_S = 10  # seconds to reach the --dask scheduler (distributed's default is 30)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="paper", help="preset in inputs/ or a TOML file (default: paper)")
    ap.add_argument("--out", help="results directory (default: results/<preset>)")
    ap.add_argument("--samples", help="comma-separated subset of the preset's sample names (e.g. loose,dense)")
    ap.add_argument("--seed", type=int, help="seed of the particle sizes and positions (default: the preset's)")
    ap.add_argument("--realizations", type=int, default=1, help="independently seeded repeats of the study (default 1)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes for the DEM samples and the analyses (default 1)")
    ap.add_argument("--cores", type=int, default=1, help="cores for the DEM jobs and the analyses, without mpiexec: the "
                    "preparation on that many MPI ranks, then the triaxial tests all at once on one core each "
                    "(default 1: everything in this process)")
    ap.add_argument("--dask", metavar="SCHEDULER", help="address of a dask scheduler: the per-snapshot analyses run on "
                    "its workers (which must see --out); needs pip install 'mesoscales[dask]'")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value")
    ap.add_argument("--skip-dem", action="store_true", help="analyse an existing results directory only")
    ap.add_argument("--dry-run", action="store_true", help="print the plan and its estimated cost, run nothing")
    ap.add_argument("--calibrate", action="store_true", help="with --dry-run: time a fixed DEM workload on this machine's "
                    "cores first (about 15 s) and scale the DEM's estimate by its speed against the reference machine's")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)

    from mesoscales.config import ConfigError, load, parse_override
    from mesoscales.dem._lammps import world
    from mesoscales.dem.engine import DEMError
    from mesoscales.dem.study import estimate_cost

    def fail(msg: str) -> int:
        print(f"run_all: error: {msg}", file=sys.stderr)
        return 2

    if args.realizations < 1 or args.realizations > 1000:
        return fail(f"--realizations {args.realizations} must be in [1, 1000]")
    if args.jobs < 1 or args.jobs > 256:
        return fail(f"--jobs {args.jobs} must be in [1, 256]")
    if args.cores < 1 or args.cores > 256:
        return fail(f"--cores {args.cores} must be in [1, 256]")
    if args.calibrate and not args.dry_run:
        return fail("--calibrate goes with --dry-run (it scales the estimate; a run measures its own time)")
    if args.cores > 1 and args.jobs > 1:
        return fail(f"--cores {args.cores} and --jobs {args.jobs}: give one of them (--cores also sets the analyses' processes)")
    try:
        overrides = dict(parse_override(s) for s in args.set)
        base = load(args.preset, overrides=overrides)
        if args.samples:
            want = [s.strip() for s in args.samples.split(",") if s.strip()]
            names = list(base.preparation.names)
            bad = [s for s in want if s not in names]
            if bad or not want:
                return fail(f"--samples {args.samples!r}: unknown sample(s) {bad}; the preset has {', '.join(names)}")
            keep = [k for k, n in enumerate(names) if n in want]
            overrides["preparation.names"] = [names[k] for k in keep]
            overrides["preparation.void_ratios"] = [base.preparation.void_ratios[k] for k in keep]
            # the other samples' own triaxial keys go with them (base has the --set ones merged in)
            overrides = {k: v for k, v in overrides.items() if not k.startswith("triaxial_by_sample.")}
            overrides["triaxial_by_sample"] = {n: dict(items) for n, items in base.triaxial_by_sample if n in want}
        seed0 = base.sample.seed if args.seed is None else args.seed
        if not 0 <= seed0 < 2**31 - args.realizations:
            return fail(f"--seed {seed0} must be in [0, 2**31 - realizations)")
        cfgs = [load(args.preset, overrides={**overrides, "sample.seed": seed0 + k}) for k in range(args.realizations)]
    except ConfigError as exc:
        return fail(str(exc))
    out = Path(args.out or f"results/{base.name}")
    dirs = [out] if args.realizations == 1 else [out / f"realization_{k}" for k in range(args.realizations)]
    if out.exists() and not out.is_dir():
        return fail(f"--out {out} exists and is not a directory")
    if args.skip_dem:  # the analyses read the snapshots: say so before anything starts
        bare = [str(d) for d in dirs if not list(d.glob("snapshots_*.nc"))]
        if bare:
            return fail(f"--skip-dem: no snapshots (snapshots_<sample>.nc) in {', '.join(bare)}; "
                        "run the DEM there first (without --skip-dem)")

    rank, n_ranks = world()
    if args.dry_run:
        if rank > 0:
            return 0
        from mesoscales.dem.study import dem_done
        from mesoscales.study import analyses_left

        speed = 1.0
        if args.calibrate:
            from mesoscales.dem.calibrate import machine_speed

            try:
                cal = machine_speed(cores=max(n_ranks, args.cores, args.jobs))
            except DEMError as exc:
                return fail(str(exc))
            speed = cal["speed"]
            print(f"this machine runs the DEM at {speed:.2f}x the reference machine's speed (a fixed workload: "
                  f"{' / '.join(f'{t:.1f}' for t in cal['kernel_s'])} s against {cal['reference_kernel_s']:.1f} s "
                  f"on each of {len(cal['kernel_s'])} core(s))")
        c = estimate_cost(cfgs[0], ranks=max(n_ranks, args.cores), speed=speed)
        n = len(cfgs[0].preparation.names)
        print(f"preset {base.name}: {cfgs[0].sample.n_particles} particles, samples {', '.join(cfgs[0].preparation.names)}, "
              f"{args.realizations} realization(s), seeds {seed0}..{seed0 + args.realizations - 1}, jobs {args.jobs}")
        if cfgs[0].triaxial_by_sample:  # samples with triaxial keys of their own
            per = [(s, estimate_cost(cfgs[0].for_sample(s), speed=speed)) for s in cfgs[0].preparation.names]
            steps = "; ".join(f"{s}: time step {cs['timestep_s']:.3g} s, {cs['triaxial_steps']:.3g} steps" for s, cs in per)
            print(f"triaxial {steps}; {c['n_snapshots']} snapshots per realization")
        else:
            print(f"time step {c['timestep_s']:.3g} s; {c['triaxial_steps']:.3g} steps per triaxial; "
                  f"{c['n_snapshots']} snapshots per realization")
        from mesoscales.io import ResultsLock

        busy = ResultsLock.holder(out)
        if busy:
            print(f"{out} is in use by another run now ({busy}): a run there is refused until it ends")
        total = 0.0
        for d, cfg in zip(dirs, cfgs):
            if args.skip_dem:  # the analyses of the snapshots there, whatever their config (a run checks none)
                prep, done = True, [s for s in cfg.preparation.names if (d / f"snapshots_{s}.nc").exists()]
            else:
                try:
                    prep, done = dem_done(cfg, d)
                except DEMError as exc:
                    return fail(str(exc))
            # a DEM still to run makes new snapshots, and every analysis of them
            ana_left = analyses_left(d) if done and (len(done) == n or args.skip_dem) else None
            t_idle = 0.0
            if args.skip_dem:
                t_tri = 0.0
            elif args.cores > 1:  # rounds of jobs (mesoscales.dem.jobs.schedule) sharing the cores
                from mesoscales.dem.jobs import pin_words, round_cpus, schedule, triaxial_seconds

                todo = [s for s in cfg.preparation.names if s not in done]
                t_tri, t_idle = triaxial_seconds(cfg, todo, args.cores, idle=True, speed=speed)
                for rnd in schedule(todo, args.cores):
                    pins = round_cpus(cfg, rnd, args.cores)
                    if pins:  # a test longer than the others' share of the cores
                        print("  the tests pinned until the first ends: " + pin_words(pins, rnd))
            else:
                t_tri = sum(estimate_cost(cfg.for_sample(s), ranks=max(n_ranks, args.cores), speed=speed)["triaxial_s_per_sample"]
                            for s in cfg.preparation.names if s not in done) / min(args.jobs, n)
            t_dem = (0 if prep else c["preparation_s"]) + t_tri
            share = 1.0 if ana_left is None else ana_left["snapshots"] / max(ana_left["of_snapshots"], 1)
            t_ana = c["analysis_s"] * share
            if args.cores > 1 and not args.skip_dem:  # the idle cores of the tests analyse the ended ones
                from mesoscales.dem.jobs import analyses_left_after_tests

                t_ana = analyses_left_after_tests(t_ana, t_idle, n)
            t_ana /= max(args.jobs, args.cores)
            total += t_dem + t_ana
            print(f"  {d}: preparation {'done' if prep else 'to run'}; triaxial done for {done or 'none'}; "
                  f"analyses {_analyses_words(ana_left)} -> about {_fmt(t_dem)} DEM + {_fmt(t_ana)} analyses")
        print(f"estimated total: {_fmt(total)} (rates measured on a 2-core machine"
              + (f", x {speed:.2f} for this machine's speed" if args.calibrate else "") + ", one core per job"
              + (f", the DEM on {n_ranks} MPI ranks" if n_ranks > 1 else "")
              + (f", the preparation on {args.cores} MPI ranks" if args.cores > 1 else "") + "; "
              "the preparation's step count is a typical measured one)")
        return 0

    if n_ranks > 1 and (args.jobs > 1 or args.cores > 1):
        return fail(f"--jobs {args.jobs} / --cores {args.cores}: under mpiexec the DEM runs on the {n_ranks} MPI ranks; "
                    "leave them at 1 (or run --cores without mpiexec)")
    try:  # every rank alike (under mpiexec none is left waiting for one that failed); the only place they are made
        for d in dirs:
            d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return fail(f"--out {out}: cannot create the results directory ({exc.strerror or exc})")
    if not all(os.access(d, os.W_OK | os.X_OK) for d in dirs):
        return fail(f"--out {out}: the results directory is not writable by this user")
    lock = client = None
    if rank == 0:  # one run at a time in a results directory (the other ranks wait at the barrier below)
        from mesoscales.io import ResultsBusy, ResultsLock, remove_stale_temporaries

        def refuse(msg: str) -> int:  # under mpiexec the other ranks wait at the barrier: end them too
            code = fail(msg)
            if n_ranks > 1:
                from mesoscales.dem._lammps import abort_ranks

                abort_ranks(code)
            return code

        try:
            lock = ResultsLock.acquire(out)
        except ResultsBusy as exc:
            return refuse(str(exc))
        if lock is None:
            print(f"run_all: {out} is on a file system without locks: nothing stops a second run there meanwhile, "
                  "and files that a killed run left half-written are kept")
        else:  # half-written files of a killed run
            gone = remove_stale_temporaries(out)
            if gone:
                print(f"run_all: removed {len(gone)} half-written temporary file(s) that a killed run left in {out}")
    # SIGTERM (kill, a job scheduler's time limit) unwinds the run as Ctrl-C does, so that the DEM
    # jobs and the analysis processes it started end with it instead of running on, orphaned
    # (serial runs; under mpiexec the launcher ends the ranks)
    old_term = signal.signal(signal.SIGTERM, _terminated) if n_ranks == 1 else None
    try:
        if rank == 0 and args.dask:  # the cluster is reached before anything runs
            try:
                from distributed import Client
            except ImportError:
                return refuse("--dask needs dask's distributed package: pip install -e '.[dask]'")
            try:  # not the process's default client: one that failed to connect would stay it (until the
                # garbage collector found it), and xarray would then lock every netCDF write on it
                client = Client(args.dask, timeout=DASK_TIMEOUT_S, set_as_default=False)
            except (OSError, TimeoutError, ValueError) as exc:
                return refuse(f"--dask {args.dask}: no dask scheduler answers there ({str(exc).splitlines()[0]})")
        return _run_ranks(args, out, dirs, cfgs, argv, rank, n_ranks, client)
    finally:
        if client is not None:
            client.close()
        if lock is not None:
            lock.release()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def _terminated(signum, frame):
    raise SystemExit(128 + signum)


def _run_ranks(args, out, dirs, cfgs, argv, rank, n_ranks, client) -> int:
    from mesoscales.dem._lammps import barrier
    from mesoscales.dem.engine import DEMError
    from mesoscales.dem.study import run_dem

    barrier()
    if rank > 0:  # under mpiexec: every rank runs the DEM (LAMMPS splits the atoms) and its share of
        code = 0  # the per-snapshot analyses; rank 0 does the rest
        from mesoscales.study import analyse_share

        try:
            for d, cfg in zip(dirs, cfgs):
                if not args.skip_dem:
                    run_dem(cfg, d)
                barrier()  # rank 0 has written the snapshots
                analyse_share(d, rank=rank, n_ranks=n_ranks)
                barrier()
        except DEMError:
            code = 3
        barrier()  # a rank that exits ends the others: wait for rank 0's analyses
        return code
    code = _main_root(args, out, dirs, cfgs, argv, n_ranks, client)  # an exception ends every rank (mpiexec)
    barrier()
    return code


def _analyses_words(left: dict[str, int] | None) -> str:
    if left is None:
        return "to run"
    if not any(left[k] for k in ("chains", "autocorr", "snapshots")):
        return "done"
    parts = [k for k in ("chains", "autocorr") if left[k]]
    if left["snapshots"]:
        parts.append(f"networks of {left['snapshots']}/{left['of_snapshots']} snapshots")
    return "to run: " + ", ".join(parts)


def _main_root(args, out, dirs, cfgs, argv, n_ranks, client) -> int:
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(asctime)s %(name)s %(message)s")
    logfile = open(out / "run_all.log", "a")
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        line = f"[{time.perf_counter() - t0:7.1f} s] {msg}"
        print(line, flush=True)
        logfile.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {line}\n")
        logfile.flush()

    progress(f"run_all {' '.join(argv if argv is not None else sys.argv[1:])}"
             + (f" (DEM on {n_ranks} MPI ranks)" if n_ranks > 1 else ""))
    return _run_study(args, out, dirs, cfgs, progress, logfile, client, n_ranks)


def _run_study(args, out, dirs, cfgs, progress, logfile, client, n_ranks) -> int:
    from mesoscales.dem._lammps import barrier
    from mesoscales.dem.engine import DEMError
    from mesoscales.dem.jobs import run_dem_jobs
    from mesoscales.dem.study import run_dem
    from mesoscales.io import disk_full_message
    from mesoscales.study import EarlyAnalyses, analyse_share, analyse_study, figures, realization_report, report

    jobs = max(args.jobs, args.cores)
    try:
        for d, cfg in zip(dirs, cfgs):
            if len(dirs) > 1:
                progress(f"{d.name}: seed {cfg.sample.seed}")
            if not args.skip_dem and args.cores > 1:
                # a core left idle by tests that ended analyses their snapshots meanwhile (not with
                # dask, whose workers do the analyses)
                early = EarlyAnalyses(d, progress=progress) if client is None else None
                try:
                    run_dem_jobs(cfg, d, cores=args.cores, progress=progress, on_test_end=early and early.offer)
                finally:
                    if early:
                        early.stop()
            elif not args.skip_dem:
                run_dem(cfg, d, progress=progress, jobs=args.jobs)
            progress("DEM done; analysing" + (f" on the dask cluster at {args.dask}" if args.dask else "")
                     + (f" (networks shared by the {n_ranks} MPI ranks)" if n_ranks > 1 else ""))
            if n_ranks > 1:  # the same barriers as the other ranks' loop in main()
                barrier()
                analyse_share(d, rank=0, n_ranks=n_ranks, progress=progress)
                barrier()
            analyse_study(d, progress=progress, jobs=jobs, client=client)
            figures(d)
            rep = report(d)
        if len(dirs) > 1:
            rep = realization_report(out)
    except DEMError as exc:
        print(f"run_all: DEM failed: {exc}", file=sys.stderr)
        logfile.write(f"DEM failed: {exc}\n")
        return 3
    except OSError as exc:
        full = disk_full_message(exc)
        if full is None:
            raise
        print(f"run_all: error: {full}", file=sys.stderr)
        logfile.write(f"stopped: {full}\n")
        return 4
    progress(f"report: {rep}")
    return 0


if __name__ == "__main__":
    from mesoscales.dem._lammps import end_ranks

    sys.exit(end_ranks(main()))
