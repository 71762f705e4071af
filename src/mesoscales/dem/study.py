"""File-level DEM steps: preparation and triaxial tests written as validated netCDF products.

Layout of a results directory::

    preparation.nc              the preparation record (targets, void ratios reached, c_u)
    prepared_<sample>.txt       prepared packings in the plain-text interchange format
    snapshots_<sample>.nc       snapshots of one sample (dims sample=1, strain, particle, ...)
    macro_<sample>.nc           macroscopic response of one sample (dims sample=1, record)
    restart/<sample>/*.restart  LAMMPS restart files at every snapshot

Each file is written atomically, so a file that exists is complete; a step whose outputs exist
(and whose config matches) is skipped.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Callable

import numpy as np
import xarray as xr

from ..config import Config
from ..io import Packing, provenance, read_packing_text, write_dataset, write_packing_text
from ..snapshots import concat_strains
from . import _lammps
from .protocol import clear_checkpoint, prepare, preparation_inputs, triaxial
from .engine import DEM_MODEL, DEM_MODEL_AFFECTS, DEM_MODEL_CHANGES, DEMError

log = logging.getLogger("mesoscales.dem")


def _attrs(cfg: Config, **extra) -> dict[str, str]:
    return provenance(cfg, lammps_version=_lammps.version(), dem_model=str(DEM_MODEL), **extra)


def _config_matches(path: Path, cfg: Config, *, inputs: Callable[[Config], Config] = lambda c: c) -> bool:
    """Whether the product at ``path`` was made with ``cfg`` (with the same ``inputs(cfg)``: for
    the preparation, :func:`preparation_inputs`). Its stored config is read back through
    :func:`mesoscales.config.from_dict`, so that options added to the package since, at their
    defaults, do not make finished results look stale; the config's name is a label, not an
    input (a preset that extends another, with the same values, reuses its products)."""
    from ..config import from_dict

    try:
        with xr.open_dataset(path) as ds:
            old = json.loads(ds.attrs.get("config", "{}"))
        old.pop("name", None)
        same = inputs(from_dict(old, name=cfg.name)).to_json() == inputs(cfg).to_json()
    except Exception:
        return False
    if same:
        _check_model(path)
    return same


def _check_model(path: Path) -> None:
    """Refuse to reuse a DEM product of another DEM model (:data:`~.engine.DEM_MODEL`) where the
    models differ for its boundary: its trajectories differ, and analyses made from it would be
    mixed with new ones."""
    with xr.open_dataset(path) as ds:
        model = int(ds.attrs.get("dem_model", 1))
        boundary = ds.attrs.get("boundary", "walls")
    if any(boundary in DEM_MODEL_AFFECTS.get(k, ()) for k in range(min(model, DEM_MODEL) + 1, max(model, DEM_MODEL) + 1)):
        raise DEMError(
            f"{path} was made by DEM model {model} ({DEM_MODEL_CHANGES.get(model, 'unknown')}); this package runs "
            f"model {DEM_MODEL} ({DEM_MODEL_CHANGES[DEM_MODEL]}): write to a new output directory, or recompute "
            f"(--force; the analyses of the old results must then be deleted too)")
    if model < 2:
        log.warning("%s (DEM model %d) is reused: its trajectories are this model's, but its volumetric_strain is the "
                    "sum of the engineering strains, not (V - V0)/V0 = (1 + strain_xx)(1 + strain_yy)(1 + strain_zz) - 1",
                    path, model)


def run_preparation(cfg: Config, out: str | Path, *, progress: Callable[[str], None] | None = None,
                    force: bool = False) -> dict[str, Path]:
    """Prepare the samples of ``cfg`` and write ``preparation.nc`` and ``prepared_<name>.txt``.

    Returns the paths of the prepared packings by sample name. Skipped when the outputs exist with
    the same config.
    """
    return {n: p for n, (p, _) in _prepared(cfg, Path(out), progress=progress, force=force).items()}


def _preparation_current(cfg: Config, out: Path) -> bool:
    """Whether ``out`` holds a preparation of ``cfg``'s inputs (:func:`preparation_inputs`)."""
    prep_nc = out / "preparation.nc"
    return prep_nc.exists() and all((out / f"prepared_{n}.txt").exists() for n in cfg.preparation.names) \
        and _config_matches(prep_nc, cfg, inputs=preparation_inputs)


def _triaxial_current(cfg: Config, out: Path, name: str) -> bool:
    """Whether ``out`` holds the triaxial test of sample ``name`` made with ``cfg`` (with its
    config for that sample: :meth:`~mesoscales.config.Config.for_sample`)."""
    macro_p = out / f"macro_{name}.nc"
    return (out / f"snapshots_{name}.nc").exists() and macro_p.exists() and _config_matches(macro_p, cfg.for_sample(name))


def dem_done(cfg: Config, out: str | Path) -> tuple[bool, list[str]]:
    """What :func:`run_dem` would skip in ``out``: whether the preparation is done with ``cfg``'s
    inputs, and the samples whose triaxial test is (products of another config do not count:
    they are recomputed). Reads only; raises :class:`DEMError` for products of another DEM model."""
    out = Path(out)
    return _preparation_current(cfg, out), [n for n in cfg.preparation.names if _triaxial_current(cfg, out, n)]


def _prepared(cfg: Config, out: Path, *, progress: Callable[[str], None] | None = None,
              force: bool = False) -> dict[str, tuple[Path, Packing]]:
    """:func:`run_preparation` with the packings: read from the files when the step is skipped,
    else kept from the run (the text files hold them exactly, %.17g), so that MPI ranks other
    than 0, which write nothing, never read a file that rank 0 may still be writing."""
    _lammps.version()  # opens a LAMMPS instance once: under MPI a collective, so every rank here
    names = list(cfg.preparation.names)
    paths = {n: out / f"prepared_{n}.txt" for n in names}
    prep_nc = out / "preparation.nc"
    if not force and _preparation_current(cfg, out):
        log.info("preparation: outputs exist, skipped")
        return {n: (p, read_packing_text(p)) for n, p in paths.items()}
    import time

    rdir = out / "restart" / "_preparation"  # (a sample name starts with a letter or digit)
    rdir.mkdir(parents=True, exist_ok=True)
    if force:
        clear_checkpoint(str(rdir))
    t0 = time.perf_counter()
    # a preparation of the same inputs killed after a prepared state resumes from its checkpoint
    res = prepare(cfg, progress=progress if _lammps.is_root() else None, restart_dir=str(rdir))
    wall = res.wall_before + time.perf_counter() - t0
    packings = {st.name: (paths[st.name], st.packing) for st in res.states}
    if _lammps.is_root():
        _write_preparation(cfg, res, paths, prep_nc, wall)
        clear_checkpoint(str(rdir))
    _lammps.barrier()  # no rank leaves before rank 0 has written (see run_triaxial)
    return packings


def _write_preparation(cfg: Config, res, paths: dict[str, Path], prep_nc: Path, wall: float) -> None:
    names = list(cfg.preparation.names)
    for st in res.states:
        write_packing_text(paths[st.name], st.packing,
                           header=f"mesoscales prepared sample '{st.name}': e = {st.void_ratio:.5f} at "
                                  f"{cfg.preparation.growth_pressure:g} Pa, friction {st.friction:.5g}\nx y z r [m]")
    stages = res.stages
    ds = xr.Dataset(
        {
            "target_void_ratio": ("sample", [s.target for s in res.states]),
            "void_ratio": ("sample", [s.void_ratio for s in res.states]),
            "core_void_ratio": ("sample", [s.core_void_ratio for s in res.states]),
            "friction_at_target": ("sample", [s.friction for s in res.states]),
            "target_reached": ("sample", np.array([abs(s.void_ratio - s.target) <= cfg.preparation.void_ratio_tol
                                                   for s in res.states], dtype=np.int8)),
            "stage_friction": ("stage", [s["friction"] for s in stages]),
            "stage_void_ratio": ("stage", [s["void_ratio"] for s in stages]),
            "stage_pressure": ("stage", [s["pressure"] for s in stages]),
            "stage_steps": ("stage", np.array([s["steps"] for s in stages], dtype=np.int64)),
            "uniformity_coefficient": ((), res.uniformity_coefficient),
            "r_mean": ((), float(np.mean(res.states[0].packing.radii))),
        },
        coords={"sample": names},
        attrs=_attrs(cfg, dem_wall_time_s=wall, dem_steps=int(sum(st["steps"] for st in stages))),
    )
    if res.resumed_after:  # the later states continue from a restart file (protocol.prepare)
        ds.attrs["resumed_after"] = ", ".join(res.resumed_after)
    ds.attrs["product"] = "preparation"
    write_dataset(ds, prep_nc)


def run_triaxial(packing: Packing, cfg: Config, out: str | Path, name: str, *,
                 progress: Callable[[float], None] | None = None, force: bool = False) -> tuple[Path, Path]:
    """Consolidate and shear one packing; write ``snapshots_<name>.nc`` and ``macro_<name>.nc``.

    The test runs with ``cfg.for_sample(name)`` (the sample's own ``triaxial_by_sample`` keys),
    which its products store."""
    out = Path(out)
    cfg = cfg.for_sample(name)
    _lammps.version()  # see _prepared
    snap_p, macro_p = out / f"snapshots_{name}.nc", out / f"macro_{name}.nc"
    if not force and _triaxial_current(cfg, out, name):
        log.info("triaxial %s: outputs exist, skipped", name)
        return snap_p, macro_p
    rdir = out / "restart" / name
    rdir.mkdir(parents=True, exist_ok=True)
    if force:
        clear_checkpoint(str(rdir))
    if not _lammps.is_root():  # under mpiexec one rank reports the progress, not every rank
        progress = None
    # a test of the same packing and config killed mid-way resumes from its last checkpoint
    res = triaxial(packing, cfg, progress=progress, restart_dir=str(rdir))
    if _lammps.is_root():  # under MPI rank 0 writes the products (and then clears the checkpoint)
        _write_triaxial(res, cfg, name, snap_p, macro_p, rdir)
    # under mpiexec a rank that returns may exit, which ends the others: none leaves before rank 0
    # has written (else `mpiexec -n 2 mesoscales triaxial` killed rank 0 in the middle of its write)
    _lammps.barrier()
    return snap_p, macro_p


def _write_triaxial(res, cfg: Config, name: str, snap_p: Path, macro_p: Path, rdir: Path) -> None:
    attrs = _attrs(cfg, sample_name=name, consolidated_void_ratio=res.consolidated_void_ratio,
                   dem_wall_time_s=res.wall_time, dem_steps=res.steps)
    snaps = concat_strains(res.snapshots).expand_dims(sample=[name])
    for v in ("particle_id", "contact_i", "contact_j", "contact_normal_force", "contact_tangential_force",
              "contact_branch", "contact_point"):
        snaps[v] = snaps[v].isel(sample=0, drop=True)
    snaps.attrs = dict(attrs, product="snapshots")
    write_dataset(snaps, snap_p)
    rec = res.records
    n = len(rec["axial_strain"])
    macro = xr.Dataset({k: (("sample", "record"), v[None]) for k, v in rec.items()},
                       coords={"sample": [name], "record": np.arange(n)}, attrs=dict(attrs, product="macro"))
    write_dataset(macro, macro_p)
    clear_checkpoint(str(rdir))


def _eta_printer(name: str, target: float, progress: Callable[[str], None]) -> Callable[[float], None]:
    """A triaxial progress callback that reports strain, elapsed time and ETA of one sample."""
    import time

    t0 = time.perf_counter()

    def report(eps: float) -> None:
        el = time.perf_counter() - t0
        eta = f"{el * max(target - eps, 0.0) / eps:6.0f} s" if eps > 1e-9 else "     ?"
        progress(f"triaxial {name}: {100 * eps:5.1f} % of {100 * target:g} %, {el:6.0f} s elapsed, ETA {eta}")

    return report


def _triaxial_job(packing_path: str, cfg: Config, out: str, name: str, verbose: bool) -> str:
    """One sample's triaxial in a worker process (module level, so that it pickles)."""
    cb = _eta_printer(name, cfg.triaxial.strain, lambda m: print(m, flush=True)) if verbose else None
    run_triaxial(read_packing_text(packing_path), cfg, out, name, progress=cb)
    return name


def run_dem(cfg: Config, out: str | Path, *, progress: Callable[[str], None] | None = None, jobs: int = 1) -> list[str]:
    """Preparation and the triaxial test of every sample; returns the sample names.

    With ``jobs > 1`` the samples' triaxial tests run in that many worker processes (each its
    own serial LAMMPS; results are identical to a serial run). Under ``mpiexec -n N`` keep
    ``jobs = 1``: LAMMPS then runs each test on the N ranks.
    """
    if int(jobs) != jobs or jobs < 1:
        raise ValueError(f"jobs = {jobs!r} must be an integer >= 1")
    if jobs > 1 and _lammps.world()[1] > 1:
        raise ValueError(f"jobs = {jobs}: under mpiexec the DEM runs on the MPI ranks; use jobs = 1")
    prepared = _prepared(cfg, Path(out), progress=progress)
    paths = {n: p for n, (p, _) in prepared.items()}
    if jobs == 1 or len(paths) == 1:
        for name, (_, packing) in prepared.items():
            if progress:
                progress(f"triaxial {name}")
            cb = _eta_printer(name, cfg.triaxial.strain, progress) if progress else None
            run_triaxial(packing, cfg, out, name, progress=cb)
        return list(paths)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(jobs, len(paths)), mp_context=mp.get_context("spawn")) as ex:
        futs = [ex.submit(_triaxial_job, str(p), cfg, str(out), name, progress is not None) for name, p in paths.items()]
        for f in futs:
            name = f.result()
            if progress:
                progress(f"triaxial {name} done")
    return list(paths)


def _ordered(out: Path, prefix: str) -> list[Path]:
    """Per-sample files in the preparation's order (loose first), then any others by name."""
    files = sorted(out.glob(f"{prefix}_*.nc"))
    order: list[str] = []
    if (out / "preparation.nc").exists():
        with xr.open_dataset(out / "preparation.nc") as prep:
            order = [str(s) for s in prep["sample"].values]
    rank = {n: k for k, n in enumerate(order)}
    return sorted(files, key=lambda f: (rank.get(f.stem[len(prefix) + 1:], len(rank)), f.name))


def _need(out: Path, files: list[Path], prefix: str) -> None:
    """FileNotFoundError naming the directory and the files expected, where some are missing."""
    if out.exists() and not out.is_dir():  # FileNotFoundError still: the callers' one case of a missing input
        raise FileNotFoundError(f"{out} is a file, not a results directory (give the directory that holds {prefix}_<sample>.nc)")
    if not out.is_dir():
        raise FileNotFoundError(f"results directory {out} does not exist")
    missing = [f.name for f in files if not f.exists()]
    if missing or not files:
        raise FileNotFoundError(f"{out}: no {', '.join(missing) or prefix + '_<sample>.nc'} (the triaxial tests write "
                                f"them: run the DEM there first, e.g. run_all.py without --skip-dem)")


def open_snapshots(out: str | Path, samples: list[str] | None = None) -> xr.Dataset:
    """All samples' snapshots of a results directory as one Dataset (dims sample, strain, ...)."""
    from ..snapshots import concat_samples

    out = Path(out)
    files = _ordered(out, "snapshots") if samples is None else [out / f"snapshots_{s}.nc" for s in samples]
    _need(out, files, "snapshots")
    parts = [xr.load_dataset(f) for f in files]
    names = [str(p["sample"].values[0]) for p in parts]
    if len(parts) == 1:
        return parts[0]
    return concat_samples(parts, names)


def open_macro(out: str | Path) -> xr.Dataset:
    """All samples' macroscopic responses (dims sample, record; shorter records padded with NaN)."""
    files = _ordered(Path(out), "macro")
    _need(Path(out), files, "macro")
    parts = [xr.load_dataset(f) for f in files]
    return xr.concat(parts, dim="sample", join="outer", combine_attrs="drop_conflicts")


# measured on this project's 2-core reference machine (2026-12-17: the paper study with
# run_all.py --cores 2, the last such run in benchmarks/results/paper_speed.json)
RATE_ATOM_STEPS = 5.0e6        # atom-steps / s of a triaxial test on one core, N = 1e4, paper preset
#                                (343k steps in 1028 s, three tests sharing the two cores)
# step-equivalents of the three preparations at N = 1e4, unscaled: their steps (293k at s = 4)
# and their convergence measures, a contact table every 250 steps (7.8 min on 2 ranks at s = 4:
# 1.2x the time of the steps alone)
PREP_STEPS = 1_450_000
PREP_TIMESTEP_FACTOR = 0.3     # ... at this preparation.timestep_factor
MPI_EFFICIENCY = 0.77          # speed-up per rank under mpiexec (2 ranks: 1.5-1.7x, the 2-rank tests of the
#                                paper study and benchmarks/dem_mpi.py)
ANALYSIS_S_PER_PARTICLE = 5e-4  # s per particle and snapshot: network + flow + paths + autocorrelation + I/O


def estimate_cost(cfg: Config, *, ranks: int = 1, speed: float = 1.0) -> dict[str, float]:
    """Rough wall time [s] of a study of ``cfg`` on one core (or ``ranks`` MPI ranks for the
    DEM), from its step counts and the rates measured on the reference machine (the
    preparation's step count does not follow from the config: it is a measured typical one).
    The DEM times are divided by ``speed``: this machine's DEM speed relative to that one
    (:func:`mesoscales.dem.calibrate.machine_speed`; 1: the reference machine's rates). The
    analyses' time is not: numpy and scipy, not LAMMPS, they ran at the reference machine's
    speed where the DEM ran at 0.70x (benchmarks/results/machine_speed.json)."""
    import math

    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed = {speed!r} must be a finite number > 0 (this machine's speed relative to the reference one)")

    s, t = cfg.sample, cfg.triaxial
    m_min = s.density * 4 / 3 * math.pi * s.r_min**3
    dt = t.timestep_factor * math.sqrt(m_min / (2 * cfg.material.young_modulus * s.r_min)) * t.mass_scaling
    tri_steps = t.shear_time() / dt
    n_samples = len(cfg.preparation.names)
    n_snap = len(t.snapshot_strains())
    rate = RATE_ATOM_STEPS * speed * (ranks * MPI_EFFICIENCY if ranks > 1 else 1.0)
    return {
        "timestep_s": dt,
        "triaxial_steps": tri_steps,
        # density scaling: the same physical time in mass_scaling-fold fewer steps
        "preparation_s": PREP_STEPS * PREP_TIMESTEP_FACTOR / cfg.preparation.timestep_factor
        / cfg.preparation.mass_scaling * s.n_particles / rate,
        # (the consolidation adds about 1 %: 343k steps in all against 349k estimated for the shear)
        "triaxial_s_per_sample": tri_steps * s.n_particles / rate,
        "analysis_s": ANALYSIS_S_PER_PARTICLE * s.n_particles * n_snap * n_samples,
        "n_snapshots": n_snap * n_samples,
    }
