"""The linear contact law on binned radii.

LAMMPS has no radius-proportional linear law, so radii are binned into ``n_types`` log-spaced
atom types and each type pair (I, J) gets ``k_n = 2 E r_I r_J / (r_I + r_J)`` from the bins'
geometric-centre radii (``pair_style granular``, ``hooke`` + ``linear_history``). The binning error
against the exact law is returned by :func:`binning_error` and written to every run's log.
"""
from __future__ import annotations

import numpy as np

from .._portable import geomspace


def bin_edges(r_lo: float, r_hi: float, n_types: int) -> np.ndarray:
    """Log-spaced bin edges of shape (n_types + 1,) spanning [r_lo, r_hi] (slightly widened)."""
    return geomspace(r_lo * (1 - 1e-9), r_hi * (1 + 1e-9), n_types + 1)


def assign_types(radii: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """1-based atom type of each radius (ndarray of shape (n,), int)."""
    t = np.searchsorted(edges, radii, side="right")
    return np.clip(t, 1, len(edges) - 1).astype(np.int64)


def representative_radii(edges: np.ndarray) -> np.ndarray:
    """Geometric centre of each bin, shape (n_types,)."""
    return np.sqrt(edges[:-1] * edges[1:])


def normal_stiffness(r1, r2, young_modulus: float):
    """Exact law k_n = 2 E r1 r2 / (r1 + r2) [N/m]; for a wall pass r2 = inf (gives 2 E r1)."""
    r1 = np.asarray(r1, float)
    r2 = np.asarray(r2, float)
    with np.errstate(invalid="ignore"):
        k = np.where(np.isinf(r2), 2 * young_modulus * r1, 2 * young_modulus * r1 * r2 / (r1 + r2))
    return k


def binning_error(r_i: np.ndarray, r_j: np.ndarray, edges: np.ndarray, young_modulus: float) -> dict[str, float]:
    """Relative error k_n(binned) / k_n(exact) - 1 over the given contacts: rms, p95, max of |error|."""
    rep = representative_radii(edges)
    ti = assign_types(r_i, edges) - 1
    tj = assign_types(r_j, edges) - 1
    err = normal_stiffness(rep[ti], rep[tj], young_modulus) / normal_stiffness(r_i, r_j, young_modulus) - 1
    a = np.abs(err)
    if a.size == 0:
        return {"rms": 0.0, "p95": 0.0, "max": 0.0}
    return {"rms": float(np.sqrt((err**2).mean())), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def pair_coeff_commands(rep: np.ndarray, *, young_modulus: float, stiffness_ratio: float, friction: float,
                        restitution: float, tangential_damping: float, rolling_friction: float = 0.0,
                        rolling_stiffness_ratio: float = 0.42) -> list[str]:
    """``pair_coeff`` lines for every type pair (I <= J); ``tangential_damping`` is the ratio of the
    tangential to the normal viscous damping coefficient (``linear_history``'s x_gamma_t).
    ``rolling_friction`` > 0 appends ``rolling sds k_r 0 mu_r`` with k_r = ``rolling_stiffness_ratio`` k_n
    (a rolling resistance, no rolling dashpot); 0 leaves the lines without it."""
    out = []
    n = rep.shape[0]
    for a in range(n):
        for b in range(a, n):
            kn = float(normal_stiffness(rep[a], rep[b], young_modulus))
            kt = stiffness_ratio * kn
            line = (f"pair_coeff {a + 1} {b + 1} hooke {kn:.10g} {restitution:.6g} tangential linear_history "
                    f"{kt:.10g} {tangential_damping:.6g} {friction:.10g} damping coeff_restitution limit_damping")
            if rolling_friction > 0:
                line += f" rolling sds {rolling_stiffness_ratio * kn:.10g} 0 {rolling_friction:.10g}"
            out.append(line)
    return out


def material_pair_coeffs(rep: np.ndarray, mat, friction: float) -> list[str]:
    """:func:`pair_coeff_commands` for every type pair with ``mat``'s (a
    :class:`~mesoscales.config.MaterialConfig`) contact law at the sliding ``friction``
    coefficient (the preparation lowers it from tan(``friction_deg``))."""
    return pair_coeff_commands(rep, young_modulus=mat.young_modulus, stiffness_ratio=mat.stiffness_ratio,
                               friction=friction, restitution=mat.restitution,
                               tangential_damping=mat.tangential_damping, rolling_friction=mat.rolling_friction,
                               rolling_stiffness_ratio=mat.rolling_stiffness_ratio)
