r"""Stress-dilatancy of drained triaxial tests: the plots from which NorSand's M_tc, N and chi_tc are read.

Jefferies & Been (2016), *Soil Liquefaction: A Critical State Approach*, 2nd ed., CRC Press ("J&B"),
Ch. 2-3, calibrate NorSand on drained tests with two plots of the state at peak dilatancy
(``D = D_min``, the most dilative plastic dilatancy of a test):

* the stress-dilatancy plot, :math:`\eta_{max} = M_{tc} - (1 - N) D_{min}` (NorSand's flow rule
  :math:`D^p = M_i - \eta` with :math:`M_i = M_{tc} (1 - \chi_i N |\psi_i| / M_{tc})` at the image state,
  where :math:`D_{min} = \chi_i \psi_i`): intercept M_tc, slope -(1 - N);
* the state-dilatancy plot, :math:`D_{min} = \chi_{tc} \psi` (psi at D_min): a line through the origin
  of slope chi_tc.

Here ``D = d eps_v^p / d eps_q^p`` with ``eps_q = eps_a - eps_v / 3`` (compression positive: D < 0
dilates); the elastic strains are removed with the moduli the caller gives (``moduli(p) -> (G, K)``),
else D is the total-strain ratio.  The pure functions take arrays; :func:`peak_dilatancy` reads a tests
dataset.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import xarray as xr
from scipy.signal import savgol_filter

from .critical_state import void_ratio
from .exceptions import FitError
from .schema import resample, test_types

#: strain step [1] of the uniform eps_q grid the dilatancy is differentiated on
GRID_STEP = 5e-4
#: default smoothing window of the dilatancy [1 of eps_q] (local quadratic, Savitzky-Golay)
WINDOW = 0.01
#: the peak is searched beyond this deviatoric strain [1]: the first samples are seating and elasticity
EPS_Q_MIN = 0.002


def plastic_dilatancy(eps_q, eps_v, p, q, *, moduli: Callable | None = None, window: float = WINDOW):
    r"""Plastic dilatancy :math:`D^p = d\varepsilon_v^p / d\varepsilon_q^p` [1] along one drained test.

    The strains are resampled on a uniform eps_q grid (:data:`GRID_STEP`) and differentiated with a
    local quadratic over ``window`` of eps_q (Savitzky-Golay), which keeps a laboratory record's noise
    out of D.  With ``moduli`` (``p -> (G, K)`` [kPa]) the elastic increments ``dp/K`` and ``dq/(3G)``
    are removed first.

    Returns
    -------
    (eps_q grid, D, eta, p, q) on the grid (arrays); empty arrays when the test has fewer than 3 window
    lengths of increasing eps_q.
    """
    eps_q, eps_v, p, q = (np.asarray(a, float) for a in (eps_q, eps_v, p, q))
    ok = np.isfinite(eps_q) & np.isfinite(eps_v) & np.isfinite(p) & np.isfinite(q) & (p > 0)
    eps_q, eps_v, p, q = eps_q[ok], eps_v[ok], p[ok], q[ok]
    keep = np.concatenate([[True], np.diff(np.maximum.accumulate(eps_q)) > 0]) if eps_q.size else ok[:0]
    eps_q, eps_v, p, q = eps_q[keep], eps_v[keep], p[keep], q[keep]
    empty = (np.empty(0),) * 5
    if eps_q.size < 5 or eps_q[-1] - eps_q[0] < 3 * window:
        return empty
    grid = np.arange(eps_q[0], eps_q[-1], GRID_STEP)
    # the grid lies within the record; held at its ends (as numpy.interp) should rounding put a point outside
    ev, pg, qg = (resample(eps_q, a, grid, left=None, end_tol=np.inf) for a in (eps_v, p, q))
    n = round(window / GRID_STEP) | 1  # odd window length
    dev = savgol_filter(ev, n, 2, deriv=1, delta=GRID_STEP)
    deq = np.ones_like(grid)
    if moduli is not None:
        g, k = moduli(pg)
        dp = savgol_filter(pg, n, 2, deriv=1, delta=GRID_STEP)
        dq = savgol_filter(qg, n, 2, deriv=1, delta=GRID_STEP)
        dev = dev - dp / k
        deq = deq - dq / (3.0 * g)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(deq > 0.05, dev / deq, np.nan)  # mostly elastic increments give no plastic D
    return grid, d, qg / pg, pg, qg


def peak_state(eps_q, eps_v, p, q, e, *, moduli=None, window: float = WINDOW) -> dict:
    """The state at peak dilatancy of one drained test: ``D_min`` [1], ``eta_max`` (the largest smoothed
    q/p') [1], and at D_min ``p``, ``e`` and ``eps_q``; NaN values when the record is too short.

    ``e`` is the void ratio of every sample (for psi at D_min)."""
    grid, d, eta, pg, _ = plastic_dilatancy(eps_q, eps_v, p, q, moduli=moduli, window=window)
    nan = {"D_min": np.nan, "eta_max": np.nan, "p": np.nan, "e": np.nan, "eps_q": np.nan}
    if grid.size == 0:
        return nan
    half = round(window / GRID_STEP) // 2
    usable = np.isfinite(d) & (grid >= EPS_Q_MIN)
    usable[:half] = usable[-half:] = False  # the filter's ends are extrapolations
    if not usable.any():
        return nan
    k = int(np.nanargmin(np.where(usable, d, np.nan)))
    eq, e_ok = np.asarray(eps_q, float), np.asarray(e, float)
    fin = np.isfinite(eq) & np.isfinite(e_ok)
    e_at = float(np.interp(grid[k], eq[fin], e_ok[fin])) if fin.sum() >= 2 else np.nan
    return {
        "D_min": float(d[k]),
        "eta_max": float(np.nanmax(np.where(grid >= EPS_Q_MIN, eta, np.nan))),  # q/p' is not differentiated
        "p": float(pg[k]),
        "e": e_at,
        "eps_q": float(grid[k]),
    }


def peak_dilatancy(data: xr.Dataset, *, moduli=None, window: float = WINDOW) -> xr.Dataset:
    """:func:`peak_state` of every drained triaxial-compression test of ``data`` (a tests dataset with
    ``eps_a``, ``eps_v``, ``p``, ``q`` and a void ratio: ``e`` or ``e0``).

    Returns a dataset on ``test`` (``test_id`` kept): ``D_min``, ``eta_max``, ``p_Dmin``, ``e_Dmin``,
    ``eps_q_Dmin``, each with CF attributes (coordinates ``test_id``, ``Cu``).  Undrained and other tests
    are left out.

    Raises
    ------
    FitError
        when ``data`` holds no drained test with volumetric strain.
    """
    if "eps_v" not in data:
        raise FitError("stress-dilatancy: the tests have no volumetric strain eps_v")
    types = test_types(data)
    drained = [
        i
        for i in range(data.sizes["test"])
        if str(data["drainage"].values[i]) == "drained" and str(types[i]) == "triaxial_compression"
    ]
    if not drained:
        raise FitError("stress-dilatancy: no drained triaxial-compression test in the data")
    sub = data.isel(test=drained)
    e_all, _ = void_ratio(sub)
    eps_a, eps_v = (np.asarray(sub[k].values, float) for k in ("eps_a", "eps_v"))
    p, q, e = np.asarray(sub["p"].values, float), np.asarray(sub["q"].values, float), np.asarray(e_all.values)
    rows = [
        peak_state(eps_a[i] - eps_v[i] / 3.0, eps_v[i], p[i], q[i], e[i], moduli=moduli, window=window)
        for i in range(len(drained))
    ]
    spec = {
        "D_min": ("1", "smallest plastic dilatancy d eps_v^p / d eps_q^p (peak dilation)"),
        "eta_max": ("1", "largest stress ratio q/p'"),
        "p": ("kPa", "mean effective stress at D_min"),
        "e": ("1", "void ratio at D_min"),
        "eps_q": ("1", "deviatoric strain at D_min"),
    }
    out = {
        (k if k in ("D_min", "eta_max") else f"{k}_Dmin"): (
            ("test",),
            np.array([r[k] for r in rows]),
            {"units": u, "long_name": n},
        )
        for k, (u, n) in spec.items()
    }
    return xr.Dataset(
        out,
        coords={
            "test_id": ("test", np.asarray(sub["test_id"].values).astype(str), {"long_name": "test identifier"}),
            "Cu": (
                "test",
                np.asarray(sub["Cu"].values, float),
                {"units": "1", "long_name": "coefficient of uniformity"},
            ),
        },
        attrs={"window": window, "reference": "Jefferies & Been (2016), Ch. 2-3"},
    )


def _line_fit(x, y, *, through_origin: bool, intercept: float | None = None):
    """Least squares of y = a + b x (a = 0 through the origin, a = ``intercept`` when given) with standard
    errors from the scatter: ((a, b), (se_a, se_b)); se NaN when the points do not fix them."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    fixed_a = 0.0 if through_origin else intercept
    if fixed_a is not None:
        yy = y - fixed_a
        sxx = float(np.sum(x * x))
        b = float(np.sum(x * yy) / sxx) if sxx > 0 else np.nan
        dof = x.size - 1
        s2 = float(np.sum((yy - b * x) ** 2) / dof) if dof > 0 else np.nan
        return (fixed_a, b), (np.nan, np.sqrt(s2 / sxx) if sxx > 0 and dof > 0 else np.nan)
    if x.size < 2 or np.ptp(x) == 0:
        return (np.nan, np.nan), (np.nan, np.nan)
    (b, a), cov = np.polyfit(x, y, 1, cov="unscaled")
    dof = x.size - 2
    s2 = float(np.sum((y - a - b * x) ** 2) / dof) if dof > 0 else np.nan
    return (float(a), float(b)), (float(np.sqrt(s2 * cov[1, 1])), float(np.sqrt(s2 * cov[0, 0])))


def fit_stress_dilatancy(eta_max, D_min, *, M_tc: float | None = None) -> dict:
    r"""M_tc and N of :math:`\eta_{max} = M_{tc} - (1 - N) D_{min}` (J&B Ch. 3), least squares over the tests.

    ``M_tc`` given (e.g. the measured critical stress ratio): the intercept is held and N alone is fitted.
    Returns ``{"M_tc", "M_tc_stderr", "N", "N_stderr", "n_tests", "not_determined"}``: a reason in
    ``not_determined`` when fewer tests than unknowns + 1, no spread of D_min, a standard error above its
    value, or N outside [0, 1).
    """
    x, y = np.asarray(D_min, float), np.asarray(eta_max, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    (a, b), (se_a, se_b) = _line_fit(x, y, through_origin=False, intercept=M_tc)
    n_val, n_se = 1.0 + b, se_b
    why = []
    need = 2 if M_tc is not None else 3
    if x.size < need:
        why.append(f"{x.size} drained test(s) with a peak; the line needs {need}")
    if x.size and np.ptp(x) < 0.05:
        why.append(f"D_min spans {np.ptp(x):.3g} only (needs dense and loose tests)")
    if np.isfinite(n_val) and not 0.0 <= n_val < 1.0:
        why.append(f"N = {n_val:.3g} outside [0, 1)")
    if not (np.isfinite(n_se) and n_se <= abs(n_val)):
        why.append(f"N: standard error {n_se:.2g} not below its value")
    return {
        "M_tc": float(a),
        "M_tc_stderr": float(se_a),
        "N": float(n_val),
        "N_stderr": float(n_se),
        "n_tests": int(x.size),
        "not_determined": "; ".join(why),
    }


def fit_state_dilatancy(D_min, psi) -> dict:
    r"""chi_tc of :math:`D_{min} = \chi_{tc} \psi` (J&B Ch. 2), through the origin, over the tests that
    dilate (psi < 0 and D_min < 0).  Returns ``{"chi_tc", "chi_tc_stderr", "n_tests", "not_determined"}``."""
    x, y = np.asarray(psi, float), np.asarray(D_min, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x < 0) & (y < 0)
    x, y = x[ok], y[ok]
    (_, chi), (_, se) = _line_fit(x, y, through_origin=True)
    why = []
    if x.size < 2:
        why.append(f"{x.size} dilating test(s) denser than critical; the slope needs 2")
    if not (np.isfinite(se) and se <= abs(chi)):
        why.append(f"chi_tc: standard error {se:.2g} not below its value")
    return {"chi_tc": float(chi), "chi_tc_stderr": float(se), "n_tests": int(x.size), "not_determined": "; ".join(why)}


__all__ = [
    "EPS_Q_MIN",
    "GRID_STEP",
    "WINDOW",
    "fit_state_dilatancy",
    "fit_stress_dilatancy",
    "peak_dilatancy",
    "peak_state",
    "plastic_dilatancy",
]
