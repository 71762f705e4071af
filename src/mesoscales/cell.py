"""Geometry of a periodic cell ``box = [[xlo, xhi], [ylo, yhi], [zlo, zhi]]``: wrapping positions
into it, minimum images and the 27 cell shifts of the first image layer. Shared by the DEM (the
periodic engine) and the analyses."""
from __future__ import annotations

import numpy as np

SHIFTS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], np.int64)
"""The 27 cell shifts (-1, 0, 1)^3, shape (27, 3)."""


def lengths(box: np.ndarray) -> np.ndarray:
    """Edge lengths of the cell, shape (3,) [m]."""
    box = np.asarray(box, float).reshape(3, 2)
    return box[:, 1] - box[:, 0]


def wrap(positions: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Positions folded into [lo, hi) on every axis, shape (n, 3) [m]."""
    box = np.asarray(box, float).reshape(3, 2)
    lo, hi = box[:, 0], box[:, 1]
    pos = lo + np.mod(np.asarray(positions, float) - lo, hi - lo)
    return np.where(pos >= hi, lo, pos)  # lo + mod can round up to the upper face


def minimum_image(d: np.ndarray, edge: np.ndarray) -> np.ndarray:
    """Vectors ``d`` of shape (k, 3) folded to their minimum image in a cell of edges ``edge``."""
    return d - edge * np.round(d / edge)
