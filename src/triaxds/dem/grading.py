"""Truncated Talbot gradings for DEM specimens (paper Eqs. 1-2; REFERENCE.md §1).

A DEM specimen cannot follow F(d) = (d/d_M)^alpha down to d = 0, so the mass distribution is truncated at
d_min and renormalised:

    F(d) = (d^alpha - d_min^alpha) / (d_M^alpha - d_min^alpha),   d_min <= d <= d_M.

The number density of spheres is then n(d) ~ F'(d) / d^3 ~ d^(alpha - 4), whose cumulative number
fraction G(d) = (d^b - d_min^b) / (d_M^b - d_min^b), b = alpha - 3 (log-uniform when b = 0), is
inverted at stratified quantiles (i + 1/2)/N: a specimen of N spheres reproduces F(d) without sampling
noise.  Cu = 1 (alpha = infinity) is a monodisperse specimen of diameter d_M.

(Kept here because triaxds.grading did not exist when the DEM runner was written; the lead may merge.)
"""

from __future__ import annotations

import math

import numpy as np


def alpha_from_cu(cu: float) -> float:
    """Talbot exponent from the nominal uniformity coefficient, alpha = ln 6 / ln Cu (Eq. 2) [-]."""
    if cu <= 1.0:
        return math.inf
    return math.log(6.0) / math.log(cu)


def talbot_diameters(n: int, alpha: float, d_max: float, d_min: float) -> np.ndarray:
    """N diameters [same unit as d_max] of a Talbot grading truncated at d_min, largest first.

    Stratified inversion of the number distribution G(d) (module docstring).
    """
    n = int(n)
    if not math.isfinite(alpha) or d_min >= d_max:
        return np.full(n, float(d_max))
    u = (np.arange(n) + 0.5) / n
    b = alpha - 3.0
    if abs(b) < 1e-9:
        d = d_min * (d_max / d_min) ** u
    else:
        d = (d_min ** b + u * (d_max ** b - d_min ** b)) ** (1.0 / b)
    return np.sort(d)[::-1]


def mass_passing(d: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Mass fraction of the spheres ``d`` finer than each of ``sizes`` (spheres: mass ~ d^3)."""
    d = np.sort(np.asarray(d, dtype=float))
    m = np.cumsum(d ** 3)
    m = m / m[-1]
    return np.interp(sizes, d, m, left=0.0, right=1.0)


def characteristic_size(d: np.ndarray, fraction: float) -> float:
    """d_X: the size with a mass fraction ``fraction`` finer (linear between the sorted spheres)."""
    d = np.sort(np.asarray(d, dtype=float))
    m = np.cumsum(d ** 3)
    m = m / m[-1]
    # mass fraction at the centre of each sphere's mass step, so a monodisperse set gives d_X = d
    mc = m - 0.5 * d ** 3 / np.sum(d ** 3)
    return float(np.interp(fraction, mc, d))


def measured_cu(d: np.ndarray) -> float:
    """Uniformity coefficient Cu = d60 / d10 of a set of spheres (mass basis) [-]."""
    return characteristic_size(d, 0.6) / characteristic_size(d, 0.1)


def d_min_for(alpha: float, d_max: float, mass_cut: float, ratio_max: float) -> float:
    """Truncation size: cut the finest ``mass_cut`` of the untruncated Talbot mass, but no finer than
    d_max / ratio_max:  d_min = d_max max(mass_cut^(1/alpha), 1/ratio_max)."""
    if not math.isfinite(alpha):
        return float(d_max)
    return float(d_max * max(mass_cut ** (1.0 / alpha), 1.0 / ratio_max))
