"""Evidence that a DEM test is quasi-static, and the per-test flag.

A drained triaxial test in a wall box measures its stresses on the walls.  The walls are only a
measurement of the material's stress when the particles are (nearly) in equilibrium: the boundary
stress is exactly the Love-Weber stress of the contacts plus the stress of the particles' unbalanced
forces,

    sigma_wall = (1/V) sum_c f_c (x) l_c  -  (1/V) sum_p (x_p - x_centre) (x) F_p,

(Love 1927; Weber 1966; Christoffersen, Mehrabadi & Nemat-Nasser 1981), so the two measures agree when the
unbalanced forces F_p are small.  A local (Cundall) damping that acts on the absolute velocity makes the
F_p systematic (they push every particle along its mean motion), and the walls then report a stress the
contacts do not carry.  A test is flagged where, over the critical-state window (the paper's final 5 %
of axial strain), the window means of the wall and contact stresses (axial, lateral, and their ratio
eta = q/p) differ by more than :data:`STRESS_TOL`, or the mean unbalanced-force ratio exceeds
:data:`UNBALANCED_MAX`.  The kinetic-energy ratio (fluctuating kinetic energy over the elastic energy of
the contacts) is reported beside them.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

#: the critical-state window: the final 5 % of axial strain (the paper's averaging window)
WINDOW = 0.05
#: largest relative difference of wall and contact stresses in the window (issue 14)
STRESS_TOL = 0.02
#: largest window-mean unbalanced-force ratio (mean unbalanced force / mean contact force) of a
#: quasi-static test.  The rate/damping study (docs/dem.md; Cu = 1.0, 500 kPa) measures 0.006-0.007 at
#: I = 2.5e-4 and 0.017-0.019 at I = 8e-4 with local damping 0.628, against 0.043-0.047 at I = 2.5e-3
#: and 0.023-0.125 with a damping of 0.05
UNBALANCED_MAX = 0.02


def window_mask(eps_a, window: float = WINDOW) -> np.ndarray:
    """Samples of the final ``window`` of axial strain (of the finite samples)."""
    eps_a = np.asarray(eps_a, float)
    ok = np.isfinite(eps_a)
    if not ok.any():
        return ok
    return ok & (eps_a >= np.nanmax(eps_a) - window - 1e-12)


def stress_difference(sig_a_wall, sig_l_wall, sig_a_contact, sig_l_contact, mask) -> float:
    """Largest relative difference of window means: axial, lateral and eta = q/p, wall against contact [1].

    ``|<s_wall> - <s_contact>| / <s_contact>`` for s in (sigma_axial, sigma_lateral, eta).
    """
    m = np.asarray(mask, bool)
    if not m.any():
        return float("nan")
    a_w, l_w = np.nanmean(np.asarray(sig_a_wall)[m]), np.nanmean(np.asarray(sig_l_wall)[m])
    a_c, l_c = np.nanmean(np.asarray(sig_a_contact)[m]), np.nanmean(np.asarray(sig_l_contact)[m])

    def eta(a, lat):
        return (a - lat) / ((a + 2.0 * lat) / 3.0)

    diffs = [
        abs(a_w - a_c) / abs(a_c),
        abs(l_w - l_c) / abs(l_c),
        abs(eta(a_w, l_w) - eta(a_c, l_c)) / abs(eta(a_c, l_c)),
    ]
    return float(max(diffs))


def assess(
    eps_a,
    sig_a_wall,
    sig_l_wall,
    sig_a_contact,
    sig_l_contact,
    unbalanced,
    kinetic=None,
    *,
    boundary: str = "walls",
    window: float = WINDOW,
    stress_tol: float = STRESS_TOL,
    unbalanced_max: float = UNBALANCED_MAX,
) -> dict:
    """Quasi-static evidence of one test over the critical-state window.

    Parameters
    ----------
    eps_a : axial strain of the records [1]
    sig_a_wall, sig_l_wall : axial and lateral boundary stresses [kPa]
    sig_a_contact, sig_l_contact : the same components of the Love-Weber contact stress [kPa]
    unbalanced : unbalanced-force ratio of the records [1]
    kinetic : fluctuating kinetic energy over elastic contact energy [1] (reported only)
    boundary : "walls" or "periodic" (the periodic cell's boundary stress *is* the contact stress)

    Returns
    -------
    dict
        ``quasi_static`` (bool), ``reason`` (str), ``stress_difference``, ``unbalanced_force_ratio`` and
        ``kinetic_energy_ratio`` (window means).
    """
    m = window_mask(eps_a, window)
    unb = float(np.nanmean(np.asarray(unbalanced, float)[m])) if m.any() else float("nan")
    ke = float(np.nanmean(np.asarray(kinetic, float)[m])) if kinetic is not None and m.any() else float("nan")
    diff = stress_difference(sig_a_wall, sig_l_wall, sig_a_contact, sig_l_contact, m)
    reasons = []
    if not m.any():
        reasons.append("no records")
    if boundary == "walls":
        if not np.isfinite(diff):
            reasons.append("no contact stress recorded")
        elif diff > stress_tol:
            reasons.append(
                f"wall and contact stresses differ by {100 * diff:.1f} % (> {100 * stress_tol:g} %) "
                f"over the final {100 * window:g} % of strain"
            )
    if not np.isfinite(unb) or unb > unbalanced_max:
        reasons.append(
            f"mean unbalanced-force ratio {unb:.3g} > {unbalanced_max:g} over the final {100 * window:g} % of strain"
        )
    ok = not reasons
    if ok:
        what = (
            f"walls and contacts within {100 * diff:.2f} %"
            if boundary == "walls"
            else "periodic cell (boundary stress = contact stress)"
        )
        reasons.append(f"quasi-static: {what}, unbalanced-force ratio {unb:.3g}")
    return {
        "quasi_static": ok,
        "reason": "; ".join(reasons),
        "stress_difference": diff,
        "unbalanced_force_ratio": unb,
        "kinetic_energy_ratio": ke,
    }


def flag_tests(ds):
    """``ds`` with the quasi-static evidence of every test, from its records (:func:`assess`).

    Sets the per-test coordinates ``quasi_static`` (bool) and ``quasi_static_reason`` (str) and the
    variables ``qs_stress_difference``, ``qs_unbalanced_force_ratio`` and ``qs_kinetic_energy_ratio``;
    needs the records of a triaxds DEM run (``sigma_axial``, ``sigma_contact_axial`` ...).
    """
    rows = []
    bounds = np.asarray(ds["boundary"].values, str) if "boundary" in ds.coords else np.full(ds.sizes["test"], "walls")
    ke = ds["kinetic_energy_ratio"].values if "kinetic_energy_ratio" in ds else None
    for i in range(ds.sizes["test"]):
        rows.append(
            assess(
                ds["eps_a"].values[i],
                ds["sigma_axial"].values[i],
                ds["sigma_lateral"].values[i],
                ds["sigma_contact_axial"].values[i],
                ds["sigma_contact_lateral"].values[i],
                ds["unbalanced_force_ratio"].values[i],
                None if ke is None else ke[i],
                boundary=str(bounds[i]),
            )
        )
    out = ds.assign_coords(
        quasi_static=("test", np.array([r["quasi_static"] for r in rows], bool)),
        quasi_static_reason=("test", np.array([r["reason"] for r in rows], str)),
    )
    out["quasi_static"].attrs.update(
        {"units": "1", "long_name": "test is quasi-static over the critical-state window (see quasi_static_reason)"}
    )
    for k in ("stress_difference", "unbalanced_force_ratio", "kinetic_energy_ratio"):
        out[f"qs_{k}"] = xr.DataArray(np.array([r[k] for r in rows], float), dims=("test",))
    return out


__all__ = ["STRESS_TOL", "UNBALANCED_MAX", "WINDOW", "assess", "flag_tests", "stress_difference", "window_mask"]
