"""What every triaxds figure shares: the figure class, axes labels with units, the Cu / confinement encoding,
readable logarithmic stress axes, and reading tests block by block.

Figures are :class:`matplotlib.figure.Figure` objects made without :mod:`matplotlib.pyplot` (no global
state, nothing to close, safe in threads); :class:`TriaxFigure` adds ``_repr_png_`` so that Jupyter shows a
returned figure inline, once, whatever the backend.  A function given ``ax=`` (or ``fig=``) draws there and
returns that axes' figure.
"""

from __future__ import annotations

import io
import itertools
import math
from typing import Any, Literal

import numpy as np
from matplotlib import colormaps, rcParams
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap, LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, Locator, LogLocator, NullFormatter

from ..blocks import BLOCK_BYTES, block_bounds, iter_test_blocks, per_test  # their home: triaxds.blocks
from ..exceptions import SchemaError
from ..fitting import fit_entry
from ..results import as_dataset
from ..schema import TEST_DIM

#: resolution of the inline (Jupyter) rendering [dots per inch]
INLINE_DPI = 100
#: display name, symbol and unit of each plotted quantity, and the factor from triaxds' internal unit
#: (kPa, strain as a fraction) to the unit shown
QUANTITIES = {
    "eps_a": ("axial strain", r"$\varepsilon_a$", "%", 100.0),
    "eps_v": ("volumetric strain", r"$\varepsilon_v$", "%", 100.0),
    "q": ("deviator stress", "$q$", "kPa", 1.0),
    "p": ("mean effective stress", "$p'$", "kPa", 1.0),
    "e": ("void ratio", "$e$", "-", 1.0),
    "u": ("excess pore pressure", r"$\Delta u$", "kPa", 1.0),
    "eta": ("stress ratio", "$q/p'$", "-", 1.0),
    "sigma": ("normal effective stress", r"$\sigma'$", "kPa", 1.0),
    "tau": ("shear stress", r"$\tau$", "kPa", 1.0),
    "Cu": ("coefficient of uniformity", "$C_u$", "-", 1.0),
    "confinement": ("confinement", "$p'_0$", "kPa", 1.0),
    "e0": ("initial void ratio", "$e_0$", "-", 1.0),
}
#: plain-text symbols for titles and legend entries (mathtext is parsed once per distinct string: slow for
#: texts that carry values)
PLAIN = {"Cu": "Cu", "confinement": "p'0", "e0": "e0", "q": "q", "p": "p'", "e": "e", "eps_a": "eps_a"}
#: distinct values up to which a key gets a legend (above it: a colour bar)
MAX_LEGEND_COLOURS = 10
#: line styles (and markers) for the second key of the encoding
LINE_STYLES = ("-", "--", ":", "-.")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
#: largest number of vertices drawn per curve (more add nothing at figure resolution)
MAX_VERTICES = 240


class TriaxFigure(Figure):
    """A matplotlib figure that Jupyter displays inline (``_repr_png_``) without pyplot."""

    def _repr_png_(self) -> bytes:
        buf = io.BytesIO()
        self.savefig(buf, format="png", dpi=INLINE_DPI, bbox_inches="tight", facecolor="white")
        return buf.getvalue()


def new_figure(
    fig=None,
    *,
    nrows: int = 1,
    ncols: int = 1,
    figsize=(4.8, 3.6),
    layout: Literal["constrained", "compressed"] = "constrained",
    **subplot_kw,
):
    """``(figure, 2-D array of axes)``: new axes on ``fig`` (a Figure or SubFigure) or on a new figure
    (``layout``: ``"constrained"``, or ``"compressed"`` for axes of a fixed aspect)."""
    if fig is None:
        fig = TriaxFigure(figsize=figsize, layout=layout)
    axes = fig.subplots(nrows, ncols, squeeze=False, **subplot_kw)
    return fig, axes


def grid_figure(
    fig=None,
    *,
    nrows: int,
    ncols: int,
    panel=(2.9, 2.2),
    left: float = 0.8,
    right: float = 0.2,
    bottom: float = 0.6,
    top: float = 0.5,
    wgap: float = 0.85,
    hgap: float = 0.8,
):
    """``(figure, 2-D array of axes)``: a grid of panels with fixed margins and gaps [inches].

    Many-panel figures use this instead of constrained layout, which lays out every tick label of every
    panel several times (three times slower to save for a dozen panels); the margins are wide enough for
    the labels triaxds draws.  On a given ``fig`` the grid fills that figure with the same margins.
    """
    w = left + right + ncols * panel[0] + (ncols - 1) * wgap
    h = bottom + top + nrows * panel[1] + (nrows - 1) * hgap
    if fig is None:
        fig = TriaxFigure(figsize=(w, h))
    else:
        w, h = figure_inches(fig)
    pw = (w - left - right - (ncols - 1) * wgap) / ncols
    ph = (h - bottom - top - (nrows - 1) * hgap) / nrows
    axes = fig.subplots(
        nrows,
        ncols,
        squeeze=False,
        gridspec_kw=dict(
            left=left / w,
            right=1 - right / w,
            bottom=bottom / h,
            top=1 - top / h,
            wspace=wgap / max(pw, 1e-6),
            hspace=hgap / max(ph, 1e-6),
        ),
    )
    return fig, axes


def axes_for(ax=None, *, figsize=(4.8, 3.6), layout: Literal["constrained", "compressed"] = "constrained"):
    """``(figure, axes)``: the given axes and its figure, or a new figure with one axes."""
    if ax is not None:
        return root_figure(ax), ax
    fig, axes = new_figure(figsize=figsize, layout=layout)
    return fig, axes[0, 0]


def figure_inches(fig) -> tuple[float, float]:
    """(width, height) [inches] of a Figure or SubFigure."""
    if hasattr(fig, "get_figwidth"):
        return fig.get_figwidth(), fig.get_figheight()
    dpi = fig.figure.dpi
    return fig.bbox.width / dpi, fig.bbox.height / dpi


def root_figure(ax):
    """The top-level figure of an axes (also inside a SubFigure)."""
    fig = ax.figure
    return getattr(fig, "figure", fig) or fig


def label(name: str, unit: str | None = None) -> str:
    """Axis label of a quantity with its unit in brackets, e.g. ``"deviator stress $q$ [kPa]"``."""
    long, sym, u, _ = QUANTITIES[name]
    return f"{long} {sym} [{unit or u}]"


def scale(name: str) -> float:
    """Factor from triaxds' internal unit to the unit shown (100 for strains shown in %)."""
    return QUANTITIES[name][3]


def style_axes(ax) -> None:
    ax.tick_params(direction="in", top=True, right=True, labelsize=8)
    ax.grid(True, which="major", lw=0.4, alpha=0.4)


# ---------------------------------------------------------------------------------------------
# logarithmic stress axes
# ---------------------------------------------------------------------------------------------
#: mantissas of the tick values of a logarithmic axis, coarse to fine
_LOG_MANTISSAS = (
    (1.0,),
    (1.0, 2.0, 5.0),
    (1.0, 2.0, 3.0, 5.0),
    (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0),
    (1.0, 1.2, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 6.0, 7.0, 8.0, 9.0),
)


def _label_width(v: float, font_px: float) -> float:
    return len(f"{v:g}") * 0.62 * font_px


def log_ticks(lo: float, hi: float, length_px: float = 300.0, font_px: float = 11.0) -> list[float]:
    """Tick values of a logarithmic axis over [lo, hi] that is ``length_px`` long: plain 1-2-5 numbers, the
    finest set whose labels (``font_px`` high, plain ``%g`` text) do not overlap, at least two where possible.
    """
    if not (lo > 0 and hi > lo):
        return []
    span = math.log10(hi / lo)
    k0, k1 = math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 1

    def pos(v):
        return (math.log10(v / lo)) / span * length_px

    def fits(ticks):
        return all(
            pos(b) - pos(a) >= (_label_width(a, font_px) + _label_width(b, font_px)) / 2 + 0.8 * font_px
            for a, b in itertools.pairwise(ticks)
        )

    best: list[float] = []
    for mant in _LOG_MANTISSAS:
        ticks = [float(f"{m * 10.0**k:.6g}") for k in range(k0, k1 + 1) for m in mant if lo <= m * 10.0**k <= hi]
        if not fits(ticks):
            break
        best = ticks
        if len(ticks) >= 4:
            break
    if not best:  # even one label per decade collides: every second, third ... power of ten
        decades = [10.0**k for k in range(k0, k1 + 1) if lo <= 10.0**k <= hi]
        for step in range(2, 12):
            best = decades[::step]
            if fits(best):
                break
    return best


class ReadableLogLocator(Locator):
    """Major ticks of a logarithmic stress axis chosen at draw time for the axis' length (:func:`log_ticks`)."""

    def _drawn_axis(self) -> Any:
        """The axis ticked: matplotlib types ``Locator.axis`` as a union with its dummy axis and None, but a
        locator set on an axes' x or y axis is called with that XAxis or YAxis."""
        return self.axis

    def __call__(self):
        lo, hi = sorted(self._drawn_axis().get_view_interval())
        return self.tick_values(lo, hi)

    def tick_values(self, vmin, vmax):
        lo, hi = sorted((vmin, vmax))
        axis = self._drawn_axis()
        axes = axis.axes
        length = axes.bbox.width if axis.axis_name == "x" else axes.bbox.height
        size = axis.get_tick_params().get("labelsize")
        if size is None:
            size = rcParams["xtick.labelsize" if axis.axis_name == "x" else "ytick.labelsize"]
        size_pt = FontProperties(size=size).get_size_in_points()
        font_px = size_pt * root_figure(axes).dpi / 72.0
        return log_ticks(lo, hi, max(float(length), 1.0), font_px)


def log_stress_axis(ax, lo: float, hi: float, axis: str = "x") -> None:
    """A logarithmic stress axis over [lo, hi] whose tick labels never overlap.

    Major ticks at plain 1-2-5 values, as many as the axis' length allows (:func:`log_ticks`, decided at
    draw time); minor ticks unlabelled.  Matplotlib's default labels the minor ticks of a range shorter
    than a decade (200, 300, 400 ... collide), or falls back to linear ticks when fewer than two 1-2-5
    values are in view.
    """
    if not (np.isfinite(lo) and np.isfinite(hi) and lo > 0 and hi > lo):
        return
    a = ax.xaxis if axis == "x" else ax.yaxis
    (ax.set_xscale if axis == "x" else ax.set_yscale)("log")
    (ax.set_xlim if axis == "x" else ax.set_ylim)(lo, hi)
    a.set_major_locator(ReadableLogLocator())
    a.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    a.set_minor_locator(LogLocator(base=10.0, subs=tuple(range(2, 10))))
    a.set_minor_formatter(NullFormatter())


def padded_log_range(values, pad: float = 1.15) -> tuple[float, float]:
    """(lo, hi) of the positive finite values, widened by ``pad`` on each side."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return (np.nan, np.nan)
    lo, hi = float(v.min()) / pad, float(v.max()) * pad
    if hi / lo < 2.0:  # at least a factor two, so that two major ticks show
        mid = math.sqrt(lo * hi)
        lo, hi = mid / math.sqrt(2.0), mid * math.sqrt(2.0)
    return lo, hi


# ---------------------------------------------------------------------------------------------
# the encoding: colour for one test key, line style (or marker) for a second
# ---------------------------------------------------------------------------------------------
def _values(ds, key) -> np.ndarray:
    v = ds[key].values
    return v.astype(str) if v.dtype.kind in "USO" else np.asarray(v, float)


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, (float, np.floating)) else str(v)


#: the keys a colour is chosen from, in order of preference
_COLOUR_KEYS = ("Cu", "confinement", "e0")


def _colour_key(color_by: str, keys: list[str], distinct: dict[str, list]) -> str:
    """The colour key: ``color_by`` (checked), or for ``"auto"`` the first of :data:`_COLOUR_KEYS` that varies;
    a key whose values are all unknown (e.g. Cu NaN) gives way to the next one that has values."""
    if color_by == "auto":
        varying = (k for k in _COLOUR_KEYS if k in keys and len(distinct[k]) > 1)
        color_by = next(varying, "Cu" if "Cu" in keys else keys[0])
    if color_by not in distinct:
        raise SchemaError(f"figure colour key '{color_by}' is not a test coordinate (have {keys})")
    if not distinct[color_by]:  # else one colour
        color_by = next((k for k in _COLOUR_KEYS if k in keys and distinct[k]), color_by)
    return color_by


def _auto_style_key(color_by: str, keys: list[str], distinct: dict[str, list]) -> str | None:
    """Drainage when it is mixed, else confinement when it is not the colour and has 2 to 4 values, else None."""
    if "drainage" in keys and len(distinct["drainage"]) > 1 and color_by != "drainage":
        return "drainage"
    if "confinement" in keys and color_by != "confinement" and 1 < len(distinct["confinement"]) <= len(LINE_STYLES):
        return "confinement"
    return None


def _style_key(style_by: str | None, color_by: str, keys: list[str], distinct: dict[str, list]) -> str | None:
    """The line-style (marker) key: ``style_by`` (checked), :func:`_auto_style_key` for ``"auto"``; None when
    it has more values than markers (it is then named in the legend title instead)."""
    if style_by == "auto":
        style_by = _auto_style_key(color_by, keys, distinct)
    if style_by is None:
        return None
    if style_by not in distinct:
        raise SchemaError(f"figure style key '{style_by}' is not a test coordinate (have {keys})")
    return None if len(distinct[style_by]) > len(MARKERS) else style_by


class Encoding:
    """How the tests of a figure are told apart: colour by one key (legend or colour bar) and line style
    or marker by a second (legend); any other key that varies is named in the legend title.

    Built once from the test coordinates of everything the figure will show (so that tests read block by
    block get the same colours), then asked per test.

    Parameters
    ----------
    ds : dataset with the per-test coordinates ``Cu``, ``confinement``, ``drainage`` (``e0`` optional)
    color_by : ``"auto"`` (Cu when several gradings, else confinement, else e0), or a coordinate name
    style_by : ``"auto"`` (drainage when mixed, else confinement when it is not the colour and has at most
        four values), a coordinate name, or None
    """

    def __init__(self, ds, color_by: str = "auto", style_by: str | None = "auto"):
        keys = [k for k in ("Cu", "confinement", "drainage", "e0") if k in ds.variables]
        vals = {k: _values(ds, k) for k in keys}
        distinct = {k: self._distinct(v) for k, v in vals.items()}
        color_by = _colour_key(color_by, keys, distinct)
        style_by = _style_key(style_by, color_by, keys, distinct)
        self.n = ds.sizes[TEST_DIM]
        self.color_by, self.style_by = color_by, style_by
        self.color_values = distinct[color_by]
        self.style_values = distinct[style_by] if style_by else []
        self._key_of = vals
        self.continuous = len(self.color_values) > MAX_LEGEND_COLOURS and vals[color_by].dtype.kind == "f"
        self._setup_colours()
        others = [k for k in keys if k not in (color_by, style_by) and len(distinct[k]) > 1]
        self.title_note = "\n".join(self._range_text(k, distinct[k]) for k in others)
        self.constant = {k: distinct[k][0] for k in keys if len(distinct[k]) == 1}

    @staticmethod
    def _distinct(v: np.ndarray) -> list:
        if v.dtype.kind == "f":
            u = np.unique(np.round(v[np.isfinite(v)], 9))
            return [float(x) for x in u]
        return list(dict.fromkeys(str(x) for x in v))

    @staticmethod
    def _range_text(k, values) -> str:
        unit = QUANTITIES[k][2] if k in QUANTITIES else ""
        sym = PLAIN.get(k, k)
        if isinstance(values[0], float):
            u = "" if unit == "-" else f" {unit}"
            return f"{sym} {values[0]:.4g}–{values[-1]:.4g}{u} ({len(values)} values)"
        return f"{k}: {', '.join(values)}"

    def _setup_colours(self):
        self.cmap = colormaps["viridis"]
        vals = self.color_values
        if not vals:
            self.norm, self._discrete = None, {}
            return
        if self.continuous:
            positive = all(v > 0 for v in vals)
            self.norm = (
                LogNorm(vals[0], vals[-1])
                if positive and self.color_by in ("Cu", "confinement")
                else Normalize(vals[0], vals[-1])
            )
        else:
            self.norm = None
            n = max(len(vals) - 1, 1)
            self._discrete = (
                {v: self.cmap(0.88 * i / n) for i, v in enumerate(vals)}
                if len(vals) > 1
                else {vals[0]: (0.12, 0.12, 0.12, 1.0)}
            )

    @staticmethod
    def _key(v):
        return float(np.round(v, 9)) if isinstance(v, (float, np.floating)) else str(v)

    def colour_of_value(self, v):
        """Colour of a value of the colour key."""
        if self.continuous and self.norm is not None:  # a continuous key always has its norm
            return self.cmap(0.88 * float(self.norm(v)))
        return self._discrete.get(self._key(v), (0.12, 0.12, 0.12, 1.0) if not self._discrete else (0.5, 0.5, 0.5, 1.0))

    def colours(self, ds) -> list:
        """Colour of every test of ``ds`` (a subset of the tests the encoding was built from)."""
        return [self.colour_of_value(v) for v in _values(ds, self.color_by)]

    def styles(self, ds) -> list[int]:
        """Index of the line style / marker of every test of ``ds``."""
        if not self.style_by:
            return [0] * ds.sizes[TEST_DIM]
        pos = {v: i for i, v in enumerate(self.style_values)}
        return [pos.get(self._key(v), 0) for v in _values(ds, self.style_by)]

    def _value_text(self, key, v) -> str:
        if key == "drainage":
            return str(v)
        unit = QUANTITIES[key][2]
        return f"{PLAIN.get(key, key)} = {_fmt(v)}" + ("" if unit == "-" else f" {unit}")

    def handles(self, kind: str = "line"):
        """Legend handles and labels: the colour entries (when discrete) then the style entries."""
        hs, ls = [], []
        if not self.continuous and len(self.color_values) > 1:
            for v in self.color_values:
                kw = (
                    dict(color=self.colour_of_value(v), lw=2)
                    if kind == "line"
                    else dict(color=self.colour_of_value(v), marker="o", ls="none", ms=5)
                )
                hs.append(Line2D([], [], **kw))
                ls.append(self._value_text(self.color_by, v))
        for i, v in enumerate(self.style_values):
            kw = (
                dict(color="0.25", lw=1.2, ls=LINE_STYLES[i % len(LINE_STYLES)])
                if kind == "line"
                else dict(color="0.25", marker=MARKERS[i], ls="none", ms=5, mfc="none")
            )
            hs.append(Line2D([], [], **kw))
            ls.append(self._value_text(self.style_by, v))
        return hs, ls

    def title(self) -> str | None:
        parts = [self._value_text(k, v) for k, v in self.constant.items() if k != "e0" or len(self.constant) < 4]
        if self.title_note:
            parts.append(self.title_note)
        return "\n".join(parts) or None

    def legend(self, ax, *, kind: str = "line", extra=(), where: str = "right"):
        """Draw the legend (and the colour bar of a continuous colour key) beside ``ax``, never over the data.

        ``extra``: further (handle, label) pairs (a CSL line, an envelope).  ``where``: ``"right"`` (outside the
        axes, upper right), ``"below"`` (outside, under the axes) or a matplotlib ``loc``.  The legend is put
        at a fixed spot, never searched for (``loc="best"`` over thousands of curves is slow).
        """
        hs, ls = self.handles(kind)
        for h, lab in extra:
            hs.append(h)
            ls.append(lab)
        fig = ax.get_figure()
        if self.continuous:
            sm = ScalarMappable(norm=self.norm, cmap=self._trimmed_cmap())
            fig.colorbar(sm, ax=ax, label=label(self.color_by), pad=0.02, fraction=0.05)
        if not hs and not self.title():
            return None
        if where == "right":
            kw = dict(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
        elif where == "below":
            kw = dict(loc="upper center", bbox_to_anchor=(0.5, -0.2), borderaxespad=0.0, ncols=2)
        else:
            kw = dict(loc=where)
        leg = ax.legend(hs, ls, fontsize=7, title=self.title(), title_fontsize=7, frameon=False, **kw)
        leg._legend_box.align = "left"
        return leg

    def _trimmed_cmap(self):
        return ListedColormap(self.cmap(np.linspace(0.0, 0.88, 256)))


# ---------------------------------------------------------------------------------------------
# data access
# ---------------------------------------------------------------------------------------------
def thin(x: np.ndarray, y: np.ndarray, n: int = MAX_VERTICES) -> tuple[np.ndarray, np.ndarray]:
    """The finite points of one curve, at most ``n`` of them, evenly spaced in sample index, keeping the
    first, the last and the extremes of ``y`` (a peak is never cut off)."""
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    if ok.size > n:
        pick = np.unique(
            np.concatenate(
                [ok[np.linspace(0, ok.size - 1, n - 2).astype(int)], ok[[np.argmax(y[ok]), np.argmin(y[ok])]]]
            )
        )
        ok = pick
    return x[ok], y[ok]


def vertices_per_curve(n_tests: int) -> int:
    """How many vertices a curve keeps when ``n_tests`` curves share a panel (fewer when they overlap anyway)."""
    return MAX_VERTICES if n_tests <= 100 else (120 if n_tests <= 1000 else 60)


def thin_rows(x: np.ndarray, y: np.ndarray, n: int = MAX_VERTICES) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`thin` of every row of 2-D ``x``, ``y`` (tests x samples), vectorised for the usual records whose
    finite samples come first (NaN padding at the end); other rows go through :func:`thin` one by one."""
    ok = np.isfinite(x) & np.isfinite(y)
    count = ok.sum(axis=1)
    # a row is a "prefix" when its finite samples are exactly its first `count` samples
    prefix = (ok == (np.arange(ok.shape[1])[None, :] < count[:, None])).all(axis=1)
    out: list = [None] * x.shape[0]
    rows = np.flatnonzero(prefix & (count > n))
    if rows.size:
        c = count[rows]
        grid = (np.linspace(0.0, 1.0, n - 2)[None, :] * (c - 1)[:, None] + 1e-9).astype(int)
        yy = np.where(ok[rows], y[rows], np.nan)
        ext = np.stack([np.nanargmax(yy, axis=1), np.nanargmin(yy, axis=1)], axis=1)
        idx = np.sort(np.concatenate([grid, ext], axis=1), axis=1)
        xs = np.take_along_axis(x[rows], idx, axis=1)
        ys = np.take_along_axis(y[rows], idx, axis=1)
        for k, r in enumerate(rows):
            out[r] = (xs[k], ys[k])
    for r in np.flatnonzero(prefix & (count <= n)):
        out[r] = (x[r, : count[r]], y[r, : count[r]])
    for r in np.flatnonzero(~prefix):
        out[r] = thin(x[r], y[r], n)
    return out


def add_curves(ax, curves, colours, styles, *, lw: float = 1.0, alpha: float = 0.9, zorder: float = 2.0) -> int:
    """Add curves ``[(x, y), ...]`` as one LineCollection per line style; returns how many were drawn."""
    n = 0
    for s in sorted(set(styles)):
        idx = [i for i, st in enumerate(styles) if st == s and len(curves[i][0]) >= 1]
        if not idx:
            continue
        segs = [np.column_stack(curves[i]) for i in idx]
        lc = LineCollection(
            segs,
            colors=[colours[i] for i in idx],
            linestyles=LINE_STYLES[s % len(LINE_STYLES)],
            linewidths=lw,
            alpha=alpha,
            zorder=zorder,
        )
        lc.set_label(f"_tests_style{s}")
        ax.add_collection(lc, autolim=True)
        n += len(idx)
    ax.autoscale_view()
    return n


def line_width(n_tests: int) -> float:
    """Thinner lines for many curves."""
    return 1.3 if n_tests <= 12 else (0.9 if n_tests <= 60 else (0.6 if n_tests <= 400 else 0.35))


def pick_material(ds, material, what: str = "figure") -> str:
    """The material to draw: ``material`` (checked) or the only one of ``ds``."""
    mats = sorted({str(m) for m in np.atleast_1d(ds["material"].values)})
    if material is None:
        if len(mats) != 1:
            raise SchemaError(f"{what}: several materials {mats}: pass material=")
        return mats[0]
    if str(material) not in mats:
        raise SchemaError(f"{what}: material {material!r} not in {mats}")
    return str(material)


def select(ds, **keys):
    """Tests of ``ds`` whose string coordinates equal ``keys`` (None: any), by position (lazy-safe)."""
    mask = np.ones(ds.sizes[TEST_DIM], bool)
    for k, v in keys.items():
        if v is None or k not in ds.variables:
            continue
        mask &= np.asarray(ds[k].values).astype(str) == str(v)
    return ds.isel({TEST_DIM: np.flatnonzero(mask)})


def fit_row(fit, material: str):
    """The parameters of ``material`` in a fit result (a FitResult or a dataset on ``material``), or None."""
    return fit_entry(as_dataset(fit), material)


__all__ = [
    "BLOCK_BYTES",
    "INLINE_DPI",
    "LINE_STYLES",
    "MARKERS",
    "MAX_LEGEND_COLOURS",
    "MAX_VERTICES",
    "PLAIN",
    "QUANTITIES",
    "Encoding",
    "ReadableLogLocator",
    "TriaxFigure",
    "add_curves",
    "axes_for",
    "block_bounds",
    "figure_inches",
    "fit_row",
    "grid_figure",
    "iter_test_blocks",
    "label",
    "line_width",
    "log_stress_axis",
    "log_ticks",
    "new_figure",
    "padded_log_range",
    "per_test",
    "pick_material",
    "root_figure",
    "scale",
    "select",
    "style_axes",
    "thin",
    "thin_rows",
    "vertices_per_curve",
]
