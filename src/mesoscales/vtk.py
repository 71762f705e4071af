"""Legacy-VTK (ASCII POLYDATA) export, readable by ParaView and OVITO: points, optional lines,
point and cell scalars."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .io import atomic_write_text


def write_polydata(path: str | Path, points: np.ndarray, *, lines: np.ndarray | None = None,
                   point_data: dict[str, np.ndarray] | None = None, cell_data: dict[str, np.ndarray] | None = None,
                   title: str = "mesoscales") -> Path:
    """Write points (n, 3), lines (m, 2) as index pairs, and scalar fields (atomically).

    ``cell_data`` arrays have one value per line; points with no line are written as vertices so
    that they show up, and cell data then covers the vertices first (filled with NaN).
    """
    points = np.asarray(points, float)
    n = points.shape[0]
    out = ["# vtk DataFile Version 3.0", title[:250], "ASCII", "DATASET POLYDATA", f"POINTS {n} double"]
    out += [" ".join(f"{v:.9g}" for v in p) for p in points]
    m = 0 if lines is None else int(len(lines))
    if m:
        out.append(f"LINES {m} {3 * m}")
        out += [f"2 {a} {b}" for a, b in np.asarray(lines, np.int64)]
    else:
        out.append(f"VERTICES {n} {2 * n}")
        out += [f"1 {k}" for k in range(n)]
    if point_data:
        out.append(f"POINT_DATA {n}")
        for name, vals in point_data.items():
            out += [f"SCALARS {name} double 1", "LOOKUP_TABLE default"]
            out += [f"{v:.9g}" for v in np.asarray(vals, float)]
    if cell_data and m:
        out.append(f"CELL_DATA {m}")
        for name, vals in cell_data.items():
            out += [f"SCALARS {name} double 1", "LOOKUP_TABLE default"]
            out += [f"{v:.9g}" for v in np.asarray(vals, float)]
    path = Path(path)
    atomic_write_text(path, "\n".join(out) + "\n")
    return path


def read_polydata_points(path: str | Path) -> tuple[np.ndarray, int]:
    """Points and line count of a file written by :func:`write_polydata` (used by the tests)."""
    lines = Path(path).read_text().splitlines()
    k = next(i for i, s in enumerate(lines) if s.startswith("POINTS"))
    n = int(lines[k].split()[1])
    pts = np.array([[float(v) for v in s.split()] for s in lines[k + 1:k + 1 + n]])
    nl = next((int(s.split()[1]) for s in lines if s.startswith("LINES")), 0)
    return pts, nl
