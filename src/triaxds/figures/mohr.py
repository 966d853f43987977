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

from dataclasses import dataclass

import numpy as np
import xarray as xr
from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D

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


@dataclass(frozen=True)
class _CriticalCircles:
    """The critical states of one material as circles: p_cs, q_cs [kPa], at critical state, finite and
    positive."""

    states: xr.Dataset
    p: np.ndarray
    q: np.ndarray
    at: np.ndarray
    fin: np.ndarray


def _peaks_of(data, material: str | None):
    """``(material, its peak states, p_peak, q_peak [kPa], mask of the positive finite peaks)``."""
    peaks = data if "p_peak" in getattr(data, "variables", {}) else peak_states(data)
    mat = pick_material(peaks, material, "plot_mohr_coulomb")
    peaks = select(peaks, material=mat)
    p, q = np.asarray(peaks["p_peak"].values, float), np.asarray(peaks["q_peak"].values, float)
    ok = np.isfinite(p) & np.isfinite(q) & (q > 0)
    if not ok.any():
        raise SchemaError(f"plot_mohr_coulomb: no test of {mat!r} has a positive peak deviator stress")
    return mat, peaks, p, q, ok


def _critical_circles(cs, mat: str) -> _CriticalCircles | None:
    """The critical states of ``mat`` in ``cs`` (None without any)."""
    if cs is None:
        return None
    csm = select(as_dataset(cs), material=mat)
    if csm.sizes[TEST_DIM] == 0:
        return None
    at = (
        np.asarray(csm["at_critical_state"].values).astype(bool)
        if "at_critical_state" in csm
        else np.ones(csm.sizes[TEST_DIM], bool)
    )
    pc, qc = np.asarray(csm["p_cs"].values, float), np.asarray(csm["q_cs"].values, float)
    fin = np.isfinite(pc) & np.isfinite(qc) & (qc > 0) & (pc > 0)
    return _CriticalCircles(csm, pc, qc, at, fin)


def _stress_extent(p, q, ok, crit: _CriticalCircles | None) -> tuple[float, float]:
    """(largest sigma'_1, largest radius q/2) [kPa] of the circles drawn."""
    smax, tmax = float(np.nanmax(p[ok] + 2 * q[ok] / 3)), float(np.nanmax(q[ok] / 2))
    if crit is not None and crit.fin.any():
        pc, qc = crit.p[crit.fin], crit.q[crit.fin]
        smax = max(smax, float(np.max(pc + 2 * qc / 3)))
        tmax = max(tmax, float(np.max(qc / 2)))
    return smax, tmax


def _figure_height(smax: float, tmax: float, enc: Encoding) -> float:
    """Height [inches] of a new figure 6.6 wide: equal scales (circles stay circles) make it follow the
    data's aspect, plus the rows of the legend below."""
    aspect = 1.2 * tmax / (1.05 * smax)
    rows = -(-(len(enc.handles()[0]) + 5) // 3) + (enc.title() or "").count("\n") + 1
    return min(9.0, 5.6 * aspect + 1.0 + 0.17 * rows)


def _draw_critical_circles(ax, crit: _CriticalCircles, enc: Encoding) -> None:
    """Dashed circles at critical state in the tests' colours; dotted grey ones of tests not at it."""
    at = crit.at
    cols = enc.colours(crit.states) if enc.color_by in crit.states.variables else ["0.3"] * crit.p.size
    _circles(
        ax, crit.p[at], crit.q[at], [c for c, a in zip(cols, at) if a], [0] * int(at.sum()), ls_override="--", lw=0.9
    )
    if (~at).any():
        n = int((~at).sum())
        _circles(ax, crit.p[~at], crit.q[~at], ["0.55"] * n, [0] * n, ls_override=":", lw=0.8)


def _critical_friction(fit_m, mat: str, crit: _CriticalCircles | None) -> tuple[float, float] | None:
    """(phi'_cs, its standard error) [deg]: from ``fit_m``, else fitted to the circles at critical state;
    None when neither gives one."""
    if fit_m is not None:
        one = fit_row(fit_m, mat)
        if one is None:
            return None
        phi = float(one["phi_cs"]) if "phi_cs" in one else float(friction_from_stress_ratio(float(one["M"])))
        return phi, float(one["phi_cs_stderr"]) if "phi_cs_stderr" in one else np.nan
    if crit is not None and (crit.at & crit.fin).any():
        use = crit.at & crit.fin
        _, _, phi, se = _friction(crit.p[use], crit.q[use])
        return phi, se
    return None


def _draw_envelope(ax, smax: float, phi: float, ls: str, text: str) -> tuple[Line2D, str]:
    """tau = sigma' tan(phi') [phi' in deg] up to 1.05 ``smax``; its legend entry."""
    sig = np.array([0.0, 1.05 * smax])
    ax.plot(sig, sig * np.tan(np.radians(phi)), color="black", lw=1.2, ls=ls, zorder=5)
    return Line2D([], [], color="black", lw=1.2, ls=ls), text


def _circle_notes(crit: _CriticalCircles | None) -> list:
    """Legend entries telling the circles at peak from those at critical state."""
    if crit is None:
        return []
    out = [
        (Line2D([], [], color="0.3", lw=1.0), "circles at peak"),
        (Line2D([], [], color="0.3", lw=0.9, ls="--"), "circles at critical state"),
    ]
    if (~crit.at).any():
        out.append((Line2D([], [], color="0.55", lw=0.8, ls=":"), f"not at critical state ({int((~crit.at).sum())})"))
    return out


def _label_mohr_axes(ax, smax: float, tmax: float, mat: str) -> None:
    """Equal scales from the origin to the circles drawn, labels with units and the title."""
    ax.set_xlim(0, 1.05 * smax)
    ax.set_ylim(0, 1.2 * tmax)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(label("sigma"))
    ax.set_ylabel(label("tau"))
    ax.set_title(f"{mat}: Mohr-Coulomb envelopes (c' = 0)", fontsize=9)
    style_axes(ax)


def _mohr_legend(fig, ax, enc: Encoding, extra: list, below: bool) -> None:
    """The legend: under the axes (a figure-level legend the layout makes room for, on a figure of its
    own) or beside them."""
    if not below:
        enc.legend(ax, extra=extra)
        return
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
    mat, peaks, p, q, ok = _peaks_of(data, material)
    crit = _critical_circles(cs, mat)
    smax, tmax = _stress_extent(p, q, ok, crit)
    # the line style tells peak from critical state when both are drawn
    enc = Encoding(peaks, color_by, None if crit is not None else style_by)
    own = ax is None
    fig, ax = axes_for(ax, figsize=(6.6, _figure_height(smax, tmax, enc)), layout="compressed")
    _circles(ax, p, q, enc.colours(peaks), enc.styles(peaks), ls_override="-" if crit is not None else None)
    if crit is not None:
        _draw_critical_circles(ax, crit, enc)
    _, _, phi_p, phi_p_se = _friction(p[ok], q[ok])
    extra = [_draw_envelope(ax, smax, phi_p, "-", f"peak: φ'p = {_angle_text(phi_p, phi_p_se)}")]
    phi_c = _critical_friction(fit_m, mat, crit)
    if phi_c is not None:
        extra.append(_draw_envelope(ax, smax, phi_c[0], "--", f"critical state: φ'cs = {_angle_text(*phi_c)}"))
    extra += _circle_notes(crit)
    _label_mohr_axes(ax, smax, tmax, mat)
    if legend:
        _mohr_legend(fig, ax, enc, extra, below=own)
    return fig


__all__ = ["PEAK_VARIABLES", "peak_states", "plot_mohr_coulomb"]
