"""Legacy-VTK (ASCII POLYDATA) export, readable by ParaView and OVITO: points, optional lines,
point and cell scalars."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import __version__
from .io import InputError, atomic_write_text


def _rows(values: np.ndarray, fmt: str) -> str:
    """The rows of a 2-D array, ``fmt`` per value and a space between, one line each (one C-level
    format call, not a Python loop over the rows)."""
    n, k = values.shape
    return ((" ".join([fmt] * k) + "\n") * n) % tuple(values.ravel().tolist()) if n else ""


def write_polydata(path: str | Path, points: np.ndarray, *, lines: np.ndarray | None = None,
                   point_data: dict[str, np.ndarray] | None = None, cell_data: dict[str, np.ndarray] | None = None,
                   title: str | None = None) -> Path:
    """Write a legacy-VTK POLYDATA file (ASCII), atomically.

    Parameters
    ----------
    path : path
        The ``.vtk`` file.
    points : ndarray of shape (n_point, 3)
        Coordinates [m] (e.g. the particle centres, or the pore positions).
    lines : ndarray of shape (n_line, 2), optional
        Index pairs into ``points`` (chain links, constrictions).
    point_data : dict of ndarray of shape (n_point,), optional
        Scalar fields on the points (NaN is written as ``nan``, which VTK reads as NaN).
    cell_data : dict of ndarray of shape (n_line,), optional
        Scalar fields on the lines.
    title : str, optional
        The header line (cut to the format's 256 characters); default ``mesoscales <version>``.

    Every point that no line uses is written as a vertex cell, so that it shows (as a point, or
    a glyph sized by ``radius``) next to the lines. VTK orders the cells vertices first, then
    lines; ``cell_data`` is written in that order, NaN on the vertices.
    """
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(f"points: shape {points.shape}, expected (n_point, 3)")
    n = points.shape[0]
    lines = np.zeros((0, 2), np.int64) if lines is None else np.asarray(lines, np.int64).reshape(-1, 2)
    m = lines.shape[0]
    if m and (lines.min() < 0 or lines.max() >= n):
        raise InputError(f"lines: indices in [{lines.min()}, {lines.max()}], points are 0..{n - 1}")
    fields = {"point_data": (point_data or {}, n), "cell_data": (cell_data or {}, m)}
    for kind, (data, size) in fields.items():
        for name, vals in data.items():
            if np.shape(vals) != (size,):
                raise InputError(f"{kind}[{name!r}]: shape {np.shape(vals)}, expected ({size},)")
            if not name or any(c.isspace() for c in name):
                raise InputError(f"{kind}: name {name!r} must be non-empty, without spaces")
    on_line = np.zeros(n, bool)
    on_line[lines.ravel()] = True
    verts = np.flatnonzero(~on_line)
    title = f"mesoscales {__version__}" if title is None else title
    parts = ["# vtk DataFile Version 3.0\n", title.replace("\n", " ")[:255] + "\n", "ASCII\n", "DATASET POLYDATA\n",
             f"POINTS {n} double\n", _rows(points, "%.9g")]
    if verts.size:
        parts += [f"VERTICES {verts.size} {2 * verts.size}\n", _rows(np.stack([np.ones_like(verts), verts], 1), "%d")]
    if m:
        parts += [f"LINES {m} {3 * m}\n", _rows(np.column_stack([np.full(m, 2), lines]), "%d")]
    if point_data:
        parts.append(f"POINT_DATA {n}\n")
        for name, vals in point_data.items():
            parts += [f"SCALARS {name} double 1\n", "LOOKUP_TABLE default\n", _rows(np.asarray(vals, float)[:, None], "%.9g")]
    if cell_data and m:
        parts.append(f"CELL_DATA {verts.size + m}\n")
        for name, vals in cell_data.items():
            v = np.concatenate([np.full(verts.size, np.nan), np.asarray(vals, float)])
            parts += [f"SCALARS {name} double 1\n", "LOOKUP_TABLE default\n", _rows(v[:, None], "%.9g")]
    path = Path(path)
    atomic_write_text(path, "".join(parts))
    return path

