"""Numba batch kernel of NorSand (see :mod:`triaxds.models.norsand` for the model and the scheme).

One call integrates many specimens of one loading programme, one specimen after the other
(``parallel=False``: the figure of merit is per core).  The plain-Python reference of the same scheme is
:func:`triaxds.models.norsand.integrate_reference`; the two are compared in the tests.

Every constitutive function used here is one of :mod:`triaxds.models.norsand` (``register_jitable``), so
that the kernel and the documented equations are the same code; only the Newton derivative of the
yield function is written out here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .norsand_eqs import (
    cap_softening_rate,
    critical_void_ratio_ns,
    csl_slope,
    hardening_modulus,
    hardening_rate,
    image_stress_ratio,
    limiting_stress_ratio,
    maximum_image_stress,
    shear_modulus,
)

DRAINED, UNDRAINED, ISOTROPIC, CONSTANT_P, OEDOMETRIC = 0, 1, 2, 3, 4
LOADING_CODES = {
    "drained": DRAINED,
    "undrained": UNDRAINED,
    "isotropic": ISOTROPIC,
    "constant_p": CONSTANT_P,
    "oedometric": OEDOMETRIC,
}
NATURAL, ENGINEERING = 0, 1

# status codes per specimen
OK, NAN, NO_CONVERGENCE, LIQUEFIED, BAD_STATE, EXTENSION, COLLAPSE = 0, 1, 2, 3, 4, 5, 6
STATUS_TEXT = {
    OK: "ok",
    NAN: "NaN in the integration",
    NO_CONVERGENCE: "return mapping did not converge",
    LIQUEFIED: "p' fell below p_min (liquefaction)",
    BAD_STATE: "void ratio left (0, 5) or the image stress ratio M_i fell to 0 (state far outside the model)",
    EXTENSION: "yield in triaxial extension (q < 0), outside the triaxial-compression form",
    COLLAPSE: "no plastic state satisfies the consistency condition (the yield surface moves faster than "
    "the stress can follow, also in split increments; e.g. the cap-softening term of undrained "
    "loading as eta_L = M_i - chi_i psi_i -> 0)",
}


@njit(cache=True, inline="always", error_model="numpy")
def _residual(lmb, p, q, e, pi, alpha, beta, pa, pb, qa, qb, h, v, form, c1, c2, xi, p_at, mtc, nn, chi_i):
    """Yield function f = q/p' - M_i (1 + ln(p_i/p')) at the end of the increment for plastic multiplier
    ``lmb``, its derivative and the end state."""
    p1 = p + pa + pb * lmb
    q1 = q + qa + qb * lmb
    e1 = e - v * (alpha + beta * lmb)
    pi1 = pi + h * lmb
    eci = critical_void_ratio_ns(pi1, form, c1, c2, xi, p_at)
    psii = e1 - eci
    dpsii = -v * beta + csl_slope(pi1, form, c2, xi, p_at) / pi1 * h
    mi = image_stress_ratio(psii, mtc, nn, chi_i)
    sgn = 1.0 if psii > 0.0 else -1.0
    dmi = -nn * chi_i * sgn * dpsii
    lg = math.log(pi1 / p1)
    f = q1 / p1 - mi * (1.0 + lg)
    df = (qb * p1 - q1 * pb) / (p1 * p1) - dmi * (1.0 + lg) - mi * (h / pi1 - pb / p1)
    return f, df, p1, q1, e1, pi1, mi


@njit(cache=True, error_model="numpy")
def _volumetric_coefficients(loading, deps, dil, gmod, kmod, k_fluid):
    """Volumetric strain of the increment as ``alpha + beta * multiplier``, from the loading path's
    condition on the radial stress or strain, with the flow rule D^p = M_i - eta (``dil``)."""
    if loading == DRAINED:  # d sigma_r = 0  <=>  dq = 3 dp'
        c = kmod + gmod / 3.0
        return gmod * deps / c, (kmod * dil - gmod) / c
    if loading == UNDRAINED:  # no drainage: d eps_v = d eps_v^p K/(K_f + K)
        return 0.0, (dil * kmod / (k_fluid + kmod) if k_fluid < 1e300 else 0.0)
    if loading == ISOTROPIC:  # eps_r = eps_a
        return 3.0 * deps, 0.0
    if loading == OEDOMETRIC:  # eps_r = 0: d eps_v = d eps_a
        return deps, 0.0
    return 0.0, dil  # constant p': d eps_v = d eps_v^p


@njit(cache=True, error_model="numpy")
def _multiplier_bracket(p, pi, pa, pb, h, p_min):
    """Upper bound of the plastic multiplier: p' > p_min and p_i > 0 at the end of the increment
    (1e300: none).  Returns (bound, set by p_i > 0 (softening) rather than by p' > p_min); a bound
    <= 0 means p' cannot stay above p_min (liquefied)."""
    hi = 1e300
    if pb < 0.0:
        hi = (p_min - p - pa) / pb
        if hi <= 0.0:
            return hi, False
    if h < 0.0:
        hp = -pi * (1.0 - 1e-12) / h
        if hp < hi:
            return hp, True
    return hi, False


@njit(cache=True, error_model="numpy")
def _increment(
    deps,
    loading,
    p,
    q,
    e,
    pi,
    x,
    e0,
    form,
    c1,
    c2,
    xi,
    p_at,
    mtc,
    nn,
    chi_i,
    cf,
    h0,
    hy,
    h_floor,
    g_a,
    m_g,
    kg,
    k_fluid,
    vmode,
    cap,
    f_tol,
    max_iter,
    lguess,
    p_min,
):
    """One axial-strain increment of one specimen (backward-Euler consistency, explicit moduli, flow
    direction and hardening rate).

    ``lguess``: starting value of the plastic multiplier (0: none).
    Returns (code, p, q, e, p_i, x, dev, |f|, residual evaluations, multiplier (0 if elastic))."""
    gmod = shear_modulus(p, g_a, m_g, p_at)
    kmod = kg * gmod
    eta = q / p
    psi = e - critical_void_ratio_ns(p, form, c1, c2, xi, p_at)
    psii = e - critical_void_ratio_ns(pi, form, c1, c2, xi, p_at)
    mi = image_stress_ratio(psii, mtc, nn, chi_i)
    if not (mi > 0.0):
        return BAD_STATE, p, q, e, pi, x, 0.0, 0.0, 0, 0.0
    dil = mi - eta  # flow rule D^p = M_i - eta
    v = 1.0 + e if vmode == NATURAL else 1.0 + e0
    alpha, beta = _volumetric_coefficients(loading, deps, dil, gmod, kmod, k_fluid)
    pa = kmod * alpha
    pb = kmod * (beta - dil)
    qa = 3.0 * gmod * (deps - alpha / 3.0)
    qb = -gmod * (beta + 3.0)
    if loading == ISOTROPIC:
        # elastic; the yield surface is carried with p' (no isotropic hardening in the TC form)
        p1 = p + pa
        e1 = e - v * alpha
        if not (p1 > 0.0):
            return NO_CONVERGENCE, p, q, e, pi, x, 0.0, 0.0, 0, 0.0
        return OK, p1, q, e1, pi * p1 / p, x, alpha, 0.0, 0, 0.0
    hmod = hardening_modulus(psi, h0, hy, h_floor)
    pimax = maximum_image_stress(p, psii, mi, chi_i)
    h = hardening_rate(p, pi, pimax, hmod)  # dp_i / d eps_q^p
    if cap and loading == UNDRAINED:
        h += pi * cap_softening_rate(eta, limiting_stress_ratio(mi, psii, chi_i), cf, pb, p)
    lo = 0.0
    hi, pi_bound = _multiplier_bracket(p, pi, pa, pb, h, p_min)
    if hi <= 0.0 and not pi_bound:
        return LIQUEFIED, p, q, e, pi, x, 0.0, 0.0, 0, 0.0
    plastic = False
    lmb = 0.0
    f = 0.0
    df = 0.0
    p1, q1, e1, pi1, mi1 = p, q, e, pi, mi
    if lguess > 0.0 and lguess < hi:
        # monotonic loading: start from the previous increment's multiplier; f(guess) >= 0 proves f(0) > 0
        f, df, p1, q1, e1, pi1, mi1 = _residual(
            lguess, p, q, e, pi, alpha, beta, pa, pb, qa, qb, h, v, form, c1, c2, xi, p_at, mtc, nn, chi_i
        )
        lmb = lguess
        plastic = f >= 0.0
    if not plastic:
        ft, dft, pt, qt, et, pit, mit = _residual(
            0.0, p, q, e, pi, alpha, beta, pa, pb, qa, qb, h, v, form, c1, c2, xi, p_at, mtc, nn, chi_i
        )
        if not (pt > 0.0):
            return NO_CONVERGENCE, p, q, e, pi, x, 0.0, 0.0, 0, 0.0
        if ft <= f_tol:
            if qt < 0.0 and -qt / pt - mit * (1.0 + math.log(pit / pt)) > f_tol:
                return EXTENSION, p, q, e, pi, x, 0.0, 0.0, 0, 0.0
            return OK, pt, qt, et, pit, x, alpha, 0.0, 0, 0.0
        if not (lmb > 0.0 and f == f):
            lmb = 0.0
            f, df, p1, q1, e1, pi1, mi1 = ft, dft, pt, qt, et, pit, mit
    # plastic: safeguarded Newton on the multiplier
    for it in range(max_iter):
        if not (abs(f) <= 1e300):
            return NAN, p, q, e, pi, x, 0.0, 0.0, it, -1.0
        if abs(f) <= f_tol and lmb > 0.0:
            if not (mi1 > 0.0):
                return BAD_STATE, p, q, e, pi, x, 0.0, 0.0, it + 1, -1.0
            return OK, p1, q1, e1, pi1, x + lmb, alpha + beta * lmb, abs(f), it + 1, lmb
        if f > 0.0:
            lo = lmb
        else:
            hi = lmb
        if hi - lo <= 1e-14 * hi:
            # f > 0 down to the bound: no consistent state above p_min in this increment
            code = COLLAPSE if pi_bound else (LIQUEFIED if pb < 0.0 else NO_CONVERGENCE)
            return code, p, q, e, pi, x, 0.0, 0.0, it + 1, -1.0
        new = lmb - f / df if df < 0.0 else -1.0
        if not (new > lo and new < hi):
            new = 0.5 * (lo + hi) if hi < 1e299 else 2.0 * lo + 1e-8
        lmb = new
        f, df, p1, q1, e1, pi1, mi1 = _residual(
            lmb, p, q, e, pi, alpha, beta, pa, pb, qa, qb, h, v, form, c1, c2, xi, p_at, mtc, nn, chi_i
        )
    # no sign change of f found: f > 0 for every multiplier tried (no consistent state), or a slow Newton
    return (COLLAPSE if hi > 1e299 else NO_CONVERGENCE), p, q, e, pi, x, 0.0, 0.0, max_iter, -1.0


@njit(cache=True, error_model="numpy")
def _axial_increment(ea0, ea1, vmode):
    """Axial strain increment: natural (Hencky) ln((1 - ea0)/(1 - ea1)) or engineering ea1 - ea0."""
    if vmode == NATURAL:
        return math.log((1.0 - ea0) / (1.0 - ea1))
    return ea1 - ea0


@njit(cache=True, error_model="numpy")
def integrate_kernel(
    loading,
    path,
    eps_max,
    p0,
    e0,
    q0,
    pi0,
    c1,
    c2,
    chi_i,
    cf,
    form,
    xi,
    p_at,
    mtc,
    nn,
    h0,
    hy,
    h_floor,
    g_a,
    m_g,
    kg,
    k_fluid,
    vmode,
    cap,
    f_tol,
    max_iter,
    max_split,
    p_min,
    record_every,
    o_eps_a,
    o_eps_v,
    o_q,
    o_p,
    o_e,
    o_pi,
    o_x,
    status,
    max_f,
    n_plastic,
    n_iter,
    n_split,
):
    """Integrate specimens along the normalised axial-strain path ``path`` (eps_a / eps_max, engineering).

    Outputs are written every ``record_every`` increments into the preallocated ``o_*`` arrays; the
    reported eps_v is (e0 - e)/(1 + e0)."""
    nspec = p0.shape[0]
    ninc = path.shape[0] - 1
    for i in range(nspec):
        p = p0[i]
        q = q0[i]
        e = e0[i]
        pi = pi0[i]
        x = 0.0
        st = OK
        mf = 0.0
        npl = 0
        nit = 0
        nsp = 0
        o_eps_a[i, 0] = eps_max[i] * path[0]
        o_eps_v[i, 0] = 0.0
        o_q[i, 0] = q
        o_p[i, 0] = p
        o_e[i, 0] = e
        o_pi[i, 0] = pi
        o_x[i, 0] = 0.0
        rec = 1
        rate = 0.0  # d(multiplier)/d(eps_a) of the last increment
        for k in range(ninc):
            deps = _axial_increment(eps_max[i] * path[k], eps_max[i] * path[k + 1], vmode)
            nsub = 1
            while True:
                hstep = deps / nsub
                pp, qq, ee, ppi, xx = p, q, e, pi, x
                good = True
                code = OK
                for _s in range(nsub):
                    code, pp, qq, ee, ppi, xx, _dv, fa, its, lm = _increment(
                        hstep,
                        loading,
                        pp,
                        qq,
                        ee,
                        ppi,
                        xx,
                        e0[i],
                        form,
                        c1[i],
                        c2[i],
                        xi,
                        p_at,
                        mtc,
                        nn,
                        chi_i[i],
                        cf[i],
                        h0,
                        hy,
                        h_floor,
                        g_a,
                        m_g,
                        kg,
                        k_fluid,
                        vmode,
                        cap,
                        f_tol,
                        max_iter,
                        rate * hstep,
                        p_min[i],
                    )
                    nit += its
                    if code != OK or pp < p_min[i] or not (ee > 0.0 and ee < 5.0):
                        good = False
                        if code == OK:
                            code = LIQUEFIED if pp < p_min[i] else BAD_STATE
                        break
                    if lm > 0.0:
                        npl += 1
                        if fa > mf:
                            mf = fa
                        rate = lm / hstep
                    else:
                        rate = 0.0
                if good:
                    break
                if (
                    code == BAD_STATE
                    or code == NAN
                    or code == EXTENSION
                    or nsub >= max_split
                    or (code == LIQUEFIED and pp < p_min[i])
                ):
                    st = code
                    break
                nsub *= 2
                nsp += 1
            if st != OK:
                break
            p, q, e, pi, x = pp, qq, ee, ppi, xx
            if (k + 1) % record_every == 0:
                o_eps_a[i, rec] = eps_max[i] * path[k + 1]
                o_eps_v[i, rec] = (e0[i] - e) / (1.0 + e0[i])
                o_q[i, rec] = q
                o_p[i, rec] = p
                o_e[i, rec] = e
                o_pi[i, rec] = pi
                o_x[i, rec] = x
                rec += 1
        status[i] = st
        max_f[i] = mf
        n_plastic[i] = npl
        n_iter[i] = nit
        n_split[i] = nsp
        while rec < o_q.shape[1]:
            o_eps_a[i, rec] = np.nan
            o_eps_v[i, rec] = np.nan
            o_q[i, rec] = np.nan
            o_p[i, rec] = np.nan
            o_e[i, rec] = np.nan
            o_pi[i, rec] = np.nan
            o_x[i, rec] = np.nan
            rec += 1
