"""Figures of the critical state: CSLs in q-p' and e-log p' (the paper's Figs. 7, 11, 12) and the
grading laws e_ref(Cu), lambda(Cu) with their 1-sigma bands (Figs. 8, 13).

Every function takes the datasets (or :class:`triaxds.critical_state.FitResult` objects) of
:mod:`triaxds.critical_state`, so it works on fits read back from an archive, and returns a
:class:`matplotlib.figure.Figure` without showing it.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib import colormaps
from matplotlib.colors import Normalize

from ..critical_state import _as_dataset, csl_joint_model
from ..equations import P_AT, critical_void_ratio, grading_law

_LABEL = {"dem": "DEM spheres", "glass_beads": "glass beads", "hostun": "Hostun sand"}


def _style(ax):
    ax.tick_params(direction="in", top=True, right=True, labelsize=9)
    ax.grid(True, which="major", lw=0.4, alpha=0.4)


def _pick_material(ds, material):
    mats = sorted({str(m) for m in np.atleast_1d(ds["material"].values)})
    if material is None:
        if len(mats) != 1:
            raise ValueError(f"several materials {mats}: pass material=")
        return mats[0]
    if material not in mats:
        raise ValueError(f"material {material!r} not in {mats}")
    return material


def plot_csl(cs, fit_m=None, fit_csl=None, *, material: str | None = None, show_flagged: bool = True) -> Figure:
    """CSL of one material in the q-p' plane (a) and the e-log p' plane (b), one colour per Cu.

    Parameters
    ----------
    cs : critical states (:func:`triaxds.critical_state.extract_critical_state`)
    fit_m : result of :func:`~triaxds.critical_state.fit_M` (draws q = M p'), optional
    fit_csl : result of :func:`~triaxds.critical_state.fit_csl` (draws Eq. 3 per Cu), optional
    material : which material (needed when ``cs`` holds several)
    show_flagged : draw tests not at critical state as open symbols
    """
    cs = _as_dataset(cs)
    mat = _pick_material(cs, material)
    sub = cs.isel(test=np.flatnonzero(cs["material"].values.astype(str) == mat))
    cu = np.asarray(sub["Cu"].values, float)
    ok = np.asarray(sub["at_critical_state"].values).astype(bool) if "at_critical_state" in sub else np.ones(cu.size, bool)
    cus = np.unique(cu)
    cmap = colormaps["viridis"]
    norm = Normalize(vmin=np.log(cus.min()), vmax=np.log(cus.max()) if cus.size > 1 else np.log(cus.min()) + 1)
    colour = {c: cmap(0.9 * norm(np.log(c))) for c in cus}
    fig = Figure(figsize=(7.2, 3.2), constrained_layout=True)
    ax1, ax2 = fig.subplots(1, 2)
    p, q, e = (np.asarray(sub[v].values, float) for v in ("p_cs", "q_cs", "e_cs"))
    pmax = np.nanmax(p) * 1.1
    for c in cus:
        s = cu == c
        for mask, face in ((s & ok, colour[c]), (s & ~ok, "none")):
            if not mask.any() or (face == "none" and not show_flagged):
                continue
            kw = dict(marker="o", s=22, edgecolors=colour[c], facecolors=face, linewidths=0.9, zorder=3)
            lab = f"$C_u$ = {c:g}" if face != "none" else None
            ax1.scatter(p[mask], q[mask], label=lab, **kw)
            ax2.scatter(p[mask], e[mask], **kw)
    if fit_m is not None:
        fm = _as_dataset(fit_m).sel(material=mat)
        pp = np.linspace(0, pmax, 50)
        ax1.plot(pp, float(fm["M"]) * pp, "k-", lw=1.0,
                 label=f"M = {float(fm['M']):.3f} ± {float(fm['M_stderr']):.3f}")
    if fit_csl is not None:
        fc = _as_dataset(fit_csl)
        p_at = float(fc.attrs.get("p_at", P_AT))
        fcm = fc.sel(material=mat)
        for c in fcm["Cu"].values:
            s = fcm.sel(Cu=c)
            if not np.isfinite(float(s["e_ref"])):
                continue
            lo, hi = float(s["p_min"]), float(s["p_max"])
            pp = np.geomspace(lo / 1.5, hi * 1.5, 80)
            ax2.plot(pp, critical_void_ratio(pp, float(s["e_ref"]), float(s["lambda"]), float(s["xi"]), p_at),
                     "-", color=colour.get(float(c), "0.4"), lw=1.0)
    ax1.set_xlim(0, pmax)
    ax1.set_ylim(0, None)
    ax1.set_xlabel("mean effective stress $p'$ [kPa]")
    ax1.set_ylabel("deviator stress $q$ [kPa]")
    ax1.set_title(f"(a) {_LABEL.get(mat, mat)}: $q$-$p'$", fontsize=10)
    ax2.set_xscale("log")
    ax2.set_xlabel("mean effective stress $p'$ [kPa]")
    ax2.set_ylabel("void ratio $e$ [-]")
    ax2.set_title("(b) $e$-log $p'$, Eq. 3 per $C_u$", fontsize=10)
    for ax in (ax1, ax2):
        _style(ax)
    ax1.legend(fontsize=7, frameon=False, loc="upper left")
    return fig


def grading_band(law, which: str, cu, *, material: str, method: str = "delta", n_samples: int = 400, seed: int = 0):
    """Fitted curve and 1-sigma band of Eq. 4 for ``which`` in ``{"e_ref", "lambda"}``, from the
    covariance of (a, b, c) (standard errors and correlation stored in the fit dataset).

    ``method="delta"`` (default): y +- sqrt(J C J^T), J = (1, exp(-c Cu), -b Cu exp(-c Cu)), the linear
    propagation consistent with the reported standard errors.  ``method="sample"``: the 15.9 and
    84.1 percentiles of curves from ``n_samples`` parameter draws N(p, C); it shows the nonlinearity,
    and is strongly skewed when c is poorly determined (draws with c < 0 grow without bound).
    Returns (curve, lower, upper).
    """
    ds = _as_dataset(law).sel(material=material)
    names = ("a_e", "b_e", "c_e") if which == "e_ref" else ("a_lambda", "b_lambda", "c_lambda")
    mu = np.array([float(ds[n]) for n in names])
    se = np.array([float(ds[n + "_stderr"]) for n in names])
    if "law" in ds["correlation"].dims:
        corr = np.asarray(ds["correlation"].sel(law=which).values, float)
    else:  # joint fit: param x param over all parameters
        idx = [list(map(str, ds["param"].values)).index(n) for n in names]
        corr = np.asarray(ds["correlation"].values, float)[np.ix_(idx, idx)]
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    cov = corr * np.outer(se, se)
    cu = np.asarray(cu, float)
    mid = grading_law(cu, *mu)
    if method == "delta":
        ex = np.exp(-mu[2] * cu)
        J = np.stack([np.ones_like(cu), ex, -mu[1] * cu * ex], axis=-1)
        sd = np.sqrt(np.einsum("ni,ij,nj->n", J, cov, J))
        return mid, mid - sd, mid + sd
    if method != "sample":
        raise ValueError(f"method must be 'delta' or 'sample', got {method!r}")
    rng = np.random.default_rng(seed)
    draws = rng.multivariate_normal(mu, cov, size=n_samples, check_valid="ignore")
    curves = grading_law(cu[None, :], draws[:, [0]], draws[:, [1]], draws[:, [2]])
    lo, hi = np.percentile(curves, [15.87, 84.13], axis=0)
    return mid, lo, hi


def plot_grading_law(csl, law, *, material: str | None = None, joint=None, truth: dict | None = None,
                     cu_max: float | None = None, band: str = "delta", n_samples: int = 400, seed: int = 0) -> Figure:
    """e_ref (a) and lambda (b) against Cu: stage-one values with 1-sigma error bars, the fitted
    Eq. 4 with its 1-sigma band from the covariance (``band``: "delta" or "sample", see
    :func:`grading_band`), optionally the joint fit (dashed) and reference parameters ``truth``
    (e.g. Table 3, dotted)."""
    c = _as_dataset(csl)
    g = _as_dataset(law)
    mat = _pick_material(g, material)
    cm = c.sel(material=mat)
    cu_pts = np.asarray(cm["Cu"].values, float)
    top = cu_max or max(20.0, float(np.nanmax(cu_pts)) * 1.05)
    cug = np.linspace(1.0, top, 200)
    fig = Figure(figsize=(7.2, 3.0), constrained_layout=True)
    axes = fig.subplots(1, 2)
    for ax, which, sym, tag in ((axes[0], "e_ref", r"$e_{ref}$", "(a)"), (axes[1], "lambda", r"$\lambda$", "(b)")):
        y = np.asarray(cm[which].values, float)
        ye = np.asarray(cm[which + "_stderr"].values, float)
        fin = np.isfinite(y)
        ax.errorbar(cu_pts[fin], y[fin], yerr=np.where(np.isfinite(ye[fin]), ye[fin], 0), fmt="o", ms=4,
                    color="k", mfc="white", capsize=2, lw=0.8, zorder=4, label="Eq. 3 per $C_u$ (±1σ)")
        mid, lo, hi = grading_band(g, which, cug, material=mat, method=band, n_samples=n_samples, seed=seed)
        ax.fill_between(cug, lo, hi, color="tab:blue", alpha=0.25, lw=0, label="1σ band")
        ax.plot(cug, mid, color="tab:blue", lw=1.3, label="Eq. 4, two-stage")
        if joint is not None:
            j = _as_dataset(joint).sel(material=mat)
            names = ("a_e", "b_e", "c_e") if which == "e_ref" else ("a_lambda", "b_lambda", "c_lambda")
            ax.plot(cug, grading_law(cug, *(float(j[n]) for n in names)), "--", color="tab:red", lw=1.1,
                    label="Eqs. 3+4, joint")
        if truth is not None:
            names = ("a_e", "b_e", "c_e") if which == "e_ref" else ("a_lambda", "b_lambda", "c_lambda")
            ax.plot(cug, grading_law(cug, *(truth[n] for n in names)), ":", color="0.3", lw=1.1, label="reference")
        ax.set_xlabel("coefficient of uniformity $C_u$ [-]")
        ax.set_ylabel(f"{sym} [-]")
        ax.set_title(f"{tag} {_LABEL.get(mat, mat)}: {sym}($C_u$)", fontsize=10)
        ax.set_xlim(0, top)
        _style(ax)
    axes[1].ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    axes[0].legend(fontsize=7, frameon=False)
    return fig


def plot_csl_surface(joint, *, material: str, p=None, cus=(1.0, 2.0, 5.0, 10.0, 20.0)) -> Figure:
    """e_c(p') of the joint fit for a few Cu (a compact view of Eqs. 3+4)."""
    jd = _as_dataset(joint)
    p_at = float(jd.attrs.get("p_at", P_AT))
    j = jd.sel(material=material)
    p = np.geomspace(float(j["p_min"]), float(j["p_max"]), 100) if p is None else np.asarray(p, float)
    fig = Figure(figsize=(3.6, 3.0), constrained_layout=True)
    ax = fig.subplots()
    params = [float(j[n]) for n in ("a_e", "b_e", "c_e", "a_lambda", "b_lambda", "c_lambda")]
    for c in cus:
        ax.plot(p, csl_joint_model(p, c, *params, xi=float(j["xi"]), p_at=p_at), label=f"$C_u$ = {c:g}")
    ax.set_xscale("log")
    ax.set_xlabel("$p'$ [kPa]")
    ax.set_ylabel("$e_c$ [-]")
    _style(ax)
    ax.legend(fontsize=7, frameon=False)
    return fig


__all__ = ["plot_csl", "plot_grading_law", "grading_band", "plot_csl_surface"]
