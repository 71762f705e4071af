#!/usr/bin/env python
"""The whole study in one command: DEM (preparation + triaxial tests), every analysis at every
snapshot, every figure and the report. Steps whose outputs exist are skipped, so a killed run
started again carries on.

    python workflows/run_all.py [--preset paper|quick|ci] [--out DIR] [--set section.key=value ...]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="paper", help="preset in inputs/ (default: paper)")
    ap.add_argument("--out", help="results directory (default: results/<preset>)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value")
    ap.add_argument("--skip-dem", action="store_true", help="analyse an existing results directory only")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(asctime)s %(name)s %(message)s")

    from mesoscales.config import ConfigError, load, parse_override
    from mesoscales.dem.engine import DEMError
    from mesoscales.dem.study import run_dem
    from mesoscales.study import analyse_study, figures, report

    try:
        cfg = load(args.preset, overrides=dict(parse_override(s) for s in args.set))
    except ConfigError as exc:
        print(f"run_all: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or f"results/{cfg.name}")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        if not args.skip_dem:
            run_dem(cfg, out, progress=lambda m: print(f"[{time.perf_counter() - t0:7.1f} s] {m}", flush=True))
        print(f"[{time.perf_counter() - t0:7.1f} s] DEM done; analysing", flush=True)
        analyse_study(out, progress=lambda m: print(f"[{time.perf_counter() - t0:7.1f} s] {m}", flush=True))
        figures(out)
        rep = report(out)
    except DEMError as exc:
        print(f"run_all: DEM failed: {exc}", file=sys.stderr)
        return 3
    print(f"[{time.perf_counter() - t0:7.1f} s] report: {rep}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
