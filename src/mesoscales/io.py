"""Reading and writing: plain-text packings and contacts (the interchange formats for other DEM
codes), atomic netCDF writes with provenance, and snapshot look-ups."""
from __future__ import annotations

import json
import os
import re
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from . import __version__, _checks, schema


class InputError(ValueError):
    """A user-supplied file or argument is malformed; the message is one line naming the place."""


@dataclass(frozen=True)
class Packing:
    """A sphere packing.

    Attributes
    ----------
    positions : ndarray of shape (n_particle, 3)
        Centres [m].
    radii : ndarray of shape (n_particle,)
        Radii [m].
    box : ndarray of shape (3, 2) or None
        Wall planes ``[[xlo, xhi], [ylo, yhi], [zlo, zhi]]`` [m], if known.
    """

    positions: np.ndarray
    radii: np.ndarray
    box: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.radii.shape[0])

    @property
    def r_mean(self) -> float:
        return float(self.radii.mean())

    def bounding_box(self) -> np.ndarray:
        """The wall box if known, else the bounding box of the spheres."""
        if self.box is not None:
            return self.box
        lo = (self.positions - self.radii[:, None]).min(0)
        hi = (self.positions + self.radii[:, None]).max(0)
        return np.stack([lo, hi], axis=1)


def validate_packing(positions: np.ndarray, radii: np.ndarray, box: np.ndarray | None, *, source: str = "packing",
                     min_spheres: int = 4, row_offset: list[int] | None = None) -> None:
    """Raise :class:`InputError` naming the first bad row."""
    def row(k: int) -> str:
        return f"line {row_offset[k]}" if row_offset is not None else f"row {k}"

    n = radii.shape[0]
    if n < min_spheres:
        raise InputError(f"{source}: {n} spheres, at least {min_spheres} are needed")
    bad = ~np.isfinite(positions).all(1) | ~np.isfinite(radii)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"{source}: {row(k)}: non-finite value (NaN or inf)")
    bad = radii <= 0
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"{source}: {row(k)}: radius {radii[k]!r} must be > 0")
    if box is not None:
        if not (np.isfinite(box).all() and (box[:, 1] > box[:, 0]).all()):
            raise InputError(f"{source}: box {box.ravel().tolist()} must be finite with lo < hi on every axis")
        out = ((positions < box[:, 0]) | (positions > box[:, 1])).any(1)
        if out.any():
            k = int(np.flatnonzero(out)[0])
            raise InputError(f"{source}: {row(k)}: sphere centre {positions[k].tolist()} lies outside the box")


def read_packing_text(path: str | os.PathLike[str]) -> Packing:
    """Read the plain-text packing format: one sphere per row ``x y z r`` (SI, whitespace or comma
    separated), ``#`` comments, optional line ``# box xlo xhi ylo yhi zlo zhi``."""
    path = Path(path)
    rows: list[list[float]] = []
    lines: list[int] = []
    box = None
    with open(path) as fh:
        for lineno, line in enumerate(fh, 1):
            text = line.strip()
            if not text:
                continue
            if text.startswith("#"):
                words = text[1:].replace(",", " ").split()
                if words and words[0].lower() == "box":
                    try:
                        vals = [float(w) for w in words[1:]]
                    except ValueError:
                        raise InputError(f"{path}: line {lineno}: box line needs 6 numbers") from None
                    if len(vals) != 6:
                        raise InputError(f"{path}: line {lineno}: box line needs 6 numbers, got {len(vals)}")
                    box = np.array(vals, dtype=float).reshape(3, 2)
                continue
            text = text.split("#", 1)[0]
            words = text.replace(",", " ").split()
            if len(words) != 4:
                raise InputError(f"{path}: line {lineno}: expected 4 columns x y z r, got {len(words)}")
            try:
                rows.append([float(w) for w in words])
            except ValueError:
                raise InputError(f"{path}: line {lineno}: not a number in {text!r}") from None
            lines.append(lineno)
    arr = np.array(rows, dtype=float).reshape(-1, 4)
    validate_packing(arr[:, :3], arr[:, 3], box, source=str(path), row_offset=lines)
    return Packing(arr[:, :3].copy(), arr[:, 3].copy(), box)


def write_packing_text(path: str | os.PathLike[str], packing: Packing, *, header: str = "") -> None:
    """Write a packing in the plain-text format (atomically)."""
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    if packing.box is not None:
        lines.append("# box " + " ".join(f"{v:.17g}" for v in packing.box.ravel()))
    body = "\n".join(f"{x:.17g} {y:.17g} {z:.17g} {r:.17g}" for (x, y, z), r in zip(packing.positions, packing.radii))
    atomic_write_text(path, "\n".join(lines + [body]) + "\n")


def read_packing(path: str | os.PathLike[str], *, sample: str | None = None, strain: float | None = None) -> Packing:
    """Read a packing from a plain-text file or from a snapshot netCDF written by this project.

    For a snapshot file with several samples/strains, ``sample`` and ``strain`` select one
    (default: the first sample, the first strain).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.suffix in (".nc", ".nc4", ".netcdf"):
        with xr.open_dataset(path) as ds:
            snap = select_snapshot(ds, sample=sample, strain=strain)
            pos = snap["position"].values
            rad = snap["radius"].values
            wp = snap["wall_position"].values.reshape(3, 2)
        validate_packing(pos, rad, wp, source=str(path))
        return Packing(pos, rad, wp)
    return read_packing_text(path)


def select_snapshot(ds: xr.Dataset, *, sample: str | None = None, strain: float | None = None) -> xr.Dataset:
    """One snapshot (no ``sample``/``strain`` dims) of a snapshot dataset, with its contacts."""
    from .snapshots import select

    return select(ds, sample=sample, strain=strain)


def read_contacts_text(path: str | os.PathLike[str], packing: Packing) -> dict[str, np.ndarray]:
    """Read the plain-text contact format: one contact per row ``i j fx fy fz [cx cy cz]``.

    ``i``, ``j`` are 0-based rows of the packing, ``f`` the force on i exerted by j, ``c`` the
    contact point (default: on the line of centres inside the overlap, at distance r_i - delta/2
    from i). ``j = -1 .. -6`` are the walls xlo, xhi, ylo, yhi, zlo, zhi (contact point required).

    Returns
    -------
    dict with ``i``, ``j`` (n_contact,), ``force``, ``point`` (n_contact, 3).
    """
    path = Path(path)
    rows: list[list[float]] = []
    lines: list[int] = []
    with open(path) as fh:
        for lineno, line in enumerate(fh, 1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            words = text.replace(",", " ").split()
            if len(words) not in (5, 8):
                raise InputError(f"{path}: line {lineno}: expected 5 or 8 columns i j fx fy fz [cx cy cz], got {len(words)}")
            try:
                vals = [float(w) for w in words]
            except ValueError:
                raise InputError(f"{path}: line {lineno}: not a number in {text!r}") from None
            if vals[0] != int(vals[0]) or vals[1] != int(vals[1]):
                raise InputError(f"{path}: line {lineno}: i and j must be integers")
            vals += [np.nan] * (8 - len(vals))
            rows.append(vals)
            lines.append(lineno)
    arr = np.array(rows, dtype=float).reshape(-1, 8)
    i = arr[:, 0].astype(np.int64)
    j = arr[:, 1].astype(np.int64)
    n = packing.n
    bad = (i < 0) | (i >= n)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"{path}: line {lines[k]}: particle index i = {i[k]} outside 0..{n - 1}")
    bad = (j >= n) | (j < -6) | (j == i)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"{path}: line {lines[k]}: index j = {j[k]} must be 0..{n - 1} (not i) or -1..-6 for a wall")
    bad = ~np.isfinite(arr[:, 2:5]).all(1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"{path}: line {lines[k]}: non-finite force")
    dup = _checks.first_duplicate(n, i, j)
    if dup:
        raise InputError(f"{path}: lines {lines[dup[0]]} and {lines[dup[1]]} {dup[2]}")
    point = arr[:, 5:8].copy()
    missing = ~np.isfinite(point).all(1)
    bad = missing & (j < 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"{path}: line {lines[k]}: a wall contact needs its contact point cx cy cz")
    if missing.any():
        from .snapshots import centre_line_points

        m = np.flatnonzero(missing)
        xi = packing.positions[i[m]]
        point[m] = centre_line_points(packing.radii[i[m]], packing.radii[j[m]], xi, packing.positions[j[m]] - xi)
        bad = ~np.isfinite(point).all(1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"{path}: line {lines[k]}: spheres {i[k]} and {j[k]} have one centre: "
                             "no line of centres for the contact point (give cx cy cz)")
    return {"i": i, "j": j, "force": arr[:, 2:5].copy(), "point": point}


# ---------------------------------------------------------------------------------------------
# netCDF with provenance, written atomically

def provenance(config: Any = None, *, lammps_version: str | None = None, **extra: Any) -> dict[str, str]:
    """Global attributes every output carries: package and LAMMPS versions and the config (JSON)."""
    if hasattr(config, "to_json"):
        cfg = config.to_json()
    elif config is None:
        cfg = "{}"
    else:
        cfg = json.dumps(config, sort_keys=True, default=str)
    attrs = {
        "mesoscales_version": __version__,
        "config": cfg,
        "Conventions": "CF-1.8",
    }
    if lammps_version is not None:
        attrs["lammps_version"] = str(lammps_version)
    if isinstance(getattr(config, "boundary", None), str):
        attrs["boundary"] = config.boundary  # "walls" or "periodic": which cell produced the data
    attrs.update({k: (v if isinstance(v, str) else json.dumps(v, default=str)) for k, v in extra.items()})
    return attrs


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()  # this process's, read once (reading it means setting it)


def _publish(tmp: str, path: Path) -> None:
    """Rename the complete temporary file ``tmp`` to ``path``, with the permissions of a file
    created the usual way (mkstemp makes it 0600: products that the others of a group could not
    read)."""
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)
    except OSError:  # a file system without Unix modes (some network mounts): keep what it gives
        pass
    os.replace(tmp, path)


def _atomic_write(path: str | os.PathLike[str], write, nbytes: int) -> Path:
    """``write(fd, tmp)`` fills a temporary file next to ``path``, which is then renamed into
    place; on any failure the temporary goes, and a full file system (errno ENOSPC, or netCDF-C's
    "HDF error" with under :data:`DISK_FULL_BYTES` left) raises :class:`DiskFull` naming ``path``."""
    import errno

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        write(fd, tmp)
        _publish(tmp, path)
    except BaseException as exc:
        full = isinstance(exc, Exception) and not isinstance(exc, DiskFull) and (
            (isinstance(exc, OSError) and exc.errno == errno.ENOSPC) or _disk_full(path.parent))  # before the temporary goes
        if os.path.exists(tmp):
            os.unlink(tmp)
        if full:
            raise DiskFull.writing(path, nbytes) from exc
        raise
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file renamed into place); a full file
    system raises :class:`DiskFull` naming the file."""
    def write(fd, tmp):
        with os.fdopen(fd, "w") as fh:
            fh.write(text)

    _atomic_write(path, write, len(text.encode()))


def netcdf_encoding(ds: xr.Dataset) -> dict[str, dict]:
    """The netCDF encoding every writer uses: compression of the large integer arrays, and text
    stored as character arrays.

    Text variables (the ``sample`` names, ...) are written as ``char`` arrays with a length
    dimension instead of variable-length strings. xarray reads them back as the same strings, but
    netCDF-C/HDF5 (the netCDF4 1.7 wheels at least; Unidata/netcdf4-python#1444) crash the
    interpreter with a segmentation fault when a file with a variable-length string variable is
    opened again while it is open: e.g. a dataset held lazily with ``xr.open_dataset`` while
    ``mesoscales.open_study`` is run twice on its directory, as a notebook cell rerun does
    (tests/test_io.py).
    """
    # zlib 1 with the byte shuffle on every large integer array; floats are stored as they are.
    # The per-path tables of a 10,000-sphere snapshot: 52 MB raw, 37 MB so (written in 0.18 s),
    # 28 MB with the floats compressed too, which took 0.93 s: a fifth of a snapshot's
    # analyses for a quarter of the disk (measured 2026-12-17; the paper study's network/
    # directory is 3.2 GB so, 2.4 GB before)
    encoding: dict[str, dict] = {}
    for name, var in ds.variables.items():
        kind = var.dtype.kind
        if kind in "iu" and var.size > 1000:
            encoding[name] = {"zlib": True, "complevel": 1, "shuffle": True}
        elif kind in "US" or (kind == "O" and var.size > 0 and all(isinstance(v, (str, bytes)) for v in var.values.ravel())):
            encoding[name] = {"dtype": "S1"}
    return encoding


class ResultsBusy(RuntimeError):
    """Another run holds the lock of a results directory."""


LOCK_NAME = ".run_all.lock"
SAMPLE_LOCK_NAME = ".triaxial_{}.lock"  # one sample's triaxial test (``mesoscales triaxial``)


def _flock(path: Path, op: int):
    """``path`` opened and flocked with ``op`` (without blocking): the open file, or ``None`` where
    its file system has no locks. Raises BlockingIOError where another open file holds it."""
    import fcntl

    fh = open(path, "a+")
    try:
        fcntl.flock(fh, op | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        raise
    except OSError:  # ENOLCK / EOPNOTSUPP: a file system without locks
        fh.close()
        return None
    return fh


def _sign(fh) -> None:
    """Write who holds the lock of ``fh`` into it, for the message of a refused run (the lock
    holds without it)."""
    import socket

    try:
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} on {socket.gethostname()}, since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        fh.flush()
    except OSError:  # a full file system: the run says so at its first product
        pass


def _held(path: Path) -> str | None:
    """Who holds any lock of ``path`` (its text), or ``None`` where no process does."""
    import fcntl

    try:
        fh = open(path)
    except OSError:  # no lock file: no run has taken the lock there
        return None
    with fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return fh.read().strip() or "another process"
        except OSError:
            return None
        return None


class ResultsLock:
    """An exclusive lock of a results directory for the length of a run (``run_all.py``,
    ``mesoscales dem`` and ``mesoscales prepare`` take it), or of one sample in it
    (``mesoscales triaxial``).

    A second run in the same directory would resume the same tests at once, and its start would
    sweep the first one's temporary files (:func:`remove_stale_temporaries`). The lock is an
    ``flock`` on ``<out>/.run_all.lock``, which names its holder; the system drops it when the
    holder exits, killed or not, so no stale lock is left behind. A one-sample lock shares the
    directory's lock with the tests of other samples (they write other files: several
    ``mesoscales triaxial`` may run side by side in one directory) and holds
    ``<out>/.triaxial_<sample>.lock`` alone.
    """

    def __init__(self, *fhs):
        self._fhs = fhs

    @classmethod
    def acquire(cls, out: str | os.PathLike[str], *, sample: str | None = None) -> "ResultsLock | None":
        """The lock of ``out`` (an existing directory), or of its sample ``sample``; ``None`` where
        its file system has no locks. Raises :class:`ResultsBusy` naming the holder where another
        process has it (for a sample: a whole-directory run, or a test of the same sample)."""
        import fcntl

        out = Path(out)
        try:
            fh = _flock(out / LOCK_NAME, fcntl.LOCK_SH if sample else fcntl.LOCK_EX)
        except BlockingIOError:
            raise ResultsBusy(f"{out} is in use by another run ({cls.holder(out) or 'another process'}): "
                              "wait for it to end, or stop it") from None
        if fh is None:
            return None
        if sample is None:
            _sign(fh)
            return cls(fh)
        try:
            sfh = _flock(out / SAMPLE_LOCK_NAME.format(sample), fcntl.LOCK_EX)
        except BlockingIOError:
            fh.close()
            who = _held(out / SAMPLE_LOCK_NAME.format(sample)) or "another process"
            raise ResultsBusy(f"{out}: sample {sample!r} is in use by another run ({who}): wait for it to end, "
                              "or stop it") from None
        if sfh is None:
            fh.close()
            return None
        _sign(sfh)
        return cls(fh, sfh)

    @staticmethod
    def holder(out: str | os.PathLike[str]) -> str | None:
        """Who holds the lock of ``out`` (pid, host, since when; for tests of single samples, each
        of them), or ``None`` where no process does; creates nothing (``run_all.py --dry-run``
        asks)."""
        out = Path(out)
        whole = _held(out / LOCK_NAME)
        if whole is None:
            return None
        tests = [f"{f.name[len('.triaxial_'):-len('.lock')]}: {who}" for f in sorted(out.glob(SAMPLE_LOCK_NAME.format("*")))
                 if (who := _held(f)) is not None]
        if tests:  # the directory's lock is shared by these (its text names an earlier holder)
            return "mesoscales triaxial of " + "; ".join(tests)
        return whole

    def release(self) -> None:
        """Drop the lock (closing its files drops it)."""
        for fh in self._fhs:
            if not fh.closed:
                fh.close()

    def __enter__(self) -> "ResultsLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


# the temporary files of the atomic writers: ``.<name>.<8 characters of mkstemp>.tmp``
# (write_netcdf, atomic_write_text) and ``[.]<name>.tmp<pid>`` (the DEM's checkpoint JSON, and its
# snapshots before they went through write_netcdf)
_TEMPORARY = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$|^.+\.tmp(?P<pid>\d+)$")


def remove_stale_temporaries(out: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files that writers killed mid-write (SIGKILL, a lost node) left in the
    results directory ``out`` and the sub-directories they write into (``network/``,
    ``restart/<sample>/``, ``realization_<k>/...``; nothing deeper); returns them.

    A file of a process that still runs on this machine is kept. Call it only where nothing else
    writes into ``out`` (``run_all.py``, ``mesoscales dem`` and ``prepare`` do, under the
    directory's lock, before they start): the other temporary files
    have no owner to ask. A temporary of a paper-scale snapshot's paths is ~36 MB, and a killed
    run leaves one per worker.
    """
    out = Path(out)
    gone = []
    for f in (f for d in _writer_dirs(out) for f in d.glob("*tmp*")):
        m = _TEMPORARY.match(f.name)
        if m is None or not f.is_file():
            continue
        if m["pid"] is not None and _alive(int(m["pid"])):
            continue
        try:
            f.unlink()
        except FileNotFoundError:  # removed meanwhile
            continue
        gone.append(f)
    return gone


def _writer_dirs(out: Path) -> list[Path]:
    """The directories of a results directory that its writers write into: itself, ``network/``,
    ``figures/``, ``restart/`` and its per-sample directories, and the same in each
    ``realization_<k>/``; no deeper (an ``--out`` given as a project's or a home directory is
    not walked through)."""
    tops = [out] + sorted(out.glob("realization_*"))
    found = []
    for top in tops:
        found += [top, top / "network", top / "figures", top / "restart", *sorted((top / "restart").glob("*"))]
    return [d for d in found if d.is_dir()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def write_dataset(ds: xr.Dataset, path: str | os.PathLike[str], *, product: str | None = None) -> Path:
    """Validate ``ds`` against the schema and write it to netCDF atomically (temp file + rename)."""
    product = product or ds.attrs.get("product")
    if product is None:
        raise schema.SchemaError("dataset has no 'product' attribute")
    schema.annotate(ds, product)
    schema.validate(ds, product)
    return write_netcdf(ds, path)


def write_netcdf(ds: xr.Dataset, path: str | os.PathLike[str]) -> Path:
    """Write ``ds`` to netCDF atomically (a temporary file renamed into place) with
    :func:`netcdf_encoding`, unvalidated (:func:`write_dataset` validates first; the DEM's
    checkpoint snapshots are written so). A full file system raises :class:`DiskFull`; no
    partial file is left either way."""
    def write(fd, tmp):
        os.close(fd)
        ds.to_netcdf(tmp, engine="netcdf4", encoding=netcdf_encoding(ds))

    return _atomic_write(path, write, ds.nbytes)


class DiskFull(OSError):
    """A file could not be written because its file system is full (netCDF-C says only "NetCDF:
    HDF error"); ``strerror`` names the file, its size and the free space. A plain OSError
    (errno ENOSPC) otherwise, so that it pickles back from a worker process."""

    @classmethod
    def writing(cls, path: Path, nbytes: int) -> "DiskFull":
        import errno
        import shutil

        free = shutil.disk_usage(path.parent).free
        return cls(errno.ENOSPC, f"no space left on the file system of {path.parent} to write {path.name} "
                                 f"(up to {nbytes / 1e6:.0f} MB; {free / 1e6:.0f} MB free once its partial file "
                                 "was removed): free some and run again (what is written is kept)")


def disk_full_message(exc: BaseException) -> str | None:
    """The one line that says a file system is full, where ``exc`` is that error (a
    :class:`DiskFull`, or any OSError with errno ENOSPC, as Python's own writes raise); else None."""
    import errno

    if not isinstance(exc, OSError) or exc.errno != errno.ENOSPC:
        return None
    if isinstance(exc, DiskFull):
        return exc.strerror
    return f"no space left on the device of {exc.filename}: free some and run again (what is written is kept)" \
        if exc.filename else "no space left on a device: free some and run again (what is written is kept)"


DISK_FULL_BYTES = 1 << 20  # a file system with less free space than this after a failed write was full


def _disk_full(directory: Path) -> bool:
    import shutil

    try:
        return shutil.disk_usage(directory).free < DISK_FULL_BYTES
    except OSError:
        return False
