"""The ``mesoscales`` command. Subcommands only orchestrate; the work is in the library."""
from __future__ import annotations

import argparse
import logging
from contextlib import contextmanager

import numpy as np
import sys
from pathlib import Path

from . import __version__
from .config import ConfigError, check_sample_name, load, parse_override
from .io import InputError


def _config(args: argparse.Namespace, extra: dict | None = None):
    overrides = dict(parse_override(s) for s in (getattr(args, "set", None) or []))
    overrides.update(extra or {})
    return load(args.preset, overrides=overrides)


def _add_config_args(p: argparse.ArgumentParser, default_preset: str = "quick") -> None:
    p.add_argument("--preset", default=default_preset, help="preset name in inputs/ or a TOML file (default: %(default)s)")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override one config value (repeatable)")


@contextmanager
def _input_errors(prefix: str = ""):
    """An analysis' refusal of its input or parameters (a ``ValueError``: the analyses' own
    errors, NetworkError, FlowError, PathError, derive from it) as a one-line error of the command,
    after ``prefix`` (e.g. the file it is about)."""
    try:
        yield
    except ValueError as exc:
        raise InputError(f"{prefix}{exc}") from None


@contextmanager
def _results_held(args, *, sample: str | None = None):
    """Hold the lock of the results directory ``args.out`` (:class:`~mesoscales.io.ResultsLock`),
    or of its sample ``sample`` only, while a DEM command writes there: a second run of the same
    directory (or sample) is refused with an error naming the first. With the whole directory
    held, the temporary files that a killed run left half-written are removed first (as
    ``run_all.py`` does). Under ``mpiexec`` rank 0 takes it while the others wait; a refusal
    ends every rank."""
    from .dem._lammps import abort_ranks, barrier, is_root, world
    from .io import ResultsBusy, ResultsLock, remove_stale_temporaries

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot create the results directory ({exc.strerror or exc})") from None
    lock = None
    if is_root():
        try:
            lock = ResultsLock.acquire(out, sample=sample)
        except ResultsBusy as exc:
            if world()[1] > 1:  # the other ranks wait at the barrier below: end them too
                print(f"mesoscales {args.command}: error: {exc}", file=sys.stderr)
                abort_ranks(2)
            raise InputError(str(exc)) from None
        if lock is None:
            print(f"mesoscales {args.command}: {out} is on a file system without locks: nothing stops a second run "
                  "there meanwhile")
        elif sample is None:
            gone = remove_stale_temporaries(out)
            if gone:
                print(f"mesoscales {args.command}: removed {len(gone)} half-written temporary file(s) that a killed "
                      f"run left in {out}")
    barrier()
    try:
        yield
    finally:
        if lock is not None:
            lock.release()


def cmd_prepare(args):
    from .dem._lammps import is_root
    from .dem.study import run_preparation

    cfg = _config(args)
    root = is_root()  # under mpiexec one rank reports
    with _results_held(args):
        paths = run_preparation(cfg, args.out, progress=print if root else None, force=args.force)
    for name, p in paths.items():
        if root:
            print(f"{name}: {p}")


def cmd_triaxial(args):
    from .dem.study import run_triaxial

    extra = {}
    if args.strain is not None:
        extra["triaxial.strain"] = args.strain
    if args.confining is not None:
        extra["triaxial.confining"] = args.confining
    cfg = _config(args, extra)
    packing, name = _packing_of(args)
    name = args.name or name
    if packing.box is None:
        raise InputError(f"{args.packing}: the packing needs a '# box xlo xhi ylo yhi zlo zhi' line giving the walls")
    try:
        check_sample_name("--name" if args.name else f"the sample name from {args.packing} (give --name)", name)
    except ConfigError as exc:
        raise InputError(str(exc)) from None
    with _results_held(args, sample=name):  # other samples' tests may run in the same directory meanwhile
        snap, macro = run_triaxial(packing, cfg, args.out, name, force=args.force,
                                   progress=lambda e: print(f"{name}: |eps_zz| = {e:.4f}", flush=True))
    from .dem._lammps import is_root

    if is_root():  # under mpiexec
        print(f"wrote {snap} and {macro}")


def _packing_of(args):
    """The packing ``args.packing`` names, and a sample name for it: of a snapshot file, the
    snapshot that ``--sample`` / ``--at-strain`` choose and its sample; of a text file, the file
    and its name (``prepared_`` dropped)."""
    from .io import read_packing

    if str(args.packing).endswith(".nc"):
        return _snapshot_packing(args)
    if args.sample is not None or args.at_strain is not None:
        raise InputError("--sample and --at-strain select a snapshot of a snapshot .nc file, not of a text packing")
    return read_packing(args.packing), Path(args.packing).stem.replace("prepared_", "")


def _snapshot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sample", help="with a snapshot .nc of several samples: the one to take")
    p.add_argument("--at-strain", type=float, help="with a snapshot .nc: the snapshot at this strain |eps_zz| "
                   "(default: the first, 0)")


def _snapshot_packing(args):
    """The packing of the snapshot of ``args.packing`` that ``--sample`` and ``--at-strain`` name
    (defaults: the file's only sample, its first snapshot), and its sample's name."""
    from .io import read_packing

    p = Path(args.packing)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    with _load_nc(p, lazy=True) as ds:  # its names only: read_packing reads the one snapshot
        if "contact_count" not in ds:
            raise InputError(f"{p}: not a snapshot file (no contact_count variable)")
        names = [str(s) for s in np.atleast_1d(ds["sample"].values)] if "sample" in ds.coords else []
        by_sample = "sample" in ds["contact_count"].dims
    sample = args.sample
    if sample is None and len(names) > 1:
        raise InputError(f"{p} holds the samples {', '.join(names)}: give --sample")
    if sample is not None and sample not in names:
        raise InputError(f"--sample {sample!r}: {p} holds {', '.join(names) or 'no sample names'}")
    sample = sample or (names[0] if names else p.stem.replace("snapshots_", ""))
    try:
        packing = read_packing(p, sample=sample if by_sample else None, strain=args.at_strain)
    except KeyError as exc:
        raise InputError(f"--at-strain {args.at_strain}: {exc.args[0]}") from None
    return packing, sample


def cmd_dem(args):
    from .dem._lammps import is_root
    from .dem.study import run_dem

    cfg = _config(args)
    with _results_held(args):  # under mpiexec one rank reports
        run_dem(cfg, args.out, progress=print if is_root() else None)


def cmd_fig3(args):
    from .dem.study import open_macro
    from .plotting import fig3

    out = Path(args.out or Path(args.results) / "fig3_stress_strain.png")
    try:
        macro = open_macro(args.results)
    except FileNotFoundError as exc:
        raise InputError(str(exc)) from None
    fig3(macro, out)
    print(f"wrote {out}")


def _is_periodic(path: str, flag: bool) -> bool:
    """``--periodic``, or a project .nc file written in a periodic cell."""
    if flag or not str(path).endswith(".nc"):
        return flag
    import xarray as xr

    with xr.open_dataset(path) as ds:
        return ds.attrs.get("boundary") == "periodic"


def _need_cell(path, pk) -> None:
    """A text packing given as periodic must name its cell."""
    if pk.box is None:
        raise InputError(f"{path}: --periodic needs the cell: a '# box xlo xhi ylo yhi zlo zhi' line")


def _load_snapshots(packing: str, contacts: str | None, periodic: bool = False):
    """Snapshots from a project .nc file, or one snapshot from a text packing + text contacts."""
    from .io import read_contacts_text, read_packing_text
    from .snapshots import from_arrays

    p = Path(packing)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.suffix == ".nc":
        ds = _load_nc(p)
        if "contact_count" not in ds:
            raise InputError(f"{p}: not a snapshot file (no contact_count variable)")
        return ds
    pk = read_packing_text(p)
    if contacts is None:
        raise InputError(f"{p}: a text packing needs a CONTACTS file (i j fx fy fz [cx cy cz])")
    c = read_contacts_text(contacts, pk)
    if periodic:
        _need_cell(p, pk)
    with _input_errors(f"{p}, {contacts}: "):
        return from_arrays(pk.positions, pk.radii, pk.bounding_box(), c["i"], c["j"], c["force"], c["point"], periodic=periodic)


def cmd_chains(args):
    from . import plotting
    from .chains import chains_dataset, links_of
    from .io import provenance, write_dataset
    from .vtk import write_polydata

    if not 0 < args.angle < 90:
        raise InputError(f"--angle {args.angle} must be in (0, 90) degrees")
    if args.min_length < 2:
        raise InputError(f"--min-length {args.min_length} must be >= 2")
    snaps = _load_snapshots(args.packing, args.contacts, args.periodic)
    with _input_errors():
        ds = chains_dataset(snaps, angle_deg=args.angle, min_length=args.min_length, branching=args.branching)
    ds.attrs.update(provenance({"angle_deg": args.angle, "min_length": args.min_length, "branching": args.branching,
                                "source": str(args.packing)}), product="chains")
    write_dataset(ds, args.out)
    print(f"wrote {args.out}")
    for s in ds["sample"].values:
        print(f"{s}: chained fraction " + ", ".join(f"{v:.3f}" for v in ds["chained_fraction"].sel(sample=s).values))
    if args.vtk:
        vdir = Path(args.vtk)
        from .snapshots import select

        for s in ds["sample"].values:
            for e in ds["strain"].values:
                li, lj = links_of(ds, str(s), float(e))
                snap = select(snaps, sample=str(s) if "sample" in snaps.dims else None,
                              strain=float(e) if "strain" in snaps.dims else None)
                cid = ds["chain_id"].sel(sample=s, strain=e).values
                write_polydata(vdir / f"chains_{s}_{e:.3f}.vtk", snap["position"].values, lines=np.stack([li, lj], 1),
                               point_data={"radius": snap["radius"].values, "chain_id": cid,
                                           "principal_stress": ds["principal_stress"].sel(sample=s, strain=e).values},
                               title=f"mesoscales {__version__}: force chains of {s} at strain {e:.3f} ({args.packing})")
        print(f"wrote VTK files to {vdir}")
    if args.figures:
        fdir = Path(args.figures)
        fdir.mkdir(parents=True, exist_ok=True)
        macro = None
        if args.macro:  # a macro file, or a results directory of them
            if Path(args.macro).is_file():
                macro = _open_product(args.macro, "macro")
            else:
                from .dem.study import open_macro

                try:
                    macro = open_macro(args.macro)
                except FileNotFoundError as exc:
                    raise InputError(str(exc)) from None
        plotting.fig5(ds, macro, fdir / "fig5_chain_statistics.png")
        plotting.fig6(ds, fdir / "fig6_chained_radius_pdf.png")
        if ds.sizes["strain"] > 1:
            fig, ax = plotting.plt.subplots(figsize=(5, 4))
            plotting.plot_lifespan(ds, ax=ax)
            plotting._save(fig, fdir / "fig7_lifespan.png")
        s = str(ds["sample"].values[-1])
        plotting.fig4(snaps, ds, s, fdir / f"fig4_chains_{s}.png") if "sample" in snaps.dims else None
        print(f"wrote figures to {fdir}")


def cmd_autocorr(args):
    from . import plotting
    from .autocorr import autocorr_dataset
    from .io import provenance, write_dataset

    if args.voxel is not None and not args.voxel > 0:
        raise InputError(f"--voxel {args.voxel} must be > 0 [m]")
    if args.line_spacing is not None and not args.line_spacing > 0:
        raise InputError(f"--line-spacing {args.line_spacing} must be > 0 [m]")
    if not 0 < args.core <= 1:
        raise InputError(f"--core {args.core} must be in (0, 1]")
    snaps = _load_snapshots(args.packing, None) if str(args.packing).endswith(".nc") else None
    if snaps is None:
        from .io import read_packing_text
        from .snapshots import from_arrays

        pk = read_packing_text(args.packing)
        if args.periodic:
            _need_cell(args.packing, pk)
        z = np.zeros(0, np.int64)
        snaps = from_arrays(pk.positions, pk.radii, pk.bounding_box(), z, z, np.zeros((0, 3)), np.zeros((0, 3)),
                            periodic=args.periodic)
    chains = _open_product(args.chains, "chains") if args.chains else None
    if chains is not None:
        from .autocorr import check_chains

        with _input_errors(f"{args.chains}: "):  # naming the file (autocorr_dataset checks it too)
            check_chains(snaps, chains)
    with _input_errors():
        ds = autocorr_dataset(snaps, chains, voxel=args.voxel, line_spacing=args.line_spacing, core=args.core,
                              variance=args.variance)
    ds.attrs.update(provenance({"voxel": args.voxel, "line_spacing": args.line_spacing, "core": args.core, "variance": args.variance,
                                "source": str(args.packing), "chains": args.chains}), product="autocorr")
    write_dataset(ds, args.out)
    print(f"wrote {args.out}")
    for s in ds["sample"].values:
        for ph in ds["phase"].values:
            at = ds.sel(sample=s, phase=ph).isel(strain=0)
            v, ok = at["autocorrelation_length_normalized"].values, at["fit_ok"].values
            res = at["fit_residual"].values
            print(f"{s} {ph}: L'/r_mean (x, y, z) at the first strain = "
                  + ", ".join(f"{x:.2f}" + ("" if good else f" (fit flagged: rms residual {e:.2f})" if np.isfinite(e) else " (no fit)")
                              for x, good, e in zip(v, ok, res)))
    if args.figures:
        fdir = Path(args.figures)
        fdir.mkdir(parents=True, exist_ok=True)
        plotting.fig8(ds, str(ds["sample"].values[-1]), fdir / "fig8_autocorrelation.png")
        plotting.fig9(ds, fdir / "fig9_autocorrelation_lengths.png")
        print(f"wrote figures to {fdir}")


def cmd_network(args):
    from . import plotting
    from .io import provenance, write_dataset
    from .network import build_network
    from .vtk import write_polydata

    if not 0 < args.core <= 1:
        raise InputError(f"--core {args.core} must be in (0, 1]")
    pk, _ = _packing_of(args)
    periodic = _is_periodic(args.packing, args.periodic)
    if periodic:
        _need_cell(args.packing, pk)
    with _input_errors():
        net = build_network(pk.positions, pk.radii, box=pk.bounding_box(), core=args.core, periodic=periodic)
    net.attrs.update(provenance({"core": args.core, "source": str(args.packing)}), product="network")
    write_dataset(net, args.out)
    a = net.attrs
    print(f"wrote {args.out}: {net.sizes['pore']} pores, {net.sizes['constriction']} constrictions, "
          f"{a['n_hidden']} hidden spheres, {a['n_degenerate']} degenerate tetrahedra, "
          f"{int(net['pore_in_core'].sum())} core pores")
    if args.vtk:
        cp = net["constriction_pores"].values
        inner = (cp >= 0).all(1)
        write_polydata(args.vtk, net["pore_position"].values, lines=cp[inner],
                       point_data={"pore_radius": net["pore_radius"].values, "in_core": net["pore_in_core"].values},
                       cell_data={"constriction_radius": net["constriction_radius"].values[inner]},
                       title=f"mesoscales {__version__}: pore network of {args.packing} (points pores, lines constrictions)")
        print(f"wrote {args.vtk}")
    if args.figures:
        from .network import radius_pdfs

        fdir = Path(args.figures)
        fdir.mkdir(parents=True, exist_ok=True)
        plotting.fig11(net, fdir / "fig11_constrictions.png")
        fig, ax = plotting.plt.subplots(figsize=(5, 4))
        plotting.plot_radius_pdfs(radius_pdfs(net, pk.radii), ax=ax)
        ax.legend()
        plotting._save(fig, fdir / "fig12_radius_pdfs.png")
        print(f"wrote figures to {fdir}")


def cmd_flow(args):
    from .flow import flow_dataset
    from .io import provenance, write_dataset

    net = _open_product(args.network, "network")
    with _input_errors():
        fl = flow_dataset(net, net["particle_position"].values, net["particle_radius"].values, axis=args.axis, dp=args.dp,
                          conductance=args.conductance, hydraulic_radius=args.hydraulic_radius,
                          clamp=tuple(args.clamp) if args.clamp else None)
    fl.attrs.update(provenance(vars_of(args)), product="flow")
    write_dataset(fl, args.out)
    print(f"wrote {args.out}: permeability {float(fl['permeability']):.4g} m2, mass imbalance "
          f"{float(fl['max_mass_imbalance']):.2g}, {fl.attrs['n_dropped_pores']} pores in dropped clusters, "
          f"{fl.attrs.get('n_beyond_walls', 0)} beyond the walls left out, solver {fl.attrs['solver']}")


def cmd_paths(args):
    from .io import provenance, write_dataset
    from .paths import paths_dataset

    net = _open_product(args.network, "network")
    fl = _open_product(args.flow, "flow")
    if fl.sizes.get("pore") != net.sizes["pore"]:
        raise InputError(f"{args.flow}: {fl.sizes.get('pore')} pores, but {args.network} has {net.sizes['pore']}: not its flow")
    with _input_errors():
        pa = paths_dataset(net, fl, rule=args.rule)
    pa.attrs.update(provenance(vars_of(args)), product="paths")
    write_dataset(pa, args.out)
    d = pa["mean_travel_distance_normalized"].values
    rm = pa.attrs["r_mean"]
    arrest = float(pa["arrest_radius"])
    arrest = f"{arrest / rm:.2f} r_mean" if np.isfinite(arrest) else \
        f"beyond the grid (particles still move at its largest radius, {float(pa['radius'].max()) / rm:.2f} r_mean)"
    print(f"wrote {args.out}: D-bar/r_mean at r = 0: {d[0]:.2f}; percolating fraction at r = 0: "
          f"{float(pa['percolating_fraction'][0]):.2f}; arrest radius {arrest}")


def _load_nc(p: Path, *, lazy: bool = False):
    """The netCDF file ``p`` read into memory (``lazy``: opened, to be closed by the caller); an
    InputError where it is not one."""
    import xarray as xr

    try:
        return xr.open_dataset(p) if lazy else xr.load_dataset(p)
    except (OSError, ValueError) as exc:  # xarray finds no engine for it, or netCDF-C cannot read it
        raise InputError(f"{p}: not a readable netCDF file ({str(exc).splitlines()[0]})") from None


def _open_product(path: str, product: str):
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    ds = _load_nc(p)
    if ds.attrs.get("product") != product:
        raise InputError(f"{p}: not a {product} file (product = {ds.attrs.get('product')!r})")
    return ds


def vars_of(args) -> dict:
    return {k: v for k, v in vars(args).items() if k not in ("func", "outputs")}


_INPUTS = ("packing", "contacts", "network", "flow", "chains", "macro", "results")


def _check_outputs(args) -> None:
    """Refuse, before any work, an output the command could not write at its end: a file
    output that is a directory or an input of the command (``flow net.nc --out net.nc`` would
    replace the network), a directory output that is a file, and either under a file or in a
    directory this user may not write to. Creates nothing."""
    import os

    inputs = {Path(v).resolve() for k in _INPUTS if isinstance(v := getattr(args, k, None), str)}
    for opt, kind in args.outputs.items():
        value = getattr(args, opt, None)
        if value is None:
            continue
        p = Path(value)
        flag = f"--{opt} {value}"
        if kind == "file" and p.is_dir():
            raise InputError(f"{flag}: is a directory: give a file name")
        if kind == "dir" and p.exists() and not p.is_dir():
            raise InputError(f"{flag}: exists and is not a directory")
        if kind == "file" and p.resolve() in inputs:
            raise InputError(f"{flag}: is an input of this command: give another file name")
        top = p if kind == "dir" else p.parent  # the nearest directory there is: the output goes in it
        while not top.exists() and top != top.parent:
            top = top.parent
        if not top.is_dir():
            raise InputError(f"{flag}: {top} is a file, not a directory")
        if not os.access(top, os.W_OK | os.X_OK):
            raise InputError(f"{flag}: {top} is not writable by this user")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mesoscales", description=__doc__)
    ap.add_argument("-v", "--verbose", action="store_true", help="log progress of every stage")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("prepare", help="generate the samples and densify them to the target void ratios")
    _add_config_args(p)
    p.add_argument("--out", required=True, help="results directory")
    p.add_argument("--force", action="store_true", help="recompute even if the outputs exist")
    p.set_defaults(func=cmd_prepare, outputs={"out": "dir"})

    p = sub.add_parser("triaxial", help="consolidate and shear a packing (ours or from another DEM code)")
    p.add_argument("packing", help="plain-text packing 'x y z r' with a '# box ...' line, or a snapshot .nc")
    _add_config_args(p)
    p.add_argument("--out", required=True, help="results directory")
    p.add_argument("--strain", type=float, help="final axial strain |eps_zz| (default: the preset's)")
    p.add_argument("--confining", type=float, help="confining stress [Pa] (default: the preset's)")
    p.add_argument("--name", help="sample name (default: from the file name; of a snapshot file, its sample's)")
    _snapshot_args(p)
    p.add_argument("--force", action="store_true")
    p.set_defaults(func=cmd_triaxial, outputs={"out": "dir"})

    p = sub.add_parser("dem", help="preparation and triaxial tests of all samples")
    _add_config_args(p)
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_dem, outputs={"out": "dir"})

    p = sub.add_parser("fig3", help="Fig. 3 (q and eps_v vs |eps_zz|) from a results directory")
    p.add_argument("results")
    p.add_argument("--out", help="PNG path (default: RESULTS/fig3_stress_strain.png)")
    p.set_defaults(func=cmd_fig3, outputs={"out": "file"})

    p = sub.add_parser("chains", help="force chains (Peters et al. 2005) of snapshots or of any DEM code's contacts")
    p.add_argument("packing", help="snapshot .nc of this project, or a plain-text packing 'x y z r'")
    p.add_argument("contacts", nargs="?", help="plain-text contacts 'i j fx fy fz [cx cy cz]' (with a text packing)")
    p.add_argument("--out", required=True, help="output netCDF (chains product)")
    p.add_argument("--angle", type=float, default=45.0, help="alignment angle [deg] (default 45)")
    p.add_argument("--min-length", type=int, default=3, help="minimum particles per chain (default 3)")
    p.add_argument("--branching", action="store_true", help="keep every aligned link (no quasi-linear rule)")
    p.add_argument("--vtk", help="directory for VTK files of the chains (ParaView, OVITO)")
    p.add_argument("--figures", help="directory for Figs. 4-7")
    p.add_argument("--macro", help="macro .nc file or results directory, for q in Fig. 5")
    p.add_argument("--periodic", action="store_true", help="the text packing's box is a periodic cell (minimum-image "
                   "branch vectors; a periodic snapshot .nc says so itself)")
    p.set_defaults(func=cmd_chains, outputs={"out": "file", "vtk": "dir", "figures": "dir"})

    p = sub.add_parser("autocorr", help="autocorrelation lengths, integral range and REV of a sphere phase")
    p.add_argument("packing", help="snapshot .nc of this project, or a plain-text packing 'x y z r'")
    p.add_argument("chains", nargs="?", help="chains .nc from 'mesoscales chains': phases chained / non_chained")
    p.add_argument("--out", required=True)
    p.add_argument("--voxel", type=float, help="voxel edge [m] (default r_min / 2)")
    p.add_argument("--line-spacing", type=float,
                   help="transverse spacing of the sampled grid lines [m] (default r_mean / 2; the voxel = whole grid)")
    p.add_argument("--core", type=float, default=0.8, help="core box fraction of each edge (default 0.8)")
    p.add_argument("--variance", type=float, default=1e-4, help="target variance D^2 for the REV (default 1e-4)")
    p.add_argument("--figures", help="directory for Figs. 8-9")
    p.add_argument("--periodic", action="store_true", help="the text packing's box is a periodic cell (whole-cell "
                   "circular estimator; a periodic snapshot .nc says so itself)")
    p.set_defaults(func=cmd_autocorr, outputs={"out": "file", "figures": "dir"})

    p = sub.add_parser("network", help="pore network of the regular triangulation of any packing")
    p.add_argument("packing", help="snapshot .nc of this project, or a plain-text packing 'x y z r'")
    p.add_argument("--out", required=True, help="output netCDF (network product)")
    p.add_argument("--core", type=float, default=0.83, help="core box fraction of each edge (default 0.83)")
    p.add_argument("--vtk", help="VTK file of the network (points = pores, lines = constrictions)")
    p.add_argument("--figures", help="directory for Figs. 11-12")
    p.add_argument("--periodic", action="store_true", help="triangulate the packing as a periodic cell (its box line; "
                   "a periodic snapshot .nc says so itself)")
    _snapshot_args(p)
    p.set_defaults(func=cmd_network, outputs={"out": "file", "vtk": "file", "figures": "dir"})

    p = sub.add_parser("flow", help="steady pressure field of a pore network")
    p.add_argument("network")
    p.add_argument("--out", required=True)
    p.add_argument("--axis", default="x", choices=["x", "y", "z"])
    p.add_argument("--dp", type=float, default=10.0, help="pressure difference [Pa] (default 10)")
    p.add_argument("--conductance", default="pfv", choices=["pfv", "poiseuille"])
    p.add_argument("--hydraulic-radius", default="facet", choices=["facet", "cells"],
                   help="R_h of the pfv conductance: of each facet's share of its two cells (YADE's), or of the two whole cells")
    p.add_argument("--clamp", type=float, nargs=2, metavar=("LO", "HI"), help="clamp conductances to [LO, HI] x median")
    p.set_defaults(func=cmd_flow, outputs={"out": "file"})

    p = sub.add_parser("paths", help="particle travel paths, mean travel distance and tortuosity")
    p.add_argument("network")
    p.add_argument("flow")
    p.add_argument("--out", required=True)
    p.add_argument("--rule", default="default", choices=["default", "strict"])
    p.set_defaults(func=cmd_paths, outputs={"out": "file"})

    return ap


def main(argv: list[str] | None = None) -> int:
    from .dem._lammps import end_ranks

    return end_ranks(_main(argv))


def _main(argv: list[str] | None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(asctime)s %(name)s %(message)s")
    try:
        _check_outputs(args)
        args.func(args)
    except (ConfigError, InputError) as exc:
        print(f"mesoscales {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        from .dem.engine import DEMError
        from .io import disk_full_message

        if isinstance(exc, DEMError):
            print(f"mesoscales {args.command}: DEM failed: {exc}", file=sys.stderr)
            return 3
        full = disk_full_message(exc)
        if full is not None:
            print(f"mesoscales {args.command}: error: {full}", file=sys.stderr)
            return 4
        raise
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
