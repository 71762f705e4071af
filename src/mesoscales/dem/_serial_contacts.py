"""Exact pair contacts of an MPI run, recomputed in a serial LAMMPS from a restart file.

Under ``mpiexec -n N``, ``compute pair/local`` misreports the forces of pairs that straddle two
ranks' subdomains (tangential and damping parts: about 7 % of the contacts of a 216-sphere
sample on 2 ranks differed by up to 5 % of the largest tangential force), although the dynamics
are right. For a snapshot, rank 0 therefore starts this module as a serial process on the
restart file of that instant; it rebuilds the engine exactly as a resumed run does (same pair
coefficients, contact history restored) and writes the serial contact table.

    python -m mesoscales.dem._serial_contacts RESTART PARAMS.json OUT.npz
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

# launcher variables that would make the child join (or wait for) the parent's MPI job
_MPI_ENV_PREFIXES = ("PMI_", "PMIX_", "HYDI_", "HYDRA_", "MPI_LOCAL", "OMPI_", "MPIR_")


def serial_environment() -> dict[str, str]:
    """This process's environment without the MPI launcher's variables."""
    return {k: v for k, v in os.environ.items() if not k.startswith(_MPI_ENV_PREFIXES)}


def main(argv: list[str]) -> int:
    from ..config import MaterialConfig
    from .engine import Engine, PeriodicEngine, WallState

    restart, params_path, out = argv
    with open(params_path) as fh:
        p = json.load(fh)
    cls = PeriodicEngine if p.get("periodic") else Engine
    eng = cls.from_restart(restart, MaterialConfig(**p["material"]), p["density"], edges=np.array(p["edges"]),
                              walls=WallState(np.array(p["walls_lo"]), np.array(p["walls_hi"])),
                              friction=p["friction"], scale=p["scale"], dt=p["dt"], skin=p["skin"],
                              wall_init=np.array(p["wall_init"]), time=p["time"], steps=p["steps"])
    try:
        if eng.nprocs != 1:
            raise RuntimeError("the serial contact process joined an MPI job")
        pc = eng.pair_contacts()
    finally:
        eng.close()
    tmp = out + ".tmp.npz"
    np.savez(tmp, **pc)
    os.replace(tmp, out)
    return 0


if __name__ == "__main__":  # pragma: no cover - run as a subprocess by Engine.exact_pair_contacts
    sys.exit(main(sys.argv[1:]))
