"""Grain-size distributions: the Talbot grading (paper Eqs. 1-2), sieve data and the grading index.

Talbot grading (Eq. 1): mass fraction passing F(d) = (d/d_M)^alpha, d_M the maximum size.
Coefficients (Eq. 2): Cu = d60/d10 = 6^(1/alpha), Cc = d30^2/(d10 d60) = 1.5^(1/alpha), both independent
of d_M; alpha = 3 - D with D the fractal dimension (D = 2.6 -> alpha = 0.4 -> Cu = 88.2).

From sieve data the characteristic sizes d10, d30, d50, d60 are interpolated linearly in log(d)
between sieve sizes (docs/science.md, "Grading").  Passing is a mass fraction in [0, 1] everywhere here.

A Talbot grading with alpha >= ~1 has no minimum size; a DEM specimen needs a truncation d_min:
:func:`talbot_sizes` samples the truncated grading F(d) = (d^alpha - d_min^alpha)/(d_M^alpha - d_min^alpha).
"""

from __future__ import annotations

import numpy as np

from .exceptions import FitError

ALPHA_LIM = 0.4  # limiting fractal grading: fractal dimension 2.6 (paper, Muir Wood et al. 2010)


# --------------------------------------------------------------------------------------------
# Talbot grading (Eqs. 1-2)
# --------------------------------------------------------------------------------------------
def talbot_passing(d, d_max, alpha):
    """Mass fraction passing of a Talbot grading, Eq. 1: F(d) = (d/d_M)^alpha, 1 above d_M  [1].

    Parameters
    ----------
    d : array_like
        Sizes [same length unit as ``d_max``].
    d_max : float
        Maximum size d_M.
    alpha : float
        Talbot exponent (> 0).
    """
    d = np.asarray(d, dtype=float)
    return np.clip(d / d_max, 0.0, 1.0) ** alpha


def cu_from_alpha(alpha):
    """Coefficient of uniformity of a Talbot grading, Eq. 2: Cu = 6^(1/alpha)  [1]."""
    return 6.0 ** (1.0 / np.asarray(alpha, dtype=float))


def alpha_from_cu(cu):
    """Talbot exponent from Cu (inverse of Eq. 2): alpha = ln 6 / ln Cu  [1]; inf for Cu = 1."""
    cu = np.asarray(cu, dtype=float)
    if np.any(cu < 1.0):
        raise FitError(f"Cu must be >= 1, got {cu}")
    with np.errstate(divide="ignore"):
        out = np.log(6.0) / np.log(cu)
    return out if out.ndim else float(out)


def cc_from_alpha(alpha):
    """Coefficient of curvature of a Talbot grading: Cc = d30^2/(d10 d60) = 1.5^(1/alpha)  [1]."""
    return 1.5 ** (1.0 / np.asarray(alpha, dtype=float))


def talbot_size(fraction, d_max, alpha):
    """Size at which a Talbot grading passes ``fraction``: d = d_M fraction^(1/alpha)."""
    return d_max * np.asarray(fraction, dtype=float) ** (1.0 / alpha)


def truncated_talbot_passing(d, d_max, d_min, alpha):
    """Truncated Talbot grading F(d) = (d^alpha - d_min^alpha)/(d_M^alpha - d_min^alpha) on [d_min, d_M]  [1]."""
    d = np.clip(np.asarray(d, dtype=float), d_min, d_max)
    return (d**alpha - d_min**alpha) / (d_max**alpha - d_min**alpha)


def truncated_talbot_size(fraction, d_max, d_min, alpha):
    """Inverse of :func:`truncated_talbot_passing`: d = (d_min^a + f (d_M^a - d_min^a))^(1/a)."""
    f = np.asarray(fraction, dtype=float)
    return (d_min**alpha + f * (d_max**alpha - d_min**alpha)) ** (1.0 / alpha)


# --------------------------------------------------------------------------------------------
# sieve data
# --------------------------------------------------------------------------------------------
def _sieve(sizes, passing):
    s = np.asarray(sizes, dtype=float).ravel()
    f = np.asarray(passing, dtype=float).ravel()
    if s.shape != f.shape:
        raise FitError(f"sizes ({s.size}) and passing ({f.size}) differ in length")
    ok = np.isfinite(s) & np.isfinite(f)
    s, f = s[ok], f[ok]
    if s.size < 2:
        raise FitError("at least two sieve points are needed")
    if np.any(s <= 0):
        raise FitError("sieve sizes must be positive")
    if np.any(f < -1e-9) or np.any(f > 1 + 1e-9):
        raise FitError(f"passing must be a fraction in [0, 1] (got {f.min():g}..{f.max():g}); divide % by 100")
    order = np.argsort(s, kind="stable")
    s, f = s[order], f[order]
    if np.any(np.diff(f) < -1e-9):
        raise FitError("passing must not decrease with size (cumulative distribution)")
    return s, np.clip(f, 0.0, 1.0)


def characteristic_size(sizes, passing, fraction):
    """Size d_X at which ``fraction`` of the mass passes, by linear interpolation in log(d).

    Returns NaN when ``fraction`` lies outside the range of the data (no extrapolation), e.g. d10 of
    a clay whose finest sieve still passes 15 %.
    """
    s, f = _sieve(sizes, passing)
    fraction = float(fraction)
    if fraction < f[0] or fraction > f[-1]:
        return float("nan")
    # first crossing: the smallest size that passes `fraction`
    j = int(np.searchsorted(f, fraction, side="left"))
    if j == 0:
        return float(s[0])
    f0, f1 = f[j - 1], f[j]
    if f1 == f0:
        return float(s[j])
    t = (fraction - f0) / (f1 - f0)
    return float(np.exp(np.log(s[j - 1]) + t * (np.log(s[j]) - np.log(s[j - 1]))))


def d10(sizes, passing):
    """d10 [size unit]: 10 % passing, log-linear interpolation."""
    return characteristic_size(sizes, passing, 0.10)


def d30(sizes, passing):
    """d30 [size unit]: 30 % passing, log-linear interpolation."""
    return characteristic_size(sizes, passing, 0.30)


def d50(sizes, passing):
    """d50 [size unit]: 50 % passing, log-linear interpolation."""
    return characteristic_size(sizes, passing, 0.50)


def d60(sizes, passing):
    """d60 [size unit]: 60 % passing, log-linear interpolation."""
    return characteristic_size(sizes, passing, 0.60)


def cu_cc(sizes, passing) -> tuple[float, float]:
    """Cu = d60/d10 and Cc = d30^2/(d10 d60) from sieve data (NaN where d10 is not bracketed)."""
    a, b, c = d10(sizes, passing), d30(sizes, passing), d60(sizes, passing)
    return c / a, b * b / (a * c)


def fit_talbot(sizes, passing) -> dict:
    """Fit a Talbot grading (Eq. 1) to sieve data.

    Least squares of ln F = alpha ln d - alpha ln d_M on the points with 0 < F < 1 (points at
    F = 1 lie above d_M and carry no information on the curve).

    Returns
    -------
    dict
        ``alpha``, ``alpha_err``, ``d_max``, ``d_max_err`` (one standard error, d_max in the size unit),
        ``cu`` (= 6^(1/alpha)), ``rmse`` (of F), ``n`` (points used).
    """
    s, f = _sieve(sizes, passing)
    m = (f > 0) & (f < 1)
    if m.sum() < 3:
        raise FitError(f"a Talbot fit needs at least 3 points with 0 < passing < 1, got {int(m.sum())}")
    x, y = np.log(s[m]), np.log(f[m])
    A = np.column_stack([x, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    alpha, b = coef
    if not alpha > 0:
        raise FitError(f"sieve data do not follow a Talbot grading (fitted alpha = {alpha:g})")
    resid = y - A @ coef
    dof = max(int(m.sum()) - 2, 1)
    cov = np.linalg.inv(A.T @ A) * float(resid @ resid) / dof
    ln_dm = -b / alpha
    # d ln d_M = -db/alpha + b dalpha/alpha^2
    g = np.array([b / alpha**2, -1.0 / alpha])
    ln_dm_err = float(np.sqrt(max(g @ cov @ g, 0.0)))
    d_max = float(np.exp(ln_dm))
    fit = talbot_passing(s[m], d_max, alpha)
    return {
        "alpha": float(alpha),
        "alpha_err": float(np.sqrt(max(cov[0, 0], 0.0))),
        "d_max": d_max,
        "d_max_err": d_max * ln_dm_err,
        "cu": float(cu_from_alpha(alpha)),
        "rmse": float(np.sqrt(np.mean((fit - f[m]) ** 2))),
        "n": int(m.sum()),
    }


# --------------------------------------------------------------------------------------------
# grading index (docs/science.md, "Grading index I_g")
# --------------------------------------------------------------------------------------------
def _talbot_log_area(alpha, size_ratio):
    """∫ F d(ln d) of a Talbot grading over [r d_M, d_M] = (1 - r^alpha)/alpha (r = 0: 1/alpha)."""
    if np.isinf(alpha):
        return 0.0
    return (1.0 - size_ratio**alpha) / alpha


def grading_index(cu=None, *, sizes=None, passing=None, alpha_lim: float = ALPHA_LIM, size_ratio: float | None = None):
    """Grading index I_g (Muir Wood et al. 2010; docs/science.md, "Grading index I_g").

    Definition: on a log(d) axis, I_g is the area between the current grading F(d) and the
    single-size grading (a step from 0 to 1 at d_M), divided by the same area for the limiting
    fractal grading F_lim(d) = (d/d_M)^alpha_lim (alpha_lim = 0.4, fractal dimension 2.6):

        I_g = ∫ F(d) d(ln d) / ∫ F_lim(d) d(ln d),   integrals over the same relative range [r d_M, d_M].

    - Talbot grading (``cu`` given): ∫ F d(ln d) = (1 - r^alpha)/alpha, so with the full range (r -> 0,
      ``size_ratio=None``) I_g = alpha_lim / alpha = alpha_lim ln Cu / ln 6; with ``size_ratio`` = r
      the finite-range ratio [(1 - r^alpha)/alpha] / [(1 - r^alpha_lim)/alpha_lim].
      Cu = 1 (single size) gives 0; Cu = 88.2 (alpha = alpha_lim) gives 1.
    - Sieve data (``sizes``, ``passing`` as fraction): d_M is the smallest size passing 100 % (the
      largest sieve otherwise), r = d_min/d_M with d_min the smallest sieve; the numerator is the
      exact integral of the log-linear interpolation of F (trapezoid in ln d), the denominator the
      closed form for the limiting grading over the same range.

    Returns
    -------
    float
        I_g [1].
    """
    if (cu is None) == (sizes is None):
        raise FitError("give either cu (Talbot grading) or sizes and passing (sieve data)")
    if cu is not None:
        alpha = alpha_from_cu(cu)
        if size_ratio is None:
            return float(alpha_lim / alpha) if np.isfinite(alpha) else 0.0
        return float(_talbot_log_area(alpha, size_ratio) / _talbot_log_area(alpha_lim, size_ratio))
    if passing is None:
        raise FitError("sieve data need both sizes and passing")
    s, f = _sieve(sizes, passing)
    full = np.flatnonzero(f >= 1.0 - 1e-12)
    top = int(full[0]) if full.size else s.size - 1
    s, f = s[: top + 1], f[: top + 1]
    d_max, d_min = s[-1], s[0]
    if d_min >= d_max:
        raise FitError("sieve data span no size range")
    x = np.log(s)
    num = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(x)))
    r = d_min / d_max
    return num / _talbot_log_area(alpha_lim, r)


# --------------------------------------------------------------------------------------------
# sampling particle diameters (DEM specimens)
# --------------------------------------------------------------------------------------------
def talbot_sizes(cu, d_max, d_min, n, seed=None) -> np.ndarray:
    """Draw ``n`` particle diameters from a truncated Talbot grading (by mass).

    The mass fraction passing is F(d) = (d^alpha - d_min^alpha)/(d_M^alpha - d_min^alpha) on
    [d_min, d_M], alpha = ln 6/ln Cu (Eq. 2).  Mass density alpha d^(alpha-1)/(...) divided by the
    particle mass ∝ d^3 gives the number density g(d) ∝ d^(alpha - 4), sampled by its inverse CDF:
    d = (d_min^k + U (d_M^k - d_min^k))^(1/k), k = alpha - 3 (log-uniform when k = 0).
    Cu = 1 gives n particles of size d_M.

    Parameters
    ----------
    cu : float
        Coefficient of uniformity of the (untruncated) Talbot grading.
    d_max, d_min : float
        Truncation sizes (0 < d_min < d_max) [length unit of the result].
    n : int
        Number of particles.
    seed : int or numpy Generator, optional

    Returns
    -------
    numpy.ndarray
        Diameters, shape (n,), unsorted.
    """
    if not 0 < d_min < d_max and cu != 1:
        raise FitError(f"need 0 < d_min < d_max, got d_min={d_min}, d_max={d_max}")
    n = int(n)
    if n < 1:
        raise FitError("n must be a positive particle count")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    alpha = alpha_from_cu(cu)
    if not np.isfinite(alpha):
        return np.full(n, float(d_max))
    return _talbot_number_quantile(rng.random(n), alpha, d_max, d_min)


def _talbot_number_quantile(u, alpha, d_max, d_min):
    """Diameter at cumulative number fraction ``u`` of a truncated Talbot grading.

    Number density g(d) ∝ d^(alpha - 4) on [d_min, d_M] (mass density / particle mass ∝ d^3), so
    d = (d_min^k + u (d_M^k - d_min^k))^(1/k), k = alpha - 3 (log-uniform when k = 0).
    """
    k = alpha - 3.0
    if abs(k) < 1e-12:
        return d_min * (d_max / d_min) ** u
    return (d_min**k + u * (d_max**k - d_min**k)) ** (1.0 / k)


# --------------------------------------------------------------------------------------------
# sphere specimens (DEM)
# --------------------------------------------------------------------------------------------
def talbot_diameters(n: int, alpha: float, d_max: float, d_min: float) -> np.ndarray:
    """``n`` sphere diameters of a Talbot grading truncated at ``d_min``, largest first [unit of d_max].

    The number distribution is inverted at the stratified quantiles (i + 1/2)/n (no sampling noise),
    so a specimen of n spheres reproduces F(d) = (d^alpha - d_min^alpha)/(d_M^alpha - d_min^alpha);
    alpha = inf (Cu = 1) gives a monodisperse specimen of diameter d_M.
    """
    n = int(n)
    if not np.isfinite(alpha) or d_min >= d_max:
        return np.full(n, float(d_max))
    d = _talbot_number_quantile((np.arange(n) + 0.5) / n, alpha, d_max, d_min)
    return np.sort(d)[::-1]


def sphere_size(diameters, fraction: float) -> float:
    """d_X of a set of spheres: the size with a mass fraction ``fraction`` finer (mass ∝ d^3).

    Linear between the sorted spheres, each sphere's mass step centred on it, so a monodisperse
    set gives d_X = d.
    """
    d = np.sort(np.asarray(diameters, dtype=float))
    m = np.cumsum(d**3)
    m = m / m[-1]
    mc = m - 0.5 * d**3 / np.sum(d**3)
    return float(np.interp(fraction, mc, d))


def sphere_cu(diameters) -> float:
    """Coefficient of uniformity Cu = d60/d10 of a set of spheres (mass basis)  [1]."""
    return sphere_size(diameters, 0.6) / sphere_size(diameters, 0.1)


def truncation_size(alpha: float, d_max: float, mass_cut: float, ratio_max: float) -> float:
    """Truncation size of a DEM Talbot grading: cut the finest ``mass_cut`` of the untruncated mass, but
    no finer than d_max / ratio_max:  d_min = d_max max(mass_cut^(1/alpha), 1/ratio_max)."""
    if not np.isfinite(alpha):
        return float(d_max)
    return float(d_max * max(mass_cut ** (1.0 / alpha), 1.0 / ratio_max))


def mass_passing(diameters, sizes) -> np.ndarray:
    """Mass fraction passing ``sizes`` of a set of spheres (mass ∝ d^3)  [1]."""
    d = np.sort(np.asarray(diameters, dtype=float))
    w = np.cumsum(d**3)
    w /= w[-1]
    idx = np.searchsorted(d, np.asarray(sizes, dtype=float), side="right")
    return np.where(idx > 0, w[np.maximum(idx - 1, 0)], 0.0)


__all__ = [
    "ALPHA_LIM",
    "alpha_from_cu",
    "cc_from_alpha",
    "characteristic_size",
    "cu_cc",
    "cu_from_alpha",
    "d10",
    "d30",
    "d50",
    "d60",
    "fit_talbot",
    "grading_index",
    "mass_passing",
    "sphere_cu",
    "sphere_size",
    "talbot_diameters",
    "talbot_passing",
    "talbot_size",
    "talbot_sizes",
    "truncated_talbot_passing",
    "truncated_talbot_size",
    "truncation_size",
]
