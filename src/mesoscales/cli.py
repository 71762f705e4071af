"""The ``mesoscales`` command. Subcommands only orchestrate; the work is in the library."""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .config import ConfigError, load, parse_override
from .io import InputError


def _config(args: argparse.Namespace, extra: dict | None = None):
    overrides = dict(parse_override(s) for s in (getattr(args, "set", None) or []))
    overrides.update(extra or {})
    return load(args.preset, overrides=overrides)


def _add_config_args(p: argparse.ArgumentParser, default_preset: str = "quick") -> None:
    p.add_argument("--preset", default=default_preset, help="preset name in inputs/ or a TOML file (default: %(default)s)")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override one config value (repeatable)")


def cmd_prepare(args):
    from .dem.study import run_preparation

    cfg = _config(args)
    paths = run_preparation(cfg, args.out, progress=print, force=args.force)
    for name, p in paths.items():
        print(f"{name}: {p}")


def cmd_triaxial(args):
    from .dem.study import run_triaxial
    from .io import read_packing

    extra = {}
    if args.strain is not None:
        extra["triaxial.strain"] = args.strain
    if args.confining is not None:
        extra["triaxial.confining"] = args.confining
    cfg = _config(args, extra)
    packing = read_packing(args.packing)
    if packing.box is None:
        raise InputError(f"{args.packing}: the packing needs a '# box xlo xhi ylo yhi zlo zhi' line giving the walls")
    name = args.name or Path(args.packing).stem.replace("prepared_", "")
    snap, macro = run_triaxial(packing, cfg, args.out, name, force=args.force,
                               progress=lambda e: print(f"{name}: |eps_zz| = {e:.4f}", flush=True))
    print(f"wrote {snap} and {macro}")


def cmd_dem(args):
    from .dem.study import run_dem

    cfg = _config(args)
    run_dem(cfg, args.out, progress=print)


def cmd_fig3(args):
    from .dem.study import open_macro
    from .plotting import fig3

    out = Path(args.out or Path(args.results) / "fig3_stress_strain.png")
    fig3(open_macro(args.results), out)
    print(f"wrote {out}")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mesoscales", description=__doc__)
    ap.add_argument("-v", "--verbose", action="store_true", help="log progress of every stage")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("prepare", help="generate the samples and densify them to the target void ratios")
    _add_config_args(p)
    p.add_argument("--out", required=True, help="results directory")
    p.add_argument("--force", action="store_true", help="recompute even if the outputs exist")
    p.set_defaults(func=cmd_prepare)

    p = sub.add_parser("triaxial", help="consolidate and shear a packing (ours or from another DEM code)")
    p.add_argument("packing", help="plain-text packing 'x y z r' with a '# box ...' line, or a snapshot .nc")
    _add_config_args(p)
    p.add_argument("--out", required=True, help="results directory")
    p.add_argument("--strain", type=float, help="final axial strain |eps_zz| (default: the preset's)")
    p.add_argument("--confining", type=float, help="confining stress [Pa] (default: the preset's)")
    p.add_argument("--name", help="sample name (default: from the file name)")
    p.add_argument("--force", action="store_true")
    p.set_defaults(func=cmd_triaxial)

    p = sub.add_parser("dem", help="preparation and triaxial tests of all samples")
    _add_config_args(p)
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_dem)

    p = sub.add_parser("fig3", help="Fig. 3 (q and eps_v vs |eps_zz|) from a results directory")
    p.add_argument("results")
    p.add_argument("--out", help="PNG path (default: RESULTS/fig3_stress_strain.png)")
    p.set_defaults(func=cmd_fig3)

    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(asctime)s %(name)s %(message)s")
    try:
        args.func(args)
    except (ConfigError, InputError) as exc:
        print(f"mesoscales {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        from .dem.engine import DEMError

        if isinstance(exc, DEMError):
            print(f"mesoscales {args.command}: DEM failed: {exc}", file=sys.stderr)
            return 3
        raise
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
