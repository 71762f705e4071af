"""The only place that imports the ``lammps`` Python module.

The pinned wheel ``lammps==2024.8.29.3.0`` bundles its own MPICH (in ``lammps.libs``) and
imports as is. The newer ``2025.7.22.x`` wheels link ``libmpi.so.12`` from the separate ``mpich``
wheel, which the loader does not find in-process; :func:`_preload_mpi` makes either work by
preloading it from ``sys.prefix/lib`` with RTLD_GLOBAL when it is there - but only for a wheel
without its own MPI: preloading the ``mpich`` wheel's library next to the bundled one (as when
``mpich`` is installed for its ``mpiexec``) mixes two MPI libraries, and LAMMPS then ran out of
memory in the first ``run``.
"""
from __future__ import annotations

import ctypes
import os
import sys
from functools import lru_cache


class LammpsUnavailable(RuntimeError):
    """The LAMMPS Python module cannot be imported."""


def _bundles_mpi() -> bool:
    """Whether the installed lammps wheel carries its own libmpi (in ``lammps.libs``)."""
    import importlib.util

    spec = importlib.util.find_spec("lammps")
    if spec is None or not spec.submodule_search_locations:
        return False
    libs = os.path.join(os.path.dirname(list(spec.submodule_search_locations)[0]), "lammps.libs")
    return os.path.isdir(libs) and any(f.startswith("libmpi") for f in os.listdir(libs))


def _preload_mpi() -> None:
    if _bundles_mpi():
        return
    for lib in ("libmpi.so.12", "libmpi.so"):
        path = os.path.join(sys.prefix, "lib", lib)
        if os.path.exists(path):
            try:
                ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            except OSError:
                pass
            return


def world() -> tuple[int, int]:
    """(rank, size) of this process in its MPI job, from the launcher's environment (MPICH's
    Hydra and PMI-based launchers, Open MPI); (0, 1) when not started by an MPI launcher. Known
    before LAMMPS starts, so that only rank 0 writes files and prints."""
    for r, s in (("PMI_RANK", "PMI_SIZE"), ("OMPI_COMM_WORLD_RANK", "OMPI_COMM_WORLD_SIZE")):
        if r in os.environ and s in os.environ:
            return int(os.environ[r]), int(os.environ[s])
    return 0, 1


def is_root() -> bool:
    """True in a serial run and on MPI rank 0."""
    return world()[0] == 0


@lru_cache(maxsize=1)
def _sync_instance():
    """A one-atom LAMMPS instance whose gathers serve as an MPI barrier."""
    lmp = open_lammps()
    lmp.commands_list(["units lj", "atom_style atomic", "region b block 0 1 0 1 0 1", "create_box 1 b",
                       "create_atoms 1 single 0.5 0.5 0.5", "mass 1 1.0"])
    return lmp


def barrier() -> None:
    """Wait for every MPI rank (no-op in a serial run). Every rank must call it equally often;
    under mpiexec a rank that exits ends the others, so ranks that finish early wait here."""
    if world()[1] > 1:
        _sync_instance().gather_atoms("x", 1, 3)


def end_ranks(code: int) -> int:
    """The exit status of a command, under ``mpiexec`` after ending this rank cleanly.

    Serial: returns ``code``. Under an MPI launcher the ranks never called ``MPI_Finalize``
    (the wheel does not at exit), and MPICH's Hydra ends the whole job with SIGKILL when a rank
    exits without it: the rank that tore its interpreter down first killed the slower one after
    the last barrier, so a finished run could end with status 9 (seen once under load, every
    product written). Here every rank flushes its output, finalizes MPI (collective: they leave
    together) and exits at once with ``code``, without the interpreter's teardown (after
    ``MPI_Finalize`` no LAMMPS instance may be closed). Call it only with every file closed and
    every LAMMPS instance but the barrier's done with.
    """
    if world()[1] <= 1:
        return code
    import logging

    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    _sync_instance().finalize()
    os._exit(code)


def abort_ranks(code: int) -> None:
    """End the whole MPI job from this rank alone, with exit status ``code`` (serial: exit).

    For an error that one rank finds while the others wait at a :func:`barrier`: this rank joins
    MPI (the barrier's collective start, which the waiting ranks are inside), then exits without
    ``MPI_Finalize``, and the launcher ends the others (MPICH's Hydra does; see :func:`end_ranks`).
    A rank that exited before joining MPI would leave them waiting for it forever.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    if world()[1] > 1:
        _sync_instance()
    os._exit(code)


@lru_cache(maxsize=1)
def module():
    """The imported ``lammps`` package."""
    _preload_mpi()
    try:
        import lammps  # noqa: PLC0415
    except ImportError as exc:  # pragma: no cover - exercised by CI's install
        raise LammpsUnavailable(f"cannot import the LAMMPS Python module: {exc}; install with 'pip install lammps'") from exc
    return lammps


def open_lammps(*, log: str | None = None, extra_args: tuple[str, ...] = ()):
    """A quiet LAMMPS instance (``-log none -screen none -nocite``)."""
    lmp_mod = module()
    args = ["-log", log or "none", "-screen", "none", "-nocite", *extra_args]
    return lmp_mod.lammps(cmdargs=args)


def constants():
    """The style/type constants of the module as a simple namespace."""
    m = module()
    from types import SimpleNamespace

    return SimpleNamespace(
        STYLE_GLOBAL=m.LMP_STYLE_GLOBAL, STYLE_ATOM=m.LMP_STYLE_ATOM, STYLE_LOCAL=m.LMP_STYLE_LOCAL,
        TYPE_SCALAR=m.LMP_TYPE_SCALAR, TYPE_VECTOR=m.LMP_TYPE_VECTOR, TYPE_ARRAY=m.LMP_TYPE_ARRAY,
        SIZE_ROWS=m.LMP_SIZE_ROWS,
    )


@lru_cache(maxsize=1)
def version() -> str:
    """LAMMPS version as ``YYYYMMDD`` plus the wheel version (cached). The first call opens a
    LAMMPS instance, which under MPI is a collective call: make it on every rank."""
    lmp = open_lammps()
    try:
        v = str(lmp.version())
    finally:
        lmp.close()
    try:
        from importlib.metadata import version as _pkgver

        return f"{v} (wheel {_pkgver('lammps')})"
    except Exception:  # pragma: no cover
        return v
