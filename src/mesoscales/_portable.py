"""Arithmetic that gives the same bits on every CPU, for the numbers the DEM receives.

numpy picks its float64 kernels for ``power`` (``x**3`` included), ``exp``, ``log``, ``log10``,
``cbrt`` and the trigonometric functions at run time from the CPU's instruction sets: on hosts with
AVX-512 (most Intel Xeons of the last years) they are Intel's SVML kernels, elsewhere (AMD Zen 2/3,
ARM) the C library's. The two differ by one unit in the last place on some inputs. A granular packing
amplifies such a difference chaotically: a mass one ulp off ends in another packing (another void
ratio, another stress-strain curve), so the same seed gave other samples on other machines.

Everything here uses only the operations IEEE 754 rounds exactly (+, -, *, /, sqrt, which numpy's
vector kernels compute bit for bit as scalar code does) on arrays, and the C library (Python's
``math``) on a handful of scalars. ``tests/test_portable.py`` checks that the DEM's inputs are
made of these operations only, and that they do not change when numpy's run-time dispatch is
turned off.
"""
from __future__ import annotations

import math

import numpy as np


def cube(x):
    """x * x * x, elementwise, without numpy's dispatched ``power`` kernel.

    Parameters
    ----------
    x : float or ndarray

    Returns
    -------
    float or ndarray of the shape of ``x``
    """
    return x * x * x


def geomspace(start: float, stop: float, num: int) -> np.ndarray:
    """``num`` geometrically spaced values from ``start`` to ``stop`` (both included, both > 0),
    each computed in scalar double precision by the C library; shape (num,)."""
    if not (start > 0 and stop > 0):
        raise ValueError(f"geomspace needs start > 0 and stop > 0, got {start!r}, {stop!r}")
    if num < 2:
        raise ValueError(f"geomspace needs num >= 2, got {num!r}")
    a, b = math.log(float(start)), math.log(float(stop))
    out = [math.exp(a + (b - a) * k / (num - 1)) for k in range(num)]
    out[0], out[-1] = float(start), float(stop)
    return np.array(out)


def sphere_volumes(radii: np.ndarray) -> np.ndarray:
    """4/3 pi r^3 of each sphere [m3], shape of ``radii``."""
    return 4.0 / 3.0 * math.pi * cube(np.asanyarray(radii, float))
