r"""Mohr-Coulomb figure: Mohr circles of the effective stresses at peak and at critical state, and the
cohesionless envelopes :math:`\tau = \sigma' \tan\phi'` with the friction angles at peak and at critical state.

In triaxial compression :math:`\sigma'_1 = p' + 2q/3` and :math:`\sigma'_3 = p' - q/3`, so a circle has its
centre at :math:`(\sigma'_1 + \sigma'_3)/2 = p' + q/6` and the radius :math:`q/2`, and its tangent through
the origin has :math:`\sin\phi' = 3\eta / (6 + \eta)` with :math:`\eta = q/p'`
(:func:`triaxds.equations.friction_from_stress_ratio`).  The envelope of a set of tests is the fit of
q = M p' through the origin (:func:`triaxds.critical_state.fit_M`, least squares in q), and
:math:`\phi' = \arcsin(3M/(6+M))`, its standard error by the delta method.

The peak of a test is its largest stress ratio q/p' (maximum obliquity: for a drained test at constant
radial stress also the largest q; for an undrained test the point where the path meets its envelope).
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..blocks import PEAK_VARIABLES, peak_states
from ..critical_state import fit_M
from ..equations import friction_from_stress_ratio
from ..exceptions import SchemaError
from ..results import as_dataset
from ..schema import TEST_DIM
from .base import (
    LINE_STYLES,
    Encoding,
    axes_for,
    fit_row,
    label,
    pick_material,
    select,
    style_axes,
)


def _friction(p, q) -> tuple[float, float, float, float]:
    """(M, stderr of M, phi' [deg], stderr of phi' [deg]) of q = M p' through the origin."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    if p.size == 1:  # one circle: its own tangent, no error estimate
        m = float(q[0] / p[0])
        return m, np.nan, float(friction_from_stress_ratio(m)), np.nan
    cs = xr.Dataset(
        {"p_cs": (TEST_DIM, p), "q_cs": (TEST_DIM, q)}, coords={"material": (TEST_DIM, np.full(p.size, "m"))}
    )
    f = fit_M(cs, include_all=True).dataset.isel(material=0)
    return float(f["M"]), float(f["M_stderr"]), float(f["phi_cs"]), float(f["phi_cs_stderr"])


def _angle_text(phi, se) -> str:
    return f"{phi:.1f}°" + (f" ± {se:.2g}°" if np.isfinite(se) else "")


def _circles(ax, p, q, colours, styles, *, ls_override=None, lw=1.0, alpha=0.85):
    from matplotlib.collections import LineCollection

    theta = np.linspace(0.0, np.pi, 61)
    segs, cols, lss = [], [], []
    for pi, qi, c, s in zip(p, q, colours, styles):
        if not (np.isfinite(pi) and np.isfinite(qi)) or qi <= 0 or pi <= 0:
            continue
        centre, radius = pi + qi / 6.0, qi / 2.0
        segs.append(np.column_stack([centre + radius * np.cos(theta), radius * np.sin(theta)]))
        cols.append(c)
        lss.append(ls_override or LINE_STYLES[s % len(LINE_STYLES)])
    for ls in dict.fromkeys(lss):
        idx = [k for k, x in enumerate(lss) if x == ls]
        lc = LineCollection(
            [segs[k] for k in idx], colors=[cols[k] for k in idx], linestyles=ls, linewidths=lw, alpha=alpha
        )
        lc.set_label("_circles")
        ax.add_collection(lc, autolim=True)
    return len(segs)


def plot_mohr_coulomb(
    data,
    cs=None,
    *,
    fit_m=None,
    material: str | None = None,
    ax=None,
    color_by="auto",
    style_by="auto",
    legend: bool = True,
):
    r"""Mohr circles at peak (solid) and at critical state (dashed) with both Mohr-Coulomb envelopes.

    Parameters
    ----------
    data : tests dataset (the peak states are found with :func:`peak_states`) or the result of
        :func:`peak_states`
    cs : critical states (:func:`triaxds.critical_state.extract_critical_state`), optional: their circles
        (tests not at critical state dotted and left out of the envelope) and, without ``fit_m``, the
        critical-state envelope
    fit_m : :func:`triaxds.critical_state.fit_M` result: the critical-state envelope from its M, optional
    material : the material to draw (needed when there are several)
    ax : matplotlib axes (default: a new figure)
    color_by, style_by : the encoding of the tests (:class:`~triaxds.figures.base.Encoding`); the line
        style of the circles tells peak from critical state, so ``style_by`` is used only without ``cs``
    legend : draw the legend beside the axes

    Returns
    -------
    matplotlib.figure.Figure
        Axes: normal effective stress sigma' [kPa], shear stress tau [kPa], equal scales.
    """
    from matplotlib.lines import Line2D

    peaks = data if "p_peak" in getattr(data, "variables", {}) else peak_states(data)
    mat = pick_material(peaks, material, "plot_mohr_coulomb")
    peaks = select(peaks, material=mat)
    ok = np.isfinite(peaks["p_peak"].values) & np.isfinite(peaks["q_peak"].values) & (peaks["q_peak"].values > 0)
    if not ok.any():
        raise SchemaError(f"plot_mohr_coulomb: no test of {mat!r} has a positive peak deviator stress")
    csm = select(as_dataset(cs), material=mat) if cs is not None else None
    if csm is not None and csm.sizes[TEST_DIM] == 0:
        csm = None
    p, q = np.asarray(peaks["p_peak"].values, float), np.asarray(peaks["q_peak"].values, float)
    smax, tmax = float(np.nanmax(p[ok] + 2 * q[ok] / 3)), float(np.nanmax(q[ok] / 2))
    if csm is not None:
        at = (
            np.asarray(csm["at_critical_state"].values).astype(bool)
            if "at_critical_state" in csm
            else np.ones(csm.sizes[TEST_DIM], bool)
        )
        pc, qc = np.asarray(csm["p_cs"].values, float), np.asarray(csm["q_cs"].values, float)
        fin = np.isfinite(pc) & np.isfinite(qc) & (qc > 0) & (pc > 0)
        if fin.any():
            smax = max(smax, float(np.max(pc[fin] + 2 * qc[fin] / 3)))
            tmax = max(tmax, float(np.max(qc[fin] / 2)))
    # equal scales on both axes (circles stay circles): the figure's height follows the data's aspect
    aspect = 1.2 * tmax / (1.05 * smax)
    enc = Encoding(peaks, color_by, None if csm is not None else style_by)
    # equal scales (circles stay circles): the figure's height follows the data's aspect, plus the legend below
    own = ax is None
    rows = -(-(len(enc.handles()[0]) + 5) // 3) + (enc.title() or "").count("\n") + 1
    fig, ax = axes_for(ax, figsize=(6.6, min(9.0, 5.6 * aspect + 1.0 + 0.17 * rows)), layout="compressed")
    _circles(ax, p, q, enc.colours(peaks), enc.styles(peaks), ls_override="-" if csm is not None else None)
    extra = []
    _, _, phi_p, phi_p_se = _friction(p[ok], q[ok])
    if csm is not None:
        cols = enc.colours(csm) if enc.color_by in csm.variables else ["0.3"] * pc.size
        _circles(ax, pc[at], qc[at], [c for c, a in zip(cols, at) if a], [0] * int(at.sum()), ls_override="--", lw=0.9)
        if (~at).any():
            _circles(ax, pc[~at], qc[~at], ["0.55"] * int((~at).sum()), [0] * int((~at).sum()), ls_override=":", lw=0.8)
    sig = np.array([0.0, 1.05 * smax])
    ax.plot(sig, sig * np.tan(np.radians(phi_p)), color="black", lw=1.2, zorder=5)
    extra.append((Line2D([], [], color="black", lw=1.2), f"peak: φ'p = {_angle_text(phi_p, phi_p_se)}"))
    phi_c = phi_c_se = None
    if fit_m is not None:
        one = fit_row(fit_m, mat)
        if one is not None:
            phi_c = float(one["phi_cs"]) if "phi_cs" in one else float(friction_from_stress_ratio(float(one["M"])))
            phi_c_se = float(one["phi_cs_stderr"]) if "phi_cs_stderr" in one else np.nan
    elif csm is not None and (at & fin).any():
        _, _, phi_c, phi_c_se = _friction(pc[at & fin], qc[at & fin])
    if phi_c is not None:
        ax.plot(sig, sig * np.tan(np.radians(phi_c)), color="black", lw=1.2, ls="--", zorder=5)
        extra.append(
            (Line2D([], [], color="black", lw=1.2, ls="--"), f"critical state: φ'cs = {_angle_text(phi_c, phi_c_se)}")
        )
    if csm is not None:
        extra.append((Line2D([], [], color="0.3", lw=1.0), "circles at peak"))
        extra.append((Line2D([], [], color="0.3", lw=0.9, ls="--"), "circles at critical state"))
        if (~at).any():
            extra.append((Line2D([], [], color="0.55", lw=0.8, ls=":"), f"not at critical state ({int((~at).sum())})"))
    ax.set_xlim(0, 1.05 * smax)
    ax.set_ylim(0, 1.2 * tmax)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(label("sigma"))
    ax.set_ylabel(label("tau"))
    ax.set_title(f"{mat}: Mohr-Coulomb envelopes (c' = 0)", fontsize=9)
    style_axes(ax)
    if legend:
        if own:  # a figure-level legend under the axes, which the layout makes room for
            hs, ls = enc.handles()
            fig.legend(
                hs + [h for h, _ in extra],
                ls + [t for _, t in extra],
                loc="outside lower center",
                ncols=3,
                fontsize=7,
                title=enc.title(),
                title_fontsize=7,
                frameon=False,
            )
        else:
            enc.legend(ax, extra=extra)
    return fig


__all__ = ["PEAK_VARIABLES", "peak_states", "plot_mohr_coulomb"]
