"""Numba batch kernel of Model-Cu (see :mod:`triaxds.models.model_cu` for the model and the scheme).

One call integrates a range of specimens of one loading programme; the state of a specimen stays in
registers, one specimen after the other.  :func:`integrate_kernel` runs the range kernel
(:func:`integrate_range`, compiled ``nogil``) over chunks of specimens on :func:`triaxds.parallel.get_threads`
threads; every specimen is integrated by the same code whatever the chunking, so the results are
bit-identical to one thread.  The plain-Python reference of the same scheme is
:func:`triaxds.models.model_cu.integrate_reference`; the two are compared in the tests.

Closed forms used here for speed (identities, checked against :mod:`triaxds.equations` in the tests):
M(phi) with tan(phi) = t: sin(phi) = t / sqrt(1 + t^2), so Eq. 11/12 + M = 6 sin/(3 - sin) need no
trigonometric call.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..equations import critical_void_ratio, elastic_modulus
from ..parallel import run_chunks

DRAINED, UNDRAINED, ISOTROPIC, CONSTANT_P, OEDOMETRIC = 0, 1, 2, 3, 4
LOADING_CODES = {
    "drained": DRAINED,
    "undrained": UNDRAINED,
    "isotropic": ISOTROPIC,
    "constant_p": CONSTANT_P,
    "oedometric": OEDOMETRIC,
}
KP_EQUALS_GP, KP_PRINTED = 0, 1

# status codes per specimen
OK, NAN, NO_CONVERGENCE, LIQUEFIED, BAD_STATE = 0, 1, 2, 3, 4
STATUS_TEXT = {
    OK: "ok",
    NAN: "NaN in the integration",
    NO_CONVERGENCE: "return mapping did not converge",
    LIQUEFIED: "p' fell below p_min (liquefaction)",
    BAD_STATE: "void ratio left (0, 2.97)",
}


@njit(cache=True, inline="always", error_model="numpy")
def _m_from_tan(t):
    """M = 6 sin/(3 - sin) and dM/dt for tan(phi) = t."""
    w = 1.0 / math.sqrt(1.0 + t * t)
    s = t * w
    m = 6.0 * s / (3.0 - s)
    dm = 18.0 / ((3.0 - s) * (3.0 - s)) * w * w * w
    return m, dm


@njit(cache=True, inline="always", error_model="numpy")
def _elastic_factor(e, p, n, p_at):
    """Eqs. 6-7 with unit constant, :func:`triaxds.equations.elastic_modulus` (``k0 = 1``); n = 0.5 (all of
    Table 3) through sqrt, which is several times cheaper than pow."""
    if n == 0.5:
        return p_at * (2.97 - e) ** 2 / (1.0 + e) * math.sqrt(p / p_at)
    return elastic_modulus(1.0, e, p, n, p_at)


@njit(cache=True, inline="always", error_model="numpy")
def _residual(lmb, p, q, e, x, e0, alpha, beta, pa, pb, qa, qb, e_ref, lam, xi, p_at, tan_mu, gp, k0, n, hard):
    """f_S = q/p' - H at the end of the increment for plastic multiplier ``lmb``, its derivative, the
    end state and e_c there."""
    p1 = p + pa + pb * lmb
    q1 = q + qa + qb * lmb
    dedl = -(1.0 + e0) * beta
    e1 = e - (1.0 + e0) * (alpha + beta * lmb)
    x1 = x + lmb
    pr_xi = (p1 / p_at) ** xi
    ec = e_ref - lam * pr_xi  # Eq. 3
    r = ec / e1
    mp, dmdt = _m_from_tan(r * tan_mu)  # Eq. 11
    dr = -r / e1 * dedl - lam * xi * pr_xi / p1 / e1 * pb
    dmp = dmdt * tan_mu * dr
    if hard == KP_PRINTED:  # Eq. 9 as printed: k_p = M_p p'/(G_p K)
        kmod = k0 * _elastic_factor(e1, p1, n, p_at)
        kp = mp * p1 / (gp * kmod)
        dkp = kp * (dmp / mp + (1.0 - n) * pb / p1 + (1.0 / (1.0 + e1) + 2.0 / (2.97 - e1)) * dedl)
    else:  # k_p = G_p
        kp = gp
        dkp = 0.0
    den = kp + x1
    h = mp * x1 / den  # Eq. 9
    f = q1 / p1 - h  # Eq. 8
    dh = mp * kp / (den * den) + x1 / den * dmp - mp * x1 / (den * den) * dkp
    df = (qb * p1 - q1 * pb) / (p1 * p1) - dh
    return f, df, p1, q1, e1, x1, ec


@njit(cache=True, error_model="numpy")
def _increment(
    deps,
    loading,
    p,
    q,
    e,
    x,
    ec,
    e0,
    e_ref,
    lam,
    xi,
    p_at,
    tan_mu,
    g0,
    k0,
    n,
    gp,
    dil,
    hard,
    f_tol,
    max_iter,
    lguess,
    p_min,
):
    """One strain increment of one specimen (backward-Euler consistency, explicit moduli and flow).

    ``lguess``: starting value of the plastic multiplier (0: none).
    Returns (code, p, q, e, x, ec, dev, |f|, residual evaluations, multiplier (0 if elastic))."""
    fac = _elastic_factor(e, p, n, p_at)  # Eqs. 6-7 at the start of the increment
    gmod = g0 * fac
    kmod = k0 * fac
    eta = q / p
    mpt, _ = _m_from_tan(e / ec * tan_mu)  # Eq. 12
    d = dil * (mpt - eta)  # Eq. 10
    if loading == DRAINED:  # d sigma_r = 0  <=>  dq = 3 dp
        c = kmod + gmod / 3.0
        alpha = gmod * deps / c
        beta = (kmod * d - gmod) / c
    elif loading == UNDRAINED:  # d eps_v = 0
        alpha = 0.0
        beta = 0.0
    elif loading == ISOTROPIC:  # eps_r = eps_a: d eps_d = 0
        alpha = 3.0 * deps
        beta = 0.0
    elif loading == OEDOMETRIC:  # eps_r = 0: d eps_v = d eps_a
        alpha = deps
        beta = 0.0
    else:  # constant p': d eps_v = d eps_v^p
        alpha = 0.0
        beta = d
    pa = kmod * alpha
    pb = kmod * (beta - d)
    qa = 3.0 * gmod * (deps - alpha / 3.0)
    qb = -gmod * (beta + 3.0)
    # Newton state (lmb, f, df) and the bracket [lo, hi] of the multiplier; f decreases with lmb
    lo = 0.0
    hi = 1e300
    if pb < 0.0:
        hi = (p_min - p - pa) / pb  # p' = p_min there
        if hi <= 0.0:
            return LIQUEFIED, p, q, e, x, ec, 0.0, 0.0, 0, 0.0
    plastic = False
    lmb = 0.0
    if lguess > 0.0 and lguess < hi:
        # monotonic loading: start at the previous increment's multiplier; f(guess) >= 0 proves f(0) > 0
        f, df, p1, q1, e1, x1, ec1 = _residual(
            lguess, p, q, e, x, e0, alpha, beta, pa, pb, qa, qb, e_ref, lam, xi, p_at, tan_mu, gp, k0, n, hard
        )
        lmb = lguess
        plastic = f >= 0.0
    if not plastic:
        # elastic trial
        ft, dft, pt, qt, et, xt, ect = _residual(
            0.0, p, q, e, x, e0, alpha, beta, pa, pb, qa, qb, e_ref, lam, xi, p_at, tan_mu, gp, k0, n, hard
        )
        if not (pt > 0.0):
            return NO_CONVERGENCE, p, q, e, x, ec, 0.0, 0.0, 0, 0.0
        if ft <= f_tol:
            return OK, pt, qt, et, xt, ect, alpha, 0.0, 0, 0.0
        if not (lmb > 0.0 and f == f):
            # no usable guess: Newton from the trial state
            lmb = 0.0
            f, df, p1, q1, e1, x1, ec1 = ft, dft, pt, qt, et, xt, ect
        # else: f(guess) < 0 < f(0): Newton from the guess, which lies close to the root
    # plastic: safeguarded Newton on the multiplier
    for it in range(max_iter):
        if not (abs(f) <= 1e300):
            return NAN, p, q, e, x, ec, 0.0, 0.0, it, -1.0
        if abs(f) <= f_tol and lmb > 0.0:
            return OK, p1, q1, e1, x1, ec1, alpha + beta * lmb, abs(f), it + 1, lmb
        if f > 0.0:
            lo = lmb
        else:
            hi = lmb
        if hi - lo <= 1e-13 * hi:
            # f > 0 down to p' = p_min: no consistent state above p_min in this increment
            return LIQUEFIED, p, q, e, x, ec, 0.0, 0.0, it + 1, -1.0
        new = lmb - f / df if df < 0.0 else -1.0
        if not (new > lo and new < hi):
            new = 0.5 * (lo + hi) if hi < 1e299 else 2.0 * lo + 1e-8
        lmb = new
        f, df, p1, q1, e1, x1, ec1 = _residual(
            lmb, p, q, e, x, e0, alpha, beta, pa, pb, qa, qb, e_ref, lam, xi, p_at, tan_mu, gp, k0, n, hard
        )
    return NO_CONVERGENCE, p, q, e, x, ec, 0.0, 0.0, max_iter, -1.0


def integrate_kernel(loading, path, eps_max, p0, e0, q0, x0, *args):
    """Integrate every specimen along the normalised axial-strain path ``path`` (eps_a / eps_max), in
    parallel over chunks of specimens (arguments of :func:`integrate_range` without ``start, stop``)."""
    run_chunks(integrate_range, p0.shape[0], loading, path, eps_max, p0, e0, q0, x0, *args)


@njit(cache=True, nogil=True, error_model="numpy")
def integrate_range(
    start,
    stop,
    loading,
    path,
    eps_max,
    p0,
    e0,
    q0,
    x0,
    e_ref,
    lam,
    xi,
    p_at,
    tan_mu,
    g0,
    k0,
    n,
    gp,
    dil,
    hard,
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
    o_x,
    status,
    max_f,
    n_plastic,
    n_iter,
    n_split,
):
    """Integrate specimens ``start <= i < stop`` along the normalised axial-strain path ``path``.

    Every specimen starts at (p0, q0, e0) with the plastic deviatoric strain x0 that puts its yield
    surface through q0/p0 (0 for an isotropic start).  Outputs are written every ``record_every``
    increments into rows ``i`` of the preallocated ``o_*`` arrays (and of the per-specimen
    ``status ... n_split``); no other row is touched."""
    ninc = path.shape[0] - 1
    for i in range(start, stop):
        p = p0[i]
        q = q0[i]
        e = e0[i]
        x = x0[i]
        eps_a = eps_max[i] * path[0]
        eps_v = 0.0
        ec = critical_void_ratio(p, e_ref[i], lam[i], xi, p_at)
        st = OK
        mf = 0.0
        npl = 0
        nit = 0
        nsp = 0
        o_eps_a[i, 0] = eps_a
        o_eps_v[i, 0] = 0.0
        o_q[i, 0] = q
        o_p[i, 0] = p
        o_e[i, 0] = e
        o_x[i, 0] = x
        rec = 1
        rate = 0.0  # d(multiplier)/d(eps_a) of the last increment
        for k in range(ninc):
            deps = eps_max[i] * (path[k + 1] - path[k])
            # sub-increments: 1, then 2, 4, ... if the return mapping fails
            nsub = 1
            while True:
                h = deps / nsub
                pp, qq, ee, xx, cc, ev = p, q, e, x, ec, 0.0
                good = True
                code = OK
                for _s in range(nsub):
                    code, pp, qq, ee, xx, cc, dv, fa, its, lm = _increment(
                        h,
                        loading,
                        pp,
                        qq,
                        ee,
                        xx,
                        cc,
                        e0[i],
                        e_ref[i],
                        lam[i],
                        xi,
                        p_at,
                        tan_mu,
                        g0,
                        k0,
                        n,
                        gp,
                        dil,
                        hard,
                        f_tol,
                        max_iter,
                        rate * h,
                        p_min[i],
                    )
                    nit += its
                    if code != OK or pp < p_min[i] or not (ee > 0.0 and ee < 2.97):
                        good = False
                        if code == OK:
                            code = LIQUEFIED if pp < p_min[i] else BAD_STATE
                        break
                    if lm > 0.0:
                        npl += 1
                        if fa > mf:
                            mf = fa
                        rate = lm / h
                    else:
                        rate = 0.0
                    ev += dv
                if good:
                    break
                if code == BAD_STATE or code == NAN or nsub >= max_split or (code == LIQUEFIED and pp < p_min[i]):
                    st = code
                    break
                nsub *= 2
                nsp += 1
            if st != OK:
                break
            p, q, e, x, ec = pp, qq, ee, xx, cc
            eps_a = eps_max[i] * path[k + 1]
            eps_v += ev
            if (k + 1) % record_every == 0:
                o_eps_a[i, rec] = eps_a
                o_eps_v[i, rec] = eps_v
                o_q[i, rec] = q
                o_p[i, rec] = p
                o_e[i, rec] = e
                o_x[i, rec] = x
                rec += 1
        status[i] = st
        max_f[i] = mf
        n_plastic[i] = npl
        n_iter[i] = nit
        n_split[i] = nsp
        # samples not reached (liquefaction / failure) stay NaN
        while rec < o_q.shape[1]:
            o_eps_a[i, rec] = np.nan
            o_eps_v[i, rec] = np.nan
            o_q[i, rec] = np.nan
            o_p[i, rec] = np.nan
            o_e[i, rec] = np.nan
            o_x[i, rec] = np.nan
            rec += 1
