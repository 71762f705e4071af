"""The analysis half of a study: every analysis at every saved snapshot of a results directory,
written as netCDF products, then the figures and a report. Steps whose output exists and was
made from the same inputs are skipped (outputs are written atomically, so an existing file is
complete): every product carries an ``input_digest`` attribute, a hash of the snapshot data and
parameters it was computed from, and a product whose digest differs from that of the current
inputs (the DEM was rerun with other knobs, or the parameters changed) is recomputed."""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import re
import time
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from . import plotting
from .io import provenance, write_dataset

log = logging.getLogger("mesoscales.study")

# D-bar(r), T-bar(r) resting on fewer non-percolating paths are left out of the key numbers and Fig. 15
MIN_PATHS = 30
# particle radii / r_mean at which the summary and the report give D-bar(r) / L'
SEPARATION_RADII = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)

PAPER = {
    "chained_fraction_start": "23-31 %",
    "chained_fraction_critical": "24-25 %",
    "L_prime_chained": "(3, 3, 4) r_mean",
    "pore_mode": "~0.5 r_mean",
    "constriction_mode": "0.2-0.25 r_mean",
    "no_transport_above": "~0.5 r_mean",
    "max_travel": "~25 r_mean",
}


def _snap_key(s: str, e: float) -> str:
    return f"{s}_{e:.3f}"


def _digest(*parts) -> str:
    """A hash of arrays (dtype, shape and bytes) and JSON-able values, in order: the identity of a
    product's inputs."""
    h = hashlib.blake2b(digest_size=16)
    for p in parts:
        if isinstance(p, (np.ndarray, xr.DataArray)):
            a = np.asarray(p)
            if a.dtype.kind == "O":
                # text read from a netCDF char array comes as str objects, whose bytes here would be
                # their addresses: hash the text, as the fixed-width unicode array that the same
                # text read from a variable-length string is (so products keep their digests)
                if not all(isinstance(v, str) for v in a.ravel()):
                    raise TypeError("_digest: an object array other than text cannot be hashed by value")
                a = a.astype(str)  # fixed width: the longest text
            a = np.ascontiguousarray(a)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"|")
    return h.hexdigest()


def _stored_digest(path: Path) -> str | None:
    """The ``input_digest`` attribute of an existing product (None where absent or unreadable)."""
    import netCDF4

    try:
        with netCDF4.Dataset(path) as nc:
            return str(nc.getncattr("input_digest")) if "input_digest" in nc.ncattrs() else None
    except OSError:
        return None


def _method_version(product: str) -> int:
    """The ``METHOD_VERSION`` of the analysis module behind ``product`` (``mesoscales.<product>``)."""
    import importlib

    return int(importlib.import_module(f"mesoscales.{product}").METHOD_VERSION)


def _product_digest(product: str, *parts) -> str:
    """:func:`_digest` of a product's inputs, with the version of the method behind it
    (:func:`_method_version`), so that a product made by an earlier version of its method is
    recomputed, not reused. Version 1 adds nothing: the products made before methods carried
    versions keep their digests."""
    v = _method_version(product)
    return _digest(product, *parts, *((f"method version {v}",) if v > 1 else ()))


def _current(path: Path, digest: str, *, say: bool = True) -> bool:
    """Whether the product at ``path`` exists and was made from the inputs of ``digest``; a stale
    one is logged when ``say`` (where it is then recomputed)."""
    if not path.exists():
        return False
    if _stored_digest(path) == digest:
        return True
    if say:
        log.info("%s was made from other inputs (or before products carried their digest): recomputed", path)
    return False


def _cached(path: Path, make, attrs: dict, digest: str) -> tuple[xr.Dataset, float]:
    """The product at ``path``; computed by ``make()`` and written (with ``attrs`` and the
    ``input_digest`` of its inputs) if missing or made from other inputs. Returns the dataset and
    the seconds spent computing (0 when read). A current product is opened lazily, so that only
    the variables used are read (the paths tables of a 10,000-sphere snapshot are 52 MB, of which
    the study's summary reads a few per-radius curves); a computed one is returned as written, not
    read back (the same values: tests/test_study.py)."""
    if _current(path, digest):
        return xr.open_dataset(path), 0.0
    t = time.perf_counter()
    ds = make()
    ds.attrs.update(attrs, input_digest=digest, method_version=_method_version(attrs["product"]))
    write_dataset(ds, path)
    return ds, time.perf_counter() - t


def _snapshot_digests(pos: np.ndarray, rad: np.ndarray, box: np.ndarray, params: dict,
                      radii_grid: np.ndarray) -> tuple[str, str, str]:
    """Input digests of one snapshot's network, flow and paths: each product's own parameters
    and the digest of the product it is computed from."""
    net = _product_digest("network", pos, rad, box, params["core_network"], params.get("periodic", False))
    flow = _product_digest("flow", net, params["axis"], params["dp"], params["conductance"])
    return net, flow, _product_digest("paths", flow, params["rule"], radii_grid)


def _snapshot_products(ndir: Path, key: str, pos: np.ndarray, rad: np.ndarray, box: np.ndarray, params: dict,
                       radii_grid: np.ndarray, attrs: dict) -> tuple[xr.Dataset, xr.Dataset, xr.Dataset, list[float]]:
    """Network, flow and paths of one snapshot (each read if its file exists, else computed and
    written); returns them and the seconds spent on each."""
    from .flow import flow_dataset
    from .network import build_network
    from .paths import paths_dataset

    s, e = key.rsplit("_", 1)
    a = dict(attrs, sample=s, strain=float(e))
    d_net, d_flow, d_paths = _snapshot_digests(pos, rad, box, params, radii_grid)
    net, t1 = _cached(ndir / f"network_{key}.nc", lambda: build_network(pos, rad, box=box, core=params["core_network"],
                                                                          periodic=params.get("periodic", False)),
                      dict(a, product="network"), d_net)
    fl, t2 = _cached(ndir / f"flow_{key}.nc", lambda: flow_dataset(net, pos, rad, axis=params["axis"], dp=params["dp"],
                                                                   conductance=params["conductance"]),
                     dict(a, product="flow"), d_flow)
    pa, t3 = _cached(ndir / f"paths_{key}.nc", lambda: paths_dataset(net, fl, rule=params["rule"], radii=radii_grid),
                     dict(a, product="paths"), d_paths)
    return net, fl, pa, [t1, t2, t3]


def _snapshot_job(*args) -> list[float]:
    """:func:`_snapshot_products` in a worker process; returns the timings only."""
    return _snapshot_products(*args)[3]


DEFAULT_PARAMS = {"angle_deg": 45.0, "core_autocorr": 0.8, "core_network": 0.83, "axis": "x", "dp": 10.0,
                  "conductance": "pfv", "rule": "default"}


class _Plan:
    """What the analyses of a results directory read and share: the snapshots, the parameters,
    the provenance attributes, the radius grid of the paths and the per-snapshot job arguments."""

    def __init__(self, out: Path, params: dict | None, *, create: bool = True, samples: list[str] | None = None):
        from .dem.study import open_snapshots

        self.out = out
        unknown = sorted(set(params or {}) - set(DEFAULT_PARAMS))
        if unknown:  # a misspelt key would silently leave its default in force (and the products as they are)
            raise ValueError(f"params: unknown key(s) {', '.join(map(repr, unknown))}; the analyses take "
                             f"{', '.join(DEFAULT_PARAMS)}")
        self.params = {**DEFAULT_PARAMS, **(params or {})}
        self.snaps = snaps = open_snapshots(out, samples)
        self.boundary = snaps.attrs.get("boundary", "walls")
        self.params["periodic"] = self.boundary == "periodic"
        # analyses carry the LAMMPS version of the snapshots they were computed from
        self.attrs = provenance(self.params, lammps_version=snaps.attrs.get("lammps_version", "unknown"),
                                dem_config=snaps.attrs.get("config", "{}"), boundary=self.boundary)
        self.samples = [str(s) for s in snaps["sample"].values]
        self.strains = snaps["strain"].values
        self.ndir = out / "network"
        if create:
            self.ndir.mkdir(exist_ok=True)
        # the study's first sample (the preparation's order) sets the radius grid, also for a plan
        # of some samples only (EarlyAnalyses), so that both make the same products: the mean
        # radius of its first snapshot, or, while its test runs, of its prepared packing, whose
        # radii its snapshots carry unchanged (to the bit: written with 17 digits)
        self.rm0 = _first_mean_radius(out) if samples is not None else _mean_radius_at_start(snaps)
        self.radii_grid = np.round(np.arange(0, 0.605, 0.01), 10) * self.rm0  # one grid for the whole study

    def job_args(self, s: str, e: float) -> tuple:
        from .snapshots import select

        snap = select(self.snaps, sample=s, strain=float(e))
        return (self.ndir, _snap_key(s, float(e)), snap["position"].values, snap["radius"].values,
                snap["wall_position"].values.reshape(3, 2), self.params, self.radii_grid, self.attrs)

    def todo(self) -> list[tuple[str, float]]:
        """The (sample, strain) pairs whose network, flow or paths file is missing or was made
        from other inputs."""
        left = []
        for s in self.samples:
            for e in self.strains:
                _, key, pos, rad, box, params, grid, _ = self.job_args(s, float(e))
                digests = _snapshot_digests(pos, rad, box, params, grid)
                if not all(_current(self.ndir / f"{k}_{key}.nc", d, say=False)
                           for k, d in zip(("network", "flow", "paths"), digests)):
                    left.append((s, float(e)))
        return left

    def chains_digest(self) -> str:
        """Input digest of the study's chains: every snapshot variable and coordinate, and the
        chain angle (the autocorrelation's is this one's and its core fraction)."""
        sn = self.snaps
        names = [*sorted(sn.data_vars), *sorted(sn.coords)]
        return _product_digest("chains", *[x for v in names for x in (v, sn[v].values)], self.params["angle_deg"])

    def autocorr_digest(self, chains_digest: str) -> str:
        """Input digest of the study's autocorrelation: its chains' and its core fraction."""
        return _product_digest("autocorr", chains_digest, self.params["core_autocorr"])


def _sample_order(out: Path) -> list[str]:
    """The samples in the preparation's order (none without a ``preparation.nc``)."""
    if not (out / "preparation.nc").exists():
        return []
    with xr.open_dataset(out / "preparation.nc") as prep:
        return [str(s) for s in prep["sample"].values]


def _first_sample(out: Path) -> str | None:
    """The first sample of the preparation's order (None without a ``preparation.nc``)."""
    return (_sample_order(out) or [None])[0]


def _mean_radius_at_start(snaps: xr.Dataset) -> float:
    """Mean radius [m] of the first sample's first snapshot of ``snaps``."""
    from .snapshots import select

    return float(select(snaps, sample=str(snaps["sample"].values[0]),
                        strain=float(snaps["strain"].values[0]))["radius"].values.mean())


def _first_mean_radius(out: Path) -> float:
    """Mean radius [m] of the study's first sample: of its first snapshot where written, else of
    its prepared packing (``prepared_<name>.txt``, which its test starts from). ValueError where
    neither is there."""
    from .io import read_packing_text

    name = _first_sample(out)
    if name is None:
        raise ValueError(f"{out}: no preparation.nc, which names the study's first sample (it sets the radius grid)")
    snap, prep = out / f"snapshots_{name}.nc", out / f"prepared_{name}.txt"
    if snap.exists():
        return _mean_radius_at_start(xr.load_dataset(snap))
    if prep.exists():
        return float(read_packing_text(prep).radii.mean())
    raise ValueError(f"{out}: neither {snap.name} nor {prep.name} of the study's first sample, which sets the "
                     "radius grid, is written yet")


def analyse_snapshots(out: str | Path, samples: list[str], *, params: dict | None = None, stop=None) -> int:
    """The per-snapshot network, flow and paths products of ``samples`` only, where missing, the
    same files that :func:`analyse_study` makes (the radius grid is the whole study's: the first
    sample's snapshots must exist). ``stop``, an event (``threading.Event``,
    ``multiprocessing.Event``), ends it between two snapshots. Returns how many were computed."""
    plan = _Plan(Path(out), params, samples=samples)
    n = 0
    for s, e in plan.todo():
        if stop is not None and stop.is_set():
            break
        _snapshot_products(*plan.job_args(s, e))
        n += 1
    return n


class EarlyAnalyses:
    """The snapshots of samples whose triaxial test has ended, analysed on a core that the tests
    still running leave free (``run_all.py --cores N``: a sample with a slower test of its own
    runs on alone), in one background process; :meth:`stop` ends it after its current snapshot.
    :func:`analyse_study` afterwards finds those products and computes only the rest. The study's
    first sample sets the radius grid: while its test runs, through its prepared packing."""

    def __init__(self, out: str | Path, *, params: dict | None = None, progress=None):
        self.out, self.params, self.progress = Path(out), params, progress
        self.proc = None
        self.started: list[str] = []

    def offer(self, done: list[str], free_cores: int) -> None:
        """The tests of ``done`` have ended and ``free_cores`` cores are idle: start on their
        snapshots if nothing runs yet (one process)."""
        import multiprocessing as mp

        if self.proc is not None and not self.proc.is_alive():  # done with its samples: may take the new ones
            self.proc.join()
            self.proc = None
        order = _sample_order(self.out)
        first_ready = order and (order[0] in done or (self.out / f"prepared_{order[0]}.txt").exists())
        if free_cores < 1 or self.proc is not None or not first_ready or set(done) <= set(self.started):
            return
        ctx = mp.get_context("spawn")
        self._stop = ctx.Event()
        self.started = sorted(done, key=lambda s: order.index(s) if s in order else len(order))  # whichever ended first
        self.proc = ctx.Process(target=analyse_snapshots, args=(self.out, self.started),
                                kwargs={"params": self.params, "stop": self._stop}, daemon=True)
        self.proc.start()
        if self.progress:
            self.progress(f"analysing the snapshots of {', '.join(self.started)} on the free core while the other tests run")

    def stop(self) -> None:
        """End the background process after its current snapshot (its files are whole)."""
        if self.proc is None:
            return
        self._stop.set()
        self.proc.join()
        if self.progress:
            self.progress(f"early analyses of {', '.join(self.started)} stopped (exit {self.proc.exitcode})")
        self.proc = None


def analyses_left(out: str | Path, *, params: dict | None = None) -> dict[str, int]:
    """What :func:`analyse_study` would compute in a results directory: whether the chains and the
    autocorrelation are missing or were made from other inputs (1 or 0), and how many of the
    snapshots' network, flow and paths products are (``snapshots`` of ``of_snapshots``). Reads
    only; the snapshots of every sample must exist."""
    plan = _Plan(Path(out), params, create=False)
    d_chains = plan.chains_digest()
    return {"chains": int(not _current(plan.out / "chains.nc", d_chains, say=False)),
            "autocorr": int(not _current(plan.out / "autocorr.nc", plan.autocorr_digest(d_chains), say=False)),
            "snapshots": len(plan.todo()), "of_snapshots": len(plan.samples) * len(plan.strains)}


def analyse_share(out: str | Path, *, rank: int, n_ranks: int, params: dict | None = None, progress=None) -> int:
    """The per-snapshot network, flow and paths products of every ``n_ranks``-th snapshot, starting
    at the ``rank``-th, where missing: run on every MPI rank after the DEM (whose ranks would otherwise
    wait idle), so that :func:`analyse_study` finds them all. Returns how many were computed.

    Each rank writes its own files (atomically); the ranks need only see the same ``out``.
    """
    if not (0 <= rank < n_ranks):
        raise ValueError(f"rank = {rank} must be in [0, n_ranks = {n_ranks})")
    plan = _Plan(Path(out), params)
    # split the whole list, not the missing ones: the ranks start at different times, and a
    # file written by one rank must not shift the others' shares
    every = [(s, float(e)) for s in plan.samples for e in plan.strains]
    missing = set(plan.todo())
    mine = [job for job in every[rank::n_ranks] if job in missing]
    t0 = time.perf_counter()
    for k, (s, e) in enumerate(mine):
        _snapshot_products(*plan.job_args(s, e))
        if progress:
            el = time.perf_counter() - t0
            progress(f"network {s} {100 * e:.0f} % (rank {rank} of {n_ranks}): {k + 1}/{len(mine)}, "
                     f"ETA {el * (len(mine) - k - 1) / (k + 1):.0f} s")
    return len(mine)


def _chains_and_autocorr(plan: _Plan, timings: dict, paths: dict, progress) -> xr.Dataset:
    """The study's chains and autocorrelation products, each computed and written only where
    missing or made from other inputs; returns the chains and adds their timings and paths."""
    from .autocorr import autocorr_dataset
    from .chains import chains_dataset

    out, snaps, params, attrs = plan.out, plan.snaps, plan.params, plan.attrs
    p = out / "chains.nc"
    d_chains = plan.chains_digest()
    if not _current(p, d_chains):
        t = time.perf_counter()
        ch = chains_dataset(snaps, angle_deg=params["angle_deg"])
        ch.attrs.update(attrs, product="chains", input_digest=d_chains, method_version=_method_version("chains"))
        write_dataset(ch, p)
        timings["chains"] = time.perf_counter() - t
    chains = xr.load_dataset(p)
    paths["chains"] = p

    p = out / "autocorr.nc"
    d_ac = plan.autocorr_digest(d_chains)
    if not _current(p, d_ac):
        t = time.perf_counter()
        ac = autocorr_dataset(snaps, chains, core=params["core_autocorr"])
        ac.attrs.update(attrs, product="autocorr", input_digest=d_ac, method_version=_method_version("autocorr"))
        write_dataset(ac, p)
        timings["autocorr"] = time.perf_counter() - t
    paths["autocorr"] = p
    if progress:
        progress("chains and autocorrelation done")
    return chains


def analyse_study(out: str | Path, *, params: dict | None = None, progress=print, jobs: int = 1,
                  client=None) -> dict[str, Path]:
    """Run chains, autocorrelation, network, flow and paths on every snapshot in ``out``.

    ``jobs > 1`` computes the per-snapshot networks, flows and paths in that many worker
    processes; a dask ``distributed.Client`` given as ``client`` computes them on its cluster
    instead (its workers must see ``out``: they write the per-snapshot files); under MPI,
    :func:`analyse_share` on every rank first. Either way the results are the same files as a
    serial run's.
    """
    from .network import radius_pdfs

    if int(jobs) != jobs or jobs < 1:
        raise ValueError(f"jobs = {jobs!r} must be an integer >= 1")
    out = Path(out)
    plan = _Plan(out, params)
    params, attrs = plan.params, plan.attrs
    samples, strains, rm0 = plan.samples, plan.strains, plan.rm0
    job_args = plan.job_args
    timings: dict[str, float] = {}
    paths: dict[str, Path] = {}

    t_net = t_flow = t_paths = 0.0
    todo = plan.todo()
    with contextlib.ExitStack() as stack:
        futs = []
        if (jobs > 1 or client is not None) and len(todo) > 1:
            # the workers start on the snapshots' networks, flows and paths while this process
            # computes the chains and the autocorrelation, which need none of them
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            t0 = time.perf_counter()
            pool = (client.get_executor() if client is not None
                    else ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")))
            ex = stack.enter_context(pool)
            futs = [ex.submit(_snapshot_job, *job_args(s, e)) for s, e in todo]
            # on an error, the snapshots not yet started are dropped (before the pool's shutdown)
            stack.callback(lambda: [f.cancel() for f in futs])
        chains = _chains_and_autocorr(plan, timings, paths, progress)
        if futs:
            from concurrent.futures import as_completed

            early = sum(f.done() for f in futs)  # finished while the chains were computed: one line
            if progress and early:
                progress(f"networks {early}/{len(todo)} done during the chains, {time.perf_counter() - t0:.0f} s elapsed")
            for k, f in enumerate(as_completed(futs)):
                tn, tf, tp = f.result()
                t_net, t_flow, t_paths = t_net + tn, t_flow + tf, t_paths + tp
                if progress and k >= early:
                    el = time.perf_counter() - t0
                    progress(f"networks {k + 1}/{len(todo)}, {el:.0f} s elapsed, ETA {el * (len(todo) - k - 1) / (k + 1):.0f} s")
    pdf_rows, mean_rows = [], []
    t0, n_done = time.perf_counter(), 0
    for s in samples:
        prow, mrow = [], []
        for e in strains:
            net, fl, pa, (tn, tf, tp) = _snapshot_products(*job_args(s, e))
            t_net, t_flow, t_paths = t_net + tn, t_flow + tf, t_paths + tp
            rad = net["particle_radius"].values
            nonch = chains["chained"].sel(sample=s).sel(strain=e, method="nearest").values == 0
            prow.append(radius_pdfs(net, rad, non_chained=nonch))
            pa = pa.assign_coords(radius_normalized=("radius", pa["radius"].values / rm0))
            mrow.append(pa[["mean_travel_distance", "mean_travel_distance_normalized", "mean_tortuosity",
                            *[v for v in ("restricted_mean_travel_distance", "restricted_mean_travel_distance_normalized",
                                          "travel_beyond_horizon") if v in pa],
                            "percolating_fraction", "n_non_percolating", "moving_fraction", "arrest_radius"]]
                        .assign(permeability=xr.DataArray(float(fl["permeability"]),
                                                          attrs={"flow_axis": fl.attrs["axis"], "flow_dp": fl.attrs["dp"]})))
            n_done += 1
            if progress and (tn + tf + tp) > 0:
                el = time.perf_counter() - t0
                left = len(samples) * len(strains) - n_done
                progress(f"network {s} {100 * float(e):.0f} %: {tn + tf + tp:.1f} s, ETA {el * left / n_done:.0f} s")
        pdf_rows.append(xr.concat(prow, dim=xr.DataArray(strains, dims="strain", name="strain")))
        mean_rows.append(xr.concat(mrow, dim=xr.DataArray(strains, dims="strain", name="strain"), combine_attrs="override"))
        if progress:
            progress(f"analysed {s}")
    timings.update(network=t_net, flow=t_flow, paths=t_paths)
    stats = xr.concat(pdf_rows, dim=xr.DataArray(samples, dims="sample", name="sample"))
    stats.attrs.update(attrs, product="network")
    write_dataset(stats, out / "network_stats.nc")
    means = xr.concat(mean_rows, dim=xr.DataArray(samples, dims="sample", name="sample"), combine_attrs="override")
    means.attrs = dict(attrs, product="paths")
    write_dataset(means, out / "paths.nc")
    paths.update(network_stats=out / "network_stats.nc", paths=out / "paths.nc")
    tfile = out / "analysis_timings.json"
    old = json.loads(tfile.read_text()) if tfile.exists() else {}
    old.update({k: v for k, v in timings.items() if v > 0})
    from .io import atomic_write_text

    atomic_write_text(tfile, json.dumps(old, indent=1))
    return paths


def figures(out: str | Path) -> list[Path]:
    """Every figure of the paper that the products support, from the files alone."""
    from .dem.study import open_macro

    out = Path(out)
    fdir = out / "figures"
    fdir.mkdir(exist_ok=True)
    made = []
    macro = open_macro(out)
    plotting.FOOTER = f"mesoscales: {BOUNDARY_LABEL.get(macro.attrs.get('boundary', 'walls'), 'walls')}"
    try:
        return _figures(out, fdir, made, macro)
    finally:
        plotting.FOOTER = None


BOUNDARY_LABEL = {"walls": "six servo walls (analyses in the core boxes)",
                  "periodic": "periodic cell, no walls (analyses over the whole cell)"}


def _figures(out: Path, fdir: Path, made: list, macro: xr.Dataset) -> list[Path]:
    from .dem.study import open_snapshots

    plotting.fig3(macro, fdir / "fig3_stress_strain.png")
    made.append(fdir / "fig3_stress_strain.png")
    chains = xr.load_dataset(out / "chains.nc")
    snaps = open_snapshots(out)
    last = str(chains["sample"].values[-1])
    plotting.fig4(snaps, chains, last, fdir / "fig4_chains.png")
    plotting.fig5(chains, macro, fdir / "fig5_chain_statistics.png")
    plotting.fig6(chains, fdir / "fig6_chained_radius_pdf.png")
    fig, ax = plotting.plt.subplots(figsize=(5, 4))
    plotting.plot_lifespan(chains, ax=ax)
    plotting._save(fig, fdir / "fig7_lifespan.png")
    ac = xr.load_dataset(out / "autocorr.nc")
    plotting.fig8(ac, last, fdir / "fig8_autocorrelation.png")
    plotting.fig9(ac, fdir / "fig9_autocorrelation_lengths.png")
    made += [fdir / f for f in ("fig4_chains.png", "fig5_chain_statistics.png", "fig6_chained_radius_pdf.png",
                                "fig7_lifespan.png", "fig8_autocorrelation.png", "fig9_autocorrelation_lengths.png")]
    strains = chains["strain"].values
    stats = xr.load_dataset(out / "network_stats.nc")
    pdfs = {str(s): [(float(e), stats.sel(sample=s, strain=e)) for e in strains] for s in stats["sample"].values}
    plotting.fig12(pdfs, fdir / "fig12_radius_pdfs.png")
    key = _snap_key(last, float(strains[0]))
    net = xr.load_dataset(out / "network" / f"network_{key}.nc")
    plotting.fig11(net, fdir / "fig11_constrictions.png")
    fl = xr.load_dataset(out / "network" / f"flow_{key}.nc")
    pa = xr.load_dataset(out / "network" / f"paths_{key}.nc")
    plotting.fig14(net, pa, fl["pore_pressure"].values, np.asarray(net.attrs["box"]), path=fdir / "fig14_paths.png",
                   flow=fl)
    means = xr.load_dataset(out / "paths.nc")
    pb = {str(s): [(float(e), means.sel(sample=s, strain=e)) for e in strains] for s in means["sample"].values}
    plotting.fig15(pb, fdir / "fig15_travel_distance.png", min_paths=MIN_PATHS)
    fig, ax = plotting.plt.subplots(figsize=(6, 5))
    plotting.plot_pressure_slice(net, fl, ax=ax)
    plotting._save(fig, fdir / "pressure_slice.png")
    # how much the chain definition matters (design.md section 2): quasi-linear vs branching, 30/45/60 deg
    from .chains import chains_dataset

    variants = {}
    for branching in (False, True):
        for ang in (30.0, 45.0, 60.0):
            lab = f"{'branching' if branching else 'quasi-linear'} {ang:g} deg"
            variants[lab] = chains_dataset(snaps, angle_deg=ang, branching=branching)
    fig, ax = plotting.plt.subplots(figsize=(6, 4.5))
    plotting.plot_chain_definitions(variants, ax=ax)
    plotting._save(fig, fdir / "chain_definitions.png")
    made += [fdir / "pressure_slice.png", fdir / "chain_definitions.png"]
    made += [fdir / f for f in ("fig11_constrictions.png", "fig12_radius_pdfs.png", "fig14_paths.png", "fig15_travel_distance.png")]
    return made


def summary(out: str | Path) -> dict:
    """Key numbers of the study next to the paper's (design.md section 7)."""
    from .paths import cutoff_radius

    out = Path(out)
    chains = xr.load_dataset(out / "chains.nc")
    ac = xr.load_dataset(out / "autocorr.nc")
    means = xr.load_dataset(out / "paths.nc")
    stats = xr.load_dataset(out / "network_stats.nc")
    res = {}
    from .network import radius_modes

    modes = radius_modes(stats).isel(strain=0)
    for s in chains["sample"].values:
        s = str(s)
        cf = chains["chained_fraction"].sel(sample=s).values
        L = ac["autocorrelation_length_normalized"].sel(sample=s, phase="chained")
        ok = ac["fit_ok"].sel(sample=s, phase="chained")
        m = means.sel(sample=s)
        D = m["mean_travel_distance_normalized"].isel(strain=0).values
        if "n_non_percolating" in m:  # means over fewer than MIN_PATHS paths are noise: left out
            D = np.where(m["n_non_percolating"].isel(strain=0).values >= MIN_PATHS, D, np.nan)
        res[s] = {
            "chained_fraction_start": float(cf[0]), "chained_fraction_end": float(cf[-1]),
            "L_prime_chained_start": [float(v) for v in L.isel(strain=0).values],
            "L_prime_chained_end": [float(v) for v in L.isel(strain=-1).values],
            # a fit flagged in autocorr (residual too large, no decay: fit_ok 0) is marked in the report
            "L_prime_chained_fit_ok_start": [bool(v) for v in ok.isel(strain=0).values],
            "L_prime_chained_fit_ok_end": [bool(v) for v in ok.isel(strain=-1).values],
            "pore_mode": float(modes.sel(sample=s, quantity="pore")),
            "constriction_mode": float(modes.sel(sample=s, quantity="constriction")),
            "arrest_radius_start": float(m["arrest_radius"].isel(strain=0)) / float(chains["radius"].sel(sample=s).isel(strain=0).mean()),
            # the radius above which a particle travels on average less than one mean radius
            "transport_cutoff_start": (cutoff_radius(m["radius_normalized"].values,
                                                     m["restricted_mean_travel_distance_normalized"].isel(strain=0).values)
                                       if "restricted_mean_travel_distance_normalized" in m else float("nan")),
            "max_mean_travel_start": float(np.nanmax(D)) if np.isfinite(D).any() else float("nan"),
            "max_mean_travel_radius_start": float(m["radius_normalized"].values[int(np.nanargmax(D))]) if np.isfinite(D).any() else float("nan"),
            "restricted_mean_travel_03_start": (float(np.interp(0.3, m["radius_normalized"].values,
                                                             m["restricted_mean_travel_distance_normalized"].isel(strain=0).values))
                                                if "restricted_mean_travel_distance_normalized" in m else float("nan")),
            # the flow's apparent permeability [m2] (a study's paths.nc of before 2026-12-24 has none: nan)
            "permeability_start": float(m["permeability"].isel(strain=0)) if "permeability" in m else float("nan"),
            "permeability_end": float(m["permeability"].isel(strain=-1)) if "permeability" in m else float("nan"),
            "rev_size_chained_start": [float(v) for v in (ac["rev_size"].sel(sample=s, phase="chained").isel(strain=0).values
                                                          / float(ac.attrs.get("r_mean", 1.0)))],
        }
        # transport length over detachment length, per particle radius (the paper: up to ~10)
        Lm = float(np.nanmean(L.isel(strain=0).values))
        rn = m["radius_normalized"].values
        res[s]["scale_separation_start"] = {f"{r:.1f}": float(np.interp(r, rn, D) / Lm) if np.isfinite(Lm) else float("nan")
                                            for r in SEPARATION_RADII}
    return res


def _radius_words(r: float, grid_max: float) -> str:
    """A radius / r_mean for the report: '> grid_max' for inf (beyond the radius grid)."""
    return f"> {grid_max:.2f}" if r == np.inf else f"{r:.2f}"


def _ratio_cell(x: float) -> str:
    """A scale-separation ratio for the report: '-' where D-bar is not estimated (nan: too few
    paths stop inside the core), else one decimal."""
    return f"{x:.1f}" if np.isfinite(x) else "-"


def _scale_separation_lines(s: dict[str, dict]) -> list[str]:
    """The report's table of D-bar(r) / L' per sample (from :func:`summary`), with the '-' footnote
    only where a cell is '-'."""
    radii = [f"{r:.1f}" for r in SEPARATION_RADII]  # summary's keys
    lines = ["## Scale separation: transport length D-bar(r) over detachment length L' (chained, mean of x, y, z), at 0 %", "",
             "The paper: the transport length is up to about ten times the detachment one.", "",
             "| sample | " + " | ".join(f"r = {r} r_mean" for r in radii) + " | REV box (D^2 = 1e-4), chained [r_mean] |",
             "|---|---|---|---|---|---|---|---|"]
    unestimated = False
    for name, v in s.items():
        cells = [_ratio_cell(v["scale_separation_start"][k]) for k in radii]
        unestimated |= "-" in cells
        lines.append(f"| {name} | " + " | ".join(cells) + " | " + " x ".join(f"{x:.0f}" for x in v["rev_size_chained_start"]) + " |")
    lines.append("")
    if unestimated:
        lines += [f"'-': fewer than {MIN_PATHS} paths stop inside the core at that radius (nearly all of them cross it), "
                  "so D-bar is not estimated there; the Kaplan-Meier mean above counts those paths.", ""]
    return lines


def _permeability_lines(s: dict[str, dict], out: Path) -> list[str]:
    """The report's table of the flows' apparent permeability per sample at 0 % and at the end
    (none for a summary without it: a study analysed before 2026-12-24)."""
    if not any(np.isfinite(v.get("permeability_start", np.nan)) for v in s.values()):
        return []
    with xr.open_dataset(out / "paths.nc") as pa:
        end = float(pa["strain"].values[-1])
        axis, dp = pa["permeability"].attrs.get("flow_axis", "?"), pa["permeability"].attrs.get("flow_dp", float("nan"))
    lines = [f"## Permeability (the flow along {axis}, {dp:g} Pa across)", "",
             f"| sample | k at 0 % [m2] | k at {100 * end:.0f} % [m2] |", "|---|---|---|"]
    lines += [f"| {name} | {v['permeability_start']:.3g} | {v['permeability_end']:.3g} |" for name, v in s.items()]
    return lines + ["", "Apparent Darcy permeability k = Q mu L / (A dp) of the whole box (walled: within 5 % of "
                    "YADE's FlowEngine on the same packings from 2,000 spheres on, README 'The flow against YADE').", ""]


def _triaxial_lines(out: Path) -> list[str]:
    """The report's table of how each sample's test ran (its own config: samples may have keys of
    their own, ``triaxial_by_sample``), from its ``macro_<name>.nc``."""
    from .dem.study import _ordered

    rows = []
    for f in _ordered(out, "macro"):
        with xr.open_dataset(f) as m:
            t = json.loads(m.attrs.get("config", "{}")).get("triaxial", {})
            rate = m["axial_strain_rate"].values[0] if "axial_strain_rate" in m else np.array([np.nan])
            rate = rate[np.isfinite(rate) & (rate > 0)]
            wall, steps = m.attrs.get("dem_wall_time_s"), m.attrs.get("dem_steps")
            name = str(m["sample"].values[0])
        span = "-" if not rate.size else (f"{rate.min():.4g}" if np.isclose(rate.min(), rate.max(), rtol=1e-6)
                                          else f"{rate.min():.4g}-{rate.max():.4g}")
        wall = "-" if wall is None else f"{float(wall) / 60:.1f} min"
        rows.append(f"| {name} | {t.get('rate_control', '-')} | {span} | {t.get('mass_scaling', '-')} | "
                    f"{'-' if steps is None else steps} | {wall} |")
    if not rows:
        return []
    return ["## Triaxial tests", "", "Each sample's test as it ran (the axial strain rate over its records).", "",
            "| sample | rate control | axial strain rate [1/s] | density scaling | steps | DEM wall time |",
            "|---|---|---|---|---|---|", *rows, ""]


def _mean_sd_cell(v: np.ndarray, ok: np.ndarray | None = None) -> str:
    """'mean +- sd' over realizations, NaNs left out (sd NaN below two values; the spread of
    infinite arrest radii is NaN too); with ``ok``, the values it flags False (an autocorrelation
    fit flagged by autocorr: no length) are left out and counted."""
    ok = np.ones(v.shape, bool) if ok is None else np.asarray(ok, bool)
    v = np.where(ok, v, np.nan)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # nothing left to average: nan
        mean, sd = np.nanmean(v), (np.nanstd(v, ddof=1) if np.isfinite(v).sum() > 1 else float("nan"))
    return f"{mean:.3g} +- {sd:.2g}" + ("" if ok.all() else f" ({int((~ok).sum())} flagged fits left out)")


def _lengths(v: dict, at: str) -> str:
    """The summary's L'_x, L'_y, L'_z at ``at`` ("start" or "end"), a flagged fit marked \\*."""
    ok = v.get(f"L_prime_chained_fit_ok_{at}", [True] * 3)  # summaries of before the flags: unmarked
    return ", ".join(f"{x:.2f}" + ("" if good else "\\*") for x, good in zip(v[f"L_prime_chained_{at}"], ok))


def _figure_order(f: Path) -> tuple:
    """The paper's figures by number (fig3 ... fig15, not the text order fig11 ... fig9), then the others by name."""
    m = re.match(r"fig(\d+)_", f.name)
    return (0, int(m.group(1)), f.name) if m else (1, 0, f.name)


def report(out: str | Path) -> Path:
    """``report.md``: the figures and a table of our numbers next to the paper's."""
    out = Path(out)
    s = summary(out)
    figs = sorted((out / "figures").glob("*.png"), key=_figure_order)
    with xr.open_dataset(out / "chains.nc") as ch:
        boundary = ch.attrs.get("boundary", "walls")
    with xr.open_dataset(out / "paths.nc") as pa:
        grid_max = float(pa["radius_normalized"].values.max())
    lines = ["# mesoscales study report", "", f"Results directory: `{out}`", "",
             f"Boundary: **{boundary}**: {BOUNDARY_LABEL.get(boundary, boundary)}.", "",
             "## Key numbers (ours vs the paper, design.md section 7)", "",
             "| sample | chained fraction 0 % / end (paper 23-31 % / 24-25 %) | L'/r_mean chained (x, y, z) at 0 % / end (paper 3, 3, 4) "
             "| pore / constriction mode (paper 0.5 / 0.2-0.25) | no transport above r/r_mean (paper ~0.5): travel < 1 r_mean / "
             "no pore passes | max D-bar/r_mean (paper ~25) "
             "| KM E[min(D, 20 r_mean)]/r_mean at r = 0.3 r_mean |",
             "|---|---|---|---|---|---|---|"]
    for name, v in s.items():
        lines.append(
            f"| {name} | {100 * v['chained_fraction_start']:.1f} % / {100 * v['chained_fraction_end']:.1f} % | "
            f"{_lengths(v, 'start')} / {_lengths(v, 'end')} | "
            f"{v['pore_mode']:.2f} / {v['constriction_mode']:.2f} | {_radius_words(v['transport_cutoff_start'], grid_max)} / "
            f"{_radius_words(v['arrest_radius_start'], grid_max)} | {_ratio_cell(v['max_mean_travel_start'])} | "
            f"{v['restricted_mean_travel_03_start']:.1f} |")
    if any(not all(v.get(f"L_prime_chained_fit_ok_{at}", [True])) for v in s.values() for at in ("start", "end")):
        lines += ["", "\\* a flagged fit (autocorr.nc `fit_ok` = 0: the autocorrelation does not decay like exp(-h/L) "
                  "within the core, rms residual >= 0.05): not a length to compare."]
    lines += ["", "D-bar is the mean over the paths that stop inside the core (periodic: before the cap), so it depends on "
              "where the censoring happens; the Kaplan-Meier restricted mean E[min(D, H)] counts the censored paths "
              "too and is comparable across samples and boundary modes. No transport above: the radius where "
              "E[min(D, 20 r_mean)] drops below one mean radius (about one pore-to-pore step: "
              "the links between core pores are 0.98 r_mean long on average in the paper's medium sample; "
              "mesoscales.paths.cutoff_radius), and the one above which no core pore lets a particle move at all "
              f"(the paths' arrest_radius; '> {grid_max:.2f}': beyond the radius grid).", "", ("Small samples (the `ci` and `quick` presets) are dominated by their wall layers: compare with the paper "
                   "only at paper scale." if boundary == "walls" else
                   "Periodic cell: every pore is a start, and a path that travels 3 cell lengths along the flow is capped "
                   "there and, like a percolating one in a walled sample, left out of D-bar."), "",
              *_scale_separation_lines(s), *_permeability_lines(s, out)]
    if (out / "preparation.nc").exists():
        with xr.open_dataset(out / "preparation.nc") as prep:
            lines += ["## Preparation", "", "| sample | target e | box e reached | core e | friction at target | reached |",
                      "|---|---|---|---|---|---|"]
            for k, name in enumerate(prep["sample"].values):
                ok = int(prep["target_reached"].values[k]) if "target_reached" in prep else 1
                lines.append(f"| {name} | {float(prep['target_void_ratio'][k]):.3f} | {float(prep['void_ratio'][k]):.4f} | "
                             f"{float(prep['core_void_ratio'][k]):.4f} | {float(prep['friction_at_target'][k]):.3g} | "
                             f"{'yes' if ok else 'NO: out of reach, nearest state kept'} |")
            lines.append("")
    lines += _triaxial_lines(out)
    lines += ["## Figures", ""]
    lines += [f"![{f.stem}](figures/{f.name})" for f in figs]
    from .io import atomic_write_text

    p = out / "report.md"
    atomic_write_text(p, "\n".join(lines) + "\n")
    atomic_write_text(out / "summary.json", json.dumps(s, indent=1))
    return p


def realization_report(out: str | Path) -> Path:
    """``report.md`` of a study with several realizations (``realization_<k>/``): the key numbers
    as mean +- standard deviation over realizations, and four figures with +- one standard
    deviation bands, so that a difference between samples or strains can be told from noise."""
    from .io import atomic_write_text
    from .results import open_study, realization_dirs

    out = Path(out)
    reals = realization_dirs(out)
    if not reals:
        raise FileNotFoundError(f"no realization_<k> directories in {out}")
    tree = open_study(out, snapshots=False)
    fdir = out / "figures"
    fdir.mkdir(exist_ok=True)
    fig, axs = plotting.plt.subplots(2, 2, figsize=(11, 8))
    macro = tree["macro"].to_dataset()
    # records of different realizations end at slightly different strains: put them on one grid
    grid = np.linspace(0, float(macro["axial_strain"].max()), 101)
    q = np.stack([[np.interp(grid, macro["axial_strain"].sel(sample=s, realization=k).dropna("record").values,
                             macro["deviatoric_stress"].sel(sample=s, realization=k).dropna("record").values)
                   for s in macro["sample"].values] for k in macro["realization"].values])
    qd = xr.DataArray(q, dims=("realization", "sample", "strain"), coords={"sample": macro["sample"].values})
    for k, s in enumerate(qd["sample"].values):
        plotting.band(axs[0, 0], grid * 100, qd.sel(sample=s) / 1e3, color=plotting._color(str(s), k), label=str(s))
    axs[0, 0].set_xlabel(r"$|\varepsilon_{zz}|$ [%]")
    axs[0, 0].set_ylabel("q [kPa]")
    axs[0, 0].legend()
    axs[0, 0].grid(alpha=0.3)
    tree["chains"].to_dataset().meso.plot(ax=axs[0, 1])
    tree["autocorr"].to_dataset().meso.plot(ax=axs[1, 0], axis="z")
    tree["paths"].to_dataset().meso.plot(ax=axs[1, 1])
    fig.suptitle(f"{len(reals)} realizations: mean and +- one standard deviation")
    fig.tight_layout()
    plotting._save(fig, fdir / "realizations.png")
    sums = [json.loads((d / "summary.json").read_text()) for d in reals]
    keys = [("chained_fraction_start", 100, "chained fraction at 0 % [%]"),
            ("chained_fraction_end", 100, "chained fraction at the end [%]"),
            ("pore_mode", 1, "pore radius mode / r_mean"), ("constriction_mode", 1, "constriction radius mode / r_mean"),
            ("transport_cutoff_start", 1, "no transport above r / r_mean (travel < 1 r_mean)"),
            ("arrest_radius_start", 1, "no pore passes r / r_mean"), ("max_mean_travel_start", 1, "max D-bar / r_mean"),
            ("permeability_start", 1, "permeability at 0 % [m2]"), ("permeability_end", 1, "permeability at the end [m2]")]
    names = list(sums[0])
    lines = ["# mesoscales study report: realizations", "", f"Results directory: `{out}`; {len(reals)} realizations "
             f"({', '.join(d.name for d in reals)}), each with its own report.", "",
             "## Key numbers, mean +- standard deviation over realizations", "",
             "| quantity | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for key, f, lab in keys:
        cells = []
        for n in names:
            cells.append(_mean_sd_cell(np.array([s[n].get(key, np.nan) for s in sums], float) * f))  # nan: an older summary
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    for ax_i, ax_n in enumerate("xyz"):
        cells = []
        for n in names:
            v = np.array([s[n]["L_prime_chained_start"][ax_i] for s in sums], float)
            ok = np.array([s[n].get("L_prime_chained_fit_ok_start", [True] * 3)[ax_i] for s in sums], bool)
            cells.append(_mean_sd_cell(v, ok))
        lines.append(f"| L'_{ax_n} / r_mean, chained, 0 % | " + " | ".join(cells) + " |")
    lines += ["", "## Figures", "", "![realizations](figures/realizations.png)", ""]
    p = out / "report.md"
    atomic_write_text(p, "\n".join(lines) + "\n")
    return p
