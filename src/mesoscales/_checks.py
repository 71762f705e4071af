"""Checks of the plain arrays that the analyses take from any DEM code (a packing, its box, a
contact list): one ``ValueError`` naming the parameter and what is wrong with it, instead of a
broadcast error, an ``IndexError`` or a ``LinAlgError`` deep inside, or a silent NaN. Each is
one pass over the arrays, and one sort of the contact pairs (a 10,000-sphere snapshot's ~25,000
contacts: about 3 ms)."""
from __future__ import annotations

import numpy as np


def _first(bad: np.ndarray) -> str:
    k = np.flatnonzero(bad)
    return f"{k[0]}" + (f" (and {k.size - 1} more)" if k.size > 1 else "")


def packing(positions, radii) -> tuple[np.ndarray, np.ndarray]:
    """``positions`` (n, 3) and ``radii`` (n,) as float arrays: finite centres, finite radii > 0.

    Raises
    ------
    ValueError naming the parameter, its first bad row and how many more there are.
    """
    p = np.asarray(positions, float)
    r = np.asarray(radii, float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions has shape {p.shape}: must be (n, 3), one centre per row [m]")
    if r.shape != (p.shape[0],):
        raise ValueError(f"radii has shape {r.shape}: must be ({p.shape[0]},), one per row of positions [m]")
    bad = ~np.isfinite(p).all(1)
    if bad.any():
        raise ValueError(f"positions: row {_first(bad)} is not finite")
    bad = ~(np.isfinite(r) & (r > 0))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"radii: row {_first(bad)} is {float(r[k])!r}: every radius must be finite and > 0 [m]")
    return p, r


def box(b, *, what: str = "box", centres: np.ndarray | None = None) -> np.ndarray:
    """``b`` as a float array of shape (3, 2), ``[[xlo, xhi], [ylo, yhi], [zlo, zhi]]``, finite,
    with hi > lo on every axis; with ``centres`` (checked positions, (n, 3)), walls that hold
    every sphere centre (a sphere touching a wall has its centre inside: a box beside the packing
    gave a network without a core pore, silently). Not for a periodic cell, whose spheres may be
    given unwrapped, nor for the autocorrelation's window, into which spheres beyond it may cut."""
    a = np.asarray(b, float)
    if a.shape != (3, 2):
        raise ValueError(f"{what} has shape {a.shape}: must be (3, 2), [[xlo, xhi], [ylo, yhi], [zlo, zhi]] [m]")
    if not (np.isfinite(a).all() and (a[:, 1] > a[:, 0]).all()):
        raise ValueError(f"{what} = {a.tolist()}: must be finite, with hi > lo on every axis [m]")
    if centres is not None:
        bad = ((centres < a[:, 0]) | (centres > a[:, 1])).any(1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"positions: row {_first(bad)} at {centres[k].tolist()} lies outside the {what} {a.tolist()}: "
                             f"the walls must hold every sphere centre (for a periodic cell, say periodic)")
    return a


def first_duplicate(n: int, i: np.ndarray, j: np.ndarray) -> tuple[int, int, str] | None:
    """The first pair that a contact list of ``n`` particles names twice: its two rows and the
    rest of the error message ("both join ..."), or None. Two spheres touch once, and a sphere touches a
    wall (j < 0) once: a list with both the i-j and the j-i row of each contact, as some exports
    write them, would count each force twice in the stresses and break the chains (two aligned
    "contacts" on one side of a sphere), silently."""
    if i.size < 2:
        return None
    w = int(max(-j.min(), 0))  # walls j = -1 .. -w
    a = np.where(j >= 0, np.minimum(i, j), i)
    b = np.where(j >= 0, np.maximum(i, j), j) + w
    key = a * (n + w) + b  # n < 3e9 keeps this inside int64
    order = np.argsort(key, kind="stable")
    same = np.flatnonzero(key[order][1:] == key[order][:-1])
    if not same.size:
        return None
    r0, r1 = (int(x) for x in order[[same[0], same[0] + 1]])
    what = f"particles {a[r0]} and {b[r0] - w}" if j[r0] >= 0 else f"particle {i[r0]} and wall {j[r0]}"
    return r0, r1, (f"both join {what}" + (f" ({same.size - 1} more such pairs)" if same.size > 1 else "")
                    + ": list each contact once (not both its i-j and j-i rows)")


def contacts(n: int, i, j, *, walls: bool = True, **vectors) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """A contact list of ``n`` particles: ``i``, ``j`` integer arrays of one length with
    0 <= i < n, i != j and 0 <= j < n (or j < 0, a wall, where ``walls``), and each of
    ``vectors`` (a name: an array of shape (n_contact, 3), or None) finite.

    Returns ``i``, ``j`` as int64 and the vectors as float arrays (None kept).
    """
    i = np.asarray(i)
    j = np.asarray(j)
    for name, a in (("i", i), ("j", j)):
        if a.ndim != 1:
            raise ValueError(f"{name} has shape {a.shape}: must be (n_contact,)")
        if a.dtype.kind not in "iu" and not (a.size == 0 or (a.dtype.kind == "f" and np.all(a == np.round(a)))):
            raise ValueError(f"{name} has dtype {a.dtype}: must hold particle indices (integers)")
    if i.shape != j.shape:
        raise ValueError(f"i has {i.size} contacts and j {j.size}: must be as many")
    i = i.astype(np.int64)
    j = j.astype(np.int64)
    bad = (i < 0) | (i >= n)
    if bad.any():
        raise ValueError(f"i: contact {_first(bad)} names particle {i[bad][0]}: must be in [0, {n})")
    bad = (j >= n) | ((j < 0) if not walls else False)
    if bad.any():
        allowed = f"[0, {n})" + (" or < 0 (a wall)" if walls else "")
        raise ValueError(f"j: contact {_first(bad)} names particle {j[bad][0]}: must be in {allowed}")
    bad = i == j
    if bad.any():
        raise ValueError(f"contact {_first(bad)} joins particle {i[bad][0]} to itself")
    dup = first_duplicate(n, i, j)
    if dup:
        raise ValueError(f"contacts {dup[0]} and {dup[1]} {dup[2]}")
    out = {}
    for name, a in vectors.items():
        if a is None:
            out[name] = None
            continue
        a = np.asarray(a, float)
        if a.shape != (i.size, 3):
            raise ValueError(f"{name} has shape {a.shape}: must be ({i.size}, 3), one row per contact")
        bad = ~np.isfinite(a).all(1)
        if bad.any():
            raise ValueError(f"{name}: contact {_first(bad)} is not finite")
        out[name] = a
    return i, j, out


def ragged_starts(counts: np.ndarray, n_rows: int, *, count: str, table: str, advice: str) -> np.ndarray:
    """Start row of each cell of a CF contiguous ragged table, rows in C order of ``counts``.

    Raises ``ValueError`` where the counts do not add up to the table's ``n_rows``: xarray's
    ``.sel``/``.isel`` along the counts' dimensions leave the table (which has none of them)
    whole, and the offsets of what is left would point into other cells' rows.
    """
    flat = np.asarray(counts).ravel()
    if int(flat.sum()) != n_rows:
        raise ValueError(f"{count} sums to {int(flat.sum())} {table}, but the table has {n_rows}: a .sel/.isel "
                         f"along sample or strain keeps every snapshot's {table}; {advice}")
    return np.concatenate([[0], np.cumsum(flat)[:-1]]).reshape(np.shape(counts)).astype(np.int64)
